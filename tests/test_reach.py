"""The certified ultimate bound (etverify/reach/_ultimate.py) against simulations: the engine's
trajectories from a small region near the reference, and an independent scipy simulation of
excursions from sampled r-sphere exit states (both branches: an event at the exit, and the
control held through it); the ``etverify reach`` command's input errors and help."""

import json
import math
import re

import numpy as np
import pytest

from etverify.cli import main
from etverify.problem.spring import SPRING

THETA = (0.0, 0.01)  # reference times of the exits covered by the small bound


@pytest.fixture(scope="module", params=["case1", "case2"])
def small_bound(request):
    from etverify.reach import ultimate_bound

    ref = SPRING.reference(request.param)
    return ref, ultimate_bound(SPRING, ref, theta_lo=THETA[0], theta_hi=THETA[1],
                               dtheta=0.01, budget_s=600.0)


def _excursion_max(problem, reference, xt0, theta, u_offset, L, t_max=1.0):
    """Independent simulation (scipy DOP853, events located by the solver, the reference read
    from ``reference.initial``) of one excursion from the exit state ``xt0`` at reference time
    ``theta``: the control ``gamma(xi_x) + u_offset`` held (``u_offset``: the held error of an
    exit without an event, ``|u_offset| < thr(r)``; the trigger then measures ``e`` from the
    exit state, which lies within the enclosure's slack of the true ``e``) until the trigger
    ``L^T |e| >= thr(||xt||)`` fires outside the ball, then ``e = 0`` at each event, until
    ``xt`` is back in the ball. Returns the largest ``||xt||``."""
    from scipy.integrate import solve_ivp

    r = float(problem.r)

    def ref_state(t):
        xd, w, mode = reference.initial(float(theta + t))
        v = np.asarray(reference.exo_output(w, mode), float)
        return np.asarray(xd, float), v

    def xi_at(t, xt):
        xd, v = ref_state(t)
        return np.concatenate([xt, xd, v])

    t = 0.0
    xt = np.asarray(xt0, float)
    xi_j = xi_at(t, xt)
    u = np.asarray(problem.controller(xi_j), float) + u_offset
    largest = float(np.linalg.norm(xt))
    while t < t_max:
        def rhs(s, y, u=u):
            xd, v = ref_state(s)
            x = y + xd
            return (np.asarray(problem.plant(x, u), float)
                    - np.asarray(reference.dynamics(xd, v), float))

        def fire(s, y, xi_j=xi_j):
            s_n = np.linalg.norm(y)
            h1 = float(np.sum(L * np.abs(xi_j - xi_at(s, y)))
                       - problem.trigger_threshold(max(s_n, r)))
            return min(h1, s_n - r)
        fire.terminal, fire.direction = True, 1

        def back(s, y):
            return np.linalg.norm(y) - r * (1 - 1e-9)
        back.terminal, back.direction = True, -1
        sol = solve_ivp(rhs, (t, t_max), xt, method="DOP853", rtol=1e-10, atol=1e-13,
                        max_step=2e-4, events=[fire, back], dense_output=False)
        largest = max(largest, float(np.max(np.linalg.norm(sol.y, axis=0))))
        if sol.status != 1 or len(sol.t_events[1]):
            break
        t = float(sol.t_events[0][0])
        xt = sol.y_events[0][0]
        xi_j = xi_at(t, xt)
        u = np.asarray(problem.controller(xi_j), float)
        u_offset = 0.0
    return largest


