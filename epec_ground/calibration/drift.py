"""The calibration's prediction residual over the mission (``epec-trend --calibration``;
issue 15 item 5): per sol, how far the fresh ring detections lie from where the calibrated
arm and cameras predict them, and a flag when they drift away from it (recalibration due).
Its picture, ``calibration.png``, is drawn in :mod:`epec_ground.report.plots`.

A sol after the calibration's last sol is flagged when its RMS pixel residual exceeds
``RECALIBRATION_FACTOR`` times the calibration's own held-out RMS (the size a sol the fit
did not see is expected to have) and at least ``MIN_RESIDUAL_PX``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from epec_ground.calibration.correction import calibrated_models
from epec_ground.calibration.file_format import CalibrationFile
from epec_ground.calibration.observations import calibration_data

RECALIBRATION_FACTOR = 3.0
MIN_RESIDUAL_PX = 0.2


@dataclass(frozen=True)
class SolResidual:
    sol: int
    observations: int
    rms_px: float
    nominal_rms_px: float
    fitted: bool          # the sol is one the calibration was fitted to
    recalibrate: bool


def calibration_residuals(history, doc: CalibrationFile, arm) -> list[SolResidual]:
    """Per sol of ``doc.vehicle``'s history: the calibrated and nominal RMS residual (px),
    every unit's sols included (one after a camera swap is where the residual should show)."""
    found = calibration_data(history, doc.vehicle, one_camera=False)
    data = found.data
    cal = calibrated_models(doc, arm, found.left_model, found.right_model)
    em = cal.em
    calibrated = em.ring_pixels(cal.delta, data.joints_rad, data.gravity) - data.pixels_px
    nominal = em.ring_pixels(em.zeros(), data.joints_rad, data.gravity) - data.pixels_px
    heldout = doc.residuals.get("heldout_rms_px") or doc.residuals.get("fit_rms_px") or 0.0
    limit = max(MIN_RESIDUAL_PX, RECALIBRATION_FACTOR * float(heldout))
    fitted = set(doc.sols)
    out = []
    for sol in data.sol_list:
        m = data.sols == sol
        rms = float(np.sqrt(np.nanmean(calibrated[m] ** 2)))
        out.append(SolResidual(int(sol), int(m.sum()), rms,
                               float(np.sqrt(np.nanmean(nominal[m] ** 2))), sol in fitted,
                               sol > max(fitted) and rms > limit))
    return out


__all__ = ["SolResidual", "calibration_residuals"]
