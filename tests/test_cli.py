"""The dispatcher: one-line errors, exit codes, every documented sub-command registered."""

from __future__ import annotations

from vinejax.cli import build_parser, main

DOCUMENTED = ("demo", "synth", "detect", "evaluate", "plan", "ik", "fk", "calibrate", "arm", "pick")


def test_every_documented_command_is_registered():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert set(DOCUMENTED) <= set(sub.choices)


def test_no_command_prints_help_and_fails(capsys):
    assert main([]) == 2
    assert "COMMAND" in capsys.readouterr().out


def test_unwritable_output_is_one_line(tmp_path, capsys):
    # An output folder that is a file: an environment error, reported in one line, exit 2.
    blocker = tmp_path / "blocker"
    blocker.write_text("x")
    code = main(["synth", "--n", "1", "--seed", "1", "--out", str(blocker / "sub")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0
    assert len(err) == 1 and err[0].startswith("vinejax: error:")

