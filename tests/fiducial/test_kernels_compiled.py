"""The detector's compiled stages against the numpy definitions they replaced (issue 14:
the Python glue between the compiled kernels was fused into them; these are the array
expressions of the previous code, and each compiled stage must give their numbers)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from epec_ground.config import FiducialConfig
from epec_ground.fiducial import edges, search
from epec_ground.fiducial.detect import _detection_window, detect_ring
from epec_ground.fiducial.kernels import (
    box_count_at_least,
    box_noise_sigma_dn,
    median,
    noise_sigma_dn,
    score_grid,
)
from epec_ground.fiducial.metrics import ring_contrast
from epec_ground.fiducial.score import edge_sample_points
from epec_ground.fiducial.template import _unit_circle, projected_ring, ring_points_m
from epec_ground.fiducial.template import ring_template as compiled_ring_template
from tests.fiducial.helpers import CONFIG, HAZCAM_LEFT, rendered_scene
from tests.fiducial.test_metrics_compiled import _ring


def _covariance_by_definition(design, residual, weights, curvature, noise_dn, edge_offset_px,
                              presmooth_sigma_px, scatter_gain):
    """``edges._covariance`` as it was written in numpy (einsum and batched solve), for one
    of its two scatter gains."""
    if weights.sum() <= 0:
        return np.full((2, 2), np.inf)
    hessian = design.T @ (design * weights[:, None])
    inverse = np.linalg.inv(hessian)
    points = len(residual) // 2
    sectors = edges.JACKKNIFE_SECTORS if points % edges.JACKKNIFE_SECTORS == 0 else 2
    half = sectors // 2
    layout = (2, 2, half, points // sectors, design.shape[1])
    scores = (design * (weights * residual)[:, None]).reshape(layout).sum(axis=(0, 1, 3))
    weighted = (design * weights[:, None]).reshape(layout)
    hessians = np.einsum("abgpi,abgpj->gij", design.reshape(layout), weighted)
    shifts = -np.linalg.solve(hessian[None] - hessians, scores[..., None])[:, :2, 0]
    centred = shifts - shifts.mean(axis=0)
    jackknife = scatter_gain * (half - 1) / half * centred.T @ centred
    gain = edges._offset_noise_gain(round(float(edge_offset_px), 4),
                                    round(float(presmooth_sigma_px), 4))
    with np.errstate(divide="ignore", invalid="ignore"):
        var_t = np.where(weights > 0, edges._H**2 * gain * noise_dn**2 / curvature**2, 0.0)
    scores_noise = design * (weights * np.sqrt(var_t))[:, None]
    noise = (inverse @ (scores_noise.T @ scores_noise) @ inverse)[:2, :2] * edges.NOISE_GAIN
    cov = jackknife if np.trace(jackknife) >= np.trace(noise) else noise
    return 0.5 * (cov + cov.T) + edges.FLOOR_PX**2 * np.eye(2)


@pytest.mark.parametrize("points_per_circle", [16, 96, 40])
def test_compiled_covariance_matches_its_definition(points_per_circle):
    rng = np.random.default_rng(points_per_circle)
    count = 2 * points_per_circle
    for _ in range(5):
        design = rng.normal(size=(count, 6))
        residual = rng.normal(0, 0.05, count)
        weights = rng.uniform(0.5, 2.0, count) * (rng.uniform(size=count) > 0.1)
        curvature = -rng.uniform(5.0, 50.0, count)
        got = edges._covariance(design, residual, weights, curvature, 3.0, 0.75, 0.7)
        for cov, gain in zip(got, (edges.SCATTER_GAIN, edges.TEMPLATE_SCATTER_GAIN)):
            expected = _covariance_by_definition(design, residual, weights, curvature, 3.0,
                                                 0.75, 0.7, gain)
            np.testing.assert_allclose(cov, expected, rtol=1e-10, atol=1e-18)
    assert np.all(np.isinf(edges._covariance(design, residual, np.zeros(count), curvature,
                                             3.0, 0.75, 0.7)))


def _refine_by_definition(image, outer, inner, start, step, spacings, polish):
    """``search.refine_offset`` as it was written: numpy quadratic fits of score_grid."""
    offset = np.asarray(start, dtype=float)
    schedule = [*spacings] + ([step] * 4 if polish else [])
    hessian, peak = np.zeros((2, 2)), 0.0
    for index, spacing in enumerate(schedule):
        stencil = search._STENCIL if index < len(spacings) else search._STENCIL3
        scores = score_grid(image, outer, inner, offset[0] + spacing * stencil,
                            offset[1] + spacing * stencil, len(outer) // 2, 1, 1.0, False)
        reach = (scores.shape[0] - 1) // 2
        fit = search._FIT3 if reach == 1 else search._FIT
        c0, cx, cy, cxx, cxy, cyy = (fit @ scores.ravel()).tolist()
        determinant = 4 * cxx * cyy - cxy * cxy
        if cxx < 0 and determinant > 0:
            vx = (cxy * cy - 2 * cyy * cx) / determinant
            vy = (cxy * cx - 2 * cxx * cy) / determinant
        else:
            row, col = divmod(int(np.argmax(scores)), scores.shape[1])
            vx, vy = col - reach, row - reach
        vx, vy = min(max(vx, -reach), reach), min(max(vy, -reach), reach)
        peak = c0 + cx * vx + cy * vy + cxx * vx * vx + cxy * vx * vy + cyy * vy * vy
        offset = offset + spacing * np.array([vx, vy])
        hessian = np.array([[2 * cxx, cxy], [cxy, 2 * cyy]]) / spacing**2
        if index >= len(spacings) and math.hypot(vx, vy) * spacing < 0.01:
            break
    return offset, peak, hessian


@pytest.mark.parametrize("spacings, polish", [((0.5,), True), ((0.5,), False), ((), True)])
def test_compiled_refinement_matches_its_definition(spacings, polish):
    rng = np.random.default_rng(7)
    for _ in range(4):
        image, template = _ring(rng, 48)
        outer, inner = edge_sample_points(template.edge_px, template.inward, 0.75)
        start = rng.uniform(-1.0, 1.0, 2)
        got = search.refine_offset(image, outer, inner, start, 0.25, spacings, polish)
        expected = _refine_by_definition(image, outer, inner, start, 0.25, spacings, polish)
        for a, b in zip(got, expected):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)


def test_compiled_level_points_match_their_definition():
    rng = np.random.default_rng(3)
    _, template = _ring(rng, 96)
    outer, inner = edge_sample_points(template.edge_px, template.inward, 0.75)
    got_outer, got_inner = search._sample_points(template.edge_px.reshape(-1, 2),
                                                 template.inward.reshape(-1, 2), 0.75, 3.0, 5.0)
    np.testing.assert_array_equal(got_outer, outer - [3.0, 5.0])
    np.testing.assert_array_equal(got_inner, inner - [3.0, 5.0])
    level_outer, level_inner, points, lo, hi = search._level_samples(outer, inner, 1, 60, 50,
                                                                     96, 16, 0.75)
    o, i = outer.reshape(2, 96, 2)[:, ::6].reshape(-1, 2), inner.reshape(2, 96, 2)[:, ::6] \
        .reshape(-1, 2)
    mid, across = 0.5 * (o + i) / 2.0, 0.5 * (i - o) / 0.75
    np.testing.assert_allclose(level_outer, mid - across, rtol=0, atol=1e-12)
    np.testing.assert_allclose(level_inner, mid + across, rtol=0, atol=1e-12)
    both = np.concatenate([mid - across, mid + across])
    assert points == 16
    assert tuple(lo) == tuple(math.ceil(-v) for v in both.min(axis=0))
    assert tuple(hi) == (math.floor(49 - both[:, 0].max()), math.floor(59 - both[:, 1].max()))


def test_compiled_fit_summary_matches_its_definition():
    rng = np.random.default_rng(11)
    for _ in range(5):
        peak = rng.uniform(1.0, 100.0, 96)
        curvature = -rng.uniform(1.0, 50.0, 96)
        weights = rng.uniform(0, 1, 96) * (rng.uniform(size=96) > 0.3)
        support, step, width = edges._fit_summary(peak, curvature, weights, 48)
        inlier = (weights > 0).reshape(2, -1)
        np.testing.assert_allclose(support, inlier.mean(axis=1))
        np.testing.assert_allclose(step, [np.median(p[i]) for p, i in
                                          zip(peak.reshape(2, -1), inlier)])
        keep = weights > 0
        assert width == pytest.approx(edges._H * np.median(np.sqrt(peak[keep] /
                                                                    np.abs(curvature[keep]))))
        above = below = 0
        for p, i in zip(peak.reshape(2, -1), inlier):
            steps = np.abs(p[i])
            above += np.sum(steps >= 1.5 * np.median(steps))
            below += np.sum(steps * 1.5 <= np.median(steps))
        assert edges._gain_spread(peak, weights, 48, 1.5) == pytest.approx(
            (above / keep.sum(), below / keep.sum()))
    assert edges._gain_spread(peak, np.zeros(96), 48, 1.5) == (1.0, 1.0)
    assert edges._fit_summary(peak, curvature, np.zeros(96), 48)[2] == np.inf


def test_compiled_boxes_match_their_definitions():
    rng = np.random.default_rng(5)
    image = np.round(rng.normal(3000.0, 800.0, (70, 90)).clip(0, 4095))
    points = rng.uniform(-3.0, 95.0, (40, 2))
    for margin in (0.0, 6.0):
        (x_min, y_min), (x_max, y_max) = points.min(axis=0), points.max(axis=0)
        x0, y0 = max(math.floor(x_min - margin), 0), max(math.floor(y_min - margin), 0)
        x1, y1 = min(math.ceil(x_max + margin), 89), min(math.ceil(y_max + margin), 69)
        box = image[y0:y1 + 1, x0:x1 + 1]
        assert box_noise_sigma_dn(image, points, margin) == \
            noise_sigma_dn(np.ascontiguousarray(box))
        if margin == 0.0:
            assert box_count_at_least(image, points, 4095.0) == np.count_nonzero(box >= 4095)


def _ring_template_by_definition(camera_model, rover_T_tool, points_per_circle):
    """``ring_template``'s numpy expressions before they were compiled."""
    pose = np.asarray(rover_T_tool, float)
    theta = np.arange(points_per_circle) * (2.0 * np.pi / points_per_circle)
    cos_sin = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    radii = np.array([CONFIG.fiducial.inner_radius_m, CONFIG.fiducial.outer_radius_m])
    rotation, centre_m = pose[:3, :3], pose[:3, 3]
    radial_m = cos_sin @ rotation[:, :2].T
    edge_m = centre_m + radii[:, None, None] * radial_m
    points = np.concatenate([centre_m[None], edge_m.reshape(-1, 3)])
    pixels, _, d_pixel = camera_model.project(points, jacobian=True)
    jac = d_pixel[1:].reshape(2, -1, 2, 3)
    view = centre_m - np.asarray(camera_model.c, float)
    return pixels[0], pixels[1:].reshape(2, -1, 2), jac @ (view / np.sqrt(view @ view))


