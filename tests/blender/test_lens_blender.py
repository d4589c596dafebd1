# SPDX-License-Identifier: GPL-3.0-or-later
"""Known lens distortion in Blender: the image's k1, k2, k3, their problem JSON, import and export, the
Movie Clip operator, the panel and Apply to Camera (the installed extension, through bpy.ops.kanatani)."""

import json
import os

import bpy
import numpy as np
import pytest
from blender_test_support import SAMPLES, call_error, installed, marks_snapshot, undo_step
from test_lens_overlay import BARREL, SIZE, F, distorted_problem
from test_panels import _context, _draw

OPS = bpy.ops.kanatani
CLIP_FILE = os.path.join(SAMPLES, "board", "board.png")
needs_clip_file = pytest.mark.skipif(not os.path.isfile(CLIP_FILE), reason="no board sample image")


def f32(values):
    """Values as Blender stores them (32-bit), back as Python floats."""
    return np.asarray(values, dtype=np.float32).astype(float).tolist()


def photo_image(name="distorted photo"):
    image = bpy.data.images.new(name, *SIZE)
    image.kanatani.live_solve = False
    return image


def import_problem(image, problem, tmp_path, name="marks.json"):
    path = tmp_path / name
    path.write_text(json.dumps(problem))
    assert OPS.import_marks(image_name=image.name, filepath=str(path)) == {"FINISHED"}
    return path


@pytest.fixture
def clip(scene):
    if not os.path.isfile(CLIP_FILE):
        pytest.skip("no board sample image")
    clip = bpy.data.movieclips.load(CLIP_FILE)
    camera = clip.tracking.camera
    camera.distortion_model = "POLYNOMIAL"
    camera.k1, camera.k2, camera.k3 = -0.0815, 0.0123, -0.0017
    return clip


# --- the data model ------------------------------------------------------------------------------------


def test_the_coefficients_are_image_settings_that_default_to_a_pinhole(scene):
    image = photo_image()
    props = image.kanatani.bl_rna.properties
    for name in ("lens_k1", "lens_k2", "lens_k3"):
        prop = props[name]
        assert getattr(image.kanatani, name) == 0.0 and prop.default == 0.0
        assert (prop.soft_min, prop.soft_max) == (-1.0, 1.0) and prop.precision >= 4
        for fragment in ("OpenCV", "tracking camera", "normalised by the focal length", "pinhole"):
            assert fragment in prop.description, (name, fragment)
    problem = installed("kanatani_addon.blender.problem")
    assert "lens_distortion" not in problem.problem_from_settings(image.kanatani, SIZE, strict=False)


def test_changing_a_coefficient_solves_again_when_live_solve_is_on(scene, tmp_path):
    image = photo_image()
    import_problem(image, distorted_problem(k=(0.0, 0.0, 0.0)), tmp_path)
    settings = image.kanatani
    settings.live_solve = True
    assert OPS.solve(image_name=image.name) == {"FINISHED"}
    assert "lens_distortion" not in json.loads(settings.result_json)
    settings.lens_k1 = -0.05
    result = json.loads(settings.result_json)
    assert result["lens_distortion"]["k1"] == pytest.approx(-0.05, rel=1e-7)
    assert installed("kanatani_addon.blender.problem").result_is_current(image)
    settings.live_solve = False
    settings.lens_k1 = -0.06  # no solve: the stored result is now stale
    assert not installed("kanatani_addon.blender.problem").result_is_current(image)


def test_a_distorted_photo_solves_through_the_operators_as_in_the_core(scene, tmp_path):
    problem = distorted_problem()
    image = photo_image()
    import_problem(image, problem, tmp_path)
    settings = image.kanatani
    assert (settings.lens_k1, settings.lens_k2, settings.lens_k3) == tuple(f32(BARREL))
    assert OPS.solve(image_name=image.name) == {"FINISHED"}
    stored = json.loads(settings.result_json)
    exported = installed("kanatani_addon.blender.problem").problem_from_image(image)
    assert exported["lens_distortion"] == {"k1": -0.12, "k2": 0.02, "k3": 0.0}  # shortest decimals
    direct = installed("kanatani_addon.nvector").solve_problem(exported)
    assert stored == json.loads(json.dumps(direct))  # the operators add nothing and lose nothing
    assert stored["lens_distortion"]["focal_iterations"] >= 2
    # the marks are 32-bit floats in Blender: the truth up to that rounding
    assert stored["focal_px"] == pytest.approx(F, rel=1e-5)
    core = installed("kanatani_addon.nvector").solve_problem(problem)
    np.testing.assert_allclose(stored["rotation"], core["rotation"], atol=1e-5)


