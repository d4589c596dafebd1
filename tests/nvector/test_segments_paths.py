# SPDX-License-Identifier: GPL-3.0-or-later
"""The detector's fast paths (nvector/segments.py) against plain formulations of the same steps: equal
results, exactly (the bins, the components and their numbering, the medians, the NFA counts)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kanatani_addon.nvector import segments as S

ndimage = pytest.importorskip("scipy.ndimage")
csgraph = pytest.importorskip("scipy.sparse.csgraph")
sparse = pytest.importorskip("scipy.sparse")


@pytest.mark.parametrize("n_bins, n_grids", [(5, 3), (4, 3), (6, 2), (5, 4), (9, 3)])
def test_fine_bins_equal_arctan2_bins(n_bins, n_grids):
    rng = np.random.default_rng(7)
    n = 200_000
    # directions spread over the circle and magnitudes over four decades
    gx = (rng.standard_normal(n) * 10.0 ** rng.uniform(-4, 0, n)).astype(np.float32)
    gy = (rng.standard_normal(n) * 10.0 ** rng.uniform(-4, 0, n)).astype(np.float32)
    # directions on and within 1e-3 bin of every bin boundary
    n_fine = n_bins * n_grids
    k = rng.integers(-n_fine, n_fine, n)
    ang = (k + rng.choice([0.0, 1.0], n) * rng.uniform(-2e-3, 2e-3, n)) * 2 * math.pi / n_fine
    r = 10.0 ** rng.uniform(-3, 0, n)
    bx, by = (r * np.cos(ang)).astype(np.float32), (r * np.sin(ang)).astype(np.float32)
    # the axes and diagonals with signed zeros
    sp = np.array([0.0, -0.0, 1.0, -1.0, 1e-30, -1e-30, 0.5], dtype=np.float32)
    ex, ey = (g.ravel() for g in np.meshgrid(sp, sp))
    gx, gy = np.concatenate([gx, bx, ex]), np.concatenate([gy, by, ey])
    keep = (gx != 0) | (gy != 0)
    gx, gy = gx[keep], gy[keep]
    fast = S._fine_bins(gx, gy, n_bins, n_grids)
    exact = S._fine_bins_exact(gx, gy, n_bins, n_grids)
    assert fast.dtype == exact.dtype == np.int32
    np.testing.assert_array_equal(fast, exact)


def test_components_are_the_graph_components_rooted_at_their_smallest_node():
    rng = np.random.default_rng(3)
    for n, m in ((1, 0), (50, 10), (2000, 1500), (5000, 9000)):
        a = rng.integers(0, n, m).astype(np.int32)
        b = rng.integers(0, n, m).astype(np.int32)
        root = S._components(n, a, b)
        graph = sparse.coo_matrix((np.ones(m), (a, b)), shape=(n, n))
        _, lab = csgraph.connected_components(graph, directed=False)
        smallest = np.full(lab.max() + 1, n)
        np.minimum.at(smallest, lab, np.arange(n))
        np.testing.assert_array_equal(root, smallest[lab])


def _regions_reference(valid, gx, gy, n_grids, region_tol, min_size):
    """Step 3 by scipy's labelling: per grid, per coarse bin, the 8-connected components of min_size
    pixels or more, numbered grid by grid in the order of their first pixel (row-major)."""
    gh, gw = valid.shape
    n_bins = max(2, int(round(math.pi / region_tol)))
    fine = np.full((gh, gw), -1)
    fine[valid] = S._fine_bins_exact(gx[valid], gy[valid], n_bins, n_grids)
    out = []  # per grid: (P,) candidate of each valid pixel, -1 when in none
    n_cand = 0
    for g in range(n_grids):
        coarse = np.where(valid, ((fine + g) // n_grids) % n_bins, -1)
        lab = np.full((gh, gw), -1)
        firsts = []
        for c in range(n_bins):
            lc, count = ndimage.label(coarse == c, structure=np.ones((3, 3)))
            for q in range(1, count + 1):
                where = np.flatnonzero((lc == q).ravel())
                if len(where) >= min_size:
                    firsts.append((where[0], where))
        for i, (_, where) in enumerate(sorted(firsts, key=lambda f: f[0])):
            lab.ravel()[where] = n_cand + i
        n_cand += len(firsts)
        out.append(lab[valid])
    return out, n_cand


@pytest.mark.parametrize("seed", [0, 1])
def test_candidate_regions_equal_the_labelling_of_every_bin(seed):
    rng = np.random.default_rng(seed)
    h, w = 60, 80
    # smooth random directions (regions of many sizes) on a random support with some holes
    yy, xx = np.mgrid[0:h, 0:w]
    phase = rng.uniform(0, 2 * np.pi, 3)
    ang = 2.5 * np.sin(xx / 9.0 + phase[0]) + 2.0 * np.cos(yy / 7.0 + phase[1]) + rng.normal(0, 0.4, (h, w))
    gx = np.cos(ang).astype(np.float32)
    gy = np.sin(ang).astype(np.float32)
    valid = rng.random((h, w)) < 0.8
    valid[0, :] = valid[-1, :] = valid[:, 0] = valid[:, -1] = False
    res = S._candidate_regions(valid, gx, gy, 3, math.radians(36.0), 6)
    pix, pr, pc, node_g, node_pix, label, n_cand = res
    np.testing.assert_array_equal(pix, np.flatnonzero(valid.ravel()))
    ref, n_ref = _regions_reference(valid, gx, gy, 3, math.radians(36.0), 6)
    assert n_cand == n_ref
    assert n_cand >= 10  # (regions of several sizes in every grid)
    for g in range(3):
        got = np.full(len(pix), -1)
        sel = node_g == g
        got[node_pix[sel]] = label[sel]
        np.testing.assert_array_equal(got, ref[g])


def test_positive_float32_median_equals_the_general_one():
    rng = np.random.default_rng(5)
    for count in (1, 7, 300, 40_000):
        group = np.sort(rng.integers(0, count, 20_000))
        # ties and a wide range of magnitudes
        scale = 10.0 ** rng.integers(-6, 4, len(group))
        values = (rng.integers(1, 50, len(group)) * scale).astype(np.float32)
        got = S._group_median_positive32(group, values, count)
        want = S._group_median(group, values.astype(np.float64), count)
        np.testing.assert_array_equal(got, want)


def _rect_log_nfa_reference(rects, gxu, gyu, valid, tau, log_tests, max_samples):
    """LSD's sampling of each rectangle, one sample at a time in its own frame."""
    h, w = valid.shape
    out = np.full(len(rects.cx), -np.inf)
    for r in range(len(rects.cx)):
        ns = int(np.floor(rects.lmax[r] - rects.lmin[r])) + 1
        nt = int(np.floor(rects.wmax[r] - rects.wmin[r])) + 1
        if rects.size[r] == 0 or ns * nt > max_samples:
            continue
        n = k1 = k2 = 0
        for si in range(ns):
            for ti in range(nt):
                s = rects.lmin[r] + si
                t = rects.wmin[r] + ti
                px = rects.cx[r] + s * rects.dx[r] + t * rects.nx[r]
                py = rects.cy[r] + s * rects.dy[r] + t * rects.ny[r]
                col, row = int(np.rint(px - 1.0)), int(np.rint(py - 1.0))
                if not (0 <= col < w and 0 <= row < h):
                    continue
                n += 1
                if valid[row, col]:
                    c = float(gxu[row, col]) * rects.nx[r] + float(gyu[row, col]) * rects.ny[r]
                    k1 += c >= math.cos(tau)
                    k2 += c >= math.cos(0.5 * tau)
        p = tau / math.pi
        b1 = S._log10_binomial_tail(np.array([n]), np.array([k1]), p)[0]
        b2 = S._log10_binomial_tail(np.array([n]), np.array([k2]), 0.5 * p)[0]
        out[r] = -(log_tests + min(b1, b2))
    return out


