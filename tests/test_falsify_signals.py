"""``falsify`` over perturbation signals (docs/falsify.md, "Under a perturbation"): bounds
``random:B[:DWELL]`` become searched pieces, a delay ``D`` a delay searched in ``[0, D]``;
every candidate stays within the bounds; the witness's replay command (``pieces:`` signals and
``--delay``) gives its gap again; the no-positive-bound model (docs/perturbation.md) and what
``certify`` says of it."""

from __future__ import annotations

import json
import shlex
from types import SimpleNamespace

import numpy as np
import pytest

import etverify.falsify._search as search_module
from etverify.certify import Region
from etverify.cli import main
from etverify.engine import EngineConfig
from etverify.falsify import falsify
from etverify.loop import Perturbation, Signal, inter_event_bound_model
from etverify.problem.spring import SPRING
from etverify.sweep import DEFAULT_PIECES, parse_signal, search_space_of
from tests.helpers import cli_json

REGION = Region(np.array([-5.0, 3.0]), np.array([-4.0, 5.0]), 2.0, 3.0, 0.05)


def test_bounds_become_searched_pieces_and_delay():
    pert = search_space_of(SPRING, "random:0.5", "random:0.01,0.02:1e-3:7", "2e-3",
                           horizon=0.08, pieces=4)
    w, n = pert.disturbance, pert.noise
    assert w.kind == n.kind == "table" and w.n_pieces == n.n_pieces == 4
    assert w.amplitude == (0.5,) and w.dwell == pytest.approx(0.02)  # horizon / K
    assert n.amplitude == (0.01, 0.02) and n.dwell == 1e-3
    assert pert.lane_delay and pert.delay == 2e-3 and pert.searched
    # other kinds stay fixed signals; the default number of pieces
    fixed = search_space_of(SPRING, "sine:0.1:3", None, None, horizon=1.0)
    assert fixed.disturbance.kind == "sine" and not fixed.searched
    assert search_space_of(SPRING, "random:0.1", None, None, horizon=1.0
                           ).disturbance.n_pieces == DEFAULT_PIECES
    assert search_space_of(SPRING, None, None, None, horizon=1.0) is None
    # one trajectory's values: the pieces signal that replays it, and its spelling parses back
    one = pert.filled(np.full((4, 1), -0.25), np.zeros((4, 2)) + [0.01, -0.02], 1e-3)
    assert one.disturbance.kind == "pieces" and one.delay == 1e-3 and not one.lane_delay
    assert parse_signal(one.noise.spec(), 2, "noise", 1.0) == one.noise


def _fake_rollout(batch: int, rng) -> SimpleNamespace:
    """What the search reads of a Rollout, random gaps (no engine: no compilation)."""
    gaps = rng.uniform(1e-4, 1e-2, batch)
    times = np.stack([np.zeros(batch), gaps], axis=1)
    nan = np.full(batch, np.nan)
    return SimpleNamespace(
        min_inter_event=gaps, min_inter_event_index=np.ones(batch, int), event_times=times,
        n_events=np.full(batch, 2), xt_max_after_entry=nan, t_xt_max_after_entry=nan,
        decrease_margin_max=nan, t_decrease_margin_max=nan, overflow=np.zeros(batch, bool),
        diverged=np.zeros(batch, bool), truncated=np.zeros(batch, bool))


def test_every_candidate_respects_the_bounds(monkeypatch):
    """Every batch the search hands the engine: pieces within ``|v_j| <= B_j`` (with
    candidates on the bounds' corners), delays in ``[0, D]``, the shapes the engine takes;
    the witness's replay is the one trajectory with its own pieces."""
    pert = search_space_of(SPRING, "random:0.5:0.01", "random:0.01,0.02:0.005", "2e-3",
                           horizon=REGION.horizon, pieces=3)
    seen, rng = [], np.random.default_rng(0)

    def fake_simulate(problem, reference, x0s, phases, config, chunk=None, signal_index=None,
                      signal_values=None):
        seen.append((np.array(x0s), np.array(phases), config, signal_values))
        return _fake_rollout(len(x0s), rng)

    monkeypatch.setattr(search_module, "simulate", fake_simulate)
    res = falsify(SPRING, "case1", REGION, EngineConfig(perturbation=pert), budget_s=None,
                  seed=1, batch=64, elites=8, n_initial=128, generations=3)
    *batches, replay = seen
    assert len(batches) == 2 + 3
    for x0s, _, _, values in batches:
        assert values["disturbance"].shape == (64, 3, 1)
        assert values["noise"].shape == (64, 3, 2)
        assert np.all(np.abs(values["disturbance"]) <= 0.5)
        assert np.all(np.abs(values["noise"]) <= np.array([0.01, 0.02]))
        assert np.all((0.0 <= values["delay"]) & (values["delay"] <= 2e-3))
        assert np.all((REGION.x0_lo <= x0s) & (x0s <= REGION.x0_hi))
    first = batches[0][3]
    assert np.any(np.abs(first["disturbance"]) == 0.5) and np.any(first["delay"] == 2e-3)
    # the witness replayed alone: pieces signals, a fixed delay, no run-time values
    _, _, config, values = replay
    assert values is None and config.perturbation.noise.kind == "pieces"
    assert not config.perturbation.searched
    sig = res.details["signals"]
    assert len(sig["noise"]["values"]) == 3 and sig["noise"]["dwell"] == 0.005
    assert 0.0 <= sig["delay"] <= 2e-3
    assert any(f.startswith("--noise pieces:0.005:") for f in sig["flags"])


