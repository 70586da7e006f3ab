"""``epec-correct DOWNLINK_DIR...``: a sol's downlink in, reviewed-ready uplink commands out.

Results go to stdout (one line per sol, printed and flushed as each sol finishes, also
through a pipe; or the summary with ``--json`` at the end); progress (a rich bar, only
when stderr is a terminal; ``NO_COLOR`` respected) and every problem (one line: the file
and the reason) go to stderr, each sol's before its result line. Exit status (SPEC §4):
0 every observation accepted and every target has an uplink file; 1 something rejected or
left without a command (the rest is written), a final error above the re-correction
threshold with nothing re-commanded, or, of several downlink directories, one that could
not be read; 2 bad usage or input that cannot be read at all.

The mission history (``--history``, or ``EPEC_HISTORY``) must exist unless
``--new-history`` starts a mission; it is opened only when the first sol is recorded, so a
run that exits 2 never creates or changes it. Each sol needs its ``targets.yaml`` (or
``--targets``) unless ``--monitor`` says it is measured only.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import click

from epec_ground.base.errors import shown_text
from epec_ground.cli._common import (
    HISTORY_ENV,
    command,
    exit_status_help,
    history_option,
    operator_name,
    run_guarded,
    to_json,
    vehicle_name,
)


def _err(line: str) -> None:
    click.echo(shown_text(line), err=True)


def _result_line(result) -> str:
    """One line per sol; a verification sol leads with the final errors it measured (paper
    Table IV), then says what was (re-)commanded."""
    pairs = len(result.observations)
    accepted = sum(1 for o in result.observations if o.accepted)
    verification_only = sum(1 for o in result.observations if result.verification_only(o))
    with_uplink = sum(1 for t in result.targets if t.uplink_path)
    recorrections = sum(1 for t in result.targets if t.recorrection and t.uplink_path)
    verified_ok = sum(1 for t in result.targets if t.verified)
    if not result.targets:
        targets = "monitoring (no targets)"
    elif result.verifications:
        targets = (f"{verified_ok} within the re-correction threshold, {recorrections} "
                   f"re-correction uplink{'' if recorrections == 1 else 's'}")
        fresh = with_uplink - recorrections
        if fresh:
            targets += f", {fresh} other uplink{'' if fresh == 1 else 's'}"
    else:
        targets = f"{with_uplink}/{len(result.targets)} targets with an uplink"
    head = f"{result.vehicle} sol {result.sol}: "
    if result.verifications:
        threshold_m = result.recorrect_threshold_m
        errors_mm = ", ".join(
            f"{v.target_id} {v.final_error_norm_m * 1000:.2f} mm"
            + (f" (above the {threshold_m * 1e3:g} mm re-correction threshold)"
               if threshold_m is not None and v.final_error_norm_m > threshold_m else "")
            for v in result.verifications)
        head += f"final error {errors_mm}; "
    n_problems = len(result.problems)
    problems = (f", {n_problems} product problem{'' if n_problems == 1 else 's'}"
                if n_problems else "")
    only = f", {verification_only} for verification only" if verification_only else ""
    return (f"{head}{pairs} pair{'' if pairs == 1 else 's'}, {accepted} accepted{only}"
            f"{problems}; "
            f"{targets} -> {result.out_dir} (exit {result.exit_code})")


EXIT_STATUSES = exit_status_help(
    "0  every observation accepted and every target has an uplink file (or was verified",
    "   within verification.recorrect_threshold_m)",
    "1  something rejected or left without a command (the rest is written); a final error",
    "   above verification.recorrect_threshold_m with nothing re-commanded (--monitor); of",
    "   several downlink directories, one that cannot be read",
    "2  bad usage, or input that cannot be read at all (nothing written, history unchanged)")


@command("epec-correct", EXIT_STATUSES, json_error_list=True)
@click.argument("downlink_dirs", metavar="DOWNLINK_DIR...", nargs=-1, required=True,
                type=click.Path(path_type=Path))
@click.option("--targets", "targets_path", type=click.Path(path_type=Path),
              help="Designated targets (default: DOWNLINK_DIR/targets.yaml, which must "
                   "exist unless --monitor).")
@click.option("--monitor", is_flag=True,
              help="Measure only (monitoring, paper §5.2): record observations and "
                   "verifications, read no targets, write no uplink.")
@click.option("--config", "config_path", type=click.Path(path_type=Path),
              help="Configuration YAML (epec-config/1); defaults otherwise.")
@click.option("--out", "out_dir", type=click.Path(path_type=Path),
              help="Output folder (default ./epec-out/<vehicle>/sol<NNNN>/; with several "
                   "downlink directories, OUT/<vehicle>/sol<NNNN>/).")
@history_option("Mission history, updated once per sol: an SQLite file or a PostgreSQL "
                "URI (postgresql://[user@][host][:port]/dbname, ?host=/socket/dir); it "
                "must exist unless --new-history.")
@click.option("--new-history", "new_history", is_flag=True,
              help="Create the history when it does not exist (the first sol of a mission; "
                   "harmless when it exists).")
@click.option("--operator", callback=operator_name, metavar="NAME",
              help="Who prepares the commands, recorded as prepared_by in each uplink "
                   "(default: the login name).")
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
def main(downlink_dirs, targets_path, monitor, config_path, out_dir, history_path, new_history,
         operator, vehicle, arm_path, calibration_path, as_json, workers):
    """Detect the arm's fiducial in each stereo pair of a sol, compute the correction vectors,
    check them, and write the uplink command files, summary.json, report.html and the
    mission history (EPEC, paper §3, Figure 2)."""
    run_guarded("epec-correct", lambda: _run(downlink_dirs, targets_path, monitor, config_path,
                                             out_dir, history_path, new_history, operator,
                                             vehicle, arm_path, as_json, workers,
                                             calibration_path),
                json_error=(lambda message: [{"error": message}]) if as_json else None,
                stopped_early="the sols written so far are recorded, any later one was not "
                              "processed (rerun them)")


def _run(downlink_dirs, targets_path, monitor, config_path, out_dir, history_path, new_history,
         operator, vehicle, arm_path, as_json, workers, calibration_path=None) -> int:
    """Every check of the usage before any work, then the sols, then the exit status."""
    from epec_ground.base.errors import InputError
    from epec_ground.calibration.selection import calibration_file
    from epec_ground.pipeline import targets_file

    config = _judged_config(config_path, history_path, calibration_path)
    calibration = calibration_file(config, vehicle)  # unreadable, edited, another's: exit 2
    if targets_path is not None and len(downlink_dirs) > 1:
        raise InputError("--targets names the targets of one sol; give one DOWNLINK_DIR")
    for downlink in downlink_dirs:          # bad usage: stop before any work
        if Path(downlink).is_dir():
            targets_file(downlink, targets_path, monitor)
    history_existed = _history_exists(history_path, new_history)
    if calibration is not None:   # the file the history recorded (SPEC §8): before any work
        _check_recorded_calibration(calibration, history_path, history_existed)
    arm_source = _arm_source(vehicle, arm_path)
    jobs = _jobs(downlink_dirs, out_dir, targets_path, vehicle, monitor)
    history = HistoryOnFirstUse(history_path)
    results = _process(jobs, arm_source, config, history, workers, operator, as_json)
    return _exit_status(results, history, history_existed, as_json)


def _judged_config(config_path, history_path, calibration_path):
    """The configuration judged under the mission's limits (SPEC §5: a loosened one is put
    back, and said so), with ``--calibration`` as its ``calibration.path``."""
    from epec_ground.mission import given_config, judge, read_mission

    judged = judge(given_config(config_path), read_mission(history_path))
    for note in judged.notes:
        _err(f"epec-correct: {note}")
    config = judged.config
    if calibration_path is not None:
        config = config.model_copy(update={"calibration": config.calibration.model_copy(
            update={"path": str(Path(calibration_path).resolve())})})
    return config


def _check_recorded_calibration(calibration, history_path, history_existed: bool) -> None:
    """``InputError`` unless the history records this calibration file (SPEC §8)."""
    from epec_ground.base.errors import HistoryError, InputError, display_path
    from epec_ground.calibration.selection import recorded_calibration
    from epec_ground.history import History

    if not history_existed:
        raise InputError(f"calibration {calibration.id} is not recorded in the history "
                         f"(it does not exist yet: {display_path(history_path)})",
                         path=calibration.path)
    try:
        recorded = History.open(history_path, create=False, read_only=True)
    except HistoryError:
        recorded = None   # one to migrate first: each sol checks it (gather_context)
    if recorded is not None:
        with recorded:
            recorded_calibration(calibration, recorded)


def _arm_source(vehicle, arm_path):
    """``--arm`` or the vehicle's flight arm (None: each sol's vehicle), loaded once: a bad
    arm file is bad usage, before any work."""
    from epec_ground.arm import MER_VEHICLES
    from epec_ground.base.errors import InputError

    if vehicle is not None and vehicle not in MER_VEHICLES and arm_path is None:
        raise InputError(f"--vehicle {vehicle}: no flight arm for it; give --arm FILE")
    arm_source = str(arm_path) if arm_path is not None else vehicle
    if arm_source is not None:
        from epec_ground.arm import load_arm

        load_arm(arm_source)  # a bad arm file is bad usage: stop before any work
    return arm_source


def _jobs(downlink_dirs, out_dir, targets_path, vehicle, monitor) -> list:
    """One ``SolJob`` per downlink directory (``--out`` is the sol's folder for one, the
    base of ``<vehicle>/sol<NNNN>/`` for several)."""
    from epec_ground.pipeline import SolJob

    single = len(downlink_dirs) == 1
    return [SolJob(downlink_dir=str(d),
                   out_dir=str(out_dir) if (single and out_dir is not None) else None,
                   targets_path=None if targets_path is None else str(targets_path),
                   vehicle=vehicle, monitor=monitor,
                   out_base=str(out_dir) if (out_dir is not None and not single) else "epec-out")
            for d in downlink_dirs]


def _process(jobs, arm_source, config, history, workers, operator, as_json) -> list:
    """``pipeline.process_sols`` under a progress bar on stderr (a terminal only): each
    sol's messages as it finishes, and its result line on stdout unless ``--json``."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from epec_ground.base.errors import display_path
    from epec_ground.pipeline import SolFailure, process_sols

    console = Console(stderr=True)
    progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                        MofNCompleteColumn(), console=console, transient=True,
                        disable=not sys.stderr.isatty(),
                        # stdout piped (``| tee``): result lines go there, not above the bar
                        redirect_stdout=sys.stdout.isatty())
    with history, progress:
        measuring = progress.add_task("measuring sols", total=len(jobs))
        finishing = progress.add_task("writing sols", total=len(jobs))

        def measured(job, item):
            progress.advance(measuring)

        def emit(line: str) -> None:
            line = shown_text(line)      # names escaped: one problem, one line
            if progress.disable:
                _err(line)
            else:  # above the live bar
                progress.console.print(line, markup=False, highlight=False, soft_wrap=True)

        def finished(item):
            if progress.tasks[finishing].completed < len(jobs):   # a sol finished again
                progress.advance(finishing)
            if isinstance(item, SolFailure):
                for problem in item.problems:
                    emit(str(problem))
                where = display_path(item.downlink_dir)
                # in a batch, the line names its sol's folder (the reason may name a file
                # all the sols share: the calibration, the configuration)
                emit(f"epec-correct: {item.message}" + (
                    f" (downlink {where})" if len(jobs) > 1 and where not in item.message
                    else ""))
                return
            for line in item.messages():
                emit(line)
            if not as_json:     # the sol's line as it finishes, also through a pipe
                sys.stderr.flush()
                click.echo(shown_text(_result_line(item)))
                sys.stdout.flush()

        return process_sols(jobs, arm_source, config, history, workers=workers,
                            on_measured=measured, on_finished=finished, prepared_by=operator)


