# SPDX-License-Identifier: GPL-3.0-or-later
"""The line segment detector (nvector/segments.py) on exact synthetic images."""

from __future__ import annotations

import numpy as np
import pytest

from kanatani_addon.nvector.errors import CalibrationError
from kanatani_addon.nvector.segments import Segments, _log10_binomial_tail, detect_segments


def render_polygon(shape, corners, inside=0.75, outside=0.2, ss=8):
    """Anti-aliased convex polygon (corners (K, 2) counter-clockwise in the image, pixels): exact area
    coverage estimated on an ss x ss sub-grid per pixel (project pixel convention)."""
    h, w = shape
    corners = np.asarray(corners, float)
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    sub = (np.arange(ss) + 0.5) / ss
    acc = np.zeros(shape)
    for oy in sub:
        for ox in sub:
            px, py = xx + ox, yy + oy
            inside_all = np.ones(shape, dtype=bool)
            for a, b in zip(corners, np.roll(corners, -1, axis=0), strict=True):
                # Left of a -> b in a y-down image with counter-clockwise corners on screen.
                cross = (b[0] - a[0]) * (py - a[1]) - (b[1] - a[1]) * (px - a[0])
                inside_all &= cross >= 0
            acc += inside_all
    return (outside + (inside - outside) * acc / (ss * ss)).astype(np.float32)


def rotated_square(centre, half, angle_deg):
    t = np.radians(angle_deg)
    d = np.array([np.cos(t), np.sin(t)])
    n = np.array([-d[1], d[0]])
    c = np.asarray(centre, float)
    return np.array(
        [c - half * d - half * n, c + half * d - half * n, c + half * d + half * n, c - half * d + half * n]
    )


def distance_to_line(points, a, b):
    d = (b - a) / np.linalg.norm(b - a)
    return (points - a) @ np.array([-d[1], d[0]])


def match_sides(seg: Segments, corners):
    """For each polygon side: the detected segment closest to it (mean distance of its points)."""
    out = []
    for a, b in zip(corners, np.roll(corners, -1, axis=0), strict=True):
        best = min(range(len(seg)), key=lambda i: np.mean(np.abs(distance_to_line(seg.points[i], a, b))))
        out.append(best)
    return out


@pytest.fixture(scope="module")
def square():
    corners = rotated_square((80.3, 61.7), 38.0, 17.0)
    return corners, render_polygon((128, 160), corners)


def test_square_sides_are_found_with_subpixel_points(square):
    corners, img = square
    seg = detect_segments(img)
    assert len(seg) == 4
    sides = match_sides(seg, corners)
    assert sorted(sides) == [0, 1, 2, 3]
    for side, i in enumerate(sides):
        a, b = corners[side], corners[(side + 1) % 4]
        pts = seg.points[i]
        # Every edge point within 0.06 px of the true side (RMS 0.03: the peak fit's pixel-phase error on an
        # unblurred edge), the fitted line within 0.02 px.
        r = distance_to_line(pts, a, b)
        assert np.max(np.abs(r)) < 0.06 and np.sqrt(np.mean(r**2)) < 0.03
        assert np.max(np.abs(distance_to_line(seg.endpoints[i], a, b))) < 0.02
        # Endpoints within about a pixel of the corners, in either order.
        e = seg.endpoints[i]
        err = min(np.linalg.norm(e - [a, b], axis=1).max(), np.linalg.norm(e - [b, a], axis=1).max())
        assert err < 1.5
        assert len(pts) > 0.8 * np.linalg.norm(b - a)
        assert seg.log_nfa[i] > 20


def test_polarity_and_orientation_convention(square):
    corners, img = square
    seg = detect_segments(img)
    for i in range(len(seg)):
        e0, e1 = seg.endpoints[i]
        d = e1 - e0
        # Positive along the dominant image axis.
        assert (d[1] if abs(d[1]) >= abs(d[0]) else d[0]) > 0
        n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
        mid = 0.5 * (e0 + e1)
        plus = img[int(mid[1] + 4 * n[1]), int(mid[0] + 4 * n[0])]
        minus = img[int(mid[1] - 4 * n[1]), int(mid[0] - 4 * n[0])]
        assert seg.polarity[i] == (1 if plus > minus else -1)
        # The line (a, b, c) has its normal along (-dy, dx) and passes through the endpoints.
        assert np.allclose(seg.lines[i, :2], n, atol=1e-9)
        assert np.allclose(seg.endpoints[i] @ seg.lines[i, :2] + seg.lines[i, 2], 0.0, atol=1e-9)
        # Points ordered from endpoint 0 to endpoint 1.
        s = (seg.points[i] - e0) @ d
        assert np.all(np.diff(s) > 0)


def test_integer_images_are_scaled_to_unit_range(square):
    _, img = square
    as_float = detect_segments(img)
    as_uint16 = detect_segments(np.round(img * 65535).astype(np.uint16))
    assert len(as_uint16) == len(as_float)
    assert np.allclose(as_uint16.endpoints, as_float.endpoints, atol=1e-3)


