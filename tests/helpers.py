"""Helpers shared by the test files: the command line run in-process and its JSON line."""

from __future__ import annotations

import io
import json
from contextlib import redirect_stdout


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    return repr(value)


def sweep_toml(box: float, phases: dict | None = None, tables: str = "", **sweep) -> str:
    """A sweep file of the spring's Case I: initial states uniform on ``[-box, box]^2``, phases
    on a grid (``phases``: further keys of that table), the ``[sweep]`` keys given, then
    ``tables`` (more tables, as TOML text)."""
    rows = ["", "[problem]", 'name = "spring"', 'reference = "case1"', "",
            "[initial_states]", 'sampling = "uniform"', f"lo = [{-box!r}, {-box!r}]",
            f"hi = [{box!r}, {box!r}]", "", "[phases]", 'sampling = "grid"']
    rows += [f"{k} = {_toml_value(v)}" for k, v in (phases or {}).items()]
    rows += ["", "[sweep]"] + [f"{k} = {_toml_value(v)}" for k, v in sweep.items()]
    return "\n".join(rows) + "\n" + tables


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
