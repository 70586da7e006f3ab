"""Gravity sag: torques from the Jacobian transpose, sagged forward and inverse, and the
check against the flight software's own estimate in real Opportunity labels."""

from __future__ import annotations

import numpy as np
import pytest

from epec_ground.arm import load_arm
from epec_ground.arm.sag import gravity_torques_nm, sag_deflection_rad
from epec_ground.base.errors import InputError
from tests.arm.mer_labels import STIFFNESS_FIT_LABEL, compare_sag, mer_labels
from tests.conftest import MER_DATA

LEVEL = np.array([0.0, 0.0, 1.0])  # +z down in the rover frame


def _potential_energy_j(arm, q, gravity):
    """-sum m_i g G . c_i: gravity's potential, whose -gradient is the joint torque."""
    frames = arm.link_frames(q)
    com_h = np.concatenate([arm.link_com_m, np.ones((5, 1))], axis=1)
    centres = np.einsum("irc,ic->ir", frames[1:, :3, :], com_h)
    return -arm.gravity_mps2 * np.sum(arm.link_mass_kg * (centres @ gravity))


@pytest.mark.parametrize("vehicle", ["MER1", "MER2"])
def test_torques_are_minus_the_gradient_of_potential_energy(vehicle):
    arm = load_arm(vehicle)
    rng = np.random.default_rng(2)
    gravity = np.array([0.2, -0.15, 0.9])
    gravity /= np.linalg.norm(gravity)
    for q in rng.uniform(-2.5, 2.5, size=(5, 5)):
        numeric = np.empty(5)
        for j in range(5):
            dq = np.zeros(5)
            dq[j] = 1e-6
            numeric[j] = -(_potential_energy_j(arm, q + dq, gravity)
                           - _potential_energy_j(arm, q - dq, gravity)) / 2e-6
        np.testing.assert_allclose(gravity_torques_nm(arm, q, gravity), numeric, atol=1e-7)


def test_full_reach_droops_a_few_millimetres_straight_down():
    arm = load_arm("MER1")
    stretched = np.zeros(5)  # upper arm and forearm horizontal, straight out
    droop = arm.forward(stretched, "MB", gravity=LEVEL).position - arm.forward(stretched, "MB")\
        .position
    assert 0.002 < droop[2] < 0.010  # down (+z), millimetres
    assert abs(droop[1]) < 1e-12  # no sideways sag in the arm's vertical plane
    # on a level rover the azimuth joint's axis is vertical: gravity gives it no torque
    assert abs(gravity_torques_nm(arm, stretched, LEVEL)[0]) < 1e-12
    # hanging straight down, the pitch joints carry almost no gravity torque
    hanging = np.array([0.0, np.pi / 2, 0.0, 0.0, 0.0])
    torques_hanging = gravity_torques_nm(arm, hanging, LEVEL)
    assert abs(torques_hanging[1]) < 0.2 * abs(gravity_torques_nm(arm, stretched, LEVEL)[1])


def test_rigid_arm_or_massless_arm_does_not_sag():
    arm = load_arm("MER2")
    q = np.array([0.3, 0.4, 0.9, 0.2, 0.1])
    for still in (arm.replace(link_mass_kg=np.zeros(5)),
                  arm.replace(joint_stiffness_nm_per_rad=np.full(5, np.inf))):
        np.testing.assert_array_equal(sag_deflection_rad(still, q, LEVEL), np.zeros(5))
        np.testing.assert_array_equal(still.forward(q, gravity=LEVEL).position,
                                      still.forward(q).position)


def test_sag_scales_with_compliance_and_batch_matches_single():
    arm = load_arm("MER1")
    q = np.array([[0.1, 0.2, 0.6, 0.3, 0.0], [-0.4, 0.6, 1.2, -0.2, 1.0]])
    soft = arm.replace(joint_stiffness_nm_per_rad=arm.joint_stiffness_nm_per_rad / 2)
    np.testing.assert_allclose(sag_deflection_rad(soft, q, LEVEL),
                               2 * sag_deflection_rad(arm, q, LEVEL), rtol=1e-12)
    np.testing.assert_allclose(sag_deflection_rad(arm, q, LEVEL)[1],
                               sag_deflection_rad(arm, q[1], LEVEL), rtol=1e-12)


