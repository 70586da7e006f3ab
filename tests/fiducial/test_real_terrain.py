"""No ring found where there is none: predictions on a grid over real Opportunity front
hazcam frames (arm out of view), issue 14. The full grid is in benchmarks/bench_detector.py."""

from __future__ import annotations

import pytest

from epec_ground.base.errors import DetectionError
from epec_ground.downlink.pds3 import read_pds3
from epec_ground.fiducial import detect_ring
from epec_ground.sim.scenes import terrain_grid_poses
from tests.conftest import MER_DATA
from tests.fiducial.helpers import CONFIG


@pytest.mark.parametrize("name", ["1F483288473EFFCMUFP1214L0M1.IMG",
                                  "1F490747543EFFCNY9P1214L0M1.IMG"])
def test_no_ring_is_accepted_on_real_terrain(name):
    product = read_pds3(MER_DATA / name)
    poses = terrain_grid_poses(product.camera_model, product.image_dn.shape, 170.0, seed=5)
    assert len(poses) >= 100
    scores = []
    for pose in poses:
        try:
            det = detect_ring(product.image_dn, product.camera_model, pose, CONFIG)
        except DetectionError:
            continue
        assert not det.found, (det.center_px, det.score, det.contrast)
        assert det.reasons
        scores.append(det.score)
    assert len(scores) > 0.9 * len(poses)          # searched, not refused
    assert max(scores) > 0.2                       # the terrain did score something


def test_no_ring_is_accepted_among_rendered_ring_sized_pebbles():
    import numpy as np

    from epec_ground.sim.conditions import Conditions
    from epec_ground.sim.scenes import negative_scene, render_scene
    from tests.fiducial.helpers import HAZCAM_LEFT

    rng = np.random.default_rng(4)
    scores = []
    for _ in range(8):
        true_pose, predicted, _ = negative_scene(HAZCAM_LEFT, "out_of_view", rng)
        centre, _ = HAZCAM_LEFT.project(predicted[:3, 3])
        frame, _, _ = render_scene(HAZCAM_LEFT, true_pose, Conditions.preset("clutter"),
                                   CONFIG.fiducial, rng, centre)
        det = detect_ring(frame, HAZCAM_LEFT, predicted, CONFIG)
        assert not det.found, (det.score, det.contrast)
        scores.append(det.score)
    assert max(scores) > 0.2                       # the pebbles did score something
