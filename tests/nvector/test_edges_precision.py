# SPDX-License-Identifier: GPL-3.0-or-later
"""The snap keeps the user's edge: nearest edge, steps before thin lines, refusal when two compete, the move
reported and bounded by the drawing precision (edges.snap_line with precision_px)."""

import math

import numpy as np
import pytest

from kanatani_addon.nvector import CalibrationError
from kanatani_addon.nvector.edges import SnapRefused, luminance, snap_line

SIZE = (160, 120)
CENTRE = np.array([80.0, 60.0])


def render(profile, angle_deg, blur=0.7, noise=0.01, seed=0, ss=8):
    """(H, W) float32 grey image of intensity profile(d), d the signed distance (px) from the line through
    CENTRE at angle_deg (direction (cos, sin), normal (-sin, cos)); box-filtered, blurred, noisy, 8-bit.
    Returns (image, normal (2,), direction (2,))."""
    w, h = SIZE
    a = math.radians(angle_deg)
    normal = np.array([-math.sin(a), math.cos(a)])
    sub = (np.arange(ss) + 0.5) / ss
    xs = (np.arange(w)[:, None] + sub[None, :]).reshape(-1)
    ys = (np.arange(h)[:, None] + sub[None, :]).reshape(-1)
    d = (xs[None, :] - CENTRE[0]) * normal[0] + (ys[:, None] - CENTRE[1]) * normal[1]
    img = profile(d).reshape(h, ss, w, ss).mean(axis=(1, 3))
    r = int(math.ceil(4 * blur))
    t = np.arange(-r, r + 1)
    k = np.exp(-0.5 * (t / blur) ** 2)
    k /= k.sum()
    pad = np.pad(img, r, mode="edge")
    tmp = sum(k[i] * pad[:, i : i + w] for i in range(2 * r + 1))
    img = sum(k[i] * tmp[i : i + h, :] for i in range(2 * r + 1))
    img = img + np.random.default_rng(seed).normal(0.0, noise, img.shape)
    img = np.clip(np.round(img * 255), 0, 255).astype(np.uint8)
    return luminance(img), normal, np.array([normal[1], -normal[0]])


def mark(normal, direction, off1, off2, half=45.0):
    """A mark along the target edge (d = 0) with its ends off1 and off2 px off it along the normal."""
    p1 = CENTRE - half * direction + off1 * normal
    p2 = CENTRE + half * direction + off2 * normal
    return np.r_[p1, p2], np.stack([CENTRE - half * direction, CENTRE + half * direction])


def step_with_line(gap, width, dark, side):
    """A step 0.3 -> 0.6 at d = 0 and a thin line `gap` px beside it (near edge), on the side `side`."""
    centre = side * (gap + 0.5 * width)

    def profile(d):
        base = 0.3 + 0.3 * (d > 0)
        level = 0.6 if side > 0 else 0.3
        depth = -0.25 if dark else min(0.3, 0.95 - level)
        return base + depth * (np.abs(d - centre) <= 0.5 * width)

    return profile


@pytest.mark.parametrize("angle", [7.0, 63.0, 131.0])
@pytest.mark.parametrize("dark", [True, False], ids=["dark line", "bright line"])
@pytest.mark.parametrize("gap", [2.0, 4.0, 6.0])
def test_a_step_beside_a_thin_line_keeps_the_step(angle, dark, gap):
    """Drawn 2-3 px from the step on the side away from the line: the step, never the line or a band
    between them (the failure of a snap that took the strongest reading)."""
    gray, normal, direction = render(step_with_line(gap, 1.5, dark, 1), angle, seed=int(angle))
    seg, true_ends = mark(normal, direction, -2.2, -2.8)
    res = snap_line(gray, seg, precision_px=3.5)
    assert res.kind == "step"
    # A bright line 2 px beside the step pulls the fine filter's peak by about 0.6 px (their responses overlap
    # at sigma 1 px); farther lines leave it alone.
    assert np.abs(res.distance(true_ends)).max() < (1.0 if gap < 3 else 0.5)
    # The move is reported: the ends were 2.2 and 2.8 px off the edge.
    moves = np.abs(res.distance(np.reshape(seg, (2, 2))))
    np.testing.assert_allclose(moves, [2.2, 2.8], atol=1.0 if gap < 3 else 0.5)
    assert res.move_max_px == pytest.approx(moves.max(), abs=1e-9)
    assert res.move_mean_px == pytest.approx(moves.mean(), abs=1e-9)
    assert res.turn_deg == pytest.approx(math.degrees(math.atan(0.6 / 90.0)), abs=0.3)
    assert res.precision_px == 3.5 and res.band_px == 3.5


