# SPDX-License-Identifier: GPL-3.0-or-later
"""The overlay built from its cache (ui.overlay.OverlayCache) is the overlay built from nothing.

The draw callback rebuilds the overlay at every frame of a drag and of a zoom; it keeps each line's
geometry, each set's and the result's between frames. These tests build the same scenes with and without
the cache, through a drag of one line end, a zoom and a new result, and compare every primitive; and check
the array forms of the lens curves and of the dot spacing against plain per-item loops.
"""

import math
from dataclasses import replace

import numpy as np
import pytest

from kanatani_addon.nvector import solve_problem
from kanatani_addon.ui import overlay as ov
from kanatani_addon.ui.batching import DiscArray, SegmentArray
from kanatani_addon.ui.loupe import LoupeMarks, loupe_lines, loupe_position
from kanatani_addon.ui.tool import Hit, LineSetMarks, Marks, Preview

SIZE = (1280, 960)


def _scene(per_set, snapped, k1, seed=11):
    """Lines through three vanishing points (as bench/overlay_build.py), solved; snapped lines carry 40
    edge points each."""
    rng = np.random.default_rng(seed)
    w, h = SIZE
    vps = {"X": (-2.0 * w, 0.45 * h), "Y": (3.0 * w, 0.55 * h), "Z": (0.5 * w, -4.0 * h)}
    sets, problem_lines, edge_points = [], {}, []
    for s, (axis, vp) in enumerate(vps.items()):
        lines, rows = [], []
        for j in range(per_set):
            c = np.array([rng.uniform(0.15, 0.85) * w, rng.uniform(0.15, 0.85) * h])
            d = (c - vp) / np.linalg.norm(c - vp)
            half = rng.uniform(0.1, 0.3) * min(w, h)
            p1, p2 = c - half * d, c + half * d
            lines.append((*p1.tolist(), *p2.tolist()))
            rows.append([*p1, *p2])
            if snapped:
                t = np.linspace(0.0, 1.0, 40)[:, None]
                res = rng.normal(scale=0.3, size=40)
                pts = p1 + t * (p2 - p1) + res[:, None] * np.array([-d[1], d[0]])
                edge_points.append((s, j, pts, res))
        sets.append(LineSetMarks(axis=axis, lines=tuple(lines), name=f"{axis} lines"))
        problem_lines[axis.lower()] = rows
    problem = {"image_size": list(SIZE), "lines": problem_lines}
    if k1:
        problem["lens_distortion"] = {"k1": k1}
    result = solve_problem(problem)
    assert "focal_px" in result
    return Marks(line_sets=tuple(sets), image_size=SIZE), result, edge_points


def _flat(overlay):
    """Every primitive of an overlay as plain numbers, in drawing order."""
    out = []
    for p in ov.expand(overlay.segments):
        out.append(("S", p.kind, *np.round(p.p1, 9), *np.round(p.p2, 9), p.color, p.width))
    for p in ov.expand(overlay.discs):
        out.append(("D", p.kind, *np.round(p.center, 9), p.radius, p.color, p.filled, p.ring_width))
    for p in overlay.labels:
        out.append(("L", p.kind, *np.round(p.position, 9), p.text, p.color, p.offset))
    return out


def _moved(marks, s, j, line):
    sets = list(marks.line_sets)
    lines = list(sets[s].lines)
    lines[j] = line
    sets[s] = replace(sets[s], lines=tuple(lines))
    return replace(marks, line_sets=tuple(sets))


@pytest.mark.parametrize(("per_set", "snapped", "k1"), [(6, True, -0.05), (20, False, 0.0)])
def test_the_cached_overlay_is_the_overlay_built_from_nothing(per_set, snapped, k1):
    marks, result, edge_points = _scene(per_set, snapped, k1)
    cache = ov.OverlayCache()
    x1, y1, x2, y2 = marks.line(1, 0)
    frames = [(marks, None, ov.default_extent(SIZE), 4.0)]
    for k in range(3):  # a drag of one end: the marks change in one line
        line = (x1, y1, x2 + 7.0 * (k + 1), y2 - 3.0 * (k + 1))
        preview = Preview(drag="ENDPOINT", line=line, set_index=1, line_index=0, hover=Hit("LINE", 2, 1))
        frames.append((_moved(marks, 1, 0, line), preview, ov.default_extent(SIZE), 4.0))
    frames.append((marks, Preview(selected=(0, 1)), ov.default_extent(SIZE, 3.0), 5.66))  # a zoom out
    frames.append((marks, None, ov.default_extent(SIZE), 4.0))  # back: from the cache
    for m, preview, rect, spacing in frames:
        for stale in (False, True):
            args = dict(extent=rect, result_stale=stale, edge_points=edge_points, edge_point_spacing=spacing)
            plain = ov.build_overlay(m, result, preview, **args)
            cached = ov.build_overlay(m, result, preview, cache=cache, **args)
            assert _flat(cached) == _flat(plain)
            layer = ov.edge_point_overlay(
                m, edge_points, preview, ov.RESIDUAL_MAGNIFICATION, spacing, cache=cache
            )
            edge_kinds = ("edge_point", "edge_residual")
            assert _flat(layer) == [p for p in _flat(plain) if p[1] in edge_kinds]
    # a new result: nothing of the old one is reused
    other = dict(result, vanishing_points={})
    assert _flat(ov.build_overlay(marks, other, cache=cache)) == _flat(ov.build_overlay(marks, other))


