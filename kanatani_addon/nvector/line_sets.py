# SPDX-License-Identifier: GPL-3.0-or-later
"""Line sets found automatically: straight segments -> two or three mutually orthogonal sets -> a problem.

The front door is :func:`detect_line_sets` (grey image -> problem dict, docs/problem-schema.md);
:func:`line_sets_from_segments` does the same from segments already detected (segments.py).

Method (f unknown unless given; the principal point is given or the image centre):

1. Segments shorter than ``min_length_px`` are dropped; at most ``max_segments`` of the longest are kept.
   Coordinates are centred on the principal point and scaled by s = max(W, H), so that an image point u and
   a scene direction (X, Y, Z) are related by u = phi (X / Z, Y / Z) with phi = f / s (Eq. 10 of the paper
   with f0 = s). A segment's image line is l = N[(u1, 1) x (u2, 1)]; its plane through the centre has the
   normal (phi l_x, phi l_y, l_z), and a vanishing point v = (v_x, v_y, v_z) (homogeneous u) is the
   direction (v_x, v_y, phi v_z).
2. Minimal-sample hypotheses of an orthogonal frame (Manhattan world), drawn with probability in
   proportion to segment length:
   - "2 + 2" (f unknown): v1 = l_i x l_j and v2 = l_k x l_l; orthogonality of the two directions,
     v1x v2x + v1y v2y + phi^2 v1z v2z = 0 (Eq. 17 in this form), gives phi, kept when it lies in
     ``focal_range`` (multiples of s); d3 = d1 x d2.
   - "2 + 1": v1 = l_i x l_j, phi given or drawn log-uniformly from ``focal_range``, d2 = N[d1 x n_k] (on
     the plane of segment k and orthogonal to d1), d3 = d1 x d2. These cover frames whose second vanishing
     point is near infinity, where the 2 + 2 phi is ill-conditioned.
3. Score: a segment of half-length h (pixels) and unit image direction t agrees with a vanishing point P
   when the line from its midpoint to P turns it by a small angle theta: the residual r = h sin(theta) is
   how far its endpoints lie from that line, in pixels. Each segment counts for its best vanishing point
   with weight length * max(0, 1 - (r / tau)^2) (a truncated quadratic, as in MSAC), tau = ``inlier_px``.
   With f unknown the score is multiplied by a weak log-normal prior on phi (``focal_prior``, sigma = ln 3,
   centred on f = s): near-affine frames (large f) fit many nearly parallel segments about as well as the
   true frame, and the prior breaks such near-ties towards ordinary fields of view.
4. Local refinement of the ``local_refine`` best-scoring samples, each climbing to a local maximum of
   the score of step 3; the refined frame with the best score (with the prior) wins (local optimisation
   as in LO-RANSAC: a minimal sample is a noisy frame, and the refined best sample is often not the best
   refined one). The climb is on the score without the prior (which only ranks the maxima: climbing on it
   would pull phi towards f = s). First a few least-squares rounds: segments are assigned to their best
   vanishing point (r < tau); each set's direction is the least-squares common point of its segments'
   planes (smallest eigenvector of sum_i w_i n_i n_i^T, w = length); with f unknown phi is re-fitted to
   the pairwise orthogonality conditions; the three directions are replaced by the nearest rotation. A
   round is kept only when it raises the score (that fit is not the score's maximum, and on York Urban
   photos it often lowered the score, far from the true frame), and the rounds stop at the first that
   does not. Then ``polish_iterations`` Levenberg-Marquardt steps (all candidates at once): with the
   assignment fixed, the score is sum L_i - sum L_i (r_i / tau)^2 over the assigned segments, so a
   Gauss-Newton step on the residuals r_i over a rotation vector and ln phi raises it; the damping makes
   every step one that raises the score, and the assignment is made again before each. Samples in one
   basin of the score so end at one frame, and the frame (with it the sets, the lens and f) depends on
   the random draw far less than when the rounds' fixed point was taken.
5. Sets of fewer than ``min_set_lines`` lines, or whose summed segment length is below ``min_set_support``
   times that of the strongest set (a few clutter segments that happen to fit the third direction), are
   dropped (so a floor, one facade or a board gives two sets), and so is a third set that keeps fewer
   than ``min_set_lines`` distinct lines once its collinear fragments are merged; fewer than two
   remaining sets is a CalibrationError. With ``evidence_test``, each set's merged lines (below) are judged
   by their own edge points against the set's vanishing point (set_evidence.py), which removes the short
   clutter edges that pass step 3's pixel tolerance beside a board's long lines. Collinear fragments
   of one edge (the same image line
   within ``merge_px``) are merged into one edge-point line, so that a broken edge counts once. The
   ``max_lines_per_set`` longest lines of each set go into the problem; the others are "spare" (consistent,
   but they add little to the longer ones and would slow the live re-solve). A line keeps
   at most ``max_points_per_line`` of its edge points, evenly spread along it: neighbouring edge points of a
   smoothed gradient are correlated, so a few dozen carry nearly all of a line's information, and Appendix
   A's independent-point covariance is more honest for them (and the problem stays small).
6. Axes (a documented, stable rule): with three sets, Z is the set whose lines are the most vertical in the
   image (largest length-weighted mean |t_y|), and of the other two X is the more horizontal (largest
   mean |t_x|), Y the remaining one. With two sets, the more vertical one is Z when its lines are on
   average within 30 degrees of the image vertical (a facade: sets x and z), otherwise the sets are X (the
   more horizontal) and Y (a floor or a board). Lines are drawn left to right in x and y, bottom to top in
   z. The solver's sign rules (docs/problem-schema.md) then fix the axis signs.
6b. The lens (beyond the paper, ``estimate_lens``, f unknown): barrel distortion moves points outwards by
   an amount that grows with the cube of their radius, which bows long edges and moves every vanishing
   point outwards (f comes out too large; York Urban's photos show it). One radial coefficient lam of the
   undistortion u = c + d (1 + lam |d|^2) (c the principal point, d = u_photo - c) is fitted to the
   concurrency of the sets (``lens_method`` "sets", lens_from_sets.py): after undistortion the lines of
   a set must meet at one point, and a lens turns lines far from the centre more than near ones. Each
   line counts with all the edge points of its collinear segments. The fit's standard error is the
   cluster-robust one (the lines are the independent units), and a weak Gaussian prior on k1 = -lam f^2
   (standard deviation 0.1, ordinary photo lenses; f from the clustering) shrinks it towards 0. The lens
   is none when the fit does not determine its sign (|lam| below ``lens_min_z`` standard errors: on a
   lens-free photo a lens fitted to noise would only cost a second pass and bend f), or when it moves no
   image point by ``lens_negligible_px``. ``lens_method`` "plumb" is the straightness of the sets' long
   segments instead (plumb-line calibration, :func:`estimate_radial_distortion`, kept when significant):
   on short or central edges the sagitta is a small fraction of a pixel and it often finds no lens.
   The default, "sets_plumb", fits the concurrency first and the straightness when the concurrency does
   not determine a lens: a weak lens bows long board edges measurably long before it makes the few lines
   of a board's set miss their common point (York Urban, 51 photos, seeds 0-3: median 9.2 / 10.0 / 9.1 /
   9.1 px against 10.0 / 11.4 / 9.4 / 9.6 with "sets" alone; the 13 OpenCV chessboard photos: 9 against
   6 within 1% of the hand-marked f).
   The solves of step 7 then run on undistorted points, and the returned problem keeps the photo's points
   with "lens_distortion": {"k1": -lam f^2} (the same model to first order, docs/problem-schema.md).
6c. Clustering again through the lens (``lens_recluster``, when step 6b found one): at the 1 px tolerance
   of step 3 the true frame explains bowed edges worse than straight ones, and on York Urban photos a
   frame at a larger f that fits clutter (kerbs, paths) then often outscores it. The usable segments are
   undistorted with step 6b's lam and steps 3-5 run again on them, started from the first pass's frame
   and its refined candidates of step 4 (the lens moves them only a little, and step 4's climb follows
   them to the undistorted segments' maximum; ``lens_hypotheses`` fresh samples besides, none by default:
   fresh draws made the second pass's frame depend on the seed); the lines keep their photo points for
   the returned problem. When the second pass fails (no two sets, or its photo problem, with the
   first-order k1, does not solve), the first pass stands.
   With ``lens_refit`` (and ``lens_method`` "sets" or "sets_plumb"), the lens is fitted again to the
   second pass's sets (clustered on nearly straight segments, they hold fewer misassigned lines), by
   their concurrency, and the second pass's lines are undistorted with it for step 7. Off by default:
   on York Urban (51 photos, seeds 0-3, "sets") it helps without the gate of step 6b (mean median
   13.5 -> 12.6 px) but not with it (12.5 -> 13.3 px).
7. The problem is solved with the optimal solver (``solve_problem``), and lines whose chi-square against
   their set's vanishing point exceeds the 99.9% point of chi2(1) (:func:`line_chi2`, with the solve's
   pooled edge-point noise and angular noise term) are dropped and the problem re-solved, until none is
   dropped (at most ``outlier_rounds`` rounds). A round drops only the lines above both the threshold and
   a tenth of the set's largest chi-square: a gross outlier pulls the vanishing point, and the lines it
   pushed over the threshold are judged again without it. The same rounds drop every line that must turn
   by more than ``max_angle_deg`` about its centroid to meet its set's solved vanishing point
   (:func:`line_angle_deg`), however short, unless its own noise explains the turn (its chi-square at most
   ``max_angle_chi2``, the 90% point of chi2(1): a 16 px edge's direction is uncertain to about a degree).
   The chi-square alone allows a short line an angle as wide as its own uncertainty (a 40 px edge:
   several degrees at the 99.9% point), and in photos the short edges that pass step 3's pixel tolerance
   at such angles are mostly not the set's (kerbs, paths, ornaments, reflections that are only roughly
   parallel to it); a true member that short carries little weight. On
   York Urban's 51 training photos (with the lens fixed at k1 = -0.06 for the diagnosis) the lines this
   drops, about 2 a photo, are short (median 36 px), two thirds of them more than 1 degree from the
   ground-truth vanishing point, with a chi-square median of 5.5 (below the threshold); one by one each
   moves f by under 2 px, but with a consistent sign (towards the photo's error), and dropping them took
   the median |df| of the same problems from 12.2 to 9.6 px. In the detection as it is (its own lens),
   the median over the 51 photos, averaged over seeds 0-3, went from 14.5 to 13.8 px (worst seed 17.1 to
   16.1); the city renders and the bundled boards changed by under 0.15% of f.
   With three sets, :meth:`_Work.choose` judges the weakest (its docstring). When it is dropped, the
   lens of step 6b, which its lines helped to fit, is fitted again to the two sets kept, and they are
   solved again when it moved: clutter that fits the third direction can bend it (on the chessboard
   photo left07 eight such segments gave a pincushion lens and f 7% off).

8. Fallback frames (``fallback_frames``, f unknown): when the best frame's sets do not give a solvable
   problem (a CalibrationError of steps 5-7: one direction only, or two sets that are perpendicular for
   no f), the next refined candidates of step 4 whose phi differs by at least 2% from the frames already
   tried are used instead, best score first; when none solves, the best frame's reason is raised.
9. Reassignment (``reassign``, two sets only): the usable long segments in no set that fit a solved
   vanishing point of step 7 are recruits; when they are a substantial part of a set, steps 5-7 run again
   with them (set_reassign.py: a frame bent by a third direction of clutter loses a board's lines).

Segments in no set (no vanishing point within tau, a dropped set, or a chi-square outlier) are "rejected";
their endpoints are kept in ``problem["detection"]["rejected_segments"]`` for display. Pure numpy.
"""

from __future__ import annotations

import copy
import functools
import math
import time

import numpy as np

from .errors import CalibrationError
from .lines import LineBundle, fit_point_sets
from .stats import chi2_quantile

__all__ = [
    "CHI2_1_999",
    "DEFAULTS",
    "detect_line_sets",
    "estimate_radial_distortion",
    "line_angle_deg",
    "line_chi2",
    "robust_angular_noise_deg",
    "line_sets_from_segments",
]

# The 99.9% point of chi-square with one degree of freedom (10.8276).
CHI2_1_999 = chi2_quantile(0.999, 1)
# Its 90% point (2.7055): the angular test of step 7 leaves a line alone when its own noise explains its turn.
CHI2_1_90 = chi2_quantile(0.90, 1)

