"""The reach set against simulated trajectories (the engine's, with dense traces): every
``||xt||`` in its window's tube, every entry into the r-ball by ``T_entry``, every ``||xt||``
after the first entry at or below the ultimate bound."""

from __future__ import annotations

import math

import numpy as np


def simulate_region(problem, reference, region, count: int, *, seed: int = 0,
                    policy: str = "adaptive", trace: bool = True):
    """``count`` trajectories from ``region`` (uniform initial states and phases, the box's
    corners and the phase range's ends first), simulated by the engine; with ``trace`` the
    dense trace of ``||xt||`` (for the figure)."""
    from etverify.engine import EngineConfig, simulate

    rng = np.random.default_rng(seed)
    n = problem.n
    x0 = rng.uniform(region.x0_lo, region.x0_hi, (count, n))
    corners = np.array(np.meshgrid(*[(a, b) for a, b in zip(region.x0_lo, region.x0_hi)],
                                   indexing="ij")).reshape(n, -1).T
    k = min(len(corners), count)
    x0[:k] = corners[:k]
    ph = rng.uniform(region.phase_lo, region.phase_hi, count)
    ph[:min(2, count)] = [region.phase_lo, region.phase_hi][:min(2, count)]
    step = EngineConfig().step
    length = int(math.ceil(region.horizon / step)) + 4096 + 64 if trace else 0
    cfg = EngineConfig(horizon=float(region.horizon), L_policy=policy, trace_length=length)
    return simulate(problem, reference, x0, ph, cfg)


def trace_windows(tube, t):
    """``(w, w2)``: the tube's window of each time in ``t``, and the window before it for a
    time on a window edge (which belongs to both windows; else ``w2 == w``)."""
    edges = np.append(tube.t_lo, tube.t_hi[-1])
    last = len(tube.t_lo) - 1
    w = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, last)
    w2 = np.clip(np.searchsorted(edges, t, side="left") - 1, 0, last)
    return w, w2


def _checked_bound(res, problem) -> float:
    """The ultimate bound that simulated trajectories of the region are held to: the reported
    one, or ``r1`` where the excursion enclosure does not cover the region's exit times."""
    from etverify.reach._result import (
        covers_region,
        lyapunov_ultimate_bound,
        reported_ultimate_bound,
    )

    bound, method = reported_ultimate_bound(res, problem)
    if method == "excursions" and not covers_region(res):
        # the simulated runs have exits outside the enclosure's times: only r1 covers them
        bound = lyapunov_ultimate_bound(problem)
    return bound


def check_reach(res, problem, reference, count: int, *, seed: int = 0, search: int = 0,
                search_rounds: int = 4):
    """``(check, rollout)``: the counts of simulated quantities outside the certified sets
    (``violations`` their sum) and the figures observed, for ``count`` trajectories (none:
    ``rollout`` None). With ``search`` > 0 also the trajectory with the largest ``||xt||``
    after entry that :func:`etverify.reach._excursion.search_excursion` finds from
    ``search`` starts (``searched``; a value above the ultimate bound is a violation too);
    ``bound_over_observed`` is the bound over the largest value either found."""
    bound = _checked_bound(res, problem)
    tube = res.tube
    ro = None
    max_after = latest = None
    trajectories = entered_count = above_bound = late = never = outside = 0
    if count > 0:
        ro = simulate_region(problem, reference, res.region, count, seed=seed,
                             policy=res.policy)
        after = np.asarray(ro.xt_max_after_entry, np.float64)
        entry = np.asarray(ro.t_first_entry, np.float64)
        entered = np.isfinite(entry)
        trajectories, entered_count = int(len(entry)), int(entered.sum())
        max_after = float(np.nanmax(after)) if np.any(entered) else None
        latest = float(np.nanmax(entry)) if np.any(entered) else None
        above_bound = int(np.sum(entered & (after > bound)))
        late = int(np.sum(entered & (entry > tube.t_entry)))
        never = int(np.sum(~entered)) if tube.t_entry <= res.region.horizon else 0
        if ro.trace_t is not None:
            for i in range(len(entry)):
                c = int(ro.trace_count[i])
                w, w2 = trace_windows(tube, ro.trace_t[i, :c])
                cap = np.maximum(tube.xt_norm_hi[w], tube.xt_norm_hi[w2])
                outside += int(np.sum(ro.trace_xt[i, :c] > cap))
    searched = None
    if search > 0:
        from etverify.reach._excursion import search_excursion

        searched = search_excursion(problem, reference, res.region, search,
                                    rounds=search_rounds, seed=seed,
                                    policy=res.policy).to_dict()
        if searched["value"] is not None and searched["value"] > bound:
            above_bound += 1
    largest = max((v for v in (max_after, searched and searched["value"]) if v is not None),
                  default=None)
    check = {"trajectories": trajectories, "entered": entered_count,
             "max_after_entry": max_after, "latest_entry": latest, "searched": searched,
             "bound_over_observed": (None if largest is None or not math.isfinite(bound)
                                     else bound / largest),
             "T_entry_over_latest": (None if latest is None or not math.isfinite(tube.t_entry)
                                     else tube.t_entry / latest),
             "above_ultimate_bound": above_bound, "entered_after_T_entry": late,
             "never_entered": never, "trace_points_outside_tube": outside}
    check["violations"] = above_bound + late + never + outside
    return check, ro
