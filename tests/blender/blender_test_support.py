# SPDX-License-Identifier: GPL-3.0-or-later
"""Helpers shared by the extension tests (imported by conftest.py and the test modules)."""

import importlib
import json
import os

import bpy
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
EXT_ID = "kanatani_calibration"
MODULE = f"bl_ext.user_default.{EXT_ID}"
SAMPLES = os.path.join(ROOT, "samples")


def installed(name):
    """A submodule of the INSTALLED extension, e.g. installed('kanatani_addon.blender.camera')."""
    return importlib.import_module(f"{MODULE}.{name}")


def ensure_enabled():
    if MODULE not in bpy.context.preferences.addons:
        bpy.ops.preferences.addon_enable(module=MODULE)


def marks_snapshot(image):
    """Everything the user marked and set on an image, as JSON text (for "nothing changed" checks)."""
    problem = installed("kanatani_addon.blender.problem")
    settings = image.kanatani
    size = tuple(image.size) if image.size[0] > 0 else (1, 1)
    state = {
        "problem": problem.problem_from_settings(settings, size, strict=False),
        "sets": [(s.name, s.axis, s.negate, len(s.lines)) for s in settings.line_sets],
        "grid": [(tuple(p.co), p.is_set) for p in settings.grid_points],
        "mode": settings.mode,
        "active_set_index": settings.active_set_index,
    }
    return json.dumps(state, sort_keys=True)


def camera_snapshot(scene):
    """The camera-related state Apply would change."""
    state = {
        "objects": sorted(o.name for o in bpy.data.objects),
        "cameras": sorted(c.name for c in bpy.data.cameras),
        "scene_camera": scene.camera.name if scene.camera else None,
        "resolution": (
            scene.render.resolution_x,
            scene.render.resolution_y,
            scene.render.resolution_percentage,
        ),
    }
    for cam in bpy.data.cameras:
        state[cam.name] = (
            cam.lens,
            cam.sensor_width,
            cam.sensor_fit,
            cam.shift_x,
            cam.shift_y,
            len(cam.background_images),
        )
    for obj in bpy.data.objects:
        state["m:" + obj.name] = [list(row) for row in obj.matrix_world]
    return json.dumps(state, sort_keys=True)


def load_truth(folder):
    with open(os.path.join(SAMPLES, folder, "truth.json"), encoding="utf-8") as fh:
        return json.load(fh)


def load_problem(folder, name):
    with open(os.path.join(SAMPLES, folder, name), encoding="utf-8") as fh:
        return json.load(fh)


def load_sample(sample):
    """Run kanatani.load_sample and return the new image.

    The OpenCV photos (``opencv_*``) are not in the zip (Apache-2.0, samples/README.md): they are loaded from
    the repository's samples/ the way Load Sample would (the image packed, the marks imported, solved).
    """
    before = set(bpy.data.images.keys())
    if sample.startswith("opencv_"):
        return _load_repository_sample(sample, before)
    assert bpy.ops.kanatani.load_sample(sample=sample) == {"FINISHED"}
    new = [name for name in bpy.data.images.keys() if name not in before]
    assert len(new) == 1, new
    return bpy.data.images[new[0]]


def _load_repository_sample(sample, before):
    with open(os.path.join(SAMPLES, "index.json"), encoding="utf-8") as fh:
        entry = json.load(fh)["samples"][sample]
    image = bpy.data.images.load(os.path.join(SAMPLES, entry["image"]), check_existing=True)
    image.pack()
    assert bpy.ops.kanatani.import_marks(
        image_name=image.name, filepath=os.path.join(SAMPLES, entry["problem"])
    ) == {"FINISHED"}
    assert bpy.ops.kanatani.solve(image_name=image.name) == {"FINISHED"}
    new = [name for name in bpy.data.images.keys() if name not in before]
    assert new == [image.name], new
    return image


def projected_px(scene, cam_obj, points_world):
    """Pixels (top-left origin, y down) of world points seen through a Blender camera."""
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    width = scene.render.resolution_x * scene.render.resolution_percentage / 100.0
    height = scene.render.resolution_y * scene.render.resolution_percentage / 100.0
    out = []
    for p in points_world:
        c = world_to_camera_view(scene, cam_obj, Vector(p))
        assert c.z > 0.0, "point behind the camera"
        out.append((c.x * width, (1.0 - c.y) * height))
    return out


def max_pixel_error(a, b):
    return max(((xa - xb) ** 2 + (ya - yb) ** 2) ** 0.5 for (xa, ya), (xb, yb) in zip(a, b, strict=True))


def undo_step(message):
    """Push an undo step: background Blender pushes none by itself, the UI does after every operator."""
    bpy.ops.ed.undo_push(message=message)


def call_error(op, **kwargs):
    """Call an operator that must fail; returns its error message (the RuntimeError text)."""
    with pytest.raises(RuntimeError) as info:
        op(**kwargs)
    text = str(info.value)
    assert "Traceback" not in text
    text = text.strip()
    return text[len("Error: ") :] if text.startswith("Error: ") else text
