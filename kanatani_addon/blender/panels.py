# SPDX-License-Identifier: GPL-3.0-or-later
"""Sidebar panels: the "Calibrate" tab of the Image Editor, and a "Calibrate" tab in the 3D View.

The Image Editor tab follows the workflow from top to bottom: the image and its mode, the line sets or the
grid points, snapping them to the image edges and finding the board, the reference and the settings, the
result in plain words, applying it to a camera, import/export, and the list of every calibrated image with
focal-length fusion and relative motion.
The 3D View tab has the parts that concern the scene: applying a result, fusion and motion.

draw() only reads: it never writes ID data (Blender forbids that in draw). The advice sentences come from
:func:`result_advice`, a pure function of the result numbers.
"""

import json
import math

import bpy
from bpy.props import EnumProperty, IntVectorProperty, PointerProperty
from bpy.types import Menu, Panel, PropertyGroup, UIList
from mathutils import Matrix

from ..nvector import line_test
from ..nvector.problem import Z95
from ..ui.tool import GRID_POINT_COUNT
from . import camera as camera_apply
from . import preferences, snap_ops
from .edge_marks import edge_point_residuals, line_edge_points
from .i18n import iface_
from .problem import result_from_image, shown_result_is_current
from .properties import next_grid_point
from .text_rows import text_rows

CATEGORY = "Calibrate"
GRID_DIAGRAM = ("P1  P2  P3", "P8  P9  P4", "P7  P6  P5")
AXIS_ICONS = {"X": "EVENT_X", "Y": "EVENT_Y", "Z": "EVENT_Z"}


# --- pure helpers (tested without a UI) ---------------------------------------------------------------------


def result_advice(result):
    """Plain-language advice from a result dict: a list of sentences (may be empty).

    These complement the core's own "warnings": they turn the numbers into what to do.
    """
    advice = []
    f = float(result.get("focal_px", 0.0))
    std = float(result.get("focal_std_px") or 0.0)
    if result.get("focal_source", "estimated") == "estimated" and f > 0.0 and std > 0.0:
        rel = std / f
        if rel > 0.05:
            vps = result.get("vanishing_points") or {}
            width, height = result.get("image_size", (0, 0))
            cx, cy = result.get("principal_point") or (width / 2.0, height / 2.0)
            far = False
            for vp in vps.values():
                px = vp.get("image_px") if isinstance(vp, dict) else None
                if px is None or math.hypot(px[0] - cx, px[1] - cy) > 3.0 * max(width, height, 1):
                    far = True
            reason = (
                "the vanishing points are far outside the image; tilt the board more or mark longer lines"
                if far
                else "mark more lines, as long as possible and spread over the whole image"
            )
            advice.append(
                f"The focal length is poorly determined (\u00b1{100.0 * 1.96 * rel:.0f}%): {reason}."
            )
    z = result.get("orthogonality_z")
    if z is not None and float(z) > 3.0 and orthogonality_is_checked(result):
        advice.append(
            f"The line sets are not perpendicular in the scene within the marking accuracy "
            f"({float(result.get('orthogonality_deg', 90.0)):.1f}\u00b0, {float(z):.1f} standard deviations "
            "from 90\u00b0): check that each line is in the right set and that the sets are perpendicular."
        )
    noise = result.get("noise_px")
    if noise is not None and float(noise) > 2.0:
        advice.append(
            f"The lines of a set do not meet well (noise {float(noise):.1f} px): zoom in to mark the edges "
            "precisely, and check the photo for lens distortion (straight lines that look bent)."
        )
    # the core says it once already ("No scale is given, ..."); a second wording would only repeat it
    said = any("scale" in str(w).lower() for w in result.get("warnings") or [])
    if result.get("camera_position") is None and not said:
        advice.append(
            "The distance to the scene is unknown, so the camera is placed 10 units from the "
            "origin; "
            "set a reference distance to place it to scale."
        )
    return advice


def orthogonality_is_checked(result):
    """True when the result's angle between the X and Y directions is a check of the marks: in grid mode,
    with three sets, or with a given focal length. Two sets with an estimated focal length are
    perpendicular by construction (Eq. 17 chooses f so that they are): their 90 degrees prove nothing."""
    if result.get("mode", "lines") == "grid":
        return True  # the board's vanishing points are checked against each other (Appendix D)
    sets = len(result.get("vanishing_points") or {})
    return sets >= 3 or result.get("focal_source") == "given"


def marks_incomplete(settings):
    """True while the user is still marking (too few grid points or lines), as opposed to bad marks."""
    if settings.mode == "GRID":
        return next_grid_point(settings) is not None
    ready = [s for s in settings.line_sets if len(s.lines) >= 2]
    return len(ready) < 2 or any(len(s.lines) == 1 for s in settings.line_sets)


def rotation_euler_deg(result):
    """Euler XYZ angles (degrees) of the camera object, as Blender's transform panel shows them."""
    matrix = Matrix(result["camera_matrix_world"])
    return tuple(math.degrees(a) for a in matrix.to_euler("XYZ"))


