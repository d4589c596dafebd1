# SPDX-License-Identifier: GPL-3.0-or-later
"""The marking tool's Blender side through the installed extension: the toolbar entry and its keymap, and the
actions of the state machine carried out by the ``kanatani.*`` operators exactly as the pure model says.

The modal operator itself needs real mouse events: tests/blender/test_gui_marking.py drives it in a real
Blender on a virtual screen.
"""

import math

import bpy
import numpy as np
import pytest
from blender_test_support import MODULE, installed


@pytest.fixture
def tool(extension):
    return installed("kanatani_addon.blender.tool")


@pytest.fixture
def ui_tool(extension):
    """The tool's state machine (pure) as installed with the extension."""
    return installed("kanatani_addon.ui.tool")


def flat_image(name="marks", width=400, height=300):
    image = bpy.data.images.new(name, width, height)
    image.pixels.foreach_set(np.full(width * height * 4, 0.5, dtype=np.float32))
    return image


def test_the_tool_is_in_the_image_editor_toolbar_with_its_keymap(tool):
    from bl_ui.space_toolsystem_common import ToolSelectPanelHelper

    panel = ToolSelectPanelHelper._tool_class_from_space_type("IMAGE_EDITOR")
    ids = [item.idname for item in ToolSelectPanelHelper._tools_flatten(panel._tools["VIEW"]) if item]
    assert tool.TOOL_ID in ids
    keymap = {(op, kw["type"], kw["value"]) for op, kw, _ in tool.KANATANI_TOOL_marks.bl_keymap}
    assert ("kanatani.mark_tool", "LEFTMOUSE", "PRESS") in keymap
    assert ("kanatani.mark_hover", "MOUSEMOVE", "ANY") in keymap
    assert {("kanatani.mark_delete", "X", "PRESS"), ("kanatani.mark_delete", "DEL", "PRESS")} <= keymap
    assert {("kanatani.mark_set_key", key, "PRESS") for key in ("ONE", "TWO", "THREE")} <= keymap
    assert tool.KANATANI_TOOL_marks.bl_context_mode == "VIEW"


def test_disable_removes_the_tool_and_the_overlay_and_enable_restores_them(tool):
    from bl_ui.space_toolsystem_common import ToolSelectPanelHelper

    overlay = installed("kanatani_addon.blender.overlay")
    panel = ToolSelectPanelHelper._tool_class_from_space_type("IMAGE_EDITOR")

    def tool_ids():
        return [item.idname for item in ToolSelectPanelHelper._tools_flatten(panel._tools["VIEW"]) if item]

    assert overlay._handle is not None
    bpy.ops.preferences.addon_disable(module=MODULE)
    try:
        assert tool.TOOL_ID not in tool_ids()
        assert overlay._handle is None
        assert not hasattr(bpy.types, "KANATANI_OT_mark_tool")
        assert not hasattr(bpy.types, "KANATANI_OT_export_overlay_image")
    finally:
        bpy.ops.preferences.addon_enable(module=MODULE)
    overlay = installed("kanatani_addon.blender.overlay")
    assert tool_ids().count(tool.TOOL_ID) == 1
    assert overlay._handle is not None and hasattr(bpy.types, "KANATANI_OT_mark_tool")


def test_actions_through_the_operators_match_the_pure_model(empty_scene, tool, ui_tool):
    image = flat_image()
    marks = tool.image_marks(image)
    steps = [
        [ui_tool.AddLine(0, (10.0, 20.0), (200.0, 40.0))],  # no set yet: add_line creates the X set
        [ui_tool.AddLine(0, (15.0, 120.0), (210.0, 130.0))],
        [ui_tool.MoveEndpoint(0, 1, 1, (220.5, 131.25))],
        [ui_tool.MoveLine(0, 0, (12.0, 22.0), (202.0, 42.0))],
        [ui_tool.MoveLine(0, 0, (202.0, 42.0), (392.0, 62.0))],  # new p1 = old p2: moved in the safe order
        [ui_tool.RemoveLine(0, 0)],
    ]
    for actions in steps:
        for action in actions:
            assert tool.apply_action(image, action)
        marks = ui_tool.apply_actions(marks, actions)
        got = tool.image_marks(image)
        assert [s.axis for s in got.line_sets] == [s.axis for s in marks.line_sets]
        for have, want in zip(got.line_sets, marks.line_sets, strict=True):
            assert np.allclose(have.lines, want.lines, atol=1e-4)  # float32 storage
    assert image.kanatani.line_sets[0].lines[0].p2[:] == pytest.approx((220.5, 131.25))


