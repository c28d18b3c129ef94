"""Figure-1-style plots for any problem and reference (``etverify figures --problem P``).

:func:`problem_figures` simulates one trajectory of the event-triggered loop (eqn:xt_trig,
eqn:trig_con) with adaptive ``L_i`` (Remark rem:Li) and again with ``L_i = L_0``, and writes

- ``{problem}_{reference}_trace``: ``||xt(t)||``, the trigger's left side (``W_i^T|e|`` against
  ``||xt||`` when the problem gives a weight scale, else ``L_i^T|e|`` against
  ``sigma alpha3/beta``), ``r``, ``r1`` and the events (:func:`plot_tracking`);
- ``{problem}_{reference}_gap_vs_xt``: inter-event time against ``||xt(t_i)||``, adaptive
  against constant ``L`` (:func:`plot_gap_vs_xt`);

as PNG and PDF, each file atomically (:func:`save_figure`).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from etverify.errors import InputError
from etverify.figures._canvas import save_figure
from etverify.figures._paper import gaps_from_trace, plot_tracking, trace_from_rollout
from etverify.figures._sweep_plots import plot_gap_vs_xt


def _config(horizon: float, policy: str, max_events: int, step: float | None, trigger=None):
    from etverify.engine import EngineConfig

    step = EngineConfig().step if step is None else float(step)
    config = EngineConfig(horizon=float(horizon), step=step, L_policy=policy,
                          max_events=int(max_events),
                          trace_length=math.ceil(horizon / step) + int(max_events) + 64)
    if trigger is not None:
        config = trigger.engine(config)
    return config.validated()


def _traced(problem, reference, x0, phase: float, horizon: float, policy: str,
            step: float | None, max_events: int, trigger=None):
    """One traced rollout; the event buffer doubles (up to 16x) until the run fits in it."""
    from etverify.engine import simulate

    for _ in range(5):
        ro = simulate(problem, reference, np.asarray(x0, np.float64)[None, :],
                      np.array([float(phase)]),
                      _config(horizon, policy, max_events, step, trigger))
        if float(ro.t_end[0]) >= horizon - 1e-9 and int(ro.n_events[0]) < max_events:
            return ro
        max_events *= 2
    raise InputError("horizon", f"a horizon short enough for {max_events // 2} events with "
                     f"L {policy} (the run was cut at t = {float(ro.t_end[0]):.4g} s)", horizon)


def _stem(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "_", text).strip("_") or "problem"


def problem_figures(problem, reference, out_dir: str | Path, *, x0=None, phase: float = 0.0,
                    horizon: float = 10.0, step: float | None = None,
                    max_events: int = 4096, trigger=None) -> list[Path]:
    """The trace and the adaptive-vs-constant gap plot of one trajectory (module docstring).

    **Arguments:** ``reference``: a name or a :class:`Reference` of ``problem``; ``x0``: the
    plant's initial state (default ``problem.x0``); ``phase``: the reference's phase (s);
    ``horizon``, ``step``: simulated time and RK4 step (s); ``max_events``: the first event
    buffer (doubled while a run overflows it); ``trigger``: a
    :class:`~etverify.loop.TriggerSpec` (None: the static rule, eqn:trig_con); another
    rule is named in the titles and its stems end in ``_<rule>``.

    **Returns:** the written paths, PNG before PDF, trace first.
    """
    if isinstance(reference, str):
        reference = problem.reference(reference)
    x0 = np.asarray(problem.x0 if x0 is None else x0, np.float64).reshape(-1)
    if x0.shape != (problem.n,) or not np.all(np.isfinite(x0)):
        raise InputError("x0", f"{problem.n} finite numbers", x0.tolist())
    adaptive = _traced(problem, reference, x0, phase, horizon, "adaptive", step, max_events,
                       trigger)
    constant = _traced(problem, reference, x0, phase, horizon, "constant", step, max_events,
                       trigger)
    other = trigger is not None and trigger.rule != "static"
    tag, suffix = (f" [{trigger.label()}]", f"_{trigger.rule}") if other else ("", "")
    r, r1 = float(problem.r), float(problem.r1)
    where = f"x0 = {np.array2string(x0, precision=3, separator=', ')}, phase {phase:g}"
    trace = trace_from_rollout(adaptive, 0, problem.trigger_weight_scale)
    fig = plot_tracking(trace, r, r1, f"{problem.name} / {reference.name}: {where}{tag}",
                        t_entry=float(adaptive.t_first_entry[0]))
    stem = f"{_stem(problem.name)}_{_stem(reference.name)}"
    trace_stem, gap_stem = f"{stem}_trace{suffix}", f"{stem}_gap_vs_xt{suffix}"
    paths = save_figure(fig, out_dir, trace_stem)
    series = {"adaptive": gaps_from_trace(trace_from_rollout(adaptive, 0)),
              "constant": gaps_from_trace(trace_from_rollout(constant, 0))}
    fig = plot_gap_vs_xt(series, r, title=f"{problem.name} / {reference.name}: inter-event "
                         "time vs $\\|\\tilde{x}\\|$ at the event, adaptive vs constant $L_i$"
                         + tag)
    return paths + save_figure(fig, out_dir, gap_stem)
