# SPDX-License-Identifier: GPL-3.0-or-later
"""Edge-point lines on a line mark: stored, solved, saved, undone, and given up when the user moves an end."""

import json

import bpy
import numpy as np
import pytest
from blender_test_support import installed, load_sample, marks_snapshot, undo_step

OPS = bpy.ops.kanatani


@pytest.fixture
def edge_marks(extension):
    return installed("kanatani_addon.blender.edge_marks")


@pytest.fixture
def problem(extension):
    return installed("kanatani_addon.blender.problem")


def _focal(image):
    return json.loads(image.kanatani.result_json)["focal_px"]


def test_the_chessboard_lines_keep_their_corners(scene, problem):
    image = load_sample("opencv_left11")
    counts = sorted({len(line.edge_points) for s in image.kanatani.line_sets for line in s.lines})
    assert counts == [6, 9]  # rows of 9 corners, columns of 6
    entry = problem.problem_from_image(image)["lines"]["x"][0]
    assert set(entry) == {"edge_points", "endpoints"} and len(entry["edge_points"]) == 9


def test_a_result_is_current_for_exactly_its_edge_points(scene, problem):
    image = load_sample("opencv_left11")
    assert problem.result_is_current(image)
    image.kanatani.live_solve = False
    point = image.kanatani.line_sets[1].lines[4].edge_points[2]
    x, y = point.co
    point.co = (x + 0.01, y)
    assert not problem.result_is_current(image) and not problem.shown_result_is_current(image)
    point.co = (x, y)
    assert problem.result_is_current(image) and problem.shown_result_is_current(image)


def test_a_solve_stores_the_digest_of_the_marks_without_building_them_again(scene, problem):
    """solved_marks_digest (from the strict problem a solve uses) is marks_digest (the non-strict digest
    form of the marks): for edge-point lines and for two-point lines."""
    for sample in ("opencv_left11", "board_lines"):
        image = load_sample(sample)
        built = problem.problem_from_image(image)
        assert problem.solved_marks_digest(built) == problem.marks_digest(image), sample
        assert image.kanatani.result_digest == problem.marks_digest(image), sample


def test_the_digest_shown_follows_every_change_once(scene, problem):
    image = load_sample("opencv_left11")
    name = image.name
    settings = image.kanatani
    settings.live_solve = False
    first = problem.cached_marks_digest(image)
    assert first == problem.marks_digest(image) and problem.shown_result_is_current(image)
    undo_step("before the edit")
    line = settings.line_sets[0].lines[0]
    line.p1 = (line.p1[0] + 1.0, line.p1[1])  # a hand-moved endpoint: a two-point line now
    assert problem.cached_marks_digest(image) == problem.marks_digest(image) != first
    assert not problem.shown_result_is_current(image)
    settings.line_sets[1].lines.remove(0)  # a collection edit from a script (no update callback)
    assert problem.cached_marks_digest(image) == problem.marks_digest(image)
    undo_step("after the edit")
    bpy.ops.ed.undo()
    image = bpy.data.images[name]
    assert problem.cached_marks_digest(image) == problem.marks_digest(image) == first  # undone


def test_moving_an_endpoint_by_hand_makes_a_two_point_line(scene, problem):
    image = load_sample("opencv_left11")
    settings = image.kanatani
    line = settings.line_sets[0].lines[0]
    f_edges = _focal(image)
    p2 = tuple(line.p2)
    # writing the value it has is no edit
    line.p2 = p2
    assert len(line.edge_points) == 9
    assert OPS.move_endpoint(
        image_name=image.name, set_index=0, line_index=0, endpoint=1, co=(p2[0] + 0.5, p2[1] - 0.25)
    ) == {"FINISHED"}
    line = settings.line_sets[0].lines[0]
    assert len(line.edge_points) == 0 and line.edge_kind == ""
    entry = problem.problem_from_image(image)["lines"]["x"][0]
    assert entry == pytest.approx([*line.p1, p2[0] + 0.5, p2[1] - 0.25], abs=1e-4)
    assert _focal(image) != f_edges  # re-solved live with the two-point line
    # a field edited in the panel is a hand edit too
    other = settings.line_sets[1].lines[2]
    assert len(other.edge_points) == 6
    other.p1 = (other.p1[0] + 1.0, other.p1[1])
    assert len(other.edge_points) == 0
    assert isinstance(problem.problem_from_image(image)["lines"]["y"][2], list)


