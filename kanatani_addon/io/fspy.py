# SPDX-License-Identifier: GPL-3.0-or-later
"""Import of fSpy projects (.fspy): the photo and the control points become a problem dict of
docs/problem-schema.md, so that an fSpy user can add lines and get the interval.

Pure Python (the core is called once to learn its default axis signs); nothing here imports bpy.

**File** (fSpy's documented project file format, version 1): the bytes ``fspy``; three little-endian uint32:
the file version (1), the byte length S of the project state and the byte length I of the image; S bytes of
UTF-8 JSON (the state); I bytes of image data in any format fSpy's browser could show (PNG, JPEG, ...).

**Coordinates.** fSpy keeps every control point in *relative* image coordinates: x = 0 at the left edge of the
image and 1 at the right edge, y = 0 at the top edge and 1 at the bottom edge, independently of the aspect.
Our pixels have their origin at the top-left *corner* (the centre of the top-left pixel is (0.5, 0.5)), so a
relative point (x, y) is the pixel point (x W, y H) exactly, with no half-pixel shift. fSpy's solver works in
*image-plane* coordinates instead: origin at the image centre, y up, the longer image side spanning [-1, 1]
(the shorter [-a, a], a = short / long side); its relative focal length f_rel is in those units, so
f_px = f_rel * max(W, H) / 2, and an image-plane point (x, y) is the pixel (W/2 + x L/2, H/2 - y L/2) with
L = max(W, H).

**What is imported.** The marks of the mode the project was saved in (``globalSettings.calibrationMode``):

- two vanishing points ("TwoVanishingPoints"): each vanishing point's two lines become a line set keyed by
  the axis fSpy assigned to it (``firstVanishingPointAxis``, ``secondVanishingPointAxis``; in quad mode the
  second set is the other two sides of the quadrilateral, as fSpy builds it). Principal point: "Default" is
  the image centre (our default too); "Manual" is the marked point; "FromThirdVanishingPoint" (fSpy puts the
  principal point at the orthocentre of the three vanishing points) gives that orthocentre as the principal
  point and imports the third point's two lines as a third set (the joint three-set solution keeps fSpy's f
  and rotation for these exact marks; ``estimate_principal_point`` needs 7 lines or more, so it is left off).
- one vanishing point ("OneVanishingPoint"): the set of the first vanishing point, the focal length in
  pixels from fSpy's focal length in mm and sensor size (``focal_px``), and the principal point as above.
  fSpy's horizon direction has no counterpart in the problem format and is left out (a note says so): the
  problem needs a second set before it solves.

Every set's lines are drawn towards their vanishing point, and ``axes`` signs are chosen so that the solved
scene axes point as fSpy's (fSpy's axis +A of a vanishing point is the viewing direction of that point, times
the sign of its axis assignment), with fSpy's right-handed third axis. The origin control point is
``origin``. fSpy's reference distance (measured along an axis above a point of the plane across that axis)
has no direct counterpart in ``scale`` (a distance in the plane of the first two sets, from the origin), so
it is converted: fSpy's construction fixes the scale of the solved camera, and the scale point is the scene
point on the first set's axis that this camera sees a quarter of the image away from the origin, at its
distance in metres (see _reference_scale); Eq. (9) then gives fSpy's camera position. That point is derived
from fSpy's solution, and a note says so. Left out, with a note: the one-vanishing-point horizon, the
reference distance in one-vanishing-point mode (the marks do not solve there); ignored: the 3D guide, the
image opacity and the display settings.

A two-vanishing-point project then gives fSpy's own focal length and rotation: with two lines per set the
vanishing points are the same exact intersections, Eq. (17) is fSpy's (Guillou et al.) focal length, and
the N-vector frame is fSpy's rotation (tests/test_fspy.py checks both against the camera that fSpy stored).
"""

from __future__ import annotations

import json
import math
import os
import struct
from dataclasses import dataclass, field

from ..nvector.errors import CalibrationError

MAGIC = b"fspy"
VERSION = 1
_HEADER = struct.Struct("<4sIII")

_AXES = {
    "xPositive": ("X", 1),
    "xNegative": ("X", -1),
    "yPositive": ("Y", 1),
    "yNegative": ("Y", -1),
    "zPositive": ("Z", 1),
    "zNegative": ("Z", -1),
}
_UNIT_VECTORS = {"X": (1, 0, 0), "Y": (0, 1, 0), "Z": (0, 0, 1)}

# Image formats whose size is read from the header: (extension, name).
_FORMATS = {
    "png": (".png", "PNG"),
    "jpeg": (".jpg", "JPEG"),
    "webp": (".webp", "WebP"),
    "bmp": (".bmp", "BMP"),
}


