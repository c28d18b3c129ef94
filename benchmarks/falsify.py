"""``etverify falsify`` against plain random sampling on a region, and the witness replayed.

    python benchmarks/falsify.py [--reference case1] [--budget 300] [--n 32768] [--seed 0]

On the built-in sweep region (x(0) in [-5, 5]^2, phases [0, 2 pi), horizon 10 s, adaptive L):

1. runs the search (``etverify.falsify.falsify``) with the wall-time budget (it pays the
   engine's compilation);
2. simulates ``--n`` trajectories drawn uniformly at random from the region (as the built-in
   sweeps draw theirs) and takes their minimum inter-event time;
3. replays the witness through ``etverify.engine.simulate`` alone (a batch of one) and through
   the independent scipy reference (tests/scipy_reference.py, DOP853, to just past the witness's
   event), and prints the differences of the shortest gap (required: <= 1e-8 s).

Prints the load average before and after (the machine may be shared) and one JSON line.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

import _common
import numpy as np

import etverify  # noqa: F401
from etverify.certify import Region
from etverify.engine import EngineConfig, simulate
from etverify.falsify import falsify
from etverify.problem import load_problem
from tests import scipy_reference as ref


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--reference", default="case1", choices=("case1", "case2"))
    ap.add_argument("--budget", type=float, default=300.0)
    ap.add_argument("--n", type=int, default=32768, help="random trajectories (0: skip)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--horizon", type=float, default=10.0)
    args = ap.parse_args()
    problem = load_problem("spring")
    reference = problem.reference(args.reference)
    region = Region(np.full(2, -5.0), np.full(2, 5.0), 0.0, 2 * math.pi, args.horizon)
    config = EngineConfig(horizon=args.horizon)
    load_before = os.getloadavg()
    print(f"load average before: {load_before[0]:.2f} {load_before[1]:.2f} "
          f"{load_before[2]:.2f} on {os.cpu_count()} cores", flush=True)

    t0 = time.perf_counter()
    res = falsify(problem, reference, region, config, budget_s=args.budget, seed=args.seed)
    t_search = time.perf_counter() - t0
    w = res.details
    print(f"falsify: {w['min_inter_event']!r} s at x0 = {res.x0.tolist()}, phase = "
          f"{res.phase!r} (event {w['event_index']}, t = {w['t_event']!r} s); "
          f"{res.evaluations} trajectories ({res.initial_evaluations} sampled, best of the "
          f"sample {res.initial_value!r} s; {res.generations} generations) in {t_search:.1f} s",
          flush=True)

    random_min = None
    if args.n > 0:
        x0s, phases = _common.random_batch(args.n, seed=args.seed + 1)
        t0 = time.perf_counter()
        roll = simulate(problem, reference, x0s, phases, config)
        t_random = time.perf_counter() - t0
        gaps = np.where(np.isfinite(roll.min_inter_event), roll.min_inter_event, np.inf)
        i = int(np.argmin(gaps))
        random_min = float(gaps[i])
        print(f"random sample: {random_min!r} s at x0 = {x0s[i].tolist()}, phase = "
              f"{float(phases[i])!r}; {args.n} trajectories in {t_random:.1f} s", flush=True)
        print(f"witness <= random minimum: {w['min_inter_event'] <= random_min} "
              f"(ratio {w['min_inter_event'] / random_min:.4f})")

    one = simulate(problem, reference, res.x0[None, :], np.array([res.phase]), config)
    d_engine = abs(float(one.min_inter_event[0]) - w["min_inter_event"])
    k = w["event_index"]
    sci = ref.simulate_reference(args.reference, x0=res.x0, phase=res.phase,
                                 horizon=min(args.horizon, w["t_event"] + 0.01))
    et = np.asarray(sci["event_times"])
    sci_gap = float(et[k] - et[k - 1]) if len(et) > k else math.nan
    d_scipy = abs(sci_gap - w["min_inter_event"])
    d_time = abs(float(et[k]) - w["t_event"]) if len(et) > k else math.nan
    print(f"replay through simulate: |gap difference| = {d_engine:.3g} s")
    print(f"replay through scipy: gap {sci_gap!r} s, |gap difference| = {d_scipy:.3g} s, "
          f"|t_event difference| = {d_time:.3g} s; scipy's shortest gap up to there "
          f"{float(np.min(np.diff(et))) if len(et) > 1 else math.nan!r} s")
    load_after = os.getloadavg()
    print(f"load average after: {load_after[0]:.2f} {load_after[1]:.2f} {load_after[2]:.2f}")
    print(json.dumps({
        "reference": args.reference, "budget": args.budget, "seed": args.seed,
        "witness": w["min_inter_event"], "x0": res.x0.tolist(), "phase": res.phase,
        "event_index": k, "t_event": w["t_event"], "evaluations": res.evaluations,
        "search_seconds": round(t_search, 1), "sample_best": res.initial_value,
        "random_n": args.n, "random_min": random_min,
        "replay_engine_diff": d_engine, "replay_scipy_diff": d_scipy,
        "load_before": load_before, "load_after": load_after}))


if __name__ == "__main__":
    main()
