# SPDX-License-Identifier: GPL-3.0-or-later
"""The JSON front door: validate a problem, solve it, and write the result (docs/problem-schema.md).

``solve_problem(problem) -> result`` for line sets (two or three mutually orthogonal sets) and grid boards
(dispatched to grid.solve_grid); ``fuse_results`` (Prop. 4, Eq. 21) and ``relative_motion_results`` (Eq. 8).

Design decisions (where the paper is silent):
- Conditioning (NOTES.md erratum on Prop. 3): N-vectors are first computed with a tentative focal length
  (the given one, else max(W, H)). The lines are then re-evaluated at the estimated f (N-vectors and
  covariances from the raw pixels), re-intersected, and f recomputed (secant steps on the fixed point),
  until f changes by less than 1e-12 relative or, from the third pass, by less than 1e-6 of its standard
  deviation; V[f] (Eq. 18 with the erratum) is evaluated with the N-vectors at that f.
- Noise: with ``line_noise_px`` given (0 means "estimate"), every point has that RMS 2-D noise. Otherwise
  edge-point lines use the noise fitted from their residuals, moderated towards the common level (noise.py:
  a line fitted to six points has only four degrees of freedom for its own noise), and endpoint lines the
  pooled edge-point noise; a problem of endpoint lines only is solved with unit-noise covariances, whose
  residual sum (m, n)^2 / (m, V[n] m) is ~ eps^2 chi2(dof), so eps^2 = residual / dof (dof = lines - 4 for
  two sets, lines - 6 for three sets solved separately, lines - 4 for the joint three-set cost, which has
  one parameter less when f is given and two more when the principal point is estimated). Without
  redundancy (two lines per set) 1 px is assumed and a warning says so. Optimal weights and hence the
  estimates do not depend on the noise scale, only the reported uncertainties do. When the noise is
  estimated, focal_ci95_px uses Student's t with noise_dof degrees of freedom instead of 1.96.
- Beyond the paper (options.noise_model, default "auto"; "paper" is Appendix A alone): with three sets the
  orthogonality misfit (joint cost minus the separate vanishing-point costs, ~ chi2(orth_dof)) measures
  errors common to all lines of a set, which the residuals about each vanishing point cannot show (York
  Urban: the per-set directions scatter ~0.7 deg about the truth, five times their line-noise sigma). Its
  excess over the 90% point of chi2(orth_dof) widens every covariance by phi (result
  noise_model.set_overdispersion), so consistent data keep the paper's intervals. "angular" adds a per-line
  angular noise term kappa (noise.py), estimated by maximum likelihood and kept when a likelihood-ratio test
  at 1% needs it; it is not the default because on York Urban it moved the errors by no more than their
  scatter between images (the excess there is per set, not per line).
- f undetermined: a vanishing point exactly at infinity, within 3 sigma of infinity (Eq. 18 is then
  meaningless), or a focal standard deviation above f itself is an error that says so; no real root of
  Eq. (17) is a different error (the sets are not perpendicular for any f).
- Signs (docs/problem-schema.md "Axis signs"): the set of scene axis Z, if any, points up in the image (each
  line votes with the upward component of the direction's image at its centroid, weighted by its length).
  The first other set points the way its lines are drawn, d = +-m with sum over lines of
  (m_p2 - m_p1) . d > 0; only this set warns about lines drawn against the majority. The remaining set
  completes a right-handed frame: with three sets its m is matched up to sign to the cross product; with an
  X-Y pair, Z = X x Y points to the camera's side of the plane through the pose origin (h_z > 0), decided
  by the side of the horizon the origin pixel lies on (image-up when it lies on the horizon). The signs of
  ``axes`` apply on top; with three sets a left-handed result reverses one set the user did not reverse
  (the remaining one, else the drawn one), with a warning. vanishing_points[k].nvector points along the
  positive scene axis of set k.
- Two sets: R by Appendix C; its covariance includes the correlation of the two directions through the
  estimated f (both are rescaled by Eq. (16) to the f that Eq. (17) computes from them).
- Three sets: f and R jointly under orthogonality (joint.py), started from the pair with the smallest V[f];
  options.weighting affects the per-set vanishing points only, the joint cost is always the normalised one.
  With options.joint false the paper's way: f and R from the pair with the smallest V[f], the third set
  only checked. estimate_principal_point starts from the orthocentre of the three vanishing points and
  estimates the principal point jointly with f and R (so the f, R and position uncertainties include it).
- Pose: the scene origin is ``scale.origin``, else ``origin``, else the intersection of the first lines of
  the first two sets (the principal point when they are parallel in the image). Eq. (9) uses the plane of
  the first two sets. Without a scale the camera is placed at distance 10 and camera_position is null.
  camera_position_std is first order over f, R, the principal point and the two marked points (taken to
  carry the endpoint noise).
- Empty line sets are ignored (the sidebar may send one); a set with one line is an error.
- Speed (the sidebar re-solves on every mouse move): all 3x3 algebra is in plain floats (fast3.py), and
  problems of up to _SMALL lines are solved without numpy (parsing, duplicates, vanishing points by
  intersection_small, signs, residuals), since numpy's per-call overhead is most of the time there. Larger
  problems use the vectorised path. Both give the same numbers to rounding (tests/nvector/test_fast3.py).
"""

import itertools
import math

import numpy as np

from . import fast3, line_test
from .distortion import parse_lens_distortion, solve_with_lens_distortion
from .errors import CalibrationError
from .focal import (
    focal_gradient_py,
    focal_py,
    focal_variance,
    focal_variance_py,
    fuse_focal_lengths,
)
from .frame import axis_angle_std_deg_py, frame_rotation_jacobian_py, orthonormal_frame_py, weights_py
from .intersection import batched_intersections, intersection_chi2, intersection_small
from .joint import solve_orthogonal_sets
from .linalg3 import cross, inv3
from .lines import LineBundle, fit_line, segment_geometry
from .noise import (
    ANGULAR_TEST_THRESHOLD,
    angular_noise_deg,
    fit_plain_scale,
    fit_variance_components,
    moderated_variances,
)
from .noise import chi2_quantile as _chi2_quantile
from .nvectors import image_point_py, point_nvectors, rescale_point_nvectors, rescale_point_py
from .pose import (
    blender_matrix_world,
    blender_matrix_world_py,
    camera_position,
    camera_position_py,
    origin_distance_py,
    project_scene_points,
    project_scene_points_py,
    relative_motion,
)
from .principal_point import principal_point_from_vanishing_points, vanishing_point_pixel_covariance

SET_NAMES = ("x", "y", "z")
AXIS_NAMES = ("X", "Y", "Z")
PLACEHOLDER_DISTANCE = 10.0
# The f-loop stops when a pass changes f, and its weight refresh moves the vanishing points, by less than
# this fraction of their standard deviations (Eq. 18, Prop. 2).
FOCAL_TOL = 1e-4
Z95 = 1.959963984540054
# Marks farther than this many image sizes from the image are rejected as implausible.
_FAR = 1000.0
_MIN_LENGTH_PX = 1e-6


def t_quantile_975(dof):
    """Two-sided 95% quantile of Student's t with ``dof`` degrees of freedom (1.96 for None).

    Exact for dof 1 and 2; for dof >= 3 the Cornish-Fisher expansion about the normal quantile (better than
    0.2% at dof 3, 1e-4 from dof 5). Used for focal_ci95_px when the noise level was estimated from the
    residuals, so that the interval keeps its 95% coverage with few redundant lines.
    """
    if dof is None or not math.isfinite(dof) or dof <= 0:
        return Z95
    v = float(dof)
    if v < 1.5:
        return math.tan(math.pi * 0.475)
    if v < 2.5:
        return 0.95 * math.sqrt(2.0 / (4.0 * 0.975 * 0.025))
    z = Z95
    z3, z5, z7, z9 = z**3, z**5, z**7, z**9
    return (
        z
        + (z3 + z) / (4 * v)
        + (5 * z5 + 16 * z3 + 3 * z) / (96 * v**2)
        + (3 * z7 + 19 * z5 + 17 * z3 - 15 * z) / (384 * v**3)
        + (79 * z9 + 776 * z7 + 1482 * z5 - 1920 * z3 - 945 * z) / (92160 * v**4)
    )


# ----------------------------------------------------------------------------------------------------------
# Validation helpers


def _is_number(v):
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _subject(what):
    return what if what[:1].isupper() else f"The value of {what}"


def _number(v, what, positive=False, nonnegative=False):
    t = type(v)
    if t is not float and t is not int and not _is_number(v):
        raise CalibrationError(f"{_subject(what)} must be a number.")
    x = float(v)
    if x - x != 0.0:
        raise CalibrationError(f"{_subject(what)} must be a finite number.")
    if positive and not x > 0:
        raise CalibrationError(f"{_subject(what)} must be a positive number.")
    if nonnegative and not x >= 0:
        raise CalibrationError(f"{_subject(what)} must not be negative.")
    return x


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
        if not 1e-3 * s.size < s.focal < 1e4 * s.size:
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
        fast = all(isinstance(line, (list, tuple)) and len(line) == 4 for line in lines)
        if fast:
            ls = _parse_endpoint_lines_small(name, lines, s, label)
            if ls is not None:
                return ls
    else:
        # numpy checks the shape and the element types (an object or bool array falls through to the
        # line-by-line path, which says what is wrong).
        fast = True
    arr = None
    if fast:
        try:
            arr = np.array(lines)
        except (ValueError, TypeError):
            arr = None
        if arr is not None and (arr.dtype.kind not in "iuf" or arr.shape != (N, 4)):
            arr = None
    if arr is not None:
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
            cen[i] = fit.centroid
            dirs[i] = direction
            cnt[i] = fit.count
            s2[i] = fit.second_moment
            eps[i] = fit.eps
            ends[i] = fe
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
        x1, y1, x2, y2 = float(x1), float(y1), float(x2), float(y2)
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


# ----------------------------------------------------------------------------------------------------------
# Vanishing points


class _VP:
    """A set's vanishing point at one focal length (unit-noise scale): the set, the intersection mt (3-tuple)
    with covariance ct (its six symmetric entries) and chi2 = sum (m, n)^2 / (m, V m). ``m`` (3,) and
    ``cov`` (3, 3) are the same as numpy arrays, made when first asked for. A vanishing point computed in
    plain floats may leave chi2 to be summed when first asked for, from its ``lines`` (the f-loop needs it
    at every pass only when the noise is estimated). ``move``: see intersection_small."""

    __slots__ = ("set", "f", "mt", "ct", "move", "_chi2", "_lines", "_m", "_cov")

    def __init__(self, ls, f, mt, ct, chi2, lines=None, move=0.0):
        self.set = ls
        self.f = f
        self.mt = mt
        self.ct = ct
        # The squared Mahalanobis length (unit noise) of the last weight refresh's step (intersection.py).
        self.move = move
        self._chi2 = chi2
        self._lines = lines
        self._m = None
        self._cov = None

    @property
    def chi2(self):
        if self._chi2 is None:
            self._chi2 = intersection_chi2(self._lines, self.mt)
        return self._chi2

    @property
    def m(self):
        if self._m is None:
            self._m = np.array(self.mt)
        return self._m

    @property
    def cov(self):
        if self._cov is None:
            self._cov = np.array(fast3.sym(self.ct))
        return self._cov


