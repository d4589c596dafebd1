# SPDX-License-Identifier: GPL-3.0-or-later
"""The city renderer of the benchmark (bench/city_scenes.py): its truth agrees with its images."""

from __future__ import annotations

import importlib.util
import os
import sys

import numpy as np
import pytest

from kanatani_addon.nvector.distortion import undistort_normalised
from kanatani_addon.nvector.segments import detect_segments

_PATH = os.path.join(os.path.dirname(__file__), "..", "..", "bench", "city_scenes.py")
_spec = importlib.util.spec_from_file_location("city_scenes", _PATH)
city_scenes = importlib.util.module_from_spec(_spec)
# Registered before it runs: its dataclasses look their module up in sys.modules.
sys.modules.setdefault("city_scenes", city_scenes)
_spec.loader.exec_module(city_scenes)


@pytest.fixture(scope="module")
def scene():
    # Noise-free, so that what remains is the rendering's own anti-aliasing error and the detector's.
    return city_scenes.render_city(
        4, image_size=(320, 240), focal_px=300.0, supersample=2, noise=0.0, quantize=False
    )


def test_truth_edges_meet_at_the_vanishing_points_of_R(scene):
    # The set directions are the rows of the paper's R; each set's edges pass through its vanishing point.
    assert np.allclose(scene.rotation @ scene.rotation.T, np.eye(3), atol=1e-12)
    counted = 0
    for label in "xyz":
        d = scene.set_directions[label]
        assert np.allclose(d, scene.rotation["xyz".index(label)])
        v = np.array([d[0] * scene.focal_px, d[1] * scene.focal_px, d[2]])  # homogeneous pixel VP - pp
        for e in scene.edges_by_label(label):
            p, q = e.endpoints - scene.principal_point
            line = np.cross([*p, 1.0], [*q, 1.0])
            # Angle between the line's N-vector and the vanishing point's: zero when the VP lies on it.
            cosang = abs(line @ v) / (np.linalg.norm(line) * np.linalg.norm(v))
            assert cosang < 1e-9
            counted += 1
    assert counted > 40


def test_detected_edges_lie_on_the_truth(scene):
    seg = detect_segments(scene.image)
    errors = []
    for e in scene.edges:
        if e.contrast < 0.05 or e.length_px < 20:
            continue
        a, b = e.endpoints
        u = (b - a) / np.linalg.norm(b - a)
        n = np.array([-u[1], u[0]])
        for pts in seg.points:
            r = (pts - a) @ n
            s = (pts - a) @ u
            close = (np.abs(r) < 1.0) & (s > 0) & (s < np.linalg.norm(b - a))
            if np.count_nonzero(close) > 0.8 * len(pts) and len(pts) >= 10:
                errors.append(r[close])
    r = np.concatenate(errors)
    assert len(errors) > 30
    # The rendering (rays through pixels) and the truth (projected 3-D edges) agree: a few hundredths of a
    # pixel per point (0.058 px median at 2 x 2 rays per pixel, 0.027 px at 4 x 4), no bias.
    assert np.median(np.abs(r)) < 0.08
    assert abs(np.mean(r)) < 0.02


def test_lens_distortion_is_the_projects_polynomial_model():
    sc = city_scenes.render_city(2, image_size=(320, 240), focal_px=280.0, k1=-0.15, supersample=1)
    longest = max(sc.edges, key=lambda e: e.length_px)
    xy_d = (longest.points - sc.principal_point) / sc.focal_px
    xy_u = undistort_normalised(xy_d, (sc.k1, 0.0, 0.0))
    # Undistorted, the edge is straight; distorted, it bends.
    centred = xy_u - xy_u.mean(axis=0)
    assert np.linalg.svd(centred, compute_uv=False)[1] / len(xy_u) ** 0.5 * sc.focal_px < 1e-6
    centred = xy_d - xy_d.mean(axis=0)
    assert np.linalg.svd(centred, compute_uv=False)[1] / len(xy_d) ** 0.5 * sc.focal_px > 0.05
