"""Pose algebra, in one place: rotations from a rotation vector or an axis and an angle
(Rodrigues' formula) and the validation of a rigid transform ``a_T_b`` (4 x 4, rotation
part proper), as the paper's frames use them (§3.1: ``rover_T_tool`` from the arm's forward
kinematics; §4.2: rotation errors of the base and of the cameras, Table II).

Camera geometry (a camera moved, cropped, projected) lives in :mod:`camera_models`.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from epec_ground.errors import EpecError, InputError

#: A rotation matrix ``R`` is accepted when ``R R^T`` is within this of the identity.
ORTHONORMAL_ATOL = 1e-6


def skew(vector) -> np.ndarray:
    """The cross-product matrix ``[v]x`` of a 3-vector: ``skew(v) @ w == cross(v, w)``."""
    v = np.asarray(vector, dtype=np.float64)
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rotation_from_vector(rotation_vector_rad) -> np.ndarray:
    """Rotation matrix of a rotation vector (axis * angle, radians; Rodrigues' formula, as
    scipy evaluates it): (3,) -> (3, 3), or a batch (N, 3) -> (N, 3, 3)."""
    v = np.asarray(rotation_vector_rad, dtype=np.float64)
    if v.ndim not in (1, 2) or v.shape[-1] != 3:
        raise InputError(f"rotation vector: expected shape (3,) or (N, 3), got {v.shape}")
    return Rotation.from_rotvec(v).as_matrix()


def axis_angle_matrix(axis, angle_rad: float) -> np.ndarray:
    """Rotation matrix of ``angle_rad`` about ``axis`` (any length, not zero)."""
    k = np.asarray(axis, dtype=np.float64)
    return rotation_from_vector(k / np.linalg.norm(k) * float(angle_rad))


def check_transform(transform, name: str = "rover_T_tool",
                    error: type[EpecError] = InputError) -> np.ndarray:
    """``transform`` as a float (4, 4) rigid transform: finite, its rotation part proper
    (``R R^T = I`` within :data:`ORTHONORMAL_ATOL`, ``det R > 0``); otherwise ``error``
    (the caller's family: InputError for an input, DetectionError in the detector) naming
    ``name``."""
    pose = np.asarray(transform, dtype=np.float64)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise error(f"{name} must be a finite 4x4 transform, got shape {pose.shape}")
    rot = pose[:3, :3]
    # np.allclose(R Rᵀ, I, atol) and det R >= 0, written out (this runs once per detection)
    orthonormal = bool(np.all(np.abs(rot @ rot.T - _EYE3) <= ORTHONORMAL_ATOL + 1e-5 * _EYE3))
    (a, b, c), (d, e, f), (g, h, i) = rot.tolist()
    if not orthonormal or a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g) < 0:
        raise error(f"{name}: rotation part is not a proper rotation")
    return pose


_EYE3 = np.eye(3)


__all__ = ["ORTHONORMAL_ATOL", "axis_angle_matrix", "check_transform", "rotation_from_vector",
           "skew"]
