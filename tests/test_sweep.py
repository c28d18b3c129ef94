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
from tests.helpers import run_cli, sweep_toml

VOLATILE = ("wall_time_s", "peak_rss_mb", "created", "stage_seconds")

BASE_TOML = sweep_toml(5.0, n=8, seed=3, horizon=2.0, chunk=4)


def small(tmp_path, name="out", **changes) -> SweepConfig:
    base = dict(problem="spring", reference="case1", n=8, seed=3, horizon=2.0, chunk=4,
                x0_lo=(-3.0, -3.0), x0_hi=(3.0, 3.0), constant_L_sample=0, periodic_sample=0,
                theorem_T=False, out=str(tmp_path / name))
    base.update(changes)
    return SweepConfig(**base)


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
    (lambda t: t + '\n[bounds]\nreference_set = "disc"\n', "reference_set"),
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


def test_a_problem_file_beside_the_config_is_found_from_another_folder(tmp_path,
                                                                       monkeypatch):
    """``name = "mine.py:P"`` is read relative to the working directory, and, where no such
    file is there, relative to the config's folder (the path is rewritten to one that
    exists, for the summary and the replay commands)."""
    from etverify.sweep import resolve_problem

    sub = tmp_path / "exp"
    sub.mkdir()
    (sub / "mine.py").write_text("from etverify.problem.spring import make_spring\n"
                                 "P = make_spring(r=0.02, name='mine')\n")
    (sub / "c.toml").write_text(textwrap.dedent("""\
        [problem]
        name = "mine.py:P"
        reference = "case1"
        [initial_states]
        sampling = "uniform"
        lo = [4.0, -1.0]
        hi = [5.0, 0.0]
        [phases]
        sampling = "grid"
        lo = 0.0
        hi = 1.0
        [sweep]
        n = 4
        seed = 1
        horizon = 1.0
        """))
    monkeypatch.chdir(tmp_path)
    cfg = load_config("exp/c.toml")
    assert Path(cfg.problem.rsplit(":", 1)[0]).resolve() == (sub / "mine.py").resolve()
    problem, _ = resolve_problem(cfg)
    assert problem.name == "mine" and problem.r == 0.02
    # a file of that name in the working directory wins
    (tmp_path / "mine.py").write_text("from etverify.problem.spring import make_spring\n"
                                      "P = make_spring(r=0.03, name='here')\n")
    assert load_config("exp/c.toml").problem == "mine.py:P"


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


def test_sweep_exports_its_jobs_and_not_its_plumbing():
    """``etverify.sweep`` exports what a user calls (each the object of its stage module), not
    the stages' plumbing (file formats, hashes, runners)."""
    import etverify.sweep as sweep
    from etverify.sweep import _bounds as sweep_bounds
    from etverify.sweep import _checks as sweep_checks
    from etverify.sweep import _cluster as cluster
    from etverify.sweep import _config as sweep_config
    from etverify.sweep import _runner as sweep_runner

    names = ("X0_SAMPLINGS PHASE_SAMPLINGS L_POLICIES CHECK_NAMES SweepConfig config_from_dict "
             "load_config resolve_problem sample_initial_states ChunkLimitReached Cluster "
             "connect_cluster TheoremT theorem_T replay_command check_inter_event "
             "check_ultimate_bound check_decrease check_accumulation check_divergence "
             "periodic_baseline SweepResult run_sweep verify load_sweep report_markdown").split()
    assert set(names) <= set(sweep.__all__)
    assert all(hasattr(sweep, name) for name in sweep.__all__)
    for plumbing in ("npz_bytes", "read_json", "code_hash", "reduce_rollout", "Runner",
                     "Progress", "prepare", "SweepInputs"):
        assert plumbing not in sweep.__all__ and not hasattr(sweep, plumbing), plumbing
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


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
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


