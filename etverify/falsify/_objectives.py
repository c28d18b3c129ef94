"""What a search minimises: a loss per trajectory, read from the engine's
:class:`~etverify.engine.Rollout`, for each of the sweep's checks it tries to falsify.

- ``min-gap``: the smallest inter-event time ``t_i - t_{i-1}`` of the trajectory (the
  inter-event bounds: eqn:T_case1, the certified bound of ``etverify certify``).
- ``max-xt-after-entry``: the largest ``||xt||`` after the first entry into the r-ball, to be
  compared with the ultimate bound ``r1`` (Lemma lem:bounded); maximised.
- ``max-decrease``: the largest decrease margin ``Vdot + (1 - sigma) alpha3(||xt||)`` at step
  points with ``||xt|| >= r`` (eqn:Vdot_neg holds where it is <= 0); maximised.

A loss is ``+inf`` where the quantity is undefined (fewer than two events, the r-ball never
entered, no step point outside it).
"""

from __future__ import annotations

import math

import numpy as np

from etverify.engine import Rollout

OBJECTIVES = ("min-gap", "max-xt-after-entry", "max-decrease")


def losses(objective: str, rollout: Rollout) -> np.ndarray:
    """The loss to minimise, one per trajectory (``+inf`` where undefined)."""
    if objective == "min-gap":
        value = np.asarray(rollout.min_inter_event, np.float64)
        sign = 1.0
    elif objective == "max-xt-after-entry":
        value = np.asarray(rollout.xt_max_after_entry, np.float64)
        sign = -1.0
    elif objective == "max-decrease":
        value = np.asarray(rollout.decrease_margin_max, np.float64)
        sign = -1.0
    else:
        raise ValueError(f"unknown objective {objective!r}")
    loss = sign * value
    return np.where(np.isfinite(loss), loss, np.inf)


def value_of(objective: str, loss: float) -> float:
    """The objective's own value from its loss (the sign undone)."""
    return float(loss) if objective == "min-gap" else -float(loss)


def threshold(objective: str, problem) -> float | None:
    """What the value is checked against: ``r1`` for the ultimate bound, 0 for the decrease
    margin; None for ``min-gap`` (its bound depends on the region: ``etverify certify``)."""
    if objective == "max-xt-after-entry":
        return float(problem.r1)
    if objective == "max-decrease":
        return 0.0
    return None


def details(rollout: Rollout, i: int) -> dict:
    """Trajectory ``i``'s shortest gap: its value, the index ``k`` of the event that ends it and
    the time ``t_k`` of that event, plus the times of the other objectives' maxima."""
    def num(x):
        x = float(x)
        return x if math.isfinite(x) else None

    k = int(rollout.min_inter_event_index[i])
    t_event = num(rollout.event_times[i, k]) if 0 <= k < rollout.event_times.shape[1] else None
    return {
        "min_inter_event": num(rollout.min_inter_event[i]),
        "event_index": k,
        "t_event": t_event,
        "n_events": int(rollout.n_events[i]),
        "xt_max_after_entry": num(rollout.xt_max_after_entry[i]),
        "t_xt_max_after_entry": num(rollout.t_xt_max_after_entry[i]),
        "decrease_margin_max": num(rollout.decrease_margin_max[i]),
        "t_decrease_margin_max": num(rollout.t_decrease_margin_max[i]),
        "flags": [name for name in ("overflow", "diverged", "truncated")
                  if bool(getattr(rollout, name)[i])],
    }
