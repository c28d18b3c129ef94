"""The in-step probe's test (engine/_events.py ``_hermite_suspect``) against a dense sampling
of the same cubic Hermite interpolants: a window where the interpolated ``min(h1, h2) >= 0``,
however short, is suspected, with the probe point inside it; none is suspected where the
sampled cubics stay below 0. And the fast path's bound (``_surely_quiet``) never calls such a
step quiet."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import etverify

etverify.configure()

TAU = 1e-3


def _hermite_values(c0, d0, c1, d1, theta):
    """The cubic Hermite interpolants at ``theta`` (numpy, the textbook basis)."""
    t = theta[:, None]
    h00, h10 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t
    h01, h11 = -2 * t**3 + 3 * t**2, t**3 - t**2
    return h00 * c0 + h10 * TAU * d0 + h01 * c1 + h11 * TAU * d1


def _window(t_rise, width, slope1, depth2, curv):
    """Components (h1, h2, sw): h1 rises through 0 at ``t_rise`` (slope ``slope1`` per unit
    of the step's fraction, bent by ``curv``), h2 = ||xt|| - r falls through 0 at ``t_rise +
    width`` from ``depth2`` at ``t_rise`` (bent by ``curv`` too); a negative ``width`` puts its
    fall before the rise (no window). sw stays below 0."""
    t_fall = t_rise + width
    s2 = depth2 / abs(width)  # h2's fall rate
    h1 = lambda t: slope1 * (t - t_rise) + curv * t * (1 - t) * (t - t_rise)  # noqa: E731
    dh1 = lambda t: slope1 + curv * ((1 - 2 * t) * (t - t_rise) + t * (1 - t))  # noqa: E731
    h2 = lambda t: s2 * (t_fall - t) - curv * s2 * (t - t_fall) ** 2  # noqa: E731
    dh2 = lambda t: -s2 - 2 * curv * s2 * (t - t_fall)  # noqa: E731
    c0 = np.array([h1(0.0), h2(0.0), -1.0])
    c1 = np.array([h1(1.0), h2(1.0), -1.0])
    d0 = np.array([dh1(0.0), dh2(0.0), 0.0]) / TAU
    d1 = np.array([dh1(1.0), dh2(1.0), 0.0]) / TAU
    return c0, d0, c1, d1


@functools.cache
def _kernels():
    import jax

    from etverify.engine._events import _hermite_suspect
    from etverify.engine._schedule import _surely_quiet

    return (jax.jit(lambda *c: _hermite_suspect(*c, TAU)),
            jax.jit(lambda *c: _surely_quiet(*c, TAU)))


def _suspect(c0, d0, c1, d1):
    s, th = _kernels()[0](c0, d0, c1, d1)
    return bool(s), float(th)


def _quiet(c0, d0, c1, d1):
    return bool(_kernels()[1](c0, d0, c1, d1))


def _dense_max(c0, d0, c1, d1, n=200_001):
    vals = _hermite_values(c0, d0, c1, d1, np.linspace(0.0, 1.0, n))
    return np.max(np.maximum(np.minimum(vals[:, 0], vals[:, 1]), vals[:, 2]))


def test_a_window_of_a_thousandth_of_the_step_before_an_entry_is_seen():
    """The shape the probe missed: the trigger h1 rises through 0 about a microsecond before
    ||xt|| - r falls through 0, with ||xt|| - r ~ 1e-8 there; both ends of the step have
    c < 0."""
    c0, d0, c1, d1 = _window(0.37, 1e-3, 0.5, 2e-8, 0.3)
    assert np.minimum(c1[0], c1[1]) < 0 and np.minimum(c0[0], c0[1]) < 0
    assert _dense_max(c0, d0, c1, d1) > 0
    suspect, theta = _suspect(c0, d0, c1, d1)
    assert suspect
    v = _hermite_values(c0, d0, c1, d1, np.array([theta]))[0]
    assert min(v[0], v[1]) >= 0  # the probe point lies in the window
    assert not _quiet(c0, d0, c1, d1)


def test_a_bent_trigger_window_is_seen():
    """h1's cubic bent enough that a linear guess and two Newton steps put its root outside a
    window of a hundredth of the step (the candidate the probe had before the roots of
    p1 - p2)."""
    c0, d0, c1, d1 = _window(0.25, 1e-2, 1.0, 1e-5, -1.0)
    assert _dense_max(c0, d0, c1, d1) > 0
    suspect, theta = _suspect(c0, d0, c1, d1)
    v = _hermite_values(c0, d0, c1, d1, np.array([theta]))[0]
    assert suspect and min(v[0], v[1]) >= 0


@pytest.mark.slow
@settings(max_examples=60, deadline=None)
@given(t_rise=st.floats(0.02, 0.9), log_width=st.floats(-6.0, -1.0),
       log_slope=st.floats(-3.0, 1.0), log_depth=st.floats(-10.0, -5.0),
       curv=st.floats(-2.0, 2.0), open_window=st.booleans())
def test_suspect_matches_a_dense_sampling(t_rise, log_width, log_slope, log_depth, curv,
                                          open_window):
    width = 10.0 ** log_width * (1.0 if open_window else -1.0)
    c0, d0, c1, d1 = _window(t_rise, width, 10.0 ** log_slope, 10.0 ** log_depth, curv)
    if np.minimum(c0[0], c0[1]) >= 0 or np.minimum(c1[0], c1[1]) >= 0:
        return  # a hit at an end of the step: not the probe's case
    dense = _dense_max(c0, d0, c1, d1)
    suspect, theta = _suspect(c0, d0, c1, d1)
    if dense >= 0:  # the sampling saw the window: so must the probe, with a point in it
        assert suspect
        assert not _quiet(c0, d0, c1, d1)
    if suspect:
        v = _hermite_values(c0, d0, c1, d1, np.array([theta]))[0]
        assert min(v[0], v[1]) >= -1e-12 * (np.abs(c0).max() + np.abs(c1).max())
    if not open_window:
        assert not suspect or dense >= -1e-15


def test_a_graze_of_the_sphere_from_inside_while_the_trigger_holds_is_seen():
    """h1 >= 0 over the whole step, h2 = ||xt|| - r touching 1e-9 above 0 at a third of the
    step (a nearly parabolic cubic): the exit and re-entry is seen."""
    c0 = np.array([0.1, -1e-6, -1.0])
    c1 = np.array([0.2, -4e-6, -1.0])
    # h2(t) = 1e-9 - k (t - 1/3)^2 with k from h2(0) = -1e-6
    k = (1e-9 + 1e-6) * 9.0
    d0 = np.array([0.1, 2 * k / 3, 0.0]) / TAU
    d1 = np.array([0.1, -2 * k * (2 / 3), 0.0]) / TAU
    c1[1] = 1e-9 - k * (2 / 3) ** 2
    assert _dense_max(c0, d0, c1, d1) > 0
    suspect, theta = _suspect(c0, d0, c1, d1)
    assert suspect and abs(theta - 1 / 3) < 1e-3


# The step of the built-in Case I sweep's trajectory 3535 (experiments/case1.toml) in which
# the trigger rises through 0 at ~0.499 of the step while ||xt|| - r falls through 0 at
# ~0.838: a window of a third of the step, which both independent references (the scipy one
# of tests/scipy_reference.py and heyoka, benchmarks/heyoka_reference.py) fire in, at
# t = 5.597739036 s. The engine's components at the step's ends:
STEP_3535 = (np.array([-9.47363615e-03, 2.81158272e-05, -1.0]),
             np.array([18.90451216, -0.03218796, 0.0]),
             np.array([9.42008862e-03, -5.71660905e-06, -1.0]),
             np.array([18.5598578, -0.03547283, 0.0]))


def test_the_second_probe_point_lies_where_both_components_clear_zero():
    """The largest interpolated ``min(h1, h2)`` is at the step's middle, 1e-4 of h1's size past
    h1's interpolated root (where the true h1 is still below 0: the probe there is a false
    alarm); the second point is where both clear 0 by the largest share of their size, inside
    the window and far from both roots."""
    import jax

    from etverify.engine._events import _hermite_suspect

    suspect, theta, theta2 = jax.jit(
        lambda *c: _hermite_suspect(*c, TAU, second=True))(*STEP_3535)
    assert bool(suspect)
    assert float(theta) == 0.5
    assert 0.6 < float(theta2) < 0.75
    values = _hermite_values(*STEP_3535, np.array([float(theta2)]))[0]
    assert values[0] > 1e-3 and values[1] > 5e-6


def test_a_window_the_first_probe_misses_is_found_by_the_second():
    """Trajectory 3535 of the built-in Case I sweep: the event at t = 5.597739036 s that the
    scipy reference and heyoka both fire (a false alarm at the first probe point, found at
    the second), to 1e-7 s."""
    from etverify.engine import EngineConfig, simulate
    from etverify.problem import load_problem

    ro = simulate(load_problem("spring"), "case1",
                  np.array([[-0.8804942353145675, 3.637874907421514]]),
                  np.array([1.3556555212939354]), EngineConfig(horizon=5.7))
    times = ro.event_times[0, :ro.n_events[0]]
    assert np.min(np.abs(times - 5.597739036)) < 1e-7, times[220:]


def test_the_trigger_has_no_kink_at_the_sphere():
    """``h1`` is smooth across ``||xt|| = r`` (the threshold's floor lies below ``r``): its
    rate along ``s`` just inside the sphere equals the rate just outside."""
    import jax
    import jax.numpy as jnp

    from etverify.loop import ClosedLoop
    from etverify.problem import load_problem

    problem = load_problem("spring")
    trigger = ClosedLoop(problem, problem.references["case1"]).trigger
    e, L = jnp.zeros(5), jnp.ones(5)
    rate = jax.grad(lambda s: trigger.value(s, e, L, jnp.zeros((0,))))
    inside, outside = float(rate(problem.r * (1 - 1e-9))), float(rate(problem.r * (1 + 1e-9)))
    assert outside < 0 and inside == pytest.approx(outside, rel=1e-6)


@pytest.mark.slow
def test_a_window_that_opens_a_microsecond_before_an_entry_is_fired():
    """Trajectory 4176 of the built-in Case I sweep: a trigger window of ~0.6 us that opens
    just before an entry into the r-ball, at t = 5.0009654 s (heyoka fires there). Its
    existence is checked here from scipy's dense solution after the event before it (min of
    the trigger and ``||xt|| - r`` above 1e-9 there), and the engine must fire in it."""
    import math

    from scipy.integrate import solve_ivp

    from etverify.engine import EngineConfig, simulate
    from etverify.problem import load_problem
    from tests import scipy_reference as sr

    x0, phase = np.array([0.668849302950667, -3.5054630213608453]), 1.6014759425526093
    before = sr.simulate_reference("case1", x0, phase, 5.1)
    k = int(np.searchsorted(before["event_times"], 5.0))
    at = sr.simulate_reference("case1", x0, phase, 5.1, max_events=k)
    t_i, xt = at["event_times"][-1], np.asarray(at["xt_final"])
    xd = np.array([math.pi / 3 + math.sin(t_i + phase), math.cos(t_i + phase)])
    xi = np.concatenate([xt, xd, [-math.sin(t_i + phase)]])
    u, W = sr.gamma(xi), sr.W_FACTOR * np.asarray(at["L_final"])

    def rhs(t, y):
        v = -math.sin(t + phase)
        return [y[1], -(y[1] + y[3]) - (y[0] + y[2]) ** 3 + u - v, y[3], v]

    sol = solve_ivp(rhs, (t_i, 5.002), np.concatenate([xt, xd]), method="DOP853", rtol=1e-13,
                    atol=1e-15, dense_output=True, max_step=1e-4)
    ts = np.linspace(5.0009, 5.001, 2001)
    Y = sol.sol(ts)
    e = np.abs(xi[:, None] - np.vstack([Y, -np.sin(ts + phase)]))
    norm = np.hypot(Y[0], Y[1])
    window = np.minimum(W @ e - norm, norm - sr.R_TRIG)
    assert window.max() > 1e-9  # the window is there
    t_window = ts[np.argmax(window)]

    ro = simulate(load_problem("spring"), "case1", x0[None], np.array([phase]),
                  EngineConfig(horizon=5.7))
    times = ro.event_times[0, :ro.n_events[0]]
    assert np.min(np.abs(times - t_window)) < 2e-6, times[150:170]
