# SPDX-License-Identifier: GPL-3.0-or-later
"""Find the line sets in the photo from Blender: "Detect Lines" and the ``detect`` command of Blender.

- ``kanatani.detect_lines(image_name)``: nvector's line-set detection (segments.py, then line_sets.py) on
  the image's pixels (pixels.py), with the image's known principal point and focal length when given. The
  detected problem goes through the marks import (problem.py: parse_problem_marks, write_marks), so the
  lines are ordinary editable edge-point lines; it replaces the image's line sets (after a confirmation
  when there are any) and keeps everything else the user set (grid points, origin and scale, noise level,
  a known lens; a lens the detection found is taken only when the image has none). One undo step; the
  image is solved afterwards when Live Solve is on. Progress shows in the window (three steps: segments,
  sets, solve) and the time is reported when it took more than half a second.
- ``image.kanatani_detection`` (:class:`KANATANI_PG_detection`): the last detection's summary and its
  rejected segments, drawn by the overlay when "Show Rejected Segments" is on (ui/overlay.py
  rejected_segments).
- :func:`blender_gray`: the image reader of ``blender -b -c kanatani_calibration detect PHOTO -o ...``
  (cli.py), for any format Blender reads.
"""

import json
import os
import time

import bpy
import numpy as np
from bpy.props import BoolProperty, PointerProperty, StringProperty
from bpy.types import PropertyGroup

from ..nvector.errors import CalibrationError
from . import pixels
from .i18n import rpt_
from .operators import KanataniOperator, resolve_image
from .problem import image_size, parse_problem_marks, write_marks
from .properties import ensure_grid_points, keep_image
from .solving import solve_image

SLOW_S = 0.5  # report the time (and show progress) beyond this


class KANATANI_PG_detection(PropertyGroup):
    """The last line detection of an image (module docstring)."""

    show_rejected: BoolProperty(
        name="Show Rejected Segments",
        default=False,
        description="Draw the straight segments the line detection found but did not put into a set",
    )
    rejected_json: StringProperty(
        name="Rejected Segments", default="", description="JSON: [[x1, y1, x2, y2], ...] pixels"
    )
    summary: StringProperty(name="Detection", default="", description="What the last detection found")


# --- detection ----------------------------------------------------------------------------------------------


def detect_problem(image, progress=None):
    """The detected problem dict of an image's pixels (nvector.detect_line_sets, in its two steps).

    progress: None or a callable(step) for steps 1 (segments found) and 2 (sets found). Raises
    CalibrationError.
    """
    from ..nvector.line_sets import line_sets_from_segments
    from ..nvector.segment_chains import chain_segments
    from ..nvector.segments import detect_segments

    settings = image.kanatani
    width, height = image_size(image)
    pp = tuple(float(v) for v in settings.principal_point) if settings.use_principal_point else None
    focal = float(settings.focal_px) if settings.use_known_focal else None
    t0 = time.perf_counter()
    grey = np.clip(pixels.grey_pixels(image), 0.0, 1.0).astype(np.float32)
    segments = detect_segments(grey)
    segments = chain_segments(segments, grey)  # collinear pieces of either polarity as one line
    t_seg = time.perf_counter()
    if progress is not None:
        progress(1)
    problem = line_sets_from_segments(segments, (width, height), pp, focal)
    if progress is not None:
        progress(2)
    times = problem["detection"].setdefault("time_s", {})
    times["segments"] = t_seg - t0
    times["total"] = time.perf_counter() - t0
    return problem


def _kept_settings(settings):
    """What Detect Lines keeps of the image's marks and settings (module docstring)."""
    grid = [(tuple(p.co), bool(p.is_set)) for p in settings.grid_points]
    return {
        "grid": grid,
        "square_size": settings.square_size,
        "reference": settings.reference,
        "reference_origin": tuple(settings.reference_origin),
        "reference_origin_is_set": settings.reference_origin_is_set,
        "reference_point": tuple(settings.reference_point),
        "reference_point_is_set": settings.reference_point_is_set,
        "reference_distance": settings.reference_distance,
        "line_noise_px": settings.line_noise_px,
        "estimate_principal_point": settings.estimate_principal_point,
        "lens": (settings.lens_k1, settings.lens_k2, settings.lens_k3),
    }


def write_detected(image, problem):
    """Replace the image's line sets by a detected problem's lines (the marks import), keeping the rest.

    Returns the parsed marks. Raises CalibrationError (nothing changed then).
    """
    settings = image.kanatani
    marks = parse_problem_marks(problem, image_size(image))
    kept = _kept_settings(settings)
    write_marks(settings, marks)
    points = ensure_grid_points(settings)
    for point, (co, is_set) in zip(points, kept["grid"], strict=False):
        point.co, point.is_set = co, is_set
    for name in (
        "square_size",
        "reference",
        "reference_origin",
        "reference_origin_is_set",
        "reference_point",
        "reference_point_is_set",
        "reference_distance",
        "line_noise_px",
        "estimate_principal_point",
    ):
        setattr(settings, name, kept[name])
    if any(kept["lens"]):  # the user's lens stays; a detected one only fills an empty lens
        settings.lens_k1, settings.lens_k2, settings.lens_k3 = kept["lens"]
    return marks


