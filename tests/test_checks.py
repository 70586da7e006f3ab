"""Sanity checks: each records value and limit, and fails where it must (paper §3.2, §6)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import pytest

from epec_ground.base.errors import UnreachableError
from epec_ground.checks import (
    Check,
    check_correction_magnitude,
    check_detection,
    check_ik_consistency,
    check_joint_limits,
    check_joint_step,
    check_polarity,
    check_ray_gap,
    check_reachability,
    check_vicinity,
    earlier_corrections_near,
    failed,
)
from epec_ground.config import ChecksConfig, DetectorConfig

CFG = ChecksConfig()


@dataclass(frozen=True)
class Neighbour:
    correction_m: tuple[float, float, float]
    distance_m: float


def test_check_to_dict_has_the_contract_keys_and_detail_only_when_given():
    assert Check("ray_gap", True, 0.0004, 0.003).to_dict() == {
        "name": "ray_gap", "passed": True, "value": 0.0004, "limit": 0.003}
    d = Check("vicinity", True, None, 0.004, "no history nearby").to_dict()
    assert d["detail"] == "no history nearby" and d["value"] is None
    assert Check("ray_gap", False, float("nan"), 0.003).to_dict()["value"] is None


def test_ray_gap_passes_below_the_limit_and_fails_above_or_nan():
    assert check_ray_gap(0.0004, CFG).passed
    c = check_ray_gap(0.01, CFG)
    assert not c.passed and c.value == 0.01 and c.limit == CFG.max_ray_gap_m
    # in the units a person reads: the reason line was "ray_gap 0.01 (limit 0.003)", metres
    # without a unit, beside a report and a review table in millimetres
    assert "ray_gap 10 mm (limit 3 mm)" in c.reason()
    assert not check_ray_gap(float("nan"), CFG).passed
    assert not check_ray_gap(None, CFG).passed


def test_correction_magnitude_blocks_a_large_motion():
    assert check_correction_magnitude([0.005, -0.004, 0.001], CFG).passed
    big = check_correction_magnitude([0.02, 0.02, 0.02], CFG)
    assert not big.passed
    assert big.value == pytest.approx(math.sqrt(3) * 0.02)


def test_vicinity_without_enough_history_is_na_never_a_pass():
    """SPEC §5, issue 27 item 10: too few neighbours (the first sol of a mission included)
    is ``n/a`` with its reason in epec-correct as in epec-review, never a pass."""
    c = check_vicinity([0.02, 0, 0], [Neighbour((0.0, 0.0, 0.0), 0.01)], CFG)
    assert c.passed is None and c.value is None
    assert "n/a: too few neighbours (1 earlier correction within" in c.detail
    first = check_vicinity([0.02, 0, 0], [], CFG)
    assert first.passed is None and "the first sol here" in first.detail
    assert failed([c, first]) == []        # n/a is not a failure either


def test_joint_step_names_an_imaged_joint_outside_the_arm_models_limits():
    """Issue 27 item 3: the imaged joint 4 at -3.179 rad, outside the model's ±3.1 rad,
    made IK jump on joint 3; the detail said only "joint 3 moves 2.1237 rad"."""
    limits = [(-3.1, 3.1)] * 5
    imaged = [0.1, 0.2, 0.3, -3.179, 0.5]
    jump = check_joint_step([0.1, 0.2, 2.4237, -3.05, 0.5], imaged, CFG, limits_rad=limits)
    assert not jump.passed and "joint 3 moves" in jump.detail
    assert "the imaged joint 4 is at -3.1790 rad" in jump.detail
    assert "outside the arm model's limit -3.1000 rad" in jump.detail
    inside = check_joint_step([0.1, 0.2, 2.4, 0.4, 0.5], [0.1, 0.2, 0.3, 0.4, 0.5], CFG,
                              limits_rad=limits)
    assert not inside.passed and "imaged joint" not in inside.detail


def test_vicinity_is_robust_to_one_bad_neighbour_and_catches_an_outlier():
    good = [Neighbour((0.005 + 1e-4 * k, -0.004, 0.001), 0.02 * k) for k in range(4)]
    bad = [Neighbour((0.5, 0.5, 0.5), 0.03)]
    consistent = check_vicinity([0.0052, -0.0041, 0.0011], good + bad, CFG)
    assert consistent.passed and consistent.value < 1e-3
    outlier = check_vicinity([0.015, -0.004, 0.001], good + bad, CFG)
    assert not outlier.passed and outlier.value > CFG.vicinity_tolerance_m


def test_vicinity_ignores_neighbours_beyond_the_radius():
    far = [Neighbour((0.03, 0.0, 0.0), CFG.vicinity_radius_m * 2)] * 5
    assert check_vicinity([0.0, 0.0, 0.0], far, CFG).passed is None     # none near: n/a


@dataclass(frozen=True)
class FakeDetection:
    found: bool
    score: float
    contrast: float
    aspect_ratio: float
    predicted_aspect_ratio: float
    reasons: tuple[str, ...] = ()


def test_detection_checks_name_the_eye_and_judge_as_the_detector_does():
    det_cfg = DetectorConfig(min_score=0.5, min_contrast=20.0, max_aspect_error=0.1)
    checks = check_detection(FakeDetection(True, 0.8, 35.0, 0.62, 0.60), "left", det_cfg)
    assert [c.name for c in checks] == ["detected_left", "score_left", "contrast_left",
                                        "aspect_left"]
    assert not failed(checks)
    # the kernel's contrast is polarity-free already: a negative one (sectors that disagree)
    # fails here as it does in detect_ring, and so does a metric that is not a number
    judged = det_cfg.judge_metrics(0.8, -35.0, 0.02)
    assert [(j.name, j.passed) for j in judged] == [("score", True), ("contrast", False),
                                                    ("aspect", True)]
    assert judged[1].reason == "contrast -35.000 < 20.000"
    checks = check_detection(FakeDetection(True, float("nan"), -35.0, 0.62, 0.60), "left",
                             det_cfg)
    assert [c.name for c in failed(checks)] == ["score_left", "contrast_left"]
    bad = check_detection(FakeDetection(False, 0.2, 5.0, 0.9, 0.6, ("no peak",)), "right",
                          det_cfg)
    assert [c.name for c in failed(bad)] == ["detected_right", "score_right",
                                             "contrast_right", "aspect_right"]
    assert bad[0].detail == "no peak"


def test_polarity_must_agree_between_the_eyes_edge_by_edge():
    eye = lambda *signs: SimpleNamespace(polarity=np.array(signs, float))  # noqa: E731
    same = check_polarity(eye(1, -1), eye(1, -1))
    assert same.passed and same.name == "polarity" and same.value == 0 and same.limit == 0
    assert check_polarity(eye(-1, -1), eye(-1, -1)).passed      # a dark ring: fine
    outer = check_polarity(eye(1, -1), eye(1, 1))
    assert not outer.passed and outer.value == 1 and "outer edge" in outer.detail
    both = check_polarity(eye(1, -1), eye(-1, 1))
    assert not both.passed and both.value == 2 and "inner and outer edge" in both.detail
    unknown = check_polarity(eye(1, -1), eye(np.nan, np.nan))
    assert not unknown.passed and "unknown" in unknown.detail
    assert not check_polarity(eye(1, -1), SimpleNamespace()).passed


def test_reachability_records_the_error_message():
    assert check_reachability("T1", None).passed
    c = check_reachability("T1", UnreachableError("position 1.2 m from the shoulder"))
    assert not c.passed and "T1" in c.detail and "shoulder" in c.detail


@dataclass(frozen=True)
class Pose:
    position: np.ndarray
    approach: np.ndarray


class PlanarArm:
    """A stand-in arm: position = the first three joints, approach = +z."""

    joint_limits_rad = np.array([[-1.0, 1.0]] * 5)

    def within_limits(self, q):
        q = np.asarray(q)
        return bool(np.all((q >= -1.0) & (q <= 1.0)))

    def forward(self, q, tool="MB", gravity=None):
        q = np.asarray(q, dtype=float)
        return Pose(q[:3].copy(), np.array([0.0, 0.0, 1.0]))


def test_joint_limits_value_is_the_smallest_margin():
    arm = PlanarArm()
    ok = check_joint_limits(arm, [0.5, 0.0, 0.0, 0.0, -0.9])
    assert ok.passed and ok.value == pytest.approx(0.1) and "joint 5" in ok.detail
    out = check_joint_limits(arm, [0.5, 0.0, 1.2, 0.0, 0.0])
    assert not out.passed and out.value == pytest.approx(-0.2) and "joint 3" in out.detail


def test_joint_step_flags_a_branch_jump():
    assert check_joint_step([0.1, 0.2, 0.3, 0.4, 0.5], [0.1, 0.21, 0.3, 0.4, 0.5], CFG).passed
    jump = check_joint_step([0.1, 0.2, 2.3, 0.4, 0.5], [0.1, 0.2, 0.3, 0.4, 0.5], CFG)
    assert not jump.passed and jump.value == pytest.approx(2.0) and "joint 3" in jump.detail


def test_ik_consistency_compares_forward_kinematics_with_the_command():
    arm = PlanarArm()
    q = [0.9, 0.1, 0.2, 0.0, 0.0]
    assert check_ik_consistency(arm, q, [0.9, 0.1, 0.2], [0, 0, 1], "MB", None, CFG).passed
    off = check_ik_consistency(arm, q, [0.9, 0.1, 0.2005], [0, 0, 1], "MB", None, CFG)
    assert not off.passed and off.value == pytest.approx(5e-4)
    tilted = check_ik_consistency(arm, q, [0.9, 0.1, 0.2], [0, 0.1, 1], "MB", None, CFG)
    assert not tilted.passed and "approach" in tilted.detail


def test_values_and_limits_read_in_mm_and_deg_with_the_side_of_the_limit():
    """``joint_limits`` printed "73.8 deg | 0 deg", a value above its limit that passed: the
    limit now says which side it holds from, and every table uses one formatter."""
    from epec_ground.checks import format_check_limit, format_check_quantity

    margin = Check("joint_limits", True, math.radians(73.79), 0.0)
    assert format_check_quantity(margin.name, margin.value) == "73.79 deg"
    assert format_check_limit(margin.name, margin.limit) == "≥ 0 deg"
    assert format_check_limit("ray_gap", 0.003) == "≤ 3 mm"
    assert format_check_limit("score_left", 0.45) == "≥ 0.45"
    assert format_check_quantity("aspect_left", 0.0012) == "0.0012"
    assert format_check_quantity("recorded_checks", 2.0) == "2 failed"
    assert format_check_limit("recorded_checks", 0.0) == "0 failed"
    assert format_check_quantity("ray_gap", float("nan")) == "—"
    assert format_check_limit("digest", None) == "—"
    big = check_correction_magnitude([0.02, 0.02, 0.02], CFG)
    assert big.reason() == "correction_magnitude 34.64 mm (limit 30 mm)"


def test_earlier_corrections_near_are_of_earlier_sols_only(tmp_path):
    """The vicinity of a sol's correction is earlier sols' corrections (paper §6): the
    sol's own, and later ones, never count, whatever their distance."""
    from epec_ground.history import History
    from tests.history.test_store import make_observation

    cfg = ChecksConfig()
    with History.open(tmp_path / "h.sqlite") as history:
        for sol in (9, 10, 11):
            history.record_sol("MER1", sol, [make_observation(
                "MER1", sol, i, (0.8 + 0.001 * i, 0.0, 0.1), (0.002, 0.0, 0.0))
                for i in range(2)])
        found = earlier_corrections_near(history, "MER1", (0.8, 0.0, 0.1), before_sol=10,
                                         exclude_product_ids=(), cfg=cfg)
        assert sorted({n.sol for n in found}) == [9] and len(found) == 2
        assert earlier_corrections_near(None, "MER1", (0.8, 0.0, 0.1), before_sol=10,
                                        exclude_product_ids=(), cfg=cfg) == []
