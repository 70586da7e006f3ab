"""CAHVORE: CAHVOR generalised to fish-eye lenses with a moving entrance pupil (Gennery 2006,
"Generalized camera calibration including fish-eye lenses"), as in JPL's cmod_cahvore.c.

For a camera-relative point ``p = P - C``: ``zeta = p.O``, ``lambda3 = p - zeta O``,
``lambda = |lambda3|``. The field angle ``theta`` of the incoming ray solves, by Newton's
method, ``zeta sin(theta) - lambda cos(theta) = (theta - sin(theta)) s_e(theta)`` with the
entrance-pupil polynomial ``s_e = E0 + E1 theta^2 + E2 theta^4`` (the pupil moves along O by
``(theta / sin(theta) - 1) s_e``). ``linearity`` L maps theta to the image-side angle chi:
``chi = tan(L theta) / L`` (L > 0; L = 1 is perspective), ``chi = theta`` (L = 0, fish-eye),
``chi = sin(L theta) / L`` (L < 0). The radial polynomial ``mu = R0 + R1 chi^2 + R2 chi^4``
then moves the point to ``rp = (lambda / chi) O + (1 + mu) lambda3``, which is projected
through A, H, V as in CAHV.

cmod's model types map to linearity as cmod does (``MODEL_COMPONENT_8`` = MTYPE,
``MODEL_COMPONENT_9`` = MPARM in a PDS label): type 1 (perspective) -> 1, type 2 (fisheye)
-> 0, type 3 (general) -> MPARM.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from ._base import EPSILON, CameraModel, CameraModelError, invalidate, rowdot
from .cahvor import radial_fold_limit

#: cmod_cahvore: at most this many Newton steps (both directions)...
MAX_NEWTON = 100
#: ... until the step is below this (radians for theta, unitless for chi).
NEWTON_TOLERANCE = 1e-8
#: Below this field angle cmod uses the small-angle forms.
SMALL_ANGLE = 1e-8

TYPE_PERSPECTIVE = 1
TYPE_FISHEYE = 2
TYPE_GENERAL = 3


def linearity_from_mtype(mtype: Any, mparm: Any) -> float:
    """cmod's (model type, parameter) -> linearity: 1 -> 1.0, 2 -> 0.0, 3 -> ``mparm``."""
    try:
        mtype_f = float(mtype)
    except (TypeError, ValueError) as err:
        raise CameraModelError(f"CAHVORE model type (MTYPE): not a number ({mtype!r})") from err
    if mtype_f == TYPE_PERSPECTIVE:
        return 1.0
    if mtype_f == TYPE_FISHEYE:
        return 0.0
    if mtype_f == TYPE_GENERAL:
        try:
            value = float(mparm)
        except (TypeError, ValueError) as err:
            raise CameraModelError(f"CAHVORE MPARM: not a number ({mparm!r})") from err
        if not np.isfinite(value):
            raise CameraModelError(f"CAHVORE MPARM: not finite ({mparm!r})")
        return value
    raise CameraModelError(f"CAHVORE model type (MTYPE) {mtype!r}: expected 1, 2 or 3")


def mtype_from_linearity(linearity: float) -> tuple[int, float]:
    """The inverse of :func:`linearity_from_mtype`: (1, 1.0), (2, 0.0) or (3, linearity)."""
    if linearity == 1.0:
        return TYPE_PERSPECTIVE, 1.0
    if linearity == 0.0:
        return TYPE_FISHEYE, 0.0
    return TYPE_GENERAL, float(linearity)


def _theta_of_chi(chi: np.ndarray, linearity: float) -> np.ndarray:
    lin_chi = linearity * chi
    if linearity < -EPSILON:
        with np.errstate(invalid="ignore"):
            return np.arcsin(lin_chi) / linearity
    if linearity > EPSILON:
        return np.arctan(lin_chi) / linearity
    return chi.copy()


def _psi(theta: np.ndarray, linearity: float) -> np.ndarray | float:
    """d(chi)/d(theta)."""
    lin_theta = linearity * theta
    if linearity < -EPSILON:
        return np.cos(lin_theta)
    if linearity > EPSILON:
        return 1.0 / np.cos(lin_theta) ** 2
    return 1.0


