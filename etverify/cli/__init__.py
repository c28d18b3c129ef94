"""The command line: ``etverify COMMAND``, one module per command."""

from etverify.cli._main import (
    COMMANDS,
    add_problem_arguments,
    build_parser,
    main,
    positive_float,
    problem_from_args,
)

__all__ = [
    "COMMANDS",
    "add_problem_arguments",
    "build_parser",
    "main",
    "positive_float",
    "problem_from_args",
]