def test_overlapped_stages_equal_the_sequential_order(tmp_path, monkeypatch):
    """The bound module and the baselines beside the batch compute what they compute one
    after the other (ETVERIFY_SWEEP_OVERLAP=0), chunk files included."""
    base = dict(n=4, horizon=0.3, chunk=2, constant_L_sample=2, periodic_sample=2,
                periodic_rel_tol=0.5)
    side = run_sweep(small(tmp_path, "side", **base))
    monkeypatch.setenv("ETVERIFY_SWEEP_OVERLAP", "0")
    seq = run_sweep(small(tmp_path, "seq", **base))
    assert tables_equal(side.table, seq.table)
    assert stable(side.summary) == stable(seq.summary)
    assert side.summary["periodic_baseline"]["tried"]  # the baselines did run
    assert side.summary["rates_hz"]["constant"]["trajectories"] == 2
    names = sorted(p.name for p in (tmp_path / "seq" / "chunks").glob("*.npz"))
    assert names == sorted(p.name for p in (tmp_path / "side" / "chunks").glob("*.npz"))
    for name in names:
        with np.load(tmp_path / "seq" / "chunks" / name) as a, \
                np.load(tmp_path / "side" / "chunks" / name) as b:
            assert tables_equal(dict(a), dict(b)), name


@pytest.mark.slow
def test_periodic_bisection_brackets_the_longest_period(tmp_path):
    cfg = small(tmp_path, n=4, horizon=10.0, periodic_sample=2, periodic_rel_tol=0.5)
    pb = run_sweep(cfg).summary["periodic_baseline"]
    lo, hi = pb["T_s_max"], pb["T_s_fail"]
    assert cfg.step <= lo < hi <= 1.5 * lo * (1 + 1e-12)
    ok = {Ts: good for Ts, good, _ in pb["tried"]}
    assert ok[lo] and not ok[hi]
    assert pb["updates_per_trajectory"] == pytest.approx(10.0 / lo, abs=2)


def _unsupported_problem():
    """Spring whose alpha2 goes through erf (no interval rule): the engine runs it as before
    (``1 + 0 * erf(s)`` is exactly 1), the bound module cannot enclose mu."""
    import dataclasses

    import jax.numpy as jnp
    from jax import lax

    spring = load_problem("spring")
    lyap = spring.lyapunov
    alpha2 = lyap.alpha2
    return spring.replace(lyapunov=dataclasses.replace(
        lyap, alpha2=lambda s: alpha2(s) * (1.0 + 0.0 * lax.erf(jnp.asarray(s)))))


def test_verify_bound_stage_unsupported_primitive_is_unknown_a_bug_propagates(tmp_path):
    from etverify.bounds._interpreter import UnsupportedPrimitiveError

    def unsupported(problem, reference, R):
        raise UnsupportedPrimitiveError("erf")

    s = run_sweep(small(tmp_path, "u", n=4, horizon=0.05), bounds=unsupported).summary
    v = s["verdicts_bounds"]["L_claim"]
    assert v["status"] == UNKNOWN
    assert "UnsupportedPrimitiveError" in v["evidence"]["error"] and "'erf'" in \
        v["evidence"]["error"]

    def bug(problem, reference, R):
        raise RuntimeError("a bug in the bound stage")

    for overlap in (True, False):  # beside the batch, and one stage after the other
        with pytest.raises(RuntimeError, match="a bug in the bound stage"):
            run_sweep(small(tmp_path, f"bug{overlap}", n=4, horizon=0.05), bounds=bug,
                      overlap=overlap)


def test_T_unavailable_for_an_unsupported_primitive_in_the_problem(tmp_path):
    res = run_sweep(small(tmp_path, n=4, horizon=0.05, theorem_T=True, certified_L_sample=2),
                    problem=_unsupported_problem(), problem_tag="alpha2 through erf")
    k = res.summary["conservatism"]
    assert k["T_status"] == "unavailable"
    assert "UnsupportedPrimitiveError" in k["T_reason"] and "'erf'" in k["T_reason"]
    assert np.all(np.isnan(res.table["T_theorem"]))
    a = res.summary["checks"]["a_inter_event_T"]
    assert a["status"] == UNKNOWN and "'erf'" in a["evidence"]["reason"]
    # the certified-L table needs mu too: no certified-L rates, and the reason instead
    assert res.summary["rates_hz"]["certified"] is None
    assert "UnsupportedPrimitiveError" in res.summary["rates_hz"]["certified_note"]


