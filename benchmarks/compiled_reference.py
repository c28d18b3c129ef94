"""A compiled reference for the engine's speed: benchmarks/compiled_reference.c, the engine's
algorithm for the spring (Case I and II) as a plain C loop per trajectory, OpenMP over them.

    python benchmarks/compiled_reference.py --check 4096 [--reference case1] [--horizon 10]

``--check N`` simulates N random trajectories (x0 in [-5, 5]^2, phases in [0, 2 pi), the
benchmarks' batch) with the engine and with the C loop and reports on how many the event counts
are equal and the largest difference of event times among those; then the C loop's count at the
paper's x0 = (5, -1), phase 0.

The C source is compiled at run time with the system compiler (``cc -O3 -fopenmp``, no FP
contraction, so that it rounds as the engine's expressions are written) into a temporary folder
and loaded with ctypes. The engine's default :class:`EngineConfig` (RK4 step 1e-3 s, events
located to 1e-10 s, the in-step probe, adaptive L) is used unless told otherwise.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SOURCE = Path(__file__).with_name("compiled_reference.c")
# The C struct Params, field by field (all doubles).
PARAM_NAMES = ("sigma", "r", "k1", "k2", "d1", "lam_min", "lam_max", "a", "pb_norm", "step",
               "event_tol", "horizon", "divergence_bound", "case2", "adaptive",
               "interpolant_check", "max_events", "r1", "p00", "p01", "p10", "p11",
               "step_end_only")
# The per-trajectory statistics the C loop returns, in its order (named as in Rollout).
STAT_NAMES = ("t_first_entry", "t_first_entry_r1", "events_before_entry",
              "decrease_margin_max", "t_decrease_margin_max")
FLAG_OVERFLOW, FLAG_DIVERGED, FLAG_TRUNCATED = 1, 2, 4

_LIB = None


def compiler() -> str | None:
    """The system C compiler (``cc``), or None."""
    return shutil.which("cc")


def build():
    """Compile benchmarks/compiled_reference.c into a temporary folder and load it (once per
    process). Raises RuntimeError without a C compiler or if the build fails."""
    global _LIB
    if _LIB is not None:
        return _LIB
    cc = compiler()
    if cc is None:
        raise RuntimeError("no C compiler (cc) on PATH")
    folder = tempfile.mkdtemp(prefix="etverify_cref_")
    lib_path = os.path.join(folder, "compiled_reference.so")
    cmd = [cc, "-O3", "-fopenmp", "-ffp-contract=off", "-fno-fast-math", "-shared", "-fPIC",
           str(SOURCE), "-o", lib_path, "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stderr}")
    lib = ctypes.CDLL(lib_path)
    dp = ctypes.POINTER(ctypes.c_double)
    ip = ctypes.POINTER(ctypes.c_int)
    lp = ctypes.POINTER(ctypes.c_long)
    lib.et_rollout.argtypes = [dp, ctypes.c_long, dp, dp, dp, ip, dp, ip, lp, lp, dp,
                               ctypes.c_int]
    lib.et_rollout.restype = ctypes.c_int
    _LIB = lib
    return lib


def spring_params(problem, reference: str, config, step_end_only: bool = False) -> np.ndarray:
    """The C loop's parameters for a spring problem (etverify/problem/spring.py) and an
    :class:`EngineConfig`. The Lyapunov constants are taken as quadratic_lyapunov computes
    them (eigenvalues of P and H, ``||P B||``). ``step_end_only``: the plain step-end loop
    (no probe, no location: an event at the end of the step whose end has the trigger)."""
    from etverify.problem.spring import B

    if reference not in ("case1", "case2"):
        raise ValueError(f"reference: one of case1, case2 (got {reference!r})")
    lyap = problem.lyapunov
    eig_p = np.linalg.eigvalsh(lyap.P)
    eig_h = np.linalg.eigvalsh(0.5 * (lyap.H + lyap.H.T))
    pb_norm = float(np.linalg.norm(lyap.P @ B.reshape(2, -1), 2))
    k1, k2, d1 = _spring_gains(problem)
    values = dict(sigma=problem.sigma, r=problem.r, k1=k1, k2=k2, d1=d1,
                  lam_min=eig_p[0], lam_max=eig_p[-1], a=eig_h[0], pb_norm=pb_norm,
                  step=config.step, event_tol=config.event_tol, horizon=config.horizon,
                  divergence_bound=config.divergence_bound,
                  case2=float(reference == "case2"),
                  adaptive=float(config.L_policy == "adaptive"),
                  interpolant_check=float(config.interpolant_check and not step_end_only),
                  max_events=float(config.max_events), r1=problem.r1,
                  p00=lyap.P[0, 0], p01=lyap.P[0, 1], p10=lyap.P[1, 0], p11=lyap.P[1, 1],
                  step_end_only=float(step_end_only))
    return np.array([float(values[k]) for k in PARAM_NAMES], dtype=np.float64)


def _spring_gains(problem):
    """``(k1, k2, d1)`` of the spring: make_spring's defaults (a problem does not keep them),
    checked against the problem's L(R) at R = 0 (``[3 d1^2 + |k1|, |k2|, 3 d1^2, 1, 1]``)."""
    import inspect

    import jax.numpy as jnp

    from etverify.problem.spring import make_spring

    defaults = inspect.signature(make_spring).parameters
    k1, k2 = (float(k) for k in defaults["K"].default)
    d1 = float(defaults["d1"].default)
    L0 = np.asarray(problem.lipschitz(jnp.float64(0.0)))
    expected = np.array([3 * d1**2 + abs(k1), abs(k2), 3 * d1**2, 1.0, 1.0])
    if not np.allclose(L0, expected, rtol=1e-12):
        raise ValueError("the compiled reference knows only make_spring's default K and d1")
    return k1, k2, d1


