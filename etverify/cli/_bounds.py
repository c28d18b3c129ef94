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
import json
import math

import numpy as np

from etverify.bounds import DEFAULT_BUDGET_S, REFERENCE_SETS, bounds_report, reference_set_from
from etverify.errors import InputError
from etverify.verdicts import FALSIFIED, VERIFIED, from_jsonable

from ._common import add_problem_arguments, problem_from_args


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
    out = bounds_report(problem, reference, args.R, reference_set=spec,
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
