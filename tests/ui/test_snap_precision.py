# SPDX-License-Identifier: GPL-3.0-or-later
"""ui/snap_precision.py: the snap's precision from the editor's zoom, the loupe's magnification, the words."""

import pytest

from kanatani_addon.ui.snap_precision import (
    image_px_per_screen_px,
    loupe_magnification,
    move_words,
    snap_all_summary,
    snap_precision_px,
)


def _view(zoom, offset=(37.0, -12.0), size=(4000, 3000)):
    """A View2D.view_to_region of an Image Editor showing a size[0] x size[1] image at ``zoom`` screen
    pixels per image pixel (UV from the bottom-left, region pixels)."""
    w, h = size
    return lambda u, v: (offset[0] + u * w * zoom, offset[1] + v * h * zoom)


@pytest.mark.parametrize("zoom", [0.25, 1.0, 8.0, 1.0 / 3.0])
def test_image_pixels_per_screen_pixel_from_two_points(zoom):
    got = image_px_per_screen_px(_view(zoom), (4000, 3000), 1234.5, 987.5)
    assert got == pytest.approx(1.0 / zoom, rel=1e-12)


def test_image_pixels_per_screen_pixel_refuses_a_degenerate_view():
    with pytest.raises(ValueError):
        image_px_per_screen_px(lambda u, v: (0.0, 0.0), (4000, 3000))
    with pytest.raises(ValueError):
        image_px_per_screen_px(_view(1.0), (0, 3000))


@pytest.mark.parametrize(
    ("per_screen", "screen_px", "expected"),
    [
        (4.0, 3.0, 12.0),  # a 12 MP photo at its Home zoom: the 6 px band was 1.5 screen px
        (1.0, 3.0, 3.0),
        (0.125, 3.0, 1.5),  # zoomed in 8 x: the floor (the edge's own blur)
        (0.4, 3.0, 1.5),
        (2.0, 5.0, 10.0),
    ],
)
def test_snap_precision_follows_the_zoom_with_a_floor(per_screen, screen_px, expected):
    assert snap_precision_px(per_screen, screen_px) == pytest.approx(expected, abs=1e-12)


def test_snap_precision_default_is_three_screen_pixels():
    assert snap_precision_px(4.0) == 12.0


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_snap_precision_refuses_bad_numbers(bad):
    with pytest.raises(ValueError):
        snap_precision_px(bad)
    with pytest.raises(ValueError):
        snap_precision_px(1.0, bad)


@pytest.mark.parametrize(
    ("view_sx", "loupe_zoom", "ui_scale", "expected"),
    [
        (0.25, 4.0, 1.0, 8.0),  # 12 MP at Home: 4 x alone gives 1 px per image pixel; the floor gives 8
        (0.25, 4.0, 2.0, 16.0),  # a HiDPI screen: the floor in UI-scaled pixels
        (1.0, 4.0, 1.0, 8.0),
        (4.0, 4.0, 1.0, 16.0),  # zoomed in: the view's zoom times the loupe's
        (1.0, 16.0, 1.0, 16.0),
    ],
)
def test_the_loupe_shows_an_image_pixel_at_least_8_px_wide(view_sx, loupe_zoom, ui_scale, expected):
    got = loupe_magnification(view_sx, loupe_zoom, ui_scale)
    assert got == pytest.approx(expected, abs=1e-12)
    # half an image pixel is at least 4 screen px: a hand's precision places an end to it
    assert 0.5 * got >= 4.0 * ui_scale


def test_move_words():
    assert move_words(2.44, 0.26) == "moved 2.4 px, turned 0.3 deg"
    assert move_words(0.0, 0.0) == "moved 0.0 px, turned 0.0 deg"


def test_snap_all_summary_names_the_refused_lines_by_cause():
    text = snap_all_summary(11, 13, [("ambiguous", "X", 3), ("ambiguous", "Z", 1)])
    assert text == "Snapped 11 of 13 lines; 2 kept as drawn: two edges compete (line 3 of X, line 1 of Z)."
    text = snap_all_summary(
        10, 13, [("ambiguous", "X", 3), ("too_far", "Y", 2)], [("Z", 4, "No edge was found near it.")]
    )
    assert text == (
        "Snapped 10 of 13 lines; 2 kept as drawn: two edges compete (line 3 of X); the edge is farther than "
        "the line was drawn to (line 2 of Y); 1 not snapped (unchanged): line 4 of Z: "
        "No edge was found near it."
    )
    many = [("Z", n, "No edge.") for n in range(1, 6)]
    assert snap_all_summary(0, 5, [], many) == (
        "Snapped 0 of 5 lines; 5 not snapped (unchanged): line 1 of Z: No edge.; line 2 of Z: No edge.; "
        "line 3 of Z: No edge. ..."
    )
