"""CAHV: the linear (pinhole) camera model of Yakimovsky & Cunningham (1978), as in JPL's
cmod_cahv.c.

A point P projects to ``x = (P-C).H / (P-C).A``, ``y = (P-C).V / (P-C).A``; the range is
``(P-C).A``, the distance of P in front of the image plane along A.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._base import CameraModel, cross_rows, invalidate


def linear_ray(
    pixels: np.ndarray, a: np.ndarray, h: np.ndarray, v: np.ndarray, jacobian: bool
) -> tuple[np.ndarray, np.ndarray | None]:
    """The CAHV ray through each pixel (cmod_cahv_2d_to_3d), and its partials.

    The ray is ``(V - y A) x (H - x A)``, normalised and flipped to point forward when
    ``(V x H).A < 0``.

    Returns
    -------
    direction : (N, 3) unit
    d_direction_d_pixel : (N, 3, 2) or None
    """
    x, y = pixels[:, 0:1], pixels[:, 1:2]
    f = v - y * a
    g = h - x * a
    rr = cross_rows(f, g)
    mag = np.sqrt(np.einsum("ij,ij->i", rr, rr))
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_mag = 1.0 / mag
    sgn = 1.0 if float(np.cross(v, h) @ a) >= 0 else -1.0
    direction = (sgn * inv_mag)[:, None] * rr
    if not jacobian:
        return direction, None
    # (I - r r^T) t = t - r (r.t)
    t_x = cross_rows(f, a)
    t_y = cross_rows(g, a)
    w_x = t_x - direction * np.einsum("ij,ij->i", direction, t_x)[:, None]
    w_y = t_y - direction * np.einsum("ij,ij->i", direction, t_y)[:, None]
    d_dir = np.empty((pixels.shape[0], 3, 2))
    d_dir[:, :, 0] = (-sgn * inv_mag)[:, None] * w_x
    d_dir[:, :, 1] = (sgn * inv_mag)[:, None] * w_y
    return direction, d_dir


def linear_project(
    p_c: np.ndarray, a: np.ndarray, h: np.ndarray, v: np.ndarray, jacobian: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Project camera-relative vectors ``p_c`` (N,3) through A, H, V.

    Returns pixels (N,2), alpha = p_c.A (N,), and d(pixel)/d(p_c) (N,2,3) or None. Rows
    with alpha <= 0 (on or behind the image plane) get NaN pixels and partials.
    """
    alpha = p_c @ a
    beta = p_c @ h
    gamma = p_c @ v
    behind = ~(alpha > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_alpha = 1.0 / alpha
        pixels = np.empty((p_c.shape[0], 2))
        pixels[:, 0] = beta * inv_alpha
        pixels[:, 1] = gamma * inv_alpha
        d_pixel = None
        if jacobian:
            d_pixel = np.empty((p_c.shape[0], 2, 3))
            d_pixel[:, 0, :] = (h - pixels[:, 0:1] * a) * inv_alpha[:, None]
            d_pixel[:, 1, :] = (v - pixels[:, 1:2] * a) * inv_alpha[:, None]
    invalidate(behind, pixels, d_pixel)
    return pixels, alpha, d_pixel


@dataclass(frozen=True, eq=False, repr=False, kw_only=True)
class CAHV(CameraModel):
    """The linear JPL camera model (cmod_cahv).

    Parameters
    ----------
    c : (3,) camera centre, metres;  a : (3,) unit axis;  h, v : (3,) pixel-scaled vectors.

    Undefined results
    -----------------
    ``project``: a point on or behind the image plane (``(P-C).A <= 0``) cannot be imaged;
    its pixel (and partials) are NaN, its range is returned as computed (<= 0), so the
    caller can tell "behind" from a NaN input. ``unproject`` has a ray for every finite
    pixel.
    """

    kind = "CAHV"

    def _project_kernel(self, points: np.ndarray, jacobian: bool) -> tuple:
        return linear_project(points - self.c, self.a, self.h, self.v, jacobian)

    def _unproject_kernel(self, pixels: np.ndarray, jacobian: bool) -> tuple:
        direction, d_dir = linear_ray(pixels, self.a, self.h, self.v, jacobian)
        origins = np.broadcast_to(self.c, direction.shape).copy()
        d_origin = np.zeros((pixels.shape[0], 3, 2)) if jacobian else None
        return origins, direction, d_origin, d_dir
