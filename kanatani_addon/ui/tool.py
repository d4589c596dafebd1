# SPDX-License-Identifier: GPL-3.0-or-later
"""The marking tool's state machine: events in, actions out (no bpy).

:class:`MarkingTool` takes synthetic events (:class:`Event`: press, move, release, key; positions in image
pixels; Shift/Ctrl/Alt) together with the current marks as plain data (:class:`Marks`) and returns actions
(:class:`AddLine` to the active set, :class:`MoveEndpoint` i of line j, :class:`RemoveLine`,
:class:`SetGridPoint` k ...) plus a transient :class:`Preview` that the overlay draws while a drag is in
progress. It never writes anything itself, so it is tested on event sequences without Blender
(tests/ui/test_tool_state.py). blender/tool.py is the modal wrapper that feeds it Blender events and carries
out its actions through the ``kanatani.*`` operators.

:func:`carry_out` applies a gesture's actions and snaps the lines of :func:`snap_targets` (snap on release,
a preference); it is tested with a fake snap.

Pixels follow the project convention: origin at the top-left corner of the image, x right, y down, the centre
of the top-left pixel at (0.5, 0.5).

Gestures (lines mode):
    drag on empty image        add a line to the active set (the set is named next to the cursor)
    drag an endpoint handle    move that endpoint (relative to where it was grabbed: no jump); a press
                               grabs a handle only ON it (HANDLE_RADIUS_PX screen pixels, the drawn
                               handle), so a line can start right next to another line's end
    Ctrl+Shift-drag            always a new line, even on a handle (precise, as Shift is held)
    1 / 2 / 3                  the X / Y / Z set receives the lines (also during a drag; a set of that
                               axis is made when there is none); only these keys and the set list change
                               the active set: selecting or editing another set's line does not
    Alt-drag a line            move the whole line
    Ctrl-click a line, or X / Delete over it   delete it
    click a line               select it (X / Delete then deletes it even when the cursor moved away)
    hold Shift                 precise mode: the cursor moves at ``precise_factor`` (0.2) of the mouse speed
    Esc or right-click         cancel the drag in progress
Grid mode: click (or drag, to aim) P1..P9 in order; drag an existing point to move it; Ctrl-click or
X / Delete over a point to unset it, so it becomes the next one to place.
"""

import math
from dataclasses import dataclass, field, replace

from .sets import axis_for_key, default_set_name, set_for_axis

GRID_POINT_COUNT = 9
AXES = ("X", "Y", "Z")

# Hit radii and thresholds are in screen pixels; the wrapper passes the size of one screen pixel in image
# pixels, so hit testing feels the same at every zoom.
# A press grabs a handle only when it is on the drawn handle (ui.overlay.Style.handle_radius): users start
# lines at corners, right next to other lines' ends (issue 11: 9 px grabbed lines 5 px away).
HANDLE_RADIUS_PX = 4.0
LINE_PICK_PX = 6.0
GRID_PICK_PX = 10.0
MIN_LINE_PX = 4.0
PRECISE_FACTOR = 0.2


# --- plain data -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LineSetMarks:
    """One set of lines parallel in the scene.

    axis: 'X', 'Y' or 'Z' (the colour); negate: the set's sign; lines: tuple of (x1, y1, x2, y2) in pixels.
    """

    axis: str = "X"
    lines: tuple = ()
    negate: bool = False
    name: str = ""
    excluded: tuple = ()  # per line: True when the line is left out of the solve (empty: none)

    def is_excluded(self, line_index):
        return line_index < len(self.excluded) and bool(self.excluded[line_index])


@dataclass(frozen=True)
class Marks:
    """The marks of one image as plain data (what the tool and the overlay need, nothing more).

    mode: 'LINES' or 'GRID'; line_sets: tuple of :class:`LineSetMarks`; active_set: index of the set that new
    lines go to; grid_points: 9 entries, (x, y) pixels or None when not placed; image_size: (W, H) pixels;
    square_size: scene length of one board square (grid mode); reference_origin / reference_point: (x, y) or
    None (lines mode scale reference).
    """

    mode: str = "LINES"
    line_sets: tuple = ()
    active_set: int = 0
    grid_points: tuple = (None,) * GRID_POINT_COUNT
    image_size: tuple = (1, 1)
    square_size: float = 1.0
    reference_origin: tuple | None = None
    reference_point: tuple | None = None

    def line(self, set_index, line_index):
        """(x1, y1, x2, y2) of line ``line_index`` of set ``set_index``."""
        return self.line_sets[set_index].lines[line_index]

    def next_grid_index(self):
        """Index 0..8 of the first grid point not placed yet, or None when all nine are placed."""
        for index in range(GRID_POINT_COUNT):
            if index >= len(self.grid_points) or self.grid_points[index] is None:
                return index
        return None


