"""The last reliability holes, attacked as a hostile environment would (issue 13, phase 1).

Each test failed on the code before issue 13: kernel files given as inputs hung the run, a
folder name with DEL stopped the batch with ``internal error: ReaderError``, a read-only HOME
printed matplotlib warnings, an overlong path and ``LC_ALL=C`` gave ``internal error``, a
concurrent writer's cleanup removed another process's temporary file, nothing kept two runs
out of one output folder, a symlinked ``uplink/`` had its foreign files deleted, a full disk
was not named as such, two processes creating one history failed at once claiming to have
waited 5 s, and a history in a read-only folder could not be read.
"""

from __future__ import annotations

import errno
import importlib
import json
import os
import shutil
import sqlite3
import subprocess
import sys
import traceback
from pathlib import Path

import pytest

from epec_ground.base import fileio
from epec_ground.base.errors import HistoryError, InputError, OutputError
from epec_ground.history import History
from epec_ground.uplink import read_uplink
from tests.e2e.test_hardening import (
    EPEC_CORRECT,
    EPEC_REVIEW,
    GOOD_TARGET,
    Run,
    assert_no_traceback,
    correct_in_process,
    error_lines,
    forked_at_once,
    quiet_env,
    render_mission,
)
from tests.history.test_store import make_observation
from tests.historydb import raw_connection

BIN = Path(sys.executable).parent
EPEC_TREND = BIN / "epec-trend"
EPEC_HISTORY = BIN / "epec-history"
KMSG = Path("/proc/kmsg")


@pytest.fixture(scope="session")
def mission(tmp_path_factory):
    return render_mission(tmp_path_factory.getbasetemp())


def run(argv, *, cwd: Path, env: dict | None = None, timeout_s: float = 120.0,
        prefix: tuple[str, ...] = ()) -> Run:
    proc = subprocess.run([*prefix, *map(str, argv)], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout_s, env=env or quiet_env())
    return Run(proc.returncode, proc.stdout, proc.stderr)


def without_dac_override() -> tuple[str, ...]:
    """A command prefix under which file permissions hold even for root (``setpriv``
    dropping CAP_DAC_OVERRIDE), or ``()`` when not root; skips when neither works."""
    if os.geteuid() != 0:
        return ()
    setpriv = shutil.which("setpriv")
    if setpriv is None:
        pytest.skip("root without setpriv: permissions cannot be enforced")
    prefix = (setpriv, "--bounding-set=-dac_override,-dac_read_search")
    if subprocess.run([*prefix, "true"], capture_output=True).returncode != 0:
        pytest.skip("setpriv cannot drop CAP_DAC_OVERRIDE here")
    return prefix


# --- hostile inputs: kernel files, pipes, names -----------------------------------------------


def test_read_bounded_refuses_what_is_not_an_ordinary_file(tmp_path):
    """One reader for every input: kernel files, pipes, devices, folders and broken links
    are refused before a byte is read; a regular file is read whole and never beyond its
    bound."""
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    links = {"kmsg": KMSG, "zero": Path("/dev/zero"), "fifo": fifo, "folder": tmp_path,
             "broken": tmp_path / "missing"}
    for name, target in links.items():
        (tmp_path / f"{name}.yaml").symlink_to(target)
    expected = {"kmsg": "kernel or device file", "zero": "a device", "fifo": "a named pipe",
                "folder": "a folder", "broken": "a broken link"}
    for name, reason in expected.items():
        with pytest.raises(InputError, match=reason):
            fileio.read_bounded(tmp_path / f"{name}.yaml", max_bytes=1 << 20)
    good = tmp_path / "good.yaml"
    good.write_bytes(b"x" * 100)
    assert fileio.read_bounded(good, max_bytes=100) == b"x" * 100
    with pytest.raises(InputError, match="100 bytes, more than 99"):
        fileio.read_bounded(good, max_bytes=99)


