"""Every check of SPEC §4-§5 enforced where it matters: through ``epec-correct`` and
``epec-review`` themselves, not only as a function (``tests/test_checks.py`` does that).

Each test starts from one rendered sol that passes everything (one pair imaging the arm at
target T1, the hardware 5.5 mm off the arm model), changes exactly what one check looks at,
and asserts that the command named that check, wrote no uplink (or refused the uplink
with DO NOT UPLINK) and exited 1. ``make mutants`` (``tools/mutants.py``) holds the
mutants these tests are there to kill, e.g. ``measure`` judging the ray gap on 0.0 or
``epec-correct`` passing no history neighbours to the vicinity check.

Changes, one per check:

- detection metrics, per eye: one eye's image blurred (sigma 3 px) and stretched 8 %
  across, the check's limit put half-way between the two eyes' values (only that eye
  fails); ``detected_<eye>``: that eye's image made flat;
- ``ray_gap``: the left eye's camera model moved 2 cm up in its label (the pixels stay);
- ``polarity``: the right eye's image inverted (the ring found in both, dark in one);
- ``vicinity``: an earlier sol whose three corrections are 9 mm away (its labels carry
  joint 1 moved by 20 mrad: same pixels, another kinematic prediction);
- ``correction_magnitude``, ``joint_step``: the limit below the measured value;
- ``ik_reachable``: target 13 cm beyond the imaged point, where its approach is not
  achievable; ``joint_limits``, ``ik_consistency``: the inverse kinematics made to return
  joint 1 one turn away (same pose, outside the limits) or joint 2 off by 1 mrad;
- review: the uplink written by the good run, one value edited (and its digest made
  again, except for the ``digest`` test), or the history given earlier corrections that
  disagree, or a tighter ``--config``.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner
from scipy import ndimage

from epec_ground.arm import Arm
from epec_ground.cli.correct import main as correct_main
from epec_ground.cli.review import main as review_main
from epec_ground.history import History
from epec_ground.sim.experiments import AT_TARGET_POSITION_M
from epec_ground.uplink import write_uplink
from tests.e2e.synthetic import (
    PairSpec,
    at_target_pose,
    models,
    rewrite_product,
    write_pair,
    write_targets,
)

OFFSET_M = (0.004, -0.003, 0.002)
#: Joint 1 of the earlier sol's labels moved by this much: the ring, 0.47 m from the joint-1
#: axis, moves 9.3 mm in the kinematic prediction, and so does the correction (vicinity
#: tolerance: 4 mm).
EARLIER_JOINT1_SHIFT_RAD = 0.02
UPLINK = "MER1_sol0698_T1.yaml"


def run_correct(*args):
    result = CliRunner().invoke(correct_main, [str(a) for a in args])
    assert "Traceback" not in result.stderr, result.stderr
    return result


def run_review(*args):
    result = CliRunner().invoke(review_main, [str(a) for a in args])
    assert "Traceback" not in result.output, result.output
    return result


def new_history(path: Path) -> Path:
    """An empty mission history (as after the first ``--new-history`` run)."""
    History.open(path).close()
    return path


def write_config(path: Path, section: str, **values) -> Path:
    """A configuration with one section changed (the shipped defaults otherwise)."""
    config = {"schema": "epec-config/1", section: dict(values)}
    path.write_text(yaml.safe_dump(config), encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """One pair at T1 that every check passes, its run and its outputs."""
    root = tmp_path_factory.mktemp("enforcement")
    sol = root / "sol0698"
    sol.mkdir()
    position = np.asarray(AT_TARGET_POSITION_M, dtype=float)
    joints, approach = at_target_pose(position)
    write_pair(sol, PairSpec(tuple(joints), OFFSET_M), index=0)
    write_targets(sol, [("T1", position, approach)])
    out, history = root / "out", new_history(root / "h.sqlite")
    result = run_correct(sol, "--out", out, "--history", history)
    assert result.exit_code == 0, result.stderr
    summary = json.loads((out / "summary.json").read_text())
    return {"root": root, "sol": sol, "out": out, "history": history, "summary": summary,
            "position": position, "approach": approach, "joints": joints}


def copy_sol(good, tmp_path) -> Path:
    sol = tmp_path / "sol0698"
    shutil.copytree(good["sol"], sol)
    return sol


def eye_products(sol: Path, eye: str) -> list[Path]:
    return sorted(sol.glob(f"*{eye[0].upper()}0M1.IMG"))


def checks_of(summary: dict) -> dict[str, dict]:
    (observation,) = summary["observations"]
    return {c["name"]: c for c in observation["checks"]}


def assert_refused(result, out: Path, check: str) -> dict:
    """Exit 1, ``check`` named on stderr and in the summary, and no uplink file."""
    assert result.exit_code == 1, result.stderr
    assert check in result.stderr
    assert not (out / "uplink").exists() or not list((out / "uplink").glob("*.yaml"))
    summary = json.loads((out / "summary.json").read_text())
    (target,) = summary["targets"]
    assert target["status"] != "uplink"
    return summary


# --- epec-correct: the measurement checks (paper §3.2-§3.3) ---------------------------------


def degrade(image):
    """Blurred (lower score and contrast) and stretched across (another aspect ratio)."""
    blurred = ndimage.gaussian_filter(image, 3.0)
    centre = (np.asarray(image.shape, dtype=float) - 1) / 2
    matrix = np.diag([1.0, 1 / 1.08])
    return ndimage.affine_transform(blurred, matrix, offset=centre - matrix @ centre, order=1,
                                    mode="nearest")


@pytest.fixture(scope="module", params=["left", "right"])
def degraded(request, good, tmp_path_factory):
    """The good sol with one eye degraded, and the metric values it measures."""
    eye = request.param
    root = tmp_path_factory.mktemp(f"degraded_{eye}")
    sol = copy_sol(good, root)
    for path in eye_products(sol, eye):
        rewrite_product(path, image=degrade)
    run_correct(sol, "--out", root / "out", "--history", new_history(root / "h.sqlite"))
    return eye, sol, checks_of(json.loads((root / "out" / "summary.json").read_text()))


@pytest.mark.parametrize("metric, field", [("score", "min_score"),
                                           ("contrast", "min_contrast"),
                                           ("aspect", "max_aspect_error")])
def test_each_eyes_detection_metric_is_enforced(degraded, metric, field, tmp_path):
    eye, sol, measured = degraded
    other = "right" if eye == "left" else "left"
    mine, theirs = measured[f"{metric}_{eye}"]["value"], measured[f"{metric}_{other}"]["value"]
    assert abs(mine - theirs) > 0.05 * abs(theirs)     # the degradation moved this metric
    config = write_config(tmp_path / "c.yaml", "detector", **{field: (mine + theirs) / 2})
    out = tmp_path / "out"
    result = run_correct(sol, "--out", out, "--history", new_history(tmp_path / "h.sqlite"),
                         "--config", config)
    checks = checks_of(assert_refused(result, out, f"{metric}_{eye}"))
    assert checks[f"{metric}_{eye}"]["passed"] is False
    assert checks[f"{metric}_{other}"]["passed"] is True
    # the detector's own verdict agrees: no ring found in that eye, found in the other
    assert checks[f"detected_{eye}"]["passed"] is False
    assert checks[f"detected_{other}"]["passed"] is True


@pytest.mark.parametrize("eye", ["left", "right"])
def test_a_ring_not_found_in_one_eye_is_enforced(good, eye, tmp_path):
    sol = copy_sol(good, tmp_path)
    for path in eye_products(sol, eye):
        rewrite_product(path, image=lambda im: np.full_like(im, np.median(im)))
    out = tmp_path / "out"
    result = run_correct(sol, "--out", out, "--history", new_history(tmp_path / "h.sqlite"))
    checks = checks_of(assert_refused(result, out, f"detected_{eye}"))
    other = "right" if eye == "left" else "left"
    assert checks[f"detected_{eye}"]["passed"] is False
    assert checks[f"detected_{other}"]["passed"] is True
    assert checks["ray_gap"]["passed"] is False            # nothing to triangulate


def test_a_ring_of_the_other_polarity_in_one_eye_is_enforced(good, tmp_path):
    """The right eye's image inverted: the ring is found in both eyes, at the same place
    (every metric is polarity-free, the ray gap is unchanged), but it is bright in one eye
    and dark in the other, which one object seen twice is not (issue 14)."""
    sol = copy_sol(good, tmp_path)
    for path in eye_products(sol, "right"):
        rewrite_product(path, image=lambda im: 4095.0 - im)
    out = tmp_path / "out"
    result = run_correct(sol, "--out", out, "--history", new_history(tmp_path / "h.sqlite"))
    checks = checks_of(assert_refused(result, out, "polarity"))
    assert [name for name, c in checks.items() if not c["passed"]] == ["polarity"]
    assert checks["polarity"]["value"] == 2
    assert "inner and outer edge" in checks["polarity"]["detail"]
    assert checks_of(good["summary"])["polarity"]["passed"] is True


def test_one_rejected_observation_makes_the_sol_exit_1(good, tmp_path):
    """SPEC §4: exit 0 only when every observation is accepted, even when every target got
    its uplink from another pair."""
    sol = copy_sol(good, tmp_path)
    for path in sorted(good["sol"].glob("*.IMG")):
        flat = (lambda im: np.full_like(im, np.median(im))) if "L0M1" in path.name else None
        rewrite_product(path, sol, index=1, image=flat)
    out = tmp_path / "out"
    result = run_correct(sol, "--out", out, "--history", new_history(tmp_path / "h.sqlite"))
    assert result.exit_code == 1 and "detected_left" in result.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert [o["status"] for o in summary["observations"]] == ["accepted", "rejected"]
    assert [t["status"] for t in summary["targets"]] == ["uplink"]


def test_a_ring_on_the_border_of_the_search_window_is_refused(good, tmp_path):
    """The good ring (score 1.91, 2.7 px from its prediction) searched within +-3 px: the
    best match lies on the window's border, so the ring may be outside it (paper §3.2)."""
    config = write_config(tmp_path / "c.yaml", "detector", search_window_px=6)
    out = tmp_path / "out"
    result = run_correct(good["sol"], "--out", out, "--history",
                         new_history(tmp_path / "h.sqlite"), "--config", config)
    checks = checks_of(assert_refused(result, out, "detected_left"))
    for eye in ("left", "right"):
        assert checks[f"detected_{eye}"]["passed"] is False
        assert "border of the search window" in checks[f"detected_{eye}"]["detail"]
        assert checks[f"score_{eye}"]["passed"] is True


