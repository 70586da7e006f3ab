"""The simulation's one world model, the truth file's pydantic model and the rover's
targets.yaml written through downlink.targets."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from epec_ground.base.errors import InputError
from epec_ground.downlink.targets import Target, TargetSet, load_targets, write_targets
from epec_ground.sim.perturb import CameraErrors
from epec_ground.sim.rover import SyntheticRover
from epec_ground.sim.truth import SimTruth, load_truth
from epec_ground.sim.world import facing_cameras, in_view, perceive


@pytest.fixture(scope="module")
def rover():
    return SyntheticRover("MER1", "combined1", seed=11)


@pytest.fixture(scope="module")
def sol(rover, tmp_path_factory):
    return rover.render_sol(tmp_path_factory.mktemp("w") / "sol5", 5, targets=1)


def test_the_rover_designates_as_the_experiments_perceive(rover):
    """The rover (its hardware's model objects) and the experiments (the vectorized
    CameraErrors.project) see the same world through the same nominal pair."""
    points = np.array([[0.95, 0.02, 0.10], [0.90, -0.10, 0.05]])
    one = CameraErrors(*(np.asarray(v)[None] for v in (
        rover.camera_errors.rotation_vector_rad, rover.camera_errors.position_m,
        rover.camera_errors.d_hs_px, rover.camera_errors.d_hc_px,
        rover.camera_errors.d_vs_px, rover.camera_errors.d_vc_px)))
    perceived, gaps = perceive(rover.world, one, points[None])
    np.testing.assert_allclose(rover.designate(points), perceived[0], atol=1e-9)
    assert np.all(gaps[0] > 0)
    approach = facing_cameras(rover.world, points)
    np.testing.assert_allclose(np.linalg.norm(approach, axis=1), 1.0)
    assert in_view(rover.world, points).all()
    assert not in_view(rover.world, [[0.9, 3.0, 0.1]], cameras=rover.true_cameras)[0]


def test_truth_file_reads_back_to_the_same_bytes(sol):
    truth = load_truth(sol.truth_path)
    assert isinstance(truth, SimTruth) and truth.kind == "sol" and truth.sol == 5
    assert truth.to_yaml() == sol.truth_path.read_text()
    assert truth.target("T1").designated_position_m == pytest.approx(
        sol.targets[0].designated_position_m.tolist(), abs=0)
    assert truth.target("T9") is None


def test_a_damaged_truth_file_is_one_line_naming_the_field(sol, tmp_path):
    doc = yaml.safe_load(sol.truth_path.read_text())
    doc["observations"][0]["visible"] = "perhaps"
    bad = tmp_path / "truth.yaml"
    bad.write_text(yaml.safe_dump(doc))
    with pytest.raises(InputError, match=r"truth.yaml: invalid truth file at observations"
                                         r".*visible") as err:
        load_truth(bad)
    assert "\n" not in str(err.value)
    with pytest.raises(InputError, match="bad rover entry|invalid truth file"):
        del doc["rover"]["arm_errors"]["delta_a_m"]
        bad.write_text(yaml.safe_dump(doc))
        SyntheticRover.from_truth(bad)


def test_rover_targets_file_is_the_downlink_model_exactly(sol):
    written = load_targets(sol.targets_path)
    assert [t.id for t in written.targets] == ["T1"]
    assert written.targets[0].position_m == tuple(sol.targets[0].designated_position_m)
    assert list(written.targets[0].observations) == [sol.observations[0].left_product_id,
                                                     sol.observations[0].right_product_id]


def test_write_targets_refuses_a_set_that_would_not_read_back(tmp_path):
    twice = TargetSet.model_construct(vehicle="MER1", targets=(
        Target(id="T1", position_m=(1.0, 0.0, 0.1)), Target(id="T1", position_m=(1.0, 0.1, 0.1))))
    with pytest.raises(InputError, match="appears twice"):
        write_targets(tmp_path / "targets.yaml", twice)
    assert not (tmp_path / "targets.yaml").exists()
    fine = TargetSet(vehicle="MER1", targets=(Target(id="T1", position_m=(1.0, 0.0, 0.1)),))
    assert load_targets(write_targets(tmp_path / "targets.yaml", fine)) == fine
