# SPDX-License-Identifier: GPL-3.0-or-later
"""The marking tool's state machine on synthetic event sequences (pure Python: runs without bpy)."""

from types import SimpleNamespace

import pytest

from kanatani_addon.ui.tool import (
    GRID_POINT_COUNT,
    HANDLE_RADIUS_PX,
    AddLine,
    Cancel,
    ClearGridPoint,
    ClearReferencePoint,
    Event,
    LineSetMarks,
    MarkingTool,
    Marks,
    MoveEndpoint,
    MoveLine,
    RemoveLine,
    Select,
    SetGridPoint,
    SetReferencePoint,
    apply_actions,
    hit_test,
    marks_from_settings,
    point_segment_distance,
    region_to_image,
    screen_pixel_size,
)


def two_sets(active=0):
    return Marks(
        line_sets=(
            LineSetMarks("X", ((100.0, 100.0, 300.0, 120.0), (100.0, 200.0, 300.0, 230.0))),
            LineSetMarks("Y", ((400.0, 100.0, 420.0, 300.0),)),
        ),
        active_set=active,
        image_size=(640, 480),
    )


def drag(tool, marks, path, pixel_size=1.0, **mods):
    """Press at path[0], move through path[1:-1], release at path[-1]; returns all actions in order."""
    actions = tool.handle(Event("PRESS", *path[0], **mods), marks, pixel_size)
    for p in path[1:]:
        actions += tool.handle(Event("MOVE", *p, **mods), marks, pixel_size)
    actions += tool.handle(Event("RELEASE", *path[-1], **mods), marks, pixel_size)
    return actions


def edits(actions):
    return [a for a in actions if not isinstance(a, Select)]


# --- lines ----------------------------------------------------------------------------------------------


def test_drag_on_empty_image_adds_a_line_to_the_active_set():
    marks = two_sets(active=1)
    tool = MarkingTool()
    tool.handle(Event("PRESS", 50.25, 400.5), marks)
    tool.handle(Event("MOVE", 120.0, 380.0), marks)
    preview = tool.preview(marks)
    assert preview.drag == "NEW_LINE" and preview.set_index == 1 and preview.line_index is None
    assert preview.line == (50.25, 400.5, 120.0, 380.0)
    actions = tool.handle(Event("RELEASE", 150.75, 370.0), marks)
    assert actions == [AddLine(1, (50.25, 400.5), (150.75, 370.0)), Select(1, 1)]
    assert not tool.dragging and tool.preview(marks).drag is None


def test_a_click_without_motion_adds_nothing():
    marks = two_sets()
    tool = MarkingTool()
    assert edits(drag(tool, marks, [(50.0, 400.0), (51.0, 401.0)])) == []  # 1.4 px < 4 screen px


def test_minimum_line_length_is_in_screen_pixels():
    marks = two_sets()
    # 6 image px is 6 screen px at 1:1 (a line) but 1.5 screen px at 4:1 zoom-out (a click)
    assert edits(drag(MarkingTool(), marks, [(50.0, 400.0), (56.0, 400.0)], pixel_size=1.0)) != []
    assert edits(drag(MarkingTool(), marks, [(50.0, 400.0), (56.0, 400.0)], pixel_size=4.0)) == []


def test_dragging_a_handle_moves_that_endpoint_by_the_mouse_motion_without_a_jump():
    marks = two_sets()
    tool = MarkingTool()
    # grab 3 px to the right of the end (300, 120) of line 0 in set X, move by (+10, -5)
    actions = drag(tool, marks, [(303.0, 120.0), (308.0, 118.0), (313.0, 115.0)])
    assert actions == [Select(0, 0), MoveEndpoint(0, 0, 1, (310.0, 115.0))]


def test_the_preview_shows_the_edited_line_during_an_endpoint_drag():
    marks = two_sets()
    tool = MarkingTool()
    tool.handle(Event("PRESS", 100.0, 200.0), marks)  # start of line 1 of set X
    tool.handle(Event("MOVE", 90.0, 210.0), marks)
    preview = tool.preview(marks)
    assert (preview.drag, preview.set_index, preview.line_index) == ("ENDPOINT", 0, 1)
    assert preview.line == (90.0, 210.0, 300.0, 230.0)


