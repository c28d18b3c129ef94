"""Loading a sweep's output folder and drawing all its plots."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from etverify.errors import InputError
from etverify.figures._canvas import SWEEP_STEMS, save_figure
from etverify.figures._paper import gaps_from_trace, trace_from_rollout, traced_config
from etverify.figures._sweep_plots import (
    _finite,
    plot_entry_time,
    plot_gap_vs_xt,
    plot_inter_event_distribution,
    plot_periodic_vs_event,
    plot_T_vs_min_gap,
    plot_trigger_comparison,
    plot_update_rates,
)
from etverify.sweep import load_sweep


def _column(table: dict, name: str) -> np.ndarray | None:
    return np.asarray(table[name]) if name in table else None




def _sweep_problem(summary: dict):
    """The problem, reference name, horizon and step of a sweep, from ``summary.json``.

    ``config`` holds the resolved sweep settings (``problem`` spec, ``gain``, ``sigma``,
    ``r``, ``reference``, ``horizon``, ``step``); ``problem`` the resolved design. None if the
    problem cannot be rebuilt or comes out different from what the sweep used (its ``r``).
    """
    from etverify.problem import load_problem

    prob = summary.get("problem") or {}
    config = summary.get("config") or {}
    try:
        spec = config.get("problem", prob["name"])
        gain = config.get("gain")
        problem = load_problem(spec, gain=None if gain is None else list(gain),
                               sigma=config.get("sigma"), r=config.get("r"))
        reference = config.get("reference", prob["reference"])
        problem.reference(reference)
        horizon = float(config.get("horizon", 10.0))
        step = config.get("step")
    except (KeyError, TypeError, ValueError, InputError):
        return None
    if "r" in prob and abs(float(prob["r"]) - problem.r) > 1e-12 * max(1.0, problem.r):
        return None
    return problem, reference, horizon, step


def _resimulate_gaps(summary: dict, table: dict, k: int = 6) -> tuple[dict, int] | None:
    """``{policy: (xt_at_event, gap)}`` from re-running ``k`` of the sweep's trajectories.

    The sweep table has no per-event ``||xt||``, so the trajectories with the smallest,
    median and largest initial error (up to ``k``, evenly spaced in that order) are simulated
    again with a trace, both L policies, with the sweep's problem, reference, horizon and step.
    None if the problem cannot be rebuilt from ``summary.json``. Returns
    ``(series, number of trajectories re-run)``.
    """
    from etverify.engine import simulate

    resolved = _sweep_problem(summary)
    if resolved is None:
        return None
    problem, reference, horizon, step = resolved
    cols = [f"x0_{i + 1}" for i in range(problem.n)]
    if any(c not in table for c in cols) or "phase" not in table:
        return None
    x0 = np.stack([np.asarray(table[c], dtype=np.float64) for c in cols], axis=1)
    phase = np.asarray(table["phase"], dtype=np.float64)
    key = np.asarray(table["xt_at_t0"], dtype=np.float64) if "xt_at_t0" in table \
        else np.arange(len(phase), dtype=np.float64)
    order = np.argsort(np.where(np.isfinite(key), key, np.inf), kind="stable")
    pick = np.unique(order[np.linspace(0, len(order) - 1, min(k, len(order))).astype(int)])
    out = {}
    spec = _sweep_trigger(summary)
    for policy in ("adaptive", "constant"):
        ro = simulate(problem, reference, x0[pick], phase[pick],
                      spec.engine(traced_config(horizon, policy, step)))
        xs, gs = [], []
        for b in range(len(pick)):
            xt, gap = gaps_from_trace(trace_from_rollout(ro, b))
            xs.append(xt)
            gs.append(gap)
        out[policy] = (np.concatenate(xs), np.concatenate(gs))
    return out, len(pick)


def _sweep_trigger(summary: dict):
    """The sweep's checked triggering rule (static for a folder written before rules)."""
    from etverify.loop import trigger_spec

    t = summary.get("trigger") or {}
    return trigger_spec(t.get("rule", "static"), t.get("eta_rate"), t.get("theta"),
                        t.get("period"), t.get("sigma_check"))


