"""One sol's downlink in, reviewed-ready uplink commands out (paper Figure 2, SPEC §3-§4).

The work is split in two stages so that many sols can be reprocessed in parallel with
results identical to a serial run:

1. :func:`measure_sol` needs no history: read the products, pair them, read the targets,
   measure every pair (:func:`epec_ground.epec.measure`) and draw the report pictures. It
   runs in worker processes (``--workers N``).
2. :func:`finish_sol` runs in the parent, one sol after another in (vehicle, sol) order:
   the history-dependent checks (vicinity, paper §6), the target association, the commands
   (:func:`epec_ground.epec.correct`), the verifications of earlier uplinks (Table IV), and
   the outputs: uplink files, ``summary.json``, ``report.html``, and the sol's history
   transaction.

Every history query of a sol looks only at earlier sols (``before_sol``), so a rerun on the
same inputs sees the same history and writes byte-identical uplink files.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import epec_ground
from camera_models import CameraModelError
from epec_ground.checks import Check, check_vicinity, earlier_corrections_near
from epec_ground.config import EpecConfig, config_sha256, config_to_dict
from epec_ground.downlink.pairing import StereoPair, pair_products
from epec_ground.downlink.product import Problem
from epec_ground.downlink.scan import scan_downlink
from epec_ground.downlink.targets import Target, TargetSet, associate, load_targets
from epec_ground.epec import (
    Command,
    Measurement,
    Verification,
    correct,
    joints_match,
    measure,
    verify,
)
from epec_ground.errors import EpecError, InputError
from epec_ground.fileio import (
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

TARGETS_FILE = "targets.yaml"


# --- stage 1: measure (no history) -----------------------------------------------------------


@dataclass(frozen=True, eq=False)
class PairResult:
    """One measured pair, without its images (cheap to send between processes)."""

    measurement: Measurement
    left_path: str
    right_path: str
    left_sha256: str
    right_sha256: str
    left_model: Any
    right_model: Any
    picture: str | None          # report picture, relative to the output directory


@dataclass(frozen=True, eq=False)
class SolMeasurements:
    """Everything :func:`measure_sol` found in one downlink directory."""

    downlink_dir: str
    vehicle: str
    sol: int
    pairs: tuple[PairResult, ...]
    problems: tuple[Problem, ...]
    targets: TargetSet | None
    targets_path: str | None
    targets_sha256: str | None
    out_dir: str
    product_count: int


class UnreadableSolError(InputError):
    """A downlink directory with no usable product; ``problems`` names each bad file."""

    def __init__(self, message: str, *, path=None, problems=()):
        super().__init__(message, path=path)
        self.problems = list(problems)


#: The folders a sol's outputs go to under its output folder (never symbolic links).
OUTPUT_SUBFOLDERS = ("uplink", "pictures")


def default_out_dir(vehicle: str, sol: int, base: str | Path = "epec-out") -> Path:
    """``./epec-out/<vehicle>/sol<NNNN>/`` (SPEC §4)."""
    return Path(base) / vehicle / f"sol{int(sol):04d}"


def _dominant_vehicle_sol(products) -> tuple[str, int]:
    counts = Counter((p.vehicle, int(p.sol)) for p in products)
    return min(counts, key=lambda key: (-counts[key], key))


def measure_sol(downlink_dir: str | Path, arm_source: Any, config: EpecConfig, *,
                out_dir: str | Path | None = None, out_base: str | Path = "epec-out",
                targets_path: str | Path | None = None, vehicle: str | None = None,
                pictures: bool = True, monitor: bool = False) -> SolMeasurements:
    """Stage 1: read, pair and measure one sol's downlink (no history needed).

    Parameters
    ----------
    downlink_dir : directory of PDS3 / lab products (and usually ``targets.yaml``).
    arm_source : an ``Arm``, or what ``load_arm`` takes (``"MER1"``, a YAML path), or None
        for the flight arm of the products' vehicle.
    config : the whole configuration.
    out_dir : where the report pictures go (default ``out_base/<vehicle>/sol<NNNN>``).
    targets_path : ``--targets FILE`` (default ``downlink_dir/targets.yaml`` when present).
    vehicle : only this vehicle's products are used (``--vehicle``); the others are named.
    monitor : measure only (``--monitor``, paper §5.2): no targets are read, no command made.

    Raises ``InputError`` when the directory cannot be read at all (missing, no readable
    product, no targets file without ``monitor``, unreadable targets file, targets for
    another vehicle).
    """
    from epec_ground.arm import load_arm

    downlink = Path(downlink_dir)
    if not downlink.is_dir():
        what = ("is a broken link" if downlink.is_symlink() and not downlink.exists()
                else "is not a directory" if downlink.exists() else "does not exist")
        raise InputError(f"downlink directory {what}", path=downlink)
    for named, what in ((downlink, "downlink directory"), (targets_path, "targets file")):
        if named is not None and name_as_text(Path(named).resolve().name) is None:
            raise InputError(f"{what} name is not printable UTF-8 text (a control character "
                             "or a byte that is not UTF-8); an uplink could not record it: "
                             "rename it", path=named)
    products, problems = scan_downlink(downlink)
    problems = list(problems)
    if vehicle is not None:
        keep = [p for p in products if p.vehicle == vehicle]
        problems += [Problem(p.path, f"product of {p.vehicle}, not {vehicle} (--vehicle)")
                     for p in products if p.vehicle != vehicle]
        products = keep
    targets = None
    targets_path = targets_file(downlink, targets_path, monitor)
    if targets_path is not None:
        targets = load_targets(targets_path)
    if not products:
        raise UnreadableSolError("no readable image product in the downlink directory"
                                 + (f" ({len(problems)} unreadable)" if problems else ""),
                                 path=downlink, problems=problems)
    sol_vehicle, sol = _dominant_vehicle_sol(products)
    foreign = [p for p in products if (p.vehicle, int(p.sol)) != (sol_vehicle, sol)]
    problems += [Problem(p.path, f"product of {p.vehicle} sol {p.sol} in the directory of "
                         f"{sol_vehicle} sol {sol}; not used") for p in foreign]
    products = [p for p in products if (p.vehicle, int(p.sol)) == (sol_vehicle, sol)]

    targets_sha = None
    if targets is not None:
        targets_sha = sha256_file(targets_path)
        if targets.vehicle != sol_vehicle:
            raise InputError(f"targets are for {targets.vehicle} but the products are "
                             f"{sol_vehicle}'s", path=targets_path)

    arm = _resolve_arm(arm_source, sol_vehicle, load_arm)
    out = Path(out_dir) if out_dir is not None else default_out_dir(sol_vehicle, sol, out_base)
    refuse_symlinked_folders(out, OUTPUT_SUBFOLDERS)
    pairs, pairing_problems = pair_products(products, config.pairing)
    problems += pairing_problems

    results: list[PairResult] = []
    for pair in pairs:
        try:
            m = measure(pair, arm, config)
        except EpecError as exc:       # the reason names the pair
            problems.append(Problem(pair.left.path, exc.reason))
            continue
        except CameraModelError as exc:
            problems.append(Problem(pair.left.path, f"pair with {Path(pair.right.path).name}: "
                                    f"{exc}"))
            continue
        picture = None
        if pictures:
            picture = _draw_picture(pair, m, out)
        results.append(PairResult(m, pair.left.path, pair.right.path, pair.left.sha256,
                                  pair.right.sha256, pair.left.camera_model,
                                  pair.right.camera_model, picture))
    return SolMeasurements(
        downlink_dir=str(downlink), vehicle=sol_vehicle, sol=sol, pairs=tuple(results),
        problems=tuple(sorted(problems, key=lambda q: (q.path, q.reason))), targets=targets,
        targets_path=None if targets_path is None else str(targets_path),
        targets_sha256=targets_sha, out_dir=str(out), product_count=len(products))


def targets_file(downlink_dir: str | Path, targets_path: str | Path | None,
                 monitor: bool) -> Path | None:
    """The targets file of a sol (SPEC §4): ``targets_path`` (``--targets``), else
    ``DOWNLINK_DIR/targets.yaml``; None when ``monitor`` (measure only). Raises
    ``InputError`` naming the missing ``targets.yaml`` (a sol is never silently only
    monitored), or for ``--targets`` given with ``monitor``."""
    if monitor:
        if targets_path is not None:
            raise InputError("--targets and --monitor contradict each other (monitoring "
                             "makes no command)", path=targets_path)
        return None
    if targets_path is not None:
        return Path(targets_path)
    # lexists: a targets.yaml that is a broken link or not a file is named, not ignored.
    default = Path(downlink_dir) / TARGETS_FILE
    if not os.path.lexists(default):
        raise InputError("no targets file: give --targets FILE, or --monitor to measure the "
                         "sol only (no commands)", path=default)
    return default


def _resolve_arm(arm_source, vehicle: str, load_arm):
    if arm_source is None:
        return load_arm(vehicle)
    if isinstance(arm_source, str | Path):
        return load_arm(arm_source)
    return arm_source


def _draw_picture(pair: StereoPair, m: Measurement, out: Path) -> str | None:
    from epec_ground.report.overlays import write_pair_overlay

    name = f"pictures/{m.left_product_id}_{m.right_product_id}.png"
    write_pair_overlay(out / name, pair.left.image_dn, pair.right.image_dn, m)
    return name


# --- stage 2: decide, command, write (history) -----------------------------------------------


@dataclass(frozen=True, eq=False)
class Observation:
    """A measurement with its final status: target, every check, verification."""

    pair: PairResult
    measurement: Measurement
    target_id: str | None
    verification: Verification | None
    verification_problem: str | None

    @property
    def accepted(self) -> bool:
        return self.measurement.accepted

    @property
    def status(self) -> str:
        return "accepted" if self.accepted else "rejected"


@dataclass(frozen=True, eq=False)
class TargetOutcome:
    """What became of one designated target."""

    target: Target
    command: Command | None
    uplink_path: str | None
    digest: str | None
    observations: tuple[str, ...]      # product ids of the pairs associated with it
    reasons: tuple[str, ...]

    @property
    def status(self) -> str:
        if self.uplink_path is not None:
            return "uplink"
        if self.command is not None:
            return "rejected"
        return "no_command"


@dataclass(frozen=True, eq=False)
class SolResult:
    """The outcome of one sol: what was written and the exit status it earns."""

    vehicle: str
    sol: int
    out_dir: Path
    observations: tuple[Observation, ...]
    targets: tuple[TargetOutcome, ...]
    problems: tuple[Problem, ...]
    verifications: tuple[Verification, ...]
    summary: dict
    summary_path: Path
    report_path: Path | None
    uplink_paths: tuple[Path, ...]
    mode: str

    @property
    def exit_code(self) -> int:
        """0 when every observation was accepted and every target got an uplink (SPEC §4)."""
        ok = (not self.problems and all(o.accepted for o in self.observations)
              and all(t.uplink_path is not None for t in self.targets))
        return 0 if ok else 1

    def messages(self) -> list[str]:
        """One line per thing a person must look at: unreadable or unpaired products,
        rejected observations, targets left without a command."""
        lines = [str(p) for p in self.problems]
        for o in self.observations:
            if not o.accepted:
                m = o.measurement
                lines.append(f"{o.pair.left_path}: observation {m.left_product_id}/"
                             f"{m.right_product_id} rejected: {'; '.join(m.reasons)}")
            if o.verification_problem:
                lines.append(f"{o.pair.left_path}: {o.verification_problem}")
        for t in self.targets:
            if t.uplink_path is None:
                lines.append(f"{self.vehicle} sol {self.sol} target {t.target.id}: no uplink: "
                             f"{'; '.join(t.reasons)}")
        return lines


def _input_path(downlink_dir: str, path: str) -> str:
    """A product path as recorded in provenance: ``<downlink dir name>/<file>``, the same
    wherever the downlink was copied to."""
    p, d = Path(path), Path(downlink_dir)
    try:
        rel = p.resolve().relative_to(d.resolve())
    except ValueError:
        return name_as_text(p.name) or p.name
    return f"{name_as_text(d.resolve().name)}/{name_as_text(rel.as_posix()) or rel.as_posix()}"


def _vicinity(history, m: Measurement, config: EpecConfig) -> Check:
    neighbours = earlier_corrections_near(
        history, m.vehicle, m.kinematic_position_m, before_sol=m.sol,
        exclude_product_ids=m.product_ids, cfg=config.checks)
    return check_vicinity(m.correction_m, neighbours, config.checks)


def _candidate_target_ids(history, sm: SolMeasurements) -> list[str]:
    ids = {t.id for t in sm.targets.targets} if sm.targets else set()
    if history is not None:
        ids |= {o.target_id for o in history.observations(sm.vehicle, to_sol=sm.sol - 1)
                if o.target_id}
    return sorted(ids)


def _find_uplink(history, m: Measurement, candidate_ids: Sequence[str],
                 config: EpecConfig):
    """The earlier uplink whose joints the arm was imaged at (latest sol first)."""
    if history is None or not candidate_ids:
        return None
    tol = config.correction.verification_joint_tolerance_rad
    found = []
    for target_id in candidate_ids:
        for u in history.uplinks_for_target(m.vehicle, target_id):
            if int(u.sol) < m.sol and joints_match(u.joints_rad, m.joints_rad, tol):
                err = float(np.max(np.abs(np.asarray(u.joints_rad) - m.joints_rad)))
                found.append((-int(u.sol), err, u.target_id, u.digest, u))
    if not found:
        return None
    return min(found, key=lambda row: row[:4])[-1]


_TRUSTED_FOR_VERIFICATION = ("detected_left", "detected_right", "ray_gap")


def finish_sol(sm: SolMeasurements, arm_source: Any, config: EpecConfig, history=None, *,
               report: bool = True, prepared_by: str | None = None) -> SolResult:
    """Stage 2: history checks, association, commands, verification and every output.

    ``history`` is an open ``epec_ground.history.History`` (or None for no history: no
    vicinity test, no verification, no history fallback, nothing recorded);
    ``prepared_by`` is recorded in each uplink (default: the login name)."""
    from epec_ground.arm import load_arm
    from epec_ground.uplink import build_uplink, uplink_filename, write_uplink

    arm = _resolve_arm(arm_source, sm.vehicle, load_arm)
    out = Path(sm.out_dir)
    targets = sm.targets.targets if sm.targets else ()
    candidate_ids = _candidate_target_ids(history, sm)

    observations: list[Observation] = []
    for pr in sm.pairs:
        m = pr.measurement.with_checks(_vicinity(history, pr.measurement, config))
        target_id = associate(m.product_ids, m.kinematic_position_m, targets,
                              config.pairing.association_radius_m)
        verification = problem = None
        uplink = _find_uplink(history, m, candidate_ids, config)
        if uplink is not None:
            trusted = all(c.passed for c in m.checks if c.name in _TRUSTED_FOR_VERIFICATION)
            if trusted and m.vision_position_m is not None:
                verification = verify(m, uplink, pr.left_model, pr.right_model)
            else:
                problem = (f"verification of target {uplink.target_id} (uplinked on sol "
                           f"{uplink.sol}) not possible: fiducial not reliably detected")
            if target_id is None:
                target_id = uplink.target_id
        observations.append(Observation(pr, m, target_id, verification, problem))

    software_version = epec_ground.__version__
    cfg_sha = config_sha256(config)
    outcomes: list[TargetOutcome] = []
    docs: list[tuple[Path, dict]] = []
    for target in targets:
        mine = [o for o in observations if o.target_id == target.id]
        ids = tuple(pid for o in mine for pid in o.measurement.product_ids)
        # A pair listed under a target but imaged farther from it than the association
        # radius is not local to it (paper §4.2.4): never a command from it.
        far = [o for o in mine if _imaged_from_m(o, target) > config.pairing.association_radius_m]
        fresh = [o for o in mine if o.accepted and o not in far]
        command, reasons = None, []
        reasons += [f"observation {o.measurement.left_product_id}/"
                    f"{o.measurement.right_product_id} listed under it was imaged "
                    f"{_imaged_from_m(o, target):.3f} m away (more than "
                    f"pairing.association_radius_m {config.pairing.association_radius_m:g} m)"
                    for o in far]
        seed_obs = None
        if fresh:
            best = min(fresh, key=lambda o: (
                float(np.linalg.norm(o.measurement.kinematic_position_m - target.position)),
                -o.measurement.sclk_s))
            seed_obs = best
            m = best.measurement
            command = correct(target, m.correction_m, arm, config, seed_joints=m.joints_rad,
                              gravity=m.gravity, source="fresh", observations=m.product_ids,
                              extra_checks=m.checks)
        else:
            if not mine:
                reasons.append("no observation of this target in the sol")
            elif len(far) < len(mine):
                reasons.append("no accepted observation ("
                               + "; ".join(f"{o.measurement.left_product_id}: "
                                           f"{', '.join(o.measurement.reasons)}" for o in mine
                                           if o not in far)
                               + ")")
            if config.correction.allow_history_fallback and history is not None:
                command = _history_command(history, target, mine, arm, config, sm,
                                            sol_gravity=_sol_gravity(observations))
                if command is None:
                    reasons.append(f"no earlier correction within "
                                   f"{config.correction.history_fallback_radius_m:g} m")
            else:
                reasons.append("history fallback disabled (correction.allow_history_fallback)"
                               if history is not None else "no history")
        uplink_path = digest = None
        if command is not None and not command.accepted:
            reasons.extend(command.reasons)
        if command is not None and command.accepted:
            inputs = _inputs(sm, seed_obs)
            doc = build_uplink(
                vehicle=sm.vehicle, sol=sm.sol, target_id=target.id, tool=command.tool,
                joints_rad=_floats(command.joints_rad), position_m=_floats(command.position_m),
                approach=_floats(command.approach),
                designated_position_m=_floats(command.designated_position_m),
                correction_m=_floats(command.correction_m), source=command.source,
                observations=command.observations, checks=[c.to_dict() for c in command.checks],
                software_version=software_version, config_sha256=cfg_sha, inputs=inputs,
                gravity=None if command.gravity is None else _floats(command.gravity),
                prepared_by=prepared_by)
            path = out / "uplink" / uplink_filename(sm.vehicle, sm.sol, target.id)
            docs.append((path, doc))
            uplink_path = str(path)
        outcomes.append(TargetOutcome(target, command, uplink_path, None, ids, tuple(reasons)))

    # Outputs: the history transaction first, then the uplink files (all checks passed),
    # summary and report. A history that cannot be written (locked past its timeout) stops
    # the sol before any new file exists: no uplink is ever on disk without its record.
    uplink_records = []
    written: list[Path] = [path for path, _doc in docs]
    digests: dict[str, str] = {}
    from epec_ground.history import UplinkRecord
    from epec_ground.uplink import compute_digest
    for path, doc in docs:
        digest = compute_digest(doc)
        digests[str(path)] = digest
        uplink_records.append(UplinkRecord.from_document({**doc, "digest": digest}, path))
    outcomes = [TargetOutcome(t.target, t.command, t.uplink_path,
                              digests.get(t.uplink_path or ""), t.observations, t.reasons)
                for t in outcomes]

    verifications = tuple(o.verification for o in observations if o.verification is not None)
    mode = "targets" if targets else "monitoring"
    result = SolResult(
        vehicle=sm.vehicle, sol=sm.sol, out_dir=out, observations=tuple(observations),
        targets=tuple(outcomes), problems=sm.problems, verifications=verifications,
        summary={}, summary_path=out / "summary.json",
        report_path=(out / "report.html") if report else None, uplink_paths=tuple(written),
        mode=mode)
    summary = build_summary(result, sm)
    result = dataclasses.replace(result, summary=summary)
    refuse_symlinked_folders(out, OUTPUT_SUBFOLDERS)
    with folder_lock(out):        # one run at a time finishes a sol in this folder
        if history is not None:
            _record(history, result, sm, uplink_records)
        for path, doc in docs:
            write_uplink(path, doc)
        _remove_stale_uplinks(out, sm.vehicle, sm.sol, written)
        atomic_write_text(result.summary_path,
                          json.dumps(summary, indent=2, allow_nan=False) + "\n")
        if report:
            from epec_ground.report.html import write_report

            write_report(result.report_path, result, config)
    return result


def _imaged_from_m(o: Observation, target: Target) -> float:
    """Distance from the kinematic fiducial position of an observation to a target."""
    return float(np.linalg.norm(o.measurement.kinematic_position_m - target.position))


def _sol_gravity(observations: Sequence[Observation]) -> np.ndarray | None:
    """The sol's gravity vector (the rover does not move while the arm works)."""
    return next((o.measurement.gravity for o in observations
                 if o.measurement.gravity is not None), None)


