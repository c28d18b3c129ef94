"""The triggering rules (docs/theory.md section 10) in ``sweep`` / ``verify``: the ``[trigger]``
table and its flags, the saved sweep's identity, the checks per rule, the comparison.

The per-trajectory event counts are checked against :func:`etverify.engine.simulate` called
directly with the rule (not through the sweep's chunks, config or stages).
"""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from etverify.engine import EngineConfig, simulate
from etverify.errors import InputError
from etverify.loop import TriggerSpec, trigger_spec
from etverify.problem import load_problem
from etverify.sweep import ChunkLimitReached, config_from_dict, run_sweep
from etverify.sweep._config import sample_initial_states
from etverify.verdicts import FALSIFIED, VERIFIED

BASE = {"problem": {"name": "spring", "reference": "case1"},
        "initial_states": {"sampling": "uniform", "lo": [-5.0, -5.0], "hi": [5.0, 5.0]},
        "phases": {"sampling": "grid"},
        "sweep": {"n": 6, "seed": 5, "horizon": 1.0, "chunk": 6},
        "baselines": {"constant_L_sample": 0, "periodic_sample": 0},
        "bounds": {"theorem_T": False}}


def _doc(trigger=None, **sweep):
    d = copy.deepcopy(BASE)
    d["sweep"].update(sweep)
    if trigger is not None:
        d["trigger"] = trigger
    return d


# ============================================================================ parsing


def test_trigger_table_parsed_and_canonical():
    assert config_from_dict(_doc()).trigger == "static"
    c = config_from_dict(_doc({"rule": "dynamic", "theta": 10}))
    assert (c.trigger, c.eta_rate, c.theta, c.trigger_period) == ("dynamic", 1.0, 10.0, None)
    assert c.trigger_spec() == TriggerSpec("dynamic", 1.0, 10.0, 1e-3)
    p = config_from_dict(_doc({"rule": "petc", "period": 4e-3}))
    assert (p.trigger, p.eta_rate, p.theta, p.trigger_period) == ("petc", None, None, 4e-3)
    # the compared rules' parameters are allowed; the checked rule is always compared
    m = config_from_dict(_doc({"rule": "petc", "period": 4e-3, "compare": ["dynamic"],
                               "theta": 2}))
    assert m.compare_triggers == ("petc", "dynamic")
    assert m.trigger_spec("dynamic") == TriggerSpec("dynamic", 1.0, 2.0, 4e-3)


def test_trigger_identity_in_fingerprint():
    fps = {config_from_dict(_doc(t)).fingerprint() for t in (
        None, {"rule": "dynamic"}, {"rule": "dynamic", "theta": 2}, {"rule": "petc"},
        {"rule": "petc", "period": 2e-3}, {"compare": ["static", "petc"]})}
    assert len(fps) == 6
    # the default values written out are the same rule
    assert (config_from_dict(_doc({"rule": "dynamic"})).fingerprint()
            == config_from_dict(_doc({"rule": "dynamic", "eta_rate": 1.0})).fingerprint())


@pytest.mark.parametrize("table, field", [
    ({"rule": "girard"}, "trigger.rule"),
    ({"rule": "dynamic", "theta": 0}, "trigger.theta"),
    ({"rule": "dynamic", "eta_rate": -1}, "trigger.eta_rate"),
    ({"rule": "petc", "period": float("inf")}, "trigger.period"),
    ({"rule": "static", "theta": 2}, "trigger.theta"),  # a parameter no rule reads
    ({"rule": "dynamic", "period": 1e-3}, "trigger.period"),
    ({"rule": "petc", "period": "1e-3"}, "trigger.period"),
    ({"compare": "static"}, "trigger.compare"),
    ({"compare": ["static", "periodic"]}, "trigger.compare"),
    ({"compare": ["petc", "petc"]}, "trigger.compare"),
    ({"lambda": 1}, "trigger.lambda"),
])
def test_trigger_table_errors(table, field):
    with pytest.raises(InputError) as exc:
        config_from_dict(_doc(table))
    assert exc.value.field == field


