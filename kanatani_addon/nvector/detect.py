# SPDX-License-Identifier: GPL-3.0-or-later
"""Find the calibration board in an image: the paper's 3x3 grid board (Fig. 8) or a chessboard.

Sect. 7, step 1 of the paper (line detection). :func:`detect_grid_board` returns the nine points P1..P9 of the
grid board, numbered as in docs/paper-notes.md "The grid board" (P9 the centre, P1 towards the top-left of the
image, P1..P8 clockwise on screen, so X runs towards P4, Y towards P2 and Z = X x Y faces the camera).
:func:`detect_chessboard` returns the rows (``x`` lines, along the pattern's first dimension, towards +X) and
columns (``y`` lines, towards +Y) of a chessboard's inner corners. Every line is snapped with
edges.snap_line. The detectors prefer a clear failure to a guess; how they work: docs/design.md "Board
detection".

All coordinates are pixels in the project convention (top-left image corner at (0, 0), pixel centres at +0.5).
Pure numpy.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from .edges import CalibrationError, luminance, sample_bilinear, snap_line

__all__ = [
    "BoardDetection",
    "ChessboardDetection",
    "detect_board",
    "detect_chessboard",
    "detect_grid_board",
    "grid_points_from_lines",
    "refine_grid_points",
]

# Long side of the working image for detection, pixels.
WORK_SIZE = 800
# Index pairs (0-based into P1..P9) of the ends of the six grid lines l1..l6 (docs/paper-notes.md):
# x set {P1,P2,P3}, {P8,P9,P4}, {P7,P6,P5} (towards +X);
# y set {P7,P8,P1}, {P6,P9,P2}, {P5,P4,P3} (towards +Y).
GRID_LINE_ENDS = ((0, 2), (7, 3), (6, 4), (6, 0), (5, 1), (4, 2))
# P1..P9 as crossings (x-line index, y-line index) of l1..l3 with l4..l6.
GRID_CROSSINGS = ((0, 0), (0, 1), (0, 2), (1, 2), (2, 2), (2, 1), (2, 0), (1, 0), (1, 1))


@dataclass
class BoardDetection:
    """The 3x3 grid board found in an image.

    points: (9, 2) P1..P9 in the paper's order, pixels, intersections of the snapped lines.
    lines: six SnapResults l1..l6: the x set (l1..l3, towards +X) then the y set (l4..l6, towards +Y).
    segments: (6, 4) the lines cut at their outer grid points, pixels, drawn towards +X / +Y.
    score: fraction of the six segments supported by line pixels (0..1) in the detection pass.
    """

    points: np.ndarray
    lines: list
    segments: np.ndarray
    score: float
    warnings: list = field(default_factory=list)

    def problem(self, image_size, square_size=1.0) -> dict:
        """A grid-mode problem (docs/problem-schema.md)."""
        return {
            "image_size": [int(v) for v in image_size],
            "grid": {"points": self.points.tolist(), "square_size": float(square_size)},
        }

    def lines_problem(self, image_size) -> dict:
        """A lines-mode problem with the six snapped lines as edge-point lines (Appendix A covariances)."""
        lines = [r.problem_line() for r in self.lines]
        for line, seg in zip(lines, self.segments, strict=True):
            line["endpoints"] = [float(v) for v in seg]
        return {"image_size": [int(v) for v in image_size], "lines": {"x": lines[:3], "y": lines[3:]}}


@dataclass
class ChessboardDetection:
    """A chessboard found in an image.

    corners: (R, C, 2) inner corners, pixels; row r runs along +X (C corners), column c along +Y (R corners).
    x_lines / y_lines: SnapResults of the R rows and the C columns.
    x_segments (R, 4) / y_segments (C, 4): the lines cut at their first and last corners, drawn towards
    +X / +Y.
    """

    corners: np.ndarray
    x_lines: list
    y_lines: list
    x_segments: np.ndarray
    y_segments: np.ndarray
    warnings: list = field(default_factory=list)

    @property
    def pattern_size(self) -> tuple:
        """(corners per row, rows) like OpenCV's patternSize, e.g. (9, 6)."""
        return int(self.corners.shape[1]), int(self.corners.shape[0])

    def lines_problem(self, image_size) -> dict:
        """A lines-mode problem with the snapped rows (x) and columns (y) as edge-point lines."""

        def as_lines(results, segments):
            out = []
            for r, seg in zip(results, segments, strict=True):
                line = r.problem_line()
                line["endpoints"] = [float(v) for v in seg]
                out.append(line)
            return out

        return {
            "image_size": [int(v) for v in image_size],
            "lines": {
                "x": as_lines(self.x_lines, self.x_segments),
                "y": as_lines(self.y_lines, self.y_segments),
            },
        }


