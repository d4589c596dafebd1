# SPDX-License-Identifier: GPL-3.0-or-later
"""What the loupe draws of the marks (pure geometry; blender/overlay.py draws it with gpu).

The loupe is a square of the Image Editor's window region, centred on ``centre`` (region pixels), showing
the image around the tool's cursor magnified ``zoom`` times (loupe pixels per image pixel, at least
ui.snap_precision.LOUPE_LEAST_PX, so that an end can be placed to half a pixel). Image pixel (x, y) is at
loupe position (cx + (x - cursor_x) zoom, cy - (y - cursor_y) zoom): region y runs up, image y down.

:func:`loupe_lines` takes the marks' primitives of an :class:`~.overlay.Overlay` (Segments and
SegmentArrays, Discs and DiscArrays alike) that come near the cursor and maps them into the loupe, all of
them at once: per line width one vertex array with a colour per vertex (one gpu batch each), and the
handles' centres. The region's scissor keeps them inside the loupe's square.
"""

import numpy as np

from .batching import DiscArray, SegmentArray

# What of the overlay the loupe shows: the marks themselves, not what was drawn from the result.
LOUPE_SEGMENTS = ("line", "preview", "grid_line", "reference_line", "selection", "excluded_line", "flagged")
LOUPE_DISCS = ("handle", "grid_point", "reference")
PIXEL_SPREAD = 1e-2  # image pixels from a pixel's centre to the texture coordinates of its square's corners


def loupe_position(cursor, centre, zoom):
    """The affine map (ax, bx, ay, by) of image pixels into region pixels of the loupe: (ax x + bx, ay y +
    by), image pixel ``cursor`` at region pixel ``centre``."""
    return (zoom, centre[0] - cursor[0] * zoom, -zoom, centre[1] + cursor[1] * zoom)


class LoupeMarks:
    """The marks of an overlay the loupe shows, as arrays (made once per frame built, used at every
    redraw of the loupe): segments p1, p2 (N, 2) image pixels, colours (N, 4), widths (N,) screen pixels;
    handle centres (M, 2) image pixels and colours (M, 4)."""

    def __init__(self, overlay):
        singles = [seg for seg in overlay.segments if seg.kind in LOUPE_SEGMENTS]
        arrays = [seg for seg in singles if isinstance(seg, SegmentArray)]
        singles = [seg for seg in singles if not isinstance(seg, SegmentArray)]
        ends = [np.array([(*seg.p1, *seg.p2) for seg in singles], dtype=float).reshape(-1, 4)]
        colors = [np.array([seg.color for seg in singles], dtype=np.float32).reshape(-1, 4)]
        widths = [np.array([seg.width for seg in singles], dtype=float)]
        for seg in arrays:
            a = np.asarray(seg.p1, dtype=float).reshape(-1, 2)
            ends.append(np.hstack([a, np.asarray(seg.p2, dtype=float).reshape(-1, 2)]))
            colors.append(np.tile(np.asarray(seg.color, dtype=np.float32), (len(a), 1)))
            widths.append(np.full(len(a), float(seg.width)))
        ends = np.concatenate(ends)
        self.p1, self.p2 = ends[:, :2], ends[:, 2:]
        self.colors = np.concatenate(colors)
        self.widths = np.concatenate(widths)
        self.lo, self.hi = np.minimum(self.p1, self.p2), np.maximum(self.p1, self.p2)
        discs = [d for d in overlay.discs if d.kind in LOUPE_DISCS]
        centers = [
            np.array([d.center for d in discs if not isinstance(d, DiscArray)], dtype=float).reshape(-1, 2)
        ]
        disc_colors = [
            np.array([d.color for d in discs if not isinstance(d, DiscArray)], dtype=np.float32).reshape(
                -1, 4
            )
        ]
        for d in discs:
            if isinstance(d, DiscArray):
                c = np.asarray(d.centers, dtype=float).reshape(-1, 2)
                centers.append(c)
                disc_colors.append(np.tile(np.asarray(d.color, dtype=np.float32), (len(c), 1)))
        self.centers = np.concatenate(centers)
        self.disc_colors = np.concatenate(disc_colors)


