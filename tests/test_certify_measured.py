"""certify under measurement noise and a transmission delay (docs/certify.md, "Under
measurement noise and a delay"): the per-point bound against the integrator's exact worst
case, R_n against its closed form for quadratic data, bad input; (slow) the spring's quick
region against simulated perturbations and the falsifying search."""

from __future__ import annotations

import io
import json
import math
from contextlib import redirect_stdout

import numpy as np
import pytest

from etverify import certify as C
from etverify.certify._measured import NoiseBound, measured_data
from etverify.cli import main
from etverify.engine import EngineConfig, simulate
from etverify.errors import InputError
from etverify.loop import Perturbation, Signal
from etverify.problem.spring import SPRING
from tests.toy_problems import integrator_problem

K, L1, SIGMA = 2.0, 3.0, 0.5
C_THR = SIGMA / 2  # the integrator's threshold sigma alpha3 / beta = (sigma / 2) |xt|
XT = np.array([[0.3], [0.75], [-1.0], [0.06]])
INTEGRATOR_REGION = C.Region(np.array([0.5]), np.array([1.0]), 0.0, 0.0, 5.0)


@pytest.fixture(scope="module")
def integrator():
    return integrator_problem(k=K, L1=L1, sigma=SIGMA)


def test_point_bound_under_noise_matches_the_worst_case_gap(integrator):
    """``x' = u``, ``u = -k x_m(t_i)``, measured ``x_m = x + n``, ``|n| <= nu`` (any signal):
    the worst case sends ``x + nu`` (the fastest control) and then sees ``n = -nu``, so
    ``L1 (k (x + nu) tau + 2 nu) >= c (x - k (x + nu) tau - nu)`` at
    ``tau* = (c (x - nu) - 2 L1 nu) / ((L1 + c) k (x + nu))``. The point bound is at or below
    it and within 1 %; 0 where the noise alone can fire the trigger (``tau* <= 0``)."""
    x = np.abs(XT[:, 0])
    nominal = C.point_bounds(integrator, "still", INTEGRATOR_REGION, XT, np.zeros(4))
    for nu in (1e-3, 5e-3):
        T = C.point_bounds(integrator, "still", INTEGRATOR_REGION, XT, np.zeros(4),
                           noise=[nu])
        exact = (C_THR * (x - nu) - 2 * L1 * nu) / ((L1 + C_THR) * K * (x + nu))
        positive = exact > 0
        assert np.all(T[positive] <= exact[positive]), T / exact
        assert np.all(T[positive] >= exact[positive] * (1 - 1e-2)), T / exact
        assert np.all(T[~positive] == 0.0)
        assert np.all(T < nominal)


# slow: its own compilation of the delayed kernel (the noise test above covers the measured
# kernel's path in the default run)
@pytest.mark.slow
def test_point_bound_under_a_delay_below_the_worst_case_gap(integrator):
    """A delay ``Delta``: the previous control ``-k x_(i-1)`` acts until the update lands, with
    ``L1 |x_(i-1) - x| = c |x|`` at the event (the crossing), so ``|e|`` grows at
    ``a = k x (1 + c / L1)`` for ``tau < Delta`` and at ``k x`` after. The exact first time the
    condition holds is above the point bound; the bound is the first-order one of the control
    hull ``[-(k + c) x, 0]`` (``c / ((L1 + c)(k + c))``) to 1 %, and above ``Delta``."""
    a = K * (1 + C_THR / L1)
    for delay in (0.01, 0.02):
        T = C.point_bounds(integrator, "still", INTEGRATOR_REGION, XT, np.zeros(4),
                           delay=delay)
        tau1 = C_THR / ((L1 + C_THR) * a)
        exact = tau1 if tau1 <= delay else delay + (C_THR / (L1 + C_THR) - a * delay) / K
        hull = C_THR / ((L1 + C_THR) * (K + C_THR))
        assert np.all(T <= exact), (T, exact)
        assert np.all(T >= hull * (1 - 1e-2)), (T, hull)
        assert np.all(T > delay)


