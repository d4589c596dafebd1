# SPDX-License-Identifier: GPL-3.0-or-later
"""The plain-float paths for small problems agree with the vectorised numpy ones.

vec3 (3x3 algebra on tuples), intersection_small (Props. 1-2 for a few lines) and the small-problem
branches of solve_problem (parsing, duplicates, vanishing points, signs, residuals) give the same numbers
as numpy/LAPACK to rounding, and the same errors. The f-loop's stopping rule leaves f at its fixed point to
far below its standard deviation.
"""

import numpy as np
import pytest
from nvector_synth import manhattan_camera, project, scene_segments

from kanatani_addon.nvector import CalibrationError, solve_problem
from kanatani_addon.nvector.intersection import batched_intersections, intersection_small
from kanatani_addon.nvector.lines import LineBundle
from kanatani_addon.nvector.problem import focal_loop, schema, vanishing
from kanatani_addon.nvector.vec3 import (
    inverse,
    plane_restriction,
    smallest_eigen,
    smallest_eigen_near,
    smallest_eigen_pinv,
    sym,
    sym_inverse,
)


def _random_symmetric(rng, kind):
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    lam = np.sort(np.exp(rng.uniform(-30, 5, size=3)))
    if kind == 1:
        lam[0] = 0.0
    elif kind == 2:
        lam[2] = lam[1] * (1 + 1e-9)  # two largest coincide
    elif kind == 3:
        lam[1] = lam[0] + 1e-4 * lam[2]  # two smallest close (the branch of distant vanishing points)
    M = Q @ np.diag(lam) @ Q.T
    M = 0.5 * (M + M.T)
    return M, tuple(float(x) for x in (M[0, 0], M[0, 1], M[0, 2], M[1, 1], M[1, 2], M[2, 2]))


def test_smallest_eigen_matches_lapack():
    rng = np.random.default_rng(1)
    worst = np.zeros(5)
    for t in range(2000):
        M, s = _random_symmetric(rng, t % 4)
        w, v = np.linalg.eigh(M)
        l1, l2, l3, m, pinv = smallest_eigen_pinv(s)
        assert smallest_eigen(s)[3] == m
        cond = w[2] / max(w[1] - w[0], 1e-300)
        errs = [
            abs(l1 - w[0]) / w[2],
            abs(l3 - w[2]) / w[2] * 1e-7,
            np.linalg.norm(np.cross(m, v[:, 0])) / cond,
            0.0,
            0.0,
        ]
        if w[1] > 1e-8 * w[2] and t % 4 != 2:
            # l2 and l3 individually only when they do not nearly coincide.
            errs[3] = abs(l2 - w[1]) / w[2]
            ref = v[:, 1:] @ np.diag(1 / w[1:]) @ v[:, 1:].T
            _, _, p2 = plane_restriction(s, m)
            scale = np.abs(ref).max() * cond
            err = max(np.abs(np.array(sym(pinv)) - ref).max(), np.abs(np.array(sym(p2)) - ref).max())
            errs[4] = err / scale
        worst = np.maximum(worst, errs)
    # Eigenvalues to ~1e-16 l3 (l3 to 1e-7 where l2 ~ l3), m to ~1e-16 l3 / gap, the pseudo-inverse likewise.
    assert np.all(worst <= 1e-14), worst


def test_inverses():
    rng = np.random.default_rng(2)
    A = rng.normal(size=(3, 3))
    np.testing.assert_allclose(inverse(tuple(map(tuple, A))), np.linalg.inv(A), rtol=1e-12, atol=1e-12)
    S = A @ A.T + np.eye(3)
    s = (S[0, 0], S[0, 1], S[0, 2], S[1, 1], S[1, 2], S[2, 2])
    np.testing.assert_allclose(sym(sym_inverse(s)), np.linalg.inv(S), rtol=1e-12)
    with pytest.raises(ZeroDivisionError):
        sym_inverse((1.0, 1.0, 0.0, 1.0, 0.0, 0.0))


