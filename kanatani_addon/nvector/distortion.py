# SPDX-License-Identifier: GPL-3.0-or-later
"""Radial lens distortion of the photo, known in advance (beyond the paper).

The paper assumes a perfect pinhole: straight scene lines are straight in the image. Real lenses bend them,
and the bend shifts every vanishing point of a set the same way, an error that no reweighting inside one
photo can see (bench/RESULTS.md, York Urban). When the lens is known (a lens profile, OpenCV's
calibrateCamera, Blender's Movie Clip camera) the marks are undistorted first and the paper's method runs on
the pinhole image.

Model: the radial polynomial of OpenCV and of Blender's tracking camera ("Polynomial"). With undistorted
normalised coordinates x_u = (u - c) / f (pixels u, principal point c, focal length f in pixels),

    x_d = x_u (1 + k1 r^2 + k2 r^4 + k3 r^6),    r = |x_u|,

and the photo shows u_d = c + f x_d. The normalisation by the focal length means that undistorting needs
f, which is what is being solved for: ``solve_with_lens_distortion`` iterates undistort -> solve -> f to a
fixed point (the undistorted marks depend on f only through the small distortion terms, so it converges
in a few steps).
"""

from __future__ import annotations

import math

import numpy as np

from .errors import CalibrationError

# Newton on the radius converges quadratically from r_u = r_d; 40 steps are never needed in practice.
_NEWTON_STEPS = 40
_FIXED_POINT_STEPS = 30
_FIXED_POINT_TOL = 1e-11


def parse_lens_distortion(value):
    """Validate the problem's "lens_distortion" object; returns (k1, k2, k3) or None when absent or zero.

    value: None or {"k1": float, "k2": float, "k3": float} (missing coefficients are 0).
    """
    if value is None:
        return None
    if not isinstance(value, dict):
        raise CalibrationError(
            'lens_distortion must be an object such as {"k1": -0.05, "k2": 0.0, "k3": 0.0}.'
        )
    unknown = [k for k in value if k not in ("k1", "k2", "k3", "model")]
    if unknown:
        raise CalibrationError(
            f'Unknown lens_distortion entry "{unknown[0]}"; the coefficients are called k1, k2 and k3.'
        )
    model = value.get("model", "polynomial")
    if model != "polynomial":
        raise CalibrationError(
            f'The lens distortion model "{model}" is not supported; use "polynomial" (k1, k2, k3), the '
            "model of OpenCV and of Blender's tracking camera."
        )
    coefficients = []
    for name in ("k1", "k2", "k3"):
        k = value.get(name, 0.0)
        try:
            x = float(k) if _plain_number(k) else math.nan
        except OverflowError:  # an integer of hundreds of digits
            x = math.nan
        if not math.isfinite(x):
            raise CalibrationError(f"The lens distortion coefficient {name} must be a finite number.")
        coefficients.append(x)
    if not any(coefficients):
        return None
    return tuple(coefficients)


def distort_normalised(xy, coefficients):
    """Apply the radial polynomial: (N, 2) undistorted normalised coordinates -> (N, 2) distorted."""
    k1, k2, k3 = coefficients
    xy = np.asarray(xy, float)
    r2 = np.sum(xy * xy, axis=-1, keepdims=True)
    return xy * (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3)))


def undistort_normalised(xy_d, coefficients):
    """Invert ``distort_normalised``: (N, 2) distorted normalised coordinates -> (N, 2) undistorted.

    Solves r (1 + k1 r^2 + k2 r^4 + k3 r^6) = r_d for each point by Newton's method. Raises
    CalibrationError when a point lies where the polynomial folds over (no unique undistorted point):
    the coefficients do not describe the photo out to that radius.
    """
    xy_d = np.asarray(xy_d, float)
    scale, ok = _undistort_scale(xy_d.reshape(-1, 2), coefficients)
    if not np.all(ok):
        raise CalibrationError(_FOLD)
    return xy_d * scale.reshape(xy_d.shape[:-1])[..., None]


_FOLD = (
    "The lens distortion coefficients fold the image over inside the marked area, so the marks "
    "cannot be undistorted; check k1, k2 and k3 (and that they belong to this lens and focal length)."
)


