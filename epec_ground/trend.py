"""Mission-history trends of the correction vector (paper §5.2, Figures 11 and 16).

"Monitoring the correction vector over the mission duration provides insight into the
performance of the arm and camera models over time" (paper §5.2). This module turns the
history's accepted corrections into:

- per-sol statistics for each vehicle: record count, mean and 95th percentile of
  ``|correction|``, mean components, and the verification errors of that sol (Table IV);
- drift flags: a sustained change of the correction within one workspace region, found by
  a two-sided CUSUM per rover-frame component (:func:`detect_drift`, ``TrendConfig``);
- ``trend.png`` (Figure 16 style), ``field.png`` (Figure 11 style: vectors anchored at the
  vision position, pointing to the kinematic one, i.e. towards the commanded target) and
  ``trend.csv``.

Everything is vectorized over records; the only Python loops run over sols, regions and
vehicles, never over records.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from epec_ground.config import TrendConfig
from epec_ground.fileio import atomic_write_bytes, atomic_write_text
from epec_ground.history import CorrectionArrays, VerificationRecord

AXES = ("x", "y", "z")
MAD_TO_SIGMA = 1.4826
MIN_ALLOWANCE_SIGMAS = 1.0
FIELD_MAX_ARROWS = 1500
FIELD_CELL_M = 0.05


# --- results ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class SolStats:
    """One vehicle's corrections on one sol."""

    vehicle: str
    sol: int
    records: int
    mean_norm_m: float
    p95_norm_m: float
    mean_correction_m: tuple[float, float, float]
    verifications: int
    mean_final_error_m: float | None

    def to_dict(self) -> dict[str, Any]:
        return {"vehicle": self.vehicle, "sol": self.sol, "records": self.records,
                "mean_norm_m": self.mean_norm_m, "p95_norm_m": self.p95_norm_m,
                "mean_correction_m": list(self.mean_correction_m),
                "verifications": self.verifications,
                "mean_final_error_m": self.mean_final_error_m}


@dataclass(frozen=True)
class DriftFlag:
    """A sustained change of one correction component in one workspace region."""

    vehicle: str
    region_center_m: tuple[float, float, float]
    component: str            # "x" | "y" | "z" (rover frame)
    direction: str            # "+" | "-"
    records: int              # records in the region
    baseline_m: float         # the component's reference (median of the baseline records)
    noise_m: float            # its robust noise (MAD x 1.4826, floored)
    change_sol: int           # first sol of the changed level (the CUSUM's last restart)
    alarm_sol: int            # sol on which the CUSUM crossed its decision interval
    shift_m: float            # median after the change minus the baseline
    statistic: float          # the largest CUSUM value, in noise units
    threshold: float          # the decision interval, in noise units

    def to_dict(self) -> dict[str, Any]:
        return {"vehicle": self.vehicle, "region_center_m": list(self.region_center_m),
                "component": self.component, "direction": self.direction,
                "records": self.records, "baseline_m": self.baseline_m,
                "noise_m": self.noise_m, "change_sol": self.change_sol,
                "alarm_sol": self.alarm_sol, "shift_m": self.shift_m,
                "statistic_sigmas": self.statistic, "threshold_sigmas": self.threshold}


@dataclass(frozen=True)
class VehicleSummary:
    """One vehicle over the selected sols."""

    vehicle: str
    first_sol: int
    last_sol: int
    sols: int
    records: int
    mean_norm_m: float
    p95_norm_m: float
    verifications: int
    mean_final_error_m: float | None
    p95_final_error_m: float | None
    drift_flags: int

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class TrendResult:
    """Everything ``epec-trend`` reports."""

    vehicles: tuple[VehicleSummary, ...]
    per_sol: tuple[SolStats, ...]
    drift: tuple[DriftFlag, ...]
    method: str
    records: int

    def to_dict(self) -> dict[str, Any]:
        return {"records": self.records, "method": self.method,
                "vehicles": [v.to_dict() for v in self.vehicles],
                "sols": [s.to_dict() for s in self.per_sol],
                "drift": [d.to_dict() for d in self.drift]}


# --- statistics ------------------------------------------------------------------------------


def _group_starts(*keys: np.ndarray) -> np.ndarray:
    """Start indices of runs of equal consecutive keys (arrays already sorted by them)."""
    n = keys[0].shape[0]
    change = np.zeros(n, dtype=bool)
    change[:1] = True
    for key in keys:
        change[1:] |= key[1:] != key[:-1]
    return np.flatnonzero(change)