def initial_states(problem, reference: str, x0s, phases):
    """``(y0s, modes)``: the engine's initial ``[x0; xd0; w0]`` and exogenous mode per
    trajectory (from the reference's own ``initial(phase)``, so that both start alike)."""
    import jax
    import jax.numpy as jnp

    ref = problem.reference(reference)
    xd0, w0, mode0 = jax.jit(jax.vmap(ref.initial))(jnp.asarray(phases, jnp.float64))
    y0 = np.concatenate([np.asarray(x0s, np.float64), np.asarray(xd0), np.asarray(w0)], axis=1)
    return np.ascontiguousarray(y0), np.ascontiguousarray(np.asarray(mode0, np.float64))


def run(params: np.ndarray, y0s: np.ndarray, modes: np.ndarray, threads: int = 0,
        keep_events: bool = True, fill_nan: bool = True) -> dict:
    """The C loop on a batch. **Returns:** ``n_events``, ``event_times`` (``(batch,
    max_events)``, valid up to ``n_events`` and NaN past it with ``fill_nan``, which touches
    the whole buffer: 512 MiB for 16384 trajectories; None without ``keep_events``), ``t_end``,
    ``flags`` (1 overflow, 2 diverged, 4 truncated), ``n_iterations``, ``n_probes`` and the
    statistics of STAT_NAMES (as the engine's Rollout defines them)."""
    lib = build()
    batch = len(y0s)
    max_events = int(params[PARAM_NAMES.index("max_events")])
    params = np.ascontiguousarray(params, np.float64)
    y0s = np.ascontiguousarray(y0s, np.float64)
    modes = np.ascontiguousarray(modes, np.float64)
    # np.empty: only the pages the C loop writes are touched
    events = np.empty((batch, max_events)) if keep_events else None
    n_events = np.zeros(batch, np.intc)
    t_end = np.zeros(batch)
    flags = np.zeros(batch, np.intc)
    n_iter = np.zeros(batch, np.int_)
    n_probes = np.zeros(batch, np.int_)
    stats = np.zeros((batch, len(STAT_NAMES)))

    def ptr(a, kind):
        return None if a is None else a.ctypes.data_as(ctypes.POINTER(kind))

    lib.et_rollout(ptr(params, ctypes.c_double), batch, ptr(y0s, ctypes.c_double),
                   ptr(modes, ctypes.c_double), ptr(events, ctypes.c_double),
                   ptr(n_events, ctypes.c_int), ptr(t_end, ctypes.c_double),
                   ptr(flags, ctypes.c_int), ptr(n_iter, ctypes.c_long),
                   ptr(n_probes, ctypes.c_long), ptr(stats, ctypes.c_double), int(threads))
    if events is not None and fill_nan:
        mask = np.arange(max_events)[None, :] >= n_events[:, None]
        events[mask] = np.nan
    out = dict(n_events=n_events.astype(np.int64), event_times=events, t_end=t_end, flags=flags,
               n_iterations=n_iter, n_probes=n_probes)
    out.update({name: stats[:, k] for k, name in enumerate(STAT_NAMES)})
    out["events_before_entry"] = out["events_before_entry"].astype(np.int64)
    return out


def simulate_compiled(problem, reference: str, x0s, phases, config=None, threads: int = 0,
                      keep_events: bool = True) -> dict:
    """:func:`run` on the problem's initial states (see :func:`initial_states`)."""
    from etverify.engine import EngineConfig

    config = EngineConfig() if config is None else config
    y0s, modes = initial_states(problem, reference, np.atleast_2d(x0s), np.atleast_1d(phases))
    return run(spring_params(problem, reference, config), y0s, modes, threads, keep_events)


