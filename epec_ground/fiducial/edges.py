"""Sub-pixel stage of the ring search: every edge point located on its own, one robust fit.

Eq. 3 is a sum over edge points of squared steps. Its maximizer is where every point's
step is largest, weighted by the square of the step: a shadowed half of the ring weighs
~0.1 of the lit half, and then any small misfit of the template's size or aspect (a range
error, a degree of kinematic tilt) no longer cancels round the ring and slides the centre
towards the lit side (0.05-0.08 px under a shadow). Here instead:

1. For each of the 2K edge points the step ``f(t) = I(p + (t-δ)u) - I(p + (t+δ)u)`` is
   sampled on a 9-point stencil ``t ∈ {-2, -1.5, ..., 2}`` px along its normal ``u``
   (twelve bilinear samples per point), signed by its circle's polarity (the median sign:
   nothing depends on the ring being brighter), and the edge's offset ``t_i`` is the vertex
   of the parabola fitted to the largest sample and two neighbours either side. ``t_i`` does
   not depend on the illumination's gain at the point, which cancels in ``t_i`` and enters
   only its weight.
2. The offsets are fitted by weighted least squares with six parameters: the image shift
   of the ring (2), a move along the camera ray (the perspective change of size,
   ``RingTemplate.edge_per_range_px``), two zero-trace stretches about the centre (a
   change of aspect and of its direction: a degree of approach error, the tilt's
   foreshortening) and the ring's width (the two edges moving apart along their normals).
   The width is a nuisance: the vertex of a step across a ring 3-7 px wide, pre-smoothed,
   sits 0.02-0.07 px off the true edge, by a different amount on the two circles; round a
   whole ring that cancels, but where only part of the ring carries weight (a shadow over
   half of it) it pulled the centre by up to 0.1 px.
   The weight of a point is the inverse variance of its ``t_i`` (``_point_weights``):
   white noise propagated through the vertex, ``∝ 1/C²`` with ``C`` the parabola's second
   difference (the local contrast), plus the vertex's model error ``MODEL_PX`` relative to
   the illumination of the point's sector. That is the illumination model: a gain per
   sector, which scales every step of the sector and cancels in ``t_i``, so a shadowed
   sector's edges count about as much as the lit ones wherever the noise allows (with
   weights ``∝ C²`` alone a hard shadow over half the ring weighed 0.014 of the lit half,
   and the lit half's small vertex errors no longer cancelled: 0.076 -> 0.014 px RMS
   under ``hard_shadow``, 0.027 -> 0.011 under ``shadow``, 60 scenes each), while a point
   weaker than its sector (dust, an arm's edge) keeps a small weight. Shape misfits no
   longer pull the centre, whatever the weights. Points whose residual is an outlier
   (where a shadow line, a cable or a glare boundary crosses the edge) are down-weighted
   by Tukey's biweight (iteratively re-weighted).
3. The template is moved by the fit and the points re-sampled, until the shift is below
   ``TOLERANCE_PX`` (0.005 px; 2-4 rounds).

The covariance of the centre (``_covariance``) is the larger of two estimates from the
image itself, plus a floor (``FLOOR_PX``, what the detector achieves on noise-free
renders): white noise of the crop's robust sigma propagated through each point's parabola
vertex and the fit (whose normal matrix ``AᵀWA`` is the curvature of the fit's cost, the
score surface), and a delete-a-group jackknife of the fit, a group being two opposite
sectors of the ring: a local misfit (a shadow line, a glare lobe, a cable) moves the centre
when its group is left out, while a misfit symmetric about the centre (a blur's smear),
which does not pull the centre, leaves with its opposite half. The two gains are
calibrated on rendered scenes of every preset (benchmarks/bench_detector.py, "sigma z"):
the white-noise propagation treats the points as independent, while neighbouring points,
0.3-0.6 px apart on the smaller circle, share pixels of the pre-smoothed image (a factor
4-5 in variance where noise dominates); the jackknife's groups are few (8) and a misfit
spread over neighbouring groups (a hidden arc's ends, a glare lobe) moves the centre more
than any one group's removal shows (a factor 1.5-5 across the presets).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from epec_ground.fiducial.score import bilinear, sector_count

#: Stencil of the step profile along each edge normal (px) and its spacing.
STENCIL_PX = np.arange(-2.0, 2.01, 0.5)
_H = 0.5
#: Samples either side of the largest used in the least-squares parabola.
FIT_HALF = 2
_FIT_OFFSETS = np.arange(-FIT_HALF, FIT_HALF + 1)
_FIT_MATRIX = np.linalg.pinv(np.stack([np.ones(_FIT_OFFSETS.size), _FIT_OFFSETS,
                                       _FIT_OFFSETS.astype(float) ** 2], axis=1))
#: Tukey biweight constant, in robust sigmas of the normalized residuals.
TUKEY_C = 4.685
#: Higher harmonics of the edges' normal displacement fitted as nuisance shape (a blur's
#: smear, the template's small shape errors), so that they neither pull the centre nor
#: count as its uncertainty.
HARMONICS: tuple[int, ...] = ()
#: 1-sigma prior of each zero-trace stretch about the template's shape (dimensionless): a
#: degree of approach error changes the aspect by at most sin(view angle) x 0.017, half of
#: it per stretch; without it a partly hidden ring (30 % occluded, tilted 60 deg) trades
#: shape for centre (0.071 -> 0.042 px RMS on 60 scenes).
STRETCH_PRIOR = 0.01
#: 1-sigma model error of one point's vertex offset (px) on a noise-free edge: the
#: parabola through 0.5 px samples of a bilinearly sampled, pre-smoothed step (the offsets'
#: scatter about the true edges of clean renders, 0.03-0.04 px per circle).
MODEL_PX = 0.03
#: Angular sectors (at most; a divisor of K) of the per-point illumination gain
#: (``_point_weights``).
GAIN_SECTORS = 16
#: Noise floor (DN) of the weights: the quantization of an integer image, 1/sqrt(12).
QUANTIZATION_DN = 0.29
#: Sectors of the delete-a-sector jackknife of the covariance.
JACKKNIFE_SECTORS = 16
#: Calibration of the two estimates of the covariance (rendered scenes of every preset,
#: benchmarks/bench_detector.py "sigma z"): the arcs' scatter and the white-noise propagation
#: (which ignores the correlation of neighbouring points sharing pixels).
SCATTER_GAIN = 2.7
NOISE_GAIN = 4.5
#: Per-axis floor (px) added in quadrature: model/interpolation error on clean renders.
FLOOR_PX = 0.0025
#: Stop when the shift of a round is below this (px), after at most MAX_ROUNDS.
TOLERANCE_PX = 0.005
MAX_ROUNDS = 4


@dataclass(frozen=True)
class EdgeFit:
    """Result of ``fit_edges``.

    shift_px : (2,) total image shift of the template's centre.
    range_delta_m : total move along the camera ray.
    stretch : (2,) zero-trace stretch parameters (dimensionless).
    edge_px : (2, K, 2) the fitted edge positions (the moved template).
    offsets_px : (2K,) each point's measured edge offset from the fitted edge (residual).
    weights : (2K,) final weights (0 for points without a peak or rejected as outliers).
    support : (2,) fraction of each circle's points with a clear edge of the circle's
        polarity within the stencil and a residual inside the biweight.
    polarity : (2,) sign of each circle's step (+1 brighter outside).
    step_dn : (2,) median step amplitude of each circle's supported points (DN of the crop).
    cov_px2 : (2, 2) covariance of the centre.
    rounds : rounds of sampling run.
    peak_dn : (2K,) each point's peak step (DN, signed by its circle's polarity).
    width_px : median half-width of the inliers' step peaks, ``h sqrt(peak / |C|)`` (px):
        1.0-1.15 px for an edge in focus after the pre-smoothing, 1.6-2.1 px under the
        ``blur`` preset (1.5 px defocus and 4 px of motion).
    """

    shift_px: np.ndarray
    range_delta_m: float
    stretch: np.ndarray
    edge_px: np.ndarray
    offsets_px: np.ndarray
    weights: np.ndarray
    support: np.ndarray
    polarity: np.ndarray
    step_dn: np.ndarray
    cov_px2: np.ndarray
    rounds: int
    peak_dn: np.ndarray
    width_px: float

    def gain_spread(self, factor: float) -> tuple[float, float]:
        """Fractions of the inlier points whose step is ``factor`` times their circle's
        median or more, and ``factor`` times less (the illumination's unevenness)."""
        above = below = count = 0
        for peak, inlier in zip(self.peak_dn.reshape(2, -1), self.weights.reshape(2, -1) > 0):
            steps = np.abs(peak[inlier])
            if steps.size:
                median = max(float(np.median(steps)), 1e-9)
                above += int(np.sum(steps >= factor * median))
                below += int(np.sum(steps * factor <= median))
                count += steps.size
        return (above / count, below / count) if count else (1.0, 1.0)


def _profiles(image: np.ndarray, edge_px: np.ndarray, normal: np.ndarray,
              edge_offset_px: float) -> np.ndarray:
    """Steps at the stencil offsets: (2K, 5). Eight distinct samples per point."""
    positions = np.unique(np.concatenate([STENCIL_PX - edge_offset_px,
                                          STENCIL_PX + edge_offset_px]))
    points = edge_px[:, None, :] + positions[None, :, None] * normal[:, None, :]
    # cv2.remap: bilinear with 1/32-px weights, random round the ring (measured: the same
    # accuracy as exact bilinear sampling, a fraction of its time)
    points = points.astype(np.float32)
    values = cv2.remap(image, points[..., 0], points[..., 1], cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_REPLICATE).astype(np.float64)   # (2K, P)
    lo = np.searchsorted(positions, STENCIL_PX - edge_offset_px)
    hi = np.searchsorted(positions, STENCIL_PX + edge_offset_px)
    return values[:, lo] - values[:, hi], values[:, 0], values[:, -1]


def _peaks(profiles: np.ndarray, points_per_circle: int):
    """Per point: vertex offset t (px), curvature C (<0, per stencil step²), peak value,
    valid; and each circle's polarity. The parabola is fitted by least squares to the
    ``2 * FIT_HALF + 1`` samples around the largest (the wider, the less noise on a
    blurred edge)."""
    count = profiles.shape[0]
    centre = profiles[:, len(STENCIL_PX) // 2].reshape(2, points_per_circle)
    polarity = np.where(np.median(centre, axis=1) >= 0, 1.0, -1.0)
    signed = profiles * np.repeat(polarity, points_per_circle)[:, None]
    best = np.argmax(signed, axis=1)
    valid = (best >= FIT_HALF) & (best < len(STENCIL_PX) - FIT_HALF)
    index = np.clip(best, FIT_HALF, len(STENCIL_PX) - 1 - FIT_HALF)
    rows = np.arange(count)[:, None]
    window = signed[rows, index[:, None] + _FIT_OFFSETS[None]]          # (N, 2F+1)
    c0, c1, c2 = _FIT_MATRIX @ window.T                                  # y = c0 + c1 u + c2 u²
    curvature = 2.0 * c2
    valid &= (curvature < 0) & (c0 > 0)
    safe = np.where(valid, curvature, -1.0)
    vertex = np.clip(-c1 / safe, -1.0, 1.0)
    offset = STENCIL_PX[index] + vertex * _H
    peak = c0 + c1 * vertex + c2 * vertex * vertex
    return offset, np.where(valid, curvature, 0.0), peak, valid, polarity


@lru_cache(maxsize=8)
def _offset_noise_gain(edge_offset_px: float, presmooth_sigma_px: float) -> float:
    """Var(c1) / σ² of the parabola's slope coefficient ``c1`` (``_FIT_MATRIX`` row 1 over
    the steps at the ``2 * FIT_HALF + 1`` stencil offsets round a centred edge) on white
    noise of unit variance, pre-smoothed by ``presmooth_sigma_px`` and sampled bilinearly;
    averaged over edge directions and sub-pixel phases."""
    size = 48
    impulse = np.zeros((size, size))
    impulse[size // 2, size // 2] = 1.0
    kernel = cv2.GaussianBlur(impulse, (0, 0), presmooth_sigma_px) if presmooth_sigma_px > 0 \
        else impulse
    offsets = _FIT_OFFSETS * _H
    positions = np.concatenate([offsets - edge_offset_px, offsets + edge_offset_px])
    coefficients = np.concatenate([_FIT_MATRIX[1], -_FIT_MATRIX[1]])
    xs, ys = np.meshgrid(np.arange(size, dtype=float) - size / 2,
                         np.arange(size, dtype=float) - size / 2)
    total, n = 0.0, 0
    for angle in np.linspace(0, np.pi / 2, 4, endpoint=False):
        direction = np.array([np.cos(angle), np.sin(angle)])
        for phase in (0.0, 0.3, 0.5):
            # the functional's weights on the raw pixels (the Gaussian is symmetric)
            base = np.array([size / 2 + phase, size / 2 + 0.7 * phase])
            response = np.zeros(xs.size)
            for position, coefficient in zip(positions, coefficients):
                point = base + position * direction
                response += coefficient * bilinear(kernel, point[0] - xs.ravel(),
                                                   point[1] - ys.ravel())
            total += float(response @ response)
            n += 1
    return total / n


def _solve(design: np.ndarray, target: np.ndarray, weights: np.ndarray,
           prior: np.ndarray | None = None, prior_mean: np.ndarray | None = None) -> np.ndarray:
    """Weighted least squares, with an optional Gaussian prior: precision ``prior`` (P, P)
    on the parameters, centred on ``prior_mean``."""
    weighted = design.T * weights
    normal = weighted @ design
    rhs = weighted @ target
    if prior is not None:
        normal = normal + prior
        rhs = rhs + prior @ prior_mean
    try:
        return np.linalg.solve(normal, rhs)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(normal, rhs, rcond=None)[0]


def _stretch_prior(design: np.ndarray, residual: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Precision (P, P) of the stretch prior (``STRETCH_PRIOR``) in the fit's weight units:
    a point of weight w has residual variance s² / w, s² the inliers' mean of w r²."""
    inlier = weights > 0
    s2 = float(np.mean(weights[inlier] * residual[inlier] ** 2)) if inlier.any() else 0.0
    prior = np.zeros((design.shape[1], design.shape[1]))
    prior[3, 3] = prior[4, 4] = s2 / STRETCH_PRIOR**2
    return prior


def _nuisance_columns(points_per_circle: int) -> np.ndarray:
    """(2K, P - 5) nuisance columns of the design: the ring's width (the inner and outer
    edges moving apart along their normals: +1 on the inner circle, -1 on the outer) and
    the ``HARMONICS``."""
    columns = [np.repeat([1.0, -1.0], points_per_circle)]
    angle = np.tile(np.arange(points_per_circle) * (2 * np.pi / points_per_circle), 2)
    for harmonic in HARMONICS:
        columns += [np.cos(harmonic * angle), np.sin(harmonic * angle)]
    return np.stack(columns, axis=1)


def _point_weights(curvature: np.ndarray, valid: np.ndarray, noise_var_px2: float,
                   points_per_circle: int) -> np.ndarray:
    """Inverse variance of each point's offset ``t_i`` (1/px², 0 where not valid).

    ``Var(t_i) = noise_var_px2 / C_i² + MODEL_PX² · max(G_i² / C_i², 1)``: the white noise
    propagated through the parabola vertex (``noise_var_px2`` the noise variance of the
    vertex of a unit-curvature peak), plus the vertex's model error, in px, relative to the
    illumination of the point's sector: ``G_i`` the median curvature of the point's circle
    in its angular sector (``GAIN_SECTORS``). An illumination gain scales a whole sector's
    curvatures and leaves the model error alone, while a point whose step is weaker than
    its sector's (half hidden by dust, a cable, an arm's edge) is less trustworthy."""
    sectors = sector_count(points_per_circle, GAIN_SECTORS)
    magnitude = np.where(valid, np.abs(curvature), np.nan).reshape(2, sectors, -1)
    # median of the valid points per (circle, sector): NaN sorts last
    ordered = np.sort(magnitude, axis=2)
    count = np.sum(valid.reshape(2, sectors, -1), axis=2)
    middle = np.take_along_axis(ordered, np.maximum(count - 1, 0)[..., None] // 2, axis=2)
    sector_gain = np.nan_to_num(middle[..., 0], nan=0.0)
    gain2 = np.repeat(sector_gain.reshape(-1), points_per_circle // sectors) ** 2
    c2 = np.where(valid, curvature, 1.0) ** 2
    variance = noise_var_px2 / c2 + MODEL_PX**2 * np.maximum(gain2 / c2, 1.0)
    return np.where(valid, 1.0 / variance, 0.0)


def fit_edges(image: np.ndarray, edge_px: np.ndarray, normal: np.ndarray,
              edge_per_range_px: np.ndarray, center_px: np.ndarray, *, edge_offset_px: float,
              noise_dn: float, presmooth_sigma_px: float) -> EdgeFit:
    """Fit the template's edges (2, K, 2) to ``image`` (see module doc).

    ``image`` the (pre-smoothed) crop, every position in its coordinates; ``normal`` (2, K, 2)
    unit edge normals towards the centre; ``edge_per_range_px`` (2, K, 2) edge motion per
    metre along the ray; ``center_px`` (2,) the ring centre's projection; ``noise_dn`` the
    robust noise sigma of the raw image around the ring."""
    points_per_circle = edge_px.shape[1]
    edges = np.asarray(edge_px, float).reshape(-1, 2).copy()
    normals = np.asarray(normal, float).reshape(-1, 2)
    per_range = np.asarray(edge_per_range_px, float).reshape(-1, 2)
    centre = np.asarray(center_px, float)
    shift, range_delta, stretch = np.zeros(2), 0.0, np.zeros(2)
    weights = np.zeros(len(edges))
    residual = np.zeros(len(edges))
    nuisance = _nuisance_columns(points_per_circle)
    noise_var_px2 = _H**2 * _offset_noise_gain(round(float(edge_offset_px), 4),
                                               round(float(presmooth_sigma_px), 4)) \
        * max(noise_dn, QUANTIZATION_DN) ** 2
    design = np.zeros((len(edges), 5 + nuisance.shape[1]))
    design[:, 5:] = nuisance
    rounds = 0
    while rounds < MAX_ROUNDS:
        rounds += 1
        relative = edges - (centre + shift)
        design[:, 0] = normals[:, 0]
        design[:, 1] = normals[:, 1]
        design[:, 2] = (per_range * normals).sum(axis=1) * 1e-3   # per mm along the ray
        design[:, 3] = relative[:, 0] * normals[:, 0] - relative[:, 1] * normals[:, 1]
        design[:, 4] = relative[:, 1] * normals[:, 0] + relative[:, 0] * normals[:, 1]
        profiles, outside, inside = _profiles(image, edges, normals, edge_offset_px)
        offset, curvature, peak, valid, polarity = _peaks(profiles, points_per_circle)
        base = _point_weights(curvature, valid, noise_var_px2, points_per_circle)
        if base.sum() <= 0 or valid.sum() < 12:
            break
        robust = base.copy()
        prior = None
        prior_mean = np.zeros(design.shape[1])
        prior_mean[3:5] = -stretch                # the total stretch is pulled to zero
        for _ in range(2):                       # iteratively re-weighted (Tukey)
            params = _solve(design, offset, robust, prior, prior_mean)
            residual = offset - design @ params
            normalized = residual * np.sqrt(base / np.mean(base[valid]))
            scale = 1.4826 * np.median(np.abs(normalized[valid])) + 1e-6
            u = normalized / (TUKEY_C * scale)
            robust = base * np.where(np.abs(u) < 1, (1 - u * u) ** 2, 0.0)
            prior = _stretch_prior(design, offset - design @ params, robust)
        weights = robust
        move = params[0] * np.eye(2)[0] + params[1] * np.eye(2)[1]
        stretch_matrix = np.array([[params[3], params[4]], [params[4], -params[3]]])
        edges = edges + move + params[2] * 1e-3 * per_range + relative @ stretch_matrix.T + \
            (design[:, 5:] @ params[5:])[:, None] * normals
        shift = shift + move
        range_delta += params[2] * 1e-3
        stretch = stretch + params[3:5]
        if np.hypot(*move) < TOLERANCE_PX:
            break

    cov = _covariance(design, residual, weights, curvature, noise_dn, edge_offset_px,
                      presmooth_sigma_px)
    inlier = weights > 0
    support = inlier.reshape(2, -1).mean(axis=1)
    step = np.array([float(np.median(p[i])) if i.any() else 0.0
                     for p, i in zip(peak.reshape(2, -1), inlier.reshape(2, -1))])
    return EdgeFit(shift_px=shift, range_delta_m=range_delta, stretch=stretch,
                   edge_px=edges.reshape(edge_px.shape), offsets_px=residual, weights=weights,
                   support=support, polarity=polarity, step_dn=step, cov_px2=cov,
                   rounds=rounds, peak_dn=peak, width_px=_peak_width_px(peak, curvature, inlier))


def _peak_width_px(peak: np.ndarray, curvature: np.ndarray, inlier: np.ndarray) -> float:
    """Median half-width ``h sqrt(peak / |C|)`` of the inliers' step peaks (px)."""
    if not inlier.any():
        return float("inf")
    return float(_H * np.median(np.sqrt(peak[inlier] / np.abs(curvature[inlier]))))


def _covariance(design, residual, weights, curvature, noise_dn, edge_offset_px,
                presmooth_sigma_px) -> np.ndarray:
    """Covariance of the shift (see module doc), px²."""
    if weights.sum() <= 0:
        return np.full((2, 2), np.inf)
    hessian = design.T @ (design * weights[:, None])
    try:
        inverse = np.linalg.inv(hessian)
    except np.linalg.LinAlgError:
        return np.full((2, 2), np.inf)
    # delete-a-group jackknife, a group being two opposite sectors of the ring (both
    # circles): a local misfit (a shadow line, a glare lobe, a cable) moves the centre
    # when its group is left out; a misfit symmetric about the centre (a blur's smear),
    # which does not pull the centre, leaves with its opposite half and does not count
    points = len(residual) // 2
    sectors = JACKKNIFE_SECTORS if points % JACKKNIFE_SECTORS == 0 else 2
    half = sectors // 2
    columns = design.shape[1]
    # (circle, opposite side, group, point in sector, column): sectors are contiguous
    layout = (2, 2, half, points // sectors, columns)
    scores = (design * (weights * residual)[:, None]).reshape(layout).sum(axis=(0, 1, 3))
    weighted = (design * weights[:, None]).reshape(layout)
    hessians = np.einsum("abgpi,abgpj->gij", design.reshape(layout), weighted)
    try:
        shifts = -np.linalg.solve(hessian[None] - hessians, scores[..., None])[:, :2, 0]
    except np.linalg.LinAlgError:
        return np.full((2, 2), np.inf)
    centred = shifts - shifts.mean(axis=0)
    jackknife = SCATTER_GAIN * (half - 1) / half * centred.T @ centred
    # white noise alone: t = -h c1 / C, Var(t_i) = h² Var(c1) / C²
    gain = _offset_noise_gain(round(float(edge_offset_px), 4), round(float(presmooth_sigma_px), 4))
    with np.errstate(divide="ignore", invalid="ignore"):
        var_t = np.where(weights > 0, _H**2 * gain * noise_dn**2 / curvature**2, 0.0)
    scores_noise = design * (weights * np.sqrt(var_t))[:, None]
    noise = (inverse @ (scores_noise.T @ scores_noise) @ inverse)[:2, :2] * NOISE_GAIN
    cov = jackknife if np.trace(jackknife) >= np.trace(noise) else noise
    return 0.5 * (cov + cov.T) + FLOOR_PX**2 * np.eye(2)
