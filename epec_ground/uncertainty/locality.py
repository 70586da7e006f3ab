"""Locality (paper §4.2.3, Figure 9): the error model's Jacobians at the imaging and the
command pose.

With hardware parameters ``delta`` (the error model's arm and camera parameters, prior or
fitted covariance), the true final position misses the true target by, to first order
(derivation in :func:`placement_error_function`),

    e = [e_arm(q_cmd) - e_arm(q_img)] + [e_tri(designated) - e_tri(vision)]

``e_arm(q)`` the hardware-minus-model tool position at joints ``q`` (with gravity sag),
``e_tri(p)`` the error of triangulating point ``p`` with the model cameras from the
hardware's pixels. EPEC cancels what is common to the imaging and the command pose; the
difference of the two Jacobians is what the move itself brings in. A command from the
calibration alone (no fresh image) keeps the whole ``e_arm(q_cmd) + e_tri(designated)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from epec_ground.base.errors import EpecError
from epec_ground.uncertainty.detection import triangulated_pixels
from epec_ground.uncertainty.statement import UncertaintyError, _sym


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
    tri = triangulated_pixels(ground_left, ground_right, px_l, px_r)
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
    ``calibration.camera_change.project_changed``, through
    ``detection.triangulated_pixels``). Returns [(d_point (3, P), d_gap (P,)) per point] or None
    when the error model has no per-eye camera parameters."""
    from epec_ground.calibration.camera_change import project_changed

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
        tri = triangulated_pixels(ground[0], ground[1], px["left"], px["right"])
        d_point = (tri.d_point_d_left_px[0] @ d_px["left"]
                   + tri.d_point_d_right_px[0] @ d_px["right"])
        d_gap = (tri.d_gap_d_left_px[0] @ d_px["left"]
                 + tri.d_gap_d_right_px[0] @ d_px["right"])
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
        if not fresh:
            return np.asarray(arm.forward(q_cmd, tool=tool, gravity=gravity).position,
                              dtype=float)
        both = arm.forward(np.stack([q_cmd, q_img]), tool=tool, gravity=gravity).position
        return both[0] - both[1]    # one forward of the two poses (row by row the same)

    for i, name in enumerate(names):
        if not (name.startswith("arm.") and step[i] > 0):
            continue
        dx = np.zeros(len(names))
        dx[i] = step[i]
        d_err[:, i] += (arm_error(delta0 + dx) - arm_error(delta0 - dx)) / (2 * step[i])
    held = np.asarray(step) <= 0
    d_err[:, held], d_gap[held] = 0.0, 0.0
    return LocalitySensitivity(d_error=d_err, d_gap=d_gap)


def locality_sensitivity(error_model, delta0, step, **pose) -> LocalitySensitivity:
    """Jacobian of :func:`placement_error_function` at ``delta0``; the keyword arguments
    are those of :func:`placement_error_function`.

    For the calibration error model: exact camera columns (the triangulation of the fixed
    designated and vision points through the changed cameras) and central differences of
    the forward kinematics for the arm's parameters (step ``step`` (P,), one sigma: the
    secant over the likely range). A model without per-eye camera parameters:
    :func:`differenced_sensitivity`."""
    delta0 = np.asarray(delta0, dtype=float)
    step = np.asarray(step, dtype=float)
    if hasattr(error_model, "apply_arm"):
        fast = _analytic_sensitivity(error_model, delta0, step, **pose)
        if fast is not None:
            return fast
    return differenced_sensitivity(error_model, delta0, step, **pose)


def differenced_sensitivity(error_model, delta0, step, **pose) -> LocalitySensitivity:
    """:func:`locality_sensitivity` by central differences of the whole error
    (:func:`placement_error_function`) for every parameter, step ``step`` (P,)."""
    delta0 = np.asarray(delta0, dtype=float)
    step = np.asarray(step, dtype=float)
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
