"""The reach set's acceptance figures on the built-in regions (Case I, Case II, the flexible
joint): the certified ultimate bound, settling time and tube against simulated trajectories.

    PYTHONPATH=. python benchmarks/reach.py [--problems spring/case1,spring/case2,...]
        [--n 16384] [--budget 3000] [--theta-hi T] [--dtheta S] [--cell W] [--chunk 1024]

For each: the region of its experiment file (experiments/case1.toml, case2.toml,
flexible_joint.toml: the box of x(0) and the phases, 10 s), the ultimate bound over exits at
reference times ``[0, 2 pi + horizon]`` (or ``--theta-hi``; the paper's ``r1`` is the bound
reported where the excursion enclosure does not close, as ``etverify reach`` reports it),
the tube and ``T_entry``, and ``--n`` engine trajectories from the region (uniform, the box's
corners first), simulated with dense traces in chunks: every step point's ``||xt||`` inside
its window's tube, every event in a window whose event box is not empty and its ``||xt||``
within that box, every ``||xt||`` after the first entry at or below the bound, every entry at
or before ``T_entry``; the ratios bound / observed and ``T_entry`` / latest entry, and the
tube over the simulated largest ``||xt||`` per window for ``t <= 3 s``. Prints one line per
figure and a JSON line at the end.
"""

from __future__ import annotations

import argparse
import json
import resource
import time

import _common
import numpy as np

