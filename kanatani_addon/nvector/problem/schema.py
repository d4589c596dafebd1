# SPDX-License-Identifier: GPL-3.0-or-later
"""The problem schema (docs/problem-schema.md): settings, line sets and axes, validated.

``_parse_settings`` reads image size, principal point, noise, focal length and options into _Settings;
``_parse_set`` one set of lines (endpoint segments [x1, y1, x2, y2] and edge-point objects, pixels with the
origin at the top-left corner) into a _LineSet of per-line centroids (N, 2), directions (N, 2), point counts,
second moments, noise eps and endpoints (N, 4); ``_check_duplicates`` refuses a line marked twice;
``_parse_axes`` maps sets to signed scene axes. Every error is a CalibrationError sentence. Problems of up
to _SMALL lines stay in plain Python lists (docs/design.md "Speed").
"""

import itertools
import math
import operator

import numpy as np

from ..errors import CalibrationError
from ..lines import centred_scatter, fit_line, segment_geometry

SET_NAMES = ("x", "y", "z")
AXIS_NAMES = ("X", "Y", "Z")
PLACEHOLDER_DISTANCE = 10.0
Z95 = 1.959963984540054
# Marks farther than this many image sizes from the image are rejected as implausible.
_FAR = 1000.0
_MIN_LENGTH_PX = 1e-6


# ----------------------------------------------------------------------------------------------------------
# Validation helpers


def _is_number(v):
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


# The largest magnitude any number of a problem or result may have: far beyond every real pixel coordinate,
# focal length or distance, and far enough from the float range (1.8e308) that the solver's products and
# squares cannot overflow. Huge integers (JSON allows hundreds of digits) are refused before float().
MAX_MAGNITUDE = 1e15


def _subject(what):
    return what if what[:1].isupper() else f"The value of {what}"


def _number(v, what, positive=False, nonnegative=False):
    """The one strict number parser of the schema: ``v`` as a finite float, or a CalibrationError sentence
    naming ``what``. Refuses bools (JSON true/false), strings (also "1.5"), None and containers, NaN and
    infinity, and magnitudes beyond MAX_MAGNITUDE (without converting a huge int to float first)."""
    t = type(v)
    if t is not float and t is not int and not _is_number(v):
        if isinstance(v, (bool, np.bool_)):
            raise CalibrationError(f"{_subject(what)} must be a number, not true or false.")
        if isinstance(v, str):
            raise CalibrationError(f"{_subject(what)} must be a number, not text (write it without quotes).")
        raise CalibrationError(f"{_subject(what)} must be a number.")
    if isinstance(v, (int, np.integer)) and abs(int(v)) > MAX_MAGNITUDE:
        raise CalibrationError(f"{_subject(what)} is too large (beyond {MAX_MAGNITUDE:.0e}); check it.")
    x = float(v)
    if x - x != 0.0:
        raise CalibrationError(f"{_subject(what)} must be a finite number.")
    if abs(x) > MAX_MAGNITUDE:
        raise CalibrationError(f"{_subject(what)} is too large (beyond {MAX_MAGNITUDE:.0e}); check it.")
    if positive and not x > 0:
        raise CalibrationError(f"{_subject(what)} must be a positive number.")
    if nonnegative and not x >= 0:
        raise CalibrationError(f"{_subject(what)} must not be negative.")
    return x


# Scene distances (scale.distance, grid.square_size) in scene units: beyond this range the camera position
# and its covariance (distance squared times pixel variances) leave the float range or underflow to 0.
_SCALE_RANGE = (1e-9, 1e9)
# A given marking noise below this (px) is no noise level a mark can have; its squares and products in the
# covariances underflow, which would then be blamed on the geometry.
_MIN_NOISE_PX = 1e-9
# The plausible focal lengths, as multiples of the image's larger side: a given focal_px outside is refused,
# an estimated one gets a warning (no real lens, so the marks are degenerate or wrongly assigned).
_FOCAL_RANGE = (1e-3, 1e4)


def _positive_scale(v, what):
    """A scene distance (scene units) within _SCALE_RANGE, or a CalibrationError sentence naming it."""
    x = _number(v, what, positive=True)
    lo, hi = _SCALE_RANGE
    if not lo <= x <= hi:
        raise CalibrationError(
            f"{_subject(what)} ({x:g}) is outside {lo:g} to {hi:g} scene units; give the distance in the "
            "scene's units (metres, say)."
        )
    return x


def _focal_plausible(f, size):
    """True when a focal length f (px) is plausible for an image whose larger side is ``size`` px."""
    return _FOCAL_RANGE[0] * size < f < _FOCAL_RANGE[1] * size