def _history_command(history, target: Target, mine: list[Observation], arm, config, sm, *,
                     sol_gravity=None):
    """A command from the nearest earlier correction (paper §3: "a previously calculated
    correction vector can be used locally"), or None when there is none nearby. Seeded by
    the target's own (rejected) pair when there is one; the sag uses the sol's gravity."""
    near = history.corrections_near(sm.vehicle, tuple(target.position),
                                    config.correction.history_fallback_radius_m,
                                    before_sol=sm.sol)
    if not near:
        return None
    n = near[0]
    seed = mine[0].measurement.joints_rad if mine else None
    gravity = mine[0].measurement.gravity if mine else sol_gravity
    used = Check("history_fallback", True, float(n.distance_m),
                 config.correction.history_fallback_radius_m,
                 f"correction of sol {n.sol} ({n.left_product_id}/{n.right_product_id})")
    return correct(target, n.correction_m, arm, config, seed_joints=seed, gravity=gravity,
                   source="history", observations=(n.left_product_id, n.right_product_id),
                   extra_checks=(used,))


def _inputs(sm: SolMeasurements, obs: Observation | None) -> list[dict[str, str]]:
    inputs = []
    if obs is not None:
        pr = obs.pair
        inputs += [{"path": _input_path(sm.downlink_dir, pr.left_path), "sha256": pr.left_sha256},
                   {"path": _input_path(sm.downlink_dir, pr.right_path),
                    "sha256": pr.right_sha256}]
    if sm.targets_path is not None and sm.targets_sha256 is not None:
        inputs.append({"path": _input_path(sm.downlink_dir, sm.targets_path),
                       "sha256": sm.targets_sha256})
    return inputs


