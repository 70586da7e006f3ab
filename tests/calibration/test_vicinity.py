"""The vicinity check of a command made through a calibration compares like with like
(issue 15 follow-up): this observation's residual through the calibrated models against the
earlier observations' residuals nearby through the same calibration, not the nominal
corrections, whose change across the vicinity radius is the model error the calibration
explains."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from epec_ground.calibration.calibrated import vision_positions
from epec_ground.calibration.correction import neighbour_records
from epec_ground.calibration.file_format import read_calibration
from epec_ground.calibration.fit import CalibrationData
from epec_ground.calibration.run import calibrate
from epec_ground.checks import check_vicinity, earlier_corrections_near
from epec_ground.config import EpecConfig
from epec_ground.history import History
from epec_ground.pipeline.decide import SolContext, _vicinity
from epec_ground.sim.rover import SyntheticRover
from tests.calibration.helpers import data_from, error_model, poses, write_history

HISTORY_SOLS = range(1, 6)
NEW_SOL = 6


def _subset(data: CalibrationData, keep) -> CalibrationData:
    return CalibrationData(data.vehicle, data.sols[keep], data.joints_rad[keep],
                           data.gravity[keep], data.pixels_px[keep], data.sigma_px[keep],
                           tuple(p for p, k in zip(data.product_ids, keep) if k))


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """Hardware with the configured prior's errors (nominal corrections 15-37 mm), five
    sols of history with their nominal corrections, a calibration fitted to them, and a
    new sol's observations."""
    folder = tmp_path_factory.mktemp("vicinity")
    rover = SyntheticRover("MER1", "combined1", seed=5)
    em = error_model(rover)
    truth = np.where(em.free, np.random.default_rng(1).normal(size=em.size) * em.prior_sigma,
                     0.0)
    sols, joints, gravity = poses(rover, range(1, NEW_SOL + 1), 8)
    data = data_from(em, truth, sols, joints, gravity, 0.05, noise_px=0.02)
    old = data.sols < NEW_SOL
    history_path = write_history(folder / "history.sqlite", em, _subset(data, old),
                                 measured=True)
    config = EpecConfig()
    outcome = calibrate(_subset(data, old), rover.nominal_arm, em.cameras["left"],
                        em.cameras["right"], config, folder / "calibration")
    doc = read_calibration(outcome.path)
    assert doc.usable
    new = np.flatnonzero(~old)
    kin = em.ring_positions(em.zeros(), joints[new], gravity[new])
    vision = vision_positions(em.cameras["left"], em.cameras["right"], data.pixels_px[new])
    pairs = [SimpleNamespace(
        measurement=SimpleNamespace(
            vehicle="MER1", sol=NEW_SOL, joints_rad=joints[i], gravity=gravity[i],
            left_px=data.pixels_px[i, 0], right_px=data.pixels_px[i, 1],
            kinematic_position_m=kin[k], correction_m=kin[k] - vision[k]),
        left_model=em.cameras["left"], right_model=em.cameras["right"])
        for k, i in enumerate(new)]
    return SimpleNamespace(rover=rover, em=em, doc=doc, config=config, pairs=pairs,
                           history_path=history_path)


def _context(world, pair):
    with History.open(world.history_path) as history:
        m = pair.measurement
        near = tuple(earlier_corrections_near(history, "MER1", m.kinematic_position_m,
                                              before_sol=NEW_SOL, exclude_product_ids=(),
                                              cfg=world.config.checks))
        records = neighbour_records(history, "MER1", [near])
    return near, SolContext(True, (near,), (), None, records)


def test_calibrated_vicinity_compares_residuals_not_nominal_corrections(world):
    cfg = world.config.checks
    judged = 0
    for pair in world.pairs:
        near, context = _context(world, pair)
        nominal = check_vicinity(pair.measurement.correction_m, near, cfg)
        calibrated = _vicinity(pair, near, context, world.rover.nominal_arm, world.config,
                               world.doc)
        assert calibrated.name == "vicinity"
        if nominal.value is None:      # fewer than the minimum of neighbours: not compared
            continue
        judged += 1
        assert "through calibration" in calibrated.detail
        # the calibration explains the nominal corrections' change across the vicinity:
        # what is left is detection noise, far inside the tolerance
        assert calibrated.passed, calibrated
        assert calibrated.value < 0.25 * cfg.vicinity_tolerance_m
        # without a calibration, the same pair is judged on its nominal correction
        plain = _vicinity(pair, near, context, world.rover.nominal_arm, world.config, None)
        assert plain.value == pytest.approx(nominal.value)
    assert judged >= 4
    # the old behaviour (the nominal correction) rejects good detections on this hardware
    rejected = [p for p in world.pairs
                if check_vicinity(p.measurement.correction_m, _context(world, p)[0],
                                  cfg).passed is False]
    assert rejected


def test_calibrated_vicinity_still_rejects_a_bad_detection(world):
    """A right-eye centre 1 px off along the image row (a wrong match): the residual
    through the calibration is centimetres in range, beside millimetre-free neighbours."""
    pair = next(p for p in world.pairs if _context(world, p)[0] and check_vicinity(
        p.measurement.correction_m, _context(world, p)[0], world.config.checks).value
        is not None)
    bad = SimpleNamespace(measurement=SimpleNamespace(
        **{**vars(pair.measurement),
           "right_px": np.asarray(pair.measurement.right_px) + [1.0, 0.0]}),
        left_model=pair.left_model, right_model=pair.right_model)
    near, context = _context(world, bad)
    check = _vicinity(bad, near, context, world.rover.nominal_arm, world.config, world.doc)
    assert check.passed is False and check.value > world.config.checks.vicinity_tolerance_m


def test_neighbours_without_what_the_calibration_needs_are_left_out(world):
    pair = world.pairs[0]
    near, context = _context(world, pair)
    stripped = SolContext(True, (near,), (), None, {})       # no recorded observations
    check = _vicinity(pair, near, stripped, world.rover.nominal_arm, world.config, world.doc)
    assert check.passed is None and check.value is None      # too few left to compare: n/a
    assert "without recorded pixels, gravity or the calibration's cameras left out" in check.detail
