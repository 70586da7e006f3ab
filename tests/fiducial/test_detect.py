"""detect_ring on rendered hazcam images (paper §3.2): accuracy, polarity, rejection."""

from __future__ import annotations

import numpy as np
import pytest

from epec_ground.fiducial import detect_ring
from epec_ground.sim.scenes import negative_scene, render_scene
from tests.fiducial.helpers import CONFIG, HAZCAM_LEFT, rendered_scene


@pytest.fixture(scope="module")
def noisy_scenes():
    return [rendered_scene("noise", seed) for seed in range(4)]


def test_centre_within_a_few_hundredths_of_a_pixel_despite_a_centimetre_of_arm_error(
        noisy_scenes):
    errors, offsets = [], []
    for frame, truth, predicted, _ in noisy_scenes:
        det = detect_ring(frame, HAZCAM_LEFT, predicted, CONFIG)
        assert det.found, det.reasons
        errors.append(np.linalg.norm(det.center_px - truth))
        offsets.append(np.linalg.norm(truth - det.predicted_center_px))
        np.testing.assert_allclose(det.offset_px, det.center_px - det.predicted_center_px)
        assert det.predicted_edges_px.shape == det.detected_edges_px.shape == (2, 96, 2)
    assert max(offsets) > 2.0                  # the search had real work to do
    assert max(errors) < 0.15
    assert np.sqrt(np.mean(np.square(errors))) < 0.08


def test_inverted_image_gives_the_same_centre(noisy_scenes):
    frame, truth, predicted, _ = noisy_scenes[0]
    det = detect_ring(frame, HAZCAM_LEFT, predicted, CONFIG)
    inverted = detect_ring(4095 - frame, HAZCAM_LEFT, predicted, CONFIG)
    np.testing.assert_allclose(inverted.center_px, det.center_px, atol=1e-6)
    assert inverted.score == pytest.approx(det.score, rel=1e-6)
    assert inverted.contrast == pytest.approx(det.contrast, rel=1e-6)
    # the rendered ring is brighter than the face and the window: brighter outside its
    # inner edge (the ring round the window), darker outside its outer edge (the face)
    np.testing.assert_array_equal(det.polarity, [1.0, -1.0])
    np.testing.assert_array_equal(inverted.polarity, -det.polarity)


@pytest.mark.parametrize("preset", ["reversed_polarity", "oblique", "shadow"])
def test_hard_conditions_still_locate_the_ring(preset):
    frame, truth, predicted, _ = rendered_scene(preset, 11, tilt_max_rad=0.0)
    det = detect_ring(frame, HAZCAM_LEFT, predicted, CONFIG)
    assert det.found, det.reasons
    assert np.linalg.norm(det.center_px - truth) < 0.25


@pytest.mark.parametrize("kind", ["no_ring", "out_of_view", "far_from_prediction"])
def test_images_without_the_ring_in_the_window_are_rejected(kind):
    rng = np.random.default_rng(21)
    true_pose, predicted, conditions = negative_scene(HAZCAM_LEFT, kind, rng)
    crop_centre, _ = HAZCAM_LEFT.project(predicted[:3, 3])
    frame, _, _ = render_scene(HAZCAM_LEFT, true_pose, conditions, CONFIG.fiducial, rng,
                               crop_centre)
    det = detect_ring(frame, HAZCAM_LEFT, predicted, CONFIG)
    assert not det.found
    assert det.reasons and all(isinstance(r, str) for r in det.reasons)


def test_range_search_recovers_a_range_error_along_the_line_of_sight():
    frame, truth, predicted, true_pose = rendered_scene("noise", 5, tilt_max_rad=0.3)
    ray = predicted[:3, 3] - HAZCAM_LEFT.c
    farther = predicted.copy()
    farther[:3, 3] += 0.03 * ray
    expected = np.linalg.norm(farther[:3, 3] - HAZCAM_LEFT.c) / np.linalg.norm(
        true_pose[:3, 3] - HAZCAM_LEFT.c)
    config = CONFIG.model_copy(update={"detector": CONFIG.detector.model_copy(
        update={"scale_search_fraction": 0.06})})
    det = detect_ring(frame, HAZCAM_LEFT, farther, config)
    assert det.found, det.reasons
    assert det.scale == pytest.approx(expected, abs=0.006)
    assert np.linalg.norm(det.center_px - truth) < 0.1


def test_a_partly_hidden_tilted_ring_does_not_trade_its_shape_for_its_centre():
    # 30 % of a ~60 deg tilted ring behind the arm, a cable across it: the hidden sector's
    # misfit went into the fit's free stretch and moved the centre 0.44 and 0.17 px
    # (edges.STRETCH_PRIOR, and eq. 3 on the template's own shape)
    errors = []
    for seed in (101, 153):
        frame, truth, predicted, _ = rendered_scene("occlusion", seed)
        det = detect_ring(frame, HAZCAM_LEFT, predicted, CONFIG)
        assert det.found, det.reasons
        errors.append(np.linalg.norm(det.center_px - truth))
    assert np.sqrt(np.mean(np.square(errors))) < 0.25