def grouped_percentile(values: np.ndarray, starts: np.ndarray, q: float) -> np.ndarray:
    """``np.percentile(..., q)`` (linear interpolation) of each contiguous group."""
    n = values.shape[0]
    ends = np.append(starts[1:], n)
    group = np.repeat(np.arange(starts.size), ends - starts)
    order = np.lexsort((values, group))
    ranked = values[order]
    position = (ends - starts - 1) * (q / 100.0)
    low = np.floor(position).astype(int)
    high = np.minimum(low + 1, ends - starts - 1)
    frac = position - low
    return ranked[starts + low] * (1.0 - frac) + ranked[starts + high] * frac


def per_sol_stats(arrays: CorrectionArrays,
                  verifications: Sequence[VerificationRecord] = ()) -> list[SolStats]:
    """Per (vehicle, sol): count, mean and p95 of |correction|, mean components, and the
    verifications of that sol. ``arrays`` must be ordered by vehicle then sol (as
    ``History.correction_arrays`` returns them)."""
    errors: dict[tuple[str, int], list[float]] = {}
    for v in verifications:
        errors.setdefault((v.vehicle, int(v.sol)), []).append(float(v.final_error_norm_m))
    out: list[SolStats] = []
    if len(arrays):
        norms = np.linalg.norm(arrays.correction_m, axis=1)
        starts = _group_starts(arrays.vehicle, arrays.sol)
        counts = np.diff(np.append(starts, len(arrays)))
        mean_norm = np.add.reduceat(norms, starts) / counts
        mean_c = np.add.reduceat(arrays.correction_m, starts, axis=0) / counts[:, None]
        p95 = grouped_percentile(norms, starts, 95.0)
        for i, start in enumerate(starts):
            key = (str(arrays.vehicle[start]), int(arrays.sol[start]))
            errs = errors.pop(key, [])
            out.append(SolStats(key[0], key[1], int(counts[i]), float(mean_norm[i]),
                                float(p95[i]), tuple(float(c) for c in mean_c[i]), len(errs),
                                float(np.mean(errs)) if errs else None))
    for (vehicle, sol), errs in errors.items():   # verified sols without a fresh correction
        out.append(SolStats(vehicle, sol, 0, math.nan, math.nan, (math.nan,) * 3, len(errs),
                            float(np.mean(errs))))
    out.sort(key=lambda s: (s.vehicle, s.sol))
    return out


def page_cusum(increments: np.ndarray) -> np.ndarray:
    """One-sided Page CUSUM ``S_t = max(0, S_{t-1} + x_t)``, ``S_0 = 0``, vectorized along
    axis 0: ``S_t = W_t - min(0, min_{j<=t} W_j)`` with ``W`` the cumulative sum."""
    walk = np.cumsum(increments, axis=0)
    return walk - np.minimum(np.minimum.accumulate(walk, axis=0), 0.0)