def test_a_camera_model_moved_in_its_label_fails_the_ray_gap(good, tmp_path):
    """The ray gap (paper eq. 4) is the only check that sees a wrong stereo calibration."""
    sol = copy_sol(good, tmp_path)
    up_m = np.array([0.0, 0.0, -0.02])                     # rover frame: z points down
    for path in eye_products(sol, "left"):
        rewrite_product(path, camera_model=lambda m: m.replace(c=np.asarray(m.c) + up_m))
    out = tmp_path / "out"
    result = run_correct(sol, "--out", out, "--history", new_history(tmp_path / "h.sqlite"))
    checks = checks_of(assert_refused(result, out, "ray_gap"))
    assert [name for name, c in checks.items() if not c["passed"]] == ["ray_gap"]
    assert checks["ray_gap"]["value"] > 0.01               # ~2 cm across the two rays
    assert checks_of(good["summary"])["ray_gap"]["value"] < 1e-4


def test_a_correction_above_its_limit_is_enforced(good, tmp_path):
    config = write_config(tmp_path / "c.yaml", "checks", max_correction_m=0.005)
    out = tmp_path / "out"
    result = run_correct(good["sol"], "--out", out, "--history",
                         new_history(tmp_path / "h.sqlite"), "--config", config)
    checks = checks_of(assert_refused(result, out, "correction_magnitude"))
    assert [name for name, c in checks.items() if not c["passed"]] == ["correction_magnitude"]
    assert checks["correction_magnitude"]["value"] == pytest.approx(
        np.linalg.norm(OFFSET_M), abs=5e-4)


