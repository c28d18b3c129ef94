"""PETC checked with a stricter ``sigma_check`` at the samples, and the certified period.

Against the independent scipy simulation (tests/scipy_triggers.py, which reads nothing of
the engine): equal events with ``sigma_check``; and along scipy trajectories from the
certified region, at the certified period, eqn:Vdot_neg (``Vdot + (1 - sigma) alpha3 <= 0``)
holds at every solver point with ``||xt|| >= r`` of every sample interval the certificate
covers, while a period well above it breaks it (so the check is not vacuous).
"""

from __future__ import annotations

import numpy as np
import pytest

from etverify.certify import Region, certify
from etverify.engine import EngineConfig, simulate
from etverify.problem.spring import SPRING
from etverify.sweep._config import config_from_dict
from tests.scipy_triggers import simulate_petc

SIGMA_CHECK = 0.5  # the spring's sigma is 0.95


@pytest.mark.parametrize("case, x0, phase", [
    ("case1", (-3.0, 2.5), 1.3),
    ("case2", (4.0, 4.0), 0.4),
])
@pytest.mark.slow
def test_petc_with_sigma_check_matches_scipy(case, x0, phase):
    h, horizon = 2e-3, 2.0
    cfg = EngineConfig(horizon=horizon, trigger="petc", trigger_period=h,
                       trigger_sigma_check=SIGMA_CHECK)
    eng = simulate(SPRING, case, np.array([x0]), np.array([phase]), cfg)
    ref = simulate_petc(case, x0, phase, horizon, period=h, sigma_check=SIGMA_CHECK)
    n = int(eng.n_events[0])
    assert n == ref["n_events"]
    assert np.max(np.abs(np.asarray(eng.event_times[0, :n]) - ref["event_times"])) < 1e-7
    # the stricter check fires more often than the problem's own sigma
    plain = simulate(SPRING, case, np.array([x0]), np.array([phase]),
                     cfg._replace(trigger_sigma_check=None))
    assert int(plain.n_events[0]) < n


def test_sigma_check_changes_the_fingerprint_and_the_label():
    base = {"problem": {"name": "spring", "reference": "case1"},
            "initial_states": {"sampling": "uniform"}, "phases": {"sampling": "grid"},
            "sweep": {"n": 4, "seed": 0}}
    plain = config_from_dict({**base, "trigger": {"rule": "petc"}})
    strict = config_from_dict({**base, "trigger": {"rule": "petc", "sigma_check": 0.5}})
    assert plain.trigger_sigma_check is None and strict.trigger_sigma_check == 0.5
    assert plain.fingerprint() != strict.fingerprint()
    assert strict.trigger_spec().label() == "petc (h 0.001 s, sigma_check 0.5)"
    assert "--sigma-check 0.5" in strict.trigger_spec().flags()


@pytest.mark.slow
def test_one_sample_box_keeps_the_decrease_as_scipy_sees_it():
    """The per-box test of the PETC period (``_decrease_kept``) on one small box of sample
    states: it passes a short period and refuses a long one; for the longest it passes, scipy
    trajectories of the spring (tests/scipy_triggers.py's plant) from points of the box with a
    held control anywhere in ``gamma(xi) +- carried`` keep ``Vdot + (1 - sigma) alpha3 <= 0``.
    ``carried`` is the closed form ``sigma_check a s^2 / (2 ||P B|| s)`` over the box."""
    import jax
    from scipy.integrate import solve_ivp

    from etverify.bounds import Interval
    from etverify.bounds._reference import mode_hull, reference_rates, reference_state_cells
    from etverify.certify._box import _decrease_kept, _kernels
    from tests.scipy_reference import A_COEF, NORM_PB, SIGMA, P, gamma, reference_state
    from tests.scipy_triggers import _plant_rhs

    ref = SPRING.reference("case1")
    xlo, xhi, th = np.array([4.0, -2.02]), np.array([4.02, -2.0]), (0.30, 0.301)
    rlo, rhi = reference_state_cells(ref, 2, reference_rates(SPRING, ref),
                                np.array([th[0]]), np.array([th[1]]))
    B = Interval(np.concatenate([xlo, np.asarray(rlo)[0]]),
                 np.concatenate([xhi, np.asarray(rhi)[0]]))
    s_lo, s_hi = np.linalg.norm(xlo), np.linalg.norm([4.02, -2.02])
    carried = SIGMA_CHECK * A_COEF * s_hi ** 2 / (2 * NORM_PB * s_lo) * (1 + 1e-9)
    model = _kernels(SPRING, ref).model
    mode = mode_hull(ref, *th)
    kept = jax.jit(lambda T: _decrease_kept(model, SPRING, B, mode, T, carried))
    grid = np.geomspace(1e-3, 0.3, 12)
    passed = [T for T in grid if bool(kept(T))]
    assert passed and not bool(kept(0.3))
    short = max(passed)  # the longest period the box passes: where the enclosure is tightest
    rng = np.random.default_rng(7)
    for _ in range(6):
        xt = xlo + rng.random(2) * (xhi - xlo)
        theta = th[0] + rng.random() * (th[1] - th[0])
        xd = reference_state("case1", theta)
        y0 = np.concatenate([xt, xd])
        u = gamma(np.array([*xt, *xd, -np.sin(theta)])) + carried * (2 * rng.random() - 1)
        sol = solve_ivp(lambda t, y, u=u, theta=theta: _plant_rhs(y, u, -np.sin(theta + t)),
                        (0.0, short), y0,
                        method="DOP853", rtol=1e-11, atol=1e-12, max_step=1e-4)
        for t, y in zip(sol.t, sol.y.T):
            xt_dot = np.asarray(_plant_rhs(y, u, -np.sin(theta + t))[:2])
            margin = 2 * y[:2] @ P @ xt_dot + (1 - SIGMA) * A_COEF * float(y[:2] @ y[:2])
            assert margin <= 0.0


