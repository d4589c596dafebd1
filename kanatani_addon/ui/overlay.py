# SPDX-License-Identifier: GPL-3.0-or-later
"""What the Image Editor overlay draws (pure geometry), and the gpu callback that draws it.

:func:`build_overlay` turns the marks (:class:`~.tool.Marks`), the last result (a dict of
docs/problem-schema.md) and the tool's transient :class:`~.tool.Preview` into an :class:`Overlay`: segments,
discs and labels with positions in image pixels (top-left origin, y down) and sizes in screen pixels. It draws

* the marked lines coloured by their set's scene axis (X red, Y green, Z blue, Blender's axis colours), with
  endpoint handles, the hovered and the selected line highlighted;
* each line extended toward its set's vanishing point (before a solve: the line itself, extended across the
  image), the vanishing points and the horizon when they are within :func:`default_extent` of the image;
* the grid points P1..P9 with their labels and the board lines between them, and the next point to place;
* after a solve, the board (grid mode) or the scene axes and the unit square of the X-Y plane (line sets)
  reprojected through the solved camera, so that a misfit between the marks and the solution is visible;
* for lines snapped to the image edges (snap_ops.py), the measured edge points as dots and each point's
  residual (its distance from the snapped line) as a tick along the line's normal, magnified (20 x by
  default, a preference), so that a bent edge (lens distortion) or a stray point shows at a glance.

With known lens distortion (the result's "lens_distortion"), everything taken from the result is in the
undistorted (pinhole) image; :class:`LensMap` maps it into the photo, where the marks are: straight result
lines become curves, drawn as short segments. The marks are drawn where they are.

No bpy or gpu here: the same geometry is drawn on screen by blender/overlay.py (gpu + blf, a
``SpaceImageEditor`` draw handler) and rasterised into a PNG by :mod:`.raster`.
"""

import math
from dataclasses import dataclass, field

import numpy as np

from ..nvector.distortion import distort_pixels, fold_radius, radial_profile, undistort_pixels
from ..nvector.errors import CalibrationError
from ..nvector.pose import camera_to_pixels, scene_to_camera
from .batching import DiscArray, SegmentArray
from .tool import GRID_POINT_COUNT, Marks, Preview

# Blender's default theme axis colours (Preferences > Themes > User Interface > Axis X/Y/Z).
AXIS_COLORS = {
    "X": (1.0, 0.2, 0.322, 1.0),
    "Y": (0.545, 0.863, 0.0, 1.0),
    "Z": (0.157, 0.565, 1.0, 1.0),
}
NEUTRAL = (0.9, 0.9, 0.9, 1.0)
WHITE = (1.0, 1.0, 1.0, 1.0)
GRID_COLOR = (1.0, 0.72, 0.1, 1.0)
HORIZON_COLOR = (1.0, 0.9, 0.35, 1.0)
BOARD_COLOR = (0.2, 1.0, 1.0, 1.0)
REFERENCE_COLOR = (1.0, 0.55, 1.0, 1.0)
SHADOW = (0.0, 0.0, 0.0, 0.75)
EDGE_POINT_COLOR = (1.0, 1.0, 1.0, 0.9)
RESIDUAL_COLOR = (1.0, 0.6, 0.1, 0.95)
RESIDUAL_MAGNIFICATION = 20.0
# Lines that miss their vanishing point (nvector.line_test: beyond the 99.9% point), and excluded ones.
FLAGGED_COLOR = (1.0, 0.2, 0.75, 1.0)
EXCLUDED_ALPHA = 0.35

# Fig. 8 of the paper: P1 P2 P3 / P8 P9 P4 / P7 P6 P5 as (column, row) of the 3x3 diagram, and the scene
# coordinates of each point in squares (origin P9, X along P9->P4, Y along P9->P2).
GRID_CELL = ((0, 0), (1, 0), (2, 0), (2, 1), (2, 2), (1, 2), (0, 2), (0, 1), (1, 1))
GRID_SCENE = ((-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1), (-1, 0), (0, 0))
# The six board lines (index triples into P1..P9), three along X (rows) and three along Y (columns).
GRID_ROWS = ((0, 1, 2), (7, 8, 3), (6, 5, 4))
GRID_COLUMNS = ((0, 7, 6), (1, 8, 5), (2, 3, 4))


def axis_color(axis, alpha=1.0):
    """RGBA of a scene axis 'X', 'Y' or 'Z' (anything else: a neutral grey), with the given alpha."""
    r, g, b, _ = AXIS_COLORS.get(str(axis).upper(), NEUTRAL)
    return (r, g, b, float(alpha))


def _fade(color, factor):
    return (color[0], color[1], color[2], color[3] * factor)


# --- drawable primitives ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Segment:
    """A straight segment p1 -> p2 in image pixels; width in screen pixels; kind names what it is."""

    p1: tuple
    p2: tuple
    color: tuple
    width: float
    kind: str


@dataclass(frozen=True)
class Disc:
    """A point marker: centre in image pixels, radius in screen pixels; filled disc or ring (ring_width)."""

    center: tuple
    radius: float
    color: tuple
    kind: str
    filled: bool = True
    ring_width: float = 1.5


@dataclass(frozen=True)
class Label:
    """Text anchored at ``position`` (image pixels), shifted by ``offset`` screen pixels (+x right, +y UP)."""

    position: tuple
    text: str
    color: tuple
    kind: str
    offset: tuple = (0.0, 0.0)
    size: float = 13.0


@dataclass
class Overlay:
    """Everything to draw, in drawing order (segments, then discs, then labels).

    grid_diagram: in grid mode, nine (text, column, row, state) entries of the numbering diagram, state one
    of 'set', 'next', 'unset'; empty in lines mode. cursor: the tool's effective cursor (pixels) or None.
    """

    segments: list = field(default_factory=list)
    discs: list = field(default_factory=list)
    labels: list = field(default_factory=list)
    grid_diagram: list = field(default_factory=list)
    cursor: tuple | None = None

    def of_kind(self, kind):
        """All primitives (segments, discs, labels) whose kind is ``kind``, arrays of them (the edge points)
        as single ones."""
        return [p for p in expand(self.segments, self.discs, self.labels) if p.kind == kind]


def expand(*lists):
    """The primitives of the lists in order, each SegmentArray and DiscArray as its Segments and Discs (for
    the raster export and tests; the draw callback packs the arrays as they are)."""
    for items in lists:
        for p in items:
            if isinstance(p, SegmentArray):
                for a, b in zip(np.asarray(p.p1).tolist(), np.asarray(p.p2).tolist(), strict=True):
                    yield Segment(tuple(a), tuple(b), p.color, p.width, p.kind)
            elif isinstance(p, DiscArray):
                for c in np.asarray(p.centers).tolist():
                    yield Disc(tuple(c), p.radius, p.color, p.kind, p.filled, p.ring_width)
            else:
                yield p


@dataclass(frozen=True)
class Style:
    """Sizes in screen pixels (the raster export scales them with the image)."""

    line_width: float = 2.0
    active_line_width: float = 2.5
    hover_line_width: float = 4.0
    extension_width: float = 1.0
    extension_alpha: float = 0.55
    handle_radius: float = 4.0  # = ui.tool.HANDLE_RADIUS_PX: a press grabs what is drawn
    grid_radius: float = 5.0
    vanishing_radius: float = 7.0
    board_width: float = 1.5
    axis_width: float = 3.0
    label_size: float = 13.0
    edge_point_radius: float = 1.5
    residual_width: float = 1.0


# --- clipping ---------------------------------------------------------------------------------------------


def default_extent(image_size, margin=1.0):
    """The clip rectangle (xmin, ymin, xmax, ymax) in pixels: the image grown by ``margin`` x its size."""
    width, height = float(image_size[0]), float(image_size[1])
    return (-margin * width, -margin * height, (1.0 + margin) * width, (1.0 + margin) * height)


def union_extent(a, b):
    """The smallest rectangle containing rectangles ``a`` and ``b`` (xmin, ymin, xmax, ymax)."""
    return (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))


def inside(point, rect):
    """True when the point (x, y) lies in the closed rectangle (xmin, ymin, xmax, ymax)."""
    return rect[0] <= point[0] <= rect[2] and rect[1] <= point[1] <= rect[3]


