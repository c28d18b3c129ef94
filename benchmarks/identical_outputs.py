"""Capture the outputs a refactor must leave bit-identical, or diff two captures.

    python benchmarks/identical_outputs.py capture DIR   # run the commands, keep the outputs
    python benchmarks/identical_outputs.py diff OLD NEW  # compare; exit 1 on a difference

The commands: ``etverify reproduce``'s JSON, a 1024-trajectory Case I sweep's ``summary.json`` and
``.npz`` files, ``bounds --json`` and ``certify --json`` (a small corner region). The
run-time fields (seconds, wall times) are dropped from the JSON before comparing: they are the
only fields that may differ between two runs of the same code.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import zipfile
from pathlib import Path

# Keys whose values are timings or hosts, not results.
VOLATILE = {"seconds", "wall_seconds", "elapsed_s", "elapsed", "time_s", "compile_seconds",
            "runtime_s", "wall_s", "wall_time_s", "stage_seconds", "timings", "started", "finished",
            "created", "host", "peak_rss_mb", "peak_rss_bytes", "command", "out"}

COMMANDS = {
    "reproduce": ["reproduce", "--out", "{dir}/reproduce"],
    "sweep": ["sweep", "experiments/case1.toml", "--n", "1024", "--out", "{dir}/sweep", "--quiet"],
    "bounds": ["bounds", "--json"],
    # a small region on which the branch and bound converges well inside its budget, so that the
    # result does not depend on the machine's speed
    "certify": ["certify", "--x0-box=4.5,4.5:5,5", "--phases", "0:0.1", "--horizon", "1",
                "--budget", "300", "--json", "--quiet"],
}


def _strip(value, root: str):
    if isinstance(value, dict):
        return {k: _strip(v, root) for k, v in value.items() if k not in VOLATILE}
    if isinstance(value, list):
        return [_strip(v, root) for v in value]
    if isinstance(value, str):  # paths of written files: relative to the capture
        return value.replace(root, "<DIR>")
    return value


def capture(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for name, args in COMMANDS.items():
        argv = [sys.executable, "-m", "etverify.cli"] + [a.format(dir=out) for a in args]
        print(f"[{name}] {' '.join(argv[2:])}", flush=True)
        proc = subprocess.run(argv, capture_output=True, text=True)
        (out / f"{name}.stdout").write_text(proc.stdout)
        (out / f"{name}.stderr").write_text(proc.stderr)
        (out / f"{name}.rc").write_text(str(proc.returncode))
        if name in ("bounds", "certify"):
            (out / f"{name}.json").write_text(proc.stdout.strip().splitlines()[-1])


def _fingerprints(root: Path) -> dict[str, str]:
    prints = {}
    files = [*root.glob("*.json"), *root.glob("*.rc"), *root.glob("reproduce/*.json"),
             *root.glob("sweep/summary.json"), *root.glob("sweep/*.npz")]
    for path in sorted(files):
        rel = str(path.relative_to(root))
        if path.suffix == ".json":
            data = json.dumps(_strip(json.loads(path.read_text()), str(root)), sort_keys=True)
            prints[rel] = hashlib.sha256(data.encode()).hexdigest()
        elif path.suffix == ".npz":
            with zipfile.ZipFile(path) as archive:  # the arrays, not the zip's timestamps
                for member in sorted(archive.namelist()):
                    digest = hashlib.sha256(archive.read(member)).hexdigest()
                    prints[f"{rel}:{member}"] = digest
        else:
            prints[rel] = path.read_text().strip()
    return prints


def diff(old: Path, new: Path) -> int:
    a, b = _fingerprints(old), _fingerprints(new)
    bad = 0
    for key in sorted(set(a) | set(b)):
        if a.get(key) != b.get(key):
            bad += 1
            print(f"DIFFERS {key}")
    print(f"{len(set(a) | set(b)) - bad} identical, {bad} different")
    return 1 if bad else 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "capture":
        capture(Path(sys.argv[2]))
    elif len(sys.argv) == 4 and sys.argv[1] == "diff":
        sys.exit(diff(Path(sys.argv[2]), Path(sys.argv[3])))
    else:
        sys.exit(__doc__)
