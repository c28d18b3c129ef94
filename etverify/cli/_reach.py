"""``etverify reach``: certified reach sets of the event-triggered loop.

``etverify reach [--problem P] [--reference R] [--x0-box=LO:HI] [--phases LO:HI]
[--horizon T] [--L adaptive|constant] [--trigger static] [--budget S] [--simulate K]
[--search K] --out DIR [--json]`` computes the certified tube of ``||xt||``, the event states
by window, the settling time ``T_entry`` and the ultimate bound after the first entry into
the r-ball, checks the premises as certify does, checks everything against ``K`` simulated
trajectories and a search for the one that goes farthest after its entry, and writes
``DIR/reach.json`` and ``DIR/reach.png``. The last line of stdout is one JSON object. Exit
status 0; 1 when a premise is FALSIFIED or a simulated trajectory leaves the enclosure; 2 for
bad input (nothing written). Method and format: docs/reach.md.
"""

from __future__ import annotations

import json
import math

from etverify.errors import InputError
from etverify.verdicts import jsonable

from ._common import (
    add_check_and_output_arguments,
    add_problem_arguments,
    add_region_arguments,
    add_trigger_arguments,
    parse_range,
    positive_float,
    problem_from_args,
    progress_printer,
    region_from_args,
    spec_from_args,
    trajectory_count,
    write_json_and_figure,
)


def register(subparsers):
    p = subparsers.add_parser(
        "reach", help="certified reach sets: tube of ||xt||, event states, settling time, "
        "ultimate bound after the first entry into the r-ball",
        description="A certified enclosure of what the event-triggered loop reaches from a "
        "region (docs/reach.md): the tube of ||xt|| by time window and the event states in "
        "each window, a settling time T_entry (every trajectory has entered the r-ball by "
        "then) and the ultimate bound (sup ||xt|| after the first entry, over every "
        "trajectory that enters the ball at the region's reference times, whatever its "
        "initial state), with the premises checked as certify checks them. Writes "
        "DIR/reach.json and DIR/reach.png. Default region: x(0) in [-5, 5]^n, phases "
        "[0, 2 pi], horizon 10 s (certify's).")
    add_problem_arguments(p)
    add_region_arguments(p, example="4.5,-1.5:5.5,-0.5",
                         horizon_help="the enclosure covers t in [0, horizon] (default 10 s)")
    add_trigger_arguments(p)
    p.add_argument("--budget", type=positive_float("budget"), default=600.0, metavar="S",
                   help="wall-time budget in seconds (default 600); when it is spent before "
                   "the excursion enclosure closes, the ultimate bound reported is the "
                   "paper's r1 (method lyapunov)")
    p.add_argument("--exit-times", default=None, metavar="LO:HI",
                   help="reference times of the exits from the r-ball that the excursion "
                   "enclosure covers (default: phase_lo : phase_hi + horizon, every exit of "
                   "the region up to the horizon); a narrower range is cheaper and covers "
                   "only those exits")
    p.add_argument("--cell", type=positive_float("cell"), default=None, metavar="W",
                   help="width of the tracking-error cells of the ultimate bound (default "
                   "r/16): smaller is tighter and slower")
    p.add_argument("--dtheta", type=positive_float("dtheta"), default=0.01, metavar="S",
                   help="reference-time cells of the ultimate bound in seconds (default "
                   "0.01)")
    p.add_argument("--step", type=positive_float("step"), default=5e-4, metavar="H",
                   help="step of the set-valued integration in seconds (default 5e-4)")
    p.add_argument("--search", type=trajectory_count("search"), default=1024, metavar="K",
                   help="starts of the search for the trajectory that goes farthest after its "
                   "first entry into the r-ball (half uniform, half near the reference's own "
                   "states, then rounds around the best; default 1024; 0: none): the largest "
                   "value found is the lower end the ultimate bound is measured against, and "
                   "one above the bound is a violation")
    p.add_argument("--no-premises", action="store_true",
                   help="do not check the premises (the guarantee is then conditional)")
    p.add_argument("--no-decay", action="store_true",
                   help="do not look for a faster-decaying quadratic W (docs/reach.md): the "
                   "tube and T_entry then rest on V's own rate alone (minutes quicker, and "
                   "much looser)")
    add_check_and_output_arguments(p, simulated=256, checked="the enclosure",
                                   files="reach.json, reach.png")
    p.set_defaults(func=run)