def _implausible_focal_warning(f, W, H):
    """The warning for an estimated focal length outside the plausible range (the rule for focal_px)."""
    lo, hi = (k * max(W, H) for k in _FOCAL_RANGE)
    return (
        f"The estimated focal length ({f:.3g} px) is implausible for a {W}x{H} image (a real lens gives "
        f"{lo:.3g} to {hi:.3g} px); the marks are probably degenerate: check that each set's lines are "
        "parallel in the scene and that the sets are perpendicular, and spread the lines across the image."
    )


def _point(v, what):
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise CalibrationError(f"{_subject(what)} must be a pair of pixel coordinates [x, y].")
    return np.array([_number(v[0], what), _number(v[1], what)])


def _bool(v, what):
    if not isinstance(v, (bool, np.bool_)):
        raise CalibrationError(f"{_subject(what)} must be true or false.")
    return bool(v)


class _Settings:
    """Parsed problem settings. ``pp`` is the principal point as an array (2,); ``cx``, ``cy`` the same as
    plain floats, kept in step whenever pp is set."""

    @property
    def pp(self):
        return self._pp

    @pp.setter
    def pp(self, value):
        self._pp = value
        self.cx = float(value[0])
        self.cy = float(value[1])


def _parse_settings(problem):
    s = _Settings()
    size = problem.get("image_size")
    if size is None:
        raise CalibrationError("The problem has no image_size; give the image width and height in pixels.")
    if not isinstance(size, (list, tuple)) or len(size) != 2:
        raise CalibrationError("The image_size must be [width, height] in pixels.")
    wh = []
    for v in size:
        x = _number(v, "image_size", positive=True)
        if x != round(x) or x > 1e6:
            raise CalibrationError(
                "The image_size must be two positive whole numbers of pixels (at most 1e6)."
            )
        wh.append(int(round(x)))
    s.W, s.H = wh
    s.size = float(max(wh))
    pp = problem.get("principal_point")
    if pp is None:
        s.pp = np.array([s.W / 2.0, s.H / 2.0])
        s.pp_source = "default"
    else:
        s.pp = _point(pp, "principal_point")
        s.pp_source = "given"
        _check_principal_point(s.pp, s)
    noise = problem.get("line_noise_px")
    s.noise = None
    if noise is not None:
        x = _number(noise, "line_noise_px", nonnegative=True)
        if 0 < x < _MIN_NOISE_PX:
            raise CalibrationError(
                f"The line_noise_px ({x:g}) is too small to be a marking noise (below {_MIN_NOISE_PX:g} px); "
                "give the RMS marking error in pixels, or 0 to estimate it from the marks."
            )
        # 0 means "estimate" (the Blender sidebar's convention).
        s.noise = x if x > 0 else None
        if s.noise is not None and s.noise > s.size:
            raise CalibrationError(
                "The line_noise_px is larger than the image; give the marking noise in pixels."
            )
    focal = problem.get("focal_px")
    s.focal = None
    if focal is not None:
        s.focal = _number(focal, "focal_px", positive=True)
        if not _focal_plausible(s.focal, s.size):
            raise CalibrationError(
                "The focal_px is implausible for this image size; give the focal length in pixels "
                "(focal length in mm times image width in pixels divided by sensor width in mm)."
            )
    epp = problem.get("estimate_principal_point", False)
    s.estimate_pp = False if epp is None else _bool(epp, "estimate_principal_point")
    options = problem.get("options") or {}
    if not isinstance(options, dict):
        raise CalibrationError('The options must be an object such as {"weighting": "optimal"}.')
    s.weighting = options.get("weighting", "optimal")
    if s.weighting not in ("optimal", "uniform"):
        raise CalibrationError('The options.weighting must be "optimal" or "uniform".')
    s.grid_correction = _bool(options.get("grid_correction", True), "options.grid_correction")
    s.joint = _bool(options.get("joint", True), "options.joint")
    s.noise_model = options.get("noise_model", "auto")
    if s.noise_model not in ("auto", "angular", "paper"):
        raise CalibrationError('The options.noise_model must be "auto" (the default), "angular" or "paper".')
    return s


def _check_principal_point(pp, s):
    if not (-0.5 * s.W <= pp[0] <= 1.5 * s.W and -0.5 * s.H <= pp[1] <= 1.5 * s.H):
        raise CalibrationError(
            f"The principal point ({pp[0]:.1f}, {pp[1]:.1f}) is far outside the {s.W}x{s.H} image; give it "
            "in pixels from the top-left corner, or leave it out to use the image centre."
        )


