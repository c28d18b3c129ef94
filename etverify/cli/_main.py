"""The ``etverify`` command line: one subcommand per job, bad input as one line and exit 2."""

from __future__ import annotations

import argparse
import importlib
import re
import sys

from etverify import configure
from etverify.errors import InputError
from etverify.fileio import EXIT_WRITE_FAILED, WriteFailed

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
    "etverify.cli._reach",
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


_NEGATIVE_VALUE = re.compile(r"^-(\d|\.\d)")  # "-10,-7", "-1:1", "-.5", "-3e-2"


def _options_with_values(parser: argparse.ArgumentParser) -> set[str]:
    """The option strings, over the parser and its subcommands, that take one value."""
    out: set[str] = set()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                out |= _options_with_values(sub)
        elif action.option_strings and action.nargs is None:
            out.update(action.option_strings)
    return out


def join_negative_values(parser: argparse.ArgumentParser, argv: list[str]) -> list[str]:
    """``--gain -10,-7`` as ``--gain=-10,-7``: argparse reads a value that starts with a minus
    and is not a plain number (a list ``-10,-7``, a range ``-1:1``) as an option, so a
    value-taking option followed by such a token is joined to it."""
    takes_value = _options_with_values(parser)
    out: list[str] = []
    i = 0
    while i < len(argv):
        tok = argv[i]
        if tok in takes_value and i + 1 < len(argv) and _NEGATIVE_VALUE.match(argv[i + 1]):
            out.append(f"{tok}={argv[i + 1]}")
            i += 2
            continue
        out.append(tok)
        i += 1
    return out


def main(argv=None) -> int:
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(join_negative_values(parser, argv))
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
    except WriteFailed as exc:  # a full disk, no write permission: what was saved is kept
        print(f"etverify {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_WRITE_FAILED
    except KeyboardInterrupt:
        print(f"etverify {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into e.g. head: stop quietly
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141



if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
