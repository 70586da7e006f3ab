"""Detection -> vision position (paper §3.2-§3.3, eq. 4): both eyes' ring-centre
covariances (``Detection.cov_px2``) through ``unproject``'s Jacobians (d origin / d pixel,
d direction / d pixel) and the exact Jacobian of the closest-point triangulation
(``camera_models.triangulate_pixels(..., jacobian=True)``) into the covariance of the
vision position. The correction is ``kinematic - vision``, so the placement inherits it
unchanged. The ray gap is evidence about the pixel covariances: see :func:`gap_inflation`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from camera_models import PixelTriangulation, triangulate_pixels
from epec_ground.base.chisquare import chi2_quantile
from epec_ground.uncertainty.statement import UncertaintyError, _sym

#: The ray gap inflates the detection covariance when it exceeds this quantile of what the
#: stated covariances predict (chi-square with 1 degree of freedom at 95 %).
GAP_CHI2_LIMIT = chi2_quantile(0.95, 1)


def _as_cov2(cov_px2, sigma_px=None) -> np.ndarray:
    if cov_px2 is None and sigma_px is not None:
        cov_px2 = np.diag(np.asarray(sigma_px, dtype=float).reshape(2) ** 2)
    if cov_px2 is None:
        raise UncertaintyError("detection has no pixel covariance (cov_px2 / sigma_px)")
    cov = np.asarray(cov_px2, dtype=float).reshape(2, 2)
    if not np.all(np.isfinite(cov)):
        raise UncertaintyError("detection pixel covariance is not finite")
    return 0.5 * (cov + cov.T)


def detection_cov_px2(det) -> np.ndarray:
    """The (2, 2) pixel covariance of a ``Detection``'s centre (``cov_px2``, else
    ``diag(sigma_px**2)``); raises :class:`UncertaintyError` when it has neither."""
    return _as_cov2(getattr(det, "cov_px2", None), getattr(det, "sigma_px", None))


def triangulated_pixels(left_model, right_model, left_px, right_px) -> PixelTriangulation:
    """One pixel pair through ``camera_models.triangulate_pixels(..., jacobian=True)``: the
    point, its signed ray gap and their derivatives with respect to each eye's pixel.
    Raises :class:`UncertaintyError` when the rays do not meet in front of both cameras."""
    tri = triangulate_pixels(left_model, right_model, np.reshape(left_px, (1, 2)),
                             np.reshape(right_px, (1, 2)), jacobian=True)
    if not np.all(tri.valid):
        raise UncertaintyError("rays do not intersect in front of both cameras")
    return tri


@dataclass(frozen=True)
class VisionUncertainty:
    """Covariance of a vision position from the two eyes' pixel covariances.

    ``cov_px_m2`` is the pixel covariances propagated (eq. 4 linearized); ``cov_m2`` the same
    times ``inflation`` (>= 1, :func:`gap_inflation`). ``gap_sigma_m`` is the 1-sigma of the
    signed ray gap the pixel covariances predict.
    """

    point_m: np.ndarray
    cov_px_m2: np.ndarray
    cov_m2: np.ndarray
    gap_signed_m: float
    gap_sigma_m: float
    inflation: float


def gap_inflation(gap_signed_m: float, gap_var_detection_m2: float,
                  gap_var_model_m2: float = 0.0, limit: float = GAP_CHI2_LIMIT) -> float:
    """Factor (>= 1) on the detection covariance that the observed ray gap calls for.

    Rule: the signed gap ``s`` is predicted with variance ``v_det + v_model`` (the pixel
    covariances through the gap's Jacobian, plus the camera-parameter prior through the
    gap's sensitivity — a systematic epipolar error is not a detection problem). When
    ``s^2`` exceeds ``limit`` (chi-square-1 at 95 %) times that, the excess ``s^2 - v_model``
    is laid on the detections: the factor is the smallest ``k`` with
    ``s^2 <= limit (k v_det + v_model)``, i.e. the inflated covariance makes the observed gap
    no more surprising than a 95 % event. Below the limit the factor is 1.
    """
    s2 = float(gap_signed_m) ** 2
    if not gap_var_detection_m2 > 0:
        return 1.0
    k = (s2 / limit - gap_var_model_m2) / gap_var_detection_m2
    return float(max(1.0, k))


def vision_covariance(left_model, right_model, left_px, right_px, left_cov_px2, right_cov_px2,
                      *, gap_var_model_m2: float = 0.0) -> VisionUncertainty:
    """Covariance (3, 3) of the vision position triangulated from two detected centres.

    ``Sigma = J_l C_l J_l^T + J_r C_r J_r^T`` with ``J = d point / d ray . d ray / d pixel``
    (``camera_models.triangulate_pixels(..., jacobian=True)``); the two eyes'
    detections are independent. ``gap_var_model_m2`` is the part of the signed ray gap's
    variance the camera models' own uncertainty explains (see :func:`gap_inflation`).
    """
    cov_l, cov_r = _as_cov2(left_cov_px2), _as_cov2(right_cov_px2)
    tri = triangulated_pixels(left_model, right_model, left_px, right_px)
    j_l, j_r = tri.d_point_d_left_px[0], tri.d_point_d_right_px[0]        # (3, 2)
    g_l, g_r = tri.d_gap_d_left_px[0], tri.d_gap_d_right_px[0]            # (2,)
    cov = j_l @ cov_l @ j_l.T + j_r @ cov_r @ j_r.T
    if not np.all(np.isfinite(cov)):
        raise UncertaintyError("vision covariance is not finite (ray without a Jacobian)")
    gap_var = float(g_l @ cov_l @ g_l + g_r @ cov_r @ g_r)
    gap = float(tri.gap_signed_m[0])
    k = gap_inflation(gap, gap_var, gap_var_model_m2)
    return VisionUncertainty(point_m=tri.point_m[0], cov_px_m2=_sym(cov), cov_m2=_sym(k * cov),
                             gap_signed_m=gap, gap_sigma_m=float(np.sqrt(gap_var)),
                             inflation=k)
