# SPDX-License-Identifier: GPL-3.0-or-later
"""The overlay's build + pack time in plain Python (no bpy): the two scenes of gui_session.py --mode bench.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/overlay_build.py [--repeat 30] [--profile]

What the draw callback (blender/overlay.py) does when a frame must be built again, without Blender:
ui.overlay.build_overlay and ui.batching.pack_overlay on

* 30 snapped lines (10 per set X, Y, Z, 120 edge points each: 3600 shown), lens k1 = -0.05, solved;
* 300 lines (100 per set), solved;

on the 1280 x 960 board sample, the lines drawn through the vanishing points of a turned camera as in
scripts/gui_session.py (_synthetic_marks, the same seed), the image fitted to a 1600 x 830 region. Timed
rows: a frame built from nothing (a new result: every cache cold), a zoom or pan (same marks, a new view
at every frame), and a drag of one line's end (the tool's preview line moves at every frame). The real-GUI
numbers are in bench/overlay_timing.md; these isolate the pure geometry so that it can be profiled.
"""

import argparse
import cProfile
import os
import pstats
import statistics
import sys
import time
from dataclasses import replace

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from kanatani_addon.nvector import solve_problem  # noqa: E402
from kanatani_addon.ui import overlay as ov  # noqa: E402
from kanatani_addon.ui.batching import map_prepared, pack_image_space, pack_overlay, prepare_overlay  # noqa: E402
from kanatani_addon.ui.tool import LineSetMarks, Marks, Preview  # noqa: E402

SIZE = (1280, 960)
REGION = (1600, 830)


def synthetic_scene(per_set, snapped, k1, rng):
    """(marks, problem, edge_points) as scripts/gui_session.py._synthetic_marks makes them."""
    width, height = SIZE
    vps = {
        "X": (-2.0 * width, 0.45 * height),
        "Y": (3.0 * width, 0.55 * height),
        "Z": (0.5 * width, -4.0 * height),
    }
    sets, lines_json, edge_points = [], {}, []
    for s, (axis, vp) in enumerate(vps.items()):
        lines, rows = [], []
        for j in range(per_set):
            c = np.array([rng.uniform(0.15, 0.85) * width, rng.uniform(0.15, 0.85) * height])
            d = c - np.array(vp)
            d /= np.linalg.norm(d)
            half = rng.uniform(0.1, 0.3) * min(width, height)
            p1, p2 = c - half * d, c + half * d
            lines.append((*p1.tolist(), *p2.tolist()))
            if snapped:
                t = np.linspace(0.0, 1.0, 120)[:, None]
                normal = np.array([-d[1], d[0]])
                res = rng.normal(scale=0.3, size=120)
                pts = p1 + t * (p2 - p1) + res[:, None] * normal
                rows.append({"edge_points": pts.tolist(), "endpoints": [*p1, *p2]})
                edge_points.append((s, j, pts.tolist(), res.tolist()))
            else:
                rows.append([*p1, *p2])
        sets.append(LineSetMarks(axis=axis, lines=tuple(lines), name=f"{axis} lines"))
        lines_json[axis.lower()] = rows
    problem = {"image_size": list(SIZE), "lines": lines_json}
    if k1:
        problem["lens_distortion"] = {"k1": k1, "k2": 0.0, "k3": 0.0}
    marks = Marks(mode="LINES", line_sets=tuple(sets), image_size=SIZE)
    return marks, problem, edge_points or None


def view(scale, pan=(0.0, 0.0)):
    """(affine, extent, spacing) of the image at ``scale`` region px per image px, centred in the region
    and moved by ``pan`` region px: what the draw callback derives from view2d (ui.overlay.view_extent and
    dot_spacing: in steps)."""
    ax = scale
    bx = 0.5 * REGION[0] - 0.5 * SIZE[0] * scale + pan[0]
    ay = -scale
    by = 0.5 * REGION[1] + 0.5 * SIZE[1] * scale + pan[1]
    x0, x1 = (0.0 - bx) / ax, (REGION[0] - bx) / ax
    y0, y1 = (REGION[1] - by) / ay, (0.0 - by) / ay
    return (ax, bx, ay, by), ov.view_extent(SIZE, (x0, y0, x1, y1)), ov.dot_spacing(1.0 / scale)


CACHE = ov.OverlayCache()
LAYERS = {}


