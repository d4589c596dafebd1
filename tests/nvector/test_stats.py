# SPDX-License-Identifier: GPL-3.0-or-later
"""nvector/stats.py against scipy.stats over the degrees of freedom the solver uses (and beyond)."""

import math

import numpy as np
import pytest
from scipy import stats as sps

from kanatani_addon.nvector.stats import chi2_quantile, normal_quantile, t_quantile

DOFS = [
    0.5,
    1,
    1.5,
    2,
    2.5,
    3,
    4,
    5,
    6,
    7,
    8,
    10,
    12,
    15,
    20,
    30,
    50,
    100,
    200,
    500,
    999,
    1000,
    5000,
    1e5,
    1e7,
]
LEVELS = [0.9, 0.95, 0.975, 0.99, 0.995, 0.999]


@pytest.mark.parametrize("p", LEVELS + [0.025, 0.1, 0.6])
def test_t_quantile_matches_scipy(p):
    for v in DOFS + list(range(1, 80)):
        want = sps.t.ppf(p, v)
        assert t_quantile(p, v) == pytest.approx(want, rel=1e-10, abs=1e-12), v


@pytest.mark.parametrize("p", LEVELS + [0.05, 0.5])
def test_chi2_quantile_matches_scipy(p):
    for k in DOFS + list(range(1, 80)):
        want = sps.chi2.ppf(p, k)
        assert chi2_quantile(p, k) == pytest.approx(want, rel=1e-10), k


def test_normal_quantile_and_the_given_noise_case():
    for p in [1e-12, 1e-6, 0.025, 0.3, 0.5, 0.9, 0.975, 1 - 1e-9]:
        assert normal_quantile(p) == pytest.approx(sps.norm.ppf(p), rel=1e-14, abs=1e-15)
    # No degrees of freedom (the noise level was given): the normal quantile, 1.96 for 97.5%.
    for dof in (None, 0, -3, math.inf):
        assert t_quantile(0.975, dof) == pytest.approx(1.959963984540054, rel=1e-15)


def test_closed_forms_low_dof():
    # dof 1 (Cauchy) and 2: t = tan(pi (p - 1/2)), (2p - 1) sqrt(2 / (4 p (1 - p))); chi2(2) = -2 ln(1 - p).
    assert t_quantile(0.975, 1) == pytest.approx(math.tan(math.pi * 0.475), rel=1e-15)
    assert t_quantile(0.975, 2) == pytest.approx(0.95 * math.sqrt(2 / (4 * 0.975 * 0.025)), rel=1e-15)
    assert chi2_quantile(0.95, 2) == pytest.approx(-2 * math.log(0.05), rel=1e-15)
    assert chi2_quantile(0.95, 1) == pytest.approx(1.959963984540054**2, rel=1e-14)


def test_invalid_arguments_raise():
    for bad in (0.0, 1.0, -0.1, float("nan")):
        with pytest.raises(ValueError):
            t_quantile(bad, 5)
        with pytest.raises(ValueError):
            chi2_quantile(bad, 5)
    with pytest.raises(ValueError):
        chi2_quantile(0.95, 0)
    assert np.isfinite(chi2_quantile(0.999, 1e6))
