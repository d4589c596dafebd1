# SPDX-License-Identifier: GPL-3.0-or-later
"""Monte Carlo with fixed seeds: the reported uncertainties mean what they say.

- The 95% interval for f covers the truth in 93-97% of trials (given noise; estimated noise with
  Student's t; three sets jointly).
- The predicted covariance of a vanishing point (Prop. 2) matches the empirical one within 15%.
"""

import numpy as np
import pytest
from nvector_synth import manhattan_camera, scene_segments

from kanatani_addon.nvector import solve_problem


def _scene(seed, sets, count):
    rng = np.random.default_rng(seed)
    R, h, f, pp, size = manhattan_camera(rng, f=1100.0)
    segs = {k: scene_segments(R, h, f, pp, "xyz".index(k), count, rng, spread=3.0) for k in sets}
    return rng, R, h, f, pp, size, segs


def _noisy(rng, segs, eps):
    # Isotropic endpoint noise of RMS 2-D size eps: per-axis standard deviation eps / sqrt(2).
    return {k: (v + rng.normal(scale=eps / np.sqrt(2), size=v.shape)).tolist() for k, v in segs.items()}


def _coverage(seed, sets, count, trials, eps, give_noise):
    rng, R, h, f, pp, size, segs = _scene(seed, sets, count)
    hits = 0
    z = []
    for _ in range(trials):
        prob = {"image_size": list(size), "principal_point": pp.tolist(), "lines": _noisy(rng, segs, eps)}
        if give_noise:
            prob["line_noise_px"] = eps
        res = solve_problem(prob)
        lo, hi = res["focal_ci95_px"]
        hits += lo <= f <= hi
        z.append((res["focal_px"] - f) / res["focal_std_px"])
    return hits / trials, np.array(z)


@pytest.mark.slow
def test_focal_interval_coverage_given_noise():
    cover, z = _coverage(31, "xy", 5, 1500, 1.0, True)
    assert 0.93 <= cover <= 0.97, cover
    assert np.std(z) == pytest.approx(1.0, abs=0.07)


@pytest.mark.slow
def test_focal_interval_coverage_estimated_noise():
    cover, _ = _coverage(32, "xy", 4, 1500, 1.5, False)
    assert 0.93 <= cover <= 0.97, cover


@pytest.mark.slow
def test_focal_interval_coverage_three_sets_joint():
    cover, z = _coverage(33, "xyz", 3, 1000, 1.0, True)
    assert 0.93 <= cover <= 0.97, cover


def test_vanishing_point_covariance_matches_empirical():
    rng, R, h, f, pp, size, segs = _scene(34, "xy", 5)
    eps = 1.0
    ms = []
    covs = []
    for _ in range(1000):
        prob = {
            "image_size": list(size),
            "principal_point": pp.tolist(),
            "lines": _noisy(rng, segs, eps),
            "line_noise_px": eps,
            "focal_px": f,
        }
        res = solve_problem(prob)
        ms.append(res["vanishing_points"]["x"]["nvector"])
        covs.append(res["vanishing_points"]["x"]["covariance"])
    ms = np.array(ms)
    emp = np.cov(ms.T)
    pred = np.mean(covs, axis=0)
    m0 = ms.mean(axis=0)
    m0 /= np.linalg.norm(m0)
    u = np.cross(m0, [0.0, 0.0, 1.0])
    u /= np.linalg.norm(u)
    v = np.cross(m0, u)
    for d in (u, v, (u + v) / np.sqrt(2), (u - v) / np.sqrt(2)):
        assert d @ emp @ d == pytest.approx(d @ pred @ d, rel=0.15)


