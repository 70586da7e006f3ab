"""``epec-review``: checks re-derived from the file, diff, approval, exit codes."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from epec_ground.arm import load_arm
from epec_ground.checks import Check
from epec_ground.cli.review import main
from epec_ground.history import History, ObservationRecord
from epec_ground.uplink import (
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
                recorded=(RAY_GAP_OK,)):
    """A self-consistent uplink: joints from the arm's own IK with gravity sag, command point
    = designated + correction; ``joints_offset_rad`` breaks the consistency on purpose."""
    pose = ARM.forward(JOINTS_IMAGED_RAD, tool="MB", gravity=GRAVITY)
    correction = np.asarray(correction_m, dtype=float)
    designated = pose.position - np.array([0.0021, -0.0012, 0.0034])
    position = designated + correction
    if joints_rad is None:
        joints_rad = ARM.inverse(position, pose.approach, tool="MB", seed=JOINTS_IMAGED_RAD,
                                 gravity=GRAVITY) + np.asarray(joints_offset_rad)
    doc = build_uplink(
        vehicle="MER1", sol=sol, target_id=target_id, tool="MB", joints_rad=joints_rad,
        position_m=position, approach=pose.approach, designated_position_m=designated,
        correction_m=correction, source="fresh", observations=list(observations),
        checks=list(recorded), software_version="0.1.0", config_sha256="c" * 64,
        inputs=[{"path": "sol0698/L698.IMG", "sha256": "d" * 64}], gravity=GRAVITY)
    return write_uplink(path, doc)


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


def test_consistent_uplink_is_go(uplink, tmp_path):
    result = run(uplink, "--history", empty_history(tmp_path / "h.sqlite"))
    assert result.exit_code == 0, result.output
    assert "GO — all 7 checks passed" in result.output
    assert "DO NOT UPLINK" not in result.output


def test_no_history_is_not_go(uplink, tmp_path):
    """A command is never GO on a vicinity check that could not run; nothing is created."""
    missing = tmp_path / "typo.sqlite"
    result = run(uplink, "--history", missing, "--approve", "--reviewer", "A. Reviewer")
    assert result.exit_code == 1
    assert "DO NOT UPLINK" in result.output and "vicinity" in result.output
    assert "not found" in result.output and "APPROVAL REFUSED" in result.output
    assert not missing.exists() and not approval_path_for(uplink).exists()


def test_edited_byte_is_do_not_uplink(uplink, tmp_path):
    data = uplink.read_bytes()
    i = data.index(b"correction_m: [") + len(b"correction_m: [")
    uplink.write_bytes(data[:i] + b"1" + data[i + 1:])
    result = run(uplink, "--json", "--history", tmp_path / "none.sqlite")
    assert result.exit_code == 1
    out = json.loads(result.output)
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
    out = json.loads(result.output)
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
    out = json.loads(run(path, "--json", "--history", history).output)
    vicinity = next(c for c in out["checks"] if c["name"] == "vicinity")
    assert vicinity["passed"] is False and vicinity["value"] > 0.009
    assert "median of 4 earlier corrections" in vicinity["detail"]


def test_approve_then_diff_against_last_approved(tmp_path):
    history = empty_history(tmp_path / "h.sqlite")
    first = make_uplink(tmp_path / "MER1_sol0698_T1.yaml")
    result = run(first, "--history", history, "--approve", "--reviewer", "A. Reviewer")
    assert result.exit_code == 0, result.output
    assert "APPROVED by A. Reviewer" in result.output
    approval = read_approval(approval_path_for(first))
    assert approval.reviewer == "A. Reviewer"
    assert approval.uplink_digest.startswith("sha256:")
    assert approval.approved_utc.endswith("Z")
    with History.open(history) as h:
        assert h.last_approved("MER1", "T1").digest == approval.uplink_digest
    again = run(first, "--history", history)
    assert again.exit_code == 0 and "already approved by A. Reviewer" in again.output

    second = make_uplink(tmp_path / "MER1_sol0700_T1.yaml", sol=700,
                         correction_m=(0.0031, -0.0012, 0.0024), observations=("L700", "R700"))
    out = json.loads(run(second, "--json", "--history", history).output)
    diff = out["diff"]
    assert diff["baseline_sol"] == 698 and diff["baseline_digest"] == approval.uplink_digest
    np.testing.assert_allclose(diff["correction_change_m"], [0.001, 0.0, -0.001], atol=1e-12)
    np.testing.assert_allclose(diff["position_delta_m"], [0.001, 0.0, -0.001], atol=1e-12)
    assert diff["check_changes"] == []
    assert any(abs(d) > 1e-5 for d in diff["joint_delta_rad"])
    table = run(second, "--history", history).output
    assert "Diff against last approved for T1 (sol 698)" in table
    assert "|Δ| 1.414" in table


def test_diff_against_other_file_in_degrees_and_mm(tmp_path):
    base = make_uplink(tmp_path / "base.yaml", recorded=(Check("ray_gap", True, 4e-4, 3e-3),
                                                        Check("vicinity", False, 0.01, 0.004)))
    new = make_uplink(tmp_path / "new.yaml", correction_m=(0.0021, 0.0008, 0.0034))
    out = json.loads(run(new, "--against", base, "--json", "--history",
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


def test_a_review_under_another_configuration_says_so(tmp_path, monkeypatch):
    """A review without the --config epec-correct used checked other limits, unwarned."""
    import epec_ground.review as review
    from epec_ground.config import EpecConfig, config_sha256

    monkeypatch.delenv("EPEC_CONFIG", raising=False)       # the defaults, no --config
    uplink = make_uplink(tmp_path / "MER1_sol0698_T1.yaml")   # made with config "c" * 64
    result = run(uplink, "--history", empty_history(tmp_path / "h.sqlite"))
    assert result.exit_code == 0 and "made with another configuration" in result.output
    assert "cccccccccccc…" in result.output
    assert config_sha256(EpecConfig())[:12] in result.output
    monkeypatch.setattr(review, "config_sha256", lambda config: "c" * 64)
    assert not any("another configuration" in n for n in review.review_uplink(uplink).notes)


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