# --- import and export ---------------------------------------------------------------------------------


def test_export_and_import_round_trip_the_coefficients(scene, tmp_path):
    image = photo_image()
    import_problem(image, distorted_problem(k=(-0.2, 0.05, -0.003)), tmp_path)
    out = tmp_path / "out.json"
    assert OPS.export_marks(image_name=image.name, filepath=str(out)) == {"FINISHED"}
    data = json.loads(out.read_text())
    assert data["lens_distortion"] == {"k1": -0.2, "k2": 0.05, "k3": -0.003}
    other = photo_image("another photo")
    assert OPS.import_marks(image_name=other.name, filepath=str(out)) == {"FINISHED"}
    assert marks_snapshot(other) == marks_snapshot(image)
    assert (other.kanatani.lens_k1, other.kanatani.lens_k2, other.kanatani.lens_k3) == tuple(
        f32((-0.2, 0.05, -0.003))
    )
    # a file without lens distortion is a pinhole photo: the coefficients go back to 0
    import_problem(other, distorted_problem(k=(0.0, 0.0, 0.0)), tmp_path, "pinhole.json")
    assert (other.kanatani.lens_k1, other.kanatani.lens_k2, other.kanatani.lens_k3) == (0.0, 0.0, 0.0)
    assert OPS.export_marks(image_name=other.name, filepath=str(out)) == {"FINISHED"}
    assert "lens_distortion" not in json.loads(out.read_text())


@pytest.mark.parametrize(
    "value, message",
    [
        (
            [0.1],
            'In the marks file, lens_distortion must be an object such as {"k1": -0.05, "k2": 0.0, '
            '"k3": 0.0}.',
        ),
        (
            {"k1": -0.1, "p1": 0.01},
            'Unknown lens_distortion entry "p1"; the coefficients are called k1, k2 and k3.',
        ),
        ({"k1": "-0.1"}, "The lens distortion coefficient k1 must be a finite number."),
        ({"k2": None}, "The lens distortion coefficient k2 must be a finite number."),
        (
            {"k1": 0.1, "model": "brown"},
            'The lens distortion model "brown" is not supported; use "polynomial" '
            "(k1, k2, k3), the model of OpenCV and of Blender's tracking camera.",
        ),
    ],
)
def test_a_bad_lens_in_a_marks_file_is_refused_and_changes_nothing(scene, tmp_path, value, message):
    image = photo_image()
    import_problem(image, distorted_problem(k=(-0.05, 0.0, 0.0)), tmp_path)
    before = marks_snapshot(image)
    lens_before = (image.kanatani.lens_k1, image.kanatani.lens_k2, image.kanatani.lens_k3)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(dict(distorted_problem(), lens_distortion=value)))
    assert call_error(OPS.import_marks, image_name=image.name, filepath=str(bad)) == message
    assert marks_snapshot(image) == before
    assert (image.kanatani.lens_k1, image.kanatani.lens_k2, image.kanatani.lens_k3) == lens_before


def test_coefficients_that_fold_the_marks_over_are_a_solve_error(scene, tmp_path):
    image = photo_image()
    import_problem(image, distorted_problem(), tmp_path)
    image.kanatani.lens_k1 = -3.0
    message = call_error(OPS.solve, image_name=image.name)
    assert message.startswith("The lens distortion coefficients fold the image over inside the marked area")
    assert image.kanatani.error == message and image.kanatani.result_json == ""


# --- the Movie Clip ------------------------------------------------------------------------------------


