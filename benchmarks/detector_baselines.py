"""OpenCV baselines for the ring detector benchmark, each given the same predicted window.

Every baseline receives what EPEC's detector receives: the image, the camera model and the
kinematic (predicted) tool pose, from which it takes the predicted centre, the predicted
ring radii in pixels and the search window ``±w/2``. Each returns the ring centre (x, y) in
full-image pixels, or None when it finds nothing.

- ``ellipse_fit_centre``: Canny edges in the window, contours, ``cv2.fitEllipse`` on each;
  the ellipses closest in size to the predicted inner and outer circles, the centre the
  mean of the two centres (the "fit an ellipse to the edges" approach of paper §3.2).
- ``ncc_centre``: ``cv2.matchTemplate`` (TM_CCOEFF_NORMED) of a template *rendered at the
  predicted pose* (``render_ring_template``, a supersampled ray cast of the face, ring and
  window through the camera model, counted in the baseline's time) over the window, with
  parabolic sub-pixel refinement of the peak (paper §3.2 "standard intensity patch
  template correlation").
- ``match_template_alone``: only the ``cv2.matchTemplate`` call of ``ncc_centre``, on the
  same ±w/2 window with a template rendered beforehand (not timed): the speed reference.
"""

from __future__ import annotations

import cv2
import numpy as np

from epec_ground.config import FiducialConfig
from epec_ground.fiducial import ring_template


