# SPDX-License-Identifier: GPL-3.0-or-later
"""solve_problem on noise-free synthetic scenes: exact answers (1e-9), signs, axes, scale, errors."""

import numpy as np
import pytest
from nvector_synth import look_at_rotation, manhattan_camera, project, scene_segments

from kanatani_addon.nvector import CalibrationError, solve_problem

REL = 1e-9


def _problem(R, h, f, pp, size, sets, rng, count=4, **extra):
    lines = {name: scene_segments(R, h, f, pp, "xyz".index(name), count, rng).tolist() for name in sets}
    prob = {"image_size": list(size), "principal_point": pp.tolist(), "lines": lines}
    prob.update(extra)
    return prob


def _scale(R, h, f, pp, q=(1.3, -0.4, 0.0)):
    o = project(R, h, f, pp, np.zeros((1, 3)))[0]
    p = project(R, h, f, pp, np.array([q]))[0]
    return {"origin": o.tolist(), "point": p.tolist(), "distance": float(np.linalg.norm(q))}


def _assert_pose(res, R, h, f, with_position=True):
    assert res["focal_px"] == pytest.approx(f, rel=REL)
    np.testing.assert_allclose(res["rotation"], R, atol=REL)
    np.testing.assert_allclose(res["axes_camera"], R, atol=REL)
    if with_position:
        np.testing.assert_allclose(res["camera_position"], h, rtol=REL, atol=REL * np.linalg.norm(h))
        assert res["camera_distance"] == pytest.approx(np.linalg.norm(h), rel=REL)
        M = np.array(res["camera_matrix_world"])
        np.testing.assert_allclose(M[:3, :3], R @ np.diag([1, -1, -1]), atol=REL)
        np.testing.assert_allclose(M[:3, 3], h, rtol=REL, atol=REL * np.linalg.norm(h))


@pytest.mark.parametrize("seed", range(12))
def test_two_sets_random_cameras_exact(seed):
    rng = np.random.default_rng(100 + seed)
    R, h, f, pp, size = manhattan_camera(rng)
    prob = _problem(R, h, f, pp, size, "xy", rng, count=2 + seed % 4)
    prob["scale"] = _scale(R, h, f, pp)
    res = solve_problem(prob)
    _assert_pose(res, R, h, f)
    assert res["focal_method"] == "eq17"
    assert res["focal_source"] == "estimated"
    assert res["orthogonality_deg"] == pytest.approx(90.0, abs=1e-8)
    # The scene origin and axis tips reproject through the solved camera.
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]) * prob["scale"]["distance"]
    np.testing.assert_allclose(res["board_points_px"], project(R, h, f, pp, pts), atol=1e-6)


@pytest.mark.parametrize("sets", ["xz", "yz", "xyz"])
def test_other_set_combinations_exact(sets):
    rng = np.random.default_rng(7)
    for _ in range(5):
        R, h, f, pp, size = manhattan_camera(rng)
        prob = _problem(R, h, f, pp, size, sets, rng, count=3)
        res = solve_problem(prob)
        _assert_pose(res, R, h, f, with_position=False)
        assert res["camera_position"] is None
        if sets == "xyz":
            assert res["focal_method"] == "joint3"
            for pair in ("xy", "xz", "yz"):
                assert res["orthogonality"][pair]["angle_deg"] == pytest.approx(90.0, abs=1e-8)


def test_three_sets_with_scale_and_not_joint():
    rng = np.random.default_rng(8)
    R, h, f, pp, size = manhattan_camera(rng)
    prob = _problem(R, h, f, pp, size, "xyz", rng, count=3, scale=_scale(R, h, f, pp))
    _assert_pose(solve_problem(prob), R, h, f)
    prob["options"] = {"joint": False}
    res = solve_problem(prob)
    _assert_pose(res, R, h, f)
    assert res["focal_method"] == "eq17_best_pair"


def test_known_focal_and_uniform_weighting_exact():
    rng = np.random.default_rng(9)
    R, h, f, pp, size = manhattan_camera(rng)
    prob = _problem(R, h, f, pp, size, "xy", rng, focal_px=f, scale=_scale(R, h, f, pp))
    res = solve_problem(prob)
    _assert_pose(res, R, h, f)
    assert res["focal_source"] == "given" and res["focal_std_px"] == 0.0
    prob = _problem(R, h, f, pp, size, "xyz", rng, options={"weighting": "uniform"})
    _assert_pose(solve_problem(prob), R, h, f, with_position=False)


