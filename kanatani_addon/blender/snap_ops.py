# SPDX-License-Identifier: GPL-3.0-or-later
"""Snap marked lines to the image edges, and find the calibration board, from Blender.

Operators (EXEC_DEFAULT-callable with arguments, like the rest of the add-on):

- ``kanatani.snap_line(image_name, set_index, line_index)``: snap one line (-1: the active set / line).
- ``kanatani.snap_all(image_name)``: Line Sets mode: every line; Grid Board mode: the six board lines through
  the nine points, whose crossings become the refined points.
- ``kanatani.detect_board(image_name, pattern, pattern_size, target)``: find the 3x3 grid board (fills the
  nine grid points) or a chessboard (fills the X and Y line sets); the user then checks the result.

The measurement is nvector/edges.py and nvector/detect.py on the image's pixels (pixels.py reads them once
per image and caches them). A snapped line keeps its marked extent: both endpoints move perpendicularly
onto the fitted line.

A snapped line becomes an edge-point line of the data model (edge_marks.set_edge_points); what else the
snap measured is kept in ``line.edge_snap`` (:class:`KANATANI_PG_line_snap`), which :func:`line_snap`
returns while the line's edge points are current (docs/design-blender.md).

Per-image settings live in ``image.kanatani_snap`` (:class:`KANATANI_PG_snap_settings`): the search band,
the edge kind and showing the edge points.

The band follows the zoom (issue 11 item 2): a snap from the Image Editor (the marking tool's snap on
release, Snap Line, Snap All) passes edges.snap_line the user's drawing precision, the preference "Snap
Precision (screen px)" times the image pixels one screen pixel covers at the editor's zoom, at least 1.5 px
(ui/snap_precision.py). It is the search band and bounds the move; a snap that would move a line farther,
or that finds two competing edges, raises SnapRefused and the drawn line is kept, with the sentence why. A
per-image Search Band the user changed from its default (6 px) still wins: that image is snapped with its
band and angle tolerance at any zoom, as before (no move bound). Without an editor (a script, the command
line) the band setting is used as well. Snap on release is a preference (preferences.py); the marking
tool then snaps through :func:`snap_after_edit`.
"""

import json
import math

import bpy
import numpy as np
from bpy.props import (
    BoolProperty,
    EnumProperty,
    FloatProperty,
    IntProperty,
    IntVectorProperty,
    StringProperty,
)
from bpy.types import PropertyGroup

from ..nvector.edges import SnapRefused
from ..nvector.errors import CalibrationError
from ..ui.snap_precision import image_px_per_screen_px, move_words, snap_all_summary, snap_precision_px
from . import pixels
from .edge_marks import line_edge_points, set_edge_points
from .i18n import rpt_, tip_
from .live import suspend_live_solve
from .operators import KanataniOperator
from .properties import KANATANI_PG_line, ensure_grid_points, keep_image, next_grid_point
from .solving import solve_image

KIND_ITEMS = (
    ("AUTO", "Automatic", "Find out whether the edge is a step, a dark line or a bright line"),
    (
        "STEP",
        "Step Edge",
        "An edge between a darker and a lighter area (also alternating, as on a chessboard)",
    ),
    ("VALLEY", "Dark Line", "A printed line darker than its surroundings"),
    ("RIDGE", "Bright Line", "A line brighter than its surroundings"),
)
PATTERN_ITEMS = (
    ("AUTO", "Automatic", "Look for a chessboard first, then for the 3x3 grid board"),
    ("GRID", "3x3 Grid Board", "The paper's board: three dark lines each way on white (Fig. 8)"),
    ("CHESSBOARD", "Chessboard", "A chessboard (for example OpenCV's 9 x 6 inner corners)"),
)
TARGET_ITEMS = (
    ("AUTO", "Automatic", "Grid board: the nine grid points; chessboard: the X and Y line sets"),
    ("LINES", "Line Sets", "Always fill the X and Y line sets with the board's lines"),
)
# Endpoints count as unchanged since the snap within this distance (pixels).
_SAME_PX = 1e-3
_EDGES_KIND = {"AUTO": "auto", "STEP": "step", "VALLEY": "valley", "RIDGE": "ridge"}
_KIND_WORDS = {"step": "step edge", "valley": "dark line", "ridge": "bright line"}


