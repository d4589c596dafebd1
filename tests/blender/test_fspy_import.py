# SPDX-License-Identifier: GPL-3.0-or-later
"""Import fSpy Project in Blender: the photo packed, the marks stored as Import Marks stores them, solved to
fSpy's own focal length and rotation (within the 32-bit floats Blender keeps marks in)."""

import json
import os
import sys

import bpy
import numpy as np
import pytest
from blender_test_support import call_error, installed, undo_step

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from fspy_synth import (  # noqa: E402
    add_reference,
    fspy_bytes,
    fspy_reference,
    image_bytes,
    look_at,
    synthetic_project,
)

DATA = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "data", "fspy")
W, H, F, PP, POSITION = 1200, 800, 950.0, (600.0, 400.0), (6.0, -7.5, 4.0)


def _project(tmp_path, name="room.fspy", a1="xNegative", a2="zNegative", **kwargs):
    state, photo, _ = synthetic_project(W, H, F, PP, look_at(POSITION), np.array(POSITION), a1, a2, **kwargs)
    path = tmp_path / name
    path.write_bytes(fspy_bytes(state, photo))
    return state, str(path)


def _import(path):
    before = set(bpy.data.images.keys())
    assert bpy.ops.kanatani.import_fspy(filepath=path) == {"FINISHED"}
    new = [name for name in bpy.data.images.keys() if name not in before]
    assert len(new) == 1, new
    return bpy.data.images[new[0]]


def test_import_gives_fspys_camera(scene, tmp_path):
    state, path = _project(tmp_path)
    image = _import(path)
    assert image.name == "room.png" and image.packed_file is not None
    assert tuple(image.size) == (W, H)
    assert image.use_fake_user  # kept in the .blend like every image with marks
    settings = image.kanatani
    assert settings.mode == "LINES"
    assert [(s.axis, len(s.lines)) for s in settings.line_sets] == [("X", 2), ("Z", 2)]
    # the marks are what the pure import gives, in Blender's 32-bit floats
    fspy = installed("kanatani_addon.io.fspy")
    expected = fspy.problem_from_fspy(state, (W, H)).problem
    problem = installed("kanatani_addon.blender.problem").problem_from_image(image)
    assert problem["axes"] == expected["axes"]
    for key, lines in expected["lines"].items():
        np.testing.assert_allclose(problem["lines"][key], lines, rtol=1e-7)
    np.testing.assert_allclose(problem["origin"], expected["origin"], rtol=1e-7)
    assert settings.error == ""
    # the stored result is the core's for the stored marks, and that is fSpy's camera up to the rounding of
    # the marks to 32 bits (6e-5 px at 1000 px, which moves f by about 2e-6 here)
    result = json.loads(settings.result_json)
    core = installed("kanatani_addon.nvector").solve_problem(problem)
    assert result["focal_px"] == pytest.approx(core["focal_px"], rel=1e-12)
    f_ref, _, rot_ref, _ = fspy_reference(state, W, H)
    assert result["focal_px"] == pytest.approx(f_ref, rel=1e-5)
    np.testing.assert_allclose(np.array(result["camera_matrix_world"])[:3, :3], rot_ref, rtol=0, atol=1e-5)


def test_reference_distance_places_the_camera(scene, tmp_path):
    """fSpy's reference distance (1.4 m along +Z above a floor point) becomes the image's scale reference,
    and Apply puts the camera at its true position (within the 32-bit floats of the stored marks)."""
    R, h = look_at(POSITION), np.array(POSITION)
    a1, a2 = (k + ("Positive" if R["xyz".index(k), 2] > 0 else "Negative") for k in "xy")
    state, photo, _ = synthetic_project(W, H, F, PP, R, h, a1, a2)
    add_reference(state, W, H, F, PP, R, h, "zPositive", (1.2, 0.5, 0.0), (0.1, 1.5), "Centimeters", 100.0)
    path = tmp_path / "ref.fspy"
    path.write_bytes(fspy_bytes(state, photo))
    image = _import(str(path))
    settings = image.kanatani
    assert (
        settings.reference == "SCALE" and settings.reference_origin_is_set and settings.reference_point_is_set
    )
    result = json.loads(settings.result_json)
    np.testing.assert_allclose(result["camera_position"], h, rtol=1e-5)


