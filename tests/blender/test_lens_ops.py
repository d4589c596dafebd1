# SPDX-License-Identifier: GPL-3.0-or-later
"""The lens from the lines and the undistorted background (blender/lens_ops.py), through the installed
extension: Estimate from Lines, Apply to Camera with a lens, the copy to a Movie Clip."""

import json
import os

import bpy
import numpy as np
import pytest
from blender_test_support import SAMPLES, call_error, installed, load_sample, load_truth, projected_px
from test_panels import _context, _draw

OPS = bpy.ops.kanatani


def grey_of(image):
    pixels = installed("kanatani_addon.blender.pixels")
    return pixels.grey_from_rgba(pixels.read_pixels(image))


def test_estimate_from_lines_finds_the_lens_of_the_lens_sample_and_stores_it(scene):
    image = load_sample("board_lens")
    truth = load_truth("board_lens")
    settings = image.kanatani
    settings.live_solve = False
    settings.lens_k1 = settings.lens_k2 = settings.lens_k3 = 0.0
    assert OPS.estimate_lens(image_name=image.name) == {"FINISHED"}
    k1 = settings.lens_k1
    assert k1 == pytest.approx(truth["lens_distortion"]["k1"], abs=0.01)
    assert settings.lens_k2 == 0.0 and settings.lens_k3 == 0.0
    result = json.loads(settings.result_json)
    lens = result["lens_distortion"]
    assert lens["source"] == "estimated" and lens["k1_significant"] is True
    assert lens["k1"] == pytest.approx(k1, abs=1e-7)
    # the stored result is current for the marks with the estimated lens (no re-solve needed)
    assert installed("kanatani_addon.blender.problem").result_is_current(image)
    assert result["focal_px"] == pytest.approx(truth["focal_px"], rel=0.01)
    # the panel's line: k1 = -0.1xx ± 0.00x (significant)
    lens_ops = installed("kanatani_addon.blender.lens_ops")
    text = _draw(installed("kanatani_addon.blender.panels").KANATANI_PT_lens, _context(image)).text()
    expected = f"k1 = {lens['k1']:.3f} \u00b1 {lens['k1_std']:.3f} (significant)"
    assert expected in text
    assert lens_ops.estimate_summary(lens) == [expected]
    result_text = _draw(installed("kanatani_addon.blender.panels").KANATANI_PT_result, _context(image)).text()
    assert f"Lens  {expected}, estimated" in result_text
    # typing another k1 drops the line (the estimate no longer describes the lens)
    settings.lens_k1 = -0.05
    assert lens_ops.stored_estimate(image) is None
    assert (
        expected
        not in _draw(installed("kanatani_addon.blender.panels").KANATANI_PT_lens, _context(image)).text()
    )


def test_an_estimate_that_cannot_work_changes_nothing(scene):
    image = bpy.data.images.new("blank", 200, 100)
    image.kanatani.live_solve = False
    before = (image.kanatani.lens_k1, image.kanatani.result_json)
    message = call_error(OPS.estimate_lens, image_name=image.name)
    assert message.endswith(".") and "Traceback" not in message
    assert (image.kanatani.lens_k1, image.kanatani.result_json) == before


def test_estimate_summary_says_when_k1_is_not_significant():
    lens_ops = installed("kanatani_addon.blender.lens_ops")
    lens = {
        "source": "estimated",
        "estimated": ["k1", "k2"],
        "k1": -0.0012,
        "k1_std": 0.004,
        "k1_significant": False,
        "k2": 0.0306,
        "k2_std": 0.01,
        "k2_significant": True,
    }
    assert lens_ops.estimate_summary(lens) == [
        "k1 = -0.001 \u00b1 0.004 (not significant)",
        "k2 = 0.031 \u00b1 0.010 (significant)",
    ]
    assert lens_ops.estimate_summary({"k1": -0.1}) == []  # a given lens is no estimate


