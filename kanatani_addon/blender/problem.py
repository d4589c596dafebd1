# SPDX-License-Identifier: GPL-3.0-or-later
"""Marks on an Image <-> the problem JSON of docs/problem-schema.md, and the stored result.

Pure conversion, no geometry: the nvector core does all of the mathematics. Pixels are in the project
convention (top-left origin, x right, y down) both in the properties and in the JSON, so coordinates are
copied as they are. Blender stores them as 32-bit floats; the JSON gets the shortest decimal that gives back
the same 32-bit number (:func:`stored_floats`), so a value imported as 416.8956 is exported, and solved, as
416.8956 rather than as 416.89559936523438.

A line is [x1, y1, x2, y2], or {"edge_points": [[x, y], ...], "endpoints": [x1, y1, x2, y2]} when the mark
carries edge points (properties.set_edge_points): nothing of an imported edge-point line is lost.

Every input that cannot be used raises :class:`CalibrationError` with a sentence for the user; an import
validates the whole file before it writes anything, so a bad file changes nothing.
"""

import hashlib
import json
import math

import numpy as np

from ..nvector.errors import CalibrationError
from ..nvector.problem.validate import (
    MAX_MAGNITUDE,
    result_problem,
    strict_number,
    strict_scale,
    validate_problem,
    validate_settings,
)
from ..nvector.problem.validate import lens_coefficients as core_lens_coefficients
from ..ui.tool import GRID_POINT_COUNT
from .edge_marks import MIN_EDGE_POINTS, line_edge_points, set_edge_points
from .live import once_per_change

AXES = ("X", "Y", "Z")


def image_size(image):
    """(W, H) of an image in pixels; raises CalibrationError when it has no pixels."""
    width, height = (int(v) for v in image.size)
    if width <= 0 or height <= 0:
        raise CalibrationError(
            f"The image '{image.name}' has no pixels (its file could not be loaded); "
            "check its file path in the Image Editor, or reload it."
        )
    return width, height


# Blender keeps the marks in 32-bit float properties: a value outside their normal range would be stored
# as infinity, 0 or a denormal, not as the value the file says.
_F32_MAX = float(np.finfo(np.float32).max)
_F32_TINY = float(np.finfo(np.float32).tiny)


def _storable(number, what):
    """``number`` (a float from strict_number) if a 32-bit float property holds it to float precision."""
    if number != 0.0 and not _F32_TINY <= abs(number) <= _F32_MAX:
        raise CalibrationError(
            f"{_subject(what)} ({number:g}) cannot be stored in Blender's 32-bit float properties; give a "
            "value between 1e-38 and 1e38 in magnitude (or 0)."
        )
    return number


def _subject(what):
    return what if what[:1].isupper() else f"The value of {what}"


def _number(value, what):
    """A finite number by the core's strict parser (no true/false, no text), storable in a property."""
    return _storable(strict_number(value, what), what)


def _finite_pair(value, what):
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise CalibrationError(f"{_subject(what)} must be a pair of numbers [x, y].")
    return [_number(value[0], what), _number(value[1], what)]


def _positive(value, what):
    number = _number(value, what)
    if number <= 0.0:
        raise CalibrationError(f"{_subject(what)} must be a positive number, not {value!r}.")
    return number


def stored_floats(values):
    """A list of Python floats for values held as 32-bit floats: the shortest decimal of each that rounds
    to the same 32-bit number (numpy's float32 repr), so that export, import and solving agree exactly."""
    return np.asarray(values, dtype=np.float32).astype(str).astype(float).tolist()


def stored_float(value):
    return stored_floats([value])[0]


def problem_line(line, digest=False):
    """The LINE of the problem JSON for a line mark: {"edge_points", "endpoints"} for an edge-point line,
    else [x1, y1, x2, y2]; an excluded line (``line.exclude``) is an object with "exclude": true (an
    endpoint line then {"endpoints", "exclude"}). With ``digest`` the edge points are given by a digest of
    their stored values (for :func:`marks_digest`: thousands of snapped points are hashed much faster than
    they are written out)."""
    segment = stored_floats([line.p1[0], line.p1[1], line.p2[0], line.p2[1]])
    points = line_edge_points(line)
    excluded = bool(getattr(line, "exclude", False))
    if points is None:
        return {"endpoints": segment, "exclude": True} if excluded else segment
    if digest:
        entry = {"edge_points_sha1": hashlib.sha1(points.tobytes()).hexdigest(), "endpoints": segment}
    else:
        entry = {"edge_points": stored_floats(points), "endpoints": segment}
    if excluded:
        entry["exclude"] = True
    return entry


