"""The jaxpr core of the bounds code: the sub-jaxprs of an equation and one evaluator.

:func:`sub_jaxprs` finds the jaxprs an equation holds in its parameters (``pjit``'s ``jaxpr``,
``cond``'s ``branches``, ``custom_jvp_call``'s ``call_jaxpr``, ``remat``'s open ``jaxpr``, a
loop's body ...), as jax's own ``jaxprs_in_params`` does, with their constants.
:func:`call_body` is the one body of a *call-like* equation (:data:`CALL_PRIMITIVES`: it
evaluates its body on its operands, nothing else). :func:`eval_jaxpr` walks a jaxpr with a
rule table per primitive and recurses into call-like equations; the interval, affine and
tight-derivative interpreters are rule tables on it, and the jump, dependence and primitive
analyses walk sub-jaxprs through :func:`sub_jaxprs`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

from jax.extend import core as jcore

# Primitives that evaluate one sub-jaxpr on their operands (a nested jit, a named call, a
# custom derivative's primal function, a rematerialised block).
CALL_PRIMITIVES: frozenset = frozenset({
    "jit", "pjit", "closed_call", "core_call", "custom_jvp_call", "custom_vjp_call",
    "custom_vjp_call_jaxpr", "remat", "remat2", "checkpoint"})
# The call-like primitives that carry a custom derivative rule along with their body.
CUSTOM_DERIVATIVE_CALLS: frozenset = frozenset({
    "custom_jvp_call", "custom_vjp_call", "custom_vjp_call_jaxpr"})


def sub_jaxprs(eqn) -> list[tuple]:
    """The jaxprs in ``eqn.params`` (a parameter's value, or a tuple or list of them), in
    parameter order, each as ``(jaxpr, consts)``: an open ``Jaxpr`` and the constants of its
    ``constvars`` (a ``ClosedJaxpr``'s, ``()`` for an open one). Not recursive."""
    found = []
    for value in eqn.params.values():
        for v in value if isinstance(value, (tuple, list)) else (value,):
            if isinstance(v, jcore.ClosedJaxpr):
                found.append((v.jaxpr, v.consts))
            elif isinstance(v, jcore.Jaxpr):
                found.append((v, ()))
    return found


def call_body(eqn):
    """``(jaxpr, consts)`` of a call-like equation (:data:`CALL_PRIMITIVES`) whose one
    sub-jaxpr takes the equation's operands; ``None`` for any other equation."""
    if eqn.primitive.name not in CALL_PRIMITIVES:
        return None
    subs = sub_jaxprs(eqn)
    if len(subs) != 1 or len(subs[0][0].invars) != len(eqn.invars):
        return None
    return subs[0]


def bind(prim, invals, params):
    """``prim.bind`` with the parameters of a jaxpr equation (both jax calling conventions)."""
    got = prim.get_bind_params(params)
    if isinstance(got, tuple) and len(got) == 2 and isinstance(got[1], dict):
        subfuns, bind_params = got
        return prim.bind(*subfuns, *invals, **bind_params)
    return prim.bind(*invals, **got)


def bind_eqn(eqn, invals):
    """The equation's own primitive bound on ``invals``."""
    return bind(eqn.primitive, invals, eqn.params)


def eval_jaxpr(jaxpr, consts, args, rules: Mapping[str, Callable], *,
               otherwise: Callable = bind_eqn, is_abstract: Callable | None = None,
               concrete: Callable = bind_eqn, calls: frozenset = CALL_PRIMITIVES) -> list:
    """Evaluate the open ``jaxpr`` on ``args`` (its ``constvars`` bound to ``consts``); returns
    the values of its outvars.

    Per equation, on the values of its operands: with ``is_abstract`` given and no operand
    abstract, ``concrete(eqn, invals)``; else the rule ``rules[name](*invals, **eqn.params)``;
    else, for a call-like primitive in ``calls``, its body (:func:`call_body`) evaluated the
    same way; else ``otherwise(eqn, invals)``. A rule returns a list for a primitive with
    multiple results, one value otherwise.
    """
    env: dict = {}

    def read(v):
        return v.val if isinstance(v, jcore.Literal) else env[v]

    for v, c in zip(jaxpr.constvars, consts):
        env[v] = c
    for v, a in zip(jaxpr.invars, args):
        env[v] = a
    for eqn in jaxpr.eqns:
        invals = [read(v) for v in eqn.invars]
        name = eqn.primitive.name
        if is_abstract is not None and not any(is_abstract(x) for x in invals):
            outvals = concrete(eqn, invals)
        elif name in rules:
            outvals = rules[name](*invals, **eqn.params)
        elif name in calls and (body := call_body(eqn)) is not None:
            outvals = eval_jaxpr(body[0], body[1], invals, rules, otherwise=otherwise,
                                 is_abstract=is_abstract, concrete=concrete, calls=calls)
        else:
            outvals = otherwise(eqn, invals)
        if eqn.primitive.multiple_results:
            for v, val in zip(eqn.outvars, outvals):
                env[v] = val
        else:
            env[eqn.outvars[0]] = outvals
    return [read(v) for v in jaxpr.outvars]
