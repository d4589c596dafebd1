# SPDX-License-Identifier: GPL-3.0-or-later
"""The snapped lines' edge points in the overlay: a dot at each measured point and its residual as a tick
along the line's normal, magnified, on screen and in the raster export (pure numpy: runs without bpy)."""

import math

import numpy as np
import pytest

from kanatani_addon.ui import overlay as ov
from kanatani_addon.ui import raster
from kanatani_addon.ui.tool import Event, LineSetMarks, MarkingTool, Marks


def slanted(angle_deg=23.0, origin=(120.0, 80.0), length=300.0):
    """A snapped segment at ``angle_deg`` (image frame: x right, y down) and its unit direction and normal."""
    a = math.radians(angle_deg)
    d = np.array([math.cos(a), math.sin(a)])
    n = np.array([-d[1], d[0]])
    p = np.asarray(origin, float)
    return (*p, *(p + length * d)), d, n


def edge_points_along(segment, d, n, residuals, fit_sign=1.0):
    """Points at fractions along the segment, ``residuals`` off it along n; the residuals as the fit
    reports them, with its own normal fit_sign * n."""
    r = np.asarray(residuals, float)
    t = np.linspace(0.1, 0.9, len(r)) * math.hypot(segment[2] - segment[0], segment[3] - segment[1])
    feet = np.asarray(segment[:2]) + t[:, None] * d
    return feet + r[:, None] * n, fit_sign * r, feet


RESIDUALS = [0.12, -0.05, 0.0, 0.31, -0.2, 0.07]


@pytest.mark.parametrize("fit_sign", [1.0, -1.0])
def test_each_tick_runs_from_the_points_foot_along_the_normal_magnified(fit_sign):
    segment, d, n = slanted()
    points, residuals, feet_true = edge_points_along(segment, d, n, RESIDUALS, fit_sign)
    feet, tips = ov.residual_ticks(points, residuals, segment, 20.0)
    assert np.abs(feet - feet_true).max() < 1e-12
    # on the side of the point, 20 times its distance, perpendicular to the line
    assert np.abs(tips - (feet_true + 20.0 * np.asarray(RESIDUALS)[:, None] * n)).max() < 1e-12
    assert np.abs((tips - feet) @ d).max() < 1e-12


def test_the_magnification_scales_the_ticks_and_a_degenerate_line_has_none():
    segment, d, n = slanted(-71.0)
    points, residuals, _ = edge_points_along(segment, d, n, RESIDUALS)
    feet, tips = ov.residual_ticks(points, residuals, segment, 5.0)
    assert np.hypot(*(tips - feet).T) == pytest.approx(5.0 * np.abs(RESIDUALS), abs=1e-12)
    feet, tips = ov.residual_ticks(points, residuals, (10.0, 10.0, 10.0, 10.0))
    assert feet.shape == tips.shape == (0, 2)
    feet, tips = ov.residual_ticks(points, residuals[:-1], segment)  # mismatched lengths
    assert feet.shape == (0, 2)


def _marks_with(segment):
    return Marks(
        line_sets=(
            LineSetMarks("X", ((20.0, 400.0, 380.0, 420.0),)),
            LineSetMarks("Y", ((500.0, 30.0, 520.0, 400.0), tuple(segment))),
        ),
        image_size=(800, 600),
    )


def test_build_overlay_draws_a_dot_per_edge_point_and_a_tick_per_nonzero_residual():
    segment, d, n = slanted()
    points, residuals, feet_true = edge_points_along(segment, d, n, RESIDUALS)
    marks = _marks_with(segment)
    out = ov.build_overlay(marks, edge_points=[(1, 1, points, residuals)])
    dots = out.of_kind("edge_point")
    assert [dot.center for dot in dots] == [tuple(p) for p in points]
    assert {(dot.color, dot.radius, dot.filled) for dot in dots} == {(ov.EDGE_POINT_COLOR, 1.5, True)}
    ticks = out.of_kind("edge_residual")
    assert len(ticks) == 5  # the point on the line has no tick
    nonzero = [k for k, r in enumerate(RESIDUALS) if r != 0.0]
    for tick, k in zip(ticks, nonzero, strict=True):
        assert tick.p1 == pytest.approx(tuple(feet_true[k]), abs=1e-12)
        length = math.hypot(tick.p2[0] - tick.p1[0], tick.p2[1] - tick.p1[1])
        assert length == pytest.approx(ov.RESIDUAL_MAGNIFICATION * abs(RESIDUALS[k]), abs=1e-12)
        assert tick.color == ov.RESIDUAL_COLOR and tick.width == 1.0
    # drawn above the marked lines (segments are drawn in order, discs after all segments)
    kinds = [s.kind for s in out.segments]
    assert kinds.index("edge_residual") > max(i for i, k in enumerate(kinds) if k == "line")
    wide = ov.build_overlay(marks, edge_points=[(1, 1, points, residuals)], residual_magnification=50.0)
    tick = wide.of_kind("edge_residual")[0]
    assert math.hypot(tick.p2[0] - tick.p1[0], tick.p2[1] - tick.p1[1]) == pytest.approx(50.0 * 0.12)


