"""The paper's reproduction table (the README's): Case I and II, adaptive and constant L."""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from etverify.engine import EngineConfig, constant_L_event_buffer, simulate, trace_length_for
from etverify.problem import Problem
from etverify.statistics import trajectory_summary

PAPER = {
    # (quantity, case) -> (paper's figure, relative tolerance or an absolute range)
    ("events", "case1"): 301,
    ("events", "case2"): 304,
    ("min_inter_event", "case1"): 0.005,
    ("min_inter_event", "case2"): 0.005,
    ("rate_hz", "case1"): 30.0,
    # "around 30 Hz" for 304 executions in 10 s: the average is 30.4 Hz.
    ("rate_hz", "case2"): 30.4,
    ("rate_before_entry_hz", "case1"): 46.0,
    ("rate_before_entry_hz", "case2"): 46.0,
    ("constant_rate_hz", "case1"): 943.0,
    ("constant_rate_before_entry_hz", "case1"): 1586.0,
    ("T_theory", "case1"): 6e-8,
    ("T_theory", "case2"): 3e-8,
    ("r_min", "case2"): 0.0075,
}

# Acceptance bands of the reproduction: counts and rates within 2 % of the paper's,
# constant-L rates within 3 %, the minimum inter-event time inside an absolute range; the
# theorems' bounds within 5 %.
BANDS = {
    "events": ("rel", 0.02),
    "rate_hz": ("rel", 0.02),
    "rate_before_entry_hz": ("rel", 0.02),
    "constant_rate_hz": ("rel", 0.03),
    "constant_rate_before_entry_hz": ("rel", 0.03),
    "min_inter_event": ("range", {"case1": (0.0048, 0.0051), "case2": (0.0047, 0.0051)}),
    "T_theory": ("rel", 0.05),
    "r_min": ("rel", 0.02),
}

LABELS = {
    "events": "control executions in 10 s",
    "min_inter_event": "minimum inter-execution time [s]",
    "rate_hz": "average update rate, whole run [Hz]",
    "rate_before_entry_hz": "average update rate until first entry [Hz]",
    "constant_rate_hz": "constant L: rate, whole run [Hz]",
    "constant_rate_before_entry_hz": "constant L: rate until first entry [Hz]",
    "T_theory": "theoretical min inter-execution time [s]",
    "r_min": "smallest admissible r (Case II)",
}


def within(quantity: str, case: str, value, paper) -> bool | None:
    if value is None or paper is None or not np.isfinite(value):
        return None
    kind, band = BANDS[quantity]
    if kind == "range":
        lo, hi = band[case]
        return bool(lo <= value <= hi)
    return bool(abs(value - paper) <= band * abs(paper))


def run_reproduction(problem: Problem, horizon: float = 10.0, step: float | None = None,
                     bounds: Callable[[Problem, str], dict] | None = None,
                     log: Callable[[str], None] = lambda message: None,
                     trace: bool = False) -> tuple[dict, dict]:
    """Simulate the paper's four runs and compare with its figures.

    ``bounds(problem, case)`` may supply ``T_theory`` (and ``r_min`` for case2) from the bound
    module; rows without a computed value are reported as not computed. With ``trace`` the
    adaptive runs keep a dense trace (for Figure 1).

    **Returns:** ``(result, rollouts)``: the JSON-ready table and runs, and the
    :class:`~etverify.engine.Rollout` of each ``(case, policy)``.
    """
    runs: dict = {}
    trace_rollouts: dict = {}
    for case in ("case1", "case2"):
        runs[case] = {}
        for policy in ("adaptive", "constant"):
            max_events = (4096 if policy == "adaptive"
                          else max(4096, constant_L_event_buffer(horizon)))
            config = EngineConfig(horizon=horizon, L_policy=policy, max_events=max_events)
            if step is not None:
                config = config._replace(step=step)
            if trace and policy == "adaptive":
                config = config._replace(trace_length=trace_length_for(horizon, config.step))
            start = time.perf_counter()
            rollout = simulate(problem, case, problem.x0[None, :], np.zeros(1), config)
            summary = trajectory_summary(rollout, 0, events=False)
            summary["wall_s"] = time.perf_counter() - start
            runs[case][policy] = summary
            trace_rollouts[(case, policy)] = rollout
            log(f"{case} {policy:8s}: {summary['n_events']} events, "
                f"{summary['wall_s']:.1f} s")

    values: dict = {}
    for case in ("case1", "case2"):
        a, c = runs[case]["adaptive"], runs[case]["constant"]
        values[("events", case)] = a["n_events"]
        values[("min_inter_event", case)] = a["min_inter_event"]
        values[("rate_hz", case)] = a["rate_hz"]
        values[("rate_before_entry_hz", case)] = a["rate_before_entry_hz"]
        values[("constant_rate_hz", case)] = c["rate_hz"]
        values[("constant_rate_before_entry_hz", case)] = c["rate_before_entry_hz"]
        if bounds is not None:
            start = time.perf_counter()
            for key, value in bounds(problem, case).items():
                values[(key, case)] = value
            log(f"{case} bounds: {time.perf_counter() - start:.1f} s")

    rows = []
    for quantity in LABELS:
        row = {"quantity": quantity, "label": LABELS[quantity]}
        for case in ("case1", "case2"):
            ours = values.get((quantity, case))
            paper = PAPER.get((quantity, case))
            row[case] = {"etverify": ours, "paper": paper,
                         "within_tolerance": within(quantity, case, ours, paper)}
        rows.append(row)
    result = {"problem": problem.name, "horizon": horizon, "x0": problem.x0.tolist(),
              "r": problem.r, "r1": problem.r1, "sigma": problem.sigma, "rows": rows,
              "runs": runs}
    return result, trace_rollouts


def format_table(result: dict) -> str:
    def cell(v):
        if v is None:
            return "-"
        if isinstance(v, (int, np.integer)):
            return str(int(v))
        if not math.isfinite(v):
            return "-"
        return f"{v:.4g}"

    def mark(ok):
        return {True: "ok", False: "OFF", None: ""}[ok]

    header = (f"{'quantity':44s} | {'Case I':>10s} {'paper':>8s} {'':3s} | "
              f"{'Case II':>10s} {'paper':>8s} {'':3s}")
    lines = [header, "-" * len(header)]
    for row in result["rows"]:
        c1, c2 = row["case1"], row["case2"]
        lines.append(
            f"{row['label']:44s} | {cell(c1['etverify']):>10s} {cell(c1['paper']):>8s} "
            f"{mark(c1['within_tolerance']):3s} | {cell(c2['etverify']):>10s} "
            f"{cell(c2['paper']):>8s} {mark(c2['within_tolerance']):3s}")
    lines.append("")
    lines.append("ok: within the acceptance band (counts and rates 2 %, constant-L rates 3 %, "
                 "min inter-event in [0.0048, 0.0051] s / [0.0047, 0.0051] s, bounds 5 %)")
    return "\n".join(lines)
