"""Nominal and perturbed models: the error sets of paper Table II (§4.2.1-4.2.2).

The simulation keeps two copies of every model (paper §4.2.1, Figure 7): the *nominal* one,
which is what the ground software believes, and a *perturbed* one standing in for the real
hardware. This module holds the standard deviations of paper Table II, draws perturbations
from them with an explicit ``numpy.random.Generator``, and applies them to arm and camera
models.

What is perturbed, per member of a set (Gaussian, zero mean, the table's sigma):

- arm: the DH link lengths ``a`` and ``d`` of all five links (10 values, "link length
  error") and the five joint angle offsets ("joint angle error");
- one camera of the stereo pair (the right eye by default; the paper perturbs one camera and
  keeps the other fixed, §4.2.2): its centre moves by a 3-vector ("camera position error",
  sigma per axis), it turns about its own centre by a rotation vector ("camera rotation
  error", sigma per axis), its focal lengths ``hs`` and ``vs`` change independently
  ("focal length error") and so do its image centre ``hc`` and ``vc`` ("pixel centre
  error").

How the camera errors change a CAHV-family model (exactly, and through one vectorized
projection) is :mod:`epec_ground.calibration.camera_change`, shared with the in-situ calibration.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from epec_ground.base.errors import InputError
from epec_ground.calibration.camera_change import (  # noqa: F401  (re-exported for sim users)
    CameraErrors,
    cahv_intrinsics,
    image_x_axis,
    perturb_intrinsics,
)

# ---------------------------------------------------------------------------------------------
# Paper Table II (standard deviations) and Table III (the paper's figures, for comparison)
# ---------------------------------------------------------------------------------------------

_DEG = np.pi / 180.0


@dataclass(frozen=True)
class ErrorSet:
    """One row of paper Table II: the standard deviation of each kind of model error.

    A zero sigma means the parameter is not perturbed in this set (an "X" in the table).
    """

    name: str
    label: str
    link_length_sigma_m: float = 0.0
    joint_angle_sigma_rad: float = 0.0
    camera_position_sigma_m: float = 0.0
    camera_rotation_sigma_rad: float = 0.0
    focal_length_sigma_px: float = 0.0
    pixel_center_sigma_px: float = 0.0

    @property
    def has_arm_errors(self) -> bool:
        return self.link_length_sigma_m > 0 or self.joint_angle_sigma_rad > 0

    @property
    def has_camera_errors(self) -> bool:
        return (
            self.camera_position_sigma_m > 0
            or self.camera_rotation_sigma_rad > 0
            or self.focal_length_sigma_px > 0
            or self.pixel_center_sigma_px > 0
        )

    def scaled(self, factor: float) -> ErrorSet:
        """The same set with every sigma multiplied by ``factor`` (0 gives no error)."""
        return ErrorSet(
            name=f"{self.name}x{factor:g}",
            label=f"{self.label} x{factor:g}",
            link_length_sigma_m=self.link_length_sigma_m * factor,
            joint_angle_sigma_rad=self.joint_angle_sigma_rad * factor,
            camera_position_sigma_m=self.camera_position_sigma_m * factor,
            camera_rotation_sigma_rad=self.camera_rotation_sigma_rad * factor,
            focal_length_sigma_px=self.focal_length_sigma_px * factor,
            pixel_center_sigma_px=self.pixel_center_sigma_px * factor,
        )


def _arm_set(name: str, label: str, link_mm: float, joint_deg: float) -> ErrorSet:
    return ErrorSet(name, label, link_length_sigma_m=link_mm * 1e-3,
                    joint_angle_sigma_rad=joint_deg * _DEG)


def _camera_set(name: str, label: str, rot_deg: float, focal_px: float, centre_px: float,
                link_mm: float = 0.0, joint_deg: float = 0.0) -> ErrorSet:
    return ErrorSet(name, label, link_length_sigma_m=link_mm * 1e-3,
                    joint_angle_sigma_rad=joint_deg * _DEG, camera_position_sigma_m=1.0e-3,
                    camera_rotation_sigma_rad=rot_deg * _DEG, focal_length_sigma_px=focal_px,
                    pixel_center_sigma_px=centre_px)


#: Paper Table II, in table order. Camera position error is 1.0 mm at all three levels.
TABLE_II: dict[str, ErrorSet] = {
    s.name: s
    for s in (
        _arm_set("arm1", "Arm 1", 1.0, 0.5),
        _arm_set("arm2", "Arm 2", 1.0, 1.0),
        _arm_set("arm3", "Arm 3", 2.5, 1.0),
        _camera_set("camera1", "Camera 1", 0.05, 1.0, 5.0),
        _camera_set("camera2", "Camera 2", 0.15, 2.5, 12.5),
        _camera_set("camera3", "Camera 3", 0.30, 5.0, 25.0),
        _camera_set("combined1", "Combined 1", 0.05, 1.0, 5.0, link_mm=1.0, joint_deg=0.5),
        _camera_set("combined2", "Combined 2", 0.15, 2.5, 12.5, link_mm=1.0, joint_deg=1.0),
        _camera_set("combined3", "Combined 3", 0.30, 5.0, 25.0, link_mm=2.5, joint_deg=1.0),
    )
}

#: Paper Table III, "Error magnitudes for EPEC at target", in mm:
#: (uncorrected mean, uncorrected std, corrected mean, corrected std).
PAPER_TABLE_III_MM: dict[str, tuple[float, float, float, float]] = {
    "arm1": (12.2, 0.7, 0.3, 0.01),
    "arm2": (23.0, 1.2, 0.9, 0.05),
    "arm3": (25.7, 1.5, 1.2, 0.07),
    "camera1": (3.3, 2.0, 0.06, 0.07),
    "camera2": (8.4, 5.4, 0.40, 0.45),
    "camera3": (15.9, 9.7, 1.50, 1.70),
    "combined1": (4.9, 1.0, 0.09, 0.04),
    "combined2": (10.8, 3.2, 0.50, 0.35),
    "combined3": (19.0, 9.4, 1.90, 1.80),
}


#: The kinds of error of Table II's columns, by the name ``--omit`` takes, and their sigma.
ERROR_KINDS: dict[str, str] = {
    "link_length": "link_length_sigma_m",
    "joint_angle": "joint_angle_sigma_rad",
    "camera_position": "camera_position_sigma_m",
    "camera_rotation": "camera_rotation_sigma_rad",
    "focal_length": "focal_length_sigma_px",
    "pixel_center": "pixel_center_sigma_px",
}


def without(es: ErrorSet, kinds) -> ErrorSet:
    """``es`` with the given kinds of error (keys of :data:`ERROR_KINDS`) set to zero (an
    ablation: which column of Table II drives a result)."""
    kinds = tuple(kinds)
    unknown = [k for k in kinds if k not in ERROR_KINDS]
    if unknown:
        raise InputError(f"unknown error kind(s) {', '.join(unknown)}; choose from "
                         f"{', '.join(ERROR_KINDS)}")
    if not kinds:
        return es
    from dataclasses import replace

    return replace(es, **{ERROR_KINDS[k]: 0.0 for k in kinds})


def error_set(name: str) -> ErrorSet:
    """The Table II set called ``name`` (``arm1`` ... ``combined3``, case-insensitive)."""
    key = name.strip().lower().replace(" ", "").replace("_", "")
    if key not in TABLE_II:
        raise InputError(f"unknown error set {name!r}; choose one of {', '.join(TABLE_II)}")
    return TABLE_II[key]


def set_generator(seed: int, set_name: str) -> np.random.Generator:
    """The generator for one error set: independent of the order in which sets are run."""
    index = list(TABLE_II).index(set_name) if set_name in TABLE_II else 99
    return np.random.default_rng([int(seed), index])


# ---------------------------------------------------------------------------------------------
# Arm errors
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ArmErrors:
    """DH parameter errors of one arm (shape (5,)) or of a batch of arms (shape (N, 5))."""

    delta_a_m: np.ndarray
    delta_d_m: np.ndarray
    delta_theta_offset_rad: np.ndarray

    @property
    def members(self) -> int:
        return 1 if self.delta_a_m.ndim == 1 else self.delta_a_m.shape[0]

    def member(self, index: int) -> ArmErrors:
        if self.delta_a_m.ndim == 1:
            return self
        return ArmErrors(self.delta_a_m[index], self.delta_d_m[index],
                         self.delta_theta_offset_rad[index])

    def apply(self, arm: Any) -> Any:
        """The perturbed ("hardware") copy of a nominal ``Arm`` (one member only)."""
        if self.delta_a_m.ndim != 1:
            raise ValueError("ArmErrors.apply needs one member; use .member(i)")
        a_m, d_m, theta_offset_rad = _arm_dh(arm)
        return arm.replace(
            a_m=a_m + self.delta_a_m,
            d_m=d_m + self.delta_d_m,
            theta_offset_rad=theta_offset_rad + self.delta_theta_offset_rad,
        )

    def to_dict(self) -> dict:
        return {
            "delta_a_m": np.asarray(self.delta_a_m).tolist(),
            "delta_d_m": np.asarray(self.delta_d_m).tolist(),
            "delta_theta_offset_rad": np.asarray(self.delta_theta_offset_rad).tolist(),
        }


def _arm_dh(arm: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The nominal DH ``a``, ``d`` and joint offsets of an ``Arm`` as (5,) arrays."""
    return (
        np.asarray(arm.a_m, dtype=float).copy(),
        np.asarray(arm.d_m, dtype=float).copy(),
        np.asarray(arm.theta_offset_rad, dtype=float).copy(),
    )


