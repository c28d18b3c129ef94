"""Natural inclusion of jax.numpy functions: a jaxpr interpreter over :class:`Interval` values.

``natural_inclusion(fun)`` traces ``fun`` to a jaxpr and evaluates it equation by equation
with one rule per primitive from :data:`INCLUSION_RULES` (keyed by primitive name). Every
rule returns an interval containing the primitive's exact result for all inputs in its
argument intervals, so the composite contains ``fun``'s exact value over the input box (its
*natural* interval extension). Because ``jax.jacfwd(fun)`` and ``jax.jacrev(fun)`` are plain
jax functions, ``natural_inclusion(jax.jacfwd(fun))`` encloses the Jacobian over a box: the
ingredient of the certified ``L(R)`` of eqn:lip_gamma and of ``P1``, ``P2`` in the proof of
Theorem thm:vdot_bound.

Equations whose inputs are all concrete (constants, iota, the basis of ``jacfwd``) are
evaluated normally. Nested ``jit``, ``custom_jvp_call``/``custom_vjp_call`` (their primal
function), ``closed_call``, ``remat`` and ``cond`` are interpreted recursively. A primitive
with no rule raises :class:`UnsupportedPrimitiveError` naming it.

The interpreter is itself jax-traceable: wrap the returned function in ``jax.jit`` /
``jax.vmap`` to evaluate many boxes at once.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.extend import core as jcore

from etverify import interval as iv
from etverify.interval import Interval, as_interval, hi, lo

INCLUSION_RULES: dict[str, Callable] = {}


class UnsupportedPrimitiveError(NotImplementedError):
    """The function uses a primitive with no interval rule; ``primitive`` names it."""

    def __init__(self, primitive: str):
        self.primitive = primitive
        super().__init__(
            f"no interval inclusion rule for jax primitive {primitive!r}; supported: "
            f"{', '.join(sorted(INCLUSION_RULES))}. Rewrite the function with supported "
            f"operations or register a rule in etverify.inclusion.INCLUSION_RULES."
        )


def register(*names: str):
    """Decorator: ``@register('add')`` makes the function the inclusion rule of ``add``."""

    def deco(rule):
        for name in names:
            INCLUSION_RULES[name] = rule
        return rule

    return deco


def is_interval(x) -> bool:
    return isinstance(x, Interval)


# --------------------------------------------------------------------------- interpreter


def _bind(prim, invals, params):
    """``prim.bind`` with the parameters of a jaxpr equation (both jax calling conventions)."""
    got = prim.get_bind_params(params)
    if isinstance(got, tuple) and len(got) == 2 and isinstance(got[1], dict):
        subfuns, bind_params = got
        return prim.bind(*subfuns, *invals, **bind_params)
    return prim.bind(*invals, **got)


def eval_jaxpr_interval(jaxpr, consts, *args):
    """Evaluate an (open) jaxpr with interval or concrete arguments; returns the outputs."""
    env: dict = {}

    def read(v):
        if isinstance(v, jcore.Literal):
            return v.val
        return env[v]

    def write(v, val):
        env[v] = val

    for v, c in zip(jaxpr.constvars, consts):
        write(v, c)
    for v, a in zip(jaxpr.invars, args):
        write(v, a)
    for eqn in jaxpr.eqns:
        invals = [read(v) for v in eqn.invars]
        name = eqn.primitive.name
        if not any(is_interval(x) for x in invals) and name not in _ALWAYS_INTERPRET:
            outvals = _bind(eqn.primitive, invals, eqn.params)
        else:
            rule = INCLUSION_RULES.get(name)
            if rule is None:
                raise UnsupportedPrimitiveError(name)
            outvals = rule(*invals, **eqn.params)
        if eqn.primitive.multiple_results:
            for v, val in zip(eqn.outvars, outvals):
                write(v, val)
        else:
            write(eqn.outvars[0], outvals)
    return [read(v) for v in jaxpr.outvars]


def eval_closed_jaxpr_interval(closed, *args):
    return eval_jaxpr_interval(closed.jaxpr, closed.consts, *args)


# Higher-order primitives are always interpreted (their bodies may hold random draws etc.
# only in principle; interpreting keeps the path uniform and cheap to reason about).
_ALWAYS_INTERPRET: frozenset = frozenset()


def _shape_struct(x):
    if is_interval(x):
        return jax.ShapeDtypeStruct(jnp.shape(x.lower), jnp.asarray(x.lower).dtype)
    arr = jnp.asarray(x)
    return jax.ShapeDtypeStruct(arr.shape, arr.dtype)


def natural_inclusion(fun: Callable) -> Callable:
    """The natural interval extension of ``fun``.

    **Arguments:** ``fun``: a function of arrays (pytrees allowed) written in ``jax.numpy``.

    **Returns:** a function with the same arguments, where any array may be replaced by an
    :class:`Interval`; it returns ``fun``'s output pytree with every array an
    :class:`Interval` containing the exact values of ``fun`` for all arguments in the boxes.
    """
    cache: dict = {}

    def wrapped(*args):
        leaves, treedef = jax.tree_util.tree_flatten(args, is_leaf=is_interval)
        structs = [_shape_struct(x) for x in leaves]
        key = (treedef, tuple((s.shape, str(s.dtype)) for s in structs))
        if key not in cache:
            shaped = jax.tree_util.tree_unflatten(treedef, structs)
            closed, out_shape = jax.make_jaxpr(fun, return_shape=True)(*shaped)
            cache[key] = (closed, jax.tree_util.tree_structure(out_shape))
        closed, out_tree = cache[key]
        outs = eval_closed_jaxpr_interval(closed, *leaves)
        outs = [as_interval(o) for o in outs]
        return jax.tree_util.tree_unflatten(out_tree, outs)

    wrapped.__name__ = f"natural_inclusion({getattr(fun, '__name__', 'fun')})"
    wrapped.__doc__ = f"Natural interval extension of {getattr(fun, '__name__', 'fun')}."
    return wrapped


# ------------------------------------------------------------------------------- helpers


def _lohi(args):
    return [lo(a) for a in args], [hi(a) for a in args]


def _structural(prim_name: str):
    """Rule for a primitive that only moves, copies or selects values (no arithmetic).

    Such a primitive maps the lower ends to the lower ends and the upper ends to the upper
    ends, so it is applied to each separately (constants count as point intervals).
    """

    def rule(*args, **params):
        prim = _PRIMS[prim_name]
        los, his = _lohi(args)
        out_lo = _bind(prim, los, params)
        out_hi = _bind(prim, his, params)
        if prim.multiple_results:
            return [Interval._raw(a, b) for a, b in zip(out_lo, out_hi)]
        return Interval._raw(out_lo, out_hi)

    return rule


def _find_primitives() -> dict:
    """Map primitive names to primitive objects, found by tracing small functions."""
    found: dict = {}

    def collect(jaxpr):
        for eqn in jaxpr.eqns:
            found.setdefault(eqn.primitive.name, eqn.primitive)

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


_PRIMS = _find_primitives()

for _name in [
    "broadcast_in_dim", "reshape", "slice", "squeeze", "expand_dims", "transpose",
    "concatenate", "stack", "split", "rev", "copy", "copy_p", "dynamic_slice",
    "dynamic_update_slice", "gather", "reduce_max", "reduce_min", "pad",
    "optimization_barrier", "unstack",
]:
    if _name in _PRIMS:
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
    return iv._monotone_increasing(jnp.cbrt, as_interval(x))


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
    return iv.exp(iv.mul(x, Interval(math.log(2.0))))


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


@register("jit", "pjit")
def _jit(*args, jaxpr, **params):
    return eval_closed_jaxpr_interval(jaxpr, *args)


@register("closed_call", "core_call")
def _closed_call(*args, call_jaxpr, **params):
    if hasattr(call_jaxpr, "consts"):
        return eval_closed_jaxpr_interval(call_jaxpr, *args)
    return eval_jaxpr_interval(call_jaxpr, (), *args)


@register("custom_jvp_call")
def _custom_jvp_call(*args, call_jaxpr, num_consts=0, **params):
    """The primal function of a ``jax.custom_jvp`` (e.g. ``jax.nn.relu``, ``softplus``)."""
    return eval_closed_jaxpr_interval(call_jaxpr, *args)


@register("custom_vjp_call", "custom_vjp_call_jaxpr")
def _custom_vjp_call(*args, **params):
    closed = params.get("call_jaxpr", params.get("fun_jaxpr"))
    return eval_closed_jaxpr_interval(closed, *args)


@register("remat", "checkpoint")
def _remat(*args, jaxpr, **params):
    return eval_jaxpr_interval(jaxpr, (), *args)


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