def test_hit_radius_scales_with_the_screen_pixel_size():
    marks = two_sets()
    far = 300.0 + 2.0 * HANDLE_RADIUS_PX - 1.0  # inside the radius only at 2 image px per screen px
    assert hit_test(marks, far, 120.0, 1.0) is None
    hit = hit_test(marks, far, 120.0, 2.0)
    assert (hit.kind, hit.set_index, hit.line_index, hit.endpoint) == ("ENDPOINT", 0, 0, 1)


def test_endpoint_handles_win_over_lines_and_the_active_set_wins_ties():
    marks = Marks(
        line_sets=(
            LineSetMarks("X", ((0.0, 0.0, 100.0, 0.0),)),
            LineSetMarks("Y", ((100.0, 0.0, 100.0, 100.0),)),
        ),
        active_set=1,
        image_size=(200, 200),
    )
    hit = hit_test(marks, 100.0, 0.0, 1.0)  # the shared corner: both sets have an endpoint here
    assert (hit.kind, hit.set_index, hit.endpoint) == ("ENDPOINT", 1, 0)
    hit = hit_test(marks, 50.0, 2.0, 1.0)
    assert (hit.kind, hit.set_index, hit.line_index) == ("LINE", 0, 0)
    assert hit.distance == pytest.approx(2.0, abs=1e-12)


def test_a_drag_starting_on_a_line_body_draws_a_new_line_across_it():
    marks = two_sets()
    actions = drag(MarkingTool(), marks, [(200.0, 110.0), (200.0, 150.0), (210.0, 180.0)])
    assert actions == [Select(0, 0), AddLine(0, (200.0, 110.0), (210.0, 180.0)), Select(0, 2)]


def test_alt_drag_moves_the_whole_line():
    marks = two_sets()
    actions = drag(MarkingTool(), marks, [(200.0, 110.0), (205.0, 112.0), (207.0, 113.0)], alt=True)
    assert edits(actions) == [MoveLine(0, 0, (107.0, 103.0), (307.0, 123.0))]


def test_ctrl_click_deletes_the_line_under_the_cursor_and_nothing_elsewhere():
    marks = two_sets()
    tool = MarkingTool()
    assert tool.handle(Event("PRESS", 410.0, 200.0, ctrl=True), marks) == [RemoveLine(1, 0)]
    assert not tool.dragging
    assert tool.handle(Event("PRESS", 600.0, 450.0, ctrl=True), marks) == []
    assert not tool.dragging


def test_x_key_deletes_the_hovered_line_else_the_selected_one():
    marks = two_sets()
    tool = MarkingTool()
    tool.handle(Event("MOVE", 200.0, 216.0), marks)  # over line 1 of set X (y = 215 there)
    assert tool.preview(marks).hover.line_index == 1
    assert tool.handle(Event("KEY", key="X"), marks) == [RemoveLine(0, 1)]
    # select line 0 of set Y by clicking it, move away, press Delete
    marks = two_sets()
    tool = MarkingTool()
    drag(tool, marks, [(410.0, 200.0), (410.0, 200.0)])
    assert tool.preview(marks).selected == (1, 0)
    tool.handle(Event("MOVE", 600.0, 450.0), marks)
    assert tool.handle(Event("KEY", key="DEL"), marks) == [RemoveLine(1, 0)]
    assert tool.preview(marks).selected is None
    assert tool.handle(Event("KEY", key="DEL"), marks) == []


def test_the_selection_follows_its_line_when_an_earlier_line_is_deleted():
    marks = two_sets()
    tool = MarkingTool()
    drag(tool, marks, [(200.0, 216.0), (200.0, 216.0)])  # select line 1 of set X
    assert tool.preview(marks).selected == (0, 1)
    actions = tool.handle(Event("PRESS", 200.0, 110.0, ctrl=True), marks)  # delete line 0 of set X
    assert actions == [RemoveLine(0, 0)]
    assert tool.preview(apply_actions(marks, actions)).selected == (0, 0)


