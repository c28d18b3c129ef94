"""Quick sanity checks of the independent scipy reference simulation (tests/scipy_reference.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests import scipy_reference as ref


def test_lyapunov_data():
    At = ref.A_TILDE
    assert np.allclose(ref.P @ At + At.T @ ref.P, -np.eye(2), atol=1e-13)
    assert np.all(np.linalg.eigvalsh(ref.P) > 0)
    # r = 0.0154 gives the ultimate bound r1 = mu(r) ~ 0.1 (paper, Case I)
    assert ref.mu(ref.R_TRIG) == pytest.approx(0.1, abs=2e-4)
    L = ref.lipschitz_L(0.0)
    assert np.allclose(L, [3 * 2.5**2 + 20, 20, 3 * 2.5**2, 1, 1])


@pytest.mark.parametrize("phi", [0.3, 1.0, 2.7, 5.0, 7.9])
def test_case1_reference_matches_closed_form(phi):
    z = ref.reference_state("case1", phi)
    assert np.allclose(z, ref.case1_reference_closed_form(phi), atol=1e-10, rtol=0)


def test_quantizer_tie_rule():
    q = ref.quantize
    # ties at odd multiples of 0.05: higher while rising, lower while falling
    assert q(0.05, +1.0) == pytest.approx(0.1)
    assert q(0.05, -1.0) == pytest.approx(0.0)
    assert q(-0.05, +1.0) == pytest.approx(0.0)
    assert q(-0.05, -1.0) == pytest.approx(-0.1)
    assert q(0.35, +1.0) == pytest.approx(0.4)
    assert q(0.35, -1.0) == pytest.approx(0.3)
    # away from ties: nearest multiple, direction irrelevant
    for w in (0.0, 0.04, 0.06, -0.123, 0.97, -0.999):
        assert q(w, 1.0) == q(w, -1.0) == pytest.approx(0.1 * round(w / 0.1))


def test_case2_jumps_take_the_new_value():
    jumps = ref.case2_jump_times(0.0, 2 * math.pi)
    assert len(jumps) == 40  # 20 thresholds (k + 1/2) 0.1 in (-1, 1), each crossed twice
    for s in jumps:
        w = -math.sin(s)
        assert abs(w / 0.05 - round(w / 0.05)) < 1e-9 and round(w / 0.05) % 2 == 1
        # at the jump instant v already has the value it takes just after
        assert ref.case2_v(s) == pytest.approx(ref.case2_v(s + 1e-7))
        assert abs(ref.case2_v(s) - ref.case2_v(s - 1e-7)) == pytest.approx(0.1)
    assert ref.case2_v(0.0) == 0.0


def test_case2_reference_state():
    # xd2 is periodic (the quantizer is odd-symmetric over a period)
    z = ref.reference_state("case2", 2 * math.pi)
    assert z[1] == pytest.approx(ref.CASE2_XD0[1], abs=1e-10)
    # piecewise-exact stepping (v constant: xd2 linear, xd1 quadratic) agrees with solve_ivp
    phi = 4.2
    x1, x2 = ref.CASE2_XD0
    for a, b, v in ref.case2_segments(0.0, phi):
        dt = b - a
        x1, x2 = x1 + x2 * dt + 0.5 * v * dt * dt, x2 + v * dt
    assert np.allclose(ref.reference_state("case2", phi), [x1, x2], atol=1e-10, rtol=0)


def test_short_closed_loop_run():
    res = ref.simulate_reference("case1", ref.DEFAULT_X0, 0.0, 0.3)
    t = res["event_times"]
    assert t[0] == 0.0 and res["event_kinds"][0] == "t0"
    assert np.all(np.diff(t) > 1e-3)  # paper: min inter-event ~0.005 s
    assert np.all(res["xt_norm_at_events"] >= ref.R_TRIG - 1e-9)
    # the tracking error decreases in the Lyapunov sense along events early on
    assert res["xt_norm_at_events"][-1] < res["xt_norm_at_events"][0]
    assert 30 <= res["n_events"] <= 70


def test_x0_inside_ball_waits_for_exit():
    # start inside the r-ball: u = 0 until ||xt|| first reaches r, which is t_0
    xd0 = ref.CASE1_XD0
    res = ref.simulate_reference("case1", xd0 + np.array([0.0, 0.01]), 0.0, 0.2)
    assert res["t0"] > 0 and res["event_kinds"][0] == "t0"
    assert res["xt_norm_at_events"][0] == pytest.approx(ref.R_TRIG, abs=1e-9)


# ------------------------------------------------ the other rules (tests/scipy_triggers.py)


def test_dynamic_rule_tends_to_the_static_rule_as_theta_grows():
    """``eta + theta g <= 0`` is ``g <= -eta / theta``: for a huge theta, the static rule."""
    from tests import scipy_triggers as trig

    static = ref.simulate_reference("case1", horizon=1.5)
    dynamic = trig.simulate_dynamic("case1", horizon=1.5, eta_rate=1.0, theta=1e9)
    assert dynamic["n_events"] == static["n_events"]
    np.testing.assert_allclose(dynamic["event_times"], static["event_times"], atol=1e-7, rtol=0)


def test_dynamic_rule_keeps_eta_nonnegative_and_waits_longer_than_static():
    """Between events ``g >= -eta / theta`` keeps ``eta >= 0``; so ``g <= -eta/theta <= 0`` at
    every event: no event before the static condition holds, and fewer events."""
    from tests import scipy_triggers as trig

    static = ref.simulate_reference("case1", horizon=1.5)
    dynamic = trig.simulate_dynamic("case1", horizon=1.5, eta_rate=1.0, theta=1.0)
    assert np.all(dynamic["eta_at_events"] >= -1e-9)
    assert dynamic["n_events"] < static["n_events"]
    assert dynamic["min_inter_event"] >= static["min_inter_event"] - 1e-9


@pytest.mark.parametrize("period", [1e-3, 4e-3])
def test_petc_events_are_samples_and_gaps_at_least_the_period(period):
    from tests import scipy_triggers as trig

    res = trig.simulate_petc("case1", horizon=1.5, period=period)
    k = res["event_times"] / period
    np.testing.assert_allclose(k, np.round(k), atol=1e-9, rtol=0)
    assert res["min_inter_event"] >= period - 1e-12
    assert res["n_events"] > 10
