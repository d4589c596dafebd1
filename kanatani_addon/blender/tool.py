# SPDX-License-Identifier: GPL-3.0-or-later
"""The marking tool in Blender's Image Editor: the modal wrapper around the state machine of ui/tool.py.

A ``WorkSpaceTool`` for the Image Editor ("Calibration Marks", View mode) whose keymap starts
:class:`KANATANI_OT_mark_tool` (one modal operator per gesture: press, drag, release), a hover operator that
keeps the highlight and the loupe under the cursor, and a delete operator for X / Delete. They convert region
coordinates to image pixels (ui.tool.region_to_image), feed :class:`~..ui.tool.MarkingTool` and apply its
actions through the ``kanatani.*`` operators, so a finished edit is one undo step and re-solves live like any
other.

Snap on release (a preference, preferences.py): after a gesture that drew or moved a line, the wrapper snaps
that line to the image edge (snap_ops.snap_after_edit, with the drawing precision at the editor's zoom)
inside the same gesture, so drawing and snapping are one undo step; the snap's sentence goes to the status bar
and the tool's hint line, and the live solve runs again on the snapped line.
"""

import math

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, StringProperty

from ..ui.sets import AXIS_KEYS
from ..ui.tool import (
    PRECISE_FACTOR,
    ActivateSet,
    AddLine,
    ClearGridPoint,
    ClearReferencePoint,
    Event,
    MarkingTool,
    Marks,
    MoveEndpoint,
    MoveLine,
    RemoveLine,
    Select,
    SetGridPoint,
    SetReferencePoint,
    carry_out,
    marks_from_settings,
    operator_error_sentence,
    region_to_image,
    screen_pixel_size,
)
from .i18n import tip_
from .solving import solve_image

TOOL_ID = "kanatani.marking"
MARK_OPERATOR = "kanatani.mark_tool"
# Events that must reach the Image Editor while a drag runs, so the view can be panned and zoomed.
_VIEW_EVENTS = {
    "MIDDLEMOUSE",
    "WHEELUPMOUSE",
    "WHEELDOWNMOUSE",
    "WHEELINMOUSE",
    "WHEELOUTMOUSE",
    "TRACKPADPAN",
    "TRACKPADZOOM",
    "MOUSEROTATE",
    "NDOF_MOTION",
}
# Keys that pick the set receiving lines (ui.sets.AXIS_KEYS; the numpad keeps zooming the view).
_SET_KEYS = {key for key in AXIS_KEYS if key in ("ONE", "TWO", "THREE")}
# The loupe hides when the last mouse position is this close to the region border (the cursor is leaving).
_EDGE_PX = 6


class _Session:
    """Transient tool state shared by the operators and the overlay; never saved, never undone."""

    def __init__(self):
        self.tool = MarkingTool()
        self.image_name = None
        self.area = 0  # as_pointer() of the Image Editor area of the last event
        self.mouse_region = None  # last mouse position in that area's window region (region pixels)
        self.pixel_size = 1.0

    def bind(self, image, area):
        """Use the session for ``image`` shown in ``area``; a different image starts afresh."""
        if image.name != self.image_name:
            self.tool.reset()
            self.image_name = image.name
        self.area = area.as_pointer() if area is not None else 0
        return self.tool


session = _Session()


def editor_image(context):
    """The image of the Image Editor in ``context`` when it can be marked (has pixels and the properties)."""
    space = getattr(context, "space_data", None)
    if space is None or space.type != "IMAGE_EDITOR":
        return None
    image = space.image
    if image is None or getattr(image, "kanatani", None) is None:
        return None
    if image.size[0] <= 0 or image.size[1] <= 0:
        return None
    return image


def editor_poll(cls, context):
    """poll() of the tool's operators: an image with pixels in the Image Editor (else the tooltip says so)."""
    if editor_image(context) is not None:
        return True
    cls.poll_message_set(tip_("Open the photo in the Image Editor first (Image > Open)."))
    return False


def image_marks(image):
    """:class:`Marks` of a Blender image."""
    return marks_from_settings(image.kanatani, (int(image.size[0]), int(image.size[1])))


def active_tool(context):
    """The workspace's active tool of the Image Editor's View mode, or None."""
    workspace = getattr(context, "workspace", None)
    if workspace is None:
        return None
    return workspace.tools.from_space_image_mode("VIEW", create=False)


