# SPDX-License-Identifier: GPL-3.0-or-later
"""The noise model beyond Appendix A (noise.py) and its use in solve_problem.

- Variance components: exact on noise-free moments, unbiased enough in Monte Carlo; the boundary kappa = 0.
- Moderated edge-point noise: digamma/trigamma, pooling when the noise is homogeneous.
- options.noise_model "angular": synthetic lines with a per-line angular error get nearly honest 95%
  intervals (the paper's model much less so), and lines without one keep the paper's model in ~99% of
  trials.
- The three-set overdispersion: per-set direction errors widen the intervals to honest ones; consistent
  data are left alone.
"""

import math

import numpy as np
import pytest
from nvector_synth import manhattan_camera, project

from kanatani_addon.nvector import CalibrationError, solve_problem
from kanatani_addon.nvector.noise import (
    ANGULAR_TEST_THRESHOLD,
    _digamma,
    _trigamma,
    _trigamma_inverse,
    fit_plain_scale,
    fit_variance_components,
    moderated_variances,
)


def test_variance_components_exact_on_their_expectation():
    rng = np.random.default_rng(1)
    p = rng.uniform(0.1, 2.0, size=50)
    q = rng.uniform(0.1, 5.0, size=50) * p * rng.uniform(0.1, 10, size=50)
    u = 0.7 * p + 0.03 * q
    c = fit_variance_components(u, p, q, scale_known=False)
    assert c.scale2 == pytest.approx(0.7, rel=1e-9)
    assert c.angular_variance == pytest.approx(0.03, rel=1e-9)
    c = fit_variance_components(p + 0.03 * q, p, q, scale_known=True)
    assert c.scale2 == 1.0
    assert c.angular_variance == pytest.approx(0.03, rel=1e-9)
    # No angular part: the boundary, and the plain scale with the same likelihood.
    c = fit_variance_components(0.7 * p, p, q, scale_known=False)
    assert c.angular_variance == 0.0 and c.scale2 == pytest.approx(0.7, rel=1e-9)
    plain = fit_plain_scale(0.7 * p, p, scale_known=False)
    assert plain.scale2 == pytest.approx(0.7, rel=1e-12)
    assert c.loglik == pytest.approx(plain.loglik, rel=1e-9)


def test_variance_components_monte_carlo():
    rng = np.random.default_rng(2)
    N = 400
    est = []
    for _ in range(200):
        p = rng.uniform(0.2, 2.0, size=N)
        q = p * rng.uniform(0.05, 20.0, size=N)
        s = 0.5 * p + 0.02 * q
        u = s * rng.chisquare(1, size=N)
        c = fit_variance_components(u, p, q, scale_known=False)
        est.append((c.scale2, c.angular_variance))
    est = np.array(est)
    # Maximum likelihood is consistent; with 400 residuals its bias is far below 5%.
    assert est[:, 0].mean() == pytest.approx(0.5, rel=0.05)
    assert est[:, 1].mean() == pytest.approx(0.02, rel=0.05)


def test_likelihood_ratio_false_alarms_near_one_percent():
    rng = np.random.default_rng(3)
    alarms = 0
    trials = 1000
    for _ in range(trials):
        p = rng.uniform(0.2, 2.0, size=60)
        q = p * rng.uniform(0.05, 20.0, size=60)
        u = 0.5 * p * rng.chisquare(1, size=60)
        plain = fit_plain_scale(u, p, scale_known=False)
        c = fit_variance_components(u, p, q, scale_known=False)
        alarms += 2 * (c.loglik - plain.loglik) > ANGULAR_TEST_THRESHOLD
    assert alarms / trials < 0.025


def test_polygamma_functions():
    gamma = 0.5772156649015329
    assert _digamma(np.array([1.0]))[0] == pytest.approx(-gamma, abs=1e-9)
    assert _digamma(np.array([0.5]))[0] == pytest.approx(-gamma - 2 * math.log(2), abs=1e-9)
    assert _trigamma(np.array([1.0]))[0] == pytest.approx(math.pi**2 / 6, abs=1e-9)
    assert _trigamma(np.array([0.5]))[0] == pytest.approx(math.pi**2 / 2, abs=1e-9)
    for y in (0.02, 0.5, 3.0, 50.0):
        assert _trigamma(np.array([_trigamma_inverse(y)]))[0] == pytest.approx(y, rel=1e-8)


