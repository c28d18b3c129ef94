"""etverify: verify event-triggered tracking controllers (Tallapragada & Chopra).

The pipeline, one subpackage per stage: problem definition (``problem``) -> the closed loop
(``loop``) -> rollout engine (``engine``) -> statistics -> bounds (``bounds``, ``certify``,
``falsify``, ``timing``) -> verdicts (``sweep``) -> CLI (``cli``) / figures (``figures``).

One entry point per job, each importable from here: :func:`simulate`, :func:`bounds_report`,
:func:`run_sweep` and :func:`verify`, :func:`certify` (and the dynamic and PETC rules'
certificates in :mod:`etverify.certify`), :func:`falsify`, :func:`timing_map`,
:func:`reach_set` (docs/api.md).

Importing etverify runs nothing in JAX: call :func:`configure` first (float64, one CPU device
per core, optionally the persistent compilation cache), as the command line does.
"""

from . import certify as certify  # the subpackage, callable as its job: certify.certify
from . import falsify as falsify  # the subpackage, callable as its job: falsify.falsify
from ._cache import clear_caches as clear_caches
from ._config import configure as configure
from ._config import require_x64 as require_x64
from .bounds import Interval as Interval
from .bounds import ReferenceSet as ReferenceSet
from .bounds import bounds_report as bounds_report
from .bounds import natural_inclusion as natural_inclusion
from .certify import CertifyResult as CertifyResult
from .certify import Region as Region
from .certify import certificate as certificate
from .engine import EngineConfig as EngineConfig
from .engine import Rollout as Rollout
from .engine import simulate as simulate
from .errors import InputError as InputError
from .falsify import FalsifyResult as FalsifyResult
from .loop import Perturbation as Perturbation
from .loop import Signal as Signal
from .loop import TriggerSpec as TriggerSpec
from .loop import trigger_spec as trigger_spec
from .problem import Lyapunov as Lyapunov
from .problem import Problem as Problem
from .problem import Reference as Reference
from .problem import load_problem as load_problem
from .problem import ordered_sum as ordered_sum
from .problem import quadratic_lyapunov as quadratic_lyapunov
from .problem import small_matvec as small_matvec
from .problem import solve_lyapunov as solve_lyapunov
from .reach import ReachResult as ReachResult
from .reach import reach_set as reach_set
from .sweep import SweepConfig as SweepConfig
from .sweep import SweepResult as SweepResult
from .sweep import load_config as load_config
from .sweep import run_sweep as run_sweep
from .sweep import verify as verify
from .timing import TimingMap as TimingMap
from .timing import timing_map as timing_map
from .verdicts import FALSIFIED as FALSIFIED
from .verdicts import UNKNOWN as UNKNOWN
from .verdicts import VERIFIED as VERIFIED
from .verdicts import Verdict as Verdict

__all__ = [
    "bounds_report",
    "certificate",
    "certify",
    "CertifyResult",
    "clear_caches",
    "configure",
    "EngineConfig",
    "FALSIFIED",
    "falsify",
    "FalsifyResult",
    "InputError",
    "Interval",
    "load_config",
    "load_problem",
    "Lyapunov",
    "natural_inclusion",
    "ordered_sum",
    "Problem",
    "quadratic_lyapunov",
    "Reference",
    "ReferenceSet",
    "ReachResult",
    "Region",
    "require_x64",
    "Perturbation",
    "Rollout",
    "reach_set",
    "run_sweep",
    "Signal",
    "simulate",
    "small_matvec",
    "solve_lyapunov",
    "SweepConfig",
    "SweepResult",
    "timing_map",
    "TimingMap",
    "trigger_spec",
    "TriggerSpec",
    "UNKNOWN",
    "Verdict",
    "VERIFIED",
    "verify",
]
