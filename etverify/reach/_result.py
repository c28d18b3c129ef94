"""``reach``: the tube, the settling time and the ultimate bound of a region, with the premises
they rest on checked as certify checks them, and the JSON document of ``etverify reach``."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from etverify._result import finite_or_none
from etverify.certify import Region, conclude_premises, premise_summary, start_premises
from etverify.errors import InputError
from etverify.loop import L_POLICIES
from etverify.reach._decay import THETA_CELL, DecayRate, decay_rate, plan_decay, span_cover
from etverify.reach._tube import Tube, reach_tube, trigger_rule
from etverify.reach._ultimate import UltimateBound, ultimate_bound


class ReachResult(NamedTuple):
    """What ``etverify reach`` computes (docs/reach.md)."""

    region: Region
    policy: str
    tube: Tube
    ultimate: UltimateBound
    premise_verdicts: tuple
    guarantee: str
    R0_max: float
    seconds: float
    decay: DecayRate | None = None  # the decay rate the tube and T_entry use (when proved)


def _check_options(problem, trigger, policy: str, budget_s: float) -> None:
    if trigger_rule(trigger) != "static":
        raise InputError("trigger", "static (the reach set rests on eqn:trig_con)",
                         trigger_rule(trigger))
    if policy not in L_POLICIES:
        raise InputError("L", f"one of {list(L_POLICIES)}", policy)
    if not (isinstance(budget_s, (int, float)) and math.isfinite(budget_s) and budget_s > 0):
        raise InputError("budget", "a finite number of seconds > 0", budget_s)


def reach(problem, reference, region: Region, *, trigger="static", policy: str = "adaptive",
          budget_s: float = 600.0, check_premises: bool = True,
          ultimate_options: dict | None = None,
          progress: Callable[[str], None] | None = None, decay: bool = True) -> ReachResult:
    """The certified reach set of the event-triggered loop from ``region`` (docs/reach.md):
    the tube and the settling time (:func:`~etverify.reach.reach_tube`), the ultimate
    bound after the first entry into the r-ball over reference times ``[phase_lo, phase_hi +
    horizon]`` (:func:`~etverify.reach.ultimate_bound`), and the premises (the
    claimed ``L(R)`` over ``[r, R0_max]``, the decrease of ``V``) checked in background
    threads as certify checks them. ``decay``: tighten the tube and ``T_entry`` by a proved
    decay rate of a quadratic ``W`` (etverify/reach/_decay.py), whose proof covers reference
    times past the horizon."""
    from etverify.bounds import ReferenceSet
    from etverify.certify import default_per_axis, event_set_data, first_cover

    _check_options(problem, trigger, policy, budget_s)
    if isinstance(reference, str):
        reference = problem.reference(reference)
    region = region.validated(problem.n)
    say = progress or (lambda _msg: None)
    t0 = time.perf_counter()
    deadline = t0 + float(budget_s)
    _, mode_I, rate, V_bar, R0_max, L0_cap = event_set_data(problem, reference, region)
    cover = None
    if check_premises or decay:
        th_lo, th_hi = region.phase_lo, region.phase_hi + region.horizon
        cover, _ = first_cover(problem, reference, V_bar, th_lo, th_hi,
                               default_per_axis(problem.n), THETA_CELL)
    jobs = None
    if check_premises and len(cover[0]):
        w_set = ReferenceSet("trajectory", phases=(region.phase_lo, region.phase_hi),
                             horizon=region.horizon)
        say("premises: L(R) over [r, R0_max] and the decrease of V (background)")
        jobs = start_premises(problem, reference, cover, V_bar, R0_max, rate, mode_I,
                               reference_set=w_set, deadline=deadline)
    rate_W = None
    if decay:
        say("decay rate: choosing W from samples")
        plan = plan_decay(problem, reference, region, rate, V_bar, cover)
        # past the horizon (every trajectory's time to T_entry) the proof rests on the
        # premises there too, as V's own T_entry does (docs/reach.md)
        rate_W = decay_rate(problem, reference, plan,
                            span_cover(problem, reference, plan, V_bar, cover), V_bar, rate,
                            phase_hi=region.phase_hi, deadline=t0 + 0.4 * float(budget_s),
                            progress=say)
    say("tube and settling time")
    tube = reach_tube(problem, reference, region, trigger=trigger, L_policy=policy,
                      horizon=region.horizon, budget_s=max(1.0, 0.25 * budget_s),
                      progress=say, decay=rate_W)
    opts = dict(ultimate_options or {})
    left = max(1.0, deadline - time.perf_counter())
    opts.setdefault("budget_s", left)
    opts.setdefault("theta_lo", region.phase_lo)
    opts.setdefault("theta_hi", region.phase_hi + region.horizon)
    ub = ultimate_bound(problem, reference, policy=policy, L0_cap=L0_cap, progress=say,
                        **opts)
    if jobs is not None:
        say("premises: waiting for the checks")
    verdicts, guarantee = conclude_premises(jobs)
    return ReachResult(region, policy, tube, ub, verdicts, guarantee, float(R0_max),
                       time.perf_counter() - t0, rate_W)


def lyapunov_ultimate_bound(problem) -> float:
    """The paper's ultimate bound ``r1 = alpha1^{-1}(alpha2(r))`` (Lemma lem:bounded), enclosed
    from above (natural inclusion): it rests on the decrease of ``V`` outside the r-ball."""
    from etverify.bounds import Interval, natural_inclusion

    r = float(problem.r)
    return float(natural_inclusion(lambda s: problem.lyapunov.mu(s))(Interval(r, r)).upper)


def reported_ultimate_bound(res: ReachResult, problem) -> tuple[float, str]:
    """``(bound, method)``: the excursion enclosure's bound where it closed and is below
    ``r1``, else the Lyapunov bound ``r1`` (:func:`lyapunov_ultimate_bound`)."""
    lyap = lyapunov_ultimate_bound(problem)
    ub = res.ultimate
    if ub.proven and ub.bound <= lyap:
        return float(ub.bound), "excursions"
    return lyap, "lyapunov"


def covers_region(res: ReachResult) -> bool:
    """Whether the excursion enclosure covers every exit of the region's trajectories up to
    the horizon (reference times ``[phase_lo, phase_hi + horizon]``)."""
    reg, ub = res.region, res.ultimate
    return ub.theta_lo <= reg.phase_lo and ub.theta_hi >= reg.phase_hi + reg.horizon


def _floats(a) -> list:
    """A numpy array as nested lists with NaN and inf as None (JSON)."""
    a = np.asarray(a, np.float64)
    return np.where(np.isfinite(a), a, np.nan).tolist()


def reach_json(res: ReachResult, problem, reference, check: dict | None = None) -> dict:
    """The document ``DIR/reach.json`` (docs/reach.md, "Output")."""
    ub, tube, reg = res.ultimate, res.tube, res.region
    r = float(problem.r)
    r1 = float(problem.r1)
    # the excursion enclosure when it closed, else the Lyapunov bound r1 (the decrease premise)
    excursions = ub.bound if ub.proven else None
    bound, method = reported_ultimate_bound(res, problem)
    rests_on = (["the claimed L(R) bounds |gamma(xi_j) - gamma(xi)| by L_j^T |e| "
                 "(eqn:lip_gamma) and is non-decreasing",
                 "the reference's boxes (A3) hold its states"] if method == "excursions" else
                ["V does not increase while ||xt|| >= r (the decrease premise, eqn:Vdot_neg), "
                 "so V <= alpha2(r) after the first entry (Lemma lem:bounded)"])
    doc = {
        "problem": problem.name,
        "reference": reference.name,
        "trigger": "static",
        "L_policy": res.policy,
        "region": {"x0_lo": reg.x0_lo.tolist(), "x0_hi": reg.x0_hi.tolist(),
                   "phase_lo": reg.phase_lo, "phase_hi": reg.phase_hi,
                   "horizon": reg.horizon},
        "guarantee": res.guarantee,
        "premises": premise_summary(res.premise_verdicts),
        "r": r,
        "r1": r1,
        "ultimate_bound": {
            "bound": bound,
            "method": method,
            "proven": True,
            "excursions_proven": ub.proven,
            "excursion_bound": excursions,
            "over_r": None if bound is None else bound / r,
            "r1_over_bound": None if bound is None else r1 / bound,
            "covers": ("sup ||xt(t)|| over every t after the first entry into the r-ball of "
                       "every trajectory, any initial state, L_i " + res.policy
                       + ("" if method == "lyapunov" else
                          ", on excursions from exits at reference times in "
                          f"[{ub.theta_lo:g}, {ub.theta_hi:g}]"
                          + (" (every exit of the region's trajectories up to the horizon)"
                             if covers_region(res) else
                             " (not every exit of the region: a narrower --exit-times)"))),
            "covers_region": method == "lyapunov" or covers_region(res),
            "rests_on": rests_on,
            # null where the exploration was not attempted (a note says why)
            "branch_event_at_exit": finite_or_none(ub.sup_branch_a),
            "branch_no_event_at_exit": finite_or_none(ub.sup_branch_b),
            "after_events": finite_or_none(ub.sup_after_event),
            "event_cells": ub.cells, "exit_cells": ub.exit_cells, "segments": ub.segments,
            "longest_segment": ub.longest_segment,
            "largest_event_norm": finite_or_none(ub.largest_event_norm),
            "cell": ub.cell, "dtheta": ub.dtheta, "step": ub.h,
            "seconds": ub.seconds, "notes": list(ub.notes),
        },
        "settling_time": {
            "T_entry": tube.t_entry if math.isfinite(tube.t_entry) else None,
            "proven": bool(tube.complete and math.isfinite(tube.t_entry)),
            "covers": "every trajectory of the region has entered the r-ball by T_entry",
            "rests_on": "the premises (checked over the horizon) holding up to T_entry",
            "method": ("decay of W = xt^T S xt" if res.decay is not None and res.decay.proved
                       and tube.t_entry == res.decay.entry_time(r) else "lyapunov"),
        },
        # W' <= -lambda W while ||xt|| >= r (etverify/reach/_decay.py): the tube and T_entry
        # take the tighter of its bound and V's
        "decay": None if res.decay is None else res.decay.to_dict(),
        "tube": {
            "complete": bool(tube.complete), "cells": int(tube.cells),
            "t_lo": _floats(tube.t_lo), "t_hi": _floats(tube.t_hi),
            "xt_lo": _floats(tube.xt_lo), "xt_hi": _floats(tube.xt_hi),
            "xt_norm_hi": _floats(tube.xt_norm_hi),
            "event_lo": _floats(tube.event_lo), "event_hi": _floats(tube.event_hi),
        },
        "R0_max": res.R0_max,
        "seconds": res.seconds,
    }
    if check is not None:
        doc["check"] = check
    return doc