def tool_is_active(context):
    """True when the marking tool is the active Image Editor tool in this workspace."""
    tool = active_tool(context)
    return tool is not None and tool.idname == TOOL_ID


def tool_options(context):
    """The tool's settings (the mark operator's properties as stored with the tool), or None."""
    tool = active_tool(context)
    if tool is None or tool.idname != TOOL_ID:
        return None
    return tool.operator_properties(MARK_OPERATOR)


def _event(kind, context, event, key=""):
    """(:class:`Event`, pixel size) of a Blender event in the Image Editor's window region."""
    region = context.region
    size = (int(context.space_data.image.size[0]), int(context.space_data.image.size[1]))
    # mouse_x/y are window coordinates; relative to the region they are right in modal handlers too
    mx, my = event.mouse_x - region.x, event.mouse_y - region.y
    x, y = region_to_image(region.view2d, mx, my, size)
    pixel = screen_pixel_size(region.view2d, mx, my, size)
    session.mouse_region = (mx, my)
    session.pixel_size = pixel
    return Event(kind, x, y, bool(event.shift), bool(event.ctrl), bool(event.alt), key), pixel


def apply_action(image, action):
    """Carry out one action on a Blender image through the ``kanatani.*`` operators.

    Returns True when something changed. Raises RuntimeError with the operator's message when it refuses.
    """
    ops = bpy.ops.kanatani
    name = image.name
    settings = image.kanatani
    if isinstance(action, AddLine):
        # with no set yet, set_index -1 makes add_line create the X set
        index = action.set_index if action.set_index < len(settings.line_sets) else -1
        ops.add_line(image_name=name, set_index=index, p1=action.p1, p2=action.p2)
    elif isinstance(action, MoveEndpoint):
        ops.move_endpoint(
            image_name=name,
            set_index=action.set_index,
            line_index=action.line_index,
            endpoint=action.endpoint,
            co=action.co,
        )
    elif isinstance(action, MoveLine):
        old = settings.line_sets[action.set_index].lines[action.line_index]
        order = (0, 1)
        # move p2 first when the new p1 would land on the old p2 (a line needs two distinct endpoints)
        if math.hypot(action.p1[0] - old.p2[0], action.p1[1] - old.p2[1]) < 1e-2:
            order = (1, 0)
        for endpoint in order:
            ops.move_endpoint(
                image_name=name,
                set_index=action.set_index,
                line_index=action.line_index,
                endpoint=endpoint,
                co=action.p1 if endpoint == 0 else action.p2,
            )
    elif isinstance(action, RemoveLine):
        ops.remove_line(image_name=name, set_index=action.set_index, line_index=action.line_index)
    elif isinstance(action, SetGridPoint):
        ops.set_grid_point(image_name=name, index=action.index, co=action.co)
    elif isinstance(action, ClearGridPoint):
        ops.set_grid_point(image_name=name, index=action.index, clear=True)
    elif isinstance(action, SetReferencePoint):
        ops.set_reference_point(image_name=name, which=action.which, co=action.co)
    elif isinstance(action, ClearReferencePoint):
        ops.set_reference_point(image_name=name, which=action.which, clear=True)
    elif isinstance(action, Select):
        # the line becomes its set's active line; the set receiving new lines does not change (issue 11: a
        # click on another set's line must not send the next lines there)
        if action.set_index is None or action.set_index >= len(settings.line_sets):
            return False
        line_set = settings.line_sets[action.set_index]
        if action.line_index < len(line_set.lines):
            line_set.active_line_index = action.line_index
        return True
    elif isinstance(action, ActivateSet):
        if action.set_index >= len(settings.line_sets):
            ops.add_line_set(image_name=name, axis=action.axis)
        settings.active_set_index = min(action.set_index, len(settings.line_sets) - 1)
    else:
        return False
    return True


def _apply_all(operator, image, actions):
    """Apply actions in order; report the first refusal (the marks stay as the operators left them)."""
    changed = False
    for action in actions:
        try:
            changed |= apply_action(image, action)
        except RuntimeError as err:
            operator.report({"ERROR"}, operator_error_sentence(err))
            break
    return changed


