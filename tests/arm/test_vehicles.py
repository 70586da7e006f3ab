"""Arms from YAML files (schema epec-arm/1) and the built-in flight calibrations."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from epec_ground.arm import load_arm
from epec_ground.base.errors import ConfigError

LAB_ARM = Path(__file__).resolve().parents[2] / "fixtures" / "arms" / "lab_mockup.yaml"


def test_flight_calibrations_are_built_in():
    opportunity, spirit = load_arm("opportunity"), load_arm("MER2")
    assert opportunity.vehicle == "MER1" and load_arm("Spirit").vehicle == "MER2"
    assert spirit.tool_names == ("MI", "RAT", "MB", "APXS", "TURRET")
    assert opportunity.alpha_rad[0] == np.pi / 2 and opportunity.alpha_rad[3] == -np.pi / 2
    np.testing.assert_array_equal(opportunity.theta_offset_rad, np.zeros(5))
    assert opportunity.tools["MB"].angle_rad == 3.3161
    assert 3.5 < opportunity.link_mass_kg.sum() < 4.5


def test_lab_mockup_arm_loads_and_round_trips():
    arm = load_arm(LAB_ARM)
    assert arm.name == "EPEC lab mock-up arm" and arm.alpha_rad[4] == np.pi / 2
    rng = np.random.default_rng(1)
    lo, hi = arm.joint_limits_rad.T
    sample = arm.forward(rng.uniform(lo, hi, size=(20_000, 5)), "MB").position
    full_reach = np.max(np.linalg.norm(sample - arm.rover_T_base[:3, 3], axis=1))
    assert 0.75 < full_reach < 0.9  # "approximately 80 cm at full extension"
    q_true = rng.uniform(lo, hi, size=(400, 5))
    target = arm.forward(q_true, "MB")
    q = arm.inverse(target.position, target.approach, "MB", seed=q_true, gravity=[0, 0, 1])
    sagged = arm.forward(q, "MB", gravity=[0, 0, 1])
    assert np.max(np.abs(sagged.position - target.position)) <= 1e-9


def _lab_data():
    return yaml.safe_load(LAB_ARM.read_text())


def test_arm_from_mapping_equals_file():
    from_map = load_arm(_lab_data())
    np.testing.assert_array_equal(from_map.a_m, load_arm(str(LAB_ARM)).a_m)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.update(schema="epec-arm/9"), "schema must be 'epec-arm/1'"),
        (lambda d: d["dh"].pop("a_m"), r"dh\.a_m: Field required"),
        (lambda d: d["dh"].update(d_m=[0.0, 0.0]), r"dh\.d_m"),
        (lambda d: d["dh"].update(alpha_rad=["tau/4", 0, 0, 0, 0]), "use a number or a form"),
        (lambda d: d.update(joint_limits_rad=[[1, -1]] * 5), "lower < upper"),
        (lambda d: d.update(colour="red"), "colour: unknown key"),
    ],
)
def test_bad_arm_files_name_the_file_and_the_reason(tmp_path, edit, message):
    data = _lab_data()
    edit(data)
    path = tmp_path / "arm.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=message) as err:
        load_arm(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_unreadable_or_missing_arm_file(tmp_path):
    broken = tmp_path / "broken.yaml"
    broken.write_text("schema: [unclosed\n")
    with pytest.raises(ConfigError, match="cannot be read"):
        load_arm(broken)
    with pytest.raises(ConfigError, match="no such YAML file"):
        load_arm(tmp_path / "absent.yaml")


def test_inverse_refuses_a_chain_that_is_not_ypppy():
    arm = load_arm(LAB_ARM).replace(alpha_rad=[np.pi / 2, np.pi / 2, 0, -np.pi / 2, np.pi / 2])
    with pytest.raises(ConfigError, match="yaw-pitch-pitch-pitch-yaw"):
        arm.inverse([0.9, 0.0, 0.2], [0.0, 0.0, 1.0])
