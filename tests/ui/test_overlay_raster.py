# SPDX-License-Identifier: GPL-3.0-or-later
"""The numpy rasteriser of the overlay: lines, discs and labels land where expected (pure: no bpy needed)."""

import math

import numpy as np
import pytest

from kanatani_addon.ui import overlay as ov
from kanatani_addon.ui import raster
from kanatani_addon.ui.tool import LineSetMarks, Marks

RED = (1.0, 0.0, 0.0, 1.0)


def black(h=40, w=60):
    return np.zeros((h, w, 3))


def test_a_horizontal_line_covers_exactly_its_width():
    canvas = black()
    raster.draw_segment(canvas, (5.0, 10.5), (50.0, 10.5), 3.0, RED)
    red = canvas[..., 0]
    # pixel centres 0 and 1 px from y = 10.5 are inside the 3-px line; 2 px away is outside
    assert np.all(red[9:12, 6:49] == 1.0)
    assert np.all(red[8, :] == 0.0) and np.all(red[12, :] == 0.0)
    assert np.all(canvas[..., 1:] == 0.0)
    # round caps reach 1.5 px beyond the ends: the pixel centred 1.5 px out is half covered
    assert list(red[10, 2:5]) == [0.0, 0.5, 1.0] and list(red[10, 50:53]) == [1.0, 0.5, 0.0]


def test_a_diagonal_line_is_anti_aliased_and_has_the_right_area():
    canvas = black(80, 80)
    p, q = (10.0, 12.0), (70.0, 55.0)
    raster.draw_segment(canvas, p, q, 2.0, RED)
    red = canvas[..., 0]
    length = math.hypot(q[0] - p[0], q[1] - p[1])
    area = red.sum()
    assert area == pytest.approx(length * 2.0 + math.pi, rel=0.03)  # a capsule of width 2
    assert np.any((red > 0.05) & (red < 0.95))  # soft edges
    # every pixel centre on the segment is fully covered
    for t in np.linspace(0.05, 0.95, 20):
        x, y = p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])
        assert red[int(y), int(x)] > 0.5


def test_a_long_segment_is_drawn_in_pieces_without_seams_or_double_blending():
    canvas = black(20, 400)
    raster.draw_segment(canvas, (-1000.0, 10.0), (1000.0, 10.0), 2.0, (1.0, 0.0, 0.0, 0.5))
    row = canvas[9, :, 0]  # the row whose centres are 0.5 px from the line
    assert np.allclose(row, 0.5)  # half-transparent, blended once everywhere


def test_alpha_blends_over_the_photo():
    canvas = np.full((10, 10, 3), 0.5)
    raster.draw_disc(canvas, (5.0, 5.0), 3.0, (1.0, 1.0, 1.0, 0.5))
    assert canvas[5, 5] == pytest.approx([0.75, 0.75, 0.75])
    assert canvas[0, 0] == pytest.approx([0.5, 0.5, 0.5])


def test_discs_and_rings_have_their_area():
    canvas = black(60, 60)
    raster.draw_disc(canvas, (30.0, 30.0), 10.0, RED)
    assert canvas[..., 0].sum() == pytest.approx(math.pi * 100.0, rel=0.01)
    canvas = black(60, 60)
    raster.draw_disc(canvas, (30.0, 30.0), 10.0, RED, filled=False, ring_width=2.0)
    assert canvas[..., 0].sum() == pytest.approx(2 * math.pi * 10.0 * 2.0, rel=0.02)
    assert canvas[30, 30, 0] == 0.0 and canvas[30, 39, 0] == 1.0  # centre 9.51 px out: on the ring


def test_text_masks_have_the_font_metrics():
    mask = raster.text_mask("P9", pixel=2)
    assert mask.shape == (14, 2 * (5 + 1 + 5))
    assert mask[:, :10].any() and mask[:, 12:].any() and not mask[:, 10:12].any()
    assert np.array_equal(raster.text_mask("vp x"), raster.text_mask("VP X"))
    assert np.array_equal(raster.text_mask("~"), raster.text_mask("?"))


def test_a_label_is_drawn_above_right_of_its_anchor_with_a_dark_outline():
    canvas = np.full((50, 80, 3), 0.5)
    label = ov.Label((20.0, 30.0), "P1", (1.0, 1.0, 0.0, 1.0), "grid_label", offset=(8.0, 6.0), size=14.0)
    raster.rasterize(ov.Overlay(labels=[label]), canvas)
    yellow = (canvas[..., 0] == 1.0) & (canvas[..., 1] == 1.0) & (canvas[..., 2] == 0.0)
    rows, cols = np.nonzero(yellow)
    # 14 px text: font pixels of 2; the text's bottom is 6 px above the anchor, its left edge 8 px right
    assert cols.min() >= 28 and cols.max() <= 28 + 22
    assert rows.max() <= 30 - 6 and rows.min() >= 30 - 6 - 14
    dark = canvas[..., 0] < 0.2
    assert dark.any()


def test_rasterize_draws_the_overlay_of_marks_at_their_pixels():
    marks = Marks(
        line_sets=(
            LineSetMarks("X", ((10.0, 20.5, 90.0, 20.5),)),
            LineSetMarks("Z", ((50.5, 40.0, 50.5, 90.0),)),
        ),
        image_size=(100, 100),
    )
    canvas = np.full((100, 100, 3), 0.2)
    raster.rasterize(ov.build_overlay(marks), canvas)
    assert canvas[20, 30] == pytest.approx(ov.AXIS_COLORS["X"][:3])
    assert canvas[70, 50] == pytest.approx(ov.AXIS_COLORS["Z"][:3])
    assert canvas[5, 5] == pytest.approx([0.2, 0.2, 0.2])  # untouched
    # before a solve the lines are extended across the image, faintly
    ext = canvas[20, 97]
    assert 0.2 < ext[0] < ov.AXIS_COLORS["X"][0]


def test_compose_pads_the_canvas_and_shifts_the_overlay():
    photo = np.full((40, 60, 3), 0.5, dtype=np.float32)
    marks = Marks(line_sets=(LineSetMarks("Y", ((10.0, 10.5, 50.0, 10.5),)),), image_size=(60, 40))
    picture = raster.compose(photo, marks, None, margin=0.5)
    assert picture.shape == (80, 120, 3)
    assert picture[0, 0] == pytest.approx([0.12, 0.12, 0.12])  # the margin's background
    assert picture[20 + 20, 30 + 30] == pytest.approx([0.5, 0.5, 0.5])  # the photo, offset by the margin
    assert picture[20 + 10, 30 + 30] == pytest.approx(ov.AXIS_COLORS["Y"][:3], abs=1e-6)


def test_export_widths_grow_with_large_images():
    assert raster.export_scale((640, 480)) == 1.0
    assert raster.export_scale((4000, 3000)) == pytest.approx(3000 / 720)


def test_linear_to_srgb():
    values = raster.linear_to_srgb(np.array([0.0, 0.0031308, 0.5, 1.0, 2.0]))
    assert values == pytest.approx([0.0, 0.04045, 0.735357, 1.0, 1.0], abs=1e-5)
