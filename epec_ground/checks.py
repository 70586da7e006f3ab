"""Sanity checks on a measurement and on the command made from it (paper §3.2, §3.3, §6).

Each check is a small function returning one :class:`Check` that records what was measured
(``value``) and the limit it was held to (``limit``), so an uplink file and a report can show
why an observation was accepted or rejected. ``epec-correct`` runs all of them;
``epec-review`` reruns the command-side ones on an uplink file.

The paper's closing remark (§6) motivates the two correction checks: "checks on the
correction vector would no doubt need to be implemented to prevent incorrectly detected
fiducials from commanding a large, incorrect motion. Although a simple magnitude check might
be sufficient, comparing correction vector determined online to vectors previously calculated
in the same vicinity would provide a good indication of incorrect corrections."
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from epec_ground.config import ChecksConfig, DetectorConfig


@dataclass(frozen=True)
class Check:
    """One sanity check: its name, the outcome, the measured value and the limit it met.

    ``value`` and ``limit`` are in SI units (metres, radians) or are unitless scores;
    either is ``None`` when the check is a yes/no outcome (e.g. IK reachability).
    ``passed`` is None when the check could not be judged (``n/a``, e.g. too few earlier
    corrections nearby): never a pass, and not a failure either.
    """

    name: str
    passed: bool | None
    value: float | None
    limit: float | None
    detail: str = ""

    def to_dict(self) -> dict[str, Any]:
        """``{"name", "passed", "value", "limit"}`` plus ``"detail"`` when it is not empty."""
        out: dict[str, Any] = {
            "name": self.name,
            "passed": None if self.passed is None else bool(self.passed),
            "value": _finite_or_none(self.value),
            "limit": _finite_or_none(self.limit),
        }
        if self.detail:
            out["detail"] = self.detail
        return out

    def reason(self) -> str:
        """One line saying why the check failed (or passed), for summaries and stderr, in
        the units a person reads (``"correction_magnitude 32.72 mm (limit 30 mm)"``)."""
        if (self.value is None or self.limit is None or not math.isfinite(self.value)
                or not math.isfinite(self.limit)):
            text = self.name
        elif self.name in STATISTICS:   # the statistic and its limit first
            side = "<=" if self.passed else ">"
            text = (f"{self.name} {STATISTICS[self.name]} {self.value:.1f} {side} "
                    f"{self.limit:.1f}")
            if self.detail.startswith("("):
                return f"{text} {self.detail}"
        else:
            text = (f"{self.name} {format_check_quantity(self.name, self.value)} "
                    f"(limit {format_check_quantity(self.name, self.limit)})")
        return f"{text}: {self.detail}" if self.detail else text


def _finite_or_none(x: float | None) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


# --- how a check reads for a person (SPEC §1: mm and degrees only in what people read) -----

_MM = ("mm", 1e3)
_DEG = ("deg", 180.0 / math.pi)
#: Display unit and scale from SI of each check's value and limit; the others are unitless.
DISPLAY_UNITS: dict[str, tuple[str, float]] = {
    "ray_gap": _MM, "correction_magnitude": _MM, "vicinity": _MM, "ik_consistency": _MM,
    "command_point": _MM, "history_fallback": _MM, "joint_limits": _DEG, "joint_step": _DEG,
    "placement_uncertainty": _MM, "calibration": _MM,
    # epec-review's re-derivations (epec_ground/review/history.py): the ray gap of the recorded
    # observation, the designated point's offset, the joint step of the branch
    "observation": _MM, "designated_point": _MM, "joint_branch": _DEG,
}
#: Checks whose value and limit are a test statistic, read as "<name> <statistic> v > l".
STATISTICS: dict[str, str] = {"calibration_consistency": "Mahalanobis²"}
_SI_OF_DISPLAY = {"mm": "m", "deg": "rad"}


def check_unit(name: str) -> str:
    """The SI unit of a check's ``value`` and ``limit`` in machine files (``"m"``,
    ``"rad"``; ``"count"`` for ``recorded_checks``; ``"1"`` for a dimensionless metric)."""
    if name == "recorded_checks":
        return "count"
    display = DISPLAY_UNITS.get(name)
    return "1" if display is None else _SI_OF_DISPLAY[display[0]]


#: Checks that pass when the value is at least the limit (all others: at most the limit).
_AT_LEAST_PREFIXES = ("score_", "contrast_", "joint_limits")


def format_check_quantity(name: str, value: float | None) -> str:
    """A check's value or limit in the unit a person reads (``"24.11 mm"``, ``"1.887"``);
    ``"—"`` when there is none or it is not finite."""
    if value is None or not math.isfinite(float(value)):
        return "—"
    if name == "recorded_checks":
        return f"{int(value)} failed"
    unit, scale = DISPLAY_UNITS.get(name, ("", 1.0))
    return f"{float(value) * scale:.4g} {unit}".strip()


def format_check_limit(name: str, limit: float | None) -> str:
    """A check's limit with the side it holds from (``"≤ 3 mm"``, ``"≥ 0 deg"``), so a
    margin check does not read as a value above its limit."""
    text = format_check_quantity(name, limit)
    if text == "—" or name == "recorded_checks":
        return text
    return ("≥ " if name.startswith(_AT_LEAST_PREFIXES) else "≤ ") + text


def _norm(vector: Sequence[float] | np.ndarray) -> float:
    return float(np.linalg.norm(np.asarray(vector, dtype=float).reshape(3)))


def failed(checks: Sequence[Check]) -> list[Check]:
    """The checks that failed, in order (an ``n/a`` one, ``passed`` None, is not failed)."""
    return [c for c in checks if c.passed is False]


# --- measurement-side checks (paper §3.2, §3.3) ---------------------------------------------


def check_ray_gap(ray_gap_m: float | None, cfg: ChecksConfig) -> Check:
    """Stereo ray gap (paper §3.3, eq. 4): the distance between the two rays' closest points.

    A large gap means the two eyes detected different things; NaN (no intersection) fails."""
    value = float("nan") if ray_gap_m is None else float(ray_gap_m)
    passed = math.isfinite(value) and value <= cfg.max_ray_gap_m
    detail = "" if math.isfinite(value) else "rays could not be triangulated"
    return Check("ray_gap", passed, value, cfg.max_ray_gap_m, detail)


def check_polarity(left: Any, right: Any) -> Check:
    """The same polarity pattern in both eyes (issue 14): the sign of the step across the
    ring's inner and outer edge (``Detection.polarity``) agrees between the two eyes.

    The ring may be brighter or darker than the face (SPEC §1), but it is one object seen
    twice a few degrees apart: a bright ring seen dark in the other eye is something else
    (a pebble, a shadow's edge) in one of them, which the ray gap cannot tell when it lies
    at a consistent depth. The value is the number of edges whose sign differs (limit 0);
    a pattern that is unknown in either eye fails."""
    a = np.asarray(getattr(left, "polarity", (np.nan, np.nan)), dtype=float).reshape(-1)
    b = np.asarray(getattr(right, "polarity", (np.nan, np.nan)), dtype=float).reshape(-1)
    if a.shape != b.shape or not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        return Check("polarity", False, float("nan"), 0.0,
                     "edge polarity unknown in one eye")
    differing = int(np.sum(np.sign(a) != np.sign(b)))
    names = ("inner", "outer")
    detail = "" if not differing else "step sign differs between the eyes at the " + \
        " and ".join(n for n, x, y in zip(names, a, b) if np.sign(x) != np.sign(y)) + " edge"
    return Check("polarity", differing == 0, float(differing), 0.0, detail)


def check_correction_magnitude(correction_m: Sequence[float] | np.ndarray | None,
                               cfg: ChecksConfig) -> Check:
    """|correction| within ``max_correction_m`` (paper §6): a wrong detection must never
    command a large motion."""
    value = float("nan") if correction_m is None else _norm(correction_m)
    passed = math.isfinite(value) and value <= cfg.max_correction_m
    detail = "" if math.isfinite(value) else "no correction vector"
    return Check("correction_magnitude", passed, value, cfg.max_correction_m, detail)


def placement_limit_m(cfg: ChecksConfig, arm: Any = None) -> float | None:
    """The limit of the stated 95 % placement radius: ``cfg.max_placement_p95_m`` when the
    mission set it, else the vehicle's placement requirement (``arm.placement_requirement_m``,
    MER1/MER2 0.01 m, paper §1); None when neither states one."""
    if cfg.max_placement_p95_m is not None:
        return float(cfg.max_placement_p95_m)
    req = getattr(arm, "placement_requirement_m", None)
    return None if req is None else float(req)


def placement_limit_source(cfg: ChecksConfig, arm: Any = None) -> str:
    """Where :func:`placement_limit_m` comes from, for a person: ``"mission limit
    (checks.max_placement_p95_m)"`` or ``"<vehicle> placement requirement"``."""
    if cfg.max_placement_p95_m is not None:
        return "mission limit (checks.max_placement_p95_m)"
    if getattr(arm, "placement_requirement_m", None) is not None:
        return f"{getattr(arm, 'vehicle', 'vehicle')} placement requirement"
    return "no limit stated"


