"""Constants and T bounds of Theorems 1-3 against the spring's closed forms and the paper.

Closed forms (derived here): with ``gamma`` cancelling the cubic, the continuous closed loop is
``xt' = A~ xt`` exactly, so ``P1 = ||A~||_2``, ``P2 = 0``; ``f_r = [xd2; v]`` so
``sup ||f_r|| = sqrt(xd2_max^2 + v_max^2)``; ``sigma alpha3(s)/beta(s) = sigma a s / (2 ||PB||)``
is increasing, so ``Delta_r^{mu0} = sigma a r / (2 ||PB||)`` and Theorem 3's condition
``Delta_r > J_v ||M||`` gives ``r_min = 2 ||PB|| J_v ||M|| / (sigma a)``.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.linalg import solve_continuous_lyapunov

import etverify  # noqa: F401
from etverify.bounds import (
    certified_lipschitz_table,
    compute_constants,
    decrease_check,
    delta_min,
    initial_radius,
    smallest_admissible_r,
    theorem1_T,
    theorem2_T,
    theorem3_T,
)
from etverify.problem import load_problem
from etverify.problem.spring import make_spring

A_T = np.array([[0.0, 1.0], [-20.0, -21.0]])
P = solve_continuous_lyapunov(A_T.T, -np.eye(2))
PB = float(np.linalg.norm(P @ np.array([0.0, 1.0])))
LAM = np.linalg.eigvalsh(P)
SIGMA, A_MIN = 0.95, 1.0


@pytest.fixture(scope="module")
def spring():
    return load_problem("spring")


@pytest.fixture(scope="module")
def consts(spring):
    return {case: compute_constants(spring, spring.references[case])
            for case in ("case1", "case2")}


def test_delta_is_certified_minimum(spring):
    mu0 = 28.7
    got = delta_min(spring, spring.r, mu0)
    exact = SIGMA * A_MIN * spring.r / (2 * PB)
    assert got.value <= exact <= got.sampled * (1 + 1e-12)
    assert got.value >= exact * (1 - 1e-5)


def test_constants_match_closed_forms(spring, consts):
    for case, k in consts.items():
        ref = spring.references[case]
        norm_At = np.linalg.norm(A_T, 2)
        assert norm_At <= k.P1.value <= norm_At * 1.02
        assert k.P2.sampled <= 1e-9 and k.P2.value >= 0
        # P2 is resolved to 1% of P1 mu0 / d: its share of P0 is small
        assert k.P2.value * k.d <= 0.011 * k.P1.sampled * k.mu0
        lo, hi = (np.asarray(b) for b in ref.bounds)
        fr = math.sqrt(max(lo[1] ** 2, hi[1] ** 2) + max(lo[2] ** 2, hi[2] ** 2))
        assert fr <= k.P3d.value <= fr * (1 + 1e-3)
        x0 = spring.x0
        xd0 = np.asarray(ref.initial(0.0)[0])
        R0 = np.linalg.norm(x0 - xd0)
        assert k.R0 >= R0 and k.R0 <= R0 * (1 + 1e-12)
        assert k.mu0 >= math.sqrt(LAM[1] / LAM[0]) * R0 * (1 - 1e-12)
        assert k.g0 == 0.0
    assert consts["case1"].c.value >= 1.0 and consts["case1"].c.value <= 1.0 + 1e-3
    assert consts["case2"].c.value == 0.0


def test_theorem1_case1_reproduces_paper_and_closed_form(consts):
    k = consts["case1"]
    T = theorem1_T(k)["T"]
    assert abs(T - 6e-8) <= 0.05 * 6e-8, T
    # closed form with the exact constants: the tool's T is a lower bound of it, and close
    Delta = SIGMA * A_MIN * k.r / (2 * PB)
    P0 = np.linalg.norm(A_T, 2) * k.mu0 + math.sqrt(2.0)
    T_exact = math.log1p(Delta / (P0 + 1.0)) / np.linalg.norm(k.L0)
    assert T <= T_exact and T >= 0.97 * T_exact


def test_theorem3_case2_reproduces_paper(consts):
    k = consts["case2"]
    res = theorem3_T(k, 2)
    assert res["feasible"]
    assert abs(res["T"] - 3e-8) <= 0.05 * 3e-8, res
    Delta = SIGMA * A_MIN * k.r / (2 * PB)
    assert res["N"] == math.floor(Delta / 0.1) or res["N"] == math.floor(Delta / 0.1) - 1
    # Theorem 2 needs Delta > 2 d_v ||M|| = 2: infeasible at r = 0.0154
    assert not theorem2_T(k, 2)["feasible"]


def test_smallest_admissible_r_case2(spring):
    ref = spring.references["case2"]
    res = smallest_admissible_r(spring, ref, theorem=3)
    exact = 2 * PB * 0.1 * 1.0 / (SIGMA * A_MIN)
    assert res["r_min"] >= exact * (1 - 1e-9)
    assert res["r_min"] <= exact * (1 + 1e-4)
    assert abs(res["r_min"] - 0.0075) <= 0.02 * 0.0075


def test_theorem3_infeasible_below_r_min(spring, consts):
    """With r = 0.005 < r_min, Delta_r^{mu0} < J_v ||M||: Theorem 3 gives no bound."""
    bad = make_spring(r=0.005)
    k = consts["case2"]
    k_bad = dataclasses.replace(k, r=0.005, Delta=delta_min(bad, 0.005, k.mu0))
    assert k_bad.Delta.value < 0.1
    res = theorem3_T(k_bad, 2)
    assert not res["feasible"] and res["T"] is None


@pytest.mark.slow
def test_certified_table_is_monotone_sound_and_traceable(spring):
    ref = spring.references["case1"]
    table = certified_lipschitz_table(spring, ref, R_max=4.5, n_grid=6, R_min=0.01)
    grid = np.asarray(table.grid)
    vals = np.asarray(table.values)
    assert np.all(np.diff(vals, axis=0) >= 0)
    # read at the next grid point above: at R between grid points the row of the upper one
    R = 0.5 * (grid[2] + grid[3])
    np.testing.assert_array_equal(np.asarray(table(R)), vals[3])
    np.testing.assert_array_equal(np.asarray(table(grid[2])), vals[2])
    # pure JAX: jit and vmap
    batched = jax.jit(jax.vmap(table))(jnp.asarray([0.001, R, 4.4]))
    np.testing.assert_array_equal(np.asarray(batched[1]), vals[3])
    # sound: >= the closed-form sup on the box set at R, <= the claim
    e1 = math.sqrt(LAM[-1] * R**2 * np.linalg.inv(P)[0, 0])
    x_hi = ref.bounds[1][0] + e1
    assert vals[3][2] >= 3 * x_hi**2
    assert np.all(vals[3] <= np.asarray(spring.lipschitz(R)) + 1e-9)
    # beyond the grid it falls back to the (larger) claim
    assert np.all(np.asarray(table(10.0)) >= np.asarray(spring.lipschitz(10.0)))


@pytest.mark.slow
def test_decrease_check_falsifies_a_controller_without_cancellation(spring):
    """gamma without the cubic term breaks (A1); the point found is replayed by hand."""
    K = jnp.asarray([-20.0, -20.0])

    def bad_gamma(xi):
        return jnp.reshape(K @ xi[:2] + xi[4] + xi[3], (1,))

    bad = spring.replace(controller=bad_gamma)
    ref = spring.references["case1"]
    v = decrease_check(bad, ref, 1.0, max_boxes=20_000, affine=False)
    assert v.status == "FALSIFIED"
    assert v.evidence["counterexample"]["D_lower"] > 0  # proven at the point, not sampled
    xi = np.asarray(v.evidence["counterexample"]["xi"])
    xt, xd, vv = xi[:2], xi[2:4], xi[4]
    x = xt + xd
    xdot = np.array([x[1], -x[1] - x[0] ** 3 + (-20 * xt[0] - 20 * xt[1] + vv + xd[1])])
    G = xdot - np.array([xd[1], vv])
    D = 2 * xt @ P @ G + A_MIN * (xt @ xt)
    assert D > 0
    assert xt @ P @ xt <= LAM[-1] * 1.0**2


_COMPILES: list = []  # one entry per XLA compilation while a test counts them


def _count_compiles(event, duration, **kw):
    if _COMPILES and event.endswith("backend_compile_duration"):
        _COMPILES.append(kw.get("fun_name", "?"))


jax.monitoring.register_event_duration_secs_listener(_count_compiles)


def _compiled_during(fn):
    """The functions XLA compiled while ``fn()`` ran."""
    _COMPILES[:] = ["counting"]
    try:
        fn()
        return _COMPILES[1:]
    finally:
        _COMPILES.clear()


@pytest.mark.slow  # two (A1) checks with their box searches
def test_decrease_check_again_compiles_nothing(spring):
    """A second (A1) check of the same problem reuses every kernel of the first, the point
    enclosure of a counterexample included; so do the reference's rate bound and R0."""
    from etverify.bounds._constants import input_rate_bound

    def gamma(xi):
        return jnp.reshape(jnp.asarray([-20.0, -20.0]) @ xi[:2] + xi[4] + xi[3], (1,))

    bad = spring.replace(controller=gamma)
    ref = spring.references["case1"]

    def run():
        v = decrease_check(bad, ref, 1.0, max_boxes=5_000, affine=False)
        assert v.status == "FALSIFIED"
        input_rate_bound(ref)
        initial_radius(bad, ref)

    run()
    assert _compiled_during(run) == []


