"""The calibration's prediction residual over the mission (``epec-trend --calibration``;
issue 15 item 5): per sol, how far the fresh ring detections lie from where the calibrated
arm and cameras predict them, and a flag when they drift away from it (recalibration due).

A sol after the calibration's last sol is flagged when its RMS pixel residual exceeds
``RECALIBRATION_FACTOR`` times the calibration's own held-out RMS (the size a sol the fit
did not see is expected to have) and at least ``MIN_RESIDUAL_PX``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from epec_ground.calibration.command import calibrated_models
from epec_ground.calibration.file import CalibrationFile
from epec_ground.calibration.history_data import calibration_data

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
    """Per sol of ``doc.vehicle``'s history: the calibrated and nominal RMS residual (px)."""
    found = calibration_data(history, doc.vehicle)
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


def plot_calibration_residuals(rows: list[SolResidual], doc: CalibrationFile,
                               path: str | Path) -> Path:
    """``calibration.png``: the per-sol residuals, fitted sols shaded, flags marked."""
    from epec_ground.report.mpl import agg_pyplot
    from epec_ground.report.plots import save_figure

    plt = agg_pyplot()

    fig, ax = plt.subplots(figsize=(9, 3.6))
    sols = [r.sol for r in rows]
    ax.plot(sols, [r.nominal_rms_px for r in rows], "o-", color="#c9553d", ms=3,
            label="nominal models")
    ax.plot(sols, [r.rms_px for r in rows], "o-", color="#2f7fbf", ms=3,
            label=f"calibration {doc.id}")
    if doc.sols:
        ax.axvspan(min(doc.sols) - 0.5, max(doc.sols) + 0.5, color="#eef1f4",
                   label="sols fitted")
    for r in rows:
        if r.recalibrate:
            ax.axvline(r.sol, color="#8a1414", lw=1, ls="--")
    if any(r.recalibrate for r in rows):
        ax.plot([], [], color="#8a1414", ls="--", label="recalibration due")
    if rows and min(r.rms_px for r in rows) > 0:
        ax.set_yscale("log")
    ax.set_xlabel("sol")
    ax.set_ylabel("ring centre RMS residual (px)")
    ax.set_title(f"{doc.vehicle}: fresh detections against the calibrated prediction")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)


__all__ = ["SolResidual", "calibration_residuals", "plot_calibration_residuals"]