def _undistort_scale(xy_d, coefficients):
    """(M, 2) distorted normalised points -> (scale (M,), ok (M,) bool): x_u = scale * x_d.

    Newton's method on all radii at once, from r = r_d (quadratic convergence: a few steps); ok is False
    where the polynomial folds over before the point's radius, or the radius overflows.
    """
    k1, k2, k3 = coefficients
    with np.errstate(all="ignore"):
        rd = np.sqrt(np.einsum("ij,ij->i", xy_d, xy_d))
        r = rd.copy()
        for _ in range(_NEWTON_STEPS):
            r2 = r * r
            g = r * (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))) - rd
            dg = 1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + r2 * 7.0 * k3))
            # beyond the fold (dg <= 0) Newton would run away: stop there, the check below fails it
            step = np.where(dg > 0.0, g / np.where(dg > 0.0, dg, 1.0), 0.0)
            r -= step
            if not np.any(np.abs(step) > 1e-15 * np.maximum(r, 1.0)):  # NaN steps count as done
                break
        r2 = r * r
        dg = 1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + r2 * 7.0 * k3))
        residual = r * (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))) - rd
        ok = np.isfinite(r) & (dg > 0.0) & (r >= 0.0) & (np.abs(residual) <= 1e-9 * np.maximum(rd, 1.0))
        # at the centre the map is the identity to first order: scale 1
        scale = np.where(rd > 0.0, r / np.where(rd > 0.0, rd, 1.0), 1.0)
    return scale, ok


def undistort_pixels(points_px, principal_point, focal_px, coefficients):
    """(N, 2) marked pixels of the distorted photo -> (N, 2) pixels of the pinhole image (same c and f)."""
    c = np.asarray(principal_point, float)
    p = np.asarray(points_px, float)
    return c + focal_px * undistort_normalised((p - c) / focal_px, coefficients)


def distort_pixels(points_px, principal_point, focal_px, coefficients):
    """(N, 2) pixels of the pinhole image -> (N, 2) pixels of the distorted photo (for drawing)."""
    c = np.asarray(principal_point, float)
    p = np.asarray(points_px, float)
    return c + focal_px * distort_normalised((p - c) / focal_px, coefficients)


def undistort_problem(problem, focal_px, coefficients):
    """A copy of the problem dict with every marked pixel undistorted at focal length focal_px.

    Covers line endpoints, edge points, display endpoints, grid points and the pose marks (scale.origin,
    scale.point, origin). The principal point is the centre of distortion. Marks that are malformed (not
    plain numbers, not finite, implausibly far outside the image) are left as they are, for the solver's
    own validation and its message.
    """
    return MarkTable(problem).problem_at(focal_px, coefficients)


def _plain_number(v):
    t = type(v)
    return (t is float or t is int) and v - v == 0  # not bool, str, None; finite (also for huge ints)


def _plain_points(pts, count=None):
    """True when pts is a list or tuple of [x, y] pairs of plain finite numbers (count of them if given)."""
    if not isinstance(pts, (list, tuple)) or (count is not None and len(pts) != count):
        return False
    for p in pts:
        if not (isinstance(p, (list, tuple)) and len(p) == 2 and _plain_number(p[0]) and _plain_number(p[1])):
            return False
    return True


def _float_points(pts):
    """True when pts is a float64 (n >= 1, 2) numpy array (its values are checked where it is used)."""
    return (
        isinstance(pts, np.ndarray)
        and pts.dtype == np.float64
        and pts.ndim == 2
        and pts.shape[1:] == (2,)
        and len(pts) > 0
    )


def _plain_row(row, count):
    return isinstance(row, (list, tuple)) and len(row) == count and all(_plain_number(v) for v in row)


