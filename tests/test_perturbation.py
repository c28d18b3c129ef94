"""The perturbed loop (docs/perturbation.md): a disturbance on the plant, noise on the
measurement, a transmission delay. The engine against the independent scipy simulation of
``tests/scipy_perturbed.py`` (equal event counts, event times within 1e-7 s), the nominal path
untouched by an inactive perturbation, and the input errors.
"""

from __future__ import annotations

import numpy as np
import pytest

from etverify.cli import main
from etverify.engine import EngineConfig, simulate
from etverify.errors import InputError
from etverify.loop import Perturbation, Signal
from etverify.problem import load_problem
from etverify.sweep import parse_signal, perturbation_of
from tests.scipy_perturbed import simulate_perturbed

TIME_TOL = 1e-7
HORIZON = 1.0

KINDS = {
    # a force on the mass, |w| <= 0.5, a new value every 10 ms
    "disturbance": Perturbation(Signal("random", (0.5,), dwell=0.01, seed=7)),
    # sampled-and-held noise on both measured states, |n| <= 2e-3, every 10 ms
    "noise": Perturbation(noise=Signal("random", (2e-3, 2e-3), dwell=0.01, seed=11)),
    # a smooth noise (rate-bounded)
    "noise_sine": Perturbation(noise=Signal("sine", (1e-3, 1e-3), omega=40.0, phase=0.3)),
    "delay": Perturbation(delay=1e-3),
    # all three at once (one compilation covers every perturbed code path)
    "all": Perturbation(Signal("sine", (0.5,), omega=5.0),
                        Signal("random", (2e-3, 2e-3), dwell=0.007, seed=3), 1e-3),
}


@pytest.fixture(scope="module")
def spring():
    return load_problem("spring")


def _starts(n, seed):
    rng = np.random.default_rng(seed)
    return rng.uniform(-5.0, 5.0, (n, 2)), rng.uniform(0.0, 2 * np.pi, n)


def _compare(problem, reference, kind, n, seed, horizon=HORIZON):
    pert = KINDS[kind]
    x0s, phases = _starts(n, seed)
    ro = simulate(problem, reference, x0s, phases,
                  EngineConfig(horizon=horizon, perturbation=pert))
    seeds = pert.seeds(np.arange(n))
    # the perturbation must show: not the nominal loop's event times
    nominal = simulate(problem, reference, x0s, phases, EngineConfig(horizon=horizon))
    moved = [np.max(np.abs(ro.event_times[j][:k] - nominal.event_times[j][:k]))
             for j in range(n) if (k := min(ro.n_events[j], nominal.n_events[j])) > 1]
    assert max(moved) > 1e-5 or np.any(ro.n_events != nominal.n_events), kind
    worst = 0.0
    for j in range(n):
        ref = simulate_perturbed(problem, reference, x0s[j], phases[j], pert, horizon,
                                 tuple(int(s) for s in seeds[j]))
        got = ro.event_times[j][:ro.n_events[j]]
        assert ro.n_events[j] == len(ref), (kind, reference, j, ro.n_events[j], len(ref))
        worst = max(worst, float(np.max(np.abs(got - np.asarray(ref)))))
    assert worst <= TIME_TOL, (kind, reference, worst)
    return worst


def test_all_channels_against_scipy(spring):
    """The three channels at once, 2 trajectories of Case I over 0.3 s (the default run)."""
    _compare(spring, "case1", "all", 2, 1, horizon=0.3)


@pytest.mark.slow
@pytest.mark.parametrize("reference", ["case1", "case2"])
def test_all_channels_against_scipy_long(spring, reference):
    """The three channels at once, 8 trajectories per reference over 1 s."""
    _compare(spring, reference, "all", 8, 3)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["disturbance", "noise", "noise_sine", "delay"])
@pytest.mark.parametrize("reference", ["case1", "case2"])
def test_each_channel_against_scipy(spring, reference, kind):
    """Each channel alone, 8 trajectories per reference."""
    _compare(spring, reference, kind, 8, 2)


