# SPDX-License-Identifier: GPL-3.0-or-later
"""Camera pose and motion: Eqs. (4), (5), (8), (9), and the Blender world matrix.

R (3, 3) is the paper's rotation of Eq. (4): its rows are the scene axes e1, e2, e3 in the camera frame
(x right, y down, z forward). h (3,) is the camera position in scene coordinates (Eq. 5). A scene point
X_s has camera coordinates X_c = R^T (X_s - h).
"""

import numpy as np

from . import vec3
from .errors import CalibrationError


def origin_distance(m_origin, m_q, e3, distance):
    """Distance r0 from the viewpoint to the scene origin, Eq. (9).

    m_origin, m_q: (3,) N-vectors of the origin and of a point Q on the scene X-Y plane; e3: (3,) the plane
    normal in the camera frame; distance: |O-bar Q| in scene units.
    r0 = |(m_Q, e3)| |O-bar Q| / || (m_O, e3) m_Q - (m_Q, e3) m_O ||.
    """

    def t(v):
        return (float(v[0]), float(v[1]), float(v[2]))

    return origin_distance_py(t(m_origin), t(m_q), t(e3), float(distance))


def origin_distance_py(m_o, m_q, e3, distance):
    """origin_distance on 3-tuples."""
    a = vec3.dot(m_o, e3)
    b = vec3.dot(m_q, e3)
    den = vec3.norm((a * m_q[0] - b * m_o[0], a * m_q[1] - b * m_o[1], a * m_q[2] - b * m_o[2]))
    if not den > 1e-12:
        raise CalibrationError(
            "The scale reference point coincides with the origin in the image; mark a second point at a "
            "known distance from the origin."
        )
    return abs(b) * distance / den


def camera_position(R, m_origin, r0):
    """Camera position h in scene coordinates, Eq. (5): h = -r0 R m_O. R: (3, 3); m_origin: (3,)."""
    return -float(r0) * (np.asarray(R, dtype=float) @ np.asarray(m_origin, dtype=float))


def camera_position_py(R, m_origin, r0):
    """camera_position on rows (3-tuples) and a 3-tuple; returns a 3-tuple."""
    return (-r0 * vec3.dot(R[0], m_origin), -r0 * vec3.dot(R[1], m_origin), -r0 * vec3.dot(R[2], m_origin))


def relative_motion(R1, h1, R2, h2):
    """Motion {R~, h~} of the camera between two poses, Eq. (8): R~ = R1^T R2, h~ = R1^T (h2 - h1).

    R1, R2: (3, 3); h1, h2: (3,) in scene units. R~ has the axes of the second camera frame as its
    columns in the first camera frame; h~ is the displacement in the first camera frame.
    """
    R1 = np.asarray(R1, dtype=float)
    dh = np.asarray(h2, dtype=float) - np.asarray(h1, dtype=float)
    return R1.T @ np.asarray(R2, dtype=float), R1.T @ dh


def blender_matrix_world(R, h):
    """4x4 world matrix of a Blender camera (local -Z forward, +Y up) at pose {R, h}.

    A camera-frame vector v_c has scene coordinates R v_c, and Blender's camera local frame is
    diag(1, -1, -1) times the camera frame, so matrix_world = [[R diag(1, -1, -1), h], [0, 0, 0, 1]].
    """
    M = np.eye(4)
    M[:3, :3] = np.asarray(R, dtype=float) @ np.diag([1.0, -1.0, -1.0])
    M[:3, 3] = np.asarray(h, dtype=float)
    return M


def blender_matrix_world_py(R, h):
    """blender_matrix_world on rows and a 3-sequence; returns a nested list (4 rows of 4 floats)."""
    return [[R[i][0], -R[i][1], -R[i][2], h[i]] for i in range(3)] + [[0.0, 0.0, 0.0, 1.0]]


def project_scene_points_py(R, h, f, cx, cy, points):
    """project_scene_points on rows R, a 3-sequence h and a list of 3-sequences; the same list result."""
    out = []
    for X in points:
        d = (X[0] - h[0], X[1] - h[1], X[2] - h[2])
        # X_c = R^T d: component j is column j of R dotted with d.
        x = R[0][0] * d[0] + R[1][0] * d[1] + R[2][0] * d[2]
        y = R[0][1] * d[0] + R[1][1] * d[1] + R[2][1] * d[2]
        z = R[0][2] * d[0] + R[1][2] * d[1] + R[2][2] * d[2]
        if z <= 1e-12 * max(1.0, abs(x), abs(y), abs(z)):
            out.append(None)
        else:
            out.append([cx + f * x / z, cy + f * y / z])
    return out


def project_scene_points(R, h, f, principal_point, points):
    """Pixels (N, 2) of scene points (N, 3) seen by the camera {R, h} with focal length f (pixels).

    X_c = R^T (X_s - h), pixel = principal_point + f (X_c1, X_c2) / X_c3. Points behind the camera
    (X_c3 <= 0) give None rows in the returned list.
    """
    Xc = scene_to_camera(R, h, points)
    pixels = camera_to_pixels(f, principal_point, Xc)
    return [
        None if not front else [float(u), float(v)]
        for (u, v), front in zip(pixels, in_front(Xc), strict=True)
    ]


def scene_to_camera(R, h, points):
    """Camera coordinates (N, 3) of scene points (N, 3) for the camera {R, h}: X_c = R^T (X_s - h).

    R (3, 3) has the scene axes e1, e2, e3 as rows in camera coordinates (Eq. 4), h (3,) is the camera
    position in the scene (Eq. 5); the camera frame is x right, y down, z forward.
    """
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    return (P - np.asarray(h, dtype=float)) @ np.asarray(R, dtype=float)


def camera_to_pixels(f, principal_point, camera_points):
    """Pixels (N, 2) of camera-frame points (N, 3): principal_point + f (x, y) / z (the pinhole).

    No check of z: points at or behind the camera give meaningless (or infinite) pixels; see
    :func:`in_front`.
    """
    Xc = np.asarray(camera_points, dtype=float).reshape(-1, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.asarray(principal_point, dtype=float) + f * Xc[:, :2] / Xc[:, 2:3]


def in_front(camera_points):
    """(N,) bool: camera-frame points (N, 3) in front of the camera, z > 1e-12 max(1, |x|, |y|, |z|)."""
    Xc = np.asarray(camera_points, dtype=float).reshape(-1, 3)
    return Xc[:, 2] > 1e-12 * np.maximum(1.0, np.abs(Xc).max(axis=1))
