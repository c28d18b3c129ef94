"""Sweeps: config validation, planted faults, resume and seed determinism, sharding, replay.

The planted faults are designs where the paper's guarantees must not come out VERIFIED:
a trigger radius below Case II's smallest admissible r (no T exists), L(R) scaled by 0.2 (the
trigger then lets the Lyapunov decrease fail), and a horizon too short to reach the r-ball
(the ultimate bound is unobserved, so UNKNOWN).
"""

from __future__ import annotations

import json
import os
import shlex
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest

from etverify.cli import main
from etverify.problem import load_problem
from etverify.sweep import (
    ChunkLimitReached,
    SweepConfig,
    config_from_dict,
    load_config,
    run_sweep,
    sample_initial_states,
)
from etverify.verdicts import FALSIFIED, UNKNOWN, VERIFIED

VOLATILE = ("wall_time_s", "peak_rss_mb", "created", "stage_seconds")

BASE_TOML = """
[problem]
name = "spring"
reference = "case1"

[initial_states]
sampling = "uniform"
lo = [-5.0, -5.0]
hi = [5.0, 5.0]

[phases]
sampling = "grid"

[sweep]
n = 8
seed = 3
horizon = 2.0
chunk = 4
"""


def small(tmp_path, name="out", **changes) -> SweepConfig:
    base = dict(problem="spring", reference="case1", n=8, seed=3, horizon=2.0, chunk=4,
                x0_lo=(-3.0, -3.0), x0_hi=(3.0, 3.0), constant_L_sample=0, periodic_sample=0,
                theorem_T=False, out=str(tmp_path / name))
    base.update(changes)
    return SweepConfig(**base)


def run_cli(capsys, *argv):
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def tables_equal(a: dict, b: dict) -> bool:
    assert list(a) == list(b)
    return all(np.array_equal(np.asarray(a[k]), np.asarray(b[k]), equal_nan=True) for k in a)


def stable(summary: dict) -> dict:
    s = dict(summary)
    for k in VOLATILE:
        s.pop(k, None)
    s["config"] = {k: v for k, v in s["config"].items() if k != "out"}
    return s


# ----------------------------------------------------------------------------- bad configs


