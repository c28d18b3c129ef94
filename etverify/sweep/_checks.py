"""The checks (a)-(e) of a sweep, each a :class:`~etverify.verdicts.Verdict` with its evidence.

A FALSIFIED verdict names the trajectory, the event index and time, and the ``etverify
simulate`` command that replays it (:func:`replay_command`); :func:`locators` replay one
trajectory to find where (b) or (c) fails.
"""

from __future__ import annotations

import numpy as np

from etverify.sweep._bounds import TheoremT
from etverify.sweep._config import SweepConfig
from etverify.verdicts import FALSIFIED, UNKNOWN, VERIFIED, Verdict

CHECK_NAMES = ("a_inter_event_T", "b_ultimate_bound", "c_decrease", "d_no_accumulation",
               "e_no_divergence")


# ================================================================================== checks


def replay_command(cfg: SweepConfig, x0, phase, constant_L: bool = False,
                   max_events: int | None = None, trigger: str | None = None) -> str:
    """The ``etverify simulate`` command that replays one trajectory of the sweep (with the
    checked rule, or ``trigger``, one of the compared rules)."""
    parts = ["etverify simulate", f"--problem {cfg.problem}", f"--reference {cfg.reference}"]
    if cfg.sigma is not None:
        parts.append(f"--sigma {cfg.sigma!r}")
    if cfg.r is not None:
        parts.append(f"--r {cfg.r!r}")
    if cfg.gain is not None:
        parts.append("--gain=" + ",".join(repr(float(g)) for g in cfg.gain))
    parts.append("--x0=" + ",".join(repr(float(v)) for v in x0))
    parts.append(f"--phase {float(phase)!r}")
    if constant_L or cfg.L_policy == "constant":
        parts.append("--constant-L")
    parts += cfg.trigger_spec(trigger).flags()
    if cfg.horizon != 10.0:
        parts.append(f"--horizon {cfg.horizon!r}")
    if cfg.step != 1e-3:
        parts.append(f"--step {cfg.step!r}")
    me = cfg.max_events if max_events is None else max_events
    parts.append(f"--max-events {me}")
    parts += ["--json", "--events"]
    return " ".join(parts)


def _trajectory_evidence(cfg, x0s, phases, i, **extra) -> dict:
    ev = {"trajectory": int(i), "x0": [float(v) for v in x0s[i]], "phase": float(phases[i])}
    ev.update(extra)
    ev["replay"] = replay_command(cfg, x0s[i], phases[i])
    return ev


def stopped_early(cfg, res) -> dict | None:
    """The trajectories that stopped before the horizon (the event cap, the engine's
    iteration cap, divergence): ``{"count", "of", "earliest_t_end", "trajectory", "why"}``, or
    None when every one reached it. A verdict covers only the time simulated."""
    t_end = np.asarray(res["t_end"], np.float64)
    early = ~(t_end >= cfg.horizon * (1 - 1e-9))
    if not np.any(early):
        return None
    i = int(np.argmin(np.where(early, t_end, np.inf)))
    why = ("the event cap max_events" if bool(res["overflow"][i]) else
           "the engine's iteration cap" if bool(res["truncated"][i]) else
           "divergence" if bool(res["diverged"][i]) else "a stop of the engine")
    return {"count": int(np.sum(early)), "of": int(len(t_end)),
            "earliest_t_end": float(t_end[i]), "trajectory": i, "why": why}


def stopped_early_note(info: dict, horizon: float) -> str:
    """One sentence: how many trajectories stopped before the horizon, and the earliest."""
    return (f"{info['count']} of {info['of']} trajectories stopped before the horizon "
            f"{horizon:g} s (the earliest at t = {info['earliest_t_end']:.4g} s, trajectory "
            f"{info['trajectory']}, on {info['why']}): the verdicts cover only the time "
            "simulated")


