# SPDX-License-Identifier: GPL-3.0-or-later
"""Synthetic square-grid boards for the grid tests (no tests here).

Pixels: top-left origin, y down. Camera frame: x right, y down, z forward. R: the paper's rotation (rows
e1, e2, e3 in camera coordinates); t: the scene origin P9 in camera coordinates, in squares; h = -R t.
"""

import numpy as np

from kanatani_addon.nvector.grid import GRID_COORDINATES, project_grid

# Columns e1, e2, e3 of a board facing the camera upright: X right, Y up in the image, Z towards the camera.
FACING = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]).T


def rotation_about(axis, angle):
    """Rotation matrix (3, 3) by ``angle`` radians about ``axis`` (Rodrigues)."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def board_camera(rng, tilt_deg=None, f=None, size=(1920, 1080), coverage=0.35, roll=0.4):
    """A random camera seeing the board in front of it, all nine points inside the image.

    tilt_deg: angle between the board normal and the optical axis (default uniform in 20..60 degrees),
    about a random axis in the image plane; roll: maximum in-plane rotation, radians; coverage: board width
    as a fraction of the image width, roughly. Returns (f, R, t, principal_point, size).
    """
    W, H = size
    for _ in range(1000):
        fi = rng.uniform(800.0, 2500.0) if f is None else float(f)
        pp = np.array([W / 2 + rng.uniform(-25, 25), H / 2 + rng.uniform(-25, 25)])
        tilt = np.radians(rng.uniform(20.0, 60.0) if tilt_deg is None else tilt_deg)
        phi = rng.uniform(0.0, 2.0 * np.pi)
        Rc = (
            rotation_about([np.cos(phi), np.sin(phi), 0.0], tilt)
            @ rotation_about([0, 0, 1], rng.uniform(-roll, roll))
            @ FACING
        )
        R = Rc.T
        d = 2.0 * fi / (coverage * W)
        t = np.array([rng.uniform(-0.15, 0.15) * d * W / fi, rng.uniform(-0.15, 0.15) * d * H / fi, d])
        X = t + GRID_COORDINATES[:, :1] * R[0] + GRID_COORDINATES[:, 1:] * R[1]
        if np.any(X[:, 2] <= 0.2 * d):
            continue
        P = project_grid(fi, R, t, pp)
        if np.all((P > 10) & (P < np.array([W, H]) - 10)):
            return fi, R, t, pp, size
    raise RuntimeError("no camera found")


def board_points(f, R, t, pp):
    """Exact pixels (9, 2) of P1..P9."""
    return project_grid(f, R, t, pp)


def noisy(points, rng, eps):
    """Points displaced by isotropic Gaussian noise of RMS 2-D size ``eps`` (per-axis variance eps^2 / 2)."""
    return points + rng.normal(scale=eps / np.sqrt(2.0), size=points.shape)
