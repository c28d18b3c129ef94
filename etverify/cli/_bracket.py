"""The bracket of ``etverify certify``: ``[T_certified, witness]``, the certified lower bound on
every inter-event time over a region next to the shortest inter-event time of one trajectory
of that region (a witness, from ``etverify falsify``). The true minimum lies in between.

``--witness FILE`` reads the JSON of ``falsify --json`` (the last JSON line of the file);
``--falsify-budget SECONDS`` runs the search on the certified region itself. Either way the
witness is replayed through the engine over the certified region's horizon, and its shortest
gap there is what the bracket uses (the file's figure is only compared with it). For a
certificate of the perturbed loop the search runs over the perturbation's signals too
(``random:B`` bounds: 8 pieces of each signal, the delay in ``[0, D]``), and a witness file's
signals (``signals.flags``) are replayed with it.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from etverify.errors import InputError

from ._common import engine_config_for, positive_float, replay_command

REPLAY_TOL = 1e-8  # s: a witness file's gap and its replay must agree this well


def add_bracket_arguments(parser):
    parser.add_argument("--witness", default=None, metavar="FILE",
                        help="the JSON of `etverify falsify --json` over the same design and "
                        "region: report the bracket [T_certified, witness] and its ratio")
    parser.add_argument("--falsify-budget", type=positive_float("falsify-budget"), default=None,
                        metavar="SECONDS", help="run `etverify falsify` on the certified "
                        "region for this long and report the bracket (with --trigger petc "
                        "--sigma-check: search for the shortest period that breaks "
                        "eqn:Vdot_neg)")


def read_witness(path: str) -> dict:
    """The last JSON object of a ``falsify --json`` output file."""
    try:
        lines = Path(path).read_text().splitlines()
    except OSError as exc:
        raise InputError("witness", "a readable file written by etverify falsify --json",
                         f"{path}: {exc.strerror}") from None
    for line in reversed(lines):
        try:
            obj = json.loads(line)
        except ValueError:
            continue
        if isinstance(obj, dict):
            return obj
    raise InputError("witness", "a file whose last JSON line is etverify falsify's output",
                     path)


def _check_witness(w: dict, problem, reference, region, policy: str, path: str):
    """The witness's trajectory as ``(x0, phase)``, once it is known to come from this design
    and lie in the region."""
    n = problem.n
    try:
        x0 = np.asarray(w["x0"], np.float64).reshape(-1)
        phase = float(w["phase"])
    except (KeyError, TypeError, ValueError):
        raise InputError("witness", "a JSON object with x0 and phase (etverify falsify --json)",
                         path) from None
    for key, used in (("problem", problem.name), ("reference", reference.name),
                      ("L_policy", policy), ("objective", "min-gap"), ("trigger", "static")):
        if key in w and w[key] != used:
            raise InputError("witness", f"a witness with {key} {used!r}",
                             f"{path}: {key} {w[key]!r}")
    if x0.shape != (n,) or not (np.all(np.isfinite(x0)) and math.isfinite(phase)):
        raise InputError("witness", f"x0 with {n} finite numbers and a finite phase", path)
    if not (np.all(region.x0_lo <= x0) and np.all(x0 <= region.x0_hi)
            and region.phase_lo <= phase <= region.phase_hi):
        raise InputError("witness", "a trajectory inside the certified region",
                         f"{path}: x0 {x0.tolist()}, phase {phase!r}")
    return x0, phase


def witness_from_args(args, problem, reference, region, policy: str) -> dict | None:
    """``--witness``'s trajectory, read and checked before the certificate is computed (so
    that bad input stops at once); None without ``--witness``."""
    if args.witness is not None and args.falsify_budget is not None:
        raise InputError("witness", "one of --witness and --falsify-budget, not both")
    if args.witness is None:
        return None
    w = read_witness(args.witness)
    x0, phase = _check_witness(w, problem, reference, region, policy, args.witness)
    signals = w.get("signals")
    flags = signals.get("flags") if isinstance(signals, dict) else None
    return {"x0": x0, "phase": phase, "claimed": w.get("min_inter_event"),
            "source": args.witness, "flags": list(flags or [])}


def _flag_perturbation(args, problem, horizon: float, flags: list[str]):
    """The perturbation that a witness's ``--disturbance/--noise/--delay`` flags name."""
    from etverify.sweep import perturbation_of

    given = dict(f.split(" ", 1) for f in flags)
    return perturbation_of(problem, given.get("--disturbance"), given.get("--noise"),
                           given.get("--delay"), horizon=horizon, problem_spec=args.problem)


