"""Command integrity, round three (issue 26): what a forger with file access and no key,
and an odd file system, still got through. Each test is the attack, run with the tool's own
code, and failed on the code before issue 26; the docstring says what it printed then.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import sqlite3
import subprocess
from pathlib import Path

import pytest
from click.testing import CliRunner

from epec_ground.base import fileio
from epec_ground.base.errors import HistoryError, InputError
from epec_ground.history import History
from epec_ground.uplink import read_uplink
from tests.e2e.test_hardening import GOOD_TARGET, Run, assert_no_traceback, render_mission

#: The simulated rover's placement radius is a few mm (tests/conftest.py): every run here
#: states the limit it is judged under instead of relying on the environment.
CONFIG_TEXT = "schema: epec-config/1\nchecks:\n  max_placement_p95_m: 0.05\n"


@pytest.fixture(scope="session")
def mission(tmp_path_factory):
    return render_mission(tmp_path_factory.getbasetemp())


@pytest.fixture()
def config(tmp_path) -> Path:
    path = tmp_path / "config.yaml"
    path.write_text(CONFIG_TEXT, encoding="utf-8")
    return path


def correct(*args, new_history: bool = True) -> Run:
    """``epec-correct`` in process (an exception escaping would fail the test)."""
    from epec_ground.cli.correct import main

    argv = [str(a) for a in args] + (["--new-history"] if new_history else [])
    result = CliRunner().invoke(main, argv, catch_exceptions=False)
    return Run(result.exit_code, result.stdout, result.stderr)


def review(*args) -> Run:
    from epec_ground.cli.review import main

    result = CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)
    return Run(result.exit_code, result.stdout, result.stderr)


def lines(run: Run) -> list[str]:
    return [line for line in run.stderr.splitlines() if line.strip()]


def uplinks(out: Path) -> list[Path]:
    return sorted((out / "uplink").glob("*.yaml"))


# --- 2, 3: the hash chain covers every sol a query reads ------------------------------------


def _delete_sol_rows(history: Path, sol: int) -> None:
    """What a forger with the file and no key does: the sol's rows go, its chain stays."""
    conn = sqlite3.connect(history)
    with conn:
        conn.execute("DELETE FROM observations WHERE sol = ?", (sol,))
        conn.execute("DELETE FROM uplinks WHERE sol = ?", (sol,))
    conn.close()


def test_deleting_the_neighbours_of_an_uplink_fails_its_review(mission, tmp_path, config):
    """Item 2. Before: with sol 100's rows deleted, ``epec-history verify`` failed but
    ``epec-review`` of sol 101's uplink said "GO" (its chain check covered only the sols of
    the neighbours still present, none), and ``epec-correct`` of sol 102 ran as usual."""
    history, out = tmp_path / "h.sqlite", tmp_path / "out"
    for sol in (100, 101):
        done = correct(mission.downlink(sol), "--out", out / f"sol{sol}", "--history", history,
                       "--config", config, "--operator", "ops")
        assert done.code in (0, 1), done.stderr
    (uplink,) = uplinks(out / "sol101")
    assert review(uplink, "--history", history, "--config", config).code == 0
    _delete_sol_rows(history, 100)
    after = review(uplink, "--history", history, "--config", config, "--json")
    assert after.code == 1, after.stdout
    (item,) = json.loads(after.stdout)
    assert item["failed"] == ["history_chain"]
    chain = next(c for c in item["checks"] if c["name"] == "history_chain")
    assert chain["detail"].startswith("MER1 sol 100: rows changed, deleted or inserted")
    before = history.read_bytes()
    refused = correct(mission.downlink(102), "--out", out / "sol102", "--history", history,
                      "--config", config)
    assert refused.code == 2, refused.stderr
    assert "fails its hash chain: MER1 sol 100: rows changed" in refused.stderr
    assert history.read_bytes() == before


def _insert_foreign_sol(history: Path, sol: int) -> None:
    """Rows of a sol written outside epec (no chain entry): copies of sol 100's
    observations under new product ids."""
    conn = sqlite3.connect(history)
    columns = [row[1] for row in conn.execute("PRAGMA table_info(observations)")
               if row[1] != "id"]
    names = ", ".join(f'"{c}"' for c in columns)
    picked = ", ".join(
        "? " if c == "sol" else ("'F' || left_product_id" if c == "left_product_id" else
                                 "'F' || right_product_id" if c == "right_product_id" else
                                 f'"{c}"') for c in columns)
    with conn:
        conn.execute(f"INSERT INTO observations ({names}) SELECT {picked} FROM observations "
                     "WHERE sol = 100", (sol,))
    conn.close()


