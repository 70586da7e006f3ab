"""The history is tamper-evident (issue 13): a hash chain over each sol's rows, with an HMAC
when a key file is configured.

Before issue 13, shifting a stored correction by 10 mm, deleting earlier sols or inserting
an approvals row went unnoticed (``PRAGMA integrity_check`` stayed "ok") and flipped review
outcomes. Each edit here is made with plain SQL, as a person with the file would (or with
the database's login, on PostgreSQL: every test runs on both backends, issue 25).
"""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from epec_ground.base.errors import HistoryError
from epec_ground.cli.history import main as history_main
from epec_ground.history import MIGRATIONS, History
from epec_ground.history import chain as chain_module
from tests.history.test_store import apply_migrations, make_observation, make_uplink
from tests.historydb import backend_of, copy_history, raw_connection

SOLS = (10, 11, 12)


def filled_history(path):
    with History.open(path) as history:
        for sol in SOLS:
            history.record_sol("MER1", sol, [
                make_observation("MER1", sol, i, (0.9 + 0.01 * i, 0.1, 0.2), (0.002, 0.0, 0.001))
                for i in range(3)], [make_uplink(sol, digest_char="abc"[sol - 10])])
    return path


def verify(path) -> tuple[int, dict]:
    result = CliRunner().invoke(history_main, ["verify", "--history", str(path), "--json"])
    return result.exit_code, json.loads(result.stdout)


def edit(path, *statements):
    """Plain SQL on the database, in one transaction, behind epec's back."""
    conn = raw_connection(path)
    conn.execute("BEGIN")
    for statement in statements:
        conn.execute(statement)
    conn.execute("COMMIT")
    conn.close()


def test_an_untouched_history_verifies(history_uri):
    code, out = verify(filled_history(history_uri))
    assert code == 0 and out["intact"] and out["problems"] == []
    assert out["entries"] == len(SOLS) and out["sols_checked"] == len(SOLS)
    if backend_of(history_uri) == "sqlite":
        conn = raw_connection(history_uri)
        assert conn.execute("PRAGMA integrity_check").fetchone() == ("ok",)


@pytest.mark.parametrize("attack, named", [
    ("UPDATE observations SET corr_x = corr_x + 0.010 WHERE sol = 10 AND left_product_id = "
     "'L0010_0'", "MER1 sol 10: rows changed"),
    ("DELETE FROM observations WHERE sol = 11", "MER1 sol 11: rows changed"),
    ("INSERT INTO approvals (digest, reviewer, approved_utc, approval_path) SELECT digest, "
     "'Mallory', '2026-12-12T00:00:00Z', '/x' FROM uplinks WHERE sol = 12",
     "MER1 sol 12: rows changed"),
    ("INSERT INTO approvals (digest, reviewer, approved_utc, approval_path) VALUES "
     "('sha256:' || 'feedface', 'Mallory', 'now', '/x')", "for no recorded uplink"),
])
def test_each_edit_is_named(history_uri, attack, named):
    path = filled_history(history_uri)
    edit(path, attack)
    code, out = verify(path)
    assert code == 1 and not out["intact"]
    assert any(named in p for p in out["problems"]), out["problems"]


def test_deleting_an_earlier_sol_with_its_chain_entry_breaks_the_links(history_uri):
    path = filled_history(history_uri)
    edit(path, "DELETE FROM observations WHERE sol = 10", "DELETE FROM uplinks WHERE sol = 10",
         "DELETE FROM sol_chain WHERE sol = 10")
    code, out = verify(path)
    assert code == 1
    assert any("does not follow the entry before it" in p for p in out["problems"])


def test_a_column_another_migration_adds_is_covered(history_uri):
    """Every column of a sol's rows is hashed, known or not."""
    path = filled_history(history_uri)
    edit(path, "ALTER TABLE observations ADD COLUMN sigma_px REAL")
    with History.open(path) as history:
        history.record_sol("MER1", 13, [make_observation("MER1", 13, 0, (0.9, 0.1, 0.2),
                                                         (0.002, 0.0, 0.0))])
    assert verify(path)[0] == 0
    edit(path, "UPDATE observations SET sigma_px = 0.3 WHERE sol = 13")
    code, out = verify(path)
    assert code == 1 and any("MER1 sol 13" in p for p in out["problems"])


