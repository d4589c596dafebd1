# SPDX-License-Identifier: GPL-3.0-or-later
"""The overlay's primitives packed into a few vertex arrays: one gpu batch per primitive kind per frame.

The draw callback used to make one batch per run of same-coloured segments and one per dot: about 117
batches per frame with 30 snapped lines, most of the callback's time. Here every primitive carries its own
colour per vertex, so all segments of one width are one LINES batch (the polyline shader's width is a
uniform), all filled discs one TRIS batch, all rings of one width one LINES batch. Positions are mapped to
region pixels by one affine map for all of them at once (numpy), so the cost grows with the number of
vertices, not of Python calls.

Drawing order: segments, then filled discs, then rings, then labels (as ui.overlay.Overlay lists them).
Among segments, the extension lines go first (under the marks); the others are drawn widest first, so that
every halo and shadow (wider than its line) lies under its line. Segments of one width keep their order.

Array primitives (``SegmentArray``, ``DiscArray``) hold many segments or discs of one colour as numpy
arrays: the edge points of snapped lines are thousands of them, and a Python object each would cost more
than drawing them.

No bpy here: blender/overlay.py hands the arrays to gpu (batch_for_shader accepts them as they are).
"""

import math
from dataclasses import dataclass, field

import numpy as np

# Segment kinds drawn before all others, under the marks.
UNDER_KINDS = ("extension", "rejected_segment")  # rejected_segment: the line detection's (detect_ops)
# Triangles per filled disc and segments per ring, by radius in screen pixels: dots need no round outline.
SMALL_DISC_PX = 3.0
SMALL_DISC_SIDES = 6
DISC_SIDES = 12
RING_SIDES = 12  # a 4-7 px handle or marker: 12 sides look round, and software GL draws half


@dataclass(frozen=True)
class SegmentArray:
    """Many segments of one colour and width: p1, p2 (N, 2) image pixels."""

    p1: np.ndarray
    p2: np.ndarray
    color: tuple
    width: float
    kind: str


@dataclass(frozen=True)
class DiscArray:
    """Many filled discs (or rings) of one colour and radius: centers (N, 2) image pixels."""

    centers: np.ndarray
    radius: float
    color: tuple
    kind: str
    filled: bool = True
    ring_width: float = 1.5


@dataclass
class Batches:
    """Vertex arrays in region pixels, float32, in drawing order.

    lines, rings: [(width px, pos (2N, 2), color (2N, 4))]; tris: (pos (3M, 2), color (3M, 4)) or None;
    labels: [(x, y, text, size px, color)].
    """

    lines: list = field(default_factory=list)
    tris: tuple | None = None
    rings: list = field(default_factory=list)
    labels: list = field(default_factory=list)

    @property
    def batch_count(self):
        """gpu batches needed to draw this (labels are blf text, not batches)."""
        return len(self.lines) + (1 if self.tris is not None else 0) + len(self.rings)


def _unit_circle(sides):
    t = np.arange(sides) * (2.0 * math.pi / sides)
    return np.column_stack([np.cos(t), np.sin(t)])


_CIRCLES = {}


def _circle(sides):
    """(unit circle (sides, 2), the same rolled by one) of a polygon of ``sides``, made once."""
    c = _CIRCLES.get(sides)
    if c is None:
        ring = _unit_circle(sides)
        c = _CIRCLES[sides] = (ring, np.roll(ring, -1, axis=0))
    return c


class _Groups:
    """Vertex and colour chunks keyed by a drawing key, concatenated once at the end."""

    def __init__(self):
        self.pos = {}
        self.col = {}
        self.order = []

    def add(self, key, pos, color, count):
        if key not in self.pos:
            self.pos[key] = []
            self.col[key] = []
            self.order.append(key)
        self.pos[key].append(pos)
        self.col[key].append((color, count))

    def arrays(self, key, affine=None, keep=False):
        """(pos, colour) arrays of a key, float32 (pos in float64 with ``keep``: image pixels to be mapped
        later); a chunk's colour is one RGBA for all of its vertices or an array with one RGBA per vertex.
        With ``affine`` the chunks hold image pixels, mapped here all at once."""
        chunks = self.pos[key]
        pos = chunks[0] if len(chunks) == 1 else np.concatenate(chunks)
        if affine is not None:
            pos = _map(pos, affine)
        if not keep:
            pos = pos.astype(np.float32, copy=False)
        col = np.empty((len(pos), 4), dtype=np.float32)
        start = 0
        for color, count in self.col[key]:
            col[start : start + count] = color
            start += count
        return pos, col


def _map(points, affine):
    """(N, 2) image pixels -> region pixels with affine (ax, bx, ay, by): (ax x + bx, ay y + by)."""
    ax, bx, ay, by = affine
    out = np.empty((len(points), 2))
    out[:, 0] = points[:, 0] * ax + bx
    out[:, 1] = points[:, 1] * ay + by
    return out