@pytest.mark.slow
def test_decrease_check_spring_is_bracketed(spring):
    """(A1) holds with equality for H = I: the sampled sup is 0 up to rounding."""
    v = decrease_check(spring, spring.references["case1"], 0.5, max_boxes=20_000, affine=False)
    assert v.status in ("UNKNOWN", "VERIFIED")
    assert abs(v.evidence["sup_sampled"]) <= 1e-9
    assert v.evidence["sup_certified"] >= v.evidence["sup_sampled"]


@pytest.mark.slow
def test_decrease_check_does_not_falsify_on_rounding_alone(spring):
    """H = diag(1e-10, 1): D = -(1 - 1e-10) xt2^2 <= 0, zero along xt2 = 0, where its float
    value is rounding noise (~1e-18) above the old margin 1e-9 alpha3(R) (1e-19): the
    enclosure at the best point contains 0, so the verdict is UNKNOWN, not FALSIFIED."""
    from etverify.problem._lyapunov import quadratic_lyapunov
    from etverify.problem.spring import A, B

    lyap = quadratic_lyapunov(A + np.outer(B, [-20.0, -20.0]), np.diag([1e-10, 1.0]), B,
                              field_name="K")
    tiny = spring.replace(name="tiny_H", lyapunov=lyap)
    v = decrease_check(tiny, tiny.references["case1"], 1.0, max_boxes=20_000, affine=False)
    assert v.status == "UNKNOWN"
    ce = v.evidence.get("counterexample")
    if ce is not None:  # a positive float D was found: reported, marked unproven
        assert ce["D"] > 0 and ce["D_lower"] <= 0 and ce["proven"] is False


