"""Verdicts of the L(R) claim on the trajectory reference set (``bounds``' default), on a
user's 2-state polynomial problem (tests/user_problems/poly_orbit.py): the reference runs on
the unit circle, ``gamma`` cancels ``x1^2 x2``.

- A claim valid on the orbit's convex hull but not on the boxes that enclose the orbit from
  outside is never FALSIFIED (it was, with a "counterexample" 0.05-0.3 off the orbit), and
  ``L_sampled`` stays below the orbit's true supremum.
- A claim equal to the supremum at the edge of ``S(R)`` is VERIFIED; 1e-6 below it is
  FALSIFIED with a pair at true reference states, replayed here in mpmath.
- The trajectory set's box lies inside the reference box and the ball's box, and a claim the
  box set verifies is verified on it too.

Independent of the tool: ``P`` from scipy's Lyapunov solver, the suprema from their closed
forms (the problem's docstring), the reference's states from ``cos``/``sin`` in mpmath.
"""

from __future__ import annotations

import math
from fractions import Fraction

import mpmath
import numpy as np
import pytest
from scipy.linalg import solve_continuous_lyapunov

import etverify  # noqa: F401
from etverify.bounds._lipschitz_verdict import lipschitz_claim_verdict, replay_counterexample
from etverify.bounds._sets import covered_set, sample_trajectory, xt_half_widths
from tests.user_problems import poly_orbit as po

R = 0.02
K = np.array([-2.0, -3.0])
A_CL = np.array([[0.0, 1.0], [K[0], K[1]]])
P_REF = solve_continuous_lyapunov(A_CL.T, -np.eye(2))
LAM = np.linalg.eigvalsh(P_REF)
H1 = math.sqrt(LAM[-1] * np.linalg.inv(P_REF)[0, 0])
RHO2 = (1 + math.sqrt(LAM[-1] / LAM[0]) * R) ** 2  # the hull claim's L3: |x|^2 <= rho^2
EXACT_L4 = (H1 * R + 1) ** 2  # sup of x1^2 on S(R), at xt on the ellipsoid's edge, t = 0


def _state_mp(t):
    t = mpmath.mpf(t)
    return [mpmath.cos(t), -mpmath.sin(t), -mpmath.cos(t)]


def _gamma_mp(xt, w):
    x1, x2 = xt[0] + w[0], xt[1] + w[1]
    return K[0] * xt[0] + K[1] * xt[1] - x1 ** 2 * x2 + w[2]


def _in_S(xt):
    xt = np.asarray(xt, np.float64)
    return float(xt @ P_REF @ xt) <= LAM[-1] * R ** 2 * (1 + 1e-12)


# ------------------------------------------------------------------ fast: sets and samples


def test_problem_data_match_scipy():
    assert np.allclose(np.asarray(po.LYAPUNOV.P), P_REF, rtol=1e-12, atol=1e-14)
    assert po.H1 == pytest.approx(H1, rel=1e-12)


def test_box_half_widths_are_tight_and_sound():
    """``h_j >= sqrt(alpha2(R) (P^-1)_jj)`` exactly, and within a few ulps of it (not a pad
    of 1e-9 relative, which put an exact claim at the edge of S(R) out of reach)."""
    hw = xt_half_widths(po.LYAPUNOV, R)
    a2 = LAM[-1] * R ** 2
    P = np.asarray(po.LYAPUNOV.P, np.float64)
    det = Fraction(P[0, 0]) * Fraction(P[1, 1]) - Fraction(P[0, 1]) * Fraction(P[1, 0])
    inv_diag = [Fraction(P[1, 1]) / det, Fraction(P[0, 0]) / det]
    for j in range(2):
        exact = math.sqrt(a2 * float(inv_diag[j]))
        # sound against alpha2's upper end (>= the float a2 here) and the exact inverse
        assert Fraction(float(hw[j])) ** 2 >= Fraction(a2) * inv_diag[j] * (1 - 1e-15)
        assert hw[j] <= exact * (1 + 1e-14)


