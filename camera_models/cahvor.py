"""CAHVOR: CAHV plus radial lens distortion about the optical axis O (Gennery 2001), as in
JPL's cmod_cahvor.c.

For a camera-relative point ``p = P - C``: ``omega = p.O``, ``lambda = p - omega O`` (the
component off the optical axis), ``tau = |lambda|^2 / omega^2`` and
``mu = R0 + R1 tau + R2 tau^2``. The distorted point ``p' = p + mu lambda`` is then
projected through C, A, H, V as in CAHV.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._base import EPSILON, CameraModel, invalidate, rowdot
from .cahv import linear_project, linear_ray

#: cmod_cahvor_2d_to_3d: Newton's method on u, at most this many steps...
MAX_ITERATIONS = 20
#: ... until the step is below this.
CONVERGENCE = 1e-8


def radial_fold_limit(r: np.ndarray) -> float:
    """Where the radial distortion folds over: the smallest t > 0 with
    d/dt [(1 + R0) t + R1 t^3 + R2 t^5] = 0 (t = tan of the field angle for CAHVOR, chi for
    CAHVORE); ``inf`` when the image radius grows for every t.

    Beyond it the model maps a larger field angle to a smaller image radius, the same pixel
    as a nearer angle: there the model has no physical meaning, and cmod's inverse (Newton
    on this polynomial) cannot reach it ("distortion is too negative").
    """
    k1, k3, k5 = 1.0 + r[0], 3.0 * r[1], 5.0 * r[2]  # derivative: k5 s^2 + k3 s + k1, s = t^2
    if k1 <= 0:
        return 0.0
    roots = np.roots([k5, k3, k1]) if k5 != 0 else np.roots([k3, k1]) if k3 != 0 else []
    positive = [x.real for x in np.atleast_1d(roots) if abs(x.imag) < 1e-12 and x.real > 0]
    return float(np.sqrt(min(positive))) if positive else float("inf")


def distortion_partial(
    lam: np.ndarray, omega: np.ndarray, tau: np.ndarray, mu: np.ndarray, o: np.ndarray,
    r: np.ndarray,
) -> np.ndarray:
    """d(p')/d(p) = I + mu (I - O O^T) + (dmu/dtau) lambda (dtau/dp)^T, (N,3,3).

    ``dtau/dp = (2/omega^2) (I - O O^T) lambda - (2 tau / omega) O`` (cmod's dppdp/drpdr).
    """
    dldp = np.eye(3) - np.outer(o, o)
    dmu_dtau = r[1] + 2.0 * r[2] * tau
    lam_dldp = lam @ dldp
    dtau_dp = (2.0 / omega**2)[:, None] * lam_dldp - (2.0 * tau / omega)[:, None] * o
    jac = (dmu_dtau[:, None, None] * lam[:, :, None]) * dtau_dp[:, None, :]
    jac += mu[:, None, None] * dldp
    jac += np.eye(3)
    return jac


def radial_project(
    p_c: np.ndarray, a, h, v, o, r, jacobian: bool, fold_limit: float = np.inf
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """CAHVOR projection of camera-relative vectors (cmod_cahvor_3d_to_2d); NaN behind the
    lens (omega <= 0), behind the image plane, or beyond ``fold_limit`` (in tan of the field
    angle)."""
    omega = p_c @ o
    lam = p_c - omega[:, None] * o
    with np.errstate(divide="ignore", invalid="ignore"):
        tau = rowdot(lam, lam) / (omega * omega)
    mu = r[0] + (r[1] * tau) + (r[2] * tau * tau)
    pp_c = p_c + mu[:, None] * lam
    pixels, alpha, d_pixel_d_pp = linear_project(pp_c, a, h, v, jacobian)
    d_pixel = None
    if jacobian:
        with np.errstate(divide="ignore", invalid="ignore"):
            dppdp = distortion_partial(lam, omega, tau, mu, o, r)
        d_pixel = d_pixel_d_pp @ dppdp
    invalidate(~(omega > 0) | ~(tau < fold_limit**2), pixels, d_pixel)
    return pixels, alpha, d_pixel


@dataclass(frozen=True, eq=False, repr=False, kw_only=True)
class CAHVOR(CameraModel):
    """The JPL camera model with radial distortion (cmod_cahvor).

    Parameters
    ----------
    c, a, h, v : as CAHV;  o : (3,) unit optical axis;  r : (3,) radial terms R0, R1, R2.

    Undefined results
    -----------------
    ``project``: a point on or behind the image plane (``(P-C).A <= 0``), behind the lens
    (``(P-C).O <= 0``) or beyond the fold of the distortion polynomial (field angle with
    ``tan >= fold_limit``, see :func:`radial_fold_limit`) gets NaN pixels and partials
    (range as computed).
    ``unproject``: where cmod's Newton iteration on the distortion polynomial fails, because
    its derivative is not positive ("distortion is too negative", far outside the image) or
    it has not converged in 20 steps, or where its solution lies beyond the fold, the
    direction and partials are NaN.

    ``d_direction_d_pixel`` is cmod's: it neglects the renormalisation of the distorted
    ray, so with strong distortion it differs from the exact derivative by about a percent
    of its size (MER Navcam); the oracle (cmod, approx = 0) has the same values.
    """

    o: np.ndarray
    r: np.ndarray

    kind = "CAHVOR"
    VECTOR_NAMES = ("c", "a", "h", "v", "o", "r")
    DIRECTION_NAMES = ("a", "h", "v", "o")

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "fold_limit", radial_fold_limit(self.r))

    def _project_kernel(self, points: np.ndarray, jacobian: bool) -> tuple:
        return radial_project(
            points - self.c, self.a, self.h, self.v, self.o, self.r, jacobian, self.fold_limit
        )

    def _unproject_kernel(self, pixels: np.ndarray, jacobian: bool) -> tuple:
        o, r = self.o, self.r
        rr, d_rr = linear_ray(pixels, self.a, self.h, self.v, jacobian)

        # Remove the radial distortion: solve k5 u^5 + k3 u^3 + k1 u = 1 for u by Newton.
        omega = rr @ o
        lam = rr - omega[:, None] * o
        with np.errstate(divide="ignore", invalid="ignore"):
            tau = rowdot(lam, lam) / (omega * omega)
        k1 = 1.0 + r[0]
        k3 = r[1] * tau
        k5 = r[2] * tau * tau
        u = 1.0 - (r[0] + k3 + k5)
        failed = ~np.isfinite(u)
        active = np.flatnonzero(~failed)
        for _ in range(MAX_ITERATIONS):
            if active.size == 0:
                break
            ua, k3a, k5a = u[active], k3[active], k5[active]
            u_2 = ua * ua
            poly = ((k5a * u_2 + k3a) * u_2 + k1) * ua - 1.0
            deriv = (5.0 * k5a * u_2 + 3.0 * k3a) * u_2 + k1
            bad = ~(deriv > EPSILON)
            failed[active[bad]] = True
            with np.errstate(divide="ignore", invalid="ignore"):
                du = poly / deriv
            u[active] = ua - np.where(bad, 0.0, du)
            active = active[~bad & ~(np.abs(du) < CONVERGENCE)]
        failed[active] = True
        # u = |undistorted lambda| / |distorted lambda|: beyond the fold no pixel comes back
        with np.errstate(invalid="ignore"):
            failed |= ~(u * np.sqrt(tau) < self.fold_limit)

        mu = 1.0 - u
        direction = rr - mu[:, None] * lam
        magv = np.sqrt(rowdot(direction, direction))
        direction /= magv[:, None]
        origins = np.broadcast_to(self.c, direction.shape).copy()

        d_origin = d_dir = None
        if jacobian:
            # Partials at the corrected ray: d(rr)/d(dir) inverted, applied to d(rr)/d(pixel).
            omega = direction @ o
            lam = direction - omega[:, None] * o
            with np.errstate(divide="ignore", invalid="ignore"):
                tau = rowdot(lam, lam) / (omega * omega)
                mu = r[0] + r[1] * tau + r[2] * tau * tau
                drpdr = distortion_partial(lam, omega, tau, mu, o, r) * magv[:, None, None]
            ok = np.all(np.isfinite(drpdr), axis=(1, 2)) & ~failed
            d_dir = np.full((pixels.shape[0], 3, 2), np.nan)
            if ok.any():
                d_dir[ok] = np.linalg.solve(drpdr[ok], d_rr[ok])
            d_origin = np.zeros((pixels.shape[0], 3, 2))
        invalidate(failed, direction, d_dir)
        return origins, direction, d_origin, d_dir
