"""``etverify timing-map``: a certified timing map of a region (a traffic model for tracking).

``etverify timing-map [--problem P] [--reference R] [--x0-box=LO:HI] [--phases LO:HI]
[--horizon T] [--L adaptive|constant] [--cells N] [--simulate K] --out DIR [--json]``
partitions the event-state set (tracking error x reference time) into at least ``N`` cells,
each with a certified ``T_lower`` and ``T_upper`` on the time to the next event and the cells
the next event state can lie in, and writes ``DIR/timing_map.json`` and
``DIR/timing_map.png`` (``T_lower``, ``T_upper`` over ``||xt||`` and reference time with
``K`` simulated trajectories' events, checked against the map). The last line of stdout is
one JSON object (``cells``, ``T_upper_bounded_fraction``, ``median_upper_over_lower``,
``guarantee``, ``check``, ``files``, ...). Exit status 0; 1 when a premise is FALSIFIED or a
simulated event contradicts the map; 2 for bad input (nothing written). Method and format:
docs/timing_map.md.
"""

from __future__ import annotations

import json

import numpy as np

from etverify.fileio import output_folder
from etverify.verdicts import jsonable

from ._common import (
    add_check_and_output_arguments,
    add_problem_arguments,
    add_region_arguments,
    problem_from_args,
    progress_printer,
    region_from_args,
    write_json_and_figure,
)

MAX_CELLS = 1_000_000


def _cells(text: str) -> int:
    import argparse

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"cells: expected an integer in [1, {MAX_CELLS}] (got {text!r})") from None
    if not 1 <= value <= MAX_CELLS:
        raise argparse.ArgumentTypeError(
            f"cells: expected an integer in [1, {MAX_CELLS}] (got {text!r})")
    return value


def register(subparsers):
    p = subparsers.add_parser(
        "timing-map", help="certified timing map: per cell of event states, bounds on the "
        "next inter-event time and the cells the next event can reach",
        description="Partition the event-state set (tracking error x reference time) of a "
        "region into cells; per cell a certified T_lower (no event before it from any state "
        "in the cell), a certified T_upper (an event, or entry into the r-ball, certainly "
        "happens by then; null: not bounded) and the cells the next event state can lie in "
        "(next): a traffic model for tracking (docs/timing_map.md). Writes "
        "DIR/timing_map.json and DIR/timing_map.png. Default region: x(0) in [-5, 5]^n, "
        "phases [0, 2 pi], horizon 10 s (certify's).")
    add_problem_arguments(p)
    add_region_arguments(p, example="4.5,-1.5:5.5,-0.5",
                         horizon_help="events t_i in [0, horizon] are covered (default 10 s)")
    p.add_argument("--cells", type=_cells, default=1024,
                   help=f"at least this many cells, an integer in [1, {MAX_CELLS}] "
                   "(default 1024)")
    add_check_and_output_arguments(p, simulated=64, checked="the map",
                                   files="timing_map.json, timing_map.png")
    p.set_defaults(func=run)


def run(args) -> int:
    from etverify.timing import map_json, summary, timing_map

    problem, reference = problem_from_args(args)
    region = region_from_args(args, problem.n, args.horizon)
    out_dir = output_folder(args.out)
    progress, progress_done = progress_printer(args)

    m = timing_map(problem, reference, region, policy=args.L_policy, cells=args.cells,
                   progress=progress)
    check = None
    if args.simulate and not reference.has_jumps:
        from etverify.timing import check_map

        progress(f"simulating {args.simulate} trajectories")
        rng = np.random.default_rng(args.seed)
        x0 = rng.uniform(region.x0_lo, region.x0_hi, (args.simulate, problem.n))
        ph = rng.uniform(region.phase_lo, region.phase_hi, args.simulate)
        check = check_map(m, problem, reference, x0, ph)
    progress_done()
    doc = map_json(m, problem, reference)
    stats = summary(m)
    if check is not None:
        doc["check"] = _check_dict(check)
    from etverify.figures import figure_bytes, timing_map_figure

    png = figure_bytes(timing_map_figure(m, problem, reference, check), "png")
    files = write_json_and_figure(out_dir, "timing_map", doc, png)
    result = {"problem": problem.name, "reference": reference.name, "L_policy": m.policy,
              "region": doc["region"], "guarantee": m.guarantee, "premises": doc["premises"],
              **stats, "check": doc.get("check"), "notes": list(m.notes), "files": files}
    status = 1 if m.guarantee == "none" or (check is not None and check.violations) else 0
    if not args.json:
        print(_report(result))
    print(json.dumps(jsonable(result)))
    return status


def _check_dict(check) -> dict:
    d = {k: v for k, v in check._asdict().items() if k != "gaps"}
    d["violations"] = check.violations
    return d


def _report(o: dict) -> str:
    reg = o["region"]
    box = " x ".join(f"[{a:g}, {b:g}]" for a, b in zip(reg["x0_lo"], reg["x0_hi"]))
    ratio = o["median_upper_over_lower"]
    lines = [
        f"timing-map {o['problem']}/{o['reference']} (L {o['L_policy']}): x(0) in {box}, "
        f"phases [{reg['phase_lo']:g}, {reg['phase_hi']:g}], events in [0, {reg['horizon']:g}] s",
        f"  {o['cells']} cells in {o['seconds']:.1f} s; T_lower >= {o['T_lower_min']:.4g} s; "
        f"T_upper bounded on {o['T_upper_bounded_fraction']:.1%} of the cells, median "
        f"T_upper / T_lower {'n/a' if ratio is None else f'{ratio:.3g}'}; guarantee "
        f"{o['guarantee']}",
    ]
    frac = o["T_upper_bounded_fraction"]
    if frac is not None and frac < 0.5:
        lines.append(f"  hint: T_upper is bounded only on {frac:.1%} of the cells: cells that "
                     "meet the r-ball, or cells too wide for the trigger to certainly hold, get "
                     "none; more cells (--cells, now "
                     f"{o['cells']}) or a smaller region (--x0-box, --phases, --horizon) make "
                     "them narrower (docs/timing_map.md, \"Cells that meet the r-ball\")")
    for p in o["premises"]:
        lines.append(f"  premise {p['verdict']}: {p['name']}")
    c = o.get("check")
    if c is not None:
        verdict = "consistent" if c["violations"] == 0 else "CONTRADICTED"
        lines.append(f"  simulated: {c['events']} events of {c['trajectories']} trajectories "
                     f"checked, {c['next_checked']} transitions; {c['violations']} violations "
                     f"({verdict})")
    for note in o["notes"]:
        lines.append(f"  note: {note}")
    lines.append(f"  wrote {', '.join(o['files'])}")
    return "\n".join(lines)
