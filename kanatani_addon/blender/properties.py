# SPDX-License-Identifier: GPL-3.0-or-later
"""The data model: marks, settings and the last result, stored on each ``bpy.types.Image``.

Everything lives in ``image.kanatani`` (a :class:`KANATANI_PG_image`), so it is saved with the .blend, follows
undo and redo, and travels with the image when it is appended into another file. Pixel coordinates follow the
project convention: origin at the top-left corner of the image, x right, y down, the centre of the top-left
pixel at (0.5, 0.5).

An image with zero users is not written to the .blend. :func:`keep_image` gives every image that carries marks
a fake user, so marking a freshly opened photo and saving never loses the work.

A line mark is two endpoints, or edge points along an image edge with the endpoints for display
(edge_marks.py reads and writes them; moving an endpoint by hand forgets them). Every mark and setting
re-solves on change through solving.py when the image's Live Solve is on (docs/design-blender.md).
"""

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)
from bpy.types import PropertyGroup

from ..ui.sets import name_for_axis
from ..ui.tool import GRID_POINT_COUNT
from .edge_marks import clear_edge_points, edge_points_current
from .live import live_solve_suspended, marks_changed, suspend_live_solve
from .problem import stored_result
from .solving import solve_image

AXIS_ITEMS = (
    ("X", "X", "The lines of this set are parallel to the scene X axis (red)"),
    ("Y", "Y", "The lines of this set are parallel to the scene Y axis (green)"),
    ("Z", "Z", "The lines of this set are parallel to the scene Z axis (blue)"),
)

MODE_ITEMS = (
    ("LINES", "Line Sets", "Two or three sets of parallel scene lines, each along a scene axis"),
    ("GRID", "Grid Board", "The nine points P1..P9 of a 3x3 square-grid board (paper, Fig. 8)"),
)

REFERENCE_ITEMS = (
    ("NONE", "None", "No reference: the camera is placed at distance 10 from the scene origin"),
    ("ORIGIN", "Origin", "Mark the image of the scene origin on the X-Y plane; the distance stays unknown"),
    (
        "SCALE",
        "Origin and Distance",
        "Mark the scene origin and a second point on the X-Y plane at a known distance from it",
    ),
)

TARGET_ITEMS = (
    ("SCENE", "Scene Camera", "Set the scene's active camera"),
    ("NEW", "New Camera", "Add a new camera for this image and make it the scene camera"),
)

_LENS_DESCRIPTION = (
    "Radial lens distortion coefficient of the {term} term: the polynomial model of OpenCV and of "
    "Blender's tracking camera (Polynomial), x_d = x (1 + k1 r\u00b2 + k2 r\u2074 + k3 r\u2076) in "
    "coordinates normalised by the focal length and centred on the principal point. 0 for all three: a "
    "pinhole photo (no distortion)"
)


def _lens_coefficient(name, term):
    """One radial coefficient of the image's lens (no hard limits: an imported value is never clamped)."""
    return FloatProperty(
        name=name,
        default=0.0,
        soft_min=-1.0,
        soft_max=1.0,
        precision=5,
        step=0.1,
        update=_live_update,
        description=_LENS_DESCRIPTION.format(term=term),
    )


def _live_update(self, context):
    """Update callback of every mark and setting: re-solve when the image asks for it."""
    marks_changed()
    if live_solve_suspended():
        return
    image = self.id_data
    if not isinstance(image, bpy.types.Image):
        return
    keep_image(image)  # the user is working on this image: it must survive saving
    settings = image.kanatani
    if not settings.live_solve:
        return
    solve_image(image)


def _principal_point_update(self, context):
    """Switching the override on starts from the image centre rather than from the corner (0, 0)."""
    image = self.id_data
    if self.use_principal_point and tuple(self.principal_point) == (0.0, 0.0) and image.size[0] > 0:
        with suspend_live_solve():
            self.principal_point = (image.size[0] / 2.0, image.size[1] / 2.0)
    _live_update(self, context)


