# SPDX-License-Identifier: GPL-3.0-or-later
"""Which lines of a detected set agree with the set's vanishing point, each judged by its own evidence.

The clustering of line_sets.py accepts a segment into a set when its endpoints lie within ``inlier_px``
(about a pixel) of the line from its midpoint to the vanishing point. For a long line that is a tight
test; for a short one it is loose: a 30 px segment may turn by 4 degrees and pass. In a photo of a
chessboard, dozens of short edges of the room are nearly parallel in the image to the board's rows and
columns, fill the sets beside the board's long lines, and the solver's noise model, fitted to all lines
at once, then grows until it accepts them (f comes out tens of percent off). Here every line is judged by
the evidence it carries: its direction is known to sigma_theta^2 = sigma^2 / S2 (the total-least-squares
angle variance, S2 the spread of its edge points along it, sigma the set's pooled edge-point noise), and
it agrees with the vanishing point v when theta^2 / (sigma_theta^2 + kappa^2) is below the 99.9% point
of chi2(1) (theta the angle between the line and the direction from its centroid to v, kappa an angular
noise of the scene's edges). A long chessboard row then weighs what its hundreds of edge points say, and a
short edge of the clutter must agree within its own, wider, tolerance.

Method (:func:`consistent_lines`, per set; pure numpy, no solve of the camera):

1. Each line's centroid c_i, direction and S2_i, and its RMS residual; sigma = the length-weighted
   median RMS of the set's lines (robust: a few curved edges do not inflate it, nor do many short edges of
   clutter), at least ``SIGMA_FLOOR_PX``. Lines whose
   RMS exceeds ``STRAIGHT_FACTOR`` sigma are dropped: their points do not follow a straight edge.
2. The vanishing point v (homogeneous, in coordinates centred on the principal point and scaled by the
   image's long side) minimises sum_i w_i sin^2(theta_i), w_i = 1 / (sigma_theta_i^2 + kappa^2), by
   iteratively reweighted eigenvectors: sin theta_i = (n_i . v) / |v_xy - c_i v_z| (n_i the line's
   homogeneous line vector with a unit normal), so each iteration takes the smallest eigenvector of
   sum_i w_i n_i n_i^T / |v_xy - c_i v_z|^2 at the previous v. The start is v of the length-weighted
   lines; the first iteration weighs by the lines' own precision alone (kappa = 0: the long, precise
   lines place v), the later ones by w_i times Tukey's biweight (1 - z_i / chi2_999)^2 of the statistic
   z_i below, so that the many short edges of clutter cannot pull v once kappa makes all lines weigh
   alike.
3. kappa is fitted robustly: the smallest value at which the length-weighted median of the lines' statistics
   z_i = theta_i^2 / (sigma_theta_i^2 + kappa^2) is the median of chi2(1) (0 when it already is below).
   Weighted by length, the board's long lines set it, not the many short edges around them. It is fitted
   in the first round, on all the set's lines (at each iteration's v), and kept after: refitted on the
   survivors it would shrink round after round and peel sound lines off.
4. Lines with z_i above the 99.9% point and above a tenth of the largest z are dropped (the clear ones of
   this round: a gross outlier pulls v), and steps 2 and 4 repeat until none is dropped. At least
   ``min_keep`` lines are kept.
"""

from __future__ import annotations

import math

import numpy as np

from .lines import fit_point_sets
from .stats import chi2_quantile

__all__ = ["consistent_lines"]

CHI2_1_999 = chi2_quantile(0.999, 1)
CHI2_1_MEDIAN = chi2_quantile(0.5, 1)
SIGMA_FLOOR_PX = 0.05
# A line whose RMS residual exceeds this many times the set's median is not a straight edge (step 1).
STRAIGHT_FACTOR = 3.0
IRLS_ITERATIONS = 6


def _line_stats(lines):
    """Per line: centroid (N, 2), unit direction (N, 2), S2 (N,) (pixels^2), RMS residual (N,) (pixels)."""
    cen, dirs, counts, major, minor = fit_point_sets(lines)
    return cen, dirs, major, np.sqrt(minor / np.maximum(counts - 2, 1))


def _weighted_median(x, w):
    o = np.argsort(x, kind="stable")
    cw = np.cumsum(w[o])
    return float(x[o][min(int(np.searchsorted(cw, 0.5 * cw[-1])), len(x) - 1)])


def _sin_theta(nvec, cen, v):
    """sin of the angle between each line and the direction from its centroid to v (N,)."""
    dx = v[0] - cen[:, 0] * v[2]
    dy = v[1] - cen[:, 1] * v[2]
    return (nvec @ v) / np.maximum(np.hypot(dx, dy), 1e-300)