def test_escape_and_right_click_cancel_a_drag():
    for key in ("ESC", "RIGHTMOUSE"):
        marks = two_sets()
        tool = MarkingTool()
        tool.handle(Event("PRESS", 50.0, 400.0), marks)
        tool.handle(Event("MOVE", 150.0, 300.0), marks)
        assert tool.handle(Event("KEY", key=key), marks) == [Cancel()]
        assert not tool.dragging and tool.preview(marks).line is None
        assert tool.handle(Event("RELEASE", 150.0, 300.0), marks) == []
    assert MarkingTool().handle(Event("KEY", key="ESC"), two_sets()) == []


def test_shift_scales_the_motion_down_for_sub_pixel_placement():
    marks = two_sets()
    tool = MarkingTool()
    tool.handle(Event("PRESS", 50.0, 400.0), marks)
    tool.handle(Event("MOVE", 150.0, 400.0), marks)  # normal: +100
    tool.handle(Event("MOVE", 160.0, 401.0, shift=True), marks)  # precise: +10, +1 -> +2, +0.2
    assert tool.preview(marks).precise
    assert tool.preview(marks).line == pytest.approx((50.0, 400.0, 152.0, 400.2), abs=1e-12)
    # releasing Shift mid-drag keeps the precise offset: no jump, normal speed again
    tool.handle(Event("MOVE", 165.0, 401.0), marks)
    actions = tool.handle(Event("RELEASE", 165.0, 401.0), marks)
    assert isinstance(actions[0], AddLine)
    assert actions[0].p2 == pytest.approx((157.0, 400.2), abs=1e-12)


def test_shift_while_hovering_places_the_start_precisely_and_snaps_back_when_released():
    marks = two_sets()
    tool = MarkingTool(precise_factor=0.1)
    tool.handle(Event("MOVE", 50.0, 400.0), marks)
    tool.handle(Event("MOVE", 53.0, 404.0, shift=True), marks)
    assert tool.preview(marks).cursor == pytest.approx((50.3, 400.4), abs=1e-12)
    tool.handle(Event("PRESS", 53.0, 404.0, shift=True), marks)
    tool.handle(Event("MOVE", 253.0, 404.0, shift=True), marks)
    actions = tool.handle(Event("RELEASE", 253.0, 404.0, shift=True), marks)
    assert actions[0].p1 == pytest.approx((50.3, 400.4), abs=1e-12)
    assert actions[0].p2 == pytest.approx((70.3, 400.4), abs=1e-12)
    tool.handle(Event("MOVE", 254.0, 404.0), marks)  # Shift up outside a drag: back under the mouse
    assert tool.preview(marks).cursor == (254.0, 404.0)


def test_a_new_line_without_any_set_targets_set_zero_which_the_wrapper_creates():
    marks = Marks(image_size=(640, 480))
    actions = drag(MarkingTool(), marks, [(10.0, 10.0), (100.0, 20.0)])
    assert actions[0] == AddLine(0, (10.0, 10.0), (100.0, 20.0))
    after = apply_actions(marks, actions)
    assert [s.axis for s in after.line_sets] == ["X"]
    assert after.line_sets[0].lines == ((10.0, 10.0, 100.0, 20.0),)


def test_hint_names_the_active_set():
    tool = MarkingTool()
    assert "add a line to 'Y lines' (Y, 1 line);" in tool.hint(two_sets(active=1))
    named = Marks(line_sets=(LineSetMarks("Z", ((0.0, 0.0, 1.0, 1.0),) * 2, name="verticals"),))
    assert "add a line to 'verticals' (Z, 2 lines);" in tool.hint(named)
    assert "a new X set" in tool.hint(Marks())


# --- grid ------------------------------------------------------------------------------------------------


def grid_marks(points=()):
    pts = list(points) + [None] * (GRID_POINT_COUNT - len(points))
    return Marks(mode="GRID", grid_points=tuple(pts), image_size=(640, 480))


