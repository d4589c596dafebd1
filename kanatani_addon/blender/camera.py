# SPDX-License-Identifier: GPL-3.0-or-later
"""A solved result -> a Blender camera: lens, sensor fit, shift, render resolution, background image, pose.

The only place where millimetres appear. Blender maps the sensor to the image like this (the viewplane of
``BKE_camera_params_compute_viewplane``): the sensor fit picks the image dimension the sensor spans
(AUTO: the larger one), the sensor size is ``sensor_width`` for AUTO and HORIZONTAL and ``sensor_height`` for
VERTICAL, and the shift is measured in units of that same image dimension. With square pixels a focal length
of ``f`` pixels is therefore ``lens = f * sensor_size / fitted_dimension`` millimetres.

The pure functions at the top take and return plain numbers (pixels, millimetres) and are tested for every
sensor fit and orientation; :func:`apply_result` writes them into Blender. Scene unit settings are never
touched: positions are in the user's unit (grid square size or reference distance) as they are.
"""

import math

import bpy
from mathutils import Matrix

from ..nvector.errors import CalibrationError

SENSOR_FITS = ("AUTO", "HORIZONTAL", "VERTICAL")


# --- pure conversions (pixels <-> millimetres) --------------------------------------------------------------


def resolved_sensor_fit(sensor_fit, width, height):
    """'HORIZONTAL' or 'VERTICAL': the image dimension the sensor spans (AUTO: the larger, ties: width)."""
    if sensor_fit == "AUTO":
        return "HORIZONTAL" if width >= height else "VERTICAL"
    if sensor_fit not in ("HORIZONTAL", "VERTICAL"):
        raise ValueError(f"unknown sensor fit {sensor_fit!r}")
    return sensor_fit


def sensor_size_mm(sensor_fit, sensor_width, sensor_height):
    """The sensor size Blender uses: sensor_width for AUTO and HORIZONTAL, sensor_height for VERTICAL."""
    return sensor_height if sensor_fit == "VERTICAL" else sensor_width


def fitted_dimension_px(sensor_fit, width, height):
    """The image dimension (pixels) the sensor spans: width or height, per the resolved sensor fit."""
    return width if resolved_sensor_fit(sensor_fit, width, height) == "HORIZONTAL" else height


def lens_mm_from_focal_px(focal_px, width, height, sensor_width, sensor_height, sensor_fit):
    """Lens (mm) of a camera whose focal length is ``focal_px`` pixels on a ``width`` x ``height`` image."""
    return (
        focal_px
        * sensor_size_mm(sensor_fit, sensor_width, sensor_height)
        / fitted_dimension_px(sensor_fit, width, height)
    )


# Blender's hard minimum of Camera.lens (mm): a smaller value is clamped to it without a word.
LENS_MIN_MM = 1.0


def lens_clamp_note(lens_mm, sensor_fit, sensor_width, sensor_height):
    """The sentence for a solved lens below Blender's LENS_MIN_MM (the camera gets the minimum and shows a
    narrower view than the photo), with the sensor size that would fit it; "" when the lens fits."""
    if lens_mm >= LENS_MIN_MM:
        return ""
    sensor = sensor_size_mm(sensor_fit, sensor_width, sensor_height)
    need = sensor * LENS_MIN_MM / lens_mm
    return (
        f"The solved lens is {lens_mm:.3g} mm, below Blender's {LENS_MIN_MM:g} mm minimum, so the camera "
        f"gets {LENS_MIN_MM:g} mm and a narrower view than the photo; set a sensor of at least {need:.3g} mm "
        "(Camera: Sensor Width) and apply again."
    )


def applied_lens_note(obj, result):
    """:func:`lens_clamp_note` for a camera object that :func:`apply_result` has just set from ``result``."""
    focal, width, height, _ = _result_numbers(result)
    cam = obj.data
    mm = lens_mm_from_focal_px(focal, width, height, cam.sensor_width, cam.sensor_height, cam.sensor_fit)
    return lens_clamp_note(mm, cam.sensor_fit, cam.sensor_width, cam.sensor_height)


