# SPDX-License-Identifier: GPL-3.0-or-later
"""Detect Lines (blender/detect_ops.py) through the installed extension, the rejected segments of the
overlay, and ``blender -c kanatani_calibration detect PHOTO -o PROBLEM.json``."""

import json
import os

import bpy
import numpy as np
import pytest
from blender_test_support import SAMPLES, call_error, installed, load_truth, marks_snapshot, undo_step
from test_panels import _context, _draw

OPS = bpy.ops.kanatani
BOARD_PNG = os.path.join(SAMPLES, "board", "board.png")


def board_image(name="board photo", clutter=False):
    """The board sample's photo as a packed image without marks (optionally with a diagonal bar that
    belongs to no set)."""
    photo = bpy.data.images.load(BOARD_PNG, check_existing=False)
    w, h = photo.size
    buf = np.empty(w * h * 4, np.float32)
    photo.pixels.foreach_get(buf)
    bpy.data.images.remove(photo)
    rgba = buf.reshape(h, w, 4)[::-1].copy()  # row 0 at the top
    if clutter:
        y, x = np.mgrid[0:h, 0:w] + 0.5
        # a bright bar from (80, 900) to (420, 620), 6 px wide: not along the board's axes
        p, q = np.array([80.0, 900.0]), np.array([420.0, 620.0])
        d = (q - p) / np.linalg.norm(q - p)
        t = (x - p[0]) * d[0] + (y - p[1]) * d[1]
        n = np.abs(-(x - p[0]) * d[1] + (y - p[1]) * d[0])
        bar = (t > 0) & (t < np.linalg.norm(q - p)) & (n < 3.0)
        rgba[bar, :3] = 0.95
    image = bpy.data.images.new(name, w, h, alpha=True)
    image.pixels.foreach_set(rgba[::-1].reshape(-1))
    image.pack()
    image.kanatani.live_solve = True
    return image


@pytest.fixture
def board(scene):
    if not os.path.isfile(BOARD_PNG):
        pytest.skip("no board sample image")
    return board_image()


def test_detect_lines_marks_the_board_as_editable_edge_point_lines_and_solves(board):
    truth = load_truth("board")
    assert OPS.detect_lines(image_name=board.name) == {"FINISHED"}
    settings = board.kanatani
    assert settings.mode == "LINES"
    assert sorted(s.axis for s in settings.line_sets) == ["X", "Y"]
    assert all(len(s.lines) >= 3 for s in settings.line_sets)
    assert all(len(line.edge_points) >= 3 for s in settings.line_sets for line in s.lines)
    result = json.loads(settings.result_json)
    assert result["focal_px"] == pytest.approx(truth["focal_px"], rel=0.01)
    assert installed("kanatani_addon.blender.problem").result_is_current(board)
    store = board.kanatani_detection
    assert store.summary.startswith("Detected 2 line sets (") and store.summary.endswith(" s.")
    text = _draw(installed("kanatani_addon.blender.panels").KANATANI_PT_image, _context(board)).text()
    assert "has no pixels" not in text


def test_detect_lines_is_one_undo_step_and_keeps_the_other_settings(board):
    settings = board.kanatani
    settings.live_solve = False
    settings.line_noise_px = 0.7
    settings.reference = "ORIGIN"
    settings.reference_origin = (640.0, 480.0)
    settings.reference_origin_is_set = True
    line_set = settings.line_sets.add()
    line_set.axis = "X"
    line = line_set.lines.add()
    line.p1, line.p2 = (10.0, 10.0), (100.0, 20.0)
    before = marks_snapshot(board)
    name = board.name
    undo_step("before detect")
    assert OPS.detect_lines(image_name=name) == {"FINISHED"}
    undo_step("after detect")
    settings = bpy.data.images[name].kanatani
    assert settings.line_noise_px == pytest.approx(0.7) and settings.reference == "ORIGIN"
    assert tuple(settings.reference_origin) == (640.0, 480.0) and settings.reference_origin_is_set
    assert sum(len(s.lines) for s in settings.line_sets) > 1
    assert not settings.result_json  # live solve is off
    bpy.ops.ed.undo()
    assert marks_snapshot(bpy.data.images[name]) == before


