# SPDX-License-Identifier: GPL-3.0-or-later
"""The square-grid board (Sects. 7-8) and its Appendix D correction: exactness, consistency, validation."""

import json
import math

import numpy as np
import pytest
from test_grid_synth import board_camera, board_points, noisy, rotation_about

from kanatani_addon.nvector import CalibrationError, fit_line
from kanatani_addon.nvector.grid import (
    GRID_LINES,
    consistency_residuals,
    homography_camera,
    reference_camera_positions,
    solve_grid,
    validate_grid_points,
    vanishing_point_solution,
)
from kanatani_addon.nvector.stats import t_quantile

FACING = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # rows e1, e2, e3: upright board
SIZE = (1920, 1080)
PP = np.array([960.0, 540.0])


def _cameras(seed, count):
    rng = np.random.default_rng(seed)
    return [board_camera(rng) for _ in range(count)]


def _max_constraint(points, pp, f):
    return max(float(np.abs(v).max()) for v in consistency_residuals(points, pp, f).values())


def _walk_numbers(obj):
    if isinstance(obj, dict):
        for v in obj.values():
            yield from _walk_numbers(v)
    elif isinstance(obj, list | tuple):
        for v in obj:
            yield from _walk_numbers(v)
    elif isinstance(obj, bool) or obj is None or isinstance(obj, str):
        return
    else:
        yield obj


# --- noise-free exactness -------------------------------------------------------------------------------


@pytest.mark.parametrize("correction", [True, False])
@pytest.mark.parametrize("camera", _cameras(11, 8))
def test_noise_free_board_is_solved_exactly(camera, correction):
    f, R, t, pp, size = camera
    square = 0.025
    pts = board_points(f, R, t, pp)
    res = solve_grid(pts, pp, size, square_size=square, correction=correction)
    h = -(R @ t) * square
    assert res["focal_px"] == pytest.approx(f, rel=1e-9)
    assert res["focal_source"] == "estimated"
    assert res["focal_method"] == ("grid_corrected" if correction else "eq17")
    np.testing.assert_allclose(res["rotation"], R, atol=1e-9)
    np.testing.assert_allclose(res["camera_position"], h, atol=1e-9 * np.linalg.norm(h))
    assert res["camera_distance"] == pytest.approx(np.linalg.norm(t) * square, rel=1e-9)
    # The vanishing points are the images of the scene axes.
    for key, e in (("x", R[0]), ("y", R[1])):
        vp = res["vanishing_points"][key]
        np.testing.assert_allclose(vp["nvector"], e, atol=1e-9)
        if abs(e[2]) > 1e-3:
            np.testing.assert_allclose(vp["image_px"], pp + f * e[:2] / e[2], rtol=1e-8)
    np.testing.assert_allclose(res["horizon"]["nvector"], R[2], atol=1e-9)
    assert res["orthogonality_deg"] == pytest.approx(90.0, abs=1e-7)
    grid = res["grid"]
    np.testing.assert_allclose(grid["points_model"], pts, atol=1e-9 * max(size))
    if correction:
        np.testing.assert_allclose(grid["points_corrected"], pts, atol=1e-9 * max(size))
    else:
        assert grid["points_corrected"] is None
    assert grid["residual_rms_px"] < 1e-9 * max(size)
    np.testing.assert_allclose(grid["reference_camera_distances"], np.linalg.norm(t) * square, rtol=1e-9)


@pytest.mark.parametrize("correction", [True, False])
@pytest.mark.parametrize("camera", _cameras(12, 4))
def test_noise_free_board_with_given_focal_length(camera, correction):
    f, R, t, pp, size = camera
    pts = board_points(f, R, t, pp)
    res = solve_grid(pts, pp, size, focal_px=f, noise_px=0.5, correction=correction)
    assert res["focal_px"] == f
    assert res["focal_std_px"] == 0.0
    assert res["focal_source"] == "given"
    assert res["noise_source"] == "given" and res["noise_px"] == 0.5
    np.testing.assert_allclose(res["rotation"], R, atol=1e-9)
    np.testing.assert_allclose(res["camera_position"], -(R @ t), atol=1e-9 * np.linalg.norm(t))
    if correction:
        assert res["grid"]["dof"] == 12


