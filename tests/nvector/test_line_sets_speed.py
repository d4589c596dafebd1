# SPDX-License-Identifier: GPL-3.0-or-later
"""The batched forms of nvector/line_sets.py's steps 2-6 give exactly (bit for bit) what the plain forms
they replace give: _refine_many against _refine frame by frame, _top_scores against _score, _group_lines
against one sort and product per line, _merge_collinear against the test of all pairs, _longest_first
against np.sum, _nearest_rotations against _nearest_rotation, and lens_from_sets' per-line values of an
array of x against each x alone."""

import math

import numpy as np
from test_line_sets import _scene

from kanatani_addon.nvector import lens_from_sets as LF
from kanatani_addon.nvector import line_sets as LS
from kanatani_addon.nvector import set_evidence as SE


def _work(seed=11, clutter=40):
    segs, labels, R, f, pp, size = _scene(np.random.default_rng(seed), clutter=clutter)
    return LS._Work(segs, size, pp, None, LS._options({})), segs


def _scoring(w):
    ns = int(w.opt["score_segments"])
    return (w.mid[:ns], w.t[:ns], w.half[:ns], w.L[:ns], float(w.opt["inlier_px"]))


def test_refine_many_is_refine_frame_by_frame():
    """The candidates' rounds of step 4 together: every frame, phi and score as _refine gives it alone
    (its score_of the score without the prior, as cluster() passes it), with phi fitted and given."""
    w, _ = _work()
    scoring = _scoring(w)
    geometry = (w.lines, w.mid, w.t, w.half, w.L, float(w.opt["inlier_px"]))

    def score_of(D, phi):
        return float(LS._score(D[None], np.array([phi]), *scoring)[0])

    for fit_phi in (True, False):
        D, phi = LS._hypotheses(w.lines, w.L / w.L.sum(), None, (0.25, 5.0), 60, np.random.default_rng(3))
        raw = LS._score(D, phi, *scoring)
        for rounds in (2, 4):
            Ds, phis, scores = LS._refine_many(
                D, phi, raw, *geometry, rounds, fit_phi, (0.25, 5.0), 3, scoring
            )
            for q in range(len(D)):
                Dq, pq, _, sq = LS._refine(
                    D[q], float(phi[q]), *geometry, rounds, fit_phi, (0.25, 5.0), 3, score_of, want_score=True
                )
                np.testing.assert_array_equal(Ds[q], Dq)
                assert phis[q] == pq and scores[q] == sq


def test_top_scores_keep_the_best_exactly():
    """_top_scores: the k best frames by score * prior are scored exactly as _score scores them, so the k
    best and their order are those of the full scores; every frame left out is below the k-th."""
    w, _ = _work(seed=5, clutter=80)
    scoring = _scoring(w)
    prior = LS._focal_prior(None, math.log(3.0))
    D, phi = LS._hypotheses(w.lines, w.L / w.L.sum(), None, (0.25, 5.0), 400, np.random.default_rng(1))
    full = LS._score(D, phi, *scoring)
    for k in (1, 10, 30):
        raw = LS._top_scores(D, phi, scoring, prior, k)
        kept = np.isfinite(raw)
        np.testing.assert_array_equal(raw[kept], full[kept])
        assert np.all(np.isneginf(raw[~kept]))
        score_full = full * prior(phi)
        score = raw * prior(phi)
        score[~kept] = -np.inf
        top = np.argsort(-score_full, kind="stable")[:k]
        np.testing.assert_array_equal(np.argsort(-score, kind="stable")[:k], top)
        assert (~kept).any()  # the bound leaves samples out (this scene: about a third at k = 10)
    # chunks: each frame's score depends on its own row only
    np.testing.assert_array_equal(LS._score(D, phi, *scoring, chunk=7), full)
    np.testing.assert_array_equal(LS._score(D[5:6], phi[5:6], *scoring), full[5:6])


def _lines_reference(src, E, usable, groups, name, k):
    """Step 5's lines one by one, as line_sets did before _group_lines."""
    pts = [np.concatenate([np.asarray(src[usable[i]], dtype=float) for i in g]) for g in groups]
    cen, dirs, _, _ = LS._fit_many(pts)
    if name == "z":
        flip = dirs[:, 1] >= 0
    else:
        flip = np.where(np.abs(dirs[:, 0]) > 1e-12, dirs[:, 0] <= 0, dirs[:, 1] >= 0)
    dirs[flip] *= -1.0
    out = []
    for g, P, c, u in zip(groups, pts, cen, dirs, strict=True):
        P = P[np.argsort((P - c) @ u, kind="stable")]
        if len(P) > k:
            P = P[LS._spread_indices(len(P), k)]
        sproj = (E[g].reshape(-1, 2) - c) @ u
        out.append((P, np.concatenate((c + sproj.min() * u, c + sproj.max() * u))))
    return out