def loupe_lines(marks, cursor, centre, zoom, reach, width_scale=0.75, least_width=1.0):
    """The marks near the cursor in loupe coordinates.

    marks: a :class:`LoupeMarks` (or an ui.overlay.Overlay, made into one); cursor (x, y) image pixels;
    centre: the loupe's centre (region pixels); zoom: loupe pixels per image pixel; reach: image pixels
    from the cursor within which a segment's bounding box or a disc's centre must lie. Returns (lines,
    handles): lines [(width px, pos (2N, 2), colour (2N, 4))] float32, widest first (halos under their
    lines), each line's width ``width_scale`` x its width in the editor, at least ``least_width``; handles
    [(centres (M, 2) region pixels, colour (4,))], one entry per colour.
    """
    if not isinstance(marks, LoupeMarks):
        marks = LoupeMarks(marks)
    ax, bx, ay, by = loupe_position(cursor, centre, zoom)
    c = np.asarray(cursor, dtype=float)
    near = np.all((marks.lo - reach < c) & (c < marks.hi + reach), axis=1)
    lines = []
    if near.any():
        idx = np.flatnonzero(near)
        widths = np.maximum(least_width, marks.widths[idx] * width_scale)
        for width in sorted(set(widths.tolist()), reverse=True):
            rows = idx[widths == width]
            pts = np.empty((2 * len(rows), 2))
            pts[0::2], pts[1::2] = marks.p1[rows], marks.p2[rows]
            pos = np.column_stack([pts[:, 0] * ax + bx, pts[:, 1] * ay + by]).astype(np.float32)
            lines.append((width, pos, np.repeat(marks.colors[rows], 2, axis=0)))
    handles = []
    close = np.all(np.abs(marks.centers - c) < reach, axis=1)
    if close.any():
        pts = marks.centers[close]
        cols = marks.disc_colors[close]
        region = np.column_stack([pts[:, 0] * ax + bx, pts[:, 1] * ay + by])
        for color in dict.fromkeys(map(tuple, cols.tolist())):
            same = np.all(cols == np.asarray(color, dtype=np.float32), axis=1)
            handles.append((region[same], color))
    return lines, handles


def pixel_quads(cursor, half, image_size, centre, zoom):
    """The image pixels the loupe shows, each a square: (pos (6M, 2) region pixels, texcoord (6M, 2)).

    cursor (x, y) image pixels; half: image pixels from the loupe's centre to its edge; image_size (W, H);
    centre, zoom as :func:`loupe_position`. Pixel (i, j) covers image [i, i + 1] x [j, j + 1]; all six
    vertices of its two triangles carry texture coordinates within PIXEL_SPREAD pixels of the pixel's centre
    ((i + 0.5) / W, 1 - (j + 0.5) / H; v runs up), so that the texture (sampled with any filter) gives that
    pixel's own colour over the whole square: the pixels are seen as they are, not interpolated, and an end
    can be placed on a pixel's edge or centre. Empty arrays when the loupe is off the image.
    """
    width, height = int(image_size[0]), int(image_size[1])
    i = np.arange(max(int(np.floor(cursor[0] - half)), 0), min(int(np.ceil(cursor[0] + half)), width))
    j = np.arange(max(int(np.floor(cursor[1] - half)), 0), min(int(np.ceil(cursor[1] + half)), height))
    if not len(i) or not len(j):
        return np.zeros((0, 2), dtype=np.float32), np.zeros((0, 2), dtype=np.float32)
    ii, jj = (a.ravel().astype(float) for a in np.meshgrid(i, j))
    ax, bx, ay, by = loupe_position(cursor, centre, zoom)
    x0, x1 = ii * ax + bx, (ii + 1.0) * ax + bx
    y0, y1 = jj * ay + by, (jj + 1.0) * ay + by  # image y down: y1 is the square's lower edge on screen
    corners = np.stack(
        [
            np.column_stack([x0, y1]),
            np.column_stack([x1, y1]),
            np.column_stack([x1, y0]),
            np.column_stack([x0, y1]),
            np.column_stack([x1, y0]),
            np.column_stack([x0, y0]),
        ],
        axis=1,
    )
    uv = np.column_stack([(ii + 0.5) / width, 1.0 - (jj + 0.5) / height])
    # the square's corners a hundredth of a pixel from the centre: the pixel's colour within 1% of its
    # neighbours', and texture coordinates that change across the square (with none, the texture's level
    # of detail is 0 / 0, which a software renderer samples as black)
    corner = np.array([[-1, -1], [1, -1], [1, 1], [-1, -1], [1, 1], [-1, 1]], dtype=float)  # (+x, +v)
    texcoord = uv[:, None, :] + corner[None, :, :] * (PIXEL_SPREAD / np.array([width, height]))
    return corners.reshape(-1, 2).astype(np.float32), texcoord.reshape(-1, 2).astype(np.float32)
