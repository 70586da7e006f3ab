"""Review's checks from the uplink file itself and the arm model (SPEC §5).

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
``file_name``
    Only when the file is named as the uplink of another command.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from epec_ground.checks import (
    Check,
    check_correction_magnitude,
    check_ik_consistency,
    check_joint_limits,
)
from epec_ground.config import EpecConfig
from epec_ground.uplink import UplinkDocument

COMMAND_POINT_TOLERANCE_M = 1e-9


def vec(values: Sequence[float]) -> np.ndarray:
    """A flat float array of a file's vector."""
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
    expected = vec(doc.designated_position_m) + vec(doc.correction.correction_m)
    error_m = float(np.linalg.norm(vec(doc.command.position_m) - expected))
    passed = math.isfinite(error_m) and error_m <= COMMAND_POINT_TOLERANCE_M
    detail = "" if passed else (
        "position_m is not designated_position_m + correction_m")
    return Check("command_point", passed, error_m, COMMAND_POINT_TOLERANCE_M, detail)


def check_tool_pose(doc: UplinkDocument, arm: Any, config: EpecConfig) -> Check:
    """``ik_consistency`` of the uplinked joints, or a failed ``tool`` check when the arm
    has no such tool."""
    if doc.tool not in arm.tool_names:
        return Check("tool", False, None, None,
                     f"arm {arm.name} has no tool {doc.tool!r} "
                     f"(tools: {', '.join(arm.tool_names)})")
    return check_ik_consistency(arm, doc.command.joints_rad, doc.command.position_m,
                                doc.command.approach, doc.tool, doc.command.gravity,
                                config.checks)


def file_checks(doc: UplinkDocument, arm: Any, config: EpecConfig) -> list[Check]:
    """The checks re-derived from the file and the arm model alone, in review order."""
    return [check_recorded(doc), check_command_point(doc), check_tool_pose(doc, arm, config),
            check_joint_limits(arm, doc.command.joints_rad),
            # of the uplinked correction, with a calibration too (issue 29)
            check_correction_magnitude(doc.correction.correction_m, config.checks)]


__all__ = ["COMMAND_POINT_TOLERANCE_M", "check_command_point", "check_file_name",
           "check_recorded", "check_tool_pose", "file_checks", "vec"]
