"""The jaxpr core of the bounds code: the sub-jaxprs of an equation, and the interpreters and
analyses on it giving the same results through nested calls as without."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax._src import core as jax_core

import etverify  # noqa: F401  (float64)
from etverify.bounds import Interval, affine_inclusion, natural_inclusion, sub_jaxprs
from etverify.bounds._jaxpr import bind, call_body
from etverify.bounds._lipschitz import _depends_on
from etverify.bounds._tight_jvp import tight_jvp


def _names(jaxpr) -> set:
    """The primitives of ``jaxpr`` and of its sub-jaxprs."""
    names = set()
    for eqn in jaxpr.eqns:
        names |= {eqn.primitive.name}.union(*(_names(j) for j, _ in sub_jaxprs(eqn)))
    return names


def test_sub_jaxprs_finds_the_bodies_of_calls_custom_jvp_and_cond():
    closed_body = jax.make_jaxpr(lambda a: jnp.exp(a))(1.0)

    def f(x):
        y = jax.jit(lambda a: jnp.sin(a) * a)(x)
        y = jax.nn.relu(y)  # a custom_jvp
        y = lax.cond(x > 0, lambda a: jnp.cos(a), lambda a: -a, y)
        y = jax.checkpoint(lambda a: jnp.tanh(a))(y)
        (y,) = bind(jax_core.closed_call_p, [y], {"call_jaxpr": closed_body})
        return y

    eqns = {eqn.primitive.name: eqn for eqn in jax.make_jaxpr(f)(0.5).jaxpr.eqns}
    jit = "jit" if "jit" in eqns else "pjit"  # the name of jax's versions
    remat = "remat2" if "remat2" in eqns else "remat"
    expected = {jit: {"sin"}, "custom_jvp_call": {"max"}, remat: {"tanh"},
                "closed_call": {"exp"}}
    for name, inner in expected.items():
        (body, _), = sub_jaxprs(eqns[name])
        assert inner <= _names(body), name
        assert call_body(eqns[name])[0] is body, name
    branches = [_names(j) for j, _ in sub_jaxprs(eqns["cond"])]
    assert len(branches) == 2 and {"cos"} in [b & {"cos"} for b in branches]
    assert call_body(eqns["cond"]) is None  # a cond is no call: its index picks a branch


def _g(x):
    return jnp.tanh(x[0]) * jnp.sin(x[1]) + x[0] ** 2 - jax.nn.relu(x[1])


def _nested(fn):
    """``fn`` inside a jit inside a rematerialised block inside a jit."""
    return jax.jit(lambda x: jax.checkpoint(jax.jit(fn))(x) + 0.0)


def test_each_interpreter_gives_the_same_value_through_nested_calls():
    box = Interval(jnp.array([-0.3, 0.2]), jnp.array([0.4, 0.9]))
    for inclusion in (natural_inclusion, affine_inclusion):
        flat, nested = inclusion(_g)(box), inclusion(_nested(_g))(box)
        np.testing.assert_array_equal(flat.lower, nested.lower)
        np.testing.assert_array_equal(flat.upper, nested.upper)
    x = jnp.array([0.7, -0.2])
    flat = jax.jacfwd(tight_jvp(_g))(x)
    nested = jax.jacfwd(tight_jvp(_nested(_g)))(x)
    np.testing.assert_array_equal(flat, nested)
    # the nested calls are inlined, tanh replaced by its custom_jvp (and relu's kept)
    names = [eqn.primitive.name for eqn in jax.make_jaxpr(tight_jvp(_nested(_g)))(x).jaxpr.eqns]
    assert not {"jit", "pjit", "remat2", "tanh"} & set(names)
    assert names.count("custom_jvp_call") == 2


def test_dependence_follows_a_call_body():
    def f(x, y):
        return jax.jit(lambda a, b: (a * 2.0, b))(x, y)[0]

    assert _depends_on(f, (1.0, 1.0), 0)
    assert not _depends_on(f, (1.0, 1.0), 1)
