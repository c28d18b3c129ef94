"""etverify: verify event-triggered tracking controllers (Tallapragada & Chopra).

The pipeline, one module per stage: problem definition (``problem``, ``problems``) -> rollout
engine (``engine``) -> statistics -> bounds -> verdicts -> CLI / figures.
"""

from etverify import _jax_setup  # noqa: F401  (float64 and host devices before anything else)
from etverify.errors import InputError
from etverify.problem import Lyapunov, Problem, Reference, quadratic_lyapunov, solve_lyapunov
from etverify.problems import load_problem

__all__ = [
    "InputError",
    "Lyapunov",
    "Problem",
    "Reference",
    "load_problem",
    "quadratic_lyapunov",
    "solve_lyapunov",
]