def test_principal_point_from_three_vanishing_points_exact():
    rng = np.random.default_rng(10)
    for _ in range(5):
        R, h, f, pp, size = manhattan_camera(rng)
        prob = _problem(R, h, f, pp, size, "xyz", rng, count=3)
        del prob["principal_point"]
        prob["estimate_principal_point"] = True
        prob["line_noise_px"] = 0.5
        res = solve_problem(prob)
        np.testing.assert_allclose(res["principal_point"], pp, rtol=REL)
        assert res["principal_point_source"] == "estimated"
        assert all(s > 0 for s in res["principal_point_std_px"])
        _assert_pose(res, R, h, f, with_position=False)


def _origin(R, h, f, pp):
    return project(R, h, f, pp, np.zeros((1, 3)))[0].tolist()


def _reversed(lines):
    return [s[2:] + s[:2] for s in lines]


def test_axes_mapping_and_drawing_direction():
    """docs/problem-schema.md "Axis signs": X follows the drawing of the first set, Y is chosen so that the
    camera is above the X-Y plane (h_z > 0), and the axes signs apply on top."""
    rng = np.random.default_rng(11)
    R, h, f, pp, size = manhattan_camera(rng)
    assert h[2] > 0
    prob = _problem(R, h, f, pp, size, "xy", rng, scale=_scale(R, h, f, pp))
    _assert_pose(solve_problem(prob), R, h, f)
    # Drawing the y lines the other way changes nothing: Y comes from the camera's side, not the drawing.
    res = solve_problem(dict(prob, lines={"x": prob["lines"]["x"], "y": _reversed(prob["lines"]["y"])}))
    _assert_pose(res, R, h, f)
    assert not any("opposite way" in w for w in res["warnings"])
    # Drawing the x lines the other way reverses X; Y follows so that Z stays up (a half turn about Z).
    flip_x = dict(prob, lines={"x": _reversed(prob["lines"]["x"]), "y": prob["lines"]["y"]})
    res = solve_problem(flip_x)
    half_turn = np.diag([-1.0, -1.0, 1.0])
    _assert_pose(res, half_turn @ R, half_turn @ h, f)
    assert res["vanishing_points"]["x"]["axis"] == "+X"
    np.testing.assert_allclose(res["vanishing_points"]["x"]["nvector"], -R[0], atol=REL)
    np.testing.assert_allclose(res["vanishing_points"]["y"]["nvector"], -R[1], atol=REL)
    # The axes signs apply on top of the defaults: -X on the reversed lines gives +X back, with Y kept, so
    # Z = X x Y now points away from the camera (the user asked for it; no warning).
    res = solve_problem(dict(flip_x, axes={"x": "-X"}))
    flip_yz = np.diag([1.0, -1.0, -1.0])
    _assert_pose(res, flip_yz @ R, flip_yz @ h, f)
    assert res["vanishing_points"]["x"]["axis"] == "-X"
    assert res["camera_position"][2] < 0
    res = solve_problem(dict(prob, axes={"y": "-Y"}))
    _assert_pose(res, flip_yz @ R, flip_yz @ h, f)
    # Swapped roles: the x set is scene Y (drawn), the y set scene X with the camera above the plane.
    res = solve_problem(dict(prob, axes={"x": "+Y", "y": "+X"}))
    swap = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    _assert_pose(res, swap @ R, swap @ h, f)
    # Without a scale, the marked origin decides the side of the plane.
    res = solve_problem(dict(flip_x, scale=None, origin=_origin(R, h, f, pp)))
    np.testing.assert_allclose(res["rotation"], half_turn @ R, atol=REL)
    assert res["camera_matrix_world"][2][3] > 0


def test_x_and_z_sets_z_points_up():
    rng = np.random.default_rng(23)
    R, h, f, pp, size = manhattan_camera(rng)
    prob = _problem(R, h, f, pp, size, "xz", rng)
    _assert_pose(solve_problem(prob), R, h, f, with_position=False)
    # The vertical set's drawing direction does not matter: +Z points up in the image.
    res = solve_problem(dict(prob, lines={"x": prob["lines"]["x"], "z": _reversed(prob["lines"]["z"])}))
    _assert_pose(res, R, h, f, with_position=False)
    assert not any("opposite way" in w for w in res["warnings"])
    # The x set's drawing direction does: X reverses and Y = Z x X follows.
    res = solve_problem(dict(prob, lines={"x": _reversed(prob["lines"]["x"]), "z": prob["lines"]["z"]}))
    np.testing.assert_allclose(res["rotation"], np.diag([-1.0, -1.0, 1.0]) @ R, atol=REL)
    res = solve_problem(dict(prob, axes={"z": "-Z"}))
    np.testing.assert_allclose(res["rotation"], np.diag([1.0, -1.0, -1.0]) @ R, atol=REL)
    # y and z sets: Y from the drawing, Z up.
    prob = _problem(R, h, f, pp, size, "yz", rng)
    res = solve_problem(dict(prob, lines={"y": prob["lines"]["y"], "z": _reversed(prob["lines"]["z"])}))
    _assert_pose(res, R, h, f, with_position=False)