def test_the_packed_photo_outlives_the_project_file(scene, tmp_path):
    _, path = _project(tmp_path)
    _import(path)
    os.remove(path)
    blend = str(tmp_path / "scene.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    bpy.ops.wm.open_mainfile(filepath=blend)
    image = bpy.data.images["room.png"]
    assert image.packed_file is not None and tuple(image.size) == (W, H)
    assert image.filepath_raw == "//room.png"
    assert len(image.kanatani.line_sets) == 2


def test_one_vp_project_as_fspy_saved_it(scene):
    image = _import(os.path.join(DATA, "one_vp_control_test.fspy"))
    assert tuple(image.size) == (400, 364) and image.packed_file is not None
    settings = image.kanatani
    assert [(s.axis, s.negate, len(s.lines)) for s in settings.line_sets] == [("X", True, 2)]
    assert settings.use_known_focal and settings.focal_px == pytest.approx(1000.0)
    assert settings.reference == "ORIGIN"
    assert settings.result_json == "" and "two sets" in settings.error  # a second set is needed


def test_a_bad_file_changes_nothing(scene, tmp_path):
    images = set(bpy.data.images.keys())
    state, path = _project(tmp_path)
    data = open(path, "rb").read()
    (tmp_path / "short.fspy").write_bytes(data[:-10])
    message = call_error(bpy.ops.kanatani.import_fspy, filepath=str(tmp_path / "short.fspy"))
    assert message.startswith("'short.fspy' is truncated") and "Traceback" not in message
    assert "does not exist" in call_error(bpy.ops.kanatani.import_fspy, filepath=str(tmp_path / "none.fspy"))
    assert "Give the path" in call_error(bpy.ops.kanatani.import_fspy, filepath="")
    # a photo Blender cannot decode (a valid PNG header, then garbage): no image is left behind
    broken = image_bytes(64, 48)[:40] + b"\x00" * 200
    (tmp_path / "broken.fspy").write_bytes(fspy_bytes(state, broken))
    message = call_error(bpy.ops.kanatani.import_fspy, filepath=str(tmp_path / "broken.fspy"))
    assert "Blender cannot read the photo inside 'broken.fspy' (PNG)" in message
    # a damaged state after the photo was loaded: the photo is removed again
    state["calibrationSettingsBase"]["firstVanishingPointAxis"] = "sideways"
    (tmp_path / "axis.fspy").write_bytes(fspy_bytes(state, image_bytes(W, H)))
    message = call_error(bpy.ops.kanatani.import_fspy, filepath=str(tmp_path / "axis.fspy"))
    assert "firstVanishingPointAxis" in message and "not one of fSpy's axes" in message
    assert set(bpy.data.images.keys()) == images


def test_import_is_undone_in_one_step(scene, tmp_path):
    _, path = _project(tmp_path)
    images = set(bpy.data.images.keys())
    undo_step("before")
    _import(path)
    undo_step("imported")
    bpy.ops.ed.undo()
    assert set(bpy.data.images.keys()) == images
    bpy.ops.ed.redo()
    assert "room.png" in bpy.data.images and len(bpy.data.images["room.png"].kanatani.line_sets) == 2


def test_entries_in_the_menus_and_the_panel(scene):
    ops = installed("kanatani_addon.blender.fspy_ops")
    cls = bpy.types.KANATANI_OT_import_fspy
    assert {"REGISTER", "UNDO"} <= cls.bl_options
    assert bpy.ops.kanatani.import_fspy.get_rna_type().properties["filter_glob"].default == "*.fspy"
    for type_name, draw in ops._ENTRIES:
        assert draw in getattr(bpy.types, type_name)._dyn_ui_initialize(), type_name
    panel = bpy.types.KANATANI_PT_fspy
    assert panel.bl_parent_id == "KANATANI_PT_image" and panel.bl_category == "Calibrate"
    drawn = []
    layout = type(
        "Layout",
        (),
        {"operator": lambda self, idname, **kw: drawn.append(idname), "label": lambda self, **kw: None},
    )()
    ops.KANATANI_PT_fspy.draw(type("Panel", (), {"layout": layout})(), bpy.context)
    assert drawn == ["kanatani.import_fspy"]
