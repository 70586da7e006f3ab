"""The history is tamper-evident (issue 13): a hash chain over each sol's rows, with an HMAC
when a key file is configured.

Before issue 13, shifting a stored correction by 10 mm, deleting earlier sols or inserting
an approvals row went unnoticed (``PRAGMA integrity_check`` stayed "ok") and flipped review
outcomes. Each edit here is made with plain SQL, as a person with the file would.
"""

from __future__ import annotations

import json
import shutil
import sqlite3

import pytest
from click.testing import CliRunner

from epec_ground.cli.history import main as history_main
from epec_ground.errors import HistoryError
from epec_ground.history import MIGRATIONS, History
from epec_ground.history import chain as chain_module
from tests.test_history import apply_migrations, make_observation, make_uplink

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
    conn = sqlite3.connect(path)
    for statement in statements:
        conn.execute(statement)
    conn.commit()
    conn.close()


def test_an_untouched_history_verifies(tmp_path):
    code, out = verify(filled_history(tmp_path / "h.sqlite"))
    assert code == 0 and out["intact"] and out["problems"] == []
    assert out["entries"] == len(SOLS) and out["sols_checked"] == len(SOLS)
    conn = sqlite3.connect(tmp_path / "h.sqlite")
    assert conn.execute("PRAGMA integrity_check").fetchone() == ("ok",)


@pytest.mark.parametrize("attack, named", [
    ("UPDATE observations SET corr_x = corr_x + 0.010 WHERE sol = 10 AND left_product_id = "
     "'L0010_0'", "MER1 sol 10: rows changed"),
    ("DELETE FROM observations WHERE sol = 11", "MER1 sol 11: rows changed"),
    ("INSERT INTO approvals (digest, reviewer, approved_utc, approval_path) SELECT digest, "
     "'Mallory', '2026-12-12T00:00:00Z', '/x' FROM uplinks WHERE sol = 12",
     "MER1 sol 12: rows changed"),
    ("INSERT INTO approvals (digest, reviewer, approved_utc, approval_path) VALUES "
     "('sha256:' || hex(randomblob(32)), 'Mallory', 'now', '/x')", "for no recorded uplink"),
])
def test_each_edit_is_named(tmp_path, attack, named):
    path = filled_history(tmp_path / "h.sqlite")
    edit(path, attack)
    code, out = verify(path)
    assert code == 1 and not out["intact"]
    assert any(named in p for p in out["problems"]), out["problems"]


def test_deleting_an_earlier_sol_with_its_chain_entry_breaks_the_links(tmp_path):
    path = filled_history(tmp_path / "h.sqlite")
    edit(path, "DELETE FROM observations WHERE sol = 10", "DELETE FROM uplinks WHERE sol = 10",
         "DELETE FROM sol_chain WHERE sol = 10")
    code, out = verify(path)
    assert code == 1
    assert any("does not follow the entry before it" in p for p in out["problems"])


def test_a_column_another_migration_adds_is_covered(tmp_path):
    """Every column of a sol's rows is hashed, known or not."""
    path = filled_history(tmp_path / "h.sqlite")
    edit(path, "ALTER TABLE observations ADD COLUMN sigma_px REAL")
    with History.open(path) as history:
        history.record_sol("MER1", 13, [make_observation("MER1", 13, 0, (0.9, 0.1, 0.2),
                                                         (0.002, 0.0, 0.0))])
    assert verify(path)[0] == 0
    edit(path, "UPDATE observations SET sigma_px = 0.3 WHERE sol = 13")
    code, out = verify(path)
    assert code == 1 and any("MER1 sol 13" in p for p in out["problems"])


def test_a_recomputed_chain_is_caught_by_the_hmac(tmp_path, monkeypatch):
    """With EPEC_KEY_FILE, every entry carries an HMAC: an edit followed by a chain
    recomputed with the tool's own code (no key) is caught; so is the wrong key."""
    key = tmp_path / "key"
    key.write_bytes(b"0123456789abcdef-mission-key")
    monkeypatch.setenv("EPEC_KEY_FILE", str(key))
    path = filled_history(tmp_path / "h.sqlite")
    code, out = verify(path)
    assert code == 0 and out["signed"]
    edit(path, "UPDATE observations SET corr_x = corr_x + 0.010 WHERE sol = 10")
    conn = sqlite3.connect(path, isolation_level=None)
    conn.execute("DELETE FROM sol_chain")
    for sol in SOLS:                             # the attacker re-chains, without the key
        chain_module.append(conn, "MER1", sol, None, "now")
    conn.close()
    monkeypatch.delenv("EPEC_KEY_FILE")
    assert verify(path)[0] == 0                  # without the key: self-consistent ...
    monkeypatch.setenv("EPEC_KEY_FILE", str(key))
    code, out = verify(path)                     # ... with it: every entry unsigned
    assert code == 1 and sum("not signed" in p for p in out["problems"]) == len(SOLS)
    other = tmp_path / "other-key"
    other.write_bytes(b"another-key-of-16-bytes-or-more")
    path2 = filled_history(tmp_path / "h2.sqlite")
    monkeypatch.setenv("EPEC_KEY_FILE", str(other))
    code, out = verify(path2)
    assert code == 1 and any("HMAC does not match" in p for p in out["problems"])