def clip_parametric(p, d, t0, t1, rect):
    """Clip the points p + t d, t in [t0, t1], to ``rect`` (Liang-Barsky); returns (t0', t1') or None."""
    for delta, lo, hi, start in ((d[0], rect[0], rect[2], p[0]), (d[1], rect[1], rect[3], p[1])):
        if abs(delta) < 1e-15:
            if start < lo or start > hi:
                return None
            continue
        ta, tb = (lo - start) / delta, (hi - start) / delta
        if ta > tb:
            ta, tb = tb, ta
        t0, t1 = max(t0, ta), min(t1, tb)
        if t0 > t1:
            return None
    return t0, t1


def clip_segment(p, q, rect):
    """The part of segment p -> q inside ``rect`` as (p', q'), or None when it misses the rectangle."""
    d = (q[0] - p[0], q[1] - p[1])
    span = clip_parametric(p, d, 0.0, 1.0, rect)
    if span is None:
        return None
    (a, b) = span
    return (p[0] + a * d[0], p[1] + a * d[1]), (p[0] + b * d[0], p[1] + b * d[1])


def clip_line(point, direction, rect):
    """The part of the infinite line through ``point`` along ``direction`` inside ``rect``, or None."""
    norm = math.hypot(direction[0], direction[1])
    if norm < 1e-15:
        return None
    d = (direction[0] / norm, direction[1] / norm)
    big = 1e15
    span = clip_parametric(point, d, -big, big, rect)
    if span is None:
        return None
    a, b = span
    return (point[0] + a * d[0], point[1] + a * d[1]), (point[0] + b * d[0], point[1] + b * d[1])


def clip_ray(point, direction, rect):
    """The part of the half-line point + t direction (t >= 0) inside ``rect``, or None."""
    norm = math.hypot(direction[0], direction[1])
    if norm < 1e-15:
        return None
    d = (direction[0] / norm, direction[1] / norm)
    span = clip_parametric(point, d, 0.0, 1e15, rect)
    if span is None:
        return None
    a, b = span
    return (point[0] + a * d[0], point[1] + a * d[1]), (point[0] + b * d[0], point[1] + b * d[1])


# --- reading a result -------------------------------------------------------------------------------------


def _finite(values):
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        return None
    return arr if np.all(np.isfinite(arr)) else None


def result_intrinsics(result, image_size):
    """(f, (cx, cy)) of a result: focal length (pixels) and principal point; None without a focal length."""
    if not isinstance(result, dict):
        return None
    f = _finite(result.get("focal_px"))
    if f is None or f.shape != () or f <= 0:
        return None
    pp = _finite(result.get("principal_point", (image_size[0] / 2.0, image_size[1] / 2.0)))
    if pp is None or pp.shape != (2,):
        pp = np.array([image_size[0] / 2.0, image_size[1] / 2.0])
    return float(f), (float(pp[0]), float(pp[1]))


def vanishing_point(result, key, image_size):
    """The vanishing point of set ``key`` ('x', 'y', 'z') of a result.

    Returns ('point', (x, y)) in pixels, ('direction', (dx, dy)) for a point at infinity (the image direction
    of the parallel lines), or None when the result has no such vanishing point. Uses ``image_px`` and falls
    back to the N-vector m: the image point is c + f (m_x, m_y) / m_z (Eq. 10 inverted).
    """
    if not isinstance(result, dict):
        return None
    entry = (result.get("vanishing_points") or {}).get(key)
    if not isinstance(entry, dict):
        return None
    px = _finite(entry.get("image_px")) if entry.get("image_px") is not None else None
    if px is not None and px.shape == (2,):
        return "point", (float(px[0]), float(px[1]))
    m = _finite(entry.get("nvector"))
    intr = result_intrinsics(result, image_size)
    if m is None or m.shape != (3,) or intr is None:
        return None
    f, (cx, cy) = intr
    if abs(m[2]) > 1e-12 * float(np.linalg.norm(m)):
        return "point", (cx + f * m[0] / m[2], cy + f * m[1] / m[2])
    if math.hypot(m[0], m[1]) < 1e-12:
        return None
    return "direction", (float(m[0]), float(m[1]))


def horizon_line(result, image_size):
    """The horizon (vanishing line of the X-Y plane) as (point, direction) in pixels, or None.

    From ``horizon.nvector`` n: the image points p with n . (p_x - c_x, p_y - c_y, f) = 0 (Eq. 11). Without a
    horizon entry it is m_x x m_y of the X and Y vanishing points. None when it is at infinity.
    """
    intr = result_intrinsics(result, image_size)
    if intr is None:
        return None
    f, (cx, cy) = intr
    n = None
    horizon = result.get("horizon")
    if isinstance(horizon, dict):
        n = _finite(horizon.get("nvector"))
    if n is None or n.shape != (3,):
        vps = result.get("vanishing_points") or {}
        mx = _finite((vps.get("x") or {}).get("nvector"))
        my = _finite((vps.get("y") or {}).get("nvector"))
        if mx is None or my is None or mx.shape != (3,) or my.shape != (3,):
            return None
        n = np.cross(mx, my)
    a, b, c = float(n[0]), float(n[1]), float(n[2]) * f
    norm2 = a * a + b * b
    if norm2 < 1e-18 * max(c * c, 1e-300) or norm2 == 0.0:
        return None
    # the point of the line nearest the principal point, and the line's direction
    point = (cx - c * a / norm2, cy - c * b / norm2)
    return point, (-b, a)


def solved_camera(result):
    """(R (3, 3), h (3,)) of a result: the paper's R (rows e1, e2, e3 in camera coordinates, Eq. 4) and the
    camera position h in scene units (Eq. 5; from camera_matrix_world when camera_position is null).
    None when the result has no rotation or no position.
    """
    if not isinstance(result, dict):
        return None
    rot = _finite(result.get("rotation"))
    if rot is None or rot.shape != (3, 3):
        return None
    h = None
    if result.get("camera_position") is not None:
        h = _finite(result.get("camera_position"))
    if h is None or h.shape != (3,):
        matrix = result.get("camera_matrix_world")
        mw = _finite(matrix) if matrix is not None else None
        if mw is None or mw.shape != (4, 4):
            return None
        h = mw[:3, 3]
    return rot, h


def project_segment(a, b, rotation, position, f, principal_point, near):
    """Image segment of the scene segment a -> b (3,) clipped to depth >= near; None when it is all behind.

    The camera frame and the pinhole are nvector.pose's (scene_to_camera, camera_to_pixels).
    """
    cam = scene_to_camera(rotation, position, [a, b])
    za, zb = cam[0, 2], cam[1, 2]
    if za < near and zb < near:
        return None
    ca, cb = cam[0], cam[1]
    if za < near:
        ca = ca + (near - za) / (zb - za) * (cb - ca)
    elif zb < near:
        cb = cb + (near - zb) / (za - zb) * (ca - cb)
    pa, pb = camera_to_pixels(f, principal_point, np.array([ca, cb]))
    return tuple(pa), tuple(pb)


def nice_length(value):
    """The largest of 1, 2, 5 x 10^k not above ``value`` (> 0): a round scene length for axes and grids."""
    if not value > 0 or not math.isfinite(value):
        return 1.0
    exponent = math.floor(math.log10(value))
    base = 10.0**exponent
    for step in (5.0, 2.0, 1.0):
        if step * base <= value * (1 + 1e-12):
            return step * base
    return base


# --- lens distortion --------------------------------------------------------------------------------------

# Straight result lines are curves in a distorted photo; each visible stretch is drawn as this many short
# segments, chords of the true curve: within 0.15 px of it on the photo and 0.5 px out in the margin for the
# strong lenses of test_lens_overlay.py.
LENS_SEGMENTS = 64


@dataclass(frozen=True)
class LensMap:
    """The radial lens distortion of a result, from the undistorted (pinhole) image into the photo.

    focal_px: f in pixels; principal_point (cx, cy): the centre of distortion; coefficients (k1, k2, k3) of
    the polynomial x_d = x_u (1 + k1 r^2 + k2 r^4 + k3 r^6) in coordinates normalised by f
    (nvector/distortion.py); radius: the largest distance from the principal point, in undistorted pixels,
    that is drawn: where the photo reaches the clip rectangle, or the fold radius when that comes first.
    """

    focal_px: float
    principal_point: tuple
    coefficients: tuple
    radius: float

    def distort(self, points):
        """(N, 2) undistorted pixels -> (N, 2) pixels of the photo."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        return distort_pixels(pts, self.principal_point, self.focal_px, self.coefficients)

    def undistort(self, points):
        """(N, 2) pixels of the photo (marks) -> (N, 2) undistorted pixels, or None where the polynomial
        folds over (the marks cannot be undistorted; the solve refuses them too)."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        try:
            return undistort_pixels(pts, self.principal_point, self.focal_px, self.coefficients)
        except CalibrationError:
            return None

    def covers(self, point):
        """True when the undistorted point lies within :attr:`radius` of the principal point."""
        cx, cy = self.principal_point
        return math.hypot(point[0] - cx, point[1] - cy) <= self.radius

    def bounds(self):
        """The square (xmin, ymin, xmax, ymax) around the drawn disc, in undistorted pixels: the clip
        rectangle for straight lines before they are curved."""
        cx, cy = self.principal_point
        return (cx - self.radius, cy - self.radius, cx + self.radius, cy + self.radius)


