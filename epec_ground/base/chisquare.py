"""Chi-square quantiles and the chi CDF from ``scipy.special``, without ``scipy.stats``.

Importing ``scipy.stats`` costs about 0.9 s, at the start of every command that reads a
calibration or states an uncertainty (nearly all of them); the two functions the tool needs
are one special function each, the ones scipy's own distributions call
(``scipy.stats._continuous_distns``: ``chi2._ppf`` is ``2 gammaincinv(df / 2, q)``,
``chi._cdf`` is ``gammainc(df / 2, x² / 2)``), so the values are the same to the bit
(``tests/base/test_chisquare.py`` checks them against ``scipy.stats``).
"""

from __future__ import annotations

import numpy as np
from scipy.special import gammainc, gammaincinv


def chi2_quantile(probability: float, dof: int) -> float:
    """``scipy.stats.chi2.ppf(probability, dof)``: the chi-square quantile, 0 < p < 1."""
    p = float(probability)
    if not 0.0 < p < 1.0 or dof <= 0:
        raise ValueError(f"chi-square quantile needs 0 < p < 1 and dof > 0, got p {p}, "
                         f"dof {dof}")
    return float(2 * gammaincinv(dof / 2, p))


def chi_cdf(x, dof: int) -> np.ndarray:
    """``scipy.stats.chi.cdf(x, dof)`` for ``x`` without NaN: 0 at and below 0, 1 at +inf."""
    x = np.asarray(x, dtype=float)
    inside = (x > 0) & (x < np.inf)
    out = np.where(x >= np.inf, 1.0, 0.0)
    out[inside] = gammainc(.5 * np.float64(dof), .5 * x[inside] ** 2)
    return out


__all__ = ["chi2_quantile", "chi_cdf"]