def test_a_correction_from_history_is_held_to_the_magnitude_limit(good, tmp_path):
    """Sol 701's pair is rejected (flat left image); the history fallback offers sol 698's
    5.5 mm correction for T1, which a 5 mm limit must refuse as it would a fresh one."""
    history = new_history(tmp_path / "h.sqlite")
    assert run_correct(good["sol"], "--out", tmp_path / "out698", "--history",
                       history).exit_code == 0
    later = tmp_path / "sol0701"
    later.mkdir()
    for path in sorted(good["sol"].glob("*.IMG")):
        flat = (lambda im: np.full_like(im, np.median(im))) if "L0M1" in path.name else None
        rewrite_product(path, later, sol=701, index=0, image=flat)
    write_targets(later, [("T1", good["position"], good["approach"])])
    config = tmp_path / "c.yaml"
    config.write_text(yaml.safe_dump({"correction": {"allow_history_fallback": True},
                                      "checks": {"max_correction_m": 0.005}}))
    out = tmp_path / "out"
    result = run_correct(later, "--out", out, "--history", history, "--config", config)
    summary = assert_refused(result, out, "correction_magnitude")
    (target,) = summary["targets"]
    assert target["source"] == "history"
    assert any(r.startswith("correction_magnitude") for r in target["reasons"])


