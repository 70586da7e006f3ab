"""Uneven illumination across the ring (issue 14): a hard-edged shadow over part of it
neither rejects the ring nor pulls its centre, and its sigma stays honest. The illumination
is modelled as a gain per angular sector, in the edge fit (``edges._point_weights``) and in
the rejection metrics (``metrics.normalized_score``, ``metrics.ring_contrast``)."""

from __future__ import annotations

import numpy as np
import pytest

from camera_models import crop_camera_model
from epec_ground.fiducial import detect_ring
from epec_ground.fiducial.metrics import normalized_score, ring_contrast
from epec_ground.fiducial.template import ring_template
from epec_ground.sim.conditions import Conditions
from epec_ground.sim.scenes import random_true_pose, render_scene
from tests.fiducial.helpers import CONFIG, HAZCAM_LEFT, rendered_scene


def test_a_hard_shadow_neither_rejects_the_ring_nor_pulls_its_centre():
    # before the sector gains: 3 of these 8 rejected (contrast 0.22 against 0.29, the
    # shadow's step taken for the spread), 0.070 px RMS, z-scores 2.2
    errors, z = [], []
    for seed in range(40, 48):
        frame, truth, predicted, _ = rendered_scene("hard_shadow", seed)
        det = detect_ring(frame, HAZCAM_LEFT, predicted, CONFIG)
        assert det.found, (seed, det.reasons)
        errors.append(det.center_px - truth)
        z.extend((det.center_px - truth) / det.sigma_px)
    rms = float(np.sqrt(np.mean(np.sum(np.square(errors), axis=1))))
    assert rms < 0.03, rms                       # measured 0.015
    assert 0.6 < float(np.sqrt(np.mean(np.square(z)))) < 1.8


def test_a_hard_shadow_line_does_not_lead_the_coarse_search_astray():
    # the shadow line, bright against the shadow, makes coherent steps wherever it runs
    # along part of a circle; judged with one gain for the ring, the coarse search's
    # candidates there outscored the ring and these four were lost 8-35 px off (5 of
    # seeds 0-119); with a gain per sector (``search._full_search``) none of the 120
    for seed in (5, 9, 12, 15):
        frame, truth, predicted, _ = rendered_scene("hard_shadow", seed)
        det = detect_ring(frame, HAZCAM_LEFT, predicted, CONFIG)
        assert det.found, (seed, det.reasons)
        assert np.linalg.norm(det.center_px - truth) < 0.1, seed


@pytest.mark.parametrize("seed", [40, 41, 45])
def test_the_metrics_of_a_ring_half_in_shadow_are_those_of_the_lit_ring(seed):
    """The same scene rendered without noise, lit and under a hard shadow (factor 0.12),
    measured at the true template: the contrast hardly changes and the score stays well
    above its threshold (with one gain for the whole ring: contrast 0.22 against 1.7,
    score 0.45 of the lit ring's, near the threshold)."""
    values = {}
    for name in ("clean", "hard_shadow"):
        rng = np.random.default_rng(seed)
        true_pose = random_true_pose(HAZCAM_LEFT, rng, np.radians(60))
        centre, _ = HAZCAM_LEFT.project(true_pose[:3, 3])
        conditions = Conditions.preset(name, read_noise_dn=0.0, shot_noise_scale=0.0)
        _, eye, origin = render_scene(HAZCAM_LEFT, true_pose, conditions, CONFIG.fiducial,
                                      rng, centre)
        template = ring_template(crop_camera_model(HAZCAM_LEFT, origin), eye.rover_T_tool,
                                 CONFIG.fiducial, CONFIG.detector.points_per_circle)
        image = eye.image_dn.astype(float)
        values[name] = (normalized_score(image, template, CONFIG.detector.edge_offset_px, 1.5),
                        ring_contrast(image, template, CONFIG.fiducial).contrast)
    (lit_score, lit_contrast), (dark_score, dark_contrast) = values["clean"], \
        values["hard_shadow"]
    assert dark_contrast > 0.85 * lit_contrast > 1.0
    assert dark_score > 0.65 * lit_score          # measured 0.69-0.88; before 0.42-0.50
    assert dark_score > 1.2 * CONFIG.detector.min_score


@pytest.mark.parametrize("preset", ["blur", "shadow", "occlusion", "exposure_high"])
def test_sigma_stays_honest_where_the_image_is_not_the_template(preset):
    # 12 draws each: a loose band (benchmarks/bench_detector.py has 30 per preset);
    # before: blur 2.5 (eq. 3 on a blurred ring), exposure_high 1.6 (on a clipped one)
    z = []
    for seed in range(300, 306):
        frame, truth, predicted, _ = rendered_scene(preset, seed)
        det = detect_ring(frame, HAZCAM_LEFT, predicted, CONFIG)
        assert det.found, det.reasons
        z.extend((det.center_px - truth) / det.sigma_px)
    rms = float(np.sqrt(np.mean(np.square(z))))
    # blur 0.53 -> 0.45 with the added-light term (issue 29 item 6): a motion blur's
    # direction-dependent contrast reads partly as light round the ring
    assert 0.4 < rms < 1.6, rms
