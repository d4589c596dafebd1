# SPDX-License-Identifier: GPL-3.0-or-later
"""fSpy projects for the tests, made from scratch: a known camera, box edges projected into a photo drawn
with pillow, the control points in fSpy's relative coordinates, and the .fspy bytes of fSpy's file format
(the bytes "fspy", uint32 version, state length and image length, little-endian; the JSON state; the image).

Also ``fspy_reference``: fSpy's two-vanishing-point solution, written here from the math it follows (Guillou
et al. 2000, "Using vanishing points for camera calibration and coarse 3D reconstruction from a single image",
Sections 3.2 and 3.3) in fSpy's image-plane coordinates, independently of kanatani_addon.
"""

import io
import json
import math
import struct
import zlib

import numpy as np

AXIS_VECTORS = {
    "xPositive": (1, 0, 0),
    "xNegative": (-1, 0, 0),
    "yPositive": (0, 1, 0),
    "yNegative": (0, -1, 0),
    "zPositive": (0, 0, 1),
    "zNegative": (0, 0, -1),
}


def fspy_bytes(state, image, version=1):
    """The bytes of a .fspy file holding ``state`` (dict, or bytes taken as they are) and ``image`` bytes."""
    raw = state if isinstance(state, bytes) else json.dumps(state).encode("utf-8")
    return struct.pack("<4sIII", b"fspy", version, len(raw), len(image)) + raw + image


def png_bytes(width, height, grey=150):
    """A plain grey 8-bit PNG, encoded with the standard library (a real Blender's Python has no pillow)."""
    row = b"\x00" + bytes([grey]) * width  # filter type 0, then the pixels

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(row * height))
        + chunk(b"IEND", b"")
    )


def image_bytes(width, height, segments_px=(), fmt="PNG"):
    """A grey photo with the segments drawn dark (pillow), encoded as ``fmt``; a plain grey PNG where pillow
    is missing (inside a real Blender)."""
    try:
        from PIL import Image, ImageDraw
    except ImportError:
        if fmt != "PNG":
            raise
        return png_bytes(width, height)

    img = Image.new("L", (width, height), 150)
    draw = ImageDraw.Draw(img)
    for (x1, y1), (x2, y2) in segments_px:
        draw.line([(x1, y1), (x2, y2)], fill=30, width=3)
    buf = io.BytesIO()
    img.save(buf, format=fmt)
    return buf.getvalue()


def look_at(position, target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)):
    """Our R (rows: scene axes in the camera frame x right, y down, z forward) of a camera at ``position``
    looking at ``target`` with scene ``up`` above the image centre."""
    h = np.asarray(position, float)
    c3 = np.asarray(target, float) - h
    c3 /= np.linalg.norm(c3)
    c1 = np.cross(c3, up)
    c1 /= np.linalg.norm(c1)
    c2 = np.cross(c3, c1)
    return np.column_stack([c1, c2, c3])


def project(R, h, f, pp, X):
    """Pixels (our convention) of scene points X (N, 3)."""
    xc = (np.asarray(X, float) - h) @ R  # R^T (X - h) per row
    return np.asarray(pp) + f * xc[:, :2] / xc[:, 2:3]


def rel(p, W, H):
    return {"x": float(p[0]) / W, "y": float(p[1]) / H}


def base_state(mode="TwoVanishingPoints"):
    """A complete fSpy state with neutral values; the tests overwrite what they exercise."""
    seg = [[{"x": 0.1, "y": 0.1}, {"x": 0.4, "y": 0.2}], [{"x": 0.1, "y": 0.8}, {"x": 0.4, "y": 0.7}]]
    return {
        "globalSettings": {"calibrationMode": mode, "imageOpacity": 0.2, "overlay3DGuide": "None"},
        "calibrationSettingsBase": {
            "referenceDistanceAxis": None,
            "referenceDistance": 4,
            "referenceDistanceUnit": "Meters",
            "cameraData": {
                "presetId": None,
                "presetData": None,
                "customSensorWidth": 36,
                "customSensorHeight": 24,
            },
            "firstVanishingPointAxis": "xPositive",
            "secondVanishingPointAxis": "yPositive",
        },
        "calibrationSettings1VP": {"principalPointMode": "Default", "absoluteFocalLength": 24},
        "calibrationSettings2VP": {"principalPointMode": "Default", "quadModeEnabled": False},
        "controlPointsStateBase": {
            "principalPoint": {"x": 0.5, "y": 0.5},
            "origin": {"x": 0.5, "y": 0.5},
            "referenceDistanceAnchor": {"x": 0.5, "y": 0.6},
            "referenceDistanceHandleOffsets": [0.1, 0.2],
            "firstVanishingPoint": {"lineSegments": seg},
        },
        "controlPointsState1VP": {"horizon": [{"x": 0.2, "y": 0.5}, {"x": 0.8, "y": 0.5}]},
        "controlPointsState2VP": {
            "secondVanishingPoint": {"lineSegments": seg},
            "thirdVanishingPoint": {"lineSegments": seg},
        },
        "cameraParameters": None,
    }