def test_a_bug_in_the_bound_module_propagates_not_unknown(monkeypatch):
    import etverify.bounds
    from etverify.sweep import _bounds as sweep_bounds
    from etverify.sweep import certified_table, theorem_T

    def broken(*args, **kwargs):
        raise ZeroDivisionError("a bug")

    spring = load_problem("spring")
    monkeypatch.setattr(sweep_bounds, "_theorem_T_grid", broken)
    with pytest.raises(ZeroDivisionError, match="a bug"):
        theorem_T(spring, spring.reference("case1"), np.array([1.0, 2.0]))
    monkeypatch.setattr(etverify.bounds, "certified_lipschitz_table", broken)
    with pytest.raises(ZeroDivisionError, match="a bug"):
        certified_table(spring, spring.reference("case1"), np.array([1.0, 2.0]))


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


def test_unavailable_T_makes_check_a_unknown_with_the_reason():
    from etverify.sweep import TheoremT, check_inter_event

    Tt = TheoremT(np.full(2, np.nan), "unavailable", "bound module unavailable: reason X")
    res = {"min_inter_event": np.array([0.01, 0.02])}
    v = check_inter_event(SweepConfig(n=2), res, Tt, np.zeros((2, 2)), np.zeros(2), 1e-10)
    assert v.status == UNKNOWN and "reason X" in v.evidence["reason"]


def test_user_problem_file_in_the_chunk_fingerprint(tmp_path, capsys):
    """Saved chunks of a user's problem file are reused only while the file is unchanged."""
    from etverify.sweep._runner import BOUND_SOURCES, ENGINE_SOURCES, code_hash

    problem_file = tmp_path / "mine.py"
    text = textwrap.dedent("""
        from etverify.problem import load_problem

        MINE = load_problem("spring")
    """)
    problem_file.write_text(text)
    path = write(tmp_path, BASE_TOML)
    out = tmp_path / "mine-out"
    args = ("sweep", path, "--problem", f"{problem_file}:MINE", "--out", out, "--quiet",
            "--no-T", "--constant-sample", "0", "--periodic-sample", "0", "--horizon", "0.05",
            "--max-chunks", "1")  # n = 8 in chunks of 4: two chunks
    assert run_cli(capsys, *args)[0] == 3
    first = (out / "chunks" / "main_00000.npz").read_bytes()
    # unchanged file: chunk 0 is reused, so one new chunk finishes the sweep
    assert run_cli(capsys, *args)[0] == 0
    assert (out / "summary.json").exists()
    assert (out / "chunks" / "main_00000.npz").read_bytes() == first
    hashes = [code_hash(names, [problem_file]) for names in (ENGINE_SOURCES, BOUND_SOURCES)]
    problem_file.write_text(text + "# an edit\n")
    assert all(code_hash(names, [problem_file]) != h
               for names, h in zip((ENGINE_SOURCES, BOUND_SOURCES), hashes))
    # edited file: the saved chunks are dropped, the limit stops the run after chunk 0 again
    assert run_cli(capsys, *args)[0] == 3
    assert sorted(p.name for p in (out / "chunks").glob("main_*.npz")) == ["main_00000.npz"]
    problem_file.unlink()
    with pytest.raises(FileNotFoundError):
        code_hash(ENGINE_SOURCES, [problem_file])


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


