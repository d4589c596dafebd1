# SPDX-License-Identifier: GPL-3.0-or-later
"""Snapping a marked line to an edge that is straight in the UNDISTORTED image (beyond the paper).

With radial lens distortion (distortion.py) a straight scene edge is a curve in the photo; a long one near
the border bends by many pixels from the chord between its ends, so the straight-line snap (edges.py)
splits it, rejects its outer parts or fails. Here the snap runs on a rectified strip of the photo instead:

1. the marked endpoints p1, p2 (photo pixels) are undistorted to q1, q2 (pixels of the pinhole image, same
   principal point c and focal length f), and the hypothesis is the straight line q1 -> q2;
2. a strip image is resampled around it: strip pixel (X, Y) (project convention, centres at +0.5) is the
   undistorted point q(X, Y) = q1 + (X - pad) h t + (Y - Yc) h n (t, n the unit direction and normal of
   q1 -> q2), and its value is the photo's, bilinearly sampled at the distorted position of q (the
   forward polynomial: no inversion). The step h is 1 / (the lens's median areal scale sqrt(det J) along
   the line), so a strip pixel covers about one photo pixel and the snap's pixel-scale choices (band,
   filters, noise) keep their meaning;
3. ``edges.snap_line`` snaps the strip's straight segment (pad, Yc) -> (pad + |q2 - q1| / h, Yc), clipped to
   where the strip lies inside the photo;
4. the edge points and the fitted line go back: strip -> undistorted (affine, scale h) -> photo (the
   forward polynomial). Distances across the line scale by h s_perp, where s_perp = det J / |J t| is the
   lens's stretch across the line at the point (J the 2x2 Jacobian of the distortion in pixels, t the
   line's direction): residuals, eps, rms and the width are reported in photo pixels with it, lengths along
   the line with |J t|.

The points the solver gets (:meth:`LensSnapResult.problem_line`) are the strip's block means mapped to the
photo: the solver undistorts them with the same lens, which gives back the strip's straight, affinely
scaled points, so their scatter (and the accuracy floor of edges.py) carries over exactly. Attributes not
converted here (those a newer edges.SnapResult may add) are read from the strip's result, in strip pixels,
which are photo pixels to within the lens's scale (a few percent).
"""

from __future__ import annotations

import math

import numpy as np

from .distortion import distort_pixels, parse_lens_distortion, undistort_pixels
from .edges import sample_bilinear, snap_line
from .errors import CalibrationError

_PAD_PX = 4.0  # strip pixels beyond each end of the mark
_MARGIN_PX = 14.0  # strip pixels beyond the search band (the snap's filters and noise estimate)


def distortion_jacobian(points_px, principal_point, focal_px, coefficients):
    """(N, 2, 2) Jacobians d(photo pixel) / d(undistorted pixel) of the radial polynomial at (N, 2)
    undistorted pixels: J = (1 + g) I + 2 g' x x^T, g = k1 r^2 + k2 r^4 + k3 r^6, g' = dg / d(r^2),
    x = (u - c) / f (the pixel Jacobian equals the normalised one: f cancels)."""
    k1, k2, k3 = coefficients
    x = (np.asarray(points_px, float).reshape(-1, 2) - np.asarray(principal_point, float)) / focal_px
    r2 = np.einsum("ij,ij->i", x, x)
    g = r2 * (k1 + r2 * (k2 + r2 * k3))
    dg = k1 + r2 * (2.0 * k2 + r2 * 3.0 * k3)
    J = (1.0 + g)[:, None, None] * np.eye(2)[None] + 2.0 * dg[:, None, None] * x[:, :, None] * x[:, None, :]
    return J


def _across_scale(J, t):
    """(N,) det J / |J t|: photo pixels per undistorted pixel across a line of direction t."""
    Jt = J @ t
    det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
    return det / np.hypot(Jt[:, 0], Jt[:, 1])


def _along_scale(J, t):
    Jt = J @ t
    return np.hypot(Jt[:, 0], Jt[:, 1])


