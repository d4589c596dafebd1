# SPDX-License-Identifier: GPL-3.0-or-later
"""The overlay rasterised over the reference image with numpy (no bpy).

:func:`rasterize` draws an :class:`~.overlay.Overlay` (the same geometry the Image Editor shows) into an RGB
float array: anti-aliased segments of a given width, discs and rings, and labels in a small built-in bitmap
font (so the export needs neither a GPU nor a font library). Positions are image pixels (top-left origin, y
down; the centre of array element [i, j] is at x = j + 0.5, y = i + 0.5); sizes are screen pixels times
``scale``.

No bpy here: the operator ``kanatani.export_overlay_image`` (blender/raster.py) reads the image's pixels,
calls :func:`compose` and writes the PNG.
"""

import math

import numpy as np

from .overlay import RESIDUAL_MAGNIFICATION, Style, build_overlay, clip_segment, default_extent, expand

# What the overlay draws from a result: with lens distortion these are curves, runs of short connected
# segments, which are drawn as one stroke (no double blending where two pieces meet).
CURVE_KINDS = frozenset({"extension", "horizon", "board", "axis", "axis_shadow"})

# 5 x 7 glyphs, one string of 7 rows per character ('#' = ink). Lower-case text is drawn in capitals.
_GLYPH_ROWS = {
    "A": (".###.", "#...#", "#...#", "#####", "#...#", "#...#", "#...#"),
    "B": ("####.", "#...#", "#...#", "####.", "#...#", "#...#", "####."),
    "C": (".###.", "#...#", "#....", "#....", "#....", "#...#", ".###."),
    "D": ("####.", "#...#", "#...#", "#...#", "#...#", "#...#", "####."),
    "E": ("#####", "#....", "#....", "####.", "#....", "#....", "#####"),
    "F": ("#####", "#....", "#....", "####.", "#....", "#....", "#...."),
    "G": (".###.", "#...#", "#....", "#.###", "#...#", "#...#", ".####"),
    "H": ("#...#", "#...#", "#...#", "#####", "#...#", "#...#", "#...#"),
    "I": (".###.", "..#..", "..#..", "..#..", "..#..", "..#..", ".###."),
    "J": ("..###", "...#.", "...#.", "...#.", "...#.", "#..#.", ".##.."),
    "K": ("#...#", "#..#.", "#.#..", "##...", "#.#..", "#..#.", "#...#"),
    "L": ("#....", "#....", "#....", "#....", "#....", "#....", "#####"),
    "M": ("#...#", "##.##", "#.#.#", "#.#.#", "#...#", "#...#", "#...#"),
    "N": ("#...#", "#...#", "##..#", "#.#.#", "#..##", "#...#", "#...#"),
    "O": (".###.", "#...#", "#...#", "#...#", "#...#", "#...#", ".###."),
    "P": ("####.", "#...#", "#...#", "####.", "#....", "#....", "#...."),
    "Q": (".###.", "#...#", "#...#", "#...#", "#.#.#", "#..#.", ".##.#"),
    "R": ("####.", "#...#", "#...#", "####.", "#.#..", "#..#.", "#...#"),
    "S": (".####", "#....", "#....", ".###.", "....#", "....#", "####."),
    "T": ("#####", "..#..", "..#..", "..#..", "..#..", "..#..", "..#.."),
    "U": ("#...#", "#...#", "#...#", "#...#", "#...#", "#...#", ".###."),
    "V": ("#...#", "#...#", "#...#", "#...#", "#...#", ".#.#.", "..#.."),
    "W": ("#...#", "#...#", "#...#", "#.#.#", "#.#.#", "#.#.#", ".#.#."),
    "X": ("#...#", "#...#", ".#.#.", "..#..", ".#.#.", "#...#", "#...#"),
    "Y": ("#...#", "#...#", ".#.#.", "..#..", "..#..", "..#..", "..#.."),
    "Z": ("#####", "....#", "...#.", "..#..", ".#...", "#....", "#####"),
    "0": (".###.", "#...#", "#..##", "#.#.#", "##..#", "#...#", ".###."),
    "1": ("..#..", ".##..", "..#..", "..#..", "..#..", "..#..", ".###."),
    "2": (".###.", "#...#", "....#", "...#.", "..#..", ".#...", "#####"),
    "3": ("####.", "....#", "....#", ".###.", "....#", "....#", "####."),
    "4": ("...#.", "..##.", ".#.#.", "#..#.", "#####", "...#.", "...#."),
    "5": ("#####", "#....", "####.", "....#", "....#", "#...#", ".###."),
    "6": (".###.", "#....", "#....", "####.", "#...#", "#...#", ".###."),
    "7": ("#####", "....#", "...#.", "..#..", ".#...", ".#...", ".#..."),
    "8": (".###.", "#...#", "#...#", ".###.", "#...#", "#...#", ".###."),
    "9": (".###.", "#...#", "#...#", ".####", "....#", "....#", ".###."),
    " ": (".....",) * 7,
    "-": (".....", ".....", ".....", "#####", ".....", ".....", "....."),
    "+": (".....", "..#..", "..#..", "#####", "..#..", "..#..", "....."),
    ".": (".....", ".....", ".....", ".....", ".....", ".##..", ".##.."),
    ":": (".....", ".##..", ".##..", ".....", ".##..", ".##..", "....."),
    "(": ("...#.", "..#..", ".#...", ".#...", ".#...", "..#..", "...#."),
    ")": (".#...", "..#..", "...#.", "...#.", "...#.", "..#..", ".#..."),
    "/": ("....#", "....#", "...#.", "..#..", ".#...", "#....", "#...."),
    "?": (".###.", "#...#", "....#", "...#.", "..#..", ".....", "..#.."),
}
GLYPH_WIDTH, GLYPH_HEIGHT = 5, 7
_GLYPHS = {
    ch: np.array([[c == "#" for c in row] for row in rows], dtype=bool) for ch, rows in _GLYPH_ROWS.items()
}