REGION = Region(np.array([4.5, -1.5]), np.array([5.0, -1.0]), 0.0, 0.2, 1.0)


@pytest.fixture(scope="module")
def certified_period():
    res = certify(SPRING, "case1", REGION, budget_s=60.0, check_premises=False,
                  sigma_check=SIGMA_CHECK)
    return res


@pytest.mark.slow  # (60 s: certify's PETC kernel; fast sibling: the one-box test above)
def test_certified_period_holds_on_scipy_trajectories(certified_period):
    res = certified_period
    h = res.T_certified
    assert 1e-4 < h < 0.05 and res.guarantee == "conditional"
    assert any("r-ball" in note for note in res.notes)
    rng = np.random.default_rng(3)
    corners = [(a, b) for a in (4.5, 5.0) for b in (-1.5, -1.0)]
    points = corners + [tuple(REGION.x0_lo + rng.random(2) * 0.5) for _ in range(2)]
    phases = [0.0, 0.2, 0.1, float(rng.random() * 0.2), 0.05, 0.15]
    for x0, phase in zip(points, phases):
        out = simulate_petc("case1", x0, phase, REGION.horizon, period=h,
                            sigma_check=SIGMA_CHECK)
        assert out["margin_max_covered"] <= 0.0, (x0, phase, out["margin_max_covered"])


@pytest.mark.slow  # (with the fixture above)
def test_a_period_well_above_the_certified_one_breaks_the_decrease(certified_period):
    h = 0.1
    assert h > 10 * certified_period.T_certified
    out = simulate_petc("case1", (5.0, -1.0), 0.0, REGION.horizon, period=h,
                        sigma_check=SIGMA_CHECK)
    assert out["margin_max_covered"] > 0.0


@pytest.mark.slow
def test_exit_intervals_are_counted_apart_as_in_scipy():
    """The engine's decrease margin for PETC counts the sample intervals that start outside the
    r-ball; those that start inside it (e stale when the trajectory leaves it) go to
    ``decrease_margin_max_exit``. With a 4.7 ms period the spring's Case I trajectory from
    (5, -1) breaks eqn:Vdot_neg only in such exit intervals: the scipy model, which splits its
    solver points the same way, agrees on both signs."""
    h, horizon, tol = 4.7e-3, 10.0, 1e-9 * SPRING.lyapunov.alpha3(SPRING.r)
    cfg = EngineConfig(horizon=horizon, trigger="petc", trigger_period=h,
                       trigger_sigma_check=SIGMA_CHECK)
    eng = simulate(SPRING, "case1", np.array([[5.0, -1.0]]), np.array([0.0]), cfg)
    ref = simulate_petc("case1", (5.0, -1.0), 0.0, horizon, period=h, sigma_check=SIGMA_CHECK)
    assert float(eng.decrease_margin_max[0]) < 0 and ref["margin_max_covered"] < 0
    assert float(eng.decrease_margin_max_exit[0]) > tol and ref["margin_max_other"] > tol
    assert ref["ratio_max_other"] > 1.0  # e stale at the exit: eqn:trig_con's condition broken
    static = simulate(SPRING, "case1", np.array([[5.0, -1.0]]), np.array([0.0]),
                      EngineConfig(horizon=horizon))
    assert float(static.decrease_margin_max_exit[0]) == -np.inf


def test_certify_rejects_sigma_check_not_below_sigma():
    from etverify.errors import InputError

    with pytest.raises(InputError) as exc:
        certify(SPRING, "case1", REGION, sigma_check=0.95, check_premises=False)
    assert exc.value.field == "sigma-check"


@pytest.mark.slow  # (about 2 min: certify's PETC kernel and the falsifying search)
def test_certify_cli_reports_the_period_and_its_bracket(capsys):
    import json

    from etverify.cli import main

    rc = main(["certify", "--trigger", "petc", "--sigma-check", str(SIGMA_CHECK),
               "--period", "1e-4", "--x0-box=4.5,-1.5:5,-1", "--phases", "0:0.2",
               "--horizon", "1", "--budget", "60", "--falsify-budget", "40", "--json",
               "--quiet"])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    h = out["period_certified"]
    assert rc == 0 and out["T_certified"] == 1e-4 and out["period_guarantee"] == "conditional"
    assert h > 1e-4 and out["period_within_certified"] is True
    assert [p["verdict"] for p in out["premises"]] == ["VERIFIED", "VERIFIED"]
    f = out["period_falsified"]
    assert f is not None and f > h and out["period_bracket"] == [h, f]
    # the witness breaks eqn:Vdot_neg at that period, as the engine replays it
    w = out["period_witness"]
    cfg = EngineConfig(horizon=1.0, trigger="petc", trigger_period=f,
                       trigger_sigma_check=SIGMA_CHECK)
    again = simulate(SPRING, "case1", np.array([w["x0"]]), np.array([w["phase"]]), cfg)
    assert float(again.decrease_margin_max[0]) == pytest.approx(w["decrease_margin"], rel=1e-9)
    assert w["decrease_margin"] > out["decrease_tolerance"]
    assert "--sigma-check 0.5" in w["replay"]
