# SPDX-License-Identifier: GPL-3.0-or-later
"""The main path through the installed extension: sample or marks -> solve -> apply -> the camera matches.

The decisive check: the board's 3-D points, projected through the Blender camera with
``world_to_camera_view``, land on the marked image points within 0.5 px (noise-free samples).
"""

import json

import bpy
import pytest
from blender_test_support import (
    call_error,
    installed,
    load_problem,
    load_sample,
    load_truth,
    max_pixel_error,
    projected_px,
)

TOLERANCE_PX = 0.5


def _unit_settings(scene):
    u = scene.unit_settings
    return (u.system, u.scale_length, u.length_unit, u.system_rotation, u.use_separate)


def _board_world_points(image):
    board = bpy.data.objects[f"{image.name} Board"]
    return [board.matrix_world @ v.co for v in board.data.vertices]


def _grid_marks(image):
    return [tuple(p.co) for p in image.kanatani.grid_points]


@pytest.mark.parametrize("sample,folder", [("board", "board"), ("board_portrait", "board_portrait")])
def test_sample_solve_apply_projects_onto_the_marks(scene, sample, folder):
    truth = load_truth(folder)
    units = _unit_settings(scene)
    image = load_sample(sample)
    settings = image.kanatani
    width, height = truth["image_size"]
    assert tuple(image.size) == (width, height)
    assert settings.mode == "GRID" and all(p.is_set for p in settings.grid_points)
    assert image.use_fake_user and image.packed_file is not None
    assert settings.result_json and not settings.error  # solved live on load

    assert bpy.ops.kanatani.solve(image_name=image.name) == {"FINISHED"}
    result = json.loads(settings.result_json)
    # Blender stores the marks as 32-bit floats (~3e-5 px at 1000 px), hence 1e-6 rather than 1e-9
    assert result["focal_px"] == pytest.approx(truth["focal_px"], rel=1e-6)

    assert bpy.ops.kanatani.apply_camera(image_name=image.name, target="SCENE", add_board=True) == {
        "FINISHED"
    }
    cam_obj = scene.camera
    cam = cam_obj.data
    assert cam_obj.name == "Camera"
    assert cam.lens_unit == "MILLIMETERS" and cam.type == "PERSP"
    assert cam.sensor_width == pytest.approx(36.0)  # kept
    assert cam.lens == pytest.approx(truth["lens_mm"], rel=1e-6)
    assert cam.shift_x == pytest.approx(0.0, abs=1e-9) and cam.shift_y == pytest.approx(0.0, abs=1e-9)
    render = scene.render
    assert (render.resolution_x, render.resolution_y, render.resolution_percentage) == (width, height, 100)
    assert (render.pixel_aspect_x, render.pixel_aspect_y) == (1.0, 1.0)
    assert cam.show_background_images
    backgrounds = [bg for bg in cam.background_images if bg.image == image]
    assert len(backgrounds) == 1
    bg = backgrounds[0]
    assert bg.show_background_image and bg.alpha == 1.0 and bg.frame_method == "STRETCH"
    assert _unit_settings(scene) == units  # never touched

    bpy.context.view_layer.update()
    got = projected_px(scene, cam_obj, _board_world_points(image))
    assert max_pixel_error(got, _grid_marks(image)) < TOLERANCE_PX
    assert max_pixel_error(got, truth["board_points_px"]) < TOLERANCE_PX
    # the pose itself, from the truth (matrix_world is single precision too)
    position = cam_obj.matrix_world.translation
    assert max(abs(a - b) for a, b in zip(position, truth["camera_position"], strict=True)) < 1e-5

    # applying twice changes nothing more: the background entry and the board are reused
    assert bpy.ops.kanatani.apply_camera(image_name=image.name, target="SCENE", add_board=True) == {
        "FINISHED"
    }
    assert len([bg for bg in cam.background_images if bg.image == image]) == 1
    assert len([o for o in bpy.data.objects if o.name.startswith(f"{image.name} Board")]) == 1