def test_inactive_perturbation_is_the_nominal_loop(spring):
    """Zero signals and no delay: the nominal compiled program, bit-identical outputs."""
    x0s, phases = _starts(2, 4)
    config = EngineConfig(horizon=0.3)
    nominal = simulate(spring, "case1", x0s, phases, config)
    zero = Perturbation(Signal("zero", (0.0,)), Signal("random", (0.0, 0.0), dwell=0.1), 0.0)
    assert not zero.active and not config._replace(perturbation=zero).perturbed
    again = simulate(spring, "case1", x0s, phases, config._replace(perturbation=zero))
    for name, a in nominal._asdict().items():
        if a is not None:
            np.testing.assert_array_equal(a, getattr(again, name), err_msg=name)


def test_signal_values_follow_their_definition():
    """Pieces on the grid k dwell, seeded per trajectory, within the bound; a sine's values."""
    sig = Signal("random", (0.5, 2.0), dwell=0.01, seed=5)
    a = np.asarray(sig.value(0.0123, 5))
    assert np.all(np.abs(a) <= [0.5, 2.0])
    np.testing.assert_array_equal(a, np.asarray(sig.value(0.0199, 5)))  # the same piece
    assert not np.array_equal(a, np.asarray(sig.value(0.0201, 5)))  # the next piece
    assert not np.array_equal(a, np.asarray(sig.value(0.0123, 6)))  # another trajectory
    assert int(sig.piece(0.02)) == 2 and int(sig.piece(0.0199999)) == 1
    sine = Signal("sine", (2.0,), omega=3.0, phase=0.5)
    assert float(sine.value(0.7)[0]) == pytest.approx(2.0 * np.sin(3.0 * 0.7 + 0.5), abs=1e-15)
    assert sine.rate_bound() == 6.0 and sig.rate_bound() == np.inf
    seeds = Perturbation(sig, None).seeds(np.array([0, 3]))
    assert seeds.tolist() == [[5, 0], [8, 3]]  # seed + index, per channel


def test_specs_parse_and_replay(spring):
    """A SPEC parses into its signal, and a signal's spec() parses back to the same one."""
    for text in ("constant:0.25", "sine:0.5:3:0.1", "random:0.5:0.01:9", "pieces:0.02:0.1;-0.3"):
        sig = parse_signal(text, 1, "disturbance", 10.0)
        assert parse_signal(sig.spec(), 1, "disturbance", 10.0) == sig
    assert parse_signal("zero", 2, "noise", 10.0) is None
    assert perturbation_of(spring, None, "zero", 0.0, horizon=1.0) is None


