"""Using a calibration: designated pixels, calibrated correction, fusion, consistency."""

from __future__ import annotations

import numpy as np
import pytest

from epec_ground.calibration.calibrated import Calibrated

from .helpers import fitted_calibration


@pytest.fixture(scope="module")
def setup():
    rover, em, truth, cal, history_poses = fitted_calibration(0.05)
    true_cal = Calibrated(em, truth, np.zeros((em.size, em.size)))
    return rover, em, truth, cal, true_cal, history_poses


def test_designation_pixels_undo_the_nominal_ray_gap(setup):
    """The designated point is the nominal midpoint of the true pixels; with the true
    models as the 'calibration' the matched pixels come back exactly."""
    rover, em, _truth, _cal, true_cal, _ = setup
    point = np.array([0.95, 0.05, 0.12])
    true_px = np.stack([true_cal.left.project(point)[0], true_cal.right.project(point)[0]])
    from epec_ground.calibration.fit import vision_positions

    designated = vision_positions(em.cameras["left"], em.cameras["right"], true_px[None])[0]
    plain = np.stack([em.cameras["left"].project(designated)[0],
                      em.cameras["right"].project(designated)[0]])
    assert np.max(np.abs(plain - true_px)) > 0.5  # the plain reprojection splits the gap
    np.testing.assert_allclose(true_cal.designation_pixels(designated), true_px, atol=1e-6)
    np.testing.assert_allclose(true_cal.carry_target(designated), point, atol=1e-9)
    np.testing.assert_allclose(true_cal.carry_target(None, pixels_px=true_px), point, atol=1e-9)


def test_fusion_weighs_prediction_and_measurement(setup):
    _rover, em, truth, cal, true_cal, (joints, gravity) = setup
    q, g = joints[0], gravity[0]
    px = true_cal.predicted_pixels(q, g)  # what the hardware shows
    sharp = cal.fuse(q, g, px, np.full((2, 2), 1e-4))
    noisy = cal.fuse(q, g, px, np.full((2, 2), 5.0))
    assert sharp.consistent and noisy.consistent
    # a sharp image wins over the model, a noisy one hardly moves it
    np.testing.assert_allclose(sharp.used_m, sharp.measured_m, atol=2e-5)
    assert np.linalg.norm(noisy.used_m) < 0.2 * np.linalg.norm(noisy.measured_m)
    assert np.trace(noisy.covariance_m2) < np.trace(noisy.prediction_cov_m2)
    # the measurement covariance is the detection noise through triangulation: range-heavy
    eig = np.linalg.eigvalsh(noisy.measurement_cov_m2)
    assert eig[-1] > 20 * eig[0] > 0


def test_consistency_flags_changed_hardware(setup):
    _rover, em, truth, cal, true_cal, (joints, gravity) = setup
    q, g = joints[3], gravity[3]
    changed = truth.copy()
    changed[em.index("arm.theta_offset_rad[1]")] += np.radians(0.3)  # a bumped shoulder
    px = Calibrated(em, changed, np.zeros((em.size, em.size))).predicted_pixels(q, g)
    fused = cal.fuse(q, g, px, np.full((2, 2), 0.05))
    assert not fused.consistent
    assert fused.mahalanobis2 > fused.limit2 and np.linalg.norm(fused.measured_m) > 1e-3
    good = cal.fuse(q, g, true_cal.predicted_pixels(q, g), np.full((2, 2), 0.05))
    assert good.consistent and good.expected_m > 0


def _consistency_p() -> float:
    """The configured false-alarm probability of the consistency check (SPEC §8
    ``checks.calibration_consistency_p``)."""
    from epec_ground.config import EpecConfig

    return float(EpecConfig().checks.calibration_consistency_p)


def test_the_consistency_limit_has_three_degrees_of_freedom(setup):
    """The disagreement is a 3-vector: a pair whose Mahalanobis square lies between the
    1- and the 3-degree-of-freedom quantiles at the configured false-alarm probability is
    consistent, one beyond the 3-degree quantile is not (quantiles from scipy). The
    square is set through the stated detection sigma (R grows with sigma squared)."""
    from scipy import optimize
    from scipy.stats import chi2

    _rover, em, truth, cal, _true_cal, (joints, gravity) = setup
    q, g = joints[3], gravity[3]
    changed = truth.copy()
    changed[em.index("arm.theta_offset_rad[1]")] += np.radians(0.3)   # a bumped shoulder
    px = Calibrated(em, changed, np.zeros((em.size, em.size))).predicted_pixels(q, g)
    probe = cal.fuse(q, g, px, np.full((2, 2), 0.05))
    c, p, r = probe.measured_m, probe.prediction_cov_m2, probe.measurement_cov_m2

    def m2(sigma_px):
        return float(c @ np.linalg.solve(p + (sigma_px / 0.05) ** 2 * r, c))

    alarm = _consistency_p()
    one, three = chi2.isf(alarm, 1), chi2.isf(alarm, 3)
    assert m2(0.05) > 1.2 * three                   # the bumped shoulder is seen at 0.05 px
    for wanted, consistent in ((0.5 * (one + three), True), (1.1 * three, False)):
        sigma = optimize.brentq(lambda s, w=wanted: m2(s) - w, 0.05, 1e3, rtol=1e-12)
        fused = cal.fuse(q, g, px, np.full((2, 2), sigma))
        assert fused.mahalanobis2 == pytest.approx(wanted, rel=1e-6)
        assert fused.consistent is consistent, (wanted, fused.limit2)