# --------------------------------------------------------------------------------------------- image tools


def _reduce(gray: np.ndarray, work_size: int):
    """Box-average the image by an integer factor so its long side is at most work_size. Returns (img, k).

    A reduced pixel (i, j) has its centre at ((j + 0.5) k, (i + 0.5) k) in full-resolution pixels, so
    coordinates scale by k exactly.
    """
    k = max(1, int(math.ceil(max(gray.shape) / work_size)))
    if k == 1:
        return gray, 1
    h, w = gray.shape[0] // k, gray.shape[1] // k
    return gray[: h * k, : w * k].reshape(h, k, w, k).mean(axis=(1, 3), dtype=np.float32), k


def _blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """Separable Gaussian blur with edge replication."""
    r = max(1, int(math.ceil(3.0 * sigma)))
    t = np.arange(-r, r + 1)
    k = np.exp(-0.5 * (t / sigma) ** 2)
    k = (k / k.sum()).astype(np.float32)
    pad = np.pad(img, ((0, 0), (r, r)), mode="edge")
    tmp = k[0] * pad[:, : img.shape[1]]
    for i in range(1, 2 * r + 1):
        tmp += k[i] * pad[:, i : i + img.shape[1]]
    pad = np.pad(tmp, ((r, r), (0, 0)), mode="edge")
    out = k[0] * pad[: img.shape[0]]
    for i in range(1, 2 * r + 1):
        out += k[i] * pad[i : i + img.shape[0]]
    return out


def _derivatives(smooth: np.ndarray):
    """Central differences: (gx, gy, hxx, hxy, hyy) of a smoothed image (x = columns, y = rows)."""
    gy, gx = np.gradient(smooth)
    hxy, hxx = np.gradient(gx)
    hyy, _ = np.gradient(gy)
    return gx, gy, hxx, hxy, hyy


def _line_strength(img: np.ndarray, sign: float, sigmas=(1.2, 2.4, 4.8)):
    """Line strength (>= 0) and unit normal (nx, ny) per pixel for dark (sign +1) or bright (-1) lines."""
    best = np.zeros(img.shape, dtype=np.float32)
    nx = np.zeros(img.shape, dtype=np.float32)
    ny = np.zeros(img.shape, dtype=np.float32)
    for sigma in sigmas:
        gx, gy, hxx, hxy, hyy = _derivatives(_blur(img, sigma))
        hxx, hxy, hyy = sign * hxx, sign * hxy, sign * hyy
        # Largest eigenvalue of the Hessian and its eigenvector (the normal of the line).
        half_tr = 0.5 * (hxx + hyy)
        root = np.sqrt(0.25 * (hxx - hyy) ** 2 + hxy**2)
        lam = half_tr + root
        other = half_tr - root
        strength = sigma**2 * (
            np.maximum(lam, 0.0) - np.abs(np.minimum(other, 0.0))
        ) - 0.7 * sigma * np.hypot(gx, gy)
        theta = 0.5 * np.arctan2(2.0 * hxy, hxx - hyy)
        better = strength > best
        best = np.where(better, strength, best)
        nx = np.where(better, np.cos(theta), nx)
        ny = np.where(better, np.sin(theta), ny)
    return np.maximum(best, 0.0), nx, ny


# ------------------------------------------------------------------------------------------------ Hough


def _hough_lines(strength, nx, ny, count=24, threshold=0.2):
    """Strongest straight lines of a line-strength map: list of (a, b, c) with a x + b y + c = 0, a^2+b^2=1.

    Coordinates are pixels of the given map (pixel centres at +0.5).
    """
    top = float(strength.max())
    if not top > 0:
        return []
    rows, cols = np.nonzero(strength > threshold * top)
    if len(rows) > 80000:
        keep = np.random.default_rng(0).choice(len(rows), 80000, replace=False)
        rows, cols = rows[keep], cols[keep]
    x = cols + 0.5
    y = rows + 0.5
    w = strength[rows, cols]
    theta = np.mod(np.arctan2(ny[rows, cols], nx[rows, cols]), np.pi)
    n_theta = 180
    diag = float(np.hypot(*strength.shape))
    n_rho = int(2 * diag) + 3
    acc = np.zeros(n_theta * n_rho)
    tb = np.round(theta / np.pi * n_theta).astype(int)
    # Each pixel votes for its own orientation and the two neighbouring bins.
    for dt in (-1, 0, 1):
        b = np.mod(tb + dt, n_theta)
        th = b * (np.pi / n_theta)
        rho = x * np.cos(th) + y * np.sin(th)
        rb = np.round(rho + diag + 1).astype(int)
        acc += np.bincount(b * n_rho + rb, weights=w * (1.0 if dt == 0 else 0.6), minlength=acc.size)
    acc = acc.reshape(n_theta, n_rho)
    lines = []
    for _ in range(count):
        idx = int(np.argmax(acc))
        ti, ri = divmod(idx, n_rho)
        if acc[ti, ri] <= 0:
            break
        th = ti * np.pi / n_theta
        rho = ri - diag - 1
        lines.append((math.cos(th), math.sin(th), -rho, float(acc[ti, ri])))
        # Suppress the neighbourhood, across the theta wrap-around (theta + pi has rho -> -rho).
        for dt in range(-4, 5):
            t2 = ti + dt
            r0 = ri
            if t2 < 0 or t2 >= n_theta:
                t2 = t2 % n_theta
                r0 = int(round(2 * (diag + 1) - ri))
            lo, hi = max(0, r0 - 6), min(n_rho, r0 + 7)
            acc[t2, lo:hi] = 0.0
    return lines


