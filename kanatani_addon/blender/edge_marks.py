# SPDX-License-Identifier: GPL-3.0-or-later
"""Edge points of a line mark: written, read and checked without triggering a solve.

A line mark is either two endpoints, or edge points measured along an image edge (imported from a problem
JSON, or found by snapping) with the endpoints for display. The edge points belong to the endpoints they
were measured with (``line.edge_segment``): once an endpoint moves they no longer count. Points are (K, 2)
pixels in the project convention (top-left origin, x right, y down). The property groups are in
properties.py; this module only reads and writes them, so that problem.py can use it without importing the
data model's update callbacks (which solve).
"""

import math

import numpy as np

from ..nvector.errors import CalibrationError
from .live import suspend_live_solve

# An edge-point line needs three points: two fix the line, the third measures how well it fits
# (docs/problem-schema.md; the core estimates the noise from the residuals).
MIN_EDGE_POINTS = 3
# Endpoints within this distance (pixels) of where the edge points were attached count as unmoved.
_SAME_ENDPOINT_PX = 1e-4


def _segment(line):
    return (float(line.p1[0]), float(line.p1[1]), float(line.p2[0]), float(line.p2[1]))


def edge_points_current(line):
    """True while the endpoints are where they were when the edge points were attached."""
    moved = max(abs(a - b) for a, b in zip(_segment(line), line.edge_segment, strict=True))
    return moved <= _SAME_ENDPOINT_PX


def fitted_endpoints(points):
    """Endpoints (4,) of the least-squares line through ``points`` (K, 2) pixels: the extreme points projected
    onto it, ordered from the first point towards the last (the direction nvector.lines.fit_line gives)."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    centroid = p.mean(axis=0)
    q = p - centroid
    direction = np.linalg.eigh(q.T @ q)[1][:, 1]
    if np.dot(p[-1] - p[0], direction) < 0:
        direction = -direction
    s = q @ direction
    return np.concatenate([centroid + s.min() * direction, centroid + s.max() * direction])


def set_edge_points(line, points, endpoints=None, kind=""):
    """Make ``line`` an edge-point line: ``points`` (K, 2) pixels, K >= 3, with ``endpoints`` (4,)
    x1, y1, x2, y2 for display and direction (None or zero length: the fitted endpoints, see
    :func:`fitted_endpoints`). ``kind`` says what was measured ("" when imported).

    Writes no live solve (the caller solves once afterwards). Raises CalibrationError for unusable points;
    the line is then unchanged.
    """
    try:
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
    except (TypeError, ValueError):
        raise CalibrationError("Edge points must be a list of [x, y] pixel positions.") from None
    if len(pts) < MIN_EDGE_POINTS:
        raise CalibrationError(
            f"An edge-point line needs at least {MIN_EDGE_POINTS} edge points, not {len(pts)}."
        )
    if not np.all(np.isfinite(pts)):
        raise CalibrationError("An edge point has a non-finite coordinate.")
    if float(np.ptp(pts, axis=0).max()) < 1e-6:
        raise CalibrationError("The edge points of a line all coincide; they must be spread along the edge.")
    ends = None
    if endpoints is not None:
        ends = np.asarray(endpoints, dtype=float).reshape(-1)
        if ends.shape != (4,) or not np.all(np.isfinite(ends)):
            raise CalibrationError(
                "The endpoints of an edge-point line must be four finite numbers [x1, y1, x2, y2]."
            )
        if math.hypot(ends[2] - ends[0], ends[3] - ends[1]) < 1e-6:
            ends = None
    if ends is None:
        ends = fitted_endpoints(pts)
    with suspend_live_solve():
        line.p1 = (float(ends[0]), float(ends[1]))
        line.p2 = (float(ends[2]), float(ends[3]))
        collection = line.edge_points
        collection.clear()
        for _ in range(len(pts)):
            collection.add()
        collection.foreach_set("co", pts.astype(np.float32).ravel())
        line.edge_segment = _segment(line)  # as stored (32-bit), so that the comparison is exact
        line.edge_kind = kind


def clear_edge_points(line):
    """Turn ``line`` back into a plain two-point mark (its endpoints stay)."""
    line.edge_points.clear()
    line.edge_kind = ""


def line_edge_points(line):
    """The edge points (K, 2) float32 pixels of an edge-point line, or None for a two-point mark."""
    count = len(line.edge_points)
    if count < MIN_EDGE_POINTS or not edge_points_current(line):
        return None
    flat = np.empty(2 * count, dtype=np.float32)
    line.edge_points.foreach_get("co", flat)
    return flat.reshape(count, 2)


def edge_point_residuals(points):
    """Signed distances (K,) pixels of ``points`` (K, 2) from their least-squares line: what the solve fits
    (Appendix A); positive on the left-hand side of the direction first -> last point."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    ends = fitted_endpoints(p)
    direction = ends[2:] - ends[:2]
    direction /= np.linalg.norm(direction)
    normal = np.array([-direction[1], direction[0]])
    return (p - p.mean(axis=0)) @ normal