def test_no_edge_points_without_entries_for_missing_lines_or_while_the_line_is_dragged():
    segment, d, n = slanted()
    points, residuals, _ = edge_points_along(segment, d, n, RESIDUALS)
    marks = _marks_with(segment)
    assert ov.build_overlay(marks).of_kind("edge_point") == []
    assert ov.build_overlay(marks, edge_points=[]).of_kind("edge_point") == []
    # a line that is no longer there (the entry is stale) draws nothing
    for s, j in ((1, 2), (2, 0), (-1, 0)):
        out = ov.build_overlay(marks, edge_points=[(s, j, points, residuals)])
        assert out.of_kind("edge_point") == [] and out.of_kind("edge_residual") == []
    # grabbing the line's endpoint: its points no longer describe it
    tool = MarkingTool()
    tool.handle(Event("PRESS", segment[0], segment[1]), marks)
    tool.handle(Event("MOVE", segment[0] + 9.0, segment[1] + 4.0), marks)
    out = ov.build_overlay(marks, preview=tool.preview(marks), edge_points=[(1, 1, points, residuals)])
    assert out.of_kind("edge_point") == []
    # another line's drag leaves them be
    tool = MarkingTool()
    tool.handle(Event("PRESS", 20.0, 400.0), marks)
    tool.handle(Event("MOVE", 25.0, 404.0), marks)
    out = ov.build_overlay(marks, preview=tool.preview(marks), edge_points=[(1, 1, points, residuals)])
    assert len(out.of_kind("edge_point")) == len(points)
    # grid mode has no lines to snap
    grid = Marks(mode="GRID", image_size=(800, 600))
    assert ov.build_overlay(grid, edge_points=[(0, 0, points, residuals)]).of_kind("edge_point") == []


def test_non_finite_edge_points_are_left_out():
    segment, d, n = slanted()
    points, residuals, _ = edge_points_along(segment, d, n, RESIDUALS)
    points[1] = (np.nan, 3.0)
    residuals = residuals.copy()
    residuals[3] = np.inf
    out = ov.build_overlay(_marks_with(segment), edge_points=[(1, 1, points, residuals)])
    assert len(out.of_kind("edge_point")) == 4 and len(out.of_kind("edge_residual")) == 3


def test_the_export_draws_the_dots_and_the_ticks_where_they_are():
    # a horizontal snapped line at y = 60.5; one point 0.4 px below it, magnified 20 x: 8 px down
    photo = np.full((120, 200, 3), 0.3, dtype=np.float32)
    marks = Marks(line_sets=(LineSetMarks("X", ((20.0, 60.5, 180.0, 60.5),)),), image_size=(200, 120))
    points = np.array([[60.5, 60.9], [140.5, 60.5]])
    residuals = np.array([0.4, 0.0])
    picture = raster.compose(photo, marks, None, edge_points=[(0, 0, points, residuals)])
    plain = raster.compose(photo, marks, None)
    # the tick: from the foot (60.5, 60.5) to (60.5, 68.5), one pixel wide, in the residual colour
    alpha = ov.RESIDUAL_COLOR[3]
    expected = alpha * np.array(ov.RESIDUAL_COLOR[:3]) + (1 - alpha) * 0.3
    assert picture[66, 60] == pytest.approx(expected, abs=1e-6)
    assert plain[66, 60] == pytest.approx([0.3, 0.3, 0.3])
    assert picture[72, 60] == pytest.approx([0.3, 0.3, 0.3])  # beyond the tip
    # the dots go over everything: the point on the line is white over the line's colour, the other white
    # over its own tick
    alpha = ov.EDGE_POINT_COLOR[3]
    assert plain[60, 140] == pytest.approx(ov.AXIS_COLORS["X"][:3], abs=1e-6)
    assert picture[60, 140] == pytest.approx(
        alpha + (1 - alpha) * np.array(ov.AXIS_COLORS["X"][:3]), abs=1e-6
    )
    undotted = ov.build_overlay(
        marks, edge_points=[(0, 0, points, residuals)], extent=ov.default_extent((200, 120), 0.02)
    )
    undotted.discs = [disc for disc in undotted.discs if disc.kind != "edge_point"]
    under = raster.rasterize(undotted, photo.copy(), raster.export_scale((200, 120)))
    assert not np.allclose(under[60, 60], plain[60, 60])  # the tick starts there
    assert picture[60, 60] == pytest.approx(alpha + (1 - alpha) * under[60, 60], abs=1e-6)


def test_dots_are_spaced_along_the_line_and_every_point_keeps_its_tick():
    segment, d, n = slanted(length=100.0)
    t = np.arange(0.0, 100.0, 1.0)
    rng = np.random.default_rng(7)
    order = rng.permutation(len(t))  # the order of the points does not matter
    residuals = 0.1 * np.sin(t / 7.0)
    points = np.asarray(segment[:2]) + t[:, None] * d + residuals[:, None] * n
    points, residuals = points[order], residuals[order]
    assert list(ov.spaced_along(points, segment, 0.0)) == list(range(100))
    kept = ov.spaced_along(points, segment, 3.0)
    assert sorted(t[order][kept]) == list(np.arange(0.0, 100.0, 3.0))
    assert list(kept) == sorted(kept)  # in the caller's order
    assert list(ov.spaced_along(points, (5.0, 5.0, 5.0, 5.0), 3.0)) == list(range(100))
    marks = _marks_with(segment)
    out = ov.build_overlay(marks, edge_points=[(1, 1, points, residuals)], edge_point_spacing=3.0)
    assert len(out.of_kind("edge_point")) == 34
    assert len(out.of_kind("edge_residual")) == np.count_nonzero(residuals)
