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

import io
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from etverify.errors import InputError
from etverify.fileio import atomic_write_bytes

#: Size of every figure: inches and dots per inch (a PNG is ``FIGSIZE * DPI`` pixels).
FIGSIZE = (7.2, 4.6)
DPI = 150
FORMATS = ("png", "pdf")

#: Fixed file stems of the paper's Figure 1 panels.
FIGURE1_STEMS = {
    "case1": "figure1_case1",
    "case2": "figure1_case2",
    "case1_zoom": "figure1_case1_zoom",
}
#: Fixed file stems of the other built-in figures (``etverify figures``).
EXTRA_STEMS = {"case1_gap_vs_xt": "case1_gap_vs_xt"}
#: Fixed file stems of the sweep plots.
SWEEP_STEMS = {
    "inter_event": "sweep_inter_event_hist",
    "T_vs_min": "sweep_T_vs_min_gap",
    "rates": "sweep_update_rates",
    "entry": "sweep_entry_time",
    "gap_vs_xt": "sweep_gap_vs_xt",
    "periodic": "sweep_periodic_vs_event",
}

_COLORS = {
    "xt": "#1f3b99",  # dark blue
    "we": "#e07b00",  # orange
    "r": "#c0392b",  # red
    "r1": "#1e8449",  # green
    "event": "#555555",
    "adaptive": "#1f3b99",
    "constant": "#c0392b",
    "certified": "#1e8449",
    "periodic": "#7d3c98",
}

_CASE_TITLES = {
    "case1": "Case I: smooth reference, $v(t) = -\\sin t$",
    "case2": "Case II: piecewise-constant $v$ ($-\\sin t$ rounded to 0.1)",
}


# ----------------------------------------------------------------------------------------------
# Saving


