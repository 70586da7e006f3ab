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


def _hazcams():
    from epec_ground.sim.perturb import hazcam_pair

    pair = hazcam_pair()
    return pair.left, pair.right


def test_pixel_jacobian_matches_central_differences_and_the_plain_call():
    """``triangulate_pixels(..., jacobian=True)``: the same points as the plain call, the
    signed gap's magnitude is the ray gap, and both derivatives per eye agree with central
    differences of the pixels; a pair whose rays diverge is flagged, its row NaN."""
    from camera_models import triangulate_pixels

    left, right = _hazcams()
    points = np.array([[0.8, 0.05, 0.3], [0.9, -0.1, 0.25]])
    px_l, px_r = left.project(points)[0], right.project(points)[0] + [[0.3, -0.2], [0.0, 0.4]]
    tri = triangulate_pixels(left, right, px_l, px_r, jacobian=True)
    plain, gap = triangulate_pixels(left, right, px_l, px_r)
    np.testing.assert_array_equal(tri.point_m, plain)
    np.testing.assert_allclose(np.abs(tri.gap_signed_m), gap, rtol=1e-9)
    h = 1e-4
    for eye, (d_point, d_gap) in enumerate(((tri.d_point_d_left_px, tri.d_gap_d_left_px),
                                            (tri.d_point_d_right_px, tri.d_gap_d_right_px))):
        for axis in range(2):
            step = np.zeros((2, 2))
            step[:, axis] = h
            shifted = [triangulate_pixels(left, right, px_l + s * step * (eye == 0),
                                          px_r + s * step * (eye == 1), jacobian=True)
                       for s in (1, -1)]
            np.testing.assert_allclose(
                (shifted[0].point_m - shifted[1].point_m) / (2 * h), d_point[:, :, axis],
                rtol=1e-5, atol=1e-10)
            np.testing.assert_allclose(
                (shifted[0].gap_signed_m - shifted[1].gap_signed_m) / (2 * h),
                d_gap[:, axis], rtol=1e-5, atol=1e-10)
    behind = triangulate_pixels(left, right, px_l, np.array([px_r[0], [1.0e4, 1.0e4]]),
                                jacobian=True)
    assert behind.valid.tolist() == [True, False]
    assert np.all(np.isnan(behind.d_point_d_left_px[1]))
    np.testing.assert_array_equal(behind.d_point_d_left_px[0], tri.d_point_d_left_px[0])
    with pytest.raises(CameraModelError, match="no options"):
        triangulate_pixels(left, right, px_l, px_r, jacobian=True, min_angle_rad=0.1)
