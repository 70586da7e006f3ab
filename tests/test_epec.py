"""measure / correct / verify (paper §3.2-§3.4, Table IV) on rendered hazcam pairs."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from epec_ground.base.errors import InputError
from epec_ground.config import CorrectionConfig, EpecConfig
from epec_ground.downlink.pairing import pair_products
from epec_ground.downlink.pds3 import read_pds3
from epec_ground.downlink.targets import Target
from epec_ground.epec import correct, measure, verify
from tests.e2e.synthetic import PairSpec, at_target_pose, models, write_pair

CFG = EpecConfig()
OFFSET_M = (0.004, -0.003, 0.002)     # the real fiducial sits here relative to the model


def read_pair(folder, spec, index=0, **kw):
    left, right, truth = write_pair(folder, spec, index=index, **kw)
    pairs, problems = pair_products([read_pds3(left), read_pds3(right)], CFG.pairing)
    assert problems == [] and len(pairs) == 1
    return pairs[0], truth


@pytest.fixture(scope="module")
def at_target():
    joints, approach = at_target_pose()
    return joints, approach


@pytest.fixture(scope="module")
def offset_pair(tmp_path_factory, at_target):
    joints, _ = at_target
    return read_pair(tmp_path_factory.mktemp("offset"), PairSpec(tuple(joints), OFFSET_M))


def test_measure_recovers_the_correction_vector(offset_pair):
    pair, truth = offset_pair
    m = measure(pair, models().arm, CFG)
    assert m.accepted, m.reasons
    # correction = kinematic - vision = -(offset) (SPEC §1)
    # seeded run: 0.124 / 0.005 / 0.117 mm off per component, ray gap 2.3 um
    np.testing.assert_allclose(m.correction_m, -np.asarray(OFFSET_M), atol=3e-4)
    np.testing.assert_allclose(m.vision_position_m, truth, atol=3e-4)
    assert m.ray_gap_m < 6e-6
    names = [c.name for c in m.checks]
    for name in ("detected_left", "score_left", "contrast_right", "aspect_right", "ray_gap",
                 "correction_magnitude"):
        assert name in names
    assert m.left_px is not None and m.predicted_left_px is not None
    # the ring was predicted at the kinematic pose, detected where it really is
    assert np.linalg.norm(m.left_px - m.predicted_left_px) > 1.0


def test_measure_uses_gravity_sag_only_when_configured(tmp_path, at_target):
    joints, _ = at_target
    gravity = (0.0, 0.2, 0.98)
    pair, _ = read_pair(tmp_path, PairSpec(tuple(joints), gravity=gravity))
    arm = models().arm
    g = np.asarray(gravity) / np.linalg.norm(gravity)
    with_sag = measure(pair, arm, CFG)
    np.testing.assert_allclose(with_sag.kinematic_position_m,
                               arm.forward(joints, tool="MB", gravity=g).position, atol=1e-12)
    rigid_cfg = CFG.model_copy(update={"correction": CorrectionConfig(use_gravity_sag=False)})
    rigid = measure(pair, arm, rigid_cfg)
    np.testing.assert_allclose(rigid.kinematic_position_m,
                               arm.forward(joints, tool="MB").position, atol=1e-12)
    assert rigid.gravity is None and with_sag.gravity is not None


def test_no_ring_is_a_rejected_measurement_not_an_exception(tmp_path, at_target):
    joints, _ = at_target
    pair, _ = read_pair(tmp_path, PairSpec(tuple(joints), conditions="no_ring"))
    tuned = CFG.model_copy(update={"detector": CFG.detector.model_copy(
        update={"min_score": 1.2, "min_contrast": 0.2})})
    m = measure(pair, models().arm, tuned)
    assert not m.accepted
    failed = {c.name for c in m.checks if not c.passed}
    assert {"contrast_left", "contrast_right"} <= failed


def test_a_large_correction_is_refused(tmp_path, at_target):
    joints, _ = at_target
    pair, _ = read_pair(tmp_path, PairSpec(tuple(joints), (0.02, 0.02, 0.0)))
    strict = CFG.model_copy(update={"checks": CFG.checks.model_copy(
        update={"max_correction_m": 0.01})})
    m = measure(pair, models().arm, strict)
    failed = [c for c in m.checks if not c.passed]
    assert [c.name for c in failed] == ["correction_magnitude"]
    assert failed[0].value == pytest.approx(np.hypot(0.02, 0.02), abs=1e-3)
    assert not m.accepted


def test_labels_without_joints_are_not_an_arm_observation(offset_pair):
    pair, _ = offset_pair
    no_joints = SimpleNamespace(left=SimpleNamespace(product_id="L", path="/x/L.IMG"),
                                right=SimpleNamespace(product_id="R"), joints_rad=None)
    with pytest.raises(InputError, match="no IDD joint angles"):
        measure(no_joints, models().arm, CFG)


def test_correct_commands_target_plus_correction(offset_pair, at_target):
    pair, truth = offset_pair
    joints, approach = at_target
    arm = models().arm
    m = measure(pair, arm, CFG)
    target = Target(id="T1", position_m=tuple(truth), approach=tuple(approach))
    cmd = correct(target, m.correction_m, arm, CFG, seed_joints=m.joints_rad,
                  gravity=m.gravity, observations=m.product_ids, extra_checks=m.checks)
    assert cmd.accepted, cmd.reasons
    np.testing.assert_allclose(cmd.position_m, target.position + m.correction_m, atol=1e-15)
    np.testing.assert_allclose(arm.forward(cmd.joints_rad, tool="MB").position, cmd.position_m,
                               atol=1e-7)
    names = [c.name for c in cmd.checks]
    assert names[: len(m.checks)] == [c.name for c in m.checks]
    assert {"ik_reachable", "joint_limits", "joint_step", "ik_consistency"} <= set(names)
    assert names.count("correction_magnitude") == 1
    # executing the command on the "hardware" (model + offset) lands on the target
    reached = arm.forward(cmd.joints_rad, tool="MB").position + np.asarray(OFFSET_M)
    assert np.linalg.norm(reached - truth) < 4e-4        # seeded run: 0.170 mm


def test_correct_reports_an_unreachable_target(at_target):
    _, approach = at_target
    far = Target(id="FAR", position_m=(2.5, 0.0, 0.2), approach=tuple(approach))
    cmd = correct(far, np.zeros(3), models().arm, CFG, seed_joints=at_target[0])
    assert not cmd.accepted and cmd.joints_rad is None
    assert any(r.startswith("ik_reachable") and "FAR" in r for r in cmd.reasons)


def test_verify_gives_the_final_error(offset_pair):
    pair, truth = offset_pair
    m = measure(pair, models().arm, CFG)
    designated = np.asarray(truth) + np.array([0.001, 0.0, 0.0])
    uplink = SimpleNamespace(target_id="T1", sol=695, digest="sha256:" + "0" * 64,
                             designated_position_m=tuple(designated))
    v = verify(m, uplink, pair.left.camera_model, pair.right.camera_model)
    np.testing.assert_allclose(v.final_error_m, m.vision_position_m - designated, atol=1e-15)
    assert v.final_error_norm_m == pytest.approx(0.001, abs=3e-4)   # seeded run: 0.884 mm
    assert v.final_error_left_px > 0.1 and v.uplink_sol == 695


def test_a_real_opportunity_image_with_the_arm_out_of_view_is_rejected(mer_data_dir):
    """1F483288473...: the arm is raised out of view; the label's joints put the MB face
    away from the hazcam. The pair (the left eye twice) is rejected, not an exception."""
    from epec_ground.arm import load_arm
    from epec_ground.downlink.pairing import StereoPair

    product = read_pds3(mer_data_dir / "1F483288473EFFCMUFP1214L0M1.IMG")
    assert product.gravity is not None
    m = measure(StereoPair(product, product), load_arm("MER1"), CFG)
    assert not m.accepted and m.correction_m is None
    assert m.reasons[0].startswith("detected_left: ")
    assert "ray_gap: fiducial not found in both eyes" in m.reasons
    np.testing.assert_allclose(
        m.kinematic_position_m,
        load_arm("MER1").forward(product.joints_rad, tool="MB", gravity=product.gravity).position)