def _check_extent(arr, s, what):
    lim = _FAR * s.size
    if type(arr) is tuple and len(arr) == 2:
        far = abs(arr[0]) > lim or abs(arr[1]) > lim
    elif isinstance(arr, np.ndarray) and arr.size > 4:
        far = bool(np.any(np.abs(arr) > lim))
    else:
        far = any(abs(float(v)) > lim for v in np.ravel(arr))
    if far:
        raise CalibrationError(f"{what} lies implausibly far outside the image; check the coordinates.")


# ----------------------------------------------------------------------------------------------------------
# Line sets


class _LazyArray:
    """A per-line attribute of _LineSet held as a numpy array, a Python list, or both: a small problem solved
    in plain floats never needs the array, the vectorised code never needs the list. Assigning either
    replaces both."""

    def __set_name__(self, owner, name):
        self.name = name

    def __get__(self, obj, owner=None):
        if obj is None:
            return self
        arr = obj._arrays.get(self.name)
        if arr is None:
            arr = np.array(obj._lists[self.name], dtype=bool if self.name == "is_edge" else float)
            obj._arrays[self.name] = arr
        return arr

    def __set__(self, obj, value):
        if isinstance(value, list):
            obj._lists[self.name] = value
            obj._arrays.pop(self.name, None)
        else:
            obj._arrays[self.name] = value
            obj._lists.pop(self.name, None)


class _LineSet:
    """Lines of one set: 2-D geometry (pixels), independent of f and of the principal point. Per line:
    centroid (2), direction (2, unit), count K, second_moment S2, eps, ends (4), is_edge, angular (the
    angular variance of noise.py, radians^2 at the noise scale of eps; 0: Appendix A only), each as a numpy
    array (N, ...) or, through ``rows``, as a list."""

    centroid = _LazyArray()
    direction = _LazyArray()
    count = _LazyArray()
    second_moment = _LazyArray()
    eps = _LazyArray()
    ends = _LazyArray()
    is_edge = _LazyArray()
    angular = _LazyArray()

    def __init__(
        self, name, centroid, direction, count, second_moment, eps, ends, is_edge, n=None, has_edge=None
    ):
        values = {
            "centroid": centroid,
            "direction": direction,
            "count": count,
            "second_moment": second_moment,
            "eps": eps,
            "ends": ends,
            "is_edge": is_edge,
        }
        self._arrays = {k: v for k, v in values.items() if not isinstance(v, list)}
        self._lists = {k: v for k, v in values.items() if isinstance(v, list)}
        self.name = name
        self.count_lines = len(centroid) if n is None else n
        self.has_edge = bool(np.any(is_edge)) if has_edge is None else has_edge
        self._lists["angular"] = [0.0] * self.count_lines
        self.batches = {}
        self.rays = None
        self.rays_key = None

    def __len__(self):
        return self.count_lines

    @classmethod
    def from_lists(cls, name, lists, n):
        """A set of ``n`` endpoint lines from per-line Python lists (no numpy until asked for)."""
        self = cls.__new__(cls)
        self._arrays = {}
        self._lists = lists
        self.name = name
        self.count_lines = n
        self.has_edge = False
        self.batches = {}
        self.rays = None
        self.rays_key = None
        return self

    def first_end(self):
        """[x1, y1, x2, y2] of the first line."""
        ends = self._lists.get("ends")
        return ends[0] if ends is not None else self._arrays["ends"][0].tolist()

    def rows(self, key):
        """Per-line attribute ``key`` as a list (of row lists for the 2-D ones)."""
        out = self._lists.get(key)
        if out is None:
            out = self._lists[key] = self._arrays[key].tolist()
        return out


def _ordinal(i):
    return f"line {i + 1}"


def _parse_set(name, lines, s):
    label = f"the {name} set"
    if not isinstance(lines, (list, tuple)):
        raise CalibrationError(f"The lines of {label} must be a list of [x1, y1, x2, y2] segments.")
    N = len(lines)
    if N == 0:
        return None
    if N == 1:
        raise CalibrationError(
            f"The {name} set has only one line; mark at least two lines per set (or remove the set)."
        )
    if N <= _SMALL:
        if all(isinstance(line, (list, tuple)) and len(line) == 4 for line in lines):
            ls = _parse_endpoint_lines_small(name, lines, s, label)
            if ls is not None:
                return ls
        # A coordinate that is not a plain int or float: the line-by-line path says what is wrong (numpy
        # would silently take true as 1.0).
    else:
        arr = _endpoint_array(lines, N)
        if arr is not None:
            return _endpoint_array_set(name, arr, s, label)
    ls = _edge_point_array_set(name, lines, s)
    if ls is not None:
        return ls
    # float arrays of edge points are read as the lists they equal (the same checks and sentences)
    lines = [_listed(line) for line in lines]
    return _mixed_line_set(name, lines, s, label)