def test_compiled_template_matches_its_definition():
    for seed in range(3):
        _, _, predicted, _ = rendered_scene("clean", seed)
        template = compiled_ring_template(HAZCAM_LEFT, predicted, CONFIG.fiducial, 96)
        centre, edge_px, per_range = _ring_template_by_definition(HAZCAM_LEFT, predicted, 96)
        np.testing.assert_allclose(template.center_px, centre, rtol=0, atol=1e-10)
        np.testing.assert_allclose(template.edge_px, edge_px, rtol=0, atol=1e-10)
        np.testing.assert_allclose(template.edge_per_range_px, per_range, rtol=1e-10,
                                   atol=1e-10)
    points, radial, tangent = ring_points_m(np.eye(4), np.array([1.0, 2.0]), _unit_circle(8)[1])
    np.testing.assert_allclose(points[9:], 2.0 * radial, atol=1e-15)
    np.testing.assert_allclose(np.einsum("ki,ki->k", radial, tangent), 0.0, atol=1e-15)
    edge_px, *_ = projected_ring(np.arange(34.0).reshape(17, 2), np.ones((17, 2, 3)), tangent,
                                 radial, np.ones(3))
    np.testing.assert_array_equal(edge_px, np.arange(2.0, 34.0).reshape(2, 8, 2))


