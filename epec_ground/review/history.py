"""Review's checks from the mission history: an uplink re-derived from what ``epec-correct``
recorded, never from the file alone (issue 13): a file rewritten with the tool's own writer
has a valid digest, so the digest proves only that the bytes are whole, not that the command
is the one computed.

``issued``
    The history records this digest as an uplink ``epec-correct`` wrote, for the file's
    vehicle, sol and target, with the same command, designated point and correction.
``observation``
    The correction is the one of the recorded observation it names (the stereo pair of that
    sol, accepted, both detections present, ray gap within ``checks.max_ray_gap_m``,
    |correction| within ``checks.max_correction_m``), to 1 nm; a calibrated command's
    correction is re-derived from that observation by ``calibration.correction``.
``designated_point``
    The designated point and approach are the target's in the targets file whose SHA-256 the
    uplink's provenance records, read again from the recorded downlink folder.
``gravity``
    ``command.gravity`` is the GRAVITY vector of the recorded products' labels (read again,
    their SHA-256 checked) when sag compensation is on, and absent when it is off.
``joint_branch``
    The joints are the inverse-kinematics branch nearest the joints the arm was imaged at
    (the seed ``epec-correct`` used, paper §3.1), not another branch reaching the same pose.

``history_chain``
    The tamper-evident chain of every sol the review read (:func:`check_history_chain`).

Each is a ``checks.Check``; a check that cannot run (no history, the downlink gone) fails:
a command is never GO on what could not be re-derived.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from epec_ground.base.errors import EpecError
from epec_ground.base.units import mm
from epec_ground.checks import Check
from epec_ground.config import EpecConfig

#: Recorded and re-derived values agree to this (they are the same doubles when honest).
SAME_M = 1e-9
SAME_RAD = 1e-6


def _gap(a: Sequence[float] | None, b: Sequence[float] | None) -> float:
    if a is None or b is None:
        return 0.0 if a is None and b is None else float("inf")
    return float(np.max(np.abs(np.asarray(a, float) - np.asarray(b, float))))


def recorded_uplink(doc: Any, history: Any) -> tuple[Any, Check]:
    """The history's record of ``doc`` (or None) and the ``issued`` check."""
    if history is None:
        return None, Check("issued", False, None, None,
                           "no history: cannot confirm epec-correct issued this command")
    record = history.uplink(doc.digest)
    if record is None:
        return None, Check("issued", False, None, None,
                           f"digest {doc.digest[:19]}… is not an uplink epec-correct recorded "
                           "in the history: written or rewritten by something else")
    wrong = [name for name, mine, theirs in (
        ("vehicle", doc.vehicle, record.vehicle), ("sol", int(doc.sol), int(record.sol)),
        ("target", doc.target_id, record.target_id), ("tool", doc.tool, record.tool),
        ("source", doc.correction.source, record.source)) if mine != theirs]
    wrong += [name for name, mine, theirs in (
        ("joints", doc.command.joints_rad, record.joints_rad),
        ("command point", doc.command.position_m, record.position_m),
        ("approach", doc.command.approach, record.approach),
        ("designated point", doc.designated_position_m, record.designated_position_m),
        ("correction", doc.correction.correction_m, record.correction_m))
        if _gap(mine, theirs) > 0.0]
    if wrong:
        return record, Check("issued", False, None, None,
                             "the history records this digest with another "
                             + ", ".join(wrong))
    if history.uplink_state(doc.digest) == "pending" and not _whole_at(record.path, doc.digest):
        return record, Check("issued", False, None, None,
                             "the history records it as pending: epec-correct did not finish "
                             "writing it (rerun epec-correct on the sol)")
    return record, Check("issued", True, None, None,
                         f"recorded by epec-correct for {record.vehicle} sol {record.sol} "
                         f"{record.target_id}")


def _whole_at(path_text: str, digest: str) -> bool:
    """Whether the recorded path holds the uplink with ``digest`` (a pending record whose
    file is whole is as good as written: the next write reconciles it)."""
    from epec_ground.uplink import read_uplink

    try:
        return read_uplink(os.fsdecode(path_text.encode("utf-8"))).digest == digest
    except EpecError:
        return False


def recorded_observation(doc: Any, history: Any) -> Any:
    """The history's observation the uplink's correction was measured from, or None."""
    ids = tuple(doc.correction.observations)
    if history is None or doc.correction.source != "fresh" or len(ids) != 2:
        return None
    for record in history.observations(doc.vehicle, from_sol=doc.sol, to_sol=doc.sol):
        if (record.left_product_id, record.right_product_id) == ids:
            return record
    return None


