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


def loupe_position(cursor, centre, zoom):
    """The affine map (ax, bx, ay, by) of image pixels into region pixels of the loupe: (ax x + bx, ay y +
    by), image pixel ``cursor`` at region pixel ``centre``."""
    return (zoom, centre[0] - cursor[0] * zoom, -zoom, centre[1] + cursor[1] * zoom)


def _near(p1, p2, cursor, reach):
    """Mask of the segments p1 -> p2 ((N, 2) each) whose bounding box comes within ``reach`` of cursor."""
    lo = np.minimum(p1, p2) - reach
    hi = np.maximum(p1, p2) + reach
    c = np.asarray(cursor, dtype=float)
    return np.all((lo < c) & (c < hi), axis=1)


def loupe_lines(overlay, cursor, centre, zoom, reach, width_scale=0.75, least_width=1.0):
    """The marks near the cursor in loupe coordinates.

    overlay: an ui.overlay.Overlay; cursor (x, y) image pixels; centre: the loupe's centre (region pixels);
    zoom: loupe pixels per image pixel; reach: image pixels from the cursor within which a segment's
    bounding box or a disc's centre must lie. Returns (lines, handles): lines [(width px, pos (2N, 2),
    colour (2N, 4))] float32, widest first (halos under their lines), each line's width ``width_scale`` x
    its width in the editor, at least ``least_width``; handles [(centres (M, 2), colour (4,))] in region
    pixels.
    """
    affine = loupe_position(cursor, centre, zoom)
    ax, bx, ay, by = affine
    groups = {}
    for seg in overlay.segments:
        if seg.kind not in LOUPE_SEGMENTS:
            continue
        if isinstance(seg, SegmentArray):
            p1 = np.asarray(seg.p1, dtype=float).reshape(-1, 2)
            p2 = np.asarray(seg.p2, dtype=float).reshape(-1, 2)
        else:
            p1 = np.asarray([seg.p1], dtype=float)
            p2 = np.asarray([seg.p2], dtype=float)
        keep = _near(p1, p2, cursor, reach)
        if not keep.any():
            continue
        pts = np.empty((2 * int(keep.sum()), 2))
        pts[0::2], pts[1::2] = p1[keep], p2[keep]
        width = max(least_width, float(seg.width) * width_scale)
        groups.setdefault(width, []).append((pts, seg.color))
    lines = []
    for width in sorted(groups, reverse=True):
        pts = np.concatenate([p for p, _ in groups[width]])
        col = np.concatenate(
            [np.tile(np.asarray(c, dtype=np.float32), (len(p), 1)) for p, c in groups[width]]
        )
        pos = np.column_stack([pts[:, 0] * ax + bx, pts[:, 1] * ay + by]).astype(np.float32)
        lines.append((width, pos, col))
    handles = []
    for disc in overlay.discs:
        if disc.kind not in LOUPE_DISCS:
            continue
        if isinstance(disc, DiscArray):
            centers = np.asarray(disc.centers, dtype=float).reshape(-1, 2)
        else:
            centers = np.asarray([disc.center], dtype=float)
        keep = np.all(np.abs(centers - np.asarray(cursor, dtype=float)) < reach, axis=1)
        if keep.any():
            c = centers[keep]
            handles.append((np.column_stack([c[:, 0] * ax + bx, c[:, 1] * ay + by]), tuple(disc.color)))
    return lines, handles
