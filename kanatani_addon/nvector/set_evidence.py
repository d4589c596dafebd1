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

__all__ = ["consistent_lines", "consistent_lines_many"]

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
    return consistent_lines_many([lines], principal_point, scale, min_keep, max_rounds)[0]


def consistent_lines_many(sets, principal_point, scale, min_keep=2, max_rounds=8):
    """consistent_lines of several sets (a list of lists of lines) at once: a list of (N_s,) bool.

    Each set is judged alone, as consistent_lines judges it; the sets' rounds run side by side, and the
    arithmetic of a round that is elementwise runs on all sets' lines in one array (the products that
    are sums, the sets' moment matrices and their lines' dot products with v, are formed set by set, and
    the eigenvectors of all sets' moment matrices come from one call: the same values as set by set)."""
    keeps = [np.ones(len(s), dtype=bool) for s in sets]
    todo = [i for i, s in enumerate(sets) if len(s) > max(min_keep, 2)]
    if not todo:
        return keeps
    lines = [P for i in todo for P in sets[i]]
    cen_px, dirs, s2, rms = _line_stats(lines)
    length = 2.0 * np.sqrt(3.0 * s2 / np.array([len(p) for p in lines]))  # of an even spread of points
    cen = (cen_px - np.asarray(principal_point, dtype=float)) / float(scale)
    # homogeneous lines with unit normals in the scaled coordinates: n = (a, b, -(a cx + b cy))
    nrm = np.column_stack((-dirs[:, 1], dirs[:, 0]))
    nvec = np.column_stack((nrm, -np.sum(nrm * cen, axis=1)))
    st, b0 = [], 0
    for i in todo:
        b1 = b0 + len(sets[i])
        keep = keeps[i]
        sigma = max(_weighted_median(rms[b0:b1], length[b0:b1]), SIGMA_FLOOR_PX)
        # step 1: a line whose edge points scatter far more than the set's are not a straight edge
        straight = rms[b0:b1] <= STRAIGHT_FACTOR * sigma
        if straight.sum() >= min_keep:
            keep &= straight
        var_theta = sigma * sigma / np.maximum(s2[b0:b1], 1e-12)  # radians^2
        # (each set's arrays of its own: the products below see the layouts consistent_lines gave them)
        st.append({"keep": keep, "vt": var_theta, "cen": cen[b0:b1].copy(), "nvec": nvec[b0:b1].copy()})
        st[-1]["len"] = length[b0:b1]
        b0 = b1
    active = list(range(len(st)))
    for rnd in range(max_rounds):
        if not active:
            break
        first_round = rnd == 0
        for k in active:
            e = st[k]
            idx = np.flatnonzero(e["keep"])
            e["idx"], e["nv"] = idx, e["nvec"][idx]
        sid = np.repeat(np.arange(len(active)), [len(st[k]["idx"]) for k in active])
        bounds = np.concatenate(([0], np.cumsum([len(st[k]["idx"]) for k in active]))).tolist()
        cx = np.concatenate([st[k]["cen"][st[k]["idx"], 0] for k in active])
        cy = np.concatenate([st[k]["cen"][st[k]["idx"], 1] for k in active])
        vt = np.concatenate([st[k]["vt"][st[k]["idx"]] for k in active])
        ln = [st[k]["len"][st[k]["idx"]] for k in active]
        # a rough v from the lines weighted by length, then the evidence weights (step 2)
        vecs = np.linalg.eigh(
            np.array([(st[k]["nv"] * ln[a][:, None]).T @ st[k]["nv"] for a, k in enumerate(active)])
        )
        vs = [vecs[1][a][:, 0] for a in range(len(active))]
        th2 = None  # sin^2 theta at v, when known (the first round computes it for kappa)
        for it in range(IRLS_ITERATIONS):
            V = np.array(vs)[sid]
            dx = V[:, 0] - cx * V[:, 2]
            dy = V[:, 1] - cy * V[:, 2]
            d2 = np.maximum(dx * dx + dy * dy, 1e-300)
            if it == 0:
                # the lines' own precision only: the long, precise lines place v, clutter cannot pull it
                wt = 1.0 / (vt * d2)
            else:
                # Tukey's biweight on the statistic: clear outliers of this round do not pull v either
                if th2 is None:  # _sin_theta at v
                    num = np.concatenate([st[k]["nv"] @ vs[a] for a, k in enumerate(active)])
                    th2 = (num / np.maximum(np.hypot(dx, dy), 1e-300)) ** 2
                vk = vt + np.array([st[k].get("kappa2", 0.0) for k in active])[sid]
                z = th2 / vk
                wt = np.maximum(1.0 - z / CHI2_1_999, 0.0) ** 2 / (vk * d2)
                for a in range(len(active)):
                    lo, hi = bounds[a], bounds[a + 1]
                    if not np.any(wt[lo:hi] > 0):
                        wt[lo:hi] = 1.0 / (vk[lo:hi] * d2[lo:hi])
            M = [
                (st[k]["nv"] * wt[bounds[a] : bounds[a + 1], None]).T @ st[k]["nv"]
                for a, k in enumerate(active)
            ]
            vecs = np.linalg.eigh(np.array(M))
            vs = [vecs[1][a][:, 0] for a in range(len(active))]
            th2 = None
            # kappa from this iteration's residuals (step 3), for the weights of the next; fitted in the
            # first round only, on all the set's lines: refitted on the survivors it would shrink round
            # after round and peel sound lines off
            if first_round:
                parts = []
                for a, k in enumerate(active):
                    e = st[k]
                    t2 = _sin_theta(e["nv"], e["cen"][e["idx"]], vs[a]) ** 2
                    e["kappa2"] = _fit_kappa2(t2, e["vt"][e["idx"]], ln[a])
                    parts.append(t2)
                th2 = np.concatenate(parts)
        still = []
        for a, k in enumerate(active):
            e = st[k]
            keep, idx = e["keep"], e["idx"]
            z = _sin_theta(e["nvec"], e["cen"], vs[a]) ** 2 / (e["vt"] + e.get("kappa2", 0.0))
            zk = z[keep]
            bad = keep & (z > max(CHI2_1_999, 0.1 * float(zk.max())))
            if not bad.any():
                continue
            if keep.sum() - bad.sum() < min_keep:
                # keep the min_keep best of the remaining lines
                order = idx[np.argsort(z[idx], kind="stable")]
                keep[:] = False
                keep[order[:min_keep]] = True
                continue
            keep &= ~bad
            still.append(k)
        active = still
    return keeps


def _fit_kappa2(th2, var_theta, weight):
    """The smallest kappa^2 (radians^2) at which the weighted median of th2 / (var_theta + kappa^2) is at
    most the median m of chi2(1), in closed form: line i's statistic is at most m when kappa^2 >= k_i =
    th2_i / m - var_theta_i, so the answer is the weighted median of the k_i (0 when it is negative),
    at most (10 deg)^2."""
    k = th2 / CHI2_1_MEDIAN - var_theta
    return min(max(_weighted_median(k, weight), 0.0), math.radians(10.0) ** 2)