def test_marks_through_operators_grid(scene):
    """Click the nine points through kanatani.set_grid_point on a photo, then solve and apply."""
    truth = load_truth("board")
    problem = load_problem("board", "board.problem.json")
    image = bpy.data.images.new("photo", *truth["image_size"])
    settings = image.kanatani
    settings.mode = "GRID"
    assert len(settings.grid_points) == 9
    for point in problem["grid"]["points"]:  # index -1: the next point, as the tool clicks them in order
        assert bpy.ops.kanatani.set_grid_point(image_name=image.name, co=point) == {"FINISHED"}
    assert all(p.is_set for p in settings.grid_points)
    assert image.use_fake_user  # so that it is saved although nothing else uses it
    assert bpy.ops.kanatani.solve(image_name=image.name) == {"FINISHED"}
    assert bpy.ops.kanatani.apply_camera(image_name=image.name, add_board=True) == {"FINISHED"}
    bpy.context.view_layer.update()
    got = projected_px(scene, scene.camera, _board_world_points(image))
    assert max_pixel_error(got, problem["grid"]["points"]) < TOLERANCE_PX


def test_marks_through_operators_lines_with_scale(scene):
    """Line sets marked with add_line_set/add_line, the scale with set_reference_point; camera to scale."""
    truth = load_truth("board")
    problem = load_problem("board", "board_lines.problem.json")
    image = bpy.data.images.new("photo", *truth["image_size"])
    for key in ("x", "y"):
        assert bpy.ops.kanatani.add_line_set(image_name=image.name, axis=key.upper()) == {"FINISHED"}
        for seg in problem["lines"][key]:
            assert bpy.ops.kanatani.add_line(image_name=image.name, p1=seg[:2], p2=seg[2:]) == {"FINISHED"}
    settings = image.kanatani
    assert [s.axis for s in settings.line_sets] == ["X", "Y"]
    assert [len(s.lines) for s in settings.line_sets] == [3, 3]
    # without a reference the camera is placed at distance 10 and the result says so
    result = json.loads(settings.result_json)
    assert result["camera_position"] is None
    scale = problem["scale"]
    assert bpy.ops.kanatani.set_reference_point(
        image_name=image.name, which="ORIGIN", co=scale["origin"]
    ) == {"FINISHED"}
    assert bpy.ops.kanatani.set_reference_point(image_name=image.name, which="POINT", co=scale["point"]) == {
        "FINISHED"
    }
    settings.reference_distance = scale["distance"]
    assert settings.reference == "SCALE"
    result = json.loads(settings.result_json)  # live solve after the setting changed
    assert result["camera_position"] == pytest.approx(truth["camera_position"], abs=1e-5)  # float32 marks

    assert bpy.ops.kanatani.apply_camera(image_name=image.name, target="NEW", add_board=True) == {"FINISHED"}
    cam_obj = bpy.data.objects["photo Camera"]
    assert scene.camera == cam_obj
    assert bpy.data.objects["photo Board"].type == "EMPTY"
    bpy.context.view_layer.update()
    got = projected_px(scene, cam_obj, truth["board_points_3d"])
    assert max_pixel_error(got, truth["board_points_px"]) < TOLERANCE_PX
    # NEW means this image's own camera: applying again updates it, no second camera
    assert bpy.ops.kanatani.apply_camera(image_name=image.name, target="NEW") == {"FINISHED"}
    assert len([o for o in bpy.data.objects if o.type == "CAMERA"]) == 2  # the default one + the image's


def test_edit_operators(scene):
    image = bpy.data.images.new("photo", 1000, 800)
    name = image.name
    ops = bpy.ops.kanatani
    assert ops.add_line(image_name=name, p1=(10, 10), p2=(200, 20)) == {"FINISHED"}  # creates the X set
    settings = image.kanatani
    assert [s.axis for s in settings.line_sets] == ["X"]
    assert ops.add_line(image_name=name, p1=(10, 50), p2=(200, 70)) == {"FINISHED"}
    assert ops.move_endpoint(image_name=name, set_index=0, line_index=1, endpoint=1, co=(300, 90)) == {
        "FINISHED"
    }
    assert tuple(settings.line_sets[0].lines[1].p2) == (300.0, 90.0)
    assert tuple(settings.line_sets[0].lines[1].p1) == (10.0, 50.0)
    assert ops.move_endpoint(image_name=name, set_index=0, line_index=0, endpoint=0, co=(5, 6)) == {
        "FINISHED"
    }
    assert tuple(settings.line_sets[0].lines[0].p1) == (5.0, 6.0)
    assert ops.add_line_set(image_name=name) == {"FINISHED"}  # next free axis
    assert [s.axis for s in settings.line_sets] == ["X", "Y"] and settings.active_set_index == 1
    assert ops.add_line(image_name=name, p1=(500, 10), p2=(400, 300)) == {"FINISHED"}
    assert len(settings.line_sets[1].lines) == 1
    assert ops.remove_line(image_name=name, set_index=0, line_index=0) == {"FINISHED"}
    assert len(settings.line_sets[0].lines) == 1
    assert tuple(settings.line_sets[0].lines[0].p2) == (300.0, 90.0)
    assert ops.remove_line_set(image_name=name, set_index=1) == {"FINISHED"}
    assert [s.axis for s in settings.line_sets] == ["X"]
    assert ops.clear_marks(image_name=name, what="LINES") == {"FINISHED"}
    assert len(settings.line_sets) == 1 and len(settings.line_sets[0].lines) == 0
    settings.mode = "GRID"
    assert ops.set_grid_point(image_name=name, index=4, co=(1, 2)) == {"FINISHED"}
    assert settings.grid_points[4].is_set and tuple(settings.grid_points[4].co) == (1.0, 2.0)
    assert installed("kanatani_addon.blender.properties").next_grid_point(settings) == 0
    assert ops.set_grid_point(image_name=name, index=4, clear=True) == {"FINISHED"}
    assert not settings.grid_points[4].is_set
    assert ops.clear_marks(image_name=name) == {"FINISHED"}
    assert settings.result_json == "" and settings.error == ""