def test_rows_of_a_sol_without_a_chain_entry_are_named(mission, tmp_path, config):
    """Item 3. Removing the "rows not in the chain" branch of ``history/chain.verify`` (``if
    now != EMPTY_ROWS_SHA256`` -> ``if False``) made no test fail: this one does. Rows
    inserted for sol 50, which has no chain entry, are named by verify, refused by
    ``require_intact``, and stop ``epec-calibrate`` and ``epec-correct``, which read them."""
    from epec_ground.cli.calibrate import main as calibrate_main

    history, out = tmp_path / "h.sqlite", tmp_path / "out"
    done = correct(mission.downlink(100), "--out", out, "--history", history, "--config",
                   config)
    assert done.code in (0, 1), done.stderr
    with History.open(history) as h:
        assert h.verify_chain()[0] == []
    _insert_foreign_sol(history, 50)
    with History.open(history) as h:
        problems, _summary = h.verify_chain()
        assert problems == ["MER1 sol 50: rows not in the chain (written outside epec)"]
        assert h.verify_chain([("MER1", 50)])[0] == problems
        with pytest.raises(HistoryError, match="sol 50: rows not in the chain"):
            h.require_intact({("MER1", 50)})
        assert ("MER1", 50) in h.sols_between("MER1", to_sol=100)
    before = history.read_bytes()
    refused = correct(mission.downlink(101), "--out", tmp_path / "out101", "--history",
                      history, "--config", config)
    assert refused.code == 2 and "sol 50: rows not in the chain" in refused.stderr
    calibrated = CliRunner().invoke(calibrate_main, ["--history", str(history), "--vehicle",
                                                     "MER1", "--out", str(tmp_path / "cal")])
    assert calibrated.exit_code == 2, calibrated.output
    assert "sol 50: rows not in the chain" in calibrated.output
    assert history.read_bytes() == before


def test_a_verified_sol_is_trusted_only_until_another_connection_writes(history_uri):
    """Items 2-3: every sol relies on every earlier sol, so one connection does not hash a
    sol it found intact again while nobody else wrote the database; a row edited by another
    connection is still caught at the next check (its transaction begun before the check
    and committed after it included), and one this connection records again is recomputed;
    its own commits keep what it verified (on PostgreSQL: the snapshot changed by its own
    transactions alone)."""
    from epec_ground.history import chain
    from tests.history.test_store import make_observation
    from tests.historydb import raw_connection

    calls = []
    with History.open(history_uri) as h:
        for sol in range(1, 6):
            h.record_sol("MER1", sol, [make_observation("MER1", sol, i, (0.5 + 0.01 * i, 0.1,
                                                                          0.2), (0.002, 0, 0))
                                       for i in range(3)])
        real = chain.rows_sha256_many

        def counted(conn, sols, tables=None):
            sols = set(sols)
            calls.extend(sol for _v, sol in sols)
            return real(conn, sols, tables)

        chain.rows_sha256_many = counted
        try:
            sols = h.sols_between("MER1", to_sol=5)
            h.require_intact(sols)
            h.require_intact(sols)
            assert sorted(calls) == [1, 2, 3, 4, 5]
            h.record_sol("MER1", 3, [make_observation("MER1", 3, 0, (0.5, 0.1, 0.2),
                                                      (0.003, 0, 0))])
            calls.clear()
            h.require_intact(sols)
            assert calls == [3]          # this connection's own write keeps the others
            calls.clear()
            conn = raw_connection(history_uri)
            conn.execute("UPDATE observations SET corr_x = corr_x + 0.01 WHERE sol = 4")
            with pytest.raises(HistoryError, match="MER1 sol 4: rows changed"):
                h.require_intact(sols)
            assert 4 in calls and len(calls) == 5   # another connection wrote: all again
            conn.execute("UPDATE observations SET corr_x = corr_x - 0.01 WHERE sol = 4")
            h.require_intact(sols)                           # as recorded again
            # an edit in a transaction that is open while the check runs, committed after
            conn.execute("BEGIN")
            conn.execute("UPDATE observations SET corr_y = corr_y + 0.01 WHERE sol = 2")
            h.require_intact(sols)                           # not committed: not seen
            conn.execute("COMMIT")
            with pytest.raises(HistoryError, match="MER1 sol 2: rows changed"):
                h.require_intact(sols)
            conn.close()
        finally:
            chain.rows_sha256_many = real


