# SPDX-License-Identifier: GPL-3.0-or-later
"""The vectorised parse of edge-point line sets (schema._edge_point_array_set) against the line-by-line one
(schema._mixed_line_set): the same fits, and the line-by-line path (with its sentences) for bad input."""

import numpy as np
import pytest

from kanatani_addon.nvector import CalibrationError
from kanatani_addon.nvector.problem import schema


def _settings(noise=None):
    s = schema._parse_settings({"image_size": [640, 480]})
    s.noise = noise
    return s


def _lines(seed, n=12, with_ends=True):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        a, b = rng.uniform(20, 600, 2), rng.uniform(20, 460, 2)
        k = int(rng.integers(3, 30))
        P = a + np.linspace(0, 1, k)[:, None] * (b - a) + rng.normal(0, 0.3, (k, 2))
        if rng.uniform() < 0.5:
            P = P[::-1]  # the direction follows the points, the endpoints may point the other way
        line = {"edge_points": P.tolist()}
        if with_ends:
            e = np.r_[a, b] if rng.uniform() < 0.5 else np.r_[b, a]
            line["endpoints"] = e.tolist()
        out.append(line)
    return out


@pytest.mark.parametrize("with_ends", [True, False])
@pytest.mark.parametrize("noise", [None, 0.7])
def test_vectorised_parse_equals_line_by_line(with_ends, noise):
    s = _settings(noise)
    lines = _lines(3, with_ends=with_ends)
    fast = schema._edge_point_array_set("x", lines, s)
    slow = schema._mixed_line_set("x", lines, s, "the x set")
    assert fast is not None
    for key in ("centroid", "direction", "count", "second_moment", "eps", "ends", "is_edge"):
        np.testing.assert_allclose(getattr(fast, key), getattr(slow, key), rtol=1e-9, atol=1e-9, err_msg=key)


@pytest.mark.parametrize(
    "bad",
    [
        lambda L: L[2]["edge_points"][1].__setitem__(0, "3"),  # a string coordinate
        lambda L: L[2]["edge_points"][1].__setitem__(0, True),  # a bool
        lambda L: L[2]["edge_points"][1].__setitem__(0, float("nan")),
        lambda L: L[2]["edge_points"].__setitem__(slice(2, None), []),  # two points, noise unknown
        lambda L: L[2].__setitem__("endpoints", [1, 2, 3]),
        lambda L: L[2]["edge_points"].__setitem__(slice(None), [[5.0, 5.0]] * 4),  # coincident
    ],
)
def test_bad_lines_take_the_line_by_line_path(bad):
    s = _settings()
    lines = _lines(4)
    bad(lines)
    assert schema._edge_point_array_set("x", lines, s) is None
    with pytest.raises(CalibrationError, match="(?i)line 3 of the x set"):
        schema._parse_set("x", lines, s)