@pytest.mark.skipif(not KMSG.exists(), reason="no /proc/kmsg")
def test_links_to_proc_kmsg_never_hang(mission, tmp_path):
    """A product, ``targets.yaml``, ``--config`` and the ``epec-review`` argument that are
    symbolic links to ``/proc/kmsg`` (reading it blocks until the kernel logs): each is one
    line naming the file, nothing blocks, the good pair still gives its uplink. The four
    commands run at once, as forks of the test process (``forked_at_once``), each killed
    and failed after 240 s."""
    product = mission.copy(100, tmp_path / "product", target_ids=(GOOD_TARGET,))
    (product / "1F999999999EFFSM99P1100L0M1.IMG").symlink_to(KMSG)
    targets = mission.copy(100, tmp_path / "targets", target_ids=(GOOD_TARGET,))
    (targets / "targets.yaml").unlink()
    (targets / "targets.yaml").symlink_to(KMSG)
    config = tmp_path / "config.yaml"
    config.symlink_to(KMSG)
    review = tmp_path / "MER1_sol0100_T1.yaml"
    review.symlink_to(KMSG)
    commands = {
        "product": ([EPEC_CORRECT, product], 1),
        "targets": ([EPEC_CORRECT, targets], 2),
        "config": ([EPEC_CORRECT, product, "--config", config], 2),
        "review": ([EPEC_REVIEW, review], 2),
    }
    for name, (argv, _code) in commands.items():
        argv += ["--history", tmp_path / f"{name}.sqlite"]
        if argv[0] == EPEC_CORRECT:
            argv += ["--out", tmp_path / f"out-{name}", "--new-history"]
    results = forked_at_once({name: argv for name, (argv, _code) in commands.items()},
                             cwd=tmp_path, timeout_s=240)     # a hang fails the test
    for name, (_argv, code) in commands.items():
        result = results[name]
        assert_no_traceback(result)
        assert result.code == code, (name, result.stderr)
        lines = [line for line in error_lines(result) if "kernel or device file" in line]
        assert len(lines) == 1, (name, result.stderr)
    assert read_uplink(tmp_path / "out-product" / "uplink" / "MER1_sol0100_T1.yaml")


@pytest.mark.parametrize("name", ["sol\x7f0100", os.fsdecode(b"sol\xff0100")],
                         ids=["DEL", "non-UTF-8"])
def test_a_folder_name_that_is_not_text_is_one_sols_error(name, mission, tmp_path):
    """A downlink folder whose name has a DEL or a byte that is not UTF-8, first in a batch
    of two: one line names it (escaped), a non-zero exit, and the other sol is processed."""
    bad = mission.copy(100, tmp_path / name)
    good = mission.copy(101, tmp_path / "sol0101")
    result = forked_at_once({"correct": [EPEC_CORRECT, bad, good, "--out", tmp_path / "out",
                                         "--history", tmp_path / "h.sqlite", "--new-history"]},
                            cwd=tmp_path)["correct"]
    assert_no_traceback(result)
    assert result.code in (1, 2), result.stderr
    lines = error_lines(result)
    assert len(lines) == 1 and "not printable UTF-8 text" in lines[0], result.stderr
    assert ("\\x7f" if "\x7f" in name else "\\xff") in lines[0]
    assert list((tmp_path / "out").rglob("MER1_sol0101_*.yaml")), "the good sol was not run"


def test_read_only_home_prints_no_matplotlib_warning(mission, tmp_path):
    """HOME where nothing can be created (under a regular file): ``epec-trend`` draws its
    figures with no warning on stderr (matplotlib gets a temporary MPLCONFIGDIR)."""
    downlink = mission.copy(100, tmp_path / "sol0100")
    history = tmp_path / "h.sqlite"
    assert correct_in_process(downlink, "--out", tmp_path / "out", "--history",
                              history).code == 0
    (tmp_path / "a-file").write_text("x\n")
    env = {**quiet_env(), "HOME": str(tmp_path / "a-file" / "home")}
    for var in ("MPLCONFIGDIR", "XDG_CONFIG_HOME", "XDG_CACHE_HOME"):
        env.pop(var, None)
    result = run([EPEC_TREND, "--history", history, "--out", tmp_path / "trend"],
                 cwd=tmp_path, env=env)
    assert result.code == 0, result.stderr
    assert result.stderr == "", result.stderr
    assert (tmp_path / "trend" / "trend.png").is_file()


