# SPDX-License-Identifier: GPL-3.0-or-later
"""Synthetic cameras and Manhattan scenes for the nvector tests (pixels top-left origin, y down;
camera frame x right, y down, z forward; R rows = scene axes in camera coordinates)."""

import numpy as np


def random_rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def look_at_rotation(camera_position, target, up=(0.0, 0.0, 1.0)):
    """Paper's R (rows e_k in camera coords) for a camera at ``camera_position`` looking at ``target``
    (scene coordinates), image y pointing down (away from ``up``)."""
    c = np.asarray(camera_position, float)
    z = np.asarray(target, float) - c
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, (0.0, 1.0, 0.0))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    # Columns of the camera-to-scene matrix are the camera axes in scene coordinates; R = that matrix.
    return np.column_stack([x, y, z])


def project(R, h, f, pp, X):
    """Pixels (N, 2) of scene points X (N, 3)."""
    Xc = (np.asarray(X, float) - h) @ R
    return np.asarray(pp) + f * Xc[:, :2] / Xc[:, 2:3]


def scene_segments(R, h, f, pp, axis, count, rng, spread=2.0, half_length=1.0, centre=(0.0, 0.0, 0.0)):
    """``count`` segments (count, 4) in pixels of scene lines parallel to scene axis ``axis`` (0, 1, 2),
    drawn towards +axis, with random offsets in a cube of size ``spread`` about ``centre``."""
    d = np.zeros(3)
    d[axis] = 1.0
    base = np.asarray(centre, float) + rng.uniform(-spread / 2, spread / 2, size=(count, 3))
    p1 = project(R, h, f, pp, base - half_length * d)
    p2 = project(R, h, f, pp, base + half_length * d)
    return np.hstack([p1, p2])


def manhattan_camera(rng, f=None, W=1280, H=960, distance=8.0):
    """A random camera looking at the scene origin from a generic direction, seeing all three axes in
    perspective. Returns (R, h, f, pp, (W, H))."""
    if f is None:
        f = rng.uniform(600, 2000)
    pp = np.array([W / 2 + rng.uniform(-30, 30), H / 2 + rng.uniform(-30, 30)])
    az = rng.uniform(0.3, 1.3) + rng.integers(0, 4) * np.pi / 2
    el = rng.uniform(0.35, 0.9)
    h = distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    target = rng.uniform(-0.3, 0.3, size=3)
    R = look_at_rotation(h, target)
    return R, h, f, pp, (W, H)
