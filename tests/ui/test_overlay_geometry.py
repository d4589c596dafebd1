# SPDX-License-Identifier: GPL-3.0-or-later
"""The overlay's geometry: colours by axis, lines extended to their vanishing points, clipping, the horizon,
the grid hint and the board reprojected through the solved camera (pure numpy: runs without bpy)."""

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from kanatani_addon.ui import overlay as ov
from kanatani_addon.ui.tool import (
    Event,
    LineSetMarks,
    MarkingTool,
    Marks,
)

ROOT = Path(__file__).resolve().parents[2]

SIZE = (800, 600)
F = 700.0
PP = (400.0, 300.0)


def nvector_of(point):
    """N-vector of an image point (Eq. 10): N[(x - cx, y - cy, f)]."""
    m = np.array([point[0] - PP[0], point[1] - PP[1], F])
    return (m / np.linalg.norm(m)).tolist()


def segment_towards(vp, start, t):
    """A segment from ``start`` a fraction ``t`` of the way toward the image point ``vp``."""
    return (start[0], start[1], start[0] + t * (vp[0] - start[0]), start[1] + t * (vp[1] - start[1]))


VP_X = (1500.0, 250.0)  # to the right, outside the image but inside the default extent
VP_Y = (-300.0, 200.0)  # to the left


def result_with(vps, horizon=None):
    res = {"focal_px": F, "principal_point": list(PP), "image_size": list(SIZE), "vanishing_points": {}}
    for key, point in vps.items():
        res["vanishing_points"][key] = {"nvector": nvector_of(point), "image_px": list(point)}
    if horizon is not None:
        res["horizon"] = {"nvector": horizon}
    return res


def marks_toward(vp_x=VP_X, vp_y=VP_Y, order=("X", "Y")):
    sets = {
        "X": LineSetMarks(
            "X", (segment_towards(vp_x, (100.0, 100.0), 0.2), segment_towards(vp_x, (100.0, 500.0), 0.25))
        ),
        "Y": LineSetMarks(
            "Y", (segment_towards(vp_y, (700.0, 80.0), 0.3), segment_towards(vp_y, (650.0, 520.0), 0.2))
        ),
    }
    return Marks(line_sets=tuple(sets[a] for a in order), image_size=SIZE)


def collinear(p, q, r, tol=1e-6):
    """True when r lies on the line through p and q (distance below tol pixels)."""
    d = np.subtract(q, p)
    n = np.hypot(*d)
    return abs(d[0] * (r[1] - p[1]) - d[1] * (r[0] - p[0])) / n < tol


# --- colours ---------------------------------------------------------------------------------------------


def test_lines_take_their_sets_axis_colour_whatever_the_set_order():
    marks = marks_toward(order=("Y", "X"))
    lines = [s for s in ov.build_overlay(marks).segments if s.kind == "line"]
    assert [s.color for s in lines] == [ov.AXIS_COLORS["Y"]] * 2 + [ov.AXIS_COLORS["X"]] * 2
    z = Marks(line_sets=(LineSetMarks("Z", ((10.0, 10.0, 20.0, 300.0),)),), image_size=SIZE)
    assert [s.color for s in ov.build_overlay(z).segments if s.kind == "line"] == [ov.AXIS_COLORS["Z"]]
    assert ov.AXIS_COLORS == {
        "X": (1.0, 0.2, 0.322, 1.0),
        "Y": (0.545, 0.863, 0.0, 1.0),
        "Z": (0.157, 0.565, 1.0, 1.0),
    }


def test_every_endpoint_gets_a_handle_in_its_set_colour():
    marks = marks_toward()
    handles = ov.build_overlay(marks).of_kind("handle")
    expected = [(ln[i], ln[i + 1]) for s in marks.line_sets for ln in s.lines for i in (0, 2)]
    assert sorted(h.center for h in handles) == sorted(expected)
    assert {h.color for h in handles} == {ov.AXIS_COLORS["X"], ov.AXIS_COLORS["Y"]}