def test_select_makes_the_line_active_but_not_its_set(empty_scene, tool, ui_tool):
    # issue 11: a click on another set's line must not send the next lines into that set
    image = flat_image()
    ops = bpy.ops.kanatani
    ops.add_line(image_name=image.name, p1=(10.0, 10.0), p2=(100.0, 12.0))
    ops.add_line(image_name=image.name, p1=(10.0, 50.0), p2=(100.0, 55.0))
    ops.add_line_set(image_name=image.name, axis="Y")
    assert image.kanatani.active_set_index == 1
    assert tool.apply_action(image, ui_tool.Select(0, 0))
    assert image.kanatani.active_set_index == 1 and image.kanatani.line_sets[0].active_line_index == 0
    assert not tool.apply_action(image, ui_tool.Select(None, None))


def test_activate_set_picks_or_makes_the_axis_set(empty_scene, tool, ui_tool):
    image = flat_image()
    ops = bpy.ops.kanatani
    ops.add_line(image_name=image.name, p1=(10.0, 10.0), p2=(100.0, 12.0))
    ops.add_line_set(image_name=image.name, axis="Y")
    assert tool.apply_action(image, ui_tool.ActivateSet(0, "X"))
    assert image.kanatani.active_set_index == 0
    assert tool.apply_action(image, ui_tool.ActivateSet(2, "Z"))
    sets = image.kanatani.line_sets
    assert [(s.axis, s.name) for s in sets] == [("X", "X lines"), ("Y", "Y lines"), ("Z", "Z lines")]
    assert image.kanatani.active_set_index == 2


def test_set_names_follow_the_axis_until_renamed(empty_scene):
    image = flat_image()
    bpy.ops.kanatani.add_line_set(image_name=image.name, axis="Y")
    line_set = image.kanatani.line_sets[0]
    line_set.axis = "Z"
    assert line_set.name == "Z lines"
    line_set.name = "Facade"
    line_set.axis = "X"
    assert line_set.name == "Facade"


def test_excluded_lines_go_into_the_problem_and_back(empty_scene, extension):
    bproblem = installed("kanatani_addon.blender.problem")
    error = installed("kanatani_addon.nvector.errors").CalibrationError
    image = flat_image()
    ops = bpy.ops.kanatani
    for y in (10.0, 50.0, 90.0):
        ops.add_line(image_name=image.name, p1=(10.0, y), p2=(100.0, y + 3.0))
    ops.add_line_set(image_name=image.name, axis="Y")
    for x in (10.0, 60.0):
        ops.add_line(image_name=image.name, p1=(x, 10.0), p2=(x + 4.0, 100.0))
    before = bproblem.marks_digest(image)
    image.kanatani.line_sets[0].lines[1].exclude = True
    assert bproblem.marks_digest(image) != before  # the result of the old marks is stale now
    prob = bproblem.problem_from_settings(image.kanatani, (200, 120))
    assert prob["lines"]["x"][1] == {"endpoints": [10.0, 50.0, 100.0, 53.0], "exclude": True}
    assert prob["lines"]["x"][0] == [10.0, 10.0, 100.0, 13.0]
    marks = bproblem.parse_problem_marks(prob, (200, 120))
    image.kanatani.line_sets[0].lines[1].exclude = False
    bproblem.write_marks(image.kanatani, marks)
    assert [ln.exclude for ln in image.kanatani.line_sets[0].lines] == [False, True, False]
    bad = dict(
        prob,
        lines=dict(prob["lines"], x=[{"endpoints": [1, 2, 3, 4], "exclude": 1}, *prob["lines"]["x"][1:]]),
    )
    with pytest.raises(error, match="exclude"):
        bproblem.parse_problem_marks(bad, (200, 120))


