"""The stated 95 % radius of a command from the calibration alone is honest (issue 29,
SPEC §4 ``uncertainty``, §8): over repeated histories of the same hardware (fresh detection
noise each time, the model holding), the true placement error whitened by the stated
covariance is chi-square(3) on average, the stated radius covers about 95 % of the errors,
and it is not wider than an honest statement of the same covariance would be."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from epec_ground.calibration.calibrated import Calibrated, vision_positions
from epec_ground.calibration.fit import CalibrationData, fit
from epec_ground.sim.rover import TILT_SIGMA_RAD, SyntheticRover, gravity_from_tilt
from epec_ground.uncertainty import command_uncertainty

from .helpers import error_model, poses

NOISE_PX = 0.05
DRAWS = 6           # histories (each its own fit)
TARGETS = 4         # commands per history


def _mean_norm_m(cov_m2, normal) -> float:
    """E|e| for e ~ N(0, cov_m2), from fixed standard normal draws."""
    lam, vec = np.linalg.eigh(cov_m2)
    return float(np.linalg.norm((normal * np.sqrt(np.clip(lam, 0, None))) @ vec.T,
                                axis=1).mean())


@pytest.fixture(scope="module")
def statements():
    rover = SyntheticRover("MER1", "combined1", seed=7)
    em = error_model(rover)
    truth = np.where(em.free, np.random.default_rng(4).normal(size=em.size)
                     * em.prior_sigma * 0.5, 0.0)
    hw_arm, left, right = em.apply(truth)
    sols, joints, gravity = poses(rover, range(1, 6), 8)
    clean_px = em.ring_pixels(truth, joints, gravity)
    rng = np.random.default_rng([7, 6])
    g = gravity_from_tilt(*rng.normal(0.0, TILT_SIGMA_RAD, 2))
    targets = rover.draw_targets(TARGETS, rng)
    nl, nr = em.cameras["left"], em.cameras["right"]
    # the operator designates the target where the nominal cameras put its true pixels
    designated = [vision_positions(nl, nr, np.stack([left.project(t.designated_position_m)[0],
                                                     right.project(t.designated_position_m)[0]
                                                     ])[None])[0] for t in targets]
    noise = np.random.default_rng(11)
    rows = []
    for _ in range(DRAWS):
        px = clean_px + noise.normal(0.0, NOISE_PX, clean_px.shape)
        data = CalibrationData("MER1", sols, joints, gravity, px, np.full(px.shape, NOISE_PX))
        cal = Calibrated.from_fit(em, fit(em, data))
        for t, point in zip(targets, designated):
            q = cal.arm.inverse(cal.carry_target(point, nl, nr), t.approach, tool="MB",
                                gravity=g)
            miss = (np.asarray(hw_arm.forward(q, tool="MB", gravity=g).position)
                    - t.designated_position_m)
            command = SimpleNamespace(target_id=t.id, tool="MB", source="calibration",
                                      joints_rad=q, designated_position_m=point, gravity=g)
            u = command_uncertainty(command, arm=rover.nominal_arm, left_model=nl,
                                    right_model=nr, calibrated=cal)
            rows.append((miss, u.cov_m2, u.p95_m))
    return rows


def test_the_calibration_alone_statement_is_neither_over_nor_under_stated(statements):
    normal = np.random.default_rng(1).normal(size=(4000, 3))
    whitened = np.array([m @ np.linalg.solve(c, m) for m, c, _p in statements])
    error = np.array([np.linalg.norm(m) for m, _c, _p in statements])
    p95 = np.array([p for _m, _c, p in statements])
    honest = np.array([_mean_norm_m(c, normal) for _m, c, _p in statements])
    # chi-square(3) on average: a statement 1.7x too wide (the fear) gives ~1,
    # one 1.5x too narrow ~7
    assert 1.5 < whitened.mean() < 5.5, whitened.mean()
    assert np.mean(error <= p95) >= 0.85
    sharpness = p95.mean() / error.mean()
    assert sharpness <= 3.0, sharpness
    # an honest statement of these (depth-elongated) covariances has this sharpness itself
    assert 0.7 < sharpness / (p95.mean() / honest.mean()) < 1.35
