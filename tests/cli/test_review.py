"""``epec-review``: checks re-derived from the file, diff, approval, exit codes."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from epec_ground.arm import load_arm
from epec_ground.checks import Check
from epec_ground.cli.review import main
from epec_ground.history import History, ObservationRecord
from epec_ground.uplink import (
    CommandValues,
    CorrectionValues,
    ProvenanceValues,
    approval_path_for,
    build_uplink,
    canonical_bytes,
    read_approval,
    read_uplink,
    write_uplink,
)

ARM = load_arm("MER1")
JOINTS_IMAGED_RAD = np.array([0.1, -0.8, 2.0, -1.2, 0.3])
GRAVITY = np.array([0.05, 0.0, 1.0]) / np.linalg.norm([0.05, 0.0, 1.0])
RAY_GAP_OK = Check("ray_gap", True, 4e-4, 3e-3)


def make_uplink(path, *, correction_m=(0.0021, -0.0012, 0.0034), sol=698, target_id="T1",
                joints_offset_rad=(0.0,) * 5, joints_rad=None, observations=("L698", "R698"),
                recorded=(RAY_GAP_OK,), designated_offset_m=(0.0, 0.0, 0.0), prepared_by=None):
    """A self-consistent uplink: joints from the arm's own IK with gravity sag, command point
    = designated + correction; ``joints_offset_rad`` breaks the consistency on purpose."""
    pose = ARM.forward(JOINTS_IMAGED_RAD, tool="MB", gravity=GRAVITY)
    correction = np.asarray(correction_m, dtype=float)
    designated = (pose.position - np.array([0.0021, -0.0012, 0.0034])
                  + np.asarray(designated_offset_m, dtype=float))
    position = designated + correction
    if joints_rad is None:
        joints_rad = ARM.inverse(position, pose.approach, tool="MB", seed=JOINTS_IMAGED_RAD,
                                 gravity=GRAVITY) + np.asarray(joints_offset_rad)
    doc = build_uplink(
        vehicle="MER1", sol=sol, target_id=target_id, tool="MB",
        command=CommandValues(joints_rad, position, pose.approach, GRAVITY),
        designated_position_m=designated,
        correction=CorrectionValues(correction, "fresh", list(observations)),
        checks=list(recorded),
        provenance=ProvenanceValues("0.1.0", "c" * 64,
                                    [{"path": "sol0698/L698.IMG", "sha256": "d" * 64}]),
        prepared_by=prepared_by)
    return write_uplink(path, doc)


@pytest.fixture(scope="module")
def issued(sol_100_corrected):
    """Sol 100 of the shared rendered mission through ``epec-correct --operator alice``
    (once a session, tests/conftest.py): real uplinks (T1, T2) and the history every
    re-derivation of the review reads. Tests copy what they write (:func:`issued_copy`)."""
    paths, history, _out, downlink = sol_100_corrected
    return paths, history, downlink


@pytest.fixture(scope="module")
def issued_bare(tmp_path_factory):
    """T1 of sol 100 through ``epec-correct`` as a version before ``prepared_by`` wrote it
    (no ``--operator``, no login name): the uplink names no preparer."""
    import epec_ground.uplink
    import epec_ground.uplink.schema

    with pytest.MonkeyPatch.context() as patch:     # --operator's default and build_uplink's
        for module in (epec_ground.uplink, epec_ground.uplink.schema):
            patch.setattr(module, "login_name", lambda: None)
        return _correct_sol_100(tmp_path_factory, "bare", target_ids=("T1",))


def _correct_sol_100(tmp_path_factory, name, *args, target_ids=None):
    from tests.e2e.test_hardening import correct_in_process, render_mission

    mission = render_mission(tmp_path_factory.getbasetemp())
    work = tmp_path_factory.mktemp(f"review-{name}")
    out, history = work / "out", work / "history.sqlite"
    done = correct_in_process(mission.copy(100, work / "downlink", target_ids=target_ids),
                              "--out", out, "--history", history, *args)
    assert done.code == 0, done.stderr
    uplinks = {read_uplink(p).target_id: p for p in sorted((out / "uplink").glob("*.yaml"))}
    return uplinks, history, work / "downlink"


def issued_copy(issued, tmp_path, folder="uplink"):
    """The issued uplinks copied into ``tmp_path/folder`` (approvals are written beside
    them) and a copy of the history: (paths by target, history path)."""
    import shutil

    from tests.historydb import copy_history

    uplinks, history, _downlink = issued
    (tmp_path / folder).mkdir(parents=True, exist_ok=True)
    paths = {t: shutil.copy(p, tmp_path / folder / p.name) for t, p in uplinks.items()}
    return paths, copy_history(history, tmp_path / "history.sqlite")


def rewritten(path, dest, change):
    """The uplink at ``path`` with ``change(doc_dict)`` applied, written (digest recomputed)
    to ``dest``: what a later command, or an insider with the tool's writer, would give."""
    doc = json.loads(json.dumps(read_uplink(path).to_dict()))
    doc.pop("digest", None)
    change(doc)
    return write_uplink(dest, doc)


