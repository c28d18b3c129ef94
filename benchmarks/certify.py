"""Certified inter-event bound on a built-in sweep region: time, bound, and tightness.

    python benchmarks/certify.py [--config experiments/case1.toml] [--n 16384] [--budget 600]
        [--x0-box=LO:HI] [--phases LO:HI] [--horizon T] [--premises-side-by-side]

Runs ``etverify.certify.certify`` on the config's region (its x(0) box, phases and horizon)
and, on the same run, simulates the config's own N sampled trajectories (same seed, same
sampling as ``etverify sweep``) to print the observed minimum inter-event time, the ratio
observed / certified (issue 6 targets <= 10 for Case I, in under 10 minutes on 2 cores), and
whether every observed gap is above the bound. ``--n 0`` skips the simulation.
``--x0-box``, ``--phases``, ``--horizon`` replace the config's region (as in ``etverify
certify``). ``--premises-side-by-side`` runs certify first without its premise checks, then
with them, and prints the time ratio (the premises' cost, measured in one run).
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
    ap.add_argument("--x0-box", default=None, help="LO:HI, comma-separated vectors")
    ap.add_argument("--phases", default=None, help="LO:HI")
    ap.add_argument("--horizon", type=float, default=None)
    ap.add_argument("--premises-side-by-side", action="store_true")
    args = ap.parse_args()
    overrides = {} if args.n in (None, 0) else {"n": args.n}
    cfg = load_config(args.config, overrides)
    problem, reference = resolve_problem(cfg)
    x_lo, x_hi = np.asarray(cfg.x0_lo), np.asarray(cfg.x0_hi)
    if args.x0_box:
        x_lo, x_hi = (np.array([float(v) for v in s.split(",")]) for s in args.x0_box.split(":"))
    p_lo, p_hi = cfg.phase_lo, cfg.phase_hi
    if args.phases:
        p_lo, p_hi = (float(v) for v in args.phases.split(":"))
    horizon = cfg.horizon if args.horizon is None else args.horizon
    region = Region(x_lo, x_hi, p_lo, p_hi, horizon)
    if args.premises_side_by_side:
        t0 = time.perf_counter()
        bare = certify(problem, reference, region, policy=cfg.L_policy, budget_s=args.budget,
                       rtol=args.rtol, check_premises=False)
        wall_bare = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = certify(problem, reference, region, policy=cfg.L_policy, budget_s=args.budget,
                  rtol=args.rtol)
    wall = time.perf_counter() - t0
    if args.premises_side_by_side:
        print(f"  without premises: T {bare.T_certified:.16g} s, {wall_bare:.1f} s; with: "
              f"T {res.T_certified:.16g} s, {wall:.1f} s, guarantee {res.guarantee} "
              f"({', '.join(f'{p.status}' for p in res.premise_verdicts)}); time ratio "
              f"{wall / wall_bare:.2f}")
    print(f"{problem.name}/{reference.name} L {cfg.L_policy}: x0 in {x_lo.tolist()}.."
          f"{x_hi.tolist()}, phases [{p_lo:g}, {p_hi:g}], {horizon:g} s")
    print(f"  T_certified {res.T_certified:.6g} s (bound at box centres {res.T_centres:.6g} s), "
          f"{res.boxes} boxes, {res.rounds} rounds, converged {res.converged}")
    print(f"  certify wall time {wall:.1f} s, peak RSS {_common.peak_rss_mib():.0f} MiB")
    if args.n == 0:
        return
    if args.x0_box or args.phases or args.horizon is not None:
        print("  (no simulation: the config's sample lies in the config's region, not this one)")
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