def focal_px_from_lens_mm(lens_mm, width, height, sensor_width, sensor_height, sensor_fit):
    """Focal length in pixels of a camera with ``lens_mm``; the inverse of :func:`lens_mm_from_focal_px`."""
    return (
        lens_mm
        * fitted_dimension_px(sensor_fit, width, height)
        / sensor_size_mm(sensor_fit, sensor_width, sensor_height)
    )


def shift_from_principal_point(principal_point, width, height, sensor_fit):
    """(shift_x, shift_y) that put the optical axis at ``principal_point`` (pixels, top-left origin, y down).

    Blender moves the viewplane by shift * fitted dimension with y up, so the optical axis lands at
    x = W/2 - shift_x * D and y_down = H/2 + shift_y * D.
    """
    cx, cy = principal_point
    d = fitted_dimension_px(sensor_fit, width, height)
    return (width / 2.0 - cx) / d, (cy - height / 2.0) / d


def principal_point_from_shift(shift, width, height, sensor_fit):
    """Pixels of the optical axis for a camera ``shift`` (shift_x, shift_y); inverse of the function above."""
    d = fitted_dimension_px(sensor_fit, width, height)
    return width / 2.0 - shift[0] * d, height / 2.0 + shift[1] * d


def field_of_view_deg(focal_px, width, height):
    """(horizontal, vertical, diagonal) full angles of view in degrees for a centred principal point."""

    def angle(size):
        return math.degrees(2.0 * math.atan(size / (2.0 * focal_px)))

    return angle(width), angle(height), angle(math.hypot(width, height))


def board_points_scene(square_size):
    """Scene coordinates (9, 3) of P1..P9 of the 3x3 board: P9 at the origin, P4 on +X, P2 on +Y (Fig. 8)."""
    s = float(square_size)
    grid = ((-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1), (-1, 0), (0, 0))
    return [(i * s, j * s, 0.0) for i, j in grid]


# --- writing into Blender -----------------------------------------------------------------------------------


def _matrix_from_result(result):
    try:
        rows = result["camera_matrix_world"]
        matrix = Matrix([[float(v) for v in row] for row in rows])
    except (KeyError, TypeError, ValueError):
        raise CalibrationError("The result has no camera pose; solve the image again.") from None
    finite = all(math.isfinite(v) for row in matrix for v in row)
    if len(matrix.row) != 4 or len(matrix.col) != 4 or not finite:
        raise CalibrationError("The result's camera pose is not a finite 4x4 matrix; solve the image again.")
    return matrix


def _result_numbers(result):
    try:
        focal = float(result["focal_px"])
        width, height = (int(v) for v in result["image_size"])
        cx, cy = (float(v) for v in result.get("principal_point") or (width / 2.0, height / 2.0))
    except (KeyError, TypeError, ValueError):
        raise CalibrationError("The result is incomplete; solve the image again.") from None
    if not (
        math.isfinite(focal)
        and focal > 0.0
        and width > 0
        and height > 0
        and math.isfinite(cx)
        and math.isfinite(cy)
    ):
        raise CalibrationError("The result has no usable focal length; solve the image again.")
    return focal, width, height, (cx, cy)


def image_camera_name(image):
    """Name of the camera object that belongs to one image ('NEW' target, fusion and motion cameras)."""
    return f"{image.name} Camera"


def find_target_camera(scene, image, target):
    """The camera object Apply would set, or None when it does not exist yet ('NEW' creates it)."""
    if target == "SCENE":
        return scene.camera
    obj = bpy.data.objects.get(image_camera_name(image))
    return obj if obj is not None and obj.type == "CAMERA" else None


