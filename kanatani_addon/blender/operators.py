# SPDX-License-Identifier: GPL-3.0-or-later
"""Operators: edit marks, solve, apply to a camera, import/export, samples, fusion and relative motion.

Every operator runs from Python with arguments (``bpy.ops.kanatani.add_line(image_name=..., p1=..., p2=...)``)
and from the UI. The image is ``image_name`` or, when that is empty, the image of the active Image Editor
(or of any Image Editor on the screen). Operators that change data are one undo step each.

Bad input changes nothing: each operator checks everything first, then writes. Errors reach the user as one
sentence through ``self.report({'ERROR'}, ...)``; the core's ``CalibrationError`` messages are shown as they
are, and an unexpected exception becomes a readable message (its traceback goes to the console only).

With ``live_solve`` on, every edit re-solves; a failing live solve stores its message in ``error`` and never
touches the marks.
"""

import json
import math
import os

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatVectorProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from ..nvector.errors import CalibrationError
from ..ui.tool import GRID_POINT_COUNT
from . import camera as camera_apply
from .i18n import rpt_, tip_
from .live import suspend_live_solve
from .problem import (
    image_size,
    parse_problem_marks,
    problem_from_image,
    result_from_image,
    solved_marks_digest,
    write_marks,
)
from .properties import ensure_grid_points, keep_image, next_grid_point
from .solving import (
    calibration_core,
    current_result,
    solve_if_live,
    solve_image,
    solve_problem_dict,
    unexpected_message,
)

ADDON_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SAMPLES_DIR = os.path.join(ADDON_ROOT, "samples")
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".exr", ".webp", ".bmp")
USABLE_IMAGE_TYPES = {"IMAGE", "UV_TEST"}


# --- finding the image --------------------------------------------------------------------------------------


def _editor_image(context):
    space = getattr(context, "space_data", None)
    if space is not None and space.type == "IMAGE_EDITOR" and space.image is not None:
        return space.image
    screen = getattr(context, "screen", None)
    if screen is not None:
        for area in screen.areas:
            if area.type == "IMAGE_EDITOR":
                image = area.spaces.active.image
                if image is not None:
                    return image
    return None


def resolve_image(context, image_name, need_pixels=True):
    """The image an operator works on: ``image_name``, else the Image Editor's; raises CalibrationError."""
    if image_name:
        image = bpy.data.images.get(image_name)
        if image is None:
            raise CalibrationError(f"There is no image named '{image_name}' in this file.")
    else:
        image = _editor_image(context)
        if image is None:
            raise CalibrationError(
                "No image: open the photo in the Image Editor first (Image > Open), or give image_name."
            )
    if image.type not in USABLE_IMAGE_TYPES:
        raise CalibrationError(
            f"'{image.name}' is a {image.type.replace('_', ' ').lower()}, not a photo; open the reference "
            "image in the Image Editor."
        )
    if image.library is not None:
        raise CalibrationError(
            f"The image '{image.name}' is linked from another file and cannot be changed; make it local "
            "first."
        )
    if need_pixels:
        image_size(image)
    return image


def _show_in_editor(context, image):
    space = getattr(context, "space_data", None)
    if space is not None and space.type == "IMAGE_EDITOR":
        space.image = image
        return
    screen = getattr(context, "screen", None)
    if screen is not None:
        for area in screen.areas:
            if area.type == "IMAGE_EDITOR":
                area.spaces.active.image = image
                return


def _check_point(co, what):
    x, y = float(co[0]), float(co[1])
    if not (math.isfinite(x) and math.isfinite(y)):
        raise CalibrationError(f"{what} must be a finite pixel position.")
    return x, y


def _check_segment(p1, p2):
    a = _check_point(p1, "The start of the line")
    b = _check_point(p2, "The end of the line")
    if math.hypot(b[0] - a[0], b[1] - a[1]) < 1e-3:
        raise CalibrationError(
            "A line needs two different endpoints; drag from one end of the edge to the other."
        )
    return a, b


def _set_index(settings, set_index):
    sets = settings.line_sets
    index = settings.active_set_index if set_index < 0 else set_index
    if not 0 <= index < len(sets):
        if len(sets) == 0:
            raise CalibrationError("There is no line set yet; add a set (X, Y or Z) first.")
        raise CalibrationError(f"There is no line set {index + 1}; the image has {len(sets)} set(s).")
    return index


def _line_index(line_set, line_index):
    index = line_set.active_line_index if line_index < 0 else line_index
    if not 0 <= index < len(line_set.lines):
        if len(line_set.lines) == 0:
            raise CalibrationError(f"The set '{line_set.name}' has no lines.")
        raise CalibrationError(
            f"There is no line {index + 1} in the set '{line_set.name}'; it has {len(line_set.lines)}."
        )
    return index


def _require_mode(settings, mode):
    if settings.mode != mode:
        if mode == "LINES":
            raise CalibrationError(
                "This image is in Grid Board mode; switch the mode to Line Sets to mark lines."
            )
        raise CalibrationError(
            "This image is in Line Sets mode; switch the mode to Grid Board to mark grid points."
        )


def _free_axis(settings):
    used = {s.axis for s in settings.line_sets}
    for axis in ("X", "Y", "Z"):
        if axis not in used:
            return axis
    return None


def _lines_mode(settings):
    """poll()'s sentence when the image is not in Line Sets mode, else None."""
    if settings.mode != "LINES":
        return tip_("This image is in Grid Board mode; switch the mode to Line Sets to mark lines.")
    return None


def _active_line_missing(settings):
    """poll()'s sentence when there is no active line to work on, else None."""
    line_set = _active_line_set(settings)
    if line_set is None:
        return tip_("There is no line set yet; add a set (X, Y or Z) first.")
    if not 0 <= line_set.active_line_index < len(line_set.lines):
        return tip_("The set '{}' has no lines.").format(line_set.name)
    return None


AXIS_SET_NAMES = {"X": "X lines", "Y": "Y lines", "Z": "Z lines"}