DEFAULTS = {
    "min_length_px": None,  # None: 2.5% of max(W, H), at least 10 px
    "max_segments": 400,  # the longest ones are kept
    "score_segments": 200,  # the longest ones score the hypotheses
    "max_lines_per_set": 24,  # the longest lines of each set go into the problem (step 5)
    "max_points_per_line": 16,  # edge points written per line, evenly spread (see step 5)
    "inlier_px": 1.0,  # tau of step 3, pixels
    "hypotheses": 1500,  # minimal samples (half 2 + 2, half 2 + 1 when f is unknown)
    "focal_range": (0.25, 5.0),  # plausible f / max(W, H)
    "focal_prior": math.log(3.0),  # sigma of the log-normal prior on f / max(W, H) (step 3), or None
    "min_set_lines": 3,
    "min_set_support": 0.05,  # a set's total segment length, as a fraction of the strongest set's
    "weak_set_support": 0.15,  # ... below which a third set needs the check of step 7
    "two_set_focal_rsd": 0.03,  # sigma_f / f of the two strong sets below which they judge the third
    "merge_px": 1.0,
    "merge_angle_deg": 1.0,
    "refine_rounds": 4,
    "local_refine": 10,  # the best samples refined, the best refined frame wins (step 4)
    "polish_iterations": 6,  # Levenberg-Marquardt steps of the score's ascent in step 4 (0: none)
    "outlier_chi2": CHI2_1_999,
    "outlier_rounds": 2,
    "estimate_lens": True,  # one radial distortion coefficient from the line sets (step 6b)
    "lens_method": "sets_plumb",  # step 6b: "sets" (concurrency), "plumb" (straightness), or both in turn
    "lens_negligible_px": 0.05,  # a lens that moves no image point by this much is none (step 6b)
    "lens_refit": False,  # the lens fitted again to the sets of step 6c (better with lens_min_z None)
    "lens_min_z": 2.0,  # a lens is kept only when |lam| >= lens_min_z standard errors (None: always)
    "lens_recluster": True,  # with a lens found, cluster again on the undistorted segments (step 6c)
    "lens_hypotheses": 0,  # ... fresh minimal samples beside the first pass's refined candidates
    "fallback_frames": 2,  # refined candidates tried after the best when its sets do not solve (step 8)
    "robust_kappa": True,  # the test's angular noise: robust (a quantile) rather than the solver's ML one
    "kappa_quantile": 0.8,  # ... fitted at this quantile of the lines' statistics
    "seed": 0,
    "noise_model": "angular",  # written into the problem's options (docs/problem-schema.md)
    "solver_options": None,  # more problem options (a dict), for benchmarks
    "evidence_test": True,  # lines of a set judged by their own edge points first (set_evidence.py)
    "chain_segments": True,  # detect_line_sets: collinear segments joined first (segment_chains.py)
    "reassign": True,  # sets formed again from the solved vanishing points when they recruit enough
    "max_angle_deg": 1.0,  # step 7: a line that must turn by more to meet its vanishing point is dropped,
    "max_angle_chi2": CHI2_1_90,  # ... unless its chi-square is within this (its own noise explains it)
}


# ------------------------------------------------------------------------------------------ the test
def _chi2_parts(lines, direction, focal_px, principal_point, noise_px, fit=None):
    """num (N,) = (n, m)^2 and the two parts of (m, V[n] m): c0 (N,) from Appendix A at noise_px, and c1
    (N,) the factor of an angular variance kappa^2 (radians^2), so chi2 = num / (c0 + kappa^2 c1).
    fit: _fit_many(lines) when the caller has it (each line's row depends on its own points only)."""
    m = np.asarray(direction, dtype=float)
    m = m / np.linalg.norm(m)
    cen, dirs, cnt, s2 = _fit_many(lines) if fit is None else fit
    bundle = LineBundle(cen, dirs, cnt, s2, noise_px, principal_point)
    n, a, b = bundle.parts(float(focal_px))
    ma, mb = a @ m, b @ m
    return (n @ m) ** 2, bundle.wa0 * ma**2 + bundle.wb_endpoint * mb**2, mb**2


def line_chi2(lines, direction, focal_px, principal_point, noise_px, angular_noise_deg=0.0):
    """Chi-square of each line against a vanishing direction, one degree of freedom (Appendix A).

    lines: list of (K_i, 2) edge-point arrays, pixels (K_i >= 2); direction: (3,) the set's vanishing
    direction in the camera frame (x right, y down, z forward), any sign or length; focal_px: f in pixels;
    principal_point: (2,) pixels; noise_px: RMS 2-D edge-point noise eps (pixels), so the perpendicular
    variance of a point is eps^2 / 2; angular_noise_deg: an extra per-line angular noise (noise.py), 0 for
    Appendix A alone.
    A line whose N-vector n has covariance V[n] agrees with the direction m when (n, m) = 0, and
    (n, m)^2 / (m, V[n] m) is then chi-square with one degree of freedom. Returns (N,) floats.
    """
    num, c0, c1 = _chi2_parts(lines, direction, focal_px, principal_point, noise_px)
    return num / np.maximum(c0 + math.radians(angular_noise_deg) ** 2 * c1, 1e-300)


def _turn_angle(num, c1):
    """The angle (radians, (N,)) each line must turn about its centroid to pass through the vanishing
    point, from _chi2_parts' num = (n, m)^2 and c1 = (b, m)^2: b is the change of n per radian of rotation
    of the line's image direction, so the turn is |n, m| / |b, m| to first order in the angle."""
    return np.sqrt(num / np.maximum(c1, 1e-300))


def line_angle_deg(lines, direction, focal_px, principal_point):
    """The angle (degrees, (N,)) by which each line must turn about its centroid to pass through the
    vanishing point of a direction (first order in the angle; step 7's angular test).

    lines: list of (K_i, 2) edge-point arrays, pixels (K_i >= 2); direction: (3,) the set's vanishing
    direction in the camera frame (x right, y down, z forward), any sign or length; focal_px: f in pixels;
    principal_point: (2,) pixels."""
    num, _, c1 = _chi2_parts(lines, direction, focal_px, principal_point, 1.0)
    return np.degrees(_turn_angle(num, c1))


def robust_angular_noise_deg(parts, quantile=0.5):
    """A per-line angular noise kappa (degrees) estimated robustly: the kappa at which the given quantile
    of the lines' chi-square statistics is that quantile of chi2(1). parts: list of (num, c0, c1) of
    _chi2_parts, one per set. 0 when Appendix A alone already gives a quantile at or below it. Unlike a
    maximum-likelihood fit, up to 1 - quantile of the lines may be outliers without inflating kappa."""
    num = np.concatenate([p[0] for p in parts])
    c0 = np.concatenate([p[1] for p in parts])
    c1 = np.concatenate([p[2] for p in parts])
    target = chi2_quantile(quantile, 1)
    # np.quantile's linear interpolation between the order statistics j and j + 1, by a partial sort
    # (the bisection below calls it 60 times; np.quantile's overhead dominated the detection's time)
    pos = quantile * (len(num) - 1)
    j = min(int(math.floor(pos)), len(num) - 1)
    j1 = min(j + 1, len(num) - 1)
    frac = pos - j

    def stat(k2):
        x = np.partition(num / np.maximum(c0 + k2 * c1, 1e-300), (j, j1))
        return float(x[j] + frac * (x[j1] - x[j]))

    if stat(0.0) <= target:
        return 0.0
    lo, hi = 0.0, math.radians(10.0) ** 2
    if stat(hi) > target:
        return 10.0
    for _ in range(60):  # bisection on kappa^2: the quantile falls monotonically as kappa grows
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stat(mid) > target else (lo, mid)
    return math.degrees(math.sqrt(0.5 * (lo + hi)))


# ------------------------------------------------------------------------------------------ the lens
def _undistort(P, pp, lam):
    """u = c + d (1 + lam |d|^2), d = P - c: the first-order undistortion of radial lens distortion,
    pixels. P (..., 2)."""
    d = np.asarray(P, dtype=float) - pp
    return pp + d * (1.0 + lam * np.sum(d * d, axis=-1, keepdims=True))


def _straightness(lines, pp, lam):
    """Sum over lines of the residual sum of squares of their total-least-squares fits (pixels^2).
    lines: a list of (K_i, 2) arrays, or the (points (K, 2), counts (N,)) pair of _stack_lines."""
    return _straightness_of(lines, pp)(lam)


def _straightness_of(lines, pp):
    """_straightness(lines, pp, lam) as a function of lam alone, for the golden-section search: the offsets
    from the principal point, their squared radii and the lines' starts are computed once (the same
    arithmetic as _undistort at every lam)."""
    P, counts = lines if isinstance(lines, tuple) else _stack_lines(lines)
    d = np.asarray(P, dtype=float) - pp
    r2 = np.sum(d * d, axis=-1, keepdims=True)
    starts = np.concatenate(([0], np.cumsum(counts)[:-1]))

    def rss(lam):
        Q = pp + d * (1.0 + lam * r2)
        cen = np.add.reduceat(Q, starts, axis=0) / counts[:, None]
        q = Q - np.repeat(cen, counts, axis=0)
        sxx = np.add.reduceat(q[:, 0] ** 2, starts)
        syy = np.add.reduceat(q[:, 1] ** 2, starts)
        sxy = np.add.reduceat(q[:, 0] * q[:, 1], starts)
        minor = 0.5 * (sxx + syy) - 0.5 * np.hypot(sxx - syy, 2.0 * sxy)
        return float(np.sum(np.maximum(minor, 0.0)))

    return rss


def _undistorted_lines(lines, pp, lam):
    """Photo lines [(points (K, 2), endpoints (4,)), ...] -> [(undistorted points, undistorted endpoints,
    points, endpoints), ...] at lam (_undistort; the photo's lines twice when lam is 0). All points and
    endpoints are undistorted in one call, then split by line: the lines are many and small."""
    if lam == 0.0:
        return [(P, e, P, e) for P, e in lines]
    Q, counts = _stack_lines([P for P, e in lines])
    Qu = _split_rows(_undistort(Q, pp, lam), counts)
    Eu = _undistort(np.array([e for P, e in lines]).reshape(-1, 2, 2), pp, lam)
    return [(Qu[i], Eu[i].ravel(), P, e) for i, (P, e) in enumerate(lines)]


def _split_rows(A, counts):
    """np.split(A, np.cumsum(counts)[:-1]) (views of A's consecutive blocks of counts rows), by slicing:
    np.split's own cost per piece dominated for hundreds of small pieces."""
    b = np.cumsum(np.concatenate(([0], counts))).tolist()
    return [A[b[i] : b[i + 1]] for i in range(len(b) - 1)]


def _stack_lines(lines):
    """All points of the lines in one (K, 2) array, and the lines' point counts (N,): the undistortion of
    the golden-section search then runs once per trial on one array (the lines are many and small)."""
    counts = np.array([len(p) for p in lines])
    return np.concatenate([np.asarray(p, dtype=float).reshape(-1, 2) for p in lines]), counts


def estimate_radial_distortion(lines, principal_point, scale, limit=0.3, min_gain=0.002):
    """Plumb-line calibration of one radial coefficient: the lam of u = c + d (1 + lam |d|^2) (c the
    principal point, d = u_photo - c, pixels) that makes the lines straightest.

    lines: list of (K_i, 2) edge points of straight scene edges, pixels; scale: a length in pixels (the
    image's long side); the search runs over lam (scale / 2)^2 in [-limit, limit] (golden section).
    Returns lam (1 / pixels^2), or 0 when it lowers the residual sum of squares by less than min_gain of
    its value at lam = 0 (no distortion worth modelling)."""
    pp = np.asarray(principal_point, dtype=float)
    long_lines = [np.asarray(P, dtype=float) for P in lines if len(P) >= 5]
    if len(long_lines) < 4:
        return 0.0
    unit = 1.0 / (0.5 * scale) ** 2
    long_lines = _stack_lines(long_lines)
    a, b = -limit, limit
    g = (math.sqrt(5.0) - 1.0) / 2.0
    c, d = b - g * (b - a), a + g * (b - a)
    straightness = _straightness_of(long_lines, pp)
    fc, fd = straightness(c * unit), straightness(d * unit)
    for _ in range(40):
        if b - a < 1e-5 * limit:  # lam known to far below a thousandth of a pixel at the corners
            break
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = straightness(c * unit)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = straightness(d * unit)
    mu = 0.5 * (a + b)
    f0, f1 = straightness(0.0), straightness(mu * unit)
    n_points = int(long_lines[1].sum())
    dof = n_points - 2 * len(long_lines[1]) - 1
    # significant (an F-like test at 99.9% on one parameter), worth it (min_gain of the residual sum) and
    # visible (the RMS residual falls by at least 0.002 px)
    significant = dof > 0 and (f0 - f1) > chi2_quantile(0.999, 1) * f1 / dof
    visible = math.sqrt(f0 / n_points) - math.sqrt(f1 / n_points) >= 0.002
    if not (significant and visible and f1 < (1.0 - min_gain) * f0):
        return 0.0
    return mu * unit