def test_uniform_weighting_is_exact_on_noise_free_points():
    f, R, t, pp, size = _cameras(13, 1)[0]
    res = solve_grid(board_points(f, R, t, pp), pp, size, correction=False, weighting="uniform")
    assert res["focal_px"] == pytest.approx(f, rel=1e-9)
    np.testing.assert_allclose(res["rotation"], R, atol=1e-9)


def test_homography_start_is_exact_on_noise_free_points():
    for f, R, t, pp, _ in _cameras(14, 4):
        f0, R0, t0 = homography_camera(board_points(f, R, t, pp), pp)
        assert f0 == pytest.approx(f, rel=1e-8)
        np.testing.assert_allclose(R0, R, atol=1e-8)
        np.testing.assert_allclose(t0, t, rtol=1e-8)


def test_labelling_from_the_top_right_rotates_the_axes():
    """Starting the numbering at another corner (two places on) is the same board turned by 90 degrees:
    the new X axis is the old -Y and the new Y the old X."""
    f, R, t, pp, size = _cameras(15, 1)[0]
    pts = board_points(f, R, t, pp)
    res = solve_grid(pts[[2, 3, 4, 5, 6, 7, 0, 1, 8]], pp, size)
    np.testing.assert_allclose(res["rotation"], np.array([-R[1], R[0], R[2]]), atol=1e-9)
    np.testing.assert_allclose(res["camera_position"], -(np.array([-R[1], R[0], R[2]]) @ t), atol=1e-8)


# --- the correction ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("known_focal", [False, True])
def test_corrected_points_satisfy_all_appendix_d_constraints(known_focal):
    rng = np.random.default_rng(21)
    for f, R, t, pp, size in _cameras(22, 5):
        raw = noisy(board_points(f, R, t, pp), rng, 1.5)
        res = solve_grid(raw, pp, size, focal_px=f if known_focal else None)
        corrected = np.array(res["grid"]["points_corrected"])
        f_hat = res["focal_px"]
        assert _max_constraint(raw, pp, f_hat) > 1e-5
        assert _max_constraint(corrected, pp, f_hat) < 1e-10
        assert res["grid"]["converged"]
        # The displacement is what the noise level implies: about sqrt(11 / 18) eps per point.
        assert 0.1 < res["grid"]["residual_rms_px"] < 4.0


def test_pose_is_independent_of_the_reference_point_after_correction_only():
    rng = np.random.default_rng(31)
    for f, R, t, pp, size in _cameras(32, 5):
        raw = noisy(board_points(f, R, t, pp), rng, 1.0)
        corr = solve_grid(raw, pp, size, square_size=0.04)
        Rc = np.array(corr["rotation"])
        h_corr = reference_camera_positions(corr["grid"]["points_corrected"], pp, corr["focal_px"], Rc, 0.04)
        spread = np.abs(h_corr - h_corr.mean(axis=0)).max() / np.linalg.norm(h_corr[0])
        assert spread < 1e-10
        np.testing.assert_allclose(h_corr, np.tile(corr["camera_position"], (8, 1)), rtol=1e-9, atol=1e-12)
        plain = solve_grid(raw, pp, size, square_size=0.04, correction=False)
        h_raw = reference_camera_positions(raw, pp, plain["focal_px"], np.array(plain["rotation"]), 0.04)
        assert np.abs(h_raw - h_raw.mean(axis=0)).max() / np.linalg.norm(h_raw[0]) > 1e-5


