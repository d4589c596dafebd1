# SPDX-License-Identifier: GPL-3.0-or-later
"""The faster paths of segment_chains.py give the values of the plain forms they replace: _fit2_one against
the vectorised _fit2, and _gap_support's per-gap stations against the (pairs, GAP_STATIONS) table."""

from __future__ import annotations

import math

import numpy as np

from kanatani_addon.nvector import segment_chains as sc


def _moments(q):
    return (
        np.float64(len(q)),
        q.sum(axis=0),
        np.array([(q[:, 0] ** 2).sum(), (q[:, 0] * q[:, 1]).sum(), (q[:, 1] ** 2).sum()]),
    )


def test_fit2_one_is_fit2_bit_for_bit():
    rng = np.random.default_rng(5)
    for k in range(3000):
        ang = rng.uniform(0.0, math.pi)
        rot = np.array([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]])
        a = (rng.normal(size=(int(rng.integers(2, 60)), 2)) * [40.0, 0.7]) @ rot.T + rng.uniform(0, 640, 2)
        # cloud B: a shifted part of A, or empty (n = 0: one cloud)
        b = a[: int(rng.integers(1, len(a) + 1))] + rng.normal(size=2) if k % 3 else a[:0]
        ref = sc._fit2(*_moments(a), *_moments(b))
        got = sc._fit2_one(*_moments(a), *_moments(b))
        for r, g in zip(ref, got, strict=True):
            assert np.asarray(r, dtype=np.float64).tobytes() == np.asarray(g, dtype=np.float64).tobytes()


def _gap_support_table(img, E, t, i, j, c, v, sigma, edge_fraction):
    """_gap_support as it was: every pair's GAP_STATIONS stations, the unused ones masked."""
    proj0 = np.einsum("pk,pk->p", c, v)
    s_i = np.einsum("pek,pk->pe", E[i], v) - proj0[:, None]
    s_j = np.einsum("pek,pk->pe", E[j], v) - proj0[:, None]
    first = s_i.mean(1) < s_j.mean(1)
    lo = np.where(first, s_i.max(1), s_j.max(1))
    hi = np.where(first, s_j.min(1), s_i.min(1))
    m = np.clip(np.ceil(hi - lo).astype(np.int64), 1, sc.GAP_STATIONS)
    frac = (np.arange(sc.GAP_STATIONS)[None, :] + 0.5) / m[:, None]
    s = lo[:, None] + frac * (hi - lo)[:, None]
    valid_st = np.arange(sc.GAP_STATIONS)[None, :] < m[:, None]
    px = (c[:, 0:1] + s * v[:, 0:1]).astype(np.float32)
    py = (c[:, 1:2] + s * v[:, 1:2]).astype(np.float32)
    nx = np.broadcast_to(-v[:, 1:2], px.shape).astype(np.float32)
    ny = np.broadcast_to(v[:, 0:1], px.shape).astype(np.float32)
    resp, aligned = sc._edge_response(img, px, py, nx, ny, sigma)
    # the pieces' reference response is shared: this test is about the gap's stations
    need = sc._edge_need(img, E, t, i, j, sigma, edge_fraction)
    edge = valid_st & aligned & (resp >= need[:, None])
    return edge.sum(axis=1) / m


def test_gap_support_stations_as_the_table():
    rng = np.random.default_rng(11)
    h, w = 120, 160
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    # a few straight steps and noise: edges in some gaps, none in others
    img = 0.2 + 0.5 * (xx * 0.3 + yy > 60) + 0.2 * (xx - 0.8 * yy > 40) + rng.normal(0, 0.03, (h, w))
    img = img.astype(np.float32)
    n_seg = 40
    p0 = rng.uniform([10, 10], [w - 10, h - 10], (n_seg, 2))
    ang = rng.uniform(0, math.pi, n_seg)
    d = np.stack([np.cos(ang), np.sin(ang)], axis=1) * rng.uniform(5, 30, n_seg)[:, None]
    E = np.stack([p0, p0 + d], axis=1)
    t = d / np.linalg.norm(d, axis=1)[:, None]
    i = rng.integers(0, n_seg, 60)
    j = (i + rng.integers(1, n_seg, 60)) % n_seg
    # joint lines through the midpoints of the pairs' facing ends, along the first piece
    c = 0.5 * (E[i, 1] + E[j, 0])
    v = t[i]
    for sigma in (1.0, math.sqrt(2.0)):
        ref = _gap_support_table(img, E, t, i, j, c, v, sigma, sc.EDGE_FRACTION)
        got = sc._gap_support(img, E, t, i, j, c, v, sigma, sc.EDGE_FRACTION)
        assert got.dtype == ref.dtype and got.tobytes() == ref.tobytes()
        assert np.any(got > 0) and np.any(got < 1)  # the case is not trivial
