"""Rollout speed: compile time, wall time, trajectory-steps/s and peak RSS per batch size,
with the scipy per-trajectory loop on a few of the same trajectories at the same check spacing.

    python benchmarks/rollout.py [--batches 1 1024 16384] [--reference case1] [--scipy 3]

The comparison is a ratio measured in one run (the machine is shared and noisy): scipy's
time per trajectory over the engine's time per trajectory at the largest batch.
"""

from __future__ import annotations

import argparse
import time

import _common
import jax
import numpy as np

import etverify
from etverify.engine import EngineConfig, simulate
from etverify.problem import load_problem

etverify.configure()  # float64 and one CPU device per core, before any JAX computation


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 1024, 16384])
    ap.add_argument("--reference", default="case1")
    ap.add_argument("--scipy", type=int, default=3, help="scipy trajectories to time")
    ap.add_argument("--horizon", type=float, default=10.0)
    args = ap.parse_args()
    problem = load_problem("spring")
    config = EngineConfig(horizon=args.horizon)
    print(f"devices: {jax.devices()}  step {config.step} s  horizon {config.horizon} s  "
          f"reference {args.reference}")
    print(f"{'batch':>7s} {'compile s':>10s} {'wall s':>8s} {'traj-steps/s':>13s} "
          f"{'iters/s':>10s} {'ms/traj':>8s} {'peak RSS MiB':>13s}")
    per_traj = None
    x_all, ph_all = _common.random_batch(max(args.batches), seed=0)
    for batch in args.batches:
        x0s, phases = x_all[:batch], ph_all[:batch]
        # Compile (and run a tiny horizon) on this batch shape, timed apart from the run.
        start = time.perf_counter()
        simulate(problem, args.reference, x0s[: min(batch, 1024)], phases[: min(batch, 1024)],
                 config._replace(horizon=1e-3))
        compile_s = time.perf_counter() - start
        start = time.perf_counter()
        res = simulate(problem, args.reference, x0s, phases, config)
        wall = time.perf_counter() - start
        steps = float(np.sum(res.n_steps))
        iters = float(np.sum(res.n_iterations))
        per_traj = wall / batch
        print(f"{batch:7d} {compile_s:10.2f} {wall:8.2f} {steps / wall:13.3g} {iters / wall:10.3g} "
              f"{1e3 * per_traj:8.3f} {_common.peak_rss_mib():13.0f}", flush=True)
    if args.scipy > 0:
        from tests.scipy_reference import simulate_reference

        times = []
        for i in range(args.scipy):
            start = time.perf_counter()
            ref = simulate_reference(args.reference, x_all[i], float(ph_all[i]), args.horizon,
                                     max_step=config.step)
            times.append(time.perf_counter() - start)
            print(f"scipy DOP853 (rtol 1e-11, max_step = check spacing {config.step} s) "
                  f"trajectory {i}: {times[-1]:.2f} s, {ref['n_events']} events", flush=True)
        scipy_per = float(np.mean(times))
        print(f"ratio scipy per-trajectory / engine per-trajectory (batch {args.batches[-1]}): "
              f"{scipy_per / per_traj:.0f}x")


if __name__ == "__main__":
    main()
