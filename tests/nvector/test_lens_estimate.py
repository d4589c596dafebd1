# SPDX-License-Identifier: GPL-3.0-or-later
"""The lens estimated from the lines (lens_estimate.py): exact recovery from noise-free marks (1e-9), the
result contract, the sentences for bad requests, and a small fixed-seed Monte Carlo (bench/lens.py has the
large one). The vectorised undistortion (distortion.MarkTable) is checked against the per-point one."""

import json
import math
import os
import sys

import numpy as np
import pytest
from test_grid_synth import board_camera, board_points

from kanatani_addon.nvector import CalibrationError, solve_problem
from kanatani_addon.nvector.distortion import MarkTable, distort_pixels, undistort_pixels

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "bench"))

from lens_scenes import lens_scene  # noqa: E402  (numpy and the add-on only)

REL = 1e-9


def _estimate(problem, names=("k1",), **extra):
    return solve_problem({**problem, "lens_distortion": {"estimate": list(names)}, **extra})


def _rotation_close(R, truth, atol):
    np.testing.assert_allclose(np.abs(np.asarray(R)), np.abs(np.asarray(truth)), atol=atol)
    np.testing.assert_allclose(np.asarray(R) @ np.asarray(truth).T, np.eye(3), atol=atol)


# ---------------------------------------------------------------------------------------- exact recovery


@pytest.mark.parametrize("seed", range(2))
def test_noise_free_edge_points_give_k1_f_and_r_exactly(seed):
    prob, truth = lens_scene(seed, k=(-0.1, 0.0, 0.0), per_set=4, edge_points=12, sigma=0.0)
    res = _estimate(prob)
    lens = res["lens_distortion"]
    assert lens["k1"] == pytest.approx(-0.1, abs=REL)
    assert res["focal_px"] == pytest.approx(truth["focal_px"], rel=REL)
    _rotation_close(res["rotation"], truth["rotation"], 1e-9)
    assert lens["source"] == "estimated" and lens["estimated"] == ["k1"]
    assert lens["k2"] == 0.0 and lens["k3"] == 0.0


def test_noise_free_k1_and_k2_are_recovered_exactly():
    prob, truth = lens_scene(3, k=(-0.12, 0.03, 0.0), per_set=3, edge_points=8, sigma=0.0)
    res = _estimate(prob, ("k1", "k2"))
    assert res["lens_distortion"]["k1"] == pytest.approx(-0.12, abs=REL)
    assert res["lens_distortion"]["k2"] == pytest.approx(0.03, abs=1e-8)
    assert res["focal_px"] == pytest.approx(truth["focal_px"], rel=REL)


def test_noise_free_endpoint_lines_of_three_sets_give_k1_exactly():
    # no edge points: only the lines' misfit at their vanishing points, with orthogonality, shows the lens
    prob, truth = lens_scene(4, k=(-0.15, 0.0, 0.0), per_set=5, edge_points=0, sigma=0.0)
    res = _estimate(prob)
    assert res["lens_distortion"]["k1"] == pytest.approx(-0.15, abs=REL)
    assert res["focal_px"] == pytest.approx(truth["focal_px"], rel=REL)


def test_the_estimate_works_with_an_estimated_principal_point():
    prob, truth = lens_scene(5, k=(-0.08, 0.0, 0.0), per_set=4, edge_points=12, sigma=0.0)
    res = _estimate(prob, estimate_principal_point=True)
    assert res["principal_point_source"] == "estimated"
    assert res["lens_distortion"]["k1"] == pytest.approx(-0.08, abs=REL)
    assert res["focal_px"] == pytest.approx(truth["focal_px"], rel=REL)
    np.testing.assert_allclose(res["principal_point"], truth["principal_point"], atol=1e-6)


def test_the_estimate_works_in_grid_mode():
    f, R, t, pp, size = board_camera(np.random.default_rng(21), coverage=0.6)
    points = distort_pixels(board_points(f, R, t, pp), pp, f, (-0.12, 0.0, 0.0))
    prob = {"image_size": list(size), "principal_point": pp.tolist(), "grid": {"points": points.tolist()}}
    res = _estimate(prob)
    assert res["mode"] == "grid"
    assert res["lens_distortion"]["k1"] == pytest.approx(-0.12, abs=REL)
    assert res["focal_px"] == pytest.approx(f, rel=REL)
    assert res["lens_distortion"]["dof"] == 18 - 7 - 1


