"""Shared helpers for the benchmark scripts (run them from the repository root)."""

from __future__ import annotations

import resource
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # the scipy reference lives with the tests
    sys.path.insert(0, str(ROOT))


def peak_rss_mib() -> float:
    """Peak resident set size of this process so far, in MiB (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def random_batch(n: int, seed: int = 0, box: float = 5.0):
    import numpy as np

    rng = np.random.default_rng(seed)
    return rng.uniform(-box, box, (n, 2)), rng.uniform(0.0, 2 * np.pi, n)


def run_child(cmd, env=None):
    """Run ``cmd`` (a list) in a child process from the repository root with the package on
    ``PYTHONPATH``: ``(wall seconds, exit code, its own peak RSS in MiB (os.wait4), stdout
    lines, the last 300 characters of stderr, its CPU seconds (user + system))``."""
    import os
    import subprocess
    import tempfile
    import time

    env = dict(os.environ if env is None else env, PYTHONPATH=str(ROOT))
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, text=True, env=env, cwd=ROOT)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        out.seek(0)
        err.seek(0)
        lines = out.read().strip().splitlines()
        tail = err.read().strip()[-300:]
    return (wall, os.waitstatus_to_exitcode(status), usage.ru_maxrss / 1024.0, lines, tail,
            usage.ru_utime + usage.ru_stime)