def line_snapper(image, precision_px=None):
    """The snap for :func:`carry_out` on a Blender image: snap_ops.snap_after_edit(image, set_index,
    line_index, precision_px), which never raises and returns its sentence. The caller asks for it only when
    the preference is on. precision_px: the drawing precision at the editor's zoom when the line was
    released (snap_ops.editor_precision_px; None: the image's band setting)."""
    from . import snap_ops

    def snap(set_index, line_index):
        return snap_ops.snap_after_edit(image, set_index, line_index, precision_px)

    return snap


def _line_is_snapped(image, set_index, line_index):
    from . import snap_ops

    sets = image.kanatani.line_sets
    if not (0 <= set_index < len(sets) and 0 <= line_index < len(sets[set_index].lines)):
        return False
    return snap_ops.line_snap(sets[set_index].lines[line_index]) is not None


def finish_gesture(operator, image, actions, marks, snap=None):
    """Carry out a finished gesture on a Blender image (:func:`carry_out` with :func:`apply_action`), snap
    what it drew or moved when ``snap`` is given, report, and re-solve (live solve on) after a snap.

    The edit operators have re-solved already; the snap writes the line without solving, so a snapped line is
    solved once more. Reports the first refusal as an ERROR, a snap as INFO and a failed snap (the line
    unchanged) as a WARNING. Returns (changed, the snap's sentences joined, "" for none).
    """
    outcome = carry_out(actions, marks, lambda action: apply_action(image, action), snap)
    if outcome.error:
        operator.report({"ERROR"}, outcome.error)
    messages, snapped = [], False
    for set_index, line_index, message in outcome.snapped:
        if not message:
            continue
        ok = _line_is_snapped(image, set_index, line_index)
        snapped |= ok
        operator.report({"INFO"} if ok else {"WARNING"}, message)
        messages.append(message)
    if snapped and image.kanatani.live_solve:
        solve_image(image)
    return outcome.changed or snapped, " ".join(messages)


def _redraw(context):
    area = getattr(context, "area", None)
    if area is not None:
        area.tag_redraw()


def _set_status(context, text):
    workspace = getattr(context, "workspace", None)
    if workspace is not None:
        workspace.status_text_set(text)


class KANATANI_OT_mark_tool(bpy.types.Operator):
    """Mark calibration lines or grid points: drag to add a line, drag a handle to move it, Ctrl-click to
    delete, Shift for precision"""

    bl_idname = MARK_OPERATOR
    bl_label = "Edit Calibration Marks"
    bl_options = {"UNDO"}

    precise_factor: FloatProperty(
        name="Precision",
        default=PRECISE_FACTOR,
        min=0.01,
        max=1.0,
        description="Cursor speed while Shift is held, as a fraction of the mouse speed",
    )
    show_loupe: BoolProperty(
        name="Loupe", default=True, description="Show a magnified view of the image around the cursor"
    )
    loupe_zoom: FloatProperty(
        name="Loupe Zoom",
        default=4.0,
        min=1.5,
        max=16.0,
        description="Magnification of the loupe relative to the view",
    )

    @classmethod
    def poll(cls, context):
        return editor_poll(cls, context)

    def invoke(self, context, event):
        image = editor_image(context)
        tool = session.bind(image, context.area)
        # the tool's settings, as shown in its header (an INVOKE from a script uses the arguments)
        options = tool_options(context)
        tool.precise_factor = options.precise_factor if options is not None else self.precise_factor
        ev, pixel = _event("PRESS", context, event)
        actions = tool.handle(ev, image_marks(image), pixel)
        changed = _apply_all(self, image, actions)
        _redraw(context)
        if tool.dragging:
            self._image_name = image.name
            context.window_manager.modal_handler_add(self)
            _set_status(context, tool.hint(image_marks(image)))
            return {"RUNNING_MODAL"}
        return {"FINISHED"} if changed else {"CANCELLED"}

    def modal(self, context, event):
        image = bpy.data.images.get(self._image_name)
        tool = session.tool
        if image is None or editor_image(context) != image:
            tool.handle(Event("KEY", key="ESC"), Marks())
            return self._finish(context, {"CANCELLED"})
        if event.type in _VIEW_EVENTS:
            return {"PASS_THROUGH"}
        marks = image_marks(image)
        if event.type in {"ESC", "RIGHTMOUSE"} and event.value == "PRESS":
            tool.handle(Event("KEY", key=event.type), marks)
            return self._finish(context, {"CANCELLED"})
        if event.type in _SET_KEYS and event.value == "PRESS":
            # 1 / 2 / 3 while drawing: the line goes to the X / Y / Z set
            _apply_all(self, image, tool.handle(Event("KEY", key=event.type), marks))
            _set_status(context, tool.hint(image_marks(image)))
            _redraw(context)
            return {"RUNNING_MODAL"}
        if event.type == "LEFTMOUSE" and event.value == "RELEASE":
            from . import preferences

            ev, pixel = _event("RELEASE", context, event)
            actions = tool.handle(ev, marks, pixel)
            # snapping inside the gesture keeps drawing and snapping one undo step
            snap = None
            if preferences.snap_on_release(context):
                from .snap_ops import editor_precision_px

                # the band follows the zoom the line was drawn at
                snap = line_snapper(image, editor_precision_px(context, image))
            changed, tool.message = finish_gesture(self, image, actions, marks, snap)
            return self._finish(context, {"FINISHED"} if changed else {"CANCELLED"})
        if event.type in {"MOUSEMOVE", "INBETWEEN_MOUSEMOVE", "LEFT_SHIFT", "RIGHT_SHIFT"}:
            ev, pixel = _event("MOVE", context, event)
            tool.handle(ev, marks, pixel)
            _set_status(context, tool.hint(marks))
            _redraw(context)
        return {"RUNNING_MODAL"}

    def _finish(self, context, result):
        _set_status(context, None)
        _redraw(context)
        return result


