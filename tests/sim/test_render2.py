"""The second renderer (``sim.render2``, issue 29 item 6): its optics, its wavelet codec, and
a ring the detector finds where the renderer says it is."""

from __future__ import annotations

import numpy as np
import pytest

from camera_models import load_model
from epec_ground.base.errors import InputError
from epec_ground.config import EpecConfig
from epec_ground.fiducial import detect_ring
from epec_ground.sim import render2
from epec_ground.sim.render import face_on_pose
from tests.conftest import MER_DATA

CAMERA = load_model(MER_DATA / "1F483288473EFFCMUFP1214L0M1.IMG")


def _centroid(kernel, s):
    half = kernel.shape[0] // 2
    u = (np.arange(kernel.shape[0]) - half) / s
    return np.array([np.sum(kernel.sum(axis=0) * u), np.sum(kernel.sum(axis=1) * u)])


def test_psf_is_normalized_and_airy_has_its_dark_ring():
    optics = render2.Optics(aberration_sigma_px=0.0, coma_px=0.0, astigmatism=0.0,
                            airy_zero_px=1.0)           # on the 1/4 px sample grid
    kernel = render2._psf_kernel(optics)
    assert kernel.sum() == pytest.approx(1.0)
    s, half = optics.supersamples, kernel.shape[0] // 2
    profile = kernel[half, half:]
    r = np.arange(profile.size) / s
    dark = profile[np.argmin(np.abs(r - optics.airy_zero_px))]
    assert dark < 1e-3 * profile[0]
    np.testing.assert_allclose(_centroid(kernel, s), 0.0, atol=1e-12)


def test_the_field_skews_the_psf_off_its_centre():
    optics = render2.Optics()
    centred = _centroid(render2._psf_kernel(optics, (0.0, 0.0)), optics.supersamples)
    corner = _centroid(render2._psf_kernel(optics, (0.7, -0.7)), optics.supersamples)
    np.testing.assert_allclose(centred, 0.0, atol=1e-9)
    assert corner[0] > 0.05 and corner[1] < -0.05       # the tail points away from the centre


def test_unknown_optics_are_refused():
    with pytest.raises(InputError, match="psf"):
        render2.Optics(psf="bessel")
    with pytest.raises(InputError, match="unknown render2 preset"):
        render2.Optics.preset("fog")


def test_wavelet_codec_reaches_its_rate_and_loses_less_at_more_bits():
    rng = np.random.default_rng(4)
    image = np.clip(800 + 400 * (np.add.outer(np.arange(96), np.arange(96)) % 40 > 20) +
                    rng.normal(0, 8, (96, 96)), 0, 4095).astype(np.uint16)
    errors = []
    for rate in (1.0, 2.0, 4.0):
        decoded, reached = render2.compress_wavelet(image, rate)
        assert decoded.shape == image.shape and decoded.dtype == np.uint16
        assert 0.8 * rate <= reached <= rate
        errors.append(np.sqrt(np.mean((decoded.astype(float) - image) ** 2)))
    assert errors[0] > errors[1] > errors[2] > 0


def test_detector_finds_the_rendered_ring_at_the_true_centre():
    rng = np.random.default_rng(7)
    pixel = np.array([430.3, 610.7])
    pose = face_on_pose(CAMERA, pixel, 0.7, roll_rad=0.4)
    config = EpecConfig()
    frame, crop, origin = render2.render_frame(CAMERA, pose, config.fiducial,
                                               render2.Optics.preset("nominal"), rng, pixel,
                                               size_px=128)
    assert crop.image_dn.max() > 1500 and crop.image_dn.min() < 600
    det = detect_ring(frame, CAMERA, pose, config)
    assert det.found, det.reasons
    assert np.linalg.norm(det.center_px - (crop.ring_center_px + origin)) < 0.05