_GEOMETRY = ("centroid", "direction", "count", "second_moment", "eps", "angular")
# Up to this many lines in all, vanishing points are computed in plain Python floats (intersection_small):
# numpy's call overhead dominates below it.
_SMALL = 40


class _Batch:
    """All lines of some sets, concatenated once per solve (the f-loop re-evaluates them many times). The
    numpy arrays are made when first needed: a small problem in plain floats needs none of them."""

    def __init__(self, sets):
        self.sets = sets
        counts = [len(ls) for ls in sets]
        self.small = sum(counts) <= _SMALL
        self.bounds = [0]
        for c in counts:
            self.bounds.append(self.bounds[-1] + c)
        self._geometry = None
        self._group = None
        self._onehot = None
        self._pp = None
        self._bundle = None
        self._constants_pp = None
        self._constants = None
        self._lines_key = None
        self._lines = None

    @property
    def geometry(self):
        if self._geometry is None:
            self._geometry = [np.concatenate([getattr(ls, k) for ls in self.sets]) for k in _GEOMETRY]
        return self._geometry

    @property
    def group(self):
        if self._group is None:
            self._group = np.concatenate([np.full(len(ls), i) for i, ls in enumerate(self.sets)])
        return self._group

    @property
    def onehot(self):
        if self._onehot is None:
            N = self.bounds[-1]
            self._onehot = np.zeros((len(self.sets), N))
            self._onehot[self.group, np.arange(N)] = 1.0
        return self._onehot

    def bundle(self, pp):
        if pp is not self._pp:
            self._pp = pp
            self._bundle = LineBundle(*self.geometry[:5], pp, self.geometry[5])
        return self._bundle

    def _line_constants(self, pp):
        """Per set, the f-independent constants of LineBundle for each line, in plain floats: (t_x, t_y,
        kappa, kappa^2, c . t, sqrt(wa0), sqrt(wb0)) with c the centroid from the principal point."""
        if self._constants is None or self._constants_pp is not pp:
            cx0, cy0 = float(pp[0]), float(pp[1])
            out = []
            for ls in self.sets:
                rows = []
                for (gx, gy), (tx, ty), k, s2, e, ang in zip(
                    ls.rows("centroid"),
                    ls.rows("direction"),
                    ls.rows("count"),
                    ls.rows("second_moment"),
                    ls.rows("eps"),
                    ls.rows("angular"),
                    strict=True,
                ):
                    cx, cy = gx - cx0, gy - cy0
                    kap = cx * ty - cy * tx
                    half_eps2 = 0.5 * e**2
                    rows.append(
                        (
                            tx,
                            ty,
                            kap,
                            kap**2,
                            cx * tx + cy * ty,
                            math.sqrt(half_eps2 / k),
                            math.sqrt(half_eps2 / s2 + ang),
                        )
                    )
                out.append(rows)
            self._constants, self._constants_pp = out, pp
        return self._constants

    def lines_at(self, pp, f):
        """Per set, the lines at focal length f as 9-tuples (n, a, b) with V[n] = a a^T + b b^T (the algebra
        of LineBundle.at in plain floats). The last f's lines are kept: the f-loop may refresh the weights
        twice at one f."""
        if self._lines_key is not None and self._lines_key[0] is pp and self._lines_key[1] == f:
            return self._lines
        out = []
        sqrt = math.sqrt
        ff = f * f
        nf = -f
        for consts in self._line_constants(pp):
            rows = []
            append = rows.append
            for tx, ty, kap, k2, ct, ra, rb in consts:
                inv = 1.0 / sqrt(ff + k2)
                # b_raw = (-f t_x, -f t_y, c . t), and n = (-f t_y, f t_x, kappa) / |.| shares its products.
                bx, by = nf * tx, nf * ty
                n1, n2, n3 = by * inv, -bx * inv, kap * inv
                sa = ra * inv
                sb = rb * inv
                bn = bx * n1 + by * n2 + ct * n3
                append(
                    (
                        n1,
                        n2,
                        n3,
                        n3 * n1 * sa,
                        n3 * n2 * sa,
                        (n3 * n3 - 1.0) * sa,
                        (bx - bn * n1) * sb,
                        (by - bn * n2) * sb,
                        (ct - bn * n3) * sb,
                    )
                )
            out.append(rows)
        self._lines_key, self._lines = (pp, f), out
        return out


def _batch(sets):
    key = tuple([ls.name for ls in sets])
    cache = sets[0].batches
    if key not in cache:
        cache[key] = _Batch(sets)
    return cache[key]


def _collinear_error(name):
    return CalibrationError(
        f"The lines of the {name} set all lie on one line in the image, so they have no single "
        "vanishing point; mark lines on distinct edges."
    )


def _vanishing_points(sets, pp, f, weighting, initial=None, iterations=3, near=False):
    """Vanishing points of several sets at focal length f: in plain floats for a few lines with optimal
    weights, else vectorised over all their lines. ``near``: see intersection_small (plain floats only)."""
    bt = _batch(sets)
    optimal = weighting == "optimal"
    if bt.small and optimal:
        out = []
        for i, rows in enumerate(bt.lines_at(pp, f)):
            try:
                start = None if initial is None else initial[i]
                mt, ct, _, move = intersection_small(
                    rows, start, iterations, want_chi2=False, want_move=True, near=near
                )
            except CalibrationError as err:
                raise _collinear_error(sets[i].name) from err
            out.append(_VP(sets[i], f, mt, ct, None, rows, move))
        return out
    bundle = bt.bundle(pp)
    n, a, b = bundle.parts(f)
    # V[n] = wa0 a a^T + wb0 b b^T is only ever used as a quadratic form: pass its factors.
    a *= np.sqrt(bundle.wa0)[:, None]
    b *= np.sqrt(bundle.wb0)[:, None]
    try:
        m, cov, _, _, _, chi2, move = batched_intersections(
            n,
            None,
            bt.group,
            len(sets),
            weighting=weighting,
            iterations=iterations,
            initial=None if (initial is None or not optimal) else np.asarray(initial),
            onehot=None if bt.small else bt.onehot,
            factors=(a, b),
            want_move=True,
        )
    except CalibrationError as err:
        raise _collinear_error(sets[getattr(err, "set_index", 0)].name) from err
    out = []
    for i, ls in enumerate(sets):
        c = cov[i]
        (c11, c12, c13), (_, c22, c23), (_, _, c33) = c.tolist()
        vp = _VP(
            ls, f, tuple(m[i].tolist()), (c11, c12, c13, c22, c23, c33), float(chi2[i]), move=float(move[i])
        )
        vp._m = m[i]
        vp._cov = c
        out.append(vp)
    return out


def _endpoint_rays(ls, pp, f):
    """Unnormalised viewing rays (N, 2, 3) of the segment endpoints, (x - cx, y - cy, f), cached per set."""
    key = (float(pp[0]), float(pp[1]), float(f))
    if ls.rays_key != key:
        E = ls.ends.reshape(-1, 2, 2)
        rays = np.empty((len(ls), 2, 3))
        rays[:, :, :2] = E - pp
        rays[:, :, 2] = f
        ls.rays, ls.rays_key = rays, key
    return ls.rays


def _drawn_sign(vp, pp, f):
    """+1 or -1 so that the set's lines are drawn towards sign * m (p1 -> p2, the vote of each line weighted
    by its angular length), and the indices (a list) of the lines drawn against that direction."""
    ls = vp.set
    if len(ls) <= _SMALL:
        cx, cy = float(pp[0]), float(pp[1])
        m1, m2, m3 = vp.mt
        ff = f * f
        proj = []
        for x1, y1, x2, y2 in ls.rows("ends"):
            ax, ay, bx, by = x1 - cx, y1 - cy, x2 - cx, y2 - cy
            k1 = 1.0 / math.sqrt(ax * ax + ay * ay + ff)
            k2 = 1.0 / math.sqrt(bx * bx + by * by + ff)
            proj.append((bx * k2 - ax * k1) * m1 + (by * k2 - ay * k1) * m2 + (f * k2 - f * k1) * m3)
        sign = 1.0 if sum(proj) >= 0 else -1.0
        return sign, [i for i, p in enumerate(proj) if p * sign < 0]
    rays = _endpoint_rays(ls, pp, f)
    unit = rays / np.sqrt(np.einsum("abi,abi->ab", rays, rays))[:, :, None]
    proj = (unit[:, 1] - unit[:, 0]) @ vp.m
    sign = 1.0 if proj.sum() >= 0 else -1.0
    return sign, np.nonzero(proj * sign < 0)[0].tolist()


def _up_sign(vp, pp, f):
    """+1 or -1 so that sign * m points up in the image along the set's lines.

    At a line's centroid c (pixels from the principal point) the image of the direction d = (d_xy, d_z)
    moves along f d_xy - c d_z (up to a positive factor: the point is in front of the camera), which does
    not depend on the tentative f. Each line votes with the upward component of that unit direction,
    weighted by its length, so a few lines near a vanishing point inside the image cannot outvote the rest.
    """
    ls = vp.set
    cx, cy = float(pp[0]), float(pp[1])
    d1, d2, d3 = vp.mt
    if len(ls) > _SMALL:
        c = ls.centroid - pp
        v = f * vp.m[:2] - c * d3
        norm = np.maximum(np.hypot(v[:, 0], v[:, 1]), 1e-300)
        E = ls.ends
        length = np.hypot(E[:, 2] - E[:, 0], E[:, 3] - E[:, 1])
        return 1.0 if -float(np.sum(length * v[:, 1] / norm)) >= 0 else -1.0
    vote = 0.0
    for (gx, gy), (x1, y1, x2, y2) in zip(ls.rows("centroid"), ls.rows("ends"), strict=True):
        vx = f * d1 - (gx - cx) * d3
        vy = f * d2 - (gy - cy) * d3
        norm = max(math.hypot(vx, vy), 1e-300)
        vote -= math.hypot(x2 - x1, y2 - y1) * vy / norm
    return 1.0 if vote >= 0 else -1.0


def _sign_roles(names, mapping):
    """The rule of docs/problem-schema.md "Axis signs": (drawn, vertical, remaining) set names. The set of
    scene axis Z (if any) is vertical and points up in the image; the first other set takes its sign from
    the drawing direction; the remaining set (if any) completes a right-handed frame."""
    vertical = next((n for n in names if mapping[n][0] == 2), None)
    drawn = next(n for n in names if n != vertical)
    rest = [n for n in names if n not in (drawn, vertical)]
    return drawn, vertical, (rest[0] if rest else None)