def test_detect_lines_on_a_blank_image_says_why_and_changes_nothing(scene):
    image = bpy.data.images.new("blank", 320, 240)
    before = marks_snapshot(image)
    message = call_error(OPS.detect_lines, image_name=image.name)
    assert message.endswith(".") and "Traceback" not in message
    assert marks_snapshot(image) == before and not image.kanatani_detection.summary


def test_the_rejected_segments_are_stored_and_drawn_on_request(scene):
    if not os.path.isfile(BOARD_PNG):
        pytest.skip("no board sample image")
    image = board_image("cluttered board", clutter=True)
    assert OPS.detect_lines(image_name=image.name) == {"FINISHED"}
    store = image.kanatani_detection
    rejected = np.asarray(json.loads(store.rejected_json)).reshape(-1, 4)
    assert len(rejected) >= 1
    # the bar is among them: a segment along its direction near its middle
    d = np.array([340.0, -280.0]) / np.hypot(340.0, -280.0)
    seg_d = rejected[:, 2:] - rejected[:, :2]
    along = np.abs(seg_d @ d) / np.linalg.norm(seg_d, axis=1)
    assert np.any(along > 0.99)
    detect_ops = installed("kanatani_addon.blender.detect_ops")
    assert detect_ops.rejected_segments(image) is None  # off by default
    store.show_rejected = True
    shown = detect_ops.rejected_segments(image)
    assert np.allclose(shown, rejected)
    ui = installed("kanatani_addon.ui.overlay")
    drawn = ui.rejected_segments(shown, (0.0, 0.0, 1280.0, 960.0))
    assert len(drawn) == len(shown) and {s.kind for s in drawn} == {"rejected_segment"}
    layout = _draw(installed("kanatani_addon.blender.panels").KANATANI_PT_image, _context(image))
    assert ("prop", "KANATANI_PG_detection", "show_rejected") in layout.log
    assert "kanatani.detect_lines" in layout.operators()


# --- blender -c kanatani_calibration detect ---------------------------------------------------------------


@pytest.fixture
def cli(extension):
    return installed("kanatani_addon.blender.cli")


def test_the_blender_command_detects_in_a_jpeg(cli, scene, tmp_path, capsys):
    if not os.path.isfile(BOARD_PNG):
        pytest.skip("no board sample image")
    photo = bpy.data.images.load(BOARD_PNG, check_existing=False)
    jpeg = tmp_path / "board.jpg"
    scene.render.image_settings.file_format = "JPEG"
    scene.render.image_settings.quality = 95
    photo.save_render(str(jpeg), scene=scene)
    bpy.data.images.remove(photo)
    out = tmp_path / "problem.json"
    capsys.readouterr()
    assert cli.run(["detect", str(jpeg), "-o", str(out)]) == 0
    problem = json.loads(out.read_text())
    assert problem["image_size"] == [1280, 960] and set(problem["lines"]) == {"x", "y"}
    summary = json.loads(capsys.readouterr().out)
    assert summary["sets"] == {k: len(v) for k, v in problem["lines"].items()}
    assert cli.run(["detect", str(jpeg), "-o", str(out), "--solve"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["focal_px"] == pytest.approx(load_truth("board")["focal_px"], rel=0.01)
    assert not [i for i in bpy.data.images if i.filepath and i.filepath.endswith("board.jpg")]


@pytest.mark.parametrize(
    "content,fragment",
    [(None, "no such file"), (b"not an image at all", "Blender cannot open it"), ("dir", "is a directory")],
)
def test_the_blender_command_gives_one_error_line_for_a_bad_file(cli, tmp_path, capsys, content, fragment):
    path = tmp_path / "photo.jpg"
    if content == "dir":
        path.mkdir()
    elif content is not None:
        path.write_bytes(content)
    assert cli.run(["detect", str(path), "-o", str(tmp_path / "p.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and fragment in err[0], err
    assert not (tmp_path / "p.json").exists()