def test_grid_clicks_place_p1_to_p9_in_order_with_the_next_point_exposed():
    marks = grid_marks()
    tool = MarkingTool()
    for k in range(GRID_POINT_COUNT):
        preview = tool.preview(marks)
        assert preview.next_grid_index == k
        assert f"Click P{k + 1}" in tool.hint(marks)
        target = (100.0 + 60.0 * k, 50.0 + 20.0 * k)
        actions = drag(tool, marks, [target])
        assert actions == [SetGridPoint(k, target)]
        marks = apply_actions(marks, actions)
    assert tool.preview(marks).next_grid_index is None
    assert "All nine points placed" in tool.hint(marks)
    assert drag(tool, marks, [(20.0, 460.0)]) == []  # nothing left to place


def test_a_grid_click_can_be_aimed_by_dragging_before_release():
    marks = grid_marks()
    tool = MarkingTool()
    tool.handle(Event("PRESS", 100.0, 100.0), marks)
    tool.handle(Event("MOVE", 103.0, 104.0, shift=True), marks)  # precise: +0.6, +0.8
    preview = tool.preview(marks)
    assert preview.drag == "GRID" and preview.grid_index == 0
    assert preview.grid_co == pytest.approx((100.6, 100.8), abs=1e-12)
    actions = tool.handle(Event("RELEASE", 103.0, 104.0, shift=True), marks)
    assert actions[0].index == 0 and actions[0].co == pytest.approx((100.6, 100.8), abs=1e-12)


def test_dragging_an_existing_grid_point_moves_it_and_clicking_it_changes_nothing():
    marks = grid_marks([(100.0, 100.0), (200.0, 100.0)])
    assert drag(MarkingTool(), marks, [(202.0, 103.0), (212.0, 98.0)]) == [SetGridPoint(1, (210.0, 95.0))]
    assert drag(MarkingTool(), marks, [(202.0, 103.0)]) == []


def test_ctrl_click_or_x_unsets_a_grid_point_which_becomes_the_next():
    marks = grid_marks([(100.0, 100.0), (200.0, 100.0), (300.0, 100.0)])
    tool = MarkingTool()
    actions = tool.handle(Event("PRESS", 201.0, 101.0, ctrl=True), marks)
    assert actions == [ClearGridPoint(1)]
    marks = apply_actions(marks, actions)
    assert tool.preview(marks).next_grid_index == 1
    tool.handle(Event("MOVE", 300.0, 98.0), marks)
    assert tool.handle(Event("KEY", key="X"), marks) == [ClearGridPoint(2)]


# --- reference points -----------------------------------------------------------------------------------


def test_place_mode_puts_the_reference_origin_under_the_next_click_once():
    marks = two_sets()
    tool = MarkingTool()
    tool.place = "ORIGIN"
    assert tool.preview(marks).place == "ORIGIN"
    assert "scene origin" in tool.hint(marks)
    assert drag(tool, marks, [(500.0, 400.0)]) == [SetReferencePoint("ORIGIN", (500.0, 400.0))]
    assert tool.place is None
    # the next drag draws a line again
    assert isinstance(drag(tool, marks, [(10.0, 10.0), (90.0, 10.0)])[0], AddLine)


def test_reference_points_are_dragged_and_ctrl_click_clears_them():
    from dataclasses import replace

    marks = replace(two_sets(), reference_origin=(500.0, 400.0), reference_point=(600.0, 420.0))
    assert drag(MarkingTool(), marks, [(601.0, 421.0), (611.0, 401.0)]) == [
        SetReferencePoint("POINT", (610.0, 400.0))
    ]
    actions = MarkingTool().handle(Event("PRESS", 500.0, 401.0, ctrl=True), marks)
    assert actions == [ClearReferencePoint("ORIGIN")]


def test_escape_leaves_place_mode():
    tool = MarkingTool()
    tool.place = "POINT"
    assert tool.handle(Event("KEY", key="ESC"), two_sets()) == [Cancel()]
    assert tool.place is None


# --- helpers ---------------------------------------------------------------------------------------------