def issue(history_path, uplink_path):
    """Record a hand-made uplink in the history as epec-correct would have."""
    from epec_ground.history import UplinkRecord

    doc = read_uplink(uplink_path)
    with History.open(history_path) as h:
        h.record_sol(doc.vehicle, doc.sol, [], [UplinkRecord.from_document(doc, uplink_path)])
    return uplink_path


def run(*args):
    result = CliRunner().invoke(main, [str(a) for a in args])
    assert "Traceback" not in result.output
    return result


@pytest.fixture()
def uplink(tmp_path):
    return make_uplink(tmp_path / "MER1_sol0698_T1.yaml")


def empty_history(path):
    """A mission history with nothing in it yet (the first sol of a mission)."""
    History.open(path).close()
    return path


def test_an_issued_uplink_is_go(issued, tmp_path):
    """What epec-correct issued passes every re-derivation (from its products, labels,
    targets file and the history); the first sol of a mission: the vicinity check is n/a,
    never a pass (SPEC §5)."""
    paths, history = issued_copy(issued, tmp_path)
    result = run(paths["T1"], "--history", history)
    assert result.exit_code == 0, result.output
    assert "1 n/a (vicinity)" in result.output and "DO NOT UPLINK" not in result.output
    (out,) = json.loads(run(paths["T1"], "--history", history, "--json").output)
    passed = {c["name"] for c in out["checks"] if c["passed"] is True}
    assert {"digest", "issued", "observation", "designated_point", "gravity", "joint_branch",
            "history_chain", "placement_uncertainty", "ik_consistency"} <= passed
    assert f"GO — {len(passed)} checks passed, 1 n/a (vicinity)" in result.output
    assert out["passed"] is True and out["failed"] == []


def test_a_consistent_hand_made_uplink_is_not_go(uplink, tmp_path):
    """Every check that reads only the file passes, but nothing in the history says
    epec-correct issued it: DO NOT UPLINK (issue 13)."""
    (result,) = json.loads(run(uplink, "--json", "--history",
                            empty_history(tmp_path / "h.sqlite")).output)
    failed = {c["name"] for c in result["checks"] if c["passed"] is False}
    assert failed == {"issued", "observation", "designated_point", "gravity", "joint_branch"}
    assert {c["name"] for c in result["checks"] if c["passed"] is None} == {"vicinity"}


def test_no_history_is_not_go(uplink, tmp_path):
    """A command is never GO on a vicinity check that could not run; nothing is created."""
    missing = tmp_path / "typo.sqlite"
    result = run(uplink, "--history", missing, "--approve", "--reviewer", "A. Reviewer")
    assert result.exit_code == 1
    assert "DO NOT UPLINK" in result.output and "vicinity" in result.output
    assert "not found" in result.output and "APPROVAL REFUSED" in result.output
    assert not missing.exists() and not approval_path_for(uplink).exists()
    # the vicinity check itself fails (not n/a, not a pass), with its reason
    (out,) = json.loads(run(uplink, "--history", missing, "--json").output)
    (vicinity,) = [c for c in out["checks"] if c["name"] == "vicinity"]
    assert vicinity["passed"] is False and "vicinity" in out["failed"]
    assert "earlier corrections not compared" in vicinity["detail"]


