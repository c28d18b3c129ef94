"""Interval rules of comparisons, logic, select and ``cond`` (the call-like primitives, jit,
custom_jvp, ..., are interpreted by :func:`etverify.bounds._jaxpr.eval_jaxpr` itself).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from etverify.bounds import interval as iv
from etverify.bounds._interpreter import (
    UnsupportedPrimitiveError,
    eval_closed_jaxpr_interval,
    is_interval,
    register,
)
from etverify.bounds._interval_ops import Interval, as_interval, hi, lo
from etverify.bounds._rules_arith import _structural

# ------------------------------------------------------------------ comparisons and logic


@register("lt")
def _lt(x, y, **_params):
    return iv.less(x, y)


@register("le")
def _le(x, y, **_params):
    return iv.less_equal(x, y)


@register("gt")
def _gt(x, y, **_params):
    return iv.less(y, x)


@register("ge")
def _ge(x, y, **_params):
    return iv.less_equal(y, x)


@register("eq")
def _eq(x, y, **_params):
    return iv.equal(x, y)


@register("ne")
def _ne(x, y, **_params):
    e = iv.equal(x, y)
    return Interval._raw(~e.upper, ~e.lower)


@register("and")
def _and(x, y, **_params):
    return Interval._raw(lo(x) & lo(y), hi(x) & hi(y))


@register("or")
def _or(x, y, **_params):
    return Interval._raw(lo(x) | lo(y), hi(x) | hi(y))


@register("not")
def _not(x, **_params):
    if jnp.asarray(lo(x)).dtype != jnp.bool_:
        raise UnsupportedPrimitiveError("not (bitwise on integers)")
    return Interval._raw(~hi(x), ~lo(x))


@register("select_n")
def _select_n(pred, *cases, **_params):
    """``cases[pred]``; an undecided predicate gives the hull of the cases it may pick."""
    if not is_interval(pred):
        return _structural("select_n")(pred, *cases)
    p_lo = jnp.asarray(pred.lower).astype(jnp.int32)
    p_hi = jnp.asarray(pred.upper).astype(jnp.int32)
    cases = [as_interval(c) for c in cases]
    shape = jnp.broadcast_shapes(p_lo.shape, *[c.shape for c in cases])
    lower = jnp.full(shape, jnp.inf, dtype=cases[0].lower.dtype) if jnp.issubdtype(
        cases[0].dtype, jnp.floating) else None
    if lower is None:
        raise UnsupportedPrimitiveError("select_n (undecided predicate on integer cases)")
    upper = jnp.full(shape, -jnp.inf, dtype=lower.dtype)
    for i, c in enumerate(cases):
        possible = (p_lo <= i) & (i <= p_hi)
        lower = jnp.where(possible, jnp.minimum(lower, c.lower), lower)
        upper = jnp.where(possible, jnp.maximum(upper, c.upper), upper)
    return Interval._raw(lower, upper)


# ------------------------------------------------------------------- higher-order primitives


@register("cond")
def _cond(index, *args, branches, **params):
    """``lax.cond`` / ``lax.switch``: the chosen branch, or the hull of the possible ones."""
    if not is_interval(index):
        return eval_closed_jaxpr_interval(branches[int(index)], *args)
    i_lo = int(np.min(np.asarray(index.lower))) if not isinstance(
        index.lower, jax.core.Tracer) else 0
    i_hi = int(np.max(np.asarray(index.upper))) if not isinstance(
        index.upper, jax.core.Tracer) else len(branches) - 1
    outs = None
    for b in range(max(0, i_lo), min(len(branches) - 1, i_hi) + 1):
        res = [as_interval(o) for o in eval_closed_jaxpr_interval(branches[b], *args)]
        outs = res if outs is None else [iv.hull(a, c) for a, c in zip(outs, res)]
    return outs
