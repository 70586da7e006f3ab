"""Small changes of a CAHV-family camera: pose about its centre, focal lengths, image centre
(paper §4.2.2 and Table II camera errors; the in-situ calibration's camera parameters).

One implementation serves the simulator (the perturbed "hardware" cameras of
:mod:`epec_ground.sim.perturb`) and the calibration (:mod:`epec_ground.calibration.error_model`,
which fits the same parameters).

For a CAHV-family model (CAHV, CAHVOR, CAHVORE) the intrinsic errors are applied to the CAHV
part: with the unit image axes ``H' = (H - hc A) / hs`` and ``V' = (V - vc A) / vs``,

    H_new = H + dhs H' + dhc A,        V_new = V + dvs V' + dvc A,

so that ``A . H_new = hc + dhc`` and ``|A x H_new| = hs + dhs`` exactly (and likewise for V).
Because the O, R, E terms do not involve H or V, the changed camera projects a point ``p``
to the pixel the nominal camera gives for the rigidly moved point
``R^T (p - C - dc) + C``, followed by the affine map ``x' = x + dhs (x - hc) / hs + dhc``
(and the same in y): :func:`project_changed` uses that identity to project through many
changed cameras in one vectorized call, with its Jacobians; the tests check it against
:meth:`CameraErrors.apply` on real model objects.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from epec_ground.base.transforms import rotation_from_vector, skew


def _model_vector(model: Any, name: str) -> np.ndarray:
    value = getattr(model, name, None)
    if value is None:
        value = model.to_dict()[name]
    return np.asarray(value, dtype=float)


def cahv_intrinsics(model: Any) -> tuple[float, float, float, float]:
    """``(hs, hc, vs, vc)`` of the CAHV part of a model, in pixels."""
    a, h, v = (_model_vector(model, k) for k in ("a", "h", "v"))
    a = a / np.linalg.norm(a)
    return (float(np.linalg.norm(np.cross(a, h))), float(a @ h),
            float(np.linalg.norm(np.cross(a, v))), float(a @ v))


def image_x_axis(model: Any) -> np.ndarray:
    """The unit image x axis ``H' = (H - hc A) / hs`` in the rover frame."""
    a, h = _model_vector(model, "a"), _model_vector(model, "h")
    a = a / np.linalg.norm(a)
    h_perp = h - (a @ h) * a
    return h_perp / np.linalg.norm(h_perp)


def perturb_intrinsics(model: Any, d_hs_px: float, d_hc_px: float, d_vs_px: float,
                       d_vc_px: float) -> Any:
    """A copy of a CAHV-family model with focal lengths and image centre changed by the given
    pixels (module docstring: ``H_new = H + dhs H' + dhc A``, same for V)."""
    a, h, v = (_model_vector(model, k) for k in ("a", "h", "v"))
    a = a / np.linalg.norm(a)
    h_perp, v_perp = h - (a @ h) * a, v - (a @ v) * a
    h_unit, v_unit = h_perp / np.linalg.norm(h_perp), v_perp / np.linalg.norm(v_perp)
    return model.replace(h=h + d_hs_px * h_unit + d_hc_px * a,
                         v=v + d_vs_px * v_unit + d_vc_px * a)


@dataclass(frozen=True)
class ChangedProjection:
    """What :func:`project_changed` computes, per member and point (shapes (M, K, ...)).

    ``pixels`` (M, K, 2); with ``jacobian``: ``d_point`` (M, K, 2, 3) d pixel / d point,
    ``d_rotation`` (M, K, 2, 3) d pixel / d rotation vector, ``d_intrinsics`` (M, K, 2, 4)
    d pixel / d (dhs, dhc, dvs, dvc); d pixel / d position is ``-d_point``.
    """

    pixels: np.ndarray
    d_point: np.ndarray | None = None
    d_rotation: np.ndarray | None = None
    d_intrinsics: np.ndarray | None = None


