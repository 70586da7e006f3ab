"""Standard Denavit-Hartenberg chain of a 5-DOF rover arm: forward kinematics, tool frames,
analytic Jacobian (paper §2: the arm model ``T_fiducial^world`` that EPEC corrects).

Conventions (MER flight kinematics, ``../shared/oracle/README.md``):

* link ``i`` (1..5) maps frame ``i-1`` to frame ``i`` by the standard DH product
  ``Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`` with ``theta_i = q_i + theta_offset_i``;
* frame 0 is the arm base, placed in the rover frame by ``rover_T_base``;
* a tool frame is frame 5 rotated by the tool ``angle`` about y5, then moved ``length``
  along the new z axis; the tool z axis is the *approach* direction.

Everything is vectorized over joint sets: ``joints_rad`` is ``(5,)`` or ``(N, 5)`` and the
outputs carry the same leading shape.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from epec_ground.arm import inverse as _inverse
from epec_ground.arm import sag as _sag
from epec_ground.arm.joints import N_JOINTS, as_joints
from epec_ground.base.errors import ConfigError, InputError
from epec_ground.base.transforms import rotation_from_vector

MARS_GRAVITY_MPS2 = 3.71


@dataclass(frozen=True)
class Tool:
    """A tool frame on the turret: rotate ``angle_rad`` about y5, then ``length_m`` along z."""

    length_m: float
    angle_rad: float

    def frame5_T_tool(self) -> np.ndarray:
        """4x4 transform from the tool frame into frame 5."""
        c, s = np.cos(self.angle_rad), np.sin(self.angle_rad)
        rot = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
        out = np.eye(4)
        out[:3, :3] = rot
        out[:3, 3] = rot[:, 2] * self.length_m
        return out


@dataclass(frozen=True)
class Pose:
    """A tool pose in the rover frame; leading shape ``()`` or ``(N,)``.

    Attributes
    ----------
    rover_T_tool : (4, 4) or (N, 4, 4) homogeneous transform, tool coordinates -> rover frame.
    """

    rover_T_tool: np.ndarray

    @property
    def position(self) -> np.ndarray:
        """Tool origin in the rover frame, metres: (3,) or (N, 3)."""
        return self.rover_T_tool[..., :3, 3]

    @property
    def rotation(self) -> np.ndarray:
        """Rotation, columns = tool x, y, z axes in the rover frame: (3, 3) or (N, 3, 3)."""
        return self.rover_T_tool[..., :3, :3]

    @property
    def approach(self) -> np.ndarray:
        """Approach direction = tool z axis in the rover frame (unit): (3,) or (N, 3)."""
        return self.rover_T_tool[..., :3, 2]

    def __len__(self) -> int:
        if self.rover_T_tool.ndim == 2:
            raise TypeError("a single Pose has no length")
        return self.rover_T_tool.shape[0]


def approach_azimuth_elevation(approach: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """MER azimuth and elevation of an approach vector (oracle README).

    ``az = atan2(z_y, z_x)``, ``el = atan2(z_z, hypot(z_x, z_y))``; with +z down in the
    rover frame a positive elevation points the tool down.
    """
    z = np.asarray(approach, dtype=float)
    return np.arctan2(z[..., 1], z[..., 0]), np.arctan2(z[..., 2], np.hypot(z[..., 0], z[..., 1]))


def approach_from_azimuth_elevation(azimuth_rad, elevation_rad) -> np.ndarray:
    """Unit approach ``(cos el cos az, cos el sin az, sin el)``: inverse of the above."""
    az, el = np.asarray(azimuth_rad, dtype=float), np.asarray(elevation_rad, dtype=float)
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)


def _frozen(values, shape: tuple[int, ...], name: str) -> np.ndarray:
    arr = np.array(values, dtype=float)
    if arr.shape != shape:
        raise ConfigError(f"arm parameter {name} must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ConfigError(f"arm parameter {name} has non-finite values: {arr.tolist()}")
    arr.setflags(write=False)
    return arr


_EYE3 = np.eye(3)
_LAST_ROW = np.array([0.0, 0.0, 0.0, 1.0])


def _all_close(a: np.ndarray, b: np.ndarray, atol: float) -> bool:
    """``np.allclose(a, b, atol=atol)`` (rtol 1e-5) for finite arrays, without its
    overhead: a derived arm (every calibration step builds thousands) is checked again."""
    return bool((np.abs(a - b) <= atol + 1e-5 * np.abs(b)).all())


def _default_link_com() -> np.ndarray:
    return np.zeros((N_JOINTS, 3))


@dataclass(frozen=True, eq=False)
class Arm:
    """An immutable 5-DOF DH arm with named tools, joint limits and a gravity-sag model.

    Parameters
    ----------
    name, vehicle : labels (``vehicle`` is ``MER1``/``MER2`` for the flight arms).
    a_m, d_m, alpha_rad, theta_offset_rad : (5,) standard DH parameters per link;
        ``theta_i = q_i + theta_offset_rad[i]`` (zero for the MER flight calibration).
    rover_T_base : (4, 4) the arm base frame (frame 0) in the rover frame.
    tools : name -> :class:`Tool`.
    joint_limits_rad : (5, 2) lower, upper commanded joint angle per joint.
    link_mass_kg : (5,) mass of each moving link (link 5 carries the turret and its tools).
    link_com_m : (5, 3) centre of mass of link ``i`` in DH frame ``i`` (its distal frame).
    joint_stiffness_nm_per_rad : (5,) torsional stiffness of each joint (sag model,
        :mod:`epec_ground.arm.sag`).
    gravity_mps2 : gravity magnitude (Mars: 3.71 m/s^2).
    placement_requirement_m : the vehicle's instrument placement requirement (MER: 0.01 m,
        paper §1), the default limit of the stated 95 % placement radius
        (``checks.max_placement_p95_m``); None when the arm's definition states none.

    Use :meth:`replace` (or :meth:`perturbed`) to derive a changed arm; every array is
    read-only.
    """

    name: str
    vehicle: str
    a_m: np.ndarray
    d_m: np.ndarray
    alpha_rad: np.ndarray
    theta_offset_rad: np.ndarray
    rover_T_base: np.ndarray
    tools: Mapping[str, Tool]
    joint_limits_rad: np.ndarray
    link_mass_kg: np.ndarray = field(default_factory=lambda: np.zeros(N_JOINTS))
    link_com_m: np.ndarray = field(default_factory=_default_link_com)
    joint_stiffness_nm_per_rad: np.ndarray = field(
        default_factory=lambda: np.full(N_JOINTS, np.inf)
    )
    gravity_mps2: float = MARS_GRAVITY_MPS2
    placement_requirement_m: float | None = None

    def __post_init__(self):
        n = N_JOINTS
        for attr, shape in (
            ("a_m", (n,)),
            ("d_m", (n,)),
            ("alpha_rad", (n,)),
            ("theta_offset_rad", (n,)),
            ("rover_T_base", (4, 4)),
            ("joint_limits_rad", (n, 2)),
            ("link_mass_kg", (n,)),
            ("link_com_m", (n, 3)),
        ):
            object.__setattr__(self, attr, _frozen(getattr(self, attr), shape, attr))
        stiffness = np.array(self.joint_stiffness_nm_per_rad, dtype=float)
        if stiffness.shape != (n,) or np.isnan(stiffness).any() or (stiffness <= 0).any():
            raise ConfigError(
                f"arm {self.name}: joint_stiffness_nm_per_rad must be 5 positive values "
                f"(inf = rigid), got {stiffness.tolist()}"
            )
        stiffness.setflags(write=False)
        object.__setattr__(self, "joint_stiffness_nm_per_rad", stiffness)
        if (self.link_mass_kg < 0).any():
            raise ConfigError(f"arm {self.name}: link_mass_kg must be >= 0")
        if not np.isfinite(self.gravity_mps2) or self.gravity_mps2 < 0:
            raise ConfigError(f"arm {self.name}: gravity_mps2 must be >= 0")
        req = self.placement_requirement_m
        if req is not None and not (np.isfinite(req) and 0 < req <= 1.0):
            raise ConfigError(f"arm {self.name}: placement_requirement_m must be in (0, 1] m, "
                              f"got {req}")
        lo, hi = self.joint_limits_rad[:, 0], self.joint_limits_rad[:, 1]
        if (lo >= hi).any():
            raise ConfigError(
                f"arm {self.name}: each joint limit needs lower < upper, got "
                f"{self.joint_limits_rad.tolist()}"
            )
        rot = self.rover_T_base[:3, :3]
        if not _all_close(rot @ rot.T, _EYE3, 1e-9) or not _all_close(
            self.rover_T_base[3], _LAST_ROW, 1e-8
        ):
            raise ConfigError(f"arm {self.name}: rover_T_base is not a rigid transform")
        tools = {}
        for tool_name, tool in dict(self.tools).items():
            if not isinstance(tool, Tool):
                tool = Tool(*tool) if not isinstance(tool, Mapping) else Tool(**tool)
            tools[str(tool_name)] = Tool(float(tool.length_m), float(tool.angle_rad))
        if not tools:
            raise ConfigError(f"arm {self.name}: at least one tool frame is needed")
        object.__setattr__(self, "tools", MappingProxyType(tools))

    # ------------------------------------------------------------------ basics
    @property
    def tool_names(self) -> tuple[str, ...]:
        """Names of the tool frames, in definition order."""
        return tuple(self.tools)

    def tool(self, name: str) -> Tool:
        """The tool called ``name`` (case-insensitive); InputError naming the known ones."""
        if name in self.tools:
            return self.tools[name]
        for key, value in self.tools.items():
            if key.upper() == str(name).upper():
                return value
        raise InputError(
            f"arm {self.name} has no tool {name!r} (known: {', '.join(self.tool_names)})"
        )

    def replace(self, **changes) -> Arm:
        """A copy with some fields changed (validated again), e.g. ``arm.replace(a_m=...)``."""
        return dataclasses.replace(self, **changes)

    def perturbed(
        self,
        *,
        delta_a_m=0.0,
        delta_d_m=0.0,
        delta_alpha_rad=0.0,
        delta_theta_offset_rad=0.0,
        base_translation_m=(0.0, 0.0, 0.0),
        base_rotation_rad=(0.0, 0.0, 0.0),
        name: str | None = None,
        **changes,
    ) -> Arm:
        """A copy with DH deltas added and the base moved (paper §4.2, Table II errors).

        ``base_rotation_rad`` is a small rotation vector (axis * angle) applied to the base
        orientation in the rover frame; ``base_translation_m`` is added to its origin;
        ``changes`` other fields to replace in the same copy (as :meth:`replace`).
        """
        rot_vec = np.asarray(base_rotation_rad, dtype=float)
        base = np.array(self.rover_T_base)
        base[:3, :3] = rotation_from_vector(rot_vec) @ base[:3, :3]
        base[:3, 3] = base[:3, 3] + np.asarray(base_translation_m, dtype=float)
        return self.replace(
            name=name or f"{self.name} (perturbed)",
            a_m=self.a_m + delta_a_m,
            d_m=self.d_m + delta_d_m,
            alpha_rad=self.alpha_rad + delta_alpha_rad,
            theta_offset_rad=self.theta_offset_rad + delta_theta_offset_rad,
            rover_T_base=base,
            **changes,
        )

    def within_limits(self, joints_rad, tolerance_rad: float = 0.0):
        """True where every joint is inside its limits: bool for (5,), (N,) bool for (N, 5)."""
        q = as_joints(joints_rad)
        lo = self.joint_limits_rad[:, 0] - tolerance_rad
        hi = self.joint_limits_rad[:, 1] + tolerance_rad
        inside = np.all((q >= lo) & (q <= hi), axis=-1)
        return bool(inside) if inside.ndim == 0 else inside

    # ------------------------------------------------------------------ kinematics
    def link_frames(self, joints_rad) -> np.ndarray:
        """``rover_T_frame_i`` for i = 0..5 (0 = base): (6, 4, 4) or (N, 6, 4, 4)."""
        q = as_joints(joints_rad)
        single = q.ndim == 1
        q2 = np.atleast_2d(q)
        theta = q2 + self.theta_offset_rad
        ct, st = np.cos(theta), np.sin(theta)
        ca, sa = np.cos(self.alpha_rad)[:, None], np.sin(self.alpha_rad)[:, None]
        n = q2.shape[0]
        c, s = ct.T, st.T   # (5, N): all five links' matrices filled at once
        links = np.zeros((N_JOINTS, n, 4, 4))
        links[:, :, 0, 0], links[:, :, 0, 1], links[:, :, 0, 2] = c, -s * ca, s * sa
        links[:, :, 1, 0], links[:, :, 1, 1], links[:, :, 1, 2] = s, c * ca, -c * sa
        links[:, :, 0, 3], links[:, :, 1, 3] = self.a_m[:, None] * c, self.a_m[:, None] * s
        links[:, :, 2, 1], links[:, :, 2, 2], links[:, :, 2, 3] = sa, ca, self.d_m[:, None]
        links[:, :, 3, 3] = 1.0
        frames = [np.broadcast_to(self.rover_T_base, (n, 4, 4))]
        for i in range(N_JOINTS):  # one contiguous (N, 4, 4) block per link: fast matmul
            frames.append(frames[-1] @ links[i])
        frames = np.stack(frames, axis=1)
        return frames[0] if single else frames

    def forward(self, joints_rad, tool: str = "MB", gravity=None) -> Pose:
        """Tool pose for joint angles (paper §3: the kinematic fiducial position).

        Parameters
        ----------
        joints_rad : (5,) or (N, 5) array_like
            Commanded (encoder) joint angles, radians.
        tool : str
            Tool frame name (``MI``, ``RAT``, ``MB``, ``APXS``, ``TURRET`` on MER).
        gravity : None or (3,) or (N, 3) array_like
            None for the rigid arm, or a unit gravity vector in the rover frame (label
            ``ARTICULATION_DEV_VECTOR`` named GRAVITY): the pose of the sagged arm,
            ``forward(q + deflection(q))`` (:mod:`epec_ground.arm.sag`).

        Returns
        -------
        Pose
            ``.position`` (3,) or (N, 3) metres, ``.rotation`` (3, 3) or (N, 3, 3),
            ``.approach`` (the tool z axis), rover frame.

        References
        ----------
        Bajracharya et al. 2007, §3 and §3.4: the kinematic position of the fiducial, whose
        difference from the stereo position is the correction vector.

        Examples
        --------
        >>> import numpy as np
        >>> from epec_ground.arm import load_arm
        >>> pose = load_arm("MER1").forward(np.radians([0, -60, 120, -60, 0]), tool="MB")
        >>> pose.position.round(4).tolist()
        [0.9443, 0.0671, -0.2353]
        >>> (pose.approach.round(4) + 0.0).tolist()
        [-0.1736, 0.9848, 0.0]
        """
        q = as_joints(joints_rad)
        if gravity is not None:
            q = q + _sag.sag_deflection_rad(self, q, gravity)
        frame5_T_tool = self.tool(tool).frame5_T_tool()
        frames = self.link_frames(q)
        return Pose(frames[..., N_JOINTS, :, :] @ frame5_T_tool)

    def jacobian(self, joints_rad, tool: str = "MB") -> np.ndarray:
        """Analytic Jacobian of (position, approach) w.r.t. the joints, rigid arm.

        Rows 0-2: ``d position / d q_j = z_{j-1} x (p - o_{j-1})``; rows 3-5:
        ``d approach / d q_j = z_{j-1} x approach``. Shape (6, 5) or (N, 6, 5).
        """
        frames = self.link_frames(joints_rad)
        tool_T = frames[..., N_JOINTS, :, :] @ self.tool(tool).frame5_T_tool()
        position, approach = tool_T[..., :3, 3], tool_T[..., :3, 2]
        axes = frames[..., :N_JOINTS, :3, 2]  # z_{j-1}, (..., 5, 3)
        origins = frames[..., :N_JOINTS, :3, 3]  # o_{j-1}
        d_position = np.cross(axes, position[..., None, :] - origins)  # (..., 5, 3)
        d_approach = np.cross(axes, approach[..., None, :])
        return np.concatenate([d_position, d_approach], axis=-1).swapaxes(-1, -2)

    # ---------------------------------------------------------------- inverse
    def inverse(self, position_m, approach, tool: str = "MB", seed=None, gravity=None):
        """Joint angles placing ``tool`` at ``position_m`` with tool z along ``approach``.

        Parameters
        ----------
        position_m : (3,) or (N, 3) array_like
            Target tool position, rover frame, metres.
        approach : (3,) or (N, 3) array_like
            Target tool z axis (normalized here).
        tool : str
            Tool frame name.
        seed : None or (5,) or (N, 5) array_like
            Current joints: the in-limit branch nearest it in joint space is returned
            (default: the middle of the joint limits).
        gravity : None or (3,) array_like
            Unit gravity vector, rover frame: the joints whose *sagged* pose lands there.

        Returns
        -------
        (5,) or (N, 5) ndarray
            Commanded joint angles, radians (:func:`epec_ground.arm.inverse.inverse`).

        Raises
        ------
        UnreachableError
            Naming the target and the failing constraint (reach, approach, joint limit).

        References
        ----------
        Bajracharya et al. 2007, §3.4: the corrected target is commanded through the arm's
        inverse kinematics.

        Examples
        --------
        >>> import numpy as np
        >>> from epec_ground.arm import load_arm
        >>> arm = load_arm("MER1")
        >>> joints = np.radians([0, -60, 120, -60, 0])
        >>> pose = arm.forward(joints, tool="MB")
        >>> found = arm.inverse(pose.position, pose.approach, tool="MB", seed=joints)
        >>> bool(np.allclose(found, joints, atol=1e-9))
        True
        """
        return _inverse.inverse(self, position_m, approach, tool=tool, seed=seed,
                                gravity=gravity)

    def inverse_all(self, position_m, approach, tool: str = "MB", seed=None, gravity=None):
        """Every in-limit solution branch, nearest ``seed`` first: (K, 5).

        See :func:`epec_ground.arm.inverse.inverse_all`.
        """
        return _inverse.inverse_all(self, position_m, approach, tool=tool, seed=seed,
                                    gravity=gravity)

    def sag_deflection_rad(self, joints_rad, gravity) -> np.ndarray:
        """Joint deflection under gravity (see :mod:`epec_ground.arm.sag`)."""
        return _sag.sag_deflection_rad(self, joints_rad, gravity)

