"""The dynamic and the periodic event-triggered (PETC) rules (docs/theory.md section 10) in the
engine, against the independent scipy simulations of ``tests/scipy_triggers.py``: equal event
counts and event times within 1e-7 s (the first 50, as ``tests/test_engine_vs_scipy.py`` does
for the static rule), on Case I and Case II of the spring.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from etverify.engine import EngineConfig, simulate
from etverify.errors import InputError
from etverify.loop._trigger import DynamicTrigger, PeriodicTrigger
from etverify.problem import load_problem
from tests import scipy_reference as ref
from tests import scipy_triggers as st

TIME_TOL = 1e-7
N_COMPARE = 50
HORIZON = 1.0
MAX_EVENTS = 2000


def _offset(case, phase, dx):
    """A start at a given offset from the reference's state at that phase."""
    return tuple(ref.reference_state(case, phase) + np.asarray(dx, dtype=float))


def _starts(case):
    """Eight starts, far from the reference and near it.

    No start inside the r-ball (those of test_engine_vs_scipy): there ``||xt||`` soon grazes
    the r-sphere from inside at an event (the static rule's exit event, e.g. t = 0.1367 s from
    phase 0.5), and the dynamic reference, whose segment then starts with ``||xt|| - r``
    already (by ~1e-18) below 0 and so never sees the re-entry, believes it is outside and
    fires at ``||xt|| < r`` (300 events where the rule, like the static one, gives 11).
    """
    return [
        ((5.0, -1.0), 0.0),
        ((-3.0, 2.0), 1.3),
        ((3.0, 2.0), 0.0),
        ((1.0, -2.5), 0.4),
        ((-2.0, -3.0), 4.0),
        (_offset(case, 2.2, [0.04, -0.03]), 2.2),
        (_offset(case, 0.7, [0.3, -0.2]), 0.7),
        ((0.5, 0.5), 2.0),
    ]


def _engine(case, config, starts):
    problem = load_problem("spring")
    x0s = np.array([s[0] for s in starts], dtype=float)
    phases = np.array([s[1] for s in starts], dtype=float)
    return simulate(problem, case, x0s, phases, config)


def _compare(res, refs):
    for i, r in enumerate(refs):
        assert not (res.overflow[i] or res.diverged[i] or res.truncated[i])
        assert res.n_events[i] == r["n_events"], (i, res.n_events[i], r["n_events"])
        got = res.event_times[i, :res.n_events[i]][:N_COMPARE]
        want = r["event_times"][:N_COMPARE]
        assert np.max(np.abs(got - want), initial=0.0) <= TIME_TOL, (i, got - want)


def _dynamic_case(case, horizon, eta_rate, theta, policy="adaptive"):
    starts = _starts(case)
    cfg = EngineConfig(horizon=horizon, trigger="dynamic", eta_rate=eta_rate, theta=theta,
                       L_policy=policy, max_events=MAX_EVENTS)
    res = _engine(case, cfg, starts)
    refs = [st.simulate_dynamic(case, np.array(x0), ph, horizon, eta_rate=eta_rate,
                                theta=theta, constant_L=(policy == "constant"))
            for x0, ph in starts]
    _compare(res, refs)


def _petc_case(case, horizon, period):
    starts = _starts(case)
    cfg = EngineConfig(horizon=horizon, trigger="petc", trigger_period=period,
                       max_events=MAX_EVENTS)
    res = _engine(case, cfg, starts)
    refs = [st.simulate_petc(case, np.array(x0), ph, horizon, period=period)
            for x0, ph in starts]
    _compare(res, refs)
    # Every event is on the sampling grid.
    for i in range(len(starts)):
        et = res.event_times[i, :res.n_events[i]]
        np.testing.assert_allclose(et / period, np.round(et / period), rtol=0, atol=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["case1", pytest.param("case2", marks=pytest.mark.slow)])
def test_dynamic_matches_scipy(case):
    _dynamic_case(case, HORIZON, eta_rate=1.0, theta=1.0)


@pytest.mark.slow
def test_dynamic_matches_scipy_other_parameters():
    _dynamic_case("case1", 1.0, eta_rate=5.0, theta=10.0)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["case1", pytest.param("case2", marks=pytest.mark.slow)])
def test_petc_matches_scipy(case):
    _petc_case(case, HORIZON, 1e-3)


