"""etverify: verify event-triggered tracking controllers (Tallapragada & Chopra).

The pipeline, one module per stage: problem definition (``problem``, ``problems``) -> rollout
engine (``engine``) -> statistics -> bounds -> verdicts -> CLI / figures.
"""

from etverify import _jax_setup  # noqa: F401  (float64 and host devices before anything else)
from etverify.engine import EngineConfig, Rollout, simulate
from etverify.errors import InputError
from etverify.inclusion import natural_inclusion
from etverify.interval import Interval
from etverify.problem import (
                              Lyapunov,
                              Problem,
                              Reference,
                              ordered_sum,
                              quadratic_lyapunov,
                              small_matvec,
                              solve_lyapunov,
)
from etverify.problems import load_problem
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
