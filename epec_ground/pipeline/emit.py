"""Stage 2b of a sol: the outputs of the decisions (SPEC §4).

Each uplink is encoded once (its bytes and digest together); the sol's history transaction
comes first, then the uplink files (all checks passed), ``summary.json`` and
``report.html``. A history that cannot be written (locked past its timeout) stops the sol
before any new file exists: no uplink is ever on disk without its record.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterable
from pathlib import Path

import epec_ground
from epec_ground.base.errors import EpecError, OutputError, display_path, shown_text
from epec_ground.base.fileio import (
    atomic_write_bytes,
    atomic_write_text,
    folder_lock,
    name_as_text,
    path_text,
    read_manifest,
    refuse_symlinked_folders,
    remove_own_files,
    sha256_file,
    write_manifest,
)
from epec_ground.base.plain import plain
from epec_ground.calibration.selection import calibration_reference
from epec_ground.config import EpecConfig, config_json, config_sha256
from epec_ground.epec import Verification
from epec_ground.history import History, UplinkRecord
from epec_ground.pipeline.decide import SolDecision, TargetDecision
from epec_ground.pipeline.measure import OUTPUT_SUBFOLDERS
from epec_ground.pipeline.results import (
    Observation,
    SolMeasurements,
    SolResult,
    TargetOutcome,
    detection_value,
    verification_record,
)
from epec_ground.report.html import write_report
from epec_ground.uplink import (
    CommandValues,
    CorrectionValues,
    ProvenanceValues,
    build_uplink,
    encode_uplink,
    uplink_filename,
)


@dataclasses.dataclass(frozen=True, eq=False)
class _Uplink:
    """One uplink file to write: its path, its bytes and its history record."""

    path: Path
    data: bytes
    record: UplinkRecord


def input_path(downlink_dir: str, path: str) -> str:
    """A product path as recorded in provenance: ``<downlink dir name>/<file>``, the same
    wherever the downlink was copied to; a file outside the downlink folder (``--targets``
    elsewhere) by its absolute path, where ``epec-review`` finds it again."""
    p, d = Path(path), Path(downlink_dir)
    try:
        rel = p.resolve().relative_to(d.resolve())
    except ValueError:
        absolute = p.resolve().as_posix()
        return name_as_text(absolute) or absolute
    return f"{name_as_text(d.resolve().name)}/{name_as_text(rel.as_posix()) or rel.as_posix()}"


def _inputs(sm: SolMeasurements, obs: Observation | None) -> list[dict[str, str]]:
    inputs = []
    if obs is not None:
        pr = obs.pair
        inputs += [{"path": input_path(sm.downlink_dir, pr.left_path), "sha256": pr.left_sha256},
                   {"path": input_path(sm.downlink_dir, pr.right_path),
                    "sha256": pr.right_sha256}]
    if sm.targets_path is not None and sm.targets_sha256 is not None:
        inputs.append({"path": input_path(sm.downlink_dir, sm.targets_path),
                       "sha256": sm.targets_sha256})
    return inputs


def _uplink(sm: SolMeasurements, d: TargetDecision, cfg_sha: str, out: Path,
            config: EpecConfig, prepared_by: str | None = None) -> _Uplink | None:
    """The uplink file of an accepted command, encoded (bytes and digest) once."""
    command = d.command
    if command is None or not command.accepted:
        return None
    doc = build_uplink(
        vehicle=sm.vehicle, sol=sm.sol, target_id=d.target.id, tool=command.tool,
        command=CommandValues(plain(command.joints_rad), plain(command.position_m),
                              plain(command.approach), plain(command.gravity)),
        designated_position_m=plain(command.designated_position_m),
        correction=CorrectionValues(plain(command.correction_m), command.source,
                                    command.observations, d.recorrection),
        checks=[c.to_dict() for c in command.checks],
        provenance=ProvenanceValues(epec_ground.__version__, cfg_sha, _inputs(sm, d.seed)),
        prepared_by=prepared_by, calibration=calibration_reference(config, sm.vehicle),
        uncertainty=None if command.uncertainty is None else command.uncertainty.to_dict())
    path = out / "uplink" / uplink_filename(sm.vehicle, sm.sol, d.target.id)
    data, digest = encode_uplink(doc)
    return _Uplink(path, data, UplinkRecord.from_document({**doc, "digest": digest}, path))


def emit(sm: SolMeasurements, decision: SolDecision, config: EpecConfig,
         history: History | None, *, report: bool = True,
         prepared_by: str | None = None) -> SolResult:
    """Record the sol in the history, then write its uplinks, summary and report, holding
    the output folder's lock (``fileio.folder_lock``: one run at a time finishes a sol in a
    folder); never through a symbolic link."""
    out = Path(sm.out_dir)
    cfg_sha = config_sha256(config)
    uplinks = [_uplink(sm, d, cfg_sha, out, config, prepared_by) for d in decision.targets]
    result = _sol_result(sm, decision, config, uplinks, out, report)
    refuse_symlinked_folders(out, OUTPUT_SUBFOLDERS, root=sm.out_root)
    moved = None
    with folder_lock(out):
        if history is not None:
            # Uplinks are recorded 'pending' with the sol, and 'written' once their files
            # exist: a row never claims a file a full disk kept from being written.
            history.reconcile_pending(result.vehicle)
            source_dir = path_text(Path(sm.downlink_dir).resolve())
            observations = result.observations
            moved = history.record_sol(result.vehicle, result.sol,
                               [o.record(source_dir) for o in observations],
                               [u.record for u in uplinks if u is not None],
                               [verification_record(v) for v in result.verifications],
                               {k: v for o in observations
                                for k, v in o.camera_models().items()},
                               pending=True, prepared_by=prepared_by,
                               config=(cfg_sha, config_json(config)),
                               withdrawn=_withdrawn(result))
            if moved.kept or moved.revoked_again:
                uplinks, result = _not_issued(sm, decision, config, uplinks, out, report,
                                              moved)
        files = [u for u in uplinks if u is not None]
        try:
            _write_outputs(result, files, history, config, report,
                           keep=[k.uplink_path for k in moved.kept] if moved else ())
        except Exception as exc:
            if history is None:
                raise
            # SPEC §4: exit 2 never changes a history; this sol's is recorded (issue 26)
            raise OutputsIncomplete(result.vehicle, result.sol, out, exc) from exc
        if moved is not None:
            result = dataclasses.replace(result, ledger_lines=tuple(
                moved.lines() + _remove_voided_approvals(moved, out)))
    return result


def _withdrawn(result: SolResult) -> dict[str, str] | None:
    """What the run judged of the sol's targets for the ledger (``History.record_sol``):
    target -> the reason of each it issues no command for; None for a monitoring run, which
    judges no target and so withdraws no command (nor deletes a file)."""
    if result.mode == "monitoring":
        return None
    return {t.target.id: t.reasons[0] if t.reasons else "rejected"
            for t in result.targets if t.uplink_path is None}


def _sol_result(sm: SolMeasurements, decision: SolDecision, config: EpecConfig,
                uplinks: list[_Uplink | None], out: Path, report: bool,
                extra_reasons: dict[str, str] | None = None) -> SolResult:
    """The sol's result and summary for the uplinks it issues (None: a target without one;
    ``extra_reasons``: target -> the reason it is left without one, first)."""
    extra_reasons = extra_reasons or {}
    outcomes = tuple(
        TargetOutcome(d.target, d.command, None if u is None else str(u.path),
                      None if u is None else u.record.digest, d.observations,
                      ((extra_reasons[d.target.id],) if d.target.id in extra_reasons else ())
                      + d.reasons, d.verified_final_error_m, d.recorrection is not None)
        for d, u in zip(decision.targets, uplinks, strict=True))
    observations = decision.observations
    files = [u for u in uplinks if u is not None]
    result = SolResult(
        vehicle=sm.vehicle, sol=sm.sol, out_dir=out, observations=observations,
        targets=outcomes, problems=sm.problems,
        verifications=tuple(o.verification for o in observations if o.verification is not None),
        summary={}, summary_path=out / "summary.json",
        report_path=(out / "report.html") if report else None,
        uplink_paths=tuple(u.path for u in files), mode="targets" if outcomes else "monitoring",
        recorrect_threshold_m=config.verification.recorrect_threshold_m,
        notes=decision.notes, calibration_tests=decision.calibration_tests)
    return dataclasses.replace(result, summary=build_summary(result, sm))


def _not_issued(sm: SolMeasurements, decision: SolDecision, config: EpecConfig,
                uplinks: list[_Uplink | None], out: Path, report: bool,
                moved) -> tuple[list[_Uplink | None], SolResult]:
    """The uplinks and result once the history issued none for some targets: one whose
    command left the ground (``SolLedger.kept``: never a second beside one the rover may
    hold), one whose command is a revoked one made again (``SolLedger.revoked_again``).
    The run's command of such a target is not written, and the target says why (SPEC §5:
    one current command per target, and revoked means not this command)."""
    from epec_ground.history.ledger import revoked_reason

    reasons = {k.refused: (k.target_id, k.target_reason()) for k in moved.kept if k.refused}
    reasons.update({digest: (target, revoked_reason(digest))
                    for target, digest in moved.revoked_again})
    kept = [None if u is not None and u.record.digest in reasons else u for u in uplinks]
    return kept, _sol_result(sm, decision, config, kept, out, report,
                             dict(reasons.values()))


def _remove_voided_approvals(moved, out: Path) -> list[str]:
    """Remove the ``.approval.yaml`` exports of the commands this run superseded (the history
    keeps the approvals, void) that lie in this run's output folder ``out``: an export still
    approving the old digest would sit beside the new command's file. One elsewhere (another
    run's folder, named by a copy of its history: a what-if) is not this run's to delete;
    the history voids it either way. One line per file removed or left."""
    from epec_ground.base.errors import EpecError
    from epec_ground.uplink import approves

    lines = []
    here = Path(out).resolve()
    for s in moved.superseded:
        for reviewer, path in s.voided:
            what = f"{moved.vehicle} sol {moved.sol} target {s.target_id}"
            try:
                if not approves(path, s.digest):
                    continue
                if not Path(path).resolve().is_relative_to(here):
                    lines.append(f"{what}: left {path} ({reviewer}'s approval of the "
                                 f"superseded command, void in this history): outside "
                                 f"{display_path(out)}")
                    continue
                Path(path).unlink()
            except (EpecError, OSError):
                continue
            lines.append(f"{what}: removed {path} ({reviewer}'s approval of the superseded "
                         "command)")
    return lines


class OutputsIncomplete(OutputError):
    """The sol is in the history but an output could not be written after it (a full
    disk...): exit status 1, and a rerun on the same inputs completes the outputs (the
    uplinks stay 'pending' until their files exist)."""

    recorded = True

    def __init__(self, vehicle: str, sol: int, out: Path, exc: Exception):
        reason = (str(exc) if isinstance(exc, EpecError)
                  else f"{type(exc).__name__}: {exc}")
        super().__init__(f"{vehicle} sol {sol} is recorded in the history but its outputs "
                         f"in {display_path(out)} are incomplete ({reason}); rerun "
                         "epec-correct on the sol to complete them")


def _write_outputs(result: SolResult, files: list[_Uplink], history: History | None,
                   config: EpecConfig, report: bool, keep: Iterable[str] = ()) -> None:
    """The files of a sol recorded in the history: uplinks (then marked written), the stale
    ones removed but those of ``keep`` (commands that left the ground), ``summary.json``
    and ``report.html``."""
    for u in files:
        atomic_write_bytes(u.path, u.data)
    if history is not None:
        history.mark_written(result.vehicle, result.sol, [u.record.digest for u in files])
    here = result.out_dir.resolve()
    kept = [Path(p) for p in keep if Path(p).parent.resolve() == here / "uplink"
            and Path(p).is_file()]
    _remove_stale_uplinks(result.out_dir, result.vehicle, result.sol,
                          (*result.uplink_paths, *kept), delete=result.mode != "monitoring")
    atomic_write_text(result.summary_path,
                      json.dumps(result.summary, indent=2, allow_nan=False) + "\n")
    if report:
        write_report(result.report_path, result, config)


def _remove_stale_uplinks(out: Path, vehicle: str, sol: int, keep: Iterable[Path], *,
                          delete: bool = True) -> None:
    """Delete this sol's uplink files an earlier run wrote that this run did not (a target
    now rejected must not keep an old command beside the new report), and record the ones
    written now in the folder's manifest. Only files the manifest lists, still holding the
    bytes the tool wrote, are deleted: a file someone else put in ``uplink/`` stays; none
    when not ``delete`` (a monitoring run, which judged no target)."""
    keep_names = {f"uplink/{Path(p).name}" for p in keep}
    manifest = read_manifest(out)
    prefix = f"uplink/{vehicle}_sol{int(sol):04d}_"
    stale = [name for name in manifest if delete and name.startswith(prefix)
             and name not in keep_names and not name.endswith(".approval.yaml")]
    removed = set(remove_own_files(out, stale))
    files = {name: digest for name, digest in manifest.items()
             if name not in removed and (out / name).is_file()}
    files.update({name: sha256_file(out / name) for name in keep_names})
    if files != manifest:
        write_manifest(out, files)


def _vec(values) -> list[float | None] | None:
    return plain(values, nonfinite_none=True)


def _sigma(detection, centre_px) -> list[float | None] | None:
    """The 1-sigma (x, y) of a detected centre (SPEC §4), None without one."""
    if centre_px is None or detection is None:
        return None
    return _vec(detection_value(detection, "sigma_px"))


def observation_summary(o: Observation) -> dict:
    """One observation as SPEC §4's ``summary.json`` has it (plus ``checks`` and ``sclk_s``)."""
    m = o.measurement
    return {
        "left_product_id": m.left_product_id,
        "right_product_id": m.right_product_id,
        "target_id": o.target_id,
        "status": o.status,
        "reasons": list(m.reasons),
        "joints_rad": _vec(m.joints_rad),
        "fiducial": {
            "left_px": _vec(m.left_px),
            "right_px": _vec(m.right_px),
            "predicted_left_px": _vec(m.predicted_left_px),
            "predicted_right_px": _vec(m.predicted_right_px),
            "score_left": plain(detection_value(m.detection_left, "score")),
            "score_right": plain(detection_value(m.detection_right, "score")),
            "contrast_left": plain(detection_value(m.detection_left, "contrast")),
            "contrast_right": plain(detection_value(m.detection_right, "contrast")),
            "left_sigma_px": _sigma(m.detection_left, m.left_px),
            "right_sigma_px": _sigma(m.detection_right, m.right_px),
            "ray_gap_m": plain(m.ray_gap_m),
            "vision_position_m": _vec(m.vision_position_m),
            "kinematic_position_m": _vec(m.kinematic_position_m),
            "correction_m": _vec(m.correction_m),
        },
        "sclk_s": float(m.sclk_s),
        "camera": m.camera,
        "checks": [c.to_dict() for c in m.checks],
        "picture": o.pair.picture,
    }


