"""Review of one uplink file before it goes out (SPEC §5), under ``epec-review``.

:func:`review_uplink` re-derives everything a person must trust about the command from the
file itself, the arm model and the mission history, and never from what the file claims:
``digest`` (the file's bytes hash to its digest, ``epec_ground.uplink``: any edited byte
fails), then the checks from the file (``review/file.py``), from the history
(``review/history.py``, ``review/vicinity.py``), of the stated uncertainty
(``review/placement.py``) and of the calibration the command was made with
(``review.calibration.check_calibration``), in that order (:func:`command_checks`).

It also compares the command with a baseline (``review/diff.py``: ``--against`` another
file, or the last approved command for the same target in the history).
:func:`review_command` is ``epec-review``'s whole judgement of one file: under the mission's
configuration, without a history, in the command ledger, and approved when asked.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from epec_ground.base.errors import EpecError, InputError, TamperError
from epec_ground.checks import Check
from epec_ground.config import EpecConfig, config_sha256, load_config
from epec_ground.history import History
from epec_ground.review.approval import approval_refusal, approve, stale_approval_note
from epec_ground.review.diff import CommandDiff, diff_commands, history_baseline
from epec_ground.review.file import check_file_name, file_checks
from epec_ground.review.history import issued_checks
from epec_ground.review.placement import rederive_uncertainty
from epec_ground.review.result import ReviewResult
from epec_ground.review.vicinity import vicinity_checks
from epec_ground.uplink import UplinkDocument, read_uplink


def command_checks(doc: UplinkDocument, arm: Any, config: EpecConfig,
                   history: History | None) -> list[Check]:
    """The checks re-derived from the file, the arm model and the history, in order."""
    checks = file_checks(doc, arm, config)
    checks.extend(issued_checks(doc, history, arm, config))
    checks.extend(vicinity_checks(doc, arm, config, history))
    if doc.uncertainty is not None:
        checks.append(rederive_uncertainty(doc, arm, config, history))
    if doc.calibration is not None:
        from epec_ground.review.calibration import check_calibration

        checks.extend(check_calibration(doc, arm, config, history))
    return checks


def _read_checked(path: Path) -> tuple[UplinkDocument | None, Check, list[str]]:
    """The uplink (None when a tampered file does not even parse), its ``digest`` check and
    the note that an edited file's values are what it says now."""
    try:
        doc = read_uplink(path)
        return doc, Check("digest", True, None, None,
                          f"{doc.digest[:19]}… matches the content"), []
    except TamperError as exc:
        digest_check = Check("digest", False, None, None, exc.reason)
    try:
        return (read_uplink(path, verify=False), digest_check,
                ["the values shown are what the edited file says now"])
    except InputError:
        return None, digest_check, []


def _baseline(doc: UplinkDocument, history: History | None, against: str | Path | None,
              config: EpecConfig) -> tuple[CommandDiff | None, list[str]]:
    """The diff against ``against`` or, with a history, the default baseline; its notes."""
    notes = []
    diff = None
    if against is not None:
        try:
            other = read_uplink(against)
        except EpecError as exc:
            raise InputError(f"cannot compare against it: {exc.reason}", path=against) from exc
        diff = diff_commands(doc, other, f"--against {Path(against).name}", str(against),
                             other.checks)
        if other.digest == doc.digest:
            notes.append(f"--against {Path(against).name} is this same command (its digest): "
                         "nothing differs by construction")
    elif history is not None:
        diff, note = history_baseline(doc, history, config.checks.vicinity_radius_m)
        if note:
            notes.append(note)
    if diff is not None and not diff.same_target:
        notes.append("the baseline is for a different vehicle or target")
    return diff, notes


