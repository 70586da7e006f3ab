"""Perturbations of paper Table II: statistics, exact intrinsic changes, vectorized projection."""

from __future__ import annotations

import numpy as np
import pytest

from epec_ground.base.errors import InputError
from epec_ground.sim.perturb import (
    TABLE_II,
    cahv_intrinsics,
    draw_arm_errors,
    draw_camera_errors,
    error_set,
    hazcam_pair,
    image_x_axis,
    perturb_arm,
    perturb_intrinsics,
    perturb_stereo,
    set_generator,
)


@pytest.fixture(scope="module")
def pair():
    return hazcam_pair()


def test_table_ii_has_nine_sets_with_the_paper_sigmas():
    assert list(TABLE_II) == ["arm1", "arm2", "arm3", "camera1", "camera2", "camera3",
                              "combined1", "combined2", "combined3"]
    arm3, camera2, combined1 = TABLE_II["arm3"], TABLE_II["camera2"], TABLE_II["combined1"]
    assert arm3.link_length_sigma_m == pytest.approx(2.5e-3)
    assert arm3.joint_angle_sigma_rad == pytest.approx(np.radians(1.0))
    assert not arm3.has_camera_errors and arm3.has_arm_errors
    assert camera2.camera_rotation_sigma_rad == pytest.approx(np.radians(0.15))
    assert (camera2.focal_length_sigma_px, camera2.pixel_center_sigma_px) == (2.5, 12.5)
    assert camera2.camera_position_sigma_m == pytest.approx(1e-3)
    assert not camera2.has_arm_errors
    assert combined1.has_arm_errors and combined1.has_camera_errors
    assert error_set("Combined 1") is combined1
    with pytest.raises(InputError, match="unknown error set"):
        error_set("arm4")


@pytest.mark.parametrize("name", ["arm2", "combined3"])
def test_drawn_arm_errors_match_table_ii_sigmas(name):
    es = TABLE_II[name]
    errors = draw_arm_errors(es, np.random.default_rng(1), members=4000)
    lengths = np.concatenate([errors.delta_a_m.ravel(), errors.delta_d_m.ravel()])
    # 40000 samples: the sample sigma is within 2 % of the table's
    assert np.std(lengths) == pytest.approx(es.link_length_sigma_m, rel=0.02)
    assert abs(np.mean(lengths)) < 0.05 * es.link_length_sigma_m
    assert np.std(errors.delta_theta_offset_rad) == pytest.approx(es.joint_angle_sigma_rad,
                                                                 rel=0.03)


@pytest.mark.parametrize("name", ["camera1", "combined3"])
def test_drawn_camera_errors_match_table_ii_sigmas(name):
    es = TABLE_II[name]
    errors = draw_camera_errors(es, np.random.default_rng(2), members=6000)
    assert np.std(errors.position_m) == pytest.approx(es.camera_position_sigma_m, rel=0.03)
    assert np.std(errors.rotation_vector_rad) == pytest.approx(es.camera_rotation_sigma_rad,
                                                               rel=0.03)
    focal = np.concatenate([errors.d_hs_px, errors.d_vs_px])
    centre = np.concatenate([errors.d_hc_px, errors.d_vc_px])
    assert np.std(focal) == pytest.approx(es.focal_length_sigma_px, rel=0.03)
    assert np.std(centre) == pytest.approx(es.pixel_center_sigma_px, rel=0.03)


def test_arm_only_sets_draw_no_camera_error_and_vice_versa():
    rng = np.random.default_rng(3)
    cam = draw_camera_errors(TABLE_II["arm1"], rng, members=10)
    assert not np.any(cam.position_m) and not np.any(cam.d_hc_px)
    arm = draw_arm_errors(TABLE_II["camera3"], rng, members=10)
    assert not np.any(arm.delta_a_m) and not np.any(arm.delta_theta_offset_rad)


def test_set_generators_are_seeded_and_independent_of_order():
    a = draw_arm_errors(TABLE_II["arm1"], set_generator(5, "arm1"), 3).delta_a_m
    b = draw_arm_errors(TABLE_II["arm1"], set_generator(5, "arm1"), 3).delta_a_m
    c = draw_arm_errors(TABLE_II["arm1"], set_generator(6, "arm1"), 3).delta_a_m
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_hazcam_pair_right_eye_is_ten_cm_along_the_image_x_axis(pair):
    left, right = pair.left, pair.right
    offset = np.asarray(right.c) - np.asarray(left.c)
    np.testing.assert_allclose(offset, 0.10 * image_x_axis(left), atol=1e-12)
    assert offset[1] > 0.099  # the image x axis points to the rover's right (+y)
    np.testing.assert_allclose(right.a, left.a)
    assert left.kind == "CAHVORE"