# --- 4, 5: two people per command, whatever the names look like ------------------------------


@pytest.fixture()
def file_checks_only(monkeypatch):
    import epec_ground.review.run as review_module

    monkeypatch.setattr(review_module, "issued_checks", lambda *args: [])


def _hand_made(tmp_path, prepared_by):
    from tests.cli.test_review import empty_history, issue, make_uplink

    history = empty_history(tmp_path / "h.sqlite")
    path = make_uplink(tmp_path / "MER1_sol0698_T1.yaml", prepared_by="alice")
    if prepared_by is None:          # an uplink that does not say who prepared it
        from epec_ground.uplink import write_uplink

        doc = read_uplink(path).to_dict()
        del doc["prepared_by"], doc["digest"]
        write_uplink(path, doc)
        assert read_uplink(path).prepared_by is None
    return history, issue(history, path)


def test_an_uplink_without_prepared_by_is_never_approved(tmp_path, file_checks_only):
    """Item 4. Removing the refusal of an uplink with no ``prepared_by`` made no test fail:
    anyone could approve it, its preparer included."""
    from epec_ground.review import approval_refusal, approve, review_uplink

    history, path = _hand_made(tmp_path, None)
    refused = review(path, "--history", history, "--approve", "--reviewer", "bob")
    assert refused.code == 1, refused.stdout
    assert "APPROVAL REFUSED: the uplink does not say who prepared it" in refused.stdout
    assert not path.with_name(path.name + ".approval.yaml").exists()
    with History.open(history) as h:
        result = review_uplink(path, history=h)
        assert result.passed and "no prepared_by" in approval_refusal(result, "bob")
        with pytest.raises(InputError, match="no prepared_by"):
            approve(result, "bob", h)
        assert h.approvals(result.document.digest) == []


LOOK_ALIKES = ["alice\u200b", "\u200dalice", "ａｌｉｃｅ", "ALICE", "Alice\u00a0", "al\u00adice",
               "a l i c e", "\ufeffalice"]


@pytest.mark.parametrize("reviewer", LOOK_ALIKES,
                         ids=["zwsp", "zwj", "fullwidth", "upper", "nbsp", "soft-hyphen",
                              "spaced", "bom"])
def test_a_look_alike_of_the_preparer_cannot_approve(reviewer, tmp_path, file_checks_only):
    """Item 5. Before: ``alice`` + a zero-width space, or full-width ``ａｌｉｃｅ``, passed
    as a second person to ``alice`` ("APPROVED by alice​")."""
    history, path = _hand_made(tmp_path, "alice")
    refused = review(path, "--history", history, "--approve", "--reviewer", reviewer)
    assert refused.code == 1, refused.stdout
    assert "prepared this command (prepared_by); another person must approve it" \
        in refused.stdout
    assert not path.with_name(path.name + ".approval.yaml").exists()


def test_names_are_recorded_as_compared(tmp_path, file_checks_only, mission, config):
    """Item 5: ``--operator`` and ``--reviewer`` are recorded in their normalised form (the
    invisible and full-width characters gone), so the history and the files hold one
    spelling per person."""
    from epec_ground.base.identity import identity_key, identity_name, same_person

    assert identity_name("Ｃａｒｏｌ\u200b  Smith\u00a0") == "Carol Smith"
    assert identity_key("Carol Smith") == identity_key("carolsmith") == "carolsmith"
    assert not same_person("alice", "alicia")
    with pytest.raises(InputError, match="control character"):
        identity_name("alice\nbob")
    with pytest.raises(InputError, match="empty"):
        identity_name("\u200b \u00a0")
    history, path = _hand_made(tmp_path, "alice")
    approved = review(path, "--history", history, "--approve", "--reviewer",
                      "\u200bＣａｒｏｌ")
    assert approved.code == 0, approved.stdout
    assert "APPROVED by Carol " in approved.stdout
    with History.open(history) as h:
        assert [a.reviewer for a in h.approvals(read_uplink(path).digest)] == ["Carol"]
    out = tmp_path / "out"
    done = correct(mission.copy(100, tmp_path / "sol0100", target_ids=(GOOD_TARGET,)), "--out",
                   out, "--history", tmp_path / "c.sqlite", "--config", config, "--operator",
                   "ｂｏｂ\u200b")
    assert done.code == 0, done.stderr
    assert {read_uplink(p).prepared_by for p in uplinks(out)} == {"bob"}