def _remove_stale_uplinks(out: Path, vehicle: str, sol: int, keep: Iterable[Path]) -> None:
    """Delete this sol's uplink files an earlier run wrote that this run did not (a target
    now rejected must not keep an old command beside the new report), and record the ones
    written now in the folder's manifest. Only files the manifest lists, still holding the
    bytes the tool wrote, are deleted: a file someone else put in ``uplink/`` stays."""
    keep_names = {f"uplink/{Path(p).name}" for p in keep}
    manifest = read_manifest(out)
    prefix = f"uplink/{vehicle}_sol{int(sol):04d}_"
    stale = [name for name in manifest if name.startswith(prefix) and name not in keep_names
             and not name.endswith(".approval.yaml")]
    removed = set(remove_own_files(out, stale))
    files = {name: digest for name, digest in manifest.items()
             if name not in removed and (out / name).is_file()}
    files.update({name: sha256_file(out / name) for name in keep_names})
    if files != manifest:
        write_manifest(out, files)


def _floats(values) -> list[float] | None:
    if values is None:
        return None
    return [float(v) for v in np.asarray(values, dtype=float).reshape(-1)]


def _json_floats(values) -> list[float | None] | None:
    if values is None:
        return None
    return [None if not math.isfinite(v) else v for v in _floats(values)]