class MarkTable:
    """The marked pixels of a problem gathered into one (M, 2) array, undistorted at any focal length
    with one vectorised call (the focal fixed point and the lens estimate undistort the same marks many
    times; a 20,000-line problem must not cost 20,000 numpy calls per step).

    Attributes: points (M, 2) the marks as given (pixels of the photo); centre (2,) the centre of
    distortion (the given or default principal point) or None when the problem has none usable (then
    nothing is undistorted and the solver's own validation says what is wrong); line_start, line_count,
    line_set (L,) int arrays: the rows of ``points`` of each well-formed line (its edge points, else its
    two endpoints) and the index of its set in ``set_names``; grid (9,) rows of the grid points or None.
    """

    def __init__(self, problem):
        self.problem = problem
        self.centre = _distortion_centre(problem)
        self._size = None
        try:
            w, h = problem["image_size"]
            far = 1000.0 * max(float(w), float(h))  # the solver rejects marks beyond this (its _FAR)
            if far > 0 and math.isfinite(far):
                self._size = (float(w), float(h))
            else:
                far = math.inf
        except (KeyError, TypeError, ValueError, OverflowError):
            far = math.inf
        self._far = far
        self._chunks = []  # (n, 2) arrays of marks, concatenated into points
        self._labels = []  # (first row, description) for the fold-over message
        self._count = 0
        self.set_names = []
        starts, counts, sets = [], [], []
        self._sets = {}  # name -> ("block", first row, N) or ("entries", [entry descriptors])
        lines = problem.get("lines") if self.centre is not None else None
        if isinstance(lines, dict):
            for name, entries in lines.items():
                if not isinstance(entries, list):
                    continue
                si = len(self.set_names)
                self.set_names.append(name)
                block = self._block(entries, name)
                if block is not None:
                    first, n = block
                    self._sets[name] = ("block", first, n)
                    starts.append(first + 2 * np.arange(n))
                    counts.append(np.full(n, 2))
                    sets.append(np.full(n, si))
                    continue
                descr = []
                for i, entry in enumerate(entries):
                    d = self._entry(entry, f"line {i + 1} of the {name} set")
                    descr.append(d)
                    if d[0] == "segment":
                        starts.append([d[1]]), counts.append([2]), sets.append([si])
                    elif d[0] == "edge":
                        starts.append([d[1]]), counts.append([d[2]]), sets.append([si])
                self._sets[name] = ("entries", descr)
        self.line_start = np.concatenate(starts).astype(int) if starts else np.zeros(0, int)
        self.line_count = np.concatenate(counts).astype(int) if counts else np.zeros(0, int)
        self.line_set = np.concatenate(sets).astype(int) if sets else np.zeros(0, int)
        self.grid = None
        grid = problem.get("grid") if self.centre is not None else None
        if isinstance(grid, dict):
            first = self._add(grid.get("points"), "a grid point")
            if first is not None:
                self.grid = first + np.arange(len(grid["points"]))
        self._pose = {}
        scale = problem.get("scale") if self.centre is not None else None
        if isinstance(scale, dict):
            for key in ("origin", "point"):
                if scale.get(key) is not None:
                    self._pose[("scale", key)] = self._add([scale[key]], f"the scale {key}")
        if problem.get("origin") is not None and self.centre is not None:
            self._pose[("origin",)] = self._add([problem["origin"]], "the origin")
        self.points = np.concatenate(self._chunks) if self._chunks else np.zeros((0, 2))
        self._label_rows = np.array([row for row, _ in self._labels], int)

    @property
    def size(self):
        """(W, H) of the image as floats, or None when the problem's image_size is unusable."""
        return self._size

    def first_outside(self, margin):
        """(description, x, y) of the first mark farther than margin (pixels) outside the image, or None."""
        if self._size is None or len(self.points) == 0:
            return None
        P = self.points
        out = np.any((P < -margin) | (P > np.array(self._size) + margin), axis=1)
        if not np.any(out):
            return None
        row = int(np.flatnonzero(out)[0])
        label = self._labels[int(np.searchsorted(self._label_rows, row, side="right")) - 1][1]
        return label, float(P[row, 0]), float(P[row, 1])

    def _add(self, pts, label):
        """Append well-formed marks (a list of [x, y], or a float (n, 2) array as Python callers and
        line_sets pass edge points); returns their first row, or None (left as given)."""
        if _float_points(pts):
            arr = pts  # not NaN or beyond the far limit: the test below
        elif not _plain_points(pts) or len(pts) == 0:
            return None
        else:
            try:
                arr = np.array(pts, float)
            except OverflowError:  # an integer of hundreds of digits: the solver says what is wrong
                return None
        if not np.all(np.abs(arr) <= self._far):
            return None
        return self._push(arr, label)

    def _push(self, arr, label):
        first = self._count
        self._chunks.append(arr)
        self._labels.append((first, label))
        self._count += len(arr)
        return first

    def _block(self, entries, name):
        """A set of plain [x1, y1, x2, y2] rows in one array: (first row, N), or None.

        A large set is checked as the solver checks it (numpy's element types: numbers, shape (N, 4)); a
        small one value by value (the solver's plain-float path, which refuses bools)."""
        if not entries:
            return None
        if len(entries) > 40:
            try:
                arr = np.array(entries)
            except (ValueError, TypeError, OverflowError):
                return None
            if arr.dtype.kind not in "iuf" or arr.shape != (len(entries), 4):
                return None
            arr = arr.astype(float)
            if not np.all(np.isfinite(arr)):
                return None
        elif not all(_plain_row(e, 4) for e in entries):
            return None
        else:
            try:
                arr = np.array(entries, float)
            except OverflowError:
                return None
        if not np.all(np.abs(arr) <= self._far):
            return None
        first = self._count
        for i in range(len(entries)) if len(entries) <= 64 else ():
            self._labels.append((first + 2 * i, f"line {i + 1} of the {name} set"))
        if len(entries) > 64:
            self._labels.append((first, f"a line of the {name} set"))
        self._chunks.append(arr.reshape(-1, 2))
        self._count += 2 * len(entries)
        return first, len(entries)

    def _entry(self, entry, label):
        if isinstance(entry, dict):
            pts = entry.get("edge_points")
            first = self._add(pts, label) if pts is not None and len(pts) >= 1 else None
            if first is None:
                return ("raw",)
            ends = entry.get("endpoints")
            e_first = None
            if _plain_row(ends, 4):
                e_first = self._add([ends[:2], ends[2:]], label)
            elif isinstance(ends, np.ndarray) and ends.shape == (4,) and ends.dtype == np.float64:
                e_first = self._add(ends.reshape(2, 2), label)
            return ("edge", first, len(pts), e_first)
        if _plain_row(entry, 4):
            first = self._add([entry[:2], entry[2:]], label)
            if first is not None:
                return ("segment", first)
        return ("raw",)

    def undistorted(self, focal_px, coefficients):
        """(M, 2) the marks undistorted at focal length focal_px (pixels of the pinhole image)."""
        if len(self.points) == 0:
            return self.points
        c = self.centre
        scale, ok = _undistort_scale((self.points - c) / focal_px, coefficients)
        if not np.all(ok):
            row = int(np.flatnonzero(~ok)[0])
            label = self._labels[int(np.searchsorted(self._label_rows, row, side="right")) - 1][1]
            x, y = self.points[row]
            if self._size is not None and not (0 <= x <= self._size[0] and 0 <= y <= self._size[1]):
                raise CalibrationError(
                    f"{label[0].upper()}{label[1:]} has a mark at ({x:.1f}, {y:.1f}) px outside the "
                    f"{self._size[0]:.0f}x{self._size[1]:.0f} image, beyond the radius where the lens "
                    "distortion folds over; check that mark (or k1, k2 and k3)."
                )
            raise CalibrationError(
                "The lens distortion coefficients fold the image over inside the marked area (first at "
                f"{label}, {x:.1f}, {y:.1f} px), so the marks cannot be undistorted; check k1, k2 and k3 "
                "(and that they belong to this lens and focal length)."
            )
        return c + (self.points - c) * scale[:, None]

    def problem_at(self, focal_px, coefficients, undistorted=None, arrays=False):
        """A copy of the problem (without lens_distortion) with the marks undistorted at focal_px;
        ``undistorted`` (M, 2) may pass the result of ``undistorted`` when it is already at hand; arrays:
        edge points and their endpoints as float arrays, not lists (for the solver inside: the parser reads
        the same numbers without converting them back)."""
        problem = self.problem
        out = dict(problem)
        out.pop("lens_distortion", None)
        if self.centre is None:
            return out
        U = self.undistorted(focal_px, coefficients) if undistorted is None else undistorted
        lines = problem.get("lines")
        if isinstance(lines, dict):
            new_lines = {}
            for name, entries in lines.items():
                kind = self._sets.get(name)
                if kind is None:
                    new_lines[name] = entries
                elif kind[0] == "block":
                    _, first, n = kind
                    new_lines[name] = U[first : first + 2 * n].reshape(n, 4).tolist()
                else:
                    rebuilt = zip(entries, kind[1], strict=True)
                    new_lines[name] = [_rebuild(e, d, U, arrays) for e, d in rebuilt]
            out["lines"] = new_lines
        if self.grid is not None:
            out["grid"] = {**problem["grid"], "points": U[self.grid].tolist()}
        if self._pose.get(("scale", "origin")) is not None or self._pose.get(("scale", "point")) is not None:
            scale = dict(problem["scale"])
            for key in ("origin", "point"):
                row = self._pose.get(("scale", key))
                if row is not None:
                    scale[key] = U[row].tolist()
            out["scale"] = scale
        row = self._pose.get(("origin",))
        if row is not None:
            out["origin"] = U[row].tolist()
        return out


