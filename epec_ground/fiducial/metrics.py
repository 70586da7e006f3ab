"""Metrics that reject false matches (paper §3.2): score, ring contrast, aspect ratio, peak.

Every metric is dimensionless and invariant to image gain, offset and polarity, so the
thresholds ``epec-tune`` finds on one set of images transfer to others. The score and the
contrast are also invariant to a gain that differs between angular sectors of the ring
(the illumination model: a shadow line or a glare lobe across the ring):

- ``normalized_score``: eq. 3 made coherent over each circle, every sample divided by its
  sector's spread plus a noise floor (``score.normalized_scores`` with a gain per sector):
  2 for a clean step on every edge point, under 1 for noise or texture (real terrain: at
  most 0.50 on 1,800 grid predictions); a face without its ring still scores about 1.2
  from the sensor window's edge alone, which the contrast tells apart.
- ``ring_contrast``: per angular sector, ``min(ring − face, ring − window)`` of the median
  intensities of the annulus, the face just outside it and the sensor window inside it
  (each difference signed by its median over the sectors), divided by the standard
  deviation of the sector's samples; the median over the sectors (1.4-1.8 for rendered
  rings, lit or half in a hard shadow; near 0 for a face without its ring).
- ``edge_aspect_ratio`` of the detected edge points against the predicted template's.
- ``peak_curvature``: the sharpest curvature of the score peak relative to its height
  (1/px²), flat for blank or repetitive regions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from epec_ground.config import FiducialConfig
from epec_ground.fiducial.kernels import (
    bilinear,
    contrast_samples,
    direct_window,
    edge_score,
    sector_contrast,
    sector_gain_score,
)
from epec_ground.fiducial.score import (
    edge_sample_points,
    sector_count,
)
from epec_ground.fiducial.template import RingTemplate

#: Angular sectors of ``ring_contrast``'s illumination model (a divisor of K is used).
CONTRAST_SECTORS = 16
#: ``ring_contrast``'s circles, as fractions of the way across each zone.
CONTRAST_FRACTIONS = np.array([0.3, 0.5, 0.7])
CONTRAST_FRACTIONS.flags.writeable = False
#: The box whose robust noise sigma a detection takes (``kernels.box_noise_sigma_dn``, in
#: ``detect._measure``): the template's edges grown by this (px).
NOISE_MARGIN_PX = 6.0


def aspect_error(aspect_ratio, predicted_aspect_ratio):
    """The aspect metric: ``|aspect / predicted - 1|``, the relative difference of the
    detected edges' aspect ratio (``kernels.edge_aspect_ratio``) from the predicted
    template's (dimensionless, 0 for the predicted shape). The one formula of the detector,
    the sanity check and the tuning."""
    return abs(aspect_ratio / predicted_aspect_ratio - 1.0)


@lru_cache(maxsize=8)
def contrast_beyond(fiducial: FiducialConfig) -> np.ndarray:
    """``ring_contrast``'s face circles beyond the outer edge, in ring widths: 15, 25 and
    35 % of the way from the ring to the face's edge (read-only)."""
    ratio = (fiducial.face_radius_m - fiducial.outer_radius_m) / \
        (fiducial.outer_radius_m - fiducial.inner_radius_m)
    beyond = ratio * (0.15 + 0.1 * np.arange(3))
    beyond.flags.writeable = False
    return beyond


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
    """Eq. 3 at the template's position, normalized as ``score.normalized_scores`` but with
    the illumination modelled as a gain per angular sector (``score.sector_count``).

    Every sample is divided by its sector's gain ``g_s``, the RMS deviation of the sector's
    samples about their mean with the noise floor in quadrature
    (``g_s² = Σ_sector (I - mean)² / n + σ_f²``), so the denominator of
    ``normalized_scores`` becomes the sample count and::

        Σ_circles (Σ_p d_p / g_s(p))² / K  /  4K

    Under an even illumination every ``g_s`` is the same and this is exactly
    ``normalized_scores``; under a shadow over half the ring the shadowed steps count as
    much as the lit ones (with one gain, a hard shadow of 0.12 over half the ring cut the
    score to 0.6 of the lit ring's, under the threshold). Steps of alternating sign (a
    straight unrelated edge) still cancel in the circle's sum, and noise or texture, whose
    steps have no common sign, stays near 0."""
    count = template.edge_px.shape[1]
    if direct_window(image):                    # the detection's window: one compiled call
        return float(edge_score(image, template.edge_px.reshape(-1, 2),
                                template.inward.reshape(-1, 2), float(edge_offset_px), count,
                                sector_count(count), float(noise_floor_dn)))
    outer, inner = edge_sample_points(template.edge_px, template.inward, edge_offset_px)
    both = np.concatenate([outer, inner])
    values = bilinear(image, both[:, 0], both[:, 1])
    return float(sector_gain_score(values[:2 * count], values[2 * count:], count,
                                   sector_count(count), noise_floor_dn))


def ring_contrast(image: np.ndarray, template: RingTemplate,
                  fiducial: FiducialConfig) -> RingContrast:
    """Annulus against face and window, polarity-free, per angular sector (paper §3.2
    "inner/outer ring").

    Sampled on circles at 0.3, 0.5, 0.7 of the window radius, across the ring, and
    15-35 % of the way from the ring to the face's edge, placed along the lines from the
    template's centre through its inner and outer edge points (exact on the two edges, a
    sub-pixel approximation of the perspective between them: plenty for medians over
    zones a few pixels wide, and no further projection through the camera model).

    The illumination is modelled as a gain and offset per angular sector
    (``CONTRAST_SECTORS``): in every sector the ring's median against the face's and the
    window's, the smaller of the two, divided by the spread of the sector's samples; the
    contrast is the median over the sectors. A shadow line or a glare lobe across the ring
    changes the gain between sectors, which cancels, and corrupts only the few sectors it
    crosses (with one gain for the whole ring, a hard shadow over half of it made the
    spread the shadow's step and the contrast 0.22 instead of 1.4-1.8). The differences
    are signed by their median over the sectors (ring brighter or darker than the face,
    and than the window, all the way round), so texture, whose sectors differ at random,
    stays near 0."""
    if direct_window(image):
        count = template.edge_px.shape[1]
        values = contrast_samples(image, template.center_px, template.edge_px,
                                  CONTRAST_FRACTIONS, contrast_beyond(fiducial))
        return RingContrast(*(float(v) for v in sector_contrast(
            values, sector_count(count, CONTRAST_SECTORS))))
    fractions = CONTRAST_FRACTIONS[:, None, None]
    centre = template.center_px
    inner, outer = template.edge_px[0], template.edge_px[1]
    window = centre + fractions * (inner - centre)
    ring = inner + fractions * (outer - inner)
    beyond = contrast_beyond(fiducial)[:, None, None]
    face = outer + beyond * (outer - inner)
    pixels = np.stack([window, ring, face])                          # (3, 3, K, 2)
    values = bilinear(image, pixels[..., 0], pixels[..., 1])         # (zone, fraction, K)
    count = values.shape[2]
    sectors = sector_count(count, CONTRAST_SECTORS)
    window_dn, ring_dn, face_dn, contrast, contrast_dn = sector_contrast(values, sectors)
    return RingContrast(float(window_dn), float(ring_dn), float(face_dn), float(contrast),
                        float(contrast_dn))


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