# ------------------------------------------------------------------------------------ the geometry
def _fit_many(lines):
    """Orthogonal least-squares lines through many point sets at once. lines: list of (K_i, 2) pixels.
    Returns centroid (N, 2), unit direction (N, 2) (sign arbitrary), count (N,), S2 (N,) = sum of squared
    positions along the line about the centroid (pixels^2)."""
    cen, dirs, counts, s2, _ = fit_point_sets(lines)
    return cen, dirs, counts.astype(float), s2


def _normalise(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-300)


def _residual_px(P, mid, t, half):
    """r = h sin(theta) of step 3. P (..., 3) homogeneous vanishing points in scaled image coordinates;
    mid (N, 2) scaled midpoints; t (N, 2) unit directions; half (N,) half-lengths in pixels.
    Returns (..., N) pixels (the leading axes of P broadcast against N)."""
    Px, Py, Pz = P[..., 0, None], P[..., 1, None], P[..., 2, None]
    wx = Px - mid[:, 0] * Pz
    wy = Py - mid[:, 1] * Pz
    cross = np.abs(t[:, 0] * wy - t[:, 1] * wx)
    norm = np.sqrt(wx * wx + wy * wy)
    return half * cross / np.maximum(norm, 1e-300)


def _vp_images(D, phi):
    """Directions D (..., 3, 3) (rows) at phi (...,) -> homogeneous scaled image points (..., 3, 3)."""
    P = D.copy()
    P[..., 2] = D[..., 2] / phi[..., None]
    return P


def _hypotheses(lines, prob, phi_given, focal_range, count, rng):
    """Minimal-sample frames (step 2). Returns D (M, 3, 3) rows d1, d2, d3 and phi (M,)."""
    N = len(lines)
    out_D, out_phi = [], []
    n_b = count if phi_given is not None else count // 2
    n_a = count - n_b
    lo, hi = focal_range
    if n_a > 0:
        idx = rng.choice(N, size=(n_a, 4), p=prob)
        v1 = np.cross(lines[idx[:, 0]], lines[idx[:, 1]])
        v2 = np.cross(lines[idx[:, 2]], lines[idx[:, 3]])
        with np.errstate(divide="ignore", invalid="ignore"):
            phi2 = -(v1[:, 0] * v2[:, 0] + v1[:, 1] * v2[:, 1]) / (v1[:, 2] * v2[:, 2])
        ok = np.isfinite(phi2) & (phi2 > lo * lo) & (phi2 < hi * hi)
        ok &= (np.linalg.norm(v1, axis=1) > 1e-9) & (np.linalg.norm(v2, axis=1) > 1e-9)
        if ok.any():
            phi = np.sqrt(phi2[ok])
            d1 = _normalise(np.c_[v1[ok, :2], phi * v1[ok, 2]])
            d2 = _normalise(np.c_[v2[ok, :2], phi * v2[ok, 2]])
            d2 = _normalise(d2 - np.sum(d1 * d2, axis=1)[:, None] * d1)
            out_D.append(np.stack([d1, d2, np.cross(d1, d2)], axis=1))
            out_phi.append(phi)
    if n_b > 0:
        idx = rng.choice(N, size=(n_b, 3), p=prob)
        if phi_given is not None:
            phi = np.full(n_b, phi_given)
        else:
            phi = np.exp(rng.uniform(np.log(lo), np.log(hi), size=n_b))
        v1 = np.cross(lines[idx[:, 0]], lines[idx[:, 1]])
        lk = lines[idx[:, 2]]
        d1 = np.c_[v1[:, :2], phi * v1[:, 2]]
        nk = np.c_[phi[:, None] * lk[:, :2], lk[:, 2]]
        d2 = np.cross(d1, nk)
        ok = (np.linalg.norm(d1, axis=1) > 1e-9) & (np.linalg.norm(d2, axis=1) > 1e-9)
        if ok.any():
            d1, d2 = _normalise(d1[ok]), _normalise(d2[ok])
            out_D.append(np.stack([d1, d2, np.cross(d1, d2)], axis=1))
            out_phi.append(phi[ok])
    if not out_D:
        return np.zeros((0, 3, 3)), np.zeros(0)
    return np.concatenate(out_D), np.concatenate(out_phi)


def _score(D, phi, mid, t, half, length, tau, chunk=64):
    """MSAC score of each frame (step 3). Returns (M,).

    The frames are scored in chunks (each frame's score depends on its own row only), of 64: the
    (chunk, 3, N) temporaries then stay in the processor's cache; the arithmetic runs in place, in the
    order of _residual_px squared (the values are the same as without the buffers)."""
    out = np.empty(len(D))
    hh = half * half / (tau * tau)
    m0, m1, t0, t1 = mid[:, 0], mid[:, 1], t[:, 0], t[:, 1]
    for a in range(0, len(D), chunk):
        P = _vp_images(D[a : a + chunk], phi[a : a + chunk])  # (m, 3, 3)
        # (r / tau)^2 of _residual_px without its square root and absolute value (the hot loop)
        Px, Py, Pz = P[..., 0, None], P[..., 1, None], P[..., 2, None]
        wx = np.multiply(m0, Pz)
        np.subtract(Px, wx, out=wx)  # wx = Px - m0 Pz
        wy = np.multiply(m1, Pz)
        np.subtract(Py, wy, out=wy)  # wy = Py - m1 Pz
        cross = np.multiply(t0, wy)
        tmp = np.multiply(t1, wx)
        np.subtract(cross, tmp, out=cross)  # cross = t0 wy - t1 wx
        np.multiply(cross, cross, out=cross)
        np.multiply(hh, cross, out=cross)
        np.multiply(wx, wx, out=wx)
        np.multiply(wy, wy, out=wy)
        np.add(wx, wy, out=wx)
        np.maximum(wx, 1e-300, out=wx)
        r2 = np.divide(cross, wx, out=cross)  # (h / tau)^2 cross^2 / max(|w|^2, 1e-300)
        # the best vanishing point of each segment (the minimum of three, elementwise: the same values as
        # r2.min(axis=1), faster), then length * max(0, 1 - r2min)
        best = np.minimum(r2[:, 0], r2[:, 1], out=tmp[:, 0])
        np.minimum(best, r2[:, 2], out=best)
        np.subtract(1.0, best, out=best)
        np.maximum(best, 0.0, out=best)
        np.multiply(length, best, out=best)
        out[a : a + chunk] = np.sum(best, axis=1)
    return out


def _top_scores(D, phi, scoring, prior, k):
    """_score of the frames D (M, 3, 3), phi (M,) on the segments scoring = (mid, t, half, length, tau)
    (longest first), for the frames that can be among the k best by score * prior(phi), and -inf for
    the others. A frame's score on the longest 5/8 of the segments is a lower bound of its score (each
    segment adds length * max(0, 1 - (r / tau)^2) >= 0) and, plus the other segments' summed length, an
    upper bound; a frame whose upper bound is below the k-th largest lower bound cannot be among the k
    best (bounds widened by 1e-9 for rounding). The frames that can are scored in full (the same values
    as _score of all: each frame's score depends on its own row). On York Urban photos (16, seed 0)
    11-15% of the samples of step 2 remain."""
    mid, t, half, length, tau = scoring
    n = len(length)
    m = (5 * n) // 8
    if len(D) <= 4 * k or m < 1:
        return _score(D, phi, *scoring)
    w = prior(phi)
    part = _score(D, phi, mid[:m], t[:m], half[:m], length[:m], tau)
    low = part * (1.0 - 1e-9) * w
    if not np.all(np.isfinite(low)):
        return _score(D, phi, *scoring)
    high = (part + float(np.sum(length[m:]))) * (1.0 + 1e-9) * w
    bar = np.partition(low, len(low) - k)[len(low) - k]  # the k-th largest lower bound
    keep = np.flatnonzero(high >= bar)
    raw = np.full(len(D), -np.inf)
    raw[keep] = _score(D[keep], phi[keep], *scoring)
    return raw


def _focal_prior(phi_given, sigma):
    """The plausibility of phi = f / max(W, H) as a factor of the score (step 3): a log-normal prior
    exp(-(ln phi)^2 / (2 sigma^2)), centred on f = the long side (a 53 degree field of view; photos and
    renders lie within a factor of two or so of it). It ranks frames only where their scores are close:
    near-affine frames (large f) fit many nearly parallel segments about as well as the true one. 1 when
    f is given or sigma is None."""
    if phi_given is not None or sigma is None:
        return lambda phi: np.ones_like(phi)
    return lambda phi: np.exp(-0.5 * (np.log(phi) / float(sigma)) ** 2)


def _nearest_rotation(D, weights):
    """Rows of D (3, 3) replaced by the nearest orthonormal right-handed rows, weighted (weighted polar)."""
    W = np.diag(np.maximum(weights, 1e-12))
    U, _, Vt = np.linalg.svd(W @ D)
    R = U @ Vt
    # R maximises tr(R^T W D) over orthogonal R; the rows keep D's order and signs. Its determinant is
    # +-1 (to rounding), so the triple product of its rows has the sign of np.linalg.det(R) (and is cheaper).
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = R.tolist()
    if a0 * (b1 * c2 - b2 * c1) - a1 * (b0 * c2 - b2 * c0) + a2 * (b0 * c1 - b1 * c0) < 0:
        R[np.argmin(weights)] *= -1
    return R


def _nearest_rotations(D, weights):
    """_nearest_rotation of several frames D (m, 3, 3) with their weights (m, 3): the products and the
    SVDs in one call each (numpy takes each matrix of a stack alone: the same values). Returns (m, 3, 3)."""
    W = np.zeros(D.shape)
    W[:, [0, 1, 2], [0, 1, 2]] = np.maximum(weights, 1e-12)
    U, _, Vt = np.linalg.svd(W @ D)
    R = U @ Vt
    for q, ((a0, a1, a2), (b0, b1, b2), (c0, c1, c2)) in enumerate(R.tolist()):
        if a0 * (b1 * c2 - b2 * c1) - a1 * (b0 * c2 - b2 * c0) + a2 * (b0 * c1 - b1 * c0) < 0:
            R[q, np.argmin(weights[q])] *= -1
    return R


def _phi_from_pairs(D, phi, support, focal_range, P=None):
    """Re-fit phi to the orthogonality of the supported pairs: with P the vanishing points at the current
    phi, a_jk + phi^2 b_jk = 0, a = P_jx P_kx + P_jy P_ky, b = P_jz P_kz; least squares weighted by the
    pairs' support. Returns the new phi, or the old one when the pairs do not determine it. P: the
    vanishing points _vp_images of D at phi, when the caller has them."""
    if P is None:
        P = _vp_images(D[None], np.array([phi]))[0]
    # in Python floats (the same IEEE double arithmetic as numpy's scalars, without their overhead)
    P = _normalise(P).tolist()
    support = [float(v) for v in support]
    num = den = 0.0
    for j in range(3):
        for k in range(j + 1, 3):
            w = min(support[j], support[k])
            if w <= 0:
                continue
            a = P[j][0] * P[k][0] + P[j][1] * P[k][1]
            b = P[j][2] * P[k][2]
            num += w * a * b
            den += w * b * b
    if den <= 0:
        return phi
    phi2 = -num / den
    lo, hi = focal_range
    if not (lo * lo < phi2 < hi * hi):
        return phi
    return math.sqrt(phi2)


def _assign(D, phi, mid, t, half, tau):
    """Each segment's best vanishing point of the frame (D, phi), or -1 when none is within tau: (N,)."""
    P = D.copy()
    P[:, 2] = D[:, 2] / phi  # _vp_images of the one frame
    r = _residual_px(P, mid, t, half)  # (3, N)
    k = np.argmin(r, axis=0)
    # r[k, arange(N)], the smallest of the three (elementwise minima: the same values, faster)
    return np.where(np.minimum(np.minimum(r[0], r[1]), r[2]) < tau, k, -1)


