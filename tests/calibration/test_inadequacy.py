"""Model inadequacy (issue 29, SPEC §8): what the fitted parameters cannot explain, estimated
from leave-one-sol-out, written into the calibration file and carried into every covariance
derived from it; the consistency check's false-alarm probability and its message."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.stats import chi2

from epec_ground.calibration.calibrated import Calibrated
from epec_ground.calibration.file_format import read_calibration
from epec_ground.calibration.fit import (
    CalibrationData,
    correction_covariances,
    estimate_inadequacy,
)
from epec_ground.calibration.run import calibrate
from epec_ground.checks import Check
from epec_ground.config import EpecConfig
from epec_ground.sim.perturb import draw_unmodelled_errors
from epec_ground.sim.rover import SyntheticRover
from epec_ground.uncertainty import radial_quantile

from .helpers import error_model, poses

HISTORY = range(1, 6)
NEW = range(6, 9)
NOISE_PX = 0.05


def test_estimate_inadequacy_recovers_a_known_covariance():
    rng = np.random.default_rng(3)
    n = 1500
    scale = 1e-4
    root = rng.normal(size=(n, 3, 3)) * scale * 0.6
    a = root @ root.transpose(0, 2, 1)
    q = np.array([[2.0, 0.5, 0.0], [0.5, 1.0, 0.2], [0.0, 0.2, 0.5]]) * scale ** 2
    c = np.array([rng.multivariate_normal(np.zeros(3), ai + q) for ai in a])
    est = estimate_inadequacy(c, a)
    np.testing.assert_allclose(est.cov_m2, q, atol=0.2 * scale ** 2)
    assert est.chi2_per_dof_without > 1.3 and abs(est.chi2_per_dof - 1.0) < 0.1
    # 3 % wrong matches, centimetres off: trimmed, the estimate hardly moves
    bad = c.copy()
    bad[:45] += rng.normal(size=(45, 3)) * 1e-2
    trimmed = estimate_inadequacy(bad, a)
    np.testing.assert_allclose(trimmed.cov_m2, q, atol=0.3 * scale ** 2)
    assert trimmed.used <= n - 40
    # a model that holds: (almost) nothing left to explain
    exact = np.array([rng.multivariate_normal(np.zeros(3), ai) for ai in a[:400]])
    assert radial_quantile(estimate_inadequacy(exact, a[:400]).cov_m2) < 0.35 * scale


def _observe(hw_arm, cameras, unmodelled, sols, joints, gravity, seed):
    """Pixels of the ring of a hardware with errors outside the model, each sol's poses
    reached from the previous one (backlash), plus detection noise."""
    rng = np.random.default_rng(seed)
    px = np.empty((len(sols), 2, 2))
    previous = None
    for i, (sol, q, g) in enumerate(zip(sols, joints, gravity)):
        if i and sols[i - 1] != sol:
            previous = None
        ring = unmodelled.forward(hw_arm, q, tool="MB", gravity=g, sol=int(sol),
                                  previous_rad=previous).position
        px[i] = [cameras[0].project(ring)[0], cameras[1].project(ring)[0]]
        previous = q
    return px + rng.normal(0.0, NOISE_PX, px.shape)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    rover = SyntheticRover("MER1", "combined1", seed=7)
    em = error_model(rover)
    truth = np.where(em.free, np.random.default_rng(4).normal(size=em.size) * em.prior_sigma
                     * 0.5, 0.0)
    hw_arm, left, right = em.apply(truth)
    unmodelled = draw_unmodelled_errors(9, encoder_m=1e-4, thermal_m=1e-4, backlash_m=1e-4)
    sols, joints, gravity = poses(rover, [*HISTORY, *NEW], 8)
    px = _observe(hw_arm, (left, right), unmodelled, sols, joints, gravity, seed=5)
    n = len(sols)
    data = CalibrationData("MER1", sols, joints, gravity, px, np.full((n, 2, 2), NOISE_PX),
                           tuple((f"L{i}", f"R{i}") for i in range(n)))
    old = np.isin(sols, list(HISTORY))
    outcome = calibrate(data.subset(old), rover.nominal_arm, em.cameras["left"],
                        em.cameras["right"], EpecConfig(), tmp_path_factory.mktemp("cal"))
    doc = read_calibration(outcome.path)
    cal = doc.calibrated(rover.nominal_arm, em.cameras["left"], em.cameras["right"])
    return SimpleNamespace(rover=rover, em=em, truth=truth, unmodelled=unmodelled,
                           data=data, new=data.subset(~old), outcome=outcome, doc=doc, cal=cal,
                           hw=(hw_arm, left, right))


def test_the_file_states_the_model_inadequacy_and_its_use_carries_it(world):
    q = world.outcome.heldout.inadequacy
    entry = world.doc.model_inadequacy
    assert entry is not None and entry.estimated_from == "leave-one-sol-out"
    assert entry.workspace_scaling == "constant" and entry.correlation_length_m > 0
    np.testing.assert_allclose(np.array(entry.cov_m2), q.cov_m2, rtol=1e-12, atol=0)
    assert entry.p95_m == pytest.approx(radial_quantile(q.cov_m2))
    # errors of 0.1 mm the model cannot hold: the held-out excess is stated, tenths of a mm
    assert q.chi2_per_dof_without > 1.2
    assert 3e-5 < entry.p95_m < 1e-3
    np.testing.assert_allclose(world.cal.inadequacy_cov_m2, q.cov_m2)
    m = world.new
    p = world.cal.parameter_cov_m2(m.joints_rad[0], m.gravity[0], m.pixels_px[0])
    np.testing.assert_allclose(
        world.cal.prediction_cov_m2(m.joints_rad[0], m.gravity[0], m.pixels_px[0]),
        p + q.cov_m2)


def test_held_out_sols_are_chi_square_consistent_with_the_stated_covariance(world):
    """New sols of the same hardware (never in the fit): their corrections through the
    calibration, whitened by parameters + detection + inadequacy, are chi-square(3)."""
    cal, m = world.cal, world.new
    c, a = correction_covariances(world.em, cal.delta, cal.covariance, m, NOISE_PX)
    with_q = np.einsum("ni,ni->n", c, np.linalg.solve(a + cal.inadequacy_cov_m2,
                                                      c[..., None])[..., 0])
    without = np.einsum("ni,ni->n", c, np.linalg.solve(a, c[..., None])[..., 0])
    assert 0.5 < with_q.mean() / 3.0 < 1.6, with_q.mean() / 3.0
    assert np.mean(with_q > chi2.ppf(0.99, 3)) <= 0.05
    assert without.mean() > with_q.mean() * 1.2


def test_consistency_passes_unchanged_hardware_and_flags_a_change(world):
    cal, m = world.cal, world.new
    p = EpecConfig().checks.calibration_consistency_p
    fused = [cal.fuse(q, g, px, np.full((2, 2), NOISE_PX), false_alarm_p=p)
             for q, g, px in zip(m.joints_rad, m.gravity, m.pixels_px)]
    assert all(f.consistent for f in fused)
    assert all(f.limit2 == pytest.approx(chi2.ppf(1 - p, 3)) for f in fused)
    # a 2 mm longer upper arm: every pair of the first sol after it disagrees
    hw_arm, left, right = world.hw
    longer = hw_arm.replace(a_m=np.asarray(hw_arm.a_m) + [0, 2e-3, 0, 0, 0])
    first = m.sols == m.sols.min()
    px = _observe(longer, (left, right), world.unmodelled, m.sols[first], m.joints_rad[first],
                  m.gravity[first], seed=6)
    changed = [cal.fuse(q, g, x, np.full((2, 2), NOISE_PX), false_alarm_p=p)
               for q, g, x in zip(m.joints_rad[first], m.gravity[first], px)]
    assert sum(not f.consistent for f in changed) >= len(changed) - 1
    # a looser false-alarm probability is a lower limit
    loose = cal.fuse(m.joints_rad[0], m.gravity[0], m.pixels_px[0], np.full((2, 2), NOISE_PX),
                     false_alarm_p=0.2)
    assert loose.limit2 == pytest.approx(chi2.ppf(0.8, 3))
    assert loose.limit2 < fused[0].limit2


def test_the_fused_gain_and_covariance_follow_the_inadequacy_correlation(world):
    """A command point far from the image shares none of the inadequacy: the image cannot
    correct it there, and the whole of it stays in the covariance."""
    cal, m = world.cal, world.new
    q, g, px = m.joints_rad[0], m.gravity[0], m.pixels_px[0]
    near = cal.fuse(q, g, px, np.full((2, 2), NOISE_PX))            # at the imaging pose
    far = cal.fuse(q, g, px, np.full((2, 2), NOISE_PX),
                   command_m=cal.kinematic_m(q, g) + [0.0, 0.0, 0.5])
    assert near.correlation == 1.0 and far.correlation < 1e-6
    p_only = near.prediction_cov_m2 - near.inadequacy_cov_m2
    total = near.prediction_cov_m2 + near.measurement_cov_m2
    np.testing.assert_allclose(far.used_m, p_only @ np.linalg.solve(total, near.measured_m),
                               atol=1e-12)
    assert np.trace(far.covariance_m2) > np.trace(near.covariance_m2)
    assert np.all(np.linalg.eigvalsh(far.covariance_m2 - near.inadequacy_cov_m2) > -1e-15)


def test_every_calibrated_statement_includes_the_inadequacy(world):
    """The stated radius of a command from the calibration alone and of a fused one, with
    the file's inadequacy and without it (the same fit)."""
    from epec_ground.uncertainty import command_uncertainty

    cal, m, rover = world.cal, world.new, world.rover
    plain = Calibrated(cal.em, cal.delta, cal.covariance)
    nl, nr = world.em.cameras["left"], world.em.cameras["right"]
    q, g, px = m.joints_rad[0], m.gravity[0], m.pixels_px[0]
    kin = cal.kinematic_m(q, g)
    approach = rover.nominal_arm.forward(q, tool="MB", gravity=g).approach
    q_cmd = cal.arm.inverse(kin + 0.03 * np.asarray(approach), approach, seed=q, gravity=g)
    designated = rover.nominal_arm.forward(q_cmd, tool="MB", gravity=g).position
    det = SimpleNamespace(cov_px2=np.eye(2) * NOISE_PX ** 2)
    measurement = SimpleNamespace(left_px=px[0], right_px=px[1], detection_left=det,
                                  detection_right=det, joints_rad=q, gravity=g)
    stated = {}
    for source in ("calibration", "fresh"):
        command = SimpleNamespace(target_id="T1", tool="MB", source=source, joints_rad=q_cmd,
                                  designated_position_m=designated, gravity=g)
        for name, c in (("with", cal), ("without", plain)):
            stated[source, name] = command_uncertainty(
                command, arm=rover.nominal_arm, left_model=nl, right_model=nr,
                measurement=measurement if source == "fresh" else None, calibrated=c)
    qcov = cal.inadequacy_cov_m2
    alone_with, alone_without = stated["calibration", "with"], stated["calibration", "without"]
    np.testing.assert_allclose(alone_with.terms_cov_m2["calibration"]
                               - alone_without.terms_cov_m2["calibration"], qcov, atol=1e-15)
    assert alone_with.p95_m >= radial_quantile(qcov)
    fused_with, fused_without = stated["fresh", "with"], stated["fresh", "without"]
    assert fused_with.p95_m > fused_without.p95_m
    # 3 cm from the image: the share (1 - rho^2) of Q the image does not measure stays
    rho = np.exp(-0.5 * (0.03 / cal.correlation_length_m) ** 2)
    assert fused_with.p95_m >= radial_quantile((1 - rho ** 2) * qcov) * 0.95