def test_rect_log_nfa_equals_sampling_one_at_a_time():
    rng = np.random.default_rng(11)
    h, w = 50, 70
    ang = rng.uniform(0, 2 * np.pi, (h, w))
    valid = rng.random((h, w)) < 0.7
    valid[0, :] = valid[-1, :] = valid[:, 0] = valid[:, -1] = False
    gxu = np.where(valid, np.cos(ang), 0).astype(np.float32)
    gyu = np.where(valid, np.sin(ang), 0).astype(np.float32)
    # an aligned band, so that some rectangles are meaningful
    gxu[20:24, 5:60], gyu[20:24, 5:60] = 0.0, 1.0
    valid[20:24, 5:60] = True
    R = 40
    theta = rng.uniform(0, np.pi, R)
    dx, dy = np.cos(theta), np.sin(theta)
    flip = rng.random(R) < 0.5
    nx, ny = np.where(flip, dy, -dy), np.where(flip, -dx, dx)
    lmin = -rng.uniform(0, 30, R)
    wmin = -rng.uniform(0, 4, R)
    rects = S._Rects(
        cx=rng.uniform(-5, w + 5, R),  # some rectangles reach outside the grid
        cy=rng.uniform(-5, h + 5, R),
        dx=dx,
        dy=dy,
        nx=nx,
        ny=ny,
        lmin=lmin,
        lmax=lmin + rng.uniform(0, 40, R),
        wmin=wmin,
        wmax=wmin + rng.uniform(0, 6, R),
        size=rng.integers(0, 3, R) * 10,  # some empty
    )
    rects.cx[:4], rects.cy[:4], rects.dx[:4], rects.dy[:4] = 30.0, 22.0, 1.0, 0.0
    rects.nx[:4], rects.ny[:4], rects.size[:4] = 0.0, 1.0, 50
    tau = math.radians(22.5)
    got = S._rect_log_nfa(rects, gxu, gyu, valid, tau, 10.0, 300)
    want = _rect_log_nfa_reference(rects, gxu, gyu, valid, tau, 10.0, 300)
    np.testing.assert_array_equal(got, want)
    assert np.any(got > 0) and np.any(np.isinf(got))


@pytest.mark.parametrize("kind", ["spread", "ties", "close", "magnitudes"])
def test_nonnegative_median_equals_the_general_one(kind):
    rng = np.random.default_rng(13)
    for count, n, ordered in ((1, 1, True), (9, 200, False), (700, 30_000, True), (2000, 5000, False)):
        group = rng.integers(0, count, n)
        if ordered:
            group = np.sort(group)
        if kind == "spread":
            values = np.abs(rng.standard_normal(n))
        elif kind == "ties":  # exact ties and zeros
            values = rng.integers(0, 5, n) * 0.25
        elif kind == "close":  # values that share their top 32 bits, ordered by the low ones
            values = 1.0 + rng.integers(0, 3, n) * 1e-12
        else:
            values = np.abs(rng.standard_normal(n)) * 10.0 ** rng.integers(-300, 300, n)
        got = S._group_median_nonneg(group, values, count)
        np.testing.assert_array_equal(got, S._group_median(group, values, count))
