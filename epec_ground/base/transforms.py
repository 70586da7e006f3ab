"""Pose algebra, in one place: rotations from a rotation vector or an axis and an angle
(Rodrigues' formula) and the validation of a rigid transform ``a_T_b`` (4 x 4, rotation
part proper), as the paper's frames use them (§3.1: ``rover_T_tool`` from the arm's forward
kinematics; §4.2: rotation errors of the base and of the cameras, Table II).

Camera geometry (a camera moved, cropped, projected) lives in :mod:`camera_models`.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np
from scipy.spatial.transform import Rotation

from epec_ground.base.errors import EpecError, InputError

#: A rotation matrix ``R`` is accepted when ``R R^T`` is within this of the identity.
ORTHONORMAL_ATOL = 1e-6


def skew(vector) -> np.ndarray:
    """The cross-product matrix ``[v]x`` of a 3-vector, ``skew(v) @ w == cross(v, w)``:
    (3,) -> (3, 3), or of a batch (..., 3) -> (..., 3, 3)."""
    v = np.asarray(vector, dtype=np.float64)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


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
    status = _compiled_rigid_status()(np.array(pose)) if pose.shape == (4, 4) else _NOT_FINITE
    if status == _NOT_FINITE:
        raise error(f"{name} must be a finite 4x4 transform, got shape {pose.shape}")
    if status == _NOT_ROTATION:
        raise error(f"{name}: rotation part is not a proper rotation")
    return pose


_RIGID, _NOT_FINITE, _NOT_ROTATION = 0, 1, 2


@cache
def _compiled_rigid_status():
    """``_rigid_status`` compiled (numba), at the first check: numba is imported with it, so
    that importing this base module (``epec-* --help``) does not load numba."""
    from numba import njit

    return njit(cache=True, nogil=True)(_rigid_status)


def _rigid_status(pose):
    """``check_transform``'s test of a (4, 4) array, written out (it runs once per
    detection): ``_NOT_FINITE``, ``_NOT_ROTATION`` (``R R^T = I`` within
    ``ORTHONORMAL_ATOL`` elementwise, as ``np.allclose`` with rtol 1e-5, or ``det R < 0``)
    or ``_RIGID``."""
    for i in range(4):
        for j in range(4):
            if not math.isfinite(pose[i, j]):
                return _NOT_FINITE
    for i in range(3):
        for j in range(3):
            product = pose[i, 0] * pose[j, 0] + pose[i, 1] * pose[j, 1] + pose[i, 2] * pose[j, 2]
            identity = 1.0 if i == j else 0.0
            if abs(product - identity) > ORTHONORMAL_ATOL + 1e-5 * identity:
                return _NOT_ROTATION
    determinant = pose[0, 0] * (pose[1, 1] * pose[2, 2] - pose[1, 2] * pose[2, 1]) \
        - pose[0, 1] * (pose[1, 0] * pose[2, 2] - pose[1, 2] * pose[2, 0]) \
        + pose[0, 2] * (pose[1, 0] * pose[2, 1] - pose[1, 1] * pose[2, 0])
    return _NOT_ROTATION if determinant < 0 else _RIGID




__all__ = ["ORTHONORMAL_ATOL", "axis_angle_matrix", "check_transform", "rotation_from_vector",
           "skew"]
