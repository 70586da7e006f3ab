"""Nothing but the command ``epec-correct`` computed can pass review (issue 13).

Before issue 13, uplinks rewritten with the tool's own writer (a valid digest) and joints
re-solved with its own IK were GO and approved: the designated target moved 5 cm, a failed
ray-gap check marked passed, the gravity sag dropped, another IK branch, a made-up sol and
target, ``sol: 0`` or the neighbours' product ids switching the vicinity check off; approving
one inserted it into the history as an uplink, a failed second approval deleted the valid
one, and an uplink rewritten after approval did not say its approval was stale.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from epec_ground.arm import load_arm
from epec_ground.base.errors import HistoryError, InputError
from epec_ground.history import History, UplinkRecord
from epec_ground.history.ledger import LedgerRefusal
from epec_ground.review import approve, review_uplink
from epec_ground.uplink import approval_path_for, read_uplink, write_uplink
from tests.historydb import raw_connection
from tests.review.test_tampering import copy_history, sol_uplinks  # noqa: F401 (fixture)


@pytest.fixture()
def corrected(sol_uplinks):  # noqa: F811 (the imported fixture)
    """Sol 100 corrected once: (uplink paths by target, history path)."""
    paths, history, _out = sol_uplinks
    return paths, history


def _document(path) -> dict:
    doc = read_uplink(path).to_dict()
    doc.pop("digest", None)
    return json.loads(json.dumps(doc))


def _resolve(doc: dict, *, branch: int = 0) -> dict:
    """Re-solve the joints for the document's command point with the tool's own IK, so
    ``ik_consistency`` and ``command_point`` pass: what an insider would do."""
    arm = load_arm(doc["vehicle"])
    command = doc["command"]
    command["position_m"] = list(np.add(doc["designated_position_m"],
                                        doc["correction"]["correction_m"]))
    branches = arm.inverse_all(command["position_m"], command["approach"], tool=doc["tool"],
                               seed=command["joints_rad"], gravity=command.get("gravity"))
    command["joints_rad"] = [float(q) for q in branches[branch]]
    return doc


def _forgeries(path) -> dict[str, dict]:
    original = _document(path)

    def edited(change):
        doc = json.loads(json.dumps(original))
        change(doc)
        return doc

    def moved(offset_m):
        def change(doc):
            doc["designated_position_m"][0] -= offset_m
            _resolve(doc)
        return change

    def ray_gap_passed(doc):
        doc["checks"] = [{**c, "value": 0.009} if c["name"] == "ray_gap" else c
                         for c in doc["checks"]]

    def no_gravity(doc):
        doc["command"].pop("gravity")
        _resolve(doc)

    forgeries = {
        "target moved 5 cm": edited(moved(0.05)),
        "target moved 15 cm": edited(moved(0.15)),
        "ray gap of 9 mm marked passed": edited(ray_gap_passed),
        "gravity sag dropped": edited(no_gravity),
        "made-up sol and target": edited(lambda d: d.update(sol=777, target_id="T99")),
        "sol 0": edited(lambda d: d.update(sol=0)),
        "neighbours' ids": edited(lambda d: d["correction"].update(
            observations=["1F137110861EFFSM01P1100L0M1", "1F137110861EFFSM01P1100R0M1"])),
    }
    arm = load_arm(original["vehicle"])
    branches = arm.inverse_all(original["command"]["position_m"],
                               original["command"]["approach"], tool=original["tool"],
                               seed=original["command"]["joints_rad"],
                               gravity=original["command"].get("gravity"))
    if len(branches) > 1:
        forgeries["another IK branch"] = edited(lambda d: _resolve(d, branch=1))
    return forgeries


def test_forged_uplinks_with_valid_digests_are_never_go(corrected, tmp_path):
    """Each forgery has a valid digest and passes the checks that read only the file
    (command point, IK, joint limits); it is DO NOT UPLINK because the history never
    recorded it (``issued``), and approving it is refused and inserts nothing."""
    paths, history_path = corrected
    with History.open(history_path, read_only=True) as history:
        uplinks_before = history.counts()["uplinks"]
        forgeries = _forgeries(paths["T1"])
        assert len(forgeries) >= 7
        for name, doc in forgeries.items():
            forged = tmp_path / f"{doc['vehicle']}_sol{int(doc['sol']):04d}_{doc['target_id']}.yaml"
            write_uplink(forged, doc)
            result = review_uplink(forged, history=history)
            failed = {c.name for c in result.failed}
            assert not result.passed, name
            assert "issued" in failed, (name, failed)
            assert not {"digest", "command_point"} & failed, (name, failed)
            with pytest.raises(InputError, match="approval refused"):
                approve(result, "J. Smith", history)
    conn = raw_connection(history_path)
    assert tuple(conn.execute("SELECT count(*) FROM uplinks").fetchone()) == (uplinks_before,)
    conn.close()


def test_review_re_derives_even_a_forgery_the_history_records(corrected, tmp_path):
    """A forgery inserted into the history as if issued (a tampered history): the
    re-derivations still catch it, from the recorded targets file, observation, labels and
    imaged joints, with no trust in the file or its history row."""
    paths, history_path = corrected
    copy = copy_history(history_path, tmp_path / "history.sqlite")
    expected = {"target moved 5 cm": "designated_point", "target moved 15 cm":
                "designated_point", "gravity sag dropped": "gravity",
                "another IK branch": "joint_branch"}
    forgeries = _forgeries(paths["T1"])
    with History.open(copy) as history:
        for name, check in expected.items():
            if name not in forgeries:
                continue
            forged = tmp_path / name.replace(" ", "_") / paths["T1"].name
            forged.parent.mkdir()
            write_uplink(forged, forgeries[name])
            doc = read_uplink(forged)
            history.record_sol(doc.vehicle, doc.sol, [],
                               [UplinkRecord.from_document(doc, forged)])
            result = review_uplink(forged, history=history)
            failed = {c.name for c in result.failed}
            assert "issued" not in failed, (name, failed)
            assert check in failed, (name, failed)
        observation = dict(_document(paths["T1"]))
        observation["correction"]["correction_m"][2] += 0.004      # 4 mm off the recorded
        _resolve(observation)
        forged = tmp_path / "shifted" / paths["T1"].name
        forged.parent.mkdir()
        write_uplink(forged, observation)
        doc = read_uplink(forged)
        history.record_sol(doc.vehicle, doc.sol, [], [UplinkRecord.from_document(doc, forged)])
        failed = {c.name for c in review_uplink(forged, history=history).failed}
        assert "observation" in failed, failed


def test_an_honest_uplink_passes_every_re_derivation(corrected):
    paths, history_path = corrected
    with History.open(history_path, read_only=True) as history:
        for path in paths.values():
            result = review_uplink(path, history=history)
            assert result.passed, [(c.name, c.reason) for c in result.failed]
            names = {c.name for c in result.checks}
            assert {"issued", "observation", "designated_point", "gravity",
                    "joint_branch"} <= names


def test_a_failed_second_approval_keeps_the_valid_one(corrected, tmp_path, monkeypatch):
    """A first approval is written and recorded; a second one whose history write fails
    (locked) leaves the first approval file byte for byte."""
    paths, history_path = corrected
    copy = copy_history(history_path, tmp_path / "history.sqlite")
    uplink = tmp_path / paths["T2"].name
    uplink.write_bytes(paths["T2"].read_bytes())
    with History.open(copy) as history:
        result = review_uplink(uplink, history=history)
        assert result.passed, [(c.name, c.reason) for c in result.failed]
        approve(result, "A. First", history)
        first = approval_path_for(uplink).read_bytes()

        def locked(*_args, **_kwargs):
            raise HistoryError("database is locked by another process (waited 5 s)")

        monkeypatch.setattr(history, "record_approval", locked)
        with pytest.raises(HistoryError):
            approve(result, "B. Second", history)
    assert approval_path_for(uplink).read_bytes() == first


def test_an_uplink_rewritten_after_approval_shows_its_approval_stale(corrected, tmp_path):
    paths, history_path = corrected
    uplink = tmp_path / paths["T1"].name
    uplink.write_bytes(paths["T1"].read_bytes())
    copy = copy_history(history_path, tmp_path / "history.sqlite")
    with History.open(copy) as history:
        approve(review_uplink(uplink, history=history), "J. Smith", history)
        doc = _document(uplink)
        doc["provenance"]["software_version"] += "+rewritten"
        write_uplink(uplink, doc)
        result = review_uplink(uplink, history=history)
    assert any("STALE" in note for note in result.notes), result.notes
    assert not result.passed


def test_an_approval_is_never_replaced(corrected, tmp_path):
    paths, history_path = corrected
    uplink = tmp_path / paths["T1"].name
    uplink.write_bytes(paths["T1"].read_bytes())
    with History.open(copy_history(history_path, tmp_path / "history.sqlite")) as history:
        result = review_uplink(uplink, history=history)
        approve(result, "A. First", history, approved_utc="2026-12-12T12:00:00Z")
        first = approval_path_for(uplink).read_bytes()
        with pytest.raises(InputError, match="is newer than"):
            approve(result, "B. Older", history, approved_utc="2026-12-12T11:00:00Z")
        assert approval_path_for(uplink).read_bytes() == first
        # a newer approval of an approved command is refused too: only a prepared command
        # can be approved (SPEC §5), so the first approval and its export stand
        with pytest.raises(LedgerRefusal, match="is approved: only a prepared command"):
            approve(result, "C. Newer", history, approved_utc="2026-12-12T13:00:00Z")
    assert approval_path_for(uplink).read_bytes() == first


def test_a_targets_file_outside_the_downlink_folder_is_found_again(tmp_path_factory):
    """``epec-correct --targets`` elsewhere records the file by its absolute path, and
    review re-derives the designated point from it (before: "no longer the one recorded",
    so every such command failed review); the file changed afterwards is still caught."""
    import shutil

    from tests.e2e.test_hardening import correct_in_process, render_mission

    mission = render_mission(tmp_path_factory.getbasetemp())
    work = tmp_path_factory.mktemp("outside-targets")
    downlink = mission.copy(100, work / "downlink")
    elsewhere = work / "planning" / "sol100-targets.yaml"
    elsewhere.parent.mkdir()
    shutil.move(downlink / "targets.yaml", elsewhere)
    out, history = work / "out", work / "history.sqlite"
    run = correct_in_process(downlink, "--targets", elsewhere, "--out", out, "--history", history)
    assert run.code == 0, run.stderr
    uplinks = sorted((out / "uplink").glob("*.yaml"))
    assert uplinks
    with History.open(history, read_only=True) as opened:
        for path in uplinks:
            recorded = [i.path for i in read_uplink(path).provenance.inputs]
            assert str(elsewhere.resolve()) in recorded, recorded
            result = review_uplink(path, history=opened)
            assert result.passed, [(c.name, c.reason) for c in result.failed]
        elsewhere.write_text(elsewhere.read_text(encoding="utf-8") + "\n# edited\n",
                             encoding="utf-8")
        failed = {c.name for c in review_uplink(uplinks[0], history=opened).failed}
        assert "designated_point" in failed, failed
