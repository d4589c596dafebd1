# SPDX-License-Identifier: GPL-3.0-or-later
"""Lines from marked endpoints or fitted to edge points, with the covariance of their N-vectors (Appendix A).

Noise model (docs/paper-notes.md "Conventions"): every image point of a line is displaced independently by
isotropic noise whose root-mean-square 2-D size is ``eps`` pixels, so the displacement perpendicular to the
line has variance ``eps**2 / 2``. Only the perpendicular displacement moves a line, to first order.

The covariance is derived from the actual point distribution, which makes it exact to first order for any
point spacing and any position in the image. A least-squares line through K points with centroid ``c`` and
positions ``s_i`` along the line (sum s_i = 0) moves, under perpendicular displacements ``d_i``, by

    offset  d_o  = mean(d_i)                      variance sigma^2 / K
    angle   d_th = sum(s_i d_i) / sum(s_i^2)      variance sigma^2 / S2,   S2 = sum(s_i^2)

and the two are uncorrelated. In 3-D the line's plane contains G = (c - principal point, f) and the
direction T = (t, 0); with nu = (nu_x, nu_y, 0) the image normal, n = N[G x T] moves by

    dn = P_n (d_o (nu x T) + d_th (G x nu)) / |G x T|,      P_n = I - n n^T,

so V[n] = sigma^2 / |G x T|^2 (a a^T / K + b b^T / S2) with a = P_n (nu x T), b = P_n (G x nu).
For uniformly spaced edge points (K = gamma w, S2 = gamma w^3 / 12) near the principal point this is
Eq. (A.2): b / |G x T| -> u = N[n x m_G] and a / |G x T| -> m_G / f. Off-centre, the second term is the
exact first-order form rather than (A.2)'s m_G m_G^T / f^2. A two-endpoint line is the case K = 2,
S2 = w^2 / 2.
"""

import copy
from dataclasses import dataclass

import numpy as np

from .errors import CalibrationError
from .vec3 import dot_rows


