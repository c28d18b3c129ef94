"""The reach tube (etverify/reach/_tube.py) on a built-in region against simulated trajectories.

    python benchmarks/reach_tube.py [--problem spring --reference case1] [--n 16384]
                                    [--budget 600] [--horizon 10] [--cells PER_AXIS,PHASES]
                                    [--x0-box=-5,-5:5,5] [--phases 0:6.2832]

Prints the tube's time and peak memory (this process), then simulates ``--n`` trajectories
(uniform x(0) in the box, uniform phases, the corners of the box included) with the
independent windowed simulator of tests/reach_simulator.py and prints the soundness counts
(step points outside their window's box or norm bound, event states outside their window's
enclosure, entries after T_entry), the per-window ratio tube / simulated largest ||xt||
(every window in t <= 3 s, and its largest), and T_entry against the latest entry seen.
The flexible joint's built-in region is experiments/flexible_joint.toml's
(``--problem flexible_joint --reference sine --x0-box=-0.3,-0.3,-0.3,-0.3:0.3,0.3,0.3,0.3``).
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np
from _common import ROOT, peak_rss_mib

sys.path.insert(0, str(ROOT))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--problem", default="spring")
    ap.add_argument("--reference", default=None)
    ap.add_argument("--n", type=int, default=16384)
    ap.add_argument("--budget", type=float, default=600.0)
    ap.add_argument("--horizon", type=float, default=10.0)
    ap.add_argument("--cells", default=None)
    ap.add_argument("--x0-box", default=None)
    ap.add_argument("--phases", default="0:6.283185307179586")
    ap.add_argument("--policy", default="adaptive")
    args = ap.parse_args()

    import etverify
    from etverify.certify import Region
    from etverify.problem import load_problem
    from etverify.reach._tube import WINDOW, reach_tube
    from tests.reach_simulator import check_against, simulate_windows

    etverify.configure()
    problem = load_problem(args.problem)
    ref_name = args.reference or next(iter(problem.references))
    reference = problem.reference(ref_name)
    n = problem.n
    if args.x0_box:
        lo, hi = (np.array([float(v) for v in side.split(",")]) for side in args.x0_box.split(":"))
    else:
        lo, hi = np.full(n, -5.0), np.full(n, 5.0)
    p_lo, p_hi = (float(v) for v in args.phases.split(":"))
    region = Region(lo, hi, p_lo, p_hi, args.horizon)
    cells = None if args.cells is None else tuple(int(v) for v in args.cells.split(","))
    t0 = time.perf_counter()
    tube = reach_tube(problem, reference, region, L_policy=args.policy, horizon=args.horizon,
                      budget_s=args.budget, cells=cells,
                      progress=lambda m: print(f"\r{m}\033[K", end="", file=sys.stderr,
                                               flush=True))
    wall = time.perf_counter() - t0
    print(file=sys.stderr)
    print(f"{args.problem}/{ref_name}: tube in {wall:.1f} s (noisy: shared machine), peak RSS "
          f"{peak_rss_mib():.0f} MiB, cells {tube.cells}, complete {tube.complete}, "
          f"T_entry {tube.t_entry:.4g} s")

    rng = np.random.default_rng(0)
    x0 = rng.uniform(lo, hi, (args.n, n))
    corners = np.array(np.meshgrid(*[[a, b] for a, b in zip(lo, hi)])).reshape(n, -1).T
    k = min(len(corners), args.n)
    x0[:k] = corners[:k]
    phases = rng.uniform(p_lo, p_hi, args.n)
    t1 = time.perf_counter()
    sims = simulate_windows(problem, reference, x0, phases, horizon=args.horizon,
                            window=WINDOW, policy=args.policy)
    print(f"simulated {args.n} trajectories in {time.perf_counter() - t1:.0f} s")
    counts = check_against(tube, sims, t_end=args.horizon)
    print("soundness (counts of violations):", counts)
    sim_max = sims["xt_norm_max"].max(0)
    ratio = tube.xt_norm_hi / sim_max
    early = tube.t_hi <= 3.0 + 1e-12
    print(f"tube / simulated largest ||xt|| per window, t <= 3 s: max {ratio[early].max():.3f}"
          f" (window at {tube.t_lo[early][np.argmax(ratio[early])]:.2f} s), "
          f"median {np.median(ratio[early]):.3f}; windows over 1.5: "
          f"{int((ratio[early] > 1.5).sum())} of {int(early.sum())}")
    for t in (0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 2.99, 5.0, 8.0):
        w = min(int(t / WINDOW), len(ratio) - 1)
        print(f"  t = {tube.t_lo[w]:5.2f} s: tube {tube.xt_norm_hi[w]:.4g}, simulated "
              f"{sim_max[w]:.4g}, ratio {ratio[w]:.3f}")
    latest = float(np.nanmax(sims["t_entry"]))
    never = int(np.isnan(sims["t_entry"]).sum())
    print(f"T_entry {tube.t_entry:.4g} s, latest simulated entry {latest:.4g} s "
          f"({never} not entered by the horizon), ratio "
          f"{tube.t_entry / latest if math.isfinite(tube.t_entry) else math.inf:.3f}")


if __name__ == "__main__":
    main()
