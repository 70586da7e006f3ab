"""The calibration fit: recovery, identifiability, robustness, held-out validation."""

from __future__ import annotations

import numpy as np
import pytest

from epec_ground.calibration.fit import fit, joint_spread_rad, leave_one_sol_out, usability
from epec_ground.config import CalibrationConfig
from epec_ground.sim.rover import SyntheticRover

from .helpers import data_from, error_model, poses


@pytest.fixture(scope="module")
def rover():
    return SyntheticRover("MER1", "combined1", seed=3)


@pytest.fixture(scope="module")
def history(rover):
    return poses(rover, range(100, 105), 8)


def test_noise_free_data_recover_the_injected_errors_to_1e6(rover, history):
    # tiny detection sigmas: the priors' pull is ~(1/s)^2 < 1e-8 on every direction kept
    config = CalibrationConfig(min_singular_value=1e4, loss="linear")
    em = error_model(rover, config)
    sols, joints, gravity = history
    nominal = data_from(em, em.zeros(), sols, joints, gravity, sigma_px=1e-6)
    basis = fit(em, nominal, config).identifiability.basis  # excited directions (nominal)
    assert basis.shape[1] >= 20
    coeffs = np.random.default_rng(7).normal(size=basis.shape[1])
    x_true = basis @ coeffs / np.linalg.norm(coeffs) * 3.0  # 3 prior sigmas long
    truth = em.zeros()
    truth[em.free] = x_true * em.prior_sigma[em.free]
    data = data_from(em, truth, sols, joints, gravity, sigma_px=1e-6)
    result = fit(em, data, config)
    assert result.success
    err = (result.delta - truth)[em.free] / em.prior_sigma[em.free]
    assert np.linalg.norm(err) <= 1e-6 * np.linalg.norm(x_true)
    assert result.rms_px < 1e-6 < result.nominal_rms_px


def test_a_joint_never_moved_leaves_its_link_undetermined(rover, history):
    sols, joints, gravity = history
    em = error_model(rover)
    moving = fit(em, data_from(em, em.zeros(), sols, joints, gravity, 0.05))
    still_joints = joints.copy()
    still_joints[:, 0] = np.median(joints[:, 0])  # joint 1 (azimuth) never moves
    still_data = data_from(em, em.zeros(), sols, still_joints, gravity, 0.05)
    still = fit(em, still_data)
    for name in ("arm.a_m[0]", "arm.alpha_rad[0]", "arm.base_position_m[0]"):
        assert name in still.identifiability.undetermined
        assert name not in moving.identifiability.undetermined
    assert still.identifiability.excited < moving.identifiability.excited
    # the parameters the data cannot see stay at their prior (zero delta)
    assert joint_spread_rad(still_data)[0] == 0.0
    reasons = usability(still_data, still, None, em.priors)
    assert any(r.startswith("joint 1 moved over only") for r in reasons)


def test_exact_degeneracy_is_listed_as_a_weak_direction(rover, history):
    """MER joints 2-4 are parallel: only d2 + d3 + d4 reaches the ring."""
    sols, joints, gravity = history
    em = error_model(rover)
    result = fit(em, data_from(em, em.zeros(), sols, joints, gravity, 0.05))
    weakest = result.identifiability.weak_directions[-1]
    # zero to the rounding of the normal matrix's eigenvalues (eps x the largest, under the
    # square root): 0.0 or about 1e-5 depending on the sign the rounding takes
    largest = result.identifiability.singular_values[0]
    assert weakest["singular_value"] < 10 * np.sqrt(np.finfo(float).eps) * largest
    assert weakest["singular_value"] < 1e-2 * result.identifiability.weak_directions[-2][
        "singular_value"]
    assert set(weakest["parameters"]) == {"arm.d_m[1]", "arm.d_m[2]", "arm.d_m[3]"}
    # the direction leaves d2 + d3 + d4 unchanged; each one alone stays near its prior
    assert abs(sum(weakest["parameters"].values())) < 1e-3
    assert "arm.d_m[2]" in result.identifiability.undetermined
    assert result.sigma[em.index("arm.d_m[2]")] > 0.7 * em.prior_sigma[em.index("arm.d_m[2]")]


def test_robust_loss_resists_wrong_matches(rover, history):
    sols, joints, gravity = history
    em = error_model(rover)
    truth = np.random.default_rng(2).normal(size=em.size) * em.prior_sigma * em.free
    clean = data_from(em, truth, sols, joints, gravity, 0.05, noise_px=0.05, seed=1)
    bad_px = clean.pixels_px.copy()
    rng = np.random.default_rng(5)
    wrong = rng.choice(len(clean), size=4, replace=False)  # 10 % of the observations
    bad_px[wrong, 1] += rng.uniform(4.0, 10.0, (4, 2)) * rng.choice([-1, 1], (4, 2))
    bad = type(clean)(clean.vehicle, clean.sols, clean.joints_rad, clean.gravity, bad_px,
                      clean.sigma_px, clean.product_ids)
    px_err = {}
    for loss in ("soft_l1", "linear"):
        result = fit(em, bad, CalibrationConfig(loss=loss))
        px = em.ring_pixels(result.delta, joints, gravity)
        px_err[loss] = np.sqrt(np.mean((px - em.ring_pixels(truth, joints, gravity)) ** 2))
    assert px_err["soft_l1"] < 0.5 * px_err["linear"]
    assert px_err["soft_l1"] < 0.1


