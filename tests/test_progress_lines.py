"""The commands' progress lines on a stderr that is not a terminal (a log, CI)."""

from types import SimpleNamespace

from etverify.cli._common import progress_printer


def test_the_last_message_held_back_by_the_interval_is_printed_at_the_end(capsys):
    progress, done = progress_printer(SimpleNamespace(quiet=False, json=True),
                                      quiet_with_json=False, lines_every_s=60.0)
    progress("first stage")
    progress("a message within the interval")
    progress("the last word")
    done()
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 2
    assert lines[0].endswith("first stage") and lines[1].endswith("the last word")


def test_quiet_prints_nothing(capsys):
    progress, done = progress_printer(SimpleNamespace(quiet=True, json=False),
                                      lines_every_s=1.0)
    progress("x")
    done()
    assert capsys.readouterr().err == ""
