"""A command through a calibration (``epec-correct --calibration``, SPEC §4; issue 15 item 5).

The uplink stays in the nominal frame, as every uplink: ``designated_position_m`` is the
target as designated, the joints are what the calibrated models command, and
``command.position_m`` / ``correction_m`` are where those joints put the tool according to
the NOMINAL arm (``position = designated + correction``). So review's forward kinematics,
correction magnitude and vicinity checks read a calibrated command as any other, and the
calibration is named by ``{id, path, sha256}`` for the re-derivation.

Through the calibrated models (:class:`~epec_ground.calibration.use.Calibrated`):
the target is carried into the calibrated geometry through its stereo pixels, the fresh
correction is combined with the calibrated prediction by their covariances
(``calibration_consistency`` fails when they disagree beyond the chi-square limit: the
hardware changed), and the calibrated inverse kinematics give the joints.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np

from epec_ground.calibration.digests import arm_sha256, camera_sha256
from epec_ground.calibration.file import CalibrationFile, read_calibration
from epec_ground.checks import Check
from epec_ground.config import EpecConfig
from epec_ground.errors import EpecError, InputError, UnreachableError


@functools.lru_cache(maxsize=8)
def _read(path: str, mtime_ns: int, size: int) -> CalibrationFile:
    return read_calibration(path)


def calibration_file(config: EpecConfig, vehicle: str | None = None) -> CalibrationFile | None:
    """The calibration the configuration names (``calibration.path``; ``epec-correct
    --calibration`` sets it), verified; None without one. ``vehicle``: InputError when the
    file is another vehicle's."""
    path = config.calibration.path
    if not path:
        return None
    p = Path(path)
    try:
        stat = p.stat()
    except OSError as exc:
        raise InputError(f"calibration file cannot be read: {exc.strerror or exc}",
                         path=p) from exc
    doc = _read(str(p), stat.st_mtime_ns, stat.st_size)
    if vehicle is not None and doc.vehicle != vehicle:
        raise InputError(f"calibration is for {doc.vehicle}, not {vehicle}", path=p)
    return doc


def calibration_reference(config: EpecConfig, vehicle: str) -> dict[str, str] | None:
    """The uplink's ``calibration: {id, path, sha256}`` (None without a calibration)."""
    doc = calibration_file(config, vehicle)
    return None if doc is None else doc.reference()


_CALIBRATED: dict[tuple, Any] = {}


def calibrated_models(doc: CalibrationFile, arm: Any, left: Any, right: Any):
    """``doc.calibrated(arm, left, right)``, built once per file and nominal models
    (InputError when they are not the file's nominal models)."""
    key = (doc.sha256, arm_sha256(arm), camera_sha256(left), camera_sha256(right))
    if key not in _CALIBRATED:
        if len(_CALIBRATED) > 16:
            _CALIBRATED.clear()
        cal = doc.calibrated(arm, left, right)
        cal.calibration_id = doc.id
        _CALIBRATED[key] = cal
    return _CALIBRATED[key]


def measure_calibrated(doc: CalibrationFile, pair, arm, config: EpecConfig):
    """``epec.measure`` with the ring searched for where the calibration predicts it, in a
    window of ``calibration.search_window_px`` (the prediction is good to a fraction of a
    pixel); InputError (the pair is named) when the pair's camera models are not the
    calibration's nominal ones."""
    from epec_ground.epec import measure

    cal = calibrated_models(doc, arm, pair.left.camera_model, pair.right.camera_model)
    window = min(config.detector.search_window_px, config.calibration.search_window_px)
    detect_config = config.model_copy(update={"detector": config.detector.model_copy(
        update={"search_window_px": window})})
    return measure(pair, arm, detect_config, calibrated=cal)


def fresh_command_correction(doc: CalibrationFile, target, pair_result, nominal_arm,
                             config: EpecConfig) -> tuple[np.ndarray | None, list[Check]]:
    """:func:`calibrated_correction` for the observation of ``pair_result`` (a pipeline
    ``PairResult``: its measurement, detections and nominal camera models)."""
    m = pair_result.measurement
    try:
        cal = calibrated_models(doc, nominal_arm, pair_result.left_model,
                                pair_result.right_model)
    except InputError as exc:
        return None, [Check("calibration_command", False, None, None, exc.reason)]
    sigma = np.array([getattr(d, "sigma_px", None) if d is not None else None
                      for d in (m.detection_left, m.detection_right)], dtype=object)
    sigma_px = None
    if all(v is not None for v in sigma):
        sigma_px = np.array([np.asarray(v, dtype=float).reshape(2) for v in sigma])
    return calibrated_correction(cal, target, m, nominal_arm, config, pair_result.left_model,
                                 pair_result.right_model, sigma_px)