def test_heldout_decides_usable(rover, history):
    sols, joints, gravity = history
    em = error_model(rover)
    truth = np.random.default_rng(11).normal(size=em.size) * em.prior_sigma * em.free
    data = data_from(em, truth, sols, joints, gravity, 0.05, noise_px=0.05, seed=3)
    result = fit(em, data)
    heldout = leave_one_sol_out(em, data, result)
    assert len(heldout.folds) == 5 and len(heldout.per_sol) == 5
    assert heldout.rms_px < 0.2 < heldout.nominal_rms_px
    assert heldout.error_m < 0.25 * heldout.nominal_error_m
    assert usability(data, result, heldout, em.priors) == []
    # hardware exactly nominal: a calibration cannot beat the nominal models held out
    exact = data_from(em, em.zeros(), sols, joints, gravity, 0.05, noise_px=0.05, seed=3)
    exact_fit = fit(em, exact)
    reasons = usability(exact, exact_fit, leave_one_sol_out(em, exact, exact_fit), em.priors)
    assert any("not better than the nominal models" in r for r in reasons)
    # too few sols and observations are refused by name
    two = data.subset(np.isin(data.sols, [100, 101]))
    few = usability(two, fit(em, two), None, CalibrationConfig(min_observations=20))
    assert any(r.startswith("too few observations") for r in few)
    assert any(r.startswith("too few sols") for r in few)


def _determined_cov_in_prior_units(em, result):
    """The stated covariance of the free parameters, in units of their prior sigmas."""
    free = np.flatnonzero(em.free)
    scale = em.prior_sigma[free]
    return result.covariance[np.ix_(free, free)] / np.outer(scale, scale)


def test_the_covariance_combines_the_data_with_the_prior(rover, history):
    """Linear-Gaussian posterior (noise-free data, plain least squares): along each excited
    direction ``v`` of the data's Jacobian in prior units (singular value ``s``), the
    variance is ``1 / (s^2 + 1)``: the data's information plus the prior's, never the data's
    alone (``1 / s^2``); the directions the data do not excite stay at the prior."""
    config = CalibrationConfig(loss="linear")
    em = error_model(rover, config)
    sols, joints, gravity = history
    result = fit(em, data_from(em, em.zeros(), sols, joints, gravity, 0.05), config)
    ident = result.identifiability
    cov_x = _determined_cov_in_prior_units(em, result)
    basis = ident.basis
    s = ident.singular_values[:ident.excited]
    along = np.einsum("ik,ij,jk->k", basis, cov_x, basis)
    assert s.min() < 10                            # some direction is weakly determined
    np.testing.assert_allclose(along * (s ** 2 + 1.0), 1.0, rtol=1e-6)
    rest = np.eye(len(cov_x)) - basis @ basis.T
    np.testing.assert_allclose(rest @ cov_x @ rest, rest, atol=1e-9)


def test_residuals_larger_than_the_stated_sigmas_inflate_the_covariance(rover, history):
    """Detections 4x noisier than their stated sigmas: the covariance is scaled by the
    residual variance, so it states what a fit told the true sigmas states (to 25 %), not
    16x less."""
    config = CalibrationConfig(loss="linear")
    em = error_model(rover, config)
    sols, joints, gravity = history
    truth = np.random.default_rng(4).normal(size=em.size) * em.prior_sigma * em.free
    noisy = data_from(em, truth, sols, joints, gravity, 0.2, noise_px=0.2, seed=9)
    understated = type(noisy)(noisy.vehicle, noisy.sols, noisy.joints_rad, noisy.gravity,
                              noisy.pixels_px, np.full_like(noisy.sigma_px, 0.05),
                              noisy.product_ids)
    told_true = fit(em, noisy, config)
    told_less = fit(em, understated, config)
    # the well-determined directions (data >> prior): the prior does not blur the ratio
    basis = told_true.identifiability.basis[:, told_true.identifiability.singular_values[
        :told_true.identifiability.excited] > 20]
    assert basis.shape[1] >= 5
    ratio = (np.einsum("ik,ij,jk->k", basis, _determined_cov_in_prior_units(em, told_less),
                       basis)
             / np.einsum("ik,ij,jk->k", basis, _determined_cov_in_prior_units(em, told_true),
                         basis))
    assert np.all((ratio > 0.75) & (ratio < 1.25)), ratio


def test_a_held_out_rms_above_the_limit_is_not_usable(rover, history):
    """``max_heldout_rms_px``: a calibration that predicts held-out sols' pixels worse than
    the limit is refused by name; the same fit under a limit above its rms is usable."""
    sols, joints, gravity = history
    em = error_model(rover)
    truth = np.random.default_rng(11).normal(size=em.size) * em.prior_sigma * em.free
    data = data_from(em, truth, sols, joints, gravity, 0.05, noise_px=0.05, seed=3)
    result = fit(em, data)
    heldout = leave_one_sol_out(em, data, result)
    above = CalibrationConfig(max_heldout_rms_px=2.0 * heldout.rms_px)
    below = CalibrationConfig(max_heldout_rms_px=0.5 * heldout.rms_px)
    assert usability(data, result, heldout, above) == []
    reasons = usability(data, result, heldout, below)
    assert len(reasons) == 1 and reasons[0].startswith("held-out rms"), reasons
