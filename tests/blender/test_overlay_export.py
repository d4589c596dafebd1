# SPDX-License-Identifier: GPL-3.0-or-later
"""kanatani.export_overlay_image through the installed extension: the PNG holds the photo's own pixels with
the overlay drawn where the marks are."""

import json

import bpy
import numpy as np
import pytest
from blender_test_support import call_error, installed, load_sample


def read_png(path):
    """(H, W, 3) float 0..1, top row first, of a PNG loaded through bpy (and removed again)."""
    img = bpy.data.images.load(str(path), check_existing=False)
    try:
        width, height = img.size
        flat = np.empty(width * height * img.channels, dtype=np.float32)
        img.pixels.foreach_get(flat)
        return flat.reshape(height, width, img.channels)[::-1, :, :3].copy()
    finally:
        bpy.data.images.remove(img)


def image_rgb(image):
    width, height = image.size
    flat = np.empty(width * height * image.channels, dtype=np.float32)
    image.pixels.foreach_get(flat)
    return flat.reshape(height, width, image.channels)[::-1, :, :3].copy()


def plain_image(name, width, height, color, float_buffer=False):
    image = bpy.data.images.new(name, width, height, alpha=False, float_buffer=float_buffer)
    rgba = np.empty((height, width, 4), dtype=np.float32)
    rgba[...] = (*color, 1.0)
    image.pixels.foreach_set(rgba.ravel())
    return image


def test_the_board_sample_exports_its_pixels_with_the_overlay(empty_scene, tmp_path):
    geometry = installed("kanatani_addon.ui.overlay")
    image = load_sample("board")
    before = len(bpy.data.images)
    path = tmp_path / "board_overlay.png"
    assert bpy.ops.kanatani.export_overlay_image(image_name=image.name, filepath=str(path)) == {"FINISHED"}
    assert len(bpy.data.images) == before  # the temporary datablock is gone
    picture = read_png(path)
    photo = image_rgb(image)
    assert picture.shape == photo.shape == (960, 1280, 3)
    # far from every mark the PNG is the photo, to the byte
    assert np.abs(picture[900:950, 20:120] - photo[900:950, 20:120]).max() <= 0.5 / 255
    # each grid point is a filled disc in the grid colour, centred on the marked pixel
    result = json.loads(image.kanatani.result_json)
    for x, y in [tuple(p.co) for p in image.kanatani.grid_points]:
        assert picture[int(y), int(x)] == pytest.approx(geometry.GRID_COLOR[:3], abs=1.0 / 255)
    # the reprojected Z axis leaves P9 upwards in blue
    origin, z_tip = np.array(result["board_points_px"][8]), None
    assert origin == pytest.approx([tuple(p.co) for p in image.kanatani.grid_points][8], abs=1e-3)
    axis = geometry.build_overlay(installed("kanatani_addon.blender.tool").image_marks(image), result)
    (z_axis,) = [s for s in axis.of_kind("axis") if s.color[:3] == geometry.AXIS_COLORS["Z"][:3]]
    z_tip = np.array(z_axis.p2)
    mid = (origin + 0.6 * (z_tip - origin)).astype(int)
    assert picture[mid[1], mid[0]] == pytest.approx(geometry.AXIS_COLORS["Z"][:3], abs=1.0 / 255)


def test_lines_are_drawn_in_their_axis_colours_at_their_pixels(empty_scene, tmp_path):
    geometry = installed("kanatani_addon.ui.overlay")
    image = plain_image("flat", 320, 240, (0.25, 0.25, 0.25))
    ops = bpy.ops.kanatani
    assert ops.add_line(image_name=image.name, p1=(20.0, 30.5), p2=(200.0, 30.5)) == {"FINISHED"}
    assert ops.add_line_set(image_name=image.name, axis="Z") == {"FINISHED"}
    res = ops.add_line(image_name=image.name, set_index=1, p1=(280.5, 20.0), p2=(280.5, 220.0))
    assert res == {"FINISHED"}
    path = tmp_path / "flat.png"
    assert ops.export_overlay_image(image_name=image.name, filepath=str(path)) == {"FINISHED"}
    picture = read_png(path)
    assert picture[30, 100] == pytest.approx(geometry.AXIS_COLORS["X"][:3], abs=1.0 / 255)
    assert picture[120, 280] == pytest.approx(geometry.AXIS_COLORS["Z"][:3], abs=1.0 / 255)
    assert picture[200, 100] == pytest.approx([0.25, 0.25, 0.25], abs=1.0 / 255)
    assert picture[33, 100] == pytest.approx([0.25, 0.25, 0.25], abs=1.0 / 255)  # 2.5 px off a 2 px line

    padded = tmp_path / "padded.png"
    assert ops.export_overlay_image(image_name=image.name, filepath=str(padded), margin=0.25) == {"FINISHED"}
    picture = read_png(padded)
    assert picture.shape == (240 + 2 * 60, 320 + 2 * 80, 3)
    assert picture[60 + 30, 80 + 100] == pytest.approx(geometry.AXIS_COLORS["X"][:3], abs=1.0 / 255)


def test_a_float_image_is_written_in_display_values(empty_scene, tmp_path):
    image = plain_image("linear", 64, 48, (0.2, 0.2, 0.2), float_buffer=True)
    path = tmp_path / "linear.png"
    assert bpy.ops.kanatani.export_overlay_image(image_name=image.name, filepath=str(path)) == {"FINISHED"}
    srgb = 1.055 * 0.2 ** (1 / 2.4) - 0.055
    assert read_png(path)[10, 10] == pytest.approx([srgb] * 3, abs=1.0 / 255)