# --- operator base ------------------------------------------------------------------------------------------


def has_marks(settings):
    """True when the image has anything marked: a line in any set, or a grid point (in its mode)."""
    if settings.mode == "GRID":
        return any(point.is_set for point in settings.grid_points)
    return any(len(line_set.lines) for line_set in settings.line_sets)


def _active_line_set(settings):
    """The active line set, or None when there is none."""
    index = settings.active_set_index
    return settings.line_sets[index] if 0 <= index < len(settings.line_sets) else None


def image_unavailable(image, need_pixels=True):
    """Why an operator cannot work on ``image`` (a sentence for poll()'s tooltip), or None."""
    if image is None:
        return tip_("Open the photo in the Image Editor first (Image > Open).")
    if image.type not in USABLE_IMAGE_TYPES:
        return tip_("'{}' is a {}, not a photo.").format(image.name, image.type.replace("_", " ").lower())
    if image.library is not None:
        return tip_("The image '{}' is linked from another file; make it local first.").format(image.name)
    if need_pixels and not (image.size[0] > 0 and image.size[1] > 0):
        return tip_("The image '{}' has no pixels; check its file path, or reload it.").format(image.name)
    return None


def poll_image(context):
    """(in_editor, image): whether ``context`` is an Image Editor, where the add-on's buttons are, and
    its image. Elsewhere (scripts, the Python console, the search menu of another editor) poll() lets the
    call through, because a script names its image with ``image_name``, which poll() cannot see; execute()
    checks it then."""
    space = getattr(context, "space_data", None)
    if space is None or getattr(space, "type", "") != "IMAGE_EDITOR":
        return False, None
    return True, space.image


class KanataniOperator:
    """The base of the add-on's operators: resolve the image, run with the live solve suspended (run()
    solves once itself), and turn every failure into one readable sentence (the marks stay unchanged).

    poll() greys the buttons out with the reason as tooltip (:meth:`unavailable`) where they are drawn, in
    the Image Editor; execute() checks everything again, for calls from scripts.
    """

    need_pixels = True
    doing = "running the operator"

    @classmethod
    def poll(cls, context):
        reason = cls.unavailable(context)
        if reason is None:
            return True
        cls.poll_message_set(reason)
        return False

    @classmethod
    def unavailable(cls, context):
        """Why the operator cannot run in ``context`` (one sentence), or None when it can."""
        in_editor, image = poll_image(context)
        if not in_editor:
            return None
        if cls.uses_image:
            reason = image_unavailable(image, cls.need_pixels)
            if reason is not None:
                return reason
        return cls.precondition(context, image)

    @classmethod
    def precondition(cls, context, image):
        """What the operator needs beyond a usable image (a sentence when it is missing), or None."""
        return None

    def execute(self, context):
        try:
            image = resolve_image(context, self.image_name, self.need_pixels) if self.uses_image else None
            with suspend_live_solve():
                return self.run(context, image)
        except CalibrationError as err:
            # the sentence as a whole: a translation catches the fixed ones (those with names stay English)
            self.report({"ERROR"}, rpt_(str(err)))
        except Exception as err:  # never a traceback in the UI
            self.report({"ERROR"}, unexpected_message(err, self.doing))
        return {"CANCELLED"}

    uses_image = True


_IMAGE_NAME = StringProperty(
    name="Image",
    default="",
    options={"SKIP_SAVE"},
    description="Name of the image to work on (empty: the image of the active Image Editor)",
)


class KANATANI_OT_add_line(KanataniOperator, bpy.types.Operator):
    """Add a line to a line set"""

    bl_idname = "kanatani.add_line"
    bl_label = "Add Line"
    bl_options = {"REGISTER", "UNDO"}
    doing = "adding a line"

    @classmethod
    def precondition(cls, context, image):
        return _lines_mode(image.kanatani)

    image_name: _IMAGE_NAME
    set_index: IntProperty(name="Set", default=-1, min=-1, description="Line set (-1: the active set)")
    p1: FloatVectorProperty(
        name="Start", size=2, description="Start point in pixels (top-left origin, y down)"
    )
    p2: FloatVectorProperty(name="End", size=2, description="End point in pixels (top-left origin, y down)")

    def run(self, context, image):
        settings = image.kanatani
        _require_mode(settings, "LINES")
        a, b = _check_segment(self.p1, self.p2)
        if len(settings.line_sets) == 0 and self.set_index < 0:
            line_set = settings.line_sets.add()
            line_set.axis = "X"
            line_set.name = AXIS_SET_NAMES["X"]
            index = 0
        else:
            index = _set_index(settings, self.set_index)
            line_set = settings.line_sets[index]
        line = line_set.lines.add()
        line.p1, line.p2 = a, b
        line_set.active_line_index = len(line_set.lines) - 1
        settings.active_set_index = index
        keep_image(image)
        solve_if_live(image)
        return {"FINISHED"}


class KANATANI_OT_move_endpoint(KanataniOperator, bpy.types.Operator):
    """Move one endpoint of a line (a line fitted to edge points becomes a two-point line)"""

    bl_idname = "kanatani.move_endpoint"
    bl_label = "Move Endpoint"
    bl_options = {"REGISTER", "UNDO"}
    doing = "moving an endpoint"

    @classmethod
    def precondition(cls, context, image):
        return _active_line_missing(image.kanatani)

    image_name: _IMAGE_NAME
    set_index: IntProperty(name="Set", default=-1, min=-1, description="Line set (-1: the active set)")
    line_index: IntProperty(
        name="Line", default=-1, min=-1, description="Line in the set (-1: the active line)"
    )
    endpoint: IntProperty(name="Endpoint", default=0, min=0, max=1, description="0: start, 1: end")
    co: FloatVectorProperty(
        name="Position", size=2, description="New position in pixels (top-left origin, y down)"
    )

    def run(self, context, image):
        settings = image.kanatani
        s = _set_index(settings, self.set_index)
        line_set = settings.line_sets[s]
        i = _line_index(line_set, self.line_index)
        line = line_set.lines[i]
        if self.endpoint == 0:
            a, b = _check_segment(self.co, line.p2)
            line.p1 = a
        else:
            a, b = _check_segment(line.p1, self.co)
            line.p2 = b
        line_set.active_line_index = i
        # the set receiving new lines stays as it is: editing a line of another set must not send the next
        # lines there (issue 11)
        keep_image(image)
        solve_if_live(image)
        return {"FINISHED"}


