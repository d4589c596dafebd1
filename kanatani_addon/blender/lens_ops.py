# SPDX-License-Identifier: GPL-3.0-or-later
"""The lens from the photo's own lines, and a camera background that matches the solved camera exactly.

Operators (EXEC_DEFAULT-callable with arguments, like the rest of the add-on):

- ``kanatani.estimate_lens(image_name, estimate_k2)``: solve the marks with ``"lens_distortion":
  {"estimate": ["k1"]}`` (or ``["k1", "k2"]``; nvector/lens_estimate.py) and store the estimate as the
  image's lens (Lens Distortion panel: k1, k2; k3 = 0). The estimate's result (its f and pose uncertainties
  include the lens's share) becomes the image's result; the estimate itself (k1 +/- sd, significance) is kept
  in ``image.kanatani_lens.estimate_json`` for the panel while the lens is unchanged.
- :func:`apply_undistorted_background`, called by Apply to Camera (operators.py) when the result has a lens:
  an undistorted copy of the photo (nvector/undistort_image.py, at the photo's size, the original untouched)
  becomes the camera's background, packed into the .blend or saved to a chosen file
  (``image.kanatani_lens``: background, filepath); optionally the lens goes to a Movie Clip's tracking
  camera (copy_to_clip, clip_name).

Blender's tracking camera uses the same polynomial, normalised by its focal length in pixels, around its
principal point: copying sets k1, k2, k3 and also the clip camera's focal length (in the clip's pixels) and
principal point, so that the coefficients mean the same distortion (the reverse of
``kanatani.lens_from_movie_clip``).
"""

import json
import math
import os

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, PointerProperty, StringProperty
from bpy.types import PropertyGroup

from ..nvector.errors import CalibrationError
from . import pixels
from .operators import KanataniOperator, movie_clip
from .problem import lens_coefficients, problem_from_image, solved_marks_digest
from .properties import keep_image
from .solving import solve_problem_dict

BACKGROUND_ITEMS = (
    ("PACK", "Pack into .blend", "Keep the undistorted copy of the photo inside the .blend file"),
    ("SAVE", "Save to File", "Save the undistorted copy to the chosen file and use that file"),
)
UNDISTORTED_SUFFIX = " (undistorted)"


class KANATANI_PG_lens_settings(PropertyGroup):
    """Per-image settings of the lens estimate and the undistorted background."""

    estimate_k2: BoolProperty(
        name="Also k2",
        default=False,
        description="Estimate k2 too (needs long lines with edge points near the image border)",
    )
    estimate_json: StringProperty(
        name="Lens Estimate",
        default="",
        description='JSON: the result\'s "lens_distortion" of the last estimate (k1, k1_std, ...)',
    )
    background: EnumProperty(name="Undistorted Photo", items=BACKGROUND_ITEMS, default="PACK")
    filepath: StringProperty(
        name="File",
        default="",
        subtype="FILE_PATH",
        description="Where the undistorted copy is saved (empty: next to the photo, or in the .blend's "
        "folder, with ' (undistorted)' added to the name)",
    )
    copy_to_clip: BoolProperty(
        name="Copy Lens to Movie Clip",
        default=False,
        description="Also set the lens (Polynomial model), focal length and principal point of a Movie "
        "Clip's tracking camera",
    )
    clip_name: StringProperty(
        name="Movie Clip",
        default="",
        description="The Movie Clip whose tracking camera gets the lens (empty: the only clip of the file)",
    )


# --- the estimate -----------------------------------------------------------------------------------------


def estimate_summary(lens):
    """ "k1 = -0.118 ± 0.004 (significant)" lines of an estimated "lens_distortion" dict, or [] if none."""
    if not isinstance(lens, dict) or lens.get("source") != "estimated":
        return []
    out = []
    for name in lens.get("estimated") or ():
        try:
            k, sd = float(lens[name]), float(lens[f"{name}_std"])
        except (KeyError, TypeError, ValueError):
            continue
        if not (math.isfinite(k) and math.isfinite(sd)):
            continue
        significant = bool(lens.get(f"{name}_significant"))
        word = "significant" if significant else "not significant"
        out.append(f"{name} = {k:.3f} \u00b1 {sd:.3f} ({word})")
    return out


