# SPDX-License-Identifier: GPL-3.0-or-later
"""Chains of collinear segments: one long line out of the pieces of a chessboard row, a tiled floor or a
window grid (the automatic mode, between segments.py and line_sets.py).

Why: a line-support region (segments.py, as in LSD) holds pixels of one gradient direction, polarity
included. The line between two rows of a chessboard changes polarity at every corner (black above white,
then white above black), so the detector returns one short segment per square side, and the line sets'
search, which weighs segments by their length, then prefers a few long edges of the clutter around the
board. segments.py joins only pieces of the same polarity; here pieces of either polarity are joined when
they lie on one image line, follow each other along it and the image shows an edge in the gaps between
them. The chain is one segment of the union of its pieces' edge points: the line a chessboard's corners
define, measured with every edge point along it.

Method (:func:`chain_segments`, vectorised except for a walk along each chain):

1. **Pairs.** Segments whose undirected directions differ by at most ``angle_deg`` (found by sorting the
   angles, not by an all-pairs table) and that follow each other along their common direction: they
   overlap by at most ``max_overlap_px`` and the gap between them is at most ``free_gap_px`` +
   ``max_gap_fraction`` times the shorter one's length.
2. **Collinearity** of the pair: the total-least-squares line of both pieces' edge points (from their
   moments) passes within ``offset_px`` of all four endpoints (each piece's fitted line runs between its
   endpoints, so the whole piece then lies within ``offset_px`` of the joint line). When the polarity
   flips, the two pieces are two clouds of one line with a polarity bias: a blurred, tone-mapped step is
   located a little towards one side, and ink spread moves the edges of a chessboard's black squares
   outwards, so the pieces of one row alternate by up to a pixel about the line through its corners.
   The model is then two parallel lines (direction from the pooled within-cloud scatter) a distance
   delta apart, |delta| <= ``max_bias_px``, and the chain's line is their midline; each piece's endpoints
   must lie within ``offset_px`` of its own cloud's line.
3. **Evidence in the gap.** A gap longer than ``free_gap_px`` (the blur of a corner: an X-junction has no
   step across the line at its centre) must show the edge: at stations 1 px apart along the joint line in
   the gap, the derivative of a Gaussian (sigma ``FINE_SIGMA_PX``) across the line, of either sign, is
   taken at the line and one pixel to either side; a station is an edge station when its largest
   magnitude is at least ``edge_fraction`` of the two pieces' median magnitude (measured the same way on
   stations inside them) and the gradient there lies within 22.5 degrees (LSD's tau) of the line's normal.
   At least ``gap_support`` of the gap's stations must be edge stations. Two pieces of different scene
   lines that happen to line up across a plain wall are rejected here.
4. **Neighbours.** Of the accepted pairs, each segment keeps its nearest partner ahead and behind along
   the line (smallest gap), and a pair is kept when the choice is mutual: the chains are simple paths.
5. **The whole line.** Along each path, pieces are added in order while the line of all the chain's edge
   points (the midline of step 2 when the polarity flips) still passes within ``offset_px`` of every
   piece's endpoints, |delta| stays within ``max_bias_px`` and the chain's RMS residual stays within
   ``rms_slack_px`` of its worst piece's; a piece that breaks this starts a new chain (a line bowed by
   the lens becomes a few straight chains, and two pieces that fit each other but not the rest are not
   joined by way of each other). The chain's edge points of the two clouds are moved by -+delta / 2
   onto the midline (the line through a chessboard's corners).

Coordinates: pixels of the full image (origin at the top-left corner, x right, y down, pixel centres at
+0.5), as segments.py. Pure numpy.
"""

from __future__ import annotations

import math
import time

import numpy as np

from .edges import _kernel, sample_bilinear
from .segments import Segments, _components

__all__ = ["chain_segments"]

