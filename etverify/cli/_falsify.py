"""``etverify falsify``: search a region for the trajectory with the shortest inter-event time
(or the largest violation of the sweep's other checks) and print the command that replays it.

``etverify falsify [--problem P] [--reference R] [--x0-box=LO:HI] [--phases LO:HI]
[--horizon T] [--L adaptive|constant] [--trigger RULE ...] [--budget SECONDS] [--objective OBJ]
[--disturbance SPEC] [--noise SPEC] [--delay D] [--pieces K] [--realizations] [--seed S]
[--json]``. With ``random:B[:DWELL]`` bounds the search also runs over ``K`` pieces' values of
each such signal and the delay in ``[0, D]`` (docs/falsify.md, "Under a perturbation").
The last line of stdout is one JSON object (``min_inter_event``, ``x0``, ``phase``,
``event_index``, ``t_event``, ``replay``, ``evaluations``, ``seconds``, ...). Progress goes to
stderr unless ``--quiet``. Exit status 0; 2 for bad input. Method: docs/falsify.md.
"""

from __future__ import annotations

import json

import numpy as np

from etverify.errors import InputError
from etverify.sweep import (
    add_perturbation_arguments,
    add_search_arguments,
    perturbation_from_args,
    search_space_of,
)

from ._common import (
    add_problem_arguments,
    add_region_arguments,
    add_trigger_arguments,
    engine_config,
    positive_float,
    problem_from_args,
    progress_printer,
    region_from_args,
    replay_command,
    spec_from_args,
)

_PROGRESS_EVERY_S = 5.0  # progress lines when stderr is not a terminal
_ELITES = 8


