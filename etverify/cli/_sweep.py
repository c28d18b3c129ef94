"""``etverify sweep CONFIG.toml`` and ``etverify verify CONFIG.toml``.

``sweep`` runs the batch of a config file (flags override the file) and writes the output
folder of ``docs/sweep_format.md``; ``verify`` adds the bound stage (``etverify bounds``: the
L(R) claim, the proofs' constants) and exits 0 when nothing is FALSIFIED, 1 when something is,
2 for bad input. Both resume from the chunks already in the output folder.
"""

from __future__ import annotations

import math
import sys

from etverify._config import configure
from etverify.errors import InputError
from etverify.sweep._perturbation import add_perturbation_arguments, parse_delay
from etverify.sweep._trigger import OWNER, add_trigger_arguments, parse_rules, trigger_spec

EXIT_INCOMPLETE = 3  # --max-chunks stopped the run before the end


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
        p.add_argument("--json", action="store_true",
                       help="print the summary as one JSON line (last line of stdout)")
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

    from etverify.sweep._cluster import connect_cluster
    from etverify.sweep._config import load_config, resolve_problem, with_default_reference
    from etverify.sweep._pipeline import run_sweep
    from etverify.sweep._runner import ChunkLimitReached
    from etverify.verdicts import FALSIFIED

    if args.max_chunks is not None and args.max_chunks < 0:
        raise InputError("max-chunks", "an integer >= 0", args.max_chunks)
    cfg = load_config(args.config, _overrides(args))  # (reads TOML: no JAX yet)
    from etverify._fileio import output_folder

    output_folder(cfg.out, "sweep.out")  # a folder that cannot be made: before any work
    # jax.distributed must be joined before any JAX computation (loading the problem runs some)
    cluster = None
    if (args.distributed or args.coordinator is not None or args.num_processes is not None
            or args.process_id is not None):
        cluster = connect_cluster(args.coordinator, args.num_processes, args.process_id)
    problem, reference = resolve_problem(cfg)  # every input error before anything is written
    cfg = with_default_reference(cfg, problem)
    compile_cache_dir()
    bounds = None
    # the trajectory set over the sweep's own phases and horizon (every premise check of a
    # run on the same W as the trajectories)
    w = {"phases": (cfg.phase_lo, cfg.phase_hi), "horizon": cfg.horizon} \
        if cfg.reference_set == "trajectory" else {}
    if with_bounds:
        from etverify.cli._bounds import reference_set_from
        from etverify.problem._check import check_reference_box

        spec = reference_set_from(cfg.reference_set, **w)
        # (A3) at the bound stage's reference times, before any chunk is simulated
        check_reference_box(problem, reference, float(spec.phases[0]),
                            float(spec.phases[1]) + float(spec.horizon))
        # (the Lyapunov data the bound stage samples are checked by the sweep's prepare)

        def bounds(problem, reference, R):
            from etverify.cli._bounds import compute_bounds

            return compute_bounds(problem, reference, R, reference_set=cfg.reference_set,
                                  rtol=cfg.bounds_rtol, **w)
    try:
        # the problem loaded above (a user's file is not executed, nor checked, a second time)
        result = run_sweep(cfg, problem=problem, reference=reference, quiet=args.quiet,
                           max_chunks=args.max_chunks, bounds=bounds,
                           cluster=cluster)
    except ChunkLimitReached:
        print(f"etverify {args.command}: stopped after {args.max_chunks} new chunks; re-run "
              f"the same command to resume", file=sys.stderr)
        return EXIT_INCOMPLETE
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
        statuses = [v["status"] for v in s["checks"].values()]
        statuses += [v["status"] for v in (s.get("verdicts_bounds") or {}).values()]
        return 1 if FALSIFIED in statuses else 0
    return 0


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
    lines.append(f"  overall: {s['overall']}")
    return "\n".join(lines)


def run_sweep_cmd(args) -> int:
    return _run(args, with_bounds=False)


def run_verify(args) -> int:
    return _run(args, with_bounds=True)


def main(argv=None) -> int:  # pragma: no cover - standalone use
    from etverify.cli._main import main as cli_main

    return cli_main(["sweep"] + list(argv or sys.argv[1:]))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
