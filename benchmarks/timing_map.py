"""The timing map of a region: time, cell count, quality, and soundness on simulated events.

    python benchmarks/timing_map.py [--cells 1024] [--n 4096] [--x0-box=LO:HI] [--phases LO:HI]
                                    [--horizon 10] [--reference case1] [--seed 0]

Builds ``etverify.timing.timing_map`` (spring, Case I by default, certify's default region:
x(0) in [-5, 5]^2, phases [0, 2 pi], 10 s) and prints the cells, the wall time (required: 1000
cells or more within 10 minutes on 2 cores), the fraction of cells with a finite T_upper and
the median T_upper / T_lower; then simulates ``--n`` trajectories (uniform in the region) and
checks every event t_i <= horizon against the cell containing its state
(etverify.timing._simulated.check_map): events checked, transitions checked, violations
(required: 0 over 4096 trajectories).
"""

from __future__ import annotations

import argparse
import math
import time

import _common
import numpy as np

import etverify
from etverify.certify import Region
from etverify.problem.spring import SPRING
from etverify.timing import summary, timing_map
from etverify.timing._simulated import check_map

etverify.configure()


def _range(text, n):
    lo, hi = text.split(":")
    return np.array([float(v) for v in lo.split(",")]), np.array([float(v) for v in hi.split(",")])


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--cells", type=int, default=1024)
    ap.add_argument("--n", type=int, default=4096)
    ap.add_argument("--x0-box", default="-5,-5:5,5")
    ap.add_argument("--phases", default=f"0:{2 * math.pi!r}")
    ap.add_argument("--horizon", type=float, default=10.0)
    ap.add_argument("--reference", default="case1")
    ap.add_argument("--L", dest="policy", default="adaptive")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    lo, hi = _range(args.x0_box, 2)
    (p_lo,), (p_hi,) = _range(args.phases, 1)
    region = Region(lo, hi, p_lo, p_hi, args.horizon)
    ref = SPRING.reference(args.reference)
    t0 = time.perf_counter()
    m = timing_map(SPRING, ref, region, policy=args.policy, cells=args.cells)
    wall = time.perf_counter() - t0
    s = summary(m)
    print(f"spring/{ref.name} L {args.policy}: x0 in {lo.tolist()}..{hi.tolist()}, phases "
          f"[{p_lo:g}, {p_hi:g}], {args.horizon:g} s; guarantee {m.guarantee}")
    print(f"  {s['cells']} cells in {wall:.1f} s (premises included), T_lower >= "
          f"{s['T_lower_min']:.4g} s")
    print(f"  T_upper finite on {s['T_upper_bounded_fraction']:.1%} of the cells; median "
          f"T_upper / T_lower {s['median_upper_over_lower']}; median |next| "
          f"{s['median_next_cells']}")
    for p in m.premise_verdicts:
        print(f"  premise {p.status}: {p.check}")
    if args.n <= 0:
        return
    rng = np.random.default_rng(args.seed)
    x0 = rng.uniform(region.x0_lo, region.x0_hi, (args.n, 2))
    ph = rng.uniform(region.phase_lo, region.phase_hi, args.n)
    t0 = time.perf_counter()
    c = check_map(m, SPRING, ref, x0, ph)
    wall = time.perf_counter() - t0
    cells = c.gaps[:, 3].astype(int)
    fin = np.isfinite(m.T_upper[cells])
    print(f"  check: {c.trajectories} trajectories, {c.events} events, {c.next_checked} "
          f"transitions checked ({wall:.1f} s); events in cells with a finite T_upper "
          f"{fin.mean():.1%}")
    print(f"  violations {c.violations}: uncovered {c.uncovered}, below T_lower "
          f"{c.below_T_lower}, above T_event {c.above_T_event}, above T_upper "
          f"{c.above_T_upper}, next missed {c.next_missed}; crowded (not replayed) "
          f"{c.crowded}; events not checked (the replay parted from the engine) {c.desynced}")
    print(f"  peak RSS {_common.peak_rss_mib():.0f} MiB")


if __name__ == "__main__":
    main()
