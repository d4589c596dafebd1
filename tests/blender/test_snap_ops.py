# SPDX-License-Identifier: GPL-3.0-or-later
"""Snapping and board detection through the installed extension (pixels.py, snap_ops.py)."""

import json
import math
import os
import sys

import bpy
import numpy as np
import pytest
from blender_test_support import ROOT, SAMPLES, call_error, installed, load_truth, marks_snapshot

sys.path.insert(0, os.path.join(ROOT, "tests", "nvector"))
from test_edges_render import (  # noqa: E402
    Camera,
    chessboard_shade,
    default_camera,
    gaussian_blur,
    grid_board_shade,
    grid_lines,
    grid_points_board,
    line_rms_distance,
    look_at_rotation,
    perturb_segment,
    render,
    roll,
)

SIZE = (640, 480)
F_TRUE = 600.0


def _board_camera():
    return default_camera(size=SIZE, f=F_TRUE, position=(1.6, -2.6, 3.2), roll_deg=8.0)


@pytest.fixture(scope="module")
def board_render():
    cam = _board_camera()
    clean = render(cam, grid_board_shade, ss=4, quantise=False)
    noisy = gaussian_blur(clean, 1.0) + np.random.default_rng(3).normal(0.0, 0.03, clean.shape)
    return cam, np.clip(np.round(noisy * 255), 0, 255) / 255.0


def _image_from_array(name, grey):
    """A Blender byte image holding a (H, W) array (row 0 at the top) as grey RGBA pixels."""
    h, w = grey.shape
    image = bpy.data.images.new(name, w, h, alpha=True)
    rgba = np.ones((h, w, 4), dtype=np.float32)
    rgba[..., :3] = grey[..., None]
    image.pixels.foreach_set(rgba[::-1].reshape(-1))
    image.update()
    return image


def _line_segment(line):
    return np.array([line.p1[0], line.p1[1], line.p2[0], line.p2[1]], dtype=float)


def _add_grid_line_marks(image, cam, rng):
    """Two line sets (X: l1..l3, Y: l4..l6) with marks perturbed by up to 3 px and 2 degrees."""
    truth = []
    for axis, lines in (("X", grid_lines()[:3]), ("Y", grid_lines()[3:])):
        assert bpy.ops.kanatani.add_line_set(image_name=image.name, axis=axis) == {"FINISHED"}
        for _board_line, (a, b) in lines:
            seg = np.concatenate(cam.project(np.array([a, b])))
            mark = perturb_segment(seg, rng)
            assert bpy.ops.kanatani.add_line(
                image_name=image.name, set_index=-1, p1=mark[:2], p2=mark[2:]
            ) == {"FINISHED"}
            truth.append(seg)
    return truth


# ----------------------------------------------------------------------------------------------- pixels


def test_pixels_are_read_top_down_and_cached(empty_scene, board_render):
    pixels = installed("kanatani_addon.blender.pixels")
    _cam, grey = board_render
    image = _image_from_array("px", grey.astype(np.float32))
    pixels.invalidate()
    first = pixels.grey_pixels(image)
    assert first.shape == grey.shape and first.dtype == np.float32
    # A byte image holds 8-bit values; row 0 of the array is the top row of the image.
    np.testing.assert_allclose(first, grey, atol=0.5 / 255 + 1e-6)
    assert not first.flags.writeable
    # New pixels from a script: the reader sees them (the image is dirty, or after invalidate()).
    changed = np.zeros((grey.shape[0], grey.shape[1], 4), np.float32)
    changed[..., 3] = 1.0
    image.pixels.foreach_set(changed.reshape(-1))
    pixels.invalidate(image)
    assert float(pixels.grey_pixels(image).max()) == 0.0
    # A saved image file is read once, then served from the cache.
    photo = bpy.data.images.load(os.path.join(SAMPLES, "board", "board.png"))
    assert not photo.is_dirty
    a = pixels.grey_pixels(photo)
    assert pixels.grey_pixels(photo) is a
    assert a.shape == (photo.size[1], photo.size[0])
    try:
        from PIL import Image
    except ImportError:  # a real Blender's Python has no PIL
        Image = None
    if Image is not None:
        png = np.asarray(Image.open(os.path.join(SAMPLES, "board", "board.png"))) / 255.0
        np.testing.assert_allclose(a, png, atol=1e-6)
    pixels.invalidate(photo)
    assert pixels.grey_pixels(photo) is not a