@pytest.mark.slow
def test_decrease_check_affine_is_tighter(spring):
    ref = spring.references["case1"]
    nat = decrease_check(spring, ref, 4.43, max_boxes=20_000, affine=False)
    aff = decrease_check(spring, ref, 4.43, max_boxes=20_000, affine=True)
    assert aff.evidence["sup_certified"] >= 0.0
    assert aff.evidence["sup_certified"] < 0.5 * nat.evidence["sup_certified"]


def test_initial_radius_is_at_least_r(spring):
    ref = spring.references["case1"]
    assert initial_radius(spring, ref, x0=np.array([np.pi / 3, 1.0])) == spring.r


@pytest.mark.slow
def test_bounds_cli_json_case2_and_planted_fault(tmp_path, capsys):
    """`bounds` end to end: JSON last line with the required keys; a fault file is FALSIFIED."""
    import json

    from etverify.cli import main

    assert main(["bounds", "--problem", "spring", "--reference", "case2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("L_sampled", "L_certified", "L_claimed", "verdict", "T_theorem1", "T_theorem3",
                "r_min"):
        assert key in out
    assert out["T_theorem1"] is None  # v jumps: Theorem 1 does not apply
    assert abs(out["T_theorem3"] - 3e-8) <= 0.05 * 3e-8
    assert abs(out["r_min"] - 0.0075) <= 0.02 * 0.0075
    fault = tmp_path / "fault.py"
    fault.write_text(
        "import jax.numpy as jnp\n"
        "from etverify.problem.spring import make_spring\n"
        "S = make_spring()\n"
        "def L(R):\n"
        "    c = 2.0 * (S.lyapunov.mu(R) + 2.5) ** 2\n"
        "    one = jnp.ones_like(c)\n"
        "    return jnp.stack([c + 20.0, 20.0 * one, c, one, one])\n"
        "BAD = S.replace(lipschitz=L)\n")
    # the fault is planted against the ball W (on the trajectory set the claim holds); exit 1:
    # bounds exits as verify does when something is FALSIFIED
    assert main(["bounds", "--problem", f"{fault}:BAD", "--reference", "case1",
                 "--reference-set", "ball", "--json"]) == 1
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["verdict"] == "FALSIFIED"
    ce = out["counterexample"]
    xi, xi2 = np.asarray(ce["xi"]), np.asarray(ce["xi_e"])
    g = lambda z: -20 * z[0] - 20 * z[1] + z[4] + (z[0] + z[2]) ** 3 + z[3]
    mu = math.sqrt(LAM[1] / LAM[0]) * ce["R"]
    Lb = np.array([2 * (mu + 2.5) ** 2 + 20, 20, 2 * (mu + 2.5) ** 2, 1, 1])
    assert abs(g(xi2) - g(xi)) > Lb @ np.abs(xi2 - xi)


@pytest.mark.slow
def test_constants_drop_their_big_kernels_only_when_asked(spring, consts):
    from etverify import clear_caches

    # only this test's kernels: another test in the same process may have built the same
    # kinds for this controller under other keys (another Lyapunov object, another reference)
    clear_caches()
    ref = spring.references["case1"]
    compute_constants(spring, ref)  # the default keeps them (cached or built again)
    kinds = {key[0] for key in vars(spring.controller)["_etverify_kernels"]}
    assert {"closed_loop", "G0"} <= kinds
    again = compute_constants(spring, ref, keep_kernels=False)
    kinds = {key[0] for key in vars(spring.controller)["_etverify_kernels"]}
    assert not {"closed_loop", "G0"} & kinds
    assert again.to_dict() == consts["case1"].to_dict()


def test_theorem_time_is_never_below_zero():
    """T = log(1 + num / den) / rate rounded down: with an infinite constant (an enclosure
    that did not close: P0 = inf) the quotient is 0, which rounding down made -4.9e-324 s; a
    time bound is at least 0. Finite inputs: the closed form, from below within rounding."""
    from etverify.bounds._theorems import _log1p_ratio_over

    assert _log1p_ratio_over(0.2, math.inf, 4000.0) == 0.0
    assert _log1p_ratio_over(0.2, 3.0, math.inf) == 0.0
    exact = math.log1p(0.2 / 3.0) / 4000.0
    got = _log1p_ratio_over(0.2, 3.0, 4000.0)
    assert got <= exact and got == pytest.approx(exact, rel=1e-14)
