# SPDX-License-Identifier: GPL-3.0-or-later
"""City-like test scenes with exact truth: Manhattan box buildings, windows, floor tiles and clutter.

Pure numpy, no kanatani_addon import (so tests and benchmarks can judge the add-on against it). One call::

    scene = render_city(seed=3)                       # 640 x 480, random f, pose, buildings
    scene = render_city(seed=3, image_size=(1024, 768), focal_px=800.0, k1=-0.08)
    scene.image            # (H, W) float32 in 0..1, row 0 at the top
    scene.focal_px, scene.principal_point, scene.k1, scene.rotation, scene.camera_position
    scene.edges            # visible straight edges: TrueEdge(label, points, endpoints, contrast)

World: scene axes X, Y horizontal, Z up, metres; the ground is the plane Z = 0. Buildings are boxes aligned
with the axes, with a regular grid of windows on their walls; a tiled plaza lies in front of the camera.
Clutter: a few boxes turned about Z by a non-Manhattan angle (kiosks, vans: their horizontal edges are
"other", their vertical edges "z"), leaning poles (all edges "other") and round manhole covers (curved,
not listed).

Camera (project convention, docs/problem-schema.md, bench/geometry.py): the camera frame is x right, y down,
z forward; ``rotation`` is the paper's R (camera -> scene, v_scene = R @ v_cam): its rows are the scene
axes X, Y, Z in camera coordinates, i.e. the true directions of the line sets "x", "y", "z" in the camera
frame. A scene point X maps to X_cam = R.T @ (X - camera_position), to undistorted normalised coordinates
x_u = X_cam[:2] / X_cam[2], to distorted ones x_d = x_u (1 + k1 |x_u|^2) (the polynomial model of
kanatani_addon/nvector/distortion.py with k2 = k3 = 0) and to pixels u = principal_point + focal_px x_d.
Pixels: origin at the top-left image corner, x right, y down, centre of the top-left pixel at (0.5, 0.5).

Image formation: every pixel is the mean of ``supersample`` x ``supersample`` rays (anti-aliasing with
stratified jitter), then a Gaussian blur of ``blur_px`` (optics), Gaussian noise of ``noise`` (0..1 units)
and, when ``quantize``, 8-bit rounding. Shading is Lambertian under a random sun with ambient light;
windows are dark glass.

Truth edges: every 3-D straight edge (box edges, window outlines, tile joints, pole edges) is sampled about
every pixel in the image; a sample is visible when nothing lies in front of it (a ray cast) and it is inside
the image; consecutive visible samples of at least ``min_edge_px`` make one TrueEdge. With k1 != 0 the
points follow the curved image of the line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["CityScene", "TrueEdge", "render_city", "project_points"]

LABELS = ("x", "y", "z", "other")
_CHUNK = 262144  # rays per ray-casting block (memory)


@dataclass
class TrueEdge:
    """A visible straight scene edge in the image.

    Attributes:
        label: "x", "y", "z" (parallel to that scene axis) or "other" (non-Manhattan clutter).
        points: (K, 2) image points along the visible edge, about 1 px apart, pixels (distorted image).
        endpoints: (2, 2) the first and last point, pixels.
        contrast: median absolute grey-level step across the edge in the noise-free image (0..1).
        length_px: polyline length of ``points``, pixels.
    """

    label: str
    points: np.ndarray
    endpoints: np.ndarray
    contrast: float
    length_px: float


@dataclass
class CityScene:
    """A rendered scene and its truth (see the module docstring for frames and units).

    Attributes:
        image: (H, W) float32 in 0..1, row 0 at the top.
        clean: (H, W) float32, the same image before noise and quantisation.
        image_size: (W, H) pixels.
        focal_px: focal length, pixels.
        principal_point: (2,) pixels.
        k1: radial distortion coefficient of the polynomial model (0: pinhole).
        rotation: (3, 3) the paper's R, camera -> scene; rows = scene X, Y, Z in camera coordinates.
        camera_position: (3,) metres, scene frame.
        edges: list of TrueEdge.
        set_directions: {"x", "y", "z"} -> (3,) unit direction of that line set in the camera frame.
    """

    image: np.ndarray
    clean: np.ndarray
    image_size: tuple
    focal_px: float
    principal_point: np.ndarray
    k1: float
    rotation: np.ndarray
    camera_position: np.ndarray
    edges: list = field(default_factory=list)
    set_directions: dict = field(default_factory=dict)

    def edges_by_label(self, label: str) -> list:
        return [e for e in self.edges if e.label == label]


@dataclass
class _Box:
    centre: np.ndarray  # (3,) scene
    axes: np.ndarray  # (3, 3) columns = the box's local axes in the scene frame
    half: np.ndarray  # (3,) half sizes, metres
    albedo: float
    labels: tuple  # label of the edges along local axis 0, 1, 2
    windows: dict | None = None  # window grid (see _window_grid), None for plain boxes


# ------------------------------------------------------------------------------------------------ camera


def _rotation(yaw_deg: float, pitch_up_deg: float, roll_deg: float) -> np.ndarray:
    """The paper's R (camera -> scene) of a camera looking along yaw (from +X), pitched up, rolled."""
    yaw, pitch, roll = (math.radians(v) for v in (yaw_deg, pitch_up_deg, roll_deg))
    fwd = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), math.sin(pitch)])
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    c, s = math.cos(roll), math.sin(roll)
    right, down = c * right + s * down, -s * right + c * down
    return np.column_stack([right, down, fwd])


