"""Detection -> vision position (paper §3.2-§3.3, eq. 4): both eyes' ring-centre
covariances (``Detection.cov_px2``) through ``unproject``'s Jacobians (d origin / d pixel,
d direction / d pixel) and the exact Jacobian of the closest-point triangulation
(:func:`triangulation_jacobian`) into the covariance of the vision position. The correction
is ``kinematic - vision``, so the placement inherits it unchanged. The ray gap is evidence
about the pixel covariances: see :func:`gap_inflation`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

from camera_models import triangulate
from epec_ground.uncertainty.statement import UncertaintyError, _sym

#: The ray gap inflates the detection covariance when it exceeds this quantile of what the
#: stated covariances predict (chi-square with 1 degree of freedom at 95 %).
GAP_CHI2_LIMIT = float(stats.chi2.ppf(0.95, 1))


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


@dataclass(frozen=True)
class Triangulation:
    """Closest-point triangulation of two rays with its derivatives.

    ``d_point`` (N, 3, 12) and ``d_gap`` (N, 12) are with respect to the stacked ray
    parameters ``[origin_a, dir_a, origin_b, dir_b]``; ``gap_signed_m`` is the gap along the
    common normal ``n = dir_a x dir_b / |.|`` (its absolute value is the ray gap).
    """

    point_m: np.ndarray
    gap_signed_m: np.ndarray
    d_point: np.ndarray
    d_gap: np.ndarray


def triangulation_jacobian(origin_a, dir_a, origin_b, dir_b) -> Triangulation:
    """The triangulated point (eq. 4, :func:`camera_models.triangulate`) and its exact
    Jacobian, vectorized over (N,) ray pairs.

    The distances ``d_a``, ``d_b`` along the rays solve the normal equations
    ``F = [r_a . g, r_b . g] = 0`` with ``g = o_a - o_b + d_a r_a - d_b r_b`` (the gap
    vector). By the implicit function theorem ``dd/dx = -M^-1 dF/dx`` with
    ``M = dF/dd = [[r_a.r_a, -r_a.r_b], [r_a.r_b, -r_b.r_b]]``; the point is
    ``(o_a + d_a r_a + o_b + d_b r_b) / 2`` and the signed gap ``n . g``, whose derivative
    is ``n . dg`` (``dn`` is normal to ``n``, and ``g`` is parallel to it). The distances
    come back from the triangulated midpoint: ``d_a = r_a . (p - o_a) / r_a . r_a``.
    """
    o_a, r_a, o_b, r_b = (np.atleast_2d(np.asarray(x, dtype=float))
                          for x in (origin_a, dir_a, origin_b, dir_b))
    o_a, r_a, o_b, r_b = np.broadcast_arrays(o_a, r_a, o_b, r_b)
    point, _gap, valid = triangulate(o_a, r_a, o_b, r_b, return_valid=True)
    if not np.all(valid):
        raise UncertaintyError("rays do not intersect in front of both cameras")
    dot = lambda x, y: np.einsum("ni,ni->n", x, y)  # noqa: E731
    aa, ab, bb = dot(r_a, r_a), dot(r_a, r_b), dot(r_b, r_b)
    d_a = dot(r_a, point - o_a) / aa
    d_b = dot(r_b, point - o_b) / bb
    g = o_a - o_b + d_a[:, None] * r_a - d_b[:, None] * r_b
    n = len(d_a)
    eye = np.broadcast_to(np.eye(3), (n, 3, 3))
    # dF/dx, x = [o_a, r_a, o_b, r_b]: (N, 2, 12)
    d_f = np.zeros((n, 2, 12))
    d_f[:, 0, 0:3], d_f[:, 1, 0:3] = r_a, r_b
    d_f[:, 0, 6:9], d_f[:, 1, 6:9] = -r_a, -r_b
    d_f[:, 0, 3:6] = g + d_a[:, None] * r_a
    d_f[:, 1, 3:6] = d_a[:, None] * r_b
    d_f[:, 0, 9:12] = -d_b[:, None] * r_a
    d_f[:, 1, 9:12] = g - d_b[:, None] * r_b
    m = np.stack([np.stack([aa, -ab], -1), np.stack([ab, -bb], -1)], -2)
    d_dist = -np.linalg.solve(m, d_f)                      # (N, 2, 12)
    # d(closest_a), d(closest_b): (N, 3, 12)
    d_pa = np.zeros((n, 3, 12))
    d_pa[:, :, 0:3] = eye
    d_pa[:, :, 3:6] = d_a[:, None, None] * eye
    d_pa += r_a[:, :, None] * d_dist[:, None, 0, :]
    d_pb = np.zeros((n, 3, 12))
    d_pb[:, :, 6:9] = eye
    d_pb[:, :, 9:12] = d_b[:, None, None] * eye
    d_pb += r_b[:, :, None] * d_dist[:, None, 1, :]
    normal = np.cross(r_a, r_b)
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    return Triangulation(point_m=point, gap_signed_m=dot(normal, g),
                         d_point=0.5 * (d_pa + d_pb),
                         d_gap=np.einsum("ni,nij->nj", normal, d_pa - d_pb))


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
    (``unproject(..., jacobian=True)`` and :func:`triangulation_jacobian`); the two eyes'
    detections are independent. ``gap_var_model_m2`` is the part of the signed ray gap's
    variance the camera models' own uncertainty explains (see :func:`gap_inflation`).
    """
    cov_l, cov_r = _as_cov2(left_cov_px2), _as_cov2(right_cov_px2)
    o_l, d_l, do_l, dd_l = left_model.unproject(np.reshape(left_px, (1, 2)), jacobian=True)
    o_r, d_r, do_r, dd_r = right_model.unproject(np.reshape(right_px, (1, 2)), jacobian=True)
    tri = triangulation_jacobian(o_l, d_l, o_r, d_r)
    ray_l = np.concatenate([do_l[0], dd_l[0]], axis=0)     # (6, 2)
    ray_r = np.concatenate([do_r[0], dd_r[0]], axis=0)
    j_l = tri.d_point[0][:, 0:6] @ ray_l                    # (3, 2)
    j_r = tri.d_point[0][:, 6:12] @ ray_r
    g_l = tri.d_gap[0][0:6] @ ray_l                         # (2,)
    g_r = tri.d_gap[0][6:12] @ ray_r
    cov = j_l @ cov_l @ j_l.T + j_r @ cov_r @ j_r.T
    if not np.all(np.isfinite(cov)):
        raise UncertaintyError("vision covariance is not finite (ray without a Jacobian)")
    gap_var = float(g_l @ cov_l @ g_l + g_r @ cov_r @ g_r)
    gap = float(tri.gap_signed_m[0])
    k = gap_inflation(gap, gap_var, gap_var_model_m2)
    return VisionUncertainty(point_m=tri.point_m[0], cov_px_m2=_sym(cov), cov_m2=_sym(k * cov),
                             gap_signed_m=gap, gap_sigma_m=float(np.sqrt(gap_var)),
                             inflation=k)