ANGLE_DEG = 2.0
OFFSET_PX = 1.0
MAX_OVERLAP_PX = 2.0
# Gaps up to this (times the reduction factor of the detection) need no evidence: the pieces of a
# chessboard line stop one to three pixels short of each corner.
FREE_GAP_PX = 3.0
MAX_GAP_FRACTION = 1.0
GAP_SUPPORT = 0.7
EDGE_FRACTION = 0.3
FINE_SIGMA_PX = 1.0
# Stations per gap (longer gaps are sampled more sparsely) and per piece (its reference response).
GAP_STATIONS = 64
PIECE_STATIONS = 9
# A chain's RMS residual may exceed its worst piece's by this much (pixels): the pieces of a chessboard
# line alternate in polarity, and a blurred, gamma-encoded step is located a little towards one side.
RMS_SLACK_PX = 0.25
# Most offset (pixels, times the reduction factor) between the lines of the two polarities of a chain:
# ink spread and the camera's tone curve place the edges of the black squares of a chessboard a little
# outside those of the white ones, so the pieces of one row alternate by up to a pixel or so about the
# line through the corners.
MAX_BIAS_PX = 2.0
TAN_TAU = math.tan(math.radians(22.5))


def _as_points(p) -> np.ndarray:
    """p as a (M, 2) float64 array (itself when it is one already: segments.py gives them so)."""
    if type(p) is np.ndarray and p.dtype == np.float64 and p.ndim == 2 and p.shape[1] == 2:
        return p
    return np.asarray(p, dtype=np.float64).reshape(-1, 2)


def _moments(points):
    """Per point set (a list of (M_i, 2) float64 arrays): count n (N,), sums of x, y (N, 2) and of xx, xy,
    yy (N, 3), pixels."""
    n = np.array([len(p) for p in points], dtype=np.float64)
    allp = np.concatenate(points)
    owner = np.repeat(np.arange(len(points)), n.astype(np.int64))
    x, y = allp[:, 0], allp[:, 1]
    s1 = np.stack([np.bincount(owner, x, len(points)), np.bincount(owner, y, len(points))], axis=1)
    s2 = np.stack(
        [
            np.bincount(owner, x * x, len(points)),
            np.bincount(owner, x * y, len(points)),
            np.bincount(owner, y * y, len(points)),
        ],
        axis=1,
    )
    return n, s1, s2


def _line_from_moments(n, s1, s2):
    """Total-least-squares lines from summed moments (..., broadcast): centre (..., 2), unit direction
    (..., 2)."""
    c = s1 / n[..., None]
    sxx = s2[..., 0] - n * c[..., 0] ** 2
    sxy = s2[..., 1] - n * c[..., 0] * c[..., 1]
    syy = s2[..., 2] - n * c[..., 1] ** 2
    theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    return c, np.stack([np.cos(theta), np.sin(theta)], axis=-1)


def _fit2(na, s1a, s2a, nb, s1b, s2b):
    """The midline of two parallel point clouds A and B (summed moments, leading axes broadcast; B may be
    empty, n = 0): direction from the pooled within-cloud scatter, centre halfway between the clouds'
    centroids. Returns centre (..., 2), unit direction u (..., 2), delta (...,) = n . (c_B - c_A) with
    n = (-u_y, u_x) (0 when B is empty), and the RMS residual (...,) of both clouds about their own
    parallel lines (pixels)."""
    nb_safe = np.maximum(nb, 1e-300)
    ca = s1a / na[..., None]
    cb = np.where((nb > 0)[..., None], s1b / nb_safe[..., None], ca)
    sxx = s2a[..., 0] - na * ca[..., 0] ** 2 + s2b[..., 0] - nb * cb[..., 0] ** 2
    sxy = s2a[..., 1] - na * ca[..., 0] * ca[..., 1] + s2b[..., 1] - nb * cb[..., 0] * cb[..., 1]
    syy = s2a[..., 2] - na * ca[..., 1] ** 2 + s2b[..., 2] - nb * cb[..., 1] ** 2
    theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    u = np.stack([np.cos(theta), np.sin(theta)], axis=-1)
    nrm = np.stack([-u[..., 1], u[..., 0]], axis=-1)
    delta = np.sum(nrm * (cb - ca), axis=-1)
    minor = 0.5 * (sxx + syy) - 0.5 * np.hypot(sxx - syy, 2.0 * sxy)
    rms = np.sqrt(np.maximum(minor, 0.0) / np.maximum(na + nb - 2.0, 1.0))
    return 0.5 * (ca + cb), u, delta, rms