def _point(l1, l2):
    """Intersection (x, y) of two lines (a, b, c), or None when parallel."""
    p = np.cross(np.asarray(l1[:3], float), np.asarray(l2[:3], float))
    if abs(p[2]) < 1e-12:
        return None
    return p[:2] / p[2]


def _support(strength, p, q, threshold):
    """Fraction of the segment p-q (map pixels) where the line strength exceeds `threshold`."""
    n = max(2, int(np.hypot(*(q - p))))
    t = np.linspace(0.0, 1.0, n)
    pts = p[None, :] + t[:, None] * (q - p)[None, :]
    h, w = strength.shape
    inside = (pts[:, 0] >= 0) & (pts[:, 0] < w) & (pts[:, 1] >= 0) & (pts[:, 1] < h)
    if not inside.all():
        return 0.0
    # The best of the three pixels across the line: the Hough line is good to about a pixel.
    d = np.array([-(q - p)[1], (q - p)[0]]) / max(np.hypot(*(q - p)), 1e-9)
    vals = np.maximum.reduce(
        [sample_bilinear(strength, pts[:, 0] + s * d[0], pts[:, 1] + s * d[1]) for s in (-1.0, 0.0, 1.0)]
    )
    return float(np.mean(vals > threshold))


def _concurrency(lines3, scale):
    """How far three lines are from meeting in one point: |det| of their normalised homogeneous vectors."""
    m = np.array([[a, b, c / scale] for a, b, c in lines3])
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    return abs(float(np.linalg.det(m)))


def _grid_candidates(strength, lines, scale):
    """Score every pair of line triples as a projected 2 x 2 grid. Returns a list of (score, grid, support),
    best first; grid (3, 3, 2) holds the crossings of the ordered families, map pixels."""
    positive = strength[strength > 0]
    thr = 0.25 * float(np.percentile(positive, 99)) if positive.size else 0.0
    L = np.array([line[:3] for line in lines], dtype=float)
    K = len(L)
    h, w = strength.shape
    # All crossings at once; parallel pairs become far away points.
    X = np.cross(L[:, None, :], L[None, :, :])
    with np.errstate(divide="ignore", invalid="ignore"):
        P = X[..., :2] / X[..., 2:3]
    P = np.where(np.isfinite(P), P, 1e9)
    cos_ab = np.abs(L[:, :2] @ L[:, :2].T)
    # Concurrent triples (a vanishing point, possibly at infinity).
    M = L / np.linalg.norm(L * np.array([1.0, 1.0, 1.0 / scale]), axis=1, keepdims=True)
    M = M * np.array([1.0, 1.0, 1.0 / scale])
    combos = np.array(list(itertools.combinations(range(K), 3)))
    if combos.size == 0:
        return []
    dets = np.abs(np.linalg.det(M[combos]))
    triples = combos[dets < 0.02]
    if len(triples) < 2:
        return []
    ia, ib = np.triu_indices(len(triples), 1)
    A, B = triples[ia], triples[ib]
    disjoint = ~(A[:, :, None] == B[:, None, :]).any(axis=(1, 2))
    # The families must cross clearly (more than 25 degrees).
    crossing = cos_ab[A[:, 0], B[:, 0]] < math.cos(math.radians(25))
    keep = disjoint & crossing
    A, B = A[keep], B[keep]
    if len(A) == 0:
        return []

    def order(fam, other_line):
        # Positions of the family's crossings along a line of the other family.
        pts = P[fam, other_line[:, None]]  # (N, 3, 2)
        d = np.stack([-L[other_line, 1], L[other_line, 0]], axis=1)[:, None, :]
        return np.take_along_axis(fam, np.argsort((pts * d).sum(axis=2), axis=1), axis=1)

    A = order(A, B[:, 0])
    B = order(B, A[:, 1])
    A = order(A, B[:, 1])
    grid = P[A[:, :, None], B[:, None, :]]  # (N, 3, 3, 2)
    inside = ((grid[..., 0] >= 0) & (grid[..., 0] < w) & (grid[..., 1] >= 0) & (grid[..., 1] < h)).all(
        axis=(1, 2)
    )
    size = np.hypot(*(grid[:, 0, 0] - grid[:, 2, 2]).T)
    ok = inside & (size >= 0.08 * max(h, w))
    grid, size = grid[ok], size[ok]
    if len(grid) == 0:
        return []
    # Diagonals of a projected lattice of equal spacings pass through its centre.
    err = np.zeros(len(grid))
    for a, b in (((0, 0), (2, 2)), ((0, 2), (2, 0))):
        pa, pb = grid[:, a[0], a[1]], grid[:, b[0], b[1]]
        d = (pb - pa) / np.maximum(np.hypot(*(pb - pa).T), 1e-9)[:, None]
        c = grid[:, 1, 1] - pa
        err = np.maximum(err, np.abs(d[:, 0] * c[:, 1] - d[:, 1] * c[:, 0]))
    ok = err <= 0.03 * size + 2.0
    grid, size, err = grid[ok], size[ok], err[ok]
    out = []
    for g, sz, e in zip(grid, size, err, strict=True):
        support = [_support(strength, g[i, 0], g[i, 2], thr) for i in range(3)]
        support += [_support(strength, g[0, j], g[2, j], thr) for j in range(3)]
        if min(support) < 0.6:
            continue
        out.append((float(np.mean(support)) - float(e / sz), g, float(np.mean(support))))
    out.sort(key=lambda c: -c[0])
    return out


