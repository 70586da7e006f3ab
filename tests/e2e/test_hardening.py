"""SPEC §4 hardening of ``epec-correct``, tested as an attacker would (issue 8).

Every malformed-input case of ``tests/corpus/cases/`` is dropped into a downlink folder
beside one good rendered stereo pair and its ``targets.yaml`` (a targets-stage case replaces
the targets file), and the whole command is run. The run must name the bad file and the
reason in one line on stderr, exit 1 (something rejected, the rest written) or 2 (input that
cannot be read at all: an invalid targets file), never print a traceback, still process the
good pair, and leave no partial file. Then the places a tool usually breaks: downlink paths
that are not directories, products that are not regular files, a corrupt or locked history,
an output folder that cannot be created, observations listed under the wrong target, and
YAML object tags that would run code.

The helpers at the top (one rendered synthetic mission of three sols, copied per test;
running the command in process, as a forked process, or as the console script) are
shared with ``test_crash_safety.py``, ``test_concurrency.py`` and
``tests/review/test_tampering.py``.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from epec_ground.uplink import read_uplink

ROOT = Path(__file__).resolve().parents[2]
CASES_DIR = ROOT / "tests" / "corpus" / "cases"
CASES = sorted(p.name for p in CASES_DIR.iterdir() if (p / "expect.yaml").is_file())
BIN = Path(sys.executable).parent
EPEC_CORRECT = BIN / "epec-correct"
EPEC_REVIEW = BIN / "epec-review"

VEHICLE = "MER1"
ROVER_SEED = 5
#: sol -> designated targets rendered (one stereo pair each). The corpus products are
#: MER1 sol 100, so the good pair they are mixed with is sol 100 too.
SOL_TARGETS = {100: 2, 101: 1, 102: 1}
MARKER = "corpus-pwned"     # what the corpus' YAML object tags would `touch`


# --- one rendered mission, shared by every hardening test ------------------------------------


@dataclass(frozen=True)
class RenderedMission:
    """Pristine downlinks of ``SOL_TARGETS`` (never modified: tests copy them)."""

    root: Path

    def downlink(self, sol: int) -> Path:
        return self.root / "downlink" / f"sol{sol:04d}"

    def targets(self, sol: int) -> dict:
        return yaml.safe_load((self.downlink(sol) / "targets.yaml").read_text())

    def copy(self, sol: int, dest: Path, *, target_ids: tuple[str, ...] | None = None) -> Path:
        """Copy sol ``sol``'s downlink to ``dest``; with ``target_ids`` only those targets
        and the pairs listed under them."""
        src = self.downlink(sol)
        dest.mkdir(parents=True, exist_ok=True)
        targets = self.targets(sol)
        if target_ids is not None:
            targets["targets"] = [t for t in targets["targets"] if t["id"] in target_ids]
            keep = {pid for t in targets["targets"] for pid in t["observations"]}
            products = [p for p in src.glob("*.IMG") if p.stem in keep]
        else:
            products = list(src.glob("*.IMG"))
        for product in products:
            shutil.copy2(product, dest / product.name)
        (dest / "targets.yaml").write_text(yaml.safe_dump(targets, sort_keys=False))
        return dest


def render_mission(base: Path) -> RenderedMission:
    """Render the mission once per session (a marker file says it is complete), so every
    test module that asks for it shares the same images; under xdist once for all the
    workers (in the session's folder above each worker's own, under a lock: the first
    renders, the others wait and read)."""
    from epec_ground.sim.rover import SyntheticRover

    shared = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    root = shared / "epec-hardening-mission"
    done = root / "complete"
    with open(shared / "epec-hardening-mission.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            if root.exists():
                shutil.rmtree(root)
            rover = SyntheticRover(VEHICLE, "combined1", seed=ROVER_SEED)
            for sol, count in SOL_TARGETS.items():
                rover.render_sol(root / "downlink" / f"sol{sol:04d}", sol, targets=count,
                                 truth_path=root / "truth" / f"truth_{sol}.yaml")
            done.write_text("ok\n")
    return RenderedMission(root)


@pytest.fixture(scope="session")
def mission(tmp_path_factory) -> RenderedMission:
    return render_mission(tmp_path_factory.getbasetemp())


# --- running the command ---------------------------------------------------------------------


@dataclass(frozen=True)
class Run:
    code: int
    stdout: str
    stderr: str


def correct_in_process(*args) -> Run:
    """``epec-correct`` through click's runner, letting any exception escape (a traceback
    would fail the test instead of being turned into an exit code by the runner)."""
    from epec_ground.cli.correct import main

    result = CliRunner().invoke(main, [str(a) for a in args] + ["--new-history"],
                                catch_exceptions=False)
    return Run(result.exit_code, result.stdout, result.stderr)


def forked_command(script: str, *args, cwd: Path, streams: Path | None = None) -> int:
    """The pid of a child process forked from this (warm) test process, running the console
    script ``script`` (``epec-correct``, ``epec-review``: its installed entry point, whose
    ``run_guarded`` gives the exit status) with ``args`` in ``cwd`` under
    :func:`quiet_env`: a real process, without the seconds of imports and kernel loading a
    fresh console script spends before it touches a file. Its stdout and stderr go to
    ``streams`` + ``.stdout``/``.stderr`` (default /dev/null); it ends with ``os._exit``,
    never running the test process's exit handlers. Read the outcome with
    :func:`forked_run`."""
    from importlib.metadata import entry_points

    (entry,) = entry_points(group="console_scripts", name=script)
    main = entry.load()
    pid = os.fork()
    if pid:
        return pid
    code = 70
    try:
        for fd, suffix in ((1, ".stdout"), (2, ".stderr")):
            target = os.devnull if streams is None else f"{streams}{suffix}"
            os.dup2(os.open(target, os.O_WRONLY | os.O_CREAT | os.O_TRUNC), fd)
        sys.stdout, sys.stderr = (open(fd, "w", closefd=False) for fd in (1, 2))
        os.chdir(cwd)
        os.environ.pop("EPEC_DEBUG", None)
        os.environ["NO_COLOR"] = "1"
        main.main(args=[str(a) for a in args], prog_name=script)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


def forked_correct(*args, cwd: Path, streams: Path | None = None) -> int:
    """:func:`forked_command` of ``epec-correct``."""
    return forked_command("epec-correct", *args, cwd=cwd, streams=streams)


def forked_run(pid: int, streams: Path | None = None, timeout_s: float = 300.0) -> Run:
    """Wait for the child ``pid`` of :func:`forked_correct`: its exit status (minus the
    signal that ended it) and what it printed. A child still running after ``timeout_s``
    is killed and fails the test."""
    deadline = time.monotonic() + timeout_s
    while (ended := os.waitpid(pid, os.WNOHANG))[0] == 0:
        if time.monotonic() > deadline:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            pytest.fail(f"epec-correct (pid {pid}) still running after {timeout_s:.0f} s")
        time.sleep(0.01)
    status = ended[1]
    text = ("", "") if streams is None else tuple(
        Path(f"{streams}{suffix}").read_text() for suffix in (".stdout", ".stderr"))
    return Run(os.waitstatus_to_exitcode(status), *text)


def forked_at_once(commands: dict[str, list], *, cwd: Path, timeout_s: float = 240.0
                   ) -> dict[str, Run]:
    """Each ``name: [console script path or name, *args]`` of ``commands`` as a fork
    (:func:`forked_command`), all started at once (nothing waits in turn): the
    :class:`Run` of each. One still running after ``timeout_s`` fails the test (a hang);
    none is left running."""
    pids = {}
    try:
        for name, (script, *args) in commands.items():
            pids[name] = forked_command(Path(script).name, *args, cwd=cwd,
                                        streams=cwd / f"forked-{name}")
        runs = {}
        for name in commands:       # forked_run reaps its child, or kills it on a hang
            runs[name] = forked_run(pids.pop(name), cwd / f"forked-{name}",
                                    timeout_s=timeout_s)
        return runs
    finally:
        for pid in pids.values():
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)


def quiet_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "EPEC_DEBUG"}
    env["NO_COLOR"] = "1"
    return env


def assert_no_traceback(run: Run) -> None:
    for stream in (run.stderr, run.stdout):
        assert "Traceback" not in stream, stream
        assert "internal error" not in stream, stream


def error_lines(run: Run) -> list[str]:
    return [line for line in run.stderr.splitlines() if line.strip()]


def assert_named(run: Run, file_name: str, reason: str) -> str:
    """One stderr line names the file and gives the reason; returns that line."""
    for line in error_lines(run):
        if file_name in line and reason in line:
            return line
    raise AssertionError(f"no stderr line names {file_name!r} with {reason!r}:\n{run.stderr}")


def assert_outputs_whole(out_dir: Path, *, killed: bool = False) -> dict[str, int]:
    """No temporary file left; every file present parses (uplinks verify their digest,
    pictures are complete PNGs, the report is closed). Returns the count per kind.

    ``killed``: the writer was SIGKILLed, so the hidden temporary of the write it was in
    may remain (``.<name>.<random>.tmp``, never matching an output's name; the next write
    of that file removes it)."""
    counts = {"uplink": 0, "json": 0, "yaml": 0, "png": 0, "html": 0, "temporary": 0}
    if not out_dir.exists():
        return counts
    for path in sorted(p for p in out_dir.rglob("*") if p.is_file()):
        if path.name.endswith(".tmp"):
            assert killed, f"temporary file left: {path}"
            assert path.name.startswith("."), path
            counts["temporary"] += 1
            continue
        if path.parent.name == "uplink" and path.suffix == ".yaml":
            read_uplink(path)           # digest and canonical form
            counts["uplink"] += 1
        elif path.suffix == ".yaml":
            yaml.safe_load(path.read_text())
            counts["yaml"] += 1
        elif path.suffix == ".json":
            json.loads(path.read_text())
            counts["json"] += 1
        elif path.suffix == ".png":
            data = path.read_bytes()
            assert data.startswith(b"\x89PNG\r\n\x1a\n") and data.endswith(
                b"IEND\xaeB`\x82"), f"partial picture: {path}"
            counts["png"] += 1
        elif path.suffix == ".html":
            assert path.read_text().rstrip().endswith("</html>"), f"partial report: {path}"
            counts["html"] += 1
    return counts


_VOLATILE_COLUMNS = {"id", "recorded_utc"}


def history_rows(path: Path, *, relative_paths: bool = True,
                 ignore: tuple[str, ...] = ()) -> dict[str, list[tuple]]:
    """Every row of the history's tables, without row ids and recording times (and with
    uplink paths reduced to the file name when ``relative_paths``, and without the
    ``ignore`` columns), sorted. SQLite or PostgreSQL."""
    from tests.historydb import raw_connection

    conn = raw_connection(path)
    try:
        rows = {}
        for table in ("observations", "uplinks", "approvals", "verifications"):
            cursor = conn.execute(f"SELECT * FROM {table}")
            names = [d[0] for d in cursor.description]
            keep = [i for i, n in enumerate(names)
                    if n not in _VOLATILE_COLUMNS and n not in ignore]
            out = []
            for row in cursor.fetchall():
                values = {names[i]: row[i] for i in keep}
                if relative_paths and table == "uplinks":
                    values["path"] = Path(values["path"]).name
                out.append(tuple(sorted(values.items())))
            rows[table] = sorted(out)
        return rows
    finally:
        conn.close()


def sols_in_history(path: Path) -> dict[int, int]:
    """Observation rows per sol."""
    from tests.historydb import raw_connection

    conn = raw_connection(path)
    try:
        return dict(conn.execute("SELECT sol, count(*) FROM observations GROUP BY sol"))
    finally:
        conn.close()


# --- the corpus, case by case, at batch level ------------------------------------------------


GOOD_TARGET = "T1"


def _case_downlink(mission: RenderedMission, name: str, dest: Path) -> tuple[Path, dict]:
    expect = yaml.safe_load((CASES_DIR / name / "expect.yaml").read_text())
    downlink = mission.copy(100, dest, target_ids=(GOOD_TARGET,))
    for item in (CASES_DIR / name).iterdir():
        if item.name != "expect.yaml":
            shutil.copy2(item, downlink / item.name)   # a targets case replaces targets.yaml
    return downlink, expect


def _check_case_run(run: Run, expect: dict, downlink: Path, out: Path, history: Path,
                    cwd: Path) -> None:
    assert_no_traceback(run)
    line = assert_named(run, expect["file"], expect["reason"])
    assert str(downlink / expect["file"]) in line or expect["file"] == "targets.yaml", line
    assert not (cwd / MARKER).exists() and not (downlink / MARKER).exists()
    counts = assert_outputs_whole(out)
    if expect["stage"] == "targets":
        # An unreadable targets file is input that cannot be read at all (exit 2): the sol's
        # designated targets are unknown, so nothing is measured, written or recorded.
        assert run.code == 2, run.stderr
        assert not out.exists() or not any(out.iterdir())
        assert not history.exists() or sols_in_history(history) == {}
        return
    # Something was rejected, the good pair still went through: exit 1, its uplink written.
    assert run.code == 1, run.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert [p for p in summary["problems"] if Path(p["path"]).name == expect["file"]]
    good = [o for o in summary["observations"] if o["target_id"] == GOOD_TARGET]
    assert [o["status"] for o in good] == ["accepted"], good
    assert [t["status"] for t in summary["targets"]] == ["uplink"]
    assert counts["uplink"] == 1 and counts["html"] == 1
    uplink = read_uplink(out / summary["targets"][0]["uplink"])
    assert uplink.target_id == GOOD_TARGET
    assert sols_in_history(history) == {100: len(summary["observations"])}


@pytest.mark.slow
@pytest.mark.parametrize("name", CASES)
def test_corpus_case_in_a_batch(name, mission, tmp_path, monkeypatch):
    downlink, expect = _case_downlink(mission, name, tmp_path / "downlink")
    monkeypatch.chdir(tmp_path)
    out, history = tmp_path / "out", tmp_path / "history.sqlite"
    run = correct_in_process(downlink, "--out", out, "--history", history)
    _check_case_run(run, expect, downlink, out, history, tmp_path)


#: Cases run through the installed console script in real processes: stderr must be the
#: one-line messages alone (no traceback, no library noise). Every case runs in process
#: (test_corpus_case_in_a_batch); ``make test`` runs a product-stage one (libpng could print
#: on stderr from C) and a targets-stage one as real processes, ``make test-stress`` all.
SUBPROCESS_CASES = ("random_bytes", "memory_bomb", "pvl_syntax_error", "lab_corrupt_png",
                    "lab_sidecar_python_tag", "pair_without_idd_state", "targets_python_tag")
SUBPROCESS_CASES_QUICK = ("lab_corrupt_png", "targets_python_tag")   # C-level noise, exit 2


@pytest.mark.parametrize("cases", [SUBPROCESS_CASES_QUICK,
                                   pytest.param(SUBPROCESS_CASES, marks=pytest.mark.stress)],
                         ids=["two", "all"])
def test_corpus_cases_through_the_console_script(cases, mission, tmp_path):
    procs = {}
    for name in cases:
        work = tmp_path / name
        downlink, expect = _case_downlink(mission, name, work / "downlink")
        args = [str(EPEC_CORRECT), str(downlink), "--out", str(work / "out"),
                "--history", str(work / "history.sqlite"), "--new-history"]
        procs[name] = (subprocess.Popen(args, cwd=work, stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE, text=True, env=quiet_env()),
                       expect, downlink, work)
    for name, (proc, expect, downlink, work) in procs.items():
        stdout, stderr = proc.communicate(timeout=180)
        run = Run(proc.returncode, stdout, stderr)
        _check_case_run(run, expect, downlink, work / "out", work / "history.sqlite", work)
        for line in error_lines(run):     # every stderr line is a "<path>: <reason>" line
            assert line.startswith((str(downlink), "epec-correct: ")), (name, line)


# --- paths that are not what they claim ------------------------------------------------------


def test_downlink_paths_that_are_not_directories(mission, tmp_path):
    a_file = tmp_path / "a-file"
    a_file.write_text("not a directory\n")
    broken = tmp_path / "broken-link"
    broken.symlink_to(tmp_path / "nowhere")
    missing = tmp_path / "no" / "such" / "dir"
    for path, reason in ((a_file, "is not a directory"), (broken, "is a broken link"),
                         (missing, "does not exist")):
        out = tmp_path / f"out-{path.name}"
        run = correct_in_process(path, "--out", out, "--history", tmp_path / "h.sqlite")
        assert run.code == 2, run.stderr
        assert_no_traceback(run)
        lines = error_lines(run)
        assert len(lines) == 1 and str(path) in lines[0] and reason in lines[0], lines
        assert not out.exists()


def test_products_that_are_not_regular_files_are_named(mission, tmp_path):
    """A broken link, a folder and a named pipe with product names: each named in one line
    (a pipe is never opened: reading it would hang the run), the good pairs processed."""
    downlink = mission.copy(100, tmp_path / "downlink")
    (downlink / "1F000000001EFFLINKP1100L0M1.IMG").symlink_to(tmp_path / "gone.IMG")
    (downlink / "1F000000002EFFDIRSP1100L0M1.IMG").mkdir()
    os.mkfifo(downlink / "1F000000003EFFFIFOP1100L0M1.IMG")
    (downlink / "LAB_L.png").symlink_to("/dev/zero")
    run = correct_in_process(downlink, "--out", tmp_path / "out",
                             "--history", tmp_path / "h.sqlite")
    assert_no_traceback(run)
    assert run.code == 1, run.stderr
    for name in ("1F000000001EFFLINKP1100L0M1.IMG", "1F000000002EFFDIRSP1100L0M1.IMG",
                 "1F000000003EFFFIFOP1100L0M1.IMG", "LAB_L.png"):
        assert_named(run, name, "not a regular file")
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert [t["status"] for t in summary["targets"]] == ["uplink", "uplink"]


def test_output_folder_that_cannot_be_created(mission, tmp_path):
    downlink = mission.copy(100, tmp_path / "downlink", target_ids=(GOOD_TARGET,))
    blocker = tmp_path / "a-file"
    blocker.write_text("x\n")
    history = tmp_path / "h.sqlite"
    run = correct_in_process(downlink, "--out", blocker / "out", "--history", history)
    assert run.code == 2, run.stderr
    assert_no_traceback(run)
    assert_named(run, str(blocker / "out"), "cannot write")
    assert not history.exists()        # a run that exits 2 creates no history (SPEC §4)
    assert blocker.read_text() == "x\n"


# --- the history database --------------------------------------------------------------------


@pytest.mark.parametrize("damage", ["random_bytes", "truncated", "pages_overwritten"])
def test_corrupt_history_is_refused_and_left_alone(damage, mission, tmp_path):
    downlink = mission.copy(100, tmp_path / "downlink", target_ids=(GOOD_TARGET,))
    history = tmp_path / "h.sqlite"
    rng = np.random.default_rng(8)
    if damage == "random_bytes":
        junk = rng.bytes(8192)
    else:                                      # a real history of sol 101, then damaged
        assert correct_in_process(mission.copy(101, tmp_path / "sol101"), "--out",
                                  tmp_path / "out101", "--history", history).code == 0
        sqlite3.connect(history).execute("VACUUM").connection.close()   # one file, no WAL
        good = history.read_bytes()
        if damage == "truncated":
            junk = good[: len(good) // 2 + 100]
        else:                                  # every page after the first overwritten
            junk = good[:4096] + rng.bytes(len(good) - 4096)
    history.write_bytes(junk)
    run = correct_in_process(downlink, "--out", tmp_path / "out", "--history", history)
    assert run.code == 2, run.stderr
    assert_no_traceback(run)
    line = assert_named(run, str(history), "")
    assert "corrupt" in line or "not an SQLite database" in line or "malformed" in line, line
    assert history.read_bytes() == junk        # never "repaired" by overwriting
    assert not (tmp_path / "out" / "uplink").exists()


def test_locked_history_fails_cleanly_then_a_rerun_records_once(mission, tmp_path):
    downlink = mission.copy(100, tmp_path / "downlink", target_ids=(GOOD_TARGET,))
    history = tmp_path / "h.sqlite"
    first = correct_in_process(mission.copy(101, tmp_path / "sol101"), "--out",
                               tmp_path / "out101", "--history", history)
    assert first.code == 0, first.stderr
    before = history_rows(history)

    holder = sqlite3.connect(history, isolation_level=None, check_same_thread=False)
    holder.execute("BEGIN EXCLUSIVE")
    release = threading.Timer(30.0, holder.rollback)   # never leave the lock behind
    release.start()
    try:
        run = correct_in_process(downlink, "--out", tmp_path / "out", "--history", history)
    finally:
        release.cancel()
        holder.rollback()
        holder.close()
    assert run.code == 2, run.stderr
    assert_no_traceback(run)
    assert_named(run, str(history), "locked")
    assert history_rows(history) == before
    # The history transaction comes before the files: no uplink exists unrecorded.
    assert assert_outputs_whole(tmp_path / "out")["uplink"] == 0
    assert not (tmp_path / "out" / "summary.json").exists()

    rerun = correct_in_process(downlink, "--out", tmp_path / "out", "--history", history)
    assert rerun.code == 0, rerun.stderr
    assert sols_in_history(history) == {100: 1, 101: 1}


# --- targets that lie ------------------------------------------------------------------------


def test_observations_listed_under_the_wrong_target(mission, tmp_path):
    """T1's pair listed under T2 and T2's under T1: no command is built from a pair imaged
    far from the target it is listed under."""
    downlink = mission.copy(100, tmp_path / "downlink")
    targets = mission.targets(100)
    first, second = targets["targets"]
    first["observations"], second["observations"] = second["observations"], \
        first["observations"]
    (downlink / "targets.yaml").write_text(yaml.safe_dump(targets, sort_keys=False))
    out = tmp_path / "out"
    run = correct_in_process(downlink, "--out", out, "--history", tmp_path / "h.sqlite")
    assert_no_traceback(run)
    assert run.code == 1, run.stderr
    assert not (out / "uplink").exists() or not any((out / "uplink").iterdir())
    for target_id in ("T1", "T2"):
        assert_named(run, f"target {target_id}", "no uplink")
    assert_outputs_whole(out)


def test_yaml_object_tags_never_execute(mission, tmp_path):
    downlink = mission.copy(100, tmp_path / "downlink", target_ids=(GOOD_TARGET,))
    marker = tmp_path / MARKER
    (downlink / "targets.yaml").write_text(
        "schema: epec-targets/1\nvehicle: MER1\ntargets:\n"
        f"  - !!python/object/apply:os.system ['touch {marker}']\n"
        f"  - !!python/object/new:subprocess.Popen [['touch', '{marker}']]\n")
    config = tmp_path / "config.yaml"
    config.write_text(f"!!python/object/apply:os.system ['touch {marker}']\n")
    for extra in ((), ("--config", config)):
        run = forked_at_once({"correct": [EPEC_CORRECT, downlink, "--out", tmp_path / "out",
                                          "--history", tmp_path / "h.sqlite", *extra,
                                          "--new-history"]}, cwd=tmp_path)["correct"]
        assert run.code == 2, run.stderr
        assert_no_traceback(run)
        assert len(error_lines(run)) == 1, run.stderr
        assert not marker.exists()


@pytest.mark.parametrize("kind", ["broken_link", "folder", "pipe"])
def test_targets_file_that_is_not_a_file_is_named_not_ignored(kind, mission, tmp_path):
    """A ``targets.yaml`` that cannot be read must stop the sol (exit 2), never turn it
    silently into a monitoring sol; a pipe is never opened (it would hang the run)."""
    downlink = mission.copy(100, tmp_path / "downlink", target_ids=(GOOD_TARGET,))
    targets = downlink / "targets.yaml"
    targets.unlink()
    {"broken_link": lambda: targets.symlink_to(tmp_path / "gone.yaml"),
     "folder": targets.mkdir, "pipe": lambda: os.mkfifo(targets)}[kind]()
    out = tmp_path / "out"
    run = correct_in_process(downlink, "--out", out, "--history", tmp_path / "h.sqlite")
    assert run.code == 2, run.stderr
    assert_no_traceback(run)
    assert_named(run, str(targets), "targets")
    assert not out.exists()


def test_pipes_and_devices_given_as_files_never_hang(mission, tmp_path):
    """``--config``, ``--targets`` and ``epec-review UPLINK`` naming a pipe or a device are
    refused in one line (exit 2) without being opened: reading one would block forever.
    The five commands run at once as forks (``forked_at_once``)."""
    downlink = mission.copy(100, tmp_path / "downlink", target_ids=(GOOD_TARGET,))
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    commands = {
        "config-fifo": [EPEC_CORRECT, downlink, "--config", fifo],
        "config-device": [EPEC_CORRECT, downlink, "--config", "/dev/zero"],
        "targets-fifo": [EPEC_CORRECT, downlink, "--targets", fifo],
        "review-fifo": [EPEC_REVIEW, fifo],
        "review-device": [EPEC_REVIEW, "/dev/zero"],
    }
    for name, argv in commands.items():
        argv += ["--history", tmp_path / f"{name}.sqlite"]
        if argv[0] == EPEC_CORRECT:
            argv += ["--out", tmp_path / f"out-{name}", "--new-history"]
    runs = forked_at_once(commands, cwd=tmp_path, timeout_s=120)   # a hang fails the test
    for name, run in runs.items():
        assert_no_traceback(run)
        assert run.code == 2, (name, run.stderr)
        assert len(error_lines(run)) == 1 and "not a regular file" in run.stderr, (name,
                                                                                   run.stderr)
        assert not (tmp_path / f"out-{name}" / "uplink").exists(), name


@pytest.mark.parametrize("kind", ["a_folder", "under_a_file"])
def test_history_path_that_cannot_be_a_database(kind, mission, tmp_path):
    downlink = mission.copy(100, tmp_path / "downlink", target_ids=(GOOD_TARGET,))
    if kind == "a_folder":
        history = tmp_path / "history.sqlite"
        history.mkdir()
    else:
        (tmp_path / "a-file").write_text("x\n")
        history = tmp_path / "a-file" / "history.sqlite"
    run = correct_in_process(downlink, "--out", tmp_path / "out", "--history", history)
    assert run.code == 2, run.stderr
    assert_no_traceback(run)
    assert len(error_lines(run)) == 1
    assert_named(run, str(history), "")
    assert not (tmp_path / "out" / "uplink").exists()