def draw_arm_errors(error_set: ErrorSet, rng: np.random.Generator,
                    members: int | None = None) -> ArmErrors:
    """Draw DH errors from Table II: ``a`` and ``d`` of each link with the link-length sigma,
    each joint offset with the joint-angle sigma. ``members=None`` draws one arm."""
    shape = (5,) if members is None else (members, 5)
    return ArmErrors(
        delta_a_m=rng.normal(0.0, 1.0, shape) * error_set.link_length_sigma_m,
        delta_d_m=rng.normal(0.0, 1.0, shape) * error_set.link_length_sigma_m,
        delta_theta_offset_rad=rng.normal(0.0, 1.0, shape) * error_set.joint_angle_sigma_rad,
    )


def perturb_arm(arm: Any, error_set: ErrorSet, rng: np.random.Generator) -> tuple[Any, ArmErrors]:
    """A perturbed copy of ``arm`` and the errors drawn for it (paper §4.2.1)."""
    errors = draw_arm_errors(error_set, rng)
    return errors.apply(arm), errors


# ---------------------------------------------------------------------------------------------
# Camera errors
# ---------------------------------------------------------------------------------------------


# the camera-change maths lives in epec_ground.calibration.camera_change (shared with the fit)


def draw_camera_errors(error_set: ErrorSet, rng: np.random.Generator,
                       members: int | None = None) -> CameraErrors:
    """Draw one camera's errors from Table II (``members=None``: one camera)."""
    vec = (3,) if members is None else (members, 3)
    scal = () if members is None else (members,)
    return CameraErrors(
        rotation_vector_rad=rng.normal(0.0, 1.0, vec) * error_set.camera_rotation_sigma_rad,
        position_m=rng.normal(0.0, 1.0, vec) * error_set.camera_position_sigma_m,
        d_hs_px=np.asarray(rng.normal(0.0, 1.0, scal) * error_set.focal_length_sigma_px),
        d_hc_px=np.asarray(rng.normal(0.0, 1.0, scal) * error_set.pixel_center_sigma_px),
        d_vs_px=np.asarray(rng.normal(0.0, 1.0, scal) * error_set.focal_length_sigma_px),
        d_vc_px=np.asarray(rng.normal(0.0, 1.0, scal) * error_set.pixel_center_sigma_px),
    )


