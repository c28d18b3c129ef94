"""``etverify figures``: the paper's Figure 1 regenerated, the same plots for any problem
(``--problem P [--reference R] [--x0=...] [--phase PHI]``), or the plots of a sweep folder.
``--trigger dynamic|petc`` (with ``--eta-rate``/``--theta`` or ``--period``) simulates the
traces with that rule instead of the paper's (file stems ``..._<rule>``)."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

from etverify.errors import InputError
from etverify.fileio import output_folder

from ._common import (
    add_problem_arguments,
    add_trigger_arguments,
    positive_float,
    problem_from_args,
    spec_from_args,
)


def register(subparsers):
    p = subparsers.add_parser(
        "figures", help="regenerate the paper's Figure 1, or plot a sweep's output",
        description="Without --sweep: simulate the paper's Case I and Case II (spring example, "
        "adaptive L) and write Figure 1 (a) Case I, (b) Case II, (c) Case I zoomed, and Case I's "
        "inter-event times against ||xt|| for adaptive vs constant L, as PNG and PDF. With "
        "--problem or --reference: the same trace (||xt||, the trigger's left side against "
        "its threshold, r, r1, the events) and the adaptive-vs-constant gap plot for one "
        "trajectory of that problem (a user file too). With --sweep OUT: plot the sweep "
        "folder OUT (docs/sweep_format.md).")
    add_problem_arguments(p)
    p.set_defaults(problem=None)  # None: the paper's Figure 1 (spring, case1 and case2)
    p.add_argument("--x0", default=None,
                   help="with --problem: plant initial state, comma-separated (default: the "
                   "problem's); write --x0=-3,2 for a leading minus")
    p.add_argument("--phase", type=float, default=0.0,
                   help="with --problem: the reference's phase (default 0)")
    p.add_argument("--out", default=None,
                   help="output folder (default: figures; with --sweep: OUT/figures)")
    p.add_argument("--sweep", default=None, metavar="OUT",
                   help="a sweep output folder (summary.json, trajectories.npz) to plot")
    p.add_argument("--reach", default=None, metavar="DIR",
                   help="a folder written by etverify reach: redraw its reach.png (256 "
                   "trajectories simulated again)")
    p.add_argument("--horizon", type=positive_float("horizon"), default=10.0,
                   help="simulated time for Figure 1 in seconds (default 10, as in the paper)")
    p.add_argument("--no-resimulate", action="store_true",
                   help="with --sweep: skip the inter-event time vs ||xt|| plot, which "
                   "re-simulates a few of the sweep's trajectories")
    add_trigger_arguments(p)
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(func=run)


def run(args) -> int:
    from etverify import figures

    start = time.perf_counter()
    trigger = spec_from_args(args)  # the rule of the simulated traces (docs/theory.md sec. 10)
    if not math.isfinite(args.phase):
        raise InputError("phase", "a finite number (radians)", args.phase)
    if args.sweep is not None and args.trigger is not None:
        raise InputError("trigger", "no --trigger with --sweep (the sweep's own rule is used)",
                         args.trigger)
    if args.reach is not None:
        from etverify.figures import reach_folder_figure

        out = output_folder(args.out if args.out is not None else args.reach)
        problem = reference = None
        if args.problem is not None:
            problem, reference = problem_from_args(args)
        paths = reach_folder_figure(args.reach, out, problem, reference)
    elif args.sweep is not None:
        out = output_folder(args.out if args.out is not None else Path(args.sweep) / "figures")
        paths = figures.sweep_figures(args.sweep, out, resimulate=not args.no_resimulate)
    elif any(getattr(args, k) is not None
             for k in ("problem", "reference", "x0", "sigma", "r", "gain")):
        from etverify.problem import parse_vector

        args.problem = args.problem or "spring"
        problem, reference = problem_from_args(args)
        x0 = None if args.x0 is None else parse_vector(args.x0, problem.n, "x0")
        out = output_folder(args.out if args.out is not None else "figures")
        paths = figures.problem_figures(problem, reference, out, x0=x0, phase=args.phase,
                                        horizon=args.horizon, trigger=trigger)
    else:
        out = output_folder(args.out if args.out is not None else "figures")
        paths = figures.builtin_figures(out, horizon=args.horizon, trigger=trigger)
    for path in paths:
        print(path)
    if not args.quiet:
        print(f"[figures] {len(paths)} files in {out} ({time.perf_counter() - start:.1f} s)",
              file=sys.stderr)
    return 0
