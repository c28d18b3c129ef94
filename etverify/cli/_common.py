"""The pieces every command shares: the problem and region options, the triggering rule's
flags, the engine options of a replay, the replay command, the simulated check and output
options of the region commands, and the progress display."""

from __future__ import annotations

import argparse
import math
import shlex
import sys
import time
from collections.abc import Callable

import numpy as np

from etverify.errors import InputError
from etverify.loop import RULES, TriggerSpec, trigger_spec

DEFAULT_BOX = (-5.0, 5.0)  # the built-in sweep region, experiments/case1.toml and case2.toml
DEFAULT_PHASES = (0.0, 2 * math.pi)


def positive_float(name: str):
    """An argparse type for a finite number > 0 that names the option when it is not."""

    def parse(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{name}: expected a number > 0 (got {text!r})") from None
        if not (value > 0 and value < float("inf")):
            raise argparse.ArgumentTypeError(f"{name}: expected a finite number > 0 (got {text!r})")
        return value

    return parse

def add_problem_arguments(parser: argparse.ArgumentParser, reference_default: str | None = None):
    """``--problem``, ``--reference`` and the design overrides shared by the subcommands.

    ``--reference`` defaults to None: :func:`problem_from_args` then takes the problem's first
    reference (every command the same)."""
    parser.add_argument("--problem", default="spring",
                        help="built-in problem name (spring, pendulum, flexible_joint) or "
                        "path/to/file.py:NAME (default: spring)")
    parser.add_argument("--reference", default=reference_default,
                        help="reference of the problem (spring: case1, case2; default: the "
                        "problem's first)")
    parser.add_argument("--sigma", type=float, default=None,
                        help="trigger parameter sigma in (0, 1) (default: the problem's)")
    parser.add_argument("--r", type=float, default=None,
                        help="trigger radius r > 0 (default: the problem's)")
    parser.add_argument("--gain", default=None,
                        help="controller gain K as comma-separated numbers (built-in problems "
                        "and factories; A + B K must be Hurwitz)")


def problem_from_args(args):
    """The problem and reference named by :func:`add_problem_arguments`' options (the
    problem's first reference when ``--reference`` is not given)."""
    from etverify.problem import load_problem, parse_vector

    gain = None
    if args.gain is not None:
        gain = [float(v) for v in parse_vector(args.gain, len(args.gain.split(",")), "gain")]
    problem = load_problem(args.problem, gain=gain, sigma=args.sigma, r=args.r)
    name = getattr(args, "reference", None)
    if name is None:
        name = next(iter(problem.references))
    return problem, problem.reference(name)


def add_region_arguments(parser: argparse.ArgumentParser, *, example: str, horizon_help: str):
    """``--x0-box``, ``--phases``, ``--horizon`` (default 10 s) and ``--L``: a region of initial
    states and reference phases and the L policy, as falsify and timing-map read them."""
    parser.add_argument("--x0-box", default=None, metavar="LO:HI",
                        help=f"box of plant initial states, e.g. --x0-box={example} (write it "
                        "with '=' for a leading minus; default [-5, 5]^n)")
    parser.add_argument("--phases", default=None, metavar="LO:HI",
                        help="range of reference phases in radians (default 0:2pi)")
    parser.add_argument("--horizon", type=positive_float("horizon"), default=10.0,
                        help=horizon_help)
    parser.add_argument("--L", dest="L_policy", default="adaptive",
                        choices=("adaptive", "constant"),
                        help="L_i policy of the trigger (default adaptive)")


def parse_range(text: str, field: str, length: int) -> tuple[np.ndarray, np.ndarray]:
    """``"a,b:c,d"`` -> ``([a, b], [c, d])``."""
    from etverify.problem import parse_vector

    parts = str(text).split(":")
    if len(parts) != 2:
        raise InputError(field, f"LO:HI with {length} comma-separated numbers on each side",
                         text)
    lo, hi = (parse_vector(s, length, field) for s in parts)
    if np.any(lo > hi):
        raise InputError(field, "lo <= hi in every coordinate", text)
    return lo, hi


def region_from_args(args, n: int, horizon: float):
    """The :class:`~etverify.certify.Region` of ``--x0-box`` and ``--phases`` (defaults:
    ``[-5, 5]^n`` and ``[0, 2 pi]``) over ``horizon``."""
    from etverify.certify import Region

    lo, hi = np.full(n, DEFAULT_BOX[0]), np.full(n, DEFAULT_BOX[1])
    if args.x0_box is not None:
        lo, hi = parse_range(args.x0_box, "x0-box", n)
    p_lo, p_hi = DEFAULT_PHASES
    if args.phases is not None:
        (p_lo,), (p_hi,) = parse_range(args.phases, "phases", 1)
    return Region(np.asarray(lo, np.float64), np.asarray(hi, np.float64), float(p_lo),
                  float(p_hi), float(horizon)).validated(n)


def trajectory_count(name: str):
    """The argparse type of ``--NAME K``: a number of trajectories in [0, 65536]."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = -1
        if not 0 <= value <= 65536:
            raise argparse.ArgumentTypeError(
                f"{name}: expected an integer in [0, 65536] (got {text!r})")
        return value

    return parse


simulate_count = trajectory_count("simulate")  # ``--simulate K``


def seed_count(text: str) -> int:
    """``--seed S``: an integer >= 0 (numpy's generators take no negative seed)."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"seed: expected an integer >= 0 (got {text!r})")
    return value


def write_json_and_figure(out_dir, stem: str, doc: dict, png: bytes) -> list[str]:
    """``DIR/STEM.json`` (``doc``) and ``DIR/STEM.png``, each written atomically: their paths."""
    from etverify.fileio import atomic_write_bytes, atomic_write_json
    from etverify.verdicts import jsonable

    out_dir.mkdir(parents=True, exist_ok=True)
    return [str(atomic_write_json(out_dir / f"{stem}.json", jsonable(doc))),
            str(atomic_write_bytes(out_dir / f"{stem}.png", png))]


def add_check_and_output_arguments(parser: argparse.ArgumentParser, *, simulated: int,
                                   checked: str, files: str) -> None:
    """``--simulate K --seed S --out DIR --json --quiet`` of a command that computes a set over a
    region, checks it against ``K`` simulated trajectories and writes ``files`` into ``DIR``."""
    parser.add_argument("--simulate", type=simulate_count, default=simulated, metavar="K",
                        help=f"trajectories simulated for the figure and checked against "
                        f"{checked} (default {simulated}; 0: none)")
    parser.add_argument("--seed", type=seed_count, default=0,
                        help="seed of the simulated initial states")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help=f"output folder ({files})")
    parser.add_argument("--json", action="store_true", help="print only the JSON object")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


def add_trigger_arguments(parser, compare: bool = False) -> None:
    """``--trigger``, ``--eta-rate``, ``--theta``, ``--period`` (defaults None: not given),
    and with ``compare`` also ``--compare-triggers``."""
    parser.add_argument("--trigger", default=None, choices=RULES,
                        help="triggering rule (docs/theory.md section 10): static "
                        "(eqn:trig_con, default), dynamic (internal eta: eta' = -LAMBDA eta "
                        "+ g, an event when eta + THETA g <= 0) or petc (eqn:trig_con checked "
                        "only at t = k H)")
    parser.add_argument("--eta-rate", type=float, default=None, metavar="LAMBDA",
                        help="dynamic rule: decay rate lambda > 0 of eta (default 1)")
    parser.add_argument("--theta", type=float, default=None, metavar="THETA",
                        help="dynamic rule: weight theta > 0 of g in the condition (default 1)")
    parser.add_argument("--period", type=float, default=None, metavar="H",
                        help="petc: sampling period h > 0 in seconds (default 1e-3)")
    parser.add_argument("--sigma-check", type=float, default=None, metavar="SIGMA",
                        help="petc: check eqn:trig_con at the samples with this sigma in "
                        "(0, 1) (default: the problem's sigma); certify --trigger petc "
                        "certifies the period for a sigma_check below the problem's sigma")
    if compare:
        parser.add_argument("--compare-triggers", default=None, metavar="RULES",
                            help="comma-separated rules (static,dynamic,petc) to run on the "
                            "same initial states and phases besides the checked one, compared "
                            "in report.md and figures/ (overrides trigger.compare)")


def spec_from_args(args) -> TriggerSpec:
    """The :class:`TriggerSpec` of the flags of :func:`add_trigger_arguments`."""
    return trigger_spec(getattr(args, "trigger", None), getattr(args, "eta_rate", None),
                        getattr(args, "theta", None), getattr(args, "period", None),
                        getattr(args, "sigma_check", None))


def engine_config_for(horizon: float, policy: str = "adaptive", *, max_events=None,
                      step=None, trigger: TriggerSpec | None = None):
    """The :class:`~etverify.engine.EngineConfig` of a run of ``horizon`` seconds with the
    ``L`` policy (``certified``: adaptive, the table replacing ``L(R)``), the event buffer
    (None: 4096, or 6000 per simulated second for constant ``L``), the step and the rule."""
    from etverify.engine import EngineConfig, constant_L_event_buffer

    if policy == "certified":  # the table replaces L(R); the engine adapts L_i as usual
        policy = "adaptive"
    if max_events is None:
        max_events = 4096 if policy == "adaptive" else max(4096, constant_L_event_buffer(horizon))
    if max_events < 1:
        raise InputError("max-events", "an integer >= 1", max_events)
    config = EngineConfig(horizon=float(horizon), L_policy=policy, max_events=int(max_events))
    if step is not None:
        config = config._replace(step=float(step))
    return (trigger or TriggerSpec()).engine(config).validated()


def engine_config(args, horizon: float):
    """:func:`engine_config_for` of the options ``--L``, ``--constant-L``, ``--max-events``,
    ``--step`` and the triggering rule's flags (a parameter of another rule is an error: it
    would be silently ignored)."""
    policy = args.L_policy or ("constant" if getattr(args, "constant_L", False) else "adaptive")
    if getattr(args, "constant_L", False) and args.L_policy not in (None, "constant"):
        raise InputError("L", "one policy: --constant-L contradicts --L " + args.L_policy)
    return engine_config_for(horizon, policy, max_events=args.max_events, step=args.step,
                             trigger=spec_from_args(args))


def design_flags(args) -> list[str]:
    """The design options given (``--sigma``, ``--r``, ``--gain``), as command-line words."""
    parts = []
    for flag, value in (("--sigma", args.sigma), ("--r", args.r), ("--gain", args.gain)):
        if value is not None:
            parts += [flag, str(value)]
    return parts


def replay_command(args, reference_name: str, x0, phase: float, horizon: float,
                   policy: str, trigger: TriggerSpec | None = None) -> str:
    """The ``etverify simulate`` command that replays one trajectory (floats written with
    ``repr``, so the replay starts from the same bits); ``trigger``: the rule (default: the
    flags')."""
    parts = ["etverify", "simulate", "--problem", args.problem, "--reference", reference_name,
             *design_flags(args)]
    for flag in (trigger or spec_from_args(args)).flags():  # the rule, if not the static one
        parts += flag.split(" ", 1)
    for flag in (getattr(args, "perturbation_flags", None) or []):  # the same signals
        parts += flag.split(" ", 1)
    parts += ["--x0=" + ",".join(repr(float(v)) for v in x0), "--phase", repr(float(phase)),
              "--horizon", repr(float(horizon)), "--L", policy, "--json"]
    return " ".join(shlex.quote(p) for p in parts)


def progress_printer(args, *, quiet_with_json: bool = True, lines_every_s: float | None = None
                     ) -> tuple[Callable[[str], None], Callable[[], None]]:
    """``(progress(msg), done())`` for a command's parsed ``args``: elapsed seconds and the
    message rewritten in place on a terminal's stderr; silent under ``--quiet`` (and
    ``--json`` with ``quiet_with_json``); without a terminal, silent too, or with
    ``lines_every_s`` one line at most that often (a message held back by the interval is
    printed by ``done()`` if no later one replaced it, so the last word is always shown)."""
    quiet = getattr(args, "quiet", False) or (quiet_with_json and getattr(args, "json", False))
    tty = sys.stderr.isatty()
    show = not quiet and (tty or lines_every_s is not None)
    t0 = time.perf_counter()
    last = [-math.inf]
    pending: list = [None]  # (elapsed, message) held back by the interval

    def progress(msg: str) -> None:
        if not show:
            return
        now = time.perf_counter() - t0
        if tty:
            print(f"\r[{now:6.1f} s] {msg}\033[K", end="", file=sys.stderr, flush=True)
        elif now - last[0] >= lines_every_s:
            last[0], pending[0] = now, None
            print(f"[{now:6.1f} s] {msg}", file=sys.stderr, flush=True)
        else:
            pending[0] = (now, msg)

    def done() -> None:
        if show and tty:
            print(file=sys.stderr)
        elif show and pending[0] is not None:
            now, msg = pending[0]
            pending[0] = None
            print(f"[{now:6.1f} s] {msg}", file=sys.stderr, flush=True)

    return progress, done
