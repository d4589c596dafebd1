# SPDX-License-Identifier: GPL-3.0-or-later
"""The snap's precision from the Image Editor's zoom, refused snaps and the reported move (snap_ops.py,
ui/snap_precision.py) through the installed extension."""

import os
import sys
from types import SimpleNamespace

import bpy
import numpy as np
import pytest
from blender_test_support import ROOT, installed

sys.path.insert(0, os.path.join(ROOT, "tests", "nvector"))
from test_edges_render import gaussian_blur  # noqa: E402

W, H = 320, 240


def _staircase(name):
    """A Blender image of two equal vertical steps at x = 100 and x = 106 (grey 0.35 / 0.5 / 0.65), blurred
    1 px, with a little noise: a line drawn at x = 103 lies between two competing edges."""
    x = np.arange(W) + 0.5
    grey = np.tile(0.35 + 0.15 * (x > 100) + 0.15 * (x > 106), (H, 1))
    grey = gaussian_blur(grey, 1.0) + np.random.default_rng(1).normal(0.0, 0.01, (H, W))
    image = bpy.data.images.new(name, W, H, alpha=True)
    rgba = np.ones((H, W, 4), dtype=np.float32)
    rgba[..., :3] = grey[..., None]
    image.pixels.foreach_set(rgba[::-1].reshape(-1))
    image.update()
    return image


def _add(image, p1, p2):
    if not image.kanatani.line_sets:
        assert bpy.ops.kanatani.add_line_set(image_name=image.name, axis="X") == {"FINISHED"}
    assert bpy.ops.kanatani.add_line(image_name=image.name, set_index=0, p1=p1, p2=p2) == {"FINISHED"}
    image.kanatani.live_solve = False
    return image.kanatani.line_sets[0].lines[len(image.kanatani.line_sets[0].lines) - 1]


class _Reports:
    def __init__(self):
        self.reports = []

    def report(self, kind, text):
        self.reports.append((kind, text))


def _editor_context(image, zoom, region_type="WINDOW"):
    """A stand-in for an Image Editor's context at ``zoom`` screen px per image px (View2D's mapping)."""
    window = SimpleNamespace(
        type="WINDOW",
        view2d=SimpleNamespace(
            view_to_region=lambda u, v, clip=True: (5.0 + u * W * zoom, 9.0 + v * H * zoom)
        ),
    )
    sidebar = SimpleNamespace(type="UI")
    area = SimpleNamespace(
        type="IMAGE_EDITOR",
        spaces=SimpleNamespace(active=SimpleNamespace(image=image)),
        regions=[sidebar, window],
    )
    return SimpleNamespace(area=area, region=window if region_type == "WINDOW" else sidebar)


@pytest.mark.parametrize("region_type", ["WINDOW", "UI"])
@pytest.mark.parametrize(("zoom", "expected"), [(0.25, 12.0), (1.0, 3.0), (8.0, 1.5)])
def test_precision_from_the_editor_zoom(empty_scene, region_type, zoom, expected):
    snap_ops = installed("kanatani_addon.blender.snap_ops")
    image = _staircase("prec_zoom")
    got = snap_ops.editor_precision_px(_editor_context(image, zoom, region_type), image, screen_px=3.0)
    assert got == pytest.approx(expected, abs=1e-9)
    # the preference's default when none is given (3 screen px)
    assert snap_ops.editor_precision_px(_editor_context(image, zoom), image) == pytest.approx(
        expected, abs=1e-9
    )


def test_no_editor_no_precision(empty_scene):
    snap_ops = installed("kanatani_addon.blender.snap_ops")
    image = _staircase("prec_none")
    other = _staircase("prec_other")
    assert snap_ops.editor_precision_px(SimpleNamespace(area=None, region=None), image) is None
    assert snap_ops.editor_precision_px(_editor_context(other, 1.0), image) is None


def test_the_options_follow_the_precision_unless_the_band_was_changed(empty_scene):
    snap_ops = installed("kanatani_addon.blender.snap_ops")
    image = _staircase("prec_options")
    assert snap_ops._options(image, 12.0) == {"precision_px": 12.0, "kind": "auto"}
    assert snap_ops._options(image, None) == {"band_px": 6.0, "angle_tol_deg": 2.5, "kind": "auto"}
    image.kanatani_snap.band_px = 9.0  # the user's band wins at any zoom
    assert snap_ops._options(image, 12.0) == {"band_px": 9.0, "angle_tol_deg": 2.5, "kind": "auto"}


