"""Case I sweep speed: the batched engine at N=4096 against diffrax on a sample of the same
initial states.

    python benchmarks/sweep.py [--n 4096] [--sample 6] [--seed 0] [--horizon 10]

Needs the benchmark-only extra: ``pip install -e .[bench]`` (diffrax).

The engine runs the whole batch once (after a compile at a tiny horizon; the horizon is a
runtime argument, so the compiled function is reused). diffrax integrates the same
event-triggered closed loop, written here from docs/theory.md section 1 and not from the engine's
internals: Tsit5 with a PID controller (rtol 1e-8, atol 1e-10, dtmax = the engine's check
spacing), a ``diffrax.Event`` on ``min(L_i^T |xi_i - xi| - threshold(max(s, r)), s - r)``
crossing upward, located by bisection on the step's dense interpolant, and a Python loop
over events that restarts one jitted single-segment solve with the new held control. The
same loop is also run jitted and vmapped over the sample (a ``lax.while_loop`` over events
around the segment solve, one compiled call for the whole sample, compile excluded): the
like-for-like comparison with the engine's batch. The comparison is a ratio of per-trajectory
times measured in one run (the machine is shared).
"""

from __future__ import annotations

import argparse
import functools
import time

import _common
import jax
import jax.numpy as jnp
import numpy as np

import etverify
from etverify.engine import EngineConfig, simulate
from etverify.problem import load_problem

etverify.configure()  # float64 and one CPU device per core, before any JAX computation

N_COMPARE = 50  # event times compared over the first this many events


