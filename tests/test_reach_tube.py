"""The reach tube (etverify/reach/_tube.py) against simulated trajectories: the engine's, an
independent JAX simulator with its own event logic (tests/reach_simulator.py) and the scipy
reference of the spring (tests/scipy_reference.py)."""

import math

import numpy as np
import pytest

from etverify.certify import Region
from etverify.engine import EngineConfig, simulate
from etverify.errors import InputError
from etverify.problem.spring import SPRING
from etverify.reach._tube import WINDOW, reach_tube, window_edges
from tests.reach_simulator import check_against, simulate_windows

SMALL = Region(np.array([4.5, 4.5]), np.array([5.0, 5.0]), 0.0, 0.1, 1.0)
HORIZON = 1.0


@pytest.fixture(scope="module", params=["case1", pytest.param("case2", marks=pytest.mark.slow)])
def small_tube(request):
    ref = request.param
    return ref, reach_tube(SPRING, ref, SMALL, horizon=HORIZON, budget_s=60.0)


def _samples(region, count, seed=0):
    rng = np.random.default_rng(seed)
    x0 = rng.uniform(region.x0_lo, region.x0_hi, (count, len(region.x0_lo)))
    corners = np.array([[a, b] for a in (region.x0_lo[0], region.x0_hi[0])
                        for b in (region.x0_lo[1], region.x0_hi[1])])
    k = min(len(corners), count)
    x0[:k] = corners[:k]
    phases = rng.uniform(region.phase_lo, region.phase_hi, count)
    phases[:2] = region.phase_lo, region.phase_hi
    return x0, phases


def test_tube_shape_and_windows(small_tube):
    _, tube = small_tube
    W = len(tube.t_lo)
    assert tube.t_lo[0] == 0.0 and tube.t_hi[-1] == HORIZON
    np.testing.assert_array_equal(tube.t_lo[1:], tube.t_hi[:-1])
    assert tube.xt_lo.shape == (W, 2) and tube.xt_norm_hi.shape == (W,)
    assert tube.event_lo.shape == (W, 6) and tube.complete
    assert np.all(tube.xt_lo <= tube.xt_hi)
    # the box and the norm bound agree: no box corner pokes past the ball much
    assert np.all(np.max(np.abs(tube.xt_hi), 1) <= tube.xt_norm_hi * (1 + 1e-9))


def test_sound_against_own_simulator(small_tube):
    ref, tube = small_tube
    x0, phases = _samples(SMALL, 64)
    sims = simulate_windows(SPRING, SPRING.reference(ref), x0, phases, horizon=HORIZON,
                            window=WINDOW, chunk=64)
    assert np.all(sims["events"].sum(1) > 10)  # the loop did fire
    counts = check_against(tube, sims, t_end=HORIZON)
    assert counts == dict(norm=0, box=0, event=0, late_entry=0, never_entered=0), counts


@pytest.mark.slow
def test_sound_against_engine_trace(small_tube):
    ref, tube = small_tube
    x0, phases = _samples(SMALL, 8, seed=1)
    cfg = EngineConfig(horizon=HORIZON, trace_length=1400)
    ro = simulate(SPRING, ref, x0, phases, cfg)
    for k in range(len(x0)):
        m = int(ro.trace_count[k])
        t, s = ro.trace_t[k, :m], ro.trace_xt[k, :m]
        w = np.clip(np.searchsorted(tube.t_hi, t, side="left"), 0, len(tube.t_hi) - 1)
        assert np.all(s <= tube.xt_norm_hi[w]), (k, np.max(s - tube.xt_norm_hi[w]))
    entry = ro.t_first_entry
    assert np.all(np.isnan(entry) | (entry <= tube.t_entry))


@pytest.mark.slow
def test_sound_against_scipy_reference(small_tube):
    scipy_reference = pytest.importorskip("tests.scipy_reference")
    ref, tube = small_tube
    for x0, phase in zip(*_samples(SMALL, 2, seed=2)):
        out = scipy_reference.simulate_reference(ref, x0=x0, phase=phase, horizon=HORIZON)
        t, s = np.asarray(out["event_times"]), np.asarray(out["xt_norm_at_events"])
        w = np.clip(np.searchsorted(tube.t_hi, t, side="left"), 0, len(tube.t_hi) - 1)
        assert np.all(s <= tube.xt_norm_hi[w])
        assert np.all(~np.isnan(tube.event_lo[w, 0]))  # events only where the tube allows them
        entry = out["t_first_entry"]
        assert math.isnan(entry) or entry <= tube.t_entry


def test_lyapunov_bound_decreases_and_entry_follows_from_it(small_tube):
    _, tube = small_tube
    assert np.all(np.diff(tube.xt_norm_hi) <= 0)
    # T_entry: the comparison bound of V falls below alpha1(r) = lambda_min(P) r^2 there;
    # for V' <= -k V (k = (1 - sigma) a / lambda_max(P)) that is at most ln(V0 / alpha1(r)) / k
    P = np.asarray(SPRING.lyapunov.P)
    lam = np.linalg.eigvalsh(P)
    x0 = np.array([[a, b] for a in (4.5, 5.0) for b in (4.5, 5.0)])
    k = (1 - SPRING.sigma) * SPRING.lyapunov.a / lam[-1]
    V0_lo = max(float(xt @ P @ xt) for xt in x0 - np.array([math.pi / 3, 1.0]))
    t_closed = math.log(V0_lo / (lam[0] * SPRING.r ** 2)) / k
    assert 0.9 * t_closed <= tube.t_entry <= 1.2 * t_closed + 1.0


@pytest.mark.slow
def test_cell_simulation_sound_on_a_short_run():
    """The set-valued simulation over cells (opt-in): sound against the own simulator, and
    never looser than the Lyapunov bound it is intersected with."""
    region = Region(SMALL.x0_lo, SMALL.x0_hi, 0.0, 0.1, 0.1)
    lyap = reach_tube(SPRING, "case1", region, horizon=0.1, budget_s=60.0)
    tube = reach_tube(SPRING, "case1", region, horizon=0.1, budget_s=600.0, cells=(1, 1))
    assert tube.complete and np.all(tube.xt_norm_hi <= lyap.xt_norm_hi)
    assert tube.xt_norm_hi[0] < 0.5 * lyap.xt_norm_hi[0]  # the first window is the cells'
    x0, phases = _samples(region, 64)
    sims = simulate_windows(SPRING, SPRING.reference("case1"), x0, phases, horizon=0.1,
                            window=WINDOW, chunk=64)
    counts = check_against(tube, sims, t_end=0.1)
    assert counts == dict(norm=0, box=0, event=0, late_entry=0, never_entered=0), counts


def test_window_edges_cover_the_horizon():
    lo, hi = window_edges(0.105, 0.01)
    assert lo[0] == 0 and hi[-1] == 0.105 and len(lo) == 11
    np.testing.assert_array_equal(lo[1:], hi[:-1])


def test_bad_input():
    with pytest.raises(InputError, match="trigger"):
        reach_tube(SPRING, "case1", SMALL, trigger="dynamic", horizon=1.0, budget_s=1.0)
    with pytest.raises(InputError, match="L"):
        reach_tube(SPRING, "case1", SMALL, L_policy="sometimes", horizon=1.0, budget_s=1.0)
    with pytest.raises(InputError, match="horizon"):
        reach_tube(SPRING, "case1", SMALL, horizon=-1.0, budget_s=1.0)