def _set_label(line_set):
    return f"'{line_set.name}' ({'-' if line_set.negate else '+'}{line_set.axis})"


def problem_from_settings(settings, size, strict=True, digest=False):
    """The problem dict (docs/problem-schema.md) of the marks in ``settings`` on an image of ``size`` (W, H).

    With ``strict`` the marks must be complete enough to solve: in line-set mode at least two sets of at
    least two lines, each on its own axis; in grid mode all nine points. Raises CalibrationError otherwise.
    Without ``strict`` incomplete marks are converted as far as they go (used to compare marks, never to
    solve). Line sets are keyed by their scene axis ("x", "y", "z"); "axes" gives the sign of each.
    ``digest``: edge points as a digest only (see :func:`problem_line`), for comparing marks.
    """
    width, height = size
    problem = {"image_size": [int(width), int(height)]}
    if settings.use_principal_point:
        problem["principal_point"] = stored_floats(settings.principal_point)

    if settings.mode == "GRID":
        points = list(settings.grid_points)
        missing = [f"P{i + 1}" for i in range(GRID_POINT_COUNT) if i >= len(points) or not points[i].is_set]
        if missing and strict:
            raise CalibrationError(
                f"Grid point{'s' if len(missing) > 1 else ''} {', '.join(missing)} "
                f"{'are' if len(missing) > 1 else 'is'} not marked yet; click all nine board points "
                "P1..P9 in order (P9 is the centre)."
            )
        problem["grid"] = {
            "points": [stored_floats(p.co) if p.is_set else None for p in points[:GRID_POINT_COUNT]],
            "square_size": stored_float(settings.square_size),
        }
    else:
        lines = {}
        axes = {}
        used = {}
        for line_set in settings.line_sets:
            if len(line_set.lines) == 0:
                continue  # an empty set is a set the user has not started; it does not count
            if strict and len(line_set.lines) < 2:
                raise CalibrationError(
                    f"The line set {_set_label(line_set)} has only one line; mark at least two lines per set "
                    "(or remove the set)."
                )
            if line_set.axis in used:
                if strict:
                    raise CalibrationError(
                        f"The line sets {_set_label(used[line_set.axis])} and {_set_label(line_set)} are "
                        f"both along the {line_set.axis} axis; give each set its own axis (X, Y or Z)."
                    )
                continue
            used[line_set.axis] = line_set
            entries = []
            for index, line in enumerate(line_set.lines):
                entry = problem_line(line, digest)
                # an edge-point line is checked by the core: its endpoints are only for display
                segment = entry if isinstance(entry, list) else entry.get("endpoints")
                if (
                    strict
                    and (
                        isinstance(entry, list)
                        or "edge_points" not in entry
                        and "edge_points_sha1" not in entry
                    )
                    and math.hypot(segment[2] - segment[0], segment[3] - segment[1]) < 1e-6
                ):
                    raise CalibrationError(
                        f"Line {index + 1} of the set {_set_label(line_set)} has both endpoints at the same "
                        "place; drag one endpoint away or delete the line."
                    )
                entries.append(entry)
            key = line_set.axis.lower()
            lines[key] = entries
            axes[key] = ("-" if line_set.negate else "+") + line_set.axis
        if strict and len(lines) < 2:
            have = len(lines)
            raise CalibrationError(
                f"{'No line set has' if have == 0 else 'Only one line set has'} enough lines; mark at least "
                "two lines in each of two sets along perpendicular scene directions (for example X and Y)."
            )
        problem["lines"] = lines
        problem["axes"] = axes

        if settings.reference == "SCALE":
            if strict and not (settings.reference_origin_is_set and settings.reference_point_is_set):
                raise CalibrationError(
                    "The scale reference needs both the origin and the second point marked; mark them, or "
                    "set Reference to None."
                )
            problem["scale"] = {
                "origin": stored_floats(settings.reference_origin),
                "point": stored_floats(settings.reference_point),
                "distance": stored_float(settings.reference_distance),
            }
        elif settings.reference == "ORIGIN":
            if strict and not settings.reference_origin_is_set:
                raise CalibrationError(
                    "The reference origin is not marked; mark it, or set Reference to None."
                )
            problem["origin"] = stored_floats(settings.reference_origin)
        if settings.estimate_principal_point:
            problem["estimate_principal_point"] = True

    if settings.line_noise_px > 0.0:
        problem["line_noise_px"] = stored_float(settings.line_noise_px)
    if settings.use_known_focal:
        problem["focal_px"] = stored_float(settings.focal_px)
    lens = lens_coefficients(settings)
    if lens is not None:
        problem["lens_distortion"] = dict(zip(("k1", "k2", "k3"), lens, strict=True))
    return problem