class KANATANI_OT_mark_hover(bpy.types.Operator):
    """Track the cursor for the marking tool's highlight and loupe (passes the event on)"""

    bl_idname = "kanatani.mark_hover"
    bl_label = "Calibration Marks Hover"
    bl_options = {"INTERNAL"}

    @classmethod
    def poll(cls, context):
        return editor_poll(cls, context)

    def invoke(self, context, event):
        image = editor_image(context)
        tool = session.bind(image, context.area)
        before = tool.preview(image_marks(image))
        ev, pixel = _event("MOVE", context, event)
        marks = image_marks(image)
        tool.handle(ev, marks, pixel)
        options = tool_options(context)
        if tool.preview(marks) != before or (options is not None and options.show_loupe):
            _redraw(context)
        return {"PASS_THROUGH"}


class KANATANI_OT_mark_delete(bpy.types.Operator):
    """Delete the line (or unset the grid point) under the cursor, else the selected line"""

    bl_idname = "kanatani.mark_delete"
    bl_label = "Delete Calibration Mark"
    bl_options = {"UNDO", "INTERNAL"}

    @classmethod
    def poll(cls, context):
        return editor_poll(cls, context)

    def invoke(self, context, event):
        image = editor_image(context)
        tool = session.bind(image, context.area)
        ev, pixel = _event("MOVE", context, event)
        marks = image_marks(image)
        tool.handle(ev, marks, pixel)
        actions = tool.handle(Event("KEY", ev.x, ev.y, key="X"), marks, pixel)
        if not actions:
            return {"PASS_THROUGH"}
        changed = _apply_all(self, image, actions)
        _redraw(context)
        return {"FINISHED"} if changed else {"CANCELLED"}


class KANATANI_OT_mark_set_key(bpy.types.Operator):
    """Make the X, Y or Z line set (1, 2, 3) the one that receives new lines (made when missing)"""

    bl_idname = "kanatani.mark_set_key"
    bl_label = "Pick Line Set"
    bl_options = {"UNDO", "INTERNAL"}

    key: StringProperty(name="Key", default="ONE", options={"SKIP_SAVE"})

    @classmethod
    def poll(cls, context):
        # (in grid mode the tool ignores the keys: the event passes through)
        return editor_poll(cls, context)

    def invoke(self, context, event):
        return self.execute(context)

    def execute(self, context):
        image = editor_image(context)
        tool = session.bind(image, context.area)
        actions = tool.handle(Event("KEY", key=self.key), image_marks(image))
        if not actions:
            return {"PASS_THROUGH"}
        changed = _apply_all(self, image, actions)
        self.report({"INFO"}, tool.hint(image_marks(image)))
        _redraw(context)
        return {"FINISHED"} if changed else {"CANCELLED"}