@pytest.mark.parametrize("seed", range(8))
def test_intersection_small_matches_batched(seed):
    rng = np.random.default_rng(10 + seed)
    R, h, f, pp, size = manhattan_camera(rng)
    count = 2 + seed
    segs = scene_segments(R, h, f, pp, seed % 3, count, rng) + rng.normal(scale=0.7, size=(count, 4))
    c = 0.5 * (segs[:, :2] + segs[:, 2:])
    d = segs[:, 2:] - segs[:, :2]
    L = np.hypot(d[:, 0], d[:, 1])
    bundle = LineBundle(c, d / L[:, None], np.full(count, 2.0), 0.5 * L**2, 1.0, pp)
    n, a, b = bundle.parts(1.1 * f)
    _, V = bundle.at(1.1 * f)
    wa = np.sqrt(bundle.wa0)[:, None]
    wb = np.sqrt(bundle.wb0)[:, None]
    rows = [tuple(r) for r in np.hstack([n, a * wa, b * wb]).tolist()]
    for initial, iterations in ((None, 2), (None, 0), ("warm", 1), ("warm", 3)):
        init = None
        if initial == "warm":
            init = batched_intersections(n, V, np.zeros(count, dtype=int), 1, iterations=1)[0]
        m, cov, _, _, _, chi2 = batched_intersections(
            n, V, np.zeros(count, dtype=int), 1, iterations=iterations, initial=init
        )
        mt, ct, chi2t = intersection_small(rows, None if init is None else init[0], iterations)
        np.testing.assert_allclose(mt, m[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(sym(ct), cov[0], rtol=1e-9, atol=1e-12 * np.abs(cov[0]).max())
        assert chi2t == pytest.approx(chi2[0], rel=1e-8, abs=1e-20)
    with pytest.raises(CalibrationError, match="one line"):
        one = rows[0]
        intersection_small([one, one, one], None, 2)


def _problems():
    rng = np.random.default_rng(99)
    out = []
    for i in range(24):
        R, h, f, pp, size = manhattan_camera(rng)
        sets = ["xy", "xz", "yz", "xyz"][i % 4]
        count = 2 + i % 5
        lines = {
            k: (
                scene_segments(R, h, f, pp, "xyz".index(k), count, rng)
                + rng.normal(scale=0.5 * (i % 3), size=(count, 4))
            ).tolist()
            for k in sets
        }
        prob = {"image_size": list(size), "principal_point": pp.tolist(), "lines": lines}
        if i % 5 == 1:
            prob["line_noise_px"] = 0.8
        if i % 7 == 2:
            prob["focal_px"] = float(f)
        if i % 3 == 0:
            o = project(R, h, f, pp, np.zeros((1, 3)))[0]
            q = project(R, h, f, pp, np.array([[1.0, 0.5, 0.0]]))[0]
            prob["scale"] = {"origin": o.tolist(), "point": q.tolist(), "distance": float(np.hypot(1, 0.5))}
        if i % 4 == 1:
            prob["lines"]["x"][0] = prob["lines"]["x"][0][2:] + prob["lines"]["x"][0][:2]
        out.append(prob)
    return out


def _compare(a, b, path="", exact=False):
    if isinstance(a, dict):
        assert set(a) == set(b), path
        exact = exact or (a.get("noise_px") is not None and a["noise_px"] < 1e-6)
        for k in a:
            _compare(a[k], b[k], f"{path}.{k}", exact)
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for k, (u, v) in enumerate(zip(a, b, strict=True)):
            _compare(u, v, f"{path}[{k}]", exact)
    elif isinstance(a, float):
        if path.endswith("z") and exact:
            # |cos| / sigma of two exactly orthogonal directions with a round-off noise level: round-off
            # over round-off, any value is as good as another.
            return
        assert abs(a - b) <= 1e-9 * max(1.0, abs(a)), (path, a, b)
    else:
        assert a == b, path


def _solve(prob):
    try:
        return solve_problem(prob)
    except CalibrationError as err:
        return str(err)


def test_small_and_vectorised_paths_give_the_same_results(monkeypatch):
    probs = _problems()
    small = [_solve(p) for p in probs]
    assert sum(isinstance(r, dict) for r in small) >= 20
    for module in (schema, vanishing):
        monkeypatch.setattr(module, "_SMALL", 0)
    large = [_solve(p) for p in probs]
    for a, b in zip(small, large, strict=True):
        _compare(a, b)


@pytest.mark.parametrize(
    "mutate, message",
    [
        (
            lambda p: p["lines"]["x"].__setitem__(2, list(p["lines"]["x"][0])),
            "Line 3 of the x set duplicates line 1",
        ),
        (
            lambda p: p["lines"]["y"].__setitem__(1, p["lines"]["x"][1][2:] + p["lines"]["x"][1][:2]),
            "Line 2 of the x set and line 2 of the y set are the same line",
        ),
        (
            lambda p: p["lines"]["x"].__setitem__(1, [0, float("nan"), 1, 2]),
            "Line 2 of the x set has a non-finite",
        ),
        (lambda p: p["lines"]["y"].__setitem__(0, [3, 4, 3, 4]), "Line 1 of the y set has zero length"),
        (
            lambda p: p["lines"]["y"].__setitem__(1, [3e9, 4, 3, 4]),
            "A line of the y set lies implausibly far",
        ),
    ],
)
def test_small_and_vectorised_paths_give_the_same_errors(monkeypatch, mutate, message):
    rng = np.random.default_rng(5)
    R, h, f, pp, size = manhattan_camera(rng)
    prob = {
        "image_size": list(size),
        "lines": {k: scene_segments(R, h, f, pp, "xy".index(k), 3, rng).tolist() for k in "xy"},
    }
    mutate(prob)
    with pytest.raises(CalibrationError, match=message):
        solve_problem(prob)
    for module in (schema, vanishing):
        monkeypatch.setattr(module, "_SMALL", 0)
    with pytest.raises(CalibrationError, match=message):
        solve_problem(prob)


@pytest.mark.parametrize("seed", range(4))
def test_smallest_eigen_near_is_the_eigen_solution(seed):
    """Inverse iteration from a nearby start gives the trigonometric solution's eigenvector, eigenvalues
    and pseudo-inverse (its error is LAPACK's, ~1e-16 l3 / l2); it declines (None) where l1 is not small
    against l2, and is exact for a singular matrix (exact lines)."""
    rng = np.random.default_rng(40 + seed)
    for k in range(200):
        Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        lam = np.sort(np.exp(rng.uniform(-2, 10, size=3)))
        lam[0] = lam[1] * (0.0 if k % 4 == 0 else 10.0 ** rng.uniform(-8, -3))
        M = Q @ np.diag(lam) @ Q.T
        s = (M[0, 0], M[0, 1], M[0, 2], M[1, 1], M[1, 2], M[2, 2])
        start = Q[:, 0] + 1e-2 * rng.normal(size=3)
        out = smallest_eigen_near(s, tuple(start / np.linalg.norm(start)))
        l1, l2, l3, m, pinv = out
        ref = smallest_eigen_pinv(s, True)
        cond = lam[2] / lam[1]
        assert np.linalg.norm(np.cross(m, ref[3])) <= 1e-13 * cond
        assert np.linalg.norm(np.cross(m, Q[:, 0])) <= 1e-13 * cond
        assert l1 == pytest.approx(lam[0], abs=1e-13 * lam[2])
        assert (l2, l3) == pytest.approx((lam[1], lam[2]), rel=1e-12 * cond)
        np.testing.assert_allclose(sym(pinv), sym(ref[4]), rtol=0, atol=1e-12 * cond / lam[1])
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    M = Q @ np.diag([0.5, 1.0, 30.0]) @ Q.T
    s = (M[0, 0], M[0, 1], M[0, 2], M[1, 1], M[1, 2], M[2, 2])
    assert smallest_eigen_near(s, tuple(Q[:, 0])) is None


def test_focal_loop_stops_at_its_fixed_point(monkeypatch):
    """The f-loop stops when a pass changes f, and its refresh moves the vanishing points, by less than
    FOCAL_TOL of their standard deviations: f, the rotation and the stds then agree with the fixed point
    (iterated to round-off) to well within 1e-3 of a standard deviation."""
    rng = np.random.default_rng(123)
    probs = []
    for i in range(12):
        R, h, f, pp, size = manhattan_camera(rng)
        count = 4 + 3 * (i % 4)
        lines = {
            k: (
                scene_segments(R, h, f, pp, "xyz".index(k), count, rng)
                + rng.normal(scale=1.0, size=(count, 4))
            ).tolist()
            for k in ("xy", "xz", "yz")[i % 3]
        }
        prob = {"image_size": list(size), "principal_point": pp.tolist(), "lines": lines}
        if i % 2:
            prob["line_noise_px"] = 1.0
        probs.append(prob)
    loose = [_solve(p) for p in probs]
    monkeypatch.setattr(focal_loop, "FOCAL_TOL", 1e-9)
    tight = [_solve(p) for p in probs]
    checked = 0
    for a, b in zip(loose, tight, strict=True):
        if isinstance(a, str) or isinstance(b, str):
            assert a == b
            continue
        sd = max(b["focal_std_px"], 1e-6 * b["focal_px"])
        assert abs(a["focal_px"] - b["focal_px"]) <= 1e-3 * sd
        assert a["focal_std_px"] == pytest.approx(b["focal_std_px"], rel=1e-3)
        for i in range(3):
            u, v = np.array(a["rotation"][i]), np.array(b["rotation"][i])
            angle = np.degrees(np.arctan2(np.linalg.norm(np.cross(u, v)), np.dot(u, v)))
            assert angle <= 1e-3 * max(b["rotation_std_deg"][i], np.degrees(1e-6))
        checked += 1
    assert checked >= 6


def test_rescaled_vanishing_point_is_eq16():
    """_rescaled_vp (plain floats) moves m by Eq. (16) and its covariance by that map's Jacobian, as the
    numpy _rescaled_cov does."""
    rng = np.random.default_rng(77)
    for _ in range(20):
        m = rng.normal(size=3)
        m /= np.linalg.norm(m)
        P = np.eye(3) - np.outer(m, m)
        A = rng.normal(size=(3, 3))
        C = P @ A @ A.T @ P
        vp = vanishing._VP(
            None, 900.0, tuple(m), (C[0, 0], C[0, 1], C[0, 2], C[1, 1], C[1, 2], C[2, 2]), 3.5, move=0.25
        )
        out = focal_loop._rescaled_vp(vp, 1010.0)
        q = m * [1.0, 1.0, 1010.0 / 900.0]
        np.testing.assert_allclose(out.mt, q / np.linalg.norm(q), rtol=0, atol=1e-15)
        ref = focal_loop._rescaled_cov(m, C, 900.0, 1010.0)
        np.testing.assert_allclose(sym(out.ct), ref, rtol=0, atol=1e-14 * np.abs(ref).max())
        assert (out.f, out.chi2, out.move) == (1010.0, 3.5, 0.25)
