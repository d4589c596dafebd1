# SPDX-License-Identifier: GPL-3.0-or-later
"""Per-line tests against the vanishing points, excluded lines, and the known-noise rule (line_test.py).

- Distribution tails against scipy; exact marks test as exact; sets without degrees of freedom say so.
- Excluded lines: parsed and numbered as the user counts them, left out of the solve (the result is the
  one without them, to 1e-9), tested against the vanishing point of the others, the origin unmoved.
- Monte Carlo (fixed seeds): one line moved 10 sigma in a three-set problem is flagged, and excluding it
  restores the interval's coverage; good lines are flagged at the nominal 0.1% rate; with a known noise
  level a bad line does not give a falsely tight interval (two sets: coverage 5% without the rule).
"""

import copy

import numpy as np
import pytest
from nvector_synth import manhattan_camera, scene_segments

from kanatani_addon.nvector import CalibrationError, line_test, solve_problem
from kanatani_addon.nvector.lines import LineBundle, segment_geometry


def _scene(seed, sets, count, f=1100.0):
    rng = np.random.default_rng(seed)
    R, h, f, pp, size = manhattan_camera(rng, f=f)
    segs = {k: scene_segments(R, h, f, pp, "xyz".index(k), count, rng, spread=3.0) for k in sets}
    return rng, R, f, pp, size, segs


def _problem(size, pp, segs, noise=None, **extra):
    prob = {
        "image_size": list(size),
        "principal_point": list(pp),
        "lines": {k: np.asarray(v).tolist() for k, v in segs.items()},
    }
    if noise is not None:
        prob["line_noise_px"] = noise
    prob.update(extra)
    return prob


def _noisy(rng, segs, eps):
    return {k: v + rng.normal(scale=eps / np.sqrt(2), size=v.shape) for k, v in segs.items()}


def _moved(seg, R, f, pp, axis, eps, k):
    """seg (4,) shifted perpendicular to itself so that its N-vector lies k sigma (endpoint noise eps) off
    the true vanishing point R[axis] (the residual is linear in the shift to well below 1%)."""
    m = R[axis]

    def residual(delta, nu):
        s = seg.copy()
        s[:2] += delta * nu
        s[2:] += delta * nu
        c, d, L = segment_geometry(s[None])
        b = LineBundle(c, d, np.array([2.0]), 0.5 * L**2, eps, pp)
        n, a, bb = b.parts(f)
        return float(n[0] @ m / np.sqrt(b.wa0[0] * (a[0] @ m) ** 2 + b.wb0[0] * (bb[0] @ m) ** 2))

    _, d, _ = segment_geometry(seg[None])
    nu = np.array([-d[0, 1], d[0, 0]])
    r0, r1 = residual(0.0, nu), residual(1.0, nu)
    delta = k / (r1 - r0)
    out = seg.copy()
    out[:2] += delta * nu
    out[2:] += delta * nu
    return out


def _exclude(prob, name, i):
    line = prob["lines"][name][i]
    prob["lines"][name][i] = (
        dict(line, exclude=True) if isinstance(line, dict) else {"endpoints": line, "exclude": True}
    )


# ----------------------------------------------------------------------------------------------------------
# Tails


def test_distribution_tails_match_scipy():
    stats = pytest.importorskip("scipy.stats")
    special = pytest.importorskip("scipy.special")
    for a, b, x in [(0.5, 0.5, 0.3), (3.0, 0.5, 0.9), (20.0, 0.5, 0.999), (1.5, 7.0, 0.01), (50.0, 0.5, 0.2)]:
        assert line_test.betainc(a, b, x) == pytest.approx(special.betainc(a, b, x), rel=1e-10, abs=1e-300)
    for t2 in [0.0, 0.5, 4.0, 10.8, 40.0, 400.0]:
        assert line_test.chi2_1_sf(t2) == pytest.approx(stats.chi2.sf(t2, 1), rel=1e-10)
        for dof in [1, 2, 3, 7, 30, 1000]:
            assert line_test.t_two_sided_p(t2, dof) == pytest.approx(stats.f.sf(t2, 1, dof), rel=1e-9)
        for k in [1, 2, 5, 40]:
            assert line_test._chi2_sf(t2, k) == pytest.approx(stats.chi2.sf(t2, k), rel=1e-9, abs=1e-300)
    assert line_test.t_two_sided_p(4.0, None) == line_test.chi2_1_sf(4.0)