def _known_focal_update(self, context):
    """Switching a known focal length on starts from the last estimate, if there is one."""
    if self.use_known_focal and self.result_json:
        result = stored_result(self.result_json)  # None when malformed
        focal = None
        if result is not None and result.get("focal_source") == "estimated":
            focal = float(result["focal_px"])
        if focal is not None and focal > 0.0:
            with suspend_live_solve():
                self.focal_px = focal
    _live_update(self, context)


def _mode_update(self, context):
    if self.mode == "GRID":
        ensure_grid_points(self)
    _live_update(self, context)


def _endpoint_update(self, context):
    """An endpoint moved: edge points measured with the old endpoints no longer describe the mark."""
    if len(self.edge_points) and not edge_points_current(self):
        clear_edge_points(self)
    _live_update(self, context)


def _edge_point_update(self, context):
    """An edge point written one by one (scripts; the tools write them all at once, without callbacks)."""
    marks_changed()


class KANATANI_PG_edge_point(PropertyGroup):
    """One point measured on the image edge a line follows, in pixels (top-left origin, y down)."""

    co: FloatVectorProperty(
        name="Position",
        size=2,
        subtype="XYZ",
        precision=3,
        update=_edge_point_update,
        description="Edge point in image pixels (x right, y down from the top-left)",
    )


class KANATANI_PG_line(PropertyGroup):
    """One marked line: two endpoints in image pixels (top-left origin, y down), and optionally the edge
    points it was fitted to (then the endpoints are for display and give the line's direction)."""

    p1: FloatVectorProperty(
        name="Start",
        size=2,
        subtype="XYZ",
        precision=2,
        update=_endpoint_update,
        description="First endpoint in image pixels (x right, y down from the top-left)",
    )
    p2: FloatVectorProperty(
        name="End",
        size=2,
        subtype="XYZ",
        precision=2,
        update=_endpoint_update,
        description="Second endpoint in image pixels (x right, y down from the top-left)",
    )
    exclude: BoolProperty(
        name="Exclude",
        default=False,
        update=_live_update,
        description="Leave this line out of the solve; it is still drawn and tested against its set's "
        "vanishing point",
    )
    edge_points: CollectionProperty(
        type=KANATANI_PG_edge_point,
        name="Edge Points",
        description="Points measured along the image edge; the line is their least-squares fit (Appendix A)",
    )
    edge_segment: FloatVectorProperty(
        name="Edge Endpoints",
        size=4,
        options={"HIDDEN"},
        description="The endpoints (x1, y1, x2, y2) the edge points belong to",
    )
    edge_kind: StringProperty(
        name="Edge Kind",
        default="",
        description="What the edge points were measured on ('step', 'valley', "
        "'ridge' when snapped; empty when imported)",
    )


def _axis_update(self, context):
    """A set's name follows its axis until the user renames it (ui.sets.name_for_axis)."""
    name = name_for_axis(self.name, self.axis)
    if name != self.name:
        self.name = name
    _live_update(self, context)


class KANATANI_PG_line_set(PropertyGroup):
    """Lines that are parallel in the scene, along one scene axis."""

    name: StringProperty(name="Name", default="Lines")
    axis: EnumProperty(
        name="Axis",
        items=AXIS_ITEMS,
        default="X",
        update=_axis_update,
        description="The scene axis these lines are parallel to (a name the add-on gave follows it)",
    )
    negate: BoolProperty(
        name="Flip",
        default=False,
        update=_live_update,
        description="Point the scene axis the other way along these lines",
    )
    lines: CollectionProperty(type=KANATANI_PG_line)
    active_line_index: IntProperty(name="Active Line", default=0, min=0)


class KANATANI_PG_grid_point(PropertyGroup):
    """One of the nine board points P1..P9 in image pixels."""

    co: FloatVectorProperty(
        name="Position",
        size=2,
        subtype="XYZ",
        precision=2,
        update=_live_update,
        description="Image position in pixels (x right, y down from the top-left)",
    )
    is_set: BoolProperty(
        name="Set", default=False, update=_live_update, description="The point has been marked"
    )