def test_the_detection_window_samples_as_the_frame():
    """Every stage reads the detection's float64 window: sampling it is sampling the frame,
    so a detection on a frame padded on every side (the window then further from the
    frame's border) finds the same centre, score and contrast."""
    frame, _, predicted, _ = rendered_scene("noise", 4)
    found = detect_ring(frame, HAZCAM_LEFT, predicted, CONFIG)
    template = compiled_ring_template(HAZCAM_LEFT, predicted, CONFIG.fiducial, 96)
    window, origin = _detection_window(frame, template, 64.0, 0.75)
    x0, y0 = origin.astype(int)
    np.testing.assert_array_equal(window, frame[y0:y0 + window.shape[0],
                                                x0:x0 + window.shape[1]])
    contrast = ring_contrast(frame, template, FiducialConfig())
    in_window = ring_contrast(window, template.shifted(-origin), FiducialConfig())
    assert in_window.contrast == pytest.approx(contrast.contrast, rel=1e-12)
    assert found.found and median(np.abs(found.center_px - template.center_px)) < 40


@pytest.mark.parametrize("shape", [(97, 103), (20, 17), (5, 6)])
def test_compiled_smoothing_and_pyramid_match_opencv(shape):
    """The crop's Gaussian and the pyramid's reduction are OpenCV's filters (taps, borders,
    sizes) in float64: ``cv2.GaussianBlur`` and ``cv2.pyrDown`` of a float64 image."""
    import cv2

    from epec_ground.fiducial.kernels import gaussian_blur, pyr_down

    image = np.random.default_rng(shape[0]).uniform(0.0, 4095.0, shape)
    for sigma in (0.7, 1.3):
        np.testing.assert_allclose(gaussian_blur(image, search._gaussian_taps(sigma)),
                                   cv2.GaussianBlur(image, (0, 0), sigma), rtol=0, atol=1e-9)
    np.testing.assert_allclose(pyr_down(image), cv2.pyrDown(image), rtol=0, atol=1e-9)