@dataclass(frozen=True, eq=False, repr=False, kw_only=True)
class CAHVORE(CameraModel):
    """The general JPL camera model (cmod_cahvore), for fish-eye and wide-angle lenses.

    Parameters
    ----------
    c, a, h, v, o, r : as CAHVOR;  e : (3,) entrance-pupil terms E0, E1, E2 (metres);
    linearity : float
        1 = perspective (cmod model type 1), 0 = fish-eye (type 2), else general (type 3).

    Undefined results
    -----------------
    ``project``: NaN pixels and partials (range as computed, or NaN when there is none)
    where the Newton iteration for the field angle does not converge in 100 steps (or its
    derivative vanishes), where the field angle is beyond the model's reach
    (``theta |L| >= pi/2``, cmod's "theta out of bounds"), beyond the fold of the radial
    polynomial (``chi >= fold_limit``, see :func:`camera_models.cahvor.radial_fold_limit`;
    for the MER front hazcam about 105 degrees off axis: points behind the camera fall
    here), or where the moved point is on or behind the image plane (``rp.A <= 0``).
    ``unproject``: NaN directions, origins and partials where the Newton iteration for chi
    does not converge in 100 steps, where its solution lies beyond the fold, or where no
    field angle gives that chi (``|L chi| > 1`` for L < 0): pixels far outside the
    calibrated image.

    cmod uses O as given; labels round it to 6 digits, so ``|O|`` differs from 1 by about
    1e-7 and ``project(unproject(pixel))`` closes only to ~3e-4 px for the MER front hazcam
    (to 1e-12 px with ``replace(o=o / |o|)``). The directions are unit to the same
    precision.
    """

    o: np.ndarray
    r: np.ndarray
    e: np.ndarray
    linearity: float

    kind = "CAHVORE"
    VECTOR_NAMES = ("c", "a", "h", "v", "o", "r", "e")
    DIRECTION_NAMES = ("a", "h", "v", "o")

    def __post_init__(self) -> None:
        super().__post_init__()
        try:
            linearity = float(self.linearity)
        except (TypeError, ValueError) as err:
            raise CameraModelError(f"CAHVORE linearity: not a number ({self.linearity!r})") from err
        if not np.isfinite(linearity):
            raise CameraModelError(f"CAHVORE linearity: not finite ({self.linearity!r})")
        object.__setattr__(self, "linearity", linearity)
        object.__setattr__(self, "fold_limit", radial_fold_limit(self.r))

    @classmethod
    def from_model_type(cls, mtype: Any, mparm: Any, **vectors: Any) -> CAHVORE:
        """Build from cmod's (MTYPE, MPARM) pair instead of ``linearity``."""
        return cls(linearity=linearity_from_mtype(mtype, mparm), **vectors)

    @property
    def model_type(self) -> tuple[int, float]:
        """cmod's (MTYPE, MPARM) for this linearity: (1, 1.0), (2, 0.0) or (3, L)."""
        return mtype_from_linearity(self.linearity)

    def scalar_fields(self) -> dict[str, float]:
        return {"linearity": self.linearity}

    # --- 3D -> 2D ----------------------------------------------------------------------

    def _project_kernel(self, points: np.ndarray, jacobian: bool) -> tuple:
        pixels, alpha, d_pixel = _project_points(
            np.ascontiguousarray(points, dtype=np.float64), self.c, self.a, self.h, self.v,
            self.o, self.r, self.e, float(self.linearity), float(self.fold_limit), jacobian)
        return pixels, alpha, (d_pixel if jacobian else None)

    # --- 2D -> 3D ----------------------------------------------------------------------

    def _unproject_kernel(self, pixels: np.ndarray, jacobian: bool) -> tuple:
        c, a, h, v, o, r, e = self.c, self.a, self.h, self.v, self.o, self.r, self.e
        lin = self.linearity
        n = pixels.shape[0]
        x, y = pixels[:, 0:1], pixels[:, 1:2]

        # the ray of the linear model, scaled so that rp.A = 1
        u3 = v - y * a
        v3 = h - x * a
        w3 = np.stack(
            [
                u3[:, 1] * v3[:, 2] - u3[:, 2] * v3[:, 1],
                u3[:, 2] * v3[:, 0] - u3[:, 0] * v3[:, 2],
                u3[:, 0] * v3[:, 1] - u3[:, 1] * v3[:, 0],
            ],
            axis=1,
        )
        avh1 = 1.0 / float(a @ np.cross(v, h))
        rp = avh1 * w3
        zetap = rp @ o
        lambdap3 = rp - zetap[:, None] * o
        lambdap = np.sqrt(rowdot(lambdap3, lambdap3))
        with np.errstate(divide="ignore", invalid="ignore"):
            chip = lambdap / zetap
        small = chip < SMALL_ANGLE

        # chi by Newton: (1+R0) chi + R1 chi^3 + R2 chi^5 = chip
        chi = chip.copy()
        failed = ~np.isfinite(chi)
        active = np.flatnonzero(~failed & ~small)
        k1 = 1.0 + r[0]
        for _ in range(MAX_NEWTON - 1):
            if active.size == 0:
                break
            ch = chi[active]
            ch2 = ch * ch
            deriv = k1 + 3.0 * r[1] * ch2 + 5.0 * r[2] * ch2 * ch2
            vanished = ~(np.abs(deriv) > EPSILON)
            with np.errstate(divide="ignore", invalid="ignore"):
                dchi = (k1 * ch + r[1] * ch2 * ch + r[2] * ch2 * ch2 * ch - chip[active]) / deriv
            dchi[vanished] = 0.0
            chi[active] = ch - dchi
            failed[active[vanished]] = True
            active = active[~vanished & ~(np.abs(dchi) < NEWTON_TOLERANCE)]
        failed[active] = True
        failed |= ~(chi < self.fold_limit) & ~small

        with np.errstate(divide="ignore", invalid="ignore"):
            theta = _theta_of_chi(chi, lin)
            failed |= ~np.isfinite(theta) & ~small
            theta2 = theta * theta
            sinth, costh = np.sin(theta), np.cos(theta)
            poly_e = e[0] + e[1] * theta2 + e[2] * theta2 * theta2
            shift = np.where(small, 0.0, (theta / sinth - 1.0) * poly_e)
            origins = c + shift[:, None] * o
            unit_l = lambdap3 / lambdap[:, None]
            directions = sinth[:, None] * unit_l + costh[:, None] * o
            directions[small] = o

            d_origin = d_dir = None
            if jacobian:
                drpdx = -avh1 * np.cross(v, a)  # (3,): d(rp)/dx, the same for every pixel
                drpdy = avh1 * np.cross(h, a)
                nu = 2.0 * r[1] * chi + 4.0 * r[2] * chi * chi * chi
                omega = nu * chi + chip / chi
                t = (1.0 / sinth - theta * costh / (sinth * sinth)) * poly_e + (
                    theta / sinth - 1.0
                ) * (2.0 * e[1] * theta + 4.0 * e[2] * theta2 * theta)
                psi = _psi(theta, lin)
                # d(cp)/d(rp) = k_cl O l^T - k_co O O^T
                k_cl = t / (psi * zetap * lambdap * omega)
                k_co = t * chip / (psi * zetap * omega)
                # d(ri)/d(rp) = s I + q_oo O O^T - q_lo l O^T - q_ol O l^T + q_ll l l^T
                s_i = sinth / lambdap
                q_oo = lambdap * sinth / (psi * zetap * zetap * omega) - sinth / lambdap
                q_lo = costh / (psi * zetap * zetap * omega)
                q_ol = sinth / (psi * zetap * lambdap * omega)
                q_ll = costh / (psi * zetap * lambdap * lambdap * omega) - sinth / lambdap**3
                # small angles: d(cp)/d(rp) = 0, d(ri)/d(rp) = (I - O O^T) / (|rp| (1+R0))
                s_small = 1.0 / (np.sqrt(rowdot(rp, rp)) * (1.0 + r[0]))
                k_cl = np.where(small, 0.0, k_cl)
                k_co = np.where(small, 0.0, k_co)
                s_i = np.where(small, s_small, s_i)
                q_oo = np.where(small, -s_small, q_oo)
                q_lo = np.where(small, 0.0, q_lo)
                q_ol = np.where(small, 0.0, q_ol)
                q_ll = np.where(small, 0.0, q_ll)
                d_origin = np.empty((n, 3, 2))
                d_dir = np.empty((n, 3, 2))
                for col, w in ((0, drpdx), (1, drpdy)):
                    o_w = float(o @ w)
                    l_w = lambdap3 @ w
                    d_origin[:, :, col] = (k_cl * l_w - k_co * o_w)[:, None] * o
                    d_dir[:, :, col] = (
                        s_i[:, None] * w
                        + (q_oo * o_w - q_ol * l_w)[:, None] * o
                        + (q_ll * l_w - q_lo * o_w)[:, None] * lambdap3
                    )
                d_origin[small] = 0.0

        invalidate(failed, origins, directions, d_origin, d_dir)
        return origins, directions, d_origin, d_dir