def _fit2_one(na, s1a, s2a, nb, s1b, s2b):
    """:func:`_fit2` of one pair of clouds in Python floats (the walk and the assembly fit one chain at a
    time, where numpy's per-call cost dominates): the same operations in the same order, so the same values
    (math.atan2, math.cos, math.sin and math.sqrt are the C library's functions, as numpy's; np.hypot is
    kept: math.hypot is a different algorithm). na, nb floats; s1a, s1b (2,); s2a, s2b (3,). Returns centre
    (2,) and u (2,) as arrays, delta and the RMS residual as floats."""
    na, nb = float(na), float(nb)
    a0, a1 = float(s1a[0]), float(s1a[1])
    ca0, ca1 = a0 / na, a1 / na
    if nb > 0:
        cb0, cb1 = float(s1b[0]) / nb, float(s1b[1]) / nb
    else:
        cb0, cb1 = ca0, ca1
    sxx = float(s2a[0]) - na * (ca0 * ca0) + float(s2b[0]) - nb * (cb0 * cb0)
    sxy = float(s2a[1]) - na * ca0 * ca1 + float(s2b[1]) - nb * cb0 * cb1
    syy = float(s2a[2]) - na * (ca1 * ca1) + float(s2b[2]) - nb * (cb1 * cb1)
    theta = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    u0, u1 = math.cos(theta), math.sin(theta)
    delta = -u1 * (cb0 - ca0) + u0 * (cb1 - ca1)
    minor = 0.5 * (sxx + syy) - 0.5 * float(np.hypot(sxx - syy, 2.0 * sxy))
    rms = math.sqrt(max(minor, 0.0) / max(na + nb - 2.0, 1.0))
    return np.array([0.5 * (ca0 + cb0), 0.5 * (ca1 + cb1)]), np.array([u0, u1]), delta, rms


def _class_offsets(ends, c, u, delta, side):
    """Distances (..., 2) of endpoints ends (..., 2, 2) from their cloud's line: the midline through c
    along u moved by -delta / 2 (side -1, cloud A) or +delta / 2 (side +1, cloud B) along its normal."""
    d = ends - c[..., None, :]
    signed = d[..., 1] * u[..., None, 0] - d[..., 0] * u[..., None, 1]
    return np.abs(signed - 0.5 * (delta * side)[..., None])


def _rms(n, s1, s2):
    """RMS perpendicular residual (pixels) of the total-least-squares line of summed moments (scalars)."""
    c = s1 / n
    sxx = s2[0] - n * c[0] ** 2
    sxy = s2[1] - n * c[0] * c[1]
    syy = s2[2] - n * c[1] ** 2
    minor = 0.5 * (sxx + syy) - 0.5 * math.hypot(sxx - syy, 2.0 * sxy)
    return math.sqrt(max(minor, 0.0) / max(n - 2.0, 1.0))


def _offsets(ends, c, u):
    """Distances (..., 2) of endpoints ends (..., 2, 2) from the lines through c (..., 2) along u."""
    d = ends - c[..., None, :]
    return np.abs(d[..., 0] * u[..., None, 1] - d[..., 1] * u[..., None, 0])


def _angle_pairs(theta, tol):
    """Index pairs (i, j), i != j, each once, of undirected angles theta (N,) in [0, pi) within tol."""
    order = np.argsort(theta, kind="stable")
    ts = theta[order]
    # the angles once more, shifted by pi, so that pairs across the wrap-around are found too
    ext = np.concatenate([ts, ts + math.pi])
    n = len(ts)
    hi = np.searchsorted(ext, ts + tol, side="right")
    hi = np.minimum(hi, np.arange(n) + n)  # never the element itself again
    cnt = hi - np.arange(n) - 1
    a = np.repeat(np.arange(n), cnt)
    b = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt) + a + 1
    i, j = order[a], order[b % n]
    keep = i != j
    i, j = i[keep], j[keep]
    lo_, hi_ = np.minimum(i, j), np.maximum(i, j)
    key = lo_.astype(np.int64) * n + hi_
    # A pair is found from its first angle, or across the wrap-around from its second: both only when
    # the angles differ by at least pi - tol and at most tol, so below pi / 2 there are no repeats to drop.
    key = np.sort(key) if tol < 0.5 * math.pi else np.unique(key)
    return key // n, key % n