def test_the_coefficients_come_from_a_movie_clip(clip, tmp_path):
    image = photo_image()
    name, clip_name = image.name, clip.name
    import_problem(image, distorted_problem(), tmp_path)
    image.kanatani.live_solve = True
    undo_step("before")
    assert OPS.lens_from_movie_clip(image_name=name, clip_name=clip_name) == {"FINISHED"}
    undo_step("lens from clip")
    settings = bpy.data.images[name].kanatani
    camera = clip.tracking.camera
    assert (settings.lens_k1, settings.lens_k2, settings.lens_k3) == (camera.k1, camera.k2, camera.k3)
    result = json.loads(settings.result_json)  # live solve: solved with the clip's lens
    assert result["lens_distortion"]["k2"] == pytest.approx(0.0123, rel=1e-6)
    # one undo step takes it all back
    bpy.ops.ed.undo()
    settings = bpy.data.images[name].kanatani
    assert (settings.lens_k1, settings.lens_k2, settings.lens_k3) == tuple(f32(BARREL))
    bpy.ops.ed.redo()
    settings = bpy.data.images[name].kanatani
    assert settings.lens_k3 == pytest.approx(-0.0017, rel=1e-6)
    assert json.loads(settings.result_json)["lens_distortion"]["k1"] == pytest.approx(-0.0815, rel=1e-6)


def test_the_only_clip_of_the_file_is_used_when_none_is_named(clip):
    image = photo_image()
    assert OPS.lens_from_movie_clip(image_name=image.name) == {"FINISHED"}
    assert image.kanatani.lens_k1 == clip.tracking.camera.k1
    bpy.data.movieclips.load(CLIP_FILE, check_existing=False)
    assert call_error(OPS.lens_from_movie_clip, image_name=image.name) == (
        "This file has 2 Movie Clips; choose the one to copy the lens distortion from."
    )


@pytest.mark.parametrize("model, label", [("DIVISION", "Divisions"), ("NUKE", "Nuke"), ("BROWN", "Brown")])
def test_other_distortion_models_are_refused(clip, model, label):
    image = photo_image()
    clip.tracking.camera.distortion_model = model
    message = call_error(OPS.lens_from_movie_clip, image_name=image.name, clip_name=clip.name)
    assert message == (
        f"The Movie Clip '{clip.name}' uses the {label} lens distortion model; only the Polynomial model "
        "(k1, k2, k3) is supported. Switch its camera's Lens > Distortion Model to Polynomial and solve the "
        "distortion again, or type the coefficients."
    )
    assert (image.kanatani.lens_k1, image.kanatani.lens_k2, image.kanatani.lens_k3) == (0.0, 0.0, 0.0)


def test_a_missing_clip_is_refused(scene):
    image = photo_image()
    assert call_error(OPS.lens_from_movie_clip, image_name=image.name) == (
        "There is no Movie Clip in this file; open the clip whose lens distortion was solved in the Movie "
        "Clip Editor first, or type the coefficients k1, k2, k3."
    )
    assert call_error(OPS.lens_from_movie_clip, image_name=image.name, clip_name="shot 12") == (
        "There is no Movie Clip named 'shot 12' in this file; choose one of its clips, or type the "
        "coefficients k1, k2, k3."
    )
    assert image.kanatani.lens_k1 == 0.0


def test_the_clips_principal_point_in_image_pixels(clip):
    operators = installed("kanatani_addon.blender.operators")
    assert operators.clip_principal_point_px(clip, (1280, 960)) == (640.0, 480.0)
    clip.tracking.camera.principal_point = (0.1, -0.25)
    x, y = operators.clip_principal_point_px(clip, tuple(clip.size))
    # Blender's own pixels of it count y up from the bottom; ours count down from the top
    pixels = clip.tracking.camera.principal_point_pixels
    assert x == pytest.approx(pixels[0], abs=1e-3) and y == pytest.approx(clip.size[1] - pixels[1], abs=1e-3)
    assert (x, y) == pytest.approx((704.0, 600.0), abs=1e-3)


# --- panel and camera ----------------------------------------------------------------------------------


def test_the_lens_panel_draws(scene, tmp_path):
    panels = installed("kanatani_addon.blender.panels")
    cls = panels.KANATANI_PT_lens
    assert cls.bl_parent_id == "KANATANI_PT_image" and "DEFAULT_CLOSED" in cls.bl_options
    assert cls.bl_label == "Lens Distortion"
    assert not cls.poll(_context(None))
    image = photo_image()
    layout = _draw(cls, _context(image))
    for name in ("lens_k1", "lens_k2", "lens_k3"):
        assert ("prop", "KANATANI_PG_image", name) in layout.log
    assert "kanatani.lens_from_movie_clip" in layout.operators()
    assert not any(entry[0] == "prop_search" for entry in layout.log)  # no clips: nothing to choose
    text = " ".join(layout.labels())
    assert "matches the undistorted photo" in text and "undistorted copy of the photo" in text
    assert "kanatani.estimate_lens" in layout.operators()
    assert ("opprop", "kanatani.lens_from_movie_clip", "image_name", image.name) in layout.log