# ----------------------------------------------------------------------------------------------------------
# Exact marks, sets without degrees of freedom


def test_exact_marks_pass_with_known_noise_and_are_exact_when_estimated():
    _, R, f, pp, size, segs = _scene(3, "xyz", 5)
    res = solve_problem(_problem(size, pp, segs, noise=1.0))
    for name in "xyz":
        t = res["line_tests"][name]
        assert t["dof"] == 3
        assert t["p"] == pytest.approx(1.0, abs=1e-9)
        for row in line_test.line_rows(t):
            assert row["tested"] and not row["flagged"] and not row["excluded"]
            assert row["sigma"] < 1e-6
    res = solve_problem(_problem(size, pp, segs))
    for name in "xyz":
        t = res["line_tests"][name]
        assert "exactly" in t["note"]
        assert not any(row["tested"] or row["flagged"] for row in line_test.line_rows(t))
    assert not any("misses" in w for w in res["warnings"])


def test_two_line_sets_cannot_be_tested_and_say_so():
    rng, R, f, pp, size, segs = _scene(4, "xy", 2)
    segs = _noisy(rng, segs, 1.0)
    res = solve_problem(_problem(size, pp, segs, noise=1.0))
    for name in "xy":
        t = res["line_tests"][name]
        assert t["dof"] == 0 and t["chi2"] is None and t["p"] is None
        assert t["note"].startswith(f"Two lines always meet in a point, so the {name} lines cannot be tested")
        assert [row["tested"] for row in line_test.line_rows(t)] == [False, False]
        assert not any(row["flagged"] for row in line_test.line_rows(t))


def test_three_line_set_is_tested_as_a_whole():
    rng, R, f, pp, size, segs = _scene(5, "xyz", 3)
    segs["y"] = segs["y"].copy()
    segs["y"][1] = _moved(segs["y"][1], R, f, pp, 1, 0.5, 12.0)
    res = solve_problem(_problem(size, pp, _noisy(rng, segs, 0.5), noise=0.5))
    t = res["line_tests"]["y"]
    assert t["dof"] == 1 and t["p"] < 1e-6
    assert "tested only as a whole" in t["note"]
    assert not any(row["tested"] for row in line_test.line_rows(t))
    assert any(w.startswith("The three y lines do not meet in one point") for w in res["warnings"])
    assert not any("misses the y vanishing point" in w for w in res["warnings"])


