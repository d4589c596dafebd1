# SPDX-License-Identifier: GPL-3.0-or-later
"""The bundled samples: every problem file matches its ground truth, follows docs/problem-schema.md, and its
image exists, has the stated size and stays under 1 MB. Runs without bpy (the boards are checked from their
PNG files, not re-rendered) and without ../shared (cases that compare with the dataset are skipped)."""

import json
import math
import os
import struct
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLES = os.path.join(ROOT, "samples")
SHARED_OPENCV = os.path.join(os.path.dirname(ROOT), "shared", "datasets", "opencv_chessboard")
sys.path.insert(0, os.path.join(ROOT, "scripts"))

import render_board as rb  # noqa: E402  (numpy-only at import time)

BOARDS = ["board", "board_portrait"]
OPENCV_NAMES = [f"left{i:02d}" for i in (1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 12, 13, 14)]
MAIN_OPENCV = "left11"
OPENCV_FOCAL = 535.915733961632
D = np.diag([1.0, -1.0, -1.0])
needs_shared = pytest.mark.skipif(not os.path.isdir(SHARED_OPENCV), reason="../shared/datasets is absent")


def load(*parts):
    with open(os.path.join(SAMPLES, *parts)) as fh:
        return json.load(fh)


def png_size(path):
    with open(path, "rb") as fh:
        head = fh.read(24)
    assert head[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG file"
    return list(struct.unpack(">II", head[16:24]))


def project(points3, truth):
    """Pinhole projection through the truth camera, written out here independently of render_board."""
    r = np.array(truth["rotation"])
    h = np.array(truth["camera_position"])
    cam = (np.asarray(points3, dtype=float) - h) @ r  # rows of R^T (X - h)
    assert np.all(cam[:, 2] > 0)
    return np.array(truth["principal_point"]) + truth["focal_px"] * cam[:, :2] / cam[:, 2:3]


# ----------------------------------------------------------------------------------------------------------
# Structural validation per docs/problem-schema.md
# ----------------------------------------------------------------------------------------------------------


def _finite_xy(p):
    assert isinstance(p, list) and len(p) == 2 and all(isinstance(v, (int, float)) for v in p), p
    assert all(math.isfinite(v) for v in p)


def _check_line(line):
    if isinstance(line, list):
        assert len(line) == 4 and all(isinstance(v, (int, float)) and math.isfinite(v) for v in line), line
        return
    assert isinstance(line, dict) and set(line) <= {"edge_points", "endpoints"}, line
    assert len(line["edge_points"]) >= 3
    for p in line["edge_points"]:
        _finite_xy(p)
    if "endpoints" in line:
        assert len(line["endpoints"]) == 4 and all(math.isfinite(v) for v in line["endpoints"])


def validate_problem(problem):
    allowed = {
        "image_size",
        "principal_point",
        "lines",
        "axes",
        "grid",
        "scale",
        "origin",
        "line_noise_px",
        "focal_px",
        "estimate_principal_point",
        "options",
    }
    assert set(problem) <= allowed, set(problem) - allowed
    w, h = problem["image_size"]
    assert isinstance(w, int) and isinstance(h, int) and w > 0 and h > 0
    if "principal_point" in problem:
        _finite_xy(problem["principal_point"])
    assert ("lines" in problem) != ("grid" in problem), "exactly one of lines and grid"
    if "grid" in problem:
        assert set(problem["grid"]) <= {"points", "square_size"}
        assert len(problem["grid"]["points"]) == 9
        for p in problem["grid"]["points"]:
            _finite_xy(p)
        assert problem["grid"].get("square_size", 1.0) > 0
    else:
        assert set(problem["lines"]) <= {"x", "y", "z"} and {"x", "y"} <= set(problem["lines"])
        for lines in problem["lines"].values():
            assert len(lines) >= 2
            for line in lines:
                _check_line(line)
    if "scale" in problem:
        assert set(problem["scale"]) == {"origin", "point", "distance"}
        _finite_xy(problem["scale"]["origin"])
        _finite_xy(problem["scale"]["point"])
        assert problem["scale"]["distance"] > 0


def check_camera(truth):
    r = np.array(truth["rotation"])
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
    m = np.array(truth["camera_matrix_world"])
    np.testing.assert_allclose(m[:3, :3], r @ D, atol=1e-12)
    np.testing.assert_allclose(m[:3, 3], truth["camera_position"], atol=1e-12)
    np.testing.assert_allclose(m[3], [0, 0, 0, 1], atol=0)
    # Z = X x Y points towards the camera.
    assert truth["camera_position"][2] > 0


def intersect(segments_centred):
    """Least-squares common point (homogeneous, (3,)) of lines through segment pairs (N, 4), exact data."""
    s = np.asarray(segments_centred, dtype=float)
    ones = np.ones((len(s), 1))
    lines = np.cross(np.hstack([s[:, :2], ones]), np.hstack([s[:, 2:], ones]))
    lines /= np.linalg.norm(lines, axis=1, keepdims=True)
    return np.linalg.svd(lines)[2][-1]


def focal_from_segments(xs, ys, pp):
    """f from the two vanishing points, f^2 = -(v1 - c).(v2 - c), an independent check of the marks."""
    c = np.array([pp[0], pp[1], pp[0], pp[1]])
    v1, v2 = intersect(np.asarray(xs) - c), intersect(np.asarray(ys) - c)
    v1, v2 = v1[:2] / v1[2], v2[:2] / v2[2]
    return math.sqrt(-float(v1 @ v2))


# ----------------------------------------------------------------------------------------------------------
# Rendered boards
# ----------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", BOARDS)
def test_board_files_and_schema(name):
    truth = load(name, "truth.json")
    path = os.path.join(SAMPLES, name, truth["image"])
    assert os.path.getsize(path) < 1_000_000
    assert png_size(path) == truth["image_size"]
    for fname in ("board.problem.json", "board_lines.problem.json"):
        problem = load(name, fname)
        validate_problem(problem)
        assert problem["image_size"] == truth["image_size"]
        assert problem["principal_point"] == [truth["image_size"][0] / 2, truth["image_size"][1] / 2]


def test_portrait_is_portrait_and_landscape_is_landscape():
    w, h = load("board", "truth.json")["image_size"]
    assert w > h
    w, h = load("board_portrait", "truth.json")["image_size"]
    assert h > w


@pytest.mark.parametrize("name", BOARDS)
def test_board_truth_camera(name):
    truth = load(name, "truth.json")
    check_camera(truth)
    w, h = truth["image_size"]
    size = {"AUTO": max(w, h), "HORIZONTAL": w, "VERTICAL": h}[truth["sensor_fit"]]
    assert truth["focal_px"] == pytest.approx(truth["lens_mm"] / truth["sensor_width_mm"] * size, rel=1e-12)
    s = truth["square_size"]
    expected = [
        [-s, s, 0],
        [0, s, 0],
        [s, s, 0],
        [s, 0, 0],
        [s, -s, 0],
        [0, -s, 0],
        [-s, -s, 0],
        [-s, 0, 0],
        [0, 0, 0],
    ]
    np.testing.assert_allclose(truth["board_points_3d"], expected, atol=0)
    np.testing.assert_allclose(project(truth["board_points_3d"], truth), truth["board_points_px"], atol=1e-6)
    # Every board point is inside the picture, and the sample has the promised tilt.
    pts = np.array(truth["board_points_px"])
    assert np.all(pts > 0) and np.all(pts < [w, h])
    assert 40.0 <= truth["tilt_deg"] <= 55.0
    r = np.array(truth["rotation"])
    # The camera looks at the board's front: e3 (towards the camera) points against the optical axis.
    assert r[2, 2] < 0
    assert truth["tilt_deg"] == pytest.approx(math.degrees(math.acos(-r[2, 2])), abs=1e-9)
    # Blender's own camera model agreed when the image was rendered (float32 mathutils).
    assert truth["render"]["blender_projection_max_error_px"] < 1e-3


@pytest.mark.parametrize("name", BOARDS)
def test_board_grid_problem_matches_truth(name):
    truth, problem = load(name, "truth.json"), load(name, "board.problem.json")
    projected = project(truth["board_points_3d"], truth)
    np.testing.assert_allclose(problem["grid"]["points"], projected, atol=1e-6)
    assert problem["grid"]["square_size"] == truth["square_size"]


@pytest.mark.parametrize("name", BOARDS)
def test_board_lines_problem_matches_truth(name):
    truth, problem = load(name, "truth.json"), load(name, "board_lines.problem.json")
    p3 = np.array(truth["board_points_3d"])
    s = truth["square_size"]
    # x lines at Y = +s, 0, -s from X = -s to X = +s; y lines at X = -s, 0, +s from Y = -s to Y = +s.
    x_ends = [([-s, y, 0], [s, y, 0]) for y in (s, 0, -s)]
    y_ends = [([x, -s, 0], [x, s, 0]) for x in (-s, 0, s)]
    for key, ends in (("x", x_ends), ("y", y_ends)):
        assert len(problem["lines"][key]) == 3
        for seg, (a, b) in zip(problem["lines"][key], ends, strict=True):
            np.testing.assert_allclose(seg, project(np.array([a, b], dtype=float), truth).ravel(), atol=1e-6)
    scale = problem["scale"]
    np.testing.assert_allclose(scale["origin"], project(p3[8:9], truth)[0], atol=1e-6)
    np.testing.assert_allclose(scale["point"], project(p3[3:4], truth)[0], atol=1e-6)
    assert scale["distance"] == pytest.approx(np.linalg.norm(p3[3] - p3[8]), rel=1e-12)


@pytest.mark.parametrize("name", BOARDS)
def test_board_marks_give_the_true_focal_length(name):
    truth, problem = load(name, "truth.json"), load(name, "board_lines.problem.json")
    f = focal_from_segments(problem["lines"]["x"], problem["lines"]["y"], problem["principal_point"])
    assert f == pytest.approx(truth["focal_px"], rel=1e-9)
    for key, d in (("x", [1, 0, 0]), ("y", [0, 1, 0])):
        v = np.array(truth["rotation"]).T @ d
        vp = np.array(truth["principal_point"]) + truth["focal_px"] * v[:2] / v[2]
        np.testing.assert_allclose(truth["vanishing_points_px"][key], vp, rtol=1e-12)


@pytest.mark.parametrize("name", BOARDS)
def test_rendered_lines_lie_on_the_projected_lines(name):
    cv2 = pytest.importorskip("cv2")
    truth = load(name, "truth.json")
    image = cv2.imread(os.path.join(SAMPLES, name, truth["image"]), cv2.IMREAD_UNCHANGED)
    assert image.ndim == 2 and image.dtype == np.uint8
    result = rb.measure_line_ridges(image.astype(float), truth)
    assert result["stations"] == 60
    # 32 Cycles samples of anti-aliasing and 8-bit output: the ridge sits within a tenth of a pixel.
    assert result["ridge_minus_centre_line_px"]["max_abs"] < 0.12
    assert result["ridge_minus_centre_line_px"]["rms"] < 0.05
    assert abs(result["ridge_minus_centre_line_px"]["mean"]) < 0.02
    assert result["stripe_width_error_px"]["max_abs"] < 0.3
    for key, value in truth["verification"].items():
        assert result[key] == pytest.approx(value, rel=1e-9), key


def test_render_helpers_are_consistent():
    """The pure-numpy camera helpers of render_board agree with the independent projection here."""
    m = rb.camera_matrix_from_view(50.0, -125.0, 6.0, 5.0, (0.1, -0.2, 0.0))
    truth = rb.board_truth(1280, 960, m, 0.5, lens_mm=35.0, sensor_width_mm=36.0)
    np.testing.assert_allclose(project(truth["board_points_3d"], truth), truth["board_points_px"], atol=1e-9)
    check_camera(truth)
    assert truth["tilt_deg"] == pytest.approx(50.0, abs=1e-9)
    # The camera looks at its target: the target projects to the principal point.
    np.testing.assert_allclose(project([[0.1, -0.2, 0.0]], truth)[0], [640, 480], atol=1e-9)


# ----------------------------------------------------------------------------------------------------------
# OpenCV photos
# ----------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", OPENCV_NAMES)
def test_opencv_files_and_schema(name):
    truth = load("opencv_chessboard", name + ".truth.json")
    problem = load("opencv_chessboard", name + ".problem.json")
    path = os.path.join(SAMPLES, "opencv_chessboard", truth["image"])
    assert os.path.getsize(path) < 1_000_000
    assert png_size(path) == truth["image_size"] == problem["image_size"] == [640, 480]
    validate_problem(problem)
    assert len(problem["lines"]["x"]) == 6 and len(problem["lines"]["y"]) == 9
    assert all(isinstance(line, dict) for key in "xy" for line in problem["lines"][key])


def test_opencv_licence_is_bundled():
    with open(os.path.join(SAMPLES, "opencv_chessboard", "LICENSE-Apache-2.0")) as fh:
        assert "Apache License" in fh.read(200)
    with open(os.path.join(SAMPLES, "README.md")) as fh:
        readme = fh.read()
    assert "Apache-2.0" in readme and "OpenCV" in readme and MAIN_OPENCV in readme


@pytest.mark.parametrize("name", OPENCV_NAMES)
def test_opencv_truth_reprojects_onto_the_marks(name):
    truth = load("opencv_chessboard", name + ".truth.json")
    problem = load("opencv_chessboard", name + ".problem.json")
    check_camera(truth)
    assert truth["focal_px"] == OPENCV_FOCAL
    np.testing.assert_allclose(
        truth["principal_point"], np.array(truth["opencv"]["principal_point_opencv_px"]) + 0.5, atol=1e-12
    )
    np.testing.assert_allclose(problem["principal_point"], truth["principal_point"], atol=0)
    corners = np.array(truth["corners_px"]).reshape(6, 9, 2)
    scene = np.array(truth["corners_scene"]).reshape(6, 9, 3)
    # Scene frame: X along the rows (column index), Y against OpenCV's row index, on Z = 0.
    np.testing.assert_allclose(scene[..., 0], np.arange(9)[None, :] * 0.025 + 0 * scene[..., 0], atol=1e-12)
    np.testing.assert_allclose(scene[..., 1], -np.arange(6)[:, None] * 0.025 + 0 * scene[..., 1], atol=1e-12)
    np.testing.assert_allclose(scene[..., 2], 0, atol=0)
    for i, line in enumerate(problem["lines"]["x"]):  # rows, drawn towards +X
        np.testing.assert_allclose(line["edge_points"], corners[i], atol=0)
    for j, line in enumerate(problem["lines"]["y"]):  # columns, drawn towards +Y = -Y_opencv
        np.testing.assert_allclose(line["edge_points"], corners[::-1, j], atol=0)
    for line in problem["lines"]["x"] + problem["lines"]["y"]:
        e, p = np.array(line["endpoints"]), np.array(line["edge_points"])
        # The display endpoints are the end corners projected onto the fitted line, in drawing order.
        assert np.linalg.norm(e[:2] - p[0]) < 2.5 and np.linalg.norm(e[2:] - p[-1]) < 2.5
        assert np.linalg.norm(e[2:] - e[:2]) > 100
    # The marks are detected corners: they sit on the truth's reprojection within OpenCV's own residual.
    residual = project(truth["corners_scene"], truth) - np.array(truth["corners_px"])
    rms = math.sqrt(np.mean(np.sum(residual**2, axis=1)))
    assert rms == pytest.approx(truth["opencv"]["reprojection_rms_px"], abs=1e-4)
    assert np.max(np.linalg.norm(residual, axis=1)) < 4.0  # left02, the weakest view, reaches 3.15 px
    scale = problem["scale"]
    np.testing.assert_allclose(scale["origin"], corners[0, 0], atol=0)
    np.testing.assert_allclose(scale["point"], corners[0, 8], atol=0)
    assert scale["distance"] == pytest.approx(np.linalg.norm(scene[0, 8] - scene[0, 0]), rel=1e-12)


@needs_shared
@pytest.mark.parametrize("name", OPENCV_NAMES)
def test_opencv_conversion_matches_opencv_projection(name):
    cv2 = pytest.importorskip("cv2")
    with open(os.path.join(SHARED_OPENCV, name + ".json")) as fh:
        data = json.load(fh)
    truth = load("opencv_chessboard", name + ".truth.json")
    proj, _ = cv2.projectPoints(
        np.array(data["corners_board_m"]),
        np.array(data["rvec"]),
        np.array(data["tvec"]),
        np.array(data["K"]),
        None,
    )
    np.testing.assert_allclose(project(truth["corners_scene"], truth), proj[:, 0] + 0.5, atol=1e-6)
    np.testing.assert_allclose(truth["corners_px"], np.array(data["corners_px"]) + 0.5, atol=1e-12)
    with (
        open(os.path.join(SHARED_OPENCV, name + ".png"), "rb") as a,
        open(os.path.join(SAMPLES, "opencv_chessboard", name + ".png"), "rb") as b,
    ):
        assert a.read() == b.read()


def test_index_lists_every_sample():
    index = load("index.json")
    for entry in index["samples"].values():
        for key in ("image", "problem", "truth"):
            assert os.path.isfile(os.path.join(SAMPLES, entry[key])), entry[key]
    assert index["main"]["synthetic"] == "board"
    assert index["main"]["real"] == "opencv_" + MAIN_OPENCV
    assert set(index["samples"]) == set(BOARDS) | {"board_lens"} | {"opencv_" + n for n in OPENCV_NAMES}


def test_render_board_small_image_is_exact_and_leaves_no_data(tmp_path):
    """A small real render (Cycles, bpy): the lines land on the projected lines, the truth agrees with
    Blender's camera model, noise and blur keep the size, and no datablock is left behind."""
    bpy = pytest.importorskip("bpy")
    cv2 = pytest.importorskip("cv2")
    before = {
        k: len(getattr(bpy.data, k))
        for k in ("objects", "meshes", "materials", "cameras", "worlds", "scenes", "images")
    }
    m = rb.camera_matrix_from_view(48.0, -130.0, 10.0, 4.2, (0.0, 0.0, 0.0))
    path = str(tmp_path / "small.png")
    truth = rb.render_board(path, 400, 300, 380.0, m, 0.5, samples=16, seed=1, line_width=0.06, verify=True)
    after = {k: len(getattr(bpy.data, k)) for k in before}
    assert after == before
    image = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    assert image.shape == (300, 400)
    assert truth["focal_px"] == pytest.approx(380.0, rel=1e-12)
    assert truth["lens_mm"] == pytest.approx(380.0 * 36.0 / 400, rel=1e-12)
    assert truth["render"]["blender_projection_max_error_px"] < 1e-3
    v = truth["verification"]["ridge_minus_centre_line_px"]
    assert v["max_abs"] < 0.2 and abs(v["mean"]) < 0.05
    # Noise is seeded: the same call gives the same bytes, another seed does not.
    noisy = [str(tmp_path / f"n{i}.png") for i in range(3)]
    for p, seed in zip(noisy, (5, 5, 6), strict=True):
        rb.render_board(p, 160, 120, 150.0, m, 0.5, samples=4, seed=seed, noise_sigma=3.0, blur_sigma=1.0)
    data = [(tmp_path / os.path.basename(p)).read_bytes() for p in noisy]
    assert data[0] == data[1] != data[2]


# ----------------------------------------------------------------------------------------------------------
# Solving the samples (kanatani_addon.nvector.solve_problem)
# ----------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", BOARDS)
@pytest.mark.parametrize("problem_file", ["board.problem.json", "board_lines.problem.json"])
def test_solving_the_board_gives_the_true_camera(name, problem_file):
    from kanatani_addon.nvector import solve_problem

    truth = load(name, "truth.json")
    result = solve_problem(load(name, problem_file))
    # Noise-free marks: the camera comes back exactly.
    assert result["focal_px"] == pytest.approx(truth["focal_px"], rel=1e-9)
    np.testing.assert_allclose(result["rotation"], truth["rotation"], atol=1e-9)
    np.testing.assert_allclose(result["camera_position"], truth["camera_position"], atol=1e-9)
    np.testing.assert_allclose(result["camera_matrix_world"], truth["camera_matrix_world"], atol=1e-9)


@pytest.mark.parametrize("problem_file", ["board.problem.json", "board_lines.problem.json"])
def test_the_board_through_a_lens_gives_the_true_camera_only_with_the_lens(problem_file):
    from kanatani_addon.nvector import solve_problem
    from kanatani_addon.nvector.distortion import distort_pixels

    truth = load("board_lens", "truth.json")
    board = load("board", "truth.json")
    for key in ("focal_px", "rotation", "camera_position", "image_size", "principal_point"):
        assert truth[key] == board[key]
    prob = load("board_lens", problem_file)
    k = tuple(prob["lens_distortion"][n] for n in ("k1", "k2", "k3"))
    assert k == tuple(truth["lens_distortion"][n] for n in ("k1", "k2", "k3"))
    # the marks are the board's exact marks, distorted by the lens
    pinhole = load("board", problem_file)
    c, f = board["principal_point"], board["focal_px"]
    if "grid" in prob:
        np.testing.assert_allclose(
            prob["grid"]["points"], distort_pixels(pinhole["grid"]["points"], c, f, k), atol=1e-9
        )
    result = solve_problem(prob)
    assert result["focal_px"] == pytest.approx(truth["focal_px"], rel=1e-9)
    np.testing.assert_allclose(result["rotation"], truth["rotation"], atol=1e-9)
    np.testing.assert_allclose(result["camera_position"], truth["camera_position"], atol=1e-9)
    without = solve_problem({key: v for key, v in prob.items() if key != "lens_distortion"})
    assert abs(without["focal_px"] - truth["focal_px"]) > 0.005 * truth["focal_px"]


def test_the_lens_picture_is_the_board_resampled_through_the_lens():
    """The dark board lines of the lens picture sit where the lens puts the board's lines."""
    from PIL import Image

    from kanatani_addon.nvector.distortion import distort_pixels

    board = load("board", "truth.json")
    k = tuple(load("board_lens", "truth.json")["lens_distortion"][n] for n in ("k1", "k2", "k3"))
    photo = np.asarray(Image.open(os.path.join(SAMPLES, "board_lens", "board.png")).convert("L"), float)
    pinhole = np.asarray(Image.open(os.path.join(SAMPLES, "board", "board.png")).convert("L"), float)
    lines = load("board", "board_lines.problem.json")["lines"]
    t = np.linspace(0.15, 0.85, 15)[:, None]
    for seg in [s for set_lines in lines.values() for s in set_lines]:
        a, b = np.asarray(seg[:2]), np.asarray(seg[2:])
        on_line = a + t * (b - a)
        seen = distort_pixels(on_line, board["principal_point"], board["focal_px"], k)
        ij = np.floor(seen).astype(int)
        ij0 = np.floor(on_line).astype(int)
        # as dark in the lens picture at the distorted position as in the pinhole picture on the line
        np.testing.assert_allclose(photo[ij[:, 1], ij[:, 0]], pinhole[ij0[:, 1], ij0[:, 0]], atol=40)
        assert np.mean(photo[ij[:, 1], ij[:, 0]]) < 0.6 * np.mean(photo)


def test_solving_the_main_photo_lands_near_opencv():
    from kanatani_addon.nvector import solve_problem

    truth = load("opencv_chessboard", MAIN_OPENCV + ".truth.json")
    result = solve_problem(load("opencv_chessboard", MAIN_OPENCV + ".problem.json"))
    assert result["focal_px"] == pytest.approx(OPENCV_FOCAL, rel=0.03)
    r, rt = np.array(result["rotation"]), np.array(truth["rotation"])
    angle = math.degrees(math.acos(np.clip((np.trace(r @ rt.T) - 1) / 2, -1, 1)))
    assert angle < 0.5
    assert np.linalg.norm(np.array(result["camera_position"]) - truth["camera_position"]) < 0.005  # metres


def test_solving_all_photos_stays_within_a_few_percent():
    """Single-image f on these mildly tilted boards is only good to a few percent (the dataset README): every
    view within 7 %, their median within 2 % of OpenCV's calibration."""
    from kanatani_addon.nvector import solve_problem

    focal = [solve_problem(load("opencv_chessboard", n + ".problem.json"))["focal_px"] for n in OPENCV_NAMES]
    deviation = np.array(focal) / OPENCV_FOCAL - 1
    assert np.all(np.abs(deviation) < 0.07), dict(zip(OPENCV_NAMES, deviation.round(4), strict=True))
    assert abs(np.median(deviation)) < 0.02
