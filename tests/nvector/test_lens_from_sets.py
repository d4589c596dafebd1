# SPDX-License-Identifier: GPL-3.0-or-later
"""nvector/lens_from_sets.py: one radial coefficient from the concurrency of the line sets (step 6b of
line_sets.py)."""

import math

import numpy as np
import pytest
from test_line_sets import _scene
from test_line_sets_relens import _distort

from kanatani_addon.nvector import line_sets as LS
from kanatani_addon.nvector.lens_from_sets import _Moments, estimate_lens_from_sets


def _set_lines(seed, lam, noise=0.0, per_set=12):
    """Three sets of exact scene lines (no clutter), 120 edge points each, seen through the exact inverse
    of u = c + d (1 + lam |d|^2); noise: Gaussian pixels per coordinate. Returns (set_lines, pp, f)."""
    rng = np.random.default_rng(seed)
    segs, labels, R, f, pp, size = _scene(rng, per_set=per_set, clutter=0, size=(1280, 960))
    sets = []
    for axis in range(3):
        lines = []
        for e in segs.endpoints[labels == axis]:
            P = e[0] + np.linspace(0.0, 1.0, 120)[:, None] * (e[1] - e[0])
            lines.append(_distort(P, pp, lam) + noise * rng.standard_normal(P.shape))
        sets.append(lines)
    return sets, pp, f


def test_moments_match_the_direct_fit():
    """The O(lines) centroids, along-scatter and directions at any lam equal those of the undistorted
    points fitted directly (lines.fit_point_sets), to rounding."""
    sets, pp, f = _set_lines(3, 0.05 / 640.0**2)
    lines = [P for s in sets for P in s]
    h = 640.0
    mom = _Moments(lines, pp, h)
    for lam in (0.0, 0.04 / 640.0**2, -0.1 / 640.0**2):
        cen, along, u = mom.at(lam * h * h)
        c2, u2, _, major, _ = LS.fit_point_sets([LS._undistort(P, pp, lam) for P in lines])
        np.testing.assert_allclose(cen * h + pp, c2, rtol=0, atol=1e-9)
        np.testing.assert_allclose(along * h * h, major, rtol=1e-9)
        np.testing.assert_allclose(np.abs(np.sum(u * u2, axis=1)), 1.0, rtol=0, atol=1e-12)


@pytest.mark.parametrize("k1", [-0.15, -0.06, 0.04])
def test_noise_free_lens_is_recovered(k1):
    """Exact lines through a lens of k1 (barrel and pincushion): the fit and the posterior both give lam
    to 1e-7 relative (the noise-free sandwich error is ~0, so the prior does not shrink it)."""
    sets, pp, f = _set_lines(5, 0.0)
    lam = -k1 / f**2
    sets, pp, f = _set_lines(5, lam)
    est = estimate_lens_from_sets(sets, pp, 1280.0, 1.1 * f)  # the clustering's f is only near the truth
    assert est.lam_fit == pytest.approx(lam, rel=1e-7)
    assert est.lam == pytest.approx(lam, rel=1e-7)
    assert est.se < 1e-6 * abs(lam)
    assert est.lines == 36


def test_lens_free_lines_give_no_lens():
    """Exact straight lines: lam is 0 to rounding, and line_sets's step 6b then finds none."""
    sets, pp, f = _set_lines(6, 0.0)
    est = estimate_lens_from_sets(sets, pp, 1280.0, f)
    assert abs(est.lam) * 800.0**3 < 1e-6  # pixels moved at the corner
    rng = np.random.default_rng(4)
    segs, labels, R, f, pp, size = _scene(rng)
    det = LS.line_sets_from_segments(segs, size, pp)["detection"]
    assert det["lens_k1"] is None
    assert det["focal_px"] == pytest.approx(f, rel=1e-9)


def test_noisy_lens_within_its_standard_error():
    """Edge-point noise of 0.3 px: over 20 fixed seeds the fitted k1 falls within 3 sandwich standard
    errors of the truth on at least 18, and the prior (k1 ~ N(0, 0.1^2)) shrinks it by the factor
    se_p^2 / (se_p^2 + se^2) to within 2%."""
    k1, inside = -0.06, 0
    for seed in range(20):
        sets, pp, f = _set_lines(40 + seed, 0.0, per_set=8)
        lam = -k1 / f**2
        sets, pp, f = _set_lines(40 + seed, lam, noise=0.3, per_set=8)
        est = estimate_lens_from_sets(sets, pp, 1280.0, f)
        inside += abs(est.lam_fit - lam) <= 3.0 * est.se
        sp = 0.1 / f**2
        assert est.lam == pytest.approx(est.lam_fit * sp**2 / (sp**2 + est.se**2), rel=0.02)
    assert inside >= 18


def test_prior_shrinks_towards_no_lens():
    """With the prior off, lam is the fit itself; with it on (k1 ~ N(0, 0.1^2)), the posterior lies
    between 0 and the fit."""
    sets, pp, f = _set_lines(9, 0.0)
    lam = 0.05 / f**2
    sets, pp, f = _set_lines(9, lam, noise=0.2)
    off = estimate_lens_from_sets(sets, pp, 1280.0, f, prior_k1=None)
    on = estimate_lens_from_sets(sets, pp, 1280.0, f)
    assert off.lam == off.lam_fit
    assert 0.0 < on.lam <= off.lam


def test_too_few_lines_give_no_estimate():
    """Two lines always meet: sets of fewer than three lines do not count, and with none left lam is 0."""
    sets, pp, f = _set_lines(2, 0.05 / 640.0**2)
    est = estimate_lens_from_sets([s[:2] for s in sets], pp, 1280.0, f)
    assert est.lam == 0.0 and est.se == math.inf and est.lines == 0


def test_noisy_lens_free_scenes_mostly_give_no_lens():
    """Lens-free exact segments with 0.3 px of edge-point noise, through line_sets: the gate of step 6b
    (|lam| >= lens_min_z = 2 standard errors) finds a lens on at most 2 of 10 fixed seeds (about 5% by
    chance), and without the gate nearly every scene gets one (a fit to noise is rarely below the 0.05 px
    of lens_negligible_px)."""
    from test_line_sets import Segs

    found, ungated = 0, 0
    for seed in range(10):
        rng = np.random.default_rng(100 + seed)
        segs, labels, R, f, pp, size = _scene(rng, clutter=5)
        noisy = Segs(
            segs.endpoints,
            [P + 0.3 * rng.standard_normal(P.shape) for P in segs.points],
            segs.log_nfa,
            segs.polarity,
        )
        found += LS.line_sets_from_segments(noisy, size, pp)["detection"]["lens_k1"] is not None
        ungated += (
            LS.line_sets_from_segments(noisy, size, pp, lens_min_z=None)["detection"]["lens_k1"] is not None
        )
    assert found <= 2
    assert ungated >= 8
