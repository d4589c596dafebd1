# SPDX-License-Identifier: GPL-3.0-or-later
"""The camera position from the marks: the scene origin pixel, the scale, Eq. (9) and Eq. (5).

The origin is ``scale.origin``, else ``origin``, else the crossing of the first lines of the first two sets;
Eq. (9) gives the depth r0 from the scale point at ``scale.distance``; h = -r0 R m_origin (Eq. 5, scene
units).
``camera_position_std`` is first order over f, R, the principal point (the 6x6 covariance over f, the
rotation vector and the principal point) and the two marked pixels. Pixels top-left origin; R rows = scene
axes in camera coordinates. docs/design.md "Pose".
"""

import math

import numpy as np

from ..errors import CalibrationError
from ..frame import axis_angle_std_deg_py
from ..pose import blender_matrix_world_py, camera_position_py, origin_distance_py, project_scene_points_py
from .schema import PLACEHOLDER_DISTANCE, _check_extent, _point, _positive_scale


def _ray(px, pp, f):
    """N-vector of one pixel, Eq. (10), as a 3-tuple."""
    x, y = float(px[0]) - float(pp[0]), float(px[1]) - float(pp[1])
    k = 1.0 / math.sqrt(x * x + y * y + f * f)
    return (x * k, y * k, f * k)


def _default_origin(seg1, seg2, s):
    """Pixel where the first lines of the first two sets meet (homogeneous pixel coordinates); the principal
    point when they are parallel in the image or meet absurdly far away."""
    x1, y1, x2, y2 = seg1
    u1, v1, u2, v2 = seg2
    a = (y1 - y2, x2 - x1, x1 * y2 - x2 * y1)
    b = (v1 - v2, u2 - u1, u1 * v2 - u2 * v1)
    w = a[0] * b[1] - a[1] * b[0]
    x = a[1] * b[2] - a[2] * b[1]
    y = a[2] * b[0] - a[0] * b[2]
    limit = 100 * s.size
    if w == 0 or abs(x / w - s.cx) > limit or abs(y / w - s.cy) > limit:
        return (s.cx, s.cy)
    return (x / w, y / w)


def _position(R, f, pp, origin_px, q_px, C, distance):
    """Eq. (9) and Eq. (5): (h (3,), r0) for the rotation R, focal length f and principal point pp."""
    m_o = _ray(origin_px, pp, f)
    m_q = _ray(q_px, pp, f)
    r0 = origin_distance_py(m_o, m_q, R[C], distance)
    return camera_position_py(R, m_o, r0), r0