def earlier_sol(good, tmp_path: Path, history: Path) -> None:
    """Sol 697 through ``epec-correct``: three pairs at T1 whose corrections lie 9 mm from
    sol 698's (the good pair again, its labels carrying joint 1 moved)."""
    folder = tmp_path / "sol0697"
    folder.mkdir()
    joints = np.asarray(good["joints"], dtype=float) + [EARLIER_JOINT1_SHIFT_RAD, 0, 0, 0, 0]
    for index in range(3):
        for path in sorted(good["sol"].glob("*.IMG")):
            rewrite_product(path, folder, sol=697, index=index, joints_rad=joints)
    write_targets(folder, [("T1", good["position"], good["approach"])])
    result = run_correct(folder, "--out", tmp_path / "out697", "--history", history)
    assert result.exit_code == 0, result.stderr


def test_a_correction_unlike_its_neighbours_is_enforced(good, tmp_path):
    """Paper §6: the correction compared with those computed earlier in the vicinity."""
    history = new_history(tmp_path / "h.sqlite")
    earlier_sol(good, tmp_path, history)
    out = tmp_path / "out"
    result = run_correct(good["sol"], "--out", out, "--history", history)
    checks = checks_of(assert_refused(result, out, "vicinity"))
    assert [name for name, c in checks.items() if not c["passed"]] == ["vicinity"]
    assert 0.008 < checks["vicinity"]["value"] < 0.011
    assert "median of 3 earlier corrections" in checks["vicinity"]["detail"]


# --- epec-correct: the command checks (paper §3.4) ------------------------------------------


def target_checks(summary: dict, check: str) -> None:
    (target,) = summary["targets"]
    assert target["status"] == "rejected"
    assert any(check in reason for reason in target["reasons"])
    (observation,) = summary["observations"]
    assert observation["status"] == "accepted"       # the measurement itself was good


