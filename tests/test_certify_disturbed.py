"""certify under an additive bounded disturbance (docs/certify.md, "Under an additive
disturbance"): R_w against its closed form, the per-point bound against the integrator's exact
worst-case gap, w -> 0 against the nominal bound; (slow) the spring's quick region against
simulated and searched disturbances and against the nominal certificate."""

from __future__ import annotations

import dataclasses
import io
import json
import math
from contextlib import redirect_stdout

import numpy as np
import pytest

from etverify import certify as C
from etverify.certify._disturbance import disturbance_data
from etverify.cli import main
from etverify.engine import EngineConfig, simulate
from etverify.errors import InputError
from etverify.loop import Perturbation, Signal
from etverify.problem.spring import SPRING
from tests.toy_problems import integrator_problem

QUICK = C.Region(np.array([4.5, 4.5]), np.array([5.0, 5.0]), 0.0, 0.1, 1.0)
QUICK_ARGS = ["--problem", "spring", "--reference", "case1", "--x0-box=4.5,4.5:5,5",
              "--phases", "0:0.1", "--horizon", "1"]


def _quadratic_integrator(**kw):
    """The integrator ``x' = u + w`` with its ``V = xt^2`` declared quadratic (``P = 1``)."""
    problem = integrator_problem(**kw)
    return problem.replace(lyapunov=dataclasses.replace(problem.lyapunov, P=np.eye(1)))


def test_R_w_is_the_closed_form_rounded_outward():
    """The spring (E = [0; 1], quadratic V): R_w >= rho_w = c_E / ((1 - sigma) a), within a
    cell (ratio ~1.002) of it; c_E = 2 ||P E|| w_max from above; w_max = 0 gives R_w = r."""
    P = np.asarray(SPRING.lyapunov.P)
    a, sigma, r = SPRING.lyapunov.a, float(SPRING.sigma), float(SPRING.r)
    for w in (0.5, 0.1, 2.0):
        dd = disturbance_data(SPRING, [w], 20.0)
        c_E = 2.0 * np.linalg.norm(P @ np.array([0.0, 1.0])) * w
        assert c_E <= dd.c_E <= c_E * (1 + 1e-9)
        rho = c_E / ((1.0 - sigma) * a)
        assert rho <= dd.R_w <= rho * 1.01, (rho, dd.R_w)
        assert dd.alpha2_R_w >= SPRING.lyapunov.alpha2(dd.R_w)
        assert dd.s_top >= 2.0 * math.sqrt(max(20.0, dd.alpha2_R_w) / np.linalg.eigvalsh(P)[0])
        assert dd.d.tolist() == [0.0, pytest.approx(w, rel=1e-11)] and dd.d[1] >= w
    dd0 = disturbance_data(SPRING, [0.0], 20.0)
    assert dd0.R_w == r and dd0.c_E == 0.0
    # rho_w below r: R_w = r (theory: r1_w = r1 up to |w_max| = 0.0109)
    assert disturbance_data(SPRING, [0.005], 20.0).R_w == r


def test_disturbance_refused_where_it_is_not_enclosed():
    """Non-quadratic data (no P), a disturbed_plant, a wrong number of bounds: InputError."""
    with pytest.raises(InputError, match="quadratic"):
        disturbance_data(integrator_problem(), [0.1], 1.0)
    fw = SPRING.replace(disturbance_matrix=None, disturbance_dim=1,
                        disturbed_plant=lambda x, u, w: SPRING.plant(x, u) + w[0])
    with pytest.raises(InputError, match="additive"):
        disturbance_data(fw, [0.1], 1.0)
    with pytest.raises(InputError, match="bounds"):
        disturbance_data(SPRING, [0.1, 0.2], 1.0)


