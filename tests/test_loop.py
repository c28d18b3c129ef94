"""The closed loop of etverify/loop against hand computations for the spring (section sec:sim).

With ``x = xt + xd``, ``f(x, u) = [x2; -x2 - x1^3 + u]``, ``f_r(xd, v) = [xd2; v]`` and
``gamma(xi) = k1 xt1 + k2 xt2 + v + x1^3 + xd2``, the continuous closed loop is
``G(xi) = [xt2; k1 xt1 + (k2 - 1) xt2] = A~ xt`` whatever ``xd`` and ``v`` (eqn:xt_uc). The
static rule's value is ``L^T |e| - sigma a s / (2 ||P B||)`` at ``s = max(||xt||, r)``
(eqn:trig_con with the quadratic data), ``P`` from scipy's Lyapunov solver.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.linalg import solve_continuous_lyapunov

import etverify
from etverify.engine import EngineConfig
from etverify.loop import L_POLICIES, ClosedLoop, Layout, StaticTrigger, event_L, next_L
from etverify.problem.spring import make_spring

K1, K2 = -20.0, -20.0
SPRING = make_spring(K=(K1, K2))
CASE1 = SPRING.reference("case1")
A_T = np.array([[0.0, 1.0], [K1, K2 - 1.0]])
P = solve_continuous_lyapunov(A_T.T, -np.eye(2))
PB = float(np.linalg.norm(P @ np.array([0.0, 1.0])))
SIGMA, R = SPRING.sigma, SPRING.r
RNG = np.random.default_rng(7)


def test_layout_split_join():
    lay = Layout(2, 1)
    assert lay.dim == 5
    xi = jnp.arange(5.0)
    xt, xd, v = lay.split(xi)
    assert xt.tolist() == [0.0, 1.0] and xd.tolist() == [2.0, 3.0] and v.tolist() == [4.0]
    assert lay.join(xt, xd, v).tolist() == xi.tolist()
    with_eta = Layout(2, 1, extra=1)
    y = jnp.arange(7.0)  # [x; xd; w (2); eta]
    a, xd, w = with_eta.split_state(y)
    assert a.tolist() == [0.0, 1.0] and xd.tolist() == [2.0, 3.0] and w.tolist() == [4.0, 5.0]
    assert with_eta.trigger_state(y).tolist() == [6.0]
    assert with_eta.join_state(a, xd, w, jnp.array([6.0])).tolist() == y.tolist()
    assert Layout(2, 1).trigger_state(y).shape == (0,)


@pytest.mark.parametrize("seed", range(4))
def test_error_dynamics_closed_form(seed):
    xi = np.random.default_rng(seed).uniform(-3, 3, 5)
    G = np.asarray(ClosedLoop(SPRING, CASE1).G(jnp.asarray(xi)))
    expected = A_T @ xi[:2]
    # x1^3 cancels in floating point only up to rounding of terms of size |x1|^3 <= 216
    np.testing.assert_allclose(G, expected, rtol=0, atol=1e-12 * 216)


def test_held_flows_by_hand():
    loop = ClosedLoop(SPRING, CASE1)
    x, xd, w = np.array([1.5, -0.5]), np.array([0.3, 0.8]), np.array([0.6, -0.8])
    u = np.array([2.25])
    v = w[0]  # case1: v = w1
    x_dot = [x[1], -x[1] - x[0] ** 3 + u[0]]
    xd_dot = [xd[1], v]
    w_dot = [w[1], -w[0]]
    y = jnp.asarray(np.concatenate([x, xd, w]))
    np.testing.assert_allclose(loop.flow_y(y, jnp.asarray(u), 0.0),
                               np.concatenate([x_dot, xd_dot, w_dot]), rtol=1e-15)
    z = jnp.asarray(np.concatenate([x - xd, xd, w]))
    np.testing.assert_allclose(loop.flow_z(z, jnp.asarray(u), 0.0),
                               np.concatenate([np.subtract(x_dot, xd_dot), xd_dot, w_dot]),
                               rtol=1e-15, atol=1e-15)
    # xi' = [xt'; xd'; v'] with v' = w1' = w2
    np.testing.assert_allclose(loop.xi_rate_z(z, jnp.asarray(u), 0.0),
                               np.concatenate([np.subtract(x_dot, xd_dot), xd_dot, [w[1]]]),
                               rtol=1e-15, atol=1e-15)
    xi = np.concatenate([x - xd, xd, [v]])
    np.testing.assert_allclose(loop.xi_y(y, 0.0), xi, rtol=1e-15)
    np.testing.assert_allclose(loop.xi_z(z, 0.0), xi, rtol=1e-15)
    gamma = K1 * xi[0] + K2 * xi[1] + v + x[0] ** 3 + xd[1]
    np.testing.assert_allclose(loop.control_z(z, 0.0), [gamma], rtol=1e-14)
    assert loop.initial_y(x, xd, w).tolist() == y.tolist()


# ||xt|| above r; inside the ball above the floor r/2 (the threshold at ||xt||, so that h1 has
# no kink at the sphere); below the floor (evaluated at r/2)
@pytest.mark.parametrize("s_scale", [3.0, 0.7, 0.2])
def test_static_trigger_value(s_scale):
    loop = ClosedLoop(SPRING, CASE1)
    xt = np.array([0.6, 0.8]) * R * s_scale
    xi = np.concatenate([xt, [0.4, -0.1, 0.5]])
    xi_hold = xi + RNG.uniform(-1e-3, 1e-3, 5)
    L = RNG.uniform(0.5, 30.0, 5)
    s = float(np.linalg.norm(xt))
    expected = np.dot(L, np.abs(xi_hold - xi)) - SIGMA * max(s, R / 2) / (2.0 * PB)  # a = 1
    h1, h2, s_got = loop.event_parts(jnp.asarray(xi), True, jnp.asarray(xi_hold),
                                     jnp.asarray(L), jnp.zeros(0), 1e30)
    np.testing.assert_allclose(float(h1), expected, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(float(h2), s - R, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(float(s_got), s, rtol=1e-15)
    before, _, _ = loop.event_parts(jnp.asarray(xi), False, jnp.asarray(xi_hold),
                                    jnp.asarray(L), jnp.zeros(0), 1e30)
    assert float(before) == 1e30  # no control held before t_0
    trig = StaticTrigger(SPRING)
    assert trig.state_dim == 0 and trig.period is None and not trig.sampled


def test_L_policies():
    L_prev = jnp.array([4.0, 1.0, 3.0])
    L_here = jnp.array([2.0, 5.0, 3.0])
    assert next_L("adaptive", L_prev, L_here).tolist() == [2.0, 1.0, 3.0]  # Remark rem:Li
    assert next_L("constant", L_prev, L_here).tolist() == [4.0, 1.0, 3.0]
    for policy in L_POLICIES:  # L_0 = L(||xt(t_0)||) at the first event under both
        assert event_L(policy, False, L_prev, L_here).tolist() == L_here.tolist()
    with pytest.raises(ValueError):
        next_L("sometimes", L_prev, L_here)
    with pytest.raises(etverify.InputError):
        EngineConfig(L_policy="sometimes").validated()


def test_L_policies_defined_once():
    import etverify.certify as certify
    import etverify.engine as engine
    import etverify.sweep as sweep

    assert engine.L_POLICIES is L_POLICIES
    assert certify.L_POLICIES is L_POLICIES
    assert sweep.L_POLICIES is L_POLICIES


class _EtaRule:
    """A rule with one state (the shape of the next issue's dynamic rule), to exercise the
    seam: ``eta' = -lam eta + g``, ``g = sigma alpha3(s) - beta(s) L^T |e|``, value
    ``-(eta + theta g)``."""

    state_dim = 1
    period = None
    lam, theta = 2.0, 0.5

    def g(self, s, e, L):
        lyap = SPRING.lyapunov
        return SPRING.sigma * lyap.alpha3(s) - lyap.beta(s) * jnp.sum(L * jnp.abs(e))

    def initial_state(self):
        return jnp.array([0.25])

    def state_rate(self, s, e, L, eta):
        return -self.lam * eta + self.g(s, e, L)

    def value(self, s, e, L, eta):
        return -(eta[0] + self.theta * self.g(s, e, L))

    def at_event(self, eta):
        return eta


def test_trigger_seam_appends_state():
    loop = ClosedLoop(SPRING, CASE1, _EtaRule())
    static = ClosedLoop(SPRING, CASE1)
    x, xd, w = np.array([1.5, -0.5]), np.array([0.3, 0.8]), np.array([0.6, -0.8])
    y = loop.initial_y(x, xd, w)
    assert y.tolist() == np.concatenate([x, xd, w, [0.25]]).tolist()
    xi_hold = jnp.asarray(np.concatenate([x - xd, xd, [w[0]]]) + 0.01)
    L = jnp.asarray([3.0, 2.0, 1.0, 1.0, 1.0])
    u = jnp.array([0.7])
    dy = np.asarray(loop.flow_y(y, u, 0.0, xi_hold, L))
    # plant part as without state; eta' by hand: e = 0.01 in every component
    y_static = jnp.asarray(np.concatenate([x, xd, w]))
    np.testing.assert_array_equal(dy[:6], static.flow_y(y_static, u, 0.0))
    s = float(np.linalg.norm(x - xd))
    g = SIGMA * 1.0 * s**2 - 2.0 * PB * s * 0.01 * 8.0
    np.testing.assert_allclose(dy[6], -2.0 * 0.25 + g, rtol=1e-12)
    h1, _, _ = loop.event_parts(loop.xi_y(y, 0.0), True, xi_hold, L, jnp.array([0.25]), 1e30)
    np.testing.assert_allclose(float(h1), -(0.25 + 0.5 * g), rtol=1e-12)