class KANATANI_OT_remove_line(KanataniOperator, bpy.types.Operator):
    """Delete a line"""

    bl_idname = "kanatani.remove_line"
    bl_label = "Remove Line"
    bl_options = {"REGISTER", "UNDO"}
    need_pixels = False
    doing = "removing a line"

    @classmethod
    def precondition(cls, context, image):
        return _active_line_missing(image.kanatani)

    image_name: _IMAGE_NAME
    set_index: IntProperty(name="Set", default=-1, min=-1, description="Line set (-1: the active set)")
    line_index: IntProperty(
        name="Line", default=-1, min=-1, description="Line in the set (-1: the active line)"
    )

    def run(self, context, image):
        settings = image.kanatani
        s = _set_index(settings, self.set_index)
        line_set = settings.line_sets[s]
        i = _line_index(line_set, self.line_index)
        line_set.lines.remove(i)
        line_set.active_line_index = max(0, min(line_set.active_line_index, len(line_set.lines) - 1))
        solve_if_live(image)
        return {"FINISHED"}


class KANATANI_OT_add_line_set(KanataniOperator, bpy.types.Operator):
    """Add a set of lines parallel to one scene axis"""

    bl_idname = "kanatani.add_line_set"
    bl_label = "Add Line Set"
    bl_options = {"REGISTER", "UNDO"}
    need_pixels = False
    doing = "adding a line set"

    @classmethod
    def precondition(cls, context, image):
        if _free_axis(image.kanatani) is None:
            return tip_("All three axes X, Y and Z have a line set already.")
        return None

    image_name: _IMAGE_NAME
    axis: EnumProperty(
        name="Axis",
        default="NEXT",
        description="The scene axis the lines of the new set are parallel to",
        items=(
            ("NEXT", "Next Free", "The first of X, Y, Z that has no set yet"),
            ("X", "X", "Lines parallel to the scene X axis"),
            ("Y", "Y", "Lines parallel to the scene Y axis"),
            ("Z", "Z", "Lines parallel to the scene Z axis"),
        ),
    )

    def run(self, context, image):
        settings = image.kanatani
        axis = _free_axis(settings) if self.axis == "NEXT" else self.axis
        if axis is None:
            raise CalibrationError(
                "All three axes X, Y and Z have a line set already; add lines to them instead."
            )
        if any(s.axis == axis for s in settings.line_sets):
            raise CalibrationError(
                f"There is a line set for the {axis} axis already; add lines to it instead."
            )
        line_set = settings.line_sets.add()
        line_set.axis = axis
        line_set.name = AXIS_SET_NAMES[axis]
        settings.active_set_index = len(settings.line_sets) - 1
        if settings.mode != "LINES":
            settings.mode = "LINES"
        keep_image(image)
        return {"FINISHED"}


class KANATANI_OT_remove_line_set(KanataniOperator, bpy.types.Operator):
    """Delete a line set with all its lines"""

    bl_idname = "kanatani.remove_line_set"
    bl_label = "Remove Line Set"
    bl_options = {"REGISTER", "UNDO"}
    need_pixels = False
    doing = "removing a line set"

    @classmethod
    def precondition(cls, context, image):
        if _active_line_set(image.kanatani) is None:
            return tip_("There is no line set to remove.")
        return None

    image_name: _IMAGE_NAME
    set_index: IntProperty(name="Set", default=-1, min=-1, description="Line set (-1: the active set)")

    def run(self, context, image):
        settings = image.kanatani
        s = _set_index(settings, self.set_index)
        settings.line_sets.remove(s)
        settings.active_set_index = max(0, min(settings.active_set_index, len(settings.line_sets) - 1))
        solve_if_live(image)
        return {"FINISHED"}


class KANATANI_OT_set_grid_point(KanataniOperator, bpy.types.Operator):
    """Mark one of the nine board points P1..P9"""

    bl_idname = "kanatani.set_grid_point"
    bl_label = "Set Grid Point"
    bl_options = {"REGISTER", "UNDO"}
    doing = "setting a grid point"

    @classmethod
    def precondition(cls, context, image):
        if image.kanatani.mode != "GRID":
            return tip_("Grid points belong to Grid Board mode; switch the mode first.")
        return None

    image_name: _IMAGE_NAME
    index: IntProperty(
        name="Point",
        default=-1,
        min=-1,
        max=GRID_POINT_COUNT - 1,
        description="0..8 for P1..P9 (-1: the next point not marked yet)",
    )
    co: FloatVectorProperty(
        name="Position", size=2, description="Position in pixels (top-left origin, y down)"
    )
    clear: BoolProperty(name="Clear", default=False, description="Unmark the point instead")

    def run(self, context, image):
        settings = image.kanatani
        _require_mode(settings, "GRID")
        if self.clear:
            if self.index < 0:
                raise CalibrationError("Say which grid point to clear (index 0..8 for P1..P9).")
            index = self.index
        else:
            x, y = _check_point(self.co, "The grid point")
            index = next_grid_point(settings) if self.index < 0 else self.index
            if index is None:
                raise CalibrationError(
                    "All nine grid points are marked; drag a point to move it, or clear one first."
                )
        points = ensure_grid_points(settings)
        if self.clear:
            points[index].is_set = False
        else:
            points[index].co = (x, y)
            points[index].is_set = True
        keep_image(image)
        solve_if_live(image)
        return {"FINISHED"}