def _check_target(scene, image, target):
    """Raise CalibrationError when the target camera cannot be used; nothing is changed."""
    if target not in ("SCENE", "NEW"):
        raise CalibrationError(f"Unknown camera target {target!r}; use 'SCENE' or 'NEW'.")
    if target == "SCENE":
        obj = scene.camera
        if obj is None:
            raise CalibrationError(
                "The scene has no camera; add a camera (Add > Camera) or apply to a new camera."
            )
        if obj.type != "CAMERA":
            raise CalibrationError(
                f"The scene camera '{obj.name}' is not a camera object; set a camera as the scene camera "
                "or apply to a new camera."
            )
        if obj.library is not None or obj.data.library is not None:
            raise CalibrationError(
                f"The scene camera '{obj.name}' is linked from another file and cannot be changed; make it "
                "local first or apply to a new camera."
            )
    else:
        name = image_camera_name(image)
        obj = bpy.data.objects.get(name)
        if obj is not None and obj.type != "CAMERA":
            raise CalibrationError(
                f"An object named '{name}' exists and is not a camera; rename it or apply to the scene "
                "camera."
            )


def target_collection(scene, context=None):
    """The collection new objects go to: the active collection of ``context`` (``context.collection``, where
    Add > Camera puts them), else the scene's own collection (no context, or one that cannot take objects:
    linked from a library, or of another scene)."""
    collection = getattr(context, "collection", None) if context is not None else None
    if collection is None or collection.library is not None or getattr(context, "scene", None) != scene:
        return scene.collection
    return collection


def _select_only(context, obj):
    """Make ``obj`` the only selected and the active object, as bpy_extras.object_utils.object_data_add does
    for a new object (when it is in the context's view layer)."""
    view_layer = getattr(context, "view_layer", None) if context is not None else None
    if view_layer is None:
        return
    for other in view_layer.objects:
        other.select_set(False)
    try:
        obj.select_set(True, view_layer=view_layer)
    except RuntimeError:
        return  # its collection is excluded from the view layer: nothing to select
    view_layer.objects.active = obj


def _new_object(scene, name, data, context=None):
    """A new object in the active collection, selected and active (object_data_add's behaviour)."""
    obj = bpy.data.objects.new(name, data)
    target_collection(scene, context).objects.link(obj)
    _select_only(context, obj)
    return obj


def _new_camera(scene, name, context=None):
    return _new_object(scene, name, bpy.data.cameras.new(name), context)


def _link_to_scene(scene, obj, context=None):
    if scene.objects.get(obj.name) is None:
        target_collection(scene, context).objects.link(obj)


def set_background_image(camera_data, image):
    """Show ``image`` behind the camera view, filling the camera frame exactly (frame method STRETCH).

    The render resolution equals the image size, so the frame and the image have the same aspect and
    STRETCH is an exact fit; an existing background entry of the same image is reused.
    """
    entry = None
    for bg in camera_data.background_images:
        if bg.source == "IMAGE" and bg.image == image:
            entry = bg
            break
    if entry is None:
        entry = camera_data.background_images.new()
    entry.source = "IMAGE"
    entry.image = image
    entry.alpha = 1.0
    entry.frame_method = "STRETCH"
    entry.display_depth = "BACK"
    entry.offset = (0.0, 0.0)
    entry.rotation = 0.0
    entry.scale = 1.0
    entry.use_flip_x = False
    entry.use_flip_y = False
    entry.show_background_image = True
    entry.show_expanded = False
    camera_data.show_background_images = True
    return entry


