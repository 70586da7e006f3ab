"""The normalized eq. 3 score against its definition written out per circle and sector."""

from __future__ import annotations

import numpy as np
import pytest

from epec_ground.fiducial.score import normalized_scores, sector_count


def _by_definition(values: np.ndarray, points_per_circle: int, floor_dn: float) -> np.ndarray:
    """``normalized_scores``' docstring, one shift, circle and sector at a time."""
    sectors = sector_count(points_per_circle)
    per_sector = points_per_circle // sectors
    out = []
    for row in values:
        side = row.reshape(2, 2, per_sector, sectors)       # (side, circle, point, sector)
        steps = side[0] - side[1]
        numerator = sum(steps[c].sum() ** 2 for c in range(2)) / points_per_circle
        spread = sum(((side[..., s] - side[..., s].mean()) ** 2).sum() for s in range(sectors))
        out.append(numerator / (spread + row.size * floor_dn**2))
    return np.array(out)


@pytest.mark.parametrize("points_per_circle", [16, 96])
def test_normalized_scores_match_the_per_sector_definition(points_per_circle):
    rng = np.random.default_rng(points_per_circle)
    values = rng.normal(100.0, 5.0, (7, 4 * points_per_circle))
    values[:3, :2 * points_per_circle] += 20.0               # a ring-like step on three rows
    got = normalized_scores(values, points_per_circle, 1.3)
    np.testing.assert_allclose(got, _by_definition(values, points_per_circle, 1.3), rtol=1e-10)
    assert got[:3].min() > 3 * got[3:].max()


def test_a_clean_two_level_step_scores_two_without_floor():
    values = np.concatenate([np.full(2 * 16, 200.0), np.full(2 * 16, 100.0)])[None]
    assert normalized_scores(values, 16, 1e-9)[0] == pytest.approx(2.0, rel=1e-9)


@pytest.mark.parametrize("shifts_x, shifts_y", [
    (np.arange(-3.0, 4.0), np.arange(-2.0, 3.0)),            # whole pixels: the fast path
    (np.array([-0.5, 0.25, 0.75]), np.array([-0.3, 0.6])),   # fractional: sampled afresh
    (np.arange(-3.0, 4.0) + 0.37, np.arange(-2.0, 3.0) - 0.81),
])
def test_score_grid_matches_the_numpy_definition(shifts_x, shifts_y):
    """The compiled grid (both of its sampling paths) against normalized_scores of exact
    bilinear samples, and the plain eq. 3 against the sum of squared steps."""
    from epec_ground.fiducial.kernels import bilinear
    from epec_ground.fiducial.score import ring_scores_grid, sector_major

    rng = np.random.default_rng(3)
    image = rng.normal(100.0, 10.0, (60, 70))
    theta = np.arange(16) * (2 * np.pi / 16)
    ring = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    edge = np.concatenate([30 + 6 * ring, 30 + 9 * ring]) + np.array([5.3, 0.7])
    outer, inner = edge - 0.75 * np.tile(ring, (2, 1)), edge + 0.75 * np.tile(ring, (2, 1))
    got = ring_scores_grid(image, outer, inner, shifts_x, shifts_y, 1.7)
    raw = ring_scores_grid(image, outer, inner, shifts_x, shifts_y, None)
    points = np.concatenate([sector_major(outer, 16), sector_major(inner, 16)])
    for row, dy in enumerate(shifts_y):
        for col, dx in enumerate(shifts_x):
            values = bilinear(image, points[:, 0] + dx, points[:, 1] + dy)[None]
            assert got[row, col] == pytest.approx(normalized_scores(values, 16, 1.7)[0],
                                                  rel=1e-10)
            steps = bilinear(image, outer[:, 0] + dx, outer[:, 1] + dy) - \
                bilinear(image, inner[:, 0] + dx, inner[:, 1] + dy)
            assert raw[row, col] == pytest.approx(float(steps @ steps), rel=1e-10)