def display_sensor(scene, image):
    """(sensor_width, sensor_height, sensor_fit, camera name or None) used to show millimetres."""
    settings = image.kanatani
    obj = camera_apply.find_target_camera(scene, image, settings.camera_target) if scene is not None else None
    if obj is not None and obj.type == "CAMERA":
        cam = obj.data
        width = settings.sensor_width if settings.use_sensor_width else cam.sensor_width
        return width, cam.sensor_height, cam.sensor_fit, obj.name
    width = settings.sensor_width if settings.use_sensor_width else 36.0
    return width, 24.0, "AUTO", None


def _image(context):
    space = getattr(context, "space_data", None)
    return getattr(space, "image", None)


def _label(layout, template, *args, icon="NONE"):
    """A label composed at draw time: the template is translated (i18n.iface_), then the values go in;
    ``translate=False`` stops Blender from looking the finished text up again."""
    layout.label(text=iface_(template).format(*args), icon=icon, translate=False)


def _fmt(v, digits=3):
    return f"{v:.{digits}f}"


# --- lists and menus ----------------------------------------------------------------------------------------


class KANATANI_UL_line_sets(UIList):
    bl_idname = "KANATANI_UL_line_sets"

    def draw_item(self, context, layout, data, item, icon, active_data, active_property, index=0, flt_flag=0):
        row = layout.row(align=True)
        row.label(text="", icon=AXIS_ICONS.get(item.axis, "DOT"))
        row.prop(item, "name", text="", emboss=False)
        _label(row, "{} lines", len(item.lines))
        row.prop(item, "axis", text="")
        row.prop(item, "negate", text="", icon="ARROW_LEFTRIGHT")


class KANATANI_UL_lines(UIList):
    bl_idname = "KANATANI_UL_lines"

    def draw_item(self, context, layout, data, item, icon, active_data, active_property, index=0, flt_flag=0):
        row = layout.row(align=True)
        test = line_test_row(data, index)
        row.label(text=f"{index + 1}", icon="ERROR" if test and test.get("flagged") else "NONE")
        # the length: the endpoints are below the list, and a row has room for little (issue 11)
        row.label(text=f"{math.hypot(item.p2[0] - item.p1[0], item.p2[1] - item.p1[1]):.0f} px")
        if test and test.get("sigma") is not None:
            row.label(text=f"{float(test['sigma']):.1f}\u03c3")
        if len(item.edge_points):
            _label(row, "{} pts", len(item.edge_points), icon="PARTICLE_POINT")
        # one click leaves the line out of the solve (undoable: a property of the image)
        row.prop(item, "exclude", text="", icon="HIDE_ON" if item.exclude else "HIDE_OFF", emboss=False)


_line_tests_cache = {"text": None, "tests": {}}


def current_line_tests(image):
    """The line tests of the image's result ({set key: entry}, nvector.line_test) when the result belongs to
    the current marks, else {} (its line numbers may be old). Parsed once per result."""
    settings = image.kanatani
    text = settings.result_json
    if not text or not shown_result_is_current(image):
        return {}
    if _line_tests_cache["text"] != text:
        result = result_from_image(image) or {}
        tests = result.get("line_tests")
        _line_tests_cache.update(text=text, tests=tests if isinstance(tests, dict) else {})
    return _line_tests_cache["tests"]


def line_test_row(line_set, index):
    """The line test of line ``index`` of ``line_set`` (a KANATANI_PG_line_set) in the current result:
    {"flagged", "sigma", "message", "excluded", ...} (nvector.line_test.line_row) or None."""
    image = line_set.id_data
    if not isinstance(image, bpy.types.Image):
        return None
    entry = current_line_tests(image).get(str(line_set.axis).lower())
    if line_test.line_count(entry) != len(line_set.lines):
        return None
    return line_test.line_row(entry, index)


def edge_line_summary(line):
    """One sentence about the edge points of a line mark, or "" for a two-point mark."""
    points = line_edge_points(line)
    if points is None:
        return ""
    rms = math.sqrt(float((edge_point_residuals(points) ** 2).mean()))
    kind = {"step": "a step edge", "valley": "a dark line", "ridge": "a bright line"}.get(line.edge_kind)
    where = f" on {kind}" if kind else ""
    return (
        f"Fitted to {len(points)} edge points{where} ({rms:.2f} px RMS); moving an endpoint makes it a "
        "two-point line."
    )


