"""The pipeline's result types: what stage 1 measured, what stage 2 decided and wrote.

``report/html.py`` and the CLIs read these types; :meth:`Observation.record` is the one
mapping of an observation to its history row.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from epec_ground.base.errors import shown_text
from epec_ground.calibration.correction import CONTRADICTED
from epec_ground.calibration.file_format import CAMERA_CHANGED
from epec_ground.calibration.nominal_digests import camera_sha256
from epec_ground.downlink.product import Problem
from epec_ground.downlink.targets import Target, TargetSet
from epec_ground.epec import Command, Measurement, Verification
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
    #: the camera units (left, right) that took the images (INSTRUMENT_SERIAL_NUMBER)
    serial_numbers: tuple[str | None, str | None] = (None, None)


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


#: Checks that judge a correction as a command (paper §6), not the detection: a pair that
#: fails only these still measures the final error of the command it imaged (Table IV).
COMMAND_SIDE_CHECKS = frozenset({"correction_magnitude", "vicinity", "calibration_consistency"})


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

    @property
    def verifies(self) -> bool:
        """It measured the final error of an earlier command (paper Table IV): accepted, or
        rejected only by checks that judge its correction as a command
        (:data:`COMMAND_SIDE_CHECKS`, e.g. a calibrated command verified without
        ``--calibration``, whose nominal correction exceeds the magnitude limit)."""
        return self.verification is not None and (self.accepted or (
            self.measurement.correction_m is not None
            and {c.name for c in self.measurement.checks if c.passed is False}
            <= COMMAND_SIDE_CHECKS))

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
            left_serial_number=self.pair.serial_numbers[0],
            right_serial_number=self.pair.serial_numbers[1],
            source_dir=source_dir)

    def camera_models(self) -> dict[str, dict]:
        """The pair's nominal camera models by digest (kept in the history once each)."""
        return {camera_sha256(m): m.to_dict()
                for m in (self.pair.left_model, self.pair.right_model)}


