"""Bad input to every command: one line on stderr naming the field, exit status 2, no
traceback, and nothing written (the working folder and the output folder stay as they were).

Each case runs in-process through :func:`etverify.cli.main` from an empty working folder that
holds only a small valid sweep config (``base.toml``), so that a relative ``--out`` or a
default output folder written by mistake would show up there.
"""

from __future__ import annotations

import os
import pathlib

import pytest

from etverify.cli import main
from tests.helpers import sweep_toml

NAN_PROBLEM = f"{pathlib.Path(__file__).parent / 'user_problems' / 'nan_controller.py'}:NAN"

BASE_TOML = sweep_toml(1.0, {"lo": 0.0, "hi": 1.0}, n=8, seed=1, horizon=1.0, step=1e-3,
                       max_events=256, chunk=8, out="out")


def _toml_with(section: str, line: str) -> str:
    """``BASE_TOML`` with ``line`` set in ``[section]`` (replacing a key of the same name)."""
    key = line.split("=")[0].strip()
    out, in_section, done = [], False, False
    for row in BASE_TOML.splitlines():
        if row.startswith("["):
            if in_section and not done:
                out.append(line)
                done = True
            in_section = row.strip() == f"[{section}]"
        elif in_section and row.split("=")[0].strip() == key:
            out.append(line)
            done = True
            continue
        out.append(row)
    if not done:
        out += ([] if in_section else [f"[{section}]"]) + [line]
    return "\n".join(out) + "\n"


PROBLEM_OPTIONS = [  # (arguments, field named): the shared --problem/--reference/design options
    (["--problem", "nosuch"], "problem"),
    (["--problem", "nosuch.py:X"], "problem"),
    (["--reference", "case9"], "reference"),
    (["--sigma", "1.2"], "sigma"),
    (["--sigma", "0"], "sigma"),
    (["--sigma", "nan"], "sigma"),
    (["--r", "0"], "r"),
    (["--r", "-0.1"], "r"),
    (["--gain", "20,20"], "gain"),
    (["--gain", "1,-3"], "gain"),
    (["--gain", "1,x"], "gain"),
    (["--gain", "-1,-2,-3"], "gain"),
]
COMMANDS_WITH_PROBLEM = ["simulate", "bounds", "certify", "falsify", "timing-map", "figures"]

