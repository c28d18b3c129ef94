"""Certified inter-event bound on a built-in sweep region: time, bound, and tightness.

    python benchmarks/certify.py [--config experiments/case1.toml] [--n 16384] [--budget 600]
        [--x0-box=LO:HI] [--phases LO:HI] [--horizon T] [--premises-side-by-side]

Runs ``etverify.certify.certify`` on the config's region (its x(0) box, phases and horizon)
and, on the same run, simulates the config's own N sampled trajectories (same seed, same
sampling as ``etverify sweep``) to print the observed minimum inter-event time, the ratio
observed / certified (the target: <= 10 for Case I, in under 10 minutes on 2 cores), and
whether every observed gap is above the bound. ``--n 0`` skips the simulation.
``--x0-box``, ``--phases``, ``--horizon`` replace the config's region (as in ``etverify
certify``). ``--premises-side-by-side`` runs certify without its premise checks and with them,
each in a fresh child process (both compile everything: a warm second run would hide the
first one's compilation), one after the other in one invocation, and prints the time ratio
(the premises' cost).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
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
    ap.add_argument("--rtol", type=float, default=0.04)
    ap.add_argument("--x0-box", default=None, help="LO:HI, comma-separated vectors")
    ap.add_argument("--phases", default=None, help="LO:HI")
    ap.add_argument("--horizon", type=float, default=None)
    ap.add_argument("--premises-side-by-side", action="store_true")
    ap.add_argument("--one", choices=("bare", "premises"), default=None,
                    help=argparse.SUPPRESS)  # a child of --premises-side-by-side
    args = ap.parse_args()
    if args.premises_side_by_side:
        return side_by_side(args)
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
    t0 = time.perf_counter()
    res = certify(problem, reference, region, policy=cfg.L_policy, budget_s=args.budget,
                  rtol=args.rtol, check_premises=args.one != "bare")
    wall = time.perf_counter() - t0
    if args.one:
        print(json.dumps({"T": res.T_certified, "wall": wall, "guarantee": res.guarantee,
                          "premises": [p.status for p in res.premise_verdicts]}))
        return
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


def side_by_side(args):
    """Certify without and with the premise checks, each in a fresh process."""
    base = [sys.executable, __file__, "--config", args.config, "--n", "0",
            "--budget", str(args.budget), "--rtol", str(args.rtol)]
    for flag in ("x0_box", "phases", "horizon"):
        if getattr(args, flag) is not None:
            base.append(f"--{flag.replace('_', '-')}={getattr(args, flag)}")
    runs = {}
    for mode in ("bare", "premises"):
        wall, rc, peak, lines, tail, _ = _common.run_child(base + ["--one", mode])
        if rc != 0 or not lines:
            raise SystemExit(f"{mode} run failed (exit {rc}): {tail}")
        runs[mode] = dict(json.loads(lines[-1]), process=wall, peak=peak)
    b, p = runs["bare"], runs["premises"]
    print(f"  without premises: T {b['T']:.16g} s, certify {b['wall']:.1f} s (process "
          f"{b['process']:.1f} s, {b['peak']:.0f} MiB)")
    print(f"  with premises:    T {p['T']:.16g} s, certify {p['wall']:.1f} s (process "
          f"{p['process']:.1f} s, {p['peak']:.0f} MiB), guarantee {p['guarantee']} "
          f"({', '.join(p['premises'])})")
    print(f"  time ratio with / without: {p['wall'] / b['wall']:.2f} (certify calls), "
          f"{p['process'] / b['process']:.2f} (processes)")


if __name__ == "__main__":
    main()