def _rebuild(entry, d, U, arrays=False):
    if d[0] == "segment":
        return U[d[1] : d[1] + 2].reshape(4).tolist()
    if d[0] == "edge":
        e = dict(entry)
        e["edge_points"] = U[d[1] : d[1] + d[2]].copy() if arrays else U[d[1] : d[1] + d[2]].tolist()
        if d[3] is not None:
            ends = U[d[3] : d[3] + 2].reshape(4)
            e["endpoints"] = ends.copy() if arrays else ends.tolist()
        return e
    return entry


def _distortion_centre(problem):
    """The principal point (2,) of the problem, given or the image centre; None when it is malformed."""
    try:
        c = problem.get("principal_point")
        if c is None:
            w, h = problem["image_size"]
            c = (w / 2.0, h / 2.0)
        if not _plain_row(c, 2):
            return None
        c = np.array(c, float)
    except (KeyError, TypeError, ValueError, OverflowError):
        return None
    return c if np.all(np.isfinite(c)) else None


def solve_with_lens_distortion(problem, coefficients, solve, table=None, focal_start=None, settle_sd=None):
    """Solve a problem whose marks were made on a distorted photo.

    problem: the problem dict (with "lens_distortion"); coefficients: (k1, k2, k3) from
    ``parse_lens_distortion``; solve: the pinhole solver, problem dict -> result dict. With a known focal
    length the marks are undistorted once. Otherwise f is the fixed point of
    F(f) = solve(undistort(marks, f)),
    started from focal_start when given (the lens estimate re-solves at nearby lenses), else from the solve
    of the marks as they are (the distortion moves f by a small fraction); if that first solve fails, the
    start is the image's larger side, a normal lens. table: the problem's MarkTable, when already built.
    settle_sd: for a caller that needs to know only that the fixed point exists (line_sets' check of its
    photo problem), a step with |F(f) - f| within settle_sd * sigma_f ends the iteration (see
    ``_focal_fixed_point``); None: the fixed point to full precision.
    Returns the pinhole result with "lens_distortion" {"model", "k1", "k2", "k3", "focal_iterations"}; its
    pixel coordinates (vanishing points, residuals) are those of the undistorted image.
    """
    table = MarkTable(problem) if table is None else table
    known = problem.get("focal_px")
    if isinstance(known, (int, float)) and not isinstance(known, bool) and math.isfinite(known) and known > 0:
        result = solve(table.problem_at(float(known), coefficients, arrays=True))
        iterations = 1
    elif focal_start is not None:
        result, iterations = _focal_fixed_point(table, coefficients, solve, float(focal_start), settle_sd)
    else:
        raw = dict(problem)
        raw.pop("lens_distortion", None)
        try:
            f = solve(raw)["focal_px"]
        except CalibrationError:
            size = problem.get("image_size")
            try:
                f = float(max(size))
            except (TypeError, ValueError, OverflowError):
                return solve(raw)  # the solver's own message says what is wrong with the image size
        result, iterations = _focal_fixed_point(table, coefficients, solve, f, settle_sd)
    k1, k2, k3 = coefficients
    result["lens_distortion"] = {
        "model": "polynomial",
        "k1": k1,
        "k2": k2,
        "k3": k3,
        "focal_iterations": iterations,
    }
    return result


