"""``etverify bounds``: the bracket and verdict of ``L(R)``, the proofs' constants, and ``T``.

``etverify bounds --problem spring --reference case1 [--R R] [--json]`` prints a short report
and, as the last line of stdout, one JSON object with at least ``L_sampled``, ``L_certified``,
``L_claimed``, ``verdict``, ``T_theorem1`` (null where Theorem 1 does not apply, i.e. a jumping
input), ``T_theorem3`` (for an input with jumps) and ``r_min`` (where Theorem 3 applies).

Defaults: ``R = ||xt(0)||`` of the problem's initial state (``max(.., r)``); the claim is also
checked at radii geometrically spaced down to ``1e-3 R``, since ``L(R)`` is claimed for every
radius the trigger may meet. The W-part of ``S(R)`` is the reference's own trajectory over
``--phases`` and ``--horizon`` (``--reference-set ball --d D`` and ``box`` are options), named
in the text and the JSON and used by every premise check (``--decrease`` too). The verdict is
refined until it decides or ``--budget`` seconds are spent. Exit status as ``verify``: 0 when
nothing is FALSIFIED, 1 when something is, 2 for bad input
(:class:`etverify.errors.InputError`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from etverify.bounds._bnb import REFERENCE_SETS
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
from etverify.cli._main import add_problem_arguments, problem_from_args
from etverify.errors import InputError
from etverify.problem._check import check_finite_at_reference
from etverify.verdicts import FALSIFIED, VERIFIED, from_jsonable, jsonable


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``bounds`` subcommand to an ``argparse`` subparsers object."""
    p = subparsers.add_parser(
        "bounds",
        help="certified L(R), the theorems' constants and inter-event time bounds",
        description="Certified L(R) of eqn:lip_gamma with its verdict, the constants of the "
        "proofs of Theorems 1-3 and their inter-execution time bounds.",
    )
    add_problem_arguments(p)  # --problem, --reference and the design overrides --sigma, --r,
    # --gain, as in every command (the theorems' constants depend on r and sigma)
    p.add_argument("--R", type=float, default=None,
                   help="radius of S(R) (default: ||xt(0)|| of the problem's initial state)")
    p.add_argument("--reference-set", default="trajectory", choices=REFERENCE_SETS,
                   help="W in S(R): what the reference visits over --phases and --horizon "
                   "(default), the paper's ball ||[xd; v]|| <= d (--d), or the reference box")
    p.add_argument("--d", type=float, default=None,
                   help="radius of the ball W (--reference-set ball; default: the norm of "
                   "the reference box's corner)")
    p.add_argument("--phases", default=None, metavar="LO:HI",
                   help="reference phases of the trajectory set (default 0:2pi)")
    p.add_argument("--horizon", type=float, default=None,
                   help="run length of the trajectory set in seconds (default 20)")
    p.add_argument("--budget", type=float, default=DEFAULT_BUDGET_S, metavar="SECONDS",
                   help="time for refining an undecided L(R) verdict (default %(default)g s)")
    p.add_argument("--radii", type=int, default=12,
                   help="number of radii in [1e-3 R, R] at which the claim L(R) is checked")
    p.add_argument("--rtol", type=float, default=1e-2, help="branch-and-bound tolerance")
    p.add_argument("--decrease", action="store_true",
                   help="also check the (A1) decrease condition over S(R) (a few seconds)")
    p.add_argument("--json", action="store_true", help="print only the JSON line")
    p.set_defaults(func=run_bounds)
    return p


def _finite_or_none(x):
    if x is None:
        return None
    x = float(x)
    return x if np.isfinite(x) else None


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