def write(tmp_path, text, name="c.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


@pytest.mark.parametrize("edit, key", [
    (lambda t: t.replace("n = 8\n", ""), "sweep.n"),  # missing key
    (lambda t: t.replace("n = 8", 'n = "eight"'), "sweep.n"),  # wrong type
    (lambda t: t.replace("n = 8", "n = 0"), "sweep.n"),  # N <= 0
    (lambda t: t.replace("n = 8", "n = -4"), "sweep.n"),
    (lambda t: t.replace('name = "spring"', 'name = "nosuch"'), "problem.name"),
    (lambda t: t.replace('reference = "case1"', 'reference = "case9"'), "problem.reference"),
    (lambda t: t.replace("lo = [-5.0, -5.0]", "lo = [6.0, -5.0]"), "initial_states.lo"),
    (lambda t: t.replace("horizon = 2.0", "horizon = -1.0"), "sweep.horizon"),
    (lambda t: t.replace('sampling = "grid"', 'sampling = "spiral"'), "phases.sampling"),
    (lambda t: t.replace("seed = 3", "seed = 3\nbogus = 1"), "sweep.bogus"),
    (lambda t: t + "\n[initial_states\n", "CONFIG"),  # malformed TOML
])
def test_bad_config_one_line_exit_2_nothing_written(tmp_path, capsys, edit, key):
    out = tmp_path / "never"
    path = write(tmp_path, edit(BASE_TOML))
    code, _, err = run_cli(capsys, "sweep", path, "--out", out, "--quiet")
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and key in lines[0], err
    assert not out.exists()


def test_unreadable_config(tmp_path, capsys):
    code, _, err = run_cli(capsys, "verify", tmp_path / "missing.toml", "--quiet")
    assert code == 2 and len(err.strip().splitlines()) == 1 and "CONFIG" in err
    directory = tmp_path / "adir.toml"
    directory.mkdir()
    code, _, err = run_cli(capsys, "sweep", directory, "--quiet")
    assert code == 2 and len(err.strip().splitlines()) == 1


def test_flag_overrides_and_bad_flag(tmp_path, capsys):
    path = write(tmp_path, BASE_TOML)
    cfg = load_config(path, {"n": 5, "seed": 9, "reference": "case2"})
    assert (cfg.n, cfg.seed, cfg.reference) == (5, 9, "case2")
    code, _, err = run_cli(capsys, "sweep", path, "--n", "0", "--out", tmp_path / "x")
    assert code == 2 and "sweep.n" in err and not (tmp_path / "x").exists()


def test_builtin_configs_parse():
    for name in ("case1", "case2"):
        cfg = load_config(f"experiments/{name}.toml")
        assert cfg.n == 16384 and cfg.reference == name
        assert cfg.x0_lo == (-5.0, -5.0) and cfg.x0_hi == (5.0, 5.0)
        x0s, phases = sample_initial_states(cfg, 2)
        assert x0s.shape == (16384, 2) and np.all(np.abs(x0s) <= 5.0)
        assert np.all((phases >= 0) & (phases < 2 * np.pi))


def test_sampling_rules():
    grid = config_from_dict({"problem": {"name": "spring", "reference": "case1"},
                             "initial_states": {"sampling": "grid", "lo": [0.0, 1.0],
                                                "hi": [1.0, 2.0]},
                             "phases": {"sampling": "random"}, "sweep": {"n": 9, "seed": 1}})
    x0s, ph = sample_initial_states(grid, 2)
    assert sorted(set(x0s[:, 0])) == [0.0, 0.5, 1.0] and len({tuple(p) for p in x0s}) == 9
    _, phb = sample_initial_states(grid, 2)
    assert np.array_equal(ph, phb) and np.all((ph >= 0) & (ph < 2 * np.pi))
    other, _ = sample_initial_states(SweepConfig(n=4, seed=1), 2)
    again, _ = sample_initial_states(SweepConfig(n=4, seed=1), 2)
    assert np.array_equal(other, again)
    assert not np.array_equal(other, sample_initial_states(SweepConfig(n=4, seed=2), 2)[0])


def test_sweep_reexports_the_names_of_its_stage_modules():
    """``etverify.sweep`` keeps every public name it had before it was split into modules."""
    import etverify.sweep as sweep
    from etverify.sweep import _bounds as sweep_bounds
    from etverify.sweep import _checks as sweep_checks
    from etverify.sweep import _cluster as cluster
    from etverify.sweep import _config as sweep_config
    from etverify.sweep import _runner as sweep_runner

    names = ("FORMAT X0_SAMPLINGS PHASE_SAMPLINGS L_POLICIES CHECK_NAMES HIST_EDGES REQUIRED "
             "SweepConfig config_from_dict validate load_config resolve_problem "
             "sample_initial_states sample_indices Progress ChunkLimitReached Cluster "
             "connect_cluster reduce_rollout code_hash TheoremT theorem_T replay_command "
             "check_inter_event check_ultimate_bound check_decrease check_accumulation "
             "check_divergence periodic_baseline SweepResult run_sweep report_markdown").split()
    assert set(names) <= set(sweep.__all__)
    assert all(hasattr(sweep, name) for name in names)
    assert sweep.SweepConfig is sweep_config.SweepConfig
    assert sweep.ChunkLimitReached is sweep_runner.ChunkLimitReached
    assert sweep.connect_cluster is cluster.connect_cluster
    assert sweep.theorem_T is sweep_bounds.theorem_T
    assert sweep.check_decrease is sweep_checks.check_decrease


def test_reduced_rates_and_worst_status():
    from types import SimpleNamespace

    from etverify.statistics import finite_stats, rates, reduced_rates
    from etverify.verdicts import worst

    res = {"n_events": np.array([3, 0, 5]), "t_end": np.array([2.0, 0.0, 1.0]),
           "t_first_entry": np.array([1.0, np.nan, 0.0]),
           "events_before_entry": np.array([2, 0, 1])}
    whole, before = reduced_rates(res)
    np.testing.assert_array_equal(whole, [1.5, np.nan, 5.0])
    np.testing.assert_array_equal(before, [2.0, np.nan, np.nan])
    for a, b in zip(rates(SimpleNamespace(**res)), (whole, before)):
        np.testing.assert_array_equal(a, b)
    assert finite_stats(whole) == {"mean": 3.25, "median": 3.25, "min": 1.5, "max": 5.0}
    assert finite_stats([np.nan])["mean"] is None
    assert worst([VERIFIED, UNKNOWN, FALSIFIED]) == FALSIFIED
    assert worst([VERIFIED, UNKNOWN]) == UNKNOWN and worst([]) == UNKNOWN
    assert worst([VERIFIED, VERIFIED]) == VERIFIED


# ------------------------------------------------------------- determinism, resume, outputs


def test_resume_identical_to_uninterrupted_and_same_seed_bit_identical(tmp_path):
    cfg_a = small(tmp_path, "a")
    full = run_sweep(cfg_a)
    # interrupted after one chunk, then after another, then finished
    cfg_b = small(tmp_path, "b")
    with pytest.raises(ChunkLimitReached):
        run_sweep(cfg_b, max_chunks=1)
    assert len(list((tmp_path / "b" / "chunks").glob("main_*.npz"))) == 1
    assert not (tmp_path / "b" / "summary.json").exists()
    resumed = run_sweep(cfg_b)
    assert tables_equal(full.table, resumed.table)
    assert stable(full.summary) == stable(resumed.summary)
    # the files on disk too
    a = np.load(tmp_path / "a" / "trajectories.npz")
    b = np.load(tmp_path / "b" / "trajectories.npz")
    assert tables_equal({k: a[k] for k in a.files}, {k: b[k] for k in b.files})
    # the same seed again from scratch: bit-identical
    again = run_sweep(small(tmp_path, "c"))
    assert tables_equal(full.table, again.table)
    # outputs present and consistent with the format doc
    out = tmp_path / "a"
    mask = os.umask(0)
    os.umask(mask)
    for name in ("summary.json", "trajectories.npz", "trajectories.csv", "inter_event.npz",
                 "report.md"):
        # as a plain open() would leave them (the temp files are 0600 until renamed)
        assert (out / name).stat().st_mode & 0o777 == 0o666 & ~mask, name
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["checks"]) == {"a_inter_event_T", "b_ultimate_bound", "c_decrease",
                                      "d_no_accumulation", "e_no_divergence"}
    assert summary["checks"]["a_inter_event_T"]["status"] == UNKNOWN  # T not computed here
    header = (out / "trajectories.csv").read_text().splitlines()[0].split(",")
    assert header == list(full.table)
    rows = np.genfromtxt(out / "trajectories.csv", delimiter=",", names=True)
    for col in ("x0_1", "phase", "min_inter_event", "xt_final", "n_events"):
        assert np.array_equal(rows[col], full.table[col].astype(np.float64), equal_nan=True)
    hist = np.load(out / "inter_event.npz")
    assert hist["counts"].sum() == np.sum(np.maximum(full.table["n_events"] - 1, 0))


