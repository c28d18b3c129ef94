"""The rollout engine against closed forms (toy problems) and the paper's figures."""

from __future__ import annotations

import math

import numpy as np
import pytest

import etverify
from etverify.engine import EngineConfig, simulate
from etverify.errors import InputError
from etverify.problem import load_problem
from etverify.problem.spring import QUANTUM
from tests.toy_problems import blowup_problem, graze_problem, integrator_problem


def _integrator_events(k, L1, sigma, r, x0, horizon):
    """Exact event sequence of ``integrator_problem``: straight segments, closed-form roots.

    From an event at ``xt_h``, ``xt(tau) = xt_h (1 - k tau)``; the trigger needs
    ``L1 k tau >= c |1 - k tau|`` (``c = sigma / 2``) and ``|1 - k tau| >= rho = r / |xt_h|``.
    The first such ``tau`` is ``tau* = c / (k (L1 + c))`` if ``tau* <= (1 - rho) / k``, else the
    exit on the far side of the ball, ``(1 + rho) / k``.
    """
    c = sigma / 2.0
    tau_star = c / (k * (L1 + c))
    t, xt, times, t_entry = 0.0, x0, [0.0], None
    while True:
        rho = r / abs(xt)
        if tau_star <= (1.0 - rho) / k:
            tau = tau_star
        else:
            tau = (1.0 + rho) / k
            if t_entry is None:
                t_entry = t + (1.0 - rho) / k
        if t + tau > horizon:
            return np.array(times), t_entry
        t, xt = t + tau, xt * (1.0 - k * tau)
        times.append(t)


def test_integrator_event_times_match_closed_form():
    k, L1, sigma, r, x0, horizon = 2.0, 3.0, 0.5, 0.05, 1.0, 3.0
    problem = integrator_problem(k=k, L1=L1, sigma=sigma, r=r, x0=x0)
    times, t_entry = _integrator_events(k, L1, sigma, r, x0, horizon)
    tol = 1e-10
    config = EngineConfig(horizon=horizon, step=1e-3, event_tol=tol)
    res = simulate(problem, "still", problem.x0, 0.0, config)
    n = int(res.n_events[0])
    assert n == len(times) > 30
    got = res.event_times[0, :n]
    # tau* does not depend on the state, so every trigger gap is tau* located to within tol
    # (the event is placed at the bracket's far end, where the trigger holds).
    gaps = np.diff(got)
    tau_star = np.diff(times)[0]
    assert np.all(gaps[:-1] >= tau_star - 1e-15) and np.all(gaps[:-1] <= tau_star + tol)
    # The last event is the exit through the far side of the ball, from the state at the one
    # before: (1 + r / |xt_h|) / k with xt_h from the engine's own gaps.
    xt_h = x0 * np.prod(1.0 - k * gaps[:-1])
    assert 0.0 <= gaps[-1] - (1.0 + r / abs(xt_h)) / k <= tol + 1e-14
    np.testing.assert_allclose(got, times, atol=40 * tol, rtol=0)
    # ||xt|| is linear between step points, so the interpolated entry time is exact.
    assert abs(res.t_first_entry[0] - t_entry) < 1e-9
    assert res.events_before_entry[0] == np.count_nonzero(times < t_entry)
    assert not (res.overflow[0] or res.diverged[0] or res.truncated[0])


@pytest.mark.slow
def test_constant_and_adaptive_agree_when_L_is_constant():
    problem = integrator_problem()
    a = simulate(problem, "still", problem.x0, 0.0, EngineConfig(horizon=2.0))
    c = simulate(problem, "still", problem.x0, 0.0, EngineConfig(horizon=2.0, L_policy="constant"))
    assert a.n_events[0] == c.n_events[0]
    np.testing.assert_array_equal(a.event_times, c.event_times)