def check_placement_uncertainty(p95_m: float | None, cfg: ChecksConfig,
                                largest_term: str = "", arm: Any = None) -> Check:
    """The stated 95 % radius of the true final position (``epec_ground.uncertainty``)
    within :func:`placement_limit_m` (the mission's ``max_placement_p95_m``, else the
    vehicle's requirement); a radius that could not be stated fails, and so does one with
    no limit to be judged under. The detail names the limit's source."""
    value = float("nan") if p95_m is None else float(p95_m)
    limit = placement_limit_m(cfg, arm)
    passed = limit is not None and math.isfinite(value) and value <= limit
    source = placement_limit_source(cfg, arm)
    if not math.isfinite(value):
        detail = "uncertainty could not be stated"
    elif limit is None:
        detail = ("no placement limit: set checks.max_placement_p95_m or the arm's "
                  "placement_requirement_m")
    else:
        detail = f"limit: {source}"
        if largest_term and not passed:
            detail += f"; largest term: {largest_term}"
    return Check("placement_uncertainty", passed, value, limit, detail)


def earlier_corrections_near(history: Any, vehicle: str, position_m: Sequence[float], *,
                             before_sol: int, exclude_product_ids: Sequence[str],
                             cfg: ChecksConfig) -> list[Any]:
    """The accepted corrections of earlier sols within ``cfg.vicinity_radius_m`` of a
    workspace point, nearest first, at most ``cfg.vicinity_max_neighbours`` of them (what
    ``check_vicinity`` compares with); none without a history."""
    if history is None:
        return []
    return history.corrections_near(
        vehicle, tuple(float(v) for v in position_m), cfg.vicinity_radius_m,
        before_sol=before_sol, exclude_product_ids=tuple(exclude_product_ids),
        limit=cfg.vicinity_max_neighbours)