def snap_lines(line, line_index, set_name):
    """What the Snap panel says about the active line: (text, icon) pairs.

    A current snap gives its edge kind, how far it moved and turned the drawn line, the residual RMS,
    Appendix A's epsilon and the number of edge points
    (``line.edge_snap``, snap_ops.py); a snap whose endpoints were moved since, or no snap, says so. The
    first line names the line; the rest fit the sidebar's default width.
    """
    head = f"Line {line_index + 1} of '{set_name}'"
    snap = getattr(line, "edge_snap", None)
    if snap_ops.line_snap(line) is not None:
        kind = {"step": "a step edge", "valley": "a dark line", "ridge": "a bright line"}.get(
            snap.kind, "an edge"
        )
        return [
            (head, "SNAP_ON"),
            (f"   Snapped to {kind}", "NONE"),
            (f"   Moved {snap.move_max_px:.1f} px, turned {snap.turn_deg:.1f}\u00b0", "NONE"),
            (f"   Residual RMS  {snap.rms_px:.3f} px", "NONE"),
            (f"   Edge noise \u03b5  {snap.eps_px:.3f} px", "NONE"),
            (f"   Edge points  {snap.point_count}", "NONE"),
        ]
    if snap is not None and snap.is_snapped:
        return [(head, "INFO"), ("   Moved since it was snapped:", "NONE"), ("   snap it again", "NONE")]
    points = line_edge_points(line)
    if points is not None:  # imported with its edge points (a marks file), not measured here
        return [
            (head, "PARTICLE_POINT"),
            (f"   {len(points)} edge points from its marks,", "NONE"),
            ("   not snapped here", "NONE"),
        ]
    return [(head, "SNAP_OFF"), ("   Not snapped", "NONE")]


class KANATANI_PG_detect_settings(PropertyGroup):
    """What the Snap panel's Detect Board button looks for (the session's choice, not saved with a file)."""

    pattern: EnumProperty(
        name="Pattern",
        items=snap_ops.PATTERN_ITEMS,
        default="AUTO",
        description="Which calibration board to look for",
    )
    pattern_size: IntVectorProperty(
        name="Inner Corners",
        size=2,
        default=(0, 0),
        min=0,
        max=100,
        description="Chessboard inner corners per row and number of rows, e.g. 9 x 6 (0 x 0: any size)",
    )
    target: EnumProperty(
        name="Fill",
        items=snap_ops.TARGET_ITEMS,
        default="AUTO",
        description="Which marks the found board fills",
    )


class KANATANI_MT_samples(Menu):
    bl_idname = "KANATANI_MT_samples"
    bl_label = "Load Sample"

    def draw(self, context):
        from .operators import list_samples

        layout = self.layout
        samples = list_samples()
        if not samples:
            layout.label(text="No samples are installed", icon="INFO")
        for sample_id, _problem, _image_path in samples:
            layout.operator("kanatani.load_sample", text=sample_id).sample = sample_id


# --- Image Editor panels ------------------------------------------------------------------------------------


class _ImagePanel:
    bl_space_type = "IMAGE_EDITOR"
    bl_region_type = "UI"
    bl_category = CATEGORY

    @classmethod
    def poll(cls, context):
        return _image(context) is not None


class KANATANI_PT_image(Panel):
    bl_idname = "KANATANI_PT_image"
    bl_label = "Camera Calibration"
    bl_space_type = "IMAGE_EDITOR"
    bl_region_type = "UI"
    bl_category = CATEGORY

    def draw(self, context):
        layout = self.layout
        image = _image(context)
        layout.menu("KANATANI_MT_samples", text="Load Sample", icon="IMAGE_DATA")
        if image is None:
            layout.label(text="Open a photo (Image > Open) to calibrate it", icon="INFO")
            return
        settings = image.kanatani
        if image.size[0] == 0 or image.size[1] == 0:
            box = layout.box()
            box.alert = True
            _label(box, "'{}' has no pixels: check its file path", image.name, icon="ERROR")
            return
        _label(layout, "{}  ({} \u00d7 {} px)", image.name, image.size[0], image.size[1], icon="IMAGE_DATA")
        layout.prop(settings, "mode", expand=True)
        tool = _tool_id()
        if tool is not None:
            layout.operator("wm.tool_set_by_id", text="Marking Tool", icon="GREASEPENCIL").name = tool
        if hasattr(image, "kanatani_detection"):
            from .detect_ops import draw_detect

            draw_detect(layout, image)
        row = layout.row(align=True)
        row.prop(settings, "live_solve", toggle=True, icon="FILE_REFRESH")
        row.operator("kanatani.solve", text="Solve", icon="PLAY").image_name = image.name
        if settings.error:
            # Incomplete marks are the normal state while marking: say what is missing without alarm.
            box = layout.box()
            incomplete = marks_incomplete(settings)
            box.alert = not incomplete
            for i, line in enumerate(_wrap(settings.error)):
                box.label(text=line, icon=("INFO" if incomplete else "ERROR") if i == 0 else "BLANK1")


def _tool_id():
    """The marking tool's id when tool.py registered one (it exposes TOOL_ID), else None."""
    from . import tool

    tool_id = getattr(tool, "TOOL_ID", None)
    return tool_id if isinstance(tool_id, str) and tool_id else None


def _wrap(text, context=None):
    """``text`` as label rows (each with an icon or a blank one) that fit the sidebar's width as it is
    drawn, measured with the UI font (text_rows.py; ui/text.py), with room for a box's padding (most of
    these rows are in one)."""
    return text_rows(text, context or bpy.context, icon=True, indent_px=BOX_PADDING_PX)


# A box's padding on both sides, pixels at a UI scale of 1 (measured on the real sidebar, Blender 4.3).
BOX_PADDING_PX = 18.0


