"""The calibration's error model: parameters, gauge, models, ring pixels and Jacobians."""

from __future__ import annotations

import numpy as np
import pytest

from epec_ground.arm import load_arm
from epec_ground.base.errors import InputError
from epec_ground.calibration.error_model import ErrorModel
from epec_ground.config import CalibrationConfig
from epec_ground.sim.perturb import hazcam_pair

JOINTS = np.array([[0.1, -0.6, 2.0, -1.2, 0.3], [0.0, -0.5, 1.8, -1.0, -0.2],
                   [-0.2, -0.7, 2.2, -1.5, 0.1], [0.25, -0.4, 1.6, -0.9, 0.6]])
GRAVITY = np.array([0.05, -0.03, 1.0]) / np.linalg.norm([0.05, -0.03, 1.0])


@pytest.fixture(scope="module")
def nominal():
    pair = hazcam_pair()
    return load_arm("MER1"), pair.left, pair.right


def _random_delta(em: ErrorModel, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=em.size) * em.prior_sigma * em.free


@pytest.mark.parametrize("gauge", ["left_camera", "arm_base"])
def test_gauge_holds_six_rigid_motions_and_the_base_duplicates_of_joint_1(nominal, gauge):
    em = ErrorModel(*nominal, CalibrationConfig(gauge=gauge))
    held = {n for n, f in zip(em.names, em.free) if not f}
    if gauge == "left_camera":
        assert held == {"left.position_m[0]", "left.position_m[1]", "left.position_m[2]",
                        "left.rotation_rad[0]", "left.rotation_rad[1]",
                        "left.rotation_rad[2]", "arm.base_position_m[2]",
                        "arm.base_rotation_rad[2]"}
    else:
        assert held == ({f"arm.base_position_m[{i}]" for i in range(3)}
                        | {f"arm.base_rotation_rad[{i}]" for i in range(3)}
                        | {"arm.theta_offset_rad[0]", "arm.d_m[0]"})
    assert em.prior_sigma.shape == em.free.shape == (len(em.names),)
    assert len(set(em.names)) == len(em.names)
    assert em.prior_sigma[em.index("left.d_hc_px")] == 5.0
    assert em.prior_sigma[em.index("arm.theta_offset_rad[3]")] == pytest.approx(
        np.radians(0.5))


def test_base_z_rotation_and_translation_duplicate_joint_1_offset_and_d1(nominal):
    """Why the gauge holds them: the base z axis is joint 1's axis."""
    arm = nominal[0]
    by_offset = arm.perturbed(delta_theta_offset_rad=[1e-3, 0, 0, 0, 0],
                              delta_d_m=[2e-3, 0, 0, 0, 0])
    by_base = arm.perturbed(base_rotation_rad=arm.rover_T_base[:3, :3] @ [0, 0, 1e-3],
                            base_translation_m=arm.rover_T_base[:3, :3] @ [0, 0, 2e-3])
    np.testing.assert_allclose(by_offset.forward(JOINTS).position,
                               by_base.forward(JOINTS).position, atol=1e-12)


def test_zero_delta_is_the_nominal_models(nominal):
    em = ErrorModel(*nominal)
    arm2, left2, right2 = em.apply(em.zeros())
    np.testing.assert_allclose(arm2.forward(JOINTS, gravity=GRAVITY).position,
                               nominal[0].forward(JOINTS, gravity=GRAVITY).position, atol=1e-15)
    for got, want in ((left2, nominal[1]), (right2, nominal[2])):
        for key in ("c", "a", "h", "v"):
            np.testing.assert_allclose(getattr(got, key), getattr(want, key), atol=1e-12)


@pytest.mark.parametrize("gauge,sag_model", [("left_camera", "scale"),
                                             ("arm_base", "per_joint")])
def test_ring_pixels_are_the_applied_models_projection(nominal, gauge, sag_model):
    em = ErrorModel(*nominal, CalibrationConfig(gauge=gauge, sag_model=sag_model))
    delta = _random_delta(em, 3)
    arm2, left2, right2 = em.apply(delta)
    ring = arm2.forward(JOINTS, tool="MB", gravity=GRAVITY).position
    px = em.ring_pixels(delta, JOINTS, GRAVITY)
    assert px.shape == (len(JOINTS), 2, 2)
    # CAHVORE's projection iterates: agreement to its convergence, far below a detection
    np.testing.assert_allclose(px[:, 0], left2.project(ring)[0], atol=1e-6)
    np.testing.assert_allclose(px[:, 1], right2.project(ring)[0], atol=1e-6)
    np.testing.assert_allclose(em.ring_positions(delta, JOINTS, GRAVITY), ring, atol=1e-15)
    # a delta changes the pixels (the model is not the nominal one)
    assert np.max(np.abs(px - em.ring_pixels(em.zeros(), JOINTS, GRAVITY))) > 0.5


@pytest.mark.parametrize("gravity", [None, GRAVITY])
@pytest.mark.parametrize("sag_model", ["scale", "per_joint"])
def test_jacobian_equals_central_differences(nominal, gravity, sag_model):
    em = ErrorModel(*nominal, CalibrationConfig(gauge="left_camera", sag_model=sag_model))
    delta = _random_delta(em, 5)
    px, jac = em.ring_pixels_jacobian(delta, JOINTS, gravity)
    np.testing.assert_allclose(px, em.ring_pixels(delta, JOINTS, gravity), atol=0)
    assert jac.shape == (len(JOINTS), 2, 2, em.size)
    assert not np.any(jac[..., ~em.free])
    for k in np.flatnonzero(em.free):
        h = 1e-3 * em.prior_sigma[k]
        plus, minus = delta.copy(), delta.copy()
        plus[k] += h
        minus[k] -= h
        fd = (em.ring_pixels(plus, JOINTS, gravity) - em.ring_pixels(minus, JOINTS, gravity))
        fd /= 2 * h
        scale = np.max(np.abs(fd))
        if gravity is None and em.names[k].startswith("arm.sag_scale"):
            assert scale == 0.0 and not np.any(jac[..., k])
            continue
        assert scale > 0, em.names[k]
        np.testing.assert_allclose(jac[..., k], fd, atol=2e-5 * scale, err_msg=em.names[k])


def test_bad_deltas_are_refused(nominal):
    em = ErrorModel(*nominal)
    with pytest.raises(InputError, match="shape"):
        em.ring_pixels(np.zeros(3), JOINTS)
    held = em.zeros()
    held[em.index("left.position_m[0]")] = 1e-3
    with pytest.raises(InputError, match="gauge-held"):
        em.apply(held)
    with pytest.raises(InputError, match="unknown calibration parameter"):
        em.index("arm.nothing")


def test_a_rigid_arm_holds_its_sag_parameter(nominal):
    arm = nominal[0].replace(joint_stiffness_nm_per_rad=np.full(5, np.inf))
    em = ErrorModel(arm, nominal[1], nominal[2])
    assert not em.free[em.index("arm.sag_scale")]


def test_dict_round_trip(nominal):
    em = ErrorModel(*nominal)
    delta = _random_delta(em, 9)
    np.testing.assert_array_equal(em.from_dict(em.to_dict(delta)), delta)