def fallback_command_correction(doc: CalibrationFile, target, nominal_arm,
                                config: EpecConfig, *, seed=None, gravity=None
                                ) -> tuple[np.ndarray | None, list[Check]]:
    """:func:`calibration_only_correction` through the file's own nominal cameras."""
    left, right = doc.nominal_cameras()
    try:
        cal = calibrated_models(doc, nominal_arm, left, right)
    except InputError as exc:
        return None, [Check("calibration_command", False, None, None, exc.reason)]
    return calibration_only_correction(cal, target, nominal_arm, config, left, right,
                                       seed=seed, gravity=gravity)


def _sag(config: EpecConfig, gravity):
    return gravity if (config.correction.use_gravity_sag and gravity is not None) else None


def _target_pixels(target) -> np.ndarray | None:
    left, right = getattr(target, "left_px", None), getattr(target, "right_px", None)
    if left is None or right is None:
        return None
    return np.array([left, right], dtype=float)


def _effective(cal, target, nominal_arm, config, point_m, seed, gravity):
    """Calibrated IK to ``point_m``; the correction that lands there in the nominal frame."""
    approach = np.asarray(target.approach, dtype=float)
    approach = approach / np.linalg.norm(approach)
    sag = _sag(config, gravity)
    q = cal.arm.inverse(point_m, approach, tool=target.tool, seed=seed, gravity=sag)
    nominal = nominal_arm.forward(q, tool=target.tool, gravity=sag).position
    return np.asarray(nominal, dtype=float) - np.asarray(target.position_m, dtype=float)


def calibrated_correction(cal, target, measurement, nominal_arm, config: EpecConfig,
                          left_model: Any, right_model: Any, sigma_px=None
                          ) -> tuple[np.ndarray | None, list[Check]]:
    """The nominal-frame correction of a fresh observation through the calibration, and
    the ``calibration_consistency`` check (value: |calibrated correction|, limit: the size
    the combined covariances allow along it; the pixels in the detail). None and a failed
    ``calibration_command`` check when it cannot be computed."""
    m = measurement
    px = np.array([m.left_px, m.right_px], dtype=float)
    if sigma_px is None or not np.all(np.isfinite(sigma_px)):
        sigma_px = np.full((2, 2), config.calibration.default_sigma_px)
    try:
        carried = cal.carry_target(target.position_m, left_model, right_model,
                                   _target_pixels(target))
        fused = cal.fuse(m.joints_rad, _sag(config, m.gravity), px, sigma_px)
        predicted = cal.predicted_pixels(m.joints_rad, _sag(config, m.gravity))
        correction = _effective(cal, target, nominal_arm, config, carried + fused.used_m,
                                m.joints_rad, m.gravity)
    except (UnreachableError, EpecError) as exc:
        return None, [Check("calibration_command", False, None, None, exc.reason)]
    residual_px = np.linalg.norm(predicted - px, axis=1)
    detail = (f"calibrated prediction vs detection {residual_px[0]:.2f} / "
              f"{residual_px[1]:.2f} px (left / right); Mahalanobis^2 "
              f"{fused.mahalanobis2:.1f} of {fused.limit2:.1f}; calibration {cal_id(cal)}")
    check = Check("calibration_consistency", fused.consistent,
                  float(np.linalg.norm(fused.measured_m)), fused.expected_m, detail)
    return correction, [check]


def calibration_only_correction(cal, target, nominal_arm, config: EpecConfig, left_model,
                                right_model, *, seed=None, gravity=None
                                ) -> tuple[np.ndarray | None, list[Check]]:
    """The nominal-frame correction of a target commanded from the calibration alone
    (``correction.allow_calibration_fallback``, ``source: calibration``)."""
    try:
        carried = cal.carry_target(target.position_m, left_model, right_model,
                                   _target_pixels(target))
        correction = _effective(cal, target, nominal_arm, config, carried, seed, gravity)
    except (UnreachableError, EpecError) as exc:
        return None, [Check("calibration_command", False, None, None, exc.reason)]
    return correction, [Check("calibration_fallback", True, None, None,
                              f"commanded from calibration {cal_id(cal)} alone")]


def cal_id(cal) -> str:
    return getattr(cal, "calibration_id", "") or "?"


__all__ = ["calibrated_correction", "calibrated_models", "calibration_file",
           "calibration_only_correction", "calibration_reference",
           "fallback_command_correction", "fresh_command_correction", "measure_calibrated"]
