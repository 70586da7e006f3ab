"""The mission-trend pictures (paper §5.2): ``trend.png`` (Figure 16 style: the correction
per sol and its components, verification errors, drift flags) and ``field.png`` (Figure 11
style: the correction vectors over the workspace, coloured by sol) and ``uncertainty.png``
(the stated 95 % radius of each verified uplink against its measured final error), and
``calibration.png`` of ``epec-trend --calibration`` (the fresh detections' residual against a
calibration's prediction, per sol: :mod:`epec_ground.calibration.drift` computes it).

:mod:`epec_ground.trend` computes what is drawn (``TrendResult``) and writes the outputs;
this module only draws. matplotlib is imported inside the functions (heavy, and the ``Agg``
backend must be chosen before ``pyplot``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from epec_ground.base.fileio import atomic_write_bytes
from epec_ground.history import CorrectionArrays, VerificationRecord
from epec_ground.report.mpl import agg_pyplot

if TYPE_CHECKING:
    from epec_ground.calibration.drift import SolResidual
    from epec_ground.calibration.file_format import CalibrationFile
    from epec_ground.trend import StatedPlacement, TrendResult

#: Component names of the rover frame, in the legends.
AXES = ("x", "y", "z")
#: Above this many records of a vehicle, field.png draws one mean arrow per square of
#: ``FIELD_CELL_M`` instead of every record.
FIELD_MAX_ARROWS = 1500
FIELD_CELL_M = 0.05


def _figure_bytes(fig) -> bytes:
    import io

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, metadata={"Software": None},
                pil_kwargs={"compress_level": 3})
    return buffer.getvalue()


def save_figure(fig, path: str | Path) -> Path:
    """Write ``fig`` as a reproducible PNG at ``path`` (atomic) and close it; returns the path."""
    import matplotlib.pyplot as plt

    path = Path(path)
    atomic_write_bytes(path, _figure_bytes(fig))
    plt.close(fig)
    return path


def gap_broken(sols: Sequence[int], values: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """``sols`` and ``values`` with a NaN between two sols that are not consecutive, so a
    plotted line stops at a sol without data instead of drawing across it."""
    sols = np.asarray(sols, dtype=float)
    values = np.asarray(values, dtype=float)
    gaps = np.flatnonzero(np.diff(sols) > 1) + 1
    return np.insert(sols, gaps, np.nan), np.insert(values, gaps, np.nan)


def plot_trend(result: TrendResult, arrays: CorrectionArrays,
               verifications: Sequence[VerificationRecord], path: str | Path) -> Path:
    """``trend.png`` (paper Figure 16): per vehicle, |correction| of every record with the
    per-sol mean and 95th percentile and the verification errors, above the per-sol mean
    x/y/z components; drift alarms as vertical lines. The per-sol lines are broken at sols
    without data (``gap_broken``), with a marker on each sol that has some."""
    plt = agg_pyplot()

    vehicles = [v.vehicle for v in result.vehicles] or ["(none)"]
    fig, axes = plt.subplots(2 * len(vehicles), 1, figsize=(11, 3.1 * 2 * len(vehicles)),
                             squeeze=False, sharex=False)
    for row, vehicle in enumerate(vehicles):
        ax_norm, ax_comp = axes[2 * row, 0], axes[2 * row + 1, 0]
        mine = arrays.vehicle == vehicle
        stats = [s for s in result.per_sol if s.vehicle == vehicle and s.records]
        ax_norm.set_title(f"{vehicle}: correction vector per sol "
                          "(kinematic − vision fiducial position)", fontsize=11)
        if not stats:
            ax_norm.text(0.5, 0.5, "no accepted corrections", ha="center", va="center",
                         transform=ax_norm.transAxes)
        else:
            ax_norm.plot(arrays.sol[mine], np.linalg.norm(arrays.correction_m[mine], axis=1)
                         * 1e3, ".", ms=2.5, color="0.55", alpha=0.6, rasterized=True,
                         label="each observation")
            per_sol = [s.sol for s in stats]
            ax_norm.plot(*gap_broken(per_sol, [s.mean_norm_m * 1e3 for s in stats]), "-",
                         marker=".", ms=3, color="C0", lw=1.4, label="mean per sol")
            ax_norm.plot(*gap_broken(per_sol, [s.p95_norm_m * 1e3 for s in stats]), "--",
                         color="C1", lw=1.0, label="95th percentile per sol")
            for axis, color in zip(range(3), ("C3", "C2", "C4")):
                ax_comp.plot(*gap_broken(per_sol, [s.mean_correction_m[axis] * 1e3
                                                    for s in stats]), "-", marker=".", ms=3,
                             color=color, lw=1.2, label=f"{AXES[axis]} (mean per sol)")
            ax_comp.axhline(0.0, color="0.3", lw=0.6)
        errs = [v for v in verifications if v.vehicle == vehicle]
        if errs:
            ax_norm.plot([v.sol for v in errs], [v.final_error_norm_m * 1e3 for v in errs],
                         "x", color="C3", ms=6, mew=1.5, label="verified final error")
        alarms = sorted({d.alarm_sol for d in result.drift if d.vehicle == vehicle})
        for i, sol in enumerate(alarms):
            for ax in (ax_norm, ax_comp):
                ax.axvline(sol, color="red", ls=":", lw=1.0,
                           label="drift flag" if (i == 0 and ax is ax_comp) else None)
        ax_norm.set_ylabel("|correction| (mm)")
        ax_comp.set_ylabel("component (mm)")
        ax_comp.set_xlabel("sol")
        ax_comp.set_title(f"{vehicle}: mean correction components, rover frame "
                          "(+x forward, +y right, +z down)", fontsize=10)
        for ax in (ax_norm, ax_comp):
            ax.grid(True, alpha=0.3)
            sol_axis(ax, [*np.unique(arrays.sol[mine]).tolist(), *(v.sol for v in errs),
                          *alarms], max_labelled=12)   # sols, not 698.5
            if ax.get_legend_handles_labels()[0]:
                low, high = ax.get_ylim()
                ax.set_ylim(low, high + 0.3 * (high - low))   # room for the legend
                ax.legend(loc="upper right", fontsize=8, ncol=5, framealpha=0.9)
    # Fixed margins: tight_layout would cost more than the drawing itself at 100k records.
    fig.subplots_adjust(left=0.07, right=0.98, top=1 - 0.35 / fig.get_figheight(),
                        bottom=0.55 / fig.get_figheight(), hspace=0.42)
    return save_figure(fig, path)


def field_vectors(arrays: CorrectionArrays, vehicle: str, plane: tuple[int, int],
                  max_arrows: int = FIELD_MAX_ARROWS
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Anchors (vision positions, (N, 3)), vectors (corrections, (N, 3)) and sols (N,) of
    one vehicle's field as seen in ``plane`` (two axis indices). Above ``max_arrows``
    records, the mean per ``FIELD_CELL_M`` square of the plane instead (mean sol; fourth
    value True), so each view shows one arrow per cell rather than a stack of them."""
    mine = arrays.vehicle == vehicle
    anchors, vectors = arrays.vision_position_m[mine], arrays.correction_m[mine]
    sols = arrays.sol[mine].astype(float)
    if anchors.shape[0] <= max_arrows:
        return anchors, vectors, sols, False
    cells = np.floor(anchors[:, list(plane)] / FIELD_CELL_M).astype(np.int64)
    _, inverse, counts = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    mean_anchor = np.stack([np.bincount(inverse, anchors[:, i]) for i in range(3)], 1)
    mean_vector = np.stack([np.bincount(inverse, vectors[:, i]) for i in range(3)], 1)
    mean_sol = np.bincount(inverse, sols) / counts
    return mean_anchor / counts[:, None], mean_vector / counts[:, None], mean_sol, True