def test_point_bound_under_a_disturbance_matches_the_worst_case_gap():
    """``x' = u + w``, ``u = -k xt_i``: the constant ``w = -w_max sign(xt_i)`` is the worst
    case, ``|e| = (k |x| + w) tau``, ``|xt| = |x| - (k |x| + w) tau``, so the trigger
    ``L1 |e| >= c |xt|`` fires at ``tau*(x, w) = c |x| / ((L1 + c)(k |x| + w))``. The point bound
    is at or below it and within 1 % (Picard box, threshold cells); w -> 0 gives the nominal
    bound up to rounding."""
    k, L1, sigma = 2.0, 3.0, 0.5
    problem = _quadratic_integrator(k=k, L1=L1, sigma=sigma)
    c = sigma / 2
    region = C.Region(np.array([0.5]), np.array([1.0]), 0.0, 0.0, 5.0)
    xt = np.array([[0.3], [0.75], [-1.0], [0.06]])
    x = np.abs(xt[:, 0])
    nominal = C.point_bounds(problem, "still", region, xt, np.zeros(4))
    for w in (0.05, 0.5):
        T = C.point_bounds(problem, "still", region, xt, np.zeros(4), disturbance=[w])
        exact = c * x / ((L1 + c) * (k * x + w))
        assert np.all(T <= exact), T / exact
        assert np.all(T >= exact * (1 - 1e-2)), T / exact
        assert np.all(T < nominal)
    T0 = C.point_bounds(problem, "still", region, xt, np.zeros(4), disturbance=[0.0])
    np.testing.assert_allclose(T0, nominal, rtol=1e-9)
    tiny = C.point_bounds(problem, "still", region, xt, np.zeros(4), disturbance=[1e-12])
    np.testing.assert_allclose(tiny, nominal, rtol=1e-6)


# slow: two whole certificates (compiled twice); the point test above checks the kernel
@pytest.mark.slow
def test_integrator_certificate_under_a_disturbance_is_conditional_and_below_nominal():
    """The whole certificate on the integrator: below the nominal one and below the gap of a
    realisable worst case, conditional on the ISS decrease premise (named UNKNOWN, ASSUMED),
    with R_w and V_bar_w reported.

    The worst case: ``w = -w_max sign(x)`` from an event at ``|x| = s`` fires at ``tau*(s) = c s
    / ((L1 + c)(k s + w))``, where ``|xt| = s L1 / (L1 + c)``, which must be ``>= r`` for the
    trigger to be active: the smallest such gap is ``tau*(r (L1 + c) / L1)`` (``tau*``
    increases with ``s``). From ``s = r`` itself the state is inside the r-ball before the
    condition holds."""
    problem = _quadratic_integrator()
    region = C.Region(np.array([0.5]), np.array([1.0]), 0.0, 0.0, 2.0)
    w = 0.05
    res = C.certify(problem, "still", region, budget_s=30, max_rounds=20, rtol=0.02,
                    disturbance=[w], check_premises=False)
    nominal = C.certify(problem, "still", region, budget_s=30, max_rounds=20, rtol=0.02,
                        check_premises=False)
    assert 0 < res.T_certified <= nominal.T_certified
    k, L1, c = 2.0, 3.0, 0.25
    s_min = float(problem.r) * (L1 + c) / L1  # fires on the r-sphere
    assert res.T_certified <= c * s_min / ((L1 + c) * (k * s_min + w))
    d = res.disturbance
    assert d["R_w"] >= 2 * w / (1 - 0.5) and d["V_bar_w"] >= max(res.V_bar, d["R_w"] ** 2) - 1e-12
    assert res.guarantee == "conditional"
    assert any(v.check.startswith("ISS decrease") for v in res.premise_verdicts)
    assert res.notes[0].startswith("under the additive disturbance")
    assert "disturbance" not in nominal.to_dict()


def test_cli_passes_every_enclosed_perturbation(capsys, monkeypatch):
    """The CLI hands certify each enclosed channel: the disturbance's bound, the noise's
    bound and rate (inf for a noise that jumps), the delay (the certificate itself is
    replaced by a stub: only the CLI's choice is tested here)."""
    import etverify.cli._certify as cc

    seen = {}

    def fake(problem, reference, region, **kw):
        seen.clear()
        seen.update(kw)
        raise SystemExit(0)

    monkeypatch.setattr(cc, "certificate", fake)
    with pytest.raises(SystemExit):
        main(["certify", *QUICK_ARGS, "--disturbance", "random:0.5:0.01", "--delay", "0.001"])
    assert seen["disturbance"].tolist() == [0.5] and seen["delay"] == 0.001
    assert "noise" not in seen
    with pytest.raises(SystemExit):
        main(["certify", *QUICK_ARGS, "--noise", "random:0.001:0.01"])
    assert seen["noise"].bound.tolist() == [0.001, 0.001] and math.isinf(seen["noise"].rate)
    with pytest.raises(SystemExit):
        main(["certify", *QUICK_ARGS, "--noise", "sine:0.001:40"])
    assert seen["noise"].rate == pytest.approx(0.001 * math.sqrt(2) * 40)
    with pytest.raises(SystemExit):
        main(["certify", *QUICK_ARGS, "--disturbance", "random:0.5:0.01"])
    assert seen["disturbance"].tolist() == [0.5]
    assert "noise" not in seen and "delay" not in seen