class KANATANI_OT_set_reference_point(KanataniOperator, bpy.types.Operator):
    """Mark the scene origin or the scale point of the reference distance"""

    bl_idname = "kanatani.set_reference_point"
    bl_label = "Set Reference Point"
    bl_options = {"REGISTER", "UNDO"}
    doing = "setting a reference point"

    @classmethod
    def precondition(cls, context, image):
        if image.kanatani.mode != "LINES":
            return tip_("Reference points belong to Line Sets mode; switch the mode first.")
        return None

    image_name: _IMAGE_NAME
    which: EnumProperty(
        name="Which",
        default="ORIGIN",
        description="Which reference point to set",
        items=(
            ("ORIGIN", "Origin", "The image of the scene origin (on the X-Y plane)"),
            ("POINT", "Point", "A second point on the X-Y plane at the reference distance from the origin"),
        ),
    )
    co: FloatVectorProperty(
        name="Position", size=2, description="Position in pixels (top-left origin, y down)"
    )
    clear: BoolProperty(name="Clear", default=False, description="Unmark the point instead")

    def run(self, context, image):
        settings = image.kanatani
        if not self.clear:
            x, y = _check_point(self.co, "The reference point")
        if self.which == "ORIGIN":
            if not self.clear:
                settings.reference_origin = (x, y)
            settings.reference_origin_is_set = not self.clear
            if not self.clear and settings.reference == "NONE":
                settings.reference = "ORIGIN"
        else:
            if not self.clear:
                settings.reference_point = (x, y)
            settings.reference_point_is_set = not self.clear
            if not self.clear:
                settings.reference = "SCALE"
        keep_image(image)
        solve_if_live(image)
        return {"FINISHED"}


class KANATANI_OT_clear_marks(KanataniOperator, bpy.types.Operator):
    """Delete marks of the image (the settings stay)"""

    bl_idname = "kanatani.clear_marks"
    bl_label = "Clear Marks"
    bl_options = {"REGISTER", "UNDO"}
    need_pixels = False
    doing = "clearing marks"

    @classmethod
    def precondition(cls, context, image):
        settings = image.kanatani
        anything = (
            any(len(line_set.lines) for line_set in settings.line_sets)
            or any(point.is_set for point in settings.grid_points)
            or settings.reference_origin_is_set
            or settings.reference_point_is_set
            or settings.result_json
        )
        if not anything:
            return tip_("There is nothing to clear: the image has no marks.")
        return None

    image_name: _IMAGE_NAME
    what: EnumProperty(
        name="What",
        default="ALL",
        description="Which marks to delete",
        items=(
            ("ALL", "All", "Lines, grid points, reference points and the result"),
            ("LINES", "Lines", "The lines of every set (the sets stay)"),
            ("SET", "Active Set", "The lines of the active set"),
            ("GRID", "Grid Points", "The nine grid points"),
            ("REFERENCE", "Reference Points", "The origin and scale points"),
        ),
    )

    def run(self, context, image):
        settings = image.kanatani
        if self.what == "SET":
            _set_index(settings, -1)
        if self.what in {"ALL", "LINES"}:
            for line_set in settings.line_sets:
                line_set.lines.clear()
        if self.what == "SET":
            settings.line_sets[settings.active_set_index].lines.clear()
        if self.what in {"ALL", "GRID"}:
            for point in ensure_grid_points(settings):
                point.is_set = False
        if self.what in {"ALL", "REFERENCE"}:
            settings.reference_origin_is_set = False
            settings.reference_point_is_set = False
        if self.what == "ALL":
            settings.result_json = ""
            settings.result_digest = ""
            settings.fused_result_json = ""
            settings.error = ""
        else:
            solve_if_live(image)
        return {"FINISHED"}


class KANATANI_OT_solve(KanataniOperator, bpy.types.Operator):
    """Compute the focal length and camera pose from the marks"""

    bl_idname = "kanatani.solve"
    bl_label = "Solve"
    bl_options = {"REGISTER", "UNDO"}
    doing = "solving"

    @classmethod
    def precondition(cls, context, image):
        if not has_marks(image.kanatani):
            return tip_("Mark lines (or the grid points) first.")
        return None

    image_name: _IMAGE_NAME

    def run(self, context, image):
        result, error = solve_image(image)
        if result is None:
            raise CalibrationError(error)
        keep_image(image)
        f = result["focal_px"]
        lo, hi = result.get("focal_ci95_px") or (f, f)
        self.report({"INFO"}, rpt_("Focal length {:.1f} px (95%: {:.1f} to {:.1f} px)").format(f, lo, hi))
        for warning in result.get("warnings", []):
            self.report({"WARNING"}, rpt_(warning))
        return {"FINISHED"}