def check_vicinity(correction_m: Sequence[float] | np.ndarray | None,
                   neighbours: Sequence[Any], cfg: ChecksConfig, *,
                   too_few_is_na: bool = True) -> Check:
    """Consistency with earlier corrections in the same workspace vicinity (paper §6).

    ``neighbours`` are ``history.CorrectionNeighbour`` records (``correction_m``,
    ``distance_m``); those farther than ``cfg.vicinity_radius_m`` are ignored. The reference
    is the component-wise median of the neighbours' corrections, so one bad earlier
    correction cannot move it; the value is the distance of this correction from that median
    and the limit is ``cfg.vicinity_tolerance_m``. With fewer than
    ``cfg.vicinity_min_neighbours`` neighbours there is nothing to compare with: the check
    is ``n/a`` (``passed`` None) with that reason, in ``epec-correct`` as in ``epec-review``
    (SPEC §5: the first sol of a mission included, never a pass; it does not by itself
    reject). ``too_few_is_na=False`` is the old pass with detail "no history nearby".
    """
    near = [n for n in neighbours if float(n.distance_m) <= cfg.vicinity_radius_m]
    if len(near) < cfg.vicinity_min_neighbours and too_few_is_na:
        first = "; the first sol here" if not near else ""
        return Check("vicinity", None, None, cfg.vicinity_tolerance_m,
                     f"n/a: too few neighbours ({len(near)} earlier correction"
                     f"{'' if len(near) == 1 else 's'} within {cfg.vicinity_radius_m:g} m, "
                     f"{cfg.vicinity_min_neighbours} needed{first}): not compared")
    if len(near) < cfg.vicinity_min_neighbours:
        detail = "no history nearby" if not near else (
            f"no history nearby ({len(near)} earlier corrections within "
            f"{cfg.vicinity_radius_m:g} m, {cfg.vicinity_min_neighbours} needed)")
        return Check("vicinity", True, None, cfg.vicinity_tolerance_m, detail)
    if correction_m is None:
        return Check("vicinity", False, None, cfg.vicinity_tolerance_m, "no correction vector")
    earlier_m = np.array([np.asarray(n.correction_m, dtype=float).reshape(3) for n in near])
    median_m = np.median(earlier_m, axis=0)
    deviation_m = _norm(np.asarray(correction_m, dtype=float) - median_m)
    passed = math.isfinite(deviation_m) and deviation_m <= cfg.vicinity_tolerance_m
    detail = (f"median of {len(near)} earlier corrections within {cfg.vicinity_radius_m:g} m: "
              f"[{median_m[0] * 1e3:+.2f}, {median_m[1] * 1e3:+.2f}, "
              f"{median_m[2] * 1e3:+.2f}] mm")
    return Check("vicinity", passed, deviation_m, cfg.vicinity_tolerance_m, detail)