@pytest.mark.slow
def test_trajectory_set_lies_inside_the_box_and_the_ball():
    ref = po.CIRCLE
    traj = covered_set(po.HULL, ref, R, "trajectory")
    box = covered_set(po.HULL, ref, R, "box")
    ball = covered_set(po.HULL, ref, R, "ball")
    for outer in (box, ball):
        assert np.all(traj.lo >= outer.lo) and np.all(traj.hi <= outer.hi)


@pytest.mark.slow
def test_trajectory_samples_are_true_reference_states():
    cover = covered_set(po.HULL, po.CIRCLE, R, "trajectory")
    pts, times = sample_trajectory(po.HULL, cover, 300, seed=3)
    assert len(pts) > 300 and len(times) == len(pts)
    t0, t1 = 0.0, 2 * math.pi + 20.0
    assert np.all((times >= t0) & (times <= t1))
    want = np.stack([np.cos(times), -np.sin(times), -np.cos(times)], 1)
    assert np.max(np.abs(pts[:, 2:] - want)) <= 1e-14
    assert all(_in_S(p[:2]) for p in pts[::7])


@pytest.mark.slow
def test_a_pair_off_the_orbit_does_not_replay():
    """The kind of pair the enclosure gave (``xd`` inside a time-cell box, 0.05 off the
    circle): it breaks the hull claim, but its points are not states of the problem."""
    t = 0.8
    w_off = np.array([math.cos(t) + 0.05, -math.sin(t) - 0.05, -math.cos(t)])
    xi = np.concatenate([[0.0, 0.0], w_off])
    xi_e = xi.copy()
    xi_e[2] += 0.01
    pair = {"R": R, "reference_set": "trajectory", "xi": xi.tolist(), "xi_e": xi_e.tolist(),
            "t": t, "t_e": t}
    rep = replay_counterexample(po.HULL, po.CIRCLE, pair)
    assert rep["lhs"] > rep["rhs"]  # a violation of the claim, off the orbit ...
    assert not rep["inside"] and not rep["violated"]  # ... so no counterexample


# --------------------------------------------------------------- slow: the verdicts


@pytest.fixture(scope="module")
def hull_verdict():
    return lipschitz_claim_verdict(po.HULL, po.CIRCLE, R, R, budget_s=5)


@pytest.mark.slow
def test_hull_claim_is_never_falsified_and_its_sampled_values_are_true(hull_verdict):
    v = hull_verdict
    assert v.status != "FALSIFIED", v.evidence.get("counterexample")
    assert v.status == "UNKNOWN"
    per = v.evidence["per_radius"][0]
    sampled = np.asarray(per["L_sampled"])
    # every sampled value is attained at a true state: below the orbit's supremum, which
    # the hull claim bounds (L1, L3) or equals (L2, L4, L5)
    assert sampled[2] <= RHO2 and sampled[0] <= 2 + RHO2
    assert sampled[3] <= EXACT_L4 * (1 + 1e-15)
    # a dense grid of true states (t, xt on the ellipse) reaches nearly as far
    th = np.linspace(0, 2 * np.pi, 721)
    L = np.linalg.cholesky(P_REF)
    circ = np.stack([np.cos(th), np.sin(th)], 1) * math.sqrt(LAM[-1]) * R
    xts = np.linalg.solve(L.T, circ.T).T  # the ellipse xt^T P xt = lambda_max R^2
    x1 = xts[:, None, 0] + np.cos(th)[None, :]
    x2 = xts[:, None, 1] - np.sin(th)[None, :]
    assert sampled[2] >= np.max(np.abs(2 * x1 * x2)) * (1 - 1e-3)
    open_ = {u["component"]: u for u in v.evidence["undecided"]}
    assert set(open_) == {1, 3}
    for u in open_.values():
        assert "exceeded only in the enclosure" in u["reason"]
        assert u["sampled"] <= u["claimed"] < u["certified"]


@pytest.mark.slow
def test_exact_components_at_the_edge_of_S_are_verified(hull_verdict):
    per = hull_verdict.evidence["per_radius"][0]
    assert per["L_claimed"][3] == pytest.approx(EXACT_L4, rel=1e-15)
    assert not {2, 4} & {u["component"] for u in hull_verdict.evidence["undecided"]}
    for j in (1, 3):  # certified within the rounding tolerance of the exact claim
        assert per["L_certified"][j] <= per["L_claimed"][j] * (1 + 1e-12)


