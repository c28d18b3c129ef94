"""Step refinement study: default settings vs a 10x finer step (and vs step-end checks only).

    python benchmarks/refinement.py [--n 4096] [--reference case1] [--seed 0]

Prints the share of trajectories whose event count changes between the default step and a
step 10x finer, over random initial states in [-5, 5]^2 and phases in [0, 2 pi); and the same
for the engine without its interpolant probe (checks at step ends only), to show how often
short event windows occur and that the probe catches them.
"""

from __future__ import annotations

import argparse
import time

import _common
import numpy as np

import etverify
from etverify.engine import EngineConfig, simulate
from etverify.problem import load_problem

etverify.configure()  # float64 and one CPU device per core, before any JAX computation


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=4096)
    ap.add_argument("--reference", default="case1")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--horizon", type=float, default=10.0)
    args = ap.parse_args()
    problem = load_problem("spring")
    x0s, phases = _common.random_batch(args.n, seed=args.seed)
    base = EngineConfig(horizon=args.horizon)
    runs = {
        "default": base,
        "step/10": base._replace(step=base.step / 10),
        "no probe": base._replace(interpolant_check=False),
    }
    out = {}
    for name, config in runs.items():
        start = time.perf_counter()
        out[name] = simulate(problem, args.reference, x0s, phases, config)
        print(f"{name:9s}: step {config.step:g} s, {time.perf_counter() - start:.1f} s, "
              f"mean events {out[name].n_events.mean():.2f}, probes {out[name].n_probes.sum()}, "
              f"flags overflow/diverged/truncated {out[name].overflow.sum()}/"
              f"{out[name].diverged.sum()}/{out[name].truncated.sum()}", flush=True)
    fine = out["step/10"].n_events
    for name in ("default", "no probe"):
        changed = out[name].n_events != fine
        idx = np.flatnonzero(changed)
        print(f"{name:9s} vs step/10: {changed.sum()} of {args.n} trajectories change their "
              f"event count ({100 * changed.mean():.3f} %)")
        for i in idx[:5]:
            print(f"    x0={x0s[i].round(6).tolist()} phase={phases[i]:.6f}: "
                  f"{out[name].n_events[i]} vs {fine[i]} events")
    t_fine = out["step/10"].event_times
    t_def = out["default"].event_times
    same = out["default"].n_events == fine
    k = min(50, t_def.shape[1])
    diff = np.nanmax(np.abs(t_def[same, :k] - t_fine[same, :k]))
    print(f"max |event time difference| over the first {k} events where counts agree: {diff:.3g} s")


if __name__ == "__main__":
    main()
