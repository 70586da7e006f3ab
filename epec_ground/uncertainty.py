"""Uncertainty of a command: how far from the target the instrument will probably land.

Pure maths on arrays and models (no files). Three sources, each a 3x3 covariance in the
rover frame (metres squared), summed into ``placement_cov_m2`` (SPEC §4):

detection (paper §3.2-§3.3, eq. 4)
    Both eyes' ring-centre covariances (``Detection.cov_px2``) go through ``unproject``'s
    Jacobians (d origin / d pixel, d direction / d pixel) and the exact Jacobian of the
    closest-point triangulation (:func:`triangulation_jacobian`) into the covariance of the
    vision position. The correction is ``kinematic - vision``, so the placement inherits it
    unchanged. The ray gap is evidence about the pixel covariances: see
    :func:`gap_inflation`.

locality (paper §4.2.3, Figure 9)
    With hardware parameters ``delta`` (the error model's arm and camera parameters, prior
    or fitted covariance), the true final position misses the true target by, to first
    order (derivation in :func:`locality_sensitivity`),

        e = [e_arm(q_cmd) - e_arm(q_img)] + [e_tri(designated) - e_tri(vision)]

    ``e_arm(q)`` the hardware-minus-model tool position at joints ``q`` (with gravity sag),
    ``e_tri(p)`` the error of triangulating point ``p`` with the model cameras from the
    hardware's pixels. EPEC cancels what is common to the imaging and the command pose; the
    difference of the two Jacobians is what the move itself brings in. A command from the
    calibration alone (no fresh image) keeps the whole ``e_arm(q_cmd) + e_tri(designated)``.

calibration
    When a calibration is used, its fitted parameter covariance replaces the prior: the same
    propagation is then reported as the ``calibration`` term (and ``locality`` is zero: the
    models no longer carry the prior's error, only the fit's). The term includes the
    calibration's model inadequacy ``Q`` (what its parameters cannot explain, SPEC §8): whole
    for a command from the calibration alone, and for a fused one the part a fresh image
    ``d`` from the command pose does not measure (:func:`_fused_terms`).

given the measured correction
    The correction a single-shot command measured is itself evidence about the hardware:
    the part of the locality error that it predicts is a mean, not a spread
    (:func:`given_correction`). Without a calibration the total is the final error's second
    moment about the target given that correction (its covariance plus its predicted
    mean's outer product), and ``terms_p95_m`` stay each source alone before it; a
    correction that the prior does not explain is not used.

The 95 % radius (:func:`radial_quantile`) is the exact radial quantile of the 3-D Gaussian:
the radius ``r`` with ``P(|x| <= r) = 0.95`` for ``x ~ N(0, cov)`` (:func:`radial_cdf`), not
the chi-square-3 ellipsoid's largest semi-axis (which over-states an elongated covariance by
up to 1.4x: 2.80 sigma against 1.96 sigma for a one-axis error).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, stats

from camera_models import CameraModelError, triangulate
from epec_ground.errors import EpecError

#: Probability of the stated placement radius.
PLACEMENT_PROBABILITY = 0.95
#: Names of the terms, in the order the uplink lists them.
TERMS = ("detection", "locality", "calibration")
#: The ray gap inflates the detection covariance when it exceeds this quantile of what the
#: stated covariances predict (chi-square with 1 degree of freedom at 95 %).
GAP_CHI2_LIMIT = float(stats.chi2.ppf(0.95, 1))
#: A measured correction whose whitened square exceeds this (chi-square-3 at 99.9 %) is not
#: explained by the statement's prior and is not used as evidence (:func:`given_correction`).
CORRECTION_CHI2_LIMIT = float(stats.chi2.ppf(0.999, 3))


class UncertaintyError(EpecError):
    """The uncertainty of a command cannot be computed (missing or non-finite inputs)."""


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


# ---------------------------------------------------------------------------------------------
# Triangulation (paper eq. 4) and its Jacobian
# ---------------------------------------------------------------------------------------------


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


# ---------------------------------------------------------------------------------------------
# Detection -> vision position
# ---------------------------------------------------------------------------------------------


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


def _sym(a: np.ndarray) -> np.ndarray:
    return 0.5 * (a + a.T)


# ---------------------------------------------------------------------------------------------
# Locality: the error model's Jacobians at the imaging and the command pose
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LocalitySensitivity:
    """``d e / d delta`` (3, P) of the final placement error and ``d s / d delta`` (P,) of
    the signed ray gap at the imaging pose, for the error model's P parameters."""

    d_error: np.ndarray
    d_gap: np.ndarray


def _triangulated(left, right, ground_left, ground_right, point_m):
    """Point and signed gap that the ``ground`` cameras triangulate from the pixels where
    ``left``/``right`` see ``point_m``."""
    px_l, _ = left.project(np.reshape(point_m, (1, 3)))
    px_r, _ = right.project(np.reshape(point_m, (1, 3)))
    o_l, d_l = ground_left.unproject(px_l)
    o_r, d_r = ground_right.unproject(px_r)
    tri = triangulation_jacobian(o_l, d_l, o_r, d_r)
    return tri.point_m[0], float(tri.gap_signed_m[0])