def _json_float(value) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _det_value(det, name):
    return None if det is None else _json_float(getattr(det, name, None))


def observation_summary(o: Observation) -> dict:
    """One observation as SPEC §4's ``summary.json`` has it (plus ``checks`` and ``sclk_s``)."""
    m = o.measurement
    entry = {
        "left_product_id": m.left_product_id,
        "right_product_id": m.right_product_id,
        "target_id": o.target_id,
        "status": o.status,
        "reasons": list(m.reasons),
        "joints_rad": _json_floats(m.joints_rad),
        "fiducial": {
            "left_px": _json_floats(m.left_px),
            "right_px": _json_floats(m.right_px),
            "predicted_left_px": _json_floats(m.predicted_left_px),
            "predicted_right_px": _json_floats(m.predicted_right_px),
            "score_left": _det_value(m.detection_left, "score"),
            "score_right": _det_value(m.detection_right, "score"),
            "contrast_left": _det_value(m.detection_left, "contrast"),
            "contrast_right": _det_value(m.detection_right, "contrast"),
            "ray_gap_m": _json_float(m.ray_gap_m),
            "vision_position_m": _json_floats(m.vision_position_m),
            "kinematic_position_m": _json_floats(m.kinematic_position_m),
            "correction_m": _json_floats(m.correction_m),
        },
        "sclk_s": float(m.sclk_s),
        "camera": m.camera,
        "checks": [c.to_dict() for c in m.checks],
        "picture": o.pair.picture,
    }
    return entry