def test_point_segment_distance():
    assert point_segment_distance(5.0, 3.0, 0.0, 0.0, 10.0, 0.0) == 3.0
    assert point_segment_distance(13.0, 4.0, 0.0, 0.0, 10.0, 0.0) == 5.0
    assert point_segment_distance(3.0, 4.0, 0.0, 0.0, 0.0, 0.0) == 5.0


def test_apply_actions_matches_the_operators_semantics():
    marks = two_sets()
    after = apply_actions(
        marks,
        [MoveEndpoint(0, 1, 0, (90.0, 190.0)), RemoveLine(0, 0), MoveLine(1, 0, (1.0, 2.0), (3.0, 4.0))],
    )
    assert after.line_sets[0].lines == ((90.0, 190.0, 300.0, 230.0),)
    assert after.line_sets[1].lines == ((1.0, 2.0, 3.0, 4.0),)
    assert marks.line_sets[0].lines[0] == (100.0, 100.0, 300.0, 120.0)  # the input is not changed


class FakeView2D:
    """An Image Editor view: image of W x H pixels shown at ``zoom`` with its bottom-left at (ox, oy)."""

    def __init__(self, size, zoom, ox, oy):
        self.size, self.zoom, self.ox, self.oy = size, zoom, ox, oy

    def region_to_view(self, x, y):
        return (x - self.ox) / (self.zoom * self.size[0]), (y - self.oy) / (self.zoom * self.size[1])


def test_region_to_image_flips_y_and_scales_by_the_zoom():
    view = FakeView2D((640, 480), 2.0, 100.0, 50.0)
    assert region_to_image(view, 100.0, 50.0, (640, 480)) == (0.0, 480.0)  # bottom-left corner
    assert region_to_image(view, 100.0 + 1280.0, 50.0 + 960.0, (640, 480)) == (640.0, 0.0)
    x, y = region_to_image(view, 101.0, 50.0 + 959.0, (640, 480))
    assert (x, y) == pytest.approx((0.5, 0.5), abs=1e-12)  # the centre of the top-left pixel
    assert screen_pixel_size(view, 300.0, 300.0, (640, 480)) == pytest.approx(0.5, abs=1e-12)


def test_marks_from_settings_reads_the_property_group_shape():
    def vec(x, y):
        return (x, y)

    settings = SimpleNamespace(
        mode="LINES",
        active_set_index=1,
        square_size=0.5,
        reference="SCALE",
        reference_origin=vec(1.0, 2.0),
        reference_origin_is_set=True,
        reference_point=vec(3.0, 4.0),
        reference_point_is_set=False,
        line_sets=[
            SimpleNamespace(
                axis="Z", negate=True, name="up", lines=[SimpleNamespace(p1=vec(1.5, 2.5), p2=vec(3.5, 4.5))]
            )
        ],
        grid_points=[SimpleNamespace(co=vec(9.0, 8.0), is_set=(k == 2)) for k in range(9)],
    )
    marks = marks_from_settings(settings, (64, 48))
    assert marks.line_sets == (LineSetMarks("Z", ((1.5, 2.5, 3.5, 4.5),), True, "up"),)
    assert marks.active_set == 1 and marks.image_size == (64, 48) and marks.square_size == 0.5
    assert marks.grid_points[2] == (9.0, 8.0) and marks.grid_points.count(None) == 8
    assert marks.reference_origin == (1.0, 2.0) and marks.reference_point is None
    assert marks.next_grid_index() == 0


def test_unknown_event_kinds_are_rejected():
    with pytest.raises(ValueError):
        MarkingTool().handle(Event("WIGGLE"), two_sets())


def test_hover_reports_the_line_under_the_cursor_and_clears_after_deletion():
    marks = two_sets()
    tool = MarkingTool()
    tool.handle(Event("MOVE", 410.0, 200.0), marks)
    hover = tool.preview(marks).hover
    assert (hover.kind, hover.set_index, hover.line_index) == ("LINE", 1, 0)
    assert hover.distance == point_segment_distance(410.0, 200.0, 400.0, 100.0, 420.0, 300.0)
    after = apply_actions(marks, tool.handle(Event("KEY", key="X"), marks))
    assert tool.preview(after).hover is None