def placement_error_function(error_model, delta0, *, tool: str, gravity, designated_m,
                             joints_cmd_rad, joints_img_rad=None, vision_m=None):
    """The exact final placement error of an EPEC command as a function of the hardware
    parameters: ``f(delta) -> (e (3,), signed ray gap at the imaging pose)``.

    Ground models ``error_model.apply(delta0)``, hardware ``error_model.apply(delta)``. With
    ``e_arm(q) = forward_hw(q) - forward_ground(q)`` (both sagged under ``gravity``) and
    ``e_tri(p) = tri_ground(project_hw(p)) - p``, an EPEC command lands at

        designated + (kinematic - vision) + e_arm(q_cmd)
        = target + e_tri(target) - e_arm(q_img) - e_tri(p_img) - noise + e_arm(q_cmd),

    so ``e = e_arm(q_cmd) - e_arm(q_img) + e_tri(designated) - e_tri(vision)`` (the
    ``noise`` is the detection term). Without ``joints_img_rad`` (a command from the
    calibration alone) the imaging terms are absent.
    """
    arm0, left0, right0 = error_model.apply(np.asarray(delta0, dtype=float))
    fresh = joints_img_rad is not None
    q_cmd = np.asarray(joints_cmd_rad, dtype=float)
    q_img = np.asarray(joints_img_rad, dtype=float) if fresh else None
    designated = np.asarray(designated_m, dtype=float).reshape(3)
    vision = np.asarray(vision_m, dtype=float).reshape(3) if fresh else None

    def pos(arm, q):
        return np.asarray(arm.forward(q, tool=tool, gravity=gravity).position, dtype=float)

    base_cmd = pos(arm0, q_cmd)
    base_img = pos(arm0, q_img) if fresh else None

    def error(delta):
        arm, left, right = error_model.apply(np.asarray(delta, dtype=float))
        e = pos(arm, q_cmd) - base_cmd
        e = e + _triangulated(left, right, left0, right0, designated)[0] - designated
        gap = 0.0
        if fresh:
            point, gap = _triangulated(left, right, left0, right0, vision)
            e = e - (pos(arm, q_img) - base_img) - (point - vision)
        return e, gap

    return error


def _camera_columns(error_model, delta0, eye: str) -> tuple[np.ndarray, np.ndarray,
                                                              np.ndarray] | None:
    """Indices of one eye's position (3), rotation (3) and intrinsics (dhs, dhc, dvs, dvc)
    in the error model, or None when it has no such parameters (another model)."""
    try:
        pos = [error_model.index(f"{eye}.position_m[{i}]") for i in range(3)]
        rot = [error_model.index(f"{eye}.rotation_rad[{i}]") for i in range(3)]
        intr = [error_model.index(f"{eye}.{k}") for k in ("d_hs_px", "d_hc_px", "d_vs_px",
                                                          "d_vc_px")]
    except (AttributeError, EpecError):
        return None
    return np.array(pos), np.array(rot), np.array(intr)


def _triangulation_columns(error_model, delta0, ground, points_m):
    """d (point, signed gap) / d delta of triangulating fixed ``points_m`` with the ground
    cameras from the pixels of the cameras at ``delta`` (exact camera Jacobians,
    ``calibration.camera.project_changed``, chained through :func:`triangulation_jacobian`
    and ``unproject``'s Jacobians). Returns [(d_point (3, P), d_gap (P,)) per point] or None
    when the error model has no per-eye camera parameters."""
    from epec_ground.calibration.camera import project_changed

    columns = {eye: _camera_columns(error_model, delta0, eye) for eye in ("left", "right")}
    if any(c is None for c in columns.values()) or not hasattr(error_model, "camera_errors"):
        return None
    size = len(error_model.names)
    out = []
    for point in points_m:
        d_px, px = {}, {}
        for eye in ("left", "right"):
            errs = error_model.camera_errors(delta0, eye)
            proj = project_changed(error_model.cameras[eye], errs.rotation_vector_rad,
                                   errs.position_m, errs.intrinsics_px(),
                                   np.reshape(point, (1, 1, 3)), jacobian=True)
            pos, rot, intr = columns[eye]
            jac = np.zeros((2, size))
            jac[:, pos] = -proj.d_point[0, 0]
            jac[:, rot] = proj.d_rotation[0, 0]
            jac[:, intr] = proj.d_intrinsics[0, 0]
            d_px[eye], px[eye] = jac, proj.pixels[0, 0]
        o_l, d_l, do_l, dd_l = ground[0].unproject(px["left"][None], jacobian=True)
        o_r, d_r, do_r, dd_r = ground[1].unproject(px["right"][None], jacobian=True)
        tri = triangulation_jacobian(o_l, d_l, o_r, d_r)
        ray_l = np.concatenate([do_l[0], dd_l[0]], axis=0)
        ray_r = np.concatenate([do_r[0], dd_r[0]], axis=0)
        d_point = (tri.d_point[0][:, :6] @ ray_l @ d_px["left"]
                   + tri.d_point[0][:, 6:] @ ray_r @ d_px["right"])
        d_gap = (tri.d_gap[0][:6] @ ray_l @ d_px["left"]
                 + tri.d_gap[0][6:] @ ray_r @ d_px["right"])
        out.append((d_point, d_gap))
    return out