def test_a_drag_of_one_end_rebuilds_only_its_set_and_line():
    marks, result, _ = _scene(8, False, -0.05)
    cache = ov.OverlayCache()
    first = ov.build_overlay(marks, result, cache=cache)
    x1, y1, x2, y2 = marks.line(1, 3)
    line = (x1, y1, x2 + 5.0, y2 + 2.0)
    preview = Preview(drag="ENDPOINT", line=line, set_index=1, line_index=3)
    second = ov.build_overlay(_moved(marks, 1, 3, line), result, preview, cache=cache)
    ext1 = [p for p in first.segments if p.kind == "extension"]
    ext2 = [p for p in second.segments if p.kind == "extension"]
    assert all(isinstance(p, SegmentArray) for p in ext1)  # one curve per line
    assert len(ext1) == len(ext2) == 24
    same = [a is b for a, b in zip(ext1, ext2, strict=True)]
    assert same == [True] * 8 + [True] * 3 + [False] + [True] * 4 + [True] * 8
    # the result's primitives (horizon, board, axes) are the very same objects
    kinds = ("horizon", "board", "axis", "axis_shadow")
    assert [id(p) for p in first.segments if p.kind in kinds] == [
        id(p) for p in second.segments if p.kind in kinds
    ]


def _greedy(points, segment, spacing):
    """The reference of ui.overlay.spaced_along: a loop over the points in order along the line."""
    x1, y1, x2, y2 = segment
    d = np.array([x2 - x1, y2 - y1]) / math.hypot(x2 - x1, y2 - y1)
    t = (np.asarray(points) - (x1, y1)) @ d
    keep, last = [], -np.inf
    for k in np.argsort(t, kind="stable"):
        if t[k] - last >= spacing * (1.0 - 1e-9):
            keep.append(int(k))
            last = t[k]
    return sorted(keep)


@pytest.mark.parametrize("seed", range(6))
def test_dot_spacing_with_arrays_is_the_greedy_choice(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 400))
    segment = (10.0, 20.0, 310.0, 120.0)
    t = np.sort(rng.uniform(0.0, 300.0, n))
    if seed % 2:
        t = np.round(t)  # ties and exact spacings
    d = np.array([300.0, 100.0]) / math.hypot(300.0, 100.0)
    points = np.asarray(segment[:2]) + t[:, None] * d + rng.normal(scale=0.2, size=(n, 1)) * (-d[1], d[0])
    points = points[rng.permutation(n)]
    along = (points - segment[:2]) @ d
    for spacing in (0.5, 1.0, 3.0, 7.3, 1000.0):
        kept = list(ov.spaced_along(points, segment, spacing))
        if not seed % 2:
            assert kept == _greedy(points, segment, spacing)
            continue
        # points a rounding error apart (ties): which of them is first is arbitrary; the choice is greedy
        t_kept = np.sort(along[kept])
        assert t_kept[0] == pytest.approx(along.min(), abs=1e-9)
        assert np.all(np.diff(t_kept) >= spacing * (1.0 - 1e-9) - 1e-9)
        for i in sorted(set(range(n)) - set(kept)):
            before = t_kept[t_kept <= along[i] + 1e-9]
            assert along[i] - before.max() < spacing * (1.0 - 1e-9) + 1e-9  # too close to the last kept


