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

from ..nvector import line_test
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


def lens_curve(p, q, lens, rect, segments=LENS_SEGMENTS):
    """The photo of the straight undistorted segment p -> q as short segments [(a, b), ...] in photo pixels.

    The segment is first cut to the disc the lens map draws (:attr:`LensMap.radius`); that part is sampled at
    ``segments`` + 1 evenly spaced points, each mapped by the distortion, so every returned endpoint is
    exactly the photo of a point of p -> q. Pieces with both ends outside ``rect`` are left out.
    """
    p = np.asarray(p, dtype=float)
    d = np.asarray(q, dtype=float) - p
    c = np.asarray(lens.principal_point, dtype=float)
    # |p + t d - c|^2 = radius^2
    a = float(d @ d)
    if a < 1e-24:
        return []
    w = p - c
    b = float(w @ d)
    disc = b * b - a * (float(w @ w) - lens.radius**2)
    if disc <= 0.0:
        return []
    root = math.sqrt(disc)
    t0, t1 = max(0.0, (-b - root) / a), min(1.0, (-b + root) / a)
    if not t1 > t0:
        return []
    t = np.linspace(t0, t1, segments + 1)
    photo = lens.distort(p + t[:, None] * d)
    shown = (
        (photo[:, 0] >= rect[0])
        & (photo[:, 0] <= rect[2])
        & (photo[:, 1] >= rect[1])
        & (photo[:, 1] <= rect[3])
    )
    points = [tuple(v) for v in photo.tolist()]
    return [(points[k], points[k + 1]) for k in np.flatnonzero(shown[:-1] | shown[1:]).tolist()]


def _pieces(part, lens, rect):
    """What to draw of a straight result segment ``part`` ((x, y), (x, y)) or None: the segment clipped to
    rect without a lens map (exactly as a pinhole result), else its curve in the photo."""
    if part is None:
        return []
    if lens is None:
        clipped = clip_segment(part[0], part[1], rect)
        return [] if clipped is None else [clipped]
    return lens_curve(part[0], part[1], lens, rect)


def _curve_end(pieces):
    """(tip, direction) of a curve drawn as pieces: the last point and the chord from the first point."""
    first, tip = pieces[0][0], pieces[-1][1]
    return tip, (tip[0] - first[0], tip[1] - first[1])


