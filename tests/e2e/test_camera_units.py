"""A calibration is tied to the camera units its sols were imaged by (issue 29 item 2, SPEC
§8): the products' ``INSTRUMENT_SERIAL_NUMBER`` is recorded per observation, the calibration
file names each eye's units, and a sol whose label names another unit in an eye is a
hardware change on the first sol that images it, whatever its rings show: no command
through the calibration (fresh or from the calibration alone), and the sol's line "hardware
may have changed since calibration <id>"."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

from epec_ground.calibration.file_format import CAMERA_CHANGED, read_calibration
from epec_ground.cli.calibrate import main as calibrate_main
from epec_ground.cli.correct import main as correct_main
from epec_ground.cli.simulate import main as simulate_main
from epec_ground.downlink.pds3 import read_pds3, write_pds3
from tests.e2e.test_calibration_loop import LOOP_CONFIG, corrected, invoke

pytestmark = pytest.mark.slow

HARDWARE_SEED = 21
HISTORY_SOLS = (101, 102, 103, 104, 105)
NEW_SOL = 106
UNITS = {"LEFT": "120", "RIGHT": "121"}


def relabelled(folder: Path, units: dict[str, str], models: dict | None = None) -> None:
    """Every product of ``folder`` written again with its camera unit in the label (as a
    real EDR carries it; the simulator's products do not say), and the camera model of an
    eye in ``models`` instead of its own."""
    for path in sorted(folder.glob("*.IMG")):
        p = read_pds3(path)
        write_pds3(path, p.image_dn, product_id=p.product_id, vehicle=p.vehicle,
                   instrument_id=p.instrument, sol=p.sol, sclk_s=p.sclk_s,
                   motion_counter=p.motion_counter,
                   camera_model=(models or {}).get(p.eye, p.camera_model),
                   joints_rad=p.joints_rad, gravity=p.gravity,
                   extra={"INSTRUMENT_SERIAL_NUMBER": units[p.eye]})


@dataclass(frozen=True)
class Units:
    folder: Path
    config_path: Path
    history: Path
    calibration: Path


@pytest.fixture(scope="module")
def units(tmp_path_factory) -> Units:
    from epec_ground.history import History

    folder = tmp_path_factory.mktemp("camera-units")
    config_path = folder / "config.yaml"
    config_path.write_text(yaml.safe_dump(LOOP_CONFIG), encoding="utf-8")
    history = folder / "history.sqlite"
    History.open(history).close()
    for sol in (*HISTORY_SOLS, NEW_SOL):
        downlink = folder / "downlink" / f"sol{sol:04d}"
        made = invoke(simulate_main, "sol", "--out", downlink, "--hardware-seed",
                      HARDWARE_SEED, "--sol", sol, "--targets", 4, "--json")
        assert made.exit_code == 0, made.output
        relabelled(downlink, UNITS)
        if sol != NEW_SOL:
            out = folder / "out" / f"sol{sol:04d}"
            invoke(correct_main, downlink, "--out", out, "--history", history, "--config",
                   config_path)
    cal = invoke(calibrate_main, "--history", history, "--vehicle", "MER1", "--out",
                 folder / "calibration", "--json", "--config", config_path)
    assert cal.exit_code == 0, cal.output
    path = Path(json.loads(cal.stdout)["calibration_path"])
    page = (path.parent / "calibration.html").read_text()
    assert "FRONT_HAZCAM: left unit 120, right unit 121" in page
    shown = invoke(calibrate_main, "--history", history, "--vehicle", "MER1", "--out",
                   folder / "calibration", "--config", config_path)    # the same fit again
    assert shown.exit_code == 0, shown.output
    assert "fitted on FRONT_HAZCAM: left unit 120, right unit 121" in shown.output
    return Units(folder, config_path, history, path)


def _correct(units: Units, tmp_path: Path, right_unit: str, *args, models=None):
    import shutil

    downlink = tmp_path / f"sol{NEW_SOL:04d}"
    shutil.copytree(units.folder / "downlink" / f"sol{NEW_SOL:04d}", downlink)
    relabelled(downlink, {**UNITS, "RIGHT": right_unit}, models)
    history = tmp_path / "history.sqlite"
    shutil.copy(units.history, history)
    out = tmp_path / "out"
    result = invoke(correct_main, downlink, "--out", out, "--history", history, "--config",
                    units.config_path, "--calibration", units.calibration, *args)
    return result, corrected(result, out), out, history


def test_the_history_and_the_calibration_name_the_units(units):
    from epec_ground.history import History

    with History.open(units.history, create=False) as history:
        seen = {(o.camera, o.left_serial_number, o.right_serial_number)
                for o in history.observations("MER1")}
    assert seen == {("FRONT_HAZCAM", "120", "121")}
    doc = read_calibration(units.calibration)
    assert (doc.nominal.camera, doc.nominal.left.serial_numbers,
            doc.nominal.right.serial_numbers) == ("FRONT_HAZCAM", ("120",), ("121",))


def test_the_same_units_are_commanded_through_the_calibration(units, tmp_path):
    result, summary, out, _ = _correct(units, tmp_path, UNITS["RIGHT"])
    assert "hardware may have changed" not in result.stderr, result.stderr
    commanded = [t for t in summary["targets"] if t["uplink"] is not None]
    assert len(commanded) >= 3, summary["targets"]
    assert all(CAMERA_CHANGED not in r for t in summary["targets"] for r in t["reasons"])


def test_another_unit_in_an_eye_is_flagged_on_its_first_sol(units, tmp_path):
    """The right eye's products name unit 130: no calibrated command, the reason names the
    unit and the calibration's, and the sol's hardware line says it."""
    result, summary, out, history = _correct(units, tmp_path, "130")
    assert not any((out / "uplink").glob("*.yaml"))
    assert all(t["uplink"] is None for t in summary["targets"]), summary["targets"]
    why = [r for t in summary["targets"] for r in t["reasons"]]
    assert all(any(f"{CAMERA_CHANGED}: right unit 130 (calibrated: 121)" in r for r in t["reasons"])
               for t in summary["targets"]), why
    doc = read_calibration(units.calibration)
    assert (f"hardware may have changed since calibration {doc.id}: the sol's labels name "
            "another camera than it was fitted on: nothing is commanded through it for T1, "
            "T2, T3, T4") in result.stderr, result.stderr
    assert result.exit_code == 1
    from epec_ground.arm import load_arm
    from epec_ground.calibration.drift import calibration_residuals
    from epec_ground.history import History

    with History.open(history, create=False) as h:     # recorded as the label said
        assert {o.right_serial_number for o in h.observations("MER1", NEW_SOL, NEW_SOL)} \
            == {"130"}
        # epec-trend --calibration's drift shows the new unit's sol beside the others
        drift = calibration_residuals(h, doc, load_arm("MER1"))
        assert [r.sol for r in drift] == [*HISTORY_SOLS, NEW_SOL]


def test_no_command_from_the_calibration_alone_from_another_unit(units, tmp_path):
    """Targets designated from earlier pairs under the calibration fallback: the sol's own
    pairs, from another unit, stop every command from the calibration alone."""
    from tests.e2e.test_calibration_loop import designated_earlier

    config = yaml.safe_load(units.config_path.read_text())
    config["correction"] = {"allow_calibration_fallback": True}
    fallback = tmp_path / "fallback.yaml"
    fallback.write_text(yaml.safe_dump(config))
    targets = designated_earlier(units.folder / "downlink" / f"sol{NEW_SOL:04d}" /
                                 "targets.yaml", tmp_path / "earlier.yaml")
    result, summary, out, _ = _correct(
        Units(units.folder, fallback, units.history, units.calibration), tmp_path, "130",
        "--targets", targets)
    assert all(t["uplink"] is None for t in summary["targets"]), summary["targets"]
    why = " ".join(r for t in summary["targets"] for r in t["reasons"])
    assert "the sol's own pairs contradict it" in why and CAMERA_CHANGED in why, why
    assert ("the sol's labels name another camera than it was fitted on: nothing is "
            "commanded through it for T1, T2, T3, T4") in result.stderr, result.stderr


def test_another_camera_model_in_the_labels_is_flagged_on_its_first_sol(units, tmp_path):
    """The same unit, its labels carrying another right camera model (a swapped camera
    model file): the calibration was fitted through the old one; nothing is commanded
    through it, and the line says which model."""
    from epec_ground.calibration.camera_change import perturb_intrinsics
    from epec_ground.calibration.nominal_digests import camera_sha256

    right = read_pds3(next((units.folder / "downlink" / f"sol{NEW_SOL:04d}").glob(
        "*R*.IMG"))).camera_model
    assert right is not None
    other = perturb_intrinsics(right, 2.0, 0.0, 2.0, 0.0)
    result, summary, out, _ = _correct(units, tmp_path, UNITS["RIGHT"],
                                       models={"RIGHT": other})
    assert all(t["uplink"] is None for t in summary["targets"]), summary["targets"]
    doc = read_calibration(units.calibration)
    word = (f"{CAMERA_CHANGED}: FRONT_HAZCAM right camera model {camera_sha256(other)[:12]} "
            f"in its labels (calibrated: {doc.nominal.right.sha256[:12]})")
    measured = [t for t in summary["targets"]
                if not any(r.startswith("no accepted observation") for r in t["reasons"])]
    assert len(measured) >= 3, summary["targets"]
    assert all(any(word in r for r in t["reasons"]) for t in measured), summary["targets"]
    assert f"hardware may have changed since calibration {doc.id}" in result.stderr


def test_review_refuses_a_calibrated_command_whose_pair_was_another_unit(units, tmp_path):
    """``epec-review``'s calibration check asks the recorded observation's labels as
    ``epec-correct`` does: a calibrated uplink of the sol (made when its pair named the
    calibrated unit) reviewed against a history whose record of that pair names another
    unit fails, naming it; against its own history it passes."""
    from epec_ground.arm import load_arm
    from epec_ground.config import load_config
    from epec_ground.history import History
    from epec_ground.review.calibration import check_calibration
    from epec_ground.uplink.schema import read_uplink

    _r, _s, out, same_history = _correct(units, tmp_path / "same", UNITS["RIGHT"])
    _r, _s, _o, swapped_history = _correct(units, tmp_path / "swapped", "130")
    uplink = read_uplink(sorted((out / "uplink").glob("*.yaml"))[0])
    arm, config = load_arm("MER1"), load_config(units.config_path)
    for history_path, passes in ((same_history, True), (swapped_history, False)):
        with History.open(history_path, create=False) as history:
            (check,) = check_calibration(uplink, arm, config, history)
        assert check.passed is passes, check
    assert f"{CAMERA_CHANGED}: right unit 130 (calibrated: 121)" in check.detail
