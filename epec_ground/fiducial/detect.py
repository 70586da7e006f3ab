"""``detect_ring``: template, search, re-projection, range, metrics (paper §3.2).

Large pose errors. A kinematic error of a centimetre moves the ring by several pixels and
changes its range, so the template drawn at the kinematic pose is slightly off in position
*and* in size/shape. After the shift search the ring is re-placed in 3-D: its centre is
moved across the line of sight by the smallest step that brings its image onto the detected
centre (pseudo-inverse of the centre's camera Jacobian), and the template follows through
its points' camera Jacobians (``RingTemplate.translated``: the local distortion and
foreshortening of the detected position, to first order, without projecting again);
``reproject_iterations`` repeats this.

A pixel-level match whose normalized score is below ``EARLY_REJECT`` of ``min_score`` is
rejected without the sub-pixel stage (on real terrain nearly every try): its score could
not rise to the threshold by moving less than a pixel.

Sub-pixel stage (``edges.fit_edges``): every edge point is located along its normal and
one robust weighted fit gives the shift, the range along the camera ray, the aspect and the
ring's width together, with the illumination modelled as a gain per sector, so an uneven
illumination (shadow, glare) weighs points but does not pull the centre. On an evenly lit
ring whose edges are in focus and not clipped, eq. 3 is then maximized once more over the
fitted template and its inlier points (the quadratic stencils of ``search.refine_offset``):
it uses every sample rather than one parabola vertex per point (on 60 scenes, seed 300:
clean 0.0091 -> 0.0073 px RMS, noise 0.0125 -> 0.0112, occlusion 0.064 -> 0.046), while
under a glare lobe the tangential brightness gradient pulls eq. 3 along the ring, under a
blur (``MAX_SHARP_WIDTH_PX``) its 0.75 px stencil sees a weak gradient (0.011 -> 0.025),
and on a clipped ring (``SATURATION_DN``) the flat-topped steps are not the template's
(0.025 -> 0.031); there the fit's centre is kept. That maximization runs on the template's
own shape at the fitted range, not on the fit's stretched edges (a partly hidden ring's
misfit goes into the stretch). Its centre's covariance is the fit's with the arcs' scatter
at ``edges.TEMPLATE_SCATTER_GAIN`` (eq. 3 carries less of the vertices' model error), and
where it moves the centre further from the fit's than that covariance explains, the
excess is added (``_with_disagreement``).
The rejection metrics (``metrics``) model the illumination per sector too: a shadow over
half the ring no longer lowers the score or the contrast under their thresholds.
A fitted range further than ``scale_search_fraction`` (4 %) from the kinematic
range is a rejection: a ring-sized pebble rarely matches at the kinematic size.
Orientation is kept from the kinematics (a degree of approach error changes the projected
aspect by well under the aspect tolerance, and the fit's stretch absorbs it).

Speed (issue 14). After the template's projection a detection is three compiled calls: the
search (``search._full_search``), everything after it (``_measure``: re-projection, noise,
score, edge fit, eq. 3 on the fitted template, the contrast's samples) and the aspect
ratio; the Python around them only unpacks their results and writes the reasons.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from epec_ground.base.errors import DetectionError
from epec_ground.config import EpecConfig, FiducialConfig
from epec_ground.fiducial.edges import RingEdges, _gain_spread, fit_constants, fit_edges
from epec_ground.fiducial.kernels import (
    box_count_at_least,
    box_noise_sigma_dn,
    contrast_samples,
    edge_aspect_ratio,
    edge_score,
    sector_contrast,
    sector_divisor,
)
from epec_ground.fiducial.metrics import (
    CONTRAST_FRACTIONS,
    CONTRAST_SECTORS,
    NOISE_MARGIN_PX,
    aspect_error,
    contrast_beyond,
    peak_curvature,
)
from epec_ground.fiducial.search import (
    _FIT,
    _FIT3,
    NOISE_FLOOR_SIGMAS,
    POLISH_ROUNDS,
    SearchOptions,
    _refine,
    _sample_points,
    crop_box,
    search_offset,
)
from epec_ground.fiducial.template import RingTemplate, ring_template


@dataclass(frozen=True)
class Detection:
    """One eye's ring detection (paper §3.2). Pixels are (x = sample, y = line).

    found : every metric passed its threshold.
    center_px, predicted_center_px, offset_px : detected, kinematic (eq. 2), difference.
    score : normalized eq. 3 score (1 = noise, 2 = perfect step), see ``metrics``.
    contrast : normalized ring contrast; ``contrast_dn`` the same in DN.
    aspect_ratio, predicted_aspect_ratio : minor/major of detected and predicted edges.
    peak_curvature : relative curvature of the score peak (1/px²).
    scale : detected template scale against the prediction (≈ predicted/true range).
    at_window_edge : the pixel-level best match lay on the border of the search window
        (always a rejection: the ring may be outside the window).
    reasons : one string per failed metric (empty when found).
    predicted_edges_px, detected_edges_px : (2, K, 2) inner/outer edges, for overlays.
    cov_px2 : (2, 2) covariance of ``center_px`` (px²: the image's own noise and misfit,
        ``edges.fit_edges``, with ``with_model_error``: the template's model floor and a
        lossy downlink's term); sigma_px (2,) its per-axis 1-sigma (x = sample, y = line).
        Finite whenever ``found``.
    noise_dn : robust sensor-noise sigma of the image around the ring (DN).
    polarity : (2,) sign of the step across the inner and the outer edge (+1: brighter
        outside the edge, ``edges.fit_edges``' polarity); NaN when the sub-pixel stage did not
        run. Free here (SPEC §1), but the same ring has the same pattern in both eyes of a
        pair (``checks.check_polarity``).
    """

    found: bool
    center_px: np.ndarray
    predicted_center_px: np.ndarray
    offset_px: np.ndarray
    score: float
    contrast: float
    contrast_dn: float
    aspect_ratio: float
    predicted_aspect_ratio: float
    peak_curvature: float
    scale: float
    at_window_edge: bool
    reasons: tuple[str, ...]
    predicted_edges_px: np.ndarray
    detected_edges_px: np.ndarray
    cov_px2: np.ndarray
    noise_dn: float
    polarity: np.ndarray

    @property
    def sigma_px(self) -> np.ndarray:
        """(2,) 1-sigma of ``center_px`` per axis (x = sample, y = line), px."""
        return np.sqrt(np.diag(self.cov_px2))

    @property
    def aspect_error(self) -> float:
        """Relative difference of the detected aspect ratio from the predicted one."""
        return aspect_error(self.aspect_ratio, self.predicted_aspect_ratio)


def pose_through_pixel(camera_model, rover_T_tool: np.ndarray, pixel: np.ndarray,
                       range_delta_m: float = 0.0) -> np.ndarray:
    """The tool pose moved so that its origin lies on the camera ray through ``pixel``.

    The origin keeps its distance along the ray, plus ``range_delta_m``; the rotation is
    unchanged."""
    origins, dirs = camera_model.unproject(np.asarray(pixel, dtype=float)[None])
    origin = np.asarray(origins, dtype=float)[0]
    direction = np.asarray(dirs, dtype=float)[0]
    if not np.all(np.isfinite(direction)):
        raise DetectionError(f"the camera model cannot unproject pixel {np.round(pixel, 2)}")
    pose = np.array(rover_T_tool, dtype=float)
    along = float((pose[:3, 3] - origin) @ direction)
    pose[:3, 3] = origin + direction * (along + range_delta_m)
    return pose


#: Uneven illumination: more than MAX_BRIGHTER of the fitted points step ILLUMINATION_GAIN
#: times their circle's median or more (a glare lobe), or more than MAX_DARKER that much
#: less (a shadowed side); then the fit's centre is kept, else eq. 3 is maximized over the
#: fitted template (``detect_ring`` module doc).
ILLUMINATION_GAIN = 1.5
MAX_BRIGHTER = 0.03
MAX_DARKER = 0.30
#: Eq. 3's stencil (``edge_offset_px`` 0.75 px) is matched to an edge in focus: the
#: steps' half-width (``edges.fit_edges``' width) is 1.0-1.15 px there; a blurred ring (1.6-2.1
#: px under 1.5 px of defocus and 4 px of motion) is left to the fit, whose profiles span
#: ±2 px (blur 0.025 -> 0.011 px RMS on 60 scenes).
MAX_SHARP_WIDTH_PX = 1.4
#: The images' saturation (12-bit MER data, ``downlink.pds3``) and how many pixels of the
#: ring's box at it make the ring clipped: a flat-topped step is not the template's two
#: levels, and eq. 3 on the template's shape moves the centre (exposure_high 0.025 ->
#: 0.031 px RMS on 60 scenes) where the fit's ring-width nuisance absorbs the clipping.
SATURATION_DN = 4095
CLIPPED_PIXELS = 4
#: A pixel-level match scoring below this fraction of ``min_score`` is not refined.
EARLY_REJECT = 0.75
#: Squared Mahalanobis distance (in eq. 3's covariance) of eq. 3's move from the fit's
#: centre that the two estimators' noise explains (``_with_disagreement``).
DISAGREEMENT_CHI2 = 2.0


#: The detection's window reaches this far beyond the search's (the predicted sampling
#: points ± half the search window): what the metrics sample beyond a ring found anywhere
#: in the window (the face's zone of ``ring_contrast``, 0.9 ring widths outside the outer
#: edge; the noise box, 6 px) and the edge fit's moves, with room to spare.
WINDOW_MARGIN_PX = 32


def _detection_window(image: np.ndarray, template: RingTemplate, window_px: float,
                      edge_offset_px: float) -> tuple[np.ndarray, np.ndarray]:
    """The part of ``image`` a detection reads, as a C-contiguous float64 array, and its
    top-left pixel (x, y): the template's edges ± half the window, the edge offset and
    ``WINDOW_MARGIN_PX``, clipped into the image. Sampling it is sampling the image: its
    border is the image's wherever a sample could reach it."""
    edges = template.edge_px.reshape(-1, 2)
    reach = window_px / 2.0 + edge_offset_px + WINDOW_MARGIN_PX
    x0, y0, x1, y1 = crop_box(edges, edges, reach, 0.0, *image.shape)
    window = np.ascontiguousarray(image[y0:y1 + 1, x0:x1 + 1], dtype=np.float64)
    return window, np.array([x0, y0], dtype=float)


def search_arguments(detector_config) -> SearchOptions:
    """``search_offset``'s options from a ``DetectorConfig`` (window, edge offset,
    pyramid, sub-pixel step, pre-smoothing, coarse points)."""
    return SearchOptions(window_px=float(detector_config.search_window_px),
                         edge_offset_px=detector_config.edge_offset_px,
                         pyramid_levels=detector_config.pyramid_levels,
                         subpixel_step_px=detector_config.subpixel_step_px,
                         presmooth_sigma_px=detector_config.presmooth_sigma_px,
                         coarse_points_per_circle=detector_config.coarse_points_per_circle)


#: The rate (bits per pixel) assumed for a product its label calls lossy without a rate.
UNSTATED_LOSSY_RATE_BPP = 1.0


def compression_sigma_px(detector_config, compression) -> float:
    """Per-axis 1-sigma (px) of the centre error a lossy downlink adds (MER's ICER, a
    wavelet coder): ``compression_sigma_px * rate^-compression_rate_exponent`` for a rate
    in bits per pixel (``compression.rate_bpp``; ``UNSTATED_LOSSY_RATE_BPP`` when the label
    states none); 0 for None or a lossless product. ``compression`` is a
    ``downlink.product.Compression`` (anything with ``lossy`` and ``rate_bpp``). The
    coder's error is a smoothing and a ringing of the edges the image's own noise estimate
    does not see (it removes noise where the image is flat)."""
    if compression is None or not compression.lossy:
        return 0.0
    rate = compression.rate_bpp if compression.rate_bpp is not None else \
        UNSTATED_LOSSY_RATE_BPP
    return float(detector_config.compression_sigma_px *
                 rate ** -detector_config.compression_rate_exponent)


def model_variance_px2(detector_config, compression=None) -> float:
    """Per-axis variance (px²) of the part of the centre's error the image does not show at
    all: the template's model floor (``model_floor_px``) and the lossy downlink's term
    (``compression_sigma_px``), in quadrature. :func:`with_model_error` adds it whole to a
    covariance without a sub-pixel fit; where the image shows a misfit the floor only bounds
    it."""
    floor = detector_config.model_floor_px
    if compression is None or not compression.lossy:
        return floor * floor
    return floor * floor + compression_sigma_px(detector_config, compression) ** 2


def model_floor_for_width_px(detector_config, edge_width_px=None) -> float:
    """The template's model floor (px, per axis) for edges of half-width ``edge_width_px``
    (``edges.fit_edges``' width): ``model_floor_px`` whole up to ``model_floor_width_px``,
    and ``model_floor_px x (model_floor_width_px / width)²`` beyond.

    The template's mismatch with a ring it did not render lives in the edge's sharp part
    (the PSF's core, the pixel response and fill factor, the sub-pixel sampling, the
    bilinear interpolation of a steep step): what a blur washes out of the ring and the
    template alike, faster than the step widens (the pixel-scale part of a blurred step's
    spectrum falls faster than linearly). Edges in focus are 1.07-1.25 px on both renderers
    and get the whole floor; blurred ones (1.6-1.9 px) were stated at z RMS 0.72 / 0.62 and
    0.77 / 0.71 with it, 0.97 / 0.83 and 1.00 / 0.90 with this (``benchmarks/bench_sigma.py``,
    dev seeds 501-503, 60 scenes a condition). Without a width (no sub-pixel fit, or none
    told), the whole floor."""
    floor = float(detector_config.model_floor_px)
    focus = float(detector_config.model_floor_width_px)
    if edge_width_px is None or not np.isfinite(edge_width_px) or edge_width_px <= focus:
        return floor
    return floor * (focus / float(edge_width_px)) ** 2


def with_model_error(cov_px2, noise_cov_px2, detector_config, compression=None,
                     edge_width_px=None) -> np.ndarray:
    """The centre's covariance with the model's own error (issue 29 item 6): per axis,
    ``noise + max(cov - noise, floor²) + compression_sigma_px²``, where ``cov_px2``
    is the image's covariance (``edges.fit_edges``: the larger of the jackknife's misfit and
    the white noise's propagation, its floor, the added light, eq. 3's disagreement),
    ``noise_cov_px2`` its white-noise part alone, and ``floor``
    :func:`model_floor_for_width_px` at the edges' half-width ``edge_width_px``;
    off-diagonal terms are kept.

    The floor is the template's mismatch with a ring it did not render (PSF, pixel response,
    the ring's paint): on a sharp, clean image the centre is off by ~``model_floor_px`` while
    the image shows almost nothing. The sensor's noise is independent of that mismatch and
    adds to it in quadrature. The rest of the image's covariance is its own measure of the
    misfit, and a misfit the image shows (a blur's smear, a shadow's edge, a glare spot) is
    that same model error seen, not a second one: the floor bounds it from below instead of
    adding to it (in quadrature the two counted the same error twice: a second renderer's
    blurred and shadowed rings came out at z RMS 0.53-0.62). A lossy downlink's error is
    the coder's, which the image's noise estimate does not see (``compression_sigma_px``),
    and adds in quadrature. Where either covariance is not finite (no sub-pixel fit) the
    model's variance is added to ``cov_px2``'s diagonal as it is (:func:`model_variance_px2`).
    The floor is applied per pixel axis (line, sample), the axes the detector fits in."""
    cov = np.array(cov_px2, dtype=float)
    floor2 = model_floor_for_width_px(detector_config, edge_width_px) ** 2
    lossy2 = compression_sigma_px(detector_config, compression) ** 2
    noise = np.asarray(noise_cov_px2, dtype=float)
    for axis in range(2):
        if np.isfinite(cov[axis, axis]) and np.isfinite(noise[axis, axis]):
            white = noise[axis, axis]
            cov[axis, axis] = white + max(cov[axis, axis] - white, floor2) + lossy2
        else:
            cov[axis, axis] += model_variance_px2(detector_config, compression)
    return cov


def _check_image(image_dn: np.ndarray) -> np.ndarray:
    image = np.asarray(image_dn)
    if image.ndim != 2 or min(image.shape) < 8:
        raise DetectionError(f"image must be a 2-D array of at least 8x8, got shape {image.shape}")
    return image


def detect_ring(image_dn: np.ndarray, camera_model, rover_T_tool: np.ndarray,
                config: EpecConfig, *, compression=None) -> Detection:
    """Detect the MB contact ring near its kinematic prediction (paper §3.2).

    Parameters
    ----------
    image_dn : (H, W) image, indexed [line, sample].
    camera_model : the image's ``camera_models`` model.
    rover_T_tool : (4, 4) kinematic MB tool pose in the rover frame.
    config : ``EpecConfig``; uses ``fiducial`` and ``detector``.
    compression : the product's on-board compression (``downlink.product.Compression``,
        ``Product.compression``) or None; a lossy one widens ``cov_px2``
        (``with_model_error``). The centre does not depend on it.

    Returns
    -------
    Detection, with ``found`` False and ``reasons`` naming the failed metrics when the
    match is rejected.

    Raises
    ------
    DetectionError
        The ring projects behind the camera, faces away from it, or outside the image.

    References
    ----------
    Bajracharya et al. 2007, §3.2 (the template projected through the camera model,
    the search over offsets, the sub-pixel fit) and Figures 13-15.

    Examples
    --------
    A ring rendered 0.6 m in front of a pinhole camera, found from a kinematic pose about a
    centimetre off:

    >>> import numpy as np
    >>> from camera_models import CAHV
    >>> from epec_ground.config import load_config
    >>> from epec_ground.fiducial import detect_ring
    >>> from epec_ground.sim.conditions import Conditions
    >>> from epec_ground.sim.render import face_on_pose
    >>> from epec_ground.sim.scenes import kinematic_error, render_scene
    >>> camera = CAHV(c=[0, 0, 0], a=[1, 0, 0], h=[512, 1000, 0], v=[512, 0, 1000])
    >>> config, rng = load_config(None), np.random.default_rng(1)
    >>> true_pose = face_on_pose(camera, np.array([512.0, 512.0]), 0.6)
    >>> image_dn, eye, origin = render_scene(camera, true_pose, Conditions.preset("clean"),
    ...                                      config.fiducial, rng, np.array([512.0, 512.0]))
    >>> det = detect_ring(image_dn, camera, kinematic_error(eye.rover_T_tool, rng), config)
    >>> det.found, bool(np.all(np.abs(det.center_px - (eye.ring_center_px + origin)) < 0.05))
    (True, True)
    """
    image = _check_image(image_dn)
    det_cfg, fid_cfg = config.detector, config.fiducial
    height, width = image.shape
    predicted = ring_template(camera_model, rover_T_tool, fid_cfg, det_cfg.points_per_circle)
    cx, cy = predicted.center_px
    if not (0 <= cx <= width - 1 and 0 <= cy <= height - 1):
        raise DetectionError(
            f"the contact ring is predicted at pixel ({cx:.1f}, {cy:.1f}), outside the "
            f"{width}x{height} image"
        )
    # every stage reads one float64 window of the frame, in the window's coordinates
    window, origin = _detection_window(image, predicted, float(det_cfg.search_window_px),
                                       det_cfg.edge_offset_px)
    frame_predicted, predicted = predicted, predicted.shifted(-origin)
    result = search_offset(window, predicted, search_arguments(det_cfg), polish=False)
    roi = result.roi
    (centre, score, contrast, placed_edges, range_delta_m, cov, noise_cov, polarity, noise_dn,
     refined, edge_width_px) = _measure(
        window, roi.image, float(roi.origin_px[0]), float(roi.origin_px[1]),
        float(result.offset_px[0]), float(result.offset_px[1]),
        FlatTemplate(predicted.center_px, predicted.edge_px.reshape(-1, 2),
                     predicted.inward.reshape(-1, 2), predicted.edge_per_range_px.reshape(-1, 2),
                     predicted.center_jacobian, predicted.edge_jacobian.reshape(-1, 2, 3)),
        MeasureSettings(int(det_cfg.reproject_iterations), float(det_cfg.edge_offset_px),
                        float(det_cfg.min_score), float(det_cfg.subpixel_step_px)),
        fit_constants(det_cfg.edge_offset_px, det_cfg.presmooth_sigma_px,
                      predicted.edge_px.shape[1]),
        contrast_beyond(fid_cfg), _FIT, _FIT3)
    # what the image cannot show: the template's own error, a lossy downlink's
    cov = with_model_error(cov, noise_cov, det_cfg, compression, edge_width_px)
    _, _, _, contrast_value, contrast_dn = contrast
    at_window_edge = result.at_window_edge
    placed_range_m = predicted.range_m + range_delta_m
    range_error = abs(placed_range_m / predicted.range_m - 1.0)
    scale = predicted.range_m / placed_range_m
    edges = placed_edges.reshape(predicted.edge_px.shape) + origin
    aspect = edge_aspect_ratio(edges)
    curvature = peak_curvature(result.hessian, result.score)
    aspect_mismatch = aspect_error(aspect, predicted.aspect_ratio)

    reasons = [j.reason for j in det_cfg.judge_metrics(score, contrast_value, aspect_mismatch)
               if not j.passed]
    if curvature < det_cfg.min_peak_curvature:
        reasons.append(f"peak curvature {curvature:.3f} < {det_cfg.min_peak_curvature:.3f}")
    if at_window_edge:
        reasons.append("best match on the border of the search window")
    if det_cfg.scale_search_fraction > 0 and range_error > det_cfg.scale_search_fraction:
        reasons.append(f"range {100 * range_error:.1f} % from the kinematic range (more than "
                       f"{100 * det_cfg.scale_search_fraction:.1f} %)")
    if refined and not np.all(np.isfinite(cov)):
        reasons.append("the score has no peak (its curvature is not negative definite)")
    return Detection(
        found=not reasons, center_px=centre + origin,
        predicted_center_px=frame_predicted.center_px, offset_px=centre - predicted.center_px,
        score=score, contrast=contrast_value, contrast_dn=contrast_dn,
        aspect_ratio=aspect,
        predicted_aspect_ratio=predicted.aspect_ratio, peak_curvature=curvature, scale=scale,
        at_window_edge=at_window_edge,
        reasons=tuple(reasons), predicted_edges_px=frame_predicted.edge_px,
        detected_edges_px=edges,
        cov_px2=cov, noise_dn=noise_dn, polarity=polarity,
    )


@njit(cache=True, nogil=True, error_model="numpy")
def _move_to_pixel(center_jacobian, center_px, pixel_x, pixel_y):
    """The smallest move (m, rover frame) that shifts the centre's image to the pixel to
    first order: the pseudo-inverse of the centre's camera Jacobian ``J`` (2, 3), across
    the line of sight (``J J^T``, 2x2, solved in closed form)."""
    jac = center_jacobian
    a = b = d = 0.0
    for k in range(3):
        a += jac[0, k] * jac[0, k]
        b += jac[0, k] * jac[1, k]
        d += jac[1, k] * jac[1, k]
    ex, ey = pixel_x - center_px[0], pixel_y - center_px[1]
    determinant = a * d - b * b
    u, v = d * ex - b * ey, a * ey - b * ex
    move = np.empty(3)
    for k in range(3):
        move[k] = (jac[0, k] * u + jac[1, k] * v) / determinant
    return move


@njit(cache=True, nogil=True, error_model="numpy")
def _with_disagreement(cov_px2, moved_x, moved_y):
    """Eq. 3's covariance ``cov`` (the fit's with the arcs' scatter at
    ``edges.TEMPLATE_SCATTER_GAIN``) with the part of its move ``d`` from the fit's centre
    that this noise does not explain added as model error: ``cov + (1 - k/m²) d dᵀ`` for a
    squared Mahalanobis distance ``m² = dᵀ cov⁻¹ d > k``, ``k = DISAGREEMENT_CHI2`` (2, the
    mean of m² for a move that is noise of this covariance: a χ² with two degrees of
    freedom; measured against the fit's own covariance, gain 2.7 rather than 2.0, m² would
    be about 0.74x this).
    Two estimators of one centre under different models of the edges disagree by about
    their noise where the image is the template's (clean, noise: m ≈ 0.4-0.5 median), by
    more where the fit's vertices are worse (a foreshortened ring, whose compressed sides
    the fit's parabolas read with the ring's other edge: m ≈ 1.0 at 60 degrees of tilt,
    the fit's own z-score 0.95 there) and by more again where the image is not the
    template's (a partly hidden ring, m ≈ 1.5 median), which the fit's jackknife does not
    see in eq. 3's centre (occlusion: per-eye z 1.4 -> 0.9 on 60 scenes). With ``k = 1``
    (the 1-sigma ellipse, which holds only 39 % of such noise in two dimensions) the
    oblique ring's own fit noise was charged to eq. 3 (per-eye z 0.61, seed 2007). A
    singular ``cov`` is returned as it is."""
    (a, b), (c, d) = (cov_px2[0, 0], cov_px2[0, 1]), (cov_px2[1, 0], cov_px2[1, 1])
    determinant = a * d - b * c
    if determinant == 0.0 or not np.isfinite(determinant):
        return cov_px2.copy()
    m2 = (moved_x * (d * moved_x - b * moved_y) + moved_y * (a * moved_y - c * moved_x)) \
        / determinant
    if not np.isfinite(m2) or m2 <= DISAGREEMENT_CHI2:
        return cov_px2.copy()
    excess = 1.0 - DISAGREEMENT_CHI2 / m2
    out = cov_px2.copy()
    out[0, 0] += excess * moved_x * moved_x
    out[0, 1] += excess * moved_x * moved_y
    out[1, 0] += excess * moved_y * moved_x
    out[1, 1] += excess * moved_y * moved_y
    return out


class FlatTemplate(NamedTuple):
    """A ``RingTemplate``'s arrays for ``_measure``, its points flattened to (2K, ...)."""

    center_px: np.ndarray         # (2,)
    edge_px: np.ndarray           # (2K, 2)
    inward: np.ndarray            # (2K, 2) unit edge normals towards the centre
    edge_per_range_px: np.ndarray  # (2K, 2) motion per metre along the ray
    center_jacobian: np.ndarray   # (2, 3) d centre / d ring position
    edge_jacobian: np.ndarray     # (2K, 2, 3) d edge point / d ring position


class MeasureSettings(NamedTuple):
    """The detector configuration's numbers ``_measure`` uses."""

    reproject_iterations: int
    edge_offset_px: float
    min_score: float
    subpixel_step_px: float


@njit(cache=True, nogil=True, error_model="numpy")
def _measure(window, roi_image, roi_x, roi_y, offset_x, offset_y, template, settings,
             fit_constants, contrast_beyond, fit5, fit3):
    """``detect_ring`` after the search, in one call (module doc): the re-projection onto
    the detected centre, the noise, eq. 3's score, the sub-pixel fit and eq. 3 on the
    fitted template, and the metrics' samples. Every position is in the window's
    coordinates (``roi_x``, ``roi_y`` the search crop's origin in them); the template's
    arrays are ``RingTemplate``'s, flattened to (2K, ...) (``FlatTemplate``), ``settings``
    the detector's (``MeasureSettings``), ``fit_constants`` the fit's (``FitConstants``).

    Returns the centre (2,), eq. 3's normalized score, the contrast's five values
    (``kernels.sector_contrast``), the placed edges (2K, 2), the move along the ray (m),
    the centre's covariance and its white-noise part (2, 2 each, infinite when not
    refined), the polarity (2, NaN when not refined), the noise sigma (DN) and whether the
    sub-pixel stage ran."""
    center_px, edge_px, inward, edge_per_range_px, center_jacobian, edge_jacobian = template
    reproject_iterations, edge_offset_px, min_score, subpixel_step_px = settings
    count = edge_px.shape[0]
    points_per_circle = count // 2
    centre_x, centre_y = center_px[0] + offset_x, center_px[1] + offset_y
    # the ring moved across the line of sight onto the detected centre: the template
    # follows to first order through its points' camera Jacobians
    t_center = center_px.copy()
    t_edges = edge_px.copy()
    for _ in range(reproject_iterations):
        move = _move_to_pixel(center_jacobian, t_center, centre_x, centre_y)
        for axis in range(2):
            t_center[axis] += center_jacobian[axis] @ move
        for i in range(count):
            for axis in range(2):
                t_edges[i, axis] += edge_jacobian[i, axis] @ move
    start_x, start_y = centre_x - t_center[0], centre_y - t_center[1]
    placed = t_edges.copy()
    for i in range(count):
        placed[i, 0] += start_x
        placed[i, 1] += start_y
    noise_dn = box_noise_sigma_dn(window, placed, NOISE_MARGIN_PX)
    noise_floor_dn = NOISE_FLOOR_SIGMAS * max(noise_dn, 0.5)
    sectors = sector_divisor(points_per_circle, 8)
    score = edge_score(window, placed, inward, edge_offset_px, points_per_circle, sectors,
                       noise_floor_dn)
    range_delta = 0.0
    cov = np.full((2, 2), np.inf)
    noise_cov = np.full((2, 2), np.inf)
    polarity = np.full(2, np.nan)
    width = np.inf
    refined = score >= EARLY_REJECT * min_score
    if refined:
        roi_edges = placed.copy()
        for i in range(count):
            roi_edges[i, 0] -= roi_x
            roi_edges[i, 1] -= roi_y
        fit_x, fit_y = t_center[0] + start_x, t_center[1] + start_y
        roi_centre = np.array([fit_x - roi_x, fit_y - roi_y])
        (shift, range_delta, _, moved, _, weights, peak, polarity, _, cov, template_cov, _, _,
         width, noise_cov) = fit_edges(roi_image,
                                       RingEdges(roi_edges, inward, edge_per_range_px,
                                                 roi_centre),
                                       points_per_circle, noise_dn, fit_constants)
        centre_x, centre_y = fit_x + shift[0], fit_y + shift[1]
        for i in range(count):
            placed[i, 0] = moved[i, 0] + roi_x
            placed[i, 1] = moved[i, 1] + roi_y
        score = edge_score(window, placed, inward, edge_offset_px, points_per_circle, sectors,
                           noise_floor_dn)
        above, below = _gain_spread(peak, weights, points_per_circle, ILLUMINATION_GAIN)
        if above <= MAX_BRIGHTER and below <= MAX_DARKER and width <= MAX_SHARP_WIDTH_PX and \
                box_count_at_least(window, placed, SATURATION_DN) < CLIPPED_PIXELS:
            # an evenly lit ring: eq. 3 itself, on the fit's inliers, is the better estimate
            # of the centre (it uses every sample, not one vertex per point), on the
            # template's own shape at the fitted range and centre: the fit's stretch is
            # where a partly hidden ring's misfit goes (occlusion 0.077 -> 0.055 px)
            off_x, off_y = start_x + shift[0], start_y + shift[1]
            keep = weights > 0
            shape = t_edges[keep] + range_delta * edge_per_range_px[keep]
            shape[:, 0] += off_x
            shape[:, 1] += off_y
            outer, inner = _sample_points(shape, inward[keep], edge_offset_px, roi_x, roi_y)
            dx, dy, _, _, _, _ = _refine(roi_image, outer, inner, 0.0, 0.0, np.zeros(0),
                                         subpixel_step_px, POLISH_ROUNDS, fit5, fit3)
            for i in range(count):
                placed[i, 0] += dx
                placed[i, 1] += dy
            fitted_x, fitted_y = centre_x, centre_y
            centre_x, centre_y = (t_center[0] + off_x) + dx, (t_center[1] + off_y) + dy
            # eq. 3's centre carries less of the vertices' model error than the fit's
            # (``edges.TEMPLATE_SCATTER_GAIN``), plus what their disagreement shows
            cov = _with_disagreement(template_cov, centre_x - fitted_x, centre_y - fitted_y)
    centre = np.array([centre_x, centre_y])
    values = contrast_samples(window, centre, placed.reshape(2, points_per_circle, 2),
                              CONTRAST_FRACTIONS, contrast_beyond)
    contrast = sector_contrast(values, sector_divisor(points_per_circle, CONTRAST_SECTORS))
    return (centre, score, contrast, placed, range_delta, cov, noise_cov, polarity, noise_dn,
            refined, width)


def warm_up() -> None:
    """Compile ``_measure`` (a detection after its search) with the types a detection
    passes, on a ring of 8 points a circle (see ``kernels.warm_up``)."""
    theta = np.arange(8) * (np.pi / 4)
    circle = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    ring = np.concatenate([20.0 + 4.0 * circle, 20.0 + 7.0 * circle])
    constants = fit_constants(0.75, 0.7, 8)
    window = np.random.default_rng(0).normal(100.0, 5.0, (40, 40))
    _measure(window, window.copy(), 0.0, 0.0, 0.5, 0.5,
             FlatTemplate(np.full(2, 20.0), ring, -np.concatenate([circle, circle]),
                          np.ones((16, 2)), np.ones((2, 3)), np.ones((16, 2, 3))),
             MeasureSettings(1, 0.75, 0.0, 0.25), constants,
             contrast_beyond(FiducialConfig()), _FIT, _FIT3)