def test_the_active_set_is_drawn_wider():
    marks = replace(marks_toward(), active_set=1)
    widths = {s.color: s.width for s in ov.build_overlay(marks).segments if s.kind == "line"}
    assert widths[ov.AXIS_COLORS["Y"]] > widths[ov.AXIS_COLORS["X"]]


# --- extensions and vanishing points ---------------------------------------------------------------------


def test_extension_lines_run_from_each_segment_to_its_vanishing_point():
    marks = marks_toward()
    out = ov.build_overlay(marks, result_with({"x": VP_X, "y": VP_Y}))
    ext = out.of_kind("extension")
    assert len(ext) == 4
    for seg, (axis, line) in zip(ext, [(s.axis, ln) for s in marks.line_sets for ln in s.lines], strict=True):
        vp = VP_X if axis == "X" else VP_Y
        assert seg.p2 == pytest.approx(vp, abs=1e-9)  # ends exactly at the VP
        assert seg.p1 == pytest.approx(line[2:], abs=1e-9)  # from the endpoint nearer the VP
        assert collinear(line[:2], line[2:], seg.p2)  # along the marked line
        assert seg.color[:3] == ov.AXIS_COLORS[axis][:3] and seg.color[3] < 1.0
    vps = out.of_kind("vanishing_point")
    assert sorted(d.center for d in vps) == sorted([VP_X, VP_Y])
    labels = {lab.text: lab.position for lab in out.of_kind("vanishing_label")}
    assert labels == {"VP X": VP_X, "VP Y": VP_Y}


def test_a_vanishing_point_outside_the_extent_is_not_drawn_and_its_lines_stop_at_the_extent():
    far = (20000.0, 400.0)
    marks = replace(
        marks_toward(),
        line_sets=(
            LineSetMarks(
                "X", (segment_towards(far, (100.0, 100.0), 0.02), segment_towards(far, (100.0, 500.0), 0.03))
            ),
            marks_toward().line_sets[1],
        ),
    )
    out = ov.build_overlay(marks, result_with({"x": far, "y": VP_Y}))
    assert [d.center for d in out.of_kind("vanishing_point")] == [VP_Y]
    rect = ov.default_extent(SIZE)
    for seg, line in zip(out.of_kind("extension")[:2], marks.line_sets[0].lines, strict=True):
        assert seg.p2[0] == pytest.approx(rect[2], abs=1e-9)  # clipped at the right edge
        assert collinear(line[:2], line[2:], seg.p2)  # still pointing at the VP
        assert collinear(seg.p1, seg.p2, far, tol=1e-4)


def test_the_vanishing_point_comes_from_the_nvector_when_image_px_is_missing():
    res = result_with({"x": VP_X})
    res["vanishing_points"]["x"]["image_px"] = None
    kind, point = ov.vanishing_point(res, "x", SIZE)
    assert kind == "point" and point == pytest.approx(VP_X, abs=1e-9)


def test_a_vanishing_point_at_infinity_gives_parallel_extension_lines():
    res = {
        "focal_px": F,
        "principal_point": list(PP),
        "vanishing_points": {"x": {"nvector": [1.0, 0.0, 0.0], "image_px": None}},
    }
    assert ov.vanishing_point(res, "x", SIZE) == ("direction", (1.0, 0.0))
    marks = Marks(line_sets=(LineSetMarks("X", ((100.0, 200.0, 300.0, 201.0),)),), image_size=SIZE)
    ext = ov.build_overlay(marks, res).of_kind("extension")
    rect = ov.default_extent(SIZE)
    assert len(ext) == 2
    for seg in ext:
        assert seg.p1[1] == pytest.approx(seg.p2[1], abs=1e-9)  # horizontal, like the VP direction
    assert {round(seg.p2[0], 6) for seg in ext} == {rect[0], rect[2]}
    assert ov.build_overlay(marks, res).of_kind("vanishing_point") == []