def bracket_fields(args, problem, reference, region, policy: str, T_certified: float,
                   witness: dict | None, progress=None, perturbed: bool = False) -> dict:
    """The JSON fields of the bracket (none when neither option is given); ``witness`` from
    :func:`witness_from_args`; ``perturbed``: the certificate is of the perturbed loop
    (``args``' perturbation flags), so the witness is searched and replayed under it."""
    from etverify.engine import simulate

    if witness is None and args.falsify_budget is None:
        return {}
    config = engine_config_for(region.horizon, policy)
    claimed, flags = None, []
    if witness is not None:
        x0, phase = witness["x0"], witness["phase"]
        claimed, source = witness["claimed"], witness["source"]
        flags = witness.get("flags", []) if perturbed else []
    else:
        from etverify.falsify import falsify

        search = config
        if perturbed:
            from etverify.sweep import DEFAULT_PIECES, search_space_of

            space = search_space_of(problem, args.disturbance, args.noise, args.delay,
                                    horizon=region.horizon, pieces=DEFAULT_PIECES,
                                    problem_spec=args.problem)
            search = config._replace(perturbation=space).validated()
        res = falsify(problem, reference, region, search, budget_s=args.falsify_budget,
                      seed=0, progress=progress)
        x0, phase, source = res.x0, res.phase, f"falsify --budget {args.falsify_budget:g}"
        if perturbed:
            flags = list(res.details.get("signals", {}).get("flags", []))
    if flags:
        pert = _flag_perturbation(args, problem, region.horizon, flags)
        config = config._replace(perturbation=pert).validated()
        args.perturbation_flags = flags  # the replay command carries the witness's signals
    one = simulate(problem, reference, x0[None, :], np.array([phase]), config)
    gap = float(one.min_inter_event[0])
    k = int(one.min_inter_event_index[0])
    if not math.isfinite(gap):
        raise InputError("witness", "a trajectory with two or more events in the horizon",
                         source)
    out = {
        "witness_min_inter_event": gap,
        "witness": {"x0": x0.tolist(), "phase": float(phase), "event_index": k,
                    "t_event": float(one.event_times[0, k]), "source": source,
                    "replay": replay_command(args, reference.name, x0, phase,
                                             region.horizon, policy),
                    # the perturbed loop's witness: searched (or read) and replayed under
                    # the perturbation, its signals (none: the zero signals and delay 0)
                    **({"perturbed": True, "signals": flags} if perturbed else {})},
        "bracket": [T_certified, gap],
        "bracket_ratio": gap / T_certified if T_certified > 0 else None,
        "sound_on_witness": bool(gap >= T_certified),
    }
    if claimed is not None and not (isinstance(claimed, (int, float))
                                    and abs(claimed - gap) <= REPLAY_TOL):
        out["witness"]["claimed_min_inter_event"] = claimed
    return out


def bracket_lines(o: dict) -> list[str]:
    """The bracket's lines of certify's report."""
    if "bracket" not in o:
        return []
    w = o["witness"]
    ratio = "n/a" if o["bracket_ratio"] is None else f"{o['bracket_ratio']:.3g}"
    lines = [f"  bracket [T_certified, witness] = [{o['bracket'][0]:.6g}, {o['bracket'][1]:.6g}] "
             f"s, witness / certified = {ratio} (witness x0 = {w['x0']}, phase = "
             f"{w['phase']!r}, event {w['event_index']} at t = {w['t_event']:.6g} s; "
             f"{w['source']})"]
    if "claimed_min_inter_event" in w:
        lines.append(f"  note: the witness file claims {w['claimed_min_inter_event']!r} s; its "
                     f"replay gives {o['witness_min_inter_event']!r} s (the replay is used)")
    if o.get("observed_min") is not None and o["observed_min"] < o["witness_min_inter_event"]:
        lines.append(f"  note: the sweep's observed minimum {o['observed_min']:.6g} s is below "
                     "the witness: the search missed it")
    if not o["sound_on_witness"]:
        lines.append("  FALSIFIED: the witness has an inter-event time below the certified "
                     "bound: a premise fails or a bug")
    return lines