def check_exportable(problem):
    """Raise a CalibrationError sentence naming the first mark or setting of a problem (from
    :func:`problem_from_settings`) that holds NaN or infinity: the file would not be JSON the core reads."""

    def bad(values):
        # Blender clamps an infinity assigned to a property to the 32-bit maximum (3.4e38): as far from
        # usable as infinity, and refused by the core's parser too (MAX_MAGNITUDE).
        return any(v is not None and not abs(v) <= MAX_MAGNITUDE for v in values)

    def refuse(what):
        raise CalibrationError(
            f"{what} is not a finite number (NaN, infinity or beyond {MAX_MAGNITUDE:.0e}); fix or delete it "
            "before exporting the marks."
        )

    if bad(problem.get("principal_point") or ()):
        refuse("The principal point")
    for key, entries in (problem.get("lines") or {}).items():
        for index, entry in enumerate(entries):
            points = entry.get("edge_points", []) if isinstance(entry, dict) else []
            segment = entry.get("endpoints") if isinstance(entry, dict) else entry
            if bad(segment) or any(bad(p) for p in points):
                refuse(f"A coordinate of line {index + 1} of the {key.upper()} set")
    grid = problem.get("grid") or {}
    for index, point in enumerate(grid.get("points") or ()):
        if point is not None and bad(point):
            refuse(f"Grid point P{index + 1}")
    if bad([grid.get("square_size")]):
        refuse("The square size")
    scale = problem.get("scale") or {}
    for key, what in (("origin", "The reference origin"), ("point", "The reference point")):
        if bad(scale.get(key) or ()):
            refuse(what)
    if bad([scale.get("distance")]):
        refuse("The reference distance")
    if bad(problem.get("origin") or ()):
        refuse("The reference origin")
    for key, what in (("line_noise_px", "The line noise"), ("focal_px", "The known focal length")):
        if bad([problem.get(key)]):
            refuse(what)
    for key, value in (problem.get("lens_distortion") or {}).items():
        if bad([value]):
            refuse(f"The lens distortion coefficient {key}")


def lens_coefficients(settings):
    """(k1, k2, k3) of the image's known radial lens distortion as stored (:func:`stored_floats`), or None
    when all three are 0 (a pinhole photo)."""
    coefficients = stored_floats([settings.lens_k1, settings.lens_k2, settings.lens_k3])
    return tuple(coefficients) if any(coefficients) else None


def problem_from_image(image):
    """The problem dict (docs/problem-schema.md) of an image's marks; raises CalibrationError if unusable."""
    return problem_from_settings(image.kanatani, image_size(image), strict=True)


def problem_digest(problem):
    """A stable digest of a problem dict, to tell whether a stored result belongs to the current marks."""
    text = json.dumps(problem, sort_keys=True, separators=(",", ":"))
    return hashlib.sha1(text.encode("utf-8")).hexdigest()


def marks_digest(image):
    """Digest of the image's current marks and settings ("" when the image has no pixels). A result is
    stored with the digest of the marks it was solved from (:func:`result_is_current`)."""
    try:
        size = image_size(image)
    except CalibrationError:
        return ""
    return problem_digest(problem_from_settings(image.kanatani, size, strict=False, digest=True))


