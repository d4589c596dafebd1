# SPDX-License-Identifier: GPL-3.0-or-later
"""Line sets found automatically (nvector/line_sets.py): exact recovery from exact segments, clutter,
two-direction scenes, collinear fragments, the axis rule, the per-line chi-square test and the errors."""

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from nvector_synth import manhattan_camera, project

from kanatani_addon.nvector import CalibrationError, detect_line_sets, solve_problem
from kanatani_addon.nvector.line_sets import CHI2_1_999, line_chi2, line_sets_from_segments

REPO = Path(__file__).resolve().parents[2]


@dataclass
class Segs:
    endpoints: np.ndarray
    points: list
    log_nfa: np.ndarray
    polarity: np.ndarray


def _segments_from_lines(ends, spacing=1.0):
    """Exact edge points every `spacing` px along each (2, 2) segment."""
    pts = []
    for p, q in ends:
        n = max(3, int(np.linalg.norm(q - p) / spacing) + 1)
        s = np.linspace(0.0, 1.0, n)[:, None]
        pts.append(p + s * (q - p))
    ends = np.asarray(ends, float).reshape(-1, 2, 2)
    return Segs(ends, pts, np.full(len(ends), 10.0), np.ones(len(ends), np.int8))


def _scene(rng, axes=(0, 1, 2), per_set=12, clutter=15, size=(1280, 960), f=None):
    """Exact segments of scene lines parallel to the given axes, inside the image, plus clutter.
    Returns (segments, labels (N,) axis or -1, R, f, pp, size)."""
    R, h, f, pp, size = manhattan_camera(rng, f=f, W=size[0], H=size[1])
    W, H = size
    ends, labels = [], []
    for axis in axes:
        d = np.zeros(3)
        d[axis] = 1.0
        got = 0
        while got < per_set:
            base = rng.uniform(-1.5, 1.5, size=3)
            e = project(R, h, f, pp, np.array([base - 0.6 * d, base + 0.6 * d]))
            inside = np.all((e > 5) & (e < np.array([W - 5, H - 5])))
            if inside and np.linalg.norm(e[1] - e[0]) > 60:
                ends.append(e)
                labels.append(axis)
                got += 1
    for _ in range(clutter):
        c = rng.uniform([100, 100], [W - 100, H - 100])
        a = rng.uniform(0, np.pi)
        u = 40 * np.array([np.cos(a), np.sin(a)])
        ends.append(np.array([c - u, c + u]))
        labels.append(-1)
    order = rng.permutation(len(ends))
    ends = np.array(ends)[order]
    labels = np.array(labels)[order]
    return _segments_from_lines(ends), labels, R, f, pp, size


def _assert_pure(det, labels, least):
    """Every line of a set is made of segments of one true axis, each set of another axis, and at least
    `least` lines per set; every clutter segment is rejected."""
    seen = []
    used = set()
    for lines in det["line_segments"].values():
        axes = {int(labels[i]) for g in lines for i in g}
        assert len(axes) == 1 and -1 not in axes, axes
        seen.append(axes.pop())
        assert len(lines) >= least
        used.update(i for g in lines for i in g)
    assert len(set(seen)) == len(seen)
    assert not any(labels[i] == -1 for i in used)
    assert det["rejected"] + det["spare"] + len(used) == det["considered"]


def _axis_of(prob, name, R, pp, f):
    """Which true scene axis the lines of set `name` are parallel to (their VP direction)."""
    res = solve_problem(prob)
    m = np.asarray(res["rotation"])["XYZ".index(res["vanishing_points"][name]["axis"][-1])]
    return int(np.argmax(np.abs(R.T @ m)))