def test_pixels_of_an_image_without_data_raise_a_sentence(empty_scene):
    pixels = installed("kanatani_addon.blender.pixels")
    errors = installed("kanatani_addon.nvector.errors")
    image = bpy.data.images.load(os.path.join(SAMPLES, "board", "board.png"))
    image.filepath = "/nonexistent/missing.png"
    image.reload()
    with pytest.raises(errors.CalibrationError, match="reload"):
        pixels.grey_pixels(image)


# ----------------------------------------------------------------------------------------------- snapping


def test_snap_line_moves_the_mark_onto_the_edge_and_keeps_the_measurement(empty_scene, board_render):
    snap_ops = installed("kanatani_addon.blender.snap_ops")
    cam, grey = board_render
    image = _image_from_array("snap_one", grey.astype(np.float32))
    truth = _add_grid_line_marks(image, cam, np.random.default_rng(1))
    settings = image.kanatani
    settings.live_solve = False
    line = settings.line_sets[0].lines[1]
    before = _line_segment(line)
    assert bpy.ops.kanatani.snap_line(image_name=image.name, set_index=0, line_index=1) == {"FINISHED"}
    after = _line_segment(line)
    # The marked extent is kept: the endpoints moved perpendicularly onto the snapped line.
    d_before = (before[2:] - before[:2]) / np.linalg.norm(before[2:] - before[:2])
    for k in (0, 2):
        assert abs(float(np.dot(after[k : k + 2] - before[k : k + 2], d_before))) < 0.5
    fitted = np.cross(np.append(after[:2], 1.0), np.append(after[2:], 1.0))
    fitted /= np.hypot(fitted[0], fitted[1])
    assert line_rms_distance(fitted, truth[1]) < 0.1
    snap = snap_ops.line_snap(line)
    assert snap is not None and snap["kind"] == "valley" and snap["eps_px"] > 0 and snap["gamma"] > 0
    assert len(snap["edge_points"]) == len(snap["residuals"]) >= 20
    entry = installed("kanatani_addon.blender.problem").problem_line(line)
    assert isinstance(entry, dict) and len(entry["edge_points"]) >= 20
    # The other lines are untouched two-point marks.
    assert installed("kanatani_addon.blender.problem").problem_line(
        settings.line_sets[0].lines[0]
    ) == pytest.approx(_line_segment(settings.line_sets[0].lines[0]).tolist())
    # Moving an endpoint by hand makes the snap stale: the line is an ordinary mark again.
    assert bpy.ops.kanatani.move_endpoint(
        image_name=image.name, set_index=0, line_index=1, endpoint=0, co=(after[0] + 2.0, after[1])
    ) == {"FINISHED"}
    assert snap_ops.line_snap(line) is None
    assert isinstance(installed("kanatani_addon.blender.problem").problem_line(line), list)
    assert snap_ops.edge_points_for_overlay(image) == []


def test_snap_all_then_solve_gives_the_focal_length(empty_scene, board_render):
    snap_ops = installed("kanatani_addon.blender.snap_ops")
    cam, grey = board_render
    image = _image_from_array("snap_all", grey.astype(np.float32))
    truth = _add_grid_line_marks(image, cam, np.random.default_rng(2))
    assert bpy.ops.kanatani.snap_all(image_name=image.name) == {"FINISHED"}
    lines = [line for s in image.kanatani.line_sets for line in s.lines]
    for line, seg in zip(lines, truth, strict=True):
        ends = _line_segment(line)
        fitted = np.cross(np.append(ends[:2], 1.0), np.append(ends[2:], 1.0))
        assert line_rms_distance(fitted / np.hypot(*fitted[:2]), seg) < 0.1
    assert len(snap_ops.edge_points_for_overlay(image)) == 6
    # The snapped lines as edge-point lines: Appendix A with the measured eps, gamma and w.
    problem = {
        "image_size": list(image.size),
        "lines": {
            "x": [
                installed("kanatani_addon.blender.problem").problem_line(line)
                for line in image.kanatani.line_sets[0].lines
            ],
            "y": [
                installed("kanatani_addon.blender.problem").problem_line(line)
                for line in image.kanatani.line_sets[1].lines
            ],
        },
    }
    nvector = installed("kanatani_addon.nvector")
    result = nvector.solve_problem(problem)
    assert abs(result["focal_px"] / F_TRUE - 1) < 0.003
    assert abs(result["focal_px"] - F_TRUE) < 3.0 * result["focal_std_px"]
    # The add-on's own solve fits the same edge points (the data model's edge-point lines).
    assert bpy.ops.kanatani.solve(image_name=image.name) == {"FINISHED"}
    own = json.loads(image.kanatani.result_json)
    assert own["focal_px"] == pytest.approx(result["focal_px"], rel=1e-9)
    assert own["focal_std_px"] == pytest.approx(result["focal_std_px"], rel=1e-9)


