"""``etverify figures``: the paper's Figure 1 regenerated, or the plots of a sweep folder."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from etverify.cli._main import positive_float


def register(subparsers):
    p = subparsers.add_parser(
        "figures", help="regenerate the paper's Figure 1, or plot a sweep's output",
        description="Without --sweep: simulate the paper's Case I and Case II (spring example, "
        "adaptive L) and write Figure 1 (a) Case I, (b) Case II, (c) Case I zoomed, and Case I's "
        "inter-event times against ||xt|| for adaptive vs constant L, as PNG and PDF. With "
        "--sweep OUT: plot the sweep folder OUT (docs/sweep_format.md).")
    p.add_argument("--out", default=None,
                   help="output folder (default: figures; with --sweep: OUT/figures)")
    p.add_argument("--sweep", default=None, metavar="OUT",
                   help="a sweep output folder (summary.json, trajectories.npz) to plot")
    p.add_argument("--horizon", type=positive_float("horizon"), default=10.0,
                   help="simulated time for Figure 1 in seconds (default 10, as in the paper)")
    p.add_argument("--no-resimulate", action="store_true",
                   help="with --sweep: skip the inter-event time vs ||xt|| plot, which "
                   "re-simulates a few of the sweep's trajectories")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(func=run)


def run(args) -> int:
    from etverify import figures

    start = time.perf_counter()
    if args.sweep is not None:
        out = Path(args.out) if args.out is not None else Path(args.sweep) / "figures"
        paths = figures.sweep_figures(args.sweep, out, resimulate=not args.no_resimulate)
    else:
        out = Path(args.out) if args.out is not None else Path("figures")
        paths = figures.builtin_figures(out, horizon=args.horizon)
    for path in paths:
        print(path)
    if not args.quiet:
        print(f"[figures] {len(paths)} files in {out} ({time.perf_counter() - start:.1f} s)",
              file=sys.stderr)
    return 0
