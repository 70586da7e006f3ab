"""Configuration bounds (issue 12 item 8): every length and angle within a physical range."""

from __future__ import annotations

import math

import pytest
import yaml
from click.testing import CliRunner

from epec_ground.base.errors import ConfigError
from epec_ground.config import EpecConfig, load_config


def _write(tmp_path, mapping):
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(mapping))
    return path


def test_a_limit_written_in_millimetres_is_named(tmp_path):
    """``max_correction_m: 30`` (meant as mm) was taken: a 32.7 mm correction got an uplink."""
    path = _write(tmp_path, {"checks": {"max_correction_m": 30}})
    with pytest.raises(ConfigError) as err:
        load_config(path)
    message = str(err.value)
    assert message.startswith(f"{path}: invalid configuration at checks.max_correction_m")
    assert "did you mean millimetres" in message and "0.03 m" in message
    assert "\n" not in message


def test_an_angle_written_in_degrees_is_named(tmp_path):
    path = _write(tmp_path, {"checks": {"max_joint_step_rad": 45}})
    with pytest.raises(ConfigError, match="did you mean degrees"):
        load_config(path)


# every metre and radian setting, with a value far outside any physical range
_LENGTHS = [("fiducial", "inner_radius_m"), ("fiducial", "outer_radius_m"),
            ("fiducial", "face_radius_m"), ("pairing", "association_radius_m"),
            ("pairing", "association_margin_m"), ("verification", "recorrect_threshold_m"),
            ("checks", "max_ray_gap_m"), ("checks", "max_correction_m"),
            ("checks", "vicinity_radius_m"), ("checks", "vicinity_tolerance_m"),
            ("checks", "ik_consistency_m"), ("correction", "history_fallback_radius_m"),
            ("trend", "region_size_m"), ("trend", "drift_threshold_m"),
            ("trend", "min_noise_m"), ("checks", "max_placement_p95_m"),
            ("calibration", "link_length_sigma_m"), ("calibration", "base_position_sigma_m"),
            ("calibration", "camera_position_sigma_m"),
            ("calibration", "max_heldout_error_m"),
            ("calibration", "inadequacy_correlation_length_m")]
_ANGLES = [("checks", "max_joint_step_rad"), ("checks", "ik_consistency_rad"),
           ("correction", "verification_joint_tolerance_rad"),
           ("calibration", "joint_offset_sigma_rad"), ("calibration", "link_twist_sigma_rad"),
           ("calibration", "base_rotation_sigma_rad"),
           ("calibration", "camera_rotation_sigma_rad"),
           ("calibration", "min_joint_spread_rad")]
#: settings for which 0 is a valid value
_ZERO_ALLOWED = {"association_margin_m", "min_joint_spread_rad"}


def test_every_length_and_angle_setting_is_bounded():
    """Each ``*_m`` / ``*_rad`` key of the configuration appears in the lists above (a new
    one must be bounded too), and each refuses 1 km / 100 rad and a negative value."""
    defaults = EpecConfig().model_dump()
    keys = {(section, key) for section, values in defaults.items() if isinstance(values, dict)
            for key in values if key.endswith(("_m", "_rad"))}
    assert keys == set(_LENGTHS) | set(_ANGLES)
    for section, key in _LENGTHS + _ANGLES:
        zero = () if key in _ZERO_ALLOWED else (0.0,)   # e.g. a margin of 0 is valid
        for bad in (1000.0 if key.endswith("_m") else 100.0, -1e-3, *zero):
            with pytest.raises(ValueError, match="outside the physical range"):
                EpecConfig.model_validate({section: {key: bad}})


def test_the_defaults_and_sensible_values_are_accepted():
    EpecConfig.model_validate({"checks": {"max_correction_m": 0.03, "max_ray_gap_m": 0.025,
                                          "max_joint_step_rad": math.pi / 2},
                               "pairing": {"association_radius_m": 0.2}})


def test_the_ring_radii_must_nest():
    with pytest.raises(ValueError, match="inner_radius_m < outer_radius_m"):
        EpecConfig.model_validate({"fiducial": {"inner_radius_m": 0.03}})


def test_epec_correct_refuses_the_millimetre_config_with_one_line(tmp_path):
    from epec_ground.cli.correct import main

    path = _write(tmp_path, {"checks": {"max_correction_m": 30}})
    result = CliRunner().invoke(main, [str(tmp_path), "--config", str(path), "--monitor",
                                       "--history", str(tmp_path / "h.sqlite")])
    assert result.exit_code == 2
    assert "did you mean millimetres" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "h.sqlite").exists()


def test_a_relative_calibration_path_is_the_files_own(tmp_path, monkeypatch):
    """``calibration.path: cal/X.yaml`` was read from the current folder and recorded
    relative in the uplink: the review from another folder found no such file. It is
    the configuration file's (from its folder), absolute, as ``--calibration`` records."""
    folder = tmp_path / "mission"
    folder.mkdir()
    path = _write(folder, {"calibration": {"path": "cal/MER1_calibration_sol0702.yaml"}})
    monkeypatch.chdir(tmp_path)
    assert load_config(path).calibration.path == str(
        folder / "cal" / "MER1_calibration_sol0702.yaml")
    absolute = _write(folder, {"calibration": {"path": "/srv/cal/X.yaml"}})
    assert load_config(absolute).calibration.path == "/srv/cal/X.yaml"
    assert load_config(_write(folder, {})).calibration.path is None