def test_mixed_drawing_directions_warn_for_the_drawn_set_only():
    rng = np.random.default_rng(12)
    R, h, f, pp, size = manhattan_camera(rng)
    prob = _problem(R, h, f, pp, size, "xy", rng, count=4, scale=_scale(R, h, f, pp))
    x = prob["lines"]["x"]
    x[1] = x[1][2:] + x[1][:2]
    y = prob["lines"]["y"]
    y[2] = y[2][2:] + y[2][:2]
    res = solve_problem(prob)
    _assert_pose(res, R, h, f)
    assert any("Line(s) 2 of the x set are drawn the opposite way" in w for w in res["warnings"])
    assert not any("of the y set" in w for w in res["warnings"])


def test_three_sets_x_drawn_z_up_y_completes():
    rng = np.random.default_rng(13)
    R, h, f, pp, size = manhattan_camera(rng)
    prob = _problem(R, h, f, pp, size, "xyz", rng, count=3)
    lines = prob["lines"]
    # Reversing the y or z lines changes nothing, and there is no warning.
    for changed in (
        {"y": _reversed(lines["y"])},
        {"z": _reversed(lines["z"])},
        {"y": _reversed(lines["y"]), "z": _reversed(lines["z"])},
    ):
        res = solve_problem(dict(prob, lines=dict(lines, **changed)))
        _assert_pose(res, R, h, f, with_position=False)
        assert not any("left-handed" in w or "opposite way" in w for w in res["warnings"]), res["warnings"]
    # Reversing the x lines turns the frame half about Z.
    res = solve_problem(dict(prob, lines=dict(lines, x=_reversed(lines["x"]))))
    np.testing.assert_allclose(res["rotation"], np.diag([-1.0, -1.0, 1.0]) @ R, atol=REL)
    # The same with options.joint false (the best pair carries the three-set signs).
    res = solve_problem(dict(prob, lines=dict(lines, x=_reversed(lines["x"])), options={"joint": False}))
    np.testing.assert_allclose(res["rotation"], np.diag([-1.0, -1.0, 1.0]) @ R, atol=REL)


@pytest.mark.parametrize(
    "axes, rows",
    [
        ({"x": "-X"}, [-1, -1, 1]),  # X flipped: Y, the remaining axis, follows
        ({"z": "-Z"}, [1, -1, -1]),  # Z flipped: Y follows
        ({"y": "-Y"}, [-1, -1, 1]),  # Y flipped by the user: X follows, Z stays up
        ({"x": "-X", "y": "-Y"}, [-1, -1, 1]),  # right-handed as asked: no warning
    ],
)
def test_three_sets_left_handed_axes_signs_reverse_another_set(axes, rows):
    rng = np.random.default_rng(13)
    R, h, f, pp, size = manhattan_camera(rng)
    prob = _problem(R, h, f, pp, size, "xyz", rng, count=3, axes=axes)
    res = solve_problem(prob)
    np.testing.assert_allclose(res["rotation"], np.diag(rows) @ R, atol=REL)
    assert np.linalg.det(res["rotation"]) == pytest.approx(1.0)
    assert any("left-handed" in w for w in res["warnings"]) == (len(axes) == 1)


def test_default_origin_is_first_x_and_first_y_line_intersection():
    rng = np.random.default_rng(14)
    R, h, f, pp, size = manhattan_camera(rng)
    prob = _problem(R, h, f, pp, size, "xy", rng)
    res = solve_problem(prob)
    x1 = np.array(prob["lines"]["x"][0])
    y1 = np.array(prob["lines"]["y"][0])

    def hom(s):
        return np.cross([s[0], s[1], 1.0], [s[2], s[3], 1.0])

    p = np.cross(hom(x1), hom(y1))
    np.testing.assert_allclose(res["origin_px"], p[:2] / p[2], rtol=1e-9)
    assert any("distance 10" in w for w in res["warnings"])
    M = np.array(res["camera_matrix_world"])
    # The placeholder camera sees the origin pixel at distance 10.
    Xc = R.T @ (np.zeros(3) - M[:3, 3])
    assert np.linalg.norm(Xc) == pytest.approx(10.0)
    np.testing.assert_allclose(pp + f * Xc[:2] / Xc[2], res["origin_px"], atol=1e-6)