class KANATANI_PG_line_snap(PropertyGroup):
    """What a snap measured on one line (see the module docstring)."""

    is_snapped: BoolProperty(name="Snapped", default=False)
    segment: bpy.props.FloatVectorProperty(
        name="Snapped Segment", size=4, description="The endpoints the snap wrote (x1, y1, x2, y2, pixels)"
    )
    kind: StringProperty(name="Edge Kind", default="")
    rms_px: FloatProperty(
        name="Residual RMS",
        default=0.0,
        precision=3,
        subtype="PIXEL",
        description="RMS distance of the edge points from the snapped line, pixels",
    )
    eps_px: FloatProperty(
        name="Edge Noise",
        default=0.0,
        precision=3,
        subtype="PIXEL",
        description="Appendix A's epsilon: RMS 2-D displacement of one edge point, pixels",
    )
    gamma: FloatProperty(
        name="Edge Density",
        default=0.0,
        precision=3,
        description="Appendix A's gamma: independent edge points per pixel",
    )
    length_px: FloatProperty(
        name="Edge Length",
        default=0.0,
        precision=1,
        subtype="PIXEL",
        description="Appendix A's w: length covered by edge points, pixels",
    )
    width_px: FloatProperty(
        name="Line Width",
        default=0.0,
        precision=2,
        subtype="PIXEL",
        description="Width of the printed line the edge points were measured on, pixels",
    )
    point_count: IntProperty(name="Edge Points", default=0)
    move_max_px: FloatProperty(
        name="Moved",
        default=0.0,
        precision=2,
        subtype="PIXEL",
        description="How far the snap moved the drawn line: the farther endpoint's distance, pixels",
    )
    turn_deg: FloatProperty(
        name="Turned",
        default=0.0,
        precision=2,
        description="The angle between the drawn and the snapped line, degrees",
    )
    precision_px: FloatProperty(
        name="Precision",
        default=0.0,
        precision=2,
        subtype="PIXEL",
        description="The drawing precision the snap honoured (its band and largest move), image pixels",
    )
    data: StringProperty(
        name="Edge Data",
        default="",
        description='JSON: {"edge_points": [[x, y], ...], "residuals": [...], "endpoints": [4]}: the '
        "measured block means and their distances from the snapped line, pixels",
    )


class KANATANI_PG_snap_settings(PropertyGroup):
    """Per-image settings of snapping and board detection."""

    band_px: FloatProperty(
        name="Search Band",
        default=6.0,
        min=1.0,
        soft_max=50.0,
        precision=1,
        subtype="PIXEL",
        description="How far from the middle of the marked line the edge is searched, pixels. Left at 6 px, "
        "a snap from the Image Editor follows its zoom instead (the preference Snap Precision); changed, "
        "this band is used at any zoom",
    )
    # An ANGLE property stores radians (the UI shows degrees in the user's rotation unit); nvector/edges.py
    # takes degrees (_options). Files saved before 0.1.0's Blender conventions stored degrees in
    # "angle_tol_deg": migrate_angle_tolerance() converts them when a file loads.
    angle_tolerance: FloatProperty(
        name="Angle Tolerance",
        default=math.radians(2.5),
        min=0.0,
        max=math.radians(20.0),
        precision=1,
        subtype="ANGLE",
        description="How much the marked line may be turned against the edge (widens the band towards the "
        "ends)",
    )
    kind: EnumProperty(
        name="Edge Kind", items=KIND_ITEMS, default="AUTO", description="What kind of image edge to snap to"
    )
    show_edge_points: BoolProperty(
        name="Show Edge Points", default=True, description="Draw the measured edge points of snapped lines"
    )


