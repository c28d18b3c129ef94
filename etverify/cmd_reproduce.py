"""``etverify reproduce``: the paper's simulations and numbers, side by side with ours."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from etverify.cli import positive_float


def register(subparsers):
    p = subparsers.add_parser(
        "reproduce", help="reproduce the paper's Case I / Case II results (the main job)",
        description="Run Case I and Case II with adaptive and constant L from the paper's "
        "initial state, print a table next to the paper's figures and write it as JSON.")
    p.add_argument("--out", default="results",
                   help="output folder for reproduce.json (default: results)")
    p.add_argument("--horizon", type=positive_float("horizon"), default=10.0,
                   help="simulated time in seconds (default 10, as in the paper)")
    p.add_argument("--json", action="store_true",
                   help="print the result as one JSON object (last line of stdout)")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(func=run)


def _bounds_for_table():
    """The bound module's T and r_min, when that module is installed."""
    try:
        from etverify.theorems import reproduction_bounds
    except ImportError:
        return None
    return reproduction_bounds


def run(args) -> int:
    import json

    from etverify.fileio import atomic_write_json
    from etverify.problems import load_problem
    from etverify.reproduce import format_table, run_reproduction

    start = time.perf_counter()

    def log(message):
        if not args.quiet:
            print(f"[reproduce] {message}", file=sys.stderr, flush=True)

    problem = load_problem("spring")
    result = run_reproduction(problem, horizon=args.horizon, bounds=_bounds_for_table(), log=log)
    result["wall_s"] = time.perf_counter() - start
    out = Path(args.out)
    path = atomic_write_json(out / "reproduce.json", _plain(result))
    if args.json:
        print(json.dumps(_plain(result)))
        return 0
    print(format_table(result))
    print(f"\nwritten: {path}  ({result['wall_s']:.1f} s)")
    return 0


def _plain(obj):
    import math

    import numpy as np

    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj
