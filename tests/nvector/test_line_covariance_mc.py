# SPDX-License-Identifier: GPL-3.0-or-later
"""Monte Carlo check of V[n] (Appendix A, general first-order form) for off-centre lines."""

import numpy as np
import pytest

from kanatani_addon.nvector import endpoint_line_covariance, fit_line, line_nvector_from_endpoints

TRIALS = 4000


def _compare(n0, V, samples, rng):
    samples = samples * np.sign(samples @ n0)[:, None]
    emp = np.cov(samples.T)
    # Compare quadratic forms along random tangent directions at n0.
    for _ in range(8):
        d = rng.normal(size=3)
        d -= (d @ n0) * n0
        d /= np.linalg.norm(d)
        assert d @ emp @ d == pytest.approx(d @ V @ d, rel=0.10)


@pytest.mark.parametrize("segment", [[900.0, 80.0, 1200.0, 400.0], [50.0, 900.0, 600.0, 880.0]])
def test_endpoint_line_covariance_matches_monte_carlo(segment):
    rng = np.random.default_rng(11)
    pp = np.array([640.0, 480.0])
    f, eps = 700.0, 2.0
    seg = np.array([segment])
    n0, V = endpoint_line_covariance(seg, pp, f, eps)
    noisy = seg + rng.normal(scale=eps / np.sqrt(2), size=(TRIALS, 4))
    _compare(n0[0], V[0], line_nvector_from_endpoints(noisy, pp, f), rng)


def test_edge_point_line_covariance_matches_monte_carlo():
    rng = np.random.default_rng(12)
    pp = np.array([640.0, 480.0])
    f, eps = 900.0, 1.5
    t = np.sort(rng.uniform(0, 1, 25)) ** 1.5  # uneven spacing
    pts = np.column_stack([1000 + 250 * t, 100 + 500 * t])
    fit = fit_line(pts, pp, f, noise_px=eps)
    ns = []
    for _ in range(TRIALS):
        noisy = pts + rng.normal(scale=eps / np.sqrt(2), size=pts.shape)
        ns.append(fit_line(noisy, pp, f, noise_px=eps).n)
    _compare(fit.n, fit.V, np.array(ns), rng)
    # Estimated noise from the residuals is unbiased in eps^2.
    e2 = [
        fit_line(pts + rng.normal(scale=eps / np.sqrt(2), size=pts.shape), pp, f).eps ** 2 for _ in range(500)
    ]
    assert np.mean(e2) == pytest.approx(eps**2, rel=0.05)