# --- the overlay ------------------------------------------------------------------------------------------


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
):
    """Everything to draw for ``marks`` with the last ``result`` (dict or None) and the tool ``preview``.

    extent: the clip rectangle (xmin, ymin, xmax, ymax) in pixels for extension lines, vanishing points and
    the horizon (default: :func:`default_extent`). result_stale: the marks changed since the result was
    solved; everything drawn from the result is then faded. edge_points: the snapped lines' measured points,
    ``[(set_index, line_index, points (K, 2) pixels, residuals (K,) pixels), ...]`` as
    snap_ops.edge_points_for_overlay gives them (None: draw none); residual_magnification: how many times
    longer than the residual its tick is drawn; edge_point_spacing: the least distance along the line, in
    pixels, between two drawn dots (edge points are often a pixel apart, so at a low zoom only every k-th
    gets a dot; every point keeps its tick).
    """
    size = marks.image_size
    rect = extent if extent is not None else default_extent(size)
    out = Overlay(cursor=preview.cursor if preview is not None else None)
    res_alpha = 0.4 if result_stale else 1.0
    if not isinstance(result, dict):
        result = None
    # a result solved with lens distortion lives in the undistorted image: map it into the photo
    lens = result_lens(result, size, rect) if result is not None else None

    if result is not None and marks.mode == "GRID":
        _add_grid_extensions(out, marks, result, rect, style, res_alpha, lens)
    if result is not None:
        _add_solution(out, marks, result, rect, style, res_alpha, lens)
    if marks.mode == "GRID":
        _add_grid(out, marks, preview, style)
    else:
        _add_lines(out, marks, result, preview, rect, style, res_alpha, lens)
        _add_line_flags(out, marks, result if not result_stale else None, preview, style)
        if edge_points:
            _add_edge_points(
                out, marks, edge_points, preview, residual_magnification, edge_point_spacing, style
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
        if line_test.line_count(entry) != len(line_set.lines):
            continue  # another set of this axis, or marks that changed since
        for j, flag in line_test.flagged_lines(entry).items():
            out[(s, j)] = flag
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
    ``spacing`` pixels beyond the previous one kept (all of them for spacing <= 0)."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    if spacing <= 0.0 or len(p) == 0:
        return np.arange(len(p))
    x1, y1, x2, y2 = (float(v) for v in segment)
    length = math.hypot(x2 - x1, y2 - y1)
    if length < 1e-9:
        return np.arange(len(p))
    t = (p - (x1, y1)) @ (np.array([x2 - x1, y2 - y1]) / length)
    keep, last = [], -np.inf
    for k in np.argsort(t, kind="stable"):
        if t[k] - last >= spacing * (1.0 - 1e-9):  # points exactly `spacing` apart are all kept
            keep.append(k)
            last = t[k]
    return np.array(sorted(keep), dtype=int)


def _add_edge_points(out, marks, edge_points, preview, magnification, spacing, style):
    hidden = _dragged(preview)
    for s, j, points, residuals in edge_points:
        if not (0 <= s < len(marks.line_sets) and 0 <= j < len(marks.line_sets[s].lines)) or hidden == (s, j):
            continue  # a line being dragged no longer has these points
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        res = np.asarray(residuals, dtype=float).reshape(-1)
        keep = np.all(np.isfinite(pts), axis=1) & np.isfinite(res) if len(pts) == len(res) else None
        if keep is None:
            continue
        pts, res = pts[keep], res[keep]
        feet, tips = residual_ticks(pts, res, marks.line(s, j), magnification)
        # thousands of them: one array primitive per line and kind (ui.batching), not an object each
        ticked = np.abs(tips - feet).sum(axis=1) > 1e-9 if len(feet) else np.zeros(0, dtype=bool)
        if ticked.any():
            out.segments.append(
                SegmentArray(
                    feet[ticked], tips[ticked], RESIDUAL_COLOR, style.residual_width, "edge_residual"
                )
            )
        dots = pts[spaced_along(pts, marks.line(s, j), spacing)]
        if len(dots):
            out.discs.append(DiscArray(dots, style.edge_point_radius, EDGE_POINT_COLOR, "edge_point"))


def _dragged(preview):
    if preview is None or preview.drag not in ("ENDPOINT", "LINE"):
        return None
    return preview.set_index, preview.line_index


def _add_lines(out, marks, result, preview, rect, style, res_alpha, lens=None):
    hidden = _dragged(preview)
    hover = preview.hover if preview is not None else None
    selected = preview.selected if preview is not None else None
    entries = []  # (set index, line index or None, line, axis)
    for s, line_set in enumerate(marks.line_sets):
        for j, line in enumerate(line_set.lines):
            if hidden == (s, j):
                line = preview.line
            entries.append((s, j, tuple(line), line_set.axis))
    if preview is not None and preview.drag == "NEW_LINE" and preview.line is not None:
        s = preview.set_index if preview.set_index is not None else 0
        axis = marks.line_sets[s].axis if s < len(marks.line_sets) else _first_free_axis(marks)
        entries.append((s, None, tuple(preview.line), axis))

    # extension lines first, so that they run under the marks
    vp_cache = {}
    undistorted = None
    if lens is not None and entries:
        # all endpoints at once (None when one of them cannot be undistorted: then line by line)
        undistorted = lens.undistort([p for _, _, line, _ in entries for p in (line[:2], line[2:])])
    for index, (s_, j_, (x1, y1, x2, y2), axis) in enumerate(entries):
        if math.hypot(x2 - x1, y2 - y1) < 1e-9:
            continue
        if j_ is not None and s_ < len(marks.line_sets) and marks.line_sets[s_].is_excluded(j_):
            continue  # an excluded line points nowhere
        key = axis.lower()
        if key not in vp_cache:
            vp_cache[key] = vanishing_point(result, key, marks.image_size) if result is not None else None
        vp = vp_cache[key]
        color = axis_color(axis, style.extension_alpha * (res_alpha if vp is not None else 1.0))
        if lens is None:
            seg = _extension(((x1, y1), (x2, y2)), vp, rect)
        else:
            ends = undistorted[2 * index : 2 * index + 2] if undistorted is not None else None
            seg = _lens_extension(((x1, y1), (x2, y2)), vp, lens, rect, ends)
        for part in seg:
            out.segments.append(Segment(part[0], part[1], color, style.extension_width, "extension"))

    for s, j, (x1, y1, x2, y2), axis in entries:
        is_active = s == marks.active_set
        width = style.active_line_width if is_active else style.line_width
        editing = j is None or hidden == (s, j)
        if selected == (s, j) or editing:
            out.segments.append(Segment((x1, y1), (x2, y2), (1.0, 1.0, 1.0, 0.8), width + 3.0, "selection"))
        if hover is not None and hover.kind == "LINE" and (hover.set_index, hover.line_index) == (s, j):
            width = style.hover_line_width
        excluded = j is not None and marks.line_sets[s].is_excluded(j)
        out.segments.append(
            Segment(
                (x1, y1),
                (x2, y2),
                axis_color(axis, EXCLUDED_ALPHA if excluded else 1.0),
                width,
                "preview" if editing else ("excluded_line" if excluded else "line"),
            )
        )
    for s, j, (x1, y1, x2, y2), axis in entries:
        for e, co in enumerate(((x1, y1), (x2, y2))):
            hot = (
                hover is not None
                and hover.kind == "ENDPOINT"
                and (hover.set_index, hover.line_index, hover.endpoint) == (s, j, e)
            )
            out.discs.append(
                Disc(
                    co,
                    style.handle_radius + (1.5 if hot else 0.0),
                    WHITE if hot else axis_color(axis),
                    "handle",
                    filled=hot,
                    ring_width=1.5,
                )
            )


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
    pieces = [] if part is None else lens_curve(part[0], part[1], lens, rect)
    if not pieces:
        return
    for a, b in pieces:
        out.segments.append(Segment(a, b, _fade(HORIZON_COLOR, 0.8 * alpha), style.board_width, "horizon"))
    img = (0.0, 0.0, float(size[0]), float(size[1]))
    on_image = [p for piece in pieces for p in piece if inside(p, img)]
    anchor = min(on_image, key=lambda p: p[0]) if on_image else pieces[0][0]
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
                for seg in _pieces(project_segment(pts[a], pts[b], rot, h, f, pp, near), lens, rect):
                    out.segments.append(Segment(seg[0], seg[1], board, style.board_width, "board"))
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
                for seg in _pieces(square, lens, rect):
                    out.segments.append(Segment(seg[0], seg[1], _fade(board, 0.7), 1.0, "board"))
    origin = np.zeros(3)
    for axis, tip in (("X", (length, 0, 0)), ("Y", (0, length, 0)), ("Z", (0, 0, length))):
        pieces = _pieces(project_segment(origin, np.array(tip, float), rot, h, f, pp, near), lens, rect)
        if not pieces:
            continue
        for seg in pieces:
            out.segments.append(
                Segment(seg[0], seg[1], _fade(SHADOW, alpha), style.axis_width + 2.0, "axis_shadow")
            )
        for seg in pieces:
            out.segments.append(Segment(seg[0], seg[1], axis_color(axis, alpha), style.axis_width, "axis"))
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
