"""``detect_ring``: template, search, re-projection, range, metrics (paper §3.2).

Large pose errors. A kinematic error of a centimetre moves the ring by several pixels and
changes its range, so the template drawn at the kinematic pose is slightly off in position
*and* in size/shape. After the shift search the ring is re-placed in 3-D: its centre is
moved across the line of sight by the smallest step that brings its image onto the detected
centre (pseudo-inverse of the centre's camera Jacobian), the template is re-projected there
through the camera model (eq. 1-2 again, so the local distortion and foreshortening are
those of the detected position) and the shift refined again; ``reproject_iterations``
repeats this.

Range (``scale_search_fraction``, 4 % by default): a 1-D search moves the ring along the
camera ray through its centre by up to that fraction of its range (five ranges, a parabola
through the scores). The template at each range is the re-projected one moved by the
camera Jacobian times the ray (``RingTemplate.moved_along_ray``): the true perspective
change of shape, not an image scaling about the centre, which is not what a range change
does to a foreshortened, distorted ring (it biased the centre by 0.02-0.03 px when we tried
it). A range error of a few per cent moves both edges radially by a few tenths of a pixel
all round: harmless while every edge point weighs the same (clean: 0.0078 px RMS without
the search, 0.0082 px with it), but when the weights are uneven round the ring (a glare
lobe, a shadowed half, an occluded sector) the centre slides towards the heavy side to make
up for the wrong radius: 0.077 -> 0.047 px under glare, 0.074 -> 0.032 px under occlusion
with the search. Orientation is kept from the kinematics (a degree of approach error
changes the projected aspect by well under the aspect tolerance).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from epec_ground.config import EpecConfig
from epec_ground.errors import DetectionError
from epec_ground.fiducial.metrics import (
    detected_edges_px,
    local_noise_sigma_dn,
    normalized_score,
    peak_curvature,
    ring_contrast,
)
from epec_ground.fiducial.score import bilinear, edge_sample_points
from epec_ground.fiducial.search import NOISE_FLOOR_SIGMAS, Roi, search_offset
from epec_ground.fiducial.sigma import centre_covariance
from epec_ground.fiducial.template import RingTemplate, edge_aspect_ratio, ring_template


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
    cov_px2 : (2, 2) covariance of ``center_px`` (px², ``sigma.centre_covariance``: score
        peak curvature and the image's own noise and misfit); sigma_px (2,) its per-axis
        1-sigma (x = sample, y = line). Finite whenever ``found``.
    noise_dn : robust sensor-noise sigma of the image around the ring (DN).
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

    @property
    def sigma_px(self) -> np.ndarray:
        """(2,) 1-sigma of ``center_px`` per axis (x = sample, y = line), px."""
        return np.sqrt(np.diag(self.cov_px2))

    @property
    def aspect_error(self) -> float:
        """Relative difference of the detected aspect ratio from the predicted one."""
        return abs(self.aspect_ratio / self.predicted_aspect_ratio - 1.0)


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


def _pose_at_pixel(template: RingTemplate, rover_T_tool: np.ndarray, pixel: np.ndarray,
                   range_delta_m: float) -> np.ndarray:
    """The pose moved so that its centre projects (to first order) at ``pixel``, plus
    ``range_delta_m`` along the camera ray: the smallest move that shifts the centre's
    image by ``pixel - template.center_px`` (pseudo-inverse of the centre's Jacobian, a
    move across the line of sight; no unprojection through the camera model)."""
    jac = template.center_jacobian
    move = jac.T @ np.linalg.solve(jac @ jac.T, np.asarray(pixel, float) - template.center_px)
    pose = np.array(rover_T_tool, dtype=float)
    pose[:3, 3] += move + range_delta_m * template.view_direction
    return pose


def _check_image(image_dn: np.ndarray) -> np.ndarray:
    image = np.asarray(image_dn)
    if image.ndim != 2 or min(image.shape) < 8:
        raise DetectionError(f"image must be a 2-D array of at least 8x8, got shape {image.shape}")
    return image


def _range_search(roi: Roi, template: RingTemplate, edge_offset_px: float,
                  fraction: float) -> float:
    """Best change of range (m) within ``±fraction`` of the template's range: eq. 3 at
    five ranges (``RingTemplate.moved_along_ray``), a parabola through the best three.
    ``roi`` is the (smoothed) crop of the search."""
    deltas = fraction * template.range_m * np.array([-1.0, -0.5, 0.0, 0.5, 1.0])
    moved = [template.moved_along_ray(delta) for delta in deltas]
    samples = [edge_sample_points(m.edge_px, m.inward, edge_offset_px) for m in moved]
    outer = np.stack([o for o, _ in samples]) - roi.origin_px        # (5, 2K, 2)
    inner = np.stack([i for _, i in samples]) - roi.origin_px
    steps = bilinear(roi.image, outer[..., 0], outer[..., 1]) - \
        bilinear(roi.image, inner[..., 0], inner[..., 1])
    scores = np.einsum("sn,sn->s", steps, steps)
    best = int(np.argmax(scores))
    if 0 < best < len(deltas) - 1:
        left, mid, right = scores[best - 1:best + 2]
        curvature = left - 2 * mid + right
        step = 0.5 * (left - right) / curvature if curvature < 0 else 0.0
        return float(deltas[best] + np.clip(step, -0.5, 0.5) * (deltas[1] - deltas[0]))
    return float(deltas[best])


def detect_ring(image_dn: np.ndarray, camera_model, rover_T_tool: np.ndarray,
                config: EpecConfig) -> Detection:
    """Detect the MB contact ring near its kinematic prediction (paper §3.2).

    Parameters
    ----------
    image_dn : (H, W) image, indexed [line, sample].
    camera_model : the image's ``camera_models`` model.
    rover_T_tool : (4, 4) kinematic MB tool pose in the rover frame.
    config : ``EpecConfig``; uses ``fiducial`` and ``detector``.

    Returns
    -------
    Detection, with ``found`` False and ``reasons`` naming the failed metrics when the
    match is rejected.

    Raises
    ------
    DetectionError
        The ring projects behind the camera, faces away from it, or outside the image.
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
    search = dict(edge_offset_px=det_cfg.edge_offset_px, pyramid_levels=det_cfg.pyramid_levels,
                  subpixel_step_px=det_cfg.subpixel_step_px,
                  window_px=float(det_cfg.search_window_px),
                  presmooth_sigma_px=det_cfg.presmooth_sigma_px,
                  coarse_points_per_circle=det_cfg.coarse_points_per_circle)
    result = search_offset(image, predicted, **search)
    at_window_edge = result.at_window_edge
    template = predicted
    centre = predicted.center_px + result.offset_px
    pose = predicted.rover_T_tool
    range_delta_m = 0.0
    for _ in range(det_cfg.reproject_iterations):
        pose = _pose_at_pixel(template, pose, centre, range_delta_m)
        template = ring_template(camera_model, pose, fid_cfg, det_cfg.points_per_circle)
        start = centre - template.center_px
        range_delta_m = 0.0
        if det_cfg.scale_search_fraction > 0:
            range_delta_m = _range_search(result.roi, template.shifted(start),
                                          det_cfg.edge_offset_px, det_cfg.scale_search_fraction)
            template = template.moved_along_ray(range_delta_m)
        result = search_offset(image, template, start_px=start, roi=result.roi, **search)
        centre = template.center_px + result.offset_px
    scale = predicted.range_m / template.range_m
    placed = template.shifted(result.offset_px)

    noise_dn = local_noise_sigma_dn(image, placed)
    score = normalized_score(image, placed, det_cfg.edge_offset_px,
                             NOISE_FLOOR_SIGMAS * max(noise_dn, 0.5))
    contrast = ring_contrast(image, placed, fid_cfg)
    edges = detected_edges_px(image, placed, det_cfg.edge_offset_px)
    aspect = edge_aspect_ratio(edges)
    curvature = peak_curvature(result.hessian, result.score)
    outer, inner = edge_sample_points(placed.edge_px, placed.inward, det_cfg.edge_offset_px)
    cov = centre_covariance(result.roi.image, outer - result.roi.origin_px,
                            inner - result.roi.origin_px, result.hessian, noise_dn,
                            det_cfg.presmooth_sigma_px)
    aspect_error = abs(aspect / predicted.aspect_ratio - 1.0)

    reasons = []
    if score < det_cfg.min_score:
        reasons.append(f"score {score:.3f} < {det_cfg.min_score:.3f}")
    if contrast.contrast < det_cfg.min_contrast:
        reasons.append(f"contrast {contrast.contrast:.3f} < {det_cfg.min_contrast:.3f}")
    if aspect_error > det_cfg.max_aspect_error:
        reasons.append(f"aspect error {aspect_error:.3f} > {det_cfg.max_aspect_error:.3f}")
    if curvature < det_cfg.min_peak_curvature:
        reasons.append(f"peak curvature {curvature:.3f} < {det_cfg.min_peak_curvature:.3f}")
    if at_window_edge:
        reasons.append("best match on the border of the search window")
    if not np.all(np.isfinite(cov)):
        reasons.append("the score has no peak (its curvature is not negative definite)")
    return Detection(
        found=not reasons, center_px=centre, predicted_center_px=predicted.center_px,
        offset_px=centre - predicted.center_px, score=score, contrast=contrast.contrast,
        contrast_dn=contrast.contrast_dn, aspect_ratio=aspect,
        predicted_aspect_ratio=predicted.aspect_ratio, peak_curvature=curvature, scale=scale,
        at_window_edge=at_window_edge,
        reasons=tuple(reasons), predicted_edges_px=predicted.edge_px, detected_edges_px=edges,
        cov_px2=cov, noise_dn=noise_dn,
    )