def test_a_fixed_k2_is_kept_while_k1_is_estimated():
    prob, truth = lens_scene(6, k=(-0.1, 0.02, 0.0), per_set=4, edge_points=12, sigma=0.0)
    res = solve_problem({**prob, "lens_distortion": {"estimate": ["k1"], "k2": 0.02}})
    assert res["lens_distortion"]["k2"] == 0.02
    assert res["lens_distortion"]["k1"] == pytest.approx(-0.1, abs=REL)


# ------------------------------------------------------------------------------------------ the contract


def test_the_result_carries_the_estimate_its_sd_and_its_significance():
    prob, truth = lens_scene(7, k=(-0.1, 0.0, 0.0), per_set=5, edge_points=20, sigma=0.3)
    res = _estimate(prob)
    lens = res["lens_distortion"]
    assert lens["model"] == "polynomial" and lens["source"] == "estimated"
    assert 0 < lens["k1_std"] < 0.01
    assert lens["k1_z"] == pytest.approx(lens["k1"] / lens["k1_std"], rel=1e-12)
    assert lens["k1_significant"] is True
    assert lens["covariance"] == [[pytest.approx(lens["k1_std"] ** 2, rel=1e-12)]]
    assert lens["noise_source"] == "estimated" and 0.2 < lens["noise_px"] < 0.4
    assert lens["dof"] == 15 * 19 - 4 - 1
    json.dumps(res, allow_nan=False)  # plain, finite numbers
    # the lens's share is added to the focal length's uncertainty
    known = solve_problem({**prob, "lens_distortion": {"k1": lens["k1"]}})
    assert known["focal_px"] == pytest.approx(res["focal_px"], rel=1e-6)
    assert res["focal_std_px"] > known["focal_std_px"]
    lo, hi = res["focal_ci95_px"]
    assert (hi - lo) / 2 == pytest.approx(1.959963984540054 * res["focal_std_px"], rel=0.01)


def test_given_noise_is_used_for_the_uncertainty():
    prob, _ = lens_scene(7, k=(-0.1, 0.0, 0.0), per_set=5, edge_points=20, sigma=0.3)
    est = _estimate(prob)["lens_distortion"]
    given = _estimate(prob, line_noise_px=0.6)["lens_distortion"]
    assert given["noise_source"] == "given" and given["noise_px"] == 0.6
    assert given["k1"] == pytest.approx(est["k1"], abs=1e-6)
    # the same information, twice the noise
    assert given["k1_std"] / est["k1_std"] == pytest.approx(0.6 / est["noise_px"], rel=1e-3)


def test_no_lens_is_not_significant():
    prob, _ = lens_scene(8, k=(0.0, 0.0, 0.0), per_set=5, edge_points=20, sigma=0.3)
    lens = _estimate(prob)["lens_distortion"]
    assert abs(lens["k1_z"]) < 3
    assert lens["k1_significant"] == (abs(lens["k1_z"]) > 1.96)


# ---------------------------------------------------------------------------------------- bad requests


@pytest.mark.parametrize(
    "lens, message",
    [
        ({"estimate": ["k4"]}, 'Unknown coefficient "k4"'),
        ({"estimate": ["k3"]}, "k3 cannot be estimated"),
        ({"estimate": []}, "must be a list of coefficient names"),
        ({"estimate": [1]}, "must be a list of coefficient names"),
        ({"estimate": ["k1", "k1"]}, "named twice"),
        ({"estimate": ["k2"]}, "only together with k1"),
        ({"estimate": ["k1"], "k1": -0.1}, "both given"),
        ({"estimate": ["k1", "k2"], "k2": 0.0}, "both given"),
        ({"estimate": ["k1"], "k5": 0.1}, 'Unknown lens_distortion entry "k5"'),
        ({"estimate": ["k1"], "k2": "x"}, "k2 must be a finite number"),
        ({"estimate": ["k1"], "model": "division"}, 'model "division" is not supported'),
    ],
)
def test_bad_requests_get_a_sentence(lens, message):
    prob, _ = lens_scene(9, per_set=3, edge_points=8, sigma=0.3)
    with pytest.raises(CalibrationError, match=message):
        solve_problem({**prob, "lens_distortion": lens})


