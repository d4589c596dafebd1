# SPDX-License-Identifier: GPL-3.0-or-later
"""N-vectors of image points and lines, and the change of focal length (Eqs. 10-12, 16).

Frames and units: pixels have their origin at the top-left corner of the image, x right, y down. The camera
frame is x right, y down, z forward; image coordinates are measured from the principal point ``(cx, cy)`` and
the image plane lies at distance ``f`` (pixels) in front of the viewpoint. An N-vector is a unit 3-vector in
that camera frame: for a point, the direction of its viewing ray; for a line, the unit normal of the plane
through the viewpoint and the line.
"""

import math

import numpy as np

# Below this |m3| an N-vector is treated as a point at infinity (its image would lie beyond ~1e12 f).
INFINITY_M3 = 1e-12


def _normalize_rows(a):
    """Rows of ``a`` (..., 3) scaled to unit length (N[.] of the paper)."""
    # |a| as np.linalg.norm(a, axis=-1) forms it (the square root of the sum of squares), without its checks
    return a / np.sqrt((a * a).sum(axis=-1, keepdims=True))


def point_nvectors(points_px, principal_point, f):
    """N-vectors of image points, Eq. (10): m = N[(x - cx, y - cy, f)].

    points_px: (N, 2) pixels; principal_point: (2,) pixels; f: focal length in pixels.
    Returns (N, 3) unit vectors in the camera frame (z >= 0).
    """
    p = np.asarray(points_px, dtype=float).reshape(-1, 2)
    c = np.asarray(principal_point, dtype=float)
    rays = np.empty((p.shape[0], 3))
    rays[:, :2] = p - c
    rays[:, 2] = f
    return _normalize_rows(rays)


def line_nvector_from_endpoints(segments, principal_point, f):
    """N-vectors of the lines through two image points, Eqs. (11)-(12): n = N[(p1, f) x (p2, f)].

    segments: (N, 4) rows [x1, y1, x2, y2] in pixels. The sign follows the drawing order p1 -> p2
    (the paper leaves it arbitrary). Returns (N, 3) unit vectors; a zero-length segment gives NaN rows,
    which callers must reject first.
    """
    s = np.asarray(segments, dtype=float).reshape(-1, 4)
    c = np.asarray(principal_point, dtype=float)
    a1 = s[:, 0] - c[0]
    b1 = s[:, 1] - c[1]
    a2 = s[:, 2] - c[0]
    b2 = s[:, 3] - c[1]
    # (a1, b1, f) x (a2, b2, f) divided by f: (A, B, C/f) of the line Ax + By + C = 0 (Eq. 11).
    n = np.empty((s.shape[0], 3))
    n[:, 0] = b1 - b2
    n[:, 1] = a2 - a1
    n[:, 2] = (a1 * b2 - b1 * a2) / f
    with np.errstate(invalid="ignore", divide="ignore"):
        return _normalize_rows(n)


def rescale_point_nvectors(m, f_old, f_new):
    """Point N-vectors computed with focal length ``f_old``, re-expressed for ``f_new``, Eq. (16).

    m: (N, 3) or (3,). Returns the same shape: N[(m1, m2, (f_new / f_old) m3)].
    """
    m = np.array(m, dtype=float)
    m[..., 2] *= f_new / f_old
    return _normalize_rows(m)


def rescale_line_nvectors(n, f_old, f_new):
    """Line N-vectors computed with focal length ``f_old``, re-expressed for ``f_new``, Eq. (16).

    n: (N, 3) or (3,). Returns the same shape: N[(n1, n2, (f_old / f_new) n3)].
    """
    n = np.array(n, dtype=float)
    n[..., 2] *= f_old / f_new
    return _normalize_rows(n)


def image_point(m, principal_point, f):
    """Pixel position of the point with N-vector ``m`` (3,), the inverse of Eq. (10).

    Returns an array (2,) in pixels, or None when the point is at infinity (|m3| below INFINITY_M3, i.e.
    lines parallel in the image). Either sign of ``m`` gives the same point.
    """
    px = image_point_py(
        (float(m[0]), float(m[1]), float(m[2])),
        float(principal_point[0]),
        float(principal_point[1]),
        float(f),
    )
    return None if px is None else np.array(px)


def image_point_py(m, cx, cy, f):
    """image_point on a 3-tuple and floats; returns [x, y] (a list) or None."""
    if abs(m[2]) <= INFINITY_M3 * max(1.0, math.hypot(m[0], m[1])):
        return None
    return [cx + f * m[0] / m[2], cy + f * m[1] / m[2]]


def rescale_point_py(m, f_old, f_new):
    """rescale_point_nvectors for one N-vector as a 3-tuple (Eq. 16)."""
    z = m[2] * (f_new / f_old)
    k = 1.0 / math.sqrt(m[0] * m[0] + m[1] * m[1] + z * z)
    return (m[0] * k, m[1] * k, z * k)