def test_lens_curves_of_many_segments_are_each_segments_curve():
    marks, result, _ = _scene(3, False, -0.08)
    rect = ov.default_extent(SIZE)
    lens = ov.result_lens(result, SIZE, rect)
    rng = np.random.default_rng(3)
    starts = rng.uniform(-1500, 2800, (25, 2))
    ends = rng.uniform(-1500, 2800, (25, 2))
    ends[4] = starts[4]  # a point: no curve
    curves = ov.lens_curves(starts, ends, lens, rect)
    assert len(curves[4][0]) == 0
    drawn = 0
    for (a, b), p, q in zip(curves, starts, ends, strict=True):
        d = q - p
        # the cut of p -> q to the lens disc, sampled evenly, mapped point by point
        c = np.asarray(lens.principal_point)
        aa, bb, cc = d @ d, (p - c) @ d, (p - c) @ (p - c) - lens.radius**2
        disc = bb * bb - aa * cc
        if aa < 1e-24 or disc <= 0:
            assert len(a) == 0
            continue
        t0, t1 = max(0.0, (-bb - math.sqrt(disc)) / aa), min(1.0, (-bb + math.sqrt(disc)) / aa)
        if not t1 > t0:
            assert len(a) == 0
            continue
        photo = np.array([lens.distort([p + t * d])[0] for t in np.linspace(t0, t1, ov.LENS_SEGMENTS + 1)])
        on = [ov.inside(v, rect) for v in photo]
        want = [k for k in range(ov.LENS_SEGMENTS) if on[k] or on[k + 1]]
        np.testing.assert_allclose(a, photo[want], atol=1e-9)
        np.testing.assert_allclose(b, photo[[k + 1 for k in want]], atol=1e-9)
        drawn += len(want) > 0
    assert drawn >= 10


def test_the_view_steps_of_the_extent_and_the_dot_spacing():
    rect = ov.default_extent(SIZE)
    assert ov.view_extent(SIZE, (100.0, 50.0, 900.0, 700.0)) == rect
    assert ov.view_extent(SIZE, (-1280.0, -960.0, 2560.0, 1920.0)) == rect
    assert ov.view_extent(SIZE, (-1300.0, 0.0, 500.0, 500.0)) == ov.default_extent(SIZE, 3.0)
    assert ov.view_extent(SIZE, (-8000.0, 0.0, 500.0, 500.0)) == ov.default_extent(SIZE, 7.0)
    assert ov.view_extent(SIZE, (-9000.0, 0.0, 500.0, 500.0)) == ov.default_extent(SIZE, 15.0)
    # between 3 and 3 sqrt(2) screen pixels, a power of sqrt(2) image pixels
    for pixel_size in np.geomspace(0.01, 50.0, 200):
        spacing = ov.dot_spacing(pixel_size)
        assert 3.0 * pixel_size <= spacing * (1 + 1e-9) < 3.0 * math.sqrt(2.0) * pixel_size * (1 + 1e-9)
        assert 2.0 * math.log2(spacing) == pytest.approx(round(2.0 * math.log2(spacing)), abs=1e-9)
    assert ov.dot_spacing(1.0, ui_scale=2.0) == 8.0
    assert ov.dot_spacing(0.0) == 0.0
    # a zoom to and fro across a step keeps the spacing while it is 3 to 6 screen pixels
    first = ov.dot_spacing(1.0)
    assert first == 4.0
    assert ov.dot_spacing(0.7, previous=first) == 4.0 and ov.dot_spacing(0.7) == 2.0**1.5
    assert ov.dot_spacing(0.6, previous=first) == 2.0 and ov.dot_spacing(1.4, previous=first) == 2.0**2.5


def test_the_loupe_maps_the_marks_near_the_cursor():
    marks = Marks(
        line_sets=(
            LineSetMarks(axis="X", lines=((100.0, 100.0, 200.0, 110.0), (600.0, 600.0, 700.0, 650.0))),
        ),
        image_size=SIZE,
    )
    out = ov.build_overlay(marks, preview=Preview(selected=(0, 0)))
    cursor, centre, zoom = (150.0, 105.0), (300.0, 400.0), 10.0
    lines, handles = loupe_lines(out, cursor, centre, zoom, reach=60.0)
    # the selection halo (width 5.5) under the line (2.5), the far line left out
    assert [w for w, _, _ in lines] == [pytest.approx(5.5 * 0.75), pytest.approx(2.5 * 0.75)]
    ax, bx, ay, by = loupe_position(cursor, centre, zoom)
    pos = lines[1][1]
    np.testing.assert_allclose(pos, [[300.0 - 500.0, 400.0 + 50.0], [300.0 + 500.0, 400.0 - 50.0]], rtol=1e-6)
    np.testing.assert_allclose(lines[1][2], [ov.axis_color("X")] * 2, rtol=1e-6)
    assert (ax * 150.0 + bx, ay * 105.0 + by) == centre
    # handles within reach of the cursor: both ends of the first line are 50 px away
    assert len(handles) == 1 and handles[0][1] == pytest.approx(ov.axis_color("X"))
    np.testing.assert_allclose(handles[0][0], [[-200.0, 450.0], [800.0, 350.0]])
    far, none = loupe_lines(LoupeMarks(out), (1000.0, 900.0), centre, zoom, reach=60.0)
    assert far == [] and none == []
    # array primitives alike (the handles of a set are one DiscArray)
    assert any(isinstance(d, DiscArray) for d in out.discs)


