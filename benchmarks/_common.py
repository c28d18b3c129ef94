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
