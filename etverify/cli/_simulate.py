"""``etverify simulate``: one trajectory of the event-triggered closed loop."""

from __future__ import annotations

import json

import numpy as np

from etverify.engine import EngineConfig
from etverify.sweep import add_perturbation_arguments, perturbation_from_args

from ._common import (
    add_problem_arguments,
    add_trigger_arguments,
    engine_config,
    positive_float,
    problem_from_args,
)

# What each early stop means and what to change (the engine's flags, EngineConfig).
STOP_REASONS = {
    "overflow": "the event buffer filled (raise --max-events)",
    "diverged": f"the state left the divergence bound "
                f"{EngineConfig._field_defaults['divergence_bound']:g} or became NaN/inf (the "
                f"design or the claimed L may be wrong)",
    "truncated": "the loop's iteration cap was reached (events packed closer than the step)",
}


def register(subparsers):
    p = subparsers.add_parser(
        "simulate", help="simulate one trajectory and print its event statistics",
        description="Simulate one trajectory of the event-triggered loop (eqn:xt_trig, "
        "eqn:trig_con). Defaults reproduce the paper's initial state.")
    add_problem_arguments(p)
    p.add_argument("--x0", default=None,
                   help="plant initial state, comma-separated (default: the problem's, "
                   "spring: 5,-1); write --x0=-3,2 for a leading minus")
    p.add_argument("--phase", type=float, default=0.0,
                   help="reference phase phi: the reference starts at its time phi (default 0)")
    p.add_argument("--L", dest="L_policy", default=None,
                   choices=("adaptive", "constant", "certified"),
                   help="L_i policy: adaptive (Remark rem:Li, default), constant (L_i = L_0), "
                   "or certified (adaptive, with L(R) from a table certified on S(R) by "
                   "interval arithmetic instead of the problem's claim)")
    p.add_argument("--constant-L", action="store_true", help="same as --L constant")
    p.add_argument("--horizon", type=positive_float("horizon"), default=10.0,
                   help="simulated time in seconds (default 10)")
    p.add_argument("--step", type=positive_float("step"), default=None,
                   help="RK4 step in seconds (default 1e-3)")
    p.add_argument("--max-events", type=int, default=None,
                   help="event buffer size; the run stops (flagged overflow) beyond it "
                   "(default: 4096, or 6000 per simulated second for constant L)")
    add_trigger_arguments(p)
    add_perturbation_arguments(p)
    p.add_argument("--json", action="store_true",
                   help="print one JSON object (the last line of stdout)")
    p.add_argument("--events", action="store_true", help="include the event times")
    p.set_defaults(func=run)


def run(args) -> int:
    from etverify.engine import simulate
    from etverify.problem import parse_vector
    from etverify.statistics import trajectory_summary

    problem, reference = problem_from_args(args)
    x0 = problem.x0 if args.x0 is None else parse_vector(args.x0, problem.n, "x0")
    config = engine_config(args, args.horizon)
    perturbation = perturbation_from_args(args, problem, config.horizon)
    if perturbation is not None:
        config = config._replace(perturbation=perturbation).validated()
    if args.L_policy == "certified":
        from etverify.bounds import certified_lipschitz_table, initial_radius

        R0 = initial_radius(problem, reference, x0, args.phase)
        problem = problem.replace(
            lipschitz=certified_lipschitz_table(problem, reference, R_max=2.0 * R0))
    rollout = simulate(problem, reference, np.asarray(x0)[None, :], np.array([args.phase]), config)
    summary = trajectory_summary(rollout, 0, events=args.events)
    summary.update(problem=problem.name, reference=reference.name, x0=[float(v) for v in x0],
                   phase=float(args.phase), L_policy=args.L_policy or config.L_policy,
                   trigger=config.trigger,
                   horizon=config.horizon,
                   step=config.step, r=problem.r, r1=problem.r1, sigma=problem.sigma)
    if perturbation is not None:
        summary["perturbation"] = " ".join(perturbation.flags())
    if args.json:
        print(json.dumps(summary))
        return 0
    print(format_summary(summary))
    return 0


def format_summary(s: dict) -> str:
    def f(value, fmt):
        return "n/a" if value is None else format(value, fmt)

    lines = [
        f"{s['problem']} / {s['reference']}  x0={s['x0']}  phase={s['phase']:g}  "
        f"L={s['L_policy']}  horizon={s['horizon']:g} s  step={s['step']:g} s"
        + (f"  trigger={s['trigger']}" if s.get("trigger", "static") != "static" else ""),
        f"  r = {s['r']:g}, ultimate bound r1 = {s['r1']:.6g}, sigma = {s['sigma']:g}",
        f"  control updates          {s['n_events']}",
        f"  min inter-event time     {f(s['min_inter_event'], '.6g')} s "
        f"(event {s['min_inter_event_index']})",
        f"  first entry into r-ball  {f(s['t_first_entry'], '.6g')} s, "
        f"{s['events_before_entry']} events before it",
        f"  average update rate      {f(s['rate_hz'], '.4g')} Hz (whole run), "
        f"{f(s['rate_before_entry_hz'], '.4g')} Hz (until first entry)",
        f"  ||xt|| final             {f(s['xt_final'], '.6g')}; max after entry "
        f"{f(s['xt_max_after_entry'], '.6g')}",
    ]
    if s.get("perturbation"):
        lines.insert(1, f"  perturbed: {s['perturbation']}")
    if s.get("jumps"):
        lines.append(f"  input jumps              {s['jumps']}")
    flags = [k for k in ("overflow", "diverged", "truncated") if s.get(k)]
    if flags:
        lines.append(f"  WARNING: run stopped early ({', '.join(flags)}) at t = "
                     f"{s['t_end']:.6g} s: " + "; ".join(STOP_REASONS[k] for k in flags))
    if "event_times" in s:
        lines.append("  event times: " + " ".join(f"{t:.9f}" for t in s["event_times"]))
    return "\n".join(lines)
