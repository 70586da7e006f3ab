"""A command through a calibration (``epec-correct --calibration``, SPEC §4; issue 15 item 5).

The uplink stays in the nominal frame, as every uplink: ``designated_position_m`` is the
target as designated, the joints are what the calibrated models command, and
``command.position_m`` / ``correction_m`` are where those joints put the tool according to
the NOMINAL arm (``position = designated + correction``). So review's forward kinematics
read a calibrated command as any other, and the calibration is named by ``{id, path,
sha256}`` for the re-derivation. One correction everywhere (issue 29): the correction
magnitude check judges that uplinked ``correction_m``, as the summary and review show it;
the vicinity check judges the part of it the calibration did not predict (``correction_m``
minus the calibration-alone correction of the same target, :func:`unexplained_m`) against
the earlier corrections nearby minus the calibration's prediction of each (their residuals
through the calibrated models, :func:`check_vicinity_calibrated`): like with like.

Through the calibrated models (:class:`~epec_ground.calibration.calibrated.Calibrated`):
the target is carried into the calibrated geometry through its stereo pixels, the fresh
correction is combined with the calibrated prediction by their covariances
(``calibration_consistency`` fails when they disagree beyond the chi-square(3) quantile of
``checks.calibration_consistency_p``: the hardware may have changed; it fails too when the
sol-level test of all the sol's pairs, :func:`sol_consistency_of`, fails), and the
calibrated inverse kinematics give the joints.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

from epec_ground.base.errors import EpecError, InputError, UnreachableError
from epec_ground.calibration.file_format import CalibrationFile
from epec_ground.calibration.nominal_digests import arm_sha256, camera_sha256
from epec_ground.checks import Check
from epec_ground.config import EpecConfig

_CALIBRATED: dict[tuple, Any] = {}
#: The words of a command from the calibration alone that the sol's own pairs stopped
#: (:func:`fallback_command_correction`; the sol's "hardware may have changed" line).
CONTRADICTED = "the sol's own pairs contradict it"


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
    calibration's nominal ones. Its ``correction_magnitude`` judges the observation's
    correction as the summary records it (the nominal one)."""
    from epec_ground.epec import measure

    cal = calibrated_models(doc, arm, pair.left.camera_model, pair.right.camera_model)
    window = min(config.detector.search_window_px, config.calibration.search_window_px)
    detect_config = config.model_copy(update={"detector": config.detector.model_copy(
        update={"search_window_px": window})})
    return measure(pair, arm, detect_config, calibrated=cal)


def measurement_residual_m(cal, m, config: EpecConfig) -> np.ndarray | None:
    """``kinematic - vision`` of a measurement (its joints, gravity and detected centres)
    through the calibrated models: what the calibration leaves unexplained (3,); None
    without both centres or when it is not finite."""
    if m.left_px is None or m.right_px is None:
        return None
    c = cal.correction_m(np.asarray(m.joints_rad, dtype=float), _sag(config, m.gravity),
                         np.array([m.left_px, m.right_px], dtype=float))
    return c if np.all(np.isfinite(c)) else None


def _detection_sigma_px(m) -> np.ndarray | None:
    """The (2, 2) ``sigma_px`` of a measurement's two detections; None without both."""
    sigma = [getattr(d, "sigma_px", None) if d is not None else None
             for d in (m.detection_left, m.detection_right)]
    if any(v is None for v in sigma):
        return None
    return np.array([np.asarray(v, dtype=float).reshape(2) for v in sigma])