def stored_estimate(image):
    """The last estimate's "lens_distortion" dict while the image's lens is still that estimate, else None."""
    settings = getattr(image, "kanatani_lens", None)
    if settings is None or not settings.estimate_json:
        return None
    try:
        lens = json.loads(settings.estimate_json)
    except ValueError:
        return None
    mine = image.kanatani
    now = np.float32([mine.lens_k1, mine.lens_k2, mine.lens_k3])
    then = np.float32([lens.get("k1", 0.0), lens.get("k2", 0.0), lens.get("k3", 0.0)])
    return lens if np.array_equal(now, then) else None


def estimate_lens(image, estimate_k2=False):
    """Estimate the image's lens from its marks and store it (module docstring); returns the result.

    Raises CalibrationError (the image's marks, lens and result are then unchanged).
    """
    settings = image.kanatani
    problem = problem_from_image(image)
    problem["lens_distortion"] = {"estimate": ["k1", "k2"] if estimate_k2 else ["k1"]}
    result = solve_problem_dict(problem)
    lens = result.get("lens_distortion")
    if not isinstance(lens, dict) or lens.get("source") != "estimated":
        raise CalibrationError(
            "The solver did not estimate the lens; this installation's calibration core is too old."
        )
    settings.lens_k1 = float(lens["k1"])
    settings.lens_k2 = float(lens.get("k2", 0.0)) if estimate_k2 else 0.0
    settings.lens_k3 = 0.0
    stored = lens_coefficients(settings) or (0.0, 0.0, 0.0)
    image.kanatani_lens.estimate_json = json.dumps(
        {**lens, "k1": stored[0], "k2": stored[1], "k3": stored[2]}, allow_nan=False
    )
    # The estimate's result is the result of the marks with the estimated (now the image's) lens; it keeps
    # the lens's share in the uncertainties, so it is stored as current until the marks change.
    settings.result_json = json.dumps(result, allow_nan=False)
    settings.result_digest = solved_marks_digest(problem_from_image(image))
    settings.error = ""
    keep_image(image)
    return result


class KANATANI_OT_estimate_lens(KanataniOperator, bpy.types.Operator):
    """Estimate the radial lens distortion k1 (and k2) from the marked lines (their bend and their
    agreement with the vanishing points) and use it as the lens of this image"""

    bl_idname = "kanatani.estimate_lens"
    bl_label = "Estimate from Lines"
    bl_options = {"REGISTER", "UNDO"}
    need_pixels = False
    doing = "estimating the lens distortion"

    image_name: StringProperty(
        name="Image",
        default="",
        options={"SKIP_SAVE"},
        description="Name of the image to work on (empty: the image of the active Image Editor)",
    )
    estimate_k2: BoolProperty(name="Also k2", default=False, description="Estimate k2 as well as k1")

    def run(self, context, image):
        result = estimate_lens(image, self.estimate_k2)
        lens = result["lens_distortion"]
        f = float(result["focal_px"])
        self.report({"INFO"}, "; ".join(estimate_summary(lens)) + f"; focal length {f:.1f} px")
        if not lens.get("k1_significant"):
            self.report(
                {"WARNING"},
                "The lines do not show a lens distortion that differs from none; k1 is kept as estimated, "
                "but a pinhole camera (k1 = 0) fits them as well.",
            )
        for warning in result.get("warnings", []):
            self.report({"WARNING"}, warning)
        return {"FINISHED"}


# --- the undistorted background ---------------------------------------------------------------------------


def distortion_centre(image):
    """(cx, cy) pixels: the centre of distortion, the image's given principal point or its centre (the lens
    stays centred there also when the principal point is estimated; docs/problem-schema.md)."""
    settings = image.kanatani
    width, height = (int(v) for v in image.size)
    if settings.use_principal_point:
        return float(settings.principal_point[0]), float(settings.principal_point[1])
    return width / 2.0, height / 2.0


def result_lens(result):
    """(k1, k2, k3) of a result's "lens_distortion", or None for a pinhole result."""
    lens = result.get("lens_distortion")
    if not isinstance(lens, dict):
        return None
    try:
        k = tuple(float(lens.get(n, 0.0)) for n in ("k1", "k2", "k3"))
    except (TypeError, ValueError):
        return None
    return k if any(k) and all(math.isfinite(v) for v in k) else None