def synthetic_project(
    W,
    H,
    f,
    pp,
    R,
    h,
    a1="xPositive",
    a2="yPositive",
    pp_mode="Default",
    quad=False,
    mode="TwoVanishingPoints",
):
    """(state, photo bytes, segments in pixels) of a box seen by the camera (R, h, f, pp): a rectangle in the
    plane of fSpy's first two axes gives the first vanishing point's lines (its sides along a1) and, in quad
    mode, the second's; otherwise the second's lines are the rectangle's other sides lifted along the third
    axis, and the third vanishing point's lines are two edges along the third axis."""
    u1 = np.abs(AXIS_VECTORS[a1]).astype(float)
    u2 = np.abs(AXIS_VECTORS[a2]).astype(float)
    u3 = np.abs(np.cross(u1, u2))
    P0 = np.zeros(3)
    P1, P3 = 2.0 * u1, 1.5 * u2
    P2 = P1 + P3
    lift = 0.8 * u3
    first = [(P0, P1), (P3, P2)]
    second = [(P0, P3), (P1, P2)] if quad else [(P0 + lift, P3 + lift), (P1 + lift, P2 + lift)]
    third = [(P0, P0 + 1.2 * u3), (P2, P2 + 1.2 * u3)]

    def px(seg):
        return [tuple(p) for p in project(R, h, f, pp, np.array(seg))]

    first_px, second_px, third_px = ([px(s) for s in group] for group in (first, second, third))
    state = base_state(mode)
    cs = state["calibrationSettingsBase"]
    cs["firstVanishingPointAxis"], cs["secondVanishingPointAxis"] = a1, a2
    state["calibrationSettings2VP"] = {"principalPointMode": pp_mode, "quadModeEnabled": quad}
    state["calibrationSettings1VP"]["principalPointMode"] = "Manual" if pp_mode == "Manual" else "Default"
    base = state["controlPointsStateBase"]
    base["principalPoint"] = rel(pp, W, H)
    base["origin"] = rel(project(R, h, f, pp, [P0])[0], W, H)

    def segments(group):
        return {"lineSegments": [[rel(p, W, H), rel(q, W, H)] for p, q in group]}

    base["firstVanishingPoint"] = segments(first_px)
    state["controlPointsState2VP"] = {
        "secondVanishingPoint": segments(second_px),
        "thirdVanishingPoint": segments(third_px),
    }
    drawn = first_px + second_px + (third_px if pp_mode == "FromThirdVanishingPoint" else [])
    return state, image_bytes(W, H, drawn), drawn


def add_reference(state, W, H, f, pp, R, h, ref_axis, foot, handles, unit="Meters", per_metre=1.0):
    """Put fSpy's reference distance into ``state`` as fSpy's user would mark it: the anchor on the image of
    ``foot`` (a scene point of the plane through the origin across the axis), the two handles on the images
    of foot + t w for t in ``handles`` (metres), as offsets in relative coordinates along the unit direction
    from the anchor to the axis' vanishing point; the distance |t1 - t2| in ``unit`` (``per_metre`` of
    them in a metre)."""
    w = np.array({"x": (1, 0, 0), "y": (0, 1, 0), "z": (0, 0, 1)}[ref_axis[0]], float)
    Q = np.array(foot, float)
    anchor, h1, h2 = project(R, h, f, pp, [Q, Q + handles[0] * w, Q + handles[1] * w])
    vp = project(R, h, f, pp, [Q + 1e9 * w])[0]  # the vanishing point of the axis
    rel_of = np.array([1.0 / W, 1.0 / H])
    direction = (vp - anchor) * rel_of
    direction /= np.linalg.norm(direction)
    base = state["controlPointsStateBase"]
    base["referenceDistanceAnchor"] = {"x": anchor[0] / W, "y": anchor[1] / H}
    base["referenceDistanceHandleOffsets"] = [float((p - anchor) * rel_of @ direction) for p in (h1, h2)]
    settings = state["calibrationSettingsBase"]
    settings["referenceDistanceAxis"] = ref_axis
    settings["referenceDistance"] = abs(handles[1] - handles[0]) * per_metre
    settings["referenceDistanceUnit"] = unit