def test_edited_byte_is_do_not_uplink(uplink, tmp_path):
    data = uplink.read_bytes()
    i = data.index(b"correction_m: [") + len(b"correction_m: [")
    uplink.write_bytes(data[:i] + b"1" + data[i + 1:])
    result = run(uplink, "--json", "--history", tmp_path / "none.sqlite")
    assert result.exit_code == 1
    (out,) = json.loads(result.output)
    assert out["digest_intact"] is False and "digest" in out["failed"]
    text = run(uplink, "--history", tmp_path / "none.sqlite").output
    assert "WARNING — DO NOT UPLINK" in text and "file was edited" in text


@pytest.mark.parametrize("kwargs, failing", [
    ({"joints_offset_rad": (0.0, 0.0, 1e-3, 0.0, 0.0)}, "ik_consistency"),
    ({"correction_m": (0.030, 0.010, 0.0)}, "correction_magnitude"),
    ({"recorded": (Check("ray_gap", False, 0.01, 0.003),)}, "recorded_checks"),
])
def test_failed_check_is_named_and_approval_refused(tmp_path, kwargs, failing):
    path = make_uplink(tmp_path / "u.yaml", **kwargs)
    history = tmp_path / "h.sqlite"
    result = run(path, "--history", history, "--approve", "--reviewer", "A. Reviewer")
    assert result.exit_code == 1
    assert "WARNING — DO NOT UPLINK" in result.output and failing in result.output
    assert "APPROVAL REFUSED" in result.output
    assert not approval_path_for(path).exists()
    with History.open(history) as h:
        assert h.counts()["approvals"] == 0


def test_joint_outside_limits_fails(tmp_path):
    joints = JOINTS_IMAGED_RAD.copy()
    joints[0] = 2.0   # MER1 joint 1 limits are +-1.75 rad
    result = run(make_uplink(tmp_path / "u.yaml", joints_rad=joints), "--json", "--history",
                 tmp_path / "none.sqlite")
    (out,) = json.loads(result.output)
    assert result.exit_code == 1 and "joint_limits" in out["failed"]


def neighbour(sol, index, position_m, correction_m, left=None):
    position_m = tuple(float(c) for c in position_m)
    correction_m = tuple(float(c) for c in correction_m)
    return ObservationRecord(
        vehicle="MER1", sol=sol, sclk_s=None, left_product_id=left or f"L{sol}_{index}",
        right_product_id=f"R{sol}_{index}", target_id=None, status="accepted", reasons=(),
        joints_rad=tuple(JOINTS_IMAGED_RAD), kinematic_position_m=position_m,
        vision_position_m=tuple(np.subtract(position_m, correction_m)),
        correction_m=correction_m, ray_gap_m=1e-4, left_px=None, right_px=None,
        score_left=None, score_right=None, contrast_left=None, contrast_right=None,
        source_dir="/d")


def test_vicinity_against_history_excludes_own_observations(tmp_path):
    path = make_uplink(tmp_path / "u.yaml")
    position = ARM.forward(JOINTS_IMAGED_RAD, tool="MB", gravity=GRAVITY).position
    history = tmp_path / "h.sqlite"
    with History.open(history) as h:
        # Earlier corrections here disagree by ~10 mm; the uplink's own pair agrees but
        # must not count, and neither may a later sol.
        h.record_sol("MER1", 600, [neighbour(600, i, position + 0.01 * i, (0.012, 0.0, 0.0))
                                   for i in range(4)])
        h.record_sol("MER1", 698, [neighbour(698, 0, position, (0.0021, -0.0012, 0.0034),
                                             left="L698")])
        h.record_sol("MER1", 900, [neighbour(900, i, position, (0.0021, -0.0012, 0.0034))
                                   for i in range(10)])
    (out,) = json.loads(run(path, "--json", "--history", history).output)
    vicinity = next(c for c in out["checks"] if c["name"] == "vicinity")
    assert vicinity["passed"] is False and vicinity["value"] > 0.009
    assert "median of 4 earlier corrections" in vicinity["detail"]