def so3_jacobians(rotation_vector_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Left and right Jacobians of SO(3) at rotation vectors (..., 3): ``exp(w + dw) =
    exp(J_l dw) exp(w) = exp(w) exp(J_r dw)`` to first order; each (..., 3, 3)."""
    w = np.asarray(rotation_vector_rad, dtype=float)
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    k = skew(w)
    small = theta < 1e-6
    t = np.where(small, 1.0, theta)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(t)) / t**2)
    c = np.where(small, 1.0 / 6.0 - theta**2 / 120.0, (t - np.sin(t)) / t**3)
    eye, k2 = np.broadcast_to(np.eye(3), k.shape), k @ k
    return eye + b * k + c * k2, eye - b * k + c * k2


def project_changed(model: Any, rotation_vector_rad, position_m, intrinsics_px, points_m,
                    jacobian: bool = False) -> ChangedProjection:
    """Pixels of ``points_m`` (M, K, 3) seen by M changed copies of ``model`` (module
    docstring); ``rotation_vector_rad``, ``position_m`` (M, 3), ``intrinsics_px`` (M, 4) =
    (dhs, dhc, dvs, dvc). Equivalent to ``CameraErrors(...).member(i).apply(model).project``.
    """
    points_m = np.asarray(points_m, dtype=float)
    n_members, n_points = points_m.shape[0], points_m.shape[1]
    centre = _model_vector(model, "c")
    w = np.array(np.broadcast_to(np.asarray(rotation_vector_rad, dtype=float), (n_members, 3)))
    rotation = rotation_from_vector(w)
    position = np.broadcast_to(np.asarray(position_m, dtype=float), (n_members, 3))
    intr = np.broadcast_to(np.asarray(intrinsics_px, dtype=float), (n_members, 4))
    # the point as the unmoved camera sees it: R^T (p - C - dp) + C
    local = np.einsum("nji,nkj->nki", rotation, points_m - centre - position[:, None, :])
    out = model.project((local + centre).reshape(-1, 3), jacobian=jacobian)
    pixels = np.asarray(out[0], dtype=float).reshape(n_members, n_points, 2)
    hs, hc, vs, vc = cahv_intrinsics(model)
    d_hs, d_hc, d_vs, d_vc = (intr[:, i, None] for i in range(4))
    x = pixels[..., 0] + d_hs * (pixels[..., 0] - hc) / hs + d_hc
    y = pixels[..., 1] + d_vs * (pixels[..., 1] - vc) / vs + d_vc
    result = np.stack([x, y], axis=-1)
    if not jacobian:
        return ChangedProjection(result)
    j_nominal = np.asarray(out[2], dtype=float).reshape(n_members, n_points, 2, 3)
    scale = np.stack([1.0 + d_hs / hs, 1.0 + d_vs / vs], axis=-1)  # (M, 1, 2)
    j_local = scale[..., None] * j_nominal  # d pixel / d local, (M, K, 2, 3)
    d_point = np.einsum("nkij,nlj->nkil", j_local, rotation)  # local = R^T p: J R^T
    # d (R(w)^T u) / dw = [R^T u]x J_r(w)  (u = p - C - dp; R^T u = local)
    _, j_right = so3_jacobians(w)
    d_rotation = np.einsum("nkij,nkjl,nlm->nkim", j_local, skew(local), j_right)
    zeros = np.zeros((n_members, n_points))
    d_intr = np.stack([
        np.stack([(pixels[..., 0] - hc) / hs, np.ones_like(zeros), zeros, zeros], axis=-1),
        np.stack([zeros, zeros, (pixels[..., 1] - vc) / vs, np.ones_like(zeros)], axis=-1),
    ], axis=-2)
    return ChangedProjection(result, d_point, d_rotation, d_intr)


@dataclass(frozen=True)
class CameraErrors:
    """Errors of one camera (vectors (3,), scalars) or of a batch (shapes (N, 3), (N,)).

    ``rotation_vector_rad`` turns the camera about its own centre, ``position_m`` moves the
    centre; ``d_hs_px`` ... ``d_vc_px`` change the CAHV focal lengths and image centre.
    """

    rotation_vector_rad: np.ndarray
    position_m: np.ndarray
    d_hs_px: np.ndarray
    d_hc_px: np.ndarray
    d_vs_px: np.ndarray
    d_vc_px: np.ndarray

    @property
    def members(self) -> int:
        return 1 if np.ndim(self.position_m) == 1 else np.shape(self.position_m)[0]

    def member(self, index: int) -> CameraErrors:
        if np.ndim(self.position_m) == 1:
            return self
        return CameraErrors(*(np.asarray(getattr(self, f))[index] for f in CAMERA_FIELDS))

    @property
    def rotation(self) -> np.ndarray:
        """Rotation matrices, (3, 3) or (N, 3, 3)."""
        return rotation_from_vector(self.rotation_vector_rad)

    def rigid_motion(self, model: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(R, t)`` for ``model.transformed(R, t)``: turn about the camera centre C, then
        move it: ``p' = R (p - C) + C + dp``."""
        centre = _model_vector(model, "c")
        rotation = self.rotation
        translation = centre - rotation @ centre + np.asarray(self.position_m, dtype=float)
        return rotation, translation

    def apply(self, model: Any) -> Any:
        """The changed ("hardware" or calibrated) copy of a camera model (one member only)."""
        if np.ndim(self.position_m) != 1:
            raise ValueError("CameraErrors.apply needs one member; use .member(i)")
        rotation, translation = self.rigid_motion(model)
        moved = model.transformed(rotation, translation)
        return perturb_intrinsics(moved, float(self.d_hs_px), float(self.d_hc_px),
                                  float(self.d_vs_px), float(self.d_vc_px))

    def intrinsics_px(self) -> np.ndarray:
        """(dhs, dhc, dvs, dvc): (4,) or (N, 4)."""
        return np.stack([np.asarray(getattr(self, f), dtype=float)
                         for f in ("d_hs_px", "d_hc_px", "d_vs_px", "d_vc_px")], axis=-1)

    def project(self, model: Any, points_m: np.ndarray) -> np.ndarray:
        """Pixels of ``points_m`` (N, K, 3) seen by the N changed copies of ``model``.

        Vectorized equivalent of ``self.member(i).apply(model).project(points_m[i])`` for
        every member i (module docstring); returns (N, K, 2).
        """
        return project_changed(model, self.rotation_vector_rad, self.position_m,
                               self.intrinsics_px(), points_m).pixels

    def to_dict(self) -> dict:
        return {f: np.asarray(getattr(self, f)).tolist() for f in CAMERA_FIELDS}


CAMERA_FIELDS = ("rotation_vector_rad", "position_m", "d_hs_px", "d_hc_px", "d_vs_px",
                 "d_vc_px")