def test_paper_steps_on_the_corrected_points_reproduce_the_correction():
    """Steps 1-6 and 8-9 of Sect. 8 applied to the corrected points give the corrected camera itself."""
    rng = np.random.default_rng(41)
    for f, R, t, pp, size in _cameras(42, 4):
        res = solve_grid(noisy(board_points(f, R, t, pp), rng, 1.0), pp, size)
        pts = np.array(res["grid"]["points_corrected"])
        sol = vanishing_point_solution(pts, pp, 1000.0)
        assert sol.focal_px == pytest.approx(res["focal_px"], rel=1e-9)
        np.testing.assert_allclose(sol.rotation, res["rotation"], atol=1e-9)
        np.testing.assert_allclose(sol.origin_distances, res["camera_distance"], rtol=1e-9)
        # Exact lines: the fits through the corrected points have no residual.
        assert np.abs(sol.line_residuals).max() < 1e-9


def test_correction_lowers_the_displacement_to_the_minimum():
    """The corrected configuration is at least as close to the marks as the plain camera's reprojection."""
    rng = np.random.default_rng(51)
    for f, R, t, pp, size in _cameras(52, 4):
        raw = noisy(board_points(f, R, t, pp), rng, 2.0)
        corr = solve_grid(raw, pp, size)
        plain = solve_grid(raw, pp, size, correction=False)
        assert corr["grid"]["residual_rms_px"] <= plain["grid"]["residual_rms_px"] + 1e-12


def test_one_vanishing_point_at_infinity_needs_the_correction():
    """Board tilted about the image x axis only: the rows stay parallel in the image (m at infinity), so
    Eq. (17) is 0/0, but the square's aspect still fixes f (|a| = |b|, module docstring)."""
    f = 1500.0
    R = (rotation_about([1, 0, 0], np.radians(40)) @ FACING.T).T
    t = np.array([0.2, -0.1, 6.0])
    pts = board_points(f, R, t, PP)
    assert abs(R[0, 2]) < 1e-15
    res = solve_grid(pts, PP, SIZE)
    assert res["focal_px"] == pytest.approx(f, rel=1e-9)
    np.testing.assert_allclose(res["rotation"], R, atol=1e-9)
    assert res["vanishing_points"]["x"]["image_px"] is None
    with pytest.raises(CalibrationError, match="focal length cannot be determined"):
        solve_grid(pts, PP, SIZE, correction=False)
    res = solve_grid(pts, PP, SIZE, focal_px=f, correction=False)
    np.testing.assert_allclose(res["rotation"], R, atol=1e-9)


@pytest.mark.parametrize("correction", [True, False])
def test_face_on_board_needs_the_focal_length(correction):
    f = 1400.0
    R = FACING.copy()
    t = np.array([0.3, 0.2, 7.0])
    pts = board_points(f, R, t, PP)
    with pytest.raises(CalibrationError, match="cannot be determined.*tilted"):
        solve_grid(pts, PP, SIZE, correction=correction)
    rng = np.random.default_rng(61)
    with pytest.raises(CalibrationError, match="cannot be determined"):
        solve_grid(noisy(pts, rng, 1.0), PP, SIZE, correction=correction)
    res = solve_grid(pts, PP, SIZE, focal_px=f, correction=correction)
    np.testing.assert_allclose(res["rotation"], R, atol=1e-9)
    np.testing.assert_allclose(res["camera_position"], -(R @ t), atol=1e-9 * np.linalg.norm(t))
    assert res["vanishing_points"]["x"]["image_px"] is None
    assert res["vanishing_points"]["y"]["image_px"] is None


def test_slight_tilt_warns_that_f_is_poorly_determined():
    R = (rotation_about([0.6, 0.8, 0], np.radians(5)) @ FACING.T).T
    pts = noisy(board_points(1500.0, R, np.array([0.0, 0.0, 6.0]), PP), np.random.default_rng(7), 0.7)
    res = solve_grid(pts, PP, SIZE, noise_px=1.0)
    assert any("poorly determined" in w for w in res["warnings"])