class KANATANI_PT_line_sets(_ImagePanel, Panel):
    bl_idname = "KANATANI_PT_line_sets"
    bl_label = "Line Sets"
    bl_parent_id = "KANATANI_PT_image"

    @classmethod
    def poll(cls, context):
        image = _image(context)
        return image is not None and image.kanatani.mode == "LINES"

    def draw(self, context):
        layout = self.layout
        image = _image(context)
        settings = image.kanatani
        row = layout.row()
        row.template_list(
            "KANATANI_UL_line_sets", "", settings, "line_sets", settings, "active_set_index", rows=3
        )
        col = row.column(align=True)
        col.operator("kanatani.add_line_set", text="", icon="ADD").image_name = image.name
        col.operator("kanatani.remove_line_set", text="", icon="REMOVE").image_name = image.name
        if not settings.line_sets:
            layout.label(text="Add a set for each scene direction (X, Y, Z)", icon="INFO")
            return
        if settings.active_set_index >= len(settings.line_sets):
            return
        line_set = settings.line_sets[settings.active_set_index]
        _label(layout, "Lines in '{}':", line_set.name)
        row = layout.row()
        row.template_list("KANATANI_UL_lines", "", line_set, "lines", line_set, "active_line_index", rows=3)
        col = row.column(align=True)
        op = col.operator("kanatani.remove_line", text="", icon="X")
        op.image_name = image.name
        op.set_index = settings.active_set_index
        op = col.operator("kanatani.clear_marks", text="", icon="TRASH")
        op.image_name = image.name
        op.what = "SET"
        if 0 <= line_set.active_line_index < len(line_set.lines):
            line = line_set.lines[line_set.active_line_index]
            col = layout.column(align=True)
            col.prop(line, "p1")
            col.prop(line, "p2")
            col.prop(line, "exclude")
            test = line_test_row(line_set, line_set.active_line_index)
            if test and test.get("message"):
                box = layout.box()
                box.alert = not line.exclude
                for i, text in enumerate(_wrap(test["message"])):
                    box.label(text=text, icon="ERROR" if i == 0 else "BLANK1")
            entry = current_line_tests(image).get(str(line_set.axis).lower())
            note = entry.get("note") if isinstance(entry, dict) else None
            if note:
                for i, text in enumerate(_wrap(note)):
                    col.label(text=text, icon="INFO" if i == 0 else "BLANK1")
            summary = edge_line_summary(line)
            for i, text in enumerate(_wrap(summary)):
                col.label(text=text, icon="PARTICLE_POINT" if i == 0 else "BLANK1")


class KANATANI_PT_grid(_ImagePanel, Panel):
    bl_idname = "KANATANI_PT_grid"
    bl_label = "Grid Points"
    bl_parent_id = "KANATANI_PT_image"

    @classmethod
    def poll(cls, context):
        image = _image(context)
        return image is not None and image.kanatani.mode == "GRID"

    def draw(self, context):
        layout = self.layout
        image = _image(context)
        settings = image.kanatani
        box = layout.box()
        col = box.column(align=True)
        for row_text in GRID_DIAGRAM:
            col.label(text=row_text)
        col.label(text="P9 = origin, P9\u2192P4 = X, P9\u2192P2 = Y")
        nxt = next_grid_point(settings)
        if nxt is None:
            layout.label(text="All nine points are marked", icon="CHECKMARK")
        else:
            _label(layout, "Next: click P{}", nxt + 1, icon="RESTRICT_SELECT_OFF")
        col = layout.column(align=True)
        for index in range(GRID_POINT_COUNT):
            row = col.row(align=True)
            if index < len(settings.grid_points) and settings.grid_points[index].is_set:
                point = settings.grid_points[index]
                row.label(text=f"P{index + 1}", icon="CHECKMARK")
                row.prop(point, "co", text="")
                op = row.operator("kanatani.set_grid_point", text="", icon="X")
                op.image_name = image.name
                op.index = index
                op.clear = True
            else:
                _label(row, "P{}  not marked", index + 1, icon="RADIOBUT_OFF")
        layout.prop(settings, "square_size")


