"""The command ledger in the history (``epec_ground/history/ledger.py``, migration 6)."""

from __future__ import annotations

import dataclasses
import multiprocessing
import sqlite3

import pytest

from epec_ground.config import LIMITS, EpecConfig, compare_limits, limit_value, with_limits_of
from epec_ground.history import (
    LATEST_VERSION,
    MIGRATIONS,
    History,
    UplinkRecord,
    VerificationRecord,
)
from epec_ground.history.ledger import LedgerRefusal


def uplink(sol=10, target="T1", char="a", vehicle="MER1") -> UplinkRecord:
    return UplinkRecord(vehicle=vehicle, sol=sol, target_id=target,
                        path=f"/out/{vehicle}_sol{sol:04d}_{target}.yaml",
                        digest="sha256:" + char * 64, tool="MB",
                        joints_rad=(0.1, -0.2, 0.3, -0.4, 0.5), position_m=(0.9, 0.0, 0.2),
                        approach=(0.0, 0.0, 1.0), designated_position_m=(0.898, 0.0, 0.199),
                        correction_m=(0.002, 0.0, 0.001), source="fresh")


def states(history) -> dict[str, tuple[str, str | None]]:
    return {c.digest[7:8]: (c.state, c.superseded_by and c.superseded_by[7:8])
            for c in history.commands()}


def test_a_later_run_supersedes_and_a_rerun_of_the_same_command_is_idempotent(history_uri):
    with History.open(history_uri) as history:
        history.record_sol("MER1", 10, [], [uplink(char="a"), uplink(target="T2", char="b")],
                           prepared_by="alice")
        history.record_approval("sha256:" + "a" * 64, "bob", "2026-12-24T08:00:00Z", "/a")
        moved = history.record_sol("MER1", 10, [], [uplink(char="c")], prepared_by="carol")
        assert [(s.digest[7], s.successor[7], s.state_before, s.voided)
                for s in moved.superseded] == [("a", "c", "approved", (("bob", "/a"),))]
        assert "approval voided: bob (/a)" in moved.lines()[0]
        assert states(history) == {"a": ("superseded", "c"), "b": ("prepared", None),
                                   "c": ("prepared", None)}
        assert history.record_sol("MER1", 10, [], [uplink(char="c")]).lines() == []
        # the earlier command issued again: current again, its approval stays void
        back = history.record_sol("MER1", 10, [], [uplink(char="a")])
        assert back.reissued == [("T1", "sha256:" + "a" * 64)]
        assert states(history)["a"] == ("prepared", None)
        assert states(history)["c"] == ("superseded", "a")
        assert history.command("sha256:" + "a" * 64).approved_by == ()   # void: not listed
        assert "void: bob" in history.command_events("sha256:" + "a" * 64)[-1].detail
        assert history.commands(state="superseded")[0].approved_by == ()
        # another sol of the same target is another command, never superseded by this one
        history.record_sol("MER1", 11, [], [uplink(sol=11, char="d")])
        assert states(history)["a"] == ("prepared", None)
        assert [c.sol for c in history.commands()][:1] == [11]   # newest first
        assert history.verify_chain()[0] == []


def test_transitions_and_their_refusals(history_uri):
    a = "sha256:" + "a" * 64
    with History.open(history_uri) as history:
        history.record_sol("MER1", 10, [], [uplink(char="a")], prepared_by="alice")
        with pytest.raises(LedgerRefusal, match="is prepared: only an approved command"):
            history.move_command(a, "uplinked", "ops")
        history.record_approval(a, "bob", "2026-12-24T08:00:00Z", "/a", config_sha256="f" * 64)
        history.record_approval(a, "bob", "2026-12-24T08:00:00Z", "/a")     # idempotent
        with pytest.raises(LedgerRefusal, match="is approved: only a prepared command"):
            history.record_approval(a, "dave", "2026-12-24T08:01:00Z", "/a")  # SPEC §5
        assert history.command(a).approved_by == ("bob",)
        history.move_command(a, "uplinked", "ops")
        with pytest.raises(LedgerRefusal, match="is uplinked"):
            history.record_approval(a, "erin", "2026-12-24T08:02:00Z", "/a")
        assert [a.reviewer for a in history.approvals(a)] == ["bob"]   # both rolled back
        history.move_command(a, "revoked", "ops", "arm fault")
        with pytest.raises(LedgerRefusal, match="is revoked"):
            history.move_command(a, "uplinked", "ops")
        events = history.command_events(a)
        assert [e.event for e in events] == ["prepared", "approved", "uplinked", "revoked"]
        assert "f" * 64 in events[1].detail and events[-1].detail == "arm fault"
        # a revoked command issued again unchanged stays revoked
        again = history.record_sol("MER1", 10, [], [uplink(char="a")])
        assert again.revoked_again and history.command_state(a) == ("revoked", None)
        history.record_sol("MER1", 10, [], [uplink(char="b")])
        with pytest.raises(LedgerRefusal, match="is revoked"):
            history.move_command(a, "revoked", "ops")
        assert history.verify_chain()[0] == []