class KANATANI_OT_apply_camera(KanataniOperator, bpy.types.Operator):
    """Set the camera from the result: lens, shift, resolution, background image and pose"""

    bl_idname = "kanatani.apply_camera"
    bl_label = "Apply to Camera"
    bl_options = {"REGISTER", "UNDO"}
    doing = "applying the result to the camera"

    @classmethod
    def precondition(cls, context, image):
        settings = image.kanatani
        if not (settings.result_json or has_marks(settings)):
            return tip_("Mark and solve the image first.")
        return None

    @classmethod
    def unavailable(cls, context):
        # The list of calibrated images has an Apply button for each of them (image_name, which poll() does
        # not see): the operator is available while any image has a result.
        reason = super().unavailable(context)
        if reason is not None and any(img.kanatani.result_json for img in bpy.data.images):
            return None
        return reason

    image_name: _IMAGE_NAME
    target: EnumProperty(
        name="Camera",
        default="SCENE",
        description="Which camera to set",
        items=(
            ("SCENE", "Scene Camera", "Set the scene's active camera"),
            ("NEW", "Image Camera", "This image's own camera: added the first time, updated afterwards"),
        ),
    )
    add_board: BoolProperty(
        name="Add Board",
        default=False,
        description="Also add the board (grid mode) or the scene axes as an object",
    )
    use_fused: BoolProperty(
        name="Use Fused Pose",
        default=False,
        description="Apply the pose re-solved with the fused focal length",
    )

    def run(self, context, image):
        settings = image.kanatani
        if self.use_fused:
            if not settings.fused_result_json:
                raise CalibrationError("This image has no fused pose yet; run Fuse Focal Length first.")
            result = json.loads(settings.fused_result_json)
        else:
            result = current_result(image)
        sensor = settings.sensor_width if settings.use_sensor_width else None
        obj = camera_apply.apply_result(
            context.scene,
            image,
            result,
            target=self.target,
            add_board=self.add_board,
            sensor_width=sensor,
            square_size=settings.square_size,
            context=context,
        )
        keep_image(image)
        self.report(
            {"INFO"},
            rpt_("'{}': {:.2f} mm lens, {:.1f} mm sensor").format(
                obj.name, obj.data.lens, obj.data.sensor_width
            ),
        )
        if isinstance(result.get("lens_distortion"), dict):
            # the camera sees the undistorted photo: it becomes the background (undistorted.py)
            from .undistorted import apply_undistorted_background

            options = image.kanatani_lens
            clip = movie_clip(options.clip_name) if options.copy_to_clip else None
            for note in apply_undistorted_background(image, result, obj, clip):
                self.report({"INFO"}, note)
        if len(obj.constraints):
            self.report(
                {"WARNING"},
                rpt_(
                    "'{}' has constraints that may override the solved pose; "
                    "disable them to see the calibrated view."
                ).format(obj.name),
            )
        return {"FINISHED"}


def movie_clip(clip_name):
    """The Movie Clip named ``clip_name``, or the file's only clip when the name is empty; raises
    CalibrationError with what to do when there is none (or several to choose from)."""
    if clip_name:
        clip = bpy.data.movieclips.get(clip_name)
        if clip is None:
            raise CalibrationError(
                f"There is no Movie Clip named '{clip_name}' in this file; choose one of "
                "its clips, or type the coefficients k1, k2, k3."
            )
        return clip
    clips = list(bpy.data.movieclips)
    if not clips:
        raise CalibrationError(
            "There is no Movie Clip in this file; open the clip whose lens distortion was solved in the "
            "Movie Clip Editor first, or type the coefficients k1, k2, k3."
        )
    if len(clips) > 1:
        raise CalibrationError(
            f"This file has {len(clips)} Movie Clips; choose the one to copy the lens distortion from."
        )
    return clips[0]


def clip_lens_coefficients(clip):
    """(k1, k2, k3) of a Movie Clip's tracking camera with the Polynomial model; raises CalibrationError for
    any other distortion model (their coefficients mean something else)."""
    camera = clip.tracking.camera
    model = camera.distortion_model
    if model != "POLYNOMIAL":
        item = camera.bl_rna.properties["distortion_model"].enum_items.get(model)
        label = item.name if item is not None else model
        raise CalibrationError(
            f"The Movie Clip '{clip.name}' uses the {label} lens distortion model; only the Polynomial model "
            "(k1, k2, k3) is supported. Switch its camera's Lens > Distortion Model to Polynomial and solve "
            "the distortion again, or type the coefficients."
        )
    return float(camera.k1), float(camera.k2), float(camera.k3)


def clip_principal_point_px(clip, image_size):
    """The principal point of a clip's tracking camera in pixels of an image of ``image_size`` (top-left
    origin, y down), or None when Blender does not give it (normalised, -1..1 from the frame centre, y up)."""
    normalised = getattr(clip.tracking.camera, "principal_point", None)
    if normalised is None or len(normalised) != 2:
        return None
    width, height = image_size
    return ((float(normalised[0]) + 1.0) * width / 2.0, (1.0 - float(normalised[1])) * height / 2.0)


class KANATANI_OT_lens_from_movie_clip(KanataniOperator, bpy.types.Operator):
    """Copy the radial lens distortion k1, k2, k3 of a Movie Clip's tracking camera (Polynomial model)"""

    bl_idname = "kanatani.lens_from_movie_clip"
    bl_label = "Lens from Movie Clip"
    bl_options = {"REGISTER", "UNDO"}
    need_pixels = False
    doing = "copying the lens distortion"

    @classmethod
    def precondition(cls, context, image):
        if len(bpy.data.movieclips) == 0:
            return tip_("There is no Movie Clip in this file; open the tracked clip first.")
        return None

    image_name: _IMAGE_NAME
    clip_name: StringProperty(
        name="Movie Clip",
        default="",
        description="The Movie Clip whose tracking camera holds the lens distortion "
        "(empty: the only clip of the file)",
    )

    def run(self, context, image):
        clip = movie_clip(self.clip_name)
        k1, k2, k3 = clip_lens_coefficients(clip)
        settings = image.kanatani
        settings.lens_k1, settings.lens_k2, settings.lens_k3 = k1, k2, k3
        keep_image(image)
        solve_if_live(image)
        if any((k1, k2, k3)):
            self.report(
                {"INFO"},
                rpt_("Lens distortion of '{}': k1 {:.5f}, k2 {:.5f}, k3 {:.5f}").format(
                    clip.name, k1, k2, k3
                ),
            )
        else:
            self.report(
                {"INFO"},
                rpt_(
                    "The camera of '{}' has no lens distortion (k1 = k2 = k3 = 0); "
                    "the photo is treated as a pinhole image."
                ).format(clip.name),
            )
        width, height = (int(v) for v in image.size)
        pp = clip_principal_point_px(clip, (width, height)) if width > 0 and height > 0 else None
        used = (width / 2.0, height / 2.0)
        if settings.use_principal_point:
            used = tuple(settings.principal_point)
        if pp is not None and math.hypot(pp[0] - used[0], pp[1] - used[1]) > 1e-3 * max(width, height):
            self.report(
                {"WARNING"},
                rpt_(
                    "The principal point of '{}' is at ({:.1f}, {:.1f}) px on this image, and its distortion "
                    "is centred there; set this image's Principal Point to it (Settings)."
                ).format(clip.name, pp[0], pp[1]),
            )
        return {"FINISHED"}


