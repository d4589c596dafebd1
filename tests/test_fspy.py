# SPDX-License-Identifier: GPL-3.0-or-later
"""Import of fSpy projects (kanatani_addon.io.fspy) and the import-fspy command.

The check of the issue: a two-vanishing-point project gives exactly fSpy's own focal length (1e-9 relative)
and the same camera rotation, against the camera fSpy stored in real projects and against fSpy's math
written independently in tests/fspy_synth.py for synthetic ones.
"""

import copy
import json
import math
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from fspy_synth import (  # noqa: E402
    add_reference,
    base_state,
    fspy_bytes,
    fspy_reference,
    image_bytes,
    look_at,
    project,
    synthetic_project,
)

from kanatani_addon.io import fspy  # noqa: E402
from kanatani_addon.nvector import CalibrationError, solve_problem  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "tests" / "data" / "fspy"
REAL = {  # name: (W, H) that fSpy solved for
    "shifted_landscape": (2592, 1728),
    "shifted_portrait": (1728, 2592),
    "fspy_github_bug_5": (4032, 3024),
}


def _write(tmp_path, name, data):
    path = tmp_path / name
    path.write_bytes(data)
    return path


def _real_project(tmp_path, name):
    """The real state of ``name`` in a .fspy file with a blank photo of the size fSpy solved for."""
    state = json.loads((DATA / f"{name}.state.json").read_text(encoding="utf-8"))
    W, H = REAL[name]
    return state, _write(tmp_path, f"{name}.fspy", fspy_bytes(state, image_bytes(W, H)))


def _rotation(matrix):
    return np.array(matrix, float)[:3, :3]