def later_sol(doc, *, sol=101, correction_change_m=(0.001, 0.0, -0.001)):
    """``doc`` as a later sol's command for the same target: its correction moved by
    ``correction_change_m`` and the joints re-solved with the arm's own IK."""
    from tests.review.test_issued import _resolve

    doc["sol"] = sol
    doc["correction"]["correction_m"] = list(np.add(doc["correction"]["correction_m"],
                                                    correction_change_m))
    _resolve(doc)


def test_approve_then_diff_against_last_approved(issued, tmp_path):
    paths, history = issued_copy(issued, tmp_path)
    first = paths["T1"]
    result = run(first, "--history", history, "--approve", "--reviewer", "A. Reviewer")
    assert result.exit_code == 0, result.output
    assert "APPROVED by A. Reviewer" in result.output
    approval = read_approval(approval_path_for(first))
    assert approval.reviewer == "A. Reviewer"
    assert approval.uplink_digest == read_uplink(first).digest
    assert approval.approved_utc.endswith("Z")
    with History.open(history) as h:
        assert h.last_approved("MER1", "T1").digest == approval.uplink_digest
    again = run(first, "--history", history)
    assert again.exit_code == 0 and "already approved by A. Reviewer" in again.output

    second = rewritten(first, tmp_path / "MER1_sol0101_T1.yaml", later_sol)
    (out,) = json.loads(run(second, "--json", "--history", history).output)
    assert out["passed"] is False and "issued" in out["failed"]     # never issued
    diff = out["diff"]
    assert diff["baseline_sol"] == 100 and diff["baseline_digest"] == approval.uplink_digest
    np.testing.assert_allclose(diff["correction_change_m"], [0.001, 0.0, -0.001], atol=1e-12)
    np.testing.assert_allclose(diff["position_delta_m"], [0.001, 0.0, -0.001], atol=1e-12)
    assert diff["check_changes"] == []
    assert any(abs(d) > 1e-5 for d in diff["joint_delta_rad"])
    table = run(second, "--history", history).output
    assert "Diff against latest earlier approved near this point: T1 of sol 100" in table
    assert diff["designated_delta_norm_m"] == 0.0
    assert "|Δ| 1.414" in table


def test_diff_against_other_file_in_degrees_and_mm(tmp_path):
    base = make_uplink(tmp_path / "base.yaml", recorded=(Check("ray_gap", True, 4e-4, 3e-3),
                                                        Check("vicinity", False, 0.01, 0.004)))
    new = make_uplink(tmp_path / "new.yaml", correction_m=(0.0021, 0.0008, 0.0034))
    (out,) = json.loads(run(new, "--against", base, "--json", "--history",
                         tmp_path / "none.sqlite").output)
    diff = out["diff"]
    np.testing.assert_allclose(diff["position_delta_m"], [0.0, 0.002, 0.0], atol=1e-12)
    assert diff["position_delta_norm_m"] == pytest.approx(0.002, abs=1e-12)
    assert diff["check_changes"] == [{"name": "vicinity", "before_passed": False,
                                      "before_value": 0.01, "after_passed": None,
                                      "after_value": None}]
    joints_before = np.array(diff["joints_before_rad"])
    joints_after = np.array(diff["joints_after_rad"])
    text = run(new, "--against", base, "--history", tmp_path / "none.sqlite").output
    worst = int(np.argmax(np.abs(joints_after - joints_before)))
    assert f"{math.degrees(joints_after[worst] - joints_before[worst]):+.4f}" in text
    assert "check changed: vicinity: FAIL → —" in text
    assert "is this same command" not in text
    itself = run(new, "--against", new, "--history", tmp_path / "none.sqlite").output
    assert "--against new.yaml is this same command (its digest): nothing differs" in itself


def test_bad_usage_and_unreadable_inputs_exit_2(tmp_path, uplink):
    assert run(uplink, "--approve").exit_code == 2
    assert run(uplink, "--reviewer", "X").exit_code == 2
    missing = run(tmp_path / "missing.yaml")
    assert missing.exit_code == 2 and "cannot read" in missing.output
    notes = tmp_path / "notes.yaml"
    notes.write_text("hello: world\n")
    result = run(notes)
    assert result.exit_code == 2 and result.output.count("\n") == 1
    corrupt = tmp_path / "corrupt.sqlite"
    corrupt.write_bytes(b"garbage" * 200)
    result = run(uplink, "--history", corrupt)
    assert result.exit_code == 2 and "corrupt" in result.output