def test_too_few_marks_to_see_a_lens_is_an_error():
    prob, _ = lens_scene(10, per_set=3, edge_points=0, sigma=0.3)
    # two sets of two-point lines, two and three lines: every line fits its vanishing point exactly
    prob["lines"] = {"x": prob["lines"]["x"][:2], "y": prob["lines"]["y"][:3]}
    with pytest.raises(CalibrationError, match="too few to see a lens"):
        _estimate(prob)
    prob["lines"]["x"] = prob["lines"]["x"][:2]
    prob["lines"]["y"] = prob["lines"]["y"][:2]
    with pytest.raises(CalibrationError, match="too few to see a lens"):
        _estimate(prob)


def test_malformed_marks_get_the_solvers_own_message():
    prob, _ = lens_scene(11, per_set=3, edge_points=0, sigma=0.3)
    prob["lines"]["x"][0] = [1.0, 2.0, "3.0", 4.0]
    with pytest.raises(CalibrationError) as pinhole:
        solve_problem(prob)
    for lens in ({"estimate": ["k1"]}, {"k1": -0.1}):
        with pytest.raises(CalibrationError) as err:
            solve_problem({**prob, "lens_distortion": lens})
        assert str(err.value) == str(pinhole.value)


@pytest.mark.parametrize(
    "change", [{"image_size": None}, {"image_size": "ab"}, {"image_size": [10**400, 960]}, {"lines": {}}]
)
def test_a_bad_image_size_or_no_lines_gets_the_solvers_message(change):
    prob, _ = lens_scene(11, per_set=3, edge_points=0, sigma=0.3)
    prob.update(change)
    if change.get("image_size", 0) is None:
        del prob["image_size"]
    with pytest.raises(CalibrationError) as pinhole:
        solve_problem(prob)
    with pytest.raises(CalibrationError) as err:
        _estimate(prob)
    assert str(err.value) == str(pinhole.value)


@pytest.mark.parametrize("value", [1e308, 1e300, float("inf")])
def test_a_far_coordinate_is_blamed_not_the_lens(value, recwarn):
    prob, _ = lens_scene(12, per_set=3, edge_points=0, sigma=0.3)
    prob["lines"]["y"][1][2] = value
    with pytest.raises(CalibrationError) as pinhole:
        solve_problem(prob)
    for lens in ({"estimate": ["k1"]}, {"k1": -0.1}):
        with pytest.raises(CalibrationError) as err:
            solve_problem({**prob, "lens_distortion": lens})
        assert str(err.value) == str(pinhole.value)
        assert "lens" not in str(err.value)
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]


def test_a_huge_integer_coefficient_is_a_sentence():
    prob, _ = lens_scene(12, per_set=3, edge_points=0, sigma=0.3)
    with pytest.raises(CalibrationError, match="k1 must be a finite number"):
        solve_problem({**prob, "lens_distortion": {"k1": 10**400}})


def test_a_fold_over_names_the_mark():
    prob, _ = lens_scene(13, per_set=3, edge_points=0, sigma=0.3)
    with pytest.raises(
        CalibrationError, match=r"fold the image over inside the marked area \(first at line 1 of the x set"
    ):
        solve_problem({**prob, "lens_distortion": {"k1": -3.0}, "focal_px": 500.0})


def test_a_mark_far_outside_the_image_is_blamed_for_a_fold_over():
    prob, _ = lens_scene(13, per_set=3, edge_points=0, sigma=0.3)
    prob["lines"]["z"][2][3] = 5e5
    for lens in ({"k1": -0.1}, {"estimate": ["k1"]}):
        with pytest.raises(
            CalibrationError, match=r"Line 3 of the z set has a mark at .* outside the 1280x960"
        ):
            solve_problem({**prob, "lens_distortion": lens, "focal_px": 1000.0})
    prob["lines"]["z"][2][3] = 2000.0  # no fold-over there, but the photo's lens says nothing so far out
    with pytest.raises(CalibrationError, match=r"Line 3 of the z set has a mark at .* far outside the 1280x"):
        solve_problem({**prob, "lens_distortion": {"estimate": ["k1"]}})


# --------------------------------------------------------------------------- the vectorised undistortion


