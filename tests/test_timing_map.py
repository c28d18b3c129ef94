"""The timing map (etverify.timing): each claim against an independent computation (a closed
form, scipy, the engine's simulated events)."""

from __future__ import annotations

import json
import math

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from etverify.bounds import Interval
from etverify.bounds._reference import mode_hull, reference_rates
from etverify.certify import Region
from etverify.certify._box import _kernels
from etverify.cli import main
from etverify.problem.spring import SPRING
from etverify.timing import cells_meeting, timing_map, upper_grid
from etverify.timing._partition import partition
from etverify.timing._simulated import check_map, primary_cells
from etverify.timing._upper import threshold_upper_table, upper_kernel
from tests.toy_problems import integrator_problem

FAST_GRID = upper_grid(cap=0.5, ratio=1.1)


def _brute_meeting(C, lo, hi, a, b):
    hit = np.all((C.xt_lo <= hi) & (C.xt_hi >= lo), axis=1) & (C.time_lo <= b) & (C.time_hi >= a)
    return np.flatnonzero(hit)


def test_partition_lookup_matches_brute_force():
    """cells_meeting and primary_cells against a scan of every cell; the cells cover the disc
    they are kept for."""
    def keep(lo, hi):  # boxes meeting the annulus 0.1 <= ||x|| <= 1
        s_hi = np.sqrt(np.sum(np.maximum(lo * lo, hi * hi), 1))
        s_lo = np.sqrt(np.sum(np.where((lo <= 0) & (hi >= 0), 0, np.minimum(lo * lo, hi * hi)), 1))
        return (s_lo <= 1.0) & (s_hi >= 0.1)

    C = partition(keep, 2, 1.0, 0.0, 3.0, 400, r=0.1)
    assert len(C.time_lo) >= 400
    assert np.all(C.time_lo < C.time_hi) and np.all(C.xt_lo < C.xt_hi)
    rng = np.random.default_rng(0)
    for _ in range(200):
        c = rng.uniform(-1.2, 1.2, 2)
        w = rng.uniform(0, 0.5, 2) * (rng.uniform() < 0.8)
        a = rng.uniform(-0.5, 3.2)
        b = a + rng.uniform(0, 1) * (rng.uniform() < 0.8)
        got = np.sort(cells_meeting(C, c - w, c + w, a, b))
        assert np.array_equal(got, _brute_meeting(C, c - w, c + w, a, b))
    # grid points (on cell faces) and random points of the annulus x [0, 3]
    pts = np.concatenate([rng.uniform(-1, 1, (3000, 2)), C.xt_lo[:500]])
    ts = np.concatenate([rng.uniform(0, 3, 3000), C.time_lo[:500]])
    inside = (np.linalg.norm(pts, axis=1) >= 0.1) & (np.linalg.norm(pts, axis=1) <= 1.0)
    cell = primary_cells(C, pts[inside], ts[inside])
    assert np.all(cell >= 0)
    for p, t, c in zip(pts[inside], ts[inside], cell):
        assert c in _brute_meeting(C, p, p, t, t)