def result_lens(result, image_size, rect):
    """The :class:`LensMap` of a result with non-zero "lens_distortion", else None (a pinhole result).

    rect: the clip rectangle in photo pixels; the map's radius is the undistorted radius whose photo reaches
    the farthest corner of rect, or the fold radius (nvector.distortion.fold_radius) when that is smaller.
    """
    if not isinstance(result, dict) or not isinstance(result.get("lens_distortion"), dict):
        return None
    entry = result["lens_distortion"]
    k = _finite([entry.get(name, 0.0) for name in ("k1", "k2", "k3")])
    intr = result_intrinsics(result, image_size)
    if k is None or k.shape != (3,) or not np.any(k) or intr is None:
        return None
    f, (cx, cy) = intr
    coefficients = (float(k[0]), float(k[1]), float(k[2]))
    reach = max(math.hypot(x - cx, y - cy) for x in (rect[0], rect[2]) for y in (rect[1], rect[3])) / f
    fold = fold_radius(coefficients)
    # the undistorted radius whose photo is at `reach`: r_d increases on [0, fold), so bisect there
    hi = fold if math.isfinite(fold) else max(reach, 1.0)
    while not math.isfinite(fold) and radial_profile(hi, coefficients) < reach:
        hi *= 2.0
    if radial_profile(hi, coefficients) <= reach:
        radius = fold * (1.0 - 1e-9)
    else:
        lo = 0.0
        while hi - lo > 1e-15 * hi:
            mid = 0.5 * (lo + hi)
            if radial_profile(mid, coefficients) < reach:
                lo = mid
            else:
                hi = mid
        radius = hi
    return LensMap(f, (cx, cy), coefficients, radius * f)


def lens_curves(starts, ends, lens, rect, segments=LENS_SEGMENTS):
    """The photos of N straight undistorted segments starts[i] -> ends[i] ((N, 2) pixels each), all at once.

    Returns a list of N (a (M_i, 2), b (M_i, 2)) arrays: the short segments a[k] -> b[k] of each curve, in
    photo pixels. Each segment is first cut to the disc the lens map draws (:attr:`LensMap.radius`); that
    part is sampled at ``segments`` + 1 evenly spaced points, all of them mapped by one distortion call, so
    every returned endpoint is exactly the photo of a point of its segment. Pieces with both ends outside
    ``rect`` are left out (M_i = 0 for a curve that misses rect or the disc).
    """
    p = np.asarray(starts, dtype=float).reshape(-1, 2)
    d = np.asarray(ends, dtype=float).reshape(-1, 2) - p
    n = len(p)
    empty = (np.zeros((0, 2)), np.zeros((0, 2)))
    if n == 0:
        return []
    c = np.asarray(lens.principal_point, dtype=float)
    # |p + t d - c|^2 = radius^2, per segment
    a = np.einsum("ij,ij->i", d, d)
    w = p - c
    b = np.einsum("ij,ij->i", w, d)
    with np.errstate(all="ignore"):
        disc = b * b - a * (np.einsum("ij,ij->i", w, w) - lens.radius**2)
        root = np.sqrt(np.where(disc > 0.0, disc, 0.0))
        safe = np.where(a >= 1e-24, a, 1.0)
        t0 = np.maximum(0.0, (-b - root) / safe)
        t1 = np.minimum(1.0, (-b + root) / safe)
    ok = (a >= 1e-24) & (disc > 0.0) & (t1 > t0)
    out = [empty] * n
    rows = np.flatnonzero(ok)
    if not len(rows):
        return out
    # np.linspace(t0, t1, segments + 1) of every kept segment: t0 + k (t1 - t0) / segments, the last one t1
    k = np.arange(segments + 1, dtype=float)
    t = t0[rows, None] + ((t1[rows] - t0[rows]) / segments)[:, None] * k[None, :]
    t[:, -1] = t1[rows]
    photo = lens.distort((p[rows, None, :] + t[:, :, None] * d[rows, None, :]).reshape(-1, 2))
    photo = photo.reshape(len(rows), segments + 1, 2)
    shown = (
        (photo[..., 0] >= rect[0])
        & (photo[..., 0] <= rect[2])
        & (photo[..., 1] >= rect[1])
        & (photo[..., 1] <= rect[3])
    )
    piece = shown[:, :-1] | shown[:, 1:]
    for r, row in enumerate(rows.tolist()):
        keep = piece[r]
        out[row] = (photo[r, :-1][keep], photo[r, 1:][keep])
    return out


def lens_curve(p, q, lens, rect, segments=LENS_SEGMENTS):
    """The photo of the straight undistorted segment p -> q as short segments [(a, b), ...] in photo pixels
    (:func:`lens_curves` of one segment, as tuples)."""
    a, b = lens_curves([p], [q], lens, rect, segments)[0]
    return list(zip(map(tuple, a.tolist()), map(tuple, b.tolist()), strict=True))


def _curve_primitive(curve, color, width, kind):
    """A lens curve (a (M, 2), b (M, 2)) as one SegmentArray (None when empty): tens of short segments
    that the draw callback packs without a Python object each."""
    a, b = curve
    return SegmentArray(a, b, color, width, kind) if len(a) else None


def _pieces(part, lens, rect):
    """What to draw of a straight result segment ``part`` ((x, y), (x, y)) or None: the segment clipped to
    rect without a lens map (exactly as a pinhole result: a list of one (p, q) or none), else its curve in
    the photo as arrays (a (M, 2), b (M, 2)) (:func:`lens_curves`)."""
    if part is None:
        return []
    if lens is None:
        clipped = clip_segment(part[0], part[1], rect)
        return [] if clipped is None else [clipped]
    curve = lens_curves([part[0]], [part[1]], lens, rect)[0]
    return curve if len(curve[0]) else []


def _emit(out, pieces, color, width, kind):
    """Append what :func:`_pieces` gave: Segments of a pinhole result, one SegmentArray of a curve."""
    if isinstance(pieces, tuple):
        out.segments.append(SegmentArray(pieces[0], pieces[1], color, width, kind))
    else:
        out.segments.extend(Segment(seg[0], seg[1], color, width, kind) for seg in pieces)


def _curve_end(pieces):
    """(tip, direction) of a curve drawn as pieces (either form of :func:`_pieces`): the last point and the
    chord from the first point."""
    if isinstance(pieces, tuple):
        first, tip = tuple(pieces[0][0].tolist()), tuple(pieces[1][-1].tolist())
    else:
        first, tip = pieces[0][0], pieces[-1][1]
    return tip, (tip[0] - first[0], tip[1] - first[1])


# --- the overlay ------------------------------------------------------------------------------------------


class OverlayCache:
    """What :func:`build_overlay` may keep from one call to the next, for a caller that builds the overlay
    of the same marks again and again (the draw callback: a drag of one line end, a zoom).

    Each line's extension (its lens curve), its marked line and handles, and its edge points' ticks and
    dots are kept keyed by the values they are made of, so that a drag of one line computes only that
    line's; what is drawn from the result (vanishing points, horizon, reprojected board and axes, its lens
    curves) is kept keyed by the result's identity. The caller promises that a result dict, an edge-point
    list or array it passes is never changed in place afterwards (blender/overlay.py parses a new one per
    change). ``limit``: entries per table; a full table starts again empty.
    """

    def __init__(self, limit=8192):
        self.limit = limit
        self.extensions = {}
        self.marked = {}
        self.edges = {}
        self.solution = {}

    def put(self, table, key, value):
        # a few results at most: each entry holds its result dict and everything drawn from it
        limit = 16 if table is self.solution else self.limit
        if len(table) >= limit:
            table.clear()
        table[key] = value

    def clear(self):
        for table in (self.extensions, self.marked, self.edges, self.solution):
            table.clear()