def test_grid_and_reference_actions(empty_scene, tool, ui_tool):
    image = flat_image()
    image.kanatani.mode = "GRID"
    assert tool.apply_action(image, ui_tool.SetGridPoint(0, (30.5, 40.25)))
    assert tool.apply_action(image, ui_tool.SetGridPoint(1, (60.0, 40.0)))
    assert tool.image_marks(image).grid_points[:3] == ((30.5, 40.25), (60.0, 40.0), None)
    assert tool.apply_action(image, ui_tool.ClearGridPoint(0))
    assert tool.image_marks(image).next_grid_index() == 0

    image.kanatani.mode = "LINES"
    assert tool.apply_action(image, ui_tool.SetReferencePoint("ORIGIN", (200.0, 250.0)))
    assert tool.apply_action(image, ui_tool.SetReferencePoint("POINT", (260.0, 250.0)))
    marks = tool.image_marks(image)
    assert marks.reference_origin == (200.0, 250.0) and marks.reference_point == (260.0, 250.0)
    assert tool.apply_action(image, ui_tool.ClearReferencePoint("POINT"))
    assert tool.image_marks(image).reference_point is None


def test_a_refused_action_raises_the_operators_sentence(empty_scene, tool, ui_tool):
    image = flat_image()
    image.kanatani.mode = "GRID"
    with pytest.raises(RuntimeError) as info:
        tool.apply_action(image, ui_tool.AddLine(0, (1.0, 1.0), (50.0, 50.0)))
    assert "Grid Board mode" in ui_tool.operator_error_sentence(info.value)
    assert not ui_tool.operator_error_sentence(info.value).startswith("Error")


def test_the_session_starts_afresh_for_another_image(empty_scene, tool, ui_tool):
    a, b = flat_image("a"), flat_image("b")
    session = tool._Session()
    session.bind(a, None).handle(ui_tool.Event("MOVE", 5.0, 5.0), tool.image_marks(a))
    assert session.tool.preview(tool.image_marks(a)).cursor == (5.0, 5.0)
    session.bind(b, None)
    assert session.tool.preview(tool.image_marks(b)).cursor is None and session.image_name == "b"


# --- snap on release ---------------------------------------------------------------------------------------


class Reports:
    """Stands in for the modal operator: collects its reports."""

    def __init__(self):
        self.reports = []

    def report(self, kind, message):
        self.reports.append((set(kind), message))


def _distance_to_line(points, segment):
    (x1, y1, x2, y2) = segment
    d = np.array([x2 - x1, y2 - y1]) / np.hypot(x2 - x1, y2 - y1)
    n = np.array([-d[1], d[0]])
    return np.abs((np.asarray(points, float) - (x1, y1)) @ n)


def _mark_again_off_by(tool, image, set_index, line_index, offset_px, turn_deg):
    """Remove a marked line and the actions of drawing it again with the state machine: the middle 70% of
    it, shifted by ``offset_px`` along its normal and turned by ``turn_deg``. Returns (true segment, actions,
    marks before the gesture)."""
    line = image.kanatani.line_sets[set_index].lines[line_index]
    true = (*line.p1, *line.p2)
    assert bpy.ops.kanatani.remove_line(
        image_name=image.name, set_index=set_index, line_index=line_index
    ) == {"FINISHED"}
    p, q = np.array(true[:2]), np.array(true[2:])
    mid, half = (p + q) / 2, 0.35 * (q - p)
    a = np.radians(turn_deg)
    half = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]) @ half
    normal = np.array([-(q - p)[1], (q - p)[0]]) / np.hypot(*(q - p))
    start, end = mid - half + offset_px * normal, mid + half + offset_px * normal
    image.kanatani.active_set_index = set_index
    marks = tool.image_marks(image)
    ui_tool = installed("kanatani_addon.ui.tool")
    machine = ui_tool.MarkingTool()
    actions = machine.handle(ui_tool.Event("PRESS", *start), marks)
    actions += machine.handle(ui_tool.Event("MOVE", *((start + end) / 2)), marks)
    actions += machine.handle(ui_tool.Event("RELEASE", *end), marks)
    assert any(isinstance(a, ui_tool.AddLine) for a in actions)
    return true, actions, marks


