"""Case I sweeps per triggering rule, side by side (docs/theory.md section 10).

    python benchmarks/triggers.py [--n 4096] [--config experiments/case1.toml]
                                  [--period 1e-3] [--eta-rate 1] [--theta 1] [--repeat 1]

Each rule (static, dynamic with LAMBDA and THETA, petc with H) runs
``etverify sweep CONFIG --n N --trigger RULE ... --out TMP --quiet --json --no-T
--constant-sample 0 --certified-sample 0 --periodic-sample 0`` in its own process, one after
the other in this run (the same sample of initial states and phases; the baselines and the
bound stage off, so that what is timed is the checked batch and its checks). Prints, per rule,
the process's wall time, the sweep's own ``main`` stage time (the batch: compilation included,
unless JAX's persistent cache holds it), the events per trajectory, the check verdicts, and the
times as ratios of the static rule's. ``--repeat K`` runs the rules K times, interleaved, and
reports each rule's fastest run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import _common


def run_one(config: str, n: int, rule_flags: list[str], out_dir: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(_common.ROOT))
    cmd = [sys.executable, "-m", "etverify.cli", "sweep", config, "--n", str(n), "--out",
           out_dir, "--quiet", "--json", "--no-T", "--constant-sample", "0",
           "--certified-sample", "0", "--periodic-sample", "0", *rule_flags]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=_common.ROOT)
    wall = time.perf_counter() - t0
    lines = proc.stdout.strip().splitlines()
    if proc.returncode != 0 or not lines:
        raise SystemExit(f"{' '.join(cmd)}: exit {proc.returncode}: {proc.stderr[-500:]}")
    s = json.loads(lines[-1])
    rates = next(iter(s["rates_hz"].values()))
    return {"wall_s": wall, "main_s": s["stage_seconds"].get("main"),
            "events_mean": rates["events_total"] / s["n_trajectories"],
            "min_gap": s["conservatism"]["min_inter_event_s"]["min"],
            "checks": {k[:1]: v["status"] for k, v in s["checks"].items()}}


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=str(_common.ROOT / "experiments" / "case1.toml"))
    ap.add_argument("--n", type=int, default=4096)
    ap.add_argument("--period", type=float, default=1e-3)
    ap.add_argument("--eta-rate", type=float, default=1.0)
    ap.add_argument("--theta", type=float, default=1.0)
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    rules = {
        "static": ["--trigger", "static"],
        f"dynamic (lambda {args.eta_rate:g}, theta {args.theta:g})":
            ["--trigger", "dynamic", "--eta-rate", repr(args.eta_rate), "--theta",
             repr(args.theta)],
        f"petc (h {args.period:g} s)": ["--trigger", "petc", "--period", repr(args.period)],
    }
    best: dict = {}
    with tempfile.TemporaryDirectory(prefix="etverify-triggers-") as tmp:
        for k in range(args.repeat):
            for j, (name, flags) in enumerate(rules.items()):
                row = run_one(args.config, args.n, flags, os.path.join(tmp, f"{j}-{k}"))
                if name not in best or row["wall_s"] < best[name]["wall_s"]:
                    best[name] = row
    base = best["static"]
    print(f"Case I sweeps, {args.n} trajectories each ({args.config}; --no-T, baselines off; "
          f"best of {args.repeat}; {time.strftime('%Y-%m-%d %H:%M')}, load average "
          f"{os.getloadavg()[0]:.1f})")
    print(f"{'rule':<32} {'wall s':>8} {'ratio':>6} {'batch s':>8} {'ratio':>6} "
          f"{'events/traj':>11} {'min gap s':>10}  checks a-e")
    for name, r in best.items():
        print(f"{name:<32} {r['wall_s']:8.1f} {r['wall_s'] / base['wall_s']:6.2f} "
              f"{r['main_s']:8.1f} {r['main_s'] / base['main_s']:6.2f} "
              f"{r['events_mean']:11.1f} {r['min_gap']:10.4g}  "
              + " ".join(f"{c}:{v}" for c, v in r["checks"].items()))


if __name__ == "__main__":
    sys.exit(main())
