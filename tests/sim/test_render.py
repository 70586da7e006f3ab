"""The hazcam renderer: geometry (ring centre, stereo terrain), reproducibility, 12-bit range,
and the documented effect of every condition preset."""

from __future__ import annotations

import math

import numpy as np
import pytest

from camera_models import load_model
from epec_ground.base.errors import ConfigError, InputError
from epec_ground.config import FiducialConfig
from epec_ground.sim.conditions import MAX_DN, NEGATIVE_PRESETS, PRESETS, Conditions
from epec_ground.sim.render import (
    crop_camera_model,
    face_on_pose,
    render_eye,
    render_pair,
    tilted_pose,
)

FIDUCIAL = FiducialConfig()
CROP = (256, 256)
#: Where the test fiducial sits in the full left image, and its range.
CENTRE_FULL_PX = (512.0, 480.0)
RANGE_M = 0.6


@pytest.fixture(scope="module")
def left_model(mer_data_dir):
    return load_model(mer_data_dir / "1F483288473EFFCMUFP1214L0M1.IMG")


@pytest.fixture(scope="module")
def right_model(left_model):
    """The left model moved 10 cm along its image x axis (the H' direction)."""
    a, h = left_model.a, left_model.h
    h_unit = h - (a @ h) * a
    h_unit /= np.linalg.norm(h_unit)
    return left_model.transformed(np.eye(3), 0.10 * h_unit)


@pytest.fixture(scope="module")
def pose(left_model):
    return face_on_pose(left_model, CENTRE_FULL_PX, RANGE_M)


@pytest.fixture(scope="module")
def crop_model(left_model):
    """A 256 x 256 window of the left camera with the fiducial in its middle."""
    return crop_camera_model(left_model, (CENTRE_FULL_PX[0] - 128, CENTRE_FULL_PX[1] - 128))


def render(model, pose, name="clean", seed=1, **overrides):
    conditions = Conditions.preset(name, **overrides)
    return render_eye(model, pose, FIDUCIAL, conditions, np.random.default_rng(seed),
                      image_shape=CROP)


def circle_px(model, pose, radius_m, count=360):
    """Pixels of a circle of the face plane (tool frame) of ``pose``."""
    az = 2 * np.pi * (np.arange(count) + 0.5) / count
    pts_tool = np.column_stack([radius_m * np.cos(az), radius_m * np.sin(az), np.zeros(count)])
    pixels, _ = model.project(pts_tool @ pose[:3, :3].T + pose[:3, 3])
    return pixels


def sample(image, pixels):
    """Bilinear samples of ``image`` at (N, 2) pixels (x, y)."""
    x, y = pixels[:, 0], pixels[:, 1]
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    return ((1 - fx) * (1 - fy) * image[y0, x0] + fx * (1 - fy) * image[y0, x0 + 1]
            + (1 - fx) * fy * image[y0 + 1, x0] + fx * fy * image[y0 + 1, x0 + 1])


def face_radius_of_pixels(model, pose, box):
    """Radius on the face plane (tool frame) where each pixel ray of ``box`` meets it."""
    yy, xx = np.mgrid[box.y_start:box.y_stop, box.x_start:box.x_stop]
    origins, dirs = model.unproject(np.column_stack([xx.ravel(), yy.ravel()]).astype(float))
    o = (origins - pose[:3, 3]) @ pose[:3, :3]
    d = dirs @ pose[:3, :3]
    t = -o[:, 2] / d[:, 2]
    r = np.hypot(o[:, 0] + t * d[:, 0], o[:, 1] + t * d[:, 1])
    return r.reshape(xx.shape), xx, yy


def ring_centroid(eye, model, level_dn):
    """Centroid of the pixels on the face (radius < 30 mm) brighter than ``level_dn``,
    weighted by how much brighter they are."""
    r, xx, yy = face_radius_of_pixels(model, eye.rover_T_tool, eye.roi)
    weight = np.clip(eye.image_clean[eye.roi.slices] - level_dn, 0, None) * (r < 0.030)
    return np.array([(weight * xx).sum(), (weight * yy).sum()]) / weight.sum()


def mid_ring_levels(eye, model, count=720):
    r_mid = 0.5 * (FIDUCIAL.inner_radius_m + FIDUCIAL.outer_radius_m)
    return sample(eye.image_clean, circle_px(model, eye.rover_T_tool, r_mid, count))


