"""A synthetic rover: perturbed "hardware" that writes a sol's downlink and executes uplinks
(paper §4.2.1 simulation environment, §5.2 ground-in-the-loop experiment).

The rover holds the nominal models (what the ground software believes: the MER flight arm
calibration and the front hazcam pair of :func:`~epec_ground.sim.perturb.hazcam_pair`) and a
perturbed copy of each (the hardware), drawn from one Table II error set with an explicit
seed. Its chassis is tilted (roll and pitch drawn with ``TILT_SIGMA_RAD``), which gives the
gravity vector of the labels and the sag of the true arm.

A sol with targets (:meth:`SyntheticRover.render_sol`):

1. each target is a true point in front of the rover, in both hazcam images and inside the
   IDD workspace, with the MB face turned toward the cameras; its *designated* position is
   what the nominal stereo pair triangulates from the pixels where the true cameras see it
   (as an operator designates it in the downlinked pair);
2. the arm is commanded (nominal inverse kinematics with gravity compensation) to a
   pre-placement pose ``standoff_m`` behind the designated target along the approach; the
   encoders read the commanded angles (zero steady-state servo error, paper §4.2.1) and the
   true arm, sagging under gravity, puts the MB somewhere else;
3. the stereo pair is rendered through the TRUE cameras at the TRUE pose and written as
   PDS3 EDRs whose labels carry the NOMINAL camera models, the encoder angles and gravity;
4. ``targets.yaml`` lists the designated targets with the pair that imaged each, and the
   truth (true poses, ring centres, targets, perturbed models, seed) goes to a file OUTSIDE
   the downlink directory, so that nothing the ground tool reads can leak it.

:meth:`SyntheticRover.execute` moves the true arm to uplinked joint angles, reports the true
final placement error of each target beside the error the uncorrected command would have
had, and renders the verification downlink of the next sol (paper Table IV).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from epec_ground.base.errors import InputError, UnreachableError
from epec_ground.base.plain import plain_tree
from epec_ground.config import FiducialConfig
from epec_ground.downlink.targets import Target, TargetSet, write_targets
from epec_ground.sim.perturb import (
    ArmErrors,
    CameraErrors,
    StereoPairModels,
    UnmodelledErrors,
    draw_arm_errors,
    draw_camera_errors,
    error_set,
    hazcam_pair,
    without,
)
from epec_ground.sim.truth import TRUTH_SCHEMA, SimTruth, TargetTruth, load_truth, write_truth
from epec_ground.sim.world import (
    HAZCAM_IMAGE_SHAPE,
    SimulationModels,
    designate,
    facing_cameras,
    in_view,
)

#: Rover roll and pitch sigma (a plausible parking tilt; real labels show 5-10 degrees).
TILT_SIGMA_RAD = np.radians(4.0)
#: Pre-placement stand-off behind the target along the approach.
STANDOFF_M = 0.03
#: Where targets are drawn (rover frame, metres): a box in front of the rover around the
#: hazcams' mean boresight, inside the IDD workspace and above the ground (z = 0.29 m).
TARGET_BOX_M = ((0.86, 1.10), (-0.22, 0.22), (0.02, 0.20))
#: Kept this far from the image edges (pixels) so the whole ring is in both images.
EDGE_MARGIN_PX = 96.0
#: Image size of the MER hazcams (lines, samples).
IMAGE_SHAPE = HAZCAM_IMAGE_SHAPE
#: Condition presets of ``conditions="mixed"`` (all of them leave the ring detectable).
MIXED_PRESETS = ("nominal", "noise", "blur", "shadow", "glare", "occlusion",
                 "reversed_polarity", "exposure_high")
#: Spacecraft clock at sol 0 (seconds) and the length of a sol (s): MER-like product ids.
SCLK_AT_SOL0_S = {"MER1": 128_187_497.0, "MER2": 126_353_000.0}
SOL_S = 88_775.244
#: Spacecraft clock offset into the sol of the first image (about 12:20 local time).
FIRST_IMAGE_OFFSET_S = 45_600.0
#: Seconds between two pairs (one arm motion each) and between left and right eyes.
PAIR_INTERVAL_S = 240.0
EYE_INTERVAL_S = 0.024
_VEHICLE_DIGIT = {"MER1": "1", "MER2": "2"}


# ---------------------------------------------------------------------------------------------
# small helpers
# ---------------------------------------------------------------------------------------------


def gravity_from_tilt(roll_rad: float, pitch_rad: float) -> np.ndarray:
    """Unit gravity in the rover frame (+z down) of a chassis rolled about +x and pitched
    about +y: ``g = (R_y(pitch) R_x(roll))^T (0, 0, 1)``."""
    cr, sr, cp, sp = np.cos(roll_rad), np.sin(roll_rad), np.cos(pitch_rad), np.sin(pitch_rad)
    rot_x = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    rot_y = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    g = (rot_y @ rot_x).T @ np.array([0.0, 0.0, 1.0])
    return g / np.linalg.norm(g)


def sclk_s(vehicle: str, sol: int, index: int) -> float:
    """Spacecraft clock of the ``index``-th pair of ``sol`` (MER-like, seconds)."""
    return float(np.round(SCLK_AT_SOL0_S.get(vehicle, 128_187_497.0) + sol * SOL_S
                          + FIRST_IMAGE_OFFSET_S + index * PAIR_INTERVAL_S, 3))


def _base36(value: int, width: int) -> str:
    digits = "0123456789ABCDEFGHIJKLMNOPQRSTUVWXYZ"
    out = ""
    for _ in range(width):
        value, rem = divmod(value, 36)
        out = digits[rem] + out
    return out


def product_id(vehicle: str, sclk: float, eye: str, sol: int, index: int) -> str:
    """A MER front hazcam EDR product id, e.g. ``1F483288473EFFSM0AP1214L0M1``:
    vehicle digit, F (front hazcam), the clock's integer seconds, EFF (full-frame EDR), a
    site/drive code, the sequence (P + 4 digits from the sol), the eye, 0M1."""
    site_drive = "SM" + _base36(index, 2)
    sequence = f"P{1000 + sol % 9000:04d}"
    return (f"{_VEHICLE_DIGIT.get(vehicle, '1')}F{int(sclk):09d}EFF{site_drive}{sequence}"
            f"{eye[0].upper()}0M1")


# ---------------------------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SimTarget:
    """A target: true position, what the ground designates, and the approach (unit)."""

    id: str
    true_position_m: np.ndarray
    designated_position_m: np.ndarray
    approach: np.ndarray
    tool: str = "MB"


@dataclass(frozen=True)
class SimObservation:
    """One stereo pair the rover took, with its truth."""

    target_id: str | None
    left_product_id: str
    right_product_id: str
    sclk_s: float
    motion_counter: tuple[int, ...]
    joints_rad: np.ndarray                 # encoder angles = commanded angles
    true_rover_T_tool: np.ndarray          # the pose rendered (true arm, with sag)
    kinematic_position_m: np.ndarray       # nominal FK with sag of the encoder angles
    true_ring_center_left_px: np.ndarray
    true_ring_center_right_px: np.ndarray
    visible: bool
    conditions: str
    left_path: Path | None = None
    right_path: Path | None = None

    @property
    def true_position_m(self) -> np.ndarray:
        return self.true_rover_T_tool[:3, 3]

    @property
    def true_correction_m(self) -> np.ndarray:
        """What a perfect measurement would give: kinematic - true fiducial position."""
        return self.kinematic_position_m - self.true_position_m

    def to_dict(self) -> dict:
        return {
            "target_id": self.target_id,
            "left_product_id": self.left_product_id,
            "right_product_id": self.right_product_id,
            "sclk_s": self.sclk_s,
            "motion_counter": list(self.motion_counter),
            "joints_rad": self.joints_rad,
            "true_rover_T_tool": self.true_rover_T_tool,
            "true_position_m": self.true_position_m,
            "kinematic_position_m": self.kinematic_position_m,
            "true_correction_m": self.true_correction_m,
            "true_ring_center_left_px": self.true_ring_center_left_px,
            "true_ring_center_right_px": self.true_ring_center_right_px,
            "visible": self.visible,
            "conditions": self.conditions,
        }


@dataclass(frozen=True)
class SimSol:
    """What :meth:`SyntheticRover.render_sol` wrote."""

    sol: int
    out_dir: Path
    truth_path: Path
    targets_path: Path
    targets: tuple[SimTarget, ...]
    observations: tuple[SimObservation, ...]


@dataclass(frozen=True)
class Placement:
    """The true outcome of one uplinked command (paper Table IV, from truth)."""

    target_id: str
    uplink_path: Path
    joints_rad: np.ndarray
    true_position_m: np.ndarray
    true_target_m: np.ndarray
    final_error_m: float
    uncorrected_error_m: float
    commanded_position_m: np.ndarray

    def to_dict(self) -> dict:
        return {
            "target_id": self.target_id,
            "uplink": str(self.uplink_path),
            "final_error_mm": self.final_error_m * 1e3,
            "uncorrected_error_mm": self.uncorrected_error_m * 1e3,
            "final_error_m": self.final_error_m,
            "uncorrected_error_m": self.uncorrected_error_m,
            "true_position_m": plain_tree(self.true_position_m),
            "true_target_m": plain_tree(self.true_target_m),
            "joints_rad": plain_tree(self.joints_rad),
        }


@dataclass(frozen=True)
class ExecuteResult:
    """What :meth:`SyntheticRover.execute` did: placements and the verification sol."""

    placements: tuple[Placement, ...]
    verification: SimSol | None = None


# ---------------------------------------------------------------------------------------------
# the rover
# ---------------------------------------------------------------------------------------------


class SyntheticRover:
    """Nominal and perturbed arm and hazcams of one simulated vehicle (see module docstring).

    Parameters
    ----------
    vehicle : ``MER1`` or ``MER2`` (the flight arm calibration of the nominal model).
    error_set_name : a Table II set name (``combined1`` ...): the hardware's errors.
    seed : the seed of everything drawn for this rover (errors, tilt, targets, noise).
    conditions : ``clean`` (noise-free images) or ``mixed`` (a preset per pair drawn from
        :data:`MIXED_PRESETS`), or any preset name of :class:`~epec_ground.sim.conditions.
        Conditions`.
    label_path : the real hazcam label the nominal cameras come from (default ../shared).
    perturbed_eye : which camera gets the camera errors (paper §4.2.2: one of the two).
    omit : kinds of error left out of the set (keys of ``perturb.ERROR_KINDS``), e.g.
        ``("pixel_center",)`` for a pair whose epipolar alignment passes the ray-gap check.
    hardware_seed : when given, the hardware's errors come from it (not from ``seed``) and
        the rover parks with a fresh tilt every sol (drawn from it and the sol): one
        hardware over many sols, as the in-situ calibration needs (``--hardware-seed``).
    unmodelled : optional :class:`~epec_ground.sim.perturb.UnmodelledErrors` (cyclic
        encoder error, sol-to-sol thermal expansion, backlash from the last move: errors no
        calibration model holds, issue 29), applied in :meth:`true_pose`; recorded in the
        truth file.
    """

    def __init__(self, vehicle: str = "MER1", error_set_name: str = "combined1", seed: int = 0,
                 conditions: str = "clean", label_path=None, perturbed_eye: str = "RIGHT",
                 fiducial: FiducialConfig | None = None, *, omit: Sequence[str] = (),
                 hardware_seed: int | None = None, unmodelled=None, _errors=None):
        from epec_ground.arm import load_arm

        self.vehicle = vehicle
        self.omit = tuple(omit)
        self.error_set = without(error_set(error_set_name), self.omit)
        self.seed = int(seed)
        self.conditions = conditions
        if conditions != "mixed":  # fail before anything is drawn or written
            from epec_ground.sim.conditions import Conditions

            Conditions.preset(conditions)
        self.perturbed_eye = perturbed_eye.upper()
        self.fiducial = fiducial or FiducialConfig()
        self.tool = self.fiducial.tool
        self.nominal_arm = load_arm(vehicle)
        self.nominal_cameras = hazcam_pair(label_path)
        self.world = SimulationModels(self.nominal_arm, self.nominal_cameras, self.tool,
                                      self.perturbed_eye, IMAGE_SHAPE)
        self.hardware_seed = None if hardware_seed is None else int(hardware_seed)
        if _errors is None:
            rng = np.random.default_rng([self.seed if hardware_seed is None
                                         else self.hardware_seed, 0])
            arm_errors = draw_arm_errors(self.error_set, rng)
            camera_errors = draw_camera_errors(self.error_set, rng)
            roll, pitch = rng.normal(0.0, TILT_SIGMA_RAD, 2)
        else:
            arm_errors, camera_errors, (roll, pitch) = _errors
        self.arm_errors: ArmErrors = arm_errors
        self.camera_errors: CameraErrors = camera_errors
        self.tilt_rad = (float(roll), float(pitch))
        self.gravity = gravity_from_tilt(float(roll), float(pitch))
        self.true_arm = arm_errors.apply(self.nominal_arm)
        self.unmodelled = unmodelled
        #: the sol being rendered or executed (the thermal state of the unmodelled errors)
        self.sol: int | None = None
        left, right = self.nominal_cameras.left, self.nominal_cameras.right
        if self.perturbed_eye == "RIGHT":
            self.true_cameras = StereoPairModels(left, camera_errors.apply(right))
        else:
            self.true_cameras = StereoPairModels(camera_errors.apply(left), right)

    # ------------------------------------------------------------------ truth round trip
    def models_truth(self) -> dict:
        """The rover's hardware truth (what the truth file records about the models)."""
        extra = {} if self.unmodelled is None else {"unmodelled": self.unmodelled.to_dict()}
        return {
            "vehicle": self.vehicle,
            "error_set": self.error_set.name,
            "omitted_errors": list(self.omit),
            "seed": self.seed,
            "hardware_seed": self.hardware_seed,
            "conditions": self.conditions,
            "perturbed_eye": self.perturbed_eye,
            "tilt_rad": {"roll": self.tilt_rad[0], "pitch": self.tilt_rad[1]},
            "gravity": self.gravity,
            "arm_errors": self.arm_errors.to_dict(),
            "camera_errors": self.camera_errors.to_dict(),
            "true_arm": {"a_m": self.true_arm.a_m, "d_m": self.true_arm.d_m,
                         "alpha_rad": self.true_arm.alpha_rad,
                         "theta_offset_rad": self.true_arm.theta_offset_rad},
            "true_cameras": {"left": self.true_cameras.left.to_dict(),
                             "right": self.true_cameras.right.to_dict()},
            "nominal_cameras": {"left": self.nominal_cameras.left.to_dict(),
                                "right": self.nominal_cameras.right.to_dict()},
            **extra,
        }

    @classmethod
    def from_truth(cls, truth_path: str | Path, label_path=None) -> SyntheticRover:
        """The rover a truth file describes (its recorded errors, not a fresh draw)."""
        rover_part = load_truth(truth_path).rover
        try:
            arm = rover_part.arm_errors
            cam = rover_part.camera_errors
            errors = (
                ArmErrors(np.asarray(arm["delta_a_m"], float), np.asarray(arm["delta_d_m"], float),
                          np.asarray(arm["delta_theta_offset_rad"], float)),
                CameraErrors(*(np.asarray(cam[k], float) for k in (
                    "rotation_vector_rad", "position_m", "d_hs_px", "d_hc_px", "d_vs_px",
                    "d_vc_px"))),
                (rover_part.tilt_rad.roll, rover_part.tilt_rad.pitch),
            )
            rover = cls(rover_part.vehicle, rover_part.error_set, rover_part.seed,
                        rover_part.conditions, label_path, rover_part.perturbed_eye,
                        omit=rover_part.omitted_errors, hardware_seed=rover_part.hardware_seed,
                        unmodelled=None if rover_part.unmodelled is None else
                        UnmodelledErrors.from_dict(rover_part.unmodelled), _errors=errors)
            recorded = np.asarray(rover_part.true_cameras[rover.perturbed_eye.lower()]["c"])
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"truth file is missing or has a bad rover entry ({exc})",
                             path=truth_path) from exc
        rebuilt = np.asarray(getattr(rover.true_cameras, rover.perturbed_eye.lower()).c)
        if not np.allclose(recorded, rebuilt, atol=1e-12):
            raise InputError("truth file's perturbed camera does not match its recorded errors "
                             "(different hazcam label?)", path=truth_path)
        return rover

    # ------------------------------------------------------------------ geometry
    def _conditions_for(self, rng: np.random.Generator):
        from epec_ground.sim.conditions import Conditions

        name = self.conditions
        if name == "mixed":
            name = MIXED_PRESETS[int(rng.integers(len(MIXED_PRESETS)))]
        return Conditions.preset(name)

    def designate(self, true_positions_m: np.ndarray) -> np.ndarray:
        """What the nominal stereo pair triangulates from the true cameras' pixels (K, 3)."""
        return designate(self.world, self.true_cameras, true_positions_m)

    def _in_view(self, cameras: StereoPairModels, points_m: np.ndarray) -> bool:
        return bool(np.all(in_view(self.world, points_m, EDGE_MARGIN_PX, cameras=cameras)))

    def command_joints(self, position_m, approach, seed_rad=None) -> np.ndarray:
        """Nominal inverse kinematics with gravity compensation (what the rover would run)."""
        return np.asarray(self.nominal_arm.inverse(np.asarray(position_m, float),
                                                   np.asarray(approach, float), tool=self.tool,
                                                   seed=seed_rad, gravity=self.gravity))

    def true_pose(self, joints_rad, previous_rad=None) -> np.ndarray:
        """The true tool pose (4, 4): perturbed arm, sagging under the rover's gravity; with
        :attr:`unmodelled` errors, at this sol's temperature (:attr:`sol`) and with the
        backlash of the move from ``previous_rad``."""
        q = np.asarray(joints_rad, float)
        if self.unmodelled is not None:
            return self.unmodelled.forward(self.true_arm, q, tool=self.tool,
                                           gravity=self.gravity, sol=self.sol,
                                           previous_rad=previous_rad).rover_T_tool
        return self.true_arm.forward(q, tool=self.tool, gravity=self.gravity).rover_T_tool

    def draw_targets(self, count: int, rng: np.random.Generator, first_index: int = 1,
                     max_tries: int = 2000) -> list[SimTarget]:
        """``count`` targets in the box :data:`TARGET_BOX_M`, at least 8 cm apart, in both
        images (true and nominal cameras) at the target and the stand-off pose, and
        reachable by the nominal arm at both."""
        box = np.asarray(TARGET_BOX_M)
        targets: list[SimTarget] = []
        for _ in range(max_tries):
            if len(targets) == count:
                break
            true_p = rng.uniform(box[:, 0], box[:, 1])
            if any(np.linalg.norm(true_p - t.true_position_m) < 0.08 for t in targets):
                continue
            approach = facing_cameras(self.world, true_p)[0]
            standoff = true_p - STANDOFF_M * approach
            if not (self._in_view(self.true_cameras, np.stack([true_p, standoff]))
                    and self._in_view(self.nominal_cameras, np.stack([true_p, standoff]))):
                continue
            designated = self.designate(true_p)[0]
            try:
                self.command_joints(designated, approach)
                self.command_joints(designated - STANDOFF_M * approach, approach)
            except UnreachableError:
                continue
            targets.append(SimTarget(f"T{first_index + len(targets)}", true_p, designated,
                                     approach, self.tool))
        if len(targets) < count:
            raise UnreachableError(f"could place only {len(targets)} of {count} targets in "
                                   f"the hazcam view inside the IDD workspace")
        return targets

    # ------------------------------------------------------------------ imaging
    def _image_pair(self, out_dir: Path, sol: int, index: int, joints_rad: np.ndarray,
                    target_id: str | None, rng: np.random.Generator,
                    previous_rad=None) -> SimObservation:
        """Render and write one stereo pair at the given encoder angles (reached from
        ``previous_rad``: the backlash of :attr:`unmodelled`)."""
        from epec_ground.downlink.pds3 import write_pds3
        from epec_ground.sim.render import render_pair

        conditions = self._conditions_for(rng)
        self.sol = int(sol)
        pose = self.true_pose(joints_rad, previous_rad)
        render = render_pair(self.true_cameras.left, self.true_cameras.right, pose,
                             self.fiducial, conditions, rng, image_shape=IMAGE_SHAPE,
                             terrain_seed=self.seed)
        clock = sclk_s(self.vehicle, sol, index)
        counter = (1, 0, (sol % 100) * 100 + index + 1, 0, 0)
        ids, paths = {}, {}
        for eye, eye_render, model, dt in (
            ("LEFT", render.left, self.nominal_cameras.left, 0.0),
            ("RIGHT", render.right, self.nominal_cameras.right, EYE_INTERVAL_S),
        ):
            pid = product_id(self.vehicle, clock, eye, sol, index)
            path = out_dir / f"{pid}.IMG"
            write_pds3(path, eye_render.image_dn, product_id=pid, vehicle=self.vehicle,
                       instrument_id=f"FRONT_HAZCAM_{eye}", sol=sol, sclk_s=clock + dt,
                       motion_counter=counter, camera_model=model, joints_rad=joints_rad,
                       gravity=self.gravity,
                       extra={"MISSION_NAME": "MARS EXPLORATION ROVER",
                              "INSTRUMENT_NAME": f"FRONT HAZARD AVOIDANCE CAMERA {eye}",
                              "PRODUCER_INSTITUTION_NAME": "EPEC GROUND SYNTHETIC ROVER"})
            ids[eye], paths[eye] = pid, path
        kinematic = self.nominal_arm.forward(joints_rad, tool=self.tool,
                                             gravity=self.gravity).position
        return SimObservation(target_id, ids["LEFT"], ids["RIGHT"], clock, counter,
                           np.asarray(joints_rad, float), pose, kinematic,
                           render.left.ring_center_px, render.right.ring_center_px,
                           bool(render.left.visible and render.right.visible), conditions.name,
                           paths["LEFT"], paths["RIGHT"])

    def _write_targets(self, out_dir: Path, targets: Sequence[SimTarget],
                       observations: Sequence[SimObservation]) -> Path:
        """``targets.yaml`` through :mod:`epec_ground.downlink.targets`, with the designated
        values exactly as drawn (not re-normalized: the file is what the operator sent)."""
        by_target = {o.target_id: (o.left_product_id, o.right_product_id)
                     for o in observations if o.target_id}
        designated = TargetSet.model_construct(vehicle=self.vehicle, targets=tuple(
            Target.model_construct(id=t.id, position_m=tuple(plain_tree(t.designated_position_m)),
                                   approach=tuple(plain_tree(t.approach)), tool=t.tool,
                                   observations=by_target.get(t.id, ()))
            for t in targets))
        return write_targets(out_dir / "targets.yaml", designated)

    def _write_truth(self, truth_path: Path, sol: int, kind: str,
                     targets: Sequence[SimTarget], observations: Sequence[SimObservation],
                     placements: Sequence[Placement] | None = None) -> None:
        write_truth(
            truth_path, schema=TRUTH_SCHEMA, kind=kind, sol=sol, rover=self.models_truth(),
            targets=[{"id": t.id, "tool": t.tool, "true_position_m": t.true_position_m,
                      "designated_position_m": t.designated_position_m,
                      "approach": t.approach} for t in targets],
            observations=[o.to_dict() for o in observations],
            placements=None if placements is None else [p.to_dict() for p in placements])

    # ------------------------------------------------------------------ public API
    def render_sol(self, out_dir: str | Path, sol: int, targets: int = 3,
                   truth_path: str | Path | None = None, monitoring_pairs: int = 0
                   ) -> SimSol:
        """Write one sol's downlink into ``out_dir`` and its truth outside it.

        ``targets`` designated targets, each imaged once from its stand-off pose; with
        ``targets=0`` the sol is a monitoring sol: ``monitoring_pairs`` (default 2) pairs of
        the arm at random visible poses and a ``targets.yaml`` with no targets.
        """
        out_dir = Path(out_dir)
        truth_path = default_truth_path(out_dir, sol) if truth_path is None else Path(truth_path)
        _check_truth_outside(out_dir, truth_path)
        if targets < 0:
            raise InputError(f"--targets must be >= 0, got {targets}")
        _check_empty_downlink_dir(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        if self.hardware_seed is not None:   # the rover drove: this sol's parking tilt
            roll, pitch = np.random.default_rng([self.hardware_seed, 3, int(sol)]).normal(
                0.0, TILT_SIGMA_RAD, 2)
            self.tilt_rad = (float(roll), float(pitch))
            self.gravity = gravity_from_tilt(float(roll), float(pitch))
        rng = np.random.default_rng([self.seed, 1, int(sol)])
        sim_targets = self.draw_targets(targets, rng)
        observations = []
        previous = None   # the arm leaves its stowed pose first: no backlash yet
        for index, target in enumerate(sim_targets):
            standoff = target.designated_position_m - STANDOFF_M * target.approach
            joints = self.command_joints(standoff, target.approach)
            observations.append(self._image_pair(out_dir, sol, index, joints, target.id, rng,
                                                 previous))
            previous = joints
        if targets == 0:
            poses = self.draw_targets(monitoring_pairs or 2, rng)
            for index, pose in enumerate(poses):
                joints = self.command_joints(pose.designated_position_m, pose.approach)
                observations.append(self._image_pair(out_dir, sol, index, joints, None, rng))
        targets_path = self._write_targets(out_dir, sim_targets, observations)
        self._write_truth(truth_path, sol, "sol", sim_targets, observations)
        return SimSol(sol, out_dir, truth_path, targets_path, tuple(sim_targets),
                      tuple(observations))

    def execute(self, uplink_paths: Sequence[str | Path], truth_path: str | Path,
                out_dir: str | Path | None = None, sol: int | None = None,
                verification_truth_path: str | Path | None = None) -> ExecuteResult:
        """Move the true arm to each uplinked command; return the true placement errors.

        With ``out_dir``, render the verification downlink there (a stereo pair per target
        at the commanded pose, labels with the uplinked encoder angles, a ``targets.yaml``
        with the same target ids) for ``sol`` (default: the uplinks' sol + 1), and write its
        truth outside it.
        """
        from epec_ground.uplink import read_uplink

        truth = load_truth(truth_path)
        targets = {t.id: t for t in truth.targets}
        placements, sols = [], set()
        for path in uplink_paths:
            doc = read_uplink(path)
            if doc.vehicle != self.vehicle:
                raise InputError(f"uplink is for {doc.vehicle}, the truth file's rover is "
                                 f"{self.vehicle}", path=path)
            if doc.target_id not in targets:
                raise InputError(f"target {doc.target_id!r} is not in the truth file "
                                 f"{truth_path}", path=path)
            target = targets[doc.target_id]
            _check_uplink_matches_truth(path, doc, truth, target, truth_path)
            joints = np.asarray(doc.command.joints_rad, float)
            true_target = np.asarray(target.true_position_m, float)
            self.sol = int(doc.sol)
            # the arm moves in from the stand-off pose it was imaged at (backlash)
            standoff = self.command_joints(np.asarray(target.designated_position_m, float)
                                           - STANDOFF_M * np.asarray(target.approach, float),
                                           target.approach, seed_rad=joints)
            reached = self.true_pose(joints, standoff)[:3, 3]
            uncorrected_joints = self.command_joints(target.designated_position_m,
                                                     target.approach, seed_rad=joints)
            uncorrected = self.true_pose(uncorrected_joints, standoff)[:3, 3]
            placements.append(Placement(
                doc.target_id, Path(path), joints, reached, true_target,
                float(np.linalg.norm(reached - true_target)),
                float(np.linalg.norm(uncorrected - true_target)),
                np.asarray(doc.command.position_m, float)))
            sols.add(int(doc.sol))
        verification = None
        if out_dir is not None and placements:
            verify_sol = (max(sols) + 1) if sol is None else int(sol)
            if verify_sol <= max(sols):
                raise InputError(f"--sol {verify_sol}: the verification sol must follow the "
                                 f"commands' sol {max(sols)}")
            written = default_truth_path(Path(out_dir), verify_sol) \
                if verification_truth_path is None else Path(verification_truth_path)
            if written.exists() and written.resolve() == Path(truth_path).resolve():
                raise InputError("the verification sol's truth would overwrite the truth file "
                                 "executed from (give another --sol or --verification-truth)",
                                 path=written)
            verification = self._render_verification(Path(out_dir), verify_sol, placements,
                                                     targets, verification_truth_path)
        return ExecuteResult(tuple(placements), verification)

    def _render_verification(self, out_dir: Path, sol: int, placements: Sequence[Placement],
                             targets: dict[str, TargetTruth], truth_path: str | Path | None
                             ) -> SimSol:
        truth_path = default_truth_path(out_dir, sol) if truth_path is None else Path(truth_path)
        _check_truth_outside(out_dir, truth_path)
        _check_empty_downlink_dir(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        rng = np.random.default_rng([self.seed, 2, int(sol)])
        sim_targets, observations = [], []
        for index, placement in enumerate(placements):
            t = targets[placement.target_id]
            sim_targets.append(SimTarget(t.id, np.asarray(t.true_position_m, float),
                                         np.asarray(t.designated_position_m, float),
                                         np.asarray(t.approach, float), t.tool))
            observations.append(self._image_pair(out_dir, sol, index, placement.joints_rad,
                                                 placement.target_id, rng))
        targets_path = self._write_targets(out_dir, sim_targets, observations)
        self._write_truth(truth_path, sol, "verification", sim_targets, observations,
                          placements)
        return SimSol(sol, out_dir, truth_path, targets_path, tuple(sim_targets),
                      tuple(observations))


#: An uplink answers a truth file's target when its designated point is the target's own.
DESIGNATED_MATCH_M = 1e-9


def _check_uplink_matches_truth(path, doc, truth: SimTruth, target: TargetTruth,
                                truth_path) -> None:
    """Refuse an uplink of another sol, or of another place that merely shares the target
    id (a sol-100 T1 executed against sol 698's truth moved the arm 19 cm off)."""
    if int(doc.sol) != truth.sol:
        raise InputError(f"uplink is for sol {doc.sol}, the truth file {truth_path} is sol "
                         f"{truth.sol}'s", path=path)
    offset_m = float(np.linalg.norm(np.asarray(doc.designated_position_m, float)
                                    - np.asarray(target.designated_position_m, float)))
    if not offset_m <= DESIGNATED_MATCH_M:
        raise InputError(f"uplink's designated point for {doc.target_id} is {offset_m * 1e3:.1f}"
                         f" mm from that target in the truth file {truth_path}", path=path)


def default_truth_path(out_dir: str | Path, sol: int) -> Path:
    """``DIR/../truth_<sol>.yaml``: beside the downlink directory, never inside it."""
    out_dir = Path(out_dir).resolve()
    return out_dir.parent / f"truth_{int(sol)}.yaml"


def _check_empty_downlink_dir(out_dir: Path) -> None:
    """The rover writes a downlink only into a folder that holds none yet, so products of an
    earlier (larger) run are never mixed into the new sol."""
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        return
    held = [p.name for p in out_dir.iterdir()
            if p.suffix.lower() == ".img" or p.name == "targets.yaml"]
    if held:
        raise InputError(f"already holds a downlink ({len(held)} files such as {held[0]}); "
                         "choose an empty folder", path=out_dir)


def _check_truth_outside(out_dir: Path, truth_path: Path) -> None:
    out = Path(out_dir).resolve()
    truth = Path(truth_path).resolve()
    if truth == out or out in truth.parents:
        raise InputError("the truth file must be outside the downlink directory (the ground "
                         "tool must never read it)", path=truth_path)


__all__ = ["ExecuteResult", "Placement", "SimObservation", "SimSol", "SimTarget",
           "SyntheticRover", "default_truth_path", "gravity_from_tilt", "load_truth",
           "product_id", "sclk_s"]