@dataclass(frozen=True)
class FspyProject:
    """A parsed .fspy file: the file version, the state (dict), the image bytes, the image's format
    ("png", "jpeg", "webp", "bmp" or None when unknown) and its size (W, H) in pixels read from the image
    header (None when the format is unknown)."""

    version: int
    state: dict
    image_bytes: bytes
    image_format: str | None
    image_size: tuple[int, int] | None
    notes: tuple[str, ...] = ()

    @property
    def image_extension(self):
        """The file extension for the image (".png", ".jpg", ...), ".img" when the format is unknown."""
        return _FORMATS[self.image_format][0] if self.image_format in _FORMATS else ".img"


@dataclass
class FspyImport:
    """The problem made from an fSpy project.

    problem: dict of docs/problem-schema.md (lines mode; no "image" reference, the caller adds one);
    mode: "two_vp" or "one_vp"; notes: sentences about what was converted or left out;
    fspy_camera: fSpy's own stored result, converted to our conventions, or None when the file has none:
    {"focal_px", "principal_point" [cx, cy] px, "camera_matrix_world" 4x4 (fSpy's camera transform, which is
    Blender's camera world matrix), "vanishing_points_px" [[u, v] x 3], "vanishing_point_axes" ["+X", ...],
    "image_size" [W, H]}.
    """

    problem: dict
    mode: str
    notes: list = field(default_factory=list)
    fspy_camera: dict | None = None


# --- the file -----------------------------------------------------------------------------------------------


def read_fspy_file(path):
    """Read and parse a .fspy file; returns an :class:`FspyProject`. Raises CalibrationError."""
    name = os.path.basename(path) or path
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except FileNotFoundError:
        raise CalibrationError(f"The file '{path}' does not exist; choose an fSpy project (.fspy).") from None
    except IsADirectoryError:
        raise CalibrationError(f"'{path}' is a folder; choose an fSpy project file (.fspy).") from None
    except OSError as err:
        raise CalibrationError(f"Could not read '{path}': {err.strerror or err}.") from None
    return read_fspy(data, name)


def read_fspy(data, name="the file"):
    """Parse the bytes of a .fspy file; returns an :class:`FspyProject`. Raises CalibrationError with a
    sentence for a file that is not an fSpy project, of another version, truncated or damaged."""
    data = bytes(data)
    if len(data) < _HEADER.size:
        if not data.startswith(MAGIC[: len(data)]) or not data:
            raise CalibrationError(f"'{name}' is not an fSpy project; choose a .fspy file saved by fSpy.")
        raise CalibrationError(
            f"'{name}' is truncated: it has {len(data)} bytes, fewer than the 16 of an fSpy header; "
            "copy the project again or save it again in fSpy."
        )
    magic, version, state_size, image_size = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise CalibrationError(
            f"'{name}' is not an fSpy project (it does not start with the bytes \"fspy\"); "
            "choose a .fspy file saved by fSpy."
        )
    if version != VERSION:
        raise CalibrationError(
            f"'{name}' is an fSpy project of file version {version}; only version {VERSION} "
            "(the format of fSpy 1.x) can be imported."
        )
    body = len(data) - _HEADER.size
    if state_size + image_size > body:
        raise CalibrationError(
            f"'{name}' is truncated: its header announces {state_size} bytes of project state and "
            f"{image_size} bytes of image, but only {body} bytes follow; copy the project again or save it "
            "again in fSpy."
        )
    notes = []
    extra = body - state_size - image_size
    if extra:
        notes.append(
            f"'{name}' has {extra} bytes after the image that its header does not announce; they were "
            "ignored."
        )
    raw_state = data[_HEADER.size : _HEADER.size + state_size]
    try:
        state = json.loads(raw_state.decode("utf-8"), parse_constant=_reject_constant)
    except (UnicodeDecodeError, ValueError) as err:
        raise CalibrationError(
            f"The project state in '{name}' is not valid JSON ({_short(err)}); the file is damaged."
        ) from None
    except RecursionError:
        raise CalibrationError(
            f"The project state in '{name}' is nested too deeply; the file is damaged."
        ) from None
    if not isinstance(state, dict):
        raise CalibrationError(f"The project state in '{name}' is not a JSON object; the file is damaged.")
    image = data[_HEADER.size + state_size : _HEADER.size + state_size + image_size]
    if not image:
        raise CalibrationError(
            f"'{name}' holds no image (fSpy saved the project without one); its control points are relative "
            "to the photo, so open the photo in fSpy, save the project again and import that."
        )
    fmt, size = image_format_and_size(image)
    return FspyProject(version, state, image, fmt, size, tuple(notes))


