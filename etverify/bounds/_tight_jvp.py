"""Functions re-traced with derivatives that interval arithmetic encloses tightly.

JAX differentiates ``tanh`` as ``(g + g t) (1 - t)`` and ``logistic`` as ``g t (1 - t)``
(``t`` the primal output): products of two intervals in the same ``t``, which enclosures cannot
see are one variable. Over a box where ``t`` spans ``[-w, w]`` the enclosure of ``tanh'`` is
``[.., 1 + 2w + w^2]``, so a supremum attained at ``tanh' = 1`` (``|k3| + c`` of a controller
cancelling ``c tanh(x3)``) is never certified within rounding, however fine the boxes. The same
derivatives written as ``g (1 - t^2)`` and ``g (1/4 - (t - 1/2)^2)`` are the same real
functions, and the square's enclosure is exact: ``[0, w^2]``, so ``tanh' <= 1`` on every box.

:func:`tight_jvp` re-evaluates a function's jaxpr with those two primitives replaced by
``custom_jvp`` versions carrying the rewritten derivative (recursively through nested ``jit``
and other calls, not into a custom derivative's); every other equation is bound as traced.
Values agree with the original to rounding.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from etverify.bounds._jaxpr import (
    CALL_PRIMITIVES,
    CUSTOM_DERIVATIVE_CALLS,
    bind_eqn,
    eval_jaxpr,
)


@jax.custom_jvp
def _tanh(x):
    return jnp.tanh(x)


@_tanh.defjvp
def _tanh_jvp(primals, tangents):
    (x,), (g,) = primals, tangents
    t = jnp.tanh(x)
    return t, g * (1.0 - jnp.square(t))


@jax.custom_jvp
def _logistic(x):
    return jax.nn.sigmoid(x)


@_logistic.defjvp
def _logistic_jvp(primals, tangents):
    (x,), (g,) = primals, tangents
    t = jax.nn.sigmoid(x)
    return t, g * (0.25 - jnp.square(t - 0.5))


def _substitute(fn, prim):
    """The rule replacing ``prim`` by ``fn``, except where it carries an ``accuracy``."""

    def rule(x, **params):
        return prim.bind(x, **params) if params.get("accuracy") else fn(x)

    return rule


_RULES = {"tanh": _substitute(_tanh, lax.tanh_p),
          "logistic": _substitute(_logistic, lax.logistic_p)}
# Nested calls are re-evaluated with the rules; a custom derivative's call is bound as it is
# (its own derivative rule applies to its body).
_CALLS = CALL_PRIMITIVES - CUSTOM_DERIVATIVE_CALLS


def _eval(jaxpr, consts, *args):
    return eval_jaxpr(jaxpr, consts, args, _RULES, otherwise=bind_eqn, calls=_CALLS)


def tight_jvp(fn):
    """``fn`` with ``tanh`` and ``logistic`` differentiated in the square form (module
    docstring); same values, same signature (array arguments, one array result)."""

    def wrapped(*args):
        closed = jax.make_jaxpr(fn)(*args)
        out = _eval(closed.jaxpr, closed.consts, *args)
        return out[0]

    return wrapped