@pytest.mark.slow
@pytest.mark.parametrize(
    "sets, extra",
    [
        ("xy", {}),
        ("xy", {"focal_px": 1100.0}),
        ("xy", {"options": {"weighting": "uniform"}}),
        ("xyz", {}),
        ("xyz", {"options": {"joint": False}}),
        ("xyz", {"estimate_principal_point": True}),
    ],
)
def test_rotation_and_principal_point_std_match_empirical(sets, extra):
    rng, R, h, f, pp, size, segs = _scene(35, sets, 5)
    rots, pred, pps, pp_pred, fs, f_pred = [], [], [], [], [], []
    for _ in range(400):
        prob = {
            "image_size": list(size),
            "principal_point": pp.tolist(),
            "lines": _noisy(rng, segs, 1.0),
            "line_noise_px": 1.0,
            **extra,
        }
        res = solve_problem(prob)
        rots.append(res["rotation"])
        pred.append(res["rotation_std_deg"])
        fs.append(res["focal_px"])
        f_pred.append(res["focal_std_px"])
        if "principal_point_std_px" in res:
            pps.append(res["principal_point"])
            pp_pred.append(res["principal_point_std_px"])
    rots = np.array(rots)
    for k in range(3):
        mean = rots[:, k].mean(axis=0)
        mean /= np.linalg.norm(mean)
        ang = np.degrees(np.arccos(np.clip(rots[:, k] @ mean, -1, 1)))
        assert np.sqrt(np.mean(ang**2)) == pytest.approx(np.mean(pred, axis=0)[k], rel=0.15)
    if "focal_px" not in extra:
        assert np.std(fs) == pytest.approx(np.mean(f_pred), rel=0.15)
    if pps:
        np.testing.assert_allclose(np.std(pps, axis=0), np.mean(pp_pred, axis=0), rtol=0.15)


def test_uniform_weighting_covariance_is_the_sandwich():
    rng, R, h, f, pp, size, segs = _scene(36, "xy", 6)
    ms, covs = [], []
    for _ in range(800):
        prob = {
            "image_size": list(size),
            "principal_point": pp.tolist(),
            "lines": _noisy(rng, segs, 1.0),
            "line_noise_px": 1.0,
            "focal_px": f,
            "options": {"weighting": "uniform"},
        }
        res = solve_problem(prob)
        ms.append(res["vanishing_points"]["y"]["nvector"])
        covs.append(res["vanishing_points"]["y"]["covariance"])
    ms = np.array(ms)
    emp = np.cov(ms.T)
    pred = np.mean(covs, axis=0)
    w, vec = np.linalg.eigh(pred)
    for d in vec[:, 1:].T:
        assert d @ emp @ d == pytest.approx(d @ pred @ d, rel=0.15)


def test_orthogonality_warning_when_sets_are_not_perpendicular():
    rng, R, h, f, pp, size, segs = _scene(37, "xy", 6)
    prob = {
        "image_size": list(size),
        "principal_point": pp.tolist(),
        "lines": _noisy(rng, segs, 0.3),
        "line_noise_px": 0.3,
    }
    ok = solve_problem(dict(prob, focal_px=f))
    assert ok["orthogonality_z"] < 3.5
    assert not any("not consistent with perpendicular" in w for w in ok["warnings"])
    bad = solve_problem(dict(prob, focal_px=0.7 * f))
    assert bad["orthogonality_z"] > 3
    assert abs(bad["orthogonality_deg"] - 90) > 1
    assert any("not consistent with perpendicular directions" in w and "sigma" in w for w in bad["warnings"])


@pytest.mark.slow
@pytest.mark.parametrize("sets, extra", [("xy", {}), ("xy", {"focal_px": 1100.0}), ("xyz", {})])
def test_camera_position_std_matches_empirical(sets, extra):
    rng, R, h, f, pp, size, segs = _scene(38, sets, 5)
    q3 = np.array([[1.5, 0.5, 0.0]])
    o = R.T @ (np.zeros(3) - h)
    o = pp + f * o[:2] / o[2]
    qc = R.T @ (q3[0] - h)
    q = pp + f * qc[:2] / qc[2]
    hs, pred, rs, rpred = [], [], [], []
    for _ in range(400):
        jitter = rng.normal(scale=1 / np.sqrt(2), size=4)
        prob = {
            "image_size": list(size),
            "principal_point": pp.tolist(),
            "lines": _noisy(rng, segs, 1.0),
            "line_noise_px": 1.0,
            **extra,
            "scale": {
                "origin": (o + jitter[:2]).tolist(),
                "point": (q + jitter[2:]).tolist(),
                "distance": float(np.linalg.norm(q3)),
            },
        }
        res = solve_problem(prob)
        hs.append(res["camera_position"])
        pred.append(res["camera_position_std"])
        rs.append(res["camera_distance"])
        rpred.append(res["camera_distance_std"])
    np.testing.assert_allclose(np.std(hs, axis=0), np.mean(pred, axis=0), rtol=0.15)
    assert np.std(rs) == pytest.approx(np.mean(rpred), rel=0.15)
