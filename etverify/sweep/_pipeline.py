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
   ``||xt|| <= r1`` after entry;
6. with ``trigger.compare``, the same initial states and phases under each compared rule
   (docs/theory.md section 10): updates per trajectory and inter-event times per rule in the
   report and ``figures/trigger_comparison.png``.

This module orders the stages (:func:`run_sweep`), which :mod:`etverify.sweep._stages` defines
with the records they pass (:class:`SweepInputs`, :class:`Baselines`, :class:`Checks`); their
work lives in its own modules: :mod:`etverify.sweep._config` (the config, its validation, the
sampling), :mod:`etverify.sweep._runner` (chunked runs, resume, progress, the code hash),
:mod:`etverify.sweep._cluster` (multi-process sweeps), :mod:`etverify.sweep._bounds` (the
theorem's ``T``, the certified L table), :mod:`etverify.sweep._checks` (the checks (a)-(e),
replay commands), :mod:`etverify.sweep._baselines` (the periodic-sampling baseline) and
:mod:`etverify.sweep._report` (the table, the summary, the output files). :mod:`etverify.sweep`
re-exports the names other modules use.
"""

from __future__ import annotations

import os
import resource
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from etverify._config import require_x64
from etverify.errors import InputError
from etverify.sweep._cluster import Cluster, Session
from etverify.sweep._config import SweepConfig
from etverify.sweep._report import build_summary, trajectory_table, write_outputs
from etverify.sweep._runner import Progress, Runner
from etverify.sweep._stages import (
    Baselines,
    SweepInputs,
    Timings,
    certified_L,
    certified_L_table,
    compare_triggers,
    constant_L,
    main_batch,
    nominal_loop,
    open_chunks,
    periodic,
    prepare,
    run_checks,
    share_chunks,
    theorem_T_stage,
    trajectory_R0,
    verify_bounds,
)

__all__ = ["SweepResult", "run_sweep"]

BACKGROUND_PREFIX = "etverify-sweep-"  # the names of the stage threads beside the batch


@dataclass(frozen=True)
class SweepResult:
    """``summary`` (``OUT/summary.json``), the per-trajectory ``table``, ``complete`` (False
    for a worker of a multi-process sweep) and the output folder ``out``."""

    summary: dict
    table: dict
    complete: bool
    out: Path

    @property
    def verdicts(self) -> dict:
        """``{check: status}`` of the sweep's checks and the bound stage's."""
        s = self.summary
        return {k: v["status"] for k, v in {**s.get("checks", {}),
                                            **(s.get("verdicts_bounds") or {})}.items()}

    def to_dict(self) -> dict:
        return self.summary

    def to_json(self, **kwargs) -> str:
        import json

        return json.dumps(self.summary, **kwargs)

    def __repr__(self) -> str:
        return (f"SweepResult(out={str(self.out)!r}, overall={self.summary.get('overall')!r}, "
                f"verdicts={self.verdicts!r})")


def run_sweep(cfg: SweepConfig, *, problem=None, reference=None, quiet: bool = True,
              max_chunks: int | None = None, bounds: Callable | None = None,
              stream=None, problem_tag: str = "", localize_iterations: int = 12,
              overlap: bool | None = None, cluster: Cluster | None = None,
              stop: threading.Event | None = None) -> SweepResult:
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
    sweep; ``stop``: an event that, once set (e.g. by a Ctrl-C handler), makes every stage
    raise :class:`SweepStopped` at its next chunk (what is saved stays: a rerun resumes).

    A lost peer of a multi-process sweep raises :class:`PeerLost`; a file that cannot be
    written, :class:`~etverify.fileio.WriteFailed`. Either way, and on any other error, the
    stages beside the batch are told to stop and are not waited for (they are daemon threads
    whose files are atomic), and the saved chunks are kept.

    **Returns:** a :class:`SweepResult` (the summary also lies in ``OUT/summary.json``). In a
    multi-process sweep, processes other than 0 return ``complete=False`` and a summary of
    their share (``process_id``, ``num_processes``, ``chunks_computed``, ``wall_time_s``,
    ``jax_distributed``).
    """
    require_x64()
    t_wall = time.perf_counter()
    stream = stream or sys.stderr
    progress = Progress(enabled=(not quiet) and hasattr(stream, "isatty") and stream.isatty(),
                        stream=stream)
    inp = prepare(cfg, problem, reference, problem_tag, bounds, localize_iterations)
    distributed = cluster is not None and cluster.num_processes > 1
    if distributed and max_chunks is not None:
        raise InputError("max-chunks", "no chunk limit in a multi-process sweep", max_chunks)
    session = cluster.session(inp.chunk_dir / "cluster") if distributed else None
    manifest = open_chunks(inp, progress, session)
    runner = Runner(inp.chunk_dir, cfg.chunk, progress, max_chunks, session=session,
                    manifest=manifest, stop=stop if stop is not None else threading.Event())
    if session is not None and session.cluster.process_id != 0:
        return _worker(inp, runner, session)

    timings = Timings()
    timings.add("setup", time.perf_counter() - t_wall)
    if overlap is None:
        overlap = os.environ.get("ETVERIFY_SWEEP_OVERLAP", "1") != "0"
    if overlap and max_chunks is None:
        main, baselines, bounds_out = _overlapped(inp, runner, session, progress, timings)
    else:  # (also the order in which --max-chunks counts chunks)
        main, baselines, bounds_out = _sequential(inp, runner, session, progress, timings)
    # the compared rules on the same sample (after the batch: in a multi-process sweep,
    # process 0 runs them alone)
    comparison = timings.timed("compare_triggers", compare_triggers, inp, runner, main)
    nominal = timings.timed("nominal", nominal_loop, inp, runner)  # (perturbed sweeps only)
    pb = baselines.periodic
    if pb is not None and pb.get("T_s_max") is not None:
        baselines = baselines._replace(periodic={
            **pb, "event_triggered_updates_per_trajectory": float(
                np.mean(main["n_events"][inp.idx_p]))})

    if cfg.theorem_T:
        progress.note("sweep: theorem T from the bound module")
    Tt = timings.timed("theorem_T", theorem_T_stage, inp, trajectory_R0(inp, main))
    mark = time.perf_counter()
    checks = run_checks(inp, main, Tt, bounds_out)
    table = trajectory_table(inp, main, Tt, baselines, comparison)
    summary = build_summary(inp, main, table, Tt, checks, baselines, bounds_out, comparison,
                            nominal)
    timings.add("checks", time.perf_counter() - mark)
    if problem_tag:
        summary["problem"]["tag"] = problem_tag
        summary["problem"]["note"] = ("a problem object was passed in (" + problem_tag + "): the "
                                      "replay commands name the config's problem, not it")
    summary["wall_time_s"] = time.perf_counter() - t_wall
    summary["stage_seconds"] = timings.seconds
    summary["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    summary["created"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    write_outputs(inp.out, table, summary, main, baselines.constant, Tt, comparison)
    if session is not None:
        session.barrier("done")
        session.close()
    return SweepResult(summary, table, True, inp.out)


def _worker(inp: SweepInputs, runner: Runner, session: Session) -> SweepResult:
    """A process other than 0: its share of the chunks, then wait for process 0's outputs."""
    t0 = time.perf_counter()
    share_chunks(inp, runner, session)
    summary = {"process_id": session.cluster.process_id,
               "num_processes": session.cluster.num_processes,
               "chunks_computed": runner.new_chunks, "wall_time_s": time.perf_counter() - t0,
               "jax_distributed": session.cluster.jax_distributed}
    session.barrier("done")  # process 0 has written the outputs
    session.close()
    return SweepResult(summary, {}, False, inp.out)


def _sequential(inp, runner, session, progress, timings: Timings):
    """One stage after the other: bounds, main, constant, certified, periodic."""
    bounds_out = (timings.timed("bounds", verify_bounds, inp, progress)
                  if inp.bounds is not None else None)
    main = timings.timed("main", main_batch, inp, runner, session, progress)
    const = timings.timed("constant_L", constant_L, inp, runner)
    cert, note = timings.timed("certified_L", certified_L, inp, runner,
                               lambda: certified_L_table(inp))
    pb = timings.timed("periodic", periodic, inp, runner, progress)
    return main, Baselines(const, cert, note, pb), bounds_out


def _overlapped(inp, runner, session, progress, timings: Timings):
    """The batch in this thread, the bound module and the sample baselines in two others.

    The engine's batch keeps every core busy, but the bound module (tracing, compiling, branch
    and bound in Python: one thread) and the sample baselines (a few lanes whose slowest one
    sets the pace) do not; beside the batch they fill the cores. Each stage computes the same
    thing as in :func:`_sequential`. In a cluster the constant-L chunks are shared with the
    batch's, and read back after it."""
    runner.show = {"main"}  # one progress bar: the batch's

    def bound_thread():
        # the table first: the certified run waits for it, the bounds only the end
        table = timings.timed("certified_L", certified_L_table, inp)
        bounds_out = timings.timed("bounds", verify_bounds, inp, progress)
        if inp.cfg.theorem_T:  # T at the radius predicted before the batch ran (cached)
            timings.timed("theorem_T", theorem_T_stage, inp, inp.R_start)
        return bounds_out, table

    def baseline_thread(bound_f: Background):
        const = None if session is not None else timings.timed("constant_L", constant_L, inp,
                                                               runner)
        pb = timings.timed("periodic", periodic, inp, runner, progress)
        cert, note = timings.timed("certified_L", certified_L, inp, runner,
                                   lambda: bound_f.result()[1])  # waits for the table
        return Baselines(const, cert, note, pb)

    bound_f = Background("bounds", bound_thread)
    base_f = Background("baselines", baseline_thread, bound_f)
    try:
        runner.poll = lambda: _raise_failed(bound_f, base_f)
        main = timings.timed("main", main_batch, inp, runner, session, progress)
        runner.poll = None
        bounds_out, _ = bound_f.result()
        baselines = base_f.result()
    except BaseException:
        runner.stop.set()  # the baselines stop at their next chunk; nobody waits for them
        raise
    if session is not None:  # read back the constant-L chunks of every process
        baselines = baselines._replace(
            constant=timings.timed("constant_L", constant_L, inp, runner))
    return main, baselines, bounds_out


class Background:
    """``fn(*args)`` in a daemon thread named ``etverify-sweep-<name>``; :meth:`result` waits
    for it and re-raises its error. A daemon, so that a sweep that fails or is interrupted
    does not wait for a stage that cannot stop at once (the bound module); its files are
    written atomically, so abandoning it leaves nothing half-written."""

    def __init__(self, name: str, fn, *args):
        self._finished = threading.Event()
        self._value = self._error = None
        self._thread = threading.Thread(target=self._run, args=(fn, args), daemon=True,
                                        name=f"{BACKGROUND_PREFIX}{name}")
        self._thread.start()

    def _run(self, fn, args):
        try:
            self._value = fn(*args)
        except BaseException as exc:  # handed to the waiting thread
            self._error = exc
        finally:
            self._finished.set()

    def done(self) -> bool:
        return self._finished.is_set()

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for the end (interruptible by Ctrl-C); whether it ended."""
        return self._finished.wait(timeout)

    def exception(self) -> BaseException | None:
        return self._error if self.done() else None

    def result(self):
        self._finished.wait()
        if self._error is not None:
            raise self._error
        return self._value


def _raise_failed(*futures: Background) -> None:
    """Re-raise, in the caller's thread, the error of any background stage that failed (so
    that e.g. a bad input to verify's bound stage stops the batch at its next chunk)."""
    for f in futures:
        if f.done() and f.exception() is not None:
            raise f.exception()
