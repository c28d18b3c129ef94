"""The periodic-sampling baseline of a sweep: the longest fixed sampling period that keeps the
ultimate bound, found by bisection on a sample of the batch."""

from __future__ import annotations

import math

import numpy as np

from etverify.sweep._runner import Progress, Runner


def periodic_baseline(runner: Runner, cfg, problem, reference, engine_cfg, x0s, phases,
                      idx, et_events: np.ndarray, progress: Progress) -> dict:
    """Longest fixed sampling period (bisection, geometric) keeping ``||xt|| <= r1`` after
    entry on every sampled trajectory; each probe's results are chunk files (resumable).

    A period passes when every sampled trajectory stays finite, enters the r-ball before the
    horizon and never leaves the r1-ball after that (the same claim (b) makes for the
    event-triggered loop)."""
    r1 = float(problem.r1)
    xs, ps = x0s[idx], phases[idx]
    tried = []

    # one event buffer size for every probe (room for sampling at every step), so that only
    # the period differs between the probes' engine configs
    max_events = int(math.ceil(cfg.horizon / cfg.step)) + 2

    def ok(Ts):
        c = engine_cfg._replace(sampling_period=float(Ts), max_events=max_events)
        res = runner.run(f"periodic{len(tried):02d}", problem, reference, c, xs, ps)
        entered = np.isfinite(res["t_first_entry"])
        good = bool(np.all(entered) and np.all(~res["diverged"].astype(bool))
                    and np.all(res["xt_max_after_entry"][entered] <= r1))
        tried.append([float(Ts), good, float(np.mean(res["n_events"]))])
        return good

    # The bracket [lo, hi] starts at [step, inf): grow from 0.1 s by 4x while the period
    # passes, then bisect geometrically. The step period itself, the costliest probe (an update
    # at every step), is probed only if every other probe failed (then lo is still the step):
    # the probes and the bracket are those of a search that probes the step first, without
    # that probe when it is not needed.
    lo, hi = cfg.step, None
    lo_tested = False

    def step_fails():
        return {"T_s_max": None, "T_s_fail": cfg.step, "sample": len(idx), "tried": tried,
                "note": "even sampling at the RK4 step does not keep the bound"}

    T = 0.1
    while hi is None:
        if T >= cfg.horizon:
            if not lo_tested and not ok(lo):
                return step_fails()
            return {"T_s_max": cfg.horizon, "T_s_fail": None, "sample": len(idx),
                    "tried": tried, "note": "every period up to the horizon keeps the bound"}
        if ok(T):
            lo, T, lo_tested = T, T * 4, True
        else:
            hi = T
    while hi / lo > 1 + cfg.periodic_rel_tol:
        mid = math.sqrt(lo * hi)
        if ok(mid):
            lo, lo_tested = mid, True
        else:
            hi = mid
    if not lo_tested and not ok(lo):
        return step_fails()
    updates = next(u for Ts, g, u in tried if Ts == lo)
    return {"T_s_max": lo, "T_s_fail": hi, "iterations": len(tried), "sample": len(idx),
            "updates_per_trajectory": updates,
            "event_triggered_updates_per_trajectory": None if et_events is None
            else float(np.mean(et_events)),
            "criterion": "every sampled trajectory enters the r-ball and keeps ||xt|| <= r1 "
                         "afterwards (step points and sampling instants)",
            "tried": tried}