def _default_signs(vps, mapping, pp, f, origin_px=None):
    """Default sign (+1 or -1, before the user's ``axes`` signs) of each set's vanishing point m (3,) at
    focal length f, and the lines of the drawn set drawn against its direction.

    Three sets: the remaining set's sign makes the frame right-handed. Two sets X and Y: Z = X x Y must point
    to the camera's side of the X-Y plane through the origin (h_z > 0, Eq. 5: h_z = -r0 (e3, m_origin)), i.e.
    (e3, m_origin) < 0; the sign of that product is which side of the horizon the origin pixel lies on, so
    it does not depend on f. When the origin is on the horizon itself, Z points up in the image instead.
    Returns (signs {name: +-1}, against {drawn name: (sign, indices)}).
    """
    by = {vp.set.name: vp for vp in vps}
    drawn, vertical, remaining = _sign_roles(list(by), mapping)
    signs = {}
    sg, ag = _drawn_sign(by[drawn], pp, f)
    signs[drawn] = sg
    if vertical is not None:
        signs[vertical] = _up_sign(by[vertical], pp, f)
    if remaining is not None:
        d = {name: fast3.scale(signs.get(name, 1.0), by[name].mt) for name in by}
        axis_of = {mapping[name][0]: name for name in by}
        if vertical is not None:
            det = fast3.dot(d[axis_of[0]], fast3.cross(d[axis_of[1]], d[axis_of[2]]))
            signs[remaining] = 1.0 if det >= 0 else -1.0
        else:
            n = fast3.cross(d[axis_of[0]], d[axis_of[1]])
            ray = (float(origin_px[0]) - float(pp[0]), float(origin_px[1]) - float(pp[1]), f)
            side = fast3.dot(n, ray)
            if abs(side) > 1e-12 * math.sqrt(fast3.dot(n, n) * fast3.dot(ray, ray)):
                signs[remaining] = 1.0 if side < 0 else -1.0
            else:
                signs[remaining] = 1.0 if n[1] <= 0 else -1.0
    return signs, {drawn: (sg, ag)}


# Residual degrees of freedom (lines minus two per set) below which the angular term is not tested.
_MIN_NOISE_DOF = 6


def _angular_noise(sets, s, f, scale_known):
    """Test and estimate the angular noise term of noise.py from the sets' residuals at focal length f.

    Alternates the vanishing points (Prop. 1 weights for the current ratio kappa^2 / sigma^2) with the
    maximum-likelihood (sigma^2, kappa^2); scale_known keeps sigma^2 = 1 (the endpoint noise is given or
    measured). Returns (ratio, info): ratio = kappa^2 / sigma^2 to add to each line's angular variance (0 when
    the term is not adopted) and the result's "noise_model" entries (model, tested, test_statistic, dof).
    """
    dof = sum(len(ls) - 2 for ls in sets)
    info = {"model": "endpoint", "tested": False, "test_statistic": None, "dof": dof}
    if dof < _MIN_NOISE_DOF or s.noise_model != "angular":
        return 0.0, info
    bt = _batch(sets)
    bundle = bt.bundle(s.pp)
    n, a, b = bundle.parts(f)
    wa, wb = bundle.wa0, bundle.wb_endpoint
    aa = a[:, :, None] * a[:, None, :]
    bb = b[:, :, None] * b[:, None, :]
    count = len(sets)

    def residuals(ratio):
        V = wa[:, None, None] * aa + (wb + ratio)[:, None, None] * bb
        m, cov, _, _, _, _ = batched_intersections(n, V, bt.group, count, iterations=3, onehot=bt.onehot)
        mg = m[bt.group]
        r = np.einsum("ai,ai->a", n, mg)
        mb2 = np.einsum("ai,ai->a", b, mg) ** 2
        p = wa * np.einsum("ai,ai->a", a, mg) ** 2 + wb * mb2
        q = mb2
        # Leverage of each line in its vanishing point (they sum to 2 per set).
        lev = np.einsum("ai,aij,aj->a", n, cov[bt.group], n) / np.maximum(p + ratio * q, 1e-300)
        u = r * r / np.maximum(1.0 - lev, 1e-3)
        return u, np.maximum(p, 1e-300), np.maximum(q, 1e-300)

    try:
        u, p, q = residuals(np.zeros(1))
    except CalibrationError:
        return 0.0, info
    plain = fit_plain_scale(u, p, scale_known)
    comp = fit_variance_components(u, p, q, scale_known)
    for _ in range(6):
        ratio = comp.angular_variance / comp.scale2
        if ratio <= 0:
            break
        try:
            u, p, q = residuals(np.full(1, ratio))
        except CalibrationError:
            return 0.0, info
        new = fit_variance_components(u, p, q, scale_known, start=(comp.scale2, comp.angular_variance))
        r_new = new.angular_variance / new.scale2
        comp = new
        if abs(r_new - ratio) <= 1e-3 * ratio:
            break
    stat = max(2.0 * (comp.loglik - plain.loglik), 0.0)
    info.update(tested=True, test_statistic=stat)
    ratio = comp.angular_variance / comp.scale2
    if not (stat > ANGULAR_TEST_THRESHOLD and math.isfinite(ratio) and ratio > 0):
        return 0.0, info
    info["model"] = "endpoint+angular"
    return ratio, info


def _rms_residual_px(vp, pp, f):
    """RMS distance (pixels) of the segment endpoints from the lines joining each segment's centroid to the
    vanishing point m: how far the marks are from passing exactly through the vanishing point."""
    # The line through the midpoint ray and m, as (A, B, C/f) up to scale; the distance of (x, y) from it
    # is |n . (x, y, f)| / |(A, B)|.
    ls = vp.set
    if len(ls) <= _SMALL:
        cx, cy = float(pp[0]), float(pp[1])
        m1, m2, m3 = vp.mt
        total = 0.0
        for x1, y1, x2, y2 in ls.rows("ends"):
            ax, ay, bx, by = x1 - cx, y1 - cy, x2 - cx, y2 - cy
            gx, gy = 0.5 * (ax + bx), 0.5 * (ay + by)
            n1, n2, n3 = gy * m3 - f * m2, f * m1 - gx * m3, gx * m2 - gy * m1
            inv = 1.0 / max(math.hypot(n1, n2), 1e-300)
            da = (n1 * ax + n2 * ay + n3 * f) * inv
            db = (n1 * bx + n2 * by + n3 * f) * inv
            total += da * da + db * db
        return math.sqrt(total / (2 * len(ls)))
    rays = _endpoint_rays(ls, pp, f)
    nc = cross(0.5 * (rays[:, 0] + rays[:, 1]), vp.m)
    d = np.abs(np.einsum("ai,abi->ab", nc, rays)) / np.maximum(np.hypot(nc[:, 0], nc[:, 1]), 1e-300)[:, None]
    return float(np.sqrt(np.mean(d * d)))


def _at_infinity_z(vp, scale2):
    """|m3| in units of its standard deviation: below ~2 the vanishing point may lie beyond infinity."""
    s = math.sqrt(max(scale2 * vp.ct[5], 0.0))
    return abs(vp.mt[2]) / s if s > 0 else math.inf


def _undetermined_message(name):
    return (
        f"The focal length is undetermined because the {name} lines are (nearly) parallel in the image, "
        "so their vanishing point is at infinity; give the focal length (focal_px), or take the photo "
        f"with the camera turned so that the {name} lines converge."
    )


def _not_orthogonal_message(a, b):
    return (
        f"The {a} and {b} lines meet at vanishing points that are not orthogonal for any focal length; "
        f"check that the {a} lines and the {b} lines are perpendicular in the scene and that the lines "
        "of each set are parallel in the scene."
    )


def _check_distinct_vps(a, b):
    if fast3.norm(fast3.cross(a.mt, b.mt)) < 1e-9:
        raise CalibrationError(
            f"All lines of the {a.set.name} and {b.set.name} sets pass through one point, so they cannot "
            "show two perpendicular directions; mark each set on edges that run in its own direction."
        )


def _focal_pair(a, b, f, scale2_hint):
    """Eq. (17) for two vanishing points computed at f, with errors worded for the user."""
    _check_distinct_vps(a, b)
    if abs(a.mt[2]) < 1e-12 or abs(b.mt[2]) < 1e-12:
        name = a.set.name if abs(a.mt[2]) <= abs(b.mt[2]) else b.set.name
        raise CalibrationError(_undetermined_message(name))
    try:
        return focal_py(a.mt, b.mt, f)
    except CalibrationError as err:
        za, zb = _at_infinity_z(a, scale2_hint), _at_infinity_z(b, scale2_hint)
        if min(za, zb) < 2.0:
            raise CalibrationError(_undetermined_message(a.set.name if za <= zb else b.set.name)) from err
        raise CalibrationError(_not_orthogonal_message(a.set.name, b.set.name)) from err


def _scale_hint(vps, s, noise_known):
    if noise_known:
        return 1.0
    chi2 = sum(v.chi2 for v in vps)
    dof = sum(len(v.set) - 2 for v in vps)
    return chi2 / dof if dof > 0 and chi2 > 0 else 1.0


def _rescaled_vp(vp, f_new):
    """The vanishing point vp (computed at vp.f) as seen at the nearby focal length f_new: m rescaled by
    Eq. (16) and its covariance by the Jacobian of that map, J = (I - m' m'^T) diag(1, 1, k) / |q| with
    q = diag(1, 1, k) m, k = f_new / f, m' = q / |q| (as _rescaled_cov, in plain floats). chi2 is the one
    at vp.f (it changes only to second order)."""
    k = f_new / vp.f
    m1, m2, m3 = vp.mt
    m3 = k * m3
    inv = 1.0 / math.sqrt(m1 * m1 + m2 * m2 + m3 * m3)
    u1, u2, u3 = m1 * inv, m2 * inv, m3 * inv
    c11, c12, c13, c22, c23, c33 = vp.ct
    # D C D / |q|^2 with D = diag(1, 1, k), then the projection P X P = X - u w^T - w u^T + (u, w) u u^T
    # with w = X u.
    i2 = inv * inv
    c11, c12, c13, c22, c23, c33 = (
        c11 * i2,
        c12 * i2,
        c13 * k * i2,
        c22 * i2,
        c23 * k * i2,
        c33 * k * k * i2,
    )
    w1 = c11 * u1 + c12 * u2 + c13 * u3
    w2 = c12 * u1 + c22 * u2 + c23 * u3
    w3 = c13 * u1 + c23 * u2 + c33 * u3
    uw = u1 * w1 + u2 * w2 + u3 * w3
    ct = (
        c11 - 2.0 * u1 * w1 + uw * u1 * u1,
        c12 - u1 * w2 - w1 * u2 + uw * u1 * u2,
        c13 - u1 * w3 - w1 * u3 + uw * u1 * u3,
        c22 - 2.0 * u2 * w2 + uw * u2 * u2,
        c23 - u2 * w3 - w2 * u3 + uw * u2 * u3,
        c33 - 2.0 * u3 * w3 + uw * u3 * u3,
    )
    return _VP(vp.set, f_new, (u1, u2, u3), ct, vp.chi2, move=vp.move)


