"""Coarse-to-fine search of the template shift that maximizes eq. 3 (paper §3.2).

1. The image is cropped to the template's bounding box grown by half the window ``w``
   (only that region is ever converted or filtered) and a Gaussian pyramid is built on it.
2. At the coarsest level every integer shift in ``[-w/2, w/2]`` (scaled to that level) is
   scored at once with the illumination model of the rejection metric, a gain per angular
   sector (``kernels.sector_gain_grid``, ``metrics.normalized_score``); its best few local
   maxima are followed down the pyramid, each finer level re-searching ±2 pixels around
   twice the previous position (``score.normalized_scores``), and the best at full
   resolution by the same per-sector score wins (``_full_search``).
3. At full resolution the peak of eq. 3 is refined continuously: a 2-D quadratic is fitted
   to the score on a stencil around the current estimate, the estimate moves to its
   vertex (5x5 at 0.5 px, then 3x3 at ``subpixel_step_px``, repeated until the move is
   below 0.01 px). The answer is the vertex, a continuous estimate, not a lattice point.
   Every stage samples with exact bilinear interpolation (``kernels.score_grid``,
   compiled). A stencil spacing of 0.25-0.3 px measured better than 0.1 px: the
   bilinear score has slope kinks wherever a sample crosses a pixel boundary, and the
   wider stencil averages over them.

A full search (steps 1-3) is one compiled call, ``_full_search``; a refinement from a
given start (``search_offset``'s ``start_px``) is ``refine_offset``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import cv2
import numpy as np
from numba import njit

from epec_ground.base.errors import DetectionError
from epec_ground.fiducial.kernels import (
    bilinear_flat,
    gaussian_blur,
    grid_maxima,
    noise_sigma_dn,
    pyr_down,
    score_grid,
    sector_divisor,
    sector_gain_grid,
    sector_gain_score,
)
from epec_ground.fiducial.template import RingTemplate

#: Noise floor of the normalized pixel-level score, in robust noise sigmas.
NOISE_FLOOR_SIGMAS = 1.5
#: Coarse-level maxima followed to full resolution: those within this fraction of the best
#: (at most ``search_offset``'s ``coarse_candidates``).
CANDIDATE_FRACTION = 0.6

_STENCIL = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
_SY, _SX = np.meshgrid(_STENCIL, _STENCIL, indexing="ij")
_DESIGN = np.stack([np.ones(25), _SX.ravel(), _SY.ravel(), _SX.ravel() ** 2,
                    _SX.ravel() * _SY.ravel(), _SY.ravel() ** 2], axis=1)
_FIT = np.linalg.pinv(_DESIGN)                 # (6, 25): quadratic coefficients from scores
_STENCIL3 = np.array([-1.0, 0.0, 1.0])
_SY3, _SX3 = np.meshgrid(_STENCIL3, _STENCIL3, indexing="ij")
#: Most 3x3 stencils of the sub-pixel polish (``refine_offset``).
POLISH_ROUNDS = 4
#: ``search_offset``'s stages after the pixel-level search: one 5x5 stencil at 0.5 px.
_HALF_PX_STAGE = np.array([0.5])
_HALF_PX_STAGE.flags.writeable = False
#: No pre-smoothing.
_NO_TAPS = np.zeros(0)
_NO_TAPS.flags.writeable = False
_FIT3 = np.linalg.pinv(np.stack([np.ones(9), _SX3.ravel(), _SY3.ravel(), _SX3.ravel() ** 2,
                                 _SX3.ravel() * _SY3.ravel(), _SY3.ravel() ** 2], axis=1))


@dataclass(frozen=True)
class SearchResult:
    """Best template shift and the shape of the score peak.

    offset_px : (2,) shift of the template (x, y) that maximizes eq. 3.
    score : eq. 3 at that shift (sum over edge points of squared steps, DN²).
    hessian : (2, 2) second derivatives of the score at the peak (DN² / px²).
    at_window_edge : the pixel-level maximum lay on the border of the search window.
    roi : the crop searched, reusable by later refinements of the same detection.
    """

    offset_px: np.ndarray
    score: float
    hessian: np.ndarray
    at_window_edge: bool
    roi: Roi


@dataclass(frozen=True)
class Roi:
    """The (pre-smoothed) crop of the image that a search reads.

    image : float64 crop at full resolution; origin_px : its top-left pixel (x, y)."""

    image: np.ndarray
    origin_px: np.ndarray


def _crop(image: np.ndarray, outer: np.ndarray, inner: np.ndarray, reach_px: float,
          presmooth_sigma_px: float = 0.0) -> Roi:
    """The crop that a search reads (samples within ``reach_px``, plus 2 px), smoothed by a
    Gaussian of ``presmooth_sigma_px`` when positive (``kernels.gaussian_blur``: OpenCV's
    taps and border in float64, compiled: OpenCV's own call woke its thread pool for a
    10,000-pixel crop, which on a loaded machine cost milliseconds of wall time), as
    float64."""
    x0, y0, x1, y1 = crop_box(outer, inner, float(reach_px), 2.0, *image.shape)
    if x1 - x0 < 4 or y1 - y0 < 4:
        raise DetectionError("the search window around the predicted ring is outside the image")
    crop = np.ascontiguousarray(image[y0:y1 + 1, x0:x1 + 1], dtype=np.float64)
    if presmooth_sigma_px > 0:
        crop = gaussian_blur(crop, _gaussian_taps(float(presmooth_sigma_px)))
    return Roi(crop, np.array([x0, y0], dtype=float))


@lru_cache(maxsize=8)
def _gaussian_taps(sigma_px: float) -> np.ndarray:
    """``cv2.GaussianBlur``'s taps for ``sigma_px`` on a floating-point image (its size
    ``round(8 sigma + 1) | 1``), read-only."""
    taps = cv2.getGaussianKernel(int(round(sigma_px * 8 + 1)) | 1, sigma_px, cv2.CV_64F).ravel()
    taps.flags.writeable = False
    return taps


@njit(cache=True, nogil=True, error_model="numpy")
def _quadratic_vertex(scores, fit):
    """The quadratic ``c0 + cx x + cy y + cxx x² + cxy xy + cyy y²`` fitted (``fit``, the
    design's pseudo-inverse) to the scores of a square stencil (3x3 or 5x5, stencil units),
    and its vertex: where the quadratic is negative definite its maximum, else the best
    sample; clamped into the stencil. Returns the vertex (x, y), the Hessian's
    ``2 cxx, cxy, 2 cyy`` and the quadratic's value at the vertex."""
    side = scores.shape[0]
    reach = (side - 1) // 2
    c = np.zeros(6)
    for k in range(6):
        total = 0.0
        for row in range(side):
            for col in range(side):
                total += fit[k, row * side + col] * scores[row, col]
        c[k] = total
    c0, cx, cy, cxx, cxy, cyy = c[0], c[1], c[2], c[3], c[4], c[5]
    determinant = 4 * cxx * cyy - cxy * cxy
    if cxx < 0 and determinant > 0:                     # negative definite: a true maximum
        vx = (cxy * cy - 2 * cyy * cx) / determinant
        vy = (cxy * cx - 2 * cxx * cy) / determinant
    else:
        best = 0
        for k in range(1, side * side):
            if scores[k // side, k % side] > scores[best // side, best % side]:
                best = k
        vx, vy = float(best % side - reach), float(best // side - reach)
    vx, vy = min(max(vx, -reach), reach), min(max(vy, -reach), reach)
    peak = c0 + cx * vx + cy * vy + cxx * vx * vx + cxy * vx * vy + cyy * vy * vy
    return vx, vy, 2 * cxx, cxy, 2 * cyy, peak


@njit(cache=True, nogil=True, error_model="numpy")
def _refine(roi_image, outer, inner, start_x, start_y, spacings, polish_spacing, polish_rounds,
            fit5, fit3):
    """``refine_offset``'s stages in one call: a 5x5 stencil at each of ``spacings`` then up
    to ``polish_rounds`` 3x3 stencils at ``polish_spacing``, each moving to the vertex of
    its quadratic (``_quadratic_vertex``), the polish stopping once the move is below
    0.01 px. Returns the shift (x, y), the peak score and the Hessian (per px²)."""
    points_per_circle = outer.shape[0] // 2
    x, y = start_x, start_y
    hxx = hxy = hyy = 0.0
    peak = 0.0
    stages = spacings.size + polish_rounds
    xs5 = np.empty(5)
    ys5 = np.empty(5)
    xs3 = np.empty(3)
    ys3 = np.empty(3)
    for index in range(stages):
        coarse = index < spacings.size
        spacing = spacings[index] if coarse else polish_spacing
        xs, ys, fit = (xs5, ys5, fit5) if coarse else (xs3, ys3, fit3)
        centre = (xs.size - 1) / 2.0
        for k in range(xs.size):
            xs[k] = x + spacing * (k - centre)
            ys[k] = y + spacing * (k - centre)
        scores = score_grid(roi_image, outer, inner, xs, ys, points_per_circle, 1, 1.0, False)
        vx, vy, uxx, uxy, uyy, peak = _quadratic_vertex(scores, fit)
        x = x + spacing * vx
        y = y + spacing * vy
        scale = spacing * spacing
        hxx, hxy, hyy = uxx / scale, uxy / scale, uyy / scale
        if not coarse and math.hypot(vx, vy) * spacing < 0.01:
            break
    return x, y, peak, hxx, hxy, hyy


def refine_offset(
    roi_image: np.ndarray, outer: np.ndarray, inner: np.ndarray, start_px: np.ndarray,
    subpixel_step_px: float, spacings_px: tuple[float, ...] = (0.5,), polish: bool = True,
) -> tuple[np.ndarray, float, np.ndarray]:
    """Continuous sub-pixel refinement of the shift (crop coordinates), see module doc.

    Each stage samples eq. 3 on a stencil (5x5 at each of ``spacings_px``, then 3x3 at
    ``subpixel_step_px``) and moves to the vertex of the fitted quadratic. Returns the
    shift, the score there and the score's Hessian (per px²). Without ``polish`` only the
    coarse spacings are run (the caller refines again after re-projecting the template)."""
    (start_x, start_y) = np.asarray(start_px, dtype=float).tolist()
    x, y, peak, hxx, hxy, hyy = _refine(
        roi_image, np.ascontiguousarray(outer, dtype=np.float64),
        np.ascontiguousarray(inner, dtype=np.float64), start_x, start_y,
        np.asarray(spacings_px, dtype=np.float64).reshape(-1), float(subpixel_step_px),
        POLISH_ROUNDS if polish else 0, _FIT, _FIT3)
    return np.array([x, y]), peak, np.array([[hxx, hxy], [hxy, hyy]])


@njit(cache=True, nogil=True, error_model="numpy")
def _level_samples(outer_roi, inner_roi, level, height, width, points_per_circle,
                   coarse_points_per_circle, edge_offset_px):
    """Sampling points at pyramid ``level`` of a (height, width) level crop: at full
    resolution the template's own; at coarse levels one level pixel either side of the
    edge and only about ``coarse_points_per_circle`` points per circle (a divisor of K).
    Returns the points (outer, inner), the points per circle and the whole shifts that keep
    them all inside the crop (lo, hi: (x, y) each, level px)."""
    stride = 1
    if level > 0:
        stride = max(points_per_circle // max(coarse_points_per_circle, 1), 1)
        while points_per_circle % stride:
            stride -= 1
    outer, inner, x_min, y_min, x_max, y_max = _level_points(
        outer_roi, inner_roi, points_per_circle, stride, 2.0**level, edge_offset_px, level > 0)
    lo = np.array([math.ceil(-x_min), math.ceil(-y_min)])
    hi = np.array([math.floor(width - 1 - x_max), math.floor(height - 1 - y_max)])
    return outer, inner, points_per_circle // stride, lo, hi


@njit(cache=True, nogil=True, error_model="numpy")
def _level_points(outer, inner, points_per_circle, stride, factor, edge_offset_px, coarse):
    """``_level_samples``' points (every ``stride``-th point of each circle; with ``coarse``
    the mid-point of each pair scaled by ``1/factor`` ± half its pair's step divided by
    ``edge_offset_px``) and their bounds (x_min, y_min, x_max, y_max)."""
    count = 2 * (points_per_circle // stride)
    new_outer = np.empty((count, 2))
    new_inner = np.empty((count, 2))
    n = 0
    for circle in range(2):
        for k in range(0, points_per_circle, stride):
            j = circle * points_per_circle + k
            for axis in range(2):
                a, b = outer[j, axis], inner[j, axis]
                if coarse:
                    mid = 0.5 * (a + b) / factor
                    across = 0.5 * (b - a) / edge_offset_px
                    a, b = mid - across, mid + across
                new_outer[n, axis] = a
                new_inner[n, axis] = b
            n += 1
    x_min, y_min, x_max, y_max = _pair_bounds(new_outer, new_inner)
    return new_outer, new_inner, x_min, y_min, x_max, y_max


@njit(cache=True, nogil=True, error_model="numpy")
def _pair_bounds(outer, inner):
    """x_min, y_min, x_max, y_max of two point sets (N, 2)."""
    x_min = x_max = outer[0, 0]
    y_min = y_max = outer[0, 1]
    for points in (outer, inner):
        for i in range(points.shape[0]):
            x_min, x_max = min(x_min, points[i, 0]), max(x_max, points[i, 0])
            y_min, y_max = min(y_min, points[i, 1]), max(y_max, points[i, 1])
    return x_min, y_min, x_max, y_max


@njit(cache=True, nogil=True, error_model="numpy")
def crop_box(outer, inner, reach_px, extra_px, height, width):
    """The whole-pixel box ``floor(min - reach - extra) .. ceil(max + reach + extra)`` of two
    point sets (N, 2), clipped into a (height, width) image: x0, y0, x1, y1 (inclusive)."""
    x_min, y_min, x_max, y_max = _pair_bounds(outer, inner)
    x0 = max(math.floor(x_min - reach_px - extra_px), 0)
    y0 = max(math.floor(y_min - reach_px - extra_px), 0)
    x1 = min(math.ceil(x_max + reach_px + extra_px), width - 1)
    y1 = min(math.ceil(y_max + reach_px + extra_px), height - 1)
    return x0, y0, x1, y1


@njit(cache=True, nogil=True, error_model="numpy")
def _sample_points(edge_px, inward, edge_offset_px, origin_x, origin_y):
    """``score.edge_sample_points`` (``edge_px``, ``inward`` (N, 2)) less ``origin``."""
    count = edge_px.shape[0]
    outer = np.empty((count, 2))
    inner = np.empty((count, 2))
    for i in range(count):
        for axis in range(2):
            step = edge_offset_px * inward[i, axis]
            origin = origin_x if axis == 0 else origin_y
            outer[i, axis] = (edge_px[i, axis] - step) - origin
            inner[i, axis] = (edge_px[i, axis] + step) - origin
    return outer, inner


class SearchOptions(NamedTuple):
    """How :func:`search_offset` searches (``detect.search_arguments`` reads them from a
    ``DetectorConfig``): the window (px), the edge offset of the sample points (px), the
    pyramid's levels, the sub-pixel step (px), the pre-smoothing sigma (px), the coarse
    stage's points per circle and candidates, and the score's noise floor (sigmas; None:
    ``NOISE_FLOOR_SIGMAS``)."""

    window_px: float
    edge_offset_px: float
    pyramid_levels: int
    subpixel_step_px: float
    presmooth_sigma_px: float = 0.0
    coarse_points_per_circle: int = 48
    coarse_candidates: int = 6
    noise_floor_sigmas: float | None = None


def search_offset(image: np.ndarray, template: RingTemplate, options: SearchOptions, *,
                  start_px: np.ndarray | None = None, polish: bool = True,
                  roi: Roi | None = None) -> SearchResult:
    """Find the template shift maximizing eq. 3 within ``±window_px/2`` (paper §3.2),
    searched as ``options`` say.

    With ``start_px`` given, only the sub-pixel refinement is run from there (the template
    was already re-projected at a detection); without ``polish`` the full search stops
    after the 0.5 px stage (a re-projection and refinement follow). The full search is one
    compiled call (``_full_search``); ``roi`` reuses the (already smoothed) crop of an
    earlier search of the same image for a refinement from ``start_px``. ``presmooth_sigma_px``
    smooths the crop with a Gaussian first: the ring's edges are concentric, so a symmetric
    blur moves them all alike (a range change, absorbed by the range search) and leaves the
    centre in place, while it averages the noise of many more pixels into every sample.

    Raises
    ------
    DetectionError
        When no shift of the window keeps the template inside the image.
    """
    (window_px, edge_offset_px, pyramid_levels, subpixel_step_px, presmooth_sigma_px,
     coarse_points_per_circle, coarse_candidates, noise_floor_sigmas) = options
    edges = template.edge_px.reshape(-1, 2)
    inward = template.inward.reshape(-1, 2)
    if start_px is None:
        taps = _gaussian_taps(float(presmooth_sigma_px)) if presmooth_sigma_px > 0 else _NO_TAPS
        floor_sigmas = NOISE_FLOOR_SIGMAS if noise_floor_sigmas is None else noise_floor_sigmas
        image = np.asarray(image)
        if not (image.dtype.isnative and image.dtype.kind in "uif"):
            image = image.astype(np.float64)     # what the compiled search cannot read as is
        (status, crop, origin_x, origin_y, x, y, peak, hxx, hxy, hyy, at_edge) = _full_search(
            image, np.ascontiguousarray(edges, dtype=np.float64),
            np.ascontiguousarray(inward, dtype=np.float64), template.edge_px.shape[1],
            SearchSettings(float(edge_offset_px), float(window_px), int(pyramid_levels), taps,
                           int(coarse_points_per_circle), int(coarse_candidates),
                           float(floor_sigmas), _HALF_PX_STAGE, float(subpixel_step_px),
                           POLISH_ROUNDS if polish else 0),
            _FIT, _FIT3)
        if status == OUTSIDE_IMAGE:
            raise DetectionError("the search window around the predicted ring is outside the "
                                 "image")
        if status == AT_IMAGE_BORDER:
            raise DetectionError("the predicted ring is too close to the image border to "
                                 "search")
        return SearchResult(np.array([x, y]), peak, np.array([[hxx, hxy], [hxy, hyy]]),
                            bool(at_edge), Roi(crop, np.array([origin_x, origin_y])))
    if roi is None:
        outer, inner = _sample_points(edges, inward, float(edge_offset_px), 0.0, 0.0)
        roi = _crop(image, outer, inner, 3.0 + float(np.abs(start_px).max()),
                    presmooth_sigma_px)
    (origin_x, origin_y) = roi.origin_px.tolist()
    outer_roi, inner_roi = _sample_points(edges, inward, float(edge_offset_px), origin_x,
                                          origin_y)
    offset, peak, hessian = refine_offset(roi.image, outer_roi, inner_roi, start_px,
                                          subpixel_step_px, spacings_px=())
    return SearchResult(offset, peak, hessian, False, roi)


class SearchSettings(NamedTuple):
    """``search_offset``'s numbers for ``_full_search``, one record across the compiled
    boundary."""

    edge_offset_px: float
    window_px: float
    pyramid_levels: int
    taps: np.ndarray                 # the pre-smoothing's Gaussian taps (none: no smoothing)
    coarse_points_per_circle: int
    coarse_candidates: int
    floor_sigmas: float              # the score's noise floor, in noise sigmas
    spacings: np.ndarray             # the refinement's grid spacings (px)
    subpixel_step_px: float
    polish_rounds: int


#: ``_full_search``'s status: searched, or why not (``search_offset`` raises on the others).
SEARCHED, OUTSIDE_IMAGE, AT_IMAGE_BORDER = 0, 1, 2


@njit(cache=True, nogil=True, error_model="numpy")
def _grid_bounds(centre_x, centre_y, reach, factor, shift_lo, shift_hi, window_lo, window_hi):
    """The whole shifts (level px) within ±reach of the centre, inside the level's crop
    (``shift_lo``/``shift_hi``) and the window (``window_lo``/``window_hi``, full-resolution
    px): lo_x, hi_x, lo_y, hi_y; one shift per axis where none is left."""
    bounds = np.empty(4, np.int64)
    for axis in range(2):
        centre = centre_x if axis == 0 else centre_y
        lo = max(math.ceil(centre - reach), shift_lo[axis], math.ceil(window_lo[axis] / factor))
        hi = min(math.floor(centre + reach), shift_hi[axis], math.floor(window_hi[axis] / factor))
        if hi < lo:
            lo = hi = min(max(round(centre), lo), hi)
        bounds[2 * axis], bounds[2 * axis + 1] = lo, hi
    return bounds


@njit(cache=True, nogil=True, error_model="numpy")
def _full_search(image, edges, inward, points_per_circle, settings, fit5, fit3):
    """``search_offset``'s whole search (module doc, steps 1-3) in one call.

    ``edges``/``inward`` (2K, 2) in ``image``'s coordinates, ``settings`` a
    ``SearchSettings`` (its ``taps`` the pre-smoothing's; none: no smoothing). Returns the
    status (``SEARCHED``, ``OUTSIDE_IMAGE``, ``AT_IMAGE_BORDER``), the smoothed crop and
    its origin (x, y), the shift (x, y), the peak score, the Hessian's xx, xy, yy and
    whether the coarse maximum lay on the border of the window.

    Step 2, the candidates. They are judged with the illumination modelled as a gain per
    angular sector (the rejection metric's model, ``metrics.normalized_score``): a hard
    shadow edge across the ring (12 % light on one side) cuts the single-gain score of the
    true position to about the lit half's, while the straight shadow line, bright against
    the shadow, makes a coherent step wherever it runs along part of a circle; at the
    coarse level (16 points per circle, half resolution) such places outscored the ring,
    which then lost the 4-candidate cut (2 of 30 ``hard_shadow`` scenes, seed 2007; 9 of
    300, seed 1, 7-39 px off). Per sector, the shadowed sectors' steps count as much as the
    lit ones and the shadow line's matches, coherent in a few sectors only, score 0.2-0.6
    at full resolution against 1.2-1.4 for the ring."""
    (edge_offset_px, window_px, pyramid_levels, taps, coarse_points_per_circle,
     coarse_candidates, floor_sigmas, spacings, subpixel_step_px, polish_rounds) = settings
    empty = np.zeros((1, 1))
    outer, inner = _sample_points(edges, inward, edge_offset_px, 0.0, 0.0)
    # 1. the crop the search reads (samples within half the window, plus 2 px), smoothed
    reach = window_px / 2.0
    x0, y0, x1, y1 = crop_box(outer, inner, reach, 2.0, image.shape[0], image.shape[1])
    if x1 - x0 < 4 or y1 - y0 < 4:
        return OUTSIDE_IMAGE, empty, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False
    crop = image[y0:y1 + 1, x0:x1 + 1].astype(np.float64)
    if taps.size > 0:
        crop = gaussian_blur(crop, taps)
    outer_roi, inner_roi = _sample_points(edges, inward, edge_offset_px, float(x0), float(y0))
    pyramid = [crop]
    for _ in range(1, pyramid_levels):
        last = pyramid[-1]
        if min(last.shape[0], last.shape[1]) < 16:
            break
        pyramid.append(pyr_down(last))
    top = len(pyramid) - 1
    # every level's samples, the whole shifts that keep them in its crop, its noise floor
    level_outer, level_inner = [outer_roi], [inner_roi]
    level_points = np.empty(top + 1, np.int64)
    shift_lo = np.empty((top + 1, 2), np.int64)
    shift_hi = np.empty((top + 1, 2), np.int64)
    floor_dn = np.empty(top + 1)
    for level in range(top + 1):
        o, i, level_points[level], shift_lo[level], shift_hi[level] = _level_samples(
            outer_roi, inner_roi, level, pyramid[level].shape[0], pyramid[level].shape[1],
            points_per_circle, coarse_points_per_circle, edge_offset_px)
        if level > 0:
            level_outer.append(o)
            level_inner.append(i)
        floor_dn[level] = floor_sigmas * max(noise_sigma_dn(pyramid[level]), 0.5)
    # the full-resolution shifts allowed: within the window and every sample in the crop
    window_lo = np.empty(2, np.int64)
    window_hi = np.empty(2, np.int64)
    for axis in range(2):
        window_lo[axis] = max(math.ceil(-reach), shift_lo[0, axis])
        window_hi[axis] = min(math.floor(reach), shift_hi[0, axis])
    if window_hi[0] < window_lo[0] or window_hi[1] < window_lo[1]:
        return AT_IMAGE_BORDER, empty, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False
    # 2. every shift of the coarsest level by the per-sector score, its best maxima down
    factor = 2.0**top
    b = _grid_bounds(0.0, 0.0, reach / factor, factor, shift_lo[top], shift_hi[top],
                     window_lo, window_hi)
    xs = np.arange(b[0], b[1] + 1).astype(np.float64)
    ys = np.arange(b[2], b[3] + 1).astype(np.float64)
    grid = sector_gain_grid(pyramid[top], level_outer[top], level_inner[top], xs, ys,
                            level_points[top], sector_divisor(level_points[top], 8), floor_dn[top])
    rows, cols = grid_maxima(grid, coarse_candidates if top > 0 else 1, CANDIDATE_FRACTION)
    best_x = best_y = 0.0
    best_score = -np.inf
    at_edge = False
    for index in range(rows.size):
        row, col = rows[index], cols[index]
        cx, cy = xs[col], ys[row]
        for level in range(top - 1, -1, -1):
            lb = _grid_bounds(2.0 * cx, 2.0 * cy, 2.0, 2.0**level, shift_lo[level],
                              shift_hi[level], window_lo, window_hi)
            fine_x = np.arange(lb[0], lb[1] + 1).astype(np.float64)
            fine_y = np.arange(lb[2], lb[3] + 1).astype(np.float64)
            fine = score_grid(pyramid[level], level_outer[level], level_inner[level], fine_x,
                              fine_y, level_points[level], sector_divisor(level_points[level], 8),
                              floor_dn[level], True)
            k = np.argmax(fine)
            cx, cy = fine_x[k % fine.shape[1]], fine_y[k // fine.shape[1]]
        if top > 0:
            score = sector_gain_score(
                bilinear_flat(crop, outer_roi[:, 0] + cx, outer_roi[:, 1] + cy),
                bilinear_flat(crop, inner_roi[:, 0] + cx, inner_roi[:, 1] + cy),
                points_per_circle, sector_divisor(points_per_circle, 8), floor_dn[0])
        else:
            score = grid[row, col]
        if score > best_score:
            best_x, best_y, best_score = cx, cy, score
            at_edge = col == 0 or col == xs.size - 1 or row == 0 or row == ys.size - 1
    # 3. the continuous refinement of eq. 3
    x, y, peak, hxx, hxy, hyy = _refine(crop, outer_roi, inner_roi, best_x, best_y, spacings,
                                        subpixel_step_px, polish_rounds, fit5, fit3)
    return SEARCHED, crop, float(x0), float(y0), x, y, peak, hxx, hxy, hyy, at_edge


def warm_up() -> None:
    """Compile the search's functions with the types a detection passes (see
    ``kernels.warm_up``)."""
    image = np.zeros((24, 24))
    points = np.full((4, 2), 10.0)
    _refine(image, points, points, 0.0, 0.0, np.ones(1), 0.25, 4, _FIT, _FIT3)
    _level_points(points, points, 2, 1, 2.0, 0.75, True)
    _sample_points(points, points, 0.75, 0.0, 0.0)
    _full_search(np.zeros((40, 40)), np.full((4, 2), 20.0), np.ones((4, 2)), 2,
                 SearchSettings(0.75, 8.0, 2, _gaussian_taps(0.7), 2, 4, 1.5, _HALF_PX_STAGE,
                                0.25, 0), _FIT, _FIT3)
    crop_box(points, points, 1.0, 2.0, 24, 24)   # called from Python (the crops)
