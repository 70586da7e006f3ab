"""The pipeline's result types: what stage 1 measured, what stage 2 decided and wrote.

``report/html.py`` and the CLIs read these types; :meth:`Observation.record` is the one
mapping of an observation to its history row.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from epec_ground.calibration.digests import camera_sha256
from epec_ground.downlink.product import Problem
from epec_ground.downlink.targets import Target, TargetSet
from epec_ground.epec import Command, Measurement, Verification
from epec_ground.errors import shown_text
from epec_ground.history.records import ObservationRecord, VerificationRecord, record_of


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
    """Everything ``measure_sol`` found in one downlink directory."""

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
    #: The ``--out`` folder (or ``./epec-out``) ``out_dir`` lies under: no folder from it
    #: down to ``out_dir`` may be a symbolic link.
    out_root: str | None = None


def detection_value(detection: Any, name: str) -> Any:
    """A detection's ``score`` / ``contrast`` (None without a detection)."""
    return None if detection is None else getattr(detection, name, None)


@dataclass(frozen=True, eq=False)
class Observation:
    """A measurement with its final status: target, every check, verification."""

    pair: PairResult
    measurement: Measurement
    target_id: str | None
    verification: Verification | None
    verification_problem: str | None
    #: the earlier corrections its vicinity check compared it with (a command made through
    #: a calibration compares its own correction with them again)
    neighbours: tuple = ()

    @property
    def accepted(self) -> bool:
        return self.measurement.accepted

    @property
    def status(self) -> str:
        return "accepted" if self.accepted else "rejected"

    def record(self, source_dir: str) -> ObservationRecord:
        """The history row: every field named like a ``Measurement`` attribute comes from
        it; the others are named here."""
        m = self.measurement
        return record_of(
            ObservationRecord, m, target_id=self.target_id, status=self.status,
            score_left=detection_value(m.detection_left, "score"),
            score_right=detection_value(m.detection_right, "score"),
            contrast_left=detection_value(m.detection_left, "contrast"),
            contrast_right=detection_value(m.detection_right, "contrast"),
            left_sigma_px=detection_value(m.detection_left, "sigma_px"),
            right_sigma_px=detection_value(m.detection_right, "sigma_px"),
            left_camera_sha256=camera_sha256(self.pair.left_model),
            right_camera_sha256=camera_sha256(self.pair.right_model),
            source_dir=source_dir)

    def camera_models(self) -> dict[str, dict]:
        """The pair's nominal camera models by digest (kept in the history once each)."""
        return {camera_sha256(m): m.to_dict()
                for m in (self.pair.left_model, self.pair.right_model)}


def verification_record(v: Verification) -> VerificationRecord:
    """The history row of a verification (its fields are the ``Verification``'s)."""
    return record_of(VerificationRecord, v)


@dataclass(frozen=True, eq=False)
class TargetOutcome:
    """What became of one designated target."""

    target: Target
    command: Command | None
    uplink_path: str | None
    digest: str | None
    observations: tuple[str, ...]      # product ids of the pairs associated with it
    reasons: tuple[str, ...]
    #: The final error a verification pair measured at the executed command (paper Table
    #: IV), and whether the uplink is a re-correction (that error above the threshold).
    verified_final_error_m: float | None = None
    recorrection: bool = False

    @property
    def verified(self) -> bool:
        """Verified within ``verification.recorrect_threshold_m``: nothing more to command."""
        return (self.verified_final_error_m is not None and not self.recorrection
                and self.command is None)

    @property
    def status(self) -> str:
        if self.uplink_path is not None:
            return "recorrection" if self.recorrection else "uplink"
        if self.command is not None:
            return "rejected"
        if self.verified:
            return "verified"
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
    notes: tuple[str, ...] = ()      # SolContext.notes: reprocessing, calibration warnings

    @property
    def exit_code(self) -> int:
        """0 when every observation was accepted and every target got an uplink (SPEC §4)."""
        ok = (not self.problems and all(o.accepted for o in self.observations)
              and all(t.uplink_path is not None or t.verified for t in self.targets))
        return 0 if ok else 1

    def messages(self) -> list[str]:
        """One line per thing a person must look at: unreadable or unpaired products,
        rejected observations, targets left without a command."""
        lines = [*self.notes, *(str(p) for p in self.problems)]
        for o in self.observations:
            if not o.accepted:
                m = o.measurement
                lines.append(f"{o.pair.left_path}: observation {m.left_product_id}/"
                             f"{m.right_product_id} rejected: {'; '.join(m.reasons)}")
            if o.verification_problem:
                lines.append(f"{o.pair.left_path}: {o.verification_problem}")
        for t in self.targets:
            if t.uplink_path is None and not t.verified:
                lines.append(f"{self.vehicle} sol {self.sol} target {t.target.id}: no uplink: "
                             f"{'; '.join(t.reasons)}")
            elif t.recorrection:
                lines.append(f"{self.vehicle} sol {self.sol} target {t.target.id}: "
                             f"{t.reasons[0]}: re-correction uplink {t.uplink_path}")
        lines.extend(self.hardware_change_lines())
        return [shown_text(line) for line in lines]   # a name never splits a line

    def hardware_change_lines(self) -> list[str]:
        """One sol-level line per calibration a fresh detection disagreed with
        (``calibration_consistency`` failed): the hardware may have changed since it."""
        failed: dict[str, list[str]] = {}
        for t in self.targets:
            for c in () if t.command is None else t.command.checks:
                if c.name == "calibration_consistency" and c.passed is False:
                    cal = c.detail.rsplit("calibration ", 1)[-1] if c.detail else "?"
                    failed.setdefault(cal, []).append(f"{t.target.id} ({c.reason()})")
        return [f"{self.vehicle} sol {self.sol}: hardware may have changed since calibration "
                f"{cal}: a fresh detection disagrees with its prediction for "
                + "; ".join(targets) for cal, targets in failed.items()]