def test_cluster_session_claims_each_chunk_once_and_ignores_an_earlier_runs_files(tmp_path):
    from concurrent.futures import ThreadPoolExecutor

    from etverify.sweep import BarrierTimeout, Cluster, PeerLost

    folder = tmp_path / "cluster"
    (folder / "oldtoken" / "claims").mkdir(parents=True)
    (folder / "oldtoken" / "claims" / "main.00000").write_text("1\n")  # an earlier run's
    (folder / "ack.1").write_text("oldnonce oldtoken\n")
    (folder / "join.1").write_text("oldnonce\n")
    n = 3
    with ThreadPoolExecutor(n) as pool:
        sessions = list(pool.map(lambda p: Cluster(p, n).session(folder), range(n)))
        assert len({s.root for s in sessions}) == 1 and sessions[0].root.name != "oldtoken"

        def claim_all(session):
            got = []
            while (c := session.claim("main", 60)) is not None:
                got.append(c)
            session.barrier("end")
            return got

        claimed = list(pool.map(claim_all, sessions))
    flat = sorted(c for got in claimed for c in got)
    assert flat == list(range(60))  # every chunk once, chunk 0 too (the stale claim is gone)
    assert not (folder / "oldtoken").exists()
    with pytest.raises(BarrierTimeout):
        sessions[0].barrier("alone", timeout_s=0.2)
    with pytest.raises(PeerLost, match="process 0 of 2 lost"):  # nobody answers: exit 4
        Cluster(1, 2, peer_timeout_s=0.3).session(tmp_path / "nobody")


# jax.distributed.initialize before etverify is imported (as a program embedding etverify
# does): the backend then spans both processes and each must simulate on its local devices
_JAX_FIRST = ("import sys, jax; a = sys.argv[1:]; "
              "jax.distributed.initialize(a[a.index('--coordinator') + 1], 2, "
              "int(a[a.index('--process-id') + 1])); "
              "from etverify.cli import main; sys.exit(main(a))")


@pytest.mark.slow
@pytest.mark.parametrize("launch", ["cli", pytest.param("jax_first", marks=pytest.mark.slow)])
def test_two_process_distributed_sweep_equals_one_process(tmp_path, launch):
    """Two processes on localhost (jax.distributed, claims and barriers as files in the
    output folder) share the chunks of one sweep; process 0's outputs equal those of a
    one-process run."""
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
            start = ["-m", "etverify.cli"] if launch == "cli" else ["-c", _JAX_FIRST]
            procs.append(subprocess.Popen(
                [sys.executable, *start, "sweep", str(cfg_path), "--out", str(out),
                 "--quiet", "--json", "--coordinator", f"localhost:{port}", "--num-processes",
                 "2", "--process-id", str(i)], stdout=fo, stderr=fe, env=env))
    results = []
    for p, (so, se) in zip(procs, logs):
        try:
            p.wait(timeout=600)  # (a shared, loaded machine: a hang, not slowness)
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
    assert worker["jax_distributed"] is True  # import etverify runs nothing: the CLI is first
    claims = sorted(p.name for p in (out / "chunks" / "cluster").glob("*/claims/*"))
    assert claims == sorted([f"main.{c:05d}" for c in range(4)]
                            + [f"constant.{c:05d}" for c in range(2)])  # each claimed once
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


def test_reference_set_default_is_the_trajectory_set(tmp_path):
    """verify's L(R) check runs on the set the reference visits unless told otherwise; the
    paper's ball and the box stay as options."""
    from etverify.sweep import load_config

    assert load_config(write(tmp_path, BASE_TOML)).reference_set == "trajectory"
    for kind in ("trajectory", "ball", "box"):
        path = write(tmp_path, BASE_TOML + f'\n[bounds]\nreference_set = "{kind}"\n',
                     f"{kind}.toml")
        assert load_config(path).reference_set == kind