# --- reading and writing snap data --------------------------------------------------------------------------


def _line_segment(line):
    return [float(line.p1[0]), float(line.p1[1]), float(line.p2[0]), float(line.p2[1])]


def line_snap(line):
    """The snap data of a line while it is current, else None.

    Returns a dict {"edge_points": (K, 2) measured block means, "residuals": (K,) their distances from
    the snapped line, "problem_points": (M, 2) the data model's edge points that the solve fits,
    "endpoints": [4], "kind", "rms_px", "eps_px", "gamma", "length_px", "width_px"} for a line whose
    edge points are still current (its endpoints where the snap put them).
    """
    snap = getattr(line, "edge_snap", None)
    if snap is None or not snap.is_snapped or not snap.data:
        return None
    if max(abs(a - b) for a, b in zip(_line_segment(line), snap.segment, strict=True)) > _SAME_PX:
        return None
    if line_edge_points(line) is None:  # the model dropped them (an endpoint moved, or they were cleared)
        return None
    try:
        data = json.loads(snap.data)
        points = np.asarray(data["edge_points"], dtype=float).reshape(-1, 2)
        residuals = np.asarray(data.get("residuals", np.zeros(len(points))), dtype=float).reshape(-1)
    except (ValueError, KeyError, TypeError):
        return None
    if len(points) < 3 or len(residuals) != len(points) or not np.all(np.isfinite(points)):
        return None
    return {
        "edge_points": points,
        "problem_points": np.asarray(line_edge_points(line), dtype=float),
        "residuals": residuals,
        "endpoints": list(snap.segment),
        "kind": snap.kind,
        "rms_px": snap.rms_px,
        "eps_px": snap.eps_px,
        "gamma": snap.gamma,
        "length_px": snap.length_px,
        "width_px": snap.width_px,
    }


def edge_points_for_overlay(image):
    """[(set_index, line_index, points (K, 2), residuals (K,)), ...] of the current snaps, for drawing."""
    out = []
    for s, line_set in enumerate(image.kanatani.line_sets):
        for i, line in enumerate(line_set.lines):
            snap = line_snap(line)
            if snap is not None:
                out.append((s, i, snap["edge_points"], snap["residuals"]))
    return out


def _store(line, result, endpoints=None):
    """Write a SnapResult onto a line mark: the endpoints (default: the marked ones projected onto the
    snapped line) and the measured data."""
    ends = [float(v) for v in (result.endpoints if endpoints is None else endpoints)]
    points = result.block_points()
    residuals = result.distance(points)  # from the snapped line, or the curve of a lens snap
    # The solver's points carry the accuracy floor (edges.SnapResult.problem_line); the displayed ones are
    # the measured block means.
    solver_points = np.asarray(result.problem_line()["edge_points"], dtype=float)
    set_edge_points(line, solver_points, endpoints=ends, kind=result.kind)
    snap = line.edge_snap
    snap.segment = _line_segment(line)  # as stored (float32) so that the comparison is exact
    snap.kind = result.kind
    snap.rms_px = result.rms_px
    snap.eps_px = result.eps
    snap.gamma = result.gamma
    snap.length_px = result.length
    snap.width_px = result.width_px
    snap.point_count = int(np.count_nonzero(result.inliers))
    snap.move_max_px = float(getattr(result, "move_max_px", 0.0))
    snap.turn_deg = float(getattr(result, "turn_deg", 0.0))
    snap.precision_px = float(getattr(result, "precision_px", 0.0))
    snap.data = json.dumps(
        {
            "edge_points": np.round(points, 4).tolist(),
            "residuals": np.round(residuals, 5).tolist(),
            "endpoints": [round(v, 4) for v in ends],
        },
        allow_nan=False,
    )
    snap.is_snapped = True