# --- the result dict ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("correction", [True, False])
@pytest.mark.parametrize("noise", [None, 1.0])
def test_result_has_the_schema_keys_and_only_finite_numbers(correction, noise):
    rng = np.random.default_rng(71)
    f, R, t, pp, size = _cameras(72, 1)[0]
    res = solve_grid(
        noisy(board_points(f, R, t, pp), rng, 1.0),
        pp,
        size,
        square_size=0.03,
        noise_px=noise,
        correction=correction,
    )
    keys = (
        "mode",
        "focal_px",
        "focal_std_px",
        "focal_ci95_px",
        "focal_source",
        "focal_method",
        "rotation",
        "axes_camera",
        "rotation_std_deg",
        "camera_position",
        "camera_distance",
        "vanishing_points",
        "horizon",
        "orthogonality_deg",
        "orthogonality_z",
        "noise_px",
        "noise_source",
        "grid",
        "warnings",
    )
    for key in keys:
        assert key in res, key
    assert res["mode"] == "grid"
    assert res["noise_source"] == ("estimated" if noise is None else "given")
    assert set(res["vanishing_points"]) == {"x", "y"}
    for vp in res["vanishing_points"].values():
        assert set(vp) >= {"nvector", "covariance", "image_px", "residual_rms_px", "line_count"}
        assert np.array(vp["covariance"]).shape == (3, 3)
    assert len(res["grid"]["points_model"]) == 9
    lo, hi = res["focal_ci95_px"]
    assert lo < res["focal_px"] < hi
    assert all(math.isfinite(v) for v in _walk_numbers(res))
    json.dumps(res, allow_nan=False)
    # This camera is tilted mostly about the image y axis: the plain Eq. (17) is weak there (one vanishing
    # point far away), the correction is not.
    assert 0 < res["focal_std_px"] < (0.03 if correction else 0.25) * res["focal_px"]
    assert all(0 < s < 5 for s in res["rotation_std_deg"])
    if correction:
        assert len(res["camera_position_std"]) == 3 and res["camera_distance_std"] > 0
        # The interval of f uses Student's t with the residual's degrees of freedom when eps is estimated.
        q = t_quantile(0.975, 11) if noise is None else 1.959963984540054
        assert (hi - lo) / 2 == pytest.approx(q * res["focal_std_px"], rel=1e-12)


def test_noise_level_scales_the_uncertainty_only():
    rng = np.random.default_rng(81)
    f, R, t, pp, size = _cameras(82, 1)[0]
    raw = noisy(board_points(f, R, t, pp), rng, 1.0)
    a = solve_grid(raw, pp, size, noise_px=1.0)
    b = solve_grid(raw, pp, size, noise_px=2.0)
    assert a["focal_px"] == b["focal_px"]
    assert b["focal_std_px"] == pytest.approx(2 * a["focal_std_px"], rel=1e-12)
    np.testing.assert_allclose(b["rotation_std_deg"], 2 * np.array(a["rotation_std_deg"]), rtol=1e-12)


def test_points_off_the_grid_are_reported():
    f, R, t, pp, size = _cameras(91, 1)[0]
    pts = board_points(f, R, t, pp)
    moved = pts.copy()
    moved[1] += 0.15 * (pts[2] - pts[1])
    res = solve_grid(moved, pp, size)
    assert any("deviate" in w and "P2" in w for w in res["warnings"])
    res = solve_grid(noisy(pts, np.random.default_rng(92), 1.0), pp, size, noise_px=0.05)
    assert any("more than the given point noise" in w for w in res["warnings"])
    assert not solve_grid(noisy(pts, np.random.default_rng(92), 1.0), pp, size, noise_px=1.0)["warnings"]


def test_grossly_wrong_grid_is_rejected():
    f, R, t, pp, size = _cameras(93, 1)[0]
    pts = board_points(f, R, t, pp)
    # Outer ring of a 2 x 2 board whose middle row is pushed far towards the top: still convex, no grid.
    bad = pts.copy()
    bad[[7, 8, 3]] += 0.85 * (pts[[0, 1, 2]] - pts[[7, 8, 3]])
    with pytest.raises(CalibrationError, match="not the image of a square grid"):
        solve_grid(bad, pp, size)


