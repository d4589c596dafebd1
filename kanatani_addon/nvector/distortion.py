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
        if isinstance(k, bool) or not isinstance(k, (int, float)) or not math.isfinite(k):
            raise CalibrationError(f"The lens distortion coefficient {name} must be a finite number.")
        coefficients.append(float(k))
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
    k1, k2, k3 = coefficients
    xy_d = np.asarray(xy_d, float)
    rd = np.sqrt(np.sum(xy_d * xy_d, axis=-1))
    r = rd.copy()
    for _ in range(_NEWTON_STEPS):
        r2 = r * r
        g = r * (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))) - rd
        dg = 1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + r2 * 7.0 * k3))
        if np.any(dg <= 0.0):
            break
        step = g / dg
        r = r - step
        if np.all(np.abs(step) <= 1e-15 * np.maximum(r, 1.0)):
            break
    r2 = r * r
    dg = 1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + r2 * 7.0 * k3))
    residual = r * (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))) - rd
    if not (
        np.all(np.isfinite(r))
        and np.all(dg > 0.0)
        and np.all(r >= 0.0)
        and np.all(np.abs(residual) <= 1e-9 * np.maximum(rd, 1.0))
    ):
        raise CalibrationError(
            "The lens distortion coefficients fold the image over inside the marked area, so the marks "
            "cannot be undistorted; check k1, k2 and k3 (and that they belong to this lens and focal length)."
        )
    # at the centre the map is the identity to first order: scale 1
    scale = np.where(rd > 0.0, r / np.where(rd > 0.0, rd, 1.0), 1.0)
    return xy_d * scale[..., None]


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
    scale.point, origin). The principal point is the centre of distortion.
    """
    out = dict(problem)
    out.pop("lens_distortion", None)
    c = _distortion_centre(problem)
    if c is None:
        return out  # no usable image size or principal point: the solver's own message says which

    def points(pts):
        try:
            arr = np.asarray(pts, float).reshape(-1, 2)
        except (TypeError, ValueError):
            return pts  # malformed: left for the solver's own validation and its error message
        if not np.all(np.isfinite(arr)):
            return pts
        return undistort_pixels(arr, c, focal_px, coefficients).tolist()

    def point(pt):
        converted = points(pt)
        return converted[0] if converted is not pt and len(converted) == 1 else pt

    def segment(seg):
        converted = points(seg)
        if converted is seg or len(converted) != 2:
            return seg
        return [v for p in converted for v in p]

    lines = problem.get("lines")
    if isinstance(lines, dict):
        new_lines = {}
        for name, entries in lines.items():
            if not isinstance(entries, list):
                new_lines[name] = entries
                continue
            converted = []
            for entry in entries:
                if isinstance(entry, dict):
                    e = dict(entry)
                    if e.get("edge_points") is not None:
                        e["edge_points"] = points(e["edge_points"])
                    if e.get("endpoints") is not None:
                        e["endpoints"] = segment(e["endpoints"])
                    converted.append(e)
                else:
                    converted.append(segment(entry))
            new_lines[name] = converted
        out["lines"] = new_lines
    grid = problem.get("grid")
    if isinstance(grid, dict) and grid.get("points") is not None:
        out["grid"] = {**grid, "points": points(grid["points"])}
    scale = problem.get("scale")
    if isinstance(scale, dict):
        scale = dict(scale)
        for key in ("origin", "point"):
            if scale.get(key) is not None:
                scale[key] = point(scale[key])
        out["scale"] = scale
    if problem.get("origin") is not None:
        out["origin"] = point(problem["origin"])
    return out


def _distortion_centre(problem):
    """The principal point (2,) of the problem, given or the image centre; None when it is malformed."""
    try:
        c = problem.get("principal_point")
        if c is None:
            w, h = problem["image_size"]
            c = (w / 2.0, h / 2.0)
        c = np.asarray(c, float).reshape(2)
    except (KeyError, TypeError, ValueError):
        return None
    return c if np.all(np.isfinite(c)) else None


def solve_with_lens_distortion(problem, coefficients, solve):
    """Solve a problem whose marks were made on a distorted photo.

    problem: the problem dict (with "lens_distortion"); coefficients: (k1, k2, k3) from
    ``parse_lens_distortion``; solve: the pinhole solver, problem dict -> result dict. With a known focal
    length the marks are undistorted once. Otherwise f is the fixed point of
    F(f) = solve(undistort(marks, f)),
    started from the solve of the marks as they are (the distortion moves f by a small fraction); if that
    first solve fails, the start is the image's larger side, a normal lens. Returns the pinhole result with
    "lens_distortion" {"model", "k1", "k2", "k3", "focal_iterations"}; its pixel coordinates (vanishing
    points, residuals) are those of the undistorted image.
    """
    known = problem.get("focal_px")
    if isinstance(known, (int, float)) and not isinstance(known, bool) and math.isfinite(known) and known > 0:
        result = solve(undistort_problem(problem, float(known), coefficients))
        iterations = 1
    else:
        raw = dict(problem)
        raw.pop("lens_distortion", None)
        try:
            f = solve(raw)["focal_px"]
        except CalibrationError:
            size = problem.get("image_size")
            try:
                f = float(max(size))
            except (TypeError, ValueError):
                return solve(raw)  # the solver's own message says what is wrong with the image size
        result, iterations = _focal_fixed_point(problem, coefficients, solve, f)
    k1, k2, k3 = coefficients
    result["lens_distortion"] = {
        "model": "polynomial",
        "k1": k1,
        "k2": k2,
        "k3": k3,
        "focal_iterations": iterations,
    }
    return result


def _focal_fixed_point(problem, coefficients, solve, f):
    """Solve F(f) = f by the secant method on F(f) - f, F(f) = the focal length solved from the marks
    undistorted at f; returns (result at the fixed point, number of solves).

    A plain iteration f <- F(f) converges only while |F'| < 1, which strong wide-angle distortion can
    break; the secant step does not need it and converges superlinearly.
    """
    f_prev = h_prev = None
    for iterations in range(1, _FIXED_POINT_STEPS + 1):
        result = solve(undistort_problem(problem, f, coefficients))
        h = result["focal_px"] - f
        if abs(h) <= _FIXED_POINT_TOL * result["focal_px"]:
            return result, iterations
        if h_prev is None or h == h_prev:
            f_next = result["focal_px"]
        else:
            f_next = f - h * (f - f_prev) / (h - h_prev)
        if not (math.isfinite(f_next) and f_next > 0):
            break
        f_prev, h_prev, f = f, h, f_next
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