@dataclass(frozen=True)
class Event:
    """One input event. kind: 'PRESS' | 'MOVE' | 'RELEASE' (left button) | 'KEY'.

    x, y: the mouse position in image pixels (top-left origin, y down), fractional; key (for 'KEY'): 'X',
    'DEL', 'ESC' or 'RIGHTMOUSE'.
    """

    kind: str
    x: float = 0.0
    y: float = 0.0
    shift: bool = False
    ctrl: bool = False
    alt: bool = False
    key: str = ""


# --- actions ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AddLine:
    """Add the segment p1 -> p2 (pixels) to line set ``set_index``."""

    set_index: int
    p1: tuple
    p2: tuple


@dataclass(frozen=True)
class MoveEndpoint:
    """Move endpoint ``endpoint`` (0 = p1, 1 = p2) of line ``line_index`` of set ``set_index`` to ``co``."""

    set_index: int
    line_index: int
    endpoint: int
    co: tuple


@dataclass(frozen=True)
class MoveLine:
    """Move both endpoints of a line (an Alt-drag)."""

    set_index: int
    line_index: int
    p1: tuple
    p2: tuple


@dataclass(frozen=True)
class RemoveLine:
    set_index: int
    line_index: int


@dataclass(frozen=True)
class SetGridPoint:
    """Place (or move) grid point ``index`` (0..8 for P1..P9) at ``co`` pixels."""

    index: int
    co: tuple


@dataclass(frozen=True)
class ClearGridPoint:
    """Unset grid point ``index``; it becomes the next point to place."""

    index: int


@dataclass(frozen=True)
class SetReferencePoint:
    """Place (or move) the scale reference point ``which`` ('ORIGIN' or 'POINT') at ``co`` pixels."""

    which: str
    co: tuple


@dataclass(frozen=True)
class ClearReferencePoint:
    which: str


@dataclass(frozen=True)
class Select:
    """The selection changed: line ``line_index`` of set ``set_index``, or nothing (both None)."""

    set_index: int | None
    line_index: int | None


@dataclass(frozen=True)
class ActivateSet:
    """Make set ``set_index`` the one that receives new lines; when set_index is the number of sets, a new
    set of scene axis ``axis`` is made first."""

    set_index: int
    axis: str


@dataclass(frozen=True)
class Cancel:
    """The drag in progress was cancelled; nothing changed."""


EDIT_ACTIONS = (
    AddLine,
    MoveEndpoint,
    MoveLine,
    RemoveLine,
    SetGridPoint,
    ClearGridPoint,
    SetReferencePoint,
    ClearReferencePoint,
)
REFERENCE_KINDS = ("ORIGIN", "POINT")


# --- hit testing ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Hit:
    """What is under the cursor. kind: 'ENDPOINT' | 'LINE' | 'GRID' | 'REFERENCE' (which: 'ORIGIN' or
    'POINT'); distance in image pixels."""

    kind: str
    set_index: int | None = None
    line_index: int | None = None
    endpoint: int | None = None
    grid_index: int | None = None
    distance: float = 0.0
    which: str | None = None


def point_segment_distance(px, py, x1, y1, x2, y2):
    """Euclidean distance from the point (px, py) to the segment (x1, y1)-(x2, y2), all in the same units."""
    dx, dy = x2 - x1, y2 - y1
    length2 = dx * dx + dy * dy
    if length2 <= 0.0:
        return math.hypot(px - x1, py - y1)
    t = max(0.0, min(1.0, ((px - x1) * dx + (py - y1) * dy) / length2))
    return math.hypot(px - (x1 + t * dx), py - (y1 + t * dy))