class KANATANI_OT_import_marks(KanataniOperator, bpy.types.Operator, ImportHelper):
    """Load marks and settings from a problem JSON file (docs/problem-schema.md)"""

    bl_idname = "kanatani.import_marks"
    bl_label = "Import Marks"
    bl_options = {"REGISTER", "UNDO"}
    doing = "importing marks"

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})
    image_name: _IMAGE_NAME

    def run(self, context, image):
        problem = _read_json(self.filepath)
        marks = parse_problem_marks(problem, image_size(image))
        write_marks(image.kanatani, marks)
        keep_image(image)
        solve_if_live(image)
        if marks["two_point_edge_lines"]:
            self.report(
                {"INFO"},
                rpt_(
                    "{} edge-point line(s) with only two points became ordinary two-point lines through them."
                ).format(marks["two_point_edge_lines"]),
            )
        return {"FINISHED"}


class KANATANI_OT_export_marks(KanataniOperator, bpy.types.Operator, ExportHelper):
    """Save the marks and settings as a problem JSON file (docs/problem-schema.md)"""

    bl_idname = "kanatani.export_marks"
    bl_label = "Export Marks"
    bl_options = {"REGISTER"}
    doing = "exporting marks"

    @classmethod
    def precondition(cls, context, image):
        if not has_marks(image.kanatani):
            return tip_("There are no marks to export.")
        return None

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})
    image_name: _IMAGE_NAME

    def run(self, context, image):
        if not self.filepath:
            raise CalibrationError("Give a file path to export the marks to.")
        problem = problem_from_image(image)
        path = bpy.path.abspath(self.filepath)
        try:
            with open(path, "w", encoding="utf-8") as fh:
                json.dump(problem, fh, indent=1)
                fh.write("\n")
        except OSError as err:
            raise CalibrationError(f"Could not write '{path}': {err.strerror or err}.") from None
        self.report({"INFO"}, rpt_("Marks written to {}").format(path))
        return {"FINISHED"}


def _read_json(filepath):
    path = bpy.path.abspath(filepath)
    if not filepath:
        raise CalibrationError("Give the path of a marks file (.json) to import.")
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except FileNotFoundError:
        raise CalibrationError(f"The file '{path}' does not exist.") from None
    except OSError as err:
        raise CalibrationError(f"Could not read '{path}': {err.strerror or err}.") from None
    except (ValueError, UnicodeDecodeError) as err:
        raise CalibrationError(f"'{os.path.basename(path)}' is not valid JSON ({err}).") from None


# --- samples ------------------------------------------------------------------------------------------------


def list_samples(samples_dir=None):
    """Bundled samples: a list of (id, problem path, image path), in the order of the index.

    ``samples/index.json`` names each sample: {"samples": {id: {"image", "problem", "problem_lines"?}}}
    (paths relative to samples/); a sample with "problem_lines" is offered a second time as ``<id>_lines``
    with its line-set marks. Without an index, each ``samples/<folder>/<stem>.problem.json`` is a sample
    ``<folder>/<stem>``, and the folder's main problem (``<folder>.problem.json``, else the shortest name) is
    also ``<folder>``. Entries whose files are missing are left out.
    """
    base = samples_dir or SAMPLES_DIR
    index_path = os.path.join(base, "index.json")
    if os.path.isfile(index_path):
        try:
            with open(index_path, encoding="utf-8") as fh:
                entries = json.load(fh)["samples"]
            found = []
            for sample_id, entry in entries.items():
                image = os.path.join(base, entry["image"])
                for suffix, key in (("", "problem"), ("_lines", "problem_lines")):
                    if entry.get(key):
                        problem = os.path.join(base, entry[key])
                        if os.path.isfile(problem) and os.path.isfile(image):
                            found.append((sample_id + suffix, problem, image))
            return found
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            pass  # a broken index: fall back to the folders
    return _scan_sample_folders(base)


def _scan_sample_folders(base):
    found = []
    if not os.path.isdir(base):
        return found
    for folder in sorted(os.listdir(base)):
        path = os.path.join(base, folder)
        if not os.path.isdir(path):
            continue
        files = sorted(os.listdir(path))
        images = [f for f in files if f.lower().endswith(IMAGE_EXTENSIONS)]
        entries = []
        for name in files:
            if not name.endswith(".problem.json"):
                continue
            stem = name[: -len(".problem.json")]
            image = _sample_image(path, name, stem, folder, images)
            if image is not None:
                entries.append((stem, os.path.join(path, name), image))
        if not entries:
            continue
        main = min(entries, key=lambda e: (e[0] != folder, len(e[0]), e[0]))
        found.append((folder, main[1], main[2]))
        found.extend((f"{folder}/{stem}", problem, image) for stem, problem, image in entries)
    return sorted(found)


def _sample_image(path, problem_name, stem, folder, images):
    try:
        with open(os.path.join(path, problem_name), encoding="utf-8") as fh:
            named = json.load(fh).get("image")
    except (OSError, ValueError, AttributeError):
        named = None
    if isinstance(named, str) and os.path.isfile(os.path.join(path, named)):
        return os.path.join(path, named)
    by_stem = {os.path.splitext(f)[0]: f for f in images}
    for key in (stem, folder):
        if key in by_stem:
            return os.path.join(path, by_stem[key])
    if len(images) == 1:
        return os.path.join(path, images[0])
    return None


