# SPDX-License-Identifier: GPL-3.0-or-later
"""The overlay of a result solved with known lens distortion (pure numpy: runs without bpy).

The result lives in the undistorted (pinhole) image; the overlay maps it into the photo with the radial
polynomial, so its straight lines become curves made of short segments, each vertex exactly the photo of a
point on the straight line. The marks stay where they are. A pinhole result draws exactly what it drew
before.
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from kanatani_addon.nvector import solve_problem
from kanatani_addon.nvector.distortion import distort_pixels, fold_radius, radial_profile, undistort_pixels
from kanatani_addon.ui import overlay as ov
from kanatani_addon.ui import raster
from kanatani_addon.ui.tool import LineSetMarks, Marks

ROOT = Path(__file__).resolve().parents[2]
BOARD = ROOT / "samples" / "board"

SIZE = (1600, 1200)
F = 1300.0
PP = np.array([800.0, 600.0])
BARREL = (-0.12, 0.02, 0.0)


def look_at(position, target=(0.0, 0.0, 0.0)):
    """The paper's R (rows e1, e2, e3 in camera coordinates) of a camera at ``position`` looking at
    ``target`` with the scene Z axis up: camera x right, y down, z forward."""
    forward = np.subtract(target, position) / np.linalg.norm(np.subtract(target, position))
    right = np.cross(forward, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return np.column_stack([right, down, forward])


H = np.array([7.0, -9.0, 5.5])
R = look_at(H, (0.8, 1.6, 1.0))  # the origin off the image centre: the axes are not radial, so they bend


def project(points):
    cam = (np.asarray(points, float).reshape(-1, 3) - H) @ R
    return PP + F * cam[:, :2] / cam[:, 2:]


def photo(points, k=BARREL):
    """Pixels of scene points in the distorted photo."""
    return distort_pixels(project(points), PP, F, k)


def scene_lines():
    """Scene segments (start, end) of three sets of a box corner: along X, Y and Z."""
    sets = {
        "x": [((-1.5, y, z), (2.5, y, z)) for y, z in ((0.0, 0.0), (2.0, 0.0), (0.0, 2.0), (2.5, 1.5))],
        "y": [((x, -1.0, z), (x, 3.0, z)) for x, z in ((0.0, 0.0), (2.0, 0.0), (0.0, 2.0), (-1.0, 1.0))],
        "z": [((x, y, 0.0), (x, y, 2.5)) for x, y in ((0.0, 0.0), (2.0, 0.0), (0.0, 2.0), (2.0, 2.5))],
    }
    return sets


def distorted_problem(k=BARREL, sets="xyz"):
    lines = {}
    for key, segments in scene_lines().items():
        if key in sets:
            ends = photo([p for seg in segments for p in seg], k)
            lines[key] = ends.reshape(-1, 4).tolist()
    origin, point = photo([(0.0, 0.0, 0.0), (1.0, 0.5, 0.0)], k)
    problem = {
        "image_size": list(SIZE),
        "lines": lines,
        "scale": {"origin": origin.tolist(), "point": point.tolist(), "distance": math.hypot(1.0, 0.5)},
    }
    if any(k):
        problem["lens_distortion"] = {"k1": k[0], "k2": k[1], "k3": k[2]}
    return problem


def marks_of(problem):
    sets = tuple(
        LineSetMarks(key.upper(), tuple(tuple(line) for line in lines))
        for key, lines in problem["lines"].items()
    )
    scale = problem.get("scale") or {}
    return Marks(
        line_sets=sets,
        image_size=tuple(problem["image_size"]),
        reference_origin=tuple(scale["origin"]) if scale else None,
        reference_point=tuple(scale["point"]) if scale else None,
    )


@pytest.fixture(scope="module")
def solved():
    problem = distorted_problem()
    result = solve_problem(problem)
    assert result["focal_px"] == pytest.approx(F, rel=1e-9)  # the core undid the lens exactly
    return problem, result


def vertices(segments):
    return np.array([p for s in segments for p in (s.p1, s.p2)])


def undistorted(points, result):
    return undistort_pixels(
        np.asarray(points, float),
        result["principal_point"],
        result["focal_px"],
        tuple(result["lens_distortion"][k] for k in ("k1", "k2", "k3")),
    )


def distance_from_line(points, a, b):
    """Distances (N,) of points from the infinite line through a and b."""
    d = np.subtract(b, a) / np.linalg.norm(np.subtract(b, a))
    q = np.asarray(points, float) - a
    return np.abs(q[:, 0] * d[1] - q[:, 1] * d[0])


def segment_distance(point, a, b):
    """Distance of a point from the segment a -> b."""
    a, b, p = (np.asarray(v, float) for v in (a, b, point))
    t = np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    return float(np.linalg.norm(a + t * (b - a) - p))


def chord_sag(segments):
    """The largest distance of a curve's vertices from the chord between its first and last vertex."""
    pts = vertices(segments)
    return float(distance_from_line(pts, pts[0], pts[-1]).max())