def test_the_png_suffix_is_added_when_missing(empty_scene, tmp_path):
    image = plain_image("suffix", 32, 32, (0.5, 0.5, 0.5))
    assert bpy.ops.kanatani.export_overlay_image(image_name=image.name, filepath=str(tmp_path / "pic")) == {
        "FINISHED"
    }
    assert (tmp_path / "pic.png").is_file()


def test_export_errors_are_sentences_and_write_nothing(empty_scene, tmp_path):
    op = bpy.ops.kanatani.export_overlay_image
    message = call_error(op, image_name="no such image", filepath=str(tmp_path / "a.png"))
    assert message == "There is no image named 'no such image' in this file."
    image = plain_image("errors", 16, 16, (0.5, 0.5, 0.5))
    assert "No file path" in call_error(op, image_name=image.name, filepath="")
    (tmp_path / "a_file").write_text("not a folder")
    message = call_error(op, image_name=image.name, filepath=str(tmp_path / "a_file" / "a.png"))
    assert message.startswith("Could not write") and message.endswith("choose a folder you can write to.")
    empty = bpy.data.images.new("no pixels", 16, 16)
    empty.source = "FILE"
    empty.filepath = str(tmp_path / "does_not_exist.png")
    assert "has no pixels" in call_error(op, image_name=empty.name, filepath=str(tmp_path / "b.png"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


def test_missing_folders_are_created(empty_scene, tmp_path):
    image = plain_image("folders", 16, 16, (0.5, 0.5, 0.5))
    path = tmp_path / "new" / "dir" / "a.png"
    assert bpy.ops.kanatani.export_overlay_image(image_name=image.name, filepath=str(path)) == {"FINISHED"}
    assert path.is_file()


def test_snapped_lines_export_their_edge_points_when_the_image_shows_them(empty_scene, tmp_path):
    overlay = installed("kanatani_addon.blender.overlay")
    geometry = installed("kanatani_addon.ui.overlay")
    snap_ops = installed("kanatani_addon.blender.snap_ops")
    prefs = installed("kanatani_addon.blender.preferences").addon_preferences()
    image = load_sample("board_lines")
    assert bpy.ops.kanatani.snap_all(image_name=image.name) == {"FINISHED"}
    entries = snap_ops.edge_points_for_overlay(image)
    assert len(entries) == 6
    shown, magnification = overlay.shown_edge_points(image)
    assert [(s, i) for s, i, _p, _r in shown] == [(s, i) for s, i, _p, _r in entries]
    assert magnification == 20.0
    prefs.residual_magnification = 40.0
    try:
        assert overlay.shown_edge_points(image)[1] == 40.0
    finally:
        prefs.residual_magnification = 20.0
    with_points, without = tmp_path / "with.png", tmp_path / "without.png"
    assert bpy.ops.kanatani.export_overlay_image(image_name=image.name, filepath=str(with_points)) == {
        "FINISHED"
    }
    image.kanatani_snap.show_edge_points = False
    assert overlay.shown_edge_points(image) == (None, 20.0)
    assert bpy.ops.kanatani.export_overlay_image(image_name=image.name, filepath=str(without)) == {"FINISHED"}
    a, b = read_png(with_points), read_png(without)
    alpha = geometry.EDGE_POINT_COLOR[3]
    settings = image.kanatani
    references = np.array([tuple(settings.reference_origin), tuple(settings.reference_point)])
    # the export draws a dot every 3 x export_scale pixels along each line (the points are a pixel apart)
    marks = installed("kanatani_addon.blender.tool").image_marks(image)
    spacing = 3.0 * installed("kanatani_addon.ui.raster").export_scale(image.size)
    dots = geometry.build_overlay(marks, edge_points=entries, edge_point_spacing=spacing).of_kind(
        "edge_point"
    )
    assert 3.0 < sum(len(p) for _s, _i, p, _r in entries) / len(dots) <= spacing
    checked = 0
    for dot in dots[::7]:
        x, y = dot.center
        if np.hypot(*(references - (x, y)).T).min() < 80.0:
            continue  # the scale reference's discs and labels are drawn over the edge points
        pixel = (int(y), int(x))
        # a white dot over what the picture has without it (the line, or a residual tick; 1 / 255 for the
        # PNG's 8 bits)
        assert np.all(a[pixel] >= alpha - 1.0 / 255), (x, y, a[pixel])
        assert np.any(a[pixel] > b[pixel] + 0.05)
        checked += 1
    assert checked > 40
    assert np.abs(a[900:950, 20:120] - b[900:950, 20:120]).max() == 0.0  # far from the lines: the same


def test_the_edge_points_shown_are_read_once_per_change(empty_scene):
    overlay = installed("kanatani_addon.blender.overlay")
    image = load_sample("board_lines")
    image.kanatani.live_solve = False
    assert bpy.ops.kanatani.snap_all(image_name=image.name) == {"FINISHED"}
    first = overlay.shown_edge_points(image)[0]
    assert len(first) == 6 and overlay.shown_edge_points(image)[0] is first  # no change: not read again
    line = image.kanatani.line_sets[0].lines[0]
    line.p1 = (line.p1[0] + 2.0, line.p1[1])  # a hand-moved endpoint drops that line's edge points
    again = overlay.shown_edge_points(image)[0]
    assert [(s, i) for s, i, _p, _r in again] == [(s, i) for s, i, _p, _r in first][1:]
    assert bpy.ops.kanatani.snap_line(image_name=image.name, set_index=0, line_index=0) == {"FINISHED"}
    assert len(overlay.shown_edge_points(image)[0]) == 6