def _analytic_sensitivity(error_model, delta0, step, *, tool, gravity, designated_m,
                          joints_cmd_rad, joints_img_rad=None, vision_m=None):
    """:func:`locality_sensitivity` with exact camera columns and central differences of
    the forward kinematics only for the arm's parameters (``arm.*``, ``apply_arm``)."""
    names = error_model.names
    fresh = joints_img_rad is not None
    _, left0, right0 = error_model.apply(delta0)
    points = [np.asarray(designated_m, dtype=float).reshape(3)]
    if fresh:
        points.append(np.asarray(vision_m, dtype=float).reshape(3))
    tri = _triangulation_columns(error_model, delta0, (left0, right0), points)
    if tri is None:
        return None
    d_err = tri[0][0].copy()
    d_gap = np.zeros(len(names))
    if fresh:
        d_err -= tri[1][0]
        d_gap = tri[1][1]
    q_cmd = np.asarray(joints_cmd_rad, dtype=float)
    q_img = np.asarray(joints_img_rad, dtype=float) if fresh else None

    def arm_error(delta):
        arm = error_model.apply_arm(delta)
        e = np.asarray(arm.forward(q_cmd, tool=tool, gravity=gravity).position, dtype=float)
        if fresh:
            e = e - np.asarray(arm.forward(q_img, tool=tool, gravity=gravity).position)
        return e

    for i, name in enumerate(names):
        if not (name.startswith("arm.") and step[i] > 0):
            continue
        dx = np.zeros(len(names))
        dx[i] = step[i]
        d_err[:, i] += (arm_error(delta0 + dx) - arm_error(delta0 - dx)) / (2 * step[i])
    held = np.asarray(step) <= 0
    d_err[:, held], d_gap[held] = 0.0, 0.0
    return LocalitySensitivity(d_error=d_err, d_gap=d_gap)


def locality_sensitivity(error_model, delta0, step, *, differences: bool = False,
                         **pose) -> LocalitySensitivity:
    """Jacobian of :func:`placement_error_function` at ``delta0``; the keyword arguments
    are those of :func:`placement_error_function`.

    For the calibration error model: exact camera columns (the triangulation of the fixed
    designated and vision points through the changed cameras) and central differences of
    the forward kinematics for the arm's parameters (step ``step`` (P,), one sigma: the
    secant over the likely range). ``differences=True``, or a model without per-eye camera
    parameters: central differences of the whole error for every parameter."""
    delta0 = np.asarray(delta0, dtype=float)
    step = np.asarray(step, dtype=float)
    if not differences and hasattr(error_model, "apply_arm"):
        fast = _analytic_sensitivity(error_model, delta0, step, **pose)
        if fast is not None:
            return fast
    error = placement_error_function(error_model, delta0, **pose)
    n = len(delta0)
    d_err, d_gap = np.zeros((3, n)), np.zeros(n)
    for i in range(n):
        if not step[i] > 0:
            continue
        dx = np.zeros(n)
        dx[i] = step[i]
        e_plus, g_plus = error(delta0 + dx)
        e_minus, g_minus = error(delta0 - dx)
        d_err[:, i] = (e_plus - e_minus) / (2 * step[i])
        d_gap[i] = (g_plus - g_minus) / (2 * step[i])
    return LocalitySensitivity(d_error=d_err, d_gap=d_gap)


def parameter_covariance(error_model, calibration_cov=None) -> np.ndarray:
    """The (P, P) parameter covariance: the calibration's fitted one, else the error model's
    prior ``diag(prior_sigma**2)`` over its free parameters (the gauge-held ones are the
    rigid motion of arm and cameras together, which moves the designated target with the
    arm and so does not change the placement)."""
    size = len(error_model.names)
    if calibration_cov is not None:
        cov = np.asarray(calibration_cov, dtype=float)
        if cov.shape != (size, size):
            raise UncertaintyError(f"calibration covariance is {cov.shape}, the error model "
                                   f"has {size} parameters")
        return _sym(cov)
    sigma = np.asarray(error_model.prior_sigma, dtype=float).reshape(size)
    free = np.asarray(getattr(error_model, "free", np.ones(size, bool)), dtype=bool)
    return np.diag(np.where(free, sigma, 0.0) ** 2)