def board_object(scene, image, result, square_size, context=None):
    """Add or update an object that shows the calibration target at its scene position.

    Grid mode: a mesh of the 3x3 board points (vertex i = P(i+1), four faces). Line sets: an Empty with
    arrows along the scene axes at the origin, sized to a tenth of the camera distance.
    """
    name = f"{image.name} Board"
    obj = bpy.data.objects.get(name)
    new = None
    if result.get("mode") == "grid":
        points = board_points_scene(square_size)
        # faces of the 2x2 squares, counter-clockwise seen from +Z (the camera side)
        faces = ((7, 8, 1, 0), (8, 3, 2, 1), (6, 5, 8, 7), (5, 4, 3, 8))
        mesh = bpy.data.meshes.new(name)
        mesh.from_pydata(points, [], faces)
        mesh.update()
        if obj is not None and obj.type == "MESH":
            old = obj.data
            obj.data = mesh
            if old.users == 0:
                bpy.data.meshes.remove(old)
        else:
            if obj is not None:
                obj.name = name + ".old"
            obj = new = _new_object(scene, name, mesh, context)
        obj.display_type = "WIRE"
        obj.show_in_front = True
    else:
        if obj is None or obj.type != "EMPTY":
            if obj is not None:
                obj.name = name + ".old"
            obj = new = _new_object(scene, name, None, context)
        obj.empty_display_type = "ARROWS"
        distance = result.get("camera_distance")
        if not distance:
            distance = Matrix(result["camera_matrix_world"]).translation.length
        obj.empty_display_size = max(float(distance) / 10.0, 1e-6)
    obj.matrix_world = Matrix.Identity(4)
    if new is None:
        _link_to_scene(scene, obj, context)
    return obj


def apply_result(
    scene, image, result, target="SCENE", add_board=False, sensor_width=None, square_size=1.0, context=None
):
    """Set a camera from a result dict (docs/problem-schema.md); returns the camera object.

    target: 'SCENE' (the scene's camera; it must exist) or 'NEW' (this image's own camera, created the first
    time). sensor_width (mm) replaces the camera's sensor width when given; otherwise the camera keeps its
    sensor and sensor fit and the lens is computed for them. Sets lens (mm), shift, perspective type, render
    resolution (image size, 100%, square pixels), the background image, matrix_world and scene.camera.
    Everything is checked before anything changes; raises CalibrationError for unusable input. New objects
    (the image's camera, the board) go to the active collection of ``context`` when given, selected and
    active, as Add > Camera does; without a context, to the scene's collection.
    """
    focal, width, height, principal_point = _result_numbers(result)
    matrix = _matrix_from_result(result)
    if image is not None and tuple(int(v) for v in image.size) != (width, height):
        raise CalibrationError(
            f"The result is for a {width}x{height} image but '{image.name}' is "
            f"{image.size[0]}x{image.size[1]}; solve the image again."
        )
    if sensor_width is not None and not (math.isfinite(sensor_width) and sensor_width > 0.0):
        raise CalibrationError("The sensor width must be a positive number of millimetres.")
    _check_target(scene, image, target)

    obj = scene.camera if target == "SCENE" else find_target_camera(scene, image, target)
    if obj is None:
        obj = _new_camera(scene, image_camera_name(image), context)
    _link_to_scene(scene, obj, context)
    cam = obj.data
    cam.type = "PERSP"
    if sensor_width is not None:
        cam.sensor_width = sensor_width
    cam.lens_unit = "MILLIMETERS"
    cam.lens = lens_mm_from_focal_px(
        focal, width, height, cam.sensor_width, cam.sensor_height, cam.sensor_fit
    )
    cam.shift_x, cam.shift_y = shift_from_principal_point(principal_point, width, height, cam.sensor_fit)

    render = scene.render
    render.resolution_x = width
    render.resolution_y = height
    render.resolution_percentage = 100
    render.pixel_aspect_x = 1.0
    render.pixel_aspect_y = 1.0

    if image is not None:
        set_background_image(cam, image)

    obj.matrix_world = matrix
    # keep the scene origin between the clipping planes (clipping is not a unit setting)
    distance = matrix.translation.length
    if distance > 0.0:
        if cam.clip_end < 10.0 * distance:
            cam.clip_end = 10.0 * distance
        if cam.clip_start > 0.1 * distance:
            cam.clip_start = 0.01 * distance
    scene.camera = obj
    if add_board:
        board_object(scene, image, result, square_size, context)
    return obj
