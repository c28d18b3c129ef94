"""The command line: JSON output, user problem files, and one-line errors with exit status 2."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

from etverify.cli import main
from tests.helpers import run_cli


def test_simulate_json_last_line(capsys):
    code, out, _ = run_cli(capsys, "simulate", "--horizon", "1", "--json", "--events")
    assert code == 0
    record = json.loads(out.strip().splitlines()[-1])
    for key in ("n_events", "min_inter_event", "events_before_entry", "t_first_entry",
                "rate_hz", "rate_before_entry_hz", "xt_final", "event_times"):
        assert key in record
    assert record["n_events"] == len(record["event_times"])
    assert record["x0"] == [5.0, -1.0]  # the paper's initial state by default
    assert record["event_times"][0] == 0.0


def test_simulate_text_and_phase(capsys):
    code, out, _ = run_cli(capsys, "simulate", "--reference", "case2", "--x0=-3,2",
                           "--phase", "1.5", "--horizon", "1", "--constant-L")
    assert code == 0
    assert "control updates" in out and "constant" in out


@pytest.mark.parametrize("argv, field", [
    (["simulate", "--problem", "nosuch"], "problem"),
    (["simulate", "--reference", "case9"], "reference"),
    (["simulate", "--x0=1,2,3"], "x0"),
    (["simulate", "--sigma", "1.2"], "sigma"),
    (["simulate", "--sigma", "0"], "sigma"),
    (["simulate", "--r", "0"], "r"),
    (["simulate", "--r", "-0.1"], "r"),
    (["simulate", "--horizon", "0"], "horizon"),
    (["simulate", "--horizon", "-1"], "horizon"),
    (["simulate", "--gain", "20,20"], "gain"),
    (["simulate", "--gain", "1,-3"], "gain"),
])
def test_bad_input_is_one_line_exit_2(capsys, argv, field):
    code = None
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert field in lines[0]
    assert "Traceback" not in err


def test_no_traceback_from_the_console_script():
    proc = subprocess.run([sys.executable, "-m", "etverify.cli", "simulate", "--sigma", "2"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and "sigma" in proc.stderr


def test_user_problem_file(tmp_path, capsys):
    path = tmp_path / "myproblem.py"
    path.write_text(textwrap.dedent("""
        from etverify.problem.spring import make_spring

        STIFF = make_spring(K=(-30.0, -25.0), name="stiff")

        def factory(K=(-20.0, -20.0)):
            return make_spring(K=K, name="made")
    """))
    code, out, _ = run_cli(capsys, "simulate", "--problem", f"{path}:STIFF", "--horizon", "1",
                           "--json")
    assert code == 0
    assert json.loads(out.strip().splitlines()[-1])["problem"] == "stiff"
    code, out, _ = run_cli(capsys, "simulate", "--problem", f"{path}:factory", "--gain=-10,-11",
                           "--horizon", "1", "--json")
    assert code == 0 and json.loads(out.strip().splitlines()[-1])["problem"] == "made"
    code, _, err = run_cli(capsys, "simulate", "--problem", f"{path}:MISSING")
    assert code == 2 and "problem" in err


def test_reproduce_writes_json(tmp_path, capsys):
    code, out, _ = run_cli(capsys, "reproduce", "--horizon", "1", "--out", str(tmp_path),
                           "--quiet", "--no-bounds")
    assert code == 0
    data = json.loads((tmp_path / "reproduce.json").read_text())
    quantities = [row["quantity"] for row in data["rows"]]
    assert quantities[:2] == ["events", "min_inter_event"]
    assert data["runs"]["case1"]["adaptive"]["n_events"] > 0
    assert "paper" in out
    assert not list(tmp_path.glob(".*.tmp"))  # nothing half-written left behind
    for stem in ("figure1_case1", "figure1_case2", "figure1_case1_zoom"):
        assert (tmp_path / f"{stem}.png").stat().st_size > 10_000
    assert (tmp_path / "reproduce.json").stat().st_mode & 0o044  # readable by others


@pytest.mark.slow
def test_simulate_certified_L_policy(capsys):
    """--L certified: L(R) from the certified table, far below the paper's claim, so fewer
    updates, and the decrease of eqn:Vdot_neg still holds at every step point."""
    code, out, _ = run_cli(capsys, "simulate", "--L", "certified", "--horizon", "3", "--json")
    assert code == 0
    certified = json.loads(out.strip().splitlines()[-1])
    code, out, _ = run_cli(capsys, "simulate", "--horizon", "3", "--json")
    claimed = json.loads(out.strip().splitlines()[-1])
    assert certified["L_policy"] == "certified"
    assert certified["n_events"] < claimed["n_events"]
    assert certified["decrease_margin_max"] < 0


@pytest.mark.parametrize("command", [
    ["figures"], ["reproduce", "--no-bounds"], ["timing-map", "--cells", "4", "--simulate", "4"],
])
def test_an_output_folder_that_cannot_be_made_is_refused_before_any_work(tmp_path, capsys,
                                                                         command):
    """Before: figures, reproduce and timing-map computed everything and then died in a
    traceback (NotADirectoryError) where --out lay under a file."""
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    code = main([*command, "--out", str(blocker / "sub")])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "out:" in lines[0] and "not a folder" in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]  # nothing written


def test_output_folder_accepts_a_new_nested_folder_and_leaves_nothing(tmp_path):
    from etverify.errors import InputError
    from etverify.fileio import output_folder

    target = tmp_path / "x" / "y"
    assert output_folder(target) == target
    assert list(tmp_path.iterdir()) == []  # checked, not made
    (tmp_path / "f").write_text("")
    with pytest.raises(InputError, match="sweep.out"):
        output_folder(tmp_path / "f", "sweep.out")