def clear_snap(line):
    """Forget a line's snap statistics (the data model's edge points are cleared with
    properties.clear_edge_points)."""
    snap = line.edge_snap
    snap.is_snapped = False
    snap.data = ""
    snap.point_count = 0


# --- measuring ----------------------------------------------------------------------------------------------


BAND_DEFAULT_PX = 6.0


def band_is_custom(snap_settings):
    """True when the user changed the image's Search Band from its default: it then wins over the zoom."""
    return abs(float(snap_settings.band_px) - BAND_DEFAULT_PX) > 1e-4


def _options(image, precision_px=None):
    """edges.snap_line's options for an image: with a precision (image pixels, from the editor's zoom) and
    the default band, the precision sets the band and bounds the move; else the band setting as before."""
    s = image.kanatani_snap
    kind = _EDGES_KIND[s.kind]
    if precision_px is None or band_is_custom(s):
        return {"band_px": float(s.band_px), "angle_tol_deg": angle_tolerance_deg(s), "kind": kind}
    # band_px and angle_tol_deg unset: with a precision, edges.snap_line (and lens_snap's strip) take
    # band = precision and no angle widening
    return {"precision_px": float(precision_px), "kind": kind}


def editor_precision_px(context, image, screen_px=None):
    """The snap precision (image pixels) at the zoom of the Image Editor showing ``image`` in ``context``,
    or None when there is none (then the band setting is used).

    screen_px: the user's precision in screen pixels (default: the preference "Snap Precision").
    """
    area = getattr(context, "area", None)
    if area is None or area.type != "IMAGE_EDITOR":
        return None
    space = area.spaces.active
    if getattr(space, "image", None) != image:
        return None
    region = context.region if getattr(context.region, "type", "") == "WINDOW" else None
    if region is None:  # invoked from the sidebar: the zoom is the main region's
        region = next((r for r in area.regions if r.type == "WINDOW"), None)
    if region is None:
        return None
    size = (int(image.size[0]), int(image.size[1]))
    if min(size) <= 0:
        return None
    if screen_px is None:
        from . import preferences

        screen_px = preferences.snap_precision(context)
    try:
        zoom = image_px_per_screen_px(
            lambda u, v: region.view2d.view_to_region(u, v, clip=False), size, 0.5 * size[0], 0.5 * size[1]
        )
        return snap_precision_px(zoom, screen_px)
    except ValueError:
        return None


def angle_tolerance_deg(snap_settings):
    """The snap's angle tolerance in degrees, as nvector/edges.py takes it.

    The property stores radians in single precision: rounding to 1e-5 degrees gives back the degrees the
    user typed (2.5, not 2.4999999), far below anything the tolerance decides.
    """
    return round(math.degrees(float(snap_settings.angle_tolerance)), 5)


_OLD_ANGLE_KEY = "angle_tol_deg"


def migrate_angle_tolerance(images):
    """Convert the angle tolerance of files saved before it was an ANGLE property: the degrees stored under
    "angle_tol_deg" become radians in ``angle_tolerance`` (clamped to its range), and the old key goes.
    Returns the number of images converted (linked images cannot be changed and keep theirs)."""
    converted = 0
    for image in images:
        snap = getattr(image, "kanatani_snap", None)
        if snap is None or image.library is not None:
            continue
        old = snap.get(_OLD_ANGLE_KEY)
        if old is None:
            continue
        try:
            degrees = float(old)
        except (TypeError, ValueError):
            degrees = 2.5  # not a number (a damaged file): the default
        if not math.isfinite(degrees):
            degrees = 2.5
        snap.angle_tolerance = math.radians(min(max(degrees, 0.0), 20.0))
        del snap[_OLD_ANGLE_KEY]
        converted += 1
    return converted


@bpy.app.handlers.persistent
def _migrate_on_load(*_args):
    migrate_angle_tolerance(bpy.data.images)


