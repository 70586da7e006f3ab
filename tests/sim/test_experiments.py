"""The simulation of paper §4.2 (Figure 7): zero error is exact, EPEC corrects at target,
the batched inverse kinematics agrees with the arm's own, locality grows with distance."""

from __future__ import annotations

import numpy as np
import pytest

from epec_ground.sim.experiments import (
    AT_TARGET_POSITION_M,
    Workspace,
    at_target,
    draw_set_errors,
    facing_cameras,
    in_view,
    inverse_batch,
    locality,
    mer_models,
    perceive,
    table_iii,
    two_stage,
)
from epec_ground.sim.perturb import TABLE_II


@pytest.fixture(scope="module")
def models():
    return mer_models("MER1")


def test_at_target_point_is_in_both_hazcam_images_and_reachable(models):
    target = np.array([AT_TARGET_POSITION_M])
    assert in_view(models, target)[0]
    q = models.arm.inverse(target[0], facing_cameras(models, target)[0], tool="MB")
    assert models.arm.within_limits(q)


def test_zero_perturbation_gives_zero_correction_and_zero_final_error(models):
    errors = draw_set_errors(TABLE_II["combined3"].scaled(0.0), 4, np.random.default_rng(0))
    target = np.array([AT_TARGET_POSITION_M])
    approach = facing_cameras(models, target)
    result = two_stage(models, errors, target, approach, target, approach)
    np.testing.assert_allclose(result.designated_m[:, 0], np.broadcast_to(target, (4, 3)),
                               atol=1e-7)
    assert np.max(np.abs(result.correction_m)) < 1e-7
    assert np.max(result.uncorrected_error_m) < 1e-7
    assert np.max(result.final_error_m) < 1e-7
    assert np.max(result.ray_gap_m) < 1e-7


def test_perceive_with_camera_errors_moves_the_point_and_keeps_a_ray_gap(models):
    errors = draw_set_errors(TABLE_II["camera1"], 5, np.random.default_rng(1))
    points = np.broadcast_to(np.array(AT_TARGET_POSITION_M), (5, 1, 3))
    perceived, gap = perceive(models, errors.camera, points)
    offsets = np.linalg.norm(perceived - points, axis=-1)
    assert np.all(offsets > 1e-5)
    assert np.all(gap >= 0)


def test_combined1_at_target_corrected_error_is_far_below_uncorrected(models):
    row = at_target(models, TABLE_II["combined1"], 40, np.random.default_rng(2))
    assert row.members >= 35
    assert row.uncorrected_mean_mm > 3.0
    assert row.corrected_mean_mm < 0.25 * row.uncorrected_mean_mm
    assert row.to_dict()["set"] == "combined1"


def test_arm_only_correction_equals_the_uncorrected_error(models):
    # perfect cameras: the perceived position is the true one, so |correction| is the
    # kinematic error and EPEC removes nearly all of it at the target
    row = at_target(models, TABLE_II["arm2"], 30, np.random.default_rng(3))
    assert row.members == 30
    assert row.correction_mean_mm == pytest.approx(row.uncorrected_mean_mm, rel=1e-6)
    assert row.corrected_mean_mm < 0.1 * row.uncorrected_mean_mm


def test_table_iii_is_reproducible_from_its_seed(models):
    a = table_iii(models, seed=11, members=8, sets=["arm1", "camera2"])
    b = table_iii(models, seed=11, members=8, sets=["arm1", "camera2"])
    assert [r.to_dict() for r in a] == [r.to_dict() for r in b]
    assert [r.set for r in a] == ["arm1", "camera2"]
    # more error, more uncorrected error (paper Table III ordering of the arm sets)
    rows = table_iii(models, seed=11, members=30, sets=["arm1", "arm3"])
    assert rows[1].uncorrected_mean_mm > rows[0].uncorrected_mean_mm


def test_inverse_batch_agrees_with_the_arm_inverse(models):
    rng = np.random.default_rng(4)
    target = np.array(AT_TARGET_POSITION_M)
    positions = target + rng.normal(0.0, 0.03, (6, 3))
    approaches = facing_cameras(models, positions)
    seed = models.arm.inverse(target, facing_cameras(models, target)[0], tool="MB")
    q, ok = inverse_batch(models.arm, positions, approaches, np.broadcast_to(seed, (6, 5)))
    assert np.all(ok)
    for qi, p, a in zip(q, positions, approaches):
        np.testing.assert_allclose(qi, models.arm.inverse(p, a, tool="MB", seed=seed),
                                   atol=1e-8)


def test_inverse_batch_marks_unreachable_poses(models):
    seed = models.arm.inverse(np.array(AT_TARGET_POSITION_M),
                              facing_cameras(models, np.array(AT_TARGET_POSITION_M))[0])
    far = np.array([[3.0, 0.0, 0.0]])
    q, ok = inverse_batch(models.arm, far, facing_cameras(models, far), seed[None])
    assert not ok[0] and np.all(np.isnan(q[0]))


def test_locality_final_error_grows_with_distance_from_the_correction(models):
    centre = np.array(AT_TARGET_POSITION_M)
    offsets = np.array([[0, 0, 0], [0.0, 0.05, 0], [0.0, -0.1, 0.0], [-0.1, 0.1, -0.05],
                        [0.1, -0.15, -0.1]])
    targets = centre + offsets
    workspace = Workspace(targets, facing_cameras(models, targets), centre[None],
                          facing_cameras(models, centre[None]))
    curve = locality(models, TABLE_II["arm3"], workspace, 20, np.random.default_rng(5))
    assert curve.fit_degree == 1
    near, far = curve.mean_final_error_m[0, 0], curve.mean_final_error_m[0, -1]
    assert far > 3 * near
    assert curve.fit_coefficients[0] > 0  # error grows with distance
    assert curve.uncorrected_mean_m > far
    cam = locality(models, TABLE_II["camera1"], workspace, 10, np.random.default_rng(6))
    assert cam.fit_degree == 2


def test_inverse_batch_marks_a_nan_goal_unreached(models):
    target = np.array(AT_TARGET_POSITION_M)
    seed = models.arm.inverse(target, facing_cameras(models, target)[0])
    goals = np.array([target, [np.nan, 0.0, 0.0]])
    q, ok = inverse_batch(models.arm, goals, facing_cameras(models, target), seed[None])
    assert ok.tolist() == [True, False]
