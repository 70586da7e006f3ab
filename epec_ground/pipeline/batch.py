"""Several sols: the jobs, the process pool, and the two stages of one sol.

Stage 1 (:func:`~epec_ground.pipeline.measure.measure_sol`) needs no history and may run in
worker processes; stage 2 (:func:`finish_sol`: gather the sol context, decide, emit) runs in
the parent, each sol as soon as it is measured (earlier sols finished again when a sol
arrives out of (vehicle, sol) order). Every history query of a sol
looks only at earlier sols (``before_sol``), so a rerun on the same inputs sees the same
history and writes byte-identical uplink files.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from camera_models import CameraModelError
from epec_ground.base.errors import EpecError
from epec_ground.config import EpecConfig, config_to_dict, load_config
from epec_ground.history import History
from epec_ground.pipeline.decide import decide, gather_context
from epec_ground.pipeline.emit import emit
from epec_ground.pipeline.measure import (
    UnreadableSolError,
    measure_sol,
    planned_outputs,
    resolve_arm,
)
from epec_ground.pipeline.results import SolMeasurements, SolResult


def finish_sol(sm: SolMeasurements, arm_source: Any, config: EpecConfig,
               history: History | None = None, *, report: bool = True,
               prepared_by: str | None = None, newest_sol: int | None | bool = False
               ) -> SolResult:
    """Stage 2: history checks, association, commands, verification and every output.

    ``history`` is an open ``History`` (or None for no history: no vicinity test, no
    verification, no history fallback, nothing recorded); ``prepared_by`` is recorded in
    each uplink (default: the login name); ``newest_sol`` the vehicle's newest sol in the
    history before the batch (``gather_context``; False: read now)."""
    context = gather_context(history, sm, config, newest_sol=newest_sol)
    decision = decide(sm, context, resolve_arm(arm_source, sm.vehicle), config)
    return emit(sm, decision, config, history, report=report, prepared_by=prepared_by)


@dataclass(frozen=True)
class SolJob:
    """One downlink directory to process (picklable: sent to a worker process)."""

    downlink_dir: str
    out_dir: str | None = None
    targets_path: str | None = None
    vehicle: str | None = None
    out_base: str = "epec-out"
    monitor: bool = False
    #: The directory's ``measure.sol_products``, when the batch scanned it first.
    scanned: tuple | None = None


@dataclass
class SolFailure:
    """A downlink directory that could not be read at all (exit status 2), or a sol
    recorded in the history whose outputs could not all be written (``recorded``, exit
    status 1: a rerun completes them)."""

    downlink_dir: str
    message: str
    exit_code: int = 2
    problems: list = field(default_factory=list)
    recorded: bool = False


def _measure_job(job: SolJob, arm_source, config_dict: dict) -> SolMeasurements | SolFailure:
    """Worker entry point (top level, so it is importable under ``spawn``)."""
    config = EpecConfig.model_validate(config_dict)
    try:
        return measure_sol(job.downlink_dir, arm_source, config, out_dir=job.out_dir,
                           out_base=job.out_base, targets_path=job.targets_path,
                           vehicle=job.vehicle, monitor=job.monitor, scanned=job.scanned)
    except UnreadableSolError as exc:
        return SolFailure(job.downlink_dir, str(exc), problems=list(exc.problems))
    except (EpecError, CameraModelError) as exc:
        return SolFailure(job.downlink_dir, str(exc))


def _sol_order_key(item: Any, job: SolJob) -> tuple:
    """The order a serial run finishes sols in: (vehicle, sol, folder); failures last."""
    if isinstance(item, SolMeasurements):
        return (0, item.vehicle, item.sol, item.downlink_dir)
    return (1, "", 0, job.downlink_dir)


def process_sols(jobs: Sequence[SolJob], arm_source, config: EpecConfig, history=None, *,
                 workers: int = 1, report: bool = True,
                 on_measured: Callable[[SolJob, Any], None] | None = None,
                 on_finished: Callable[[Any], None] | None = None,
                 prepared_by: str | None = None) -> list:
    """Process several downlink directories (mission-history reprocessing).

    Stage 1 (``measure_sol``) runs here one job after another, or in ``workers`` processes
    (spawn-safe); stage 2 (``finish_sol``) runs here and writes the history one sol
    transaction at a time, each sol as soon as it is measured, so its result is out while
    the next is measured. Each sol's history checks must see every earlier sol: when a sol
    arrives that sorts (vehicle, sol) before sols already finished, those are finished
    again after it, in order (``finish_sol`` is idempotent: the history rows are replaced
    and the files rewritten). Every sol's last finish therefore saw exactly the sols before
    it, and the outputs are byte-identical to finishing them in sol order; in the usual
    case (folders given in sol order) nothing is finished twice. ``on_finished`` is called
    with each sol's result as soon as it is finished (again for a sol finished again: the
    last call is its result). ``arm_source`` must be picklable for ``workers > 1`` (None, a
    vehicle name or a YAML path). Returns one ``SolResult`` or ``SolFailure`` per job, in
    job order."""
    if len(jobs) > 1:   # two copies of one sol, a symlinked output level: before any work
        jobs = [dataclasses.replace(job, scanned=found)
                for job, found in zip(jobs, planned_outputs(jobs), strict=True)]
    config_dict = config_to_dict(config)
    order = _SolOrder(jobs, arm_source, config, history, report=report,
                      prepared_by=prepared_by, on_measured=on_measured,
                      on_finished=on_finished)
    if workers <= 1 or len(jobs) <= 1:
        for index, job in enumerate(jobs):
            order.arrived(index, _measure_job(job, arm_source, config_dict))
    else:
        _measure_in_workers(jobs, arm_source, config_dict, workers, order.arrived)
    return order.results


class _SolOrder:
    """Stage 2 of :func:`process_sols`: each measured sol finished as it arrives, and the
    sols already finished that sort after it finished again, in order."""

    def __init__(self, jobs: Sequence[SolJob], arm_source, config: EpecConfig, history, *,
                 report: bool, prepared_by: str | None,
                 on_measured: Callable[[SolJob, Any], None] | None,
                 on_finished: Callable[[Any], None] | None):
        self.jobs, self.arm_source, self.config, self.history = jobs, arm_source, config, history
        self.report, self.prepared_by = report, prepared_by
        self.on_measured, self.on_finished = on_measured, on_finished
        self.measured: list[Any] = [None] * len(jobs)
        self.results: list[Any] = [None] * len(jobs)
        self.finished: dict[int, tuple] = {}          # job index -> its serial-order key
        #: Each vehicle's newest sol in the history before this batch recorded any of its
        #: sols (a reprocessing run is one of older sols than that, however it is ordered).
        self.newest: dict[str, int | None] = {}

    def finish(self, index: int) -> None:
        item = self.measured[index]
        if isinstance(item, SolFailure):
            self.results[index] = item
        else:
            history = self.history
            try:
                if history is not None and item.vehicle not in self.newest:
                    self.newest[item.vehicle] = history.latest_sol(item.vehicle)
                self.results[index] = finish_sol(
                    item, self.arm_source, self.config, history, report=self.report,
                    prepared_by=self.prepared_by,
                    newest_sol=self.newest.get(item.vehicle, False))
            except (EpecError, CameraModelError) as exc:
                recorded = bool(getattr(exc, "recorded", False))   # emit.OutputsIncomplete
                self.results[index] = SolFailure(self.jobs[index].downlink_dir, str(exc),
                                                 exit_code=1 if recorded else 2,
                                                 recorded=recorded)
        if self.on_finished:
            self.on_finished(self.results[index])

    def arrived(self, index: int, item: Any) -> None:
        self.measured[index] = item
        if self.on_measured:
            self.on_measured(self.jobs[index], item)
        key = _sol_order_key(item, self.jobs[index])
        # a directory that could not be read depends on no other sol: never finished again
        later = sorted((k, i) for i, k in self.finished.items()
                       if k > key and not isinstance(self.measured[i], SolFailure))
        self.finish(index)
        self.finished[index] = key
        for _, i in later:
            self.finish(i)


def _measure_in_workers(jobs: Sequence[SolJob], arm_source, config_dict: dict, workers: int,
                        arrived: Callable[[int, Any], None]) -> None:
    """Stage 1 in ``workers`` spawned processes; ``arrived(index, item)`` for each job in
    job order, as soon as it is measured (a worker that died: a ``SolFailure``)."""
    import multiprocessing

    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=context) as pool:
        futures = [pool.submit(_measure_job, job, arm_source, config_dict) for job in jobs]
        for index, future in enumerate(futures):
            try:
                item = future.result()
            except BrokenProcessPool as exc:
                item = SolFailure(jobs[index].downlink_dir,
                                  f"{jobs[index].downlink_dir}: worker process "
                                  f"died ({exc})")
            arrived(index, item)


def process_sol(downlink_dir: str | Path, arm=None, config: EpecConfig | None = None,
                history=None, out_dir: str | Path | None = None, *,
                targets_path: str | Path | None = None, vehicle: str | None = None,
                report: bool = True, monitor: bool = False,
                prepared_by: str | None = None) -> SolResult:
    """One sol end to end, from Python (what ``epec-correct DIR`` does).

    ``arm`` is an ``Arm``, a name/path for ``load_arm``, or None (the products' vehicle);
    ``history`` an open ``History``, a path to one, or None. Raises ``InputError`` when the
    directory cannot be read at all."""
    config = config or load_config(None)
    sm = measure_sol(downlink_dir, arm, config, out_dir=out_dir, targets_path=targets_path,
                     vehicle=vehicle, monitor=monitor)
    if isinstance(history, str | os.PathLike):
        with History.open(history) as h:
            return finish_sol(sm, arm, config, h, report=report, prepared_by=prepared_by)
    return finish_sol(sm, arm, config, history, report=report, prepared_by=prepared_by)