CASES = [(cmd, args, field) for cmd in COMMANDS_WITH_PROBLEM for args, field in PROBLEM_OPTIONS]
CASES += [
    ("simulate", ["--x0=1,2,3"], "x0"),
    ("simulate", ["--x0", "1,nan"], "x0"),
    ("simulate", ["--x0", "a,b"], "x0"),
    ("simulate", ["--horizon", "0"], "horizon"),
    ("simulate", ["--horizon", "-1"], "horizon"),
    ("simulate", ["--horizon", "inf"], "horizon"),
    ("simulate", ["--step", "0"], "step"),
    ("simulate", ["--step", "-1e-3"], "step"),
    ("simulate", ["--max-events", "0"], "max-events"),
    ("simulate", ["--max-events", "-5"], "max-events"),
    ("simulate", ["--phase", "nan"], "phase"),
    ("simulate", ["--L", "sometimes"], "--L"),
    ("simulate", ["--trigger", "never"], "--trigger"),
    ("simulate", ["--trigger", "dynamic", "--eta-rate", "0"], "eta"),
    ("simulate", ["--trigger", "dynamic", "--theta", "-1"], "theta"),
    ("simulate", ["--trigger", "petc", "--period", "0"], "period"),
    ("simulate", ["--trigger", "petc", "--sigma-check", "1.5"], "sigma"),
    ("bounds", ["--R", "0"], "R"),
    ("bounds", ["--R", "-1"], "R"),
    ("bounds", ["--R", "inf"], "R"),
    ("bounds", ["--reference-set", "disc"], "reference-set"),
    ("bounds", ["--d", "1"], "d"),
    ("bounds", ["--reference-set", "ball", "--d", "0"], "d"),
    ("bounds", ["--reference-set", "ball", "--d", "nan"], "d"),
    ("bounds", ["--phases", "2:1"], "phases"),
    ("bounds", ["--phases", "1"], "phases"),
    ("bounds", ["--phases", "a:b"], "phases"),
    ("bounds", ["--horizon", "-1"], "horizon"),
    ("bounds", ["--horizon", "nan"], "horizon"),
    ("bounds", ["--budget", "0"], "budget"),
    ("bounds", ["--budget", "-5"], "budget"),
    ("bounds", ["--budget", "inf"], "budget"),
    ("bounds", ["--radii", "0"], "radii"),
    ("bounds", ["--radii", "2.5"], "radii"),
    ("bounds", ["--rtol", "0"], "rtol"),
    ("bounds", ["--rtol", "1.5"], "rtol"),
    ("certify", ["--x0-box", "1,1:0,0"], "x0-box"),
    ("certify", ["--x0-box", "0,0"], "x0-box"),
    ("certify", ["--x0-box=-1,-1,-1:1,1,1"], "x0-box"),
    ("certify", ["--phases", "3:1"], "phases"),
    ("certify", ["--horizon", "0"], "horizon"),
    ("certify", ["--budget", "0"], "budget"),
    ("certify", ["--budget", "nan"], "budget"),
    ("certify", ["--rtol", "-1"], "rtol"),
    ("certify", ["--L", "sometimes"], "--L"),
    ("certify", ["--sweep", "no/such/folder"], "sweep"),
    ("certify", ["--witness", "no_such_witness.json"], "witness"),
    ("certify", ["--falsify-budget", "-1"], "falsify-budget"),
    ("falsify", ["--x0-box", "1:0"], "x0-box"),
    ("falsify", ["--phases", "1:0"], "phases"),
    ("falsify", ["--horizon", "-2"], "horizon"),
    ("falsify", ["--budget", "0"], "budget"),
    ("falsify", ["--objective", "fastest"], "--objective"),
    ("falsify", ["--seed", "-1"], "seed"),
    ("falsify", ["--batch", "7"], "batch"),
    ("falsify", ["--batch", "0"], "batch"),
    ("falsify", ["--noise", "random:-0.05"], "noise"),  # a negative bound
    ("falsify", ["--disturbance", "random:-1:0.01"], "disturbance"),
    ("falsify", ["--noise", "random:0.05", "--pieces", "0"], "pieces"),  # K < 1
    ("falsify", ["--pieces", "-3"], "pieces"),
    ("falsify", ["--delay", "20"], "delay"),  # larger than the horizon (10 s)
    ("falsify", ["--horizon", "0.5", "--delay", "0.5"], "delay"),
    ("falsify", ["--disturbance", "pieces:0.01:1,2;3,4"], "disturbance"),  # 2 numbers, w_dim 1
    ("falsify", ["--noise", "pieces:0.01:1,2,3"], "noise"),  # 3 numbers for 2 states
    ("falsify", ["--noise", "random:0.05:0"], "noise"),  # dwell 0
    ("simulate", ["--noise", "pieces:0.01:1,2,3"], "noise"),
    ("simulate", ["--disturbance", "pieces:0:1"], "disturbance"),  # dwell 0
    ("certify", ["--noise", "random:-0.05:1e-7"], "noise"),
    ("certify", ["--delay", "20"], "delay"),
    ("certify", ["--noise", "pieces:1e-3:1,2,3"], "noise"),
    ("certify", ["--trigger", "dynamic", "--noise", "random:0.05:1e-7"], "perturbation"),
    ("timing-map", ["--x0-box", "2,2:1,1"], "x0-box"),
    ("timing-map", ["--phases", "1:0"], "phases"),
    ("timing-map", ["--horizon", "0"], "horizon"),
    ("timing-map", ["--cells", "0"], "cells"),
    ("timing-map", ["--cells", "2000000"], "cells"),
    ("timing-map", ["--simulate", "-1"], "simulate"),
    ("timing-map", ["--seed", "-3"], "seed"),
    ("figures", ["--x0=1,2,3"], "x0"),
    ("figures", ["--phase", "inf"], "phase"),
    ("figures", ["--horizon", "0"], "horizon"),
    ("figures", ["--sweep", "no/such/folder"], "sweep"),
    ("figures", ["--trigger", "petc", "--period", "-1"], "period"),
    ("reproduce", ["--horizon", "0"], "horizon"),
    ("reproduce", ["--horizon", "-3"], "horizon"),
    ("reproduce", ["--horizon", "nan"], "horizon"),
]
SWEEP_OPTIONS = [
    (["--n", "0"], "n"),
    (["--n", "-4"], "n"),
    (["--seed", "-1"], "seed"),
    (["--sigma", "1"], "sigma"),
    (["--r", "0"], "r"),
    (["--horizon", "0"], "horizon"),
    (["--step", "0"], "step"),
    (["--max-events", "0"], "max_events"),
    (["--chunk", "0"], "chunk"),
    (["--problem", "nosuch"], "problem"),
    (["--reference", "case9"], "reference"),
    (["--trigger", "petc", "--period", "0"], "period"),
    (["--constant-sample", "-1"], "constant"),
    (["--max-chunks", "-1"], "max-chunks"),
    (["--num-processes", "0"], "num-processes"),
]
CASES += [(cmd, ["base.toml", *args], field) for cmd in ("sweep", "verify")
          for args, field in SWEEP_OPTIONS]