def build_overlay(
    marks: Marks,
    result=None,
    preview: Preview | None = None,
    extent=None,
    style=Style(),
    result_stale=False,
    edge_points=None,
    residual_magnification=RESIDUAL_MAGNIFICATION,
    edge_point_spacing=0.0,
    cache: OverlayCache | None = None,
    layer: str | None = None,
):
    """Everything to draw for ``marks`` with the last ``result`` (dict or None) and the tool ``preview``.

    extent: the clip rectangle (xmin, ymin, xmax, ymax) in pixels for extension lines, vanishing points and
    the horizon (default: :func:`default_extent`). result_stale: the marks changed since the result was
    solved; everything drawn from the result is then faded. edge_points: the snapped lines' measured points,
    ``[(set_index, line_index, points (K, 2) pixels, residuals (K,) pixels), ...]`` as
    snap_ops.edge_points_for_overlay gives them (None: draw none); residual_magnification: how many times
    longer than the residual its tick is drawn; edge_point_spacing: the least distance along the line, in
    pixels, between two drawn dots (edge points are often a pixel apart, so at a low zoom only every k-th
    gets a dot; every point keeps its tick). cache: an :class:`OverlayCache` to reuse what earlier calls
    built (the same primitives as without it). layer: None for everything; while a line or its end is
    dragged (or a new line drawn), "still" for everything but that line and "dragged" for that line alone
    (its extension, halo, line and handles): the draw callback keeps the first and builds the second at
    every frame of the drag.
    """
    size = marks.image_size
    rect = extent if extent is not None else default_extent(size)
    out = Overlay(cursor=preview.cursor if preview is not None else None)
    res_alpha = 0.4 if result_stale else 1.0
    if not isinstance(result, dict):
        result = None
    lens = None
    if result is not None:
        key = (id(result), rect, res_alpha, style, marks.mode, size, marks.square_size, marks.grid_points)
        hit = cache.solution.get(key) if cache is not None else None
        if layer == "dragged":
            # the dragged line alone: the lens map of the result, nothing drawn from it
            lens = hit[1] if hit is not None and hit[0] is result else result_lens(result, size, rect)
        elif hit is None or hit[0] is not result:
            # a result solved with lens distortion lives in the undistorted image: map it into the photo
            lens = result_lens(result, size, rect)
            part = Overlay()
            if marks.mode == "GRID":
                _add_grid_extensions(part, marks, result, rect, style, res_alpha, lens)
            _add_solution(part, marks, result, rect, style, res_alpha, lens)
            hit = (result, lens, part)
            if cache is not None:
                cache.put(cache.solution, key, hit)
        if layer != "dragged":
            lens, part = hit[1], hit[2]
            out.segments.extend(part.segments)
            out.discs.extend(part.discs)
            out.labels.extend(part.labels)
    if layer == "dragged":
        if marks.mode == "LINES":
            _add_lines(out, marks, result, preview, rect, style, res_alpha, lens, cache, layer)
        return out
    if marks.mode == "GRID":
        _add_grid(out, marks, preview, style)
    else:
        _add_lines(out, marks, result, preview, rect, style, res_alpha, lens, cache, layer)
        _add_line_flags(out, marks, result if not result_stale else None, preview, style)
        if edge_points:
            _add_edge_points(
                out, marks, edge_points, preview, residual_magnification, edge_point_spacing, style, cache
            )
        _add_reference(out, marks, style)
        _add_target_label(out, marks, preview, style)
    return out


def flagged_lines(result, marks):
    """{(set_index, line_index): (sigma, message)} of the lines the result's line tests flagged
    (nvector.line_test), matched to the marks' sets by axis (the problem keys sets by axis)."""
    tests = result.get("line_tests") if isinstance(result, dict) else None
    if not isinstance(tests, dict):
        return {}
    out = {}
    for s, line_set in enumerate(marks.line_sets):
        entry = tests.get(str(line_set.axis).lower())
        rows = entry.get("lines") if isinstance(entry, dict) else None
        if not isinstance(rows, list) or len(rows) != len(line_set.lines):
            continue  # another set of this axis, or marks that changed since
        for j, row in enumerate(rows):
            if isinstance(row, dict) and row.get("flagged"):
                out[(s, j)] = (float(row.get("sigma") or 0.0), str(row.get("message") or ""))
    return out


def _add_line_flags(out, marks, result, preview, style):
    """A flagged line gets a halo in FLAGGED_COLOR under it and its sigma at its middle."""
    flags = flagged_lines(result, marks) if result is not None else {}
    if not flags:
        return
    hidden = _dragged(preview)
    halos = []
    for (s, j), (sigma, _) in flags.items():
        if hidden == (s, j):
            continue
        x1, y1, x2, y2 = marks.line(s, j)
        halos.append(
            Segment((x1, y1), (x2, y2), _fade(FLAGGED_COLOR, 0.75), style.line_width + 5.0, "flagged")
        )
        out.labels.append(
            Label(
                (0.5 * (x1 + x2), 0.5 * (y1 + y2)),
                f"{sigma:.1f}\u03c3",
                FLAGGED_COLOR,
                "flagged_sigma",
                offset=(6.0, 6.0),
                size=style.label_size,
            )
        )
    # under the marked lines: they stay readable in their axis colour
    first = next((i for i, seg in enumerate(out.segments) if seg.kind in ("line", "preview", "selection")), 0)
    out.segments[first:first] = halos


def _add_target_label(out, marks, preview, style):
    label = target_label(marks, preview, style)
    if label is not None:
        out.labels.append(label)


def hover_overlay(marks, hover, style=Style()):
    """The highlight of what the cursor is over, as an :class:`Overlay` to draw on top of the overlay built
    without it: the hovered line wider, or the hovered handle filled white. The draw callback keeps the
    rest of the frame cached while the hover moves from line to line."""
    out = Overlay()
    if hover is None or marks.mode != "LINES" or hover.set_index is None:
        return out
    if not (0 <= hover.set_index < len(marks.line_sets)):
        return out
    line_set = marks.line_sets[hover.set_index]
    if hover.line_index is None or not 0 <= hover.line_index < len(line_set.lines):
        return out
    x1, y1, x2, y2 = line_set.lines[hover.line_index]
    if hover.kind == "LINE":
        out.segments.append(
            Segment((x1, y1), (x2, y2), axis_color(line_set.axis), style.hover_line_width, "line")
        )
    elif hover.kind == "ENDPOINT":
        co = (x2, y2) if hover.endpoint else (x1, y1)
        out.discs.append(Disc(co, style.handle_radius + 1.5, WHITE, "handle", filled=True))
    return out


def target_label(marks, preview, style=Style()):
    """The :class:`Label` next to the cursor (lines mode, the marking tool active): the set the next line
    goes to (its name in its axis colour), or, while a line of another set is being moved, which line that
    is; None when there is nothing to say. The draw callback draws it apart from the cached overlay, since
    it follows the cursor."""
    if marks.mode != "LINES" or preview is None or preview.cursor is None or preview.place is not None:
        return None
    if preview.drag in ("GRID", "REFERENCE"):
        return None
    if preview.drag in ("ENDPOINT", "LINE") and preview.set_index is not None:
        if preview.set_index == preview.target_set or preview.set_index >= len(marks.line_sets):
            return None
        line_set = marks.line_sets[preview.set_index]
        text = f"line {preview.line_index + 1} of {line_set.name or line_set.axis + ' lines'}"
        color = axis_color(line_set.axis)
    else:
        s = preview.target_set if preview.target_set is not None else 0
        if s < len(marks.line_sets):
            line_set = marks.line_sets[s]
            text = f"{line_set.name or line_set.axis + ' lines'}"
            color = axis_color(line_set.axis)
        else:
            axis = _first_free_axis(marks)
            text = f"new {axis} set"
            color = axis_color(axis)
    return Label(preview.cursor, text, color, "target_set", offset=(14.0, -20.0), size=style.label_size)


REJECTED_COLOR = (1.0, 0.35, 0.3, 0.6)