def verification_summary(v: Verification) -> dict:
    return {
        "target_id": v.target_id, "uplink_sol": v.uplink_sol, "uplink_digest": v.uplink_digest,
        "left_product_id": v.left_product_id, "right_product_id": v.right_product_id,
        "designated_position_m": _json_floats(v.designated_position_m),
        "vision_position_m": _json_floats(v.vision_position_m),
        "final_error_m": _json_floats(v.final_error_m),
        "final_error_norm_m": _json_float(v.final_error_norm_m),
        "final_error_left_px": _json_float(v.final_error_left_px),
        "final_error_right_px": _json_float(v.final_error_right_px),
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
            "correction_m": None if cmd is None else _json_floats(cmd.correction_m),
            "command_position_m": None if cmd is None else _json_floats(cmd.position_m),
            "joints_rad": None if cmd is None else _json_floats(cmd.joints_rad),
            "observations": list(t.observations),
            "reasons": list(t.reasons),
        })
    return {
        "vehicle": result.vehicle,
        "sol": result.sol,
        "observations": [observation_summary(o) for o in result.observations],
        "targets": targets,
        "mode": result.mode,
        "downlink_dir": Path(sm.downlink_dir).name,
        "problems": [{"path": p.path, "reason": p.reason} for p in result.problems],
        "verifications": [verification_summary(v) for v in result.verifications],
        "exit_status": result.exit_code,
    }