# ---------------------------------------------------------------- slow: the spring's quick region


@pytest.fixture(scope="module")
def spring_quick():
    """certify over the quick region nominal, with |w| <= 0.5 and with |w| <= 1e-9."""
    kw = dict(budget_s=600, max_rounds=30, rtol=0.04, check_premises=False)
    return {"nominal": C.certify(SPRING, "case1", QUICK, **kw),
            0.5: C.certify(SPRING, "case1", QUICK, disturbance=[0.5], **kw),
            1e-9: C.certify(SPRING, "case1", QUICK, disturbance=[1e-9], **kw)}


@pytest.mark.slow
def test_spring_disturbed_bound_below_simulated_gaps(spring_quick):
    """|w| <= 0.5: T_certified > 0, at or below the shortest gap of simulations with random
    piecewise-constant disturbances within the bound (and the constant +-0.5), and at or below
    the nominal bound; w -> 0 gives the nominal bound up to rounding."""
    res = spring_quick[0.5]
    T = res.T_certified
    print({k: v.T_certified for k, v in spring_quick.items()})
    assert T > 0
    assert T <= spring_quick["nominal"].T_certified
    assert spring_quick[1e-9].T_certified == pytest.approx(spring_quick["nominal"].T_certified,
                                                           rel=1e-6)
    rng = np.random.default_rng(3)
    observed = math.inf
    signals = [Signal("random", (0.5,), dwell=0.01, seed=s) for s in (1, 2)]
    signals += [Signal("random", (0.5,), dwell=0.001, seed=3), Signal("constant", (0.5,)),
                Signal("constant", (-0.5,))]
    for sig in signals:
        x0 = rng.uniform(QUICK.x0_lo, QUICK.x0_hi, (256, 2))
        ph = rng.uniform(QUICK.phase_lo, QUICK.phase_hi, 256)
        ro = simulate(SPRING, "case1", x0, ph,
                      EngineConfig(horizon=QUICK.horizon, perturbation=Perturbation(sig)))
        observed = min(observed, float(np.nanmin(np.diff(ro.event_times, axis=1))))
    print(f"bracket [T_certified, simulated] = [{T!r}, {observed!r}]")
    assert T <= observed, (T, observed)
    assert observed / T <= 3.0


@pytest.mark.slow
def test_spring_disturbed_bound_below_the_falsifying_search(spring_quick):
    """|w| <= 0.5: T_certified at or below the shortest gap that ``etverify falsify
    --objective min-gap --disturbance random:0.5 --pieces 8`` finds over the region."""
    T = spring_quick[0.5].T_certified
    buf = io.StringIO()
    with redirect_stdout(buf):
        rc = main(["falsify", *QUICK_ARGS, "--objective", "min-gap", "--disturbance",
                   "random:0.5", "--pieces", "8", "--budget", "60", "--json"])
    assert rc == 0
    found = json.loads(buf.getvalue().strip().splitlines()[-1])
    gap = found.get("min_inter_event") or found.get("value")
    assert gap is not None, found
    print(f"bracket [T_certified, falsify witness] = [{T!r}, {gap!r}]")
    assert T <= gap, (T, gap)


@pytest.mark.slow
def test_cli_certify_disturbed_json_and_text(capsys):
    """The CLI: certified_loop "disturbed", the bound used, R_w and V_bar_w in the JSON and
    the text; conditional on the ISS decrease premise."""
    buf = io.StringIO()
    with redirect_stdout(buf):
        rc = main(["certify", *QUICK_ARGS, "--disturbance", "random:0.5:0.01", "--budget",
                   "30", "--max-rounds", "2"])
    text = buf.getvalue()
    out = json.loads(text.strip().splitlines()[-1])
    assert rc == 0
    assert out["certified_loop"] == "disturbed"
    assert out["disturbance"]["w_max"] == [0.5]
    assert out["R_w"] > 0.7 and out["V_bar_w"] >= out["V_bar"] - 0
    assert out["guarantee"] == "conditional"
    assert "certified loop: disturbed" in text and "R_w" in text
    assert "ISS decrease" in text and "ASSUMED" in text
