"""The timing map's figure: ``T_lower`` and ``T_upper`` of each cell over ``||xt||`` and over
reference time, with simulated inter-event times overlaid (``etverify timing-map``)."""

from __future__ import annotations

import numpy as np
from matplotlib.collections import LineCollection

from etverify.figures._canvas import _COLORS, new_figure
from etverify.timing import norm_range


def _segments(x0, x1, y):
    ok = np.isfinite(y) & (y > 0)
    return np.stack([np.stack([x0[ok], y[ok]], 1), np.stack([x1[ok], y[ok]], 1)], 1)


def timing_map_figure(m, problem, reference, check=None):
    """Two panels: over ``||xt||`` (each cell a segment over its norm range) and over reference
    time (each cell over its time range), ``T_lower`` (blue) and finite ``T_upper`` (red); the
    next inter-event times of simulated events (grey dots) from ``check``
    (:func:`etverify.timing._simulated.check_map`), or none."""
    C = m.cells
    s_lo, s_hi = norm_range(C.xt_lo, C.xt_hi)
    fig = new_figure((10.0, 4.6))
    axes = fig.subplots(1, 2, sharey=True)
    finite = np.isfinite(m.T_upper)
    for ax, (a, b), col, label in ((axes[0], (s_lo, s_hi), 0, "$\\|\\tilde x(t_i)\\|$"),
                                   (axes[1], (C.time_lo, C.time_hi), 1,
                                    "reference time $\\phi + t_i$ (s)")):
        if check is not None and len(check.gaps):
            g = check.gaps
            ok = np.isfinite(g[:, 2])
            ax.plot(g[ok, col], g[ok, 2], ".", ms=1.5, color=_COLORS["event"], alpha=0.5,
                    label="simulated $t_{i+1} - t_i$", rasterized=True)
        ax.add_collection(LineCollection(_segments(a, b, m.T_lower), colors=_COLORS["xt"],
                                         linewidths=0.8, label="$T_{lower}$ of a cell"))
        ax.add_collection(LineCollection(_segments(a, b, m.T_upper), colors=_COLORS["r"],
                                         linewidths=0.8, label="$T_{upper}$ of a cell"))
        ax.set_xlabel(label)
        ax.set_yscale("log")
        ax.autoscale()
        ax.grid(True, which="major", alpha=0.3)
    axes[0].axvline(float(problem.r), color=_COLORS["r1"], lw=0.8, ls="--", label="$r$")
    axes[0].set_xscale("log")
    axes[0].set_ylabel("time to the next event (s)")
    axes[0].legend(loc="lower left", fontsize=7)
    fig.suptitle(f"timing map {problem.name}/{reference.name} ({len(C.time_lo)} cells, "
                 f"L {m.policy}): T_upper bounded on {finite.mean():.0%} of the cells",
                 fontsize=9)
    return fig
