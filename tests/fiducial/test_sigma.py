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
from epec_ground.fiducial.detect import (  # noqa: E402
    compression_sigma_px,
    model_floor_for_width_px,
    model_variance_px2,
    with_model_error,
)
from epec_ground.fiducial.edges import FLOOR_PX as FIT_FLOOR_PX  # noqa: E402


def _with_detector(**changes):
    return CONFIG.model_copy(update={"detector": CONFIG.detector.model_copy(update=changes)})


@pytest.fixture(scope="module")
def scene():
    frame, truth, predicted, _ = rendered_scene("noise", 11)
    return frame, truth, predicted


def test_model_floor_adds_to_the_noise_and_leaves_the_centre(scene):
    """A noisy ring: its covariance is the noise's, plus the fit's own small floor; the
    model floor adds to the noise in quadrature and takes the fit's floor (model error the
    image already states) in, instead of adding to it (issue 29 item 6)."""
    frame, _, predicted = scene
    floor = CONFIG.detector.model_floor_px
    assert floor > FIT_FLOOR_PX                   # the shipped default states a floor
    bare = detect_ring(frame, HAZCAM_LEFT, predicted, _with_detector(model_floor_px=0.0))
    det = detect_ring(frame, HAZCAM_LEFT, predicted, CONFIG)
    assert np.array_equal(det.center_px, bare.center_px)      # bit-identical centre
    added = np.diag(det.cov_px2) - np.diag(bare.cov_px2)
    assert np.all(added > 0.5 * floor ** 2)
    assert np.all(added <= floor ** 2 - FIT_FLOOR_PX ** 2 + 1e-15)   # not counted twice
    np.testing.assert_allclose(det.cov_px2[0, 1], bare.cov_px2[0, 1], rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(det.sigma_px, np.sqrt(np.diag(det.cov_px2)))
    assert np.all(det.sigma_px >= floor)


def test_a_misfit_the_image_shows_is_not_given_the_model_floor_again():
    """A ring 30 % hidden by a cable and dust: its misfit (0.015 px a side, from the fit's
    jackknife) already exceeds the template's floor, so the floor adds nothing; in quadrature
    it counted the same model error twice."""
    frame, _, predicted, _ = rendered_scene("occlusion", 11)
    bare = detect_ring(frame, HAZCAM_LEFT, predicted, _with_detector(model_floor_px=0.0))
    det = detect_ring(frame, HAZCAM_LEFT, predicted, CONFIG)
    assert det.found and np.array_equal(det.center_px, bare.center_px)
    assert np.all(bare.sigma_px > 1.5 * CONFIG.detector.model_floor_px)
    np.testing.assert_array_equal(det.cov_px2, bare.cov_px2)
    icer = Compression(lossy=True, rate_bpp=1.0)     # the coder's error still adds
    lossy = detect_ring(frame, HAZCAM_LEFT, predicted, CONFIG, compression=icer)
    np.testing.assert_allclose(np.diag(lossy.cov_px2) - np.diag(det.cov_px2),
                               compression_sigma_px(CONFIG.detector, icer) ** 2, rtol=1e-9)


def test_with_model_error_bounds_the_misfit_and_adds_noise_and_compression():
    cfg = _with_detector(model_floor_px=0.008, compression_sigma_px=0.01,
                         compression_rate_exponent=1.0).detector
    noise = np.diag([0.002 ** 2, 0.002 ** 2])
    cov = np.array([[0.010 ** 2, 1e-6], [1e-6, 0.003 ** 2]])
    out = with_model_error(cov, noise, cfg)
    # x: misfit 0.0098 px > floor, kept; y: misfit 0.0022 px < floor, raised to it
    np.testing.assert_allclose(np.diag(out), [0.010 ** 2, 0.002 ** 2 + 0.008 ** 2])
    assert out[0, 1] == out[1, 0] == 1e-6
    lossy = with_model_error(cov, noise, cfg, Compression(True, 2.0))
    np.testing.assert_allclose(np.diag(lossy) - np.diag(out), 0.005 ** 2)
    # where the noise is all the image shows, the floor adds to it in quadrature
    np.testing.assert_allclose(np.diag(with_model_error(noise, noise, cfg)),
                               0.002 ** 2 + 0.008 ** 2)
    # no sub-pixel fit: infinite stays infinite
    inf = np.full((2, 2), np.inf)
    assert np.all(np.isinf(np.diag(with_model_error(inf, inf, cfg))))
    np.testing.assert_array_equal(with_model_error(cov, noise, cfg), out)   # pure
    assert cov[1, 1] == 0.003 ** 2


def test_model_floor_falls_with_the_blur_of_the_edges():
    """The floor is whole for edges in focus (half-width up to ``model_floor_width_px``) and
    falls as the square of the width beyond: a blur washes out the sharp part of the step
    where the template's mismatch lives (issue 29 item 6)."""
    cfg = _with_detector(model_floor_px=0.008, model_floor_width_px=1.3).detector
    for width in (None, np.inf, np.nan, 0.9, 1.1, 1.3):
        assert model_floor_for_width_px(cfg, width) == 0.008
    assert model_floor_for_width_px(cfg, 2.6) == pytest.approx(0.002)
    widths = [1.3, 1.5, 1.8, 2.2, 3.0]
    floors = [model_floor_for_width_px(cfg, w) for w in widths]
    assert all(a > b > 0 for a, b in zip(floors, floors[1:]))
    noise = np.diag([0.002 ** 2, 0.002 ** 2])
    blurred = with_model_error(noise, noise, cfg, edge_width_px=2.6)
    np.testing.assert_allclose(np.diag(blurred), 0.002 ** 2 + 0.002 ** 2)
    np.testing.assert_array_equal(with_model_error(noise, noise, cfg, edge_width_px=1.2),
                                  with_model_error(noise, noise, cfg))
    # a misfit the image shows is kept however wide the edges
    cov = np.diag([0.010 ** 2, 0.003 ** 2])
    np.testing.assert_allclose(np.diag(with_model_error(cov, noise, cfg, edge_width_px=2.6)),
                               [0.010 ** 2, 0.003 ** 2])


def test_a_blurred_rings_floor_is_the_one_its_edges_width_gives():
    """On a rendered blurred ring (1.5 px defocus, 4 px motion: edges 1.6-2.1 px) the sigma
    is below the whole floor's and the centre is the same; on a ring in focus nothing moves."""
    whole = _with_detector(model_floor_width_px=20.0)
    frame, _, predicted, _ = rendered_scene("blur", 11)
    det = detect_ring(frame, HAZCAM_LEFT, predicted, CONFIG)
    kept = detect_ring(frame, HAZCAM_LEFT, predicted, whole)
    assert det.found and np.array_equal(det.center_px, kept.center_px)
    assert np.all(det.sigma_px < kept.sigma_px)
    frame, _, predicted, _ = rendered_scene("clean", 11)
    np.testing.assert_array_equal(detect_ring(frame, HAZCAM_LEFT, predicted, CONFIG).cov_px2,
                                  detect_ring(frame, HAZCAM_LEFT, predicted, whole).cov_px2)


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


def test_model_variance_is_configurable():
    """The floor and the compression term come from the configuration, and a centre without
    a sub-pixel fit (no finite covariance) gets the whole model variance."""
    cfg = _with_detector(model_floor_px=0.02, compression_sigma_px=0.1,
                         compression_rate_exponent=1.0)
    assert model_variance_px2(cfg.detector, Compression(True, 2.0)) == pytest.approx(
        0.02 ** 2 + 0.05 ** 2)
    assert model_variance_px2(cfg.detector) == pytest.approx(0.02 ** 2)
    unfitted = np.diag([np.inf, 1e-6])
    out = with_model_error(unfitted, np.full((2, 2), np.nan), cfg.detector,
                           Compression(True, 2.0))
    assert out[0, 0] == np.inf
    assert out[1, 1] == pytest.approx(1e-6 + 0.02 ** 2 + 0.05 ** 2)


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


# --- light added to part of the ring (issue 29 item 6: glare on a second renderer) --------

from epec_ground.fiducial.edges import _added_light_covariance  # noqa: E402

_K = 96


def _ring_fit(peaks, width_px=1.0):
    """A fit's design (``_fit_rounds``' columns: shift, range, two stretches, width) for
    circles of 10 and 16 px round the origin, unit weights, and the given per-point peaks
    (2K,) with curvatures for a step profile of half-width ``width_px``."""
    theta = 2 * np.pi * np.arange(_K) / _K
    rows = []
    for circle, radius in enumerate((10.0, 16.0)):
        for t in theta:
            rx, ry = radius * np.cos(t), radius * np.sin(t)
            nx, ny = -np.cos(t), -np.sin(t)
            rows.append([nx, ny, 0.05 * radius, rx * nx - ry * ny, ry * nx + rx * ny,
                         1.0 if circle == 0 else -1.0])
    design = np.array(rows)
    peaks = np.asarray(peaks, dtype=float)
    curvature = -peaks * 0.5 ** 2 / width_px ** 2          # width = h sqrt(peak / |C|)
    return design, np.ones(2 * _K), curvature, peaks


def _spot(amplitude, centre_rad=0.7, spread_rad=0.25):
    theta = 2 * np.pi * np.arange(_K) / _K
    angle = np.angle(np.exp(1j * (theta - centre_rad)))
    bump = 1.0 + amplitude * np.exp(-0.5 * (angle / spread_rad) ** 2)
    return 500.0 * np.concatenate([bump, bump])


def _light_sigma_px(peaks, width_px=1.0):
    cov = _added_light_covariance(*_ring_fit(peaks, width_px), _K, 16)
    assert np.all(np.isfinite(cov))
    np.testing.assert_allclose(cov, cov.T)
    return np.sqrt(np.diag(cov))


def test_an_evenly_lit_ring_gets_no_added_light_term():
    assert np.all(_light_sigma_px(np.full(2 * _K, 500.0)) == 0.0)
    # a gain that differs between the circles but not round them is no added light
    assert np.all(_light_sigma_px(np.r_[np.full(_K, 200.0), np.full(_K, 700.0)]) == 0.0)


def test_a_spot_of_added_light_widens_the_sigma_with_its_strength_and_the_blur():
    weak, strong = _light_sigma_px(_spot(0.5)), _light_sigma_px(_spot(2.0))
    assert np.all(weak > 0.003) and np.all(strong > 1.5 * weak)
    # the step profile's half-width enters squared (the peak's move s² g)
    np.testing.assert_allclose(_light_sigma_px(_spot(2.0), width_px=1.5), 2.25 * strong,
                               rtol=1e-9)
    # the same spot elsewhere on the ring: the same size of term
    moved = _light_sigma_px(_spot(2.0, centre_rad=0.7 + 2 * np.pi / 16))
    np.testing.assert_allclose(np.hypot(*moved), np.hypot(*strong), rtol=0.2)


def test_a_shadow_over_part_of_the_ring_adds_no_light_term():
    theta = 2 * np.pi * np.arange(_K) / _K
    gain = np.where((theta > 1.0) & (theta < 3.0), 0.3, 1.0)     # a third in shadow
    assert np.all(_light_sigma_px(500.0 * np.r_[gain, gain]) == 0.0)


def test_a_spot_of_light_on_a_rendered_ring_widens_its_sigma():
    """A round spot of light (a specular glare) painted on a ring's band: its steps rise
    unevenly round the ring and the sigma widens (without the added-light term 1.1x,
    with it 1.5x); an even change of the lighting (a gain over the whole image) does not
    change the sigma."""
    frame, _, predicted, _ = rendered_scene("clean", 21, tilt_max_rad=0.0)
    det = detect_ring(frame, HAZCAM_LEFT, predicted, CONFIG)
    assert det.found, det.reasons
    edges = det.detected_edges_px.reshape(2, -1, 2)
    middle = 0.5 * (np.linalg.norm(edges[0] - det.center_px, axis=1).mean()
                    + np.linalg.norm(edges[1] - det.center_px, axis=1).mean())
    spot = det.center_px + middle * np.array([np.cos(0.6), np.sin(0.6)])
    ys, xs = np.mgrid[:frame.shape[0], :frame.shape[1]]
    light = 2000.0 * np.exp(-0.5 * ((xs - spot[0]) ** 2 + (ys - spot[1]) ** 2) / 2.5 ** 2)
    lit = detect_ring(np.clip(frame + light, 0, 4095), HAZCAM_LEFT, predicted, CONFIG)
    even = detect_ring(frame * 1.5, HAZCAM_LEFT, predicted, CONFIG)
    assert lit.found and even.found
    assert np.hypot(*lit.sigma_px) > 1.25 * np.hypot(*det.sigma_px)
    np.testing.assert_allclose(even.sigma_px, det.sigma_px, rtol=0.05)