def _frontal_camera(f=1000.0):
    """Camera whose x axis is the scene X axis: X lines are parallel (horizontal) in the image."""
    pp = np.array([640.0, 480.0])
    h = np.array([0.3, -6.0, 4.0])
    R = look_at_rotation(h, np.array([0.3, 0.0, 0.0]))
    return R, h, f, pp, (1280, 960)


def test_vanishing_point_at_infinity_known_focal_is_exact():
    rng = np.random.default_rng(15)
    R, h, f, pp, size = _frontal_camera()
    assert abs(R[0, 2]) < 1e-15  # the X direction is parallel to the image plane
    prob = _problem(R, h, f, pp, size, "xy", rng, focal_px=f, scale=_scale(R, h, f, pp))
    res = solve_problem(prob)
    _assert_pose(res, R, h, f)
    assert res["vanishing_points"]["x"]["image_px"] is None
    assert res["vanishing_points"]["y"]["image_px"] is not None


def test_vanishing_point_at_infinity_unknown_focal_is_an_error():
    rng = np.random.default_rng(16)
    R, h, f, pp, size = _frontal_camera()
    prob = _problem(R, h, f, pp, size, "xy", rng)
    with pytest.raises(CalibrationError, match="undetermined.*x lines"):
        solve_problem(prob)
    # Nearly parallel with noise: still reported as undetermined, not as non-orthogonal.
    prob["lines"]["x"] = (np.array(prob["lines"]["x"]) + rng.normal(scale=0.5, size=(4, 4))).tolist()
    with pytest.raises(CalibrationError, match="undetermined"):
        solve_problem(prob)


def test_residual_rms_and_noise_estimate():
    rng = np.random.default_rng(17)
    R, h, f, pp, size = manhattan_camera(rng)
    prob = _problem(R, h, f, pp, size, "xy", rng, count=2)
    res = solve_problem(prob)
    assert res["noise_source"] == "assumed" and res["noise_px"] == 1.0
    assert any("1 px is assumed" in w for w in res["warnings"])
    prob = _problem(R, h, f, pp, size, "xy", rng, count=5)
    res = solve_problem(prob)
    assert res["noise_source"] == "estimated" and res["noise_dof"] == 6
    assert res["vanishing_points"]["x"]["residual_rms_px"] < 1e-8
    assert res["vanishing_points"]["x"]["line_count"] == 5
    prob["line_noise_px"] = 0.7
    res = solve_problem(prob)
    assert res["noise_source"] == "given" and res["noise_px"] == 0.7


def test_edge_point_lines():
    rng = np.random.default_rng(18)
    R, h, f, pp, size = manhattan_camera(rng)
    prob = _problem(R, h, f, pp, size, "xy", rng, count=3, scale=_scale(R, h, f, pp))
    t = np.linspace(0, 1, 6)[:, None]
    noisy = []
    for s in prob["lines"]["x"]:
        s = np.array(s)
        pts = s[:2] + t * (s[2:] - s[:2])
        pts += rng.normal(scale=1e-7, size=pts.shape)
        noisy.append({"edge_points": pts.tolist(), "endpoints": s.tolist()})
    prob["lines"]["x"] = noisy
    res = solve_problem(prob)
    assert res["noise_source"] == "estimated"
    assert res["noise_px"] < 1e-6
    assert res["focal_px"] == pytest.approx(f, rel=1e-6)
    np.testing.assert_allclose(res["rotation"], R, atol=1e-6)


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda p: p.pop("image_size"), "no image_size"),
        (lambda p: p.update(image_size=[640]), "image_size"),
        (lambda p: p.update(image_size=[640, -1]), "image_size"),
        (lambda p: p.update(image_size=[640.5, 480]), "whole numbers"),
        (lambda p: p.update(image_size=["a", 480]), "number"),
        (lambda p: p.update(principal_point=[1e5, 0]), "principal point"),
        (lambda p: p.update(principal_point=[float("nan"), 0]), "finite"),
        (lambda p: p["lines"].update(x=p["lines"]["x"][:1]), "only one line"),
        (lambda p: p["lines"].pop("y"), "at least two line sets"),
        (lambda p: p["lines"]["x"].__setitem__(0, [5, 5, 5, 5]), "zero length"),
        (lambda p: p["lines"]["x"].__setitem__(0, [5, 5, float("inf"), 5]), "non-finite"),
        (lambda p: p["lines"]["x"].__setitem__(0, [5, 5, "a", 5]), "number"),
        (lambda p: p["lines"]["x"].__setitem__(0, [5, 5, 7]), r"\[x1, y1, x2, y2\]"),
        (lambda p: p["lines"]["x"].__setitem__(1, list(p["lines"]["x"][0])), "duplicates line 1"),
        (lambda p: p["lines"]["y"].__setitem__(1, list(p["lines"]["x"][0])), "same line"),
        (lambda p: p["lines"].update(w=[]), "Unknown line set"),
        (lambda p: p.update(lines=[1, 2]), "lines must be an object"),
        (lambda p: p.update(line_noise_px=-1), "negative"),
        (lambda p: p.update(line_noise_px="1"), "number"),
        (lambda p: p.update(focal_px=0), "positive"),
        (lambda p: p.update(focal_px=True), "number"),
        (lambda p: p.update(axes={"x": "+Q"}), "axes.x"),
        (lambda p: p.update(axes={"x": "+Y"}), "same scene axis"),
        (lambda p: p.update(options={"weighting": "best"}), "weighting"),
        (lambda p: p.update(options={"joint": "yes"}), "true or false"),
        (lambda p: p.update(estimate_principal_point=True), "three line sets"),
        (lambda p: p.update(grid={"points": []}), "both lines and grid"),
        (lambda p: p.update(scale={"point": [1, 2]}), "distance"),
        (lambda p: p.update(scale={"point": [1, 2], "distance": 0}), "positive"),
        (lambda p: p.update(origin=[1, 2, 3]), "pair of pixel"),
        (lambda p: p["lines"]["x"].__setitem__(0, [1e12, 0, 0, 0]), "implausibly far"),
    ],
)
def test_bad_inputs_raise_calibration_error(mutate, message):
    rng = np.random.default_rng(19)
    R, h, f, pp, size = manhattan_camera(rng)
    prob = _problem(R, h, f, pp, size, "xy", rng, count=3)
    mutate(prob)
    with pytest.raises(CalibrationError, match=message):
        solve_problem(prob)


