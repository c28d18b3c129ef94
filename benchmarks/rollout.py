"""Rollout speed: compile time, wall time, trajectory-steps/s and peak RSS per batch size,
with the scipy per-trajectory loop on a few of the same trajectories at the same check spacing,
and with the compiled reference (benchmarks/compiled_reference.c: the engine's algorithm as a
plain C loop, OpenMP over the cores) and the plain step-end loop (the same C file: RK4 steps,
the trigger read at step ends only) on the largest batch.

    python benchmarks/rollout.py [--batches 1 1024 16384] [--reference case1] [--scipy 3]
                                 [--no-compiled] [--threads N] [--diffrax 2]
                                 [--heyoka N] [--heyoka-batch B]

The comparisons are ratios measured in one run (the machine is shared and noisy): scipy's
time per trajectory over the engine's time per trajectory at the largest batch, and the
engine's time over the compiled reference's on that same batch, timed right after it (with
the machine's load average), and diffrax's time per trajectory (benchmarks/sweep.py's loop:
Tsit5 + Event, one trajectory at a time; needs the ``bench`` extra, else skipped) over the
engine's; and heyoka (benchmarks/heyoka_reference.py, a Taylor integrator with polynomial
event detection, one process per core) on the largest batch, its time and its event counts
beside the engine's (``--heyoka N``: the first N; needs the ``bench`` extra). The compiled
reference's time leaves out its build (cc), the
initial states (the reference's ``initial(phase)``, computed in JAX for both) and the NaN
padding of its event buffer; the engine's leaves out its compilation.
"""

from __future__ import annotations

import argparse
import os
import time

import _common

# One JAX CPU device per core, chosen before anything imports JAX, so that the engine runs on
# every core even where an import has already run JAX (configure() can no longer set the count
# then: etverify/bounds/_rounding.py's import-time self-test did so on this branch's base).
os.environ.setdefault("JAX_NUM_CPU_DEVICES", str(len(os.sched_getaffinity(0))
                                                 if hasattr(os, "sched_getaffinity")
                                                 else os.cpu_count() or 1))

import jax  # noqa: E402
import numpy as np  # noqa: E402

import etverify  # noqa: E402
from etverify.engine import EngineConfig, simulate  # noqa: E402
from etverify.problem import load_problem  # noqa: E402

etverify.configure()  # float64 and one CPU device per core, before any JAX computation


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 1024, 16384])
    ap.add_argument("--reference", default="case1")
    ap.add_argument("--scipy", type=int, default=3, help="scipy trajectories to time")
    ap.add_argument("--horizon", type=float, default=10.0)
    ap.add_argument("--no-compiled", action="store_true", help="skip the compiled reference")
    ap.add_argument("--threads", type=int, default=0,
                    help="OpenMP threads of the compiled reference (0: all cores)")
    ap.add_argument("--diffrax", type=int, default=2,
                    help="diffrax trajectories to time (0: skip; needs the bench extra)")
    ap.add_argument("--heyoka", type=int, default=-1,
                    help="heyoka trajectories (the first of the largest batch) to time and "
                    "compare (-1: the whole batch; 0: skip; needs the bench extra)")
    ap.add_argument("--heyoka-batch", type=int, default=1,
                    help="heyoka's SIMD batch size (1: the scalar integrator)")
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
        start, cpu_start = time.perf_counter(), time.process_time()
        res = simulate(problem, args.reference, x0s, phases, config)
        wall = time.perf_counter() - start
        cpu = time.process_time() - cpu_start
        steps = float(np.sum(res.n_steps))
        iters = float(np.sum(res.n_iterations))
        per_traj = wall / batch
        print(f"{batch:7d} {compile_s:10.2f} {wall:8.2f} {steps / wall:13.3g} {iters / wall:10.3g} "
              f"{1e3 * per_traj:8.3f} {_common.peak_rss_mib():13.0f}", flush=True)
    if not args.no_compiled:
        compiled_ratio(problem, args, config, x0s, phases, res, wall, cpu)
    if args.heyoka != 0:
        heyoka_ratio(args, x0s, phases, res, wall)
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
    if args.diffrax > 0:
        diffrax_ratio(problem, args, config, x_all, ph_all, res, per_traj)


def diffrax_ratio(problem, args, config, x_all, ph_all, res, engine_per):
    """diffrax one trajectory at a time (benchmarks/sweep.py's loop, compile excluded) on the
    first ``args.diffrax`` trajectories of the batch: its time per trajectory over the
    engine's, and whether the event counts agree."""
    try:
        import diffrax  # noqa: F401
    except ImportError:
        print("diffrax: skipped (pip install -e .[bench] brings it)")
        return
    from sweep import make_diffrax_loop

    run = make_diffrax_loop(problem, args.reference, config.step)
    run(x_all[0], float(ph_all[0]), 0.05)  # compile the segment solve and the hold update
    times, agree = [], 0
    for i in range(args.diffrax):
        start = time.perf_counter()
        ev, _steps = run(x_all[i], float(ph_all[i]), args.horizon)
        times.append(time.perf_counter() - start)
        agree += int(len(ev) == int(res.n_events[i]))
        print(f"diffrax (Tsit5, rtol 1e-8, dtmax {config.step} s, Event) trajectory {i}: "
              f"{times[-1]:.2f} s, {len(ev)} events (engine {int(res.n_events[i])})", flush=True)
    print(f"ratio diffrax per-trajectory / engine per-trajectory (batch {args.batches[-1]}): "
          f"{float(np.mean(times)) / engine_per:.0f}x; event counts agree on {agree} of "
          f"{len(times)}")