def _scope(cfg, N, res=None) -> str:
    early = None if res is None else stopped_early(cfg, res)
    span = f"over [0, {cfg.horizon:g}] s" if early is None else (
        f"over the time simulated, [0, t_end] of each: {stopped_early_note(early, cfg.horizon)}")
    return (f"the {N} sampled trajectories (x0 {cfg.x0_sampling}, phases "
            f"{cfg.phase_sampling}, seed {cfg.seed}) at every RK4 step point (h = {cfg.step:g} s) "
            f"and located event {span}; a numerical simulation, not an enclosure")


# What the theory says of each check for the rules other than the static one (docs/theory.md
# section 10), in the check's evidence.
_RULE_NOTES = {
    ("a", "dynamic"): "the static rule's T bounds the dynamic rule's inter-event times too: "
                      "from the same event state it fires no earlier; proved for the events up "
                      "to the first exit from the r-ball after an entry, where V may leave the "
                      "set T is computed on (docs/theory.md section 10)",
    ("b", "dynamic"): "not implied by the theory for the dynamic rule: V + eta, not V, "
                      "decreases, and V may exceed alpha2(r) by eta after leaving the r-ball; "
                      "an observation",
    ("b", "petc"): "not implied by the theory for PETC (eqn:Vdot_neg is not guaranteed between "
                   "samples); an observation",
    ("c", "dynamic"): "the dynamic rule's decrease is that of V + eta: (V + eta)' + (1 - sigma) "
                      "alpha3 <= 0 (docs/theory.md section 10); V alone need not decrease",
    ("c", "petc"): "PETC checks eqn:trig_con only at the samples t = k h: eqn:Vdot_neg between "
                   "them is not guaranteed and may rightly fail for a long period; checked on "
                   "the sample intervals that start with ||xt|| >= r after t_0 (what a PETC "
                   "period can guarantee, etverify certify --trigger petc --sigma-check); the "
                   "intervals that start inside the r-ball, where e is stale when the "
                   "trajectory leaves it, are reported apart (exit_intervals)",
}


def _rule(cfg) -> str:
    return getattr(cfg, "trigger", "static")


# ... and under a perturbation (docs/theory.md section 11)
_PERTURBATION_NOTES = {
    "a": "not checked: the theorems' T bounds the unperturbed loop",
    "b": "against r1_w = mu(max(r, rho_w)) under an additive disturbance; with noise or a "
         "delay the theory gives no bound and r1 is an observation",
    "c": "the input-to-state decrease Vdot + (1 - sigma) alpha3 - gamma(xt) <= 0 under an "
         "additive disturbance; with noise or a delay an observation",
}


def _noted(ev: dict, check: str, cfg) -> dict:
    note = _RULE_NOTES.get((check, _rule(cfg)))
    if note:
        ev["rule_note"] = note
    if any(getattr(cfg, k, None) is not None for k in ("disturbance", "noise", "delay")) \
            and check in _PERTURBATION_NOTES:
        ev["perturbation_note"] = _PERTURBATION_NOTES[check]
    ev["trigger"] = cfg.trigger_spec().label()
    return ev


