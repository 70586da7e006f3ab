"""Inverse kinematics: closed-form branches, seed selection, limits, clear failures."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from epec_ground.arm import load_arm
from epec_ground.arm.inverse import closed_form_branches
from epec_ground.base.errors import InputError, UnreachableError


def _random_joints(arm, n, rng):
    lo, hi = arm.joint_limits_rad.T
    return rng.uniform(lo, hi, size=(n, 5))


@pytest.mark.parametrize("vehicle", ["MER1", "MER2"])
def test_round_trip_10000_random_reachable_poses(vehicle):
    arm = load_arm(vehicle)
    rng = np.random.default_rng(20070501)
    q_true = _random_joints(arm, 10_000, rng)
    target = arm.forward(q_true, tool="MB")
    # seed near the truth (as from the current joints) but not on it
    seed = q_true + rng.normal(0.0, 0.05, size=q_true.shape)
    q = arm.inverse(target.position, target.approach, tool="MB", seed=seed)
    reached = arm.forward(q, tool="MB")
    assert np.max(np.linalg.norm(reached.position - target.position, axis=1)) <= 1e-9
    assert np.max(np.linalg.norm(reached.approach - target.approach, axis=1)) <= 1e-9
    assert np.all(arm.within_limits(q))
    # the returned branch is never farther from the seed than the generating one, and is
    # that one except close to a singularity where two branches meet
    assert np.all(np.linalg.norm(q - seed, axis=1) <= np.linalg.norm(q_true - seed, axis=1) + 1e-9)
    assert np.mean(np.max(np.abs(q - q_true), axis=1) < 1e-6) > 0.99


@pytest.mark.parametrize("tool", ["MI", "RAT", "APXS", "TURRET"])
def test_round_trip_other_tools(tool):
    arm = load_arm("MER1")
    rng = np.random.default_rng(7)
    q_true = _random_joints(arm, 500, rng)
    target = arm.forward(q_true, tool=tool)
    q = arm.inverse(target.position, target.approach, tool=tool, seed=q_true)
    reached = arm.forward(q, tool=tool)
    assert np.max(np.abs(reached.position - target.position)) <= 1e-9
    assert np.max(np.abs(reached.approach - target.approach)) <= 1e-9


def test_closed_form_is_exact_on_the_flight_arm_without_refinement():
    arm = load_arm("MER2")
    rng = np.random.default_rng(5)
    q_true = rng.uniform(-np.pi, np.pi, size=(200, 5))
    target = arm.forward(q_true, tool="MB")
    q, status = closed_form_branches(arm, target.position, target.approach, tool="MB")
    assert q.shape == (200, 8, 5)
    solved = status == 0
    reached = arm.forward(q[solved], tool="MB")
    rep_p = np.repeat(target.position[:, None], 8, axis=1)[solved]
    assert np.max(np.abs(reached.position - rep_p)) < 1e-12
    # every pose is reached by several branches, and the generating joints are among them
    assert np.all(solved.sum(axis=1) >= 2)
    wrapped = np.angle(np.exp(1j * (q - q_true[:, None, :])))
    assert np.all(np.min(np.max(np.abs(wrapped), axis=2), axis=1) < 1e-8)


def test_inverse_all_branches_reach_the_target_and_seed_picks_among_them():
    arm = load_arm("MER1")
    q_true = np.array([0.2, 0.3, 1.1, 0.4, -0.6])
    target = arm.forward(q_true, tool="MB")
    solutions = arm.inverse_all(target.position, target.approach, tool="MB", seed=q_true)
    assert solutions.shape[0] >= 2 and solutions.shape[1] == 5
    np.testing.assert_allclose(solutions[0], q_true, atol=1e-9)
    for q in solutions:
        pose = arm.forward(q, tool="MB")
        np.testing.assert_allclose(pose.position, target.position, atol=1e-9)
        np.testing.assert_allclose(pose.approach, target.approach, atol=1e-9)
        assert arm.within_limits(q)
    # seeding at another branch returns that branch
    other = solutions[1]
    np.testing.assert_allclose(arm.inverse(target.position, target.approach, seed=other + 0.01),
                               other, atol=1e-9)


def test_mb_tool_angle_is_not_pi():
    # turning the MB by exactly pi instead of 3.3161 rad would miss the target by centimetres
    arm = load_arm("MER1")
    q_true = np.array([0.1, 0.2, 0.9, 0.5, 0.3])
    target = arm.forward(q_true, tool="MB")
    q = arm.inverse(target.position, target.approach, tool="MB", seed=q_true)
    assert abs(q[4] - q_true[4]) < 1e-9
    wrong = arm.replace(tools={**arm.tools, "MB": (arm.tools["MB"].length_m, np.pi)})
    assert np.linalg.norm(wrong.forward(q, tool="MB").position - target.position) > 0.01


def test_perturbed_arm_inverts_through_newton():
    arm = load_arm("MER1")
    rng = np.random.default_rng(9)
    bent = arm.perturbed(
        delta_a_m=rng.normal(0, 0.002, 5),
        delta_d_m=rng.normal(0, 0.002, 5),
        delta_alpha_rad=rng.normal(0, np.radians(0.5), 5),
        delta_theta_offset_rad=rng.normal(0, np.radians(1.0), 5),
        base_translation_m=rng.normal(0, 0.002, 3),
        base_rotation_rad=rng.normal(0, np.radians(0.3), 3),
    )
    q_true = _random_joints(arm, 300, rng) * 0.8
    target = bent.forward(q_true, tool="MB")
    q = bent.inverse(target.position, target.approach, tool="MB", seed=q_true)
    reached = bent.forward(q, tool="MB")
    assert np.max(np.abs(reached.position - target.position)) <= 1e-9
    assert np.max(np.abs(reached.approach - target.approach)) <= 1e-9


def test_unreachable_position_names_target_and_reason():
    arm = load_arm("MER1")
    with pytest.raises(UnreachableError, match=r"MB at position_m \[3\.0000.*out of reach"):
        arm.inverse([3.0, 0.0, 0.2], [0.0, 0.0, 1.0], tool="MB")


def test_unachievable_approach_is_reported_as_such():
    arm = load_arm("MER1")
    q = np.array([0.0, 0.3, 0.05, -0.2, 0.0])  # nearly stretched out
    target = arm.forward(q, tool="MB")
    with pytest.raises(UnreachableError, match="approach not achievable"):
        arm.inverse(target.position, -target.approach, tool="MB")


def test_joint_limit_failure_names_the_joint():
    arm = load_arm("MER1")
    limits = np.array(arm.joint_limits_rad)
    limits[0] = [-0.1, 0.1]
    narrow = arm.replace(joint_limits_rad=limits)
    target = arm.forward(np.array([1.0, 0.2, 0.8, 0.3, 0.0]), tool="MB")
    with pytest.raises(UnreachableError, match=r"joint limit.*J1"):
        narrow.inverse(target.position, target.approach, tool="MB")


def test_batch_failure_names_the_pose_index():
    arm = load_arm("MER2")
    good = arm.forward(np.array([0.0, 0.3, 0.9, 0.4, 0.0]), tool="MB")
    positions = np.stack([good.position, [0.0, 0.0, 5.0]])
    with pytest.raises(UnreachableError, match="pose 1 of 2"):
        arm.inverse(positions, np.stack([good.approach, good.approach]), tool="MB")


def test_bad_inverse_inputs():
    arm = load_arm("MER1")
    with pytest.raises(InputError, match="non-zero direction"):
        arm.inverse([0.9, 0.0, 0.2], [0.0, 0.0, 0.0])
    with pytest.raises(InputError, match="seed"):
        arm.inverse([0.9, 0.0, 0.2], [0.0, 0.0, 1.0], seed=[0.0, 1.0])


def test_approach_along_the_pitch_axes_follows_the_seed():
    # tool z parallel to joints 2-4: a one-parameter family of solutions; stay with the seed
    arm = load_arm("MER1")
    q_true = np.array([0.2, 0.3, 0.9, 0.4, np.pi - arm.tools["MB"].angle_rad])
    target = arm.forward(q_true, tool="MB")
    pitch_axis = arm.link_frames(q_true)[1, :3, 2]
    assert abs(abs(target.approach @ pitch_axis) - 1.0) < 1e-12
    q = arm.inverse(target.position, target.approach, tool="MB", seed=q_true)
    np.testing.assert_allclose(arm.forward(q, tool="MB").position, target.position, atol=1e-9)
    np.testing.assert_allclose(q, q_true, atol=1e-9)


@settings(max_examples=60, deadline=None)
# found by a random run (--hypothesis-seed=8): q3 = 0, the elbow fully stretched
@example(vehicle="MER1", tool="MI", fractions=[0.0, 0.5, 0.5, 0.0, 0.0])
@given(
    vehicle=st.sampled_from(["MER1", "MER2"]),
    tool=st.sampled_from(["MI", "RAT", "MB", "APXS", "TURRET"]),
    fractions=st.lists(st.floats(0.0, 1.0), min_size=5, max_size=5),
)
def test_property_forward_then_inverse_reaches_the_pose(vehicle, tool, fractions):
    arm = load_arm(vehicle)
    lo, hi = arm.joint_limits_rad.T
    q_true = lo + np.asarray(fractions) * (hi - lo)
    target = arm.forward(q_true, tool=tool)
    for q in arm.inverse_all(target.position, target.approach, tool=tool, seed=q_true):
        pose = arm.forward(q, tool=tool)
        assert np.max(np.abs(pose.position - target.position)) <= 1e-9
        assert np.max(np.abs(pose.approach - target.approach)) <= 1e-9


@pytest.mark.parametrize("vehicle", ["MER1", "MER2"])
@pytest.mark.parametrize("tool", ["MB", "MI", "APXS"])
def test_stretched_elbow_family_is_reachable(vehicle, tool):
    # q3 = 0 (inside the limits): |cos q3| rounds to just above 1; 200 random such poses
    arm = load_arm(vehicle)
    rng = np.random.default_rng(17)
    q_true = _random_joints(arm, 200, rng)
    q_true[:, 2] = 0.0
    target = arm.forward(q_true, tool=tool)
    q = arm.inverse(target.position, target.approach, tool=tool, seed=q_true)
    reached = arm.forward(q, tool=tool)
    assert np.max(np.linalg.norm(reached.position - target.position, axis=1)) <= 1e-9
    assert np.max(np.abs(reached.approach - target.approach)) <= 1e-9


def test_just_beyond_full_stretch_is_not_reached_by_the_stretched_branch():
    # 0.1 mm farther out along the stretched upper arm (shoulder -> wrist, in the arm's
    # plane): that elbow branch cannot reach it (the rounding tolerance does not stretch the
    # arm); only the other wrist branches, bent at the elbow, do, and they land exactly
    arm = load_arm("MER1")
    q = np.array([0.3, 0.2, 0.0, -0.4, 0.5])
    pose = arm.forward(q, tool="MB")
    frames = arm.link_frames(q)
    outward = frames[3, :3, 3] - frames[1, :3, 3]
    outward /= np.linalg.norm(outward)
    target = pose.position + 1e-4 * outward
    solutions = arm.inverse_all(target, pose.approach, tool="MB", seed=q)
    assert len(solutions) > 0
    for sol in solutions:
        assert abs(sol[2]) > 0.1
        assert np.linalg.norm(arm.forward(sol, tool="MB").position - target) <= 1e-9