def test_three_sets_exact_with_clutter():
    rng = np.random.default_rng(4)
    segs, labels, R, f, pp, size = _scene(rng)
    prob = line_sets_from_segments(segs, size, pp)
    assert set(prob["lines"]) == {"x", "y", "z"}
    assert prob["principal_point"] == pytest.approx(list(pp), abs=0)
    assert "focal_px" not in prob
    det = prob["detection"]
    assert det["segments"] == len(labels)
    _assert_pure(det, labels, 10)
    res = solve_problem(prob)
    assert res["focal_px"] == pytest.approx(f, rel=1e-8)
    # every set holds the lines of one scene axis, and each axis appears once
    axes = {k: _axis_of(prob, k, R, pp, f) for k in prob["lines"]}
    assert sorted(axes.values()) == [0, 1, 2]
    # the rule: z is the set whose lines are the most vertical in the image
    vert = {}
    for k, lines in prob["lines"].items():
        e = np.array([ln["endpoints"] for ln in lines])
        d = e[:, 2:] - e[:, :2]
        L = np.linalg.norm(d, axis=1)
        vert[k] = np.sum(np.abs(d[:, 1])) / np.sum(L)
    assert vert["z"] == max(vert.values())
    # z lines are drawn bottom to top, x and y lines left to right
    for k, lines in prob["lines"].items():
        e = np.array([ln["endpoints"] for ln in lines])
        if k == "z":
            assert np.all(e[:, 3] < e[:, 1])
        else:
            assert np.all(e[:, 2] > e[:, 0])


def test_known_focal_length_is_kept():
    rng = np.random.default_rng(5)
    segs, labels, R, f, pp, size = _scene(rng, clutter=5)
    prob = line_sets_from_segments(segs, size, pp, focal_px=f)
    assert prob["focal_px"] == f
    res = solve_problem(prob)
    assert res["focal_source"] == "given"
    # the scene axes come back exactly (up to sign and naming)
    M = np.abs(np.asarray(res["rotation"]) @ R.T)
    np.testing.assert_allclose(np.sort(M.max(axis=1)), 1.0, atol=1e-9)


def test_two_direction_scene():
    rng = np.random.default_rng(6)
    segs, labels, R, f, pp, size = _scene(rng, axes=(0, 1), per_set=10, clutter=6)
    prob = line_sets_from_segments(segs, size, pp)
    assert len(prob["lines"]) == 2
    _assert_pure(prob["detection"], labels, 8)
    assert solve_problem(prob)["focal_px"] == pytest.approx(f, rel=1e-8)


def test_collinear_fragments_are_merged():
    rng = np.random.default_rng(7)
    segs, labels, R, f, pp, size = _scene(rng, per_set=8, clutter=0)
    # cut every segment into three pieces with gaps: one image line each, still
    ends = []
    for p, q in segs.endpoints:
        for a, b in ((0.0, 0.3), (0.35, 0.65), (0.7, 1.0)):
            ends.append([p + a * (q - p), p + b * (q - p)])
    cut = _segments_from_lines(np.array(ends))
    prob = line_sets_from_segments(cut, size, pp, min_length_px=10)
    det = prob["detection"]
    assert sorted(det["sets"].values()) == [8, 8, 8]
    assert det["merged"] == 48
    assert sorted(det["segments_per_set"].values()) == [24, 24, 24]
    assert solve_problem(prob)["focal_px"] == pytest.approx(f, rel=1e-8)


def test_noisy_points():
    """Edge-point noise 0.3 px: the sets stay pure and the focal length is within 4 sigma."""
    rng = np.random.default_rng(8)
    segs, labels, R, f, pp, size = _scene(rng, per_set=15, clutter=10)
    pts = [p + rng.normal(scale=0.3 / math.sqrt(2), size=p.shape) for p in segs.points]
    noisy = Segs(segs.endpoints, pts, segs.log_nfa, segs.polarity)
    prob = line_sets_from_segments(noisy, size, pp, max_points_per_line=1000)
    res = solve_problem(prob)
    assert abs(res["focal_px"] - f) < 4 * res["focal_std_px"]
    _assert_pure(prob["detection"], labels, 13)


