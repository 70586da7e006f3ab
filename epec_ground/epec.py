"""The EPEC algorithm (paper §3, Figures 1-2): measure the fiducial, correct the command,
verify the placement.

1. :func:`measure` (§3.2, §3.3): the kinematic fiducial pose from the label's encoder angles
   (with gravity sag), the ring detected in both eyes through each eye's camera model, the
   two centres unprojected and triangulated (eq. 4), the ray gap, and the correction vector
   ``correction_m = kinematic_position - vision_position`` (SPEC §1).
2. :func:`correct` (§3.4): the command point ``designated_target + correction_m`` through
   inverse kinematics (with sag, seeded by the imaged joints), with the command-side checks.
3. :func:`verify` (§5.2, Table IV): a pair that images the arm at an uplinked command gives
   the final error between the designated target and the detected fiducial.

The functions take products, models and configuration and return small frozen dataclasses;
they read and write no files.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from camera_models import CameraModelError, triangulate_pixels
from epec_ground.base.errors import DetectionError, InputError, UnreachableError
from epec_ground.checks import (
    Check,
    check_correction_magnitude,
    check_detection,
    check_ik_consistency,
    check_joint_limits,
    check_joint_step,
    check_polarity,
    check_ray_gap,
    check_reachability,
)
from epec_ground.config import EpecConfig
from epec_ground.fiducial import Detection, detect_ring, predicted_center_px


def _frozen(array, shape=None) -> np.ndarray | None:
    if array is None:
        return None
    out = np.array(array, dtype=float)
    if shape is not None:
        out = out.reshape(shape)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class Measurement:
    """The fiducial measured in one stereo pair (paper §3.2-§3.3).

    Positions are in the rover frame (metres), pixels in the JPL convention. The vision
    fields are None when the ring was not found in both eyes or the rays do not intersect.
    ``checks`` are the measurement-side checks; :attr:`accepted` is True when they all
    passed and a correction exists.
    """

    vehicle: str
    sol: int
    sclk_s: float
    camera: str
    left_product_id: str
    right_product_id: str
    tool: str
    joints_rad: np.ndarray
    gravity: np.ndarray | None
    rover_T_tool: np.ndarray
    kinematic_position_m: np.ndarray
    kinematic_approach: np.ndarray
    detection_left: Detection | None
    detection_right: Detection | None
    left_px: np.ndarray | None
    right_px: np.ndarray | None
    predicted_left_px: np.ndarray | None
    predicted_right_px: np.ndarray | None
    vision_position_m: np.ndarray | None
    ray_gap_m: float | None
    correction_m: np.ndarray | None
    checks: tuple[Check, ...]

    @property
    def product_ids(self) -> tuple[str, str]:
        return (self.left_product_id, self.right_product_id)

    @property
    def accepted(self) -> bool:
        return self.correction_m is not None and all(c.passed is not False for c in self.checks)

    @property
    def reasons(self) -> tuple[str, ...]:
        """One line per failed check."""
        return tuple(c.reason() for c in self.checks if c.passed is False)

    def with_checks(self, *extra: Check) -> Measurement:
        """A copy with more checks appended (e.g. the history vicinity check)."""
        return dataclasses.replace(self, checks=self.checks + tuple(extra))


@dataclass(frozen=True, eq=False)
class Command:
    """A corrected command for one target (paper §3.4), with the checks it passed or failed.

    ``position_m = designated_position_m + correction_m``; ``joints_rad`` is None when
    inverse kinematics found no solution. ``source`` is ``fresh`` (this sol's measurement)
    or ``history`` (an earlier correction nearby, paper §3: "a previously calculated
    correction vector can be used locally").
    """

    target_id: str
    tool: str
    designated_position_m: np.ndarray
    approach: np.ndarray
    correction_m: np.ndarray
    position_m: np.ndarray
    joints_rad: np.ndarray | None
    gravity: np.ndarray | None
    source: str
    observations: tuple[str, ...]
    checks: tuple[Check, ...]
    #: ``epec_ground.uncertainty.PlacementUncertainty`` once stated (the pipeline adds it
    #: with its ``placement_uncertainty`` check, :meth:`with_uncertainty`).
    uncertainty: object | None = None

    @property
    def accepted(self) -> bool:
        return self.joints_rad is not None and all(c.passed is not False for c in self.checks)

    def with_uncertainty(self, uncertainty, check: Check) -> Command:
        """A copy that states its uncertainty, with the check on it appended."""
        return dataclasses.replace(self, uncertainty=uncertainty,
                                   checks=self.checks + (check,))

    @property
    def reasons(self) -> tuple[str, ...]:
        return tuple(c.reason() for c in self.checks if c.passed is False)


@dataclass(frozen=True, eq=False)
class Verification:
    """Final placement error of an executed command (paper §5.2, Table IV).

    ``final_error_m = vision_position_m - designated_position_m`` (rover frame); the image
    errors are the distances between the detected ring centre and the designated target
    projected into each eye ("both in the image plane and in 3D").
    """

    vehicle: str
    sol: int
    target_id: str
    uplink_sol: int
    uplink_digest: str | None
    designated_position_m: np.ndarray
    vision_position_m: np.ndarray
    final_error_m: np.ndarray
    final_error_norm_m: float
    final_error_left_px: float
    final_error_right_px: float
    correction_m: np.ndarray
    left_product_id: str
    right_product_id: str


def kinematic_pose(arm, joints_rad: np.ndarray, gravity: np.ndarray | None, config: EpecConfig):
    """The fiducial pose the arm model predicts (paper §3): ``forward(q)`` of the tool that
    carries the ring, sagged under ``gravity`` when ``correction.use_gravity_sag``."""
    sag = gravity if (config.correction.use_gravity_sag and gravity is not None) else None
    return arm.forward(np.asarray(joints_rad, dtype=float), tool=config.fiducial.tool,
                       gravity=sag), sag


def _detect(product, rover_T_tool, config: EpecConfig, eye: str, model=None):
    """``detect_ring`` in one eye (through ``model``, default the product's; with the
    product's label compression, ``Product.compression``); a ring that
    cannot be searched for becomes a failed check instead of an exception (it is a
    rejected observation, not a bad file)."""
    try:
        det = detect_ring(product.image_dn, model if model is not None else
                          product.camera_model, rover_T_tool, config,
                          compression=getattr(product, "compression", None))
    except DetectionError as exc:
        return None, [Check(f"detected_{eye}", False, None, None, exc.reason)]
    except CameraModelError as exc:
        return None, [Check(f"detected_{eye}", False, None, None,
                            f"camera model of {product.product_id}: {exc}")]
    return det, check_detection(det, eye, config.detector)


def _centre(det: Detection | None) -> np.ndarray | None:
    if det is None or not det.found or det.center_px is None:
        return None
    c = np.asarray(det.center_px, dtype=float).reshape(2)
    return _frozen(c) if np.all(np.isfinite(c)) else None


def measure(pair, arm, config: EpecConfig, calibrated=None) -> Measurement:
    """Measure the fiducial in one stereo pair (paper §3.2-§3.3, SPEC §1).

    Parameters
    ----------
    pair : ``StereoPair`` with camera models, encoder joint angles and (optional) gravity.
    arm : ``epec_ground.arm.Arm`` of the pair's vehicle.
    config : the whole ``EpecConfig``.

    Returns a :class:`Measurement` with the detection checks of both eyes, the polarity check
    (when the ring is found in both: ``checks.check_polarity``), the ray gap check
    and the correction magnitude check. A ring that is not found is a rejected measurement,
    not an exception. Raises ``InputError`` when the labels carry no IDD joint angles (the
    pair is not an arm observation). ``calibrated`` (``calibration.calibrated.Calibrated``): the
    ring is searched for where the calibrated arm and cameras predict it; the measurement
    itself (kinematic, vision, correction) stays in the nominal models.
    """
    joints = pair.joints_rad
    if joints is None:
        raise InputError(f"pair {pair.left.product_id}/{pair.right.product_id}: labels have "
                         "no IDD joint angles (IDD_ARTICULATION_STATE); not an arm observation",
                         path=pair.left.path)
    pose, sag = kinematic_pose(arm, joints, pair.gravity, config)
    rover_T_tool = np.asarray(pose.rover_T_tool, dtype=float)

    search_T, left_model, right_model = rover_T_tool, None, None
    if calibrated is not None:
        search_T = np.asarray(kinematic_pose(calibrated.arm, joints, pair.gravity,
                                             config)[0].rover_T_tool, dtype=float)
        left_model, right_model = calibrated.left, calibrated.right
    det_left, checks_left = _detect(pair.left, search_T, config, "left", left_model)
    det_right, checks_right = _detect(pair.right, search_T, config, "right", right_model)
    checks: list[Check] = checks_left + checks_right

    left_px, right_px = _centre(det_left), _centre(det_right)
    if left_px is not None and right_px is not None:
        checks.append(check_polarity(det_left, det_right))
    vision_m = ray_gap_m = correction_m = None
    if left_px is not None and right_px is not None:
        points_m, gap_m = triangulate_pixels(pair.left.camera_model, pair.right.camera_model,
                                             left_px, right_px)
        ray_gap_m = float(np.asarray(gap_m).reshape(-1)[0])
        point = np.asarray(points_m, dtype=float).reshape(3)
        if np.all(np.isfinite(point)):
            vision_m = _frozen(point)
            correction_m = _frozen(np.asarray(pose.position, dtype=float) - point)
        gap_check = check_ray_gap(ray_gap_m if vision_m is not None else None, config.checks)
    else:
        gap_check = dataclasses.replace(check_ray_gap(None, config.checks),
                                        detail="fiducial not found in both eyes")
    checks.append(gap_check)
    magnitude = check_correction_magnitude(correction_m, config.checks)
    if correction_m is None:
        magnitude = dataclasses.replace(magnitude, detail="no vision position")
    checks.append(magnitude)

    def predicted(det, product):
        """The kinematic prediction of the centre whenever it exists (SPEC §4): also when
        the ring faces away or lies outside the image and nothing was searched."""
        centre = det.predicted_center_px if det is not None else \
            predicted_center_px(product.camera_model, rover_T_tool)
        return None if centre is None else _frozen(centre, (2,))

    return Measurement(
        vehicle=pair.vehicle, sol=pair.sol, sclk_s=pair.sclk_s, camera=pair.camera,
        left_product_id=pair.left.product_id, right_product_id=pair.right.product_id,
        tool=config.fiducial.tool, joints_rad=_frozen(joints, (5,)),
        gravity=_frozen(sag, (3,)) if sag is not None else None,
        rover_T_tool=_frozen(rover_T_tool), kinematic_position_m=_frozen(pose.position, (3,)),
        kinematic_approach=_frozen(pose.approach, (3,)),
        detection_left=det_left, detection_right=det_right, left_px=left_px, right_px=right_px,
        predicted_left_px=predicted(det_left, pair.left),
        predicted_right_px=predicted(det_right, pair.right),
        vision_position_m=vision_m, ray_gap_m=ray_gap_m, correction_m=correction_m,
        checks=tuple(checks))


def correct(target, correction_m, arm, config: EpecConfig, *,
            seed_joints: Sequence[float] | np.ndarray | None = None,
            gravity: Sequence[float] | np.ndarray | None = None, source: str = "fresh",
            observations: Sequence[str] = (),
            extra_checks: Sequence[Check] = ()) -> Command:
    """The corrected command for a designated target (paper §3.4).

    The command point is ``target.position_m + correction_m`` (SPEC §1); its joints come
    from inverse kinematics with the target's approach, seeded by ``seed_joints`` (the
    imaged configuration) and with gravity sag when ``correction.use_gravity_sag`` and
    ``gravity`` is known. The checks run are the correction magnitude (unless
    ``extra_checks`` has it), reachability, joint limits, the joint step from
    ``seed_joints`` (when given) and IK consistency; ``extra_checks`` (the measurement's)
    come first so the command carries every check it rests on.
    """
    designated = _frozen(target.position_m, (3,))
    approach = np.asarray(target.approach, dtype=float).reshape(3)
    approach = _frozen(approach / np.linalg.norm(approach))
    correction = _frozen(correction_m, (3,))
    position = _frozen(designated + correction)
    tool = target.tool
    sag = None
    if config.correction.use_gravity_sag and gravity is not None:
        sag = _frozen(gravity, (3,))
    seed = None if seed_joints is None else np.asarray(seed_joints, dtype=float).reshape(5)

    checks: list[Check] = list(extra_checks)
    if not any(c.name == "correction_magnitude" for c in checks):
        checks.append(check_correction_magnitude(correction, config.checks))
    joints = None
    try:
        joints = _frozen(arm.inverse(position, approach, tool=tool, seed=seed, gravity=sag),
                         (5,))
        checks.append(check_reachability(target.id, None))
    except UnreachableError as exc:
        checks.append(check_reachability(target.id, exc))
    if joints is not None:
        checks.append(check_joint_limits(arm, joints))
        if seed is not None:
            checks.append(check_joint_step(joints, seed, config.checks,
                                          limits_rad=arm.joint_limits_rad))
        checks.append(check_ik_consistency(arm, joints, position, approach, tool, sag,
                                           config.checks))
    return Command(target_id=target.id, tool=tool, designated_position_m=designated,
                   approach=approach, correction_m=correction, position_m=position,
                   joints_rad=joints, gravity=sag, source=source,
                   observations=tuple(observations), checks=tuple(checks))


def joints_match(joints_a_rad, joints_b_rad, tolerance_rad: float) -> bool:
    """True when two joint vectors agree within ``tolerance_rad`` in every joint."""
    a = np.asarray(joints_a_rad, dtype=float).reshape(5)
    b = np.asarray(joints_b_rad, dtype=float).reshape(5)
    return bool(np.all(np.abs(a - b) <= tolerance_rad))


def verify(measurement: Measurement, uplink, left_model, right_model) -> Verification:
    """Final error of an executed uplink from the pair that images it (Table IV).

    Parameters
    ----------
    measurement : the measurement of the later pair (its vision position must exist).
    uplink : ``history.UplinkRecord`` of the command the arm was imaged at
        (``designated_position_m``, ``target_id``, ``digest``, ``sol``).
    left_model, right_model : the pair's camera models, to project the designated target.

    Raises ``InputError`` when the fiducial was not triangulated (the error cannot be
    determined, as for position 2 in paper Figure 15).
    """
    if measurement.vision_position_m is None:
        raise InputError(f"target {uplink.target_id}: fiducial not triangulated in "
                         f"{measurement.left_product_id}/{measurement.right_product_id}; "
                         "final error cannot be determined")
    designated = _frozen(uplink.designated_position_m, (3,))
    error_m = _frozen(measurement.vision_position_m - designated)

    def image_error_px(model, detected_px):
        if detected_px is None:
            return float("nan")
        px, _ = model.project(designated)
        return float(np.linalg.norm(np.asarray(px, dtype=float) - detected_px))

    return Verification(
        vehicle=measurement.vehicle, sol=measurement.sol, target_id=uplink.target_id,
        uplink_sol=int(uplink.sol), uplink_digest=getattr(uplink, "digest", None),
        designated_position_m=designated, vision_position_m=measurement.vision_position_m,
        final_error_m=error_m, final_error_norm_m=float(np.linalg.norm(error_m)),
        final_error_left_px=image_error_px(left_model, measurement.left_px),
        final_error_right_px=image_error_px(right_model, measurement.right_px),
        correction_m=measurement.correction_m if measurement.correction_m is not None
        else _frozen(np.full(3, np.nan)),
        left_product_id=measurement.left_product_id,
        right_product_id=measurement.right_product_id)