def rejected_segments(segments, rect=None, color=REJECTED_COLOR, width=1.0):
    """Segments of kind "rejected_segment" for the line detection's rejected segments (blender/detect_ops).

    segments: (N, 4) x1, y1, x2, y2 pixels (any iterable of four numbers each); rect: an optional clip
    rectangle (xmin, ymin, xmax, ymax) pixels. Non-finite or zero-length segments are left out.
    """
    out = []
    for seg in segments:
        x1, y1, x2, y2 = (float(v) for v in seg)
        if not all(math.isfinite(v) for v in (x1, y1, x2, y2)) or (x1, y1) == (x2, y2):
            continue
        part = ((x1, y1), (x2, y2)) if rect is None else clip_segment((x1, y1), (x2, y2), rect)
        if part is not None:
            out.append(Segment(part[0], part[1], color, width, "rejected_segment"))
    return out


def residual_ticks(points, residuals, segment, magnification=RESIDUAL_MAGNIFICATION):
    """The residual ticks of a snapped line's edge points: (feet (K, 2), tips (K, 2)) in pixels.

    points (K, 2): the measured edge points; residuals (K,): their signed distances from the snapped line
    (snap_ops: r = n . p + c with the fit's unit normal n); segment (x1, y1, x2, y2): the snapped line's
    endpoints, on that line. Each tick starts at the point's foot on the line, p - r n, and runs along the
    normal to foot + magnification r n, on the side of the point. The normal is the segment's perpendicular
    with the sign that agrees with the residuals (the fit's own sign is not stored). Empty arrays for a
    degenerate segment.
    """
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    r = np.asarray(residuals, dtype=float).reshape(-1)
    x1, y1, x2, y2 = (float(v) for v in segment)
    length = math.hypot(x2 - x1, y2 - y1)
    if length < 1e-9 or len(p) != len(r):
        return np.zeros((0, 2)), np.zeros((0, 2))
    n = np.array([-(y2 - y1), x2 - x1]) / length
    # the side of each point from the drawn line says which way the fit's normal points
    if float(r @ ((p - (x1, y1)) @ n)) < 0.0:
        n = -n
    feet = p - r[:, None] * n
    tips = feet + float(magnification) * r[:, None] * n
    return feet, tips


def spaced_along(points, segment, spacing):
    """Indices of ``points`` (K, 2) to draw as dots: in order along ``segment``'s direction, each at least
    ``spacing`` pixels beyond the previous one kept (all of them for spacing <= 0).

    The greedy choice (the first point, then the first one at least ``spacing`` beyond it, and so on) is
    made with arrays (:func:`_spaced_many`), not a Python loop over the points.
    """
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    keep = _spaced_many(p, np.zeros(len(p), dtype=int), np.asarray([segment], dtype=float), spacing)
    return np.flatnonzero(keep)


def _spaced_many(points, owner, segments, spacing):
    """Mask (K,) of the points to draw as dots, for the points of many lines at once.

    points (K, 2); owner (K,) the index of each point's line in ``segments`` (L, 4), the points of a line
    contiguous; spacing in pixels. Per line, sorted along it, next[i] is the first point at least
    ``spacing`` beyond point i; the kept points are its first, next of it, next of that, ...: the chain is
    collected by pointer doubling (log2 of its length steps of array indexing, all lines together). A line
    of zero length, or spacing <= 0, keeps all of its points.
    """
    k = len(points)
    keep = np.ones(k, dtype=bool)
    if spacing <= 0.0 or k == 0:
        return keep
    seg = np.asarray(segments, dtype=float).reshape(-1, 4)
    d = seg[:, 2:] - seg[:, :2]
    length = np.hypot(d[:, 0], d[:, 1])
    live = length >= 1e-9
    u = d / np.where(live, length, 1.0)[:, None]
    t = np.einsum("ij,ij->i", points - seg[owner, :2], u[owner])
    order = np.lexsort((t, owner))  # by line, then along it (stable: ties keep their order)
    ts, ow = t[order], owner[order]
    bounds = np.flatnonzero(np.diff(ow)) + 1
    starts = np.concatenate([[0], bounds])
    stops = np.concatenate([bounds, [k]])
    jump = np.full(k + 1, k)
    threshold = spacing * (1.0 - 1e-9)  # points exactly `spacing` apart are all kept
    for lo, hi in zip(starts.tolist(), stops.tolist(), strict=True):
        if not live[ow[lo]]:
            continue
        part = ts[lo:hi]
        nxt = lo + np.searchsorted(part, part + threshold, side="left")
        nxt = np.maximum(nxt, np.arange(lo + 1, hi + 1))  # always forward
        jump[lo:hi] = np.where(nxt >= hi, k, nxt)
    lines = ow[starts]
    doubling = live[lines]
    kept = np.zeros(k + 1, dtype=bool)
    kept[starts[doubling]] = True
    chain = starts[doubling]
    while len(chain):
        ahead = jump[chain]
        if np.all(ahead == k):
            break
        kept[ahead] = True
        chain = np.flatnonzero(kept[:k])
        jump = jump[jump]
    sorted_keep = kept[:k] | ~live[ow]
    keep[order] = sorted_keep
    return keep


def edge_point_overlay(
    marks,
    edge_points,
    preview=None,
    magnification=RESIDUAL_MAGNIFICATION,
    spacing=0.0,
    style=Style(),
    cache=None,
):
    """The snapped lines' edge points as an :class:`Overlay` of their own: per line one SegmentArray of
    residual ticks (kind "edge_residual") and one DiscArray of dots ("edge_point"); see
    :func:`build_overlay` for the arguments. ``cache`` (an :class:`OverlayCache`) keeps each line's arrays,
    keyed by the line, its points' identity, the magnification and the spacing."""
    out = Overlay()
    if edge_points:
        _add_edge_points(out, marks, edge_points, preview, magnification, spacing, style, cache)
    return out


def _add_edge_points(out, marks, edge_points, preview, magnification, spacing, style, cache=None):
    hidden = _dragged(preview)
    slots = []  # per shown line: its primitives, or the key and data to compute them with
    todo = []
    for s, j, points, residuals in edge_points:
        if not (0 <= s < len(marks.line_sets) and 0 <= j < len(marks.line_sets[s].lines)) or hidden == (s, j):
            continue  # a line being dragged no longer has these points
        segment = tuple(marks.line(s, j))
        key = (id(points), id(residuals), segment, magnification, spacing, style)
        hit = cache.edges.get(key) if cache is not None else None
        # the entry holds the points themselves, so that their id cannot be reused while it is kept
        if hit is not None and hit[0] is points and hit[1] is residuals:
            slots.append((hit[2], hit[3]))
            continue
        todo.append(len(slots))
        slots.append((key, points, residuals, segment))
    if todo:
        made = _lines_edge_points([slots[i][1:] for i in todo], magnification, spacing, style)
        for i, (ticks, dots) in zip(todo, made, strict=True):
            key, points, residuals, _ = slots[i]
            if cache is not None:
                cache.put(cache.edges, key, (points, residuals, ticks, dots))
            slots[i] = (ticks, dots)
    for ticks, dots in slots:
        out.segments.extend(ticks)
        out.discs.extend(dots)


def _lines_edge_points(items, magnification, spacing, style):
    """Per item (points (K, 2), residuals (K,), segment (x1, y1, x2, y2)) of snapped lines: ([tick
    SegmentArray], [dot DiscArray]), empty lists where there is nothing. All lines at once: the ticks
    (:func:`residual_ticks` of each line) and the dot spacing (:func:`_spaced_many`) as array operations
    over the points of all of them."""
    pts, res, owner, segs, rows = [], [], [], [], []
    for n, (points, residuals, segment) in enumerate(items):
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        r = np.asarray(residuals, dtype=float).reshape(-1)
        if len(p) != len(r):
            continue
        keep = np.all(np.isfinite(p), axis=1) & np.isfinite(r)
        p, r = p[keep], r[keep]
        if not len(p):
            continue
        owner.append(np.full(len(p), len(rows)))
        pts.append(p)
        res.append(r)
        segs.append([float(v) for v in segment])
        rows.append(n)
    made = [([], []) for _ in items]
    if not rows:
        return made
    p, r, owner = np.concatenate(pts), np.concatenate(res), np.concatenate(owner)
    seg = np.asarray(segs)
    d = seg[:, 2:] - seg[:, :2]
    length = np.hypot(d[:, 0], d[:, 1])
    live = length >= 1e-9
    normal = np.column_stack([-d[:, 1], d[:, 0]]) / np.where(live, length, 1.0)[:, None]
    # the side of each point from the drawn line says which way the fit's normal points (residual_ticks)
    side = np.bincount(owner, weights=r * np.einsum("ij,ij->i", p - seg[owner, :2], normal[owner]))
    normal[side < 0.0] *= -1.0
    n_of = normal[owner]
    feet = p - r[:, None] * n_of
    tips = feet + float(magnification) * r[:, None] * n_of
    ticked = (np.abs(tips - feet).sum(axis=1) > 1e-9) & live[owner]
    dotted = _spaced_many(p, owner, seg, spacing)
    bounds = np.concatenate([[0], np.cumsum([len(a) for a in pts])])
    for line, n in enumerate(rows):
        lo, hi = bounds[line], bounds[line + 1]
        tick = ticked[lo:hi]
        ticks = (
            [
                SegmentArray(
                    feet[lo:hi][tick],
                    tips[lo:hi][tick],
                    RESIDUAL_COLOR,
                    style.residual_width,
                    "edge_residual",
                )
            ]
            if tick.any()
            else []
        )
        dots = p[lo:hi][dotted[lo:hi]]
        discs = (
            [DiscArray(dots, style.edge_point_radius, EDGE_POINT_COLOR, "edge_point")] if len(dots) else []
        )
        made[n] = (ticks, discs)
    return made