@pytest.mark.slow
def test_ultimate_bound_exit_at_r1_is_within_the_locator_resolution(tmp_path):
    """For a one-state problem ``r1 = r``: an exit from the r-ball (here after a jump of ``v``)
    fires on the r1-sphere, and the located event, the state at its bracket's right end, reads
    ~3e-11 past it (rate ~1 times event_tol 1e-10). That is within the locator's resolution:
    UNKNOWN, not FALSIFIED. The same file without the feed-forward ``v`` in its controller
    leaves the r-ball by the offset ``0.5 / k = 0.125``: FALSIFIED, with the trajectory."""
    import dataclasses

    path = Path(__file__).parent / "user_problems" / "scalar_jump.py"
    problem = load_problem(f"{path}:SCALAR")
    cfg = small(tmp_path, problem=f"{path}:SCALAR", reference="triangle", n=1, chunk=1,
                x0_sampling="points", x0_lo=(), x0_hi=(), x0_points=((0.9040585374523695,),),
                phase_lo=5.424156065963627, phase_hi=5.424156065963627, horizon=1.5)
    b = run_sweep(cfg, problem=problem).summary["checks"]["b_ultimate_bound"]
    ev = b["evidence"]
    assert 0 < ev["xt_max_after_entry"] - ev["r1"] < ev["example"]["locator_resolution"]
    assert b["status"] == UNKNOWN and "resolution" in ev["reason"]
    no_feed_forward = dataclasses.replace(
        problem, controller=lambda xi: problem.controller(xi) - xi[2:3])
    b = run_sweep(dataclasses.replace(cfg, out=str(tmp_path / "offset")),
                  problem=no_feed_forward).summary["checks"]["b_ultimate_bound"]
    assert b["status"] == FALSIFIED and b["evidence"]["xt_max_after_entry"] > 0.1


@pytest.mark.slow
def test_config_without_a_reference_takes_the_problems_first(tmp_path, capsys):
    """As every command does: a config with no ``[problem] reference`` sweeps the problem's first
    reference (the one-state file's ``triangle``, which ``case1``, the field's old default,
    is not), and the summary and the replay commands name it."""
    path = Path(__file__).parent / "user_problems" / "scalar_jump.py"
    cfg = write(tmp_path, f"""
        [problem]
        name = "{path}:SCALAR"
        [initial_states]
        sampling = "uniform"
        lo = [-1.0]
        hi = [1.0]
        [phases]
        sampling = "grid"
        lo = 0.0
        hi = 1.0
        [sweep]
        n = 2
        seed = 1
        horizon = 0.5
        """)
    out = tmp_path / "out"
    code, _, err = run_cli(capsys, "sweep", cfg, "--out", out, "--quiet", "--no-T", "--json")
    assert code in (0, 1), err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["reference"] == "triangle"
    assert summary["problem"]["reference"] == "triangle"
    assert "--reference triangle" in json.dumps(summary["checks"])


def test_verify_text_says_why_a_check_is_unknown():
    """The terminal summary gives each UNKNOWN check's reason (or the bound stage's error)
    on the line below it, once per text, cut at 160 characters; report.md has all of it."""
    from etverify.cli._sweep import _brief

    long = "bound module unavailable: UnsupportedPrimitiveError: " + "x" * 300
    s = {"problem": {"name": "p", "reference": "r"}, "n_trajectories": 4, "wall_time_s": 1.0,
         "peak_rss_mb": 1.0, "overall": "UNKNOWN",
         "checks": {"a": {"status": "UNKNOWN", "check": "(a) gaps", "evidence": {"reason": long}},
                    "b": {"status": "UNKNOWN", "check": "(b) bound",
                          "evidence": {"reason": "never entered"}},
                    "c": {"status": "VERIFIED", "check": "(c) decrease",
                          "evidence": {"reason": "not shown"}}},
         "verdicts_bounds": {"L": {"status": "UNKNOWN", "check": "L(R) claim",
                                   "evidence": {"error": long}}}}
    lines = _brief(s, "out").splitlines()
    i = lines.index("  UNKNOWN   (a) gaps")
    assert lines[i + 1].strip() == long[:157] + "..."
    assert lines[i + 3].strip() == "never entered"
    assert "not shown" not in "\n".join(lines)
    assert lines[-2] == "  UNKNOWN   L(R) claim"  # the same error is not repeated