def segment_geometry(segments):
    """Centroid, unit direction and length of marked segments.

    segments: (N, 4) rows [x1, y1, x2, y2] in pixels. Returns centroid (N, 2) pixels, direction (N, 2)
    unit vectors pointing from p1 to p2, length (N,) pixels. Zero-length rows give NaN directions.
    """
    s = np.asarray(segments, dtype=float).reshape(-1, 4)
    d = s[:, 2:4] - s[:, 0:2]
    length = np.hypot(d[:, 0], d[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        direction = d / length[:, None]
    return 0.5 * (s[:, 0:2] + s[:, 2:4]), direction, length


class LineBundle:
    """Lines with their 2-D fit and noise, ready to give N-vectors and covariances at any focal length.

    Everything that does not depend on f is computed once (the f-loop and the joint solver re-evaluate the
    same lines many times). Arguments as for ``line_nvectors_with_covariance``, plus ``angular_variance``
    (N,) or scalar, radians^2: an extra variance of each line's image direction, independent of its
    length (the angular term of noise.py; 0 gives Appendix A alone). ``at(f)`` returns n (N, 3) and
    V (N, 3, 3); ``parts(f)`` returns n and the unit offset and angle directions a, b (N, 3) with
    V = wa a a^T + wb b b^T.
    """

    def __init__(self, centroid, direction, count, second_moment, eps, principal_point, angular_variance=0.0):
        c = np.asarray(centroid, dtype=float) - np.asarray(principal_point, dtype=float)
        self.centroid_offset = c
        t = np.asarray(direction, dtype=float)
        N = c.shape[0]
        tx, ty = t[:, 0], t[:, 1]
        # n_raw = G x T = f (-t_y, t_x, 0) + (0, 0, kappa), kappa = c_x t_y - c_y t_x.
        self.kappa = c[:, 0] * ty - c[:, 1] * tx
        self.n_f = np.zeros((N, 3))
        self.n_f[:, 0] = -ty
        self.n_f[:, 1] = tx
        self.n_0 = np.zeros((N, 3))
        self.n_0[:, 2] = self.kappa
        # b_raw = G x nu (nu = (-t_y, t_x)) = f (-t_x, -t_y, 0) + (0, 0, c . t).
        self.b_f = np.zeros((N, 3))
        self.b_f[:, 0] = -tx
        self.b_f[:, 1] = -ty
        self.b_0 = np.zeros((N, 3))
        self.b_0[:, 2] = c[:, 0] * tx + c[:, 1] * ty
        half_eps2 = 0.5 * np.broadcast_to(np.asarray(eps, dtype=float), (N,)) ** 2
        self.wa0 = half_eps2 / np.asarray(count, dtype=float)
        # The angle of the fitted line has variance sigma^2 / S2 (module docstring) plus the angular term.
        self.wb_endpoint = half_eps2 / np.asarray(second_moment, dtype=float)
        self.wb0 = self.wb_endpoint + angular_variance
        self.kappa2 = self.kappa**2
        self._parts = {}
        self._scales = None

    def parts(self, f):
        """n (N, 3) at focal length f and the unit directions a, b (N, 3) of V[n]: a = P_n (nu x T) /
        |G x T| moves n for a unit perpendicular offset of the line, b = P_n (G x nu) / |G x T| for a unit
        rotation (radians) of its image direction, so V[n] = wa0 a a^T + wb0 b b^T."""
        # The solver asks again at the same f (the last vanishing points of a solve, then the angular noise
        # or the line tests at that f; the solve with the angular term starts at the first one's f): the
        # parts of the last few f are kept, so callers must not change them.
        hit = self._parts.get(f)
        if hit is not None:
            return hit
        norm2 = f * f + self.kappa2
        inv = 1.0 / np.sqrt(norm2)
        n = (f * self.n_f + self.n_0) * inv[:, None]
        a = n[:, 2][:, None] * n
        a[:, 2] -= 1.0
        b = f * self.b_f + self.b_0
        b -= dot_rows(b, n)[:, None] * n
        out = (n, a * inv[:, None], b * inv[:, None])
        if len(self._parts) >= 4:
            self._parts.clear()
        self._parts[f] = out
        return out

    def with_angular(self, angular_variance):
        """The same lines with another angular variance (N,) or scalar: only wb0 changes (and the factor
        scales); the parts at any f, which do not depend on it, are shared."""
        other = copy.copy(self)
        other.wb0 = self.wb_endpoint + angular_variance
        other._scales = None
        return other

    def factor_scales(self):
        """(sqrt(wa0), sqrt(wb0)) (N,) each: V[n] = (sqrt(wa0) a)(sqrt(wa0) a)^T + (sqrt(wb0) b)(...)^T."""
        if self._scales is None:
            self._scales = (np.sqrt(self.wa0), np.sqrt(self.wb0))
        return self._scales

    def at(self, f):
        norm2 = f * f + self.kappa2
        n = (f * self.n_f + self.n_0) / np.sqrt(norm2)[:, None]
        n3 = n[:, 2]
        # a = P_n (nu x T) = P_n (0, 0, -1) = n3 n - z.
        a = n3[:, None] * n
        a[:, 2] -= 1.0
        b = f * self.b_f + self.b_0
        b -= np.einsum("ni,ni->n", b, n)[:, None] * n
        a *= np.sqrt(self.wa0 / norm2)[:, None]
        b *= np.sqrt(self.wb0 / norm2)[:, None]
        V = a[:, :, None] * a[:, None, :] + b[:, :, None] * b[:, None, :]
        return n, V


def line_nvectors_with_covariance(centroid, direction, count, second_moment, eps, principal_point, f):
    """N-vectors of fitted lines and their covariances, the general first-order form of Appendix A.

    centroid: (N, 2) pixels, a point of each line (the centroid of its points); direction: (N, 2) unit
    image directions (the sign sets the sign of n); count: (N,) number of points K; second_moment: (N,)
    S2 = sum of squared positions of the points along the line about the centroid, pixels^2; eps: (N,) or
    scalar, RMS 2-D point noise in pixels; principal_point: (2,) pixels; f: focal length in pixels used for
    the N-vectors (it need not be the true one).
    Returns n (N, 3) and V (N, 3, 3), each V exactly tangent to the unit sphere at n.
    """
    return LineBundle(centroid, direction, count, second_moment, eps, principal_point).at(f)


def endpoint_line_covariance(segments, principal_point, f, noise_px):
    """N-vectors and covariances of lines through two marked endpoints (Appendix A with K = 2).

    segments: (N, 4) rows [x1, y1, x2, y2] in pixels, each endpoint displaced by isotropic noise of RMS 2-D
    size ``noise_px`` (scalar or (N,)). The sign of n follows p1 -> p2 as in ``line_nvector_from_endpoints``.
    Returns n (N, 3), V (N, 3, 3).
    """
    centroid, direction, length = segment_geometry(segments)
    if not np.all(length > 0):
        raise CalibrationError("A marked line has zero length; drag its two endpoints apart or remove it.")
    count = np.full(length.shape, 2.0)
    return line_nvectors_with_covariance(
        centroid, direction, count, 0.5 * length**2, noise_px, principal_point, f
    )


@dataclass
class LineFit:
    """A line fitted to edge points (Appendix A).

    n: (3,) N-vector; V: (3, 3) its covariance; eps: RMS 2-D point noise in pixels (given, or estimated from
    the residuals); gamma: points per pixel of length; length: extent w of the points along the line,
    pixels; endpoints: (4,) [x1, y1, x2, y2] the extreme points projected onto the line, pixels, ordered
    like the input points; residuals: (K,) signed perpendicular distances of the points, pixels.
    centroid, direction, second_moment: the 2-D fit (pixels, unit vector, pixels^2), so that n and V can be
    re-evaluated at another focal length with ``line_nvectors_with_covariance``.
    """

    n: np.ndarray
    V: np.ndarray
    eps: float
    gamma: float
    length: float
    endpoints: np.ndarray
    residuals: np.ndarray
    centroid: np.ndarray
    direction: np.ndarray
    second_moment: float
    count: int


def fit_line(points_px, principal_point, f, noise_px=None):
    """Least-squares (orthogonal) line through edge points, with the covariance of its N-vector.

    points_px: (K, 2) pixels; the direction points from the first towards the last point. With
    ``noise_px`` None the noise is estimated from the residuals, eps^2 = 2 sum(r^2) / (K - 2) (the
    perpendicular variance is eps^2 / 2 and a line has two parameters), which needs K >= 3.
    Returns a LineFit. Raises CalibrationError for fewer than 2 (or 3) points or coincident points.
    """
    p = np.asarray(points_px, dtype=float).reshape(-1, 2)
    K = p.shape[0]
    need = 2 if noise_px is not None else 3
    if K < need:
        raise CalibrationError(
            f"An edge-point line has {K} point(s); give at least {need} points "
            "(or give line_noise_px to fit two)."
        )
    c = p.mean(axis=0)
    q = p - c
    scatter = q.T @ q
    w, vecs = np.linalg.eigh(scatter)
    t = vecs[:, 1]
    if np.dot(p[-1] - p[0], t) < 0:
        t = -t
    nu = np.array([-t[1], t[0]])
    s = q @ t
    r = q @ nu
    length = float(s.max() - s.min())
    if not length > 1e-9 * max(1.0, float(np.abs(p).max())):
        raise CalibrationError("The edge points of a line all coincide; pick points spread along the edge.")
    s2 = float(s @ s)
    if noise_px is None:
        eps = float(np.sqrt(2.0 * (r @ r) / (K - 2)))
        # Points exactly on a line would give a zero covariance and infinite weights; keep a tiny floor.
        eps = max(eps, 1e-9)
    else:
        eps = float(noise_px)
    n, V = line_nvectors_with_covariance(
        c[None], t[None], np.array([K]), np.array([s2]), eps, principal_point, f
    )
    ends = np.concatenate([c + s.min() * t, c + s.max() * t])
    return LineFit(
        n=n[0],
        V=V[0],
        eps=eps,
        gamma=K / length,
        length=length,
        endpoints=ends,
        residuals=r,
        centroid=c,
        direction=t,
        second_moment=s2,
        count=K,
    )


def centred_scatter(P, counts):
    """The scatter of many point sets stored one after another.

    P: (sum K_i, 2) pixels, the sets in order; counts: (N,) int, K_i >= 1. Returns starts (N,) (each set's
    first row in P), centroid (N, 2), q (sum K_i, 2) = P minus its set's centroid, and the entries sxx, syy,
    sxy (N,) of each set's 2 x 2 scatter matrix about its centroid (pixels^2).
    """
    starts = np.zeros(len(counts), dtype=np.result_type(counts, np.intp))
    np.cumsum(counts[:-1], out=starts[1:])
    cen = np.add.reduceat(P, starts, axis=0) / counts[:, None]
    q = P - np.repeat(cen, counts, axis=0)
    sxx = np.add.reduceat(q[:, 0] * q[:, 0], starts)
    syy = np.add.reduceat(q[:, 1] * q[:, 1], starts)
    sxy = np.add.reduceat(q[:, 0] * q[:, 1], starts)
    return starts, cen, q, sxx, syy, sxy


def fit_point_sets(point_sets):
    """Orthogonal least-squares lines through many point sets at once.

    point_sets: sequence of (K_i, 2) pixel arrays (or nested lists), K_i >= 1. Returns centroid (N, 2),
    unit direction (N, 2) (sign arbitrary), count (N,) int, and the two eigenvalues of each set's 2 x 2
    scatter matrix about its centroid, major (N,) and minor (N,) (pixels^2): major is the sum of squared
    positions along the line, minor the sum of squared residuals across it.
    """
    counts = np.array([len(p) for p in point_sets])
    P = np.concatenate([np.asarray(p, dtype=float).reshape(-1, 2) for p in point_sets])
    _, cen, _, sxx, syy, sxy = centred_scatter(P, counts)
    # the major axis of the scatter matrix lies at angle 0.5 atan2(2 sxy, sxx - syy)
    ang = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    root = 0.5 * np.hypot(sxx - syy, 2.0 * sxy)
    major = 0.5 * (sxx + syy) + root
    minor = np.maximum(0.5 * (sxx + syy) - root, 0.0)
    return cen, np.column_stack((np.cos(ang), np.sin(ang))), counts, major, minor