def test_python_tag_is_a_schema_error(tmp_path, uplink):
    content = canonical_bytes(read_uplink(uplink)).replace(
        b"tool: MB", b"tool: !!python/object/apply:os.getcwd []")
    path = tmp_path / "tag.yaml"
    path.write_bytes(content + f'digest: "sha256:{hashlib.sha256(content).hexdigest()}"\n'
                     .encode())
    result = run(path)
    assert result.exit_code == 2 and "YAML tag refused" in result.output


def test_a_review_under_another_configuration_says_so(issued, tmp_path):
    """A review without the --config epec-correct used checked other limits, unwarned."""
    from epec_ground.config import config_sha256, config_to_dict, load_config

    paths, history = issued_copy(issued, tmp_path)
    used = load_config(None)                 # what epec-correct ran with (EPEC_CONFIG)
    assert read_uplink(paths["T1"]).provenance.config_sha256 == config_sha256(used)
    same, other = tmp_path / "same.yaml", tmp_path / "other.yaml"
    settings = config_to_dict(used)
    same.write_text(yaml.safe_dump(settings))
    settings["trend"]["drift_threshold_m"] *= 2      # a setting the review does not use
    other.write_text(yaml.safe_dump(settings))
    result = run(paths["T1"], "--history", history, "--config", other)
    assert result.exit_code == 0, result.output
    assert "made with another configuration" in result.output
    assert config_sha256(used)[:12] + "…" in result.output
    assert config_sha256(load_config(other))[:12] + "…" in result.output
    plain = run(paths["T1"], "--history", history, "--config", same)
    assert plain.exit_code == 0 and "another configuration" not in plain.output


def test_vicinity_is_judged_where_epec_correct_judged_it(tmp_path):
    """The uplink's own observation (from the history) gives the point, not the command."""
    from epec_ground.review import vicinity_point_m
    from epec_ground.uplink import read_uplink

    doc = read_uplink(make_uplink(tmp_path / "u.yaml"))
    imaged_m = (0.91, -0.05, 0.12)
    history = tmp_path / "h.sqlite"
    with History.open(history) as h:
        assert vicinity_point_m(doc, h) == tuple(doc.command.position_m)   # not recorded yet
        own = neighbour(698, 0, imaged_m, (0.002, 0.0, 0.0), left="L698")
        h.record_sol("MER1", 698, [dataclasses.replace(own, right_product_id="R698")])
        assert vicinity_point_m(doc, h) == imaged_m
    assert vicinity_point_m(doc, None) == tuple(doc.command.position_m)


def _approved(history, path, **kwargs):
    """A hand-made uplink, recorded in the history as issued and approved by another person
    (the rows ``epec-review --approve`` leaves: the baseline is chosen from them)."""
    issue(history, make_uplink(path, **kwargs))
    doc = read_uplink(path)
    with History.open(history) as h:
        h.record_approval(doc.digest, "B. Approver", "2026-12-20T00:00:00Z",
                          approval_path_for(path))
    return doc


