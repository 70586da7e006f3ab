"""The prediction exists when nothing can be searched (issue 14 "Also", SPEC §4): a ring
facing away or outside the image still has its predicted pixels, and the report's crop is
taken there with a line saying why nothing was searched."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from epec_ground.base.errors import DetectionError
from epec_ground.checks import Check
from epec_ground.fiducial import detect_ring, predicted_center_px
from epec_ground.report.overlays import _not_searched, pair_overlay
from epec_ground.sim.render import face_on_pose, tilted_pose
from tests.fiducial.helpers import CONFIG, HAZCAM_LEFT


def test_a_ring_facing_away_has_a_prediction_but_is_not_searched():
    pose = tilted_pose(face_on_pose(HAZCAM_LEFT, (400.0, 600.0), 0.7), np.pi, "x")
    centre = predicted_center_px(HAZCAM_LEFT, pose)
    np.testing.assert_allclose(centre, (400.0, 600.0), atol=1e-6)
    with pytest.raises(DetectionError, match="faces away"):
        detect_ring(np.zeros((1024, 1024), np.uint16), HAZCAM_LEFT, pose, CONFIG)
    behind = pose.copy()
    behind[:3, 3] = HAZCAM_LEFT.c - (pose[:3, 3] - HAZCAM_LEFT.c)
    assert predicted_center_px(HAZCAM_LEFT, behind) is None


def test_report_crop_is_at_the_clipped_prediction_with_the_reason():
    image = np.zeros((400, 400), np.uint16)
    image[:40, 360:] = 4000                       # only the top-right corner is bright
    reason = "the contact ring is predicted at pixel (450.0, -20.0), outside the image"
    m = SimpleNamespace(
        detection_left=None, detection_right=None, left_px=None, right_px=None,
        predicted_left_px=np.array([450.0, -20.0]), predicted_right_px=None,
        left_product_id="L", right_product_id="R",
        checks=(Check("detected_left", False, None, None, reason),
                Check("detected_right", False, None, None, "no prediction")))
    assert _not_searched(m, "left") == reason
    picture = pair_overlay(image, image, m)
    half = picture.shape[1] // 2
    left, right = picture[60:, :half - 8], picture[60:, half + 8:]
    assert left.max() == 255                      # the bright corner is in the left crop
    assert right[right.shape[0] // 4: 3 * right.shape[0] // 4].max() < 255
    # the reason is written under the title (red text in the bar)
    bar = picture[28:48, :half]
    assert np.any((bar[..., 2] > 180) & (bar[..., 0] < 120))
