# SPDX-License-Identifier: GPL-3.0-or-later
"""Chains of collinear segments (segment_chains.py), the per-line evidence test of a set (set_evidence.py),
and the detection on a bundled chessboard photo."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from kanatani_addon.nvector.segment_chains import chain_segments
from kanatani_addon.nvector.segments import Segments
from kanatani_addon.nvector.set_evidence import consistent_lines

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _pieces(p0, u, spans, polarities, offsets=None, spacing=1.0):
    """Segments on the line p0 + s u: one piece per (s0, s1) span, its edge points every `spacing` px,
    moved by offsets[k] along the normal (-u_y, u_x); polarity +1 / -1 per piece (bright side along the
    normal / against it)."""
    u = np.asarray(u, float) / np.linalg.norm(u)
    nrm = np.array([-u[1], u[0]])
    p0 = np.asarray(p0, float)
    offsets = np.zeros(len(spans)) if offsets is None else np.asarray(offsets, float)
    ends, pts, lines, pol = [], [], [], []
    for (s0, s1), o, p in zip(spans, offsets, polarities, strict=True):
        s = np.arange(s0, s1 + 1e-9, spacing)
        P = p0 + s[:, None] * u + o * nrm
        ends.append([P[0], P[-1]])
        pts.append(P)
        lines.append([nrm[0], nrm[1], -(nrm @ (p0 + o * nrm))])
        pol.append(p)
    n = len(spans)
    return Segments(
        endpoints=np.array(ends),
        points=pts,
        log_nfa=np.arange(n, 0, -1, dtype=float),
        polarity=np.array(pol, dtype=np.int8),
        lines=np.array(lines),
        rms_px=np.zeros(n),
        scale=1,
        image_size=(640, 480),
    )


def _concat(a, b):
    return Segments(
        endpoints=np.concatenate([a.endpoints, b.endpoints]),
        points=a.points + b.points,
        log_nfa=np.concatenate([a.log_nfa, b.log_nfa]),
        polarity=np.concatenate([a.polarity, b.polarity]),
        lines=np.concatenate([a.lines, b.lines]),
        rms_px=np.concatenate([a.rms_px, b.rms_px]),
        scale=1,
        image_size=(640, 480),
    )


U = (math.cos(0.3), math.sin(0.3))
P0 = (40.0, 60.0)


def test_alternating_polarity_pieces_become_one_line():
    """Ten 30 px pieces of a chessboard row, polarity flipping at every corner, 2 px gaps: one chain,
    exactly on the line, spanning all pieces."""
    spans = [(34.0 * k, 34.0 * k + 32.0) for k in range(10)]
    segs = _pieces(P0, U, spans, [1, -1] * 5)
    out = chain_segments(segs)
    assert len(out) == 1
    a, b, c = out.lines[0]
    P = out.points[0]
    assert len(P) == sum(len(p) for p in segs.points)
    assert np.max(np.abs(P @ np.array([a, b]) + c)) < 1e-9
    assert abs(abs(a * U[1] - b * U[0]) - 1.0) < 1e-12  # the normal of the true line
    assert out.polarity[0] == 0  # the polarity flips along the chain
    assert np.linalg.norm(out.endpoints[0, 1] - out.endpoints[0, 0]) == pytest.approx(
        34.0 * 9 + 32.0, abs=1e-9
    )
    assert out.stats["chained"] == 1 and out.stats["chain_joins"] == 9


def test_polarity_bias_is_removed():
    """The pieces of one polarity lie 0.6 px to one side, the others 0.6 px to the other (a blurred,
    gamma-encoded step is located towards one side): the chain is the midline, its points on it."""
    spans = [(34.0 * k, 34.0 * k + 32.0) for k in range(6)]
    segs = _pieces(P0, U, spans, [1, -1] * 3, offsets=[0.6, -0.6] * 3)
    out = chain_segments(segs)
    assert len(out) == 1
    a, b, c = out.lines[0]
    nrm = np.array([-U[1], U[0]])
    # the chain's line is the true line (offset 0), and every point lies on it
    assert abs(abs(np.array([a, b]) @ nrm) - 1.0) < 1e-12
    assert abs(np.array([a, b]) @ np.array(P0) + c) < 1e-9
    assert np.max(np.abs(out.points[0] @ np.array([a, b]) + c)) < 1e-9
    assert out.rms_px[0] < 1e-9


def test_offset_and_crossing_pieces_stay_apart():
    """Pieces 3 px apart across the line (two edges of a thin stripe, or two neighbouring lines), or
    turned by 5 degrees, are not joined."""
    a = _pieces(P0, U, [(0.0, 40.0)], [1])
    b = _pieces((P0[0] - 3.0 * U[1], P0[1] + 3.0 * U[0]), U, [(42.0, 82.0)], [-1])
    assert len(chain_segments(_concat(a, b))) == 2
    t = 0.3 + math.radians(5.0)
    c = _pieces(np.array(P0) + 42.0 * np.array(U), (math.cos(t), math.sin(t)), [(0.0, 40.0)], [1])
    assert len(chain_segments(_concat(a, c))) == 2


def test_wide_gap_needs_the_edge_in_the_image():
    """Two pieces 30 px apart: without an image they stay apart; with an image whose step edge continues
    through the gap they join; with a plain gap (the edge interrupted) they stay apart."""
    h, w = 120, 200
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    # a horizontal step at y = 60.0 (exact area coverage), bright below
    step = np.clip(yy - 59.5, 0.0, 1.0).astype(np.float32) * 0.6 + 0.2
    segs = _pieces((20.0, 60.0), (1.0, 0.0), [(0.0, 50.0), (80.0, 130.0)], [1, 1])
    # the bright side is +y: the normal (-u_y, u_x) = (0, 1)
    assert len(chain_segments(segs)) == 2
    assert len(chain_segments(segs, step)) == 1
    broken = step.copy()
    broken[:, 75:95] = 0.5  # the edge interrupted in the middle of the gap
    assert len(chain_segments(segs, broken)) == 2


def test_a_bowed_line_is_not_one_chain():
    """Pieces along a circular arc (sagitta 3 px over 300 px, a lens's bow): each pair fits, the whole
    does not; the walk breaks the chain where the line would pass more than a pixel from a piece."""
    R = 300.0**2 / (8 * 3.0)
    segs_list = []
    for k in range(10):
        s0, s1 = 30.0 * k, 30.0 * k + 28.0
        s = np.arange(s0, s1 + 1e-9, 1.0) - 150.0
        P = np.c_[s + 200.0, 100.0 + (R - np.sqrt(R * R - s * s))]
        segs_list.append(P)
    ends = np.array([[P[0], P[-1]] for P in segs_list])
    lines = []
    for P in segs_list:
        d = (P[-1] - P[0]) / np.linalg.norm(P[-1] - P[0])
        nrm = np.array([-d[1], d[0]])
        lines.append([nrm[0], nrm[1], -(nrm @ P.mean(axis=0))])
    segs = Segments(
        endpoints=ends,
        points=segs_list,
        log_nfa=np.ones(10),
        polarity=np.ones(10, dtype=np.int8),
        lines=np.array(lines),
        rms_px=np.full(10, 0.01),
        scale=1,
        image_size=(640, 480),
    )
    out = chain_segments(segs)
    assert 1 < len(out) < 10
    for P, (a, b, c) in zip(out.points, out.lines, strict=True):
        assert np.max(np.abs(P @ np.array([a, b]) + c)) < 1.0 + 1e-9


def test_evidence_test_keeps_exact_lines_and_drops_a_turned_short_one():
    """Noise-free lines through one vanishing point are all kept; a short segment turned by 2 degrees
    (within a pixel at its ends, so the clustering accepts it) is dropped."""
    vp = np.array([900.0, -300.0])
    lines = []
    for k in range(8):
        a = np.array([100.0 + 30.0 * k, 400.0 - 10.0 * k])
        d = (vp - a) / np.linalg.norm(vp - a)
        lines.append(a + np.arange(0.0, 250.0, 1.0)[:, None] * d)
    b = np.array([300.0, 300.0])
    d = (vp - b) / np.linalg.norm(vp - b)
    t = math.radians(2.0)
    d2 = np.array([d[0] * math.cos(t) - d[1] * math.sin(t), d[0] * math.sin(t) + d[1] * math.cos(t)])
    short = b + np.arange(0.0, 25.0, 1.0)[:, None] * d2
    keep = consistent_lines([*lines, short], (320.0, 240.0), 640.0)
    assert keep.tolist() == [True] * 8 + [False]
    assert consistent_lines(lines, (320.0, 240.0), 640.0).all()


def _chessboard(name):
    base = os.path.join(ROOT, "samples", "opencv_chessboard")
    png, marked_path = os.path.join(base, name + ".png"), os.path.join(base, name + ".problem.json")
    if not (os.path.exists(png) and os.path.exists(marked_path)):
        pytest.skip(f"samples/opencv_chessboard/{name} is not present")
    from kanatani_addon.io.png import read_png_gray

    with open(marked_path) as fh:
        return read_png_gray(png), json.load(fh)


def test_chessboard_sample_lines_are_the_board():
    """The main real sample (OpenCV's left11, 640 x 480): two sets, most of their lines long chains
    across the board, f close to the hand-marked problem's (bench/DETECT.md has all 13 photos)."""
    from kanatani_addon.nvector import detect_line_sets, solve_problem

    gray, marked = _chessboard("left11")
    f_marked = solve_problem(marked)["focal_px"]
    prob = detect_line_sets(gray, principal_point=marked["principal_point"])
    f = solve_problem(prob)["focal_px"]
    assert abs(f / f_marked - 1.0) < 0.02
    assert len(prob["lines"]) == 2
    for lines in prob["lines"].values():
        ends = np.array([ln["endpoints"] for ln in lines])
        lengths = np.hypot(ends[:, 2] - ends[:, 0], ends[:, 3] - ends[:, 1])
        assert np.sum(lengths > 150.0) >= 6
        assert np.sum(lengths > 150.0) >= 0.6 * len(lengths)


@pytest.mark.slow
def test_chessboard_samples_focal_length():
    """All 13 OpenCV chessboard photos: two sets each; f of the detection against the hand-marked f, the
    median within 1%; and against OpenCV's calibration of the camera (the truth files), none more than 4%
    off. The hand-marked f of a single photo is not the bound: left07's is itself 6.4% below OpenCV's
    (a weakly determined photo, bench/SAMPLES_DIAGNOSIS.md), while its detection is within 1% of it."""
    from kanatani_addon.nvector import detect_line_sets, solve_problem

    rel, rel_truth = [], []
    for k in (1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 12, 13, 14):
        gray, marked = _chessboard(f"left{k:02d}")
        with open(os.path.join(ROOT, "samples", "opencv_chessboard", f"left{k:02d}.truth.json")) as fh:
            f_truth = json.load(fh)["focal_px"]
        prob = detect_line_sets(gray, principal_point=marked["principal_point"])
        assert len(prob["lines"]) == 2
        f = solve_problem(prob)["focal_px"]
        rel.append(f / solve_problem(marked)["focal_px"] - 1.0)
        rel_truth.append(f / f_truth - 1.0)
    assert np.median(np.abs(rel)) < 0.01
    assert np.max(np.abs(rel_truth)) < 0.04


def _render_chessboard(seed, clutter=150, W=640, H=480, ss=3):
    """A 10 x 7-square chessboard (squares of 1, white margin) seen by a pinhole camera of known f and the
    principal point at the centre, on a background of 12 large and `clutter` small rectangles (half of
    the small ones turned within a few degrees of the board's rows or columns, the short edges of a
    keyboard or a striped shirt). 3 x 3 supersampling, a 0.7 px blur, noise 0.01. Returns (image, f)."""
    rng = np.random.default_rng(seed)
    f = rng.uniform(450, 900)

    def rot(axis, a):
        c, s = math.cos(a), math.sin(a)
        i, j = [(1, 2), (0, 2), (0, 1)][axis]
        m = np.eye(3)
        m[i, i] = m[j, j] = c
        m[i, j], m[j, i] = -s, s
        return m

    R = rot(2, rng.uniform(-0.4, 0.4)) @ rot(0, rng.uniform(-0.8, 0.8)) @ rot(1, rng.uniform(-0.8, 0.8))
    t = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), f * 12.0 / (0.75 * W)])
    ys, xs = np.mgrid[0 : H * ss, 0 : W * ss]
    u, v = (xs + 0.5) / ss, (ys + 0.5) / ss
    d = np.stack([(u - W / 2) / f, (v - H / 2) / f, np.ones_like(u)], axis=-1)
    lam = (R[:, 2] @ t) / (d @ R[:, 2])
    P = d * lam[..., None] - t
    a, b = P @ R[:, 0], P @ R[:, 1]
    img = (0.35 + 0.2 * (u / W) - 0.1 * (v / H)).astype(np.float32)
    for k in range(12 + clutter):
        cx, cy = rng.uniform(0, W), rng.uniform(0, H)
        if k < 12:
            w_, h_ = rng.uniform(20, 200), rng.uniform(5, 80)
            th = rng.uniform(-0.3, 0.3) + (math.pi / 2 if rng.random() < 0.5 else 0.0)
        else:
            w_, h_ = rng.uniform(8, 40), rng.uniform(3, 12)
            if rng.random() < 0.5:
                th = (
                    math.atan2(R[1, 0], R[0, 0])
                    + rng.normal(0, 0.05)
                    + (math.pi / 2 if rng.random() < 0.5 else 0)
                )
            else:
                th = rng.uniform(0, math.pi)
        # only the rectangle's bounding box is visited (supersampled pixels)
        r = 0.5 * math.hypot(w_, h_)
        i0, i1 = max(int((cy - r) * ss), 0), min(int((cy + r) * ss) + 1, H * ss)
        j0, j1 = max(int((cx - r) * ss), 0), min(int((cx + r) * ss) + 1, W * ss)
        uu, vv = u[i0:i1, j0:j1], v[i0:i1, j0:j1]
        du = (uu - cx) * math.cos(th) + (vv - cy) * math.sin(th)
        dv = -(uu - cx) * math.sin(th) + (vv - cy) * math.cos(th)
        img[i0:i1, j0:j1][(np.abs(du) < w_ / 2) & (np.abs(dv) < h_ / 2)] = rng.uniform(0.1, 0.9)
    board = (lam > 0) & (np.abs(a) < 5.8) & (np.abs(b) < 4.3)
    black = (np.abs(a) < 5) & (np.abs(b) < 3.5) & ((np.floor(a + 5) + np.floor(b + 3.5)) % 2 == 0)
    img[board] = 0.85
    img[board & black] = 0.08
    img = img.reshape(H, ss, W, ss).mean(axis=(1, 3))
    g = np.exp(-0.5 * (np.arange(-3, 4) / 0.7) ** 2)
    g /= g.sum()
    pad = np.pad(img, 3, mode="edge")
    img = sum(g[i] * pad[:, i : i + W] for i in range(7))
    img = sum(g[i] * img[i : i + H] for i in range(7))
    return np.clip(img + rng.normal(0, 0.01, img.shape), 0, 1).astype(np.float32), f


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rendered_chessboard_among_short_clutter(seed):
    """A rendered chessboard among many short edges nearly parallel to its rows and columns: the chains
    and the evidence test give f within 0.5% (without them these three are 0.7%, 1.1% and 3.5% off, and
    the median of 16 such scenes is 10%)."""
    from kanatani_addon.nvector import detect_line_sets, solve_problem

    img, f = _render_chessboard(seed)
    prob = detect_line_sets(img, principal_point=[320.0, 240.0])
    assert abs(solve_problem(prob)["focal_px"] / f - 1.0) < 0.005


def test_chessboard_left07_clutter_set_and_its_lens_are_dropped():
    """left07: eight clutter segments fit a third direction; the full solve's outlier test keeps two of
    their lines, which alone would fix f to 2 px, 7% off. choose() drops the set, the lens they helped to
    fit (a pincushion one) is fitted again without them, and f lands within 2% of OpenCV's calibration."""
    from kanatani_addon.nvector import detect_line_sets, solve_problem

    gray, marked = _chessboard("left07")
    with open(os.path.join(ROOT, "samples", "opencv_chessboard", "left07.truth.json")) as fh:
        f_truth = json.load(fh)["focal_px"]
    prob = detect_line_sets(gray, principal_point=marked["principal_point"])
    assert sorted(prob["lines"]) == ["x", "z"]
    k1 = prob["detection"]["lens_k1"]
    assert k1 is None or k1 < 0.0  # not the clutter's pincushion
    assert abs(solve_problem(prob)["focal_px"] / f_truth - 1.0) < 0.02