def test_cli_chunk_limit_then_resume(tmp_path, capsys):
    path = write(tmp_path, BASE_TOML)
    out = tmp_path / "cli"
    args = ("sweep", path, "--out", out, "--quiet", "--no-T", "--constant-sample", "0",
            "--periodic-sample", "0")
    code, _, err = run_cli(capsys, *args, "--max-chunks", "1")
    assert code == 3 and "resume" in err
    code, stdout, _ = run_cli(capsys, *args, "--json")
    assert code == 0
    summary = json.loads(stdout.strip().splitlines()[-1])
    assert summary["n_trajectories"] == 8


# ------------------------------------------------------------------------- planted faults


def test_short_horizon_ultimate_bound_unknown_never_verified(tmp_path):
    res = run_sweep(small(tmp_path, horizon=0.05, n=4))
    b = res.summary["checks"]["b_ultimate_bound"]
    assert b["status"] == UNKNOWN
    assert b["evidence"]["never_entered"] == 4
    assert res.summary["overall"] != VERIFIED


def test_r_below_case2_admissible_r_T_check_not_verified(tmp_path):
    # Case II needs r > 0.0075 (the README's reproduction table); at r = 0.005 Theorem 3 gives no T.
    res = run_sweep(small(tmp_path, reference="case2", r=0.005, n=4, theorem_T=True))
    a = res.summary["checks"]["a_inter_event_T"]
    d = res.summary["checks"]["d_no_accumulation"]
    assert not (a["status"] == VERIFIED and d["status"] == VERIFIED)
    assert a["status"] != VERIFIED
    assert "feasibility" in json.dumps(a["evidence"])