def _set_and_line(settings, set_index, line_index):
    sets = settings.line_sets
    s = settings.active_set_index if set_index < 0 else set_index
    if not 0 <= s < len(sets):
        if len(sets) == 0:
            raise CalibrationError("There is no line set yet; add a set and mark a line first.")
        raise CalibrationError(f"There is no line set {s + 1}; the image has {len(sets)} set(s).")
    line_set = sets[s]
    i = line_set.active_line_index if line_index < 0 else line_index
    if not 0 <= i < len(line_set.lines):
        if len(line_set.lines) == 0:
            raise CalibrationError(f"The set '{line_set.name}' has no lines to snap.")
        raise CalibrationError(
            f"There is no line {i + 1} in the set '{line_set.name}'; it has {len(line_set.lines)}."
        )
    return s, i


def snap_mark(image, set_index=-1, line_index=-1, precision_px=None):
    """Snap one line mark of an image to its edge and store the result. Returns the SnapResult.

    precision_px: the drawing precision at the editor's zoom (:func:`editor_precision_px`; None: the band
    setting). Raises CalibrationError, SnapRefused among them (the mark is then unchanged).
    """
    from .lens_ops import snap_through_lens

    settings = image.kanatani
    s, i = _set_and_line(settings, set_index, line_index)
    line = settings.line_sets[s].lines[i]
    grey = pixels.grey_pixels(image)
    result = snap_through_lens(image, grey, _line_segment(line), _options(image, precision_px))
    with suspend_live_solve():
        _store(line, result)
    keep_image(image)
    return result


def snap_after_edit(image, set_index, line_index, precision_px=None):
    """For the marking tool after a line is drawn or an endpoint released, when the "Snap on Release"
    preference is on (the tool checks it): snap the line. Never raises; returns the message to show (a
    refused snap's sentence: the line is kept as drawn).

    precision_px: the drawing precision at the zoom the line was drawn at, image pixels (None: the band).

    The caller re-solves afterwards (with live solve on) as after any edit.
    """
    try:
        result = snap_mark(image, set_index, line_index, precision_px)
    except CalibrationError as err:
        return str(err)
    except Exception as err:  # the tool must keep running whatever happens here
        return f"Snapping failed unexpectedly ({type(err).__name__}: {err}); the line is unchanged."
    return _summary(result)


def _summary(result):
    """ "Snapped to a step edge: moved 2.4 px, turned 0.3 deg; 0.12 px RMS over 180 edge points." """
    return rpt_("Snapped to a {}: {}; {:.2f} px RMS over {} edge points.").format(
        rpt_(_KIND_WORDS.get(result.kind, result.kind)),
        move_words(getattr(result, "move_max_px", 0.0), getattr(result, "turn_deg", 0.0)),
        result.rms_px,
        int(np.count_nonzero(result.inliers)),
    )


# The marking tool's hint line: tool.py sets this to a callable(image, message) when it registers (snap_ops
# does not import tool.py: tool.py imports this module).
hint_sink = None


def _show_on_hint(image, message):
    """Put a sentence on the marking tool's hint line (when the tool works on ``image``), as after a
    gesture."""
    if hint_sink is not None:
        hint_sink(image, message)


def _live(image):
    if image.kanatani.live_solve:
        solve_image(image)


# --- operators ----------------------------------------------------------------------------------------------

_IMAGE_NAME = StringProperty(
    name="Image",
    default="",
    options={"SKIP_SAVE"},
    description="Name of the image to work on (empty: the image of the active Image Editor)",
)


