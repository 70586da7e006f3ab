"""The in-situ calibration loop on the synthetic rover, end to end through the commands:
one hardware over several sols (``--hardware-seed``), ``epec-correct`` on each sol, then
``epec-calibrate`` on the history, then a new sol commanded with and without the
calibration, executed on the true arm, and the calibrated uplinks reviewed."""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from epec_ground.cli.calibrate import main as calibrate_main
from epec_ground.cli.correct import main as correct_main
from epec_ground.cli.review import main as review_main
from epec_ground.cli.simulate import main as simulate_main
from epec_ground.sim.rover import SyntheticRover
from tests.e2e.conftest import SIM_CONFIG

pytestmark = pytest.mark.slow

HARDWARE_SEED = 21
HISTORY_SOLS = (101, 102, 103, 104, 105)
NEW_SOL = 106
TARGETS = 6
#: This hardware's nominal model errors are 31-41 mm at the stand-off poses: the mission
#: raises the large-motion limit above them, as it raises the ray gap. With a calibration
#: the check judges the uplinked correction as without one (issue 29: one correction).
LOOP_CONFIG = {**SIM_CONFIG, "checks": {**SIM_CONFIG["checks"], "max_correction_m": 0.05}}


def invoke(main, *args):
    result = CliRunner().invoke(main, [str(a) for a in args])
    assert "Traceback" not in result.output, result.output
    return result


#: The checks that judge the nominal models, not the detection (``MODEL_SIDE_CHECKS``): this
#: hardware's nominal corrections are about 30 mm, at the limit of correction_magnitude.
MODEL_SIDE = ("correction_magnitude", "vicinity")


def corrected(result, out: Path) -> dict:
    """The summary of an ``epec-correct`` run, its exit code checked against it (SPEC §4):
    0 when every observation was accepted and every target commanded (or verified), else
    1; never 2 here. Returns the summary."""
    summary = json.loads((out / "summary.json").read_text())
    rejected = {o["left_product_id"]: o["reasons"] for o in summary["observations"]
                if o["status"] != "accepted"}
    uncommanded = {t["id"]: t["reasons"] for t in summary["targets"]
                   if t["uplink"] is None and t["verified_final_error_m"] is None}
    expected = 1 if rejected or uncommanded or summary.get("problems") else 0
    assert result.exit_code == expected, (result.output, rejected, uncommanded)
    return summary


def model_side_only(summary: dict) -> bool:
    """Every rejection of the run is by a model-side check (the detections were good)."""
    return all(r.split(" ", 1)[0] in MODEL_SIDE for o in summary["observations"]
               for r in o["reasons"] if o["status"] != "accepted")


@dataclass(frozen=True)
class CalibrationLoop:
    folder: Path
    config_path: Path
    history: Path
    calibration: Path
    calibrate_summary: dict
    plain_out: Path
    calibrated_out: Path
    calibrated_history: Path
    plain_mm: np.ndarray
    calibrated_mm: np.ndarray
    uncorrected_mm: np.ndarray