def test_the_consistency_message_leads_with_the_statistic_and_its_limit(world):
    from epec_ground.calibration.correction import calibrated_correction

    cal, m, rover = world.cal, world.new, world.rover
    cal.calibration_id = "MER1_calibration_sol0005_abc"
    i = 0
    q, g = m.joints_rad[i], m.gravity[i]
    bumped = m.pixels_px[i] + [[0.0, 0.0], [1.5, 0.0]]   # the right eye 1.5 px off
    kin = cal.kinematic_m(q, g)
    approach = rover.nominal_arm.forward(q, tool="MB", gravity=g).approach
    target = SimpleNamespace(id="T1", position_m=rover.nominal_arm.forward(q, tool="MB",
                                                                           gravity=g).position
                             + 0.03 * np.asarray(approach), approach=approach, tool="MB",
                             left_px=None, right_px=None)
    measurement = SimpleNamespace(left_px=bumped[0], right_px=bumped[1], joints_rad=q,
                                  gravity=g)
    config = EpecConfig()
    correction, (check,) = calibrated_correction(
        cal, target, measurement, rover.nominal_arm, config, world.em.cameras["left"],
        world.em.cameras["right"], np.full((2, 2), NOISE_PX))
    assert correction is not None and kin is not None
    assert check.name == "calibration_consistency" and check.passed is False
    assert check.value > check.limit == pytest.approx(chi2.ppf(1 - 1e-3, 3))
    text = check.reason()
    assert text.startswith(f"calibration_consistency Mahalanobis² {check.value:.1f} > "
                           f"{check.limit:.1f} (p = 0.001; disagreement ")
    assert text.endswith("calibration MER1_calibration_sol0005_abc")
    # the sol-level line names the calibration
    from epec_ground.pipeline.results import SolResult

    sol = SimpleNamespace(vehicle="MER1", sol=6, targets=[SimpleNamespace(
        target=SimpleNamespace(id="T1"), command=SimpleNamespace(checks=(check,)))],
        calibration_tests=())
    (line,) = SolResult.hardware_change_lines(sol)
    assert line.startswith("MER1 sol 6: hardware may have changed since calibration "
                           "MER1_calibration_sol0005_abc: ")
    assert "T1 (calibration_consistency Mahalanobis²" in line
    # a failed sol-level test leads the line, with its statistic and limit
    from epec_ground.calibration.calibrated import SolConsistency

    stale = SolConsistency(61.2, float(chi2.ppf(1 - 1e-3, 24)), 8, 1e-3)
    sol.calibration_tests = (("MER1_calibration_sol0005_abc", stale),)
    (line,) = SolResult.hardware_change_lines(sol)
    assert line.startswith("MER1 sol 6: hardware may have changed since calibration "
                           "MER1_calibration_sol0005_abc: sol-level Mahalanobis² 61.2 > 51.2 "
                           "(chi-square 24 dof, p 0.001) over 8 pairs: ")
    assert "T1 (calibration_consistency Mahalanobis²" in line