def test_apply_with_a_lens_shows_the_undistorted_photo_that_the_camera_matches(scene):
    """board_lens through its lens: the solved camera reprojects the board onto the undistorted copy
    within 0.5 px (world_to_camera_view against the board's crossings measured in the copy's pixels)."""
    image = load_sample("board_lens")
    truth = load_truth("board_lens")
    original = grey_of(image).copy()
    assert OPS.solve(image_name=image.name) == {"FINISHED"}
    assert OPS.apply_camera(image_name=image.name, target="SCENE") == {"FINISHED"}
    copy = bpy.data.images[image.name + " (undistorted)"]
    cam_obj = scene.camera
    assert [bg.image for bg in cam_obj.data.background_images] == [copy]
    assert copy.packed_file is not None and tuple(copy.size) == tuple(image.size)
    assert np.array_equal(grey_of(image), original)  # the photo is untouched
    projected = np.array(projected_px(scene, cam_obj, truth["board_points_3d"]))
    detect = installed("kanatani_addon.nvector.detect")
    board = detect.refine_grid_points(grey_of(copy), projected, band_px=6.0)
    error = np.hypot(*(board.points - projected).T)
    assert error.max() < 0.5, error
    # in the distorted photo the same camera misses the board's outer points by pixels
    in_photo = detect.refine_grid_points(original, np.asarray(truth["board_points_px"]), band_px=6.0)
    assert np.hypot(*(in_photo.points - projected).T).max() > 2.0


def test_apply_again_updates_the_same_copy_and_can_save_it_to_a_file(scene, tmp_path):
    image = load_sample("board_lens")
    options = image.kanatani_lens
    options.background = "SAVE"
    options.filepath = str(tmp_path / "straight.png")
    assert OPS.apply_camera(image_name=image.name) == {"FINISHED"}
    copy = bpy.data.images[image.name + " (undistorted)"]
    assert os.path.isfile(tmp_path / "straight.png") and copy.filepath_raw == str(tmp_path / "straight.png")
    saved = bpy.data.images.load(str(tmp_path / "straight.png"))
    assert np.abs(grey_of(saved) - grey_of(copy)).max() <= 1.0 / 255 + 1e-6
    options.background = "PACK"
    assert OPS.apply_camera(image_name=image.name) == {"FINISHED"}
    copies = [i for i in bpy.data.images if i.name.startswith(image.name + " (undistorted)")]
    assert [i.name for i in copies] == [image.name + " (undistorted)"] and copies[0].packed_file is not None
    assert [bg.image for bg in scene.camera.data.background_images] == copies


def test_apply_copies_the_lens_to_a_movie_clip_that_gives_it_back(scene):
    image = load_sample("board_lens")
    clip = bpy.data.movieclips.load(os.path.join(SAMPLES, "board_lens", "board.png"))
    options = image.kanatani_lens
    options.copy_to_clip = True
    options.clip_name = clip.name
    assert OPS.apply_camera(image_name=image.name) == {"FINISHED"}
    result = json.loads(image.kanatani.result_json)
    camera = clip.tracking.camera
    assert camera.distortion_model == "POLYNOMIAL"
    assert camera.k1 == pytest.approx(result["lens_distortion"]["k1"], rel=1e-6)
    assert camera.focal_length_pixels == pytest.approx(result["focal_px"], rel=1e-6)
    # and back: the reverse operator reads the same coefficients and finds the principal point consistent
    image.kanatani.lens_k1 = 0.0
    assert OPS.lens_from_movie_clip(image_name=image.name, clip_name=clip.name) == {"FINISHED"}
    assert image.kanatani.lens_k1 == pytest.approx(result["lens_distortion"]["k1"], rel=1e-6)


def test_the_camera_panel_offers_the_background_choices_only_with_a_lens(scene):
    panels = installed("kanatani_addon.blender.panels")
    image = load_sample("board_lens")
    layout = _draw(panels.KANATANI_PT_camera, _context(image))
    assert ("prop", "KANATANI_PG_lens_settings", "background") in layout.log
    image.kanatani.lens_k1 = 0.0
    layout = _draw(panels.KANATANI_PT_camera, _context(image))
    assert ("prop", "KANATANI_PG_lens_settings", "background") not in layout.log