def _nice(value: float) -> float:
    """The number of the form 1, 2 or 5 x 10^k nearest to ``value`` (in ratio)."""
    if value <= 0 or not math.isfinite(value):
        return 1.0
    exponent = math.floor(math.log10(value))
    candidates = [m * 10.0 ** e for e in (exponent, exponent + 1) for m in (1.0, 2.0, 5.0)]
    return min(candidates, key=lambda c: abs(math.log(c / value)))


def plot_field(arrays: CorrectionArrays, vehicles: Sequence[str], path: str | Path) -> Path:
    """``field.png`` (paper Figure 11): the correction vectors over the workspace, anchored
    at the vision position and pointing to the kinematic one (towards the commanded target),
    in a top view (x-y) and a side view (x-z, +z down drawn downwards); arrows magnified by
    a stated factor, coloured by sol (one colour scale for every panel: a change of the
    field over the mission shows as a change of colour), with a scale key."""
    plt = agg_pyplot()
    from matplotlib.ticker import MaxNLocator

    vehicles = list(vehicles) or ["(none)"]
    fig, axes = plt.subplots(len(vehicles), 2, figsize=(12, 5.2 * len(vehicles)),
                             squeeze=False)
    # One magnification for every panel, so arrows compare across views and vehicles.
    typical_m = (float(np.percentile(np.linalg.norm(arrays.correction_m, axis=1), 90))
                 if len(arrays) else 1e-3) or 1e-3
    key_mm = _nice(typical_m * 1e3)
    sol_range = ((float(np.min(arrays.sol)), float(np.max(arrays.sol))) if len(arrays)
                 else (0.0, 1.0))
    if sol_range[0] == sol_range[1]:
        sol_range = (sol_range[0] - 0.5, sol_range[1] + 0.5)
    magnify: float | None = None     # set by the first panel with arrows
    for row, vehicle in enumerate(vehicles):
        n_records = int(np.sum(arrays.vehicle == vehicle))
        for col, (i, j, name) in enumerate(((0, 1, "top view (x–y)"),
                                            (0, 2, "side view (x–z)"))):
            ax = axes[row, col]
            anchors, vectors, sols, aggregated = field_vectors(arrays, vehicle, (i, j))
            label = f"{vehicle}: correction vector field, {name}"
            label += (f"\nmean per {FIELD_CELL_M * 100:.0f} cm square of {n_records} records"
                      if aggregated else f"\n{n_records} records")
            ax.set_title(label, fontsize=10)
            if anchors.shape[0] == 0:
                ax.text(0.5, 0.5, "no accepted corrections", ha="center", va="center",
                        transform=ax.transAxes)
                continue
            extent = max(float(np.ptp(anchors[:, i])), float(np.ptp(anchors[:, j])), 0.05)
            if magnify is None:
                spacing_m = (FIELD_CELL_M if aggregated
                             else extent / math.sqrt(anchors.shape[0]))
                magnify = _nice(0.9 * spacing_m / typical_m)
            quiver = ax.quiver(anchors[:, i], anchors[:, j], vectors[:, i] * magnify,
                               vectors[:, j] * magnify, sols, angles="xy",
                               scale_units="xy", scale=1.0, cmap="viridis", width=0.0045,
                               headwidth=3.5, headlength=4.0)
            quiver.set_clim(*sol_range)   # one colour scale for every panel
            # quiver leaves the arrow heads out of the data limits: add them, so no arrow
            # is cut at the edge of the panel
            heads = anchors[:, [i, j]] + vectors[:, [i, j]] * magnify
            ax.update_datalim(np.concatenate([anchors[:, [i, j]], heads]))
            ax.autoscale_view()
            ax.quiverkey(quiver, 0.70, -0.13, key_mm * 1e-3 * magnify,
                         f"{key_mm:g} mm (arrows ×{magnify:g})", labelpos="E",
                         coordinates="axes", fontproperties={"size": 8})
            ax.set_xlabel("x forward (m)", loc="left")
            ax.set_ylabel("y right (m)" if j == 1 else "z down (m)")
            if j == 2:
                ax.invert_yaxis()
            ax.set_aspect("equal", adjustable="datalim")
            ax.margins(0.08)
            ax.grid(True, alpha=0.3)
            fig.colorbar(quiver, ax=ax, shrink=0.8, ticks=MaxNLocator(integer=True),
                         label="mean sol of the square" if aggregated else "sol")
    fig.suptitle("Arrows start at the vision position and point to the kinematic position "
                 "(towards the commanded target)", fontsize=9, y=0.995)
    fig.subplots_adjust(left=0.07, right=0.97, top=1 - 0.75 / fig.get_figheight(),
                        bottom=0.75 / fig.get_figheight(), hspace=0.42, wspace=0.18)
    return save_figure(fig, path)