def solved_marks_digest(problem):
    """:func:`marks_digest` of the marks a strict problem (:func:`problem_from_image`) was built from,
    derived from the problem itself, so that a solve builds it once.

    For marks complete enough to solve, the strict and the non-strict conversion give the same problem; the
    digest form only replaces each line's edge points by the SHA-1 of their 32-bit values, which the
    stored floats of the problem give back exactly (:func:`stored_floats`).
    """
    lines = problem.get("lines")
    if not lines:
        return problem_digest(problem)
    hashed = {}
    for key, entries in lines.items():
        hashed[key] = [_digest_entry(entry) for entry in entries]
    return problem_digest(dict(problem, lines=hashed))


def _digest_entry(entry):
    """A LINE of a solved problem as :func:`problem_line` gives it with ``digest``."""
    if not isinstance(entry, dict) or "edge_points" not in entry:
        return entry
    out = {
        "edge_points_sha1": hashlib.sha1(
            np.asarray(entry["edge_points"], dtype=np.float32).tobytes()
        ).hexdigest(),
        "endpoints": entry["endpoints"],
    }
    if entry.get("exclude"):
        out["exclude"] = True
    return out


def cached_marks_digest(image):
    """:func:`marks_digest`, computed once per change of the marks (live.once_per_change) rather than at
    every redraw of the overlay and the panels."""
    return once_per_change(image, "marks_digest", lambda: marks_digest(image))


def stored_result(text):
    """A result dict from stored JSON text (result_json, fused_result_json), or None when the text is empty,
    not JSON, or not a well-formed result (nvector.problem.validate.result_problem): corrupted stored data is
    treated as absent, never drawn or applied."""
    if not text:
        return None
    try:
        result = json.loads(text)
    except (ValueError, RecursionError):
        return None
    return result if result_problem(result) is None else None


def result_from_image(image):
    """The last result stored on the image (a dict of docs/problem-schema.md), or None (also when the
    stored text is malformed)."""
    return stored_result(image.kanatani.result_json)


def result_is_current(image):
    """True when the stored result was solved from the image's current marks and settings."""
    settings = image.kanatani
    return bool(settings.result_json) and settings.result_digest == marks_digest(image)


def shown_result_is_current(image):
    """:func:`result_is_current` for drawing (overlay, panels): the marks' digest comes from
    :func:`cached_marks_digest`."""
    settings = image.kanatani
    return bool(settings.result_json) and settings.result_digest == cached_marks_digest(image)


# --- import -----------------------------------------------------------------------------------------------


def _parse_line(item, where):
    """A LINE of the schema as ("segment", [x1, y1, x2, y2]) or ("edges", points (K, 2), endpoints or None).

    An edge-point line with exactly two points becomes the two-point line through them, in the direction
    the core gives it (first to last point, turned to agree with "endpoints"): with a known noise level the
    core solves it exactly like that, and the core itself needs three points to estimate the noise.
    """
    if isinstance(item, dict):
        points = item.get("edge_points")
        endpoints = item.get("endpoints")
        if endpoints is not None:
            if not isinstance(endpoints, (list, tuple)) or len(endpoints) != 4:
                raise CalibrationError(f'{where}: "endpoints" must be [x1, y1, x2, y2].')
            endpoints = _finite_pair(endpoints[:2], f'{where}: "endpoints"') + _finite_pair(
                endpoints[2:], f'{where}: "endpoints"'
            )
        if points is None and endpoints is not None:
            return ("segment", endpoints)
        if not isinstance(points, (list, tuple)):
            raise CalibrationError(f'{where} must be [x1, y1, x2, y2] or an object with "edge_points".')
        pairs = [_finite_pair(p, f"{where}: an edge point") for p in points]
        if len(pairs) < 2:
            raise CalibrationError(
                f"{where} has {len(pairs)} edge point(s); an edge-point line needs at "
                f"least {MIN_EDGE_POINTS}."
            )
        if len(pairs) == 2:
            first, last = pairs
            if (
                endpoints is not None
                and (
                    (last[0] - first[0]) * (endpoints[2] - endpoints[0])
                    + (last[1] - first[1]) * (endpoints[3] - endpoints[1])
                )
                < 0
            ):
                first, last = last, first
            return ("two_points", first + last)
        if (
            max(
                max(p[0] for p in pairs) - min(p[0] for p in pairs),
                max(p[1] for p in pairs) - min(p[1] for p in pairs),
            )
            < 1e-6
        ):
            raise CalibrationError(
                f"{where}: the edge points all coincide; they must be spread along the edge."
            )
        return ("edges", pairs, endpoints)
    if not isinstance(item, (list, tuple)) or len(item) != 4:
        raise CalibrationError(f"{where} must be a list of four numbers [x1, y1, x2, y2].")
    return ("segment", _finite_pair(item[:2], where) + _finite_pair(item[2:], where))