def test_flag_override_drops_the_tables_other_rule():
    # --trigger petc over a [trigger] table of the dynamic rule: its theta is not an error
    c = config_from_dict(_doc({"rule": "dynamic", "theta": 3}), {"trigger": "petc"})
    assert (c.trigger, c.theta, c.trigger_period) == ("petc", None, 1e-3)
    with pytest.raises(InputError) as exc:  # a flag's parameter for another rule is
        config_from_dict(_doc(), {"trigger": "static", "theta": 2.0})
    assert exc.value.field == "trigger.theta"


def test_trigger_spec_flags_names():
    with pytest.raises(InputError) as exc:
        trigger_spec("static", theta=2.0)
    assert exc.value.field == "theta" and "--trigger dynamic" in exc.value.accepted
    assert trigger_spec("petc", period=2e-3).flags() == ["--trigger petc", "--period 0.002"]


def _cli(*argv):
    from etverify.cli import main

    return main(list(argv))


@pytest.mark.parametrize("argv, field", [
    (("--trigger", "dynamic", "--theta", "-1"), "theta"),
    (("--trigger", "petc", "--period", "0"), "period"),
    (("--eta-rate", "nan", "--trigger", "dynamic"), "eta-rate"),
    (("--period", "1e-3"), "trigger.period"),  # the file's rule is static
    (("--compare-triggers", "static,pet"), "compare-triggers"),
    (("--trigger", "petc", "--sigma-check", "0"), "sigma-check"),
    (("--sigma-check", "0.5"), "trigger.sigma_check"),  # the file's rule is static
])
@pytest.mark.parametrize("command", ["sweep", "verify"])
def test_sweep_flags_errors_exit_2(tmp_path, capsys, command, argv, field):
    toml = tmp_path / "c.toml"
    toml.write_text(_toml(BASE))
    rc = _cli(command, str(toml), "--out", str(tmp_path / "out"), *argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and f"error: {field}: expected" in err[0], err
    assert not (tmp_path / "out").exists()


def _toml(d: dict) -> str:
    lines = []
    for table, values in d.items():
        lines.append(f"[{table}]")
        for k, v in values.items():
            lines.append(f"{k} = {json.dumps(v)}")
    return "\n".join(lines) + "\n"


# ====================================================================== sweeps per rule

# (one compilation per rule for the whole file: the same chunk shape, dynamic's lambda and
# theta; a period and a horizon are run-time values)
RULES = {"static": {"rule": "static"}, "dynamic": {"rule": "dynamic", "eta_rate": 1.0},
         "petc": {"rule": "petc", "period": 4e-3}}


@pytest.mark.parametrize("rule", sorted(RULES))
@pytest.mark.slow
def test_sweep_event_counts_equal_the_engine(tmp_path, rule):
    cfg = config_from_dict(_doc(RULES[rule], out=str(tmp_path / rule)))
    res = run_sweep(cfg)
    assert res.summary["trigger"]["rule"] == rule
    # independent path: the sample drawn here and the engine called with the rule directly
    problem = load_problem("spring")
    x0s, phases = sample_initial_states(cfg, 2)
    engine_cfg = EngineConfig(horizon=1.0, trigger=rule, trigger_period=4e-3)
    ro = simulate(problem, "case1", x0s, phases, engine_cfg)
    np.testing.assert_array_equal(res.table["n_events"], ro.n_events)
    np.testing.assert_array_equal(res.table["min_inter_event"], ro.min_inter_event)
    assert np.all(ro.n_events >= 2)
    assert f"trigger {cfg.trigger_spec().label()}" in (tmp_path / rule / "report.md").read_text()


@pytest.mark.slow
def test_resume_refuses_chunks_of_another_rule(tmp_path):
    out = str(tmp_path / "out")
    first = run_sweep(config_from_dict(_doc(out=out, n=12)))
    # the same rule: every chunk is reused (no new chunk allowed, none needed)
    again = run_sweep(config_from_dict(_doc(out=out, n=12)), max_chunks=0)
    np.testing.assert_array_equal(first.table["n_events"], again.table["n_events"])
    for table in ({"rule": "dynamic"}, {"rule": "petc", "period": 2e-3}):
        with pytest.raises(ChunkLimitReached):  # another rule: nothing to reuse
            run_sweep(config_from_dict(_doc(table, out=out, n=12)), max_chunks=0)
    other = run_sweep(config_from_dict(_doc({"rule": "dynamic"}, out=out, n=12)))
    assert not np.array_equal(first.table["n_events"], other.table["n_events"])


def test_dynamic_decrease_is_that_of_V_plus_eta(tmp_path):
    """Case I: V + eta decreases with margin (docs/theory.md section 10). V alone does not:
    measured before the engine's margin included eta', the dynamic rule's V-only margin from
    x0 = (5, -1) was +0.071, so this test fails on a V-only margin."""
    cfg = config_from_dict(_doc({"rule": "dynamic"}, out=str(tmp_path / "d"), horizon=4.0))
    c = run_sweep(cfg).summary["checks"]["c_decrease"]
    assert c["status"] != FALSIFIED
    assert c["evidence"]["max_margin"] <= c["evidence"]["tolerance"]
    assert "V + eta" in c["check"] and "rule_note" in c["evidence"]


def test_petc_checks_the_period_not_T(tmp_path):
    cfg = config_from_dict(_doc({"rule": "petc", "period": 4e-3}, out=str(tmp_path / "p")))
    a = run_sweep(cfg).summary["checks"]["a_inter_event_T"]
    assert a["status"] == VERIFIED and a["evidence"]["period"] == 4e-3
    assert a["evidence"]["observed_min_gap"] >= 4e-3 - 4e-10


@pytest.mark.slow
@pytest.mark.parametrize("period, falsified, exits_broken", [
    (0.1, True, 0), (0.05, False, 6), (1e-3, False, 0)])
def test_petc_decrease_long_and_short_period(tmp_path, period, falsified, exits_broken):
    """eqn:Vdot_neg between samples on Case I (6 trajectories, 10 s): FALSIFIED at h = 100 ms
    in intervals that start outside the r-ball; at 50 ms it holds there but breaks on all 6
    in the exit intervals (they start inside the ball: e stale at the exit), reported apart;
    at 1 ms it holds throughout (what the engine shows; docs/theory.md section 10)."""
    cfg = config_from_dict(_doc({"rule": "petc", "period": period}, out=str(tmp_path / "p"),
                                horizon=10.0))
    c = run_sweep(cfg).summary["checks"]["c_decrease"]
    assert (c["status"] == FALSIFIED) == falsified, c["evidence"]
    assert c["evidence"]["exit_intervals"]["trajectories_above_tolerance"] == exits_broken
    if falsified:
        assert "--trigger petc" in c["evidence"]["counterexample"]["replay"]


# ========================================================================= comparison


@pytest.mark.slow
def test_comparison_same_sample_each_rule_as_the_engine(tmp_path):
    out = tmp_path / "cmp"
    cfg = config_from_dict(_doc({"rule": "dynamic", "compare": ["static", "petc"],
                                 "period": 4e-3}, out=str(out)))
    res = run_sweep(cfg)
    problem = load_problem("spring")
    x0s, phases = sample_initial_states(cfg, 2)
    comp = res.summary["trigger_comparison"]
    assert list(comp) == ["dynamic", "static", "petc"]
    for rule in ("static", "dynamic", "petc"):
        ro = simulate(problem, "case1", x0s, phases,
                      EngineConfig(horizon=1.0, trigger=rule, trigger_period=4e-3))
        np.testing.assert_array_equal(res.table[f"n_events_{rule}"], ro.n_events)
        n = ro.n_events.astype(float)
        u = comp[rule]["updates_per_trajectory"]
        assert (u["mean"], u["median"], u["max"]) == (np.mean(n), np.median(n), np.max(n))
        assert comp[rule]["min_inter_event_s"] == np.min(ro.min_inter_event)
        gaps = np.diff(ro.event_times, axis=1)
        per_traj = [np.median(g[np.isfinite(g)]) for g in gaps]
        assert comp[rule]["median_inter_event_s"] == np.median(per_traj)
    # the checked rule is the batch itself
    np.testing.assert_array_equal(res.table["n_events_dynamic"], res.table["n_events"])
    report = (out / "report.md").read_text()
    assert "## Triggering rules compared" in report
    assert "| petc (h 0.004 s) |" in report and "| dynamic (lambda 1, theta 1) |" in report
    png = (out / "figures" / "trigger_comparison.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    with np.load(out / "inter_event.npz") as z:
        assert int(z["counts_petc"].sum()) == int(np.sum(np.maximum(ro.n_events - 1, 0)))
    # resumed: every chunk of every rule reused
    again = run_sweep(cfg, max_chunks=0)
    assert again.summary["trigger_comparison"] == comp
    # etverify figures --sweep draws it again (PNG + PDF), one outline per rule
    from etverify.figures import sweep_figures

    paths = sweep_figures(out, tmp_path / "figs", resimulate=False)
    assert {"trigger_comparison.png", "trigger_comparison.pdf"} <= {p.name for p in paths}


def test_compare_flag(tmp_path):
    from etverify.cli import build_parser
    from etverify.cli._sweep import _overrides

    args = build_parser().parse_args(["sweep", "x.toml", "--compare-triggers", "petc,dynamic",
                                      "--period", "2e-3"])
    cfg = config_from_dict(_doc(), _overrides(args))
    assert cfg.compare_triggers == ("static", "petc", "dynamic")
    assert cfg.trigger_spec("petc").period == 2e-3


# ============================================================================ certify


class _StubResult:
    """What ``certify`` returns, for the command's mapping of the rules (the branch and bound
    itself is tested in tests/test_certify.py)."""

    T_certified, guarantee, premise_verdicts, premises = 1.25e-3, "certified", (), ["p"]
    T_centres, boxes, rounds, converged, seconds = 2e-3, 10, 1, True, 0.5
    stopped_by, disturbance, perturbation = "converged", None, None
    box = {"xt_lo": [0.0, 0.0], "xt_hi": [1.0, 1.0], "reference_time_lo": 0.0,
           "reference_time_hi": 0.1}
    V_bar, R0_max, L0_cap, covers, notes = 17.0, 5.6, np.ones(5), "all", ()


def _certify_json(capsys, monkeypatch, *argv):
    import etverify.certify._search as search

    calls = []
    monkeypatch.setattr(search, "certify", lambda *a, **k: calls.append(k) or _StubResult())
    region = () if "--sweep" in argv else ("--x0-box=4.5,4.5:5,5", "--phases", "0:0.1",
                                           "--horizon", "1")
    rc = _cli("certify", *region, "--quiet", *argv)
    out = capsys.readouterr().out.strip().splitlines()
    return rc, json.loads(out[-1]), "\n".join(out[:-1]), calls


def test_certify_dynamic_reports_the_static_bound_with_its_basis(capsys, monkeypatch):
    rc_s, static, _, _ = _certify_json(capsys, monkeypatch)
    rc_d, dyn, text, calls = _certify_json(capsys, monkeypatch, "--trigger", "dynamic",
                                           "--theta", "10")
    assert rc_s == rc_d == 0 and len(calls) == 1
    assert static["trigger"]["rule"] == "static" and "dynamic_basis" not in static
    assert dyn["trigger"] == {"rule": "dynamic", "eta_rate": 1.0, "theta": 10.0,
                              "label": "dynamic (lambda 1, theta 10)"}
    assert dyn["T_certified"] == dyn["T_certified_static"] == static["T_certified"]
    assert dyn["dynamic_at_least_static"] is True and "V <= V + eta" in dyn["dynamic_basis"]
    # the event-state argument stops at a re-exit from the r-ball: said, not hidden
    assert dyn["guarantee"] == "conditional" and dyn["guarantee_static"] == "certified"
    assert "r-ball" in dyn["dynamic_condition"]
    assert "certified dynamic bound >= certified static bound" in text


def test_certify_petc_is_the_period_not_certified(capsys, monkeypatch):
    rc, out, text, calls = _certify_json(capsys, monkeypatch, "--trigger", "petc",
                                         "--period", "4e-3")
    assert rc == 0 and not calls  # no branch and bound: the static bound does not apply
    assert out["T_certified"] == 4e-3 and out["guarantee"] == "by construction"
    assert out["period_certified"] is None and "not certified" in out["period_note"]
    assert "not certified" in text


@pytest.mark.parametrize("argv, field", [
    (("--trigger", "petc", "--theta", "2"), "theta"),
    (("--trigger", "dynamic", "--falsify-budget", "5"), "falsify-budget"),
    (("--trigger", "petc", "--falsify-budget", "5"), "falsify-budget"),  # no --sigma-check
    (("--trigger", "petc", "--sigma-check", "0.95"), "sigma-check"),  # not below sigma
    (("--trigger", "petc", "--sigma-check", "1.5"), "sigma-check"),
    (("--sigma-check", "0.5"), "sigma-check"),  # static
])
def test_certify_trigger_errors(capsys, argv, field):
    rc = _cli("certify", "--quiet", *argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and f"error: {field}: expected" in err[0], err


def test_certify_sweep_rule_is_the_default_and_must_agree(tmp_path, capsys, monkeypatch):
    out = tmp_path / "p"
    run_sweep(config_from_dict(_doc({"rule": "petc", "period": 4e-3}, out=str(out))))
    rc, res, _, _ = _certify_json(capsys, monkeypatch, "--sweep", str(out))
    assert rc == 0 and res["trigger"]["rule"] == "petc" and res["T_certified"] == 4e-3
    assert res["observed_min"] >= 4e-3 - 4e-10 and res["sound_on_sweep"] is True
    rc = _cli("certify", "--sweep", str(out), "--trigger", "dynamic", "--quiet")
    assert rc == 2 and "error: trigger: expected the sweep's rule 'petc'" in \
        capsys.readouterr().err


# ============================================================================ figures


@pytest.mark.slow  # (12 s: a traced compilation and PNG + PDF)
def test_figures_trace_uses_the_rule(tmp_path, monkeypatch):
    """The traced run is PETC's: every event on the sample grid k h."""
    import etverify.figures._problem as fp

    traces = []
    real = fp.plot_tracking
    monkeypatch.setattr(fp, "plot_tracking", lambda trace, *a, **k: traces.append(trace)
                        or real(trace, *a, **k))
    h = 4e-3
    paths = fp.problem_figures(load_problem("spring"), "case1", tmp_path, horizon=1.0,
                               trigger=trigger_spec("petc", period=h))
    assert sorted(p.name for p in paths) == sorted(
        f"spring_case1_{k}_petc.{e}" for k in ("trace", "gap_vs_xt") for e in ("png", "pdf"))
    ev = traces[0].event_t
    assert len(ev) > 10
    np.testing.assert_allclose(ev / h, np.round(ev / h), rtol=0, atol=1e-9)
    # (the static rule's would not all be: its minimum gap from this x0 is 4.91 ms,
    # docs/theory.md section 10)


def test_decrease_margins_at_rounding_are_verified_and_counted():
    """Check (c): a margin in (0, 1e-9 alpha3(r)] is the rounding of an equality the theory
    allows (the dynamic rule at t_0); VERIFIED with the count said; above it FALSIFIED; for
    PETC the exit intervals are reported apart and do not decide."""
    from etverify.sweep._checks import check_decrease

    problem = load_problem("spring")
    tol = 1e-9 * float(problem.lyapunov.alpha3(problem.r))
    x0s, phases = np.zeros((3, 2)), np.zeros(3)
    cfg = config_from_dict(_doc({"rule": "dynamic"}))
    # every trajectory reached the horizon: the scope says [0, horizon]
    reached = {"t_end": np.full(3, cfg.horizon)}
    ok = check_decrease(cfg, {**reached,
                              "decrease_margin_max": np.array([-1.0, 0.1 * tol, -2.0])},
                        problem, x0s, phases)
    assert ok.status == VERIFIED and ok.evidence["within_rounding"] == 1
    bad = check_decrease(cfg, {**reached,
                               "decrease_margin_max": np.array([-1.0, 2 * tol, -2.0])},
                         problem, x0s, phases)
    assert bad.status == FALSIFIED and bad.evidence["violations"] == 1
    petc = config_from_dict(_doc({"rule": "petc", "period": 4e-3}))
    res = {**reached, "decrease_margin_max": np.array([-1.0, -1.0, -2.0]),
           "decrease_margin_max_exit": np.array([5.0, -np.inf, -1.0])}
    v = check_decrease(petc, res, problem, x0s, phases)
    exits = v.evidence["exit_intervals"]
    assert v.status == VERIFIED and exits["trajectories_above_tolerance"] == 1
    assert exits["trajectories_with_points"] == 2 and exits["max_margin"] == 5.0