def undistorted_pixels(image, result):
    """(H, W, 4) float32 RGBA, row 0 at the top: the undistorted copy of the image's photo for a result."""
    from ..nvector.undistort_image import undistort_image

    k = result_lens(result)
    if k is None:
        raise CalibrationError("The result has no lens distortion; the photo itself matches the camera.")
    rgba = pixels.read_pixels(image)
    if rgba.shape[2] != 4:
        grey = rgba[..., :1] if rgba.shape[2] < 3 else None
        colour = np.repeat(grey, 3, axis=2) if grey is not None else rgba[..., :3]
        rgba = np.concatenate([colour, np.ones(rgba.shape[:2] + (1,), np.float32)], axis=2)
    return undistort_image(rgba, distortion_centre(image), float(result["focal_px"]), k)


def _default_path(image):
    source = bpy.path.abspath(image.filepath) if image.filepath else ""
    folder = os.path.dirname(source) if source else bpy.path.abspath("//")
    if not folder or folder == "//":
        raise CalibrationError(
            "Choose a file for the undistorted photo (the photo has no file and the .blend is not saved)."
        )
    stem = os.path.splitext(os.path.basename(source))[0] if source else image.name
    return os.path.join(folder, f"{stem}{UNDISTORTED_SUFFIX}.png")


def make_undistorted_image(image, result, background="PACK", filepath=""):
    """The undistorted copy of ``image`` as a Blender image (created or updated); returns it.

    background: 'PACK' (packed into the .blend) or 'SAVE' (written to ``filepath``, default next to the
    photo; PNG, or OpenEXR for a float image). The copy has the photo's size, colour space and kind
    (byte or float); the photo is not changed. Raises CalibrationError.
    """
    width, height = (int(v) for v in image.size)
    rgba = undistorted_pixels(image, result)
    name = image.name + UNDISTORTED_SUFFIX
    is_float = bool(image.is_float)
    copy = bpy.data.images.new(name + ".new", width, height, alpha=True, float_buffer=is_float)
    old = bpy.data.images.get(name)
    if old is not None:
        # a fresh datablock each time (packed or saved, its kind may change); the cameras that showed the
        # previous copy show this one
        old.user_remap(copy)
        bpy.data.images.remove(old)
    copy.name = name
    try:
        copy.colorspace_settings.name = image.colorspace_settings.name
    except TypeError:
        pass  # a colour space this build does not know: keep the default
    copy.alpha_mode = "STRAIGHT"
    copy.pixels.foreach_set(np.ascontiguousarray(rgba[::-1]).reshape(-1))
    copy.update()
    if background == "SAVE":
        path = bpy.path.abspath(filepath) if filepath else _default_path(image)
        ext = ".exr" if is_float else ".png"
        if not path.lower().endswith(ext):
            path = os.path.splitext(path)[0] + ext
        copy.file_format = "OPEN_EXR" if is_float else "PNG"
        copy.filepath_raw = path
        try:
            copy.save()
        except RuntimeError as err:
            raise CalibrationError(f"Could not save the undistorted photo to '{path}': {err}.") from None
    else:
        copy.file_format = "OPEN_EXR" if is_float else "PNG"
        copy.pack()
    copy.use_fake_user = True
    return copy


def copy_lens_to_clip(clip, image, result):
    """Set a Movie Clip's tracking camera to the result's lens: Polynomial model, k1, k2, k3, the focal
    length and principal point in the clip's pixels (the coefficients are normalised by them)."""
    k = result_lens(result)
    if k is None:
        raise CalibrationError("The result has no lens distortion to copy to the Movie Clip.")
    width, height = (int(v) for v in image.size)
    clip_w, clip_h = (int(v) for v in clip.size)
    scale = clip_w / width if clip_w > 0 else 1.0
    if clip_w > 0 and clip_h > 0 and abs(clip_w / clip_h - width / height) > 1e-3 * width / height:
        raise CalibrationError(
            f"The Movie Clip '{clip.name}' is {clip_w}x{clip_h} but the photo is {width}x{height}; the "
            "lens can only be copied to a clip of the same shape."
        )
    camera = clip.tracking.camera
    camera.distortion_model = "POLYNOMIAL"
    camera.k1, camera.k2, camera.k3 = k
    camera.focal_length_pixels = float(result["focal_px"]) * scale
    cx, cy = distortion_centre(image)
    if hasattr(camera, "principal_point_pixels"):
        # pixels from the clip's bottom-left corner
        camera.principal_point_pixels = (cx * scale, (height - cy) * scale)
    else:
        camera.principal_point = (2.0 * cx / width - 1.0, 1.0 - 2.0 * cy / height)