@njit(cache=True, nogil=True, error_model="numpy")
def _project_points(points, c, a, h, v, o, r, e, lin, fold_limit, jacobian):
    """cmod_cahvore ``3d_to_2d`` of every point (N, 3), compiled (one point at a time: the
    Newton iteration of the field angle converges in a few steps, and a loop wastes no
    work on converged points). Returns pixels (N, 2), cmod's range alpha (N,) and, with
    ``jacobian``, d(pixel)/d(point) (N, 2, 3) (else an empty array); NaN where the point
    cannot be imaged (see the class docstring)."""
    n = points.shape[0]
    pixels = np.empty((n, 2))
    alphas = np.empty(n)
    d_pixel = np.empty((n if jacobian else 0, 2, 3))
    lambda3 = np.empty(3)
    rp = np.empty(3)
    for i in range(n):
        zeta = 0.0
        for k in range(3):
            zeta += (points[i, k] - c[k]) * o[k]
        lam2 = 0.0
        for k in range(3):
            lambda3[k] = points[i, k] - c[k] - zeta * o[k]
            lam2 += lambda3[k] * lambda3[k]
        lam = math.sqrt(lam2)
        # field angle theta by cmod's Newton iteration: at most MAX_NEWTON - 1 steps,
        # until the last step is below the tolerance
        theta = math.atan2(lam, zeta)
        failed = not math.isfinite(theta)
        if not failed:
            converged = False
            for _ in range(MAX_NEWTON - 1):
                costh, sinth = math.cos(theta), math.sin(theta)
                th2 = theta * theta
                poly_e = e[0] + e[1] * th2 + e[2] * th2 * th2
                upsilon = (zeta * costh + lam * sinth - (1.0 - costh) * poly_e
                           - (theta - sinth) * (2.0 * e[1] * theta + 4.0 * e[2] * th2 * theta))
                if not abs(upsilon) > EPSILON:
                    failed = True
                    break
                dtheta = (zeta * sinth - lam * costh - (theta - sinth) * poly_e) / upsilon
                theta = theta - dtheta
                if abs(dtheta) < NEWTON_TOLERANCE:
                    converged = True
                    break
            failed = failed or not converged
        if theta * abs(lin) >= math.pi / 2 - EPSILON:          # cmod: "theta out of bounds"
            failed = True
        small = theta < SMALL_ANGLE
        lin_theta = lin * theta
        if lin < -EPSILON:
            chi, psi = math.sin(lin_theta) / lin, math.cos(lin_theta)
        elif lin > EPSILON:
            chi, psi = math.tan(lin_theta) / lin, 1.0 / math.cos(lin_theta) ** 2
        else:
            chi, psi = theta, 1.0
        if not (chi < fold_limit) and not small:
            failed = True
        chi2 = chi * chi
        mu = r[0] + r[1] * chi2 + r[2] * chi2 * chi2
        if small:          # small field angle (cmod): rp = p_c, no radial scaling
            zetap, scale_l = zeta, 1.0
        else:
            zetap, scale_l = lam / chi, 1.0 + mu
        alpha = beta = gamma = 0.0
        for k in range(3):
            rp[k] = zetap * o[k] + scale_l * lambda3[k]
            alpha += rp[k] * a[k]
            beta += rp[k] * h[k]
            gamma += rp[k] * v[k]
        alphas[i] = alpha
        pixels[i, 0] = beta / alpha
        pixels[i, 1] = gamma / alpha
        failed = failed or not (alpha > 0)
        if jacobian:
            # d(rp)/d(p) = (1+mu) I + k_oo O O^T - k_lo l3 O^T + k_ol O l3^T + k_ll l3 l3^T
            if small:
                one_mu, k_oo, k_lo, k_ol, k_ll = 1.0 + r[0], -r[0], 0.0, 0.0, 0.0
            else:
                costh, sinth = math.cos(theta), math.sin(theta)
                th2 = theta * theta
                upsilon = (zeta * costh + lam * sinth
                           - (1.0 - costh) * (e[0] + e[1] * th2 + e[2] * th2 * th2)
                           - (theta - sinth) * (2.0 * e[1] * theta + 4.0 * e[2] * th2 * theta))
                nu = 2.0 * r[1] * chi + 4.0 * r[2] * chi2 * chi
                one_mu = 1.0 + mu
                k_oo = zetap * psi * sinth / (chi * upsilon) - (1.0 + mu)
                k_lo = nu * psi * sinth / upsilon
                k_ol = 1.0 / (chi * lam) - psi * costh / (chi2 * upsilon)
                k_ll = nu * psi * costh / (lam * upsilon)
            for row in range(2):
                coord = pixels[i, row]
                d_o = d_l = 0.0
                for k in range(3):
                    axis_k = h[k] if row == 0 else v[k]
                    d_k = (axis_k - coord * a[k]) / alpha        # d(pixel)/d(rp)
                    d_o += d_k * o[k]
                    d_l += d_k * lambda3[k]
                for k in range(3):
                    axis_k = h[k] if row == 0 else v[k]
                    d_k = (axis_k - coord * a[k]) / alpha
                    d_pixel[i, row, k] = (one_mu * d_k + (k_oo * d_o - k_lo * d_l) * o[k]
                                          + (k_ol * d_o + k_ll * d_l) * lambda3[k])
        if failed:
            pixels[i, 0] = pixels[i, 1] = np.nan
            if jacobian:
                d_pixel[i, :, :] = np.nan
    return pixels, alphas, d_pixel


def warm_up() -> None:
    """Compile the projection kernel (or load it from numba's cache) with the types
    ``CAHVORE.project`` passes: read-only model vectors, as every model holds them."""
    vector = np.ones(3)
    vector.setflags(write=False)
    _project_points(np.ones((1, 3)), vector, vector, vector, vector, vector, vector, vector,
                    1.0, 1.0, True)
