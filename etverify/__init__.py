"""etverify: verify event-triggered tracking controllers (Tallapragada & Chopra).

The pipeline, one subpackage per stage: problem definition (``problem``) -> the closed loop
(``loop``) -> rollout engine (``engine``) -> statistics -> bounds (``bounds``, ``certify``) ->
verdicts (``sweep``) -> CLI (``cli``) / figures (``figures``).

Importing etverify runs nothing in JAX: call :func:`configure` first (float64, one CPU device
per core, optionally the persistent compilation cache), as the command line does.
"""

from etverify._cache import clear_caches
from etverify._config import configure, require_x64
from etverify.bounds._interpreter import natural_inclusion
from etverify.bounds._interval_ops import Interval
from etverify.engine._config import EngineConfig, Rollout
from etverify.engine._driver import simulate
from etverify.errors import InputError
from etverify.loop._perturbation import Perturbation, Signal
from etverify.problem._loader import load_problem
from etverify.problem._lyapunov import quadratic_lyapunov, solve_lyapunov
from etverify.problem._sums import ordered_sum, small_matvec
from etverify.problem._types import Lyapunov, Problem, Reference
from etverify.verdicts import FALSIFIED, UNKNOWN, VERIFIED, Verdict

__all__ = [
    "clear_caches",
    "configure",
    "require_x64",
                              "FALSIFIED",
                              "UNKNOWN",
                              "VERIFIED",
                              "EngineConfig",
                              "InputError",
                              "Interval",
                              "Lyapunov",
                              "Perturbation",
                              "Problem",
                              "Reference",
                              "Rollout",
                              "Signal",
                              "Verdict",
                              "load_problem",
                              "natural_inclusion",
                              "ordered_sum",
                              "quadratic_lyapunov",
                              "simulate",
                              "small_matvec",
                              "solve_lyapunov",
]
