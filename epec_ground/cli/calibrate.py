"""``epec-calibrate``: in-situ calibration of the arm and the stereo cameras (SPEC §8).

    epec-calibrate --history PATH --vehicle V [--from-sol N] [--to-sol M] --out DIR
                   [--config FILE] [--arm FILE] [--json]

Fits the arm's and the cameras' geometry to every accepted ring detection of the history,
validates it sol by sol (leave-one-sol-out), writes ``DIR/<V>_calibration_sol<NNNN>.yaml``
(``epec-calibration/1``) and ``DIR/calibration.html``, and records it in the history.

Exit status: 0 usable; 1 written but not usable (the reasons are printed); 2 bad usage, a
missing or unreadable history, or no usable observation at all (with ``--json``, also
``{"error": ...}`` on stdout). The history is ``--history``, else ``EPEC_HISTORY``.
"""

from __future__ import annotations

from pathlib import Path

import click

from epec_ground.cli._common import (
    check_sol_range,
    command,
    exit_status_help,
    history_name,
    history_option,
    make_console,
    run_guarded,
    to_json,
    vehicle_name,
)

NAME = "epec-calibrate"

EXIT_STATUSES = exit_status_help(
    "0  the calibration is usable (written and recorded in the history)",
    "1  written and recorded, but not usable (the reasons are printed)",
    "2  bad usage, a missing or unreadable history, or no usable observation at all")


@command(NAME, EXIT_STATUSES)
@history_option("Mission history (never created here): an SQLite file or a PostgreSQL "
                "URI.")
@click.option("--vehicle", callback=vehicle_name, required=True, help="MER1 or MER2.")
@click.option("--from-sol", "from_sol", type=click.IntRange(min=0), help="First sol used.")
@click.option("--to-sol", "to_sol", type=click.IntRange(min=0), help="Last sol used.")
@click.option("--out", "out_dir", type=click.Path(path_type=Path), required=True,
              help="Folder for the calibration file and calibration.html.")
@click.option("--config", "config_path", type=click.Path(path_type=Path),
              help="Configuration YAML (calibration section: priors, gauge, thresholds).")
@click.option("--arm", "arm_path", type=click.Path(path_type=Path),
              help="Arm model YAML (epec-arm/1) instead of the vehicle's flight calibration.")
@click.option("--json", "as_json", is_flag=True, help="Print the SPEC §8 summary as JSON.")
def main(history_path, vehicle, from_sol, to_sol, out_dir, config_path, arm_path, as_json):
    """Fit the arm and stereo cameras to the history's ring detections."""
    run_guarded(NAME, lambda: _run(history_path, vehicle, from_sol, to_sol, out_dir,
                                   config_path, arm_path, as_json),
                json_error=(lambda message: {"error": message}) if as_json else None)


def _run(history_path, vehicle, from_sol, to_sol, out_dir, config_path, arm_path,
         as_json) -> int:
    from epec_ground.arm import MER_VEHICLES, load_arm
    from epec_ground.base.errors import InputError
    from epec_ground.base.fileio import path_text, sha256_file
    from epec_ground.calibration.observations import calibration_data, data_sha256
    from epec_ground.calibration.run import calibrate
    from epec_ground.config import load_config
    from epec_ground.history import CalibrationRecord, History

    check_sol_range(from_sol, to_sol)
    config = load_config(config_path)
    if arm_path is None and vehicle not in MER_VEHICLES:
        raise InputError(f"--vehicle {vehicle}: no flight arm for it; give --arm FILE")
    arm = load_arm(str(arm_path) if arm_path is not None else vehicle)
    if arm.vehicle != vehicle:
        raise InputError(f"--arm is for {arm.vehicle}, not {vehicle}", path=arm_path)
    with History.open(history_path, create=False) as history:
        found = calibration_data(history, vehicle, from_sol, to_sol)
        with _working(f"{NAME}: fitting and validating sol by sol"):
            outcome = calibrate(found.data, arm, found.left_model, found.right_model, config,
                                out_dir, inputs=[{"path": _history_input(history_path),
                                                  "sha256": data_sha256(found.data)}])
        doc = outcome.document
        res = doc["residuals"]
        history.record_calibration(CalibrationRecord(
            calibration_id=doc["id"], vehicle=vehicle, first_sol=doc["sols"][0],
            last_sol=doc["sols"][-1], observations=doc["observations"],
            usable=int(outcome.usable), path=path_text(outcome.path.resolve()),
            sha256=sha256_file(outcome.path), fit_rms_px=res["fit_rms_px"],
            heldout_rms_px=res["heldout_rms_px"], heldout_error_m=res["heldout_error_m"],
            condition_number=doc["identifiability"]["condition_number"]))
    if as_json:
        click.echo(to_json(outcome.summary()))   # SPEC §8's keys exactly: the reasons on stderr
        for note in found.notes:
            click.echo(f"{NAME}: note: {note}", err=True)
        for reason in outcome.reasons:
            click.echo(f"{NAME}: not usable: {reason}", err=True)
    else:
        _render(make_console(), outcome, found.notes)
    return 0 if outcome.usable else 1


