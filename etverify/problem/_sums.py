"""Small sums and matrix-vector products that round the same wherever a lane sits in a batch."""

from __future__ import annotations

import jax.numpy as jnp


def ordered_sum(v, axis: int = -1):
    """The sum of ``v`` along ``axis`` (a small, static length) as a chain of adds in index
    order.

    XLA may evaluate a reduction in an order that depends on where an element sits in a batch
    (a vectorised loop body or its remainder), so that one trajectory could round differently
    in a different batch; a fixed chain of adds rounds the same everywhere, and on CPU it fuses
    with its neighbours where a reduction starts a kernel of its own. Problems should write
    their sums over state components with this.
    """
    v = jnp.moveaxis(jnp.asarray(v), axis, 0)
    total = v[0]
    for k in range(1, v.shape[0]):
        total = total + v[k]
    return total


def small_matvec(M, x):
    """``M @ x`` for a small constant matrix, as a fusable elementwise product and sum.

    On CPU, XLA emits a separate kernel (and transposes) for every ``dot``; inside the engine's
    loop a few 2x2 products cost more than the rest of the RK4 step. Problems should write their
    small matrix-vector products with this (the sums in a fixed order: :func:`ordered_sum`).
    """
    return ordered_sum(jnp.asarray(M) * x[None, :], axis=1)
