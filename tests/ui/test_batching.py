# SPDX-License-Identifier: GPL-3.0-or-later
"""The overlay packed into one gpu batch per primitive kind (kanatani_addon/ui/batching.py)."""

import numpy as np
import pytest

from kanatani_addon.ui.batching import (
    DISC_SIDES,
    RING_SIDES,
    SMALL_DISC_SIDES,
    DiscArray,
    SegmentArray,
    pack_overlay,
)
from kanatani_addon.ui.overlay import Disc, Label, Overlay, Segment

RED, GREEN, BLUE, WHITE = (1, 0, 0, 1.0), (0, 1, 0, 1.0), (0, 0, 1, 1.0), (1, 1, 1, 0.8)
AFFINE = (2.0, 10.0, -2.0, 500.0)  # region = (2 x + 10, 500 - 2 y)


def _scene(lines=30):
    sc = Overlay()
    rng = np.random.default_rng(0)
    for _ in range(lines):
        p, q = tuple(rng.uniform(0, 200, 2)), tuple(rng.uniform(0, 200, 2))
        sc.segments.append(Segment(p, q, (0.5, 0.5, 0.5, 0.55), 1.0, "extension"))
    for j in range(lines):
        p, q = tuple(rng.uniform(0, 200, 2)), tuple(rng.uniform(0, 200, 2))
        if j == 3:
            sc.segments.append(Segment(p, q, WHITE, 5.0, "selection"))
        sc.segments.append(Segment(p, q, (RED, GREEN, BLUE)[j % 3], 2.0, "line"))
        sc.discs += [Disc(p, 5.0, RED, "handle", filled=False), Disc(q, 5.0, RED, "handle", filled=False)]
    pts = rng.uniform(0, 200, (500, 2))
    sc.segments.append(SegmentArray(pts, pts + 1.0, (1, 0.6, 0.1, 0.95), 1.0, "edge_residual"))
    sc.discs.append(DiscArray(pts, 1.5, (1, 1, 1, 0.9), "edge_point"))
    sc.discs.append(Disc((50.0, 60.0), 7.0, BLUE, "vanishing_point"))
    sc.labels.append(Label((50.0, 60.0), "X", RED, "axis_label", offset=(4.0, -3.0)))
    return sc


def test_one_batch_per_primitive_kind_and_width():
    b = pack_overlay(_scene(), AFFINE)
    # lines: the extension lines under everything, then widest first: the 5 px halo, the 2 px lines, the
    # 1 px residual ticks; one TRIS batch for all filled discs; one ring batch.
    assert [w for w, _, _ in b.lines] == [1.0, 5.0, 2.0, 1.0]
    assert b.tris is not None and len(b.rings) == 1
    assert b.batch_count == 6
    pos, col = b.lines[3][1], b.lines[3][2]
    assert pos.dtype == np.float32 and col.dtype == np.float32
    assert len(pos) == 2 * 500 and col.shape == (len(pos), 4)
    assert len(b.lines[0][1]) == 2 * 30
    tri_pos, tri_col = b.tris
    assert len(tri_pos) == 3 * (500 * SMALL_DISC_SIDES + DISC_SIDES)
    assert len(b.rings[0][1]) == 2 * RING_SIDES * 60


def test_positions_colours_and_order():
    sc = _scene(6)
    b = pack_overlay(sc, AFFINE, ui_scale=2.0)
    assert [w for w, _, _ in b.lines] == [2.0, 10.0, 4.0, 2.0]
    # the marked lines in order, each vertex with its line's colour, mapped by the affine map
    lines = [s for s in sc.segments if getattr(s, "kind", "") == "line"]
    pos, col = b.lines[2][1], b.lines[2][2]
    for k, s in enumerate(lines):
        assert pos[2 * k] == pytest.approx((2 * s.p1[0] + 10, 500 - 2 * s.p1[1]), rel=1e-6)
        assert pos[2 * k + 1] == pytest.approx((2 * s.p2[0] + 10, 500 - 2 * s.p2[1]), rel=1e-6)
        np.testing.assert_allclose(col[2 * k], s.color)
        np.testing.assert_allclose(col[2 * k + 1], s.color)
    # a disc's fan lies on its circle (radius scaled), around its mapped centre
    tri_pos = b.tris[0].astype(float)
    last = tri_pos[-3 * DISC_SIDES :]
    centre = np.array([2 * 50.0 + 10, 500 - 2 * 60.0])
    np.testing.assert_allclose(last[0::3], np.tile(centre, (DISC_SIDES, 1)), atol=1e-4)
    np.testing.assert_allclose(np.hypot(*(last[1::3] - centre).T), 14.0, rtol=1e-5)
    x, y, text, size, color = b.labels[0]
    assert (x, y, text, size) == pytest.approx((110.0 + 8.0, 380.0 - 6.0, "X", 26.0))


def test_empty_overlay_needs_no_batch():
    b = pack_overlay(Overlay(), AFFINE)
    assert b.batch_count == 0 and b.labels == []
    b = pack_overlay(
        Overlay(
            segments=[SegmentArray(np.zeros((0, 2)), np.zeros((0, 2)), RED, 1.0, "x")],
            discs=[DiscArray(np.zeros((0, 2)), 1.5, RED, "edge_point")],
        ),
        AFFINE,
    )
    assert b.batch_count == 0
