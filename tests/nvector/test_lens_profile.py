# SPDX-License-Identifier: GPL-3.0-or-later
"""The radial profile of the lens model and its fold radius (nvector/distortion.py)."""

import math

import numpy as np
import pytest

from kanatani_addon.nvector.distortion import distort_normalised, fold_radius, radial_profile


def test_fold_radius_is_where_the_radial_polynomial_stops_increasing():
    assert fold_radius((-0.5, 0.0, 0.0)) == pytest.approx(math.sqrt(1.0 / 1.5), rel=1e-12)
    assert fold_radius((0.05, 0.01, 0.0)) == math.inf
    assert fold_radius((0.0, 0.0, 0.0)) == math.inf
    k = (-0.25, 0.06, -0.004)
    r = fold_radius(k)
    slope = 1 + 3 * k[0] * r**2 + 5 * k[1] * r**4 + 7 * k[2] * r**6
    assert abs(slope) < 1e-12 and np.all(np.diff(radial_profile(np.linspace(0, r, 200), k)) > 0)


def test_the_radial_profile_is_the_radius_of_the_distorted_point():
    k = (-0.25, 0.06, -0.004)
    rng = np.random.default_rng(3)
    xy = rng.uniform(-0.8, 0.8, size=(20, 2))
    r = np.hypot(xy[:, 0], xy[:, 1])
    assert np.allclose(np.hypot(*distort_normalised(xy, k).T), radial_profile(r, k), rtol=0, atol=1e-15)
    assert radial_profile(np.array([0.0, 0.5]), (0.0, 0.0, 0.0)).tolist() == [0.0, 0.5]
    assert radial_profile(2.0, (0.1, 0.0, 0.0)) == pytest.approx(2.0 * 1.4, rel=1e-15)
