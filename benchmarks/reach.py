"""The reach set's acceptance figures on the built-in regions (Case I, Case II, the flexible
joint): the certified ultimate bound and settling time against simulated trajectories.

    PYTHONPATH=. python benchmarks/reach.py [--problems spring/case1,spring/case2,...]
        [--n 16384] [--budget 3000] [--theta-hi T] [--dtheta S] [--cell W]

For each: the ultimate bound over exits at reference times ``[0, 2 pi + horizon]`` (or
``--theta-hi``), the tube and ``T_entry`` of the region ``[-5, 5]^n x [0, 2 pi]`` (10 s), and
``--n`` engine trajectories from the region: every ``||xt||`` after the first entry at or
below the bound, every entry at or before ``T_entry``, the ratios bound / observed and
``T_entry`` / latest entry, every step point inside its window's tube (the engine's traces of
the first 256 trajectories). Prints one line per figure and a JSON line at the end.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import time

import numpy as np

from etverify._config import configure


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--problems", default="spring/case1,spring/case2,flexible_joint")
    ap.add_argument("--n", type=int, default=16384)
    ap.add_argument("--budget", type=float, default=3000.0)
    ap.add_argument("--theta-hi", type=float, default=None)
    ap.add_argument("--dtheta", type=float, default=0.05)
    ap.add_argument("--cell", type=float, default=None)
    ap.add_argument("--step", type=float, default=5e-4)
    args = ap.parse_args()
    configure(compile_cache=True)
    from etverify.certify import Region
    from etverify.engine import EngineConfig, simulate
    from etverify.problem import load_problem
    from etverify.reach import check_reach, reach_tube, ultimate_bound

    results = []
    for item in args.problems.split(","):
        name, _, ref_name = item.partition("/")
        problem = load_problem(name)
        reference = problem.reference(ref_name or next(iter(problem.references)))
        n = problem.n
        region = Region(np.full(n, -5.0), np.full(n, 5.0), 0.0, 2 * math.pi, 10.0)
        t0 = time.perf_counter()
        theta_hi = args.theta_hi if args.theta_hi is not None else 2 * math.pi + 10.0
        opts = {"dtheta": args.dtheta, "h": args.step}
        if args.cell is not None:
            opts["cell"] = args.cell
        ub = ultimate_bound(problem, reference, theta_lo=0.0, theta_hi=theta_hi,
                            budget_s=args.budget, progress=print, **opts)
        t_ub = time.perf_counter() - t0
        t0 = time.perf_counter()
        tube = reach_tube(problem, reference, region, horizon=10.0, budget_s=args.budget)
        t_tube = time.perf_counter() - t0
        rng = np.random.default_rng(0)
        x0 = rng.uniform(region.x0_lo, region.x0_hi, (args.n, n))
        ph = rng.uniform(region.phase_lo, region.phase_hi, args.n)
        ro = simulate(problem, reference, x0, ph, EngineConfig(horizon=10.0))
        entry = np.asarray(ro.t_first_entry)
        after = np.asarray(ro.xt_max_after_entry)
        ok = np.isfinite(entry)
        # only exits up to theta_hi are covered: with the default every one is
        covered = ok & (ph + 10.0 <= theta_hi + 1e-12)
        observed = float(np.nanmax(after[covered])) if covered.any() else math.nan
        latest = float(np.nanmax(entry[ok])) if ok.any() else math.nan
        from etverify.reach import ReachResult

        res = ReachResult(region, "adaptive", tube, ub, (), "conditional", math.nan, 0.0)
        check, _ = check_reach(res, problem, reference, min(256, args.n))
        row = {
            "problem": f"{problem.name}/{reference.name}", "trajectories": int(args.n),
            "entered": int(ok.sum()),
            "ultimate_bound": ub.bound, "proven": ub.proven, "notes": list(ub.notes),
            "observed_max_after_entry": observed,
            "bound_over_observed": ub.bound / observed if ub.proven else None,
            "r1_over_observed": float(problem.r1) / observed,
            "above_bound": int(np.sum(covered & (after > ub.bound))),
            "T_entry": tube.t_entry, "latest_entry": latest,
            "T_entry_over_latest": tube.t_entry / latest,
            "late_entries": int(np.sum(ok & (entry > tube.t_entry))),
            "trace_check_256": check,
            "seconds_ultimate": t_ub, "seconds_tube": t_tube, "segments": ub.segments,
            "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6,
        }
        results.append(row)
        for k, v in row.items():
            print(f"{row['problem']}: {k} = {v}")
    print(json.dumps(results, default=float))


if __name__ == "__main__":
    main()