def make_diffrax_loop(problem, reference_name: str, step: float):
    import diffrax
    import optimistix as optx

    ref = problem.references[reference_name]
    n = problem.n
    r = float(problem.r)

    def xi_of(y):
        x, xd, w = y[:n], y[n:2 * n], y[2 * n:]
        return jnp.concatenate([x - xd, xd, jnp.atleast_1d(ref.exo_output(w, 0))])

    def vector_field(t, y, args):
        u, _, _, _ = args
        x, xd, w = y[:n], y[n:2 * n], y[2 * n:]
        v = ref.exo_output(w, 0)
        return jnp.concatenate([problem.plant(x, u), ref.dynamics(xd, v), ref.exo_dynamics(w)])

    def cond_fn(t, y, args, **kwargs):
        _, xi_hold, L, started = args
        xi = xi_of(y)
        s = jnp.sqrt(jnp.sum(xi[:n] ** 2))
        h1 = jnp.sum(L * jnp.abs(xi_hold - xi)) - problem.trigger_threshold(jnp.maximum(s, r))
        h2 = s - r
        return jnp.where(started, jnp.minimum(h1, h2), h2)

    term = diffrax.ODETerm(vector_field)
    solver = diffrax.Tsit5()
    controller = diffrax.PIDController(rtol=1e-8, atol=1e-10, dtmax=step)
    event = diffrax.Event(cond_fn, root_finder=optx.Bisection(rtol=1e-14, atol=1e-10),
                          direction=True)

    # under vmap every lane runs the root find, also a lane whose step holds no root: there
    # the bracket check would raise, so the batched solve lets Bisection widen its bracket
    # (a lane with a root brackets it anyway, so its result is the same)
    event_vmap = diffrax.Event(cond_fn, root_finder=optx.Bisection(
        rtol=1e-14, atol=1e-10, expand_if_necessary=True), direction=True)

    def solve(t0, t1, y0, u, xi_hold, L, started, ev):
        sol = diffrax.diffeqsolve(term, solver, t0, t1, step, y0, args=(u, xi_hold, L, started),
                                  stepsize_controller=controller, event=ev,
                                  saveat=diffrax.SaveAt(t1=True), max_steps=1 << 16,
                                  throw=False)
        hit = sol.result == diffrax.RESULTS.event_occurred
        ok = hit | (sol.result == diffrax.RESULTS.successful)
        return sol.ts[-1], sol.ys[-1], hit, ok, sol.stats["num_steps"]

    segment = jax.jit(functools.partial(solve, ev=event))
    segment_vmap = functools.partial(solve, ev=event_vmap)

    @jax.jit
    def hold(y, L_prev, started):
        xi = xi_of(y)
        s = jnp.sqrt(jnp.sum(xi[:n] ** 2))
        L_here = problem.lipschitz(s)
        L = jnp.where(started, jnp.minimum(L_prev, L_here), L_here)  # adaptive L (Remark rem:Li)
        return jnp.atleast_1d(problem.controller(xi)), xi, L

    def run(x0, phase, horizon, max_events=4096):
        xd0, w0, _ = ref.initial(phase)
        y = jnp.concatenate([jnp.asarray(x0, dtype=jnp.float64), xd0, w0])
        t = jnp.asarray(0.0, dtype=jnp.float64)
        t1 = jnp.asarray(float(horizon), dtype=jnp.float64)
        u = jnp.zeros(problem.m)
        xi_hold = jnp.zeros(problem.xi_dim)
        L = jnp.zeros(problem.xi_dim)
        started = jnp.asarray(False)
        s0 = float(jnp.linalg.norm(xi_of(y)[:n]))
        events, steps = [], 0
        if s0 >= r:  # t_0 = 0
            u, xi_hold, L = hold(y, L, started)
            started = jnp.asarray(True)
            events.append(0.0)
        while len(events) < max_events:
            t, y, hit, ok, k = segment(t, t1, y, u, xi_hold, L, started)
            steps += int(k)
            if not bool(ok):
                raise RuntimeError(f"diffrax failed at t={float(t)}")
            if not bool(hit) or float(t) >= horizon:
                break
            u, xi_hold, L = hold(y, L, started)
            started = jnp.asarray(True)
            events.append(float(t))
        return np.asarray(events), steps

    def batched(max_events: int):
        """The same loop for a batch, jitted and vmapped: a ``lax.while_loop`` over events
        around the single-segment solve, so that a batch of trajectories runs as one compiled
        call (the like-for-like comparison with the engine's batch)."""

        def one(x0, phase, horizon):
            xd0, w0, _ = ref.initial(phase)
            y = jnp.concatenate([jnp.asarray(x0, dtype=jnp.float64), xd0, w0])
            t1 = jnp.asarray(horizon, dtype=jnp.float64)
            zeros = jnp.zeros(problem.xi_dim)
            s0 = jnp.linalg.norm(xi_of(y)[:n])
            u0, xi0, L0 = hold(y, zeros, jnp.asarray(False))
            start = s0 >= r
            times = jnp.full(max_events, jnp.inf).at[0].set(jnp.where(start, 0.0, jnp.inf))
            carry = (jnp.asarray(0.0, jnp.float64), y,
                     jnp.where(start, u0, jnp.zeros(problem.m)), jnp.where(start, xi0, zeros),
                     jnp.where(start, L0, zeros), start, start.astype(jnp.int32), times,
                     jnp.asarray(True), jnp.asarray(0, jnp.int32))

            def cond(c):
                t, _, _, _, _, _, k, _, go, _ = c
                return go & (k < max_events) & (t < t1)

            init = (y, carry[2], carry[3], carry[4], start)

            def body(c):
                t, y, u, xi_hold, L, started, k, times, go, steps = c
                # under vmap every lane runs the body; a finished lane solves a valid dummy
                # segment (its first millisecond again) whose result is discarded
                act = go & (k < max_events) & (t < t1)
                pick = lambda a, b: jnp.where(act, a, b)  # noqa: E731
                t_n, y_n, hit, ok, m = segment_vmap(
                    pick(t, 0.0), pick(t1, step), pick(y, init[0]), pick(u, init[1]),
                    pick(xi_hold, init[2]), pick(L, init[3]), pick(started, init[4]))
                t, y = pick(t_n, t), pick(y_n, y)
                m = jnp.where(act, m, 0)
                hit = act & hit & ok & (t < t1)
                u2, xi2, L2 = hold(y, L, started)
                u = jnp.where(hit, u2, u)
                xi_hold = jnp.where(hit, xi2, xi_hold)
                L = jnp.where(hit, L2, L)
                times = jnp.where(hit, times.at[k].set(t), times)
                return (t, y, u, xi_hold, L, started | hit, k + hit.astype(jnp.int32), times,
                        hit & go, steps + m)

            out = jax.lax.while_loop(cond, body, carry)
            return out[6], out[7], out[9]

        return jax.jit(jax.vmap(one, in_axes=(0, 0, None)))

    run.batched = batched
    return run


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=4096)
    ap.add_argument("--sample", type=int, default=8, help="diffrax trajectories to time")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--horizon", type=float, default=10.0)
    args = ap.parse_args()

    import diffrax

    problem = load_problem("spring")
    config = EngineConfig(horizon=args.horizon)
    x0s, phases = _common.random_batch(args.n, seed=args.seed)
    print(f"devices: {jax.devices()}  diffrax {diffrax.__version__}  reference case1  "
          f"horizon {config.horizon} s  check spacing {config.step} s  N {args.n}  "
          f"seed {args.seed}", flush=True)

    # --- engine: compile at a tiny horizon (same shapes), then the full run
    start = time.perf_counter()
    simulate(problem, "case1", x0s, phases, config._replace(horizon=1e-3))
    compile_s = time.perf_counter() - start
    start = time.perf_counter()
    res = simulate(problem, "case1", x0s, phases, config)
    wall = time.perf_counter() - start
    engine_per = wall / args.n
    print(f"engine: compile+tiny run {compile_s:.2f} s, N={args.n} wall {wall:.2f} s, "
          f"{1e3 * engine_per:.3f} ms/trajectory, events mean {np.mean(res.n_events):.1f} "
          f"(min {np.min(res.n_events)}, max {np.max(res.n_events)}), "
          f"peak RSS {_common.peak_rss_mib():.0f} MiB", flush=True)

    # --- diffrax on the first `sample` of the same initial states
    run = make_diffrax_loop(problem, "case1", config.step)
    start = time.perf_counter()
    run(x0s[0], float(phases[0]), 0.05)  # compile the segment solve and the hold update
    print(f"diffrax: compile {time.perf_counter() - start:.2f} s  (Tsit5, PIDController "
          f"rtol 1e-8 atol 1e-10 dtmax {config.step} s, Event upcrossing, "
          f"Bisection rtol 1e-14 atol 1e-10)",
          flush=True)
    print(f"{'traj':>4s} {'x0':>17s} {'phase':>6s} {'diffrax s':>9s} {'steps':>6s} "
          f"{'ratio':>7s} {'ev eng':>6s} {'ev dfx':>6s} {'count':>6s} "
          f"{'max|dt| first ' + str(N_COMPARE):>18s}")
    ratios, agree, dts = [], 0, []
    for i in range(min(args.sample, args.n)):
        start = time.perf_counter()
        ev, steps = run(x0s[i], float(phases[i]), args.horizon)
        dt_s = time.perf_counter() - start
        ne = int(res.n_events[i])
        eng = res.event_times[i, :ne]
        k = min(N_COMPARE, ne, len(ev))
        dmax = float(np.max(np.abs(eng[:k] - ev[:k]))) if k else float("nan")
        same = ne == len(ev)
        agree += same
        ratios.append(dt_s / engine_per)
        dts.append(dmax)
        print(f"{i:4d} [{x0s[i, 0]:7.3f},{x0s[i, 1]:7.3f}] {phases[i]:6.3f} {dt_s:9.3f} "
              f"{steps:6d} {ratios[-1]:6.0f}x {ne:6d} {len(ev):6d} "
              f"{'agree' if same else 'differ':>6s} {dmax:18.3e}", flush=True)
    # --- diffrax jitted and vmapped over the same sample (compile excluded)
    vm = run.batched(4096)
    xs = jnp.asarray(x0s[:args.sample])
    ps = jnp.asarray(phases[:args.sample])
    jax.block_until_ready(vm(xs, ps, 0.05))
    start = time.perf_counter()
    nv, tv, _ = jax.block_until_ready(vm(xs, ps, args.horizon))
    vmap_per = (time.perf_counter() - start) / len(xs)
    nv = np.asarray(nv)
    vagree = int(np.sum(nv == res.n_events[:len(xs)]))
    print(f"diffrax jit+vmap over the {len(xs)} trajectories: {1e3 * vmap_per:.2f} ms/trajectory, "
          f"ratio to the engine {vmap_per / engine_per:.0f}x; event counts {vagree}/{len(xs)} "
          f"agree with the engine", flush=True)
    m = len(ratios)
    print(f"ratio diffrax per-trajectory / engine per-trajectory (N={args.n}): "
          f"min {min(ratios):.0f}x, median {np.median(ratios):.0f}x, max {max(ratios):.0f}x "
          f"(target >= 100x)")
    ndev = len(jax.devices())
    print(f"same ratio per core (engine on {ndev} devices, diffrax one trajectory at a time): "
          f"median {np.median(ratios) / ndev:.0f}x")
    print(f"event counts: {agree}/{m} agree, {m - agree}/{m} differ; max |event time difference| "
          f"over the first {N_COMPARE} events: {np.nanmax(dts):.3e} s")
    print(f"peak RSS {_common.peak_rss_mib():.0f} MiB")


if __name__ == "__main__":
    main()
