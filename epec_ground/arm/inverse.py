"""Inverse kinematics of the yaw-pitch-pitch-pitch-yaw (YPPPY) arm (MER IDD).

The MER task space is a tool position plus the approach direction (tool z axis): five
constraints for five joints. The closed form follows from the geometry of the chain:

1. Joints 2-4 have parallel axes ``n = z1 = z2 = z3`` (alpha_2 = alpha_3 = 0), horizontal in
   the base frame and set by joint 1 alone. Joint 5's axis ``z4`` is perpendicular to ``n``
   (alpha_4 = +-pi/2), and every MER tool is turned about ``y5 = +-z4``, so the approach is
   perpendicular to ``z4``: ``z4 = sigma * unit(n x approach)`` (wrist flip, sigma = +-1).
2. The tool point is ``p = o4 + d5 z4 + L approach``, and ``o4`` lies in the plane
   ``n . o4 = d2 + d3 + d4`` (base frame). Because ``n . z4 = 0`` the point
   ``w = p - L approach`` lies in that plane too: ``r sin(theta_1 - atan2(w_y, w_x)) =
   s1 (d2 + d3 + d4)`` gives the two shoulder solutions.
3. ``o4 - o1`` seen in frame 1 is a planar two-link problem in (a2, a3): the elbow up/down
   pair ``theta_3 = +-acos(.)`` and ``theta_2``.
4. ``theta_4`` turns frame 3 so that its ``z4`` is the one chosen in step 1, and
   ``theta_5`` turns the tool about ``z4`` onto the approach, less the tool's own angle
   about y5 (3.3161 rad for the MB, not pi).

That gives up to 2 x 2 x 2 = 8 branches. The closed form is evaluated on the arm's
*skeleton* (its twists rounded to the YPPPY pattern, a4 = a5 = 0); Gauss-Newton on the full
arm then refines every branch to 1e-12 m, so perturbed arms (paper §4.2) invert exactly
too. Each branch is wrapped by 2 pi into the joint limits where it can be, and the branch
nearest the seed in joint space is returned. With gravity, the commanded angles are those
whose sagged pose (:mod:`epec_ground.arm.sag`) lands on the target.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from epec_ground.arm.joints import N_JOINTS
from epec_ground.arm.sag import commanded_for_sagged
from epec_ground.base.errors import ConfigError, InputError, UnreachableError

if TYPE_CHECKING:   # dh imports this module for Arm.inverse and Arm.inverse_all
    from epec_ground.arm.dh import Arm

N_BRANCHES = 8
NEWTON_TOLERANCE = 1e-12  # metres in position, unit-vector components in approach
NEWTON_MAX_ITERATIONS = 40
_WRAPS = np.array([-2, -1, 0, 1, 2]) * 2.0 * np.pi

# branch status codes
_OK, _SHOULDER, _ELBOW, _NEWTON, _LIMITS, _PRUNED = 0, 1, 2, 4, 5, 6
# sag deflections are milliradians; branches farther than this from being chosen skip it
SAG_MARGIN_RAD = 0.1
LIMIT_ROUNDING_RAD = 1e-10  # moves a 1 m lever by 1e-10 m
# |cos q3| may come out a rounding error above 1 at full stretch (q3 = 0, inside the limits);
# 1e-9 in cos q3 is ~2e-10 m of reach: a target farther out than that is still unreachable
ELBOW_ROUNDING = 1e-9


def _skeleton(arm: Arm):
    """Signs of the +-pi/2 twists; ConfigError when the arm is not a YPPPY chain."""
    alpha = arm.alpha_rad
    near_right = np.abs(np.abs(alpha[[0, 3, 4]]) - np.pi / 2) < 0.2
    near_zero = np.abs(alpha[[1, 2]]) < 0.2
    if not (near_right.all() and near_zero.all()):
        raise ConfigError(
            f"arm {arm.name}: the closed-form inverse needs a yaw-pitch-pitch-pitch-yaw chain "
            f"(alpha near +-pi/2, 0, 0, +-pi/2, +-pi/2), got {np.round(alpha, 4).tolist()}"
        )
    return np.sign(alpha[0]), np.sign(alpha[3]), np.sign(alpha[4])


def _rot_z(theta):
    c, s = np.cos(theta), np.sin(theta)
    out = np.zeros(np.shape(theta) + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = c, -s, s, c
    out[..., 2, 2] = 1.0
    return out


def _rot_x_right(sign):
    """Rx(sign * pi/2) exactly."""
    return np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -sign], [0.0, sign, 0.0]])


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def closed_form_branches(arm: Arm, position_m, approach, tool: str = "MB", seed=None):
    """All 8 closed-form branches of the skeleton arm, commanded angles (no wrapping).

    With the approach along the pitch axes (a singular 1-D family of solutions) the joint-5
    axis is taken from the seed's (N, 5) pose, else horizontal in the arm plane.

    Returns ``(q (N, 8, 5), status (N, 8))``; status 0 = solved, 1 = the target's plane
    misses the shoulder, 2 = beyond the elbow's reach (angles then clipped to the edge).
    Branch index bits: 4 = shoulder, 2 = wrist flip, 1 = elbow.
    """
    s1, s4, s5 = _skeleton(arm)
    tool_spec = arm.tool(tool)
    length, tool_angle = tool_spec.length_m, tool_spec.angle_rad
    a1, a2, a3 = arm.a_m[0], arm.a_m[1], arm.a_m[2]
    d1, d5 = arm.d_m[0], arm.d_m[4]
    plane_offset = arm.d_m[1] + arm.d_m[2] + arm.d_m[3]
    base_rot, base_t = arm.rover_T_base[:3, :3], arm.rover_T_base[:3, 3]
    p = (np.asarray(position_m, dtype=float) - base_t) @ base_rot  # base frame, (N, 3)
    z = np.asarray(approach, dtype=float) @ base_rot
    n_poses = p.shape[0]

    status = np.zeros((n_poses, 2, 2, 2), dtype=int)
    # -- shoulder (joint 1): r sin(theta1 - phi) = s1 * plane_offset
    w = p - length * z
    r = np.hypot(w[:, 0], w[:, 1])
    phi = np.arctan2(w[:, 1], w[:, 0])
    ratio = s1 * plane_offset / np.maximum(r, 1e-300)
    status[np.abs(ratio) > 1.0] = _SHOULDER
    beta = np.arcsin(np.clip(ratio, -1.0, 1.0))
    theta1 = np.stack([phi + beta, phi + np.pi - beta], axis=1)  # (N, 2)
    c1, sn1 = np.cos(theta1), np.sin(theta1)
    n_axis = s1 * np.stack([sn1, -c1, np.zeros_like(c1)], axis=-1)  # (N, 2, 3)
    rot1 = _rot_z(theta1) @ _rot_x_right(s1)  # (N, 2, 3, 3)
    o1 = np.stack([a1 * c1, a1 * sn1, np.full_like(c1, d1)], axis=-1)

    # -- wrist flip: z4 = sigma * unit(n x approach)
    cross = np.cross(n_axis, z[:, None, :])  # (N, 2, 3)
    cross_norm = np.linalg.norm(cross, axis=-1)
    singular = cross_norm < 1e-12
    # along the pitch axes any z4 in the arm plane serves: the seed's, else the radial one
    radial = np.stack([c1, sn1, np.zeros_like(c1)], axis=-1)
    if seed is not None and np.any(singular):
        seed_z4 = (arm.link_frames(np.atleast_2d(seed))[:, 4, :3, 2] @ base_rot)[:, None, :]
        in_plane = seed_z4 - np.sum(seed_z4 * n_axis, axis=-1, keepdims=True) * n_axis
        in_plane_norm = np.linalg.norm(in_plane, axis=-1, keepdims=True)
        radial = np.where(in_plane_norm > 1e-6, in_plane / np.maximum(in_plane_norm, 1e-300),
                          radial)
    z4_unit = np.where(singular[..., None], radial, cross / np.maximum(cross_norm, 1e-300)[
        ..., None])
    sigma = np.array([1.0, -1.0])
    z4 = sigma[None, None, :, None] * z4_unit[:, :, None, :]  # (N, 2, 2, 3)
    o4 = p[:, None, None, :] - length * z[:, None, None, :] - d5 * z4

    # -- planar two-link problem in frame 1
    u = np.einsum("nsji,nswj->nswi", rot1, o4 - o1[:, :, None, :])  # R1^T (o4 - o1)
    reach_sq = u[..., 0] ** 2 + u[..., 1] ** 2
    cos3 = (reach_sq - a2**2 - a3**2) / (2.0 * a2 * a3)
    elbow_bad = np.abs(cos3) > 1.0 + ELBOW_ROUNDING
    status[elbow_bad] = np.where(status[elbow_bad] == _OK, _ELBOW, status[elbow_bad])
    theta3_abs = np.arccos(np.clip(cos3, -1.0, 1.0))
    elbow = np.array([1.0, -1.0])
    theta3 = elbow[None, None, None, :] * theta3_abs[..., None]  # (N, 2, 2, 2)
    theta2 = np.arctan2(u[..., 1], u[..., 0])[..., None] - np.arctan2(
        a3 * np.sin(theta3), a2 + a3 * np.cos(theta3)
    )

    # -- joint 4: z4 seen in frame 1 is at angle (theta2 + theta3 + theta4) about n
    z4_f1 = np.einsum("nsji,nswj->nswi", rot1, z4)
    big_theta4 = np.arctan2(s4 * z4_f1[..., 0], -s4 * z4_f1[..., 1])  # (N, 2, 2)
    theta4 = big_theta4[..., None] - theta2 - theta3

    # -- joint 5: turn the tool about z4 onto the approach, less the tool's angle about y5
    rot4 = rot1[:, :, None, :, :] @ _rot_z(big_theta4) @ _rot_x_right(s4)  # (N, 2, 2, 3, 3)
    z_f4 = np.einsum("nswji,nj->nswi", rot4, z)
    theta5 = s5 * (np.arctan2(z_f4[..., 0], -s5 * z_f4[..., 1]) - tool_angle)  # (N, 2, 2)

    theta = np.stack(
        [
            np.broadcast_to(theta1[:, :, None, None], theta2.shape),
            theta2,
            theta3,
            theta4,
            np.broadcast_to(theta5[..., None], theta2.shape),
        ],
        axis=-1,
    )
    q = theta - arm.theta_offset_rad
    return q.reshape(n_poses, N_BRANCHES, N_JOINTS), status.reshape(n_poses, N_BRANCHES)


def _skeleton_is_exact(arm: Arm) -> bool:
    """True when the arm is exactly YPPPY (twists 0 or +-pi/2 exactly, a4 = a5 = 0)."""
    signs = np.array(_skeleton(arm))
    exact = np.array([signs[0], 0.0, 0.0, signs[1], signs[2]]) * (np.pi / 2)
    return bool(np.all(arm.alpha_rad == exact) and arm.a_m[3] == 0.0 and arm.a_m[4] == 0.0)


def _pose_residual(arm: Arm, q, position, approach, tool):
    pose = arm.forward(q, tool=tool)
    return np.concatenate([pose.position - position, pose.approach - approach], axis=-1)


def newton_refine(arm: Arm, q, position_m, approach, tool: str = "MB"):
    """Damped Gauss-Newton (Levenberg-Marquardt) on the rigid arm's (position, approach).

    ``q`` (M, 5) starts, targets (M, 3); returns ``(q, converged)``, converged where every
    residual component is below 1e-12 (metres, unit-vector components). The damping starts
    negligible (pure Gauss-Newton, quadratic convergence) and grows only when a step fails,
    which carries a start off a singular point (a stretched elbow) into the basin.
    """
    q = np.array(q, dtype=float)
    converged = np.zeros(q.shape[0], dtype=bool)
    active = np.arange(q.shape[0])
    damping = np.full(q.shape[0], 1e-9)
    residual = _pose_residual(arm, q, position_m, approach, tool)
    for _ in range(NEWTON_MAX_ITERATIONS):
        done = np.max(np.abs(residual), axis=1) <= NEWTON_TOLERANCE
        converged[active[done]] = True
        active, residual = active[~done], residual[~done]
        if active.size == 0:
            break
        jac = arm.jacobian(q[active], tool=tool)
        normal = jac.swapaxes(1, 2) @ jac
        diag = np.einsum("mii->mi", normal)
        lam = damping[active]
        normal = normal + (lam[:, None] * (diag + 1e-6))[..., None] * np.eye(N_JOINTS)
        rhs = -np.einsum("mji,mj->mi", jac, residual)
        step = np.linalg.solve(normal, rhs[..., None])[..., 0]
        trial = q[active] + step
        trial_residual = _pose_residual(arm, trial, position_m[active], approach[active], tool)
        better = np.sum(trial_residual**2, axis=1) < np.sum(residual**2, axis=1)
        q[active[better]] = trial[better]
        residual = np.where(better[:, None], trial_residual, residual)
        damping[active] = np.where(better, np.maximum(lam * 0.1, 1e-12), lam * 10.0)
    else:
        done = np.max(np.abs(residual), axis=1) <= NEWTON_TOLERANCE
        converged[active[done]] = True
    return q, converged


def _wrap_into_limits(arm: Arm, q, seed):
    """Per joint, the 2 pi shift of ``q`` inside the limits nearest the seed.

    Returns ``(wrapped (..., 5), inside (..., 5) bool)``.
    """
    candidates = q[..., None] + _WRAPS  # (..., 5, W)
    lo = arm.joint_limits_rad[:, 0][:, None]
    hi = arm.joint_limits_rad[:, 1][:, None]
    # a solution on a limit may come back a rounding error outside it: take it, clipped
    inside = (candidates >= lo - LIMIT_ROUNDING_RAD) & (candidates <= hi + LIMIT_ROUNDING_RAD)
    distance = np.where(inside, np.abs(candidates - seed[..., None]), np.inf)
    pick = np.argmin(distance, axis=-1)
    wrapped = np.take_along_axis(candidates, pick[..., None], axis=-1)[..., 0]
    wrapped = np.clip(wrapped, arm.joint_limits_rad[:, 0], arm.joint_limits_rad[:, 1])
    any_inside = inside.any(axis=-1)
    # outside every limit: keep the principal value (-pi, pi] for the report
    principal = np.mod(q + np.pi, 2 * np.pi) - np.pi
    return np.where(any_inside, wrapped, principal), any_inside


def _prepare(arm: Arm, position_m, approach, seed, gravity):
    p = np.asarray(position_m, dtype=float)
    z = np.asarray(approach, dtype=float)
    single = p.ndim == 1
    p2, z2 = np.atleast_2d(p), np.atleast_2d(z)
    if p2.ndim != 2 or p2.shape[1] != 3 or z2.shape[1:] != (3,):
        raise InputError(
            f"position_m and approach must be (3,) or (N, 3), got {p.shape} and {z.shape}"
        )
    z2 = np.broadcast_to(z2, p2.shape)
    if not (np.all(np.isfinite(p2)) and np.all(np.isfinite(z2))):
        raise InputError("position_m or approach contains non-finite values")
    norm = np.linalg.norm(z2, axis=1)
    if np.any(norm < 1e-9):
        raise InputError("approach must be a non-zero direction (the tool z-axis)")
    z2 = z2 / norm[:, None]
    if seed is None:
        seed2 = np.broadcast_to(arm.joint_limits_rad.mean(axis=1), (p2.shape[0], N_JOINTS))
    else:
        seed2 = np.asarray(seed, dtype=float)
        if seed2.shape[-1:] != (N_JOINTS,) or seed2.ndim > 2 or not np.all(np.isfinite(seed2)):
            raise InputError(f"seed must be (5,) or (N, 5) finite joint angles, got {seed2.shape}")
        seed2 = np.broadcast_to(seed2, (p2.shape[0], N_JOINTS))
    grav = None
    if gravity is not None:
        grav = np.broadcast_to(np.asarray(gravity, dtype=float), p2.shape)
    return single, p2, z2, seed2, grav


def solve_all_branches(arm: Arm, position_m, approach, tool="MB", seed=None, gravity=None):
    """Every branch for every pose: ``(q (N, 8, 5), status (N, 8), distance (N, 8))``.

    ``q`` are commanded angles (sag-compensated when ``gravity`` is given), wrapped into the
    limits where possible; status 0 = in limits, 1 shoulder, 2 elbow reach, 4 refinement
    failed, 5 joint limits; ``distance`` is the joint-space distance to the seed (inf unless
    status 0).
    """
    _, p, z, seed2, grav = _prepare(arm, position_m, approach, seed, gravity)
    return _solve(arm, p, z, tool, seed2, grav, prune=False)


def _solve(arm, p, z, tool, seed2, grav, prune=True):
    n_poses = p.shape[0]
    q, status = closed_form_branches(arm, p, z, tool, seed=seed2)
    flat_q = q.reshape(-1, N_JOINTS)
    flat_status = status.reshape(-1)
    if not _skeleton_is_exact(arm):
        # the closed form is only a start on a perturbed arm: near the edge of the workspace
        # its clipped branches may still converge on the true arm
        flat_status[:] = _OK
    geometric = flat_status == _OK
    rep_p = np.repeat(p, N_BRANCHES, axis=0)
    rep_z = np.repeat(z, N_BRANCHES, axis=0)
    rep_seed = np.repeat(seed2, N_BRANCHES, axis=0)
    if np.any(geometric):
        refined, converged = newton_refine(arm, flat_q[geometric], rep_p[geometric],
                                           rep_z[geometric], tool)
        flat_q[geometric] = refined
        bad = np.flatnonzero(geometric)[~converged]
        flat_status[bad] = _NEWTON
        geometric = flat_status == _OK
    retry = np.zeros(n_poses, dtype=bool)
    if grav is not None and np.any(geometric):
        rep_g = np.repeat(grav, N_BRANCHES, axis=0)
        sag_rows = geometric
        if prune:
            # compensate only the branches that can still be the nearest once sagged
            sag_rows = geometric & _contenders(arm, flat_q, rep_seed, geometric)
            flat_status[geometric & ~sag_rows] = _PRUNED
        rigid = flat_q[sag_rows]
        flat_q[sag_rows] = commanded_for_sagged(arm, rigid, rep_g[sag_rows])
        if prune and rigid.size:
            shifted = np.zeros(flat_q.shape[0], dtype=bool)
            shifted[sag_rows] = np.max(np.abs(flat_q[sag_rows] - rigid), axis=1) > SAG_MARGIN_RAD
            retry = shifted.reshape(n_poses, N_BRANCHES).any(axis=1)
    wrapped, inside = _wrap_into_limits(arm, flat_q, rep_seed)
    flat_status[(flat_status == _OK) & ~inside.all(axis=1)] = _LIMITS
    distance = np.where(flat_status == _OK, np.linalg.norm(wrapped - rep_seed, axis=1), np.inf)
    wrapped = wrapped.reshape(n_poses, N_BRANCHES, N_JOINTS)
    flat_status = flat_status.reshape(n_poses, N_BRANCHES)
    distance = distance.reshape(n_poses, N_BRANCHES)
    if prune and grav is not None:
        # a pose whose contenders all failed, or whose sag moved a joint by more than the
        # margin, is solved again with every branch compensated
        retry |= ~np.isfinite(distance).any(axis=1) & (flat_status == _PRUNED).any(axis=1)
        if np.any(retry):
            again = _solve(arm, p[retry], z[retry], tool, seed2[retry], grav[retry], prune=False)
            wrapped[retry], flat_status[retry], distance[retry] = again
    return wrapped, flat_status, distance


def _contenders(arm: Arm, q, seed, geometric):
    """Rows (of N x 8) within the sag margin of the limits and of the pose's nearest branch."""
    wide = arm.replace(joint_limits_rad=arm.joint_limits_rad + [-SAG_MARGIN_RAD, SAG_MARGIN_RAD])
    wrapped_wide, inside_wide = _wrap_into_limits(wide, q, seed)
    _, inside = _wrap_into_limits(arm, q, seed)
    near_limits = geometric & inside_wide.all(axis=1)
    dist = np.where(near_limits, np.linalg.norm(wrapped_wide - seed, axis=1), np.inf)
    strict = np.where(geometric & inside.all(axis=1), dist, np.inf).reshape(-1, N_BRANCHES)
    best = np.repeat(strict.min(axis=1), N_BRANCHES)
    return near_limits & (dist <= best + 2.0 * np.sqrt(N_JOINTS) * SAG_MARGIN_RAD)


