"""Several ``epec-correct`` runs at once on one mission history (SPEC §4, issue 8).

- Two real processes correcting different sols against the same history at the same moment
  (several rounds, the first on a history that does not exist yet, so both also race to
  create and migrate it) lose no record: each sol is recorded whole, with the uplinks each
  process wrote. They are forks of the warm test process (``forked_correct``: both reach
  the history within milliseconds of each other, not after seconds of imports).
- ``--workers 2`` over three sols gives what a serial run gives: byte-identical
  ``summary.json`` and uplink files and the same history rows (the measuring runs in worker
  processes; the history stage runs in sol order in the parent).
"""

from __future__ import annotations

import subprocess

import pytest

from epec_ground.uplink import read_uplink
from tests.e2e.test_hardening import (
    EPEC_CORRECT,
    SOL_TARGETS,
    Run,
    assert_no_traceback,
    assert_outputs_whole,
    correct_in_process,
    forked_correct,
    forked_run,
    history_rows,
    quiet_env,
    render_mission,
    sols_in_history,
)
from tests.historydb import copy_history, raw_connection

ROUNDS = 3
CONCURRENT_SOLS = (101, 102)


def _uplink_digests(out_dir) -> set[str]:
    return {read_uplink(p).digest for p in (out_dir / "uplink").glob("*.yaml")}


def _recorded_digests(history) -> set[str]:
    conn = raw_connection(history)
    try:
        return {row[0] for row in conn.execute("SELECT digest FROM uplinks")}
    finally:
        conn.close()


@pytest.mark.slow
def test_two_processes_on_one_history_lose_no_record(tmp_path_factory, new_history):
    """On both backends: SQLite's file locks, PostgreSQL's writer lock (issue 25)."""
    mission = render_mission(tmp_path_factory.getbasetemp())
    work = tmp_path_factory.mktemp("concurrent")
    downlinks = {sol: mission.copy(sol, work / f"sol{sol}") for sol in (100, *CONCURRENT_SOLS)}
    seeded = new_history(str(work / "seeded.sqlite"))
    assert correct_in_process(downlinks[100], "--out", work / "out100",
                              "--history", seeded).code == 0

    for round_index in range(ROUNDS):
        if round_index > 0:                      # round 0: both create the history
            history = copy_history(seeded, work / f"history{round_index}.sqlite")
        else:
            history = new_history(str(work / f"history{round_index}.sqlite"))
        procs = {}
        for sol in CONCURRENT_SOLS:
            out = work / f"round{round_index}" / f"sol{sol}"
            streams = work / f"round{round_index}-sol{sol}"
            procs[sol] = (out, streams, forked_correct(
                downlinks[sol], "--out", out, "--history", history, "--new-history", cwd=work,
                streams=streams))
        written = set()
        for sol, (out, streams, pid) in procs.items():
            run = forked_run(pid, streams)
            assert_no_traceback(run)
            assert run.code == 0, (round_index, sol, run.stderr)
            assert_outputs_whole(out)
            written |= _uplink_digests(out)
        expected = {sol: SOL_TARGETS[sol] for sol in CONCURRENT_SOLS}
        if round_index > 0:
            expected[100] = SOL_TARGETS[100]
        assert sols_in_history(history) == expected, round_index
        assert written <= _recorded_digests(history), round_index
        assert len(written) == sum(SOL_TARGETS[s] for s in CONCURRENT_SOLS)


@pytest.mark.slow
def test_workers_give_the_serial_results(tmp_path_factory):
    mission = render_mission(tmp_path_factory.getbasetemp())
    work = tmp_path_factory.mktemp("workers")
    downlinks = [mission.copy(sol, work / f"sol{sol}") for sol in SOL_TARGETS]
    serial = correct_in_process(*downlinks, "--out", work / "serial",
                                "--history", work / "serial.sqlite")
    assert serial.code == 0, serial.stderr
    proc = subprocess.run([str(EPEC_CORRECT), *map(str, downlinks), "--workers", "2",
                           "--out", str(work / "parallel"), "--history",
                           str(work / "parallel.sqlite"), "--new-history"], cwd=work,
                          capture_output=True,
                          text=True, env=quiet_env(), timeout=300)
    parallel = Run(proc.returncode, proc.stdout, proc.stderr)
    assert_no_traceback(parallel)
    assert parallel.code == 0, parallel.stderr

    for sol in SOL_TARGETS:
        a = work / "serial" / "MER1" / f"sol{sol:04d}"
        b = work / "parallel" / "MER1" / f"sol{sol:04d}"
        assert (a / "summary.json").read_bytes() == (b / "summary.json").read_bytes(), sol
        uplinks_a = {p.name: p.read_bytes() for p in (a / "uplink").glob("*.yaml")}
        uplinks_b = {p.name: p.read_bytes() for p in (b / "uplink").glob("*.yaml")}
        assert len(uplinks_a) == SOL_TARGETS[sol] and uplinks_a == uplinks_b, sol
        assert_outputs_whole(b)
    assert history_rows(work / "serial.sqlite") == history_rows(work / "parallel.sqlite")
    assert sols_in_history(work / "parallel.sqlite") == SOL_TARGETS
