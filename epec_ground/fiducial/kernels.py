"""Compiled inner loops of the ring detector (numba): sampling and eq. 3 over shift grids.

Why compiled. A detection touches a few tens of thousands of image samples (the coarse
search's shifts times the template's points, then a few hundred per edge-fit round): a few
microseconds of arithmetic. Written as numpy array expressions it cost about 2,000 numpy
calls per detection, each with microseconds of overhead, which is what made the detector
10x slower than ``cv2.matchTemplate`` on the same window. The loops below do the same
arithmetic in one call each (``benchmarks/bench_detector.py``, "time per eye").

Every function here is the one implementation of its formula: ``score``, ``edges`` and
``metrics`` call them (``score.bilinear`` is ``bilinear``).

Sampling is exact bilinear interpolation with pixel centres at integer coordinates and the
points clamped into the image (``bilinear``), the convention of the whole detector.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Compiled functions are cached on disk beside this file (numba's ``cache``): the first
#: run of a fresh install compiles them (seconds), every later process loads them.
_JIT = dict(cache=True, nogil=True, error_model="numpy")


@njit(**_JIT)
def _sample(image, x, y):
    """Exact bilinear sample of ``image[line, sample]`` at (x, y), clamped into the image."""
    height, width = image.shape
    x = min(max(x, 0.0), width - 1.000001)
    y = min(max(y, 0.0), height - 1.000001)
    x0 = int(math.floor(x))
    y0 = int(math.floor(y))
    fx = x - x0
    fy = y - y0
    top = image[y0, x0] * (1.0 - fx) + image[y0, x0 + 1] * fx
    bottom = image[y0 + 1, x0] * (1.0 - fx) + image[y0 + 1, x0 + 1] * fx
    return top * (1.0 - fy) + bottom * fy


@njit(**_JIT)
def bilinear_flat(image, x, y):
    """``_sample`` at every (x[i], y[i]) of two 1-D arrays: (N,)."""
    out = np.empty(x.size)
    for i in range(x.size):
        out[i] = _sample(image, x[i], y[i])
    return out


def bilinear(image: np.ndarray, x, y) -> np.ndarray:
    """Exact bilinear interpolation of ``image[line, sample]`` at float ``(x, y)`` (any
    matching shapes; the result has their shape). Pixel centres are at integer
    coordinates; points are clamped to the image."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    x, y = np.broadcast_arrays(x, y)
    # any numeric dtype as it is (a copy of a whole frame would cost more than the samples)
    return bilinear_flat(np.asarray(image), x.ravel(), y.ravel()).reshape(x.shape)


@njit(**_JIT)
def score_grid(image, outer, inner, shifts_x, shifts_y, points_per_circle, sectors,
               noise_floor_dn, normalized):
    """Eq. 3 at every shift of a grid: (len(shifts_y), len(shifts_x)).

    ``outer``/``inner`` (2K, 2): the sampling points either side of the edge points, inner
    circle then outer, each in angle order (``score.edge_sample_points``). With
    ``normalized`` the score is ``score.normalized_scores`` (the coherent, sector-normalized
    eq. 3 with the noise floor ``noise_floor_dn``; sector ``s`` holds the points
    ``s * K/sectors ... (s+1) * K/sectors - 1`` of both circles and both sides), else the
    plain sum of squared steps."""
    count = outer.shape[0]
    per_sector = points_per_circle // sectors
    samples_per_sector = 4.0 * per_sector
    floor_term = 2.0 * count * max(noise_floor_dn, 1e-6) ** 2
    out = np.empty((shifts_y.size, shifts_x.size))
    sector_sums = np.zeros(sectors)
    for row in range(shifts_y.size):
        dy = shifts_y[row]
        for col in range(shifts_x.size):
            dx = shifts_x[col]
            if not normalized:
                total = 0.0
                for j in range(count):
                    step = _sample(image, outer[j, 0] + dx, outer[j, 1] + dy) - \
                        _sample(image, inner[j, 0] + dx, inner[j, 1] + dy)
                    total += step * step
                out[row, col] = total
                continue
            sector_sums[:] = 0.0
            squares = 0.0
            circle_a = 0.0
            circle_b = 0.0
            for j in range(count):
                a = _sample(image, outer[j, 0] + dx, outer[j, 1] + dy)
                b = _sample(image, inner[j, 0] + dx, inner[j, 1] + dy)
                if j < points_per_circle:
                    circle_a += a - b
                else:
                    circle_b += a - b
                sector_sums[(j % points_per_circle) // per_sector] += a + b
                squares += a * a + b * b
            between = 0.0
            for s in range(sectors):
                between += sector_sums[s] * sector_sums[s]
            spread = squares - between / samples_per_sector
            out[row, col] = (circle_a * circle_a + circle_b * circle_b) / points_per_circle \
                / (spread + floor_term)
    return out


@njit(**_JIT)
def normal_profiles(image, edge_px, normal, positions):
    """Samples at ``edge + t * normal`` for every edge point (N, 2) and every offset ``t``
    of ``positions`` (P,): (N, P)."""
    out = np.empty((edge_px.shape[0], positions.size))
    for i in range(edge_px.shape[0]):
        for j in range(positions.size):
            out[i, j] = _sample(image, edge_px[i, 0] + positions[j] * normal[i, 0],
                                edge_px[i, 1] + positions[j] * normal[i, 1])
    return out