def test_L_scaled_by_0p2_falsifies_decrease(tmp_path):
    spring = load_problem("spring")
    orig = spring.lipschitz
    weak = spring.replace(lipschitz=lambda R: 0.2 * orig(R))
    cfg = small(tmp_path, n=8)
    res = run_sweep(cfg, problem=weak, problem_tag="L*0.2", localize_iterations=2)
    c = res.summary["checks"]["c_decrease"]
    assert c["status"] == FALSIFIED
    ce = c["evidence"]["counterexample"]
    assert {"trajectory", "x0", "phase", "event_index", "event_time", "replay"} <= set(ce)
    assert "etverify simulate" in ce["replay"] and "--x0=" in ce["replay"]
    assert res.summary["overall"] == FALSIFIED
    # the honest design on the same states passes (c)
    ok = run_sweep(small(tmp_path, "honest", n=8))
    assert ok.summary["checks"]["c_decrease"]["status"] == VERIFIED


# ---------------------------------------------------------------------- sharding + replay


def test_sharded_over_two_host_devices_and_replay_matches(tmp_path, capsys):
    assert jax.device_count() == 2  # tests/conftest.py: etverify.configure(), a device per core
    res = run_sweep(small(tmp_path, n=8))  # chunks of 4: each sharded over both devices
    t = res.table
    # replay trajectory 5 alone (one device) with the command a FALSIFIED verdict would print
    from etverify.sweep import replay_command

    cmd = replay_command(res_cfg := small(tmp_path, n=8), [t["x0_1"][5], t["x0_2"][5]],
                         t["phase"][5])
    argv = shlex.split(cmd)[1:]
    code, out, _ = run_cli(capsys, *argv)
    assert code == 0 and res_cfg.horizon == 2.0
    rec = json.loads(out.strip().splitlines()[-1])
    assert rec["n_events"] == t["n_events"][5]
    assert rec["min_inter_event"] == pytest.approx(t["min_inter_event"][5], rel=1e-9)
    assert rec["xt_final"] == pytest.approx(t["xt_final"][5], rel=1e-9)


# ------------------------------------------------------------------------------ progress bar


class _Stream:
    def __init__(self, tty):
        self.tty, self.text = tty, ""

    def isatty(self):
        return self.tty

    def write(self, s):
        self.text += s

    def flush(self):
        pass


def test_progress_bar_only_on_a_tty_and_not_quiet(tmp_path):
    tty = _Stream(True)
    run_sweep(small(tmp_path, "p1", n=4, horizon=0.05, chunk=2), quiet=False, stream=tty)
    assert "2/2 chunks" in tty.text and "traj/s" in tty.text and "ETA" in tty.text
    pipe = _Stream(False)
    run_sweep(small(tmp_path, "p2", n=4, horizon=0.05, chunk=2), quiet=False, stream=pipe)
    assert pipe.text == ""
    quiet = _Stream(True)
    run_sweep(small(tmp_path, "p3", n=4, horizon=0.05, chunk=2), quiet=True, stream=quiet)
    assert quiet.text == ""


