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

To both is added the centre's error from light added to part of the ring
(``_added_light_covariance``, issue 29 item 6): a spot of light (a specular glare) tilts
the illumination across the edges it lies on, which moves each step's peak by ``s² g``
(``s`` the step's half-width, ``g`` the log-gradient of the light across the edge), a
bias the sector gains do not cancel and a delete-a-group jackknife under-shows (on a
second renderer's glare the centre was off by 3-4 stated sigmas). The gradient across
is read from the one along the edge, the sector gains' (the edges' contrast) tangential
log-gradient above the circle's lit level; zero on an evenly lit ring. The centre is
untouched.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import NamedTuple

import cv2
import numpy as np
from numba import njit

from epec_ground.fiducial.kernels import bilinear, median, sample_bilinear, select_kth
from epec_ground.fiducial.score import sector_count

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
#: The arcs' scatter in the covariance of eq. 3's centre on the fitted template
#: (``fit_edges``' template covariance, ``detect_ring``): eq. 3 reads every sample of the steps,
#: not each point's parabola vertex, whose model error is what the jackknife measures, and
#: its centre carries less of it; most where the fit's vertices are worst, on the sides a
#: foreshortened ring compresses (its width halved at 60 degrees of tilt, where the ±1 px
#: parabola sees the ring's other edge). Per axis, eq. 3 against the fit on 90 scenes
#: (seeds 2007, 500, 100): clean 0.0047 / 0.0062 px, oblique 0.0061 / 0.0070, exposure_low
#: 0.0082 / 0.0093, a variance ratio of 0.57-0.78: SCATTER_GAIN x 0.74.
TEMPLATE_SCATTER_GAIN = 2.0
#: Per-axis floor (px) added in quadrature: model/interpolation error on clean renders.
FLOOR_PX = 0.0025
#: A circle whose step is much weaker than the other's. SPEC §1: the ring's polarity is
#: free, and a dark ring a little darker than the sensor window inside it (ring 0.25-0.35
#: of the face, window 0.45: an inner step of 40-160 DN against the outer circle's
#: 450-600) leaves the inner circle a weak edge. On the compressed sides of an oblique ring
#: the other circle's strong step, of the opposite sign, is within the stencil's reach and
#: pulls the weak circle's vertices, all radially; the width nuisance took that up, and the
#: range with it (with the width free, each circle's radial offset enters the range alike,
#: however weak its edge): the range came out 2-7 % off and 5-12 of 30 rings tilted 60
#: degrees failed the range check. So (``_weak_circle``), with ``q`` the weaker circle's
#: median step over ``WEAK_CIRCLE_RATIO`` times the stronger's, below 1 the weak circle's
#: weights in the solve are scaled by ``q²`` (its outlier test is its own) and the total
#: width (the sum of the rounds' increments) is pulled to zero by a prior of
#: ``WIDTH_PRIOR_PX · q / (1 - q)`` px: the range comes from the strong circle. Measured
#: (30 scenes each, ``noise`` preset, default thresholds), kept at 60 degrees of tilt:
#: ring 0.25 24 -> 30, 0.30 25 -> 30, 0.35 18 -> 24 (the rest below the contrast
#: threshold, which asks for both edges); face-on 30 of 30 before and after, RMS within
#: 5 %. Weights scaled by q⁴ with a 0.03 px prior kept fewer (24, 29, 25) and lost 15 %
#: of the face-on RMS. For ``q >= 1`` nothing changes (every preset of the benchmark but
#: ``dark_ring``: the default ring's ratio is 0.73, low_contrast's 0.57).
WEAK_CIRCLE_RATIO = 0.5
WIDTH_PRIOR_PX = 0.003
#: Quantile of a circle's sector gains taken as its lit level in the added-light term
#: (``_added_light_covariance``): only light above it counts, a spot on less than 15 % of
#: the ring, what a delete-a-group jackknife misses; a shadow over up to 85 % of the ring
#: leaves the level lit, and a broad lobe of light (an uneven illumination over much of
#: the ring) is in the sector gains and the jackknife (``SCATTER_GAIN`` was calibrated on
#: such a lobe). Read on render2's glare at 0.75 and 0.85 (dev seeds 501-503, 504): 0.75
#: also charged ``sim.render``'s broad glare lobe, which the jackknife already held.
ADDED_LIGHT_QUANTILE = 0.85
#: Stop when the shift of a round is below this (px), after at most MAX_ROUNDS.
TOLERANCE_PX = 0.005
MAX_ROUNDS = 4


@njit(cache=True, nogil=True, error_model="numpy")
def _gain_spread(peak, weights, points_per_circle, factor):
    """Fractions of the inlier points whose step is ``factor`` times their circle's median
    or more, and ``factor`` times less (the illumination's unevenness), from the peaks (2K,)
    and weights (2K,) of ``fit_edges``: per circle, the inliers' |peak| against their
    median (at least 1e-9); (1, 1) without inliers."""
    above = below = count = 0
    steps = np.empty(points_per_circle)
    for circle in range(2):
        n = 0
        for k in range(points_per_circle):
            j = circle * points_per_circle + k
            if weights[j] > 0:
                steps[n] = abs(peak[j])
                n += 1
        if n:
            median_step = max(median(steps[:n]), 1e-9)
            for i in range(n):
                if steps[i] >= factor * median_step:
                    above += 1
                if steps[i] * factor <= median_step:
                    below += 1
            count += n
    if count == 0:
        return 1.0, 1.0
    return above / count, below / count


@njit(cache=True, nogil=True, error_model="numpy")
def _added_light_covariance(design, weights, curvature, peak, points_per_circle, sectors):
    """Covariance (2, 2, px²) of the centre from light added to part of the ring (a
    specular spot), which tilts the illumination across the edges it lies on.

    A blurred step of half-width ``s`` (the profile's, ``h sqrt(peak / |C|)``) under an
    illumination ``L`` varying across the edge as ``1 + g u`` has its step profile's
    peak moved by ``s² g`` (a Gaussian times a line is the Gaussian shifted), a move
    the sector gains cancel nowhere and the jackknife sees only in part (the spot spans
    neighbouring groups, and the fit's shift absorbs what is common to them). The gain
    across the edge is not measured, the gain along it is: ``g`` of a sector is the
    tangential gradient of the log of its circle's sector gains,
    ``|ln G_{s+1} - ln G_{s-1}| / (2 arc)``, taken as the same magnitude across (a round
    patch of light), of unknown sign, coherent within a sector (both circles, one patch)
    and independent between sectors: ``H⁻¹ Σ_s b_s b_sᵀ H⁻¹`` with
    ``b_s = Σ_{i ∈ s} w_i s_i² g_s a_i``, ``H = AᵀWA``.
    A sector's gain ``G`` is the median over its inliers of the edge's contrast,
    ``|peak| s`` (a blur lowers the peak and widens the step alike, so a motion blur's
    direction-dependent smear is no change of light), and only light above the circle's
    lit level counts: the log gains are clipped from below at their ``ADDED_LIGHT_QUANTILE``
    (a shadow over part of the ring leaves that level lit; where its line crosses an
    edge, its gradient runs along the edge, not across it).
    Zero on an evenly lit ring; a sector without inliers gives its neighbours nothing."""
    count, size = design.shape
    per_sector = points_per_circle // sectors
    out = np.zeros((2, 2))
    if sectors < 3 or per_sector < 1:
        return out
    log_gain = np.zeros((2, sectors))
    has = np.zeros((2, sectors), dtype=np.bool_)
    arc = np.zeros(2)
    values = np.empty(per_sector)
    for circle in range(2):
        radius = 0.0
        for k in range(points_per_circle):
            j = circle * points_per_circle + k
            radius += math.hypot(design[j, 3], design[j, 4])   # |r| (``_fit_rounds``)
        arc[circle] = 2.0 * math.pi * radius / points_per_circle / sectors
        n = 0
        for sector in range(sectors):
            m = 0
            for k in range(sector * per_sector, (sector + 1) * per_sector):
                j = circle * points_per_circle + k
                if weights[j] > 0 and curvature[j] < 0:
                    values[m] = abs(peak[j]) * math.sqrt(abs(peak[j] / curvature[j]))
                    m += 1
            if m:
                has[circle, sector] = True
                log_gain[circle, sector] = math.log(max(median(values[:m]), 1e-300))
                n += 1
        if n == 0:
            continue
        lit = np.sort(log_gain[circle][has[circle]])
        position = ADDED_LIGHT_QUANTILE * (n - 1)
        low = int(position)
        high = min(low + 1, n - 1)
        level = lit[low] + (position - low) * (lit[high] - lit[low])
        for sector in range(sectors):
            log_gain[circle, sector] = max(log_gain[circle, sector], level)
    scores = np.zeros((sectors, size))
    any_light = False
    for circle in range(2):
        if arc[circle] <= 0.0:
            continue
        for sector in range(sectors):
            before, after = (sector - 1) % sectors, (sector + 1) % sectors
            if not (has[circle, before] and has[circle, after]):
                continue
            gradient = abs(log_gain[circle, after] - log_gain[circle, before]) / \
                (2.0 * arc[circle])
            if gradient == 0.0:
                continue
            for k in range(sector * per_sector, (sector + 1) * per_sector):
                j = circle * points_per_circle + k
                if weights[j] > 0 and curvature[j] < 0:
                    move = _H * _H * abs(peak[j] / curvature[j]) * gradient    # s² g, px
                    any_light = True
                    for a in range(size):
                        scores[sector, a] += weights[j] * move * design[j, a]
    if not any_light:
        return out
    hessian = np.zeros((size, size))
    for i in range(count):
        w = weights[i]
        if w <= 0.0:
            continue
        for a in range(size):
            for b in range(size):
                hessian[a, b] += w * design[i, a] * design[i, b]
    inverse, regular = _linear_solve(hessian, np.eye(size))
    if not regular:
        return np.full((2, 2), np.inf)
    outer = np.zeros((size, size))
    for sector in range(sectors):
        for a in range(size):
            for b in range(size):
                outer[a, b] += scores[sector, a] * scores[sector, b]
    sandwich = inverse @ outer @ inverse
    out[0, 0], out[1, 1] = sandwich[0, 0], sandwich[1, 1]
    out[0, 1] = out[1, 0] = 0.5 * (sandwich[0, 1] + sandwich[1, 0])
    return out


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


@njit(cache=True, nogil=True, error_model="numpy")
def _edge_offsets(image, edges, normals, positions, lo, hi, points_per_circle, fit_matrix):
    """Step 1 of the module doc for every edge point (N, 2): the step profile along the
    normal at the stencil offsets, signed by its circle's polarity (the median sign of the
    centre samples), and the least-squares parabola round its largest sample.

    Returns the vertex offset t (px), the parabola's curvature C (< 0, per stencil step²;
    0 where invalid), its peak value, validity (a maximum inside the stencil, C < 0 and a
    positive step) and each circle's polarity."""
    count, taps = edges.shape[0], lo.size
    values = np.empty(positions.size)
    profiles = np.empty((count, taps))
    for i in range(count):
        for j in range(positions.size):
            values[j] = sample_bilinear(image, edges[i, 0] + positions[j] * normals[i, 0],
                                edges[i, 1] + positions[j] * normals[i, 1])
        for j in range(taps):
            profiles[i, j] = values[lo[j]] - values[hi[j]]
    polarity = np.empty(2)
    for circle in range(2):
        middle = profiles[circle * points_per_circle:(circle + 1) * points_per_circle, taps // 2]
        polarity[circle] = 1.0 if median(middle) >= 0 else -1.0
    half = fit_matrix.shape[1] // 2
    offset = np.zeros(count)
    curvature = np.zeros(count)
    peak = np.zeros(count)
    valid = np.zeros(count, dtype=np.bool_)
    for i in range(count):
        sign = polarity[i // points_per_circle]
        best = 0
        for j in range(1, taps):
            if sign * profiles[i, j] > sign * profiles[i, best]:
                best = j
        index = min(max(best, half), taps - 1 - half)
        c0 = c1 = c2 = 0.0
        for k in range(fit_matrix.shape[1]):
            value = sign * profiles[i, index - half + k]
            c0 += fit_matrix[0, k] * value
            c1 += fit_matrix[1, k] * value
            c2 += fit_matrix[2, k] * value
        ok = half <= best < taps - half and 2.0 * c2 < 0 and c0 > 0
        vertex = min(max(-c1 / (2.0 * c2), -1.0), 1.0) if ok else min(max(c1, -1.0), 1.0)
        offset[i] = STENCIL_PX[index] + vertex * _H
        peak[i] = c0 + c1 * vertex + c2 * vertex * vertex
        curvature[i] = 2.0 * c2 if ok else 0.0
        valid[i] = ok
    return offset, curvature, peak, valid, polarity


@njit(cache=True, nogil=True, error_model="numpy")
def _solve(design, target, weights, prior, prior_mean):
    """Weighted least squares with a Gaussian prior (precision ``prior`` (P, P) centred on
    ``prior_mean``; zeros for none): the normal equations (their upper triangle summed, the
    lower mirrored) by ``_eliminate`` (a pivot below 1e-300 leaves its parameter at zero)."""
    size = design.shape[1]
    normal = np.zeros((size, size))
    rhs = np.zeros((size, 1))
    for i in range(design.shape[0]):
        w = weights[i]
        if w == 0.0:
            continue
        for a in range(size):
            wa = w * design[i, a]
            for b in range(a, size):
                normal[a, b] += wa * design[i, b]
            rhs[a, 0] += wa * target[i]
    for a in range(size):
        for b in range(a):
            normal[a, b] = normal[b, a]
    for a in range(size):
        for b in range(size):
            normal[a, b] += prior[a, b]
            rhs[a, 0] += prior[a, b] * prior_mean[b]
    solution, _ = _eliminate(normal, rhs, 1e-300)
    return solution[:, 0].copy()


@njit(cache=True, nogil=True, error_model="numpy")
def _eliminate(a, b, tiny):
    """``a @ x = b`` ((n, n), (n, m); both overwritten) by Gaussian elimination with partial
    pivoting: ``(x, regular)``. A pivot of magnitude below ``tiny`` leaves its rows of ``x``
    at zero and makes ``regular`` False."""
    n, m = a.shape[0], b.shape[1]
    regular = True
    for col in range(n):
        pivot = col
        for row in range(col + 1, n):
            if abs(a[row, col]) > abs(a[pivot, col]):
                pivot = row
        for k in range(n):
            a[col, k], a[pivot, k] = a[pivot, k], a[col, k]
        for k in range(m):
            b[col, k], b[pivot, k] = b[pivot, k], b[col, k]
        if abs(a[col, col]) < tiny:
            regular = False
            continue
        for row in range(col + 1, n):
            factor = a[row, col] / a[col, col]
            for k in range(col, n):
                a[row, k] -= factor * a[col, k]
            for k in range(m):
                b[row, k] -= factor * b[col, k]
    x = np.zeros((n, m))
    for col in range(n - 1, -1, -1):
        if abs(a[col, col]) < tiny:
            continue
        for k in range(m):
            total = b[col, k]
            for j in range(col + 1, n):
                total -= a[col, j] * x[j, k]
            x[col, k] = total / a[col, col]
    return x, regular


@njit(cache=True, nogil=True, error_model="numpy")
def _linear_solve(matrix, rhs):
    """``matrix @ x = rhs`` ((n, n), (n, m)) as LAPACK's ``gesv`` (``np.linalg.solve``) up to
    rounding, without its call overhead on a 6x6 system (``_eliminate``): ``(x, True)``, or
    ``(x, False)`` on an exactly zero pivot (a singular matrix, where ``gesv`` fails)."""
    return _eliminate(matrix.copy(), rhs.astype(np.float64), 5e-324)


@njit(cache=True, nogil=True, error_model="numpy")
def _fit_rounds(image, ring, constants, points_per_circle, noise_var_px2, tuning):
    """Steps 1-3 of the module doc (compiled: a few microseconds a round) on a template's
    ``RingEdges``, with ``FitConstants`` and the ``FitTuning``. Returns shift (2,), range
    delta (m), stretch (2,), the moved edges (N, 2), the design matrix of the last round,
    residuals, weights, curvatures, peaks, polarities and the rounds run."""
    edges, normals, per_range, centre = ring
    positions, lo, hi, fit_matrix, nuisance, _, gain_sectors, _ = constants
    model_px, tukey_c, stretch_prior, tolerance_px, max_rounds = tuning
    count = edges.shape[0]
    edges = edges.copy()
    shift = np.zeros(2)
    stretch = np.zeros(2)
    width = 0.0
    range_delta = 0.0
    size = 5 + nuisance.shape[1]
    design = np.zeros((count, size))
    design[:, 5:] = nuisance
    weights = np.zeros(count)
    residual = np.zeros(count)
    curvature = np.zeros(count)
    peak = np.zeros(count)
    polarity = np.ones(2)
    rounds = 0
    while rounds < max_rounds:
        rounds += 1
        for i in range(count):
            rx = edges[i, 0] - centre[0] - shift[0]
            ry = edges[i, 1] - centre[1] - shift[1]
            nx, ny = normals[i, 0], normals[i, 1]
            design[i, 0] = nx
            design[i, 1] = ny
            design[i, 2] = (per_range[i, 0] * nx + per_range[i, 1] * ny) * 1e-3   # per mm
            design[i, 3] = rx * nx - ry * ny
            design[i, 4] = ry * nx + rx * ny
        offset, round_curvature, round_peak, valid, round_polarity = _edge_offsets(
            image, edges, normals, positions, lo, hi, points_per_circle, fit_matrix)
        base = _point_weights(round_curvature, valid, noise_var_px2, points_per_circle,
                              gain_sectors, model_px)
        n_valid = 0
        base_total = 0.0
        for i in range(count):
            if valid[i]:
                n_valid += 1
                base_total += base[i]
        if base_total <= 0 or n_valid < 12:
            break                  # the last good round's weights, residuals and peaks stand
        curvature, peak, polarity = round_curvature, round_peak, round_polarity
        # a circle much weaker than the other (``WEAK_CIRCLE_RATIO``): its weights in the
        # solve by q² (not in the outlier test, which judges each point by its own
        # variance), the total width held by a prior of WIDTH_PRIOR_PX q / (1 - q)
        weak, q = _weak_circle(peak, valid, points_per_circle)
        trust = np.ones(count)
        width_precision = 0.0
        if weak >= 0:
            trust[weak * points_per_circle:(weak + 1) * points_per_circle] = q * q
            width_precision = 1e12 if q <= 1e-6 else \
                min(((1.0 - q) / (q * WIDTH_PRIOR_PX)) ** 2, 1e12)
        mean_base = base_total / n_valid
        robust = base * trust
        prior = np.zeros((size, size))
        prior_mean = np.zeros(size)
        prior_mean[3] = -stretch[0]                # the total stretch is pulled to zero
        prior_mean[4] = -stretch[1]
        if size > 5:
            prior_mean[5] = -width                 # and so is the total width
        params = np.zeros(size)
        normalized = np.empty(n_valid)
        for _ in range(2):                         # iteratively re-weighted (Tukey)
            params = _solve(design, offset, robust, prior, prior_mean)
            n = 0
            for i in range(count):
                fitted = 0.0
                for k in range(size):
                    fitted += design[i, k] * params[k]
                residual[i] = offset[i] - fitted
                if valid[i]:
                    normalized[n] = abs(residual[i]) * math.sqrt(base[i] / mean_base)
                    n += 1
            scale = 1.4826 * median(normalized) + 1e-6
            inliers = 0
            spread = 0.0
            for i in range(count):
                u = residual[i] * math.sqrt(base[i] / mean_base) / (tukey_c * scale)
                tukey = base[i] * (1 - u * u) ** 2 if abs(u) < 1 else 0.0
                robust[i] = tukey * trust[i]
                if tukey > 0:
                    inliers += 1
                    spread += tukey * residual[i] ** 2
            s2 = spread / inliers if inliers else 0.0
            prior[3, 3] = prior[4, 4] = s2 / stretch_prior**2
            if size > 5:
                prior[5, 5] = s2 * width_precision        # the width: the first nuisance
        weights = robust
        for i in range(count):
            rx = edges[i, 0] - centre[0] - shift[0]
            ry = edges[i, 1] - centre[1] - shift[1]
            along = 0.0                           # the nuisance's move along the normal
            for k in range(5, size):
                along += design[i, k] * params[k]
            edges[i, 0] += params[0] + params[2] * 1e-3 * per_range[i, 0] + \
                params[3] * rx + params[4] * ry + along * normals[i, 0]
            edges[i, 1] += params[1] + params[2] * 1e-3 * per_range[i, 1] + \
                params[4] * rx - params[3] * ry + along * normals[i, 1]
        shift[0] += params[0]
        shift[1] += params[1]
        if size > 5:
            width += params[5]
        range_delta += params[2] * 1e-3
        stretch[0] += params[3]
        stretch[1] += params[4]
        if math.hypot(params[0], params[1]) < tolerance_px:
            break
    return (shift, range_delta, stretch, edges, design, residual, weights, curvature, peak,
            polarity, rounds)


@njit(cache=True, nogil=True, error_model="numpy")
def _weak_circle(peak, valid, points_per_circle):
    """The circle whose median step is below ``WEAK_CIRCLE_RATIO`` of the other's (0 inner,
    1 outer; -1 for none) and ``q``, its median step over ``WEAK_CIRCLE_RATIO`` times the
    other's (0 for a circle without a valid point; 1 for none)."""
    steps = np.zeros(2)
    values = np.empty(points_per_circle)
    for circle in range(2):
        n = 0
        for k in range(points_per_circle):
            j = circle * points_per_circle + k
            if valid[j]:
                values[n] = peak[j]
                n += 1
        steps[circle] = max(median(values[:n]), 0.0) if n else 0.0
    weak = 0 if steps[0] < steps[1] else 1
    strong_step = steps[1 - weak]
    if strong_step <= 0.0 or steps[weak] >= WEAK_CIRCLE_RATIO * strong_step:
        return -1, 1.0
    return weak, steps[weak] / (WEAK_CIRCLE_RATIO * strong_step)


@lru_cache(maxsize=8)
def _nuisance_columns(points_per_circle: int) -> np.ndarray:
    """(2K, 1) nuisance column of the design: the ring's width (the inner and outer edges
    moving apart along their normals: +1 on the inner circle, -1 on the outer); read-only."""
    columns = np.repeat([1.0, -1.0], points_per_circle)[:, None]
    columns.flags.writeable = False
    return columns


@njit(cache=True, nogil=True, error_model="numpy")
def _point_weights(curvature, valid, noise_var_px2, points_per_circle, sectors, model_px):
    """Inverse variance of each point's offset ``t_i`` (1/px², 0 where not valid).

    ``Var(t_i) = noise_var_px2 / C_i² + MODEL_PX² · max(G_i² / C_i², 1)``: the white noise
    propagated through the parabola vertex (``noise_var_px2`` the noise variance of the
    vertex of a unit-curvature peak), plus the vertex's model error, in px, relative to the
    illumination of the point's sector: ``G_i`` the (lower) median curvature of the point's
    circle in its angular sector (``GAIN_SECTORS`` at most). An illumination gain scales a
    whole sector's curvatures and leaves the model error alone, while a point whose step is
    weaker than its sector's (half hidden by dust, a cable, an arm's edge) is less
    trustworthy."""
    per_sector = points_per_circle // sectors
    weights = np.zeros(curvature.size)
    magnitudes = np.empty(per_sector)
    for circle in range(2):
        for sector in range(sectors):
            start = circle * points_per_circle + sector * per_sector
            count = 0
            for i in range(start, start + per_sector):
                if valid[i]:
                    magnitudes[count] = abs(curvature[i])
                    count += 1
            gain = select_kth(magnitudes[:count].copy(), (count - 1) // 2) if count else 0.0
            for i in range(start, start + per_sector):
                if valid[i]:
                    c2 = curvature[i] * curvature[i]
                    variance = noise_var_px2 / c2 + model_px**2 * max(gain * gain / c2, 1.0)
                    weights[i] = 1.0 / variance
    return weights


class FitConstants(NamedTuple):
    """What ``fit_edges`` takes besides the image, the template and the noise, for a
    detector configuration (``fit_constants``): one record across the compiled boundary."""

    positions: np.ndarray        # (P,) the stencil's distinct sample offsets along a normal
    lo: np.ndarray               # each stencil offset's outer sample index
    hi: np.ndarray               # and its inner one
    fit_matrix: np.ndarray       # the parabola's fit matrix
    nuisance: np.ndarray         # (2K, n) the nuisance columns
    offset_gain: float           # the offsets' white-noise gain
    gain_sectors: int            # sectors of the illumination gain per circle
    jackknife_sectors: int       # sectors of the covariance's jackknife per circle


class RingEdges(NamedTuple):
    """A template's edges for the fit, every position in the crop's coordinates."""

    edges: np.ndarray            # (2K, 2) edge points, inner circle then outer
    normals: np.ndarray          # (2K, 2) unit edge normals towards the centre
    per_range: np.ndarray        # (2K, 2) motion per metre along the ray
    centre: np.ndarray           # (2,) the ring centre's projection


class FitTuning(NamedTuple):
    """The fit's fixed constants (``MODEL_PX``, ``TUKEY_C``, ``STRETCH_PRIOR``,
    ``TOLERANCE_PX``, ``MAX_ROUNDS``), grouped for ``_fit_rounds``."""

    model_px: float
    tukey_c: float
    stretch_prior: float
    tolerance_px: float
    max_rounds: int


@lru_cache(maxsize=16)
def fit_constants(edge_offset_px: float, presmooth_sigma_px: float,
                  points_per_circle: int) -> FitConstants:
    """What ``fit_edges`` takes besides the image, the template and the noise, for a
    detector configuration: the stencil's sample positions and step indices
    (``_stencil_samples``), the parabola's fit matrix, the nuisance columns, the
    offsets' white-noise gain (``_offset_noise_gain``), the gain sectors and the
    jackknife's sectors."""
    positions, lo, hi = _stencil_samples(round(float(edge_offset_px), 6))
    gain = _offset_noise_gain(round(float(edge_offset_px), 4), round(float(presmooth_sigma_px), 4))
    return FitConstants(positions, lo, hi, _FIT_MATRIX, _nuisance_columns(points_per_circle),
                        gain, sector_count(points_per_circle, GAIN_SECTORS),
                        _jackknife_sectors(points_per_circle))


def _jackknife_sectors(points_per_circle: int) -> int:
    """Sectors per circle of the covariance's jackknife: ``JACKKNIFE_SECTORS``, or 2 where
    they do not divide the circle."""
    return JACKKNIFE_SECTORS if points_per_circle % JACKKNIFE_SECTORS == 0 else 2


@njit(cache=True, nogil=True, error_model="numpy")
def fit_edges(image, ring, points_per_circle, noise_dn, constants):
    """Fit the template's edges to ``image`` (module doc) in one compiled call: the fit's
    rounds (``_fit_rounds``), its two covariances (``_calibrated_covariance``) and its
    summary (``_fit_summary``).

    ``image`` the (pre-smoothed) crop, every position in its coordinates; ``ring`` the
    template's ``RingEdges`` there; ``noise_dn`` the robust noise sigma of the raw image
    around the ring; ``constants`` is ``fit_constants(...)`` (``FitConstants``).

    Returns, in order:
    shift (2,) : total image shift of the template's centre (px).
    range delta : total move along the camera ray (m).
    stretch (2,) : zero-trace stretch parameters (dimensionless).
    edges (2K, 2) : the fitted edge positions (the moved template).
    residuals (2K,) : each point's measured edge offset from the fitted edge (px).
    weights (2K,) : final weights (0 for points without a peak or rejected as outliers).
    peaks (2K,) : each point's peak step (DN, signed by its circle's polarity).
    polarity (2,) : sign of each circle's step (+1 brighter outside).
    rounds : rounds of sampling run.
    cov (2, 2) : covariance of the centre (px²).
    template cov (2, 2) : the same with the arcs' scatter scaled by
        ``TEMPLATE_SCATTER_GAIN`` instead of ``SCATTER_GAIN``: the covariance of eq. 3's
        centre on the fitted template, before its disagreement with the fit's centre.
    support (2,) : fraction of each circle's points with a clear edge of the circle's
        polarity within the stencil and a residual inside the biweight.
    step (2,) : median step amplitude of each circle's supported points (DN of the crop).
    width : median half-width of the inliers' step peaks, ``h sqrt(peak / |C|)`` (px):
        1.0-1.15 px for an edge in focus after the pre-smoothing, 1.6-2.1 px under the
        ``blur`` preset (1.5 px defocus and 4 px of motion).
    noise cov (2, 2) : the part of both covariances that is the white noise's propagation
        (calibrated, no floor); the rest is the misfit the image shows.
        ``detect.with_model_error`` adds the model floor to the noise in quadrature and
        bounds the misfit from below with it."""
    offset_gain, jackknife_sectors = constants.offset_gain, constants.jackknife_sectors
    noise_var_px2 = _H**2 * offset_gain * max(noise_dn, QUANTIZATION_DN) ** 2
    (shift, range_delta, stretch, moved, design, residual, weights, curvature, peak, polarity,
     rounds) = _fit_rounds(image, ring, constants, points_per_circle, noise_var_px2,
                           FitTuning(MODEL_PX, TUKEY_C, STRETCH_PRIOR, TOLERANCE_PX,
                                     MAX_ROUNDS))
    cov, template_cov, noise_cov = _calibrated_covariance(design, residual, weights, curvature,
                                                          _H**2 * offset_gain * noise_dn**2,
                                                          jackknife_sectors)
    light = _added_light_covariance(design, weights, curvature, peak, points_per_circle,
                                    constants.gain_sectors)
    cov = cov + light
    template_cov = template_cov + light
    support, step, width = _fit_summary(peak, curvature, weights, points_per_circle)
    return (shift, range_delta, stretch, moved, residual, weights, peak, polarity, rounds, cov,
            template_cov, support, step, width, noise_cov)


@njit(cache=True, nogil=True, error_model="numpy")
def _fit_summary(peak, curvature, weights, points_per_circle):
    """``fit_edges``' ``support`` (each circle's fraction of inliers, weight > 0),
    ``step_dn`` (each circle's median inlier peak, 0 without inliers) and ``width_px`` (the
    median half-width ``h sqrt(peak / |C|)`` of all the inliers' peaks, inf without)."""
    support = np.zeros(2)
    step = np.zeros(2)
    values = np.empty(points_per_circle)
    widths = np.empty(2 * points_per_circle)
    m = 0
    for circle in range(2):
        n = 0
        for k in range(points_per_circle):
            j = circle * points_per_circle + k
            if weights[j] > 0:
                values[n] = peak[j]
                widths[m] = math.sqrt(peak[j] / abs(curvature[j]))
                n += 1
                m += 1
        support[circle] = n / points_per_circle
        step[circle] = median(values[:n]) if n else 0.0
    width = _H * median(widths[:m]) if m else np.inf
    return support, step, width


@lru_cache(maxsize=8)
def _stencil_samples(edge_offset_px: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The distinct sample offsets along a normal (P,) and, for each stencil offset, the
    indices of its outer (``t - δ``) and inner (``t + δ``) samples: the step
    ``I(p + (t-δ)u) - I(p + (t+δ)u)`` of the module doc."""
    positions = np.unique(np.concatenate([STENCIL_PX - edge_offset_px,
                                          STENCIL_PX + edge_offset_px]))
    lo = np.searchsorted(positions, STENCIL_PX - edge_offset_px)
    hi = np.searchsorted(positions, STENCIL_PX + edge_offset_px)
    for array in (positions, lo, hi):
        array.flags.writeable = False
    return positions, lo, hi


def _covariance(design, residual, weights, curvature, noise_dn, edge_offset_px,
                presmooth_sigma_px) -> tuple[np.ndarray, np.ndarray]:
    """Covariance of the shift (see module doc), px², with the arcs' scatter scaled by
    ``SCATTER_GAIN`` (the fit's centre) and by ``TEMPLATE_SCATTER_GAIN`` (eq. 3's):
    ``(cov_fit, cov_template)``: the sums over the points (the fit's normal matrix, the
    jackknife's groups, the noise propagation) are ``_covariance_terms``, the calibration
    and the choice of the two estimates ``_calibrated_covariance`` (both compiled)."""
    gain = _offset_noise_gain(round(float(edge_offset_px), 4), round(float(presmooth_sigma_px), 4))
    cov, template_cov, _ = _calibrated_covariance(design, residual, weights, curvature,
                                                  _H**2 * gain * float(noise_dn) ** 2,
                                                  _jackknife_sectors(len(residual) // 2))
    return cov, template_cov


@njit(cache=True, nogil=True, error_model="numpy")
def _calibrated_covariance(design, residual, weights, curvature, noise_var_px2, sectors):
    """``_covariance`` given a unit-curvature vertex's white-noise variance
    (``noise_var_px2``) and the jackknife's sectors per circle: ``(cov_fit,
    cov_template, cov_noise)``, the last the white-noise propagation alone (calibrated by
    ``NOISE_GAIN``, symmetrized, no floor: the part of the image's covariance that is the
    sensor's noise, not a misfit); infinite where the fit has no weight or a singular
    normal matrix."""
    if weights.sum() <= 0:
        return np.full((2, 2), np.inf), np.full((2, 2), np.inf), np.full((2, 2), np.inf)
    try:
        scatter, noise = _covariance_terms(design, residual, weights, curvature, noise_var_px2,
                                           sectors)
    except Exception:                      # noqa: BLE001 - a singular H or H - H_g
        return np.full((2, 2), np.inf), np.full((2, 2), np.inf), np.full((2, 2), np.inf)
    half = sectors // 2
    scatter = (half - 1) / half * scatter
    noise = noise * NOISE_GAIN
    return (_larger_estimate(SCATTER_GAIN * scatter, noise),
            _larger_estimate(TEMPLATE_SCATTER_GAIN * scatter, noise),
            0.5 * (noise + noise.T))


@njit(cache=True, nogil=True, error_model="numpy")
def _larger_estimate(jackknife, noise):
    """The estimate of larger trace, symmetrized, with the floor ``FLOOR_PX`` per axis."""
    cov = jackknife if np.trace(jackknife) >= np.trace(noise) else noise
    return 0.5 * (cov + cov.T) + FLOOR_PX**2 * np.eye(2)


@njit(cache=True, nogil=True, error_model="numpy")
def _covariance_terms(design, residual, weights, curvature, noise_var_px2, sectors):
    """The two uncalibrated estimates of ``_covariance`` (2, 2 each): the scatter
    ``Σ_g (s_g - s̄)(s_g - s̄)ᵀ`` of the shifts of a delete-a-group jackknife of the fit, a
    group being two opposite sectors of the ring (both circles; ``sectors`` contiguous
    sectors per circle, group ``g`` the sectors ``g`` and ``g + sectors/2``), each by one
    Newton step from the fit ``-(H - H_g)⁻¹ b_g``; and white noise propagated through the
    fit, ``(H⁻¹ BᵀB H⁻¹)[:2, :2]`` with ``B_i = w_i sqrt(Var t_i) a_i``,
    ``Var(t_i) = noise_var_px2 / C_i²``. ``H = AᵀWA`` the fit's normal matrix. Raises
    ``LinAlgError`` where ``H`` or a group's ``H - H_g`` is singular.

    A local misfit (a shadow line, a glare lobe, a cable) moves the centre when its group
    is left out; a misfit symmetric about the centre (a blur's smear), which does not pull
    the centre, leaves with its opposite half and does not count."""
    count, size = design.shape
    points = count // 2
    per_sector = points // sectors
    half = sectors // 2
    hessian = np.zeros((size, size))
    noise_outer = np.zeros((size, size))
    group_hessian = np.zeros((half, size, size))
    group_score = np.zeros((half, size))
    for i in range(count):
        w = weights[i]
        if w == 0.0:
            continue
        g = ((i % points) // per_sector) % half
        wr = w * residual[i]
        b2 = w * w * noise_var_px2 / (curvature[i] * curvature[i]) if w > 0 else 0.0
        for a in range(size):
            wa = w * design[i, a]
            group_score[g, a] += wr * design[i, a]
            for b in range(size):
                term = wa * design[i, b]
                hessian[a, b] += term
                group_hessian[g, a, b] += term
                noise_outer[a, b] += b2 * design[i, a] * design[i, b]
    inverse, regular = _linear_solve(hessian, np.eye(size))
    if not regular:
        raise np.linalg.LinAlgError("singular normal matrix")
    shifts = np.zeros((half, 2))
    for g in range(half if half > 1 else 0):      # one group: no scatter (H - H_g = 0)
        solution, regular = _linear_solve(hessian - group_hessian[g],
                                          group_score[g].copy().reshape(size, 1))
        if not regular:
            raise np.linalg.LinAlgError("singular normal matrix without a group")
        shifts[g, 0] = -solution[0, 0]
        shifts[g, 1] = -solution[1, 0]
    mean_x = mean_y = 0.0
    for g in range(half):
        mean_x += shifts[g, 0]
        mean_y += shifts[g, 1]
    mean_x /= half
    mean_y /= half
    scatter = np.zeros((2, 2))
    for g in range(half):
        dx, dy = shifts[g, 0] - mean_x, shifts[g, 1] - mean_y
        scatter[0, 0] += dx * dx
        scatter[0, 1] += dx * dy
        scatter[1, 0] += dy * dx
        scatter[1, 1] += dy * dy
    sandwich = inverse @ noise_outer @ inverse
    return scatter, sandwich[:2, :2].copy()


def warm_up() -> None:
    """Compile the edge fit's functions with the types a detection passes (see
    ``kernels.warm_up``)."""
    image = np.zeros((24, 24))
    points = np.full((4, 2), 10.0)
    grid = np.arange(2.0)
    positions, lo, hi = _stencil_samples(0.75)
    _fit_rounds(image, RingEdges(points, points, points, grid),
                FitConstants(positions, lo, hi, _FIT_MATRIX, _nuisance_columns(2), 1.0, 1, 2),
                2, 1.0, FitTuning(0.03, 4.685, 0.01, 0.005, 1))
    theta = np.arange(8) * (np.pi / 4)
    circle = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    ring = np.concatenate([20.0 + 4.0 * circle, 20.0 + 7.0 * circle])
    constants = fit_constants(0.75, 0.7, 8)
    window = np.random.default_rng(0).normal(100.0, 5.0, (40, 40))
    fit_edges(window, RingEdges(ring, ring, ring, np.full(2, 20.0)), 8, 1.0, constants)
    design = np.random.default_rng(0).normal(size=(24, 6))    # full rank, as is every group
    _covariance_terms(design, np.ones(24), np.ones(24), np.ones(24), 1.0, 4)
    _gain_spread(np.ones(4), np.ones(4), 2, 1.5)
    _added_light_covariance(design, np.ones(24), -np.ones(24), np.ones(24), 12, 4)
    _fit_summary(np.ones(4), -np.ones(4), np.ones(4), 2)