class KANATANI_PT_snap(_ImagePanel, Panel):
    """Snap the marks to the image edges (snap_ops.py) and find the board; the settings of both."""

    bl_idname = "KANATANI_PT_snap"
    bl_label = "Snap to Edges"
    bl_parent_id = "KANATANI_PT_image"

    @classmethod
    def poll(cls, context):
        image = _image(context)
        return (
            image is not None
            and image.size[0] > 0
            and image.size[1] > 0
            and getattr(image, "kanatani_snap", None) is not None
        )

    def draw(self, context):
        layout = self.layout
        image = _image(context)
        settings = image.kanatani
        snap = image.kanatani_snap
        col = layout.column(align=True)
        if settings.mode == "LINES":
            row = col.row(align=True)
            line_set, line_index = _active_line(settings)
            sub = row.row(align=True)
            sub.enabled = line_set is not None and line_index is not None
            op = sub.operator("kanatani.snap_line", text="Snap Line", icon="SNAP_ON")
            op.image_name = image.name
            op.set_index = -1
            op.line_index = -1
            sub = row.row(align=True)
            sub.enabled = any(len(s.lines) for s in settings.line_sets)
            sub.operator("kanatani.snap_all", text="Snap All", icon="SNAP_ON").image_name = image.name
        else:
            sub = col.row(align=True)
            sub.enabled = next_grid_point(settings) is None
            sub.operator(
                "kanatani.snap_all", text="Refine the Nine Points", icon="SNAP_ON"
            ).image_name = image.name
        prefs = preferences.addon_preferences(context)
        if prefs is not None:
            col.prop(prefs, "snap_on_release")
        col = layout.column(align=True)
        col.prop(snap, "band_px")
        col.prop(snap, "angle_tolerance")
        col.prop(snap, "kind", text="Edge")
        col.prop(snap, "show_edge_points")
        if settings.mode == "LINES":
            line_set, line_index = _active_line(settings)
            if line_set is not None and line_index is not None:
                col = layout.column(align=True)
                for text, icon in snap_lines(line_set.lines[line_index], line_index, line_set.name):
                    col.label(text=text, icon=icon)
        box = layout.box()
        detect = context.window_manager.kanatani_detect
        col = box.column(align=True)
        col.label(text="Find the board in the image:")
        col.prop(detect, "pattern")
        if detect.pattern != "GRID":
            row = col.row(align=True)
            row.label(text="Corners")
            row.prop(detect, "pattern_size", text="")
        if detect.pattern != "CHESSBOARD":
            col.prop(detect, "target")
        op = box.operator("kanatani.detect_board", text="Detect Board", icon="VIEWZOOM")
        op.image_name = image.name
        op.pattern = detect.pattern
        op.pattern_size = tuple(detect.pattern_size)
        op.target = detect.target


def _active_line(settings):
    """(active line set or None, index of its active line or None)."""
    if not 0 <= settings.active_set_index < len(settings.line_sets):
        return None, None
    line_set = settings.line_sets[settings.active_set_index]
    index = line_set.active_line_index
    return line_set, (index if 0 <= index < len(line_set.lines) else None)


class KANATANI_PT_reference(_ImagePanel, Panel):
    bl_idname = "KANATANI_PT_reference"
    bl_label = "Origin and Scale"
    bl_parent_id = "KANATANI_PT_image"
    bl_options = {"DEFAULT_CLOSED"}

    @classmethod
    def poll(cls, context):
        image = _image(context)
        return image is not None and image.kanatani.mode == "LINES"

    def draw(self, context):
        layout = self.layout
        image = _image(context)
        settings = image.kanatani
        layout.prop(settings, "reference")
        # The marking tool places the point with the next click; placing one also picks the reference.
        row = layout.row(align=True)
        place = "kanatani.mark_place_reference"
        row.operator(place, text="Place Origin", icon="OBJECT_ORIGIN").which = "ORIGIN"
        row.operator(place, text="Place Point", icon="PIVOT_CURSOR").which = "POINT"
        if settings.reference == "NONE":
            return
        col = layout.column(align=True)
        row = col.row(align=True)
        row.label(text="Origin", icon="CHECKMARK" if settings.reference_origin_is_set else "RADIOBUT_OFF")
        row.prop(settings, "reference_origin", text="")
        if settings.reference == "SCALE":
            row = col.row(align=True)
            row.label(text="Point", icon="CHECKMARK" if settings.reference_point_is_set else "RADIOBUT_OFF")
            row.prop(settings, "reference_point", text="")
            layout.prop(settings, "reference_distance")


class KANATANI_PT_settings(_ImagePanel, Panel):
    bl_idname = "KANATANI_PT_settings"
    bl_label = "Settings"
    bl_parent_id = "KANATANI_PT_image"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        settings = _image(context).kanatani
        layout.prop(settings, "line_noise_px")
        row = layout.row(align=True)
        row.prop(settings, "use_known_focal", text="")
        sub = row.row()
        sub.active = settings.use_known_focal
        sub.prop(settings, "focal_px")
        row = layout.row(align=True)
        row.prop(settings, "use_principal_point", text="")
        sub = row.row()
        sub.active = settings.use_principal_point
        sub.prop(settings, "principal_point", text="")
        if settings.mode == "LINES":
            layout.prop(settings, "estimate_principal_point")


LENS_NOTE = (
    "The camera matches the undistorted photo. Blender's camera has no lens distortion: Apply to Camera "
    "uses an undistorted copy of the photo as its background, so the view matches it pixel for pixel."
)


def lens_summary(result):
    """One line about the lens distortion a result was solved with, or "" for a pinhole result."""
    lens = result.get("lens_distortion")
    if not isinstance(lens, dict):
        return ""
    try:
        k = [float(lens.get(name, 0.0)) for name in ("k1", "k2", "k3")]
    except (TypeError, ValueError):
        return ""
    if lens.get("source") == "estimated":
        from .lens_ops import estimate_summary

        estimated = estimate_summary(lens)
        if estimated:
            return f"Lens  {'; '.join(estimated)}, estimated"
    terms = [f"k1 {k[0]:.4f}"] + [f"{name} {v:.4f}" for name, v in (("k2", k[1]), ("k3", k[2])) if v != 0.0]
    return f"Lens  {', '.join(terms)} (marks undistorted)"