# ------------------------------------------------------------------------------------------------ ordering


def grid_points_from_lines(x_lines, y_lines) -> np.ndarray:
    """(9, 2) P1..P9 from the three x lines (through P1P2P3, P8P9P4, P7P6P5) and three y lines (P7P8P1,
    P6P9P2, P5P4P3), each (a, b, c). Raises CalibrationError when two of them are parallel."""
    pts = []
    for i, j in GRID_CROSSINGS:
        p = _point(x_lines[i], y_lines[j])
        if p is None:
            raise CalibrationError(
                "Two board lines are parallel in the image, so a grid point is at infinity; check the marks."
            )
        pts.append(p)
    return np.array(pts)


def _order_grid(grid: np.ndarray):
    """Reorder a (3, 3, 2) grid of crossings so that P1 is towards the top-left and P1..P8 run clockwise.

    Returns (rows, cols) index maps: the new grid is grid[rows][:, cols] possibly transposed, as a tuple
    (transpose, flip_rows, flip_cols).
    """
    centre = grid[1, 1]
    best = None
    for transpose in (False, True):
        g = grid.transpose(1, 0, 2) if transpose else grid
        for flip_r in (False, True):
            for flip_c in (False, True):
                h = g[::-1] if flip_r else g
                h = h[:, ::-1] if flip_c else h
                # P1 = h[0, 0] up-left of P9, P2 = h[0, 1] next clockwise: the angle from P1 to P2 about P9
                # must increase (clockwise on screen, y down).
                a1 = math.atan2(*(h[0, 0] - centre)[::-1])
                a2 = math.atan2(*(h[0, 1] - centre)[::-1])
                turn = (a2 - a1 + math.pi) % (2 * math.pi) - math.pi
                if turn <= 0:
                    continue
                # Closest to the top-left direction (-135 degrees).
                miss = abs((a1 + 0.75 * math.pi + math.pi) % (2 * math.pi) - math.pi)
                if best is None or miss < best[0]:
                    best = (miss, transpose, flip_r, flip_c)
    return best[1:]


def _apply_order(items3x3, order):
    transpose, flip_r, flip_c = order
    g = np.asarray(items3x3)
    g = g.transpose(1, 0, *range(2, g.ndim)) if transpose else g
    g = g[::-1] if flip_r else g
    return g[:, ::-1] if flip_c else g