class KANATANI_OT_load_sample(KanataniOperator, bpy.types.Operator):
    """Load a bundled sample photo with its marks"""

    bl_idname = "kanatani.load_sample"
    bl_label = "Load Sample"
    bl_options = {"REGISTER", "UNDO"}
    uses_image = False
    doing = "loading the sample"

    image_name: _IMAGE_NAME
    sample: StringProperty(name="Sample", default="board", description="Id of the bundled sample")

    def run(self, context, image):
        listed = list_samples()
        # folder ids ("opencv_chessboard/left11") are accepted as well as the index ids ("opencv_left11")
        samples = {sample_id: (problem, img) for sample_id, problem, img in _scan_sample_folders(SAMPLES_DIR)}
        samples.update({sample_id: (problem, img) for sample_id, problem, img in listed})
        if self.sample not in samples:
            names = ", ".join(sample_id for sample_id, _, _ in listed) or "none are installed"
            raise CalibrationError(f"There is no sample '{self.sample}'; the samples are: {names}.")
        problem_path, image_path = samples[self.sample]
        problem = _read_json(problem_path)
        image = _load_image_readonly(image_path)
        try:
            marks = parse_problem_marks(problem, image_size(image))
        except CalibrationError:
            if image.users == 0:
                bpy.data.images.remove(image)
            raise
        write_marks(image.kanatani, marks)
        keep_image(image)
        _show_in_editor(context, image)
        solve_image(image)
        self.report({"INFO"}, rpt_("Loaded the sample '{}' as image '{}'").format(self.sample, image.name))
        return {"FINISHED"}


def _load_image_readonly(path):
    """Load a bundled image and pack it into the .blend, so the file never depends on the add-on folder."""
    try:
        image = bpy.data.images.load(path, check_existing=True)
    except RuntimeError:
        raise CalibrationError(
            f"The sample image '{path}' could not be read; reinstall the extension."
        ) from None
    if image.packed_file is None:
        image.pack()
    return image


# --- several images -----------------------------------------------------------------------------------------


def calibrated_images():
    """Images of the .blend that have a stored result, sorted by name: list of (image, result)."""
    out = []
    for image in bpy.data.images:
        if image.library is not None or image.type not in USABLE_IMAGE_TYPES:
            continue
        result = result_from_image(image)
        if result is not None:
            out.append((image, result))
    return sorted(out, key=lambda pair: pair[0].name)


def _fusion_problems():
    """[(image, problem dict), ...] sorted by name: the calibrated images with 'Use in Fusion' on whose focal
    length was measured (not given). Raises CalibrationError when one of them can no longer be solved."""
    chosen = []
    for img in bpy.data.images:
        settings = img.kanatani
        if img.library is not None or img.type not in USABLE_IMAGE_TYPES:
            continue
        if not settings.include_in_fusion:
            continue
        if not settings.result_json or settings.use_known_focal:
            continue  # not calibrated, or its focal length was given rather than measured
        try:
            chosen.append((img, problem_from_image(img)))
        except CalibrationError as err:
            raise CalibrationError(
                f"Image '{img.name}': {err} (or turn off 'Use in Fusion' for it)"
            ) from None
    chosen.sort(key=lambda pair: pair[0].name)
    return chosen


class KANATANI_OT_fuse_focal(KanataniOperator, bpy.types.Operator):
    """Fuse the focal length over every calibrated image of the same camera (Prop. 4, Eqs. 19-21)"""

    bl_idname = "kanatani.fuse_focal"
    bl_label = "Fuse Focal Length"
    bl_options = {"REGISTER", "UNDO"}
    uses_image = False
    doing = "fusing the focal length"

    @classmethod
    def precondition(cls, context, image):
        count = sum(
            1
            for img in bpy.data.images
            if img.kanatani.result_json
            and img.kanatani.include_in_fusion
            and not img.kanatani.use_known_focal
        )
        if count < 2:
            return tip_("Fusing needs at least two solved images of one camera with 'Use in Fusion' on.")
        return None

    image_name: _IMAGE_NAME
    resolve_poses: BoolProperty(
        name="Re-solve Poses",
        default=True,
        description="Solve each image's pose again with the fused focal length",
    )
    place_cameras: BoolProperty(
        name="Place Cameras", default=False, description="Set a camera for each image with its fused pose"
    )

    def run(self, context, image):
        nvector = calibration_core()
        chosen = _fusion_problems()
        if len(chosen) < 2:
            raise CalibrationError(
                f"Fusing needs at least two images with solved focal lengths; {len(chosen)} found. Mark and "
                "solve more images of the same camera (the ones with 'Use in Fusion' on)."
            )
        sizes = {tuple(p["image_size"]) for _, p in chosen}
        if len(sizes) > 1:
            raise CalibrationError(
                "The images have different sizes, so their focal lengths in pixels cannot be fused; use "
                "images of one camera at one resolution."
            )
        results = []
        for img, problem in chosen:
            try:
                results.append(solve_problem_dict(problem))
            except CalibrationError as err:
                raise CalibrationError(f"Image '{img.name}': {err}") from None
        try:
            fused = nvector.fuse_results(results)
        except CalibrationError:
            raise
        except Exception as err:
            raise CalibrationError(unexpected_message(err, "fusing")) from None
        poses = []
        if self.resolve_poses or self.place_cameras:
            for img, problem in chosen:
                fixed = dict(problem, focal_px=float(fused["focal_px"]))
                try:
                    poses.append(solve_problem_dict(fixed))
                except CalibrationError as err:
                    raise CalibrationError(f"Image '{img.name}' with the fused focal length: {err}") from None
        if self.place_cameras:
            for img, _problem in chosen:
                camera_apply._check_target(context.scene, img, "NEW")
        # everything is computed: now write
        for (img, problem), result in zip(chosen, results, strict=True):
            img.kanatani.result_json = json.dumps(result)
            img.kanatani.result_digest = solved_marks_digest(problem)
            img.kanatani.error = ""
        posed = [(img, pose) for (img, _problem), pose in zip(chosen, poses, strict=False)]
        for img, pose in posed:
            img.kanatani.fused_result_json = json.dumps(pose)
        if self.place_cameras:
            for img, pose in posed:
                camera_apply.apply_result(
                    context.scene,
                    img,
                    pose,
                    target="NEW",
                    sensor_width=img.kanatani.sensor_width if img.kanatani.use_sensor_width else None,
                    square_size=img.kanatani.square_size,
                    context=context,
                )
        record = dict(fused, images=[img.name for img, _ in chosen])
        context.window_manager.kanatani_fused_json = json.dumps(record)
        lo, hi = fused_interval(record)
        equation = fused_uncertainty(record)["equation"]
        self.report(
            {"INFO"},
            rpt_("Fused focal length {:.1f} px (95%: {:.1f} to {:.1f} px, {}) from {} images").format(
                fused["focal_px"], lo, hi, equation, len(chosen)
            ),
        )
        for warning in fused.get("warnings", []):
            self.report({"WARNING"}, rpt_(warning))
        return {"FINISHED"}