class KANATANI_PT_lens(_ImagePanel, Panel):
    bl_idname = "KANATANI_PT_lens"
    bl_label = "Lens Distortion"
    bl_parent_id = "KANATANI_PT_image"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        image = _image(context)
        settings = image.kanatani
        col = layout.column(align=True)
        col.prop(settings, "lens_k1")
        col.prop(settings, "lens_k2")
        col.prop(settings, "lens_k3")
        wm = context.window_manager
        clips = bpy.data.movieclips
        row = layout.row(align=True)
        if len(clips):
            row.prop_search(wm, "kanatani_lens_clip", bpy.data, "movieclips", text="")
        op = row.operator("kanatani.lens_from_movie_clip", text="From Movie Clip", icon="TRACKER")
        op.image_name = image.name
        chosen = wm.kanatani_lens_clip
        op.clip_name = chosen if chosen in clips else (clips[0].name if len(clips) == 1 else chosen)
        if hasattr(image, "kanatani_lens"):
            from .lens_ops import draw_lens_estimate

            draw_lens_estimate(layout, image)
        col = layout.column(align=True)
        for i, line in enumerate(_wrap(LENS_NOTE)):
            col.label(text=line, icon="INFO" if i == 0 else "BLANK1")


class KANATANI_PT_result(_ImagePanel, Panel):
    bl_idname = "KANATANI_PT_result"
    bl_label = "Result"
    bl_parent_id = "KANATANI_PT_image"

    def draw(self, context):
        layout = self.layout
        image = _image(context)
        result = result_from_image(image)
        if result is None:
            if image.kanatani.result_json:
                layout.label(text="The stored result is damaged: Solve", icon="ERROR")
            else:
                layout.label(text="Not solved yet", icon="INFO")
            return
        if not shown_result_is_current(image):
            box = layout.box()
            box.label(text="The marks changed since this result: Solve", icon="ERROR")
        draw_result(layout, context.scene, image, result)


def draw_result(layout, scene, image, result):
    """The numbers of a result in words (shared by the Image Editor and 3D View panels)."""
    f = float(result["focal_px"])
    lo, hi = result.get("focal_ci95_px") or (f, f)
    width, height = result["image_size"]
    given = result.get("focal_source") == "given"
    col = layout.column(align=True)
    if given:
        _label(col, "Focal length  {:.1f} px (given)", f)
    else:
        _label(col, "Focal length  {:.1f} px", f)
        _label(col, "   95%  {:.1f} \u2013 {:.1f} px", lo, hi)
    sw, sh, fit, cam_name = display_sensor(scene, image)
    mm = camera_apply.lens_mm_from_focal_px(f, width, height, sw, sh, fit)
    lo_mm = camera_apply.lens_mm_from_focal_px(lo, width, height, sw, sh, fit)
    hi_mm = camera_apply.lens_mm_from_focal_px(hi, width, height, sw, sh, fit)
    if given:
        _label(col, "   = {:.2f} mm", mm)
    else:
        _label(col, "   = {:.2f} mm  (95%  {:.2f} \u2013 {:.2f} mm)", mm, lo_mm, hi_mm)
    size = sh if fit == "VERTICAL" else sw
    fit_name = iface_(fit.lower())
    if cam_name:
        _label(col, "   on a {:.1f} mm sensor, fit {} ({})", size, fit_name, cam_name)
    else:
        _label(col, "   on a {:.1f} mm sensor, fit {}", size, fit_name)
    clamped = camera_apply.lens_clamp_note(mm, fit, sw, sh)
    if clamped:
        for i, line in enumerate(_wrap(clamped, 48)):
            col.label(text=line, icon="ERROR" if i == 0 else "BLANK1")
    fov_h, fov_v, _ = camera_apply.field_of_view_deg(f, width, height)
    _label(col, "Field of view  {:.1f}\u00b0 \u00d7 {:.1f}\u00b0", fov_h, fov_v)
    col = layout.column(align=True)
    position = result.get("camera_position")
    if position is not None:
        _label(col, "Camera  ({:.3f}, {:.3f}, {:.3f})", *position)
    else:
        col.label(text="Camera  distance unknown (placed at 10)")
    rx, ry, rz = rotation_euler_deg(result)
    _label(col, "Rotation  ({:.2f}\u00b0, {:.2f}\u00b0, {:.2f}\u00b0) XYZ", rx, ry, rz)
    col = layout.column(align=True)
    angle = result.get("orthogonality_deg")
    z = result.get("orthogonality_z")
    if angle is not None and orthogonality_is_checked(result):
        ok = z is None or float(z) <= 3.0
        icon = "CHECKMARK" if ok else "ERROR"
        if z is not None:
            _label(col, "X\u2013Y angle  {:.2f}\u00b0  ({:.1f} \u03c3)", float(angle), float(z), icon=icon)
        else:
            _label(col, "X\u2013Y angle  {:.2f}\u00b0", float(angle), icon=icon)
    noise = result.get("noise_px")
    if noise is not None:
        source = iface_(str(result.get("noise_source", "estimated")))
        _label(col, "Noise  {:.2f} px ({})", float(noise), source)
    pp = result.get("principal_point")
    if pp is not None:
        _label(col, "Principal point  ({:.1f}, {:.1f}) px", pp[0], pp[1])
    lens = lens_summary(result)
    if lens:
        col.label(text=lens)
    messages = list(result.get("warnings") or [])
    for sentence in result_advice(result):
        if sentence not in messages:
            messages.append(sentence)
    if messages:
        box = layout.box()
        for message in messages:
            lines = _wrap(message)
            for i, line in enumerate(lines):
                box.label(text=line, icon="ERROR" if i == 0 else "BLANK1")