def test_an_overlong_path_is_one_clear_line(tmp_path):
    """Paths over the system's 4096-byte limit, as the downlink and as the uplink to review:
    exit 2, one line saying the path is too long (shortened), no ``internal error``."""
    long_dir = "a/" * 2100
    runs = forked_at_once({"correct": [EPEC_CORRECT, long_dir, "--out", tmp_path / "out",
                                       "--history", tmp_path / "h.sqlite", "--new-history"],
                           "review": [EPEC_REVIEW, "b" * 5000]}, cwd=tmp_path)
    for result in runs.values():
        assert_no_traceback(result)
        assert result.code == 2, result.stderr
        lines = error_lines(result)
        assert len(lines) == 1 and "path too long" in lines[0], result.stderr
        assert len(lines[0]) < 400, lines[0]


def test_c_locale_without_utf8_mode(mission, tmp_path):
    """``LC_ALL=C PYTHONUTF8=0`` (Python sees every non-ASCII name as escaped bytes): a
    downlink folder named ``sol_é`` is processed, its provenance records ``sol_é``, and the
    review of its uplink prints its verdict; a history named ``h_é.sqlite`` is read by the
    commands that open it read-only (its ``file:`` URI was built from the escaped name)."""
    downlink = mission.copy(100, tmp_path / "sol_é")
    history = tmp_path / "h_é.sqlite"
    env = {**quiet_env(), "LC_ALL": "C", "PYTHONUTF8": "0"}
    env.pop("LANG", None)
    result = run([EPEC_CORRECT, downlink, "--out", tmp_path / "out", "--history",
                  history, "--new-history"], cwd=tmp_path, env=env)
    assert_no_traceback(result)
    assert result.code == 0, result.stderr
    uplink = tmp_path / "out" / "uplink" / "MER1_sol0100_T1.yaml"
    assert any(i.path.startswith("sol_é/") for i in read_uplink(uplink).provenance.inputs)
    review = run([EPEC_REVIEW, uplink, "--history", history], cwd=tmp_path, env=env)
    assert_no_traceback(review)
    assert review.code == 0 and "GO" in review.stdout, review.stderr
    for tool, args in ((EPEC_HISTORY, ["verify"]), (EPEC_HISTORY, ["log"]),
                       (EPEC_TREND, ["--out", tmp_path / "trend"])):
        read = run([tool, *args, "--history", history], cwd=tmp_path, env=env)
        assert_no_traceback(read)
        assert read.code == 0 and "internal error" not in read.stderr, (args, read.stderr)


# --- output folders: temporaries, lock, links, own files, full disk --------------------------


def test_temporaries_are_unique_per_process_and_a_live_one_is_kept(tmp_path):
    """A temporary of a process still writing the same file is never removed by another
    writer's cleanup (they race on one output folder); a killed writer's is."""
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        target = tmp_path / "summary.json"
        live = tmp_path / f".summary.json.{sleeper.pid}.abc123.tmp"
        live.write_text("half-written by another process")
        dead_pid = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                                  capture_output=True, text=True).stdout.strip()
        dead = tmp_path / f".summary.json.{dead_pid}.def456.tmp"
        dead.write_text("left by a killed process")
        fileio.atomic_write_text(target, "{}\n")
        assert live.exists(), "a live writer's temporary file was removed"
        assert not dead.exists(), "a dead writer's temporary file was kept"
        assert target.read_text() == "{}\n"
    finally:
        sleeper.kill()
        sleeper.wait()