def test_a_verification_executes_and_verifies_the_command_of_an_earlier_sol(history_uri):
    a = "sha256:" + "a" * 64
    with History.open(history_uri) as history:
        history.record_sol("MER1", 10, [], [uplink(char="a")])
        verification = VerificationRecord("MER1", 12, "T1", a, (0.9, 0.0, 0.2),
                                          (0.9, 0.0, 0.2003), (0.0, 0.0, 3e-4), 3e-4)
        moved = history.record_sol("MER1", 12, [], verifications=[verification])
        assert moved.touched_sols == {("MER1", 10)}
        entry = history.command(a)
        assert entry.state == "verified" and entry.verified_error_m == pytest.approx(3e-4)
        history.record_sol("MER1", 12, [], verifications=[verification])   # rerun
        assert [e.event for e in history.command_events(a)] == ["prepared", "executed",
                                                                "verified"]
        assert history.verify_chain()[0] == []


def test_a_command_never_written_is_forgotten_and_its_predecessor_restored(history_uri):
    with History.open(history_uri) as history:
        history.record_sol("MER1", 10, [], [uplink(char="a")])
        history.record_approval("sha256:" + "a" * 64, "bob", "2026-12-24T08:00:00Z", "/a")
        history.record_sol("MER1", 10, [], [uplink(char="b")], pending=True)
        history._conn.execute("BEGIN")           # the run that wrote it is gone
        history._conn.execute("UPDATE uplinks SET writer = ? WHERE state = 'pending'",
                              (f"{__import__('socket').gethostname()}:999999999",))
        history._conn.execute("COMMIT")
        assert history.reconcile_pending() == {"sha256:" + "b" * 64: "removed"}
        assert states(history) == {"a": ("approved", None)}
        assert history.command_events("sha256:" + "a" * 64)[-1].event == "restored"
        assert history.verify_chain()[0] == []


def test_a_ledger_row_edited_outside_epec_breaks_the_chain(tmp_path):
    path = tmp_path / "h.sqlite"
    with History.open(path) as history:
        history.record_sol("MER1", 10, [], [uplink(char="a")])
        history.record_approval("sha256:" + "a" * 64, "bob", "2026-12-24T08:00:00Z", "/a")
    conn = sqlite3.connect(path)
    conn.execute("UPDATE commands SET state = 'uplinked'")
    conn.execute("INSERT INTO command_events (digest, utc, event, by_name, detail) VALUES "
                 "(?, 'now', 'uplinked', 'mallory', '')", ("sha256:" + "a" * 64,))
    conn.commit()
    conn.close()
    with History.open(path) as history:
        problems, _summary = history.verify_chain()
    assert problems == ["MER1 sol 10: rows changed, deleted or inserted since they were "
                        "recorded"]


def _one_run(path, char, barrier):
    barrier.wait()
    with History.open(path, timeout_s=30) as history:
        history.record_sol("MER1", 10, [], [uplink(char=char), uplink(target="T2",
                                                                       char=char.upper())],
                           prepared_by=char)