def test_zero_noise_and_delay_are_the_nominal_bound(integrator):
    """A zero noise bound and a zero delay give the nominal per-point bound, to the bit."""
    nominal = C.point_bounds(integrator, "still", INTEGRATOR_REGION, XT, np.zeros(4))
    zero = C.point_bounds(integrator, "still", INTEGRATOR_REGION, XT, np.zeros(4),
                          noise=[0.0], delay=0.0)
    assert zero.tolist() == nominal.tolist()


def test_R_n_is_the_closed_form_rounded_outward():
    """Quadratic data (the spring: ``alpha3 = a s^2``, ``beta = b s``), constant ``L_i``: the
    perturbed decrease ``a s^2 - b s (sigma a (s + nu) / b + K) >= 0`` from ``s* = (sigma a nu
    + b K) / ((1 - sigma) a)`` on; ``R_n >= max(s*, r + nu)``, within 1 % of it (cells of
    ratio ~1.0001, times the margin's 1 / (1 - sigma) = 20)."""
    model = C.interval_model(SPRING, SPRING.reference("case1"))
    a, sigma = SPRING.lyapunov.a, float(SPRING.sigma)
    b = float(SPRING.lyapunov.beta(1.0))
    for n_max in (1e-4, 1e-3, 3e-3):
        noise = NoiseBound(np.array([n_max, n_max]))
        md = measured_data(SPRING, model, noise, 0.0, 20.0, 5.0, policy="constant")
        # the adaptive policy's smaller L_i near the origin: a radius no larger
        adaptive = measured_data(SPRING, model, noise, 0.0, 20.0, 5.0)
        assert float(SPRING.r) < adaptive.R_n <= md.R_n
        nu = math.hypot(n_max, n_max)
        L0 = np.asarray(SPRING.lipschitz(5.0 + nu), np.float64)
        K_exact = float(np.sum(L0[:2] * n_max))
        assert K_exact <= md.K <= K_exact * (1 + 1e-6)
        s_star = max((sigma * a * nu + b * md.K) / ((1 - sigma) * a), float(SPRING.r) + nu)
        assert s_star * (1 - 1e-9) <= md.R_n <= s_star * 1.01, (s_star, md.R_n)
        assert md.alpha2_R_n >= SPRING.lyapunov.alpha2(md.R_n)


def test_bad_noise_and_delay_are_input_errors(integrator):
    """A negative or wrong-sized noise bound, a negative delay, noise with a PETC check: one
    InputError naming the field."""
    for noise, field in (([-1e-3], "noise"), ([1e-3, 1e-3], "noise")):
        with pytest.raises(InputError) as info:
            C.point_bounds(integrator, "still", INTEGRATOR_REGION, XT, np.zeros(4), noise=noise)
        assert info.value.field == field
    with pytest.raises(InputError) as info:
        C.point_bounds(integrator, "still", INTEGRATOR_REGION, XT, np.zeros(4), delay=-1.0)
    assert info.value.field == "delay"
    with pytest.raises(InputError) as info:
        C.point_bounds(integrator, "still", INTEGRATOR_REGION, XT, np.zeros(4), noise=[1e-3],
                       sigma_check=0.25)
    assert info.value.field == "noise"


# ---------------------------------------------------------------- slow: the spring's quick region

QUICK = C.Region(np.array([4.5, 4.5]), np.array([5.0, 5.0]), 0.0, 0.1, 1.0)
QUICK_ARGS = ["--problem", "spring", "--reference", "case1", "--x0-box=4.5,4.5:5,5",
              "--phases", "0:0.1", "--horizon", "1"]
NOISE = 1e-3
DELAY = 1e-3


@pytest.fixture(scope="module")
def spring_measured():
    """certify over the quick region nominal, under |n| <= 1e-3 (any signal) and under a
    delay up to 1 ms."""
    kw = dict(budget_s=600, max_rounds=30, rtol=0.04, check_premises=False)
    return {"nominal": C.certify(SPRING, "case1", QUICK, **kw),
            "noise": C.certify(SPRING, "case1", QUICK, noise=[NOISE, NOISE], **kw),
            "delay": C.certify(SPRING, "case1", QUICK, delay=DELAY, **kw)}


