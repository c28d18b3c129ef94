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
evaluated normally, at trace time (folded, not staged into an enclosing ``jit``). The walk is
:func:`etverify.bounds._jaxpr.eval_jaxpr`'s, which interprets nested ``jit``,
``custom_jvp_call``/``custom_vjp_call`` (their primal function), ``closed_call`` and ``remat``
recursively; ``cond`` has its rule here. A primitive with no rule raises
:class:`UnsupportedPrimitiveError` naming it.

The interpreter is itself jax-traceable: wrap the returned function in ``jax.jit`` /
``jax.vmap`` to evaluate many boxes at once.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from etverify.bounds._interval_ops import Interval, as_interval
from etverify.bounds._jaxpr import CALL_PRIMITIVES, bind_eqn, eval_jaxpr
from etverify.errors import InputError

INCLUSION_RULES: dict[str, Callable] = {}


class UnsupportedPrimitiveError(NotImplementedError):
    """The function uses a primitive with no interval rule; ``primitive`` names it."""

    def __init__(self, primitive: str):
        self.primitive = primitive
        supported = sorted({*INCLUSION_RULES, *CALL_PRIMITIVES})  # calls: interpreted
        super().__init__(
            f"no interval inclusion rule for jax primitive {primitive!r}; supported: "
            f"{', '.join(supported)}. Rewrite the function with supported "
            f"operations or register a rule in etverify.bounds.INCLUSION_RULES."
        )


# What the bound code raises on a problem it cannot bound: reported as UNKNOWN with the reason
# by its callers (the sweep's bound stage, certify's premises), never faked or hidden; any
# other exception is a bug and propagates.
EXPECTED_FAILURES = (UnsupportedPrimitiveError, InputError)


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


def _fold(eqn, invals):
    """An equation with no interval operand: bound as traced, or evaluated now when its operands
    are concrete."""
    if eqn.effects or any(isinstance(x, jax.core.Tracer) for x in invals):
        return bind_eqn(eqn, invals)
    # constants (iota, the basis of jacfwd, ops on literals) are folded now, not staged into an
    # outer trace: the traced kernel is smaller, and the interval rules see concrete point
    # operands (no run-time subnormal test for them)
    with jax.ensure_compile_time_eval():
        return bind_eqn(eqn, invals)


def _unsupported(eqn, invals):
    raise UnsupportedPrimitiveError(eqn.primitive.name)


def eval_jaxpr_interval(jaxpr, consts, *args):
    """Evaluate an (open) jaxpr with interval or concrete arguments; returns the outputs."""
    return eval_jaxpr(jaxpr, consts, args, INCLUSION_RULES, otherwise=_unsupported,
                      is_abstract=is_interval, concrete=_fold)


def eval_closed_jaxpr_interval(closed, *args):
    return eval_jaxpr_interval(closed.jaxpr, closed.consts, *args)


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
