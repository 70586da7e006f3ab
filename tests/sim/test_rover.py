"""The synthetic rover: a sol's downlink that the ground tool can read, truth kept outside it,
uplinks executed on the true arm with errors computed from truth."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from epec_ground.base.errors import InputError
from epec_ground.config import EpecConfig
from epec_ground.downlink.pairing import pair_products
from epec_ground.downlink.pds3 import read_pds3
from epec_ground.downlink.targets import load_targets
from epec_ground.sim.rover import (
    STANDOFF_M,
    SyntheticRover,
    default_truth_path,
    gravity_from_tilt,
    load_truth,
    product_id,
)
from epec_ground.uplink import (
    CommandValues,
    CorrectionValues,
    ProvenanceValues,
    build_uplink,
    write_uplink,
)

SOL = 120


@pytest.fixture(scope="module")
def rover():
    return SyntheticRover("MER1", "combined1", seed=7)


@pytest.fixture(scope="module")
def sol_run(rover, tmp_path_factory):
    out = tmp_path_factory.mktemp("downlink") / f"sol{SOL}"
    return rover.render_sol(out, SOL, targets=2)


def test_sol_products_read_back_with_the_nominal_models_and_encoder_angles(rover, sol_run):
    files = sorted(sol_run.out_dir.glob("*.IMG"))
    assert len(files) == 4
    products = [read_pds3(f) for f in files]
    by_id = {p.product_id: p for p in products}
    for obs in sol_run.observations:
        left, right = by_id[obs.left_product_id], by_id[obs.right_product_id]
        assert (left.eye, right.eye) == ("LEFT", "RIGHT")
        assert left.camera == right.camera == "FRONT_HAZCAM"
        assert left.vehicle == "MER1" and left.sol == SOL
        assert abs(left.sclk_s - right.sclk_s) < 1.0
        assert left.motion_counter == right.motion_counter
        assert left.camera_model == rover.nominal_cameras.left
        assert right.camera_model == rover.nominal_cameras.right
        assert right.camera_model != rover.true_cameras.right  # the hardware differs
        np.testing.assert_array_equal(left.joints_rad, obs.joints_rad)
        np.testing.assert_allclose(left.gravity, rover.gravity)
        assert left.image_dn.shape == (1024, 1024) and left.image_dn.max() <= 4095
        assert obs.left_product_id.endswith("L0M1") and obs.right_product_id.endswith("R0M1")
        assert obs.left_product_id[:-4] == obs.right_product_id[:-4]
    pairs, problems = pair_products(products, EpecConfig().pairing)
    assert len(pairs) == 2 and not problems


def test_truth_is_outside_the_downlink_directory(sol_run, tmp_path):
    assert sol_run.truth_path == default_truth_path(sol_run.out_dir, SOL)
    assert sol_run.truth_path.parent == sol_run.out_dir.resolve().parent
    assert not any("truth" in p.name for p in sol_run.out_dir.iterdir())
    rover = SyntheticRover("MER1", "arm1", seed=1)
    with pytest.raises(InputError, match="outside the downlink directory"):
        rover.render_sol(tmp_path / "dl", 5, targets=0, truth_path=tmp_path / "dl" / "t.yaml")


def test_targets_yaml_lists_the_designated_targets_and_their_pairs(rover, sol_run):
    targets = load_targets(sol_run.targets_path)
    assert targets.vehicle == "MER1"
    assert [t.id for t in targets.targets] == ["T1", "T2"]
    for target, sim, obs in zip(targets.targets, sol_run.targets, sol_run.observations):
        assert list(target.observations) == [obs.left_product_id, obs.right_product_id]
        np.testing.assert_allclose(target.position_m, sim.designated_position_m)
        # designated = the nominal pair's triangulation of the true target's pixels
        np.testing.assert_allclose(sim.designated_position_m,
                                   rover.designate(sim.true_position_m)[0], atol=1e-12)
        assert np.linalg.norm(sim.designated_position_m - sim.true_position_m) > 1e-4


def test_truth_records_poses_ring_centres_and_the_perturbed_models(rover, sol_run):
    truth = load_truth(sol_run.truth_path)
    assert truth.rover.seed == 7 and truth.rover.error_set == "combined1"
    for record, obs, sim in zip(truth.observations, sol_run.observations, sol_run.targets):
        pose = np.asarray(record.true_rover_T_tool)
        np.testing.assert_allclose(pose, rover.true_pose(obs.joints_rad), atol=1e-15)
        for eye in ("left", "right"):
            model = getattr(rover.true_cameras, eye)
            np.testing.assert_allclose(getattr(record, f"true_ring_center_{eye}_px"),
                                       model.project(pose[:3, 3])[0], atol=1e-9)
        # the arm was commanded to the stand-off pose behind the designated target
        kinematic = np.asarray(record.kinematic_position_m)
        np.testing.assert_allclose(
            kinematic, sim.designated_position_m - STANDOFF_M * sim.approach, atol=1e-6)
        assert np.linalg.norm(np.asarray(record.true_correction_m)) > 1e-3
        assert record.visible
    again = SyntheticRover.from_truth(sol_run.truth_path)
    assert again.true_cameras.right == rover.true_cameras.right
    np.testing.assert_array_equal(again.true_arm.a_m, rover.true_arm.a_m)
    np.testing.assert_array_equal(again.gravity, rover.gravity)


def test_a_seeded_sol_is_reproducible_byte_for_byte(tmp_path):
    runs = []
    for name in ("a", "b"):
        rover = SyntheticRover("MER2", "arm2", seed=3)
        runs.append(rover.render_sol(tmp_path / name / "sol9", 9, targets=1))
    a_files = sorted(p.name for p in runs[0].out_dir.iterdir())
    assert a_files == sorted(p.name for p in runs[1].out_dir.iterdir())
    for name in a_files:
        assert (runs[0].out_dir / name).read_bytes() == (runs[1].out_dir / name).read_bytes()
    assert runs[0].truth_path.read_bytes() == runs[1].truth_path.read_bytes()
    assert a_files[0].startswith("2F")  # MER2 product ids


def _uplink(path, rover, target, joints, sol=SOL):
    doc = build_uplink(
        vehicle=rover.vehicle, sol=sol, target_id=target.id, tool="MB",
        command=CommandValues(joints, target.designated_position_m, target.approach,
                              rover.gravity),
        designated_position_m=target.designated_position_m,
        correction=CorrectionValues([0.0, 0.0, 0.0], "fresh", []), checks=[],
        provenance=ProvenanceValues("test", "0" * 64, []))
    return write_uplink(path, doc)


def test_execute_reports_errors_computed_from_truth(rover, sol_run, tmp_path):
    t1, t2 = sol_run.targets
    # T1: the uncorrected command (nominal IK of the designated target)
    naive = rover.command_joints(t1.designated_position_m, t1.approach)
    # T2: a perfect command (the true arm's own inverse of the true target)
    perfect = rover.true_arm.inverse(t2.true_position_m, t2.approach, tool="MB",
                                     gravity=rover.gravity)
    paths = [_uplink(tmp_path / "u1.yaml", rover, t1, naive),
             _uplink(tmp_path / "u2.yaml", rover, t2, perfect)]
    out = tmp_path / "verify" / "sol121"
    result = rover.execute(paths, sol_run.truth_path, out)
    p1, p2 = result.placements
    assert p1.target_id == "T1" and p2.target_id == "T2"
    assert p1.final_error_m == pytest.approx(p1.uncorrected_error_m, abs=1e-9)
    assert p1.final_error_m > 1e-3
    true_reached = rover.true_pose(naive)[:3, 3]
    assert p1.final_error_m == pytest.approx(np.linalg.norm(true_reached - t1.true_position_m))
    assert p2.final_error_m < 1e-6 < p2.uncorrected_error_m
    # the verification downlink: next sol, same target ids, encoder = uplinked joints
    verification = result.verification
    assert verification.sol == SOL + 1
    assert verification.truth_path.parent == out.resolve().parent
    targets = load_targets(out / "targets.yaml")
    assert [t.id for t in targets.targets] == ["T1", "T2"]
    left = read_pds3(out / f"{verification.observations[1].left_product_id}.IMG")
    np.testing.assert_allclose(left.joints_rad, perfect)
    assert left.sol == SOL + 1
    vtruth = yaml.safe_load(verification.truth_path.read_text())
    assert vtruth["kind"] == "verification"
    assert vtruth["placements"][1]["final_error_m"] == pytest.approx(p2.final_error_m)


def test_execute_refuses_an_uplink_for_an_unknown_target(rover, sol_run, tmp_path):
    t1 = sol_run.targets[0]
    bad = type(t1)("T9", t1.true_position_m, t1.designated_position_m, t1.approach)
    path = _uplink(tmp_path / "u.yaml", rover, bad,
                   rover.command_joints(t1.designated_position_m, t1.approach))
    with pytest.raises(InputError, match="T9"):
        rover.execute([path], sol_run.truth_path)


def test_monitoring_sol_has_pairs_but_no_targets(tmp_path):
    rover = SyntheticRover("MER1", "camera1", seed=2)
    result = rover.render_sol(tmp_path / "mon", 40, targets=0, monitoring_pairs=1)
    assert result.targets == ()
    assert len(result.observations) == 1 and result.observations[0].target_id is None
    assert load_targets(result.targets_path).targets == ()


def test_gravity_from_tilt_and_product_ids():
    np.testing.assert_allclose(gravity_from_tilt(0.0, 0.0), [0.0, 0.0, 1.0])
    g = gravity_from_tilt(0.0, np.radians(10.0))
    assert g[0] == pytest.approx(-np.sin(np.radians(10.0)))
    pid = product_id("MER1", 483288473.5, "LEFT", 4000, 0)
    assert len(pid) == 27 and pid.startswith("1F483288473EFF") and pid.endswith("L0M1")


def test_omitted_errors_are_recorded_and_restored(tmp_path):
    rover = SyntheticRover("MER1", "combined1", seed=4, omit=("pixel_center",))
    assert rover.camera_errors.d_hc_px == 0 and rover.camera_errors.d_vc_px == 0
    result = rover.render_sol(tmp_path / "dl", 3, targets=0, monitoring_pairs=1)
    again = SyntheticRover.from_truth(result.truth_path)
    assert again.omit == ("pixel_center",)
    assert again.true_cameras.right == rover.true_cameras.right


def test_a_rover_without_errors_is_its_own_model(tmp_path):
    from epec_ground.sim.perturb import ERROR_KINDS

    rover = SyntheticRover("MER1", "combined3", seed=9, omit=tuple(ERROR_KINDS))
    result = rover.render_sol(tmp_path / "dl", 1, targets=1)
    obs, target = result.observations[0], result.targets[0]
    # sag compensated with the same model, no DH or camera error: nothing to correct
    assert np.linalg.norm(obs.true_correction_m) < 1e-9
    np.testing.assert_allclose(target.designated_position_m, target.true_position_m, atol=1e-9)
    joints = rover.command_joints(target.designated_position_m, target.approach)
    path = _uplink(tmp_path / "u.yaml", rover, target, joints, sol=1)
    placement = rover.execute([path], result.truth_path).placements[0]
    # (the uplink file rounds the joints: nanometres)
    assert placement.final_error_m < 1e-7 and placement.uncorrected_error_m < 1e-7