def _dragged(preview):
    if preview is None or preview.drag not in ("ENDPOINT", "LINE"):
        return None
    return preview.set_index, preview.line_index


def _add_lines(out, marks, result, preview, rect, style, res_alpha, lens=None, cache=None, layer=None):
    """The marked lines (extensions first, under them; then each line and its handles), set by set.

    With a cache, each set's primitives are kept keyed by its lines and their state (active set, excluded,
    dragged, selected or hovered line), so that a frame in which one line moves rebuilds only its set, and
    in that set (the extensions) only that line. layer (see :func:`build_overlay`): "still" leaves the
    line being dragged out, "dragged" draws it alone.
    """
    hidden = _dragged(preview)
    hover = preview.hover if preview is not None else None
    selected = preview.selected if preview is not None else None
    new_line = preview is not None and preview.drag == "NEW_LINE" and preview.line is not None
    groups = []  # (set index, axis, ((line index, (x1, y1, x2, y2)), ...), stored: False for a new line)
    for s, line_set in enumerate(marks.line_sets):
        if layer == "dragged":
            break
        items = tuple((j, tuple(line)) for j, line in enumerate(line_set.lines))
        if hidden is not None and hidden[0] == s and 0 <= hidden[1] < len(items):
            j = hidden[1]
            rest = items[j + 1 :]
            items = items[:j] + (() if layer == "still" else ((j, tuple(preview.line)),)) + rest
        groups.append((s, line_set.axis, items, True))
    if layer == "dragged" and hidden is not None and hidden[0] < len(marks.line_sets):
        if 0 <= hidden[1] < len(marks.line_sets[hidden[0]].lines) and preview.line is not None:
            axis = marks.line_sets[hidden[0]].axis
            groups.append((hidden[0], axis, ((hidden[1], tuple(preview.line)),), True))
    if new_line and layer != "still":
        s = preview.set_index if preview.set_index is not None else 0
        axis = marks.line_sets[s].axis if s < len(marks.line_sets) else _first_free_axis(marks)
        groups.append((s, axis, ((None, tuple(preview.line)),), False))

    # extension lines first, so that they run under the marks
    vps = {}
    for s, axis, lines, stored in groups:
        k = axis.lower()
        if k not in vps:
            vps[k] = vanishing_point(result, k, marks.image_size) if result is not None else None
        excluded = marks.line_sets[s].excluded if stored and s < len(marks.line_sets) else ()
        key = (lines, axis, vps[k], lens, rect, res_alpha, tuple(excluded), stored, style)
        prims = cache.extensions.get(key) if cache is not None else None
        if prims is None:
            entries = [(s, j, line, axis) for j, line in lines]
            prims = _line_extensions(entries, marks, result, rect, style, res_alpha, lens, cache)
            if cache is not None:
                cache.put(cache.extensions, key, prims)
        out.segments.extend(prims)

    handles = []
    for s, axis, lines, stored in groups:
        excluded = tuple(marks.line_sets[s].excluded) if stored and s < len(marks.line_sets) else ()
        special = (
            hidden[1] if stored and hidden is not None and hidden[0] == s else None,
            selected[1] if stored and selected is not None and selected[0] == s else None,
            (hover.kind, hover.line_index, hover.endpoint)
            if stored and hover is not None and hover.set_index == s
            else None,
        )
        key = (lines, axis, s == marks.active_set, excluded, stored, special, style)
        prims = cache.marked.get(key) if cache is not None else None
        if prims is None:
            prims = _marked_set(marks, s, axis, lines, stored, special, style)
            if cache is not None:
                cache.put(cache.marked, key, prims)
        out.segments.extend(prims[0])
        handles.extend(prims[1])
    out.discs.extend(handles)


def _marked_set(marks, s, axis, lines, stored, special, style):
    """(segments, discs) of the marked lines ((line index, line), ...) of one set: each line (after its
    selection halo, if any) and the handles, the plain ones as one DiscArray of rings in the axis colour."""
    hid, sel, hov = special
    is_active = s == marks.active_set
    segments, discs, plain = [], [], []
    for j, line in lines:
        editing = not stored or hid == j
        excluded = stored and marks.line_sets[s].is_excluded(j)
        hot_line = hov is not None and hov[0] == "LINE" and hov[1] == j
        hot_end = hov[2] if hov is not None and hov[0] == "ENDPOINT" and hov[1] == j else None
        seg, disc = _marked_line(line, axis, is_active, editing, excluded, sel == j, hot_line, hot_end, style)
        segments.extend(seg)
        if hot_end is None:
            plain.append(line)
        else:
            discs.extend(disc)
    if plain:
        centers = np.asarray(plain, dtype=float).reshape(-1, 2)  # (x1, y1), (x2, y2) of each line
        discs.append(
            DiscArray(centers, style.handle_radius, axis_color(axis), "handle", filled=False, ring_width=1.5)
        )
    return segments, discs


def _marked_line(line, axis, is_active, editing, excluded, selected, hot_line, hot_end, style):
    """([selection halo,] the line) and its two handles: what one marked line draws of itself."""
    x1, y1, x2, y2 = line
    width = style.active_line_width if is_active else style.line_width
    segments = []
    if selected or editing:
        segments.append(Segment((x1, y1), (x2, y2), (1.0, 1.0, 1.0, 0.8), width + 3.0, "selection"))
    if hot_line:
        width = style.hover_line_width
    segments.append(
        Segment(
            (x1, y1),
            (x2, y2),
            axis_color(axis, EXCLUDED_ALPHA if excluded else 1.0),
            width,
            "preview" if editing else ("excluded_line" if excluded else "line"),
        )
    )
    discs = []
    for e, co in enumerate(((x1, y1), (x2, y2))):
        hot = hot_end == e
        discs.append(
            Disc(
                co,
                style.handle_radius + (1.5 if hot else 0.0),
                WHITE if hot else axis_color(axis),
                "handle",
                filled=hot,
                ring_width=1.5,
            )
        )
    return segments, discs