def hit_test(marks, x, y, pixel_size):
    """The mark under (x, y) pixels, or None. ``pixel_size``: image pixels per screen pixel (> 0).

    Lines mode: the reference origin and point (within GRID_PICK_PX screen pixels) win over endpoint handles
    (HANDLE_RADIUS_PX), which win over lines (LINE_PICK_PX); the nearest candidate wins, and among equals the
    active set wins. Grid mode: placed grid points within GRID_PICK_PX.
    """
    scale = max(float(pixel_size), 1e-12)
    if marks.mode == "GRID":
        best = None
        for index, co in enumerate(marks.grid_points[:GRID_POINT_COUNT]):
            if co is None:
                continue
            d = math.hypot(x - co[0], y - co[1])
            if d <= GRID_PICK_PX * scale and (best is None or d < best.distance):
                best = Hit("GRID", grid_index=index, distance=d)
        return best

    reference = None
    for which, co in (("ORIGIN", marks.reference_origin), ("POINT", marks.reference_point)):
        if co is not None:
            d = math.hypot(x - co[0], y - co[1])
            if d <= GRID_PICK_PX * scale and (reference is None or d < reference.distance):
                reference = Hit("REFERENCE", distance=d, which=which)
    if reference is not None:
        return reference

    def priority(set_index):  # the active set first when two candidates are equally near
        return 0 if set_index == marks.active_set else 1

    handle = None
    line_hit = None
    for s, line_set in enumerate(marks.line_sets):
        for j, (x1, y1, x2, y2) in enumerate(line_set.lines):
            for e, (ex, ey) in enumerate(((x1, y1), (x2, y2))):
                d = math.hypot(x - ex, y - ey)
                if d <= HANDLE_RADIUS_PX * scale:
                    key = (d, priority(s))
                    if handle is None or key < (handle.distance, priority(handle.set_index)):
                        handle = Hit("ENDPOINT", s, j, e, distance=d)
            d = point_segment_distance(x, y, x1, y1, x2, y2)
            if d <= LINE_PICK_PX * scale:
                key = (d, priority(s))
                if line_hit is None or key < (line_hit.distance, priority(line_hit.set_index)):
                    line_hit = Hit("LINE", s, j, distance=d)
    return handle or line_hit


# --- the state machine ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Preview:
    """Transient state for drawing: never stored on the image.

    cursor: effective cursor (x, y) pixels (differs from the mouse in precise mode); precise: Shift held;
    hover: the :class:`Hit` under the cursor or None; selected: (set_index, line_index) or None; drag: None |
    'NEW_LINE' | 'ENDPOINT' | 'LINE' | 'GRID' | 'REFERENCE'; line: the dragged line (x1, y1, x2, y2) as it
    would be stored;
    set_index / line_index: the line being edited (line_index None for a new line); grid_index / grid_co: the
    grid point being placed or moved; next_grid_index: the point the next click places (grid mode), or None;
    reference / reference_co: the reference point being placed or moved ('ORIGIN' or 'POINT'); place: the
    reference point the next click places (see :attr:`MarkingTool.place`), or None.
    """

    cursor: tuple | None = None
    precise: bool = False
    hover: Hit | None = None
    selected: tuple | None = None
    drag: str | None = None
    line: tuple | None = None
    set_index: int | None = None
    line_index: int | None = None
    grid_index: int | None = None
    grid_co: tuple | None = None
    next_grid_index: int | None = None
    reference: str | None = None
    reference_co: tuple | None = None
    place: str | None = None
    target_set: int | None = None


@dataclass
class _Drag:
    kind: str
    start: tuple  # effective cursor at the press
    set_index: int | None = None
    line_index: int | None = None
    endpoint: int | None = None
    original: tuple | None = None  # the line (x1, y1, x2, y2) or the grid point (x, y) before the drag
    grid_index: int | None = None
    which: str | None = None
    moved: bool = False