def _endpoint_array(lines, N):
    """The (N, 4) array of a set given as N endpoint segments of plain numbers, or None (the line-by-line
    path then reads the set and says what is wrong).

    numpy would silently read true as 1.0 and "1.5" or an edge-point object into a string or object array,
    so the rows must be lists or tuples of four numbers whose types are all in _ARRAY_NUMBER_TYPES. These
    checks are passes over the types at C level (no per-value Python calls); the coordinates are then read
    from one flat list, which numpy converts faster than the nested rows (np.fromiter for floats only,
    np.array otherwise: the values are those of np.array(lines), so the result is bit for bit that of the
    per-row array; measured 10.0M instructions for a set of 3000 lines, against 15.5M before and 9.4M for
    np.array(lines) alone).
    """
    row_types = set(map(type, lines))
    if not row_types <= _SEQ_TYPES:
        # (subclasses of list or tuple are rows too)
        if not all(isinstance(line, (list, tuple)) for line in lines):
            return None
    if set(map(len, lines)) != {4}:
        return None
    flat = list(itertools.chain.from_iterable(lines))
    types = set(map(type, flat))
    if not types <= _ARRAY_NUMBER_TYPES:
        return None
    if types <= _FLOAT_TYPES:
        # floats only (the usual case): converted one by one, exactly as np.array would, without its type
        # discovery (a quarter less work)
        return np.fromiter(flat, float, len(flat)).reshape(N, 4)
    try:
        arr = np.array(flat)
    except (ValueError, TypeError):
        return None
    if arr.dtype.kind not in "iuf":
        return None
    return arr.reshape(N, 4)


_POINT_KEYS = ("edge_points", "endpoints")


def _listed(line):
    """An edge-point line with its float arrays (edge_points, endpoints) as lists; other lines as given."""
    if not isinstance(line, dict) or not any(_float_points(line.get(k)) for k in _POINT_KEYS):
        return line
    return {k: v.tolist() if _float_points(v) else v for k, v in line.items()}


def _edge_point_array_set(name, lines, s):
    """A _LineSet of well-formed edge-point lines fitted all at once (the same fits as _edge_point_line
    line by line, which took most of the time of a detected problem's solve); None when any line is not a
    plain, valid edge-point object (the line-by-line path then says what is wrong)."""
    min_points = 2 if s.noise is not None else 3
    arrays = _float64_lines(lines, min_points)
    if arrays is not None:
        pts, ends = arrays
        return _fit_edge_point_arrays(name, pts, ends, s)
    pts, ends = [], []
    ndarray = np.ndarray
    for line in lines:
        if not isinstance(line, dict):
            return None
        P = line.get("edge_points")
        e = line.get("endpoints")
        # (_float_points written out: this loop runs for every line of every solve of a detection)
        if (
            isinstance(P, ndarray)
            and P.dtype.kind == "f"
            and (e is None or (isinstance(e, ndarray) and e.dtype.kind == "f" and e.shape == (4,)))
        ):
            # numpy floats from a Python caller (line_sets.py's internal solves): the same numbers the
            # list path reads, without the per-point type checks (no bool or string can hide in them)
            P = np.asarray(P, dtype=float)
            e = None if e is None else np.asarray(e, dtype=float)
            if P.ndim != 2 or P.shape[1] != 2 or P.shape[0] < min_points:
                return None
            pts.append(P)
            ends.append(e)
            continue
        if not isinstance(P, (list, tuple)) or (
            e is not None and not (isinstance(e, (list, tuple)) and len(e) == 4)
        ):
            return None
        # plain numbers only (numpy would read a string or a bool as a number)
        if not all(
            type(p) in _SEQ and len(p) == 2 and type(p[0]) in _PLAIN and type(p[1]) in _PLAIN for p in P
        ):
            return None
        if e is not None and not all(type(v) in _PLAIN for v in e):
            return None
        try:
            P = np.array(P, dtype=float)
            e = None if e is None else np.array(e, dtype=float)
        except OverflowError:
            return None  # an integer beyond the float range: the line-by-line path names it
        if len(P) < (2 if s.noise is not None else 3):
            return None
        pts.append(P)
        ends.append(e)
    return _fit_edge_point_arrays(name, pts, ends, s)