# --- 6: no symbolic link from the output root down ------------------------------------------


@pytest.mark.parametrize("layout", ["out/MER1", "out/MER1/sol0100", "epec-out",
                                    "epec-out/MER1"])
def test_a_symlinked_level_below_the_output_root_is_refused(layout, mission, tmp_path,
                                                             monkeypatch, config):
    """Item 6. Before: with two downlink folders, ``--out DIR`` where ``DIR/MER1`` is a
    link (or ``./epec-out`` is one, by default) wrote the sol's uplinks, summary and report
    into the link's target, overwriting a file there; only the last level was checked."""
    monkeypatch.chdir(tmp_path)
    downlinks = [mission.copy(sol, tmp_path / f"sol{sol:04d}") for sol in (100, 101)]
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "summary.json").write_text("someone else's\n")
    link = tmp_path / layout
    link.parent.mkdir(parents=True, exist_ok=True)
    link.symlink_to(elsewhere)
    args = [*downlinks, "--history", tmp_path / "h.sqlite", "--config", config]
    if layout.startswith("out"):
        args += ["--out", tmp_path / "out"]
    result = correct(*args)
    assert_no_traceback(result)
    assert result.code == 2, result.stderr
    (line,) = lines(result)
    assert "symbolic link" in line and layout.split("/")[-1] in line
    assert sorted(p.name for p in elsewhere.iterdir()) == ["summary.json"]
    assert (elsewhere / "summary.json").read_text() == "someone else's\n"
    assert not (tmp_path / "h.sqlite").exists()


def test_a_symlinked_default_output_root_is_refused_for_one_sol(mission, tmp_path,
                                                                monkeypatch, config):
    """Item 6 with one downlink folder and no ``--out``: ``./epec-out`` is the root."""
    monkeypatch.chdir(tmp_path)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (tmp_path / "epec-out").symlink_to(elsewhere)
    result = correct(mission.copy(100, tmp_path / "sol0100"), "--history",
                     tmp_path / "h.sqlite", "--config", config)
    assert result.code == 2, result.stderr
    assert "epec-out: output folder is a symbolic link" in result.stderr
    assert list(elsewhere.iterdir()) == []


# --- 7: names that are not text --------------------------------------------------------------


def test_product_names_that_are_not_text_are_shown_escaped(mission, tmp_path, config):
    """Item 7. Before: a product named ``...L0M1\\xfe.IMG`` crashed the run after the
    history was recorded ("internal error: UnicodeEncodeError ... surrogates not allowed",
    exit 2, the report never written, every later sol dropped), and a newline in a name was
    printed raw, splitting its line. Now each is one line with the name escaped, the batch
    goes on (exit 1), and summary.json and report.html are valid UTF-8."""
    bad = mission.copy(100, tmp_path / "sol0100")
    good = mission.copy(101, tmp_path / "sol0101")
    left = sorted(bad.glob("*L0M1.IMG"))
    os.rename(left[0], os.fsencode(left[0])[:-4] + b"\xfe.IMG")
    os.rename(left[1], str(left[1])[:-4] + "\nX.IMG")
    out = tmp_path / "out"
    result = correct(bad, good, "--out", out, "--history", tmp_path / "h.sqlite", "--config",
                     config)
    assert_no_traceback(result)
    assert result.code == 1, result.stderr
    named = [line for line in lines(result) if "not printable UTF-8 text" in line]
    assert len(named) == 2, result.stderr
    assert any("L0M1\\xfe.IMG" in line for line in named)
    assert any("L0M1\\nX.IMG" in line for line in named)
    assert "MER1 sol 101:" in result.stdout and "MER1 sol 100:" in result.stdout
    for sol in ("sol0100", "sol0101"):
        json.loads((out / "MER1" / sol / "summary.json").read_bytes().decode("utf-8"))
        (out / "MER1" / sol / "report.html").read_bytes().decode("utf-8")
    summary = json.loads((out / "MER1" / "sol0100" / "summary.json").read_text("utf-8"))
    paths = [p["path"] for p in summary["problems"]]
    assert all(p.isprintable() for p in paths)
    assert sum(p.endswith(("L0M1\\xfe.IMG", "L0M1\\nX.IMG")) for p in paths) == 2
    page = (out / "MER1" / "sol0100" / "report.html").read_text(encoding="utf-8")
    assert "L0M1\\xfe.IMG" in page and "L0M1\\nX.IMG" in page
    assert uplinks(out / "MER1" / "sol0101")


