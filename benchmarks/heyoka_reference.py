"""The paper's spring example (Case I) in heyoka: a Taylor integrator with polynomial event
detection, an independent reference for the engine's event counts and times.

    python benchmarks/heyoka_reference.py [--n 16384] [--horizon 10] [--workers 2]
                                          [--batch 1] [--tol 1e-12] [--no-engine]

Written from tests/scipy_reference.py's model and event semantics (docs/theory.md section 1),
with its constants; nothing here calls the engine's integrator or locator. State
``[xt1, xt2, xd1, xd2, w1, w2]`` with ``v = w1 = -sin(t + phase)`` from the oscillator
``w' = [w2, -w1]``; the held control ``u``, ``xi(t_i)`` and ``W_i`` are runtime parameters.

- The trigger ``W_i^T |e| >= ||xt||`` (``e = xi(t_i) - xi``) is ``max_p g_p >= 0`` over the
  32 sign patterns ``p`` of ``e``, ``g_p = sum_j p_j W_ij e_j - ||xt||``: each ``g_p`` is a
  smooth event function (``||xt||`` is the square root of a polynomial), and the first upward
  crossing of the maximum is the first upward crossing of one of them. heyoka isolates every
  root of each event function's Taylor polynomial over a step, so a window however short in
  which one is positive is seen. (Tracking the one pattern in force instead, flipped at the
  zeros of each ``e_j`` by five more events, gave the same counts on 16 trajectories but ran
  slower here: five times as many Python callbacks.)
- ``h = ||xt||^2 - r^2``: its upward crossing is ``t_0`` before the first event, and after it
  an exit from the r-ball, which fires when the trigger already holds there ("exit").
- A crossing of some ``g_p`` fires when ``||xt|| >= r`` there ("trigger"); inside the r-ball
  nothing fires. Before ``t_0`` the weights are 0, so no ``g_p`` can cross.
- At an event: ``L_i = min(L_{i-1}, L(||xt(t_i)||))`` (adaptive, Remark rem:Li), ``W_i = w
  L_i``, ``u = gamma(xi(t_i))``.

The comparison runs the engine on the built-in sweep's initial states (experiments/case1.toml)
and lists each trajectory whose event count differs, with the kind of the first event where
the two event lists part (``t0``, ``trigger``, ``exit``) and where that event lies relative to
the r-sphere. Trajectories are spread over worker processes (``--workers``); ``--batch`` > 1
uses heyoka's SIMD batch integrator with that many trajectories per integrator.
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import time
from typing import NamedTuple

import _common
import numpy as np

from tests.scipy_reference import D1, MU_FACTOR, R_TRIG, W_FACTOR, K, gamma

KINDS = ("t0", "trigger", "exit")
_R2 = R_TRIG * R_TRIG


def _system():
    """The flow, the trigger for each of the 32 sign patterns of ``e`` and ``h``."""
    import heyoka as hy

    xt1, xt2, xd1, xd2, w1, w2 = hy.make_vars("xt1", "xt2", "xd1", "xd2", "w1", "w2")
    u = hy.par[0]
    hold = [hy.par[1 + j] for j in range(5)]
    W = [hy.par[6 + j] for j in range(5)]
    x1 = xt1 + xd1
    sys = [(xt1, xt2), (xt2, -(xt2 + xd2) - x1 * x1 * x1 + u - w1), (xd1, xd2), (xd2, w1),
           (w1, w2), (w2, -w1)]
    e = [hold[0] - xt1, hold[1] - xt2, hold[2] - xd1, hold[3] - xd2, hold[4] - w1]
    norm = hy.sqrt(xt1 * xt1 + xt2 * xt2)
    g = [hy.sum([float(p) * W[j] * e[j] for j, p in enumerate(pattern)]) - norm
         for pattern in itertools.product((1.0, -1.0), repeat=5)]
    h = xt1 * xt1 + xt2 * xt2 - _R2
    return sys, g, h


def _trigger_value(state, pars):
    """``W^T |e| - ||xt||`` at ``state`` with the held values in ``pars``."""
    total = 0.0
    for j in range(5):
        total += float(pars[6 + j]) * abs(float(pars[1 + j]) - float(state[j]))
    return total - math.hypot(float(state[0]), float(state[1]))


class _Recorder:
    """Fires events into ``times``/``kinds`` and sets the parameters: the held control,
    ``xi(t_i)`` and ``W_i``."""

    def __init__(self):
        self.times, self.kinds, self.L = [], [], None

    def fire(self, t, state, pars, kind):
        s = math.hypot(float(state[0]), float(state[1]))
        c = 3.0 * (MU_FACTOR * s + D1) ** 2
        here = (c + abs(K[0, 0]), abs(K[0, 1]), c, 1.0, 1.0)  # L(||xt(t_i)||)
        # Remark rem:Li: L_i = min(L_{i-1}, L(||xt(t_i)||)), componentwise
        self.L = here if self.L is None else tuple(min(a, b) for a, b in zip(self.L, here))
        xi = [float(v) for v in state[:5]]
        pars[0] = gamma(xi)
        for j in range(5):
            pars[1 + j] = xi[j]
            pars[6 + j] = W_FACTOR * self.L[j]
        self.times.append(float(t))
        self.kinds.append(kind)


def make_integrator(tol: float, batch: int = 1):
    """A heyoka integrator for the model (scalar, or SIMD over ``batch`` trajectories) and the
    recorders its event callbacks write to (one per batch lane).

    Events: each ``g_p`` upward (the trigger, fires when ``||xt|| >= r``) and ``h`` upward
    (``t_0``, or an exit that fires when the trigger holds)."""
    import heyoka as hy

    sys, g, h = _system()
    recorders = [_Recorder() for _ in range(batch)]
    up = hy.event_direction.positive

    def trigger(rec, t, state, pars):
        if float(state[0]) ** 2 + float(state[1]) ** 2 >= _R2:
            rec.fire(t, state, pars, "trigger")

    def sphere(rec, t, state, pars):
        if not rec.times:
            rec.fire(t, state, pars, "t0")
        elif _trigger_value(state, pars) >= 0.0:
            rec.fire(t, state, pars, "exit")

    if batch == 1:
        def scalar(fn):
            return lambda ta, d: fn(recorders[0], ta.time, ta.state, ta.pars) or True

        events = [hy.t_event(gp, callback=scalar(trigger), direction=up) for gp in g]
        events.append(hy.t_event(h, callback=scalar(sphere), direction=up))
        ta = hy.taylor_adaptive(sys, [0.0] * 6, pars=[0.0] * 11, tol=tol, t_events=events)
        return ta, recorders

    def batched(fn):
        def cb(ta, d, i):
            pars = ta.pars[:, i].copy()
            fn(recorders[i], ta.time[i], ta.state[:, i], pars)
            ta.pars[:, i] = pars
            return True
        return cb

    events = [hy.t_event_batch(gp, callback=batched(trigger), direction=up) for gp in g]
    events.append(hy.t_event_batch(h, callback=batched(sphere), direction=up))
    ta = hy.taylor_adaptive_batch(sys, np.zeros((6, batch)), pars=np.zeros((11, batch)),
                                  tol=tol, t_events=events)
    return ta, recorders


def _initial_state(x0, phase):
    xd0 = np.array([math.pi / 3 + math.sin(phase), math.cos(phase)])
    return np.concatenate([np.asarray(x0, np.float64) - xd0, xd0,
                           [-math.sin(phase), -math.cos(phase)]])


def run_trajectories(x0s, phases, horizon: float, tol: float = 1e-12, batch: int = 1):
    """Event times and kinds of each trajectory: ``[(times array, kinds list), ...]``."""
    ta, recorders = make_integrator(tol, batch)
    out = []
    for start in range(0, len(x0s), batch):
        idx = list(range(start, min(start + batch, len(x0s))))
        lanes = idx + [idx[-1]] * (batch - len(idx))  # pad the last SIMD batch
        for rec in recorders:
            rec.__init__()
        y0 = np.stack([_initial_state(x0s[i], phases[i]) for i in lanes], axis=-1)
        if batch == 1:
            ta.time = 0.0
            ta.state[:] = y0[:, 0]
            ta.pars[:] = 0.0
        else:
            ta.set_time(np.zeros(batch))
            ta.state[:] = y0
            ta.pars[:] = 0.0
        ta.reset_cooldowns()
        for k in range(batch):  # t_0 = 0 when the start is outside the r-ball
            if math.hypot(y0[0, k], y0[1, k]) >= R_TRIG:
                if batch == 1:
                    recorders[0].fire(0.0, ta.state, ta.pars, "t0")
                else:
                    pars = ta.pars[:, k].copy()
                    recorders[k].fire(0.0, y0[:, k], pars, "t0")
                    ta.pars[:, k] = pars
        if batch == 1:
            ta.propagate_until(horizon)
        else:
            ta.propagate_until(np.full(batch, horizon))
        for rec in recorders[:len(idx)]:
            out.append((np.array(rec.times), list(rec.kinds)))
    return out


def _chunk_worker(args):
    x0s, phases, horizon, tol, batch = args
    start = time.perf_counter()
    res = run_trajectories(x0s, phases, horizon, tol, batch)
    return res, time.perf_counter() - start


def run_parallel(x0s, phases, horizon: float, tol: float = 1e-12, workers: int = 2,
                 batch: int = 1, pieces: int = 64):
    """:func:`run_trajectories` over ``workers`` processes (``pieces`` chunks, in order):
    ``(results, wall seconds, summed worker seconds)``. The integrators are built (compiled
    by LLVM) in each worker, inside the timed region."""
    import multiprocessing as mp

    n = len(x0s)
    bounds = np.linspace(0, n, min(pieces, n) + 1).astype(int)
    jobs = [(x0s[a:b], phases[a:b], horizon, tol, batch) for a, b in zip(bounds, bounds[1:])
            if b > a]
    start = time.perf_counter()
    if workers <= 1:
        parts = [_chunk_worker(j) for j in jobs]
    else:
        with mp.get_context("fork").Pool(workers) as pool:
            parts = pool.map(_chunk_worker, jobs, chunksize=1)
    wall = time.perf_counter() - start
    results = [r for part, _ in parts for r in part]
    return results, wall, sum(s for _, s in parts)


def sweep_initial_states(n: int):
    """The initial states and phases of experiments/case1.toml's sweep (its first ``n``)."""
    from etverify.sweep import load_config, sample_initial_states

    cfg = load_config(_common.ROOT / "experiments" / "case1.toml")
    x0s, phases = sample_initial_states(cfg, 2)
    return x0s[:n], phases[:n]