def run(args) -> int:
    from etverify.fileio import output_folder
    from etverify.reach import check_reach, reach_json, reach_set

    from ._sweep import compile_cache_dir

    problem, reference = problem_from_args(args)
    region = region_from_args(args, problem.n, args.horizon)
    spec = spec_from_args(args)
    if spec.rule != "static":
        raise InputError("trigger", "static (the reach set rests on eqn:trig_con)", spec.rule)
    if args.cell is not None and args.cell > problem.r:
        raise InputError("cell", f"a width in (0, r = {problem.r:g}]", args.cell)
    if args.dtheta > 1.0:
        raise InputError("dtheta", "a number of seconds in (0, 1]", args.dtheta)
    if args.step > 0.01:
        raise InputError("step", "a number of seconds in (0, 0.01]", args.step)
    out_dir = output_folder(args.out)
    # the segment kernel compiles for minutes on a loaded 2-core machine: keep it
    compile_cache_dir()
    # a line every 10 s at most when stderr is not a terminal (a log, CI): the run takes minutes
    progress, progress_done = progress_printer(args, quiet_with_json=False, lines_every_s=10.0)
    opts = {"dtheta": args.dtheta, "h": args.step}
    if args.exit_times is not None:
        (t_lo,), (t_hi,) = parse_range(args.exit_times, "exit-times", 1)
        opts["theta_lo"], opts["theta_hi"] = float(t_lo), float(t_hi)
    if args.cell is not None:
        opts["cell"] = args.cell
    res = reach_set(problem, reference, region, trigger=spec.rule, policy=args.L_policy,
                budget_s=args.budget, check_premises=not args.no_premises,
                ultimate_options=opts, progress=progress, decay=not args.no_decay)
    sims = None
    check = None
    if args.simulate or args.search:
        progress(f"simulating {args.simulate} trajectories, searching from {args.search} "
                 f"starts")
        check, sims = check_reach(res, problem, reference, args.simulate, seed=args.seed,
                                  search=args.search)
    progress_done()
    doc = reach_json(res, problem, reference, check)
    from etverify.figures import figure_bytes, reach_figure

    png = figure_bytes(reach_figure(doc, problem, reference, sims), "png")
    files = write_json_and_figure(out_dir, "reach", doc, png)
    ub = doc["ultimate_bound"]
    result = {"problem": problem.name, "reference": reference.name,
              "L_policy": res.policy, "region": doc["region"], "guarantee": res.guarantee,
              "premises": doc["premises"], "r": doc["r"], "r1": doc["r1"],
              "ultimate_bound": ub["bound"], "ultimate_method": ub["method"],
              "excursions_proven": ub["excursions_proven"],
              "T_entry": doc["settling_time"]["T_entry"],
              "tube_complete": doc["tube"]["complete"], "check": check,
              "notes": ub["notes"], "seconds": res.seconds, "files": files}
    violated = check is not None and check["violations"] > 0
    status = 1 if res.guarantee == "none" or violated else 0
    if not args.json:
        print(_report(result))
    print(json.dumps(jsonable(result)))
    return status


def _fmt(x, spec=".5g") -> str:
    return "not proven" if x is None or (isinstance(x, float) and not math.isfinite(x)) \
        else format(x, spec)


def _report(o: dict) -> str:
    reg = o["region"]
    box = " x ".join(f"[{a:g}, {b:g}]" for a, b in zip(reg["x0_lo"], reg["x0_hi"]))
    ub = o["ultimate_bound"]
    lines = [
        f"reach {o['problem']}/{o['reference']} (L {o['L_policy']}): x(0) in {box}, phases "
        f"[{reg['phase_lo']:g}, {reg['phase_hi']:g}], t in [0, {reg['horizon']:g}] s",
        f"  ultimate bound after the first entry: {_fmt(ub)} ({o['ultimate_method']}"
        + ("" if ub is None else f"; {ub / o['r']:.3g} r, the paper's r1 = {o['r1']:.4g} is "
                                 f"{o['r1'] / ub:.3g} x it") + ")",
        f"  settling time T_entry: {_fmt(o['T_entry'], '.4g')} s; tube "
        f"{'complete' if o['tube_complete'] else 'INCOMPLETE (not a proof)'}; guarantee "
        f"{o['guarantee']} ({o['seconds']:.0f} s)",
    ]
    for p in o["premises"]:
        lines.append(f"  premise {p['verdict']}: {p['name']}")
    c = o.get("check")
    if c is not None:
        lines.append(
            f"  simulated {c['trajectories']}: largest ||xt|| after entry "
            f"{_fmt(c['max_after_entry'])}, latest entry {_fmt(c['latest_entry'], '.4g')} s; "
            f"{c['violations']} violations")
        found = c.get("searched")
        if found is not None and found["value"] is not None:
            lines.append(
                f"  searched {found['trajectories']}: largest ||xt|| after entry "
                f"{_fmt(found['value'])} from x(0) = {found['x0']}, phase "
                f"{found['phase']:.6g} (the bound is "
                f"{_fmt(c['bound_over_observed'], '.3g')} x the largest found)")
    for note in o["notes"]:
        lines.append(f"  note: {note}")
    lines.append(f"  wrote {', '.join(o['files'])}")
    return "\n".join(lines)