def test_group_lines_are_the_lines_one_by_one():
    """_group_lines: the points (order, spread) and endpoints of each line exactly as sorted and
    projected line by line, for lines of one to four segments, of fewer and more points than k, with
    duplicated points (ties, sorted by the per-line product) and both naming rules."""
    rng = np.random.default_rng(7)
    src, ends = [], []
    for _ in range(60):
        a = rng.uniform(0, 640, 2)
        d = rng.normal(size=2)
        d /= np.linalg.norm(d)
        n = int(rng.integers(3, 60))
        s = np.sort(rng.uniform(0, 200, n))
        P = a + s[:, None] * d + rng.normal(scale=0.3, size=(n, 2))
        if rng.random() < 0.2:
            P = np.concatenate([P, P[:3]])  # duplicated points: tied positions along the line
        src.append(P)
        ends.append([P[0], P[-1]])
    E = np.array(ends)
    usable = np.arange(len(src))
    perm = rng.permutation(len(src))
    groups, at = [], 0
    while at < len(perm):
        m = int(rng.integers(1, 5))
        groups.append(perm[at : at + m])
        at += m
    for name in ("x", "z"):
        for k in (2, 5, 16, 100):
            got = LS._group_lines(src, E, usable, groups, name, k)
            want = _lines_reference(src, E, usable, groups, name, k)
            assert len(got) == len(want)
            for (P, e), (P0, e0) in zip(got, want, strict=True):
                assert P.shape == P0.shape and e.shape == e0.shape
                np.testing.assert_array_equal(P, P0)
                np.testing.assert_array_equal(e, e0)


def _merge_reference(ends, tol_px, tol_deg):
    """Step 5's merge with every pair tested ((n, n, 2) einsums), as line_sets did before."""
    n = len(ends)
    d = ends[:, 1] - ends[:, 0]
    t = d / np.linalg.norm(d, axis=1)[:, None]
    nu = np.column_stack((-t[:, 1], t[:, 0]))
    c = ends.mean(axis=1)
    rel = ends[None, :, :, :] - c[:, None, None, :]
    off = np.abs(np.einsum("ijkc,ic->ijk", rel, nu))
    dist = np.maximum(off[:, :, 0], off[:, :, 1])
    cos = np.abs(t @ t.T)
    s = np.einsum("jkc,ic->ijk", ends, t)
    lo, hi = np.minimum(s[:, :, 0], s[:, :, 1]), np.maximum(s[:, :, 0], s[:, :, 1])
    overlap = np.minimum(hi, hi.diagonal()[:, None]) - np.maximum(lo, lo.diagonal()[:, None])
    close = (dist < tol_px) & (dist.T < tol_px) & (cos > math.cos(math.radians(tol_deg))) & (overlap < 2.0)
    parent = list(range(n))

    def find(a):
        while parent[a] != a:
            a = parent[a]
        return a

    for i, j in zip(*np.nonzero(np.triu(close, 1)), strict=True):
        ri, rj = find(i), find(j)
        if ri != rj:
            parent[max(ri, rj)] = min(ri, rj)
    roots = np.array([find(i) for i in range(n)])
    order = np.argsort(roots, kind="stable")
    _, counts = np.unique(roots[order], return_counts=True)
    return np.split(order, np.cumsum(counts)[:-1])


def test_merge_collinear_is_the_test_of_all_pairs():
    """_merge_collinear: the groups of the test of all pairs, on sets of broken edges (fragments along
    one line, some overlapping, some nearly parallel neighbours) and of lines towards one point."""
    rng = np.random.default_rng(2)
    for trial in range(30):
        ends = []
        for _ in range(int(rng.integers(2, 25))):
            a = rng.uniform(0, 640, 2)
            d = np.array([1.0, rng.normal(scale=0.3)])
            d /= np.linalg.norm(d)
            x = 0.0
            for _ in range(int(rng.integers(1, 4))):  # fragments of one edge, gaps or overlaps
                L = rng.uniform(10, 80)
                jitter = rng.normal(scale=0.4, size=(2, 2)) if trial % 2 else 0.0
                ends.append(np.array([a + x * d, a + (x + L) * d]) + jitter)
                x += L + rng.uniform(-3.0, 10.0)
        ends = np.array(ends)
        for tol in (0.5, 1.0, 3.0):
            got = LS._merge_collinear(None, ends, tol, 1.0)
            want = _merge_reference(ends, tol, 1.0)
            assert len(got) == len(want)
            for g, g0 in zip(got, want, strict=True):
                np.testing.assert_array_equal(g, g0)