# --- the lens map ----------------------------------------------------------------------------------------


def test_a_pinhole_result_has_no_lens_map():
    rect = ov.default_extent(SIZE)
    base = {"focal_px": F, "principal_point": PP.tolist(), "image_size": list(SIZE)}
    assert ov.result_lens(base, SIZE, rect) is None
    zero = dict(base, lens_distortion={"model": "polynomial", "k1": 0.0, "k2": 0.0, "k3": 0.0})
    assert ov.result_lens(zero, SIZE, rect) is None
    assert ov.result_lens(dict(base, lens_distortion={"k1": float("nan")}), SIZE, rect) is None


@pytest.mark.parametrize("k", [(0.05, 0.01, 0.0), (-0.02, 0.0, 0.0)])
def test_the_drawn_disc_reaches_the_farthest_corner_of_the_extent(k):
    rect = ov.default_extent(SIZE)
    result = {
        "focal_px": F,
        "principal_point": PP.tolist(),
        "lens_distortion": dict(zip(("k1", "k2", "k3"), k, strict=True)),
    }
    lens = ov.result_lens(result, SIZE, rect)
    corner = math.hypot(rect[2] - PP[0], rect[3] - PP[1])
    edge = lens.distort([PP + (lens.radius, 0.0)])[0]
    assert math.hypot(*(edge - PP)) == pytest.approx(corner, rel=1e-12)


def test_beyond_the_fold_nothing_is_drawn():
    k = (-0.5, 0.0, 0.0)  # folds at r = 0.816 f, well inside the default extent
    rect = ov.default_extent(SIZE)
    lens = ov.result_lens(
        {"focal_px": F, "principal_point": PP.tolist(), "lens_distortion": {"k1": k[0]}}, SIZE, rect
    )
    assert lens.radius == pytest.approx(fold_radius(k) * F, rel=1e-8)
    pieces = ov.lens_curve((-5000.0, 650.0), (6000.0, 650.0), lens, rect)
    assert len(pieces) == ov.LENS_SEGMENTS
    # the curve ends where the disc of the fold radius cuts the line: the photo's edge of validity
    edge = radial_profile(lens.radius / F, k) * F
    radii = np.hypot(*(np.array([p for piece in pieces for p in piece]) - PP).T)
    assert radii.max() <= edge * (1 + 1e-12)
    assert radii[0] == pytest.approx(edge, rel=1e-9) and radii[-1] == pytest.approx(edge, rel=1e-9)
    # no vanishing point marker beyond the fold
    vps = {
        "x": {"image_px": [PP[0] + 1.2 * lens.radius, PP[1]]},
        "y": {"image_px": [PP[0], PP[1] + 0.5 * lens.radius]},
    }
    far = {
        "focal_px": F,
        "principal_point": PP.tolist(),
        "image_size": list(SIZE),
        "lens_distortion": {"k1": k[0]},
        "vanishing_points": vps,
    }
    (disc,) = ov.build_overlay(Marks(image_size=SIZE), far).of_kind("vanishing_point")
    np.testing.assert_allclose(disc.center, distort_pixels([vps["y"]["image_px"]], PP, F, k)[0], atol=1e-9)


