"""How a sweep's time and memory grow with the number of trajectories (Case I).

    python benchmarks/sweep_scaling.py [--n 16384,65536,262144] [--config experiments/case1.toml]

Each size runs ``etverify sweep CONFIG --n N --out TMP --quiet --json`` in its own process
(its own peak RSS, from ``os.wait4``), one after the other in this run; the baselines are the
config's (fixed sample sizes), the bound stage is skipped (``--no-T``) so that what grows is
the batch. Prints wall time, microseconds per trajectory, peak RSS, and the time per
trajectory as a ratio of the first size's (1.0 = linear in n).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile

import _common


def run_one(config: str, n: int, out_dir: str) -> dict:
    """One sweep in a child process, with its own peak RSS."""
    cmd = [sys.executable, "-m", "etverify.cli", "sweep", config, "--n", str(n), "--out",
           out_dir, "--quiet", "--json", "--no-T"]
    wall, rc, peak, lines, tail, _ = _common.run_child(cmd)
    summary = json.loads(lines[-1]) if lines else {}
    return {"wall_s": wall, "rc": rc, "peak_mib": peak, "stderr": tail,
            "min_gap": summary.get("min_inter_event", summary.get("observed_min"))}


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--config", default=str(_common.ROOT / "experiments" / "case1.toml"))
    ap.add_argument("--n", default="16384,65536,262144")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(v) for v in args.n.split(",")):
            row = run_one(args.config, n, os.path.join(tmp, f"n{n}"))
            rows.append((n, row))
            print(f"n={n:7d}: {row['wall_s']:7.1f} s, {1e6 * row['wall_s'] / n:7.1f} us per "
                  f"trajectory, peak RSS {row['peak_mib']:6.0f} MiB (exit {row['rc']})",
                  flush=True)
            if row["rc"] not in (0, 1):
                print("   ", row["stderr"])
    base = rows[0][1]["wall_s"] / rows[0][0]
    print("\n| n | wall s | us / trajectory | per-trajectory time / first | peak RSS MiB |")
    print("|---|---|---|---|---|")
    for n, r in rows:
        print(f"| {n} | {r['wall_s']:.1f} | {1e6 * r['wall_s'] / n:.1f} | "
              f"{r['wall_s'] / n / base:.2f} | {r['peak_mib']:.0f} |")


if __name__ == "__main__":
    main()