# --- 8: what fails after the history commit ---------------------------------------------------


def test_a_full_disk_after_the_history_commit_is_exit_1_and_a_rerun_completes(
        mission, tmp_path, monkeypatch, config):
    """Item 8. Before: ENOSPC while writing summary.json, after the sol was recorded, was
    exit 2 ("no space left on the device") with the history changed (SPEC §4: exit 2 never
    changes a history). Now: exit 1, a line saying the sol is recorded and to rerun; the
    rerun completes the outputs, with no duplicate in the history."""
    downlink = mission.copy(100, tmp_path / "sol0100", target_ids=(GOOD_TARGET,))
    out, history = tmp_path / "out", tmp_path / "h.sqlite"
    real_replace = os.replace

    def full(src, dst, *args, **kwargs):
        if str(dst).endswith("summary.json"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_replace(src, dst, *args, **kwargs)

    monkeypatch.setattr(fileio.os, "replace", full)
    result = correct(downlink, "--out", out, "--history", history, "--config", config)
    monkeypatch.undo()
    assert_no_traceback(result)
    assert result.code == 1, result.stderr
    (line,) = [x for x in lines(result) if "no space left on the device" in x]
    assert "MER1 sol 100 is recorded in the history" in line and "rerun epec-correct" in line
    assert not (out / "summary.json").exists() and uplinks(out)
    with History.open(history) as h:
        assert h.counts()["observations"] == 1
    again = correct(downlink, "--out", out, "--history", history, "--config", config)
    assert again.code == 0, again.stderr
    assert json.loads((out / "summary.json").read_text())["exit_status"] == 0
    with History.open(history) as h:
        assert h.counts()["observations"] == 1 and h.verify_chain()[0] == []


def _can_mount_tmpfs(where: Path) -> bool:
    if os.geteuid() != 0 or not shutil.which("mount"):
        return False
    where.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=640k", "tmpfs", str(where)],
                          capture_output=True)
    return done.returncode == 0


def test_a_full_disk_under_the_history_says_no_space_left(tmp_path):
    """Item 8. Before: a history on a full file system, opened again, said "sqlite error:
    disk I/O error" (SQLite's SQLITE_IOERR_SHMSIZE: its -shm index could not grow)."""
    from tests.history.test_store import make_observation

    disk = tmp_path / "small"
    if not _can_mount_tmpfs(disk):
        pytest.skip("needs root to mount a small tmpfs")
    try:
        with History.open(disk / "h.sqlite") as h:
            h.record_sol("MER1", 1, [make_observation("MER1", 1, i, (0.5, 0.1, 0.2),
                                                      (0.002, 0, 0)) for i in range(5)])
        with pytest.raises(OSError), open(disk / "filler", "wb") as fh:
            while True:
                fh.write(b"x" * 4096)
        with pytest.raises(HistoryError, match="no space left on the device") as caught:
            with History.open(disk / "h.sqlite") as h:
                h.record_sol("MER1", 2, [make_observation("MER1", 2, 0, (0.5, 0.1, 0.2),
                                                          (0.002, 0, 0))])
        assert "disk I/O error" not in str(caught.value)
    finally:
        subprocess.run(["umount", str(disk)], capture_output=True)


def test_a_history_on_a_read_only_mount_stops_the_run_before_any_output(mission, tmp_path,
                                                                       config):
    """A history every sol would fail to be recorded in (a read-only mount) is bad usage,
    found before any pair is measured: exit 2, no output folder (before: pictures were
    written, then "unable to open database file")."""
    disk = tmp_path / "ro"
    if not _can_mount_tmpfs(disk):
        pytest.skip("needs root to mount a small tmpfs")
    try:
        History.open(disk / "h.sqlite").close()
        writable = tmp_path / "real" / "h.sqlite"        # reached by a link on the mount
        writable.parent.mkdir()
        History.open(writable).close()
        (disk / "link.sqlite").symlink_to(writable)
        assert subprocess.run(["mount", "-o", "remount,ro", str(disk)]).returncode == 0
        sol = mission.copy(100, tmp_path / "sol")
        result = correct(sol, "--out", tmp_path / "out", "--history", disk / "h.sqlite",
                         "--config", config)
        assert_no_traceback(result)
        assert result.code == 2 and "cannot write the history" in result.stderr, result.stderr
        assert not (tmp_path / "out").exists()
        linked = correct(sol, "--out", tmp_path / "out2", "--history", disk / "link.sqlite",
                         "--config", config, "--new-history")
        assert linked.code in (0, 1), linked.stderr    # SQLite logs beside the link's target
        with History.open(writable, read_only=True) as recorded:
            assert recorded.counts()["observations"] > 0
    finally:
        subprocess.run(["umount", str(disk)], capture_output=True)