class KANATANI_PG_image(PropertyGroup):
    """Calibration marks, settings and the last result of one reference image."""

    mode: EnumProperty(
        name="Mode",
        items=MODE_ITEMS,
        default="LINES",
        update=_mode_update,
        description="What is marked on this image",
    )
    line_sets: CollectionProperty(type=KANATANI_PG_line_set)
    active_set_index: IntProperty(
        name="Active Set", default=0, min=0, description="New lines are added to this set"
    )
    grid_points: CollectionProperty(type=KANATANI_PG_grid_point)
    square_size: FloatProperty(
        name="Square Size",
        default=1.0,
        min=1e-6,
        soft_max=100.0,
        precision=4,
        subtype="DISTANCE",
        unit="LENGTH",
        update=_live_update,
        description="Side of one board square in scene units; sets the camera distance",
    )

    line_noise_px: FloatProperty(
        name="Line Noise",
        default=0.0,
        min=0.0,
        soft_max=10.0,
        precision=2,
        subtype="PIXEL",
        update=_live_update,
        description="RMS displacement of a marked endpoint in pixels "
        "(0: estimate it from how well the lines meet)",
    )
    use_known_focal: BoolProperty(
        name="Known Focal Length",
        default=False,
        update=_known_focal_update,
        description="The focal length is known: solve only the camera pose",
    )
    focal_px: FloatProperty(
        name="Focal Length (px)",
        default=1000.0,
        min=1e-3,
        soft_max=1e5,
        precision=2,
        subtype="PIXEL",
        update=_live_update,
        description="The known focal length in pixels",
    )

    use_principal_point: BoolProperty(
        name="Principal Point",
        default=False,
        update=_principal_point_update,
        description="Use a principal point other than the image centre",
    )
    principal_point: FloatVectorProperty(
        name="Principal Point",
        size=2,
        subtype="XYZ",
        precision=2,
        update=_live_update,
        description="Principal point in image pixels (x right, y down)",
    )
    estimate_principal_point: BoolProperty(
        name="Estimate Principal Point",
        default=False,
        update=_live_update,
        description="With three line sets: estimate the principal point from the three vanishing points",
    )

    # Known radial lens distortion: the polynomial of OpenCV and of Blender's tracking camera
    # (nvector/distortion.py). No hard limits, so that an imported value is never clamped silently.
    lens_k1: _lens_coefficient("K1", "r\u00b2")
    lens_k2: _lens_coefficient("K2", "r\u2074")
    lens_k3: _lens_coefficient("K3", "r\u2076")

    reference: EnumProperty(
        name="Reference",
        items=REFERENCE_ITEMS,
        default="NONE",
        update=_live_update,
        description="How the scene origin and scale are fixed in line-set mode",
    )
    reference_origin: FloatVectorProperty(
        name="Origin",
        size=2,
        subtype="XYZ",
        precision=2,
        update=_live_update,
        description="Image of the scene origin in pixels",
    )
    reference_origin_is_set: BoolProperty(name="Origin Set", default=False, update=_live_update)
    reference_point: FloatVectorProperty(
        name="Point",
        size=2,
        subtype="XYZ",
        precision=2,
        update=_live_update,
        description="Image of a second point on the X-Y plane in pixels",
    )
    reference_point_is_set: BoolProperty(name="Point Set", default=False, update=_live_update)
    reference_distance: FloatProperty(
        name="Distance",
        default=1.0,
        min=1e-6,
        soft_max=1000.0,
        precision=4,
        subtype="DISTANCE",
        unit="LENGTH",
        update=_live_update,
        description="Scene distance between the origin and the point",
    )

    camera_target: EnumProperty(
        name="Camera", items=TARGET_ITEMS, default="SCENE", description="Which camera Apply sets"
    )
    add_board: BoolProperty(
        name="Add Board",
        default=False,
        description="Also add the board (grid mode) or the scene axes (line sets) as an "
        "object, to check the alignment through the camera",
    )
    use_sensor_width: BoolProperty(
        name="Set Sensor Width",
        default=False,
        description="Set the camera's sensor width (otherwise the camera keeps its own)",
    )
    sensor_width: FloatProperty(
        name="Sensor Width",
        default=36.0,
        min=0.1,
        soft_max=100.0,
        precision=2,
        unit="CAMERA",
        description="Sensor width in millimetres",
    )

    include_in_fusion: BoolProperty(
        name="Use in Fusion",
        default=True,
        description="Include this image when fusing the focal length over several images",
    )

    live_solve: BoolProperty(
        name="Live Solve", default=True, update=_live_update, description="Solve again after every edit"
    )
    result_json: StringProperty(
        name="Result", default="", description="The last result as JSON (docs/problem-schema.md)"
    )
    result_digest: StringProperty(
        name="Result Digest", default="", description="Digest of the problem the result was solved from"
    )
    fused_result_json: StringProperty(
        name="Fused Result", default="", description="The pose re-solved with the fused focal length, as JSON"
    )
    error: StringProperty(name="Error", default="", description="Why the last solve failed")