# ---------------------------------------------------------------------------------------------
# The 95 % radius
# ---------------------------------------------------------------------------------------------


def _sphere_nodes(order: int = 48):
    """Gauss-Legendre nodes over one octant of the unit sphere: directions (K, 3) squared
    and weights (K,) summing to 1 (the integrands below are even in every axis)."""
    t, w = np.polynomial.legendre.leggauss(order)
    theta = 0.25 * np.pi * (t + 1.0)          # polar angle in [0, pi/2]
    phi = 0.25 * np.pi * (t + 1.0)            # azimuth in [0, pi/2]
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    weight = np.outer(w, w) * np.sin(th)
    u2 = np.stack([(np.sin(th) * np.cos(ph)) ** 2, (np.sin(th) * np.sin(ph)) ** 2,
                   np.cos(th) ** 2], axis=-1).reshape(-1, 3)
    weight = weight.reshape(-1)
    return u2, weight / weight.sum()


_NODES = _sphere_nodes()


def radial_cdf(cov_m2, radius_m) -> np.ndarray | float:
    """``P(|x| <= radius)`` for ``x ~ N(0, cov)``, exactly (to quadrature precision).

    With ``x = Q diag(sqrt(lambda)) z`` and ``z = t u`` (``t ~ chi_3``, ``u`` uniform on the
    sphere, independent), ``|x| <= r`` iff ``t <= r / sqrt(sum lambda_j u_j^2)``: the
    probability is the chi-3 CDF averaged over directions, a smooth integral over one
    octant (Gauss-Legendre, 48 x 48 nodes).
    """
    lam = np.clip(np.linalg.eigvalsh(_sym(np.asarray(cov_m2, dtype=float))), 0.0, None)
    radius = np.asarray(radius_m, dtype=float)
    scale = np.sqrt(_NODES[0] @ lam)                       # (K,)
    with np.errstate(divide="ignore"):
        t = radius[..., None] / scale
    cdf = stats.chi.cdf(np.where(np.isfinite(t), t, np.inf), 3) @ _NODES[1]
    return float(cdf) if cdf.ndim == 0 else cdf


def radial_quantile(cov_m2, probability: float = PLACEMENT_PROBABILITY) -> float:
    """The radius that holds ``x ~ N(0, cov)`` with ``probability`` (the exact radial
    quantile, :func:`radial_cdf`); bracketed by the chi-square-3 quantile scaled by the
    smallest and the largest eigenvalue."""
    cov = _sym(np.asarray(cov_m2, dtype=float))
    if not np.all(np.isfinite(cov)):
        raise UncertaintyError("placement covariance is not finite")
    lam = np.clip(np.linalg.eigvalsh(cov), 0.0, None)
    if lam.max(initial=0.0) <= 0:
        return 0.0
    q_hi = np.sqrt(lam.max() * stats.chi2.ppf(probability, 3))
    q_lo = np.sqrt(lam.max() * stats.chi2.ppf(probability, 1))   # one axis alone
    def excess(r):
        return radial_cdf(cov, r) - probability

    if excess(q_lo) >= 0:           # one axis holds it all (to quadrature precision)
        return float(q_lo)
    if excess(q_hi) <= 0:           # isotropic
        return float(q_hi)
    return float(optimize.brentq(excess, q_lo, q_hi, xtol=1e-12 * q_hi, rtol=1e-10))


# ---------------------------------------------------------------------------------------------
# The command
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlacementUncertainty:
    """Uncertainty of the true final position of the instrument (SPEC §4 ``uncertainty``)."""

    cov_m2: np.ndarray
    p95_m: float
    terms_cov_m2: Mapping[str, np.ndarray]
    terms_p95_m: Mapping[str, float]
    detection_inflation: float = 1.0
    extra: Mapping[str, float] = field(default_factory=dict)

    @property
    def largest_term(self) -> str:
        return max(TERMS, key=lambda t: self.terms_p95_m[t])

    def to_dict(self) -> dict:
        """The uplink's ``uncertainty`` block (SPEC §4 keys)."""
        return {
            "placement_cov_m2": [[float(v) for v in row] for row in self.cov_m2],
            "placement_p95_m": float(self.p95_m),
            "terms_p95_m": {t: float(self.terms_p95_m[t]) for t in TERMS},
        }


