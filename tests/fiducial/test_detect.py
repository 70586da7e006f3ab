"""detect_ring on rendered hazcam images (paper §3.2): accuracy, polarity, rejection."""

from __future__ import annotations

import numpy as np
import pytest

from epec_ground.fiducial import detect_ring
from epec_ground.sim.conditions import Conditions
from epec_ground.sim.scenes import (
    kinematic_error,
    negative_scene,
    random_true_pose,
    render_scene,
)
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


def _oblique_range_error(preset: str, seed: int):
    """Detection and its range's relative error against the truth on a ring tilted 60
    degrees (the ``preset``'s photometry)."""
    rng = np.random.default_rng(seed)
    true_pose = random_true_pose(HAZCAM_LEFT, rng, 0.0)
    centre, _ = HAZCAM_LEFT.project(true_pose[:3, 3])
    frame, eye, origin = render_scene(HAZCAM_LEFT, true_pose,
                                      Conditions.preset(preset, tilt_rad=np.radians(60)),
                                      CONFIG.fiducial, rng, centre)
    predicted = kinematic_error(eye.rover_T_tool, rng)
    det = detect_ring(frame, HAZCAM_LEFT, predicted, CONFIG)
    placed_range = np.linalg.norm(predicted[:3, 3] - HAZCAM_LEFT.c) / det.scale
    truth_range = np.linalg.norm(eye.rover_T_tool[:3, 3] - HAZCAM_LEFT.c)
    return det, placed_range / truth_range - 1.0, eye.ring_center_px + origin


def test_a_dark_rings_weak_inner_edge_does_not_move_its_range():
    # SPEC §1: the polarity is free. A ring a little darker than its window has a weak
    # inner edge, and on the compressed sides of an oblique ring the outer circle's
    # opposite step pulls its vertices; with the width free that went into the range
    # (edges.WEAK_CIRCLE_RATIO): 5 of these 8 rings were rejected, range 4-7 % off
    for seed in range(400, 408):
        bright, bright_error, _ = _oblique_range_error("nominal", seed)
        dark, dark_error, truth = _oblique_range_error("dark_ring", seed)
        assert bright.found and dark.found, (seed, dark.reasons)
        assert tuple(dark.polarity) == (-1.0, 1.0)        # darker than both neighbours
        assert abs(dark_error - bright_error) < 0.005, seed
        assert np.linalg.norm(dark.center_px - truth) < 0.03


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