def _solve_pair_focal(sa, sb, s, noise_known, f_start, initial=None):
    """The f-loop of the design notes for two sets: returns (f, vp_a, vp_b) with f converged.

    f is the fixed point of f -> Eq. (17) applied to the vanishing points computed at f, with the Prop. 1
    weights at their own fixed point too. Each pass makes one weight refresh (the first from the uniform
    start, later ones warm-started from the previous pass's vanishing points), so weights and f converge
    together, and the secant method on r(f) = Eq17(f) - f converges in a few passes where plain
    substitution needs about eight. The loop stops when f changes by less than 1e-12 relative, or when the
    last pass changed f by less than FOCAL_TOL of its standard deviation (Eq. 18) and its refresh moved each
    vanishing point by less than FOCAL_TOL of its own (Prop. 2): the result is then the fixed point to
    about that accuracy, far below the statistical uncertainty.
    """
    f = f_start
    init = initial
    prev = None
    pair = [sa, sb]
    dof = len(sa) + len(sb) - 4
    tol2 = FOCAL_TOL * FOCAL_TOL
    for _ in range(60):
        a, b = _vanishing_points(pair, s.pp, f, s.weighting, init, iterations=1, near=True)
        # _scale_hint for the pair, inline (chi2 is summed only when it is needed).
        hint = 1.0
        if not noise_known and dof > 0:
            chi2 = a.chi2 + b.chi2
            if chi2 > 0:
                hint = chi2 / dof
        g = _focal_pair(a, b, f, hint)
        if not (0 < g < 1e7 * s.size):
            weak = sa.name if abs(a.mt[2]) <= abs(b.mt[2]) else sb.name
            raise CalibrationError(_undetermined_message(weak))
        r = g - f
        if abs(r) <= 1e-12 * f:
            return g, a, b
        if prev is not None:
            var = focal_variance_py(a.mt, a.ct, b.mt, b.ct, f) * hint
            if r * r <= tol2 * var:
                # A change far below the statistical uncertainty of f (Eq. 18) is no change: stop there
                # rather than chase the last digits (noise-free data still converge to 1e-12), once the
                # weights have settled too. The moves are at unit noise, like the covariances: hint
                # scales both to the noise level. The vanishing points go with f = g, rescaled (Eq. 16):
                # f moves them by more than their own deviation allows where f is far less certain than
                # they are.
                if a.move <= tol2 * hint and b.move <= tol2 * hint:
                    return g, _rescaled_vp(a, g), _rescaled_vp(b, g)
                # f has settled but the weights have not: refresh them again at the same f (the lines
                # there are at hand) rather than start a pass at a new f.
                init = [a.mt, b.mt]
                continue
        f_next = g
        if prev is not None and r != prev[1]:
            cand = f - r * (f - prev[0]) / (r - prev[1])
            if 0.5 * g < cand < 2.0 * g:
                f_next = cand
        prev = (f, r)
        init = [rescale_point_py(a.mt, f, f_next), rescale_point_py(b.mt, f, f_next)]
        f = f_next
    # Not converged in 60 passes (never seen): evaluate once more at the last f.
    a, b = _vanishing_points([sa, sb], s.pp, f, s.weighting, init)
    return f, a, b


# ----------------------------------------------------------------------------------------------------------
# Frames


def _third_axis_sign(A, B):
    """Sign of e_A x e_B as the remaining axis of a right-handed frame."""
    return 1.0 if (B - A) % 3 == 1 else -1.0


def _frame_from_two(dA, cA, dB, cB, A, B):
    """Rotation R (rows e_X, e_Y, e_Z as 3-tuples) from two signed directions of axes A, B (Appendix C; cA,
    cB their covariances as six symmetric entries), and the map L (three rows of six) from (d dA, d dB) to
    the small rotation of the frame."""
    wA, wB = weights_py(cA[0] + cA[3] + cA[5], cB[0] + cB[3] + cB[5])
    F = orthonormal_frame_py(dA, dB, wA, wB)
    R = [None, None, None]
    R[A] = F[0]
    R[B] = F[1]
    R[3 - A - B] = fast3.scale(_third_axis_sign(A, B), F[2])
    return tuple(R), frame_rotation_jacobian_py(F[0], F[1], wA, wB)


def _frame_from_three(d, V, axes):
    """Weighted orthogonal Procrustes of three signed directions onto the axes (rows of R)."""
    M = np.zeros((3, 3))
    w = []
    for dk, Vk, A in zip(d, V, axes, strict=True):
        tr = float(np.trace(Vk))
        wk = 1.0 / tr if tr > 0 else 1.0
        w.append(wk)
        M[:, A] = wk * dk
    U, _, Vt = np.linalg.svd(M)
    Q = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    R = Q.T
    H = np.zeros((3, 3))
    B = np.zeros((3, 3))
    for Vk, A, wk in zip(V, axes, w, strict=True):
        e = R[A]
        H += wk * (np.eye(3) - np.outer(e, e))
        X = np.array([[0.0, -e[2], e[1]], [e[2], 0.0, -e[0]], [-e[1], e[0], 0.0]])
        B += wk**2 * X @ Vk @ X.T
    Hi = inv3(H)
    return R, Hi @ B @ Hi


def _orthogonality(da, ca, db, cb, scale2):
    """Angle (degrees) between two directions (3-tuples) and |cos| in units of its standard deviation (ca,
    cb: covariances as six symmetric entries, scaled by scale2)."""
    c = fast3.dot(da, db)
    c = -1.0 if c < -1.0 else (1.0 if c > 1.0 else c)
    angle = math.degrees(math.acos(c))
    var = scale2 * (fast3.sym_quad(ca, db) + fast3.sym_quad(cb, da))
    z = abs(c) / math.sqrt(var) if var > 0 else (0.0 if abs(c) < 1e-12 else math.inf)
    return angle, z


# ----------------------------------------------------------------------------------------------------------
# Lines mode