def check_inter_event(cfg, res: dict, Tt: TheoremT, x0s, phases, event_tol: float) -> Verdict:
    """(a) every observed inter-event time >= the theorem's T for that trajectory.

    The dynamic rule is checked against the same T (its inter-event times are at least the
    static rule's from the same event state, docs/theory.md section 10); PETC against its
    period (:func:`check_inter_event_period`): the theorem's T does not bound it."""
    if _rule(cfg) == "petc":
        return check_inter_event_period(cfg, res, x0s, phases, event_tol)
    name = "(a) inter-event times >= T (eqn:T_case1 / eqn:T_case3)"
    if _rule(cfg) == "dynamic":
        name += ", dynamic rule (section 10)"
    if Tt.status != "ok":
        return Verdict(UNKNOWN, name, _noted({"reason": Tt.reason or Tt.status,
                                              "theorem": Tt.theorem, "detail": Tt.evidence},
                                             "a", cfg))
    gap = res["min_inter_event"]
    T = Tt.T
    has_gap = np.isfinite(gap)
    tol = 4 * event_tol
    ratio = np.where(has_gap & (T > 0), gap / T, np.inf)
    fail = has_gap & (gap < T - tol)
    close = has_gap & ~fail & (gap < T)
    ev = {"scope": _scope(cfg, len(gap), res), "theorem": Tt.theorem,
          "trajectories_with_gaps": int(np.sum(has_gap)),
          "T_min": float(np.nanmin(T)) if np.any(np.isfinite(T)) else None,
          "T_max": float(np.nanmax(T)) if np.any(np.isfinite(T)) else None,
          "observed_min_gap": float(np.min(gap[has_gap])) if np.any(has_gap) else None,
          "T_method": Tt.evidence.get("method")}
    _noted(ev, "a", cfg)
    finite_ratio = ratio[np.isfinite(ratio)]
    bracket = (float(np.min(finite_ratio)) if finite_ratio.size else None, None)
    if np.any(fail):
        i = int(np.argmin(np.where(fail, ratio, np.inf)))
        ev.update(violations=int(np.sum(fail)), counterexample=_trajectory_evidence(
            cfg, x0s, phases, i, event_index=int(res["min_inter_event_index"][i]),
            event_time=float(res["min_inter_event_time"][i]), gap=float(gap[i]),
            T=float(T[i])))
        return Verdict(FALSIFIED, name, ev, bracket)
    no_T = has_gap & ~np.isfinite(T)
    if np.any(no_T):
        i = int(np.argmax(no_T))
        ev["reason"] = (f"{int(np.sum(no_T))} trajectories have no T: {Tt.reason}")
        ev["example_without_T"] = _trajectory_evidence(cfg, x0s, phases, i,
                                                       xt_at_t0=float(res["xt_at_t0"][i]))
        return Verdict(UNKNOWN, name, ev, bracket)
    if np.any(close):
        ev["within_event_tolerance"] = int(np.sum(close))
        return Verdict(UNKNOWN, name, ev, bracket)
    return Verdict(VERIFIED, name, ev, bracket)


def check_inter_event_period(cfg, res: dict, x0s, phases, event_tol: float) -> Verdict:
    """(a) for PETC: every inter-event time >= the period ``h`` (events lie on the sample grid
    ``t = k h``; a check of the engine, true by construction). The theorem's T is no bound
    here: between samples eqn:Vdot_neg is not guaranteed, so the event states may leave the
    set the theorem's T is computed on."""
    h = float(cfg.trigger_spec().period)
    name = f"(a) inter-event times >= the period h = {h:g} s (PETC: events on the sample grid)"
    gap = res["min_inter_event"]
    has_gap = np.isfinite(gap)
    tol = 4 * event_tol
    fail = has_gap & (gap < h - tol)
    ev = {"scope": _scope(cfg, len(gap), res), "period": h,
          "trajectories_with_gaps": int(np.sum(has_gap)),
          "observed_min_gap": float(np.min(gap[has_gap])) if np.any(has_gap) else None,
          "theorem_T": "not a bound for PETC: eqn:Vdot_neg is not guaranteed between samples, "
                       "so event states may leave the set the theorem's T is computed on",
          "trigger": cfg.trigger_spec().label()}
    bracket = (ev["observed_min_gap"], h)
    if np.any(fail):
        i = int(np.argmin(np.where(fail, gap, np.inf)))
        ev.update(violations=int(np.sum(fail)), counterexample=_trajectory_evidence(
            cfg, x0s, phases, i, event_index=int(res["min_inter_event_index"][i]),
            event_time=float(res["min_inter_event_time"][i]), gap=float(gap[i]), period=h))
        return Verdict(FALSIFIED, name, ev, bracket)
    if not np.any(has_gap):
        ev["reason"] = "no trajectory has two events"
        return Verdict(UNKNOWN, name, ev, bracket)
    return Verdict(VERIFIED, name, ev, bracket)