def check_observation(doc: Any, observation: Any, config: EpecConfig) -> Check:
    """The correction against the recorded observation (ray gap, detections, magnitude)."""
    if doc.correction.source != "fresh":
        return Check("observation", None, None, None,
                     f"correction from the {doc.correction.source}, not one observation")
    if observation is None:
        return Check("observation", False, None, None,
                     "the observation it names ("
                     + "/".join(doc.correction.observations)
                     + f") is not recorded for {doc.vehicle} sol {doc.sol}")
    cfg = config.checks
    problems = []
    if observation.status != "accepted":
        problems.append(f"recorded as {observation.status}")
    if observation.left_px is None or observation.right_px is None:
        problems.append("a detection is missing")
    gap = observation.ray_gap_m
    if gap is None or not gap <= cfg.max_ray_gap_m:
        problems.append(f"ray gap {mm(gap, 3)} over {mm(cfg.max_ray_gap_m, None)}")
    correction = observation.correction_m
    if correction is None:
        problems.append("no correction recorded")
    elif doc.calibration is None:
        if float(np.linalg.norm(correction)) > cfg.max_correction_m:
            problems.append(f"|correction| {mm(float(np.linalg.norm(correction)))} over "
                            f"{mm(cfg.max_correction_m, None)}")
        off = _gap(correction, doc.correction.correction_m)
        if off > SAME_M:
            problems.append(f"the file's correction is {off * 1000:.3f} mm off the recorded one")
    # With a calibration the file's correction is the calibrated one, not the observation's
    # nominal one: ``check_calibration`` re-derives it from this observation (issue 15).
    calibrated = "" if doc.calibration is None else (
        "; its correction re-derived through the calibration (calibration check)")
    return Check("observation", not problems, gap, cfg.max_ray_gap_m,
                 "; ".join(problems) or "correction, ray gap and detections as recorded"
                 + calibrated)


def is_product_input(path_text: str) -> bool:
    """Whether a provenance input names an image product: a PDS3 EDR or a lab image."""
    from epec_ground.downlink.lab import LAB_IMAGE_SUFFIXES

    return path_text.upper().endswith(".IMG") or path_text.lower().endswith(LAB_IMAGE_SUFFIXES)


def provenance_files(doc: Any, observation: Any, predicate) -> list[tuple[Path, str]]:
    """(path on disk, recorded sha256) of the provenance inputs ``predicate`` selects, found
    by content (``archive.py``): by sha256 under the archive roots (``--downlink-root``,
    ``EPEC_ARCHIVE``), then in the recorded downlink folder, or, for a file recorded by its
    absolute path (outside the downlink folder, ``epec-correct --targets``), there. An
    input found nowhere is given at the last place looked (``missing_reason`` says where
    it was looked for)."""
    from epec_ground.archive import active

    if observation is None:
        return []
    archive = active()
    found = []
    for item in doc.provenance.inputs:
        if predicate(item.path):
            recorded, candidates = _candidates(observation, item.path)
            path = archive.find(recorded.name, item.sha256, candidates)
            found.append((candidates[-1] if path is None else path, item.sha256))
    return found


def _candidates(observation: Any, recorded_text: str) -> tuple[Path, list[Path]]:
    """The recorded path, and where an input is looked for outside the archive roots."""
    # The history holds text; under LC_ALL=C the file system wants Python's escaped bytes.
    folder = Path(os.fsdecode(observation.source_dir.encode("utf-8")))
    recorded = Path(os.fsdecode(recorded_text.encode("utf-8")))
    candidates = [folder / recorded.name]
    if recorded.is_absolute():
        candidates.append(recorded)
    return recorded, candidates


def missing_reason(what: str, doc: Any, observation: Any, path: Path, sha256: str) -> str:
    """Why the input ``path`` (as :func:`provenance_files` gave it) is unusable: found
    nowhere (naming where it was looked for), or not the recorded bytes."""
    from epec_ground.archive import active

    item = next((i for i in doc.provenance.inputs if i.sha256 == sha256), None)
    if item is None or observation is None:
        return f"{what} {path} is gone or no longer the one recorded (sha256)"
    recorded, candidates = _candidates(observation, item.path)
    return active().not_found(what, recorded.name, sha256, candidates)


def _same_file(path: Path, sha256: str) -> bool:
    """Whether ``path`` holds the input of digest ``sha256`` now (a lab image: with its
    sidecar, ``archive.content_sha256``)."""
    from epec_ground.archive import content_sha256

    return content_sha256(path) == sha256


def check_designated_point(doc: Any, observation: Any) -> Check:
    """The designated point and approach against the recorded targets file."""
    from epec_ground.downlink.targets import load_targets

    targets = provenance_files(doc, observation, lambda p: not p.upper().endswith(".IMG")
                          and p.lower().endswith((".yaml", ".yml")))
    if not targets:
        return Check("designated_point", False, None, None,
                     "no recorded targets file to re-derive the designated point from")
    path, sha = targets[0]
    if not _same_file(path, sha):
        return Check("designated_point", False, None, None,
                     missing_reason("targets file", doc, observation, path, sha))
    try:
        target = next((t for t in load_targets(path).targets if t.id == doc.target_id), None)
    except EpecError as exc:
        return Check("designated_point", False, None, None, exc.reason)
    if target is None:
        return Check("designated_point", False, None, None,
                     f"the recorded targets file has no target {doc.target_id}")
    off = _gap(target.position_m, doc.designated_position_m)
    turned = _gap(np.asarray(target.approach) / np.linalg.norm(target.approach),
                  doc.command.approach)
    passed = off <= SAME_M and turned <= 1e-9 and target.tool == doc.tool
    return Check("designated_point", passed, off, SAME_M,
                 "as in the recorded targets file" if passed else
                 f"the file's target is {off * 1000:.1f} mm from the recorded one"
                 + (", approach or tool differs" if off <= SAME_M else ""))