def test_moderated_variances_pool_homogeneous_noise_and_keep_real_differences():
    rng = np.random.default_rng(4)
    dof = rng.integers(4, 8, size=60).astype(float)
    s2 = 0.01 * rng.chisquare(dof) / dof
    out, nu0, s02 = moderated_variances(s2, dof)
    assert nu0 == math.inf
    np.testing.assert_allclose(out, np.sum(dof * s2) / np.sum(dof), rtol=1e-12)
    assert s02 == pytest.approx(out[0], rel=1e-12)
    # Lines whose noise really differs (a factor of 10): little shrinkage, each keeps its own level.
    true = np.where(np.arange(60) % 2 == 0, 0.01, 0.1)
    s2 = true * rng.chisquare(dof * 50) / (dof * 50)
    out, nu0, _ = moderated_variances(s2, dof * 50)
    assert nu0 < 5
    np.testing.assert_allclose(out, true, rtol=0.25)
    # Fewer than three lines: unchanged.
    out, _, _ = moderated_variances(np.array([1.0, 2.0]), np.array([4.0, 4.0]))
    np.testing.assert_array_equal(out, [1.0, 2.0])


# ----------------------------------------------------------------------------------------------------------
# solve_problem on synthetic scenes


def _segments(rng, R, h, f, pp, axis, count, direction=None):
    """Segments of scene lines parallel to ``direction`` (default: the scene axis), of varied length."""
    d = np.zeros(3)
    d[axis] = 1.0
    if direction is not None:
        d = np.asarray(direction, float)
    base = rng.uniform(-1.5, 1.5, size=(count, 3))
    half = rng.uniform(0.1, 1.5, size=(count, 1))
    return np.hstack([project(R, h, f, pp, base - half * d), project(R, h, f, pp, base + half * d)])


def _rotate_about_midpoints(seg, angles):
    c = 0.5 * (seg[:, :2] + seg[:, 2:])
    v = 0.5 * (seg[:, 2:] - seg[:, :2])
    ca, sa = np.cos(angles), np.sin(angles)
    w = np.column_stack([ca * v[:, 0] - sa * v[:, 1], sa * v[:, 0] + ca * v[:, 1]])
    return np.hstack([c - w, c + w])


def _coverage(seed, trials, kappa_deg, model, count=15):
    rng = np.random.default_rng(seed)
    R, h, f, pp, size = manhattan_camera(rng, f=1000.0)
    segs = {k: _segments(rng, R, h, f, pp, "xy".index(k), count) for k in "xy"}
    hits, adopted = 0, 0
    for _ in range(trials):
        lines = {}
        for k, s in segs.items():
            s = _rotate_about_midpoints(s, rng.normal(scale=math.radians(kappa_deg), size=len(s)))
            lines[k] = (s + rng.normal(scale=0.5 / math.sqrt(2), size=s.shape)).tolist()
        res = solve_problem(
            {
                "image_size": list(size),
                "principal_point": pp.tolist(),
                "lines": lines,
                "options": {"noise_model": model},
            }
        )
        lo, hi = res["focal_ci95_px"]
        hits += lo <= f <= hi
        adopted += res["noise_model"]["model"] == "endpoint+angular"
    return hits / trials, adopted / trials


@pytest.mark.slow
def test_angular_model_gives_honest_intervals_when_lines_have_angular_errors():
    # A 1 deg angular error per line and 0.5 px endpoint noise: the paper's model (its noise level estimated)
    # covers ~85%. The angular term, itself estimated from ~26 residuals, brings it to ~92-94% (seeds 51,
    # 61, 71 with 800 trials: 92.5%, 90.5%, 92.0%).
    paper, _ = _coverage(51, 400, 1.0, "paper")
    angular, adopted = _coverage(51, 400, 1.0, "angular")
    assert paper < 0.88, paper
    assert 0.90 <= angular <= 0.97, angular
    assert angular > paper + 0.05
    assert adopted > 0.9


@pytest.mark.slow
def test_angular_model_keeps_the_paper_model_without_angular_errors():
    cover, adopted = _coverage(52, 400, 0.0, "angular")
    assert adopted < 0.03
    assert 0.93 <= cover <= 0.97, cover


