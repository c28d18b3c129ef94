"""Fixed-size batches: a jitted function over arrays of any length, in padded chunks of one
size, so that it compiles once (the bounds', certify's and the timing map's kernels)."""

from __future__ import annotations

import numpy as np


def run_chunked(fn, arrays, chunk):
    """Apply a fixed-size jitted ``fn`` to arrays with a leading batch axis of any length."""
    n = arrays[0].shape[0]
    if n == 0:
        return None
    outs = []
    for start in range(0, n, chunk):
        part = [a[start:start + chunk] for a in arrays]
        k = part[0].shape[0]
        if k < chunk:
            part = [np.concatenate([p, np.repeat(p[-1:], chunk - k, axis=0)]) for p in part]
        res = fn(*part)
        res = [np.asarray(r)[:k] for r in res]
        outs.append(res)
    return [np.concatenate([o[i] for o in outs]) for i in range(len(outs[0]))]
