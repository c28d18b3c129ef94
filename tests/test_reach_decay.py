"""The decay rate of a quadratic ``W = xt^T S xt`` (etverify/reach/_decay.py) against closed
forms. The integrator ``x' = u``, ``u = -k xt_i``: ``W = xt^2`` decays at ``2 k - sigma`` at
worst under the trigger (``|du| <= sigma |xt| / 2``). The spring's closed loop is linear in
``xt`` (the controller cancels the cubic), ``xt' = A~ xt + B du`` with ``|du| <= k ||xt||``,
so the rate any ``S`` can be proved to have is a closed form over directions: the proved rate
must be below it, the chosen ``S`` near the best one (scipy), and simulated trajectories
under the bound it gives."""

import math

import numpy as np
import pytest

from etverify.certify import Region, default_per_axis, event_set_data, first_cover
from etverify.engine import EngineConfig, simulate
from etverify.problem.spring import SPRING, A, B
from etverify.reach._decay import FRACTIONS, THETA_CELL, _input_basis, decay_rate, plan_decay
from tests.toy_problems import integrator_problem

SMALL = Region(np.array([4.5, 4.5]), np.array([5.0, 5.0]), 0.0, 0.1, 1.0)


def test_the_integrator_s_rate_and_entry_time_are_the_closed_forms():
    """Through ``reach`` (its JSON reports the decay, and ``T_entry`` is the decay's: the
    Lyapunov one, ``ln(V0 / r^2) / (1 - sigma)``, is 3.5 times later)."""
    from etverify.reach import reach_json, reach_set

    k, sigma, r = 2.0, 0.5, 0.05
    problem = integrator_problem(k=k, sigma=sigma, r=r)
    region = Region(np.array([0.5]), np.array([1.0]), 0.0, 0.0, 2.0)
    res = reach_set(problem, "still", region, check_premises=False, budget_s=300.0)
    d = res.decay
    assert d.proved, d.why
    worst = 2 * k - sigma  # -(2 x (-k x) + 2 |x| sigma |x| / 2) / x^2
    assert d.sampled == pytest.approx(worst, rel=1e-12)
    assert d.lam == pytest.approx(FRACTIONS[0] * worst, rel=1e-12) and d.lam <= worst
    assert d.W0 == pytest.approx(1.0, rel=1e-9) and d.W0 >= 1.0  # sup of x(0)^2
    t_entry = math.log(1.0 / r**2) / d.lam
    assert t_entry <= d.entry_time(r) <= t_entry * (1 + 1e-9)
    doc = reach_json(res, problem, problem.reference("still"))
    assert doc["decay"]["proved"] and doc["decay"]["lambda"] == d.lam
    assert doc["settling_time"]["method"].startswith("decay")
    assert doc["settling_time"]["T_entry"] == res.tube.t_entry == d.entry_time(r)
    assert res.tube.t_entry < math.log(1.0 / r**2) / (1 - sigma) / 3
    # the loop itself: |x| shrinks by 1 - k tau* per event, tau* = c / (k (L1 + c))
    x0 = np.array([[1.0], [0.75], [0.5]])
    ro = simulate(problem, "still", x0, np.zeros(3), EngineConfig(horizon=4.0, trace_length=400))
    for j in range(3):
        m = int(ro.trace_count[j])
        t, s_ = ro.trace_t[j, :m], ro.trace_xt[j, :m]
        assert np.all(s_**2 <= d.bound_at(t, r)), j
        w = np.clip(np.searchsorted(res.tube.t_hi, t, side="left"), 0, len(res.tube.t_hi) - 1)
        assert np.all(s_ <= res.tube.xt_norm_hi[w]), j
    entry = np.asarray(ro.t_first_entry)
    assert np.all(np.isfinite(entry)) and np.all(entry <= d.entry_time(r))


@pytest.fixture(scope="module")
def decay():
    ref = SPRING.reference("case1")
    region = SMALL.validated(2)
    _, _, rate, V_bar, _, _ = event_set_data(SPRING, ref, region)
    plan = plan_decay(SPRING, ref, region, rate, V_bar)
    cover, _ = first_cover(SPRING, ref, V_bar, plan.theta_lo, plan.theta_hi,
                           default_per_axis(2), THETA_CELL)
    return plan, decay_rate(SPRING, ref, plan, cover, V_bar, rate, phase_hi=region.phase_hi)