def _reject_constant(token):
    raise ValueError(f"{token} is not a number in JSON")


def _short(err):
    text = " ".join(str(err).split())
    return text if len(text) <= 120 else text[:117] + "..."


def image_format_and_size(data):
    """(format, (W, H)) of an image from its header: PNG, JPEG, WebP or BMP; (None, None) for another format
    or a header too damaged to read."""
    try:
        if data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR":
            w, h = struct.unpack_from(">II", data, 16)
            return "png", _valid_size(w, h)
        if data[:3] == b"\xff\xd8\xff":
            return "jpeg", _jpeg_size(data)
        if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
            return "webp", _webp_size(data)
        if data[:2] == b"BM" and len(data) >= 26:
            w, h = struct.unpack_from("<ii", data, 18)
            return "bmp", _valid_size(w, abs(h))
    except struct.error:
        pass
    return None, None


def _valid_size(w, h):
    return (int(w), int(h)) if w > 0 and h > 0 else None


def _jpeg_size(data):
    """The frame size of a JPEG: the first start-of-frame segment (SOF0..SOF15 except DHT, JPG and DAC)."""
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0x01, 0xD8) or 0xD0 <= marker <= 0xD7:  # no length
            i += 2
            continue
        (length,) = struct.unpack_from(">H", data, i + 2)
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            h, w = struct.unpack_from(">HH", data, i + 5)
            return _valid_size(w, h)
        if marker in (0xD9, 0xDA) or length < 2:  # end of image or scan data before a frame header
            return None
        i += 2 + length
    return None