def sol_consistency_of(doc: CalibrationFile, pair_results, nominal_arm, config: EpecConfig,
                       *, minimum_pairs: int = 2):
    """The sol-level consistency test (:func:`~epec_ground.calibration.calibrated.
    sol_consistency`) of the pipeline ``PairResult``s of a sol against the calibration
    ``doc``: every pair with both ring centres measured with the calibration's nominal
    cameras (the others are not its observations); None for fewer than
    ``minimum_pairs``."""
    from epec_ground.calibration.calibrated import sol_consistency

    pooled = []
    for pr in pair_results:
        m = pr.measurement
        if m.left_px is None or m.right_px is None or m.joints_rad is None:
            continue
        try:
            cal = calibrated_models(doc, nominal_arm, pr.left_model, pr.right_model)
        except InputError:
            continue
        sigma_px = _detection_sigma_px(m)
        if sigma_px is None or not np.all(np.isfinite(sigma_px)):
            sigma_px = np.full((2, 2), config.calibration.default_sigma_px)
        pooled.append((cal, np.asarray(m.joints_rad, dtype=float), _sag(config, m.gravity),
                       np.array([m.left_px, m.right_px], dtype=float), sigma_px))
    try:
        return sol_consistency(pooled, config.checks.calibration_consistency_p,
                               minimum_pairs=minimum_pairs)
    except (EpecError, np.linalg.LinAlgError):
        return None


def fresh_command_correction(doc: CalibrationFile, target, pair_result, nominal_arm,
                             config: EpecConfig, *, neighbours=None, records=None, sol=None
                             ) -> tuple[np.ndarray | None, list[Check]]:
    """:func:`calibrated_correction` for the observation of ``pair_result`` (a pipeline
    ``PairResult``: its measurement, detections and nominal camera models); with the
    pair's vicinity ``neighbours`` and their ``records``, also the command's vicinity check
    (:func:`check_vicinity_calibrated` of :func:`unexplained_m`); ``sol`` the sol-level
    test (:func:`sol_consistency_of`) its consistency check states too. A pair whose
    labels name another camera than the calibration's (another unit in an eye, another
    model of its camera: :meth:`CalibrationFile.camera_change`) fails
    ``calibration_consistency`` at once: the hardware changed."""
    m = pair_result.measurement
    changed = doc.camera_change(m.camera, (pair_result.left_model, pair_result.right_model),
                                pair_result.serial_numbers)
    if changed is not None:          # the labels say the hardware is not the calibrated one
        return None, [Check("calibration_consistency", False, None, None,
                            f"({changed}); calibration {doc.id}")]
    try:
        cal = calibrated_models(doc, nominal_arm, pair_result.left_model,
                                pair_result.right_model)
    except InputError as exc:
        return None, [Check("calibration_command", False, None, None, exc.reason)]
    correction, checks = calibrated_correction(cal, target, m, nominal_arm, config,
                                               pair_result.left_model,
                                               pair_result.right_model,
                                               _detection_sigma_px(m), sol=sol)
    if correction is not None and neighbours is not None:
        unexplained = unexplained_m(cal, target, nominal_arm, config, pair_result.left_model,
                                    pair_result.right_model, correction, seed=m.joints_rad,
                                    gravity=m.gravity)
        checks.append(check_vicinity_calibrated(cal, unexplained, neighbours, records or {},
                                                config))
    return correction, checks


def fallback_command_correction(doc: CalibrationFile, target, nominal_arm,
                                config: EpecConfig, *, seed=None, gravity=None, sol=None,
                                contradicted: Sequence[str] = ()
                                ) -> tuple[np.ndarray | None, list[Check]]:
    """:func:`calibration_only_correction` through the file's own nominal cameras; a
    failed ``calibration_consistency`` naming the sol-level test ``sol`` when it failed
    (the sol says the calibration is stale), and one naming the sol's pairs that
    ``contradicted`` it (``"<left product> Mahalanobis² <value> > <limit>"``: a trusted
    pair that fails the calibration's test of one pair,
    ``pipeline.decide.calibration_contradictions``)."""
    left, right = doc.nominal_cameras()
    try:
        cal = calibrated_models(doc, nominal_arm, left, right)
    except InputError as exc:
        return None, [Check("calibration_command", False, None, None, exc.reason)]
    correction, checks = calibration_only_correction(cal, target, nominal_arm, config, left,
                                                     right, seed=seed, gravity=gravity)
    if sol is not None and not sol.consistent:
        checks.append(Check("calibration_consistency", False, sol.mahalanobis2, sol.limit2,
                            f"({_sol_words(sol)}; commanded from the calibration alone); "
                            f"calibration {cal_id(cal)}"))
    if contradicted:
        checks.append(Check("calibration_consistency", False, None, None,
                            f"({CONTRADICTED}: {', '.join(contradicted)}; "
                            f"none is commanded from the calibration alone); "
                            f"calibration {cal_id(cal)}"))
    return correction, checks