def _record(history, result: SolResult, sm: SolMeasurements, uplinks: list) -> None:
    """The sol's history transaction: observations, uplinks, verifications."""
    from epec_ground.history import ObservationRecord, VerificationRecord

    def vec(values):
        return None if values is None else tuple(_floats(values))

    obs = []
    for o in result.observations:
        m = o.measurement
        obs.append(ObservationRecord(
            vehicle=m.vehicle, sol=m.sol, sclk_s=float(m.sclk_s),
            left_product_id=m.left_product_id, right_product_id=m.right_product_id,
            target_id=o.target_id, status=o.status, reasons=tuple(m.reasons),
            joints_rad=vec(m.joints_rad), kinematic_position_m=vec(m.kinematic_position_m),
            vision_position_m=vec(m.vision_position_m), correction_m=vec(m.correction_m),
            ray_gap_m=_json_float(m.ray_gap_m), left_px=vec(m.left_px), right_px=vec(m.right_px),
            score_left=_det_value(m.detection_left, "score"),
            score_right=_det_value(m.detection_right, "score"),
            contrast_left=_det_value(m.detection_left, "contrast"),
            contrast_right=_det_value(m.detection_right, "contrast"),
            source_dir=path_text(Path(sm.downlink_dir).resolve())))
    verifications = [VerificationRecord(
        vehicle=v.vehicle, sol=v.sol, target_id=v.target_id, uplink_digest=v.uplink_digest,
        designated_position_m=vec(v.designated_position_m),
        vision_position_m=vec(v.vision_position_m), final_error_m=vec(v.final_error_m),
        final_error_norm_m=float(v.final_error_norm_m)) for v in result.verifications]
    history.record_sol(result.vehicle, result.sol, obs, uplinks, verifications)


