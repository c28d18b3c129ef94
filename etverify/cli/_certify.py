"""``etverify certify``: a certified lower bound on the inter-event times over a region.

``etverify certify --problem spring --reference case1 [--x0-box=LO:HI] [--phases LO:HI]
[--horizon S] [--L adaptive|constant] [--budget S] [--sweep OUT] [--json]`` prints the bound,
the box that attains it, the boxes used and the time taken; with ``--sweep`` (a sweep output
folder over the same region, ``etverify sweep``) also the observed minimum inter-event time and
its ratio to the bound. The premises (the claimed ``L(R)`` over ``[r, R0_max]``, the decrease of
``V``) are checked and their verdicts printed; ``guarantee`` is ``"certified"`` (both VERIFIED),
``"conditional"`` (one UNKNOWN: the bound holds if it does) or ``"none"`` (one FALSIFIED: no
bound is given, ``T_certified`` is null). The last line of stdout is one JSON object
(``T_certified``, ``guarantee``, ``premises``, ``boxes``, ``observed_min`` and ``ratio`` when a
sweep is given, ...). Exit status: 0; 1 when a premise is FALSIFIED or a sweep shows an
inter-event time below the bound (a broken premise or a bug: it is named); 2 for bad input.
Method and soundness: docs/certify.md.

``--witness FILE`` or ``--falsify-budget S`` add the bracket ``[T_certified, witness]``
(etverify/cli/_bracket.py, docs/falsify.md).

``--trigger dynamic [--eta-rate L --theta TH]``: the static certificate is computed and reported
as the dynamic rule's bound (dynamic >= static by construction, docs/theory.md section 10),
with ``guarantee`` ``"conditional"`` on the events after a re-exit from the r-ball (where the
event-state argument stops; ``dynamic_basis``, ``dynamic_condition``). ``--trigger petc
--period H``: ``T_certified = H`` by construction (events on the grid ``k H``); with
``--sigma-check S`` (below ``sigma``) also ``period_certified``, a certified period for PETC
checking eqn:trig_con with ``S`` at the samples (docs/certify.md, "PETC: a certified
period"), and with ``--falsify-budget`` its bracket against the shortest period found to
break eqn:Vdot_neg; without ``--sigma-check`` no branch and bound and ``period_certified``
null ("not certified"). With ``--sweep`` the sweep's rule is the default, and an explicit
one must agree.
"""

from __future__ import annotations

import json
import math

import numpy as np

from etverify.certify import Region, certificate, period_bracket, sweep_fields
from etverify.errors import InputError
from etverify.loop import USES, inter_event_bound_model, trigger_spec
from etverify.sweep import (
    DEFAULT_PIECES,
    add_perturbation_arguments,
    initial_states,
    load_sweep,
    perturbation_from_args,
    sweep_region,
)
from etverify.verdicts import from_jsonable, jsonable

from . import _bracket
from ._common import (
    DEFAULT_BOX,
    DEFAULT_PHASES,
    add_problem_arguments,
    add_trigger_arguments,
    design_flags,
    engine_config_for,
    parse_range,
    positive_float,
    problem_from_args,
    progress_printer,
    replay_command,
    spec_from_args,
)