@dataclass
class MarkingTool:
    """The marking tool's state machine. Feed it events with :meth:`handle`; read :meth:`preview`.

    precise_factor: mouse-to-cursor speed while Shift is held. The cursor is integrated from mouse motion, so
    in precise mode it lags behind the mouse and can be placed to a fraction of a screen pixel; when Shift is
    released outside a drag it jumps back to the mouse.

    place: None, or 'ORIGIN' / 'POINT': the next press in lines mode places that scale reference point instead
    of starting a line (one shot: it resets after the point is placed or the drag is cancelled).

    message: what the last gesture's follow-up said (the snap on release), shown with the hint until the
    next press; "" for nothing.
    """

    precise_factor: float = PRECISE_FACTOR
    place: str | None = None
    message: str = ""
    _cursor: tuple | None = None
    _mouse: tuple | None = None
    _precise: bool = False
    _hover: Hit | None = None
    _selected: tuple | None = None
    _drag: _Drag | None = field(default=None, repr=False)

    # -- public ---------------------------------------------------------------------------------------------

    @property
    def dragging(self):
        """True while a press started a drag that has not been released or cancelled."""
        return self._drag is not None

    def reset(self):
        """Forget everything (another image, or the tool was switched off)."""
        self._cursor = self._mouse = None
        self._precise = False
        self._hover = None
        self._selected = None
        self._drag = None
        self.place = None
        self.message = ""

    def handle(self, event, marks, pixel_size=1.0):
        """Process one :class:`Event` against ``marks`` (:class:`Marks`); returns a list of actions.

        pixel_size: the size of one screen pixel in image pixels (zoom 2:1 gives 0.5); hit radii scale with
        it.
        """
        pixel_size = float(pixel_size) if pixel_size and pixel_size > 0 else 1.0
        self._validate_selection(marks)
        if event.kind == "KEY":
            return self._key(event, marks, pixel_size)
        self._track(event)
        if event.kind == "PRESS":
            return self._press(event, marks, pixel_size)
        if event.kind == "MOVE":
            if self._drag is None:
                self._hover = hit_test(marks, *self._cursor, pixel_size)
            else:
                self._drag.moved = True
            return []
        if event.kind == "RELEASE":
            return self._release(marks, pixel_size)
        raise ValueError(f"unknown event kind {event.kind!r}")

    def preview(self, marks):
        """The :class:`Preview` to draw for the current state over ``marks``."""
        next_grid = marks.next_grid_index() if marks.mode == "GRID" else None
        place = self.place if marks.mode == "LINES" else None
        base = Preview(
            cursor=self._cursor,
            precise=self._precise,
            hover=self._hover,
            selected=self._selected,
            next_grid_index=next_grid,
            place=place,
            target_set=self._target_set(marks) if marks.mode == "LINES" else None,
        )
        drag = self._drag
        if drag is None:
            return base
        if drag.kind in ("NEW_LINE", "ENDPOINT", "LINE"):
            return replace(
                base,
                hover=None,
                drag=drag.kind,
                line=self._dragged_line(),
                set_index=drag.set_index,
                line_index=drag.line_index,
                target_set=drag.set_index if drag.kind == "NEW_LINE" else base.target_set,
            )
        if drag.kind == "REFERENCE":
            return replace(
                base, hover=None, drag="REFERENCE", reference=drag.which, reference_co=self._dragged_grid()
            )
        return replace(
            base, hover=None, drag="GRID", grid_index=drag.grid_index, grid_co=self._dragged_grid()
        )

    def hint(self, marks):
        """One line of help for the header / status bar, naming the next grid point in grid mode."""
        drag = self._drag
        if drag is not None:
            if drag.kind == "GRID":
                what = f"place P{drag.grid_index + 1}"
            elif drag.kind == "REFERENCE":
                what = f"place the reference {drag.which.lower()}"
            elif drag.kind == "NEW_LINE":
                what = f"release to add the line to {_set_title(marks, drag.set_index)}; 1 / 2 / 3: X / Y / Z"
            elif drag.set_index is not None and drag.set_index != self._target_set(marks):
                what = (
                    f"release to move line {drag.line_index + 1} of {_set_title(marks, drag.set_index)} "
                    "(another set)"
                )
            else:
                what = "release to move"
            return f"{what}; Shift: precise; Esc or right-click: cancel"
        if marks.mode == "GRID":
            index = marks.next_grid_index()
            head = (
                f"Click P{index + 1} ({_GRID_PLACE[index]})"
                if index is not None
                else "All nine points placed"
            )
            return f"{head}; drag a point to move it; Ctrl-click or X: unset it; Shift: precise"
        if self.place is not None:
            what = (
                "the scene origin (a point on the X-Y plane)"
                if self.place == "ORIGIN"
                else "the second point, at the reference distance from the origin"
            )
            return f"Click {what}; Shift: precise; Esc: cancel"
        if marks.line_sets:
            active = marks.line_sets[min(max(marks.active_set, 0), len(marks.line_sets) - 1)]
            count = len(active.lines)
            target = (
                f"'{active.name or active.axis + ' lines'}' ({active.axis}, "
                f"{count} line{'' if count == 1 else 's'})"
            )
        else:
            target = "a new X set"
        return (
            f"Drag: add a line to {target}; 1 / 2 / 3: X / Y / Z set; drag a handle: move it; "
            "Ctrl+Shift-drag: new line; Alt-drag: move a line; Ctrl-click or X: delete; Shift: precise"
        )

    # -- internals ------------------------------------------------------------------------------------------

    def _track(self, event):
        """Integrate the effective cursor from mouse motion (scaled down while Shift is held)."""
        mouse = (float(event.x), float(event.y))
        if self._cursor is None or self._mouse is None:
            self._cursor = mouse
        elif event.shift:
            factor = self.precise_factor
            self._cursor = (
                self._cursor[0] + factor * (mouse[0] - self._mouse[0]),
                self._cursor[1] + factor * (mouse[1] - self._mouse[1]),
            )
        elif self._drag is None:
            self._cursor = mouse  # outside a drag, leaving precise mode snaps back to the mouse
        else:
            # during a drag the offset built up in precise mode is kept, so the cursor does not jump
            self._cursor = (
                self._cursor[0] + mouse[0] - self._mouse[0],
                self._cursor[1] + mouse[1] - self._mouse[1],
            )
        self._mouse = mouse
        self._precise = bool(event.shift)

    def _validate_selection(self, marks):
        sel = self._selected
        if sel is not None:
            s, j = sel
            if marks.mode != "LINES" or s >= len(marks.line_sets) or j >= len(marks.line_sets[s].lines):
                self._selected = None
        hover = self._hover
        if hover is not None and self._drag is None:
            if hover.kind == "GRID":
                if marks.mode != "GRID" or marks.grid_points[hover.grid_index] is None:
                    self._hover = None
            elif hover.kind == "REFERENCE":
                co = marks.reference_origin if hover.which == "ORIGIN" else marks.reference_point
                if marks.mode != "LINES" or co is None:
                    self._hover = None
            elif (
                marks.mode != "LINES"
                or hover.set_index >= len(marks.line_sets)
                or hover.line_index >= len(marks.line_sets[hover.set_index].lines)
            ):
                self._hover = None

    def _press(self, event, marks, pixel_size):
        self.message = ""  # a new gesture: the last one's message is old news
        if self._drag is not None:  # a second press without a release: finish nothing, start over
            self._drag = None
        x, y = self._cursor
        hit = hit_test(marks, x, y, pixel_size)
        self._hover = hit
        if marks.mode == "GRID":
            if hit is not None and event.ctrl:
                return [ClearGridPoint(hit.grid_index)]
            if hit is not None:
                self._drag = _Drag(
                    "GRID",
                    (x, y),
                    grid_index=hit.grid_index,
                    original=tuple(marks.grid_points[hit.grid_index]),
                )
                return []
            index = marks.next_grid_index()
            if index is None or event.ctrl:
                return []
            self._drag = _Drag("GRID", (x, y), grid_index=index, original=None)
            return []

        if self.place is not None:
            self._drag = _Drag("REFERENCE", (x, y), which=self.place, original=None)
            return []
        if event.ctrl and event.shift:
            # always a new line, whatever is under the cursor
            self._drag = _Drag("NEW_LINE", (x, y), self._target_set(marks), None, original=None)
            return []
        if hit is not None and hit.kind == "REFERENCE":
            if event.ctrl:
                return [ClearReferencePoint(hit.which)]
            co = marks.reference_origin if hit.which == "ORIGIN" else marks.reference_point
            self._drag = _Drag("REFERENCE", (x, y), which=hit.which, original=tuple(co))
            return []
        if event.ctrl:
            if hit is None:
                return []
            self._forget_line(hit.set_index, hit.line_index)
            return [RemoveLine(hit.set_index, hit.line_index)]
        actions = []
        if hit is not None:
            self._selected = (hit.set_index, hit.line_index)
            actions.append(Select(hit.set_index, hit.line_index))
        if hit is not None and hit.kind == "ENDPOINT":
            self._drag = _Drag(
                "ENDPOINT",
                (x, y),
                hit.set_index,
                hit.line_index,
                hit.endpoint,
                original=tuple(marks.line(hit.set_index, hit.line_index)),
            )
        elif hit is not None and event.alt:
            self._drag = _Drag(
                "LINE",
                (x, y),
                hit.set_index,
                hit.line_index,
                original=tuple(marks.line(hit.set_index, hit.line_index)),
            )
        elif hit is not None:
            # a press on a line body may be a click (select) or the start of a new line that crosses it;
            # it becomes a new line once dragged far enough, so lines can still be drawn across others
            self._drag = _Drag("NEW_LINE", (x, y), self._target_set(marks), None, original=None)
        else:
            self._drag = _Drag("NEW_LINE", (x, y), self._target_set(marks), None, original=None)
            if self._selected is not None:
                self._selected = None
                actions.append(Select(None, None))
        return actions

    def _release(self, marks, pixel_size):
        drag = self._drag
        self._drag = None
        if drag is None:
            return []
        x, y = self._cursor
        actions = []
        if drag.kind == "NEW_LINE":
            line = (drag.start[0], drag.start[1], x, y)
            if math.hypot(x - drag.start[0], y - drag.start[1]) < MIN_LINE_PX * pixel_size:
                return []  # a click, not a line
            actions.append(AddLine(drag.set_index, line[:2], line[2:]))
            count = len(marks.line_sets[drag.set_index].lines) if drag.set_index < len(marks.line_sets) else 0
            self._selected = (drag.set_index, count)
            actions.append(Select(drag.set_index, count))
        elif drag.kind == "ENDPOINT":
            line = self._dragged_line(drag)
            co = line[2:] if drag.endpoint else line[:2]
            if drag.moved and tuple(co) != tuple(drag.original[2 * drag.endpoint : 2 * drag.endpoint + 2]):
                actions.append(MoveEndpoint(drag.set_index, drag.line_index, drag.endpoint, tuple(co)))
        elif drag.kind == "LINE":
            line = self._dragged_line(drag)
            if drag.moved and tuple(line) != tuple(drag.original):
                actions.append(MoveLine(drag.set_index, drag.line_index, line[:2], line[2:]))
        elif drag.kind == "GRID":
            co = self._dragged_grid(drag)
            if drag.original is None or (drag.moved and tuple(co) != tuple(drag.original)):
                actions.append(SetGridPoint(drag.grid_index, tuple(co)))
        elif drag.kind == "REFERENCE":
            co = self._dragged_grid(drag)
            if drag.original is None:
                self.place = None
            if drag.original is None or (drag.moved and tuple(co) != tuple(drag.original)):
                actions.append(SetReferencePoint(drag.which, tuple(co)))
        self._hover = hit_test(_apply_for_hover(marks, actions), x, y, pixel_size)
        return actions

    def _key(self, event, marks, pixel_size):
        key = event.key.upper()
        if key in ("ESC", "RIGHTMOUSE"):
            if self._drag is not None:
                if self._drag.kind == "REFERENCE" and self._drag.original is None:
                    self.place = None
                self._drag = None
                return [Cancel()]
            if self.place is not None:
                self.place = None
                return [Cancel()]
            return []
        axis = axis_for_key(key)
        if axis is not None:
            if marks.mode != "LINES":
                return []
            index = set_for_axis([ls.axis for ls in marks.line_sets], axis)
            if self._drag is not None and self._drag.kind == "NEW_LINE":
                self._drag.set_index = index  # the line being drawn goes to that set
            return [ActivateSet(index, axis)]
        if key not in ("X", "DEL", "DELETE"):
            return []
        if self._drag is not None:
            return []
        if self._cursor is not None:
            self._hover = hit_test(marks, *self._cursor, pixel_size)
        hit = self._hover
        if marks.mode == "GRID":
            if hit is not None and hit.kind == "GRID":
                self._hover = None
                return [ClearGridPoint(hit.grid_index)]
            return []
        if hit is not None and hit.kind == "REFERENCE":
            self._hover = None
            return [ClearReferencePoint(hit.which)]
        if hit is not None:
            target = (hit.set_index, hit.line_index)
        elif self._selected is not None:
            target = self._selected
        else:
            return []
        self._forget_line(*target)
        return [RemoveLine(*target)]

    def _forget_line(self, set_index, line_index):
        """Keep the selection pointing at the same line after line ``line_index`` of ``set_index`` goes."""
        self._hover = None
        sel = self._selected
        if sel is None or sel[0] != set_index:
            return
        if sel[1] == line_index:
            self._selected = None
        elif sel[1] > line_index:
            self._selected = (sel[0], sel[1] - 1)

    @staticmethod
    def _target_set(marks):
        if not marks.line_sets:
            return 0  # the wrapper creates the first set
        return min(max(int(marks.active_set), 0), len(marks.line_sets) - 1)

    def _dragged_line(self, drag=None):
        drag = drag or self._drag
        x, y = self._cursor
        if drag.kind == "NEW_LINE":
            return (drag.start[0], drag.start[1], x, y)
        dx, dy = x - drag.start[0], y - drag.start[1]
        x1, y1, x2, y2 = drag.original
        if drag.kind == "ENDPOINT":
            if drag.endpoint == 0:
                return (x1 + dx, y1 + dy, x2, y2)
            return (x1, y1, x2 + dx, y2 + dy)
        return (x1 + dx, y1 + dy, x2 + dx, y2 + dy)

    def _dragged_grid(self, drag=None):
        drag = drag or self._drag
        x, y = self._cursor
        if drag.original is None:  # placing a new point: it sits under the cursor
            return (x, y)
        return (drag.original[0] + x - drag.start[0], drag.original[1] + y - drag.start[1])