def test_an_unreachable_target_is_enforced(good, tmp_path):
    sol = copy_sol(good, tmp_path)
    beyond = good["position"] + [0.13, 0.0, 0.0]        # inside the association radius
    write_targets(sol, [("T1", beyond, good["approach"])])
    out = tmp_path / "out"
    result = run_correct(sol, "--out", out, "--history", new_history(tmp_path / "h.sqlite"))
    target_checks(assert_refused(result, out, "ik_reachable"), "ik_reachable")
    assert "not with this approach" in result.stderr


def test_joints_beyond_a_limit_are_enforced(good, tmp_path, monkeypatch):
    """Joint 1 one turn away: the same pose (IK consistency holds), outside its limits."""
    inverse = Arm.inverse

    def one_turn_off(self, *args, **kwargs):
        return np.asarray(inverse(self, *args, **kwargs)) + [2 * math.pi, 0, 0, 0, 0]

    monkeypatch.setattr(Arm, "inverse", one_turn_off)
    config = write_config(tmp_path / "c.yaml", "checks", max_joint_step_rad=7.0)
    out = tmp_path / "out"
    result = run_correct(good["sol"], "--out", out, "--history",
                         new_history(tmp_path / "h.sqlite"), "--config", config)
    summary = assert_refused(result, out, "joint_limits")
    target_checks(summary, "joint_limits")
    (target,) = summary["targets"]
    assert not any("ik_consistency" in r or "joint_step" in r for r in target["reasons"])


def test_a_large_joint_step_is_enforced(good, tmp_path):
    step_rad = 0.0238      # the good command's largest joint motion from the imaged joints
    config = write_config(tmp_path / "c.yaml", "checks", max_joint_step_rad=step_rad / 2)
    out = tmp_path / "out"
    result = run_correct(good["sol"], "--out", out, "--history",
                         new_history(tmp_path / "h.sqlite"), "--config", config)
    summary = assert_refused(result, out, "joint_step")
    target_checks(summary, "joint_step")
    assert len(summary["targets"][0]["reasons"]) == 1


def test_an_inconsistent_inverse_kinematics_is_enforced(good, tmp_path, monkeypatch):
    inverse = Arm.inverse

    def off_by_a_milliradian(self, *args, **kwargs):
        return np.asarray(inverse(self, *args, **kwargs)) + [0, 1e-3, 0, 0, 0]

    monkeypatch.setattr(Arm, "inverse", off_by_a_milliradian)
    out = tmp_path / "out"
    result = run_correct(good["sol"], "--out", out, "--history",
                         new_history(tmp_path / "h.sqlite"))
    summary = assert_refused(result, out, "ik_consistency")
    target_checks(summary, "ik_consistency")
    assert len(summary["targets"][0]["reasons"]) == 1


def test_the_command_carries_the_gravity_sag_of_its_pair(tmp_path):
    """A pair whose labels carry gravity (the rover on a 12-degree slope): the kinematic
    prediction and the command both use the sag model (paper §1), and the uplink says so."""
    sol = tmp_path / "sol0698"
    sol.mkdir()
    position = np.asarray(AT_TARGET_POSITION_M, dtype=float)
    joints, approach = at_target_pose(position)
    gravity = np.array([0.2, 0.0, 0.98]) / np.linalg.norm([0.2, 0.0, 0.98])
    write_pair(sol, PairSpec(tuple(joints), OFFSET_M, gravity=tuple(gravity)), index=0)
    write_targets(sol, [("T1", position, approach)])
    out = tmp_path / "out"
    result = run_correct(sol, "--out", out, "--history", new_history(tmp_path / "h.sqlite"))
    assert result.exit_code == 0, result.stderr
    doc = yaml.safe_load((out / "uplink" / UPLINK).read_text())
    np.testing.assert_allclose(doc["command"]["gravity"], gravity, atol=1e-6)
    np.testing.assert_allclose(doc["correction"]["correction_m"], -np.asarray(OFFSET_M),
                               atol=3e-4)
    arm = models().arm
    command = np.asarray(doc["command"]["joints_rad"])
    sagged = arm.forward(command, tool="MB", gravity=np.asarray(doc["command"]["gravity"]))
    np.testing.assert_allclose(sagged.position, doc["command"]["position_m"], atol=1e-9)
    rigid = arm.forward(command, tool="MB").position
    assert np.linalg.norm(rigid - sagged.position) > 1e-3    # the sag is millimetres here


