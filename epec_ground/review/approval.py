"""Approving a reviewed uplink (SPEC §5): ``<uplink>.approval.yaml`` written and the approval
recorded in the history, by another person than the one who prepared the command; and the
note when the approval beside an uplink approves other bytes than it now holds.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING

from epec_ground.base.errors import EpecError, InputError
from epec_ground.base.fileio import atomic_write_bytes, read_bounded
from epec_ground.base.identity import identity_name, same_person
from epec_ground.history import History
from epec_ground.uplink import UplinkDocument, approval_path_for, read_approval, write_approval

if TYPE_CHECKING:
    from epec_ground.review.result import ReviewResult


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
    if same_person(prepared_by, reviewer):   # look-alikes too (epec_ground.base.identity)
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


__all__ = ["Approval", "approval_path_for", "approval_refusal", "approve",
           "stale_approval_note", "utc_now"]