CASES += [
    ("sweep", ["no_such.toml"], "config"),
    ("verify", ["no_such.toml"], "config"),
]
CONFIG_FAULTS = [  # (section, line, field): a config with one bad value
    ("sweep", "n = 0", "n"),
    ("sweep", "n = 2.5", "n"),
    ("sweep", "horizon = -1.0", "horizon"),
    ("sweep", "step = 0.0", "step"),
    ("sweep", 'L_policy = "sometimes"', "L_policy"),
    ("sweep", "nonsense = 1", "nonsense"),
    ("initial_states", "lo = [2.0, 2.0]", "initial_states"),
    ("initial_states", "lo = [-1.0]", "initial_states"),
    ("initial_states", 'sampling = "magic"', "sampling"),
    ("phases", "lo = 2.0", "phases"),
    ("problem", 'name = "nosuch"', "problem"),
    ("problem", 'reference = "case9"', "reference"),
    ("bounds", 'reference_set = "disc"', "reference_set"),
    ("bounds", "rtol = 0.0", "rtol"),
]
CASES += [(cmd, [f"bad_{i}.toml"], field) for cmd in ("sweep", "verify")
          for i, (_, _, field) in enumerate(CONFIG_FAULTS)]


def _listing(root: pathlib.Path) -> set:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    (tmp_path / "base.toml").write_text(BASE_TOML)
    for i, (section, line, _) in enumerate(CONFIG_FAULTS):
        (tmp_path / f"bad_{i}.toml").write_text(_toml_with(section, line))
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_the_table_is_large_and_covers_every_command():
    assert len(CASES) + len(SLOW_CASES) >= 100
    assert {c for c, _, _ in CASES} >= {"simulate", "bounds", "sweep", "verify", "certify",
                                        "falsify", "timing-map", "figures", "reproduce"}


def _out_args(cmd: str) -> list[str]:
    """An explicit output folder for the commands that write one (none must appear)."""
    return {"timing-map": ["--out", "made"], "figures": ["--out", "made"],
            "reproduce": ["--out", "made"], "sweep": ["--out", "made"],
            "verify": ["--out", "made"]}.get(cmd, [])


SLOW_CASES = [  # a controller NaN everywhere: refused at once, not after the whole budget
    ("bounds", ["--problem", NAN_PROBLEM, "--budget", "10"], "controller"),
    ("certify", ["--problem", NAN_PROBLEM, "--budget", "10", "--x0-box=-0.1,-0.1:0.1,0.1"],
     "controller"),
]


@pytest.mark.parametrize("cmd, args, field", [
    pytest.param(c, a, f, id=f"{c}-{' '.join(a)}") for c, a, f in CASES] + [
    pytest.param(*case, marks=pytest.mark.slow, id=f"{case[0]}-nan-controller")
    for case in SLOW_CASES])
def test_bad_input_is_one_line_naming_the_field_exit_2(workdir, capsys, cmd, args, field):
    before = _listing(workdir)
    argv = [cmd, *args, *_out_args(cmd)]
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors (choices, types)
        code = exc.code
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert code == 2, (argv, captured.out[-400:], err[-400:])
    assert "Traceback" not in captured.err and "Traceback" not in captured.out
    lines = err.splitlines()
    assert len(lines) == 1, lines
    assert field.lower().lstrip("-") in lines[0].lower(), lines[0]
    assert _listing(workdir) == before, sorted(_listing(workdir) - before)
    assert not os.path.exists(workdir / "made")


@pytest.mark.parametrize("cmd", COMMANDS_WITH_PROBLEM)
def test_a_negative_gain_list_parses_in_every_command(cmd):
    """``--gain -10,-7`` (a value that starts with a minus) parses as ``--gain=-10,-7``,
    in every command that takes it; ``--x0 -3,2`` likewise."""
    from etverify.cli._main import build_parser, join_negative_values

    parser = build_parser()
    extra = ["--out", "o"] if cmd == "timing-map" else []  # its one required option
    args = parser.parse_args(join_negative_values(parser, [cmd, "--gain", "-10,-7", *extra]))
    assert args.gain == "-10,-7"
    if cmd in ("simulate", "figures"):
        args = parser.parse_args(join_negative_values(parser, [cmd, "--x0", "-3,2"]))
        assert args.x0 == "-3,2"


@pytest.mark.slow
def test_a_negative_gain_runs(capsys):
    import json

    assert main(["simulate", "--gain", "-10,-7", "--horizon", "0.2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["n_events"] >= 1