def _solve_lines(problem, s):
    lines = problem.get("lines")
    if not isinstance(lines, dict):
        raise CalibrationError('The lines must be an object with line sets "x", "y" and optionally "z".')
    unknown = [k for k in lines if k not in SET_NAMES]
    if unknown:
        raise CalibrationError(f'Unknown line set "{unknown[0]}"; the sets are called "x", "y" and "z".')
    # --- issue 11 (line_test.py): excluded lines are parsed with the others, then left out of the solve.
    lines, excluded = line_test.split_exclusions(lines)
    # --- end issue 11
    sets = []
    for name in SET_NAMES:
        if name in lines and lines[name] is not None:
            ls = _parse_set(name, lines[name], s)
            if ls is not None:
                sets.append(ls)
    # --- issue 11
    if len(sets) >= 2:
        _check_duplicates(sets)
    sets, exclusions = line_test.drop_excluded(sets, excluded)
    # --- end issue 11
    if len(sets) < 2:
        raise CalibrationError(
            "Mark at least two line sets (for example x and y) with at least two lines each; the focal "
            "length and the camera orientation need two perpendicular directions."
        )
    mapping = _parse_axes(problem, [ls.name for ls in sets])
    marks = _pose_marks(problem, s)
    warnings = []

    # Noise (see the module docstring).
    noise_known = s.noise is not None
    noise_source = "given" if noise_known else None
    noise_px = s.noise
    noise_dof = None
    edge_prior_dof = None
    if not noise_known:
        if any(ls.has_edge for ls in sets):
            eps_e = np.concatenate([ls.eps[ls.is_edge] for ls in sets])
            k_e = np.concatenate([ls.count[ls.is_edge] for ls in sets])
            pooled = float(np.sqrt(np.sum(eps_e**2 * (k_e - 2)) / np.sum(k_e - 2)))
            # A line fitted to a few points has a poor noise estimate of its own (4 degrees of freedom for
            # six points): moderate them towards the common level (noise.py), as much as their spread allows.
            if s.noise_model == "paper":
                moderated, edge_prior_dof = eps_e, 0.0
            else:
                moderated, edge_prior_dof, _ = moderated_variances(eps_e**2, k_e - 2)
                moderated = np.sqrt(moderated)
            start = 0
            for ls in sets:
                k = int(ls.is_edge.sum())
                eps_l = np.full(len(ls), pooled)
                eps_l[ls.is_edge] = moderated[start : start + k]
                start += k
                ls.eps = eps_l
            noise_known = True
            noise_source = "estimated"
            noise_px = pooled
            noise_dof = float(np.sum(k_e - 2))
        else:
            for ls in sets:
                ls.eps = [1.0] * len(ls)

    if s.estimate_pp and len(sets) != 3:
        raise CalibrationError(
            "Estimating the principal point needs three line sets (x, y and z); mark a third set or "
            "turn estimate_principal_point off."
        )
    pp_given = s.pp.copy()
    if len(sets) == 2:
        # The principal point stays as given: the default origin can be fixed now, once.
        marks = (_origin_pixel(marks, sets, s),) + marks[1:]

    def solve_core():
        if s.estimate_pp:
            # The orthocentre of the three vanishing points starts the joint estimate of f, R and the
            # principal point, whose covariance then includes the principal point's uncertainty.
            s.pp = pp_given.copy()
            _estimate_principal_point(sets, s, noise_known)
        if len(sets) == 2:
            return _solve_two(sets, mapping, s, noise_known, _origin_pixel(marks, sets, s))
        return _solve_three(sets, mapping, s, noise_known)

    core = solve_core()
    # Beyond Appendix A (noise.py): an angular term per line, estimated from the residuals and adopted when
    # the data need it; then everything is solved again with those covariances.
    ratio, noise_model = _angular_noise(sets, s, core["f"], noise_known)
    if edge_prior_dof is not None:
        noise_model["edge_noise_prior_dof"] = edge_prior_dof if math.isfinite(edge_prior_dof) else None
    if ratio > 0:
        for ls in sets:
            ls.angular = np.full(len(ls), ratio)
            ls.batches = {}
        core = solve_core()

    # Noise scale a posteriori.
    extra_dof = 1 if ratio > 0 else 0
    if noise_known:
        scale2 = 1.0
        if extra_dof:
            noise_dof = noise_model["dof"] - extra_dof
        # --- issue 11 (line_test.py): a known noise level gives no tighter intervals than the lines' scatter.
        scale2, noise_dof = line_test.known_noise_scale(core, extra_dof, noise_model, warnings, noise_dof)
        # --- end issue 11
    elif core["dof"] > 0:
        scale2 = max(core["chi2"] / core["dof"], 1e-24)
        noise_source = "estimated"
        noise_px = math.sqrt(scale2)
        noise_dof = core["dof"] - extra_dof
        if core["dof"] < 3:
            warnings.append(
                f"The noise level ({noise_px:.2g} px) is estimated from only {core['dof']} redundant "
                "line(s), so the uncertainties are rough; mark more lines for a reliable interval."
            )
    else:
        scale2 = 1.0
        noise_source = "assumed"
        noise_px = 1.0
        warnings.append(
            "With only two lines per set the marking noise cannot be estimated, so 1 px is assumed and the "
            "uncertainties are only indicative; mark more lines or give line_noise_px."
        )

    # Three sets: the joint cost exceeds the sum of the separate vanishing-point costs by the misfit of the
    # orthogonality constraints, ~ chi2(orth_dof) when the model holds. A larger misfit means errors common
    # to all lines of a set (lens distortion, a wrong principal point, a scene that is not quite square)
    # that the residuals about each vanishing point cannot show; the covariances are then widened by the
    # moment estimate phi of that set-level excess beyond the 90% point of chi2(orth_dof).
    scale2_lines = scale2
    phi = 1.0
    interval_dof = noise_dof
    orth_dof = core["dof"] - core["sep_dof"] if "sep_dof" in core else 0
    # (Exact marks, with the noise estimated at round-off level, have no misfit to measure.)
    if orth_dof > 0 and scale2 > 1e-18 and s.noise_model != "paper":
        misfit = max(core["chi2"] - core["sep_chi2"], 0.0) / scale2
        phi = 1.0 + max(misfit - _chi2_quantile(0.90, orth_dof), 0.0) / orth_dof
        noise_model["orthogonality_misfit"] = misfit
        noise_model["orthogonality_dof"] = int(orth_dof)
        if phi > 1.0:
            scale2 = scale2 * phi
            # The set-level share phi - 1 of the variance rests on orth_dof degrees of freedom only: the
            # interval uses Student's t with the Welch-Satterthwaite degrees of freedom of the sum.
            lines_dof = noise_dof if noise_dof is not None else math.inf
            interval_dof = phi * phi / (1.0 / lines_dof + (phi - 1.0) ** 2 / orth_dof)
            noise_model["interval_dof"] = interval_dof
            warnings.append(
                f"The three sets are less consistent with perpendicular directions than their lines' noise "
                f"allows (misfit {misfit:.1f} for {orth_dof} degrees of freedom), so the uncertainties were "
                f"widened {math.sqrt(phi):.1f}-fold; lens distortion, an off-centre principal point or edges "
                "that are not quite square cause this."
            )
    noise_model["set_overdispersion"] = phi

    if s.focal is None and len(sets) == 2:
        # Eq. (18) is first order in the vanishing points; when one of them is within 3 sigma of infinity
        # its m3 may even change sign, f is not determined and V[f] is meaningless.
        for vp in core["vps"]:
            if _at_infinity_z(vp, scale2) < 3.0:
                raise CalibrationError(_undetermined_message(vp.set.name))
    f = core["f"]
    # Three sets return numpy arrays, two sets tuples: from here on plain floats.
    R = _rows(core["R"])
    var_f = scale2 * float(core["var_f"])
    std_f = math.sqrt(max(var_f, 0.0))
    if s.focal is None:
        if not std_f < f:
            weakest = min(core["vps"], key=lambda v: abs(v.mt[2]))
            raise CalibrationError(
                "The focal length is practically undetermined (its uncertainty exceeds its value) because "
                f"the {weakest.set.name} lines are nearly parallel in the image; give the focal length "
                f"(focal_px), or take the photo with the camera turned so that the {weakest.set.name} lines "
                "converge."
            )
        if std_f > 0.1 * f:
            warnings.append(
                f"The focal length is poorly determined (+-{100 * std_f / f:.0f}% at one sigma): the "
                "vanishing points are far from the image centre; lines that converge more strongly give a "
                "better estimate."
            )
    cov_w = [[scale2 * x for x in r] for r in _rows(core["cov_w"])]
    cx, cy = float(s.pp[0]), float(s.pp[1])
    t95 = t_quantile_975(interval_dof)

    result = {
        "mode": "lines",
        "image_size": [s.W, s.H],
        "principal_point": [cx, cy],
        "principal_point_source": s.pp_source,
        "focal_px": f,
        "focal_std_px": std_f,
        "focal_ci95_px": [f - t95 * std_f, f + t95 * std_f],
        "focal_source": "given" if s.focal is not None else "estimated",
        "focal_method": "given" if s.focal is not None else core["method"],
    }
    if core.get("pp_cov") is not None:
        C = scale2 * core["pp_cov"]
        result["principal_point_std_px"] = np.sqrt(np.maximum(np.diag(C), 0.0)).tolist()
        result["principal_point_covariance"] = C.tolist()

    # Vanishing points, oriented along the positive scene axis of their set.
    vp_out = {}
    for vp in core["vps"]:
        A, sign = mapping[vp.set.name]
        c11, c12, c13, c22, c23, c33 = vp.ct
        c11, c12, c13, c22, c23, c33 = (
            scale2 * c11,
            scale2 * c12,
            scale2 * c13,
            scale2 * c22,
            scale2 * c23,
            scale2 * c33,
        )
        vp_out[vp.set.name] = {
            "nvector": list(fast3.scale(core["signs"][vp.set.name] * sign, vp.mt)),
            "covariance": [[c11, c12, c13], [c12, c22, c23], [c13, c23, c33]],
            "image_px": image_point_py(vp.mt, cx, cy, f),
            "residual_rms_px": _rms_residual_px(vp, s.pp, f),
            "line_count": len(vp.set),
            "axis": ("+" if sign > 0 else "-") + AXIS_NAMES[A],
        }
    result["vanishing_points"] = vp_out

    # Orthogonality of the X and Y (else the first two) sets, and a warning for any inconsistent pair.
    vps = core["vps"]
    dirs = {vp.set.name: fast3.scale(core["signs"][vp.set.name], vp.mt) for vp in vps}
    pairs = [(vps[i], vps[j]) for i in range(len(vps)) for j in range(i + 1, len(vps))]
    ortho = {}
    for a, b in pairs:
        ang, z = _orthogonality(dirs[a.set.name], a.ct, dirs[b.set.name], b.ct, scale2_lines)
        ortho[a.set.name + b.set.name] = {"angle_deg": ang, "z": z}
        # (With the noise estimated at round-off level, from exact marks, z is round-off over round-off.)
        if z > 3.0 and scale2_lines > 1e-18 and not (len(vps) == 2 and s.focal is None):
            warnings.append(
                f"The {a.set.name} and {b.set.name} lines are not consistent with perpendicular directions "
                f"(angle {ang:.1f} deg, {z:.1f} sigma); check that the two sets are perpendicular in the "
                "scene and that each set's lines are parallel in the scene."
            )
    first = ortho[vps[0].set.name + vps[1].set.name]
    result["orthogonality_deg"] = first["angle_deg"]
    result["orthogonality_z"] = first["z"]
    if len(vps) == 3:
        result["orthogonality"] = ortho

    result["noise_px"] = noise_px
    result["noise_source"] = noise_source
    result["noise_dof"] = None if noise_dof is None else int(noise_dof)
    noise_model["endpoint_noise_px"] = noise_px
    noise_model["angular_noise_deg"] = angular_noise_deg(scale2 * ratio)
    result["noise_model"] = noise_model

    # --- issue 11 (line_test.py): every line tested against its set's vanishing point; warnings count lines
    # as the user does.
    result["line_tests"] = line_test.line_tests(
        exclusions,
        sets,
        core["vps"],
        s.pp,
        f,
        {
            "known": noise_known,
            "given": s.noise,
            "pooled": noise_px if noise_known and s.noise is None else None,
            "prior_dof": edge_prior_dof,
            "inflated": noise_model.get("line_noise_inflation", 1.0) > 1.0,
            "extra_dof": extra_dof,
        },
        warnings,
    )
    for name, (sg, against) in list(core["against"].items()):
        core["against"][name] = (sg, [exclusions.original_index(name, int(i)) for i in against])
    # --- end issue 11

    # Only the drawn set's sign comes from the drawing direction; mixed directions there leave its axis to a
    # vote that the user may not have meant.
    for name, (_, against) in core["against"].items():
        if against:
            idx = ", ".join(str(int(i) + 1) for i in against[:12])
            if len(against) > 12:
                idx += f" and {len(against) - 12} more"
            warnings.append(
                f"Line(s) {idx} of the {name} set are drawn the opposite way to the others; the {name} set "
                f"sets the direction of its axis by the majority of its lines, so draw them all towards the "
                "positive axis (or flip the axis)."
            )

    def cov_params():
        out = np.zeros((6, 6))
        if core.get("cov_fwp") is not None:
            out[:] = scale2 * np.asarray(core["cov_fwp"])
        else:
            out[:4, :4] = scale2 * np.asarray(core["cov_fw"])
        return out

    _pose_lines(marks, s, sets, mapping, f, R, cov_w, result, warnings, cov_params, 0.5 * noise_px**2)
    result["warnings"] = warnings + core["warnings"]
    return result


def _rows(M):
    """A 3x3 (or k x k) matrix, numpy or nested sequences, as a tuple of row tuples of floats."""
    if isinstance(M, np.ndarray):
        return tuple(tuple(r) for r in M.tolist())
    if type(M) is tuple and type(M[0]) is tuple and type(M[0][0]) is float:
        return M
    return tuple(tuple(float(x) for x in r) for r in M)


def _solve_two(sets, mapping, s, noise_known, origin_px, reference=None):
    """f (Eq. 17) and R (Appendix C) from two sets. origin_px (2,) pixels: the pose origin, which fixes the
    remaining axis sign of an X-Y pair. ``reference`` (signs, vps, f_ref), optional: the signs decided on
    these sets' vanishing points at f_ref by the caller (three sets, the best pair), carried over.
    All 3x3 algebra in plain floats (fast3): R as three row tuples, cov_w (3x3) and cov_fw (4x4, over f and
    the small rotation w) as nested tuples."""
    sa, sb = sets
    f_start = s.focal if s.focal is not None else s.size
    if s.focal is None:
        f, a, b = _solve_pair_focal(sa, sb, s, noise_known, f_start)
        var_f = focal_variance_py(a.mt, a.ct, b.mt, b.ct, f)
        method = "eq17"
    else:
        f = s.focal
        a, b = _vanishing_points([sa, sb], s.pp, f, s.weighting)
        _check_distinct_vps(a, b)
        var_f = 0.0
        method = "given"
    if reference is None:
        signs, against = _default_signs([a, b], mapping, s.pp, f, origin_px)
    else:
        ref_signs, ref_vps, f_ref = reference
        signs, against = dict(ref_signs), {}
        for vp in (a, b):
            old = next(v for v in ref_vps if v.set is vp.set)
            if fast3.dot(vp.mt, rescale_point_py(old.mt, f_ref, f)) < 0:
                signs[vp.set.name] = -signs[vp.set.name]
    sign_a, sign_b = signs[sa.name], signs[sb.name]
    A, ta = mapping[sa.name]
    B, tb = mapping[sb.name]
    ka, kb = ta * sign_a, tb * sign_b
    R, L = _frame_from_two(fast3.scale(ka, a.mt), a.ct, fast3.scale(kb, b.mt), b.ct, A, B)
    # Linear map M (4 x 6) from the two vanishing points (as estimated, m3 >= 0) to (f, w): w = L S dm with
    # S the signs of the two directions.
    LS = [(ka * r[0], ka * r[1], ka * r[2], kb * r[3], kb * r[4], kb * r[5]) for r in L]
    if s.focal is None:
        # f depends on both vanishing points, so the directions rescaled to f are correlated: with
        # df = g . dm (Eq. 17) a direction moves by dm + P_m z m3 / f df (Eq. 16 at f_hat = f), so the
        # rotation rows are L S (I + a G^T) = L S + (L S a) G^T.
        g1, g2 = focal_gradient_py(a.mt, b.mt, f)
        G = g1 + g2
        (p1, p2, p3), (q1, q2, q3) = a.mt, b.mt
        ka3, kb3 = p3 / f, q3 / f
        v0, v1, v2 = -p3 * p1 * ka3, -p3 * p2 * ka3, (1.0 - p3 * p3) * ka3
        v3, v4, v5 = -q3 * q1 * kb3, -q3 * q2 * kb3, (1.0 - q3 * q3) * kb3
        G0, G1, G2, G3, G4, G5 = G
        rows = [G]
        for r0, r1, r2, r3, r4, r5 in LS:
            ra = r0 * v0 + r1 * v1 + r2 * v2 + r3 * v3 + r4 * v4 + r5 * v5
            rows.append((r0 + ra * G0, r1 + ra * G1, r2 + ra * G2, r3 + ra * G3, r4 + ra * G4, r5 + ra * G5))
    else:
        rows = [(0.0,) * 6] + LS
    cov_fw = _sandwich_blocks(rows, a.ct, b.ct)
    cov_w = tuple(r[1:] for r in cov_fw[1:])
    return {
        "f": f,
        "R": R,
        "var_f": var_f,
        "cov_w": cov_w,
        "cov_fw": cov_fw,
        "vps": [a, b],
        "method": method,
        "chi2": a.chi2 + b.chi2,
        "dof": len(sa) + len(sb) - 4,
        "signs": {sa.name: sign_a, sb.name: sign_b},
        "against": against,
        "warnings": [],
    }