def test_snap_all_in_grid_mode_refines_the_nine_points(empty_scene, board_render):
    cam, grey = board_render
    image = _image_from_array("snap_grid", grey.astype(np.float32))
    image.kanatani.mode = "GRID"
    truth = cam.project(grid_points_board())
    rng = np.random.default_rng(4)
    for i, p in enumerate(truth):
        q = p + rng.uniform(-2.5, 2.5, 2)
        assert bpy.ops.kanatani.set_grid_point(image_name=image.name, index=i, co=q) == {"FINISHED"}
    assert bpy.ops.kanatani.snap_all(image_name=image.name) == {"FINISHED"}
    got = np.array([tuple(p.co) for p in image.kanatani.grid_points])
    assert np.max(np.hypot(*(got - truth).T)) < 0.15
    result = json.loads(image.kanatani.result_json)
    assert abs(result["focal_px"] / F_TRUE - 1) < 0.003


def test_snap_after_edit_snaps_and_reports(empty_scene, board_render):
    snap_ops = installed("kanatani_addon.blender.snap_ops")
    cam, grey = board_render
    image = _image_from_array("release", grey.astype(np.float32))
    _add_grid_line_marks(image, cam, np.random.default_rng(5))
    assert snap_ops.line_snap(image.kanatani.line_sets[0].lines[0]) is None
    message = snap_ops.snap_after_edit(image, 0, 0)
    assert message.startswith("Snapped to a dark line")
    assert snap_ops.line_snap(image.kanatani.line_sets[0].lines[0]) is not None
    # A failure comes back as a sentence, the mark unchanged.
    line = image.kanatani.line_sets[0].lines[2]
    line.p1, line.p2 = (5.0, 5.0), (60.0, 8.0)
    assert "No edge was found" in snap_ops.snap_after_edit(image, 0, 2)
    assert tuple(line.p1) == (5.0, 5.0)


def test_snap_refusals_are_sentences_and_change_nothing(empty_scene, board_render):
    cam, grey = board_render
    image = _image_from_array("refuse", grey.astype(np.float32))
    assert bpy.ops.kanatani.add_line_set(image_name=image.name, axis="X") == {"FINISHED"}
    text = call_error(bpy.ops.kanatani.snap_line, image_name=image.name)
    assert "has no lines to snap" in text
    assert bpy.ops.kanatani.add_line(image_name=image.name, p1=(5.0, 5.0), p2=(80.0, 9.0)) == {"FINISHED"}
    before = marks_snapshot(image)
    text = call_error(bpy.ops.kanatani.snap_line, image_name=image.name, set_index=0, line_index=0)
    assert text.startswith("No edge was found") and text.endswith(".")
    assert marks_snapshot(image) == before
    assert "no image named" in call_error(bpy.ops.kanatani.snap_all, image_name="nope").lower()
    flat = _image_from_array("flat", np.full((120, 160), 0.5, np.float32))
    text = call_error(bpy.ops.kanatani.detect_board, image_name=flat.name)
    assert "No calibration board was found" in text
    text = call_error(
        bpy.ops.kanatani.detect_board, image_name=flat.name, pattern="CHESSBOARD", pattern_size=(9, 0)
    )
    assert "Give both chessboard sizes" in text


# ---------------------------------------------------------------------------------------------- detection