def check_gravity(doc: Any, observation: Any, config: EpecConfig) -> Check:
    """``command.gravity`` against the recorded products' GRAVITY labels."""
    from epec_ground.downlink.scan import read_product

    products = provenance_files(doc, observation, is_product_input)
    if doc.correction.source != "fresh":
        return Check("gravity", None, None, None, "not from one observation")
    if not products:
        return Check("gravity", False, None, None,
                     "no recorded products to re-derive the gravity sag from")
    path, sha = products[0]
    if not _same_file(path, sha):
        return Check("gravity", False, None, None,
                     missing_reason("product", doc, observation, path, sha))
    try:
        labelled = read_product(path).gravity
    except EpecError as exc:
        return Check("gravity", False, None, None, exc.reason)
    expected = (None if labelled is None or not config.correction.use_gravity_sag
                else tuple(float(g) for g in labelled))
    off = _gap(expected, doc.command.gravity)
    passed = off <= SAME_M
    return Check("gravity", passed, None, None,
                 "as the products' labels say" if passed else
                 ("gravity sag dropped from the command" if doc.command.gravity is None else
                  "command.gravity is not the products' GRAVITY label"))


def check_joint_branch(doc: Any, observation: Any, arm: Any) -> Check:
    """The joints are the IK branch nearest the imaged joints."""
    from epec_ground.base.errors import UnreachableError

    if doc.correction.source != "fresh":
        return Check("joint_branch", None, None, None, "not from one observation")
    if observation is None or doc.tool not in arm.tool_names:
        return Check("joint_branch", False, None, None,
                     "no recorded imaged joints to re-derive the branch from")
    imaged = np.asarray(observation.joints_rad, float)
    try:
        branches = arm.inverse_all(doc.command.position_m, doc.command.approach,
                                   tool=doc.tool, seed=imaged, gravity=doc.command.gravity)
    except UnreachableError as exc:
        return Check("joint_branch", False, None, None, exc.reason)
    joints = np.asarray(doc.command.joints_rad, float)
    step_rad = float(np.max(np.abs(joints - imaged)))
    if len(branches) == 0:
        return Check("joint_branch", False, step_rad, None, "no branch reaches the command")
    off = float(np.max(np.abs(branches[0] - joints)))
    passed = off <= SAME_RAD
    return Check("joint_branch", passed, step_rad, None,
                 "the branch nearest the imaged joints" if passed else
                 f"another IK branch than the one nearest the imaged joints (off by "
                 f"{np.degrees(off):.1f}°)")


def check_history_chain(doc: Any, history: Any, neighbours: Sequence[Any],
                        before_sol: int | None = None) -> Check:
    """The hash chain (``history/chain.py``) for what this review relies on: the uplink's
    own sol and every sol the vicinity query read (each earlier sol of the vehicle, before
    ``before_sol``, default the uplink's), not only those of the neighbours that came back:
    a neighbour deleted from the history is a sol whose rows changed (issue 26)."""
    if history is None:
        return Check("history_chain", False, None, None, "no history to verify")
    before = int(doc.sol if before_sol is None else before_sol)
    sols = {(doc.vehicle, int(doc.sol))} | {(doc.vehicle, int(n.sol)) for n in neighbours}
    sols |= history.sols_between(doc.vehicle, to_sol=before - 1)
    problems, summary = history.verify_chain(sols)
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        return Check("history_chain", False, float(len(problems)), 0.0, problems[0] + more)
    signed = ", HMAC verified" if summary["signed"] else ""
    return Check("history_chain", True, 0.0, 0.0,
                 f"{len(sols)} sol(s) as recorded, {summary['entries']} links{signed}")


def sol_observation(doc: Any, history: Any) -> Any:
    """Any observation the history records for the uplink's vehicle and sol (its
    ``source_dir`` is the sol's downlink folder), or None."""
    if history is None:
        return None
    return next(iter(history.observations(doc.vehicle, from_sol=doc.sol, to_sol=doc.sol)),
                None)


def issued_checks(doc: Any, history: Any, arm: Any, config: EpecConfig) -> list[Check]:
    """Every re-derivation above, in order. A command from the history or a calibration
    has no observation of its own: its targets file is looked for in the sol's downlink
    folder (that of any observation recorded for the sol)."""
    _record, issued = recorded_uplink(doc, history)
    observation = recorded_observation(doc, history)
    in_folder = observation if observation is not None else sol_observation(doc, history)
    return [issued, check_observation(doc, observation, config),
            check_designated_point(doc, in_folder), check_gravity(doc, observation, config),
            check_joint_branch(doc, observation, arm)]
