"""Figure 9 of the paper (EPEC locality) as a PNG and a CSV (matplotlib, Agg backend)."""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from epec_ground.base.fileio import atomic_write_bytes, atomic_write_text
from epec_ground.report.mpl import agg_pyplot
from epec_ground.sim.experiments import LocalityCurve, Workspace

_GROUPS = (("arm", "(a) arm errors only: linear fit"),
           ("camera", "(b) camera errors only: quadratic fit"),
           ("combined", "(c) arm and camera errors: quadratic fit"))
_MARKERS = ("o", "s", "^")
_COLOURS = ("tab:blue", "tab:orange", "tab:red")


def _fit_text(curve: LocalityCurve) -> str:
    """The fitted trend in mm of error against d in metres, e.g. ``1.2 + 10.1 d``."""
    terms = []
    for power, coefficient in zip(range(curve.fit_degree, -1, -1), curve.fit_coefficients):
        value = coefficient * 1e3
        terms.append(f"{value:.3g}" + ("" if power == 0 else " d" if power == 1 else " d²"))
    return "e = " + " + ".join(reversed(terms)).replace("+ -", "- ") + " mm"


def locality_csv(workspace: Workspace, curves: Sequence[LocalityCurve]) -> str:
    """One row per set, correction point and target: distance, mean final error, fit."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["set", "correction_point", "correction_x_m", "correction_y_m",
                     "correction_z_m", "target_index", "target_x_m", "target_y_m",
                     "target_z_m", "distance_m", "mean_final_error_m", "fitted_error_m",
                     "fit_degree", "in_fit", "uncorrected_mean_m"])
    for curve in curves:
        for l, point in enumerate(workspace.correction_points_m):
            for k, target in enumerate(workspace.targets_m):
                d = curve.distance_m[l, k]
                writer.writerow([curve.set, l + 1, *(f"{v:.4f}" for v in point), k,
                                 *(f"{v:.4f}" for v in target), f"{d:.6f}",
                                 f"{curve.mean_final_error_m[l, k]:.9f}",
                                 f"{float(curve.fitted(d)):.9f}", curve.fit_degree,
                                 int(d <= curve.fit_max_distance_m),
                                 f"{curve.uncorrected_mean_m:.9f}"])
    return buffer.getvalue()


def locality_figure(workspace: Workspace, curves: Sequence[LocalityCurve]) -> bytes:
    """Paper Figure 9: mean final error against distance from the correction point, one
    panel per group of sets, a marker per correction point, a colour per level, the fitted
    trend per set. Returns PNG bytes."""
    plt = agg_pyplot()

    fig, axes = plt.subplots(1, 3, figsize=(16, 5.2), constrained_layout=True)
    max_distance = float(max(np.nanmax(c.distance_m) for c in curves)) if curves else 0.5
    fit_range = max((c.fit_max_distance_m for c in curves), default=0.4)
    line = np.linspace(0.0, min(fit_range, max_distance), 100)
    for ax, (group, title) in zip(axes, _GROUPS):
        in_group = [c for c in curves if c.set.startswith(group)]
        for curve in in_group:
            colour = _COLOURS[(int(curve.set[-1]) - 1) % 3] if curve.set[-1].isdigit() \
                else "tab:gray"
            for l in range(len(workspace.correction_names)):
                ax.scatter(curve.distance_m[l], curve.mean_final_error_m[l] * 1e3, s=9,
                           marker=_MARKERS[l % 3], color=colour, alpha=0.45, linewidths=0)
            ax.plot(line, curve.fitted(line) * 1e3, color=colour, linewidth=2,
                    label=f"{curve.label}: {_fit_text(curve)}")
        for l, name in enumerate(workspace.correction_names):
            ax.scatter([], [], marker=_MARKERS[l % 3], color="black", label=name, s=20)
        ax.axvline(fit_range, color="gray", linestyle=":", linewidth=1,
                   label=f"fitted over d <= {fit_range:g} m (paper's range)")
        ax.plot([], [], " ", label="fits: e in mm, d in m")
        ax.set_title(title)
        ax.set_xlabel("distance from the correction vector's location (m)")
        ax.set_ylabel("mean final positioning error (mm)")
        ax.set_xlim(0.0, max_distance * 1.02)
        ax.set_ylim(bottom=0.0)
        ax.grid(True, alpha=0.3)
        if in_group:
            ax.legend(fontsize=7, loc="upper left")
    fig.suptitle("EPEC locality (paper Figure 9): a correction computed at one of three "
                 f"points, applied to {len(workspace.targets_m)} targets in the hazcam view")
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    plt.close(fig)
    return buffer.getvalue()


def write_locality(out_dir: str | Path, workspace: Workspace,
                   curves: Sequence[LocalityCurve]) -> tuple[Path, Path]:
    """Write ``locality.png`` and ``locality.csv`` into ``out_dir``; returns their paths."""
    out_dir = Path(out_dir)
    png, table = out_dir / "locality.png", out_dir / "locality.csv"
    atomic_write_bytes(png, locality_figure(workspace, curves))
    atomic_write_text(table, locality_csv(workspace, curves))
    return png, table