@dataclass(frozen=True)
class StereoPairModels:
    """A left/right pair of camera models (rover frame)."""

    left: Any
    right: Any


def perturb_stereo(left: Any, right: Any, error_set: ErrorSet, rng: np.random.Generator,
                   eye: str = "RIGHT") -> tuple[StereoPairModels, CameraErrors]:
    """The perturbed pair: ``eye`` gets the drawn errors, the other camera stays nominal
    (paper §4.2.2). Returns the true pair and the errors."""
    errors = draw_camera_errors(error_set, rng)
    if eye.upper() == "RIGHT":
        return StereoPairModels(left, errors.apply(right)), errors
    if eye.upper() == "LEFT":
        return StereoPairModels(errors.apply(left), right), errors
    raise ValueError(f"eye must be LEFT or RIGHT, not {eye!r}")


# ---------------------------------------------------------------------------------------------
# The MER front hazcam pair
# ---------------------------------------------------------------------------------------------

#: The real Opportunity front hazcam left EDR whose CAHVORE model is the nominal left eye.
HAZCAM_LEFT_PRODUCT = "1F483288473EFFCMUFP1214L0M1.IMG"
#: Stereo baseline of the MER hazcams: the right eye sits this far along the image x axis.
HAZCAM_BASELINE_M = 0.10


