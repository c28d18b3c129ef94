"""Per-trajectory and batch statistics derived from a :class:`~etverify.engine.Rollout`."""

from __future__ import annotations

import numpy as np

from etverify._result import finite_or_none
from etverify.engine import Rollout


def rates(rollout: Rollout) -> tuple[np.ndarray, np.ndarray]:
    """Average update rates in Hz: over the run, and until the first entry into the r-ball.

    The whole-run rate is ``n_events / t_end``; the rate before entry is
    ``events_before_entry / t_first_entry`` (NaN where the ball is never entered or is entered
    at t = 0).
    """
    return _rates(rollout.n_events, rollout.t_end, rollout.t_first_entry,
                  rollout.events_before_entry)


def reduced_rates(res: dict) -> tuple[np.ndarray, np.ndarray]:
    """:func:`rates` from a sweep's reduced results (``{field: array}``, the fields of a
    :class:`~etverify.engine.Rollout` of that name)."""
    return _rates(res["n_events"], res["t_end"], res["t_first_entry"],
                  res["events_before_entry"])


def _rates(n_events, t_end, t_first_entry, events_before_entry):
    n = np.asarray(n_events).astype(np.float64)
    t_end = np.asarray(t_end, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        rate = np.where(t_end > 0, n / t_end, np.nan)
        t_entry = np.asarray(t_first_entry, dtype=np.float64)
        before = np.where(np.isfinite(t_entry) & (t_entry > 0),
                          events_before_entry / t_entry, np.nan)
    return rate, before


def finite_stats(x) -> dict:
    """Mean, median, min and max of the finite values of ``x`` (each None when there are
    none)."""
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    if not x.size:
        return {"mean": None, "median": None, "min": None, "max": None}
    return {"mean": float(np.mean(x)), "median": float(np.median(x)), "min": float(np.min(x)),
            "max": float(np.max(x))}


def trajectory_summary(rollout: Rollout, index: int = 0, events: bool = False) -> dict:
    """One trajectory's figures as plain Python values (the ``simulate --json`` object)."""
    rate, before = rates(rollout)
    i = index

    out = {
        "n_events": int(rollout.n_events[i]),
        "min_inter_event": finite_or_none(rollout.min_inter_event[i]),
        "min_inter_event_index": int(rollout.min_inter_event_index[i]),
        "events_before_entry": int(rollout.events_before_entry[i]),
        "t_first_entry": finite_or_none(rollout.t_first_entry[i]),
        "t_first_entry_r1": finite_or_none(rollout.t_first_entry_r1[i]),
        "rate_hz": finite_or_none(rate[i]),
        "rate_before_entry_hz": finite_or_none(before[i]),
        "xt_final": finite_or_none(rollout.xt_final[i]),
        "xt_max_after_entry": finite_or_none(rollout.xt_max_after_entry[i]),
        "xt_at_t0": finite_or_none(rollout.xt_at_t0[i]),
        "decrease_margin_max": finite_or_none(rollout.decrease_margin_max[i]),
        "t_decrease_margin_max": finite_or_none(rollout.t_decrease_margin_max[i]),
        # PETC: over the sample intervals that start inside the r-ball (None: none)
        "decrease_margin_max_exit": (finite_or_none(rollout.decrease_margin_max_exit[i])
                                     if rollout.decrease_margin_max_exit is not None else None),
        "t_xt_max_after_entry": finite_or_none(rollout.t_xt_max_after_entry[i]),
        "jumps": int(rollout.jumps[i]),
        "t_end": finite_or_none(rollout.t_end[i]),
        "overflow": bool(rollout.overflow[i]),
        "diverged": bool(rollout.diverged[i]),
        "truncated": bool(rollout.truncated[i]),
        "steps": int(rollout.n_steps[i]),
        "iterations": int(rollout.n_iterations[i]),
    }
    if events:
        times = rollout.event_times[i]
        out["event_times"] = [float(t) for t in times[np.isfinite(times)]]
    return out


def batch_flags(rollout: Rollout) -> dict:
    """How many trajectories stopped early, by reason (never silent)."""
    return {
        "trajectories": len(rollout.n_events),
        "overflow": int(np.sum(rollout.overflow)),
        "diverged": int(np.sum(rollout.diverged)),
        "truncated": int(np.sum(rollout.truncated)),
    }


def valid_mask(rollout: Rollout) -> np.ndarray:
    """Trajectories whose statistics count: not diverged (diverged ones are reported apart)."""
    return ~np.asarray(rollout.diverged, dtype=bool)