@pytest.mark.parametrize("offset", [0.0, 0.3e-3, 0.61e-3])
@pytest.mark.slow
def test_graze_of_r_sphere_inside_one_step_is_not_missed(offset):
    """A window of ~2.8e-4 s (shorter than the 1e-3 s step) where ||xt|| > r gives t_0."""
    r, depth = 0.1, 1e-9
    problem = graze_problem(r=r, depth=depth)
    t0_exact = math.asin(r / (r + depth))
    config = EngineConfig(horizon=2.0, step=1e-3)
    # The phase shifts where step ends fall relative to the window.
    res = simulate(problem, "sine", problem.x0, offset, config)
    assert res.n_events[0] == 1
    assert abs(res.event_times[0, 0] - (t0_exact - offset)) < 1e-9
    assert res.n_probes[0] >= 1


def test_graze_is_missed_without_the_interpolant_check():
    """Step ends only: the same window is invisible (so the probe above is what finds it)."""
    problem = graze_problem(r=0.1, depth=1e-9)
    config = EngineConfig(horizon=2.0, step=1e-3, interpolant_check=False)
    res = simulate(problem, "sine", problem.x0, 0.0, config)
    # pi/2 - 1.4e-4 .. pi/2 + 1.4e-4 holds no multiple of 1e-3: 1.5706..1.5709.
    assert res.n_events[0] == 0


def test_case2_jumps_match_closed_form_crossings():
    """Switches of v are the crossings of -sin t through odd multiples of 0.05."""
    problem = load_problem("spring")
    phase, horizon = 0.7, 10.0
    t = np.linspace(phase, phase + horizon, 2_000_001)
    levels = np.round(-np.sin(t) / QUANTUM)
    expected = int(np.count_nonzero(np.diff(levels)))
    res = simulate(problem, "case2", problem.x0, phase, EngineConfig(horizon=horizon))
    assert res.jumps[0] == expected


def test_paper_case1_figures():
    """The README's reproduction table: 301 events, ~0.005 s, ~30 Hz / ~46 Hz."""
    problem = load_problem("spring")
    res = simulate(problem, "case1", problem.x0, 0.0, EngineConfig())
    n = int(res.n_events[0])
    assert abs(n - 301) <= 0.02 * 301
    assert 0.0048 <= res.min_inter_event[0] <= 0.0051
    assert abs(n / 10.0 - 30.0) <= 0.02 * 30.0
    before = res.events_before_entry[0] / res.t_first_entry[0]
    assert abs(before - 46.0) <= 0.02 * 46.0
    # Lemma lem:bounded: after the first entry ||xt|| stays within r1.
    assert res.xt_max_after_entry[0] <= problem.r1


def test_paper_case2_figures():
    problem = load_problem("spring")
    res = simulate(problem, "case2", problem.x0, 0.0, EngineConfig())
    n = int(res.n_events[0])
    assert abs(n - 304) <= 0.02 * 304
    assert 0.0047 <= res.min_inter_event[0] <= 0.0051


def test_constant_L_rates_case1():
    problem = load_problem("spring")
    res = simulate(problem, "case1", problem.x0, 0.0,
                   EngineConfig(L_policy="constant", max_events=20000))
    rate = res.n_events[0] / 10.0
    before = res.events_before_entry[0] / res.t_first_entry[0]
    assert abs(rate - 943.0) <= 0.03 * 943.0
    assert abs(before - 1586.0) <= 0.03 * 1586.0


@pytest.mark.slow
def test_overflow_is_flagged_and_stops_the_lane():
    problem = load_problem("spring")
    res = simulate(problem, "case1", problem.x0, 0.0, EngineConfig(max_events=10))
    assert res.overflow[0] and res.n_events[0] == 10
    assert np.all(np.isfinite(res.event_times[0]))
    assert res.t_end[0] < 10.0


def test_divergence_is_flagged():
    problem = blowup_problem()  # x' = x^2 from x(0) = 1 blows up at t = 1
    res = simulate(problem, "still", problem.x0, 0.0, EngineConfig(horizon=2.0))
    assert res.diverged[0]
    assert 0.99 < res.t_end[0] < 1.01


def test_batch_matches_single_runs_and_sharding():
    problem = load_problem("spring")
    rng = np.random.default_rng(3)
    x0s = rng.uniform(-5, 5, (6, 2))
    phases = rng.uniform(0, 2 * np.pi, 6)
    config = EngineConfig(horizon=1.0)
    batch = simulate(problem, "case1", x0s, phases, config, chunk=4)  # 2 devices, 2 chunks
    for i in (0, 5):
        one = simulate(problem, "case1", x0s[i], phases[i], config)
        assert one.n_events[0] == batch.n_events[i]
        np.testing.assert_array_equal(one.event_times[0], batch.event_times[i])


