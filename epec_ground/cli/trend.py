"""``epec-trend``: the correction vectors over the mission (SPEC §6, paper §5.2).

    epec-trend [--history PATH] [--vehicle V] [--from-sol N] [--to-sol M] [--out DIR]
               [--config FILE] [--json]

Writes ``trend.png`` (Figure 16 style), ``field.png`` (Figure 11 style) and ``trend.csv``
into ``--out`` and prints a table per vehicle (sols, records, mean and 95th percentile
|correction|, verification errors, drift flags) and the drift flags themselves; ``--json``
prints the same figures for scripts.

Exit status: 0 done (drift flags are information, not failures); 2 bad usage or a history
that cannot be read. Errors are one line on stderr, never a traceback.
"""

from __future__ import annotations

import math
from pathlib import Path

import click

from epec_ground.cli._common import (
    check_sol_range,
    command,
    exit_status_help,
    history_name,
    history_option,
    make_console,
    note_unknown_vehicle,
    run_guarded,
    to_json,
    vehicle_name,
)

NAME = "epec-trend"


def _mm(value_m: float | None, digits: int = 2) -> str:
    if value_m is None or not math.isfinite(value_m):
        return "—"
    return f"{value_m * 1e3:.{digits}f}"


def render(console, result, outputs, filters: str) -> None:
    """The tables as people read them, each row on one line of an 80-column terminal
    (two-line headers, lengths in mm)."""
    from rich.table import Table
    from rich.text import Text

    console.print(Text(f"epec-trend — {result.records} accepted corrections{filters}",
                       style="bold"))
    table = Table(title="Correction vectors per vehicle (mm)", title_justify="left",
                  show_edge=False)
    for column in ("vehicle", "sols", "records", "mean\n|c|", "p95\n|c|", "veri-\nfied",
                   "final\nmean", "final\np95", "drift\nflags"):
        table.add_column(column, justify="left" if column == "vehicle" else "right",
                         no_wrap=True)
    for v in result.vehicles:
        flags = Text(str(v.drift_flags), style="bold red" if v.drift_flags else "green")
        table.add_row(v.vehicle, f"{v.first_sol}–{v.last_sol} ({v.sols})", str(v.records),
                      _mm(v.mean_norm_m), _mm(v.p95_norm_m), str(v.verifications),
                      _mm(v.mean_final_error_m), _mm(v.p95_final_error_m), flags)
    console.print(table)
    console.print("|c|: correction magnitude; final: verified final placement error")
    if result.drift:
        drift = Table(title=f"Drift flags ({result.method}: a sustained change of the "
                            "correction in a workspace region)", title_justify="left",
                      show_edge=False)
        for column in ("vehicle", "region centre\nx y z (m)", "axis", "since\nsol",
                       "alarm\nsol", "shift\n(mm)", "noise\n(mm)", "CUSUM\n/ limit",
                       "records"):
            drift.add_column(column, justify="left" if column in ("vehicle", "axis")
                             else "right", no_wrap=True)
        for d in result.drift:
            centre = " ".join(f"{c:.2f}" for c in d.region_center_m)
            drift.add_row(d.vehicle, centre, f"{d.direction}{d.component}",
                          str(d.change_sol), str(d.alarm_sol), f"{d.shift_m * 1e3:+.2f}",
                          _mm(d.noise_m), f"{d.statistic:.1f} / {d.threshold:g}",
                          str(d.records))
        console.print(drift)
    else:
        console.print(Text("no drift flags", style="green"))
    for name, path in outputs.items():
        console.print(f"{name.replace('_', '.')}: {path}")


EXIT_STATUSES = exit_status_help(
    "0  done (drift flags are information, not failures)",
    "2  bad usage, or a history that cannot be read")


@command(NAME, EXIT_STATUSES)
@history_option()
@click.option("--vehicle", callback=vehicle_name, help="Only this vehicle (e.g. MER1).")
@click.option("--from-sol", "from_sol", type=click.IntRange(min=0), help="First sol.")
@click.option("--to-sol", "to_sol", type=click.IntRange(min=0), help="Last sol.")
@click.option("--out", "out_dir", type=click.Path(path_type=Path),
              default=Path("epec-trend"), show_default=True,
              help="Folder for trend.png, field.png and trend.csv.")
