"""Figures: the paper's Figure 1 from the engine's dense trace, the same for any problem, and
the plots of a sweep."""

from etverify.figures._canvas import (
    DPI,
    EXTRA_STEMS,
    FIGSIZE,
    FIGURE1_STEMS,
    FORMATS,
    SWEEP_STEMS,
    figure_bytes,
    new_figure,
    save_figure,
)
from etverify.figures._paper import (
    TrackingTrace,
    builtin_figures,
    case1_policy_figure,
    figure1_panels,
    gaps_from_trace,
    paper_figure_1,
    plot_tracking,
    simulate_case1_constant,
    simulate_figure1,
    trace_from_rollout,
    traced_config,
    write_figure1,
)
from etverify.figures._problem import problem_figures
from etverify.figures._sweep import SweepData, load_sweep, sweep_figures
from etverify.figures._sweep_plots import (
    plot_entry_time,
    plot_gap_vs_xt,
    plot_inter_event_distribution,
    plot_periodic_vs_event,
    plot_T_vs_min_gap,
    plot_trigger_comparison,
    plot_update_rates,
)

__all__ = [
    "DPI",
    "EXTRA_STEMS",
    "FIGSIZE",
    "FIGURE1_STEMS",
    "FORMATS",
    "SWEEP_STEMS",
    "SweepData",
    "TrackingTrace",
    "builtin_figures",
    "case1_policy_figure",
    "figure1_panels",
    "figure_bytes",
    "gaps_from_trace",
    "load_sweep",
    "new_figure",
    "paper_figure_1",
    "plot_T_vs_min_gap",
    "plot_entry_time",
    "plot_gap_vs_xt",
    "plot_inter_event_distribution",
    "plot_periodic_vs_event",
    "plot_tracking",
    "plot_trigger_comparison",
    "plot_update_rates",
    "problem_figures",
    "save_figure",
    "simulate_case1_constant",
    "simulate_figure1",
    "sweep_figures",
    "trace_from_rollout",
    "traced_config",
    "write_figure1",
]
