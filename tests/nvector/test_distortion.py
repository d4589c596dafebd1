# SPDX-License-Identifier: GPL-3.0-or-later
"""Known radial lens distortion (distortion.py): the polynomial and its inverse, and solve_problem on
noise-free marks of a distorted photo, which must give the pinhole answer exactly (1e-9)."""

import numpy as np
import pytest
from nvector_synth import manhattan_camera, project, scene_segments
from test_grid_synth import board_camera, board_points

from kanatani_addon.nvector import CalibrationError, solve_problem
from kanatani_addon.nvector.distortion import (
    distort_normalised,
    distort_pixels,
    parse_lens_distortion,
    undistort_normalised,
    undistort_pixels,
)

REL = 1e-9
# a mild barrel lens, a strong wide-angle barrel with k2 and k3 terms, and a pincushion
LENSES = [(-0.08, 0.0, 0.0), (-0.25, 0.06, -0.004), (0.05, 0.01, 0.0)]


@pytest.mark.parametrize("k", LENSES)
def test_undistort_inverts_distort(k):
    rng = np.random.default_rng(3)
    xy = np.vstack([rng.uniform(-0.8, 0.8, size=(500, 2)), [[0.0, 0.0]]])  # the centre maps to itself
    np.testing.assert_allclose(undistort_normalised(distort_normalised(xy, k), k), xy, atol=1e-13)
    c, f = np.array([612.3, 401.7]), 950.0
    px = c + f * xy
    np.testing.assert_allclose(undistort_pixels(distort_pixels(px, c, f, k), c, f, k), px, atol=1e-9)


def test_distortion_is_the_opencv_radial_model():
    # OpenCV and Blender's tracking camera: x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6), x undistorted normalised
    x, y, k1, k2, k3 = 0.3, -0.2, -0.1, 0.02, 0.003
    r2 = x * x + y * y
    g = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    np.testing.assert_allclose(distort_normalised([[x, y]], (k1, k2, k3)), [[x * g, y * g]], rtol=1e-15)


def test_fold_over_is_an_error():
    # k1 = -0.5: r (1 - 0.5 r^2) peaks at r = 0.816 (r_d = 0.544); a mark beyond that has no undistorted point
    with pytest.raises(CalibrationError, match="fold the image over"):
        undistort_normalised([[0.7, 0.0]], (-0.5, 0.0, 0.0))


@pytest.mark.parametrize(
    "value, message",
    [
        ([0.1], "must be an object"),
        ({"k4": 0.1}, 'Unknown lens_distortion entry "k4"'),
        ({"k1": float("nan")}, "k1 must be a finite number"),
        ({"k2": "0.1"}, "k2 must be a finite number"),
        ({"k1": 0.1, "model": "division"}, 'model "division" is not supported'),
    ],
)
def test_bad_lens_distortion_is_an_error(value, message):
    with pytest.raises(CalibrationError, match=message):
        parse_lens_distortion(value)
    with pytest.raises(CalibrationError, match=message):
        solve_problem({**_distorted_problem(1, LENSES[0])[0], "lens_distortion": value})


def test_zero_coefficients_are_no_distortion():
    assert parse_lens_distortion({"k1": 0.0}) is None
    assert parse_lens_distortion(None) is None
    prob, *_ = _distorted_problem(2, (0.0, 0.0, 0.0))
    assert "lens_distortion" not in solve_problem(prob)


def _distorted_problem(seed, k, sets="xyz", known_focal=False, with_scale=False):
    rng = np.random.default_rng(seed)
    R, h, f, pp, size = manhattan_camera(rng)
    lines = {}
    for name in sets:
        seg = scene_segments(R, h, f, pp, "xyz".index(name), 5, rng)
        lines[name] = distort_pixels(seg.reshape(-1, 2), pp, f, k).reshape(-1, 4).tolist()
    prob = {"image_size": list(size), "principal_point": pp.tolist(), "lines": lines}
    prob["lens_distortion"] = {"k1": k[0], "k2": k[1], "k3": k[2]}
    if known_focal:
        prob["focal_px"] = f
    if with_scale:
        q = np.array([[0.0, 0.0, 0.0], [1.3, -0.4, 0.0]])
        o, p = distort_pixels(project(R, h, f, pp, q), pp, f, k)
        prob["scale"] = {"origin": o.tolist(), "point": p.tolist(), "distance": float(np.linalg.norm(q[1]))}
    return prob, R, h, f


