"""Affine arithmetic over the jaxpr interpreter: enclosures that keep linear correlations.

Natural interval evaluation cannot cancel: in the Jacobian of the spring's closed loop,
``-3 X^2 + 3 X^2`` (plant minus the controller's cancellation) encloses to ``[-6 |X| w, ...]``
for a box of width ``w``, so the bound ``P1`` of Theorem thm:vdot_bound needs very small boxes.
An affine form ``x = c + sum_k h_k eps_k + delta`` (``eps_k`` in ``[-1, 1]`` one per input
coordinate of the box, ``|delta| <= err``) carries the linear dependence on the inputs, so
such terms cancel exactly and only second-order remainders (``~ rad^2``) are left.

Soundness: every rule returns a form whose set contains the exact result for every value of
the ``eps`` and ``delta`` of its arguments. Float rounding of the centre and coefficients is
charged to ``err`` (``4 eps_mach (|c| + sum |h|)`` per operation, plus underflow terms) and
``err`` itself is accumulated with upward rounding. Non-linear rules use the mean value
theorem with an interval enclosure of the derivative over the argument's range. Primitives
without an affine rule fall back to the interval rule of :mod:`etverify.bounds` (sound,
correlation lost). ``affine_inclusion(fun)`` returns a function of :class:`Interval` boxes
that gives :class:`Interval` results: the intersection of the affine and the natural interval
enclosures, both sound.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from etverify.bounds import interval as iv
from etverify.bounds._interpreter import (
    is_interval,
)
from etverify.bounds._interval_ops import Interval
from etverify.bounds._rounding import EPS, TINY

ROUND = 4.0 * EPS


@jax.tree_util.register_pytree_node_class
class Affine:
    """``c + h . eps + [-err, err]``: ``c`` of shape ``s``, ``h`` of shape ``s + (K,)``."""

    __slots__ = ("c", "err", "h")

    def __init__(self, c, h, err):
        self.c, self.h, self.err = c, h, err

    def tree_flatten(self):
        return (self.c, self.h, self.err), None

    @classmethod
    def tree_unflatten(cls, aux, ch):
        return cls(*ch)

    @property
    def shape(self):
        return jnp.shape(self.c)

    @property
    def K(self):
        return self.h.shape[-1]

    def radius(self):
        """An upper bound of ``sum |h| + err``."""
        return _up_sum(jnp.sum(jnp.abs(self.h), axis=-1), self.err, self.K)

    def to_interval(self) -> Interval:
        rad = self.radius()
        return Interval._raw(iv.round_down(self.c - rad), iv.round_up(self.c + rad))


def _up_sum(s_abs, err, K):
    """``s_abs + err`` rounded up, with the summation error of ``s_abs`` (K terms)."""
    return iv.round_up_nonneg(s_abs * (1.0 + (K + 2) * EPS) + err + K * TINY)


def _rounding(c, h, K):
    """Charge for the rounding of a freshly computed centre and coefficients."""
    return ROUND * (jnp.abs(c) + jnp.sum(jnp.abs(h), axis=-1)) + (K + 1) * 4.0 * TINY


def _const(x, K):
    x = jnp.asarray(x, jnp.float64)
    return Affine(x, jnp.zeros(x.shape + (K,)), jnp.zeros(x.shape))


def from_interval(x: Interval, K: int) -> Affine:
    """An interval as an affine form with no shared symbols (``c`` = midpoint)."""
    c = x.midpoint()
    rad = iv.round_up_nonneg(jnp.maximum(x.upper - c, c - x.lower))
    rad = jnp.where(jnp.isfinite(rad), rad, jnp.inf)
    return Affine(c, jnp.zeros(c.shape + (K,)), rad)


def from_box(box: Interval) -> Affine:
    """The input box as affine forms, one symbol per coordinate (flattened)."""
    c = box.midpoint()
    rad = iv.round_up_nonneg(jnp.maximum(box.upper - c, c - box.lower))
    K = int(np.prod(c.shape)) if c.ndim else 1
    h = jnp.diag(jnp.reshape(rad, (-1,))).reshape(c.shape + (K,))
    return Affine(c, h, jnp.zeros(c.shape))


def _as_aff(x, K):
    if isinstance(x, Affine):
        return x
    if is_interval(x):
        return from_interval(x, K)
    return _const(x, K)


def _is_data(x):
    return isinstance(x, Affine) or jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating)