def check_detection(detection: Any, eye: str, cfg: DetectorConfig) -> list[Check]:
    """The fiducial detection metrics of one eye (paper §3.2): found, score, ring contrast
    and aspect ratio against the predicted one.

    ``detection`` is an ``epec_ground.fiducial.Detection``; ``eye`` is ``"left"`` or
    ``"right"`` and names the checks (``score_left``...). The thresholds are judged by
    ``DetectorConfig.judge_metrics``, the one judgement ``detect_ring`` gives its reasons by
    (the contrast is polarity-free already: the ring may be brighter or darker than the face,
    SPEC §1). The aspect error is the relative difference ``|aspect / predicted_aspect - 1|``.
    """
    eye = eye.lower()
    found = bool(getattr(detection, "found", False))
    reasons = tuple(getattr(detection, "reasons", ()) or ())
    checks = [Check(f"detected_{eye}", found, None, None,
                    "" if found else "; ".join(reasons) or "fiducial not found")]
    score = _as_float(getattr(detection, "score", None))
    contrast = _as_float(getattr(detection, "contrast", None))
    aspect = _as_float(getattr(detection, "aspect_ratio", None))
    predicted = _as_float(getattr(detection, "predicted_aspect_ratio", None))
    if math.isfinite(aspect) and math.isfinite(predicted) and predicted > 0:
        # lazy: fiducial loads numba, and the CLI imports checks for its --help
        from epec_ground.fiducial.metrics import aspect_error as relative_aspect_error

        aspect_error = relative_aspect_error(aspect, predicted)
    else:
        aspect_error = float("nan")
    checks += [Check(f"{j.name}_{eye}", j.passed, j.value, j.limit)
               for j in cfg.judge_metrics(score, contrast, aspect_error)]
    return checks


def _as_float(x: Any) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return float("nan")


# --- command-side checks (paper §3.4) --------------------------------------------------------


def check_reachability(target_id: str, error: Exception | None) -> Check:
    """Inverse kinematics found a solution (``error`` is None) or not (its message)."""
    if error is None:
        return Check("ik_reachable", True, None, None)
    reason = getattr(error, "reason", None) or str(error)
    return Check("ik_reachable", False, None, None, f"target {target_id}: {reason}")


def check_joint_limits(arm: Any, joints_rad: Sequence[float] | np.ndarray) -> Check:
    """Every commanded joint inside the arm's limits.

    The value is the smallest margin to a limit in radians (negative when outside), the
    limit is 0 (the value must be at least the limit); the detail names the joint."""
    q = np.asarray(joints_rad, dtype=float).reshape(-1)
    limits = np.asarray(arm.joint_limits_rad, dtype=float).reshape(-1, 2)
    margins = np.minimum(q - limits[:, 0], limits[:, 1] - q)
    worst = int(np.argmin(margins))
    margin = float(margins[worst])
    passed = bool(np.all(np.isfinite(q))) and margin >= 0.0 and bool(arm.within_limits(q))
    detail = f"margin of joint {worst + 1}, the nearest to a limit" if passed else (
        f"joint {worst + 1} at {q[worst]:.5f} rad, limits "
        f"[{limits[worst, 0]:.5f}, {limits[worst, 1]:.5f}] rad")
    return Check("joint_limits", passed, margin, 0.0, detail)


