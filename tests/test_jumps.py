"""Jacobian bounds need continuity: where a design may jump (etverify/bounds/_jumps.py).

A controller with ``jnp.sign(xt1)`` has Jacobian 0 wherever it exists, so a Jacobian sup
"certified" the spring's claimed ``L`` for it (VERIFIED), and ``P1``, ``P2`` and Theorem 1's
``T``, although ``gamma`` changes by 0.5 across ``xt1 = 0`` for any ``|e|``: no finite ``L``
holds. The static test names the equation; the bisection finds the jump and a pair that
breaks the claim (checked here on the controller itself, with numpy).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import etverify  # noqa: F401
from etverify.bounds._constants import closed_loop_jumps, jacobian_norm_bound
from etverify.bounds._jumps import jump_sites
from etverify.bounds._lipschitz import lipschitz_jumps
from etverify.bounds._lipschitz_verdict import lipschitz_claim_verdict
from etverify.problem import BUILTIN, load_problem
from etverify.problem.spring import SPRING


@jax.custom_vjp
def _sign_with_vjp(x):
    return jnp.sign(x) * (1.0 + x * x)


_sign_with_vjp.defvjp(lambda x: (_sign_with_vjp(x), x), lambda x, g: (g,))

STEPS = {
    "inside custom_vjp": _sign_with_vjp,
    "inside checkpoint": jax.checkpoint(lambda x: jnp.ceil(x)),
    "sign": jnp.sign,
    "floor": jnp.floor,
    "round": jnp.round,
    "mod": lambda x: jnp.mod(x, 2.0),
    "where": lambda x: jnp.where(x > 0, 1.0, -1.0),
    "relu by where": lambda x: jnp.where(x > 0, x, 0.0),  # continuous, not decided: a site
    "bool to float": lambda x: (x > 0.5).astype(jnp.float64),
    "int cast": lambda x: x.astype(jnp.int64).astype(jnp.float64),
    "cond": lambda x: jax.lax.cond(x > 0, lambda: x, lambda: 2 * x),
    "while": lambda x: jax.lax.while_loop(lambda c: c < x, lambda c: c + 1.0, 0.0),
}
CONTINUOUS = {
    "abs": jnp.abs,
    "maximum": lambda x: jnp.maximum(x, 0.0),
    "clip": lambda x: jnp.clip(x, -1.0, 1.0),
    "relu": jax.nn.relu,
    "softplus": jax.nn.softplus,  # logaddexp's NaN guard (x != x) cannot switch
    "tanh": jnp.tanh,
    "arctan2": lambda x: jnp.arctan2(x, 1.0),
    "fori_loop": lambda x: jax.lax.fori_loop(0, 3, lambda i, c: c * x, 1.0),
    "scan": lambda x: jax.lax.scan(lambda c, _: (0.5 * c + x, None), 0.0, None, length=3)[0],
    "where on a constant": lambda x: x * jnp.where(jnp.float64(1.0) > 0, 2.0, 3.0),
    "comparison with inf": lambda x: jnp.where(x < jnp.inf, x, 0.0),
}


@pytest.mark.parametrize("name", sorted(STEPS))
def test_step_primitives_are_sites(name):
    sites = jump_sites(lambda x: 1.0 + STEPS[name](x), (jnp.float64(0.3),), 0)
    assert sites, name
    assert "test_jumps.py" in sites[0]  # the user's line, not jax's


@pytest.mark.parametrize("name", sorted(CONTINUOUS))
def test_continuous_primitives_are_not_sites(name):
    assert jump_sites(CONTINUOUS[name], (jnp.float64(0.3),), 0) == ()


def test_only_the_argument_that_moves_counts():
    def f(a, b):
        return a * jnp.sign(b)

    assert jump_sites(f, (jnp.float64(1.0), jnp.float64(1.0)), 0) == ()
    assert jump_sites(f, (jnp.float64(1.0), jnp.float64(1.0)), 1)


@pytest.mark.parametrize("name", sorted(BUILTIN))
def test_builtin_designs_have_no_sites(name):
    problem = load_problem(name)
    assert lipschitz_jumps(problem) == ()
    for ref in problem.references.values():
        assert closed_loop_jumps(problem, ref) == ()


def _sign_spring():
    base = SPRING.controller

    def controller(xi):
        return base(xi) + 0.5 * jnp.sign(xi[0])

    return dataclasses.replace(SPRING, name="spring_sign", controller=controller)


def test_a_jump_in_the_controller_falsifies_the_claim():
    """Before: VERIFIED (sampled and certified L1 = 108 at R = 4.43, the jump unseen)."""
    p = _sign_spring()
    ref = p.reference("case1")
    R = 0.01
    v = lipschitz_claim_verdict(p, ref, R, R, budget_s=30)
    assert v.status == "FALSIFIED"
    ce = v.evidence["counterexample"]
    assert ce["component"] == 0  # across xt1 = 0
    xi, xi2 = np.asarray(ce["xi"]), np.asarray(ce["xi_e"])
    assert np.sign(xi[0]) != np.sign(xi2[0])
    # independently of the tool: gamma changes by ~0.5 (B = e2, so that is the lhs) over
    # a step that the claim prices at rhs = L^T |e|
    g = float(SPRING.controller(jnp.asarray(xi2))[0] + 0.5 * np.sign(xi2[0])
              - SPRING.controller(jnp.asarray(xi))[0] - 0.5 * np.sign(xi[0]))
    L = np.asarray(p.lipschitz(jnp.float64(R)))
    assert abs(g) > 0.49 and abs(g) > 10 * float(L @ np.abs(xi2 - xi))


def _relu_claim(R):
    return SPRING.lipschitz(R) + jnp.asarray([0.3, 0, 0, 0, 0]) * (1 + 1e-9)


def test_a_continuous_where_is_not_certified_but_not_falsified():
    """``jnp.where(xt1 > 0, 0.3 xt1, 0)`` is continuous (its claim raised by 0.3): UNKNOWN,
    the reason naming the line, and no pair (the search must not call a slope a jump)."""
    base = SPRING.controller

    def by_where(xi):
        return base(xi) + jnp.where(xi[0] > 0, 0.3 * xi[0], 0.0)

    w = dataclasses.replace(SPRING, name="spring_where", controller=by_where,
                            lipschitz=_relu_claim)
    v = lipschitz_claim_verdict(w, SPRING.reference("case1"), 0.01, 0.01, budget_s=30)
    assert v.status == "UNKNOWN" and "counterexample" not in v.evidence
    reasons = {u["reason"] for u in v.evidence["undecided"]}
    assert len(reasons) == 1 and "test_jumps.py" in reasons.pop()


@pytest.mark.slow
def test_the_same_term_with_maximum_is_verified():
    base = SPRING.controller

    def by_max(xi):
        return base(xi) + 0.3 * jnp.maximum(xi[0], 0.0)

    m = dataclasses.replace(SPRING, name="spring_max", controller=by_max, lipschitz=_relu_claim)
    assert lipschitz_claim_verdict(m, SPRING.reference("case1"), 0.01, 0.01,
                                   budget_s=30).status == "VERIFIED"


def test_p1_p2_are_infinite_where_the_loop_may_jump():
    p = _sign_spring()
    ref = p.reference("case1")
    assert closed_loop_jumps(p, ref)
    for block in ("xt", "w"):
        b = jacobian_norm_bound(p, ref, 1.0, block)
        assert b.value == math.inf


@pytest.mark.slow
def test_an_unbounded_derivative_is_named_as_the_reason():
    """``0.5 ||xt||`` is continuous (its claim raised by 0.5) but its derivative is unbounded
    on every box around ``xt = 0``: UNKNOWN, saying so (it said "undecided within the
    budget" only)."""
    base, lip = SPRING.controller, SPRING.lipschitz

    def controller(xi):
        return base(xi) + 0.5 * jnp.sqrt(xi[0] ** 2 + xi[1] ** 2)

    def claim(R):
        return lip(R) + jnp.asarray([0.5, 0.5, 0, 0, 0])

    p = dataclasses.replace(SPRING, name="spring_norm", controller=controller, lipschitz=claim)
    v = lipschitz_claim_verdict(p, p.reference("case1"), 0.01, 0.01, budget_s=3)
    assert v.status == "UNKNOWN"
    assert any("unbounded near a point" in u["reason"] for u in v.evidence["undecided"])