def test_chi2_outlier_is_dropped():
    """A segment turned by 0.6 degrees about its middle still passes the clustering's tau (its ends move by
    less than 1 px) but misses the vanishing point by far more than the exact lines' noise: dropped."""
    rng = np.random.default_rng(11)
    segs, labels, R, f, pp, size = _scene(rng, per_set=10, clutter=0)
    x_lines = np.nonzero(labels == 0)[0]
    lengths = np.linalg.norm(segs.endpoints[x_lines, 1] - segs.endpoints[x_lines, 0], axis=1)
    i = int(x_lines[np.argmin(lengths)])
    p, q = segs.endpoints[i]
    c = 0.5 * (p + q)
    a = math.asin(0.7 / (0.5 * float(np.min(lengths))))  # the ends move by 0.7 px
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    ends = segs.endpoints.copy()
    ends[i] = (ends[i] - c) @ rot.T + c
    turned = _segments_from_lines(ends)
    # the chi-square test of step 7 alone (without the evidence test of set_evidence.py, which drops the
    # segment before the solve: see the default below)
    prob = line_sets_from_segments(turned, size, pp, evidence_test=False)
    det = prob["detection"]
    used = {j for lines in det["line_segments"].values() for g in lines for j in g}
    assert i not in used
    assert det["outliers"] == 1
    assert solve_problem(prob)["focal_px"] == pytest.approx(f, rel=1e-8)
    prob = line_sets_from_segments(turned, size, pp)
    det = prob["detection"]
    used = {j for lines in det["line_segments"].values() for g in lines for j in g}
    assert i not in used
    assert det["outliers"] == 0
    assert solve_problem(prob)["focal_px"] == pytest.approx(f, rel=1e-8)


def test_line_chi2_exact():
    """A line through the principal point at angle theta to a vanishing direction at infinity along x:
    chi2 = tan^2(theta) S2 / (eps^2 / 2) (Appendix A's angle term alone; the offset term is orthogonal)."""
    pp = np.array([320.0, 240.0])
    s = np.linspace(-50, 50, 21)
    theta = 0.01
    t = np.array([math.cos(theta), math.sin(theta)])
    P = pp + s[:, None] * t
    eps = 0.4
    got = line_chi2([P], [1.0, 0.0, 0.0], 800.0, pp, eps)
    S2 = float(np.sum(s**2))
    assert got[0] == pytest.approx(math.tan(theta) ** 2 * S2 / (eps**2 / 2), rel=1e-9)
    # a line through the vanishing point gives zero, whatever its position
    Q = np.array([[100.0, 50.0], [200.0, 50.0], [300.0, 50.0]])
    assert line_chi2([Q], [1.0, 0.0, 0.0], 800.0, pp, eps)[0] == pytest.approx(0.0, abs=1e-20)
    # the angular term adds its variance: chi2 = tan^2 / (eps^2 / (2 S2) + kappa^2)
    kappa = 0.2
    got = line_chi2([P], [1.0, 0.0, 0.0], 800.0, pp, eps, angular_noise_deg=kappa)
    want = math.tan(theta) ** 2 / (eps**2 / 2 / S2 + math.radians(kappa) ** 2)
    assert got[0] == pytest.approx(want, rel=1e-9)
    assert CHI2_1_999 == pytest.approx(10.8275661706627, rel=1e-12)


def test_line_chi2_is_chi2_one_under_noise():
    """Monte Carlo (fixed seed): lines through a vanishing point, points with RMS 2-D noise eps; the
    statistic's mean is 1 and its 99.9% point is rarely exceeded."""
    rng = np.random.default_rng(9)
    pp = np.array([320.0, 240.0])
    f = 700.0
    vp = np.array([900.0, 100.0])
    m = np.r_[vp - pp, f]
    lines = []
    for _ in range(2000):
        start = rng.uniform([0, 0], [640, 480])
        u = (vp - start) / np.linalg.norm(vp - start)
        s = np.linspace(0, rng.uniform(30, 200), 25)
        lines.append(start + s[:, None] * u + rng.normal(scale=0.5 / math.sqrt(2), size=(25, 2)))
    chi2 = line_chi2(lines, m, f, pp, 0.5)
    assert np.mean(chi2) == pytest.approx(1.0, abs=0.08)  # sd of the mean: sqrt(2 / 2000) = 0.032
    assert np.mean(chi2 > CHI2_1_999) < 0.005


