# SPDX-License-Identifier: GPL-3.0-or-later
"""Render the paper's square-grid calibration board (Fig. 8) in headless Blender from a known camera.

The board is a white plane with three black printed lines in each direction (2 x 2 squares) and a white
margin, lying in the scene X-Y plane with the centre point P9 at the origin, on an optional plain grey
ground. Everything is an emission shader rendered by Cycles on the CPU with no light bounces, so the picture
depends only on geometry: pixel values are the (pixel-filtered) coverage of white, black and grey, written
linearly ('Raw' view transform) into an 8-bit greyscale PNG.

The ground truth is computed from the camera, never from the picture:

- pixels: origin at the top-left corner of the image, x right, y down; the centre of the top-left pixel is
  (0.5, 0.5); the principal point is the image centre (W/2, H/2) (no lens shift);
- camera frame: x right, y down, z forward; the paper's R (Eq. 4) has the scene axes e1, e2, e3 in camera
  coordinates as its rows, h (Eq. 5) is the camera position in scene coordinates, X_cam = R^T (X - h);
- Blender camera world matrix = [[R diag(1, -1, -1), h], [0, 0, 0, 1]]; the scene frame is Blender's world.

Grid numbering (docs/paper-notes.md), P9 in the middle, clockwise from the top-left seen from +Z with +Y up::

    P1  P2  P3
    P8  P9  P4       X along P9->P4, Y along P9->P2, Z = X x Y (towards the camera)
    P7  P6  P5

Use it from the command line (``python scripts/render_board.py --preset landscape --out DIR``) or import
``render_board`` (needs ``bpy``: the venv's bpy module or Blender's own Python).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import struct
import sys
import tempfile
import zlib

import numpy as np

# Board points P1..P9 in units of the square (scene X, Y), the paper's Fig. 8 numbering.
GRID_UNIT_POINTS = np.array(
    [[-1, 1], [0, 1], [1, 1], [1, 0], [1, -1], [0, -1], [-1, -1], [-1, 0], [0, 0]], dtype=float
)

# Index triples (0-based into P1..P9) of the six grid lines, each ordered towards +X or +Y:
# set x (along +X): P1->P3, P8->P4, P7->P5; set y (along +Y): P7->P1, P6->P2, P5->P3.
LINES_X = ((0, 1, 2), (7, 8, 3), (6, 5, 4))
LINES_Y = ((6, 7, 0), (5, 8, 1), (4, 3, 2))

BLENDER_FROM_CAMERA = np.diag([1.0, -1.0, -1.0])

# Named cameras for the samples: a board tilted 40-55 degrees from the camera with both vanishing points
# reasonably close to the image, so the focal length is well determined.
PRESETS = {
    "landscape": dict(
        width=1280,
        height=960,
        lens_mm=35.0,
        sensor_width_mm=36.0,
        sensor_fit="AUTO",
        tilt_deg=50.0,
        azimuth_deg=-125.0,
        roll_deg=6.0,
        distance=5.0,
        target=(-0.12, -0.2, 0.0),
    ),
    "portrait": dict(
        width=768,
        height=1024,
        lens_mm=30.0,
        sensor_width_mm=36.0,
        sensor_fit="AUTO",
        tilt_deg=45.0,
        azimuth_deg=-60.0,
        roll_deg=-8.0,
        distance=4.6,
        target=(-0.1, 0.1, 0.0),
    ),
}


# ----------------------------------------------------------------------------------------------------------
# Camera geometry (pure numpy)
# ----------------------------------------------------------------------------------------------------------


def focal_px_from_lens(
    lens_mm: float, sensor_width_mm: float, sensor_fit: str, width: int, height: int
) -> float:
    """Focal length in pixels of a Blender camera (square pixels, sensor_height unused unless VERTICAL).

    AUTO fits the sensor width to the larger image dimension, HORIZONTAL to the width; for VERTICAL pass the
    camera's sensor_height as ``sensor_width_mm``.
    """
    if sensor_fit == "AUTO":
        size = max(width, height)
    elif sensor_fit == "HORIZONTAL":
        size = width
    elif sensor_fit == "VERTICAL":
        size = height
    else:
        raise ValueError(f"sensor_fit must be AUTO, HORIZONTAL or VERTICAL, not {sensor_fit!r}")
    return lens_mm / sensor_width_mm * size


def camera_matrix_from_view(
    tilt_deg: float, azimuth_deg: float, roll_deg: float, distance: float, target=(0.0, 0.0, 0.0)
) -> np.ndarray:
    """Blender camera world matrix (4, 4) looking at ``target`` on the board plane Z = 0.

    The camera sits at ``distance`` from the target, ``tilt_deg`` away from the board normal +Z, at the
    horizontal direction ``azimuth_deg`` (from +X towards +Y). Image up is the projection of +Z, then the
    image is rotated by ``roll_deg`` (counter-clockwise on screen).
    """
    t, a, r = (math.radians(v) for v in (tilt_deg, azimuth_deg, roll_deg))
    target = np.asarray(target, dtype=float)
    away = np.array([math.sin(t) * math.cos(a), math.sin(t) * math.sin(a), math.cos(t)])
    position = target + distance * away
    forward = (target - position) / distance
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    # Roll the camera about its viewing axis: the picture turns by +roll when the camera turns by -roll.
    c, s = math.cos(-r), math.sin(-r)
    right, up = c * right + s * up, -s * right + c * up
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, up, -forward, position
    return m


def paper_rotation(camera_matrix_world) -> np.ndarray:
    """The paper's R (3, 3), rows = scene axes in camera coordinates (x right, y down, z forward)."""
    m = np.asarray(camera_matrix_world, dtype=float)
    return m[:3, :3] @ BLENDER_FROM_CAMERA