def test_the_command_stays_on_the_imaged_branch(tmp_path):
    """The arm imaged on its second IK branch (elbow the other way, the same MB pose): the
    command's inverse kinematics is seeded by the imaged joints, so it stays on that branch
    and the joint step stays small (paper §4.2.4: the correction holds only locally)."""
    sol = tmp_path / "sol0698"
    sol.mkdir()
    position = np.asarray(AT_TARGET_POSITION_M, dtype=float)
    _, approach = at_target_pose(position)
    branches = models().arm.inverse_all(position, approach, tool="MB")
    other = branches[1]
    assert np.max(np.abs(other - branches[0])) > 1.0
    write_pair(sol, PairSpec(tuple(other), OFFSET_M), index=0)
    write_targets(sol, [("T1", position, approach)])
    out = tmp_path / "out"
    result = run_correct(sol, "--out", out, "--history", new_history(tmp_path / "h.sqlite"))
    assert result.exit_code == 0, result.stderr
    doc = yaml.safe_load((out / "uplink" / UPLINK).read_text())
    assert np.max(np.abs(np.asarray(doc["command"]["joints_rad"]) - other)) < 0.05


def test_the_nearest_observation_commands_its_target(good, tmp_path):
    """Two accepted pairs of T1, one imaged at it, one 5 cm away (another hardware offset):
    the correction measured nearest the target commands it (paper §4.2.4, Figure 9)."""
    sol = copy_sol(good, tmp_path)
    joints, _ = at_target_pose(good["position"] + [0.0, 0.05, 0.0])
    write_pair(sol, PairSpec(tuple(joints), (0.001, 0.002, -0.003)), index=1)
    out = tmp_path / "out"
    result = run_correct(sol, "--out", out, "--history", new_history(tmp_path / "h.sqlite"))
    assert result.exit_code == 0, result.stderr
    doc = yaml.safe_load((out / "uplink" / UPLINK).read_text())
    (nearest, _other) = json.loads((out / "summary.json").read_text())["observations"]
    assert doc["correction"]["observations"] == [nearest["left_product_id"],
                                                 nearest["right_product_id"]]
    np.testing.assert_allclose(doc["correction"]["correction_m"], -np.asarray(OFFSET_M),
                               atol=3e-4)


# --- epec-review (SPEC §5) -------------------------------------------------------------------


@pytest.fixture()
def reviewed(good, tmp_path):
    """The good run's uplink and history, copied; the copy reviews GO."""
    uplink = tmp_path / UPLINK
    shutil.copy(good["out"] / "uplink" / UPLINK, uplink)
    history = tmp_path / "h.sqlite"
    for part in good["history"].parent.glob(good["history"].name + "*"):
        shutil.copy(part, tmp_path / part.name)
    result = run_review(uplink, "--history", history, "--json")
    assert result.exit_code == 0, result.output
    return uplink, history


def edited(uplink: Path, change) -> Path:
    """The uplink with ``change(doc)`` applied and its digest made again."""
    doc = yaml.safe_load(uplink.read_text())
    change(doc)
    write_uplink(uplink, doc)
    return uplink


def review_failed(uplink, history, *extra) -> dict:
    result = run_review(uplink, "--history", history, "--json", *extra)
    assert result.exit_code == 1, result.output
    (review,) = json.loads(result.output)       # one item per UPLINK
    return review