@pytest.fixture(scope="module")
def loop(tmp_path_factory) -> CalibrationLoop:
    folder = tmp_path_factory.mktemp("calibration-loop")
    config_path = folder / "sim-config.yaml"
    config_path.write_text(yaml.safe_dump(LOOP_CONFIG), encoding="utf-8")
    history = folder / "history.sqlite"
    from epec_ground.history import History

    History.open(history).close()   # the mission's history exists before its first sol
    for sol in (*HISTORY_SOLS, NEW_SOL):
        downlink = folder / "downlink" / f"sol{sol:04d}"
        made = invoke(simulate_main, "sol", "--out", downlink, "--hardware-seed",
                      HARDWARE_SEED, "--sol", sol, "--targets", TARGETS, "--json")
        assert made.exit_code == 0, made.output
        if sol == NEW_SOL:
            continue
        out = folder / "out" / f"sol{sol:04d}"
        done = invoke(correct_main, downlink, "--out", out, "--history", history, "--config",
                      config_path)
        assert model_side_only(corrected(done, out)), done.output
    cal = invoke(calibrate_main, "--history", history, "--vehicle", "MER1", "--out",
                 folder / "calibration", "--json", "--config", config_path)
    assert cal.exit_code == 0, cal.output
    summary = json.loads(cal.output)
    new = folder / "downlink" / f"sol{NEW_SOL:04d}"
    calibrated_history = folder / "calibrated-history.sqlite"
    shutil.copy(history, calibrated_history)
    plain_out, calibrated_out = folder / "out" / "plain", folder / "out" / "calibrated"
    plain = invoke(correct_main, new, "--out", plain_out, "--history", history,
                   "--config", config_path)
    calibrated = invoke(correct_main, new, "--out", calibrated_out, "--history",
                        calibrated_history, "--config", config_path,
                        "--calibration", summary["calibration_path"])
    assert model_side_only(corrected(plain, plain_out)), plain.output
    refused = {t["id"]: t["reasons"] for t in corrected(calibrated, calibrated_out)["targets"]
               if t["uplink"] is None}
    assert len(refused) <= 1, refused            # at most one target left uncommanded
    rover = SyntheticRover.from_truth(folder / "downlink" / f"truth_{NEW_SOL}.yaml")
    truth = folder / "downlink" / f"truth_{NEW_SOL}.yaml"
    runs = {}
    for name, out in (("plain", plain_out), ("calibrated", calibrated_out)):
        runs[name] = rover.execute(sorted((out / "uplink").glob("*.yaml")), truth)
    return CalibrationLoop(
        folder, config_path, history, Path(summary["calibration_path"]), summary, plain_out,
        calibrated_out, calibrated_history,
        np.array([p.final_error_m for p in runs["plain"].placements]) * 1e3,
        np.array([p.final_error_m for p in runs["calibrated"].placements]) * 1e3,
        np.array([p.uncorrected_error_m for p in runs["calibrated"].placements]) * 1e3)


def test_the_history_calibrates(loop):
    s = loop.calibrate_summary
    assert s["usable"] is True and s["sols"] == list(HISTORY_SOLS)
    assert s["observations"] >= 20
    assert s["heldout_rms_px"] < 0.5 and s["heldout_error_mm"] < 2.0


def test_calibrated_commands_beat_single_shot_epec(loop):
    assert len(loop.calibrated_mm) >= TARGETS - 1
    assert len(loop.calibrated_mm) >= len(loop.plain_mm)
    assert loop.calibrated_mm.mean() < 0.6 * loop.plain_mm.mean()
    assert loop.calibrated_mm.mean() < 0.1 * loop.uncorrected_mm.mean()


def test_calibrated_uplinks_name_the_calibration_and_its_checks(loop):
    summary = json.loads((loop.calibrated_out / "summary.json").read_text())
    assert all(t["source"] == "fresh" for t in summary["targets"] if t["status"] == "uplink")
    uplink = sorted((loop.calibrated_out / "uplink").glob("*.yaml"))[0]
    doc = yaml.safe_load(uplink.read_text())
    assert doc["calibration"]["path"] == str(loop.calibration.resolve())
    assert len(doc["calibration"]["sha256"]) == 64
    names = [c["name"] for c in doc["checks"]]
    assert "calibration_consistency" in names


def test_review_rederives_with_the_calibration_and_fails_an_edited_one(loop, tmp_path):
    uplink = sorted((loop.calibrated_out / "uplink").glob("*.yaml"))[0]
    ok = invoke(review_main, uplink, "--history", loop.calibrated_history, "--config",
                loop.config_path, "--json")
    assert ok.exit_code == 0, ok.output
    (reviewed,) = json.loads(ok.output)          # a list, one item per UPLINK
    checks = {c["name"]: c for c in reviewed["checks"]}
    assert checks["calibration"]["passed"] is True
    # the mission's file it was made with: not "another configuration" (the calibration's
    # path is in the command's recorded configuration)
    assert not any("another configuration" in n for n in reviewed["notes"]), reviewed["notes"]
    saved = loop.calibration.read_bytes()
    try:
        loop.calibration.write_bytes(saved.replace(b"usable: true", b"usable: fals"))
        edited = invoke(review_main, uplink, "--history", loop.calibrated_history,
                        "--config", loop.config_path)
        assert edited.exit_code == 1 and "DO NOT UPLINK" in edited.output
        assert "calibration" in edited.output
        loop.calibration.unlink()
        missing = invoke(review_main, uplink, "--history", loop.calibrated_history,
                         "--config", loop.config_path)
        assert missing.exit_code == 1 and "missing" in missing.output
    finally:
        loop.calibration.write_bytes(saved)


