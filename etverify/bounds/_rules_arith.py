"""Interval rules of the arithmetic primitives (add, mul, pow, exp, sin, dot_general, ...),
registered in the interpreter's table.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.extend import core as jcore

from etverify.bounds import interval as iv
from etverify.bounds._elementary import _monotone_increasing
from etverify.bounds._interpreter import (
    INCLUSION_RULES,
    UnsupportedPrimitiveError,
    is_interval,
    register,
)
from etverify.bounds._interval_ops import Interval, as_interval, hi, lo
from etverify.bounds._jaxpr import bind as _bind
from etverify.bounds._jaxpr import sub_jaxprs

# ------------------------------------------------------------------------------- helpers


def _lohi(args):
    return [lo(a) for a in args], [hi(a) for a in args]


def _structural(prim_name: str):
    """Rule for a primitive that only moves, copies or selects values (no arithmetic).

    Such a primitive maps the lower ends to the lower ends and the upper ends to the upper
    ends, so it is applied to each separately (constants count as point intervals).
    """

    def rule(*args, **params):
        prim = primitives().get(prim_name)
        if prim is None:  # a name this jax version does not define under lax
            raise UnsupportedPrimitiveError(prim_name)
        los, his = _lohi(args)
        out_lo = _bind(prim, los, params)
        out_hi = _bind(prim, his, params)
        if prim.multiple_results:
            return [Interval._raw(a, b) for a, b in zip(out_lo, out_hi)]
        return Interval._raw(out_lo, out_hi)

    return rule


@functools.cache
def primitives() -> dict:
    """Map primitive names to primitive objects, found by tracing small functions.

    Traced on the first call (a structural rule's first use) and cached: importing the
    package traces nothing and starts no JAX backend.
    """
    found: dict = {}

    def collect(jaxpr):
        for eqn in jaxpr.eqns:
            found.setdefault(eqn.primitive.name, eqn.primitive)
            for sub, _ in sub_jaxprs(eqn):
                collect(sub)

    x = jnp.zeros((2, 3))
    probes = [
        lambda a: jnp.broadcast_to(a[:, :1], (2, 3)),
        lambda a: jnp.reshape(a, (3, 2)),
        lambda a: a[:, 1:2],
        lambda a: jnp.squeeze(a[:1]),
        lambda a: jnp.expand_dims(a, 0),
        lambda a: a.T,
        lambda a: jnp.concatenate([a, a]),
        lambda a: jnp.stack([a, a]),
        lambda a: jnp.split(a, 3, axis=1),
        lambda a: jnp.pad(a, 1),
        lambda a: a[::-1],
        lambda a: jnp.where(a > 0, a, a),
        lambda a: lax.dynamic_slice(a, (0, 0), (1, 1)),
        lambda a: lax.dynamic_update_slice(a, a[:1], (0, 0)),
        lambda a: a.astype(jnp.float32),
        lambda a: jnp.max(a, axis=0),
        lambda a: jnp.min(a, axis=0),
        lambda a: a[jnp.array([0, 1])],
        lambda a: lax.copy_p.bind(a),
        lambda a: jnp.clip(a, 0.0, 1.0),
        lambda a: lax.clamp(0.0, a, 1.0),
        lambda a: jnp.sign(a),
        lambda a: jnp.floor(a) + jnp.ceil(a) + jnp.round(a),
        lambda a: jnp.argmax(a),
    ]
    for probe in probes:
        try:
            collect(jax.make_jaxpr(probe)(x).jaxpr)
        except (TypeError, ValueError, AttributeError, NotImplementedError):  # pragma: no cover
            continue  # a probe that this jax version does not support
    for name in dir(lax):
        obj = getattr(lax, name)
        if isinstance(obj, jcore.Primitive):
            found.setdefault(obj.name, obj)
    return found


# Registered by name; a name this jax version lacks is never looked up (the interpreter keys
# its rules by ``eqn.primitive.name``).
for _name in [
    "broadcast_in_dim", "reshape", "slice", "squeeze", "expand_dims", "transpose",
    "concatenate", "stack", "split", "rev", "copy", "copy_p", "dynamic_slice",
    "dynamic_update_slice", "gather", "reduce_max", "reduce_min", "pad",
    "optimization_barrier", "unstack",
]:
    INCLUSION_RULES[_name] = _structural(_name)


# ------------------------------------------------------------------------- arithmetic rules


@register("add", "add_any")
def _add(x, y, **_params):
    return iv.add(x, y)


@register("sub")
def _sub(x, y, **_params):
    return iv.sub(x, y)


@register("mul")
def _mul(x, y, **_params):
    return iv.mul(x, y)


@register("div")
def _div(x, y, **_params):
    if not jnp.issubdtype(jnp.asarray(lo(x)).dtype, jnp.floating):
        raise UnsupportedPrimitiveError("div (integer)")
    return iv.div(x, y)


@register("neg")
def _neg(x, **_params):
    return iv.neg(x)


@register("integer_pow")
def _integer_pow(x, *, y, **_params):
    return iv.integer_pow(x, y)


@register("square")
def _square(x, **_params):
    return iv.integer_pow(x, 2)


@register("pow")
def _pow(x, y, **_params):
    if not is_interval(y):
        yv = np.asarray(y)
        if np.all(yv == np.round(yv)):
            if yv.ndim == 0:
                return iv.integer_pow(x, int(yv))
            # element-wise integer exponents: evaluate each distinct value and select
            x = as_interval(x)
            result = None
            for k in np.unique(yv):
                part = iv.integer_pow(x, int(k))
                mask = jnp.asarray(yv == k)
                if result is None:
                    result = Interval._raw(jnp.broadcast_to(part.lower, mask.shape),
                                           jnp.broadcast_to(part.upper, mask.shape))
                else:
                    result = Interval._raw(jnp.where(mask, part.lower, result.lower),
                                           jnp.where(mask, part.upper, result.upper))
            return result
    elif bool(np.all(np.asarray(jax.device_get(lo(y)) == hi(y)))) if not isinstance(
            lo(y), jax.core.Tracer) else False:
        return _pow(x, np.asarray(lo(y)))
    # general real exponent: x ** y = exp(y log x) on x > 0
    return iv.exp(iv.mul(y, iv.log(x)))


@register("sqrt")
def _sqrt(x, **_params):
    return iv.sqrt(x)


@register("rsqrt")
def _rsqrt(x, **_params):
    return iv.reciprocal(iv.sqrt(x))


@register("cbrt")
def _cbrt(x, **_params):
    return _monotone_increasing(jnp.cbrt, as_interval(x))


@register("abs")
def _abs(x, **_params):
    return iv.abs_(x)


@register("max")
def _max(x, y, **_params):
    return iv.maximum(x, y)


@register("min")
def _min(x, y, **_params):
    return iv.minimum(x, y)


@register("clamp")
def _clamp(low, x, high, **_params):
    return iv.clamp(low, x, high)


@register("exp")
def _exp(x, **params):
    return iv.exp(x)


@register("exp2")
def _exp2(x, **params):
    return iv.exp2(x)


@register("expm1")
def _expm1(x, **params):
    return iv.expm1(x)


@register("log")
def _log(x, **params):
    return iv.log(x)


@register("log1p")
def _log1p(x, **params):
    return iv.log1p(x)


@register("sin")
def _sin(x, **params):
    return iv.sin(x)


@register("cos")
def _cos(x, **params):
    return iv.cos(x)


@register("tanh")
def _tanh(x, **params):
    return iv.tanh(x)


@register("atan")
def _atan(x, **params):
    return iv.arctan(x)


@register("atan2")
def _atan2(y, x, **params):
    return iv.arctan2(y, x)


@register("logistic")
def _logistic(x, **params):
    return iv.logistic(x)


def _monotone_exact(fn):
    """Rule for a non-decreasing function that is exact in floats (sign, floor, ceil...)."""

    def rule(x, **params):
        return Interval._raw(fn(lo(x)), fn(hi(x)))

    return rule


for _name, _fn in [("sign", lax.sign), ("floor", lax.floor), ("ceil", lax.ceil)]:
    INCLUSION_RULES[_name] = _monotone_exact(_fn)


@register("round")
def _round(x, **params):
    return Interval._raw(lax.round(lo(x), **params), lax.round(hi(x), **params))


@register("convert_element_type")
def _convert(x, *, new_dtype, **params):
    x_lo, x_hi = lo(x), hi(x)
    out_l = lax.convert_element_type(x_lo, new_dtype)
    out_h = lax.convert_element_type(x_hi, new_dtype)
    if jnp.issubdtype(new_dtype, jnp.floating) and jnp.finfo(new_dtype).bits < 64:
        # narrowing rounds to nearest: step outward in the narrow type
        out_l = jnp.where(out_l.astype(jnp.float64) > x_lo,
                          jnp.nextafter(out_l, jnp.asarray(-jnp.inf, new_dtype)), out_l)
        out_h = jnp.where(out_h.astype(jnp.float64) < x_hi,
                          jnp.nextafter(out_h, jnp.asarray(jnp.inf, new_dtype)), out_h)
    if jnp.issubdtype(new_dtype, jnp.integer) and jnp.issubdtype(jnp.asarray(x_lo).dtype,
                                                                 jnp.floating):
        # float -> int truncates toward zero: monotone non-decreasing, exact
        pass
    return Interval._raw(out_l, out_h)


@register("reduce_sum")
def _reduce_sum(x, *, axes, **params):
    return iv.reduce_sum(x, axes)


@register("dot_general")
def _dot_general(x, y, *, dimension_numbers, **params):
    """Contraction as an element-wise product on a broadcast layout and a bounded sum."""
    (lc, rc), (lb, rb) = dimension_numbers
    x, y = as_interval(x), as_interval(y)
    xs, ys = x.shape, y.shape
    lfree = [d for d in range(len(xs)) if d not in lc and d not in lb]
    rfree = [d for d in range(len(ys)) if d not in rc and d not in rb]
    batch_shape = [xs[d] for d in lb]
    lfree_shape = [xs[d] for d in lfree]
    rfree_shape = [ys[d] for d in rfree]
    c_shape = [xs[d] for d in lc]
    nb, nl, nr = len(batch_shape), len(lfree_shape), len(rfree_shape)
    nc = len(c_shape)

    def arrange(a, batch, free, contract, free_first):
        perm = list(batch) + list(free) + list(contract)
        a = jnp.transpose(a, perm)
        # insert singleton axes for the other operand's free dims
        shape = list(a.shape)
        if free_first:  # lhs: batch, lfree, [1]*nr, contract
            new = shape[:nb + nl] + [1] * nr + shape[nb + nl:]
        else:  # rhs: batch, [1]*nl, rfree, contract
            new = shape[:nb] + [1] * nl + shape[nb:]
        return jnp.reshape(a, new)

    xl = arrange(x.lower, lb, lfree, lc, True)
    xh = arrange(x.upper, lb, lfree, lc, True)
    yl = arrange(y.lower, rb, rfree, rc, False)
    yh = arrange(y.upper, rb, rfree, rc, False)
    prod = iv.mul(Interval._raw(xl, xh), Interval._raw(yl, yh))
    axes = tuple(range(nb + nl + nr, nb + nl + nr + nc))
    if nc == 0:
        return prod
    out = iv.reduce_sum(prod, axes)
    pref = params.get("preferred_element_type")
    if pref is not None and not jnp.issubdtype(pref, jnp.floating):
        return out
    return out


@register("cumsum")
def _cumsum(x, *, axis, reverse, **params):
    x = as_interval(x)
    n = x.shape[axis]
    if not jnp.issubdtype(x.dtype, jnp.floating):
        return Interval._raw(lax.cumsum(x.lower, axis, reverse), lax.cumsum(x.upper, axis, reverse))
    factor = iv.sum_error_factor(n)
    s_lo = lax.cumsum(x.lower, axis, reverse)
    s_hi = lax.cumsum(x.upper, axis, reverse)
    e_lo = factor * lax.cumsum(jnp.abs(x.lower), axis, reverse) + n * 2.0 * iv.TINY
    e_hi = factor * lax.cumsum(jnp.abs(x.upper), axis, reverse) + n * 2.0 * iv.TINY
    return Interval._raw(iv.round_down(s_lo - e_lo), iv.round_up(s_hi + e_hi))
