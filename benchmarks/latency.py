"""Latency: the time a user waits from command to verdict, first and second run.

    python benchmarks/latency.py [--only spring-bounds ...] [--no-cache] [--list]

Runs each command twice in a fresh child process with an empty persistent compilation cache
folder of its own (the second run finds what the first wrote), and prints per run: wall
time, the time JAX spent tracing (jaxpr traces, nested ones included), lowering to MLIR and
compiling in XLA (or reading the executable from the cache), the rest (running, Python, I/O),
the number of XLA compilations and cache hits, the functions compiled more than once, and the
child's peak resident memory (os.wait4). ``--no-cache`` runs both with the cache off
(``ETVERIFY_COMPILE_CACHE=0``): what each run cost before the commands used it.

Cases: bounds, certify and timing-map on the spring (case1), the flexible joint, a user-style
2-state polynomial problem (benchmarks/poly2_problem.py) and the 3-state test problem
(tests/three_state_problem.py).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import shutil
import sys
import tempfile

import _common

PROBLEMS = {
    "spring": ["--problem", "spring", "--reference", "case1"],
    "flexjoint": ["--problem", "flexible_joint"],
    "poly2": ["--problem", "benchmarks/poly2_problem.py:POLY2"],
    "3state": ["--problem", "tests/three_state_problem.py:THREE_STATE"],
}


def _commands(out_dir):
    return {
        "bounds": ["bounds"],
        "certify": ["certify", "--quiet"],
        "timing-map": ["timing-map", "--quiet", "--out", out_dir],
    }


CASES = [f"{p}-{c}" for p in PROBLEMS for c in ("bounds", "certify", "timing-map")]
_REPORT = "ETVERIFY_LATENCY_REPORT"  # the file a child writes its figures to


def child(argv):
    """Run ``etverify argv`` in this process with JAX's compile events recorded; print them
    as one JSON line on stderr."""
    import time

    import jax

    sums = collections.Counter()
    names = collections.Counter()
    counts = collections.Counter()

    def on_duration(event, duration, **kw):
        sums[event] += duration
        if event.endswith("backend_compile_duration"):
            names[kw.get("fun_name", "?")] += 1

    def on_event(event, **kw):
        counts[event] += 1

    jax.monitoring.register_event_duration_secs_listener(on_duration)
    jax.monitoring.register_event_listener(on_event)
    from etverify.cli import main

    start = time.perf_counter()
    rc = main(argv)
    wall = time.perf_counter() - start
    report = {
        "rc": rc, "wall": wall,
        "trace": sums["/jax/core/compile/jaxpr_trace_duration"],
        "lower": sums["/jax/core/compile/jaxpr_to_mlir_module_duration"],
        "compile": sums["/jax/core/compile/backend_compile_duration"],
        "compiles": sum(names.values()),
        "cache_hits": counts["/jax/compilation_cache/cache_hits"],
        "repeated": {k: v for k, v in names.most_common(8) if v > 1},
    }
    with open(os.environ[_REPORT], "w") as f:
        json.dump(report, f)
    return rc


def run_case(case, no_cache: bool):
    problem, command = case.split("-", 1)
    out_dir = tempfile.mkdtemp(prefix="etverify-latency-")
    cache_dir = tempfile.mkdtemp(prefix="etverify-cache-")
    argv = _commands(os.path.join(out_dir, "out"))[command] + PROBLEMS[problem]
    env = dict(os.environ, ETVERIFY_COMPILE_CACHE_DIR=cache_dir)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    if no_cache:
        env["ETVERIFY_COMPILE_CACHE"] = "0"
    rows = []
    try:
        for run in (1, 2):
            env[_REPORT] = os.path.join(out_dir, f"report{run}.json")
            wall, rc, rss, _lines, tail, cpu = _common.run_child(
                [sys.executable, __file__, "--child", *argv], env=env)
            report = None
            if os.path.exists(env[_REPORT]):
                with open(env[_REPORT]) as f:
                    report = json.load(f)
            rows.append((run, wall, rc, rss, cpu, report, tail))
    finally:
        shutil.rmtree(out_dir, ignore_errors=True)
        shutil.rmtree(cache_dir, ignore_errors=True)
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", nargs="+", choices=CASES, help="cases to run (default: all)")
    ap.add_argument("--no-cache", action="store_true",
                    help="both runs with the persistent compilation cache off")
    ap.add_argument("--list", action="store_true", help="print the cases and stop")
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        raise SystemExit(child(sys.argv[2:]))
    args = ap.parse_args()
    if args.list:
        print("\n".join(CASES))
        return
    print(f"cache {'off' if args.no_cache else 'on (a fresh folder per case)'}; load average "
          f"{tuple(round(v, 2) for v in os.getloadavg())}")
    print(f"{'case':22s} {'run':>3s} {'wall s':>7s} {'trace':>6s} {'lower':>6s} {'XLA':>6s} "
          f"{'rest':>6s} {'compiles':>8s} {'hits':>5s} {'peak MiB':>8s} {'CPU s':>6s}  repeated")
    for case in args.only or CASES:
        for run, wall, rc, rss, cpu, rep, tail in run_case(case, args.no_cache):
            if rep is None or rc != 0:
                print(f"{case:22s} {run:3d} {wall:7.1f} failed (exit {rc}): {tail[-200:]}")
                continue
            rest = wall - rep["trace"] - rep["lower"] - rep["compile"]
            print(f"{case:22s} {run:3d} {wall:7.1f} {rep['trace']:6.1f} {rep['lower']:6.1f} "
                  f"{rep['compile']:6.1f} {rest:6.1f} {rep['compiles']:8d} "
                  f"{rep['cache_hits']:5d} {rss:8.0f} {cpu:6.1f}  "
                  f"{rep['repeated'] or ''}", flush=True)
    print(f"load average after {tuple(round(v, 2) for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
