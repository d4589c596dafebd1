# SPDX-License-Identifier: GPL-3.0-or-later
"""One radial lens coefficient from the line sets: the lines of a set must meet at one point.

Beyond the paper (step 6b of line_sets.py). Radial distortion moves a point along its radius by an amount
that grows with the cube of the radius, so it turns an image line far from the principal point more than
one near it, and the lines of one set of parallel scene lines no longer meet at one point. The
undistortion u = c + d (1 + lam |d|^2) (c the principal point, d = u_photo - c, pixels) with the right lam
makes them meet again. This signal does not need long bowed edges: the plumb-line fit
(line_sets.estimate_radial_distortion) sees a lens only through the sagitta of each edge, a small fraction
of a pixel on short or central segments, while the concurrency of a set uses where its lines lie relative
to each other across the whole image. It measures directly what the solve needs, since the vanishing
points are the lines' common points.

The objective, in coordinates centred on c and scaled by h = s / 2 (s the image's long side), with
x = lam h^2 dimensionless:

    F(x) = sum over the sets' lines i of min(theta_i^2 S_i, cap_i)      (pixels^2 after scaling back)

For line i (all edge points of its collinear segments, K_i points, centroid c_i and scatter S_i along
its total-least-squares direction u_i, after undistortion at x), theta_i = (l_i . p) / |p_xy - c_i p_z| is
the angle by which it must turn about c_i to pass through its set's common point p (homogeneous), with
l_i = (-u_y, u_x, u_y c_x - u_x c_y); theta_i^2 S_i is the sum of squared distances that the turn adds to
its points, so F is a sum of squared point distances. p is the smallest eigenvector of
sum_i w_i l_i l_i^T with w_i = S_i / |p_xy - c_i p_z|^2 (two reweighting passes from w_i = S_i), the
least-squares common point of the set. The cap, (cap_px)^2 K_i, keeps a clutter line that joined a set
(a kerb, a reflection) from deciding the lens: beyond cap_px of RMS misfit it adds a constant.

The undistorted points are linear in x (d + x d |d|^2), so each line's centroid is linear and its scatter
matrix quadratic in x: their coefficients are summed once, and F costs O(lines) per evaluation.

The estimate: x_hat minimises F (a grid over |k1| <= 0.4 at the given f, then successive parabolic
interpolation). Its standard error is the cluster-robust (sandwich) one, se^2 = n / (n - p) sum_i g_i^2 /
H^2 with g_i = dF_i/dx at x_hat, H = d^2F/dx^2, n lines and p = 2 (sets) + 1 shared parameters: the lines
are the independent units (the edge points of one line are correlated, and scene texture or a misassigned
edge moves whole lines, which the points' residuals would not show). A weak Gaussian prior shrinks the
coefficient towards 0: k1 of u_d = c + d (1 + k1 |d|^2 / f^2) ~ N(0, prior_k1^2), prior_k1 = 0.1 by default
(the normalised model of OpenCV's k1: calibrated phone and consumer cameras mostly have |k1| below 0.1,
wide-angle lenses up to about 0.3; fisheye lenses are outside the model). With F scaled to a negative log
likelihood (its curvature at x_hat made 1 / se^2), the posterior mode is x_hat se_p^2 / (se_p^2 + se^2) in
x_hat's basin, se_p the prior's width in x at the given f; when the prior moves the minimum into another
basin of F (a far minimum that only a few lines favour), that minimum is searched for instead.
Throughout, k1 = -lam f^2 = -x (2 f / s)^2. Whether the lens is kept at all (its fit at least
``lens_min_z`` standard errors from 0) is line_sets.py's decision. Pure numpy.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["LensEstimate", "estimate_lens_from_sets"]


class LensEstimate:
    """The result of estimate_lens_from_sets: lam (1 / pixels^2, the posterior mean, 0 when no set has
    three lines or the data do not determine it), lam_fit (the minimiser of F alone), se (its standard
    error, 1 / pixels^2, inf when undetermined) and lines (how many lines counted)."""

    __slots__ = ("lam", "lam_fit", "se", "lines")

    def __init__(self, lam, lam_fit, se, lines):
        self.lam, self.lam_fit, self.se, self.lines = float(lam), float(lam_fit), float(se), int(lines)

    def __repr__(self):
        return (
            f"LensEstimate(lam={self.lam:.6g}, lam_fit={self.lam_fit:.6g}, se={self.se:.3g}, "
            f"lines={self.lines})"
        )


class _Moments:
    """Per-line sums that give each line's centroid and scatter matrix at any x in O(lines).

    lines: list of (K_i, 2) pixels; pp (2,); h: the scale (pixels). With d the centred, scaled points and
    e = d |d|^2, a point undistorted at x is d + x e; per line, with d' and e' the deviations from the
    line's means, cen(x) = mean(d) + x mean(e) and the scatter is S_dd + x (S_de + S_ed) + x^2 S_ee."""

    def __init__(self, lines, pp, h):
        counts = np.array([len(p) for p in lines])
        P = np.concatenate([np.asarray(p, dtype=float).reshape(-1, 2) for p in lines])
        d = (P - pp) / h
        e = d * np.sum(d * d, axis=1, keepdims=True)
        starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
        k = counts[:, None].astype(float)
        self.cd = np.add.reduceat(d, starts, axis=0) / k
        self.ce = np.add.reduceat(e, starts, axis=0) / k
        dq = d - np.repeat(self.cd, counts, axis=0)
        eq = e - np.repeat(self.ce, counts, axis=0)

        def sums(a, b):  # the xx, yy, xy entries of sum a b^T, symmetrised
            return np.column_stack(
                (
                    np.add.reduceat(a[:, 0] * b[:, 0], starts),
                    np.add.reduceat(a[:, 1] * b[:, 1], starts),
                    0.5 * np.add.reduceat(a[:, 0] * b[:, 1] + a[:, 1] * b[:, 0], starts),
                )
            )

        self.s0, self.s1, self.s2 = sums(dq, dq), 2.0 * sums(dq, eq), sums(eq, eq)
        self.counts = counts

    def at(self, x):
        """Centroids (N, 2), scatter along (N,) and unit directions (N, 2) at x (scaled units); x may be
        an array (G,) of values, and the results then have a leading axis of G (the same values as at
        each x alone)."""
        x = np.asarray(x, dtype=float)[..., None, None]
        cen = self.cd + x * self.ce
        s = self.s0 + x * self.s1 + (x * x) * self.s2
        sxx, syy, sxy = s[..., 0], s[..., 1], s[..., 2]
        along = 0.5 * (sxx + syy) + 0.5 * np.hypot(sxx - syy, 2.0 * sxy)
        ang = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
        if x.ndim == 2:  # a single x: the arrays as they were
            cen, along, ang = cen.reshape(-1, 2), along.reshape(-1), ang.reshape(-1)
        return cen, along, np.stack((np.cos(ang), np.sin(ang)), axis=-1)


