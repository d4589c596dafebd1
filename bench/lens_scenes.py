# SPDX-License-Identifier: GPL-3.0-or-later
"""Synthetic photos through a lens for the lens-estimate benchmark and tests (numpy only).

A camera looks at a Manhattan scene (three orthogonal sets of scene lines) so that all three vanishing
points are finite; every line is seen over a random part of its visible chord of the image; its marks
(edge points spaced evenly along it, or its two endpoints) are the pinhole image pushed through the radial
polynomial (kanatani_addon.nvector.distortion) and displaced by Gaussian noise of RMS 2-D size sigma
(sigma / sqrt(2) per coordinate, the solver's line_noise_px convention).
"""

from __future__ import annotations

import numpy as np

from kanatani_addon.nvector.distortion import distort_pixels

SIZE = (1280, 960)


def _look_at(camera, target, up=(0.0, 0.0, 1.0)):
    """The paper's R (rows = scene axes in camera coordinates: x right, y down, z forward)."""
    z = np.asarray(target, float) - camera
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def lens_scene(
    seed,
    k=(-0.1, 0.0, 0.0),
    per_set=6,
    edge_points=40,
    sigma=0.3,
    focal_px=None,
    size=SIZE,
    fraction=(0.5, 0.95),
):
    """One noisy photo: (problem dict, truth dict).

    k: (k1, k2, k3) of the lens; per_set: lines per set (x, y, z); edge_points: marks per line (0: the two
    endpoints only); sigma: RMS 2-D noise of a mark (pixels); focal_px: None draws f from 800..1400 px;
    fraction: (lo, hi), each line covers a uniform fraction in lo..hi of its visible chord.
    The problem has image_size and principal_point (the truth, off-centre by up to 20 px) and lines; truth
    has focal_px, rotation (R), principal_point and lens_distortion.
    """
    rng = np.random.default_rng(seed)
    W, H = size
    f = float(rng.uniform(800.0, 1400.0)) if focal_px is None else float(focal_px)
    pp = np.array([W / 2 + rng.uniform(-20, 20), H / 2 + rng.uniform(-20, 20)])
    az = rng.uniform(0.45, 1.1) + rng.integers(0, 4) * np.pi / 2
    el = rng.uniform(0.3, 0.7)
    camera = 10.0 * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    R = _look_at(camera, rng.uniform(-0.5, 0.5, size=3))
    margin = 8.0
    lines = {}
    t_grid = np.linspace(-60.0, 60.0, 4801)
    for axis, name in enumerate("xyz"):
        d = np.eye(3)[axis]
        entries = []
        while len(entries) < per_set:
            pix = rng.uniform([margin, margin], [W - margin, H - margin])
            ray = R @ np.array([(pix[0] - pp[0]) / f, (pix[1] - pp[1]) / f, 1.0])
            X0 = camera + ray * rng.uniform(4.0, 16.0)
            Xc = (X0 + t_grid[:, None] * d - camera) @ R  # camera coordinates along the scene line
            ahead = Xc[:, 2] > 0.5
            uv = pp + f * Xc[:, :2] / np.where(ahead, Xc[:, 2], 1.0)[:, None]
            inside = ahead & np.all((uv > margin) & (uv < np.array([W, H]) - margin), axis=1)
            i0 = np.searchsorted(t_grid, 0.0)
            if not inside[i0]:
                continue
            lo = i0
            while lo > 0 and inside[lo - 1]:
                lo -= 1
            hi = i0
            while hi < len(t_grid) - 1 and inside[hi + 1]:
                hi += 1
            a, b = uv[lo], uv[hi]
            chord = np.hypot(*(b - a))
            if chord < 0.25 * min(W, H):
                continue
            frac = rng.uniform(*fraction)
            s0 = rng.uniform(0.0, 1.0 - frac)
            p1, p2 = a + s0 * (b - a), a + (s0 + frac) * (b - a)
            count = edge_points if edge_points else 2
            s = np.linspace(0.0, 1.0, count)[:, None]
            pts = distort_pixels(p1 + s * (p2 - p1), pp, f, k)
            pts = pts + rng.normal(0.0, sigma / np.sqrt(2.0), size=pts.shape)
            if edge_points:
                entries.append({"edge_points": pts.tolist()})
            else:
                entries.append(pts.ravel().tolist())
        lines[name] = entries
    problem = {"image_size": [W, H], "principal_point": pp.tolist(), "lines": lines}
    truth = {
        "focal_px": f,
        "rotation": R.tolist(),
        "principal_point": pp.tolist(),
        "lens_distortion": {"k1": k[0], "k2": k[1], "k3": k[2]},
    }
    return problem, truth