def check_ultimate_bound(cfg, res, r1: float, x0s, phases, locate=None) -> Verdict:
    """(b) ||xt(t)|| <= r1 for all t after the first entry into the r-ball (Lemma lem:bounded)."""
    name = "(b) ultimate bound ||xt|| <= r1 after entry (Lemma lem:bounded)"
    entered = np.isfinite(res["t_first_entry"])
    xt_max = res["xt_max_after_entry"]
    tol = 1e-9 * r1
    fail = entered & (xt_max > r1 + tol)
    close = entered & ~fail & (xt_max > r1)
    N = len(entered)
    mx = float(np.nanmax(xt_max)) if np.any(entered) else None
    if _rule(cfg) != "static":
        name += f", {_rule(cfg)} rule: an observation"
    ev = _noted({"scope": _scope(cfg, N, res), "r1": r1, "entered": int(np.sum(entered)),
                 "never_entered": int(N - np.sum(entered)), "xt_max_after_entry": mx}, "b", cfg)
    bracket = (mx, r1)
    if np.any(fail):
        i = int(np.argmax(np.where(fail, xt_max, -np.inf)))
        extra = {"xt_max_after_entry": float(xt_max[i]),
                 "t_first_entry": float(res["t_first_entry"][i])}
        if locate is not None:
            extra.update(locate(i, r1))
        if extra.pop("within_locator_resolution", False):
            # the largest excess is an event point within the locator's resolution: every
            # excess is at most that large, so none is resolved by the simulation
            ev.update(within_tolerance=int(np.sum(fail | close)),
                      reason=f"||xt|| exceeds r1 by at most {float(xt_max[i]) - r1:.3g}, at "
                             f"located events, within the event locator's resolution "
                             f"({extra['locator_resolution']:.3g}: the rate of ||xt|| times "
                             f"event_tol)",
                      example=_trajectory_evidence(cfg, x0s, phases, i, **extra))
            return Verdict(UNKNOWN, name, ev, bracket)
        ev.update(violations=int(np.sum(fail)),
                  counterexample=_trajectory_evidence(cfg, x0s, phases, i, **extra))
        return Verdict(FALSIFIED, name, ev, bracket)
    if not np.all(entered):
        i = int(np.argmax(~entered))
        ev["reason"] = (f"{N - int(np.sum(entered))} of {N} trajectories never entered the "
                        f"r-ball within the horizon {cfg.horizon:g} s: the bound is unobserved "
                        "there")
        ev["example_not_entered"] = _trajectory_evidence(cfg, x0s, phases, i)
        return Verdict(UNKNOWN, name, ev, bracket)
    if np.any(close):
        ev["within_tolerance"] = int(np.sum(close))
        return Verdict(UNKNOWN, name, ev, bracket)
    return Verdict(VERIFIED, name, ev, bracket)


def decrease_tolerance(problem) -> float:
    """Check (c)'s rounding tolerance on the decrease margin, ``1e-9 alpha3(r)``."""
    import jax.numpy as jnp

    return 1e-9 * float(problem.lyapunov.alpha3(jnp.asarray(float(problem.r))))