# --- geometry ---------------------------------------------------------------------------


def test_face_on_clean_ring_centroid_matches_true_centre(crop_model, pose):
    eye = render(crop_model, pose)
    assert eye.visible
    np.testing.assert_allclose(eye.ring_center_px, (128.0, 128.0), atol=1e-6)
    face = Conditions.preset("clean").face_dn
    centroid = ring_centroid(eye, crop_model, face)
    assert np.linalg.norm(centroid - eye.ring_center_px) < 0.2


def test_full_size_render_is_12_bit_and_centred(left_model, pose):
    eye = render_eye(left_model, pose, FIDUCIAL, Conditions.preset("nominal"),
                     np.random.default_rng(3))
    assert eye.image_dn.shape == (1024, 1024) and eye.image_dn.dtype == np.uint16
    assert eye.image_clean.shape == (1024, 1024) and eye.image_clean.dtype == np.float64
    assert eye.noise_sigma_dn.shape == (1024, 1024)
    assert int(eye.image_dn.max()) <= MAX_DN
    assert eye.visible
    np.testing.assert_allclose(eye.ring_center_px, CENTRE_FULL_PX, atol=1e-6)
    assert np.linalg.norm(ring_centroid(eye, left_model, 800.0) - eye.ring_center_px) < 0.2
    # the ring is bright on both of its edges, and the face is darker than the ring
    ring = mid_ring_levels(eye, left_model)
    outside = sample(eye.image_clean, circle_px(left_model, pose, 0.5 * (0.020 + 0.040)))
    inside = sample(eye.image_clean, circle_px(left_model, pose, 0.006))
    assert ring.min() > 1900 and outside.max() < 900 and inside.max() < 450


def test_cropped_model_shifts_pixels_exactly(left_model, crop_model, pose):
    pts = np.array([[1.0, 0.1, 0.2], [0.8, -0.3, 0.25], pose[:3, 3]])
    full, _ = left_model.project(pts)
    crop, _ = crop_model.project(pts)
    np.testing.assert_allclose(crop, full - np.array(CENTRE_FULL_PX) + 128, atol=1e-9)


def test_stereo_eyes_see_the_same_terrain(left_model, right_model):
    """Ground points imaged in both eyes carry the same texture value."""
    rng = np.random.default_rng(7)
    left_origin = np.array([400.0, 600.0])
    # ground points seen by the left crop
    pix = left_origin + rng.uniform(20, 236, size=(400, 2))
    origins, dirs = left_model.unproject(pix)
    ground_z = Conditions().ground_z_m
    points = origins + ((ground_z - origins[:, 2]) / dirs[:, 2])[:, None] * dirs
    right_pix, _ = right_model.project(points)
    right_origin = np.floor(right_pix.mean(axis=0)) - 128
    left_crop = crop_camera_model(left_model, left_origin)
    right_crop = crop_camera_model(right_model, right_origin)
    far_pose = face_on_pose(left_model, (100.0, 100.0), 0.5)  # instrument out of the way
    pair = render_pair(left_crop, right_crop, far_pose, FIDUCIAL, Conditions.preset("clean"),
                       np.random.default_rng(0), image_shape=CROP)
    a = sample(pair.left.image_clean, pix - left_origin)
    in_right = np.all((right_pix - right_origin > 1) & (right_pix - right_origin < 254), axis=1)
    assert in_right.sum() > 300
    b = sample(pair.right.image_clean, right_pix[in_right] - right_origin)
    a = a[in_right]
    assert np.corrcoef(a, b)[0, 1] > 0.95
    assert np.median(np.abs(a - b)) < 0.02 * a.mean()


# --- reproducibility and range -----------------------------------------------------------


def test_same_seed_same_image_other_seed_other_noise(crop_model, pose):
    first = render(crop_model, pose, "occlusion", seed=5)
    again = render(crop_model, pose, "occlusion", seed=5)
    other = render(crop_model, pose, "occlusion", seed=6)
    np.testing.assert_array_equal(first.image_dn, again.image_dn)
    assert not np.array_equal(first.image_dn, other.image_dn)