@pytest.mark.parametrize("vehicle", ["MER1", "MER2"])
def test_inverse_with_gravity_lands_the_sagged_arm_on_target(vehicle):
    arm = load_arm(vehicle)
    rng = np.random.default_rng(4)
    lo, hi = arm.joint_limits_rad.T
    q_true = rng.uniform(lo, hi, size=(500, 5)) * 0.9
    gravity = np.array([0.05, -0.15, 0.99])
    gravity /= np.linalg.norm(gravity)
    target = arm.forward(q_true, "MB")
    commanded = arm.inverse(target.position, target.approach, "MB", seed=q_true, gravity=gravity)
    sagged = arm.forward(commanded, "MB", gravity=gravity)
    assert np.max(np.linalg.norm(sagged.position - target.position, axis=1)) <= 1e-9
    assert np.max(np.linalg.norm(sagged.approach - target.approach, axis=1)) <= 1e-9
    # the compensation is real: the rigid arm at the commanded angles would miss by mm
    miss = np.linalg.norm(arm.forward(commanded, "MB").position - target.position, axis=1)
    assert np.median(miss) > 1e-3


def test_gravity_must_be_a_unit_vector():
    arm = load_arm("MER1")
    with pytest.raises(InputError, match="unit vector"):
        arm.forward(np.zeros(5), gravity=[0.0, 0.0, 3.71])
    with pytest.raises(InputError, match="3-vector"):
        arm.forward(np.zeros(5), gravity=[0.0, 1.0])


#: Every label in ../shared/data/mer/ (the flight software's APXS frame origin includes its
#: own deflection compensation): vehicle, sol, and the bound on the sagged error. Measured:
#: rigid / sagged error 7.99 / 0.55 mm (sol 4000, where the compliance scale was fitted),
#: 8.45 / 0.62 mm (sol 4084), Spirit's stowed arm 3.54 / 1.68 and 3.47 / 1.64 mm.
EXPECTED = {
    "1F483288473EFFCMUFP1214L0M1.IMG": ("MER1", 4000, 0.001),
    "1F490747543EFFCNY9P1214L0M1.IMG": ("MER1", 4084, 0.001),
    "2n292280938effb100p0703l0m1.img": ("MER2", 1869, 0.002),
    "2n295043924fflb1dnp1979l0m1.img": ("MER2", 1900, 0.002),
}
LABELS = [p.name for p in mer_labels(MER_DATA)] if MER_DATA.is_dir() else []


def test_every_label_is_checked(mer_data_dir):
    assert {p.name for p in mer_labels(mer_data_dir)} == set(EXPECTED)
    assert STIFFNESS_FIT_LABEL in EXPECTED


@pytest.mark.parametrize("product", LABELS)
def test_sagged_apxs_matches_the_flight_estimate_in_real_labels(mer_data_dir, product):
    """IDD encoder angles and gravity against the flight software's APXS frame origin
    (which includes its own sag model), on both rovers.

    Opportunity (sols 4000 and 4084, arm deployed): rigid kinematics miss that estimate by
    8.0 and 8.5 mm, almost entirely along the sag direction (cosine 0.998); with the sag
    model (one compliance scale fitted on sol 4000: sol 4084 is out of sample) they agree
    to 0.55 and 0.62 mm. The tolerance, 1 mm, is that residual (the shape error of a
    joint-compliance model against the flight one, far above the labels' 1e-5 m rounding)
    with margin, and an eighth of the sag it accounts for.

    Spirit (sols 1869 and 1900, navcam labels, the arm stowed: the same joints twice, so
    one pose): the rigid arm misses by 3.5 mm, the modelled sag points the right way
    (cosine 0.998) but is about half of what the flight software applies (this label alone
    would want 1.89x the compliance): 1.7 mm left, bound 2 mm. Out of sample too.
    """
    vehicle, sol, bound_m = EXPECTED[product]
    check = compare_sag(mer_data_dir / product)
    assert (check.state.vehicle, check.state.sol) == (vehicle, sol)
    assert check.state.frame_name == "APXS_FRAME"
    assert 0.003 < check.rigid_error_m < 0.010
    assert check.sagged_error_m < bound_m
    assert check.sagged_error_m < 0.5 * check.rigid_error_m
    # the sag moves the tool towards the flight estimate, not just anywhere
    assert check.cosine > 0.99


def test_the_compliance_scale_was_fitted_on_sol_4000(mer_data_dir):
    """On the label it was fitted to, the one compliance scale is (to 1 %) the best one; on
    the out-of-sample Opportunity label within 5 %; Spirit's stowed arm wants 1.9x."""
    scales = {p: compare_sag(mer_data_dir / p).best_scale for p in EXPECTED}
    assert scales[STIFFNESS_FIT_LABEL] == pytest.approx(1.0, abs=0.01)
    assert scales["1F490747543EFFCNY9P1214L0M1.IMG"] == pytest.approx(1.0, abs=0.05)
    for spirit in ("2n292280938effb100p0703l0m1.img", "2n295043924fflb1dnp1979l0m1.img"):
        assert 1.7 < scales[spirit] < 2.1