@pytest.mark.slow
def test_integrator_closed_form():
    """x' = u, u = -k xt held: every gap is tau* = c / (k (L1 + c)), c = sigma / 2, and the next
    event state is xt (1 - k tau*). Each cell: T_lower <= tau* <= T_event (within the grid's
    step), and the cell of every next event state is in next."""
    k, L1, sigma, r = 2.0, 3.0, 0.5, 0.05
    problem = integrator_problem(k=k, L1=L1, sigma=sigma, r=r)
    tau = (sigma / 2) / (k * (L1 + sigma / 2))
    region = Region(np.array([0.5]), np.array([1.0]), 0.0, 0.0, 2.0)
    m = timing_map(problem, "still", region, cells=120, grid=FAST_GRID, check_premises=False)
    C = m.cells
    assert len(C.time_lo) >= 120
    assert np.all(m.T_lower <= tau)
    # Cells [a, b] away from the ball (|xt| >= 2 r) are bounded: there e(tau) = k xt_i tau,
    # so the enclosure's e >= k a tau and ||xt|| <= b - k a tau; the trigger certainly holds
    # once L1 k a tau > c (b - k a tau), tau > tau* b / a, at the next point of the grid.
    a = np.minimum(np.abs(C.xt_lo[:, 0]), np.abs(C.xt_hi[:, 0]))
    b = np.maximum(np.abs(C.xt_lo[:, 0]), np.abs(C.xt_hi[:, 0]))
    far = (a >= 2 * r) & (np.sign(C.xt_lo[:, 0]) == np.sign(C.xt_hi[:, 0]))
    assert np.all(m.T_event[np.isfinite(m.T_event)] >= tau)
    assert np.all(m.T_event[far] <= 1.1 * tau * b[far] / a[far] * (1 + 1e-9))
    rng = np.random.default_rng(1)
    checked = 0
    for c in np.flatnonzero(far):
        x = rng.uniform(C.xt_lo[c], C.xt_hi[c], (8, 1))
        th = rng.uniform(C.time_lo[c], C.time_hi[c], 8)
        x_next, th_next = x * (1 - k * tau), th + tau
        ok = (np.abs(x_next[:, 0]) >= r) & (th_next <= C.t_range[1])
        if not ok.any():
            continue
        nxt = primary_cells(C, x_next[ok], th_next[ok])
        assert np.all(nxt >= 0)
        assert np.all(np.isin(nxt, m.next[c]))
        checked += int(ok.sum())
    assert checked > 100


@pytest.mark.slow
def test_upper_kernel_against_scipy():
    """One spring cell: from sampled states, the held-control flow (scipy) meets the trigger
    with L = L_lo (the latest it can fire: L_i >= L_lo) no later than T_event."""
    ref = SPRING.reference("case1")
    model = _kernels(SPRING, ref).model
    rate = jnp.asarray(reference_rates(SPRING, ref))
    mode = mode_hull(ref, 0.0, 2.0)
    L = np.asarray(model.lipschitz(Interval(2.0, 10.0)).lower)
    fn = upper_kernel(SPRING, ref, FAST_GRID)
    table = threshold_upper_table(SPRING, 100.0)
    xlo, xhi, th = np.array([3.0, -2.0]), np.array([3.1, -1.9]), (1.0, 1.05)
    out = fn(xlo[None], xhi[None], np.array([th[0]]), np.array([th[1]]), L[None],
             np.array([0.0]), jnp.asarray(FAST_GRID.t), rate, mode.lower, mode.upper, table)
    T_event = float(out[0][0])
    assert math.isfinite(T_event)
    K = np.array([-20.0, -20.0])
    thr_slope = SPRING.sigma * SPRING.lyapunov.a / (
        2 * float(np.linalg.norm(SPRING.lyapunov.P @ np.array([0.0, 1.0]))))
    rng = np.random.default_rng(2)
    fire_times = []
    for _ in range(12):
        xt0 = rng.uniform(xlo, xhi)
        t0 = rng.uniform(*th)
        xd0 = np.array([math.pi / 3 + math.sin(t0), math.cos(t0)])  # Case I in closed form
        w0 = np.array([-math.sin(t0), -math.cos(t0)])
        u = K @ xt0 + w0[0] + (xt0[0] + xd0[0]) ** 3 + xd0[1]
        xi0 = np.concatenate([xt0, xd0, w0[:1]])

        def rhs(t, z, u=u):
            xt, xd, w = z[:2], z[2:4], z[4:]
            x = xt + xd
            xdd = np.array([xd[1], w[0]])
            return np.concatenate([np.array([x[1], -x[1] - x[0] ** 3 + u]) - xdd, xdd,
                                   [w[1], -w[0]]])

        def trig(t, z, xi0=xi0):
            e = xi0 - np.concatenate([z[:4], z[4:5]])
            return L @ np.abs(e) - thr_slope * np.linalg.norm(z[:2])

        trig.terminal = True
        sol = solve_ivp(rhs, (0, 2 * T_event), np.concatenate([xt0, xd0, w0]), events=trig,
                        rtol=1e-10, atol=1e-12, max_step=1e-4)
        assert len(sol.t_events[0]) == 1
        fire_times.append(float(sol.t_events[0][0]))
    assert max(fire_times) <= T_event
    assert T_event <= 1.3 * max(fire_times)  # the grid's 10 % steps and the cell's spread


