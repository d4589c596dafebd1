# SPDX-License-Identifier: GPL-3.0-or-later
"""fuse_results (Prop. 4, Eqs. 19-21), relative_motion_results (Eq. 8) and grid-mode dispatch."""

import numpy as np
import pytest
from nvector_synth import manhattan_camera, project, scene_segments

from kanatani_addon.nvector import CalibrationError, fuse_results, relative_motion_results, solve_problem


def _res(f, s, **kw):
    base = {"focal_px": f, "focal_std_px": s, "focal_source": "estimated", "image_size": [640, 480]}
    return dict(base, **kw)


def test_fuse_results_matches_prop4_and_eq21():
    out = fuse_results([_res(1000.0, 10.0), _res(1030.0, 20.0), _res(990.0, 5.0)])
    w = np.array([1 / 100, 1 / 400, 1 / 25])
    f = np.array([1000.0, 1030.0, 990.0])
    fb = (w * f).sum() / w.sum()
    assert out["focal_px"] == pytest.approx(fb)
    assert out["focal_std_px"] == pytest.approx(np.sqrt(1 / w.sum()))
    var_post = ((f - fb) ** 2 * w**2).sum() / w.sum() ** 2
    assert out["focal_std_aposteriori_px"] == pytest.approx(np.sqrt(var_post))
    assert out["chi2"] == pytest.approx(((f - fb) ** 2 * w).sum())
    assert out["count"] == 3
    lo, hi = out["focal_ci95_px"]
    assert (hi - lo) / 2 == pytest.approx(1.959963984540054 * out["focal_std_px"])
    assert out["warnings"] == []


def test_fuse_results_reports_the_larger_of_eq20_and_eq21_when_noise_was_estimated():
    from kanatani_addon.nvector.stats import t_quantile

    fs = [1000.0, 1012.0, 991.0, 1006.0]
    # Estimated noise levels, scatter larger than the stated uncertainties: Eq. (21), Student's t (3 dof).
    out = fuse_results([_res(f, 3.0, noise_source="estimated") for f in fs])
    w = np.full(4, 1 / 9.0)
    fb = np.mean(fs)
    eq20 = np.sqrt(1 / w.sum())
    eq21 = np.sqrt(((np.array(fs) - fb) ** 2 * w**2).sum() / w.sum() ** 2)
    assert eq21 > eq20
    assert out["std_source"] == "eq21"
    assert out["focal_std_px"] == pytest.approx(eq21)
    assert out["focal_std_apriori_px"] == pytest.approx(eq20)
    assert out["focal_std_aposteriori_px"] == pytest.approx(eq21)
    lo, hi = out["focal_ci95_px"]
    assert (hi - lo) / 2 == pytest.approx(t_quantile(0.975, 3) * eq21)
    assert out["chi2_dof"] == 3
    # Given noise levels and a chi2 that is not improbable: Eq. (20) stands, even below Eq. (21).
    out = fuse_results([_res(f, 7.5, noise_source="given") for f in fs])
    assert out["chi2"] < 11.3  # the 99% point of chi2(3)
    assert out["focal_std_aposteriori_px"] > out["focal_std_apriori_px"]
    assert out["std_source"] == "eq20" and out["focal_std_px"] == pytest.approx(7.5 / 2)
    assert out["warnings"] == []
    # Given noise levels but an improbable chi2: Eq. (21), and a plain warning.
    out = fuse_results([_res(f, 1.0, noise_source="given") for f in fs])
    assert out["std_source"] == "eq21"
    assert out["focal_std_px"] == pytest.approx(out["focal_std_aposteriori_px"])
    assert out["focal_std_px"] > out["focal_std_apriori_px"]
    disagree = "The images disagree more than their intervals allow: chi2 = "
    assert any(w.startswith(disagree) for w in out["warnings"])
    # Estimated noise, but the scatter is smaller than the stated uncertainties: Eq. (20) is the larger.
    out = fuse_results([_res(f, 30.0, noise_source="estimated") for f in fs])
    assert out["std_source"] == "eq20" and out["focal_std_px"] == pytest.approx(np.sqrt(900 / 4))
    # A single image has no scatter: Eq. (20).
    out = fuse_results([_res(1000.0, 3.0, noise_source="estimated")])
    assert out["std_source"] == "eq20" and out["focal_std_aposteriori_px"] == 0.0