def apply_undistorted_background(image, result, camera_object):
    """For Apply to Camera with a lens: the undistorted copy replaces the photo as the camera's background
    (and the lens goes to a Movie Clip when asked). Returns the sentences to report."""
    from . import camera as camera_apply

    options = image.kanatani_lens
    copy = make_undistorted_image(image, result, options.background, options.filepath)
    cam = camera_object.data
    for bg in list(cam.background_images):
        if bg.source == "IMAGE" and bg.image == image:
            cam.background_images.remove(bg)
    camera_apply.set_background_image(cam, copy)
    where = "packed into the .blend" if options.background == "PACK" else f"saved to {copy.filepath_raw}"
    notes = [f"The background is the undistorted photo '{copy.name}' ({where}); the photo is unchanged."]
    if options.copy_to_clip:
        clip = movie_clip(options.clip_name)
        copy_lens_to_clip(clip, image, result)
        notes.append(f"The lens was copied to the tracking camera of '{clip.name}'.")
    return notes


# --- snapping through the lens (snap_ops.py) --------------------------------------------------------------


def snap_focal_px(image):
    """The focal length (pixels) the lens is normalised by when snapping: the known one, else the last
    result's (a stale one is close enough: the strip only has to follow the curve within the band), else
    max(W, H) (a normal lens; the next snap after a solve uses the solved f)."""
    settings = image.kanatani
    if settings.use_known_focal and settings.focal_px > 0:
        return float(settings.focal_px)
    if settings.result_json:
        try:
            f = float(json.loads(settings.result_json)["focal_px"])
            if math.isfinite(f) and f > 0:
                return f
        except (ValueError, KeyError, TypeError):
            pass
    return float(max(int(v) for v in image.size))


def snap_through_lens(image, grey, segment, options):
    """edges.snap_line of a mark, or, when the image has a lens, lens_snap.snap_line_lens (the edge that is
    straight in the undistorted image) with the image's centre of distortion and :func:`snap_focal_px`."""
    lens = lens_coefficients(image.kanatani)
    if lens is None:
        from ..nvector.edges import snap_line

        return snap_line(grey, segment, **options)
    from ..nvector.lens_snap import snap_line_lens

    return snap_line_lens(grey, segment, distortion_centre(image), snap_focal_px(image), lens, **options)


# --- panel parts (panels.py draws them) --------------------------------------------------------------------


def draw_lens_estimate(layout, image):
    """The Lens Distortion panel's "Estimate from Lines" row and the last estimate's k1 +/- sd line."""
    options = image.kanatani_lens
    row = layout.row(align=True)
    op = row.operator("kanatani.estimate_lens", text="Estimate from Lines", icon="LINCURVE")
    op.image_name = image.name
    op.estimate_k2 = options.estimate_k2
    row.prop(options, "estimate_k2", text="k2", toggle=True)
    lens = stored_estimate(image)
    if lens is not None:
        col = layout.column(align=True)
        for name_line in estimate_summary(lens):
            significant = "not significant" not in name_line
            col.label(text=name_line, icon="CHECKMARK" if significant else "INFO")


def draw_background_options(layout, image):
    """The Camera panel's choices for the undistorted background, shown when the image has a lens."""
    if lens_coefficients(image.kanatani) is None:
        return
    options = image.kanatani_lens
    col = layout.column(align=True)
    col.label(text="Background: the undistorted photo", icon="IMAGE_BACKGROUND")
    col.prop(options, "background", text="")
    if options.background == "SAVE":
        col.prop(options, "filepath", text="")
    row = layout.row(align=True)
    row.prop(options, "copy_to_clip", text="")
    sub = row.row(align=True)
    sub.active = options.copy_to_clip
    if len(bpy.data.movieclips):
        sub.prop_search(options, "clip_name", bpy.data, "movieclips", text="Movie Clip")
    else:
        sub.label(text="Copy Lens to Movie Clip")


classes = (KANATANI_PG_lens_settings, KANATANI_OT_estimate_lens)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    bpy.types.Image.kanatani_lens = PointerProperty(type=KANATANI_PG_lens_settings)


def unregister():
    del bpy.types.Image.kanatani_lens
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
