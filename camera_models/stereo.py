"""Stereo triangulation: the point of closest approach of two rays and the ray gap (paper
§3.3, eq. 4).

Eq. 4 asks for the distances ``d_a``, ``d_b`` along the rays with
``d_a r_a - d_b r_b + b = 0`` for the baseline ``b = o_a - o_b``; two measured rays do not
meet exactly, so the least-squares distances are used: those of the closest points
``p_a = o_a + d_a r_a`` and ``p_b = o_b + d_b r_b``. The triangulated point is their
midpoint and the ray gap their distance ``|p_a - p_b|``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ._base import CameraModelError

#: Rays closer to parallel than this (radians) have no usable intersection by default.
MIN_RAY_ANGLE_RAD = 1e-9


def triangulate(
    origin_a: Any,
    dir_a: Any,
    origin_b: Any,
    dir_b: Any,
    *,
    min_angle_rad: float = MIN_RAY_ANGLE_RAD,
    return_valid: bool = False,
):
    """Closest point of two rays (eq. 4) and the ray gap, vectorized.

    Parameters
    ----------
    origin_a, dir_a, origin_b, dir_b : (..., 3) array_like
        Ray origins (metres) and directions (any non-zero length) of the two eyes; leading
        dimensions broadcast, e.g. (3,) origins with (N, 3) directions.
    min_angle_rad : float
        Rays meeting at a smaller angle count as parallel.
    return_valid : bool
        Also return the boolean mask of rows with a usable point.

    Returns
    -------
    points_m : (..., 3)
        Midpoint of the two closest points.
    gap_m : (...)
        Distance between the closest points (the ray gap).
    valid : (...) bool, only if ``return_valid``.

    Flagged rows (``valid`` False; never a silent wrong number):

    - near-parallel rays (angle < ``min_angle_rad``), zero-length or non-finite directions:
      NaN point, ``inf`` gap (there is no closest point);
    - rays whose closest approach lies behind either origin (negative distance along a
      ray: the rays diverge): NaN point, the gap as computed (it is still the true
      distance between the rays).

    References
    ----------
    Bajracharya et al. 2007, §3.3, eq. 4 (the midpoint of the closest points) and the ray
    gap check of §3.3.

    Examples
    --------
    Two eyes 0.2 m apart, both looking at the point (2, 0.1, 0) m:

    >>> from camera_models import triangulate
    >>> points_m, gap_m = triangulate([0, 0, 0], [1, 0.05, 0], [0, 0.2, 0], [1, -0.05, 0])
    >>> points_m.round(6).tolist(), bool(gap_m < 1e-12)
    ([2.0, 0.1, 0.0], True)
    """
    try:
        o_a, r_a, o_b, r_b = np.broadcast_arrays(
            *(np.asarray(x, dtype=np.float64) for x in (origin_a, dir_a, origin_b, dir_b))
        )
    except ValueError as err:
        raise CameraModelError(f"triangulate: ray arrays do not broadcast: {err}") from err
    if o_a.shape[-1:] != (3,):
        raise CameraModelError(f"triangulate: expected (..., 3) arrays, got {o_a.shape}")

    w0 = o_a - o_b
    aa = np.einsum("...i,...i->...", r_a, r_a)
    ab = np.einsum("...i,...i->...", r_a, r_b)
    bb = np.einsum("...i,...i->...", r_b, r_b)
    aw = np.einsum("...i,...i->...", r_a, w0)
    bw = np.einsum("...i,...i->...", r_b, w0)
    denom = aa * bb - ab * ab
    with np.errstate(divide="ignore", invalid="ignore"):
        sin2 = denom / (aa * bb)
        parallel = ~(sin2 > np.sin(min_angle_rad) ** 2)
        dist_a = (ab * bw - bb * aw) / denom
        dist_b = (aa * bw - ab * aw) / denom
    closest_a = o_a + dist_a[..., None] * r_a
    closest_b = o_b + dist_b[..., None] * r_b
    points_m = 0.5 * (closest_a + closest_b)
    gap_m = np.linalg.norm(closest_a - closest_b, axis=-1)

    behind = ~parallel & ~((dist_a > 0) & (dist_b > 0))
    points_m[parallel | behind] = np.nan
    gap_m = np.where(parallel, np.inf, gap_m)
    if return_valid:
        return points_m, gap_m, ~(parallel | behind)
    return points_m, gap_m


def triangulate_pixels(left_model, right_model, left_px, right_px, **options):
    """The point seen at ``left_px`` by ``left_model`` and at ``right_px`` by
    ``right_model`` (paper §3.3): both pixels unprojected (any model with ``unproject``),
    their rays triangulated by eq. 4. ``options`` and the returns are ``triangulate``'s:
    points (..., 3) and ray gaps (...), metres."""
    origin_l, dir_l = left_model.unproject(left_px)
    origin_r, dir_r = right_model.unproject(right_px)
    return triangulate(origin_l, dir_l, origin_r, dir_r, **options)