class KANATANI_PT_camera(_ImagePanel, Panel):
    bl_idname = "KANATANI_PT_camera"
    bl_label = "Camera"
    bl_parent_id = "KANATANI_PT_image"

    def draw(self, context):
        layout = self.layout
        image = _image(context)
        settings = image.kanatani
        layout.prop(settings, "camera_target", expand=True)
        row = layout.row(align=True)
        row.prop(settings, "use_sensor_width", text="")
        sub = row.row()
        sub.active = settings.use_sensor_width
        sub.prop(settings, "sensor_width")
        layout.prop(settings, "add_board")
        if hasattr(image, "kanatani_lens"):
            from .lens_ops import draw_background_options

            draw_background_options(layout, image)
        draw_apply_button(layout, image, settings.camera_target, settings.add_board)


def draw_apply_button(layout, image, target, add_board, text="Apply to Camera", use_fused=False):
    op = layout.operator("kanatani.apply_camera", text=text, icon="CAMERA_DATA")
    op.image_name = image.name
    op.target = target
    op.add_board = add_board
    op.use_fused = use_fused


class KANATANI_PT_io(_ImagePanel, Panel):
    bl_idname = "KANATANI_PT_io"
    bl_label = "Import / Export"
    bl_parent_id = "KANATANI_PT_image"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        image = _image(context)
        row = layout.row(align=True)
        row.operator("kanatani.import_marks", text="Import Marks", icon="IMPORT").image_name = image.name
        row.operator("kanatani.export_marks", text="Export Marks", icon="EXPORT").image_name = image.name
        op = layout.operator("kanatani.clear_marks", text="Clear All Marks", icon="TRASH")
        op.image_name = image.name
        op.what = "ALL"
        if hasattr(bpy.types, "KANATANI_OT_export_overlay_image"):
            layout.operator(
                "kanatani.export_overlay_image", text="Export Overlay Picture", icon="RENDER_STILL"
            ).image_name = image.name


def draw_several_images(layout, context):
    """Every calibrated image with its f, focal-length fusion and relative motion (both sidebars)."""
    from .operators import calibrated_images, fused_interval

    calibrated = calibrated_images()
    if not calibrated:
        layout.label(text="No calibrated images yet", icon="INFO")
        return
    col = layout.column(align=True)
    for image, result in calibrated:
        row = col.row(align=True)
        row.prop(image.kanatani, "include_in_fusion", text="")
        f = float(result["focal_px"])
        std = result.get("focal_std_px")
        given = result.get("focal_source") == "given"
        if given:
            _label(row, "{}: {:.1f} px (given)", image.name, f)
        elif std:
            _label(row, "{}: {:.1f} px \u00b1 {:.1f}", image.name, f, 1.96 * float(std))
        else:
            _label(row, "{}: {:.1f} px", image.name, f)
        op = row.operator("kanatani.apply_camera", text="", icon="CAMERA_DATA")
        op.image_name = image.name
        op.target = "NEW"
        op.add_board = False
        op.use_fused = bool(image.kanatani.fused_result_json)
    row = layout.row(align=True)
    op = row.operator("kanatani.fuse_focal", text="Fuse Focal Length", icon="AUTOMERGE_ON")
    op.resolve_poses = True
    op.place_cameras = False
    op = row.operator("kanatani.fuse_focal", text="", icon="OUTLINER_OB_CAMERA")
    op.resolve_poses = True
    op.place_cameras = True
    wm = context.window_manager
    if wm.kanatani_fused_json:
        try:
            fused = json.loads(wm.kanatani_fused_json)
            lo, hi = fused_interval(fused)
            lines = fusion_lines(fused, lo, hi)
        except (ValueError, KeyError, TypeError, IndexError, AttributeError, RecursionError):
            fused = None  # a damaged stored fusion is not drawn
        if fused is not None and lines:
            draw_fused(layout, fused, lo, hi)
    layout.separator()
    layout.label(text="Relative motion (Eq. 8):")
    col = layout.column(align=True)
    col.prop_search(wm, "kanatani_motion_a", bpy.data, "images", text="From")
    col.prop_search(wm, "kanatani_motion_b", bpy.data, "images", text="To")
    op = layout.operator("kanatani.relative_motion", text="Relative Motion", icon="CON_FOLLOWPATH")
    op.image_a = wm.kanatani_motion_a
    op.image_b = wm.kanatani_motion_b
    op.place_cameras = True
    entries = motion_lines(wm.kanatani_motion_json)
    if entries:
        box = layout.box()
        for template, values in entries:
            _label(box, template, *values)