def test_concurrent_runs_of_one_sol_leave_exactly_one_current_command(history_uri):
    path = history_uri
    History.open(path).close()
    runs = "abcd"
    context = multiprocessing.get_context("fork")
    barrier = context.Barrier(len(runs))
    processes = [context.Process(target=_one_run, args=(path, c, barrier)) for c in runs]
    for p in processes:
        p.start()
    for p in processes:
        p.join(60)
        assert p.exitcode == 0
    with History.open(path) as history:
        commands = history.commands()
        assert len(commands) == 8
        current = [c for c in commands if c.state == "prepared"]
        assert sorted(c.target_id for c in current) == ["T1", "T2"]
        successors = {c.digest: c.superseded_by for c in commands}
        # each superseded one names the next: one chain per target ending at the current one
        for target in ("T1", "T2"):
            mine = [c for c in commands if c.target_id == target]
            tail = [c.digest for c in mine if c.state == "prepared"][0]
            assert sum(1 for c in mine if successors[c.digest] is None) == 1
            assert sum(1 for c in mine if successors[c.digest] == tail) == 1
        assert history.verify_chain()[0] == []


def test_migration_6_adopts_the_uplinks_already_recorded(tmp_path):
    path = tmp_path / "old.sqlite"
    conn = sqlite3.connect(str(path), isolation_level=None)
    History._migrate(conn, path, "grid", migrations=MIGRATIONS[:4])    # up to 5
    conn.close()
    with History(sqlite3.connect(str(path), isolation_level=None), path, 5.0, "grid") as old:
        # an older release: no ledger, two runs of sol 10, an approval of the first
        old._conn.execute("BEGIN")
        from epec_ground.history import chain, records, store

        for record in (uplink(char="a"), uplink(char="b"), uplink(sol=11, char="c")):
            old._conn.execute(store._UPLINK_UPSERT,
                              {**records.to_row(record), "recorded_utc": "then"})
        old._conn.execute("INSERT INTO approvals (digest, reviewer, approved_utc, "
                          "approval_path) VALUES (?, 'bob', 'then', '/a')",
                          ("sha256:" + "a" * 64,))
        for sol in (10, 11):
            chain.append(old._conn, "MER1", sol, None, "then")
        old._conn.execute("COMMIT")
    with History.open(path) as history:
        assert history.version == LATEST_VERSION
        assert states(history) == {"a": ("superseded", "b"), "b": ("prepared", None),
                                   "c": ("prepared", None)}
        assert history.verify_chain()[0] == []


def test_the_limits_table_names_real_keys_and_directions():
    config = EpecConfig()
    for key, looser in LIMITS.items():
        assert looser in ("higher", "lower")
        section, _, name = key.partition(".")
        assert name in type(getattr(config, section)).model_fields, key
        value = limit_value(config, key)
        if value is None:      # unset by default (the vehicle's placement requirement)
            assert key == "checks.max_placement_p95_m"
            continue
        step = (1 if isinstance(value, int) else value * 0.5 or 0.1)
        moved = value + step if looser == "higher" else value - step
        given = config.model_copy(update={section: getattr(config, section).model_copy(
            update={name: moved})})
        (change,) = compare_limits(config, given)
        assert change.key == key and change.change == "looser"
        assert compare_limits(config, with_limits_of(given, config, [key])) == []
    tighter = config.model_copy(update={"checks": config.checks.model_copy(
        update={"max_ray_gap_m": 0.001, "vicinity_min_neighbours": 2})})
    assert [(c.key, c.change) for c in compare_limits(config, tighter)] == [
        ("checks.max_ray_gap_m", "tighter"), ("checks.vicinity_min_neighbours", "tighter")]
    assert dataclasses.is_dataclass(compare_limits(config, tighter)[0])
    # an unset placement limit is the loosest: setting one tightens, unsetting one loosens
    mission = config.model_copy(update={"checks": config.checks.model_copy(
        update={"max_placement_p95_m": 0.008})})
    assert [(c.key, c.change) for c in compare_limits(config, mission)] == [
        ("checks.max_placement_p95_m", "tighter")]
    assert [(c.key, c.change) for c in compare_limits(mission, config)] == [
        ("checks.max_placement_p95_m", "looser")]
