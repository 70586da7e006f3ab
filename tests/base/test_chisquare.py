"""The chi-square quantile and chi CDF of ``base.chisquare`` are scipy.stats' to the bit."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from epec_ground.base.chisquare import chi2_quantile, chi_cdf


@pytest.mark.parametrize("dof", [1, 2, 3, 24, 48, 3 * 200])
def test_the_quantile_is_scipy_stats_own(dof):
    for p in (0.5, 0.95, 0.999, 1 - 1e-3, 1 - 5e-4, 1 - 1e-6, 0.05):
        assert chi2_quantile(p, dof) == float(stats.chi2.ppf(p, dof))


def test_the_cdf_is_scipy_stats_own_with_its_ends():
    x = np.concatenate([[0.0, -1.0, np.inf], np.random.default_rng(3).gamma(2.0, 1.0, 500)])
    np.testing.assert_array_equal(chi_cdf(x, 3), stats.chi.cdf(x, 3))
    grid = x[3:].reshape(20, 25)
    np.testing.assert_array_equal(chi_cdf(grid, 3), stats.chi.cdf(grid, 3))


def test_a_probability_outside_0_1_is_refused():
    for p in (0.0, 1.0, -0.1, float("nan")):
        with pytest.raises(ValueError):
            chi2_quantile(p, 3)