def consistent_lines(lines, principal_point, scale, min_keep=2, max_rounds=8):
    """Which lines of one set agree with its vanishing point, by their own evidence (module docstring).

    lines: list of N (K_i, 2) edge-point arrays (pixels, K_i >= 2), the lines of one set; principal_point:
    (2,) pixels; scale: a length in pixels (the image's long side) for the centred, scaled coordinates.
    Returns (N,) bool: True for the lines kept. Sets of at most min_keep lines are kept whole.
    """
    N = len(lines)
    keep = np.ones(N, dtype=bool)
    if N <= max(min_keep, 2):
        return keep
    cen_px, dirs, s2, rms = _line_stats(lines)
    length = 2.0 * np.sqrt(3.0 * s2 / np.array([len(p) for p in lines]))  # of an even spread of points
    sigma = max(_weighted_median(rms, length), SIGMA_FLOOR_PX)
    # step 1: a line whose edge points scatter far more than the set's are not a straight edge
    straight = rms <= STRAIGHT_FACTOR * sigma
    if straight.sum() >= min_keep:
        keep &= straight
    var_theta = sigma * sigma / np.maximum(s2, 1e-12)  # radians^2
    cen = (cen_px - np.asarray(principal_point, dtype=float)) / float(scale)
    # homogeneous lines with unit normals in the scaled coordinates: n = (a, b, -(a cx + b cy))
    nrm = np.column_stack((-dirs[:, 1], dirs[:, 0]))
    nvec = np.column_stack((nrm, -np.sum(nrm * cen, axis=1)))
    kappa2, first_round = 0.0, True
    for _ in range(max_rounds):
        idx = np.flatnonzero(keep)
        # the kept lines' arrays once per round (the same values and layouts as indexing them at each use)
        nv, cx, cy, vt, ln = nvec[idx], cen[idx, 0], cen[idx, 1], var_theta[idx], length[idx]
        # a rough v from the lines weighted by length, then the evidence weights (step 2)
        v = np.linalg.eigh((nv * ln[:, None]).T @ nv)[1][:, 0]
        th2 = None  # sin^2 theta at v, when known (the first round computes it for kappa)
        for it in range(IRLS_ITERATIONS):
            dx = v[0] - cx * v[2]
            dy = v[1] - cy * v[2]
            d2 = np.maximum(dx * dx + dy * dy, 1e-300)
            if it == 0:
                # the lines' own precision only: the long, precise lines place v, clutter cannot pull it
                wt = 1.0 / (vt * d2)
            else:
                # Tukey's biweight on the statistic: clear outliers of this round do not pull v either
                if th2 is None:
                    th2 = ((nv @ v) / np.maximum(np.hypot(dx, dy), 1e-300)) ** 2  # _sin_theta at v
                vk = vt + kappa2
                z = th2 / vk
                wt = np.maximum(1.0 - z / CHI2_1_999, 0.0) ** 2 / (vk * d2)
                if not np.any(wt > 0):
                    wt = 1.0 / (vk * d2)
            v = np.linalg.eigh((nv * wt[:, None]).T @ nv)[1][:, 0]
            th2 = None
            # kappa from this iteration's residuals (step 3), for the weights of the next; fitted in the
            # first round only, on all the set's lines: refitted on the survivors it would shrink round
            # after round and peel sound lines off
            if first_round:
                th2 = _sin_theta(nv, cen[idx], v) ** 2
                kappa2 = _fit_kappa2(th2, vt, ln)
        first_round = False
        th2 = _sin_theta(nvec, cen, v) ** 2
        z = th2 / (var_theta + kappa2)
        zk = z[keep]
        bad = keep & (z > max(CHI2_1_999, 0.1 * float(zk.max())))
        if not bad.any():
            break
        if keep.sum() - bad.sum() < min_keep:
            # keep the min_keep best of the remaining lines
            order = idx[np.argsort(z[idx], kind="stable")]
            keep[:] = False
            keep[order[:min_keep]] = True
            break
        keep &= ~bad
    return keep


def _fit_kappa2(th2, var_theta, weight):
    """The smallest kappa^2 (radians^2) at which the weighted median of th2 / (var_theta + kappa^2) is at
    most the median m of chi2(1), in closed form: line i's statistic is at most m when kappa^2 >= k_i =
    th2_i / m - var_theta_i, so the answer is the weighted median of the k_i (0 when it is negative),
    at most (10 deg)^2."""
    k = th2 / CHI2_1_MEDIAN - var_theta
    return min(max(_weighted_median(k, weight), 0.0), math.radians(10.0) ** 2)
