"""Affine-arithmetic rules of the primitives and the jaxpr interpreter over them
(:func:`affine_inclusion`).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from etverify.bounds import interval as iv
from etverify.bounds._affine import (
    ROUND,
    Affine,
    _as_aff,
    _const,
    _is_data,
    _rounding,
    from_box,
    from_interval,
)
from etverify.bounds._interpreter import (
    INCLUSION_RULES,
    UnsupportedPrimitiveError,
    eval_closed_jaxpr_interval,
    is_interval,
)
from etverify.bounds._interval_ops import Interval
from etverify.bounds._jaxpr import bind as _bind
from etverify.bounds._jaxpr import bind_eqn, eval_jaxpr
from etverify.bounds._rounding import EPS, PAD_ULPS, TINY, TRIG_MAX_ARG
from etverify.bounds._rules_arith import primitives

# ------------------------------------------------------------------------------ rules

AFFINE_RULES: dict[str, Callable] = {}


def _reg(*names):
    def deco(f):
        for n in names:
            AFFINE_RULES[n] = f
        return f

    return deco


def _K_of(args):
    for a in args:
        if isinstance(a, Affine):
            return a.K
    return 1


def _bcast(a: Affine, shape):
    c = jnp.broadcast_to(a.c, shape)
    return Affine(c, jnp.broadcast_to(a.h, shape + (a.K,)), jnp.broadcast_to(a.err, shape))


@_reg("add", "add_any")
def _add(x, y, **_):
    K = _K_of([x, y])
    x, y = _as_aff(x, K), _as_aff(y, K)
    c = x.c + y.c
    h = x.h + y.h
    err = iv.round_up_nonneg(x.err + y.err + _rounding(c, h, K))
    return Affine(c, h, err)


@_reg("sub")
def _sub(x, y, **_):
    return _add(x, _neg(y))


@_reg("neg")
def _neg(x, **_):
    if not isinstance(x, Affine):
        return -jnp.asarray(x)
    return Affine(-x.c, -x.h, x.err)


def _times(a, b):
    """``a b`` of two bounds ``>= 0``, 0 where either is 0 (an unbounded ``delta`` times a
    factor that is exactly 0 is 0, not NaN)."""
    return jnp.where((a == 0) | (b == 0), 0.0, a * b)


def _mul_aff(x: Affine, y: Affine) -> Affine:
    """``x y``. The product of the symbol parts, ``(hx . eps)(hy . eps)``, is ``sum_k p_k
    eps_k^2`` (``p_k = hx_k hy_k``, in ``[sum min(p, 0), sum max(p, 0)]``: its midpoint goes
    into the centre) plus the cross terms, at most ``Rx Ry - sum |p|`` (``R = sum |h|``);
    the terms with ``delta`` are bounded by the radii. Compared with ``rx ry`` for the whole
    product this saves ``sum |p| / 2`` (all of it on a square's own symbols)."""
    K = x.K
    p = x.h * y.h
    p_sum = jnp.sum(p, axis=-1)
    p_abs = jnp.sum(jnp.abs(p), axis=-1)
    c = x.c * y.c + 0.5 * p_sum
    h = x.c[..., None] * y.h + y.c[..., None] * x.h
    Rx = jnp.sum(jnp.abs(x.h), axis=-1)
    Ry = jnp.sum(jnp.abs(y.h), axis=-1)
    up = iv.round_up_nonneg  # every error term here is >= 0
    # sums of K non-negative terms: relative error below (K + 2) EPS
    grow, shrink = 1.0 + (K + 2) * EPS, 1.0 - (K + 2) * EPS
    cross = up(up(Rx * Ry * grow * grow) - p_abs * shrink)
    nonlin = up(up(0.5 * p_abs * grow) + jnp.maximum(cross, 0.0)
                + up(_times(x.err, Ry * grow)) + up(_times(y.err, Rx * grow))
                + up(_times(x.err, y.err))
                + up(_times(jnp.abs(x.c), y.err)) + up(_times(jnp.abs(y.c), x.err)))
    # the centre's rounding, and the sum of p moved into it (K terms)
    rnd = ROUND * (jnp.abs(c) + jnp.abs(x.c * y.c) + jnp.sum(jnp.abs(x.c[..., None] * y.h)
                                        + jnp.abs(y.c[..., None] * x.h), axis=-1)) \
        + (K + 2) * EPS * p_abs + (K + 1) * 4.0 * TINY
    return Affine(c, h, up(nonlin + rnd))


def _square_aff(x: Affine) -> Affine:
    """``x^2 = c^2 + 2 c h eps + (h eps + delta)^2 + 2 c delta``, the square in ``[0, rad^2]``."""
    K = x.K
    rad = x.radius()
    up = iv.round_up_nonneg
    rad2 = up(rad * rad)
    half = 0.5 * rad2
    c = x.c * x.c + half
    h = 2.0 * x.c[..., None] * x.h
    err = up(up(2.0 * jnp.abs(x.c) * x.err) + half + _rounding(c, h, K) + ROUND * half)
    return Affine(c, h, err)


@_reg("mul")
def _mul(x, y, **_):
    K = _K_of([x, y])
    if isinstance(x, Affine) and isinstance(y, Affine) and x is y:
        return _square_aff(x)
    return _mul_aff(_as_aff(x, K), _as_aff(y, K))


def _pow_aff(x: Affine, k: int) -> Affine:
    if k == 1:
        return x
    if k == 2:
        return _square_aff(x)
    half = _pow_aff(x, k // 2)
    sq = _square_aff(half)
    return _mul_aff(sq, x) if k % 2 else sq


@_reg("abs")
def _abs(x, **_):
    """``|x| = a x + t`` with ``t`` in ``[0, g]``, ``g = max(-lo (1 + a), hi (1 - a))`` over the
    form's range ``[lo, hi]``: ``|x| - a x`` is convex and piecewise linear (0 at 0), so for any
    ``|a| <= 1`` its largest value on ``[lo, hi]`` is at an end. ``a = 1`` (the identity) where
    ``lo >= 0``, ``-1`` where ``hi <= 0``, else the chord's slope ``(hi + lo) / (hi - lo)``:
    the symbols survive, where the interval rule would drop them."""
    if not isinstance(x, Affine):
        return iv.abs_(x)
    K = x.K
    X = x.to_interval()
    lo, hi = X.lower, X.upper
    chord = jnp.clip((hi + lo) / jnp.where(hi > lo, hi - lo, 1.0), -1.0, 1.0)
    a = jnp.where(lo >= 0, 1.0, jnp.where(hi <= 0, -1.0, chord))
    up = iv.round_up_nonneg
    g = jnp.maximum(up(jnp.maximum(-lo * (1.0 + a), 0.0)), up(jnp.maximum(hi * (1.0 - a), 0.0)))
    c = a * x.c + 0.5 * g
    h = a[..., None] * x.h
    err = up(up(jnp.abs(a) * x.err) + up(0.5 * g) + _rounding(c, h, K) + ROUND * g)
    bad = ~(jnp.isfinite(lo) & jnp.isfinite(hi))
    return Affine(jnp.where(bad, 0.0, c), jnp.where(bad[..., None], 0.0, h),
                  jnp.where(bad, jnp.inf, err))


def _unary_mv(x: Affine, g_I, dg_I) -> Affine:
    """Mean value form: ``g(x) = g(c) + m (x - c) + (g'(xi) - m)(x - c)``, ``m = mid g'(X)``."""
    K = x.K
    X = x.to_interval()
    Gc = g_I(Interval._raw(x.c, x.c))
    dG = dg_I(X)
    m = dG.midpoint()
    m = jnp.where(jnp.isfinite(m), m, 0.0)
    up = iv.round_up_nonneg
    w = up(jnp.maximum(dG.upper - m, m - dG.lower))
    gc = Gc.midpoint()
    gc_rad = up(jnp.maximum(Gc.upper - gc, gc - Gc.lower))
    h = m[..., None] * x.h
    rad = x.radius()
    err = up(up(jnp.abs(m) * x.err) + up(w * rad) + gc_rad + _rounding(gc, h, K))
    bad = ~(jnp.isfinite(err) & jnp.isfinite(gc))
    err = jnp.where(bad, jnp.inf, err)
    gc = jnp.where(bad, 0.0, gc)
    return Affine(gc, jnp.where(bad[..., None], 0.0, h), err)


@_reg("integer_pow")
def _integer_pow(x, *, y, **_):
    if not isinstance(x, Affine):
        return INCLUSION_RULES["integer_pow"](x, y=y)
    k = int(y)
    if k >= 1:
        return _pow_aff(x, k)
    if k == 0:
        return _const(jnp.ones_like(x.c), x.K)
    return _unary_mv(x, lambda a: iv.integer_pow(a, k),
                     lambda a: iv.mul(Interval(float(k)), iv.integer_pow(a, k - 1)))


@_reg("square")
def _square(x, **_):
    return _square_aff(x) if isinstance(x, Affine) else INCLUSION_RULES["square"](x)


@_reg("div")
def _div(x, y, **_):
    K = _K_of([x, y])
    if not isinstance(y, Affine):
        y_c = jnp.asarray(y, jnp.float64)
        recip = _unary_mv(_const(y_c, K), lambda a: iv.integer_pow(a, -1),
                          lambda a: iv.neg(iv.integer_pow(a, -2)))
    else:
        recip = _unary_mv(y, lambda a: iv.integer_pow(a, -1),
                          lambda a: iv.neg(iv.integer_pow(a, -2)))
    return _mul_aff(_as_aff(x, K), recip)


def _mv_rule(g, dg):
    def rule(x, **_):
        if not isinstance(x, Affine):
            return g(x)
        return _unary_mv(x, g, dg)

    return rule


AFFINE_RULES["exp"] = _mv_rule(iv.exp, iv.exp)


def _trig_taylor(x: Affine, cosine: bool) -> Affine:
    """``sin`` / ``cos`` of an affine form by a second-order Taylor form at the centre ``c``:
    ``g(x) = g(c) + g'(c) t + R`` with ``t = x - c``, ``|t| <= rad`` and
    ``|R| <= sup |g''| rad^2 / 2 <= min(1, |g(c)| + rad) rad^2 / 2`` (``g'' = -g``, ``|g'| <= 1``).

    Only ``sin(c)`` and ``cos(c)`` are evaluated, as floats ``s, k``: under the accuracy model
    of the interval rules (:func:`etverify.bounds.sin`: error at most ``PAD_ULPS`` ulp of the
    value plus ``PAD_ULPS eps (1 + |c|)``, for ``|c| <= TRIG_MAX_ARG``) both are within
    ``a = PAD_ULPS eps (1 + |c| + max(|s|, |k|))`` of the exact values, so
    ``g(x) = g~ + m t + [g(c) - g~] + [g'(c) - m] t + R`` with ``g~, m`` the two floats is
    enclosed by centre ``g~``, coefficients ``m h`` and error
    ``|m| err + a + a rad + min(1, |g~| + a + rad) rad^2 / 2`` plus the rounding of ``m h``;
    where ``|g(x) - g(c)| <= rad`` (no coefficients) is narrower, that, and where either is
    at least as wide as ``[-1, 1]``, that range.
    Cheaper than the mean value form (no interval ``sin``/``cos`` over the range), with about
    half its remainder (that form's is the width of ``g'`` over the range times ``rad``, some
    ``|g(c)| rad^2``). Beyond ``TRIG_MAX_ARG`` (or non-finite), ``[-1, 1]``."""
    K = x.K
    rad = x.radius()
    s, k = jnp.sin(x.c), jnp.cos(x.c)
    value, slope = (k, -s) if cosine else (s, k)
    h = slope[..., None] * x.h
    # Every term below is >= 0 and a few round-to-nearest operations from its exact value:
    # one relative factor, an absolute term for underflow and a single upward step cover them
    # (one step, not one per operation: fewer operations to trace and compile).
    a = PAD_ULPS * EPS * (1.0 + jnp.abs(x.c) + jnp.maximum(jnp.abs(s), jnp.abs(k)))
    curv = jnp.minimum(1.0, jnp.abs(value) + a + rad)
    taylor_err = iv.round_up_nonneg(
        (jnp.abs(slope) * x.err + a + a * rad + 0.5 * curv * (rad * rad)) * (1.0 + 32.0 * EPS)
        + _rounding(value, h, K) + 16.0 * TINY)
    # on a wide range the Lipschitz form |g(x) - g(c)| <= rad (no coefficients) is narrower,
    # and on a wider one the range [-1, 1]
    flat_err = iv.round_up_nonneg((a + rad) * (1.0 + 8.0 * EPS) + 4.0 * TINY)
    taylor_rad = taylor_err + jnp.sum(jnp.abs(h), axis=-1)
    taylor = taylor_rad <= flat_err
    err = jnp.where(taylor, taylor_err, flat_err)
    whole = ~(jnp.isfinite(err) & (jnp.abs(x.c) + rad <= TRIG_MAX_ARG)) | (
        jnp.where(taylor, taylor_rad, flat_err) >= 1.0)  # the chosen form's radius
    return Affine(jnp.where(whole, 0.0, value), jnp.where((~whole & taylor)[..., None], h, 0.0),
                  jnp.where(whole, 1.0, err))


def _trig_rule(cosine: bool):
    g = iv.cos if cosine else iv.sin

    def rule(x, **_):
        return _trig_taylor(x, cosine) if isinstance(x, Affine) else g(x)

    return rule


AFFINE_RULES["sin"] = _trig_rule(cosine=False)
AFFINE_RULES["cos"] = _trig_rule(cosine=True)
AFFINE_RULES["tanh"] = _mv_rule(iv.tanh, lambda a: iv.sub(Interval(1.0),
                                                          iv.integer_pow(iv.tanh(a), 2)))
AFFINE_RULES["log"] = _mv_rule(iv.log, lambda a: iv.integer_pow(a, -1))
AFFINE_RULES["sqrt"] = _mv_rule(iv.sqrt, lambda a: iv.div(Interval(0.5), iv.sqrt(a)))


@_reg("reduce_sum")
def _reduce_sum(x, *, axes, **_):
    axes = tuple(int(a) for a in axes)
    n = int(np.prod([x.shape[a] for a in axes])) if axes else 1
    c = jnp.sum(x.c, axis=axes)
    h = jnp.sum(x.h, axis=axes)
    sum_abs = jnp.sum(jnp.abs(x.c), axis=axes) + jnp.sum(jnp.abs(x.h), axis=axes + ()).sum(-1)
    err = iv.round_up_nonneg(jnp.sum(x.err, axis=axes) * (1 + (n + 2) * EPS)
                             + (n + 2) * EPS * sum_abs + _rounding(c, h, x.K) + n * 4 * TINY)
    return Affine(c, h, err)


@_reg("convert_element_type")
def _convert(x, *, new_dtype, **params):
    if isinstance(x, Affine) and new_dtype == jnp.float64:
        return x
    return _fallback("convert_element_type", x, new_dtype=new_dtype, **params)


def _structural(name):
    def rule(*args, **params):
        prim = primitives().get(name)
        if prim is None:  # as the interval interpreter: no such primitive, no rule
            raise UnsupportedPrimitiveError(name)
        K = _K_of(args)
        data = [_is_data(a) for a in args]
        affs = [_as_aff(a, K) if d else a for a, d in zip(args, data)]
        cs = [a.c if d else a for a, d in zip(affs, data)]
        es = [a.err if d else a for a, d in zip(affs, data)]
        c_out = _bind(prim, cs, params)
        e_out = _bind(prim, es, params)
        hs = [a.h if d else a for a, d in zip(affs, data)]
        in_axes = [-1 if d else None for d in data]
        h_out = jax.vmap(lambda *hh: _bind(prim, list(hh), params), in_axes=in_axes,
                         out_axes=-1)(*hs)
        if prim.multiple_results:
            return [Affine(c, h, e) for c, h, e in zip(c_out, h_out, e_out)]
        return Affine(c_out, h_out, e_out)

    return rule


for _name in ["broadcast_in_dim", "reshape", "slice", "squeeze", "expand_dims", "transpose",
              "concatenate", "stack", "split", "rev", "copy", "copy_p", "pad", "dynamic_slice",
              "gather"]:
    AFFINE_RULES[_name] = _structural(_name)


@_reg("select_n")
def _select_n(pred, *cases, **params):
    if not (isinstance(pred, Affine) or is_interval(pred)):
        return _structural("select_n")(pred, *cases, **params)
    return _fallback("select_n", pred, *cases, **params)


@_reg("dot_general")
def _dot_general(x, y, *, dimension_numbers, **params):
    (lc, rc), (lb, rb) = dimension_numbers
    K = _K_of([x, y])
    x, y = _as_aff(x, K), _as_aff(y, K)
    xs, ys = x.shape, y.shape
    lfree = [d for d in range(len(xs)) if d not in lc and d not in lb]
    rfree = [d for d in range(len(ys)) if d not in rc and d not in rb]
    nb, nl, nr, nc = len(lb), len(lfree), len(rfree), len(lc)

    def arrange(a: Affine, batch, free, contract, lhs):
        perm = list(batch) + list(free) + list(contract)
        c = jnp.transpose(a.c, perm)
        e = jnp.transpose(a.err, perm)
        h = jnp.transpose(a.h, perm + [len(perm)])
        shape = list(c.shape)
        if lhs:
            new = shape[:nb + nl] + [1] * nr + shape[nb + nl:]
        else:
            new = shape[:nb] + [1] * nl + shape[nb:]
        return Affine(c.reshape(new), h.reshape(new + [K]), e.reshape(new))

    xa = arrange(x, lb, lfree, lc, True)
    ya = arrange(y, rb, rfree, rc, False)
    shape = jnp.broadcast_shapes(xa.shape, ya.shape)
    prod = _mul_aff(_bcast(xa, shape), _bcast(ya, shape))
    if nc == 0:
        return prod
    return _reduce_sum(prod, axes=tuple(range(nb + nl + nr, nb + nl + nr + nc)))


def _fallback(name, *args, **params):
    """No affine rule: evaluate the interval rule on the enclosures (sound, uncorrelated)."""
    rule = INCLUSION_RULES.get(name)
    if rule is None:
        raise UnsupportedPrimitiveError(name)
    K = _K_of(args)
    ivals = [a.to_interval() if isinstance(a, Affine) else a for a in args]
    out = rule(*ivals, **params)
    conv = (lambda o: from_interval(o, K) if is_interval(o) and jnp.issubdtype(
        o.dtype, jnp.floating) else o)
    if isinstance(out, (list, tuple)):
        return [conv(o) for o in out]
    return conv(out)


# ----------------------------------------------------------------------------- interpreter


def _is_abstract(x) -> bool:
    return isinstance(x, Affine) or is_interval(x)


def _no_affine_rule(eqn, invals):
    return _fallback(eqn.primitive.name, *invals, **eqn.params)


def eval_jaxpr_affine(jaxpr, consts, *args):
    """Evaluate an (open) jaxpr with :class:`Affine`, interval or concrete arguments by the
    rules of :data:`AFFINE_RULES` (the interval rule on the enclosures where there is none);
    equations with no affine or interval operand are bound as traced."""
    return eval_jaxpr(jaxpr, consts, args, AFFINE_RULES, otherwise=_no_affine_rule,
                      is_abstract=_is_abstract, concrete=bind_eqn)


def affine_inclusion(fun: Callable, intersect: bool = True, shared: bool = True) -> Callable:
    """Enclosure of ``fun(box)`` for one :class:`Interval` argument (any shape).

    **Returns:** a function ``box -> pytree of Interval``: the affine enclosure (one noise
    symbol per coordinate of ``box``), intersected with the natural one if ``intersect``.
    ``shared``: a value that ``fun`` computes in several places is one form, a non-linear
    one's remainder one symbol of its own (:mod:`etverify.bounds._affine_shared`), so that
    such values cancel (``x^3`` of a plant against a controller's ``x^3``).
    """
    cache: dict = {}

    def wrapped(box: Interval):
        key = (box.shape, str(box.dtype))
        if key not in cache:
            closed, out_shape = jax.make_jaxpr(fun, return_shape=True)(
                jax.ShapeDtypeStruct(box.shape, jnp.float64))
            plan = None
            if shared:
                from etverify.bounds._affine_shared import SharedPlan

                plan = SharedPlan(closed, box.shape)
                plan = plan if plan.symbols else None  # nothing to share: as it is
            cache[key] = (closed, jax.tree_util.tree_structure(out_shape), plan)
        closed, out_tree, plan = cache[key]
        aff_in = from_box(box)
        outs_a = eval_jaxpr_affine(closed.jaxpr, closed.consts, aff_in) if plan is None \
            else plan.evaluate(aff_in)
        res = [a.to_interval() if isinstance(a, Affine) else iv.as_interval(a) for a in outs_a]
        if intersect:
            outs_i = eval_closed_jaxpr_interval(closed, box)
            res = [iv.intersect(a, iv.as_interval(b)) for a, b in zip(res, outs_i)]
        return jax.tree_util.tree_unflatten(out_tree, res)

    return wrapped