def project_points(points, camera_matrix_world, focal_px: float, principal_point) -> np.ndarray:
    """Pinhole projection of scene points (N, 3) into pixels (N, 2), project convention (top-left corner)."""
    m = np.asarray(camera_matrix_world, dtype=float)
    r = paper_rotation(m)
    cam = (np.asarray(points, dtype=float) - m[:3, 3]) @ r  # rows: R^T (X - h)
    if np.any(cam[:, 2] <= 0):
        raise ValueError("a board point is behind the camera")
    return np.asarray(principal_point, dtype=float) + focal_px * cam[:, :2] / cam[:, 2:3]


def vanishing_point(direction_scene, camera_matrix_world, focal_px, principal_point):
    """Image (2,) of the vanishing point of a scene direction, or None when it lies at infinity."""
    d = paper_rotation(camera_matrix_world).T @ np.asarray(direction_scene, dtype=float)
    if abs(d[2]) < 1e-12:
        return None
    return np.asarray(principal_point, dtype=float) + focal_px * d[:2] / d[2]


def board_truth(
    width,
    height,
    camera_matrix_world,
    square_size,
    *,
    lens_mm,
    sensor_width_mm,
    sensor_fit="AUTO",
    line_width=0.04,
    margin=0.45,
) -> dict:
    """The exact ground truth of a board picture (everything from the camera, nothing from pixels)."""
    m = np.asarray(camera_matrix_world, dtype=float)
    f = focal_px_from_lens(lens_mm, sensor_width_mm, sensor_fit, width, height)
    pp = np.array([width / 2.0, height / 2.0])
    r = paper_rotation(m)
    points3 = np.column_stack([GRID_UNIT_POINTS * square_size, np.zeros(9)])
    points2 = project_points(points3, m, f, pp)
    normal_cam = r[2]
    tilt = math.degrees(math.acos(min(1.0, abs(normal_cam[2]))))
    vps = {}
    for key, d in (("x", [1, 0, 0]), ("y", [0, 1, 0])):
        v = vanishing_point(d, m, f, pp)
        vps[key] = None if v is None else v.tolist()
    return {
        "image_size": [int(width), int(height)],
        "principal_point": pp.tolist(),
        "focal_px": f,
        "lens_mm": float(lens_mm),
        "sensor_width_mm": float(sensor_width_mm),
        "sensor_fit": sensor_fit,
        "rotation": r.tolist(),
        "camera_position": m[:3, 3].tolist(),
        "camera_distance": float(np.linalg.norm(m[:3, 3])),
        "camera_matrix_world": m.tolist(),
        "square_size": float(square_size),
        "line_width": float(line_width * square_size),
        "margin": float(margin * square_size),
        "board_points_3d": points3.tolist(),
        "board_points_px": points2.tolist(),
        "vanishing_points_px": vps,
        "tilt_deg": tilt,
        "conventions": (
            "pixels: top-left image corner origin, x right, y down, top-left pixel centre (0.5, 0.5); "
            "rotation: the paper's R, rows = scene axes X, Y, Z in camera coordinates (x right, y down, "
            "z forward); camera_position: h in scene coordinates; camera_matrix_world: Blender camera "
            "object world matrix = [[R diag(1,-1,-1), h], [0,0,0,1]]; scene: origin P9, X along P9->P4, "
            "Y along P9->P2, Z = X x Y towards the camera; board points P1..P9 in the paper's Fig. 8 order"
        ),
    }