def check_joint_step(joints_cmd_rad: Sequence[float] | np.ndarray,
                     joints_imaged_rad: Sequence[float] | np.ndarray,
                     cfg: ChecksConfig, *,
                     limits_rad: Sequence[Sequence[float]] | np.ndarray | None = None) -> Check:
    """Largest joint motion from the imaged configuration to the command.

    A correction of a few millimetres moves each joint a little; a large step means IK
    jumped to another branch, which EPEC's locality (paper §4.2.4) does not cover. With
    the arm model's ``limits_rad`` (5, 2), a failed step whose cause is an imaged joint
    outside those limits (IK keeps the command inside them, so it jumps) says so: which
    joint, its imaged value and the limit."""
    cmd = np.asarray(joints_cmd_rad, dtype=float).reshape(-1)
    imaged = np.asarray(joints_imaged_rad, dtype=float).reshape(-1)
    step = np.abs(cmd - imaged)
    worst = int(np.argmax(step))
    value = float(step[worst])
    passed = math.isfinite(value) and value <= cfg.max_joint_step_rad
    detail = "" if passed else (f"joint {worst + 1} moves {math.degrees(value):.1f}° "
                                f"({value:.4f} rad) from the imaged "
                                f"{imaged[worst]:+.4f} rad to {cmd[worst]:+.4f} rad")
    if not passed and limits_rad is not None:
        detail += "".join(f"; {cause}" for cause in imaged_outside_limits(imaged, limits_rad))
    return Check("joint_step", passed, value, cfg.max_joint_step_rad, detail)


def imaged_outside_limits(joints_rad: Sequence[float] | np.ndarray,
                          limits_rad: Sequence[Sequence[float]] | np.ndarray) -> list[str]:
    """One phrase per joint of an imaged configuration outside the arm model's own limits
    (the arm was there, so the model's limits, not the arm, are the question)."""
    q = np.asarray(joints_rad, dtype=float).reshape(-1)
    limits = np.asarray(limits_rad, dtype=float).reshape(-1, 2)
    out = []
    for i, (value, (lo, hi)) in enumerate(zip(q, limits, strict=False)):
        if value < lo or value > hi:
            bound = lo if value < lo else hi
            out.append(f"the imaged joint {i + 1} is at {value:+.4f} rad "
                       f"({math.degrees(value):+.1f}°), outside the arm model's limit "
                       f"{bound:+.4f} rad ([{lo:+.4f}, {hi:+.4f}] rad), so IK commands a "
                       "configuration inside the limits far from the imaged one (check the "
                       "arm model's joint_limits_rad)")
    return out


def check_ik_consistency(arm: Any, joints_rad: Sequence[float] | np.ndarray,
                         position_m: Sequence[float] | np.ndarray,
                         approach: Sequence[float] | np.ndarray, tool: str,
                         gravity: Sequence[float] | np.ndarray | None,
                         cfg: ChecksConfig) -> Check:
    """Forward kinematics of the commanded joints lands on the commanded position and
    approach: position within ``cfg.ik_consistency_m``, approach within
    ``cfg.ik_consistency_rad``. The value is the position difference in metres."""
    pose = arm.forward(np.asarray(joints_rad, dtype=float), tool=tool,
                       gravity=None if gravity is None else np.asarray(gravity, dtype=float))
    position_error_m = _norm(np.asarray(pose.position, dtype=float)
                             - np.asarray(position_m, dtype=float))
    a_cmd = np.asarray(approach, dtype=float).reshape(3)
    a_cmd = a_cmd / np.linalg.norm(a_cmd)
    a_fk = np.asarray(pose.approach, dtype=float).reshape(3)
    cos_angle = float(np.clip(np.dot(a_cmd, a_fk) / np.linalg.norm(a_fk), -1.0, 1.0))
    approach_error_rad = math.acos(cos_angle)
    passed = (math.isfinite(position_error_m) and position_error_m <= cfg.ik_consistency_m
              and approach_error_rad <= cfg.ik_consistency_rad)
    detail = f"approach differs by {approach_error_rad:.2e} rad"
    if approach_error_rad > cfg.ik_consistency_rad:
        detail += f" (limit {cfg.ik_consistency_rad:g} rad)"
    return Check("ik_consistency", passed, position_error_m, cfg.ik_consistency_m, detail)