def _line_extensions(entries, marks, result, rect, style, res_alpha, lens, cache):
    """The extension primitives of the marked lines, in the order of ``entries``: Segments (pinhole), one
    SegmentArray per line (its curve in a distorted photo). Each line's own are kept in ``cache`` keyed by
    what they depend on, so that dragging one line computes only that line's; the lens curves of all the
    lines not cached are computed at once (:func:`lens_curves`)."""
    vp_cache = {}
    store = cache.extensions if cache is not None else None
    per_line = []  # (key, primitives or None)
    todo = []  # indices into per_line of lines to compute
    for s_, j_, (x1, y1, x2, y2), axis in entries:
        if math.hypot(x2 - x1, y2 - y1) < 1e-9:
            continue
        if j_ is not None and s_ < len(marks.line_sets) and marks.line_sets[s_].is_excluded(j_):
            continue  # an excluded line points nowhere
        k = axis.lower()
        if k not in vp_cache:
            vp_cache[k] = vanishing_point(result, k, marks.image_size) if result is not None else None
        vp = vp_cache[k]
        color = axis_color(axis, style.extension_alpha * (res_alpha if vp is not None else 1.0))
        key = ((x1, y1, x2, y2), vp, lens, rect, color, style.extension_width)
        prims = store.get(key) if store is not None else None
        if prims is None:
            todo.append(len(per_line))
        per_line.append((key, prims))
    if todo and lens is None:
        for i in todo:
            (x1, y1, x2, y2), vp, _, _, color, width = per_line[i][0]
            parts = _extension(((x1, y1), (x2, y2)), vp, rect)
            per_line[i] = (per_line[i][0], [Segment(q[0], q[1], color, width, "extension") for q in parts])
    elif todo:
        # all endpoints at once (None when one of them cannot be undistorted: then line by line)
        ends = [per_line[i][0][0] for i in todo]
        undistorted = lens.undistort([p for line in ends for p in (line[:2], line[2:])])
        starts, stops, owner = [], [], []
        for n, i in enumerate(todo):
            (x1, y1, x2, y2), vp = per_line[i][0][0], per_line[i][0][1]
            u = (
                undistorted[2 * n : 2 * n + 2]
                if undistorted is not None
                else lens.undistort([(x1, y1), (x2, y2)])
            )
            if u is None:
                continue
            p, q = (float(u[0, 0]), float(u[0, 1])), (float(u[1, 0]), float(u[1, 1]))
            if math.hypot(q[0] - p[0], q[1] - p[1]) < 1e-9:
                continue
            for part in _extension((p, q), vp, lens.bounds()):
                starts.append(part[0])
                stops.append(part[1])
                owner.append(i)
        curves = lens_curves(starts, stops, lens, rect) if starts else []
        pieces = {i: [] for i in todo}
        for i, curve in zip(owner, curves, strict=True):
            pieces[i].append(curve)
        for i in todo:
            key = per_line[i][0]
            a = [c[0] for c in pieces[i] if len(c[0])]
            b = [c[1] for c in pieces[i] if len(c[1])]
            prims = (
                [SegmentArray(np.concatenate(a), np.concatenate(b), key[4], key[5], "extension")] if a else []
            )
            per_line[i] = (key, prims)
    out = []
    computed = set(todo)
    for i, (key, prims) in enumerate(per_line):
        if store is not None and i in computed:
            cache.put(store, key, prims)
        out.extend(prims)
    return out


def _extension(segment, vp, rect):
    """Extension line(s) of a marked segment toward its vanishing point ``vp`` (see :func:`vanishing_point`).

    With a finite vanishing point: from the segment's endpoint nearer to it, to it (clipped to ``rect``). At
    infinity, or before a solve (vp None): the segment's own line both ways across ``rect`` (minus the
    segment).
    """
    p, q = segment
    if vp is not None and vp[0] == "point":
        v = vp[1]
        near = p if math.hypot(v[0] - p[0], v[1] - p[1]) <= math.hypot(v[0] - q[0], v[1] - q[1]) else q
        part = clip_segment(near, v, rect)
        return (
            [part]
            if part is not None and math.hypot(part[1][0] - part[0][0], part[1][1] - part[0][1]) > 1e-9
            else []
        )
    if vp is not None and vp[0] == "direction":
        d = vp[1]
    else:
        d = (q[0] - p[0], q[1] - p[1])
    # two rays from the segment's ends, away from it
    seg_dir = (q[0] - p[0], q[1] - p[1])
    sign = 1.0 if d[0] * seg_dir[0] + d[1] * seg_dir[1] >= 0 else -1.0
    forward = (sign * d[0], sign * d[1])
    parts = []
    for start, direction in ((q, forward), (p, (-forward[0], -forward[1]))):
        part = clip_ray(start, direction, rect)
        if part is not None and math.hypot(part[1][0] - part[0][0], part[1][1] - part[0][1]) > 1e-9:
            parts.append(part)
    return parts


def _lens_extension(segment, vp, lens, rect, ends=None):
    """:func:`_extension` of a marked segment of a distorted photo: the mark undistorted (``ends`` (2, 2)
    when known already), extended toward the (undistorted) vanishing point as a straight line, and that
    line's curve in the photo (pieces)."""
    if ends is None:
        ends = lens.undistort(segment)
    if ends is None:
        return []
    p, q = (float(ends[0, 0]), float(ends[0, 1])), (float(ends[1, 0]), float(ends[1, 1]))
    if math.hypot(q[0] - p[0], q[1] - p[1]) < 1e-9:
        return []
    pieces = []
    for part in _extension((p, q), vp, lens.bounds()):
        pieces += lens_curve(part[0], part[1], lens, rect)
    return pieces


def _first_free_axis(marks):
    used = {s.axis for s in marks.line_sets}
    return next((a for a in ("X", "Y", "Z") if a not in used), "X")


def _add_reference(out, marks, style):
    o, p = marks.reference_origin, marks.reference_point
    if o is not None and p is not None:
        out.segments.append(
            Segment(tuple(o), tuple(p), _fade(REFERENCE_COLOR, 0.8), style.line_width, "reference_line")
        )
    for co, text in ((o, "origin"), (p, "point")):
        if co is not None:
            out.discs.append(Disc(tuple(co), style.grid_radius, REFERENCE_COLOR, "reference"))
            out.labels.append(
                Label(tuple(co), text, REFERENCE_COLOR, "reference_label", (8.0, 6.0), style.label_size)
            )


def _add_grid_extensions(out, marks, result, rect, style, alpha, lens=None):
    """The board's rows extended toward the X vanishing point and its columns toward the Y one."""
    points = list(marks.grid_points[:GRID_POINT_COUNT]) + [None] * (GRID_POINT_COUNT - len(marks.grid_points))
    for triples, key in ((GRID_ROWS, "x"), (GRID_COLUMNS, "y")):
        vp = vanishing_point(result, key, marks.image_size)
        if vp is None:
            continue
        color = axis_color(key.upper(), style.extension_alpha * alpha)
        for a, _, b in triples:
            if points[a] is None or points[b] is None:
                continue
            segment = (tuple(points[a]), tuple(points[b]))
            if lens is None:
                parts = _extension(segment, vp, rect)
            else:
                parts = _lens_extension(segment, vp, lens, rect)
            for part in parts:
                out.segments.append(Segment(part[0], part[1], color, style.extension_width, "extension"))


def _add_grid(out, marks, preview, style):
    points = list(marks.grid_points[:GRID_POINT_COUNT])
    points += [None] * (GRID_POINT_COUNT - len(points))
    moving = None
    if preview is not None and preview.drag == "GRID" and preview.grid_co is not None:
        moving = preview.grid_index
        points[moving] = tuple(preview.grid_co)
    for triples, axis in ((GRID_ROWS, "X"), (GRID_COLUMNS, "Y")):
        for triple in triples:
            for a, b in zip(triple[:-1], triple[1:], strict=True):
                if points[a] is not None and points[b] is not None:
                    out.segments.append(
                        Segment(points[a], points[b], axis_color(axis, 0.8), style.line_width, "grid_line")
                    )
    hover = preview.hover if preview is not None else None
    for index, co in enumerate(points):
        if co is None:
            continue
        hot = (hover is not None and hover.kind == "GRID" and hover.grid_index == index) or index == moving
        out.discs.append(Disc(co, style.grid_radius + (2.0 if hot else 0.0), SHADOW, "grid_point_shadow"))
        out.discs.append(
            Disc(co, style.grid_radius + (1.0 if hot else 0.0), WHITE if hot else GRID_COLOR, "grid_point")
        )
        out.labels.append(Label(co, f"P{index + 1}", GRID_COLOR, "grid_label", (8.0, 6.0), style.label_size))
    next_index = next((i for i in range(GRID_POINT_COUNT) if points[i] is None), None)
    if preview is not None and preview.next_grid_index is not None:
        next_index = preview.next_grid_index
    if next_index is not None and moving is None and preview is not None and preview.cursor is not None:
        out.labels.append(
            Label(
                tuple(preview.cursor),
                f"P{next_index + 1}",
                WHITE,
                "next_hint",
                (14.0, -22.0),
                style.label_size + 2,
            )
        )
    for index in range(GRID_POINT_COUNT):
        state = "set" if points[index] is not None else ("next" if index == next_index else "unset")
        col, row = GRID_CELL[index]
        out.grid_diagram.append((f"P{index + 1}", col, row, state))