def _local_model(positions_m: np.ndarray, corrections_m: np.ndarray, center_m: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares ``c = a + B (p - center)`` over a region's baseline records: the
    correction varies across the workspace (paper §5.2), so drift is judged on what the
    position does not explain. Falls back to the median (B = 0) when the baseline
    positions do not span 3-D."""
    design = np.hstack([np.ones((positions_m.shape[0], 1)), positions_m - center_m])
    if positions_m.shape[0] >= 8 and np.linalg.matrix_rank(design) == 4:
        coef, *_ = np.linalg.lstsq(design, corrections_m, rcond=None)
        return coef[0], coef[1:]
    return np.median(corrections_m, axis=0), np.zeros((3, 3))


def cusum_region(sols: np.ndarray, positions_m: np.ndarray, corrections_m: np.ndarray,
                 center_m: np.ndarray, config: TrendConfig) -> list[dict[str, Any]]:
    """Two-sided CUSUM of each correction component of one workspace region.

    Records (in sol order) become one sample per sol: the mean residual from the region's
    local linear model (:func:`_local_model`, fitted on the first ``baseline_sols`` sols
    that observed the region). The baseline sols' samples give the noise ``sigma``
    (MAD x 1.4826, at least ``min_noise_m``). Standardized samples ``z = r / sigma`` feed
    ``S+ = CUSUM(z - k)`` and ``S- = CUSUM(-z - k)`` with allowance
    ``k = max(drift_threshold_m / (2 sigma), 1)`` and decision interval
    ``h = decision_sigmas``: a change of ``drift_threshold_m`` sustained over a few sols
    alarms, noise practically never does (in-control run length above 10^4 samples).
    Returns one dict per component and direction that alarmed; needs ``min_sols`` sols
    after the baseline."""
    starts = _group_starts(sols)
    n_sols = starts.size
    n_base = config.baseline_sols
    if n_sols < n_base + config.min_sols:
        return []
    base_end = starts[n_base]
    offset, gradient = _local_model(positions_m[:base_end], corrections_m[:base_end], center_m)
    residual = corrections_m - offset - (positions_m - center_m) @ gradient.T
    counts = np.diff(np.append(starts, sols.shape[0]))
    samples = np.add.reduceat(residual, starts, axis=0) / counts[:, None]
    sample_sols = sols[starts]
    baseline = samples[:n_base]
    center_level = np.median(baseline, axis=0)
    sigma = np.maximum(MAD_TO_SIGMA * np.median(np.abs(baseline - center_level), axis=0),
                       config.min_noise_m)
    allowance = np.maximum(config.drift_threshold_m / (2.0 * sigma), MIN_ALLOWANCE_SIGMAS)
    z = (samples[n_base:] - center_level) / sigma
    h = config.decision_sigmas
    level_m = offset + center_level
    flags = []
    for direction, sign in (("+", 1.0), ("-", -1.0)):
        s = page_cusum(sign * z - allowance)
        alarmed = s > h
        for axis in np.flatnonzero(alarmed.any(axis=0)):
            alarm = int(np.argmax(alarmed[:, axis]))
            zeros = np.flatnonzero(s[:alarm, axis] <= 0.0)
            change = int(zeros[-1]) + 1 if zeros.size else 0
            after = samples[n_base + change:, axis]
            flags.append({"component": AXES[axis], "direction": direction,
                          "baseline_m": float(level_m[axis]), "noise_m": float(sigma[axis]),
                          "change_sol": int(sample_sols[n_base + change]),
                          "alarm_sol": int(sample_sols[n_base + alarm]),
                          "shift_m": float(np.median(after) - center_level[axis]),
                          "statistic": float(s[:, axis].max()), "threshold": float(h)})
    return flags


def detect_drift(arrays: CorrectionArrays, config: TrendConfig) -> list[DriftFlag]:
    """Drift flags over workspace regions (cubes of ``region_size_m`` by kinematic
    position), per vehicle, by :func:`cusum_region`."""
    if config.method != "cusum":
        raise ValueError(f"unknown drift method {config.method!r}")
    if not len(arrays):
        return []
    cells = np.floor(arrays.kinematic_position_m / config.region_size_m).astype(np.int64)
    _, vehicle_code = np.unique(arrays.vehicle, return_inverse=True)
    order = np.lexsort((np.arange(len(arrays)), arrays.sol, cells[:, 2], cells[:, 1],
                        cells[:, 0], vehicle_code))
    keys = (vehicle_code[order], cells[order, 0], cells[order, 1], cells[order, 2])
    starts = _group_starts(*keys)
    ends = np.append(starts[1:], len(arrays))
    flags = []
    for start, end in zip(starts, ends):
        if end - start < config.baseline_sols + config.min_sols:
            continue
        idx = order[start:end]
        center = (cells[idx[0]] + 0.5) * config.region_size_m
        for f in cusum_region(arrays.sol[idx], arrays.kinematic_position_m[idx],
                              arrays.correction_m[idx], center, config):
            flags.append(DriftFlag(vehicle=str(arrays.vehicle[idx[0]]),
                                   region_center_m=tuple(float(c) for c in center),
                                   records=int(end - start), **f))
    flags.sort(key=lambda d: (d.vehicle, d.alarm_sol, d.region_center_m, d.component))
    return flags


def vehicle_summaries(arrays: CorrectionArrays, per_sol: Sequence[SolStats],
                      verifications: Sequence[VerificationRecord],
                      drift: Sequence[DriftFlag]) -> list[VehicleSummary]:
    """One line per vehicle: sols, counts, |correction| mean and p95, verification errors."""
    vehicles = sorted(set(arrays.vehicle.tolist()) | {v.vehicle for v in verifications})
    out = []
    for vehicle in vehicles:
        mine = arrays.vehicle == vehicle
        norms = np.linalg.norm(arrays.correction_m[mine], axis=1)
        sols = [s.sol for s in per_sol if s.vehicle == vehicle]
        errs = np.array([v.final_error_norm_m for v in verifications if v.vehicle == vehicle])
        out.append(VehicleSummary(
            vehicle=vehicle, first_sol=min(sols), last_sol=max(sols),
            sols=len({s.sol for s in per_sol if s.vehicle == vehicle and s.records}),
            records=int(norms.size),
            mean_norm_m=float(norms.mean()) if norms.size else math.nan,
            p95_norm_m=float(np.percentile(norms, 95)) if norms.size else math.nan,
            verifications=int(errs.size),
            mean_final_error_m=float(errs.mean()) if errs.size else None,
            p95_final_error_m=float(np.percentile(errs, 95)) if errs.size else None,
            drift_flags=sum(1 for d in drift if d.vehicle == vehicle)))
    return out


def compute_trend(arrays: CorrectionArrays, verifications: Sequence[VerificationRecord],
                  config: TrendConfig) -> TrendResult:
    """Per-sol statistics, per-vehicle summaries and drift flags."""
    per_sol = per_sol_stats(arrays, verifications)
    drift = detect_drift(arrays, config)
    vehicles = vehicle_summaries(arrays, per_sol, verifications, drift)
    return TrendResult(tuple(vehicles), tuple(per_sol), tuple(drift), config.method,
                       len(arrays))


# --- files -----------------------------------------------------------------------------------


CSV_COLUMNS = ("vehicle", "sol", "records", "mean_norm_m", "p95_norm_m", "mean_cx_m",
               "mean_cy_m", "mean_cz_m", "verifications", "mean_final_error_m",
               "drift_alarms")


def _csv_number(value: float | None) -> str:
    return "" if value is None or not math.isfinite(value) else repr(float(value))


def trend_csv(result: TrendResult) -> str:
    """``trend.csv``: one row per vehicle and sol, metres (lossless ``repr`` floats)."""
    alarms: dict[tuple[str, int], int] = {}
    for d in result.drift:
        alarms[(d.vehicle, d.alarm_sol)] = alarms.get((d.vehicle, d.alarm_sol), 0) + 1
    lines = [",".join(CSV_COLUMNS)]
    for s in result.per_sol:
        lines.append(",".join([
            s.vehicle, str(s.sol), str(s.records), _csv_number(s.mean_norm_m),
            _csv_number(s.p95_norm_m), *(_csv_number(c) for c in s.mean_correction_m),
            str(s.verifications), _csv_number(s.mean_final_error_m),
            str(alarms.get((s.vehicle, s.sol), 0))]))
    return "\n".join(lines) + "\n"


def _figure_bytes(fig) -> bytes:
    import io

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, metadata={"Software": None},
                pil_kwargs={"compress_level": 3})
    return buffer.getvalue()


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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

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
            sol_axis = [s.sol for s in stats]
            ax_norm.plot(*gap_broken(sol_axis, [s.mean_norm_m * 1e3 for s in stats]), "-",
                         marker=".", ms=3, color="C0", lw=1.4, label="mean per sol")
            ax_norm.plot(*gap_broken(sol_axis, [s.p95_norm_m * 1e3 for s in stats]), "--",
                         color="C1", lw=1.0, label="95th percentile per sol")
            for axis, color in zip(range(3), ("C3", "C2", "C4")):
                ax_comp.plot(*gap_broken(sol_axis, [s.mean_correction_m[axis] * 1e3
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
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))   # sols, not 698.5
            if ax.get_legend_handles_labels()[0]:
                low, high = ax.get_ylim()
                ax.set_ylim(low, high + 0.3 * (high - low))   # room for the legend
                ax.legend(loc="upper right", fontsize=8, ncol=5, framealpha=0.9)
    # Fixed margins: tight_layout would cost more than the drawing itself at 100k records.
    fig.subplots_adjust(left=0.07, right=0.98, top=1 - 0.35 / fig.get_figheight(),
                        bottom=0.55 / fig.get_figheight(), hspace=0.42)
    path = Path(path)
    atomic_write_bytes(path, _figure_bytes(fig))
    plt.close(fig)
    return path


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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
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
    path = Path(path)
    atomic_write_bytes(path, _figure_bytes(fig))
    plt.close(fig)
    return path


def write_outputs(result: TrendResult, arrays: CorrectionArrays,
                  verifications: Sequence[VerificationRecord], out_dir: str | Path
                  ) -> dict[str, Path]:
    """``trend.png``, ``field.png`` and ``trend.csv`` into ``out_dir`` (atomic writes)."""
    out_dir = Path(out_dir)
    csv_path = out_dir / "trend.csv"
    atomic_write_text(csv_path, trend_csv(result))
    vehicles = [v.vehicle for v in result.vehicles]
    return {"trend_png": plot_trend(result, arrays, verifications, out_dir / "trend.png"),
            "field_png": plot_field(arrays, vehicles, out_dir / "field.png"),
            "trend_csv": csv_path}
