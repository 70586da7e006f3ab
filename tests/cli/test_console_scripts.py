"""Every console script of ``pyproject.toml`` (issue 27 item 8), walked from
``[project.scripts]`` so that a new command cannot miss the conventions: ``--version``, the
exit statuses at the end of ``--help``, ``EPEC_HISTORY`` / ``EPEC_CONFIG`` named in
``--help`` where the command reads them, and with ``--json`` a failure printed as JSON on
stdout (``{"error": ...}`` or a list of such items) beside its one line on stderr."""

from __future__ import annotations

import importlib
import json
import tomllib
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

import epec_ground

ROOT = Path(__file__).resolve().parents[2]


def _walk(name: str, cmd: click.Command):
    yield name, cmd
    if isinstance(cmd, click.Group):
        for sub, child in sorted(cmd.commands.items()):
            yield from _walk(f"{name} {sub}", child)


def _commands() -> list[tuple[str, click.Command, click.Command, list[str]]]:
    """(name as typed, the command, the script's entry point, the subcommand path)."""
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    out = []
    for script, target in sorted(scripts.items()):
        module, attr = target.split(":")
        entry = getattr(importlib.import_module(module), attr)
        for name, cmd in _walk(script, entry):
            out.append((name, cmd, entry, name.split()[1:]))
    return out


COMMANDS = _commands()


def _options(cmd: click.Command) -> set[str]:
    return {opt for p in cmd.params if isinstance(p, click.Option) for opt in p.opts}


def test_the_walk_finds_every_script():
    names = {name.split()[0] for name, *_ in COMMANDS}
    assert {"epec-correct", "epec-review", "epec-calibrate", "epec-history"} <= names
    assert "epec-simulate sol" in {name for name, *_ in COMMANDS}


@pytest.mark.parametrize(("name", "cmd", "entry", "sub"), COMMANDS,
                         ids=[c[0] for c in COMMANDS])
def test_version_exit_statuses_and_environment_in_help(name, cmd, entry, sub):
    version = CliRunner().invoke(entry, [*sub, "--version"])
    assert version.exit_code == 0, version.output
    assert version.stdout == f"{name} {epec_ground.__version__}\n"
    helped = CliRunner().invoke(entry, [*sub, "--help"], terminal_width=200)
    assert helped.exit_code == 0, helped.output
    tail = helped.stdout[helped.stdout.index("Exit status:"):]
    assert "  0  " in tail and "  2  " in tail
    options = _options(cmd)
    if "--history" in options:
        assert "EPEC_HISTORY" in helped.stdout
    if "--config" in options:
        assert "EPEC_CONFIG" in helped.stdout


#: What makes a command fail at once when its required inputs are missing files does not
#: (it would run a simulation): an unknown vehicle or a missing scenario.
EXTRA_FAILING_ARGS = {
    "epec-simulate at-target": ["--vehicle", "MER9", "--members", "1"],
    "epec-simulate locality": ["--vehicle", "MER9", "--members", "1"],
    "epec-simulate sol": ["--scenario", "{tmp}/missing-scenario.yaml"],
}
REQUIRED_OPTION_VALUES = {"vehicle": "MER1"}


def _failing_args(cmd: click.Command, name: str, tmp: Path) -> list[str]:
    """Arguments that pass click's parsing and fail in the command: every required
    argument and path option a missing file."""
    args: list[str] = []
    for p in cmd.params:
        if isinstance(p, click.Argument) and p.required:
            args.append(str(tmp / f"missing-{p.name}"))
        elif isinstance(p, click.Option) and p.required:
            args += [p.opts[0], REQUIRED_OPTION_VALUES.get(p.name, str(tmp / f"o-{p.name}"))]
    return args + [a.format(tmp=tmp) for a in EXTRA_FAILING_ARGS.get(name, [])] + ["--json"]


JSON_COMMANDS = [c for c in COMMANDS if "--json" in _options(c[1])]


@pytest.mark.parametrize(("name", "cmd", "entry", "sub"), JSON_COMMANDS,
                         ids=[c[0] for c in JSON_COMMANDS])
def test_a_json_failure_is_json_on_stdout_and_one_line_on_stderr(name, cmd, entry, sub,
                                                                 tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("EPEC_HISTORY", str(tmp_path / "missing-history.sqlite"))
    monkeypatch.delenv("EPEC_CONFIG", raising=False)
    result = CliRunner().invoke(entry, [*sub, *_failing_args(cmd, name, tmp_path)])
    assert result.exit_code == 2, (name, result.output)
    payload = json.loads(result.stdout)
    items = payload if isinstance(payload, list) else [payload]
    assert items and all(set(item) >= {"error"} for item in items), payload
    error = items[0]["error"]
    assert error.startswith(f"{name}:") or error.startswith(f"{name.split()[0]}:"), error
    assert "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines()[-1].startswith(name.split()[0]), result.stderr


def test_epec_calibrate_reads_the_history_epec_history_names(tmp_path, monkeypatch):
    from epec_ground.cli import calibrate

    monkeypatch.setenv("EPEC_HISTORY", str(tmp_path / "from-env.sqlite"))
    result = CliRunner().invoke(calibrate.main, ["--vehicle", "MER1", "--out",
                                                 str(tmp_path / "cal"), "--json"])
    assert result.exit_code == 2
    assert "from-env.sqlite" in json.loads(result.stdout)["error"]