# --- fSpy's two-vanishing-point solution, from Guillou et al. ---------------------------------------------


def _plane(p, W, H):
    """fSpy's image plane of a relative point: centre origin, y up, the long side spanning [-1, 1]."""
    L = max(W, H) / 2.0
    return np.array([(p["x"] * W - W / 2.0) / L, (H / 2.0 - p["y"] * H) / L])


def _meet(segments, W, H):
    (a, b), (c, d) = ([_plane(p, W, H) for p in seg] for seg in segments)
    # a + s (b - a) = c + t (d - c)
    M = np.column_stack([b - a, c - d])
    s, _t = np.linalg.solve(M, c - a)
    return a + s * (b - a)


def fspy_reference(state, W, H):
    """fSpy's camera for a two-vanishing-point state: (f_px, principal point px, 3x3 rotation of the
    camera's world matrix in Blender's convention (camera -Z forward, +Y up), vanishing points px)."""
    base = state["controlPointsStateBase"]
    settings = state["calibrationSettings2VP"]
    first = base["firstVanishingPoint"]["lineSegments"]
    if settings["quadModeEnabled"]:
        second = [[first[0][0], first[1][0]], [first[0][1], first[1][1]]]
    else:
        second = state["controlPointsState2VP"]["secondVanishingPoint"]["lineSegments"]
    Fu, Fv = _meet(first, W, H), _meet(second, W, H)
    if settings["principalPointMode"] == "Manual":
        P = _plane(base["principalPoint"], W, H)
    elif settings["principalPointMode"] == "FromThirdVanishingPoint":
        Fw = _meet(state["controlPointsState2VP"]["thirdVanishingPoint"]["lineSegments"], W, H)
        # the orthocentre: (P - Fu) . (Fv - Fw) = 0, (P - Fv) . (Fu - Fw) = 0
        A = np.array([Fv - Fw, Fu - Fw])
        P = np.linalg.solve(A, np.array([Fu @ (Fv - Fw), Fv @ (Fu - Fw)]))
    else:
        P = np.zeros(2)
    # Section 3.2: Puv, the foot of P on the line Fu Fv; f^2 = |Fv Puv| |Fu Puv| - |P Puv|^2
    d = (Fu - Fv) / np.linalg.norm(Fu - Fv)
    Puv = Fv + d * (d @ (P - Fv))
    f2 = np.linalg.norm(Fv - Puv) * np.linalg.norm(Fu - Puv) - np.linalg.norm(P - Puv) ** 2
    f = math.sqrt(f2)
    # Section 3.3: the columns are the directions of the vanishing points in the camera frame (x right,
    # y up, z backwards, so the image plane is at z = -f), the third their cross product.
    cu = np.append(Fu - P, -f)
    cv = np.append(Fv - P, -f)
    cu, cv = cu / np.linalg.norm(cu), cv / np.linalg.norm(cv)
    M = np.column_stack([cu, cv, np.cross(cu, cv)])
    r1 = np.array(AXIS_VECTORS[state["calibrationSettingsBase"]["firstVanishingPointAxis"]], float)
    r2 = np.array(AXIS_VECTORS[state["calibrationSettingsBase"]["secondVanishingPointAxis"]], float)
    A = np.array([r1, r2, np.cross(r1, r2)])  # world axis of each vanishing point, as rows
    view = M @ A  # world -> camera
    L = max(W, H) / 2.0

    def px(q):
        return [W / 2.0 + q[0] * L, H / 2.0 - q[1] * L]

    return f * L, px(P), view.T, [px(Fu), px(Fv)]