def test_constant_and_certified_rates_and_periodic_baseline(tmp_path):
    cfg = small(tmp_path, n=4, horizon=1.0, constant_L_sample=2, certified_L_sample=2,
                periodic_sample=2, periodic_rel_tol=0.5)
    s = run_sweep(cfg).summary
    rates = s["rates_hz"]
    assert rates["constant"]["trajectories"] == 2 and rates["certified"]["trajectories"] == 2
    same = rates["constant"]["main_policy_same_trajectories"]["whole_run"]["mean"]
    assert rates["constant"]["whole_run"]["mean"] > same  # constant L fires more often
    pb = s["periodic_baseline"]
    assert pb["sample"] == 2
    # in 1 s these states do not reach the r-ball even when sampled at every step: no period
    # keeps the bound, and the baseline says so rather than inventing one (the step period,
    # the costliest probe, is tried last, once every longer period has failed)
    assert pb["tried"][-1][:2] == [cfg.step, False] and pb["T_s_max"] is None and pb["note"]
    assert not any(ok for _, ok, _ in pb["tried"])


@pytest.mark.slow
def test_periodic_bisection_brackets_the_longest_period(tmp_path):
    cfg = small(tmp_path, n=4, horizon=10.0, periodic_sample=2, periodic_rel_tol=0.5)
    pb = run_sweep(cfg).summary["periodic_baseline"]
    lo, hi = pb["T_s_max"], pb["T_s_fail"]
    assert cfg.step <= lo < hi <= 1.5 * lo * (1 + 1e-12)
    ok = {Ts: good for Ts, good, _ in pb["tried"]}
    assert ok[lo] and not ok[hi]
    assert pb["updates_per_trajectory"] == pytest.approx(10.0 / lo, abs=2)


def test_verify_bound_stage_failure_is_unknown_not_a_traceback(tmp_path):
    def broken(problem, reference, R):
        raise RuntimeError("not ready")

    s = run_sweep(small(tmp_path, n=4, horizon=0.05), bounds=broken).summary
    v = s["verdicts_bounds"]["L_claim"]
    assert v["status"] == UNKNOWN and "bound module unavailable" in v["evidence"]["error"]


def test_resumed_verify_reuses_its_bounds_only_from_the_same_bound_code(tmp_path):
    calls = []

    def bounds(problem, reference, R):
        calls.append(R)
        return {"verdict": VERIFIED, "R": R}

    cfg = small(tmp_path, n=4, horizon=0.05)
    assert run_sweep(cfg, bounds=bounds).summary["verdicts_bounds"]["L_claim"]["status"] == \
        VERIFIED
    run_sweep(cfg, bounds=bounds)  # resumed: the saved bounds are reused
    assert len(calls) == 1
    path = Path(cfg.out) / "chunks" / "bounds.json"
    saved = json.loads(path.read_text())
    saved["key"]["code"] = "an older bound module"
    path.write_text(json.dumps(saved))
    run_sweep(cfg, bounds=bounds)
    assert len(calls) == 2


def test_T_reports_unavailable_bound_module_instead_of_numbers(monkeypatch):
    import sys

    import etverify
    from etverify.sweep import TheoremT, check_inter_event, theorem_T

    monkeypatch.setitem(sys.modules, "etverify.bounds", None)  # import fails
    monkeypatch.delattr(etverify, "bounds", raising=False)
    spring = load_problem("spring")
    Tt = theorem_T(spring, spring.reference("case1"), np.array([1.0, 2.0]))
    assert isinstance(Tt, TheoremT) and Tt.status == "unavailable"
    assert "bound module unavailable" in Tt.reason and np.all(np.isnan(Tt.T))
    res = {"min_inter_event": np.array([0.01, 0.02])}
    v = check_inter_event(SweepConfig(n=2), res, Tt, np.zeros((2, 2)), np.zeros(2), 1e-10)
    assert v.status == UNKNOWN and "bound module unavailable" in v.evidence["reason"]


