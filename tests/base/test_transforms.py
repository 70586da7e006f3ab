"""epec_ground.base.transforms: the one home of rotations and of rigid-transform validation."""

import numpy as np
import pytest

from epec_ground.base.errors import DetectionError, InputError
from epec_ground.base.transforms import (
    axis_angle_matrix,
    check_transform,
    rotation_from_vector,
    skew,
)


def _textbook_rodrigues(vector):
    angle = np.linalg.norm(vector)
    k = skew(vector / angle)
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def test_rotation_from_vector_is_rodrigues_one_and_batched():
    rng = np.random.default_rng(3)
    vectors = rng.normal(size=(50, 3)) * rng.uniform(1e-6, 3.0, (50, 1))
    batch = rotation_from_vector(vectors)
    assert batch.shape == (50, 3, 3)
    np.testing.assert_allclose(batch, [_textbook_rodrigues(v) for v in vectors], atol=1e-14)
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", batch, batch),
                               np.broadcast_to(np.eye(3), (50, 3, 3)), atol=1e-14)
    np.testing.assert_array_equal(batch[7], rotation_from_vector(vectors[7]))
    np.testing.assert_array_equal(rotation_from_vector(np.zeros(3)), np.eye(3))
    assert rotation_from_vector(np.empty((0, 3))).shape == (0, 3, 3)
    with pytest.raises(InputError, match="rotation vector"):
        rotation_from_vector(np.zeros(4))


def test_axis_angle_is_the_rotation_vector_of_the_unit_axis():
    axis, angle = np.array([0.3, -2.0, 0.5]), 0.7
    np.testing.assert_allclose(axis_angle_matrix(axis, angle),
                               rotation_from_vector(axis / np.linalg.norm(axis) * angle),
                               atol=1e-15)
    quarter = axis_angle_matrix((0, 0, 1), np.pi / 2)
    np.testing.assert_allclose(quarter @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)


def test_skew_is_the_cross_product():
    v, w = np.array([1.0, -2.0, 0.5]), np.array([0.2, 0.4, -3.0])
    np.testing.assert_allclose(skew(v) @ w, np.cross(v, w))


def test_check_transform_accepts_a_rigid_transform_and_names_what_is_wrong():
    pose = np.eye(4)
    pose[:3, :3] = axis_angle_matrix((1, 1, 0), 0.4)
    pose[:3, 3] = (1.0, 0.0, 0.2)
    np.testing.assert_array_equal(check_transform(pose.tolist()), pose)
    with pytest.raises(InputError, match="rover_T_tool must be a finite 4x4"):
        check_transform(np.eye(3))
    nan = pose.copy()
    nan[0, 3] = np.nan
    with pytest.raises(InputError, match="finite 4x4"):
        check_transform(nan)
    mirrored = pose.copy()
    mirrored[:3, 0] *= -1.0
    with pytest.raises(DetectionError, match="base_T_tool: rotation part is not a proper"):
        check_transform(mirrored, "base_T_tool", error=DetectionError)
    stretched = pose.copy()
    stretched[:3, :3] *= 1.01
    with pytest.raises(InputError, match="not a proper rotation"):
        check_transform(stretched)
