"""Covariance propagation of epec_ground.uncertainty against Monte Carlo runs of the same
maths, and the rules around it (ray-gap inflation, the 95 % radius, the terms)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from camera_models import triangulate
from epec_ground.calibration.error_model import ErrorModel
from epec_ground.sim.perturb import hazcam_pair
from epec_ground.sim.priors import rover_prior_cov
from epec_ground.sim.rover import STANDOFF_M, SyntheticRover
from epec_ground.uncertainty import (
    UncertaintyError,
    detection_cov_px2,
    gap_inflation,
    locality_sensitivity,
    parameter_covariance,
    placement_error_function,
    radial_cdf,
    radial_quantile,
    triangulation_jacobian,
    vision_covariance,
)
from epec_ground.uncertainty.locality import differenced_sensitivity
from epec_ground.uncertainty.sources import (
    CommandPose,
    HardwareBelief,
    StereoObservation,
    calibration_alone_uncertainty,
    fresh_terms,
)


def _prior_predictive(belief, pose, pair):
    """The terms of a command from ``pair`` summed, not given the correction it measured
    (the statement before that evidence, for comparison)."""
    from epec_ground.uncertainty import combine

    fresh = fresh_terms(belief, pose, pair)
    return combine(fresh.terms, detection_inflation=fresh.vision.inflation)


def _rel_cov_error(estimate: np.ndarray, reference: np.ndarray) -> float:
    """Largest relative error of the standard deviation along the reference's principal
    axes and of the off-axis correlation (Frobenius of the whitened difference)."""
    lam, vec = np.linalg.eigh(reference)
    white = vec / np.sqrt(lam)
    diff = white.T @ estimate @ white - np.eye(len(lam))
    return float(np.abs(diff).max())


@pytest.fixture(scope="module")
def cameras():
    pair = hazcam_pair()
    return pair.left, pair.right


@pytest.fixture(scope="module")
def rover():
    return SyntheticRover("MER1", "combined1", seed=3)


def _model(rover):
    """The calibration error model on the rover's nominal models, and the rover's prior."""
    model = ErrorModel(rover.nominal_arm, rover.nominal_cameras.left,
                       rover.nominal_cameras.right)
    return model, rover_prior_cov(model, rover.error_set, rover.perturbed_eye)


def test_triangulation_jacobian_matches_finite_differences(cameras):
    left, right = cameras
    point = np.array([0.95, -0.03, 0.12])
    o_l, d_l = left.unproject(left.project(point)[0])
    o_r, d_r = right.unproject(right.project(point + [0, 0, 1e-4])[0])  # rays that miss
    x0 = np.concatenate([o_l, d_l, o_r, d_r])
    tri = triangulation_jacobian(o_l, d_l, o_r, d_r)
    assert abs(tri.gap_signed_m[0]) > 1e-6
    h = 1e-7
    for i in range(12):
        plus, minus = x0.copy(), x0.copy()
        plus[i] += h
        minus[i] -= h
        tp = triangulation_jacobian(*np.split(plus, 4))
        tm = triangulation_jacobian(*np.split(minus, 4))
        np.testing.assert_allclose((tp.point_m[0] - tm.point_m[0]) / (2 * h),
                                   tri.d_point[0][:, i], atol=1e-6)
        assert (tp.gap_signed_m[0] - tm.gap_signed_m[0]) / (2 * h) == pytest.approx(
            tri.d_gap[0][i], abs=1e-6)
    point_ref, gap_ref = triangulate(o_l, d_l, o_r, d_r)
    np.testing.assert_allclose(tri.point_m[0], point_ref, atol=1e-15)
    assert abs(tri.gap_signed_m[0]) == pytest.approx(float(gap_ref), rel=1e-12)


def test_vision_covariance_matches_monte_carlo(cameras):
    """1e4 noisy detections through unproject + triangulate: the sample covariance of the
    vision position agrees with the propagated one to 5 %."""
    left, right = cameras
    point = np.array([0.92, 0.05, 0.10])
    px_l, px_r = left.project(point)[0], right.project(point)[0]
    cov_l = np.array([[0.09, 0.03], [0.03, 0.04]])     # anisotropic, correlated
    cov_r = np.array([[0.02, -0.01], [-0.01, 0.06]])
    vis = vision_covariance(left, right, px_l, px_r, cov_l, cov_r)
    rng = np.random.default_rng(16)
    n = 10_000
    noisy_l = px_l + rng.multivariate_normal(np.zeros(2), cov_l, n)
    noisy_r = px_r + rng.multivariate_normal(np.zeros(2), cov_r, n)
    o_l, d_l = left.unproject(noisy_l)
    o_r, d_r = right.unproject(noisy_r)
    points, gaps = triangulate(o_l, d_l, o_r, d_r)
    sample = np.cov(points.T)
    assert _rel_cov_error(sample, vis.cov_px_m2) < 0.05
    # the ray gap's spread is what the gap Jacobian says, and noise alone does not inflate
    assert np.std(triangulation_jacobian(o_l, d_l, o_r, d_r).gap_signed_m) == pytest.approx(
        vis.gap_sigma_m, rel=0.05)
    assert vis.inflation == 1.0
    np.testing.assert_allclose(vis.cov_m2, vis.cov_px_m2)


def test_radial_quantile_matches_monte_carlo_and_closed_forms():
    rng = np.random.default_rng(4)
    rot = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    cov = rot @ np.diag([4e-8, 1e-8, 1e-10]) @ rot.T
    r95 = radial_quantile(cov)
    draws = rng.multivariate_normal(np.zeros(3), cov, 10_000)
    inside = np.mean(np.linalg.norm(draws, axis=1) <= r95)
    assert inside == pytest.approx(0.95, abs=0.006)
    assert radial_cdf(cov, r95) == pytest.approx(0.95, abs=1e-6)
    # isotropic: the chi-3 quantile; one axis: 1.96 sigma
    assert radial_quantile(np.eye(3) * 1e-6) == pytest.approx(
        1e-3 * np.sqrt(stats.chi2.ppf(0.95, 3)), rel=1e-6)
    assert radial_quantile(np.diag([1e-6, 0, 0])) == pytest.approx(1.959964e-3, rel=1e-5)
    assert radial_quantile(np.zeros((3, 3))) == 0.0
    with pytest.raises(UncertaintyError):
        radial_quantile(np.full((3, 3), np.nan))


def test_gap_inflation_rule():
    """The ray gap is one number (one degree of freedom): a gap beyond 1.96 sigma (a 5 %
    two-sided normal event) inflates, one below does not, and the inflated variance makes
    the observed gap exactly a 5 % event (values from the normal distribution, not from the
    module's constant)."""
    assert gap_inflation(0.0, 1e-8) == 1.0
    # a gap at 1.5 or 1.9 sigma is ordinary: no inflation
    assert gap_inflation(1.5e-4, 1e-8) == 1.0
    assert gap_inflation(1.9e-4, 1e-8) == 1.0
    # a gap at 2.5 sigma (a 1.2 % event; not surprising for 3 degrees of freedom) inflates
    for gap_m in (2.5e-4, 1e-3):                # and one at 10 sigma
        k = gap_inflation(gap_m, 1e-8)
        assert k > 1
        assert 2 * stats.norm.sf(gap_m / np.sqrt(k * 1e-8)) == pytest.approx(0.05, rel=1e-9)
    assert gap_inflation(2.5e-4, 1e-8) == pytest.approx((2.5 / 1.959963984540054) ** 2)
    # the camera model's share of the gap is not laid on the detections
    assert gap_inflation(1e-3, 1e-8, gap_var_model_m2=1e-6) == 1.0


def test_detection_covariance_from_the_detection():
    class Det:
        sigma_px = (0.1, 0.2)

    np.testing.assert_allclose(detection_cov_px2(Det()), np.diag([0.01, 0.04]))

    class WithCov(Det):
        cov_px2 = ((0.01, 0.002), (0.002, 0.03))

    np.testing.assert_allclose(detection_cov_px2(WithCov()), WithCov.cov_px2)
    with pytest.raises(UncertaintyError, match="no pixel covariance"):
        detection_cov_px2(object())


def _standoff_case(rover, standoff_m=STANDOFF_M):
    target = rover.draw_targets(1, np.random.default_rng(5))[0]
    q_img = rover.command_joints(target.designated_position_m - standoff_m * target.approach,
                                 target.approach)
    vision = rover.nominal_arm.forward(q_img, tool="MB", gravity=rover.gravity).position
    q_cmd = rover.command_joints(target.designated_position_m, target.approach, seed_rad=q_img)
    return dict(tool="MB", gravity=rover.gravity, designated_m=target.designated_position_m,
                joints_cmd_rad=q_cmd, joints_img_rad=q_img, vision_m=vision)


def _linearized_standoff(rover, prior_scale):
    """The stand-off case with the rover's prior scaled by ``prior_scale`` (variances): the
    error model, its covariance and sigmas, the poses with and without the imaging pose, a
    vision covariance and the EPEC command's locality sensitivity."""
    model, prior = _model(rover)
    cov_delta = prior * prior_scale
    sigma = np.sqrt(np.diag(cov_delta))
    pose = _standoff_case(rover)
    alone_pose = {k: v for k, v in pose.items() if k not in ("joints_img_rad", "vision_m")}
    vision_cov = np.diag([4e-8, 1e-8, 9e-8])
    epec = locality_sensitivity(model, model.zeros(), sigma, **pose)
    return model, cov_delta, sigma, pose, alone_pose, vision_cov, epec


def _paired_cov_error(samples, linear, predicted) -> float:
    """The sample covariance of the exact errors against the propagation, with the same
    draws through the linearization as a control variate: ``cov(exact) - cov(linear)`` is
    the nonlinearity (and any Jacobian error) alone, free of most of the sampling noise,
    so a few hundred draws judge what thousands judge unpaired."""
    return _rel_cov_error(np.cov(samples.T) - np.cov(linear.T) + predicted, predicted)


@pytest.mark.parametrize("n", [300, pytest.param(2500, marks=pytest.mark.stress)])
def test_locality_covariance_matches_monte_carlo(rover, n):
    """Hardware drawn from the prior through the exact (nonlinear) placement error: its
    sample covariance agrees with the Jacobian propagation to 5 % (a prior at half the
    Table II combined-1 sigmas keeps the error in its linear range). ``make test``: 300
    draws paired with their linearization; ``make test-stress``: 2500 unpaired too."""
    model, prior = _model(rover)
    cov_delta = prior * 0.25
    sigma = np.sqrt(np.diag(cov_delta))
    pose = _standoff_case(rover)
    sens = locality_sensitivity(model, model.zeros(), sigma, **pose)
    predicted = sens.d_error @ cov_delta @ sens.d_error.T
    error = placement_error_function(model, model.zeros(), **pose)
    rng = np.random.default_rng(15)
    draws = rng.normal(size=(n, model.size)) * sigma    # 2.3 ms a draw
    samples = np.array([error(d)[0] for d in draws])
    assert _paired_cov_error(samples, draws @ sens.d_error.T, predicted) < 0.05
    if n >= 2500:    # unpaired: the standard error of each sigma is 1.4 %
        assert _rel_cov_error(np.cov(samples.T), predicted) < 0.05 * 2  # variance: 2x
        assert np.sqrt(np.diag(np.cov(samples.T))) == pytest.approx(
            np.sqrt(np.diag(predicted)), rel=0.05)


def test_locality_grows_with_the_standoff_and_vanishes_at_the_imaging_pose(rover):
    model, cov_delta = _model(rover)
    radii = []
    for standoff in (0.0, 0.01, 0.03):
        pose = _standoff_case(rover, standoff)
        if standoff == 0.0:
            pose["joints_cmd_rad"] = pose["joints_img_rad"]
            pose["designated_m"] = pose["vision_m"]
        sens = locality_sensitivity(model, model.zeros(), np.sqrt(np.diag(cov_delta)), **pose)
        radii.append(radial_quantile(sens.d_error @ cov_delta @ sens.d_error.T))
    assert radii[0] < 1e-9
    assert radii[0] < radii[1] < radii[2]
    # from the model alone (no fresh image) nothing cancels: the whole uncorrected error
    pose.pop("vision_m")
    pose.pop("joints_img_rad")
    alone = calibration_alone_uncertainty(HardwareBelief.prior(model, cov_delta),
                                          CommandPose(**pose))
    assert alone.terms_p95_m["detection"] == 0.0
    assert alone.terms_p95_m["locality"] > 3 * radii[2]


def test_terms_fresh_command_and_calibration(rover, cameras):
    left, right = rover.nominal_cameras.left, rover.nominal_cameras.right
    model, prior = _model(rover)
    pose = _standoff_case(rover)
    px_l, px_r = left.project(pose["vision_m"])[0], right.project(pose["vision_m"])[0]
    cov_px = np.diag([0.05, 0.05]) ** 2
    pair = StereoObservation(left, right, px_l, px_r, cov_px, cov_px, pose["joints_img_rad"])
    command = CommandPose(pose["tool"], pose["gravity"], pose["designated_m"],
                          pose["joints_cmd_rad"])
    fresh = _prior_predictive(HardwareBelief.prior(model, prior), command, pair)
    assert fresh.terms_p95_m["detection"] > 0 and fresh.terms_p95_m["locality"] > 0
    assert fresh.terms_p95_m["calibration"] == 0.0
    assert fresh.p95_m >= max(fresh.terms_p95_m.values())
    assert fresh.p95_m <= np.sqrt(sum(v ** 2 for v in fresh.terms_p95_m.values())) * 1.5
    doc = fresh.to_dict()
    assert set(doc) == {"placement_cov_m2", "placement_p95_m", "terms_p95_m"}
    assert set(doc["terms_p95_m"]) == {"detection", "locality", "calibration"}
    # a calibration's (here: 10x tighter) covariance replaces the prior, as its own term
    calibrated = _prior_predictive(HardwareBelief.fitted(model, model.zeros(), prior / 100),
                                   command, pair)
    assert calibrated.terms_p95_m["locality"] == 0.0
    assert calibrated.terms_p95_m["calibration"] == pytest.approx(
        fresh.terms_p95_m["locality"] / 10, rel=0.02)
    assert calibrated.largest_term in ("detection", "calibration")
    # the configuration's prior (every free parameter of both eyes and the arm) is wider
    # than the rover's (one eye, no twist, base or sag errors)
    default = _prior_predictive(HardwareBelief.prior(model), command, pair)
    assert default.terms_p95_m["locality"] > fresh.terms_p95_m["locality"]
    np.testing.assert_allclose(np.diag(parameter_covariance(model))[~model.free], 0.0)


def test_placement_uncertainty_check_fails_a_command_above_the_limit():
    from epec_ground.checks import check_placement_uncertainty
    from epec_ground.config import ChecksConfig

    cfg = ChecksConfig(max_placement_p95_m=0.001)        # a mission's limit
    ok = check_placement_uncertainty(0.0008, cfg, "locality")
    assert ok.passed and ok.value == 0.0008 and ok.limit == 0.001
    too = check_placement_uncertainty(0.0012, cfg, "locality")
    assert not too.passed
    assert too.reason() == ("placement_uncertainty 1.2 mm (limit 1 mm): limit: mission "
                            "limit (checks.max_placement_p95_m); largest term: locality")
    assert not check_placement_uncertainty(None, cfg).passed
    assert not check_placement_uncertainty(float("nan"), cfg).passed


def test_the_default_placement_limit_is_the_vehicles_requirement():
    """No mission limit: the vehicle's (MER: 1 cm, paper §1); a mission tightens it; an
    arm that states no requirement and no mission limit is not judged a pass."""
    from types import SimpleNamespace

    from epec_ground.arm import load_arm
    from epec_ground.checks import check_placement_uncertainty, placement_limit_m
    from epec_ground.config import ChecksConfig

    cfg = ChecksConfig()
    assert cfg.max_placement_p95_m is None
    for vehicle in ("MER1", "MER2"):
        arm = load_arm(vehicle)
        assert arm.placement_requirement_m == 0.01
        assert placement_limit_m(cfg, arm) == 0.01
        check = check_placement_uncertainty(0.004, cfg, arm=arm)
        assert check.passed and check.limit == 0.01
        assert f"{vehicle} placement requirement" in check.detail
        assert not check_placement_uncertainty(0.012, cfg, arm=arm).passed
    mission = ChecksConfig(max_placement_p95_m=0.002)
    assert placement_limit_m(mission, load_arm("MER1")) == 0.002
    assert not check_placement_uncertainty(0.004, mission, arm=load_arm("MER1")).passed
    none = check_placement_uncertainty(0.0001, cfg, arm=SimpleNamespace(
        vehicle="LAB", placement_requirement_m=None))
    assert none.passed is False and none.limit is None
    assert "no placement limit" in none.detail


def test_uncertainty_block_survives_the_digest(tmp_path):
    """The uplink's uncertainty block is written in SPEC §4 order, read back exactly, and
    covered by the digest (an edited radius is caught)."""
    from epec_ground.base.errors import TamperError
    from epec_ground.uncertainty import combine
    from epec_ground.uplink import read_uplink, write_uplink
    from tests.uplink.test_uplink import sample_doc

    u = combine({"detection": np.diag([1e-8, 2e-8, 4e-8]),
                 "locality": np.full((3, 3), 1e-8) + np.eye(3) * 1e-8})
    path = write_uplink(tmp_path / "MER1_sol0698_T1.yaml", sample_doc(uncertainty=u.to_dict()))
    text = path.read_text()
    assert text.index("correction:") < text.index("uncertainty:") < text.index("checks:")
    back = read_uplink(path).to_dict()["uncertainty"]
    assert back == u.to_dict()
    assert back["terms_p95_m"]["calibration"] == 0.0
    radius = repr(u.p95_m)
    path.write_text(text.replace(f"placement_p95_m: {radius}", "placement_p95_m: 0.0001"))
    with pytest.raises(TamperError):
        read_uplink(path)


@pytest.mark.parametrize("n", [300, pytest.param(1500, marks=pytest.mark.stress)])
def test_fused_statement_matches_monte_carlo(rover, n):
    """A calibrated command fuses the fresh correction with the calibration's prediction
    (``used = K c``): hardware drawn from the (here: a quarter of the rover's) covariance
    and detection noise through the exact errors of both commands agree with the fused
    terms to 5 % (``make test``: 300 draws paired with their linearization;
    ``make test-stress``: 1500 unpaired too)."""
    from epec_ground.uncertainty import combine
    from epec_ground.uncertainty.evidence import fused_terms

    model, cov_delta, sigma, pose, alone_pose, vision_cov, epec = _linearized_standoff(
        rover, 0.0625)
    terms = fused_terms(model, model.zeros(), cov_delta, epec, vision_cov, **alone_pose)
    predicted = combine(terms).cov_m2
    alone = locality_sensitivity(model, model.zeros(), sigma, **alone_pose)
    j_img = alone.d_error - epec.d_error
    p = j_img @ cov_delta @ j_img.T
    gain = p @ np.linalg.inv(p + vision_cov)
    f_epec = placement_error_function(model, model.zeros(), **pose)
    f_alone = placement_error_function(model, model.zeros(), **alone_pose)
    rng = np.random.default_rng(17)
    draws = rng.normal(size=(n, model.size)) * sigma
    noises = rng.multivariate_normal(np.zeros(3), vision_cov, n)
    samples = []
    for d, noise in zip(draws, noises):
        e_alone, e_epec = f_alone(d)[0], f_epec(d)[0]
        samples.append(e_alone - gain @ (e_alone - e_epec + noise))
    samples = np.array(samples)
    linear = draws @ (alone.d_error - gain @ j_img).T - noises @ gain.T
    assert _paired_cov_error(samples, linear, predicted) < 0.05
    if n >= 1500:
        assert np.sqrt(np.diag(np.cov(samples.T))) == pytest.approx(
            np.sqrt(np.diag(predicted)), rel=0.05)
    # fusing is never worse than either the fresh EPEC difference or the model alone
    fresh = combine({"calibration": epec.d_error @ cov_delta @ epec.d_error.T,
                     "detection": vision_cov})
    assert combine(terms).p95_m <= fresh.p95_m + 1e-12
    assert combine(terms).p95_m <= radial_quantile(
        alone.d_error @ cov_delta @ alone.d_error.T) + 1e-12


def test_exact_camera_columns_agree_with_differences_of_the_whole_error(rover):
    model, prior = _model(rover)
    sigma = np.sqrt(np.diag(prior))
    sigma[[model.index("arm.alpha_rad[1]"), model.index("arm.sag_scale")]] = [1e-3, 0.2]
    for pose in (_standoff_case(rover), {**_standoff_case(rover), "joints_img_rad": None,
                                         "vision_m": None}):
        fast = locality_sensitivity(model, model.zeros(), sigma, **pose)
        slow = differenced_sensitivity(model, model.zeros(), sigma, **pose)
        scale = np.abs(slow.d_error * sigma).max()
        np.testing.assert_allclose(fast.d_error * sigma, slow.d_error * sigma,
                                   atol=0.01 * scale)
        gap_scale = np.abs(slow.d_gap * sigma).max() + 1e-12
        np.testing.assert_allclose(fast.d_gap * sigma, slow.d_gap * sigma,
                                   atol=0.01 * gap_scale)


def test_a_history_command_states_the_earlier_detection_from_its_record(rover):
    """A command from an earlier sol's correction carries that detection's noise: with the
    history's record (migration 5: pixels, sigmas, camera digests) its detection term is
    the earlier pair's vision covariance; without one (or with other cameras) it is not
    known and left out, as before."""
    from types import SimpleNamespace

    from epec_ground.calibration.nominal_digests import camera_sha256
    from epec_ground.uncertainty import command_uncertainty

    left, right = rover.nominal_cameras.left, rover.nominal_cameras.right
    pose = _standoff_case(rover)
    vision = pose["vision_m"] + np.array([0.004, -0.002, 0.003])   # the earlier correction
    px_l, px_r = left.project(vision)[0], right.project(vision)[0]
    kinematic = pose["vision_m"]
    command = SimpleNamespace(target_id="T1", tool="MB", source="history",
                              joints_rad=pose["joints_cmd_rad"], gravity=pose["gravity"],
                              designated_position_m=pose["designated_m"])
    record = SimpleNamespace(left_px=px_l, right_px=px_r, left_sigma_px=(0.2, 0.2),
                             right_sigma_px=(0.2, 0.3), joints_rad=pose["joints_img_rad"],
                             left_camera_sha256=camera_sha256(left),
                             right_camera_sha256=camera_sha256(right))
    common = dict(arm=rover.nominal_arm, left_model=left, right_model=right,
                  imaged_at=(kinematic, kinematic - vision))
    unknown = command_uncertainty(command, **common)
    assert unknown.terms_p95_m["detection"] == 0.0
    stated = command_uncertainty(command, **common, imaged_record=record)
    expected = vision_covariance(left, right, px_l, px_r, np.diag([0.2, 0.2]) ** 2,
                                 np.diag([0.2, 0.3]) ** 2).cov_px_m2
    assert stated.terms_p95_m["detection"] == pytest.approx(radial_quantile(expected),
                                                            rel=1e-6)
    assert stated.terms_p95_m["detection"] > 0.1 * stated.terms_p95_m["locality"]
    # locality from the same earlier pose either way (recorded joints or re-solved ones)
    assert stated.terms_p95_m["locality"] == pytest.approx(unknown.terms_p95_m["locality"],
                                                           rel=0.05)
    # with its pixels the earlier correction is evidence too; without them it is not used
    assert stated.extra["conditioned"] == 1.0 and "conditioned" not in unknown.extra
    other = SimpleNamespace(**{**vars(record), "left_camera_sha256": "0" * 64})
    assert command_uncertainty(command, **common,
                               imaged_record=other).terms_p95_m["detection"] == 0.0


def _linear_case(rng, size=9):
    """A random linear error model: locality ``L``, imaged ``J`` (3, P), prior and noise."""
    imaged = rng.normal(size=(3, size)) * 1e-3
    locality = 0.3 * imaged @ rng.normal(size=(size, size)) * 0.4 + rng.normal(
        size=(3, size)) * 1e-4
    cov_delta = np.diag(rng.uniform(0.5, 2.0, size) ** 2)
    vision_cov = np.diag([4e-8, 1e-8, 9e-8])
    return locality, imaged, cov_delta, vision_cov


def test_conditioning_on_the_correction_matches_monte_carlo():
    """e = L d - n given y = J d + n: 1e4 joint draws; the residual about the stated mean
    has the stated covariance (5 %), is uncorrelated with y, and the stated radius holds
    95 % of the errors (the second moment about the target is the statement)."""
    from epec_ground.uncertainty import condition_on_correction

    rng = np.random.default_rng(21)
    locality, imaged, cov_delta, vision_cov = _linear_case(rng)
    n = 10_000
    d = rng.normal(size=(n, len(cov_delta))) * np.sqrt(np.diag(cov_delta))
    noise = rng.multivariate_normal(np.zeros(3), vision_cov, n)
    y = d @ imaged.T + noise
    e = d @ locality.T - noise
    basis = [condition_on_correction(v, locality, imaged, cov_delta, vision_cov,
                                     limit=np.inf) for v in np.eye(3)]
    gain = np.stack([b.mean_m for b in basis], axis=1)    # the mean is linear in y
    residual = e - y @ gain.T
    assert _rel_cov_error(np.cov(residual.T), basis[0].cov_m2) < 0.05
    whiten = np.linalg.cholesky(np.linalg.inv(np.cov(y.T)))
    corr = (residual / residual.std(axis=0)).T @ (y @ whiten) / n
    assert np.abs(corr).max() < 0.05
    # |e| within the stated radius r(M) <=> radial_cdf(M, |e|) <= 95 % (the radius is the
    # cdf's inverse): one batched cdf over the statements of 2000 draws instead of a root
    # solve each; the statement (mean and second moment) and its radius checked on 25
    cover = 2000                      # the standard error of the fraction: 0.5 %
    means = y[:cover] @ gain.T
    seconds = basis[0].cov_m2 + means[:, :, None] * means[:, None, :]
    inside = radial_cdf(seconds, np.linalg.norm(e[:cover], axis=1)) <= 0.95
    for k in range(25):
        given = condition_on_correction(y[k], locality, imaged, cov_delta, vision_cov,
                                        limit=np.inf)
        np.testing.assert_allclose(given.second_moment_m2, seconds[k], rtol=1e-9,
                                   atol=1e-12 * np.abs(seconds[k]).max())
        assert inside[k] == (np.linalg.norm(e[k]) <= radial_quantile(given.second_moment_m2))
    assert 0.94 <= np.mean(inside) <= 0.99
    # and it is sharper than the prior-predictive statement
    prior = radial_quantile(locality @ cov_delta @ locality.T + vision_cov)
    assert radial_quantile(basis[0].cov_m2) < 0.8 * prior


def test_a_correction_the_prior_does_not_explain_is_not_used():
    from epec_ground.uncertainty import condition_on_correction

    locality, imaged, cov_delta, vision_cov = _linear_case(np.random.default_rng(22))
    s = imaged @ cov_delta @ imaged.T + vision_cov
    direction = np.linalg.cholesky(s) @ np.array([1.0, 0.0, 0.0])   # whitened length 1
    ok = condition_on_correction(3 * direction, locality, imaged, cov_delta, vision_cov)
    assert ok.used and ok.mahalanobis2 == pytest.approx(9.0)
    # the limit is the 99.9 % quantile of chi-square with 3 degrees of freedom (the
    # correction is a 3-vector): a 1-in-300 correction is still evidence, a 1-in-2000 one
    # is not (quantiles from scipy, not from the module)
    rare = condition_on_correction(np.sqrt(stats.chi2.isf(1 / 300, 3)) * direction,
                                   locality, imaged, cov_delta, vision_cov)
    assert rare.used and rare.mahalanobis2 == pytest.approx(stats.chi2.isf(1 / 300, 3))
    far = condition_on_correction(np.sqrt(stats.chi2.isf(1 / 2000, 3)) * direction,
                                  locality, imaged, cov_delta, vision_cov)
    assert not far.used
    np.testing.assert_allclose(far.second_moment_m2,
                               locality @ cov_delta @ locality.T + vision_cov)


def test_the_conditioned_statement_covers_the_exact_error_from_the_standoff(rover):
    """Hardware drawn from the rover's prior (half its sigmas) through the exact,
    nonlinear errors: the correction the pair measures (``vision - kinematic``, the
    hardware's pixels through the nominal cameras) and the final error of the command; the
    statement given each measured correction holds 92-99.5 % of them and is sharper than
    the prior-predictive one."""
    from epec_ground.uncertainty import condition_on_correction
    from epec_ground.uncertainty.evidence import _imaged_jacobian
    from epec_ground.uncertainty.locality import _triangulated

    model, cov_delta, sigma, pose, alone_pose, vision_cov, epec = _linearized_standoff(
        rover, 0.25)
    _, imaged = _imaged_jacobian(model, model.zeros(), cov_delta, epec, **alone_pose)
    arm0, left0, right0 = model.apply(model.zeros())
    q_img = pose["joints_img_rad"]
    kinematic = arm0.forward(q_img, tool="MB", gravity=pose["gravity"]).position
    error = placement_error_function(model, model.zeros(), **pose)
    rng = np.random.default_rng(23)
    seconds, errs = [], []
    for d in rng.normal(size=(300, model.size)) * sigma:
        arm, left, right = model.apply(d)
        true = arm.forward(q_img, tool="MB", gravity=pose["gravity"]).position
        noise = rng.multivariate_normal(np.zeros(3), vision_cov)
        y = _triangulated(left, right, left0, right0, true)[0] - kinematic + noise
        e = error(d)[0] - noise
        given = condition_on_correction(y, epec.d_error, imaged, cov_delta, vision_cov)
        seconds.append(given.second_moment_m2)
        errs.append(np.linalg.norm(e))
    seconds, errs = np.array(seconds), np.array(errs)
    # within the stated radius <=> the statement's radial cdf at the error <= 95 % (one
    # batched cdf, not a root solve a draw; the radius itself on the first 10)
    inside = radial_cdf(seconds, errs) <= 0.95
    assert [errs[k] <= radial_quantile(seconds[k]) for k in range(10)] == list(inside[:10])
    assert 0.92 <= np.mean(inside) <= 0.995          # measured: 0.993 (prior: 0.953)
    prior_radius = radial_quantile(epec.d_error @ cov_delta @ epec.d_error.T + vision_cov)
    # sharpness: the median radius below 0.8 x the prior's (one radius for every draw;
    # measured 2.07 / 2.91 of the median error), i.e. more than half the statements hold
    # 95 % within 0.8 x the prior's radius
    assert np.mean(radial_cdf(seconds, np.full(len(seconds), 0.8 * prior_radius)) > 0.95) > 0.5