@pytest.mark.slow
@pytest.mark.parametrize("reference, extra", [
    ("case1", {}),
    pytest.param("case2", {}, marks=pytest.mark.slow),
    pytest.param("case1", {"interpolant_check": False}, marks=pytest.mark.slow),
])
def test_fast_path_gives_the_plain_loop_results_bit_for_bit(monkeypatch, reference, extra):
    """The fast path (plain steps for all lanes, the full body for a few) is an optimisation
    only: every count and flag equals that of the loop where every lane runs the full body,
    and every time and norm too, up to the rounding of differently fused arithmetic."""
    import etverify.engine as engine

    problem = load_problem("spring")
    rng = np.random.default_rng(11)
    x0s = rng.uniform(-5, 5, (40, 2))
    phases = rng.uniform(0, 2 * np.pi, 40)
    config = EngineConfig(horizon=3.0, **extra)
    fast = simulate(problem, reference, x0s, phases, config)
    monkeypatch.setattr(engine._driver, "_FAST_PATH", False)
    etverify.clear_caches()
    try:
        plain = simulate(problem, reference, x0s, phases, config)
    finally:
        etverify.clear_caches()
    # ||xt|| = ||x - xd|| is a difference of numbers of the state's size, so its rounding is
    # absolute at the state's scale (x_final's own tolerance), not relative to ||xt||.
    state_scale = float(np.max(np.abs(plain.x_final)))
    for name, a in fast._asdict().items():
        if a is None:
            continue
        if np.issubdtype(a.dtype, np.floating):
            atol = 1e-12 * state_scale if name.startswith("xt_") else 1e-13
            np.testing.assert_allclose(a, getattr(plain, name), rtol=1e-12, atol=atol,
                                       err_msg=name)
        else:
            np.testing.assert_array_equal(a, getattr(plain, name), err_msg=name)


_PLACE_SCRIPT = """
import json
import numpy as np
import etverify
from etverify.engine import EngineConfig, simulate
from etverify.problem import load_problem
etverify.configure()
problem = load_problem("spring")
rng = np.random.default_rng(3)
x0s, phases = rng.uniform(-5, 5, (6, 2)), rng.uniform(0, 2 * np.pi, 6)
bad = []
for reference, k in (("case1", 1), ("case1", 6), ("case2", 6)):
    # 64 lanes, 32 per device: each of k trajectories at 64 / k places of the batch
    res = simulate(problem, reference, np.resize(x0s[:k], (64, 2)), np.resize(phases[:k], 64),
                   EngineConfig(horizon=1.0))
    for j in range(k, 64):
        for name in ("event_times", "x_final", "decrease_margin_max", "t_first_entry"):
            a, b = getattr(res, name)[j], getattr(res, name)[j % k]
            if not np.array_equal(a, b, equal_nan=True):
                bad.append([reference, k, j, name])
print(json.dumps(bad))
"""