def _fmt(v) -> str:
    return "[" + ", ".join(f"{x:.4f}" for x in np.asarray(v)) + "]"


def _reason(arm: Arm, p, z, tool, q_row, status_row) -> str:
    """Which constraint fails for one pose, in words."""
    if np.any(status_row == _LIMITS):
        lo, hi = arm.joint_limits_rad[:, 0], arm.joint_limits_rad[:, 1]
        candidates = q_row[status_row == _LIMITS]
        excess = np.maximum(lo - candidates, 0) + np.maximum(candidates - hi, 0)
        best = int(np.argmin(excess.sum(axis=1)))
        joint = int(np.argmax(excess[best]))
        return (
            f"joint limit: every solution branch leaves a limit (nearest: J{joint + 1} = "
            f"{candidates[best, joint]:.4f} rad outside [{lo[joint]:.4f}, {hi[joint]:.4f}])"
        )
    if np.any(status_row == _NEWTON):
        return "no branch converged (near a kinematic singularity)"
    # geometric failure: is the position reachable with some other approach?
    probe = np.concatenate([np.eye(3), -np.eye(3), _unit(np.random.default_rng(0).normal(
        size=(58, 3)))])
    _, probe_status = closed_form_branches(arm, np.repeat(p[None], len(probe), axis=0), probe,
                                           tool)
    if np.any(probe_status == _OK):
        return (
            "approach not achievable: the position is in reach but not with this approach "
            "(the tool's wrist point falls outside the arm's reach)"
        )
    shoulder = arm.link_frames(np.zeros(N_JOINTS))[1, :3, 3]
    distance = np.linalg.norm(p - shoulder)
    tool_spec = arm.tool(tool)
    reach = arm.a_m[1] + arm.a_m[2] + np.hypot(arm.d_m[4], tool_spec.length_m)
    return (
        f"out of reach: {distance:.4f} m from the shoulder, the arm reaches about {reach:.4f} m"
        if distance > reach * 0.5
        else f"out of reach: too close to the arm base ({distance:.4f} m from the shoulder)"
    )