def test_a_curve_is_the_photo_of_its_straight_line():
    rect = ov.default_extent(SIZE)
    lens = ov.result_lens(
        {
            "focal_px": F,
            "principal_point": PP.tolist(),
            "lens_distortion": dict(zip(("k1", "k2", "k3"), BARREL, strict=True)),
        },
        SIZE,
        rect,
    )
    p, q = np.array([-300.0, 100.0]), np.array([1900.0, 250.0])
    pieces = ov.lens_curve(p, q, lens, rect)
    assert 0 < len(pieces) <= ov.LENS_SEGMENTS
    for (_, a1), (b0, _) in zip(pieces[:-1], pieces[1:], strict=True):
        assert a1 == b0  # one connected curve
    pts = np.array([v for piece in pieces for v in piece])
    back = undistort_pixels(pts, PP, F, BARREL)
    assert distance_from_line(back, p, q).max() < 1e-9
    t = (back - p) @ (q - p) / ((q - p) @ (q - p))
    assert t.min() >= -1e-12 and t.max() <= 1 + 1e-12
    np.testing.assert_allclose(distort_pixels(back, PP, F, BARREL), pts, atol=1e-9)
    # the whole segment is inside the disc: the curve runs from the photo of p to the photo of q
    np.testing.assert_allclose(pieces[0][0], distort_pixels([p], PP, F, BARREL)[0], atol=1e-9)
    np.testing.assert_allclose(pieces[-1][1], distort_pixels([q], PP, F, BARREL)[0], atol=1e-9)
    assert chord_sag([ov.Segment(a, b, ov.WHITE, 1.0, "x") for a, b in pieces]) > 5.0  # it does bend


# --- the overlay of a distorted result ------------------------------------------------------------------


def test_extension_curves_start_at_the_marks_and_run_straight_to_the_vanishing_point_when_undistorted(solved):
    problem, result = solved
    marks = marks_of(problem)
    out = ov.build_overlay(marks, result)
    extensions = out.of_kind("extension")
    assert extensions
    mark_ends = np.array([p for s in marks.line_sets for line in s.lines for p in (line[:2], line[2:])])
    for line_set in marks.line_sets:
        key = line_set.axis.lower()
        vp = np.array(result["vanishing_points"][key]["image_px"])
        color = ov.axis_color(line_set.axis, ov.Style().extension_alpha)
        curve = [seg for seg in extensions if seg.color == color]
        assert len(curve) >= len(line_set.lines)
        back = undistorted(vertices(curve), result)
        # every vertex is on some undistorted mark line, and every such line passes through the VP
        for line in line_set.lines:
            ends = undistorted([line[:2], line[2:]], result)
            assert distance_from_line([vp], ends[0], ends[1])[0] < 1e-6
        on_a_line = np.zeros(len(back), bool)
        for line in line_set.lines:
            ends = undistorted([line[:2], line[2:]], result)
            on_a_line |= distance_from_line(back, ends[0], ends[1]) < 1e-9 * F
        assert on_a_line.all()
    # each curve starts on a mark's endpoint, exactly where the user put it
    starts = [seg.p1 for i, seg in enumerate(extensions) if i == 0 or extensions[i - 1].p2 != seg.p1]
    for start in starts:
        assert np.hypot(*(mark_ends - start).T).min() < 1e-9


def test_the_marks_are_drawn_where_they_are(solved):
    problem, result = solved
    marks = marks_of(problem)
    drawn = vertices(ov.build_overlay(marks, result).of_kind("line"))
    expected = np.array([p for s in marks.line_sets for line in s.lines for p in (line[:2], line[2:])])
    np.testing.assert_array_equal(drawn, expected)


def test_vanishing_points_are_drawn_at_their_photo_positions(solved):
    problem, result = solved
    out = ov.build_overlay(marks_of(problem), result)
    discs = out.of_kind("vanishing_point")
    assert discs
    lens = ov.result_lens(result, SIZE, ov.default_extent(SIZE))
    for disc in discs:
        key = "xyz"["XYZ".index(next(a for a in "XYZ" if ov.AXIS_COLORS[a] == disc.color))]
        vp = result["vanishing_points"][key]["image_px"]
        assert lens.covers(vp)
        np.testing.assert_allclose(disc.center, distort_pixels([vp], PP, F, BARREL)[0], atol=1e-9)