def _segment_points(segments):
    """Interleaved endpoints (2N, 2) of Segment objects."""
    return np.array([(*s.p1, *s.p2) for s in segments], dtype=float).reshape(-1, 2)


@dataclass
class Prepared:
    """An overlay packed before the view's affine map (:func:`prepare_overlay`): what a pan or a zoom keeps.

    lines: [(width px, pos (2N, 2) image px, colour (2N, 4))]; tris: (centres (M, 2) image px, offsets
    (M, 2) screen px, colour (M, 4)) or None; rings: [(width px, centres, offsets, colour)]; labels: [(x, y
    image px, dx, dy screen px, text, size px, colour)].
    """

    lines: list = field(default_factory=list)
    tris: tuple | None = None
    rings: list = field(default_factory=list)
    labels: list = field(default_factory=list)


def pack_overlay(overlay, affine, ui_scale=1.0):
    """The Batches that draw ``overlay`` (ui.overlay.Overlay; its lists may also hold SegmentArray and
    DiscArray) in a region where image pixel (x, y) lies at region pixel (ax x + bx, ay y + by), with
    affine = (ax, bx, ay, by). Widths and radii (screen pixels) are multiplied by ui_scale."""
    return map_prepared(prepare_overlay(overlay, ui_scale), affine)


def map_prepared(prepared, affine):
    """The Batches of a :class:`Prepared` overlay in the view ``affine`` (see :func:`pack_overlay`): one
    affine map of all positions and the discs' screen offsets added, in numpy."""
    out = Batches()
    for width, pos, col in prepared.lines:
        out.lines.append((width, _map(pos, affine).astype(np.float32), col))
    if prepared.tris is not None:
        centres, offsets, col = prepared.tris
        out.tris = ((_map(centres, affine) + offsets).astype(np.float32), col)
    for width, centres, offsets, col in prepared.rings:
        out.rings.append((width, (_map(centres, affine) + offsets).astype(np.float32), col))
    ax, bx, ay, by = affine
    for x, y, dx, dy, text, size, color in prepared.labels:
        out.labels.append((ax * x + bx + dx, ay * y + by + dy, text, size, color))
    return out


def prepare_overlay(overlay, ui_scale=1.0):
    """The :class:`Prepared` batches of ``overlay``: the segments grouped by drawing key (extension lines
    first, then widest first), each disc's fan or ring as its centre repeated plus screen offsets."""
    out = Prepared()
    lines = _Groups()
    run_key, run = None, []

    def flush():
        if not run:
            return
        pos = _segment_points(run)
        # one chunk per run of one colour keeps the colour fill cheap
        start = 0
        for color, n in _colour_runs(run):
            lines.add(run_key, pos[start : start + 2 * n], color, 2 * n)
            start += 2 * n
        run.clear()

    for seg in overlay.segments:
        key = (0 if seg.kind in UNDER_KINDS else 1, -float(seg.width) * ui_scale)
        if isinstance(seg, SegmentArray):
            flush()
            p1 = np.asarray(seg.p1, dtype=float).reshape(-1, 2)
            p2 = np.asarray(seg.p2, dtype=float).reshape(-1, 2)
            if len(p1):
                pts = np.empty((2 * len(p1), 2))
                pts[0::2] = p1
                pts[1::2] = p2
                lines.add(key, pts, seg.color, len(pts))
            run_key = None
            continue
        if key != run_key:
            flush()
            run_key = key
        run.append(seg)
    flush()

    tris, rings = _Groups(), _Groups()
    tri_offsets, ring_offsets = {}, {}
    for shape, centers, colors in _disc_runs(overlay.discs):
        filled, radius, ring_width = shape
        radius *= ui_scale
        if filled:
            sides = SMALL_DISC_SIDES if radius < SMALL_DISC_PX * ui_scale else DISC_SIDES
            ring, rolled = _circle(sides)
            # a fan of `sides` triangles per disc: (centre, ring k, ring k + 1)
            shape_offsets = np.zeros((sides, 3, 2))
            shape_offsets[:, 1] = radius * ring
            shape_offsets[:, 2] = radius * rolled
            key, target, offsets = 0, tris, tri_offsets
        else:
            ring, rolled = _circle(RING_SIDES)
            shape_offsets = np.empty((RING_SIDES, 2, 2))
            shape_offsets[:, 0] = radius * ring
            shape_offsets[:, 1] = radius * rolled
            key, target, offsets = -ring_width * ui_scale, rings, ring_offsets
        per_disc = shape_offsets.shape[0] * shape_offsets.shape[1]
        n = len(centers)
        color = colors if not isinstance(colors, np.ndarray) else np.repeat(colors, per_disc, axis=0)
        target.add(key, np.repeat(centers, per_disc, axis=0), color, n * per_disc)
        offsets.setdefault(key, []).append(np.tile(shape_offsets.reshape(-1, 2), (n, 1)))

    for key in sorted(lines.order):
        pos, col = lines.arrays(key, keep=True)
        out.lines.append((-key[1], pos, col))
    if tris.order:
        centres, col = tris.arrays(0, keep=True)
        out.tris = (centres, np.concatenate(tri_offsets[0]), col)
    for key in sorted(rings.order):
        centres, col = rings.arrays(key, keep=True)
        out.rings.append((-key, centres, np.concatenate(ring_offsets[key]), col))
    for label in overlay.labels:
        x, y = label.position
        out.labels.append(
            (
                float(x),
                float(y),
                label.offset[0] * ui_scale,
                label.offset[1] * ui_scale,
                label.text,
                label.size * ui_scale,
                label.color,
            )
        )
    return out