class LensSnapResult:
    """A line snapped through the lens: the interface of edges.SnapResult, in photo pixels.

    Attributes (photo pixels unless said otherwise):
        line: (3,) a, b, c of the straight line a x + b y + c = 0 in the UNDISTORTED image (a^2 + b^2 = 1,
            (a, b) on the side of the left-hand normal of p1 -> p2); also ``line_undistorted``.
        endpoints: (4,) the marked endpoints moved onto the curve (undistorted, projected onto the line,
            distorted again).
        edge_points: (K, 2) the edge points in the photo, from p1 towards p2; inliers (K,) bool.
        residuals: (K,) signed distance of each point from the curve, photo pixels.
        eps, rms_px, width_px: as edges.SnapResult, across the curve in photo pixels (h s_perp times the
            strip's); length, spacing_px: along the curve in photo pixels; gamma, point_density: per photo
            pixel of length.
        kind, polarity, contrast, snr, sigma_px, tau, tau_measured, warnings: those of the strip's snap.
        strip: the edges.SnapResult of the strip (strip pixels); step_px: h, undistorted pixels per strip
            pixel; lens: (principal_point (2,), focal_px, (k1, k2, k3)).
    """

    def __init__(self, strip, frame, lens, photo_segment):
        self.strip = strip
        origin, t, n, pad, yc, h = frame
        self._frame = frame
        self.step_px = h
        self.lens = lens
        c, f, k = lens
        a, b, cc = strip.line
        normal = a * t + b * n
        self.line = np.array([normal[0], normal[1], h * (a * pad + b * yc + cc) - normal @ origin])
        self.line_undistorted = self.line
        direction = np.array([-self.line[1], self.line[0]])
        self._direction = direction
        pts_u = self._to_undistorted(strip.edge_points)
        self.edge_points = distort_pixels(pts_u, c, f, k) if len(pts_u) else pts_u.reshape(0, 2)
        self.inliers = np.asarray(strip.inliers, bool)
        J = distortion_jacobian(pts_u, c, f, k)
        across = _across_scale(J, direction)
        along = _along_scale(J, direction)
        self.residuals = np.asarray(strip.residuals, float) * h * across
        inl = self.inliers
        k_in = int(np.count_nonzero(inl))
        r_in = self.residuals[inl]
        mean_across = float(np.mean(across[inl])) if k_in else 1.0
        mean_along = float(np.mean(along[inl])) if k_in else 1.0
        self.rms_px = float(math.sqrt(float(r_in @ r_in) / max(k_in - 2, 1)))
        self.eps = math.sqrt(2.0) * self.rms_px
        self.length = float(strip.length) * h * mean_along
        self.spacing_px = float(strip.spacing_px) * h * mean_along
        self.point_density = k_in / self.length if self.length > 0 else 0.0
        self.tau = float(strip.tau)
        self.tau_measured = float(strip.tau_measured)
        self.gamma = self.point_density / self.tau if self.tau > 0 else 0.0
        self.width_px = float(strip.width_px) * h * mean_across
        self.kind = strip.kind
        self.polarity = strip.polarity
        self.contrast = strip.contrast
        self.snr = strip.snr
        self.sigma_px = strip.sigma_px
        self.warnings = list(strip.warnings)
        ends_u = undistort_pixels(np.asarray(photo_segment, float).reshape(2, 2), c, f, k)
        dist = ends_u @ self.line[:2] + self.line[2]
        self.endpoints = distort_pixels(ends_u - dist[:, None] * self.line[None, :2], c, f, k).reshape(-1)

    def __getattr__(self, name):
        # attributes this class does not convert (a newer edges.SnapResult's): the strip's, in strip pixels
        if name.startswith("_") or name == "strip":
            raise AttributeError(name)
        return getattr(self.strip, name)

    def _to_undistorted(self, strip_points):
        origin, t, n, pad, yc, h = self._frame
        p = np.asarray(strip_points, float).reshape(-1, 2)
        return origin + ((p[:, 0] - pad) * h)[:, None] * t + ((p[:, 1] - yc) * h)[:, None] * n

    def _to_photo(self, strip_points):
        c, f, k = self.lens
        pts = self._to_undistorted(strip_points)
        return distort_pixels(pts, c, f, k) if len(pts) else pts

    @property
    def inlier_points(self) -> np.ndarray:
        """(K_in, 2) the inlier edge points, photo pixels."""
        return self.edge_points[self.inliers]

    def block_points(self) -> np.ndarray:
        """(M, 2) the strip's block means (edges.SnapResult.block_points) in photo pixels."""
        return self._to_photo(self.strip.block_points())

    def problem_line(self) -> dict:
        """The line for the problem: the strip's problem points mapped to the photo (module docstring)."""
        strip_line = self.strip.problem_line()
        pts = self._to_photo(np.asarray(strip_line["edge_points"], float))
        return {
            "edge_points": [[float(x), float(y)] for x, y in pts],
            "endpoints": [float(v) for v in self.endpoints],
        }

    def distance(self, points) -> np.ndarray:
        """Signed distance (photo pixels, to first order) of (N, 2) photo points from the curve."""
        c, f, k = self.lens
        pts_u = undistort_pixels(np.asarray(points, float).reshape(-1, 2), c, f, k)
        J = distortion_jacobian(pts_u, c, f, k)
        return (pts_u @ self.line[:2] + self.line[2]) * _across_scale(J, self._direction)


