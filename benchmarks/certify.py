"""Certified inter-event bound on a built-in sweep region: time, bound, and tightness.

    python benchmarks/certify.py [--config experiments/case1.toml] [--n 16384] [--budget 600]

Runs ``etverify.certify.certify`` on the config's region (its x(0) box, phases and horizon)
and, on the same run, simulates the config's own N sampled trajectories (same seed, same
sampling as ``etverify sweep``) to print the observed minimum inter-event time, the ratio
observed / certified (issue 6 targets <= 10 for Case I, in under 10 minutes on 2 cores), and
whether every observed gap is above the bound. ``--n 0`` skips the simulation.
"""

from __future__ import annotations

import argparse
import math
import time

import _common
import numpy as np

import etverify
from etverify.certify import Region, certify
from etverify.engine import EngineConfig, simulate
from etverify.sweep import load_config, resolve_problem, sample_initial_states

etverify.configure()  # float64 and one CPU device per core, before any JAX computation


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--config", default=str(_common.ROOT / "experiments" / "case1.toml"))
    ap.add_argument("--n", type=int, default=None, help="trajectories (default: the config's)")
    ap.add_argument("--budget", type=float, default=600.0)
    ap.add_argument("--rtol", type=float, default=0.05)
    args = ap.parse_args()
    overrides = {} if args.n in (None, 0) else {"n": args.n}
    cfg = load_config(args.config, overrides)
    problem, reference = resolve_problem(cfg)
    region = Region(np.asarray(cfg.x0_lo), np.asarray(cfg.x0_hi), cfg.phase_lo, cfg.phase_hi,
                    cfg.horizon)
    t0 = time.perf_counter()
    res = certify(problem, reference, region, policy=cfg.L_policy, budget_s=args.budget,
                  rtol=args.rtol)
    wall = time.perf_counter() - t0
    print(f"{problem.name}/{reference.name} L {cfg.L_policy}: x0 in {list(cfg.x0_lo)}.."
          f"{list(cfg.x0_hi)}, phases [{cfg.phase_lo:g}, {cfg.phase_hi:g}], {cfg.horizon:g} s")
    print(f"  T_certified {res.T_certified:.6g} s (bound at box centres {res.T_centres:.6g} s), "
          f"{res.boxes} boxes, {res.rounds} rounds, converged {res.converged}")
    print(f"  certify wall time {wall:.1f} s, peak RSS {_common.peak_rss_mib():.0f} MiB")
    if args.n == 0:
        return
    x0s, phases = sample_initial_states(cfg, problem.n)
    t1 = time.perf_counter()
    ro = simulate(problem, reference, x0s, phases,
                  EngineConfig(horizon=cfg.horizon, step=cfg.step, L_policy=cfg.L_policy,
                               max_events=cfg.max_events))
    gaps = np.diff(ro.event_times, axis=1)
    observed = float(np.nanmin(gaps))
    below = int(np.sum(gaps < res.T_certified))
    print(f"  {len(x0s)} simulated trajectories ({time.perf_counter() - t1:.1f} s): observed "
          f"minimum inter-event time {observed:.6g} s, observed / certified "
          f"{observed / res.T_certified if res.T_certified > 0 else math.inf:.3g}, "
          f"gaps below the bound: {below}")


if __name__ == "__main__":
    main()
