"""L(R) of eqn:lip_gamma: certified bounds against closed forms, planted faults replayed.

The closed forms are derived here, independently of the tool: for the spring,
``d gamma / d xi = [k1 + 3 X^2, k2, 3 X^2, 1, 1]`` with ``X = xt1 + xd1``, and ``f`` is affine in
``u`` with ``B = [0; 1]``, so the minimal ``L_j`` on a set is ``sup |d gamma / d xi_j|``. On
``S(R) = {xt^T P xt <= lambda_max(P) R^2} x W`` the range of ``xt1`` is ``+-e1`` with
``e1 = sqrt(lambda_max(P) R^2 (P^-1)_11)``, and ``X`` ranges over ``[xd1_min - e1, xd1_max + e1]``
(``xd1`` in ``[-d, d]`` for the ball ``W``, the box's range for the box ``W``). ``P`` comes from
scipy's Lyapunov solver.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.linalg import solve_continuous_lyapunov

import etverify  # noqa: F401
from etverify.bounds import (
    check_lipschitz_claim,
    lipschitz_bracket,
    lipschitz_verdict,
    replay_counterexample,
)
from etverify.problem import load_problem

K1, K2 = -20.0, -20.0
A_T = np.array([[0.0, 1.0], [K1, K2 - 1.0]])
P_REF = solve_continuous_lyapunov(A_T.T, -np.eye(2))  # A~^T P + P A~ = -I
LAM = np.linalg.eigvalsh(P_REF)
MU_RATIO = math.sqrt(LAM[-1] / LAM[0])


@pytest.fixture(scope="module")
def spring():
    return load_problem("spring")


def _d_ref(ref):
    lo, hi = (np.asarray(b) for b in ref.bounds)
    return math.sqrt(float(np.sum(np.maximum(lo**2, hi**2))))


def exact_spring_L(ref, R, kind):
    e1 = math.sqrt(LAM[-1] * R**2 * np.linalg.inv(P_REF)[0, 0])
    if kind == "ball":
        d = _d_ref(ref)
        x_lo, x_hi = -d - e1, d + e1
    else:
        x_lo, x_hi = ref.bounds[0][0] - e1, ref.bounds[1][0] + e1
    cands = [abs(K1 + 3 * x_lo**2), abs(K1 + 3 * x_hi**2)]
    if x_lo <= 0 <= x_hi:
        cands.append(abs(K1))
    elif x_lo > 0 and K1 < 0 and 3 * x_lo**2 <= -K1 <= 3 * x_hi**2:
        cands.append(0.0)
    L1 = max(cands)
    L3 = 3 * max(x_lo**2, x_hi**2)
    return np.array([L1, abs(K2), L3, 1.0, 1.0])


def paper_L(R, d1=2.5):
    mu = MU_RATIO * R
    c = 3 * (mu + d1) ** 2
    return np.array([c + abs(K1), abs(K2), c, 1.0, 1.0])


@pytest.mark.parametrize("case", ["case1", "case2"])
@pytest.mark.parametrize("kind", ["ball", "box"])
@pytest.mark.parametrize("R", [0.0154, 0.3, 4.43])
def test_spring_certified_brackets_exact_supremum(spring, case, kind, R):
    ref = spring.references[case]
    br = lipschitz_bracket(spring, ref, R, reference_set=kind, rtol=1e-2, n_samples=400)
    exact = exact_spring_L(ref, R, kind)
    assert np.all(br.sampled <= br.certified)
    assert np.all(br.certified >= exact), (br.certified, exact)
    assert np.all(br.sampled <= exact * (1 + 1e-12))
    # the branch and bound stops within its tolerance of the sampled value
    assert np.all(br.certified <= exact * (1 + 1e-2) + 1e-9)
    assert np.all(br.certified <= paper_L(R))
    v = lipschitz_verdict(spring, ref, br)
    assert v.status == "VERIFIED"


_FAULTS: dict = {}


def _memo(fn):
    """One faulted problem per kind (its compiled kernels are cached by identity)."""

    def wrapped(spring):
        if fn.__name__ not in _FAULTS:
            _FAULTS[fn.__name__] = fn(spring)
        return _FAULTS[fn.__name__]

    return wrapped


@_memo
def _fault_cubic2(spring):
    lyap = spring.lyapunov

    def L(R):
        c = 2.0 * (lyap.mu(R) + 2.5) ** 2
        one = jnp.ones_like(c)
        return jnp.stack([c + 20.0, 20.0 * one, c, one, one])

    return spring.replace(lipschitz=L), lambda R: np.array(
        [2 * (MU_RATIO * R + 2.5) ** 2 + 20, 20, 2 * (MU_RATIO * R + 2.5) ** 2, 1, 1])


@_memo
def _fault_no_k1(spring):
    lyap = spring.lyapunov

    def L(R):
        c = 3.0 * (lyap.mu(R) + 2.5) ** 2
        one = jnp.ones_like(c)
        return jnp.stack([c, 20.0 * one, c, one, one])

    return spring.replace(lipschitz=L), lambda R: np.array(
        [3 * (MU_RATIO * R + 2.5) ** 2, 20, 3 * (MU_RATIO * R + 2.5) ** 2, 1, 1])


def _gamma_ref(xi):
    xt1, xt2, xd1, xd2, v = xi
    return K1 * xt1 + K2 * xt2 + v + (xt1 + xd1) ** 3 + xd2


def _replay_independently(pair, ref, L_ref):
    """Both points in S(R) (scipy P, box d) and |gamma(xi+e) - gamma(xi)| > L^T |e|."""
    xi, xi2, R = np.asarray(pair["xi"]), np.asarray(pair["xi_e"]), pair["R"]
    a2 = LAM[-1] * R**2
    d = _d_ref(ref)
    for p in (xi, xi2):
        assert p[:2] @ P_REF @ p[:2] <= a2 * (1 + 1e-9)
        assert np.linalg.norm(p[2:]) <= d * (1 + 1e-9)
    # f(x, u) - f(x, u') = B (u - u'), ||B|| = 1
    lhs = abs(_gamma_ref(xi2) - _gamma_ref(xi))
    rhs = float(L_ref(R) @ np.abs(xi2 - xi))
    return lhs, rhs


@pytest.mark.parametrize("fault,R", [("cubic2", 0.0154), ("no_k1", 0.005)])
def test_planted_faults_are_falsified_with_replayable_pairs(spring, fault, R):
    make = _fault_cubic2 if fault == "cubic2" else _fault_no_k1
    bad, L_ref = make(spring)
    ref = spring.references["case1"]
    br = lipschitz_bracket(bad, ref, R, n_samples=400)
    v = lipschitz_verdict(bad, ref, br)
    assert v.status == "FALSIFIED"
    pair = v.evidence["counterexample"]
    replay = replay_counterexample(bad, ref, pair)
    assert replay["inside"] and replay["violated"]
    lhs, rhs = _replay_independently(pair, ref, L_ref)
    assert lhs > rhs * (1 + 1e-6), (lhs, rhs)


def test_claim_checked_over_radii_catches_small_radius_fault(spring):
    """L without |k1| holds at R = r but not below 0.0127: the radius sweep finds it."""
    bad, L_ref = _fault_no_k1(spring)
    ref = spring.references["case1"]
    R0 = 4.43
    at_R0 = lipschitz_verdict(bad, ref, lipschitz_bracket(bad, ref, R0, n_samples=300))
    assert at_R0.status == "VERIFIED"
    v, _parts = check_lipschitz_claim(bad, ref, list(np.geomspace(1e-3 * R0, R0, 5)),
                                     n_samples=300)
    assert v.status == "FALSIFIED"
    lhs, rhs = _replay_independently(v.evidence["counterexample"], ref, L_ref)
    assert lhs > rhs


@pytest.mark.parametrize("fault", [None, "no_k1"])
def test_deciding_small_radii_gives_the_full_brackets_verdicts(spring, fault):
    """``decide_radii(bracket_all=False)`` (what ``etverify bounds`` runs) refines the smaller
    radii only as far as the claim needs: the same verdicts as bracketing every radius (a
    planted fault below 0.0127 still FALSIFIED, with a pair that replays independently), the
    largest radius' bracket unchanged, and elsewhere a certified bound that still lies above
    the closed-form supremum."""
    from etverify.bounds._lipschitz_verdict import decide_radii

    problem, L_ref = (spring, None) if fault is None else _fault_no_k1(spring)
    ref = spring.references["case1"]
    radii = list(np.geomspace(1e-3 * 4.43, 4.43, 5))
    full, full_parts = decide_radii(problem, ref, radii, reference_set="box", n_samples=300,
                                    top_samples=300)
    fast, fast_parts = decide_radii(problem, ref, radii, reference_set="box", n_samples=300,
                                    top_samples=300, bracket_all=False)
    assert [p.status for p in fast_parts] == [p.status for p in full_parts]
    assert fast.status == full.status == ("VERIFIED" if fault is None else "FALSIFIED")
    np.testing.assert_array_equal(fast_parts[-1].evidence["L_certified"],
                                  full_parts[-1].evidence["L_certified"])
    for R, part in zip(radii, fast_parts):
        exact = exact_spring_L(ref, R, "box")
        assert np.all(np.asarray(part.evidence["L_certified"]) >= exact * (1 - 1e-9))
    if fault is not None:
        lhs, rhs = _replay_independently(fast.evidence["counterexample"], ref, L_ref)
        assert lhs > rhs


def test_pendulum_claim_verified_and_closed_form():
    """Pendulum: d gamma/d xt1 = k1 + a cos(X), so L1 = |k1| - a cos(X_max) for X_max < pi."""
    p = load_problem("pendulum")
    ref = p.references["sine"]
    R = 0.5
    br = lipschitz_bracket(p, ref, R, n_samples=400)
    a_, b_, k1, k2 = 1.0, 0.5, -10.0, -6.0
    At = np.array([[0.0, 1.0], [k1, k2]])
    P = solve_continuous_lyapunov(At.T, -np.eye(2))
    lam = np.linalg.eigvalsh(P)
    e1 = math.sqrt(lam[-1] * R**2 * np.linalg.inv(P)[0, 0])
    d = _d_ref(ref)
    x_max = e1 + d
    assert x_max < math.pi
    exact = np.array([abs(k1 + a_ * math.cos(x_max)), abs(k2 + b_), a_, b_, 1.0])
    assert np.all(br.certified >= exact)
    assert np.all(br.certified <= exact * (1 + 1e-2) + 1e-9)
    assert lipschitz_verdict(p, ref, br).status == "VERIFIED"


def test_random_pair_search_finds_a_violation_independently(spring):
    """The pair search (no gradients) also breaks the cubic-2 claim at R = r."""
    from etverify.bounds import pair_search

    bad, L_ref = _fault_cubic2(spring)
    ref = spring.references["case1"]
    br = lipschitz_bracket(bad, ref, 0.0154, n_samples=1000)
    pair = pair_search(bad, br, L_ref(0.0154))
    assert pair is not None
    lhs, rhs = _replay_independently(pair, ref, L_ref)
    assert lhs > rhs
    # and none against the valid claim
    assert pair_search(spring, br, np.asarray(spring.lipschitz(0.0154))) is None


def test_ascent_climbs_from_random_points_to_the_closed_form_supremum(spring):
    """The local ascent (forward differences of the point kernel) from random points of
    S(R) climbs to near the corner where ``|d gamma / d xd1| = 3 X^2`` is largest (the closed
    form above), and stays in S(R)."""
    from etverify.bounds._lipschitz import _ascend, _projector
    from etverify.bounds._sets import covered_set, inside_fn

    ref = spring.references["case1"]
    R, n = 0.3, spring.n
    cover = covered_set(spring, ref, R, "box")
    inside = inside_fn(spring, cover)
    rng = np.random.default_rng(3)
    pts = rng.uniform(cover.lo, cover.hi, (4000, len(cover.lo)))
    pts = pts[np.asarray(inside(pts))][:300]
    climbed = _ascend(spring, cover, pts, _projector(spring, cover), n_start=6,
                      iterations=200)
    assert np.all(np.asarray(inside(climbed)))
    col3 = lambda z: 3.0 * (z[:, 0] + z[:, n]) ** 2  # noqa: E731
    exact = exact_spring_L(ref, R, "box")[2]
    start_best = col3(pts).max()
    assert start_best < exact * (1 - 1e-3)  # random points miss the corner
    best = col3(climbed).max()
    assert best <= exact * (1 + 1e-12)
    # within 0.5 % (it stops at 16.552 of 16.582 here: the corner lies on the curved
    # boundary V = alpha2(R), where the projected steps shrink), well above the start
    assert best >= exact * (1 - 5e-3), (best, exact)
    assert exact - best < 0.1 * (exact - start_best), (best, start_best, exact)


def test_x_coordinates_split_only_where_the_jacobian_uses_them(spring):
    """The branch and bound keeps ``x = xt + xd`` as a box only when ``d/dzeta f(x, gamma)``
    depends on it (data flow over the jaxpr): the spring's constant input matrix makes it a
    point; an input gain ``1 + 0.5 sin(x1)`` keeps the box, and the certified bound still lies
    above the Jacobian column norms at points of S(R) computed here by jax.jacfwd."""
    from etverify.bounds._lipschitz import _jacobian_uses_x, x_box
    from etverify.bounds._sets import covered_set, inside_fn

    ref = spring.references["case1"]
    lo, hi = x_box(spring, covered_set(spring, ref, 1.0, "box"))
    assert not _jacobian_uses_x(spring) and np.array_equal(lo, hi)

    def plant(x, u):
        return jnp.array([x[1], -x[1] - x[0] ** 3 + (1.0 + 0.5 * jnp.sin(x[0])) * u[0]])

    gained = spring.replace(plant=plant)
    cover = covered_set(gained, ref, 1.0, "box")
    lo, hi = x_box(gained, cover)
    assert _jacobian_uses_x(gained) and np.all(hi > lo)
    br = lipschitz_bracket(gained, ref, 1.0, reference_set="box", n_samples=300,
                           max_boxes=20_000)
    rng = np.random.default_rng(0)
    pts = rng.uniform(cover.lo, cover.hi, (20000, len(cover.lo)))
    pts = pts[np.asarray(inside_fn(gained, cover)(pts))]

    def col_norms(z):
        x = z[:2] + z[2:4]
        J = jax.jacfwd(lambda zeta: plant(x, jnp.atleast_1d(spring.controller(zeta))))(z)
        return jnp.sqrt(jnp.sum(J ** 2, axis=0))

    sampled = np.asarray(jax.vmap(col_norms)(jnp.asarray(pts))).max(axis=0)
    assert np.all(br.certified >= sampled)
