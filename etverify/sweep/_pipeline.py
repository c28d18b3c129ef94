"""Batch verification sweeps: many initial states x reference phases, checks (a)-(e), baselines.

A sweep is described by a :class:`SweepConfig` (read from TOML by :func:`load_config`, flags
override the file) and run by :func:`run_sweep`, which writes the output folder described in
``docs/sweep_format.md``:

1. sample ``N`` initial states ``x(0)`` (a box sampled uniformly or on a grid, or a list) and
   ``N`` reference phases (a grid or uniform on ``[lo, hi)``), from the seed;
2. simulate them with :func:`etverify.engine.simulate` chunk by chunk (each chunk's reduced
   results saved under ``OUT/chunks/``, so an interrupted sweep resumes from the chunks done and
   ends bit-identical to an uninterrupted one; memory is bounded by the chunk size);
3. the theorem's ``T`` for each trajectory from the bound module (:mod:`etverify.bounds`),
   at its own ``mu0 = mu(||xt(t_0)||)``;
4. the checks, each a :class:`~etverify.verdicts.Verdict`:
   (a) every observed inter-event time ``>= T``; (b) the ultimate bound of Lemma lem:bounded,
   ``||xt|| <= r1`` after the first entry into the r-ball; (c) the decrease
   ``Vdot <= -(1 - sigma) alpha3(||xt||)`` wherever ``||xt|| >= r``, at every step point;
   (d) no accumulation (the event cap is never reached); (e) no divergence. A FALSIFIED
   verdict names the trajectory, the event index and time, and the ``etverify simulate``
   command that replays it. VERIFIED here means: on every sampled trajectory at every step
   point of the simulation (the scope is stated in each verdict's evidence);
5. conservatism (observed minimum inter-event time over ``T``, ``max ||xt||`` after entry over
   ``r1``, the inter-event time histogram), update rates with adaptive and constant ``L``
   (and a certified ``L`` table, when asked), and the periodic-sampling baseline: the longest
   fixed sampling period, found by bisection on a sample of the batch, that still keeps
   ``||xt|| <= r1`` after entry.

This module runs the stages in order (:func:`run_sweep`); each stage lives in its own module:
:mod:`etverify.sweep._config` (the config, its validation, the sampling),
:mod:`etverify.sweep._runner` (chunked runs, resume, progress, the code hash),
:mod:`etverify.sweep._cluster` (multi-process sweeps), :mod:`etverify.sweep._bounds` (the theorem's
``T``, the certified L table), :mod:`etverify.sweep._checks` (the checks (a)-(e), replay
commands), :mod:`etverify.sweep._baselines` (the periodic-sampling baseline) and
:mod:`etverify.sweep._report` (the table, the summary, the output files). The names other
modules use are re-exported here.
"""

from __future__ import annotations

import hashlib
import os
import resource
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from etverify._config import require_x64
from etverify._fileio import atomic_write_json
from etverify.errors import InputError
from etverify.sweep._baselines import periodic_baseline
from etverify.sweep._bounds import TheoremT, certified_table, theorem_T
from etverify.sweep._checks import (
    CHECK_NAMES,
    check_accumulation,
    check_decrease,
    check_divergence,
    check_inter_event,
    check_ultimate_bound,
    locators,
    replay_command,
)
from etverify.sweep._cluster import Cluster, connect_cluster
from etverify.sweep._config import (
    L_POLICIES,
    PHASE_SAMPLINGS,
    REQUIRED,
    X0_SAMPLINGS,
    SweepConfig,
    check_dims,
    config_from_dict,
    load_config,
    resolve_problem,
    sample_indices,
    sample_initial_states,
    validate,
)
from etverify.sweep._report import (
    FORMAT,
    build_summary,
    report_markdown,
    trajectory_table,
    write_outputs,
)
from etverify.sweep._runner import (
    BOUND_SOURCES,
    ENGINE_SOURCES,
    HIST_EDGES,
    ChunkLimitReached,
    Progress,
    Runner,
    code_hash,
    read_json,
    reduce_rollout,
)
from etverify.verdicts import UNKNOWN, Verdict, jsonable