@needs_clip_file
def test_the_lens_panel_offers_the_clips(scene):
    panels = installed("kanatani_addon.blender.panels")
    clip = bpy.data.movieclips.load(CLIP_FILE)
    image = photo_image()
    layout = _draw(panels.KANATANI_PT_lens, _context(image))
    assert ("prop_search", "kanatani_lens_clip", "movieclips") in layout.log
    assert ("opprop", "kanatani.lens_from_movie_clip", "clip_name", clip.name) in layout.log


def test_the_result_says_the_marks_were_undistorted_and_apply_says_what_to_do(scene, tmp_path, capfd):
    panels = installed("kanatani_addon.blender.panels")
    image = photo_image()
    import_problem(image, distorted_problem(), tmp_path)
    assert OPS.solve(image_name=image.name) == {"FINISHED"}
    text = _draw(panels.KANATANI_PT_result, _context(image)).text()
    assert "Lens  k1 -0.1200, k2 0.0200 (marks undistorted)" in text
    assert panels.lens_summary({"lens_distortion": {"k1": 0.05, "k2": 0.0, "k3": 0.0}}) == (
        "Lens  k1 0.0500 (marks undistorted)"
    )
    assert panels.lens_summary({"focal_px": F}) == ""
    # Apply: the camera maths of the undistorted photo, and a note about the background
    camera = installed("kanatani_addon.blender.camera")
    capfd.readouterr()
    assert OPS.apply_camera(image_name=image.name) == {"FINISHED"}
    cam = bpy.context.scene.camera.data
    result = json.loads(image.kanatani.result_json)
    expected = camera.lens_mm_from_focal_px(
        result["focal_px"], *SIZE, cam.sensor_width, cam.sensor_height, cam.sensor_fit
    )
    assert cam.lens == pytest.approx(expected, rel=1e-6)
    printed = "".join(capfd.readouterr())  # background Blender prints the operator's reports
    copy = bpy.data.images[image.name + " (undistorted)"]
    assert "mm lens" in printed and f"The background is the undistorted photo '{copy.name}'" in printed
    assert [bg.image for bg in cam.background_images] == [copy]


def test_a_pinhole_result_shows_no_lens_line_and_apply_no_note(scene, tmp_path, capfd):
    panels = installed("kanatani_addon.blender.panels")
    image = photo_image()
    import_problem(image, distorted_problem(k=(0.0, 0.0, 0.0)), tmp_path)
    assert OPS.solve(image_name=image.name) == {"FINISHED"}
    text = _draw(panels.KANATANI_PT_result, _context(image)).text()
    assert "Lens " not in text and "Focal length" in text
    capfd.readouterr()
    assert OPS.apply_camera(image_name=image.name) == {"FINISHED"}
    printed = "".join(capfd.readouterr())
    assert "mm lens" in printed and "undistorted photo" not in printed


# --- the bundled lens sample ----------------------------------------------------------------------------


@pytest.mark.parametrize("sample", ["board_lens", "board_lens_lines"])
def test_the_lens_sample_loads_with_its_lens_and_solves_to_the_true_camera(scene, sample):
    from blender_test_support import load_sample, load_truth

    image = load_sample(sample)
    truth = load_truth("board_lens")
    settings = image.kanatani
    assert (settings.lens_k1, settings.lens_k2, settings.lens_k3) == tuple(
        f32([truth["lens_distortion"][k] for k in ("k1", "k2", "k3")])
    )
    assert OPS.solve(image_name=image.name) == {"FINISHED"}
    result = json.loads(settings.result_json)
    assert result["lens_distortion"]["k1"] == pytest.approx(truth["lens_distortion"]["k1"], rel=1e-6)
    # marks are stored as 32-bit floats: the camera comes back to float32 precision
    assert result["focal_px"] == pytest.approx(truth["focal_px"], rel=1e-5)
    np.testing.assert_allclose(result["rotation"], truth["rotation"], atol=1e-5)
