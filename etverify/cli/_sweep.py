"""``etverify sweep CONFIG.toml`` and ``etverify verify CONFIG.toml``.

``sweep`` runs the batch of a config file (flags override the file) and writes the output
folder of ``docs/sweep_format.md``; ``verify`` adds the bound stage (``etverify bounds``: the
L(R) claim, the proofs' constants) and exits 0 when nothing is FALSIFIED, 1 when something is,
2 for bad input. Both resume from the chunks already in the output folder; a run stopped
before its end exits 3 (``--max-chunks``), 4 (a peer process lost), 5 (a file that could not
be written) or 130 (Ctrl-C), one line saying why.
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from pathlib import Path

from etverify import configure
from etverify.errors import InputError
from etverify.loop import OWNER, parse_rules, trigger_spec
from etverify.sweep import (
    BACKGROUND_PREFIX,
    EXIT_PEER_LOST,
    PEER_TIMEOUT_S,
    Background,
    PeerLost,
    add_perturbation_arguments,
    early_suffix,
    parse_delay,
)

from ._common import add_trigger_arguments

EXIT_INCOMPLETE = 3  # --max-chunks stopped the run before the end
EXIT_INTERRUPTED = 130  # Ctrl-C (SIGINT): stopped at once, the saved chunks kept


def compile_cache_dir() -> str | None:
    """Turn on JAX's persistent compilation cache for ``sweep`` / ``verify`` and return its
    folder (None: off).

    A verify run compiles the engine loops and the bound module's kernels for many seconds;
    the cache keeps those executables between runs (Case I and Case II share most of them).
    JAX keys each entry by a hash of the compiled program, the compile options, the backend and
    the jax / jaxlib versions, so an entry is used only for the same computation, and a read
    that fails just recompiles: the folder is safe to delete at any time. Folder:
    ``ETVERIFY_COMPILE_CACHE_DIR``, else ``$XDG_CACHE_HOME/etverify/jax-compilation`` (default
    ``~/.cache``); ``ETVERIFY_COMPILE_CACHE=0`` turns it off; a cache folder chosen for JAX
    itself (``JAX_COMPILATION_CACHE_DIR``) is left as it is."""
    return configure(compile_cache=True)["compile_cache"]


def register(subparsers):
    for name, helptext in (
        ("sweep", "simulate a batch of initial states x phases and check the guarantees"),
        ("verify", "bounds + sweep + all verdicts; exit 1 if anything is FALSIFIED"),
    ):
        p = subparsers.add_parser(name, help=helptext, description=helptext + ". " + (
            "Flags override the config file; the output folder (summary.json, "
            "trajectories.npz/.csv, inter_event.npz, report.md) is described in "
            "docs/sweep_format.md."))
        p.add_argument("config", metavar="CONFIG.toml", help="sweep configuration (TOML)")
        p.add_argument("--n", type=int, default=None, help="number of trajectories")
        p.add_argument("--seed", type=int, default=None, help="sampling seed")
        p.add_argument("--out", default=None, help="output folder")
        p.add_argument("--problem", default=None, help="problem name or path/to/file.py:NAME")
        p.add_argument("--reference", default=None, help="reference name (spring: case1, case2)")
        p.add_argument("--sigma", type=float, default=None, help="trigger parameter sigma")
        p.add_argument("--r", type=float, default=None, help="trigger radius r")
        p.add_argument("--horizon", type=float, default=None, help="simulated time in s")
        p.add_argument("--step", type=float, default=None, help="RK4 step in s")
        p.add_argument("--L", dest="L_policy", default=None, choices=("adaptive", "constant"),
                       help="L_i policy of the checked batch")
        p.add_argument("--max-events", type=int, default=None, help="event buffer size")
        p.add_argument("--chunk", type=int, default=None, help="trajectories per saved chunk")
        p.add_argument("--constant-sample", dest="constant_L_sample", type=int, default=None,
                       help="trajectories for the constant-L rates (0: off)")
        p.add_argument("--certified-sample", dest="certified_L_sample", type=int, default=None,
                       help="trajectories for the certified-L rates (0: off)")
        p.add_argument("--periodic-sample", type=int, default=None,
                       help="trajectories for the periodic-sampling baseline (0: off)")
        add_trigger_arguments(p, compare=True)
        add_perturbation_arguments(p)
        p.add_argument("--no-T", dest="no_T", action="store_true",
                       help="skip the theorem's T (check (a) is then UNKNOWN)")
        p.add_argument("--max-chunks", type=int, default=None,
                       help="stop after computing this many new chunks (exit 3; re-run to "
                       "resume)")
        p.add_argument("--quiet", action="store_true", help="no progress bar")
        g = p.add_argument_group(
            "multi-process (jax.distributed)",
            "Run the same command, with the same config and --out on a shared file system, "
            "once per process: each simulates the chunks it claims, process 0 writes the "
            "outputs (identical to a one-process run). Values not given come from "
            "JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES, JAX_PROCESS_ID or what "
            "jax.distributed detects (Slurm, Open MPI, ...).")
        g.add_argument("--distributed", action="store_true",
                       help="join a jax.distributed cluster (implied by the flags below)")
        g.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                       help="address of process 0's coordination service")
        g.add_argument("--num-processes", type=int, default=None, help="processes in all")
        g.add_argument("--process-id", type=int, default=None, help="this process, 0..N-1")
        g.add_argument("--peer-timeout", type=float, default=PEER_TIMEOUT_S, metavar="SECONDS",
                       help="a process that does not join, or whose heartbeat stops, for this "
                       f"long is lost: the others stop with exit {EXIT_PEER_LOST}, keeping "
                       f"their chunks (default {PEER_TIMEOUT_S:g})")
        p.add_argument("--json", action="store_true",
                       help="print the summary as one JSON line (last line of stdout)")
        if name == "verify":
            p.add_argument("--junit-xml", default=None, metavar="FILE",
                           help="write the verdicts as a JUnit XML report: a test case per "
                           "check and per radius of the L(R) claim, FALSIFIED as a failure "
                           "with its replay command, UNKNOWN as skipped (docs/ci.md)")
            p.add_argument("--summary-markdown", default=None, metavar="FILE",
                           help="write a short Markdown summary of the verdicts (for "
                           "$GITHUB_STEP_SUMMARY; docs/ci.md)")
        p.set_defaults(func=run_verify if name == "verify" else run_sweep_cmd)


def _overrides(args) -> dict:
    o = {k: getattr(args, k) for k in ("n", "seed", "out", "problem", "reference", "sigma", "r",
                                       "horizon", "step", "L_policy", "max_events", "chunk",
                                       "constant_L_sample", "certified_L_sample",
                                       "periodic_sample")}
    if args.no_T:
        o["theorem_T"] = False
    # the [trigger] table's flags (their ranges checked here, with the flags' names; which
    # rule reads which parameter, against the file, in the config's validation)
    for flag, fname in (("eta-rate", "eta_rate"), ("theta", "theta"), ("period", "period"),
                        ("sigma-check", "sigma_check")):
        value = getattr(args, fname, None)
        if value is not None:
            trigger_spec(OWNER[fname], **{fname: value}, names={fname: flag})
    o.update(trigger=args.trigger, eta_rate=args.eta_rate, theta=args.theta,
             trigger_period=args.period, trigger_sigma_check=args.sigma_check,
             compare_triggers=None if args.compare_triggers is None
             else parse_rules(args.compare_triggers, "compare-triggers"))
    # the [perturbation] table's flags (checked against the problem and horizon in prepare)
    o.update(disturbance=args.disturbance, noise=args.noise,
             delay=None if args.delay is None else parse_delay(args.delay, "delay", math.inf))
    return o


def _run(args, with_bounds: bool) -> int:
    import json

    from etverify.fileio import output_folder
    from etverify.sweep import (
        ChunkLimitReached,
        connect_cluster,
        load_config,
        resolve_problem,
        run_sweep,
        verify,
        with_default_reference,
    )
    from etverify.verdicts import FALSIFIED

    if args.max_chunks is not None and args.max_chunks < 0:
        raise InputError("max-chunks", "an integer >= 0", args.max_chunks)
    if not (math.isfinite(args.peer_timeout) and args.peer_timeout > 0):
        raise InputError("peer-timeout", "a number of seconds > 0", args.peer_timeout)
    cfg = load_config(args.config, _overrides(args))  # (reads TOML: no JAX yet)
    # a folder (and its chunks/) that cannot be made or written: before any work
    output_folder(cfg.out, "sweep.out")
    output_folder(Path(cfg.out) / "chunks", "sweep.out")
    reports = {flag: getattr(args, flag.replace("-", "_"), None)
               for flag in ("junit-xml", "summary-markdown")}
    for flag, path in reports.items():
        if path is not None:
            output_folder(Path(path).absolute().parent, flag)
    # jax.distributed must be joined before any JAX computation (loading the problem runs some)
    cluster = None
    if (args.distributed or args.coordinator is not None or args.num_processes is not None
            or args.process_id is not None):
        try:
            cluster = connect_cluster(args.coordinator, args.num_processes, args.process_id,
                                      folder=Path(cfg.out) / "chunks" / "cluster",
                                      peer_timeout_s=args.peer_timeout)
        except PeerLost as exc:
            print(f"etverify {args.command}: error: {exc}", file=sys.stderr)
            return EXIT_PEER_LOST
    problem, reference = resolve_problem(cfg)  # every input error before anything is written
    cfg = with_default_reference(cfg, problem)
    compile_cache_dir()
    stop = threading.Event()
    try:
        # the problem loaded above (a user's file is not executed, nor checked, a second time)
        job = verify if with_bounds else run_sweep
        result = _interruptible(stop, lambda: job(
            cfg, problem=problem, reference=reference, quiet=args.quiet,
            max_chunks=args.max_chunks, cluster=cluster, stop=stop))
    except ChunkLimitReached:
        print(f"etverify {args.command}: stopped after {args.max_chunks} new chunks; re-run "
              f"the same command to resume", file=sys.stderr)
        return EXIT_INCOMPLETE
    except PeerLost as exc:
        _leave(f"etverify {args.command}: error: {exc}", EXIT_PEER_LOST)
        return EXIT_PEER_LOST
    except KeyboardInterrupt:
        _leave(f"etverify {args.command}: interrupted; the saved chunks are kept: re-run the "
               "same command to resume", EXIT_INTERRUPTED)
        return EXIT_INTERRUPTED
    s = result.summary
    if not result.complete:  # a worker of a multi-process sweep: process 0 has the verdicts
        print(json.dumps(s) if args.json else
              f"sweep: process {s['process_id']} of {s['num_processes']} computed "
              f"{s['chunks_computed']} chunks in {s['wall_time_s']:.1f} s; process 0 wrote "
              f"{result.out}")
        return 0
    if args.json:
        print(json.dumps(s))
    else:
        print(_brief(s, result.out))
    if with_bounds:
        _write_reports(reports, s, result.out)
        statuses = [v["status"] for v in s["checks"].values()]
        statuses += [v["status"] for v in (s.get("verdicts_bounds") or {}).values()]
        return 1 if FALSIFIED in statuses else 0
    return 0


def _interruptible(stop: threading.Event, work):
    """``work()`` in a thread while this (the main) thread waits: a Ctrl-C is handled at once
    (Python runs signal handlers in the main thread only, after the C call it is in returns,
    and a chunk's engine call can run for seconds); it sets ``stop`` and raises
    KeyboardInterrupt here."""
    job = Background("main", work)
    try:
        while not job.wait(0.1):
            pass
    except KeyboardInterrupt:
        stop.set()
        raise
    return job.result()


def _leave(line: str, status: int) -> None:
    """Print ``line``; if stages of the sweep are still running (the bound module cannot stop
    in the middle, an engine call ends its chunk first), wait a moment, then end the process
    with ``status`` without waiting for them: every file is written atomically and the chunks
    saved so far are what a rerun resumes from."""
    print(line, file=sys.stderr)
    deadline = time.monotonic() + 0.5
    while _busy() and time.monotonic() < deadline:
        time.sleep(0.05)
    if _busy():
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)


def _busy() -> bool:
    return any(t.is_alive() and t.name.startswith(BACKGROUND_PREFIX)
               for t in threading.enumerate())


def _write_reports(reports: dict, summary: dict, out) -> None:
    """``--junit-xml`` and ``--summary-markdown``, with the bound stage's per-radius verdicts
    (``OUT/chunks/bounds.json``)."""
    import json

    from etverify.fileio import atomic_write_text
    from etverify.sweep import junit_xml, summary_markdown

    if not any(reports.values()):
        return
    try:
        bounds = json.loads((Path(out) / "chunks" / "bounds.json").read_text()).get("bounds")
    except (OSError, ValueError):
        bounds = None
    if reports["junit-xml"]:
        atomic_write_text(reports["junit-xml"], junit_xml(summary, bounds))
    if reports["summary-markdown"]:
        atomic_write_text(reports["summary-markdown"], summary_markdown(summary, bounds))


def _brief(s: dict, out) -> str:
    lines = [f"sweep {s['problem']['name']}/{s['problem']['reference']}: "
             f"{s['n_trajectories']} trajectories in {s['wall_time_s']:.1f} s "
             f"(peak RSS {s['peak_rss_mb']:.0f} MB) -> {out}"]
    seen = set()
    for v in list(s["checks"].values()) + list((s.get("verdicts_bounds") or {}).values()):
        lines.append(f"  {v['status']:<9} {v['check']}")
        ce = v["evidence"].get("counterexample") if isinstance(v["evidence"], dict) else None
        if v["status"] == "FALSIFIED" and isinstance(ce, dict) and "replay" in ce:
            where = (f" event {ce['event_index']} at t = {ce.get('event_time')} s"
                     if "event_index" in ce else "")
            lines.append(f"            trajectory {ce['trajectory']}: x0 = {ce['x0']}, "
                         f"phase = {ce['phase']!r}{where}")
            lines.append(f"            replay: {ce['replay']}")
        ev = v["evidence"] if isinstance(v["evidence"], dict) else {}
        why = ev.get("reason") or ev.get("error")
        if v["status"] == "UNKNOWN" and isinstance(why, str) and why and why not in seen:
            # why it could not decide, once per text (report.md has the whole of it)
            seen.add(why)
            lines.append(f"            {why if len(why) <= 160 else why[:157] + '...'}")
    lines.append(f"  overall: {s['overall']}{early_suffix(s)}")
    return "\n".join(lines)


def run_sweep_cmd(args) -> int:
    return _run(args, with_bounds=False)


def run_verify(args) -> int:
    return _run(args, with_bounds=True)


def main(argv=None) -> int:  # pragma: no cover - standalone use
    from ._main import main as cli_main

    return cli_main(["sweep"] + list(argv or sys.argv[1:]))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
