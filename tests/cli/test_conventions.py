"""What every ``epec-*`` command shares (issue 12 item 10): ``--version``, the exit statuses
in ``--help``, and ``--json`` errors as ``{"error": ...}`` on stdout."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

import epec_ground
from epec_ground.cli import correct, history, review, simulate, trend, tune

COMMANDS = [
    (correct.main, [], "epec-correct"),
    (review.main, [], "epec-review"),
    (trend.main, [], "epec-trend"),
    (tune.main, [], "epec-tune"),
    (simulate.main, [], "epec-simulate"),
    (simulate.main, ["at-target"], "epec-simulate at-target"),
    (simulate.main, ["locality"], "epec-simulate locality"),
    (simulate.main, ["sol"], "epec-simulate sol"),
    (simulate.main, ["execute"], "epec-simulate execute"),
    (history.main, [], "epec-history"),
    (history.main, ["verify"], "epec-history verify"),
]


@pytest.mark.parametrize(("main", "sub", "name"), COMMANDS, ids=[c[2] for c in COMMANDS])
def test_every_command_has_version_and_its_exit_statuses_in_help(main, sub, name):
    version = CliRunner().invoke(main, [*sub, "--version"])
    assert version.exit_code == 0, version.output
    assert version.stdout == f"{name} {epec_ground.__version__}\n"
    helped = CliRunner().invoke(main, [*sub, "--help"])
    assert helped.exit_code == 0
    tail = helped.stdout[helped.stdout.index("Exit status:"):]
    assert "  0  " in tail and "  2  " in tail


def _error_of(result):
    payload = json.loads(result.stdout)
    return payload[0]["error"] if isinstance(payload, list) else payload["error"]


def test_json_errors_are_printed_on_stdout(tmp_path):
    runner = CliRunner()
    missing = tmp_path / "nope.sqlite"
    cases = [
        (correct.main, [str(tmp_path / "nope"), "--monitor", "--new-history", "--json"],
         "does not exist"),
        (review.main, [str(tmp_path / "nope.yaml"), "--json"], "nope.yaml"),
        (trend.main, ["--history", str(missing), "--json"], "no such history"),
        (history.main, ["verify", "--history", str(missing), "--json"], "nope.sqlite"),
        (trend.main, ["--history", str(missing), "--from-sol", "9", "--to-sol", "3", "--json"],
         "--from-sol 9 is after --to-sol 3"),
        (tune.main, [str(tmp_path / "nope.csv"), "--out", str(tmp_path / "c.yaml"), "--json"],
         "nope.csv"),
        (simulate.main, ["execute", str(tmp_path / "u.yaml"), "--truth",
                         str(tmp_path / "t.yaml"), "--out", str(tmp_path / "o"), "--json"],
         "t.yaml"),
    ]
    for main, args, expected in cases:
        result = runner.invoke(main, args)
        assert result.exit_code == 2, (args, result.output)
        assert expected in _error_of(result), args
        assert expected in result.stderr           # and the one line on stderr, as always


def test_review_takes_several_files_and_exits_with_the_worst(tmp_path):
    from tests.cli.test_review import make_uplink

    good = make_uplink(tmp_path / "MER1_sol0698_T1.yaml")
    unreadable = tmp_path / "MER1_sol0698_T2.yaml"
    unreadable.write_text("not an uplink\n")
    one = CliRunner().invoke(review.main, [str(good), "--json"])
    both = CliRunner().invoke(review.main, [str(good), str(unreadable), "--json"])
    assert both.exit_code == 2 >= one.exit_code
    first, second = json.loads(both.stdout)
    assert first["uplink"] == str(good) and "checks" in first
    assert second["uplink"] == str(unreadable) and "error" in second


def test_review_json_gives_the_unit_of_every_check_value(tmp_path):
    from tests.cli.test_review import make_uplink

    good = make_uplink(tmp_path / "MER1_sol0698_T1.yaml")
    (out,) = json.loads(CliRunner().invoke(review.main, [str(good), "--json"]).stdout)
    units = {c["name"]: c["unit"] for c in out["checks"]}
    assert units["correction_magnitude"] == "m" and units["joint_limits"] == "rad"
    assert units["recorded_checks"] == "count" and set(units.values()) <= {"m", "rad", "count",
                                                                            "1"}