def test_the_image_space_layer_is_the_region_layer_before_its_affine_map():
    from kanatani_addon.ui.batching import image_space_packable, pack_image_space, pack_overlay

    marks, result, edge_points = _scene(4, True, 0.0)
    layer = ov.edge_point_overlay(marks, edge_points, None, ov.RESIDUAL_MAGNIFICATION, 3.0)
    assert image_space_packable(layer)
    affine = (0.62, 140.0, -0.62, 700.0)
    region = pack_overlay(layer, affine, ui_scale=2.0)
    image = pack_image_space(layer, ui_scale=2.0)
    ax, bx, ay, by = affine
    assert [w for w, _, _ in image.lines] == [w for w, _, _ in region.lines] == [2.0]
    (_, pos, col), (_, want, want_col) = image.lines[0], region.lines[0]
    np.testing.assert_allclose(np.column_stack([pos[:, 0] * ax + bx, pos[:, 1] * ay + by]), want, atol=1e-3)
    np.testing.assert_array_equal(col, want_col)
    pos, offset, col = image.tris
    mapped = np.column_stack([pos[:, 0] * ax + bx, pos[:, 1] * ay + by]) + offset
    np.testing.assert_allclose(mapped, region.tris[0], atol=1e-3)
    np.testing.assert_array_equal(col, region.tris[1])
    assert not image_space_packable(ov.build_overlay(marks))  # rings (handles) and labels: region pixels


@pytest.mark.parametrize("drag", ["ENDPOINT", "NEW_LINE"])
def test_a_drag_is_the_still_layer_and_the_dragged_line(drag):
    marks, result, edge_points = _scene(5, True, -0.05)
    x1, y1, x2, y2 = marks.line(2, 1)
    line = (x1, y1, x2 + 9.0, y2 - 4.0)
    if drag == "ENDPOINT":
        preview = Preview(drag=drag, line=line, set_index=2, line_index=1, selected=(0, 2))
        moved = _moved(marks, 2, 1, line)
    else:
        preview = Preview(drag=drag, line=(300.0, 200.0, 420.0, 260.0), set_index=1)
        moved = marks
    args = dict(edge_points=edge_points, edge_point_spacing=4.0)
    whole = ov.build_overlay(moved, result, preview, **args)
    cache = ov.OverlayCache()
    still = ov.build_overlay(moved, result, replace(preview, line=None), layer="still", cache=cache, **args)
    dragged = ov.build_overlay(moved, result, preview, layer="dragged", cache=cache)
    assert sorted(map(repr, _flat(still) + _flat(dragged))) == sorted(map(repr, _flat(whole)))
    kinds = {p[1] for p in _flat(dragged)}
    assert kinds == {"extension", "selection", "preview", "handle"}
    assert len([p for p in _flat(dragged) if p[1] == "handle"]) == 2


def test_the_loupe_shows_each_pixel_as_a_square_of_its_own_colour():
    from kanatani_addon.ui.loupe import pixel_quads

    cursor, centre, zoom, half = (10.25, 5.5), (200.0, 300.0), 8.0, 2.0
    pos, uv = pixel_quads(cursor, half, (640, 480), centre, zoom)
    # pixels 8..12 across (10.25 +- 2 touches 8.25 .. 12.25) and 3..7 down (5.5 +- 2)
    assert len(pos) == len(uv) == 6 * 5 * 5
    quads, coords = pos.reshape(-1, 6, 2), uv.reshape(-1, 6, 2)
    # the texture coordinates of a square: its pixel's centre, give or take a hundredth of a pixel
    texel = coords * (640, 480)
    centre_of = texel.mean(axis=1, keepdims=True)
    assert np.abs(texel - centre_of).max() == pytest.approx(1e-2, rel=0.01)  # float32 coordinates
    assert np.allclose(centre_of - 0.5, np.round(centre_of - 0.5), atol=1e-4)
    i = np.round(centre_of[:, 0, 0] - 0.5)
    j = np.round(480 - centre_of[:, 0, 1] - 0.5)
    assert sorted(set(i.tolist())) == [8, 9, 10, 11, 12] and sorted(set(j.tolist())) == [3, 4, 5, 6, 7]
    # each square spans its pixel, mapped by the loupe's map (image y down, region y up)
    for q, a, b in zip(quads, i, j, strict=True):
        xs, ys = sorted(set(q[:, 0].tolist())), sorted(set(q[:, 1].tolist()))
        assert xs == pytest.approx([200.0 + (a - 10.25) * 8, 200.0 + (a + 1 - 10.25) * 8])
        assert ys == pytest.approx([300.0 - (b + 1 - 5.5) * 8, 300.0 - (b - 5.5) * 8])
    # at the image's corner only the pixels inside it; off the image none
    pos, _ = pixel_quads((0.5, 0.5), half, (640, 480), centre, zoom)
    assert len(pos) == 6 * 3 * 3
    assert len(pixel_quads((-10.0, 5.0), half, (640, 480), centre, zoom)[0]) == 0