def _float64_lines(lines, min_points):
    """(edge points, endpoints) of a set whose lines are all dicts with float64 arrays, edge_points
    (K, 2) with K >= min_points and endpoints (4,) (a detected problem), read with C-level passes over the
    lines; None for anything else (the line-by-line checks of _edge_point_array_set then read the set).
    The arrays are the ones _edge_point_array_set's loop takes from such lines (np.asarray of a float64
    array is the array)."""
    if set(map(type, lines)) != _DICT:
        return None
    pts = list(map(dict.get, lines, itertools.repeat("edge_points")))
    ends = list(map(dict.get, lines, itertools.repeat("endpoints")))
    f64 = _F64
    if set(map(type, pts)) != _NDARRAY or set(map(_dtype, pts)) != f64:
        return None
    if set(map(type, ends)) != _NDARRAY or set(map(_dtype, ends)) != f64 or set(map(_shape, ends)) != _END:
        return None
    shapes = set(map(_shape, pts))
    if any(len(sh) != 2 or sh[1] != 2 or sh[0] < min_points for sh in shapes):
        return None
    return pts, ends


_DICT = {dict}
_NDARRAY = {np.ndarray}
_F64 = {np.dtype(float)}
_END = {(4,)}
_dtype = operator.attrgetter("dtype")
_shape = operator.attrgetter("shape")


def _fit_edge_point_arrays(name, pts, ends, s):
    """The fits of _edge_point_array_set from the lines' edge points pts [(K, 2) float arrays] and
    endpoints ends [(4,) float arrays or None] as a _LineSet; None when a line's points do not spread along
    it (or a coordinate is not finite or far outside)."""
    fits = _edge_point_fits(pts, ends, s)
    return None if fits is None else _LineSet(name, *fits, np.ones(len(pts), dtype=bool))


def _edge_point_sets_at_once(lines, s):
    """{name: _LineSet} of every set of ``lines`` ({set name: lines or None}) when each is a list of two or
    more edge-point lines with float64 arrays (_float64_lines: a detected problem), fitted in one pass over
    all their lines; None otherwise, or when any line does not fit, and the sets are then parsed one by one
    (_parse_set, which says what is wrong). Each line's fit is computed on its own points only (per-line
    reductions, elementwise functions), so it is the one _parse_set gives, at a third of numpy's calls."""
    min_points = 2 if s.noise is not None else 3
    names, pts, ends = [], [], []
    for name in SET_NAMES:
        v = lines.get(name)
        if v is None:
            continue
        if not isinstance(v, (list, tuple)) or len(v) < 2:
            return None
        arrays = _float64_lines(v, min_points)
        if arrays is None:
            return None
        names.append((name, len(v)))
        pts += arrays[0]
        ends += arrays[1]
    if len(names) < 2:
        return None
    fits = _edge_point_fits(pts, ends, s)
    if fits is None:
        return None
    out, start = {}, 0
    for name, n in names:
        part = [x[start : start + n] for x in fits]
        out[name] = _LineSet(name, *part, np.ones(n, dtype=bool))
        start += n
    return out


def _edge_point_fits(pts, ends, s):
    """(centroid (N, 2), direction (N, 2), count (N,) float, second moment (N,), eps (N,), fitted endpoints
    (N, 4)) of edge-point lines (see _fit_edge_point_arrays), or None."""
    counts = np.array([len(P) for P in pts])
    Q = np.concatenate(pts)
    if Q.dtype.kind != "f" or not np.isfinite(Q).all() or (np.abs(Q) > _FAR * s.size).any():
        return None
    # the given endpoints in one array (a set of a detected problem has dozens of lines: one check, not
    # one per line); below, sums and extremes of two values are written out elementwise, the same values
    # as numpy's reductions over an axis of two, which cost several times more
    given = [i for i, e in enumerate(ends) if e is not None]
    # (rows of four floats each: concatenated, the same array as np.array of the list, without its
    # discovery of the nesting)
    if given and all(isinstance(e, np.ndarray) for e in ends):
        E = np.concatenate(ends).reshape(-1, 4)
    else:
        E = np.array([ends[i] for i in given], dtype=float).reshape(-1, 4)
    if not np.isfinite(E).all():
        return None
    starts, cen, q, sxx, syy, sxy = centred_scatter(Q, counts)
    # the major axis of each 2 x 2 scatter matrix (lines.fit_line takes it from eigh), pointing from the
    # first towards the last point as fit_line does
    ang = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    t = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    last = Q[starts + counts - 1] - Q[starts]
    t[last[:, 0] * t[:, 0] + last[:, 1] * t[:, 1] < 0] *= -1.0
    tq = np.repeat(t, counts, axis=0)
    along = q[:, 0] * tq[:, 0] + q[:, 1] * tq[:, 1]
    perp = q[:, 1] * tq[:, 0] - q[:, 0] * tq[:, 1]
    smin = np.minimum.reduceat(along, starts)
    smax = np.maximum.reduceat(along, starts)
    scale = np.maximum(1.0, np.maximum.reduceat(np.maximum(np.abs(Q[:, 0]), np.abs(Q[:, 1])), starts))
    if not (smax - smin > 1e-9 * scale).all():
        return None
    s2 = np.add.reduceat(along * along, starts)
    if s.noise is None:
        eps = np.maximum(np.sqrt(2.0 * np.add.reduceat(perp * perp, starts) / (counts - 2)), 1e-9)
    else:
        eps = np.full(len(pts), float(s.noise))
    fe = np.concatenate([cen + smin[:, None] * t, cen + smax[:, None] * t], axis=1)
    direction = t.copy()
    if given:
        # the direction the way the given endpoints are drawn; np.dot (whose rounding may differ from
        # the products written out) decides the few signs within rounding of zero
        g = np.array(given)
        dE = E[:, 2:] - E[:, :2]
        tg = direction[g]
        dot = dE[:, 0] * tg[:, 0] + dE[:, 1] * tg[:, 1]
        against = dot < 0
        for k in np.flatnonzero(np.abs(dot) <= 1e-12 * (np.abs(dE[:, 0]) + np.abs(dE[:, 1]))):
            against[k] = np.dot(dE[k], tg[k]) < 0
        direction[g[against]] *= -1.0
    # the fitted endpoints drawn the way the direction points
    flip = (fe[:, 2] - fe[:, 0]) * direction[:, 0] + (fe[:, 3] - fe[:, 1]) * direction[:, 1] < 0
    fe[flip] = np.concatenate([fe[flip, 2:], fe[flip, :2]], axis=1)
    return cen, direction, counts.astype(float), s2, eps, fe


