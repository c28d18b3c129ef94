"""Helpers shared by the test files: the command line run in-process and its JSON line."""

from __future__ import annotations

import io
import json
from contextlib import redirect_stdout


def last_json(text: str) -> dict:
    """The last line of a command's stdout, which every command prints as one JSON object."""
    return json.loads(text.strip().splitlines()[-1])


def run_cli(capsys, *argv):
    """``etverify ARGV`` in this process: ``(exit status, stdout, stderr)``."""
    from etverify.cli import main

    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def cli_json(argv) -> tuple[int, dict]:
    """``etverify ARGV`` in this process without capsys: ``(exit status, last JSON line)``."""
    from etverify.cli import main

    buf = io.StringIO()
    with redirect_stdout(buf):
        rc = main([str(a) for a in argv])
    return rc, last_json(buf.getvalue())