def combine(terms_cov_m2: Mapping[str, np.ndarray], *, detection_inflation: float = 1.0,
            probability: float = PLACEMENT_PROBABILITY,
            given: GivenCorrection | None = None) -> PlacementUncertainty:
    """Sum independent terms (missing ones are zero) and state the 95 % radii.

    With ``given`` (:func:`given_correction`, used), the total is the final error's second
    moment about the target given the measured correction, not the terms' sum; the terms
    stay what each source alone contributes before that evidence (SPEC §4 ``terms_p95_m``),
    so the total can be below one of them."""
    covs = {t: _sym(np.asarray(terms_cov_m2.get(t, np.zeros((3, 3))), dtype=float))
            for t in TERMS}
    total = sum(covs.values())
    extra: dict[str, float] = {}
    if given is not None:
        extra = {"correction_mahalanobis2": given.mahalanobis2,
                 "conditioned": float(given.used),
                 "predicted_error_m": float(np.linalg.norm(given.mean_m))}
        if given.used:
            total = given.second_moment_m2
    return PlacementUncertainty(
        cov_m2=total, p95_m=radial_quantile(total, probability),
        terms_cov_m2=covs, terms_p95_m={t: radial_quantile(c, probability)
                                        for t, c in covs.items()},
        detection_inflation=float(detection_inflation), extra=extra)


def placement_uncertainty(*, left_model=None, right_model=None, left_px=None, right_px=None,
                          left_cov_px2=None, right_cov_px2=None, error_model=None,
                          prior_cov=None, calibration_cov=None, calibration_delta=None,
                          tool: str = "MB",
                          gravity=None, designated_m=None, joints_cmd_rad=None,
                          joints_img_rad=None, vision_m=None, fused: bool = False,
                          conditioned: bool = True, inadequacy_cov_m2=None,
                          inadequacy_length_m: float | None = None,
                          probability: float = PLACEMENT_PROBABILITY) -> PlacementUncertainty:
    """The uncertainty of one command (module docstring).

    Fresh commands give the pixels and covariances of both eyes and ``joints_img_rad``;
    a command from the calibration alone gives neither (detection term zero). A correction
    measured elsewhere without its pixels (``history``, recorded before migration 5)
    gives ``joints_img_rad`` and ``vision_m`` (its detection term is not known and left
    out); one whose record has them is stated as a fresh one from there. Without an
    ``error_model`` the locality term cannot be computed and is zero — callers that have one
    must pass it. ``prior_cov`` (P, P) replaces the error model's own prior (e.g. the
    synthetic rover's exact one); ``calibration_cov`` / ``calibration_delta``: the fitted
    covariance and deltas of the calibration in use (its models are
    ``error_model.apply(delta)``), reported as the ``calibration`` term. ``fused``: the
    command's correction is the fresh one fused with the calibration's prediction
    (:func:`_fused_terms`). ``conditioned`` (default): a command with pixels and no
    calibration is stated given the correction it measured (:func:`given_correction`);
    False gives the prior-predictive sum of the terms (for comparison).
    ``inadequacy_cov_m2`` (3, 3): the calibration's model inadequacy, shared between the
    imaging and the command point ``d`` apart in the fraction ``exp(-d^2 / 2 L^2)``
    (``inadequacy_length_m`` ``L``), added to the ``calibration`` term.
    """
    q = None if inadequacy_cov_m2 is None else _sym(np.asarray(inadequacy_cov_m2, float))
    terms: dict[str, np.ndarray] = {}
    fresh = joints_img_rad is not None and left_px is not None and right_px is not None
    if error_model is not None:
        cov_delta = parameter_covariance(error_model, calibration_cov)
        if prior_cov is not None and calibration_cov is None:
            cov_delta = parameter_covariance(error_model, prior_cov)
        delta0 = (np.zeros(len(error_model.names)) if calibration_delta is None
                  else np.asarray(calibration_delta, dtype=float))
        vision0 = vision_m
        if fresh:
            _, _, vision0 = _vision_point(left_model, right_model, left_px, right_px)
        sens = locality_sensitivity(
            error_model, delta0, np.sqrt(np.clip(np.diag(cov_delta), 0, None)), tool=tool,
            gravity=gravity, designated_m=designated_m, joints_cmd_rad=joints_cmd_rad,
            joints_img_rad=joints_img_rad, vision_m=vision0)
        term = "calibration" if calibration_cov is not None else "locality"
        terms[term] = sens.d_error @ cov_delta @ sens.d_error.T
        if q is not None and calibration_cov is not None and not (fused and fresh):
            terms[term] = terms[term] + q    # nothing measured it: the whole inadequacy
        gap_var_model = float(sens.d_gap @ cov_delta @ sens.d_gap)
    else:
        gap_var_model = 0.0
    inflation = 1.0
    given = None
    if fresh:
        vis = vision_covariance(left_model, right_model, left_px, right_px, left_cov_px2,
                                right_cov_px2, gap_var_model_m2=gap_var_model)
        terms["detection"] = vis.cov_m2
        inflation = vis.inflation
        pose = dict(tool=tool, gravity=gravity, designated_m=designated_m,
                    joints_cmd_rad=joints_cmd_rad)
        if fused and error_model is not None:
            rho = 1.0
            if q is not None and inadequacy_length_m:   # imaging to command pose
                arm0 = error_model.apply(delta0)[0]
                d = float(np.linalg.norm(
                    np.asarray(arm0.forward(joints_cmd_rad, tool=tool, gravity=gravity).position)
                    - np.asarray(arm0.forward(joints_img_rad, tool=tool,
                                              gravity=gravity).position)))
                rho = float(np.exp(-0.5 * (d / inadequacy_length_m) ** 2))
            terms.update(_fused_terms(error_model, delta0, cov_delta, sens, vis.cov_m2,
                                      inadequacy_cov_m2=q, correlation=rho, **pose))
        elif conditioned and error_model is not None and calibration_cov is None:
            given = given_correction(error_model, delta0, cov_delta, sens, vis.cov_m2,
                                     vision_m=vis.point_m, joints_img_rad=joints_img_rad,
                                     **pose)
    return combine(terms, detection_inflation=inflation, probability=probability,
                   given=given)


