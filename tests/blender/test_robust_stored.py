# SPDX-License-Identifier: GPL-3.0-or-later
"""Corrupted stored data and bad marks files (issue 13, items 9-13): never a traceback, never a silent change.

Import of marks validates the whole file with the core's parser and stores it exactly (32-bit floats) or
refuses it with a sentence and changes nothing; Export Marks refuses NaN or infinity naming the mark; the
readers of stored results treat a malformed one as absent; Apply to Camera reports a lens clamped to
Blender's 1 mm minimum.
"""

import json
import math

import bpy
import pytest
from blender_test_support import call_error, installed, load_sample, marks_snapshot

OPS = bpy.ops.kanatani


def problem_module():
    return installed("kanatani_addon.blender.problem")


def _exported(image):
    return problem_module().problem_from_image(image)


def _refused(image, tmp_path, text, fragment):
    """Import ``text`` into ``image``: it fails with a sentence holding ``fragment``; nothing changes."""
    before = marks_snapshot(image)
    settings = image.kanatani
    scalars = (
        settings.line_noise_px,
        settings.focal_px,
        settings.use_known_focal,
        settings.reference_distance,
    )
    path = tmp_path / "bad.json"
    path.write_text(text)
    message = call_error(OPS.import_marks, image_name=image.name, filepath=str(path))
    assert fragment in message, message
    assert "Unexpected" not in message and "Traceback" not in message
    assert message.endswith(".") or message.endswith(")"), message
    assert marks_snapshot(image) == before
    assert scalars == (
        settings.line_noise_px,
        settings.focal_px,
        settings.use_known_focal,
        settings.reference_distance,
    )


def _with(problem, edit):
    data = json.loads(json.dumps(problem))
    edit(data)
    return json.dumps(data)


CASES = [
    ("string bool", lambda p: p.update(estimate_principal_point="false"), "must be true or false"),
    ("tiny distance", lambda p: p["scale"].update(distance=1e-9), "scale.distance 1e-09 is outside"),
    ("tiny focal", lambda p: p.update(focal_px=1e-10), "focal_px is implausible"),
    ("tiny noise", lambda p: p.update(line_noise_px=1e-50), "too small to be a marking noise"),
    ("string size", lambda p: p.update(image_size=["1280", "960"]), "must be a number, not text"),
    ("fractional size", lambda p: p.update(image_size=[1280.5, 960]), "whole numbers"),
    ("huge coordinate", lambda p: p["lines"]["x"][0].__setitem__(0, 1e300), "too large"),
    ("far coordinate", lambda p: p["lines"]["x"][0].__setitem__(0, 1e12), "implausibly far outside"),
    ("tiny coordinate", lambda p: p["lines"]["x"][0].__setitem__(0, 1e-300), "cannot be stored"),
    ("bool coordinate", lambda p: p["lines"]["x"][0].__setitem__(0, True), "not true or false"),
    ("string coordinate", lambda p: p["lines"]["x"][0].__setitem__(0, "12.5"), "not text"),
    ("huge int k1", lambda p: p.update(lens_distortion={"k1": 10**400}), "coefficient k1 must be a finite"),
    ("string k1", lambda p: p.update(lens_distortion={"k1": "0.1"}), "k1 must be a finite number"),
    ("huge int distance", lambda p: p["scale"].update(distance=10**30), "scale.distance is too large"),
    ("numeric axis", lambda p: p.update(axes={"x": 1, "y": "+Y"}), '"axes"."x" is 1'),
]


@pytest.mark.parametrize("name,edit,fragment", CASES, ids=[c[0] for c in CASES])
def test_a_bad_marks_file_is_refused_with_a_sentence_and_changes_nothing(
    scene, tmp_path, name, edit, fragment
):
    image = load_sample("board_lines")
    _refused(image, tmp_path, _with(_exported(image), edit), fragment)


@pytest.mark.parametrize(
    "text,fragment",
    [
        ("[" * 100000 + "]" * 100000, "nested too deeply"),
        ('{"image_size": [1280, 960], "focal_px": 1e400}', "beyond the range of numbers"),
        ('{"image_size": [1280, 960], "focal_px": NaN}', "NaN, which is not a finite number"),
        ('{"image_size": [1280, 960], "line_noise_px": -Infinity}', "-Infinity, which is not a finite"),
    ],
    ids=["nested", "overflow", "nan", "infinity"],
)
def test_unreadable_marks_files_say_what_is_wrong(scene, tmp_path, text, fragment):
    image = load_sample("board_lines")
    _refused(image, tmp_path, text, fragment)


