# SPDX-License-Identifier: GPL-3.0-or-later
"""The operator that saves the overlay over the reference image as a PNG (the picture of ui/raster.py).

``kanatani.export_overlay_image(filepath, image_name, margin)`` reads the image's pixels, draws its marks,
the snapped lines' edge points (when the image shows them) and last result (ui.raster.compose), and writes a
PNG through a temporary Image datablock (``filepath_raw`` + ``save``, so no view transform is applied).
``margin`` pads the canvas (a fraction of the image size on each side) to show vanishing points just outside
the photo.
"""

import bpy
import numpy as np
from bpy.props import FloatProperty, StringProperty
from bpy_extras.io_utils import ExportHelper

from ..ui.raster import compose, linear_to_srgb
from ..ui.tool import marks_from_settings
from .i18n import rpt_


def image_pixels(image):
    """The pixels of a Blender image as (H, W, 3) float32, top row first, display-referred (sRGB) 0..1."""
    width, height = (int(v) for v in image.size)
    channels = int(image.channels)
    flat = np.empty(width * height * channels, dtype=np.float32)
    image.pixels.foreach_get(flat)
    px = flat.reshape(height, width, channels)[::-1]  # Blender stores the bottom row first
    if channels >= 3:
        rgb = px[..., :3]
    else:
        rgb = np.repeat(px[..., :1], 3, axis=2)
    if image.is_float:
        rgb = linear_to_srgb(rgb)  # float buffers hold linear values; the PNG wants display values
    return np.ascontiguousarray(rgb, dtype=np.float32)


def save_png(rgb, filepath, name="kanatani_overlay_export"):
    """Write (H, W, 3) float 0..1 (top row first) as an 8-bit PNG through a temporary Image datablock."""
    height, width = rgb.shape[:2]
    img = bpy.data.images.new(name, width, height, alpha=False, float_buffer=False)
    try:
        rgba = np.ones((height, width, 4), dtype=np.float32)
        rgba[..., :3] = np.clip(rgb[::-1], 0.0, 1.0)
        img.pixels.foreach_set(rgba.ravel())
        img.filepath_raw = filepath
        img.file_format = "PNG"
        img.save()
    finally:
        bpy.data.images.remove(img)


class KANATANI_OT_export_overlay_image(bpy.types.Operator, ExportHelper):
    """Save the reference image with the marks, the vanishing lines and the reprojected board as a PNG"""

    bl_idname = "kanatani.export_overlay_image"
    bl_label = "Export Overlay Image"
    bl_options = {"REGISTER"}

    # ExportHelper: the file browser warns before overwriting (check_existing) and keeps the extension
    filename_ext = ".png"

    filepath: StringProperty(
        name="File Path", subtype="FILE_PATH", default="", description="Where to write the PNG"
    )
    image_name: StringProperty(
        name="Image",
        default="",
        description="The image to export (default: the image in the Image Editor)",
    )
    margin: FloatProperty(
        name="Margin",
        default=0.0,
        min=0.0,
        max=2.0,
        description="Pad the picture by this fraction of the image size on each side, "
        "to show vanishing points just outside the photo",
    )
    filter_glob: StringProperty(default="*.png", options={"HIDDEN"})

    @classmethod
    def poll(cls, context):
        from .operators import image_unavailable, poll_image

        in_editor, image = poll_image(context)
        reason = image_unavailable(image) if in_editor else None
        if reason is not None:
            cls.poll_message_set(reason)
            return False
        return True

    def _image(self, context):
        if self.image_name:
            return bpy.data.images.get(self.image_name)
        space = getattr(context, "space_data", None)
        return getattr(space, "image", None) if getattr(space, "type", "") == "IMAGE_EDITOR" else None

    def invoke(self, context, event):
        image = self._image(context)
        if not self.filepath:
            stem = bpy.path.clean_name(image.name if image else "overlay")
            self.filepath = f"//{stem}_overlay.png" if bpy.data.filepath else f"{stem}_overlay.png"
        return ExportHelper.invoke(self, context, event)

    def execute(self, context):
        from .overlay import shown_edge_points

        image = self._image(context)
        if image is None:
            self.report(
                {"ERROR"},
                rpt_("There is no image named '{}' in this file.").format(self.image_name)
                if self.image_name
                else rpt_("No image to export; open the reference image in the Image Editor first."),
            )
            return {"CANCELLED"}
        if not self.filepath:
            self.report({"ERROR"}, rpt_("No file path given; choose where to save the PNG."))
            return {"CANCELLED"}
        width, height = (int(v) for v in image.size)
        if width <= 0 or height <= 0 or (not image.has_data and not _load(image)):
            self.report(
                {"ERROR"},
                rpt_(
                    "The image '{}' has no pixels (its file could not be loaded); "
                    "check its file path, or reload it."
                ).format(image.name),
            )
            return {"CANCELLED"}
        settings = getattr(image, "kanatani", None)
        if settings is None:
            self.report(
                {"ERROR"},
                rpt_("The Kanatani Calibration properties are not registered; enable the extension again."),
            )
            return {"CANCELLED"}
        result, stale = _stored_result(image)
        if result is None and settings.result_json:
            self.report(
                {"WARNING"},
                "The stored result of this image is damaged, so the picture shows the marks only; "
                "solve the image again.",
            )
        marks = marks_from_settings(settings, (width, height))
        edge_points, magnification = shown_edge_points(image, context)
        picture = compose(
            image_pixels(image),
            marks,
            result,
            self.margin,
            result_stale=stale,
            edge_points=edge_points,
            residual_magnification=magnification,
        )
        path = bpy.path.abspath(self.filepath)
        if not path.lower().endswith(".png"):
            path += ".png"
        try:
            save_png(picture, path)
        except (RuntimeError, OSError) as err:
            reason = str(err).strip().splitlines()[0].removeprefix("Error: ").rstrip(".")
            self.report(
                {"ERROR"},
                rpt_("Could not write {} ({}); choose a folder you can write to.").format(path, reason),
            )
            return {"CANCELLED"}
        self.report({"INFO"}, rpt_("Saved the overlay picture to {}").format(path))
        return {"FINISHED"}


def _load(image):
    """Force an image's pixels to load (reading ``pixels`` does); True when it has data afterwards."""
    try:
        _ = image.pixels[0]
    except (IndexError, RuntimeError):
        return False
    return bool(image.has_data)


def _stored_result(image):
    """(result dict or None, stale) from the image's stored result (the data model's helpers)."""
    from . import problem

    result = problem.result_from_image(image)
    stale = result is not None and not problem.result_is_current(image)
    return result, stale


classes = (KANATANI_OT_export_overlay_image,)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
