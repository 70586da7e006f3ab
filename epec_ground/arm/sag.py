"""Gravity sag of the arm: a joint-compliance model (paper §1: "inverse kinematics with
gravity sag compensation").

Each link ``i`` has a mass ``m_i`` at a centre ``c_i`` (given in its DH frame ``i``). Gravity
``F_i = m_i g G`` (``G`` the unit gravity vector in the rover frame, +z down when the rover
is level) gives the generalized force at joint ``j`` through the Jacobian transpose of the
centres of mass:

    tau_j = sum_{i >= j} z_{j-1} . ((c_i - o_{j-1}) x F_i)

and each joint yields like a torsion spring, ``deflection_j = tau_j / k_j``. The sagged arm
is the rigid arm at ``q + deflection(q)``. The deflection is evaluated at the commanded
angles: it is a few milliradians, and its change over that distance is of second order.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from epec_ground.arm.joints import N_JOINTS, as_joints
from epec_ground.base.errors import InputError

if TYPE_CHECKING:   # dh imports this module for Arm.forward(gravity=) and sag_deflection_rad
    from epec_ground.arm.dh import Arm


def _as_gravity(gravity, leading: tuple[int, ...]) -> np.ndarray:
    g = np.asarray(gravity, dtype=float)
    if g.shape[-1:] != (3,) or g.ndim > 2:
        raise InputError(f"gravity must be a unit 3-vector or (N, 3), got shape {g.shape}")
    norm = np.linalg.norm(g, axis=-1)
    if not np.all(np.isfinite(g)) or np.any(np.abs(norm - 1.0) > 0.01):
        raise InputError(
            f"gravity must be a unit vector in the rover frame (label ARTICULATION_DEV_VECTOR "
            f"GRAVITY), got norm {np.round(norm, 4).tolist()}"
        )
    g = g / norm[..., None]
    return np.broadcast_to(g, leading + (3,))


def gravity_torques_nm(arm: Arm, joints_rad, gravity) -> np.ndarray:
    """Gravity generalized force at each joint, N m: (5,) or (N, 5)."""
    q = as_joints(joints_rad)
    frames = arm.link_frames(np.atleast_2d(q))  # (N, 6, 4, 4)
    g = _as_gravity(gravity, (frames.shape[0],)) * arm.gravity_mps2
    masses = arm.link_mass_kg  # (5,)
    com_h = np.concatenate([arm.link_com_m, np.ones((N_JOINTS, 1))], axis=1)  # (5, 4)
    # centre of mass of link i in the rover frame, frames[:, i + 1] is rover_T_frame_i
    centres = np.einsum("nirc,ic->nir", frames[:, 1:, :3, :], com_h)  # (N, 5, 3)
    # outboard sums: M_j = sum_{i>=j} m_i and S_j = sum_{i>=j} m_i c_i
    mass_out = np.cumsum(masses[::-1])[::-1]  # (5,)
    moment_out = np.cumsum((masses[:, None] * centres)[:, ::-1], axis=1)[:, ::-1]  # (N, 5, 3)
    axes = frames[:, :N_JOINTS, :3, 2]
    origins = frames[:, :N_JOINTS, :3, 3]
    lever = moment_out - mass_out[None, :, None] * origins  # sum m_i (c_i - o_{j-1})
    torque = np.einsum("njk,njk->nj", axes, np.cross(lever, g[:, None, :]))
    return torque[0] if q.ndim == 1 else torque


def sag_deflection_rad(arm: Arm, joints_rad, gravity) -> np.ndarray:
    """Joint deflection under gravity, ``tau / k`` (rad): (5,) or (N, 5)."""
    return gravity_torques_nm(arm, joints_rad, gravity) / arm.joint_stiffness_nm_per_rad


def commanded_for_sagged(arm: Arm, sagged_joints_rad, gravity, tolerance_rad: float = 1e-14,
                         max_iterations: int = 50) -> np.ndarray:
    """Commanded angles ``q`` whose sagged angles ``q + deflection(q)`` equal the given ones.

    Fixed point ``q <- q_sagged - deflection(q)``; it contracts by ``|d deflection/dq|``
    (about 1e-2 for MER), so a handful of iterations reach 1e-14 rad. ``gravity`` (3,) or
    one row per joint set.
    """
    target = as_joints(sagged_joints_rad)
    single = target.ndim == 1
    target = np.atleast_2d(target)
    grav = _as_gravity(gravity, (target.shape[0],))
    q = target - sag_deflection_rad(arm, target, grav)
    active = np.arange(target.shape[0])
    for _ in range(max_iterations):
        q_next = target[active] - sag_deflection_rad(arm, q[active], grav[active])
        moving = np.max(np.abs(q_next - q[active]), axis=1) > tolerance_rad
        q[active] = q_next
        active = active[moving]
        if active.size == 0:
            break
    return q[0] if single else q
