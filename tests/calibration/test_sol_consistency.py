"""The sol-level consistency test (issue 29 item 2): the sol's pairs pooled against their
joint covariance through the calibration's shared parameters and model inadequacy."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from epec_ground.calibration.calibrated import Calibrated, sol_consistency

from .helpers import fitted_calibration, poses

SIGMA_PX = 0.05


@pytest.fixture(scope="module")
def setup():
    rover, em, truth, cal, _history = fitted_calibration(SIGMA_PX)
    _s, new_joints, new_gravity = poses(rover, [305, 306], 8)   # a sol of 16 pairs
    return em, truth, cal, new_joints, new_gravity


def _sol(cal, hardware, joints, gravity, rng=None):
    """The sol's pairs as the hardware images them (with detection noise when ``rng``):
    ``(pairs for sol_consistency, each pair's own Fused)``."""
    pairs, own = [], []
    sigma = np.full((2, 2), SIGMA_PX)
    for q, g in zip(joints, gravity, strict=True):
        px = hardware.predicted_pixels(q, g)
        if rng is not None:
            px = px + rng.normal(0.0, SIGMA_PX, (2, 2))
        pairs.append((cal, q, g, px, sigma))
        own.append(cal.fuse(q, g, px, sigma))
    return pairs, own


def test_a_coherent_small_change_is_flagged_at_sol_level_though_no_pair_fails(setup):
    em, truth, cal, joints, gravity = setup
    changed = truth.copy()
    changed[em.index("arm.theta_offset_rad[1]")] += np.radians(0.016)   # a tiny shoulder bump
    pairs, own = _sol(cal, Calibrated(em, changed, np.zeros((em.size, em.size))),
                      joints, gravity)
    assert all(f.consistent for f in own)            # every pair passes its own test
    test = sol_consistency(pairs, 1e-3)
    assert test.pairs == 16 and test.dof == 48
    assert test.limit2 == pytest.approx(chi2.ppf(1 - 1e-3, 48))
    assert not test.consistent and test.mahalanobis2 > test.limit2
    assert test.reason().startswith(f"sol-level Mahalanobis² {test.mahalanobis2:.1f} > "
                                    f"{test.limit2:.1f} (chi-square 48 dof, p 0.001) over "
                                    "16 pairs")


@pytest.mark.parametrize("sols", [4, pytest.param(10, marks=pytest.mark.stress)])
def test_unchanged_hardware_is_not_flagged(setup, sols):
    em, truth, cal, joints, gravity = setup
    same = Calibrated(em, truth, np.zeros((em.size, em.size)))
    flagged = [not sol_consistency(_sol(cal, same, joints, gravity,
                                        np.random.default_rng(seed))[0], 1e-3).consistent
               for seed in range(sols)]
    assert sum(flagged) == 0


def test_the_joint_covariance_holds_the_shared_inadequacy(setup):
    """Coherent residuals of nearby pairs are what a model inadequacy they share predicts:
    with ``Q`` shared over the whole sol (a long correlation length) the pooled statistic
    of a smooth change is smaller than with ``Q`` independent per pair (a short one)."""
    em, truth, cal, joints, gravity = setup
    changed = truth.copy()
    changed[em.index("arm.theta_offset_rad[1]")] += np.radians(0.016)
    hardware = Calibrated(em, changed, np.zeros((em.size, em.size)))
    q_cov = np.eye(3) * (5e-5) ** 2
    stat = {}
    for length_m in (10.0, 1e-4):
        with_q = Calibrated(em, cal.delta, cal.covariance, inadequacy_cov_m2=q_cov,
                            correlation_length_m=length_m)
        stat[length_m] = sol_consistency(_sol(with_q, hardware, joints, gravity)[0],
                                         1e-3).mahalanobis2
    assert stat[10.0] < 0.8 * stat[1e-4]
    assert sol_consistency(_sol(cal, hardware, joints[:1], gravity[:1])[0], 1e-3) is None
