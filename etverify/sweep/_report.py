"""A sweep's outputs: the per-trajectory table, the summary and the files of the output folder.

:func:`write_outputs` writes ``trajectories.npz`` / ``.csv``, ``inter_event.npz``,
``summary.json`` and ``report.md`` (:func:`report_markdown`), each atomically; the layout is
described in ``docs/sweep_format.md``.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from etverify.fileio import (
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_lines,
    atomic_write_text,
    remove_file,
)
from etverify.statistics import finite_stats, reduced_rates
from etverify.sweep._checks import stopped_early, stopped_early_note
from etverify.sweep._runner import HIST_EDGES, npz_bytes
from etverify.verdicts import FALSIFIED, jsonable, worst

if TYPE_CHECKING:  # (the stages import FORMAT from here)
    from etverify.sweep._bounds import TheoremT
    from etverify.sweep._stages import Baselines, Checks, SweepInputs

FORMAT = "etverify-sweep/1"


def _rate_summary(res, idx=None, main=None) -> dict:
    whole, before = reduced_rates(res)
    out = {"whole_run": finite_stats(whole), "before_entry": finite_stats(before),
           "events_total": int(np.sum(res["n_events"])), "trajectories": len(whole),
           "sample_indices": None if idx is None else "evenly spaced, see trajectories.npz"}
    if idx is not None and main is not None:  # the checked batch on the same trajectories
        mw, mb = reduced_rates({k: main[k][idx] for k in ("n_events", "t_end", "t_first_entry",
                                                          "events_before_entry")})
        out["main_policy_same_trajectories"] = {"whole_run": finite_stats(mw),
                                                "before_entry": finite_stats(mb)}
    return out


def trajectory_table(inp: SweepInputs, main: dict, Tt: TheoremT, baselines: Baselines,
                     comparison: dict | None = None) -> dict:
    """The per-trajectory table (``trajectories.npz`` / ``.csv``, see docs/sweep_format.md);
    with a comparison of rules, ``n_events_<rule>`` and ``min_inter_event_<rule>`` too."""
    problem, x0s, phases = inp.problem, inp.x0s, inp.phases
    r1 = float(problem.r1)
    const, cert = baselines.constant, baselines.certified
    idx_c, idx_z = inp.idx_c, inp.idx_z
    N = len(x0s)
    whole, before = reduced_rates(main)
    t = {"index": np.arange(N, dtype=np.int64)}
    for k in range(problem.n):
        t[f"x0_{k + 1}"] = x0s[:, k]
    t["phase"] = phases
    import jax.numpy as jnp

    xt0 = main["xt_at_t0"]
    t["mu0"] = np.asarray(problem.lyapunov.mu(jnp.asarray(np.maximum(xt0, problem.r))),
                          np.float64)
    t["xt_at_t0"] = xt0
    t["T_theorem"] = Tt.T
    t["n_events"] = main["n_events"].astype(np.int64)
    t["min_inter_event"] = main["min_inter_event"]
    t["min_inter_event_index"] = main["min_inter_event_index"].astype(np.int64)
    t["min_inter_event_time"] = main["min_inter_event_time"]
    with np.errstate(divide="ignore", invalid="ignore"):
        t["ratio_min_gap_over_T"] = main["min_inter_event"] / Tt.T
    for k in ("t_first_entry", "t_first_entry_r1", "events_before_entry", "xt_max_after_entry",
              "xt_final", "decrease_margin_max", "decrease_margin_max_exit"):
        t[k] = main[k]
    t["events_before_entry"] = t["events_before_entry"].astype(np.int64)
    t["rate_hz"] = whole
    t["rate_before_entry_hz"] = before
    n_c = np.full(N, -1, np.int64)
    r_c = np.full(N, np.nan)
    rb_c = np.full(N, np.nan)
    if const is not None:
        cw, cb = reduced_rates(const)
        n_c[idx_c] = const["n_events"]
        r_c[idx_c] = cw
        rb_c[idx_c] = cb
    t["n_events_constant"] = n_c
    t["rate_constant_hz"] = r_c
    t["rate_before_entry_constant_hz"] = rb_c
    n_z = np.full(N, -1, np.int64)
    r_z = np.full(N, np.nan)
    if cert is not None:
        n_z[idx_z] = cert["n_events"]
        r_z[idx_z] = reduced_rates(cert)[0]
    t["n_events_certified"] = n_z
    t["rate_certified_hz"] = r_z
    for k in ("overflow", "diverged", "truncated"):
        t[k] = main[k].astype(bool)
    t["t_end"] = main["t_end"]
    t["jumps"] = main["jumps"].astype(np.int64)
    # per-trajectory check codes: 1 pass, 0 fail, -1 undecided
    gap, T = main["min_inter_event"], Tt.T
    if inp.engine_cfg.trigger == "petc":  # (a) against the period (see check_inter_event)
        h = inp.engine_cfg.trigger_period
        a = np.where(~np.isfinite(gap), -1,
                     np.where(gap >= h - 4 * inp.engine_cfg.event_tol, 1, 0))
    else:
        a = np.where(~np.isfinite(T) | ~np.isfinite(gap), -1, np.where(gap >= T, 1, 0))
    entered = np.isfinite(main["t_first_entry"])
    b = np.where(~entered, -1, np.where(main["xt_max_after_entry"] <= r1, 1, 0))
    m = main["decrease_margin_max"]
    c = np.where(~np.isfinite(m), -1, np.where(m <= 0, 1, 0))
    d = np.where(main["overflow"].astype(bool), 0, np.where(main["truncated"].astype(bool), -1, 1))
    e = np.where(main["diverged"].astype(bool), 0, 1)
    for name, code in zip("abcde", (a, b, c, d, e)):
        t[f"check_{name}"] = code.astype(np.int8)
    for rule, res in (comparison or {}).items():
        t[f"n_events_{rule}"] = res["n_events"].astype(np.int64)
        t[f"min_inter_event_{rule}"] = res["min_inter_event"]
    return t


def trigger_comparison(cfg, comparison: dict | None) -> dict | None:
    """Per compared rule: updates per trajectory (mean, median, max), the smallest inter-event
    time over the batch, the median over trajectories of each trajectory's median gap, and
    the run flags (``summary.json``'s ``trigger_comparison``)."""
    if not comparison:
        return None
    out = {}
    for rule, res in comparison.items():
        n = np.asarray(res["n_events"], np.float64)
        gaps, med = res["min_inter_event"], res["median_inter_event"]
        out[rule] = {
            "label": cfg.trigger_spec(rule).label(), "trajectories": int(n.size),
            "updates_per_trajectory": {"mean": float(np.mean(n)),
                                       "median": float(np.median(n)), "max": int(np.max(n))},
            "min_inter_event_s": float(np.min(gaps[np.isfinite(gaps)]))
            if np.any(np.isfinite(gaps)) else None,
            "median_inter_event_s": float(np.median(med[np.isfinite(med)]))
            if np.any(np.isfinite(med)) else None,
            "events_total": int(np.sum(res["n_events"])),
            "overflow": int(np.sum(res["overflow"])), "diverged": int(np.sum(res["diverged"])),
            "truncated": int(np.sum(res["truncated"]))}
    return out


def perturbation_comparison(inp: SweepInputs, main: dict, nominal: dict) -> dict:
    """The perturbed loop against the nominal one on the same initial states and phases:
    updates, the smallest gap, the largest ``||xt||`` after the first entry into the r-ball
    (against ``r1`` and the disturbed bound ``r1_w`` of docs/theory.md section 11)
    (``summary.json``'s ``perturbation``)."""
    from etverify.loop import disturbed_ultimate_bound

    pert = inp.engine_cfg.perturbation
    bound = disturbed_ultimate_bound(inp.problem, pert)

    def side(res):
        gaps, xt = res["min_inter_event"], res["xt_max_after_entry"]
        entered = np.isfinite(res["t_first_entry"])
        return {"updates_per_trajectory": float(np.mean(res["n_events"])),
                "min_inter_event_s": float(np.min(gaps[np.isfinite(gaps)]))
                if np.any(np.isfinite(gaps)) else None,
                "entered": int(np.sum(entered)),
                "xt_max_after_entry": float(np.nanmax(xt)) if np.any(entered) else None,
                "decrease_margin_max": float(np.max(res["decrease_margin_max"])),
                "overflow": int(np.sum(res["overflow"])),
                "diverged": int(np.sum(res["diverged"]))}

    ratio = np.asarray(main["n_events"], np.float64) / np.maximum(nominal["n_events"], 1)
    return {"flags": " ".join(pert.flags()), "perturbed": side(main), "nominal": side(nominal),
            "updates_ratio_median": float(np.median(ratio)), "r1": float(inp.problem.r1),
            "ultimate_bound": jsonable(bound)}


def build_summary(inp: SweepInputs, main: dict, table: dict, Tt: TheoremT, checks: Checks,
                  baselines: Baselines, bounds_out: dict | None,
                  comparison: dict | None = None, nominal: dict | None = None) -> dict:
    """``summary.json`` less its run-time fields (see docs/sweep_format.md)."""
    cfg, problem, reference = inp.cfg, inp.problem, inp.reference
    r1 = float(problem.r1)
    const, cert = baselines.constant, baselines.certified
    idx_c, idx_z = inp.idx_c, inp.idx_z
    extra = checks.bounds
    checks = checks.sweep
    N = len(main["n_events"])

    def flags(res):
        return {"trajectories": len(res["n_events"]),
                "overflow": int(np.sum(res["overflow"])),
                "diverged": int(np.sum(res["diverged"])),
                "truncated": int(np.sum(res["truncated"]))}

    ratio = table["ratio_min_gap_over_T"]
    xt_max = main["xt_max_after_entry"]
    all_verdicts = dict(checks)
    all_verdicts.update(extra)
    s = {
        "format": FORMAT,
        "config": cfg.to_dict(),
        "problem": {"name": problem.name, "reference": reference.name, "r": float(problem.r),
                    "r1": r1, "sigma": float(problem.sigma), "n": problem.n},
        "n_trajectories": N,
        "trigger": _trigger_summary(cfg),
        "flags": flags(main),
        "checks": {k: v.to_dict() for k, v in checks.items()},
        "overall": worst(v.status for v in all_verdicts.values()),
        "stopped_early": stopped_early(cfg, main),
        "conservatism": {
            "min_inter_event_s": finite_stats(main["min_inter_event"]),
            "T_theorem_s": finite_stats(Tt.T),
            "T_status": Tt.status, "T_reason": Tt.reason,
            "ratio_min_gap_over_T": finite_stats(ratio),
            "xt_max_after_entry": finite_stats(xt_max), "r1": r1,
            "ratio_xt_max_over_r1": finite_stats(xt_max / r1),
        },
        "rates_hz": {"adaptive" if cfg.L_policy == "adaptive" else "constant_main":
                     _rate_summary(main),
                     "constant": None if const is None else _rate_summary(const, idx_c, main),
                     "certified": None if cert is None else _rate_summary(cert, idx_z, main)},
        "periodic_baseline": baselines.periodic,
        "replay": {k: v.evidence["counterexample"]["replay"] for k, v in checks.items()
                   if v.status == FALSIFIED and "counterexample" in v.evidence},
    }
    if comparison:
        s["trigger_comparison"] = trigger_comparison(cfg, comparison)
    if nominal is not None:
        s["perturbation"] = perturbation_comparison(inp, main, nominal)
    if baselines.certified_note:
        s["rates_hz"]["certified_note"] = baselines.certified_note
    if const is not None:
        s["flags_constant"] = flags(const)
    if extra:
        s["verdicts_bounds"] = {k: v.to_dict() for k, v in extra.items()}
    if bounds_out is not None:
        s["bounds"] = {k: bounds_out.get(k) for k in ("R", "verdict", "T_theorem1",
                                                       "T_theorem3", "r_min", "L_certified",
                                                       "L_claimed", "L_sampled", "undecided",
                                                       "reference_set", "rounding_rtol",
                                                       "counterexample", "error")}
    return jsonable(s)


def _trigger_summary(cfg) -> dict:
    """The checked rule and its parameters (docs/theory.md section 10)."""
    spec = cfg.trigger_spec()
    return {"rule": spec.rule, **spec.params(), "label": spec.label()}


def _csv_cell(a: np.ndarray, v) -> str:
    if a.dtype == bool:
        return "1" if v else "0"
    if np.issubdtype(a.dtype, np.integer):
        return str(int(v))
    v = float(v)
    if np.isfinite(v):
        return repr(v)
    return "nan" if np.isnan(v) else ("inf" if v > 0 else "-inf")


def _csv_lines(table: dict):
    cols = list(table)
    arrays = [np.asarray(table[c]) for c in cols]
    yield ",".join(cols) + "\n"
    for i in range(len(arrays[0])):
        yield ",".join(_csv_cell(a, a[i]) for a in arrays) + "\n"


# The final files of a sweep folder; summary.json is written last (the commit marker: the
# others belong to the run whose summary.json is there) and deleted first. The plots drawn
# from them (the sweep's, and those of ``etverify figures --sweep`` in OUT/figures) go too.
FINAL_FILES = ("summary.json", "trajectories.npz", "trajectories.csv", "inter_event.npz",
               "report.md")
FINAL_PLOTS = ("figures/trigger_comparison.*", "figures/sweep_*.png", "figures/sweep_*.pdf")


def remove_finals(out: Path) -> None:
    """Delete the final files of an earlier run in ``out`` (summary.json first), so that a run
    killed before its end leaves no final file of another run beside its own."""
    out = Path(out)
    for path in [out / name for name in FINAL_FILES] + [
            p for pattern in FINAL_PLOTS for p in sorted(out.glob(pattern))]:
        remove_file(path)


def write_outputs(out: Path, table: dict, summary: dict, main: dict, const: dict | None,
                  Tt: TheoremT, comparison: dict | None = None) -> None:
    """Every output file of the folder ``out``, each written atomically (with a comparison
    of rules also ``figures/trigger_comparison.png`` and its histograms in
    ``inter_event.npz``); ``summary.json`` last, once every other file is complete."""
    atomic_write_bytes(out / "trajectories.npz", npz_bytes(table))
    atomic_write_lines(out / "trajectories.csv", _csv_lines(table))
    hist = {"edges": HIST_EDGES, "counts": main["hist"],
            "counts_constant": const["hist"] if const is not None
            else np.zeros(len(HIST_EDGES) - 1, np.int64),
            "T_min": np.float64(np.nanmin(Tt.T)) if np.any(np.isfinite(Tt.T)) else np.nan}
    for rule, res in (comparison or {}).items():
        hist[f"counts_{rule}"] = res["hist"]
    atomic_write_bytes(out / "inter_event.npz", npz_bytes(hist))
    if comparison:
        from etverify.figures import plot_trigger_comparison, save_figure

        labels = {r: v["label"] for r, v in summary["trigger_comparison"].items()}
        fig = plot_trigger_comparison(
            HIST_EDGES, {labels[r]: res["hist"] for r, res in comparison.items()},
            {labels[r]: res["n_events"] for r, res in comparison.items()})
        save_figure(fig, out / "figures", "trigger_comparison", formats=("png",))
    atomic_write_text(out / "report.md", report_markdown(summary))
    atomic_write_json(out / "summary.json", summary)  # the commit marker


def _fmt(x, spec=".4g"):
    if x is None:
        return "n/a"
    if isinstance(x, str):
        return x
    return format(x, spec)


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|")


def _brief_evidence(key: str, ev: dict, bracket) -> str:
    if key == "a_inter_event_T" and "period" in ev:
        return (f"observed min gap {_fmt(ev.get('observed_min_gap'))} s >= h = "
                f"{_fmt(ev.get('period'))} s; the theorem's T does not apply to PETC")
    if key == "a_inter_event_T":
        lo = bracket[0] if bracket else None
        return (f"observed min gap {_fmt(ev.get('observed_min_gap'))} s; T in "
                f"[{_fmt(ev.get('T_min'))}, {_fmt(ev.get('T_max'))}] s; min ratio {_fmt(lo)}")
    if key == "b_ultimate_bound":
        return (f"max ||xt|| after entry {_fmt(ev.get('xt_max_after_entry'))} <= r1 = "
                f"{_fmt(ev.get('r1'))} ({ev.get('entered')} entered)")
    if key == "c_decrease":
        text = f"max margin {_fmt(ev.get('max_margin'))} over {ev.get('trajectories_checked')}"
        if ev.get("within_rounding"):
            text += f" ({ev['within_rounding']} within rounding, {_fmt(ev.get('tolerance'))})"
        ex = ev.get("exit_intervals")
        if ex and ex.get("trajectories_with_points"):
            text += (f"; exit intervals (not covered): max margin {_fmt(ex.get('max_margin'))}, "
                     f"{ex.get('trajectories_above_tolerance')} trajectories above tolerance")
        return text
    if key == "d_no_accumulation":
        return f"max {ev.get('max_n_events')} events of {ev.get('max_events')}"
    if key == "e_no_divergence":
        return f"{ev.get('diverged')} diverged, max final ||xt|| {_fmt(ev.get('max_xt_final'))}"
    return ""


def _lclaim_evidence(b: dict) -> str:
    """The L(R) claim's evidence cell: the set, then the counterexample, the undecided
    components with their brackets, or the rounding tolerance of a VERIFIED claim."""
    if b.get("error"):
        return str(b["error"])
    ref = b.get("reference_set")
    where = f"W = {ref.get('description', ref.get('kind'))}; " if isinstance(ref, dict) else ""
    ce = b.get("counterexample")
    if isinstance(ce, dict):
        comp = "a pair" if ce.get("component") is None else f"L{ce['component'] + 1}"
        return (f"{where}counterexample at R = {_fmt(ce.get('R'))} ({comp}): lhs "
                f"{_fmt(ce.get('lhs'))} > rhs {_fmt(ce.get('rhs'))}")
    und = b.get("undecided") or []
    if und:
        return where + "; ".join(
            f"R = {_fmt(u['R'])}, L{u['component']} ({u.get('coordinate', '')}): "
            f"[{u['sampled']:.10g}, {u['certified']:.10g}] vs claim {u['claimed']:.10g}"
            for u in und[:4]) + (f"; {len(und) - 4} more" if len(und) > 4 else "")
    if b.get("verdict") == "VERIFIED":
        tol = b.get("rounding_rtol")
        return where + (f"within rounding {tol:.0e}" if tol is not None else "") + \
            f" at R = {_fmt(b.get('R'))} and below"
    return where.rstrip("; ")


def early_suffix(s: dict) -> str:
    """`` (N of M trajectories stopped before the horizon ...)`` after the overall verdict."""
    info = s.get("stopped_early")
    if not info:
        return ""
    return f" ({stopped_early_note(info, float(s['config']['horizon']))})"


def report_markdown(s: dict) -> str:
    """The human-readable ``report.md`` of a summary."""
    p = s["problem"]
    c = s["config"]
    lines = [f"# etverify sweep: {p['name']} / {p['reference']}", "",
             f"{s['n_trajectories']} trajectories, x(0) {c['x0_sampling']} "
             f"in {c['x0_lo']}..{c['x0_hi']}, phases {c['phase_sampling']} on "
             f"[{c['phase_lo']:.4g}, {c['phase_hi']:.4g}), seed {c['seed']}, horizon "
             f"{c['horizon']:g} s, step {c['step']:g} s, L {c['L_policy']}, trigger "
             f"{(s.get('trigger') or {}).get('label', 'static')}.",
             f"r = {p['r']:g}, r1 = {p['r1']:.6g}, sigma = {p['sigma']:g}.", "",
             f"**Overall: {s['overall']}**{early_suffix(s)}", "",
             "| check | verdict | evidence |",
             "| --- | --- | --- |"]
    for key, v in s["checks"].items():
        ev = v["evidence"]
        brief = ev.get("reason") or _brief_evidence(key, ev, v.get("bracket"))
        if "counterexample" in ev:
            ce = ev["counterexample"]
            brief = (f"trajectory {ce['trajectory']} x0={ce['x0']} phase={ce['phase']:.6g}"
                     + (f", event {ce['event_index']} at t={_fmt(ce.get('event_time'))} s"
                        if "event_index" in ce else ""))
        lines.append(f"| {_cell(v['check'])} | {v['status']} | {_cell(brief)} |")
    for v in (s.get("verdicts_bounds") or {}).values():
        lines.append(f"| {_cell(v['check'])} | {v['status']} | "
                     f"{_cell(_lclaim_evidence(s.get('bounds') or {}))} |")
    if s.get("replay"):
        lines += ["", "Replay the counterexamples:", ""]
        for key, cmd in s["replay"].items():
            lines += [f"- {key}: `{cmd}`"]
    k = s["conservatism"]
    lines += ["", "## Conservatism", "",
              f"- theorem T ({k['T_status']}): min {_fmt(k['T_theorem_s']['min'])} s, "
              f"max {_fmt(k['T_theorem_s']['max'])} s {k['T_reason']}",
              f"- observed minimum inter-event time: min {_fmt(k['min_inter_event_s']['min'])} s,"
              f" median {_fmt(k['min_inter_event_s']['median'])} s",
              f"- ratio observed / T: min {_fmt(k['ratio_min_gap_over_T']['min'])}, median "
              f"{_fmt(k['ratio_min_gap_over_T']['median'])}",
              f"- max ||xt|| after entry: {_fmt(k['xt_max_after_entry']['max'])} "
              f"(r1 = {k['r1']:.6g}; ratio {_fmt(k['ratio_xt_max_over_r1']['max'])})",
              "", "## Update rates (Hz, mean over trajectories)", "",
              "| L policy | trajectories | whole run | until first entry |",
              "| --- | --- | --- | --- |"]
    for name, r in s["rates_hz"].items():
        if not isinstance(r, dict):
            continue
        lines.append(f"| {name} | {r['trajectories']} | {_fmt(r['whole_run']['mean'])} | "
                     f"{_fmt(r['before_entry']['mean'])} |")
        same = r.get("main_policy_same_trajectories")
        if same:
            lines.append(f"| {c['L_policy']}, same {r['trajectories']} trajectories | "
                         f"{r['trajectories']} | {_fmt(same['whole_run']['mean'])} | "
                         f"{_fmt(same['before_entry']['mean'])} |")
    pb = s.get("periodic_baseline")
    if pb:
        lines += ["", "## Periodic-sampling baseline", "",
                  f"Longest sampling period keeping the ultimate bound r1 on {pb['sample']} "
                  f"trajectories: {_fmt(pb.get('T_s_max'))} s (fails at "
                  f"{_fmt(pb.get('T_s_fail'))} s); {_fmt(pb.get('updates_per_trajectory'))} "
                  f"updates per trajectory against "
                  f"{_fmt(pb.get('event_triggered_updates_per_trajectory'))} event-triggered."]
    comp = s.get("trigger_comparison")
    if comp:
        lines += ["", "## Triggering rules compared (same initial states and phases)", "",
                  "| rule | updates per trajectory: mean | median | max | min inter-event "
                  "time (s) | median inter-event time (s) | flags |",
                  "| --- | --- | --- | --- | --- | --- | --- |"]
        for v in comp.values():
            u = v["updates_per_trajectory"]
            flag = ", ".join(f"{k} {v[k]}" for k in ("overflow", "diverged", "truncated")
                             if v[k]) or "none"
            lines.append(f"| {_cell(v['label'])} | {_fmt(u['mean'])} | {_fmt(u['median'])} | "
                         f"{u['max']} | {_fmt(v['min_inter_event_s'])} | "
                         f"{_fmt(v['median_inter_event_s'])} | {flag} |")
        lines += ["", "Median inter-event time: the median over trajectories of each "
                  "trajectory's median gap. Distributions: `figures/trigger_comparison.png`."]
    pc = s.get("perturbation")
    if pc:
        ub = pc["ultimate_bound"]
        lines += ["", f"## Perturbed against nominal loop (same initial states and phases): "
                  f"`{pc['flags']}`", "",
                  "| loop | updates per trajectory | min inter-event time (s) | entered r-ball "
                  "| max ||xt|| after entry | max decrease margin | overflow | diverged |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- |"]
        for name in ("nominal", "perturbed"):
            v = pc[name]
            lines.append(f"| {name} | {_fmt(v['updates_per_trajectory'])} | "
                         f"{_fmt(v['min_inter_event_s'])} | {v['entered']} | "
                         f"{_fmt(v['xt_max_after_entry'])} | {_fmt(v['decrease_margin_max'])} "
                         f"| {v['overflow']} | {v['diverged']} |")
        lines += ["", f"Median ratio of updates (perturbed / nominal): "
                  f"{_fmt(pc['updates_ratio_median'])}. Ultimate bound: r1 = "
                  f"{_fmt(pc['r1'])} nominal; "
                  + (f"r1_w = {_fmt(ub['r1_w'])} under the disturbance bound (rho_w = "
                     f"{_fmt(ub['rho_w'])}, docs/theory.md section 11), which check (b) uses."
                     if ub.get("r1_w") is not None else
                     f"none derived ({ub.get('why')}): check (b) against r1 is an "
                     "observation.")
                  + " The perturbed decrease margin is Vdot + (1 - sigma) alpha3 - gamma(xt) "
                  "(an observation with noise or a delay); the theorem's T is not computed "
                  "under a perturbation."]
    f = s["flags"]
    lines += ["", f"Flags: overflow {f['overflow']}, diverged {f['diverged']}, truncated "
              f"{f['truncated']}.", "",
              f"Wall time {s.get('wall_time_s', 0):.1f} s, peak RSS "
              f"{s.get('peak_rss_mb', 0):.0f} MB."]
    return "\n".join(lines) + "\n"