def _webp_size(data):
    chunk = data[12:16]
    if chunk == b"VP8X":
        w = int.from_bytes(data[24:27], "little") + 1
        h = int.from_bytes(data[27:30], "little") + 1
        return _valid_size(w, h)
    if chunk == b"VP8L" and data[20] == 0x2F:
        bits = int.from_bytes(data[21:25], "little")
        return _valid_size((bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1)
    if chunk == b"VP8 " and data[23:26] == b"\x9d\x01\x2a":
        w, h = struct.unpack_from("<HH", data, 26)
        return _valid_size(w & 0x3FFF, h & 0x3FFF)
    return None


# --- the state ----------------------------------------------------------------------------------------------


class _State:
    """Typed access to the project state; a missing or malformed entry is a CalibrationError naming it."""

    def __init__(self, state, name):
        self.state = state
        self.name = name

    def damaged(self, path, what):
        return CalibrationError(
            f"The fSpy project '{self.name}' is damaged: its {path} {what}; save it again in fSpy."
        )

    def get(self, path, kind=dict, optional=False):
        node = self.state
        for key in path.split("."):
            if not isinstance(node, dict) or key not in node:
                if optional:
                    return None
                raise self.damaged(path, "is missing")
            node = node[key]
        if node is None and optional:
            return None
        if kind is float:
            if not _is_number(node):
                raise self.damaged(path, "is not a number")
            return float(node)
        if not isinstance(node, kind):
            raise self.damaged(path, f"is not {_KIND_NAMES.get(kind, 'valid')}")
        return node

    def point(self, node, path):
        """A control point {"x", "y"} in relative coordinates, as a 2-tuple of floats."""
        if not isinstance(node, dict):
            raise self.damaged(path, "is not a point")
        out = []
        for key in ("x", "y"):
            v = node.get(key)
            if not _is_number(v):
                raise self.damaged(f"{path}.{key}", "is not a number")
            if abs(v) > 1e6:
                raise self.damaged(f"{path}.{key}", "is far outside the image")
            out.append(float(v))
        return tuple(out)

    def pair(self, node, path):
        """Two control points, stored as a list [p, q] or (older files) an object {"0": p, "1": q}."""
        if isinstance(node, dict) and set(node) >= {"0", "1"}:
            node = [node["0"], node["1"]]
        if not isinstance(node, list) or len(node) != 2:
            raise self.damaged(path, "is not a pair of points")
        return [self.point(p, f"{path}[{i}]") for i, p in enumerate(node)]

    def segments(self, path):
        """The two line segments of a vanishing point: [[p1, p2], [q1, q2]], relative coordinates."""
        node = self.get(f"{path}.lineSegments", list)
        if len(node) != 2:
            raise self.damaged(f"{path}.lineSegments", "does not hold two lines")
        return [self.pair(seg, f"{path}.lineSegments[{i}]") for i, seg in enumerate(node)]

    def axis(self, path):
        value = self.get(path, str)
        if value not in _AXES:
            raise self.damaged(path, f"is {value!r}, not one of fSpy's axes (xPositive, ..., zNegative)")
        return _AXES[value]


_KIND_NAMES = {dict: "an object", list: "a list", str: "text", bool: "true or false"}


# --- conversion ---------------------------------------------------------------------------------------------


def problem_from_fspy(state, image_size, name="the project", solve=None):
    """The problem dict (docs/problem-schema.md) of an fSpy project state for an image of ``image_size``
    (W, H) pixels; returns an :class:`FspyImport`. Raises CalibrationError for a state it cannot use.

    ``solve`` is the core's solve_problem (default); it is called to choose the ``axes`` signs that make the
    solved axes point as fSpy's (see the module docstring), and its failure on marks that do not solve yet
    only leaves the signs unchecked (a note says so).
    """
    W, H = _checked_size(image_size)
    s = _State(state, name)
    mode_name = s.get("globalSettings.calibrationMode", str)
    if mode_name not in ("TwoVanishingPoints", "OneVanishingPoint"):
        raise s.damaged("globalSettings.calibrationMode", f"is {mode_name!r}, not one of fSpy's two modes")
    two = mode_name == "TwoVanishingPoints"
    notes = []
    problem = {"image_size": [W, H]}

    def px(p):
        return [p[0] * W, p[1] * H]

    first = s.segments("controlPointsStateBase.firstVanishingPoint")
    a1 = s.axis("calibrationSettingsBase.firstVanishingPointAxis")
    sets = [(a1, first)]
    pp_mode = s.get(f"calibrationSettings{'2VP' if two else '1VP'}.principalPointMode", str)
    if two:
        a2 = s.axis("calibrationSettingsBase.secondVanishingPointAxis")
        if a2[0] == a1[0]:
            raise CalibrationError(
                f"The fSpy project '{name}' assigns the {a1[0]} axis to both vanishing points; fSpy cannot "
                "solve it either, so give the second vanishing point another axis in fSpy and save again."
            )
        quad = s.get("calibrationSettings2VP.quadModeEnabled", bool, optional=True)
        if quad:
            # fSpy's quad mode: the second vanishing point's lines join the first lines' start points and
            # their end points (the other two sides of the quadrilateral).
            second = [[first[0][0], first[1][0]], [first[0][1], first[1][1]]]
            notes.append("fSpy's quad mode: the second set is the other two sides of the quadrilateral.")
        else:
            second = s.segments("controlPointsState2VP.secondVanishingPoint")
        sets.append((a2, second))
        if pp_mode == "FromThirdVanishingPoint":
            third_axis = _third_axis(a1, a2)
            sets.append((third_axis, s.segments("controlPointsState2VP.thirdVanishingPoint")))
        elif pp_mode not in ("Default", "Manual"):
            raise s.damaged("calibrationSettings2VP.principalPointMode", f"is {pp_mode!r}")
    elif pp_mode not in ("Default", "Manual"):
        raise s.damaged("calibrationSettings1VP.principalPointMode", f"is {pp_mode!r}")
    if pp_mode == "Manual":
        problem["principal_point"] = px(
            s.point(s.get("controlPointsStateBase.principalPoint"), "principal point")
        )

    lines, vps = {}, {}
    for (letter, _sign), segments in sets:
        key = letter.lower()
        segs = [[px(p), px(q)] for p, q in segments]
        vp = _intersection(segs[0], segs[1])
        vps[key] = vp
        lines[key] = [_towards(seg, vp) for seg in segs]
    problem["lines"] = lines
    if two and pp_mode == "FromThirdVanishingPoint":
        centre = _orthocentre(*vps.values())
        if centre is None:
            notes.append(
                "fSpy's principal point from the third vanishing point could not be computed (two lines of a "
                "set are parallel in the image, or the vanishing points are collinear): the image centre is "
                "used."
            )
        else:
            problem["principal_point"] = list(centre)
            notes.append(
                "fSpy's principal point from the third vanishing point: the orthocentre of the three "
                "vanishing points is given as the principal point, and the third point's lines are the third "
                "set. With more lines (7 or more in all), Settings > Estimate Principal Point refines it."
            )
    problem["origin"] = px(s.point(s.get("controlPointsStateBase.origin"), "origin"))

    if not two:
        focal = _one_vp_focal(s, W, H, notes)
        if focal is not None:
            problem["focal_px"] = focal
        notes.append(
            "fSpy's horizon (one-vanishing-point mode) has no counterpart in the marks and was left out: "
            "add a second set of lines (for example along the horizon) to solve."
        )
    wanted = {letter.lower(): (letter, sign) for (letter, sign), _ in sets}
    problem["axes"] = {key: ("-" if sign < 0 else "+") + letter for key, (letter, sign) in wanted.items()}
    if two:
        _match_fspy_signs(problem, wanted, vps, notes, solve)

    ref_axis = s.get("calibrationSettingsBase.referenceDistanceAxis", str, optional=True)
    if ref_axis is not None:
        distance = s.get("calibrationSettingsBase.referenceDistance", float)
        unit = s.get("calibrationSettingsBase.referenceDistanceUnit", str, optional=True) or "No unit"
        if ref_axis not in ("xPositive", "yPositive", "zPositive"):
            raise s.damaged("calibrationSettingsBase.referenceDistanceAxis", f"is {ref_axis!r}")
        said = f"{_number(distance)} {unit.lower()} along {ref_axis[0].upper()}"
        scale = None
        if two and distance > 0:
            scale = _reference_scale(
                s, problem, ref_axis[0].upper(), distance * _UNITS.get(unit, 1.0), W, H, solve
            )
        if scale is None:
            notes.append(
                f"fSpy's reference distance ({said}) was left out: it needs marks that solve (two vanishing "
                "points); set Origin and Scale for an absolute camera position."
            )
        else:
            problem.pop("origin", None)
            problem["scale"] = scale
            notes.append(
                f"fSpy's reference distance ({said}, measured above a point of the plane across that axis) "
                f"became the scale: the point {_number(scale['distance'])}{' m' if unit in _UNITS else ''} "
                "from the origin along the first set's axis, where fSpy's camera sees it. It is derived from "
                "fSpy's solution, not from the photo: move it onto a feature of known distance when you have "
                "one."
            )
    camera = _stored_camera(s, W, H, notes)
    return FspyImport(problem=problem, mode="two_vp" if two else "one_vp", notes=notes, fspy_camera=camera)


def _checked_size(image_size):
    try:
        W, H = (int(v) for v in image_size)
    except (TypeError, ValueError, OverflowError):
        raise CalibrationError("The image size must be two whole numbers of pixels.") from None
    if W <= 0 or H <= 0 or W > 1_000_000 or H > 1_000_000:
        raise CalibrationError(f"The image of the fSpy project is {W} x {H} pixels, which cannot be right.")
    return W, H


def _is_number(v):
    """A JSON number (not a bool) that is finite as a float; an integer too large for a float is not."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(float(v))
    except OverflowError:
        return False


def _number(v):
    return "?" if v is None else f"{v:g}"


def _third_axis(a1, a2):
    """fSpy's third axis: the cross product of the first two signed axis vectors (a right-handed frame)."""
    u = [a1[1] * c for c in _UNIT_VECTORS[a1[0]]]
    v = [a2[1] * c for c in _UNIT_VECTORS[a2[0]]]
    w = (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])
    k = next(i for i in range(3) if w[i] != 0)
    return "XYZ"[k], 1 if w[k] > 0 else -1