def test_the_baseline_is_the_latest_earlier_sol_near_the_same_point(tmp_path):
    """Reviewing a sol-100 T1 diffed it against sol 698's T1 (another place 19 cm away, a
    later sol) and said "checks that changed: none" (issue 12 item 2)."""
    history = empty_history(tmp_path / "h.sqlite")
    elsewhere = (0.0, -0.19, 0.0)
    at_100 = _approved(history, tmp_path / "MER1_sol0100_T1.yaml", sol=100,
                       observations=("L100", "R100"))
    _approved(history, tmp_path / "MER1_sol0698_T1.yaml", sol=698, observations=("L698", "R698"),
              designated_offset_m=elsewhere)
    near_100 = _approved(history, tmp_path / "MER1_sol0300_T4.yaml", sol=300, target_id="T4",
                         observations=("L300", "R300"), designated_offset_m=(0.004, 0, 0))
    # a new sol-99 T1 at the sol-100 place: no earlier sol near it -> no baseline
    early = make_uplink(tmp_path / "MER1_sol0099_T1.yaml", sol=99, observations=("L99", "R99"))
    (out,) = json.loads(run(early, "--json", "--history", history).output)
    assert out["diff"] is None
    assert any(n.startswith("no baseline: no approved command of an earlier sol designated "
                            "within 0.1 m") for n in out["notes"])
    assert "no baseline" in run(early, "--history", history).output
    # a sol-700 T1 at the sol-100 place: the sol-300 command 4 mm away (another target id)
    # is the latest earlier one there; sol 698's T1 is 19 cm away
    here = make_uplink(tmp_path / "MER1_sol0700_T1.yaml", sol=700, observations=("L7", "R7"))
    (out,) = json.loads(run(here, "--json", "--history", history).output)
    assert out["diff"]["baseline_digest"] == near_100.digest
    np.testing.assert_allclose(out["diff"]["designated_delta_m"], [-0.004, 0.0, 0.0],
                               atol=1e-12)
    table = run(here, "--history", history).output
    assert "designated point (mm)" in table and "[-4.000, +0.000, +0.000]" in table
    assert near_100.digest != at_100.digest


def test_approvals_are_found_by_digest_from_another_folder(issued, tmp_path, monkeypatch):
    """Reviewing from another folder printed "approved file unavailable" (item 3)."""
    work = tmp_path / "ops"
    paths, history = issued_copy(issued, work, folder=".")
    monkeypatch.chdir(work)
    first = paths["T1"]
    relative = first.relative_to(work)
    approved = run(relative, "--history", history, "--approve", "--reviewer", "B. Approver")
    assert approved.exit_code == 0, approved.output
    digest = read_uplink(first).digest
    with History.open(history) as h:
        (approval,) = h.approvals(digest)
        assert approval.approval_path == str(work / f"{relative}.approval.yaml")
        assert h.uplink(digest).path == str(issued[0]["T1"])     # where epec-correct wrote it
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    second = rewritten(first, tmp_path / "MER1_sol0101_T1.yaml", later_sol)
    (out,) = json.loads(run(second, "--json", "--history", history).output)
    assert out["diff"]["baseline_digest"] == digest
    assert out["diff"]["check_changes"] == []
    assert not any("not found" in n or "unavailable" in n for n in out["notes"])


def test_the_person_who_prepared_a_command_cannot_approve_it(issued, tmp_path):
    """Two people per command (item 6): prepared_by may not be the reviewer."""
    paths, history = issued_copy(issued, tmp_path)
    path = paths["T1"]
    assert read_uplink(path).prepared_by == "alice"
    refused = run(path, "--history", history, "--approve", "--reviewer", " Alice ")
    assert refused.exit_code == 1
    assert ("APPROVAL REFUSED: Alice prepared this command (prepared_by); another person must "
            "approve it") in refused.output
    assert not approval_path_for(path).exists()
    with History.open(history) as h:
        assert h.approvals(read_uplink(path).digest) == []
    approved = run(path, "--history", history, "--approve", "--reviewer", "bob")
    assert approved.exit_code == 0, approved.output
    approval = read_approval(approval_path_for(path))
    assert (approval.reviewer, approval.uplink_digest) == ("bob", read_uplink(path).digest)
    assert approval.approved_utc.endswith("Z")


def test_an_uplink_that_names_no_preparer_cannot_be_approved(issued_bare, tmp_path):
    """Without ``prepared_by`` nobody can tell a second person from the first (issue 26
    item 4): the review is GO, the approval refused, nothing written or recorded."""
    paths, history = issued_copy(issued_bare, tmp_path)
    path = paths["T1"]
    assert read_uplink(path).prepared_by is None
    refused = run(path, "--history", history, "--approve", "--reviewer", "bob")
    assert refused.exit_code == 1, refused.output
    assert "GO — " in refused.output
    assert ("APPROVAL REFUSED: the uplink does not say who prepared it (no prepared_by)"
            in refused.output)
    assert not approval_path_for(path).exists()
    with History.open(history) as h:
        assert h.approvals(read_uplink(path).digest) == []


