"""The certified ultimate bound (etverify/reach/_ultimate.py) against simulations: the engine's
trajectories from a small region near the reference, and an independent scipy simulation of
excursions from sampled r-sphere exit states (both branches: an event at the exit, and the
control held through it); the ``etverify reach`` command's input errors and help."""

import json
import math

import numpy as np
import pytest

from etverify.cli._main import main
from etverify.problem.spring import SPRING

THETA = (0.0, 0.3)  # reference times of the exits covered by the small bound


@pytest.fixture(scope="module", params=["case1", "case2"])
def small_bound(request):
    from etverify.reach import ultimate_bound

    ref = SPRING.reference(request.param)
    return ref, ultimate_bound(SPRING, ref, theta_lo=THETA[0], theta_hi=THETA[1],
                               budget_s=1800.0)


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


@pytest.mark.slow
def test_ultimate_bound_proven_and_below_r1(small_bound):
    _, ub = small_bound
    assert ub.proven, ub.notes
    r = float(SPRING.r)
    assert r < ub.bound < SPRING.r1
    assert ub.segments > ub.exit_cells  # the chains went on past the exits


@pytest.mark.slow
def test_ultimate_bound_against_scipy_excursions(small_bound):
    ref, ub = small_bound
    rng = np.random.default_rng(3)
    r = float(SPRING.r)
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
    assert worst > r  # excursions do leave the ball
    assert worst <= ub.bound, (worst, ub.bound)


@pytest.mark.slow
def test_ultimate_bound_against_engine(small_bound):
    from etverify.engine import EngineConfig, simulate

    ref, ub = small_bound
    rng = np.random.default_rng(5)
    count = 256
    phases = rng.uniform(0.0, 0.05, count)
    xd0 = np.array([np.asarray(ref.initial(p)[0]) for p in phases])
    # start just outside the ball: the first entry comes within tens of milliseconds, and
    # every exit after it is at reference times within THETA (horizon 0.25 s)
    ang = rng.uniform(0, 2 * math.pi, count)
    x0 = xd0 + 0.02 * np.stack([np.cos(ang), np.sin(ang)], 1)
    ro = simulate(SPRING, ref, x0, phases, EngineConfig(horizon=0.25))
    entered = np.isfinite(ro.t_first_entry)
    assert entered.sum() > count // 2
    after = ro.xt_max_after_entry[entered]
    assert np.nanmax(after) <= ub.bound
    assert np.nanmax(after) > float(SPRING.r) * 0.9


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
    code, stdout, _ = _run(["reach", "--x0-box=0.9,0.9:1.1,1.1", "--phases", "0:0.05",
                            "--horizon", "0.3", "--simulate", "16", "--no-premises",
                            "--out", str(out), "--json"], capsys)
    assert code == 0
    last = json.loads(stdout.strip().splitlines()[-1])
    doc = json.loads((out / "reach.json").read_text())
    assert (out / "reach.png").stat().st_size > 1000
    assert doc["ultimate_bound"]["bound"] == last["ultimate_bound"]
    assert doc["check"]["violations"] == 0