def test_longest_first_is_the_sort_by_summed_length():
    """_longest_first: the stable order of groups.sort(key=-L[g].sum()), with exactly tied sums too."""
    rng = np.random.default_rng(4)
    L = rng.uniform(10, 300, 200)
    L[10:20] = 50.0  # equal lengths: tied sums of single segments and of pairs
    for _ in range(20):
        perm = rng.permutation(200)
        groups, at = [], 0
        while at < 200:
            m = int(rng.integers(1, 4))
            groups.append(perm[at : at + m])
            at += m
        groups += [np.array([10]), np.array([11, 12]), np.array([13]), np.array([14, 15])]
        want = sorted(groups, key=lambda g: -float(L[g].sum()))
        got = LS._longest_first(groups, L)
        assert [g.tolist() for g in got] == [g.tolist() for g in want]


def test_nearest_rotations_are_nearest_rotation():
    rng = np.random.default_rng(8)
    D = rng.normal(size=(20, 3, 3))
    W = np.abs(rng.normal(size=(20, 3)))
    W[3] = [0.0, 1.0, 2.0]
    R = LS._nearest_rotations(D, W)
    for q in range(20):
        np.testing.assert_array_equal(R[q], LS._nearest_rotation(D[q], W[q]))


def test_concurrency_of_an_array_of_x_is_each_x_alone():
    """lens_from_sets: the per-line values of an array of x are, row by row, those of each x alone."""
    rng = np.random.default_rng(6)
    sets = []
    for v in ([900.0, 250.0], [-400.0, 260.0], [320.0, 5000.0]):
        lines = []
        for _ in range(8):
            a = rng.uniform(0, 640, 2)
            d = (np.array(v) - a) / np.linalg.norm(np.array(v) - a)
            s = np.linspace(0.0, rng.uniform(40, 200), 30)
            lines.append(a + s[:, None] * d + rng.normal(scale=0.3, size=(30, 2)))
        sets.append(lines)
    F = LF._concurrency(sets, np.array([320.0, 240.0]), 640.0, 2.0)
    xs = np.linspace(-0.3, 0.3, 7)
    rows = F(xs)
    for x, row in zip(xs, rows, strict=True):
        np.testing.assert_array_equal(row, F(float(x)))


def test_consistent_lines_many_is_each_set_alone():
    """set_evidence.consistent_lines_many: each set's kept lines exactly those of consistent_lines on the
    set alone, for sets with clutter (lines that miss the vanishing point, curved point sets) and a set too
    small to judge."""
    rng = np.random.default_rng(9)
    sets = []
    for v, n_lines in (([900.0, 250.0], 14), ([-400.0, 260.0], 9), ([320.0, 5000.0], 20), ([0.0, 0.0], 2)):
        lines = []
        for q in range(n_lines):
            a = rng.uniform(0, 640, 2)
            target = np.array(v) + (rng.normal(scale=80.0, size=2) if q % 4 == 3 else 0.0)  # clutter
            d = (target - a) / np.linalg.norm(target - a)
            s = np.linspace(0.0, rng.uniform(20, 200), int(rng.integers(8, 40)))
            P = a + s[:, None] * d + rng.normal(scale=0.3, size=(len(s), 2))
            if q % 5 == 2:
                P = P + np.c_[-d[1], d[0]] * (0.002 * (s - s.mean()) ** 2)[:, None]  # bowed
            lines.append(P)
        sets.append(lines)
    for min_keep in (2, 3):
        many = SE.consistent_lines_many(sets, (320.0, 240.0), 640.0, min_keep=min_keep)
        for lines, keep in zip(sets, many, strict=True):
            np.testing.assert_array_equal(keep, SE.consistent_lines(lines, (320.0, 240.0), 640.0, min_keep))
        assert not all(k.all() for k in many)  # the clutter is judged (some lines dropped)