def _edge_response(img, px, py, nx, ny, sigma):
    """At points (px, py) (...,) on lines of unit normal (nx, ny) (...,): (|response| (...,), aligned
    (...,) bool). The response is the derivative of a Gaussian of sigma across the line, the largest in
    magnitude at offsets -1, 0, +1 px; aligned says the gradient there is within LSD's tau of the normal
    (the derivative along the line, a central difference, is at most tan(tau) times the response)."""
    kern = _kernel(sigma, 1, 1.0)
    kr = (len(kern) - 1) // 2
    offs = np.arange(-kr - 1, kr + 2, dtype=np.float32)  # covers offsets -1..1 with the kernel
    xs = px[..., None] + offs * nx[..., None]
    ys = py[..., None] + offs * ny[..., None]
    prof = sample_bilinear(img, xs, ys)
    win = np.lib.stride_tricks.sliding_window_view(prof, len(kern), axis=-1)  # (..., 3, K)
    resp = win @ kern  # (..., 3)
    k = np.argmax(np.abs(resp), axis=-1)
    r = np.take_along_axis(resp, k[..., None], axis=-1)[..., 0]
    o = (k - 1).astype(np.float32)
    cx, cy = px + o * nx, py + o * ny
    # the unit tangent is (-ny, nx) (either sign: only the magnitude is used)
    ahead = sample_bilinear(img, cx - ny, cy + nx)
    behind = sample_bilinear(img, cx + ny, cy - nx)
    tangential = 0.5 * np.abs(ahead - behind)
    return np.abs(r), tangential <= TAN_TAU * np.abs(r)