def grid_problem(truth: dict) -> dict:
    """Grid-mode problem JSON (docs/problem-schema.md) with the nine exact projected points."""
    return {
        "image_size": truth["image_size"],
        "principal_point": truth["principal_point"],
        "grid": {"points": truth["board_points_px"], "square_size": truth["square_size"]},
    }


def lines_problem(truth: dict) -> dict:
    """Lines-mode problem: the three +X lines and three +Y lines of the grid, plus the P9-P4 scale."""
    p = truth["board_points_px"]

    def segment(a, _mid, b):
        return [p[a][0], p[a][1], p[b][0], p[b][1]]

    return {
        "image_size": truth["image_size"],
        "principal_point": truth["principal_point"],
        "lines": {"x": [segment(*t) for t in LINES_X], "y": [segment(*t) for t in LINES_Y]},
        "scale": {"origin": p[8], "point": p[3], "distance": truth["square_size"]},
    }


# ----------------------------------------------------------------------------------------------------------
# Image helpers (numpy + zlib only)
# ----------------------------------------------------------------------------------------------------------


def write_png_gray(path: str, image: np.ndarray) -> None:
    """Write an 8-bit greyscale PNG from a (H, W) uint8 array, top row first (deterministic bytes)."""
    image = np.ascontiguousarray(image, dtype=np.uint8)
    h, w = image.shape
    raw = b"".join(b"\x00" + image[row].tobytes() for row in range(h))

    def chunk(kind: bytes, data: bytes) -> bytes:
        crc = zlib.crc32(kind + data) & 0xFFFFFFFF
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)

    with open(path, "wb") as fh:
        fh.write(b"\x89PNG\r\n\x1a\n")
        fh.write(chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)))
        fh.write(chunk(b"IDAT", zlib.compress(raw, 9)))
        fh.write(chunk(b"IEND", b""))


def gaussian_blur(image: np.ndarray, sigma: float) -> np.ndarray:
    """Separable Gaussian blur (H, W) float, edges mirrored; sigma in pixels."""
    if sigma <= 0:
        return image
    radius = max(1, int(math.ceil(4 * sigma)))
    x = np.arange(-radius, radius + 1, dtype=float)
    kernel = np.exp(-0.5 * (x / sigma) ** 2)
    kernel /= kernel.sum()
    out = np.pad(image, radius, mode="reflect")
    out = np.apply_along_axis(lambda v: np.convolve(v, kernel, mode="valid"), 0, out)
    out = np.apply_along_axis(lambda v: np.convolve(v, kernel, mode="valid"), 1, out)
    return out