def ensure_grid_points(settings):
    """Make ``settings.grid_points`` hold exactly nine points (P1..P9); returns the collection.

    Call it before writing grid points. It must not run inside a panel's draw() (Blender forbids
    writing ID data there); the tool and the operators call it.
    """
    points = settings.grid_points
    with suspend_live_solve():
        while len(points) > GRID_POINT_COUNT:
            points.remove(len(points) - 1)
        while len(points) < GRID_POINT_COUNT:
            points.add()
    return points


def keep_image(image):
    """Give an image that carries marks a fake user, so it is saved even when nothing else uses it."""
    if not image.use_fake_user:
        image.use_fake_user = True


def next_grid_point(settings):
    """Index 0..8 of the first grid point not set yet, or None when all nine are set (or none exist)."""
    points = settings.grid_points
    for index, point in enumerate(points):
        if not point.is_set:
            return index
    if len(points) < GRID_POINT_COUNT:
        return len(points)
    return None


classes = (
    KANATANI_PG_edge_point,
    KANATANI_PG_line,
    KANATANI_PG_line_set,
    KANATANI_PG_grid_point,
    KANATANI_PG_image,
)


# Transient results of the "Several images" panel: window-manager properties are not saved and can be
# recomputed with one click, so they do not belong on the scene or the images.
_WM_PROPERTIES = {
    "kanatani_fused_json": "The last fused focal length as JSON",
    "kanatani_motion_json": "The last relative motion as JSON",
    "kanatani_motion_a": "First image of the relative motion",
    "kanatani_motion_b": "Second image of the relative motion",
    "kanatani_lens_clip": "Movie Clip whose tracking camera gives the lens distortion k1, k2, k3",
}


@bpy.app.handlers.persistent
def _marks_restored(*_args):
    """Undo, redo and loading a file change the marks without an update callback."""
    marks_changed()


_HANDLERS = ("undo_post", "redo_post", "load_post")


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    bpy.types.Image.kanatani = PointerProperty(type=KANATANI_PG_image)
    for name, description in _WM_PROPERTIES.items():
        setattr(bpy.types.WindowManager, name, StringProperty(name=name, description=description, default=""))
    for name in _HANDLERS:
        handlers = getattr(bpy.app.handlers, name)
        if _marks_restored not in handlers:
            handlers.append(_marks_restored)


def unregister():
    for name in _HANDLERS:
        handlers = getattr(bpy.app.handlers, name)
        if _marks_restored in handlers:
            handlers.remove(_marks_restored)
    for name in reversed(_WM_PROPERTIES):
        delattr(bpy.types.WindowManager, name)
    del bpy.types.Image.kanatani
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