def compute_bounds(problem, reference, R=None, *, reference_set="trajectory", radii=12,
                   rtol=1e-2, decrease=False, d=None, phases=None, horizon=None,
                   budget_s=DEFAULT_BUDGET_S, keep_kernels=True) -> dict:
    """Everything ``bounds`` reports, as a JSON-ready dict. ``reference_set``: a
    :class:`ReferenceSet` or a kind name, with ``d``, ``phases``, ``horizon`` for it.
    ``keep_kernels``: False for a one-off call (the command): the constants' big kernels are
    dropped once used (``compute_constants``); a sweep keeps them for its theorem stage."""
    t0 = time.perf_counter()
    spec = reference_set_from(reference_set, d, phases, horizon)
    R = initial_radius(problem, reference) if R is None else float(R)
    if not (np.isfinite(R) and R > 0):
        raise InputError("R", "a finite number > 0", R)
    if not (math.isfinite(budget_s) and budget_s > 0):
        raise InputError("--budget", "a finite number of seconds > 0", budget_s)
    # before the constants start beside the verdict: a NaN controller is one line at once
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
        "T_theorem1": None if T1 is None else _finite_or_none(T1["T"]),
        "theorem1": T1 if T1 is not None else {"applies": False,
                                               "why": "v jumps: (A4) does not hold"},
        "T_theorem2": _finite_or_none(T2["T"]),
        "theorem2": T2,
        "r_min_theorem2": rmin2["r_min"],
        "T_with_L_certified": _finite_or_none(T_cert),
    }
    steps = {"f(x, gamma(xi)) in xi": list(lipschitz_jumps(problem)),
             "G(xi) in xi": list(closed_loop_jumps(problem, reference))}
    if any(steps.values()):  # where the Jacobian bounds (L, P1, P2) are void
        out["may_jump"] = {k: v for k, v in steps.items() if v}
    if jumps:
        out["T_theorem3"] = _finite_or_none(T3["T"])
        out["theorem3"] = T3
        out["r_min"] = rmin["r_min"]
        out["r_min_sampled"] = rmin["r_min_sampled"]
    if decrease:
        dec = decrease_check(problem, reference, R, reference_set=spec, max_boxes=100_000)
        out["decrease_A1"] = dec.to_dict()
    out["seconds"] = time.perf_counter() - t0
    return jsonable(out)


def _report(out: dict) -> str:
    out = from_jsonable(out)
    names = [f"L{j + 1}" for j in range(len(out["L_claimed"]))]
    lines = [f"bounds: problem {out['problem']}, reference {out['reference']}, R = {out['R']:.6g}",
             f"  reference set W: {out['reference_set']['description']}",
             f"  set covered: {out['set_covered']['description']}",
             "  component   sampled       certified     claimed       claimed/certified"]
    for j, nm in enumerate(names):
        lines.append(f"  {nm:<10}  {out['L_sampled'][j]:<12.6g}  {out['L_certified'][j]:<12.6g}"
                     f"  {out['L_claimed'][j]:<12.6g}  {out['L_claimed_over_certified'][j]:.4g}")
    st = out["verdict_over_radii"]["statuses"]
    verdict = out["verdict"]
    if verdict == VERIFIED:
        verdict += f" within rounding {out['rounding_rtol']:.0e}"
    lines.append(f"  verdict on the claimed L(R): {verdict} (at R: {out['verdict_at_R']}; "
                 f"{st.count(VERIFIED)} of {len(st)} radii verified in "
                 f"[{out['verdict_over_radii']['radii'][0]:.4g}, {out['R']:.4g}])")
    said: set = set()
    for u in out.get("undecided", []):
        reason = u.get("reason", "undecided within the budget")
        if reason == "undecided within the budget":
            reason += f" of {out['budget_s']:g} s"
        elif reason in said:  # a long reason shared by components and radii: once
            reason = "the reason above"
        said.add(reason)
        lines.append(f"  UNKNOWN at R = {u['R']:.6g}, component L{u['component']} "
                     f"({u['coordinate']}): bracket [sampled {u['sampled']:.15g}, certified "
                     f"{u['certified']:.15g}] against claim {u['claimed']:.15g} ({reason})")
    if out.get("hint"):
        lines.append(f"  hint: {out['hint']}")
    if out.get("counterexample"):
        ce = out["counterexample"]
        comp = "pair" if ce.get("component") is None else \
            f"component L{ce['component'] + 1} ({ce.get('coordinate', '')})"
        lines.append(f"  counterexample (R = {ce['R']:.6g}, {comp}): "
                     f"xi = {ce['xi']}, xi + e = {ce['xi_e']}, lhs {ce['lhs']:.6g} > "
                     f"rhs {ce['rhs']:.6g}")
    c = out["constants"]
    lines.append("  constants: " + ", ".join(
        f"{k} = {c[k]:.6g}" for k in ("R0", "mu0", "d", "d_v", "c", "P1", "P2", "P3", "P0",
                                     "Delta_r_mu0", "norm_L0")))
    wide = [k for k in ("P1", "P2", "P3", "P0", "norm_L0") if not math.isfinite(float(c[k]))]
    g_jumps = out.get("may_jump", {}).get("G(xi) in xi")
    why = (f"G may jump in xi ({g_jumps[0]}): a Jacobian bounds no jump" if g_jumps else
           "an enclosure the branch and bound left open")
    if out["T_theorem1"] is not None and not (wide and out["T_theorem1"] == 0):
        lines.append(f"  Theorem 1 (eqn:T_case1): T >= {out['T_theorem1']:.6g} s")
    elif "T_theorem3" in out:
        lines.append("  Theorem 1: does not apply (v jumps)")
    else:
        lines.append("  Theorem 1 (eqn:T_case1): no finite bound (not finite: "
                     f"{', '.join(wide) or 'T'}: {why})")
    t2 = out["theorem2"]
    lines.append(f"  Theorem 2 (eqn:T_case2): feasible {t2['feasible']} (margin "
                 f"{t2['margin']:.6g}); T >= {out['T_theorem2']}; smallest r "
                 f"{out['r_min_theorem2']}")
    if "T_theorem3" in out:
        lines.append(f"  Theorem 3 (eqn:T_case3): feasible {out['theorem3']['feasible']}; "
                     f"T >= {out['T_theorem3']} s; smallest admissible r = {out['r_min']}")
    if out.get("T_with_L_certified") is not None:
        lines.append(f"  with L0 = L_certified(R0) in the trigger: T >= "
                     f"{out['T_with_L_certified']:.6g} s")
    if "decrease_A1" in out:
        d = out["decrease_A1"]
        lines.append(f"  (A1) decrease (same W): {d['status']}, sup(dV/dxt G + alpha3) in "
                     f"[{d['evidence']['sup_sampled']:.3g}, {d['evidence']['sup_certified']:.3g}]")
    lines.append(f"  ({out['seconds']:.1f} s)")
    return "\n".join(lines)


