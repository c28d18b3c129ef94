"""Figure sizes, file stems and colours, and saving a figure atomically."""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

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
    "triggers": "trigger_comparison",  # a sweep with trigger.compare (also the sweep's own)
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