def _endpoint_array_set(name, arr, s, label):
    """A _LineSet from an (N, 4) numeric array of endpoint segments (the vectorised path)."""
    N = len(arr)
    arr = arr.astype(float)
    if not np.all(np.isfinite(arr)):
        i = int(np.nonzero(~np.all(np.isfinite(arr), axis=1))[0][0])
        raise CalibrationError(f"{_ordinal(i).capitalize()} of {label} has a non-finite coordinate.")
    _check_extent(arr, s, f"A line of {label}")
    centroid, direction, length = segment_geometry(arr)
    short = np.nonzero(~(length > _MIN_LENGTH_PX))[0]
    if short.size:
        raise CalibrationError(
            f"{_ordinal(int(short[0])).capitalize()} of {label} has zero length; drag its endpoints "
            "apart or remove it."
        )
    eps = np.full(N, np.nan if s.noise is None else s.noise)
    return _LineSet(
        name, centroid, direction, np.full(N, 2.0), 0.5 * length**2, eps, arr, np.zeros(N, dtype=bool)
    )


def _edge_point_line(line, s, where):
    """(centroid, direction, count, second_moment, eps, endpoints) of an edge-point line object, its
    direction the way its endpoints (if given) are drawn."""
    pts = line.get("edge_points")
    if not isinstance(pts, (list, tuple)):
        raise CalibrationError(f"{where} must have edge_points, a list of [x, y] pixels.")
    P = np.array([_point(p, f"{where}: an edge point") for p in pts]).reshape(-1, 2)
    _check_extent(P, s, where)
    try:
        fit = fit_line(P, s.pp, s.size, noise_px=s.noise)
    except CalibrationError as err:
        raise CalibrationError(f"{where}: {err}") from err
    direction = fit.direction
    e = line.get("endpoints")
    if e is not None:
        if not isinstance(e, (list, tuple)) or len(e) != 4:
            raise CalibrationError(f"{where}: endpoints must be [x1, y1, x2, y2].")
        E = np.array([_number(v, f"{where}: endpoints") for v in e])
        if np.dot(E[2:] - E[:2], direction) < 0:
            direction = -direction
    fe = fit.endpoints
    if np.dot(fe[2:] - fe[:2], direction) < 0:
        fe = np.concatenate([fe[2:], fe[:2]])
    return fit.centroid, direction, fit.count, fit.second_moment, fit.eps, fe