def _disc_runs(discs):
    """Consecutive discs of one shape (filled, radius, ring width) as ((shape), centers (N, 2), colour):
    one RGBA for a DiscArray, an (N, 4) array for a run of single discs (handles of several colours)."""
    run_shape, centers, colors = None, [], []

    def done():
        if not centers:
            return None
        uniform = all(c == colors[0] for c in colors)
        return (run_shape, np.asarray(centers, dtype=float), colors[0] if uniform else np.asarray(colors))

    for disc in discs:
        shape = (bool(disc.filled), float(disc.radius), float(disc.ring_width))
        if isinstance(disc, DiscArray):
            out = done()
            if out is not None:
                yield out
            run_shape, centers, colors = None, [], []
            pts = np.asarray(disc.centers, dtype=float).reshape(-1, 2)
            if len(pts):
                yield shape, pts, disc.color
            continue
        if shape != run_shape:
            out = done()
            if out is not None:
                yield out
            run_shape, centers, colors = shape, [], []
        centers.append(disc.center)
        colors.append(tuple(disc.color))
    out = done()
    if out is not None:
        yield out


def _colour_runs(segments):
    """[(colour, count)] of consecutive segments of the same colour."""
    runs = []
    last, count = None, 0
    for s in segments:
        if s.color != last:
            if count:
                runs.append((last, count))
            last, count = s.color, 0
        count += 1
    if count:
        runs.append((last, count))
    return runs


@dataclass
class ImageBatches:
    """Vertex arrays in IMAGE pixels, for a layer drawn through the view's affine map on the gpu (a pan or
    zoom then changes a uniform, not the vertices).

    lines: [(width px, pos (2N, 2) image px, colour (2N, 4))]; tris: (pos (3M, 2) image px, offset (3M, 2)
    screen px from the disc's centre, colour (3M, 4)) or None. float32.
    """

    lines: list = field(default_factory=list)
    tris: tuple | None = None

    @property
    def batch_count(self):
        return len(self.lines) + (1 if self.tris is not None else 0)


def image_space_packable(overlay):
    """True when every primitive of ``overlay`` can be drawn from :func:`pack_image_space`: segments and
    filled discs, no rings and no labels (the snapped lines' edge points)."""
    return not overlay.labels and all(d.filled for d in overlay.discs)


def pack_image_space(overlay, ui_scale=1.0):
    """The :class:`ImageBatches` of an overlay of segments and filled discs (:func:`image_space_packable`):
    the same batches as :func:`pack_overlay` before its affine map, each disc's fan as its centre (image
    pixels) plus offsets of its radius (screen pixels, times ui_scale)."""
    out = ImageBatches()
    identity = (1.0, 0.0, 1.0, 0.0)
    packed = pack_overlay(_Segments(overlay.segments), identity, ui_scale)
    out.lines = packed.lines
    # the runs of one shape together: one repeat and one tile for all their discs
    runs = {}
    for shape, centers, colors in _disc_runs(overlay.discs):
        if not shape[0]:
            raise ValueError("pack_image_space draws filled discs only")
        if not isinstance(colors, np.ndarray):
            colors = np.asarray(colors, dtype=float).reshape(1, 4).repeat(len(centers), axis=0)
        runs.setdefault(shape, []).append((centers, colors))
    centres, offsets, colours = [], [], []
    for (_, radius, _), parts in runs.items():
        radius *= ui_scale
        sides = SMALL_DISC_SIDES if radius < SMALL_DISC_PX * ui_scale else DISC_SIDES
        ring, rolled = _circle(sides)
        fan = np.zeros((sides, 3, 2))
        fan[:, 1] = radius * ring
        fan[:, 2] = radius * rolled
        centers = np.concatenate([c for c, _ in parts])
        colors = np.concatenate([c for _, c in parts])
        centres.append(np.repeat(centers, 3 * sides, axis=0))
        offsets.append(np.tile(fan.reshape(-1, 2), (len(centers), 1)))
        colours.append(np.repeat(colors, 3 * sides, axis=0))
    if centres:
        out.tris = tuple(np.concatenate(a).astype(np.float32) for a in (centres, offsets, colours))
    return out


@dataclass
class _Segments:
    """The segments of an overlay alone, for pack_overlay."""

    segments: list
    discs: list = field(default_factory=list)
    labels: list = field(default_factory=list)