def compare(engine_rollout, compiled: dict) -> dict:
    """Agreement of two runs: trajectories with equal event counts, and the largest difference
    of event times over those."""
    n_e = np.asarray(engine_rollout.n_events)
    n_c = np.asarray(compiled["n_events"])
    same = n_e == n_c
    per = []
    for i in np.nonzero(same)[0]:
        k = int(n_e[i])
        if k:
            diff = np.abs(engine_rollout.event_times[i, :k] - compiled["event_times"][i, :k])
            per.append(float(np.max(diff)))
    per = np.asarray(per or [0.0])

    def worst(name):  # largest |difference| of a statistic, NaN where only one side is NaN
        e, c = np.asarray(getattr(engine_rollout, name)), np.asarray(compiled[name])
        both_nan = np.isnan(e) & np.isnan(c)
        d = np.where(both_nan, 0.0, np.abs(e - c))
        return float(np.max(d)) if np.all(np.isfinite(d)) else float("nan")

    return dict(equal=int(np.sum(same)), total=len(same), max_dt=float(np.max(per)),
                median_dt=float(np.median(per)), q99_dt=float(np.quantile(per, 0.99)),
                differing=np.nonzero(~same)[0].tolist(),
                events_before_entry_equal=int(np.sum(
                    np.asarray(engine_rollout.events_before_entry)
                    == compiled["events_before_entry"])),
                max_dt_entry=worst("t_first_entry"), max_dt_entry_r1=worst("t_first_entry_r1"),
                max_d_decrease=worst("decrease_margin_max"))


def main(argv=None):
    import _common  # noqa: F401  (repository root on sys.path)

    # one JAX CPU device per core, whatever an import runs (see benchmarks/rollout.py)
    os.environ.setdefault("JAX_NUM_CPU_DEVICES", str(len(os.sched_getaffinity(0))))
    import etverify

    etverify.configure()
    from etverify.engine import EngineConfig, simulate
    from etverify.problem import load_problem

    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", type=int, default=4096, help="random trajectories to compare")
    ap.add_argument("--reference", default="case1", choices=("case1", "case2"))
    ap.add_argument("--horizon", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=0, help="OpenMP threads (0: all cores)")
    args = ap.parse_args(argv)
    problem = load_problem("spring")
    config = EngineConfig(horizon=args.horizon)
    build()
    x0s, phases = _common.random_batch(args.check, seed=args.seed)
    print(f"{args.check} trajectories, {args.reference}, horizon {args.horizon} s, step "
          f"{config.step} s, event_tol {config.event_tol} s, load {os.getloadavg()}", flush=True)
    start = time.perf_counter()
    eng = simulate(problem, args.reference, x0s, phases, config)
    t_engine = time.perf_counter() - start
    start = time.perf_counter()
    ref = simulate_compiled(problem, args.reference, x0s, phases, config, args.threads)
    t_c = time.perf_counter() - start
    cmp = compare(eng, ref)
    print(f"engine {t_engine:.2f} s (with compilation), compiled reference {t_c:.2f} s; "
          f"events engine {int(np.sum(eng.n_events))}, compiled {int(np.sum(ref['n_events']))}")
    print(f"event counts equal on {cmp['equal']} of {cmp['total']}; max |dt| of event times "
          f"(equal counts) {cmp['max_dt']:.3g} s (per trajectory: median {cmp['median_dt']:.2g} s, "
          f"99% {cmp['q99_dt']:.2g} s); flags set: engine "
          f"{int(np.sum(eng.overflow | eng.diverged | eng.truncated))}, compiled "
          f"{int(np.sum(ref['flags'] != 0))}")
    print(f"statistics: events before the r-ball entry equal on "
          f"{cmp['events_before_entry_equal']} of {cmp['total']}; max |dt| of the first entry "
          f"into the r-ball {cmp['max_dt_entry']:.3g} s, the r1-ball {cmp['max_dt_entry_r1']:.3g}"
          f" s; max |difference| of the decrease margin max {cmp['max_d_decrease']:.3g}")
    for i in cmp["differing"][:10]:
        print(f"  differs: #{i} x0 = {x0s[i].tolist()}, phase {phases[i]!r}: engine "
              f"{int(eng.n_events[i])}, compiled {int(ref['n_events'][i])}")
    paper = simulate_compiled(problem, args.reference, problem.x0, 0.0, config)
    print(f"compiled reference at x0 = {problem.x0.tolist()}, phase 0: "
          f"{int(paper['n_events'][0])} events")
    return 0 if cmp["equal"] == cmp["total"] else 1


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    sys.exit(main())
