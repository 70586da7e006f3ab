"""Stereo triangulation: the point of closest approach of two rays and the ray gap (paper
§3.3, eq. 4).

Eq. 4 asks for the distances ``d_a``, ``d_b`` along the rays with
``d_a r_a - d_b r_b + b = 0`` for the baseline ``b = o_a - o_b``; two measured rays do not
meet exactly, so the least-squares distances are used: those of the closest points
``p_a = o_a + d_a r_a`` and ``p_b = o_b + d_b r_b``. The triangulated point is their
midpoint and the ray gap their distance ``|p_a - p_b|``.
"""

from __future__ import annotations

from dataclasses import dataclass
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


def triangulate_pixels(left_model, right_model, left_px, right_px, *, jacobian=False,
                       **options):
    """The point seen at ``left_px`` by ``left_model`` and at ``right_px`` by
    ``right_model`` (paper §3.3): both pixels unprojected (any model with ``unproject``),
    their rays triangulated by eq. 4. ``options`` and the returns are ``triangulate``'s:
    points (..., 3) and ray gaps (...), metres. The one home of "stereo pixels -> point".

    ``jacobian=True`` (pixels (N, 2); ``options`` not taken): a
    :class:`PixelTriangulation` instead, the points with their signed ray gaps and both
    derivatives with respect to each eye's pixel (``unproject``'s Jacobians chained through
    :func:`triangulation_jacobian`).
    """
    if jacobian:
        if options:
            raise CameraModelError(f"triangulate_pixels: jacobian=True takes no options, "
                                   f"got {sorted(options)}")
        return _pixel_jacobian(left_model, right_model, left_px, right_px)
    origin_l, dir_l = left_model.unproject(left_px)
    origin_r, dir_r = right_model.unproject(right_px)
    return triangulate(origin_l, dir_l, origin_r, dir_r, **options)


@dataclass(frozen=True)
class Triangulation:
    """Closest-point triangulation of two rays with its derivatives.

    ``d_point`` (N, 3, 12) and ``d_gap`` (N, 12) are with respect to the stacked ray
    parameters ``[origin_a, dir_a, origin_b, dir_b]``; ``gap_signed_m`` is the gap along the
    common normal ``n = dir_a x dir_b / |.|`` (its absolute value is the ray gap). Rows
    without a usable point (``valid`` False, see :func:`triangulate`) are NaN.
    """

    point_m: np.ndarray
    gap_signed_m: np.ndarray
    d_point: np.ndarray
    d_gap: np.ndarray
    valid: np.ndarray


def triangulation_jacobian(origin_a, dir_a, origin_b, dir_b) -> Triangulation:
    """The triangulated point (eq. 4, :func:`triangulate`) and its exact Jacobian,
    vectorized over (N,) ray pairs.

    The distances ``d_a``, ``d_b`` along the rays solve the normal equations
    ``F = [r_a . g, r_b . g] = 0`` with ``g = o_a - o_b + d_a r_a - d_b r_b`` (the gap
    vector). By the implicit function theorem ``dd/dx = -M^-1 dF/dx`` with
    ``M = dF/dd = [[r_a.r_a, -r_a.r_b], [r_a.r_b, -r_b.r_b]]``; the point is
    ``(o_a + d_a r_a + o_b + d_b r_b) / 2`` and the signed gap ``n . g``, whose derivative
    is ``n . dg`` (``dn`` is normal to ``n``, and ``g`` is parallel to it). The distances
    come back from the triangulated midpoint: ``d_a = r_a . (p - o_a) / r_a . r_a``.
    """
    o_a, r_a, o_b, r_b = (np.atleast_2d(np.asarray(x, dtype=float))
                          for x in (origin_a, dir_a, origin_b, dir_b))
    o_a, r_a, o_b, r_b = np.broadcast_arrays(o_a, r_a, o_b, r_b)
    point, _gap, valid = triangulate(o_a, r_a, o_b, r_b, return_valid=True)
    if np.all(valid):
        return _ray_jacobian(o_a, r_a, o_b, r_b, point, valid)
    n = len(valid)
    part = _ray_jacobian(o_a[valid], r_a[valid], o_b[valid], r_b[valid], point[valid],
                         valid[valid])
    out = [np.full((n,) + np.shape(v)[1:], np.nan) for v in
           (part.point_m, part.gap_signed_m, part.d_point, part.d_gap)]
    for full, rows in zip(out, (part.point_m, part.gap_signed_m, part.d_point, part.d_gap)):
        full[valid] = rows
    return Triangulation(*out, valid=valid)