@pytest.mark.parametrize("k", LENSES)
@pytest.mark.parametrize("sets", ["xy", "xyz"])
@pytest.mark.parametrize("seed", range(3))
def test_distorted_marks_give_the_pinhole_answer_exactly(seed, sets, k):
    prob, R, h, f = _distorted_problem(50 + seed, k, sets, with_scale=True)
    res = solve_problem(prob)
    assert res["focal_px"] == pytest.approx(f, rel=REL)
    np.testing.assert_allclose(res["rotation"], R, atol=REL)
    np.testing.assert_allclose(res["camera_position"], h, rtol=REL, atol=REL * np.linalg.norm(h))
    assert res["lens_distortion"]["k1"] == k[0]
    assert res["lens_distortion"]["focal_iterations"] >= 2


def test_known_focal_undistorts_once():
    prob, R, h, f = _distorted_problem(7, LENSES[1], "xy", known_focal=True, with_scale=True)
    res = solve_problem(prob)
    assert res["lens_distortion"]["focal_iterations"] == 1
    np.testing.assert_allclose(res["rotation"], R, atol=REL)
    np.testing.assert_allclose(res["camera_position"], h, rtol=REL, atol=REL * np.linalg.norm(h))


def test_ignoring_the_distortion_is_wrong():
    prob, R, h, f = _distorted_problem(11, LENSES[1], "xy")
    raw = {key: v for key, v in prob.items() if key != "lens_distortion"}
    assert abs(solve_problem(raw)["focal_px"] - f) > 1.0  # the lens matters at this strength
    assert solve_problem(prob)["focal_px"] == pytest.approx(f, rel=REL)


def test_edge_points_are_undistorted():
    k = LENSES[1]
    rng = np.random.default_rng(11)
    R, h, f, pp, size = manhattan_camera(rng)
    t = np.linspace(0.0, 1.0, 9)[:, None]
    lines = {}
    for name in "xy":
        seg = scene_segments(R, h, f, pp, "xyz".index(name), 5, rng)
        # points along each line: curved in the distorted photo
        lines[name] = [
            {"edge_points": distort_pixels(s[:2] + t * (s[2:] - s[:2]), pp, f, k).tolist()} for s in seg
        ]
    prob = {
        "image_size": list(size),
        "principal_point": pp.tolist(),
        "lines": lines,
        "line_noise_px": 0.5,
        "lens_distortion": {"k1": k[0], "k2": k[1], "k3": k[2]},
    }
    res = solve_problem(prob)
    assert res["focal_px"] == pytest.approx(f, rel=REL)
    np.testing.assert_allclose(res["rotation"], R, atol=REL)


def test_grid_marks_are_undistorted():
    f, R, t, pp, size = board_camera(np.random.default_rng(21))
    k = (-0.12, 0.01, 0.0)
    pinhole = {"image_size": list(size), "principal_point": pp.tolist()}
    exact = solve_problem({**pinhole, "grid": {"points": board_points(f, R, t, pp).tolist()}})
    points = distort_pixels(board_points(f, R, t, pp), pp, f, k)
    res = solve_problem(
        {**pinhole, "grid": {"points": points.tolist()}, "lens_distortion": {"k1": k[0], "k2": k[1]}}
    )
    assert exact["focal_px"] == pytest.approx(f, rel=REL)
    assert res["focal_px"] == pytest.approx(f, rel=REL)
    np.testing.assert_allclose(res["rotation"], exact["rotation"], atol=REL)


def test_malformed_marks_still_get_the_solvers_message():
    prob, *_ = _distorted_problem(5, LENSES[0], "xy")
    prob["lines"]["x"][0] = [1.0, 2.0, "a", 4.0]
    raw = {key: v for key, v in prob.items() if key != "lens_distortion"}
    with pytest.raises(CalibrationError) as err_raw:
        solve_problem(raw)
    with pytest.raises(CalibrationError) as err:
        solve_problem(prob)
    assert str(err.value) == str(err_raw.value)


@pytest.mark.parametrize(
    "change",
    [
        {"image_size": None},
        {"image_size": "ab"},
        {"principal_point": "x"},
        {"principal_point": [float("nan"), 3.0]},
    ],
)
@pytest.mark.parametrize("known_focal", [False, True])
def test_a_bad_image_size_or_principal_point_gets_the_solvers_message(change, known_focal):
    prob, *_ = _distorted_problem(6, LENSES[0], "xy", known_focal=known_focal)
    prob.update(change)
    if change.get("image_size", 0) is None:
        del prob["image_size"]
    raw = {key: v for key, v in prob.items() if key != "lens_distortion"}
    with pytest.raises(CalibrationError) as err_raw:
        solve_problem(raw)
    with pytest.raises(CalibrationError) as err:
        solve_problem(prob)
    assert str(err.value) == str(err_raw.value)