@dataclass(frozen=True)
class GivenCorrection:
    """The final error of an EPEC command given the correction it measured (see
    :func:`given_correction`): its conditional mean ``mean_m`` (3,) and covariance
    ``cov_m2`` (3, 3), and how probable the measured correction was under the statement's
    prior (``mahalanobis2``, its whitened square; ``used`` False when it was improbable, and
    the statement is then the prior's)."""

    mean_m: np.ndarray
    cov_m2: np.ndarray
    mahalanobis2: float
    used: bool

    @property
    def second_moment_m2(self) -> np.ndarray:
        """``E[e e^T | correction]`` about the target: covariance plus the mean's outer
        product."""
        return _sym(self.cov_m2 + np.outer(self.mean_m, self.mean_m))


def given_correction(error_model, delta0, cov_delta, sens_epec, vision_cov, *, vision_m,
                     joints_img_rad, tool, gravity, designated_m, joints_cmd_rad,
                     limit: float = CORRECTION_CHI2_LIMIT) -> GivenCorrection:
    """The final error of a single-shot EPEC command conditioned on the correction it
    measured (the measured correction is evidence about the hardware, as the ray gap is).

    With hardware ``delta ~ N(0, P)`` about ``delta0`` and the vision noise ``n ~ N(0, R)``,
    the pair sees ``y = vision - kinematic = J delta + n`` (``J = d(e_arm(q_img) +
    e_tri(vision)) / d delta``: the error the correction cancels, :func:`_fused_terms`'s
    ``J_img``) and the command lands ``e = L delta - n`` from the target (``L`` the
    locality Jacobian, :func:`placement_error_function`). Jointly Gaussian, so given ``y``:

        E[e | y]   = (L P J^T - R) S^-1 y,           S = J P J^T + R
        Cov[e | y] = L P L^T + R - (L P J^T - R) S^-1 (L P J^T - R)^T.

    The part of the locality error that the measured correction predicts becomes a mean,
    the rest stays spread; at the target (``L ~ 0``) it is the detection noise, as before.
    A correction the prior does not explain (``y^T S^-1 y`` above ``limit``, chi-square-3 at
    99.9 %) is not used: the model error is then not the prior's, and the statement falls
    back to the prior-predictive sum of the terms.
    """
    _, j_img = _imaged_jacobian(error_model, delta0, cov_delta, sens_epec, tool=tool,
                                gravity=gravity, designated_m=designated_m,
                                joints_cmd_rad=joints_cmd_rad)
    arm0 = error_model.apply(np.asarray(delta0, dtype=float))[0]
    kinematic = np.asarray(arm0.forward(np.asarray(joints_img_rad, dtype=float), tool=tool,
                                        gravity=gravity).position, dtype=float)
    return condition_on_correction(np.asarray(vision_m, dtype=float).reshape(3) - kinematic,
                                   sens_epec.d_error, j_img, cov_delta, vision_cov, limit)


def condition_on_correction(y_m, locality, imaged, cov_delta, vision_cov,
                            limit: float = CORRECTION_CHI2_LIMIT) -> GivenCorrection:
    """The linear-Gaussian conditioning of :func:`given_correction`: ``e = L d - n`` given
    ``y = J d + n``, ``d ~ N(0, cov_delta)``, ``n ~ N(0, vision_cov)``; ``locality`` is
    ``L`` (3, P), ``imaged`` is ``J`` (3, P), ``y_m`` the measured ``vision - kinematic``."""
    y = np.asarray(y_m, dtype=float).reshape(3)
    p = np.asarray(cov_delta, dtype=float)
    r = _sym(np.asarray(vision_cov, dtype=float))
    s = _sym(imaged @ p @ imaged.T + r)
    cross = locality @ p @ imaged.T - r                    # Cov[e, y]
    try:
        s_inv_y = np.linalg.solve(s, y)
        gain = np.linalg.solve(s, cross.T).T               # Cov[e, y] S^-1
    except np.linalg.LinAlgError as exc:
        raise UncertaintyError("the measured correction's covariance is singular") from exc
    prior_cov = _sym(locality @ p @ locality.T + r)
    mahalanobis2 = float(y @ s_inv_y)
    if not np.isfinite(mahalanobis2) or mahalanobis2 > limit:
        return GivenCorrection(np.zeros(3), prior_cov, mahalanobis2, used=False)
    cov = _sym(prior_cov - gain @ cross.T)
    lam, vec = np.linalg.eigh(cov)
    cov = _sym((vec * np.clip(lam, 0.0, None)) @ vec.T)    # rounding below zero
    return GivenCorrection(gain @ y, cov, mahalanobis2, used=True)


