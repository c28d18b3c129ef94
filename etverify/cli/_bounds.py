"""``etverify bounds``: the bracket and verdict of ``L(R)``, the proofs' constants, and ``T``.

``etverify bounds --problem spring --reference case1 [--R R] [--json]`` prints a short report
and, as the last line of stdout, one JSON object with at least ``L_sampled``, ``L_certified``,
``L_claimed``, ``verdict``, ``T_theorem1`` (null where Theorem 1 does not apply, i.e. a jumping
input), ``T_theorem3`` (for an input with jumps) and ``r_min`` (where Theorem 3 applies).

Defaults: ``R = ||xt(0)||`` of the problem's initial state (``max(.., r)``); the claim is also
checked at radii geometrically spaced down to ``1e-3 R``, since ``L(R)`` is claimed for every
radius the trigger may meet. Bad input raises :class:`etverify.errors.InputError`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np

from etverify.bounds._bnb import REFERENCE_SETS
from etverify.bounds._constants import compute_constants, initial_radius
from etverify.bounds._lipschitz import lipschitz_bracket
from etverify.bounds._lipschitz_verdict import check_lipschitz_claim, lipschitz_verdict
from etverify.bounds._theorems import (
    decrease_check,
    smallest_admissible_r,
    theorem1_T,
    theorem2_T,
    theorem3_T,
)
from etverify.errors import InputError
from etverify.problem._loader import load_problem
from etverify.verdicts import FALSIFIED, UNKNOWN, VERIFIED, jsonable


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``bounds`` subcommand to an ``argparse`` subparsers object."""
    p = subparsers.add_parser(
        "bounds",
        help="certified L(R), the theorems' constants and inter-event time bounds",
        description="Certified L(R) of eqn:lip_gamma with its verdict, the constants of the "
        "proofs of Theorems 1-3 and their inter-execution time bounds.",
    )
    p.add_argument("--problem", default="spring", help="built-in name or path/to/file.py:NAME")
    p.add_argument("--reference", default=None, help="reference name (default: the first)")
    p.add_argument("--R", type=float, default=None,
                   help="radius of S(R) (default: ||xt(0)|| of the problem's initial state)")
    p.add_argument("--reference-set", default="ball", choices=REFERENCE_SETS,
                   help="W in S(R): the paper's ball ||[xd; v]|| <= d, or the reference box")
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