def new_figure(figsize: tuple[float, float] = FIGSIZE) -> Figure:
    """A fresh figure on its own Agg canvas, laid out with constrained layout (nothing clipped)."""
    fig = Figure(figsize=figsize, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def figure_bytes(fig: Figure, fmt: str) -> bytes:
    """The figure rendered as ``fmt`` (``"png"`` or ``"pdf"``) at :data:`DPI`."""
    buf = io.BytesIO()
    # No creation date in the PDF: the same data give the same bytes.
    metadata = {"CreationDate": None} if fmt == "pdf" else None
    fig.savefig(buf, format=fmt, dpi=DPI, metadata=metadata)
    return buf.getvalue()


def save_figure(fig: Figure, out_dir: str | Path, stem: str,
                formats: Sequence[str] = FORMATS) -> list[Path]:
    """Write ``out_dir/stem.png`` and ``out_dir/stem.pdf`` atomically; returns the paths."""
    out = Path(out_dir)
    return [atomic_write_bytes(out / f"{stem}.{fmt}", figure_bytes(fig, fmt)) for fmt in formats]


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


def simulate_figure1(problem, horizon: float = 10.0, trace_length: int | None = None) -> dict:
    """The two traced rollouts of Figure 1: ``{"case1": Rollout, "case2": Rollout}``.

    Adaptive L (Remark rem:Li), the problem's own ``x0``, phase 0, ``horizon`` seconds.
    """
    from etverify.engine import EngineConfig, simulate, trace_length_for

    if trace_length is None:
        trace_length = trace_length_for(horizon, EngineConfig().step)
    config = EngineConfig(horizon=float(horizon), L_policy="adaptive", max_events=4096,
                          trace_length=trace_length)
    return {case: simulate(problem, case, np.asarray(problem.x0)[None, :], np.zeros(1), config)
            for case in ("case1", "case2")}


def figure1_panels(problem, rollouts: Mapping[str, object]) -> dict[str, Figure]:
    """Figure 1 (a) Case I, (b) Case II, (c) Case I zoomed, from :func:`simulate_figure1`.

    The zoom (c) shows Case I from 1 s before the first entry into the r-ball to the end,
    with the y axis cut to the neighbourhood of ``r`` and ``r1`` (taller ``W_i^T|e|`` spikes
    leave the top of the axes).
    """
    scale = problem.trigger_weight_scale
    r, r1 = float(problem.r), float(problem.r1)
    figs = {}
    for key, label in (("case1", "(a)"), ("case2", "(b)")):
        rollout = rollouts[key]
        _check_trace_complete(rollout, key)
        trace = trace_from_rollout(rollout, 0, scale)
        figs[key] = plot_tracking(trace, r, r1, f"Figure 1{label} {_CASE_TITLES[key]}",
                                  t_entry=float(rollout.t_first_entry[0]))
    rollout = rollouts["case1"]
    trace = trace_from_rollout(rollout, 0, scale)
    t_entry = float(rollout.t_first_entry[0])
    t_first, t_end = float(trace.t[0]), float(trace.t[-1])
    t_lo = max(t_first, t_entry - 1.0) if np.isfinite(t_entry) else t_first
    window = trace.t >= t_lo
    xt_min = float(np.min(trace.xt[window]))
    figs["case1_zoom"] = plot_tracking(
        trace, r, r1, "Figure 1(c) Case I, zoom: the error stays inside the $r_1$-ball",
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


def builtin_figures(out_dir: str | Path, horizon: float = 10.0, problem=None) -> list[Path]:
    """``etverify figures`` without ``--sweep``: Figure 1 and the Case I L-policy comparison.

    Writes what :func:`paper_figure_1` writes, then ``case1_gap_vs_xt`` (:func:`plot_gap_vs_xt`
    for the paper's Case I trajectory, adaptive against constant L; one more simulation).
    **Returns:** the written paths (PNG before PDF per figure).
    """
    problem = _default_problem(problem)
    rollouts = simulate_figure1(problem, horizon)
    paths = write_figure1(problem, rollouts, out_dir)
    fig = case1_policy_figure(problem, rollouts["case1"], simulate_case1_constant(problem, horizon))
    return paths + save_figure(fig, out_dir, EXTRA_STEMS["case1_gap_vs_xt"])


def simulate_case1_constant(problem, horizon: float = 10.0):
    """The paper's Case I trajectory with constant ``L_i = L_0``, traced."""
    from etverify.engine import simulate

    return simulate(problem, "case1", np.asarray(problem.x0)[None, :], np.zeros(1),
                     traced_config(horizon, "constant"))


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
        from etverify.problems import load_problem

        problem = load_problem("spring")
    return problem


def write_figure1(problem, rollouts, out_dir) -> list[Path]:
    """Figure 1 (a), (b), (c) from traced rollouts ``{"case1": ..., "case2": ...}``."""
    figs = figure1_panels(problem, rollouts)
    paths: list[Path] = []
    for key, stem in FIGURE1_STEMS.items():
        paths += save_figure(figs[key], out_dir, stem)
    return paths


# ----------------------------------------------------------------------------------------------
# Sweep plots (arrays in, figure out)


def plot_inter_event_distribution(edges: np.ndarray, counts: np.ndarray,
                                  T_theorem: float | None, observed_min: float | None,
                                  counts_constant: np.ndarray | None = None,
                                  title: str = "Inter-event times over the sweep") -> Figure:
    """Histogram of inter-event times (log-spaced bins, log x axis) with T and the minimum.

    **Arguments:**
    - ``edges`` (K+1, s) and ``counts`` (K): the adaptive-L histogram; ``counts_constant`` (K),
      optional: the constant-L one on the same bins.
    - ``T_theorem``: the theorem's lower bound (s; smallest over the batch), drawn as a vertical
      line (left out when None/NaN); ``observed_min``: the smallest observed gap (s).
    """
    edges = np.asarray(edges, dtype=np.float64)
    fig = new_figure()
    ax = fig.add_subplot()
    ax.stairs(np.asarray(counts), edges, fill=True, alpha=0.55, color=_COLORS["adaptive"],
              label="adaptive $L_i$", gid="adaptive")
    if counts_constant is not None and np.any(np.asarray(counts_constant) > 0):
        ax.stairs(np.asarray(counts_constant), edges, lw=1.5, color=_COLORS["constant"],
                  label="constant $L_i = L_0$", gid="constant")
    # x range: the non-empty bins (of either histogram), T and the minimum, padded
    filled = np.asarray(counts) > 0
    if counts_constant is not None:
        filled = filled | (np.asarray(counts_constant) > 0)
    if filled.any():
        k = np.flatnonzero(filled)
        lo, hi = float(edges[k[0]]) / 2, float(edges[k[-1] + 1]) * 2
    else:
        lo, hi = float(edges[0]), float(edges[-1])
    if _finite(observed_min):
        ax.axvline(observed_min, color="black", lw=1.3, ls="--", gid="observed_min",
                   label=f"observed minimum, adaptive $L_i$: {observed_min:.3g} s")
        lo, hi = min(lo, observed_min / 2), max(hi, observed_min * 2)
    if _finite(T_theorem):
        ax.axvline(T_theorem, color=_COLORS["certified"], lw=1.6, gid="T_theorem",
                   label=f"theorem's bound $T$ = {T_theorem:.3g} s")
        lo, hi = min(lo, T_theorem / 2), max(hi, T_theorem * 2)
    ax.set_xscale("log")
    ax.set_xlim(lo, hi)
    # log counts: the constant-L histogram has ~30x the intervals of the adaptive one
    ax.set_yscale("log")
    ax.set_ylim(0.7, None)
    ax.set_xlabel("inter-event time $t_{i+1} - t_i$ [s], log scale")
    ax.set_ylabel("number of inter-event intervals, log scale")
    ax.set_title(title)
    ax.grid(True, which="major", alpha=0.3)
    fig.legend(loc="outside lower center", ncols=2, fontsize=8, frameon=False)
    return fig


def plot_T_vs_min_gap(T_theorem: np.ndarray, min_inter_event: np.ndarray,
                      title: str = "Theorem's bound vs observed minimum, per trajectory") -> Figure:
    """Scatter of each trajectory's ``T_theorem`` (x) against its observed minimum gap (y).

    Log-log with the line ``y = x``: points above it satisfy the bound; their height above it
    is the conservatism. Non-finite pairs are left out (counted in the legend).
    """
    T = np.asarray(T_theorem, dtype=np.float64)
    g = np.asarray(min_inter_event, dtype=np.float64)
    ok = np.isfinite(T) & np.isfinite(g) & (T > 0) & (g > 0)
    fig = new_figure()
    ax = fig.add_subplot()
    ax.plot(T[ok], g[ok], ls="none", marker="o", ms=3, alpha=0.6, color=_COLORS["adaptive"],
            gid="points", label=f"trajectories ({int(ok.sum())} of {T.size})")
    if ok.any():
        lo = min(T[ok].min(), g[ok].min()) / 3
        hi = max(T[ok].max(), g[ok].max()) * 3
        ax.plot([lo, hi], [lo, hi], color="black", lw=1.0, ls="--", gid="identity",
                label="$y = x$ (bound exactly attained)")
        ax.set_xlim(lo, hi)
        ax.set_ylim(lo, hi)
        ratio = g[ok] / T[ok]
        ax.text(0.98, 0.20, f"observed / T: median {np.median(ratio):.3g}, "
                f"min {ratio.min():.3g}", transform=ax.transAxes, ha="right", va="bottom",
                fontsize=8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("theorem's lower bound $T$ [s], log scale")
    ax.set_ylabel("observed minimum inter-event time [s], log scale")
    ax.set_title(title)
    ax.grid(True, which="major", alpha=0.3)
    ax.legend(loc="lower right", fontsize=8, framealpha=0.9)
    return fig


def plot_update_rates(rates_by_policy: Mapping[str, np.ndarray],
                      title: str = "Average update rate per trajectory") -> Figure:
    """Box plots (log y) of the per-trajectory update rates, one box per L policy.

    ``rates_by_policy``: e.g. ``{"adaptive": rate_hz, "constant": rate_constant_hz,
    "certified": ...}`` (Hz); a policy with no finite value is left out. A policy given by
    a single value (e.g. a summary mean when only that is available) is drawn as a marker.
    Each policy's points are also on the axes as a line with gid ``"rates_<policy>"``.
    """
    fig = new_figure()
    ax = fig.add_subplot()
    names, data = [], []
    for name, values in rates_by_policy.items():
        v = np.atleast_1d(np.asarray(values, dtype=np.float64))
        v = v[np.isfinite(v) & (v > 0)]
        if v.size:
            names.append(name)
            data.append(v)
    for k, (name, v) in enumerate(zip(names, data)):
        pos = k + 1
        color = _COLORS.get(name, "#888888")
        if v.size > 1:
            parts = ax.boxplot([v], positions=[pos], widths=0.45, patch_artist=True,
                               showfliers=False, medianprops={"color": "black", "lw": 1.5})
            parts["boxes"][0].set_facecolor(color)
            parts["boxes"][0].set_alpha(0.35)
        jitter = np.linspace(-0.12, 0.12, v.size) if v.size > 1 else np.zeros(1)
        ax.plot(pos + jitter, v, ls="none", marker="o" if v.size > 1 else "D",
                ms=3 if v.size > 1 else 7, alpha=0.7, color=color, gid=f"rates_{name}")
        what = f"median {np.median(v):.3g} Hz\n(n = {v.size})" if v.size > 1 \
            else f"{v[0]:.3g} Hz\n(summary mean)"
        ax.text(pos + 0.3, float(np.median(v)), what, fontsize=8, va="center", ha="left")
    if data:
        ax.set_xticks(np.arange(1, len(data) + 1), [f"{n} $L_i$" for n in names])
        ax.set_xlim(0.5, len(data) + 0.9)
    ax.set_yscale("log")
    ax.set_ylabel("update rate $n_{events} / t_{end}$ [Hz], log scale")
    ax.set_title(title)
    ax.grid(True, which="major", axis="y", alpha=0.3)
    return fig


def plot_entry_time(initial_error: np.ndarray, t_first_entry: np.ndarray, horizon: float | None,
                    r: float, title: str = "Time to enter the $r$-ball") -> Figure:
    """Scatter of ``||xt(t_0)||`` (x, log) against the first time ``||xt|| < r`` (y, s).

    Trajectories that never enter before ``horizon`` are drawn at the horizon as crosses.
    """
    x = np.asarray(initial_error, dtype=np.float64)
    y = np.asarray(t_first_entry, dtype=np.float64)
    entered = np.isfinite(x) & np.isfinite(y)
    never = np.isfinite(x) & ~np.isfinite(y)
    fig = new_figure()
    ax = fig.add_subplot()
    ax.plot(x[entered], y[entered], ls="none", marker="o", ms=3, alpha=0.6,
            color=_COLORS["adaptive"], gid="entered", label=f"entered ({int(entered.sum())})")
    if never.any() and horizon is not None:
        ax.plot(x[never], np.full(int(never.sum()), float(horizon)), ls="none", marker="x",
                ms=5, color=_COLORS["constant"], gid="never",
                label=f"not entered by the horizon ({int(never.sum())})")
    if horizon is not None:
        ax.axhline(float(horizon), color="grey", lw=0.8, ls=":", label=f"horizon {horizon:g} s")
    ax.set_xscale("log")
    ax.set_xlabel("initial tracking error $\\|\\tilde{x}(t_0)\\|$ [state units], log scale")
    ax.set_ylabel(f"first time $\\|\\tilde{{x}}\\| < r$ = {r:.3g} [s]")
    ax.set_title(title)
    ax.grid(True, which="major", alpha=0.3)
    fig.legend(loc="outside lower center", ncols=2, fontsize=8, frameon=False)
    return fig


def plot_gap_vs_xt(series: Mapping[str, tuple[np.ndarray, np.ndarray]], r: float,
                   title: str = "Inter-event time against the tracking error at the event"
                   ) -> Figure:
    """Scatter (log-log) of ``||xt(t_i)||`` against the gap that follows, ``t_{i+1} - t_i``.

    ``series``: ``{policy: (xt_at_event, gap)}``, e.g. ``"adaptive"`` and ``"constant"``: with
    adaptive L the gaps grow as the error shrinks (``L_i`` shrinks with ``||xt(t_i)||``), with
    constant L they do not. ``r`` is drawn as a vertical line.
    """
    fig = new_figure()
    ax = fig.add_subplot()
    for name, (xt, gap) in series.items():
        xt = np.asarray(xt, dtype=np.float64)
        gap = np.asarray(gap, dtype=np.float64)
        ok = np.isfinite(xt) & np.isfinite(gap) & (xt > 0) & (gap > 0)
        ax.plot(xt[ok], gap[ok], ls="none", marker="o", ms=2, alpha=0.35,
                color=_COLORS.get(name, None), gid=name,
                zorder=3 if name == "adaptive" else 2,  # the sparser cloud on top
                rasterized=True,  # tens of thousands of markers: a bitmap inside the PDF
                label=f"{name} $L_i$ ({int(ok.sum())} intervals)")
    ax.axvline(r, color=_COLORS["r"], lw=1.2, ls="--", gid="r", label=f"$r$ = {r:.3g}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("tracking error at the event $\\|\\tilde{x}(t_i)\\|$ [state units], log scale")
    ax.set_ylabel("next inter-event time $t_{i+1} - t_i$ [s], log scale")
    ax.set_title(title)
    ax.grid(True, which="major", alpha=0.3)
    leg = fig.legend(loc="outside lower center", ncols=3, fontsize=8, frameon=False)
    for handle in leg.legend_handles:
        handle.set_alpha(1.0)
    return fig


def plot_periodic_vs_event(event_counts: np.ndarray, periodic_updates: float | None,
                           T_s: float | None, horizon: float | None,
                           sample_mean: float | None = None,
                           title: str = "Event-triggered vs periodic updates") -> Figure:
    """Histogram of per-trajectory event-triggered update counts with the periodic baseline.

    **Arguments:**
    - ``event_counts``: control updates per trajectory (adaptive L), drawn as a histogram
      with log-spaced bins (gid ``"events"``).
    - ``periodic_updates``: updates per trajectory of the longest fixed period ``T_s`` (s)
      that still keeps the ultimate bound on the sweep's sample (vertical line, gid
      ``"periodic"``); None when the sweep ran no periodic baseline (said on the plot).
    - ``sample_mean``: mean event-triggered count on the trajectories the baseline used
      (dashed line, gid ``"sample_mean"``), if given.
    """
    from matplotlib.ticker import MaxNLocator

    n = np.asarray(event_counts, dtype=np.float64)
    n = n[np.isfinite(n) & (n >= 0)]
    fig = new_figure()
    ax = fig.add_subplot()
    values = n.tolist() + [v for v in (periodic_updates, sample_mean) if _finite(v)]
    positive = [v for v in values if v > 0]
    if positive:
        lo, hi = min(positive) / 1.5, max(positive) * 1.5
        edges = np.geomspace(lo, hi, 41)
        counts, _ = np.histogram(n, bins=edges)
        ax.stairs(counts, edges, fill=True, alpha=0.55, color=_COLORS["adaptive"], gid="events",
                  label=f"event-triggered, adaptive $L_i$ (median {np.median(n):.0f})")
        ax.set_xlim(lo, hi)
    if _finite(sample_mean):
        ax.axvline(sample_mean, color=_COLORS["adaptive"], lw=1.5, ls="--", gid="sample_mean",
                   label=f"event-triggered mean on the baseline's sample ({sample_mean:.0f})")
    if _finite(periodic_updates):
        label = f"periodic, $T_s$ = {T_s:.3g} s ({periodic_updates:.0f} updates)" \
            if _finite(T_s) else f"periodic ({periodic_updates:.0f} updates)"
        ax.axvline(periodic_updates, color=_COLORS["periodic"], lw=1.8, gid="periodic",
                   label=label)
    else:
        ax.text(0.98, 0.97, "no periodic-sampling baseline in this sweep",
                transform=ax.transAxes, ha="right", va="top", fontsize=8, color="grey")
    ax.set_xscale("log")
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    span = f" in {horizon:g} s" if _finite(horizon) else ""
    ax.set_xlabel(f"control updates per trajectory{span}, log scale")
    ax.set_ylabel("number of trajectories")
    ax.set_title(title)
    ax.grid(True, which="major", alpha=0.3)
    fig.legend(loc="outside lower center", ncols=2, fontsize=8, frameon=False)
    return fig


def gaps_from_trace(trace: TrackingTrace) -> tuple[np.ndarray, np.ndarray]:
    """``(||xt(t_i)||, t_{i+1} - t_i)`` for each event but the last, from a trace."""
    idx = np.searchsorted(trace.t, trace.event_t)
    return trace.xt[idx[:-1]], np.diff(trace.event_t)


def _finite(x) -> bool:
    return x is not None and isinstance(x, (int, float, np.floating, np.integer)) \
        and math.isfinite(float(x))


# ----------------------------------------------------------------------------------------------
# A sweep's output folder


class SweepData(NamedTuple):
    """What the sweep plots read from a sweep folder (``docs/sweep_format.md``)."""

    summary: dict
    trajectories: dict  # column name -> 1-D array
    inter_event: dict | None  # edges, counts, counts_constant, T_min; None if absent


def load_sweep(sweep_dir: str | Path) -> SweepData:
    """Read ``summary.json``, ``trajectories.npz`` and (if present) ``inter_event.npz``."""
    d = Path(sweep_dir)
    summary_path, table_path = d / "summary.json", d / "trajectories.npz"
    for p in (summary_path, table_path):
        if not p.is_file():
            raise InputError("sweep", "a sweep output folder with summary.json and "
                             "trajectories.npz", str(d))
    try:
        summary = json.loads(summary_path.read_text())
        with np.load(table_path) as z:
            table = {k: z[k] for k in z.files}
        inter = None
        if (d / "inter_event.npz").is_file():
            with np.load(d / "inter_event.npz") as z:
                inter = {k: z[k] for k in z.files}
    except (ValueError, OSError) as exc:
        raise InputError("sweep", "readable summary.json / .npz files",
                         f"{d}: {type(exc).__name__}: {exc}") from None
    return SweepData(summary, table, inter)


def _column(table: dict, name: str) -> np.ndarray | None:
    return np.asarray(table[name]) if name in table else None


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


def _sweep_problem(summary: dict):
    """The problem, reference name, horizon and step of a sweep, from ``summary.json``.

    ``config`` holds the resolved sweep settings (``problem`` spec, ``gain``, ``sigma``,
    ``r``, ``reference``, ``horizon``, ``step``); ``problem`` the resolved design. None if the
    problem cannot be rebuilt or comes out different from what the sweep used (its ``r``).
    """
    from etverify.problems import load_problem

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
    for policy in ("adaptive", "constant"):
        ro = simulate(problem, reference, x0[pick], phase[pick],
                      traced_config(horizon, policy, step))
        xs, gs = [], []
        for b in range(len(pick)):
            xt, gap = gaps_from_trace(trace_from_rollout(ro, b))
            xs.append(xt)
            gs.append(gap)
        out[policy] = (np.concatenate(xs), np.concatenate(gs))
    return out, len(pick)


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