def test_detect_board_marks_the_rendered_sample_board(empty_scene):
    """samples/board/board.png (Cycles render, known camera): the nine points within 0.1 px of the truth."""
    truth = load_truth("board")
    image = bpy.data.images.load(os.path.join(SAMPLES, "board", "board.png"))
    assert bpy.ops.kanatani.detect_board(image_name=image.name) == {"FINISHED"}
    settings = image.kanatani
    assert settings.mode == "GRID" and all(p.is_set for p in settings.grid_points)
    got = np.array([tuple(p.co) for p in settings.grid_points])
    assert np.max(np.hypot(*(got - np.array(truth["board_points_px"])[:9]).T)) < 0.1
    result = json.loads(settings.result_json)
    assert abs(result["focal_px"] / truth["focal_px"] - 1) < 0.003
    # The same board into line sets: six snapped lines with their edge points.
    snap_ops = installed("kanatani_addon.blender.snap_ops")
    assert bpy.ops.kanatani.detect_board(image_name=image.name, target="LINES") == {"FINISHED"}
    assert settings.mode == "LINES"
    assert [len(s.lines) for s in settings.line_sets] == [3, 3]
    assert all(snap_ops.line_snap(line) is not None for s in settings.line_sets for line in s.lines)
    assert abs(json.loads(settings.result_json)["focal_px"] / truth["focal_px"] - 1) < 0.003


def test_detect_board_fills_line_sets_from_a_chessboard(empty_scene):
    position = (7.5, -4.0, 9.0)
    cam = Camera(F_TRUE, SIZE, roll(look_at_rotation(position, target=(4, 2.5, 0)), 10), position)
    grey = render(cam, chessboard_shade, ss=4, blur_px=0.8, noise=0.01, seed=4) / 255.0
    image = _image_from_array("chess", grey.astype(np.float32))
    assert bpy.ops.kanatani.detect_board(image_name=image.name, pattern_size=(9, 6)) == {"FINISHED"}
    settings = image.kanatani
    assert settings.mode == "LINES"
    sets = {s.axis: s for s in settings.line_sets}
    assert len(sets["X"].lines) == 6 and len(sets["Y"].lines) == 9
    result = json.loads(settings.result_json)
    assert abs(result["focal_px"] / F_TRUE - 1) < 0.003
    # X runs rightwards on screen and Z = X x Y faces the camera (the board's front is seen).
    x0 = _line_segment(sets["X"].lines[0])
    assert x0[2] > x0[0]
    assert not any("left-handed" in w for w in result.get("warnings", []))


# --------------------------------------------------------------------------- a Blender render with noise/blur


@pytest.fixture(scope="module")
def cycles_board(tmp_path_factory):
    """The board rendered by scripts/render_board.py in this Blender (Cycles), blurred and noisy."""
    sys.path.insert(0, os.path.join(ROOT, "scripts"))
    try:
        import render_board
    except ImportError:
        pytest.skip("scripts/render_board.py is not available")
    out = tmp_path_factory.mktemp("cycles") / "board.png"
    cam = render_board.camera_matrix_from_view(
        tilt_deg=50.0, azimuth_deg=-125.0, roll_deg=6.0, distance=5.0, target=(-0.12, -0.2, 0.0)
    )
    truth = render_board.render_board(
        str(out),
        640,
        480,
        focal_px=620.0,
        camera_matrix_world=cam,
        samples=16,
        noise_sigma=4.0,
        blur_sigma=1.0,
        seed=3,
    )
    return out, truth


def test_snapping_on_a_noisy_blurred_cycles_render(empty_scene, cycles_board):
    path, truth = cycles_board
    image = bpy.data.images.load(str(path))
    pts = np.array(truth["board_points_px"])[:9]
    rng = np.random.default_rng(6)
    segs = [np.concatenate([pts[a], pts[b]]) for a, b in ((0, 2), (7, 3), (6, 4), (6, 0), (5, 1), (4, 2))]
    for axis, chunk in (("X", segs[:3]), ("Y", segs[3:])):
        assert bpy.ops.kanatani.add_line_set(image_name=image.name, axis=axis) == {"FINISHED"}
        for seg in chunk:
            mark = perturb_segment(seg, rng)
            assert bpy.ops.kanatani.add_line(image_name=image.name, p1=mark[:2], p2=mark[2:]) == {"FINISHED"}
    assert bpy.ops.kanatani.snap_all(image_name=image.name) == {"FINISHED"}
    errors = []
    for line, seg in zip([line for s in image.kanatani.line_sets for line in s.lines], segs, strict=True):
        ends = _line_segment(line)
        fitted = np.cross(np.append(ends[:2], 1.0), np.append(ends[2:], 1.0))
        errors.append(line_rms_distance(fitted / np.hypot(*fitted[:2]), seg))
    assert math.sqrt(np.mean(np.square(errors))) < 0.1
    result = json.loads(image.kanatani.result_json)
    assert abs(result["focal_px"] / truth["focal_px"] - 1) < 0.003
