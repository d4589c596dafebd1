# SPDX-License-Identifier: GPL-3.0-or-later
"""The lens from the photo's own lines, and a camera background that matches the solved camera exactly.

Operators (EXEC_DEFAULT-callable with arguments, like the rest of the add-on):

- ``kanatani.estimate_lens(image_name, estimate_k2)``: solve the marks with ``"lens_distortion":
  {"estimate": ["k1"]}`` (or ``["k1", "k2"]``; nvector/lens_estimate.py) and store the estimate as the
  image's lens (Lens Distortion panel: k1, k2; k3 = 0). The estimate's result (its f and pose uncertainties
  include the lens's share) becomes the image's result; the estimate itself (k1 +/- sd, significance) is kept
  in ``image.kanatani_lens.estimate_json`` for the panel while the lens is unchanged.
- ``image.kanatani_lens`` (:class:`KANATANI_PG_lens_settings`): the estimate options and the last
  estimate, and the choices of the undistorted background that Apply to Camera makes with a lens
  (undistorted.py: packed or saved, the copy to a Movie Clip).
- :func:`snap_through_lens`: the snap operators' measurement (snap_ops.py), through the lens when the image
  has one (nvector/lens_snap.py).
"""

import json
import math

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, PointerProperty, StringProperty
from bpy.types import PropertyGroup

from ..nvector.errors import CalibrationError
from .i18n import iface_, rpt_, tip_
from .operators import KanataniOperator, has_marks
from .problem import lens_coefficients, problem_from_image, solved_marks_digest
from .properties import keep_image
from .solving import solve_problem_dict
from .undistorted import distortion_centre

BACKGROUND_ITEMS = (
    ("PACK", "Pack into .blend", "Keep the undistorted copy of the photo inside the .blend file"),
    ("SAVE", "Save to File", "Save the undistorted copy to the chosen file and use that file"),
)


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
    background: EnumProperty(
        name="Undistorted Photo",
        items=BACKGROUND_ITEMS,
        default="PACK",
        description="Where Apply to Camera keeps the undistorted copy of the photo it uses as the background",
    )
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


def estimate_rows(lens):
    """[(text, significant), ...]: "k1 = -0.118 ± 0.004 (significant)" per coefficient of an estimated
    "lens_distortion" dict, or [] when it is no estimate."""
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
        if lens.get(f"{name}_significant"):
            out.append((iface_("{} = {:.3f} \u00b1 {:.3f} (significant)").format(name, k, sd), True))
        else:
            out.append((iface_("{} = {:.3f} \u00b1 {:.3f} (not significant)").format(name, k, sd), False))
    return out


def estimate_summary(lens):
    """The texts of :func:`estimate_rows`."""
    return [text for text, _significant in estimate_rows(lens)]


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

    @classmethod
    def precondition(cls, context, image):
        if not has_marks(image.kanatani):
            return tip_("Mark lines (or the grid points) first.")
        return None

    def run(self, context, image):
        result = estimate_lens(image, self.estimate_k2)
        lens = result["lens_distortion"]
        f = float(result["focal_px"])
        self.report({"INFO"}, rpt_("{}; focal length {:.1f} px").format("; ".join(estimate_summary(lens)), f))
        if not lens.get("k1_significant"):
            self.report(
                {"WARNING"},
                rpt_(
                    "The lines do not show a lens distortion that differs from none; k1 is kept as "
                    "estimated, but a pinhole camera (k1 = 0) fits them as well."
                ),
            )
        for warning in result.get("warnings", []):
            self.report({"WARNING"}, rpt_(warning))
        return {"FINISHED"}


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
    if image.kanatani.mode == "LINES":
        # Snapped lines are precise enough that the lens, not the marks, limits a pinhole solve: snap,
        # estimate the lens from the snapped lines and snap again through it, in one step (bench/SNAP.md).
        op = layout.operator("kanatani.snap_all", text="Snap All, Estimate, Snap Again", icon="SNAP_ON")
        op.image_name = image.name
        op.with_lens = True
    lens = stored_estimate(image)
    if lens is not None:
        col = layout.column(align=True)
        for text, significant in estimate_rows(lens):
            col.label(text=text, icon="CHECKMARK" if significant else "INFO", translate=False)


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