def test_a_passing_check_reads_with_its_side():
    ok = Check("calibration_consistency", True, 2.5, 16.3, "(p = 0.001; disagreement 0.01 mm)")
    assert ok.reason() == ("calibration_consistency Mahalanobis² 2.5 <= 16.3 (p = 0.001; "
                           "disagreement 0.01 mm)")
    assert ok.to_dict()["value"] == 2.5 and ok.to_dict()["limit"] == 16.3


def test_the_sol_level_test_passes_unchanged_hardware_and_flags_a_change(world):
    """With errors outside the model (its stated inadequacy and correlation length): each
    new sol of unchanged hardware passes the pooled test; the first sol after a 2 mm link
    fails it."""
    from epec_ground.calibration.calibrated import sol_consistency

    cal, m = world.cal, world.new
    p = EpecConfig().checks.calibration_consistency_p
    sigma = np.full((2, 2), NOISE_PX)
    for sol in np.unique(m.sols):
        at = m.sols == sol
        test = sol_consistency([(cal, q, g, px, sigma) for q, g, px in
                                zip(m.joints_rad[at], m.gravity[at], m.pixels_px[at])], p)
        assert test.consistent and test.pairs == int(at.sum()), test.reason()
    hw_arm, left, right = world.hw
    longer = hw_arm.replace(a_m=np.asarray(hw_arm.a_m) + [0, 2e-3, 0, 0, 0])
    first = m.sols == m.sols.min()
    px = _observe(longer, (left, right), world.unmodelled, m.sols[first], m.joints_rad[first],
                  m.gravity[first], seed=6)
    test = sol_consistency([(cal, q, g, x, sigma) for q, g, x in
                            zip(m.joints_rad[first], m.gravity[first], px)], p)
    assert not test.consistent and test.limit2 == pytest.approx(chi2.ppf(1 - p, test.dof))