def _set_title(marks, set_index):
    """'Name' (axis) of a set for the hint, or "a new set" past the last one."""
    if set_index is None or not 0 <= set_index < len(marks.line_sets):
        return "a new set"
    line_set = marks.line_sets[set_index]
    return f"'{line_set.name or default_set_name(line_set.axis)}' ({line_set.axis})"


_GRID_PLACE = (
    "top-left",
    "top-middle",
    "top-right",
    "middle-right",
    "bottom-right",
    "bottom-middle",
    "bottom-left",
    "middle-left",
    "centre",
)


def apply_actions(marks, actions):
    """The marks after ``actions`` (pure; what the wrapper's operators do to the image, for tests and hover).

    An AddLine to a set index past the end creates X, Y, Z sets in turn until it exists; an ActivateSet
    past the end creates a set of its axis.
    """
    sets = [list(s.lines) for s in marks.line_sets]
    excluded = [[s.is_excluded(j) for j in range(len(s.lines))] for s in marks.line_sets]
    meta = [(s.axis, s.negate, s.name) for s in marks.line_sets]
    grid = list(marks.grid_points[:GRID_POINT_COUNT]) + [None] * (GRID_POINT_COUNT - len(marks.grid_points))
    reference = {"ORIGIN": marks.reference_origin, "POINT": marks.reference_point}
    active = marks.active_set
    for action in actions:
        if isinstance(action, ActivateSet):
            if action.set_index >= len(sets):
                sets.append([])
                excluded.append([])
                meta.append((action.axis, False, default_set_name(action.axis)))
            active = min(action.set_index, len(sets) - 1)
        elif isinstance(action, AddLine):
            while action.set_index >= len(sets):
                axis = next((a for a in AXES if a not in {m[0] for m in meta}), "X")
                sets.append([])
                excluded.append([])
                meta.append((axis, False, axis))
            sets[action.set_index].append((*action.p1, *action.p2))
            excluded[action.set_index].append(False)
        elif isinstance(action, MoveEndpoint):
            x1, y1, x2, y2 = sets[action.set_index][action.line_index]
            if action.endpoint == 0:
                sets[action.set_index][action.line_index] = (*action.co, x2, y2)
            else:
                sets[action.set_index][action.line_index] = (x1, y1, *action.co)
        elif isinstance(action, MoveLine):
            sets[action.set_index][action.line_index] = (*action.p1, *action.p2)
        elif isinstance(action, RemoveLine):
            del sets[action.set_index][action.line_index]
            del excluded[action.set_index][action.line_index]
        elif isinstance(action, SetGridPoint):
            grid[action.index] = tuple(action.co)
        elif isinstance(action, ClearGridPoint):
            grid[action.index] = None
        elif isinstance(action, SetReferencePoint):
            reference[action.which] = tuple(action.co)
        elif isinstance(action, ClearReferencePoint):
            reference[action.which] = None
    line_sets = tuple(
        LineSetMarks(
            axis=a,
            lines=tuple(tuple(v) for v in lines),
            negate=n,
            name=nm,
            excluded=tuple(ex) if any(ex) else (),
        )
        for lines, ex, (a, n, nm) in zip(sets, excluded, meta, strict=True)
    )
    return replace(
        marks,
        line_sets=line_sets,
        active_set=active,
        grid_points=tuple(grid),
        reference_origin=reference["ORIGIN"],
        reference_point=reference["POINT"],
    )


