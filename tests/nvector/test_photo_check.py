# SPDX-License-Identifier: GPL-3.0-or-later
"""The check of line_sets' photo problem (_check_photo_problem) and the early acceptance of the focal fixed
point it uses (distortion._focal_fixed_point's settle_sd): a step within settle_sd sigma_f ends the
iteration, every failure of the full fixed point is still a failure, and the check refuses a photo
problem that solve_problem refuses; and the lens path reads edge points given as arrays (the check passes
them so) as it reads lists."""

import numpy as np
import pytest
from nvector_synth import manhattan_camera, scene_segments
from test_line_sets_relens import _distorted_scene

from kanatani_addon.nvector import CalibrationError, solve_problem
from kanatani_addon.nvector import line_sets as LS
from kanatani_addon.nvector.distortion import _focal_fixed_point, distort_pixels
from kanatani_addon.nvector.problem import solve as solve_module


class _Table:
    """A stand-in MarkTable: the 'problem' at f is f itself, for a solve that is a function of f."""

    def problem_at(self, f, coefficients, arrays=False):
        return f


def _linear_solve(a, b, sd):
    """F(f) = a + b f with sigma_f = sd: the fixed point a / (1 - b)."""
    return lambda f: {"focal_px": a + b * f, "focal_std_px": sd}


def test_settle_sd_accepts_the_first_step_within_it():
    """F(f) = 500 + f / 2 (fixed point 1000), sigma_f 10: from 1000.5 the first step moves f by 0.25 px,
    within 0.1 sigma_f, so it is accepted (one solve); without settle_sd the plain step and then the
    secant step (exact on a line) reach 1000 in three solves."""
    solve = _linear_solve(500.0, 0.5, 10.0)
    result, n = _focal_fixed_point(_Table(), None, solve, 1000.5, settle_sd=0.1)
    assert (n, result["focal_px"]) == (1, 1000.25)
    result, n = _focal_fixed_point(_Table(), None, solve, 1000.5)
    assert (n, result["focal_px"]) == (3, 1000.0)
    # from 1010 the first step moves f by 5 px (0.5 sigma_f): the secant steps go on as without settle_sd
    result, n = _focal_fixed_point(_Table(), None, solve, 1010.0, settle_sd=0.1)
    assert (n, result["focal_px"]) == (3, 1000.0)


def test_settle_sd_never_accepts_what_the_full_fixed_point_refuses():
    """A solve that fails fails at once, and an F without a fixed point (F(f) = f + 5, sigma_f 10: every
    step 0.5 sigma_f) is refused after the steps run out, with settle_sd as without it."""

    def failing(f):
        raise CalibrationError("not solvable")

    for settle in (None, 0.1):
        with pytest.raises(CalibrationError, match="not solvable"):
            _focal_fixed_point(_Table(), None, failing, 1000.0, settle_sd=settle)
        with pytest.raises(CalibrationError, match="does not settle"):
            _focal_fixed_point(_Table(), None, _linear_solve(5.0, 1.0, 10.0), 1000.0, settle_sd=settle)


def _counting(monkeypatch):
    """Count the pinhole solves (_check_photo_problem imports _solve_pinhole when called)."""
    calls = []
    real = solve_module._solve_pinhole

    def counted(problem):
        calls.append(1)
        return real(problem)

    monkeypatch.setattr(solve_module, "_solve_pinhole", counted)
    return calls


def test_check_accepts_a_photo_problem_that_solves(monkeypatch):
    """The detected photo problem of a scene seen through a barrel lens solves (solve_problem), and the
    check passes it: with one solve from 0.05 sigma_f off the fixed point (the full fixed point needs more
    there), and from an f 20% off after the steps that bring it within 0.1 sigma_f of the fixed point."""
    segs, _labels, f_true, pp, size = _distorted_scene(7, 0.06 / 640.0**2)
    prob = LS.line_sets_from_segments(segs, size, pp)
    assert prob["lens_distortion"]["k1"] < 0
    res = solve_problem(prob)
    f, sd = res["focal_px"], res["focal_std_px"]
    assert sd > 0.0
    calls = _counting(monkeypatch)
    LS._check_photo_problem(prob, f + 0.05 * sd)
    assert len(calls) == 1
    calls.clear()
    with monkeypatch.context() as m:
        m.setattr(LS, "CHECK_SETTLE_SD", None)  # the full fixed point
        LS._check_photo_problem(prob, f + 0.05 * sd)
    assert len(calls) >= 2
    calls.clear()
    LS._check_photo_problem(prob, 1.2 * f)
    assert len(calls) >= 2


def test_check_refuses_a_photo_problem_that_does_not_solve(monkeypatch):
    """Two sets whose vanishing points lie 60 degrees apart as seen from the principal point are
    perpendicular for no focal length: solve_problem refuses the problem, and so does the check, at its
    first solve."""
    pp = np.array([640.0, 480.0])
    rng = np.random.default_rng(3)
    lines = {}
    for name, angle in (("x", 0.0), ("y", np.radians(60.0))):
        vp = pp + 3000.0 * np.array([np.cos(angle), np.sin(angle)])
        rows = []
        for _ in range(6):
            a = pp + rng.uniform(-400.0, 400.0, size=2)
            d = (vp - a) / np.linalg.norm(vp - a)
            P = a + np.linspace(-150.0, 150.0, 12)[:, None] * d + rng.normal(0.0, 0.3, size=(12, 2))
            rows.append({"edge_points": P.tolist(), "endpoints": [*P[0], *P[-1]]})
        lines[name] = rows
    prob = {
        "image_size": [1280, 960],
        "principal_point": pp.tolist(),
        "lines": lines,
        "lens_distortion": {"k1": -0.05},
    }
    with pytest.raises(CalibrationError):
        solve_problem(prob)
    calls = _counting(monkeypatch)
    with pytest.raises(CalibrationError):
        LS._check_photo_problem(prob, 1000.0)
    assert len(calls) == 1


def test_array_edge_points_are_undistorted_as_lists():
    """Edge points and endpoints given as float arrays (as Python callers and the check pass them) are
    undistorted as the same points given as lists: the same f, bit for bit, and the pinhole answer of the
    noise-free distorted marks (1e-9)."""
    k = (-0.25, 0.06, -0.004)
    rng = np.random.default_rng(11)
    R, h, f, pp, size = manhattan_camera(rng)
    t = np.linspace(0.0, 1.0, 9)[:, None]
    lines = {}
    for name in "xyz":
        seg = scene_segments(R, h, f, pp, "xyz".index(name), 5, rng)
        lines[name] = [distort_pixels(s[:2] + t * (s[2:] - s[:2]), pp, f, k) for s in seg]
    base = {
        "image_size": list(size),
        "principal_point": pp.tolist(),
        "line_noise_px": 0.5,
        "lens_distortion": {"k1": k[0], "k2": k[1], "k3": k[2]},
    }

    def problem(conv):
        return {
            **base,
            "lines": {
                n: [{"edge_points": conv(P), "endpoints": conv(np.r_[P[0], P[-1]])} for P in v]
                for n, v in lines.items()
            },
        }

    as_lists = solve_problem(problem(lambda a: a.tolist()))
    as_arrays = solve_problem(problem(lambda a: np.array(a, dtype=float)))
    assert as_arrays["focal_px"] == as_lists["focal_px"]
    assert as_lists["focal_px"] == pytest.approx(f, rel=1e-9)