@click.option("--config", "config_path", type=click.Path(path_type=Path),
              help="Configuration YAML (trend section: drift method and thresholds).")
@click.option("--calibration", "calibration_path", type=click.Path(path_type=Path),
              help="An epec-calibration/1 file: also plot its prediction residual per sol "
                   "(calibration.png) and flag the sols that drift away from it.")
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON.")
def main(history_path, vehicle, from_sol, to_sol, out_dir, config_path, calibration_path,
         as_json):
    """The correction vectors over the mission: trend, vector field, drift flags."""
    run_guarded(NAME, lambda: _run(history_path, vehicle, from_sol, to_sol, out_dir,
                                   config_path, as_json, calibration_path),
                json_error=(lambda message: {"error": message}) if as_json else None)


def _run(history_path, vehicle, from_sol, to_sol, out_dir, config_path, as_json,
         calibration_path=None) -> int:
    from epec_ground.config import load_config
    from epec_ground.history import History
    from epec_ground.trend import compute_trend, stated_placements, write_outputs

    check_sol_range(from_sol, to_sol)
    config = load_config(config_path)
    with History.open(history_path, create=False, read_only=True) as history:
        arrays = history.correction_arrays(vehicle, from_sol, to_sol)
        verifications = history.verifications(vehicle, from_sol, to_sol)
        # Every sol the trend draws must pass the hash chain (issue 13).
        history.require_intact({(str(v), int(s)) for v, s in zip(arrays.vehicle, arrays.sol,
                                                                  strict=True)}
                               | {(v.vehicle, int(v.sol)) for v in verifications})
        stated = stated_placements(verifications, history)
        note_unknown_vehicle(NAME, history, vehicle, history_path)
        # the calibration's residuals before any output: a bad file writes nothing (SPEC §4)
        residuals, calibration = (None, None) if calibration_path is None else \
            _calibration_residuals(history, history_path, calibration_path, vehicle)
    result = compute_trend(arrays, verifications, config.trend)
    outputs = write_outputs(result, arrays, verifications, out_dir, stated)
    if calibration is not None:
        from epec_ground.report.plots import plot_calibration_residuals

        outputs["calibration_png"] = plot_calibration_residuals(
            residuals, calibration, Path(out_dir) / "calibration.png")
    filters = "".join([f" of {vehicle}" if vehicle else "",
                       f" from sol {from_sol}" if from_sol is not None else "",
                       f" to sol {to_sol}" if to_sol is not None else "",
                       f" in {history_name(history_path)}"])
    if as_json:
        out = result.to_dict()
        out["history"] = history_name(history_path)
        out["filters"] = {"vehicle": vehicle, "from_sol": from_sol, "to_sol": to_sol}
        out["config"] = config.trend.model_dump(mode="json")
        out["outputs"] = {k: str(v) for k, v in outputs.items()}
        out["placement_uncertainty"] = [s.to_dict() for s in stated]
        if residuals is not None:
            out["calibration_residuals"] = [dict(r.__dict__) for r in residuals]
        click.echo(to_json(out))
    else:
        render(make_console(), result, outputs, filters)
        for r in residuals or ():
            if r.recalibrate:
                make_console().print(f"recalibration due: sol {r.sol} residual "
                                     f"{r.rms_px:.3f} px against the calibration")
    return 0


def _calibration_residuals(history, history_path, calibration_path, vehicle=None):
    """``(rows, doc)``: the calibration file read and verified (of ``vehicle`` when one is
    given), and its prediction residual per sol of the open ``history``
    (``calibration.drift.calibration_residuals``); a note on stderr when it is one that
    ``epec-correct`` would not use (not usable, not recorded in this history)."""
    from epec_ground.arm import load_arm
    from epec_ground.calibration.drift import calibration_residuals
    from epec_ground.calibration.file_format import read_calibration

    doc = read_calibration(calibration_path, vehicle)
    rows = calibration_residuals(history, doc, load_arm(doc.vehicle))
    recorded = {r.sha256 for r in history.calibrations(doc.vehicle) if r.calibration_id == doc.id}
    for unused in (["not usable"] if not doc.usable else []) + (
            [f"not recorded in {history_name(history_path)}"]
            if doc.sha256 not in recorded else []):
        click.echo(f"{NAME}: note: calibration {doc.id} is {unused}: epec-correct would not "
                   "use it", err=True)
    return rows, doc