def test_the_horizon_is_the_photo_of_the_undistorted_horizon(solved):
    problem, result = solved
    out = ov.build_overlay(marks_of(problem), result)
    pieces = out.of_kind("horizon")
    assert 1 < len(pieces) <= ov.LENS_SEGMENTS
    back = undistorted(vertices(pieces), result)
    vx, vy = (np.array(result["vanishing_points"][k]["image_px"]) for k in ("x", "y"))
    assert distance_from_line(back, vx, vy).max() < 1e-6
    (label,) = out.of_kind("horizon_label")
    assert any(label.position == p for seg in pieces for p in (seg.p1, seg.p2))


def test_the_reprojected_axes_start_at_the_marked_origin_in_the_photo(solved):
    problem, result = solved
    out = ov.build_overlay(marks_of(problem), result)
    origin = np.array(problem["scale"]["origin"])
    for axis in "XYZ":
        curve = [seg for seg in out.of_kind("axis") if seg.color == ov.axis_color(axis)]
        assert curve
        np.testing.assert_allclose(curve[0].p1, origin, atol=1e-6)
        for a, b in zip(curve[:-1], curve[1:], strict=True):
            assert a.p2 == b.p1
    # the X axis tip: the scene point (length, 0, 0) seen through the distorted lens
    length = result["board_axis_length"]
    x_curve = [seg for seg in out.of_kind("axis") if seg.color == ov.axis_color("X")]
    np.testing.assert_allclose(x_curve[-1].p2, photo([(length, 0.0, 0.0)])[0], atol=1e-6)
    for disc in out.of_kind("board_point"):
        assert (
            np.hypot(
                *(photo([(0, 0, 0), (length, 0, 0), (0, length, 0), (0, 0, length)]) - disc.center).T
            ).min()
            < 1e-6
        )


@pytest.mark.skipif(not (BOARD / "board.problem.json").is_file(), reason="no board sample")
def test_in_grid_mode_the_board_curves_pass_through_the_distorted_marks():
    problem = json.loads((BOARD / "board.problem.json").read_text())
    truth = json.loads((BOARD / "truth.json").read_text())
    size = tuple(problem["image_size"])
    c = np.array(problem.get("principal_point") or (size[0] / 2.0, size[1] / 2.0))
    k = (-0.1, 0.01, 0.0)
    points = distort_pixels(np.array(problem["grid"]["points"]), c, truth["focal_px"], k)
    problem = dict(
        problem,
        grid=dict(problem["grid"], points=points.tolist()),
        lens_distortion={"k1": k[0], "k2": k[1], "k3": k[2]},
    )
    result = solve_problem(problem)
    assert result["focal_px"] == pytest.approx(truth["focal_px"], rel=1e-6)
    marks = Marks(
        mode="GRID",
        grid_points=tuple(map(tuple, points)),
        image_size=size,
        square_size=problem["grid"].get("square_size", 1.0),
    )
    out = ov.build_overlay(marks, result)
    board = out.of_kind("board")
    assert len(board) == 6 * ov.LENS_SEGMENTS  # six board lines, each a curve
    starts = np.array([seg.p1 for seg in board[:: ov.LENS_SEGMENTS]])
    ends = np.array([seg.p2 for seg in board[ov.LENS_SEGMENTS - 1 :: ov.LENS_SEGMENTS]])
    corners = points[[0, 7, 6, 0, 1, 2]], points[[2, 3, 4, 6, 5, 4]]
    np.testing.assert_allclose(starts, corners[0], atol=1e-6)
    np.testing.assert_allclose(ends, corners[1], atol=1e-6)
    # the middle points P8 P9 P4 lie on the drawn curve of their row (within the chords' sag)
    row = board[ov.LENS_SEGMENTS : 2 * ov.LENS_SEGMENTS]
    assert min(segment_distance(points[8], seg.p1, seg.p2) for seg in row) < 0.05
    centres = np.array([d.center for d in out.of_kind("board_point")])
    np.testing.assert_allclose(centres, points, atol=1e-6)
    for seg in out.of_kind("extension"):
        assert all(np.isfinite(seg.p1)) and all(np.isfinite(seg.p2))


# --- a pinhole result is drawn as before -----------------------------------------------------------------