def _focal_fixed_point(table, coefficients, solve, f, settle_sd=None):
    """Solve F(f) = f by the secant method on F(f) - f, F(f) = the focal length solved from the marks
    undistorted at f (table: the problem's MarkTable); returns (result at the fixed point, number of
    solves).

    A plain iteration f <- F(f) converges only while |F'| < 1, which strong wide-angle distortion can
    break; the secant step does not need it and converges superlinearly. F itself is the solver's f, which
    its own loop settles to a small fraction of its standard deviation (problem/focal_loop.py), so F - f can
    jitter above 1e-11 relative: a step within 1e-6 sigma_f is converged as well, and when the steps run
    out, the best one within 1e-3 sigma_f is kept.

    settle_sd (a fraction, or None): a step with |F(f) - f| <= settle_sd * sigma_f is accepted at once. The
    undistorted marks depend on f only through the small distortion terms (|F'| << 1 for a lens that moves
    f by a few percent: at most 0.06 on the York Urban photos' detected lenses), so the fixed point then
    lies within about that fraction of sigma_f of the solved f, and the marks undistorted there differ
    from the solved ones by a tiny fraction of a pixel: the solve that succeeded is the fixed point's to
    well within its uncertainty. The returned result is that step's, not the fixed point's to full
    precision: for checks that the problem solves, not for the answer.
    """
    f_prev = h_prev = None
    best = None
    settle = 1e-6 if settle_sd is None else max(1e-6, float(settle_sd))
    for iterations in range(1, _FIXED_POINT_STEPS + 1):
        result = solve(table.problem_at(f, coefficients, arrays=True))
        h = result["focal_px"] - f
        sd = result.get("focal_std_px") or 0.0
        if abs(h) <= max(_FIXED_POINT_TOL * result["focal_px"], settle * sd):
            return result, iterations
        if best is None or abs(h) < best[0]:
            best = (abs(h), result, sd)
        if h_prev is None or h == h_prev:
            f_next = result["focal_px"]
        else:
            f_next = f - h * (f - f_prev) / (h - h_prev)
        if not (math.isfinite(f_next) and f_next > 0):
            break
        f_prev, h_prev, f = f, h, f_next
    if best is not None and best[0] <= 1e-3 * best[2]:
        return best[1], iterations
    raise CalibrationError(
        "The focal length does not settle with this lens distortion; check k1, k2 and k3 (they belong to a "
        "lens and a focal length), or undistort the photo before marking it."
    )


def radial_profile(r, coefficients):
    """Distorted normalised radii r (1 + k1 r^2 + k2 r^4 + k3 r^6) of undistorted normalised radii ``r``
    (any shape; float array of the same shape): the radial part of :func:`distort_normalised`."""
    k1, k2, k3 = coefficients
    r2 = np.asarray(r, dtype=float) ** 2
    return np.asarray(r, dtype=float) * (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3)))


def fold_radius(coefficients):
    """The smallest undistorted normalised radius where the radial polynomial stops increasing, or inf.

    d/dr [r (1 + k1 r^2 + k2 r^4 + k3 r^6)] = 1 + 3 k1 r^2 + 5 k2 r^4 + 7 k3 r^6 = 0; beyond that radius the
    photo folds over and the model describes no pixel (inf when it never does).
    """
    k1, k2, k3 = coefficients
    roots = np.roots([7.0 * k3, 5.0 * k2, 3.0 * k1, 1.0]) if any((k1, k2, k3)) else []
    squares = [z.real for z in roots if abs(z.imag) <= 1e-12 * max(1.0, abs(z)) and z.real > 0.0]
    return math.sqrt(min(squares)) if squares else math.inf