def _concurrency(set_lines, pp, scale, cap_px):
    """F of the module docstring as per-line values: a function x -> (N,) (pixels^2), or of an array of
    x (G,) -> (G, N) (each row the values at its x: the grid is evaluated in one call)."""
    h = 0.5 * float(scale)
    lines = [P for s in set_lines for P in s]
    sid = np.repeat(np.arange(len(set_lines)), [len(s) for s in set_lines])
    starts = np.concatenate(([0], np.cumsum([len(s) for s in set_lines])[:-1]))
    mom = _Moments(lines, np.asarray(pp, dtype=float), h)
    cap = (float(cap_px) / h) ** 2 * mom.counts
    h2 = h * h

    def per_line(x):
        cen, along, u = mom.at(x)
        ln = np.stack((-u[..., 1], u[..., 0], u[..., 1] * cen[..., 0] - u[..., 0] * cen[..., 1]), axis=-1)
        w = along
        for _ in range(2):
            # each set's weighted scatter of its lines' homogeneous vectors: the common point is the
            # eigenvector of the smallest eigenvalue
            A = np.add.reduceat((ln * w[..., None])[..., :, None] * ln[..., None, :], starts, axis=-3)
            p = np.linalg.eigh(A)[1][..., :, 0][..., sid, :]
            den = (p[..., 0] - cen[..., 0] * p[..., 2]) ** 2 + (p[..., 1] - cen[..., 1] * p[..., 2]) ** 2
            w = along / np.maximum(den, 1e-300)
        return np.minimum(w * np.sum(ln * p, axis=-1) ** 2, cap) * h2

    return per_line