def test_compiled_reprojection_move_and_disagreement_match_their_definitions():
    """``detect._move_to_pixel`` is the pseudo-inverse of the centre's Jacobian (the
    smallest move putting the centre's image on the pixel, to first order);
    ``detect._with_disagreement`` adds ``(1 - k/m²) d dᵀ`` beyond ``m² = dᵀ C⁻¹ d > k``."""
    from epec_ground.fiducial import detect

    rng = np.random.default_rng(5)
    for _ in range(20):
        jacobian = rng.normal(size=(2, 3)) * 900.0
        centre = rng.uniform(100, 900, 2)
        pixel = centre + rng.normal(size=2) * 5.0
        move = detect._move_to_pixel(jacobian, centre, pixel[0], pixel[1])
        np.testing.assert_allclose(move, np.linalg.pinv(jacobian) @ (pixel - centre),
                                   rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(centre + jacobian @ move, pixel, rtol=0, atol=1e-9)
        root = rng.normal(size=(2, 2)) * 0.01
        cov = root @ root.T + 1e-6 * np.eye(2)
        moved = rng.normal(size=2) * 0.02
        m2 = moved @ np.linalg.solve(cov, moved)
        expected = cov + max(1.0 - detect.DISAGREEMENT_CHI2 / m2, 0.0) * np.outer(moved, moved)
        np.testing.assert_allclose(detect._with_disagreement(cov, moved[0], moved[1]),
                                   expected, rtol=1e-9, atol=0)
    singular = np.zeros((2, 2))
    np.testing.assert_array_equal(detect._with_disagreement(singular, 0.1, 0.1), singular)