def test_demo_path_in_an_empty_file(empty_scene, tmp_path):
    """What scripts/demo.py does: no scene camera, a new one, all by image_name without an Image Editor."""
    scene = empty_scene
    assert scene.camera is None
    image = load_sample("board")
    assert bpy.ops.kanatani.solve(image_name=image.name) == {"FINISHED"}
    assert bpy.ops.kanatani.apply_camera(image_name=image.name, target="NEW", add_board=True) == {"FINISHED"}
    assert scene.camera is not None and scene.camera.name == f"{image.name} Camera"
    path = str(tmp_path / "calibrated.blend")
    assert bpy.ops.wm.save_as_mainfile(filepath=path) == {"FINISHED"}
    bpy.ops.wm.open_mainfile(filepath=path)
    image = bpy.data.images["board.png"]
    assert image.has_data or image.packed_file is not None
    assert tuple(image.size) == (1280, 960)  # packed: readable without the add-on folder
    assert bpy.context.scene.camera.data.background_images[0].image == image


def test_live_solve_off_keeps_the_result_until_solve(scene):
    image = load_sample("board")
    settings = image.kanatani
    problem = installed("kanatani_addon.blender.problem")
    settings.live_solve = False
    old = settings.result_json
    assert problem.result_is_current(image)
    assert bpy.ops.kanatani.set_grid_point(image_name=image.name, index=0, co=(300.0, 440.0)) == {"FINISHED"}
    assert settings.result_json == old
    assert not problem.result_is_current(image)
    # apply re-solves a stale result rather than applying old numbers
    assert bpy.ops.kanatani.apply_camera(image_name=image.name) == {"FINISHED"}
    assert problem.result_is_current(image)
    assert settings.result_json != old


def test_sample_ids_from_the_index_and_from_the_folders(scene):
    operators = installed("kanatani_addon.blender.operators")
    ids = [sample_id for sample_id, _problem, _image in operators.list_samples()]
    assert ids[:4] == ["board", "board_lines", "board_portrait", "board_portrait_lines"]
    # the OpenCV photos (Apache-2.0) are not in the zip, so Load Sample does not offer them
    assert ids == [
        "board",
        "board_lines",
        "board_portrait",
        "board_portrait_lines",
        "board_lens",
        "board_lens_lines",
    ]
    assert "There is no sample 'opencv_left11'" in call_error(
        bpy.ops.kanatani.load_sample, sample="opencv_left11"
    )
    a = load_sample("board")
    assert bpy.ops.kanatani.load_sample(sample="board/board") == {"FINISHED"}
    photos = [i for i in bpy.data.images if i.type == "IMAGE"]
    assert photos == [a]  # the same file, loaded once


def test_switching_overrides_on_starts_from_sensible_values(scene):
    image = load_sample("board")
    settings = image.kanatani
    f = json.loads(settings.result_json)["focal_px"]
    settings.use_known_focal = True
    assert settings.focal_px == pytest.approx(f, rel=1e-6)
    assert json.loads(settings.result_json)["focal_source"] == "given"
    assert settings.error == ""
    photo = bpy.data.images.new("photo", 800, 600)
    photo.kanatani.use_principal_point = True
    assert tuple(photo.kanatani.principal_point) == (400.0, 300.0)
