# SPDX-License-Identifier: GPL-3.0-or-later
"""Several images: focal-length fusion (Prop. 4, Eqs. 19-21) and relative motion (Eq. 8), with cameras."""

import json
import math

import bpy
import numpy as np
import pytest
from blender_test_support import installed, load_sample, load_truth, max_pixel_error, projected_px

OPS = bpy.ops.kanatani


def _rot(axis, angle):
    c, s = math.cos(angle), math.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i] = R[j, j] = c
    R[i, j], R[j, i] = -s, s
    return R


def _synthetic_view(name, truth, yaw, tilt, distance, tmp_path):
    """A noise-free grid image of the same camera (f, size) as ``truth`` from another pose."""
    width, height = truth["image_size"]
    f = truth["focal_px"]
    # camera looking at the board centre from the given direction (paper's R: rows = scene axes in camera)
    direction = np.array([math.cos(tilt) * math.cos(yaw), math.cos(tilt) * math.sin(yaw), math.sin(tilt)])
    h = distance * direction
    z_cam = -direction  # forward, in scene coordinates
    x_cam = np.cross(z_cam, [0.0, 0.0, 1.0])
    x_cam /= np.linalg.norm(x_cam)
    y_cam = np.cross(z_cam, x_cam)
    cam_axes = np.stack([x_cam, y_cam, z_cam])  # rows: camera axes in the scene
    R = cam_axes.T  # rows: scene axes in camera coordinates
    X = (np.asarray(truth["board_points_3d"]) - h) @ R
    points = [[width / 2 + f * x / z, height / 2 + f * y / z] for x, y, z in X]
    problem = {"image_size": [width, height], "grid": {"points": points, "square_size": truth["square_size"]}}
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(problem))
    image = bpy.data.images.new(name, width, height)
    assert OPS.import_marks(image_name=name, filepath=str(path)) == {"FINISHED"}
    return image, points


def test_fusion_of_noise_free_views_gives_f_and_places_a_camera_each(scene, tmp_path):
    truth = load_truth("board")
    board = load_sample("board")
    second, second_points = _synthetic_view(
        "second", truth, yaw=0.9, tilt=0.8, distance=6.0, tmp_path=tmp_path
    )
    third, _ = _synthetic_view("third", truth, yaw=2.5, tilt=1.0, distance=5.0, tmp_path=tmp_path)
    third.kanatani.include_in_fusion = False
    assert OPS.fuse_focal(resolve_poses=True, place_cameras=True) == {"FINISHED"}
    fused = json.loads(bpy.context.window_manager.kanatani_fused_json)
    assert fused["images"] == ["board.png", "second"]
    assert fused["count"] == 2
    assert fused["focal_px"] == pytest.approx(truth["focal_px"], rel=1e-6)
    assert all(math.isfinite(fused[k]) for k in ("focal_std_px", "focal_std_aposteriori_px"))
    assert third.kanatani.fused_result_json == ""
    for image, points in (
        (board, [tuple(p.co) for p in board.kanatani.grid_points]),
        (second, second_points),
    ):
        pose = json.loads(image.kanatani.fused_result_json)
        assert pose["focal_source"] == "given"
        assert pose["focal_px"] == pytest.approx(fused["focal_px"], rel=1e-12)
        cam_obj = bpy.data.objects[f"{image.name} Camera"]
        bpy.context.view_layer.update()
        got = projected_px(scene, cam_obj, truth["board_points_3d"])  # both images have the same size
        assert max_pixel_error(got, points) < 0.5
    # the fused pose can be applied to the scene camera too
    assert OPS.apply_camera(image_name="second", target="SCENE", use_fused=True) == {"FINISHED"}


def test_fusion_of_real_photos_is_a_weighted_mean(scene):
    names = []
    for sample in ("opencv_left01", "opencv_left02", "opencv_left03"):
        names.append(load_sample(sample).name)
    focals = [json.loads(bpy.data.images[n].kanatani.result_json)["focal_px"] for n in names]
    assert OPS.fuse_focal(resolve_poses=False) == {"FINISHED"}
    fused = json.loads(bpy.context.window_manager.kanatani_fused_json)
    assert min(focals) <= fused["focal_px"] <= max(focals)  # Eq. (19) weights are positive
    assert fused["count"] == 3
    operators = installed("kanatani_addon.blender.operators")
    lo, hi = operators.fused_interval(fused)
    assert (lo, hi) == tuple(fused["focal_ci95_px"])  # the core's interval, as it gave it
    used = operators.fused_uncertainty(fused)
    assert used["equation"] == {"eq20": "Eq. 20", "eq21": "Eq. 21"}[fused["std_source"]]
    assert used["std"] == fused["focal_std_px"] == max(used["eq20"], used["eq21"])  # estimated noise
    # 1.96 sigma, or Student's t for Eq. 21 from three images (4.30 for 2 degrees of freedom)
    factor = 4.3027 if used["equation"] == "Eq. 21" else 1.96
    assert hi - lo == pytest.approx(2 * factor * used["std"], rel=1e-4)