def check_decrease(cfg, res, problem, x0s, phases, locate=None) -> Verdict:
    """(c) Vdot <= -(1 - sigma) alpha3(||xt||) wherever ||xt|| >= r, at every step point
    (eqn:Vdot_neg); for the dynamic rule ``(V + eta)' <= -(1 - sigma) alpha3`` (the engine's
    margin is then that of ``V + eta``, docs/theory.md section 10); for PETC eqn:Vdot_neg at
    every step point between the samples, which a long period may rightly falsify.

    ``locate(i, tol)`` (optional) replays trajectory ``i`` to bracket the first violation."""
    name = "(c) decrease Vdot <= -(1-sigma) alpha3(||xt||) where ||xt|| >= r (eqn:Vdot_neg)"
    if _rule(cfg) == "dynamic":
        name = ("(c) decrease (V + eta)' <= -(1-sigma) alpha3(||xt||) where ||xt|| >= r "
                "(dynamic rule, docs/theory.md section 10)")
    elif _rule(cfg) == "petc":
        name += (f", PETC ({cfg.trigger_spec().label()}) at every step point of the sample "
                 "intervals that start outside the r-ball")
    margin = res["decrease_margin_max"]
    tol = decrease_tolerance(problem)
    seen = np.isfinite(margin)
    fail = seen & (margin > tol)
    close = seen & ~fail & (margin > 0)
    ev = {"scope": _scope(cfg, len(margin), res), "max_margin": float(np.max(margin[seen]))
          if np.any(seen) else None, "tolerance": tol,
          "trajectories_checked": int(np.sum(seen))}
    _noted(ev, "c", cfg)
    if _rule(cfg) == "petc" and "decrease_margin_max_exit" in res:
        ex = np.asarray(res["decrease_margin_max_exit"])
        ex_seen = np.isfinite(ex)
        ev["exit_intervals"] = {
            "trajectories_with_points": int(np.sum(ex_seen)),
            "trajectories_above_tolerance": int(np.sum(ex_seen & (ex > tol))),
            "max_margin": float(np.max(ex[ex_seen])) if np.any(ex_seen) else None,
            "note": "sample intervals that start inside the r-ball and leave it: not covered "
                    "by a PETC guarantee (an observation)"}
    bracket = (ev["max_margin"], 0.0)
    if np.any(fail):
        i = int(np.argmax(np.where(fail, margin, -np.inf)))
        extra = {"margin": float(margin[i])}
        if locate is not None:
            extra.update(locate(i, tol))
        ev.update(violations=int(np.sum(fail)),
                  counterexample=_trajectory_evidence(cfg, x0s, phases, i, **extra))
        return Verdict(FALSIFIED, name, ev, bracket)
    if not np.any(seen):
        ev["reason"] = "no step point with ||xt|| >= r after t_0"
        return Verdict(UNKNOWN, name, ev, bracket)
    if np.any(close):
        # A margin this small is the rounding of an equality the theory allows: the dynamic
        # rule's (V + eta)' + (1 - sigma) alpha3 = Vdot + alpha3 at t_0 (e = 0, eta = 0) is 0
        # where V's decrease is tight (docs/theory.md section 10).
        ev["within_rounding"] = int(np.sum(close))
        ev["rounding_note"] = (f"{int(np.sum(close))} trajectories with margins in (0, "
                               f"{tol:.3g}]: at the rounding of the margin's evaluation "
                               "(1e-9 alpha3(r)), counted as holding")
    return Verdict(VERIFIED, name, ev, bracket)


def check_accumulation(cfg, res, x0s, phases) -> Verdict:
    """(d) no accumulation of events: the event cap is never reached."""
    name = "(d) no accumulation (event cap max_events never reached)"
    over = res["overflow"].astype(bool)
    trunc = res["truncated"].astype(bool)
    ev = {"scope": _scope(cfg, len(over), res), "max_events": cfg.max_events,
          "overflow": int(np.sum(over)), "truncated": int(np.sum(trunc)),
          "max_n_events": int(np.max(res["n_events"]))}
    if np.any(over):
        i = int(np.argmax(over))
        ev["counterexample"] = _trajectory_evidence(
            cfg, x0s, phases, i, event_index=int(res["n_events"][i]),
            event_time=float(res["t_end"][i]),
            min_gap=float(res["min_inter_event"][i]))
        return Verdict(FALSIFIED, name, ev, (int(np.max(res["n_events"])), cfg.max_events))
    if np.any(trunc):
        i = int(np.argmax(trunc))
        ev["reason"] = "the engine's iteration cap stopped some trajectories before the horizon"
        ev["example"] = _trajectory_evidence(cfg, x0s, phases, i, t_end=float(res["t_end"][i]))
        return Verdict(UNKNOWN, name, ev)
    return Verdict(VERIFIED, name, ev, (int(np.max(res["n_events"])), cfg.max_events))


