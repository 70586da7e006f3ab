"""Ring template (paper eq. 1-2) and the errors of detect_ring that need no image."""

from __future__ import annotations

import numpy as np
import pytest

from epec_ground.base.errors import DetectionError
from epec_ground.fiducial import detect_ring, ring_template
from tests.fiducial.helpers import CONFIG, HAZCAM_LEFT, facing_pose


def test_template_centre_is_the_projected_ring_centre_not_the_ellipse_centre():
    rng = np.random.default_rng(3)
    pose = facing_pose(HAZCAM_LEFT, (250.0, 300.0), 0.5, np.radians(60), rng)
    tpl = ring_template(HAZCAM_LEFT, pose, CONFIG.fiducial, 64)
    centre, _ = HAZCAM_LEFT.project(pose[:3, 3])
    np.testing.assert_allclose(tpl.center_px, centre, atol=1e-9)
    assert tpl.edge_px.shape == (2, 64, 2) and tpl.inward.shape == (2, 64, 2)
    # an oblique, distorted view: the centre of the outer ellipse is not the ring centre
    ellipse_centre = tpl.edge_px[1].mean(axis=0)
    assert np.linalg.norm(ellipse_centre - tpl.center_px) > 0.05


def test_template_edges_lie_on_the_projected_circles_with_unit_edge_normals():
    rng = np.random.default_rng(4)
    pose = facing_pose(HAZCAM_LEFT, (600.0, 450.0), 0.8, np.radians(40), rng)
    tpl = ring_template(HAZCAM_LEFT, pose, CONFIG.fiducial, 48)
    theta = tpl.theta_rad
    outer_m = pose[:3, 3] + CONFIG.fiducial.outer_radius_m * (
        np.cos(theta)[:, None] * pose[:3, 0] + np.sin(theta)[:, None] * pose[:3, 1])
    np.testing.assert_allclose(tpl.edge_px[1], HAZCAM_LEFT.project(outer_m)[0], atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(tpl.inward, axis=-1), 1.0, atol=1e-12)
    # normals are perpendicular to the edge (neighbouring samples) and point inwards
    tangent = np.roll(tpl.edge_px, -1, axis=1) - np.roll(tpl.edge_px, 1, axis=1)
    cosine = (tangent * tpl.inward).sum(-1) / np.linalg.norm(tangent, axis=-1)
    assert np.abs(cosine).max() < 0.02
    assert np.all(((tpl.center_px - tpl.edge_px) * tpl.inward).sum(-1) > 0)
    assert 0.6 < tpl.aspect_ratio < 0.85        # cos(40 deg) = 0.77, plus perspective


def test_out_of_image_behind_camera_and_facing_away_raise_detection_error():
    rng = np.random.default_rng(5)
    image = np.zeros((1024, 1024), dtype=np.uint16)
    pose = facing_pose(HAZCAM_LEFT, (512.0, 500.0), 0.7, 0.0, rng)
    small = np.zeros((200, 200), dtype=np.uint16)
    with pytest.raises(DetectionError, match="outside the 200x200 image"):
        detect_ring(small, HAZCAM_LEFT, pose, CONFIG)
    behind = pose.copy()
    behind[:3, 3] = HAZCAM_LEFT.c - 0.5 * np.asarray(HAZCAM_LEFT.a)
    with pytest.raises(DetectionError, match="behind the camera"):
        detect_ring(image, HAZCAM_LEFT, behind, CONFIG)
    away = pose.copy()
    away[:3, :3] = pose[:3, :3] @ np.diag([1.0, -1.0, -1.0])
    with pytest.raises(DetectionError, match="faces away"):
        detect_ring(image, HAZCAM_LEFT, away, CONFIG)
    with pytest.raises(DetectionError, match="4x4"):
        detect_ring(image, HAZCAM_LEFT, np.eye(3), CONFIG)