def test_an_io_error_on_a_full_disk_is_named_as_such(monkeypatch):
    """Item 8, without root: SQLITE_IOERR on a file system with no space left."""
    from epec_ground.history import store

    exc = sqlite3.OperationalError("disk I/O error")
    exc.sqlite_errorname = "SQLITE_IOERR_SHMSIZE"
    monkeypatch.setattr(store, "no_space_left", lambda folder: True)
    assert store._describe(exc, 5.0, "opening", "/x/h.sqlite").startswith(
        "no space left on the device while opening")
    monkeypatch.setattr(store, "no_space_left", lambda folder: False)
    assert store._describe(exc, 5.0, None, "/x/h.sqlite") == "sqlite error: disk I/O error"


# --- 9: two copies of one sol -----------------------------------------------------------------


def test_two_copies_of_one_sol_in_a_batch_are_refused(mission, tmp_path, config):
    """Item 9. Before: two folders holding MER1 sol 100 both wrote into OUT/MER1/sol0100,
    the second silently overwriting the first (exit 1, two result lines for sol 100)."""
    first = mission.copy(100, tmp_path / "a")
    second = mission.copy(100, tmp_path / "b")
    other = mission.copy(101, tmp_path / "c")
    result = correct(first, other, second, "--out", tmp_path / "out", "--history",
                     tmp_path / "h.sqlite", "--config", config)
    assert_no_traceback(result)
    assert result.code == 2, result.stderr
    (line,) = lines(result)
    assert f"{first} and {second} both hold MER1 sol 100" in line
    assert "out/MER1/sol0100" in line
    assert not (tmp_path / "out").exists() and not (tmp_path / "h.sqlite").exists()


# --- 11: sols out of order ------------------------------------------------------------------


def test_an_older_sol_is_a_reprocessing_run_judged_on_earlier_sols(mission, tmp_path, config):
    """Item 11. Before: sol 101 processed after sol 102 was recorded said nothing. Now one
    line says it is a reprocessing run, and its vicinity check compares with sol 100 only:
    sol 102's corrections at the very same place, 20 mm off, are not read (were they, the
    median would be theirs and the observation rejected)."""
    from epec_ground.config import load_config
    from epec_ground.pipeline import gather_context, measure_sol
    from tests.history.test_store import make_observation

    cfg = load_config(config)
    sm = measure_sol(mission.downlink(101), None, cfg, out_dir=tmp_path / "probe",
                     pictures=False)
    (pair,) = sm.pairs
    kin = pair.measurement.kinematic_position_m
    correction = pair.measurement.correction_m
    history = tmp_path / "h.sqlite"
    with History.open(history) as h:
        h.record_sol("MER1", 100, [make_observation("MER1", 100, i, kin, correction)
                                   for i in range(3)])
        h.record_sol("MER1", 102, [make_observation("MER1", 102, i, kin,
                                                    correction + [0.02, 0.0, 0.0])
                                   for i in range(5)])
        context = gather_context(h, sm, cfg)
        assert {n.sol for n in context.neighbours[0]} == {100}
        assert context.notes == ("MER1 sol 101: a reprocessing run (the history's newest MER1 "
                                 "sol is 102): its checks compare with sols before 101 "
                                 "only",)
    out = tmp_path / "out"
    result = correct(mission.downlink(101), "--out", out, "--history", history, "--config",
                     config)
    assert result.code == 0, result.stderr
    assert [x for x in lines(result) if "reprocessing" in x] == [context.notes[0]]
    summary = json.loads((out / "summary.json").read_text())
    vicinity = next(c for c in summary["observations"][0]["checks"] if c["name"] == "vicinity")
    assert vicinity["passed"] is True and vicinity["value"] < 1e-9
    assert summary["notes"] == list(context.notes)