def _snap_pass(image, grey, todo, options):
    """Snap the (set, line) marks of `todo` (through the image's lens when it has one) and store the
    snapped ones. Returns (done, refused, failed): [(s, i, result)], [(reason, set name, line number)],
    [(set name, line number, sentence)]; the lines refused or failed are unchanged."""
    from .lens_ops import snap_through_lens

    settings = image.kanatani
    done, refused, failed = [], [], []
    for s, i in todo:
        line_set = settings.line_sets[s]
        try:
            result = snap_through_lens(image, grey, _line_segment(line_set.lines[i]), options)
        except SnapRefused as err:
            refused.append((err.reason, line_set.name, i + 1))
            continue
        except CalibrationError as err:
            failed.append((line_set.name, i + 1, str(err)))
            continue
        done.append((s, i, result))
    with suspend_live_solve():
        for s, i, result in done:
            _store(settings.line_sets[s].lines[i], result)
    return done, refused, failed


class KANATANI_OT_snap_line(KanataniOperator, bpy.types.Operator):
    """Move a marked line onto the image edge it follows, measured to a fraction of a pixel"""

    bl_idname = "kanatani.snap_line"
    bl_label = "Snap Line"
    bl_options = {"REGISTER", "UNDO"}
    doing = "snapping a line"

    @classmethod
    def precondition(cls, context, image):
        settings = image.kanatani
        if settings.mode != "LINES":
            return tip_("In Grid Board mode, Snap All refines the grid points.")
        index = settings.active_set_index
        if not 0 <= index < len(settings.line_sets):
            return tip_("There is no line to snap; mark a line first.")
        line_set = settings.line_sets[index]
        if not 0 <= line_set.active_line_index < len(line_set.lines):
            return tip_("The set '{}' has no lines to snap.").format(line_set.name)
        return None

    image_name: _IMAGE_NAME
    set_index: IntProperty(name="Set", default=-1, min=-1, description="Line set (-1: the active set)")
    line_index: IntProperty(
        name="Line", default=-1, min=-1, description="Line in the set (-1: the active line)"
    )

    def run(self, context, image):
        if image.kanatani.mode != "LINES":
            raise CalibrationError(
                "This image is in Grid Board mode; use Snap All to refine the grid points."
            )
        try:
            result = snap_mark(image, self.set_index, self.line_index, editor_precision_px(context, image))
        except SnapRefused as err:  # the line is kept as drawn; say why
            self.report({"WARNING"}, str(err))
            _show_on_hint(image, str(err))
            return {"CANCELLED"}
        _live(image)
        self.report({"INFO"}, _summary(result))
        for warning in result.warnings:
            self.report({"WARNING"}, rpt_(warning))
        return {"FINISHED"}