def test_a_wrong_vehicles_calibration_is_exit_2(loop, tmp_path):
    from epec_ground.calibration.run import calibrate
    from epec_ground.config import EpecConfig
    from tests.calibration.helpers import data_from, error_model, poses

    rover = SyntheticRover("MER2", "combined1", seed=3)
    em = error_model(rover)
    sols, joints, gravity = poses(rover, range(1, 5), 6)
    data = data_from(em, em.zeros(), sols, joints, gravity, 0.05)
    data = type(data)("MER2", data.sols, data.joints_rad, data.gravity, data.pixels_px,
                      data.sigma_px, data.product_ids)
    other = calibrate(data, rover.nominal_arm, rover.nominal_cameras.left,
                      rover.nominal_cameras.right, EpecConfig(), tmp_path / "mer2").path
    before = loop.calibrated_history.read_bytes()
    result = invoke(correct_main, loop.folder / "downlink" / f"sol{NEW_SOL:04d}", "--out",
                    tmp_path / "out", "--history", loop.calibrated_history, "--config",
                    loop.config_path, "--calibration", other, "--vehicle", "MER1")
    assert result.exit_code == 2 and "calibration is for MER2, not MER1" in result.output
    assert loop.calibrated_history.read_bytes() == before


def designated_earlier(source: Path, path: Path) -> Path:
    """``source``'s targets designated from earlier pairs (no fresh observation), at ``path``."""
    targets = yaml.safe_load(source.read_text())
    for t in targets["targets"]:
        t["observations"] = [f"EARLIER_{t['id']}_L", f"EARLIER_{t['id']}_R"]
    path.write_text(yaml.safe_dump(targets))
    return path


def correct_through_the_calibration(loop, downlink: Path, tmp_path: Path, config_path: Path,
                                    *args):
    """``epec-correct`` of ``downlink`` through the loop's calibration, into a copy of the
    loop's history: ``(result, summary, out, history)``, the exit code checked."""
    history = tmp_path / "history.sqlite"
    shutil.copy(loop.history, history)
    out = tmp_path / "out"
    result = invoke(correct_main, downlink, "--out", out, "--history", history, "--config",
                    config_path, "--calibration", loop.calibration, *args)
    return result, corrected(result, out), out, history


def fallback_config(loop, tmp_path) -> Path:
    """The loop's configuration with ``correction.allow_calibration_fallback``."""
    config = yaml.safe_load(loop.config_path.read_text())
    config["correction"] = {"allow_calibration_fallback": True}
    path = tmp_path / "fallback.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


def test_calibration_fallback_commands_targets_without_a_fresh_pair(loop, tmp_path):
    new = loop.folder / "downlink" / f"sol{NEW_SOL:04d}"
    targets_path = designated_earlier(new / "targets.yaml", tmp_path / "targets.yaml")
    config_path = fallback_config(loop, tmp_path)
    result, summary, out, history = correct_through_the_calibration(
        loop, new, tmp_path, config_path, "--targets", targets_path)
    uplinks = sorted((out / "uplink").glob("*.yaml"))
    assert len(uplinks) == len([t for t in summary["targets"] if t["uplink"]]) >= TARGETS - 1
    doc = yaml.safe_load(uplinks[0].read_text())
    assert doc["correction"]["source"] == "calibration"
    assert doc["correction"]["observations"] == []
    truth = loop.folder / "downlink" / f"truth_{NEW_SOL}.yaml"
    placed = SyntheticRover.from_truth(truth).execute(uplinks, truth).placements
    alone_mm = np.array([p.final_error_m for p in placed]) * 1e3
    # the nominal corrections of this hardware are 31-41 mm; from the calibration alone:
    # a few tenths
    assert alone_mm.mean() < 0.03 * loop.uncorrected_mm.mean() and alone_mm.max() < 1.5
    review = invoke(review_main, uplinks[0], "--history", history, "--config", config_path,
                    "--json")
    (reviewed,) = json.loads(review.output)      # a list, one item per UPLINK
    checks = {c["name"]: c for c in reviewed["checks"]}
    assert checks["calibration"]["passed"] is True, checks["calibration"]


