"""Where a certified inter-event bound loses to the observed minimum: the event-state set or the
per-box check.

    python benchmarks/certify_slack.py [--problem spring] [--reference case1] [--n 2048]
        [--set-samples 100000] [--x0-box=LO:HI] [--phases LO:HI] [--horizon T] [--seed 0]

``certify`` bounds the inter-event time over a set of possible event states (step 1: the
sublevel set ``V(xt) <= V_bar``, ``||xt|| >= r``, times the reference's states) by a check
per box (step 2). Its bound can be no better than step 2's bound at the worst single point of
that set (``etverify.certify.point_bounds``). This script evaluates that point bound

- at the event states of ``--n`` simulated trajectories from the region (the engine's event
  times, the states replayed by ``etverify.timing._simulated.replay``; not for inputs with
  jumps), next to the observed minimum gap: their ratio is what step 2 gives up where
  trajectories go;
- at ``--set-samples`` random points of the event-state set: its minimum is about what
  certify reaches with boxes shrunk to points (its ``T_centres``);
- at those points inside the box ``|xt_j| <= f max|xt_j(t_i)|`` (the largest tracking error
  of the simulated events, per coordinate, scaled by ``f``): what a certificate whose event set
  were cut down to a reachable box of that size could give.

All figures are measured in this run; nothing is a certificate except the point bounds
themselves (each is sound for its own state).
"""

from __future__ import annotations

import argparse
import math
import time

import _common  # noqa: F401  (puts the repository on sys.path)
import jax
import numpy as np

import etverify
from etverify.certify import Region, event_states, point_bounds
from etverify.engine import EngineConfig, simulate
from etverify.problem._loader import load_problem
from etverify.timing._simulated import replay

FACTORS = (1.0, 1.1, 1.25, 1.5, 2.0)


def _box(text: str, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``LO:HI``, each a number (every coordinate) or ``n`` comma-separated numbers."""
    lo, hi = (np.array([float(v) for v in part.split(",")]) for part in text.split(":"))
    return np.broadcast_to(lo, (n,)).copy(), np.broadcast_to(hi, (n,)).copy()


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--problem", default="spring")
    ap.add_argument("--reference", default=None)
    ap.add_argument("--n", type=int, default=2048, help="simulated trajectories")
    ap.add_argument("--set-samples", type=int, default=100_000,
                    help="random points of the event-state set")
    ap.add_argument("--x0-box", default="-5:5")
    ap.add_argument("--phases", default=f"0:{2 * math.pi!r}")
    ap.add_argument("--horizon", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    etverify.configure()
    problem = load_problem(args.problem)
    ref = problem.reference(args.reference) if args.reference else \
        next(iter(problem.references.values()))
    n = problem.n
    lo, hi = _box(args.x0_box, n)
    p_lo, p_hi = (float(v) for v in args.phases.split(":"))
    region = Region(lo, hi, p_lo, p_hi, args.horizon).validated(n)
    rng = np.random.default_rng(args.seed)

    print(f"{problem.name}, {ref.name}: x(0) in [{lo.tolist()}, {hi.tolist()}], phases "
          f"[{p_lo:g}, {p_hi:g}], horizon {args.horizon:g} s")
    gap_min = None
    if not ref.has_jumps and args.n > 0:
        t0 = time.perf_counter()
        x0s = rng.uniform(lo, hi, (args.n, n))
        phases = rng.uniform(p_lo, p_hi, args.n)
        ro = simulate(problem, ref, x0s, phases, EngineConfig(horizon=args.horizon))
        times = ro.event_times[:, :max(1, int(ro.n_events.max()) + 1)]
        rep = replay(problem, ref, x0s, phases, times, args.horizon)
        ok = np.isfinite(times) & (times <= args.horizon) & rep.synced & ~rep.crowded[:, None]
        nxt = np.concatenate([times[:, 1:], np.full((args.n, 1), np.nan)], 1)
        bi, ei = np.nonzero(ok)
        xt = rep.xt[bi, ei]
        theta = phases[bi] + times[bi, ei]
        gap = nxt[bi, ei] - times[bi, ei]
        T = point_bounds(problem, ref, region, xt, theta)
        k = int(np.argmin(T))
        gap_min = float(np.nanmin(gap))
        reach = np.max(np.abs(xt), axis=0)
        print(f"simulated: {args.n} trajectories, {len(bi)} events ({time.perf_counter() - t0:.0f}"
              f" s); observed minimum gap {gap_min:.6e} s")
        print(f"  largest |xt_j| at the events: {np.round(reach, 4).tolist()}, largest "
              f"||xt|| {float(np.linalg.norm(xt, axis=1).max()):.4f}")
        print(f"  point bound at the event states: min {T[k]:.6e} s at xt = "
              f"{np.round(xt[k], 4).tolist()}, reference time {theta[k]:.4f} (the gap after it "
              f"{gap[k]:.6e} s); observed min / this = {gap_min / T[k]:.4f}")
        below = int(np.sum(gap < T - 1e-9))
        print(f"  events whose gap is below their point bound: {below} (must be 0)")
    else:
        reach = None
        print("event states not replayed (an input with jumps, or --n 0)")

    # random points of the event-state set {V <= V_bar, ||xt|| >= r} x reference times
    states = event_states(problem, ref, region)
    V_bar, R0_max, rho = states.V_bar, states.R0_max, states.rho
    V = jax.jit(jax.vmap(problem.lyapunov.V))
    pts, need = [], args.set_samples
    while need > 0:
        cand = rng.uniform(-rho, rho, (4 * need + 1024, n))
        inside = (np.asarray(V(cand)) <= V_bar) & (np.linalg.norm(cand, axis=1) >= problem.r)
        pts.append(cand[inside][:need])
        need -= len(pts[-1])
    pts = np.concatenate(pts)
    th = rng.uniform(p_lo, p_hi + args.horizon, len(pts))
    t0 = time.perf_counter()
    Ts = point_bounds(problem, ref, region, pts, th)
    k = int(np.argmin(Ts))
    print(f"event-state set (V_bar {V_bar:.6g}, R0_max {R0_max:.6g}, ball radius {rho:.4g}): "
          f"{len(pts)} points ({time.perf_counter() - t0:.0f} s); min point bound "
          f"{Ts[k]:.6e} s at xt = {np.round(pts[k], 4).tolist()}")
    if gap_min is not None:
        print(f"  observed min / this = {gap_min / Ts[k]:.4f}")
    if reach is not None:
        print("\n| box |xt_j| <= f x (largest at the events) | points | min point bound s | "
              "observed min / bound |")
        print("|---|---|---|---|")
        for f in FACTORS:
            m = np.all(np.abs(pts) <= f * reach[None, :], axis=1)
            if m.any():
                b = float(Ts[m].min())
                print(f"| f = {f:g} | {int(m.sum())} | {b:.6e} | {gap_min / b:.4f} |")


if __name__ == "__main__":
    main()