def run_bounds(args) -> int:
    """Run ``bounds`` for parsed arguments; prints the report and the JSON line; returns 1
    when the verdict is FALSIFIED, else 0."""
    problem, reference = problem_from_args(args)
    if args.R is not None and not (np.isfinite(args.R) and args.R > 0):
        raise InputError("--R", "a finite number > 0", args.R)
    if getattr(args, "rtol", 1e-2) is not None and not (0 < args.rtol < 1):
        raise InputError("--rtol", "a number in (0, 1)", args.rtol)
    if getattr(args, "radii", 12) < 1:
        raise InputError("--radii", "an integer >= 1", args.radii)
    budget = getattr(args, "budget", DEFAULT_BUDGET_S)
    if not (math.isfinite(budget) and budget > 0):
        raise InputError("--budget", "a finite number of seconds > 0", budget)
    kind = getattr(args, "reference_set", "trajectory")
    d = getattr(args, "d", None)
    if d is not None and kind != "ball":
        raise InputError("--d", "only with --reference-set ball", d)
    if d is not None and not (math.isfinite(d) and d > 0):
        raise InputError("--d", "a finite number > 0", d)
    horizon = getattr(args, "horizon", None)
    if horizon is not None and not (math.isfinite(horizon) and horizon >= 0):
        raise InputError("--horizon", "a finite number >= 0", horizon)
    spec = reference_set_from(kind, d, getattr(args, "phases", None), horizon)
    out = compute_bounds(problem, reference, args.R, reference_set=spec,
                         radii=getattr(args, "radii", 12), rtol=getattr(args, "rtol", 1e-2),
                         decrease=getattr(args, "decrease", False), budget_s=budget,
                         keep_kernels=False)
    if not args.json:
        print(_report(out))
    print(json.dumps(out))
    return 1 if out["verdict"] == FALSIFIED else 0


def main(argv=None) -> int:  # pragma: no cover - standalone use without the main CLI
    parser = argparse.ArgumentParser(prog="etverify")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except InputError as exc:
        print(f"etverify: {exc}")
        return 2


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