def refine_grid_points(image, points, band_px=None) -> BoardDetection:
    """Snap the six board lines through nine approximate grid points and intersect them (Sect. 7 step 2).

    Args:
        image: (H, W[, C]) image array (see edges.luminance) or a float32 grey image.
        points: (9, 2) P1..P9 in the paper's order, pixels (clicked or detected).
        band_px: search band of the snap, pixels (default: 1.5% of the image diagonal, at least 6).
    Returns:
        BoardDetection with the intersections of the snapped lines.
    Raises:
        CalibrationError: when a line cannot be snapped, with the line named.
    """
    gray = (
        image
        if (isinstance(image, np.ndarray) and image.ndim == 2 and image.dtype == np.float32)
        else luminance(image)
    )
    p = np.asarray(points, dtype=float).reshape(9, 2)
    if not np.all(np.isfinite(p)):
        raise CalibrationError("All nine grid points must be marked before they can be snapped.")
    if band_px is None:
        band_px = max(6.0, 0.015 * float(np.hypot(*gray.shape)))
    names = ("P1-P3", "P8-P4", "P7-P5", "P7-P1", "P6-P2", "P5-P3")
    results = []
    segments = []
    for (a, b), name in zip(GRID_LINE_ENDS, names, strict=True):
        seg = np.concatenate([p[a], p[b]])
        try:
            results.append(snap_line(gray, seg, band_px=band_px))
        except CalibrationError as err:
            raise CalibrationError(f"The board line {name} could not be snapped: {err}") from None
        segments.append(seg)
    pts = grid_points_from_lines([r.line for r in results[:3]], [r.line for r in results[3:]])
    segs = np.array([np.concatenate([pts[a], pts[b]]) for a, b in GRID_LINE_ENDS])
    warnings = [w for r in results for w in r.warnings]
    return BoardDetection(points=pts, lines=results, segments=segs, score=1.0, warnings=warnings)


def detect_grid_board(image, polarity="auto") -> BoardDetection:
    """Find the paper's 3x3 grid board (three dark lines each way on white, Fig. 8) and its nine points.

    Args:
        image: (H, W[, C]) image array (see edges.luminance) or a float32 grey image.
        polarity: 'dark' lines on a light board, 'light' lines on a dark board, or 'auto' (both tried).
    Returns:
        BoardDetection (P1..P9 in the paper's order, the six snapped lines).
    Raises:
        CalibrationError: when no board is found.
    """
    gray = (
        image
        if (isinstance(image, np.ndarray) and image.ndim == 2 and image.dtype == np.float32)
        else luminance(image)
    )
    work, k = _reduce(gray, WORK_SIZE)
    signs = {"dark": (1.0,), "light": (-1.0,), "auto": (1.0, -1.0)}.get(polarity)
    if signs is None:
        raise CalibrationError("The board polarity must be 'dark', 'light' or 'auto'.")
    best = None
    for sign in signs:
        strength, nx, ny = _line_strength(work, sign)
        lines = _hough_lines(strength, nx, ny, count=16)
        if len(lines) < 6:
            continue
        cands = _grid_candidates(strength, lines, float(max(work.shape)))
        if cands and (best is None or cands[0][0] > best[0][0]):
            best = (cands[0], sign)
    if best is None:
        raise CalibrationError(
            "No 3x3 grid board was found: the image needs three straight dark lines each way, crossing in a "
            "2 x 2 grid; mark the nine points by hand instead."
        )
    (score, grid, support), _sign = best
    order = _order_grid(grid)
    grid = _apply_order(grid, order)
    # Rows of the ordered grid run P1 P2 P3 / P8 P9 P4 / P7 P6 P5.
    approx = (
        np.array(
            [
                grid[0, 0],
                grid[0, 1],
                grid[0, 2],
                grid[1, 2],
                grid[2, 2],
                grid[2, 1],
                grid[2, 0],
                grid[1, 0],
                grid[1, 1],
            ]
        )
        * k
    )
    band = max(6.0, 3.0 * k + 3.0)
    try:
        result = refine_grid_points(gray, approx, band_px=band)
    except CalibrationError as err:
        raise CalibrationError(
            f"A 3x3 grid board was found but {str(err)[0].lower()}{str(err)[1:]}"
        ) from None
    result.score = support
    return result


# ---------------------------------------------------------------------------------------------- chessboard


def _corner_candidates(img, sigma):
    """X-corner candidates: (N, 2) map pixels and their strength, strongest first."""
    smooth = _blur(img, sigma)
    _gx, _gy, hxx, hxy, hyy = _derivatives(smooth)
    saddle = sigma**4 * (hxy**2 - hxx * hyy)
    saddle = np.where(saddle > 0, saddle, 0.0)
    top = float(saddle.max())
    if not top > 0:
        return np.zeros((0, 2)), np.zeros(0)
    r = max(2, int(round(2 * sigma)))
    # Non-maximum suppression in a (2r+1)^2 window via shifted maxima.
    pad = np.pad(saddle, r, mode="constant")
    local = np.zeros_like(saddle)
    h, w = saddle.shape
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            np.maximum(local, pad[r + dy : r + dy + h, r + dx : r + dx + w], out=local)
    peaks = (saddle >= local) & (saddle > 0.05 * top)
    rows, cols = np.nonzero(peaks)
    vals = saddle[rows, cols]
    order = np.argsort(-vals)[:3000]
    pts = np.stack([cols[order] + 0.5, rows[order] + 0.5], axis=1).astype(float)
    return pts, vals[order]