def _imaged_jacobian(error_model, delta0, cov_delta, sens_epec, **pose):
    """``(J_alone, J_img)``: the error of the command from the models alone (nothing
    cancels) and the error a fresh correction measures, ``J_img = J_alone - J_epec``."""
    alone = locality_sensitivity(error_model, delta0,
                                 np.sqrt(np.clip(np.diag(cov_delta), 0, None)), **pose)
    return alone, alone.d_error - sens_epec.d_error


def _fused_terms(error_model, delta0, cov_delta, sens_epec, vision_cov, *,
                 inadequacy_cov_m2=None, correlation: float = 1.0, **pose) -> dict:
    """Terms of a command whose correction is the fresh one combined with the calibrated
    prediction (``calibration.use.Calibrated.fuse``): ``used = K c`` with
    ``K = (P + rho Q) (P + Q + R)^-1``, ``P = J_img S J_img^T`` the prediction's, ``Q`` the
    model inadequacy (``rho`` of it shared by the imaging and the command pose) and ``R`` the
    vision covariance. With ``J_alone`` the error of the command from the calibration alone
    and ``J_img = J_alone - J_epec`` the error the fresh correction measures, the final error
    is ``(J_alone - K J_img) delta + (u_cmd - K u_img) - K noise``, the inadequacy part of
    covariance ``(rho I - K) Q (rho I - K)^T + (1 - rho^2) Q``."""
    alone, j_img = _imaged_jacobian(error_model, delta0, cov_delta, sens_epec, **pose)
    q = np.zeros((3, 3)) if inadequacy_cov_m2 is None else np.asarray(inadequacy_cov_m2, float)
    rho = float(correlation)
    p = j_img @ cov_delta @ j_img.T
    gain = (p + rho * q) @ np.linalg.inv(p + q + vision_cov + np.eye(3) * 1e-18)
    g = alone.d_error - gain @ j_img
    shared = rho * np.eye(3) - gain
    inadequacy = shared @ q @ shared.T + (1.0 - rho ** 2) * q
    return {"calibration": _sym(g @ cov_delta @ g.T + inadequacy),
            "detection": gain @ vision_cov @ gain.T}


def _vision_point(left_model, right_model, left_px, right_px):
    o_l, d_l = left_model.unproject(np.reshape(left_px, (1, 2)))
    o_r, d_r = right_model.unproject(np.reshape(right_px, (1, 2)))
    tri = triangulation_jacobian(o_l, d_l, o_r, d_r)
    return o_l, o_r, tri.point_m[0]


def recorded_detection(record, left_model, right_model):
    """``(left_px, right_px, left_cov_px2, right_cov_px2, joints_rad)`` of a recorded
    observation (``history.ObservationRecord``, migration 5: detection sigmas and the
    nominal cameras by digest), or None when it lacks them or was measured with other
    camera models than ``left_model``/``right_model`` (its pixels would not triangulate to
    the recorded vision position through them)."""
    from epec_ground.calibration.digests import camera_sha256

    needed = ("left_px", "right_px", "left_sigma_px", "right_sigma_px")
    if record is None or any(getattr(record, k, None) is None for k in needed):
        return None
    if left_model is None or right_model is None or (
            record.left_camera_sha256, record.right_camera_sha256) != (
            camera_sha256(left_model), camera_sha256(right_model)):
        return None
    cov = [np.diag(np.square(np.asarray(v, dtype=float).reshape(2)))
           for v in (record.left_sigma_px, record.right_sigma_px)]
    return (np.asarray(record.left_px, dtype=float), np.asarray(record.right_px, dtype=float),
            cov[0], cov[1], np.asarray(record.joints_rad, dtype=float))