def _record(**kw):
    record = {
        "focal_px": 1000.0,
        "focal_std_px": 4.0,
        "focal_ci95_px": [992.16, 1007.84],
        "focal_std_aposteriori_px": 10.0,
        "count": 3,
        "chi2": 12.5,
        "warnings": [],
        "images": ["a", "b", "c"],
        "noise_known": False,
    }
    record.update(kw)
    return record


def test_which_fused_uncertainty_is_shown(extension):
    operators = installed("kanatani_addon.blender.operators")
    panels = installed("kanatani_addon.blender.panels")
    # A record that does not say which one the core used is not one of fuse_results: nothing is shown.
    with pytest.raises(KeyError):
        operators.fused_uncertainty(_record())
    # Eq. (20): the images' own variances, with the normal interval the core gives.
    given = _record(std_source="eq20", focal_std_apriori_px=4.0, focal_ci95_px=[992.16, 1007.84])
    assert operators.fused_uncertainty(given) == {"std": 4.0, "equation": "Eq. 20", "eq20": 4.0, "eq21": 10.0}
    assert operators.fused_interval(given) == (992.16, 1007.84)
    lines = [text for text, _icon in panels.fusion_lines(given, *operators.fused_interval(given))]
    assert lines == [
        "Fused f  1000.0 px  (3 images)",
        "   95%  992.2 \u2013 1007.8 px  (\u00b11.96\u221aV, Eq. 20)",
        "   Eq. 20: from the images' own uncertainties, Eq. 21 gives \u00b119.6 px",
    ]
    # The core's choice wins, with its own interval (here Student's t for 2 degrees of freedom).
    for source, equation in (("eq21", "Eq. 21"), ("eq20", "Eq. 20")):
        chosen = _record(
            std_source=source, focal_std_px=10.0, focal_std_apriori_px=4.0, focal_ci95_px=[956.973, 1043.027]
        )
        assert operators.fused_uncertainty(chosen)["equation"] == equation, source
        assert operators.fused_interval(chosen) == (956.973, 1043.027)
    chosen = _record(
        std_source="eq21", focal_std_px=10.0, focal_std_apriori_px=4.0, focal_ci95_px=[956.973, 1043.027]
    )
    expected = {"std": 10.0, "equation": "Eq. 21", "eq20": 4.0, "eq21": 10.0}
    assert operators.fused_uncertainty(chosen) == expected
    assert [text for text, _icon in panels.fusion_lines(chosen, *operators.fused_interval(chosen))][1:] == [
        "   95%  957.0 \u2013 1043.0 px  (\u00b14.30\u221aV, Eq. 21)",
        "   Eq. 21: from the spread of the focal lengths, Eq. 20 gives \u00b17.8 px",
    ]
    # A disagreement warning is shown as one, below the numbers.
    warned = _record(
        std_source="eq21",
        focal_std_px=10.0,
        focal_std_apriori_px=4.0,
        focal_ci95_px=[956.973, 1043.027],
        warnings=[
            "The focal lengths disagree more than their uncertainties allow (chi2 = 12.5 "
            "for 2 degrees of freedom); check the lenses."
        ],
    )
    shown = panels.fusion_lines(warned, *operators.fused_interval(warned))
    # the sentence in rows that fit the sidebar (text_rows), the first with the warning icon
    assert shown[3][1] == "ERROR" and shown[3][0].startswith("The focal lengths disagree")
    assert " ".join(text for text, _icon in shown[3:]) == warned["warnings"][0]
    assert all(icon == "BLANK1" for _text, icon in shown[4:]) and len(shown) > 4


def test_fusion_needs_two_images(scene):
    load_sample("board")
    with pytest.raises(RuntimeError, match="at least two images"):
        OPS.fuse_focal()
    assert bpy.context.window_manager.kanatani_fused_json == ""


def test_relative_motion_between_two_views(scene):
    a = load_sample("board")
    b = load_sample("board_portrait")
    ta, tb = load_truth("board"), load_truth("board_portrait")
    assert OPS.relative_motion(image_a=a.name, image_b=b.name, place_cameras=True) == {"FINISHED"}
    motion = json.loads(bpy.context.window_manager.kanatani_motion_json)
    Ra, Rb = np.asarray(ta["rotation"]), np.asarray(tb["rotation"])
    ha, hb = np.asarray(ta["camera_position"]), np.asarray(tb["camera_position"])
    assert np.allclose(motion["rotation"], Ra.T @ Rb, atol=1e-6)
    angle = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(Ra.T @ Rb) - 1) / 2))))
    assert motion["angle_deg"] == pytest.approx(angle, abs=1e-4)
    assert motion["distance"] == pytest.approx(float(np.linalg.norm(hb - ha)), rel=1e-5)
    assert np.allclose(motion["translation"], Ra.T @ (hb - ha), atol=1e-5)
    for image, truth in ((a, ta), (b, tb)):
        cam_obj = bpy.data.objects[f"{image.name} Camera"]
        assert np.allclose(np.asarray(cam_obj.matrix_world.translation), truth["camera_position"], atol=1e-5)
    with pytest.raises(RuntimeError, match="two different images"):
        OPS.relative_motion(image_a=a.name, image_b=a.name)
    with pytest.raises(RuntimeError, match="no image named"):
        OPS.relative_motion(image_a=a.name, image_b="nope")
