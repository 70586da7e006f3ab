"""The per-detection 1-sigma (issue 16 item 1): finite, honest against the truth, and from
the image itself (curvature of the score peak and local noise)."""

from __future__ import annotations

import numpy as np
import pytest

from epec_ground.fiducial import detect_ring
from tests.fiducial.helpers import CONFIG, HAZCAM_LEFT, rendered_scene


@pytest.mark.parametrize("preset", ["clean", "noise", "heavy_noise"])
def test_sigma_is_finite_and_its_z_scores_are_near_one(preset):
    z = []
    for seed in range(6):
        frame, truth, predicted, _ = rendered_scene(preset, 300 + seed)
        det = detect_ring(frame, HAZCAM_LEFT, predicted, CONFIG)
        assert det.found, det.reasons
        assert det.sigma_px.shape == (2,) and det.cov_px2.shape == (2, 2)
        assert np.all(np.isfinite(det.cov_px2)) and np.all(det.sigma_px > 0)
        np.testing.assert_allclose(det.cov_px2, det.cov_px2.T)
        np.testing.assert_allclose(det.sigma_px, np.sqrt(np.diag(det.cov_px2)))
        z.extend((det.center_px - truth) / det.sigma_px)
    rms = float(np.sqrt(np.mean(np.square(z))))
    assert 0.4 < rms < 2.0, rms                 # 12 draws: loose; benchmarks/bench_detector.py has
                                                # the per-preset figures on hundreds


def test_sigma_grows_with_the_image_noise_not_with_the_renderer():
    frame, _, predicted, _ = rendered_scene("clean", 7)
    clean = detect_ring(frame, HAZCAM_LEFT, predicted, CONFIG)
    rng = np.random.default_rng(3)
    noisy = np.clip(frame + rng.normal(0.0, 200.0, frame.shape), 0, 4095)
    loud = detect_ring(noisy, HAZCAM_LEFT, predicted, CONFIG)
    assert loud.noise_dn > 100 * max(clean.noise_dn, 1.0)
    assert np.all(loud.sigma_px > 2 * clean.sigma_px)
    assert np.all(clean.sigma_px >= 0.003)      # the floor: a clean render is not exact
