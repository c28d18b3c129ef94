"""The ``bounds`` report: the bracket and verdict of the claimed ``L(R)`` (eqn:lip_gamma) over
radii up to ``R``, the constants of the proofs of Theorems 1-3 and their inter-execution time
bounds ``T``, and optionally the (A1) decrease check, as one JSON-ready dict.

Defaults: ``R = ||xt(0)||`` of the problem's initial state (``max(.., r)``); the claim is also
checked at radii geometrically spaced down to ``1e-3 R``, since ``L(R)`` is claimed for every
radius the trigger may meet. The W-part of ``S(R)`` is the reference's own trajectory over
``phases`` and ``horizon`` (``reference_set="ball"`` with ``d``, and ``"box"`` are options).
"""

from __future__ import annotations

import dataclasses
import math
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from etverify._result import BoundsReport, finite_or_none
from etverify.bounds._constants import closed_loop_jumps, compute_constants, initial_radius
from etverify.bounds._lipschitz import lipschitz_jumps
from etverify.bounds._lipschitz_verdict import DEFAULT_BUDGET_S, ROUNDING_RTOL, decide_radii
from etverify.bounds._refset import ReferenceSet
from etverify.bounds._theorems import (
    decrease_check,
    smallest_admissible_r,
    theorem1_T,
    theorem2_T,
    theorem3_T,
)
from etverify.errors import InputError
from etverify.problem import check_finite_at_reference, check_reference_box
from etverify.verdicts import jsonable


def reference_set_from(reference_set="trajectory", d=None, phases=None,
                       horizon=None) -> ReferenceSet:
    """The :class:`ReferenceSet` of the options (``phases``: ``(lo, hi)`` or ``"LO:HI"``)."""
    if isinstance(reference_set, ReferenceSet):
        return reference_set.validated()
    if isinstance(phases, str):
        parts = phases.split(":")
        try:
            phases = tuple(float(x) for x in parts)
        except ValueError:
            phases = None
        if phases is None or len(phases) != 2:
            raise InputError("--phases", "LO:HI, two numbers with LO <= HI", ":".join(parts))
    kw = {"kind": reference_set, "d": d}
    if phases is not None:
        kw["phases"] = tuple(phases)
    if horizon is not None:
        kw["horizon"] = float(horizon)
    return ReferenceSet(**kw).validated()