def test_commands_refuse_a_history_that_fails_for_what_they_rely_on(tmp_path):
    path = filled_history(tmp_path / "h.sqlite")
    edit(path, "UPDATE observations SET corr_z = corr_z + 0.010 WHERE sol = 11")
    with History.open(path) as history:
        history.require_intact([("MER1", 10), ("MER1", 12)])      # not relied on: fine
        with pytest.raises(HistoryError, match="fails its hash chain: MER1 sol 11"):
            history.require_intact([("MER1", 11)])


def test_migration_3_adopts_the_sols_already_recorded(tmp_path):
    path = tmp_path / "v2.sqlite"
    conn = apply_migrations(path, 2)
    conn.close()
    with History.open(path) as history:                          # still version 3 now
        history.record_sol("MER1", 5, [make_observation("MER1", 5, 0, (0.9, 0.1, 0.2),
                                                        (0.002, 0.0, 0.0))])
    path_v2 = tmp_path / "v2b.sqlite"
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


def test_the_migration_5_tables_are_covered(tmp_path):
    """The camera models an observation names (content-addressed, no sol of their own) and
    the calibrations recorded (first_sol..last_sol) are rows of the chain too: the camera
    model a calibration would be fitted with, edited, is named at every sol that uses it."""
    import dataclasses

    from epec_ground.history import CalibrationRecord

    path = tmp_path / "h.sqlite"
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
    shutil.copy(path, tmp_path / "g.sqlite")
    edit(path, "UPDATE camera_models SET model_json = '{\"c\": [0.0, 0.0, 0.01]}' "
               "WHERE sha256 = '" + "1" * 64 + "'")
    code, out = verify(path)
    assert code == 1
    assert {p.split(":")[0] for p in out["problems"]} == {f"MER1 sol {s}" for s in SOLS}
    edit(tmp_path / "g.sqlite", "UPDATE calibrations SET usable = 0")
    code, out = verify(tmp_path / "g.sqlite")
    assert code == 1 and out["problems"] == [
        "MER1 sol 12: rows changed, deleted or inserted since they were recorded"]


def test_a_record_committed_during_a_verify_does_not_look_like_an_edit(tmp_path, monkeypatch):
    """``chain.verify`` reads one snapshot: another process recording a sol between its read
    of the chain and its read of that sol's rows (two epec-correct on one history) is not
    taken for tampering (it was, about one CI run in ten, in the concurrency test)."""
    path = filled_history(tmp_path / "h.sqlite")
    original = chain_module.rows_sha256
    writes = []

    def rows_then_a_writer(conn, vehicle, sol, tables=None):
        if not writes:                  # the other process commits sol 11 again, mid-verify
            writes.append(sol)          # (its own chain entry calls this function too)
            with History.open(path) as other:
                other.record_sol("MER1", 11, [make_observation(
                    "MER1", 11, 7, (0.95, 0.1, 0.2), (0.001, 0.0, 0.001))],
                    [make_uplink(11, digest_char="d")])
        return original(conn, vehicle, sol, tables)

    monkeypatch.setattr(chain_module, "rows_sha256", rows_then_a_writer)
    with History.open(path) as history:
        problems, summary = history.verify_chain()
    assert writes and problems == [] and summary["entries"] == len(SOLS)
    monkeypatch.setattr(chain_module, "rows_sha256", original)
    code, out = verify(path)                  # the new record is in the chain afterwards
    assert code == 0 and out["entries"] == len(SOLS) + 1


def test_rows_of_a_sol_without_a_chain_entry_are_named(tmp_path):
    """A sol written with plain SQL and no chain entry (issue 26 item 3): ``verify`` and
    ``require_intact`` name it, an untouched neighbour sol still passes, and a sol that has
    neither rows nor an entry is no problem."""
    path = filled_history(tmp_path / "h.sqlite")
    columns = [row[1] for row in sqlite3.connect(path).execute(
        "PRAGMA table_info(observations)") if row[1] != "id"]
    copied = ", ".join("13" if c == "sol" else f"'F{c}'" if c == "left_product_id" else c
                       for c in columns)
    edit(path, f"INSERT INTO observations ({', '.join(columns)}) SELECT {copied} "
               "FROM observations WHERE sol = 12 LIMIT 1")
    code, out = verify(path)
    assert code == 1 and out["problems"] == [
        "MER1 sol 13: rows not in the chain (written outside epec)"]
    with History.open(path) as history:
        history.require_intact([("MER1", 12), ("MER1", 14)])     # intact, and empty
        with pytest.raises(HistoryError, match="MER1 sol 13: rows not in the chain"):
            history.require_intact([("MER1", 13)])