# The core's names of the two fused uncertainties (fuse_results' "std_source") and the paper's equations.
_EQUATIONS = {"eq20": "Eq. 20", "eq21": "Eq. 21"}


def fused_uncertainty(record):
    """The standard deviation of a fused focal length as the core chose it (nvector.fuse_results).

    Returns {"std": s (pixels), "equation": "Eq. 20" | "Eq. 21", "eq20": s20 or None, "eq21": s21 or None}:
    Eq. (20) propagates the images' own variances, Eq. (21) measures the spread of their focal lengths;
    ``std`` is the one the core reports ("focal_std_px", named by "std_source"). Raises KeyError for a record
    that does not say which (not one of fuse_results).
    """
    equation = _EQUATIONS[record["std_source"]]
    eq20, eq21 = record.get("focal_std_apriori_px"), record.get("focal_std_aposteriori_px")
    return {
        "std": float(record["focal_std_px"]),
        "equation": equation,
        "eq20": None if eq20 is None else float(eq20),
        "eq21": None if eq21 is None else float(eq21),
    }


def fused_interval(record):
    """The 95% interval (lo, hi) of a fused focal length: the core's "focal_ci95_px" (normal for Eq. 20,
    Student's t for Eq. 21). Raises KeyError / ValueError for a record without one."""
    lo, hi = record["focal_ci95_px"]
    return float(lo), float(hi)


class KANATANI_OT_relative_motion(KanataniOperator, bpy.types.Operator):
    """Camera motion between two calibrated images of the same scene (Eq. 8)"""

    bl_idname = "kanatani.relative_motion"
    bl_label = "Relative Motion"
    bl_options = {"REGISTER", "UNDO"}
    uses_image = False
    doing = "computing the relative motion"

    @classmethod
    def precondition(cls, context, image):
        if sum(1 for img in bpy.data.images if img.kanatani.result_json) < 2:
            return tip_("The relative motion needs two solved images.")
        return None

    image_name: _IMAGE_NAME
    image_a: StringProperty(name="First Image", default="", description="The first calibrated image")
    image_b: StringProperty(name="Second Image", default="", description="The second calibrated image")
    place_cameras: BoolProperty(
        name="Place Cameras", default=True, description="Set a camera for each of the two images"
    )
    use_fused: BoolProperty(
        name="Use Fused Poses",
        default=False,
        description="Use the poses re-solved with the fused focal length when available",
    )

    def run(self, context, image):
        if not self.image_a or not self.image_b:
            raise CalibrationError("Choose two calibrated images.")
        if self.image_a == self.image_b:
            raise CalibrationError("Choose two different images.")
        images = [resolve_image(context, name) for name in (self.image_a, self.image_b)]
        results = []
        for img in images:
            if self.use_fused and img.kanatani.fused_result_json:
                results.append(json.loads(img.kanatani.fused_result_json))
                continue
            try:
                results.append(current_result(img))
            except CalibrationError as err:
                raise CalibrationError(f"Image '{img.name}': {err}") from None
        try:
            motion = calibration_core().relative_motion_results(results[0], results[1])
        except CalibrationError:
            raise
        except Exception as err:
            raise CalibrationError(unexpected_message(err, "computing the motion")) from None
        if self.place_cameras:
            for img in images:
                camera_apply._check_target(context.scene, img, "NEW")
            for img, result in zip(images, results, strict=True):
                camera_apply.apply_result(
                    context.scene,
                    img,
                    result,
                    target="NEW",
                    sensor_width=img.kanatani.sensor_width if img.kanatani.use_sensor_width else None,
                    square_size=img.kanatani.square_size,
                    context=context,
                )
        wm = context.window_manager
        wm.kanatani_motion_json = json.dumps(dict(motion, image_a=images[0].name, image_b=images[1].name))
        wm.kanatani_motion_a, wm.kanatani_motion_b = images[0].name, images[1].name
        distance = motion.get("distance")
        if distance is not None:
            text = rpt_("'{}' relative to '{}': rotation {:.2f} deg, distance {:.4g}")
            text = text.format(images[1].name, images[0].name, motion["angle_deg"], distance)
        else:
            text = rpt_("'{}' relative to '{}': rotation {:.2f} deg, distance unknown (no scale)")
            text = text.format(images[1].name, images[0].name, motion["angle_deg"])
        self.report({"INFO"}, text)
        return {"FINISHED"}


classes = (
    KANATANI_OT_add_line,
    KANATANI_OT_move_endpoint,
    KANATANI_OT_remove_line,
    KANATANI_OT_add_line_set,
    KANATANI_OT_remove_line_set,
    KANATANI_OT_set_grid_point,
    KANATANI_OT_set_reference_point,
    KANATANI_OT_clear_marks,
    KANATANI_OT_solve,
    KANATANI_OT_apply_camera,
    KANATANI_OT_lens_from_movie_clip,
    KANATANI_OT_import_marks,
    KANATANI_OT_export_marks,
    KANATANI_OT_load_sample,
    KANATANI_OT_fuse_focal,
    KANATANI_OT_relative_motion,
)


register, unregister = bpy.utils.register_classes_factory(classes)
