"""The certified inter-event bound (etverify.certify): each part against an independent
computation (closed forms, scipy, dense sampling, simulated trajectories)."""

from __future__ import annotations

import io
import json
import math
from contextlib import redirect_stdout
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from etverify import certify as C
from etverify.bounds import Interval, mode_hull, reference_rates, reference_state_cells
from etverify.certify._box import _picard
from etverify.certify._model import _Model
from etverify.cli import main
from etverify.engine import EngineConfig, simulate
from etverify.errors import InputError
from etverify.problem import load_problem
from etverify.problem.spring import SPRING
from tests.toy_problems import integrator_problem


@pytest.mark.parametrize("name", ["case1", pytest.param("case2", marks=pytest.mark.slow)])
def test_reference_cells_contain_the_reference(name):
    ref = SPRING.reference(name)
    rate = reference_rates(SPRING, ref)
    edges = np.linspace(0.0, 16.0, 65)
    lo, hi = (np.asarray(a) for a in reference_state_cells(
        ref, 2, rate, jnp.asarray(edges[:-1]), jnp.asarray(edges[1:])))
    for k in range(64):
        t = np.linspace(edges[k], edges[k + 1], 41)
        states = np.stack([np.concatenate([np.asarray(a) for a in ref.initial(tt)[:2]])
                           for tt in t])
        assert np.all(states >= lo[k] - 1e-15) and np.all(states <= hi[k] + 1e-15)
    # Tight: a cell of width h is at most h * rate wide.
    assert np.all(hi - lo <= 0.25 * rate[None, :] + 1e-6)


def test_threshold_table_is_a_tight_lower_bound():
    table = C.threshold_table(SPRING, 100.0)
    g_I = _Model(SPRING, SPRING.reference("case1")).threshold

    def lookup(a, b):
        return C.threshold_lower(g_I, table, a, b)

    # Spring: sigma alpha3(s) / beta(s) = sigma a s / (2 ||P B||) (closed form).
    pb = float(np.linalg.norm(SPRING.lyapunov.P @ np.array([0.0, 1.0])))
    slope = SPRING.sigma * SPRING.lyapunov.a / (2 * pb)
    s_lo = np.geomspace(SPRING.r, 55.0, 200)
    s_hi = s_lo * 1.7  # inside the table (<= 100)
    got = np.asarray(lookup(jnp.asarray(s_lo), jnp.asarray(s_hi)))
    assert np.all(got <= slope * s_lo)
    assert np.all(got >= 0.99 * slope * s_lo)
    # Beyond the table the natural inclusion still gives a lower bound.
    assert float(lookup(jnp.float64(50.0), jnp.float64(200.0))) <= slope * 50.0


def test_initial_set_bounds_cover_dense_samples():
    ref = SPRING.reference("case1")
    region = C.Region(np.array([-5.0, -5.0]), np.array([5.0, 5.0]), 0.0, 2 * math.pi, 10.0)
    V_bar, R0 = C.initial_set_bounds(SPRING, ref, region, reference_rates(SPRING, ref))
    rng = np.random.default_rng(3)
    x0 = np.concatenate([rng.uniform(-5, 5, (20000, 2)),
                         np.array([[a, b] for a in (-5, 5) for b in (-5, 5)] * 500)])
    ph = rng.uniform(0, 2 * math.pi, len(x0))
    xd = np.stack([math.pi / 3 + np.sin(ph), np.cos(ph)], 1)  # closed form of Case I
    xt = x0 - xd
    P = SPRING.lyapunov.P
    V = np.einsum("ni,ij,nj->n", xt, P, xt)
    assert V_bar >= V.max() and R0 >= np.linalg.norm(xt, axis=1).max()
    assert V_bar <= 1.05 * V.max() and R0 <= 1.02 * np.linalg.norm(xt, axis=1).max()