def chain_segments(
    segments: Segments,
    gray: np.ndarray | None = None,
    *,
    angle_deg: float = ANGLE_DEG,
    offset_px: float = OFFSET_PX,
    max_overlap_px: float = MAX_OVERLAP_PX,
    free_gap_px: float = FREE_GAP_PX,
    max_gap_fraction: float = MAX_GAP_FRACTION,
    gap_support: float = GAP_SUPPORT,
    edge_fraction: float = EDGE_FRACTION,
    rms_slack_px: float | None = RMS_SLACK_PX,
    max_bias_px: float = MAX_BIAS_PX,
) -> Segments:
    """Join collinear segments (either polarity) into chains, one segment per chain (module docstring).

    Args:
        segments: Segments of segments.detect_segments (endpoints (N, 2, 2), points, lines, polarity, rms_px,
            log_nfa, scale; full-image pixels).
        gray: the (H, W) float grey image the segments were found in, for the evidence in the gaps (step 3);
            None joins only pieces whose gap is at most free_gap_px (times the detection's reduction factor).
        angle_deg, offset_px, max_overlap_px, free_gap_px, max_gap_fraction, gap_support, edge_fraction:
            the limits of steps 1-3; free_gap_px is in work pixels of the detection (times segments.scale).
        rms_slack_px, max_bias_px: the limits of steps 2 and 5 (max_bias_px times segments.scale);
            rms_slack_px None leaves the RMS test out.
    Returns:
        Segments: the chains (M <= N) in the format of segments.py, longest first; a chain's points are the
        union of its pieces' edge points ordered along it (moved onto the midline when the polarity flips,
        step 5), its line and rms_px their total-least-squares fit, its endpoints the extreme projections
        of its pieces' endpoints, its polarity the pieces' common one or 0 when it changes along the chain,
        its log_nfa the largest of its pieces'. stats gets "chained" (M) and "chain_joins" (N - M);
        timings gets "chain".
    """
    t0 = time.perf_counter()
    N = len(segments)
    E = np.asarray(segments.endpoints, dtype=np.float64).reshape(-1, 2, 2)
    pts = [_as_points(p) for p in segments.points]
    if N < 2:
        return segments
    k_scale = max(1, int(getattr(segments, "scale", 1) or 1))
    free_gap = float(free_gap_px) * k_scale
    d = E[:, 1] - E[:, 0]
    L = np.linalg.norm(d, axis=1)
    t = d / np.maximum(L, 1e-12)[:, None]
    theta = np.mod(np.arctan2(t[:, 1], t[:, 0]), math.pi)

    # ---- 1. pairs of near-parallel segments that follow each other
    i, j = _angle_pairs(theta, math.radians(angle_deg))
    ti, tj = t[i], t[j]
    sgn = np.where(ti[:, 0] * tj[:, 0] + ti[:, 1] * tj[:, 1] >= 0, 1.0, -1.0)
    u = ti + sgn[:, None] * tj
    u /= np.sqrt(u[:, 0] * u[:, 0] + u[:, 1] * u[:, 1])[:, None]  # (np.linalg.norm's value)
    pi_ = np.einsum("pek,pk->pe", E[i], u)
    pj_ = np.einsum("pek,pk->pe", E[j], u)
    # (of two values elementwise: numpy's reductions over an axis of two cost several times more)
    a_i, b_i = np.minimum(pi_[:, 0], pi_[:, 1]), np.maximum(pi_[:, 0], pi_[:, 1])
    a_j, b_j = np.minimum(pj_[:, 0], pj_[:, 1]), np.maximum(pj_[:, 0], pj_[:, 1])
    gap = np.maximum(a_j - b_i, a_i - b_j)
    longest_gap = free_gap + float(max_gap_fraction) * np.minimum(L[i], L[j])
    ok = (gap >= -float(max_overlap_px)) & (gap <= longest_gap)
    i, j, gap = i[ok], j[ok], gap[ok]
    a_i, b_i, a_j, b_j = a_i[ok], b_i[ok], a_j[ok], b_j[ok]

    # ---- 2. collinear: the joint line passes near all four endpoints (two clouds when the polarity flips)
    n, s1, s2 = _moments(pts)
    pol_in = np.asarray(segments.polarity, dtype=np.float64).reshape(-1)
    bright = (
        np.asarray(segments.lines, dtype=np.float64).reshape(-1, 3)[:, :2]
        * np.where(pol_in == 0, 1, pol_in)[:, None]
    )
    bi, bj = bright[i], bright[j]
    flips = bi[:, 0] * bj[:, 0] + bi[:, 1] * bj[:, 1] < 0
    fb = flips.astype(np.float64)
    c, v, delta, _ = _fit2(
        n[i] + (1 - fb) * n[j],
        s1[i] + (1 - fb)[:, None] * s1[j],
        s2[i] + (1 - fb)[:, None] * s2[j],
        fb * n[j],
        fb[:, None] * s1[j],
        fb[:, None] * s2[j],
    )
    side_j = np.where(flips, 1.0, -1.0)
    off_i = _class_offsets(E[i], c, v, delta, -np.ones(len(i)))
    off_j = _class_offsets(E[j], c, v, delta, side_j)
    off = np.maximum(np.maximum(off_i[:, 0], off_i[:, 1]), np.maximum(off_j[:, 0], off_j[:, 1]))
    ok = (off <= float(offset_px)) & (np.abs(delta) <= float(max_bias_px) * k_scale)
    i, j, gap, c, v = i[ok], j[ok], gap[ok], c[ok], v[ok]
    a_i, b_i, a_j, b_j = a_i[ok], b_i[ok], a_j[ok], b_j[ok]

    # ---- 3. evidence in the gaps longer than the free gap
    wide = gap > free_gap
    if np.any(wide):
        ok = ~wide
        if gray is not None:
            w = np.flatnonzero(wide)
            sigma = FINE_SIGMA_PX * math.sqrt(k_scale)
            img = np.asarray(gray, dtype=np.float32)
            support = _gap_support(img, E, t, i[w], j[w], c[w], v[w], sigma, float(edge_fraction))
            ok[w] = support >= float(gap_support)
        i, j, gap = i[ok], j[ok], gap[ok]
        a_i, b_i, a_j, b_j = a_i[ok], b_i[ok], a_j[ok], b_j[ok]

    # ---- 4. mutual nearest neighbours ahead / behind
    if len(i):
        i, j = _mutual(i, j, gap, (a_j + b_j) > (a_i + b_i), N)

    # ---- 5. walk along each path; a piece that bends the chain's line starts a new chain
    rms_in = np.asarray(segments.rms_px, dtype=np.float64).reshape(-1)
    if len(rms_in) != N:
        rms_in = np.zeros(N)
    limits = (float(offset_px), float(max_bias_px) * k_scale, rms_slack_px)
    chains = _walk(i, j, N, E, (n, s1, s2), bright, rms_in, limits)

    out = _assemble(segments, E, pts, chains)
    out.timings = {**dict(segments.timings or {}), "chain": time.perf_counter() - t0}
    out.stats = {**dict(segments.stats or {}), "chained": len(chains), "chain_joins": N - len(chains)}
    return out