def test_the_no_bound_model():
    """Noise that jumps by enough to fire the trigger and no delay: no positive bound; a
    delay, a smooth noise or small jumps: one exists (docs/perturbation.md)."""
    def model(pert):
        return inter_event_bound_model(SPRING, pert, 8.0)

    jumps = Signal("random", (0.05, 0.05), dwell=1e-7)
    assert model(Perturbation(noise=jumps))["positive_bound"] is False
    assert model(Perturbation(noise=jumps, delay=1e-3))["positive_bound"] is True
    assert model(Perturbation(noise=Signal("random", (1e-6, 1e-6), dwell=1e-7))
                 )["positive_bound"] is True
    assert model(Perturbation(noise=Signal("sine", (0.05, 0.05), omega=3.0))
                 )["positive_bound"] is True
    assert model(Perturbation(Signal("random", (0.5,), dwell=0.01)))["positive_bound"] is True


def test_certify_says_no_bound_exists(capsys):
    rc = main(["certify", "--noise", "random:0.05:1e-7", "--horizon", "0.05"])
    out = capsys.readouterr().out.strip().splitlines()
    assert rc == 1 and len(out) == 2
    assert "NO POSITIVE INTER-EVENT BOUND EXISTS" in out[0]
    last = json.loads(out[-1])
    assert last["T_certified"] is None and last["guarantee"] == "none"
    cmd = shlex.split(last["falsify_command"])
    assert cmd[:2] == ["etverify", "falsify"] and "--noise" in cmd and "--pieces" in cmd


@pytest.mark.slow
def test_certify_with_another_model_certifies_the_unperturbed_loop(tmp_path):
    rc, out = cli_json(["certify", "--noise", "sine:0.001:5", "--x0-box=-5,3:-4,5",
                        "--phases", "2:3", "--horizon", "0.05", "--budget", "20", "--json"])
    assert rc == 0 and out["certified_loop"] == "unperturbed"
    assert "unperturbed loop" in out["notes"][0]


@pytest.mark.slow
def test_witness_replays_with_its_pieces_and_delay():
    """The replay command of a witness over searched noise and delay gives its gap (1e-12
    relative)."""
    rc, res = cli_json(["falsify", "--x0-box=-5,3:-4,5", "--phases", "2:3", "--horizon",
                        "0.05", "--noise", "random:0.05:1e-4", "--delay", "1e-3", "--pieces",
                        "4", "--batch", "64", "--budget", "1", "--quiet", "--json"])
    assert rc == 0 and "--noise pieces:" in res["replay"].replace("'", "")
    assert res["signals"]["noise"]["dwell"] == 1e-4
    assert len(res["signals"]["noise"]["values"]) == 4
    argv = shlex.split(res["replay"])
    assert argv[:2] == ["etverify", "simulate"]
    rc, again = cli_json(argv[1:])
    assert rc == 0
    assert again["min_inter_event"] == pytest.approx(res["min_inter_event"], rel=1e-12)
    # and the search's own batched run (run-time pieces and delay) saw the same gap
    assert res["search_value"] == pytest.approx(res["min_inter_event"], rel=1e-12)


@pytest.mark.slow
def test_searched_batch_against_scipy():
    """Run-time pieces and delays in one batch (one of them delay 0): each trajectory's
    event times against the independent scipy simulation of its filled perturbation."""
    from etverify.engine import simulate
    from tests.scipy_perturbed import simulate_perturbed

    horizon, K = 0.3, 3
    pert = search_space_of(SPRING, "random:0.5:0.05", "random:0.002:0.02", "1e-3",
                           horizon=horizon, pieces=K)
    rng = np.random.default_rng(5)
    n = 4
    x0s, phases = rng.uniform(-5, 5, (n, 2)), rng.uniform(0, 2 * np.pi, n)
    values = {"disturbance": rng.uniform(-0.5, 0.5, (n, K, 1)),
              "noise": rng.uniform(-0.002, 0.002, (n, K, 2)),
              "delay": np.array([0.0, 1e-3, 4e-4, 7e-4])}
    ro = simulate(SPRING, "case1", x0s, phases, EngineConfig(horizon=horizon, perturbation=pert),
                  signal_values=values)
    for j in range(n):
        one = pert.filled(values["disturbance"][j], values["noise"][j], values["delay"][j])
        ref = simulate_perturbed(SPRING, "case1", x0s[j], phases[j], one, horizon, (0, 0))
        got = ro.event_times[j][:ro.n_events[j]]
        assert ro.n_events[j] == len(ref), (j, ro.n_events[j], len(ref))
        assert np.max(np.abs(got - np.asarray(ref))) <= 1e-7, j
