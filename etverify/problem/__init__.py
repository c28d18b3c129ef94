"""Problem definition: the types (plant, reference, controller, Lyapunov data), helpers for
quadratic Lyapunov data and fixed-order sums, the built-in problems and the loader of user files.
"""

from etverify.problem import pendulum, spring
from etverify.problem._loader import BUILTIN, load_problem
from etverify.problem._lyapunov import quadratic_lyapunov, solve_lyapunov, trigger_weight_scale
from etverify.problem._sums import ordered_sum, small_matvec
from etverify.problem._types import Lyapunov, Problem, Reference, parse_vector, validate_problem

__all__ = [
    "BUILTIN",
    "Lyapunov",
    "Problem",
    "Reference",
    "load_problem",
    "ordered_sum",
    "parse_vector",
    "pendulum",
    "quadratic_lyapunov",
    "small_matvec",
    "solve_lyapunov",
    "spring",
    "trigger_weight_scale",
    "validate_problem",
]