def test_terrain_seed_changes_ground_only(crop_model, pose):
    conditions = Conditions.preset("clean")
    a = render_eye(crop_model, pose, FIDUCIAL, conditions, np.random.default_rng(0),
                   image_shape=CROP, terrain_seed=0)
    b = render_eye(crop_model, pose, FIDUCIAL, conditions, np.random.default_rng(0),
                   image_shape=CROP, terrain_seed=1)
    ring_a, ring_b = mid_ring_levels(a, crop_model), mid_ring_levels(b, crop_model)
    np.testing.assert_allclose(ring_a, ring_b)
    assert np.abs(a.image_clean[:40, :40] - b.image_clean[:40, :40]).mean() > 5


def test_12_bit_range_under_worst_conditions(crop_model, pose):
    eye = render(crop_model, pose, "heavy_noise", exposure_gain=3.0, glare_peak_dn=20000.0)
    assert eye.image_dn.dtype == np.uint16
    assert int(eye.image_dn.max()) == MAX_DN and int(eye.image_dn.min()) >= 0
    assert eye.image_clean.max() <= MAX_DN and eye.image_clean.min() >= 0


def test_pair_shares_the_scene_not_the_noise(left_model, right_model, pose):
    left = crop_camera_model(left_model, (384, 352))
    pix, _ = right_model.project(pose[:3, 3])
    right = crop_camera_model(right_model, np.floor(pix) - 128)
    pair = render_pair(left, right, pose, FIDUCIAL, Conditions.preset("occlusion"),
                       np.random.default_rng(2), image_shape=CROP)
    assert pair.left.scene is pair.right.scene is pair.scene
    assert pair.left.visible and pair.right.visible
    assert abs(pair.left.ring_hidden_fraction - pair.right.ring_hidden_fraction) < 0.03
    noise_left = pair.left.image_dn - pair.left.image_clean
    noise_right = pair.right.image_dn - pair.right.image_clean
    assert abs(np.corrcoef(noise_left.ravel(), noise_right.ravel())[0, 1]) < 0.1


# --- conditions ---------------------------------------------------------------------------


def measured_edge_snr(eye, model):
    """Ring-face step of the clean image over the noise measured on ring and face pixels."""
    ring_px = circle_px(model, eye.rover_T_tool, 0.01625, 720)
    face_px = circle_px(model, eye.rover_T_tool, 0.030, 720)
    step = abs(sample(eye.image_clean, ring_px).mean() - sample(eye.image_clean, face_px).mean())
    noise = eye.image_dn.astype(float) - eye.image_clean
    picked = np.rint(np.concatenate([ring_px, face_px])).astype(int)
    unique = np.unique(picked, axis=0)
    return step / noise[unique[:, 1], unique[:, 0]].std()


@pytest.mark.parametrize(("name", "low", "high"), [("noise", 17, 23), ("heavy_noise", 4.2, 5.8)])
def test_noise_presets_give_the_stated_edge_snr(crop_model, pose, name, low, high):
    eye = render(crop_model, pose, name)
    assert low < Conditions.preset(name).ring_edge_snr() < high
    assert low < measured_edge_snr(eye, crop_model) < high
    noise = (eye.image_dn.astype(float) - eye.image_clean)
    ratio = noise.std() / np.sqrt((eye.noise_sigma_dn**2).mean())
    assert 0.95 < ratio < 1.05


def test_blur_spreads_the_ring_edges(crop_model, pose):
    sharp = render(crop_model, pose).image_clean
    for name in ("blur", "defocus", "motion_blur"):
        blurred = render(crop_model, pose, name).image_clean
        assert np.abs(np.diff(blurred, axis=1)).max() < 0.7 * np.abs(np.diff(sharp, axis=1)).max()
        assert abs(blurred.mean() - sharp.mean()) < 0.01 * sharp.mean()


def test_glare_saturates_part_of_the_ring(crop_model, pose):
    eye = render(crop_model, pose, "glare", read_noise_dn=20.0, shot_noise_scale=1.0)
    ring = mid_ring_levels(eye, crop_model)
    saturated = ring >= MAX_DN - 0.5
    assert 0.02 < saturated.mean() < 0.5
    assert np.median(ring) < 2100  # the rest of the ring keeps its level
    # saturated pixels read exactly 4095 despite the noise, and carry no noise sigma
    full = eye.image_clean >= MAX_DN
    assert full.sum() > 10
    assert np.all(eye.image_dn[full] == MAX_DN) and np.all(eye.noise_sigma_dn[full] == 0)