def test_the_line_tests_are_columns_with_sentences_for_the_flagged_lines_only():
    rng, R, f, pp, size, segs = _scene(6, "xyz", 5)
    segs = _noisy(rng, segs, 1.0)
    segs["x"] = segs["x"].copy()
    segs["x"][2] = _moved(segs["x"][2], R, f, pp, 0, 1.0, 10.0)
    prob = _problem(size, pp, segs, noise=1.0)
    _exclude(prob, "y", 1)
    res = solve_problem(prob)
    x = res["line_tests"]["x"]
    cols = x["lines"]
    assert sorted(cols) == ["chi2", "excluded", "flagged", "messages", "p", "sigma", "tested"]
    for key in ("chi2", "excluded", "flagged", "p", "sigma", "tested"):
        assert type(cols[key]) is list and len(cols[key]) == 5
    assert cols["flagged"] == [False, False, True, False, False]
    message = cols["messages"][0]["message"]
    assert cols["messages"] == [{"index": 2, "message": message}]
    assert message == (
        f"Line 3 of the x set misses the x vanishing point by {cols['sigma'][2]:.1f} sigma; check it, or "
        "exclude it."
    )
    assert message in res["warnings"]
    assert all(
        s == pytest.approx(np.sqrt(c), rel=1e-15) for s, c in zip(cols["sigma"], cols["chi2"], strict=True)
    )
    assert res["line_tests"]["y"]["lines"]["excluded"] == [False, True, False, False, False]
    # The readers: one row, the flagged lines, and nothing from an entry that is not one.
    assert line_test.line_count(x) == 5
    row = line_test.line_row(x, 2)
    assert row == dict(line_test.line_rows(x)[2])
    assert row["flagged"] and row["message"] == message and row["sigma"] == cols["sigma"][2]
    assert line_test.line_row(x, 0)["message"] is None and line_test.line_row(x, 5) is None
    assert line_test.flagged_lines(x) == {2: (cols["sigma"][2], message)}
    broken = {"lines": dict(cols, sigma=cols["sigma"][:4])}
    for entry in (None, {}, {"lines": [row]}, broken):
        assert line_test.line_count(entry) is None and line_test.line_row(entry, 0) is None
        assert line_test.flagged_lines(entry) == {} and line_test.line_rows(entry) == []


# ----------------------------------------------------------------------------------------------------------
# Exclusion


def test_an_excluded_line_leaves_the_solve_and_is_still_tested():
    rng, R, f, pp, size, segs = _scene(6, "xyz", 5)
    segs = _noisy(rng, segs, 1.0)
    bad = segs["x"].copy()
    bad[2] = _moved(bad[2], R, f, pp, 0, 1.0, 10.0)
    segs["x"] = bad
    for noise in (1.0, None):
        prob = _problem(size, pp, segs, noise=noise)
        _exclude(prob, "x", 2)
        res = solve_problem(prob)
        without = copy.deepcopy(prob)
        del without["lines"]["x"][2]
        ref = solve_problem(without)
        for key in ("focal_px", "focal_std_px", "noise_px"):
            assert res[key] == pytest.approx(ref[key], rel=1e-9)
        np.testing.assert_allclose(res["focal_ci95_px"], ref["focal_ci95_px"], rtol=1e-9)
        np.testing.assert_allclose(res["rotation"], ref["rotation"], atol=1e-9)
        assert res["vanishing_points"]["x"]["line_count"] == 4
        rows = line_test.line_rows(res["line_tests"]["x"])
        assert len(rows) == 5 and [r["excluded"] for r in rows] == [False, False, True, False, False]
        assert rows[2]["tested"] and rows[2]["flagged"] and rows[2]["sigma"] > 5.0
        assert rows[2]["message"].startswith("Line 3 of the x set misses the x vanishing point by")
        assert rows[2]["message"].endswith("(excluded).")
        # The user already acted on it: no warning.
        assert not any("misses" in w for w in res["warnings"])
        # The included lines' statistics match the problem without the line.
        for a, b in zip(
            [r for r in rows if not r["excluded"]], line_test.line_rows(ref["line_tests"]["x"]), strict=True
        ):
            assert a["chi2"] == pytest.approx(b["chi2"], rel=1e-9)


def test_excluding_the_first_line_keeps_the_origin_and_line_numbers():
    rng, R, f, pp, size, segs = _scene(7, "xy", 5)
    prob = _problem(size, pp, _noisy(rng, segs, 0.5), noise=0.5)
    full = solve_problem(prob)
    x = prob["lines"]["x"]
    x[4] = x[4][2:] + x[4][:2]  # drawn the other way
    _exclude(prob, "x", 0)
    res = solve_problem(prob)
    assert res["origin_px"] == pytest.approx(full["origin_px"], abs=1e-12)
    assert any("Line(s) 5 of the x set are drawn the opposite way" in w for w in res["warnings"])


