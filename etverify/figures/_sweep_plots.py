"""The plots of a sweep's output folder, one function each."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from matplotlib.figure import Figure

from etverify.figures._canvas import _COLORS, new_figure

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




def _finite(x) -> bool:
    return x is not None and isinstance(x, (int, float, np.floating, np.integer)) \
        and math.isfinite(float(x))


_RULE_COLORS = ("#1f3b99", "#e07b00", "#1e8449", "#7d3c98", "#c0392b")


def plot_trigger_comparison(edges: np.ndarray, counts_by_rule: Mapping[str, np.ndarray],
                            updates_by_rule: Mapping[str, np.ndarray],
                            title: str = "Triggering rules on the same initial states and "
                            "phases") -> Figure:
    """Two panels, one colour per rule (docs/theory.md section 10): the inter-event time
    distributions (log-spaced bins, log x; one outline per rule, gid ``hist_<k>``) and the
    updates per trajectory (box plots with the points, gid ``updates_<k>``).

    **Arguments:** ``edges`` (K+1, s); ``counts_by_rule``: ``{label: counts (K)}``;
    ``updates_by_rule``: ``{label: events per trajectory}``, in the same order.
    """
    edges = np.asarray(edges, dtype=np.float64)
    fig = new_figure((10.0, 4.2))
    ax, bx = fig.subplots(1, 2, width_ratios=(3, 2))
    filled = np.zeros(len(edges) - 1, bool)
    for k, (label, counts) in enumerate(counts_by_rule.items()):
        counts = np.asarray(counts)
        filled |= counts > 0
        ax.stairs(counts, edges, lw=1.6, color=_RULE_COLORS[k % len(_RULE_COLORS)],
                  label=f"{label}: {int(counts.sum())} intervals", gid=f"hist_{k}")
    if filled.any():
        idx = np.flatnonzero(filled)
        ax.set_xlim(float(edges[idx[0]]) / 2, float(edges[idx[-1] + 1]) * 2)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_ylim(0.7, None)
    ax.set_xlabel("inter-event time $t_{i+1} - t_i$ [s], log scale")
    ax.set_ylabel("number of inter-event intervals, log scale")
    ax.grid(True, which="major", alpha=0.3)
    fig.legend(loc="outside lower center", ncols=len(counts_by_rule), fontsize=8,
               frameon=False)
    names = list(updates_by_rule)
    for k, label in enumerate(names):
        v = np.asarray(updates_by_rule[label], dtype=np.float64)
        color = _RULE_COLORS[k % len(_RULE_COLORS)]
        parts = bx.boxplot([v], positions=[k + 1], widths=0.5, patch_artist=True,
                           showfliers=False, medianprops={"color": "black", "lw": 1.5})
        parts["boxes"][0].set_facecolor(color)
        parts["boxes"][0].set_alpha(0.35)
        jitter = np.linspace(-0.15, 0.15, v.size) if v.size > 1 else np.zeros(v.size)
        bx.plot(k + 1 + jitter, v, ls="none", marker="o", ms=2, alpha=0.5, color=color,
                gid=f"updates_{k}")
    bx.set_xticks(np.arange(1, len(names) + 1), [n.split(" (")[0] for n in names])
    bx.set_ylabel("control updates per trajectory")
    bx.grid(True, which="major", axis="y", alpha=0.3)
    fig.suptitle(title)
    return fig
