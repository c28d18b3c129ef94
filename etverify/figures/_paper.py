"""Figures: the paper's Figure 1 regenerated from the engine, and the plots of a sweep.

Every plotting function takes arrays (engine output or a sweep's files), builds a fresh
:class:`matplotlib.figure.Figure` on its own Agg canvas (no pyplot, so no display and no
global backend switch) and returns it; :func:`save_figure` writes it as PNG and PDF under
fixed file names, each file atomically. The plotted series are the arrays passed in,
unchanged (tests compare the line data of the axes with the rollout's trace arrays).

Public entry points:

- :func:`paper_figure_1` ``(out_dir, horizon=10.0, problem=None) -> list[Path]``: simulate the
  paper's Case I and Case II and write Figure 1 (a), (b), (c) as PNG + PDF.
- :func:`builtin_figures` ``(out_dir, horizon=10.0, problem=None) -> list[Path]``: Figure 1
  plus the Case I adaptive-vs-constant inter-event plot (``etverify figures``).
- :func:`sweep_figures` ``(sweep_dir, out_dir) -> list[Path]``: the plots of a sweep folder
  (format: ``docs/sweep_format.md``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
from matplotlib.figure import Figure

from etverify.errors import InputError
from etverify.figures._canvas import (
    _CASE_TITLES,
    _COLORS,
    EXTRA_STEMS,
    FIGSIZE,
    FIGURE1_STEMS,
    new_figure,
    save_figure,
)
from etverify.figures._sweep_plots import plot_gap_vs_xt

# ----------------------------------------------------------------------------------------------
# Figure 1: one trajectory's trace


class TrackingTrace(NamedTuple):
    """One trajectory's dense trace, ready to plot (times in s, norms in state units).

    - ``t``: accepted integration points (step points and located events), increasing.
    - ``xt``: ``||xt(t)||``.
    - ``we``: the trigger's left side in the form the figure shows: ``W_i^T|e|`` (with
      ``W_i = scale * L_i``) when the problem gives a weight scale, else ``L_i^T|e|``;
      at an event point, the value just before the event. NaN before ``t_0``.
    - ``threshold``: the value ``we`` is compared with (``||xt||`` for the paper's
      ``W_i^T|e| >= ||xt||``; ``sigma alpha3/beta`` for the unscaled form).
    - ``event_t``: the event times ``t_i`` (points flagged in the trace).
    - ``weighted``: True when ``we`` is ``W_i^T|e|``.
    """

    t: np.ndarray
    xt: np.ndarray
    we: np.ndarray
    threshold: np.ndarray
    event_t: np.ndarray
    weighted: bool


def trace_from_rollout(rollout, index: int = 0,
                       weight_scale: float | None = None) -> TrackingTrace:
    """Cut trajectory ``index``'s trace out of a rollout simulated with ``trace_length > 0``.

    ``weight_scale`` is the problem's ``trigger_weight_scale`` (``W_i = scale * L_i``): with it
    the trigger ``L_i^T|e| >= sigma alpha3/beta`` is shown as the paper's
    ``W_i^T|e| >= ||xt||``; without it, as ``L_i^T|e|`` against the threshold.
    """
    if getattr(rollout, "trace_t", None) is None:
        raise InputError("rollout", "a rollout simulated with EngineConfig(trace_length > 0)")
    n = int(rollout.trace_count[index])
    t = np.asarray(rollout.trace_t[index, :n], dtype=np.float64)
    xt = np.asarray(rollout.trace_xt[index, :n], dtype=np.float64)
    lhs = np.asarray(rollout.trace_lhs[index, :n], dtype=np.float64)
    rhs = np.asarray(rollout.trace_rhs[index, :n], dtype=np.float64)
    event = np.asarray(rollout.trace_event[index, :n]) > 0
    if weight_scale is not None:
        return TrackingTrace(t, xt, weight_scale * lhs, xt, t[event], True)
    return TrackingTrace(t, xt, lhs, rhs, t[event], False)


def _log_limits(values: Sequence[np.ndarray], floor_ratio: float = 1e-5) -> tuple[float, float]:
    """Log-axis limits spanning the positive finite values (padded by a factor ~1.6)."""
    pos = np.concatenate([np.asarray(v, dtype=np.float64).ravel() for v in values])
    pos = pos[np.isfinite(pos) & (pos > 0)]
    if pos.size == 0:
        return 1e-3, 1.0
    hi = float(pos.max())
    lo = max(float(pos.min()), hi * floor_ratio)
    return lo / 1.6, hi * 1.6


def plot_tracking(trace: TrackingTrace, r: float, r1: float, title: str,
                  t_range: tuple[float, float] | None = None,
                  y_range: tuple[float, float] | None = None,
                  t_entry: float | None = None,
                  figsize: tuple[float, float] = FIGSIZE) -> Figure:
    """Figure 1's panel: ``||xt||``, ``r``, ``r1`` and ``W_i^T|e|`` against time, log y axis.

    **Arguments:**
    - ``trace``: from :func:`trace_from_rollout`.
    - ``r``, ``r1``: the trigger radius and the ultimate bound (state units), drawn as
      horizontal lines.
    - ``title``: the panel's title.
    - ``t_range``: time window in s (default: the whole trace); ``y_range``: y limits
      (default: from the data in the window).
    - ``t_entry``: the first time ``||xt|| < r`` (s), drawn as a dotted vertical line if given.

    **Returns:** the figure. Its axes hold lines with gid ``"xt"``, ``"we"``, ``"r"``, ``"r1"``
    (``"threshold"`` for the unweighted form, ``"entry"`` with ``t_entry``) and a line
    collection with gid ``"events"`` (one tick per event at the bottom of the axes). The
    legend sits below the axes, outside the data.
    """
    from matplotlib.lines import Line2D

    fig = new_figure(figsize)
    ax = fig.add_subplot()
    t = trace.t
    ax.plot(t, trace.we, color=_COLORS["we"], lw=0.7, alpha=0.9, gid="we",
            label="$W_i^T|e(t)|$" if trace.weighted else "$L_i^T|e(t)|$", zorder=2)
    ax.plot(t, trace.xt, color=_COLORS["xt"], lw=1.6, gid="xt",
            label="$\\|\\tilde{x}(t)\\|$", zorder=3)
    if not trace.weighted:
        ax.plot(t, trace.threshold, color=_COLORS["xt"], lw=1.0, ls=":", gid="threshold",
                label="$\\sigma\\,\\alpha_3(\\|\\tilde{x}\\|)/\\beta(\\|\\tilde{x}\\|)$",
                zorder=3)
    ax.axhline(r1, color=_COLORS["r1"], lw=1.3, ls="-.", gid="r1",
               label=f"ultimate bound $r_1$ = {r1:.3g}", zorder=4)
    ax.axhline(r, color=_COLORS["r"], lw=1.3, ls="--", gid="r",
               label=f"trigger radius $r$ = {r:.3g}", zorder=4)
    if t_entry is not None and np.isfinite(t_entry):
        ax.axvline(t_entry, color="black", lw=0.9, ls=":", gid="entry",
                   label=f"first entry into the $r$-ball, t = {t_entry:.2f} s", zorder=4)
    t_lo, t_hi = (float(t[0]), float(t[-1])) if t_range is None else map(float, t_range)
    in_window = (t >= t_lo) & (t <= t_hi)
    ev = trace.event_t
    n_window = int(np.sum((ev >= t_lo) & (ev <= t_hi)))
    ax.vlines(ev, 0.0, 0.045, transform=ax.get_xaxis_transform(), color=_COLORS["event"],
              lw=0.6, gid="events", zorder=1)
    shown = f"{n_window}" if n_window == ev.size else f"{n_window} in this window"
    handles, _ = ax.get_legend_handles_labels()
    handles.append(Line2D([], [], color=_COLORS["event"], ls="none", marker="|", ms=9,
                          mew=1.0, label=f"events $t_i$ (control updates: {shown})"))
    ax.set_yscale("log")
    ax.set_xlim(t_lo, t_hi)
    if y_range is None:
        y_range = _log_limits([trace.xt[in_window], trace.we[in_window], [r, r1]])
        y_range = (y_range[0] / 3.0, y_range[1])  # room for the event ticks at the bottom
    ax.set_ylim(*y_range)
    ax.set_xlabel("time $t$ [s]")
    ax.set_ylabel("norm [state units], log scale")
    ax.set_title(title)
    ax.grid(True, which="major", alpha=0.3)
    fig.legend(handles=handles, loc="outside lower center", ncols=3, fontsize=8,
               frameon=False)
    return fig


def simulate_figure1(problem, horizon: float = 10.0, trace_length: int | None = None,
                     trigger=None) -> dict:
    """The two traced rollouts of Figure 1: ``{"case1": Rollout, "case2": Rollout}``.

    Adaptive L (Remark rem:Li), the problem's own ``x0``, phase 0, ``horizon`` seconds;
    ``trigger``: a :class:`~etverify.loop.TriggerSpec` (None: the paper's static
    rule, eqn:trig_con).
    """
    from etverify.engine import EngineConfig, simulate, trace_length_for

    if trace_length is None:
        trace_length = trace_length_for(horizon, EngineConfig().step)
    config = EngineConfig(horizon=float(horizon), L_policy="adaptive", max_events=4096,
                          trace_length=trace_length)
    if trigger is not None:
        config = trigger.engine(config)
    return {case: simulate(problem, case, np.asarray(problem.x0)[None, :], np.zeros(1), config)
            for case in ("case1", "case2")}


def figure1_panels(problem, rollouts: Mapping[str, object],
                   rule_label: str | None = None) -> dict[str, Figure]:
    """Figure 1 (a) Case I, (b) Case II, (c) Case I zoomed, from :func:`simulate_figure1`.

    The zoom (c) shows Case I from 1 s before the first entry into the r-ball to the end,
    with the y axis cut to the neighbourhood of ``r`` and ``r1`` (taller ``W_i^T|e|`` spikes
    leave the top of the axes). ``rule_label``: a triggering rule other than the paper's,
    named in the titles.
    """
    tag = f" [{rule_label}]" if rule_label else ""
    scale = problem.trigger_weight_scale
    r, r1 = float(problem.r), float(problem.r1)
    figs = {}
    for key, label in (("case1", "(a)"), ("case2", "(b)")):
        rollout = rollouts[key]
        _check_trace_complete(rollout, key)
        trace = trace_from_rollout(rollout, 0, scale)
        figs[key] = plot_tracking(trace, r, r1, f"Figure 1{label} {_CASE_TITLES[key]}{tag}",
                                  t_entry=float(rollout.t_first_entry[0]))
    rollout = rollouts["case1"]
    trace = trace_from_rollout(rollout, 0, scale)
    t_entry = float(rollout.t_first_entry[0])
    t_first, t_end = float(trace.t[0]), float(trace.t[-1])
    t_lo = max(t_first, t_entry - 1.0) if np.isfinite(t_entry) else t_first
    window = trace.t >= t_lo
    xt_min = float(np.min(trace.xt[window]))
    figs["case1_zoom"] = plot_tracking(
        trace, r, r1, "Figure 1(c) Case I, zoom: the error stays inside the $r_1$-ball" + tag,
        t_range=(t_lo, t_end), y_range=(xt_min / 6.0, 2.0 * r1), t_entry=t_entry)
    return figs


def _check_trace_complete(rollout, case: str) -> None:
    """A figure is drawn from the whole run only: refuse a trace that filled its buffer early."""
    count = int(rollout.trace_count[0])
    if count >= rollout.trace_t.shape[1] and rollout.trace_t[0, -1] < rollout.t_end[0] - 1e-9:
        raise InputError(f"{case} trace_length", f"more than {count} rows (the trace was cut "
                         f"at t = {rollout.trace_t[0, -1]:.3f} s)")


def paper_figure_1(out_dir: str | Path, horizon: float = 10.0, problem=None) -> list[Path]:
    """Simulate the paper's Case I and II and write Figure 1 (a), (b), (c) as PNG + PDF.

    **Arguments:**
    - ``out_dir``: folder for ``figure1_case1``, ``figure1_case2``, ``figure1_case1_zoom``
      (``.png`` and ``.pdf`` each).
    - ``horizon``: simulated time in s (10 s, as in the paper).
    - ``problem``: a problem with references ``case1`` and ``case2`` (default: the built-in
      ``spring``).

    **Returns:** the written paths, PNG before PDF, in panel order (a), (b), (c).
    """
    problem = _default_problem(problem)
    return write_figure1(problem, simulate_figure1(problem, horizon), out_dir)


def builtin_figures(out_dir: str | Path, horizon: float = 10.0, problem=None,
                    trigger=None) -> list[Path]:
    """``etverify figures`` without ``--sweep``: Figure 1 and the Case I L-policy comparison.

    Writes what :func:`paper_figure_1` writes, then ``case1_gap_vs_xt`` (:func:`plot_gap_vs_xt`
    for the paper's Case I trajectory, adaptive against constant L; one more simulation).
    ``trigger``: a :class:`~etverify.loop.TriggerSpec`; another rule than the static
    one is simulated instead, named in the titles, and each file stem gets ``_<rule>``
    (the paper's files are not overwritten). **Returns:** the written paths (PNG before PDF
    per figure).
    """
    problem = _default_problem(problem)
    other = trigger is not None and trigger.rule != "static"
    suffix = f"_{trigger.rule}" if other else ""
    rollouts = simulate_figure1(problem, horizon, trigger=trigger)
    paths = write_figure1(problem, rollouts, out_dir, suffix=suffix,
                          rule_label=trigger.label() if other else None)
    fig = case1_policy_figure(problem, rollouts["case1"],
                              simulate_case1_constant(problem, horizon, trigger))
    return paths + save_figure(fig, out_dir, EXTRA_STEMS["case1_gap_vs_xt"] + suffix)


def simulate_case1_constant(problem, horizon: float = 10.0, trigger=None):
    """The paper's Case I trajectory with constant ``L_i = L_0``, traced (with ``trigger``,
    a :class:`~etverify.loop.TriggerSpec`, or the static rule)."""
    from etverify.engine import simulate

    config = traced_config(horizon, "constant")
    if trigger is not None:
        config = trigger.engine(config)
    return simulate(problem, "case1", np.asarray(problem.x0)[None, :], np.zeros(1), config)


def case1_policy_figure(problem, adaptive_rollout, constant_rollout) -> Figure:
    """Inter-event time against ``||xt(t_i)||`` for one trajectory, adaptive vs constant L.

    Both rollouts must be traced (``trace_length > 0``), of the same trajectory.
    """
    for name, ro in (("adaptive", adaptive_rollout), ("constant", constant_rollout)):
        _check_trace_complete(ro, f"case1 {name}")
    series = {"adaptive": gaps_from_trace(trace_from_rollout(adaptive_rollout, 0)),
              "constant": gaps_from_trace(trace_from_rollout(constant_rollout, 0))}
    return plot_gap_vs_xt(series, float(problem.r), title="Case I: inter-event time vs "
                          "$\\|\\tilde{x}\\|$ at the event, adaptive vs constant $L_i$")


def _default_problem(problem):
    if problem is None:
        from etverify.problem import load_problem

        problem = load_problem("spring")
    return problem


def write_figure1(problem, rollouts, out_dir, suffix: str = "",
                  rule_label: str | None = None) -> list[Path]:
    """Figure 1 (a), (b), (c) from traced rollouts ``{"case1": ..., "case2": ...}`` (file
    stems with ``suffix``, titles naming ``rule_label``)."""
    figs = figure1_panels(problem, rollouts, rule_label)
    paths: list[Path] = []
    for key, stem in FIGURE1_STEMS.items():
        paths += save_figure(figs[key], out_dir, stem + suffix)
    return paths


def traced_config(horizon: float, policy: str, step: float | None = None):
    """The engine settings of a re-simulated trajectory with a trace (both L policies).

    Room for 200 events/s (adaptive) or 2500 events/s (constant L, the paper's ~1600 Hz
    before entry with margin) plus one trace row per step.
    """
    from etverify.engine import EngineConfig

    per_second = 200 if policy == "adaptive" else 2500
    max_events = int(per_second * horizon) + 64
    step = EngineConfig().step if step is None else float(step)
    return EngineConfig(horizon=float(horizon), step=step, L_policy=policy,
                        max_events=max_events,
                        trace_length=math.ceil(horizon / step) + max_events + 64)


def gaps_from_trace(trace: TrackingTrace) -> tuple[np.ndarray, np.ndarray]:
    """``(||xt(t_i)||, t_{i+1} - t_i)`` for each event but the last, from a trace."""
    idx = np.searchsorted(trace.t, trace.event_t)
    return trace.xt[idx[:-1]], np.diff(trace.event_t)