def text_mask(text, pixel=1):
    """Boolean mask (rows, cols) of ``text`` in the 5 x 7 font, each font pixel ``pixel`` x ``pixel``; one
    blank column between characters. Unknown characters are drawn as '?'.
    """
    text = str(text).upper()
    if not text:
        return np.zeros((GLYPH_HEIGHT * pixel, 0), dtype=bool)
    cols = []
    for i, ch in enumerate(text):
        if i:
            cols.append(np.zeros((GLYPH_HEIGHT, 1), dtype=bool))
        cols.append(_GLYPHS.get(ch, _GLYPHS["?"]))
    mask = np.concatenate(cols, axis=1)
    return np.kron(mask, np.ones((pixel, pixel), dtype=bool))


def _blend(canvas, i0, j0, coverage, color):
    """Alpha-blend ``color`` (RGBA) over canvas[i0:, j0:] with per-pixel ``coverage`` in [0, 1]."""
    a = coverage[..., None] * float(color[3])
    h, w = coverage.shape
    region = canvas[i0 : i0 + h, j0 : j0 + w, :3]
    region *= 1.0 - a
    region += a * np.asarray(color[:3], dtype=canvas.dtype)


def draw_segment(canvas, p, q, width, color):
    """Anti-aliased segment p -> q (pixels) of ``width`` pixels (round caps) into canvas (H, W, >=3)."""
    height, wide = canvas.shape[:2]
    half = 0.5 * float(width)
    pad = half + 1.0
    part = clip_segment(p, q, (-pad, -pad, wide + pad, height + pad))
    if part is None:
        return
    (x1, y1), (x2, y2) = part
    length = math.hypot(x2 - x1, y2 - y1)
    # cut long segments into pieces so that each bounding box stays small
    pieces = max(1, int(math.ceil(length / 48.0)))
    for k in range(pieces):
        t0, t1 = k / pieces, (k + 1) / pieces
        a = (x1 + t0 * (x2 - x1), y1 + t0 * (y2 - y1))
        b = (x1 + t1 * (x2 - x1), y1 + t1 * (y2 - y1))
        box = _pixel_box(a, b, pad, wide, height)
        if box is None:
            continue
        i0, j0, px, py = box
        # distance to the whole clipped segment (not the piece), so neighbouring pieces do not double-blend
        dx, dy = x2 - x1, y2 - y1
        l2 = dx * dx + dy * dy
        if l2 > 0:
            t = np.clip(((px - x1) * dx + (py - y1) * dy) / l2, 0.0, 1.0)
        else:
            t = np.zeros_like(px)
        # each pixel belongs to the piece its projection falls in
        own = (t >= t0) & ((t < t1) | (k == pieces - 1))
        d = np.hypot(px - (x1 + t * dx), py - (y1 + t * dy))
        coverage = np.clip(half + 0.5 - d, 0.0, 1.0) * own
        _blend(canvas, i0, j0, coverage, color)


def _pixel_box(a, b, pad, wide, height):
    """The pixels within ``pad`` of the box of segment a -> b, clipped to a canvas ``wide`` x ``height``:
    (row0, col0, px, py) with px, py the pixel-centre coordinates (rows, cols), or None when empty."""
    j0 = max(int(math.floor(min(a[0], b[0]) - pad)), 0)
    j1 = min(int(math.ceil(max(a[0], b[0]) + pad)), wide)
    i0 = max(int(math.floor(min(a[1], b[1]) - pad)), 0)
    i1 = min(int(math.ceil(max(a[1], b[1]) + pad)), height)
    if j0 >= j1 or i0 >= i1:
        return None
    px, py = np.meshgrid(np.arange(j0, j1) + 0.5, np.arange(i0, i1) + 0.5)
    return i0, j0, px, py


