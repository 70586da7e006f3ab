"""``--history H`` and ``EPEC_HISTORY`` name an SQLite file or a PostgreSQL database (SPEC §4,
issue 25): the ``--new-history`` rule, one-line errors naming the database (its password
hidden), and nothing written by a run that exits 2."""

from __future__ import annotations

import json
import shutil

import pytest
from click.testing import CliRunner

from epec_ground.base.errors import redact
from epec_ground.cli.correct import main as correct_main
from epec_ground.cli.history import main as history_main
from epec_ground.cli.review import main as review_main
from epec_ground.cli.trend import main as trend_main
from epec_ground.history import dialect
from epec_ground.history.location import history_location
from tests.e2e.synthetic import (
    write_sol_of_targets,
)
from tests.historydb import (
    admin_uri,
    drop_postgres_history,
    new_postgres_history,
    raw_connection,
    with_database,
)

OFFSET_M = (0.004, -0.003, 0.002)


@pytest.fixture(scope="module")
def sol_template(tmp_path_factory):
    return write_sol_of_targets(tmp_path_factory.mktemp("backends") / "sol0698", 2, OFFSET_M)


@pytest.fixture()
def sol(tmp_path, sol_template):
    folder = tmp_path / "downlink" / "sol0698"
    shutil.copytree(sol_template, folder)
    return folder


def invoke(main, *args, env=None):
    result = CliRunner().invoke(main, [str(a) for a in args], env=env)
    assert "Traceback" not in result.output + (result.stderr or ""), result.output
    return result


def tables(location) -> set[str]:
    conn = raw_connection(location)
    try:
        return dialect.table_names(conn)
    finally:
        conn.close()


def test_uris_are_kept_whole_and_passwords_hidden():
    uri = "postgresql://ops:s3cret@db.example.org:5433/mer1?sslmode=require"
    assert history_location(uri) == uri                     # not a Path: "//" kept
    assert history_location("postgres:///mer1?host=/run/pg") == "postgres:///mer1?host=/run/pg"
    assert str(history_location("a//b.sqlite")) == "a/b.sqlite"
    assert redact(uri) == "postgresql://ops:***@db.example.org:5433/mer1?sslmode=require"
    assert redact("postgresql:///db?host=/s&password=pw&user=u") == \
        "postgresql:///db?host=/s&password=***&user=u"


def test_an_unreachable_server_is_one_line_without_the_password(sol, tmp_path):
    uri = "postgresql://ops:s3cret@127.0.0.1:1/mer1"
    result = invoke(correct_main, sol, "--out", tmp_path / "out", "--history", uri,
                    "--new-history")
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "s3cret" not in result.stderr
    assert "postgresql://ops:***@127.0.0.1:1/mer1" in lines[0]
    assert "cannot reach the PostgreSQL server" in lines[0]
    assert not (tmp_path / "out").exists()


@pytest.fixture()
def new_database(request):
    """``new_database(name)``: a new, empty PostgreSQL database (dropped after the test)."""
    admin_uri()                         # skipped, saying why, without a server

    def make(name):
        uri = new_postgres_history(name)
        request.addfinalizer(lambda: drop_postgres_history(uri))
        return uri

    return make


def test_the_new_history_rule_on_postgresql(sol, tmp_path, new_database):
    """A missing database is exit 2 even with --new-history (it is created by createdb, not
    by epec); an empty one without --new-history is exit 2 and stays empty; --new-history
    creates the schema; a database holding other tables is refused (SQLite's half of the
    rule: tests/cli/test_correct.py)."""
    missing = with_database(admin_uri(), "epec_no_such_database")
    result = invoke(correct_main, sol, "--out", tmp_path / "o1", "--history", missing,
                    "--new-history")
    assert result.exit_code == 2 and "no such PostgreSQL database" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1

    empty = new_database("empty")
    result = invoke(correct_main, sol, "--out", tmp_path / "o2", "--history", empty)
    assert result.exit_code == 2 and "needs --new-history" in result.stderr, result.stderr
    assert tables(empty) == set() and not (tmp_path / "o2").exists()
    for command in ([history_main, "verify", "--history", empty],
                    [trend_main, "--history", empty, "--out", tmp_path / "trend"]):
        result = invoke(*command)
        assert result.exit_code == 2 and "no EPEC history" in result.stderr
    assert tables(empty) == set()

    result = invoke(correct_main, sol, "--out", tmp_path / "o3", "--history", empty,
                    "--new-history", "--operator", "alice")
    assert result.exit_code == 0, result.stderr
    assert {"observations", "uplinks", "sol_chain", "schema_version"} <= tables(empty)

    foreign = new_database("foreign")
    conn = raw_connection(foreign)
    conn.execute("CREATE TABLE recipes (name TEXT)")
    conn.close()
    result = invoke(correct_main, sol, "--out", tmp_path / "o4", "--history", foreign,
                    "--new-history")
    assert result.exit_code == 2 and "not an EPEC history" in result.stderr
    assert tables(foreign) == {"recipes"}


def test_epec_history_names_the_history_for_every_command(sol, tmp_path, history_uri):
    """The environment variable takes either kind; correct, review --approve, trend and
    verify all use the one it names."""
    env = {"EPEC_HISTORY": str(history_uri)}
    result = invoke(correct_main, sol, "--out", tmp_path / "out", "--new-history",
                    "--operator", "alice", env=env)
    assert result.exit_code == 0, result.stderr
    uplink = tmp_path / "out" / "uplink" / "MER1_sol0698_T1.yaml"
    result = invoke(review_main, uplink, "--approve", "--reviewer", "bob", "--json", env=env)
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)[0]["approval"]["history"] == str(history_uri)
    result = invoke(trend_main, "--out", tmp_path / "trend", "--json", env=env)
    assert result.exit_code == 0, result.output
    result = invoke(history_main, "verify", "--json", env=env)
    out = json.loads(result.stdout)
    assert result.exit_code == 0 and out["intact"] and out["history"] == str(history_uri)
    assert out["entries"] >= 2                          # the sol, then the approval