def test_not_orthogonal_for_any_focal_length():
    # Two sets converging to vanishing points on the same side of the principal point.
    prob = {
        "image_size": [1000, 800],
        "lines": {
            "x": [[100, 100, 900, 150], [100, 300, 900, 250]],
            "y": [[100, 500, 900, 450], [100, 700, 900, 640]],
        },
    }
    with pytest.raises(CalibrationError, match="x and y lines meet at vanishing points that are not orth"):
        solve_problem(prob)


def test_all_lines_through_one_point():
    prob = {
        "image_size": [1000, 800],
        "lines": {
            "x": [[100, 100, 500, 400], [900, 100, 500, 400]],
            "y": [[100, 700, 500, 400], [900, 700, 500, 400]],
        },
    }
    with pytest.raises(CalibrationError, match="pass through one point"):
        solve_problem(prob)


def test_collinear_set_is_an_error():
    prob = {
        "image_size": [1000, 800],
        "lines": {
            "x": [[100, 100, 300, 200], [500, 300, 700, 400]],
            "y": [[100, 700, 500, 400], [900, 700, 500, 400]],
        },
    }
    with pytest.raises(CalibrationError, match="x set all lie on one line"):
        solve_problem(prob)


def test_not_a_dict():
    with pytest.raises(CalibrationError):
        solve_problem([1, 2])
    with pytest.raises(CalibrationError, match="no marks"):
        solve_problem({"image_size": [10, 10]})


def test_empty_set_is_ignored():
    rng = np.random.default_rng(20)
    R, h, f, pp, size = manhattan_camera(rng)
    prob = _problem(R, h, f, pp, size, "xy", rng)
    prob["lines"]["z"] = []
    res = solve_problem(prob)
    assert set(res["vanishing_points"]) == {"x", "y"}


def test_numpy_arrays_are_accepted_like_lists():
    rng = np.random.default_rng(21)
    R, h, f, pp, size = manhattan_camera(rng)
    prob = _problem(R, h, f, pp, size, "xy", rng)
    arr = {
        "image_size": np.array(size),
        "principal_point": pp,
        "lines": {k: np.array(v) for k, v in prob["lines"].items()},
    }
    assert solve_problem(arr)["focal_px"] == pytest.approx(solve_problem(prob)["focal_px"], rel=1e-15)


def test_no_drawing_warnings_for_derived_signs():
    rng = np.random.default_rng(22)
    R, h, f, pp, size = manhattan_camera(rng)
    prob = _problem(R, h, f, pp, size, "xz", rng)
    down = dict(prob, lines={"x": prob["lines"]["x"], "z": _reversed(prob["lines"]["z"])})
    res = solve_problem(down)
    assert not any("points down" in w or "below the X-Y plane" in w for w in res["warnings"])
    np.testing.assert_allclose(res["rotation"], R, atol=REL)