def test_reduced_work_image_keeps_full_resolution_accuracy(square):
    corners, img = square
    seg = detect_segments(img, max_work_pixels=img.size // 3)
    assert seg.scale == 2
    sides = match_sides(seg, corners)
    assert sorted(sides) == [0, 1, 2, 3]
    for side, i in enumerate(sides):
        a, b = corners[side], corners[(side + 1) % 4]
        assert np.max(np.abs(distance_to_line(seg.points[i], a, b))) < 0.06
        e = seg.endpoints[i]
        err = min(np.linalg.norm(e - [a, b], axis=1).max(), np.linalg.norm(e - [b, a], axis=1).max())
        assert err < 2.5


def test_blurred_noisy_step_edge():
    h, w = 96, 128
    corners = np.array([[-20.0, -20.0], [63.4, -20.0], [81.9, 120.0], [-20.0, 120.0]])
    img = render_polygon((h, w), corners, inside=0.3, outside=0.6)
    # Gaussian blur sigma 1 px (separable, reflected borders) and noise of 1% of the step over 0.3.
    x = np.arange(-4, 5)
    k = np.exp(-0.5 * x**2)
    k /= k.sum()
    img = np.apply_along_axis(lambda r: np.convolve(np.pad(r, 4, mode="reflect"), k, "valid"), 1, img)
    img = np.apply_along_axis(lambda r: np.convolve(np.pad(r, 4, mode="reflect"), k, "valid"), 0, img)
    img = (img + np.random.default_rng(5).normal(0, 0.003, img.shape)).astype(np.float32)
    seg = detect_segments(img, min_length_px=20)
    a, b = corners[1], corners[2]  # the slanted side, from (63.4, -20) to (81.9, 120)
    best = int(np.argmax(seg.lengths))
    r = distance_to_line(seg.points[best], a, b)
    assert np.mean(np.abs(r)) < 0.05
    assert abs(np.mean(r)) < 0.02
    ends = seg.endpoints[best]
    # From border to border (within the 4-px band the gradient and the profiles need).
    assert ends[0, 1] < 5 and ends[1, 1] > h - 5


def test_pieces_of_an_interrupted_edge_are_joined():
    h, w = 80, 200
    corners = np.array([[-10.0, -10.0], [210.0, -10.0], [210.0, 41.3], [-10.0, 37.9]])
    img = render_polygon((h, w), corners, inside=0.7, outside=0.25)
    # A flat patch of the mean grey level cuts the edge in two, 5 px wide.
    img[30:50, 98:103] = 0.475
    a, b = corners[3], corners[2]
    apart = detect_segments(img, merge=False)
    joined = detect_segments(img)

    def along_edge(seg):
        return [i for i in range(len(seg)) if np.max(np.abs(distance_to_line(seg.points[i], a, b))) < 0.1]

    assert len(along_edge(apart)) == 2
    on_edge = along_edge(joined)
    assert len(on_edge) == 1
    e = joined.endpoints[on_edge[0]]
    assert e[0, 0] < 3 and e[1, 0] > w - 3
    assert np.max(np.abs(distance_to_line(e, a, b))) < 0.02
    assert joined.stats["merged"] == len(joined) == len(apart) - 1


@pytest.mark.parametrize("sigma", [0.05, 0.2])
def test_pure_noise_gives_at_most_one_false_alarm(sigma):
    rng = np.random.default_rng(11)
    img = np.clip(0.5 + rng.normal(0, sigma, (240, 320)), 0, 1).astype(np.float32)
    seg = detect_segments(img)
    assert len(seg) <= 1


def test_binomial_tail_matches_exact_sum():
    from math import comb, log10

    for n, k, p in [(30, 12, 0.125), (200, 60, 0.125), (50, 49, 0.0625), (10, 10, 0.125)]:
        exact = log10(sum(comb(n, i) * p**i * (1 - p) ** (n - i) for i in range(k, n + 1)))
        got = float(_log10_binomial_tail(np.array([n]), np.array([k]), p)[0])
        # An upper bound, tight to a few hundredths of a decade.
        assert exact - 1e-9 <= got <= exact + 0.06
    assert _log10_binomial_tail(np.array([40]), np.array([3]), 0.125)[0] == 0.0


@pytest.mark.parametrize(
    "image, message",
    [
        (np.zeros((20, 20, 3), np.float32), "2-D"),
        (np.zeros((10, 40), np.float32), "16 x 16"),
        (np.full((32, 32), 0.5, np.float32), "flat"),
        (np.where(np.eye(32) > 0, np.nan, 0.5).astype(np.float32), "NaN"),
        (np.zeros((32, 32), bool), "pixel type"),
    ],
)
def test_unusable_input_raises_a_sentence(image, message):
    with pytest.raises(CalibrationError, match=message):
        detect_segments(image)


def test_empty_result_on_a_smooth_image():
    yy, xx = np.mgrid[0:64, 0:64]
    img = (0.3 + 0.002 * xx).astype(np.float32)  # gradient below the quantisation threshold
    seg = detect_segments(img)
    assert len(seg) == 0 and seg.endpoints.shape == (0, 2, 2) and seg.points == []
