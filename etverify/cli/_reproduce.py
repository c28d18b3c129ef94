"""``etverify reproduce``: the paper's simulations and numbers, side by side with ours."""

from __future__ import annotations

import sys
import time

from ._common import positive_float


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
    p.add_argument("--no-bounds", action="store_true",
                   help="skip the theorems' bounds (T of eqn:T_case1 / eqn:T_case3, r_min)")
    p.add_argument("--no-figures", action="store_true",
                   help="skip the paper's Figure 1 (written to the output folder by default)")
    p.set_defaults(func=run)


def theorem_bounds(problem, case: str) -> dict:
    """The theorems' lower bounds at the paper's initial state, computed by the bound module.

    Case I (smooth input): T of eqn:T_case1. Case II (jumping input): T of eqn:T_case3 and the
    smallest r for which Theorem thm:v_jump_dwell's condition holds.
    """
    from etverify.bounds import (
        compute_constants,
        smallest_admissible_r,
        theorem1_T,
        theorem3_T,
    )

    reference = problem.reference(case)
    constants = compute_constants(problem, reference)
    if not reference.has_jumps:
        return {"T_theory": theorem1_T(constants)["T"]}
    return {"T_theory": theorem3_T(constants, problem.n)["T"],
            "r_min": smallest_admissible_r(problem, reference, theorem=3)["r_min"]}


def run(args) -> int:
    import json

    from etverify.fileio import atomic_write_json, output_folder
    from etverify.problem import load_problem
    from etverify.reproduce import format_table, run_reproduction

    start = time.perf_counter()

    def log(message):
        if not args.quiet:
            print(f"[reproduce] {message}", file=sys.stderr, flush=True)

    out = output_folder(args.out)  # before the run: a bad folder is an input error
    problem = load_problem("spring")
    result, rollouts = run_reproduction(problem, horizon=args.horizon,
                                        bounds=None if args.no_bounds else theorem_bounds,
                                        log=log,
                                        trace=not args.no_figures)
    figure_paths = []
    if not args.no_figures:
        from etverify.figures import write_figure1

        figure_paths = write_figure1(problem, {case: rollouts[(case, "adaptive")]
                                               for case in ("case1", "case2")}, out)
        log("Figure 1 written: " + ", ".join(p.name for p in figure_paths if p.suffix == ".png"))
    result["figures"] = [str(p) for p in figure_paths]
    result["wall_s"] = time.perf_counter() - start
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