def _ring_test(img, pts, radius):
    """X-corner score of each point: neighbouring quarters of a small ring differ, opposite ones agree."""
    n = 16
    ang = np.arange(n) * (2 * np.pi / n)
    xs = pts[:, 0:1] + radius * np.cos(ang)[None, :]
    ys = pts[:, 1:2] + radius * np.sin(ang)[None, :]
    v = sample_bilinear(img, xs, ys)
    opposite = np.abs(v - np.roll(v, n // 2, axis=1)).mean(axis=1)
    quarter = np.abs(v - np.roll(v, n // 4, axis=1)).mean(axis=1)
    contrast = v.max(axis=1) - v.min(axis=1)
    return (quarter - opposite) / np.maximum(contrast, 1e-6), contrast


def _refine_corners(img, pts, radius, iterations=4):
    """Sub-pixel saddle points: solve sum g g^T (q - p) = 0 over a window (gradient orthogonality)."""
    gy, gx = np.gradient(_blur(img, 0.8))
    offs = np.arange(-radius, radius + 1, dtype=float)
    ox, oy = np.meshgrid(offs, offs)
    ox, oy = ox.ravel(), oy.ravel()
    weight = np.exp(-0.5 * (ox**2 + oy**2) / (0.5 * radius) ** 2)
    q = pts.copy()
    for _ in range(iterations):
        xs = q[:, 0:1] + ox[None, :]
        ys = q[:, 1:2] + oy[None, :]
        gxs = sample_bilinear(gx, xs, ys) * weight
        gys = sample_bilinear(gy, xs, ys)
        gxx = (gxs * sample_bilinear(gx, xs, ys)).sum(axis=1)
        gxy = (gxs * gys).sum(axis=1)
        gyy = (weight * gys * gys).sum(axis=1)
        gx_raw = sample_bilinear(gx, xs, ys)
        bx = (weight * (gx_raw * gx_raw * xs + gx_raw * gys * ys)).sum(axis=1)
        by = (weight * (gx_raw * gys * xs + gys * gys * ys)).sum(axis=1)
        det = gxx * gyy - gxy**2
        ok = det > 1e-12
        new_x = np.where(ok, (gyy * bx - gxy * by) / np.where(ok, det, 1.0), q[:, 0])
        new_y = np.where(ok, (gxx * by - gxy * bx) / np.where(ok, det, 1.0), q[:, 1])
        step = np.hypot(new_x - q[:, 0], new_y - q[:, 1])
        move = ok & (step < radius)
        q[move, 0] = new_x[move]
        q[move, 1] = new_y[move]
    return q


def _grow_lattice(pts, seed):
    """Label corners with lattice indices by growing from a seed. Returns dict {(i, j): point index}."""
    tree_d = np.hypot(pts[:, None, 0] - pts[None, :, 0], pts[:, None, 1] - pts[None, :, 1])
    np.fill_diagonal(tree_d, np.inf)
    near = np.argsort(tree_d[seed])[:8]
    # Two lattice vectors: the nearest neighbour, then the nearest one not parallel to it.
    v1 = pts[near[0]] - pts[seed]
    v2 = None
    for j in near[1:]:
        v = pts[j] - pts[seed]
        c = abs(float(v @ v1)) / (np.hypot(*v) * np.hypot(*v1))
        if c < 0.7:
            v2 = v
            break
    if v2 is None:
        return {}
    labels = {(0, 0): seed}
    used = {seed}
    pos = {(0, 0): pts[seed]}

    def predict(i, j):
        """Position of (i, j) from known neighbours: linear extrapolation along rows or columns."""
        guesses = []
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            a, b = (i + di, j + dj), (i + 2 * di, j + 2 * dj)
            if a in pos and b in pos:
                guesses.append(2 * pos[a] - pos[b])
            elif a in pos:
                step = v1 if di else v2
                sign = -1 if (di > 0 or dj > 0) else 1
                guesses.append(pos[a] + sign * step)
        if not guesses:
            return None, None
        g = np.mean(guesses, axis=0)
        # Local spacing: the distance to the nearest known neighbour.
        spacing = min(
            np.hypot(*(g - pos[n]))
            for n in [(i + di, j + dj) for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))]
            if n in pos
        )
        return g, spacing

    frontier = [(1, 0), (-1, 0), (0, 1), (0, -1)]
    # Seed the immediate neighbours from the two lattice vectors.
    for (i, j), v in (((1, 0), v1), ((-1, 0), -v1), ((0, 1), v2), ((0, -1), -v2)):
        g = pts[seed] + v
        d = np.hypot(pts[:, 0] - g[0], pts[:, 1] - g[1])
        best = int(np.argmin(d))
        if d[best] < 0.3 * np.hypot(*v) and best not in used:
            labels[(i, j)] = best
            used.add(best)
            pos[(i, j)] = pts[best]
    changed = True
    while changed:
        changed = False
        known = list(pos)
        frontier = set()
        for i, j in known:
            for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                n = (i + di, j + dj)
                if n not in pos:
                    frontier.add(n)
        for n in sorted(frontier):
            g, spacing = predict(*n)
            if g is None:
                continue
            d = np.hypot(pts[:, 0] - g[0], pts[:, 1] - g[1])
            best = int(np.argmin(d))
            if d[best] < 0.3 * spacing and best not in used:
                labels[n] = best
                used.add(best)
                pos[n] = pts[best]
                changed = True
    return labels


def detect_chessboard(image, pattern_size=None) -> ChessboardDetection:
    """Find a chessboard's inner corners and snap its rows and columns.

    Args:
        image: (H, W[, C]) image array (see edges.luminance) or a float32 grey image.
        pattern_size: (corners per row, rows), e.g. (9, 6) as in OpenCV, or None to accept the largest
            complete lattice of at least 3 x 3 corners.
    Returns:
        ChessboardDetection.
    Raises:
        CalibrationError: when no chessboard (of that size) is found.
    """
    gray = (
        image
        if (isinstance(image, np.ndarray) and image.ndim == 2 and image.dtype == np.float32)
        else luminance(image)
    )
    work, k = _reduce(gray, WORK_SIZE)
    best = None
    for sigma in (1.5, 3.0):
        pts, _vals = _corner_candidates(work, sigma)
        if len(pts) < 9:
            continue
        score, contrast = _ring_test(work, pts, radius=max(3.0, 2.5 * sigma))
        good = (score > 0.25) & (contrast > 0.1 * float(np.percentile(contrast, 95)))
        pts = pts[good]
        if len(pts) < 9:
            continue
        pts = _refine_corners(work, pts, radius=max(2, int(round(2 * sigma))))
        # Seeds: corners near the middle of the corner cloud and the strongest ones (candidates are sorted
        # by strength), so a second, smaller board (a monitor showing one) does not hide the real one.
        centre = np.median(pts, axis=0)
        seeds = list(
            dict.fromkeys([*np.argsort(np.hypot(*(pts - centre).T))[:5].tolist(), *range(min(6, len(pts)))])
        )
        tried = set()
        for seed in seeds:
            if seed in tried:
                continue
            labels = _grow_lattice(pts, int(seed))
            tried.update(labels.values())
            if not labels:
                continue
            grid = _complete_rectangle(labels, pattern_size)
            if grid is None:
                continue
            quad = pts[grid[0][[0, 0, -1, -1], [0, -1, -1, 0]]]
            d1, d2 = quad[2] - quad[0], quad[3] - quad[1]
            area = 0.5 * abs(float(d1[0] * d2[1] - d1[1] * d2[0]))
            # The most corners wins; among equal lattices the largest in the image (the board in front).
            rank = (grid[0].size, area)
            if best is None or rank > best[0]:
                best = (rank, grid, pts)
    if best is None:
        size = f"{pattern_size[0]} x {pattern_size[1]} " if pattern_size else ""
        raise CalibrationError(
            f"No {size}chessboard was found: the inner corners must be visible and the board reasonably "
            "sharp; mark the lines by hand instead."
        )
    _rank, (index, _rows, _cols), pts = best
    corners = pts[index] * k
    corners = _orient_lattice(corners, pattern_size)
    return _chessboard_lines(gray, corners, k)


def _complete_rectangle(labels, pattern_size):
    """The largest full rectangle of labelled lattice cells. Returns (index (R, C), rows, cols) or None."""
    keys = np.array(list(labels))
    i0, j0 = keys.min(axis=0)
    i1, j1 = keys.max(axis=0)
    occ = np.zeros((i1 - i0 + 1, j1 - j0 + 1), dtype=bool)
    idx = np.full(occ.shape, -1)
    for (i, j), v in labels.items():
        occ[i - i0, j - j0] = True
        idx[i - i0, j - j0] = v
    # Trim rows/columns at the borders that are incomplete (a chessboard's inner corners form a rectangle).
    while occ.size and not occ.all():
        fill = [occ[0].mean(), occ[-1].mean(), occ[:, 0].mean(), occ[:, -1].mean()]
        worst = int(np.argmin(fill))
        sl = [np.s_[1:], np.s_[:-1]]
        if worst < 2:
            occ, idx = occ[sl[worst]], idx[sl[worst]]
        else:
            occ, idx = occ[:, sl[worst - 2]], idx[:, sl[worst - 2]]
    if occ.size == 0 or min(occ.shape) < 3:
        return None
    if pattern_size is not None:
        want = (pattern_size[1], pattern_size[0])
        if occ.shape not in (want, want[::-1]):
            return None
    return idx, occ.shape[0], occ.shape[1]


def _orient_lattice(corners, pattern_size):
    """Arrange an (R, C, 2) corner lattice: rows run towards +X (rightwards on screen), columns towards +Y,
    with Z = X x Y facing the camera; rows have pattern_size[0] corners when given."""
    r, c = corners.shape[:2]
    if pattern_size is not None:
        if (c, r) != tuple(pattern_size):
            corners = corners.transpose(1, 0, 2)
    else:
        # Rows along the direction with more corners; ties: the more horizontal direction.
        along_rows = corners[:, -1] - corners[:, 0]
        along_cols = corners[-1] - corners[0]
        horiz_rows = float(np.mean(np.abs(along_rows[:, 0]) / np.hypot(*along_rows.T)))
        horiz_cols = float(np.mean(np.abs(along_cols[:, 0]) / np.hypot(*along_cols.T)))
        if r > c or (r == c and horiz_cols > horiz_rows):
            corners = corners.transpose(1, 0, 2)
    x_dir = np.mean(corners[:, -1] - corners[:, 0], axis=0)
    if x_dir[0] < 0:
        corners = corners[:, ::-1]
        x_dir = -x_dir
    y_dir = np.mean(corners[-1] - corners[0], axis=0)
    # Z = X x Y towards the camera: on screen (y down) X to Y turns counter-clockwise, cross < 0.
    if x_dir[0] * y_dir[1] - x_dir[1] * y_dir[0] > 0:
        corners = corners[::-1]
    return corners


def _chessboard_lines(gray, corners, k):
    rows, cols = corners.shape[:2]
    band = max(4.0, 2.0 * k + 2.0)
    x_lines, y_lines, x_segs, y_segs = [], [], [], []
    warnings = []
    for r in range(rows):
        seg = np.concatenate([corners[r, 0], corners[r, -1]])
        try:
            x_lines.append(snap_line(gray, seg, band_px=band, angle_tol_deg=1.0, kind="step"))
        except CalibrationError as err:
            raise CalibrationError(
                f"A chessboard was found but row {r + 1} could not be snapped: {err}"
            ) from None
        x_segs.append(seg)
    for c in range(cols):
        seg = np.concatenate([corners[0, c], corners[-1, c]])
        try:
            y_lines.append(snap_line(gray, seg, band_px=band, angle_tol_deg=1.0, kind="step"))
        except CalibrationError as err:
            raise CalibrationError(
                f"A chessboard was found but column {c + 1} could not be snapped: {err}"
            ) from None
        y_segs.append(seg)
    # Cut the snapped lines at their first and last crossings with the other family.
    xl = [r.line for r in x_lines]
    yl = [r.line for r in y_lines]
    x_cut = []
    for r, line in enumerate(xl):
        a, b = _point(line, yl[0]), _point(line, yl[-1])
        x_cut.append(np.concatenate([a, b]) if a is not None and b is not None else x_segs[r])
    y_cut = []
    for c, line in enumerate(yl):
        a, b = _point(line, xl[0]), _point(line, xl[-1])
        y_cut.append(np.concatenate([a, b]) if a is not None and b is not None else y_segs[c])
    for res in x_lines + y_lines:
        warnings.extend(res.warnings)
    # The corners as crossings of the snapped lines: more precise than the corner detector.
    crossed = corners.copy()
    for r in range(rows):
        for c in range(cols):
            p = _point(xl[r], yl[c])
            if p is not None and np.hypot(*(p - corners[r, c])) < 3.0 * k + 2.0:
                crossed[r, c] = p
    return ChessboardDetection(
        corners=crossed,
        x_lines=x_lines,
        y_lines=y_lines,
        x_segments=np.array(x_cut),
        y_segments=np.array(y_cut),
        warnings=warnings,
    )


def detect_board(image, pattern="auto", pattern_size=None):
    """Find a calibration board: 'grid' (the paper's 3x3 board), 'chessboard', or 'auto' (chessboard first).

    Returns a BoardDetection or a ChessboardDetection. Raises CalibrationError when none is found.
    """
    gray = luminance(image)
    if pattern == "grid":
        return detect_grid_board(gray)
    if pattern == "chessboard":
        return detect_chessboard(gray, pattern_size)
    if pattern != "auto":
        raise CalibrationError("The board pattern must be 'auto', 'grid' or 'chessboard'.")
    try:
        return detect_chessboard(gray, pattern_size)
    except CalibrationError:
        pass
    try:
        return detect_grid_board(gray)
    except CalibrationError:
        raise CalibrationError(
            "No calibration board was found (neither a chessboard nor the 3x3 grid board); mark the lines or "
            "the grid points by hand."
        ) from None