class KANATANI_OT_snap_all(KanataniOperator, bpy.types.Operator):
    """Snap every line to its edge (Grid Board mode: refine the nine points from the six board lines)"""

    bl_idname = "kanatani.snap_all"
    bl_label = "Snap All"
    bl_options = {"REGISTER", "UNDO"}
    doing = "snapping the lines"

    @classmethod
    def precondition(cls, context, image):
        settings = image.kanatani
        if settings.mode == "GRID":
            if next_grid_point(settings) is not None:
                return tip_("Mark all nine grid points before snapping.")
        elif not any(len(line_set.lines) for line_set in settings.line_sets):
            return tip_("There are no lines to snap; mark some lines first.")
        return None

    image_name: _IMAGE_NAME
    with_lens: BoolProperty(
        name="Estimate the Lens",
        default=False,
        options={"SKIP_SAVE"},
        description=(
            "Then estimate the lens distortion k1 from the snapped lines (Estimate from Lines) and snap "
            "every line again through that lens: snapped lines are precise enough that a photo's lens "
            "distortion, not the marks, limits the focal length when it is solved as a pinhole"
        ),
    )

    def run(self, context, image):
        settings = image.kanatani
        if settings.mode == "GRID":
            return self._grid(image)
        todo = [(s, i) for s, line_set in enumerate(settings.line_sets) for i in range(len(line_set.lines))]
        if not todo:
            raise CalibrationError("There are no lines to snap; mark some lines first.")
        grey = pixels.grey_pixels(image)
        options = _options(image, editor_precision_px(context, image))
        done, refused, failed = _snap_pass(image, grey, todo, options)
        lens_text = None
        if getattr(self, "with_lens", False) and done:
            # Snap All -> Estimate from Lines -> Snap All (bench/SNAP.md: on York Urban this, not the
            # snap, is what makes snapped lines beat the labelled ones). Each line is snapped again from
            # its snapped ends, now through the lens; a line that fails keeps its first snap.
            from .lens_ops import estimate_lens, estimate_summary

            try:
                estimate = estimate_lens(image)
            except CalibrationError as err:
                self.report({"WARNING"}, rpt_("The lens could not be estimated: {}").format(str(err)))
            else:
                lens_text = "; ".join(estimate_summary(estimate["lens_distortion"]))
                first = {(s, i) for s, i, _r in done}
                names = {(settings.line_sets[s].name, i + 1): (s, i) for s, i in todo}
                again, refused, failed = _snap_pass(image, grey, todo, options)
                kept = {(s, i) for s, i, _r in again}
                done = again + [(s, i, r) for s, i, r in done if (s, i) not in kept]
                # A line that kept its first snap is snapped, not refused.
                refused = [r for r in refused if names[(r[1], r[2])] not in first]
                failed = [f for f in failed if names[(f[0], f[1])] not in first]
        if done:
            keep_image(image)
            _live(image)
        if lens_text:
            self.report({"INFO"}, rpt_("Snapped again through the estimated lens ({}).").format(lens_text))
        rms = math.sqrt(sum(r.rms_px**2 for _s, _i, r in done) / len(done)) if done else 0.0
        if refused or failed:
            text = snap_all_summary(len(done), len(todo), refused, failed)
            self.report({"WARNING"}, text)
            _show_on_hint(image, text)
            if not done:
                return {"CANCELLED"}
        else:
            moved = max(r.move_max_px for _s, _i, r in done)
            template = rpt_("Snapped all {} lines ({:.2f} px RMS of the edge points; moved up to {:.1f} px).")
            self.report({"INFO"}, template.format(len(done), rms, moved))
        return {"FINISHED"}

    def _grid(self, image):
        from ..nvector.detect import refine_grid_points

        settings = image.kanatani
        points = ensure_grid_points(settings)
        missing = [f"P{i + 1}" for i, p in enumerate(points) if not p.is_set]
        if missing:
            raise CalibrationError(
                f"Mark all nine grid points before snapping ({', '.join(missing)} missing)."
            )
        approx = np.array([[float(p.co[0]), float(p.co[1])] for p in points])
        grey = pixels.grey_pixels(image)
        band = max(float(image.kanatani_snap.band_px), 0.01 * float(np.hypot(*grey.shape)))
        board = refine_grid_points(grey, approx, band_px=band)
        moved = float(np.max(np.hypot(*(board.points - approx).T)))
        with suspend_live_solve():
            for p, q in zip(points, board.points, strict=True):
                p.co = (float(q[0]), float(q[1]))
                p.is_set = True
        keep_image(image)
        _live(image)
        self.report(
            {"INFO"},
            rpt_(
                "Refined the nine grid points from the six snapped board lines (moved up to {:.2f} px)."
            ).format(moved),
        )
        for warning in board.warnings[:3]:
            self.report({"WARNING"}, rpt_(warning))
        return {"FINISHED"}