def test_a_recomputed_chain_is_caught_by_the_hmac(new_history, tmp_path, monkeypatch):
    """With EPEC_KEY_FILE, every entry carries an HMAC: an edit followed by a chain
    recomputed with the tool's own code (no key) is caught; so is the wrong key."""
    key = tmp_path / "key"
    key.write_bytes(b"0123456789abcdef-mission-key")
    monkeypatch.setenv("EPEC_KEY_FILE", str(key))
    path = filled_history(new_history("h.sqlite"))
    code, out = verify(path)
    assert code == 0 and out["signed"]
    edit(path, "UPDATE observations SET corr_x = corr_x + 0.010 WHERE sol = 10")
    conn = raw_connection(path)
    conn.execute("BEGIN")
    conn.execute("DELETE FROM sol_chain")
    for sol in SOLS:                             # the attacker re-chains, without the key
        chain_module.append(conn, "MER1", sol, None, "now")
    conn.execute("COMMIT")
    conn.close()
    monkeypatch.delenv("EPEC_KEY_FILE")
    assert verify(path)[0] == 0                  # without the key: self-consistent ...
    monkeypatch.setenv("EPEC_KEY_FILE", str(key))
    code, out = verify(path)                     # ... with it: every entry unsigned
    assert code == 1 and sum("not signed" in p for p in out["problems"]) == len(SOLS)
    other = tmp_path / "other-key"
    other.write_bytes(b"another-key-of-16-bytes-or-more")
    path2 = filled_history(new_history("h2.sqlite"))
    monkeypatch.setenv("EPEC_KEY_FILE", str(other))
    code, out = verify(path2)
    assert code == 1 and any("HMAC does not match" in p for p in out["problems"])


def test_a_signed_chain_is_not_extended_without_the_key(new_history, tmp_path, monkeypatch):
    """A run without EPEC_KEY_FILE appended unsigned entries to a signed history: every
    keyed reader then found it forged while keyless ones called it intact. Refused, and
    the history stays as it was."""
    key = tmp_path / "key"
    key.write_bytes(b"0123456789abcdef-mission-key")
    monkeypatch.setenv("EPEC_KEY_FILE", str(key))
    path = filled_history(new_history("h.sqlite"))
    monkeypatch.delenv("EPEC_KEY_FILE")
    with History.open(path) as history:
        with pytest.raises(HistoryError, match="signed .*EPEC_KEY_FILE"):
            history.refuse_unsigned_writes()
        with pytest.raises(HistoryError, match="signed"):
            history.record_sol("MER1", 20, [make_observation("MER1", 20, 0, (0.9, 0.1, 0.2),
                                                             (0.002, 0.0, 0.001))])
    monkeypatch.setenv("EPEC_KEY_FILE", str(key))
    code, out = verify(path)
    assert code == 0 and out["signed"], out


def test_commands_refuse_a_history_that_fails_for_what_they_rely_on(history_uri):
    path = filled_history(history_uri)
    edit(path, "UPDATE observations SET corr_z = corr_z + 0.010 WHERE sol = 11")
    with History.open(path) as history:
        history.require_intact([("MER1", 10), ("MER1", 12)])      # not relied on: fine
        with pytest.raises(HistoryError, match="fails its hash chain: MER1 sol 11"):
            history.require_intact([("MER1", 11)])


def test_migration_3_adopts_the_sols_already_recorded(new_history):
    path = new_history("v2.sqlite")
    conn = apply_migrations(path, 2)
    conn.close()
    with History.open(path) as history:                          # still version 3 now
        history.record_sol("MER1", 5, [make_observation("MER1", 5, 0, (0.9, 0.1, 0.2),
                                                        (0.002, 0.0, 0.0))])
    path_v2 = new_history("v2b.sqlite")
    conn = apply_migrations(path_v2, 2)
    conn.execute(
        "INSERT INTO observations (vehicle, sol, left_product_id, right_product_id, status, "
        "reasons_json, joints_json, kin_x, kin_y, kin_z, source_dir, recorded_utc) VALUES "
        "('MER1', 3, 'L', 'R', 'rejected', '[]', '[0,0,0,0,0]', 0.9, 0.1, 0.2, '/d', 'then')")
    conn.close()
    assert MIGRATIONS[2].version == 3
    with History.open(path_v2) as history:
        problems, summary = history.verify_chain()
    assert problems == [] and summary["entries"] == 1