def first_difference(times_a, times_b, tol: float = 1e-6):
    """Index of the first event where the two lists part (times more than ``tol`` apart, or
    one list ends), or None where they agree."""
    k = min(len(times_a), len(times_b))
    far = np.flatnonzero(np.abs(times_a[:k] - times_b[:k]) > tol)
    if far.size:
        return int(far[0])
    return None if len(times_a) == len(times_b) else k


def compare(x0s, phases, heyoka_results, engine, horizon: float):
    """Print each trajectory whose event count differs between heyoka and the engine, with
    the kind and place of the first event where they part; returns the number that differ."""
    counts_h = np.array([len(t) for t, _ in heyoka_results])
    counts_e = np.asarray(engine.n_events)
    differ = np.flatnonzero(counts_h != counts_e)
    same = counts_h == counts_e
    diffs = []
    for i in np.flatnonzero(same):
        times_h = heyoka_results[i][0]
        times_e = engine.event_times[i, :counts_e[i]]
        if len(times_h):
            diffs.append(np.max(np.abs(times_h - times_e)))
    print(f"event counts equal on {int(same.sum())} of {len(counts_h)}; over those, the "
          f"largest |event time difference| {max(diffs, default=0.0):.3g} s (median of the "
          f"per-trajectory maxima {float(np.median(diffs)) if diffs else 0.0:.3g} s)")
    for i in differ:
        times_h, kinds_h = heyoka_results[i]
        times_e = engine.event_times[i, :counts_e[i]]
        k = first_difference(times_h, times_e)
        where = ""
        if k is not None:
            t_h = times_h[k] if k < len(times_h) else math.nan
            t_e = times_e[k] if k < len(times_e) else math.nan
            kind = kinds_h[k] if k < len(kinds_h) else "(none in heyoka)"
            where = (f"; first parting at event {k}: heyoka t = {t_h:.9f} ({kind}), engine "
                     f"t = {t_e:.9f}")
            if k < len(times_h) and k + 1 < len(times_e):
                where += f" then {times_e[k + 1]:.9f}"
        print(f"  trajectory {i}: x0 = {x0s[i].tolist()}, phase = {phases[i]!r}: engine "
              f"{counts_e[i]}, heyoka {counts_h[i]}{where}", flush=True)
    return len(differ)


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=16384, help="trajectories (the sweep's first n)")
    ap.add_argument("--horizon", type=float, default=10.0)
    ap.add_argument("--tol", type=float, default=1e-12, help="heyoka's tolerance")
    ap.add_argument("--workers", type=int, default=len(os.sched_getaffinity(0)))
    ap.add_argument("--batch", type=int, default=1, help="heyoka SIMD batch size (1: scalar)")
    ap.add_argument("--no-engine", action="store_true", help="heyoka only (no comparison)")
    ap.add_argument("--save", help="write heyoka's events to this .npz file")
    ap.add_argument("--load", help="compare the engine with heyoka's events saved in this "
                    ".npz file (from --save, same --n and --horizon) instead of running heyoka")
    args = ap.parse_args()
    x0s, phases = sweep_initial_states(args.n)
    if args.load:
        results = load_results(args.load)
        if len(results) != args.n:
            raise SystemExit(f"{args.load} holds {len(results)} trajectories, not {args.n}")
        compare_with_engine(args, x0s, phases, results)
        return
    results, wall, worker_s = run_parallel(x0s, phases, args.horizon, args.tol, args.workers,
                                           args.batch)
    if args.save:
        save_results(args.save, results)
    counts = np.array([len(t) for t, _ in results])
    kinds = {k: sum(kk.count(k) for _, kk in results) for k in KINDS}
    print(f"heyoka {args.n} trajectories, {args.horizon} s, tol {args.tol:g}, {args.workers} "
          f"workers, batch {args.batch}: {wall:.2f} s wall ({worker_s:.2f} s in workers), mean "
          f"events {counts.mean():.2f}, kinds {kinds}, load average "
          f"{tuple(round(v, 2) for v in os.getloadavg())}", flush=True)
    if not args.no_engine:
        compare_with_engine(args, x0s, phases, results)


