"""The edge correlation score of paper eq. 3, vectorized over all shifts at once.

For template edge points ``p`` with unit directions ``u`` across the edge (towards the ring
centre) and a shift ``Δp``::

    S(Δp) = Σ_p [ I(p + Δp − δ·u) − I(p + Δp + δ·u) ]²

with ``δ = edge_offset_px`` and bilinear sampling. The square makes it polarity-free: the
ring may be brighter or darker than the face and the window, and an inverted image scores
exactly the same.
"""

from __future__ import annotations

import cv2
import numpy as np


def edge_sample_points(edge_px: np.ndarray, inward: np.ndarray,
                       edge_offset_px: float) -> tuple[np.ndarray, np.ndarray]:
    """The two sampling points either side of every edge point: (N, 2) each.

    ``edge_px`` and ``inward`` are (..., 2) arrays (e.g. (2, K, 2)); the first result is
    on the outer side (``p − δu``), the second on the inner side (``p + δu``)."""
    points = np.asarray(edge_px, dtype=float).reshape(-1, 2)
    step = edge_offset_px * np.asarray(inward, dtype=float).reshape(-1, 2)
    return points - step, points + step


def bilinear(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Exact bilinear interpolation of ``image[line, sample]`` at float ``(x, y)``.

    Pixel centres are at integer coordinates; points are clamped to the image."""
    height, width = image.shape
    x = np.clip(x, 0.0, width - 1.000001)
    y = np.clip(y, 0.0, height - 1.000001)
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = x - x0
    fy = y - y0
    index = y0.astype(np.intp) * width + x0.astype(np.intp)
    flat = image.ravel()
    top = flat[index] * (1.0 - fx) + flat[index + 1] * fx
    bottom = flat[index + width] * (1.0 - fx) + flat[index + width + 1] * fx
    return top * (1.0 - fy) + bottom * fy


def edge_steps(image: np.ndarray, outer_px: np.ndarray, inner_px: np.ndarray,
               shifts_px: np.ndarray) -> np.ndarray:
    """Intensity steps across every edge point at every shift: (S, N), exact bilinear."""
    shifts = np.asarray(shifts_px, dtype=float).reshape(-1, 1, 2)
    a = outer_px[None] + shifts
    b = inner_px[None] + shifts
    return bilinear(image, a[..., 0], a[..., 1]) - bilinear(image, b[..., 0], b[..., 1])


def ring_scores(image: np.ndarray, outer_px: np.ndarray, inner_px: np.ndarray,
                shifts_px: np.ndarray) -> np.ndarray:
    """Eq. 3 at every shift (S, 2): the sum of squared edge steps, (S,). Exact bilinear."""
    steps = edge_steps(image, outer_px, inner_px, shifts_px)
    return np.einsum("sn,sn->s", steps, steps)


def ring_scores_grid(image32: np.ndarray, outer_px: np.ndarray, inner_px: np.ndarray,
                     shifts_x: np.ndarray, shifts_y: np.ndarray) -> np.ndarray:
    """Eq. 3 over a whole grid of shifts, sampled by ``cv2.remap`` (fast; 1/32 px weights).

    Used for the pixel-step stages of the search, where 1/32-px weight quantization is
    irrelevant. ``image32`` float32; returns (len(shifts_y), len(shifts_x))."""
    sy, sx = np.meshgrid(np.asarray(shifts_y, np.float32), np.asarray(shifts_x, np.float32),
                         indexing="ij")
    points = np.concatenate([outer_px, inner_px]).astype(np.float32)       # (2N, 2)
    map_x = sx.reshape(-1, 1) + points[None, :, 0]
    map_y = sy.reshape(-1, 1) + points[None, :, 1]
    values = cv2.remap(image32, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    half = len(outer_px)
    steps = values[:, :half] - values[:, half:]
    return np.einsum("sn,sn->s", steps, steps).reshape(sy.shape)