def command_uncertainty(command, *, arm, left_model, right_model, measurement=None,
                        imaged_at=None, imaged_record=None, priors=None, parameter_cov=None,
                        calibrated=None,
                        probability: float = PLACEMENT_PROBABILITY) -> PlacementUncertainty:
    """The uncertainty of an ``epec.Command`` (SPEC §4 ``uncertainty``).

    ``arm``, ``left_model``, ``right_model``: the nominal models the command was computed
    with; the error model (:class:`epec_ground.calibration.model.ErrorModel`) is built on
    them with ``priors`` (the ``calibration:`` configuration section); ``parameter_cov``
    replaces the priors' covariance. ``calibrated``: the calibration in use
    (``calibration.use.Calibrated``: its error model, fitted deltas and covariance): the
    ground models are then the calibrated ones and the fitted covariance is propagated as
    the ``calibration`` term, for the fused correction ``epec-correct --calibration``
    commands.

    A ``fresh`` command gives its ``measurement`` (pixels, detections' covariances, imaged
    joints): detection + locality. A ``history`` command gives ``imaged_at``, the earlier
    correction's ``(kinematic_position_m, correction_m)``: locality from that point (its
    joints re-solved with the command's approach, seeded by the command's joints); with
    ``imaged_record``, the history's record of that earlier observation, its detection
    noise too (:func:`recorded_detection`: its pixels, sigmas and joints; the correction
    carries that detection's noise unchanged). Without
    either (``calibration``), the command is stated from the models alone: nothing cancels,
    the whole model error at the command pose counts.
    Raises :class:`UncertaintyError` when the command has no joints or a detection has no
    covariance.
    """
    from epec_ground.calibration.model import ErrorModel

    if command.joints_rad is None:
        raise UncertaintyError(f"target {command.target_id}: no joints, no uncertainty")
    if calibrated is not None:
        model = calibrated.em
        _, left_model, right_model = model.apply(calibrated.delta)
    else:
        model = ErrorModel(arm, left_model, right_model, priors, tool=command.tool)
    fresh = command.source == "fresh" and measurement is not None
    gravity = command.gravity
    if gravity is None and measurement is not None:
        gravity = measurement.gravity
    kwargs = dict(error_model=model, tool=command.tool, gravity=gravity,
                  designated_m=command.designated_position_m,
                  joints_cmd_rad=command.joints_rad, probability=probability)
    if calibrated is not None:
        kwargs.update(calibration_cov=calibrated.covariance,
                      calibration_delta=calibrated.delta, fused=True,
                      inadequacy_cov_m2=getattr(calibrated, "inadequacy_cov_m2", None),
                      inadequacy_length_m=getattr(calibrated, "correlation_length_m", None))
    else:
        kwargs["prior_cov"] = parameter_cov
    if fresh:
        if measurement.left_px is None or measurement.right_px is None:
            raise UncertaintyError(f"target {command.target_id}: measurement has no "
                                   "detected centres")
        kwargs.update(left_model=left_model, right_model=right_model,
                      left_px=measurement.left_px, right_px=measurement.right_px,
                      left_cov_px2=detection_cov_px2(measurement.detection_left),
                      right_cov_px2=detection_cov_px2(measurement.detection_right),
                      joints_img_rad=measurement.joints_rad)
    elif imaged_at is not None and (
            earlier := recorded_detection(imaged_record, left_model, right_model)) is not None:
        px_l, px_r, cov_l, cov_r, joints_img = earlier
        kwargs.update(left_model=left_model, right_model=right_model, left_px=px_l,
                      right_px=px_r, left_cov_px2=cov_l, right_cov_px2=cov_r,
                      joints_img_rad=joints_img)
    elif imaged_at is not None:
        kinematic, correction = (np.asarray(v, dtype=float).reshape(3) for v in imaged_at)
        approach = arm.forward(command.joints_rad, tool=command.tool,
                               gravity=gravity).approach
        kwargs.update(vision_m=kinematic - correction,
                      joints_img_rad=arm.inverse(kinematic, approach, tool=command.tool,
                                                 seed=command.joints_rad, gravity=gravity))
    return placement_uncertainty(**kwargs)


def state_uncertainty(command, *, arm, config, left_model=None, right_model=None,
                      measurement=None, imaged_at=None, imaged_record=None, calibrated=None):
    """``command`` with its uncertainty stated and the ``placement_uncertainty`` check
    (limit ``checks.max_placement_p95_m``, else the vehicle's requirement) appended; a
    statement that cannot be made is a
    failed check (no uplink without one). A command without joints is returned unchanged
    (it failed already)."""
    from epec_ground.checks import Check, check_placement_uncertainty, placement_limit_m

    if command.joints_rad is None:
        return command
    limit = placement_limit_m(config.checks, arm)
    if calibrated is None and (left_model is None or right_model is None):
        return command.with_uncertainty(None, Check(
            "placement_uncertainty", False, None, limit,
            "uncertainty could not be stated: no stereo pair of the sol for the camera models"))
    try:
        u = command_uncertainty(command, arm=arm, left_model=left_model,
                                right_model=right_model, measurement=measurement,
                                imaged_at=imaged_at, imaged_record=imaged_record,
                                priors=config.calibration,
                                calibrated=calibrated)
    except (EpecError, CameraModelError) as exc:
        reason = getattr(exc, "reason", str(exc))
        return command.with_uncertainty(None, Check(
            "placement_uncertainty", False, None, limit,
            f"uncertainty could not be stated: {reason}"))
    return command.with_uncertainty(
        u, check_placement_uncertainty(u.p95_m, config.checks, u.largest_term, arm=arm))