def _exit_status(results, history, history_existed: bool, as_json: bool) -> int:
    """The JSON list (``--json``), a history created for nothing removed again, and the
    exit status (SPEC §4): 2 when nothing was recorded, else the worst sol's."""
    from epec_ground.pipeline import SolFailure

    done = [r for r in results if not isinstance(r, SolFailure)]
    recorded = bool(done) or any(r.recorded for r in results if isinstance(r, SolFailure))
    if not recorded and not history_existed:
        history.remove_if_created()
    if as_json:   # one shape: a list with one item per downlink directory
        click.echo(to_json([r.summary if not isinstance(r, SolFailure)
                            else {"downlink_dir": r.downlink_dir, "error": r.message}
                            for r in results]))
    if not recorded:
        return 2
    # of several sols, one that could not be read is "left without a command" (exit 1):
    # exit 2 would say that the run changed nothing, and the others are in the history
    return max(min(r.exit_code, 1) if isinstance(r, SolFailure) else r.exit_code
               for r in results)


def _history_exists(history_path, new_history: bool) -> bool:
    """Whether the history exists; bad usage (``HistoryError``, exit 2, nothing written) when
    it does not and ``--new-history`` was not given, or it cannot be created. A PostgreSQL
    database must exist and be reachable; its schema is what ``--new-history`` creates."""
    from epec_ground.base.errors import HistoryError
    from epec_ground.history import History
    from epec_ground.history.location import is_postgres

    if is_postgres(history_path):
        existed = History.exists(history_path)
    else:
        from epec_ground.history.store import EMPTY_FILE_REASON, is_empty_file

        existed = os.path.lexists(history_path)
        if Path(history_path).is_dir():
            raise HistoryError("is a directory, not a history database", path=history_path)
        if existed and is_empty_file(history_path):
            if not new_history:
                raise HistoryError(EMPTY_FILE_REASON, path=history_path)
            existed = False             # --new-history: the new mission's file
    if not existed and not new_history:
        what = ("no EPEC history in this PostgreSQL database" if is_postgres(history_path)
                else "no such history database")
        raise HistoryError(f"{what} (the first sol of a mission needs "
                           f"--new-history; {HISTORY_ENV} or --history names the mission's "
                           "history)", path=history_path)
    if not existed and not is_postgres(history_path) \
            and not Path(history_path).parent.is_dir():
        raise HistoryError(f"cannot create it: {Path(history_path).parent} is not a folder",
                           path=history_path)
    if existed and not is_postgres(history_path):
        _refuse_unwritable_history(Path(history_path))
    if existed:
        _refuse_unsigned_writes(history_path)
    return existed