def _shortest_gap(perturbations, count=256, seed=3):
    rng = np.random.default_rng(seed)
    observed = math.inf
    for pert in perturbations:
        x0 = rng.uniform(QUICK.x0_lo, QUICK.x0_hi, (count, 2))
        ph = rng.uniform(QUICK.phase_lo, QUICK.phase_hi, count)
        ro = simulate(SPRING, "case1", x0, ph, EngineConfig(horizon=QUICK.horizon,
                                                             perturbation=pert))
        observed = min(observed, float(np.nanmin(np.diff(ro.event_times, axis=1))))
    return observed


@pytest.mark.slow
def test_spring_noisy_bound_below_simulated_gaps(spring_measured):
    """|n| <= 1e-3: T_certified > 0, below the nominal bound and at or below the shortest gap
    of simulations with random piecewise-constant noise within the bound."""
    res = spring_measured["noise"]
    T = res.T_certified
    assert 0 < T < spring_measured["nominal"].T_certified
    assert res.guarantee == "conditional" and res.perturbation["R_n"] > 0
    sigs = [Signal("random", (NOISE, NOISE), dwell=d, seed=s)
            for d, s in ((0.01, 1), (0.001, 2), (1e-4, 3))]
    observed = _shortest_gap([Perturbation(noise=s) for s in sigs])
    print(f"bracket [T_certified, simulated] = [{T!r}, {observed!r}]")
    assert T <= observed


@pytest.mark.slow
def test_spring_delayed_bound_below_simulated_gaps(spring_measured):
    """A delay up to 1 ms: T_certified above Delta_max (no event at an arrival), below the
    nominal bound and at or below the shortest gap of simulations with delays 1 ms and 0.5 ms."""
    res = spring_measured["delay"]
    T = res.T_certified
    assert DELAY < T < spring_measured["nominal"].T_certified
    assert res.guarantee == "conditional"
    assert any("arrival" in note for note in res.notes)
    observed = _shortest_gap([Perturbation(delay=DELAY), Perturbation(delay=DELAY / 2)])
    print(f"bracket [T_certified, simulated] = [{T!r}, {observed!r}]")
    assert T <= observed


@pytest.mark.slow
@pytest.mark.parametrize("flags, key", [
    (["--noise", f"random:{NOISE}", "--pieces", "8"], "noise"),
    (["--delay", str(DELAY)], "delay")])
def test_spring_measured_bound_below_the_falsifying_search(spring_measured, flags, key):
    """T_certified at or below the shortest gap that ``etverify falsify --objective min-gap``
    finds over the region and the perturbation's signals (noise pieces; the delay)."""
    T = spring_measured[key].T_certified
    buf = io.StringIO()
    with redirect_stdout(buf):
        rc = main(["falsify", *QUICK_ARGS, "--objective", "min-gap", *flags, "--budget", "60",
                   "--json"])
    assert rc == 0
    found = json.loads(buf.getvalue().strip().splitlines()[-1])
    gap = found.get("min_inter_event") or found.get("value")
    print(f"bracket [T_certified, falsify witness] = [{T!r}, {gap!r}]")
    assert T <= gap, (T, gap)


@pytest.mark.slow
def test_cli_certify_delayed_bracket_searches_the_delayed_loop(capsys):
    """``certify --delay 0.001 --falsify-budget``: the perturbed certificate (certified_loop
    "perturbed", the delay in its bounds and text), and the bracket's witness searched and
    replayed under the delay (its replay command names the witness's delay), at or above the
    bound."""
    rc = main(["certify", *QUICK_ARGS, "--delay", str(DELAY), "--rtol", "0.1",
               "--budget", "300", "--falsify-budget", "20"])
    out = capsys.readouterr().out.strip().splitlines()
    data = json.loads(out[-1])
    text = "\n".join(out[:-1])
    assert rc == 0, text
    assert data["certified_loop"] == "perturbed"
    assert data["perturbation_bounds"]["delay_max"] == DELAY
    assert "update delayed by up to 0.001 s" in text
    assert data["bracket"][0] == data["T_certified"] > DELAY
    witness = data["witness"]
    assert data["sound_on_witness"] and witness["perturbed"]
    # the search's best delay may be 0 (no flag); any other is replayed with its delay
    assert all(flag.split(" ", 1)[0] in witness["replay"] for flag in witness["signals"])