def test_zero_coefficients_draw_exactly_the_pinhole_overlay():
    problem = distorted_problem(k=(0.0, 0.0, 0.0))
    result = solve_problem(problem)
    assert "lens_distortion" not in result
    marks = marks_of(problem)
    plain = ov.build_overlay(marks, result)
    zero = ov.build_overlay(
        marks,
        dict(
            result,
            lens_distortion={"model": "polynomial", "k1": 0.0, "k2": 0.0, "k3": 0.0, "focal_iterations": 1},
        ),
    )
    assert repr(plain) == repr(zero)
    # one straight segment per axis and per extension: nothing was sampled
    assert len(plain.of_kind("axis")) == 3
    assert len(plain.of_kind("horizon")) == 1


# --- the exported picture --------------------------------------------------------------------------------


def test_the_exported_picture_draws_the_curve_not_its_chord(solved):
    problem, result = solved
    marks = marks_of(problem)
    photo_px = np.full((SIZE[1], SIZE[0], 3), 0.3, dtype=np.float32)
    picture = raster.compose(photo_px, marks, result)
    out = ov.build_overlay(marks, result, extent=ov.default_extent(SIZE, 0.02))
    horizon = out.of_kind("horizon")
    sag = chord_sag(horizon)
    assert sag > 15.0, sag  # far enough from the chord to tell them apart in pixels
    mid = horizon[len(horizon) // 2].p1
    chord_mid = 0.5 * (np.array(horizon[0].p1) + np.array(horizon[-1].p2))
    alpha = ov.HORIZON_COLOR[3] * 0.8
    drawn = 0.3 * (1.0 - alpha) + alpha * np.array(ov.HORIZON_COLOR[:3])
    assert np.abs(picture[int(mid[1]), int(mid[0])] - drawn).max() < 0.02
    assert np.abs(picture[int(chord_mid[1]), int(chord_mid[0])] - drawn).max() > 0.2


def test_a_translucent_curve_is_blended_once_where_its_pieces_meet():
    canvas = np.zeros((40, 200, 3), dtype=np.float32)
    x = np.linspace(10.0, 190.0, 31)
    raster.draw_polyline(canvas, np.column_stack([x, np.full_like(x, 20.0)]), 3.0, (1.0, 1.0, 1.0, 0.5))
    np.testing.assert_allclose(canvas[19, 12:188], 0.5, atol=1e-6)  # no beads at the 29 joins
    assert canvas[10, 100].max() == 0.0
    # a bent curve: the pixels around a join are covered once too
    bent = np.zeros((60, 60, 3), dtype=np.float32)
    raster.draw_polyline(bent, [(5.0, 30.0), (30.0, 30.0), (30.0, 5.0)], 4.0, (1.0, 1.0, 1.0, 0.5))
    assert bent.max() == pytest.approx(0.5, abs=1e-6)
    assert bent[29, 29, 0] == pytest.approx(0.5, abs=1e-6)


@pytest.mark.parametrize("k", [BARREL, (-0.25, 0.06, -0.004), (0.05, 0.01, 0.0)])
def test_the_pieces_stay_close_to_the_true_curve(k):
    """On the photo within 0.15 pixel; out in the margin (vanishing points), within half a pixel."""
    rect = ov.default_extent(SIZE)
    lens = ov.result_lens(
        {
            "focal_px": F,
            "principal_point": PP.tolist(),
            "lens_distortion": dict(zip(("k1", "k2", "k3"), k, strict=True)),
        },
        SIZE,
        rect,
    )
    image = (0.0, 0.0, float(SIZE[0]), float(SIZE[1]))
    worst = {True: 0.0, False: 0.0}
    for p, q in (((-2000.0, 150.0), (3500.0, 90.0)), ((100.0, -1500.0), (300.0, 2500.0))):
        pieces = ov.lens_curve(p, q, lens, rect)
        assert pieces
        for a, b in pieces:
            # the true curve between the piece's ends: the photo of the undistorted points between them
            ua, ub = undistort_pixels(np.array([a, b]), PP, F, k)
            true = distort_pixels(ua + np.linspace(0, 1, 9)[:, None] * (ub - ua), PP, F, k)
            on_photo = ov.inside(a, image) and ov.inside(b, image)
            worst[on_photo] = max(worst[on_photo], distance_from_line(true, a, b).max())
    assert worst[True] < 0.15 and worst[False] < 0.5, worst
