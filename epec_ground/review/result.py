"""What a review of one uplink found (SPEC §5), and what ``epec-review`` concludes from it.

:class:`ReviewResult` holds the checks, the diff and the notes; :func:`~.run.review_command`
adds what the command's life says (its state in the command ledger, the configuration it
was judged under, an approval written or refused). The verdict (:attr:`ReviewResult.go`,
:attr:`ReviewResult.exit_code`), the policy without a history
(:meth:`ReviewResult.without_history`) and the JSON (:meth:`ReviewResult.to_dict`) live
here, so that ``cli/review.py`` only parses, calls and prints.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from epec_ground.checks import Check, check_unit
from epec_ground.review.approval import Approval
from epec_ground.review.diff import CommandDiff
from epec_ground.uplink import UplinkDocument


@dataclass(frozen=True)
class ReviewResult:
    """Everything ``epec-review`` shows about one uplink file."""

    path: Path
    document: UplinkDocument | None      # None when a tampered file cannot even be parsed
    digest_intact: bool
    checks: tuple[Check, ...]
    diff: CommandDiff | None
    notes: tuple[str, ...] = field(default=())
    #: The command ledger's state of the command and its successor (``history.ledger``),
    #: None when the history does not record it (or none is given).
    state: str | None = None
    superseded_by: str | None = None
    #: The configuration judged under and the mission's (``epec_ground.mission``).
    config_sha256: str | None = None
    mission_config_sha256: str | None = None
    approval: Approval | None = None
    approval_refused: str | None = None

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

    @property
    def current(self) -> bool:
        """Not superseded or revoked in the command ledger (a command the ledger does not
        record is judged by its checks alone)."""
        from epec_ground.history.ledger import CURRENT

        return self.state is None or self.state in CURRENT

    @property
    def ledger_state(self) -> str:
        """What the command ledger records of the command, as a note and the verdict say
        it: ``"the command ledger records it as <state>[, superseded by <digest>]"``."""
        return (f"the command ledger records it as {self.state}"
                + (f", superseded by {self.superseded_by}" if self.superseded_by else ""))

    @property
    def go(self) -> bool:
        """The verdict: every check passed, the command is current, and an approval asked
        for was not refused."""
        return self.passed and self.current and not self.approval_refused

    @property
    def exit_code(self) -> int:
        """``epec-review``'s exit status for this file: 0 GO, 1 otherwise."""
        return 0 if self.go else 1

    def with_note(self, note: str) -> ReviewResult:
        """The same result with ``note`` first among its notes."""
        return dataclasses.replace(self, notes=(note, *self.notes))

    def without_history(self, history: str) -> ReviewResult:
        """A command is not GO on the strength of a check that could not run: without the
        mission history (``history``, as messages name it) the vicinity check (paper §6)
        fails, and the note says why."""
        checks = tuple(
            Check(c.name, False, None, c.limit, f"history {history} not found: earlier "
                                                 "corrections not compared")
            if c.name == "vicinity" else c for c in self.checks)
        result = dataclasses.replace(self, checks=checks)
        return result.with_note(f"history {history} not found: no vicinity comparison and "
                                "no last-approved baseline (epec-correct writes the history; "
                                "pass --history)")

    def to_dict(self) -> dict[str, Any]:
        """The review as ``epec-review --json`` prints it: each check with its unit (SPEC
        §1), the ledger state, the configurations and the approval. ``passed``: every check
        passed and the command is current (a superseded or revoked command never passes);
        ``go``: that, and no approval asked for was refused (the exit status)."""
        doc = self.document
        approval = self.approval
        return {
            "uplink": str(self.path),
            "digest": None if doc is None else doc.digest,
            "digest_intact": self.digest_intact,
            "vehicle": None if doc is None else doc.vehicle,
            "sol": None if doc is None else doc.sol,
            "target_id": None if doc is None else doc.target_id,
            "passed": self.passed and self.current,
            "go": self.go,
            "checks": [{**c.to_dict(), "unit": check_unit(c.name)} for c in self.checks],
            "failed": [c.name for c in self.failed],
            "diff": None if self.diff is None else self.diff.to_dict(),
            "notes": list(self.notes),
            "state": self.state,
            "superseded_by": self.superseded_by,
            "config_sha256": self.config_sha256,
            "mission_config_sha256": self.mission_config_sha256,
            "approval": None if approval is None else {
                "path": str(approval.path), "digest": approval.digest,
                "reviewer": approval.reviewer, "approved_utc": approval.approved_utc,
                "history": str(approval.history_path)},
            "approval_refused": self.approval_refused,
        }


__all__ = ["ReviewResult"]
