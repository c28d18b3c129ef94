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


# the experiment file whose region a reach benchmark takes, by problem/reference
EXPERIMENT_FILES = {"spring/case1": "case1.toml", "spring/case2": "case2.toml",
                    "flexible_joint": "flexible_joint.toml",
                    "flexible_joint/sine": "flexible_joint.toml"}


def experiment_region(item: str, n: int, horizon: float = 10.0):
    """The region (box of ``x(0)``, phases) of ``item``'s experiment file, over ``horizon``;
    ``[-5, 5]^n`` and ``[0, 2 pi]`` for a problem without one."""
    import math

    import numpy as np

    from etverify.certify import Region
    from etverify.sweep import load_config

    if item in EXPERIMENT_FILES:
        cfg = load_config(ROOT / "experiments" / EXPERIMENT_FILES[item])
        return Region(np.array(cfg.x0_lo, float), np.array(cfg.x0_hi, float),
                      float(cfg.phase_lo), float(cfg.phase_hi), horizon)
    return Region(np.full(n, -5.0), np.full(n, 5.0), 0.0, 2 * math.pi, horizon)


def experiment(item: str, horizon: float = 10.0):
    """``(problem, reference, region)`` of ``"problem/reference"`` (the problem's first
    reference when none is named) with :func:`experiment_region`'s region."""
    from etverify.problem import load_problem

    name, _, ref_name = item.partition("/")
    problem = load_problem(name)
    reference = problem.reference(ref_name or next(iter(problem.references)))
    return problem, reference, experiment_region(item, problem.n, horizon)