def test_too_few_neighbours_is_na_never_a_pass(issued, tmp_path):
    """The first sol of a mission: vicinity n/a (JSON passed null), and still GO."""
    paths, history = issued_copy(issued, tmp_path)
    result = run(paths["T1"], "--history", history, "--json")
    assert result.exit_code == 0
    (out,) = json.loads(result.output)
    (vicinity,) = [c for c in out["checks"] if c["name"] == "vicinity"]
    assert vicinity["passed"] is None and out["passed"] is True
    assert vicinity["detail"].startswith("n/a: too few neighbours (0 earlier corrections")
    assert "first sol" in vicinity["detail"] and "vicinity" not in out["failed"]
    table = run(paths["T1"], "--history", history).output
    assert "n/a" in table and "PASS" in table


def test_without_a_history_the_stated_radius_must_match_the_files_covariance(issued,
                                                                             tmp_path):
    """Nothing to re-derive the radius from: the file's covariance must give the radius it
    states. A radius rewritten to half (digest recomputed) fails; the issued one passes."""
    from epec_ground.review import review_uplink

    paths, _history = issued_copy(issued, tmp_path)

    def placement(path):
        (check,) = [c for c in review_uplink(path, history=None).checks
                    if c.name == "placement_uncertainty"]
        return check

    honest = placement(paths["T1"])
    assert honest.passed and "from the file's covariance" in honest.detail

    def halved(doc):
        doc["uncertainty"]["placement_p95_m"] *= 0.5

    edited = placement(rewritten(paths["T1"], tmp_path / "edited" / paths["T1"].name, halved))
    assert edited.passed is False
    assert "its covariance gives" in edited.detail
    assert edited.value == pytest.approx(honest.value, rel=1e-9)


def placement_with_a_product_edited(issued_bare, uplink, history) -> dict:
    """The ``placement_uncertainty`` check of reviewing ``uplink`` while one byte of a
    product it names is flipped (restored afterwards)."""
    _uplinks, _history, downlink = issued_bare
    named = {Path(i.path).name for i in read_uplink(uplink).provenance.inputs}
    product = next(p for p in sorted(downlink.glob("*.IMG")) if p.name in named)
    original = product.read_bytes()
    try:
        product.write_bytes(original[:-1] + bytes([original[-1] ^ 0x01]))
        (out,) = json.loads(run(uplink, "--history", history, "--json").output)
    finally:
        product.write_bytes(original)
    (check,) = [c for c in out["checks"] if c["name"] == "placement_uncertainty"]
    return check


def test_the_radius_is_re_derived_only_from_the_products_the_uplink_names(issued_bare,
                                                                          tmp_path):
    """A product replaced after the command was made (one byte of its image) is not the one
    the uplink names by sha256: the placement radius is not re-derived from it."""
    paths, history = issued_copy(issued_bare, tmp_path)
    check = placement_with_a_product_edited(issued_bare, paths["T1"], history)
    assert check["passed"] is False
    assert "is not the one the uplink was made from: its sha256 differs" in check["detail"]
    (again,) = json.loads(run(paths["T1"], "--history", history, "--json").output)
    assert again["passed"] is True


def test_a_product_replaced_after_it_was_hashed_is_not_re_derived_from(issued_bare, tmp_path,
                                                                       monkeypatch):
    """The product as read is compared with the sha256 the uplink names, not only the hash
    the archive took when it looked the file up (once per run): a file replaced between
    the two (here: the archive's hash stands for the bytes it saw before) is refused."""
    from epec_ground.archive import Archive

    paths, history = issued_copy(issued_bare, tmp_path)
    named = {Path(i.path).name: i.sha256 for i in read_uplink(paths["T1"]).provenance.inputs}
    monkeypatch.setattr(Archive, "sha256", lambda self, path: named.get(Path(path).name))
    check = placement_with_a_product_edited(issued_bare, paths["T1"], history)
    assert check["passed"] is False
    assert "is not the one the uplink was made from (sha256)" in check["detail"]
