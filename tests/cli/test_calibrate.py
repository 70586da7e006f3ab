"""``epec-calibrate``: the history in, the file, page, history record and exit codes out."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from epec_ground.calibration.file_format import read_calibration
from epec_ground.cli.calibrate import main
from epec_ground.history import History
from epec_ground.sim.rover import SyntheticRover
from tests.calibration.helpers import data_from, error_model, poses, write_history


@pytest.fixture(scope="module")
def histories(tmp_path_factory):
    rover = SyntheticRover("MER1", "combined1", seed=6)
    em = error_model(rover)
    sols, joints, gravity = poses(rover, range(400, 405), 8)
    truth = np.random.default_rng(12).normal(size=em.size) * em.prior_sigma * em.free
    root = tmp_path_factory.mktemp("histories")
    good = data_from(em, truth, sols, joints, gravity, 0.05, noise_px=0.05, seed=2)
    # the hardware is the nominal models: no calibration can beat them held out
    exact = data_from(em, em.zeros(), sols, joints, gravity, 0.05, noise_px=0.05, seed=2)
    return (write_history(root / "good.sqlite", em, good, rejected_every=7),
            write_history(root / "exact.sqlite", em, exact))


def run(*args):
    result = CliRunner().invoke(main, [str(a) for a in args])
    assert "Traceback" not in result.output
    return result


def test_usable_calibration_json_file_and_history(histories, tmp_path):
    good, _exact = histories
    result = run("--history", good, "--vehicle", "mer1", "--out", tmp_path, "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert list(summary) == ["calibration_path", "observations", "sols", "fit_rms_px",
                             "heldout_rms_px", "heldout_error_mm", "condition_number",
                             "usable"]
    assert summary["usable"] is True
    assert summary["observations"] == 40 - len(range(0, 40, 7))   # rejected ones left out
    assert summary["sols"] == [400, 401, 402, 403, 404]
    assert summary["calibration_path"].endswith("MER1_calibration_sol0404.yaml")
    doc = read_calibration(summary["calibration_path"], vehicle="MER1")
    assert (tmp_path / "calibration.html").is_file()
    with History.open(good, create=False) as history:
        (recorded,) = history.calibrations("MER1")
    assert recorded.calibration_id == doc.id and recorded.usable == 1
    assert recorded.sha256 == doc.sha256
    # a rerun writes the same bytes and does not duplicate the record
    again = run("--history", good, "--vehicle", "MER1", "--out", tmp_path, "--json")
    assert again.exit_code == 0
    with History.open(good, create=False) as history:
        assert len(history.calibrations("MER1")) == 1


def test_not_usable_is_exit_1_with_reasons(histories, tmp_path):
    _good, exact = histories
    result = run("--history", exact, "--vehicle", "MER1", "--out", tmp_path)
    assert result.exit_code == 1, result.output
    assert "NOT USABLE" in result.output and "not better than the nominal models" in result.output
    assert read_calibration(tmp_path / "MER1_calibration_sol0404.yaml").usable is False
    scripted = run("--history", exact, "--vehicle", "MER1", "--out", tmp_path, "--json")
    assert scripted.exit_code == 1 and json.loads(scripted.stdout)["usable"] is False
    assert "not usable: held-out pixels not better than the nominal" in scripted.stderr
    # epec-correct never uses it (exit 2 before anything is read or written)
    from epec_ground.base.errors import InputError
    from epec_ground.calibration.selection import calibration_file
    from epec_ground.config import EpecConfig

    config = EpecConfig().model_copy(update={"calibration": EpecConfig().calibration.model_copy(
        update={"path": str(tmp_path / "MER1_calibration_sol0404.yaml")})})
    with pytest.raises(InputError, match="calibration is not usable"):
        calibration_file(config, "MER1")


def test_bad_usage_is_exit_2(histories, tmp_path):
    good, _exact = histories
    missing = run("--history", tmp_path / "none.sqlite", "--vehicle", "MER1", "--out", tmp_path)
    assert missing.exit_code == 2 and "no such history" in missing.output
    assert not (tmp_path / "none.sqlite").exists()
    nothing = run("--history", good, "--vehicle", "MER2", "--out", tmp_path)
    assert nothing.exit_code == 2 and "no accepted observation" in nothing.output
    window = run("--history", good, "--vehicle", "MER1", "--out", tmp_path,
                 "--from-sol", "9", "--to-sol", "3")
    assert window.exit_code == 2
    assert run("--history", good, "--out", tmp_path).exit_code == 2   # --vehicle required


def test_detections_rejected_only_by_model_side_checks_are_used():
    from types import SimpleNamespace

    from epec_ground.calibration.observations import usable_detection

    def rec(status, *reasons):
        return SimpleNamespace(status=status, reasons=reasons)

    assert usable_detection(rec("accepted"))
    assert usable_detection(rec("rejected", "correction_magnitude 34.71 mm (limit 30 mm)"))
    assert usable_detection(rec("rejected", "correction_magnitude 31 mm (limit 30 mm)",
                                "vicinity 7.4 mm (limit 4 mm): median of 3"))
    assert not usable_detection(rec("rejected", "ray_gap 31.2 mm (limit 25 mm)"))
    assert not usable_detection(rec("rejected", "correction_magnitude 31 mm (limit 30 mm)",
                                    "score_left 0.52 (limit 0.77)"))
    assert not usable_detection(rec("rejected"))


def test_a_history_that_fails_its_hash_chain_is_not_fitted(histories, tmp_path):
    """A detection shifted with plain SQL would bend the fitted models: epec-calibrate
    verifies the chain of the sols it fits (issue 13) and writes nothing (exit 2)."""
    import shutil
    import sqlite3

    good, _exact = histories
    tampered = shutil.copy(good, tmp_path / "tampered.sqlite")
    conn = sqlite3.connect(tampered)
    conn.execute("UPDATE observations SET left_px_json = '[600.0, 400.0]' WHERE sol = 402")
    conn.commit()
    conn.close()
    result = run("--history", tampered, "--vehicle", "MER1", "--out", tmp_path / "cal")
    assert result.exit_code == 2
    assert "fails its hash chain" in result.output and "MER1 sol 402" in result.output
    assert not (tmp_path / "cal").exists() or not any((tmp_path / "cal").iterdir())


def test_the_sol_window_includes_both_ends(histories):
    """``--from-sol``/``--to-sol`` are inclusive: 401..403 fits sols 401, 402 and 403, and
    a one-sol window its sol."""
    from epec_ground.calibration.observations import calibration_data

    good, _exact = histories
    with History.open(good, create=False) as history:
        assert calibration_data(history, "MER1", 401, 403).data.sol_list == [401, 402, 403]
        assert calibration_data(history, "MER1", 402, 402).data.sol_list == [402]
        assert calibration_data(history, "MER1", None, 401).data.sol_list == [400, 401]
        assert calibration_data(history, "MER1", 403, None).data.sol_list == [403, 404]


def test_one_history_one_file_and_a_file_is_never_replaced(histories, tmp_path,
                                                            monkeypatch):
    """The provenance recorded ``--history`` as typed: ``h.sqlite`` and ``$PWD/h.sqlite``
    gave two files of one id; and another fit of the same last sol into the same folder
    silently replaced a file that commands name (review: "not the one the command was made
    with")."""
    import shutil

    good, _exact = histories
    shutil.copy(good, tmp_path / "h.sqlite")
    monkeypatch.chdir(tmp_path)
    first = run("--history", "h.sqlite", "--vehicle", "MER1", "--out", "cal", "--json")
    assert first.exit_code == 0, first.output
    path = tmp_path / "cal" / "MER1_calibration_sol0404.yaml"
    written = path.read_bytes()
    assert str(tmp_path / "h.sqlite").encode() in written          # the file's real path
    again = run("--history", tmp_path / "h.sqlite", "--vehicle", "MER1", "--out", "cal")
    assert again.exit_code == 0 and path.read_bytes() == written
    with History.open(tmp_path / "h.sqlite", create=False) as history:
        recorded = history.calibrations("MER1")
    other = run("--history", "h.sqlite", "--vehicle", "MER1", "--out", "cal",
                "--from-sol", "401")
    assert other.exit_code == 2, other.output
    assert "holds calibration MER1_calibration_sol0404_" in other.stderr
    assert "which commands may name: not replaced" in other.stderr and path.name in other.stderr
    assert path.read_bytes() == written
    with History.open(tmp_path / "h.sqlite", create=False) as history:
        assert history.calibrations("MER1") == recorded              # nothing recorded


def test_a_calibration_that_is_not_usable_is_replaced(histories, tmp_path):
    """NOT USABLE, then the fit again with more data or another configuration into the
    same folder: epec-correct never uses a file that is not usable, so it is replaced."""
    good, exact = histories
    assert run("--history", exact, "--vehicle", "MER1", "--out", tmp_path).exit_code == 1
    path = tmp_path / "MER1_calibration_sol0404.yaml"
    assert read_calibration(path).usable is False
    assert run("--history", good, "--vehicle", "MER1", "--out", tmp_path).exit_code == 0
    assert read_calibration(path).usable is True


def test_one_calibration_one_camera_and_its_units(tmp_path):
    """Sols whose labels name another unit in an eye than the latest sol's (the rover's
    hardware now) are left out of the fit, with a note (another unit has errors of its
    own); the file names the camera and units kept."""
    from epec_ground.calibration.observations import calibration_data

    rover = SyntheticRover("MER1", "combined1", seed=6)
    em = error_model(rover)
    sols, joints, gravity = poses(rover, range(400, 405), 8)
    data = data_from(em, em.zeros(), sols, joints, gravity, 0.05, noise_px=0.05, seed=2)
    path = write_history(tmp_path / "h.sqlite", em, data, units=lambda sol: (
        "FRONT_HAZCAM", "120", "121" if sol < 403 else "130"))
    with History.open(path, create=False) as history:
        found = calibration_data(history, "MER1")
    assert found.data.sol_list == [403, 404]
    assert found.data.camera == "FRONT_HAZCAM"
    assert found.data.camera_units() == {"left": ["120"], "right": ["130"]}
    assert ("24 observations taken by other cameras or camera units were left out (kept: "
            "FRONT_HAZCAM, left unit 120, right unit 130)") in found.notes
    result = run("--history", path, "--vehicle", "MER1", "--out", tmp_path / "c", "--json")
    assert "note: 24 observations taken by other cameras" in result.stderr


def test_observations_recorded_before_the_units_were_kept_go_with_any(tmp_path):
    """A mission that upgraded mid-way: sols recorded before migration 7 name no camera or
    unit, the later ones do; all of them are fitted, and the file names the units."""
    from epec_ground.calibration.observations import calibration_data

    rover = SyntheticRover("MER1", "combined1", seed=6)
    em = error_model(rover)
    sols, joints, gravity = poses(rover, range(400, 405), 8)
    data = data_from(em, em.zeros(), sols, joints, gravity, 0.05, noise_px=0.05, seed=2)
    path = write_history(tmp_path / "h.sqlite", em, data, units=lambda sol: (
        (None, None, None) if sol < 403 else ("FRONT_HAZCAM", "120", "121")))
    with History.open(path, create=False) as history:
        found = calibration_data(history, "MER1")
    assert found.data.sol_list == [400, 401, 402, 403, 404]
    assert found.notes == ("24 observations name no camera unit (recorded before migration "
                           "7, or labels that do not say): fitted as left unit 120, right "
                           "unit 121; if the camera changed since them, --from-sol the "
                           "first sol after it",)
    assert found.data.camera == "FRONT_HAZCAM"
    assert found.data.camera_units() == {"left": ["120"], "right": ["121"]}
    # then the right unit changed (sol 404): the sols before the last one naming another
    # unit are the old hardware's, named or not
    path = write_history(tmp_path / "swapped.sqlite", em, data, units=lambda sol: (
        (None, None, None) if sol < 403 else ("FRONT_HAZCAM", "120",
                                              "121" if sol == 403 else "130")))
    with History.open(path, create=False) as history:
        found = calibration_data(history, "MER1")
    assert found.data.sol_list == [404]
    assert found.data.camera_units() == {"left": ["120"], "right": ["130"]}