def _window(image: np.ndarray, centre_px: np.ndarray,
            half_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Crop ``image`` to a square of half-width ``half_px`` around ``centre_px``."""
    height, width = image.shape
    x0 = int(max(np.floor(centre_px[0]) - half_px, 0))
    y0 = int(max(np.floor(centre_px[1]) - half_px, 0))
    x1 = int(min(np.floor(centre_px[0]) + half_px + 1, width))
    y1 = int(min(np.floor(centre_px[1]) + half_px + 1, height))
    return image[y0:y1, x0:x1], np.array([x0, y0], dtype=float)


def _to_uint8(patch: np.ndarray) -> np.ndarray:
    lo, hi = np.percentile(patch, [0.5, 99.5])
    scaled = (patch.astype(np.float64) - lo) * (255.0 / max(hi - lo, 1e-9))
    return np.clip(scaled, 0, 255).astype(np.uint8)


def predicted_geometry(camera_model, rover_T_tool: np.ndarray, fiducial: FiducialConfig):
    """Predicted centre (2,), inner and outer mean radii (px) and outer semi-axes (px)."""
    tpl = ring_template(camera_model, rover_T_tool, fiducial, 64)
    radii = np.linalg.norm(tpl.edge_px - tpl.center_px, axis=-1).mean(axis=1)
    return tpl.center_px, radii


def ellipse_fit_centre(image: np.ndarray, camera_model, rover_T_tool: np.ndarray,
                       fiducial: FiducialConfig, window_px: int) -> np.ndarray | None:
    """Canny + ``cv2.fitEllipse`` on the ring's edge contours (see module doc)."""
    centre, radii = predicted_geometry(camera_model, rover_T_tool, fiducial)
    patch, origin = _window(image, centre, int(window_px // 2 + radii[1] + 4))
    gray = _to_uint8(patch)
    high, _ = cv2.threshold(cv2.GaussianBlur(gray, (5, 5), 1.0), 0, 255,
                            cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    edges = cv2.Canny(cv2.GaussianBlur(gray, (5, 5), 1.0), 0.5 * high, high)
    contours, _ = cv2.findContours(edges, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    best: list[tuple[float, np.ndarray] | None] = [None, None]
    for contour in contours:
        if len(contour) < 8:
            continue
        (cx, cy), (d1, d2), _ = cv2.fitEllipse(contour)
        mean_radius = 0.25 * (d1 + d2)
        ellipse_centre = np.array([cx, cy]) + origin
        if np.any(np.abs(ellipse_centre - centre) > window_px / 2):
            continue
        for which in (0, 1):
            misfit = abs(mean_radius / radii[which] - 1.0)
            if misfit < 0.25 and (best[which] is None or misfit < best[which][0]):
                best[which] = (misfit, ellipse_centre)
    found = [b[1] for b in best if b is not None]
    return np.mean(found, axis=0) if found else None


def render_ring_template(camera_model, rover_T_tool: np.ndarray, fiducial: FiducialConfig,
                         half_px: int, supersamples: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Ray-cast the face, ring and window at the predicted pose into a small patch.

    Returns the float32 patch and the image pixel of its top-left pixel. Levels follow the
    nominal photometry (window 0.45, ring 2.5, face 1 relative to the face)."""
    centre, _ = predicted_geometry(camera_model, rover_T_tool, fiducial)
    origin = np.floor(centre) - half_px
    side = 2 * half_px + 1
    offsets = (np.arange(supersamples) + 0.5) / supersamples - 0.5
    axis = (np.arange(side)[:, None] + offsets[None]).ravel()
    xs, ys = np.meshgrid(axis + origin[0], axis + origin[1])
    origins, dirs = camera_model.unproject(np.stack([xs.ravel(), ys.ravel()], axis=1))
    normal, point = rover_T_tool[:3, 2], rover_T_tool[:3, 3]
    along = ((point - origins) @ normal) / (dirs @ normal)
    hits = origins + dirs * along[:, None] - point
    local = hits @ rover_T_tool[:3, :3]
    radius = np.hypot(local[:, 0], local[:, 1])
    level = np.where(radius < fiducial.inner_radius_m, 0.45,
                     np.where(radius < fiducial.outer_radius_m, 2.5, 1.0))
    patch = level.reshape(side, supersamples, side, supersamples).mean(axis=(1, 3))
    return patch.astype(np.float32), origin


def _parabola(left: float, mid: float, right: float) -> float:
    curvature = left - 2 * mid + right
    return float(np.clip(0.5 * (left - right) / curvature, -0.5, 0.5)) if curvature < 0 else 0.0


def ncc_centre(image: np.ndarray, camera_model, rover_T_tool: np.ndarray,
               fiducial: FiducialConfig, window_px: int) -> np.ndarray | None:
    """TM_CCOEFF_NORMED of a template rendered at the predicted pose (see module doc)."""
    centre, radii = predicted_geometry(camera_model, rover_T_tool, fiducial)
    half = int(np.ceil(radii[1] + 3))
    template, template_origin = render_ring_template(camera_model, rover_T_tool, fiducial, half)
    patch, origin = _window(image, centre, half + window_px // 2)
    if patch.shape[0] <= template.shape[0] or patch.shape[1] <= template.shape[1]:
        return None
    scores = cv2.matchTemplate(patch.astype(np.float32), template, cv2.TM_CCOEFF_NORMED)
    row, col = np.unravel_index(np.argmax(scores), scores.shape)
    dx = _parabola(*scores[row, col - 1:col + 2]) if 0 < col < scores.shape[1] - 1 else 0.0
    dy = _parabola(*scores[row - 1:row + 2, col]) if 0 < row < scores.shape[0] - 1 else 0.0
    match_origin = origin + np.array([col + dx, row + dy])
    return centre + (match_origin - template_origin)


_TEMPLATES: dict = {}


def match_template_alone(image: np.ndarray, camera_model, rover_T_tool: np.ndarray,
                         fiducial: FiducialConfig, window_px: int) -> np.ndarray:
    """``cv2.matchTemplate`` (TM_CCOEFF_NORMED) over the window: the call alone. The
    template is rendered before the timed call (cached per pose) and the window cut out."""
    key = id(rover_T_tool)
    if key not in _TEMPLATES:
        centre, radii = predicted_geometry(camera_model, rover_T_tool, fiducial)
        half = int(np.ceil(radii[1] + 3))
        template, _ = render_ring_template(camera_model, rover_T_tool, fiducial, half)
        patch, _ = _window(image, centre, half + window_px // 2)
        _TEMPLATES.clear()
        _TEMPLATES[key] = (patch.astype(np.float32), template)
    patch, template = _TEMPLATES[key]
    return cv2.matchTemplate(patch, template, cv2.TM_CCOEFF_NORMED)