def _first_segment_scipy(problem, reference, xt0, theta, L, t_max=0.5):
    """Independent simulation (scipy DOP853) of the first held segment from the event state
    ``xt0`` at reference time ``theta`` (``e = 0``, ``u = gamma(xi)`` held): until the trigger
    fires outside the ball or ``xt`` is back inside. Returns ``(largest ||xt||, event xt or
    None, event time)``."""
    from scipy.integrate import solve_ivp

    r = float(problem.r)

    def ref_state(t):
        xd, w, mode = reference.initial(float(theta + t))
        return np.asarray(xd, float), np.asarray(reference.exo_output(w, mode), float)

    def xi_at(t, xt):
        xd, v = ref_state(t)
        return np.concatenate([xt, xd, v])

    xi_j = xi_at(0.0, xt0)
    u = np.asarray(problem.controller(xi_j), float)

    def rhs(t, y):
        xd, v = ref_state(t)
        return (np.asarray(problem.plant(y + xd, u), float)
                - np.asarray(reference.dynamics(xd, v), float))

    def fire(t, y):
        s = np.linalg.norm(y)
        h1 = float(np.sum(L * np.abs(xi_j - xi_at(t, y))) - problem.trigger_threshold(max(s, r)))
        return min(h1, s - r)
    fire.terminal, fire.direction = True, 1

    def back(t, y):
        return np.linalg.norm(y) - r * (1 - 1e-6)
    back.terminal, back.direction = True, -1
    sol = solve_ivp(rhs, (0.0, t_max), np.asarray(xt0, float), method="DOP853", rtol=1e-10,
                    atol=1e-13, max_step=2e-4, events=[fire, back])
    largest = float(np.max(np.linalg.norm(sol.y, axis=0)))
    if len(sol.t_events[0]):
        return largest, sol.y_events[0][0], float(sol.t_events[0][0])
    return largest, None, None


@pytest.mark.slow
@pytest.mark.parametrize("ref_name", ["case1", "case2"])
def test_segment_enclosure_against_scipy(ref_name):
    """One held segment from arcs of the r-sphere (branch A): every simulated ``||xt||`` up to
    the event at or below the segment's bound, and the event state inside a child's box at a
    reference time inside the child's range."""
    import jax.numpy as jnp

    from etverify.bounds import reference_rates as _reference_rate_bound
    from etverify.bounds import reference_state_cells as _reference_cells
    from etverify.reach._segment import SegmentConfig, segment_kernel
    from etverify.reach._ultimate import (
        CHUNK,
        _L_lower_at_r,
        _L_upper,
        _padded,
        _padded_table,
        _reference_affine,
        _refined_switches,
        _sphere_arcs,
    )

    problem, ref = SPRING, SPRING.reference(ref_name)
    r, n, m = float(SPRING.r), 2, 1
    theta = (0.3, 0.35) if ref_name == "case1" else (0.5, 0.55)
    edges = np.array(theta)
    cfg = SegmentConfig(window=8, children=8, events=16)
    rate = _reference_rate_bound(problem, ref)
    lo, hi = (np.asarray(a) for a in _reference_cells(ref, n, rate, jnp.asarray(edges[:1]),
                                                       jnp.asarray(edges[1:])))
    zc, zs, ze = _reference_affine(problem, ref, edges, lo, hi)
    arcs = 51
    xc, xh1, xe = _sphere_arcs(r, arcs)
    N = n + zc.shape[1]
    K = N + m + cfg.events
    hh = np.zeros((arcs, N, K))
    hh[:, :n, 0] = xh1
    hh[:, n:, n] = zs[0]
    c = np.concatenate([xc, np.repeat(zc, arcs, 0)], 1)
    e = np.concatenate([xe, np.repeat(ze, arcs, 0)], 1)
    L_lo = _L_lower_at_r(problem)
    L_hi = np.asarray(_L_upper(problem)(jnp.full(arcs, r * (1 + 1e-9))))
    table = _padded_table(*_refined_switches(ref, theta[0], theta[1] + cfg.t_max))
    args = [c, hh, e, np.zeros((arcs, m)), np.zeros((arcs, m, K)), np.zeros((arcs, m)),
            np.zeros(arcs, np.int32), np.zeros(arcs), np.tile(L_lo, (arcs, 1)), L_hi,
            np.full(arcs, theta[0]), np.full(arcs, theta[1])]
    out = segment_kernel(problem, ref, cfg)(*[_padded(a, CHUNK) for a in args], table)
    out = [np.asarray(x)[:arcs] for x in out]
    sup, done, valid, oc, oh, oe, pl, ph = (out[0], out[1], out[3], out[4], out[5], out[6],
                                            out[7], out[8])
    assert np.all(done)
    rng = np.random.default_rng(11)
    events = 0
    for i in rng.choice(arcs, 12, replace=False):
        ac = (i + 0.5) * 2 * math.pi / arcs
        a = ac + rng.uniform(-1, 1) * math.pi / arcs
        th = rng.uniform(*theta)
        largest, xt_ev, t_ev = _first_segment_scipy(problem, ref, r * np.array(
            [math.cos(a), math.sin(a)]), th, L_lo * (1 + 1e-12))
        assert largest <= sup[i] * (1 + 1e-9), (i, largest, sup[i])
        if xt_ev is None:
            continue
        events += 1
        rad = np.sum(np.abs(oh[i, :, :n, :]), -1) + oe[i, :, :n]
        inside = (valid[i] & np.all(np.abs(xt_ev[None, :] - oc[i, :, :n]) <= rad, -1)
                  & (pl[i] <= th + t_ev) & (th + t_ev <= ph[i]))
        assert inside.any(), (i, xt_ev, t_ev)
    assert events >= 2