def check_divergence(cfg, res, x0s, phases) -> Verdict:
    """(e) no divergence: every state stays finite and below the engine's divergence bound."""
    name = "(e) no divergence"
    div = res["diverged"].astype(bool) | ~np.all(np.isfinite(res["x_final"]), axis=1)
    trunc = res["truncated"].astype(bool) & ~div
    ev = {"scope": _scope(cfg, len(div), res), "diverged": int(np.sum(div)),
          "truncated": int(np.sum(trunc)), "max_xt_final": float(np.nanmax(res["xt_final"]))}
    if np.any(div):
        i = int(np.argmax(div))
        ev["counterexample"] = _trajectory_evidence(
            cfg, x0s, phases, i, event_index=int(res["n_events"][i]),
            event_time=float(res["t_end"][i]))
        return Verdict(FALSIFIED, name, ev)
    if np.any(trunc):
        i = int(np.argmax(trunc))
        ev["reason"] = "some trajectories stopped (iteration cap) before the horizon"
        ev["example"] = _trajectory_evidence(cfg, x0s, phases, i, t_end=float(res["t_end"][i]))
        return Verdict(UNKNOWN, name, ev)
    return Verdict(VERIFIED, name, ev)


# ============================================================================ localization


def locators(problem, reference, engine_cfg, x0s, phases):
    """Functions that replay one trajectory (of ``x0s``, ``phases``, with ``engine_cfg``) to
    find where (b) or (c) fails: time and event."""
    from etverify.engine import simulate

    def replay(i, horizon=None, trace=0):
        c = engine_cfg._replace(trace_length=trace)
        if horizon is not None:
            c = c._replace(horizon=float(horizon))
        return simulate(problem, reference, x0s[i:i + 1], phases[i:i + 1], c,
                        signal_index=[i])  # (a perturbed loop's signals: trajectory i's)

    def locate_bound(i, r1):
        first = replay(i)
        length = int(first.n_steps[0]) + int(first.n_events[0]) + 8
        ro = replay(i, trace=length)
        m = int(ro.trace_count[0])
        t, xt, is_ev = ro.trace_t[0, :m], ro.trace_xt[0, :m], ro.trace_event[0, :m]
        t_entry = float(ro.t_first_entry[0])
        bad = np.nonzero((t > t_entry) & (xt > r1 * (1 + 1e-9)))[0]
        if not bad.size:
            return {"note": "the replay did not show the excursion at its trace points"}
        # A located event is the state at the right end of its bracket (width event_tol),
        # still under the old control: it reads past the true crossing by up to the rate of
        # ||xt|| times event_tol. An exit from the r-ball fires at ||xt|| = r, and r = r1
        # where alpha1 = alpha2 (V = c ||xt||^2, any V for n = 1): such an exit reads as an
        # excess of that size, which the simulation cannot resolve.
        prev = np.maximum(bad - 1, 0)
        rate = np.abs(xt[bad] - xt[prev]) / np.maximum(t[bad] - t[prev], 1e-300)
        resolution = 1e-9 * r1 + 2.0 * engine_cfg.event_tol * rate
        unresolved = bool(np.all(is_ev[bad] & (xt[bad] - r1 <= resolution)))
        j = int(bad[0])
        return {"within_locator_resolution": unresolved,
                "locator_resolution": float(np.max(resolution)),
                "violation_time": float(t[j]), "xt_at_violation": float(xt[j]),
                "event_index": int(np.sum(is_ev[:j + 1])) - 1,
                "event_time": float(t[np.nonzero(is_ev[:j + 1])[0][-1]])
                if np.any(is_ev[:j + 1]) else None}

    def locate_decrease(i, iterations=12, tol=0.0):
        # decrease_margin_max over [0, H] is non-decreasing in H: bisection on the horizon.
        lo, hi = 0.0, engine_cfg.horizon
        for _ in range(iterations):
            mid = 0.5 * (lo + hi)
            if float(replay(i, horizon=mid).decrease_margin_max[0]) > tol:
                hi = mid
            else:
                lo = mid
        ro = replay(i)  # event times as the full replay command shows them
        times = ro.event_times[0][np.isfinite(ro.event_times[0])]
        before = times[times <= hi]
        return {"violation_time_bracket": [lo, hi],
                "event_index": len(before) - 1,
                "event_time": float(before[-1]) if before.size else None}

    return locate_bound, locate_decrease