from etverify._config import configure


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--problems", default="spring/case1,spring/case2,flexible_joint")
    ap.add_argument("--n", type=int, default=16384)
    ap.add_argument("--budget", type=float, default=3000.0)
    ap.add_argument("--theta-hi", type=float, default=None)
    ap.add_argument("--ultimate-budget", type=float, default=None,
                    help="seconds for the ultimate bound's enclosure (default: --budget)")
    ap.add_argument("--dtheta", type=float, default=0.05)
    ap.add_argument("--cell", type=float, default=None)
    ap.add_argument("--step", type=float, default=5e-4)
    ap.add_argument("--chunk", type=int, default=1024, help="trajectories per traced batch")
    args = ap.parse_args()
    configure(compile_cache=True)
    from etverify.reach import reach_tube, region_decay_rate, ultimate_bound
    from etverify.reach._check import simulate_region, trace_windows
    from etverify.reach._result import lyapunov_ultimate_bound

    results = []
    for item in args.problems.split(","):
        problem, reference, region = _common.experiment(item)
        n = problem.n
        t0 = time.perf_counter()
        theta_hi = (args.theta_hi if args.theta_hi is not None
                    else region.phase_hi + region.horizon)
        opts = {"dtheta": args.dtheta, "h": args.step}
        if args.cell is not None:
            opts["cell"] = args.cell
        ub = ultimate_bound(problem, reference, theta_lo=region.phase_lo, theta_hi=theta_hi,
                            budget_s=args.ultimate_budget or args.budget, progress=print,
                            **opts)
        t_ub = time.perf_counter() - t0
        r1 = lyapunov_ultimate_bound(problem)
        covers_all = theta_hi >= region.phase_hi + region.horizon
        bound = ub.bound if (ub.proven and ub.bound <= r1 and covers_all) else r1
        t0 = time.perf_counter()
        decay = region_decay_rate(problem, reference, region,
                                  deadline=time.perf_counter() + 0.4 * args.budget,
                                  progress=print)
        t_decay = time.perf_counter() - t0
        print(f"{item}: decay rate proved {decay.proved}, lambda {decay.lam:.6g} (sampled "
              f"{decay.sampled:.6g}), covered to t = {decay.t_covered:.4g} s, "
              f"{t_decay:.1f} s {decay.why}")
        t0 = time.perf_counter()
        tube = reach_tube(problem, reference, region, horizon=10.0, budget_s=args.budget,
                          decay=decay)
        t_tube = time.perf_counter() - t0
        counts = dict(trace_points=0, outside_tube=0, events=0, events_in_empty_window=0,
                      event_norm_outside=0, above_bound=0, late_entries=0, never_entered=0)
        observed, latest = 0.0, 0.0
        sim_max = np.zeros(len(tube.t_lo))
        ev_hi = np.sqrt(np.sum(np.maximum(np.abs(tube.event_lo[:, :n]),
                                          np.abs(tube.event_hi[:, :n])) ** 2, 1))
        t_sim = time.perf_counter()
        for s0 in range(0, args.n, args.chunk):
            k = min(args.chunk, args.n - s0)
            ro = simulate_region(problem, reference, region, k, seed=s0, trace=True)
            entry = np.asarray(ro.t_first_entry)
            after = np.asarray(ro.xt_max_after_entry)
            ok = np.isfinite(entry)
            if ok.any():
                observed = max(observed, float(np.nanmax(after[ok])))
                latest = max(latest, float(np.nanmax(entry[ok])))
            counts["above_bound"] += int(np.sum(ok & (after > bound)))
            counts["late_entries"] += int(np.sum(ok & (entry > tube.t_entry)))
            counts["never_entered"] += int(np.sum(~ok))
            for i in range(k):
                c = int(ro.trace_count[i])
                t, x, ev = ro.trace_t[i, :c], ro.trace_xt[i, :c], ro.trace_event[i, :c] > 0
                w, w2 = trace_windows(tube, t)
                cap = np.maximum(tube.xt_norm_hi[w], tube.xt_norm_hi[w2])  # edges: both
                counts["trace_points"] += c
                counts["outside_tube"] += int(np.sum(x > cap))
                np.maximum.at(sim_max, w, x)
                counts["events"] += int(ev.sum())
                empty = np.isnan(ev_hi[w]) & np.isnan(ev_hi[w2])
                counts["events_in_empty_window"] += int(np.sum(ev & empty))
                ev_cap = np.fmax(ev_hi[w], ev_hi[w2])
                counts["event_norm_outside"] += int(np.sum(ev & ~empty & (x > ev_cap)))
            print(f"{item}: simulated {s0 + k} of {args.n} ({time.perf_counter() - t_sim:.0f} s)",
                  flush=True)
        early = tube.t_hi <= 3.0 + 1e-12
        ratio = tube.xt_norm_hi[early] / np.where(sim_max[early] > 0, sim_max[early], np.nan)
        row = {
            "problem": f"{problem.name}/{reference.name}", "trajectories": int(args.n),
            "region": [list(region.x0_lo), list(region.x0_hi), region.phase_lo,
                       region.phase_hi],
            "ultimate_bound_reported": bound,
            "excursions_proven": ub.proven, "excursion_bound": ub.bound,
            "notes": list(ub.notes), "r1": r1,
            "observed_max_after_entry": observed,
            "bound_over_observed": bound / observed if observed else None,
            "T_entry": tube.t_entry, "latest_entry": latest,
            "T_entry_over_latest": tube.t_entry / latest if latest else None,
            "tube_over_simulated_t_le_3s_max": float(np.nanmax(ratio)),
            "tube_over_simulated_t_le_3s_min": float(np.nanmin(ratio)),
            "windows_t_le_3s_within_1_5": int(np.sum(ratio <= 1.5)),
            "windows_t_le_3s": int(early.sum()),
            **counts,
            "violations": (counts["outside_tube"] + counts["events_in_empty_window"]
                           + counts["event_norm_outside"] + counts["above_bound"]
                           + counts["late_entries"]
                           + (counts["never_entered"] if tube.t_entry <= 10.0 else 0)),
            "seconds_ultimate": t_ub, "seconds_tube": t_tube, "seconds_decay": t_decay,
            "decay_lambda": decay.lam, "decay_proved": decay.proved, "segments": ub.segments,
            "seconds_simulation": time.perf_counter() - t_sim,
            "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6,
        }
        results.append(row)
        for k, v in row.items():
            print(f"{row['problem']}: {k} = {v}")
    print(json.dumps(results, default=float))


if __name__ == "__main__":
    main()
