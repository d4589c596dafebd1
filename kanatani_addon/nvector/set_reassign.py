# SPDX-License-Identifier: GPL-3.0-or-later
"""The segments assigned again to the solved vanishing points (the automatic mode, after line_sets.py's
step 7).

Why: the clustering of line_sets.py (steps 2-4) labels segments against a frame of three mutually
orthogonal directions. In a photo of a board on a desk the board gives two directions and the room a
third, whose lines are not orthogonal to the board's: the frame's refinement then makes the three
directions orthogonal as a compromise, and the direction of one of the board's sets moves away from its
true vanishing point by a fraction of a degree. At the 1 px tolerance of step 3 the board's long lines
on one side of the board then fall outside it (on OpenCV's chessboard photo left01, six of the nine
columns, each 210-245 px long, in no set), while the room's lines that happen to fit the compromise stay;
the sets of step 5 drop the room's direction afterwards, but the lost lines do not come back, and f rests
on the rest.

Method (:func:`reassign`, when the solve kept two sets: with three, the frame's third direction is a
scene direction and the compromise does not arise): the solve of step 7 gives each set's vanishing point
from its own lines, free of the dropped direction. Each usable segment's residual r = h sin(theta)
(step 3, pixels) is taken against these vanishing points; segments at least ``LONG_FRACTION`` of the
image's long side, in no set and not dropped by the chi-square test, that fit one of them within
``inlier_px`` are recruits. When the recruits of a set are at least ``REASSIGN_FRACTION`` of its summed
segment length (a few short edges that now fit do not change f enough to pay for another solve), they
join their sets' segments (the spare ones too, when they still fit), and steps 5-7 run again on these
labels, with the lens of the first pass (not estimated again). The new sets stand when they solve (the
photo problem with its lens too); otherwise the first ones stand. It acts on 4 of York Urban's 51
photos (20-70 ms each; the others pay under 0.4 ms for the test) and on 8 of the 13 OpenCV chessboard
photos (left01: the columns i = 0..4 come back). Pure numpy.
"""

from __future__ import annotations

import copy

import numpy as np

from .errors import CalibrationError

__all__ = ["LONG_FRACTION", "REASSIGN_FRACTION", "reassign"]

# Recruits of a set, as a fraction of its summed segment length, at which the sets are formed again.
REASSIGN_FRACTION = 0.25
# Recruits are segments at least this long (a fraction of the image's long side, as the lens's plumb lines).
LONG_FRACTION = 0.1


def _labels_from_result(work, result, names):
    """(best (N,), fits (N,) bool) of the usable segments against the solved vanishing points of the sets
    names (in that order): best the index into names, fits r < inlier_px, with r = h sin(theta) of
    line_sets' step 3 (h the half-length in pixels, theta the angle between the segment and the line from
    its midpoint to the vanishing point)."""
    R = np.asarray(result["rotation"], dtype=float)
    D = np.array([R["XYZ".index(result["vanishing_points"][k]["axis"][-1])] for k in names])
    phi = float(result["focal_px"]) / work.s
    # homogeneous vanishing points in the scaled, centred coordinates of the segments: (d_x, d_y, d_z / phi)
    P = np.c_[D[:, :2], D[:, 2] / phi]
    wx = P[:, 0, None] - work.mid[:, 0] * P[:, 2, None]
    wy = P[:, 1, None] - work.mid[:, 1] * P[:, 2, None]
    cross = np.abs(work.t[:, 0] * wy - work.t[:, 1] * wx)
    r = work.half * cross / np.maximum(np.hypot(wx, wy), 1e-300)  # (len(names), N) pixels
    best = np.argmin(r, axis=0)
    return best, r[best, np.arange(r.shape[1])] < float(work.opt["inlier_px"])


def _with_lens(w2):
    """w2.sets as line_sets' estimate_lens (no lens) or relens() (the lens of the first pass, not estimated
    again) leave them: (working points, endpoints, photo points, photo endpoints) per line."""
    for k in w2.sets:
        if w2.pts_photo is not w2.pts_all:  # relens(): working points undistorted, the photo's kept
            photo = w2._lines_of(w2.members_of[k], k, photo=True)
            w2.sets[k] = [(P, e, Pp, ep) for (P, e), (Pp, ep) in zip(w2.sets[k], photo, strict=True)]
        else:
            w2.sets[k] = [(P, e, P, e) for P, e in w2.sets[k]]


def reassign(work, chosen, check_photo=None):
    """The sets formed again with the long segments they lost (module docstring). work: line_sets' _Work
    whose sets were solved; chosen: its choose() tuple (problem, result, members_of, outlier segment
    positions, sets); check_photo(work, chosen): raises CalibrationError when the photo problem (with the
    lens) of new sets does not solve (line_sets passes its _photo_problem check; this module does not
    import line_sets). Returns (work, chosen): the given ones, or a new _Work and its choose() tuple."""
    _prob, result, members_of, outliers, _sets = chosen
    names = list(members_of)
    if len(names) != 2:
        return work, chosen  # three sets: the frame's third direction is a scene direction, not clutter
    if work.lam != 0.0 and work.pts_photo is work.pts_all:
        # a lens found but not clustered again (lens_recluster off, or its second pass failed): the
        # segments' geometry is the photo's and the solved vanishing points the undistorted problem's
        return work, chosen
    best, fits = _labels_from_result(work, result, names)
    n = len(work.usable)
    labels = np.full(n, -1)
    for j, k in enumerate(names):
        for g in members_of[k]:
            labels[g] = j
    spare = np.asarray(work.spare, dtype=int)
    labels[spare] = np.where(fits[spare], best[spare], -1)
    out = np.zeros(n, dtype=bool)
    out[np.asarray(list(outliers), dtype=int)] = True
    recruits = fits & (labels < 0) & ~out & (work.L >= LONG_FRACTION * work.s)
    if not recruits.any():
        return work, chosen
    support = np.array([sum(float(work.L[g].sum()) for g in members_of[k]) for k in names])
    gain = np.array([float(work.L[recruits & (best == j)].sum()) for j in range(len(names))])
    if not np.any(gain >= REASSIGN_FRACTION * support):
        return work, chosen
    labels[recruits] = best[recruits]
    w2 = copy.copy(work)
    w2.labels = labels
    try:
        w2.make_sets()
        _with_lens(w2)
        chosen2 = w2.choose()
        if w2.lam != 0.0 and check_photo is not None:
            check_photo(w2, chosen2)
    except CalibrationError:
        return work, chosen
    return w2, chosen2
