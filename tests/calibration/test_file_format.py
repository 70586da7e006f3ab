"""The epec-calibration/1 file: written, read back, digest-protected, bound to its models."""

from __future__ import annotations

import numpy as np
import pytest

from epec_ground.base.errors import InputError, TamperError
from epec_ground.calibration.file_format import read_calibration
from epec_ground.calibration.run import calibrate
from epec_ground.config import EpecConfig
from epec_ground.sim.rover import SyntheticRover

from .helpers import data_from, error_model, poses


@pytest.fixture(scope="module")
def outcome(tmp_path_factory):
    rover = SyntheticRover("MER1", "combined1", seed=3)
    em = error_model(rover)
    sols, joints, gravity = poses(rover, range(200, 204), 8)
    truth = np.random.default_rng(4).normal(size=em.size) * em.prior_sigma * em.free
    data = data_from(em, truth, sols, joints, gravity, 0.05, noise_px=0.05)
    out = tmp_path_factory.mktemp("cal")
    result = calibrate(data, rover.nominal_arm, rover.nominal_cameras.left,
                       rover.nominal_cameras.right, EpecConfig(), out,
                       inputs=[{"path": "epec-history.sqlite", "sha256": "0" * 64}])
    return rover, em, result


def test_file_and_page_are_written_with_the_spec_summary(outcome):
    _rover, _em, result = outcome
    assert result.path.name == "MER1_calibration_sol0203.yaml"
    assert result.report_path.name == "calibration.html"
    html = result.report_path.read_text()
    assert "USABLE" in html and "MER1_calibration_sol0203.yaml" in html
    for png in ("MER1_calibration_sol0203_residuals.png",
                "MER1_calibration_sol0203_parameters.png"):
        assert (result.path.parent / png).stat().st_size > 1000
    summary = result.summary()
    assert list(summary) == ["calibration_path", "observations", "sols", "fit_rms_px",
                             "heldout_rms_px", "heldout_error_mm", "condition_number",
                             "usable"]
    assert summary["usable"] is True and summary["observations"] == 32
    assert summary["sols"] == [200, 201, 202, 203]
    assert summary["heldout_rms_px"] < 0.2 and summary["heldout_error_mm"] < 2.0


def test_read_back_gives_the_fitted_models(outcome):
    rover, em, result = outcome
    doc = read_calibration(result.path, vehicle="MER1")
    assert doc.digest == result.digest and doc.usable
    cal = doc.calibrated(rover.nominal_arm, rover.nominal_cameras.left,
                         rover.nominal_cameras.right)
    np.testing.assert_array_equal(cal.delta, result.result.delta)
    free = em.free
    np.testing.assert_array_equal(cal.covariance[np.ix_(free, free)],
                                  result.result.determined_covariance[np.ix_(free, free)])
    assert doc.reference()["id"] == doc.id and len(doc.reference()["sha256"]) == 64
    left, right = doc.nominal_cameras()
    assert left == rover.nominal_cameras.left and right == rover.nominal_cameras.right


def test_every_edit_is_caught(outcome, tmp_path):
    _rover, _em, result = outcome
    data = result.path.read_bytes()
    for offset in (10, len(data) // 2, len(data) - 30):
        edited = bytearray(data)
        edited[offset] = ord("7") if edited[offset] != ord("7") else ord("8")
        path = tmp_path / f"edited_{offset}.yaml"
        path.write_bytes(bytes(edited))
        with pytest.raises(TamperError):
            read_calibration(path)


def test_wrong_vehicle_and_other_models_are_refused(outcome):
    rover, _em, result = outcome
    with pytest.raises(InputError, match="calibration is for MER1, not MER2"):
        read_calibration(result.path, vehicle="MER2")
    doc = read_calibration(result.path)
    from epec_ground.arm import load_arm

    with pytest.raises(InputError, match="the arm is MER2"):
        doc.error_model(load_arm("MER2"), rover.nominal_cameras.left,
                        rover.nominal_cameras.right)
    moved = rover.nominal_cameras.right.transformed(np.eye(3), [0.001, 0, 0])
    with pytest.raises(InputError, match="another nominal right camera"):
        doc.error_model(rover.nominal_arm, rover.nominal_cameras.left, moved)


def test_not_a_calibration_file(tmp_path):
    path = tmp_path / "x.yaml"
    path.write_text("schema: epec-uplink/1\n")
    with pytest.raises(InputError):
        read_calibration(path)


def test_the_camera_it_was_fitted_on_is_judged_by_its_labels(outcome, tmp_path):
    """``camera_change``: a file that records no camera and no units (fitted before the
    history kept them) judges nothing; one that records them names another unit in an eye
    and another model of its camera, and leaves other cameras alone."""
    import dataclasses

    from epec_ground.calibration.file_format import CAMERA_CHANGED

    rover, em, result = outcome
    left, right = rover.nominal_cameras.left, rover.nominal_cameras.right
    moved = right.transformed(np.eye(3), [0.001, 0, 0])
    old = read_calibration(result.path)
    assert old.nominal.camera is None and old.nominal.right.serial_numbers == ()
    for camera, models in (("FRONT_HAZCAM", (left, right)), ("FRONT_HAZCAM", (left, moved))):
        assert old.camera_change(camera, models, ("1", "2")) is None
    sols, joints, gravity = poses(rover, range(200, 204), 8)
    data = data_from(em, np.zeros(em.size), sols, joints, gravity, 0.05, noise_px=0.05)
    data = dataclasses.replace(data, serial_numbers=(("120", "121"),) * len(data),
                               camera="FRONT_HAZCAM")
    made = calibrate(data, rover.nominal_arm, left, right, EpecConfig(), tmp_path)
    doc = read_calibration(made.path)
    assert (doc.nominal.camera, doc.nominal.left.serial_numbers,
            doc.nominal.right.serial_numbers) == ("FRONT_HAZCAM", ("120",), ("121",))
    assert doc.camera_change("FRONT_HAZCAM", (left, right), ("120", "121")) is None
    assert doc.camera_change("FRONT_HAZCAM", (left, right), ("120", None)) is None
    assert doc.camera_change("FRONT_HAZCAM", (left, right), ("120", "130")) == (
        f"{CAMERA_CHANGED}: right unit 130 (calibrated: 121)")
    assert doc.camera_change("FRONT_HAZCAM", (left, moved), ("120", "121")).startswith(
        f"{CAMERA_CHANGED}: FRONT_HAZCAM right camera model ")
    assert doc.camera_change("NAVCAM", (left, moved), ("7", "8")) is None
    assert doc.camera_change(None, (left, moved), ("7", "8")) is None
    assert doc.camera_change(None, (left, right), ("7", "121")) == (
        f"{CAMERA_CHANGED}: left unit 7 (calibrated: 120)")