def default_hazcam_label() -> Path:
    """Where the real hazcam label is: ``$EPEC_SHARED/data/mer`` or ``../shared/data/mer``."""
    import os

    root = Path(__file__).resolve().parents[2]
    shared = Path(os.environ.get("EPEC_SHARED", root.parent / "shared"))
    return shared / "data" / "mer" / HAZCAM_LEFT_PRODUCT


def hazcam_pair(label_path: str | Path | None = None,
                baseline_m: float = HAZCAM_BASELINE_M) -> StereoPairModels:
    """The nominal MER front hazcam pair: the left eye from the real CAHVORE label, the right
    eye the same camera moved ``baseline_m`` along the image x axis (H direction)."""
    from camera_models import load_model

    path = Path(label_path) if label_path is not None else default_hazcam_label()
    if not path.is_file():
        raise InputError("hazcam label not found (set EPEC_SHARED to the shared folder)",
                         path=path)
    left = load_model(path)
    right = left.transformed(np.eye(3), baseline_m * image_x_axis(left))
    return StereoPairModels(left, right)


# ---------------------------------------------------------------------------------------------
# Errors outside every parametric model (issue 29): what a real arm adds to Table II
# ---------------------------------------------------------------------------------------------

#: Lever arm (m) that turns a joint-angle error into a tool displacement for the magnitudes
#: below: the MB ring sits about 0.7 m from the shoulder at the stand-off poses.
UNMODELLED_LEVER_M = 0.7
#: The encoder error's cycles per radian of joint motion (drawn per joint in this range):
#: the ripple of a harmonic-drive/encoder pair, a few cycles per turn of the output.
ENCODER_CYCLES_PER_RAD = (4.0, 12.0)


