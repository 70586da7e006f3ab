"""The edge correlation score of paper eq. 3 over a grid of shifts (``kernels.score_grid``).

For template edge points ``p`` with unit directions ``u`` across the edge (towards the ring
centre) and a shift ``Δp``::

    S(Δp) = Σ_p [ I(p + Δp − δ·u) − I(p + Δp + δ·u) ]²

with ``δ = edge_offset_px`` and bilinear sampling. The square makes it polarity-free: the
ring may be brighter or darker than the face and the window, and an inverted image scores
exactly the same.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from epec_ground.fiducial.kernels import float_window, noise_sigma_dn, score_grid


def edge_sample_points(edge_px: np.ndarray, inward: np.ndarray,
                       edge_offset_px: float) -> tuple[np.ndarray, np.ndarray]:
    """The two sampling points either side of every edge point: (N, 2) each.

    ``edge_px`` and ``inward`` are (..., 2) arrays (e.g. (2, K, 2)); the first result is
    on the outer side (``p − δu``), the second on the inner side (``p + δu``)."""
    points = np.asarray(edge_px, dtype=float).reshape(-1, 2)
    step = edge_offset_px * np.asarray(inward, dtype=float).reshape(-1, 2)
    return points - step, points + step


@lru_cache(maxsize=64)
def sector_count(points_per_circle: int, most: int = 8) -> int:
    """Number of angular sectors used by ``normalized_scores`` (a divisor of K, <= most)."""
    return max(d for d in range(1, most + 1) if points_per_circle % d == 0)


def sector_major(points_px: np.ndarray, points_per_circle: int) -> np.ndarray:
    """Reorder (2K, 2) edge samples (inner circle then outer, in angle order) so that the
    sector index varies fastest within each circle, the layout ``normalized_scores`` reads."""
    sectors = sector_count(points_per_circle)
    per_sector = points_per_circle // sectors
    grouped = points_px.reshape(2, sectors, per_sector, 2)
    return grouped.transpose(0, 2, 1, 3).reshape(-1, 2)


def normalized_scores(values: np.ndarray, points_per_circle: int,
                      noise_floor_dn: float) -> np.ndarray:
    """Eq. 3 made coherent and normalized by the local spread of the samples, per shift.

    ``values`` (S, 4K): the samples of ``edge_sample_points`` at S shifts, outer side then
    inner side, each inner circle then outer circle, each circle's K points in
    ``sector_major`` order (so that every reduction below runs over contiguous blocks).
    With the steps
    ``d = I(p - δu) - I(p + δu)``::

        Σ_circles (Σ_p d)² / K  /  Σ_sectors (Σ_sector (I - mean_sector)² + n σ_f²)

    The numerator is eq. 3 when every step of a circle has the same size and sign (the
    ring is brighter, or darker, than the face all the way round); steps of alternating
    sign, as a straight unrelated edge (bezel, shadow line, rock) gives where it crosses a
    circle, cancel. It is still polarity-free: an inverted image flips every sign. The
    denominator is the samples' spread in angular sectors (insensitive to illumination
    that differs around the ring: a shadow line, a glare lobe) plus a noise floor that
    keeps flat, noise-only places from scoring like a step. 2 for a clean two-level step
    on every edge point, near 0 for noise or texture; gain- and offset-invariant."""
    values = np.asarray(values, dtype=np.float64)       # float32 samples: exact sums anyway
    sums = values @ _reduction_matrix(points_per_circle)                  # (S, 2 + sectors)
    numerator = (sums[:, :2] * sums[:, :2]).sum(axis=1) / points_per_circle
    sectors = sums.shape[1] - 2
    spread = np.einsum("sn,sn->s", values, values) - \
        (sums[:, 2:] * sums[:, 2:]).sum(axis=1) / (values.shape[1] // sectors)
    return numerator / (spread + values.shape[1] * max(noise_floor_dn, 1e-6) ** 2)


@lru_cache(maxsize=16)
def _reduction_matrix(points_per_circle: int) -> np.ndarray:
    """(4K, 2 + sectors): the columns of ``normalized_scores``' one matrix product, each
    circle's summed step (outer side minus inner side) and each sector's sum of samples,
    for the column order (side, circle, point in sector, sector)."""
    sectors = sector_count(points_per_circle)
    side, circle, _, sector = np.unravel_index(
        np.arange(4 * points_per_circle), (2, 2, points_per_circle // sectors, sectors))
    matrix = np.zeros((4 * points_per_circle, 2 + sectors), dtype=np.float64)
    rows = np.arange(4 * points_per_circle)
    matrix[rows, circle] = np.where(side == 0, 1.0, -1.0)
    matrix[rows, 2 + sector] = 1.0
    matrix.flags.writeable = False
    return matrix


def ring_scores_grid(image: np.ndarray, outer_px: np.ndarray, inner_px: np.ndarray,
                     shifts_x: np.ndarray, shifts_y: np.ndarray,
                     noise_floor_dn: float | None = 1.0) -> np.ndarray:
    """Eq. 3 over a whole grid of shifts (exact bilinear, ``kernels.score_grid``).

    Unless ``noise_floor_dn`` is None the score is ``normalized_scores``: the pixel-level
    maximum is then where *all* edge points see a consistent step, not where a few points
    straddle one very strong unrelated edge (bezel, shadow line, terrain), which dominates
    the raw sum of eq. 3 when the ring's contrast is low or its illumination uneven.
    ``outer_px``/``inner_px`` (2K, 2) from ``edge_sample_points``, inner circle then outer,
    each in angle order; returns (len(shifts_y), len(shifts_x))."""
    points_per_circle = len(outer_px) // 2
    shifts_x = np.asarray(shifts_x, dtype=np.float64)
    shifts_y = np.asarray(shifts_y, dtype=np.float64)
    both = np.concatenate([outer_px, inner_px])
    window, origin = float_window(image, both[:, 0] + [[shifts_x.min()], [shifts_x.max()]],
                                  both[:, 1] + [[shifts_y.min()], [shifts_y.max()]])
    shift = np.asarray(origin, dtype=np.float64)
    return score_grid(window, np.ascontiguousarray(outer_px - shift, dtype=np.float64),
                      np.ascontiguousarray(inner_px - shift, dtype=np.float64),
                      shifts_x, shifts_y, points_per_circle,
                      sector_count(points_per_circle),
                      1.0 if noise_floor_dn is None else float(noise_floor_dn),
                      noise_floor_dn is not None)


__all__ = ["edge_sample_points", "noise_sigma_dn", "normalized_scores", "ring_scores_grid",
           "sector_count", "sector_major"]
