"""The statement: independent terms summed, and the 95 % radius of a 3-D Gaussian.

The 95 % radius (:func:`radial_quantile`) is the exact radial quantile of the 3-D Gaussian:
the radius ``r`` with ``P(|x| <= r) = 0.95`` for ``x ~ N(0, cov)`` (:func:`radial_cdf`), not
the chi-square-3 ellipsoid's largest semi-axis (which over-states an elongated covariance by
up to 1.4x: 2.80 sigma against 1.96 sigma for a one-axis error).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy import optimize

from epec_ground.base.chisquare import chi2_quantile, chi_cdf
from epec_ground.base.errors import EpecError

if TYPE_CHECKING:
    from epec_ground.uncertainty.evidence import GivenCorrection

#: Probability of the stated placement radius.
PLACEMENT_PROBABILITY = 0.95


#: Names of the terms, in the order the uplink lists them.
TERMS = ("detection", "locality", "calibration")


class UncertaintyError(EpecError):
    """The uncertainty of a command cannot be computed (missing or non-finite inputs)."""


def _sym(a: np.ndarray) -> np.ndarray:
    return 0.5 * (a + a.T)


def _sphere_nodes(order: int = 48):
    """Gauss-Legendre nodes over one octant of the unit sphere: directions (K, 3) squared
    and weights (K,) summing to 1 (the integrands below are even in every axis)."""
    t, w = np.polynomial.legendre.leggauss(order)
    theta = 0.25 * np.pi * (t + 1.0)          # polar angle in [0, pi/2]
    phi = 0.25 * np.pi * (t + 1.0)            # azimuth in [0, pi/2]
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    weight = np.outer(w, w) * np.sin(th)
    u2 = np.stack([(np.sin(th) * np.cos(ph)) ** 2, (np.sin(th) * np.sin(ph)) ** 2,
                   np.cos(th) ** 2], axis=-1).reshape(-1, 3)
    weight = weight.reshape(-1)
    return u2, weight / weight.sum()


_NODES = _sphere_nodes()


def radial_cdf(cov_m2, radius_m) -> np.ndarray | float:
    """``P(|x| <= radius)`` for ``x ~ N(0, cov)``, exactly (to quadrature precision).

    With ``x = Q diag(sqrt(lambda)) z`` and ``z = t u`` (``t ~ chi_3``, ``u`` uniform on the
    sphere, independent), ``|x| <= r`` iff ``t <= r / sqrt(sum lambda_j u_j^2)``: the
    probability is the chi-3 CDF averaged over directions, a smooth integral over one
    octant (Gauss-Legendre, 48 x 48 nodes). A stack of covariances (..., 3, 3) gives the
    probability of each with its radius (broadcast): one call for many statements.
    """
    cov = np.asarray(cov_m2, dtype=float)
    lam = np.clip(np.linalg.eigvalsh(0.5 * (cov + np.swapaxes(cov, -1, -2))), 0.0, None)
    radius = np.asarray(radius_m, dtype=float)
    scale = np.sqrt(lam @ _NODES[0].T)                     # (..., K)
    with np.errstate(divide="ignore"):
        t = radius[..., None] / scale
    cdf = chi_cdf(np.where(np.isfinite(t), t, np.inf), 3) @ _NODES[1]
    return float(cdf) if cdf.ndim == 0 else cdf


def radial_quantile(cov_m2, probability: float = PLACEMENT_PROBABILITY) -> float:
    """The radius that holds ``x ~ N(0, cov)`` with ``probability`` (the exact radial
    quantile, :func:`radial_cdf`); bracketed by the chi-square-3 quantile scaled by the
    smallest and the largest eigenvalue."""
    cov = _sym(np.asarray(cov_m2, dtype=float))
    if not np.all(np.isfinite(cov)):
        raise UncertaintyError("placement covariance is not finite")
    lam = np.clip(np.linalg.eigvalsh(cov), 0.0, None)
    if lam.max(initial=0.0) <= 0:
        return 0.0
    q_hi = np.sqrt(lam.max() * chi2_quantile(probability, 3))
    q_lo = np.sqrt(lam.max() * chi2_quantile(probability, 1))   # one axis alone
    def excess(r):
        return radial_cdf(cov, r) - probability

    if excess(q_lo) >= 0:           # one axis holds it all (to quadrature precision)
        return float(q_lo)
    if excess(q_hi) <= 0:           # isotropic
        return float(q_hi)
    return float(optimize.brentq(excess, q_lo, q_hi, xtol=1e-12 * q_hi, rtol=1e-10))


@dataclass(frozen=True)
class PlacementUncertainty:
    """Uncertainty of the true final position of the instrument (SPEC §4 ``uncertainty``)."""

    cov_m2: np.ndarray
    p95_m: float
    terms_cov_m2: Mapping[str, np.ndarray]
    terms_p95_m: Mapping[str, float]
    detection_inflation: float = 1.0
    extra: Mapping[str, float] = field(default_factory=dict)

    @property
    def largest_term(self) -> str:
        return max(TERMS, key=lambda t: self.terms_p95_m[t])

    def to_dict(self) -> dict:
        """The uplink's ``uncertainty`` block (SPEC §4 keys)."""
        return {
            "placement_cov_m2": [[float(v) for v in row] for row in self.cov_m2],
            "placement_p95_m": float(self.p95_m),
            "terms_p95_m": {t: float(self.terms_p95_m[t]) for t in TERMS},
        }


def combine(terms_cov_m2: Mapping[str, np.ndarray], *, detection_inflation: float = 1.0,
            probability: float = PLACEMENT_PROBABILITY,
            given: GivenCorrection | None = None) -> PlacementUncertainty:
    """Sum independent terms (missing ones are zero) and state the 95 % radii.

    With ``given`` (:func:`given_correction`, used), the total is the final error's second
    moment about the target given the measured correction, not the terms' sum; the terms
    stay what each source alone contributes before that evidence (SPEC §4 ``terms_p95_m``),
    so the total can be below one of them."""
    covs = {t: _sym(np.asarray(terms_cov_m2.get(t, np.zeros((3, 3))), dtype=float))
            for t in TERMS}
    total = sum(covs.values())
    extra: dict[str, float] = {}
    if given is not None:
        extra = {"correction_mahalanobis2": given.mahalanobis2,
                 "conditioned": float(given.used),
                 "predicted_error_m": float(np.linalg.norm(given.mean_m))}
        if given.used:
            total = given.second_moment_m2
    return PlacementUncertainty(
        cov_m2=total, p95_m=radial_quantile(total, probability),
        terms_cov_m2=covs, terms_p95_m={t: radial_quantile(c, probability)
                                        for t, c in covs.items()},
        detection_inflation=float(detection_inflation), extra=extra)
