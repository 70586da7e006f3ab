"""``--help`` of every command (and subcommand) answers without loading numba (issue 24
item 8): each command imports its work inside ``_run``, so asking for usage costs no
compiled-code machinery. Each command runs in a fresh interpreter: ``sys.modules`` of the
test process is full of everything the other tests imported."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SCRIPTS = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))[
    "project"]["scripts"]

#: Modules that --help must not load (numba: seconds of import and its compiled caches).
HEAVY = ("numba",)

_PROBE = """
import importlib, json, sys
import click
for preload in filter(None, sys.argv[2].split(",")):
    importlib.import_module(preload)
module_name, attribute = sys.argv[1].split(":")
main = getattr(__import__(module_name, fromlist=[attribute]), attribute)
paths = [[]]
if isinstance(main, click.Group):
    paths += [[name] for name in main.commands]
loaded = {}
for path in paths:
    try:
        main.main([*path, "--help"], prog_name="probe", standalone_mode=False)
    except SystemExit as exc:
        assert not exc.code, exc.code
    loaded[" ".join(path) or "(command)"] = sorted(
        name for name in sys.argv[3:] if name in sys.modules)
print(json.dumps(loaded))
"""


def _loaded(script: str, preload: str = "") -> dict[str, list[str]]:
    """What of ``HEAVY`` is loaded after each ``--help`` of ``script``, in a fresh process."""
    done = subprocess.run([sys.executable, "-c", _PROBE, SCRIPTS[script], preload, *HEAVY],
                          capture_output=True, text=True, cwd=REPO, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("script", sorted(SCRIPTS))
def test_help_loads_no_numba(script):
    loaded = _loaded(script)
    assert loaded, "no --help was asked"
    assert all(not heavy for heavy in loaded.values()), f"{script} --help loads {loaded}"


def test_the_probe_sees_a_heavy_import():
    """The probe reports numba where it is loaded (here before the command)."""
    assert _loaded("epec-trend", preload="numba") == {"(command)": ["numba"]}