def _intersection(seg_a, seg_b):
    """The intersection of the lines through two segments, in pixels, or None when they are parallel."""
    (x1, y1), (x2, y2) = seg_a
    (x3, y3), (x4, y4) = seg_b
    l1 = (y1 - y2, x2 - x1, x1 * y2 - x2 * y1)
    l2 = (y3 - y4, x4 - x3, x3 * y4 - x4 * y3)
    w = l1[0] * l2[1] - l1[1] * l2[0]
    u = l1[1] * l2[2] - l1[2] * l2[1]
    v = l1[2] * l2[0] - l1[0] * l2[2]
    scale = math.hypot(l1[0], l1[1]) * math.hypot(l2[0], l2[1])
    if scale == 0.0 or abs(w) <= 1e-12 * scale:
        return None
    return (u / w, v / w)


def _orthocentre(a, b, c):
    """The orthocentre of the triangle of three vanishing points (pixels), or None when one is missing or
    they are collinear. The pixel frame is a similarity of fSpy's image plane, so this is fSpy's point."""
    if a is None or b is None or c is None:
        return None
    # (h - a) . (b - c) = 0 and (h - b) . (a - c) = 0
    m11, m12, r1 = b[0] - c[0], b[1] - c[1], a[0] * (b[0] - c[0]) + a[1] * (b[1] - c[1])
    m21, m22, r2 = a[0] - c[0], a[1] - c[1], b[0] * (a[0] - c[0]) + b[1] * (a[1] - c[1])
    det = m11 * m22 - m12 * m21
    if abs(det) <= 1e-12 * math.hypot(m11, m12) * math.hypot(m21, m22) or det == 0.0:
        return None
    return ((r1 * m22 - r2 * m12) / det, (m11 * r2 - m21 * r1) / det)