def _sector_gain() -> float:
    """``k``: ``|du| <= sigma alpha3 / beta = sigma a s / (2 ||P B||)`` (quadratic data)."""
    P = np.asarray(SPRING.lyapunov.P)
    return float(SPRING.sigma) * SPRING.lyapunov.a / (2.0 * np.linalg.norm(P @ B))


def _worst_rate(S, k) -> float:
    """``min over directions x of -(2 x.S A~ x + 2 |B.S x| k ||x||) / x.S x``."""
    A_cl = A + np.outer(B, [-20.0, -20.0])
    th = np.linspace(0.0, 2 * math.pi, 200001)
    X = np.stack([np.cos(th), np.sin(th)])
    SX = S @ X
    num = 2 * np.sum(SX * (A_cl @ X), 0) + 2 * np.abs(B @ SX) * k
    return float(np.min(-num / np.sum(X * SX, 0)))


# slow: the spring's proof takes minutes (millions of boxes); the integrator's above is quick
@pytest.mark.slow
def test_the_proved_rate_is_below_the_closed_form_and_near_the_best_quadratic(decay):
    from scipy.optimize import minimize

    plan, d = decay
    k = _sector_gain()
    assert d.proved, d.why
    exact = _worst_rate(d.S, k)
    assert any(d.lam == pytest.approx(f * plan.sampled, rel=1e-12) for f in FRACTIONS)
    assert d.lam <= exact  # a proof of more than the closed form would be unsound
    # the cover's box centres sample the directions: at or above the worst, within 5 %
    assert exact <= plan.sampled <= exact * 1.05

    def neg(p):
        S = np.array([[1.0, p[0]], [p[0], p[1]]])
        return 1e9 if np.linalg.eigvalsh(S)[0] <= 0 else -_worst_rate(S, k)

    best = max(-minimize(neg, p0, method="Nelder-Mead").fun
               for p0 in ([0.0, 1.0], [0.06, 0.1], [0.025, 0.025]))
    assert exact >= 0.97 * best  # the chosen S is (nearly) the best quadratic
    assert exact > 5 * (1 - SPRING.sigma) * SPRING.lyapunov.a / np.linalg.eigvalsh(
        np.asarray(SPRING.lyapunov.P))[-1]  # far above V's own (A1) rate


@pytest.mark.slow
def test_simulated_trajectories_stay_under_the_bound_and_enter_by_its_time(decay):
    _, d = decay
    rng = np.random.default_rng(3)
    x0 = rng.uniform(SMALL.x0_lo, SMALL.x0_hi, (16, 2))
    x0[:4] = [[4.5, 4.5], [4.5, 5.0], [5.0, 4.5], [5.0, 5.0]]
    phases = rng.uniform(SMALL.phase_lo, SMALL.phase_hi, 16)
    ro = simulate(SPRING, "case1", x0, phases, EngineConfig(horizon=9.0, trace_length=12000))
    r = float(SPRING.r)
    for j in range(len(x0)):
        m = int(ro.trace_count[j])
        t, s = ro.trace_t[j, :m], ro.trace_xt[j, :m]
        assert np.all(s <= np.sqrt(d.bound_at(t, r) / d.eig_lo)), j
    entry = np.asarray(ro.t_first_entry)
    assert np.all(np.isfinite(entry)) and np.all(entry <= d.entry_time(r))
    assert d.entry_time(r) < 0.2 * 329.0  # V's (A1) rate gives about 330 s here


def test_the_input_direction_is_used_only_where_f_u_is_proved_constant():
    U, eps = _input_basis(SPRING, SPRING.reference("case1"), 10.0)
    np.testing.assert_allclose(np.abs(U), [[0.0], [1.0]], atol=1e-15)
    assert 0 < eps <= 1e-12

    def plant(x, u):  # the input's gain depends on the state: no constant direction
        return SPRING.plant(x, u * (1.0 + 0.1 * x[0] ** 2))

    assert _input_basis(SPRING.replace(plant=plant), SPRING.reference("case1"), 10.0) is None
