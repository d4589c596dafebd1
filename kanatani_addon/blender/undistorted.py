# SPDX-License-Identifier: GPL-3.0-or-later
"""The undistorted copy of a photo as the camera background: Apply to Camera with a lens (operators.py).

:func:`apply_undistorted_background`: an undistorted copy of the photo (nvector/undistort_image.py, at the
photo's size and with its principal point and focal length; the original untouched) becomes the camera's
background, packed into the .blend or saved to a chosen file (``image.kanatani_lens``, lens_ops.py:
background, filepath), so the camera view matches it pixel for pixel; optionally the lens goes to a Movie
Clip's tracking camera.

Blender's tracking camera uses the same polynomial, normalised by its focal length in pixels, around its
principal point: copying sets k1, k2, k3 and also the clip camera's focal length (in the clip's pixels) and
principal point, so that the coefficients mean the same distortion (the reverse of
``kanatani.lens_from_movie_clip``).
"""

import math
import os

import bpy
import numpy as np

from ..nvector.errors import CalibrationError
from . import pixels
from .i18n import rpt_

UNDISTORTED_SUFFIX = " (undistorted)"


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


def apply_undistorted_background(image, result, camera_object, clip=None):
    """For Apply to Camera with a lens: the undistorted copy replaces the photo as the camera's background
    (and the lens goes to the Movie Clip ``clip`` when given). Returns the sentences to report."""
    from . import camera as camera_apply

    options = image.kanatani_lens
    copy = make_undistorted_image(image, result, options.background, options.filepath)
    cam = camera_object.data
    for bg in list(cam.background_images):
        if bg.source == "IMAGE" and bg.image == image:
            cam.background_images.remove(bg)
    camera_apply.set_background_image(cam, copy)
    if options.background == "PACK":
        note = rpt_(
            "The background is the undistorted photo '{}' (packed into the .blend); the photo is unchanged."
        )
        notes = [note.format(copy.name)]
    else:
        note = rpt_("The background is the undistorted photo '{}' (saved to {}); the photo is unchanged.")
        notes = [note.format(copy.name, copy.filepath_raw)]
    if clip is not None:
        copy_lens_to_clip(clip, image, result)
        notes.append(rpt_("The lens was copied to the tracking camera of '{}'.").format(clip.name))
    return notes
