"""The ``etverify`` command line: one subcommand per job, bad input as one line and exit 2."""

from __future__ import annotations

import argparse
import importlib
import sys

from etverify._config import configure
from etverify.errors import InputError

# Subcommand modules, each with ``register(subparsers)`` that sets ``func`` on its parser.
COMMANDS = (
    "etverify.cli._reproduce",
    "etverify.cli._simulate",
    "etverify.cli._bounds",
    "etverify.cli._sweep",
    "etverify.cli._figures",
    "etverify.cli._certify",
    "etverify.cli._falsify",
    "etverify.cli._timing_map",
)


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error (no usage dump) and exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="etverify",
        description="Verify event-triggered tracking controllers (Tallapragada & Chopra): "
        "simulate the event-triggered closed loop in batches and check the paper's guarantees.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    # float64, one CPU device per core and JAX's persistent compilation cache (every command:
    # a second run reads its kernels instead of compiling them; ETVERIFY_COMPILE_CACHE=0 turns
    # it off), before any JAX computation
    configure(compile_cache=True)
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        print(f"etverify {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"etverify {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into e.g. head: stop quietly
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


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
    from etverify.problem._loader import load_problem
    from etverify.problem._types import parse_vector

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


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