@dataclass(frozen=True)
class UnmodelledErrors:
    """Arm errors no parametric model of the calibration holds (issue 29), each seeded:

    - cyclic encoder error: joint ``j`` reads ``q`` while it stands at
      ``q + encoder_amplitude_rad[j] * sin(encoder_cycles_per_rad[j] * q + phase)``;
    - thermal expansion that differs from sol to sol: every link length (``a``, ``d``)
      scaled by ``1 + s_sol``, ``s_sol ~ N(0, thermal_strain_sigma)`` drawn from ``seed``
      and the sol;
    - backlash that depends on the last move: a joint that last moved in the positive
      direction stands ``backlash_rad[j]`` short of the commanded angle, one that last moved
      negatively ``backlash_rad[j]`` beyond it (no last move: centred).

    :func:`draw_unmodelled_errors` sizes each kind by the tool displacement it causes.
    """

    encoder_amplitude_rad: np.ndarray
    encoder_cycles_per_rad: np.ndarray
    encoder_phase_rad: np.ndarray
    thermal_strain_sigma: float
    backlash_rad: np.ndarray
    seed: int

    def joint_error_rad(self, joints_rad, previous_rad=None) -> np.ndarray:
        """True minus read angle (5,) or (N, 5): encoder ripple plus backlash, the last
        move being from ``previous_rad`` to ``joints_rad``."""
        q = np.asarray(joints_rad, dtype=float)
        err = self.encoder_amplitude_rad * np.sin(self.encoder_cycles_per_rad * q
                                                  + self.encoder_phase_rad)
        if previous_rad is not None:
            err = err - self.backlash_rad * np.sign(q - np.asarray(previous_rad, dtype=float))
        return err

    def thermal_strain(self, sol: int | None) -> float:
        """This sol's relative link expansion ``s_sol`` (0 without a sol)."""
        if sol is None or self.thermal_strain_sigma == 0.0:
            return 0.0
        return float(np.random.default_rng([self.seed, 29, int(sol)]).normal(
            0.0, self.thermal_strain_sigma))

    def arm_on_sol(self, arm: Any, sol: int | None) -> Any:
        """The arm with this sol's thermal expansion of its link lengths."""
        s = self.thermal_strain(sol)
        if s == 0.0:
            return arm
        a_m, d_m, _ = _arm_dh(arm)
        return arm.replace(a_m=a_m * (1.0 + s), d_m=d_m * (1.0 + s))

    def forward(self, arm: Any, joints_rad, *, tool: str, gravity=None, sol: int | None = None,
                previous_rad=None):
        """The hardware's forward kinematics with these errors (``Arm.forward``'s pose)."""
        q = np.asarray(joints_rad, dtype=float)
        return self.arm_on_sol(arm, sol).forward(q + self.joint_error_rad(q, previous_rad),
                                                 tool=tool, gravity=gravity)

    def to_dict(self) -> dict:
        return {"encoder_amplitude_rad": np.asarray(self.encoder_amplitude_rad).tolist(),
                "encoder_cycles_per_rad": np.asarray(self.encoder_cycles_per_rad).tolist(),
                "encoder_phase_rad": np.asarray(self.encoder_phase_rad).tolist(),
                "thermal_strain_sigma": float(self.thermal_strain_sigma),
                "backlash_rad": np.asarray(self.backlash_rad).tolist(), "seed": int(self.seed)}

    @classmethod
    def from_dict(cls, data: dict) -> UnmodelledErrors:
        return cls(*(np.asarray(data[k], dtype=float) for k in (
            "encoder_amplitude_rad", "encoder_cycles_per_rad", "encoder_phase_rad")),
            float(data["thermal_strain_sigma"]), np.asarray(data["backlash_rad"], float),
            int(data["seed"]))


def draw_unmodelled_errors(seed: int, *, encoder_m: float = 5e-5, thermal_m: float = 5e-5,
                           backlash_m: float = 5e-5) -> UnmodelledErrors:
    """Draw :class:`UnmodelledErrors` whose tool displacements are about ``encoder_m``
    (ripple amplitude), ``thermal_m`` (1-sigma sol to sol) and ``backlash_m`` (half the
    dead band), each through :data:`UNMODELLED_LEVER_M`; per-joint sizes vary by a factor
    drawn in [0.5, 1.5]. A fraction of a tenth of a millimetre each by default."""
    rng = np.random.default_rng([int(seed), 29])
    lever = UNMODELLED_LEVER_M

    def sizes(total_m):
        return rng.uniform(0.5, 1.5, 5) * total_m / lever

    return UnmodelledErrors(
        encoder_amplitude_rad=sizes(encoder_m),
        encoder_cycles_per_rad=rng.uniform(*ENCODER_CYCLES_PER_RAD, 5),
        encoder_phase_rad=rng.uniform(0.0, 2 * np.pi, 5),
        thermal_strain_sigma=float(thermal_m / lever),
        backlash_rad=sizes(backlash_m), seed=int(seed))