def _gap_support(img, E, t, i, j, c, v, sigma, edge_fraction=EDGE_FRACTION):
    """Step 3 for the pairs (i, j) (P,) with joint lines through c (P, 2) along v (P, 2): the fraction (P,)
    of the gap's stations (1 px apart between the facing ends) that are edge stations."""
    # the gap runs between the facing ends of the two pieces, along the joint line
    proj0 = np.einsum("pk,pk->p", c, v)
    s_i = np.einsum("pek,pk->pe", E[i], v) - proj0[:, None]
    s_j = np.einsum("pek,pk->pe", E[j], v) - proj0[:, None]
    first = s_i.mean(1) < s_j.mean(1)
    lo = np.where(first, s_i.max(1), s_j.max(1))
    hi = np.where(first, s_j.min(1), s_i.min(1))
    m = np.clip(np.ceil(hi - lo).astype(np.int64), 1, GAP_STATIONS)
    # the m stations of each gap, one after the other (pair p's stations k = 0..m_p - 1)
    pair = np.repeat(np.arange(len(m)), m)
    k = np.arange(len(pair)) - np.repeat(np.cumsum(m) - m, m)
    frac = (k + 0.5) / m[pair]
    s = lo[pair] + frac * (hi - lo)[pair]
    px = (c[pair, 0] + s * v[pair, 0]).astype(np.float32)
    py = (c[pair, 1] + s * v[pair, 1]).astype(np.float32)
    nx = (-v[:, 1]).astype(np.float32)[pair]
    ny = v[:, 0].astype(np.float32)[pair]
    resp, aligned = _edge_response(img, px, py, nx, ny, sigma)
    edge = aligned & (resp >= _edge_need(img, E, t, i, j, sigma, edge_fraction)[pair])
    return np.bincount(pair[edge], minlength=len(m)) / m


def _edge_need(img, E, t, i, j, sigma, edge_fraction):
    """The response (P,) a gap station of the pair (i, j) needs to count as an edge: edge_fraction of the
    median of the two pieces' own responses (each the median over PIECE_STATIONS stations inside it), so
    that a faint edge's gap is judged against that edge and not against the photo's strongest."""
    involved = np.unique(np.concatenate([i, j]))
    fr = (np.arange(PIECE_STATIONS) + 0.5) / PIECE_STATIONS
    q = E[involved, 0, None, :] + fr[None, :, None] * (E[involved, 1] - E[involved, 0])[:, None, :]
    tn = t[involved]
    r_in, _ = _edge_response(
        img,
        q[..., 0].astype(np.float32),
        q[..., 1].astype(np.float32),
        np.broadcast_to(-tn[:, 1:2], q.shape[:2]).astype(np.float32),
        np.broadcast_to(tn[:, 0:1], q.shape[:2]).astype(np.float32),
        sigma,
    )
    ref = np.zeros(len(E))
    ref[involved] = np.median(r_in, axis=1)
    return float(edge_fraction) * np.median(np.stack([ref[i], ref[j]], axis=1), axis=1)


def _mutual(i, j, gap, ahead, N):
    """Step 4: the pairs (i, j) where j is i's nearest partner on its side (ahead: j ahead of i along
    their direction) and i is j's nearest on the other side."""
    src = np.concatenate([i, j])
    dst = np.concatenate([j, i])
    side = np.concatenate([ahead, ~ahead]).astype(np.int64)
    g2 = np.concatenate([gap, gap])
    key = src.astype(np.int64) * 2 + side
    order = np.lexsort((g2, key))
    first = np.ones(len(order), dtype=bool)
    first[1:] = key[order][1:] != key[order][:-1]
    best = np.full(2 * N, -1, dtype=np.int64)
    best[key[order][first]] = dst[order][first]
    ai = ahead.astype(np.int64)
    mutual = (best[i * 2 + ai] == j) & (best[j * 2 + (1 - ai)] == i)
    return i[mutual], j[mutual]


