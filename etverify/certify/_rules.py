"""Certificates of the three triggering rules over a region, as JSON-ready dicts: the static
rule's (:func:`etverify.certify.certify`), the dynamic rule's (the static bound, by
construction) and PETC's (the period ``h`` by construction, and with ``sigma_check`` a
certified period and its bracket against a falsifying search); and a sweep's observed
minimum gap against a bound (docs/certify.md, docs/theory.md section 10).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from etverify.certify import _search  # certify looked up at the call (tests replace it)
from etverify.certify._premises import premise_summary
from etverify.certify._region import Region

# Why the static certificate bounds the dynamic rule (docs/theory.md section 10), and where
# the argument stops.
DYNAMIC_BASIS = (
    "dynamic bound = the static certified bound, by construction: from the same event state "
    "(and the same L_i) the two rules hold the same control, and the dynamic rule fires only "
    "where g <= -eta/theta <= 0, i.e. where the static condition eqn:trig_con holds, so no "
    "earlier than the static rule; and its event states lie in the static certificate's set "
    "V(xt) <= V_bar, since eta >= 0 and V + eta does not increase where ||xt|| >= r: "
    "V <= V + eta <= V(xt(t_0)) <= V_bar (docs/theory.md section 10)")
DYNAMIC_GAP = (
    "the event-state argument covers every event until the trajectory first leaves the r-ball "
    "again after entering it; after such an exit V + eta <= alpha2(r) + eta(exit), which this "
    "certificate does not bound by V_bar (a bound on eta would be needed): for those events "
    "the dynamic bound rests on V <= V_bar there, not proved")


def region_dict(region: Region) -> dict:
    """The region as JSON: ``x0_lo``, ``x0_hi``, ``phase_lo``, ``phase_hi``, ``horizon``."""
    return {"x0_lo": region.x0_lo.tolist(), "x0_hi": region.x0_hi.tolist(),
            "phase_lo": region.phase_lo, "phase_hi": region.phase_hi,
            "horizon": region.horizon}


def static_certificate(problem, reference, region: Region, res, *, policy: str,
                       budget_s: float, max_rounds: int = 200) -> dict:
    """The fields of the static rule's certificate from :func:`certify`'s result ``res``
    (``T_certified`` null when a premise is FALSIFIED: ``guarantee`` ``"none"``)."""
    bound = res.T_certified if res.guarantee != "none" else None
    return {
        "problem": problem.name, "reference": reference.name, "L_policy": policy,
        "region": region_dict(region),
        "T_certified": bound, "guarantee": res.guarantee,
        "premises": premise_summary(res.premise_verdicts), "premises_assumed": res.premises,
        "T_search": res.T_certified, "T_centres": res.T_centres, "box": res.box,
        "boxes": res.boxes, "rounds": res.rounds, "converged": res.converged,
        "stopped_by": res.stopped_by, "max_rounds": int(max_rounds),
        "seconds": round(res.seconds, 3), "V_bar": res.V_bar, "R0_max": res.R0_max,
        "L0_cap": res.L0_cap.tolist(), "covers": res.covers, "notes": list(res.notes),
        "budget": float(budget_s),
        **({} if res.disturbance is None else {
            "certified_loop": "disturbed", "disturbance": res.disturbance,
            "R_w": res.disturbance["R_w"], "V_bar_w": res.disturbance["V_bar_w"]}),
        **({} if res.perturbation is None else {
            "certified_loop": "perturbed", "perturbation_bounds": res.perturbation}),
    }


def dynamic_fields(static: dict) -> dict:
    """The dynamic rule's bound: the static certificate's (see :data:`DYNAMIC_BASIS`), with
    ``guarantee`` at best ``"conditional"`` (:data:`DYNAMIC_GAP`)."""
    static_guarantee = static["guarantee"]
    guarantee = "none" if static_guarantee == "none" else "conditional"
    return {"T_certified_static": static["T_certified"], "guarantee_static": static_guarantee,
            "T_certified": static["T_certified"], "guarantee": guarantee,
            "dynamic_at_least_static": True, "dynamic_basis": DYNAMIC_BASIS,
            "dynamic_condition": DYNAMIC_GAP}


def petc_certificate(problem, reference, region: Region, spec, *, policy: str) -> dict:
    """PETC's certificate without the period check: events lie on the sample grid ``k h``,
    so every inter-event time is at least the period ``h`` (by construction)."""
    out = {
        "problem": problem.name, "reference": reference.name, "L_policy": policy,
        "region": region_dict(region),
        "trigger": {"rule": "petc", **spec.params(), "label": spec.label()},
        "T_certified": spec.period, "guarantee": "by construction",
        "T_basis": "PETC evaluates eqn:trig_con only at t = k h, so events lie on that grid "
                   "and t_{i+1} - t_i >= h",
        "period_certified": None,
    }
    if spec.sigma_check is None:
        out["period_note"] = (
            "not certified: with sigma_check = sigma (the default) eqn:trig_con leaves no room "
            "for |e| to grow between samples; give --sigma-check below sigma = "
            f"{float(problem.sigma):g} to certify a period")
    return out


def petc_period(problem, reference, region: Region, spec, *, policy: str, budget_s: float,
                rtol: float, progress: Callable[[str], None] | None = None,
                max_rounds: int = 200) -> dict:
    """The certified PETC period for ``spec.sigma_check`` (:func:`certify` with
    ``sigma_check``): the largest ``h`` found for which checking eqn:trig_con with
    ``sigma_check`` at the samples keeps eqn:Vdot_neg with ``sigma`` between them."""
    res = _search.certify(problem, reference, region, policy=policy, budget_s=budget_s,
                          rtol=rtol, progress=progress, sigma_check=spec.sigma_check,
                          max_rounds=max_rounds)
    period = res.T_certified if res.guarantee != "none" else None
    out = {"period_certified": period, "period_guarantee": res.guarantee,
           "period_covers": res.covers, "period_condition": list(res.notes),
           "premises": premise_summary(res.premise_verdicts),
           "period_search": res.T_certified, "period_centres": res.T_centres, "box": res.box,
           "boxes": res.boxes, "rounds": res.rounds, "converged": res.converged,
           "stopped_by": res.stopped_by, "max_rounds": int(max_rounds),
           "seconds": round(res.seconds, 3), "V_bar": res.V_bar, "R0_max": res.R0_max,
           "period_within_certified": bool(period is not None and spec.period <= period)}
    if period == 0.0 and res.T_centres > 0:
        out["period_note"] = (f"no positive period certified in {res.rounds} rounds of the "
                              f"budget {budget_s:g} s (the first boxes are too wide): raise "
                              "--budget")
    elif period == 0.0:
        why = ("; the note below says why" if any(note.startswith("period 0:")
                                                 for note in res.notes) else "")
        out["period_note"] = ("no positive period: the bound at the boxes' centres is 0 as "
                              "well, so no period holds at single sample states of the set "
                              f"(a larger budget does not help{why})")
    return out


def period_bracket(found, period: float) -> dict:
    """The bracket ``[certified, falsified]`` of a PETC period from the result ``found`` of
    :func:`etverify.falsify.falsify_period` (its witness, if any, under ``period_witness``
    without the replay command)."""
    out = {
        "period_falsified": found.period_falsified,
        "period_bracket": [period, found.period_falsified],
        "period_bracket_ratio": (found.period_falsified / period
                                 if found.period_falsified is not None else None),
        "period_passed": found.period_passed,
        "period_trials": [{"period": h_, "decrease_margin_max": m} for h_, m in found.trials],
        "decrease_tolerance": found.tolerance, "falsify_seconds": round(found.seconds, 3)}
    w = found.witness
    if w is not None:
        out["period_witness"] = {
            "x0": w.x0.tolist(), "phase": w.phase, "decrease_margin": w.value,
            "t": w.details.get("t_decrease_margin_max")}
    return out


def sweep_fields(sweep: str, table: dict, T: float, bound, tol: float = 0.0) -> dict:
    """A sweep's observed minimum gap (``table``: :func:`etverify.sweep.load_sweep`'s
    trajectories with ``x0`` stacked) against the bound ``T`` (``bound``: None when no bound is
    given), and the trajectory that breaks it (by more than ``tol`` s)."""
    gaps = table["min_inter_event"]
    finite = np.isfinite(gaps)
    observed = float(np.min(gaps[finite])) if np.any(finite) else math.inf
    out = {"sweep": str(sweep), "sweep_trajectories": int(len(gaps)),
           "observed_min": observed if math.isfinite(observed) else None,
           "ratio": observed / T if T > 0 and math.isfinite(observed) else None,
           "sound_on_sweep": bool(observed >= T - tol and bound is not None)}
    if observed < T - tol:
        i = int(np.argmin(np.where(finite, gaps, np.inf)))
        out["counterexample"] = {
            "trajectory": i, "x0": table["x0"][i].tolist(), "phase": float(table["phase"][i]),
            "event_index": int(table["min_inter_event_index"][i]), "gap": float(gaps[i])}
    return out


def certificate(problem, reference, region: Region, *, trigger=None, policy: str = "adaptive",
                budget_s: float = 300.0, rtol: float = 0.04,
                progress: Callable[[str], None] | None = None, max_rounds: int = 200,
                disturbance=None, noise=None, delay=None):
    """The certificate of the triggering rule ``trigger`` (a
    :class:`~etverify.loop.TriggerSpec`; None: the static rule) over ``region``, as
    ``etverify certify --json`` prints it: the static rule's bound (:func:`certify`), the
    dynamic rule's (the static bound, ``guarantee`` at best ``"conditional"``) or PETC's
    (``T_certified = h`` by construction; with ``sigma_check`` also ``period_certified``).
    ``disturbance`` (``w_max``): the static rule's bound under an additive disturbance
    ``E w``, ``|w_j| <= w_max,j`` (:func:`certify`'s ``disturbance``; ``certified_loop``
    ``"disturbed"``, ``disturbance``, ``R_w``, ``V_bar_w``). ``noise`` (a
    :class:`~etverify.certify.NoiseBound` or the bounds alone), ``delay`` (``Delta_max``): the
    bound under measurement noise and a transmission delay (:func:`certify`'s;
    ``certified_loop`` ``"perturbed"``, ``perturbation_bounds``).
    Returns a :class:`~etverify._result.Certificate` (a dict with ``verdicts``,
    ``to_json()``)."""
    from etverify._result import Certificate
    from etverify.loop import TriggerSpec

    spec = trigger or TriggerSpec()
    if isinstance(reference, str):
        reference = problem.reference(reference)
    region = region.validated(problem.n)
    for field, value in (("disturbance", disturbance), ("noise", noise), ("delay", delay)):
        if value is not None and spec.rule != "static":
            from etverify.errors import InputError

            raise InputError(field, f"the static rule (certify under a {field})", spec.rule)
    if spec.rule == "petc":
        out = petc_certificate(problem, reference, region, spec, policy=policy)
        if spec.sigma_check is not None:
            out.update(petc_period(problem, reference, region, spec, policy=policy,
                                   budget_s=budget_s, rtol=rtol, progress=progress,
                                   max_rounds=max_rounds))
        return Certificate(out)
    kw = {k: v for k, v in (("disturbance", disturbance), ("noise", noise), ("delay", delay))
          if v is not None}
    res = _search.certify(problem, reference, region, policy=policy, budget_s=budget_s,
                          rtol=rtol, progress=progress, max_rounds=max_rounds, **kw)
    out = static_certificate(problem, reference, region, res, policy=policy,
                             budget_s=budget_s, max_rounds=max_rounds)
    out["trigger"] = {"rule": spec.rule, **spec.params(), "label": spec.label()}
    if spec.rule == "dynamic":
        out.update(dynamic_fields(out))
    return Certificate(out)
