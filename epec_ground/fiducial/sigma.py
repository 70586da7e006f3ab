"""1-sigma of the detected ring centre from the score peak and the image itself (paper §3.2).

The centre is the maximizer of eq. 3, ``S(Δ) = Σ_i f_i(Δ)²`` with ``f_i`` the step across
edge point ``i``. An M-estimator's covariance is the sandwich ``H⁻¹ M H⁻¹`` (Huber 1967):
``H`` the curvature of the score surface at its peak (the quadratic fitted by the
sub-pixel search), ``M`` the covariance of the score's gradient ``g = Σ_i 2 f_i ∇f_i``.
``M`` is estimated from the image: the per-point gradients ``g_i`` are summed over short
arcs of the ring (neighbouring points share pixels, so single points are not independent)
and ``M = Σ_arcs G G^T`` (the arcs' gradients scatter about zero at the peak). Whatever
makes the edge points disagree about the centre shows up in ``g_i``: sensor noise, a
shadow line or glare lobe the edge model does not explain, texture on the face,
interpolation error. A second estimate takes ``M`` from the local noise alone
(``score.noise_sigma_dn`` of the crop, white noise through the pre-smoothing and bilinear
sampling), and the larger of the two is kept, so a region that happens to look consistent
cannot claim more than its noise allows. A floor of ``FLOOR_PX`` per axis is added in
quadrature: what the detector achieves on noise-free renders (model and interpolation
error, docs/benchmarks.md).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from epec_ground.fiducial.score import bilinear

#: Consecutive edge points per arc whose gradients are summed before the scatter (2 px of
#: arc at the smallest ring sizes: longer than the pre-smoothing's correlation length).
ARC_POINTS = 4
#: Per-axis floor (px) added in quadrature: model/interpolation error on clean renders.
FLOOR_PX = 0.003
#: Ratio of the sandwich's arc scatter to the true variance (calibrated on rendered scenes
#: of every preset, see benchmarks/detector.py "sigma z").
SCATTER_GAIN = 1.0
#: Correlation of neighbouring points' noise gradients in the white-noise estimate.
NOISE_GAIN = 1.0


def _gradient_samples(image: np.ndarray, points: np.ndarray,
                      half_step: float = 0.5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bilinear value and central-difference gradient (x, y) of ``image`` at (N, 2) points."""
    x, y = points[:, 0], points[:, 1]
    value = bilinear(image, x, y)
    gx = (bilinear(image, x + half_step, y) - bilinear(image, x - half_step, y)) / (2 * half_step)
    gy = (bilinear(image, x, y + half_step) - bilinear(image, x, y - half_step)) / (2 * half_step)
    return value, gx, gy


def noise_gradient_variance(presmooth_sigma_px: float) -> float:
    """Variance of one axis of the central-difference gradient (h = 0.5 px) of unit white
    noise after Gaussian smoothing of ``presmooth_sigma_px`` and bilinear sampling, per
    unit noise variance (a numerical constant, from the filters' squared norms)."""
    return _gradient_variance(round(float(presmooth_sigma_px), 3))


@lru_cache(maxsize=8)
def _gradient_variance(presmooth_sigma_px: float, size: int = 48) -> float:
    """``noise_gradient_variance`` by simulation-free filter algebra: the impulse response
    of smoothing + sampling + differencing at an average sub-pixel phase."""
    import cv2

    total = 0.0
    phases = (0.0, 0.25, 0.5)
    for phase in phases:
        impulse = np.zeros((size, size), np.float64)
        impulse[size // 2, size // 2] = 1.0
        if presmooth_sigma_px > 0:
            impulse = cv2.GaussianBlur(impulse, (0, 0), presmooth_sigma_px)
        # gradient at every pixel position + phase: its response to the impulse is the
        # filter; the variance of white noise through it is the filter's squared norm
        xs, ys = np.meshgrid(np.arange(8, size - 8, dtype=float) + phase,
                             np.arange(8, size - 8, dtype=float) + phase)
        _, gx, _ = _gradient_samples(impulse, np.stack([xs.ravel(), ys.ravel()], axis=1))
        total += float(np.sum(gx * gx))
    return total / len(phases)


def centre_covariance(roi_image: np.ndarray, outer_px: np.ndarray, inner_px: np.ndarray,
                      hessian: np.ndarray, noise_dn: float,
                      presmooth_sigma_px: float) -> np.ndarray:
    """(2, 2) covariance (px²) of the detected centre, see module doc.

    ``roi_image`` the (smoothed) crop the search scored, ``outer_px``/``inner_px`` (2K, 2)
    the final template's sample points in crop coordinates (inner circle then outer, each
    in angle order), ``hessian`` the score's curvature at the peak (per px²), ``noise_dn``
    the robust noise sigma of the raw image around the ring. Infinite when the peak is not
    a maximum."""
    hessian = np.asarray(hessian, dtype=float)
    if not np.all(np.isfinite(hessian)) or np.linalg.eigvalsh(hessian)[-1] >= 0:
        return np.full((2, 2), np.inf)
    f_out, gx_out, gy_out = _gradient_samples(roi_image, outer_px)
    f_in, gx_in, gy_in = _gradient_samples(roi_image, inner_px)
    step = f_out - f_in
    grad = 2.0 * step[:, None] * np.stack([gx_out - gx_in, gy_out - gy_in], axis=1)  # (2K, 2)
    count = grad.shape[0]
    arcs = ARC_POINTS if count % ARC_POINTS == 0 else 1
    arc_sums = grad.reshape(2, -1, arcs, 2).sum(axis=2)           # (circle, arc, 2)
    # differences of neighbouring arcs: the noise, without the smooth misfit patterns
    # (a blur, a range error) that scatter the gradients all round but cancel in the sum
    jumps = (arc_sums - np.roll(arc_sums, 1, axis=1)).reshape(-1, 2)
    scatter = SCATTER_GAIN * 0.5 * jumps.T @ jumps
    # white noise alone: each step's gradient is the difference of two points' gradients
    # (1.5 px apart: nearly independent), weighted by 2 f_i; arcs of points sharing pixels
    # add coherently, hence the factor ``arcs``
    gradient_var = noise_gradient_variance(presmooth_sigma_px)
    noise_only = NOISE_GAIN * 4.0 * float(step @ step) * 2.0 * gradient_var * noise_dn**2 * \
        np.eye(2)
    meat = np.where(np.trace(scatter) >= np.trace(noise_only), scatter, noise_only)
    inverse = np.linalg.inv(hessian)
    cov = inverse @ meat @ inverse
    return 0.5 * (cov + cov.T) + FLOOR_PX**2 * np.eye(2)