@pytest.mark.slow
def test_box_claim_verified_on_the_box_is_verified_on_the_trajectory_set():
    on_box = lipschitz_claim_verdict(po.BOX, po.CIRCLE, R, R, budget_s=10,
                                     reference_set="box")
    on_traj = lipschitz_claim_verdict(po.BOX, po.CIRCLE, R, R, budget_s=10)
    assert on_box.status == "VERIFIED", on_box.evidence["undecided"]
    assert on_traj.status == "VERIFIED", on_traj.evidence["undecided"]
    c_box = np.asarray(on_box.evidence["per_radius"][0]["L_certified"])
    c_traj = np.asarray(on_traj.evidence["per_radius"][0]["L_certified"])
    assert np.all(c_traj <= c_box * (1 + 1e-12))


@pytest.mark.slow
def test_claim_just_below_the_edge_supremum_is_falsified_at_true_states():
    v = lipschitz_claim_verdict(po.EXACT_LOW, po.CIRCLE, R, R, budget_s=5)
    assert v.status == "FALSIFIED"
    ce = v.evidence["counterexample"]
    assert ce["component"] == 3 and ce["coordinate"] == "xd2"
    mpmath.mp.dps = 40
    a = [mpmath.mpf(x) for x in ce["xi"]]
    b = [mpmath.mpf(x) for x in ce["xi_e"]]
    wa, wb = _state_mp(ce["t"]), _state_mp(ce["t_e"])
    for got, want in ((a[2:], wa), (b[2:], wb)):  # true states at the pair's times
        assert max(abs(g - w) for g, w in zip(got, want)) <= 1e-15
    assert _in_S(ce["xi"][:2]) and _in_S(ce["xi_e"][:2])
    assert 0.0 <= ce["t"] <= 2 * math.pi + 20 and 0.0 <= ce["t_e"] <= 2 * math.pi + 20
    # f = [x2, phi(x) + u]: lhs of eqn:lip_gamma is |gamma(xi_e) - gamma(xi)|, with the
    # states recomputed from the times
    lhs = abs(_gamma_mp(b[:2], wb) - _gamma_mp(a[:2], wa))
    Rm = mpmath.mpf(R)
    X1 = mpmath.sqrt(mpmath.mpf(LAM[-1]) * mpmath.mpf(np.linalg.inv(P_REF)[0, 0])) * Rm + 1
    rho2 = (1 + mpmath.sqrt(mpmath.mpf(LAM[-1]) / mpmath.mpf(LAM[0])) * Rm) ** 2
    L = [2 + rho2, 3 + X1 ** 2, rho2, X1 ** 2 * (1 - mpmath.mpf("1e-6")), 1]
    e = [b[j] - a[j] for j in range(2)] + [wb[j] - wa[j] for j in range(3)]
    rhs = sum(L[j] * abs(e[j]) for j in range(5))
    assert lhs > rhs
    assert replay_counterexample(po.EXACT_LOW, po.CIRCLE, ce)["violated"]


@pytest.mark.slow
def test_a_box_cap_is_named_as_the_stop_reason_not_the_budget(monkeypatch):
    """The refinement stopped by its cap on box evaluations long before the budget: the
    reason names the cap and what raises it (it said "undecided within the budget")."""
    import jax.numpy as jnp

    from etverify.bounds import _lipschitz_verdict as lv

    def lipschitz(Rv):  # L1 between the sampled and the first certified bound on the box
        return po.box_claim(Rv) * jnp.asarray([4.12 / 4.15044, 1, 1, 1, 1])

    p = po.BOX.replace(lipschitz=lipschitz)
    monkeypatch.setattr(lv, "MIN_BOXES", 64)
    monkeypatch.setattr(lv, "MAX_BOXES", 64)
    t0 = __import__("time").perf_counter()
    v = lv.lipschitz_claim_verdict(p, po.CIRCLE, R, R, budget_s=240, reference_set="box")
    assert __import__("time").perf_counter() - t0 < 200
    assert v.status == "UNKNOWN"
    (u,) = v.evidence["undecided"]
    assert u["component"] == 1
    assert "cap of 64 box evaluations" in u["reason"] and "raise --budget" in u["reason"]
    assert "within the budget" not in u["reason"]