class KANATANI_OT_mark_place_reference(bpy.types.Operator):
    """Place the scale reference origin or point with the next click of the marking tool"""

    bl_idname = "kanatani.mark_place_reference"
    bl_label = "Place Reference Point"
    bl_options = {"INTERNAL"}

    which: EnumProperty(
        name="Which",
        default="ORIGIN",
        description="Which reference point the next click places",
        items=(
            ("ORIGIN", "Origin", "The image of the scene origin (on the X-Y plane)"),
            (
                "POINT",
                "Point",
                "A second point on the X-Y plane at the reference distance from the origin",
            ),
        ),
    )

    @classmethod
    def poll(cls, context):
        if not editor_poll(cls, context):
            return False
        if editor_image(context).kanatani.mode != "LINES":
            cls.poll_message_set(tip_("Reference points belong to Line Sets mode; switch the mode first."))
            return False
        return True

    def execute(self, context):
        image = editor_image(context)
        if image is None:
            self.report({"ERROR"}, "Open the reference image in the Image Editor first.")
            return {"CANCELLED"}
        if image.kanatani.mode != "LINES":
            self.report({"ERROR"}, "Reference points belong to Line Sets mode; switch the mode first.")
            return {"CANCELLED"}
        tool = session.bind(image, context.area)
        tool.place = self.which
        if not tool_is_active(context):
            bpy.ops.wm.tool_set_by_id(name=TOOL_ID, space_type="IMAGE_EDITOR")
        self.report({"INFO"}, tool.hint(image_marks(image)))
        _redraw(context)
        return {"FINISHED"}


class KANATANI_TOOL_marks(bpy.types.WorkSpaceTool):
    bl_space_type = "IMAGE_EDITOR"
    bl_context_mode = "VIEW"
    bl_idname = TOOL_ID
    bl_label = "Calibration Marks"
    bl_description = (
        "Mark lines along parallel scene edges, or the nine board points, for camera "
        "calibration.\nDrag: add a line. 1 / 2 / 3: the X / Y / Z set. Drag a handle: move it. "
        "Ctrl+Shift-drag: new line. Alt-drag: move a line. Ctrl-click or X: delete. Shift: precise"
    )
    bl_icon = "ops.gpencil.draw.line"
    bl_cursor = "CROSSHAIR"
    bl_widget = None
    bl_keymap = (
        (MARK_OPERATOR, {"type": "LEFTMOUSE", "value": "PRESS", "any": True}, None),
        ("kanatani.mark_hover", {"type": "MOUSEMOVE", "value": "ANY", "any": True}, None),
        ("kanatani.mark_delete", {"type": "X", "value": "PRESS"}, None),
        ("kanatani.mark_delete", {"type": "DEL", "value": "PRESS"}, None),
        *(
            ("kanatani.mark_set_key", {"type": key, "value": "PRESS"}, {"properties": [("key", key)]})
            for key in ("ONE", "TWO", "THREE")
        ),
    )

    @staticmethod
    def draw_settings(context, layout, tool):
        props = tool.operator_properties(MARK_OPERATOR)
        image = editor_image(context)
        if image is not None:
            layout.prop(image.kanatani, "mode", text="")
        layout.prop(props, "precise_factor")
        layout.prop(props, "show_loupe")
        if props.show_loupe:
            layout.prop(props, "loupe_zoom", text="Zoom")


classes = (
    KANATANI_OT_mark_tool,
    KANATANI_OT_mark_hover,
    KANATANI_OT_mark_delete,
    KANATANI_OT_mark_set_key,
    KANATANI_OT_mark_place_reference,
)


def _show_on_hint(image, message):
    """snap_ops.hint_sink: a Snap Line / Snap All sentence on the hint line of the tool on ``image``."""
    if session.image_name == image.name:
        session.tool.message = message


def register():
    from . import snap_ops

    for cls in classes:
        bpy.utils.register_class(cls)
    bpy.utils.register_tool(KANATANI_TOOL_marks, separator=True)
    snap_ops.hint_sink = _show_on_hint


def unregister():
    from . import snap_ops

    snap_ops.hint_sink = None
    bpy.utils.unregister_tool(KANATANI_TOOL_marks)
    session.tool.reset()
    session.image_name = None
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