def _hardware_kind(reason: str) -> str:
    """What a failed ``calibration_consistency`` says of the hardware: ``camera`` (a pair
    of the sol was taken by another camera unit or carries another camera model), ``alone``
    (the sol's pairs stopped a command from the calibration alone), ``fresh`` (its
    detection disagrees)."""
    if CAMERA_CHANGED in reason:        # the labels say so: fresh or alone alike
        return "camera"
    return "alone" if CONTRADICTED in reason else "fresh"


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
    #: ``verification.recorrect_threshold_m`` the sol was judged with (None: not judged).
    recorrect_threshold_m: float | None = None
    #: What the command ledger did (commands superseded, approvals voided: SPEC §5).
    ledger_lines: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()      # SolContext.notes: reprocessing, calibration warnings
    #: ``(calibration id, SolConsistency)``: the sol-level consistency tests that ran
    #: (``SolDecision.calibration_tests``).
    calibration_tests: tuple = ()

    @property
    def exit_code(self) -> int:
        """0 when every observation was accepted and every target got an uplink (SPEC §4);
        a pair that only verified a target within the threshold counts as accepted
        (:meth:`verification_only`), a final error above it never gives 0."""
        ok = (not self.problems
              and all(o.accepted or self.verification_only(o) for o in self.observations)
              and all(t.uplink_path is not None or t.verified for t in self.targets)
              and not self.above_threshold())
        return 0 if ok else 1

    def verification_only(self, o: Observation) -> bool:
        """A rejected pair used only to verify a target it found within the threshold:
        nothing is commanded from it, so its command-side checks do not matter (a target
        of the sol by its status, any other, e.g. with ``--monitor``, by the threshold)."""
        if o.accepted or not o.verifies:
            return False
        v = o.verification
        mine = [t for t in self.targets if t.target.id == v.target_id]
        if mine:
            return any(t.verified for t in mine)
        return (self.recorrect_threshold_m is not None
                and v.final_error_norm_m <= self.recorrect_threshold_m)

    def above_threshold(self) -> list[Verification]:
        """Verifications whose final error exceeds ``verification.recorrect_threshold_m``
        (``recorrect_threshold_m``) of targets this sol does not designate (``--monitor``,
        or a target not in its targets file): nothing re-corrects them."""
        if self.recorrect_threshold_m is None:
            return []
        judged = {t.target.id for t in self.targets}    # their own status says it
        return [v for v in self.verifications
                if v.final_error_norm_m > self.recorrect_threshold_m
                and v.target_id not in judged]

    def messages(self) -> list[str]:
        """One line per thing a person must look at: unreadable or unpaired products,
        rejected observations, targets left without a command."""
        from epec_ground.base.units import mm

        lines = [*self.notes, *(str(p) for p in self.problems)]
        for o in self.observations:
            m = o.measurement
            if self.verification_only(o):
                lines.append(f"{o.pair.left_path}: observation {m.left_product_id}/"
                             f"{m.right_product_id} used for verification only (final error "
                             f"{mm(o.verification.final_error_norm_m)}); not a command from "
                             f"it: {'; '.join(m.reasons)}")
            elif not o.accepted:
                lines.append(f"{o.pair.left_path}: observation {m.left_product_id}/"
                             f"{m.right_product_id} rejected: {'; '.join(m.reasons)}")
            if o.verification_problem:
                lines.append(f"{o.pair.left_path}: {o.verification_problem}")
        for v in self.above_threshold():
            lines.append(f"{self.vehicle} sol {self.sol} target {v.target_id}: final error "
                         f"{mm(v.final_error_norm_m)} (command of sol {v.uplink_sol}) is above "
                         f"verification.recorrect_threshold_m "
                         f"{mm(self.recorrect_threshold_m, digits=None)}: it needs a "
                         "re-correction" + (" (--monitor makes no command: rerun without it)"
                                            if self.mode == "monitoring" else ""))
        for t in self.targets:
            if t.uplink_path is None and not t.verified:
                lines.append(f"{self.vehicle} sol {self.sol} target {t.target.id}: no uplink: "
                             f"{'; '.join(t.reasons)}")
            elif t.recorrection:
                lines.append(f"{self.vehicle} sol {self.sol} target {t.target.id}: "
                             f"{t.reasons[0]}: re-correction uplink {t.uplink_path}")
        lines.extend(self.hardware_change_lines())
        return [shown_text(line) for line in lines + list(self.ledger_lines)]

    def hardware_change_lines(self) -> list[str]:
        """One sol-level line per calibration the sol disagreed with: the hardware may have
        changed since it. It leads with the failed sol-level test (the sol's pairs pooled,
        ``SolConsistency.reason``), then names the fresh detections that disagree with the
        prediction on their own (their ``calibration_consistency`` failed)."""
        failed: dict[str, dict[str, list[str]]] = {}   # calibration -> reason -> targets
        for t in self.targets:
            for c in () if t.command is None else t.command.checks:
                if (c.name == "calibration_consistency" and c.passed is False
                        and not (c.detail or "").startswith("(sol-level")):
                    cal = c.detail.rsplit("calibration ", 1)[-1] if c.detail else "?"
                    failed.setdefault(cal, {}).setdefault(c.reason(), []).append(t.target.id)
        sol_level = {cal: test for cal, test in self.calibration_tests if not test.consistent}
        lines = []
        for cal in dict.fromkeys([*sol_level, *failed]):
            parts = []
            if cal in sol_level:
                parts.append(f"{sol_level[cal].reason()}: its calibrated commands of the sol "
                             "are not uplinked")
            if cal in failed:
                def listed(kind, found=failed[cal]):
                    return "; ".join(f"{', '.join(targets)} ({reason})"
                                     for reason, targets in found.items()
                                     if _hardware_kind(reason) == kind)
                parts.append("a fresh detection disagrees with its prediction for "
                             + listed("fresh"))
                parts.append("the sol's labels name another camera than it was fitted on: "
                             "nothing is commanded through it for " + listed("camera"))
                parts.append("the sol's pairs disagree with its prediction: nothing is "
                             "commanded from it alone for " + listed("alone"))
                parts = [part for part in parts if not part.endswith(" for ")]
            lines.append(f"{self.vehicle} sol {self.sol}: hardware may have changed since "
                         f"calibration {cal}: " + "; ".join(parts))
        return lines
