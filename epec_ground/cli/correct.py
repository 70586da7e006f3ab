"""``epec-correct DOWNLINK_DIR...``: a sol's downlink in, reviewed-ready uplink commands out.

Results go to stdout (one line per sol, or the summary with ``--json``); progress (a rich
bar, only when stderr is a terminal; ``NO_COLOR`` respected) and every problem (one line:
the file and the reason) go to stderr. Exit status (SPEC §4): 0 every observation accepted
and every target has an uplink file; 1 something rejected or left without a command (the
rest is written); 2 bad usage or input that cannot be read at all.
"""

from __future__ import annotations

import sys
from pathlib import Path

import click

from epec_ground.cli._common import run_guarded, to_json, vehicle_name

DEFAULT_HISTORY = "epec-history.sqlite"


def _err(line: str) -> None:
    click.echo(line, err=True)


def _result_line(result) -> str:
    pairs = len(result.observations)
    accepted = sum(1 for o in result.observations if o.accepted)
    with_uplink = sum(1 for t in result.targets if t.uplink_path)
    targets = (f"{with_uplink}/{len(result.targets)} targets with an uplink"
               if result.targets else "monitoring (no targets)")
    verified = ""
    if result.verifications:
        errors_mm = ", ".join(f"{v.target_id} {v.final_error_norm_m * 1000:.2f} mm"
                              for v in result.verifications)
        verified = f"; verified: {errors_mm}"
    n_problems = len(result.problems)
    problems = (f", {n_problems} product problem{'' if n_problems == 1 else 's'}"
                if n_problems else "")
    return (f"{result.vehicle} sol {result.sol}: {pairs} pair{'' if pairs == 1 else 's'}, "
            f"{accepted} accepted{problems}; "
            f"{targets}{verified} -> {result.out_dir} (exit {result.exit_code})")


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("downlink_dirs", metavar="DOWNLINK_DIR...", nargs=-1, required=True,
                type=click.Path(path_type=Path))
@click.option("--targets", "targets_path", type=click.Path(path_type=Path),
              help="Designated targets (default: DOWNLINK_DIR/targets.yaml when present).")
@click.option("--config", "config_path", type=click.Path(path_type=Path),
              help="Configuration YAML (epec-config/1); defaults otherwise.")
@click.option("--out", "out_dir", type=click.Path(path_type=Path),
              help="Output folder (default ./epec-out/<vehicle>/sol<NNNN>/; with several "
                   "downlink directories, OUT/<vehicle>/sol<NNNN>/).")
@click.option("--history", "history_path", type=click.Path(path_type=Path),
              default=DEFAULT_HISTORY, show_default=True,
              help="Mission history database (SQLite), updated once per sol.")
@click.option("--vehicle", callback=vehicle_name,
              help="Use only this vehicle's products (MER1, MER2) and its flight arm.")
@click.option("--arm", "arm_path", type=click.Path(path_type=Path),
              help="Arm model YAML (epec-arm/1) instead of the vehicle's flight calibration.")
@click.option("--calibration", "calibration_path", type=click.Path(path_type=Path),
              help="An epec-calibration/1 file (epec-calibrate): calibrated arm and cameras "
                   "for prediction, triangulation and the command (else calibration.path).")
@click.option("--json", "as_json", is_flag=True, help="Print the summary JSON on stdout.")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="Processes measuring sols in parallel (mission reprocessing).")
def main(downlink_dirs, targets_path, config_path, out_dir, history_path, vehicle, arm_path,
         calibration_path, as_json, workers):
    """Detect the arm's fiducial in each stereo pair of a sol, compute the correction vectors,
    check them, and write the uplink command files, summary.json, report.html and the
    mission history (EPEC, paper §3, Figure 2)."""
    run_guarded("epec-correct", lambda: _run(downlink_dirs, targets_path, config_path,
                                             out_dir, history_path, vehicle, arm_path,
                                             as_json, workers, calibration_path))


def _run(downlink_dirs, targets_path, config_path, out_dir, history_path, vehicle, arm_path,
         as_json, workers, calibration_path=None) -> int:
    from epec_ground.calibration.command import calibration_file
    from epec_ground.config import load_config
    from epec_ground.errors import InputError
    from epec_ground.history import History
    from epec_ground.pipeline import SolFailure, SolJob, process_sols

    config = load_config(config_path)
    if calibration_path is not None:
        config = config.model_copy(update={"calibration": config.calibration.model_copy(
            update={"path": str(Path(calibration_path).resolve())})})
    calibration_file(config, vehicle)  # unreadable, edited or another vehicle's: exit 2
    if targets_path is not None and len(downlink_dirs) > 1:
        raise InputError("--targets names the targets of one sol; give one DOWNLINK_DIR")
    if vehicle is not None and vehicle not in ("MER1", "MER2") and arm_path is None:
        raise InputError(f"--vehicle {vehicle}: no flight arm for it; give --arm FILE")
    arm_source = str(arm_path) if arm_path is not None else vehicle
    if arm_source is not None:
        from epec_ground.arm import load_arm

        load_arm(arm_source)  # a bad arm file is bad usage: stop before any work
    single = len(downlink_dirs) == 1
    jobs = [SolJob(downlink_dir=str(d),
                   out_dir=str(out_dir) if (single and out_dir is not None) else None,
                   targets_path=None if targets_path is None else str(targets_path),
                   vehicle=vehicle,
                   out_base=str(out_dir) if (out_dir is not None and not single) else "epec-out")
            for d in downlink_dirs]

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    console = Console(stderr=True)
    progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                        MofNCompleteColumn(), console=console, transient=True,
                        disable=not sys.stderr.isatty())
    results = []
    with History.open(history_path) as history, progress:
        measuring = progress.add_task("measuring sols", total=len(jobs))
        finishing = progress.add_task("writing sols", total=len(jobs))

        def measured(job, item):
            progress.advance(measuring)

        def emit(line: str) -> None:
            if progress.disable:
                _err(line)
            else:  # above the live bar
                progress.console.print(line, markup=False, highlight=False, soft_wrap=True)

        def finished(item):
            progress.advance(finishing)
            if isinstance(item, SolFailure):
                for problem in item.problems:
                    emit(str(problem))
                emit(f"epec-correct: {item.message}")
                return
            for line in item.messages():
                emit(line)

        results = process_sols(jobs, arm_source, config, history, workers=workers,
                               on_measured=measured, on_finished=finished)

    done = [r for r in results if not isinstance(r, SolFailure)]
    if as_json:
        payload = done[0].summary if (single and done) else [r.summary for r in done]
        click.echo(to_json(payload))
    else:
        for r in done:
            click.echo(_result_line(r))
    return max((r.exit_code for r in results), default=2)