def _sandwich_blocks(M, ca, cb):
    """M C M^T (k x k, nested tuples) for M with k rows of six and C = diag(CA, CB), two symmetric 3x3
    blocks given by their six entries."""
    a11, a12, a13, a22, a23, a33 = ca
    b11, b12, b13, b22, b23, b33 = cb
    P = []
    for r0, r1, r2, r3, r4, r5 in M:
        P.append(
            (
                a11 * r0 + a12 * r1 + a13 * r2,
                a12 * r0 + a22 * r1 + a23 * r2,
                a13 * r0 + a23 * r1 + a33 * r2,
                b11 * r3 + b12 * r4 + b13 * r5,
                b12 * r3 + b22 * r4 + b23 * r5,
                b13 * r3 + b23 * r4 + b33 * r5,
            )
        )
    k = len(M)
    out = [[0.0] * k for _ in range(k)]
    for i in range(k):
        p0, p1, p2, p3, p4, p5 = P[i]
        for j in range(i, k):
            q0, q1, q2, q3, q4, q5 = M[j]
            out[i][j] = out[j][i] = p0 * q0 + p1 * q1 + p2 * q2 + p3 * q3 + p4 * q4 + p5 * q5
    return tuple(tuple(r) for r in out)


def _rescaled_cov(m, V, f_old, f_new):
    """Covariance of N[diag(1, 1, k) m] (Eq. 16, k = f_new / f_old) to first order."""
    k = f_new / f_old
    q = np.array([m[0], m[1], k * m[2]])
    nq = np.linalg.norm(q)
    mq = q / nq
    J = (np.eye(3) - np.outer(mq, mq)) @ np.diag([1.0, 1.0, k]) / nq
    return J @ V @ J.T


def _solve_three(sets, mapping, s, noise_known):
    local_warnings = []
    f_hat = s.focal if s.focal is not None else s.size
    vps = _vanishing_points(sets, s.pp, f_hat, s.weighting)
    signs, against = _default_signs(vps, mapping, s.pp, f_hat)
    axes = [mapping[vp.set.name][0] for vp in vps]
    tsign = [mapping[vp.set.name][1] for vp in vps]
    if tsign[0] * tsign[1] * tsign[2] < 0:
        # The defaults are right-handed, so the user's axes signs made the frame left-handed. Reverse one set
        # the user did not reverse: the remaining (derived) set, else the drawn one, so that Z stays up.
        drawn, vertical, remaining = _sign_roles([vp.set.name for vp in vps], mapping)
        candidates = [n for n in (remaining, drawn, vertical) if mapping[n][1] > 0] or [remaining]
        name = candidates[0]
        signs[name] = -signs[name]
        if name in against:
            sg, ag = against[name]
            against[name] = (-sg, ag)
        local_warnings.append(
            f"The axes signs make the three sets a left-handed frame, so the {name} set was also reversed "
            "to keep the frame right-handed (Z = X x Y); reverse two axes, or none, to silence this."
        )
    d = [tsign[i] * signs[vp.set.name] * vp.m for i, vp in enumerate(vps)]
    # Initial f: the pair with the smallest V[f] (Eq. 18), evaluated at that pair's f.
    if s.focal is None:
        best = None
        first_err = None
        for i, j in ((0, 1), (0, 2), (1, 2)):
            a, b = vps[i], vps[j]
            try:
                fp = _focal_pair(a, b, f_hat, _scale_hint([a, b], s, noise_known))
            except CalibrationError as err:
                first_err = first_err or err
                continue
            ma = rescale_point_nvectors(a.m, f_hat, fp)
            mb = rescale_point_nvectors(b.m, f_hat, fp)
            var = focal_variance(
                ma, _rescaled_cov(a.m, a.cov, f_hat, fp), mb, _rescaled_cov(b.m, b.cov, f_hat, fp), fp
            )
            if best is None or var < best[0]:
                best = (var, fp, i, j)
        if best is None:
            raise first_err
        f0 = best[1]
    else:
        f0 = s.focal
    if not s.joint and not s.estimate_pp:
        total = sum(len(ls) for ls in sets)
        if s.focal is None:
            # The paper's way: f and R from the pair with the smallest V[f]; the third set is checked only.
            i, j = best[2], best[3]
            core = _solve_two(
                [sets[i], sets[j]], mapping, s, noise_known, None, reference=(signs, vps, f_hat)
            )
            f = core["f"]
            vps_f = _vanishing_points(sets, s.pp, f, s.weighting)
            _align_signs(vps, vps_f, f_hat, f, signs, against)
            core.update(
                vps=vps_f,
                method="eq17_best_pair",
                chi2=sum(v.chi2 for v in vps_f),
                dof=total - 6,
                signs=signs,
                against=against,
                warnings=local_warnings,
            )
            return core
        f = s.focal
        vps_f = _vanishing_points(sets, s.pp, f, s.weighting)
        _align_signs(vps, vps_f, f_hat, f, signs, against)
        d_f = [tsign[k] * signs[vp.set.name] * vp.m for k, vp in enumerate(vps_f)]
        R, cov_w = _frame_from_three(d_f, [v.cov for v in vps_f], axes)
        cov_fw = np.zeros((4, 4))
        cov_fw[1:, 1:] = cov_w
        return {
            "f": f,
            "R": R,
            "var_f": 0.0,
            "cov_w": cov_w,
            "cov_fw": cov_fw,
            "vps": vps_f,
            "method": "given",
            "chi2": sum(v.chi2 for v in vps_f),
            "dof": total - 6,
            "signs": signs,
            "against": against,
            "warnings": local_warnings,
        }
    d0 = [rescale_point_nvectors(dk, f_hat, f0) for dk in d]
    V0 = [_rescaled_cov(vp.m, vp.cov, f_hat, f0) for vp in vps]
    R0, _ = _frame_from_three(d0, V0, axes)
    geometry = tuple(np.concatenate([getattr(ls, k) for ls in sets]) for k in _GEOMETRY)
    set_index = np.concatenate([np.full(len(ls), axes[i]) for i, ls in enumerate(sets)])
    f, R, cov, cost, dof, pp = solve_orthogonal_sets(
        geometry,
        set_index,
        R0,
        f0,
        s.pp,
        focal_known=s.focal is not None,
        estimate_principal_point=s.estimate_pp,
    )
    if not (0 < f < 1e7 * s.size):
        raise CalibrationError(_undetermined_message(min(vps, key=lambda v: abs(v.m[2])).set.name))
    pp_cov = None
    if s.estimate_pp:
        _check_estimated_principal_point(pp, s)
        s.pp = pp
        pp_cov = cov[-2:, -2:]
    vps_f = _vanishing_points(
        sets, s.pp, f, s.weighting, [rescale_point_nvectors(vp.m, f_hat, f) for vp in vps]
    )
    _align_signs(vps, vps_f, f_hat, f, signs, against)
    i0 = 1 if s.focal is None else 0
    var_f = cov[0, 0] if s.focal is None else 0.0
    cov_w = cov[i0 : i0 + 3, i0 : i0 + 3]
    cov_fw = np.zeros((4, 4))
    cov_fw[4 - (3 + i0) :, 4 - (3 + i0) :] = cov[: 3 + i0, : 3 + i0]
    cov_fwp = None
    if s.estimate_pp:
        cov_fwp = np.zeros((6, 6))
        cov_fwp[1 - i0 :, 1 - i0 :] = cov
    return {
        "f": f,
        "R": R,
        "var_f": var_f,
        "cov_w": cov_w,
        "vps": vps_f,
        "method": "joint3",
        "chi2": cost,
        "dof": dof,
        "signs": signs,
        "against": against,
        "warnings": local_warnings,
        "sep_chi2": sum(v.chi2 for v in vps_f),
        "sep_dof": sum(len(ls) for ls in sets) - 6,
        "pp_cov": pp_cov,
        "cov_fw": cov_fw,
        "cov_fwp": cov_fwp,
    }


def _align_signs(vps_old, vps_new, f_old, f_new, signs, against):
    """Keep each set's drawn sign attached to the same direction after re-solving at another f (the
    intersection returns m3 >= 0, which can flip for a vanishing point near infinity)."""
    for old, new in zip(vps_old, vps_new, strict=True):
        if fast3.dot(new.mt, rescale_point_py(old.mt, f_old, f_new)) < 0:
            name = new.set.name
            signs[name] = -signs[name]
            if name in against:
                sg, ag = against[name]
                against[name] = (-sg, ag)


def _check_estimated_principal_point(p, s):
    if not (-0.5 * s.W <= p[0] <= 1.5 * s.W and -0.5 * s.H <= p[1] <= 1.5 * s.H):
        raise CalibrationError(
            f"The principal point from the three vanishing points ({p[0]:.0f}, {p[1]:.0f}) lies far "
            "outside the image, so the vanishing points are too uncertain; turn estimate_principal_point "
            "off."
        )


def _estimate_principal_point(sets, s, noise_known):
    """Initial principal point: the orthocentre of the three vanishing points (principal_point.py), re-solved
    twice with the line N-vectors at the new principal point and focal length. Sets s.pp; the joint solver
    then refines it together with f and R."""
    f = s.focal if s.focal is not None else s.size
    pp = s.pp.copy()
    for _ in range(3):
        vps = _vanishing_points(sets, pp, f, s.weighting)
        v = []
        cv = []
        for vp in vps:
            if abs(vp.m[2]) < 1e-9 or _at_infinity_z(vp, _scale_hint(vps, s, noise_known)) < 3.0:
                raise CalibrationError(
                    f"The principal point cannot be estimated because the {vp.set.name} lines are (nearly) "
                    "parallel in the image; turn estimate_principal_point off, or use a view in which all "
                    "three sets converge."
                )
            px, c = vanishing_point_pixel_covariance(vp.m, vp.cov, pp, f)
            v.append(px)
            cv.append(c)
        p, f_new, _ = principal_point_from_vanishing_points(np.array(v), np.array(cv))
        _check_estimated_principal_point(p, s)
        pp, f = p, (s.focal if s.focal is not None else f_new)
    s.pp = pp
    s.pp_source = "estimated"