def _sol_words(sol) -> str:
    """``"sol-level test: chi-square 24 dof, p = 0.001, over 8 pairs"``."""
    return (f"sol-level test: chi-square {sol.dof} dof, p = {sol.false_alarm_p:g}, over "
            f"{sol.pairs} pairs")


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
                          left_model: Any, right_model: Any, sigma_px=None, *, sol=None
                          ) -> tuple[np.ndarray | None, list[Check]]:
    """The nominal-frame correction of a fresh observation through the calibration, and
    the ``calibration_consistency`` check (value: the squared Mahalanobis distance of the
    fresh correction from the calibrated prediction, limit: its chi-square(3) quantile at
    ``1 - checks.calibration_consistency_p``; the disagreement and pixels in the detail).
    With the sol-level test ``sol`` (:func:`sol_consistency_of`; the correction does not
    depend on it) the check states it too, and fails when it failed, leading with its
    statistic and limit when the pair's own test passed. None and a failed
    ``calibration_command`` check when it cannot be computed."""
    m = measurement
    px = np.array([m.left_px, m.right_px], dtype=float)
    if sigma_px is None or not np.all(np.isfinite(sigma_px)):
        sigma_px = np.full((2, 2), config.calibration.default_sigma_px)
    try:
        carried = cal.carry_target(target.position_m, left_model, right_model,
                                   _target_pixels(target))
        fused = cal.fuse(m.joints_rad, _sag(config, m.gravity), px, sigma_px,
                         command_m=carried,
                         false_alarm_p=config.checks.calibration_consistency_p)
        predicted = cal.predicted_pixels(m.joints_rad, _sag(config, m.gravity))
        correction = _effective(cal, target, nominal_arm, config, carried + fused.used_m,
                                m.joints_rad, m.gravity)
    except (UnreachableError, EpecError) as exc:
        return None, [Check("calibration_command", False, None, None, exc.reason)]
    residual_px = np.linalg.norm(predicted - px, axis=1)
    disagreement = (f"disagreement {np.linalg.norm(fused.measured_m) * 1e3:.2f} mm, "
                    f"{fused.expected_m * 1e3:.2f} mm allowed along it")
    pixels = (f"calibrated prediction vs detection {residual_px[0]:.2f} / "
              f"{residual_px[1]:.2f} px (left / right)")
    if sol is not None and not sol.consistent and fused.consistent:
        # the sol says the calibration is stale: its statistic leads
        check = Check("calibration_consistency", False, sol.mahalanobis2, sol.limit2,
                      f"({_sol_words(sol)}; this pair Mahalanobis² {fused.mahalanobis2:.1f} "
                      f"<= {fused.limit2:.1f}, {disagreement}); {pixels}; "
                      f"calibration {cal_id(cal)}")
        return correction, [check]
    sol_note = "" if sol is None else f"{sol.reason()}; "
    detail = (f"(p = {fused.false_alarm_p:g}; {disagreement}); {pixels}; {sol_note}"
              f"calibration {cal_id(cal)}")
    check = Check("calibration_consistency", fused.consistent and (sol is None
                                                                   or sol.consistent),
                  fused.mahalanobis2, fused.limit2, detail)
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
    # correction_magnitude judges this (uplinked) correction: epec.correct adds it
    return correction, [Check("calibration_fallback", True, None, None,
                              f"commanded from calibration {cal_id(cal)} alone")]