def test_exclusion_errors_and_edge_point_lines():
    rng, R, f, pp, size, segs = _scene(8, "xyz", 4)
    base = _problem(size, pp, _noisy(rng, segs, 0.5), noise=0.5)
    prob = copy.deepcopy(base)
    prob["lines"]["x"][1] = {"endpoints": prob["lines"]["x"][1], "exclude": "yes"}
    with pytest.raises(CalibrationError, match="Line 2 of the x set: exclude must be true or false"):
        solve_problem(prob)
    prob = copy.deepcopy(base)
    for i in range(3):
        _exclude(prob, "y", i)
    with pytest.raises(CalibrationError, match="Only one line of the y set is included"):
        solve_problem(prob)
    # Excluding a whole set leaves it out; its lines are listed untested.
    prob = copy.deepcopy(base)
    for i in range(4):
        _exclude(prob, "z", i)
    res = solve_problem(prob)
    assert sorted(res["vanishing_points"]) == ["x", "y"]
    assert res["line_tests"]["z"]["note"].startswith("All lines of the z set are excluded")
    assert all(r["excluded"] and not r["tested"] for r in line_test.line_rows(res["line_tests"]["z"]))
    two = {k: v for k, v in copy.deepcopy(base).items()}
    del two["lines"]["z"]
    for i in range(4):
        _exclude(two, "y", i)
    with pytest.raises(CalibrationError, match="All lines of the y set are excluded"):
        solve_problem(two)
    # A duplicate is an error even when excluded (each line belongs to the problem once).
    prob = copy.deepcopy(base)
    prob["lines"]["x"][3] = {"endpoints": list(prob["lines"]["x"][0]), "exclude": True}
    with pytest.raises(CalibrationError, match="Line 4 of the x set duplicates line 1"):
        solve_problem(prob)
    # exclude: false and plain endpoint objects are ordinary lines.
    prob = copy.deepcopy(base)
    prob["lines"]["x"][1] = {"endpoints": prob["lines"]["x"][1], "exclude": False}
    assert solve_problem(prob)["focal_px"] == pytest.approx(solve_problem(base)["focal_px"], rel=1e-12)
    # Edge-point lines carry the flag too.
    prob = copy.deepcopy(base)
    t = np.linspace(0, 1, 8)[:, None]
    for i, s in enumerate(prob["lines"]["y"]):
        s = np.array(s)
        pts = s[:2] + t * (s[2:] - s[:2]) + rng.normal(scale=0.3, size=(8, 2))
        prob["lines"]["y"][i] = {"edge_points": pts.tolist(), "exclude": i == 2}
    res = solve_problem(prob)
    assert res["vanishing_points"]["y"]["line_count"] == 3
    row = line_test.line_rows(res["line_tests"]["y"])[2]
    assert row["excluded"] and row["tested"]


def test_exclusion_survives_lens_distortion():
    rng, R, f, pp, size, segs = _scene(9, "xyz", 4)
    prob = _problem(size, pp, _noisy(rng, segs, 0.5), noise=0.5, lens_distortion={"k1": -0.02})
    _exclude(prob, "x", 1)
    res = solve_problem(prob)
    assert res["vanishing_points"]["x"]["line_count"] == 3
    assert line_test.line_rows(res["line_tests"]["x"])[1]["excluded"]


# ----------------------------------------------------------------------------------------------------------
# Monte Carlo