def test_a_command_from_the_calibration_alone_passes_review(loop, tmp_path):
    """Review re-derives it all: the targets file in the sol's downlink folder (no
    observation of its own names the folder), the stated radius from the calibration file."""
    new = tmp_path / f"sol{NEW_SOL:04d}"
    shutil.copytree(loop.folder / "downlink" / f"sol{NEW_SOL:04d}", new)
    designated_earlier(new / "targets.yaml", new / "targets.yaml")
    config_path = fallback_config(loop, tmp_path)
    result, summary, out, history = correct_through_the_calibration(
        loop, new, tmp_path, config_path, "--operator", "ops")
    assert all(t["source"] == "calibration" for t in summary["targets"] if t["uplink"])
    uplink = sorted((out / "uplink").glob("*.yaml"))[0]
    review = invoke(review_main, uplink, "--history", history, "--config", config_path,
                    "--json", "--approve", "--reviewer", "other")
    (reviewed,) = json.loads(review.output)
    checks = {c["name"]: c for c in reviewed["checks"]}
    assert checks["designated_point"]["passed"], checks["designated_point"]
    assert checks["placement_uncertainty"]["passed"], checks["placement_uncertainty"]
    assert "from the calibration alone" in checks["placement_uncertainty"]["detail"]
    # no observation of its own: not run, not "PASS"
    assert all(checks[n]["passed"] is None for n in ("observation", "gravity", "joint_branch"))
    assert review.exit_code == 0, review.output


# --- issue 26 items 1 and 10: the calibration's provenance and age (SPEC §8) -----------------


def _rewritten(source: Path, dest: Path, edit) -> Path:
    """A forger's calibration: ``source`` edited, then written with the tool's own writer
    (digest recomputed, canonical form, same id)."""
    from epec_ground.calibration.file_format import (
        CALIBRATION_SCHEMA,
        MAX_CALIBRATION_BYTES,
        write_calibration,
    )
    from epec_ground.uplink import read_digested

    raw, _content, _digest = read_digested(source, CALIBRATION_SCHEMA, MAX_CALIBRATION_BYTES)
    edit(raw)
    dest.parent.mkdir(parents=True, exist_ok=True)
    write_calibration(dest, raw)
    return dest


def _calibrate(history: Path, out: Path, *args) -> tuple[int, Path]:
    result = invoke(calibrate_main, "--history", history, "--vehicle", "MER1", "--out", out,
                    "--json", *args)
    assert result.exit_code in (0, 1), result.output
    return result.exit_code, Path(json.loads(result.stdout)["calibration_path"])


def _move_2mm(raw: dict) -> None:
    moved = next(p for p in raw["parameters"] if p["free"] and "_m[" in p["name"])
    moved["delta"] += 0.002


def _made_usable(raw: dict) -> None:
    raw["usable"], raw["reasons"] = True, []


def test_a_forged_calibration_is_refused_and_never_go(loop, tmp_path, monkeypatch):
    """Item 1. Before: an unusable calibration rewritten with the tool's own writer as
    ``usable: true``, or one with a parameter moved 2 mm (digest recomputed), was accepted
    by ``epec-correct --calibration``, and ``epec-review`` of an uplink made with a forged
    file said "GO": the history records the genuine file's sha256 for that id, and neither
    command compared. Now correct refuses (exit 2, the history unchanged) and review says
    DO NOT UPLINK."""
    import importlib

    from epec_ground.calibration.file_format import read_calibration

    selection = importlib.import_module("epec_ground.calibration.selection")
    decide = importlib.import_module("epec_ground.pipeline.decide")

    history = tmp_path / "history.sqlite"
    shutil.copy(loop.calibrated_history, history)
    code, unusable = _calibrate(history, tmp_path / "short", "--to-sol", HISTORY_SOLS[1])
    assert code == 1
    forged = {
        "usable": _rewritten(unusable, tmp_path / "f1" / unusable.name, _made_usable),
        "moved": _rewritten(loop.calibration, tmp_path / "f2" / loop.calibration.name,
                            _move_2mm),
        "reworded": _rewritten(loop.calibration, tmp_path / "f3" / loop.calibration.name,
                               lambda raw: raw["provenance"].update(software_version="9.9")),
    }
    new = loop.folder / "downlink" / f"sol{NEW_SOL:04d}"
    before = history.read_bytes()
    for name, path in forged.items():
        assert read_calibration(path).usable, name        # a valid digest, usable
        refused = invoke(correct_main, new, "--out", tmp_path / f"out-{name}", "--history",
                         history, "--config", loop.config_path, "--calibration", path)
        assert refused.exit_code == 2, (name, refused.output)
        assert "is not the file the history recorded under that id" in refused.output, name
        assert "edited or forged" in refused.output
        assert history.read_bytes() == before
        assert not (tmp_path / f"out-{name}").exists()
    # the forger's own copy of the code (no provenance check) issues a command anyway
    monkeypatch.setattr(selection, "recorded_calibration", lambda doc, history: [])
    monkeypatch.setattr(decide, "recorded_calibration", lambda doc, history: [])
    out = tmp_path / "out"
    made = invoke(correct_main, new, "--out", out, "--history", history, "--config",
                  loop.config_path, "--calibration", forged["reworded"])
    monkeypatch.undo()
    assert made.exit_code in (0, 1), made.output
    uplink = sorted((out / "uplink").glob("*.yaml"))[0]
    reviewed = invoke(review_main, uplink, "--history", history, "--config",
                      loop.config_path, "--json")
    assert reviewed.exit_code == 1, reviewed.output
    (item,) = json.loads(reviewed.output)
    assert item["failed"] == ["calibration"], item["failed"]
    check = next(c for c in item["checks"] if c["name"] == "calibration")
    assert "is not the file the history recorded under that id" in check["detail"]


