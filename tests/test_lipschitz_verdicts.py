"""L(R) verdicts that decide, on a 3-state problem with components exactly at the supremum.

The problem (tests/three_state_problem.py) cancels ``a sin x1 + b x1 sin x2 + c tanh x3`` in
the input channel; its hand-derived claim has ``L1 = |k1| + a + b = 25.5``,
``L3 = |k3| + c = 11``, ``L4``, ``L6``, ``L7`` equal to the supremum of
``|d gamma / d xi_j|`` over ``S(R)`` on the reference's trajectory set at ``R = sqrt 2`` (the
maximisers are listed in its docstring). The checks here are independent of the tool: the
counterexample's two sides of eqn:lip_gamma are recomputed in mpmath from the formulas of
``gamma``, its points are checked against ``V = xt^T P xt`` with ``P`` from scipy's Lyapunov
solver and against the reference's circle ``A [sin, cos, -sin, -cos](theta)``.
"""

from __future__ import annotations

import json
import math
import pathlib

import jax.numpy as jnp
import mpmath
import numpy as np
import pytest
from scipy.linalg import solve_continuous_lyapunov

import etverify  # noqa: F401
from etverify.bounds._lipschitz_verdict import ROUNDING_RTOL, lipschitz_claim_verdict
from etverify.bounds._refset import ReferenceSet
from tests.three_state_problem import THREE_STATE

HERE = pathlib.Path(__file__).parent
R = math.sqrt(2.0)
A_, B_, C_ = 1.0, 0.5, 2.0
K = np.array([-24.0, -26.0, -9.0])  # poles -2, -3, -4
A_CL = np.diag([1.0, 1.0], 1) + np.outer([0, 0, 1], K)
P_REF = solve_continuous_lyapunov(A_CL.T, -np.eye(3))  # A^T P + P A = -I
EXACT = {0: 25.5, 2: 11.0, 3: 1.5, 5: 2.0, 6: 1.0}  # 0-based components at the supremum


@pytest.fixture(scope="module")
def ref():
    return THREE_STATE.reference("chain3")


def _scaled(factor: dict):
    """The same problem (same compiled kernels) with claim components scaled."""
    base = THREE_STATE.lipschitz
    s = np.ones(7)
    for j, f in factor.items():
        s[j] = f

    def lipschitz(Rv):
        return base(Rv) * jnp.asarray(s)

    return THREE_STATE.replace(lipschitz=lipschitz)


def _gamma_mp(xi):
    xt, xd, v = xi[0:3], xi[3:6], xi[6]
    x = [xt[i] + xd[i] for i in range(3)]
    fl = A_ * mpmath.sin(x[0]) + B_ * x[0] * mpmath.sin(x[1]) + C_ * mpmath.tanh(x[2])
    return sum(K[i] * xt[i] for i in range(3)) + v - fl


def _claim_mp(Rv, scale):
    """The claim from its closed form (three_state_problem's docstring), in mpmath."""
    lam_max = max(np.linalg.eigvalsh(P_REF))
    h1 = mpmath.sqrt(lam_max * np.linalg.inv(P_REF)[0, 0]) * Rv
    X1 = h1 + 2
    L = [24 + A_ + B_, 26 + B_ * X1, 9 + C_, A_ + B_, B_ * X1, C_, 1]
    return [mpmath.mpf(L[j]) * scale.get(j, 1.0) for j in range(7)]


def _on_trajectory_set(xi, tol=0.1):
    """``xt^T P xt <= lambda_max(P) R^2`` and ``[xd; v]`` within ``tol`` of the circle."""
    xi = np.asarray(xi, np.float64)
    xt, w = xi[:3], xi[3:]
    inside_V = xt @ P_REF @ xt <= max(np.linalg.eigvalsh(P_REF)) * R**2 * (1 + 1e-9)
    th = np.linspace(0, 2 * np.pi, 20001)
    circle = np.stack([np.sin(th), np.cos(th), -np.sin(th), -np.cos(th)], 1)
    dist = np.min(np.max(np.abs(circle - w), axis=1))
    return bool(inside_V and dist <= tol and np.all(np.abs(w) <= 1 + 1e-6))


def test_p_matches_the_problems_lyapunov():
    assert np.allclose(np.asarray(THREE_STATE.lyapunov.P), P_REF, rtol=1e-10, atol=1e-12)


@pytest.mark.slow
def test_exact_claim_verified_on_the_trajectory_set(ref):
    """(i) The claim equal to the supremum in five components: VERIFIED, and the certified
    bound of those components is the supremum within the rounding tolerance."""
    v = lipschitz_claim_verdict(THREE_STATE, ref, R, R, reference_set="trajectory",
                                budget_s=60)
    assert v.status == "VERIFIED", v.evidence["undecided"]
    per = v.evidence["per_radius"][0]
    for j, exact in EXACT.items():
        assert per["L_certified"][j] <= exact * (1 + ROUNDING_RTOL)
        assert per["L_sampled"][j] <= exact * (1 + 1e-15)
        assert per["L_sampled"][j] >= exact * (1 - 1e-3)  # the maximiser was approached
    assert "trajectory" in v.evidence["reference_set"]
    assert v.evidence["rounding_rtol"] == ROUNDING_RTOL