def _walk(i, j, N, E, moments, bright, rms_in, limits):
    """Step 5: the chains (lists of segment indices) along the paths of the pairs (i, j). moments: (n, s1,
    s2) of each segment's points; bright: (N, 2) normals towards the brighter side; limits: (offset_px,
    max_bias_px, rms_slack_px or None)."""
    n, s1, s2 = moments
    offset_px, max_bias, rms_slack_px = limits
    root = _components(N, i.astype(np.int32), j.astype(np.int32)) if len(i) else np.arange(N, dtype=np.int32)
    sizes = np.bincount(root, minlength=N)
    chains = [[int(q)] for q in np.flatnonzero((root == np.arange(N)) & (sizes == 1))]
    by_root = np.argsort(root, kind="stable")
    starts = np.r_[0, np.cumsum(sizes)[:-1]]

    def start(q):
        # moments of cloud A (the polarity of the chain's first piece) and cloud B (the other)
        return [q], [n[q], s1[q].copy(), s2[q].copy(), np.float64(0.0), np.zeros(2), np.zeros(3)], bright[q]

    multi = np.flatnonzero(sizes > 1)
    # every path's line at once: its moments summed member by member in index order (bincount adds in
    # order, as a sum over the members' rows does; the counts are integers)
    grp = root[by_root]
    in_multi = sizes[grp] > 1
    m_idx, m_grp = by_root[in_multi], grp[in_multi]
    mn = np.bincount(m_grp, n[m_idx], N)[multi]
    ms1 = np.stack([np.bincount(m_grp, s1[m_idx, k], N)[multi] for k in range(2)], axis=1)
    ms2 = np.stack([np.bincount(m_grp, s2[m_idx, k], N)[multi] for k in range(3)], axis=1)
    _, dirs = _line_from_moments(mn, ms1, ms2)
    for r, dirn in zip(multi, dirs, strict=True):
        mem = by_root[starts[r] : starts[r] + sizes[r]]
        mem = mem[np.argsort(E[mem].mean(axis=1) @ dirn, kind="stable")].tolist()
        cur, acc, ref = start(mem[0])
        # per piece of the chain: its side (-1 cloud A, +1 cloud B; the sign of its bright normal against
        # the first piece's) and the largest RMS so far
        sides, worst = [-1.0], float(rms_in[mem[0]])
        for q in mem[1:]:
            b = 3 if float(bright[q] @ ref) < 0 else 0
            trial = list(acc)
            trial[b], trial[b + 1], trial[b + 2] = acc[b] + n[q], acc[b + 1] + s1[q], acc[b + 2] + s2[q]
            cc, vv, dd, rr = _fit2_one(*trial)
            side = np.array([*sides, 1.0 if b else -1.0])
            off = _class_offsets(E[[*cur, q]], cc[None], vv[None], np.float64(dd), side)
            straight = float(off.max()) <= offset_px and abs(dd) <= max_bias
            if straight and rms_slack_px is not None:
                straight = rr <= max(worst, float(rms_in[q])) + float(rms_slack_px)
            if straight:
                cur.append(q)
                sides.append(float(side[-1]))
                worst = max(worst, float(rms_in[q]))
                acc = trial
            else:
                chains.append(cur)
                cur, acc, ref = start(q)
                sides, worst = [-1.0], float(rms_in[q])
        chains.append(cur)
    return chains