def _history_input(history_path) -> str:
    """The history as the calibration's provenance records it: a file's absolute path
    (``h.sqlite``, ``./h.sqlite`` and ``$PWD/h.sqlite`` are one history: one file's
    bytes), a PostgreSQL URI without its password."""
    from epec_ground.base.fileio import path_text
    from epec_ground.history.location import is_postgres

    if is_postgres(history_path):
        return history_name(history_path)
    return path_text(Path(history_path).resolve())


def _working(what: str):
    """A rich spinner with the elapsed time on stderr while a long fit runs, only when
    stderr is a terminal (a pipe or a log gets nothing: the result says it all)."""
    import contextlib
    import sys

    if not sys.stderr.isatty():
        return contextlib.nullcontext()
    from rich.console import Console
    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    progress = Progress(SpinnerColumn(), TextColumn(what), TimeElapsedColumn(),
                        console=Console(stderr=True, highlight=False), transient=True)
    progress.add_task(what, total=None)
    return progress


def _render(console, outcome, notes) -> None:
    from rich.table import Table
    from rich.text import Text

    doc = outcome.document
    res, ident = doc["residuals"], doc["identifiability"]

    def num(value, scale=1.0, digits=3):
        return "—" if value is None else f"{value * scale:.{digits}f}"

    console.print(Text(f"epec-calibrate — {doc['vehicle']}: {doc['observations']} "
                       f"observations over {len(doc['sols'])} sols "
                       f"({doc['sols'][0]}–{doc['sols'][-1]})", style="bold"))
    for note in notes:
        console.print(Text(f"note: {note}", style="yellow"))
    from epec_ground.report.calibration import camera_words

    fitted_on = camera_words(doc["nominal"])
    if fitted_on:
        console.print(f"fitted on {fitted_on} (commands through it need the same camera and "
                      "units)")
    table = Table(title="Residuals", title_justify="left", show_edge=False)
    for column in ("", "nominal", "calibrated fit", "nominal held out", "calibrated held out"):
        table.add_column(column, justify="left" if not column else "right")
    table.add_row("ring centre RMS (px)", num(res["nominal_rms_px"]), num(res["fit_rms_px"]),
                  num(res["heldout_nominal_rms_px"]), num(res["heldout_rms_px"]))
    table.add_row("|kinematic − vision| (mm)", num(res["nominal_error_m"], 1e3, 2),
                  num(res["fit_error_m"], 1e3, 2), num(res["heldout_nominal_error_m"], 1e3, 2),
                  num(res["heldout_error_m"], 1e3, 2))
    console.print(table)
    console.print(f"condition number {num(ident['condition_number'], 1, 1)}; "
                  f"{ident['excited_directions']} of {ident['free_parameters']} parameter "
                  f"directions determined; {len(ident['undetermined'])} parameters not "
                  f"determined (held at prior; a direction may mix several): "
                  f"{', '.join(ident['undetermined']) or 'none'}")
    if outcome.usable:
        console.print(Text("USABLE", style="bold green"))
    else:
        console.print(Text("NOT USABLE", style="bold red"))
        for reason in outcome.reasons:
            console.print(f"  {reason}")
    console.print(f"calibration: {outcome.path}")
    console.print(f"report: {outcome.report_path}")