def unexplained_m(cal, target, nominal_arm, config: EpecConfig, left_model, right_model,
                  correction_m, *, seed=None, gravity=None) -> np.ndarray | None:
    """The part of a command's (uplinked, nominal-frame) ``correction_m`` the calibration
    did not predict: minus the correction of the same target from the calibration alone
    (:func:`calibration_only_correction`; zero for such a command); None when that cannot
    be computed."""
    alone, _checks = calibration_only_correction(cal, target, nominal_arm, config, left_model,
                                                 right_model, seed=seed, gravity=gravity)
    if alone is None or correction_m is None:
        return None
    return np.asarray(correction_m, dtype=float) - alone


def calibrated_neighbours(cal, neighbours, records, config: EpecConfig):
    """The vicinity ``neighbours`` (``history.CorrectionNeighbour``) with each correction
    replaced by its residual through the calibration: ``cal.correction_m`` of the recorded
    observation (its joints, gravity and pixels), i.e. what the calibrated models leave
    unexplained there. ``records`` maps ``(left_product_id, right_product_id)`` to the
    history's ``ObservationRecord``. A neighbour is left out when its record lacks pixels,
    was measured with other nominal cameras than the calibration's, or lacks the gravity
    the sag needs: returns ``(neighbours, left_out)``."""
    from epec_ground.calibration.nominal_digests import camera_sha256

    shas = (camera_sha256(cal.em.cameras["left"]), camera_sha256(cal.em.cameras["right"]))
    sag = config.correction.use_gravity_sag
    out, left_out = [], 0
    for n in neighbours:
        o = records.get((n.left_product_id, n.right_product_id))
        if (o is None or o.left_px is None or o.right_px is None
                or (o.left_camera_sha256, o.right_camera_sha256) != shas
                or (sag and o.gravity is None)):
            left_out += 1
            continue
        residual = measurement_residual_m(cal, o, config)
        if residual is None:
            left_out += 1
            continue
        out.append(dataclasses.replace(n, correction_m=tuple(float(v) for v in residual)))
    return out, left_out


def neighbour_records(history, vehicle: str, neighbours) -> dict:
    """The recorded observations (``ObservationRecord``) of groups of vicinity neighbours,
    by ``(left_product_id, right_product_id)``: one history read per sol they come from."""
    sols = sorted({int(n.sol) for group in neighbours for n in group})
    return {(o.left_product_id, o.right_product_id): o for sol in sols
            for o in history.observations(vehicle, sol, sol)}


def check_vicinity_calibrated(cal, unexplained, neighbours, records, config: EpecConfig, *,
                              too_few_is_na: bool = True) -> Check:
    """The vicinity check (paper §6) of a command made through a calibration, like with
    like: the part of its ``correction_m`` the calibration did not predict
    (``unexplained``, :func:`unexplained_m`) against the median of the earlier observations'
    corrections nearby minus the calibration's prediction of each, i.e. their residuals
    through the calibrated models (:func:`calibrated_neighbours`). The nominal corrections
    carry the whole nominal model error, whose change over the vicinity radius is what the
    calibration explains; the rest is a drift of the hardware here, or a bad detection."""
    from epec_ground.checks import check_vicinity

    mapped, left_out = calibrated_neighbours(cal, neighbours, records, config)
    check = check_vicinity(None if unexplained is None else np.asarray(unexplained, float),
                           mapped, config.checks, too_few_is_na=too_few_is_na)
    note = (f"through calibration {cal_id(cal)}: correction_m minus the calibration's "
            "prediction, against the earlier corrections' residuals")
    if left_out:
        note += (f"; {left_out} earlier correction{'' if left_out == 1 else 's'} without "
                 "recorded pixels, gravity or the calibration's cameras left out")
    return dataclasses.replace(check, detail=f"{check.detail} ({note})" if check.detail
                               else note)


def cal_id(cal) -> str:
    return getattr(cal, "calibration_id", "") or "?"


__all__ = ["calibrated_correction", "calibrated_neighbours",
           "check_vicinity_calibrated", "calibrated_models",
           "measurement_residual_m", "neighbour_records",
           "calibration_only_correction", "sol_consistency_of",
           "fallback_command_correction", "fresh_command_correction", "measure_calibrated",
           "unexplained_m"]
