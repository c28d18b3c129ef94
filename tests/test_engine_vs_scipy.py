"""The JAX rollout engine against the independent scipy reference (tests/scipy_reference.py).

The engine's accuracy requirement: for several initial states and phases of both cases,
identical event counts and the first 50 event times within 1e-7 s of a solve_ivp (DOP853,
rtol <= 1e-10, max_step <= 1e-4) simulation with event functions.

The trajectories cover: the paper's default start (large initial error, trigger events only),
another start and phase, a small initial error that enters the r-ball within the horizon (events
where xt leaves the r-ball with the trigger already true), a start inside the r-ball (t_0 > 0),
Case II jump events, and constant-L runs (~950 events each).
"""

from __future__ import annotations

import numpy as np
import pytest

from tests import scipy_reference as ref

engine = pytest.importorskip("etverify.engine", reason="etverify.engine not available yet")
problems = pytest.importorskip("etverify.problem")

TIME_TOL = 1e-7
N_COMPARE = 50
HORIZON = 3.0
HORIZON_CONST = 3.0  # ~950 events with L kept at L_0 (the default start's L_0 is large)
MAX_EVENTS = 2000


def _offset(case, phase, dx):
    """A start at a given offset from the reference's state at that phase."""
    return tuple(ref.reference_state(case, phase) + np.asarray(dx, dtype=float))


# group (case, L policy, horizon) -> [(label, x0, phase)]
GROUPS = {
    ("case1", "adaptive", HORIZON): [
        ("default", (5.0, -1.0), 0.0),
        ("x0=-3,2_phi=1.3", (-3.0, 2.0), 1.3),
        ("near_phi=2.2_enters_ball", _offset("case1", 2.2, [0.04, -0.03]), 2.2),
        ("inside_ball_phi=0.5", _offset("case1", 0.5, [0.0, 0.01]), 0.5),
    ],
    ("case2", "adaptive", HORIZON): [
        ("default", (5.0, -1.0), 0.0),
        ("x0=-2,-3_phi=4.0", (-2.0, -3.0), 4.0),
        ("near_phi=0.7_jump_event", _offset("case2", 0.7, [0.3, -0.2]), 0.7),
        ("near_phi=0.7_enters_ball", _offset("case2", 0.7, [0.04, -0.03]), 0.7),
        ("inside_ball_phi=3.0", _offset("case2", 3.0, [0.0, 0.012]), 3.0),
    ],
    ("case1", "constant", HORIZON_CONST): [
        ("default", (5.0, -1.0), 0.0),
    ],
    ("case2", "constant", HORIZON_CONST): [
        ("default", (5.0, -1.0), 0.0),
    ],
}

CASES = [(g, i) for g, trajs in GROUPS.items() for i in range(len(trajs))]
# the default run: a start far out in Case I, and one whose event falls near a jump of Case II's
# reference; the others run with the slow tests
DEFAULT_RUN = {"case1-adaptive-T3-default", "case2-adaptive-T3-near_phi=0.7_jump_event"}


def _id(param):
    (case, policy, horizon), i = param
    return f"{case}-{policy}-T{horizon:g}-{GROUPS[(case, policy, horizon)][i][0]}"


@pytest.fixture(scope="module")
def engine_runs():
    """The engine's runs by group: one batched call per group, made (and compiled) when a test
    of the group first asks for it."""
    problem = problems.load_problem("spring")
    out = {}

    def run(group):
        if group not in out:
            case, policy, horizon = group
            trajs = GROUPS[group]
            x0s = np.array([t[1] for t in trajs], dtype=float)
            phases = np.array([t[2] for t in trajs], dtype=float)
            cfg = engine.EngineConfig(horizon=horizon, L_policy=policy, max_events=MAX_EVENTS)
            out[group] = engine.simulate(problem, case, x0s, phases, cfg)
        return out[group]

    return run


_REF_CACHE: dict = {}


def _reference(group, i):
    key = (group, i)
    if key not in _REF_CACHE:
        case, policy, horizon = group
        _, x0, phase = GROUPS[group][i]
        _REF_CACHE[key] = ref.simulate_reference(case, np.array(x0), phase, horizon,
                                                 constant_L=(policy == "constant"))
    return _REF_CACHE[key]


@pytest.mark.parametrize("param", [
    pytest.param(p, id=_id(p), marks=() if _id(p) in DEFAULT_RUN else pytest.mark.slow)
    for p in CASES])
def test_engine_matches_scipy_reference(engine_runs, param):
    group, i = param
    res = engine_runs(group)
    sim = _reference(group, i)
    label = _id(param)

    assert not bool(np.asarray(res.overflow)[i]), f"{label}: engine overflow"
    n_eng = int(np.asarray(res.n_events)[i])
    t_eng = np.asarray(res.event_times)[i, :n_eng]
    n_ref = sim["n_events"]
    t_ref = sim["event_times"]

    m = min(n_eng, n_ref, N_COMPARE)
    diff = np.abs(t_eng[:m] - t_ref[:m])
    bad = np.flatnonzero(~(diff <= TIME_TOL))
    if bad.size:
        k = int(bad[0])
        pytest.fail(f"{label}: event {k} at engine t={t_eng[k]!r}, scipy t={t_ref[k]!r} "
                    f"(|diff|={diff[k]:.3e} > {TIME_TOL}; scipy kind {sim['event_kinds'][k]}); "
                    f"counts engine {n_eng}, scipy {n_ref}")
    if n_eng != n_ref:
        # locate the first disagreement beyond the compared prefix, for the report
        mm = min(n_eng, n_ref)
        far = np.flatnonzero(np.abs(t_eng[:mm] - t_ref[:mm]) > TIME_TOL)
        where = (f"first time mismatch at event {int(far[0])}: engine {t_eng[far[0]]!r}, "
                 f"scipy {t_ref[far[0]]!r} (scipy kind {sim['event_kinds'][far[0]]})"
                 if far.size else f"times agree on the first {mm} events")
        pytest.fail(f"{label}: event counts differ: engine {n_eng}, scipy {n_ref}; {where}")
    assert m >= min(n_ref, N_COMPARE)
