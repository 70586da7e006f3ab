"""Metrics that reject false matches (paper §3.2): score, ring contrast, aspect ratio, peak.

Every metric is dimensionless and invariant to image gain, offset and polarity, so the
thresholds ``epec-tune`` finds on one set of images transfer to others:

- ``normalized_score``: eq. 3 divided by the spread of the sampled intensities per angular
  sector plus a noise floor (``score.normalized_scores``): 2 for a clean step on every edge
  point, under 1 for noise or texture; a face without its ring still scores about 1.2 from
  the sensor window's edge alone, which the contrast tells apart.
- ``ring_contrast``: ``min(|ring − face|, |ring − window|)`` of the median intensities of
  the annulus, the face just outside it and the sensor window inside it, divided by the
  standard deviation of all those samples (1.2-1.9 for rendered rings, near 0 for a face
  without its ring or for texture).
- ``edge_aspect_ratio`` of the detected edge points against the predicted template's.
- ``peak_curvature``: the sharpest curvature of the score peak relative to its height
  (1/px²), flat for blank or repetitive regions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from epec_ground.config import FiducialConfig
from epec_ground.fiducial.kernels import bilinear, median
from epec_ground.fiducial.score import edge_sample_points, noise_sigma_dn, ring_scores_grid
from epec_ground.fiducial.template import RingTemplate


@dataclass(frozen=True)
class RingContrast:
    """Median intensities of the three zones (DN) and the normalized contrast."""

    window_dn: float
    ring_dn: float
    face_dn: float
    contrast: float
    contrast_dn: float


def normalized_score(image: np.ndarray, template: RingTemplate, edge_offset_px: float,
                     noise_floor_dn: float) -> float:
    """Eq. 3 at the template's position, normalized by ``score.normalized_scores``."""
    outer, inner = edge_sample_points(template.edge_px, template.inward, edge_offset_px)
    return float(ring_scores_grid(image, outer, inner, _ZERO, _ZERO, noise_floor_dn)[0, 0])


_ZERO = np.zeros(1)


def local_noise_sigma_dn(image: np.ndarray, template: RingTemplate,
                         margin_px: float = 6.0) -> float:
    """Robust noise sigma (``score.noise_sigma_dn``) of the box around the template."""
    height, width = image.shape
    edges = template.edge_px.reshape(-1, 2)
    (x_min, y_min), (x_max, y_max) = edges.min(axis=0).tolist(), edges.max(axis=0).tolist()
    x0, y0 = max(math.floor(x_min - margin_px), 0), max(math.floor(y_min - margin_px), 0)
    x1 = min(math.ceil(x_max + margin_px), width - 1)
    y1 = min(math.ceil(y_max + margin_px), height - 1)
    crop = np.ascontiguousarray(image[y0:y1 + 1, x0:x1 + 1], dtype=np.float64)
    return float(noise_sigma_dn(crop)) if min(crop.shape) >= 3 else 0.0


def ring_contrast(image: np.ndarray, template: RingTemplate,
                  fiducial: FiducialConfig) -> RingContrast:
    """Annulus against face and window, polarity-free (paper §3.2 "inner/outer ring").

    Sampled on circles at 0.3, 0.5, 0.7 of the window radius, across the ring, and
    15-35 % of the way from the ring to the face's edge, placed along the lines from the
    template's centre through its inner and outer edge points (exact on the two edges, a
    sub-pixel approximation of the perspective between them: plenty for medians over
    zones a few pixels wide, and no further projection through the camera model)."""
    r_in, r_out, r_face = fiducial.inner_radius_m, fiducial.outer_radius_m, fiducial.face_radius_m
    fractions = np.array([0.3, 0.5, 0.7])[:, None, None]
    centre = template.center_px
    inner, outer = template.edge_px[0], template.edge_px[1]
    window = centre + fractions * (inner - centre)
    ring = inner + fractions * (outer - inner)
    beyond = (r_face - r_out) / (r_out - r_in) * (0.15 + 0.1 * np.arange(3))[:, None, None]
    face = outer + beyond * (outer - inner)
    pixels = np.stack([window, ring, face])                          # (3, 3, K, 2)
    values = bilinear(image, pixels[..., 0], pixels[..., 1]).reshape(3, -1)
    window_dn, ring_dn, face_dn = (float(median(zone)) for zone in values)
    contrast_dn = float(min(abs(ring_dn - face_dn), abs(ring_dn - window_dn)))
    spread = float(np.std(values))
    contrast = contrast_dn / spread if spread > 0 else 0.0
    return RingContrast(float(window_dn), float(ring_dn), float(face_dn), contrast, contrast_dn)


def detected_edges_px(image: np.ndarray, template: RingTemplate, edge_offset_px: float,
                      reach_px: float = 1.0, step_px: float = 0.25) -> np.ndarray:
    """Where each edge really is along its normal near the template: (2, K, 2).

    For every edge point the squared step of eq. 3 is sampled along the edge normal within
    ``±reach_px`` and its maximum refined by a parabola; used for overlays and the aspect
    ratio metric (never for the centre, which comes from the whole-template fit)."""
    along = np.arange(-reach_px, reach_px + step_px / 2, step_px)               # (T,)
    edges = template.edge_px.reshape(-1, 2)
    normal = template.inward.reshape(-1, 2)
    centres = edges[None] + along[:, None, None] * normal[None]                 # (T, N, 2)
    outer = centres - edge_offset_px * normal[None]
    inner = centres + edge_offset_px * normal[None]
    steps = (bilinear(image, outer[..., 0], outer[..., 1])
             - bilinear(image, inner[..., 0], inner[..., 1])) ** 2             # (T, N)
    best = np.clip(np.argmax(steps, axis=0), 1, len(along) - 2)
    columns = np.arange(steps.shape[1])
    left, mid, right = steps[best - 1, columns], steps[best, columns], steps[best + 1, columns]
    curvature = left - 2 * mid + right
    delta = np.where(curvature < 0, 0.5 * (left - right) / np.where(curvature < 0, curvature, -1),
                     0.0)
    t = along[best] + np.clip(delta, -0.5, 0.5) * step_px
    return (edges + t[:, None] * normal).reshape(template.edge_px.shape)


def peak_curvature(hessian: np.ndarray, score: float) -> float:
    """The smallest downward curvature of the score peak relative to its height (1/px²)."""
    if score <= 0:
        return 0.0
    (a, b), (_, c) = np.asarray(hessian, dtype=float).tolist()
    largest = 0.5 * (a + c) + math.hypot(0.5 * (a - c), b)      # its larger eigenvalue
    return max(-largest, 0.0) / score
