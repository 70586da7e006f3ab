"""``epec-correct`` killed with SIGKILL at random moments (SPEC §4, DESIGN: atomic writes, one
history transaction per sol; issue 8).

The history already holds sol 100; sol 101 is corrected in a real process that is killed
after a seeded random delay: a fork of the test process, which has already run
``epec-correct`` once in process (``test_hardening.forked_correct``), so the child runs
``epec-correct``'s ``main`` at once, without the seconds of imports and kernel loading a
fresh console script spends before it touches a file (the console script itself runs in
``test_integrity``, ``test_hardening`` and ``test_concurrency``). The delays are spread
over the duration of an unkilled reference run measured first in the same session: half
of them anywhere from start-up to the end, half from the moment its first output appeared
to the end (where the writes and the history transaction are), each half stratified (one
delay drawn in each of equal slices of its span, so a few kills already cover it evenly).
``make test`` kills 12 runs, ``make test-stress`` 24. After every kill:

- the history passes ``PRAGMA integrity_check`` and holds the whole of sol 101 or none of it
  (sol 100 untouched);
- every output file present parses (uplinks verify their digest, pictures and report are
  complete) and no temporary file is left behind;
- a rerun exits 0, writes uplink files byte-identical to the unkilled reference run,
  leaves exactly the reference's history rows (no duplicates) and removes the hidden
  temporary file a kill in the middle of a write leaves behind.
"""

from __future__ import annotations

import os
import signal
import sqlite3
import time

import numpy as np
import pytest

from tests.e2e.test_hardening import (
    assert_outputs_whole,
    correct_in_process,
    forked_correct,
    forked_run,
    history_rows,
    render_mission,
    sols_in_history,
)

KILL_SEED = 8


def _integrity(path) -> str:
    conn = sqlite3.connect(path)
    try:
        return conn.execute("PRAGMA integrity_check").fetchone()[0]
    finally:
        conn.close()


def _uplink_bytes(out_dir) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((out_dir / "uplink").glob("*.yaml"))}


def kill_delays_s(kills: int, duration_s: float, first_output_s: float,
                  rng: np.random.Generator) -> np.ndarray:
    """``kills // 2`` delays over the whole run and the rest from the first output to just
    after the end, one uniform draw in each equal slice of its span, sorted."""
    def stratified(lo_s: float, hi_s: float, count: int) -> np.ndarray:
        edges = np.linspace(lo_s, hi_s, count + 1)
        return edges[:-1] + rng.uniform(size=count) * np.diff(edges)

    return np.sort(np.concatenate([stratified(0.0, duration_s, kills // 2),
                                   stratified(first_output_s, 1.02 * duration_s,
                                              kills - kills // 2)]))


def test_kill_delays_cover_each_half_evenly():
    delays = kill_delays_s(8, 4.0, 2.0, np.random.default_rng(KILL_SEED))
    assert len(delays) == 8 and np.all(np.diff(delays) >= 0)
    assert np.all((delays >= 0.0) & (delays <= 1.02 * 4.0))
    anywhere = kill_delays_s(8, 4.0, 4.0, np.random.default_rng(1))[:4]
    assert [int(d) for d in anywhere] == [0, 1, 2, 3]      # one kill in each second


@pytest.mark.slow
@pytest.mark.parametrize("kills", [12, pytest.param(24, marks=pytest.mark.stress)])
def test_sigkill_at_random_moments_never_corrupts_or_duplicates(kills, tmp_path_factory):
    mission = render_mission(tmp_path_factory.getbasetemp())
    work = tmp_path_factory.mktemp("crash")
    downlink = mission.copy(101, work / "downlink")
    seeded = work / "seeded.sqlite"          # the history after sol 100
    first = correct_in_process(mission.copy(100, work / "sol100"), "--out", work / "out100",
                               "--history", seeded)
    assert first.code == 0, first.stderr
    assert sols_in_history(seeded) == {100: 2}
    seeded_rows = history_rows(seeded)

    def fresh_history(name):
        """A copy of the sol-100 history (SQLite's backup API: WAL content included)."""
        path = work / f"{name}.sqlite"
        source, target = sqlite3.connect(seeded), sqlite3.connect(path)
        try:
            source.backup(target)
        finally:
            source.close()
            target.close()
        return path

    # The unkilled reference: its duration, and when its first output appeared, set the
    # spread of the kill delays.
    reference_history = fresh_history("reference")
    start = time.monotonic()
    reference = forked_correct(downlink, "--out", work / "ref", "--history", reference_history,
                               cwd=work, streams=work / "ref")
    first_output_s = None
    while (ended := os.waitpid(reference, os.WNOHANG))[0] == 0:
        if first_output_s is None and (work / "ref").exists():
            first_output_s = time.monotonic() - start
        time.sleep(0.002)
    duration_s = time.monotonic() - start
    assert os.waitstatus_to_exitcode(ended[1]) == 0, (work / "ref.stderr").read_text()
    first_output_s = duration_s if first_output_s is None else first_output_s
    reference_uplinks = _uplink_bytes(work / "ref")
    assert len(reference_uplinks) == 1
    reference_rows = history_rows(reference_history)
    assert sols_in_history(reference_history) == {100: 2, 101: 1}

    # Half the kills anywhere in the run (start-up, reading, measuring), half from the first
    # output on (pictures, uplinks, summary, report, the history transaction).
    delays_s = kill_delays_s(kills, duration_s, first_output_s,
                             np.random.default_rng(KILL_SEED))
    outcomes = {"none": 0, "whole": 0}
    temporaries = 0
    for kill, delay_s in enumerate(delays_s):
        history = fresh_history(f"kill{kill:02d}")
        out = work / f"out{kill:02d}"
        pid = forked_correct(downlink, "--out", out, "--history", history, cwd=work)
        time.sleep(float(delay_s))
        os.kill(pid, signal.SIGKILL)
        assert forked_run(pid).code in (0, -signal.SIGKILL), kill

        assert _integrity(history) == "ok", kill
        sols = sols_in_history(history)
        assert sols in ({100: 2}, {100: 2, 101: 1}), (kill, sols)
        if sols == {100: 2}:
            outcomes["none"] += 1
            assert history_rows(history) == seeded_rows, kill
        else:
            outcomes["whole"] += 1
            # Killed between the sol's transaction and its files: its uplinks are still
            # 'pending' (issue 13), the rerun below reconciles them.
            assert history_rows(history, ignore=("state", "writer")) == history_rows(
                reference_history, ignore=("state", "writer")), kill
        temporaries += assert_outputs_whole(out, killed=True)["temporary"]

        rerun = correct_in_process(downlink, "--out", out, "--history", history)
        assert rerun.code == 0, (kill, rerun.stderr)
        assert _uplink_bytes(out) == reference_uplinks, kill
        assert history_rows(history) == reference_rows, kill
        assert _integrity(history) == "ok", kill
        assert assert_outputs_whole(out)["temporary"] == 0, kill   # debris cleaned up
    assert sum(outcomes.values()) == kills
    print(f"{kills} kills over {duration_s:.2f} s (first output at {first_output_s:.2f} s): "
          f"sol absent {outcomes['none']}, whole "
          f"{outcomes['whole']}; hidden temporaries left by a kill {temporaries}")