def _refine(
    D,
    phi,
    lines,
    mid,
    t,
    half,
    length,
    tau,
    rounds,
    fit_phi,
    focal_range,
    min_lines,
    score_of=None,
    score=None,
    want_score=False,
):
    """Step 4's least-squares rounds from the frame D (3, 3), phi. score_of: (D, phi) -> score, or None;
    given, a round is kept only when it raises the score, and the rounds stop at the first that does
    not (the frame then is the one before it, and the labels its assignment). score: score_of(D, phi)
    when the caller knows it (not computed again). Returns D, phi, labels (N,) in {-1, 0, 1, 2} (D is the
    argument itself when no round was kept), and with want_score the score of the returned frame
    (score_of's, None without score_of)."""
    labels = np.full(len(mid), -1)
    best = None if score_of is None else (score_of(D, phi) if score is None else score)
    normals, normals_phi = None, None
    for _ in range(rounds + 1):
        new = _assign(D, phi, mid, t, half, tau)
        if np.array_equal(new, labels):
            break
        labels = new
        prevD, prevphi = D, phi
        masks = [labels == j for j in range(3)]
        support = np.array([length[m].sum() for m in masks])
        counts = np.array([np.count_nonzero(m) for m in masks])
        if normals is None or phi != normals_phi:  # the planes' normals at phi (phi changes seldom)
            normals = _normalise(np.column_stack((phi * lines[:, :2], lines[:, 2])))
            normals_phi = phi
        newD = D.copy()
        fitted = [j for j in range(3) if counts[j] >= 2]
        if fitted:
            # each set's least-squares common point of its planes: the smallest eigenvectors of the
            # sets' moment matrices, in one call (LAPACK solves each matrix alone: the same vectors)
            M = np.empty((len(fitted), 3, 3))
            for q, j in enumerate(fitted):
                nj = normals[masks[j]]
                M[q] = (nj * length[masks[j], None]).T @ nj
            vecs = np.linalg.eigh(M)[1]
            for q, j in enumerate(fitted):
                d = vecs[q, :, 0]
                newD[j] = d if d @ D[j] >= 0 else -d
        good = counts >= min_lines
        if good.sum() >= 2:
            D = _nearest_rotation(newD, np.where(good, support, 1e-6 * max(support.max(), 1.0)))
            if fit_phi:
                # phi from the sets' own directions: the rows of the nearest rotation are orthogonal at
                # the current phi by construction, and would only give it back
                P = _vp_images(newD[None], np.array([phi]))[0]
                phi_new = _phi_from_pairs(newD, phi, np.where(good, support, 0.0), focal_range, P)
                if phi_new != phi:
                    # the directions move with phi: keep the sets' vanishing points in the image, re-read
                    # them at the new phi
                    D2 = P.copy()
                    D2[:, 2] = P[:, 2] * phi_new
                    D = _nearest_rotation(_normalise(D2), np.where(good, support, 1e-6 * support.max()))
                    phi = phi_new
        if score_of is not None:
            s = score_of(D, phi)
            if s <= best:
                D, phi = prevD, prevphi  # labels are already those of prevD
                break
            best = s
    return (D, phi, labels, best) if want_score else (D, phi, labels)


def _refine_many(
    D, phi, score, lines, mid, t, half, length, tau, rounds, fit_phi, focal_range, min_lines, scoring
):
    """_refine of several frames, D (M, 3, 3) and phi (M,), whose scores without the prior are score (M,),
    with score_of their _score on the segments scoring = (mid, t, half, length, tau): the same rounds,
    frame by frame, with the assignments, the sets' eigenvectors and the scores of all frames of a round
    in one call each (every frame's values are those of its own row: the same as one frame at a time).
    Returns the frames' D (list of (3, 3)), phi (list) and scores (list), as _refine's want_score."""
    M = len(D)
    Ds, phis, best = [D[q] for q in range(M)], [float(v) for v in phi], [float(v) for v in score]
    labels = [np.full(len(mid), -1) for _ in range(M)]
    normals = [None] * M
    active = list(range(M))
    for _ in range(rounds + 1):
        if not active:
            break
        Da = np.array([Ds[q] for q in active])
        P = Da.copy()
        P[..., 2] = Da[..., 2] / np.array([phis[q] for q in active])[:, None]  # _vp_images
        r = _residual_px(P, mid, t, half)  # (m, 3, N)
        new = np.where(np.minimum(np.minimum(r[:, 0], r[:, 1]), r[:, 2]) < tau, np.argmin(r, axis=1), -1)
        work, moments, owners = [], [], []
        for i, q in enumerate(active):
            if np.array_equal(new[i], labels[q]):
                continue  # the assignment stands: this frame is done
            labels[q] = new[i]
            masks = [new[i] == j for j in range(3)]
            support = np.array([length[m].sum() for m in masks])
            counts = np.array([np.count_nonzero(m) for m in masks])
            if normals[q] is None or normals[q][0] != phis[q]:
                nq = _normalise(np.column_stack((phis[q] * lines[:, :2], lines[:, 2])))
                normals[q] = (phis[q], nq)
            nq = normals[q][1]
            fitted = [j for j in range(3) if counts[j] >= 2]
            for j in fitted:
                nj = nq[masks[j]]
                moments.append((nj * length[masks[j], None]).T @ nj)
            owners.append(len(fitted))
            work.append((q, support, counts, fitted))
        if moments:
            vecs = np.linalg.eigh(np.array(moments))[1]
        at, scored, rotate = 0, [], []
        for q, support, counts, fitted in work:
            D0, phi0 = Ds[q], phis[q]
            newD = D0.copy()
            for j in fitted:
                d = vecs[at, :, 0]
                at += 1
                newD[j] = d if d @ D0[j] >= 0 else -d
            phiq = phi0
            good = counts >= min_lines
            if good.sum() >= 2:
                # the nearest rotation of the sets' directions, or (phi re-fitted) of their vanishing
                # points re-read at the new phi; _refine computes the first before it knows whether the
                # second replaces it
                target = (newD, np.where(good, support, 1e-6 * max(support.max(), 1.0)))
                if fit_phi:
                    Pq = _vp_images(newD[None], np.array([phi0]))[0]
                    phi_new = _phi_from_pairs(newD, phi0, np.where(good, support, 0.0), focal_range, Pq)
                    if phi_new != phi0:
                        D2 = Pq.copy()
                        D2[:, 2] = Pq[:, 2] * phi_new
                        target = (_normalise(D2), np.where(good, support, 1e-6 * support.max()))
                        phiq = phi_new
                rotate.append((len(scored), *target))
            scored.append([q, D0, phiq])
        if rotate:
            R = _nearest_rotations(np.array([e[1] for e in rotate]), np.array([e[2] for e in rotate]))
            for (i, _, _), Rq in zip(rotate, R, strict=True):
                scored[i][1] = Rq
        still = []
        if scored:
            sc = _score(np.array([e[1] for e in scored]), np.array([e[2] for e in scored]), *scoring)
            for (q, Dq, phiq), s in zip(scored, sc.tolist(), strict=True):
                if s <= best[q]:
                    continue  # the frame before this round stands (its labels are already those)
                Ds[q], phis[q], best[q] = Dq, phiq, s
                still.append(q)
        active = still
    return Ds, phis, best