# --- validation -------------------------------------------------------------------------------------------


def _good_points():
    f, R, t, pp, _ = _cameras(101, 1)[0]
    return board_points(f, R, t, pp), pp


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda p: p[:8], "exactly nine points"),
        (lambda p: np.vstack([p, p[:1]]), "exactly nine points"),
        (lambda p: p[:, :1], "exactly nine points"),
        (lambda p: "nine points", "nine"),
        (lambda p: np.where(np.arange(18).reshape(9, 2) == 7, np.nan, p), "P4 has no finite position"),
        (lambda p: np.where(np.arange(18).reshape(9, 2) == 0, np.inf, p), "P1 has no finite position"),
        (lambda p: p[[0, 0, 2, 3, 4, 5, 6, 7, 8]], "P1 and P2 are at the same place"),
        (lambda p: np.outer(np.linspace(0, 1, 9), [300.0, 200.0]) + 50, "lie on one straight line"),
        (lambda p: p[[0, 7, 6, 5, 4, 3, 2, 1, 8]], "counter-clockwise"),
        (lambda p: p[[0, 1, 2, 7, 8, 3, 6, 5, 4]], "row by row"),
        (lambda p: p[[8, 0, 1, 2, 3, 4, 5, 6, 7]], "middle point first"),
        (lambda p: p[[0, 7, 6, 1, 8, 5, 2, 3, 4]], "column by column"),
        (lambda p: p[[1, 0, 2, 3, 4, 5, 6, 7, 8]], "not in the order P1..P9"),
        (lambda p: p[[0, 1, 2, 3, 8, 5, 6, 7, 4]], "not in the order P1..P9"),
    ],
)
def test_implausible_grids_are_rejected_with_a_sentence(make, message):
    pts, pp = _good_points()
    with pytest.raises(CalibrationError, match=message) as info:
        solve_grid(make(pts), pp, SIZE)
    text = str(info.value)
    assert text.endswith(".") and "Traceback" not in text and "nan" not in text.lower().replace("nan ", "")


def test_mirror_order_is_explained_with_the_right_order():
    pts, pp = _good_points()
    with pytest.raises(CalibrationError) as info:
        validate_grid_points(pts[::-1][[1, 2, 3, 4, 5, 6, 7, 8, 0]])
    assert "clockwise from the top-left" in str(info.value)


def test_a_perspective_board_with_strong_foreshortening_is_plausible():
    R = (rotation_about([1, 0.2, 0], np.radians(72)) @ FACING.T).T
    pts = board_points(1200.0, R, np.array([0.0, 0.0, 5.0]), PP)
    np.testing.assert_array_equal(validate_grid_points(pts), pts)
    assert solve_grid(pts, PP, SIZE)["focal_px"] == pytest.approx(1200.0, rel=1e-9)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"square_size": 0}, "square size"),
        ({"square_size": -1}, "square size"),
        ({"square_size": float("nan")}, "square size"),
        ({"noise_px": 0}, "point noise"),
        ({"noise_px": "x"}, "point noise"),
        ({"focal_px": -10}, "focal length"),
        ({"focal_px": float("inf")}, "focal length"),
        ({"weighting": "best"}, "weighting"),
        ({"principal_point": [np.nan, 3]}, "principal point"),
        ({"principal_point": [1, 2, 3]}, "principal point"),
        ({"image_size": [0, 100]}, "image size"),
    ],
)
def test_bad_parameters_are_rejected(kwargs, message):
    pts, pp = _good_points()
    args = {"points_px": pts, "principal_point": pp, "image_size": SIZE}
    args.update(kwargs)
    with pytest.raises(CalibrationError, match=message):
        solve_grid(**args)


def test_points_outside_the_image_are_warned_about():
    pts, pp = _good_points()
    res = solve_grid(pts, pp, (800, 600))
    assert any("outside the image" in w for w in res["warnings"])


