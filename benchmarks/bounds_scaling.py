"""How ``etverify bounds`` grows with the state dimension: n = 2 (the spring), 3 (the test
suite's three-state problem, tests/three_state_problem.py), 4 (the built-in flexible-joint arm).

    python benchmarks/bounds_scaling.py [--budget 120] [--radii 12] [--only spring,...]

Each problem runs ``etverify bounds --json`` (default reference set: the reference's own
trajectory) in its own process, one after the other in this run, so that each peak RSS is its
own and the times are side by side on the same machine; the table gives wall time, peak RSS,
the verdict, and the time as a ratio of the spring's.
"""

from __future__ import annotations

import argparse
import json
import sys

import _common

PROBLEMS = {
    "spring": ("spring", 2),
    "three_state": (str(_common.ROOT / "tests" / "three_state_problem.py") + ":THREE_STATE", 3),
    "flexible_joint": ("flexible_joint", 4),
}


def run_one(spec: str, budget: float, radii: int) -> dict:
    """One ``bounds`` run in a child process, with its own peak RSS."""
    cmd = [sys.executable, "-m", "etverify.cli", "bounds", "--problem", spec, "--json",
           "--budget", str(budget), "--radii", str(radii)]
    wall, rc, peak, lines, tail = _common.run_child(cmd)
    result = json.loads(lines[-1]) if lines else {}
    return {"wall_s": wall, "rc": rc, "peak_mib": peak, "verdict": result.get("verdict"),
            "stderr": tail}


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--budget", type=float, default=120.0)
    ap.add_argument("--radii", type=int, default=12)
    ap.add_argument("--only", default=",".join(PROBLEMS))
    args = ap.parse_args()
    rows = []
    for name in args.only.split(","):
        spec, n = PROBLEMS[name]
        row = run_one(spec, args.budget, args.radii)
        rows.append((name, n, row))
        print(f"{name:15s} n={n}: {row['wall_s']:7.1f} s, peak RSS {row['peak_mib']:6.0f} MiB, "
              f"verdict {row['verdict']} (exit {row['rc']})", flush=True)
        if row["rc"] not in (0, 1):
            print("   ", row["stderr"])
    base = next((r["wall_s"] for name, _, r in rows if name == "spring"), None)
    print("\n| problem | n | wall s | peak RSS MiB | verdict | time / spring |")
    print("|---|---|---|---|---|---|")
    for name, n, r in rows:
        ratio = f"{r['wall_s'] / base:.2f}" if base else "-"
        print(f"| {name} | {n} | {r['wall_s']:.1f} | {r['peak_mib']:.0f} | {r['verdict']} | "
              f"{ratio} |")


if __name__ == "__main__":
    main()