def test_before_a_solve_each_line_is_extended_both_ways_across_the_extent():
    marks = Marks(line_sets=(LineSetMarks("Y", ((100.0, 100.0, 200.0, 150.0),)),), image_size=SIZE)
    ext = ov.build_overlay(marks).of_kind("extension")
    rect = ov.default_extent(SIZE)
    assert len(ext) == 2
    assert ext[0].p1 == (200.0, 150.0) and ext[1].p1 == (100.0, 100.0)
    for seg in ext:
        assert collinear((100.0, 100.0), (200.0, 150.0), seg.p2)
        assert any(abs(seg.p2[i] - rect[j]) < 1e-9 for i, j in ((0, 0), (0, 2), (1, 1), (1, 3)))


def test_a_stale_result_is_faded():
    marks = marks_toward()
    fresh = ov.build_overlay(marks, result_with({"x": VP_X}))
    stale = ov.build_overlay(marks, result_with({"x": VP_X}), result_stale=True)
    assert stale.of_kind("vanishing_point")[0].color[3] < fresh.of_kind("vanishing_point")[0].color[3]
    assert stale.of_kind("extension")[0].color[3] < fresh.of_kind("extension")[0].color[3]
    assert stale.of_kind("line")[0].color == fresh.of_kind("line")[0].color  # the marks are not faded


# --- horizon ---------------------------------------------------------------------------------------------


def test_the_horizon_passes_through_both_vanishing_points_and_is_clipped():
    res = result_with({"x": VP_X, "y": VP_Y})  # no horizon entry: from m_x x m_y
    out = ov.build_overlay(marks_toward(), res)
    (seg,) = out.of_kind("horizon")
    assert collinear(seg.p1, seg.p2, VP_X, tol=1e-6) and collinear(seg.p1, seg.p2, VP_Y, tol=1e-6)
    rect = ov.default_extent(SIZE)
    assert seg.p1[0] == pytest.approx(rect[0]) and seg.p2[0] == pytest.approx(rect[2])
    n = np.cross(nvector_of(VP_X), nvector_of(VP_Y))
    for p in (seg.p1, seg.p2):  # Eq. 11: n . (x - cx, y - cy, f) = 0 on the line
        assert abs(np.dot(n, [p[0] - PP[0], p[1] - PP[1], F])) < 1e-9 * F
    assert len(out.of_kind("horizon_label")) == 1


def test_the_horizon_entry_of_the_result_is_used_and_a_horizon_at_infinity_is_skipped():
    res = result_with({}, horizon=[0.0, 1.0, 0.0])  # the line y = cy
    (seg,) = ov.build_overlay(marks_toward(), res).of_kind("horizon")
    assert seg.p1[1] == pytest.approx(PP[1]) and seg.p2[1] == pytest.approx(PP[1])
    res = result_with({}, horizon=[0.0, 0.0, 1.0])  # fronto-parallel plane: no horizon
    assert ov.horizon_line(res, SIZE) is None
    assert ov.build_overlay(marks_toward(), res).of_kind("horizon") == []


# --- grid ------------------------------------------------------------------------------------------------