def _ray_jacobian(o_a, r_a, o_b, r_b, point, valid) -> Triangulation:
    """:func:`triangulation_jacobian` of (N,) ray pairs that all meet."""
    dot = lambda x, y: np.einsum("ni,ni->n", x, y)  # noqa: E731
    aa, ab, bb = dot(r_a, r_a), dot(r_a, r_b), dot(r_b, r_b)
    d_a = dot(r_a, point - o_a) / aa
    d_b = dot(r_b, point - o_b) / bb
    g = o_a - o_b + d_a[:, None] * r_a - d_b[:, None] * r_b
    n = len(d_a)
    eye = np.broadcast_to(np.eye(3), (n, 3, 3))
    # dF/dx, x = [o_a, r_a, o_b, r_b]: (N, 2, 12)
    d_f = np.zeros((n, 2, 12))
    d_f[:, 0, 0:3], d_f[:, 1, 0:3] = r_a, r_b
    d_f[:, 0, 6:9], d_f[:, 1, 6:9] = -r_a, -r_b
    d_f[:, 0, 3:6] = g + d_a[:, None] * r_a
    d_f[:, 1, 3:6] = d_a[:, None] * r_b
    d_f[:, 0, 9:12] = -d_b[:, None] * r_a
    d_f[:, 1, 9:12] = g - d_b[:, None] * r_b
    m = np.stack([np.stack([aa, -ab], -1), np.stack([ab, -bb], -1)], -2)
    d_dist = -np.linalg.solve(m, d_f)                      # (N, 2, 12)
    # d(closest_a), d(closest_b): (N, 3, 12)
    d_pa = np.zeros((n, 3, 12))
    d_pa[:, :, 0:3] = eye
    d_pa[:, :, 3:6] = d_a[:, None, None] * eye
    d_pa += r_a[:, :, None] * d_dist[:, None, 0, :]
    d_pb = np.zeros((n, 3, 12))
    d_pb[:, :, 6:9] = eye
    d_pb[:, :, 9:12] = d_b[:, None, None] * eye
    d_pb += r_b[:, :, None] * d_dist[:, None, 1, :]
    normal = np.cross(r_a, r_b)
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    return Triangulation(point_m=point, gap_signed_m=dot(normal, g),
                         d_point=0.5 * (d_pa + d_pb),
                         d_gap=np.einsum("ni,nij->nj", normal, d_pa - d_pb), valid=valid)


@dataclass(frozen=True)
class PixelTriangulation:
    """:func:`triangulate_pixels` with ``jacobian=True``: points (N, 3), signed ray gaps
    (N,) (along ``dir_left x dir_right``), their derivatives with respect to each eye's
    pixel, d point / d pixel (N, 3, 2) and d signed gap / d pixel (N, 2), and ``valid``
    (N,) (False rows are NaN)."""

    point_m: np.ndarray
    gap_signed_m: np.ndarray
    d_point_d_left_px: np.ndarray
    d_point_d_right_px: np.ndarray
    d_gap_d_left_px: np.ndarray
    d_gap_d_right_px: np.ndarray
    valid: np.ndarray


def _pixel_jacobian(left_model, right_model, left_px, right_px) -> PixelTriangulation:
    o_l, d_l, do_l, dd_l = left_model.unproject(np.reshape(left_px, (-1, 2)), jacobian=True)
    o_r, d_r, do_r, dd_r = right_model.unproject(np.reshape(right_px, (-1, 2)),
                                                 jacobian=True)
    tri = triangulation_jacobian(o_l, d_l, o_r, d_r)
    ray_l = np.concatenate([do_l, dd_l], axis=-2)          # (N, 6, 2)
    ray_r = np.concatenate([do_r, dd_r], axis=-2)
    return PixelTriangulation(
        tri.point_m, tri.gap_signed_m, tri.d_point[:, :, 0:6] @ ray_l,
        tri.d_point[:, :, 6:12] @ ray_r, (tri.d_gap[:, None, 0:6] @ ray_l)[:, 0],
        (tri.d_gap[:, None, 6:12] @ ray_r)[:, 0], tri.valid)