@pytest.mark.parametrize("gap", [4.0, 5.0])
def test_a_mark_between_a_step_and_a_thin_line_is_refused_or_takes_the_step(gap):
    """Drawn 2.5 px from the step towards a line farther than the precision: either edge may be meant. The
    snap refuses with a sentence, or takes the step; it never takes the line."""
    gray, normal, direction = render(step_with_line(gap, 1.5, True, 1), 23.0, seed=3)
    seg, true_ends = mark(normal, direction, 2.5, 2.5)
    try:
        res = snap_line(gray, seg, precision_px=3.0)
    except SnapRefused as err:
        assert err.reason == "ambiguous"
        assert "Two edges compete" in str(err) and "kept as drawn" in str(err)
        assert len(err.offsets_px) == 2 and err.precision_px == 3.0
        return
    assert res.kind == "step" and np.abs(res.distance(true_ends)).max() < 0.5


def two_steps(separation, same_polarity, ratio=2.0):
    """Steps at d = 0 (contrast 0.15) and d = separation (contrast 0.15 * ratio), a staircase or a band."""
    second = 0.15 * ratio * (1 if same_polarity else -1)

    def profile(d):
        return 0.35 + 0.15 * (d > 0) + second * (d > separation)

    return profile


@pytest.mark.parametrize("same", [True, False], ids=["staircase", "band"])
@pytest.mark.parametrize("separation", [4.0, 6.0, 8.0])
def test_the_nearer_of_two_parallel_steps(same, separation):
    """The weaker step, drawn 2-3 px from on its outer side, wins over a stronger one 4-8 px away."""
    gray, normal, direction = render(two_steps(separation, same), 101.0, seed=5)
    seg, true_ends = mark(normal, direction, -2.0, -3.0)
    res = snap_line(gray, seg, precision_px=3.5)
    assert res.kind == "step"
    assert np.abs(res.distance(true_ends)).max() < 0.5


def test_two_comparable_steps_in_the_band_are_refused():
    """Equal steps 3 px either side of the mark, with a precision of 2 px: the snap cannot tell."""
    gray, normal, direction = render(two_steps(6.0, True, ratio=1.0), 40.0, seed=6)
    seg, _ = mark(normal, direction, 3.0, 3.0)
    with pytest.raises(SnapRefused, match="Two edges compete") as info:
        snap_line(gray, seg, precision_px=3.5)
    assert info.value.reason == "ambiguous" and isinstance(info.value, CalibrationError)
    assert sorted(np.round(np.abs(info.value.offsets_px))) == [3.0, 3.0]
    assert info.value.kinds == ("step", "step")
    # Drawn 1 px from one of them, the other is beyond the band: no competition.
    seg, true_ends = mark(normal, direction, 1.0, 1.0)
    res = snap_line(gray, seg, precision_px=3.5)
    assert np.abs(res.distance(true_ends)).max() < 0.5


def test_the_band_follows_the_precision():
    """A mark 5 px off a lone step: beyond a precision of 3 px (no edge), within one of 6 px (snapped, the
    move reported)."""
    gray, normal, direction = render(two_steps(200.0, True), 12.0, seed=7)
    seg, true_ends = mark(normal, direction, 5.0, 5.0)
    with pytest.raises(CalibrationError, match="No edge was found within 3 px"):
        snap_line(gray, seg, precision_px=3.0)
    res = snap_line(gray, seg, precision_px=6.0)
    assert np.abs(res.distance(true_ends)).max() < 0.3
    assert res.move_max_px == pytest.approx(5.0, abs=0.3) and res.turn_deg < 0.3


def test_precision_must_be_positive():
    gray, normal, direction = render(two_steps(200.0, True), 12.0)
    seg, _ = mark(normal, direction, 1.0, 1.0)
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(CalibrationError, match="precision must be a positive number"):
            snap_line(gray, seg, precision_px=bad)
