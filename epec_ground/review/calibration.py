"""Review's checks of a command made with a calibration (SPEC §5; issue 15): the file it
names (:func:`check_calibration`: present, the one named and recorded, and the correction
comes out again from it) and its vicinity as ``epec-correct`` judged it, through the
calibration (:func:`review_vicinity`). The calibrated arithmetic itself is
``calibration.correction``'s, called here exactly as ``epec-correct`` calls it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from epec_ground.base.errors import EpecError, InputError
from epec_ground.calibration.correction import (
    calibrated_correction,
    calibrated_models,
    check_vicinity_calibrated,
    fallback_command_correction,
    neighbour_records,
    unexplained_m,
)
from epec_ground.calibration.file_format import CalibrationFile, read_calibration
from epec_ground.calibration.selection import recorded_calibration
from epec_ground.checks import Check
from epec_ground.config import EpecConfig
from epec_ground.review.history import recorded_observation


def recorded_cameras(history, record) -> list:
    """The left and right camera models an observation was measured with, from the
    history by their digests (InputError naming a missing one)."""
    models = []
    for sha in (record.left_camera_sha256, record.right_camera_sha256):
        model = history.camera(sha)
        if model is None:
            raise InputError(f"camera model {sha[:12]} is not in the history")
        models.append(model)
    return models


def _rederived_correction(doc_uplink, calibration: CalibrationFile, arm, config: EpecConfig,
                          history) -> np.ndarray:
    """The correction ``epec-correct`` computed for an uplink, computed again from the
    calibration file and (for a fresh one) the observation the history recorded."""
    from types import SimpleNamespace

    target = SimpleNamespace(id=doc_uplink.target_id, position_m=doc_uplink.designated_position_m,
                             approach=doc_uplink.command.approach, tool=doc_uplink.tool)
    gravity = doc_uplink.command.gravity
    if doc_uplink.correction.source == "calibration":
        correction, checks = fallback_command_correction(
            calibration, target, arm, config, seed=np.asarray(doc_uplink.command.joints_rad),
            gravity=gravity)
    else:
        ids = tuple(doc_uplink.correction.observations)
        record = None
        if history is not None and len(ids) == 2:
            record = next((o for o in history.observations(doc_uplink.vehicle, doc_uplink.sol,
                                                           doc_uplink.sol)
                           if (o.left_product_id, o.right_product_id) == ids), None)
        if record is None or record.left_px is None or not record.left_camera_sha256:
            raise InputError("the observation it was measured from is not in the history")
        models = recorded_cameras(history, record)
        cal = calibrated_models(calibration, arm, *models)
        m = SimpleNamespace(left_px=record.left_px, right_px=record.right_px,
                            joints_rad=np.asarray(record.joints_rad, dtype=float),
                            gravity=None if record.gravity is None else np.asarray(record.gravity))
        sigma = None
        if record.left_sigma_px is not None and record.right_sigma_px is not None:
            sigma = np.array([record.left_sigma_px, record.right_sigma_px], dtype=float)
        correction, checks = calibrated_correction(cal, target, m, arm, config, *models, sigma)
    if correction is None:
        raise InputError("; ".join(c.detail for c in checks if not c.passed))
    return correction


def _camera_changed(doc_uplink, calibration: CalibrationFile, history) -> str | None:
    """Why the sol's labels say its hardware is not the calibration's (as ``epec-correct``
    judges it, :meth:`CalibrationFile.camera_change`): for a fresh command, of the
    observation it was measured from; for one from the calibration alone, of any pair of
    the sol the history recorded. None when they do not."""
    records = [recorded_observation(doc_uplink, history)] \
        if doc_uplink.correction.source == "fresh" else \
        history.observations(doc_uplink.vehicle, doc_uplink.sol, doc_uplink.sol)
    for record in records:
        if record is None or not (record.left_camera_sha256 and record.right_camera_sha256):
            continue
        changed = calibration.camera_change(
            record.camera, tuple(recorded_cameras(history, record)),
            (record.left_serial_number, record.right_serial_number))
        if changed is not None:
            return f"observation {record.left_product_id}: {changed}"
    return None


def review_vicinity(doc_uplink, arm, config: EpecConfig, history, neighbours) -> Check:
    """``epec-review``'s vicinity check of an uplink made with a calibration: as
    ``epec-correct`` judged it (:func:`check_vicinity_calibrated` of the uplink's
    ``correction_m`` minus the calibration-alone correction, :func:`unexplained_m`), from
    the calibration file it names and the cameras of the observation the history recorded
    (a command from the calibration alone: its own nominal cameras). A failed check naming
    the reason when that cannot be done (the file itself is judged by
    :func:`check_calibration`)."""
    from types import SimpleNamespace

    from epec_ground.base.fileio import sha256_file

    ref = doc_uplink.calibration
    limit = config.checks.vicinity_tolerance_m

    def failed(reason: str) -> Check:
        return Check("vicinity", False, None, limit,
                     f"cannot compare through calibration {ref.id}: {reason}")

    path = Path(ref.path)
    if not path.is_file() or sha256_file(path) != ref.sha256:
        return failed(f"calibration file {path} is missing or not the one named")
    source = doc_uplink.correction.source
    try:
        calibration = read_calibration(path, vehicle=doc_uplink.vehicle)
        seed, gravity = np.asarray(doc_uplink.command.joints_rad), doc_uplink.command.gravity
        if source == "calibration":
            models = calibration.nominal_cameras()
        elif source == "fresh":
            record = recorded_observation(doc_uplink, history)
            if record is None or not record.left_camera_sha256:
                return failed("the observation it was measured from is not in the history")
            models = recorded_cameras(history, record)
            seed = np.asarray(record.joints_rad, dtype=float)
            gravity = None if record.gravity is None else np.asarray(record.gravity)
        else:
            return failed(f"a correction from the {source} is not made through it")
        cal = calibrated_models(calibration, arm, *models)
        target = SimpleNamespace(id=doc_uplink.target_id,
                                 position_m=doc_uplink.designated_position_m,
                                 approach=doc_uplink.command.approach, tool=doc_uplink.tool)
        unexplained = unexplained_m(cal, target, arm, config, *models,
                                    doc_uplink.correction.correction_m, seed=seed,
                                    gravity=gravity)
    except EpecError as exc:
        return failed(exc.reason)
    return check_vicinity_calibrated(cal, unexplained, neighbours,
                                     neighbour_records(history, doc_uplink.vehicle,
                                                       [neighbours]),
                                     config, too_few_is_na=True)


def check_calibration(doc_uplink, arm, config: EpecConfig, history) -> list[Check]:
    """Review of an uplink made with a calibration (SPEC §5): the file it names must exist
    with the sha256 the uplink names and the history records for its id (missing, edited
    or forged: DO NOT UPLINK), and the correction must come out again from it (within
    ``checks.ik_consistency_m``). The ``correction_magnitude`` is the review's own, of the
    uplinked ``correction_m``."""
    from epec_ground.base.fileio import sha256_file

    ref = doc_uplink.calibration
    limit = config.checks.ik_consistency_m
    path = Path(ref.path)
    if not path.is_file():
        return [Check("calibration", False, None, limit, f"calibration file {path} is missing")]
    if sha256_file(path) != ref.sha256:
        return [Check("calibration", False, None, limit,
                      f"calibration file {path} is not the one the command was made with "
                      "(sha256 differs: edited or replaced)")]
    if history is None:
        return [Check("calibration", False, None, limit,
                      "no history: cannot confirm the calibration file is the one recorded")]
    try:
        calibration = read_calibration(path, vehicle=doc_uplink.vehicle)
        if calibration.id != ref.id:
            return [Check("calibration", False, None, limit,
                          f"calibration {calibration.id} is not {ref.id}")]
        recorded_calibration(calibration, history)   # the history's sha256 of that id
    except EpecError as exc:
        return [Check("calibration", False, None, limit, exc.reason)]
    try:
        changed = _camera_changed(doc_uplink, calibration, history)
        if changed is not None:
            return [Check("calibration", False, None, limit, changed)]
        again = _rederived_correction(doc_uplink, calibration, arm, config, history)
    except EpecError as exc:
        return [Check("calibration", False, None, limit, f"cannot re-derive: {exc.reason}")]
    error_m = float(np.linalg.norm(again - np.asarray(doc_uplink.correction.correction_m)))
    return [Check("calibration", error_m <= limit, error_m, limit,
                  f"re-derived with calibration {ref.id}")]