def test_edge_points_written_by_code(scene, edge_marks, problem):
    image = bpy.data.images.new("photo", 800, 600)
    image.kanatani.live_solve = False
    assert OPS.add_line(image_name=image.name, p1=(0, 0), p2=(10, 10)) == {"FINISHED"}
    line = image.kanatani.line_sets[0].lines[0]
    points = [(100.0, 200.0), (300.0, 201.0), (500.0, 201.0), (700.0, 200.0)]
    edge_marks.set_edge_points(line, points, kind="step")
    assert line.edge_kind == "step"
    assert np.array_equal(edge_marks.line_edge_points(line), np.array(points, dtype=np.float32))
    # the fitted endpoints: the extreme points projected onto the least-squares line y = 200.5
    assert (tuple(line.p1), tuple(line.p2)) == ((100.0, 200.5), (700.0, 200.5))
    assert np.allclose(edge_marks.edge_point_residuals(points), [-0.5, 0.5, 0.5, -0.5], atol=1e-12)
    edge_marks.set_edge_points(line, points[::-1], endpoints=(700, 200, 100, 200))
    assert (tuple(line.p1), tuple(line.p2)) == ((700.0, 200.0), (100.0, 200.0))
    assert problem.problem_line(line) == {
        "edge_points": [list(p) for p in points[::-1]],
        "endpoints": [700.0, 200.0, 100.0, 200.0],
    }
    before = marks_snapshot(image)
    for bad, message in (
        (points[:2], "at least 3 edge points, not 2"),
        ([(1.0, 1.0)] * 3, "all coincide"),
        ([(1.0, 1.0), (2.0, float("nan")), (3.0, 3.0)], "non-finite"),
    ):
        with pytest.raises(installed("kanatani_addon.nvector").CalibrationError, match=message):
            edge_marks.set_edge_points(line, bad)
    assert marks_snapshot(image) == before
    # endpoints moved without the update (foreach_set): the edge points no longer count
    image.kanatani.line_sets[0].lines.foreach_set("p1", [710.0, 200.0])
    assert edge_marks.line_edge_points(line) is None
    assert problem.problem_line(line) == [710.0, 200.0, 100.0, 200.0]
    edge_marks.clear_edge_points(line)
    assert len(line.edge_points) == 0


def test_edge_points_are_saved_and_follow_undo(scene, tmp_path, problem):
    image = load_sample("opencv_left11")
    image_name = image.name
    before = problem.problem_from_image(image)
    undo_step("loaded")
    assert OPS.move_endpoint(
        image_name=image_name, set_index=0, line_index=3, endpoint=0, co=(300.0, 70.0)
    ) == {"FINISHED"}
    undo_step("moved")
    assert len(bpy.data.images[image_name].kanatani.line_sets[0].lines[3].edge_points) == 0
    bpy.ops.ed.undo()
    image = bpy.data.images[image_name]
    assert len(image.kanatani.line_sets[0].lines[3].edge_points) == 9
    assert problem.problem_from_image(image) == before
    bpy.ops.ed.redo()
    assert len(bpy.data.images[image_name].kanatani.line_sets[0].lines[3].edge_points) == 0
    bpy.ops.ed.undo()
    snapshot = marks_snapshot(bpy.data.images[image_name])
    path = str(tmp_path / "edges.blend")
    assert bpy.ops.wm.save_as_mainfile(filepath=path) == {"FINISHED"}
    bpy.ops.wm.open_mainfile(filepath=path)
    image = bpy.data.images[image_name]
    assert marks_snapshot(image) == snapshot
    assert problem.problem_from_image(image) == before
    # after reload the edge points still give way to a hand edit
    assert OPS.move_endpoint(
        image_name=image_name, set_index=1, line_index=0, endpoint=1, co=(400.0, 300.0)
    ) == {"FINISHED"}
    assert len(bpy.data.images[image_name].kanatani.line_sets[1].lines[0].edge_points) == 0