def sweep_figures(sweep_dir: str | Path, out_dir: str | Path,
                  resimulate: bool = True) -> list[Path]:
    """All sweep plots of the folder ``sweep_dir`` written to ``out_dir`` (PNG + PDF each).

    A plot whose data the folder lacks (no constant-L run, no periodic baseline, no T) is
    drawn without that series, or skipped when nothing is left. ``resimulate``: draw the
    inter-event time against ``||xt||`` from a few re-simulated trajectories of the sweep.
    """
    data = load_sweep(sweep_dir)
    s, tab = data.summary, data.trajectories
    prob = s.get("problem", {})
    r = float(prob.get("r", float("nan")))
    horizon = s.get("config", {}).get("horizon")
    label = f"{prob.get('name', '?')} / {prob.get('reference', '?')}, " \
            f"{s.get('n_trajectories', len(tab.get('index', [])))} trajectories"
    if (s.get("trigger") or {}).get("rule", "static") != "static":
        label += f", {s['trigger']['label']}"
    figs: dict[str, Figure] = {}

    min_gap = _column(tab, "min_inter_event")
    T = _column(tab, "T_theorem")
    if data.inter_event is not None:
        ie = data.inter_event
        obs = float(np.min(min_gap[np.isfinite(min_gap)])) if min_gap is not None \
            and np.isfinite(min_gap).any() else None
        T_min = float(ie["T_min"]) if "T_min" in ie else None
        figs["inter_event"] = plot_inter_event_distribution(
            ie["edges"], ie["counts"], T_min, obs, ie.get("counts_constant"),
            title=f"Inter-event times ({label})")
    if T is not None and min_gap is not None and np.isfinite(T).any():
        figs["T_vs_min"] = plot_T_vs_min_gap(T, min_gap, title=f"Theorem's $T$ vs observed "
                                             f"minimum ({label})")
    rates = {}
    main_policy = (s.get("config") or {}).get("L_policy", "adaptive")
    if "rate_hz" in tab:
        rates[main_policy] = tab["rate_hz"]
    if "rate_constant_hz" in tab and main_policy != "constant":
        rates["constant"] = tab["rate_constant_hz"]
    certified = (s.get("rates_hz") or {}).get("certified")
    if certified and _finite((certified.get("whole_run") or {}).get("mean")):
        rates["certified"] = certified["whole_run"]["mean"]
    if rates:
        figs["rates"] = plot_update_rates(rates, title=f"Update rates ({label})")
    if "xt_at_t0" in tab and "t_first_entry" in tab:
        figs["entry"] = plot_entry_time(tab["xt_at_t0"], tab["t_first_entry"], horizon, r,
                                        title=f"Time to enter the $r$-ball ({label})")
    if resimulate:
        rerun = _resimulate_gaps(s, tab)
        if rerun is not None:
            series, k = rerun
            figs["gap_vs_xt"] = plot_gap_vs_xt(
                series, r, title="Inter-event time vs $\\|\\tilde{x}\\|$ at the event "
                f"({k} trajectories of the sweep, re-run)")
    comp = s.get("trigger_comparison") or {}
    if comp and data.inter_event is not None and all(
            f"counts_{r}" in data.inter_event and f"n_events_{r}" in tab for r in comp):
        figs["triggers"] = plot_trigger_comparison(
            data.inter_event["edges"],
            {v["label"]: data.inter_event[f"counts_{r}"] for r, v in comp.items()},
            {v["label"]: tab[f"n_events_{r}"] for r, v in comp.items()},
            title=f"Triggering rules on the same initial states and phases ({label})")
    pb = s.get("periodic_baseline")
    if "n_events" in tab:
        pb = pb or {}
        figs["periodic"] = plot_periodic_vs_event(
            tab["n_events"], pb.get("updates_per_trajectory"), pb.get("T_s_max"), horizon,
            sample_mean=pb.get("event_triggered_updates_per_trajectory"),
            title=f"Event-triggered vs periodic updates ({label})")
    paths: list[Path] = []
    for key, stem in SWEEP_STEMS.items():
        if key in figs:
            paths += save_figure(figs[key], out_dir, stem)
    return paths