class KANATANI_OT_detect_board(KanataniOperator, bpy.types.Operator):
    """Find the calibration board in the image and mark it (check the result, then solve)"""

    bl_idname = "kanatani.detect_board"
    bl_label = "Detect Board"
    bl_options = {"REGISTER", "UNDO"}
    doing = "detecting the board"

    image_name: _IMAGE_NAME
    pattern: EnumProperty(
        name="Pattern", items=PATTERN_ITEMS, default="AUTO", description="Which calibration board to look for"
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
        name="Fill", items=TARGET_ITEMS, default="AUTO", description="Which marks the found board fills"
    )

    def run(self, context, image):
        from ..nvector.detect import BoardDetection, detect_board

        size = tuple(int(v) for v in self.pattern_size)
        if (size[0] == 0) != (size[1] == 0) or (size[0] and min(size) < 2):
            raise CalibrationError(
                "Give both chessboard sizes (inner corners per row and rows, e.g. 9 x 6), "
                "or 0 x 0 for any size."
            )
        grey = pixels.grey_pixels(image)
        found = detect_board(grey, self.pattern.lower(), size if size[0] else None)
        settings = image.kanatani
        with suspend_live_solve():
            if isinstance(found, BoardDetection) and self.target == "AUTO":
                points = ensure_grid_points(settings)
                for p, q in zip(points, found.points, strict=True):
                    p.co = (float(q[0]), float(q[1]))
                    p.is_set = True
                settings.mode = "GRID"
                what = "the 3x3 grid board: the nine points P1..P9 are marked"
            else:
                if isinstance(found, BoardDetection):
                    x = list(zip(found.lines[:3], found.segments[:3], strict=True))
                    y = list(zip(found.lines[3:], found.segments[3:], strict=True))
                    what = "the 3x3 grid board: its six lines fill the X and Y sets"
                else:
                    x = list(zip(found.x_lines, found.x_segments, strict=True))
                    y = list(zip(found.y_lines, found.y_segments, strict=True))
                    c, r = found.pattern_size
                    what = f"a {c} x {r} chessboard: its rows and columns fill the X and Y sets"
                _fill_set(settings, "X", x)
                _fill_set(settings, "Y", y)
                settings.mode = "LINES"
        keep_image(image)
        _live(image)
        self.report({"INFO"}, rpt_("Found {}. Check them before you rely on the result.").format(rpt_(what)))
        for warning in found.warnings[:3]:
            self.report({"WARNING"}, rpt_(warning))
        return {"FINISHED"}


def _fill_set(settings, axis, lines):
    """Replace the lines of the set on `axis` (created if missing) by snapped (SnapResult, segment) pairs."""
    line_set = next((s for s in settings.line_sets if s.axis == axis), None)
    if line_set is None:
        line_set = settings.line_sets.add()
        line_set.axis = axis
        line_set.name = f"{axis} lines"
    line_set.lines.clear()
    for result, segment in lines:
        # The detector's segment runs between the outer crossings of the snapped lines.
        _store_with_ends(line_set.lines.add(), result, segment)
    line_set.active_line_index = 0
    settings.active_set_index = list(settings.line_sets).index(line_set)


def _store_with_ends(line, result, segment):
    """Store a snap with the endpoints `segment`, projected onto the snapped line."""
    p = np.asarray(segment, dtype=float).reshape(2, 2)
    normal, c = result.line[:2], result.line[2]
    ends = p - (p @ normal + c)[:, None] * normal[None, :]
    _store(line, result, endpoints=ends.reshape(-1))


classes = (
    KANATANI_PG_line_snap,
    KANATANI_PG_snap_settings,
    KANATANI_OT_snap_line,
    KANATANI_OT_snap_all,
    KANATANI_OT_detect_board,
)


def register():
    pixels.register()
    for cls in classes:
        bpy.utils.register_class(cls)
    # Our own property groups, attached to the data model's line and to the image.
    KANATANI_PG_line.edge_snap = bpy.props.PointerProperty(type=KANATANI_PG_line_snap)
    bpy.types.Image.kanatani_snap = bpy.props.PointerProperty(type=KANATANI_PG_snap_settings)
    if _migrate_on_load not in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.append(_migrate_on_load)
    if isinstance(bpy.data, bpy.types.BlendData):  # enabled with a file open (not at startup)
        migrate_angle_tolerance(bpy.data.images)


def unregister():
    if _migrate_on_load in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(_migrate_on_load)
    del bpy.types.Image.kanatani_snap
    del KANATANI_PG_line.edge_snap
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
    pixels.unregister()