def sample_bilinear(image: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Bilinear samples of a (H, W) image at pixel coordinates (..., 2) in the project convention."""
    x = xy[..., 0] - 0.5
    y = xy[..., 1] - 0.5
    x0 = np.clip(np.floor(x).astype(int), 0, image.shape[1] - 2)
    y0 = np.clip(np.floor(y).astype(int), 0, image.shape[0] - 2)
    fx, fy = x - x0, y - y0
    return (
        (1 - fx) * (1 - fy) * image[y0, x0]
        + fx * (1 - fy) * image[y0, x0 + 1]
        + (1 - fx) * fy * image[y0 + 1, x0]
        + fx * fy * image[y0 + 1, x0 + 1]
    )


# ----------------------------------------------------------------------------------------------------------
# Blender scene
# ----------------------------------------------------------------------------------------------------------


def _use_nodes(block):
    """Turn on the node tree (Blender 4.2-5.x need it; 5.0 warns that the switch will go away in 6.0)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        if hasattr(block, "use_nodes"):
            block.use_nodes = True


def _emission_material(bpy, name, value):
    mat = bpy.data.materials.new(name)
    _use_nodes(mat)
    nodes = mat.node_tree.nodes
    nodes.clear()
    emit = nodes.new("ShaderNodeEmission")
    emit.inputs["Color"].default_value = (value, value, value, 1.0)
    emit.inputs["Strength"].default_value = 1.0
    out = nodes.new("ShaderNodeOutputMaterial")
    mat.node_tree.links.new(emit.outputs["Emission"], out.inputs["Surface"])
    return mat


def _board_mesh(bpy, name, square_size, line_width, margin):
    """A planar mesh on Z = 0: white cells and black line strips as separate coplanar faces (no textures,
    so the line edges are exact geometry)."""
    s, w, e = square_size, line_width * square_size, (1.0 + margin) * square_size
    cuts = sorted({-e, e, *(c + d for c in (-s, 0.0, s) for d in (-w / 2, w / 2))})
    strips = [(c - w / 2, c + w / 2) for c in (-s, 0.0, s)]
    extent = (-s - w / 2, s + w / 2)

    def in_strip(a, b):
        return any(abs(a - lo) < 1e-12 and abs(b - hi) < 1e-12 for lo, hi in strips)

    def inside(a, b):
        return a >= extent[0] - 1e-12 and b <= extent[1] + 1e-12

    verts = [(x, y, 0.0) for y in cuts for x in cuts]
    n = len(cuts)
    faces, black = [], []
    for j in range(n - 1):
        for i in range(n - 1):
            faces.append((j * n + i, j * n + i + 1, (j + 1) * n + i + 1, (j + 1) * n + i))
            xa, xb, ya, yb = cuts[i], cuts[i + 1], cuts[j], cuts[j + 1]
            black.append((in_strip(xa, xb) and inside(ya, yb)) or (in_strip(ya, yb) and inside(xa, xb)))
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts, [], faces)
    mesh.update()
    for poly, is_black in zip(mesh.polygons, black, strict=True):
        poly.material_index = 1 if is_black else 0
    return mesh


