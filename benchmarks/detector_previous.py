"""The ring detector as it was before issue 14 (commit 1673077), kept for the side-by-side
comparison in ``benchmarks/bench_detector.py`` (accuracy and time per eye), not in the package.

Coarse-to-fine search of eq. 3, the template re-projected at the detected centre through
the camera model, a 1-D range search (five ranges, a parabola), and the sub-pixel
quadratic-stencil refinement of the raw eq. 3 score. Only the centre is returned; the
search itself (``fiducial.search``, unchanged) is shared with the package.
"""

from __future__ import annotations

import numpy as np

from epec_ground.fiducial.detect import search_arguments
from epec_ground.fiducial.kernels import bilinear
from epec_ground.fiducial.score import edge_sample_points
from epec_ground.fiducial.search import Roi, search_offset
from epec_ground.fiducial.template import RingTemplate, ring_template


def _pose_at_pixel(template: RingTemplate, rover_T_tool: np.ndarray, pixel: np.ndarray,
                   range_delta_m: float) -> np.ndarray:
    jac = template.center_jacobian
    move = jac.T @ np.linalg.solve(jac @ jac.T, np.asarray(pixel, float) - template.center_px)
    pose = np.array(rover_T_tool, dtype=float)
    pose[:3, 3] += move + range_delta_m * template.view_direction
    return pose


def _range_search(roi: Roi, template: RingTemplate, edge_offset_px: float,
                  fraction: float) -> float:
    deltas = fraction * template.range_m * np.array([-1.0, -0.5, 0.0, 0.5, 1.0])
    moved = [template.moved_along_ray(delta) for delta in deltas]
    samples = [edge_sample_points(m.edge_px, m.inward, edge_offset_px) for m in moved]
    outer = np.stack([o for o, _ in samples]) - roi.origin_px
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


def previous_centre(image: np.ndarray, camera_model, rover_T_tool: np.ndarray,
                    config) -> np.ndarray:
    """The previous detector's ring centre (x, y) in ``image`` (see module doc)."""
    det_cfg, fid_cfg = config.detector, config.fiducial
    image = np.asarray(image)
    predicted = ring_template(camera_model, rover_T_tool, fid_cfg, det_cfg.points_per_circle)
    search = search_arguments(det_cfg)
    result = search_offset(image, predicted, search)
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
        result = search_offset(image, template, search, start_px=start, roi=result.roi)
        centre = template.center_px + result.offset_px
    return centre