def parse_problem_marks(problem, size):
    """Validate a problem dict as marks for an image of ``size`` (W, H); see :func:`_parse_problem_marks`.

    Messages about a field of the file get the prefix "In the marks file, " so that each is a sentence.
    """
    try:
        return _parse_problem_marks(problem, size)
    except CalibrationError as err:
        message = str(err)
        if message[:1] in "\"'[" or message[:1].islower():
            raise CalibrationError(f"In the marks file, {message}") from None
        raise


def _parse_problem_marks(problem, size):
    """Validate a problem dict as marks for an image of ``size`` (W, H); returns a plain dict of marks.

    The returned dict has "mode", "sets" (list of (axis, negate, [line, ...]) with each line a tuple from
    :func:`_parse_line`), "grid_points" (9 pairs or None), "square_size", "principal_point", "reference",
    "lens_distortion" ((k1, k2, k3) or None) ... ready for :func:`write_marks`. "two_point_edge_lines"
    counts edge-point lines of only two points, which become two-point lines.
    Raises CalibrationError for anything it cannot use.
    """
    if not isinstance(problem, dict):
        raise CalibrationError("The marks file must hold a JSON object (docs/problem-schema.md).")
    core = _check_image_size(problem, size)
    marks = {
        "mode": None,
        "sets": [],
        "grid_points": None,
        "square_size": None,
        "principal_point": None,
        "reference": "NONE",
        "origin": None,
        "point": None,
        "distance": None,
        "line_noise_px": 0.0,
        "focal_px": None,
        "estimate_principal_point": False,
        "lens_distortion": None,
        "two_point_edge_lines": 0,
    }
    _parse_settings(problem, marks)
    has_grid = problem.get("grid") is not None
    has_lines = problem.get("lines") is not None
    if has_grid and has_lines:
        raise CalibrationError('The marks file has both "lines" and "grid"; keep one of them.')
    if not has_grid and not has_lines:
        raise CalibrationError('The marks file has neither "lines" nor "grid"; there is nothing to import.')
    if has_grid:
        _parse_grid(problem["grid"], marks)
    else:
        _parse_line_sets(problem, marks)
        _parse_reference(problem, marks)
    if _complete(marks):
        # Marks complete enough to solve: every check of the core's parser too (extent, zero lengths,
        # duplicates, axes, scale), so that what is stored is what the solver accepts.
        validate_problem(core)
    return marks


def _complete(marks):
    """True when the parsed marks are what a solve needs and the file says them in the solver's own form
    (no null grid point, no set of one line, no edge-point line of two points)."""
    if marks["mode"] == "GRID":
        return all(p is not None for p in marks["grid_points"])
    sizes = [len(lines) for _, _, lines in marks["sets"] if lines]
    return len(sizes) >= 2 and min(sizes) >= 2 and not marks["two_point_edge_lines"]


def _check_image_size(problem, size):
    """The file's settings by the core's parser (image_size, principal point, noise, focal length, options,
    lens distortion; the image's own size when the file gives none), and its image_size against the
    image's."""
    width, height = size
    core = problem if "image_size" in problem else {**problem, "image_size": [int(width), int(height)]}
    w, h = validate_settings(core)
    if (w, h) != (int(width), int(height)):
        raise CalibrationError(
            f"The marks were made on a {w}x{h} image but this image is {width}x{height} pixels; "
            "open the image the marks belong to."
        )
    return core