def _minimise(total, grid, vals):
    """x minimising total(x) (a scalar function): the best of the grid points (vals their values), then
    successive parabolic interpolation (the vertex of the parabola through the three best points replaces
    the worst; about one evaluation per step). Returns x, or None when the parabola does not curve
    upwards (the function is flat there: every line capped, or no line informative)."""
    j = min(max(int(np.argmin(vals)), 1), len(grid) - 2)
    xs, fs = [float(v) for v in grid[j - 1 : j + 2]], [float(v) for v in vals[j - 1 : j + 2]]
    tol = 1e-9 * float(grid[-1] - grid[0])
    lo, hi = float(grid[0]), float(grid[-1])
    for step in range(40):
        (x0, x1, x2), (f0, f1, f2) = xs, fs
        # the vertex of the parabola through three points (divided differences)
        d01, d12 = (f1 - f0) / (x1 - x0), (f2 - f1) / (x2 - x1)
        c = (d12 - d01) / (x2 - x0)
        if not c > 0.0:
            # at the grid: no minimum there; later: the points are so close that rounding decides
            return None if step == 0 else xs[int(np.argmin(fs))]
        best = xs[int(np.argmin(fs))]
        v = min(max(0.5 * (x0 + x1) - 0.5 * d01 / c, lo), hi)
        if abs(v - best) < tol or v in xs:
            return best if abs(v - best) >= tol else v
        fv = total(v)
        worst = int(np.argmax(fs))
        xs[worst], fs[worst] = v, fv
        order = np.argsort(xs)
        xs, fs = [xs[i] for i in order], [fs[i] for i in order]
    return xs[int(np.argmin(fs))]


def _fit(F, n, params, grid):
    """The minimiser x of sum(F(x)) (F: x -> per-unit values, n units, params parameters shared by them), its
    sandwich variance se2 and the curvature curv of the sum there, and the sum's values on the grid; None
    when the sum has no minimum with upward curvature."""

    def total(x):
        return float(np.sum(F(x)))

    vals = np.sum(F(np.asarray(grid, dtype=float)), axis=-1)  # total at each grid point, in one call
    x = _minimise(total, grid, vals)
    if x is None or n <= params:
        return None
    # the sandwich variance: per-unit slopes and the total curvature by central differences
    dx = 1e-3 * float(grid[1] - grid[0])
    fm, f0, fp = F(np.array([x - dx, x, x + dx]))
    g = (fp - fm) / (2.0 * dx)
    curv = float(np.sum(fm - 2.0 * f0 + fp)) / dx**2
    if not curv > 0.0:
        return None
    return x, float(np.sum(g * g)) * n / (n - params) / curv**2, curv, vals, total


def estimate_lens_from_sets(set_lines, principal_point, scale, focal_px, prior_k1=0.1, cap_px=2.0):
    """The radial coefficient lam (1 / pixels^2) of u = c + d (1 + lam |d|^2) that makes each set's lines
    meet at one point, with its cluster-robust standard error, and its posterior mode under a Gaussian
    prior (module docstring).

    set_lines: list (one per set) of lists of (K_i, 2) edge points of the set's lines, pixels (only sets
    of at least three lines with three points each count: two lines always meet); principal_point: (2,)
    pixels; scale: the image's long side, pixels; focal_px: f in pixels (the clustering's estimate), which
    converts the prior on k1 = -lam f^2 into one on lam and sets the search range (|k1| <= 0.4);
    prior_k1: the prior's standard deviation of k1 (None: no prior); cap_px: the RMS misfit in pixels
    beyond which a line adds a constant. Returns a LensEstimate.
    """
    sets = [[np.asarray(P, dtype=float) for P in s if len(P) >= 3] for s in set_lines]
    sets = [s for s in sets if len(s) >= 3]
    n = sum(len(s) for s in sets)
    h = 0.5 * float(scale)
    c = (float(focal_px) / h) ** 2  # k1 = -x c
    grid = np.linspace(-0.4, 0.4, 9) / c
    fit = (
        _fit(_concurrency(sets, principal_point, scale, cap_px), n, 2 * len(sets) + 1, grid) if sets else None
    )
    if fit is None:
        return LensEstimate(0.0, 0.0, math.inf, n)
    x, se2, curv, vals, total = fit
    if prior_k1 is None:
        return LensEstimate(x / h**2, x / h**2, math.sqrt(se2) / h**2, n)
    # The posterior mode: F scaled so that its curvature at the minimum is 1 / se^2 (the negative log
    # likelihood to second order, F / (curv se^2)), plus the prior's x^2 / (2 sp^2). In the minimum's own
    # basin it is x sp^2 / (sp^2 + se^2) (quadratic there); when the grid puts the posterior's minimum
    # elsewhere (a clutter line that fits only at a large lens, or all lines capped far away, against a
    # weaker minimum nearer 0), it is searched for from there.
    alpha, sp2 = 1.0 / (curv * se2), (float(prior_k1) / c) ** 2
    prior_vals = alpha * vals + 0.5 * grid * grid / sp2
    if abs(int(np.argmin(prior_vals)) - int(np.argmin(np.abs(grid - x)))) <= 1:
        post = x * sp2 / (sp2 + se2)
    else:
        post = _minimise(lambda x: alpha * total(x) + 0.5 * x * x / sp2, grid, prior_vals)
        if post is None:
            post = 0.0
    return LensEstimate(post / h**2, x / h**2, math.sqrt(se2) / h**2, n)