@pytest.mark.slow
def test_claim_one_ulp_below_is_verified_within_rounding(ref):
    """A claim one ulp below the supremum (what outward rounding used to fail): VERIFIED
    within rounding, the component listed."""
    p = _scaled({0: 1 - 2.0**-52})
    v = lipschitz_claim_verdict(p, ref, R, R, reference_set="trajectory", budget_s=60)
    assert v.status == "VERIFIED"
    per = v.evidence["per_radius"][0]
    claimed, cert = per["L_claimed"][0], per["L_certified"][0]
    assert claimed < 25.5 and cert > claimed  # only the tolerance lets it pass
    assert 1 in per["within_rounding"]


@pytest.mark.slow
def test_claim_just_below_the_supremum_is_falsified_and_replayed(ref):
    """(ii) L3 times (1 - 1e-6): FALSIFIED naming L3, the pair replayed in mpmath."""
    scale = {2: 1 - 1e-6}
    p = _scaled(scale)
    v = lipschitz_claim_verdict(p, ref, R, R, reference_set="trajectory", budget_s=60)
    assert v.status == "FALSIFIED"
    ce = v.evidence["counterexample"]
    assert ce["component"] == 2 and ce["coordinate"] == "xt3"
    xi, xi2 = ce["xi"], ce["xi_e"]
    assert _on_trajectory_set(xi) and _on_trajectory_set(xi2)
    mpmath.mp.dps = 50
    a = [mpmath.mpf(t) for t in xi]
    b = [mpmath.mpf(t) for t in xi2]
    # f affine in u with B = e3: lhs of eqn:lip_gamma is |gamma(xi2) - gamma(xi)|
    lhs = abs(_gamma_mp(b) - _gamma_mp(a))
    L = _claim_mp(mpmath.mpf(R), scale)
    rhs = sum(L[j] * abs(b[j] - a[j]) for j in range(7))
    assert lhs > rhs
    assert float(lhs) == pytest.approx(ce["lhs"], rel=1e-9)


@pytest.mark.slow
def test_named_undecided_component_when_the_budget_is_tiny(ref):
    """On the ball ``d = 2`` the claim's L2 is 0.5 % above the supremum, and the first
    bracket's certified bound sits just above it: not separated in a tenth of a second, so
    UNKNOWN naming R, the component and the bracket (slow: another set, another compile)."""
    v = lipschitz_claim_verdict(THREE_STATE, ref, R, R,
                                reference_set=ReferenceSet("ball", d=2.0), budget_s=0.1)
    if v.status == "VERIFIED":  # a fast machine separated it: nothing undecided to name
        pytest.skip("separated within 0.1 s")
    assert v.status == "UNKNOWN"
    u = {x["component"]: x for x in v.evidence["undecided"]}
    assert 2 in u
    assert u[2]["sampled"] <= u[2]["claimed"] < u[2]["certified"]
    assert u[2]["R"] == pytest.approx(R)
    assert "ball" in v.evidence["reference_set"] and "user-given" in v.evidence["reference_set"]


@pytest.mark.slow
def test_cli_halved_claim_exits_1(capsys):
    """(iii) Half of L3: FALSIFIED, ``bounds`` exits 1; the set is named in text and JSON."""
    from etverify.cli import main

    rc = main(["bounds", "--problem", f"{HERE / 'three_state_problem.py'}:HALVED",
               "--radii", "1", "--budget", "30"])
    out = capsys.readouterr().out
    assert rc == 1
    assert "reference set W: trajectory" in out
    data = json.loads(out.strip().splitlines()[-1])
    assert data["verdict"] == "FALSIFIED"
    assert data["counterexample"]["component"] == 2
    assert data["reference_set"]["kind"] == "trajectory"


def test_cli_bad_budget_exits_2(capsys):
    from etverify.cli import main

    assert main(["bounds", "--budget", "-1"]) == 2
    assert main(["bounds", "--reference-set", "box", "--d", "2"]) == 2
    assert "--d" in capsys.readouterr().err


def test_report_cell_names_the_set_and_the_undecided_bracket():
    from etverify.sweep._report import _lclaim_evidence

    b = {"verdict": "UNKNOWN", "R": 1.5, "reference_set": {"kind": "ball",
                                                            "description": "ball d = 2"},
         "undecided": [{"R": 1.5, "component": 2, "coordinate": "xt2", "sampled": 28.1,
                        "certified": 28.3, "claimed": 28.2}]}
    cell = _lclaim_evidence(b)
    assert "ball d = 2" in cell and "L2 (xt2)" in cell and "[28.1, 28.3] vs claim 28.2" in cell
    b = {"verdict": "VERIFIED", "R": 1.5, "rounding_rtol": 1e-12, "reference_set": None}
    assert "within rounding 1e-12" in _lclaim_evidence(b)


@pytest.mark.slow
def test_cli_bounds_takes_the_design_overrides(capsys):
    """``bounds`` takes ``--sigma``, ``--r`` and ``--gain`` as every command does (the theorems'
    constants depend on them): the report's constants are those of the overridden design, and
    values out of range are one-line errors."""
    import json

    from etverify.cli import main

    assert main(["bounds", "--r", "0.03", "--sigma", "0.9", "--radii", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["constants"]["r"] == 0.03
    for argv, field in ((["--r", "0"], "r:"), (["--sigma", "1.5"], "sigma:"),
                        (["--gain", "1,1"], "gain:")):
        assert main(["bounds", *argv]) == 2
        assert field in capsys.readouterr().err