def test_review_enforces_the_digest(reviewed):
    uplink, history = reviewed
    uplink.write_text(uplink.read_text().replace("tool: MB", "tool: MI", 1))
    assert "digest" in review_failed(uplink, history)["failed"]


def test_review_enforces_the_command_point(reviewed):
    """A micrometre between position_m and designated + correction, IK still consistent."""
    uplink, history = reviewed

    def nudge(doc):
        doc["command"]["position_m"][0] += 1e-6

    out = review_failed(edited(uplink, nudge), history)
    assert "command_point" in out["failed"]
    assert "ik_consistency" not in out["failed"] and "digest" not in out["failed"]


def test_review_enforces_ik_consistency(reviewed):
    uplink, history = reviewed

    def bend(doc):
        doc["command"]["joints_rad"][1] += 1e-3

    out = review_failed(edited(uplink, bend), history)
    assert "ik_consistency" in out["failed"] and "joint_limits" not in out["failed"]


def test_review_enforces_ik_consistency_of_the_approach(reviewed):
    """The approach turned by 2 mrad, the position kept: only the approach disagrees."""
    uplink, history = reviewed

    def turn_approach(doc):
        approach = np.asarray(doc["command"]["approach"], dtype=float)
        side = np.cross(approach, [0.0, 0.0, 1.0])
        turned = approach + 2e-3 * side / np.linalg.norm(side)
        doc["command"]["approach"] = [float(c) for c in turned / np.linalg.norm(turned)]

    out = review_failed(edited(uplink, turn_approach), history)
    assert "ik_consistency" in out["failed"] and "command_point" not in out["failed"]
    check = next(c for c in out["checks"] if c["name"] == "ik_consistency")
    assert check["value"] < 1e-9 and "approach differs by 2.00e-03 rad" in check["detail"]


def test_review_enforces_joint_limits(reviewed):
    """Joint 1 one turn away: the same pose, outside the limits."""
    uplink, history = reviewed

    def turn(doc):
        doc["command"]["joints_rad"][0] += 2 * math.pi

    out = review_failed(edited(uplink, turn), history)
    assert "joint_limits" in out["failed"] and "ik_consistency" not in out["failed"]


def test_review_enforces_the_recorded_checks(reviewed):
    """A check recorded as failed (epec-correct never writes such a file), digest made
    again: the file is not what it says."""
    uplink, history = reviewed

    def fail_ray_gap(doc):
        (ray_gap,) = [c for c in doc["checks"] if c["name"] == "ray_gap"]
        ray_gap["passed"] = False

    out = review_failed(edited(uplink, fail_ray_gap), history)
    assert "recorded_checks" in out["failed"] and "digest" not in out["failed"]


def test_review_enforces_the_correction_magnitude(reviewed, tmp_path):
    uplink, history = reviewed
    config = write_config(tmp_path / "c.yaml", "checks", max_correction_m=0.005)
    out = review_failed(uplink, history, "--config", config)
    assert "correction_magnitude" in out["failed"]
    assert "vicinity" not in out["failed"] and "ik_consistency" not in out["failed"]


def test_review_enforces_the_vicinity(good, tmp_path):
    """An uplink made under a lax vicinity tolerance, reviewed under the default one."""
    history = new_history(tmp_path / "h.sqlite")
    earlier_sol(good, tmp_path, history)
    lax = write_config(tmp_path / "lax.yaml", "checks", vicinity_tolerance_m=0.05)
    out = tmp_path / "out"
    assert run_correct(good["sol"], "--out", out, "--history", history,
                       "--config", lax).exit_code == 0
    uplink = out / "uplink" / UPLINK
    assert run_review(uplink, "--history", history, "--config", lax).exit_code == 0
    review = review_failed(uplink, history)
    assert "vicinity" in review["failed"]
    vicinity = next(c for c in review["checks"] if c["name"] == "vicinity")
    assert 0.008 < vicinity["value"] < 0.011