def save_results(path, results):
    counts = np.array([len(t) for t, _ in results])
    times = np.concatenate([t for t, _ in results]) if results else np.zeros(0)
    kinds = np.array([KINDS.index(k) for _, kk in results for k in kk], dtype=np.int8)
    np.savez_compressed(path, counts=counts, times=times, kinds=kinds)


def load_results(path):
    with np.load(path) as data:  # each data[key] reads the array again: read each once
        counts, times, kinds = data["counts"], data["times"], data["kinds"]
    ends = np.cumsum(counts)
    starts = ends - counts
    return [(times[a:b].copy(), [KINDS[k] for k in kinds[a:b]]) for a, b in zip(starts, ends)]


class _Events(NamedTuple):
    """The engine's event counts and times, chunk results joined."""

    n_events: np.ndarray
    event_times: np.ndarray


def compare_with_engine(args, x0s, phases, results):
    import etverify
    from etverify.engine import EngineConfig, simulate
    from etverify.problem import load_problem

    etverify.configure()
    start = time.perf_counter()
    problem, config = load_problem("spring"), EngineConfig(horizon=args.horizon)
    # in chunks of 1024, as a sweep runs it: one call over 16384 lanes of 10 s took more than
    # this machine's 24 GB
    parts = [simulate(problem, "case1", x0s[i:i + 1024], phases[i:i + 1024], config)
             for i in range(0, len(x0s), 1024)]
    width = max(p.event_times.shape[1] for p in parts)
    engine = _Events(np.concatenate([p.n_events for p in parts]),
                     np.concatenate([np.pad(p.event_times,
                                            ((0, 0), (0, width - p.event_times.shape[1])),
                                            constant_values=np.nan) for p in parts]))
    print(f"engine: {time.perf_counter() - start:.2f} s (compilation included)")
    compare(x0s, phases, results, engine, args.horizon)


if __name__ == "__main__":
    main()
