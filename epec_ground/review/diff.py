"""The reviewed command against a baseline (SPEC §5): ``--against`` another uplink file, or
the latest approved command of an earlier sol designated near the same point, from the
history. Joint deltas, Cartesian and correction changes, and the checks whose outcome
changed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from epec_ground.base.errors import EpecError
from epec_ground.history import History, UplinkRecord
from epec_ground.review.file import vec
from epec_ground.uplink import UplinkDocument, read_approval, read_uplink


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


def _angle_between_rad(a: Sequence[float], b: Sequence[float]) -> float:
    a_unit, b_unit = vec(a) / np.linalg.norm(a), vec(b) / np.linalg.norm(b)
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
    position_delta = vec(doc.command.position_m) - vec(position_b)
    designated_delta = vec(doc.designated_position_m) - vec(baseline.designated_position_m)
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


def history_baseline(doc: UplinkDocument, history: History, radius_m: float
                      ) -> tuple[CommandDiff | None, str | None]:
    """The default baseline (SPEC §5): the latest approved command of an earlier sol whose
    designated point is within ``radius_m`` (the vicinity radius) of this one's, never a
    later sol and never another place that merely shares the target id."""
    here = vec(doc.designated_position_m)
    near = [r for r in history.approved_before(doc.vehicle, before_sol=doc.sol)
            if r.digest != doc.digest
            and float(np.linalg.norm(vec(r.designated_position_m) - here)) <= radius_m]
    if not near:
        return None, (f"no baseline: no approved command of an earlier sol designated within "
                      f"{radius_m:g} m (checks.vicinity_radius_m) of this one")
    record = near[0]
    label = f"latest earlier approved near this point: {record.target_id} of sol {record.sol}"
    earlier, note = approved_file(record, history)
    return diff_commands(doc, record, label, None if earlier is None else str(earlier[0]),
                         None if earlier is None else earlier[1].checks), note


def approved_file(record: UplinkRecord, history: History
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


__all__ = ["CheckChange", "CommandDiff", "approved_file", "check_changes", "diff_commands",
           "history_baseline"]