def detection_summary(problem):
    """One sentence about a detected problem: sets, lines, segments, rejected, time."""
    det = problem.get("detection") or {}
    sets = det.get("sets") or {k: len(v) for k, v in (problem.get("lines") or {}).items()}
    parts = ", ".join(f"{k.upper()} {n}" for k, n in sets.items())
    total = float((det.get("time_s") or {}).get("total", 0.0))
    return rpt_("Detected {} line sets ({} lines) from {} segments, {} rejected, in {:.1f} s.").format(
        len(sets), parts, det.get("segments", 0), det.get("rejected", 0), total
    )


def has_line_marks(image):
    return any(len(s.lines) for s in image.kanatani.line_sets)


class KANATANI_OT_detect_lines(KanataniOperator, bpy.types.Operator):
    """Find two or three sets of orthogonal scene lines in the photo, mark them as line sets and solve"""

    bl_idname = "kanatani.detect_lines"
    bl_label = "Detect Lines"
    bl_options = {"REGISTER", "UNDO"}
    doing = "detecting the line sets"

    image_name: StringProperty(
        name="Image",
        default="",
        options={"SKIP_SAVE"},
        description="Name of the image to work on (empty: the image of the active Image Editor)",
    )

    def invoke(self, context, event):
        try:
            image = resolve_image(context, self.image_name, True)
        except CalibrationError as err:
            self.report({"ERROR"}, rpt_(str(err)))
            return {"CANCELLED"}
        if has_line_marks(image):
            return context.window_manager.invoke_confirm(
                self,
                event,
                title="Detect Lines",
                message="Replace the marked line sets by the detected ones?",
                confirm_text="Replace",
            )
        return self.execute(context)

    def run(self, context, image):
        wm = context.window_manager
        t0 = time.perf_counter()
        wm.progress_begin(0, 3)
        try:
            problem = detect_problem(image, progress=wm.progress_update)
            marks = write_detected(image, problem)
            det = problem["detection"]
            store = image.kanatani_detection
            store.rejected_json = json.dumps(det.get("rejected_segments") or [], allow_nan=False)
            store.summary = detection_summary(problem)
            keep_image(image)
            result = solve_image(image)[0] if image.kanatani.live_solve else None
            wm.progress_update(3)
        finally:
            wm.progress_end()
        elapsed = time.perf_counter() - t0
        self.report({"INFO"}, store.summary)
        if elapsed > SLOW_S:
            self.report({"INFO"}, rpt_("Line detection took {:.1f} s.").format(elapsed))
        if marks.get("lens_distortion") and image.kanatani.lens_k1 == np.float32(marks["lens_distortion"][0]):
            self.report(
                {"INFO"},
                rpt_("The lines are bent: the lens k1 = {:.4f} was set.").format(image.kanatani.lens_k1),
            )
        if result is not None:
            self.report({"INFO"}, rpt_("Focal length {:.1f} px.").format(float(result["focal_px"])))
        elif image.kanatani.live_solve and image.kanatani.error:
            self.report({"WARNING"}, rpt_(image.kanatani.error))
        return {"FINISHED"}


def rejected_key(image):
    """What decides the drawn rejected segments (for the overlay's frame cache): (shown, their JSON)."""
    store = getattr(image, "kanatani_detection", None)
    if store is None:
        return None
    return (bool(store.show_rejected), store.rejected_json if store.show_rejected else "")


def rejected_segments(image):
    """(N, 4) rejected segments of the last detection when "Show Rejected Segments" is on, else None."""
    store = getattr(image, "kanatani_detection", None)
    if store is None or not store.show_rejected or not store.rejected_json:
        return None
    try:
        segs = np.asarray(json.loads(store.rejected_json), dtype=float).reshape(-1, 4)
    except (ValueError, TypeError):
        return None
    return segs[np.all(np.isfinite(segs), axis=1)]


def draw_detect(layout, image):
    """The Calibrate tab's Detect Lines row, the rejected-segments toggle and the last summary."""
    row = layout.row(align=True)
    row.operator("kanatani.detect_lines", text="Detect Lines", icon="VIEWZOOM").image_name = image.name
    store = image.kanatani_detection
    if store.rejected_json:
        row.prop(store, "show_rejected", text="", icon="HIDE_OFF" if store.show_rejected else "HIDE_ON")


# --- the command line -------------------------------------------------------------------------------------


def blender_gray(path, usage_error):
    """(H, W) float32 grey pixels in 0..1 of any image file Blender reads (.npy: numpy's reader);
    usage_error(sentence) for a file that cannot be used."""
    from .._detect_cli import load_gray

    if path.lower().endswith(".npy"):
        return load_gray(path, usage_error)
    if not os.path.exists(path):
        raise usage_error(f"cannot read {path}: no such file; give the path of an image.")
    if os.path.isdir(path):
        raise usage_error(f"cannot read {path}: it is a directory; give the path of an image.")
    try:
        image = bpy.data.images.load(path, check_existing=False)
    except RuntimeError as err:
        raise usage_error(f"cannot read {path}: Blender cannot open it as an image ({err}).") from None
    try:
        if image.size[0] <= 0 or image.size[1] <= 0:
            raise usage_error(f"cannot read {path}: Blender cannot open it as an image (no pixels).")
        try:
            grey = pixels.grey_from_rgba(pixels.read_pixels(image))
        except CalibrationError as err:
            raise usage_error(f"cannot read {path}: {err}") from None
    finally:
        bpy.data.images.remove(image)
    return np.clip(grey, 0.0, 1.0)


classes = (KANATANI_PG_detection, KANATANI_OT_detect_lines)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    bpy.types.Image.kanatani_detection = PointerProperty(type=KANATANI_PG_detection)


def unregister():
    del bpy.types.Image.kanatani_detection
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