def test_angular_model_result_keys():
    rng = np.random.default_rng(53)
    R, h, f, pp, size = manhattan_camera(rng, f=1000.0)
    lines = {}
    for k in "xy":
        s = _segments(rng, R, h, f, pp, "xy".index(k), 30)
        s = _rotate_about_midpoints(s, rng.normal(scale=math.radians(0.5), size=len(s)))
        lines[k] = (s + rng.normal(scale=0.3, size=s.shape)).tolist()
    prob = {"image_size": list(size), "principal_point": pp.tolist(), "lines": lines}
    res = solve_problem(dict(prob, options={"noise_model": "angular"}))
    nm = res["noise_model"]
    assert nm["model"] == "endpoint+angular" and nm["tested"]
    assert nm["test_statistic"] > ANGULAR_TEST_THRESHOLD
    assert 0.3 < nm["angular_noise_deg"] < 0.7
    assert nm["endpoint_noise_px"] == res["noise_px"]
    assert res["noise_dof"] == 60 - 4 - 1
    plain = solve_problem(prob)
    assert plain["noise_model"]["model"] == "endpoint" and not plain["noise_model"]["tested"]
    assert plain["noise_model"]["angular_noise_deg"] == 0.0
    with pytest.raises(CalibrationError, match="noise_model"):
        solve_problem(dict(prob, options={"noise_model": "robust"}))


def _three_set_coverage(seed, trials, tau_deg, model):
    """Three sets whose scene directions are each off by a random rotation of tau (per trial): errors
    common to all lines of a set."""
    rng = np.random.default_rng(seed)
    R, h, f, pp, size = manhattan_camera(rng, f=1000.0)
    base = rng.uniform(-1.5, 1.5, size=(3, 8, 3))
    half = rng.uniform(0.2, 1.5, size=(3, 8, 1))
    hits, widened = 0, 0
    for _ in range(trials):
        lines = {}
        for k, name in enumerate("xyz"):
            d = np.eye(3)[k] + rng.normal(scale=math.radians(tau_deg), size=3)
            d /= np.linalg.norm(d)
            ends = [project(R, h, f, pp, base[k] + sign * half[k] * d) for sign in (-1.0, 1.0)]
            s = np.hstack(ends)
            lines[name] = (s + rng.normal(scale=0.5 / math.sqrt(2), size=s.shape)).tolist()
        res = solve_problem(
            {
                "image_size": list(size),
                "principal_point": pp.tolist(),
                "lines": lines,
                "line_noise_px": 0.5,
                "options": {"noise_model": model},
            }
        )
        lo, hi = res["focal_ci95_px"]
        hits += lo <= f <= hi
        widened += res["noise_model"].get("set_overdispersion", 1.0) > 1.0
    return hits / trials, widened / trials


@pytest.mark.slow
def test_set_overdispersion_widens_inconsistent_three_sets():
    # Two of the six degrees of freedom of the per-set errors show in the orthogonality misfit, the rest
    # move f and R unseen, so phi is a noisy (2-dof) estimate: better, not 95%.
    paper, _ = _three_set_coverage(54, 300, 0.3, "paper")
    auto, widened = _three_set_coverage(54, 300, 0.3, "auto")
    assert paper < 0.6, paper
    assert auto > paper + 0.15, (paper, auto)
    assert widened > 0.35


@pytest.mark.slow
def test_set_overdispersion_leaves_consistent_three_sets_alone():
    cover, widened = _three_set_coverage(55, 400, 0.0, "auto")
    assert widened < 0.15
    assert 0.93 <= cover <= 0.97, cover


def test_edge_point_noise_is_moderated():
    rng = np.random.default_rng(56)
    R, h, f, pp, size = manhattan_camera(rng, f=1000.0)
    lines = {}
    t = np.linspace(0.0, 1.0, 6)[:, None]
    for k in "xy":
        edge = []
        for s in _segments(rng, R, h, f, pp, "xy".index(k), 6):
            pts = s[:2] + t * (s[2:] - s[:2]) + rng.normal(scale=0.2, size=(6, 2))
            edge.append({"edge_points": pts.tolist()})
        lines[k] = edge
    prob = {"image_size": list(size), "principal_point": pp.tolist(), "lines": lines}
    res = solve_problem(prob)
    assert res["noise_source"] == "estimated"
    # Homogeneous noise: pooled (an infinite prior weight is reported as null).
    assert res["noise_model"]["edge_noise_prior_dof"] is None
    paper = solve_problem(dict(prob, options={"noise_model": "paper"}))
    assert paper["noise_model"]["edge_noise_prior_dof"] == 0.0
    assert res["focal_px"] != paper["focal_px"]
    assert res["focal_px"] == pytest.approx(f, rel=0.05)