def build_and_pack(marks, result, preview, affine, extent, spacing, edge_points):
    """What the draw callback (blender/overlay.py) does for a frame: the overlay without the edge points
    prepared in image pixels, kept while the marks and the preview (without a dragged line) stay, and mapped
    again when the view changes; while a line is
    dragged, that line alone built and packed at every frame; the edge points' own layer built again only
    when they, the dragged line, the other snapped lines or the dot spacing change (the GUI draws it through
    the view's affine map; here it is packed in image pixels, as there)."""
    dragging = preview is not None and preview.drag in ("ENDPOINT", "LINE", "NEW_LINE")
    base = replace(preview, line=None) if dragging else preview
    key = (id(marks), base, extent)
    if LAYERS.get("key") != key:
        layer = "still" if dragging else None
        overlay = ov.build_overlay(marks, result, base, extent=extent, cache=CACHE, layer=layer)
        LAYERS.update(key=key, prepared=prepare_overlay(overlay), marks=marks, affine=None)
    if LAYERS.get("affine") != affine:  # a pan or zoom maps the same arrays again
        LAYERS.update(affine=affine, packed=map_prepared(LAYERS["prepared"], affine))
    top = None
    if dragging:
        moving = ov.build_overlay(marks, result, preview, extent=extent, cache=CACHE, layer="dragged")
        top = pack_overlay(moving, affine)
    hidden = (preview.set_index, preview.line_index) if dragging else None
    # the dragged line's own points are hidden: its moving end does not change the layer
    snapped = tuple(marks.line(s, j) for s, j, _, _ in edge_points or () if (s, j) != hidden)
    edge_key = (id(edge_points), hidden, snapped, spacing)
    if LAYERS.get("edge_key") != edge_key:
        edges = ov.edge_point_overlay(
            marks, edge_points, preview, ov.RESIDUAL_MAGNIFICATION, spacing, cache=CACHE
        )
        LAYERS.update(edge_key=edge_key, edges=pack_image_space(edges), points=edge_points)
    return LAYERS["packed"], top, LAYERS["edges"]


def _clear_caches():
    CACHE.clear()
    LAYERS.clear()


def time_case(marks, result, edge_points, repeat):
    """(median, least) ms of: cold builds, zoom/pan frames (the view changes every frame), drag frames (one
    line's end moves every frame)."""
    out = {}
    affine, extent, spacing = view(0.62)
    rows = {"built from nothing": [], "zoom / pan": [], "drag of one end": []}
    for _ in range(repeat):
        _clear_caches()
        t0 = time.perf_counter()
        build_and_pack(marks, result, None, affine, extent, spacing, edge_points)
        rows["built from nothing"].append(time.perf_counter() - t0)
    build_and_pack(marks, result, None, affine, extent, spacing, edge_points)
    for k in range(repeat):
        a, e, sp = view(0.62 * (1.0 + 0.01 * (k + 1)), pan=(3.0 * k, -2.0 * k))
        t0 = time.perf_counter()
        build_and_pack(marks, result, None, a, e, sp, edge_points)
        rows["zoom / pan"].append(time.perf_counter() - t0)
    s, j = 1, 0
    x1, y1, x2, y2 = marks.line(s, j)
    for k in range(repeat):
        # the stored marks stay as they are during a drag: the tool's preview carries the moving line
        line = (x1, y1, x2 + 0.7 * (k + 1), y2 - 0.4 * (k + 1))
        preview = Preview(drag="ENDPOINT", line=line, set_index=s, line_index=j)
        t0 = time.perf_counter()
        build_and_pack(marks, result, preview, affine, extent, spacing, edge_points)
        rows["drag of one end"].append(time.perf_counter() - t0)
    for name, times in rows.items():
        out[name] = (1e3 * statistics.median(times), 1e3 * min(times))
    return out


def scenes():
    rng = np.random.default_rng(11)
    out = []
    for name, per_set, snapped, k1 in (
        ("30 snapped lines, edge points, lens", 10, True, -0.05),
        ("300 lines", 100, False, 0.0),
    ):
        marks, problem, edge_points = synthetic_scene(per_set, snapped, k1, rng)
        result = solve_problem(problem)
        out.append((name, marks, result, edge_points))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--profile", action="store_true", help="cProfile the cold builds of each scene")
    args = ap.parse_args()
    for name, marks, result, edge_points in scenes():
        assert "error" not in result or not result["error"], result.get("error")
        if args.profile:
            affine, extent, spacing = view(0.62)
            prof = cProfile.Profile()
            prof.enable()
            for _ in range(5):
                _clear_caches()
                build_and_pack(marks, result, None, affine, extent, spacing, edge_points)
            prof.disable()
            print(f"--- {name}: 5 cold builds")
            pstats.Stats(prof).sort_stats("cumulative").print_stats(18)
        times = time_case(marks, result, edge_points, args.repeat)
        cells = ", ".join(f"{k} {med:.2f} ms (least {least:.2f})" for k, (med, least) in times.items())
        print(f"{name}: {cells}")


if __name__ == "__main__":
    main()