def test_shadow_darkens_one_side_by_its_factor(crop_model, pose):
    eye = render(crop_model, pose, "shadow")
    ring = mid_ring_levels(eye, crop_model)
    lit, dark = ring > 1500, ring < 800
    assert lit.mean() > 0.2 and dark.mean() > 0.2
    np.testing.assert_allclose(np.median(ring[dark]) / np.median(ring[lit]), 0.30, atol=0.02)


@pytest.mark.parametrize("name", ["occlusion", "occluded_majority"])
def test_occlusion_hides_the_stated_fraction(crop_model, pose, name):
    eye = render(crop_model, pose, name)
    stated = Conditions.preset(name).occlusion_fraction
    assert abs(eye.ring_hidden_fraction - stated) < 0.02
    ring = mid_ring_levels(eye, crop_model)
    hidden_in_image = (ring < 0.5 * (2000 + 1050)).mean()  # below ring level: occluded
    assert abs(hidden_in_image - stated) < 0.04


def test_low_contrast_ring_is_a_few_percent_brighter(crop_model, pose):
    eye = render(crop_model, pose, "low_contrast")
    ring = np.median(mid_ring_levels(eye, crop_model))
    face = np.median(sample(eye.image_clean, circle_px(crop_model, pose, 0.030)))
    assert 1.02 < ring / face < 1.06


def test_exposure_low_and_high(crop_model, pose):
    nominal = render(crop_model, pose, "nominal")
    low = render(crop_model, pose, "exposure_low")
    high = render(crop_model, pose, "exposure_high")
    assert low.image_dn.mean() < 0.1 * nominal.image_dn.mean()
    step = np.median(mid_ring_levels(low, crop_model)) - np.median(
        sample(low.image_clean, circle_px(crop_model, pose, 0.030)))
    assert 20 < step < 80  # a few tens of DN
    assert high.image_dn.mean() > 2.5 * nominal.image_dn.mean()
    assert np.all(mid_ring_levels(high, crop_model) >= MAX_DN - 0.5)


def test_oblique_ring_is_foreshortened_and_still_centred(crop_model, pose):
    eye = render(crop_model, pose, "oblique")
    normal = eye.rover_T_tool[:3, 2]
    to_camera = crop_model.c - pose[:3, 3]
    tilt = math.degrees(math.acos(normal @ to_camera / np.linalg.norm(to_camera)))
    assert abs(tilt - 60.0) < 0.5
    assert eye.visible
    # second moments of the bright ring: axis ratio ~ cos(60 deg)
    r, xx, yy = face_radius_of_pixels(crop_model, eye.rover_T_tool, eye.roi)
    weight = np.clip(eye.image_clean[eye.roi.slices] - 1200, 0, None) * (r < 0.030)
    total = weight.sum()
    mx, my = (weight * xx).sum() / total, (weight * yy).sum() / total
    cov = np.cov(np.stack([xx.ravel() - mx, yy.ravel() - my]), aweights=weight.ravel())
    minor, major = np.sqrt(np.linalg.eigvalsh(cov))
    assert 0.45 < minor / major < 0.55
    assert np.hypot(mx - eye.ring_center_px[0], my - eye.ring_center_px[1]) < 0.5


def test_tilted_pose_keeps_the_origin(pose):
    tilted = tilted_pose(pose, 0.5, "y")
    np.testing.assert_array_equal(tilted[:3, 3], pose[:3, 3])
    assert math.isclose(float(tilted[:3, 2] @ pose[:3, 2]), math.cos(0.5), abs_tol=1e-12)


def test_reversed_polarity_and_no_ring(crop_model, pose):
    reversed_ring = mid_ring_levels(render(crop_model, pose, "reversed_polarity"), crop_model)
    assert np.all(reversed_ring < 0.5 * 800)
    no_ring_eye = render(crop_model, pose, "no_ring")
    no_ring = mid_ring_levels(no_ring_eye, crop_model)
    np.testing.assert_allclose(no_ring, 800.0, atol=1.0)
    assert no_ring_eye.ring_hidden_fraction == 1.0


def test_every_preset_renders_and_negatives_are_listed(crop_model, pose):
    assert {"clean", "noise", "heavy_noise", "blur", "glare", "shadow", "occlusion",
            "low_contrast", "exposure_low", "exposure_high", "oblique"} <= set(PRESETS)
    assert set(NEGATIVE_PRESETS) <= set(PRESETS)
    for name in PRESETS:
        eye = render(crop_model, pose, name)
        assert eye.visible, name
        assert int(eye.image_dn.max()) <= MAX_DN