def test_a_line_drawn_with_snap_on_release_lands_on_the_edge_and_is_solved_again(scene, tool):
    problem = installed("kanatani_addon.blender.problem")
    snap_ops = installed("kanatani_addon.blender.snap_ops")
    assert bpy.ops.kanatani.load_sample(sample="board_lines") == {"FINISHED"}
    image = bpy.data.images["board.png"]
    true, actions, marks = _mark_again_off_by(tool, image, 0, 1, 2.0, 1.0)
    reports = Reports()
    changed, message = tool.finish_gesture(reports, image, actions, marks, tool.line_snapper(image))
    assert changed
    line_set = image.kanatani.line_sets[0]
    line = line_set.lines[len(line_set.lines) - 1]
    snap = snap_ops.line_snap(line)
    assert snap is not None and snap["kind"] == "valley"
    assert message == (
        f"Snapped to a dark line: moved {line.edge_snap.move_max_px:.1f} px, turned "
        f"{line.edge_snap.turn_deg:.1f} deg; {line.edge_snap.rms_px:.2f} px RMS over "
        f"{line.edge_snap.point_count} edge points."
    )
    assert reports.reports == [({"INFO"}, message)]
    # both endpoints moved onto the board's line, and the edge points lie along it
    assert np.max(_distance_to_line([line.p1, line.p2], true)) < 0.05
    assert np.sqrt(np.mean(_distance_to_line(snap["edge_points"], true) ** 2)) < 0.1
    # the live solve ran on the snapped line: the stored result is the result of the marks as they are
    assert problem.result_is_current(image) and image.kanatani.error == ""


def test_a_released_endpoint_snaps_the_line_again(scene, tool, ui_tool):
    snap_ops = installed("kanatani_addon.blender.snap_ops")
    assert bpy.ops.kanatani.load_sample(sample="board_lines") == {"FINISHED"}
    image = bpy.data.images["board.png"]
    true = tuple(image.kanatani.line_sets[1].lines[0].p1) + tuple(image.kanatani.line_sets[1].lines[0].p2)
    marks = tool.image_marks(image)
    moved = (true[0] + 1.5, true[1] - 1.0)
    actions = [ui_tool.MoveEndpoint(1, 0, 0, moved)]
    reports = Reports()
    changed, message = tool.finish_gesture(reports, image, actions, marks, tool.line_snapper(image))
    line = image.kanatani.line_sets[1].lines[0]
    assert changed and message.startswith("Snapped to a dark line") and snap_ops.line_snap(line) is not None
    # the released endpoint went perpendicularly onto the edge, the other one stayed on it
    assert np.max(_distance_to_line([line.p1, line.p2], true)) < 0.05
    assert math.hypot(line.p2[0] - true[2], line.p2[1] - true[3]) < 0.05


def test_a_failed_snap_is_a_warning_and_leaves_the_drawn_line(scene, tool, ui_tool):
    snap_ops = installed("kanatani_addon.blender.snap_ops")
    image = flat_image("flat", 400, 300)
    marks = tool.image_marks(image)
    actions = [ui_tool.AddLine(0, (20.0, 30.0), (300.0, 60.0)), ui_tool.Select(0, 0)]
    reports = Reports()
    changed, message = tool.finish_gesture(reports, image, actions, marks, tool.line_snapper(image))
    line = image.kanatani.line_sets[0].lines[0]
    assert changed and message.startswith("No edge was found") and message.endswith(".")
    assert reports.reports == [({"WARNING"}, message)]
    assert (*line.p1, *line.p2) == (20.0, 30.0, 300.0, 60.0) and snap_ops.line_snap(line) is None
    # solved as after any edit: one line is not enough, and the panel says so
    assert image.kanatani.result_json == "" and "line" in image.kanatani.error


def test_without_the_preference_a_gesture_snaps_nothing(scene, tool):
    snap_ops = installed("kanatani_addon.blender.snap_ops")
    assert bpy.ops.kanatani.load_sample(sample="board_lines") == {"FINISHED"}
    image = bpy.data.images["board.png"]
    _true, actions, marks = _mark_again_off_by(tool, image, 0, 1, 2.0, 1.0)
    reports = Reports()
    assert tool.finish_gesture(reports, image, actions, marks, None) == (True, "")
    line_set = image.kanatani.line_sets[0]
    assert snap_ops.line_snap(line_set.lines[len(line_set.lines) - 1]) is None and reports.reports == []