def snap_line_lens(gray, segment, principal_point, focal_px, coefficients, **options) -> LensSnapResult:
    """Snap a marked segment of a distorted photo to the edge that is straight in the undistorted image.

    Args:
        gray: (H, W) float32 grey photo (edges.luminance), row 0 at the top.
        segment: (4,) x1, y1, x2, y2 of the mark in the photo, pixels.
        principal_point: (2,) the centre of distortion, pixels; focal_px: f in pixels (the polynomial is
            normalised by it); coefficients: (k1, k2, k3) of distortion.py.
        **options: those of edges.snap_line (band_px, angle_tol_deg, kind, ...), in photo pixels.
    Returns:
        LensSnapResult (module docstring). With zero coefficients it is the plain snap on a rectified strip.
    Raises:
        CalibrationError: as edges.snap_line, and when the lens folds the photo over at the mark.
    """
    k = parse_lens_distortion(dict(zip(("k1", "k2", "k3"), coefficients, strict=True))) or (0.0, 0.0, 0.0)
    c = np.asarray(principal_point, float).reshape(-1)
    f = float(focal_px)
    if c.shape != (2,) or not np.all(np.isfinite(c)) or not (math.isfinite(f) and f > 0):
        raise CalibrationError(
            "Snapping through the lens needs the principal point and a positive focal length."
        )
    seg = np.asarray(segment, dtype=float).reshape(-1)
    if seg.shape != (4,) or not np.all(np.isfinite(seg)):
        raise CalibrationError("A line to snap needs four finite numbers x1, y1, x2, y2 in pixels.")
    g = np.asarray(gray)
    if g.ndim != 2 or min(g.shape) < 8:
        raise CalibrationError("The image to snap on must be a grey (H, W) array of at least 8 x 8 pixels.")
    g = g.astype(np.float32, copy=False)
    H, W = g.shape
    q1, q2 = undistort_pixels(seg.reshape(2, 2), c, f, k)
    length_u = float(np.hypot(*(q2 - q1)))
    if length_u < 1e-9:
        raise CalibrationError("The marked line has no length; mark a longer line to snap.")
    t = (q2 - q1) / length_u
    n = np.array([-t[1], t[0]])
    # the step: one strip pixel ~ one photo pixel (median areal scale of the lens along the line)
    along = q1 + np.linspace(0.0, 1.0, 33)[:, None] * (q2 - q1)
    J = distortion_jacobian(along, c, f, k)
    det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
    if not np.all(det > 0):
        raise CalibrationError(
            "The lens distortion folds the image over along this line; check k1, k2 and k3 (and the focal "
            "length they were measured with)."
        )
    h = 1.0 / float(np.median(np.sqrt(det)))
    length_s = length_u / h
    # the band edges.snap_line will search (its defaults: from precision_px when given), for the strip's width
    precision = options.get("precision_px")
    band = options.get("band_px")
    band = float(band if band is not None else (precision if precision is not None else 6.0))
    tol = options.get("angle_tol_deg")
    tol = float(tol if tol is not None else (0.0 if precision is not None else 2.5))
    if not (math.isfinite(band) and band > 0 and 0 <= tol < 45):
        raise CalibrationError(
            "The snap search band must be a positive number of pixels and its angle below 45 degrees."
        )
    half = band + math.tan(math.radians(tol)) * 0.5 * length_s + _MARGIN_PX
    rows = 2 * int(math.ceil(half))
    yc = rows / 2.0
    cols = int(math.ceil(length_s + 2.0 * _PAD_PX))
    pad = _PAD_PX
    if cols * rows > 40_000_000:
        raise CalibrationError("The marked line is too long to snap through the lens; mark a shorter one.")
    frame = (q1, t, n, pad, yc, h)
    # sample the strip row by row block (the distorted position of every strip pixel centre)
    strip = np.empty((rows, cols), np.float32)
    xs = (np.arange(cols) + 0.5 - pad) * h
    block = max(1, 2_000_000 // max(cols, 1))
    for r0 in range(0, rows, block):
        ys = (np.arange(r0, min(r0 + block, rows)) + 0.5 - yc) * h
        qx = q1[0] + xs[None, :] * t[0] + ys[:, None] * n[0]
        qy = q1[1] + xs[None, :] * t[1] + ys[:, None] * n[1]
        d = distort_pixels(np.stack([qx.ravel(), qy.ravel()], axis=1), c, f, k)
        strip[r0 : r0 + len(ys)] = sample_bilinear(g, d[:, 0], d[:, 1]).reshape(len(ys), cols)
    # the part of the strip's centre line that lies inside the photo (1 px margin, as edges.py clips)
    s = np.linspace(0.0, length_s, max(int(length_s) + 1, 2))
    centre = distort_pixels(q1 + (s * h)[:, None] * t, c, f, k)
    inside = (
        (centre[:, 0] >= 1.0) & (centre[:, 0] <= W - 1.0) & (centre[:, 1] >= 1.0) & (centre[:, 1] <= H - 1.0)
    )
    if not np.any(inside):
        raise CalibrationError("The marked line lies outside the image; move it onto the image.")
    idx = np.flatnonzero(inside)
    s_lo, s_hi = float(s[idx[0]]), float(s[idx[-1]])
    strip_segment = [pad + s_lo, yc, pad + s_hi, yc]
    result = snap_line(strip, strip_segment, **options)
    return LensSnapResult(result, frame, (c, f, k), seg)