def test_picard_enclosure_contains_the_held_flow():
    """Solutions from points of a box, with the control held at the box's states, stay in Z."""
    ref = SPRING.reference("case1")
    model = _Model(SPRING, ref)
    mode = mode_hull(ref, 0.0, 1.0)
    rng = np.random.default_rng(0)
    K = np.array([-20.0, -20.0])
    for _ in range(4):
        c = np.concatenate([rng.uniform(-6, 6, 2), [math.pi / 3, 0.5, -0.4, -0.8]])
        w = np.array([0.05, 0.05, 0.01, 0.01, 0.01, 0.01])
        B = Interval(jnp.asarray(c - w), jnp.asarray(c + w))
        U = model.control(B, mode)
        T = 2e-3
        Z, ok = _picard(model, B, U, mode, jnp.float64(T))
        assert bool(ok)
        zl, zu = np.asarray(Z.lower), np.asarray(Z.upper)
        for _ in range(5):
            z0 = rng.uniform(c - w, c + w)
            xt, xd, wv = z0[:2], z0[2:4], z0[4:]
            v = wv[0]
            u = K @ xt + v + (xt[0] + xd[0]) ** 3 + xd[1]  # gamma at the event state

            def rhs(t, z, u=u):
                xt, xd, w = z[:2], z[2:4], z[4:]
                x = xt + xd
                xdd = np.array([xd[1], w[0]])
                xdot = np.array([x[1], -x[1] - x[0] ** 3 + u])
                return np.concatenate([xdot - xdd, xdd, [w[1], -w[0]]])

            sol = solve_ivp(rhs, (0, T), z0, rtol=1e-12, atol=1e-12, dense_output=True)
            pts = sol.sol(np.linspace(0, T, 50)).T
            assert np.all(pts >= zl - 1e-12) and np.all(pts <= zu + 1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("policy", ["adaptive", pytest.param("constant", marks=pytest.mark.slow)])
def test_integrator_closed_form(policy):
    """x' = u, u = -k xt held: every trigger gap is tau* = c / (k (L1 + c)), c = sigma / 2
    (L is constant here, so both policies give the same events)."""
    k, L1, sigma = 2.0, 3.0, 0.5
    problem = integrator_problem(k=k, L1=L1, sigma=sigma)
    tau_star = (sigma / 2) / (k * (L1 + sigma / 2))
    region = C.Region(np.array([0.5]), np.array([1.0]), 0.0, 0.0, 5.0)
    res = C.certify(problem, "still", region, policy=policy, budget_s=1e4, max_rounds=60,
                    rtol=0.02, per_axis=16)
    assert res.T_certified <= tau_star
    assert res.T_certified >= 0.9 * tau_star


def test_point_bounds_match_the_closed_form_gap():
    """At single states the per-box check gives the integrator's gap tau* (every gap is tau*,
    whatever the state), from below and tightly; a length mismatch is an input error."""
    k, L1, sigma = 2.0, 3.0, 0.5
    problem = integrator_problem(k=k, L1=L1, sigma=sigma)
    tau_star = (sigma / 2) / (k * (L1 + sigma / 2))
    region = C.Region(np.array([0.5]), np.array([1.0]), 0.0, 0.0, 5.0)
    xt = np.array([[0.06], [0.3], [0.75], [-1.0]])
    T = C.point_bounds(problem, "still", region, xt, np.zeros(4))
    assert T.shape == (4,)
    assert np.all(T <= tau_star)
    # tight to the threshold table's cells (geometric, a ratio of about 1.001 here) and the
    # Picard box's norm range: measured 0.9983-0.9989 of tau*
    assert np.all(T >= tau_star * (1 - 5e-3)), T / tau_star
    with pytest.raises(InputError, match="theta"):
        C.point_bounds(problem, "still", region, xt, np.zeros(3))


# slow: T_lower of the same kernel is checked against simulated events in the default run
# by tests/test_timing_map.py::test_spring_map_sound_on_simulated_trajectories
@pytest.mark.slow
@pytest.mark.parametrize("name", ["case1", "case2"])
def test_spring_bound_is_sound_and_tight_on_simulated_trajectories(name):
    """A corner of the built-in region (where the shortest gaps are): T_certified below every
    simulated inter-event time (for Case II jump instants included), and within 3x of the
    observed minimum; both premises (L(R), the decrease of V) proved, so the bound is
    certified, not conditional."""
    region = C.Region(np.array([-5.0, 3.0]), np.array([-3.0, 5.0]), 2.0, 3.0, 1.0)
    res = C.certify(SPRING, name, region, budget_s=1e4, max_rounds=40, rtol=0.05)
    rng = np.random.default_rng(11)
    N = 256
    x0 = rng.uniform(region.x0_lo, region.x0_hi, (N, 2))
    ph = rng.uniform(region.phase_lo, region.phase_hi, N)
    ro = simulate(SPRING, name, x0, ph, EngineConfig(horizon=region.horizon))
    gaps = np.diff(ro.event_times, axis=1)
    observed = float(np.nanmin(gaps))
    assert res.T_certified > 0
    assert res.T_certified <= observed
    assert observed / res.T_certified <= 3.0
    assert res.guarantee == "certified", [(p.check, p.status, p.bracket)
                                          for p in res.premise_verdicts]


@pytest.mark.slow
def test_cli_certify_with_sweep(tmp_path, capsys):
    from etverify.sweep import config_from_dict, run_sweep

    out = tmp_path / "sw"
    cfg = config_from_dict({
        "problem": {"name": "spring", "reference": "case1"},
        "initial_states": {"sampling": "uniform", "lo": [0.5, 0.5], "hi": [1.0, 1.0]},
        "phases": {"sampling": "grid", "lo": 0.0, "hi": 0.5},
        "sweep": {"n": 32, "seed": 0, "horizon": 1.0, "chunk": 32, "out": str(out)},
        "baselines": {"constant_L_sample": 0, "certified_L_sample": 0, "periodic_sample": 0},
        "bounds": {"theorem_T": False}})
    run_sweep(cfg, quiet=True)
    buf = io.StringIO()
    with redirect_stdout(buf):
        rc = main(["certify", "--sweep", str(out), "--budget", "20", "--json"])
    assert rc == 0
    o = json.loads(buf.getvalue().strip().splitlines()[-1])
    assert o["region"]["x0_lo"] == [0.5, 0.5] and o["region"]["horizon"] == 1.0
    assert o["sweep_trajectories"] == 32
    assert 0 < o["T_certified"] <= o["observed_min"]
    assert o["ratio"] == pytest.approx(o["observed_min"] / o["T_certified"])
    assert o["sound_on_sweep"] is True
    # A design or policy other than the sweep's is refused (the ratio would compare apples
    # with pears).
    capsys.readouterr()
    for extra, field in ((["--sigma", "0.5"], "sigma"), (["--L", "constant"], "L")):
        assert main(["certify", "--sweep", str(out), *extra]) == 2
        assert capsys.readouterr().err.startswith(f"etverify certify: error: {field}:")


def _sweep_folder(path, phases=(0.0, 0.5), horizon=1.0):
    """A minimal sweep output folder (docs/sweep_format.md: summary.json's config and
    trajectories.npz's columns), written by hand: only its region is read before the bound."""
    path.mkdir()
    cfg = {"problem": "spring", "reference": "case1", "x0_lo": [0.5, 0.5], "x0_hi": [1.0, 1.0],
           "phase_lo": phases[0], "phase_hi": phases[1], "horizon": horizon,
           "L_policy": "adaptive"}
    (path / "summary.json").write_text(json.dumps({"config": cfg}))
    np.savez(path / "trajectories.npz", min_inter_event=np.array([2e-3]),
             phase=np.array([phases[1]]), min_inter_event_index=np.array([3]),
             x0_0=np.array([0.75]), x0_1=np.array([0.75]))
    return path


@pytest.mark.parametrize("extra", [["--phases", "0:0.25"], ["--phases", "0.1:0.5"],
                                   ["--horizon", "0.5"], ["--x0-box=0.6,0.5:1,1"]])
def test_cli_certify_refuses_a_sweep_outside_the_region(tmp_path, capsys, extra):
    """The sweep's own phases (not the region's) are compared with the region: a sweep over
    phases the bound does not cover would report a gap below it as unsound."""
    out = _sweep_folder(tmp_path / "sw")
    assert main(["certify", "--sweep", str(out), *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("etverify certify: error: sweep:"), err
    assert "phases [0.0, 0.5]" in err and "horizon 1.0" in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("argv,field", [
    (["--x0-box=1,1:0,0"], "x0-box"),
    (["--x0-box=1,2,3:4,5,6"], "x0-box"),
    (["--phases", "2:1"], "phases"),
    (["--sweep", "/nonexistent/folder"], "sweep"),
    (["--reference", "nope"], "reference"),
])
def test_cli_certify_bad_input(argv, field, capsys):
    assert main(["certify", *argv]) == 2
    err = capsys.readouterr().err
    assert field in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


# with the slow tests: the per-box bound compiles for each problem (the default run keeps the
# Picard enclosure and the point bounds' closed form, the two tests above)
@pytest.mark.slow
@pytest.mark.parametrize("problem_name,ref_name", [
    ("spring", "case1"), pytest.param("flexible_joint", "sine", marks=pytest.mark.slow)])
def test_box_bound_sound_on_the_held_flow(problem_name, ref_name):
    """The per-box T (second-order |e| bound beside the first-order one) against scipy: from
    points of small event-state boxes near the r-sphere, the held-control flow integrated by
    DOP853 never meets the trigger (L_i^T |e| >= threshold(||xt||), ||xt|| >= r) before T."""
    import jax

    from etverify.certify._box import BoxParams, box_bound_kernel, threshold_table
    from etverify.problem import load_problem

    problem = load_problem(problem_name)
    ref = problem.reference(ref_name)
    n, r = problem.n, float(problem.r)
    rng = np.random.default_rng(5)
    k = 24
    d = rng.normal(size=(k, n))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    centre = d * r * rng.uniform(1.05, 3.0, (k, 1))
    half = 0.02 * r
    th_lo = rng.uniform(0.0, 6.0, k)
    th_hi = th_lo + 0.01
    rate = reference_rates(problem, ref)
    mode = mode_hull(ref, 0.0, 7.0)
    L0_cap = np.asarray(problem.lipschitz(jnp.float64(4 * r)), np.float64)
    params = BoxParams(jnp.asarray(L0_cap), mode.lower, mode.upper, jnp.asarray(rate),
                       threshold_table(problem, 10.0))
    T = np.asarray(box_bound_kernel(problem, ref, "adaptive")(
        jnp.asarray(centre - half), jnp.asarray(centre + half), jnp.asarray(th_lo),
        jnp.asarray(th_hi), params))
    assert np.all(T > 0)

    @jax.jit
    def rhs(z, u, m):
        xt, xd, w = z[:n], z[n:2 * n], z[2 * n:]
        v = ref.exo_output(w, m)
        xdd = ref.dynamics(xd, v)
        return jnp.concatenate([problem.plant(xt + xd, u) - xdd, xdd, ref.exo_dynamics(w)])

    @jax.jit
    def xi_of(z, m):
        return jnp.concatenate([z[:2 * n], ref.exo_output(z[2 * n:], m)])

    for j in range(k):
        for _ in range(2):
            xt0 = rng.uniform(centre[j] - half, centre[j] + half)
            th = rng.uniform(th_lo[j], th_hi[j])
            xd0, w0, m = ref.initial(jnp.float64(th))
            z0 = np.concatenate([xt0, np.asarray(xd0), np.asarray(w0)])
            xi0 = np.asarray(xi_of(jnp.asarray(z0), m))
            u = problem.controller(jnp.asarray(xi0))
            # adaptive L_i = min(L_0, L(||xt(t_i)||)) <= the cap the kernel used
            L = np.minimum(L0_cap, np.asarray(problem.lipschitz(jnp.float64(
                np.linalg.norm(xt0)))))
            sol = solve_ivp(lambda t, z, u=u, m=m: np.asarray(rhs(jnp.asarray(z), u, m)), (0, T[j]),
                            z0, method="DOP853", rtol=1e-11, atol=1e-13, dense_output=True)
            for zz in sol.sol(np.linspace(0, T[j], 200)[1:]).T:
                xi = np.asarray(xi_of(jnp.asarray(zz), m))
                s = float(np.linalg.norm(zz[:n]))
                if s >= r:
                    thr = float(problem.trigger_threshold(jnp.float64(s)))
                    assert float(L @ np.abs(xi0 - xi)) < thr, (problem_name, j, T[j])


def test_first_cover_caps_the_reference_time_cells():
    """Past ``max_boxes`` the first cover takes fewer, wider reference-time cells, still
    tiling the whole range for every tracking-error box."""
    from etverify.certify._search import first_cover

    ref = SPRING.reference("case1")
    full, _ = first_cover(SPRING, ref, 30.0, 0.0, 4.0)
    n_x = len(np.unique(full[0], axis=0))
    assert len(full[0]) == n_x * 16  # 0.25 s cells
    capped, _ = first_cover(SPRING, ref, 30.0, 0.0, 4.0, max_boxes=3 * n_x)
    assert len(capped[0]) == 3 * n_x
    for row in np.unique(capped[0], axis=0)[:5]:
        mine = np.all(capped[0] == row, axis=1)
        lo, hi = np.sort(capped[2][mine]), np.sort(capped[3][mine])
        assert lo[0] == 0.0 and hi[-1] == 4.0 and np.all(lo[1:] == hi[:-1])


@pytest.mark.slow
def test_premises_stop_at_the_deadline_and_when_cancelled():
    """A spent budget leaves a premise UNKNOWN saying so (never VERIFIED by default); a set
    cancel flag (the decrease FALSIFIED) skips the L(R) check."""
    import threading

    from etverify.certify import _premises
    from etverify.certify._search import first_cover, initial_set_bounds

    ref = SPRING.reference("case1")
    region = C.Region(np.array([4.5, 4.5]), np.array([5.0, 5.0]), 0.0, 0.1, 1.0)
    rate = reference_rates(SPRING, ref)
    V_bar, R0 = initial_set_bounds(SPRING, ref, region, rate)
    boxes, _ = first_cover(SPRING, ref, V_bar, 0.0, 1.1)
    dec = _premises.decrease_on_boxes(SPRING, ref, boxes, V_bar, rate,
                                      mode_hull(ref, 0.0, 1.1), deadline=0.0)
    assert dec.status == "UNKNOWN" and "budget" in dec.evidence["stopped"]
    assert dec.evidence["rounds"] == 0
    cancel = threading.Event()
    cancel.set()
    lip = _premises.lipschitz_premise(SPRING, ref, float(SPRING.r), R0, cancel=cancel)
    assert lip.status == "UNKNOWN" and "skipped" in lip.evidence


@pytest.mark.slow
def test_decrease_premise_falsified_only_with_its_enclosure(monkeypatch):
    """The decrease premise of a controller that does not match its Lyapunov data: FALSIFIED
    with the point's enclosure above 0; with that enclosure made to reach 0 (as for a float
    excess of rounding size) the same point is UNKNOWN, reported with proven False."""
    from pathlib import Path

    from etverify.certify import _premises
    from etverify.certify._search import first_cover, initial_set_bounds
    from etverify.problem import load_problem

    bad = load_problem(f"{Path(__file__).parent / 'user_problems' / 'mismatched.py'}:MISMATCHED")
    ref = bad.reference("case1")
    region = C.Region(np.array([0.5, 0.5]), np.array([0.6, 0.6]), 0.0, 0.1, 0.5)
    rate = reference_rates(bad, ref)
    V_bar, _ = initial_set_bounds(bad, ref, region, rate)
    boxes, _ = first_cover(bad, ref, V_bar, 0.0, 0.6)
    modes = mode_hull(ref, 0.0, 0.6)
    dec = _premises.decrease_on_boxes(bad, ref, boxes, V_bar, rate, modes)
    ce = dec.evidence["counterexample"]
    assert dec.status == "FALSIFIED" and 0 < ce["D_sigma_lower"] <= ce["D_sigma"]
    monkeypatch.setattr(_premises, "_condition_point_lower",
                        lambda problem, reference, condition: lambda *a: jnp.float64(-1e-30))
    dec = _premises.decrease_on_boxes(bad, ref, boxes, V_bar, rate, modes)
    ce = dec.evidence["counterexample"]
    assert dec.status == "UNKNOWN" and ce["proven"] is False and ce["D_sigma"] > 0


def test_second_order_bound_only_for_a_smooth_closed_loop():
    """A plant with a step (Coulomb friction, ``sign``) makes ``xi'`` jump: Taylor's formula
    does not apply there, so certify keeps to the first-order bound."""
    import jax

    ref = SPRING.reference("case1")
    assert _Model(SPRING, ref).smooth
    base = SPRING.plant

    def friction(x, u):
        return base(x, u) - jnp.array([0.0, 0.1]) * jnp.sign(x[1])

    assert not _Model(SPRING.replace(plant=friction), ref).smooth

    # a kink inside a rematerialised function (an open jaxpr) or a max-reduction counts too
    def remat_friction(x, u):
        return base(x, u) - jax.checkpoint(lambda v: jnp.array([0.0, 0.1]) * jnp.abs(v))(x[1])

    def peak(x, u):
        return base(x, u) + jnp.array([0.0, 1e-3]) * jnp.max(x)

    assert not _Model(SPRING.replace(plant=remat_friction), ref).smooth
    assert not _Model(SPRING.replace(plant=peak), ref).smooth


@pytest.mark.slow
def test_lipschitz_premise_decides_within_rounding_as_bounds_does():
    """An exact claim (``|d/dxt (-2 xt - sin x)| <= 3``, attained at ``cos x = 1``) is certified a
    few ulps above itself. ``bounds`` calls that VERIFIED within ROUNDING_RTOL at every radius;
    certify's premise used to leave every cell of ``[r, R0_max]`` uncovered (UNKNOWN) and now
    decides the same way, with the decrease checked for sigma that much larger."""
    import dataclasses

    from etverify.bounds import ROUNDING_RTOL
    from etverify.certify import _premises

    base = integrator_problem()
    exact = dataclasses.replace(
        base, controller=lambda xi: -2.0 * xi[:1] - jnp.sin(xi[:1] + xi[1:2]),
        lipschitz=lambda R: jnp.stack([3.0 + 0.0 * R, 1.0 + 0.0 * R, 0.0 * R]))
    ref = exact.reference("still")
    lip = _premises.lipschitz_premise(exact, ref, float(exact.r), 1.0)
    top = lip.evidence["L_certified"][-1][0]
    assert 3.0 < top <= 3.0 * (1 + ROUNDING_RTOL)  # the case: above the claim, within rounding
    assert lip.status == "VERIFIED" and lip.evidence["uncovered_cells"] == []
    # a claim below the sup by more than rounding is still not covered
    low = dataclasses.replace(exact, lipschitz=lambda R: jnp.stack(
        [3.0 * (1 - 1e-9) + 0.0 * R, 1.0 + 0.0 * R, 0.0 * R]))
    assert _premises.lipschitz_premise(low, ref, float(low.r), 1.0).status != "VERIFIED"


def test_zero_bound_with_jumps_says_a_jump_fires_the_trigger():
    """For the one-state triangle-wave file, ``L_v J_v = 1`` reaches the threshold ``2 s`` below
    ``||xt|| = 0.5``: a certify box there gets the note that explains ``T = 0``; a box of larger
    errors (threshold 2 s >= 1.8 > 1) does not."""
    from pathlib import Path

    from etverify.certify._search import _jump_fires_note
    from etverify.problem import load_problem

    p = load_problem(f"{Path(__file__).parent / 'user_problems' / 'scalar_jump.py'}:SCALAR")
    ref = p.reference("triangle")
    cap = np.asarray(p.lipschitz(jnp.float64(1.0)))
    note = _jump_fires_note(p, ref, cap, np.array([-0.525]), np.array([-0.46]))
    assert note is not None and "0.46" in note and "L_v^T J_v = 1" in note
    assert _jump_fires_note(p, ref, cap, np.array([0.9]), np.array([1.0])) is None
    # a box straddling 0: its smallest norm is r, where the threshold is 2 r
    assert "0.01" in _jump_fires_note(p, ref, cap, np.array([-0.1]), np.array([0.1]))
    # PETC with sigma_check = 0.25 (sigma = 0.5): a jump must fit in the room (sigma -
    # sigma_check) alpha3 / beta = s, which 1 exceeds on [0.6, 0.7] while 2 s does not
    assert _jump_fires_note(p, ref, cap, np.array([0.6]), np.array([0.7])) is None
    note = _jump_fires_note(p, ref, cap, np.array([0.6]), np.array([0.7]), sigma_check=0.25)
    assert note.startswith("period 0: at ||xt|| = 0.6 ") and "room between them is 0.6" in note
    assert _jump_fires_note(p, ref, cap, np.array([1.1]), np.array([1.2]),
                            sigma_check=0.25) is None


_SCALAR_JUMP = Path(__file__).parent / "user_problems" / "scalar_jump.py"


def _gaps_from(problem, region, N=128, seed=5):
    """Simulated inter-event times ``t_{i+1} - t_i`` with ``t_i`` in ``[0, horizon]``."""
    rng = np.random.default_rng(seed)
    x0 = rng.uniform(region.x0_lo, region.x0_hi, (N, problem.n))
    ph = rng.uniform(region.phase_lo, region.phase_hi, N)
    ro = simulate(problem, "triangle", x0, ph, EngineConfig(horizon=region.horizon + 0.5))
    t = ro.event_times
    gaps = np.diff(t, axis=1)
    return gaps[np.isfinite(gaps) & (t[:, :-1] <= region.horizon)]


@pytest.mark.slow
def test_jumps_counted_only_in_windows_that_reach_a_switch():
    """A jump adds ``J_v`` to ``|e_v|`` only in an inter-event window whose reference times can
    hold a switch (the sampled switch brackets): the triangle wave's region of reference times
    [0, 1.1] has none, so its bound is positive (it was 0: every box counted a jump, and
    ``L_v J_v = 1`` fires the trigger below ``||xt|| = 0.5``), and below every simulated gap;
    a region whose times hold the switch at pi keeps 0."""
    p = load_problem(f"{_SCALAR_JUMP}:SCALAR")
    quiet = C.Region(np.array([-1.0]), np.array([1.0]), 0.0, 0.1, 1.0)
    res = C.certify(p, "triangle", quiet, budget_s=60, check_premises=False)
    gaps = _gaps_from(p, quiet)
    assert 0 < res.T_certified <= gaps.min(), (res.T_certified, gaps.min())
    across = C.Region(np.array([-1.0]), np.array([1.0]), 2.9, 3.0, 0.5)
    assert C.certify(p, "triangle", across, budget_s=60, check_premises=False).T_certified == 0


@pytest.mark.slow
def test_petc_counts_a_jump_only_in_sample_intervals_that_reach_a_switch():
    """PETC's period at single sample states of the triangle wave (sigma_check = 0.25: the room
    (sigma - sigma_check) alpha3 / beta = s at ||xt|| = s is below L_v J_v = 1 for s < 1, so a
    jump inside the sample interval breaks eqn:trig_con's sufficient condition). Jumps before
    the sample are in e(kh) and so in the checked bound; the interval counts only switches it
    can meet, as an event's window does: at ||xt|| = 0.5 the period was 0 at every reference
    time (a jump counted in every interval); now it is positive, and where the interval would
    reach the switch at t = pi (v = +-0.5 flips where w1 = -sin t crosses 0) it stops short of
    it."""
    p = load_problem(f"{_SCALAR_JUMP}:SCALAR")
    region = C.Region(np.array([0.2]), np.array([1.0]), 0.9, 3.3, 0.1)
    theta = np.array([1.0, 3.0, 3.13, 3.2])
    xt = np.full((4, 1), -0.5)
    petc = C.point_bounds(p, "triangle", region, xt, theta, sigma_check=0.25)
    assert np.all(petc > 0), petc
    assert petc[2] <= math.pi - 3.13 < petc[[0, 1, 3]].min(), petc


def test_petc_L_bounds_hold_for_a_claim_that_decreases(tmp_path):
    """PETC's adaptive L_i bounds for a claimed L that decreases (valid: the triangle wave's
    exact L plus 1 / (1 + R)): L_i = L(||xt(t_i)||) for some ||xt(t_i)|| in [r, reach], so its
    upper bound is the sup over that range, L(r) here (L(reach) alone, the former bound, is
    below it), and the floor of every L_i is the inf over [r, rho] (L(r), the former floor,
    is above it); both against the claim sampled densely."""
    from types import SimpleNamespace

    import jax

    from etverify.bounds._interval_ops import Interval
    from etverify.certify._box import _carried_L
    from etverify.certify._model import _Model
    from etverify.certify._search import _petc_data

    path = tmp_path / "falling_L.py"
    path.write_text(_SCALAR_JUMP.read_text().replace(
        "return jnp.stack([(k + a + 1.0) * one, (a + 1.0) * one, one])",
        "return jnp.stack([(k + a + 1.0) * one, (a + 1.0) * one, one]) + 1.0 / (1.0 + R)"))
    p = load_problem(f"{path}:SCALAR")
    ref = p.reference("triangle")
    model = _Model(p, ref)
    claim = jax.vmap(p.lipschitz)
    r, rho = float(p.r), 1.5
    kernels = SimpleNamespace(model=model)
    _, floor = _petc_data(p, kernels, 0.25, rho, 1.3)
    grid = np.linspace(r, rho, 20001)
    assert np.all(np.asarray(floor) <= np.asarray(claim(jnp.asarray(grid))).min(axis=0))
    assert np.all(np.asarray(floor) < np.asarray(p.lipschitz(jnp.float64(r))))
    cap = np.asarray(model.lipschitz(Interval(r, 1.3)).upper)
    params = SimpleNamespace(L_floor=jnp.asarray(floor), L0_cap=jnp.asarray(cap))
    s = Interval(jnp.float64(0.5), jnp.float64(0.5))
    L_i = np.asarray(_carried_L(model, "adaptive", params, s, jnp.float64(0.4), 1, r))
    reach = 0.5 + 0.4 / float(floor[0])
    sup = np.asarray(claim(jnp.asarray(np.linspace(r, reach, 20001)))).max(axis=0)
    assert np.all(L_i >= sup), (L_i, sup)
    assert np.all(L_i > np.asarray(p.lipschitz(jnp.float64(reach))))


@pytest.mark.slow
def test_small_jumps_across_a_switch_sound_on_simulated_trajectories(tmp_path):
    """Jumps of 0.008 (``L_v J_v`` below the threshold ``2 s >= 2 r = 0.02`` at every event
    state) over reference times that hold a switch: a positive bound, below every simulated
    gap (events at the jump included)."""
    path = tmp_path / "small_jumps.py"
    path.write_text(_SCALAR_JUMP.read_text().replace("AMP = 0.5", "AMP = 0.004"))
    p = load_problem(f"{path}:SCALAR")
    region = C.Region(np.array([0.2]), np.array([1.0]), 2.9, 3.0, 0.5)
    res = C.certify(p, "triangle", region, budget_s=120, check_premises=False)
    gaps = _gaps_from(p, region, N=512)
    assert 0 < res.T_certified <= gaps.min(), (res.T_certified, gaps.min())


def test_premise_detail_formats_an_empty_sample():
    """The decrease premise's sampled sup over an empty sample is -inf, written "-inf" in the
    JSON (r = 10 makes {V <= V_bar, ||xt|| >= r} the sphere, which random points miss); the
    text report raised ValueError formatting it."""
    from etverify.cli._certify import _premise_detail

    p = {"evidence": {"sup_sampled": "-inf", "sup_certified": -0.003, "boxes": 7}}
    assert _premise_detail(p) == "; sup in [-inf, -0.003] (7 boxes)"


@pytest.mark.slow
def test_matched_abs_design_gets_an_unconditional_certificate():
    """``|x1| x1`` cancelled by the controller (tests/user_problems/abs_matched.py): the
    decrease premise's enclosures do not cancel the two ``|x1| x1`` terms, and needed 2.87M
    boxes where the cap was 2M (UNKNOWN, "conditional"); with 8M it is VERIFIED. The bound is
    checked against simulated gaps of the region's corners and a random sample."""
    from pathlib import Path

    from etverify.certify import Region, certify
    from etverify.engine import EngineConfig, simulate
    from etverify.problem import load_problem

    p = load_problem(f"{Path(__file__).parent / 'user_problems' / 'abs_matched.py'}:ABS")
    ref = p.reference("decay")
    region = Region(np.array([-1.0, -1.0]), np.array([1.0, 1.0]), 0.0, 0.1, 1.0)
    res = certify(p, ref, region, budget_s=300)
    assert res.guarantee == "certified", [(v.check, v.status) for v in res.premise_verdicts]
    rng = np.random.default_rng(0)
    x0 = np.concatenate([np.array([[-1, -1], [-1, 1], [1, -1], [1, 1]], float),
                         rng.uniform(-1, 1, (60, 2))])
    ph = np.concatenate([np.zeros(4), rng.uniform(0, 0.1, 60)])
    t = simulate(p, ref, x0, ph, EngineConfig(horizon=1.5)).event_times
    gaps = np.diff(t, axis=1)
    gaps = gaps[np.isfinite(gaps) & (t[:, :-1] <= region.horizon)]
    assert len(gaps) > 1000 and gaps.min() >= res.T_certified > 0


def test_threshold_cells_second_call_compiles_nothing():
    """The table of the problem's own threshold is jitted once per problem, not per call."""
    import jax

    from etverify.certify._box import threshold_cells

    compiled = []

    def listen(event, duration, **kw):
        if event.endswith("backend_compile_duration"):
            compiled.append(kw.get("fun_name", "?"))

    jax.monitoring.register_event_duration_secs_listener(listen)
    first = threshold_cells(SPRING, 10.0, 512)
    compiled.clear()
    again = threshold_cells(SPRING, 10.0, 512)
    assert compiled == []
    for a, b in zip(first, again):
        np.testing.assert_array_equal(a, b)