def bounds_report(problem, reference, R=None, *, reference_set="trajectory", radii=12,
                   rtol=1e-2, decrease=False, d=None, phases=None, horizon=None,
                   budget_s=DEFAULT_BUDGET_S, keep_kernels=True) -> BoundsReport:
    """Everything ``etverify bounds`` reports, as a JSON-ready dict (module docstring): a
    :class:`BoundsReport` (``verdicts``, ``to_json()``; ``report["verdict"]`` as in the JSON).
    ``reference``: a :class:`Reference` or the name of one of the problem's.
    ``reference_set``: a :class:`ReferenceSet` or a kind name, with ``d``, ``phases``,
    ``horizon`` for it.
    ``keep_kernels``: False for a one-off call (the command): the constants' big kernels are
    dropped once used (``compute_constants``); a sweep keeps them for its theorem stage."""
    t0 = time.perf_counter()
    if isinstance(reference, str):
        reference = problem.reference(reference)
    spec = reference_set_from(reference_set, d, phases, horizon)
    R = initial_radius(problem, reference) if R is None else float(R)
    if not (np.isfinite(R) and R > 0):
        raise InputError("R", "a finite number > 0", R)
    if not (math.isfinite(budget_s) and budget_s > 0):
        raise InputError("--budget", "a finite number of seconds > 0", budget_s)
    # before the constants start beside the verdict: a reference outside its box (A3), then
    # a NaN controller at its states, is one line at once
    check_reference_box(problem, reference, float(spec.phases[0]),
                        float(spec.phases[1]) + float(spec.horizon))
    check_finite_at_reference(problem, reference, float(spec.phases[0]),
                              float(spec.phases[1]) + float(spec.horizon))
    radii_list = list(np.geomspace(1e-3 * R, R, max(int(radii), 1))) if radii > 1 else [R]
    radii_list[-1] = R
    jumps = reference.has_jumps

    def constants_and_r_min():
        k = compute_constants(problem, reference, R, rtol=rtol, keep_kernels=keep_kernels)
        return (k, smallest_admissible_r(problem, reference, R, theorem=3) if jumps else None,
                smallest_admissible_r(problem, reference, R, theorem=2))

    # The constants beside the L(R) verdict: both are mostly XLA compilation, which is
    # single-threaded, so on two cores they overlap.
    with ThreadPoolExecutor(max_workers=1) as pool:
        constants = pool.submit(constants_and_r_min)
        # the verdicts at the smaller radii; only R's certified L is reported
        over_radii, parts = decide_radii(problem, reference, radii_list, reference_set=spec,
                                         budget_s=budget_s, rtol=rtol, bracket_all=False)
        k, rmin, rmin2 = constants.result()
    at_R = parts[-1]
    verdict = over_radii.status
    counterexample = over_radii.evidence.get("counterexample")
    ev_R = at_R.evidence

    n = problem.n
    T1 = None if jumps else theorem1_T(k)
    T2 = theorem2_T(k, n)
    T3 = theorem3_T(k, n) if jumps else None
    claimed = np.asarray(ev_R["L_claimed"])
    certified = np.asarray(ev_R["L_certified"], np.float64)
    ratio = claimed / np.maximum(certified, 1e-300)
    # the same theorems if the trigger used the certified L (L0 = L_certified(R0))
    k_cert = dataclasses.replace(k, L0=certified)
    T_cert = (theorem3_T(k_cert, n) if jumps else theorem1_T(k_cert))["T"]
    out = {
        "problem": problem.name,
        "reference": reference.name,
        "R": R,
        "reference_set": {**spec.to_dict(), "description": ev_R["reference_set"]},
        "set_covered": ev_R["set"],
        "L_sampled": ev_R["L_sampled"],
        "L_certified": certified,
        "L_claimed": claimed,
        "L_claimed_over_certified": ratio,
        "verdict": verdict,
        "verdict_at_R": at_R.status,
        "verdict_over_radii": {"radii": radii_list, "statuses": [p.status for p in parts]},
        "rounding_rtol": ROUNDING_RTOL,
        "within_rounding": sorted({j for p in parts for j in p.evidence["within_rounding"]}),
        "undecided": over_radii.evidence["undecided"],
        "hint": over_radii.evidence.get("hint"),
        "budget_s": float(budget_s),
        "counterexample": counterexample,
        "constants": k.to_dict(),
        "T_theorem1": None if T1 is None else finite_or_none(T1["T"]),
        "theorem1": T1 if T1 is not None else {"applies": False,
                                               "why": "v jumps: (A4) does not hold"},
        "T_theorem2": finite_or_none(T2["T"]),
        "theorem2": T2,
        "r_min_theorem2": rmin2["r_min"],
        "T_with_L_certified": finite_or_none(T_cert),
    }
    steps = {"f(x, gamma(xi)) in xi": list(lipschitz_jumps(problem)),
             "G(xi) in xi": list(closed_loop_jumps(problem, reference))}
    if any(steps.values()):  # where the Jacobian bounds (L, P1, P2) are void
        out["may_jump"] = {k: v for k, v in steps.items() if v}
    if jumps:
        out["T_theorem3"] = finite_or_none(T3["T"])
        out["theorem3"] = T3
        out["r_min"] = rmin["r_min"]
        out["r_min_sampled"] = rmin["r_min_sampled"]
    if decrease:
        dec = decrease_check(problem, reference, R, reference_set=spec, max_boxes=100_000)
        out["decrease_A1"] = dec.to_dict()
    out["seconds"] = time.perf_counter() - t0
    return BoundsReport(jsonable(out))