def test_errors():
    rng = np.random.default_rng(10)
    segs, labels, R, f, pp, size = _scene(rng, axes=(0,), per_set=3, clutter=0)
    with pytest.raises(CalibrationError, match="too few long straight edges"):
        line_sets_from_segments(segs, size, pp)
    segs, labels, R, f, pp, size = _scene(rng, axes=(2,), per_set=20, clutter=3)
    with pytest.raises(CalibrationError, match="only one direction"):
        line_sets_from_segments(segs, size, pp)
    with pytest.raises(CalibrationError, match="Unknown line detection option 'bogus'"):
        line_sets_from_segments(segs, size, pp, bogus=1)
    with pytest.raises(CalibrationError, match="grey"):
        detect_line_sets(np.zeros((4, 4), np.float32))


def test_detect_board_sample():
    """The bundled rendered board: the two sets of three lines, and f within 1% of the hand-marked one."""
    import json

    from kanatani_addon.io.png import read_png_gray

    gray = read_png_gray(REPO / "samples" / "board" / "board.png")
    truth = json.loads((REPO / "samples" / "board" / "board_lines.problem.json").read_text())
    marked = solve_problem(truth)["focal_px"]
    prob = detect_line_sets(gray)
    assert len(prob["lines"]) == 2
    res = solve_problem(prob)
    assert abs(res["focal_px"] / marked - 1) < 0.01
    t = prob["detection"]["time_s"]
    assert set(t) == {"segments", "sets", "solve", "total"}


# ------------------------------------------------------------------------------------- the command line
def _cli(*args):
    import os
    import subprocess
    import sys

    env = dict(os.environ, PYTHONPATH=str(REPO), OPENBLAS_NUM_THREADS="1")
    return subprocess.run(
        [sys.executable, "-m", "kanatani_addon", *args],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=env,
        timeout=120,
    )


def _one_error(proc, fragment):
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert proc.stdout == ""
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and fragment in lines[0], proc.stderr


def test_cli_detect_png_npy_and_solve(tmp_path):
    import json

    from kanatani_addon.io.png import read_png_gray

    png = REPO / "samples" / "board" / "board.png"
    out = tmp_path / "p.json"
    proc = _cli("detect", str(png), "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    prob = json.loads(out.read_text())
    assert summary["sets"] == prob["detection"]["sets"] and len(prob["lines"]) == 2
    assert "rejected_segments" not in summary
    # the same pixels as .npy (uint8 through luminance is the PNG's own scaling), then --solve
    npy = tmp_path / "board.npy"
    np.save(npy, np.round(read_png_gray(png) * 255).astype(np.uint8))
    proc = _cli("detect", str(npy), "--solve", "--focal-px", "1244.444")
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout)
    assert res["focal_source"] == "given" and res["focal_px"] == 1244.444


def test_cli_detect_bad_files(tmp_path):
    _one_error(_cli("detect", str(tmp_path / "missing.png")), "no such file")
    _one_error(_cli("detect", str(tmp_path)), "directory")
    (tmp_path / "a.jpg").write_bytes(b"\xff\xd8\xff\xe0 not really")
    _one_error(_cli("detect", str(tmp_path / "a.jpg")), "PNG and .npy images only")
    (tmp_path / "b.png").write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00")
    _one_error(_cli("detect", str(tmp_path / "b.png")), "truncated")
    np.save(tmp_path / "c.npy", np.full((20, 20), 3.0))
    _one_error(_cli("detect", str(tmp_path / "c.npy")), "outside 0..1")
    np.save(tmp_path / "d.npy", np.random.default_rng(1).uniform(size=(60, 80)).astype(np.float32))
    _one_error(_cli("detect", str(tmp_path / "d.npy")), "too few long straight edges")
    _one_error(_cli("detect"), "needs an image")
    _one_error(_cli("detect", "x.png", "--bogus"), "unknown detect option")