def _point_segment_distance(px, py, a, b):
    dx, dy = b[0] - a[0], b[1] - a[1]
    l2 = dx * dx + dy * dy
    if l2 > 0:
        t = np.clip(((px - a[0]) * dx + (py - a[1]) * dy) / l2, 0.0, 1.0)
    else:
        t = np.zeros_like(px)
    return np.hypot(px - (a[0] + t * dx), py - (a[1] + t * dy))


def draw_polyline(canvas, points, width, color):
    """Anti-aliased polyline through ``points`` (K, 2) pixels of ``width`` pixels (round joins) into canvas.

    Each pixel is blended once, by the piece nearest to it among that piece and its two neighbours, so a
    translucent curve made of short segments has no darker beads where the pieces meet.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(pts) < 2:
        return
    if len(pts) == 2:
        draw_segment(canvas, tuple(pts[0]), tuple(pts[1]), width, color)
        return
    height, wide = canvas.shape[:2]
    half = 0.5 * float(width)
    pad = half + 1.0
    last = len(pts) - 2
    for k in range(last + 1):
        a, b = pts[k], pts[k + 1]
        box = _pixel_box(a, b, pad, wide, height)
        if box is None:
            continue
        i0, j0, px, py = box
        d = _point_segment_distance(px, py, a, b)
        own = np.ones(d.shape, dtype=bool)
        if k > 0:
            own &= d < _point_segment_distance(px, py, pts[k - 1], a)
        if k < last:
            own &= d <= _point_segment_distance(px, py, b, pts[k + 2])
        coverage = np.clip(half + 0.5 - d, 0.0, 1.0) * own
        _blend(canvas, i0, j0, coverage, color)


def _runs(segments):
    """The overlay's segments grouped into strokes: lists of connected segments of one curve kind, colour
    and width (each piece starts where the previous one ends); every other segment alone."""
    runs = []
    for seg in segments:
        if runs:
            prev = runs[-1][-1]
            if (
                seg.kind in CURVE_KINDS
                and seg.kind == prev.kind
                and seg.color == prev.color
                and seg.width == prev.width
                and seg.p1 == prev.p2
            ):
                runs[-1].append(seg)
                continue
        runs.append([seg])
    return runs


def draw_disc(canvas, center, radius, color, filled=True, ring_width=1.5):
    """Anti-aliased filled disc, or ring of ``ring_width`` pixels, of ``radius`` pixels at ``center``."""
    height, wide = canvas.shape[:2]
    cx, cy = center
    if not (math.isfinite(cx) and math.isfinite(cy)):
        return
    reach = radius + ring_width + 1.0
    j0, j1 = max(int(math.floor(cx - reach)), 0), min(int(math.ceil(cx + reach)), wide)
    i0, i1 = max(int(math.floor(cy - reach)), 0), min(int(math.ceil(cy + reach)), height)
    if j0 >= j1 or i0 >= i1:
        return
    px, py = np.meshgrid(np.arange(j0, j1) + 0.5, np.arange(i0, i1) + 0.5)
    d = np.hypot(px - cx, py - cy)
    if filled:
        coverage = np.clip(radius + 0.5 - d, 0.0, 1.0)
    else:
        coverage = np.clip(0.5 * ring_width + 0.5 - np.abs(d - radius), 0.0, 1.0)
    _blend(canvas, i0, j0, coverage, color)


def draw_text(canvas, corner, text, color, pixel=2, outline=(0.0, 0.0, 0.0, 0.8)):
    """``text`` with its top-left corner at ``corner`` (x, y pixels), font pixels of ``pixel`` pixels, with a
    one-font-pixel dark outline for legibility on any photo."""
    mask = text_mask(text, pixel)
    if mask.size == 0:
        return
    pad = pixel
    big = np.zeros((mask.shape[0] + 2 * pad, mask.shape[1] + 2 * pad), dtype=bool)
    for di in range(-pad, pad + 1):
        for dj in range(-pad, pad + 1):
            big[pad + di : pad + di + mask.shape[0], pad + dj : pad + dj + mask.shape[1]] |= mask
    for layer, col, off in ((big, outline, -pad), (mask, color, 0)):
        i0 = int(round(corner[1])) + off
        j0 = int(round(corner[0])) + off
        h, w = layer.shape
        ci0, cj0 = max(i0, 0), max(j0, 0)
        ci1, cj1 = min(i0 + h, canvas.shape[0]), min(j0 + w, canvas.shape[1])
        if ci0 >= ci1 or cj0 >= cj1:
            continue
        cov = layer[ci0 - i0 : ci1 - i0, cj0 - j0 : cj1 - j0].astype(canvas.dtype)
        _blend(canvas, ci0, cj0, cov, col)


# Coordinates beyond this (pixels) are no position on any canvas; they would overflow the integer boxes.
_DRAWABLE_LIMIT = 1e12


def _drawable(*pairs):
    """True when every number of the given pairs is finite and within _DRAWABLE_LIMIT."""
    try:
        return all(abs(float(v)) <= _DRAWABLE_LIMIT for pair in pairs for v in pair)
    except (TypeError, ValueError):
        return False


def rasterize(overlay, canvas, scale=1.0, offset=(0.0, 0.0)):
    """Draw ``overlay`` into ``canvas`` (H, W, 3 or 4 float, 0..1) in place and return it.

    scale: canvas pixels per overlay screen pixel (widths, radii, label sizes and offsets); offset: canvas
    position (x, y) of the image's top-left corner (non-zero when the canvas has a margin).
    """
    ox, oy = float(offset[0]), float(offset[1])

    def at(p):
        return (p[0] + ox, p[1] + oy)

    # A primitive built from corrupted stored data (a NaN mark, a malformed result) is left out rather than
    # drawn: a non-finite or absurd coordinate has no pixel.
    segments = [seg for seg in expand(overlay.segments) if _drawable(seg.p1, seg.p2)]
    for run in _runs(segments):
        width, color = max(run[0].width * scale, 0.75), run[0].color
        if len(run) == 1:
            draw_segment(canvas, at(run[0].p1), at(run[0].p2), width, color)
        else:
            draw_polyline(canvas, [at(run[0].p1)] + [at(seg.p2) for seg in run], width, color)
    for disc in expand(overlay.discs):
        if not _drawable(disc.center, (disc.radius, disc.ring_width)):
            continue
        draw_disc(
            canvas, at(disc.center), disc.radius * scale, disc.color, disc.filled, disc.ring_width * scale
        )
    for label in overlay.labels:
        if not _drawable(label.position, label.offset, (label.size, 0.0)):
            continue
        pixel = max(1, int(round(label.size * scale / 7.0)))
        x, y = at(label.position)
        # the label's offset is in screen pixels with +y up; the text sits above-right of its anchor
        corner = (x + label.offset[0] * scale, y - label.offset[1] * scale - GLYPH_HEIGHT * pixel)
        draw_text(canvas, corner, label.text, label.color, pixel)
    return canvas


def export_scale(image_size):
    """Line widths in the export grow with the image so the overlay reads the same at any resolution."""
    return max(1.0, min(float(image_size[0]), float(image_size[1])) / 720.0)


def compose(
    photo,
    marks,
    result,
    margin=0.0,
    result_stale=False,
    background=(0.12, 0.12, 0.12),
    edge_points=None,
    residual_magnification=RESIDUAL_MAGNIFICATION,
):
    """The export picture: ``photo`` (H, W, 3) float 0..1, top row first, with the overlay of ``marks`` and
    ``result`` drawn over it on a canvas padded by ``margin`` x the image size on each side; edge_points and
    residual_magnification as for :func:`~.overlay.build_overlay` (the snapped lines' points and ticks).
    Returns (H', W', 3).
    """
    height, width = photo.shape[:2]
    pad_x, pad_y = int(round(margin * width)), int(round(margin * height))
    canvas = np.empty((height + 2 * pad_y, width + 2 * pad_x, 3), dtype=np.float32)
    canvas[...] = np.asarray(background, dtype=np.float32)
    canvas[pad_y : pad_y + height, pad_x : pad_x + width] = photo[..., :3]
    extent = default_extent((width, height), max(margin, 0.0) + 0.02)
    scale = export_scale((width, height))
    overlay = build_overlay(
        marks,
        result,
        None,
        extent=extent,
        style=Style(),
        result_stale=result_stale,
        edge_points=edge_points,
        residual_magnification=residual_magnification,
        edge_point_spacing=3.0 * scale,
    )
    return rasterize(overlay, canvas, scale, (pad_x, pad_y))


def linear_to_srgb(values):
    """The sRGB transfer function (IEC 61966-2-1) of linear values in 0..1 (for float images)."""
    v = np.clip(values, 0.0, 1.0)
    return np.where(v <= 0.0031308, 12.92 * v, 1.055 * np.power(v, 1.0 / 2.4) - 0.055)