# --- several sols ---------------------------------------------------------------------------


@dataclass(frozen=True)
class SolJob:
    """One downlink directory to process (picklable: sent to a worker process)."""

    downlink_dir: str
    out_dir: str | None = None
    targets_path: str | None = None
    vehicle: str | None = None
    out_base: str = "epec-out"
    monitor: bool = False


@dataclass
class SolFailure:
    """A downlink directory that could not be read at all (exit status 2)."""

    downlink_dir: str
    message: str
    exit_code: int = 2
    problems: list = field(default_factory=list)


def _measure_job(job: SolJob, arm_source, config_dict: dict) -> SolMeasurements | SolFailure:
    """Worker entry point (top level, so it is importable under ``spawn``)."""
    config = EpecConfig.model_validate(config_dict)
    try:
        return measure_sol(job.downlink_dir, arm_source, config, out_dir=job.out_dir,
                           out_base=job.out_base, targets_path=job.targets_path,
                           vehicle=job.vehicle, monitor=job.monitor)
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

    Stage 1 (``measure_sol``) runs in ``workers`` processes (spawn-safe); stage 2
    (``finish_sol``) runs here and writes the history one sol transaction at a time. A
    serial run finishes the sols in (vehicle, sol) order, so that each sol's history checks
    see every earlier sol. With workers, stage 2 overlaps stage 1: each sol is finished as
    soon as it is measured, and when a sol arrives that sorts before sols already finished,
    those are finished again after it, in order (``finish_sol`` is idempotent: the history
    rows are replaced and the files rewritten). Every sol's last finish therefore saw exactly
    the sols before it, as in the serial run, and the outputs are byte-identical to it; in
    the usual case (folders given in sol order) nothing is finished twice. ``on_finished`` is
    called once per sol, in the serial order, after all are done. ``arm_source`` must be
    picklable for ``workers > 1`` (None, a vehicle name or a YAML path). Returns one
    ``SolResult`` or ``SolFailure`` per job, in job order."""
    config_dict = config_to_dict(config)
    measured: list[Any] = [None] * len(jobs)
    results: list[Any] = [None] * len(jobs)

    def finish(index: int) -> None:
        item = measured[index]
        if isinstance(item, SolFailure):
            results[index] = item
            return
        try:
            results[index] = finish_sol(item, arm_source, config, history, report=report,
                                        prepared_by=prepared_by)
        except (EpecError, CameraModelError) as exc:
            results[index] = SolFailure(jobs[index].downlink_dir, str(exc))

    if workers <= 1 or len(jobs) <= 1:
        for index, job in enumerate(jobs):
            measured[index] = _measure_job(job, arm_source, config_dict)
            if on_measured:
                on_measured(job, measured[index])
        for index in sorted(range(len(jobs)), key=lambda i: _sol_order_key(measured[i], jobs[i])):
            finish(index)
            if on_finished:
                on_finished(results[index])
        return results

    import multiprocessing

    context = multiprocessing.get_context("spawn")
    finished: dict[int, tuple] = {}          # job index -> its serial-order key
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=context) as pool:
        futures = [pool.submit(_measure_job, job, arm_source, config_dict) for job in jobs]
        for index, future in enumerate(futures):
            try:
                measured[index] = future.result()
            except BrokenProcessPool as exc:
                measured[index] = SolFailure(jobs[index].downlink_dir,
                                             f"{jobs[index].downlink_dir}: worker process "
                                             f"died ({exc})")
            if on_measured:
                on_measured(jobs[index], measured[index])
            key = _sol_order_key(measured[index], jobs[index])
            later = sorted((k, i) for i, k in finished.items() if k > key)
            finish(index)
            finished[index] = key
            for _, i in later:
                finish(i)
    if on_finished:
        for index in sorted(range(len(jobs)), key=lambda i: _sol_order_key(measured[i], jobs[i])):
            on_finished(results[index])
    return results


def process_sol(downlink_dir: str | Path, arm=None, config: EpecConfig | None = None,
                history=None, out_dir: str | Path | None = None, *,
                targets_path: str | Path | None = None, vehicle: str | None = None,
                report: bool = True, monitor: bool = False,
                prepared_by: str | None = None) -> SolResult:
    """One sol end to end, from Python (what ``epec-correct DIR`` does).

    ``arm`` is an ``Arm``, a name/path for ``load_arm``, or None (the products' vehicle);
    ``history`` an open ``History``, a path to one, or None. Raises ``InputError`` when the
    directory cannot be read at all."""
    config = config or EpecConfig()
    sm = measure_sol(downlink_dir, arm, config, out_dir=out_dir, targets_path=targets_path,
                     vehicle=vehicle, monitor=monitor)
    if isinstance(history, str | os.PathLike):
        from epec_ground.history import History

        with History.open(history) as h:
            return finish_sol(sm, arm, config, h, report=report, prepared_by=prepared_by)
    return finish_sol(sm, arm, config, history, report=report, prepared_by=prepared_by)