def sol_axis(ax, sols: Sequence[int], max_labelled: int = 15) -> None:
    """An x axis of sols with whole-sol ticks only: each sol when there are few (one sol
    included, where matplotlib's integer locator falls back to fractions), else integer
    ticks; half a sol of room either side."""
    from matplotlib.ticker import MaxNLocator

    unique = sorted({int(s) for s in sols})
    if not unique:
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        return
    ax.set_xlim(unique[0] - 0.5, unique[-1] + 0.5)
    if len(unique) <= max_labelled:
        ax.set_xticks(unique, [str(s) for s in unique])
    else:
        ax.xaxis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=1))


def plot_uncertainty(stated: Sequence[StatedPlacement], path: str | Path) -> Path:
    """``uncertainty.png``: per vehicle and sol, the 95 % radius each verified command
    stated beside the final error its verification measured, and the fraction inside."""
    plt = agg_pyplot()

    vehicles = sorted({s.vehicle for s in stated}) or ["(none)"]
    fig, axes = plt.subplots(len(vehicles), 1, figsize=(11, 3.4 * len(vehicles)),
                             squeeze=False)
    for ax, vehicle in zip(axes[:, 0], vehicles):
        mine = [s for s in stated if s.vehicle == vehicle]
        if not mine:
            ax.text(0.5, 0.5, "no verified command with a stated uncertainty", ha="center",
                    va="center", transform=ax.transAxes)
        else:
            sols = np.array([s.sol for s in mine], dtype=float)
            radius = np.array([s.stated_p95_m for s in mine]) * 1e3
            error = np.array([s.final_error_m for s in mine]) * 1e3
            ax.plot(sols - 0.12, radius, "v", color="C0", ms=6, label="stated 95 % radius")
            ax.plot(sols + 0.12, error, "x", color="C3", ms=6, mew=1.5,
                    label="verified final error")
            for x, r, e in zip(sols, radius, error):
                ax.plot([x - 0.12, x + 0.12], [r, e], color="0.75", lw=0.8)
            inside = float(np.mean(error <= radius))
            ax.set_title(f"{vehicle}: stated 95 % radius against the verified final error "
                         f"({inside:.0%} of {len(mine)} inside)", fontsize=11)
            ax.set_yscale("log")
            ax.legend(loc="upper right", fontsize=8)
        ax.set_xlabel("sol of the verification")
        ax.set_ylabel("mm")
        ax.grid(True, alpha=0.3, which="both")
        sol_axis(ax, [s.sol for s in mine])
    fig.subplots_adjust(left=0.07, right=0.98, top=1 - 0.4 / fig.get_figheight(),
                        bottom=0.55 / fig.get_figheight(), hspace=0.45)
    return save_figure(fig, path)


def plot_calibration_residuals(rows: list[SolResidual], doc: CalibrationFile,
                               path: str | Path) -> Path:
    """``calibration.png``: the per-sol residuals, fitted sols shaded, flags marked."""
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


__all__ = ["field_vectors", "gap_broken", "plot_calibration_residuals", "plot_field",
           "plot_trend", "plot_uncertainty", "sol_axis"]