@pytest.mark.slow
def test_petc_matches_scipy_coarse_period():
    _petc_case("case1", HORIZON, 4e-3)


@pytest.mark.slow  # (was a non-strict xfail, which cannot fail; it passes on both references,
# likely since the engine keeps the dynamic rule's side of the r-sphere over each step)
@pytest.mark.parametrize("case", ["case1", "case2"])
def test_dynamic_matches_scipy_10s(case):
    _dynamic_case(case, 10.0, eta_rate=1.0, theta=1.0)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["case1", "case2"])
def test_petc_matches_scipy_10s(case):
    _petc_case(case, 10.0, 1e-3)


@pytest.mark.slow
def test_dynamic_fewer_events_than_static_default_start():
    """docs/theory.md section 10: the dynamic rule fires only where the static condition
    holds, so from the same start it fires no more often, with gaps no shorter."""
    problem = load_problem("spring")
    x0 = np.array([[5.0, -1.0]])
    static = simulate(problem, "case1", x0, np.zeros(1), EngineConfig(horizon=10.0))
    dyn = simulate(problem, "case1", x0, np.zeros(1),
                   EngineConfig(horizon=10.0, trigger="dynamic", eta_rate=1.0, theta=1.0))
    assert dyn.n_events[0] < static.n_events[0]
    assert dyn.min_inter_event[0] >= static.min_inter_event[0]


def test_trigger_values_closed_form():
    """The rules' pieces against the spring's quadratic data written out:
    ``g = sigma a s^2 - 2 ||P B|| s L^T |e|`` (tests/scipy_triggers.py)."""
    import jax.numpy as jnp

    problem = load_problem("spring")
    rule = DynamicTrigger(problem, eta_rate=2.0, theta=3.0)
    s, eta = 0.7, jnp.array([0.25])
    e = jnp.array([0.1, -0.2, 0.05, 0.0, -0.3])
    L = jnp.array([1.0, 2.0, 0.5, 0.25, 4.0])
    lte = 0.1 + 0.4 + 0.025 + 0.0 + 1.2
    g = ref.SIGMA * ref.A_COEF * s * s - 2.0 * ref.NORM_PB * s * lte
    assert math.isclose(float(rule.value(s, e, L, eta)), -(0.25 + 3.0 * g), rel_tol=1e-13)
    assert math.isclose(float(rule.state_rate(s, e, L, eta)[0]), -2.0 * 0.25 + g,
                        rel_tol=1e-13)
    inside = 0.5 * ref.R_TRIG  # s < r: pure decay
    assert float(rule.state_rate(inside, e, L, eta)[0]) == -2.0 * 0.25
    assert rule.state_dim == 1 and rule.period is None
    assert float(rule.at_event(eta)[0]) == 0.25  # not reset
    petc = PeriodicTrigger(problem, 4e-3)
    assert petc.period == 4e-3 and petc.state_dim == 0


@pytest.mark.parametrize("field,changes", [
    ("trigger", dict(trigger="girard")),
    ("eta_rate", dict(trigger="dynamic", eta_rate=0.0)),
    ("theta", dict(trigger="dynamic", theta=-1.0)),
    ("trigger_period", dict(trigger="petc", trigger_period=0.0)),
    ("trigger_period", dict(trigger="petc", trigger_period=float("inf"))),
    ("sampling_period", dict(trigger="dynamic", sampling_period=1e-3)),
])
def test_config_rejects(field, changes):
    with pytest.raises(InputError) as err:
        EngineConfig(**changes).validated()
    assert err.value.field == field


def _cli(capsys, *argv):
    from etverify.cli import main

    rc = main(list(argv))
    return rc, capsys.readouterr()


@pytest.mark.slow
def test_cli_simulate_triggers(capsys):
    rc, out = _cli(capsys, "simulate", "--horizon", "0.3", "--trigger", "petc", "--period",
                   "4e-3", "--json", "--events")
    assert rc == 0
    summary = json.loads(out.out.strip().splitlines()[-1])
    assert summary["trigger"] == "petc"
    times = np.array(summary["event_times"])
    want = st.simulate_petc("case1", ref.DEFAULT_X0, 0.0, 0.3, period=4e-3)["event_times"]
    np.testing.assert_allclose(times, want, rtol=0, atol=1e-12)


