"""Review of one uplink file before it goes out (SPEC §5), under ``epec-review``.

:func:`review_uplink` re-derives everything a person must trust about the command from the
file itself, the arm model and the mission history, and never from what the file claims:

``digest``
    The file's bytes hash to its digest (``epec_ground.uplink``): any edited byte fails.
``recorded_checks``
    Every check ``epec-correct`` recorded in the file passed.
``command_point``
    ``command.position_m`` is ``designated_position_m + correction_m`` (SPEC §1).
``tool``
    The tool exists on the vehicle's arm.
``ik_consistency``
    Forward kinematics of the uplinked joints (with the gravity sag the file records under
    ``command.gravity``) lands on ``command.position_m`` and ``approach`` within
    ``checks.ik_consistency_m`` (0.1 mm) and ``checks.ik_consistency_rad``.
``joint_limits``
    Every joint inside the arm's limits.
``correction_magnitude``
    ``|correction_m|`` within ``checks.max_correction_m`` (paper §6).
``vicinity``
    The correction agrees with earlier corrections in the same workspace vicinity (paper
    §6), from the history, leaving out the uplink's own observations and later sols.
``placement_uncertainty``
    The stated 95 % radius re-derived (:func:`rederive_uncertainty`): the ring detected
    again in the observation's own products (found through the history, their sha256 as in
    the file), propagated with this configuration's priors; it must match the file and be
    within ``checks.max_placement_p95_m``. A command from the calibration alone is
    re-derived from the calibration file it names.

It also compares the command with a baseline (``--against`` another file, or the last
approved command for the same target in the history): joint deltas, Cartesian and
correction changes, and the checks whose outcome changed.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from epec_ground.checks import (
    Check,
    check_correction_magnitude,
    check_ik_consistency,
    check_joint_limits,
    check_vicinity,
    earlier_corrections_near,
)
from epec_ground.config import EpecConfig, config_sha256, load_config
from epec_ground.errors import EpecError, InputError, TamperError
from epec_ground.fileio import atomic_write_bytes, read_bounded
from epec_ground.history import History, UplinkRecord
from epec_ground.identity import identity_name, same_person
from epec_ground.issued import check_history_chain, issued_checks, recorded_observation
from epec_ground.uplink import (
    UplinkDocument,
    approval_path_for,
    read_approval,
    read_uplink,
    write_approval,
)

COMMAND_POINT_TOLERANCE_M = 1e-9


@dataclass(frozen=True)
class CheckChange:
    """A check whose outcome differs between the baseline and the reviewed command."""

    name: str
    before_passed: bool | None      # None: the baseline did not run it
    before_value: float | None
    after_passed: bool | None       # None: the reviewed command does not carry it
    after_value: float | None

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "before_passed": self.before_passed,
                "before_value": self.before_value, "after_passed": self.after_passed,
                "after_value": self.after_value}


@dataclass(frozen=True)
class CommandDiff:
    """The reviewed command against a baseline command (after minus before)."""

    baseline: str                        # where the baseline came from, for people
    baseline_path: str | None
    baseline_digest: str | None
    baseline_sol: int
    same_target: bool
    joints_before_rad: tuple[float, ...]
    joints_after_rad: tuple[float, ...]
    designated_delta_m: tuple[float, float, float]   # designated point, after minus before
    position_delta_m: tuple[float, float, float]
    approach_change_rad: float
    correction_before_m: tuple[float, float, float]
    correction_after_m: tuple[float, float, float]
    check_changes: tuple[CheckChange, ...] | None   # None: baseline checks not available

    @property
    def joint_delta_rad(self) -> tuple[float, ...]:
        return tuple(a - b for a, b in zip(self.joints_after_rad, self.joints_before_rad))

    @property
    def position_delta_norm_m(self) -> float:
        return float(np.linalg.norm(self.position_delta_m))

    @property
    def correction_change_m(self) -> tuple[float, float, float]:
        return tuple(a - b for a, b in zip(self.correction_after_m, self.correction_before_m))

    @property
    def correction_change_norm_m(self) -> float:
        return float(np.linalg.norm(self.correction_change_m))

    def to_dict(self) -> dict[str, Any]:
        return {
            "baseline": self.baseline, "baseline_path": self.baseline_path,
            "baseline_digest": self.baseline_digest, "baseline_sol": self.baseline_sol,
            "same_target": self.same_target,
            "joints_before_rad": list(self.joints_before_rad),
            "joints_after_rad": list(self.joints_after_rad),
            "joint_delta_rad": list(self.joint_delta_rad),
            "designated_delta_m": list(self.designated_delta_m),
            "designated_delta_norm_m": float(np.linalg.norm(self.designated_delta_m)),
            "position_delta_m": list(self.position_delta_m),
            "position_delta_norm_m": self.position_delta_norm_m,
            "approach_change_rad": self.approach_change_rad,
            "correction_before_m": list(self.correction_before_m),
            "correction_after_m": list(self.correction_after_m),
            "correction_change_m": list(self.correction_change_m),
            "correction_change_norm_m": self.correction_change_norm_m,
            "check_changes": None if self.check_changes is None
            else [c.to_dict() for c in self.check_changes],
        }


@dataclass(frozen=True)
class ReviewResult:
    """Everything ``epec-review`` shows about one uplink file."""

    path: Path
    document: UplinkDocument | None      # None when a tampered file cannot even be parsed
    digest_intact: bool
    checks: tuple[Check, ...]
    diff: CommandDiff | None
    notes: tuple[str, ...] = field(default=())

    @property
    def passed(self) -> bool:
        """Every check passed or could not be judged (``n/a`` is never a pass, and does not
        by itself stop a GO: SPEC §5)."""
        return self.digest_intact and all(c.passed is not False for c in self.checks)

    @property
    def failed(self) -> list[Check]:
        return [c for c in self.checks if c.passed is False]

    @property
    def not_applicable(self) -> list[Check]:
        return [c for c in self.checks if c.passed is None]

    def to_dict(self) -> dict[str, Any]:
        doc = self.document
        return {
            "uplink": str(self.path),
            "digest": None if doc is None else doc.digest,
            "digest_intact": self.digest_intact,
            "vehicle": None if doc is None else doc.vehicle,
            "sol": None if doc is None else doc.sol,
            "target_id": None if doc is None else doc.target_id,
            "passed": self.passed,
            "checks": [c.to_dict() for c in self.checks],
            "failed": [c.name for c in self.failed],
            "diff": None if self.diff is None else self.diff.to_dict(),
            "notes": list(self.notes),
        }


# --- the checks ------------------------------------------------------------------------------


def _vec(values: Sequence[float]) -> np.ndarray:
    return np.asarray(values, dtype=float).reshape(-1)


def check_recorded(doc: UplinkDocument) -> Check:
    """Every check recorded in the file passed (``epec-correct`` never writes an uplink
    from a rejected observation, so a failed one here means the file is not what it says)."""
    bad = [c for c in doc.checks if c.passed is False]
    detail = "" if not bad else "failed in the file: " + ", ".join(c.name for c in bad)
    return Check("recorded_checks", not bad, float(len(bad)), 0.0, detail)


_UPLINK_NAME_RE = re.compile(r"[A-Za-z0-9.\-]+_sol\d+_[A-Za-z0-9_.\-]+\.yaml")


def check_file_name(path: Path, doc: UplinkDocument) -> Check | None:
    """A failed ``file_name`` check when the file is named as the uplink of another command
    (``MER1_sol0100_T2.yaml`` holding T1's: a copy or rename that makes a person send the
    wrong command); None when the name is its own or not an uplink name at all."""
    expected = f"{doc.vehicle}_sol{int(doc.sol):04d}_{doc.target_id}.yaml"
    if path.name == expected or not _UPLINK_NAME_RE.fullmatch(path.name):
        return None
    return Check("file_name", False, None, None,
                 f"named {path.name} but holds the command of {expected} (vehicle "
                 f"{doc.vehicle}, sol {doc.sol}, target {doc.target_id})")


def check_command_point(doc: UplinkDocument) -> Check:
    """``position_m == designated_position_m + correction_m`` (SPEC §1), to 1 nm."""
    expected = _vec(doc.designated_position_m) + _vec(doc.correction.correction_m)
    error_m = float(np.linalg.norm(_vec(doc.command.position_m) - expected))
    passed = math.isfinite(error_m) and error_m <= COMMAND_POINT_TOLERANCE_M
    detail = "" if passed else (
        "position_m is not designated_position_m + correction_m")
    return Check("command_point", passed, error_m, COMMAND_POINT_TOLERANCE_M, detail)


def vicinity_point_m(doc: UplinkDocument, history: History | None) -> tuple[float, ...]:
    """Where the vicinity of a correction is judged: the kinematic fiducial position of the
    observation it was measured from (what ``epec-correct`` compared, paper §6), looked up in
    the history; the command point when the history does not hold that observation."""
    observations = tuple(doc.correction.observations)
    if history is not None and doc.correction.source == "fresh" and len(observations) == 2:
        for record in history.observations(doc.vehicle, from_sol=doc.sol, to_sol=doc.sol):
            if (record.left_product_id, record.right_product_id) == observations:
                return tuple(record.kinematic_position_m)
    return tuple(doc.command.position_m)


def command_checks(doc: UplinkDocument, arm: Any, config: EpecConfig,
                   history: History | None) -> list[Check]:
    """The checks re-derived from the file, the arm model and the history."""
    checks = [check_recorded(doc), check_command_point(doc)]
    if doc.tool not in arm.tool_names:
        checks.append(Check("tool", False, None, None,
                            f"arm {arm.name} has no tool {doc.tool!r} "
                            f"(tools: {', '.join(arm.tool_names)})"))
    else:
        checks.append(check_ik_consistency(arm, doc.command.joints_rad, doc.command.position_m,
                                           doc.command.approach, doc.tool,
                                           doc.command.gravity, config.checks))
    checks.append(check_joint_limits(arm, doc.command.joints_rad))
    # of the uplinked correction, with a calibration too (issue 29: one correction everywhere)
    checks.append(check_correction_magnitude(doc.correction.correction_m, config.checks))
    checks.extend(issued_checks(doc, history, arm, config))
    # Only the recorded observation the correction came from is left out, at the sol the
    # history records: the file cannot switch its own vicinity check off (issue 13).
    record = history.uplink(doc.digest) if history is not None else None
    observation = recorded_observation(doc, history)
    before_sol = doc.sol if record is None else record.sol
    neighbours = earlier_corrections_near(
        history, doc.vehicle, vicinity_point_m(doc, history), before_sol=before_sol,
        exclude_product_ids=() if observation is None else (
            observation.left_product_id, observation.right_product_id), cfg=config.checks)
    if (doc.calibration is not None and history is not None
            and doc.correction.source != "history"):   # as epec-correct judged it
        from epec_ground.calibration.command import review_vicinity

        vicinity = review_vicinity(doc, arm, config, history, neighbours)
    else:   # a history fallback's correction is an earlier nominal one: compared as such
        vicinity = check_vicinity(doc.correction.correction_m, neighbours, config.checks,
                                  too_few_is_na=history is not None)
    if history is None:
        vicinity = Check(vicinity.name, vicinity.passed, vicinity.value, vicinity.limit,
                         "no history given")
    checks.append(vicinity)
    checks.append(check_history_chain(doc, history, neighbours, before_sol))
    if doc.uncertainty is not None:
        checks.append(rederive_uncertainty(doc, arm, config, history))
    if doc.calibration is not None:
        from epec_ground.calibration.command import check_calibration

        checks.extend(check_calibration(doc, arm, config, history))
    return checks


def _observation_products(doc: UplinkDocument, history: History | None):
    """The uplink's observation re-read from its products (the history's ``source_dir``,
    the file names and sha256 of ``provenance.inputs``): a ``StereoPair``, or a reason."""
    from epec_ground.archive import active
    from epec_ground.downlink.pairing import StereoPair
    from epec_ground.downlink.scan import read_product
    from epec_ground.issued import missing_reason, provenance_files

    if history is None:
        return None, "no history given to find the observation's products"
    record = recorded_observation(doc, history)
    if record is None:
        return None, "the history does not hold the uplink's observation"
    products = []
    for path, sha256 in provenance_files(doc, record, lambda p: p.upper().endswith(".IMG")):
        if active().sha256(path) != sha256:        # hashed once per review run
            return None, missing_reason("product", doc, record, path, sha256)
        try:
            product = read_product(path)
        except EpecError as exc:
            return None, f"product {path} unreadable ({exc.reason})"
        if product.sha256 != sha256:
            return None, f"product {path} is not the one the uplink was made from (sha256)"
        products.append(product)
    if len(products) != 2:
        return None, "the uplink names no stereo pair among its inputs"
    left, right = sorted(products, key=lambda p: p.eye != "LEFT")
    return StereoPair(left, right), ""


def rederive_uncertainty(doc: UplinkDocument, arm: Any, config: EpecConfig,
                         history: History | None) -> Check:
    """The ``placement_uncertainty`` check re-derived from the observation's products
    (``epec_ground.uncertainty.command_uncertainty``, with this configuration's priors):
    fails when it cannot be re-derived, differs from what the file states, or exceeds
    ``checks.max_placement_p95_m`` (default: the vehicle's placement requirement); the
    detail shows the stated radius beside the limit and where that limit comes from. Only
    fresh commands carry an observation of their own;
    a command from the calibration alone is re-derived from the calibration file it names
    (its fitted covariance through its own nominal cameras); for the others (and without a
    history) the radius is checked against the file's own covariance."""
    from types import SimpleNamespace

    from camera_models import CameraModelError
    from epec_ground.checks import (
        check_placement_uncertainty,
        placement_limit_m,
        placement_limit_source,
    )
    from epec_ground.epec import measure
    from epec_ground.uncertainty import command_uncertainty

    stated = float(doc.uncertainty.placement_p95_m)
    limit = placement_limit_m(config.checks, arm)
    judged = (f"stated {stated * 1e3:.4g} mm against "
              f"{'no limit' if limit is None else f'{limit * 1e3:.4g} mm'}, the "
              f"{placement_limit_source(config.checks, arm)}")
    alone = doc.correction.source == "calibration" and doc.calibration is not None
    if not alone and (history is None or doc.correction.source != "fresh"):
        # nothing to re-derive from here: the file's covariance must agree with its radius
        from epec_ground.uncertainty import radial_quantile

        why = ("no history given to re-derive it" if history is None else
               f"a {doc.correction.source} command has no observation of its own")
        radius = radial_quantile(doc.uncertainty.placement_cov_m2)
        agrees = math.isclose(radius, stated, rel_tol=1e-6, abs_tol=1e-9)
        check = check_placement_uncertainty(radius, config.checks, arm=arm)
        return Check(check.name, check.passed and agrees, radius, limit,
                     f"{judged}; from the file's covariance ({why})" if agrees
                     else f"the file states {stated * 1e3:.4g} mm, its covariance gives "
                          f"{radius * 1e3:.4g} mm")
    pair = None
    if not alone:
        pair, reason = _observation_products(doc, history)
        if pair is None:
            return Check("placement_uncertainty", False, stated, limit,
                         f"not re-derived: {reason}")
    command = SimpleNamespace(
        target_id=doc.target_id, tool=doc.tool, source=doc.correction.source,
        joints_rad=np.asarray(doc.command.joints_rad, dtype=float),
        designated_position_m=np.asarray(doc.designated_position_m, dtype=float),
        gravity=None if doc.command.gravity is None else np.asarray(doc.command.gravity))
    try:
        calibrated, measurement = None, None
        if doc.calibration is not None:     # the file it names, as epec-correct used it
            from epec_ground.calibration.command import calibrated_models, measure_calibrated
            from epec_ground.calibration.file import read_calibration

            cal_file = read_calibration(doc.calibration.path, doc.vehicle)
            if cal_file.sha256 != doc.calibration.sha256:
                raise InputError("the calibration file is not the one the uplink names",
                                 path=doc.calibration.path)
            cameras = (cal_file.nominal_cameras() if alone
                       else (pair.left.camera_model, pair.right.camera_model))
            calibrated = calibrated_models(cal_file, arm, *cameras)
            if not alone:
                measurement = measure_calibrated(cal_file, pair, arm, config)
        if alone:
            u = command_uncertainty(command, arm=arm, left_model=None, right_model=None,
                                    priors=config.calibration, calibrated=calibrated)
        else:
            u = command_uncertainty(command, arm=arm, left_model=pair.left.camera_model,
                                    right_model=pair.right.camera_model,
                                    measurement=measurement or measure(pair, arm, config),
                                    priors=config.calibration, calibrated=calibrated)
    except (EpecError, CameraModelError) as exc:
        return Check("placement_uncertainty", False, stated, limit, f"not re-derived: {exc}")
    check = check_placement_uncertainty(u.p95_m, config.checks, u.largest_term, arm=arm)
    if not math.isclose(u.p95_m, stated, rel_tol=1e-6, abs_tol=1e-9):
        return Check(check.name, False, u.p95_m, limit,
                     f"re-derived {u.p95_m * 1e3:.4g} mm, the file states {stated * 1e3:.4g} mm")
    detail = f"{judged}; largest term: {u.largest_term}" + (
        ", from the calibration alone" if alone else "")
    return Check(check.name, check.passed, check.value, check.limit, detail)


# --- the diff --------------------------------------------------------------------------------


def _angle_between_rad(a: Sequence[float], b: Sequence[float]) -> float:
    a_unit, b_unit = _vec(a) / np.linalg.norm(a), _vec(b) / np.linalg.norm(b)
    return float(math.acos(float(np.clip(a_unit @ b_unit, -1.0, 1.0))))


def check_changes(before: Sequence[Any], after: Sequence[Any]) -> tuple[CheckChange, ...]:
    """Checks whose pass/fail outcome differs, or that only one command ran."""
    before_by = {c.name: c for c in before}
    after_by = {c.name: c for c in after}
    out = []
    for name in list(after_by) + [n for n in before_by if n not in after_by]:
        b, a = before_by.get(name), after_by.get(name)
        if b is not None and a is not None and bool(b.passed) == bool(a.passed):
            continue
        out.append(CheckChange(name, None if b is None else bool(b.passed),
                               None if b is None else b.value,
                               None if a is None else bool(a.passed),
                               None if a is None else a.value))
    return tuple(out)


def diff_commands(doc: UplinkDocument, baseline: UplinkDocument | UplinkRecord, label: str,
                  baseline_path: str | None, baseline_checks: Sequence[Any] | None
                  ) -> CommandDiff:
    """``doc`` against a baseline command (an uplink file or a history record)."""
    if isinstance(baseline, UplinkDocument):
        joints_b, position_b = baseline.command.joints_rad, baseline.command.position_m
        approach_b, correction_b = baseline.command.approach, baseline.correction.correction_m
    else:
        joints_b, position_b = baseline.joints_rad, baseline.position_m
        approach_b, correction_b = baseline.approach, baseline.correction_m
    position_delta = _vec(doc.command.position_m) - _vec(position_b)
    designated_delta = _vec(doc.designated_position_m) - _vec(baseline.designated_position_m)
    return CommandDiff(
        baseline=label, baseline_path=baseline_path, baseline_digest=baseline.digest,
        baseline_sol=int(baseline.sol),
        same_target=(baseline.vehicle, baseline.target_id) == (doc.vehicle, doc.target_id),
        joints_before_rad=tuple(float(j) for j in joints_b),
        joints_after_rad=tuple(float(j) for j in doc.command.joints_rad),
        designated_delta_m=tuple(float(c) for c in designated_delta),
        position_delta_m=tuple(float(c) for c in position_delta),
        approach_change_rad=_angle_between_rad(approach_b, doc.command.approach),
        correction_before_m=tuple(float(c) for c in correction_b),
        correction_after_m=tuple(float(c) for c in doc.correction.correction_m),
        check_changes=None if baseline_checks is None
        else check_changes(baseline_checks, doc.checks))


def _history_baseline(doc: UplinkDocument, history: History, radius_m: float
                      ) -> tuple[CommandDiff | None, str | None]:
    """The default baseline (SPEC §5): the latest approved command of an earlier sol whose
    designated point is within ``radius_m`` (the vicinity radius) of this one's, never a
    later sol and never another place that merely shares the target id."""
    here = _vec(doc.designated_position_m)
    near = [r for r in history.approved_before(doc.vehicle, before_sol=doc.sol)
            if r.digest != doc.digest
            and float(np.linalg.norm(_vec(r.designated_position_m) - here)) <= radius_m]
    if not near:
        return None, (f"no baseline: no approved command of an earlier sol designated within "
                      f"{radius_m:g} m (checks.vicinity_radius_m) of this one")
    record = near[0]
    label = f"latest earlier approved near this point: {record.target_id} of sol {record.sol}"
    earlier, note = _approved_file(record, history)
    return diff_commands(doc, record, label, None if earlier is None else str(earlier[0]),
                         None if earlier is None else earlier[1].checks), note


def _approved_file(record: UplinkRecord, history: History
                   ) -> tuple[tuple[Path, UplinkDocument] | None, str | None]:
    """The uplink file of an approved history record, found by its digest: at the path
    recorded (absolute), beside the history for an older relative one, or beside each
    approval file recorded for that digest; the note when none holds it."""
    candidates = [Path(record.path)]
    if not candidates[0].is_absolute() and getattr(history, "backend", "sqlite") == "sqlite":
        candidates.append(Path(history.path).parent / record.path)
    for approval in history.approvals(record.digest):
        candidates.append(Path(approval.approval_path).with_name(Path(record.path).name))
        try:
            candidates.append(Path(approval.approval_path).with_name(
                read_approval(approval.approval_path).uplink))
        except EpecError:
            pass
    for candidate in candidates:
        try:
            earlier = read_uplink(candidate)
        except EpecError:
            continue
        if earlier.digest == record.digest:
            return (candidate, earlier), None
    return None, (f"approved file {record.path} not found (no file holds digest "
                  f"{record.digest[:19]}…): checks not compared")


# --- the review ------------------------------------------------------------------------------


def review_uplink(path: str | Path, *, config: EpecConfig | None = None, arm: Any = None,
                  history: History | None = None, against: str | Path | None = None
                  ) -> ReviewResult:
    """Review one uplink file (SPEC §5).

    ``arm`` defaults to ``load_arm(<vehicle in the file>)``. A tampered file still gets its
    other checks when it parses (the person sees what it now says), but never passes.
    Raises ``InputError`` for a file that cannot be reviewed at all (unreadable, not an
    uplink, schema errors) and for an unusable ``against`` file."""
    from epec_ground.arm import load_arm

    path = Path(path)
    config = config or load_config(None)
    notes: list[str] = []
    try:
        doc: UplinkDocument | None = read_uplink(path)
        digest_check = Check("digest", True, None, None,
                             f"{doc.digest[:19]}… matches the content")
    except TamperError as exc:
        digest_check = Check("digest", False, None, None, exc.reason)
        try:
            doc = read_uplink(path, verify=False)
            notes.append("the values shown are what the edited file says now")
        except InputError:
            doc = None
    if doc is None:
        return ReviewResult(path, None, False, (digest_check,), None, tuple(notes))
    arm = load_arm(doc.vehicle) if arm is None else load_arm(arm)
    made_with = doc.provenance.config_sha256
    if made_with != config_sha256(config):
        notes.append(f"the uplink was made with another configuration (config_sha256 "
                     f"{made_with[:12]}…, this review {config_sha256(config)[:12]}…): its "
                     "limits may differ from the ones checked here (--config)")
    checks = [digest_check, *command_checks(doc, arm, config, history)]
    misnamed = check_file_name(path, doc)
    if misnamed is not None:
        checks.append(misnamed)
    stale = stale_approval_note(path, doc) if digest_check.passed else None
    if stale:
        notes.append(stale)
    if history is not None and digest_check.passed:
        for earlier in history.approvals(doc.digest):
            notes.append(f"already approved by {earlier.reviewer} at {earlier.approved_utc}")
    diff = None
    if against is not None:
        try:
            other = read_uplink(against)
        except EpecError as exc:
            raise InputError(f"cannot compare against it: {exc.reason}", path=against) from exc
        diff = diff_commands(doc, other, f"--against {Path(against).name}", str(against),
                             other.checks)
    elif history is not None:
        diff, note = _history_baseline(doc, history, config.checks.vicinity_radius_m)
        if note:
            notes.append(note)
    if diff is not None and not diff.same_target:
        notes.append("the baseline is for a different vehicle or target")
    return ReviewResult(path, doc, digest_check.passed, tuple(checks), diff, tuple(notes))


def _valid_approval_bytes(path: Path) -> bytes | None:
    """The bytes of the approval file at ``path`` when it is a whole, valid approval."""
    try:
        read_approval(path)
        return read_bounded(path, max_bytes=1 << 20)
    except EpecError:
        return None


def stale_approval_note(path: Path, doc: UplinkDocument) -> str | None:
    """A note when the approval beside the uplink approves other bytes than the uplink now
    holds (the uplink was rewritten after its approval)."""
    approval = approval_path_for(path)
    if not approval.exists():
        return None
    try:
        approved = read_approval(approval)
    except EpecError as exc:
        return f"approval {approval.name} is not valid ({exc.reason})"
    if approved.uplink_digest != doc.digest:
        return (f"approval {approval.name} is STALE: it approved {approved.uplink_digest[:19]}…"
                f", the uplink is now {doc.digest[:19]}… (rewritten after approval)")
    return None


@dataclass(frozen=True)
class Approval:
    """A written and recorded approval."""

    path: Path
    digest: str
    reviewer: str
    approved_utc: str
    history_path: Path


def utc_now() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def approval_refusal(result: ReviewResult, reviewer: str) -> str | None:
    """Why ``reviewer`` may not approve the reviewed uplink, or None: a check failed, or
    the reviewer is the person who prepared it (``prepared_by``; two people for every
    command, SPEC §5), or the file does not say who prepared it."""
    if not result.passed or result.document is None:
        return "checks failed: " + (", ".join(c.name for c in result.failed) or "digest")
    prepared_by = result.document.prepared_by
    if prepared_by is None:
        return ("the uplink does not say who prepared it (no prepared_by): two people per "
                "command cannot be checked")
    if same_person(prepared_by, reviewer):   # look-alikes too (epec_ground.identity)
        return (f"{identity_name(reviewer)} prepared this command (prepared_by); another "
                "person must approve it (two people per command)")
    return None


def approve(result: ReviewResult, reviewer: str, history: History,
            approved_utc: str | None = None, *, config_sha256: str | None = None) -> Approval:
    """Write ``<uplink>.approval.yaml`` and record the approval (and the uplink) in the
    history. Only for a review that passed, by another person than the one who prepared
    the command: raises ``InputError`` otherwise (:func:`approval_refusal`), and
    ``LedgerRefusal`` when the command's state does not allow it (SPEC §5).
    ``config_sha256``: the configuration the review judged under (recorded with it).

    The file is written first (atomically); when the history cannot record it the file is
    removed again, so an approval exists in both places or in neither."""
    reviewer = identity_name(reviewer, what="reviewer name")   # recorded as compared
    refusal = approval_refusal(result, reviewer)
    if refusal is not None:
        raise InputError(f"approval refused: {refusal}", path=result.path)
    doc = result.document
    approved_utc = approved_utc or utc_now()
    previous = _valid_approval_bytes(approval_path_for(result.path))
    if previous is not None:                    # only a newer valid approval replaces one
        earlier = read_approval(approval_path_for(result.path))
        if earlier.uplink_digest == doc.digest and earlier.approved_utc > approved_utc:
            raise InputError(f"approval refused: {earlier.reviewer}'s approval of "
                             f"{earlier.approved_utc} is newer than {approved_utc}",
                             path=approval_path_for(result.path))
    approval_path = write_approval(result.path, doc, reviewer, approved_utc)
    try:
        # Approval never inserts an uplink: only one epec-correct recorded can pass review.
        history.record_approval(doc.digest, reviewer, approved_utc,
                                os.path.abspath(approval_path), config_sha256=config_sha256)
    except BaseException:
        # A failed approval never costs the valid one it was replacing (issue 13).
        if previous is None:
            approval_path.unlink(missing_ok=True)
        else:
            atomic_write_bytes(approval_path, previous)
        raise
    return Approval(approval_path, doc.digest, reviewer, approved_utc, history.path)


__all__ = ["Approval", "CheckChange", "CommandDiff", "ReviewResult", "approval_path_for",
           "approval_refusal", "approve", "check_changes", "command_checks", "diff_commands",
           "review_uplink"]