def test_a_refused_snap_keeps_the_line_and_says_why(empty_scene):
    snap_ops = installed("kanatani_addon.blender.snap_ops")
    image = _staircase("prec_refused")
    line = _add(image, (103.0, 40.0), (103.0, 200.0))
    before = [*line.p1, *line.p2]
    # snap on release (the tool)
    message = snap_ops.snap_after_edit(image, 0, 0, 3.5)
    assert message.startswith("Two edges compete") and "kept as drawn" in message
    assert [*line.p1, *line.p2] == before and snap_ops.line_snap(line) is None
    # Snap Line: a warning, the line kept, nothing to undo
    assert bpy.ops.kanatani.snap_line(image_name=image.name, set_index=0, line_index=0) == {"CANCELLED"}
    assert [*line.p1, *line.p2] == before and snap_ops.line_snap(line) is None
    reports = _Reports()
    op = snap_ops.KANATANI_OT_snap_line
    fake = SimpleNamespace(set_index=0, line_index=0, report=reports.report)
    assert op.run(fake, _editor_context(image, 1.0 / 1.2), image) == {"CANCELLED"}  # precision 3.6 px
    assert len(reports.reports) == 1 and reports.reports[0][0] == {"WARNING"}
    assert reports.reports[0][1].startswith("Two edges compete") and "3.6 px" in reports.reports[0][1]
    # and on the marking tool's hint line, when the tool works on this image
    session = installed("kanatani_addon.blender.tool").session
    session.image_name = image.name
    try:
        assert op.run(fake, _editor_context(image, 1.0 / 1.2), image) == {"CANCELLED"}
        assert session.tool.message == reports.reports[-1][1]
    finally:
        session.image_name = None
        session.tool.message = ""


def test_snap_all_counts_the_refused_lines(empty_scene):
    snap_ops = installed("kanatani_addon.blender.snap_ops")
    image = _staircase("prec_all")
    good = _add(image, (101.0, 40.0), (101.5, 200.0))  # 1-1.5 px from the step at 100
    torn = _add(image, (103.0, 40.0), (103.0, 200.0))  # between the two
    before = [*torn.p1, *torn.p2]
    reports = _Reports()
    fake = SimpleNamespace(report=reports.report, _grid=None)
    result = snap_ops.KANATANI_OT_snap_all.run(fake, _editor_context(image, 1.0 / 1.2), image)
    assert result == {"FINISHED"}
    name = image.kanatani.line_sets[0].name
    assert reports.reports == [
        ({"WARNING"}, f"Snapped 1 of 2 lines; 1 kept as drawn: two edges compete (line 2 of {name}).")
    ]
    assert snap_ops.line_snap(good) is not None and snap_ops.line_snap(torn) is None
    assert [*torn.p1, *torn.p2] == before


def test_a_snap_reports_and_stores_its_move(empty_scene):
    snap_ops = installed("kanatani_addon.blender.snap_ops")
    image = _staircase("prec_move")
    line = _add(image, (101.5, 40.0), (102.0, 200.0))
    drawn = np.array([[101.5, 40.0], [102.0, 200.0]])
    message = snap_ops.snap_after_edit(image, 0, 0, 3.5)
    snap = line.edge_snap
    assert snap_ops.line_snap(line) is not None
    # the step is at x = 100: the ends were about 1.5 and 2 px off it, the line turned atan(0.5 / 160)
    assert snap.move_max_px == pytest.approx(2.0, abs=0.15)
    assert snap.turn_deg == pytest.approx(np.degrees(np.arctan(0.5 / 160.0)), abs=0.1)
    assert snap.precision_px == pytest.approx(3.5)
    a, b = np.array(line.p1), np.array(line.p2)
    normal = np.array([-(b - a)[1], (b - a)[0]]) / np.hypot(*(b - a))
    moves = np.abs((drawn - a) @ normal)
    assert snap.move_max_px == pytest.approx(moves.max(), abs=1e-3)
    assert message.startswith(
        f"Snapped to a step edge: moved {snap.move_max_px:.1f} px, turned {snap.turn_deg:.1f} deg; "
    )


def test_snap_on_release_refused_keeps_the_drawn_line_and_warns(empty_scene):
    tool = installed("kanatani_addon.blender.tool")
    ui_tool = installed("kanatani_addon.ui.tool")
    image = _staircase("prec_release")
    assert bpy.ops.kanatani.add_line_set(image_name=image.name, axis="X") == {"FINISHED"}
    image.kanatani.live_solve = False
    actions = [ui_tool.AddLine(0, (103.0, 40.0), (103.0, 200.0))]
    reports = _Reports()
    changed, message = tool.finish_gesture(
        reports, image, actions, tool.image_marks(image), tool.line_snapper(image, 3.5)
    )
    line = image.kanatani.line_sets[0].lines[0]
    assert changed and [*line.p1, *line.p2] == [103.0, 40.0, 103.0, 200.0]
    assert message.startswith("Two edges compete") and "kept as drawn" in message
    assert reports.reports == [({"WARNING"}, message)]