def test_intrinsic_perturbation_changes_hs_hc_vs_vc_by_the_drawn_amounts(pair):
    model = pair.right
    hs, hc, vs, vc = cahv_intrinsics(model)
    changed = perturb_intrinsics(model, 1.5, -7.0, -2.0, 12.0)
    hs2, hc2, vs2, vc2 = cahv_intrinsics(changed)
    assert (hs2 - hs, hc2 - hc, vs2 - vs, vc2 - vc) == pytest.approx((1.5, -7.0, -2.0, 12.0),
                                                                     abs=1e-9)
    # the image axes keep their directions
    np.testing.assert_allclose(image_x_axis(changed), image_x_axis(model), atol=1e-12)
    assert changed.focal_lengths_px() == pytest.approx((hs2, vs2))
    assert changed.image_center_px() == pytest.approx((hc2, vc2))


def test_vectorized_perturbed_projection_equals_the_perturbed_model_objects(pair):
    errors = draw_camera_errors(TABLE_II["camera3"], np.random.default_rng(4), members=6)
    points = np.random.default_rng(5).normal([1.0, 0.0, 0.15], 0.12, (6, 9, 3))
    vectorized = errors.project(pair.right, points)
    for i in range(6):
        model = errors.member(i).apply(pair.right)
        np.testing.assert_allclose(vectorized[i], model.project(points[i])[0], atol=1e-5)


def test_camera_rotation_turns_about_the_camera_centre(pair):
    errors = draw_camera_errors(TABLE_II["camera3"], np.random.default_rng(6))
    moved = errors.apply(pair.left)
    np.testing.assert_allclose(np.asarray(moved.c) - np.asarray(pair.left.c), errors.position_m,
                               atol=1e-12)
    np.testing.assert_allclose(moved.a, errors.rotation @ np.asarray(pair.left.a), atol=1e-12)
    assert np.linalg.norm(errors.rotation_vector_rad) > 0


def test_perturb_stereo_keeps_the_other_eye_nominal(pair):
    true_pair, errors = perturb_stereo(pair.left, pair.right, TABLE_II["camera2"],
                                       np.random.default_rng(7))
    assert true_pair.left == pair.left
    assert true_pair.right != pair.right
    true_left, _ = perturb_stereo(pair.left, pair.right, TABLE_II["camera2"],
                                  np.random.default_rng(7), eye="LEFT")
    assert true_left.right == pair.right


def test_perturb_arm_adds_the_drawn_dh_errors():
    from epec_ground.arm import load_arm

    arm = load_arm("MER1")
    true_arm, errors = perturb_arm(arm, TABLE_II["arm3"], np.random.default_rng(8))
    np.testing.assert_allclose(true_arm.a_m - arm.a_m, errors.delta_a_m, atol=1e-15)
    np.testing.assert_allclose(true_arm.d_m - arm.d_m, errors.delta_d_m, atol=1e-15)
    np.testing.assert_allclose(true_arm.theta_offset_rad, errors.delta_theta_offset_rad)
    q = np.array([0.1, 0.3, 0.9, -0.5, 1.3])
    moved = np.linalg.norm(true_arm.forward(q).position - arm.forward(q).position)
    assert 1e-4 < moved < 0.1


def test_without_zeroes_the_named_kinds_only():
    from epec_ground.sim.perturb import without

    es = without(TABLE_II["combined2"], ["pixel_center", "joint_angle"])
    assert es.pixel_center_sigma_px == 0 and es.joint_angle_sigma_rad == 0
    assert es.focal_length_sigma_px == 2.5 and es.link_length_sigma_m == pytest.approx(1e-3)
    assert without(es, []) is es
    with pytest.raises(InputError, match="unknown error kind"):
        without(es, ["lens"])
    errors = draw_camera_errors(es, np.random.default_rng(0), members=50)
    assert not np.any(errors.d_hc_px) and not np.any(errors.d_vc_px)
    assert np.all(errors.d_hs_px != 0)


def test_intrinsic_perturbation_is_exact_for_any_drawn_amounts(pair):
    from hypothesis import given, settings
    from hypothesis import strategies as st

    amounts = st.floats(-30.0, 30.0, allow_nan=False)

    @settings(max_examples=40, deadline=None)
    @given(amounts, amounts, amounts, amounts)
    def check(d_hs, d_hc, d_vs, d_vc):
        before = np.array(cahv_intrinsics(pair.left))
        after = np.array(cahv_intrinsics(perturb_intrinsics(pair.left, d_hs, d_hc, d_vs, d_vc)))
        np.testing.assert_allclose(after - before, [d_hs, d_hc, d_vs, d_vc], atol=1e-8)

    check()