def _position_covariance(R, f, pp, origin_px, q_px, C, distance, cov_params, point_var):
    """First-order covariance (4, 4) of (h, r0) by central differences over p = (f, w (3), c_x, c_y,
    origin (2), point (2)) with covariance diag(cov_params (6, 6), point_var I4), Eqs. (5), (9) evaluated
    for all perturbations at once. The marked origin and scale point are taken to carry the same isotropic
    noise as the line endpoints."""
    Cp = np.zeros((10, 10))
    Cp[:6, :6] = cov_params
    Cp[6:, 6:] = point_var * np.eye(4)
    steps = np.sqrt(np.maximum(np.diag(Cp), 0.0)) * 1e-3
    D = np.concatenate([np.diag(steps), -np.diag(steps)])  # (20, 10)
    w = D[:, 1:4]
    K = np.zeros((20, 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    # exp([w]x) to second order: the steps are ~1e-3 sigma, far below where the cubic term matters.
    Rs = R @ (np.eye(3) + K + 0.5 * K @ K).transpose(0, 2, 1)
    fs = f + D[:, 0]
    pps = pp + D[:, 4:6]

    def rays(px):
        r = np.empty((20, 3))
        r[:, :2] = px - pps
        r[:, 2] = fs
        return r / np.sqrt(np.einsum("ai,ai->a", r, r))[:, None]

    m_o = rays(origin_px + D[:, 6:8])
    m_q = rays(q_px + D[:, 8:10])
    e3 = Rs[:, C]
    a = np.einsum("ai,ai->a", m_o, e3)
    b = np.einsum("ai,ai->a", m_q, e3)
    den = np.linalg.norm(a[:, None] * m_q - b[:, None] * m_o, axis=1)
    r0 = np.abs(b) * distance / den
    h = -r0[:, None] * np.einsum("aij,aj->ai", Rs, m_o)
    val = np.column_stack([h, r0])
    J = np.zeros((4, 10))
    nz = steps > 0
    J[:, nz] = ((val[:10] - val[10:]) / (2 * np.where(nz, steps, 1.0))[:, None]).T[:, nz]
    return J @ Cp @ J.T


def _pose_marks(problem, s):
    """The marked pose references: (origin_px (2,) or None, scale point q_px (2,) or None, distance or
    None), validated. None for the origin means the default (``_default_origin``)."""
    scale = problem.get("scale")
    origin_px = None
    distance = None
    q_px = None
    if scale is not None:
        if not isinstance(scale, dict):
            raise CalibrationError(
                'The scale must be an object {"origin": [x, y], "point": [x, y], "distance": d}.'
            )
        if scale.get("origin") is not None:
            origin_px = _point(scale["origin"], "scale.origin")
        if scale.get("point") is None or scale.get("distance") is None:
            raise CalibrationError("The scale needs a point and its distance from the origin in scene units.")
        q_px = _point(scale["point"], "scale.point")
        distance = _positive_scale(scale["distance"], "scale.distance")
        _check_extent(q_px, s, "scale.point")
    if origin_px is None and problem.get("origin") is not None:
        origin_px = _point(problem["origin"], "origin")
    if origin_px is not None:
        _check_extent(origin_px, s, "The origin")
    return origin_px, q_px, distance


def _origin_pixel(marks, sets, s):
    """The pose origin: the marked one, else the crossing of the first lines of the first two sets."""
    origin_px = marks[0]
    if origin_px is None:
        origin_px = _default_origin(sets[0].first_end(), sets[1].first_end(), s)
        _check_extent(origin_px, s, "The origin")
    return origin_px


def _pose_lines(marks, s, sets, mapping, f, R, cov_w, result, warnings, cov_params, point_var):
    """The pose part of a lines-mode result. R: rows (3-tuples); cov_w: 3x3 nested lists (scaled);
    cov_params: a function returning the (6, 6) covariance of (f, w, principal point), needed only with a
    scale."""
    _, q_px, distance = marks
    origin_px = _origin_pixel(marks, sets, s)
    cx, cy = float(s.pp[0]), float(s.pp[1])
    m_o = _ray(origin_px, s.pp, f)
    A = mapping[sets[0].name][0]
    B = mapping[sets[1].name][0]
    C = 3 - A - B
    if q_px is not None:
        h, r0 = _position(R, f, s.pp, origin_px, q_px, C, distance)
        ch = _position_covariance(
            np.array(R),
            f,
            s.pp,
            np.asarray(origin_px, dtype=float),
            q_px,
            C,
            distance,
            cov_params(),
            point_var,
        )
        result["camera_position"] = list(h)
        result["camera_distance"] = r0
        result["camera_position_std"] = np.sqrt(np.maximum(np.diag(ch)[:3], 0.0)).tolist()
        result["camera_distance_std"] = math.sqrt(max(ch[3, 3], 0.0))
        axis_length = distance
        h_display = h
    else:
        result["camera_position"] = None
        result["camera_distance"] = None
        result["camera_position_std"] = None
        result["camera_distance_std"] = None
        axis_length = 1.0
        h_display = camera_position_py(R, m_o, PLACEHOLDER_DISTANCE)
        warnings.append(
            "No scale is given, so the camera is placed at distance 10 from the origin; add a scale "
            "reference (a second point at a known distance) to fix the camera position."
        )
    rows = [list(r) for r in R]
    result["rotation"] = rows
    result["axes_camera"] = [list(r) for r in R]
    result["rotation_std_deg"] = axis_angle_std_deg_py(R, cov_w)
    result["camera_matrix_world"] = blender_matrix_world_py(R, h_display)
    result["horizon"] = {"nvector": list(R[2])}
    result["origin_px"] = [float(origin_px[0]), float(origin_px[1])]
    L = axis_length
    pts = ((0.0, 0.0, 0.0), (L, 0.0, 0.0), (0.0, L, 0.0), (0.0, 0.0, L))
    result["board_points_px"] = project_scene_points_py(R, h_display, f, cx, cy, pts)
    result["board_axis_length"] = axis_length
