"""Mission-history trends of the correction vector (paper §5.2, Figures 11 and 16).

"Monitoring the correction vector over the mission duration provides insight into the
performance of the arm and camera models over time" (paper §5.2). This module turns the
history's accepted corrections into:

- per-sol statistics for each vehicle: record count, mean and 95th percentile of
  ``|correction|``, mean components, and the verification errors of that sol (Table IV);
- drift flags: a sustained change of the correction within one workspace region, found by
  a two-sided CUSUM per rover-frame component (:func:`detect_drift`, ``TrendConfig``);
- ``trend.png`` (Figure 16 style), ``field.png`` (Figure 11 style: vectors anchored at the
  vision position, pointing to the kinematic one, i.e. towards the commanded target), both
  drawn by :mod:`epec_ground.report.plots`, and ``trend.csv``;
- ``uncertainty.png``: the 95 % radius each verified uplink stated beside its measured
  final error (:func:`stated_placements`, ``epec_ground.uncertainty``).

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

from epec_ground.base.fileio import atomic_write_text
from epec_ground.config import TrendConfig
from epec_ground.history import CorrectionArrays, VerificationRecord
from epec_ground.report.plots import AXES, plot_field, plot_trend, plot_uncertainty

MAD_TO_SIGMA = 1.4826
MIN_ALLOWANCE_SIGMAS = 1.0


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


@dataclass(frozen=True)
class StatedPlacement:
    """A verified command beside the uncertainty its uplink stated (``epec_ground.
    uncertainty``): the 95 % radius and the final error the verification pair measured."""

    vehicle: str
    sol: int                 # the verification's sol
    uplink_sol: int
    target_id: str
    stated_p95_m: float
    final_error_m: float

    def to_dict(self) -> dict:
        return {"vehicle": self.vehicle, "sol": self.sol, "uplink_sol": self.uplink_sol,
                "target_id": self.target_id, "stated_p95_m": self.stated_p95_m,
                "final_error_m": self.final_error_m}


def stated_placements(verifications: Sequence[VerificationRecord], history
                      ) -> list[StatedPlacement]:
    """Each verification with the 95 % radius its uplink stated (the uplink found by its
    digest in the history, read and verified); uplinks that cannot be read or state no
    uncertainty are left out."""
    from epec_ground.base.errors import EpecError
    from epec_ground.uplink import read_uplink

    out = []
    for v in verifications:
        record = history.uplink(v.uplink_digest) if v.uplink_digest else None
        if record is None:
            continue
        try:
            doc = read_uplink(record.path)
        except EpecError:
            continue
        if doc.uncertainty is None or doc.digest != v.uplink_digest:
            continue
        out.append(StatedPlacement(v.vehicle, int(v.sol), int(record.sol), v.target_id,
                                   float(doc.uncertainty.placement_p95_m),
                                   float(v.final_error_norm_m)))
    return out


def write_outputs(result: TrendResult, arrays: CorrectionArrays,
                  verifications: Sequence[VerificationRecord], out_dir: str | Path,
                  stated: Sequence[StatedPlacement] = ()) -> dict[str, Path]:
    """``trend.png``, ``field.png``, ``uncertainty.png`` and ``trend.csv`` into ``out_dir``
    (atomic writes)."""
    out_dir = Path(out_dir)
    csv_path = out_dir / "trend.csv"
    atomic_write_text(csv_path, trend_csv(result))
    vehicles = [v.vehicle for v in result.vehicles]
    return {"trend_png": plot_trend(result, arrays, verifications, out_dir / "trend.png"),
            "field_png": plot_field(arrays, vehicles, out_dir / "field.png"),
            "uncertainty_png": plot_uncertainty(stated, out_dir / "uncertainty.png"),
            "trend_csv": csv_path}