def test_plumb_line_lens_estimate():
    """Straight lines seen through u = c + d (1 + lam |d|^2)^-1 (exactly inverted): the plumb-line fit
    finds lam; straight lines give 0."""
    from kanatani_addon.nvector.line_sets import estimate_radial_distortion

    rng = np.random.default_rng(12)
    pp = np.array([330.0, 235.0])
    lam = -0.08 / 320.0**2
    lines, straight = [], []
    for _ in range(12):
        a, b = rng.uniform([20, 20], [620, 460], size=(2, 2))
        P = a + np.linspace(0, 1, 200)[:, None] * (b - a)
        straight.append(P)
        d = P - pp
        ru = np.linalg.norm(d, axis=1)
        rd = ru.copy()
        for _ in range(50):  # Newton on rd (1 + lam rd^2) = ru
            rd -= (rd * (1 + lam * rd**2) - ru) / (1 + 3 * lam * rd**2)
        lines.append(pp + d * (rd / ru)[:, None])
    got = estimate_radial_distortion(lines, pp, 640.0)
    assert got == pytest.approx(lam, rel=1e-5)
    assert estimate_radial_distortion(straight, pp, 640.0) == 0.0


def test_focal_prior_exact():
    from kanatani_addon.nvector.line_sets import _focal_prior

    phi = np.array([0.5, 1.0, 3.0])
    sigma = math.log(3.0)
    np.testing.assert_allclose(
        _focal_prior(None, sigma)(phi), np.exp(-0.5 * (np.log(phi) / sigma) ** 2), rtol=1e-12
    )
    assert _focal_prior(None, sigma)(np.array([1.0]))[0] == 1.0
    assert np.all(_focal_prior(0.8, sigma)(phi) == 1.0)  # f given: no prior
    assert np.all(_focal_prior(None, None)(phi) == 1.0)


def test_local_refinement_never_scores_lower():
    """Refining the ten best samples (local_refine = 10) ends, on these cluttered scenes with few samples,
    at a frame that scores (with the prior) at least as high as refining the best sample alone
    (local_refine = 1), and its sets are pure."""
    from kanatani_addon.nvector import line_sets as LS

    for seed in range(3):
        segs, labels, R, f, pp, size = _scene(np.random.default_rng(40 + seed), clutter=40)
        scores = []
        for k in (1, 10):
            w = LS._Work(segs, size, pp, None, LS._options({"local_refine": k, "hypotheses": 200}))
            w.cluster()
            scores.append(w.cluster_score)
        # both may end at the same frame (the refinement's fixed point), equal to rounding
        assert scores[1] >= scores[0] * (1.0 - 1e-7)
        prob = line_sets_from_segments(segs, size, pp, local_refine=10, hypotheses=200)
        _assert_pure(prob["detection"], labels, 3)


def test_refinement_refits_the_focal_length():
    """Step 4 re-fits phi: from the exact vanishing points of a noise-free scene read at a focal length
    15% too long, one refinement gives the true f (to 1e-9) and a rotation."""
    from kanatani_addon.nvector import line_sets as LS

    segs, labels, R, f, pp, size = _scene(np.random.default_rng(5), clutter=0)
    w = LS._Work(segs, size, pp, None, LS._options({}))
    lab = labels[w.usable]
    phi_true, phi0 = f / w.s, 1.15 * f / w.s
    D0 = np.empty((3, 3))
    for axis in range(3):
        i, j = np.nonzero(lab == axis)[0][:2]
        v = np.cross(w.lines[i], w.lines[j])  # the exact vanishing point (homogeneous, scaled image)
        D0[axis] = LS._normalise(np.array([v[0], v[1], phi0 * v[2]]))
    D, phi, got = LS._refine(D0, phi0, w.lines, w.mid, w.t, w.half, w.L, 1.0, 4, True, (0.25, 5.0), 3)
    np.testing.assert_array_equal(got, lab)
    assert phi == pytest.approx(phi_true, rel=1e-9)
    np.testing.assert_allclose(D @ D.T, np.eye(3), atol=1e-12)
