"""The compiled rejection metrics against their numpy definitions (issue 14: the detector's
inner loops were compiled for speed; these are the array expressions they replaced)."""

from __future__ import annotations

import numpy as np
import pytest

from epec_ground.config import FiducialConfig
from epec_ground.fiducial.kernels import bilinear, sector_gain_grid
from epec_ground.fiducial.metrics import CONTRAST_SECTORS, normalized_score, ring_contrast
from epec_ground.fiducial.score import edge_sample_points, sector_count, sector_major
from epec_ground.fiducial.template import RingTemplate


def _score_by_definition(image, template, edge_offset_px, noise_floor_dn) -> float:
    outer, inner = edge_sample_points(template.edge_px, template.inward, edge_offset_px)
    count = template.edge_px.shape[1]
    points = np.concatenate([sector_major(outer, count), sector_major(inner, count)])
    sectors = sector_count(count)
    values = bilinear(image, points[:, 0], points[:, 1]).reshape(2, 2, -1, sectors)
    deviation = values - values.mean(axis=(0, 1, 2))
    gain2 = (deviation * deviation).sum(axis=(0, 1, 2)) / values[..., 0].size + \
        max(noise_floor_dn, 1e-6) ** 2
    coherent = ((values[0] - values[1]) / np.sqrt(gain2)).sum(axis=(1, 2))
    return float((coherent * coherent).sum() / count / (4 * count))


def _contrast_by_definition(image, template, fiducial):
    r_in, r_out, r_face = fiducial.inner_radius_m, fiducial.outer_radius_m, fiducial.face_radius_m
    fractions = np.array([0.3, 0.5, 0.7])[:, None, None]
    centre, inner, outer = template.center_px, template.edge_px[0], template.edge_px[1]
    beyond = (r_face - r_out) / (r_out - r_in) * (0.15 + 0.1 * np.arange(3))[:, None, None]
    pixels = np.stack([centre + fractions * (inner - centre), inner + fractions * (outer - inner),
                       outer + beyond * (outer - inner)])
    values = bilinear(image, pixels[..., 0], pixels[..., 1])
    medians = np.median(values.reshape(3, -1), axis=1)
    count = values.shape[2]
    sectors = max(d for d in range(1, CONTRAST_SECTORS + 1) if count % d == 0)
    grouped = values.reshape(3, 3, sectors, count // sectors).transpose(0, 2, 1, 3) \
        .reshape(3, sectors, -1)
    window_s, ring_s, face_s = np.median(grouped, axis=2)
    spread = grouped.transpose(1, 0, 2).reshape(sectors, -1).std(axis=1)
    to_face, to_window = ring_s - face_s, ring_s - window_s
    to_face = to_face * (1.0 if np.median(to_face) >= 0 else -1.0)
    to_window = to_window * (1.0 if np.median(to_window) >= 0 else -1.0)
    step = np.minimum(to_face, to_window)
    ratio = np.where(spread > 0, step / np.where(spread > 0, spread, 1.0), 0.0)
    return (*medians, float(np.median(ratio)), float(np.median(step)))


def _ring(rng, points_per_circle: int) -> tuple[np.ndarray, RingTemplate]:
    """A ring half in shadow on a noisy image, and a slightly misplaced, tilted template."""
    theta = np.arange(points_per_circle) * (2 * np.pi / points_per_circle)
    unit = np.stack([np.cos(theta), 0.8 * np.sin(theta)], axis=1)
    centre = np.array([40.3, 37.8])
    yy, xx = np.mgrid[0:80, 0:80]
    r = np.hypot((xx - centre[0]), (yy - centre[1]) / 0.8)
    image = np.where((r > 8) & (r < 13), 900.0, 300.0) * np.where(xx > centre[0], 0.15, 1.0)
    image = image + rng.normal(0, 4.0, image.shape)
    edge = centre + np.array([8.0, 13.0])[:, None, None] * unit[None] + rng.normal(0, 0.2, 2)
    inward = -unit / np.linalg.norm(unit, axis=1, keepdims=True)
    zeros = np.zeros((2, points_per_circle, 2))
    template = RingTemplate(center_px=centre, edge_px=edge, inward=np.stack([inward, inward]),
                            theta_rad=theta, radii_m=np.array([0.0125, 0.02]), range_m=0.7,
                            aspect_ratio=0.8, rover_T_tool=np.eye(4), edge_per_range_px=zeros,
                            center_jacobian=np.zeros((2, 3)), view_direction=np.zeros(3),
                            edge_jacobian=np.zeros((2, points_per_circle, 2, 3)))
    return image, template


@pytest.mark.parametrize("points_per_circle", [16, 48, 96])
def test_compiled_metrics_match_their_definitions(points_per_circle):
    rng = np.random.default_rng(points_per_circle)
    fiducial = FiducialConfig()
    for _ in range(5):
        image, template = _ring(rng, points_per_circle)
        for floor in (0.5, 3.0):
            assert normalized_score(image, template, 0.75, floor) == pytest.approx(
                _score_by_definition(image, template, 0.75, floor), rel=1e-12)
        got = ring_contrast(image.astype(np.uint16), template, fiducial)
        expected = _contrast_by_definition(image.astype(np.uint16), template, fiducial)
        assert [got.window_dn, got.ring_dn, got.face_dn, got.contrast, got.contrast_dn] == \
            pytest.approx(list(expected), rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("points_per_circle", [16, 96])
def test_the_coarse_search_grid_is_the_per_sector_score_at_every_shift(points_per_circle):
    """``kernels.sector_gain_grid`` (the coarse search's score, ``search._full_search``)
    is ``normalized_score``'s definition at every whole shift of the grid, inside the image
    and where samples are clamped at its border."""
    rng = np.random.default_rng(7 + points_per_circle)
    image, template = _ring(rng, points_per_circle)
    outer, inner = edge_sample_points(template.edge_px, template.inward, 0.75)
    shifts_x, shifts_y = np.arange(-4.0, 5.0), np.arange(-30.0, -21.0)  # reaching the top edge
    for floor in (0.5, 3.0):
        grid = sector_gain_grid(image, outer, inner, shifts_x, shifts_y, points_per_circle,
                                sector_count(points_per_circle), floor)
        for row, dy in enumerate(shifts_y):
            for col, dx in enumerate(shifts_x):
                moved = RingTemplate(**{**template.__dict__,
                                        "edge_px": template.edge_px + [dx, dy]})
                assert grid[row, col] == pytest.approx(
                    _score_by_definition(image, moved, 0.75, floor), rel=1e-9, abs=1e-12)