def _rotations(w):
    """Rotation matrices (M, 3, 3) of rotation vectors w (M, 3) (Rodrigues' formula)."""
    a = np.linalg.norm(w, axis=1)
    k = w / np.maximum(a, 1e-300)[:, None]
    K = np.zeros((len(w), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    return np.eye(3) + np.sin(a)[:, None, None] * K + (1.0 - np.cos(a))[:, None, None] * (K @ K)


def _weighted_residuals(D, phi, k, sw, mid, t, jacobian=False):
    """sw * r / h of _polish_many: the signed sin(theta) of each segment against its assigned vanishing
    point k (m, N) of the frames D (m, 3, 3), phi (m,), times sw (m, N) = sqrt(L) h / tau (0 for the
    segments outside tau). Returns e (m, N), and with jacobian its derivatives (m, N, 4) with respect to
    a rotation vector w (d -> R(w) d, at w = 0) and ln phi.

    With P = (d_x, d_y, d_z / phi) the assigned vanishing point, q = P_xy - m P_z (the midpoint m) and
    c = t x q: e = sw c / |q|, so de/dP = sw / |q| (a - (c / |q|^2) b) with a = dc/dP = (-t_y, t_x,
    t_y m_x - t_x m_y) and b = d(|q|^2 / 2)/dP = (q_x, q_y, -q . m). A rotation moves d by w x d, P by
    S (w x d) (S = diag(1, 1, 1 / phi)), so de/dw = d x (S de/dP); ln phi moves P_z by -P_z."""
    dj = D[np.arange(len(D))[:, None], k]  # (m, N, 3) the assigned directions
    Pz = dj[..., 2] / phi[:, None]
    qx = dj[..., 0] - mid[:, 0] * Pz
    qy = dj[..., 1] - mid[:, 1] * Pz
    c = t[:, 0] * qy - t[:, 1] * qx
    n2 = np.maximum(qx * qx + qy * qy, 1e-300)
    inv = sw / np.sqrt(n2)
    e = c * inv
    if not jacobian:
        return e
    u = c / n2
    gx = inv * (-t[:, 1] - u * qx)
    gy = inv * (t[:, 0] - u * qy)
    gz = inv * ((t[:, 1] * mid[:, 0] - t[:, 0] * mid[:, 1]) + u * (qx * mid[:, 0] + qy * mid[:, 1]))
    g3 = gz / phi[:, None]
    J = np.empty(e.shape + (4,))
    # d x (S g), written out as np.cross computes it (the same products and differences)
    J[..., 0] = dj[..., 1] * g3 - dj[..., 2] * gy
    J[..., 1] = dj[..., 2] * gx - dj[..., 0] * g3
    J[..., 2] = dj[..., 0] * gy - dj[..., 1] * gx
    J[..., 3] = -gz * Pz
    return e, J


def _polish_many(
    D,
    phi,
    mid,
    t,
    half,
    length,
    tau,
    prior,
    fit_phi,
    focal_range,
    iterations=6,
    tol=1e-6,
    start=None,
    want_raw=False,
):
    """Step 4's ascent: each frame climbs to a local maximum of its score (step 3, without the prior).

    D (M, 3, 3) frames (rows d1, d2, d3, camera frame), phi (M,) = f / s; mid, t, half, length, tau: the
    scoring segments of _score (scaled midpoints (N, 2), unit directions (N, 2), half-lengths and lengths
    (N,) in pixels, tau in pixels); prior: the factor of _focal_prior; fit_phi: phi is a parameter (f
    unknown); focal_range: its bounds (multiples of s). With the segments' assignment fixed (each to its
    best vanishing point when r < tau), the score is sum L_i - sum e_i^2 with e_i = sqrt(L_i) r_i / tau
    and r_i = h_i sin(theta_i) signed (_residual_px), so a Gauss-Newton step on e over the frame's
    parameters, a rotation vector w (d_j -> R(w) d_j) and ln phi, raises it; a Levenberg-Marquardt
    damping makes each step one that raises the full score, and the assignment is made again before
    each step. A frame stops when its step gains less than tol of its score, or after iterations steps.
    All frames step together (one set of array operations per step). The prior only ranks the maxima
    (cluster()): climbing on it too would pull each frame's phi towards f = s, off the segments' own
    maximum. Returns D, phi and the score with the prior (M,); no frame's score without the prior is
    lower than it started. start: the frames' scores without the prior (M,) when the caller knows them
    (_score's values); want_raw: the scores without the prior (M,) returned too."""
    D, phi = D.copy(), phi.astype(float).copy()
    M = len(D)
    best = _score(D, phi, mid, t, half, length, tau) if start is None else np.array(start, dtype=float)
    n_par = 4 if fit_phi else 3
    lo, hi = focal_range
    damp = np.full(M, 1e-3)
    active = np.ones(M, dtype=bool)
    root_w = np.sqrt(length) / tau

    def frames(Db, phib, x):
        D2 = np.einsum("mij,mkj->mik", Db, _rotations(x[:, :3]))
        return D2, (phib * np.exp(x[:, 3]) if fit_phi else phib)

    for _ in range(iterations):
        idx = np.nonzero(active)[0]
        if len(idx) == 0:
            break
        Db, phib = D[idx], phi[idx]
        P = _vp_images(Db, phib)
        r = _residual_px(P, mid, t, half)  # (m, 3, N)
        k = np.argmin(r, axis=1)  # (m, N)
        inl = np.minimum(np.minimum(r[:, 0], r[:, 1]), r[:, 2]) < tau  # r at k
        sw = np.where(inl, root_w, 0.0) * half

        e0, J = _weighted_residuals(Db, phib, k, sw, mid, t, jacobian=True)
        J = J[..., :n_par]
        A = np.einsum("mnp,mnq->mpq", J, J)
        g = np.einsum("mnp,mn->mp", J, e0)
        diag = np.einsum("mpp->mp", A)
        A = A + (damp[idx, None] * (diag + 1e-12))[:, :, None] * np.eye(n_par)
        step = -np.linalg.solve(A, g[..., None])[..., 0]
        x = np.zeros((len(idx), 4))
        x[:, :n_par] = step
        D2, phi2 = frames(Db, phib, x)
        ok = (phi2 > lo) & (phi2 < hi) if fit_phi else np.ones(len(idx), dtype=bool)
        s2 = np.where(ok, _score(D2, np.where(ok, phi2, 1.0), mid, t, half, length, tau), -1.0)
        better = s2 > best[idx]
        gain = np.where(better, s2 - best[idx], 0.0)
        up = idx[better]
        D[up], phi[up], best[up] = D2[better], phi2[better], s2[better]
        damp[up] = np.maximum(damp[up] * 0.1, 1e-9)
        damp[idx[~better]] *= 10.0
        # converged: a step that gains (almost) nothing, or a damping so large that the step is nil
        active[idx[better & (gain <= tol * best[idx])]] = False
        active[idx[~better & (damp[idx] > 1e3)]] = False
    return (D, phi, best * prior(phi), best) if want_raw else (D, phi, best * prior(phi))


def _merge_collinear(pts, ends, tol_px, tol_deg):
    """Step 5: union of the segments of one set that lie on one image line. pts: list of (K, 2), not read
    (make_sets passes None); ends: (n, 2, 2). Two segments join when their directions differ by less than
    tol_deg, each one's endpoints lie within tol_px of the other's line, and they overlap by less than 2 px
    along it. Returns a list of index arrays (groups)."""
    n = len(ends)
    if n < 2:
        return [np.arange(n)]
    d = ends[:, 1] - ends[:, 0]
    L = np.linalg.norm(d, axis=1)
    t = d / L[:, None]
    nu = np.column_stack((-t[:, 1], t[:, 0]))
    c = ends.mean(axis=1)
    cos = np.abs(t @ t.T)
    # Only the pairs (i < j) whose directions agree and whose midpoints lie within tol_px (+ 1e-6 px for
    # rounding) of each other's line are tested further (few of all pairs): an endpoint lies at least as
    # far from a line as the midpoint. The tests are elementwise, with the sums of two products of the
    # (n, n, 2) einsums they replace, value for value; the midpoints' test only on the pairs whose
    # directions agree (in the same row-major order).
    i, j = np.nonzero(np.triu(cos > math.cos(math.radians(tol_deg)), 1))
    near = np.abs((c[j, 0] - c[i, 0]) * nu[i, 0] + (c[j, 1] - c[i, 1]) * nu[i, 1]) < tol_px + 1e-6
    near &= np.abs((c[i, 0] - c[j, 0]) * nu[j, 0] + (c[i, 1] - c[j, 1]) * nu[j, 1]) < tol_px + 1e-6
    i, j = i[near], j[near]

    def dist(a, b):  # the larger distance of segment b's two endpoints from segment a's line (pixels)
        rel = ends[b] - c[a, None, :]  # (p, 2, 2)
        off = np.abs(rel[..., 0] * nu[a, None, 0] + rel[..., 1] * nu[a, None, 1])
        return np.maximum(off[:, 0], off[:, 1])

    def extent(a, b):  # the positions of segment b's endpoints along segment a's direction: lo, hi (p,)
        s = ends[b, :, 0] * t[a, None, 0] + ends[b, :, 1] * t[a, None, 1]
        return np.minimum(s[:, 0], s[:, 1]), np.maximum(s[:, 0], s[:, 1])

    close = (dist(i, j) < tol_px) & (dist(j, i) < tol_px)
    # Fragments of one broken edge follow each other along it; two distinct lines that converge towards
    # their vanishing point can be as close, but they run side by side (their extents overlap).
    lo, hi = extent(i, j)
    lo_i, hi_i = extent(i, i)
    close &= np.minimum(hi, hi_i) - np.maximum(lo, lo_i) < 2.0
    parent = list(range(n))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b in zip(i[close].tolist(), j[close].tolist(), strict=True):
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([find(i) for i in range(n)])
    # the groups in the order of their roots, members ascending (a stable sort; one split, not a scan of
    # all roots per group)
    order = np.argsort(roots, kind="stable")
    _, counts = np.unique(roots[order], return_counts=True)
    return _split_rows(order, counts)


def _longest_first(groups, L):
    """The groups (index arrays) sorted by their summed lengths L[g].sum(), longest first, stably (as
    groups.sort(key=lambda g: -float(L[g].sum()))). The sums are taken for all groups at once
    (np.add.reduceat, whose rounding may differ from np.sum's in the last bit): the order is the same
    unless two sums lie within 1e-9 of each other, and then the groups are sorted by np.sum itself."""
    if len(groups) < 2:
        return list(groups)
    sizes = [len(g) for g in groups]
    key = -np.add.reduceat(L[np.concatenate(groups)], np.concatenate(([0], np.cumsum(sizes)[:-1])))
    order = np.argsort(key, kind="stable")
    sk = key[order]
    if np.any(np.diff(sk) <= 1e-9 * (1.0 + float(np.max(np.abs(sk))))):
        return sorted(groups, key=lambda g: -float(L[g].sum()))
    return [groups[i] for i in order.tolist()]


def _group_lines(src, E, usable, groups, name, k):
    """Step 5's lines: one per group of collinear segments (index arrays into the usable segments), its
    points (the groups' segments' points src[usable[i]], sorted along the line's total-least-squares
    direction, at most k of them evenly spread) and its endpoints (4,) (the extreme projections of the
    segments' endpoints E (n, 2, 2) onto the line), the direction signed by the rule of step 6 (name "z":
    bottom to top, else left to right). Returns a list of (points (K, 2), endpoints (4,)), pixels.

    All groups at once (the lines are many and small). Each point's position along its line, q . u, is
    computed elementwise, and the points are sorted by group and position in one lexsort: the per-line
    sort of the matrix product (P - c) @ u, whose rounding can differ from the elementwise product's in
    the last bit, gives the same order wherever two positions differ by more than rounding, and a line
    with two positions within 1e-9 px of each other is sorted by the product itself (its order as
    always, ties included). The endpoints' positions are the products themselves, for all lines of as
    many segments in one stacked product (numpy's matmul takes each matrix of the stack alone: the same
    values as one product per line)."""
    pts = [[np.asarray(src[usable[i]], dtype=float) for i in g] for g in groups]
    P = np.concatenate([a for seg in pts for a in seg])
    counts = np.array([sum(len(a) for a in seg) for seg in pts])
    starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
    cen, dirs, _, _ = _fit_many(
        [P[s0 : s0 + K] for s0, K in zip(starts.tolist(), counts.tolist(), strict=True)]
    )
    # the rule of step 6 for the sign of each line's direction u
    if name == "z":
        flip = dirs[:, 1] >= 0  # bottom to top
    else:
        flip = np.where(np.abs(dirs[:, 0]) > 1e-12, dirs[:, 0] <= 0, dirs[:, 1] >= 0)
    dirs[flip] *= -1.0
    gid = np.repeat(np.arange(len(groups)), counts)
    q = P - cen[gid]
    pos = q[:, 0] * dirs[gid, 0] + q[:, 1] * dirs[gid, 1]
    order = np.lexsort((pos, gid))  # by group, then position (stable: ties in the points' order)
    near = np.diff(pos[order]) <= 1e-9 * (1.0 + float(np.max(np.abs(q), initial=0.0)))
    near &= gid[1:] == gid[:-1]  # (gid is sorted, and order keeps the groups in place)
    for j in np.unique(gid[1:][near]).tolist():
        s0, K = int(starts[j]), int(counts[j])
        order[s0 : s0 + K] = s0 + np.argsort((P[s0 : s0 + K] - cen[j]) @ dirs[j], kind="stable")
    # each line's points: all of them (K <= k), or the k at _spread_indices(K, k), whose linspace and
    # rounding are computed here for all lines at once (the same arithmetic; for K > k the rounded
    # positions are distinct, so its np.unique removes none)
    kept = (
        np.minimum(counts, k) if k >= 2 else np.array([len(_spread_indices(K, k)) for K in counts.tolist()])
    )
    kb = np.cumsum(kept)
    ks = kb - kept
    local = np.arange(int(kb[-1])) - np.repeat(ks, kept)
    big = np.flatnonzero(counts > k)
    if len(big) and k >= 2:
        Y = np.arange(k, dtype=float) * ((counts[big] - 1.0) / (k - 1))[:, None]
        Y[:, -1] = counts[big] - 1.0
        local[(ks[big][:, None] + np.arange(k)).ravel()] = np.round(Y).astype(int).ravel()
    elif len(big):
        for j in big.tolist():
            local[ks[j] : kb[j]] = _spread_indices(int(counts[j]), k)
    Q = P[order[np.repeat(starts, kept) + local]]
    lines = [Q[a:b] for a, b in zip(ks.tolist(), kb.tolist(), strict=True)]
    # the endpoints' positions along each line, the lines of m segments in one stacked product
    lo, hi = np.empty(len(groups)), np.empty(len(groups))
    sizes = np.array([len(g) for g in groups])
    for m in np.unique(sizes).tolist():
        sel = np.flatnonzero(sizes == m)
        seg = np.concatenate([groups[j] for j in sel.tolist()])
        sproj = (E[seg].reshape(len(sel), 2 * m, 2) - cen[sel, None, :]) @ dirs[sel, :, None]
        lo[sel], hi[sel] = sproj.min(axis=(1, 2)), sproj.max(axis=(1, 2))
    ends = np.concatenate((cen + lo[:, None] * dirs, cen + hi[:, None] * dirs), axis=1)
    return list(zip(lines, ends, strict=True))


@functools.lru_cache(maxsize=4096)
def _spread_indices(n, k):
    """The k of n indices (0..n-1) evenly spread, ends included, rounded (fewer where two round alike): the
    points a line keeps (step 5). They depend on n and k only, and the lines are many; the returned array
    is shared, so it is read-only."""
    idx = np.unique(np.round(np.linspace(0, n - 1, k)).astype(int))
    idx.flags.writeable = False
    return idx


def _verticality(dirs, length):
    w = length / length.sum()
    return float(np.sum(w * np.abs(dirs[:, 1]))), float(np.sum(w * np.abs(dirs[:, 0])))


def _name_sets(set_dirs, set_lengths):
    """Step 6: set index -> "x" | "y" | "z"."""
    vert = [_verticality(d, L) for d, L in zip(set_dirs, set_lengths, strict=True)]
    order = list(range(len(set_dirs)))
    if len(order) == 3:
        z = max(order, key=lambda j: vert[j][0])
        rest = [j for j in order if j != z]
        x = max(rest, key=lambda j: vert[j][1])
        y = next(j for j in rest if j != x)
        return {x: "x", y: "y", z: "z"}
    a, b = order
    z = a if vert[a][0] >= vert[b][0] else b
    other = b if z == a else a
    if vert[z][0] >= math.cos(math.radians(30.0)):
        return {other: "x", z: "z"}
    x = a if vert[a][1] >= vert[b][1] else b
    return {x: "x", (b if x == a else a): "y"}


# ------------------------------------------------------------------------------------- the front door
def _options(options):
    unknown = sorted(set(options) - set(DEFAULTS) - {"segment_options"})
    if unknown:
        raise CalibrationError(
            f"Unknown line detection option {unknown[0]!r}; the options are {', '.join(sorted(DEFAULTS))}."
        )
    opt = {**DEFAULTS, **{k: v for k, v in options.items() if k != "segment_options"}}
    return opt


def _image_size_and_pp(image_size, principal_point):
    W, H = (int(v) for v in image_size)
    pp = np.array([W / 2.0, H / 2.0]) if principal_point is None else np.asarray(principal_point, float)
    if pp.shape != (2,) or not np.all(np.isfinite(pp)):
        raise CalibrationError("The principal point must be two finite pixel coordinates [cx, cy].")
    return W, H, pp


def line_sets_from_segments(segments, image_size, principal_point=None, focal_px=None, **options) -> dict:
    """Group detected segments into two or three orthogonal line sets and return a problem dict.

    segments: an object with ``endpoints`` (N, 2, 2) pixels and ``points`` (a list of N (M_i, 2) edge-point
    arrays, pixels), as segments.detect_segments returns; image_size: (W, H) pixels; principal_point:
    (2,) pixels or None (the image centre); focal_px: a known focal length in pixels, or None (estimated);
    options: see DEFAULTS and the module docstring.
    Returns the problem (docs/problem-schema.md) with edge-point lines and their endpoints (and
    "lens_distortion" when a lens was estimated), plus "detection": {"segments" (found), "considered"
    (long enough), "sets": {name: lines}, "segments_per_set": {name: segments}, "line_segments": {name:
    [[segment indices of each line], ...]}, "merged", "spare", "rejected", "outliers" (segments dropped by
    the chi-square test), "rejected_segments" ([x1, y1, x2, y2] of the rejected ones), "focal_px_initial"
    (of the clustering), "focal_px" (of the last solve), "lens_k1" (or None), "warnings" (sentences),
    "time_s": {"sets", "solve"}}.
    Raises CalibrationError when there are too few straight edges, only one direction, or the sets do not
    determine the camera.
    """
    t0 = time.perf_counter()
    first = _Work(segments, image_size, principal_point, focal_px, _options(options))
    first.cluster()
    t_cluster = time.perf_counter()
    # The best frame first; when its sets do not give a solvable problem (only one direction, or two sets
    # that are not perpendicular for any f), the next refined candidates of step 4 (step 8).
    frames = first.candidates[1:] if first.focal_px is None else []
    first_error, tried, result = None, [first.phi], None
    for k in range(1 + int(first.opt["fallback_frames"])):
        if k > 0:
            while frames and min(abs(frames[0][1] / q - 1.0) for q in tried) < 0.02:
                frames.pop(0)  # the same frame again (refinements that met)
            if not frames:
                break
            first.use_frame(*frames.pop(0))
            tried.append(first.phi)
        try:
            result = _sets_and_solve(first)
            break
        except CalibrationError as err:
            first_error = first_error or err  # the best frame's reason is the one reported
    if result is None:
        raise first_error
    work, chosen = result
    if first.opt["reassign"]:
        from .set_reassign import reassign  # the segments against the solved vanishing points

        work, chosen = reassign(work, chosen, lambda w, c: _photo_problem(w, c, check=True))
    prob, lens_k1 = _photo_problem(work, chosen)
    prob["detection"] = work.detection(prob, chosen[1], chosen[2], chosen[3], lens_k1)
    prob["detection"]["time_s"] = {"sets": t_cluster - t0, "solve": time.perf_counter() - t_cluster}
    return prob


def _sets_and_solve(work):
    """Steps 5-7 for the frame of work.cluster() (or work.use_frame()): returns the _Work whose sets were
    solved (the second pass of relens() when it stands) and choose()'s tuple."""
    work.make_sets()
    work.estimate_lens()
    if work.lam != 0.0 and work.opt["lens_recluster"]:
        try:
            second = work.relens()
            relensed = second.choose()
            # The returned problem has the photo's points and the first-order lens k1, whose model differs
            # from the undistortion the sets were found with (by about lam^2 r^5 at a corner r from the
            # principal point); on a nearly degenerate frame the photo problem then may not solve (three
            # sets no longer orthogonal), so it is solved as a check, and the first pass stands when it
            # fails.
            second, relensed = _lens_without_dropped_set(second, relensed)
            _photo_problem(second, relensed, check=True)
            return second, relensed
        except CalibrationError:
            pass  # the first pass stands (its sets passed make_sets)
    return _lens_without_dropped_set(work, work.choose())


def _lens_without_dropped_set(work, chosen):
    """Step 7's third set dropped by choose(): the lens of step 6b was fitted with that set's lines too,
    and clutter that happened to fit the third direction can bend it (on a chessboard photo, eight such
    segments gave a pincushion lens that moved f by 7%). The lens is fitted again to the two sets kept, and
    when it changes they are solved again with it. Returns (work, chosen), new ones when the lens moved."""
    if work.dropped is None or work.lam == 0.0:
        return work, chosen
    w = copy.copy(work)
    sets, w.members_of = work._without(work.dropped)
    w.sets = {k: [(ln[2], ln[3]) for ln in lines] for k, lines in sets.items()}  # the photo's lines
    # the photo's points and segments as the working ones (relens() had undistorted them with the old
    # lens), as after a first pass: set_reassign then reads a consistent state
    w.pts_all = work.pts_photo
    w._geometry(work.E_photo)
    w.estimate_lens()
    if w.lam == work.lam:
        return work, chosen
    try:
        return w, w.choose()
    except CalibrationError:
        return work, chosen


def _photo_problem(work, chosen, check=False):
    """The problem of the chosen sets as marked on the photo (choose()'s tuple) and its lens k1 (or None);
    check: solve it (CalibrationError when it does not solve). The problem of the last call is kept on
    work, so that the checked problem is not built again when those sets stand (the caller owns it)."""
    prob, result, _, _, final_sets = chosen
    if work.lam == 0.0:
        return work.build(final_sets, photo=True), None  # the solves' problem holds arrays, this one lists
    # the problem as marked on the photo, with the lens: u_d = c + d (1 + k1 |d|^2 / f^2) is to first
    # order the inverse of the undistortion c + d (1 + lam |d|^2), so k1 = -lam f^2 at the solved f
    lens_k1 = -work.lam * float(result["focal_px"]) ** 2
    kept = getattr(work, "_photo_built", None)
    if kept is not None and kept[0] is chosen:
        return kept[1], lens_k1
    prob = work.build(final_sets, photo=True)
    prob["lens_distortion"] = {"k1": lens_k1}
    if check:
        # the same problem with the photo's points as float arrays, for the validation only: the parser
        # reads them as it reads the lists they equal (the same checks and sentences), without the
        # per-point type checks of the lists
        arrays = {
            **work.build(final_sets, photo=True, arrays=True),
            "lens_distortion": prob["lens_distortion"],
        }
        _check_photo_problem(prob, float(result["focal_px"]), arrays)
        work._photo_built = (chosen, prob)
    return prob, lens_k1


# _check_photo_problem accepts the focal fixed point once a step's |F(f) - f| is within this fraction of
# sigma_f (distortion._focal_fixed_point's settle_sd). On the York photos (seeds 0-3) the first step from
# the undistorted sets' f is within it on 60% of the checks (median 0.07 sigma_f, max 1.3), on the
# chessboard samples on all (max 0.05); the rest continue the secant steps. No check failed there, with
# the full fixed point or with this rule.
CHECK_SETTLE_SD = 0.1


def _check_photo_problem(prob, focal_px, arrays=None):
    """Solve the photo problem with its lens (prob["lens_distortion"]) as solve_problem does, but with the
    focal fixed point started at focal_px (the f of the undistorted sets, within a small fraction of the
    fixed point) instead of at the pinhole solve of the distorted marks, and accepted as soon as a step
    moves f by at most CHECK_SETTLE_SD sigma_f: the check needs to know that the problem solves, not its f
    to full precision (the user's solve_problem finds that), so usually the first solve decides. A solve
    that fails fails the check, as in the full fixed point. arrays: the same problem with float arrays for
    the points, validated and solved instead of prob (the same numbers, without the per-point checks and
    conversions of the lists). Raises CalibrationError when it does not solve."""
    from .distortion import solve_with_lens_distortion
    from .problem.solve import _solve_pinhole
    from .problem.validate import lens_coefficients, validate_problem

    checked = prob if arrays is None else arrays
    validate_problem(checked)
    coefficients = lens_coefficients(prob["lens_distortion"])
    with np.errstate(all="ignore"):
        solve_with_lens_distortion(
            checked, coefficients, _solve_pinhole, focal_start=focal_px, settle_sd=CHECK_SETTLE_SD
        )


class _Work:
    """The state of one line_sets_from_segments call, step by step (module docstring)."""

    def __init__(self, segments, image_size, principal_point, focal_px, opt):
        """Step 1: the usable segments, longest first, and their geometry in scaled centred coordinates."""
        self.opt = opt
        W, H, pp = _image_size_and_pp(image_size, principal_point)
        self.W, self.H, self.pp, self.s = W, H, pp, float(max(W, H))
        self.principal_point, self.focal_px = principal_point, focal_px
        self.E_all = np.asarray(segments.endpoints, dtype=float).reshape(-1, 2, 2)
        self.pts_all = list(segments.points)
        min_len = opt["min_length_px"]
        if min_len is None:
            min_len = max(10.0, 0.025 * self.s)
        L_all = np.linalg.norm(self.E_all[:, 1] - self.E_all[:, 0], axis=1)
        enough = np.array([len(p) >= 3 for p in self.pts_all], dtype=bool).reshape(-1)
        usable = np.nonzero((L_all >= min_len) & enough)[0]
        self.usable = usable[np.argsort(-L_all[usable], kind="stable")][: int(opt["max_segments"])]
        if len(self.usable) < 4:
            raise CalibrationError(
                f"The photo has too few long straight edges ({len(self.usable)} of at least {min_len:.0f} "
                "px); use a photo with more straight lines (buildings, a room, a board) or mark the lines by "
                "hand."
            )
        self._geometry(self.E_all[self.usable])
        # the photo's points and endpoints: the same as the working ones until relens() undistorts them
        self.pts_photo, self.E_photo = self.pts_all, self.E
        self.lam = 0.0
        self._photo_lines = {}  # _lines_of's lines of the photo's points, by group (and name rule)

    def _geometry(self, E):
        """The usable segments' endpoints E (n, 2, 2), pixels, and what the clustering reads from them."""
        self.E = E
        self.L = L = np.linalg.norm(E[:, 1] - E[:, 0], axis=1)
        ends_s = (E - self.pp) / self.s
        self.mid = ends_s.mean(axis=1)
        self.t = (E[:, 1] - E[:, 0]) / L[:, None]
        self.half = 0.5 * L
        hom = np.concatenate([ends_s, np.ones((len(E), 2, 1))], axis=2)
        self.lines = _normalise(np.cross(hom[:, 0], hom[:, 1]))

    def relens(self):
        """Step 6c: the clustering again, on the segments undistorted with the lens of step 6b.

        Barrel distortion bows long edges, so at the 1 px tolerance of step 3 the true frame explains the
        photo's segments worse than it would explain straight ones, and a frame at a larger f that fits
        clutter (kerbs, paths, reflections) can outscore it. On the undistorted segments the frame and
        the sets are found again; the sets' lines keep their photo points for the returned problem.
        Returns a new _Work (this one is left as it is, the fallback when the second pass fails)."""
        w = copy.copy(self)
        w.pts_all = list(self.pts_all)
        # all usable segments' points undistorted in one call (the same arithmetic point by point), then
        # split back by segment: the segments are hundreds and small, so numpy's per-call cost dominated
        Q, counts = _stack_lines([self.pts_all[i] for i in self.usable])
        undistorted = _split_rows(_undistort(Q, self.pp, self.lam), counts)
        for i, Qi in zip(self.usable, undistorted, strict=True):
            w.pts_all[i] = Qi
        w._geometry(_undistort(self.E, self.pp, self.lam))
        # The first pass's refined candidates (its frame first) start the search again: the lens moves
        # them only a little, and the refinement of step 4 follows them to the undistorted segments'
        # score maximum. Fresh random samples (lens_hypotheses, none by default) made the frame, and
        # with it the sets and the lens, depend on the seed.
        frames = [self.frame] + list(self.candidates)
        extra = (np.array([Df for Df, _ in frames]), np.array([pf for _, pf in frames]))
        w.cluster(count=self.opt["lens_hypotheses"], extra=extra)
        w.make_sets()
        for k in w.sets:
            photo = w._lines_of(w.members_of[k], k, photo=True)
            w.sets[k] = [(P, e, Pp, ep) for (P, e), (Pp, ep) in zip(w.sets[k], photo, strict=True)]
        if self.opt["lens_refit"] and self.opt["lens_method"] in ("sets", "sets_plumb"):
            lam = w._lens_of_sets(self.pts_photo)
            if lam != 0.0:
                w.lam = lam
                for k in w.sets:
                    w.sets[k] = _undistorted_lines([(Pp, ep) for _, _, Pp, ep in w.sets[k]], self.pp, lam)
        return w

    def cluster(self, count=None, extra=None):
        """Steps 2-4: the best orthogonal frame and the segments' labels. count: the minimal samples
        (default ``hypotheses``); extra: (D (m, 3, 3), phi (m,)) more frames to compete (relens())."""
        opt = self.opt
        phi_given = None if self.focal_px is None else float(self.focal_px) / self.s
        fr = tuple(float(v) for v in opt["focal_range"])
        rng = np.random.default_rng(int(opt["seed"]))
        tau = float(opt["inlier_px"])
        L = self.L
        count = int(opt["hypotheses"]) if count is None else int(count)
        D, phi = _hypotheses(self.lines, L / L.sum(), phi_given, fr, count, rng)
        if extra is not None:
            D, phi = np.concatenate([D, extra[0]]), np.concatenate([phi, extra[1]])
        if len(D) == 0:
            raise CalibrationError(
                "The straight edges of the photo do not meet at perpendicular vanishing points for any "
                "plausible focal length; use a photo of a scene with perpendicular lines, or mark them by "
                "hand."
            )
        ns = int(opt["score_segments"])  # the segments are sorted longest first
        scoring = (self.mid[:ns], self.t[:ns], self.half[:ns], L[:ns], tau)
        prior = _focal_prior(phi_given, opt["focal_prior"])
        # without the prior: the refinement's criterion (below); only the frames that can be among the
        # local_refine best are scored in full (the others' scores are -inf)
        raw = _top_scores(D, phi, scoring, prior, max(1, int(opt["local_refine"])))
        score = raw * prior(phi)
        score[np.isneginf(raw)] = -np.inf
        geometry = (self.lines, self.mid, self.t, self.half, L, tau)
        # Local optimisation (as in LO-RANSAC): the best few samples are refined, and the refined frames
        # compete on the same score. A minimal sample is a noisy frame (and with f unknown its phi is
        # drawn or fitted from four segments); the best refined frame is often not the refined best one.
        # The candidates get two rounds each (most of the gain), the winner the rest. A round is kept
        # only when it raises the score (the least-squares fit to the assigned segments is not the
        # score's maximum, and on York Urban photos it often lowered it), and the Levenberg-Marquardt
        # ascent of _polish_many then climbs to the score's local maximum: samples in one basin end
        # at one frame, so the result depends far less on which samples were drawn.
        rounds, lo_rounds = int(opt["refine_rounds"]), min(2, int(opt["refine_rounds"]))

        def data_score(Dq, phiq):  # the ascent's criterion: the segments' score alone (see _polish_many)
            return float(_score(Dq[None], np.array([phiq]), *scoring)[0])

        refine_args = (phi_given is None, fr, int(opt["min_set_lines"]), data_score)
        polish = (*scoring, prior, phi_given is None, fr, int(opt["polish_iterations"]))
        # (each frame's score is that of its own row, so the scores known from _score, _refine and
        # _polish_many are passed on instead of computed again)
        top = np.argsort(-score, kind="stable")[: max(1, int(opt["local_refine"]))]
        # a frame that is among them twice, bit for bit (relens(): its frame is often its first
        # candidate), is refined and polished once: each frame's rounds and steps depend on its own row
        # only, so its copies would end alike
        first, inv = {}, []
        for q in top.tolist():
            inv.append(first.setdefault(D[q].tobytes() + phi[q].tobytes() + raw[q].tobytes(), len(first)))
        uniq = top[[inv.index(u) for u in range(len(first))]] if len(first) < len(top) else top
        Ds, phis, raws = _refine_many(
            D[uniq], phi[uniq], raw[uniq], *geometry, lo_rounds, *refine_args[:3], scoring
        )  # _refine of each, at once
        Dc, phic, sc, rawc = _polish_many(np.array(Ds), np.array(phis), *polish, start=raws, want_raw=True)
        candidates = [(float(sc[u]), Dc[u], float(phic[u]), float(rawc[u])) for u in inv]
        candidates.sort(key=lambda c: -c[0])  # stable: of equal scores the earlier sample
        # the refined candidates, best first, as (D, phi): the fallbacks of step 8
        self.candidates = [(Db, phib) for _, Db, phib, _ in candidates]
        self._candidate_raw = [r for _, _, _, r in candidates]  # their scores without the prior
        self._refine_with = (geometry, rounds, refine_args, scoring, prior, phi_given)
        self._polish = polish
        self.use_frame(*self.candidates[0])

    def use_frame(self, D, phi):
        """The last refinement rounds of step 4 from the frame (D (3, 3), phi), and its labels."""
        geometry, rounds, refine_args, scoring, prior, phi_given = self._refine_with
        # the frame's score without the prior when it is one of cluster()'s candidates (known)
        raw = next(
            (
                r
                for (Dq, pq), r in zip(self.candidates, self._candidate_raw, strict=True)
                if Dq is D and pq == phi
            ),
            None,
        )
        D0 = D
        D, phi, self.labels, raw = _refine(
            D, phi, *geometry, rounds, *refine_args, score=raw, want_score=True
        )
        if D is not D0:  # the rounds raised the score: climb to its local maximum again
            Dp, phip, _, rawp = _polish_many(
                D[None], np.array([phi]), *self._polish, start=[raw], want_raw=True
            )
            D, phi, raw = Dp[0], float(phip[0]), float(rawp[0])
            self.labels = _assign(D, phi, *geometry[1:4], geometry[5])
        self.cluster_score = float(raw * prior(np.array([phi]))[0])
        self.phi = phi if phi_given is None else phi_given
        self.frame = (D, phi)

    def make_sets(self):
        """Steps 5-6: the surviving sets, collinear fragments merged, the longest lines, named."""
        opt, labels, L = self.opt, self.labels, self.L
        support = np.array([L[labels == j].sum() for j in range(3)])
        kept = [
            j
            for j in range(3)
            if np.sum(labels == j) >= int(opt["min_set_lines"])
            and support[j] >= float(opt["min_set_support"]) * support.max()
        ]
        if len(kept) < 2:
            raise CalibrationError(
                (
                    "The photo's straight edges run in only one direction"
                    if len(kept) == 1
                    else "The photo has no group of straight edges that meet at one vanishing point"
                )
                + "; calibration needs two perpendicular directions (for example horizontal edges of two "
                "walls, or the rows and columns of a board). Use another photo or mark the lines by hand."
            )
        groups_per_set, self.spare, self.merged = [], [], 0
        for j in kept:
            members = np.nonzero(labels == j)[0]
            groups = _merge_collinear(
                None,  # the test reads the endpoints only
                self.E[members],
                float(opt["merge_px"]),
                opt["merge_angle_deg"],
            )
            self.merged += len(members) - len(groups)
            groups = [members[g] for g in groups]
            # the longest lines (by their summed segment length) go into the problem
            groups_per_set.append(_longest_first(groups, L))
        if opt["evidence_test"]:
            # each line judged by its own edge points against the set's vanishing point (set_evidence.py),
            # the sets side by side (each judged alone)
            from .set_evidence import consistent_lines_many

            # each line's points, the concatenation of its segments' (views of one array per set)
            usable, pts = self.usable.tolist(), []
            for gs in groups_per_set:
                seg = [[self.pts_all[usable[i]] for i in g.tolist()] for g in gs]
                P = np.concatenate([a for s in seg for a in s])
                b = np.cumsum([0] + [sum(len(a) for a in s) for s in seg]).tolist()
                pts.append([P[b[q] : b[q + 1]] for q in range(len(gs))])
            oks = consistent_lines_many(pts, self.pp, self.s, min_keep=int(opt["min_set_lines"]))
            groups_per_set = [
                [g for g, k in zip(gs, ok, strict=True) if k]
                for gs, ok in zip(groups_per_set, oks, strict=True)
            ]
        cap = int(opt["max_lines_per_set"])
        for q, groups in enumerate(groups_per_set):
            self.spare.extend(i for g in groups[cap:] for i in g)
            groups_per_set[q] = groups[:cap]
        if len(groups_per_set) == 3:
            # a third set needs min_set_lines distinct lines too once its fragments are merged: two lines
            # always meet at a point, so they neither show a direction nor can be tested against one
            few = [k for k, g in enumerate(groups_per_set) if len(g) < int(opt["min_set_lines"])]
            if len(few) == 1:
                del groups_per_set[few[0]]  # its segments count as rejected
                kept = [j for k, j in enumerate(kept) if k != few[0]]
        set_dirs = [self.t[np.concatenate(g)] for g in groups_per_set]
        set_len = [L[np.concatenate(g)] for g in groups_per_set]
        names = _name_sets(set_dirs, set_len)
        self.sets, self.members_of = {}, {}
        self.dirs_by, self.len_by, self.support_by = {}, {}, {}
        for j_pos in range(len(kept)):
            name = names[j_pos]
            self.sets[name] = self._lines_of(groups_per_set[j_pos], name)
            self.members_of[name] = list(groups_per_set[j_pos])
            self.dirs_by[name], self.len_by[name] = set_dirs[j_pos], set_len[j_pos]
            self.support_by[name] = float(set_len[j_pos].sum())
        problem = {"image_size": [self.W, self.H]}
        if self.principal_point is not None:
            problem["principal_point"] = [float(self.pp[0]), float(self.pp[1])]
        if self.focal_px is not None:
            problem["focal_px"] = float(self.focal_px)
        if opt["noise_model"] != "auto":
            problem["options"] = {"noise_model": opt["noise_model"]}
        if opt.get("solver_options"):
            problem["options"] = {**problem.get("options", {}), **opt["solver_options"]}
        self.problem = problem

    def _lines_of(self, groups, name, photo=False):
        """One edge-point line per group of collinear segments, drawn by the rule of step 6: a list of
        (points (K, 2), endpoints (4,)), of the working points (undistorted after relens()) or, photo
        True, of the photo's (_group_lines)."""
        src, E = (self.pts_photo, self.E_photo) if photo else (self.pts_all, self.E)
        k = int(self.opt["max_points_per_line"])
        if not (src is self.pts_photo and E is self.E_photo):
            return _group_lines(src, E, self.usable, groups, name, k)
        # The photo's lines are asked for again and again (the first pass, relens()'s sets with the
        # photo's points, set_reassign), mostly of the same groups: each group's line depends on its own
        # segments only, so the lines are kept (shared by the copies of this _Work, whose photo points
        # are the same) and only new groups are fitted.
        cache = self._photo_lines
        keys = [(tuple(np.asarray(g).tolist()), name == "z", k) for g in groups]
        new = [j for j, key in enumerate(keys) if key not in cache]
        if new:
            lines = _group_lines(src, E, self.usable, [groups[j] for j in new], name, k)
            for j, ln in zip(new, lines, strict=True):
                cache[keys[j]] = ln
        return [cache[key] for key in keys]

    def estimate_lens(self):
        """Step 6b (beyond the paper). Barrel distortion bows long lines and turns lines far from the
        centre, which moves every vanishing point outwards (f too large). With estimate_lens, one radial
        coefficient is fitted to the sets' concurrency (lens_method "sets", _lens_of_sets) or to the
        lines' straightness ("plumb"); the solves inside run on the undistorted points (pinhole, fast),
        and the problem keeps the photo's points with the equivalent "lens_distortion" k1
        (docs/problem-schema.md). Each line becomes (undistorted points, undistorted endpoints, photo
        points, photo endpoints)."""
        pp, lam = self.pp, 0.0
        method = self.opt["lens_method"] if self.opt["estimate_lens"] and self.focal_px is None else None
        if method in ("sets", "sets_plumb"):
            lam = self._lens_of_sets(self.pts_all)
        if method == "plumb" or (method == "sets_plumb" and lam == 0.0):
            # the long segments of the sets, with all their edge points (a merged line may join pieces of
            # edges that are straight only together)
            plumb = [
                np.asarray(self.pts_all[self.usable[i]], dtype=float)
                for k in self.members_of
                for g in self.members_of[k]
                for i in g
                if self.L[i] >= 0.1 * self.s
            ]
            lam = estimate_radial_distortion(plumb, pp, self.s)
        self.lam = lam
        for k in self.sets:
            self.sets[k] = _undistorted_lines(self.sets[k], pp, lam)

    def _lens_of_sets(self, pts):
        """Step 6b's lam of the sets' lines meeting at one point (lens_from_sets.py: the posterior mode
        under its prior), each line with all the edge points of its collinear segments (pts: the
        per-segment points, photo coordinates). 0 when the fit is within lens_min_z standard errors of no
        lens, or when the undistortion moves no point of the image by lens_negligible_px."""
        from .lens_from_sets import estimate_lens_from_sets

        set_lines = [
            [np.concatenate([pts[self.usable[i]] for i in g]) for g in self.members_of[k]]
            for k in self.members_of
        ]
        est = estimate_lens_from_sets(set_lines, self.pp, self.s, self.phi * self.s)
        lam = est.lam
        z = self.opt["lens_min_z"]
        if z is not None and not abs(est.lam_fit) >= float(z) * est.se:
            return 0.0
        corners = np.array([[0.0, 0.0], [self.W, 0.0], [0.0, self.H], [self.W, self.H]]) - self.pp
        if abs(lam) * float(np.max(np.sum(corners**2, axis=1))) ** 1.5 < self.opt["lens_negligible_px"]:
            lam = 0.0
        return lam

    def build(self, sets, photo=False, arrays=None):
        """The problem of the given sets: undistorted points (photo False, for the solves inside) or the
        photo's points (photo True, the returned problem; the caller adds the lens); arrays: float arrays
        for the points, not lists (default: for the solves inside)."""
        i = 2 if photo else 0
        # the internal solves take the arrays as they are (schema.py reads float arrays directly); the
        # returned problem has plain lists (JSON)
        arrays = not photo if arrays is None else arrays
        conv = (lambda a: np.asarray(a, dtype=float)) if arrays else (lambda a: a.tolist())
        return {
            **self.problem,
            "lines": {
                k: [{"edge_points": conv(ln[i]), "endpoints": conv(ln[i + 1])} for ln in sets[k]]
                for k in ("x", "y", "z")
                if k in sets
            },
        }

    def _parts(self, sets, result):
        R = np.asarray(result["rotation"], dtype=float)
        f, noise = float(result["focal_px"]), float(result["noise_px"])
        return {
            k: _chi2_parts(
                [ln[0] for ln in sets[k]],
                R["XYZ".index(result["vanishing_points"][k]["axis"][-1])],
                f,
                self.pp,
                noise,
                self._fit_of(sets[k]),
            )
            for k in sets
        }

    def _fit_of(self, lines):
        """_fit_many of a set's lines (a list of line tuples), or None. Within one choose() a list's fit is
        kept (the outlier rounds and _third_fits judge the same lists again), and the list of a set's
        kept lines gets the rows of its lines (_kept_fit): each row depends on its line's points only."""
        memo = getattr(self, "_fitted", None)
        if memo is None:
            return None
        hit = memo.get(id(lines))
        if hit is None:
            hit = memo[id(lines)] = (lines, _fit_many([ln[0] for ln in lines]))  # the list kept: its id
        return hit[1]

    def _kept_fit(self, lines, kept, keep):
        """The rows keep (bool) of the fit of lines (_fit_of) as the fit of the list kept of those lines."""
        memo = getattr(self, "_fitted", None)
        if memo is not None and id(lines) in memo:
            memo[id(kept)] = (kept, tuple(a[keep] for a in memo[id(lines)][1]))

    def solve_sets(self, sets, members_of):
        """Step 7: solve, drop the clear chi-square outliers, solve again (outlier_rounds times).
        Returns (problem, result, members_of, outlier segment indices, sets)."""
        opt = self.opt
        sets, members_of, outliers = dict(sets), dict(members_of), []
        for _ in range(int(opt["outlier_rounds"]) + 1):
            prob, result = self._solve(sets)
            parts = self._parts(sets, result)
            if opt["robust_kappa"]:
                q = float(opt["kappa_quantile"])
                kappa2 = math.radians(robust_angular_noise_deg(list(parts.values()), q)) ** 2
            else:
                kappa2 = math.radians(float(result["noise_model"].get("angular_noise_deg") or 0.0)) ** 2
            dropped = False
            for name in list(sets):
                num, c0, c1 = parts[name]
                chi2 = num / np.maximum(c0 + kappa2 * c1, 1e-300)
                # Only the clear outliers of this round: a gross one pulls the vanishing point, and lines
                # near the threshold are judged again once it is gone.
                bad = chi2 > max(float(opt["outlier_chi2"]), 0.1 * float(chi2.max()))
                if opt["max_angle_deg"]:
                    # and every line that must turn by more than max_angle_deg to meet the vanishing point
                    # (a short clutter edge's own wide tolerance lets it pass the chi-square), unless its
                    # own noise explains the turn (its chi-square within max_angle_chi2)
                    turn = _turn_angle(num, c1) > math.radians(float(opt["max_angle_deg"]))
                    bad |= turn & (chi2 > float(opt["max_angle_chi2"]))
                # never drop a set below two lines: the solver needs two
                if bad.any() and len(sets[name]) - bad.sum() < 2:
                    bad[:] = False
                if bad.any():
                    dropped = True
                    for i in np.nonzero(bad)[0]:
                        outliers.extend(members_of[name][i])
                    kept = [ln for ln, b in zip(sets[name], bad, strict=True) if not b]
                    self._kept_fit(sets[name], kept, ~bad)
                    sets[name] = kept
                    members_of[name] = [g for g, b in zip(members_of[name], bad, strict=True) if not b]
            if not dropped:
                return prob, result, members_of, outliers, sets
        prob, result = self._solve(sets)
        return prob, result, members_of, outliers, sets

    def _solve(self, sets):
        """(problem, solve_problem's result) of the given sets (build()). Within one choose() the same
        sets (the same line objects under the same names) are solved once: the two sets' own solve_sets
        starts with the problem that _third_stands solved when the full solve dropped none of their lines
        (the result, or the CalibrationError, of that solve is returned again)."""
        from .problem import solve_problem  # the problem package is large; imported on use

        memo = getattr(self, "_solved", None)
        key = tuple((k, tuple(id(ln) for ln in sets[k])) for k in ("x", "y", "z") if k in sets)
        if memo is not None and key in memo:
            _lines, prob, result, err = memo[key]
            if err is not None:
                raise err
            return prob, result
        prob = self.build(sets)
        try:
            result = solve_problem(prob)
        except CalibrationError as err:
            if memo is not None:  # the lines kept with the key: their ids stay theirs while it is kept
                memo[key] = ([list(sets[k]) for k in sets], prob, None, err)
            raise
        if memo is not None:
            memo[key] = ([list(sets[k]) for k in sets], prob, result, None)
        return prob, result

    def _without(self, name):
        """The sets without one of three, renamed by the two-set rule of step 6."""
        rest = [k for k in self.sets if k != name]
        new = _name_sets([self.dirs_by[k] for k in rest], [self.len_by[k] for k in rest])
        return (
            {new[i]: self.sets[k] for i, k in enumerate(rest)},
            {new[i]: self.members_of[k] for i, k in enumerate(rest)},
        )

    def choose(self):
        """Step 7 with the third set in question. The weakest of three may be clutter that happens to fit
        the third direction at the hypothesis' focal length. The weakest set is dropped when the full
        solve's own outlier test removed more than half of it (by length) or left it fewer than
        min_set_lines lines: what is left of it is not a direction the photo shows (two lines always
        meet), and could fix f tightly and wrongly. Otherwise the two strongest sets are solved alone
        (_third_stands): when their f is well determined (sigma_f / f <= two_set_focal_rsd), the weakest
        set is kept when most of its lines (by length) pass the chi-square test against the third
        direction they predict (the row of their R for the remaining axis, at their f, noise and robust
        angular noise); otherwise it is kept when its support is at least weak_set_support of the
        strongest set's. When the weakest set is dropped (or the full solve fails), the two sets are
        solved with their own outlier rounds, and that is the result. When one solve fails, the other is
        taken (with a warning when f then rests on a weak third set). Sets the dropped set's name on
        self.dropped (or None). Returns solve_sets' tuple."""
        self.warnings = []
        # _solve's problems and _fit_of's fits of this call (a copy of this _Work starts its own)
        self._solved, self._fitted = {}, {}
        try:
            return self._choose()
        finally:
            self._solved = self._fitted = None

    def _choose(self):
        """choose() with its solves memoised (_solve)."""
        opt, first_error, full, two = self.opt, None, None, None
        try:
            full = self.solve_sets(self.sets, self.members_of)
        except CalibrationError as err:
            first_error = err
        if len(self.sets) == 3:
            weakest = min(self.sets, key=lambda k: self.support_by[k])
            weak_support = self.support_by[weakest] >= float(opt["weak_set_support"]) * max(
                self.support_by.values()
            )
            two_sets, two_members = self._without(weakest)
            keep = None if full is None else self._third_stands(full, weakest, weak_support, two_sets)
            if keep is not True:  # the two sets' own solve is (or decides) the result
                try:
                    two = self.solve_sets(two_sets, two_members)
                except CalibrationError as err:
                    first_error = first_error or err
                if full is not None and two is not None:
                    if keep is None:  # the quick two-set solve failed: judge with the sets' own solve
                        keep = self._third_fits(two[1], weakest, weak_support, two_sets)
                    if not keep:
                        full = None
                elif full is not None and not weak_support:
                    # the two strong sets alone do not determine the camera, and the weak one cannot be
                    # checked against them: it is kept, with a warning
                    self.warnings.append(
                        f"The focal length rests on the {weakest} set, which has few lines and could not be "
                        "checked against the other two; check its lines, or give the focal length."
                    )
        chosen = full or two
        if chosen is None:
            raise first_error
        # the set left out, for _lens_without_dropped_set
        self.dropped = weakest if len(self.sets) == 3 and chosen is two else None
        return chosen

    def _third_stands(self, full, weakest, weak_support, two_sets):
        """choose()'s verdict on the weakest of three sets from the full solve (solve_sets' tuple): False
        when the full solve's outlier test removed more than half of it (by length) or left it fewer than
        min_set_lines lines; otherwise _third_fits of one solve of the two other sets' lines that the full
        solve kept (the lines of a third direction that the photo shows agree with the other sets, so the
        full solve's outlier test has already pruned them as their own rounds would: one solve instead of
        two or three; when the set is dropped, the result is the two sets' own solve). None when that
        solve fails."""
        # the share (by length) of the weakest set's lines that the full solve's own outlier test kept: a
        # set of clutter that happens to fit the third direction at the clustering's f loses most of its
        # lines there, and the two or three left would fix f tightly and wrongly
        lw = np.array([float(self.L[g].sum()) for g in self.members_of[weakest]])
        survived = sum(float(self.L[g].sum()) for g in full[2].get(weakest, [])) / lw.sum()
        if survived < 0.5 or len(full[4].get(weakest, [])) < int(self.opt["min_set_lines"]):
            return False
        rest = [k for k in self.sets if k != weakest]
        new = _name_sets([self.dirs_by[k] for k in rest], [self.len_by[k] for k in rest])  # as _without
        try:
            _, r2 = self._solve({new[i]: full[4][k] for i, k in enumerate(rest)})
        except CalibrationError:
            return None
        return self._third_fits(r2, weakest, weak_support, two_sets)

    def _third_fits(self, r2, weakest, weak_support, two_sets):
        """choose()'s test of the weakest set against the solve r2 of the two others (two_sets, named as
        r2's sets): its support rule when r2's f is loose, else most of its lines (by length) within the
        chi-square threshold of the third direction r2 predicts."""
        opt = self.opt
        if float(r2.get("focal_std_px") or 0.0) > float(opt["two_set_focal_rsd"]) * r2["focal_px"]:
            return weak_support
        parts = list(self._parts(two_sets, r2).values())
        kappa = robust_angular_noise_deg(parts, float(opt["kappa_quantile"]))
        used = {r2["vanishing_points"][k]["axis"][-1] for k in two_sets}
        third = np.asarray(r2["rotation"], dtype=float)["XYZ".index(({*"XYZ"} - used).pop())]
        lines_w = [ln[0] for ln in self.sets[weakest]]
        # line_chi2, with the lines' fit of the full solve's first round
        num, c0, c1 = _chi2_parts(
            lines_w, third, r2["focal_px"], self.pp, r2["noise_px"], self._fit_of(self.sets[weakest])
        )
        chi2 = num / np.maximum(c0 + math.radians(kappa) ** 2 * c1, 1e-300)
        lw = np.array([float(self.L[g].sum()) for g in self.members_of[weakest]])
        return float(lw[chi2 <= float(opt["outlier_chi2"])].sum() / lw.sum()) >= 0.5

    def detection(self, prob, result, members_of, outliers, lens_k1):
        """The "detection" entry (line_sets_from_segments), without time_s."""
        n_total, usable = len(self.E_all), self.usable
        in_sets = np.zeros(n_total, dtype=bool)
        for name in members_of:
            for g in members_of[name]:
                in_sets[usable[g]] = True
        considered = np.zeros(n_total, dtype=bool)
        considered[usable] = True
        spare_mask = np.zeros(n_total, dtype=bool)
        spare_mask[usable[np.asarray(self.spare, dtype=int)]] = True
        rejected = np.nonzero(considered & ~in_sets & ~spare_mask)[0]
        return {
            "segments": int(n_total),
            "considered": int(len(usable)),
            "sets": {k: len(v) for k, v in prob["lines"].items()},
            "segments_per_set": {k: int(sum(len(g) for g in members_of[k])) for k in prob["lines"]},
            "line_segments": {k: [usable[g].tolist() for g in members_of[k]] for k in prob["lines"]},
            "merged": int(self.merged),
            "spare": int(spare_mask.sum()),
            "rejected": int(len(rejected)),
            "outliers": int(len(outliers)),
            "rejected_segments": self.E_all[rejected].reshape(-1, 4).tolist(),
            "focal_px_initial": float(self.phi * self.s),
            "focal_px": float(result["focal_px"]),
            "lens_k1": lens_k1,
            "warnings": list(self.warnings),
        }


def detect_line_sets(gray, principal_point=None, focal_px=None, **options) -> dict:
    """Find the line sets of a photo: segments (segments.py), then :func:`line_sets_from_segments`.

    gray: (H, W) float array in 0..1, row 0 at the top; principal_point: (2,) pixels or None (the image
    centre, not written into the problem); focal_px: known focal length in pixels or None; options: those
    of :func:`line_sets_from_segments` (DEFAULTS), and ``segment_options`` (a dict passed to
    segments.detect_segments).
    Returns the problem dict with a "detection" entry whose time_s has "segments", "sets", "solve" and
    "total" seconds. Raises CalibrationError as line_sets_from_segments, and for an unusable image.
    """
    from .segments import detect_segments

    t0 = time.perf_counter()
    g = np.asarray(gray)
    if g.ndim != 2 or g.shape[0] < 8 or g.shape[1] < 8:
        raise CalibrationError("The image must be a grey (H, W) array of at least 8 x 8 pixels.")
    if not np.issubdtype(g.dtype, np.floating):
        raise CalibrationError("The grey image must be floats in 0..1 (convert it with luminance()).")
    if not np.all(np.isfinite(g)):
        raise CalibrationError("The grey image has non-finite pixel values.")
    seg_opts = dict(options.get("segment_options") or {})
    segs = detect_segments(g.astype(np.float32, copy=False), **seg_opts)
    if options.get("chain_segments", DEFAULTS["chain_segments"]):
        from .segment_chains import chain_segments

        segs = chain_segments(segs, g)
    t_seg = time.perf_counter()
    prob = line_sets_from_segments(
        segs, (g.shape[1], g.shape[0]), principal_point, focal_px, **{k: v for k, v in options.items()}
    )
    ts = prob["detection"]["time_s"]
    ts["segments"] = t_seg - t0
    ts["total"] = time.perf_counter() - t0
    return prob