def test_a_calibration_that_saw_the_sol_is_refused_and_an_old_one_warned(loop, tmp_path):
    """Item 10 (issue 29 item 4). Before: a calibration fitted on sols 101-105 corrected sol
    105 (and 103) silently, and one fitted to sol 104 corrected sol 106 without a word on
    its age or on sol 105's observations it never saw."""
    history = tmp_path / "history.sqlite"
    shutil.copy(loop.calibrated_history, history)
    before = history.read_bytes()
    for sol in (HISTORY_SOLS[-1], HISTORY_SOLS[2]):
        seen = loop.folder / "downlink" / f"sol{sol:04d}"
        refused = invoke(correct_main, seen, "--out", tmp_path / f"out{sol}", "--history",
                         history, "--config", loop.config_path, "--calibration",
                         loop.calibration)
        assert refused.exit_code == 2, refused.output
        assert (f"was fitted on sols {HISTORY_SOLS[0]}-{HISTORY_SOLS[-1]}, which include or "
                f"follow sol {sol}") in refused.output
        assert history.read_bytes() == before
    # in a batch, the refused sol's line names its folder (the reason names the calibration)
    seen = loop.folder / "downlink" / f"sol{HISTORY_SOLS[-1]:04d}"
    batch = invoke(correct_main, seen, loop.folder / "downlink" / f"sol{HISTORY_SOLS[2]:04d}",
                   "--out", tmp_path / "batch", "--history", history, "--config",
                   loop.config_path, "--calibration", loop.calibration)
    assert batch.exit_code == 2
    (line,) = [t for t in batch.stderr.splitlines() if f"follow sol {HISTORY_SOLS[-1]}" in t]
    assert line.endswith(f"(downlink {seen})"), line
    code, older = _calibrate(history, tmp_path / "older", "--to-sol", HISTORY_SOLS[-2])
    assert code == 0
    config = yaml.safe_load(loop.config_path.read_text())
    config["calibration"] = {"max_age_sols": 1}
    config_path = tmp_path / "config.yaml"
    config_path.write_text(yaml.safe_dump(config))
    new = loop.folder / "downlink" / f"sol{NEW_SOL:04d}"
    warned = invoke(correct_main, new, "--out", tmp_path / "out", "--history", history,
                    "--config", config_path, "--calibration", older)
    assert warned.exit_code in (0, 1), warned.output
    warnings = [line for line in warned.output.splitlines() if "warning:" in line]
    cal_id = yaml.safe_load(older.read_text())["id"]
    assert warnings == [
        f"MER1 sol {NEW_SOL}: warning: calibration {cal_id} is 2 sols old at sol {NEW_SOL} "
        f"(its last sol is {HISTORY_SOLS[-2]}; calibration.max_age_sols 1): the hardware may "
        "have drifted since; run epec-calibrate again",
        f"MER1 sol {NEW_SOL}: warning: calibration {cal_id} (last sol {HISTORY_SOLS[-2]}) is "
        f"missing the newer observations the history holds (sol {HISTORY_SOLS[-1]}): "
        "epec-calibrate would use them"], warned.output
    page = (tmp_path / "out" / "report.html").read_text()     # the report says so too
    assert f"calibration {cal_id} is 2 sols old at sol {NEW_SOL}" in page
    assert "is missing the newer observations the history holds" in page


