# SPDX-License-Identifier: GPL-3.0-or-later
"""Snap Line / Snap All through the image's lens (blender/snap_ops.py -> lens_ops.snap_through_lens ->
nvector/lens_snap.py): a long edge near the border is one curved line; the board_lens sample's lines
snapped through its lens give back its lens and focal length."""

import json

import bpy
import numpy as np
import pytest
from blender_test_support import installed, load_sample, load_truth
from test_lens_snap import LINE, PP, F, K, curve_distance, marked_segment, render_edge

OPS = bpy.ops.kanatani


def image_of(grey, name):
    h, w = grey.shape
    rgba = np.ones((h, w, 4), np.float32)
    rgba[..., :3] = grey[..., None]
    image = bpy.data.images.new(name, w, h, alpha=True, float_buffer=True)
    image.colorspace_settings.name = "Non-Color"
    image.pixels.foreach_set(rgba[::-1].reshape(-1))
    image.pack()
    image.kanatani.live_solve = False
    return image


def add_line(image, segment):
    settings = image.kanatani
    line_set = settings.line_sets.add()
    line_set.axis = "X"
    line = line_set.lines.add()
    line.p1, line.p2 = segment[:2], segment[2:]
    return line


@pytest.fixture(scope="module")
def border_photo():
    return render_edge(LINE)


def test_snap_line_follows_the_curve_when_the_image_has_a_lens(scene, border_photo):
    image = image_of(border_photo, "border edge")
    seg, _ = marked_segment()
    add_line(image, seg)
    settings = image.kanatani
    settings.use_known_focal, settings.focal_px = True, F
    settings.principal_point, settings.use_principal_point = tuple(PP), True
    # without the lens the curved edge is not found within the band: the mark stays as it is
    assert settings.lens_k1 == 0.0
    with pytest.raises(RuntimeError, match="No edge was found"):
        OPS.snap_line(image_name=image.name, set_index=0, line_index=0)
    settings.lens_k1 = K[0]
    assert OPS.snap_line(image_name=image.name, set_index=0, line_index=0) == {"FINISHED"}
    line = settings.line_sets[0].lines[0]
    snap = installed("kanatani_addon.blender.snap_ops").line_snap(line)
    assert snap is not None and len(snap["edge_points"]) >= 100
    err = curve_distance(snap["edge_points"], LINE)
    assert np.sqrt(np.mean(err**2)) < 0.1
    # the stored residuals are distances from the snapped curve (a few hundredths of a pixel)
    assert np.sqrt(np.mean(np.square(snap["residuals"]))) < 0.1
    # the solver's points undistort to one straight line
    points = installed("kanatani_addon.blender.edge_marks").line_edge_points(line)
    undistort = installed("kanatani_addon.nvector.distortion").undistort_pixels
    u = undistort(np.asarray(points, float), PP, F, K)
    assert np.sqrt(np.mean(np.square(u @ LINE[:2] + LINE[2]))) < 0.1
    # its endpoints are on the curve
    assert np.abs(curve_distance(np.array([line.p1, line.p2], float), LINE)).max() < 0.1


def test_the_lens_sample_snapped_through_its_lens_gives_back_its_lens(scene):
    """board_lens (k1 = -0.12): its line marks snapped through the lens, then Estimate from Lines."""
    image = load_sample("board_lens_lines")
    truth = load_truth("board_lens")
    settings = image.kanatani
    settings.live_solve = False
    assert settings.lens_k1 == pytest.approx(-0.12)
    assert OPS.snap_all(image_name=image.name) == {"FINISHED"}
    assert all(len(line.edge_points) >= 8 for s in settings.line_sets for line in s.lines)
    assert OPS.estimate_lens(image_name=image.name) == {"FINISHED"}
    result = json.loads(settings.result_json)
    assert settings.lens_k1 == pytest.approx(truth["lens_distortion"]["k1"], abs=0.005)
    assert result["focal_px"] == pytest.approx(truth["focal_px"], rel=0.001)


def test_snap_all_with_the_lens_estimates_it_and_snaps_again_through_it(scene):
    """Snap All (with_lens): the board_lens lines snapped as a pinhole, k1 estimated from them, every line
    snapped again through that lens; the solve then gives the sample's focal length, which the pinhole snap
    alone misses."""
    truth = load_truth("board_lens")
    image = load_sample("board_lens_lines")
    settings = image.kanatani
    settings.live_solve = False
    settings.lens_k1 = 0.0  # a user who does not know the lens
    assert OPS.snap_all(image_name=image.name) == {"FINISHED"}
    assert OPS.solve(image_name=image.name) == {"FINISHED"}
    pinhole_error = abs(json.loads(settings.result_json)["focal_px"] - truth["focal_px"])
    assert settings.lens_k1 == 0.0

    assert OPS.snap_all(image_name=image.name, with_lens=True) == {"FINISHED"}
    assert settings.lens_k1 == pytest.approx(truth["lens_distortion"]["k1"], abs=0.005)
    snaps = installed("kanatani_addon.blender.snap_ops")
    assert all(snaps.line_snap(line) is not None for s in settings.line_sets for line in s.lines)
    assert OPS.solve(image_name=image.name) == {"FINISHED"}
    result = json.loads(settings.result_json)
    assert result["focal_px"] == pytest.approx(truth["focal_px"], rel=0.001)
    assert abs(result["focal_px"] - truth["focal_px"]) < 0.2 * pinhole_error