def register(subparsers):
    from etverify.falsify import OBJECTIVES

    p = subparsers.add_parser(
        "falsify", help="search a region for the shortest inter-event time (a witness)",
        description="Search a region of initial states x(0) and reference phases for the "
        "trajectory with the shortest inter-event time (events in [0, horizon]): a "
        "space-filling sample (box corners and faces included), then a batched evolution "
        "strategy around the best few, each generation one engine batch (docs/falsify.md). "
        "The result is a witness, an upper end for the true minimum that `etverify certify` "
        "bounds from below. Other objectives search for the largest ||xt|| after the first "
        "entry into the r-ball (against r1) or the largest decrease margin Vdot + (1 - sigma) "
        "alpha3 (against 0). Default region: x(0) in [-5, 5]^n, phases [0, 2 pi], 10 s.")
    add_problem_arguments(p)
    add_region_arguments(p, example="-5,-5:5,5",
                         horizon_help="simulated time in seconds (default 10)")
    p.add_argument("--budget", type=positive_float("budget"), default=300.0,
                   help="wall time of the search in seconds (default 300); 40%% goes to the "
                   "initial sample")
    p.add_argument("--objective", default="min-gap", choices=OBJECTIVES,
                   help="min-gap: shortest inter-event time (default); max-xt-after-entry: "
                   "largest ||xt|| after the first entry into the r-ball; max-decrease: "
                   "largest Vdot + (1 - sigma) alpha3 at step points with ||xt|| >= r")
    add_trigger_arguments(p)
    add_perturbation_arguments(p)
    add_search_arguments(p)
    p.add_argument("--seed", type=int, default=0, help="random seed, an integer >= 0 "
                   "(default 0)")
    p.add_argument("--batch", type=int, default=512,
                   help="trajectories per engine batch, a multiple of 8 (default 512; each "
                   "refinement generation is one batch: 8 elites x batch/8 offspring)")
    p.add_argument("--json", action="store_true", help="print only the JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=run, step=None, max_events=None, constant_L=False)


def run(args) -> int:
    from etverify.falsify import falsify

    if args.seed < 0:
        raise InputError("seed", "an integer >= 0", args.seed)
    if args.batch < _ELITES or args.batch % _ELITES:
        raise InputError("batch", f"a multiple of {_ELITES} >= {_ELITES}", args.batch)
    spec = spec_from_args(args)
    if spec.rule != "static" and args.objective != "min-gap":
        # the other objectives' thresholds (r1, a zero decrease margin) are the static rule's
        raise InputError("objective", f"min-gap with --trigger {spec.rule}", args.objective)
    problem, reference = problem_from_args(args)
    region = region_from_args(args, problem.n, args.horizon)
    config = engine_config(args, region.horizon)
    if args.realizations:
        perturbation = perturbation_from_args(args, problem, region.horizon)
    else:  # bounds: the pieces' values and the delay are searched
        perturbation = search_space_of(problem, args.disturbance, args.noise, args.delay,
                                       horizon=region.horizon, pieces=args.pieces,
                                       problem_spec=args.problem)
    if perturbation is not None:
        config = config._replace(perturbation=perturbation).validated()
    progress, done = progress_printer(args, quiet_with_json=False,
                                      lines_every_s=_PROGRESS_EVERY_S)
    res = falsify(problem, reference, region, config, objective=args.objective,
                  budget_s=args.budget, seed=args.seed, batch=args.batch, elites=_ELITES,
                  progress=None if args.quiet else progress)
    done()
    if "signals" in res.details:  # a searched perturbation: the witness's pieces and delay
        args.perturbation_flags = res.details["signals"]["flags"]
    elif perturbation is not None:  # the witness's signals: its random ones seeded seed + index
        j = int(res.details.get("signal_index", 0))
        args.perturbation_flags = perturbation._replace(**{
            k: s.with_seed(s.seed + j) for k in ("disturbance", "noise")
            if (s := getattr(perturbation, k)) is not None and s.kind == "random"}).flags()
    out = result_json(args, problem, reference, region, config.L_policy, res)
    if out["exceeds_threshold"] and args.objective == "max-xt-after-entry":
        out.update(_excess_resolution(problem, reference, config, region, res))
    if not args.json:
        print(format_result(out))
    print(json.dumps(out))
    return 0


def _excess_resolution(problem, reference, config, region, res) -> dict:
    """Whether the witness's excess over ``r1`` is resolved by the simulation (sweep check
    (b)'s rule, :func:`etverify.sweep.locators`): an excess only at located events and within
    twice ``event_tol`` times the rate of ``||xt||`` there is not (``r1 = r`` makes every exit
    from the r-ball read so)."""
    from etverify.sweep import locators

    locate_bound, _ = locators(problem, reference, config._replace(horizon=float(region.horizon)),
                               np.asarray([res.x0], np.float64),
                               np.asarray([res.phase], np.float64))
    found = locate_bound(0, float(problem.r1))
    unresolved = bool(found.get("within_locator_resolution", False))
    return {"exceeds_threshold": not unresolved,
            "within_locator_resolution": unresolved,
            "locator_resolution": found.get("locator_resolution")}


def result_json(args, problem, reference, region, policy: str, res) -> dict:
    """The JSON object of ``falsify --json`` (also read back by ``certify --witness``)."""
    det = res.details
    spec = spec_from_args(args)
    out = {
        "problem": problem.name, "reference": reference.name, "L_policy": policy,
        "trigger": spec.rule, "trigger_params": spec.params(),
        "objective": res.objective,
        "region": {"x0_lo": region.x0_lo.tolist(), "x0_hi": region.x0_hi.tolist(),
                   "phase_lo": region.phase_lo, "phase_hi": region.phase_hi,
                   "horizon": region.horizon},
        "min_inter_event": det.get("min_inter_event"),
        "x0": [float(v) for v in res.x0], "phase": float(res.phase),
        "event_index": det.get("event_index"), "t_event": det.get("t_event"),
        "replay": replay_command(args, reference.name, res.x0, res.phase, region.horizon,
                                 policy),
        "evaluations": res.evaluations, "seconds": round(res.seconds, 3),
        "value": res.value, "threshold": res.threshold,
        "exceeds_threshold": (None if res.threshold is None else bool(res.value > res.threshold)),
        "initial_value": res.initial_value, "initial_evaluations": res.initial_evaluations,
        "generations": res.generations, "restarts": res.restarts, "seed": args.seed,
        "budget": args.budget, "batch": args.batch,
    }
    out.update({k: det.get(k) for k in ("n_events", "xt_max_after_entry", "t_xt_max_after_entry",
                                        "decrease_margin_max", "t_decrease_margin_max",
                                        "flags")})
    if "signals" in det:  # the witness's signals (pieces: values, dwell) and delay
        out["signals"] = det["signals"]
        out["search_value"] = det.get("search_value")
    return out


def format_result(o: dict) -> str:
    reg = o["region"]
    box = " x ".join(f"[{a:g}, {b:g}]" for a, b in zip(reg["x0_lo"], reg["x0_hi"]))
    gap = "n/a" if o["min_inter_event"] is None else f"{o['min_inter_event']:.9g} s"
    t_ev = "n/a" if o["t_event"] is None else f"{o['t_event']:.9g} s"
    lines = [
        f"falsify {o['problem']}/{o['reference']} (L {o['L_policy']}, "
        + (f"trigger {o['trigger']}, " if o.get("trigger", "static") != "static" else "")
        + f"objective {o['objective']}): x(0) in {box}, phases [{reg['phase_lo']:g}, "
        f"{reg['phase_hi']:g}], horizon {reg['horizon']:g} s",
        f"  {o['evaluations']} trajectories in {o['seconds']:.1f} s ({o['initial_evaluations']} "
        f"sampled, {o['generations']} refinement generations)",
        f"  best: x0 = {o['x0']}, phase = {o['phase']!r}",
        f"  shortest inter-event time {gap} (event {o['event_index']} at t = {t_ev})",
    ]
    if o["objective"] != "min-gap":
        # the excess too, and whether the simulation resolves it (_excess_resolution)
        if o.get("within_locator_resolution"):
            verdict = (f"above the threshold {o['threshold']:.9g} by "
                       f"{o['value'] - o['threshold']:.3g}, within the event locator's "
                       f"resolution {o['locator_resolution']:.3g}: not resolved")
        elif o["exceeds_threshold"]:
            verdict = (f"EXCEEDS the threshold {o['threshold']:.9g} by "
                       f"{o['value'] - o['threshold']:.3g}")
        else:
            verdict = f"within the threshold {o['threshold']:.9g}"
        lines.append(f"  {o['objective']}: {o['value']:.9g} ({verdict}); best of the initial "
                     f"sample {o['initial_value']:.9g}")
    else:
        lines.append(f"  best of the initial sample {o['initial_value']:.9g} s")
    if o["flags"]:
        lines.append(f"  WARNING: the run stopped early ({', '.join(o['flags'])})")
    if o.get("signals"):
        sig = o["signals"]
        for name in ("disturbance", "noise"):
            if sig.get(name) and sig[name].get("kind") == "pieces":
                lines.append(f"  {name}: {len(sig[name]['values'])} pieces of "
                             f"{sig[name]['dwell']:.6g} s, max |value| "
                             f"{max(abs(v) for row in sig[name]['values'] for v in row):.6g}")
        lines.append(f"  delay: {sig['delay']:.6g} s")
    lines.append(f"  replay: {o['replay']}")
    return "\n".join(lines)
