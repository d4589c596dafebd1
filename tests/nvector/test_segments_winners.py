# SPDX-License-Identifier: GPL-3.0-or-later
"""Step 6 of the detector (segments._winners) against the plain argmax over a (grids, pixels) table of
scores: the same winning memberships, exactly (ties to the first grid, none where every score is -inf)."""

from __future__ import annotations

import numpy as np
import pytest

from kanatani_addon.nvector import segments as S


def _winners_table(node_g, node_pix, node_score, n_grids, npix):
    score = np.full((n_grids, npix), -np.inf)
    score[node_g, node_pix] = node_score
    best_grid = np.argmax(score, axis=0)
    finite = np.isfinite(score.max(axis=0))
    return (best_grid[node_pix] == node_g) & finite[node_pix]


@pytest.mark.parametrize("n_grids", [1, 2, 3, 4])
def test_winners_equal_the_argmax_over_the_grids(n_grids):
    rng = np.random.default_rng(n_grids)
    npix = 5000
    node_g, node_pix, node_score = [], [], []
    for g in range(n_grids):
        # each grid holds some of the pixels (in pixel order), with scores of few values (many ties) and
        # some -inf
        p = np.flatnonzero(rng.random(npix) < 0.7)
        sc = rng.integers(-3, 4, len(p)).astype(np.float64)
        sc[rng.random(len(p)) < 0.1] = -np.inf
        node_g.append(np.full(len(p), g, dtype=np.int8))
        node_pix.append(p)
        node_score.append(sc)
    node_g, node_pix, node_score = (np.concatenate(x) for x in (node_g, node_pix, node_score))
    got = S._winners(node_g, node_pix, node_score, n_grids, npix)
    ref = _winners_table(node_g, node_pix, node_score, n_grids, npix)
    assert got.dtype == bool and np.array_equal(got, ref)
    assert 0 < np.count_nonzero(got) < len(got)