def verification_summary(v: Verification) -> dict:
    return {
        "target_id": v.target_id, "uplink_sol": v.uplink_sol, "uplink_digest": v.uplink_digest,
        "left_product_id": v.left_product_id, "right_product_id": v.right_product_id,
        "designated_position_m": _vec(v.designated_position_m),
        "vision_position_m": _vec(v.vision_position_m),
        "final_error_m": _vec(v.final_error_m),
        "final_error_norm_m": plain(v.final_error_norm_m),
        "final_error_left_px": plain(v.final_error_left_px),
        "final_error_right_px": plain(v.final_error_right_px),
    }


def build_summary(result: SolResult, sm: SolMeasurements) -> dict:
    """``summary.json`` (SPEC §4): ``vehicle``, ``sol``, ``observations``, ``targets``, and
    the extras ``mode``, ``problems``, ``verifications``, ``exit_status``."""
    targets = []
    for t in result.targets:
        cmd = t.command
        targets.append({
            "id": t.target.id,
            "position_m": list(t.target.position_m),
            "approach": list(t.target.approach),
            "tool": t.target.tool,
            "status": t.status,
            "uplink": None if t.uplink_path is None
            else Path(t.uplink_path).relative_to(result.out_dir).as_posix(),
            "digest": t.digest,
            "source": None if cmd is None else cmd.source,
            "correction_m": None if cmd is None else _vec(cmd.correction_m),
            "command_position_m": None if cmd is None else _vec(cmd.position_m),
            "joints_rad": None if cmd is None else _vec(cmd.joints_rad),
            "placement_p95_m": None if cmd is None or cmd.uncertainty is None
            else cmd.uncertainty.p95_m,
            "observations": list(t.observations),
            "reasons": list(t.reasons),
            "verified_final_error_m": t.verified_final_error_m,
            "recorrection": t.recorrection,
        })
    return {
        "vehicle": result.vehicle,
        "sol": result.sol,
        "observations": [observation_summary(o) for o in result.observations],
        "targets": targets,
        "mode": result.mode,
        "downlink_dir": Path(sm.downlink_dir).name,
        "problems": [{"path": shown_text(p.path), "reason": shown_text(p.reason)}
                     for p in result.problems],
        "notes": [shown_text(n) for n in result.notes],
        "verifications": [verification_summary(v) for v in result.verifications],
        "exit_status": result.exit_code,
    }
