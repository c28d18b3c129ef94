"""The falsifying end of the PETC period bracket: the shortest period found at which PETC
(eqn:trig_con checked with ``sigma_check`` at ``t = k h``) breaks eqn:Vdot_neg between the
samples, searched upwards from a certified period and then narrowed by bisection, with
:func:`etverify.falsify.falsify` (objective ``max-decrease``) at each trial period.

A period counts as falsified when some trajectory of the region has a decrease margin
``Vdot + (1 - sigma) alpha3(||xt||)`` above the sweep's rounding tolerance (check (c),
``1e-9 alpha3(r)``) at a step point with ``||xt|| >= r`` of a sample interval that starts
outside the r-ball (the engine's ``decrease_margin_max`` for PETC: what a period can
guarantee; the exit intervals are not counted).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

from etverify.certify import Region
from etverify.engine import EngineConfig
from etverify.falsify._search import FalsifyResult, falsify
from etverify.sweep import decrease_tolerance


@dataclass(frozen=True)
class PeriodSearch:
    """``period_falsified``: the shortest period at which a violation was found (None: none up
    to ``period_max``); ``witness``: that violation (a :class:`FalsifyResult`, objective
    ``max-decrease``); ``period_passed``: the longest period tried without one (a sample,
    not a proof); ``trials``: ``(period, largest margin found)`` in order; ``tolerance``;
    ``seconds``."""

    period_falsified: float | None
    witness: FalsifyResult | None
    period_passed: float | None
    trials: tuple
    tolerance: float
    seconds: float


def falsify_period(problem, reference, region: Region, config: EngineConfig, start: float,
                   budget_s: float, growth: float = 2.0, period_max: float = 1.0,
                   bisections: int = 4, seed: int = 0,
                   progress: Callable[[str], None] | None = None) -> PeriodSearch:
    """Search for the shortest PETC period above ``start`` that breaks eqn:Vdot_neg.

    ``config``: the engine's settings with ``trigger="petc"`` (its ``trigger_sigma_check``
    is the checked sigma; its ``trigger_period`` is replaced by each trial). Periods
    ``start * growth^k`` are tried until one is falsified (or past ``period_max``), then
    ``bisections`` geometric bisections between the last passed and the first falsified
    one. Each trial gets an equal share of ``budget_s`` (at least 2 s)."""
    t0 = time.perf_counter()
    tol = decrease_tolerance(problem)
    ups = max(1, math.ceil(math.log(period_max / start) / math.log(growth)))
    share = max(2.0, budget_s / (min(ups, 6) + bisections))
    trials, witness = [], None
    lower, passed, failed = start, None, None

    def trial(h):
        cfg = config._replace(trigger="petc", trigger_period=float(h))
        res = falsify(problem, reference, region, cfg, objective="max-decrease",
                      budget_s=share, seed=seed)
        trials.append((float(h), float(res.value)))
        if progress is not None:
            progress(f"period {h:.6g} s: largest decrease margin {res.value:.3g} "
                     f"(tolerance {tol:.3g})")
        return res

    h = start
    while failed is None and h < period_max and time.perf_counter() - t0 < budget_s:
        h = min(h * growth, period_max)
        res = trial(h)
        if res.value > tol:
            failed, witness = h, res
        else:
            lower = passed = h
    for _ in range(bisections):
        if failed is None or time.perf_counter() - t0 >= budget_s:
            break
        mid = math.sqrt(lower * failed)
        res = trial(mid)
        if res.value > tol:
            failed, witness = mid, res
        else:
            lower = passed = mid
    return PeriodSearch(failed, witness, passed, tuple(trials), tol, time.perf_counter() - t0)