@pytest.mark.slow
def test_spring_map_sound_on_simulated_trajectories():
    """A small Case I region: every simulated event (engine) against the cell containing its
    state (an independent replay): T_lower <= gap <= T_event, gap or entry <= T_upper, the
    next event state in next. (At 256 cells the cells these events visit get no finite
    T_upper, so next is checked by the integrator's closed form above, not here.)"""
    region = Region(np.array([4.9, -1.1]), np.array([5.1, -0.9]), 0.0, 0.1, 0.2)
    m = timing_map(SPRING, "case1", region, cells=256, grid=FAST_GRID, check_premises=False)
    rng = np.random.default_rng(3)
    x0 = rng.uniform(region.x0_lo, region.x0_hi, (16, 2))
    ph = rng.uniform(region.phase_lo, region.phase_hi, 16)
    check = check_map(m, SPRING, SPRING.reference("case1"), x0, ph)
    assert check.events > 300
    assert check.crowded == 0 and check.desynced == 0
    assert check.violations == 0, check._replace(gaps=None)


@pytest.mark.slow
def test_cli_timing_map(tmp_path, capsys):
    out = tmp_path / "tm"
    assert main(["timing-map", "--x0-box=4.9,-1.1:5.1,-0.9", "--phases", "0:0.1",
                 "--horizon", "0.1", "--cells", "64", "--simulate", "4", "--out", str(out),
                 "--json"]) == 0
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    doc = json.loads((out / "timing_map.json").read_text())
    assert (out / "timing_map.png").stat().st_size > 1000
    assert last["cells"] == len(doc["cells"]) >= 64
    assert last["check"]["violations"] == 0 and last["check"]["events"] > 0
    cell = doc["cells"][0]
    for key in ("xt_lo", "xt_hi", "reference_time_lo", "reference_time_hi", "T_lower",
                "T_upper", "next"):
        assert key in cell
    assert doc["problem"] == "spring" and doc["L_policy"] == "adaptive" and "region" in doc
    for c in doc["cells"]:
        assert c["next"] is None or all(0 <= k < len(doc["cells"]) for k in c["next"])
        assert c["T_upper"] is None or c["T_upper"] >= c["T_lower"]


@pytest.mark.parametrize("argv,field", [
    (["--x0-box=1,1:0,0"], "x0-box"),
    (["--x0-box=1,2,3:4,5,6"], "x0-box"),
    (["--phases", "2:1"], "phases"),
    (["--reference", "nope"], "reference"),
    (["--cells", "0"], "cells"),
    (["--horizon", "-1"], "horizon"),
])
def test_cli_timing_map_bad_input(argv, field, tmp_path, capsys):
    out = tmp_path / "tm"
    with pytest.raises(SystemExit) if argv[0] in ("--cells", "--horizon") else _nothing():
        assert main(["timing-map", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0] and "error" in err[0]
    assert not out.exists()


class _nothing:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_cli_timing_map_help(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["timing-map", "--help"])
    assert exc.value.code == 0
    assert "--cells" in capsys.readouterr().out


@pytest.mark.slow
def test_replay_matches_the_engine_trace():
    """The replayed ||xt(t_i)|| (own RK4 grid, the engine's event times) against the norms the
    engine records at its event points (trace)."""
    from etverify.engine import EngineConfig, simulate
    from etverify.timing._simulated import replay

    rng = np.random.default_rng(0)
    x0 = rng.uniform(-5, 5, (4, 2))
    ph = rng.uniform(0, 2 * math.pi, 4)
    ro = simulate(SPRING, "case1", x0, ph, EngineConfig(horizon=3.0, trace_length=20000))
    times = ro.event_times[:, :int(ro.n_events.max()) + 1]
    rep = replay(SPRING, SPRING.reference("case1"), x0, ph, times, 3.0)
    for b in range(4):
        k = int(ro.trace_count[b])
        s_engine = ro.trace_xt[b, :k][ro.trace_event[b, :k] == 1]
        s_replay = np.linalg.norm(rep.xt[b, :ro.n_events[b]], axis=1)
        assert len(s_engine) == len(s_replay) == ro.n_events[b]
        assert np.max(np.abs(s_engine - s_replay)) <= 1e-9
