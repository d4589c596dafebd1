# SPDX-License-Identifier: GPL-3.0-or-later
"""Projecting scene points through a solved camera (nvector/pose.py): the one pinhole of the package."""

import numpy as np

from kanatani_addon.nvector.pose import (
    camera_to_pixels,
    in_front,
    project_scene_points,
    project_scene_points_py,
    scene_to_camera,
)

# A camera at h looking along scene -Z from above: camera x = scene X, camera y = scene -Y, z = scene -Z.
R = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
H = np.array([1.0, 2.0, 10.0])


def test_scene_to_camera_is_r_transposed_times_the_offset():
    points = np.array([[1.0, 2.0, 0.0], [3.0, 1.0, 5.0]])
    assert scene_to_camera(R, H, points).tolist() == [[0.0, 0.0, 10.0], [2.0, 1.0, 5.0]]
    assert scene_to_camera(R, H, [1.0, 2.0, 0.0]).shape == (1, 3)


def test_camera_to_pixels_is_the_pinhole():
    px = camera_to_pixels(100.0, (320.0, 240.0), [[0.0, 0.0, 10.0], [2.0, 1.0, 5.0]])
    assert px.tolist() == [[320.0, 240.0], [360.0, 260.0]]


def test_points_behind_or_on_the_camera_plane_are_not_in_front():
    cam = np.array([[0.0, 0.0, 1.0], [1.0, 1.0, 0.0], [0.0, 0.0, -2.0], [1e6, 0.0, 1e-7]])
    assert in_front(cam).tolist() == [True, False, False, False]


def test_project_scene_points_gives_none_behind_and_agrees_with_the_plain_float_version():
    points = [[1.0, 2.0, 0.0], [3.0, 1.0, 5.0], [0.0, 0.0, 12.0]]
    got = project_scene_points(R, H, 100.0, (320.0, 240.0), points)
    assert got == [[320.0, 240.0], [360.0, 260.0], None]
    rng = np.random.default_rng(7)
    many = rng.uniform(-5, 5, size=(50, 3))
    fast = project_scene_points_py(R.tolist(), H.tolist(), 812.5, 300.25, 199.75, many.tolist())
    ours = project_scene_points(R, H, 812.5, (300.25, 199.75), many)
    assert all((a is None) == (b is None) for a, b in zip(fast, ours, strict=True))
    assert all(a is None or np.allclose(a, b, rtol=1e-14, atol=0) for a, b in zip(fast, ours, strict=True))