def _apply_for_hover(marks, actions):
    try:
        return apply_actions(marks, actions)
    except (IndexError, TypeError):
        return marks


def snap_targets(actions, marks):
    """The lines a gesture drew or moved, as (set_index, line_index) in the marks after the gesture, each
    once, in order: the line of an :class:`AddLine` (appended to its set), of a :class:`MoveEndpoint` and of a
    :class:`MoveLine`. These are what snap on release snaps.
    """
    targets = []
    current = marks
    for action in actions:
        if isinstance(action, AddLine):
            s = action.set_index
            count = len(current.line_sets[s].lines) if s < len(current.line_sets) else 0
            target = (s, count)
        elif isinstance(action, (MoveEndpoint, MoveLine)):
            target = (action.set_index, action.line_index)
        else:
            target = None
        if isinstance(action, EDIT_ACTIONS):
            current = _apply_for_hover(current, [action])
        if isinstance(action, RemoveLine):  # a later removal in the same gesture drops or shifts targets
            kept = []
            for s, i in targets:
                if s == action.set_index:
                    if i == action.line_index:
                        continue
                    i -= i > action.line_index
                kept.append((s, i))
            targets = kept
        if target is not None and target not in targets:
            targets.append(target)
    return targets


def operator_error_sentence(err):
    """The sentence of an operator's ERROR report (bpy raises it as RuntimeError 'Error: ...')."""
    text = str(err).strip()
    for prefix in ("Error:", "error:"):
        if text.startswith(prefix):
            text = text[len(prefix) :].strip()
    return text.splitlines()[0] if text else "The edit failed."


