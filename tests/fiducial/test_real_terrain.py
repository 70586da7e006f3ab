"""No ring found where there is none: predictions on a grid over real Opportunity front
hazcam frames (arm out of view), issue 14. The full grid is in benchmarks/bench_detector.py."""

from __future__ import annotations

import pytest

from epec_ground.downlink.pds3 import read_pds3
from epec_ground.errors import DetectionError
from epec_ground.fiducial import detect_ring
from epec_ground.fiducial.tune import terrain_grid_poses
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