__all__ = [
    "CHECK_NAMES",
    "ChunkLimitReached",
    "Cluster",
    "FORMAT",
    "HIST_EDGES",
    "L_POLICIES",
    "PHASE_SAMPLINGS",
    "Progress",
    "REQUIRED",
    "SweepConfig",
    "SweepResult",
    "TheoremT",
    "X0_SAMPLINGS",
    "check_accumulation",
    "check_decrease",
    "check_divergence",
    "check_inter_event",
    "check_ultimate_bound",
    "code_hash",
    "config_from_dict",
    "connect_cluster",
    "load_config",
    "periodic_baseline",
    "reduce_rollout",
    "replay_command",
    "report_markdown",
    "resolve_problem",
    "run_sweep",
    "sample_indices",
    "sample_initial_states",
    "theorem_T",
    "validate",
]


@dataclass
class SweepResult:
    summary: dict
    table: dict
    complete: bool
    out: Path


def run_sweep(cfg: SweepConfig, *, problem=None, reference=None, quiet: bool = True,
              max_chunks: int | None = None, bounds: Callable | None = None,
              stream=None, problem_tag: str = "", localize_iterations: int = 12,
              overlap: bool | None = None, cluster: Cluster | None = None) -> SweepResult:
    """Run (or resume) a sweep and write its output folder.

    **Arguments:** ``cfg``; ``problem`` / ``reference``: objects to use instead of the names in
    ``cfg`` (tests plant faults this way; the replay commands then name the config's problem),
    with ``problem_tag`` naming the change so that chunk files of another problem are not reused;
    ``quiet``: no progress bar (it is also off when stderr is not a TTY); ``max_chunks``: stop
    (raising :class:`ChunkLimitReached`) after computing that many new chunks; ``bounds``: a
    callable ``(problem, reference, R_top) -> dict`` run as ``verify``'s bound stage;
    ``localize_iterations``: replays (bisection on the horizon) that bracket the time of a
    decrease failure (the engine reports only the largest margin, not where it occurs);
    ``overlap``: run the bound module and the sample baselines beside the batch (default: yes
    unless ``max_chunks`` is set or ``ETVERIFY_SWEEP_OVERLAP=0``; the results are the same);
    ``cluster``: this process's :class:`Cluster` (:func:`connect_cluster`) in a multi-process
    sweep.

    **Returns:** a :class:`SweepResult` (the summary also lies in ``OUT/summary.json``). In a
    multi-process sweep, processes other than 0 return ``complete=False`` and a summary of
    their share (``process_id``, ``num_processes``, ``chunks_computed``, ``wall_time_s``).
    """
    require_x64()
    from etverify.engine._config import EngineConfig
    from etverify.engine._driver import constant_L_event_buffer

    t_wall = time.perf_counter()
    if problem is None:
        problem, ref_named = resolve_problem(cfg)
        reference = reference or ref_named
    elif reference is None:
        reference = problem.reference(cfg.reference)
    check_dims(cfg, problem)
    stream = stream or sys.stderr
    progress = Progress(enabled=(not quiet) and hasattr(stream, "isatty") and stream.isatty(),
                        stream=stream)
    engine_cfg = EngineConfig(horizon=cfg.horizon, step=cfg.step, L_policy=cfg.L_policy,
                              max_events=cfg.max_events).validated()
    x0s, phases = sample_initial_states(cfg, problem.n)
    N = len(x0s)

    out = Path(cfg.out)
    chunk_dir = out / "chunks"
    fingerprint = "-".join([cfg.fingerprint(), hashlib.sha256(
        x0s.tobytes() + phases.tobytes()).hexdigest()[:12], code_hash(ENGINE_SOURCES),
        problem_tag])
    manifest_path = chunk_dir / "manifest.json"
    distributed = cluster is not None and cluster.num_processes > 1
    worker = distributed and cluster.process_id != 0
    if distributed and max_chunks is not None:
        raise InputError("max-chunks", "no chunk limit in a multi-process sweep", max_chunks)
    if not worker:
        manifest = read_json(manifest_path)
        if manifest is not None and manifest.get("fingerprint") != fingerprint:
            progress.note(f"sweep: {out} holds chunks of another configuration; starting over")
            for p in chunk_dir.glob("*.npz"):
                p.unlink()
            for p in chunk_dir.glob("*.json"):
                p.unlink()
        atomic_write_json(manifest_path, {"format": FORMAT, "fingerprint": fingerprint,
                                          "config": cfg.to_dict()})
    if distributed:
        cluster.barrier("setup")  # process 0 has cleared stale chunks and written the manifest
        if worker and (read_json(manifest_path) or {}).get("fingerprint") != fingerprint:
            raise InputError("out", "the same sweep (config, problem and code) in every process "
                             "and an output folder they share",
                             f"process {cluster.process_id} does not find process 0's manifest "
                             f"{fingerprint} in {manifest_path}")
    runner = Runner(chunk_dir, cfg.chunk, progress, max_chunks, cluster=cluster)
    R_start = np.maximum(_initial_xt_norm(reference, x0s, phases), float(problem.r))
    idx_c = sample_indices(N, cfg.constant_L_sample)
    idx_z = sample_indices(N, cfg.certified_L_sample)
    idx_p = sample_indices(N, cfg.periodic_sample)
    me = max(cfg.max_events, constant_L_event_buffer(cfg.horizon))
    c_cfg = engine_cfg._replace(L_policy="constant", max_events=me)
    T_cache = chunk_dir / "theorem_T.json"
    if overlap is None:
        overlap = max_chunks is None and os.environ.get("ETVERIFY_SWEEP_OVERLAP", "1") != "0"
    if max_chunks is not None:
        overlap = False  # the chunk limit counts chunks in the sequential order
    timings: dict = {}
    import threading

    timings_lock = threading.Lock()

    def timed(name, fn, *args):
        t0 = time.perf_counter()
        try:
            return fn(*args)
        finally:
            with timings_lock:
                timings[name] = timings.get(name, 0.0) + time.perf_counter() - t0

    # --- the bound module's stage: verify's bounds, the certified L table and (overlapped
    # runs) the theorem's T grid at the radius predicted from the sampled initial states
    def bound_stage():
        bounds_out = None
        if bounds is not None:
            path = chunk_dir / "bounds.json"
            # saved with the bound code's hash: a resumed verify never reuses bounds that an
            # older bound module computed (the chunks' fingerprint hashes the engine only)
            key = {"code": code_hash(BOUND_SOURCES),
                   "R": float(np.max(R_start))}
            saved = read_json(path)
            bounds_out = saved.get("bounds") if isinstance(saved, dict) and saved.get(
                "key") == key else None
            if bounds_out is None:
                progress.note("verify: computing the bounds (L(R) claim, constants, T)")
                try:
                    bounds_out = jsonable(bounds(problem, reference, key["R"]))
                    atomic_write_json(path, {"key": key, "bounds": bounds_out})
                except InputError:
                    raise
                except Exception as exc:  # noqa: BLE001 - reported as UNKNOWN, never faked
                    bounds_out = {"verdict": UNKNOWN, "error": f"bound module unavailable: "
                                  f"{type(exc).__name__}: {exc}"}
        return bounds_out

    def table_stage():
        return certified_table(problem, reference, R_start) if idx_z.size else (None, None)

    def T_stage(R0):
        if not cfg.theorem_T:
            return TheoremT(np.full(N, np.nan), "disabled",
                            "T not computed (bounds.theorem_T = false)")
        return theorem_T(problem, reference, R0, rtol=cfg.bounds_rtol, n_grid=cfg.T_grid,
                         cache=T_cache)

    # --- the baselines on samples (engine runs)
    def constant_stage():
        if not idx_c.size:
            return None
        return runner.run("constant", problem, reference, c_cfg, x0s[idx_c], phases[idx_c])

    def certified_stage(table_future):
        if not idx_z.size:
            return None, None
        table, note = table_future.result()
        if table is None:
            return None, note
        certified = problem.replace(lipschitz=table)
        return runner.run("certified", certified, reference, engine_cfg, x0s[idx_z],
                          phases[idx_z]), None

    def periodic_stage():
        if not idx_p.size:
            return None
        return periodic_baseline(runner, cfg, problem, reference, engine_cfg, x0s, phases,
                                 idx_p, None, progress)

    def batch_stage():
        """The batch (and, in a cluster, the constant-L chunks, shared the same way)."""
        if distributed:
            runner.share("main", problem, reference, engine_cfg, x0s, phases)
            if idx_c.size:
                runner.share("constant", problem, reference, c_cfg, x0s[idx_c], phases[idx_c])
            try:
                cluster.barrier("chunks")
            except Exception as exc:  # noqa: BLE001 - process 0 computes what is missing
                progress.note(f"sweep: the cluster's barrier failed ({exc}); computing the "
                              "missing chunks here")
        return runner.run("main", problem, reference, engine_cfg, x0s, phases)

    if worker:
        t0 = time.perf_counter()
        runner.share("main", problem, reference, engine_cfg, x0s, phases)
        if idx_c.size:
            runner.share("constant", problem, reference, c_cfg, x0s[idx_c], phases[idx_c])
        cluster.barrier("chunks")
        summary = {"process_id": cluster.process_id, "num_processes": cluster.num_processes,
                   "chunks_computed": runner.new_chunks,
                   "wall_time_s": time.perf_counter() - t0}
        cluster.barrier("done")  # process 0 has written the outputs
        return SweepResult(summary, {}, False, out)

    mark = time.perf_counter()
    timings["setup"] = mark - t_wall
    if not overlap:
        # one stage after the other (also the order in which --max-chunks counts chunks)
        bounds_out = timed("bounds", bound_stage) if bounds is not None else None
        main = timed("main", batch_stage)
        const = timed("constant_L", constant_stage)
        cert, cert_note = timed("certified_L", lambda: certified_stage(
            _Ready(table_stage())))
        periodic = timed("periodic", periodic_stage)
    else:
        # Overlapped: the engine's batch keeps both cores busy, but the bound module (tracing,
        # compiling, branch and bound in Python: one thread) and the sample baselines (a few
        # lanes whose slowest one sets the pace) do not; running them beside the batch fills
        # the cores. Each stage computes the same thing as in the sequential order.
        from concurrent.futures import ThreadPoolExecutor

        runner.show = {"main"}  # one progress bar: the batch's
        with ThreadPoolExecutor(max_workers=2, thread_name_prefix="etverify-sweep") as pool:
            def bound_thread():
                # the table first: the certified run waits for it, the bounds only the end
                tab = timed("certified_L", table_stage)
                b = timed("bounds", bound_stage)
                if cfg.theorem_T:  # T at the radius predicted before the batch ran (cached)
                    timed("theorem_T", T_stage, R_start)
                return b, tab

            bound_f = pool.submit(bound_thread)
            table_f = _Derived(bound_f, lambda r: r[1])

            def baseline_thread():
                # (in a cluster the constant-L chunks are shared with the batch's)
                c = None if distributed else timed("constant_L", constant_stage)
                p = timed("periodic", periodic_stage)
                z = timed("certified_L", certified_stage, table_f)  # waits for the table
                return c, z, p

            base_f = pool.submit(baseline_thread)
            runner.poll = lambda: _raise_failed(bound_f, base_f)
            main = timed("main", batch_stage)
            runner.poll = None
            bounds_out, _ = bound_f.result()
            const, (cert, cert_note), periodic = base_f.result()
            if distributed:  # read back the constant-L chunks of every process
                const = timed("constant_L", constant_stage)
    if periodic is not None and periodic.get("T_s_max") is not None:
        periodic["event_triggered_updates_per_trajectory"] = float(
            np.mean(main["n_events"][idx_p]))

    # --- theorem T per trajectory
    R0 = np.maximum(main["xt_at_t0"], float(problem.r))
    R0 = np.where(np.isfinite(main["xt_at_t0"]), np.maximum(R0, R_start), np.nan)
    if cfg.theorem_T:
        progress.note("sweep: theorem T from the bound module")
    Tt = timed("theorem_T", T_stage, R0)
    mark = time.perf_counter()

    # --- checks
    r1 = float(problem.r1)
    locate_bound, locate_decrease = locators(cfg, problem, reference, engine_cfg, x0s, phases)
    checks = {
        "a_inter_event_T": check_inter_event(cfg, main, Tt, x0s, phases, engine_cfg.event_tol),
        "b_ultimate_bound": check_ultimate_bound(cfg, main, r1, x0s, phases, locate_bound),
        "c_decrease": check_decrease(
            cfg, main, problem, x0s, phases,
            lambda i, tol: locate_decrease(i, iterations=localize_iterations, tol=tol)),
        "d_no_accumulation": check_accumulation(cfg, main, x0s, phases),
        "e_no_divergence": check_divergence(cfg, main, x0s, phases),
    }
    extra_verdicts = {}
    if bounds_out is not None:
        extra_verdicts["L_claim"] = Verdict(
            bounds_out.get("verdict", UNKNOWN), "L(R) claim eqn:lip_gamma (etverify bounds)",
            {"R": bounds_out.get("R"), "error": bounds_out.get("error"),
             "L_certified": bounds_out.get("L_certified"),
             "L_claimed": bounds_out.get("L_claimed"),
             "counterexample": bounds_out.get("counterexample")})

    table = trajectory_table(problem, main, x0s, phases, Tt, r1, const, idx_c, cert, idx_z)
    summary = build_summary(cfg, problem, reference, main, table, Tt, checks, extra_verdicts,
                            const, cert, cert_note, periodic, bounds_out, r1, idx_c, idx_z)
    timings["checks"] = time.perf_counter() - mark
    if problem_tag:
        summary["problem"]["tag"] = problem_tag
        summary["problem"]["note"] = ("a problem object was passed in (" + problem_tag + "): the "
                                      "replay commands name the config's problem, not it")
    summary["wall_time_s"] = time.perf_counter() - t_wall
    summary["stage_seconds"] = timings
    summary["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    summary["created"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    write_outputs(out, table, summary, main, const, Tt)
    if distributed:
        cluster.barrier("done")
    return SweepResult(summary, table, True, out)


def _initial_xt_norm(reference, x0s, phases) -> np.ndarray:
    import jax
    import jax.numpy as jnp

    xd0 = np.asarray(jax.vmap(lambda ph: reference.initial(ph)[0])(jnp.asarray(phases)))
    return np.linalg.norm(x0s - xd0, axis=1)


class _Ready:
    """A finished future (the sequential order runs each stage when it is asked for)."""

    def __init__(self, value):
        self.value = value

    def result(self):
        return self.value


class _Derived:
    """A future's result mapped by ``fn``."""

    def __init__(self, future, fn):
        self.future, self.fn = future, fn

    def result(self):
        return self.fn(self.future.result())


def _raise_failed(*futures):
    """Re-raise, in the caller's thread, the error of any background stage that failed (so
    that e.g. a bad input to verify's bound stage stops the batch at its next chunk)."""
    for f in futures:
        if f.done() and f.exception() is not None:
            raise f.exception()