# --- fSpy's own results -------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["shifted_landscape", "shifted_portrait"])
def test_real_projects_give_fspys_stored_focal_length_and_rotation(tmp_path, name):
    state, path = _real_project(tmp_path, name)
    project, imported = fspy.import_fspy(str(path))
    assert project.image_size == REAL[name]
    assert imported.mode == "two_vp"
    stored = imported.fspy_camera
    assert stored is not None and stored["image_size"] == list(REAL[name])
    result = solve_problem(imported.problem)
    assert result["focal_px"] == pytest.approx(stored["focal_px"], rel=1e-9)
    np.testing.assert_allclose(
        _rotation(result["camera_matrix_world"]), _rotation(stored["camera_matrix_world"]), rtol=0, atol=1e-9
    )
    np.testing.assert_allclose(result["principal_point"], stored["principal_point"], rtol=0, atol=1e-6)
    # no sign had to be repaired by the core: the axes signs already make a right-handed frame
    assert not any("left-handed" in w for w in result["warnings"])
    # the reference written from Guillou et al. agrees with what fSpy stored (so it can judge new files)
    f_ref, pp_ref, rot_ref, _ = fspy_reference(state, *REAL[name])
    assert f_ref == pytest.approx(stored["focal_px"], rel=1e-12)
    np.testing.assert_allclose(rot_ref, _rotation(stored["camera_matrix_world"]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(pp_ref, stored["principal_point"], rtol=0, atol=1e-8)


def test_stored_vanishing_points_are_the_marks_intersections(tmp_path):
    """fSpy's image-plane coordinates convert to our pixels: its stored vanishing points are where the
    imported lines of each set meet."""
    _, path = _real_project(tmp_path, "shifted_portrait")
    _, imported = fspy.import_fspy(str(path))
    stored = imported.fspy_camera
    keys = [axis[1].lower() for axis in stored["vanishing_point_axes"]]
    for key, vp in zip(keys, stored["vanishing_points_px"], strict=True):
        (x1, y1, x2, y2), (x3, y3, x4, y4) = imported.problem["lines"][key]
        l1 = np.cross([x1, y1, 1.0], [x2, y2, 1.0])
        l2 = np.cross([x3, y3, 1.0], [x4, y4, 1.0])
        m = np.cross(l1, l2)
        np.testing.assert_allclose(m[:2] / m[2], vp, rtol=1e-9)


def test_a_vanishing_point_near_infinity_is_refused_where_fspy_gives_a_number(tmp_path):
    """fSpy's fspy_github_bug_5 project has its second vanishing point 12 image widths away, from lines a
    few hundred pixels long: fSpy reports f, the core says f is undetermined at the assumed 1 px noise."""
    _, path = _real_project(tmp_path, "fspy_github_bug_5")
    project, imported = fspy.import_fspy(str(path))
    assert project.image_format == "png"
    assert imported.fspy_camera["focal_px"] == pytest.approx(1.8251018650552107 * 2016)
    assert any("reference distance (17 millimeters along X) was left out" in n for n in imported.notes)
    assert any("axis signs follow fSpy's assignment unchecked" in n for n in imported.notes)
    with pytest.raises(CalibrationError, match="undetermined"):
        solve_problem(imported.problem)


CAMERAS = {
    # name: (W, H, f, principal point, camera position)
    "landscape": (1200, 800, 950.0, (600.0, 400.0), (6.0, -7.5, 4.0)),
    "portrait": (600, 900, 700.0, (300.0, 450.0), (-5.0, -6.0, 3.5)),
    "off_centre": (1000, 750, 1100.0, (540.25, 351.5), (7.0, 5.0, -3.0)),
}
ASSIGNMENTS = [
    ("xPositive", "yPositive"),
    ("xNegative", "zNegative"),
    ("yPositive", "zNegative"),
    ("zPositive", "xNegative"),
    ("yNegative", "xPositive"),
]


@pytest.mark.parametrize("camera", list(CAMERAS))
@pytest.mark.parametrize("axes", ASSIGNMENTS)
@pytest.mark.parametrize("quad", [False, True])
def test_synthetic_two_vp_projects_give_fspys_focal_length_and_rotation(tmp_path, camera, axes, quad):
    W, H, f, pp, position = CAMERAS[camera]
    R = look_at(position)
    pp_mode = "Manual" if camera == "off_centre" else "Default"
    state, photo, _ = synthetic_project(W, H, f, pp, R, np.array(position), *axes, pp_mode=pp_mode, quad=quad)
    path = _write(tmp_path, "synthetic.fspy", fspy_bytes(state, photo))
    project, imported = fspy.import_fspy(str(path))
    assert project.image_size == (W, H) and project.image_format == "png"
    result = solve_problem(imported.problem)
    f_ref, pp_ref, rot_ref, _ = fspy_reference(state, W, H)
    assert f_ref == pytest.approx(f, rel=1e-9)  # fSpy is exact on exact marks too
    assert result["focal_px"] == pytest.approx(f_ref, rel=1e-9)
    np.testing.assert_allclose(_rotation(result["camera_matrix_world"]), rot_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(result["principal_point"], pp, rtol=0, atol=1e-9)
    assert not any("left-handed" in w or "against" in w for w in result["warnings"])


def test_fspys_axis_signs_win_over_the_cores_defaults(tmp_path):
    """The core's default signs put Z = X x Y towards the camera; fSpy lets the user choose the sign of each
    vanishing point's axis, so one of yPositive and yNegative disagrees with the default, and the import
    reverses a set so that the rotation is fSpy's either way."""
    W, H, f, pp, position = 1200, 800, 900.0, (600.0, 400.0), (6.0, -7.0, 3.0)
    R = look_at(position)
    differs = []
    for a2 in ("yPositive", "yNegative"):
        state, photo, _ = synthetic_project(W, H, f, pp, R, np.array(position), "xPositive", a2)
        path = _write(tmp_path, f"{a2}.fspy", fspy_bytes(state, photo))
        _, imported = fspy.import_fspy(str(path))
        _, _, rot_ref, _ = fspy_reference(state, W, H)
        plain = dict(imported.problem, axes={"x": "+X", "y": "+Y"})
        differs.append(np.abs(_rotation(solve_problem(plain)["camera_matrix_world"]) - rot_ref).max() > 1.0)
        got = _rotation(solve_problem(imported.problem)["camera_matrix_world"])
        np.testing.assert_allclose(got, rot_ref, rtol=0, atol=1e-9)
        assert imported.problem["axes"] == {"x": "+X", "y": "-Y" if differs[-1] else "+Y"}
    assert sorted(differs) == [False, True]


@pytest.mark.parametrize("camera", ["landscape", "portrait"])
def test_principal_point_from_the_third_vanishing_point(tmp_path, camera):
    W, H, f, _, position = CAMERAS[camera]
    pp = (W / 2 + 37.0, H / 2 - 21.0)  # the orthocentre of exact vanishing points is the true one
    R = look_at(position)
    state, photo, _ = synthetic_project(
        W, H, f, pp, R, np.array(position), "xNegative", "zPositive", pp_mode="FromThirdVanishingPoint"
    )
    path = _write(tmp_path, "third.fspy", fspy_bytes(state, photo))
    _, imported = fspy.import_fspy(str(path))
    problem = imported.problem
    assert sorted(problem["lines"]) == ["x", "y", "z"]
    assert "estimate_principal_point" not in problem
    np.testing.assert_allclose(problem["principal_point"], pp, rtol=0, atol=1e-8)
    result = solve_problem(problem)
    f_ref, pp_ref, rot_ref, _ = fspy_reference(state, W, H)
    assert result["focal_px"] == pytest.approx(f_ref, rel=1e-9)
    np.testing.assert_allclose(_rotation(result["camera_matrix_world"]), rot_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(pp_ref, pp, rtol=0, atol=1e-8)


# --- what is imported, and how ------------------------------------------------------------------------------


def test_relative_coordinates_become_pixels_without_a_half_pixel_shift():
    """fSpy's relative (0, 0) is the top-left corner of the image and (1, 1) the bottom-right corner, as
    in our pixels; the aspect does not enter."""
    state = base_state()
    W, H = 640, 360
    seg1 = [[{"x": 0.0, "y": 0.0}, {"x": 1.0, "y": 0.25}], [{"x": 0.0, "y": 1.0}, {"x": 1.0, "y": 0.75}]]
    seg2 = [[{"x": 0.125, "y": 0.5}, {"x": 0.0, "y": 0.0625}], [{"x": 0.875, "y": 0.5}, {"x": 1.0, "y": 0.0}]]
    state["controlPointsStateBase"]["firstVanishingPoint"]["lineSegments"] = seg1
    state["controlPointsState2VP"]["secondVanishingPoint"]["lineSegments"] = seg2
    state["controlPointsStateBase"]["origin"] = {"x": 0.5, "y": 0.75}
    imported = fspy.problem_from_fspy(state, (W, H))
    problem = imported.problem
    assert problem["image_size"] == [640, 360]
    assert problem["origin"] == [320.0, 270.0]
    # both x lines drawn towards their vanishing point (to the right, where they meet)
    assert problem["lines"]["x"] == [[0.0, 0.0, 640.0, 90.0], [0.0, 360.0, 640.0, 270.0]]
    # the y lines spread upwards, so they meet below the image, at (336, 684): each is drawn downwards
    assert problem["lines"]["y"] == [[0.0, 22.5, 80.0, 180.0], [640.0, 0.0, 560.0, 180.0]]
    assert "principal_point" not in problem  # fSpy's default is the image centre, ours too


def test_manual_principal_point_and_origin(tmp_path):
    state = base_state()
    state["calibrationSettings2VP"]["principalPointMode"] = "Manual"
    state["controlPointsStateBase"]["principalPoint"] = {"x": 0.45, "y": 0.55}
    problem = fspy.problem_from_fspy(state, (800, 600)).problem
    assert problem["principal_point"] == [0.45 * 800, 0.55 * 600]


def test_one_vp_project_as_fspy_saved_it(tmp_path):
    """fSpy's own '1 vp control test.fspy', unchanged: one set, fSpy's focal length in pixels (50 mm on a
    20 x 10 mm sensor, the sensor's width along the photo's long side: 50 / 20 * 400 = 1000 px), the
    origin, and notes for what is left out."""
    project, imported = fspy.import_fspy(str(DATA / "one_vp_control_test.fspy"))
    assert project.image_format == "jpeg" and project.image_size == (400, 364)
    assert imported.mode == "one_vp" and imported.fspy_camera is None
    problem = imported.problem
    state = project.state
    assert problem["focal_px"] == 1000.0
    assert list(problem["lines"]) == ["x"] and problem["axes"] == {"x": "-X"}  # fSpy: xNegative
    segments = state["controlPointsStateBase"]["firstVanishingPoint"]["lineSegments"]
    expected = [sorted([p["x"] * 400, p["y"] * 364] for p in seg) for seg in segments]
    assert [sorted([line[:2], line[2:]]) for line in problem["lines"]["x"]] == expected
    origin = state["controlPointsStateBase"]["origin"]
    assert problem["origin"] == [origin["x"] * 400, origin["y"] * 364]
    assert any("horizon" in n and "left out" in n for n in imported.notes)
    assert any("proportions differ" in n for n in imported.notes)  # 400 x 364 on a 2:1 sensor
    with pytest.raises(CalibrationError, match="at least two line sets"):
        solve_problem(problem)


def test_one_vp_focal_length_from_a_preset_sensor():
    state = base_state("OneVanishingPoint")
    state["calibrationSettings1VP"] = {"principalPointMode": "Manual", "absoluteFocalLength": 35}
    state["calibrationSettingsBase"]["cameraData"] = {
        "presetId": "some_camera",
        "presetData": {"displayName": "Some camera", "sensorWidth": 23.5, "sensorHeight": 15.6},
        "customSensorWidth": 36,
        "customSensorHeight": 24,
    }
    state["controlPointsStateBase"]["principalPoint"] = {"x": 0.5, "y": 0.25}
    imported = fspy.problem_from_fspy(state, (1000, 1500))  # a portrait photo from a landscape sensor
    assert imported.problem["focal_px"] == pytest.approx(35 / 23.5 * 1500, rel=1e-15)
    assert imported.problem["principal_point"] == [500.0, 375.0]
    # a preset without its sensor data (old files): the focal length is left to the user
    state["calibrationSettingsBase"]["cameraData"]["presetData"] = None
    imported = fspy.problem_from_fspy(state, (1000, 1500))
    assert "focal_px" not in imported.problem
    assert any("Known Focal Length" in n for n in imported.notes)


@pytest.mark.parametrize(
    "ref_axis, foot, handles, unit, per_metre, vp_axes, pp_mode",
    [
        ("zPositive", (1.3, 0.4, 0.0), (0.25, 1.65), "Meters", 1.0, "xy", "Default"),
        ("zPositive", (-0.5, 2.0, 0.0), (1.0, 0.1), "Centimeters", 100.0, "xy", "Default"),
        ("xPositive", (0.0, 1.1, 0.7), (-0.4, 1.5), "Feet", 1 / 0.3048, "xy", "Default"),
        ("yPositive", (0.9, 0.0, 0.3), (0.2, 1.2), "Millimeters", 1000.0, "xy", "Default"),
        ("xPositive", (0.0, 0.6, 0.9), (0.3, 1.4), "Meters", 1.0, "zy", "Default"),
        ("yPositive", (0.9, 0.0, 0.3), (0.2, 1.2), "Inches", 1 / 0.0254, "zx", "FromThirdVanishingPoint"),
    ],
)
def test_reference_distance_becomes_a_scale_that_gives_the_true_camera_position(
    tmp_path, ref_axis, foot, handles, unit, per_metre, vp_axes, pp_mode
):
    """fSpy's reference: the anchor is the image of a point of the plane across the axis (through the
    origin), the two handles are images of points above it along the axis, at the given distance apart.
    Imported as a scale, Eq. (9) puts the camera at its true position (metres)."""
    W, H, f, pp, position = CAMERAS["landscape"]
    R, h = look_at(position), np.array(position)
    # the signs a user picks in fSpy so that its frame is the true one: +X and +Y towards the vanishing
    # points in front of the camera or away from them
    a1, a2 = (k + ("Positive" if R["xyz".index(k), 2] > 0 else "Negative") for k in vp_axes)
    state, photo, _ = synthetic_project(W, H, f, pp, R, h, a1, a2, pp_mode=pp_mode)
    _, _, rot_ref, _ = fspy_reference(state, W, H)
    np.testing.assert_allclose(rot_ref, R @ np.diag([1, -1, -1]), atol=1e-9)
    add_reference(state, W, H, f, pp, R, h, ref_axis, foot, handles, unit, per_metre)
    imported = fspy.problem_from_fspy(state, (W, H))
    problem = imported.problem
    assert "origin" not in problem and problem["scale"]["origin"] == pytest.approx(
        list(project(R, h, f, pp, [[0, 0, 0]])[0])
    )
    assert any("became the scale" in n for n in imported.notes)
    result = solve_problem(problem)
    np.testing.assert_allclose(result["camera_position"], h, rtol=1e-9)
    # the derived point lies a quarter of the image's long side from the origin, on the first set's axis
    scale = problem["scale"]
    assert math.dist(scale["point"], scale["origin"]) == pytest.approx(0.25 * W, rel=1e-9)


def test_reference_distance_reproduces_fspys_stored_camera_position():
    """On fSpy's real fspy_github_bug_5 project (17 mm along +X): the core refuses its marks (a vanishing
    point within noise of infinity), so the scale is made from fSpy's own stored f, principal point and
    rotation; Eq. (9) on that scale puts the camera where fSpy stored it (fSpy's units are millimetres)."""
    from kanatani_addon.nvector.pose import camera_position, origin_distance

    state = json.loads((DATA / "fspy_github_bug_5.state.json").read_text(encoding="utf-8"))
    W, H = REAL["fspy_github_bug_5"]
    stored = state["cameraParameters"]
    L = max(W, H) / 2
    f = stored["relativeFocalLength"] * L
    pp = [W / 2 + stored["principalPoint"]["x"] * L, H / 2 - stored["principalPoint"]["y"] * L]
    M = np.array(stored["cameraTransform"]["rows"])
    R = M[:3, :3] @ np.diag([1, -1, -1])  # the paper's R: rows are fSpy's axes in the camera frame

    def fspys_solution(problem):
        return {"focal_px": f, "principal_point": pp, "axes_camera": R.tolist()}

    imported = fspy.problem_from_fspy(state, (W, H), solve=fspys_solution)
    scale = imported.problem["scale"]

    def m(p):
        v = np.array([p[0] - pp[0], p[1] - pp[1], f])
        return v / np.linalg.norm(v)

    # the sets are y and z, so Eq. (9) uses the Y-Z plane, whose normal is X
    r0 = origin_distance(m(scale["origin"]), m(scale["point"]), R[0], scale["distance"])
    np.testing.assert_allclose(camera_position(R, m(scale["origin"]), r0) * 1000.0, M[:3, 3], rtol=1e-9)


def test_reference_distance_in_one_vp_mode_is_left_out():
    state = base_state("OneVanishingPoint")
    state["calibrationSettingsBase"]["referenceDistanceAxis"] = "zPositive"
    state["calibrationSettingsBase"]["referenceDistance"] = 2.5
    imported = fspy.problem_from_fspy(state, (800, 600))
    assert "scale" not in imported.problem and "origin" in imported.problem
    assert any("reference distance (2.5 meters along Z) was left out" in n for n in imported.notes)


# --- bad files ----------------------------------------------------------------------------------------------


def _good_bytes():
    state, photo, _ = synthetic_project(
        400, 300, 380.0, (200.0, 150.0), look_at((5, -6, 3)), np.array([5, -6, 3])
    )
    return state, photo


def _bad(data, fragment, tmp_path):
    path = _write(tmp_path, "bad.fspy", data)
    with pytest.raises(CalibrationError) as info:
        fspy.import_fspy(str(path))
    message = str(info.value)
    assert fragment in message, message
    assert message.endswith(".") and "\n" not in message
    return message


def test_files_that_are_not_fspy_projects(tmp_path):
    state, photo = _good_bytes()
    good = fspy_bytes(state, photo)
    _bad(b"", "is not an fSpy project", tmp_path)
    _bad(b"PK\x03\x04 a zip file, not a project", 'does not start with the bytes "fspy"', tmp_path)
    _bad(b"\x89PNG\r\n\x1a\n", "is not an fSpy project", tmp_path)
    _bad(good[:10], "truncated: it has 10 bytes, fewer than the 16", tmp_path)
    _bad(fspy_bytes(state, photo, version=2), "file version 2; only version 1", tmp_path)
    _bad(good[:-1], "truncated: its header announces", tmp_path)
    _bad(good[: 16 + 20], "truncated", tmp_path)
    with pytest.raises(CalibrationError, match="does not exist"):
        fspy.import_fspy(str(tmp_path / "missing.fspy"))
    with pytest.raises(CalibrationError, match="is a folder"):
        fspy.import_fspy(str(tmp_path))


def test_damaged_states(tmp_path):
    state, photo = _good_bytes()
    _bad(fspy_bytes(b"{not json", photo), "is not valid JSON", tmp_path)
    _bad(fspy_bytes(b"\xff\xfe{}", photo), "is not valid JSON", tmp_path)
    _bad(fspy_bytes(b"[1, 2]", photo), "is not a JSON object", tmp_path)
    _bad(fspy_bytes(b'{"a": NaN}', photo), "is not valid JSON", tmp_path)
    _bad(fspy_bytes(b"[" * 100000 + b"]" * 100000, photo), "damaged", tmp_path)
    _bad(fspy_bytes(state, b""), "holds no image", tmp_path)
    _bad(fspy_bytes(state, b"GIF89a\x10\x00\x10\x00" + bytes(40)), "is not PNG, JPEG, WebP or BMP", tmp_path)

    def broken(edit, fragment):
        s = copy.deepcopy(state)
        edit(s)
        return _bad(fspy_bytes(s, photo), fragment, tmp_path)

    msg = broken(lambda s: s.pop("controlPointsStateBase"), "controlPointsStateBase.firstVanishingPoint")
    assert msg.startswith("The fSpy project 'bad.fspy' is damaged") and "save it again in fSpy" in msg
    broken(lambda s: s["globalSettings"].update(calibrationMode="ThreeVanishingPoints"), "calibrationMode")
    broken(
        lambda s: s["controlPointsStateBase"]["firstVanishingPoint"]["lineSegments"].pop(),
        "does not hold two lines",
    )
    broken(
        lambda s: s["controlPointsStateBase"]["firstVanishingPoint"]["lineSegments"][0][0].update(x="0.5"),
        "lineSegments[0][0].x is not a number",
    )
    broken(
        lambda s: s["controlPointsStateBase"]["firstVanishingPoint"]["lineSegments"][1][1].update(y=True),
        "lineSegments[1][1].y is not a number",
    )
    broken(
        lambda s: s["controlPointsStateBase"]["firstVanishingPoint"]["lineSegments"][1][1].update(y=1e300),
        "far outside the image",
    )
    broken(
        lambda s: s["calibrationSettingsBase"].update(firstVanishingPointAxis="up"), "not one of fSpy's axes"
    )
    broken(
        lambda s: s["calibrationSettingsBase"].update(secondVanishingPointAxis="xNegative"), "both vanishing"
    )
    broken(lambda s: s["calibrationSettings2VP"].update(principalPointMode="Auto"), "principalPointMode")
    broken(
        lambda s: s["controlPointsStateBase"].update(origin=[0.5, 0.5]),
        "controlPointsStateBase.origin is not an object",
    )


def test_extra_bytes_after_the_image_are_ignored_with_a_note(tmp_path):
    state, photo = _good_bytes()
    path = _write(tmp_path, "extra.fspy", fspy_bytes(state, photo) + b"\x00" * 7)
    project, imported = fspy.import_fspy(str(path))
    assert project.image_bytes == photo
    assert any("7 bytes after the image" in n for n in imported.notes)


def test_a_damaged_stored_camera_is_only_a_note(tmp_path):
    state, photo = _good_bytes()
    state["cameraParameters"] = {"relativeFocalLength": "wide"}
    _, imported = fspy.import_fspy(str(_write(tmp_path, "cam.fspy", fspy_bytes(state, photo))))
    assert imported.fspy_camera is None
    assert any("stored camera" in n for n in imported.notes)


# --- image headers ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "fmt, options",
    [
        ("PNG", {}),
        ("JPEG", {}),
        ("JPEG", {"progressive": True}),
        ("BMP", {}),
        ("WEBP", {}),
        ("WEBP", {"lossless": True}),
    ],
)
def test_image_sizes_from_headers(fmt, options):
    import io

    from PIL import Image

    for W, H in ((37, 23), (640, 480), (300, 1001)):
        buf = io.BytesIO()
        Image.new("RGB", (W, H), (90, 120, 30)).save(buf, format=fmt, **options)
        kind, size = fspy.image_format_and_size(buf.getvalue())
        assert kind == {"WEBP": "webp", "JPEG": "jpeg"}.get(fmt, fmt.lower())
        assert size == (W, H)


def test_unreadable_image_headers():
    assert fspy.image_format_and_size(b"") == (None, None)
    assert fspy.image_format_and_size(b"\x89PNG\r\n\x1a\n\x00\x00") == (None, None)
    assert fspy.image_format_and_size(b"\xff\xd8\xff\xe0\x00") == ("jpeg", None)
    assert fspy.image_format_and_size(struct.pack("<2s16xii", b"BM", 0, 5)) == ("bmp", None)


# --- the command line ---------------------------------------------------------------------------------------


def _cli(*args):
    env = dict(os.environ, PYTHONPATH=str(REPO), OPENBLAS_NUM_THREADS="1")
    return subprocess.run(
        [sys.executable, "-m", "kanatani_addon", *args],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=env,
        timeout=120,
    )


def test_cli_writes_the_problem_and_the_photo(tmp_path):
    W, H, f, pp, position = CAMERAS["landscape"]
    state, photo, _ = synthetic_project(
        W, H, f, pp, look_at(position), np.array(position), "xNegative", "zNegative"
    )
    src = _write(tmp_path, "room.fspy", fspy_bytes(state, photo))
    out = tmp_path / "out" / "room_problem.json"
    out.parent.mkdir()
    proc = _cli("import-fspy", str(src), "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    report = json.loads(proc.stdout)
    assert report["problem"] == str(out) and report["image"] == str(tmp_path / "out" / "room_problem.png")
    assert report["mode"] == "two_vp" and report["fspy_camera"] is None
    assert (tmp_path / "out" / "room_problem.png").read_bytes() == photo
    problem = json.loads(out.read_text(encoding="utf-8"))
    assert problem["image"] == "room_problem.png"
    solved = _cli("solve", str(out))
    assert solved.returncode == 0, solved.stderr
    f_ref, _, rot_ref, _ = fspy_reference(state, W, H)
    result = json.loads(solved.stdout)
    assert result["focal_px"] == pytest.approx(f_ref, rel=1e-9)
    np.testing.assert_allclose(_rotation(result["camera_matrix_world"]), rot_ref, rtol=0, atol=1e-9)


def test_cli_keeps_a_jpeg_photo_as_it_is(tmp_path):
    out = tmp_path / "box.json"
    proc = _cli("import-fspy", str(DATA / "one_vp_control_test.fspy"), "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["mode"] == "one_vp" and report["image"] == str(tmp_path / "box.jpg")
    assert any("horizon" in n for n in report["notes"])
    project = fspy.read_fspy_file(str(DATA / "one_vp_control_test.fspy"))
    assert (tmp_path / "box.jpg").read_bytes() == project.image_bytes
    problem = json.loads(out.read_text(encoding="utf-8"))
    assert problem["image"] == "box.jpg" and problem["focal_px"] == 1000.0


def test_cli_errors_are_one_sentence(tmp_path):
    def error(proc, fragment):
        assert proc.returncode == 2, proc.stderr
        assert proc.stdout == ""
        lines = proc.stderr.splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and fragment in lines[0], proc.stderr

    error(_cli("import-fspy", "x.fspy"), "needs -o PROBLEM.json")
    error(_cli("import-fspy", "-o", "p.json"), "exactly one fSpy project")
    error(_cli("import-fspy", str(tmp_path / "none.fspy"), "-o", str(tmp_path / "p.json")), "does not exist")
    bad = _write(tmp_path, "bad.fspy", b"fspy" + struct.pack("<III", 1, 500, 0))
    error(_cli("import-fspy", str(bad), "-o", str(tmp_path / "p.json")), "truncated")
    assert not (tmp_path / "p.json").exists()
    state, photo = _good_bytes()
    good = _write(tmp_path, "good.fspy", fspy_bytes(state, photo))
    error(_cli("import-fspy", str(good), "-o", str(tmp_path)), "is a folder")
    error(_cli("import-fspy", str(good), "-o", str(tmp_path / "no" / "p.json")), "Could not write")


def test_the_third_axis_follows_fspy():
    assert fspy._third_axis(("X", 1), ("Y", 1)) == ("Z", 1)
    assert fspy._third_axis(("X", -1), ("Z", -1)) == ("Y", -1)
    assert fspy._third_axis(("Z", 1), ("X", -1)) == ("Y", -1)
    assert fspy._third_axis(("Y", 1), ("Z", -1)) == ("X", -1)


def _leaf_paths(node, prefix=()):
    if isinstance(node, dict):
        for key, value in node.items():
            yield from _leaf_paths(value, (*prefix, key))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from _leaf_paths(value, (*prefix, i))
    else:
        yield prefix


def test_mutated_states_give_a_sentence_or_a_problem():
    """Huge integers, infinities, bools, text and empty containers anywhere in a real fSpy state: the
    importer returns a problem or raises CalibrationError, never OverflowError, TypeError or a warning."""
    import random
    import warnings

    names = ("shifted_landscape", "shifted_portrait", "fspy_github_bug_5")
    bases = [json.loads((DATA / f"{n}.state.json").read_text(encoding="utf-8")) for n in names]
    bad = [10**400, -(10**400), 1e308, -1e308, math.inf, True, "1", None, [], {}, 0, -1, 1e-320, 10**20]
    rng = random.Random(3)
    for _ in range(300):
        state = copy.deepcopy(rng.choice(bases))
        leaves = list(_leaf_paths(state))
        for _ in range(rng.randint(1, 3)):
            path = rng.choice(leaves)
            node = state
            for key in path[:-1]:
                node = node[key]
            node[path[-1]] = rng.choice(bad)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            try:
                fspy.problem_from_fspy(state, (1280, 720))
            except CalibrationError as err:
                assert str(err).endswith((".", ")")), str(err)