@pytest.mark.slow
@pytest.mark.parametrize("xla_flags", ["", "--xla_cpu_use_fusion_emitters=false"])
def test_a_trajectory_does_not_depend_on_its_place_in_the_batch(xla_flags):
    """Bit for bit, wherever a trajectory sits in a batch (a vectorised loop body or its
    remainder, either device), under both of XLA:CPU's code generators. A sum that XLA
    reduces in a place-dependent order (the quadratic V's, before ordered_sum) breaks this
    under the older one. (Batches of other shapes are other programs: they agree to rounding,
    see test_batch_matches_single_runs_and_sharding.)"""
    import json
    import os
    import subprocess
    import sys

    env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS=xla_flags)
    env.pop("JAX_NUM_CPU_DEVICES", None)
    out = subprocess.run([sys.executable, "-c", _PLACE_SCRIPT], env=env, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []


def test_periodic_sampling_baseline_updates_on_the_grid():
    problem = load_problem("spring")
    res = simulate(problem, "case1", problem.x0, 0.0,
                   EngineConfig(horizon=1.01, sampling_period=0.02))
    n = int(res.n_events[0])
    assert n == 51  # t = 0, 0.02, ..., 1.0
    np.testing.assert_allclose(res.event_times[0, :n], 0.02 * np.arange(n), atol=1e-12)


@pytest.mark.parametrize("field, config", [
    ("horizon", EngineConfig(horizon=0.0)),
    ("step", EngineConfig(step=-1.0)),
    ("L_policy", EngineConfig(L_policy="sometimes")),
    ("max_events", EngineConfig(max_events=0)),
])
def test_bad_config_names_the_field(field, config):
    problem = load_problem("spring")
    with pytest.raises(InputError) as info:
        simulate(problem, "case1", problem.x0, 0.0, config)
    assert info.value.field == field


@pytest.mark.parametrize("policy, n, horizon", [("adaptive", 1024, 3.0), ("constant", 64, 1.0)])
def test_event_buffer_has_no_holes_on_any_lane(policy, n, horizon):
    """Every row's first n_events event times are finite and increasing, the last lane of each
    device shard included (rows 511 and 1023 of a 1024 batch: lanes whose event writes are
    scattered last, where a lost write would leave NaN holes)."""
    problem = load_problem("spring")
    rng = np.random.default_rng(5)
    x0s = rng.uniform(-5, 5, (n, 2))
    phases = rng.uniform(0, 2 * np.pi, n)
    config = EngineConfig(horizon=horizon, L_policy=policy,
                          max_events=4096 if policy == "adaptive" else 8192)
    res = simulate(problem, "case1", x0s, phases, config)
    for i in range(n):
        k = int(res.n_events[i])
        times = res.event_times[i, :k]
        assert np.all(np.isfinite(times)), f"row {i}: {int(np.sum(~np.isfinite(times)))} holes"
        assert np.all(np.diff(times) > 0), f"row {i}"
        assert np.all(np.isnan(res.event_times[i, k:]))


def test_hermite_root_of_the_event_function():
    """Closed forms: cubics with known roots, and the min/max structure of
    ``c = max(min(h1, h2), s)`` (min reaches 0 at the later crossing, c at the earlier of that
    and s's)."""
    from etverify.engine._events import _hermite_root

    def comps(*fs):  # values and derivatives at t = 0 and t = tau of polynomials in t
        tau = 0.5
        c0 = np.array([f(0.0)[0] for f in fs])
        d0 = np.array([f(0.0)[1] for f in fs])
        c1 = np.array([f(tau)[0] for f in fs])
        d1 = np.array([f(tau)[1] for f in fs])
        return float(_hermite_root(c0, d0, c1, d1, tau)) * tau

    def lin(root, slope=1.0):
        return lambda t: (slope * (t - root), slope)

    def cubic(root):  # (t - root) (t^2 + 1), increasing, one real root
        return lambda t: ((t - root) * (t * t + 1.0), 3.0 * t * t - 2.0 * root * t + 1.0)

    never = lin(5.0)  # negative over the step
    always = lin(-5.0)  # positive over the step
    assert comps(cubic(0.3), always, never) == pytest.approx(0.3, abs=1e-14)
    assert comps(lin(0.1), lin(0.4), never) == pytest.approx(0.4, abs=1e-14)
    assert comps(lin(0.1), lin(0.4), cubic(0.2)) == pytest.approx(0.2, abs=1e-14)
    assert comps(always, cubic(0.45), never) == pytest.approx(0.45, abs=1e-14)


@pytest.mark.slow
def test_the_event_locator_needs_about_two_trials_per_event():
    """Each event costs the hit, the locator's trials and a restart: started at the root of
    the step's Hermite cubic, two trials close the 1e-10 s bracket for nearly every event."""
    problem = load_problem("spring")
    rng = np.random.default_rng(2)
    for reference in ("case1", "case2"):
        res = simulate(problem, reference, rng.uniform(-5, 5, (32, 2)),
                       rng.uniform(0, 2 * np.pi, 32), EngineConfig(horizon=3.0))
        extra = np.sum(res.n_iterations - res.n_steps)  # hits + trials but the last + restarts
        points = np.sum(res.n_events + res.jumps)
        assert extra <= 3.2 * points, (reference, extra / points)
