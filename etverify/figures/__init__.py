"""Figures: the paper's Figure 1 from the engine's dense trace, the same for any problem, the
plots of a sweep and of a timing map.
"""

from ._canvas import DPI as DPI
from ._canvas import EXTRA_STEMS as EXTRA_STEMS
from ._canvas import FIGSIZE as FIGSIZE
from ._canvas import FIGURE1_STEMS as FIGURE1_STEMS
from ._canvas import FORMATS as FORMATS
from ._canvas import SWEEP_STEMS as SWEEP_STEMS
from ._canvas import figure_bytes as figure_bytes
from ._canvas import new_figure as new_figure
from ._canvas import save_figure as save_figure
from ._paper import TrackingTrace as TrackingTrace
from ._paper import builtin_figures as builtin_figures
from ._paper import case1_policy_figure as case1_policy_figure
from ._paper import figure1_panels as figure1_panels
from ._paper import gaps_from_trace as gaps_from_trace
from ._paper import paper_figure_1 as paper_figure_1
from ._paper import plot_tracking as plot_tracking
from ._paper import simulate_case1_constant as simulate_case1_constant
from ._paper import simulate_figure1 as simulate_figure1
from ._paper import trace_from_rollout as trace_from_rollout
from ._paper import traced_config as traced_config
from ._paper import write_figure1 as write_figure1
from ._problem import problem_figures as problem_figures
from ._reach import reach_figure as reach_figure
from ._reach import reach_folder_figure as reach_folder_figure
from ._sweep import sweep_figures as sweep_figures
from ._sweep_plots import plot_entry_time as plot_entry_time
from ._sweep_plots import plot_gap_vs_xt as plot_gap_vs_xt
from ._sweep_plots import plot_inter_event_distribution as plot_inter_event_distribution
from ._sweep_plots import plot_periodic_vs_event as plot_periodic_vs_event
from ._sweep_plots import plot_T_vs_min_gap as plot_T_vs_min_gap
from ._sweep_plots import plot_trigger_comparison as plot_trigger_comparison
from ._sweep_plots import plot_update_rates as plot_update_rates
from ._timing_map import timing_map_figure as timing_map_figure

__all__ = [
    "builtin_figures",
    "case1_policy_figure",
    "DPI",
    "EXTRA_STEMS",
    "FIGSIZE",
    "figure1_panels",
    "FIGURE1_STEMS",
    "figure_bytes",
    "FORMATS",
    "gaps_from_trace",
    "new_figure",
    "paper_figure_1",
    "plot_entry_time",
    "plot_gap_vs_xt",
    "plot_inter_event_distribution",
    "plot_periodic_vs_event",
    "plot_T_vs_min_gap",
    "plot_tracking",
    "plot_trigger_comparison",
    "plot_update_rates",
    "problem_figures",
    "save_figure",
    "simulate_case1_constant",
    "simulate_figure1",
    "sweep_figures",
    "SWEEP_STEMS",
    "timing_map_figure",
    "reach_figure",
    "reach_folder_figure",
    "trace_from_rollout",
    "traced_config",
    "TrackingTrace",
    "write_figure1",
]