def _monte_carlo(seed, sets, count, trials, eps, give_noise, bad_line):
    rng, R, f, pp, size, segs = _scene(seed, sets, count)
    name, i = bad_line
    moved = {k: v.copy() for k, v in segs.items()}
    moved[name][i] = _moved(segs[name][i], R, f, pp, "xyz".index(name), eps, 10.0)
    out = {"clean": 0, "bad": 0, "excluded": 0, "flagged": 0, "false": 0, "tests": 0, "p05": 0}
    width = {"clean": 0.0, "bad": 0.0}
    for _ in range(trials):
        noise = {k: rng.normal(scale=eps / np.sqrt(2), size=v.shape) for k, v in segs.items()}
        clean = solve_problem(
            _problem(size, pp, {k: segs[k] + noise[k] for k in sets}, eps if give_noise else None)
        )
        lo, hi = clean["focal_ci95_px"]
        out["clean"] += lo <= f <= hi
        width["clean"] += hi - lo
        for t in clean["line_tests"].values():
            for row in line_test.line_rows(t):
                if row["tested"]:
                    out["tests"] += 1
                    out["false"] += row["flagged"]
                    out["p05"] += row["p"] < 0.05
        prob = _problem(size, pp, {k: moved[k] + noise[k] for k in sets}, eps if give_noise else None)
        res = solve_problem(prob)
        lo, hi = res["focal_ci95_px"]
        out["bad"] += lo <= f <= hi
        width["bad"] += hi - lo
        out["flagged"] += line_test.line_rows(res["line_tests"][name])[i]["flagged"]
        _exclude(prob, name, i)
        res = solve_problem(prob)
        lo, hi = res["focal_ci95_px"]
        out["excluded"] += lo <= f <= hi
    return {k: v / trials for k, v in out.items() if k not in ("false", "tests", "p05")}, out, width


@pytest.mark.slow
@pytest.mark.parametrize("give_noise", [True, False])
def test_a_line_moved_ten_sigma_is_flagged_and_excluding_it_restores_coverage(give_noise):
    rates, counts, _ = _monte_carlo(41, "xyz", 6, 300, 1.0, give_noise, ("x", 1))
    assert rates["flagged"] >= 0.97, rates
    assert 0.92 <= rates["excluded"] <= 0.98, rates
    assert 0.92 <= rates["clean"] <= 0.98, rates
    # Good lines: flagged at the nominal 0.1% (5400 tests, ~5 expected), p-values uniform.
    assert counts["false"] <= 15, counts
    assert 0.035 <= counts["p05"] / counts["tests"] <= 0.07, counts


@pytest.mark.slow
def test_known_noise_and_a_bad_line_give_no_falsely_tight_interval():
    # Two sets, noise given: without the rule of known_noise_scale this line leaves the truth outside the
    # interval in 95% of the trials (coverage 5%; the orthogonality misfit cannot help with two sets).
    rates, counts, width = _monte_carlo(41, "xy", 6, 300, 1.0, True, ("x", 2))
    assert rates["bad"] >= 0.93, rates
    assert width["bad"] > width["clean"], width
    assert rates["flagged"] >= 0.9, rates
    assert 0.92 <= rates["excluded"] <= 0.98, rates


@pytest.mark.parametrize("noise", [0.7, None])
def test_plain_float_and_numpy_paths_agree(noise, monkeypatch):
    rng, R, f, pp, size = _scene(10, "xyz", 6)[:5]
    segs = _scene(10, "xyz", 6)[5]
    prob = _problem(size, pp, _noisy(rng, segs, 0.7), noise=noise)
    small = solve_problem(prob)["line_tests"]
    monkeypatch.setattr(line_test, "_SMALL", 0)
    monkeypatch.setattr(line_test, "_SMALL_T", 0)
    large = solve_problem(prob)["line_tests"]
    for name in "xyz":
        for a, b in zip(line_test.line_rows(small[name]), line_test.line_rows(large[name]), strict=True):
            assert a["tested"] and b["tested"]
            assert a["chi2"] == pytest.approx(b["chi2"], rel=1e-9)
            assert a["p"] == pytest.approx(b["p"], rel=1e-9)
        assert small[name]["chi2"] == pytest.approx(large[name]["chi2"], rel=1e-9)


def test_vectorised_t_tail_matches_the_scalar_one():
    t2 = np.array([0.0, 1e-6, 0.5, 4.0, 10.8, 40.0, 400.0, 1e4])
    for dof in [1, 2, 3, 7, 30, 294, 1000]:
        want = [line_test.t_two_sided_p(v, dof) for v in t2]
        np.testing.assert_allclose(line_test.t_two_sided_p_array(t2, dof), want, rtol=1e-12, atol=1e-300)