def _parse_settings(problem, marks):
    """The principal point, noise level, known focal length and lens distortion of a marks file (already
    checked by the core's parser: here they are made storable)."""
    if "principal_point" in problem and problem["principal_point"] is not None:
        marks["principal_point"] = _finite_pair(problem["principal_point"], '"principal_point"')
    if problem.get("line_noise_px") is not None:
        marks["line_noise_px"] = _number(problem["line_noise_px"], '"line_noise_px"')
    if problem.get("focal_px") is not None:
        marks["focal_px"] = _positive(problem["focal_px"], '"focal_px"')
    lens = problem.get("lens_distortion")
    marks["lens_distortion"] = core_lens_coefficients(lens)
    if marks["lens_distortion"] is not None:
        marks["lens_distortion"] = tuple(
            _number(k, f"lens_distortion.{name}")
            for name, k in zip(("k1", "k2", "k3"), marks["lens_distortion"], strict=True)
        )
    marks["estimate_principal_point"] = problem.get("estimate_principal_point") is True


def _parse_grid(grid, marks):
    if (
        not isinstance(grid, dict)
        or not isinstance(grid.get("points"), list)
        or len(grid["points"]) != GRID_POINT_COUNT
    ):
        raise CalibrationError('"grid" must hold "points": a list of nine [x, y] pairs, P1..P9.')
    marks["mode"] = "GRID"
    marks["grid_points"] = [
        None if p is None else _finite_pair(p, f"Grid point P{i + 1}") for i, p in enumerate(grid["points"])
    ]
    if grid.get("square_size") is not None:
        square = strict_scale(grid["square_size"], "grid.square_size")
        marks["square_size"] = _storable(square, "grid.square_size")


def _set_axis(axes, key):
    """(axis, negate) of the line set under ``key`` ("x", "y", "z") from the file's "axes"."""
    spec = axes.get(key, "+" + key.upper())
    if not isinstance(spec, str):
        raise CalibrationError(f'"axes"."{key}" is {spec!r}; use one of "+X", "-X", "+Y", "-Y", "+Z", "-Z".')
    spec = spec.strip().upper()
    if spec in AXES:
        spec = "+" + spec
    if len(spec) != 2 or spec[0] not in "+-" or spec[1] not in AXES:
        raise CalibrationError(
            f'"axes"."{key}" is {axes.get(key)!r}; use one of "+X", "-X", "+Y", "-Y", "+Z", "-Z".'
        )
    return spec[1], spec[0] == "-"


def _parse_line_sets(problem, marks):
    lines = problem["lines"]
    if not isinstance(lines, dict) or not lines:
        raise CalibrationError('"lines" must be an object with line lists under "x", "y" and "z".')
    axes = problem.get("axes") or {}
    if not isinstance(axes, dict):
        raise CalibrationError('"axes" must be an object such as {"x": "+X", "y": "+Y"}.')
    marks["mode"] = "LINES"
    used = set()
    for key in ("x", "y", "z"):
        if key not in lines:
            continue
        items = lines[key]
        if not isinstance(items, list):
            raise CalibrationError(f'"lines"."{key}" must be a list of lines.')
        axis, negate = _set_axis(axes, key)
        if axis in used:
            raise CalibrationError(
                f'Two line sets are mapped to the {axis} axis in "axes"; give each its own.'
            )
        used.add(axis)
        parsed, excluded = [], []
        for index, item in enumerate(items):
            where = f'Line {index + 1} of set "{key}"'
            line = _parse_line(item, where)
            marks["two_point_edge_lines"] += int(line[0] == "two_points")
            parsed.append(line)
            flag = item.get("exclude", False) if isinstance(item, dict) else False
            if flag is not None and not isinstance(flag, bool):
                raise CalibrationError(f'{where}: "exclude" must be true or false.')
            excluded.append(bool(flag))
        marks["sets"].append((axis, negate, parsed))
        marks.setdefault("excluded", []).append(excluded)
    unknown = sorted(set(lines) - {"x", "y", "z"})
    if unknown:
        raise CalibrationError(f'Unknown line set {unknown[0]!r} in "lines"; use "x", "y" and "z".')