# --- visibility and bad input ------------------------------------------------------------


def test_ring_facing_away_or_behind_is_not_visible(crop_model, pose):
    away = tilted_pose(pose, math.pi, "x")
    eye = render(crop_model, away)
    assert not eye.visible and eye.ring_hidden_fraction == 1.0
    behind = pose.copy()
    behind[:3, 3] = crop_model.c - (pose[:3, 3] - crop_model.c)
    eye = render(crop_model, behind)
    assert not eye.visible and eye.roi.empty


def test_bad_inputs_raise_clear_errors(crop_model, pose):
    with pytest.raises(InputError, match="rover_T_tool"):
        render(crop_model, np.eye(3))
    with pytest.raises(ConfigError, match="unknown conditions preset 'fog'"):
        Conditions.preset("fog")
    with pytest.raises(ConfigError, match="occlusion_fraction"):
        Conditions(occlusion_fraction=1.5)
    with pytest.raises(InputError, match="rng"):
        render_eye(crop_model, pose, FIDUCIAL, Conditions(), 42, image_shape=CROP)


def test_adaptive_supersampling_matches_the_full_reference(crop_model, pose):
    """Supersampling only the pixels near edges gives the image of supersampling them all."""
    for name in ("occlusion", "shadow", "oblique", "glare"):
        conditions = Conditions.preset(name)
        kwargs = dict(image_shape=CROP)
        adaptive = render_eye(crop_model, pose, FIDUCIAL, conditions,
                              np.random.default_rng(4), **kwargs)
        reference = render_eye(crop_model, pose, FIDUCIAL, conditions,
                               np.random.default_rng(4), adaptive=False, **kwargs)
        assert np.abs(adaptive.image_clean - reference.image_clean).max() < 1.0, name


@pytest.mark.parametrize("kind", ["CAHV", "CAHVOR"])
def test_cahv_and_cahvor_models_render_the_ring_at_its_projection(left_model, pose, kind):
    import camera_models

    vectors = {k: getattr(left_model, k) for k in ("c", "a", "h", "v")}
    if kind == "CAHVOR":
        vectors.update(o=left_model.o, r=left_model.r)
    model = getattr(camera_models, kind)(**vectors)
    centre, _ = model.project(pose[:3, 3])
    crop = crop_camera_model(model, np.floor(centre) - 128)
    eye = render(crop, pose)
    assert eye.visible
    assert np.linalg.norm(ring_centroid(eye, crop, 800.0) - eye.ring_center_px) < 0.2


def test_scene_draws_do_not_move_when_other_conditions_change():
    from epec_ground.sim.conditions import draw_scene

    base = draw_scene(Conditions(), FIDUCIAL, np.random.default_rng(9))
    for name in ("glare", "shadow", "occlusion", "oblique"):
        other = draw_scene(Conditions.preset(name), FIDUCIAL, np.random.default_rng(9))
        assert (other.glare_azimuth_rad, other.shadow_normal_rad, other.shadow_offset_m,
                other.cable_offset_m, other.tilt_axis_rad) == (
                base.glare_azimuth_rad, base.shadow_normal_rad, base.shadow_offset_m,
                base.cable_offset_m, base.tilt_axis_rad), name


def test_glare_lobe_sits_on_the_same_part_of_the_ring_in_both_eyes(left_model, right_model,
                                                                    pose):
    left = crop_camera_model(left_model, (384, 352))
    pix, _ = right_model.project(pose[:3, 3])
    right = crop_camera_model(right_model, np.floor(pix) - 128)
    pair = render_pair(left, right, pose, FIDUCIAL, Conditions.preset("glare"),
                       np.random.default_rng(11), image_shape=CROP)
    sat_left = mid_ring_levels(pair.left, left) >= MAX_DN - 0.5
    sat_right = mid_ring_levels(pair.right, right) >= MAX_DN - 0.5
    assert sat_left.sum() > 10
    assert (sat_left & sat_right).sum() / (sat_left | sat_right).sum() > 0.9


def test_ring_cut_by_the_image_edge_is_not_visible(left_model, pose):
    crop = crop_camera_model(left_model, (CENTRE_FULL_PX[0] - 4, CENTRE_FULL_PX[1] - 128))
    eye = render(crop, pose)
    assert not eye.visible
    assert 0.3 < eye.ring_hidden_fraction < 0.7  # about half of the ring is off the image
    assert eye.roi.x_start == 0