def test_the_migration_5_tables_are_covered(history_uri, tmp_path):
    """The camera models an observation names (content-addressed, no sol of their own) and
    the calibrations recorded (first_sol..last_sol) are rows of the chain too: the camera
    model a calibration would be fitted with, edited, is named at every sol that uses it."""
    import dataclasses

    from epec_ground.history import CalibrationRecord

    path = history_uri
    with History.open(path) as history:
        for sol in SOLS:
            observations = [dataclasses.replace(
                make_observation("MER1", sol, i, (0.9 + 0.01 * i, 0.1, 0.2), (0.002, 0, 0)),
                left_camera_sha256="1" * 64, right_camera_sha256="2" * 64) for i in range(2)]
            history.record_sol("MER1", sol, observations,
                               camera_models={"1" * 64: {"c": [0.0, 0.0, 0.0]},
                                              "2" * 64: {"c": [0.1, 0.0, 0.0]}})
        history.record_calibration(CalibrationRecord(
            calibration_id="cal-1", vehicle="MER1", first_sol=10, last_sol=12,
            observations=6, usable=1, path="/cal/MER1.yaml", sha256="c" * 64,
            fit_rms_px=0.05, heldout_rms_px=0.06, heldout_error_m=3e-4, condition_number=9.0))
    assert verify(path)[0] == 0
    other = copy_history(path, tmp_path / "g.sqlite")
    edit(path, "UPDATE camera_models SET model_json = '{\"c\": [0.0, 0.0, 0.01]}' "
               "WHERE sha256 = '" + "1" * 64 + "'")
    code, out = verify(path)
    assert code == 1
    assert {p.split(":")[0] for p in out["problems"]} == {f"MER1 sol {s}" for s in SOLS}
    edit(other, "UPDATE calibrations SET usable = 0")
    code, out = verify(other)
    assert code == 1 and out["problems"] == [
        "MER1 sol 12: rows changed, deleted or inserted since they were recorded"]


def test_a_record_committed_during_a_verify_does_not_look_like_an_edit(history_uri,
                                                                      monkeypatch):
    """``chain.verify`` reads one snapshot: another process recording a sol between its read
    of the chain and its read of that sol's rows (two epec-correct on one history) is not
    taken for tampering (it was, about one CI run in ten, in the concurrency test)."""
    path = filled_history(history_uri)
    original = chain_module.rows_sha256_many
    writes = []

    def rows_then_a_writer(conn, sols, tables=None):
        sols = list(sols)
        if not writes:                  # the other process commits sol 11 again, mid-verify
            writes.append(sols)         # (its own chain entry calls this function too)
            with History.open(path) as other:
                other.record_sol("MER1", 11, [make_observation(
                    "MER1", 11, 7, (0.95, 0.1, 0.2), (0.001, 0.0, 0.001))],
                    [make_uplink(11, digest_char="d")])
        return original(conn, sols, tables)

    monkeypatch.setattr(chain_module, "rows_sha256_many", rows_then_a_writer)
    with History.open(path) as history:
        problems, summary = history.verify_chain()
    assert writes and problems == [] and summary["entries"] == len(SOLS)
    monkeypatch.setattr(chain_module, "rows_sha256_many", original)
    code, out = verify(path)                  # the new record is in the chain afterwards
    assert code == 0 and out["entries"] == len(SOLS) + 1