def _parse_reference(problem, marks):
    if problem.get("scale") is not None:
        scale = problem["scale"]
        if not isinstance(scale, dict):
            raise CalibrationError('"scale" must be an object with "origin", "point" and "distance".')
        marks["reference"] = "SCALE"
        marks["origin"] = _finite_pair(scale.get("origin"), '"scale"."origin"')
        marks["point"] = _finite_pair(scale.get("point"), '"scale"."point"')
        marks["distance"] = _storable(strict_scale(scale.get("distance"), "scale.distance"), "scale.distance")
    elif problem.get("origin") is not None:
        marks["reference"] = "ORIGIN"
        marks["origin"] = _finite_pair(problem["origin"], '"origin"')


# The marks' scalar settings and the properties that store them, with the file's names for the messages.
_LIMITED = (
    ("square_size", "square_size", "grid.square_size"),
    ("distance", "reference_distance", "scale.distance"),
    ("focal_px", "focal_px", "focal_px"),
    ("line_noise_px", "line_noise_px", "line_noise_px"),
)


def _check_property_limits(settings, marks):
    """Refuse, before anything is written, a value that a property's hard limits would clamp (Blender
    stores a clamped value without a word, so the imported marks would not be the file's)."""
    for key, prop_name, what in _LIMITED:
        value = marks.get(key)
        if value is None:
            continue
        prop = settings.bl_rna.properties[prop_name]
        if not prop.hard_min <= value <= prop.hard_max:
            raise CalibrationError(
                f"The {what} {value:g} is outside what this add-on can store ({prop.hard_min:g} to "
                f"{prop.hard_max:g}); the file was not imported."
            )


def write_marks(settings, marks):
    """Replace the marks and settings in ``settings`` by a dict from :func:`parse_problem_marks`.

    Settings the file does not mention keep their defaults (noise 0 = estimate, no known focal length,
    image centre as principal point, no lens distortion). The caller suspends live solving and solves once
    afterwards.
    """
    _check_property_limits(settings, marks)
    settings.line_sets.clear()
    settings.grid_points.clear()
    for _ in range(GRID_POINT_COUNT):
        settings.grid_points.add()
    settings.mode = marks["mode"]
    if marks["mode"] == "GRID":
        for point, co in zip(settings.grid_points, marks["grid_points"], strict=True):
            point.is_set = co is not None
            if co is not None:
                point.co = co
        # the schema default is 1 when the file gives no square size
        settings.square_size = marks["square_size"] if marks["square_size"] is not None else 1.0
    flags = marks.get("excluded") or [[] for _ in marks["sets"]]
    for (axis, negate, lines), excluded in zip(marks["sets"], flags, strict=True):
        line_set = settings.line_sets.add()
        line_set.name = f"{axis} lines"
        line_set.axis = axis
        line_set.negate = negate
        for index, parsed in enumerate(lines):
            line = line_set.lines.add()
            line.exclude = index < len(excluded) and excluded[index]
            if parsed[0] == "edges":
                set_edge_points(line, parsed[1], parsed[2])
            else:
                line.p1 = parsed[1][:2]
                line.p2 = parsed[1][2:]
    settings.active_set_index = 0
    settings.use_principal_point = marks["principal_point"] is not None
    if marks["principal_point"] is not None:
        settings.principal_point = marks["principal_point"]
    settings.reference = marks["reference"]
    settings.reference_origin_is_set = marks["origin"] is not None
    settings.reference_point_is_set = marks["point"] is not None
    if marks["origin"] is not None:
        settings.reference_origin = marks["origin"]
    if marks["point"] is not None:
        settings.reference_point = marks["point"]
    if marks["distance"] is not None:
        settings.reference_distance = marks["distance"]
    settings.line_noise_px = marks["line_noise_px"]
    settings.use_known_focal = marks["focal_px"] is not None
    if marks["focal_px"] is not None:
        settings.focal_px = marks["focal_px"]
    settings.estimate_principal_point = marks["estimate_principal_point"]
    lens = marks.get("lens_distortion") or (0.0, 0.0, 0.0)
    settings.lens_k1, settings.lens_k2, settings.lens_k3 = lens