@dataclass(frozen=True)
class GestureOutcome:
    """What carrying out one gesture did.

    changed: an action changed the marks; error: the sentence of the first refusal ("" when none; the actions
    after it were not applied and nothing was snapped); snapped: ((set_index, line_index, message), ...) for
    each snap asked for, with the snap's sentence ("" when it did nothing).
    """

    changed: bool = False
    error: str = ""
    snapped: tuple = ()


def carry_out(actions, marks, apply, snap=None):
    """Apply a gesture's ``actions`` in order, then snap the lines it drew or moved.

    apply(action) -> bool carries out one action (True when something changed) and raises RuntimeError with
    the refusal's message; snap(set_index, line_index) -> str snaps one line and says what happened, never
    raising (snap_ops.snap_after_edit). snap None: no snapping (snap on release is off). Returns a
    :class:`GestureOutcome`.
    """
    changed, done = False, []
    for action in actions:
        try:
            changed |= bool(apply(action))
        except RuntimeError as err:
            return GestureOutcome(changed, operator_error_sentence(err), ())
        done.append(action)
    snapped = []
    if snap is not None:
        for set_index, line_index in snap_targets(done, marks):
            snapped.append((set_index, line_index, str(snap(set_index, line_index) or "")))
    return GestureOutcome(changed, "", tuple(snapped))