def _mixed_line_set(name, lines, s, label):
    """A _LineSet line by line: endpoint segments and edge-point objects mixed (or malformed input, which
    gets the sentence that says what is wrong)."""
    N = len(lines)
    cen = np.empty((N, 2))
    dirs = np.empty((N, 2))
    cnt = np.empty(N)
    s2 = np.empty(N)
    eps = np.empty(N)
    ends = np.empty((N, 4))
    is_edge = np.zeros(N, dtype=bool)
    for i, line in enumerate(lines):
        where = f"{_ordinal(i).capitalize()} of {label}"
        if isinstance(line, dict):
            cen[i], dirs[i], cnt[i], s2[i], eps[i], ends[i] = _edge_point_line(line, s, where)
            is_edge[i] = True
        elif isinstance(line, (list, tuple)) and len(line) == 4:
            seg = np.array([_number(v, f"{where}: a coordinate") for v in line])
            _check_extent(seg, s, where)
            c, d, L = segment_geometry(seg[None])
            if not L[0] > _MIN_LENGTH_PX:
                raise CalibrationError(f"{where} has zero length; drag its endpoints apart or remove it.")
            cen[i] = c[0]
            dirs[i] = d[0]
            cnt[i] = 2.0
            s2[i] = 0.5 * L[0] ** 2
            eps[i] = np.nan if s.noise is None else s.noise
            ends[i] = seg
        else:
            raise CalibrationError(f"{where} must be [x1, y1, x2, y2] or an object with edge_points.")
    return _LineSet(name, cen, dirs, cnt, s2, eps, ends, is_edge)


def _parse_endpoint_lines_small(name, lines, s, label):
    """The endpoint-line branch of _parse_set in plain Python for a few lines (same checks, same messages,
    with the same precedence: a non-finite coordinate anywhere, then a line far outside, then a zero
    length); None when a coordinate is not a plain int or float (the general path handles it)."""
    rows = []
    centroid, direction, second = [], [], []
    nonfinite = far = short = None
    lim = _FAR * s.size
    plain = _PLAIN
    for i, line in enumerate(lines):
        x1, y1, x2, y2 = line
        if not (type(x1) in plain and type(y1) in plain and type(x2) in plain and type(y2) in plain):
            return None
        try:
            x1, y1, x2, y2 = float(x1), float(y1), float(x2), float(y2)
        except OverflowError:
            return None  # an integer beyond the float range: the general path names it
        rows.append([x1, y1, x2, y2])
        if x1 - x1 != 0.0 or y1 - y1 != 0.0 or x2 - x2 != 0.0 or y2 - y2 != 0.0:
            if nonfinite is None:
                nonfinite = i
            continue
        if abs(x1) > lim or abs(y1) > lim or abs(x2) > lim or abs(y2) > lim:
            far = i if far is None else far
            continue
        dx, dy = x2 - x1, y2 - y1
        length = math.hypot(dx, dy)
        if not length > _MIN_LENGTH_PX:
            short = i if short is None else short
            continue
        k = 1.0 / length
        centroid.append([0.5 * (x1 + x2), 0.5 * (y1 + y2)])
        direction.append([dx * k, dy * k])
        second.append(0.5 * length * length)
    if nonfinite is not None:
        raise CalibrationError(f"{_ordinal(nonfinite).capitalize()} of {label} has a non-finite coordinate.")
    if far is not None:
        raise CalibrationError(
            f"A line of {label} lies implausibly far outside the image; check the coordinates."
        )
    if short is not None:
        raise CalibrationError(
            f"{_ordinal(short).capitalize()} of {label} has zero length; drag its endpoints apart or remove "
            "it."
        )
    N = len(rows)
    eps = math.nan if s.noise is None else s.noise
    return _LineSet.from_lists(
        name,
        {
            "centroid": centroid,
            "direction": direction,
            "count": [2.0] * N,
            "second_moment": second,
            "eps": [eps] * N,
            "ends": rows,
            "is_edge": [False] * N,
            "angular": [0.0] * N,
        },
        N,
    )


_PLAIN = (int, float)


def _float_points(a):
    """True for a numpy array of floats (edge points or endpoints passed as arrays)."""
    return isinstance(a, np.ndarray) and a.dtype.kind == "f"


# Element types of a coordinate list that np.array turns into the same numbers the strict parser reads.
_ARRAY_NUMBER_TYPES = {int, float, np.float64, np.float32, np.int64, np.int32}
_FLOAT_TYPES = {float, np.float64, np.float32}
_SEQ = (list, tuple)
_SEQ_TYPES = {list, tuple}