@pytest.mark.slow
def test_ultimate_bound_proven_is_sound(small_bound):
    """Where the excursion enclosure closes, it holds against scipy excursions from sampled
    exits and the engine's trajectories; where it does not, it says so (bound inf)."""
    ref, ub = small_bound
    if not ub.proven:
        assert ub.bound == math.inf and ub.notes
        return
    r = float(SPRING.r)
    assert r < ub.bound < SPRING.r1
    rng = np.random.default_rng(3)
    L_r = np.asarray(SPRING.lipschitz(r), float)
    thr = float(SPRING.trigger_threshold(r))
    worst = 0.0
    for k in range(24):
        ang = rng.uniform(0, 2 * math.pi)
        xt0 = r * np.array([math.cos(ang), math.sin(ang)])
        theta = rng.uniform(*THETA)
        offset = 0.0 if k % 2 == 0 else rng.uniform(-thr, thr)
        if k % 2 and xt0[1] * offset < 0:
            offset = -offset  # an exit needs the norm growing: push outwards
        worst = max(worst, _excursion_max(SPRING, ref, xt0, theta, offset, L_r))
    assert worst <= ub.bound, (worst, ub.bound)


def _run(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize("argv, field", [
    (["--trigger", "petc"], "trigger"),
    (["--budget", "0"], "budget"),
    (["--cell", "1"], "cell"),
    (["--x0-box=1:2"], "x0-box"),
    (["--reference", "nope"], "reference"),
    (["--search", "-1"], "search"),
])
def test_bad_input_one_line_exit_2_nothing_written(tmp_path, capsys, argv, field):
    out = tmp_path / "out"
    code, stdout, err = _run(["reach", "--out", str(out), *argv], capsys)
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and field in err
    assert not out.exists()


def test_help(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["reach", "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for opt in ("--budget", "--out", "--trigger", "--x0-box", "--phases", "--L", "--simulate"):
        assert opt in text


@pytest.mark.slow
def test_command_writes_json_and_figure(tmp_path, capsys):
    out = tmp_path / "r"
    code, stdout, _ = _run(["reach", "--x0-box=4.5,4.5:5,5", "--phases", "0:0.1",
                            "--horizon", "1", "--exit-times", "0:0.01", "--simulate", "16",
                            "--search", "8", "--no-premises", "--no-decay", "--budget", "300",
                            "--out",
                            str(out), "--json"], capsys)
    assert code == 0
    last = json.loads(stdout.strip().splitlines()[-1])
    doc = json.loads((out / "reach.json").read_text())
    assert (out / "reach.png").stat().st_size > 1000
    ub = doc["ultimate_bound"]
    assert ub["bound"] == last["ultimate_bound"]
    if ub["excursions_proven"]:
        assert ub["method"] == "excursions"
        assert float(SPRING.r) < ub["bound"] < 0.5 * doc["r1"]
        assert not ub["covers_region"]  # exits at [0, 0.01] only
    else:  # the budget ran out: the Lyapunov bound, and a note says why
        assert ub["method"] == "lyapunov" and ub["notes"]
        assert doc["r1"] <= ub["bound"] <= doc["r1"] * (1 + 1e-9)
    assert doc["guarantee"] == "conditional"  # premises not checked
    assert doc["check"]["violations"] == 0 and doc["check"]["trajectories"] == 16
    found = doc["check"]["searched"]
    assert found["trajectories"] > 0  # the uniform half: near starts miss this box
    assert found["value"] is None or found["value"] <= ub["bound"]
    assert len(doc["tube"]["t_lo"]) == len(doc["tube"]["xt_norm_hi"]) > 0
    assert doc["decay"] is None and doc["settling_time"]["method"] == "lyapunov"


def test_a_cover_too_large_is_not_attempted():
    """A fine cover of the r-sphere of a 3-state problem (about 4800 boxes x 210 reference
    cells x 33 exit kinds: 33M exit combinations, tens of GB of affine forms) is not explored:
    the bound is not claimed (inf), a note names the limit it is over, and the JSON holds no
    NaN."""
    import time

    from etverify._result import finite_or_none
    from etverify.reach import ultimate_bound
    from tests.three_state_problem import THREE_STATE

    ref = THREE_STATE.reference("chain3")
    start = time.monotonic()
    ub = ultimate_bound(THREE_STATE, ref, theta_lo=0.0, theta_hi=2.1, budget_s=600.0)
    assert not ub.proven and ub.bound == math.inf and ub.segments == 0
    # the note names the limit that stopped it: the filter's combinations or the forms' memory
    note = ub.notes[0]
    assert "not attempted" in note
    combinations = re.search(r"cells: (\d+) exit combinations\) is more than the (\d+)", note)
    memory = re.search(r"about ([\d.]+) GB, more than ([\d.]+) GB", note)
    assert combinations or memory, note
    count, limit = (float(v) for v in (combinations or memory).groups())
    assert count > limit
    assert ub.exit_cells > 0 and time.monotonic() - start < 120
    json.dumps([finite_or_none(ub.sup_branch_a), finite_or_none(ub.largest_event_norm)],
               allow_nan=False)


def test_the_excursion_search_s_start_is_in_the_region_and_replays_to_its_value():
    """The trajectory the search returns (the lower end the ultimate bound is measured
    against) is one of the region's, and replays, by the engine and by the independent
    simulator of tests/reach_simulator.py, to the value returned (on the built-in region it
    goes 1.29x farther than 16384 uniform samples: benchmarks/reach_excursion.py)."""
    from etverify.certify import Region
    from etverify.engine import EngineConfig, simulate
    from etverify.reach._excursion import search_excursion
    from tests.reach_simulator import simulate_windows

    ref = SPRING.reference("case1")
    r = float(SPRING.r)
    region = Region(np.full(2, -5.0), np.full(2, 5.0), 0.0, 2 * math.pi, 1.0).validated(2)
    found = search_excursion(SPRING, ref, region, 128, rounds=2, seed=2)
    assert found.trajectories > 128 and found.value is not None and found.value > r
    assert np.all(np.abs(found.x0) <= 5.0) and 0.0 <= found.phase <= 2 * math.pi
    assert found.t_first_entry < found.t_of_max <= 1.0
    # the search's batch shape (32: one compiled program), the start in every lane
    again = simulate(SPRING, ref, np.repeat([found.x0], 32, 0), np.full(32, found.phase),
                     EngineConfig(horizon=1.0), chunk=32)
    np.testing.assert_allclose(again.xt_max_after_entry, found.value, rtol=1e-9)
    w = simulate_windows(SPRING, ref, np.array([found.x0]), np.array([found.phase]),
                         horizon=1.0, window=0.05, step=1e-4)
    k = int(found.t_of_max // 0.05)
    np.testing.assert_allclose(np.asarray(w["xt_norm_max"])[0, k], found.value, rtol=1e-3)
