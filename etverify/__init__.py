"""etverify: verify event-triggered tracking controllers (Tallapragada & Chopra).

The pipeline, one module per stage: problem definition (``problem``, ``problems``) -> rollout
engine (``engine``) -> statistics -> bounds -> verdicts -> CLI / figures.
"""

from etverify import _jax_setup  # noqa: F401  (float64 and host devices before anything else)
from etverify.bounds._interpreter import natural_inclusion
from etverify.bounds._interval_ops import Interval
from etverify.engine._config import EngineConfig, Rollout
from etverify.engine._driver import simulate
from etverify.errors import InputError
from etverify.problem._loader import load_problem
from etverify.problem._lyapunov import quadratic_lyapunov, solve_lyapunov
from etverify.problem._sums import ordered_sum, small_matvec
from etverify.problem._types import Lyapunov, Problem, Reference
from etverify.verdicts import FALSIFIED, UNKNOWN, VERIFIED, Verdict

__all__ = [
                              "FALSIFIED",
                              "UNKNOWN",
                              "VERIFIED",
                              "EngineConfig",
                              "InputError",
                              "Interval",
                              "Lyapunov",
                              "Problem",
                              "Reference",
                              "Rollout",
                              "Verdict",
                              "load_problem",
                              "natural_inclusion",
                              "ordered_sum",
                              "quadratic_lyapunov",
                              "simulate",
                              "small_matvec",
                              "solve_lyapunov",
]