def marks_from_settings(settings, image_size):
    """:class:`Marks` from an ``image.kanatani`` property group (read by attribute; works on any look-alike).

    image_size: (W, H) pixels.
    """
    line_sets = tuple(
        LineSetMarks(
            axis=str(s.axis),
            negate=bool(s.negate),
            name=str(s.name),
            lines=tuple(
                (float(ln.p1[0]), float(ln.p1[1]), float(ln.p2[0]), float(ln.p2[1])) for ln in s.lines
            ),
            excluded=_excluded_flags(s.lines),
        )
        for s in settings.line_sets
    )
    points = list(settings.grid_points)[:GRID_POINT_COUNT]
    grid = tuple((float(p.co[0]), float(p.co[1])) if p.is_set else None for p in points)
    grid = grid + (None,) * (GRID_POINT_COUNT - len(grid))
    origin = point = None
    reference = getattr(settings, "reference", "NONE")
    if reference in ("ORIGIN", "SCALE") and getattr(settings, "reference_origin_is_set", False):
        origin = (float(settings.reference_origin[0]), float(settings.reference_origin[1]))
    if reference == "SCALE" and getattr(settings, "reference_point_is_set", False):
        point = (float(settings.reference_point[0]), float(settings.reference_point[1]))
    return Marks(
        mode=str(settings.mode),
        line_sets=line_sets,
        active_set=int(settings.active_set_index),
        grid_points=grid,
        image_size=(int(image_size[0]), int(image_size[1])),
        square_size=float(getattr(settings, "square_size", 1.0)),
        reference_origin=origin,
        reference_point=point,
    )


def _excluded_flags(lines):
    """Per line True when it is excluded from the solve, or () when none is (the usual case)."""
    flags = tuple(bool(getattr(ln, "exclude", False)) for ln in lines)
    return flags if any(flags) else ()


def region_to_image(view2d, region_x, region_y, image_size):
    """Image pixels (x, y) of a region position (view2d maps the region to image UV from the bottom-left)."""
    u, v = view2d.region_to_view(float(region_x), float(region_y))
    width, height = image_size
    return u * width, (1.0 - v) * height


def screen_pixel_size(view2d, region_x, region_y, image_size):
    """The size of one screen pixel in image pixels at a region position (the zoom's inverse)."""
    x0, y0 = region_to_image(view2d, region_x, region_y, image_size)
    x1, y1 = region_to_image(view2d, region_x + 1.0, region_y, image_size)
    x2, y2 = region_to_image(view2d, region_x, region_y + 1.0, image_size)
    return max(0.5 * (math.hypot(x1 - x0, y1 - y0) + math.hypot(x2 - x0, y2 - y0)), 1e-9)