def grid_marks(count):
    pts = [(100.0 + 50 * (k % 3), 100.0 + 50 * (k // 3)) for k in range(count)] + [None] * (9 - count)
    return Marks(mode="GRID", grid_points=tuple(pts), image_size=SIZE)


def test_grid_points_are_labelled_and_the_next_point_is_hinted_at_the_cursor():
    marks = grid_marks(3)
    tool = MarkingTool()
    tool.handle(Event("MOVE", 420.0, 330.0), marks)
    out = ov.build_overlay(marks, None, tool.preview(marks))
    assert [(lab.text, lab.position) for lab in out.of_kind("grid_label")] == [
        ("P1", (100.0, 100.0)),
        ("P2", (150.0, 100.0)),
        ("P3", (200.0, 100.0)),
    ]
    (hint,) = out.of_kind("next_hint")
    assert hint.text == "P4" and hint.position == (420.0, 330.0)
    states = {text: state for text, _, _, state in out.grid_diagram}
    assert states == {
        "P1": "set",
        "P2": "set",
        "P3": "set",
        "P4": "next",
        "P5": "unset",
        "P6": "unset",
        "P7": "unset",
        "P8": "unset",
        "P9": "unset",
    }
    cells = {text: (c, r) for text, c, r, _ in out.grid_diagram}
    assert cells["P1"] == (0, 0) and cells["P4"] == (2, 1) and cells["P9"] == (1, 1) and cells["P7"] == (0, 2)


def test_no_next_hint_when_all_nine_are_placed_and_board_lines_are_coloured_by_axis():
    marks = grid_marks(9)
    out = ov.build_overlay(marks, None, MarkingTool().preview(marks))
    assert out.of_kind("next_hint") == []
    lines = out.of_kind("grid_line")
    assert len(lines) == 12  # six board lines of two segments
    assert sum(s.color[:3] == ov.AXIS_COLORS["X"][:3] for s in lines) == 6  # rows along X (P9 -> P4)
    assert sum(s.color[:3] == ov.AXIS_COLORS["Y"][:3] for s in lines) == 6


def test_a_dragged_grid_point_is_drawn_where_it_is_going():
    marks = grid_marks(2)
    tool = MarkingTool()
    tool.handle(Event("PRESS", 150.0, 100.0), marks)
    tool.handle(Event("MOVE", 160.0, 90.0), marks)
    out = ov.build_overlay(marks, None, tool.preview(marks))
    assert [d.center for d in out.of_kind("grid_point")] == [(100.0, 100.0), (160.0, 90.0)]


# --- the tool's preview ----------------------------------------------------------------------------------


def test_an_endpoint_drag_replaces_the_stored_line_by_the_preview():
    marks = marks_toward()
    line = marks.line_sets[1].lines[0]
    tool = MarkingTool()
    tool.handle(Event("PRESS", line[0], line[1]), marks)
    tool.handle(Event("MOVE", line[0] + 5.0, line[1] - 7.0), marks)
    out = ov.build_overlay(marks, None, tool.preview(marks))
    drawn = [(s.p1 + s.p2) for s in out.segments if s.kind in ("line", "preview")]
    assert tuple(line) not in drawn
    assert (line[0] + 5.0, line[1] - 7.0, line[2], line[3]) in drawn
    assert [s.color for s in out.of_kind("preview")] == [ov.AXIS_COLORS["Y"]]


def test_a_new_line_preview_takes_the_active_sets_colour():
    marks = replace(marks_toward(), active_set=1)
    tool = MarkingTool()
    tool.handle(Event("PRESS", 10.0, 580.0), marks)
    tool.handle(Event("MOVE", 90.0, 560.0), marks)
    (seg,) = ov.build_overlay(marks, None, tool.preview(marks)).of_kind("preview")
    assert seg.p1 == (10.0, 580.0) and seg.p2 == (90.0, 560.0) and seg.color == ov.AXIS_COLORS["Y"]


def test_reference_points_are_drawn_and_joined():
    marks = replace(marks_toward(), reference_origin=(300.0, 400.0), reference_point=(380.0, 420.0))
    out = ov.build_overlay(marks)
    assert [d.center for d in out.of_kind("reference")] == [(300.0, 400.0), (380.0, 420.0)]
    assert [lab.text for lab in out.of_kind("reference_label")] == ["origin", "point"]
    assert [(s.p1, s.p2) for s in out.of_kind("reference_line")] == [((300.0, 400.0), (380.0, 420.0))]


# --- clipping and projection -----------------------------------------------------------------------------


def test_clip_segment():
    rect = (0.0, 0.0, 10.0, 10.0)
    assert ov.clip_segment((-5.0, 5.0), (15.0, 5.0), rect) == ((0.0, 5.0), (10.0, 5.0))
    assert ov.clip_segment((2.0, 2.0), (3.0, 3.0), rect) == ((2.0, 2.0), (3.0, 3.0))
    assert ov.clip_segment((-5.0, -5.0), (-1.0, 20.0), rect) is None
    assert ov.clip_segment((11.0, 0.0), (11.0, 10.0), rect) is None
    p, q = ov.clip_line((5.0, 5.0), (1.0, 1.0), rect)
    assert p == pytest.approx((0.0, 0.0)) and q == pytest.approx((10.0, 10.0))
    p, q = ov.clip_ray((5.0, 5.0), (0.0, -3.0), rect)
    assert p == pytest.approx((5.0, 5.0)) and q == pytest.approx((5.0, 0.0))
    assert ov.clip_line((5.0, 5.0), (0.0, 0.0), rect) is None


def test_project_segment_clips_at_the_near_plane():
    rot = np.eye(3)  # scene axes = camera axes
    h = np.array([0.0, 0.0, -10.0])  # camera 10 units behind the origin, looking along +z
    a, b = np.array([1.0, 0.0, 0.0]), np.array([1.0, 0.0, -20.0])
    seg = ov.project_segment(a, b, rot, h, 100.0, (0.0, 0.0), 1.0)
    # the far end is behind the camera: cut at depth 1, where x = 1 projects to 100 px
    assert seg[0] == pytest.approx((10.0, 0.0)) and seg[1] == pytest.approx((100.0, 0.0))
    assert (
        ov.project_segment(
            np.array([0.0, 0.0, -11.0]), np.array([1.0, 0.0, -12.0]), rot, h, 100.0, (0.0, 0.0), 1.0
        )
        is None
    )


def test_nice_length():
    assert [ov.nice_length(v) for v in (0.37, 1.0, 4.99, 7.0, 23.0)] == [0.2, 1.0, 2.0, 5.0, 20.0]


# --- the board reprojected through a solved camera (the core's own results) ------------------------------


def solve(name):
    from kanatani_addon.nvector import solve_problem

    with open(ROOT / "samples" / "board" / name, encoding="utf-8") as fh:
        problem = json.load(fh)
    return problem, solve_problem(problem)


@pytest.mark.skipif(
    not (ROOT / "samples" / "board" / "board.problem.json").is_file(), reason="no board sample"
)
def test_the_solved_board_reprojects_onto_the_marked_grid_points():
    problem, result = solve("board.problem.json")
    points = [tuple(p) for p in problem["grid"]["points"]]
    marks = Marks(
        mode="GRID",
        grid_points=tuple(points),
        image_size=tuple(problem["image_size"]),
        square_size=problem["grid"].get("square_size", 1.0),
    )
    out = ov.build_overlay(marks, result)
    board = out.of_kind("board")
    assert len(board) == 6  # three rows and three columns of the 2 x 2 board
    ends = np.array([p for s in board for p in (s.p1, s.p2)])
    corners = np.array([points[i] for i in (0, 2, 7, 3, 6, 4, 0, 6, 1, 5, 2, 4)])
    assert np.abs(ends - corners).max() < 1e-6  # noise-free sample: exactly on the marks
    # the axes start at P9 and X, Y end at P4, P2 (one square along each axis)
    axes = {s.color[:3]: s for s in out.of_kind("axis")}
    x_axis, y_axis = axes[ov.AXIS_COLORS["X"][:3]], axes[ov.AXIS_COLORS["Y"][:3]]
    assert np.allclose(x_axis.p1, points[8], atol=1e-6) and np.allclose(x_axis.p2, points[3], atol=1e-6)
    assert np.allclose(y_axis.p2, points[1], atol=1e-6)
    assert len(out.of_kind("board_point")) == 9
    # the rows run toward VP X and the columns toward VP Y, from the end nearer to it
    ext = out.of_kind("extension")
    assert len(ext) == 6
    vp = {k: result["vanishing_points"][k]["image_px"] for k in ("x", "y")}
    for seg in ext:
        key = "x" if seg.color[:3] == ov.AXIS_COLORS["X"][:3] else "y"
        assert collinear(seg.p1, seg.p2, vp[key], tol=1e-6)
        assert any(np.allclose(seg.p1, p, atol=1e-9) for p in points)
    assert sum(np.allclose(seg.p2, vp["y"], atol=1e-6) for seg in ext) == 3  # inside the extent
    # VP Y (-600, -440) is within one image size of the image; VP X (2838, -801) is not
    assert [d.color for d in out.of_kind("vanishing_point")] == [ov.AXIS_COLORS["Y"]]
    assert len(out.of_kind("horizon")) == 1


@pytest.mark.skipif(
    not (ROOT / "samples" / "board" / "board_lines.problem.json").is_file(), reason="no board sample"
)
def test_in_line_mode_the_axes_reproject_where_the_core_says():
    problem, result = solve("board_lines.problem.json")
    sets = tuple(
        LineSetMarks(key.upper(), tuple(tuple(ln) for ln in lines)) for key, lines in problem["lines"].items()
    )
    marks = Marks(line_sets=sets, image_size=tuple(problem["image_size"]))
    out = ov.build_overlay(marks, result)
    tips = {s.color[:3]: s.p2 for s in out.of_kind("axis")}
    origin, x_tip, y_tip, z_tip = result["board_points_px"]
    for axis, tip in (("X", x_tip), ("Y", y_tip), ("Z", z_tip)):
        assert np.allclose(tips[ov.AXIS_COLORS[axis][:3]], tip, atol=1e-6)
    assert all(np.allclose(s.p1, origin, atol=1e-6) for s in out.of_kind("axis"))
    # the unit square of the X-Y plane in quarters: its edges along Y and X start at the origin
    board = out.of_kind("board")
    assert len(board) == 6
    assert np.allclose(board[0].p1, origin, atol=1e-6) and np.allclose(board[0].p2, y_tip, atol=1e-6)
    assert np.allclose(board[1].p1, origin, atol=1e-6) and np.allclose(board[1].p2, x_tip, atol=1e-6)
    # each marked line's extension ends at its set's vanishing point
    for seg in out.of_kind("extension"):
        key = "x" if seg.color[:3] == ov.AXIS_COLORS["X"][:3] else "y"
        vp = result["vanishing_points"][key]["image_px"]
        if ov.inside(vp, ov.default_extent(marks.image_size)):
            assert seg.p2 == pytest.approx(tuple(vp), abs=1e-6)
        else:
            assert collinear(seg.p1, seg.p2, vp, tol=1e-3)


def test_results_without_a_pose_or_focal_length_draw_no_reprojection():
    marks = marks_toward()
    assert ov.build_overlay(marks, {"focal_px": None}).of_kind("axis") == []
    assert ov.build_overlay(marks, {"focal_px": F, "rotation": np.eye(3).tolist()}).of_kind("axis") == []
    assert ov.build_overlay(marks, "not a dict").of_kind("axis") == []
    assert ov.solved_camera(
        {"rotation": np.eye(3).tolist(), "camera_position": None, "camera_matrix_world": np.eye(4).tolist()}
    )[1].tolist() == [0.0, 0.0, 0.0]


def test_an_estimated_principal_point_is_marked_and_a_given_one_is_not():
    res = result_with({"x": VP_X})
    assert ov.build_overlay(marks_toward(), res).of_kind("principal_point") == []
    res["principal_point_source"] = "estimated"
    res["principal_point"] = [410.5, 290.25]
    (disc,) = ov.build_overlay(marks_toward(), res).of_kind("principal_point")
    assert disc.center == (410.5, 290.25)


def test_the_default_extent_is_the_image_grown_by_its_size():
    assert ov.default_extent((800, 600)) == (-800.0, -600.0, 1600.0, 1200.0)
    assert ov.union_extent((0, 0, 1, 1), (-2, 0.5, 0.5, 3)) == (-2, 0, 1, 3)
    assert math.isclose(ov.default_extent((10, 10), 0.5)[2], 15.0)