def compute_bounds(problem, reference, R=None, *, reference_set="ball", radii=12, rtol=1e-2,
                   decrease=False) -> dict:
    """Everything ``bounds`` reports, as a JSON-ready dict."""
    t0 = time.perf_counter()
    R = initial_radius(problem, reference) if R is None else float(R)
    if not (np.isfinite(R) and R > 0):
        raise InputError("R", "a finite number > 0", R)
    bracket = lipschitz_bracket(problem, reference, R, reference_set=reference_set, rtol=rtol)
    at_R = lipschitz_verdict(problem, reference, bracket)
    radii_list = list(np.geomspace(1e-3 * R, R, max(int(radii), 1))) if radii > 1 else [R]
    over_radii, parts = check_lipschitz_claim(problem, reference, radii_list,
                                              reference_set=reference_set, rtol=rtol,
                                              n_samples=500)
    statuses = [at_R.status, over_radii.status]
    verdict = FALSIFIED if FALSIFIED in statuses else (
        VERIFIED if all(s == VERIFIED for s in statuses) else UNKNOWN)
    counterexample = at_R.evidence.get("counterexample") or over_radii.evidence.get(
        "counterexample")

    k = compute_constants(problem, reference, R, rtol=rtol)
    n = problem.n
    jumps = reference.has_jumps
    T1 = None if jumps else theorem1_T(k)
    T2 = theorem2_T(k, n)
    T3 = theorem3_T(k, n) if jumps else None
    rmin = smallest_admissible_r(problem, reference, R, theorem=3) if jumps else None
    rmin2 = smallest_admissible_r(problem, reference, R, theorem=2)
    claimed = np.asarray(at_R.evidence["L_claimed"])
    ratio = claimed / np.maximum(bracket.certified, 1e-300)
    # the same theorems if the trigger used the certified L (L0 = L_certified(R0))
    k_cert = dataclasses.replace(k, L0=np.asarray(bracket.certified, np.float64))
    T_cert = (theorem3_T(k_cert, n) if jumps else theorem1_T(k_cert))["T"]
    out = {
        "problem": problem.name,
        "reference": reference.name,
        "R": R,
        "set_covered": bracket.cover.to_dict(),
        "L_sampled": bracket.sampled,
        "L_certified": bracket.certified,
        "L_claimed": claimed,
        "L_claimed_over_certified": ratio,
        "verdict": verdict,
        "verdict_at_R": at_R.status,
        "verdict_over_radii": {"radii": radii_list, "statuses": [p.status for p in parts]},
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
    if jumps:
        out["T_theorem3"] = _finite_or_none(T3["T"])
        out["theorem3"] = T3
        out["r_min"] = rmin["r_min"]
        out["r_min_sampled"] = rmin["r_min_sampled"]
    if decrease:
        dec = decrease_check(problem, reference, R, reference_set="box", max_boxes=100_000)
        out["decrease_A1"] = dec.to_dict()
    out["seconds"] = time.perf_counter() - t0
    return jsonable(out)


def _report(out: dict) -> str:
    names = [f"L{j + 1}" for j in range(len(out["L_claimed"]))]
    lines = [f"bounds: problem {out['problem']}, reference {out['reference']}, R = {out['R']:.6g}",
             f"  set covered: {out['set_covered']['description']}",
             "  component   sampled       certified     claimed       claimed/certified"]
    for j, nm in enumerate(names):
        lines.append(f"  {nm:<10}  {out['L_sampled'][j]:<12.6g}  {out['L_certified'][j]:<12.6g}"
                     f"  {out['L_claimed'][j]:<12.6g}  {out['L_claimed_over_certified'][j]:.4g}")
    lines.append(f"  verdict on the claimed L(R): {out['verdict']} (at R: {out['verdict_at_R']})")
    if out.get("counterexample"):
        ce = out["counterexample"]
        comp = "pair" if ce.get("component") is None else f"component {ce['component'] + 1}"
        lines.append(f"  counterexample (R = {ce['R']:.6g}, {comp}): "
                     f"xi = {ce['xi']}, xi + e = {ce['xi_e']}, lhs {ce['lhs']:.6g} > "
                     f"rhs {ce['rhs']:.6g}")
    c = out["constants"]
    lines.append("  constants: " + ", ".join(
        f"{k} = {c[k]:.6g}" for k in ("R0", "mu0", "d", "d_v", "c", "P1", "P2", "P3", "P0",
                                     "Delta_r_mu0", "norm_L0")))
    if out["T_theorem1"] is not None:
        lines.append(f"  Theorem 1 (eqn:T_case1): T >= {out['T_theorem1']:.6g} s")
    else:
        lines.append("  Theorem 1: does not apply (v jumps)")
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
        lines.append(f"  (A1) decrease: {d['status']}, sup(dV/dxt G + alpha3) in "
                     f"[{d['evidence']['sup_sampled']:.3g}, {d['evidence']['sup_certified']:.3g}]")
    lines.append(f"  ({out['seconds']:.1f} s)")
    return "\n".join(lines)


def run_bounds(args) -> int:
    """Run ``bounds`` for parsed arguments; prints the report and the JSON line; returns 0."""
    problem = load_problem(args.problem)
    ref_name = args.reference if args.reference is not None else next(iter(problem.references))
    reference = problem.reference(ref_name)
    if args.R is not None and not (np.isfinite(args.R) and args.R > 0):
        raise InputError("--R", "a finite number > 0", args.R)
    if getattr(args, "rtol", 1e-2) is not None and not (0 < args.rtol < 1):
        raise InputError("--rtol", "a number in (0, 1)", args.rtol)
    if getattr(args, "radii", 12) < 1:
        raise InputError("--radii", "an integer >= 1", args.radii)
    out = compute_bounds(problem, reference, args.R,
                         reference_set=getattr(args, "reference_set", "ball"),
                         radii=getattr(args, "radii", 12), rtol=getattr(args, "rtol", 1e-2),
                         decrease=getattr(args, "decrease", False))
    if not args.json:
        print(_report(out))
    print(json.dumps(out))
    return 0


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