def render_board(
    path: str,
    width: int,
    height: int,
    focal_px: float | None = None,
    camera_matrix_world=None,
    square_size: float = 1.0,
    *,
    lens_mm: float | None = None,
    sensor_width_mm: float = 36.0,
    sensor_fit: str = "AUTO",
    samples: int = 32,
    seed: int = 0,
    noise_sigma: float = 0.0,
    blur_sigma: float = 0.0,
    line_width: float = 0.04,
    margin: float = 0.45,
    ground: bool = True,
    white: float = 0.85,
    black: float = 0.05,
    grey: float = 0.4,
    background: float = 0.25,
    threads: int = 2,
    verify: bool = False,
) -> dict:
    """Render the board to ``path`` (8-bit greyscale PNG) and return the exact ground-truth dict.

    Args:
        path: output PNG file.
        width, height: image size in pixels.
        focal_px: focal length in pixels; or give ``lens_mm`` (with ``sensor_width_mm`` and ``sensor_fit``).
        camera_matrix_world: (4, 4) Blender camera world matrix in the scene frame (board on Z = 0, P9 at
            the origin); see ``camera_matrix_from_view``.
        square_size: side of a grid square in scene units.
        samples: Cycles samples per pixel (anti-aliasing; there is no lighting noise).
        seed: Cycles seed and the seed of the added noise.
        noise_sigma: standard deviation of added Gaussian noise in 8-bit grey levels (0..255).
        blur_sigma: Gaussian blur in pixels applied before the noise (defocus / soft optics).
        line_width: printed line width as a fraction of the square; margin: white border in squares.
        ground: add a plain grey ground plane below the board.
        white, black, grey, background: linear intensities (0..1) of board, lines, ground, sky.
        verify: also measure the rendered line ridges and compare them with the projected lines
            (adds ``truth["verification"]``).
    Returns:
        The truth dict of ``board_truth`` plus ``render`` settings.
    """
    import bpy
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Matrix, Vector

    if camera_matrix_world is None:
        raise ValueError("camera_matrix_world is required (see camera_matrix_from_view)")
    if (focal_px is None) == (lens_mm is None):
        raise ValueError("give exactly one of focal_px and lens_mm")
    if lens_mm is None:
        size = {"AUTO": max(width, height), "HORIZONTAL": width, "VERTICAL": height}[sensor_fit]
        lens_mm = focal_px * sensor_width_mm / size
    truth = board_truth(
        width,
        height,
        camera_matrix_world,
        square_size,
        lens_mm=lens_mm,
        sensor_width_mm=sensor_width_mm,
        sensor_fit=sensor_fit,
        line_width=line_width,
        margin=margin,
    )

    scene = bpy.data.scenes.new("kanatani_board_render")
    created = {"objects": [], "meshes": [], "materials": [], "cameras": [], "worlds": []}
    try:
        mats = [_emission_material(bpy, "kb_white", white), _emission_material(bpy, "kb_black", black)]
        created["materials"] += mats
        mesh = _board_mesh(bpy, "kb_board", square_size, line_width, margin)
        for mat in mats:
            mesh.materials.append(mat)
        board = bpy.data.objects.new("kb_board", mesh)
        scene.collection.objects.link(board)
        created["meshes"].append(mesh)
        created["objects"].append(board)
        if ground:
            gmat = _emission_material(bpy, "kb_ground", grey)
            created["materials"].append(gmat)
            g = 200.0 * square_size
            # Slightly below the board so the two surfaces never coincide.
            z = -0.002 * square_size
            gmesh = bpy.data.meshes.new("kb_ground")
            gmesh.from_pydata([(-g, -g, z), (g, -g, z), (g, g, z), (-g, g, z)], [], [(0, 1, 2, 3)])
            gmesh.materials.append(gmat)
            gobj = bpy.data.objects.new("kb_ground", gmesh)
            scene.collection.objects.link(gobj)
            created["meshes"].append(gmesh)
            created["objects"].append(gobj)

        world = bpy.data.worlds.new("kb_world")
        _use_nodes(world)
        bg = world.node_tree.nodes.get("Background") or world.node_tree.nodes.new("ShaderNodeBackground")
        bg.inputs["Color"].default_value = (background, background, background, 1.0)
        bg.inputs["Strength"].default_value = 1.0
        scene.world = world
        created["worlds"].append(world)

        cam_data = bpy.data.cameras.new("kb_camera")
        cam_data.type = "PERSP"
        cam_data.lens_unit = "MILLIMETERS"
        cam_data.lens = lens_mm
        cam_data.sensor_fit = sensor_fit
        cam_data.sensor_width = sensor_width_mm
        cam_data.sensor_height = sensor_width_mm
        cam_data.shift_x = cam_data.shift_y = 0.0
        cam_data.clip_start = 1e-3 * square_size
        cam_data.clip_end = 1e4 * square_size
        cam = bpy.data.objects.new("kb_camera", cam_data)
        scene.collection.objects.link(cam)
        cam.matrix_world = Matrix(np.asarray(camera_matrix_world, dtype=float).tolist())
        created["cameras"].append(cam_data)
        created["objects"].append(cam)
        scene.camera = cam

        r = scene.render
        r.engine = "CYCLES"
        r.resolution_x, r.resolution_y, r.resolution_percentage = int(width), int(height), 100
        r.pixel_aspect_x = r.pixel_aspect_y = 1.0
        r.use_border = False
        r.film_transparent = False
        r.threads_mode = "FIXED"
        r.threads = max(1, int(threads))
        r.use_persistent_data = False
        c = scene.cycles
        c.device = "CPU"
        c.samples = int(samples)
        c.use_adaptive_sampling = False
        c.use_denoising = False
        c.max_bounces = 0
        c.seed = int(seed)
        c.pixel_filter_type = "BLACKMAN_HARRIS"
        c.filter_width = 1.5
        scene.view_settings.view_transform = "Raw"
        scene.view_settings.look = "None"
        scene.view_settings.exposure = 0.0
        scene.view_settings.gamma = 1.0
        r.image_settings.file_format = "PNG"
        r.image_settings.color_mode = "BW"
        r.image_settings.color_depth = "16"
        r.image_settings.compression = 0

        # Check the truth's projection against Blender's own camera model.
        scene.view_layers.update()
        depsgraph_scene = scene
        bl_px = []
        for p in truth["board_points_3d"]:
            ndc = world_to_camera_view(depsgraph_scene, cam, Vector(p))
            bl_px.append([ndc.x * width, (1.0 - ndc.y) * height])
        bl_err = float(np.max(np.abs(np.array(bl_px) - np.array(truth["board_points_px"]))))
        # mathutils works in float32: agreement to ~1e-4 px is all it can show.
        if bl_err > 1e-3:
            raise RuntimeError(f"projection disagrees with Blender's world_to_camera_view by {bl_err:.3g} px")

        with tempfile.TemporaryDirectory() as tmp:
            raw_path = os.path.join(tmp, "render.png")
            r.filepath = raw_path
            with bpy.context.temp_override(scene=scene):
                bpy.ops.render.render(write_still=True, scene=scene.name)
            img = bpy.data.images.load(raw_path)
            try:
                img.colorspace_settings.name = "Non-Color"
                px = np.empty(img.size[0] * img.size[1] * img.channels, dtype=np.float32)
                img.pixels.foreach_get(px)
                lin = px.reshape(img.size[1], img.size[0], img.channels)[::-1, :, 0].astype(float)
            finally:
                bpy.data.images.remove(img)
    finally:
        for obj in created["objects"]:
            bpy.data.objects.remove(obj)
        for kind in ("meshes", "materials", "cameras", "worlds"):
            coll = getattr(bpy.data, kind)
            for block in created[kind]:
                coll.remove(block)
        bpy.data.scenes.remove(scene)

    rng = np.random.default_rng(seed)
    out = gaussian_blur(lin, blur_sigma) * 255.0
    if noise_sigma > 0:
        out = out + rng.normal(0.0, noise_sigma, out.shape)
    out8 = np.clip(np.rint(out), 0, 255).astype(np.uint8)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    write_png_gray(path, out8)

    truth["render"] = {
        "engine": "CYCLES",
        "samples": int(samples),
        "seed": int(seed),
        "pixel_filter": "Blackman-Harris 1.5 px",
        "noise_sigma_gray": float(noise_sigma),
        "blur_sigma_px": float(blur_sigma),
        "intensities": {
            "white": white,
            "black": black,
            "ground": grey if ground else None,
            "background": background,
        },
        "value_encoding": "linear coverage (Raw view transform), 8-bit grey",
        "blender_projection_max_error_px": bl_err,
    }
    if verify:
        truth["verification"] = measure_line_ridges(out8.astype(float), truth)
    return truth