def _raise_unreachable(arm, p, z, tool, q, status, index, n_bad, n_total):
    where = f"pose {index} of {n_total} ({n_bad} unreachable): " if n_total > 1 else ""
    raise UnreachableError(
        f"{where}{arm.name} cannot place {tool} at position_m {_fmt(p[index])} with approach "
        f"{_fmt(z[index])}: {_reason(arm, p[index], z[index], tool, q[index], status[index])}"
    )


def inverse(arm: Arm, position_m, approach, tool="MB", seed=None, gravity=None) -> np.ndarray:
    """Commanded joints placing ``tool`` at ``position_m`` along ``approach`` (rover frame).

    Parameters
    ----------
    position_m : (3,) or (N, 3) target tool position, rover frame.
    approach : (3,) or (N, 3) target tool z axis (normalized here).
    seed : (5,) or (N, 5) current joints; the in-limit branch nearest it in joint space is
        returned (default: the middle of the joint limits).
    gravity : unit gravity vector in the rover frame; the commanded joints are then those
        whose *sagged* pose lands on the target.

    Returns (5,) or (N, 5) radians. Raises UnreachableError naming the target and the
    failing constraint (out of reach, approach not achievable, joint limit).
    """
    single, p, z, seed2, grav = _prepare(arm, position_m, approach, seed, gravity)
    q, status, distance = _solve(arm, p, z, tool, seed2, grav)
    best = np.argmin(distance, axis=1)
    unreachable = ~np.isfinite(distance[np.arange(len(best)), best])
    if np.any(unreachable):
        first = int(np.flatnonzero(unreachable)[0])
        _raise_unreachable(arm, p, z, tool, q, status, first, int(unreachable.sum()), len(p))
    out = q[np.arange(len(best)), best]
    return out[0] if single else out


def inverse_all(arm: Arm, position_m, approach, tool="MB", seed=None, gravity=None):
    """Every distinct in-limit branch for one pose, nearest the seed first: (K, 5).

    Raises UnreachableError when there is none.
    """
    p = np.asarray(position_m, dtype=float)
    if p.shape != (3,):
        raise InputError(f"inverse_all takes one pose: position_m (3,), got {p.shape}")
    _, p2, z2, seed2, grav = _prepare(arm, p, approach, seed, gravity)
    q, status, distance = _solve(arm, p2, z2, tool, seed2, grav, prune=False)
    order = np.argsort(distance[0])
    order = order[np.isfinite(distance[0, order])]
    if order.size == 0:
        _raise_unreachable(arm, p2, z2, tool, q, status, 0, 1, 1)
    solutions = q[0, order]
    keep = [0]
    for k in range(1, len(solutions)):  # at most 8 rows: drop coincident branches
        if np.min(np.abs(solutions[keep] - solutions[k]).max(axis=1)) > 1e-9:
            keep.append(k)
    return solutions[keep]