def _towards(seg, vp):
    """[x1, y1, x2, y2] drawn towards the vanishing point: a scene line's image approaches its vanishing
    point from one side, so its far end is the one nearer the point (as seen from the segment's middle)."""
    (x1, y1), (x2, y2) = seg
    if vp is not None:
        mx, my = (x1 + x2) / 2.0, (y1 + y2) / 2.0
        if (x2 - x1) * (vp[0] - mx) + (y2 - y1) * (vp[1] - my) < 0:
            x1, y1, x2, y2 = x2, y2, x1, y1
    return [x1, y1, x2, y2]


def _one_vp_focal(s, W, H, notes):
    """focal_px from fSpy's focal length (mm) and sensor (mm): fSpy's relative focal length is
    2 F / (sensor width) for a wide sensor and 2 F / (sensor height) otherwise, in image-plane units, so
    f_px = f_rel * max(W, H) / 2."""
    F = s.get("calibrationSettings1VP.absoluteFocalLength", float)
    camera = s.get("calibrationSettingsBase.cameraData")
    preset = camera.get("presetId")
    data = camera.get("presetData")
    if preset and isinstance(data, dict):
        sw = s.get("calibrationSettingsBase.cameraData.presetData.sensorWidth", float)
        sh = s.get("calibrationSettingsBase.cameraData.presetData.sensorHeight", float)
        source = f"the sensor of fSpy's camera preset '{preset}'"
    elif preset:
        notes.append(
            f"fSpy's camera preset '{preset}' is named without its sensor size in this file, so the focal "
            f"length ({F:g} mm) was not converted to pixels: enter it under Settings > Known Focal Length."
        )
        return None
    else:
        sw = s.get("calibrationSettingsBase.cameraData.customSensorWidth", float)
        sh = s.get("calibrationSettingsBase.cameraData.customSensorHeight", float)
        source = "fSpy's custom sensor"
    if F <= 0 or sw <= 0 or sh <= 0:
        raise s.damaged("calibrationSettings1VP", "has a focal length or sensor size that is not positive")
    rel = 2.0 * F / (sw if sw / sh > 1.0 else sh)
    f_px = rel * max(W, H) / 2.0
    notes.append(
        f"The focal length is fSpy's {F:g} mm on {source} ({sw:g} x {sh:g} mm): {f_px:.6g} px, given as "
        "known."
    )
    if abs(sw / sh - W / H) > 0.01 and abs(sw / sh - H / W) > 0.01:
        notes.append(
            "The photo's proportions differ from the sensor's, as fSpy warns too; check the focal length."
        )
    return f_px


def _match_fspy_signs(problem, wanted, vps, notes, solve):
    """Flip the ``axes`` signs so that the solved axes point as fSpy's: fSpy's +A of its first and second
    vanishing points v is sign * (v - c, f) (the viewing direction of the point, in front of the camera), c
    the principal point, and its third axis is their cross product (a right-handed frame).

    The core decides default signs by its own rules (docs/problem-schema.md "Axis signs") and applies the
    ``axes`` signs on top, so one solve with unsigned axes tells which sets to reverse."""
    if solve is None:
        from ..nvector import solve_problem as solve
    trial = dict(problem)
    trial["axes"] = {key: "+" + letter for key, (letter, _) in wanted.items()}
    try:
        result = solve(trial)
    except CalibrationError:
        notes.append("The marks do not solve yet, so the axis signs follow fSpy's assignment unchecked.")
        return
    f = float(result["focal_px"])
    cx, cy = (float(v) for v in result["principal_point"])
    axes_camera = result["axes_camera"]
    keys = list(wanted)
    directions = []
    for key in keys[:2]:
        vp = vps[key]
        if vp is None:  # parallel lines: fSpy cannot solve this either
            notes.append(
                "A set's lines are parallel in the image, so the axis signs follow fSpy's unchecked."
            )
            return
        directions.append((vp[0] - cx, vp[1] - cy, f))
    if len(keys) == 3:
        # fSpy's third axis is the cross product of the first two (not the viewing direction of the third
        # vanishing point, which may lie behind the camera)
        (a1, a2, a3), (b1, b2, b3) = directions
        directions.append((a2 * b3 - a3 * b2, a3 * b1 - a1 * b3, a1 * b2 - a2 * b1))
    signs = {}
    for key, d in zip(keys, directions, strict=True):
        letter, sign = wanted[key]
        e = axes_camera["XYZ".index(letter)]
        signs[key] = 1 if sign * sum(a * b for a, b in zip(e, d, strict=True)) >= 0 else -1
    problem["axes"] = {key: ("-" if signs[key] < 0 else "+") + letter for key, (letter, _) in wanted.items()}