def _add_solution(out, marks, result, rect, style, alpha, lens=None):
    size = marks.image_size
    keys = ("x", "y", "z")
    # vanishing points within the extent
    for key in keys:
        vp = vanishing_point(result, key, size)
        if vp is None or vp[0] != "point":
            continue
        at = vp[1]
        if lens is not None:
            if not lens.covers(at):
                continue  # beyond the part of the photo the lens model describes
            mapped = lens.distort([at])[0]
            at = (float(mapped[0]), float(mapped[1]))
        if not inside(at, rect):
            continue
        color = axis_color(key.upper(), alpha)
        out.discs.append(
            Disc(
                at,
                style.vanishing_radius + 1.5,
                _fade(SHADOW, alpha),
                "vanishing_point_shadow",
                filled=False,
                ring_width=3.5,
            )
        )
        out.discs.append(
            Disc(at, style.vanishing_radius, color, "vanishing_point", filled=False, ring_width=2.0)
        )
        out.labels.append(
            Label(at, f"VP {key.upper()}", color, "vanishing_label", (10.0, 8.0), style.label_size)
        )
    intr = result_intrinsics(result, size)
    if intr is not None and result.get("principal_point_source") == "estimated":
        # an estimated principal point (three sets, the orthocentre refined): show where it landed
        pp = intr[1]
        out.discs.append(Disc(pp, 4.0, _fade(WHITE, alpha), "principal_point", filled=False, ring_width=1.5))
        out.labels.append(
            Label(
                pp,
                "principal point",
                _fade(WHITE, alpha),
                "principal_point_label",
                (7.0, -14.0),
                style.label_size,
            )
        )
    horizon = horizon_line(result, size)
    if horizon is not None and lens is not None:
        _add_lens_horizon(out, horizon, lens, rect, size, style, alpha)
    elif horizon is not None:
        part = clip_line(horizon[0], horizon[1], rect)
        if part is not None:
            out.segments.append(
                Segment(part[0], part[1], _fade(HORIZON_COLOR, 0.8 * alpha), style.board_width, "horizon")
            )
            # label it where it crosses the image, or at the start of the clipped part
            img = (0.0, 0.0, float(size[0]), float(size[1]))
            on_image = clip_line(horizon[0], horizon[1], img)
            anchor = on_image[0] if on_image is not None else part[0]
            if on_image is not None and on_image[0][0] > on_image[1][0]:
                anchor = on_image[1]
            out.labels.append(
                Label(
                    anchor,
                    "horizon",
                    _fade(HORIZON_COLOR, alpha),
                    "horizon_label",
                    (6.0, 6.0),
                    style.label_size,
                )
            )
    _add_reprojection(out, marks, result, rect, style, alpha, lens)


def _add_lens_horizon(out, horizon, lens, rect, size, style, alpha):
    """The horizon's curve in a distorted photo, labelled at its leftmost point on the image."""
    part = clip_line(horizon[0], horizon[1], lens.bounds())
    pieces = [] if part is None else _pieces(part, lens, rect)
    if not len(pieces):
        return
    _emit(out, pieces, _fade(HORIZON_COLOR, 0.8 * alpha), style.board_width, "horizon")
    pts = np.concatenate(pieces)
    img = (0.0, 0.0, float(size[0]), float(size[1]))
    on = (pts[:, 0] >= img[0]) & (pts[:, 0] <= img[2]) & (pts[:, 1] >= img[1]) & (pts[:, 1] <= img[3])
    if on.any():
        # the leftmost point on the image (the first of equals, in the order a0 .. aM, b0 .. bM)
        candidates = pts[on]
        anchor = tuple(candidates[int(np.argmin(candidates[:, 0]))].tolist())
    else:
        anchor = tuple(pieces[0][0].tolist())
    out.labels.append(
        Label(anchor, "horizon", _fade(HORIZON_COLOR, alpha), "horizon_label", (6.0, 6.0), style.label_size)
    )


def _add_reprojection(out, marks, result, rect, style, alpha, lens=None):
    cam = solved_camera(result)
    intr = result_intrinsics(result, marks.image_size)
    if cam is None or intr is None:
        return
    rot, h = cam
    f, pp = intr
    distance = float(np.linalg.norm(h))
    if not distance > 0:
        return
    near = 1e-3 * distance
    board = _fade(BOARD_COLOR, 0.9 * alpha)
    if marks.mode == "GRID":
        s = float(marks.square_size) if marks.square_size > 0 else 1.0
        pts = np.array([[gx * s, gy * s, 0.0] for gx, gy in GRID_SCENE])
        for triples in (GRID_ROWS, GRID_COLUMNS):
            for a, _, b in triples:
                pieces = _pieces(project_segment(pts[a], pts[b], rot, h, f, pp, near), lens, rect)
                _emit(out, pieces, board, style.board_width, "board")
        length = s
    else:
        # the core's axis length (scene units), else a round length that projects to about a quarter of the
        # image near the origin; the unit square on the X-Y plane, in quarters, shows the plane's perspective
        given = result.get("board_axis_length")
        length = _finite(given) if given is not None else None
        if length is None or length.shape != () or not length > 0:
            length = nice_length(0.25 * min(marks.image_size) * distance / f)
        length = float(length)
        for k in range(3):
            t = k * length / 2.0
            for a, b in (((t, 0.0, 0.0), (t, length, 0.0)), ((0.0, t, 0.0), (length, t, 0.0))):
                square = project_segment(np.array(a), np.array(b), rot, h, f, pp, near)
                _emit(out, _pieces(square, lens, rect), _fade(board, 0.7), 1.0, "board")
    origin = np.zeros(3)
    for axis, tip in (("X", (length, 0, 0)), ("Y", (0, length, 0)), ("Z", (0, 0, length))):
        pieces = _pieces(project_segment(origin, np.array(tip, float), rot, h, f, pp, near), lens, rect)
        if not len(pieces):
            continue
        _emit(out, pieces, _fade(SHADOW, alpha), style.axis_width + 2.0, "axis_shadow")
        _emit(out, pieces, axis_color(axis, alpha), style.axis_width, "axis")
        if marks.mode == "GRID" and axis != "Z":
            continue  # X and Y end on P4 and P2, which are labelled already
        # the label continues the axis beyond its tip (screen offset: +y is up, image y runs down)
        end, (dx, dy) = _curve_end(pieces)
        norm = math.hypot(dx, dy) or 1.0
        offset = (12.0 * dx / norm - 4.0, -12.0 * dy / norm - 5.0)
        out.labels.append(Label(end, axis, axis_color(axis, alpha), "axis_label", offset, style.label_size))
    for co in result.get("board_points_px") or []:
        arr = _finite(co)
        if arr is not None and arr.shape == (2,) and lens is not None:
            arr = lens.distort([arr])[0] if lens.covers(arr) else None
        if arr is not None and arr.shape == (2,):
            out.discs.append(
                Disc((float(arr[0]), float(arr[1])), 3.5, board, "board_point", filled=False, ring_width=1.5)
            )


# --- what the draw callback rebuilds when the view changes -----------------------------------------------

DOT_SPACING_PX = 3.0  # the least screen distance between two drawn edge-point dots


def view_extent(image_size, visible):
    """The clip rectangle of the overlay for the visible part ``visible`` (xmin, ymin, xmax, ymax) of the
    image, in pixels: :func:`default_extent` (the image grown by its size) while that covers the view, else
    the image grown by 3, 7, 15, ... times its size, the first that does. In steps, so that a pan or zoom
    within one step keeps every clipped line as it was (the draw callback keeps them)."""
    margin = 1.0
    while margin < 1e6:
        rect = default_extent(image_size, margin)
        if (
            rect[0] <= visible[0]
            and rect[1] <= visible[1]
            and rect[2] >= visible[2]
            and rect[3] >= visible[3]
        ):
            return rect
        margin = 2.0 * margin + 1.0
    return union_extent(default_extent(image_size, margin), visible)


def dot_spacing(pixel_size, ui_scale=1.0, least_px=DOT_SPACING_PX, previous=None):
    """The edge-point dot spacing in image pixels at ``pixel_size`` image pixels per screen pixel: at least
    ``least_px`` screen pixels (a dot per edge point would be a solid line at a low zoom), rounded up to a
    power of sqrt(2) image pixels, so that the dots (and the draw callback's cache of them) change only at
    steps of a zoom; between 3 and 4.3 screen pixels. With the ``previous`` spacing: that one while it
    stays between 1 and 2 times the least spacing (a zoom to and fro across a step keeps the dots)."""
    need = float(least_px) * float(ui_scale) * float(pixel_size)
    if not need > 0 or not math.isfinite(need):
        return 0.0
    if previous is not None and need * (1.0 - 1e-9) <= previous < 2.0 * need:
        return float(previous)
    step = math.ceil(2.0 * math.log2(need) - 1e-9)
    return 2.0 ** (step / 2.0)