def test_no_command_from_the_calibration_alone_when_the_sols_pairs_contradict_it(
        loop, tmp_path):
    """A sol imaged on other hardware (another rover's arm and cameras): its pairs fail the
    ray gap, so they are rejected, left out of the sol-level test (a ray gap is no
    command-side check) and their targets have no fresh observation. The calibration
    fallback commanded them from the calibration alone anyway (0.1 mm stated, 35 mm true:
    the sol's own images said otherwise); now a trusted pair whose correction fails the
    calibration's test of one pair stops every such command of the sol. (The negative
    control, healthy hardware: test_calibration_fallback_commands_targets_without_a_fresh_pair.)"""
    new = tmp_path / f"sol{NEW_SOL:04d}"
    made = invoke(simulate_main, "sol", "--out", new, "--hardware-seed", HARDWARE_SEED + 1,
                  "--sol", NEW_SOL, "--targets", 3, "--json")
    assert made.exit_code == 0, made.output
    config = yaml.safe_load(fallback_config(loop, tmp_path).read_text())
    config["checks"]["max_ray_gap_m"] = 0.003        # the default: this hardware misses it
    config_path = tmp_path / "strict.yaml"
    config_path.write_text(yaml.safe_dump(config))
    result, summary, out, history = correct_through_the_calibration(
        loop, new, tmp_path, config_path, "--operator", "ops")
    gaps = [o for o in summary["observations"] if o["status"] == "rejected"
            and any(r.startswith("ray_gap ") for r in o["reasons"])]
    # the sol's own evidence, and not in the sol-level test (a ray gap: not command side)
    assert len(gaps) >= len(summary["observations"]) - 1, summary["observations"]
    assert not any((out / "uplink").glob("*.yaml"))
    assert all(t["uplink"] is None for t in summary["targets"]), summary["targets"]
    why = " ".join(r for t in summary["targets"] for r in t["reasons"])
    assert "the sol's own pairs contradict it" in why
    assert "none is commanded from the calibration alone" in why and "Mahalanobis²" in why
    assert "hardware may have changed since calibration MER1_calibration_sol0105" in \
        result.stderr, result.stderr
    assert "nothing is commanded from it alone for T1, T2, T3" in result.stderr
    assert result.exit_code == 1


def test_a_calibration_of_another_nominal_arm_is_exit_2(loop, tmp_path):
    """``--arm`` another nominal arm than the calibration's: every product got the line
    "calibration was made for another nominal arm model", exit 1, and the sol was recorded
    (0 pairs); it is the sol's usage (SPEC §4: one line, exit 2, the history unchanged)."""
    from epec_ground.arm import load_arm

    arm = load_arm("MER1")
    tweaked = {
        "schema": "epec-arm/1", "name": "MER1 tweaked", "vehicle": "MER1",
        "dh": {"a_m": arm.a_m.tolist(), "d_m": (arm.d_m + [0.001, 0, 0, 0, 0]).tolist(),
               "alpha_rad": arm.alpha_rad.tolist(),
               "theta_offset_rad": arm.theta_offset_rad.tolist()},
        "base": {"translation_m": arm.rover_T_base[:3, 3].tolist(),
                 "rotation": arm.rover_T_base[:3, :3].tolist()},
        "tools": {k: {"length_m": v.length_m, "angle_rad": v.angle_rad}
                  for k, v in arm.tools.items()},
        "placement_requirement_m": arm.placement_requirement_m,
        "joint_limits_rad": arm.joint_limits_rad.tolist(),
        "sag": {"gravity_mps2": arm.gravity_mps2, "link_mass_kg": arm.link_mass_kg.tolist(),
                "link_com_m": arm.link_com_m.tolist(),
                "joint_stiffness_nm_per_rad": arm.joint_stiffness_nm_per_rad.tolist()}}
    arm_path = tmp_path / "arm.yaml"
    arm_path.write_text(yaml.safe_dump(tweaked, sort_keys=False))
    before = loop.calibrated_history.read_bytes()
    out = tmp_path / "out"
    result = invoke(correct_main, loop.folder / "downlink" / f"sol{NEW_SOL:04d}", "--out",
                    out, "--history", loop.calibrated_history, "--config", loop.config_path,
                    "--calibration", loop.calibration, "--arm", arm_path)
    assert result.exit_code == 2, result.output
    assert result.stderr.count("\n") == 1 and loop.calibration.name in result.stderr
    assert "another nominal arm model (Opportunity IDD), not MER1 tweaked" in result.stderr
    assert loop.calibrated_history.read_bytes() == before and not out.exists()