def project_points(points, rotation, position, focal_px, principal_point, k1=0.0):
    """Scene points (N, 3) -> (pixels (N, 2), depth (N,)). Depth <= 0 means behind the camera."""
    cam = (np.asarray(points, float) - position) @ rotation  # rows: R.T @ (X - h)
    z = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xu = cam[:, :2] / z[:, None]
    r2 = np.sum(xu * xu, axis=1, keepdims=True)
    xd = xu * (1.0 + k1 * r2)
    return np.asarray(principal_point, float) + focal_px * xd, z


def _pixel_rays(u, v, rotation, focal_px, pp, k1):
    """Unit scene-frame ray directions (N, 3) through distorted pixel positions u, v (N,)."""
    xd = (u - pp[0]) / focal_px
    yd = (v - pp[1]) / focal_px
    rd = np.hypot(xd, yd)
    ru = rd.copy()
    if k1 != 0.0:
        # Newton on r_u (1 + k1 r_u^2) = r_d, started at r_d; the scenes keep k1 r^2 far from the fold.
        for _ in range(8):
            g = ru * (1.0 + k1 * ru * ru) - rd
            ru -= g / (1.0 + 3.0 * k1 * ru * ru)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(rd > 0, ru / rd, 1.0)
    cam = np.stack([xd * scale, yd * scale, np.ones_like(xd)], axis=1)
    cam /= np.linalg.norm(cam, axis=1, keepdims=True)
    return cam @ rotation.T  # v_scene = R @ v_cam


# ----------------------------------------------------------------------------------------------- scene


def _hash2(i, j, salt):
    """Deterministic pseudo-random numbers in [0, 1) from integer lattice coordinates."""
    x = np.sin(np.asarray(i, float) * 12.9898 + np.asarray(j, float) * 78.233 + salt * 37.719) * 43758.5453
    return x - np.floor(x)


def _window_grid(length: float, height: float, rng) -> dict:
    """Regular window grid on a wall of the given length and height (metres)."""
    spacing = rng.uniform(2.2, 4.0)
    storey = rng.uniform(2.8, 3.8)
    return {
        "spacing": spacing,
        "storey": storey,
        "width": spacing * rng.uniform(0.35, 0.65),
        "height": storey * rng.uniform(0.4, 0.65),
        "ground": storey * rng.uniform(0.8, 1.3),
        "salt": rng.uniform(0, 100),
    }