@pytest.mark.parametrize("argv,field", [
    (("--trigger", "dynamic", "--theta", "0"), "theta"),
    (("--trigger", "dynamic", "--eta-rate", "-2"), "eta-rate"),
    (("--trigger", "petc", "--period", "0"), "period"),
    (("--theta", "2"), "theta"),  # a parameter of another rule
    (("--trigger", "petc", "--eta-rate", "1"), "eta-rate"),
])
def test_cli_simulate_trigger_errors(capsys, argv, field):
    rc, out = _cli(capsys, "simulate", "--horizon", "0.1", *argv)
    assert rc == 2
    lines = [ln for ln in out.err.strip().splitlines() if ln]
    assert len(lines) == 1 and f"{field}:" in lines[0] and "Traceback" not in out.err


def test_grazing_pass_through_the_r_sphere_is_suspected():
    """A rule with state has a kink where ||xt|| crosses r; a pass out of the ball and back
    within one step leaves both end values of h2 = ||xt|| - r negative. The in-step test must
    still see it (the slope at the start up, at the end down: the cubic peaks above 0), in
    the full body (Hermite candidates) and on the fast path (Bernstein bound), and must not
    flag the same data for the static rule (no side) or a monotone h2."""
    import jax.numpy as jnp

    from etverify.engine._events import _hermite_suspect
    from etverify.engine._schedule import _surely_quiet

    tau = 1e-3
    # components (h1, h2, sw): h1 far below, sw (the kink/switch component) below 0 at both
    # ends and flat; h2 = -1e-7 at both ends, slope +1e-3 then -1e-3: peak ~ +1.5e-7.
    c0 = jnp.array([-1.0, -1e-7, -1e-5])
    c1 = jnp.array([-1.0, -1e-7, -1e-5])
    d0 = jnp.array([0.0, 1e-3, 0.0])
    d1 = jnp.array([0.0, -1e-3, 0.0])
    inside = jnp.float64(-1.0)
    suspect, theta = _hermite_suspect(c0, d0, c1, d1, tau, inside)
    assert bool(suspect) and 0.3 < float(theta) < 0.7
    assert not bool(_hermite_suspect(c0, d0, c1, d1, tau)[0])
    assert not bool(_surely_quiet(c0, d0, c1, d1, tau, inside))
    assert bool(_surely_quiet(c0, d0, c1, d1, tau))
    # a grazing entry from outside: h2 = +1e-7 at both ends, dipping below 0
    outside = jnp.float64(1.0)
    cin, din0, din1 = c0.at[1].set(1e-7), d0.at[1].set(-1e-3), d1.at[1].set(1e-3)
    assert bool(_hermite_suspect(cin, din0, cin, din1, tau, outside)[0])
    assert not bool(_surely_quiet(cin, din0, cin, din1, tau, outside))
    # monotone h2 inside the ball: nothing to see
    d_flat = d0.at[1].set(0.0)
    assert not bool(_hermite_suspect(c0, d_flat, c1, d_flat, tau, inside)[0])
    assert bool(_surely_quiet(c0, d_flat, c1, d_flat, tau, inside))


@pytest.mark.slow
def test_dynamic_decrease_holds_at_a_graze_exit():
    """Theory: with eta >= 0 and L_0 valid, (V + eta)' + (1 - sigma) alpha3 <= -lambda eta <= 0
    wherever ||xt|| >= r. At a graze exit after a stay in the r-ball (L^T|e| ~ 520 there,
    g ~ -0.57) an RK4 step whose last stage lies past the sphere used to put tau g / 6 into
    eta (eta -1.7e-5 just after the event at t = 8.7197 s, margin +1.7e-5; the independent
    scipy model never has eta < 0 there). The engine now keeps the side of the sphere over a
    step, as the locator stops steps at the sphere."""
    import jax.numpy as jnp

    problem = load_problem("spring")
    cfg = EngineConfig(horizon=8.7215, trigger="dynamic", eta_rate=1.0, theta=1.0,
                       max_events=20000, L_policy="constant")
    ro = simulate(problem, "case1", np.array([[3.3747142179840477, -4.441280349681288]]),
                  np.array([0.23623304133438874]), cfg)
    tol = 1e-9 * float(problem.lyapunov.alpha3(jnp.float64(problem.r)))
    assert float(ro.decrease_margin_max[0]) <= tol