def register(subparsers):
    p = subparsers.add_parser(
        "certify", help="certified lower bound on every inter-event time over a region",
        description="A certified lower bound T on every inter-event time of every trajectory "
        "starting in a box of initial states x(0) and a range of reference phases (events "
        "in [0, horizon]): interval enclosures of the flow from boxes of possible event "
        "states, refined by branch and bound (docs/certify.md). Default region: the built-in "
        "sweeps' x(0) in [-5, 5]^n, phases in [0, 2 pi], horizon 10 s; with --sweep, the "
        "sweep's own region. With --trigger petc --sigma-check S: a certified PETC period "
        "(eqn:Vdot_neg kept between samples; --falsify-budget adds its bracket). Under "
        "--disturbance (additive, the problem's disturbance_matrix E, quadratic V), --noise "
        "(any signal within its bound, or its rate where it is continuous) and --delay (every "
        "delay up to it) the certificate is of the perturbed loop (certified_loop "
        "\"disturbed\" or \"perturbed\"; conditional on the perturbed premises, which are "
        "assumed; docs/certify.md); for a model with no positive inter-event bound (noise that "
        "jumps by enough to fire the trigger, no delay) it says that no bound exists, names "
        "the falsify command that shows it and exits 1 (docs/perturbation.md).")
    add_problem_arguments(p)
    # None = not given: with --sweep the sweep's problem and reference are the defaults.
    p.set_defaults(problem=None, reference=None)
    p.add_argument("--x0-box", default=None, metavar="LO:HI",
                   help="box of plant initial states, e.g. --x0-box=-5,-5:5,5 (write it with "
                   "'=' for a leading minus; default: [-5, 5]^n or the sweep's box)")
    p.add_argument("--phases", default=None, metavar="LO:HI",
                   help="range of reference phases in radians, e.g. 0:6.2832 (default 0:2pi "
                   "or the sweep's)")
    p.add_argument("--horizon", type=positive_float("horizon"), default=None,
                   help="events t_i in [0, horizon] are covered (default 10 s or the sweep's)")
    p.add_argument("--L", dest="L_policy", default=None, choices=("adaptive", "constant"),
                   help="L_i policy of the trigger (default adaptive, or the sweep's)")
    p.add_argument("--budget", type=positive_float("budget"), default=300.0,
                   help="wall-time budget in seconds of the branch and bound and of the "
                   "premise checks beside it (default 300); every box of the first cover is "
                   "evaluated once and a round in progress finishes, so a large cover (a "
                   "region of many states, n >= 5) can take longer")
    p.add_argument("--max-rounds", type=int, default=200,
                   help="at most this many rounds of splitting, an integer >= 1 (default "
                   "200); the run stops at the first of --max-rounds and --budget")
    p.add_argument("--rtol", type=positive_float("rtol"), default=0.04,
                   help="stop when the bound is within this fraction of the bound at box "
                   "centres (default 0.04)")
    p.add_argument("--sweep", default=None, metavar="OUT",
                   help="a sweep output folder over the same region: report the observed "
                   "minimum inter-event time and the ratio to the bound")
    add_trigger_arguments(p)
    _bracket.add_bracket_arguments(p)
    add_perturbation_arguments(p)
    p.add_argument("--json", action="store_true", help="print only the JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=run)


def _read_sweep(folder: str) -> tuple[dict, dict]:
    """The sweep's resolved config and its per-trajectory columns (``x0`` stacked)."""
    data = load_sweep(folder)
    cfg = data.summary.get("config")
    table = dict(data.trajectories)
    if not isinstance(cfg, dict) or "min_inter_event" not in table:
        raise InputError("sweep", "a sweep output folder written by etverify sweep", folder)
    table["x0"] = initial_states(table)
    return cfg, table


def run(args) -> int:
    sweep_cfg = table = None
    if args.sweep is not None:
        sweep_cfg, table = _read_sweep(args.sweep)
        # The sweep's design is the default; explicit flags must agree with it.
        for key in ("problem", "reference"):
            given = getattr(args, key)
            if given is not None and given != sweep_cfg.get(key):
                raise InputError(key, f"the sweep's {key} {sweep_cfg.get(key)!r}", given)
            setattr(args, key, sweep_cfg.get(key))
        for key in ("sigma", "r"):
            given, used = getattr(args, key), sweep_cfg.get(key)
            if given is not None and (used is None or float(given) != float(used)):
                raise InputError(key, f"the sweep's {key} ({used!r}; None = the problem's)",
                                 given)
            setattr(args, key, used)
        used_gain = sweep_cfg.get("gain")
        if args.gain is not None and (used_gain is None or [
                float(g) for g in str(args.gain).split(",")] != [float(g) for g in used_gain]):
            raise InputError("gain", f"the sweep's gain ({used_gain!r})", args.gain)
        if used_gain is not None:
            args.gain = ",".join(repr(float(g)) for g in used_gain)
        used_policy = sweep_cfg.get("L_policy", "adaptive")
        if args.L_policy is not None and args.L_policy != used_policy:
            raise InputError("L", f"the sweep's L policy {used_policy!r}", args.L_policy)
        args.L_policy = used_policy
        _sweep_trigger(args, sweep_cfg)
    if not args.max_rounds >= 1:
        raise InputError("max-rounds", "an integer >= 1", args.max_rounds)
    spec = spec_from_args(args)
    if spec.rule != "static" and args.witness is not None:
        raise InputError("witness", "only with --trigger static (a witness of the static "
                         "rule's shortest gap)", args.witness)
    if args.falsify_budget is not None and not (
            spec.rule == "static" or (spec.rule == "petc" and spec.sigma_check is not None)):
        raise InputError("falsify-budget", "only with --trigger static (the shortest gap) or "
                         "--trigger petc --sigma-check S (the period bracket)",
                         args.falsify_budget)
    args.problem = args.problem or "spring"
    problem, reference = problem_from_args(args)
    n = problem.n
    if sweep_cfg is not None:  # the sweep's region: the defaults, and checked below
        s_lo, s_hi, s_p_lo, s_p_hi, hz = sweep_region(sweep_cfg)
    else:
        s_lo, s_hi = np.full(n, DEFAULT_BOX[0]), np.full(n, DEFAULT_BOX[1])
        (s_p_lo, s_p_hi), hz = DEFAULT_PHASES, 10.0
    x_lo, x_hi = (s_lo, s_hi) if args.x0_box is None else parse_range(args.x0_box, "x0-box", n)
    (p_lo,), (p_hi,) = ((s_p_lo,), (s_p_hi,)) if args.phases is None else parse_range(
        args.phases, "phases", 1)
    horizon = hz if args.horizon is None else float(args.horizon)
    region = Region(np.asarray(x_lo, np.float64), np.asarray(x_hi, np.float64), float(p_lo),
                    float(p_hi), float(horizon)).validated(n)
    if sweep_cfg is not None and not (np.all(region.x0_lo <= s_lo) and np.all(s_hi <= region.x0_hi)
                                      and region.phase_lo <= s_p_lo and s_p_hi <= region.phase_hi
                                      and hz <= region.horizon):
        raise InputError("sweep", "a sweep whose x0 box, phases and horizon lie inside the "
                         "certified region", f"sweep x0 in {s_lo.tolist()}..{s_hi.tolist()}, "
                         f"phases [{s_p_lo}, {s_p_hi}], horizon {hz}")
    policy = args.L_policy or "adaptive"
    perturbation = perturbation_from_args(args, problem, region.horizon)
    if perturbation is not None and spec.rule != "static":
        raise InputError("perturbation", "only with --trigger static (the perturbed loop is "
                         "simulated for the static rule only)", spec.rule)
    enclosed = perturbation_note = None
    if perturbation is not None:
        model = _perturbation_model(args, problem, reference, region, perturbation)
        if not model["positive_bound"]:
            return _no_bound(args, problem, reference, region, policy, model, perturbation)
        enclosed, why = _enclosed_perturbation(problem, perturbation)
        if enclosed is None:
            perturbation_note = (
                "certifies only the unperturbed loop: the perturbation "
                f"({' '.join(perturbation.flags())}) is not enclosed, the bound below is the "
                f"nominal loop's (for this model a positive bound exists: {model['why']}; "
                f"{why})")
    if spec.rule == "petc":
        return _petc(args, spec, problem, reference, region, policy, table)
    witness = _bracket.witness_from_args(args, problem, reference, region, policy)
    progress, progress_done = progress_printer(args)

    out = certificate(problem, reference, region, trigger=spec, policy=policy,
                      budget_s=args.budget, rtol=args.rtol, progress=progress,
                      max_rounds=args.max_rounds, **(enclosed or {}))
    progress_done()
    if enclosed is not None:
        out["perturbation"] = perturbation.flags()
    T_search = out["T_search"]  # the search's bound, given or not (guarantee "none")
    status = 1 if out["guarantee"] == "none" else 0
    if table is not None:
        out.update(sweep_fields(args.sweep, table, T_search, out["T_certified"]))
        observed = out["observed_min"] if out["observed_min"] is not None else math.inf
        if observed < T_search:
            status = 1
    out.update(_bracket.bracket_fields(args, problem, reference, region, policy,
                                       T_search, witness, progress,
                                       perturbed=enclosed is not None))
    if out.get("sound_on_witness") is False:
        status = 1
    if perturbation_note is not None:
        out["certified_loop"] = "unperturbed"
        out["notes"] = [perturbation_note, *out.get("notes", [])]
    if not args.json:
        print(_report(out))
    print(json.dumps(jsonable(out)))
    return status


def _enclosed_perturbation(problem, perturbation) -> tuple[dict | None, str]:
    """``(certify's keyword arguments, "")`` for the perturbation certify encloses: an
    additive disturbance ``E w`` (quadratic Lyapunov data), measurement noise (its bound;
    its rate where it is continuous and known, else any signal within the bound), a delay
    (every delay in ``[0, Delta]``), alone or together; ``(None, why not)`` otherwise (the
    nominal certificate)."""
    from etverify.certify import NoiseBound

    kw = {}
    dist, noise = perturbation.disturbance, perturbation.noise
    if dist is not None and dist.active:
        if problem.disturbed_plant is not None:
            return None, ("certify encloses an additive disturbance E w only, not a "
                          "disturbed_plant(x, u, w)")
        if problem.lyapunov.P is None:
            return None, ("certify encloses an additive disturbance for quadratic Lyapunov "
                          "data V = xt^T P xt only (lyapunov.P)")
        kw["disturbance"] = np.asarray(dist.bound(), np.float64)
    if noise is not None and noise.active:
        rate = noise.rate_bound()
        kw["noise"] = NoiseBound(np.asarray(noise.bound(), np.float64),
                                 math.inf if not math.isfinite(rate) else rate)
    if perturbation.delay > 0:
        kw["delay"] = float(perturbation.delay)
    return (kw or None), ""


def _perturbation_model(args, problem, reference, region, perturbation) -> dict:
    """:func:`etverify.loop.inter_event_bound_model` over the region's event states
    (``||xt(t_0)||`` up to the largest over the box and the reference's phases, sampled)."""
    corners = np.array(np.meshgrid(*zip(region.x0_lo, region.x0_hi))).reshape(problem.n, -1).T
    phases = np.linspace(region.phase_lo, region.phase_hi, 65)
    xd = np.asarray([np.asarray(reference.initial(p)[0], np.float64) for p in phases])
    R_max = float(np.max(np.linalg.norm(corners[:, None, :] - xd[None, :, :], axis=2)))
    return inter_event_bound_model(problem, perturbation, max(R_max, float(problem.r)))


def _no_bound(args, problem, reference, region, policy: str, model: dict,
              perturbation) -> int:
    """A perturbation model with no positive inter-event bound: one plain message, the
    ``falsify`` command that finds the short gaps, exit status 1 (no certificate)."""
    noise = perturbation.noise
    parts = ["etverify", "falsify", "--problem", args.problem, "--reference", reference.name,
             *design_flags(args)]
    parts += ["--x0-box=" + ",".join(repr(float(v)) for v in region.x0_lo) + ":"
              + ",".join(repr(float(v)) for v in region.x0_hi),
              f"--phases={region.phase_lo!r}:{region.phase_hi!r}",
              "--horizon", repr(float(region.horizon)), "--L", policy,
              "--noise", "random:" + ",".join(repr(float(b)) for b in noise.bound())
              + f":{noise.dwell!r}",
              "--pieces", str(DEFAULT_PIECES)]
    if args.disturbance is not None:
        parts += ["--disturbance", args.disturbance]
    import shlex

    command = " ".join(shlex.quote(p) for p in parts)
    message = (f"certify: NO POSITIVE INTER-EVENT BOUND EXISTS for this perturbation model "
               f"({model['why']}; docs/perturbation.md); no certificate is given. The "
               f"falsifying search that finds the short gaps: {command}")
    out = {"problem": problem.name, "reference": reference.name, "L_policy": policy,
           "T_certified": None, "guarantee": "none", "positive_bound": False,
           "perturbation_model": model, "falsify_command": command, "message": message}
    if not args.json:
        print(message)
    print(json.dumps(jsonable(out)))
    return 1


def _sweep_trigger(args, sweep_cfg: dict) -> None:
    """The sweep's triggering rule is the default; an explicit ``--trigger`` must agree."""
    used = trigger_spec(sweep_cfg.get("trigger", "static"), sweep_cfg.get("eta_rate"),
                        sweep_cfg.get("theta"), sweep_cfg.get("trigger_period"),
                        sweep_cfg.get("trigger_sigma_check"),
                        rules_using=(sweep_cfg.get("trigger", "static"),
                                     *(sweep_cfg.get("compare_triggers") or ())))
    given = spec_from_args(args) if args.trigger is not None else None
    if given is not None and given.rule != used.rule:
        raise InputError("trigger", f"the sweep's rule {used.rule!r}", given.rule)
    if given is None:
        args.trigger = used.rule
    # the argparse dests of --eta-rate, --theta, --period, --sigma-check are the names
    for name in USES[used.rule]:
        value, mine = getattr(used, name), getattr(args, name)
        if mine is not None and (value is None or float(mine) != float(value)):
            raise InputError(name.replace("_", "-"), f"the sweep's {name} {value!r}", mine)
        setattr(args, name, value)


def _petc(args, spec, problem, reference, region, policy: str, table) -> int:
    """PETC: ``T_certified = h`` by construction; with ``--sigma-check`` below ``sigma`` the
    period itself is certified (:func:`etverify.certify.petc_period`), and
    ``--falsify-budget`` adds the bracket against the shortest period found to break
    eqn:Vdot_neg (:func:`etverify.falsify.falsify_period`)."""
    from etverify.engine import EngineConfig

    h = spec.period
    progress, progress_done = progress_printer(args)
    out = certificate(problem, reference, region, trigger=spec, policy=policy,
                      budget_s=args.budget, rtol=args.rtol, progress=progress,
                      max_rounds=args.max_rounds)
    progress_done()
    status = 0
    if spec.sigma_check is not None:
        out.update(_period_bracket(args, spec, problem, reference, region, policy, out))
        if out["period_guarantee"] == "none":
            status = 1
    if table is not None:
        # the grid's instants are k h in floating point: gaps may fall short of h by rounding
        out.update(sweep_fields(args.sweep, table, h, h, tol=4 * EngineConfig().event_tol))
        if not out["sound_on_sweep"]:
            status = 1
    if not args.json:
        print(_petc_report(out, spec, policy))
    print(json.dumps(jsonable(out)))
    return status


def _period_bracket(args, spec, problem, reference, region, policy: str, cert) -> dict:
    """With ``--falsify-budget``, the bracket of the certified PETC period ``cert``'s
    ``period_certified`` against the shortest period found to break eqn:Vdot_neg."""
    from etverify.falsify import falsify_period

    out: dict = {}
    period = cert["period_certified"]
    if args.falsify_budget is None or not period:
        return out
    config = spec.engine(engine_config_for(region.horizon, policy))
    progress, progress_done = progress_printer(args)
    found = falsify_period(problem, reference, region, config, period, args.falsify_budget,
                           progress=progress)
    progress_done()
    out.update(period_bracket(found, period))
    if "period_witness" in out:
        w = out["period_witness"]
        flags = spec._replace(period=found.period_falsified).flags()
        w["replay"] = " ".join([replay_command(args, reference.name, w["x0"], w["phase"],
                                               region.horizon, policy)] + flags)
    return out


def _petc_report(out: dict, spec, policy: str) -> str:
    lines = [f"certify {out['problem']}/{out['reference']} (L {policy}), trigger "
             f"{spec.label()}",
             f"  T_certified = h = {spec.period:g} s (by construction: {out['T_basis']})"]
    if out["period_certified"] is None and "period_guarantee" not in out:
        lines.append(f"  certified period: {out['period_note']}")
    elif "period_guarantee" in out:
        per = out["period_certified"]
        lines.append(f"  certified period: {'none' if per is None else f'{per:.6g} s'} "
                     f"(guarantee {out['period_guarantee']}; {out['boxes']} boxes, "
                     f"{out['rounds']} rounds, {out['seconds']:.1f} s, converged "
                     f"{out['converged']})")
        if "period_note" in out:
            lines.append(f"    {out['period_note']}")
        lines.append(f"    covers: {out['period_covers']}")
        for note in out["period_condition"]:
            lines.append(f"    {note}")
        for p in out["premises"]:
            lines.append(f"    premise {p['verdict']}: {p['name']}{_premise_detail(p)}")
        if per is not None:
            ok = "within" if out["period_within_certified"] else "ABOVE"
            lines.append(f"    the given period h = {spec.period:g} s is {ok} it")
        if "period_bracket" in out:
            f = out["period_falsified"]
            if f is None:
                lines.append(f"  falsifying search: no violation up to "
                             f"{out['period_passed']:.6g} s (tried {len(out['period_trials'])} "
                             "periods)")
            else:
                w = out["period_witness"]
                lines.append(f"  bracket [certified, falsified] = [{per:.6g}, {f:.6g}] s, "
                             f"ratio {out['period_bracket_ratio']:.3g} (at h = {f:.6g} s "
                             f"eqn:Vdot_neg fails by {w['decrease_margin']:.3g} at x0 = "
                             f"{w['x0']}, phase = {w['phase']!r})")
                lines.append(f"    replay: {w['replay']}")
    if "observed_min" in out:
        lines.append(_sweep_line(out, ratio=False))
    return "\n".join(lines)


def _sweep_line(o: dict, ratio: bool) -> str:
    """The sweep's observed minimum gap (``_sweep_fields``), and with ``ratio`` its ratio to
    the certified bound."""
    obs = "n/a" if o["observed_min"] is None else f"{o['observed_min']:.6g} s"
    line = (f"  sweep {o['sweep']}: observed minimum inter-event time {obs} over "
            f"{o['sweep_trajectories']} trajectories")
    if ratio:
        line += "; observed / certified = " + ("n/a" if o["ratio"] is None
                                               else f"{o['ratio']:.3g}")
    return line


def _report(o: dict) -> str:
    reg = o["region"]
    box = " x ".join(f"[{a:g}, {b:g}]" for a, b in zip(reg["x0_lo"], reg["x0_hi"]))
    b = o["box"]
    xt = " x ".join(f"[{a:.4g}, {c:.4g}]" for a, c in zip(b["xt_lo"], b["xt_hi"]))
    lines = [
        f"certify {o['problem']}/{o['reference']} (L {o['L_policy']}): x(0) in {box}, "
        f"phases [{reg['phase_lo']:g}, {reg['phase_hi']:g}], events in [0, {reg['horizon']:g}] s",
        f"  event states: V(xt) <= {o['V_bar']:.6g}, ||xt(t_0)|| <= {o['R0_max']:.6g}",
        *_disturbance_lines(o),
        _bound_line(o, xt, b),
        *_dynamic_lines(o),
        f"  bound at box centres {o['T_centres']:.6g} s; {_stop_reason(o)} after "
        f"{o['rounds']} rounds, {o['boxes']} boxes, {o['seconds']:.1f} s",
        f"  covers: {o['covers']}",
    ]
    if (o.get("budget") and o["seconds"] > 1.1 * o["budget"] and o["rounds"] == 0
            and not o["converged"]):
        lines.append(f"  (past the budget of {o['budget']:g} s: compiling the kernels and "
                     f"evaluating each of the first cover's {o['boxes']} boxes once come "
                     "first, since the bound needs all of them)")
    for p in o["premises"]:
        lines.append(f"  premise {p['verdict']}: {p['name']}{_premise_detail(p)}")
    if "observed_min" in o:
        lines.append(_sweep_line(o, ratio=True))
        if not o["sound_on_sweep"] and "counterexample" in o:
            ce = o["counterexample"]
            lines.append(f"  FALSIFIED: trajectory {ce['trajectory']} (x0 = {ce['x0']}, phase = "
                         f"{ce['phase']!r}) has a gap of {ce['gap']:.6g} s at event "
                         f"{ce['event_index']}, below the bound: a premise fails or a bug")
    lines += _bracket.bracket_lines(o)
    for note in o["notes"]:
        lines.append(f"  note: {note}")
    return "\n".join(lines)


def _disturbance_lines(o: dict) -> list[str]:
    if o.get("certified_loop") not in ("disturbed", "perturbed"):
        return []
    lines = [f"  certified loop: {o['certified_loop']} ({' '.join(o.get('perturbation', []))})"]
    if "disturbance" in o:
        d = o["disturbance"]
        lines.append(f"    x' = f(x, u) + E w with |w| <= {d['w_max']}: c_E = {d['c_E']:.6g}, "
                     f"R_w = {d['R_w']:.6g}, V_bar_w = {d['V_bar_w']:.6g}; ultimate bound "
                     f"||xt|| <= {d['ultimate_bound']:.6g} once ||xt|| <= R_w")
    pb = o.get("perturbation_bounds")
    if pb is not None and "noise_max" in pb:
        rate = "any signal" if pb["noise_rate"] is None else f"rate <= {pb['noise_rate']:g}"
        lines.append(f"    measured xt + n with |n| <= {pb['noise_max']} ({rate}): K = "
                     f"{pb['K']:.6g}, R_n = {pb['R_n']:.6g}, V_bar = {pb['V_bar']:.6g}; "
                     f"ultimate bound ||xt|| <= {pb['ultimate_bound']:.6g} once ||xt|| <= R_n")
    if pb is not None and pb["delay_max"] > 0:
        lines.append(f"    update delayed by up to {pb['delay_max']:g} s")
    return lines


def _dynamic_lines(o: dict) -> list[str]:
    if "dynamic_basis" not in o:
        return []
    return [f"  trigger {o['trigger']['label']}: certified dynamic bound >= certified static "
            f"bound ({o['T_certified_static']:.6g} s, {o['guarantee_static']}) holds by "
            f"construction; guarantee {o['guarantee']}",
            f"    why: {o['dynamic_basis']}",
            f"    condition: {o['dynamic_condition']}"]


def _bound_line(o: dict, xt: str, b: dict) -> str:
    where = (f"(attained on xt in {xt}, reference time [{b['reference_time_lo']:.4g}, "
             f"{b['reference_time_hi']:.4g}])")
    if o["guarantee"] == "none":
        return (f"  NO GUARANTEE: a premise is FALSIFIED (below); the search's bound "
                f"{o['T_search']:.6g} s {where} rests on it and is not a certificate")
    if "dynamic_basis" in o:
        label = ("T_certified (dynamic rule; CONDITIONAL on the condition below"
                 + (" and the UNKNOWN premise" if o["guarantee_static"] != "certified" else "")
                 + ")")
    elif o["guarantee"] == "certified":
        label = "T_certified"
    else:
        label = "T_certified (CONDITIONAL on the UNKNOWN premise below)"
    return f"  {label} = {o['T_certified']:.6g} s   {where}"


def _stop_reason(o: dict) -> str:
    """What ended the branch and bound, and what would let it go on."""
    why = o.get("stopped_by", "converged" if o["converged"] else "budget")
    return {"converged": "converged",
            "budget": f"stopped by the budget of {o.get('budget', 0):g} s (--budget raises it)",
            "round cap": f"stopped by the round cap of {o.get('max_rounds', 0)} rounds "
                         "(--max-rounds raises it)",
            "premise FALSIFIED": "stopped at once: a premise is FALSIFIED",
            "no boxes": "stopped: no box left"}.get(why, why)


def _premise_detail(p: dict) -> str:
    ev = from_jsonable(p["evidence"])  # "-inf": no sampled point in the set
    if ev.get("skipped"):
        return f"; SKIPPED, {ev['skipped']}"
    if ev.get("assumed"):
        return f"; ASSUMED, {ev['assumed']}"
    stopped = f"; stopped: {ev['stopped']}" if ev.get("stopped") else ""
    if "sup_certified" in ev:
        return (f"; sup in [{ev['sup_sampled']:.4g}, {ev['sup_certified']:.4g}] "
                f"({ev.get('boxes', 0)} boxes){stopped}")
    if ev.get("uncovered_cells"):
        return f"; not proved on R in {ev['uncovered_cells']}{stopped}"
    if "counterexample" in ev:
        return f"; counterexample {ev['counterexample']}"
    return ""