# ----------------------------------------------------------------------------------------------------------
# Verification: the rendered lines against the projected lines
# ----------------------------------------------------------------------------------------------------------


def measure_line_ridges(image: np.ndarray, truth: dict, stations: int = 5) -> dict:
    """Measure the dark stripes across the six grid lines and compare with the exact projection.

    For each line and each of ``stations`` positions per half-line (away from the crossings), a profile is
    sampled along the image normal of the projected centre line; the two 50 % crossings between the local
    white level and the stripe minimum give the stripe's edges and its centre (their midpoint). The centre is
    compared with the projected centre line and with the midpoint of the projected stripe edges (they differ
    by the perspective asymmetry of the stripe, a few hundredths of a pixel).

    Returns a dict with the signed offsets (px) and their max/RMS.
    """
    m = np.array(truth["camera_matrix_world"])
    f, pp = truth["focal_px"], np.array(truth["principal_point"])
    s, w = truth["square_size"], truth["line_width"]
    offsets_centre, offsets_edges, width_err = [], [], []
    for triples in (LINES_X, LINES_Y):
        for triple in triples:
            a3 = np.array(truth["board_points_3d"][triple[0]])
            b3 = np.array(truth["board_points_3d"][triple[2]])
            along = (b3 - a3) / np.linalg.norm(b3 - a3)
            across = np.array([-along[1], along[0], 0.0])
            for t in np.concatenate([np.linspace(0.2, 0.8, stations), np.linspace(1.2, 1.8, stations)]):
                c3 = a3 + along * t * s
                pts = project_points(
                    np.array([c3, c3 + along * 1e-3 * s, c3 + across * w / 2, c3 - across * w / 2]), m, f, pp
                )
                c2 = pts[0]
                tangent = (pts[1] - pts[0]) / np.linalg.norm(pts[1] - pts[0])
                normal = np.array([-tangent[1], tangent[0]])
                e_plus, e_minus = (pts[2] - c2) @ normal, (pts[3] - c2) @ normal
                half = max(abs(e_plus), abs(e_minus))
                span = max(4.0, 4.0 * half)
                u = np.linspace(-span, span, int(span * 40) + 1)
                prof = sample_bilinear(image, c2 + u[:, None] * normal)
                lo = prof.min()
                hi = np.median(np.concatenate([prof[: len(u) // 8], prof[-len(u) // 8 :]]))
                level = 0.5 * (lo + hi)
                k_min = int(np.argmin(prof))
                left = np.nonzero(prof[:k_min] > level)[0]
                right = np.nonzero(prof[k_min:] > level)[0]
                if len(left) == 0 or len(right) == 0:
                    continue
                i0 = left[-1]
                x_left = u[i0] + (prof[i0] - level) / (prof[i0] - prof[i0 + 1]) * (u[i0 + 1] - u[i0])
                i1 = k_min + right[0]
                x_right = u[i1 - 1] + (prof[i1 - 1] - level) / (prof[i1 - 1] - prof[i1]) * (u[i1] - u[i1 - 1])
                centre = 0.5 * (x_left + x_right)
                offsets_centre.append(centre)
                offsets_edges.append(centre - 0.5 * (e_plus + e_minus))
                width_err.append((x_right - x_left) - abs(e_plus - e_minus))
    oc, oe, we = (np.array(v) for v in (offsets_centre, offsets_edges, width_err))
    return {
        "stations": int(len(oc)),
        "ridge_minus_centre_line_px": {
            "max_abs": float(np.max(np.abs(oc))),
            "rms": float(np.sqrt(np.mean(oc**2))),
            "mean": float(np.mean(oc)),
        },
        "ridge_minus_edge_midpoint_px": {
            "max_abs": float(np.max(np.abs(oe))),
            "rms": float(np.sqrt(np.mean(oe**2))),
            "mean": float(np.mean(oe)),
        },
        "stripe_width_error_px": {"max_abs": float(np.max(np.abs(we))), "mean": float(np.mean(we))},
    }


# ----------------------------------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------------------------------


def parse_args(argv):
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default="landscape",
        help="named camera; the options below override its values",
    )
    p.add_argument("--width", type=int)
    p.add_argument("--height", type=int)
    p.add_argument("--focal-px", type=float, help="focal length in pixels (instead of --lens-mm)")
    p.add_argument("--lens-mm", type=float)
    p.add_argument("--sensor-width-mm", type=float)
    p.add_argument("--sensor-fit", choices=["AUTO", "HORIZONTAL", "VERTICAL"])
    p.add_argument("--tilt-deg", type=float, help="angle between the board normal and the line of sight")
    p.add_argument("--azimuth-deg", type=float, help="direction of the camera around the board normal")
    p.add_argument("--roll-deg", type=float, help="image rotation, counter-clockwise")
    p.add_argument("--distance", type=float, help="camera distance from the target, in squares")
    p.add_argument(
        "--target", type=float, nargs=2, metavar=("X", "Y"), help="aim point on the board, in squares"
    )
    p.add_argument("--camera-matrix-world", help="JSON 4x4 Blender camera world matrix (overrides the view)")
    p.add_argument("--square-size", type=float, default=1.0)
    p.add_argument("--samples", type=int, default=32)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--noise-sigma", type=float, default=0.0, help="Gaussian noise, 8-bit grey levels")
    p.add_argument("--blur", type=float, default=0.0, help="Gaussian blur sigma in pixels")
    p.add_argument("--line-width", type=float, default=0.04, help="line width as a fraction of the square")
    p.add_argument("--no-ground", action="store_true")
    p.add_argument("--verify", action="store_true", help="measure the rendered ridges against the truth")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--name", default="board", help="file stem: NAME.png and NAME.truth.json")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    cfg = dict(PRESETS[args.preset])
    for key in (
        "width",
        "height",
        "lens_mm",
        "sensor_width_mm",
        "sensor_fit",
        "tilt_deg",
        "azimuth_deg",
        "roll_deg",
        "distance",
    ):
        if getattr(args, key) is not None:
            cfg[key] = getattr(args, key)
    if args.target is not None:
        cfg["target"] = (args.target[0], args.target[1], 0.0)
    s = args.square_size
    if args.camera_matrix_world:
        cmw = np.array(json.loads(args.camera_matrix_world), dtype=float)
    else:
        cmw = camera_matrix_from_view(
            cfg["tilt_deg"],
            cfg["azimuth_deg"],
            cfg["roll_deg"],
            cfg["distance"] * s,
            np.asarray(cfg["target"]) * s,
        )
    lens = None if args.focal_px is not None else cfg["lens_mm"]
    os.makedirs(args.out, exist_ok=True)
    png = os.path.join(args.out, args.name + ".png")
    truth = render_board(
        png,
        cfg["width"],
        cfg["height"],
        args.focal_px,
        cmw,
        s,
        lens_mm=lens,
        sensor_width_mm=cfg["sensor_width_mm"],
        sensor_fit=cfg["sensor_fit"],
        samples=args.samples,
        seed=args.seed,
        noise_sigma=args.noise_sigma,
        blur_sigma=args.blur,
        line_width=args.line_width,
        ground=not args.no_ground,
        verify=args.verify,
    )
    with open(os.path.join(args.out, args.name + ".truth.json"), "w") as fh:
        json.dump(truth, fh, indent=1)
        fh.write("\n")
    print(json.dumps({k: truth[k] for k in ("focal_px", "tilt_deg", "vanishing_points_px")}))
    if args.verify:
        print(json.dumps(truth["verification"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
