"""The shared error guard of every ``epec-*`` command: one stderr line, SPEC exit codes."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

from camera_models import CameraModelError
from epec_ground.base.errors import InputError
from epec_ground.cli import correct, review, simulate, trend
from epec_ground.cli._common import run_guarded


def _boom():
    raise ZeroDivisionError("float division by zero")


@pytest.mark.parametrize(("exc", "code"), [
    (InputError("bad header", path="a.IMG"), 2),
    (CameraModelError("bad model"), 2),
    (KeyboardInterrupt(), 130),
])
def test_errors_become_one_line_and_an_exit_code(exc, code, capsys):
    def run():
        raise exc

    with pytest.raises(SystemExit) as stop:
        run_guarded("epec-x", run)
    assert stop.value.code == code
    err = capsys.readouterr().err
    assert err.startswith("epec-x: ") and err.count("\n") == 1


def test_run_status_is_the_exit_status():
    for status in (0, 1, None):
        with pytest.raises(SystemExit) as stop:
            run_guarded("epec-x", lambda s=status: s)
        assert stop.value.code == (status or 0)


@pytest.mark.parametrize(("module", "args", "name"), [
    (correct, ["somewhere"], "epec-correct"),
    (review, ["some.yaml"], "epec-review"),
    (trend, ["--history", "h.sqlite"], "epec-trend"),
])
def test_an_internal_error_is_exit_2_in_every_command(module, args, name, monkeypatch):
    """SPEC §4/§5 know exit 0, 1 and 2 only: an internal error was 3 in three commands."""
    monkeypatch.delenv("EPEC_DEBUG", raising=False)
    monkeypatch.setattr(module, "_run", lambda *a, **k: _boom())
    result = CliRunner().invoke(module.main, args)
    assert result.exit_code == 2
    assert f"{name}: internal error: ZeroDivisionError" in result.output
    assert "Traceback" not in result.output


def test_an_internal_error_in_epec_simulate_is_exit_2(monkeypatch, tmp_path):
    monkeypatch.delenv("EPEC_DEBUG", raising=False)
    import epec_ground.sim.rover as rover

    monkeypatch.setattr(rover.SyntheticRover, "from_truth",
                        staticmethod(lambda *a, **k: _boom()))
    uplink = tmp_path / "u.yaml"
    uplink.write_text("x: 1\n")
    result = CliRunner().invoke(simulate.main, ["execute", str(uplink), "--truth",
                                                str(tmp_path / "t.yaml"), "--out",
                                                str(tmp_path / "out"), "--unapproved"])
    assert result.exit_code == 2, result.output
    assert "epec-simulate execute: " in result.output and "Traceback" not in result.output


def test_json_output_has_no_nan():
    import json

    from epec_ground.cli._common import to_json

    text = to_json({"a": float("nan"), "b": [1.0, float("inf")], "c": (2, "x")})
    assert json.loads(text) == {"a": None, "b": [1.0, None], "c": [2, "x"]}


def test_piped_text_lines_are_not_broken(capsys):
    from epec_ground.cli._common import PIPED_WIDTH_CHARS, make_console

    line = "APPROVED by someone → " + "/very/long/path" * 20 + ".approval.yaml"
    assert len(line) > PIPED_WIDTH_CHARS
    make_console().print(line)
    assert capsys.readouterr().out == line + "\n"


def test_vehicle_option_is_spelt_as_the_products_spell_it(tmp_path):
    """``epec-trend --vehicle mer1`` found 0 records in a MER1 history, exit 0."""
    from epec_ground.cli._common import vehicle_name

    assert vehicle_name(None, None, " mer1 ") == "MER1"
    assert vehicle_name(None, None, None) is None
    for command in (correct.main, trend.main):
        option = next(p for p in command.params if p.name == "vehicle")
        assert option.callback is vehicle_name


@pytest.mark.parametrize("printer", ["click.echo(line)", "make_console().print(line)"])
def test_a_reader_that_goes_away_ends_the_run_quietly(printer):
    """``epec-history config --show | head -1`` printed "epec-history config: Broken pipe"
    and exited 2 (bad input); through rich's console, 1 (a command's "refused")."""
    assert _printing_to_a_reader_that_goes_away(printer) == (141, b"")


def _printing_to_a_reader_that_goes_away(printer: str, guard_args: str = "") -> tuple:
    """A child printing 200,000 lines with ``printer`` under ``run_guarded('epec-x', run,
    <guard_args>)``, its stdout closed after the first line: (exit status, its stderr)."""
    import subprocess
    import sys

    child = ("import click\n"
             "from epec_ground.cli._common import make_console, run_guarded\n"
             "def run():\n"
             "    for n in range(200000):\n"
             "        line = f'line {n}'\n"
             f"        {printer}\n"
             f"run_guarded('epec-x', run{guard_args})\n")
    proc = subprocess.Popen([sys.executable, "-c", child], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    assert proc.stdout.readline() == b"line 0\n"
    proc.stdout.close()
    stderr = proc.stderr.read()
    return proc.wait(timeout=60), stderr


def test_a_broken_pipe_that_is_not_stdout_is_reported(tmp_path):
    """Only a closed stdout ends the run quietly: a pipe to anything else failing (stdout
    alive: a file here) is an error line, exit 2."""
    import subprocess
    import sys

    child = ("from epec_ground.cli._common import run_guarded\n"
             "def run():\n"
             "    raise BrokenPipeError(32, 'Broken pipe')\n"
             "run_guarded('epec-x', run)\n")
    with (tmp_path / "out.txt").open("w") as stdout:
        proc = subprocess.run([sys.executable, "-c", child], stdout=stdout,
                              stderr=subprocess.PIPE, timeout=60)
    assert proc.returncode == 2 and proc.stderr == b"epec-x: Broken pipe\n"


def test_a_batch_that_stops_with_its_reader_says_so():
    """``epec-correct a b c | head -1``: the batch stopped after its first result line and
    said nothing; it says on stderr what it left."""
    assert _printing_to_a_reader_that_goes_away(
        "click.echo(line)", ", stopped_early='later sols not processed'") == (
        141, b"epec-x: stopped, its output's reader gone (broken pipe): later sols not "
             b"processed\n")


@pytest.mark.parametrize("main, args, as_list", [
    (correct.main, ["--json", "--bogus", "d"], True),
    (review.main, ["--json"], True),
    (trend.main, ["--json", "--from-sol", "x"], False),
])
def test_bad_usage_under_json_is_json_on_stdout(main, args, as_list):
    """``epec-calibrate --from-sol -1 --json``: stdout was empty (click's usage text on
    stderr only); README: with ``--json`` a command prints JSON even when it fails."""
    import json

    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2
    out = json.loads(result.stdout)
    error = out[0] if as_list else out
    assert isinstance(out, list) is as_list and error["error"].startswith("epec-")
    assert "Usage:" in result.stderr                       # click's text stays on stderr
    assert CliRunner().invoke(main, [a for a in args if a != "--json"]).stdout == ""


def test_bad_usage_of_a_subcommand_under_json_is_json():
    import json

    from epec_ground.cli.history import main as history_main

    result = CliRunner().invoke(history_main, ["log", "--json", "--state", "bogus"])
    assert result.exit_code == 2
    assert json.loads(result.stdout)["error"].startswith("epec-history log: Invalid value")