def _wall_windows(grid: dict, length: float, height: float):
    """Window rectangles (K, 4) a0, a1, z0, z1 on a wall (a along the wall from its start, z up)."""
    n_a = int((length - 1.0) // grid["spacing"])
    n_z = int((height - grid["ground"] - 0.8) // grid["storey"])
    if n_a < 1 or n_z < 1:
        return np.zeros((0, 4))
    a_start = 0.5 * (length - n_a * grid["spacing"])
    ia, iz = np.meshgrid(np.arange(n_a), np.arange(n_z), indexing="ij")
    a0 = a_start + ia.ravel() * grid["spacing"] + 0.5 * (grid["spacing"] - grid["width"])
    z0 = grid["ground"] + iz.ravel() * grid["storey"] + 0.5 * (grid["storey"] - grid["height"])
    return np.stack([a0, a0 + grid["width"], z0, z0 + grid["height"]], axis=1)


def _make_scene(rng, yaw_deg):
    boxes = []
    yaw = math.radians(yaw_deg)
    fwd = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    identity = np.eye(3)
    n_buildings = int(rng.integers(7, 14))
    for _ in range(n_buildings):
        for _attempt in range(20):
            bearing = yaw + math.radians(rng.uniform(-45, 45))
            dist = rng.uniform(22, 90)
            centre = dist * np.array([math.cos(bearing), math.sin(bearing), 0.0])
            half = np.array([rng.uniform(3, 12), rng.uniform(3, 12), 0.0])
            # Keep the camera (at the origin) and the plaza in front of it clear.
            if np.all(np.abs(centre[:2]) < half[:2] + 3.0):
                continue
            plaza_centre = 11.0 * fwd
            if np.all(np.abs(centre[:2] - plaza_centre[:2]) < half[:2] + 7.0):
                continue
            break
        height = rng.uniform(6, 45)
        half[2] = 0.5 * height
        centre[2] = half[2]
        box = _Box(centre, identity, half, rng.uniform(0.45, 0.85), ("x", "y", "z"))
        box.windows = _window_grid(2 * max(half[0], half[1]), height, rng)
        boxes.append(box)
    # Clutter: turned boxes (kiosks, vans) standing on the ground and leaning poles.
    for _ in range(int(rng.integers(2, 5))):
        angle = math.radians(rng.uniform(15, 75) + 90 * rng.integers(0, 4))
        axes = np.array(
            [[math.cos(angle), -math.sin(angle), 0.0], [math.sin(angle), math.cos(angle), 0.0], [0, 0, 1.0]]
        )
        dist = rng.uniform(6, 20)
        bearing = yaw + math.radians(rng.uniform(-30, 30))
        half = np.array([rng.uniform(0.8, 2.5), rng.uniform(0.6, 1.5), rng.uniform(0.6, 1.5)])
        centre = np.array([dist * math.cos(bearing), dist * math.sin(bearing), half[2]])
        boxes.append(_Box(centre, axes, half, rng.uniform(0.2, 0.9), ("other", "other", "z")))
    for _ in range(int(rng.integers(1, 4))):
        tilt = math.radians(rng.uniform(12, 40))
        turn = math.radians(rng.uniform(0, 360))
        axis = np.array([math.sin(tilt) * math.cos(turn), math.sin(tilt) * math.sin(turn), math.cos(tilt)])
        a0 = np.cross(axis, [0.0, 0.0, 1.0])
        a0 /= np.linalg.norm(a0)
        a1 = np.cross(axis, a0)
        length = rng.uniform(3, 7)
        dist = rng.uniform(6, 18)
        bearing = yaw + math.radians(rng.uniform(-30, 30))
        foot = np.array([dist * math.cos(bearing), dist * math.sin(bearing), 0.0])
        half = np.array([0.12, 0.12, 0.5 * length])
        boxes.append(
            _Box(
                foot + 0.5 * length * axis,
                np.column_stack([a0, a1, axis]),
                half,
                rng.uniform(0.1, 0.95),
                ("other", "other", "other"),
            )
        )
    plaza_centre = 11.0 * fwd
    tile = rng.uniform(0.6, 1.2)
    n_tiles = int(round(16.0 / tile))
    x0 = np.floor(plaza_centre[0] / tile) * tile - 0.5 * n_tiles * tile
    y0 = np.floor(plaza_centre[1] / tile) * tile - 0.5 * n_tiles * tile
    plaza = {"x0": x0, "y0": y0, "tile": tile, "n": n_tiles, "salt": rng.uniform(0, 100)}
    covers = []
    for _ in range(int(rng.integers(1, 3))):
        d = rng.uniform(4, 12)
        b = yaw + math.radians(rng.uniform(-20, 20))
        covers.append((d * math.cos(b), d * math.sin(b), rng.uniform(0.3, 0.6)))
    sun = np.array([rng.normal(), rng.normal(), abs(rng.normal()) + 0.8])
    sun /= np.linalg.norm(sun)
    return boxes, plaza, covers, sun


# ------------------------------------------------------------------------------------------- ray casting


def _cast(origin, dirs, boxes):
    """Nearest hit of rays origin + t dirs (M, 3): t (M,) (inf = none), object (M,) (-1 ground, -2 sky,
    k box k), local hit point (M, 3) in the box's frame (scene frame for the ground), face axis (M,)."""
    m = len(dirs)
    t_best = np.full(m, np.inf)
    obj = np.full(m, -2, dtype=np.int32)
    face = np.full(m, 2, dtype=np.int8)
    with np.errstate(divide="ignore", invalid="ignore"):
        tg = -origin[2] / dirs[:, 2]
    ground = (dirs[:, 2] < 0) & (tg > 0)
    t_best[ground] = tg[ground]
    obj[ground] = -1
    for k, box in enumerate(boxes):
        # Bounding-sphere cull: only rays passing within the box's circumradius are slab-tested.
        oc = box.centre - origin
        radius = float(np.linalg.norm(box.half))
        along = dirs @ oc
        miss2 = float(oc @ oc) - along * along
        cand = np.flatnonzero((miss2 < radius * radius) & (along > -radius))
        if len(cand) == 0:
            continue
        o = -oc @ box.axes
        d = dirs[cand] @ box.axes
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d
            t1 = (-box.half - o) * inv
            t2 = (box.half - o) * inv
        tmin = np.minimum(t1, t2)
        tmax = np.maximum(t1, t2)
        t_near = np.maximum(np.maximum(tmin[:, 0], tmin[:, 1]), tmin[:, 2])
        t_far = np.minimum(np.minimum(tmax[:, 0], tmax[:, 1]), tmax[:, 2])
        near_axis = np.where(tmin[:, 0] == t_near, 0, np.where(tmin[:, 1] == t_near, 1, 2))
        hit = (t_near <= t_far) & (t_near > 1e-9) & (t_near < t_best[cand])
        sel = cand[hit]
        t_best[sel] = t_near[hit]
        obj[sel] = k
        face[sel] = near_axis[hit]
    pts = origin + np.where(np.isfinite(t_best), t_best, 0.0)[:, None] * dirs
    local = pts.copy()
    for k, box in enumerate(boxes):
        sel = obj == k
        if np.any(sel):
            local[sel] = (pts[sel] - box.centre) @ box.axes
    return t_best, obj, local, face


def _shade(origin, dirs, boxes, plaza, covers, sun):
    """Grey level (M,) of the first surface along each ray."""
    t, obj, local, face = _cast(origin, dirs, boxes)
    out = np.empty(len(dirs))
    sky = obj == -2
    out[sky] = 0.78 + 0.15 * np.clip(dirs[sky, 2], 0, 1)
    g = obj == -1
    if np.any(g):
        p = local[g]
        value = np.full(len(p), 0.32)
        ti = np.floor((p[:, 0] - plaza["x0"]) / plaza["tile"])
        tj = np.floor((p[:, 1] - plaza["y0"]) / plaza["tile"])
        inside = (ti >= 0) & (ti < plaza["n"]) & (tj >= 0) & (tj < plaza["n"])
        value[inside] = 0.42 + 0.3 * _hash2(ti[inside], tj[inside], plaza["salt"])
        for cx, cy, r in covers:
            value[np.hypot(p[:, 0] - cx, p[:, 1] - cy) < r] = 0.12
        out[g] = value * (0.45 + 0.55 * sun[2])
    for k, box in enumerate(boxes):
        sel = obj == k
        if not np.any(sel):
            continue
        p = local[sel]
        f = face[sel]
        sign = np.sign(np.take_along_axis(p, f[:, None].astype(np.int64), axis=1)[:, 0])
        normal_local = np.zeros((len(p), 3))
        normal_local[np.arange(len(p)), f] = sign
        normal = normal_local @ box.axes.T
        light = box.albedo * (0.35 + 0.65 * np.maximum(normal @ sun, 0.0))
        if box.windows is not None:
            wall = f < 2
            # Along-wall coordinate from the wall's start, height from the foot.
            a = np.where(f == 0, p[:, 1] + box.half[1], p[:, 0] + box.half[0])
            z = p[:, 2] + box.half[2]
            length = np.where(f == 0, 2 * box.half[1], 2 * box.half[0])
            for axis in (0, 1):
                on = wall & (f == axis)
                if not np.any(on):
                    continue
                wins = _wall_windows(box.windows, float(length[on][0]), 2 * box.half[2])
                if len(wins) == 0:
                    continue
                aw, zw = a[on], z[on]
                grid = box.windows
                ia = np.floor((aw - wins[0, 0]) / grid["spacing"])
                iz = np.floor((zw - wins[0, 2]) / grid["storey"])
                fa = aw - wins[0, 0] - ia * grid["spacing"]
                fz = zw - wins[0, 2] - iz * grid["storey"]
                n_a = int(round((wins[:, 0].max() - wins[0, 0]) / grid["spacing"])) + 1
                n_z = int(round((wins[:, 2].max() - wins[0, 2]) / grid["storey"])) + 1
                in_win = (
                    (ia >= 0)
                    & (ia < n_a)
                    & (iz >= 0)
                    & (iz < n_z)
                    & (fa < grid["width"])
                    & (fz < grid["height"])
                )
                glass = 0.08 + 0.22 * _hash2(ia, iz + 31 * axis, grid["salt"])
                vals = light[on]
                vals[in_win] = glass[in_win]
                light[on] = vals
        out[sel] = light
    return out


# ------------------------------------------------------------------------------------------ truth edges


def _box_edges(box):
    """The 12 edges of a box: list of (p0 (3,), p1 (3,), label)."""
    out = []
    signs = (-1.0, 1.0)
    for axis in range(3):
        o1, o2 = [a for a in range(3) if a != axis]
        for s1 in signs:
            for s2 in signs:
                lo = np.zeros(3)
                lo[o1] = s1 * box.half[o1]
                lo[o2] = s2 * box.half[o2]
                hi = lo.copy()
                lo[axis] = -box.half[axis]
                hi[axis] = box.half[axis]
                out.append((box.centre + box.axes @ lo, box.centre + box.axes @ hi, box.labels[axis]))
    return out


def _window_edges(box):
    """Outline edges of every window on the four walls of a building: list of (p0, p1, label)."""
    out = []
    hx, hy, hz = box.half
    for axis, length in ((0, 2 * hy), (1, 2 * hx)):
        wins = _wall_windows(box.windows, length, 2 * hz)
        for side in (-1.0, 1.0):
            for a0, a1, z0, z1 in wins:
                corners = []
                for a, z in ((a0, z0), (a1, z0), (a1, z1), (a0, z1)):
                    if axis == 0:
                        local = np.array([side * hx, a - hy, z - hz])
                    else:
                        local = np.array([a - hx, side * hy, z - hz])
                    corners.append(box.centre + local)
                along = "y" if axis == 0 else "x"
                for i, label in enumerate((along, "z", along, "z")):
                    out.append((corners[i], corners[(i + 1) % 4], label))
    return out


def _tile_edges(plaza):
    out = []
    t, n = plaza["tile"], plaza["n"]
    x0, y0 = plaza["x0"], plaza["y0"]
    for i in range(n + 1):
        out.append((np.array([x0 + i * t, y0, 0.0]), np.array([x0 + i * t, y0 + n * t, 0.0]), "y"))
        out.append((np.array([x0, y0 + i * t, 0.0]), np.array([x0 + n * t, y0 + i * t, 0.0]), "x"))
    return out


def _bilinear(img, x, y):
    h, w = img.shape
    c = np.clip(x - 0.5, 0, w - 1.001)
    r = np.clip(y - 0.5, 0, h - 1.001)
    c0, r0 = c.astype(int), r.astype(int)
    fc, fr = c - c0, r - r0
    top = img[r0, c0] * (1 - fc) + img[r0, c0 + 1] * fc
    bot = img[r0 + 1, c0] * (1 - fc) + img[r0 + 1, c0 + 1] * fc
    return top * (1 - fr) + bot * fr


def _visible_edges(segments3d, boxes, rotation, position, f, pp, k1, size, clean, min_edge_px):
    w, h = size
    # Sample each 3-D edge densely enough for about one sample per image pixel.
    p0 = np.array([s[0] for s in segments3d])
    p1 = np.array([s[1] for s in segments3d])
    labels = [s[2] for s in segments3d]
    # Crude per-edge sample count from the projected length of its (clipped-depth) ends.
    mid = 0.5 * (p0 + p1)
    depth = (mid - position) @ rotation[:, 2]
    approx_len = f * np.linalg.norm(p1 - p0, axis=1) / np.maximum(np.abs(depth), 0.5)
    counts = np.clip(np.ceil(approx_len * 1.2), 2, 4000).astype(int)
    keep = (approx_len > 0.5 * min_edge_px) & (
        ((p0 - position) @ rotation[:, 2] > 0.05) | ((p1 - position) @ rotation[:, 2] > 0.05)
    )
    idx = np.flatnonzero(keep)
    if len(idx) == 0:
        return []
    counts = counts[idx]
    owner = np.repeat(np.arange(len(idx)), counts)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    step = np.arange(len(owner)) - starts[owner]
    frac = step / (counts[owner] - 1.0)
    pts3 = p0[idx][owner] + frac[:, None] * (p1[idx][owner] - p0[idx][owner])
    uv, z = project_points(pts3, rotation, position, f, pp, k1)
    vec = pts3 - position
    dist = np.linalg.norm(vec, axis=1)
    ok = (z > 0.05) & (uv[:, 0] > 1) & (uv[:, 0] < w - 1) & (uv[:, 1] > 1) & (uv[:, 1] < h - 1)
    # Bound the distortion model to its monotone range: beyond, the image folds.
    if k1 < 0:
        with np.errstate(invalid="ignore", divide="ignore"):
            r2 = np.sum(((pts3 - position) @ rotation)[:, :2] ** 2, axis=1) / np.maximum(z, 1e-9) ** 2
        ok &= r2 < 1.0 / (3.0 * -k1)
    vis = np.zeros(len(owner), dtype=bool)
    cand = np.flatnonzero(ok)
    for lo in range(0, len(cand), _CHUNK):
        sel = cand[lo : lo + _CHUNK]
        t, _, _, _ = _cast(position, vec[sel] / dist[sel, None], boxes)
        vis[sel] = t >= dist[sel] * (1.0 - 1e-6) - 2e-3
    edges = []
    # Runs of consecutive visible samples of one edge.
    brk = np.ones(len(owner) + 1, dtype=bool)
    brk[1:-1] = (owner[1:] != owner[:-1]) | (vis[1:] != vis[:-1])
    bounds = np.flatnonzero(brk)
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        if not vis[a]:
            continue
        pts = uv[a:b]
        if len(pts) < 2:
            continue
        length = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
        if length < min_edge_px:
            continue
        tangent = pts[-1] - pts[0]
        tangent /= np.linalg.norm(tangent)
        normal = np.array([-tangent[1], tangent[0]])
        step_across = _bilinear(clean, pts[:, 0] + 1.5 * normal[0], pts[:, 1] + 1.5 * normal[1]) - _bilinear(
            clean, pts[:, 0] - 1.5 * normal[0], pts[:, 1] - 1.5 * normal[1]
        )
        edges.append(
            TrueEdge(
                label=labels[idx[owner[a]]],
                points=pts.copy(),
                endpoints=np.array([pts[0], pts[-1]]),
                contrast=float(np.median(np.abs(step_across))),
                length_px=length,
            )
        )
    return edges


def _gaussian_blur(img, sigma):
    if sigma <= 0:
        return img
    r = int(math.ceil(3.5 * sigma))
    x = np.arange(-r, r + 1)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    k /= k.sum()
    pad = np.pad(img, ((r, r), (0, 0)), mode="reflect")
    img = sum(k[i] * pad[i : i + img.shape[0]] for i in range(2 * r + 1))
    pad = np.pad(img, ((0, 0), (r, r)), mode="reflect")
    return sum(k[i] * pad[:, i : i + img.shape[1]] for i in range(2 * r + 1))


# ---------------------------------------------------------------------------------------------- public


def render_city(
    seed: int = 0,
    *,
    image_size=(640, 480),
    focal_px: float | None = None,
    principal_point=None,
    k1: float = 0.0,
    rotation: np.ndarray | None = None,
    camera_height: float | None = None,
    supersample: int = 3,
    blur_px: float = 0.7,
    noise: float = 0.008,
    quantize: bool = True,
    min_edge_px: float = 10.0,
) -> CityScene:
    """Render a random city scene and return it with its truth.

    Args:
        seed: scene, camera and noise are drawn from np.random.default_rng(seed).
        image_size: (W, H) pixels.
        focal_px: focal length in pixels; default random in [0.6, 1.4] x W (horizontal field 40-80 deg).
        principal_point: (2,) pixels; default the image centre moved randomly by up to 2% of W.
        k1: radial distortion of the polynomial model (e.g. -0.1 barrel, 0.05 pincushion); 0 = pinhole.
        rotation: the paper's R (camera -> scene), (3, 3); default a random street view: yaw 20-70 deg
            from a scene axis, pitch -18..+10 deg, roll -6..6 deg (so all three vanishing points are finite).
        camera_height: metres above the ground; default random 1.5-12 m.
        supersample: rays per pixel along each axis (anti-aliasing).
        blur_px: Gaussian blur sigma in pixels after the supersampling.
        noise: standard deviation of additive Gaussian noise (0..1 units); quantize: round to 8 bits.
        min_edge_px: shortest visible edge listed in ``edges``.
    Returns:
        CityScene. Rendering 640 x 480 at supersample 3 takes about a second.
    """
    rng = np.random.default_rng(seed)
    w, h = int(image_size[0]), int(image_size[1])
    f = float(focal_px) if focal_px is not None else float(rng.uniform(0.6, 1.4) * w)
    if principal_point is None:
        pp = np.array([0.5 * w, 0.5 * h]) + rng.uniform(-0.02, 0.02, 2) * w
    else:
        pp = np.asarray(principal_point, float)
    yaw = float(rng.uniform(20, 70) + 90 * rng.integers(0, 4))
    if rotation is None:
        R = _rotation(yaw, float(rng.uniform(-18, 10)), float(rng.uniform(-6, 6)))
    else:
        R = np.asarray(rotation, float)
        fwd = R[:, 2]
        yaw = math.degrees(math.atan2(fwd[1], fwd[0]))
    height = float(camera_height) if camera_height is not None else float(rng.uniform(1.5, 12.0))
    position = np.array([0.0, 0.0, height])
    boxes, plaza, covers, sun = _make_scene(rng, yaw)

    s = int(supersample)
    offsets = (np.arange(s) + 0.5) / s
    acc = np.zeros(h * w)
    jj, ii = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    jj, ii = jj.ravel(), ii.ravel()
    # Stratified jitter: each ray at a random place in its cell of the s x s grid, so that the coverage
    # error of an edge is independent from pixel to pixel (a regular grid makes it a periodic bias along
    # edges close to the pixel axes). A generator of its own keeps the scene and the noise of a seed.
    jitter = np.random.default_rng([int(seed), 7])
    for oy in offsets:
        for ox in offsets:
            u = jj + ox + jitter.uniform(-0.5 / s, 0.5 / s, jj.shape)
            v = ii + oy + jitter.uniform(-0.5 / s, 0.5 / s, ii.shape)
            for lo in range(0, h * w, _CHUNK):
                sl = slice(lo, lo + _CHUNK)
                dirs = _pixel_rays(u[sl], v[sl], R, f, pp, k1)
                acc[sl] += _shade(position, dirs, boxes, plaza, covers, sun)
    img = (acc / (s * s)).reshape(h, w)
    clean = _gaussian_blur(img, blur_px)
    noisy = clean + rng.normal(0.0, noise, clean.shape) if noise > 0 else clean.copy()
    if quantize:
        noisy = np.round(np.clip(noisy, 0, 1) * 255.0) / 255.0
    noisy = np.clip(noisy, 0.0, 1.0)

    segments3d = []
    for box in boxes:
        segments3d.extend(_box_edges(box))
        if box.windows is not None:
            segments3d.extend(_window_edges(box))
    segments3d.extend(_tile_edges(plaza))
    edges = _visible_edges(segments3d, boxes, R, position, f, pp, k1, (w, h), clean, min_edge_px)
    return CityScene(
        image=noisy.astype(np.float32),
        clean=clean.astype(np.float32),
        image_size=(w, h),
        focal_px=f,
        principal_point=pp,
        k1=float(k1),
        rotation=R,
        camera_position=position,
        edges=edges,
        set_directions={"x": R[0].copy(), "y": R[1].copy(), "z": R[2].copy()},
    )


if __name__ == "__main__":  # a quick look: python bench/city_scenes.py SEED OUT.png
    import sys
    import time

    seed = int(sys.argv[1]) if len(sys.argv) > 1 else 0
    t0 = time.perf_counter()
    sc = render_city(seed)
    print(f"rendered in {time.perf_counter() - t0:.2f} s, f = {sc.focal_px:.1f}, {len(sc.edges)} edges")
    for lab in LABELS:
        print(lab, len(sc.edges_by_label(lab)))
    if len(sys.argv) > 2:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(1, 2, figsize=(16, 6))
        ax[0].imshow(sc.image, cmap="gray", vmin=0, vmax=1)
        ax[1].imshow(sc.image, cmap="gray", vmin=0, vmax=1)
        colours = {"x": "r", "y": "g", "z": "b", "other": "y"}
        for e in sc.edges:
            ax[1].plot(e.points[:, 0] - 0.5, e.points[:, 1] - 0.5, colours[e.label], lw=0.8)
        fig.savefig(sys.argv[2], dpi=80)