@pytest.mark.parametrize("args, field", [
    (["--disturbance", "random:-0.5:0.01"], "disturbance"),  # a negative bound
    (["--disturbance", "sine:-1:3"], "disturbance"),
    (["--noise", "random:0.1:0"], "noise"),  # dwell 0
    (["--noise", "constant:1,2,3"], "noise"),  # 3 components for 2 states
    (["--delay", "2"], "delay"),  # larger than the horizon
    (["--delay=-1e-3"], "delay"),
    (["--disturbance", "gust:1"], "disturbance"),  # an unknown kind
])
def test_bad_input_is_one_line_exit_2(args, field, capsys):
    assert main(["simulate", "--horizon", "1", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{field}:" in err[0], err


def test_function_signal_from_the_problem_file(tmp_path, spring):
    """``function:NAME`` looks the function up in the problem file; the wrong shape, or a
    value beyond its bound, is an input error."""
    path = tmp_path / "my_problem.py"
    path.write_text(
        "import jax.numpy as jnp\n"
        "from etverify.problem import load_problem\n"
        "PROBLEM = load_problem('spring')\n"
        "def gust(t):\n    return jnp.array([0.3 * jnp.sin(2.0 * t)])\n"
        "def two(t):\n    return jnp.array([t, t])\n")
    spec = f"{path}:PROBLEM"
    sig = parse_signal("function:gust:0.3", 1, "disturbance", 5.0, spec)
    assert sig.kind == "function" and float(sig.value(1.0)[0]) == pytest.approx(
        0.3 * np.sin(2.0))
    with pytest.raises(InputError, match="returning 1 numbers"):
        parse_signal("function:two", 1, "disturbance", 5.0, spec)
    with pytest.raises(InputError, match="within its bound"):
        parse_signal("function:gust:0.1", 1, "disturbance", 5.0, spec)
    with pytest.raises(InputError, match="function named"):
        parse_signal("function:nothing", 1, "disturbance", 5.0, spec)


# ================================================================================== sweeps

SWEEP = {"problem": {"name": "spring", "reference": "case1"},
         "initial_states": {"sampling": "uniform", "lo": [-5.0, -5.0], "hi": [5.0, 5.0]},
         "phases": {"sampling": "grid"},
         "sweep": {"n": 2, "seed": 5, "horizon": 0.3, "chunk": 2},
         "baselines": {"constant_L_sample": 0, "periodic_sample": 0},
         "bounds": {"theorem_T": False},
         "perturbation": {"disturbance": "random:0.5:0.01:7"}}


def test_perturbation_table_and_its_errors():
    from etverify.sweep import config_from_dict

    cfg = config_from_dict(SWEEP)
    assert cfg.disturbance == "random:0.5:0.01:7" and cfg.noise is None
    nominal = {k: v for k, v in SWEEP.items() if k != "perturbation"}
    # an unperturbed config's dict (summary.json, fingerprint) has no perturbation keys
    assert "disturbance" not in config_from_dict(nominal).to_dict()
    assert config_from_dict(nominal).fingerprint() != cfg.fingerprint()
    with pytest.raises(InputError, match="perturbation.wind"):
        config_from_dict({**SWEEP, "perturbation": {"wind": 1.0}})
    bad = config_from_dict({**SWEEP, "perturbation": {"delay": 5.0}})
    with pytest.raises(InputError, match="perturbation.delay"):
        bad.perturbation(load_problem("spring"))


def test_disturbed_ultimate_bound_closed_form(spring):
    """rho_w = 2 ||P E|| w_max / ((1 - sigma) a) and r1_w = mu(max(r, rho_w)) for the spring,
    with P from scipy's Lyapunov solver."""
    from scipy.linalg import solve_continuous_lyapunov

    from etverify.loop import disturbed_ultimate_bound

    A_cl = np.array([[0.0, 1.0], [-20.0, -21.0]])  # A + B K, K = -[20, 20]
    P = solve_continuous_lyapunov(A_cl.T, -np.eye(2))
    for w_max in (0.005, 0.5):
        got = disturbed_ultimate_bound(spring, Perturbation(Signal("constant", (w_max,))))
        rho = 2.0 * np.linalg.norm(P[:, 1]) * w_max / ((1.0 - spring.sigma) * 1.0)
        assert got["rho_w"] == pytest.approx(rho, rel=1e-9)
        ev = np.linalg.eigvalsh(P)
        R = max(spring.r, rho)
        assert got["r1_w"] == pytest.approx(np.sqrt(ev[1] / ev[0]) * R, rel=1e-9)
    assert disturbed_ultimate_bound(spring, Perturbation(delay=1e-3))["r1_w"] is None


@pytest.mark.slow
def test_sweep_compares_perturbed_and_nominal(tmp_path, spring):
    """The report's comparison: both loops on the same sample, each against simulate."""
    from etverify.sweep import config_from_dict, run_sweep
    from etverify.sweep._config import sample_initial_states

    cfg = config_from_dict({**SWEEP, "sweep": {**SWEEP["sweep"], "out": str(tmp_path / "o")}})
    summary = run_sweep(cfg).summary
    pc = summary["perturbation"]
    x0s, phases = sample_initial_states(cfg, 2)
    config = EngineConfig(horizon=0.3)
    pert = Perturbation(Signal("random", (0.5,), dwell=0.01, seed=7))
    nominal = simulate(spring, "case1", x0s, phases, config)
    perturbed = simulate(spring, "case1", x0s, phases, config._replace(perturbation=pert))
    assert pc["nominal"]["updates_per_trajectory"] == pytest.approx(np.mean(nominal.n_events))
    assert pc["perturbed"]["updates_per_trajectory"] == pytest.approx(
        np.mean(perturbed.n_events))
    assert pc["perturbed"]["min_inter_event_s"] == pytest.approx(
        np.min(perturbed.min_inter_event))
    assert pc["ultimate_bound"]["r1_w"] > spring.r1
    assert summary["checks"]["b_ultimate_bound"]["evidence"]["r1"] == pytest.approx(
        pc["ultimate_bound"]["r1_w"])
    assert "Perturbed against nominal loop" in (tmp_path / "o" / "report.md").read_text()
