"""The ``etverify`` command line: one subcommand per job, bad input as one line and exit 2."""

from __future__ import annotations

import argparse
import importlib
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


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    configure()  # float64 and one CPU device per core, before any JAX computation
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