def _assemble(segments, E, pts, chains):
    """The Segments of the chains (lists of segment indices), longest first."""
    pol_in = np.asarray(segments.polarity).reshape(-1)
    nfa_in = np.asarray(segments.log_nfa, dtype=float).reshape(-1)
    rms_in = np.asarray(segments.rms_px, dtype=float).reshape(-1)
    lines_in = np.asarray(segments.lines, dtype=float).reshape(-1, 3)
    M = len(chains)
    ends = np.zeros((M, 2, 2))
    lines = np.zeros((M, 3))
    rms = np.zeros(M)
    pol = np.zeros(M, dtype=np.int8)
    nfa = np.zeros(M)
    # the single pieces all at once (most chains are one piece)
    one = np.array([len(mem) == 1 for mem in chains], dtype=bool)
    q1 = np.flatnonzero(one)
    s1 = np.array([chains[q][0] for q in q1], dtype=np.int64)
    ends[q1] = E[s1]
    if len(lines_in):
        lines[q1] = lines_in[s1]
    if len(rms_in):
        rms[q1] = rms_in[s1]
    pol[q1], nfa[q1] = pol_in[s1], nfa_in[s1]
    points = [pts[mem[0]] if len(mem) == 1 else None for mem in chains]
    qm = np.flatnonzero(~one)
    if len(qm):
        # the members of the longer chains one after the other: the per-piece tests all at once (signs of
        # dot products of unit normals of near-parallel pieces, near +-1) and the largest log_nfa
        flat = np.concatenate([chains[q] for q in qm])
        cnt_m = np.array([len(chains[q]) for q in qm])
        first_m = np.cumsum(cnt_m) - cnt_m
        bright = lines_in[flat, :2] * np.where(pol_in[flat] == 0, 1, pol_in[flat])[:, None]
        b0 = np.repeat(bright[first_m], cnt_m, axis=0)
        in_b_all = bright[:, 0] * b0[:, 0] + bright[:, 1] * b0[:, 1] < 0  # (cloud B: the other polarity)
        nfa[qm] = np.maximum.reduceat(nfa_in[flat], first_m)
    for k, q in enumerate(qm):
        mem = chains[q]
        in_b = in_b_all[first_m[k] : first_m[k] + cnt_m[k]]
        cnt = [len(pts[s]) for s in mem]
        P = np.concatenate([pts[s] for s in mem])
        side = np.repeat(np.where(in_b, 1.0, -1.0), cnt)
        neg = side < 0
        clouds = (P[neg], P[~neg])
        sq = [
            (float((Q[:, 0] ** 2).sum()), float((Q[:, 0] * Q[:, 1]).sum()), float((Q[:, 1] ** 2).sum()))
            for Q in clouds
        ]
        A, B = clouds
        cen, u2, delta, _ = _fit2_one(len(A), A.sum(axis=0), sq[0], len(B), B.sum(axis=0), sq[1])
        # each cloud moved onto the midline: the line through the corners of a chessboard
        P = P - 0.5 * (delta * side)[:, None] * np.array([-u2[1], u2[0]])
        e = P - cen
        dx, dy = float(u2[0]), float(u2[1])
        # positive along the dominant image axis, as segments.py orders its endpoints
        if (dy < 0) if abs(dy) >= abs(dx) else (dx < 0):
            dx, dy = -dx, -dy
        u = np.array([dx, dy])
        sv = e @ u
        se = (E[mem].reshape(-1, 2) - cen) @ u
        ends[q] = [cen + se.min() * u, cen + se.max() * u]
        na, nb = -dy, dx
        lines[q] = [na, nb, -(na * cen[0] + nb * cen[1])]
        rv = e @ np.array([na, nb])
        rms[q] = math.sqrt(float(rv @ rv) / max(len(rv) - 2, 1))
        points[q] = P[np.argsort(sv, kind="stable")]
    if len(qm):
        # the pieces' polarity relative to their chain's normal: one value, or 0 when it flips
        nrm = np.repeat(lines[qm, :2], cnt_m, axis=0)
        own = (lines_in[flat, 0] * nrm[:, 0] + lines_in[flat, 1] * nrm[:, 1]) * pol_in[flat]
        n_pos = np.add.reduceat((own > 0).astype(np.int64), first_m)
        n_neg = np.add.reduceat((own < 0).astype(np.int64), first_m)
        pol[qm] = np.where(n_pos == cnt_m, 1, np.where(n_neg == cnt_m, -1, 0))
    length = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1)
    order = np.argsort(-length, kind="stable")
    return Segments(
        endpoints=ends[order],
        points=[points[q] for q in order],
        log_nfa=nfa[order],
        polarity=pol[order],
        lines=lines[order],
        rms_px=rms[order],
        scale=segments.scale,
        image_size=segments.image_size,
    )
