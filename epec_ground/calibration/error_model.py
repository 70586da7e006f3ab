"""The error model of the in-situ calibration: the parameters of paper Table II's error
families (§4.2.1-4.2.2), plus what the flight calibration leaves out, as one vector.

Parameters (``ErrorModel.names``, each a delta from the nominal model, in its own units):

* arm, per DH link ``k`` (0-based): ``arm.theta_offset_rad[k]`` (joint angle offset),
  ``arm.a_m[k]``, ``arm.d_m[k]`` (link lengths), ``arm.alpha_rad[k]`` (link twist);
* the arm base pose, in the base frame's axes: ``arm.base_position_m[i]`` and
  ``arm.base_rotation_rad[i]`` (rotation vector about the base origin);
* gravity sag (:mod:`epec_ground.arm.sag`): ``arm.sag_scale`` multiplies every joint's
  compliance by ``1 + s`` (or ``arm.sag_scale[j]`` per joint);
* per eye (``left``, ``right``): ``<eye>.position_m[i]`` (the camera centre moves, rover
  frame), ``<eye>.rotation_rad[i]`` (the camera turns about its centre),
  ``<eye>.d_hs_px``, ``<eye>.d_hc_px``, ``<eye>.d_vs_px``, ``<eye>.d_vc_px`` (focal
  lengths and image centre, :mod:`epec_ground.calibration.camera_change`).

The gauge. Pixels do not change when arm and both cameras move together rigidly, so six
combinations of the parameters are unobservable. ``gauge: left_camera`` (the default) holds
the left camera's pose fixed: the stereo rig, in which targets are designated, defines the
frame, and the arm base moves in it. ``gauge: arm_base`` holds the arm base pose fixed
instead. In both, the base rotation about and translation along its own z axis are
duplicates of joint 1's offset ``theta_offset_rad[0]`` and ``d_m[0]`` (the base z axis is
joint 1's axis): with ``left_camera`` those two base parameters are held, with
``arm_base`` the whole base and ``theta_offset_rad[0]``, ``d_m[0]`` are. Held parameters
have ``free == False`` and stay zero. A seventh near-gauge, one common scale of arm and
cameras, is fixed only by the priors (and weakly by the sag); the identifiability report
shows it.

Everything observable is the pixel of the MB ring centre (SPEC §1: the tool frame origin)
in both eyes, :meth:`ErrorModel.ring_pixels`, with analytic Jacobians
(:meth:`ErrorModel.ring_pixels_jacobian`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from epec_ground.arm.dh import N_JOINTS, Arm
from epec_ground.arm.joints import as_joints as _as_joints
from epec_ground.base.errors import InputError
from epec_ground.calibration.camera_change import CameraErrors, project_changed, skew, so3_jacobians
from epec_ground.config import CalibrationConfig

EYES = ("left", "right")
#: Smallest compliance factor ``1 + s`` the model accepts (a negative compliance is not a
#: physical arm; the priors keep ``s`` near 0 anyway).
MIN_COMPLIANCE_FACTOR = 1e-3
#: Step (fraction of the prior sigma) of the forward differences of the sag deflection.
SAG_STEP_FRACTION = 0.1


@dataclass(frozen=True)
class _Layout:
    """Index ranges of the families in the parameter vector."""

    theta: slice
    a: slice
    d: slice
    alpha: slice
    base_position: slice
    base_rotation: slice
    sag: slice
    camera: dict  # eye -> (position slice, rotation slice, intrinsics slice)


class ErrorModel:
    """Parameter vector <-> calibrated arm and cameras (module docstring).

    Parameters
    ----------
    arm : the nominal arm (:class:`~epec_ground.arm.Arm`).
    left_model, right_model : the nominal camera models (CAHV family, rover frame).
    priors : the ``calibration:`` configuration section (prior sigmas, sag model, gauge).
    tool : the tool frame whose origin is the ring centre (``MB``).
    """

    def __init__(self, arm: Arm, left_model: Any, right_model: Any,
                 priors: CalibrationConfig | None = None, tool: str = "MB"):
        self.arm = arm
        self.cameras = {"left": left_model, "right": right_model}
        self.priors = priors if priors is not None else CalibrationConfig()
        self.tool = tool
        self._frame5_T_tool = arm.tool(tool).frame5_T_tool()
        names, sigma, free = [], [], []

        def family(label: str, count: int | None, prior: float, held=()):
            start = len(names)
            if count is None:
                names.append(label)
                sigma.append(prior)
                free.append(label not in held)
            else:
                for i in range(count):
                    names.append(f"{label}[{i}]")
                    sigma.append(prior)
                    free.append(f"{label}[{i}]" not in held)
            return slice(start, len(names))

        p = self.priors
        arm_gauge = p.gauge == "arm_base"
        held = {"arm.base_position_m[2]", "arm.base_rotation_rad[2]"}
        if arm_gauge:
            held = {f"arm.base_{kind}[{i}]" for kind in ("position_m", "rotation_rad")
                    for i in range(3)} | {"arm.theta_offset_rad[0]", "arm.d_m[0]"}
        else:
            held |= {f"left.{kind}[{i}]" for kind in ("position_m", "rotation_rad")
                     for i in range(3)}
        theta = family("arm.theta_offset_rad", N_JOINTS, p.joint_offset_sigma_rad, held)
        a = family("arm.a_m", N_JOINTS, p.link_length_sigma_m, held)
        d = family("arm.d_m", N_JOINTS, p.link_length_sigma_m, held)
        alpha = family("arm.alpha_rad", N_JOINTS, p.link_twist_sigma_rad, held)
        base_position = family("arm.base_position_m", 3, p.base_position_sigma_m, held)
        base_rotation = family("arm.base_rotation_rad", 3, p.base_rotation_sigma_rad, held)
        rigid = bool(np.all(np.isinf(arm.joint_stiffness_nm_per_rad))) or not np.any(
            arm.link_mass_kg > 0)
        sag_held = {"arm.sag_scale"} | {f"arm.sag_scale[{j}]" for j in range(N_JOINTS)}
        sag = family("arm.sag_scale", None if p.sag_model == "scale" else N_JOINTS,
                     p.sag_compliance_sigma, sag_held if rigid else ())
        camera = {}
        for eye in EYES:
            pos = family(f"{eye}.position_m", 3, p.camera_position_sigma_m, held)
            rot = family(f"{eye}.rotation_rad", 3, p.camera_rotation_sigma_rad, held)
            start = len(names)
            for label, prior in (("d_hs_px", p.focal_length_sigma_px),
                                 ("d_hc_px", p.image_center_sigma_px),
                                 ("d_vs_px", p.focal_length_sigma_px),
                                 ("d_vc_px", p.image_center_sigma_px)):
                family(f"{eye}.{label}", None, prior, held)
            camera[eye] = (pos, rot, slice(start, len(names)))
        self._layout = _Layout(theta, a, d, alpha, base_position, base_rotation, sag, camera)
        self.names: tuple[str, ...] = tuple(names)
        self.prior_sigma = np.asarray(sigma, dtype=float)
        self.free = np.asarray(free, dtype=bool)
        self.prior_sigma.setflags(write=False)
        self.free.setflags(write=False)

    # ------------------------------------------------------------------ bookkeeping
    @property
    def size(self) -> int:
        """P, the number of parameters (free and held)."""
        return len(self.names)

    def zeros(self) -> np.ndarray:
        """The nominal models' delta (all zero)."""
        return np.zeros(self.size)

    def index(self, name: str) -> int:
        """Position of a parameter by name; InputError naming the unknown one."""
        try:
            return self.names.index(name)
        except ValueError:
            raise InputError(f"unknown calibration parameter {name!r}") from None

    def _check(self, delta) -> np.ndarray:
        delta = np.asarray(delta, dtype=float)
        if delta.shape != (self.size,):
            raise InputError(f"calibration delta must have shape ({self.size},), got "
                             f"{delta.shape}")
        if not np.all(np.isfinite(delta)):
            raise InputError("calibration delta has non-finite values")
        if np.any(delta[~self.free] != 0.0):
            held = [n for n, f, v in zip(self.names, self.free, delta) if not f and v != 0]
            raise InputError(f"gauge-held calibration parameters must stay 0: {held}")
        return delta

    def _compliance_factor(self, delta: np.ndarray) -> np.ndarray:
        s = delta[self._layout.sag]
        factor = 1.0 + (np.full(N_JOINTS, s[0]) if s.size == 1 else s)
        return np.maximum(factor, MIN_COMPLIANCE_FACTOR)

    def camera_errors(self, delta, eye: str) -> CameraErrors:
        """The changes of one eye's camera (``left`` or ``right``) in ``delta``."""
        delta = np.asarray(delta, dtype=float)
        pos, rot, intr = self._layout.camera[eye]
        d_hs, d_hc, d_vs, d_vc = delta[intr]
        return CameraErrors(delta[rot].copy(), delta[pos].copy(), np.asarray(d_hs),
                            np.asarray(d_hc), np.asarray(d_vs), np.asarray(d_vc))

    def eye_of(self, k: int) -> str | None:
        """The eye (``left``/``right``) whose camera parameter ``k`` changes; None for a
        parameter of the arm (DH, base, sag), which no camera reads."""
        for eye, slices in self._layout.camera.items():
            if any(sl.start <= k < sl.stop for sl in slices):
                return eye
        return None

    # ------------------------------------------------------------------ the models
    def apply_arm(self, delta) -> Arm:
        """The calibrated arm: DH deltas, base moved (base-frame axes), compliance scaled."""
        delta = self._check(delta)
        lay = self._layout
        base_rot = self.arm.rover_T_base[:3, :3]
        stiffness = self.arm.joint_stiffness_nm_per_rad / self._compliance_factor(delta)
        return self.arm.perturbed(
            delta_a_m=delta[lay.a], delta_d_m=delta[lay.d], delta_alpha_rad=delta[lay.alpha],
            delta_theta_offset_rad=delta[lay.theta],
            base_translation_m=base_rot @ delta[lay.base_position],
            base_rotation_rad=base_rot @ delta[lay.base_rotation],
            name=f"{self.arm.name} (calibrated)", joint_stiffness_nm_per_rad=stiffness)

    def apply(self, delta) -> tuple[Arm, Any, Any]:
        """``(arm, left, right)``: the models with the errors in ``delta`` applied."""
        delta = self._check(delta)
        return (self.apply_arm(delta),
                *(self.camera_errors(delta, eye).apply(self.cameras[eye]) for eye in EYES))

    # ------------------------------------------------------------------ predictions
    def _gravity(self, gravity, n: int) -> np.ndarray | None:
        if gravity is None:
            return None
        g = np.asarray(gravity, dtype=float)
        if g.shape not in ((3,), (n, 3)):
            raise InputError(f"gravity must be (3,) or ({n}, 3), got {g.shape}")
        g = np.broadcast_to(g, (n, 3))
        return g if np.all(np.isfinite(g)) else np.where(np.isnan(g).any(axis=1)[:, None],
                                                         np.nan, g)

    def _ring(self, arm: Arm, joints: np.ndarray, gravity: np.ndarray | None):
        """Frames at the sagged angles, the ring centre (N, 3) and the deflection."""
        deflection = np.zeros_like(joints)
        if gravity is not None:
            known = np.all(np.isfinite(gravity), axis=1)
            if np.any(known):
                deflection[known] = arm.sag_deflection_rad(joints[known], gravity[known])
        frames = arm.link_frames(joints + deflection)  # (N, 6, 4, 4)
        tool_T = frames[:, N_JOINTS] @ self._frame5_T_tool
        return frames, tool_T[:, :3, 3], deflection

    def ring_positions(self, delta, joints_rad, gravity=None) -> np.ndarray:
        """Ring centre in the rover frame through the calibrated arm, (N, 3) metres."""
        joints = np.atleast_2d(_as_joints(joints_rad))
        arm = self.apply_arm(delta)
        return self._ring(arm, joints, self._gravity(gravity, joints.shape[0]))[1]

    def ring_pixels(self, delta, joints_rad, gravity=None) -> np.ndarray:
        """Pixels of the ring centre in (left, right): (N, 2, 2), NaN where not imaged.

        ``gravity``: None (rigid arm), a unit vector (3,) or one per row (N, 3); a NaN row is
        an observation whose gravity is unknown (no sag for it)."""
        return self.ring_pixels_jacobian(delta, joints_rad, gravity, jacobian=False)[0]

    def _deflection_jacobian(self, arm: Arm, delta, joints, gravity, deflection):
        lay = self._layout
        d_deflection = np.zeros((joints.shape[0], N_JOINTS, self.size))
        geometry = np.r_[lay.theta.start:lay.base_rotation.stop]
        for k in geometry[self.free[geometry]]:
            step = np.zeros(self.size)
            step[k] = SAG_STEP_FRACTION * self.prior_sigma[k]
            plus = self._ring(self.apply_arm(delta + step), joints, gravity)[2]
            d_deflection[:, :, k] = (plus - deflection) / step[k]
        return d_deflection

    def deflection_jacobian(self, delta, joints_rad, gravity) -> np.ndarray | None:
        """d sag deflection / d delta (N, 5, P) by forward differences of the sag model
        (None without gravity). :meth:`ring_pixels_jacobian` computes it when not given;
        a fit passes the one of its starting point (it changes by a few mrad times the
        delta, far below what moves a Gauss-Newton step)."""
        delta = self._check(delta)
        joints = np.atleast_2d(_as_joints(joints_rad))
        gravity = self._gravity(gravity, joints.shape[0])
        if gravity is None:
            return None
        arm = self.apply_arm(delta)
        deflection = self._ring(arm, joints, gravity)[2]
        return self._deflection_jacobian(arm, delta, joints, gravity, deflection)

    def ring_pixels_jacobian(self, delta, joints_rad, gravity=None, jacobian: bool = True,
                             d_deflection: np.ndarray | None = None):
        """Pixels (N, 2, 2) and their Jacobian d pixel / d delta (N, 2, 2, P) (None when
        ``jacobian`` is False).

        Arm columns (rover frame, ``p`` the ring centre, ``o_k``/``z_k``/``x_k`` origin and
        axes of DH frame k at the sagged angles): joint offset ``z_k x (p - o_k)``, ``d_k``
        ``z_k``, ``a_k`` ``x_{k+1}``, twist ``x_{k+1} x (p - o_{k+1})``, base position the
        base axes, base rotation ``-[p - o_0]x J_l(w) R_base``, sag scale ``J_q deflection /
        (1 + s)``; the dependence of the deflection on the DH parameters (a few mrad times
        the delta) is left out. Camera columns are exact (:func:`project_changed`).
        Columns of held parameters are zero.
        """
        delta = self._check(delta)
        joints = np.atleast_2d(_as_joints(joints_rad))
        n = joints.shape[0]
        gravity = self._gravity(gravity, n)
        arm = self.apply_arm(delta)
        frames, ring, deflection = self._ring(arm, joints, gravity)
        pixels = np.empty((n, 2, 2))
        cam_jac = {}
        for e, eye in enumerate(EYES):
            errors = self.camera_errors(delta, eye)
            proj = project_changed(self.cameras[eye], errors.rotation_vector_rad,
                                   errors.position_m, errors.intrinsics_px(), ring[None],
                                   jacobian=jacobian)
            pixels[:, e] = proj.pixels[0]
            cam_jac[eye] = proj
        if not jacobian:
            return pixels, None
        lay = self._layout
        d_ring = np.zeros((n, 3, self.size))  # d ring centre / d delta
        z = frames[:, :N_JOINTS, :3, 2]  # z_k, axis of joint k+1
        o = frames[:, :N_JOINTS, :3, 3]
        x_next = frames[:, 1:, :3, 0]  # x_{k+1}
        o_next = frames[:, 1:, :3, 3]
        lever = ring[:, None, :] - o
        joint_cols = np.cross(z, lever)  # (N, 5, 3) = d p / d q_k
        d_ring[:, :, lay.theta] = joint_cols.transpose(0, 2, 1)
        d_ring[:, :, lay.d] = z.transpose(0, 2, 1)
        d_ring[:, :, lay.a] = x_next.transpose(0, 2, 1)
        d_ring[:, :, lay.alpha] = np.cross(x_next, ring[:, None, :] - o_next).transpose(0, 2, 1)
        base_rot = self.arm.rover_T_base[:3, :3]
        d_ring[:, :, lay.base_position] = base_rot
        j_left, _ = so3_jacobians(base_rot @ delta[lay.base_rotation])
        d_ring[:, :, lay.base_rotation] = -skew(ring - frames[:, 0, :3, 3]) @ (j_left @ base_rot)
        if gravity is not None:  # the deflection moves with the geometry
            if d_deflection is None:
                d_deflection = self._deflection_jacobian(arm, delta, joints, gravity,
                                                         deflection)
            d_ring += np.einsum("njc,njp->ncp", joint_cols, d_deflection)
        per_joint = joint_cols * (deflection / self._compliance_factor(delta))[:, :, None]
        if lay.sag.stop - lay.sag.start == 1:
            d_ring[:, :, lay.sag] = per_joint.sum(axis=1)[:, :, None]
        else:
            d_ring[:, :, lay.sag] = per_joint.transpose(0, 2, 1)
        jac = np.zeros((n, 2, 2, self.size))
        for e, eye in enumerate(EYES):
            proj = cam_jac[eye]
            d_point = proj.d_point[0]  # (N, 2, 3)
            jac[:, e] = d_point @ d_ring
            pos, rot, intr = lay.camera[eye]
            jac[:, e, :, pos] = -d_point
            jac[:, e, :, rot] = proj.d_rotation[0]
            jac[:, e, :, intr] = proj.d_intrinsics[0]
        jac[..., ~self.free] = 0.0
        return pixels, jac

    # ------------------------------------------------------------------ describing
    def family_of(self, name: str) -> str:
        """The family label of a parameter name: ``arm.a_m[3]`` -> ``arm.a_m``."""
        return name.split("[", 1)[0]

    def to_dict(self, delta) -> dict:
        """``{name: value}`` of a delta (plain floats), in parameter order."""
        delta = np.asarray(delta, dtype=float)
        return {n: float(v) for n, v in zip(self.names, delta)}

    def from_dict(self, values: dict) -> np.ndarray:
        """The delta vector of a ``{name: value}`` mapping (missing names are 0)."""
        delta = self.zeros()
        for name, value in values.items():
            delta[self.index(name)] = float(value)
        return self._check(delta)


__all__ = ["EYES", "ErrorModel"]
