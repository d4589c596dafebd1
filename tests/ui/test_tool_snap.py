# SPDX-License-Identifier: GPL-3.0-or-later
"""Snap on release in the marking tool's pure half: which lines a gesture snaps, in which order, and what
happens on a refusal (carry_out with a fake apply and a fake snap; runs without bpy)."""

from test_tool_state import two_sets  # the same two line sets as the tool's state tests

from kanatani_addon.ui.tool import (
    AddLine,
    Event,
    GestureOutcome,
    MarkingTool,
    Marks,
    MoveEndpoint,
    MoveLine,
    RemoveLine,
    Select,
    SetGridPoint,
    carry_out,
    snap_targets,
)


def drag(tool, marks, path, **mods):
    actions = tool.handle(Event("PRESS", *path[0], **mods), marks)
    for p in path[1:]:
        actions += tool.handle(Event("MOVE", *p, **mods), marks)
    return actions + tool.handle(Event("RELEASE", *path[-1], **mods), marks)


class Recorder:
    """A fake Blender: apply() records the actions, snap() records the calls after them and answers."""

    def __init__(self, answer="Snapped to a dark line: 0.04 px RMS over 180 edge points.", refuse=None):
        self.calls = []
        self.answer = answer
        self.refuse = refuse

    def apply(self, action):
        if self.refuse is not None and isinstance(action, self.refuse):
            raise RuntimeError(
                "Error: This image is in Grid Board mode; switch to Line Sets to mark lines.\n"
            )
        self.calls.append(("apply", action))
        return not isinstance(action, Select) or action.set_index is not None

    def snap(self, set_index, line_index):
        self.calls.append(("snap", set_index, line_index))
        return self.answer


def test_a_drawn_line_is_snapped_after_it_is_added_at_its_new_index():
    marks = two_sets(active=1)
    actions = drag(MarkingTool(), marks, [(50.0, 400.0), (120.0, 380.0), (150.0, 370.0)])
    fake = Recorder()
    outcome = carry_out(actions, marks, fake.apply, fake.snap)
    assert fake.calls == [
        ("apply", AddLine(1, (50.0, 400.0), (150.0, 370.0))),
        ("apply", Select(1, 1)),
        ("snap", 1, 1),
    ]
    assert outcome == GestureOutcome(True, "", ((1, 1, fake.answer),))


def test_the_first_line_of_an_image_without_sets_is_snapped_in_the_new_set():
    marks = Marks(image_size=(640, 480))
    fake = Recorder()
    carry_out(drag(MarkingTool(), marks, [(10.0, 10.0), (200.0, 30.0)]), marks, fake.apply, fake.snap)
    assert fake.calls[-1] == ("snap", 0, 0)


def test_a_released_endpoint_and_a_moved_line_snap_that_line():
    marks = two_sets()
    fake = Recorder()
    actions = drag(MarkingTool(), marks, [(303.0, 120.0), (308.0, 118.0), (313.0, 115.0)])
    assert MoveEndpoint(0, 0, 1, (310.0, 115.0)) in actions
    carry_out(actions, marks, fake.apply, fake.snap)
    assert fake.calls[-1] == ("snap", 0, 0) and [c for c in fake.calls if c[0] == "snap"] == [("snap", 0, 0)]
    fake = Recorder()
    actions = drag(MarkingTool(), marks, [(410.0, 200.0), (415.0, 202.0)], alt=True)
    assert isinstance(actions[-1], MoveLine)
    carry_out(actions, marks, fake.apply, fake.snap)
    assert [c for c in fake.calls if c[0] == "snap"] == [("snap", 1, 0)]


def test_clicks_deletions_and_grid_points_snap_nothing():
    marks = two_sets()
    gestures = [
        [(410.0, 200.0), (410.0, 200.0)],  # a click selects line 0 of set Y
        [(50.0, 400.0), (51.0, 401.0)],  # too short for a line
        [(303.0, 120.0), (303.0, 120.0)],  # a handle pressed and released in place
    ]
    for path in gestures:
        fake = Recorder()
        carry_out(drag(MarkingTool(), marks, path), marks, fake.apply, fake.snap)
        assert [c for c in fake.calls if c[0] == "snap"] == [], path
    fake = Recorder()
    actions = MarkingTool().handle(Event("PRESS", 410.0, 200.0, ctrl=True), marks)
    assert actions == [RemoveLine(1, 0)]
    assert carry_out(actions, marks, fake.apply, fake.snap).snapped == ()
    grid = Marks(mode="GRID", image_size=(640, 480))
    actions = drag(MarkingTool(), grid, [(30.0, 40.0), (30.0, 40.0)])
    assert actions == [SetGridPoint(0, (30.0, 40.0))]
    assert carry_out(actions, grid, fake.apply, fake.snap).snapped == ()


def test_without_a_snap_nothing_is_snapped():
    marks = two_sets()
    fake = Recorder()
    outcome = carry_out(drag(MarkingTool(), marks, [(50.0, 400.0), (150.0, 370.0)]), marks, fake.apply)
    assert outcome.changed and outcome.snapped == ()
    assert [c[0] for c in fake.calls] == ["apply", "apply"]


def test_a_refusal_stops_the_gesture_before_the_snap():
    marks = two_sets()
    fake = Recorder(refuse=AddLine)
    actions = drag(MarkingTool(), marks, [(50.0, 400.0), (150.0, 370.0)])
    outcome = carry_out(actions, marks, fake.apply, fake.snap)
    assert outcome == GestureOutcome(
        False, "This image is in Grid Board mode; switch to Line Sets to mark lines.", ()
    )
    assert fake.calls == []  # neither the Select after the refused line nor a snap


def test_a_snap_that_did_nothing_says_nothing():
    marks = two_sets()
    fake = Recorder(answer=None)
    outcome = carry_out(
        drag(MarkingTool(), marks, [(50.0, 400.0), (150.0, 370.0)]), marks, fake.apply, fake.snap
    )
    assert outcome.snapped == ((0, 2, ""),)


def test_snap_targets_follow_removals_in_the_same_gesture():
    marks = two_sets()
    assert snap_targets([AddLine(0, (1.0, 1.0), (9.0, 9.0)), RemoveLine(0, 0)], marks) == [(0, 1)]
    assert snap_targets([MoveEndpoint(0, 1, 0, (5.0, 5.0)), RemoveLine(0, 1)], marks) == []
    assert snap_targets([MoveEndpoint(0, 1, 0, (5.0, 5.0)), RemoveLine(1, 0)], marks) == [(0, 1)]
    assert snap_targets([MoveEndpoint(0, 1, 0, (5.0, 5.0)), MoveEndpoint(0, 1, 1, (9.0, 5.0))], marks) == [
        (0, 1)
    ]
    assert snap_targets([AddLine(1, (1.0, 1.0), (9.0, 9.0)), AddLine(1, (2.0, 1.0), (9.0, 19.0))], marks) == [
        (1, 1),
        (1, 2),
    ]


def test_the_message_shows_until_the_next_press():
    marks = two_sets()
    tool = MarkingTool()
    tool.message = "Snapped to a step edge: 0.10 px RMS over 90 edge points."
    tool.handle(Event("MOVE", 200.0, 300.0), marks)
    assert tool.message.startswith("Snapped")  # hovering keeps it
    tool.handle(Event("PRESS", 200.0, 300.0), marks)
    assert tool.message == ""
    tool.message = "x"
    tool.reset()
    assert tool.message == ""
