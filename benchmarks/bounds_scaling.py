"""How ``etverify bounds`` grows with the state dimension: n = 2 (the spring), 3 (the test
suite's three-state problem, tests/three_state_problem.py), 4 (the built-in flexible-joint arm).

    python benchmarks/bounds_scaling.py [--budget 120] [--radii 12] [--only spring,...]
                                        [--repeat K]

Each problem runs ``etverify bounds --json`` (default reference set: the reference's own
trajectory) in its own process, one after the other in this run, so that each peak RSS is its
own and the times are side by side on the same machine; the table gives wall time, peak RSS,
the verdict, and the wall and CPU (user + system) times as ratios of the spring's: on a loaded
machine a problem whose threads overlap (the L(R) verdict beside the constants) loses that
overlap, and its wall ratio moves toward its CPU ratio. With ``--repeat K`` the problems run
in K rounds (each round all of them, in order): the table gives each problem's median time
and largest peak, and each round's ratio to that round's spring, so that a slow spell of the
shared machine shows as one round's outlier rather than as the result.
"""

from __future__ import annotations

import argparse
import json
import statistics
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
    wall, rc, peak, lines, tail, cpu = _common.run_child(cmd)
    result = json.loads(lines[-1]) if lines else {}
    return {"wall_s": wall, "cpu_s": cpu, "rc": rc, "peak_mib": peak,
            "verdict": result.get("verdict"), "stderr": tail}


def _ratios(rows, base, key) -> str:
    """Each round's ``key`` as a ratio of that round's spring run, and their median."""
    if not base:
        return "-"
    each = [r[key] / b[key] for r, b in zip(rows, base)]
    text = ", ".join(f"{x:.2f}" for x in each)
    return text + (f" (median {statistics.median(each):.2f})" if len(each) > 1 else "")


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--budget", type=float, default=120.0)
    ap.add_argument("--radii", type=int, default=12)
    ap.add_argument("--only", default=",".join(PROBLEMS))
    ap.add_argument("--repeat", type=int, default=1, help="rounds of all problems (median)")
    args = ap.parse_args()
    names = args.only.split(",")
    unknown = [n for n in names if n not in PROBLEMS]
    if unknown or args.repeat < 1:
        print(f"error: --only takes names from {', '.join(PROBLEMS)}; --repeat an integer >= 1",
              file=sys.stderr)
        sys.exit(2)
    runs = {name: [] for name in names}
    for k in range(args.repeat):
        for name in names:
            spec, n = PROBLEMS[name]
            row = run_one(spec, args.budget, args.radii)
            runs[name].append(row)
            print(f"round {k + 1}: {name:15s} n={n}: {row['wall_s']:7.1f} s (CPU "
                  f"{row['cpu_s']:6.1f} s), peak RSS {row['peak_mib']:6.0f} MiB, verdict "
                  f"{row['verdict']} (exit {row['rc']})", flush=True)
            if row["rc"] not in (0, 1):
                print("   ", row["stderr"])
    base = runs.get("spring")
    print("\n| problem | n | wall s (median) | peak RSS MiB (largest) | verdict | time / spring "
          "(each round) | CPU s / spring (each round) |")
    print("|---|---|---|---|---|---|---|")
    for name in names:
        rs = runs[name]
        wall = statistics.median(r["wall_s"] for r in rs)
        peak = max(r["peak_mib"] for r in rs)
        verdicts = "/".join(sorted({str(r["verdict"]) for r in rs}))
        print(f"| {name} | {PROBLEMS[name][1]} | {wall:.1f} | {peak:.0f} | {verdicts} | "
              f"{_ratios(rs, base, 'wall_s')} | {_ratios(rs, base, 'cpu_s')} |")


if __name__ == "__main__":
    main()