def _hold_lock(folder: Path, seconds: float) -> subprocess.Popen:
    """A process holding the output folder's lock for ``seconds`` (prints once it has)."""
    code = ("import sys, time\nfrom epec_ground.base.fileio import folder_lock\n"
            "with folder_lock(sys.argv[1]):\n    print('held', flush=True)\n"
            "    time.sleep(float(sys.argv[2]))\n")
    proc = subprocess.Popen([sys.executable, "-c", code, str(folder), str(seconds)],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_a_second_run_on_one_output_folder_waits_then_names_the_holder(
        mission, tmp_path, monkeypatch):
    """While another process holds the output folder, ``epec-correct`` on it waits; past the
    wait it exits 2 naming the holder's pid, and nothing is written or recorded. Once the
    holder is gone it runs."""
    downlink = mission.copy(100, tmp_path / "sol0100", target_ids=(GOOD_TARGET,))
    out, history = tmp_path / "out", tmp_path / "h.sqlite"
    monkeypatch.setattr(fileio, "OUTPUT_LOCK_WAIT_S", 0.5)
    holder = _hold_lock(out, 60)
    try:
        result = correct_in_process(downlink, "--out", out, "--history", history)
    finally:
        holder.kill()
        holder.wait()
    assert result.code == 2, result.stderr
    assert f"in use by another run (pid {holder.pid} on" in result.stderr, result.stderr
    assert not (out / "uplink").exists()
    assert not history.exists() or sqlite3.connect(history).execute(
        "SELECT count(*) FROM observations").fetchone() == (0,)
    monkeypatch.setattr(fileio, "OUTPUT_LOCK_WAIT_S", 30.0)
    holder = _hold_lock(out, 1.0)                # released while the run waits
    result = correct_in_process(downlink, "--out", out, "--history", history)
    holder.wait()
    assert result.code == 0, result.stderr


@pytest.mark.slow
@pytest.mark.parametrize("rounds", [1, pytest.param(6, marks=pytest.mark.stress)])
def test_two_runs_on_one_sol_and_output_folder_both_succeed(rounds, mission, tmp_path):
    """Two ``epec-correct`` processes on the same sol and ``--out`` at once: both exit 0
    every time (one waits for the other's lock; neither removes the other's temporary
    file) and the uplinks verify. One round in ``make test``, 6 in ``make test-stress``."""
    downlink = mission.copy(100, tmp_path / "sol0100")
    for round_index in range(rounds):
        out = tmp_path / f"out{round_index}"
        procs = [subprocess.Popen([str(EPEC_CORRECT), str(downlink), "--out", str(out),
                                   "--history", str(tmp_path / f"h{round_index}.sqlite"),
                                   "--new-history"],
                                  cwd=tmp_path, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True, env=quiet_env())
                 for _ in range(2)]
        for proc in procs:
            stdout, stderr = proc.communicate(timeout=300)
            assert proc.returncode == 0, (round_index, stderr)
        assert len([read_uplink(p) for p in (out / "uplink").glob("*.yaml")]) == 2
        assert not list(out.rglob("*.tmp"))


@pytest.mark.parametrize("which", ["out", "uplink"])
def test_a_symlinked_output_folder_is_never_followed(which, mission, tmp_path):
    """``--out`` or ``--out/uplink`` as a symbolic link to another folder holding a file
    named like this sol's uplink: exit 2 naming the link, the foreign file untouched."""
    downlink = mission.copy(100, tmp_path / "sol0100")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    foreign = elsewhere / "MER1_sol0100_T9.yaml"
    foreign.write_text("someone else's file\n")
    out = tmp_path / "out"
    if which == "out":
        out.symlink_to(elsewhere)
    else:
        out.mkdir()
        (out / "uplink").symlink_to(elsewhere)
    result = correct_in_process(downlink, "--out", out, "--history", tmp_path / "h.sqlite")
    assert result.code == 2, result.stderr
    assert "symbolic link" in result.stderr
    assert foreign.read_text() == "someone else's file\n"
    assert sorted(p.name for p in elsewhere.iterdir()) == ["MER1_sol0100_T9.yaml"]


def test_only_files_the_tool_wrote_are_deleted(mission, tmp_path):
    """A rerun that no longer commands T2 deletes the T2 uplink it wrote before, but never a
    file someone else put in ``uplink/`` under an uplink's name, nor its own file edited
    since."""
    downlink = mission.copy(100, tmp_path / "sol0100")
    out, history = tmp_path / "out", tmp_path / "h.sqlite"
    assert correct_in_process(downlink, "--out", out, "--history", history).code == 0
    uplinks = out / "uplink"
    own = sorted(p.name for p in uplinks.glob("MER1_sol0100_*.yaml"))
    assert len(own) == 2
    foreign = uplinks / "MER1_sol0100_T9.yaml"
    foreign.write_text("an operator's own file\n")
    targets = json.loads(json.dumps(mission.targets(100)))
    dropped = next(t for t in targets["targets"] if t["id"] != GOOD_TARGET)
    targets["targets"] = [t for t in targets["targets"] if t["id"] == GOOD_TARGET]
    import yaml

    (downlink / "targets.yaml").write_text(yaml.safe_dump(targets, sort_keys=False))
    for product in downlink.glob("*.IMG"):
        if product.stem in dropped["observations"]:
            product.unlink()
    assert correct_in_process(downlink, "--out", out, "--history", history).code == 0
    assert not (uplinks / f"MER1_sol0100_{dropped['id']}.yaml").exists()
    assert foreign.read_text() == "an operator's own file\n"
    assert (uplinks / f"MER1_sol0100_{GOOD_TARGET}.yaml").exists()


def test_a_full_disk_says_no_space_left(mission, tmp_path, monkeypatch):
    """ENOSPC while writing an output: exit 2, one line naming the file and "no space left on
    the device"; a history that cannot grow says the same."""
    downlink = mission.copy(100, tmp_path / "sol0100", target_ids=(GOOD_TARGET,))

    def full(_fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(fileio.os, "fsync", full)
    result = correct_in_process(downlink, "--out", tmp_path / "out", "--history",
                                tmp_path / "h.sqlite")
    monkeypatch.undo()
    assert result.code == 2, result.stderr     # the first picture, before the history
    lines = error_lines(result)
    assert any("no space left on the device" in line for line in lines), result.stderr
    with History.open(tmp_path / "full.sqlite") as history:
        pages = history._conn.execute("PRAGMA page_count").fetchone()[0]
        history._conn.execute(f"PRAGMA max_page_count = {pages}")    # the disk is full
        records = [make_observation("MER1", 1, i, (0.5 + 1e-3 * i, 0.1, 0.2), (0.002, 0, 0))
                   for i in range(500)]
        with pytest.raises(HistoryError, match="no space left on the device"):
            history.record_sol("MER1", 1, records)


# --- the history: created by two processes at once, read from a read-only folder -----------


class _BusyAtWal(sqlite3.Connection):
    """A connection whose first ``PRAGMA journal_mode = WAL`` calls fail at once with
    "database is locked", as SQLite does while another process creates the same database."""

    failures = 0

    def execute(self, sql, *args):
        if "journal_mode" in sql and _BusyAtWal.failures > 0:
            _BusyAtWal.failures -= 1
            raise sqlite3.OperationalError("database is locked")
        return super().execute(sql, *args)


def test_an_immediate_busy_at_wal_is_waited_for(tmp_path, monkeypatch):
    """SQLite's ``database is locked`` at ``PRAGMA journal_mode = WAL`` comes without its
    busy handler: it is retried for the real timeout; when it never clears, the message
    names the step and the time actually waited."""
    connect = sqlite3.connect
    monkeypatch.setattr(sqlite3, "connect",
                        lambda *a, **k: connect(*a, factory=_BusyAtWal, **k))
    _BusyAtWal.failures = 5
    History.open(tmp_path / "h.sqlite", timeout_s=5.0).close()
    assert _BusyAtWal.failures == 0
    _BusyAtWal.failures = 10 ** 9
    with pytest.raises(HistoryError, match="while switching to the WAL journal "
                                           r"\(waited 0.3 s\)"):
        History.open(tmp_path / "h2.sqlite", timeout_s=0.3)
    assert 10 ** 9 - _BusyAtWal.failures > 2       # retried, not failed at the first busy


def _open_at_once(location, errors: Path, count: int = 8) -> list[tuple[int, str]]:
    """``count`` processes (forks of this one, which has imported the history code) open,
    creating and migrating it, the history at ``location`` at the same instant: each says
    it is ready and blocks reading one byte of a pipe; the parent writes ``count`` bytes at
    once. Returns each child's (exit status, traceback or "")."""
    go_r, go_w = os.pipe()
    ready_r, ready_w = os.pipe()
    children = []
    for k in range(count):
        error = errors / f"child{k}.txt"
        pid = os.fork()
        if pid == 0:
            code = 1
            try:
                os.close(go_w)
                os.close(ready_r)
                os.write(ready_w, b"r")
                os.read(go_r, 1)
                History.open(location).close()
                code = 0
            except BaseException:
                error.write_text(traceback.format_exc())
            finally:
                os._exit(code)
        children.append((pid, error))
    os.close(ready_w)
    os.close(go_r)
    ready = b""
    while len(ready) < count and (chunk := os.read(ready_r, count)):
        ready += chunk
    os.write(go_w, b"g" * count)            # go: all at once
    os.close(go_w)
    os.close(ready_r)
    outcomes = []
    for pid, error in children:
        _pid, status = os.waitpid(pid, 0)
        outcomes.append((os.waitstatus_to_exitcode(status),
                         error.read_text() if error.exists() else ""))
    assert len(ready) == count, outcomes
    return outcomes


@pytest.mark.slow
@pytest.mark.parametrize("rounds", [5, pytest.param(40, marks=pytest.mark.stress)])
def test_processes_creating_one_history_at_once_all_succeed(rounds, new_history, tmp_path):
    """8 processes open (create and migrate) one new history at the same instant: none
    fails (before: about 1 in 80 failed at once at ``journal_mode = WAL``). The processes
    are forks of the test process (:func:`_open_at_once`: no import before the race, no
    busy-waiting on 2 cores). 5 rounds in ``make test`` (3 before the forks), 40 in ``make
    test-stress``."""
    for round_index in range(rounds):
        path = new_history(f"h{round_index}.sqlite")
        errors = tmp_path / f"round{round_index}"
        errors.mkdir()
        outcomes = _open_at_once(path, errors)
        assert all(code == 0 for code, _ in outcomes), (round_index, outcomes)
        assert History.open(path, read_only=True).version >= 2


def test_a_history_in_a_read_only_folder_is_read(mission, tmp_path):
    """A history whose folder and file cannot be written: ``epec-review`` and ``epec-trend``
    read it (``mode=ro``); ``--approve`` says in one line that it cannot write it."""
    prefix = without_dac_override()
    downlink = mission.copy(100, tmp_path / "sol0100", target_ids=(GOOD_TARGET,))
    folder = tmp_path / "ro"
    folder.mkdir()
    history = folder / "h.sqlite"
    assert correct_in_process(downlink, "--out", tmp_path / "out", "--history",
                              history).code == 0
    uplink = tmp_path / "out" / "uplink" / "MER1_sol0100_T1.yaml"
    history.chmod(0o444)
    folder.chmod(0o555)
    try:
        trend = run([EPEC_TREND, "--history", history, "--out", tmp_path / "trend"],
                    cwd=tmp_path, prefix=prefix)
        assert trend.code == 0 and "1 accepted" in trend.stdout, trend.stderr
        review = run([EPEC_REVIEW, uplink, "--history", history], cwd=tmp_path,
                     prefix=prefix)
        assert review.code == 0 and "GO" in review.stdout, review.stderr
        approve = run([EPEC_REVIEW, uplink, "--history", history, "--approve",
                       "--reviewer", "J. Smith"], cwd=tmp_path, prefix=prefix)
        assert_no_traceback(approve)
        assert approve.code == 2 and len(error_lines(approve)) == 1, approve.stderr
        assert "cannot write the history" in approve.stderr
        assert sorted(p.name for p in folder.iterdir()) == ["h.sqlite"]
    finally:
        folder.chmod(0o755)


# --- a history row never claims a file that does not exist -----------------------------------


def _uplink_states(history: Path | str) -> dict[tuple[int, str], str]:
    conn = raw_connection(history)
    try:
        return {(sol, t): state for sol, t, state in
                conn.execute("SELECT sol, target_id, state FROM uplinks")}
    finally:
        conn.close()


def test_uplinks_not_written_are_pending_then_reconciled(mission, tmp_path, monkeypatch,
                                                          new_history):
    """A full disk while writing the uplink files: the sol's uplinks are in the history as
    'pending', never as written; the next run writes them and marks them 'written'; a
    pending uplink whose file never appeared is removed by the next run."""
    out, history = tmp_path / "out", new_history("h.sqlite")
    downlinks = {sol: mission.copy(sol, tmp_path / f"sol{sol:04d}") for sol in (100, 101, 102)}
    assert correct_in_process(downlinks[101], "--out", out / "101", "--history",
                              history).code == 0
    emit = importlib.import_module("epec_ground.pipeline.emit")
    real_write = fileio.atomic_write_bytes

    def full_disk_for_uplinks(path, data):
        if Path(path).parent.name == "uplink":
            raise OutputError(fileio.write_failure(OSError(errno.ENOSPC, "full")), path=path)
        real_write(path, data)

    monkeypatch.setattr(emit, "atomic_write_bytes", full_disk_for_uplinks)
    result = correct_in_process(downlinks[100], "--out", out / "100", "--history", history)
    # the sol is recorded: exit 1, never 2 (SPEC §4; issue 26), and a rerun completes it
    assert result.code == 1 and "no space left on the device" in result.stderr
    assert "rerun epec-correct on the sol" in result.stderr
    assert not list((out / "100").rglob("MER1_sol0100_*.yaml"))
    assert _uplink_states(history) == {(101, "T1"): "written", (100, "T1"): "pending",
                                       (100, "T2"): "pending"}
    monkeypatch.undo()
    assert correct_in_process(downlinks[100], "--out", out / "100", "--history",
                              history).code == 0
    assert set(_uplink_states(history).values()) == {"written"}

    monkeypatch.setattr(emit, "atomic_write_bytes", full_disk_for_uplinks)
    assert correct_in_process(downlinks[102], "--out", out / "102", "--history",
                              history).code == 1
    assert _uplink_states(history)[(102, "T1")] == "pending"
    monkeypatch.undo()
    assert correct_in_process(downlinks[101], "--out", out / "101", "--history",
                              history).code == 0
    states = _uplink_states(history)
    assert (102, "T1") not in states and set(states.values()) == {"written"}, states
    with History.open(history, read_only=True) as h:
        assert h.verify_chain()[0] == []


def test_a_pending_uplink_of_a_running_process_is_left_alone(history_uri):
    """Two runs on one history: the second's reconciliation never removes the first's
    pending uplink while the first still runs (it is writing the file); once that process is
    gone, the row is removed."""
    import socket

    from tests.history.test_store import make_uplink

    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        with History.open(history_uri) as history:
            history.record_sol("MER1", 5, [], [make_uplink(5)], pending=True)
            history._conn.execute("UPDATE uplinks SET writer = ?",
                                  (f"{socket.gethostname()}:{sleeper.pid}",))
            assert history.reconcile_pending() == {}
            assert _uplink_states(history_uri) == {(5, "T1"): "pending"}
            sleeper.kill()
            sleeper.wait()
            assert list(history.reconcile_pending().values()) == ["removed"]
            assert _uplink_states(history_uri) == {}
            assert history.verify_chain()[0] == []
    finally:
        if sleeper.poll() is None:
            sleeper.kill()
            sleeper.wait()