def _ray(px, pp, f):
    """N-vector of one pixel, Eq. (10), as a 3-tuple."""
    x, y = float(px[0]) - float(pp[0]), float(px[1]) - float(pp[1])
    k = 1.0 / math.sqrt(x * x + y * y + f * f)
    return (x * k, y * k, f * k)


def _default_origin(seg1, seg2, s):
    """Pixel where the first lines of the first two sets meet (homogeneous pixel coordinates); the principal
    point when they are parallel in the image or meet absurdly far away."""
    x1, y1, x2, y2 = seg1
    u1, v1, u2, v2 = seg2
    a = (y1 - y2, x2 - x1, x1 * y2 - x2 * y1)
    b = (v1 - v2, u2 - u1, u1 * v2 - u2 * v1)
    w = a[0] * b[1] - a[1] * b[0]
    x = a[1] * b[2] - a[2] * b[1]
    y = a[2] * b[0] - a[0] * b[2]
    limit = 100 * s.size
    if w == 0 or abs(x / w - s.cx) > limit or abs(y / w - s.cy) > limit:
        return (s.cx, s.cy)
    return (x / w, y / w)


def _position(R, f, pp, origin_px, q_px, C, distance):
    """Eq. (9) and Eq. (5): (h (3,), r0) for the rotation R, focal length f and principal point pp."""
    m_o = _ray(origin_px, pp, f)
    m_q = _ray(q_px, pp, f)
    r0 = origin_distance_py(m_o, m_q, R[C], distance)
    return camera_position_py(R, m_o, r0), r0