def motion_lines(text):
    """What the motion box says for the stored motion JSON, as (template, values) pairs for _label, or []
    when there is none or it is malformed (stored data is read defensively: a damaged entry is not drawn)."""
    if not text:
        return []
    try:
        motion = json.loads(text)
        lines = [
            ("{} \u2192 {}", (str(motion.get("image_a")), str(motion.get("image_b")))),
            ("Rotation  {:.2f}\u00b0", (float(motion["angle_deg"]),)),
        ]
        t = motion.get("translation")
        if t is not None:
            x, y, z = (float(v) for v in t)
            lines.append(("Translation  ({:.3f}, {:.3f}, {:.3f})", (x, y, z)))
            lines.append(("Distance  {:.4g}", (float(motion["distance"]),)))
        else:
            lines.append(("Translation unknown: set a scale reference", ()))
    except (ValueError, KeyError, TypeError, IndexError, AttributeError, RecursionError):
        return []
    return lines


def fusion_lines(fused, lo, hi):
    """What the fusion box says, as (text, icon) pairs: f-bar, its 95% interval and which equation gave the
    uncertainty (Eq. 20 from the images' own variances, Eq. 21 from the spread of their focal lengths)."""
    from .operators import fused_uncertainty

    u = fused_uncertainty(fused)
    f_bar = float(fused["focal_px"])
    # the core's quantile: normal for Eq. 20, Student's t when Eq. 21 rests on few images
    factor = (hi - lo) / (2.0 * u["std"]) if u["std"] > 0.0 else Z95
    lines = [
        (f"Fused f  {f_bar:.1f} px  ({len(fused.get('images', []))} images)", "NONE"),
        (f"   95%  {lo:.1f} \u2013 {hi:.1f} px  (\u00b1{factor:.2f}\u221aV, {u['equation']})", "NONE"),
    ]
    eq20, eq21 = u["eq20"], u["eq21"]
    if u["equation"] == "Eq. 21":
        why = "the spread of the focal lengths"
        other = f", Eq. 20 gives \u00b1{Z95 * eq20:.1f} px" if eq20 is not None else ""
    else:
        why = "the images' own uncertainties"
        other = f", Eq. 21 gives \u00b1{Z95 * eq21:.1f} px" if eq21 is not None else ""
    lines.append((f"   {u['equation']}: from {why}{other}", "NONE"))
    for warning in fused.get("warnings", []):
        for i, text in enumerate(_wrap(warning)):
            lines.append((text, "ERROR" if i == 0 else "BLANK1"))
    return lines


def draw_fused(layout, fused, lo, hi):
    box = layout.box()
    col = box.column(align=True)
    for text, icon in fusion_lines(fused, lo, hi):
        if icon == "ERROR":  # the warnings follow the numbers: show them as such
            col = box.column(align=True)
            col.alert = True
        col.label(text=text, icon=icon)


class KANATANI_PT_images(Panel):
    bl_idname = "KANATANI_PT_images"
    bl_label = "Several Images"
    bl_space_type = "IMAGE_EDITOR"
    bl_region_type = "UI"
    bl_category = CATEGORY
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        draw_several_images(self.layout, context)


# --- 3D View panels -----------------------------------------------------------------------------------------


class KANATANI_PT_view3d(Panel):
    bl_idname = "KANATANI_PT_view3d"
    bl_label = "Camera Calibration"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = CATEGORY

    def draw(self, context):
        from .operators import calibrated_images

        layout = self.layout
        layout.menu("KANATANI_MT_samples", text="Load Sample", icon="IMAGE_DATA")
        calibrated = calibrated_images()
        if not calibrated:
            layout.label(text="Mark and solve a photo in the Image Editor", icon="INFO")
            return
        scene = context.scene
        for image, result in calibrated:
            box = layout.box()
            box.label(text=image.name, icon="IMAGE_DATA")
            draw_result(box, scene, image, result)
            row = box.row(align=True)
            draw_apply_button(row, image, "SCENE", image.kanatani.add_board, text="Scene Camera")
            draw_apply_button(row, image, "NEW", image.kanatani.add_board, text="Own Camera")


class KANATANI_PT_view3d_images(Panel):
    bl_idname = "KANATANI_PT_view3d_images"
    bl_label = "Several Images"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = CATEGORY
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        draw_several_images(self.layout, context)


classes = (
    KANATANI_PG_detect_settings,
    KANATANI_UL_line_sets,
    KANATANI_UL_lines,
    KANATANI_MT_samples,
    KANATANI_PT_image,
    KANATANI_PT_line_sets,
    KANATANI_PT_grid,
    KANATANI_PT_snap,
    KANATANI_PT_reference,
    KANATANI_PT_settings,
    KANATANI_PT_lens,
    KANATANI_PT_result,
    KANATANI_PT_camera,
    KANATANI_PT_io,
    KANATANI_PT_images,
    KANATANI_PT_view3d,
    KANATANI_PT_view3d_images,
)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    bpy.types.WindowManager.kanatani_detect = PointerProperty(type=KANATANI_PG_detect_settings)


def unregister():
    del bpy.types.WindowManager.kanatani_detect
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