# fSpy's reference distance units in metres (Blender's scene unit); "No unit" stays as it is.
_UNITS = {
    "Millimeters": 0.001,
    "Centimeters": 0.01,
    "Meters": 1.0,
    "Kilometers": 1000.0,
    "Inches": 0.0254,
    "Feet": 0.3048,
    "Miles": 1609.344,
    "Yards": 0.9144,  # fSpy renamed its old yards to feet x 3 when loading; the length is the same
}


def _reference_scale(s, problem, axis, distance, W, H, solve):
    """fSpy's reference distance as the problem's ``scale`` ({"origin", "point", "distance"}), or None.

    fSpy's reference: a plane through the scene origin perpendicular to the axis w; the anchor's viewing ray
    meets it at Q; the two handles lie on the image line from the anchor towards the vanishing point of w
    (offsets in relative coordinates along the unit direction of that line), and their rays meet the scene
    line Q + t w at t1, t2; |t1 - t2| is the distance. With the camera at the origin, the scene origin at
    depth 1 along its ray and the solved axes (fSpy's), that fixes the scale k = distance / |t1 - t2|. The
    scale point is then the scene point at c along the first set's axis (towards its vanishing point in
    front; the first in x, y, z order, which lies in the plane Eq. (9) uses), chosen to lie a quarter of
    the long image side from the origin in the image; its distance is k c. Eq. (9) on these marks gives
    fSpy's camera distance again.
    """
    if solve is None:
        from ..nvector import solve_problem as solve
    try:
        result = solve(problem)
        anchor = s.point(s.get("controlPointsStateBase.referenceDistanceAnchor"), "referenceDistanceAnchor")
    except CalibrationError:
        return None
    offsets = s.get("controlPointsStateBase.referenceDistanceHandleOffsets", list)
    if len(offsets) != 2 or not all(_is_number(v) for v in offsets):
        raise s.damaged("controlPointsStateBase.referenceDistanceHandleOffsets", "is not two numbers")
    f = float(result["focal_px"])
    cx, cy = (float(v) for v in result["principal_point"])
    axes = {name: [float(v) for v in row] for name, row in zip("XYZ", result["axes_camera"], strict=True)}
    w = axes[axis]
    ox, oy = problem["origin"]

    def ray(px, py):
        return ((px - cx) / f, (py - cy) / f, 1.0)

    def dot(a, b):
        return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]

    origin = ray(ox, oy)  # the scene origin at depth 1
    if abs(w[2]) < 1e-12:
        return None  # the reference axis is parallel to the image: its vanishing point is at infinity
    vp = (cx + f * w[0] / w[2], cy + f * w[1] / w[2])
    ax, ay = anchor[0] * W, anchor[1] * H
    dx, dy = (vp[0] - ax) / W, (vp[1] - ay) / H
    norm = math.hypot(dx, dy)
    a = ray(ax, ay)
    if norm == 0.0 or abs(dot(a, w)) < 1e-12:
        return None
    lam = dot(origin, w) / dot(a, w)
    Q = tuple(lam * v for v in a)
    ts = []
    for off in offsets:
        hx, hy = (anchor[0] + off * dx / norm) * W, (anchor[1] + off * dy / norm) * H
        r = ray(hx, hy)
        # the point of Q + t w nearest the ray mu r (they meet for exact marks): minimise |Q + t w - mu r|
        rr, rw, ww = dot(r, r), dot(r, w), dot(w, w)
        qr, qw = dot(Q, r), dot(Q, w)
        den = rr * ww - rw * rw
        if den <= 1e-18 * rr * ww:
            return None
        ts.append((rw * qr - rr * qw) / den)
    d0 = abs(ts[0] - ts[1])
    if not d0 > 0.0 or not math.isfinite(d0):
        return None
    k = distance / d0
    # Eq. (9) takes the plane of the core's first two sets in x, y, z order; the first of them lies in it
    first = next(key for key in ("x", "y", "z") if key in problem["lines"])
    u = axes[first.upper()]
    if u[2] < 0:
        u = [-v for v in u]
    # |P(c) - O| = c G / (z0 + c uz), z0 = 1 (the image moves from O towards the vanishing point of u)
    gx = f * (u[0] - origin[0] * u[2])
    gy = f * (u[1] - origin[1] * u[2])
    G = math.hypot(gx, gy)
    target = 0.25 * max(W, H)
    if u[2] > 0:
        target = min(target, 0.5 * G / u[2])
    if not G > 0.0:
        return None
    c = target / (G - target * u[2])
    X = [origin[i] + c * u[i] for i in range(3)]
    point = [cx + f * X[0] / X[2], cy + f * X[1] / X[2]]
    return {"origin": [ox, oy], "point": point, "distance": k * c}


