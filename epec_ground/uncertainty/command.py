"""The uncertainty of an ``epec.Command`` (SPEC §4 ``uncertainty``): its source picks the
statement of :mod:`epec_ground.uncertainty.sources`, and :func:`state_uncertainty` appends
the ``placement_uncertainty`` check the pipeline judges it by."""

from __future__ import annotations

import numpy as np

from camera_models import CameraModelError
from epec_ground.base.errors import EpecError
from epec_ground.uncertainty.detection import detection_cov_px2
from epec_ground.uncertainty.sources import (
    CommandPose,
    HardwareBelief,
    StereoObservation,
    calibration_alone_uncertainty,
    fresh_uncertainty,
    fused_uncertainty,
    history_uncertainty,
)
from epec_ground.uncertainty.statement import (
    PLACEMENT_PROBABILITY,
    PlacementUncertainty,
    UncertaintyError,
)


def recorded_detection(record, left_model, right_model) -> StereoObservation | None:
    """The :class:`~epec_ground.uncertainty.sources.StereoObservation` of a recorded
    observation (``history.ObservationRecord``, migration 5: detection sigmas and the
    nominal cameras by digest), or None when it lacks them or was measured with other
    camera models than ``left_model``/``right_model`` (its pixels would not triangulate to
    the recorded vision position through them)."""
    from epec_ground.calibration.nominal_digests import camera_sha256

    needed = ("left_px", "right_px", "left_sigma_px", "right_sigma_px")
    if record is None or any(getattr(record, k, None) is None for k in needed):
        return None
    if left_model is None or right_model is None or (
            record.left_camera_sha256, record.right_camera_sha256) != (
            camera_sha256(left_model), camera_sha256(right_model)):
        return None
    cov = [np.diag(np.square(np.asarray(v, dtype=float).reshape(2)))
           for v in (record.left_sigma_px, record.right_sigma_px)]
    return StereoObservation(left_model, right_model, np.asarray(record.left_px, dtype=float),
                             np.asarray(record.right_px, dtype=float), cov[0], cov[1],
                             np.asarray(record.joints_rad, dtype=float))


def command_uncertainty(command, *, arm, left_model, right_model, measurement=None,
                        imaged_at=None, imaged_record=None, priors=None, parameter_cov=None,
                        calibrated=None,
                        probability: float = PLACEMENT_PROBABILITY) -> PlacementUncertainty:
    """The uncertainty of an ``epec.Command`` (SPEC §4 ``uncertainty``).

    ``arm``, ``left_model``, ``right_model``: the nominal models the command was computed
    with; the error model (:class:`epec_ground.calibration.error_model.ErrorModel`) is built on
    them with ``priors`` (the ``calibration:`` configuration section); ``parameter_cov``
    replaces the priors' covariance. ``calibrated``: the calibration in use
    (``calibration.calibrated.Calibrated``: its error model, fitted deltas and covariance): the
    ground models are then the calibrated ones and the fitted covariance is propagated as
    the ``calibration`` term, for the fused correction ``epec-correct --calibration``
    commands.

    A ``fresh`` command gives its ``measurement`` (pixels, detections' covariances, imaged
    joints): detection + locality. A ``history`` command gives ``imaged_at``, the earlier
    correction's ``(kinematic_position_m, correction_m)``: locality from that point (its
    joints re-solved with the command's approach, seeded by the command's joints); with
    ``imaged_record``, the history's record of that earlier observation, its detection
    noise too (:func:`recorded_detection`: its pixels, sigmas and joints; the correction
    carries that detection's noise unchanged). Without
    either (``calibration``), the command is stated from the models alone: nothing cancels,
    the whole model error at the command pose counts.
    Raises :class:`UncertaintyError` when the command has no joints or a detection has no
    covariance.
    """
    from epec_ground.calibration.error_model import ErrorModel

    if command.joints_rad is None:
        raise UncertaintyError(f"target {command.target_id}: no joints, no uncertainty")
    if calibrated is not None:
        model = calibrated.em
        _, left_model, right_model = model.apply(calibrated.delta)
        belief = HardwareBelief.fitted(
            model, calibrated.delta, calibrated.covariance,
            getattr(calibrated, "inadequacy_cov_m2", None),
            getattr(calibrated, "correlation_length_m", None))
        from_pair = fused_uncertainty
    else:
        model = ErrorModel(arm, left_model, right_model, priors, tool=command.tool)
        belief = HardwareBelief.prior(model, parameter_cov)
        from_pair = fresh_uncertainty
    gravity = command.gravity
    if gravity is None and measurement is not None:
        gravity = measurement.gravity
    pose = CommandPose(command.tool, gravity, command.designated_position_m,
                       command.joints_rad)
    if command.source == "fresh" and measurement is not None:
        if measurement.left_px is None or measurement.right_px is None:
            raise UncertaintyError(f"target {command.target_id}: measurement has no "
                                   "detected centres")
        pair = StereoObservation(left_model, right_model, measurement.left_px,
                                 measurement.right_px,
                                 detection_cov_px2(measurement.detection_left),
                                 detection_cov_px2(measurement.detection_right),
                                 measurement.joints_rad)
        return from_pair(belief, pose, pair, probability=probability)
    if imaged_at is None:
        return calibration_alone_uncertainty(belief, pose, probability=probability)
    earlier = recorded_detection(imaged_record, left_model, right_model)
    if earlier is not None:
        return from_pair(belief, pose, earlier, probability=probability)
    kinematic, correction = (np.asarray(v, dtype=float).reshape(3) for v in imaged_at)
    approach = arm.forward(command.joints_rad, tool=command.tool, gravity=gravity).approach
    joints_img = arm.inverse(kinematic, approach, tool=command.tool, seed=command.joints_rad,
                             gravity=gravity)
    return history_uncertainty(belief, pose, joints_img, kinematic - correction,
                               probability=probability)


def state_uncertainty(command, *, arm, config, left_model=None, right_model=None,
                      measurement=None, imaged_at=None, imaged_record=None, calibrated=None):
    """``command`` with its uncertainty stated and the ``placement_uncertainty`` check
    (limit ``checks.max_placement_p95_m``, else the vehicle's requirement) appended; a
    statement that cannot be made is a
    failed check (no uplink without one). A command without joints is returned unchanged
    (it failed already)."""
    from epec_ground.checks import Check, check_placement_uncertainty, placement_limit_m

    if command.joints_rad is None:
        return command
    limit = placement_limit_m(config.checks, arm)
    if calibrated is None and (left_model is None or right_model is None):
        return command.with_uncertainty(None, Check(
            "placement_uncertainty", False, None, limit,
            "uncertainty could not be stated: no stereo pair of the sol for the camera models"))
    try:
        u = command_uncertainty(command, arm=arm, left_model=left_model,
                                right_model=right_model, measurement=measurement,
                                imaged_at=imaged_at, imaged_record=imaged_record,
                                priors=config.calibration,
                                calibrated=calibrated)
    except (EpecError, CameraModelError) as exc:
        reason = getattr(exc, "reason", str(exc))
        return command.with_uncertainty(None, Check(
            "placement_uncertainty", False, None, limit,
            f"uncertainty could not be stated: {reason}"))
    return command.with_uncertainty(
        u, check_placement_uncertainty(u.p95_m, config.checks, u.largest_term, arm=arm))