def _position_covariance(R, f, pp, origin_px, q_px, C, distance, cov_params, point_var):
    """First-order covariance (4, 4) of (h, r0) by central differences over p = (f, w (3), c_x, c_y,
    origin (2), point (2)) with covariance diag(cov_params (6, 6), point_var I4), Eqs. (5), (9) evaluated
    for all perturbations at once. The marked origin and scale point are taken to carry the same isotropic
    noise as the line endpoints."""
    Cp = np.zeros((10, 10))
    Cp[:6, :6] = cov_params
    Cp[6:, 6:] = point_var * np.eye(4)
    steps = np.sqrt(np.maximum(np.diag(Cp), 0.0)) * 1e-3
    D = np.concatenate([np.diag(steps), -np.diag(steps)])  # (20, 10)
    w = D[:, 1:4]
    K = np.zeros((20, 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    # exp([w]x) to second order: the steps are ~1e-3 sigma, far below where the cubic term matters.
    Rs = R @ (np.eye(3) + K + 0.5 * K @ K).transpose(0, 2, 1)
    fs = f + D[:, 0]
    pps = pp + D[:, 4:6]

    def rays(px):
        r = np.empty((20, 3))
        r[:, :2] = px - pps
        r[:, 2] = fs
        return r / np.sqrt(np.einsum("ai,ai->a", r, r))[:, None]

    m_o = rays(origin_px + D[:, 6:8])
    m_q = rays(q_px + D[:, 8:10])
    e3 = Rs[:, C]
    a = np.einsum("ai,ai->a", m_o, e3)
    b = np.einsum("ai,ai->a", m_q, e3)
    den = np.linalg.norm(a[:, None] * m_q - b[:, None] * m_o, axis=1)
    r0 = np.abs(b) * distance / den
    h = -r0[:, None] * np.einsum("aij,aj->ai", Rs, m_o)
    val = np.column_stack([h, r0])
    J = np.zeros((4, 10))
    nz = steps > 0
    J[:, nz] = ((val[:10] - val[10:]) / (2 * np.where(nz, steps, 1.0))[:, None]).T[:, nz]
    return J @ Cp @ J.T


def _pose_marks(problem, s):
    """The marked pose references: (origin_px (2,) or None, scale point q_px (2,) or None, distance or
    None), validated. None for the origin means the default (``_default_origin``)."""
    scale = problem.get("scale")
    origin_px = None
    distance = None
    q_px = None
    if scale is not None:
        if not isinstance(scale, dict):
            raise CalibrationError(
                'The scale must be an object {"origin": [x, y], "point": [x, y], "distance": d}.'
            )
        if scale.get("origin") is not None:
            origin_px = _point(scale["origin"], "scale.origin")
        if scale.get("point") is None or scale.get("distance") is None:
            raise CalibrationError("The scale needs a point and its distance from the origin in scene units.")
        q_px = _point(scale["point"], "scale.point")
        distance = _number(scale["distance"], "scale.distance", positive=True)
        _check_extent(q_px, s, "scale.point")
    if origin_px is None and problem.get("origin") is not None:
        origin_px = _point(problem["origin"], "origin")
    if origin_px is not None:
        _check_extent(origin_px, s, "The origin")
    return origin_px, q_px, distance


def _origin_pixel(marks, sets, s):
    """The pose origin: the marked one, else the crossing of the first lines of the first two sets."""
    origin_px = marks[0]
    if origin_px is None:
        origin_px = _default_origin(sets[0].first_end(), sets[1].first_end(), s)
        _check_extent(origin_px, s, "The origin")
    return origin_px


def _pose_lines(marks, s, sets, mapping, f, R, cov_w, result, warnings, cov_params, point_var):
    """The pose part of a lines-mode result. R: rows (3-tuples); cov_w: 3x3 nested lists (scaled);
    cov_params: a function returning the (6, 6) covariance of (f, w, principal point), needed only with a
    scale."""
    _, q_px, distance = marks
    origin_px = _origin_pixel(marks, sets, s)
    cx, cy = float(s.pp[0]), float(s.pp[1])
    m_o = _ray(origin_px, s.pp, f)
    A = mapping[sets[0].name][0]
    B = mapping[sets[1].name][0]
    C = 3 - A - B
    if q_px is not None:
        h, r0 = _position(R, f, s.pp, origin_px, q_px, C, distance)
        ch = _position_covariance(
            np.array(R),
            f,
            s.pp,
            np.asarray(origin_px, dtype=float),
            q_px,
            C,
            distance,
            cov_params(),
            point_var,
        )
        result["camera_position"] = list(h)
        result["camera_distance"] = r0
        result["camera_position_std"] = np.sqrt(np.maximum(np.diag(ch)[:3], 0.0)).tolist()
        result["camera_distance_std"] = math.sqrt(max(ch[3, 3], 0.0))
        axis_length = distance
        h_display = h
    else:
        result["camera_position"] = None
        result["camera_distance"] = None
        result["camera_position_std"] = None
        result["camera_distance_std"] = None
        axis_length = 1.0
        h_display = camera_position_py(R, m_o, PLACEHOLDER_DISTANCE)
        warnings.append(
            "No scale is given, so the camera is placed at distance 10 from the origin; add a scale "
            "reference (a second point at a known distance) to fix the camera position."
        )
    rows = [list(r) for r in R]
    result["rotation"] = rows
    result["axes_camera"] = [list(r) for r in R]
    result["rotation_std_deg"] = axis_angle_std_deg_py(R, cov_w)
    result["camera_matrix_world"] = blender_matrix_world_py(R, h_display)
    result["horizon"] = {"nvector": list(R[2])}
    result["origin_px"] = [float(origin_px[0]), float(origin_px[1])]
    L = axis_length
    pts = ((0.0, 0.0, 0.0), (L, 0.0, 0.0), (0.0, L, 0.0), (0.0, 0.0, L))
    result["board_points_px"] = project_scene_points_py(R, h_display, f, cx, cy, pts)
    result["board_axis_length"] = axis_length


# ----------------------------------------------------------------------------------------------------------
# Grid mode


def _solve_grid(problem, s):
    grid = problem.get("grid")
    if not isinstance(grid, dict):
        raise CalibrationError('The grid must be an object {"points": [[x, y] x 9], "square_size": size}.')
    pts = grid.get("points")
    if not isinstance(pts, (list, tuple)) or len(pts) != 9:
        raise CalibrationError(
            "A grid needs exactly nine points P1..P9 (clockwise from the top-left, P9 in the middle)."
        )
    P = np.array([_point(p, f"Grid point P{i + 1}") for i, p in enumerate(pts)])
    _check_extent(P, s, "A grid point")
    d = np.hypot(P[:, None, 0] - P[None, :, 0], P[:, None, 1] - P[None, :, 1])
    np.fill_diagonal(d, np.inf)
    if d.min() < 1e-6:
        i, j = np.unravel_index(np.argmin(d), d.shape)
        raise CalibrationError(
            f"Grid points P{min(i, j) + 1} and P{max(i, j) + 1} coincide; place each of "
            "the nine points on its own board corner."
        )
    sq = grid.get("square_size", 1.0)
    sq = 1.0 if sq is None else _number(sq, "grid.square_size", positive=True)
    try:
        from . import grid as grid_module
    except ImportError as err:
        raise CalibrationError(
            "Grid mode is not available in this version; mark the board as line sets instead."
        ) from err
    solve_grid = getattr(grid_module, "solve_grid", None)
    if solve_grid is None:
        raise CalibrationError(
            "Grid mode is not available in this version; mark the board as line sets instead."
        )
    out = solve_grid(
        P, s.pp.copy(), (s.W, s.H), sq, s.noise, s.focal, correction=s.grid_correction, weighting=s.weighting
    )
    return _complete_grid_result(out, s, sq)


def _complete_grid_result(out, s, square_size):
    res = dict(out)
    res["mode"] = "grid"
    res["image_size"] = [s.W, s.H]
    res.setdefault("principal_point", s.pp.tolist())
    res.setdefault("principal_point_source", s.pp_source)
    f = float(res["focal_px"])
    std = float(res.get("focal_std_px") or 0.0)
    res["focal_std_px"] = std
    res.setdefault("focal_ci95_px", [f - Z95 * std, f + Z95 * std])
    res.setdefault("focal_source", "given" if s.focal is not None else "estimated")
    R = np.asarray(res["rotation"], dtype=float)
    res["rotation"] = R.tolist()
    res.setdefault("axes_camera", [R[0].tolist(), R[1].tolist(), R[2].tolist()])
    res.setdefault("horizon", {"nvector": R[2].tolist()})
    warnings = list(res.get("warnings") or [])
    h = res.get("camera_position")
    if h is None:
        h = camera_position(
            R,
            point_nvectors(np.asarray(res.get("origin_px", s.pp), float).reshape(1, 2), s.pp, f)[0],
            PLACEHOLDER_DISTANCE,
        )
    h = np.asarray(h, dtype=float)
    res.setdefault("camera_matrix_world", blender_matrix_world(R, h).tolist())
    if "board_points_px" not in res:
        gx = np.array([-1, 0, 1, 1, 1, 0, -1, -1, 0], dtype=float) * square_size
        gy = np.array([1, 1, 1, 0, -1, -1, -1, 0, 0], dtype=float) * square_size
        board = np.column_stack([gx, gy, np.zeros(9)])
        res["board_points_px"] = project_scene_points(R, h, f, s.pp, board)
    res["warnings"] = warnings
    return res


# ----------------------------------------------------------------------------------------------------------
# Front door


class _NonFinite(Exception):
    pass


def _plain_floats(x):
    """True when x is a non-empty list of plain floats and ints whose sum is finite (NaN and inf propagate
    into the sum; finite values here are far from overflow); raises _NonFinite when that sum is not finite.
    A plain float sum means plain float and int elements only: numpy scalars give numpy sums."""
    if x and type(x[0]) is float:
        try:
            total = sum(x)
        except TypeError:
            return False
        if type(total) is float:
            if total - total != 0.0:
                raise _NonFinite
            return True
    return False


def _plain_finite(x):
    """True when x holds plain Python values only (dicts, lists, str, int, bool, None, float), raising
    _NonFinite for a NaN or infinity among them; False at the first value that needs converting (numpy,
    tuples), which _finalize then handles. The same checks as _finalize (lists of plain floats through their
    sums), walked with a stack instead of a call per container: the result of a live solve is all plain."""
    stack = [x]
    pop = stack.pop
    extend = stack.extend
    while stack:
        v = pop()
        t = type(v)
        if t is float:
            if v - v != 0.0:
                raise _NonFinite
        elif t is dict:
            extend(v.values())
        elif t is list:
            if v and type(v[0]) is float:
                try:
                    total = sum(v)
                except TypeError:
                    extend(v)
                    continue
                if type(total) is not float:
                    return False
                if total - total != 0.0:
                    raise _NonFinite
            else:
                extend(v)
        elif not (v is None or t is str or t is int or t is bool):
            return False
    return True


def _finalize(x):
    """The result as plain Python values (numpy arrays and scalars converted), raising _NonFinite for any
    NaN or infinity (a float v is finite exactly when v - v == 0). Containers that need no conversion are
    returned as they are; lists of plain floats, and lists of such rows, are checked through their sums,
    which keeps this pass cheap for the live sidebar."""
    t = type(x)
    if t is float:
        if x - x != 0.0:
            raise _NonFinite
        return x
    if t is dict:
        changed = None
        for k, v in x.items():
            tv = type(v)
            if tv is float:
                if v - v != 0.0:
                    raise _NonFinite
                continue
            if v is None or tv is str or tv is int or tv is bool:
                continue
            if tv is list and _plain_floats(v):
                continue
            w = _finalize(v)
            if w is not v:
                if changed is None:
                    changed = {}
                changed[k] = w
        if changed is None:
            return x
        return {k: changed.get(k, v) for k, v in x.items()}
    if t is list:
        if not x:
            return x
        t0 = type(x[0])
        if t0 is float:
            if _plain_floats(x):
                return x
        elif t0 is list:
            for r in x:
                if not (type(r) is list and _plain_floats(r)):
                    break
            else:
                return x
        elif t0 is int:
            if all(type(v) is int for v in x):
                return x
        elif t0 is str:
            if all(type(v) is str for v in x):
                return x
        out = [_finalize(v) for v in x]
        return x if all(a is b for a, b in zip(out, x, strict=True)) else out
    if x is None or t is int or t is str or t is bool:
        return x
    if isinstance(x, np.ndarray):
        return _finalize(x.tolist())
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer, int)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        return _finalize(float(x))
    if t is tuple:
        return _finalize(list(x))
    return x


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


_DEGENERATE = (
    "The marks give a degenerate geometry that cannot be solved; move the lines so that each set "
    "spreads across the image and the sets run in clearly different directions."
)


def solve_problem(problem):
    """Solve a calibration problem (docs/problem-schema.md) and return the result dict.

    problem: dict with "image_size" and either "lines" (two or three orthogonal sets) or "grid" (nine
    points). Returns a dict of plain Python numbers, lists and strings, all finite. Raises CalibrationError
    with a sentence for the user for every input that cannot be used.
    """
    if not isinstance(problem, dict):
        raise CalibrationError("The problem must be a JSON object with image_size and lines or grid.")
    problem = _lists_from_arrays(problem)
    coefficients = parse_lens_distortion(problem.get("lens_distortion"))
    if coefficients is not None:
        return solve_with_lens_distortion(problem, coefficients, _solve_pinhole)
    return _solve_pinhole(problem)


def _solve_pinhole(problem):
    """solve_problem for marks on a pinhole image (problem already converted by _lists_from_arrays)."""
    with np.errstate(all="ignore"):
        try:
            s = _parse_settings(problem)
            has_lines = problem.get("lines") is not None
            has_grid = problem.get("grid") is not None
            if has_lines and has_grid:
                raise CalibrationError("The problem has both lines and grid; give one of them.")
            if has_lines:
                result = _solve_lines(problem, s)
            elif has_grid:
                result = _solve_grid(problem, s)
            else:
                raise CalibrationError(
                    "The problem has no marks; give line sets (lines) or the nine grid points (grid)."
                )
        except (np.linalg.LinAlgError, ZeroDivisionError, OverflowError, FloatingPointError) as err:
            raise CalibrationError(_DEGENERATE) from err
    try:
        return result if _plain_finite(result) else _finalize(result)
    except _NonFinite:
        raise CalibrationError(_DEGENERATE) from None


# ----------------------------------------------------------------------------------------------------------
# Fusion over images and relative motion


def _result_focal(r, i):
    if not isinstance(r, dict):
        raise CalibrationError(f"Result {i + 1} is not a calibration result object.")
    f = r.get("focal_px")
    sd = r.get("focal_std_px")
    if not (_is_number(f) and _is_number(sd)):
        raise CalibrationError(f"Result {i + 1} has no focal_px and focal_std_px.")
    return float(f), float(sd)


def fuse_results(results):
    """Optimal fusion of the focal lengths of several results, Prop. 4 (Eqs. 19-20) and Eq. (21).

    results: list of result dicts (solve_problem outputs) of the same camera and image size. Results whose
    focal length was given are skipped with a warning. chi2 = sum (f_a - f_bar)^2 / V[f_a] is
    ~ chi2(count - 1) when the variances are right. Eq. (20) trusts the inputs' variances; Eq. (21) measures
    the scatter of the f_a and needs no noise level. When any input's noise level was estimated rather than
    given (noise_source != "given"), or chi2 is improbably large (beyond its 99% point), the reported
    focal_std_px is the larger of the two ("std_source" says which, both are kept), and the interval uses
    Student's t with count - 1 degrees of freedom when it is Eq. (21).
    Returns {"focal_px", "focal_std_px", "focal_ci95_px", "focal_std_apriori_px" (Eq. 20),
    "focal_std_aposteriori_px" (Eq. 21), "std_source" ("eq20" | "eq21"), "count", "chi2", "chi2_dof",
    "warnings"}.
    """
    if not isinstance(results, (list, tuple)) or len(results) == 0:
        raise CalibrationError("Fusing needs at least one calibration result.")
    warnings = []
    fs, vs, sizes = [], [], set()
    estimated = False
    for i, r in enumerate(results):
        f, sd = _result_focal(r, i)
        if r.get("focal_source") == "given":
            warnings.append(f"Result {i + 1} has a given focal length, not a measured one; it was skipped.")
            continue
        if not (math.isfinite(f) and f > 0 and math.isfinite(sd) and sd > 0):
            raise CalibrationError(f"Result {i + 1} has no usable focal length and uncertainty.")
        size = r.get("image_size")
        if isinstance(size, (list, tuple)) and len(size) == 2:
            sizes.add((float(size[0]), float(size[1])))
        estimated = estimated or r.get("noise_source") != "given"
        fs.append(f)
        vs.append(sd * sd)
    if not fs:
        raise CalibrationError("None of the results has an estimated focal length to fuse.")
    if len(sizes) > 1:
        raise CalibrationError(
            "The results come from images of different sizes, so their focal lengths in pixels cannot be "
            "fused; fuse only images of the same size taken with the same lens setting."
        )
    f_bar, var_bar, var_post = fuse_focal_lengths(fs, vs)
    std_prior = math.sqrt(var_bar)
    std_post = math.sqrt(var_post)
    chi2 = float(sum((f - f_bar) ** 2 / v for f, v in zip(fs, vs, strict=True)))
    k = len(fs) - 1
    large = k >= 1 and chi2 > _chi2_quantile(0.99, k)
    if large:
        warnings.append(
            f"The images disagree more than their intervals allow: chi2 = {chi2:.1f} for {k} degrees of "
            f"freedom (chi2 / dof = {chi2 / k:.1f}), so the fused uncertainty comes from their scatter "
            "(Eq. 21). Check that every image was taken with the same lens and zoom setting; lens distortion "
            "or a wrong principal point also cause this."
        )
    std, source, quantile = std_prior, "eq20", Z95
    if k >= 1 and (estimated or large) and std_post > std_prior:
        std, source, quantile = std_post, "eq21", t_quantile_975(k)
    return {
        "focal_px": f_bar,
        "focal_std_px": std,
        "focal_ci95_px": [f_bar - quantile * std, f_bar + quantile * std],
        "focal_std_apriori_px": std_prior,
        "focal_std_aposteriori_px": std_post,
        "std_source": source,
        "count": len(fs),
        "chi2": chi2,
        "chi2_dof": k,
        "warnings": warnings,
    }


def _rotation_of(r, which):
    if not isinstance(r, dict) or r.get("rotation") is None:
        raise CalibrationError(f"Result {which} has no rotation.")
    try:
        R = np.array(r["rotation"], dtype=float)
    except (TypeError, ValueError) as err:
        raise CalibrationError(f"The rotation of result {which} must be a 3x3 matrix of numbers.") from err
    if (
        R.shape != (3, 3)
        or not np.all(np.isfinite(R))
        or np.abs(R @ R.T - np.eye(3)).max() > 1e-6
        or np.linalg.det(R) < 0
    ):
        raise CalibrationError(f"The rotation of result {which} is not a 3x3 rotation matrix.")
    return R


def relative_motion_results(a, b):
    """Camera motion from result ``a`` to result ``b`` (same scene frame), Eq. (8).

    Returns {"rotation": R~ = R_a^T R_b (3x3, columns: the second camera's axes in the first camera's
    frame), "translation": h~ = R_a^T (h_b - h_a) in the first camera's frame, or None without positions,
    "angle_deg": rotation angle of R~, "distance": |h_b - h_a| or None, "warnings"}.
    """
    Ra = _rotation_of(a, "A")
    Rb = _rotation_of(b, "B")
    ha, hb = a.get("camera_position"), b.get("camera_position")
    warnings = []
    if ha is not None and hb is not None:
        try:
            ha = np.array(ha, dtype=float)
            hb = np.array(hb, dtype=float)
        except (TypeError, ValueError) as err:
            raise CalibrationError("A camera_position must be three numbers.") from err
        if ha.shape != (3,) or hb.shape != (3,) or not (np.all(np.isfinite(ha)) and np.all(np.isfinite(hb))):
            raise CalibrationError("A camera_position must be three finite numbers.")
        Rt, ht = relative_motion(Ra, ha, Rb, hb)
        translation = ht.tolist()
        distance = float(np.linalg.norm(hb - ha))
    else:
        Rt, _ = relative_motion(Ra, np.zeros(3), Rb, np.zeros(3))
        translation = None
        distance = None
        warnings.append("Without a scale in both results only the rotation between the cameras is known.")
    angle = math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(Rt)) - 1.0) / 2.0))))
    return {
        "rotation": Rt.tolist(),
        "translation": translation,
        "angle_deg": angle,
        "distance": distance,
        "warnings": warnings,
    }