def _stored_camera(s, W, H, notes):
    """fSpy's own result stored in the state (``cameraParameters``), converted to pixels, or None."""
    cp = s.get("cameraParameters", dict, optional=True)
    if cp is None:
        return None
    try:
        L = max(W, H) / 2.0
        rel = s.get("cameraParameters.relativeFocalLength", float)
        pp = s.point(s.get("cameraParameters.principalPoint"), "cameraParameters.principalPoint")
        rows = s.get("cameraParameters.cameraTransform.rows", list)
        matrix = [[float(v) for v in row] for row in rows]
        if (
            len(matrix) != 4
            or any(len(r) != 4 for r in matrix)
            or not all(map(math.isfinite, sum(matrix, [])))
        ):
            raise s.damaged("cameraParameters.cameraTransform", "is not a 4 x 4 matrix")
        vps = [
            s.point(v, f"cameraParameters.vanishingPoints[{i}]") for i, v in enumerate(cp["vanishingPoints"])
        ]
        axes = [_AXES[a] for a in cp["vanishingPointAxes"]]
        size = [int(cp["imageWidth"]), int(cp["imageHeight"])]
    except (CalibrationError, KeyError, TypeError, ValueError, OverflowError):
        notes.append("fSpy's stored camera in this project is incomplete and was not read.")
        return None
    if size != [W, H]:
        notes.append(
            f"fSpy solved this project for a {size[0]} x {size[1]} image, but its image is {W} x {H} pixels."
        )
    return {
        "focal_px": rel * L,
        "principal_point": [W / 2.0 + pp[0] * L, H / 2.0 - pp[1] * L],
        "camera_matrix_world": matrix,
        "vanishing_points_px": [[W / 2.0 + x * L, H / 2.0 - y * L] for x, y in vps],
        "vanishing_point_axes": [("-" if sign < 0 else "+") + letter for letter, sign in axes],
        "image_size": size,
    }


# --- the front door -----------------------------------------------------------------------------------------


def import_fspy(path, image_size=None):
    """Read a .fspy file and convert it; returns (FspyProject, FspyImport). ``image_size`` (W, H) overrides
    the size read from the image header (Blender passes the size of the image it decoded). Raises
    CalibrationError."""
    project = read_fspy_file(path)
    name = os.path.basename(path) or path
    size = image_size if image_size is not None else project.image_size
    if size is None:
        raise CalibrationError(
            f"The image inside '{name}' is not PNG, JPEG, WebP or BMP (or its header is damaged), so its "
            "size is unknown; open the project in fSpy, load the photo as PNG or JPEG and save again."
        )
    imported = problem_from_fspy(project.state, size, name)
    imported.notes[:0] = list(project.notes)
    return project, imported


def write_import(path, output):
    """``python -m kanatani_addon import-fspy FILE.fspy -o PROBLEM.json``: write the problem and, next to it,
    the embedded image (PROBLEM.png, .jpg, ...; the problem's "image" names it, relative to the problem).
    Returns the report printed on stdout: {"problem", "image" (paths), "mode", "notes", "fspy_camera"}.
    Raises CalibrationError."""
    project, imported = import_fspy(path)
    out = os.path.abspath(output)
    if os.path.isdir(out):
        raise CalibrationError(f"'{output}' is a folder; give the path of the problem file to write (-o).")
    stem = out[:-5] if out.lower().endswith(".json") else out
    image_path = stem + project.image_extension
    problem = dict(imported.problem)
    problem["image"] = os.path.basename(image_path)
    text = json.dumps(problem, indent=1, allow_nan=False) + "\n"
    try:
        with open(image_path, "wb") as fh:
            fh.write(project.image_bytes)
        with open(out, "w", encoding="utf-8") as fh:
            fh.write(text)
    except OSError as err:
        raise CalibrationError(f"Could not write '{err.filename or out}': {err.strerror or err}.") from None
    return {
        "problem": out,
        "image": image_path,
        "mode": imported.mode,
        "notes": imported.notes,
        "fspy_camera": imported.fspy_camera,
    }
