# SPDX-License-Identifier: GPL-3.0-or-later
"""Principal point and focal length from three orthogonal vanishing points.

The paper assumes a known principal point (Sect. 9). With three mutually orthogonal vanishing points
v1, v2, v3 (pixels) the principal point is the orthocentre of their triangle, and
f^2 = -(v1 - p) . (v2 - p) (the same for every pair). The first-order covariance of (p, f) follows from the
covariances of the vanishing points (Prop. 2) mapped to pixels. All vanishing points must be finite.
"""

import numpy as np

from .errors import CalibrationError


def vanishing_point_pixel_covariance(m, V, principal_point, f):
    """Image position (2,) in pixels and its covariance (2, 2) of a finite vanishing point with N-vector
    m (3,) and covariance V (3, 3) at focal length f: v = c + f (m1, m2) / m3."""
    m = np.asarray(m, dtype=float)
    J = (f / m[2]) * np.array([[1.0, 0.0, -m[0] / m[2]], [0.0, 1.0, -m[1] / m[2]]])
    v = np.asarray(principal_point, dtype=float) + f * m[:2] / m[2]
    return v, J @ np.asarray(V, dtype=float) @ J.T


def _orthocentre_and_focal(v):
    v1, v2, v3 = v
    A = np.array([v1 - v2, v2 - v3])
    b = np.array([(v1 - v2) @ v3, (v2 - v3) @ v1])
    p = np.linalg.solve(A, b)
    f2 = -(v1 - p) @ (v2 - p)
    return p, f2


def principal_point_from_vanishing_points(v, cov):
    """Orthocentre principal point and focal length from three orthogonal vanishing points.

    v: (3, 2) pixels; cov: (3, 2, 2) their covariances (independent). Returns (p (2,), f, covariance (3, 3) of
    (p_x, p_y, f)). Raises CalibrationError when the triangle is degenerate or not acute (no real f).
    """
    v = np.asarray(v, dtype=float)
    size = float(np.abs(v - v.mean(axis=0)).max())
    A = np.array([v[0] - v[1], v[1] - v[2]])
    if not abs(np.linalg.det(A)) > 1e-12 * size**2:
        raise CalibrationError(
            "The three vanishing points lie on one line, so they give no principal point; check that the "
            "three line sets are mutually perpendicular in the scene."
        )
    p, f2 = _orthocentre_and_focal(v)
    if not f2 > 0:
        raise CalibrationError(
            "The three vanishing points form an obtuse triangle, which no camera produces; check that the "
            "three line sets are mutually perpendicular in the scene."
        )
    f = float(np.sqrt(f2))
    # Central differences on the six coordinates: the map is smooth and tiny, exactness is not at stake.
    h = 1e-6 * size
    Jac = np.zeros((3, 6))
    for i in range(6):
        d = np.zeros(6)
        d[i] = h
        pp_, f2p = _orthocentre_and_focal(v + d.reshape(3, 2))
        pm_, f2m = _orthocentre_and_focal(v - d.reshape(3, 2))
        Jac[:2, i] = (pp_ - pm_) / (2 * h)
        Jac[2, i] = (np.sqrt(max(f2p, 0.0)) - np.sqrt(max(f2m, 0.0))) / (2 * h)
    C = np.zeros((6, 6))
    for k in range(3):
        C[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] = cov[k]
    return p, f, Jac @ C @ Jac.T
