# SPDX-License-Identifier: GPL-3.0-or-later
"""Drawing that goes where it is meant (issue 11): handles grab only under the cursor, Ctrl+Shift forces a
new line, the active set changes only by its keys (1 / 2 / 3) or the list, and the overlay names the set
that receives the next line next to the cursor."""

from test_tool_state import drag, edits, two_sets

from kanatani_addon.ui import overlay as ov
from kanatani_addon.ui.tool import (
    HANDLE_RADIUS_PX,
    ActivateSet,
    AddLine,
    Event,
    LineSetMarks,
    MarkingTool,
    Marks,
    MoveEndpoint,
    apply_actions,
)

# The default Home zoom of a 12 MP photo: one screen pixel is four image pixels.
PIXEL = 4.0


def test_a_drag_five_screen_pixels_from_another_sets_end_draws_a_new_line():
    marks = two_sets(active=1)  # Y is active; X line 1 ends at (300, 120)
    start = (300.0 + 5.0 * PIXEL * 0.6, 120.0 + 5.0 * PIXEL * 0.8)  # 5 screen px away
    actions = edits(drag(MarkingTool(), marks, [start, (340.0, 600.0)], PIXEL))
    assert actions == [AddLine(1, start, (340.0, 600.0))]
    after = apply_actions(marks, actions)
    assert after.line_sets[0].lines == marks.line_sets[0].lines  # the X line is untouched
    assert after.active_set == 1


def test_a_press_on_the_handle_grabs_it_without_switching_the_active_set():
    marks = two_sets(active=1)
    inside = (300.0 + 0.9 * HANDLE_RADIUS_PX * PIXEL, 120.0)
    tool = MarkingTool()
    tool.handle(Event("PRESS", *inside), marks, PIXEL)
    tool.handle(Event("MOVE", inside[0] + 10.0, 130.0), marks, PIXEL)
    preview = tool.preview(marks)
    assert preview.drag == "ENDPOINT" and preview.set_index == 0 and preview.target_set == 1
    assert "another set" in tool.hint(marks)
    label = ov.build_overlay(marks, preview=preview).of_kind("target_set")
    assert [lb.text for lb in label] == ["line 1 of X lines"]
    actions = tool.handle(Event("RELEASE", inside[0] + 10.0, 130.0), marks, PIXEL)
    assert edits(actions) == [MoveEndpoint(0, 0, 1, (310.0, 130.0))]
    assert not any(isinstance(a, ActivateSet) for a in actions)


def test_ctrl_shift_always_starts_a_new_line():
    marks = two_sets(active=1)
    tool = MarkingTool()
    actions = edits(drag(tool, marks, [(300.0, 120.0), (300.0, 120.0)], PIXEL, ctrl=True, shift=True))
    # Shift is precise mode: the cursor moves at 0.2 of the mouse; a real drag needs the mouse to move far
    assert actions == []
    tool = MarkingTool()
    tool.handle(Event("PRESS", 300.0, 120.0, ctrl=True, shift=True), marks, PIXEL)
    tool.handle(Event("MOVE", 400.0, 520.0, ctrl=True, shift=True), marks, PIXEL)
    actions = edits(tool.handle(Event("RELEASE", 400.0, 520.0, ctrl=True, shift=True), marks, PIXEL))
    assert actions == [AddLine(1, (300.0, 120.0), (320.0, 200.0))]


def test_keys_switch_the_set_also_during_a_drag():
    marks = two_sets(active=0)
    tool = MarkingTool()
    assert tool.handle(Event("KEY", key="TWO"), marks) == [ActivateSet(1, "Y")]
    marks = apply_actions(marks, [ActivateSet(1, "Y")])
    assert marks.active_set == 1 and tool.preview(marks).target_set == 1
    tool.handle(Event("PRESS", 20.0, 400.0), marks)
    tool.handle(Event("MOVE", 60.0, 420.0), marks)
    assert [lb.text for lb in ov.build_overlay(marks, preview=tool.preview(marks)).of_kind("target_set")] == [
        "Y lines"
    ]
    switch = tool.handle(Event("KEY", key="THREE"), marks)
    assert switch == [ActivateSet(2, "Z")]  # no Z set yet: one is made
    assert "'Z lines' (Z)" not in tool.hint(marks)  # the hint names the new set once it exists
    marks = apply_actions(marks, switch)
    assert marks.line_sets[2] == LineSetMarks("Z", (), False, "Z lines") and marks.active_set == 2
    assert tool.preview(marks).set_index == 2
    assert "'Z lines' (Z)" in tool.hint(marks)
    actions = edits(tool.handle(Event("RELEASE", 80.0, 430.0), marks))
    assert actions == [AddLine(2, (20.0, 400.0), (80.0, 430.0))]
    assert tool.handle(Event("KEY", key="ONE"), marks) == [ActivateSet(0, "X")]
    assert tool.handle(Event("KEY", key="FOUR"), marks) == []
    assert tool.handle(Event("KEY", key="ONE"), Marks(mode="GRID")) == []