def heyoka_ratio(args, x0s, phases, res, engine_wall):
    """heyoka (benchmarks/heyoka_reference.py: one process per core, integrators built inside
    the timed region) on the first ``args.heyoka`` trajectories of the largest batch, timed
    right after the engine: its time per trajectory over the engine's, and the trajectories
    whose event counts differ."""
    try:
        import heyoka  # noqa: F401
    except ImportError:
        print("heyoka: skipped (pip install -e .[bench] brings it)")
        return
    import heyoka_reference as hr

    n = len(x0s) if args.heyoka < 0 else min(args.heyoka, len(x0s))
    workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1
    load_before = os.getloadavg()
    results, wall, _ = hr.run_parallel(x0s[:n], phases[:n], args.horizon, workers=workers,
                                       batch=args.heyoka_batch)
    counts = np.array([len(t) for t, _ in results])
    same = int(np.sum(counts == res.n_events[:n]))
    print(f"heyoka (tol 1e-12, {workers} processes, batch {args.heyoka_batch}), {n} "
          f"trajectories: {wall:.2f} s; engine {engine_wall * n / len(x0s):.2f} s for as many "
          f"(its batch's time, pro rata); event counts equal on {same} of {n}; load average "
          f"before {tuple(round(v, 2) for v in load_before)}, after "
          f"{tuple(round(v, 2) for v in os.getloadavg())}")
    print(f"ratio engine / heyoka ({n} trajectories): "
          f"{engine_wall * n / len(x0s) / wall:.2f}x", flush=True)
    for i in np.flatnonzero(counts != res.n_events[:n]):
        print(f"  trajectory {i}: engine {res.n_events[i]}, heyoka {counts[i]} events")


def compiled_ratio(problem, args, config, x0s, phases, res, engine_wall, engine_cpu):
    """Time the compiled reference on the largest batch right after the engine and print the
    ratio engine / compiled, both times (wall and CPU seconds of this process, all threads),
    the load averages and the event-count agreement."""
    import compiled_reference as cref

    if cref.compiler() is None or args.reference not in ("case1", "case2"):
        print("compiled reference: skipped (no C compiler, or a reference it does not know)")
        return
    cref.build()
    y0s, modes = cref.initial_states(problem, args.reference, x0s, phases)
    params = cref.spring_params(problem, args.reference, config)
    load_before = os.getloadavg()
    start, cpu_start = time.perf_counter(), time.process_time()
    # The event times are written as the engine writes them (one row per trajectory), but not
    # NaN-padded afterwards: that numpy pass over the whole buffer costs seconds under load.
    out = cref.run(params, y0s, modes, threads=args.threads, fill_nan=False)
    wall = time.perf_counter() - start
    cpu = time.process_time() - cpu_start
    load_after = os.getloadavg()
    same = int(np.sum(out["n_events"] == res.n_events))
    print(f"compiled reference (cc -O3 -fopenmp, {args.threads or os.cpu_count()} threads), "
          f"batch {len(x0s)}: {wall:.2f} s (CPU {cpu:.2f} s); engine {engine_wall:.2f} s (CPU "
          f"{engine_cpu:.2f} s); event counts equal on "
          f"{same} of {len(x0s)}; load average (1, 5, 15 min) before "
          f"{tuple(round(v, 2) for v in load_before)}, after "
          f"{tuple(round(v, 2) for v in load_after)}")
    print(f"ratio engine / compiled reference (batch {len(x0s)}): {engine_wall / wall:.2f}x "
          f"(CPU seconds: {engine_cpu / cpu:.2f}x)", flush=True)
    # The plain step-end loop: RK4 steps of h, the trigger read at step ends only, an event
    # at the end of the step that has it (no probe, no location): the floor of the method.
    plain = cref.spring_params(problem, args.reference, config, step_end_only=True)
    start, cpu_start = time.perf_counter(), time.process_time()
    out = cref.run(plain, y0s, modes, threads=args.threads, fill_nan=False)
    wall = time.perf_counter() - start
    cpu = time.process_time() - cpu_start
    same = int(np.sum(out["n_events"] == res.n_events))
    print(f"plain step-end loop (C, RK4 h = {config.step}, step-end checks only), batch "
          f"{len(x0s)}: {wall:.2f} s (CPU {cpu:.2f} s); event counts equal to the engine's on "
          f"{same} of {len(x0s)} (it misses windows inside a step)")
    print(f"ratio engine / plain step-end loop (batch {len(x0s)}): {engine_wall / wall:.2f}x "
          f"(CPU seconds: {engine_cpu / cpu:.2f}x)", flush=True)


if __name__ == "__main__":
    main()