def test_the_mark_table_undistorts_every_mark_as_the_per_point_function_does():
    prob, _ = lens_scene(14, per_set=3, edge_points=6, sigma=0.3)
    prob["lines"]["x"][1]["endpoints"] = [100.0, 120.0, 300.0, 330.0]
    prob["lines"]["y"] = [
        [200.0, 210.0, 400.0, 380.0],
        {"edge_points": [[5.0, 6.0], [7.0, 8.0], [9.0, 11.0]]},
    ]
    prob["lines"]["z"] = [[1.0, 2.0, 3.0, 4.0], [10.0, 20.0, 30.0, 45.0]]
    prob["scale"] = {"origin": [600.0, 500.0], "point": [700.0, 420.0], "distance": 2.0}
    prob["origin"] = [610.0, 480.0]
    k, f = (-0.2, 0.05, -0.01), 950.0
    c = prob["principal_point"]
    out = MarkTable(prob).problem_at(f, k)
    assert "lens_distortion" not in out

    def und(p):
        return undistort_pixels(np.reshape(p, (-1, 2)), c, f, k)

    for name, entries in prob["lines"].items():
        for before, after in zip(entries, out["lines"][name], strict=True):
            if isinstance(before, dict):
                np.testing.assert_allclose(
                    after["edge_points"], und(before["edge_points"]), rtol=0, atol=1e-9
                )
                if "endpoints" in before:
                    np.testing.assert_allclose(
                        np.reshape(after["endpoints"], (-1, 2)), und(before["endpoints"])
                    )
            else:
                np.testing.assert_allclose(np.reshape(after, (-1, 2)), und(before), rtol=0, atol=1e-9)
    np.testing.assert_allclose([out["scale"]["origin"]], und(prob["scale"]["origin"]), atol=1e-9)
    np.testing.assert_allclose([out["origin"]], und(prob["origin"]), atol=1e-9)
    assert out["scale"]["distance"] == 2.0
    grid = {
        "image_size": [1280, 960],
        "grid": {"points": [[100.0 + 10 * i, 200.0 + 7 * i] for i in range(9)]},
    }
    g = MarkTable(grid).problem_at(f, k)["grid"]["points"]
    np.testing.assert_allclose(g, undistort_pixels(grid["grid"]["points"], [640, 480], f, k), atol=1e-9)


def test_a_large_set_is_undistorted_in_one_block():
    rng = np.random.default_rng(15)
    seg = rng.uniform(0, 1000, size=(5000, 4))
    prob = {"image_size": [1000, 800], "lines": {"x": seg.tolist(), "y": seg[:10].tolist()}}
    table = MarkTable(prob)
    assert table.points.shape == (10020, 2)
    np.testing.assert_array_equal(table.line_count, 2)
    out = table.problem_at(900.0, (-0.1, 0.0, 0.0))["lines"]["x"]
    np.testing.assert_allclose(
        np.reshape(out, (-1, 2)),
        undistort_pixels(seg.reshape(-1, 2), [500, 400], 900.0, (-0.1, 0, 0)),
        atol=1e-9,
    )


# ------------------------------------------------------------------------------------ statistics (small)


@pytest.mark.slow
def test_a_small_monte_carlo_is_accurate_and_honest():
    """12 trials of the benchmark's first check (bench/lens.py runs 200): three sets of 6 lines, 40 edge
    points, 0.3 px, k1 = -0.1. With 12 trials the RMS of error/sd has a 95% range of about 0.6-1.4."""
    errors, z = [], []
    for i in range(12):
        prob, truth = lens_scene(900 + i, k=(-0.1, 0.0, 0.0), per_set=6, edge_points=40, sigma=0.3)
        lens = _estimate(prob)["lens_distortion"]
        errors.append(lens["k1"] + 0.1)
        z.append(errors[-1] / lens["k1_std"])
    assert math.sqrt(np.mean(np.square(errors))) <= 0.01
    assert 0.55 <= math.sqrt(np.mean(np.square(z))) <= 1.5


def test_the_board_lens_sample_snapped_gives_its_lens():
    from PIL import Image

    from kanatani_addon.nvector.edges import luminance, snap_line

    folder = os.path.join(ROOT, "samples", "board_lens")
    with open(os.path.join(folder, "truth.json")) as fh:
        truth = json.load(fh)
    with open(os.path.join(folder, "board_lines.problem.json")) as fh:
        prob = json.load(fh)
    gray = luminance(np.asarray(Image.open(os.path.join(folder, "board.png"))))
    prob["lines"] = {
        name: [{"edge_points": snap_line(gray, seg).block_points().tolist()} for seg in segs]
        for name, segs in prob["lines"].items()
    }
    res = _estimate({k: v for k, v in prob.items() if k != "lens_distortion"})
    assert res["lens_distortion"]["k1"] == pytest.approx(truth["lens_distortion"]["k1"], abs=0.005)
    assert res["focal_px"] == pytest.approx(truth["focal_px"], rel=0.001)