def _check_duplicates(sets):
    """Reject a line marked twice (the same two endpoints, in either order, within 1e-9 of the image scale),
    within a set or across sets. Sorting the canonical rows keeps this O(N log N) for thousands of lines."""
    if sum(len(ls) for ls in sets) <= _SMALL:
        _check_duplicates_small(sets)
        return
    E = np.vstack([ls.ends for ls in sets])
    swap = (E[:, 0] > E[:, 2]) | ((E[:, 0] == E[:, 2]) & (E[:, 1] > E[:, 3]))
    # The canonical rows (the endpoint with the smaller x first) in lexicographic order. That order is the
    # order of their first column alone when no two first coordinates tie (the usual case for marked
    # pixels): one argsort instead of lexsort's four (any sort gives that order, so the fastest), and the
    # full rows only for close neighbours.
    first = np.where(swap, E[:, 2], E[:, 0])
    order = np.argsort(first)
    lead = first[order]
    canon = None
    if np.any(lead[1:] == lead[:-1]):
        canon = np.where(swap[:, None], np.hstack([E[:, 2:], E[:, :2]]), E)
        order = np.lexsort(canon.T[::-1])
        lead = first[order]
    tol = 1e-9 * max(1.0, float(np.abs(E).max()))
    # Only neighbours whose first coordinates agree within tol can be the same line.
    near = np.nonzero(np.abs(lead[1:] - lead[:-1]) <= tol)[0]
    if near.size:
        if canon is None:
            canon = np.where(swap[:, None], np.hstack([E[:, 2:], E[:, :2]]), E)
        srt = canon[order]
        same = np.abs(srt[near + 1] - srt[near]).max(axis=1) <= tol
        if not same.any():
            return
        k = int(near[np.argmax(same)])
        names = [(ls.name, i) for ls in sets for i in range(len(ls))]
        _duplicate_error(names, *sorted((int(order[k]), int(order[k + 1]))))


def _check_duplicates_small(sets):
    """_check_duplicates in plain Python: the same canonical rows, the same lexicographic order (Python's
    stable tuple sort is numpy's lexsort on the columns), the same first adjacent pair."""
    E = [r for ls in sets for r in ls.rows("ends")]
    canon = [
        (x2, y2, x1, y1) if (x1 > x2 or (x1 == x2 and y1 > y2)) else (x1, y1, x2, y2) for x1, y1, x2, y2 in E
    ]
    order = sorted(range(len(canon)), key=canon.__getitem__)
    tol = 1e-9 * max(1.0, max(map(abs, itertools.chain.from_iterable(E))))
    for k in range(len(order) - 1):
        p, q = canon[order[k]], canon[order[k + 1]]
        if (
            abs(p[0] - q[0]) <= tol
            and abs(p[1] - q[1]) <= tol
            and abs(p[2] - q[2]) <= tol
            and abs(p[3] - q[3]) <= tol
        ):
            names = [(ls.name, i) for ls in sets for i in range(len(ls))]
            _duplicate_error(names, *sorted((order[k], order[k + 1])))


def _duplicate_error(names, a, b):
    (na, ia), (nb, ib) = names[a], names[b]
    if na == nb:
        msg = f"Line {ib + 1} of the {nb} set duplicates line {ia + 1}; remove one of them."
    else:
        msg = (
            f"Line {ia + 1} of the {na} set and line {ib + 1} of the {nb} set are the same line; a "
            "line belongs to one set only, so remove one of them."
        )
    raise CalibrationError(msg)


def _parse_axes(problem, set_names):
    axes = problem.get("axes")
    mapping = {}
    if axes is None:
        axes = {}
    if not isinstance(axes, dict):
        raise CalibrationError('The axes must be an object such as {"x": "+X", "y": "+Y"}.')
    for name in set_names:
        v = axes.get(name)
        if v is None:
            mapping[name] = (SET_NAMES.index(name), 1.0)
            continue
        if not isinstance(v, str) or v.strip().upper().lstrip("+-") not in AXIS_NAMES or len(v.strip()) > 2:
            raise CalibrationError(f'The axes.{name} must be one of "+X", "-X", "+Y", "-Y", "+Z", "-Z".')
        t = v.strip().upper()
        sign = -1.0 if t.startswith("-") else 1.0
        mapping[name] = (AXIS_NAMES.index(t.lstrip("+-")), sign)
    used = [mapping[n][0] for n in set_names]
    if len(set(used)) != len(used):
        raise CalibrationError("Two line sets are assigned the same scene axis; give each set its own axis.")
    return mapping


# Up to this many lines in all, vanishing points are computed in plain Python floats (intersection_small):
# numpy's call overhead dominates below it.
_SMALL = 40


def _lists_from_arrays(problem):
    """Python callers may pass numpy arrays where JSON has lists (image_size, principal_point, a line set,
    grid points, scale points): convert them, one level deep, without walking every line."""

    def conv(v):
        return v.tolist() if isinstance(v, np.ndarray) else v

    def has_array(d):
        for v in d.values():
            if isinstance(v, np.ndarray):
                return True
        return False

    keys = ("lines", "grid", "scale", "axes", "options")
    nested = [problem[k] for k in keys if type(problem.get(k)) is dict]
    if not has_array(problem) and not any(has_array(d) for d in nested):
        return problem
    out = {k: conv(v) for k, v in problem.items()}
    for key in ("lines", "grid", "scale", "axes", "options"):
        if isinstance(out.get(key), dict):
            out[key] = {k: conv(v) for k, v in out[key].items()}
    return out