def _config_digests(config: EpecConfig, doc) -> set[str]:
    """The ``config_sha256`` of ``config``, and of ``config`` with the uplink's calibration as
    its ``calibration.path`` (``epec-correct --calibration`` sets it into the configuration
    the command records) unless ``config`` names another calibration: the same mission file
    is not "another configuration"."""
    digests = {config_sha256(config)}
    if doc.calibration is not None and config.calibration.path in (None,
                                                                   doc.calibration.path):
        digests.add(config_sha256(config.model_copy(update={
            "calibration": config.calibration.model_copy(
                update={"path": doc.calibration.path})})))
    return digests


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
    doc, digest_check, notes = _read_checked(path)
    if doc is None:
        return ReviewResult(path, None, False, (digest_check,), None, tuple(notes))
    arm = load_arm(doc.vehicle) if arm is None else load_arm(arm)
    made_with = doc.provenance.config_sha256
    if made_with not in _config_digests(config, doc):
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
    diff, baseline_notes = _baseline(doc, history, against, config)
    return ReviewResult(path, doc, digest_check.passed, tuple(checks), diff,
                        (*notes, *baseline_notes))


def _in_ledger(result: ReviewResult, history: History | None) -> ReviewResult:
    """The result with the command ledger's state of the command; a superseded or revoked
    command is noted NOT CURRENT (never GO)."""
    doc = result.document
    state = None if history is None or doc is None else history.command_state(doc.digest)
    if state is None:
        return result
    result = dataclasses.replace(result, state=state[0], superseded_by=state[1])
    if result.current:
        return result
    return result.with_note(f"NOT CURRENT: {result.ledger_state}: do not uplink")


def _approved(result: ReviewResult, reviewer: str, history: History | None) -> ReviewResult:
    """The result with the approval written and recorded (``approval.approve``), or the
    reason it is refused (a check, the preparer, or the command's state in the ledger)."""
    from epec_ground.history.ledger import ALLOWED_FROM, LedgerRefusal, refusal

    doc = result.document
    refused = approval_refusal(result, reviewer)
    if (refused is None and result.state is not None
            and result.state not in ALLOWED_FROM["approved"]):
        refused = refusal(doc.digest, result.state, result.superseded_by, "approved")
    approval = None
    if refused is None:
        try:
            approval = approve(result, reviewer, history,
                               config_sha256=result.config_sha256)
        except LedgerRefusal as exc:     # another process moved it meanwhile
            refused = str(exc)
    state = (result.state, result.superseded_by)
    if approval is not None and history is not None:    # the state it is left in
        state = history.command_state(doc.digest) or state
    return dataclasses.replace(result, approval=approval, approval_refused=refused,
                               state=state[0], superseded_by=state[1])


def review_command(uplink: str | Path, *, history: History | None, history_label: str,
                   given: Any, mission: Any, against: str | Path | None = None,
                   arm: Any = None, approve: bool = False,
                   reviewer: str | None = None) -> ReviewResult:
    """``epec-review``'s judgement of one uplink file (SPEC §5): reviewed under the
    configuration the mission's limits allow (``mission.judge`` of the ``given`` one),
    without a history by :meth:`ReviewResult.without_history` (``history_label`` names it),
    with its state in the command ledger, and approved by ``reviewer`` when ``approve`` is
    asked and allowed (:attr:`ReviewResult.exit_code` is then the verdict)."""
    from epec_ground.mission import judge

    try:
        made_with = read_uplink(uplink, verify=False).provenance.config_sha256
    except Exception:       # review_uplink says what is wrong with the file
        made_with = None
    judged = judge(given, mission, approve=approve, made_with=made_with, history=history)
    result = review_uplink(uplink, config=judged.config, arm=arm, history=history,
                           against=against)
    for note in reversed(judged.notes):
        result = result.with_note(note)
    if history is None:
        result = result.without_history(history_label)
    result = dataclasses.replace(result, config_sha256=config_sha256(judged.config),
                                 mission_config_sha256=judged.mission_sha256)
    result = _in_ledger(result, history)
    return _approved(result, reviewer, history) if approve else result


__all__ = ["command_checks", "review_command", "review_uplink"]