def test_many_sols_hash_as_each_sol_alone(history_uri):
    """``rows_sha256_many`` (one statement per table for many sols, issue 25) gives every
    sol's ``rows_sha256``, with every kind of table: by sol, by digest (approvals), by
    reference (camera models), by last sol (calibrations), and sols without rows."""
    import dataclasses

    from epec_ground.history import CalibrationRecord

    with History.open(history_uri) as history:
        for sol in (*SOLS, 13):
            observations = [dataclasses.replace(
                make_observation("MER1" if sol != 13 else "MER2", sol, i,
                                 (0.9 + 0.01 * i, 0.1, 0.2), (0.002, 0, 0)),
                left_camera_sha256="1" * 64 if i else None,
                right_camera_sha256="2" * 64) for i in range(2)]
            history.record_sol("MER1" if sol != 13 else "MER2", sol, observations,
                               [make_uplink(sol, digest_char="abcd"[sol - 10])]
                               if sol != 13 else [],
                               camera_models={"1" * 64: {"c": [0.0, 0.0, 0.0]},
                                              "2" * 64: {"c": [0.1, 0.0, 0.0]}})
        history.record_approval(make_uplink(11, digest_char="b").digest, "ops",
                                "2026-12-12T10:00:00Z", "/a.approval.yaml")
        history.record_calibration(CalibrationRecord(
            calibration_id="cal-1", vehicle="MER1", first_sol=10, last_sol=12,
            observations=6, usable=1, path="/cal/MER1.yaml", sha256="c" * 64,
            fit_rms_px=0.05, heldout_rms_px=0.06, heldout_error_m=3e-4, condition_number=9.0))
        conn = history._conn
        sols = [("MER1", s) for s in (*SOLS, 99)] + [("MER2", 13), ("MER2", 10)]
        many = chain_module.rows_sha256_many(conn, sols)
        assert many == {key: chain_module.rows_sha256(conn, *key) for key in sols}
        assert len(set(many.values())) == len(sols) - 1           # the two empty sols agree
        assert many[("MER1", 99)] == chain_module.EMPTY_ROWS_SHA256


def test_the_same_rows_hash_the_same_on_both_backends(tmp_path, monkeypatch):
    """Issue 25: the chain's per-row text is SQLite's expression on both backends (on
    PostgreSQL it is evaluated over the values the server returns), so one mission recorded
    in each gives the same rows digests and chain hashes, entry for entry: an SQLite history
    and its PostgreSQL twin verify each other's head hash."""
    import dataclasses

    from epec_ground.history import CalibrationRecord, schema, store
    from tests.historydb import drop_postgres_history, new_postgres_history

    monkeypatch.setattr(store, "now_utc", lambda: "2026-12-24T00:00:00Z")
    monkeypatch.setattr(schema, "now_utc", lambda: "2026-12-24T00:00:00Z")
    uri = new_postgres_history("twin")
    heads = {}
    try:
        for location in (tmp_path / "twin.sqlite", uri):
            with History.open(location) as history:
                for sol in SOLS:
                    observations = [dataclasses.replace(
                        make_observation("MER1", sol, i, (0.9 + 0.01 * i, 0.1 / 3, 0.2),
                                         (0.002, -1e-17, 1 / 3), "accepted" if i else "rejected",
                                         target_id="T'1"),
                        left_camera_sha256="1" * 64, sclk_s=1.5e8 + 0.1 * i) for i in range(4)]
                    history.record_sol("MER1", sol, observations,
                                       [make_uplink(sol, digest_char="abc"[sol - 10])],
                                       camera_models={"1" * 64: {"c": [0.1, 2.5e-300, 0]}})
                history.record_approval(make_uplink(11, digest_char="b").digest, "ops",
                                        "2026-12-24T01:00:00Z", "/a.approval.yaml")
                history.record_calibration(CalibrationRecord(
                    calibration_id="cal-1", vehicle="MER1", first_sol=10, last_sol=12,
                    observations=6, usable=True, path="/cal/é.yaml", sha256="c" * 64,
                    fit_rms_px=0.05, heldout_rms_px=None, heldout_error_m=3e-4,
                    condition_number=1e12))
                heads[history.backend] = raw_chain(location)
                assert history.verify_chain()[0] == []
    finally:
        drop_postgres_history(uri)
    assert heads["sqlite"] == heads["postgresql"] and len(heads["sqlite"]) == len(SOLS) + 2


def raw_chain(location):
    conn = raw_connection(location)
    try:
        return conn.execute("SELECT vehicle, sol, rows_sha256, chain_sha256 FROM sol_chain "
                            "ORDER BY seq").fetchall()
    finally:
        conn.close()