def test_the_cursor_label_names_the_receiving_set():
    marks = two_sets(active=0)
    tool = MarkingTool()
    tool.handle(Event("MOVE", 500.0, 400.0), marks)
    labels = ov.build_overlay(marks, preview=tool.preview(marks)).of_kind("target_set")
    assert [(lb.text, lb.position, lb.color) for lb in labels] == [
        ("X lines", (500.0, 400.0), ov.axis_color("X"))
    ]
    named = Marks(line_sets=(LineSetMarks("Y", (), name="Facade"),), image_size=(640, 480))
    labels = ov.build_overlay(named, preview=MarkingTool().preview(named)).of_kind("target_set")
    assert labels == []  # no cursor yet
    tool = MarkingTool()
    tool.handle(Event("MOVE", 10.0, 10.0), named)
    assert [lb.text for lb in ov.build_overlay(named, preview=tool.preview(named)).of_kind("target_set")] == [
        "Facade"
    ]
    empty = Marks(image_size=(640, 480))
    tool = MarkingTool()
    tool.handle(Event("MOVE", 10.0, 10.0), empty)
    assert [lb.text for lb in ov.build_overlay(empty, preview=tool.preview(empty)).of_kind("target_set")] == [
        "new X set"
    ]
    # no label without the tool (the raster export)
    assert ov.build_overlay(marks).of_kind("target_set") == []


def test_flagged_and_excluded_lines_are_drawn_apart():
    marks = Marks(
        line_sets=(
            LineSetMarks(
                "X",
                ((0.0, 0.0, 100.0, 0.0), (0.0, 50.0, 100.0, 60.0), (0, 90, 100, 95)),
                excluded=(False, False, True),
            ),
            LineSetMarks("Y", ((200.0, 0.0, 210.0, 100.0), (300.0, 0.0, 290.0, 100.0))),
        ),
        image_size=(640, 480),
    )
    message = "Line 2 of the x set misses the x vanishing point by 6.2 sigma"

    def columns(sigma, flagged):
        """A set's lines as nvector.line_test writes them: one list a field, sentences for flagged lines."""
        n = len(sigma)
        return {
            "lines": {
                "excluded": [False] * n,
                "tested": [True] * n,
                "sigma": sigma,
                "chi2": [s * s for s in sigma],
                "p": [0.5] * n,
                "flagged": [i == flagged for i in range(n)],
                "messages": [{"index": flagged, "message": message}] if flagged is not None else [],
            }
        }

    result = {
        "focal_px": 500.0,
        "line_tests": {"x": columns([0.5, 6.2, 0.5], 1), "y": columns([0.5, 0.5], None)},
    }
    assert ov.flagged_lines(result, marks) == {(0, 1): (6.2, message)}
    built = ov.build_overlay(marks, result)
    halos = built.of_kind("flagged")
    assert [(h.p1, h.p2) for h in halos] == [((0.0, 50.0), (100.0, 60.0))]
    assert [lb.text for lb in built.of_kind("flagged_sigma")] == ["6.2\u03c3"]
    # the halo lies under the marked lines
    kinds = [seg.kind for seg in built.segments]
    assert kinds.index("flagged") < kinds.index("line")
    excluded = built.of_kind("excluded_line")
    assert len(excluded) == 1 and excluded[0].color[3] == ov.EXCLUDED_ALPHA
    # a stale result flags nothing (its line numbers may be old)
    assert ov.build_overlay(marks, result, result_stale=True).of_kind("flagged") == []
    # line tests of other marks (another count of lines) are ignored
    assert ov.flagged_lines({"line_tests": {"x": columns([6.2], 0)}}, marks) == {}


def test_the_hover_highlight_is_drawn_apart_from_the_cached_frame():
    from kanatani_addon.ui.tool import Hit

    marks = two_sets()
    line = ov.hover_overlay(marks, Hit("LINE", 0, 1))
    assert [(s.p1, s.p2, s.width, s.color) for s in line.segments] == [
        ((100.0, 200.0), (300.0, 230.0), ov.Style().hover_line_width, ov.axis_color("X"))
    ]
    handle = ov.hover_overlay(marks, Hit("ENDPOINT", 1, 0, 1))
    assert [(d.center, d.filled, d.color) for d in handle.discs] == [((420.0, 300.0), True, ov.WHITE)]
    assert (
        ov.hover_overlay(marks, None).segments == []
        and ov.hover_overlay(marks, Hit("LINE", 5, 0)).segments == []
    )
