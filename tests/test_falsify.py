"""The falsifier (etverify.falsify, ``etverify falsify``) and the bracket of ``etverify
certify``: on a small region and a short horizon, the search's witness is no worse than its own
initial sample (recomputed here through the engine independently of the search), it replays
through ``simulate`` and through the independent scipy reference, and the CLI's help and bad
input behave."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from etverify.certify import Region
from etverify.cli import main
from etverify.engine import EngineConfig, simulate
from etverify.falsify import design_block, falsify, latin_hypercube, to_region
from etverify.problem.spring import SPRING
from tests import scipy_reference as ref
from tests.helpers import cli_json as _cli_json

# A corner of the built-in region (the shortest gaps sit on its faces), a short horizon.
REGION = Region(np.array([-5.0, 3.0]), np.array([-4.0, 5.0]), 2.0, 3.0, 0.5)
BATCH, ELITES, N_INITIAL, GENERATIONS, SEED = 32, 4, 64, 4, 3
CONFIG = EngineConfig(horizon=REGION.horizon)


@pytest.fixture(scope="module")
def result():
    return falsify(SPRING, "case1", REGION, CONFIG, budget_s=None, seed=SEED, batch=BATCH,
                   elites=ELITES, n_initial=N_INITIAL, generations=GENERATIONS)


def _own_initial_sample():
    """The search's initial sample, drawn again from the seed."""
    rng = np.random.default_rng(SEED)
    u = np.concatenate([design_block(BATCH, 3, rng, first=(b == 0))
                        for b in range(N_INITIAL // BATCH)])
    lo = np.append(REGION.x0_lo, REGION.phase_lo)
    hi = np.append(REGION.x0_hi, REGION.phase_hi)
    return to_region(u, lo, hi)


def test_witness_no_worse_than_its_initial_sample(result):
    pts = _own_initial_sample()
    ro = simulate(SPRING, "case1", pts[:, :2], pts[:, 2], CONFIG, chunk=BATCH)  # one compile
    gaps = np.diff(ro.event_times, axis=1)  # every gap, not the engine's running minimum
    sample_min = float(np.nanmin(gaps))
    assert result.evaluations == N_INITIAL + GENERATIONS * BATCH
    assert result.initial_value == pytest.approx(sample_min, abs=1e-12)
    assert result.value <= sample_min + 1e-12
    assert result.value == result.details["min_inter_event"]
    # the witness lies in the region
    assert np.all(REGION.x0_lo <= result.x0) and np.all(result.x0 <= REGION.x0_hi)
    assert REGION.phase_lo <= result.phase <= REGION.phase_hi
    # the history is monotone and ends at the result
    best = [h[2] for h in result.history]
    assert all(b <= a for a, b in zip(best, best[1:])) and best[-1] == result.value


def test_witness_replays_through_simulate_and_scipy(result):
    det = result.details
    one = simulate(SPRING, "case1", result.x0[None, :], np.array([result.phase]), CONFIG)
    assert abs(float(one.min_inter_event[0]) - det["min_inter_event"]) <= 1e-8
    k = det["event_index"]
    assert int(one.min_inter_event_index[0]) == k
    sci = ref.simulate_reference("case1", x0=result.x0, phase=result.phase,
                                 horizon=min(REGION.horizon, det["t_event"] + 0.01))
    et = np.asarray(sci["event_times"])
    assert len(et) > k
    assert abs((et[k] - et[k - 1]) - det["min_inter_event"]) <= 1e-8
    assert abs(et[k] - det["t_event"]) <= 1e-8


def test_design_blocks():
    rng = np.random.default_rng(0)
    n, d = 64, 3
    u = latin_hypercube(n, d, rng)
    for k in range(d):  # one point in each of the n strata of every coordinate
        assert sorted(np.floor(u[:, k] * n).astype(int)) == list(range(n))
    first = design_block(n, d, rng, first=True)
    assert first.shape == (n, d) and np.all((0 <= first) & (first <= 1))
    corners = {tuple(c) for c in first if np.all((c == 0) | (c == 1))}
    assert len(corners) == 2 ** d
    lo, hi = np.array([-5.0, 3.0, 2.0]), np.array([-4.0, 5.0, 3.0])
    x = to_region(np.array([[0.0, 1.0, 1.0], [0.5, 0.5, 0.0]]), lo, hi)
    assert x.tolist() == [[-5.0, 5.0, 3.0], [-4.5, 4.0, 2.0]]


@pytest.mark.parametrize("objective, field", [("max-xt-after-entry", "xt_max_after_entry"),
                                              ("max-decrease", "decrease_margin_max")])
def test_other_objectives_report_the_replayed_maximum(objective, field):
    # A box around the reference's start so that trajectories enter the r-ball in time.
    xd = ref.reference_state("case1", 0.0)
    region = Region(xd - 0.02, xd + 0.02, 0.0, 0.0, REGION.horizon)
    res = falsify(SPRING, "case1", region, CONFIG, objective=objective, budget_s=None,
                  seed=1, batch=BATCH, elites=ELITES, n_initial=BATCH, generations=1)
    one = simulate(SPRING, "case1", res.x0[None, :], np.array([res.phase]), CONFIG)
    assert math.isfinite(res.value)
    assert float(getattr(one, field)[0]) == pytest.approx(res.value, abs=1e-12)
    assert res.value >= res.initial_value
    assert res.threshold == (SPRING.r1 if objective == "max-xt-after-entry" else 0.0)


@pytest.mark.slow
def test_cli_falsify_json_and_certify_bracket(tmp_path, capsys):
    box, phases = "--x0-box=-5,3:-4,5", "2:3"
    rc, o = _cli_json(["falsify", box, "--phases", phases, "--horizon", "0.5", "--budget", "1",
                       "--batch", "32", "--seed", "2", "--json", "--quiet"])
    assert rc == 0
    for key in ("min_inter_event", "x0", "phase", "event_index", "t_event", "replay",
                "evaluations", "seconds"):
        assert key in o
    assert o["evaluations"] >= 32
    # the replay command reproduces the witness
    replay = o["replay"].split()
    assert replay[:2] == ["etverify", "simulate"]
    rc, s = _cli_json(replay[1:])
    assert rc == 0 and abs(s["min_inter_event"] - o["min_inter_event"]) <= 1e-8
    path = tmp_path / "witness.json"
    path.write_text(json.dumps(o) + "\n")
    rc, c = _cli_json(["certify", box, "--phases", phases, "--horizon", "0.5", "--budget", "5",
                       "--rtol", "0.5", "--witness", str(path), "--json", "--quiet"])
    assert rc == 0
    lo, hi = c["bracket"]
    assert lo == c["T_certified"] and 0 < lo <= hi
    assert abs(hi - o["min_inter_event"]) <= 1e-8 and hi == c["witness_min_inter_event"]
    assert c["bracket_ratio"] == pytest.approx(hi / lo)
    # a witness from outside the certified region is refused before any work
    capsys.readouterr()
    assert main(["certify", "--x0-box=0,0:1,1", "--witness", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("etverify certify: error: witness:") and len(err.splitlines()) == 1


@pytest.mark.slow
def test_cli_falsify_other_trigger_replays_and_is_no_static_witness(tmp_path, capsys):
    """``--trigger dynamic``: the rule is in the JSON and in the replay command, which
    reproduces the witness; certify (the static rule's bound) refuses it as a witness."""
    box, phases = "--x0-box=-5,3:-4,5", "2:3"
    rc, o = _cli_json(["falsify", box, "--phases", phases, "--horizon", "0.5", "--budget", "1",
                       "--batch", "32", "--trigger", "dynamic", "--theta", "2", "--json",
                       "--quiet"])
    assert rc == 0 and o["trigger"] == "dynamic" and o["trigger_params"]["theta"] == 2.0
    replay = o["replay"].split()
    assert "--trigger" in replay and replay[replay.index("--trigger") + 1] == "dynamic"
    rc, s = _cli_json(replay[1:])
    assert rc == 0 and s["trigger"] == "dynamic"
    assert abs(s["min_inter_event"] - o["min_inter_event"]) <= 1e-8
    path = tmp_path / "witness.json"
    path.write_text(json.dumps(o) + "\n")
    capsys.readouterr()
    assert main(["certify", box, "--phases", phases, "--witness", str(path)]) == 2
    err = capsys.readouterr().err
    assert "witness" in err and "trigger" in err and len(err.strip().splitlines()) == 1


def test_cli_falsify_help(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["falsify", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for option in ("--x0-box", "--phases", "--horizon", "--budget", "--objective", "--seed",
                   "--json", "max-decrease", "--trigger"):
        assert option in out


@pytest.mark.parametrize("argv, field", [
    (["--budget", "0"], "budget"),
    (["--budget", "-3"], "budget"),
    (["--x0-box=1,1:0,0"], "x0-box"),
    (["--x0-box=1,2,3:4,5,6"], "x0-box"),
    (["--phases", "2:1"], "phases"),
    (["--seed", "-1"], "seed"),
    (["--batch", "12"], "batch"),
    (["--objective", "nope"], "objective"),
    (["--horizon", "0"], "horizon"),
    (["--reference", "case9"], "reference"),
    (["--sigma", "1.5"], "sigma"),
    (["--trigger", "petc", "--objective", "max-decrease"], "objective"),
    (["--eta-rate", "2"], "eta-rate"),
    (["--trigger", "nope"], "trigger"),
])
def test_cli_falsify_bad_input(argv, field, capsys):
    try:
        code = main(["falsify", *argv])
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert field in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_cli_falsify_excess_of_r1_within_the_locator_resolution(tmp_path):
    """The one-state triangle wave has ``r1 = r``: its exits from the r-ball read ~5e-11 past r1
    at located events, below the locator's resolution, so ``max-xt-after-entry`` does not call
    them an excess (as sweep check (b) does not); without the feed-forward ``v`` the offset
    0.125 EXCEEDS."""
    from pathlib import Path

    path = Path(__file__).parent / "user_problems" / "scalar_jump.py"
    argv = ["falsify", "--x0-box=-1:1", "--phases", "2:6", "--horizon", "3", "--budget", "1",
            "--batch", "32", "--objective", "max-xt-after-entry", "--json", "--quiet"]
    rc, o = _cli_json(argv + ["--problem", f"{path}:SCALAR"])
    assert rc == 0 and o["value"] > o["threshold"]  # the located exit reads past r1 = r
    assert o["within_locator_resolution"] and o["exceeds_threshold"] is False
    assert o["value"] - o["threshold"] <= o["locator_resolution"]
    offset = tmp_path / "offset.py"
    offset.write_text(path.read_text().replace("    return -k * xt + v - a * x - jnp.sin(x)",
                                               "    return -k * xt - a * x - jnp.sin(x)"))
    rc, o = _cli_json(argv + ["--problem", f"{offset}:SCALAR"])
    assert o["exceeds_threshold"] is True and o["value"] > 0.1
    assert o["within_locator_resolution"] is False


def test_the_largest_excursion_search_starts_half_its_first_block_near_the_reference():
    """``max-xt-after-entry``: a space-filling sample of the built-in box almost never starts
    within a few r of the reference's own state, where the largest post-entry excursions
    start; half of the first block does (those inside the box), the rest stays the design's."""
    from etverify.falsify._search import _with_near_reference_starts

    reference = SPRING.reference("case1")
    r = float(SPRING.r)
    lo, hi = np.array([-5.0, -5.0, 0.0]), np.array([5.0, 5.0, 2 * math.pi])
    rng = np.random.default_rng(4)
    u = design_block(64, 3, rng, first=True)
    out = _with_near_reference_starts(u, SPRING, reference, lo, hi, rng)
    np.testing.assert_array_equal(out[:32], u[:32])
    points = to_region(out[32:], lo, hi)
    xd = np.array([np.asarray(reference.initial(p)[0]) for p in points[:, 2]])
    dist = np.linalg.norm(points[:, :2] - xd, axis=1)
    assert np.all((dist >= r * (1 - 1e-9)) & (dist <= 1.3 * r * (1 + 1e-9))), dist / r
    # a box that no start near the reference lies in keeps the design's points
    far_lo, far_hi = np.array([4.0, 4.0, 0.0]), np.array([5.0, 5.0, 0.1])
    np.testing.assert_array_equal(
        _with_near_reference_starts(u, SPRING, reference, far_lo, far_hi, rng), u)
