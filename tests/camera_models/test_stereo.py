"""Triangulation (paper eq. 4): closest point of two rays, the ray gap, and the flagged
cases (near-parallel rays, rays that diverge)."""

from __future__ import annotations

import numpy as np
import pytest

from camera_models import CameraModelError, triangulate


def test_rays_through_a_common_point_meet_there():
    point = np.array([1.2, -0.3, 0.4])
    origin_a, origin_b = np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.2, 0.0])
    points_m, gap_m = triangulate(origin_a, point - origin_a, origin_b, 3.0 * (point - origin_b))
    np.testing.assert_allclose(points_m, point, atol=1e-14)
    assert points_m.shape == (3,) and np.shape(gap_m) == ()
    assert gap_m == pytest.approx(0.0, abs=1e-14)


def test_skew_rays_give_the_midpoint_and_the_gap():
    points_m, gap_m, valid = triangulate(
        [[0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]], [[5.0, -3.0, 2.0]], [[0.0, 2.0, 0.0]],
        return_valid=True,
    )
    np.testing.assert_allclose(points_m, [[5.0, 0.0, 1.0]], atol=1e-14)
    np.testing.assert_allclose(gap_m, [2.0], atol=1e-14)
    assert valid.tolist() == [True]


def test_vectorized_and_broadcast():
    rng = np.random.default_rng(4)
    targets = rng.uniform(-1, 1, (50, 3)) + [3.0, 0.0, 0.0]
    origin_a, origin_b = np.zeros(3), np.array([0.0, 0.1, 0.0])
    points_m, gap_m = triangulate(origin_a, targets - origin_a, origin_b, targets - origin_b)
    assert points_m.shape == (50, 3) and gap_m.shape == (50,)
    np.testing.assert_allclose(points_m, targets, atol=1e-12)
    assert np.all(gap_m < 1e-12)


def test_near_parallel_rays_are_flagged_not_guessed():
    points_m, gap_m, valid = triangulate(
        [[0, 0, 0], [0, 0, 0]],
        [[1, 0, 0], [1, 0, 0]],
        [[0, 0.1, 0], [0, 0.1, 0]],
        [[1, 0, 0], [1, -1e-3, 0]],
        return_valid=True,
    )
    assert np.all(np.isnan(points_m[0])) and gap_m[0] == np.inf and not valid[0]
    assert valid[1]
    np.testing.assert_allclose(points_m[1], [100.0, 0.0, 0.0], atol=1e-9)
    # a custom threshold flags the 1 mrad pair too
    _, gap_m, valid = triangulate(
        [0, 0, 0], [1, 0, 0], [0, 0.1, 0], [1, -1e-3, 0], min_angle_rad=1e-2, return_valid=True
    )
    assert gap_m == np.inf and not valid


def test_zero_direction_is_flagged():
    points_m, gap_m = triangulate([0, 0, 0], [0, 0, 0], [0, 0.1, 0], [1, 0, 0])
    assert np.all(np.isnan(points_m)) and gap_m == np.inf


def test_diverging_rays_have_no_point_but_keep_their_gap():
    # the lines cross behind both origins
    points_m, gap_m, valid = triangulate(
        [1.0, 0.0, 0.0], [1.0, 0.1, 0.0], [1.0, 0.3, 0.0], [1.0, 0.2, 0.0], return_valid=True
    )
    assert np.all(np.isnan(points_m)) and not valid
    assert gap_m == pytest.approx(0.0, abs=1e-12)


def test_bad_shapes_raise():
    with pytest.raises(CameraModelError, match="broadcast"):
        triangulate(np.zeros((4, 3)), np.ones((5, 3)), np.zeros(3), np.ones(3))
    with pytest.raises(CameraModelError, match=r"\(\.\.\., 3\)"):
        triangulate(np.zeros(2), np.ones(2), np.zeros(2), np.ones(2))