@settings(max_examples=150, deadline=None)
@given(rows=st.lists(st.tuples(
    st.one_of(st.none(), st.floats(allow_nan=False, width=64), st.integers(-2**40, 2**40)),
    st.one_of(st.none(), st.integers(-2**62, 2**62)),
    st.one_of(st.none(), st.text(st.characters(blacklist_categories=("Cs",)), max_size=12)),
    st.one_of(st.none(), st.binary(max_size=6))), min_size=1, max_size=20))
def test_rows_render_in_python_as_sqlite_renders_them(rows):
    """What PostgreSQL returns (REAL as floats, INTEGER as ints, TEXT as str, BYTEA as
    bytes) rendered by ``dialect.render_rows`` is the text SQLite's expression gives for the
    same values stored in SQLite (its affinities: an integer in a REAL column is a real);
    the chain renders SQLite's rows this way too (``dialect.row_texts``), so this is what
    keeps an existing SQLite history's hashes."""
    import sqlite3

    from epec_ground.history import dialect

    columns = ["a_m", "b", "c", "d"]
    conn = sqlite3.connect(":memory:")
    conn.execute("CREATE TABLE t (a_m REAL, b INTEGER, c TEXT, d BLOB)")
    conn.executemany("INSERT INTO t VALUES (?, ?, ?, ?)", rows)
    expected = [r[0] for r in conn.execute(
        f"SELECT {chain_module._row_text_sql(columns)} FROM t ORDER BY rowid")]
    assert dialect.row_texts(conn, "t", columns, chain_module._row_text_sql(columns),
                             "ORDER BY rowid", ()) == expected
    stored = conn.execute("SELECT a_m, b, c, d FROM t ORDER BY rowid").fetchall()
    assert dialect.render_rows(columns, stored) == expected


#: The head hash of :func:`test_the_chain_of_a_fixed_history_is_unchanged`'s history as the
#: software before issue 25 computed it (SQLite evaluating the row-text expression itself):
#: f2d7ed6d...; since the command ledger (migration 6) the same history also holds its
#: commands, their events and the approval's configuration, all chained: this head, the
#: same on both backends.
GOLDEN_HEAD = "7197a00dd93a339dc6b7dae057a6cc9798f76fc131048d4fcd76553ca3917dfb"


def test_the_chain_of_a_fixed_history_is_unchanged(history_uri, monkeypatch):
    """Byte-identical hashes (issue 25): a fixed history, recorded now on either backend,
    has the head hash the SQLite-only software gave it, so every existing SQLite history
    verifies as it did and a PostgreSQL twin chains the same."""
    import numpy as np

    from epec_ground.history import schema, store
    from tests.history.test_store import fill

    monkeypatch.setattr(store, "now_utc", lambda: "2026-12-24T00:00:00Z")
    monkeypatch.setattr(schema, "now_utc", lambda: "2026-12-24T00:00:00Z")
    with History.open(history_uri) as history:
        fill(history, np.random.default_rng(5), vehicles=("MER1",), sols=3, per_sol=6)
        history.record_sol("MER1", 2, [], [make_uplink(2)])
        history.record_approval(make_uplink(2).digest, "o'brien", "2026-12-12T10:00:00Z",
                                "/a.yaml")
        problems, summary = history.verify_chain()
    assert problems == [] and summary["head"] == GOLDEN_HEAD


def test_rows_of_a_sol_without_a_chain_entry_are_named(history_uri):
    """A sol whose rows have no chain entry (issue 26 item 3: written behind epec's back;
    here the newest entry deleted, its rows kept): ``verify`` and ``require_intact`` name
    it, the sols before still pass, and a sol with neither rows nor an entry is none."""
    path = filled_history(history_uri)
    edit(path, "DELETE FROM sol_chain WHERE sol = 12")
    code, out = verify(path)
    assert code == 1 and out["problems"] == [
        "MER1 sol 12: rows not in the chain (written outside epec)"]
    with History.open(path) as history:
        history.require_intact([("MER1", 11), ("MER1", 14)])     # intact, and empty
        with pytest.raises(HistoryError, match="MER1 sol 12: rows not in the chain"):
            history.require_intact([("MER1", 12)])