def test_a_failed_sol_level_test_rejects_a_consistent_pair_and_names_it(world):
    """A pair that passes its own test still fails ``calibration_consistency`` when the sol
    says the calibration is stale, the sol-level statistic leading; the correction is the
    same (review re-derives it without the sol)."""
    from epec_ground.calibration.calibrated import SolConsistency
    from epec_ground.calibration.correction import calibrated_correction

    cal, m, rover = world.cal, world.new, world.rover
    cal.calibration_id = "MER1_calibration_sol0005_abc"
    q, g = m.joints_rad[0], m.gravity[0]
    nominal = rover.nominal_arm.forward(q, tool="MB", gravity=g)
    target = SimpleNamespace(id="T1", position_m=nominal.position + 0.03 * np.asarray(
        nominal.approach), approach=nominal.approach, tool="MB", left_px=None, right_px=None)
    measurement = SimpleNamespace(left_px=m.pixels_px[0][0], right_px=m.pixels_px[0][1],
                                  joints_rad=q, gravity=g)
    args = (cal, target, measurement, rover.nominal_arm, EpecConfig(),
            world.em.cameras["left"], world.em.cameras["right"], np.full((2, 2), NOISE_PX))
    alone, (own,) = calibrated_correction(*args)
    good = SolConsistency(20.0, float(chi2.ppf(1 - 1e-3, 24)), 8, 1e-3)
    stale = SolConsistency(61.2, float(chi2.ppf(1 - 1e-3, 24)), 8, 1e-3)
    _c, (passed,) = calibrated_correction(*args, sol=good)
    correction, (check,) = calibrated_correction(*args, sol=stale)
    assert own.passed and passed.passed and "sol-level Mahalanobis² 20.0 <= 51.2" in passed.detail
    np.testing.assert_allclose(correction, alone)
    assert check.name == "calibration_consistency" and check.passed is False
    assert (check.value, check.limit) == (61.2, stale.limit2)
    assert check.reason().startswith("calibration_consistency Mahalanobis² 61.2 > 51.2 "
                                     "(sol-level test: chi-square 24 dof, p = 0.001, over 8 "
                                     f"pairs; this pair Mahalanobis² {own.value:.1f} <= ")
    assert check.reason().endswith("calibration MER1_calibration_sol0005_abc")