def test_an_imported_file_is_stored_exactly(scene, tmp_path):
    """Values that 32-bit properties hold (within float32 rounding) come back as the file gave them."""
    image = load_sample("board_lines")
    data = _exported(image)
    data["line_noise_px"] = 0.25
    data["scale"]["distance"] = 2.5
    path = tmp_path / "good.json"
    path.write_text(json.dumps(data))
    assert OPS.import_marks(image_name=image.name, filepath=str(path)) == {"FINISHED"}
    again = _exported(image)
    assert again == data


def test_export_marks_refuses_a_nan_mark_naming_it(scene, tmp_path):
    image = load_sample("board_lines")
    image.kanatani.line_sets[1].lines[2].p1 = (math.nan, 5.0)
    path = tmp_path / "out.json"
    message = call_error(OPS.export_marks, image_name=image.name, filepath=str(path))
    assert "line 3 of the" in message and "not a finite number" in message, message
    assert not path.exists()


def test_export_marks_refuses_an_infinite_k1(scene, tmp_path):
    image = load_sample("board_lines")
    image.kanatani.lens_k1 = math.inf
    path = tmp_path / "out.json"
    message = call_error(OPS.export_marks, image_name=image.name, filepath=str(path))
    # Blender stores the infinity as the 32-bit maximum, which the core would refuse just the same
    assert "coefficient k1" in message, message
    assert not path.exists()


# --- corrupted stored data --------------------------------------------------------------------------------


def _damage(image, edit):
    result = json.loads(image.kanatani.result_json)
    edit(result)
    image.kanatani.result_json = json.dumps(result)


DAMAGE = [
    ("focal text", lambda r: r.update(focal_px="abc")),
    ("vp text", lambda r: r["vanishing_points"]["x"].update(image_px=["a", None])),
    ("vp nvector short", lambda r: r["vanishing_points"]["x"].update(nvector=[0.0, 1.0])),
    ("vp not an object", lambda r: r["vanishing_points"].update(x=5)),
    ("rotation short", lambda r: r.update(rotation=[[1.0, 0.0, 0.0]])),
    ("size fractional", lambda r: r.update(image_size=[1280.5, 960])),
    ("warnings number", lambda r: r.update(warnings=7)),
    ("position nan", lambda r: r.update(camera_position=[float("nan"), 0.0, 1.0])),
    ("horizon list", lambda r: r.update(horizon=[1, 2, 3])),
]


@pytest.mark.parametrize("name,edit", DAMAGE, ids=[d[0] for d in DAMAGE])
def test_a_damaged_stored_result_is_treated_as_absent(scene, tmp_path, name, edit):
    from test_panels import _context, _shown

    panels = installed("kanatani_addon.blender.panels")
    image = load_sample("board_lines")
    _damage(image, edit)
    assert problem_module().result_from_image(image) is None
    text = _shown(panels, _context(image))["KANATANI_PT_result"].text()
    assert "The stored result is damaged" in text
    path = tmp_path / "overlay.png"
    assert OPS.export_overlay_image(image_name=image.name, filepath=str(path)) == {"FINISHED"}
    assert path.exists()
    # Apply to Camera solves again rather than apply the damaged result
    assert OPS.apply_camera(image_name=image.name) == {"FINISHED"}
    assert problem_module().result_from_image(image) is not None


def test_a_nan_grid_point_does_not_break_the_overlay_export(scene, tmp_path):
    image = load_sample("board")
    image.kanatani.grid_points[3].co = (math.nan, 10.0)
    image.kanatani.grid_points[4].co = (1e30, -1e30)
    path = tmp_path / "overlay.png"
    assert OPS.export_overlay_image(image_name=image.name, filepath=str(path)) == {"FINISHED"}
    assert path.exists()


def test_apply_reports_a_lens_clamped_to_one_millimetre(scene, capfd):
    """A 20 px focal length on a 1280 px wide image with a 36 mm sensor is a 0.56 mm lens: Blender keeps
    1 mm; the operator says so and the Result panel too."""
    from test_panels import _context, _shown

    camera = installed("kanatani_addon.blender.camera")
    image = load_sample("board_lines")
    image.kanatani.use_known_focal = True
    image.kanatani.focal_px = 20.0
    assert OPS.solve(image_name=image.name) == {"FINISHED"}
    capfd.readouterr()
    assert OPS.apply_camera(image_name=image.name) == {"FINISHED"}
    out = capfd.readouterr()
    assert scene.camera.data.lens == pytest.approx(1.0)
    assert "below Blender's 1 mm minimum" in out.out + out.err
    note = camera.lens_clamp_note(20.0 * 36.0 / 1280.0, "AUTO", 36.0, 24.0)
    assert "at least 64 mm" in note  # 36 mm / 0.5625
    panels = installed("kanatani_addon.blender.panels")
    assert "The solved lens is 0.562 mm" in _shown(panels, _context(image))["KANATANI_PT_result"].text()
    assert camera.lens_clamp_note(35.0, "AUTO", 36.0, 24.0) == ""