# --- building blocks ---------------------------------------------------------------------------------------


def test_line_covariance_reflects_the_actual_three_points():
    """fit_line's V[n] (core) for three grid points equals first-order propagation of isotropic point noise
    (per-axis variance eps^2 / 2) through the fitted N-vector, for the actual unequal spacing."""
    f, R, t, pp, _ = _cameras(111, 1)[0]
    pts = board_points(f, R, t, pp)
    for tri in GRID_LINES:
        p = pts[list(tri)]
        fit = fit_line(p, pp, 900.0, noise_px=2.0)
        J = np.zeros((3, 6))
        step = 1e-5
        for k in range(6):
            d = np.zeros(6)
            d[k] = step
            J[:, k] = (
                fit_line((p.ravel() + d).reshape(3, 2), pp, 900.0, noise_px=2.0).n
                - fit_line((p.ravel() - d).reshape(3, 2), pp, 900.0, noise_px=2.0).n
            ) / (2 * step)
        np.testing.assert_allclose(fit.V, 2.0**2 / 2 * J @ J.T, atol=1e-6 * np.abs(fit.V).max())


# --- property: any input gives a finite result or a CalibrationError --------------------------------------

hypothesis = pytest.importorskip("hypothesis")
st = hypothesis.strategies


def _finite_or_error(points, focal=None, noise=None, correction=True):
    try:
        with np.errstate(divide="raise", invalid="raise", over="raise", under="ignore"):
            res = solve_grid(points, PP, SIZE, noise_px=noise, focal_px=focal, correction=correction)
    except CalibrationError as err:
        assert str(err).endswith(".")
        return
    assert all(math.isfinite(v) for v in _walk_numbers(res))
    json.dumps(res, allow_nan=False)


@hypothesis.settings(max_examples=150, deadline=None, derandomize=True)
@hypothesis.given(
    seed=st.integers(0, 2**32 - 1),
    jitter=st.sampled_from([0.0, 1.0, 10.0, 60.0, 200.0]),
    scale=st.sampled_from([1e-4, 1.0, 1e4]),
    focal=st.sampled_from([None, 1000.0]),
    correction=st.booleans(),
)
def test_perturbed_boards_give_a_finite_result_or_an_error(seed, jitter, scale, focal, correction):
    rng = np.random.default_rng(seed)
    f, R, t, pp, _ = board_camera(rng)
    pts = board_points(f, R, t, pp)
    pts = PP + (pts - PP) * scale + rng.normal(scale=jitter, size=pts.shape)
    _finite_or_error(pts, focal=focal, correction=correction)


@hypothesis.settings(max_examples=150, deadline=None, derandomize=True)
@hypothesis.given(
    points=st.lists(st.tuples(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4)), min_size=9, max_size=9),
    noise=st.sampled_from([None, 0.5]),
)
def test_arbitrary_points_give_a_finite_result_or_an_error(points, noise):
    _finite_or_error(np.array(points), noise=noise)


@pytest.mark.parametrize("kind", ["triple", "pair", "corners"])
def test_degenerate_boards_give_a_finite_result_or_an_error(kind):
    f, R, t, pp, _ = _cameras(121, 1)[0]
    pts = board_points(f, R, t, pp)
    if kind == "triple":  # three corners on one line with the middle row
        pts[[0, 8, 4]] = pts[[7, 8, 3]]
    elif kind == "pair":  # two points almost together
        pts[1] = pts[0] + 1e-7
    else:  # the middle points exactly at the corners' centroid of each side
        pts[[1, 3, 5, 7]] = (pts[[0, 2, 4, 6]] + pts[[2, 4, 6, 0]]) / 2
        pts[8] = pts[:4].mean(axis=0) * 0 + pts[[0, 2, 4, 6]].mean(axis=0)
    for correction in (True, False):
        _finite_or_error(pts, correction=correction)