def _refuse_unsigned_writes(history_path) -> None:
    """A signed chain and no key: exit 2 before any pair is measured
    (``History.refuse_unsigned_writes``; ``chain.append`` refuses it in any case). A history
    of an older schema is migrated by the run, so it is checked when written."""
    from epec_ground.base.errors import HistoryError
    from epec_ground.history import History

    try:
        history = History.open(history_path, create=False, read_only=True)
    except HistoryError as exc:
        if "older than this software" in str(exc):
            return
        raise
    with history:
        history.refuse_unsigned_writes()


def _refuse_unwritable_history(path: Path) -> None:
    """``HistoryError`` (exit 2, before any pair is measured or any picture written) when
    every sol of this run could only fail to be recorded: the SQLite file, or the folder
    its write-ahead log needs (``-wal``, ``-shm``, unless both exist and are writable), is
    read-only (permissions, or a read-only mount)."""
    from epec_ground.base.errors import HistoryError

    real = path.resolve()                   # SQLite keeps its logs beside a link's target
    logs = [Path(f"{real}{suffix}") for suffix in ("-wal", "-shm")]
    where = None
    if not os.access(real, os.W_OK):
        where = "the file"
    elif any(log.exists() and not os.access(log, os.W_OK) for log in logs):
        where = "its write-ahead log (-wal, -shm)"
    elif not os.access(real.parent, os.W_OK | os.X_OK) and not all(
            log.exists() for log in logs):
        where = f"its folder {real.parent}"
    if where is not None:
        raise HistoryError(f"cannot write the history: {where} is read-only (every sol is "
                           "recorded in it)", path=path)


class HistoryOnFirstUse:
    """The mission history, opened (and created or migrated) at the first call on it, that
    is when the first sol is finished: a run that stops before (exit 2) leaves no trace."""

    def __init__(self, path: Path | str):
        from epec_ground.history.location import history_location

        self.path = history_location(path)
        self._history = None

    def __getattr__(self, name: str):
        if self._history is None:
            from epec_ground.history import History

            self._history = History.open(self.path, create=True)
        return getattr(self._history, name)

    def remove_if_created(self) -> None:
        """Remove the history this run created when nothing was recorded in it (for
        PostgreSQL: the schema it created, leaving the database empty as it was)."""
        from epec_ground.history.location import is_postgres

        if is_postgres(self.path):
            if self._history is not None:
                self._history.drop_schema_if_unused()
            self.close()
            return
        self.close()
        for suffix in ("", "-wal", "-shm", "-journal"):
            try:
                Path(f"{self.path}{suffix}").unlink(missing_ok=True)
            except OSError:
                pass

    def close(self) -> None:
        if self._history is not None:
            self._history.close()
            self._history = None

    def __enter__(self) -> HistoryOnFirstUse:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