@pytest.mark.slow
def test_verify_exit_1_on_a_falsified_user_problem_and_replay_reproduces(tmp_path, capsys):
    problem_file = tmp_path / "weak.py"
    problem_file.write_text(textwrap.dedent("""
        from etverify.problem import load_problem

        _spring = load_problem("spring")
        _claimed = _spring.lipschitz
        WEAK = _spring.replace(lipschitz=lambda R: 0.2 * _claimed(R))
    """))
    path = write(tmp_path, BASE_TOML)
    out = tmp_path / "v"
    code, stdout, _ = run_cli(capsys, "verify", path, "--problem", f"{problem_file}:WEAK",
                              "--out", out, "--quiet", "--no-T", "--constant-sample", "0",
                              "--periodic-sample", "0", "--horizon", "10", "--json")
    assert code == 1
    s = json.loads(stdout.strip().splitlines()[-1])
    c = s["checks"]["c_decrease"]
    assert c["status"] == FALSIFIED
    ce = c["evidence"]["counterexample"]
    code, rec_out, _ = run_cli(capsys, *shlex.split(ce["replay"])[1:])
    rec = json.loads(rec_out.strip().splitlines()[-1])
    assert code == 0 and rec["decrease_margin_max"] == pytest.approx(ce["margin"], rel=1e-9)
    assert rec["event_times"][ce["event_index"]] == pytest.approx(ce["event_time"], abs=1e-12)


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("localhost", 0))
        return sock.getsockname()[1]


def test_two_process_distributed_sweep_equals_one_process(tmp_path):
    """Two processes on localhost (jax.distributed's coordination service) share the chunks
    of one sweep; process 0's outputs equal those of a one-process run."""
    import os
    import subprocess
    import sys

    cfg_path = tmp_path / "dist.toml"
    cfg_path.write_text(BASE_TOML.replace("horizon = 2.0\nchunk = 4", "horizon = 0.5\nchunk = 2")
                        + "\n[baselines]\nconstant_L_sample = 4\nperiodic_sample = 0\n"
                        "certified_L_sample = 0\n\n[bounds]\ntheorem_T = false\n")
    out = tmp_path / "dist-out"
    port = _free_port()
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    logs = [(tmp_path / f"p{i}.out", tmp_path / f"p{i}.err") for i in range(2)]
    procs = []
    for i, (so, se) in enumerate(logs):
        with open(so, "w") as fo, open(se, "w") as fe:
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "etverify.cli", "sweep", str(cfg_path), "--out", str(out),
                 "--quiet", "--json", "--coordinator", f"localhost:{port}", "--num-processes",
                 "2", "--process-id", str(i)], stdout=fo, stderr=fe, env=env))
    results = []
    for p, (so, se) in zip(procs, logs):
        try:
            p.wait(timeout=180)
        except subprocess.TimeoutExpired:
            for q in procs:
                q.kill()
            raise AssertionError("distributed sweep hung: " + " | ".join(
                e.read_text()[-1000:] for _, e in logs)) from None
        assert p.returncode == 0, se.read_text()[-2000:]
        results.append(json.loads(so.read_text().strip().splitlines()[-1]))
    lead, worker = results
    assert worker["process_id"] == 1 and worker["num_processes"] == 2
    assert worker["chunks_computed"] >= 1  # the worker simulated part of the batch
    chunks = sorted(p.name for p in (out / "chunks").glob("*.npz"))
    assert chunks == sorted([f"main_{c:05d}.npz" for c in range(4)]
                            + [f"constant_{c:05d}.npz" for c in range(2)])

    one = run_sweep(load_config(cfg_path, {"out": str(tmp_path / "one-out")}))
    assert stable(lead) == stable(one.summary)
    with np.load(out / "trajectories.npz") as a, np.load(tmp_path / "one-out" /
                                                          "trajectories.npz") as b:
        assert tables_equal(dict(a), dict(b))
    with np.load(out / "inter_event.npz") as a, np.load(tmp_path / "one-out" /
                                                         "inter_event.npz") as b:
        assert tables_equal(dict(a), dict(b))
    assert (out / "report.md").exists() and (out / "trajectories.csv").exists()
