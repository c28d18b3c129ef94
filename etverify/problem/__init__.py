"""Problem definition: the types (plant, reference, controller, Lyapunov data), helpers for
quadratic Lyapunov data and fixed-order sums, the checks of the paper's assumptions on a problem,
the built-in problems and the loader of user files.
"""

from . import pendulum as pendulum
from . import spring as spring
from ._check import check_beta as check_beta
from ._check import check_claim_values as check_claim_values
from ._check import check_finite_at_reference as check_finite_at_reference
from ._check import check_lyapunov_sandwich as check_lyapunov_sandwich
from ._check import check_problem_functions as check_problem_functions
from ._check import check_reference_box as check_reference_box
from ._loader import BUILTIN as BUILTIN
from ._loader import load_problem as load_problem
from ._lyapunov import quadratic_lyapunov as quadratic_lyapunov
from ._lyapunov import solve_lyapunov as solve_lyapunov
from ._lyapunov import trigger_weight_scale as trigger_weight_scale
from ._sums import ordered_sum as ordered_sum
from ._sums import small_matvec as small_matvec
from ._types import Lyapunov as Lyapunov
from ._types import Problem as Problem
from ._types import Reference as Reference
from ._types import parse_vector as parse_vector
from ._types import validate_problem as validate_problem

__all__ = [
    "BUILTIN",
    "check_beta",
    "check_finite_at_reference",
    "check_claim_values",
    "check_lyapunov_sandwich",
    "check_problem_functions",
    "check_reference_box",
    "load_problem",
    "Lyapunov",
    "ordered_sum",
    "parse_vector",
    "pendulum",
    "Problem",
    "quadratic_lyapunov",
    "Reference",
    "small_matvec",
    "solve_lyapunov",
    "spring",
    "trigger_weight_scale",
    "validate_problem",
]