def test_fuse_results_warnings_and_errors():
    out = fuse_results([_res(1000.0, 1.0), _res(1100.0, 1.0), _res(1000.0, 3.0, focal_source="given")])
    assert out["count"] == 2
    assert any("skipped" in w for w in out["warnings"])
    assert any("disagree" in w for w in out["warnings"])
    with pytest.raises(CalibrationError):
        fuse_results([])
    with pytest.raises(CalibrationError, match="different sizes"):
        fuse_results([_res(1000.0, 1.0), _res(1000.0, 1.0, image_size=[800, 600])])
    with pytest.raises(CalibrationError):
        fuse_results([_res(1000.0, 0.0)])
    with pytest.raises(CalibrationError, match="None of the results"):
        fuse_results([_res(1000.0, 1.0, focal_source="given")])


def _solve(rng, R, h, f, pp, size):
    lines = {k: scene_segments(R, h, f, pp, "xy".index(k), 3, rng).tolist() for k in "xy"}
    o = project(R, h, f, pp, np.zeros((1, 3)))[0]
    q = project(R, h, f, pp, np.array([[0.0, 2.0, 0.0]]))[0]
    return solve_problem(
        {
            "image_size": list(size),
            "principal_point": pp.tolist(),
            "lines": lines,
            "scale": {"origin": o.tolist(), "point": q.tolist(), "distance": 2.0},
        }
    )


def test_relative_motion_eq8_exact():
    rng = np.random.default_rng(41)
    R1, h1, f, pp, size = manhattan_camera(rng, f=1300.0)
    R2, h2, _, _, _ = manhattan_camera(rng, f=1300.0)
    a = _solve(rng, R1, h1, f, pp, size)
    b = _solve(rng, R2, h2, f, pp, size)
    m = relative_motion_results(a, b)
    np.testing.assert_allclose(m["rotation"], R1.T @ R2, atol=1e-9)
    np.testing.assert_allclose(m["translation"], R1.T @ (h2 - h1), atol=1e-8)
    assert m["distance"] == pytest.approx(np.linalg.norm(h2 - h1), rel=1e-9)
    Rt = R1.T @ R2
    assert m["angle_deg"] == pytest.approx(np.degrees(np.arccos((np.trace(Rt) - 1) / 2)), abs=1e-7)
    b["camera_position"] = None
    m = relative_motion_results(a, b)
    assert m["translation"] is None and m["distance"] is None and m["warnings"]
    with pytest.raises(CalibrationError):
        relative_motion_results(a, {"rotation": [[1, 0, 0], [0, 1, 0]]})


def test_grid_problem_dispatches_to_grid_module():
    rng = np.random.default_rng(42)
    R, h, f, pp, size = manhattan_camera(rng)
    sq = 0.5
    gx = np.array([-1, 0, 1, 1, 1, 0, -1, -1, 0.0]) * sq
    gy = np.array([1, 1, 1, 0, -1, -1, -1, 0, 0.0]) * sq
    P = project(R, h, f, pp, np.column_stack([gx, gy, np.zeros(9)]))
    res = solve_problem(
        {
            "image_size": list(size),
            "principal_point": pp.tolist(),
            "grid": {"points": P.tolist(), "square_size": sq},
        }
    )
    assert res["mode"] == "grid"
    assert res["focal_px"] == pytest.approx(f, rel=1e-9)
    np.testing.assert_allclose(res["rotation"], R, atol=1e-9)
    np.testing.assert_allclose(res["camera_position"], h, rtol=1e-9)
    M = np.array(res["camera_matrix_world"])
    np.testing.assert_allclose(M[:3, :3], R @ np.diag([1, -1, -1]), atol=1e-9)
    np.testing.assert_allclose(res["board_points_px"], P, atol=1e-6)
    with pytest.raises(CalibrationError, match="nine points"):
        solve_problem({"image_size": list(size), "grid": {"points": P[:8].tolist()}})
    with pytest.raises(CalibrationError, match="coincide"):
        Q = P.copy()
        Q[3] = Q[4]
        solve_problem({"image_size": list(size), "grid": {"points": Q.tolist()}})
