"""Forward kinematics against the MER flight code, the Jacobian against finite differences."""

from __future__ import annotations

import json

import numpy as np
import pytest

from epec_ground.arm import (
    Arm,
    approach_azimuth_elevation,
    approach_from_azimuth_elevation,
    load_arm,
)
from epec_ground.base.errors import ConfigError, InputError


@pytest.fixture(scope="module")
def fk_vectors(oracle_dir):
    return json.loads((oracle_dir / "mer_idd_fk_vectors.json").read_text())["vectors"]


@pytest.mark.parametrize("vehicle", ["MER1", "MER2"])
@pytest.mark.parametrize("tool", ["MI", "RAT", "MB", "APXS", "TURRET"])
def test_forward_matches_flight_code_on_every_vector(fk_vectors, vehicle, tool):
    rows = [v for v in fk_vectors if v["vehicle"] == vehicle and v["tool"] == tool]
    assert len(rows) >= 20
    arm = load_arm(vehicle)
    pose = arm.forward(np.array([r["joints_rad"] for r in rows]), tool=tool)
    np.testing.assert_allclose(pose.position, [r["position_m"] for r in rows], rtol=0, atol=1e-9)
    np.testing.assert_allclose(pose.approach, [r["approach"] for r in rows], rtol=0, atol=1e-9)
    az, el = approach_azimuth_elevation(pose.approach)
    np.testing.assert_allclose(az, [r["azimuth_rad"] for r in rows], atol=1e-9)
    np.testing.assert_allclose(el, [r["elevation_rad"] for r in rows], atol=1e-9)


def test_single_joint_set_matches_batch_and_pose_is_consistent():
    arm = load_arm("MER1")
    rng = np.random.default_rng(3)
    q = rng.uniform(-np.pi, np.pi, size=(7, 5))
    batch = arm.forward(q, tool="MB")
    one = arm.forward(q[4], tool="MB")
    assert one.position.shape == (3,) and one.rotation.shape == (3, 3)
    assert one.rover_T_tool.shape == (4, 4) and batch.rover_T_tool.shape == (7, 4, 4)
    np.testing.assert_allclose(one.rover_T_tool, batch.rover_T_tool[4], atol=1e-15)
    rot = batch.rotation
    np.testing.assert_allclose(rot @ rot.swapaxes(1, 2), np.broadcast_to(np.eye(3), rot.shape),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)
    np.testing.assert_allclose(batch.approach, rot[:, :, 2])


def test_azimuth_elevation_round_trip():
    rng = np.random.default_rng(0)
    az, el = rng.uniform(-np.pi, np.pi, 50), rng.uniform(-1.5, 1.5, 50)
    back_az, back_el = approach_azimuth_elevation(approach_from_azimuth_elevation(az, el))
    np.testing.assert_allclose(back_az, az, atol=1e-12)
    np.testing.assert_allclose(back_el, el, atol=1e-12)


@pytest.mark.parametrize("tool", ["MB", "APXS", "TURRET"])
def test_jacobian_matches_central_differences(tool):
    arm = load_arm("MER2")
    rng = np.random.default_rng(11)
    q = rng.uniform(-np.pi, np.pi, size=(6, 5))
    jac = arm.jacobian(q, tool=tool)
    assert jac.shape == (6, 6, 5) and arm.jacobian(q[0], tool=tool).shape == (6, 5)
    step = 1e-6
    numeric = np.empty_like(jac)
    for j in range(5):
        dq = np.zeros(5)
        dq[j] = step
        plus, minus = arm.forward(q + dq, tool=tool), arm.forward(q - dq, tool=tool)
        numeric[:, :3, j] = (plus.position - minus.position) / (2 * step)
        numeric[:, 3:, j] = (plus.approach - minus.approach) / (2 * step)
    np.testing.assert_allclose(jac, numeric, atol=1e-8)


def test_theta_offsets_and_base_move_the_tool():
    arm = load_arm("MER1")
    q = np.array([0.1, -0.4, 0.9, 0.3, -1.2])
    shifted = arm.replace(theta_offset_rad=[0.0, 0.01, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(shifted.forward(q).position, arm.forward(q + [0, 0.01, 0, 0, 0])
                               .position, atol=1e-15)
    moved = arm.perturbed(base_translation_m=[0.001, 0.0, -0.002])
    np.testing.assert_allclose(moved.forward(q).position - arm.forward(q).position,
                               [0.001, 0.0, -0.002], atol=1e-15)
    assert isinstance(moved, Arm) and moved.a_m.flags.writeable is False


def test_bad_inputs_raise_clear_errors():
    arm = load_arm("MER1")
    with pytest.raises(InputError, match="shape"):
        arm.forward([0.0, 0.0, 0.0])
    with pytest.raises(InputError, match="no tool 'PANCAM'"):
        arm.forward(np.zeros(5), tool="PANCAM")
    with pytest.raises(ConfigError, match="unknown arm"):
        load_arm("MER9")
    with pytest.raises(ConfigError, match="lower < upper"):
        arm.replace(joint_limits_rad=np.zeros((5, 2)))


def test_within_limits():
    arm = load_arm("MER1")
    mid = arm.joint_limits_rad.mean(axis=1)
    outside = mid.copy()
    outside[2] = arm.joint_limits_rad[2, 1] + 0.01
    assert arm.within_limits(mid) is True
    assert arm.within_limits(outside) is False
    np.testing.assert_array_equal(arm.within_limits(np.stack([mid, outside])), [True, False])
