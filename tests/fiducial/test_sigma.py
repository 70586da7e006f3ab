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


# --- the model floor and the compression term (issue 29 item 6) ---------------------------

from epec_ground.downlink.product import Compression  # noqa: E402
from epec_ground.fiducial.detect import compression_sigma_px, model_covariance_px2  # noqa: E402


def _with_detector(**changes):
    return CONFIG.model_copy(update={"detector": CONFIG.detector.model_copy(update=changes)})


@pytest.fixture(scope="module")
def scene():
    frame, truth, predicted, _ = rendered_scene("noise", 11)
    return frame, truth, predicted


def test_model_floor_is_added_in_quadrature_and_leaves_the_centre(scene):
    frame, _, predicted = scene
    floor = CONFIG.detector.model_floor_px
    assert floor > 0                                # the shipped default states a floor
    bare = detect_ring(frame, HAZCAM_LEFT, predicted, _with_detector(model_floor_px=0.0))
    det = detect_ring(frame, HAZCAM_LEFT, predicted, CONFIG)
    assert np.array_equal(det.center_px, bare.center_px)      # bit-identical centre
    np.testing.assert_allclose(det.cov_px2 - bare.cov_px2, floor ** 2 * np.eye(2),
                               rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(det.sigma_px, np.sqrt(np.diag(det.cov_px2)))
    assert np.all(det.sigma_px >= floor)


def test_compression_term_follows_the_label(scene):
    frame, _, predicted = scene
    plain = detect_ring(frame, HAZCAM_LEFT, predicted, CONFIG)
    lossless = detect_ring(frame, HAZCAM_LEFT, predicted, CONFIG,
                           compression=Compression(lossy=False, rate_bpp=6.0, name="LOCO"))
    np.testing.assert_array_equal(lossless.cov_px2, plain.cov_px2)
    icer = Compression(lossy=True, rate_bpp=2.0, mode=2, name="ICER")
    lossy = detect_ring(frame, HAZCAM_LEFT, predicted, CONFIG, compression=icer)
    assert np.array_equal(lossy.center_px, plain.center_px)
    term = compression_sigma_px(CONFIG.detector, icer)
    assert term > 0
    np.testing.assert_allclose(lossy.cov_px2 - plain.cov_px2, term ** 2 * np.eye(2),
                               rtol=1e-9, atol=1e-15)


def test_compression_term_grows_as_the_rate_falls(scene):
    frame, _, predicted = scene
    rates = [0.5, 1.0, 2.0, 3.0, 4.0, 8.0]
    terms = [compression_sigma_px(CONFIG.detector, Compression(True, r)) for r in rates]
    assert all(a > b > 0 for a, b in zip(terms, terms[1:]))
    sigmas = [detect_ring(frame, HAZCAM_LEFT, predicted, CONFIG,
                          compression=Compression(True, r)).sigma_px for r in rates]
    assert all(np.all(a > b) for a, b in zip(sigmas, sigmas[1:]))
    # a lossy label without a rate is taken at the conservative 1 bpp
    assert compression_sigma_px(CONFIG.detector, Compression(True, None)) == terms[1]
    assert compression_sigma_px(CONFIG.detector, None) == 0.0


def test_model_covariance_is_configurable():
    cfg = _with_detector(model_floor_px=0.02, compression_sigma_px=0.1,
                         compression_rate_exponent=1.0)
    np.testing.assert_allclose(model_covariance_px2(cfg.detector, Compression(True, 2.0)),
                               (0.02 ** 2 + 0.05 ** 2) * np.eye(2))
    np.testing.assert_allclose(model_covariance_px2(cfg.detector), 0.02 ** 2 * np.eye(2))


def test_the_pipeline_passes_the_products_compression():
    """``epec.measure``'s detection reads ``Product.compression`` from the label."""
    import dataclasses

    from epec_ground.epec import _detect

    frame, _, predicted, _ = rendered_scene("noise", 12)
    product = _product(frame, None)
    plain, _ = _detect(product, predicted, CONFIG, "left")
    lossy, _ = _detect(dataclasses.replace(product, compression=Compression(True, 1.0)),
                       predicted, CONFIG, "left")
    assert np.array_equal(plain.center_px, lossy.center_px)
    assert np.all(lossy.sigma_px > plain.sigma_px)


def _product(frame, compression):
    from epec_ground.downlink.product import Product

    return Product(path="x.IMG", sha256="0" * 64, product_id="X", vehicle="MER1",
                   instrument="FRONT_HAZCAM_LEFT", camera="FRONT_HAZCAM", eye="LEFT", sol=1,
                   sclk_s=0.0, motion_counter=(0, 0, 0), camera_model=HAZCAM_LEFT,
                   joints_rad=None, gravity=None, image_dn=frame, compression=compression)
