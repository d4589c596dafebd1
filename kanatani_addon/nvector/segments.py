# SPDX-License-Identifier: GPL-3.0-or-later
"""Straight line segments in a photo, with sub-pixel edge points (the automatic mode's first step).

This is a line segment detector in the spirit of LSD (Grompone von Gioi, Jakubowicz, Morel and Randall,
"LSD: a Line Segment Detector", IPOL 2012): line-support regions of pixels whose gradient directions agree,
approximated by rectangles and kept only when they are meaningful in the a-contrario sense (the expected
number of such rectangles in a noise image, the NFA, is at most ``10 ** -log_eps``). Every step is
vectorised numpy; where LSD is sequential (region growing from seeds) this module uses an equivalent that
runs on whole arrays. Method (one call of :func:`detect_segments`):

1. **Work image.** Photos larger than ``max_work_pixels`` are reduced by an integer factor k (k x k block
   means: exact anti-aliasing, and a work pixel's centre maps to full-resolution pixels by x_full =
   k x_work in the project's pixel convention). A Gaussian of ``smooth_sigma`` work pixels follows, the
   role of LSD's 0.8 scaling: it removes the staircase of pixel-aligned edges.
2. **Gradient** by LSD's 2 x 2 differences, located at pixel corners. Pixels whose gradient is below
   ``quant / sin(tau)`` (LSD's bound on the direction error from grey-level quantisation; tau =
   ``angle_tol_deg``) have no reliable direction and take no part.
3. **Line-support regions.** LSD grows a region from a seed while neighbours stay within tau of the
   region's direction. Here the gradient direction (0..2 pi: the polarity is kept) is quantised into bins of
   2 rho (rho = ``region_tol_deg``), in ``n_grids`` grids offset by 2 rho / n_grids, so that an edge whose
   directions stay within +-rho (1 - 1 / n_grids) of its own is wholly inside one bin of some grid. The
   8-connected components of each bin, in each grid, are the candidate regions (union-find by vectorised
   hooking and pointer jumping; the bins of width 2 rho / n_grids first, from their horizontal runs, then
   their unions).
4. **Rectangles** (LSD Sect. 2.4): centre and axis from the gradient-magnitude-weighted inertia of the
   region; length and width from the extreme projections of its pixels.
5. **Validation** (LSD Sect. 2.5): every rectangle is sampled on a 1-pixel grid in its own frame; a sample
   is aligned when its pixel's gradient lies within tau of the rectangle's normal, probability p = tau / pi
   under the noise model. With n samples of which k are aligned, NFA = (W H)^(5/2) * 2 * B(n, k, p), B the
   binomial tail (the factor 2: both p and p / 2 are tried, LSD's precision refinement). log_nfa = -log10
   NFA.
6. **One region per pixel.** A pixel lies in one candidate of every grid; it goes to the most meaningful
   one (by the first-pass NFA, which counts only the region's own pixels as aligned: a lower bound).
   Candidates that keep less than ``KEEP_FRACTION`` of their pixels are dropped, the rest are measured
   again (steps 4 and 5, the exact NFA now) on the pixels they keep.
7. **Sub-pixel edge points at full resolution.** Along each rectangle's axis, one profile per pixel row (for
   segments closer to vertical) or column, on the full-resolution image without interpolation, as in the
   fine pass of edges.py: correlated with a Gaussian first derivative, the peak of the polarity-signed
   response within the search window is located with edges.py's Gaussian peak fit. Weak peaks (junctions,
   gaps) are dropped, a Tukey-biweight total-least-squares line is fitted to the rest, and the segment's
   endpoints are the extreme inlier points projected on that line (reaching half a row beyond them).
8. **Collinear pieces** of one edge (split by a junction, a gap or step 6) are joined: same brighter side,
   directions within ``MERGE_ANGLE_DEG``, each one's ends within ``MERGE_OFFSET_PX`` of the other's line,
   a gap of at most ``MERGE_GAP_PX`` + ``MERGE_GAP_FRACTION`` of their lengths, and a joint line fit whose
   RMS residual stays within 1.5 times the worse of the two (+ 0.05 px).

Pixel convention: the origin is the top-left corner, x right, y down, the centre of pixel (row i, column j)
is at (j + 0.5, i + 0.5). Pure numpy.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, fields

import numpy as np

from .edges import _kernel, _peak_offset
from .errors import CalibrationError

__all__ = ["Segments", "detect_segments"]

# Default limits; see detect_segments.
MAX_WORK_PIXELS = 1_600_000
ANGLE_TOL_DEG = 22.5
N_GRIDS = 3
SMOOTH_SIGMA = 0.6
# Gradient threshold quant / sin(tau): LSD's q = 2 grey levels would drop edges of 0.04 contrast after
# a mild blur (a 2 x 2 gradient of about 0.02); 1.3 levels keep them and the NFA test still rejects noise
# (tests/nvector/test_segments.py). Chosen on York Urban and the city renders (bench/segments_bench.py).
QUANT = 1.3 / 255.0
# Half-width of the orientation bins that make the regions: wider than tau, so that the directions of a
# noisy edge rarely straddle two bins (tau itself, the NFA's tolerance, stays LSD's 22.5 deg).
REGION_TOL_DEG = 36.0
FINE_SIGMA_PX = 1.0
MAX_POINTS = 512
# Least robust scale of the edge-point residuals, pixels: on clean images the peak fit's own pixel-phase
# error (a few hundredths) would otherwise make the inlier band reject sound points; points bent by a
# corner or a junction (0.2 px and more) still fall outside 3.5 times this.
SCALE_FLOOR_PX = 0.05
_LN10 = math.log(10.0)


@dataclass
class Segments:
    """Line segments found in an image, N of them, most meaningful first.

    Attributes:
        endpoints: (N, 2, 2) float64: endpoints[i, 0] and endpoints[i, 1], (x, y) pixels of the full image,
            ordered so that the direction endpoints[i, 1] - endpoints[i, 0] has a positive component along
            its dominant image axis (x for segments closer to horizontal, y for the others).
        points: N arrays (M_i, 2) float64: the sub-pixel edge points of segment i (inliers of its line fit),
            pixels of the full image, ordered from endpoints[i, 0] to endpoints[i, 1].
        log_nfa: (N,) float64: -log10(NFA) of the segment's rectangle (larger = more meaningful; >= -log_eps).
        polarity: (N,) int8: +1 when the image is brighter on the side of the normal (-dy, dx) of the
            direction (dx, dy) = endpoints[i, 1] - endpoints[i, 0], -1 when darker.
        lines: (N, 3) float64: the fitted line a x + b y + c = 0 of each segment, a^2 + b^2 = 1, (a, b) the
            normal (-dy, dx) above.
        rms_px: (N,) float64: RMS perpendicular distance of the inlier points from the line, pixels.
        scale: the reduction factor k of the work image (1: detection at full resolution).
        image_size: (W, H) of the full image, pixels.
        timings: seconds spent per stage.
        stats: how many regions each stage kept: "candidates" (components of every grid big enough to
            pass), "regions" (after one region per pixel), "validated" (NFA test), "refined" (enough edge
            points at full resolution), "merged" (after joining collinear pieces).
    """

    endpoints: np.ndarray
    points: list
    log_nfa: np.ndarray
    polarity: np.ndarray
    lines: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    rms_px: np.ndarray = field(default_factory=lambda: np.zeros(0))
    scale: int = 1
    image_size: tuple = (0, 0)
    timings: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.endpoints)

    @property
    def lengths(self) -> np.ndarray:
        """(N,) segment lengths, pixels."""
        return np.linalg.norm(self.endpoints[:, 1] - self.endpoints[:, 0], axis=1)


# Step 6: a candidate survives when it keeps this fraction of its pixels, and when its first-pass NFA
# (a lower bound on the meaningfulness) is within this many decades of the threshold.
KEEP_FRACTION = 0.3
FIRST_PASS_SLACK = 3.0
MERGE_ANGLE_DEG = 2.0
MERGE_OFFSET_PX = 1.0
MERGE_GAP_PX = 3.0
MERGE_GAP_FRACTION = 0.25


# --------------------------------------------------------------------------------------------- utilities


def _lgamma(x: np.ndarray) -> np.ndarray:
    """log Gamma(x) for x >= 1 (float64 array): Stirling's series after shifting the argument by 8."""
    x = np.asarray(x, dtype=np.float64)
    z = x + 8.0
    shift = np.log(x * (x + 1) * (x + 2) * (x + 3) * (x + 4) * (x + 5) * (x + 6) * (x + 7))
    zi = 1.0 / z
    zi2 = zi * zi
    series = zi * (1.0 / 12.0 - zi2 * (1.0 / 360.0 - zi2 * (1.0 / 1260.0 - zi2 / 1680.0)))
    return (z - 0.5) * np.log(z) - z + 0.5 * math.log(2.0 * math.pi) + series - shift


def _log10_binomial_tail(n: np.ndarray, k: np.ndarray, p: float) -> np.ndarray:
    """log10 of P[X >= k] for X ~ Binomial(n, p), elementwise; an upper bound within log10(1 / (1 - r)).

    The first term T_k = C(n, k) p^k (1 - p)^(n - k) and the ratio r = T_{k+1} / T_k = (n - k) p /
    ((k + 1)(1 - p)), which only falls with k, bound the tail: T_k <= tail <= T_k / (1 - r) (LSD bounds it
    the same way). Where k <= n p the tail is taken as 1 (log 0): such rectangles are never meaningful.
    """
    n = np.asarray(n, dtype=np.float64)
    k = np.asarray(k, dtype=np.float64)
    out = np.zeros(np.broadcast(n, k).shape)
    k = np.minimum(k, n)
    sel = (k > n * p) & (n > 0)
    if not np.any(sel):
        return out
    nn, kk = n[sel], k[sel]
    log_term = (
        _lgamma(nn + 1.0)
        - _lgamma(kk + 1.0)
        - _lgamma(nn - kk + 1.0)
        + kk * math.log(p)
        + (nn - kk) * math.log1p(-p)
    )
    r = (nn - kk) * p / ((kk + 1.0) * (1.0 - p))
    log_tail = log_term - np.log1p(-np.minimum(r, 1.0 - 1e-12))
    out[sel] = np.minimum(log_tail / _LN10, 0.0)
    return out


def _smooth(img: np.ndarray, sigma: float) -> np.ndarray:
    """Separable Gaussian blur (edge-replicated borders), float32."""
    if sigma <= 0:
        return img
    r = max(1, int(math.ceil(3.0 * sigma)))
    t = np.arange(-r, r + 1, dtype=np.float64)
    k = np.exp(-0.5 * (t / sigma) ** 2)
    k = (k / k.sum()).astype(np.float32)
    h, w = img.shape
    # (each tap's product into one reused buffer: the same sums without a new image per tap)
    pad = np.pad(img, ((r, r), (0, 0)), mode="edge")
    out = k[0] * pad[0:h]
    tmp = np.empty_like(out)
    for i in range(1, 2 * r + 1):
        out += np.multiply(k[i], pad[i : i + h], out=tmp)
    pad = np.pad(out, ((0, 0), (r, r)), mode="edge")
    out = k[0] * pad[:, 0:w]
    for i in range(1, 2 * r + 1):
        out += np.multiply(k[i], pad[:, i : i + w], out=tmp)
    return out


def _reduce(gray: np.ndarray, k: int) -> np.ndarray:
    """k x k block means (the last rows / columns that do not fill a block are dropped)."""
    if k == 1:
        return gray
    h, w = gray.shape
    hk, wk = h // k, w // k
    blocks = gray[: hk * k, : wk * k].reshape(hk, k, wk, k)
    return blocks.mean(axis=(1, 3), dtype=np.float32)


def _components(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Connected components of the graph with nodes 0..n-1 and edges (a[i], b[i]): root label per node.

    Vectorised union-find: every round hooks the larger root of each unsatisfied edge onto the smaller one
    (so no cycle can form), and edges whose ends share a root stay satisfied and are dropped. The root of
    a component is its smallest node, whatever the order of the hooks. Before a round every node points
    at its root; the hooks make chains among the roots only, so those few are settled first (pointer
    jumping on them), and then every node reaches its root in one step (no passes over all nodes until
    nothing moves). An edge is carried by its two ends' roots only: the root of a root after a round is
    the root of the edge's ends, so the ends themselves are not kept.
    """
    parent = np.arange(n, dtype=np.int32)
    ra, rb = a, b
    hooked = np.zeros(n, dtype=bool)
    first = True
    while len(ra):
        open_ = ra != rb
        if not (first and open_.all()):  # (the usual first round: no edge is a loop, nothing to drop)
            keep = np.flatnonzero(open_)  # (indices once for both arrays: cheaper than two masks)
            if not len(keep):
                break
            ra, rb = ra[keep], rb[keep]
        first = False
        hi = np.maximum(ra, rb)
        parent[hi] = np.minimum(ra, rb)
        # the roots hooked in this round (each once), settled onto the roots at the ends of their chains
        hooked[:] = False
        hooked[hi] = True
        h = np.flatnonzero(hooked)
        while len(h):
            ph = parent[h]
            pph = parent[ph]
            moved = pph != ph
            parent[h] = pph
            h = h[moved]
        parent = parent[parent]
        ra = parent[ra]
        rb = parent[rb]
    return parent


def _dedup_consecutive(a: np.ndarray, b: np.ndarray):
    """The pairs (a[i], b[i]) without those equal to the pair before them."""
    if len(a) < 2:
        return a, b
    keep = np.empty(len(a), dtype=bool)
    keep[0] = True
    np.not_equal(a[1:], a[:-1], out=keep[1:])
    keep[1:] |= b[1:] != b[:-1]
    keep = np.flatnonzero(keep)
    return a[keep], b[keep]


# ------------------------------------------------------------------------------------------- rectangles


@dataclass
class _Rects:
    """Rectangles of candidate regions (work-image pixels), R of them."""

    cx: np.ndarray  # (R,) centre
    cy: np.ndarray
    dx: np.ndarray  # (R,) unit axis (along the segment)
    dy: np.ndarray
    nx: np.ndarray  # (R,) unit normal, towards the brighter side (the mean gradient)
    ny: np.ndarray
    lmin: np.ndarray  # (R,) extent along the axis from the centre
    lmax: np.ndarray
    wmin: np.ndarray  # (R,) extent across
    wmax: np.ndarray
    size: np.ndarray  # (R,) pixels in the region


_RECT_FIELDS = tuple(f.name for f in fields(_Rects))


def _take_rects(rects: _Rects, idx: np.ndarray) -> _Rects:
    """The rectangles idx (copies)."""
    return _Rects(*(getattr(rects, f)[idx] for f in _RECT_FIELDS))


def _rectangles(label, x, y, mag, gx, gy, count) -> _Rects:
    """LSD's rectangle of every region: label (M,) region of each pixel, x, y (M,) its position, mag its
    gradient magnitude, gx, gy its unit gradient."""
    # The per-pixel terms of each sum are written chunk by chunk into one buffer (the same values as the
    # expressions in the comments; the sums over the whole buffer, in pixel order as before), and the
    # extremes are taken chunk by chunk: small arrays reused instead of fresh memory per term.
    m = len(label)
    chunks = [slice(c0, c0 + _NODE_CHUNK) for c0 in range(0, m, _NODE_CHUNK)]
    a = mag.astype(np.float64)  # w
    sw = np.bincount(label, a, count)
    safe = np.maximum(sw, 1e-30)
    np.multiply(a, x, out=a)
    cx = np.bincount(label, a, count) / safe  # w x
    for c in chunks:
        np.multiply(mag[c], y[c], out=a[c], dtype=np.float64)
    cy = np.bincount(label, a, count) / safe  # w y

    def deltas(c):
        lab = label[c]
        return mag[c].astype(np.float64), x[c] - cx[lab], y[c] - cy[lab], lab

    for c in chunks:
        w, ddx, _, _ = deltas(c)
        np.multiply(np.multiply(w, ddx, out=w), ddx, out=a[c])
    sxx = np.bincount(label, a, count)  # (w ddx) ddx
    for c in chunks:
        w, ddx, ddy, _ = deltas(c)
        np.multiply(np.multiply(w, ddx, out=w), ddy, out=a[c])
    sxy = np.bincount(label, a, count)  # (w ddx) ddy
    for c in chunks:
        w, _, ddy, _ = deltas(c)
        np.multiply(np.multiply(w, ddy, out=w), ddy, out=a[c])
    syy = np.bincount(label, a, count)  # (w ddy) ddy
    del a
    # Axis of largest inertia: angle 0.5 atan2(2 sxy, sxx - syy).
    theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    dxv, dyv = np.cos(theta), np.sin(theta)
    # Normal towards the mean gradient (the brighter side).
    mgx = np.bincount(label, gx, count)
    mgy = np.bincount(label, gy, count)
    nx, ny = -dyv, dxv
    flip = nx * mgx + ny * mgy < 0
    nx = np.where(flip, -nx, nx)
    ny = np.where(flip, -ny, ny)
    sizes = np.bincount(label, minlength=count)
    # Extremes per region by unbuffered ufunc.at (fast in numpy >= 1.25; a sort by label costs far more)
    # of the projections on the axis s = ddx dxv + ddy dyv and across it t = ddx nx + ddy ny.
    lmin = np.full(count, np.inf)
    lmax = np.full(count, -np.inf)
    wmin = np.full(count, np.inf)
    wmax = np.full(count, -np.inf)
    for c in chunks:
        _, ddx, ddy, lab = deltas(c)
        s = ddx * dxv[lab] + ddy * dyv[lab]
        np.minimum.at(lmin, lab, s)
        np.maximum.at(lmax, lab, s)
        t = ddx * nx[lab] + ddy * ny[lab]
        np.minimum.at(wmin, lab, t)
        np.maximum.at(wmax, lab, t)
    empty = sizes == 0
    for arr in (lmin, lmax, wmin, wmax):
        arr[empty] = 0.0
    return _Rects(cx, cy, dxv, dyv, nx, ny, lmin, lmax, wmin, wmax, sizes)


_NODE_CHUNK = 32768


def _region_log_nfa(rects: _Rects, label, ugx, ugy, tau: float, log_tests: float, count: int):
    """-log10 NFA of every rectangle with only its region's pixels counted as aligned (a lower bound)."""
    ns = np.floor(rects.lmax - rects.lmin) + 1.0
    nt = np.floor(rects.wmax - rects.wmin) + 1.0
    # counts (integers: exact summed chunk by chunk; small arrays reused from chunk to chunk)
    k1 = np.zeros(count)
    k2 = np.zeros(count)
    c1, c2 = math.cos(tau), math.cos(0.5 * tau)
    for c0 in range(0, len(label), _NODE_CHUNK):
        lab = label[c0 : c0 + _NODE_CHUNK]
        cosang = ugx[c0 : c0 + _NODE_CHUNK] * rects.nx[lab] + ugy[c0 : c0 + _NODE_CHUNK] * rects.ny[lab]
        k1 += np.bincount(lab, cosang >= c1, count)
        k2 += np.bincount(lab, cosang >= c2, count)
    p = tau / math.pi
    b1 = _log10_binomial_tail(ns * nt, k1, p)
    b2 = _log10_binomial_tail(ns * nt, k2, 0.5 * p)
    return -(log_tests + np.minimum(b1, b2))


_NFA_CHUNK = 32768


def _rect_counts(rects: _Rects, todo, ns, nt, gxu, gyu, valid, tau: float):
    """_rect_log_nfa's counts for the rectangles todo: samples inside the grid n, aligned within tau k1 and
    within tau / 2 k2 (each (len(todo),) float64)."""
    h, w = valid.shape
    # Sample (si, ti) of rectangle r sits at cx + s dx + t nx (and y alike), s = lmin + si, t = wmin + ti:
    # the part cx + s dx is computed once per row si of the rectangle, then t nx added per sample (the
    # same operations in the same order as per sample, so the same positions).
    nsu = ns[todo]
    pos = np.repeat(np.arange(len(todo)), nsu)  # the rectangle of each row, as an index into todo
    rect_of_row = todo[pos]
    row_start = np.cumsum(nsu) - nsu
    si = np.arange(len(rect_of_row)) - np.repeat(row_start, nsu)
    s = rects.lmin[rect_of_row] + si
    ax = rects.cx[rect_of_row] + s * rects.dx[rect_of_row]
    ay = rects.cy[rect_of_row] + s * rects.dy[rect_of_row]
    width = nt[rect_of_row]
    row_of = np.repeat(np.arange(len(rect_of_row)), width)
    ti = np.arange(len(row_of)) - np.repeat(np.cumsum(width) - width, width)
    t = rects.wmin[rect_of_row][row_of] + ti
    nx = rects.nx[rect_of_row][row_of]
    ny = rects.ny[rect_of_row][row_of]
    px = ax[row_of] + t * nx
    py = ay[row_of] + t * ny
    # nearest gradient pixel; inside the grid when 0 <= col <= w - 1 and 0 <= row <= h - 1 (integers)
    col = np.rint(px - 1.0)
    row = np.rint(py - 1.0)
    inside = np.abs(col - 0.5 * (w - 1)) <= 0.5 * (w - 1)
    inside &= np.abs(row - 0.5 * (h - 1)) <= 0.5 * (h - 1)
    flat = np.where(inside, row * w + col, 0.0).astype(np.intp)
    cosang = gxu.ravel()[flat] * nx + gyu.ravel()[flat] * ny
    c1, c2 = math.cos(tau), math.cos(0.5 * tau)
    if c1 > 0.0:
        # a pixel without a reliable direction has a zero unit gradient (cosang 0: never aligned), and
        # samples outside read pixel 0, on the grid's border, never valid
        a1, a2 = cosang >= c1, cosang >= c2
    else:
        ok = inside & valid.ravel()[flat]
        a1, a2 = ok & (cosang >= c1), ok & (cosang >= c2)
    # counts per row, then per rectangle (integers: exact in any order)
    n_rows = len(rect_of_row)
    n = np.bincount(pos, np.bincount(row_of, inside, n_rows), len(todo))
    k1 = np.bincount(pos, np.bincount(row_of, a1, n_rows), len(todo))
    k2 = np.bincount(pos, np.bincount(row_of, a2, n_rows), len(todo))
    return n, k1, k2


def _rect_log_nfa(rects: _Rects, gxu, gyu, valid, tau: float, log_tests: float, max_samples: int):
    """-log10 NFA of every rectangle (LSD Sect. 2.5), sampled on a 1-pixel grid in its own frame.

    gxu, gyu: (h, w) unit gradient of the gradient grid (gradient pixel (i, j) sits at x = j + 1, y = i + 1),
    0 where not valid; valid: (h, w) bool, pixels with a reliable direction. Returns log_nfa (R,).
    """
    ns = np.floor(rects.lmax - rects.lmin).astype(np.int64) + 1
    nt = np.floor(rects.wmax - rects.wmin).astype(np.int64) + 1
    total = ns * nt
    out = np.full(len(ns), -np.inf)
    todo = np.flatnonzero((rects.size > 0) & (total <= max_samples))
    if len(todo) == 0:
        return out
    # The rectangles in chunks of about _NFA_CHUNK samples: the counts of a rectangle do not depend on
    # the others, and small arrays are reused from chunk to chunk (fresh memory, page by page, costs more
    # than the arithmetic on some systems).
    n = np.zeros(len(todo))
    k1 = np.zeros(len(todo))
    k2 = np.zeros(len(todo))
    ends = np.cumsum(total[todo])
    first = 0
    while first < len(todo):
        start = ends[first] - total[todo[first]]
        last = max(first + 1, int(np.searchsorted(ends, start + _NFA_CHUNK, "right")))
        sl = slice(first, last)
        n[sl], k1[sl], k2[sl] = _rect_counts(rects, todo[sl], ns, nt, gxu, gyu, valid, tau)
        first = last
    p = tau / math.pi
    b1 = _log10_binomial_tail(n, k1, p)
    b2 = _log10_binomial_tail(n, k2, 0.5 * p)
    out[todo] = -(log_tests + np.minimum(b1, b2))
    return out


# ---------------------------------------------------------------------------------------- fine pass


_PROFILE_CHUNK = 8192


def _fine_pass(img, cx, cy, dx, dy, lo, hi, sign, half_window, sigma, max_points):
    """Sub-pixel edge points along near-vertical lines of `img` (one profile per pixel row).

    Line i passes (cx, cy) with unit direction (dx, dy), |dy| >= |dx|, and runs over y in [lo, hi]. sign:
    (S,) +1 where the image rises with x across the edge, -1 where it falls. Returns (owner (P,), x (P,),
    y (P,), strength (P,)) of the found peaks (owner = index of the line).
    """
    h, w = img.shape
    kern = _kernel(sigma, 1, 1.0)
    kr = (len(kern) - 1) // 2
    y0 = np.maximum(np.floor(lo - 0.5), 0).astype(np.int64)
    y1 = np.minimum(np.floor(hi - 0.5), h - 1).astype(np.int64)
    nrows = np.maximum(y1 - y0 + 1, 0)
    stride = np.maximum(1, np.ceil(nrows / max_points)).astype(np.int64)
    counts = np.where(nrows > 0, (nrows + stride - 1) // stride, 0)
    owner = np.repeat(np.arange(len(cx)), counts)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    step = np.arange(int(counts.sum())) - starts[owner]
    rows = y0[owner] + step * stride[owner]
    yc = rows + 0.5
    xline = cx[owner] + (yc - cy[owner]) * (dx[owner] / dy[owner])
    hw = half_window
    base = np.floor(xline).astype(np.int64)  # column whose centre is nearest x - 0.5 .. x + 0.5
    n_cols = 2 * (hw + kr) + 1
    first = base - (hw + kr)
    inside = (first >= 0) & (first + (n_cols - 1) < w)
    sgn = sign[owner].astype(np.float32)
    windows = np.lib.stride_tricks.sliding_window_view(img, n_cols, axis=1) if w >= n_cols else None
    # in chunks of profiles (the same values; small arrays reused from chunk to chunk)
    x_parts, peak_parts, ok_parts = [], [], []
    for c0 in range(0, max(len(rows), 1), _PROFILE_CHUNK):
        c = slice(c0, c0 + _PROFILE_CHUNK)
        if windows is not None:
            # the profiles as windows of the rows: the same values where inside (the others are dropped)
            prof = windows[rows[c], np.clip(first[c], 0, w - n_cols)]
        else:
            cols = np.clip(first[c, None] + np.arange(n_cols)[None, :], 0, w - 1)
            prof = img[rows[c, None], cols]
        win = np.lib.stride_tricks.sliding_window_view(prof, len(kern), axis=1)
        resp = (win @ kern) * sgn[c, None]  # (chunk, 2 hw + 1)
        idx = np.argmax(resp, axis=1)
        ar = np.arange(len(idx))
        peak = resp[ar, idx]
        interior = (idx > 0) & (idx < resp.shape[1] - 1)
        left = resp[ar, np.maximum(idx - 1, 0)]
        right = resp[ar, np.minimum(idx + 1, resp.shape[1] - 1)]
        off = _peak_offset(left, peak, right)
        x_parts.append(base[c] + (idx - hw) + 0.5 + off)
        peak_parts.append(peak)
        ok_parts.append(interior & (peak > 0))
    x = np.concatenate(x_parts)
    peak = np.concatenate(peak_parts)
    good = inside & np.concatenate(ok_parts)
    return owner[good], x[good], yc[good], peak[good]


def _group_median(group: np.ndarray, values: np.ndarray, count: int) -> np.ndarray:
    """Lower median of values per group (count groups); 0 for empty groups."""
    # The values sorted by (group, value), as np.lexsort((values, group)) orders them, in two passes that
    # cost less: any sort of the values (equal values are interchangeable here: only the median's value is
    # read), then a stable sort by group, a radix sort when the group numbers fit 16 bits.
    by_value = np.argsort(values)
    g = group[by_value]
    if count <= np.iinfo(np.int16).max:
        g = g.astype(np.int16)
    return _lower_middles(values[by_value][np.argsort(g, kind="stable")], group, count)


def _lower_middles(ordered: np.ndarray, group: np.ndarray, count: int) -> np.ndarray:
    """The lower middle value of each group's run in ordered (the values sorted by (group, value)), float64
    (count,); 0 for empty groups."""
    sizes = np.bincount(group, minlength=count)
    starts = np.cumsum(sizes) - sizes
    mid = starts + np.maximum(sizes - 1, 0) // 2
    out = np.zeros(count)
    ne = sizes > 0
    out[ne] = ordered[mid[ne]]
    return out


def _group_median_positive32(group: np.ndarray, values: np.ndarray, count: int) -> np.ndarray:
    """_group_median of positive float32 values (float64 out), by one sort of integer keys.

    The bits of a positive float32, read as an integer, order the values as the floats do, so
    group * 2^32 + bits sorts by (group, value): the values come out in the order of _group_median's.
    """
    key = np.sort((group.astype(np.int64) << 32) | values.view(np.int32).astype(np.int64))
    return _lower_middles((key & 0xFFFFFFFF).astype(np.int32).view(np.float32), group, count)


def _group_median_nonneg(group: np.ndarray, values: np.ndarray, count: int) -> np.ndarray:
    """_group_median of values >= 0 (float64, as np.abs gives them: no -0, no NaN), by one sort of
    integer keys instead of two sorts.

    The bits of a float64 >= 0, read as an integer, order the values as the floats do. The key
    group * 2^32 + (the value's top 32 bits) sorts by group and then by value, except among values that
    share their top 32 bits (within a millionth of each other). Where the median's key is unique in its
    group, its value is that of the one point with that key; a group whose median key is shared takes
    its median from _group_median (rare).
    """
    sizes = np.bincount(group, minlength=count)
    out = np.zeros(count)
    ne = np.flatnonzero(sizes)
    if len(ne) == 0:
        return out
    bits = values.view(np.int64)
    key = (group.astype(np.int64) << 32) | (bits >> 31)
    ks = np.sort(key)
    starts = np.cumsum(sizes) - sizes
    mid = starts + (sizes - 1) // 2
    mid_key = np.zeros(count, dtype=np.int64)
    mid_key[ne] = ks[mid[ne]]
    hits = np.flatnonzero(key == mid_key[group])
    n_hits = np.bincount(group[hits], minlength=count)
    unique = n_hits == 1
    out[group[hits[unique[group[hits]]]]] = values[hits[unique[group[hits]]]]
    tie = (sizes > 0) & ~unique
    if tie.any():
        sub = np.flatnonzero(tie[group])
        out[tie] = _group_median(group[sub], values[sub], count)[tie]
    return out


def _fit_lines(owner, x, y, weights, count):
    """Weighted total-least-squares line per group: centre (S, 2), unit direction (S, 2)."""
    sw = np.maximum(np.bincount(owner, weights, count), 1e-30)
    mx = np.bincount(owner, weights * x, count) / sw
    my = np.bincount(owner, weights * y, count) / sw
    ex = x - mx[owner]
    ey = y - my[owner]
    sxx = np.bincount(owner, weights * ex * ex, count)
    sxy = np.bincount(owner, weights * ex * ey, count)
    syy = np.bincount(owner, weights * ey * ey, count)
    theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    return mx, my, np.cos(theta), np.sin(theta)


# -------------------------------------------------------------------------------------------- the detector


def _validate(gray) -> np.ndarray:
    arr = np.asarray(gray)
    if arr.ndim != 2:
        raise CalibrationError(
            f"The image array has shape {arr.shape}; give a 2-D (H, W) grey image to detect lines in."
        )
    if (
        not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer))
        or arr.dtype == bool
    ):
        raise CalibrationError(
            f"The image has pixel type {arr.dtype}; give a float grey image with values in 0..1."
        )
    if arr.shape[0] < 16 or arr.shape[1] < 16:
        raise CalibrationError(
            f"The image is only {arr.shape[1]} x {arr.shape[0]} pixels; give an image of at least 16 x 16 "
            "pixels to detect lines in."
        )
    img = np.ascontiguousarray(arr, dtype=np.float32)
    if np.issubdtype(arr.dtype, np.integer):
        # 8- or 16-bit grey levels: to 0..1, the scale of the gradient threshold.
        img = img * np.float32(1.0 / np.iinfo(arr.dtype).max)
    if not np.all(np.isfinite(img)):
        raise CalibrationError(
            "The image contains NaN or infinite pixel values; give an image with finite grey levels in 0..1."
        )
    if float(img.max()) - float(img.min()) < 1e-6:
        raise CalibrationError("The image is flat (one grey level everywhere); it has no edges to detect.")
    return img


def detect_segments(
    gray: np.ndarray,
    *,
    min_length_px: float | None = None,
    max_work_pixels: int = MAX_WORK_PIXELS,
    angle_tol_deg: float = ANGLE_TOL_DEG,
    log_eps: float = 0.0,
    n_grids: int = N_GRIDS,
    region_tol_deg: float = REGION_TOL_DEG,
    smooth_sigma: float = SMOOTH_SIGMA,
    quant: float = QUANT,
    fine_sigma_px: float = FINE_SIGMA_PX,
    max_points: int = MAX_POINTS,
    merge: bool = True,
) -> Segments:
    """Find the straight line segments of a grey image (see the module docstring for the method).

    Args:
        gray: (H, W) float32 grey image, values in 0..1, row 0 at the top (other float types are converted,
            integer images are scaled by their type's maximum).
        min_length_px: shortest segment returned (full-resolution pixels); None keeps every segment the
            false-alarm test accepts.
        max_work_pixels: larger images are reduced by an integer factor for detection (the edge points are
            still measured at full resolution).
        angle_tol_deg: LSD's angle tolerance tau (p = tau / 180 deg).
        log_eps: segments need NFA <= 10 ** -log_eps, i.e. log_nfa >= log_eps (0: at most one false
            detection per image of noise, on average).
        n_grids: offset orientation quantisations of the region step.
        region_tol_deg: half-width of the orientation bins of the region step (bins of 2 region_tol_deg).
        smooth_sigma: Gaussian blur of the work image, work pixels.
        quant: gradient threshold quant / sin(tau), in grey levels 0..1 (LSD's q; see QUANT).
        fine_sigma_px: scale of the full-resolution edge filter, pixels.
        max_points: most edge points per segment (longer segments use every n-th row or column).
        merge: join collinear pieces of one edge (step 8 of the module docstring).
    Returns:
        Segments, most meaningful first.
    Raises:
        CalibrationError: for an array that is not 2-D, smaller than 16 x 16, not finite, or flat.
    """
    t_start = time.perf_counter()
    timings = {}
    img = _validate(gray)
    H, W = img.shape
    tau = math.radians(angle_tol_deg)

    # ---- 1. work image
    k = max(1, int(math.ceil(math.sqrt(H * W / float(max_work_pixels)))))
    work = _smooth(_reduce(img, k), smooth_sigma)

    # ---- 2. gradient at pixel corners (LSD's 2 x 2 differences)
    gx, gy, mag, valid, gxu, gyu = _gradient(work, quant / math.sin(tau))
    gh, gw = valid.shape
    timings["gradient"] = time.perf_counter() - t_start

    # ---- 3. regions: components of each orientation bin, in n_grids offset quantisations
    # A fully aligned rectangle of n pixels has log10 NFA = log_tests + n log10(p): smaller ones never pass.
    log_tests = 2.5 * math.log10(float(gw) * gh) + math.log10(2.0)
    min_size = max(4, int(math.floor((log_tests + log_eps) / -math.log10(tau / math.pi))))
    t0 = time.perf_counter()
    regions = _candidate_regions(valid, gx, gy, n_grids, math.radians(region_tol_deg), min_size)
    timings["regions"] = time.perf_counter() - t0
    if regions is None:
        return _empty(W, H, k, timings)
    pix, pr, pc, node_g, node_pix, label, n_cand = regions
    npix = len(pix)

    t0 = time.perf_counter()
    # (per valid pixel first, then per node: the same values, converted once per pixel)
    xs = (pc + 1.0)[node_pix]  # gradient pixel (i, j) sits at the corner x = j + 1, y = i + 1
    ys = (pr + 1.0)[node_pix]
    mg = mag.ravel()[pix][node_pix]
    ugx = gxu.ravel()[pix].astype(np.float64)[node_pix]
    ugy = gyu.ravel()[pix].astype(np.float64)[node_pix]
    max_samples = 40 * int(math.hypot(gw, gh))
    rects = _rectangles(label, xs, ys, mg, ugx, ugy, n_cand)
    # First pass: the rectangle's aligned points counted among the region's own pixels only (the others
    # in the rectangle are few; leaving them out can only understate the meaningfulness).
    lnfa = _region_log_nfa(rects, label, ugx, ugy, tau, log_tests, n_cand)

    # ---- 6. one region per pixel: the most meaningful candidate of its n_grids memberships wins
    won = _winners(node_g, node_pix, lnfa[label], n_grids, npix)
    kept = np.bincount(label, won, n_cand)
    good = (kept >= KEEP_FRACTION * rects.size) & (lnfa >= log_eps - FIRST_PASS_SLACK) & (kept >= min_size)
    if not np.any(good):
        return _empty(W, H, k, timings)
    # The regions, in the order of the candidates. One that keeps all its pixels has the rectangle of
    # the first pass (the same pixels in the same order: the same sums and extremes); only those that
    # lost some are measured again, on the pixels they keep.
    regions = np.flatnonzero(good)
    n2 = len(regions)
    part = np.flatnonzero(good & (kept != rects.size))
    rects = _take_rects(rects, regions)
    if len(part):
        relabel = np.full(n_cand, -1, dtype=np.int64)
        relabel[part] = np.arange(len(part))
        sel = np.flatnonzero(won & (relabel[label] >= 0))
        again = _rectangles(relabel[label[sel]], xs[sel], ys[sel], mg[sel], ugx[sel], ugy[sel], len(part))
        at = np.searchsorted(regions, part)
        for f in _RECT_FIELDS:
            getattr(rects, f)[at] = getattr(again, f)
    lnfa = _rect_log_nfa(rects, gxu, gyu, valid, tau, log_tests, max_samples)
    ok = lnfa >= log_eps
    timings["validation"] = time.perf_counter() - t0
    stats = {"candidates": n_cand, "regions": n2, "validated": int(np.count_nonzero(ok))}

    # ---- 7. full-resolution edge points
    t0 = time.perf_counter()
    idx = np.flatnonzero(ok)
    seg = _refine(img, rects, idx, k, fine_sigma_px, max_points)
    timings["refine"] = time.perf_counter() - t0
    if seg is None:
        return _empty(W, H, k, timings)
    keep_idx, endpoints, points, polarity, lines, rms = seg
    stats["refined"] = len(keep_idx)
    log_nfa = lnfa[idx][keep_idx]
    if merge:
        t0 = time.perf_counter()
        endpoints, points, polarity, lines, rms, log_nfa = _merge_collinear(
            endpoints, points, polarity, lines, rms, log_nfa
        )
        timings["merge"] = time.perf_counter() - t0
    stats["merged"] = len(log_nfa)
    lengths = np.linalg.norm(endpoints[:, 1] - endpoints[:, 0], axis=1)
    final = np.ones(len(log_nfa), dtype=bool)
    if min_length_px is not None:
        final &= lengths >= float(min_length_px)
    order = np.flatnonzero(final)[np.argsort(-log_nfa[final], kind="stable")]
    timings["total"] = time.perf_counter() - t_start
    return Segments(
        endpoints=endpoints[order],
        points=[points[i] for i in order],
        log_nfa=log_nfa[order],
        polarity=polarity[order],
        lines=lines[order],
        rms_px=rms[order],
        scale=k,
        image_size=(W, H),
        timings=timings,
        stats=stats,
    )


def _winners(node_g, node_pix, node_score, n_grids: int, npix: int) -> np.ndarray:
    """Step 6: per node (its grid node_g, grid by grid as _candidate_regions gives them, and its pixel
    node_pix) whether it is its pixel's most meaningful membership (the first grid of the largest score, as
    np.argmax over the grids; none where all are -inf)."""
    # The grids in order, each on its own nodes only (no (n_grids, P) table of scores: fresh memory costs
    # a page fault per 4 KB on some systems): a node beats the best of the grids before it when its score
    # is larger, as in a running argmax over the grids (pixels without a node in a grid score -inf there,
    # never larger).
    bounds = np.searchsorted(node_g, np.arange(n_grids + 1, dtype=node_g.dtype))
    best = np.full(npix, -np.inf)
    best_grid = np.zeros(npix, dtype=np.int8)
    for g in range(n_grids):
        p = node_pix[bounds[g] : bounds[g + 1]]
        cur = best[p]
        sc = node_score[bounds[g] : bounds[g + 1]]
        best_grid[p[sc > cur]] = g
        best[p] = np.maximum(cur, sc)
    return (best_grid[node_pix] == node_g) & np.isfinite(best[node_pix])


def _gradient(work: np.ndarray, threshold: float):
    """LSD's 2 x 2 gradient of the (h, w) work image at the (h - 1, w - 1) inner pixel corners.

    Returns gx, gy, magnitude, valid (magnitude above threshold, border excluded), unit gx, unit gy
    (0 where not valid); float32 arrays.
    """
    a = work[:-1, :-1]
    b = work[:-1, 1:]
    c = work[1:, :-1]
    d = work[1:, 1:]
    # 0.5 ((b - a) + (d - c)) and 0.5 ((c - a) + (d - b)), and gx^2 + gy^2, in place (no image per term)
    gx = np.subtract(b, a)
    tmp = np.subtract(d, c)
    gx += tmp
    gx *= 0.5
    gy = np.subtract(c, a)
    np.subtract(d, b, out=tmp)
    gy += tmp
    gy *= 0.5
    mag = np.multiply(gx, gx)
    mag += np.multiply(gy, gy, out=tmp)
    np.sqrt(mag, out=mag)
    valid = mag > threshold
    # Directions near the border are biased by the replicated edge of the blur.
    valid[0, :] = valid[-1, :] = valid[:, 0] = valid[:, -1] = False
    with np.errstate(invalid="ignore", divide="ignore"):
        inv = np.where(valid, 1.0 / np.maximum(mag, 1e-12), 0.0).astype(np.float32, copy=False)
    return gx, gy, mag, valid, gx * inv, gy * inv


def _fine_bins_exact(gx: np.ndarray, gy: np.ndarray, n_bins: int, n_grids: int) -> np.ndarray:
    """Fine orientation bin (0..n_bins n_grids - 1, int32) of gradients gx, gy (float32, not both 0): the
    direction atan2(gy, gx) (-pi..pi) in bins of 2 pi / (n_bins n_grids) from -pi."""
    ang = np.arctan2(gy, gx).astype(np.float64)  # -pi..pi
    unit = ang / (2.0 * math.pi) * n_bins
    return np.floor(unit * n_grids).astype(np.int32) % (n_bins * n_grids)


# atan(z) on 0 <= z <= 1 within 1e-5 rad (Abramowitz and Stegun 4.4.49)
_ATAN_COEF = (0.9998660, -0.3302995, 0.1801410, -0.0851330, 0.0208351)
# A direction closer than this to a bin boundary (in bins) takes its bin from np.arctan2 itself.
_BIN_MARGIN = 1e-3
_BIN_CHUNK = 32768


def _fine_bins(gx: np.ndarray, gy: np.ndarray, n_bins: int, n_grids: int) -> np.ndarray:
    """_fine_bins_exact, with np.arctan2 (the slowest step of the regions) only near the bin boundaries.

    Elsewhere the direction comes from a polynomial arctangent (within 1e-5 rad, float32 arithmetic
    adding a few 1e-7): a direction more than _BIN_MARGIN of a bin (2e-4 rad and more) from a boundary is
    in the bin of the exact one, hence of np.arctan2's (within 1 float32 ulp of it, 3e-7 rad at most).
    """
    if len(gx) > _BIN_CHUNK:  # in chunks (the same bins; small arrays reused from chunk to chunk)
        return np.concatenate(
            [
                _fine_bins(gx[c0 : c0 + _BIN_CHUNK], gy[c0 : c0 + _BIN_CHUNK], n_bins, n_grids)
                for c0 in range(0, len(gx), _BIN_CHUNK)
            ]
        )
    n_fine = n_bins * n_grids
    ax, ay = np.abs(gx), np.abs(gy)
    z = np.minimum(ax, ay)
    z /= np.maximum(ax, ay)
    z2 = z * z
    a = np.float32(_ATAN_COEF[-1]) * z2
    for c in _ATAN_COEF[-2:0:-1]:
        a += np.float32(c)
        a *= z2
    a += np.float32(_ATAN_COEF[0])
    a *= z
    # The octant by arithmetic (np.where and masked operations cost more than the rest together):
    # pi / 2 - atan(|x| / |y|) above the diagonal, pi - that left of the y axis, negative below the x
    # axis (the sign of y: at y = -0 and x < 0 the direction is -pi, the bin of +pi).
    steep = (ay > ax).astype(np.float32)
    a *= 1.0 - 2.0 * steep
    a += np.float32(0.5 * math.pi) * steep
    left = (gx < 0).astype(np.float32)
    a *= 1.0 - 2.0 * left
    a += np.float32(math.pi) * left
    np.copysign(a, gy, out=a)
    v = a * np.float32(n_fine / (2.0 * math.pi))  # -n_fine / 2 .. n_fine / 2
    low = np.floor(v)
    frac = v - low
    fbin = low.astype(np.int32)
    fbin += np.int32(n_fine) * (fbin < 0)  # (fbin % n_fine, for fbin in -n_fine .. n_fine - 1)
    near = np.flatnonzero((frac < _BIN_MARGIN) | (frac > 1.0 - _BIN_MARGIN))
    fbin[near] = _fine_bins_exact(gx[near], gy[near], n_bins, n_grids)
    return fbin


_PAIR_CHUNK = 32768


def _candidate_regions(valid, gx, gy, n_grids: int, region_tol: float, min_size: int):
    """Step 3: the 8-connected components of every orientation bin in every grid, of min_size pixels or more.

    Returns None when there are none, else (pix, pr, pc, node_g, node_pix, label, n_cand): the valid
    gradient pixels (flat indices pix, rows pr, columns pc, each (P,)), and per membership ("node") its
    grid (int8), its pixel (index into pix) and its candidate region (0..n_cand-1), grid by grid (grid 0's
    nodes first) and in pixel order within a grid. A grid's regions are numbered in the order of their
    first pixel (row by row).
    """
    gh, gw = valid.shape
    pr, pc = np.nonzero(valid)  # (rows and columns at once: cheaper than a divmod of the flat indices)
    pix = pr * gw + pc
    npix = len(pix)
    if npix == 0:
        return None
    # Compact index of every valid pixel, -1 elsewhere; two rows of -1 below the image, so that the
    # neighbours below any pixel can be looked up without a bounds test.
    compact = np.full((gh + 2) * gw, -1, dtype=np.int32)
    ar = np.arange(npix, dtype=np.int32)
    compact[pix] = ar
    n_bins = max(2, int(round(math.pi / region_tol)))  # bins of width 2 region_tol over 2 pi
    n_fine = n_bins * n_grids
    fbin = _fine_bins(gx.ravel()[pix], gy.ravel()[pix], n_bins, n_grids)
    # Pairs of neighbouring valid pixels. The right neighbour is the next pixel (row-major order); the
    # neighbours below (down-left, down, down-right) are looked up in a (P, 3) table (-1 where none), so
    # that those pairs come pixel by pixel. (Index arrays stay int64, the type numpy indexes with.)
    right = np.flatnonzero((pix[1:] - pix[:-1] == 1) & (pc[1:] != 0))
    f_left, f_right = fbin[right], fbin[right + 1]
    # Components of each fine bin (width 2 rho / n_grids) first; the components of the coarse bins (width
    # 2 rho) of grid g are unions of fine components, found on the much smaller graph of touching fine
    # components whose fine bins share a coarse bin of that grid. The fine components are built from
    # runs (maximal horizontal stretches of one fine bin): a union-find of the runs joined by their
    # vertical and diagonal same-bin pairs, fewer nodes and edges than the pixels and all their pairs.
    run_start = np.ones(npix, dtype=bool)
    run_start[right[f_left == f_right] + 1] = False
    run = np.cumsum(run_start, dtype=np.int32) - 1
    n_run = int(run[-1]) + 1
    # Pairs of neighbouring fine bins (a bin apart by less than n_grids, cyclically), and below the pairs
    # in one coarse bin of grid g, looked up in small tables indexed by the pair of fine bins: the same
    # tests as the modular differences, at a fraction of their cost on hundreds of thousands of pairs.
    fine = np.arange(n_fine)
    diff = (fine[None, :] - fine[:, None]) % n_fine  # [bin a, bin b]
    near_table = ((diff != 0) & ((diff < n_grids) | (diff > n_fine - n_grids))).ravel()
    near_r = right[near_table[f_left * n_fine + f_right]]
    # The pairs below, in chunks of pixels (small arrays reused from chunk to chunk: fresh memory, page by
    # page, costs more than the arithmetic on some systems): the same-bin pairs as pairs of runs, the
    # near-bin pairs as pairs of pixels (for their fine components, once those are known). A boundary
    # gives the same pair at neighbouring pixels: the repeats in a row are dropped (the others are left
    # to the union-find, cheaper than a sort to remove them).
    run_a, run_b, near_a, near_b = [], [], [], []
    for c0 in range(0, npix, _PAIR_CHUNK):
        c1 = min(npix, c0 + _PAIR_CHUNK)
        cpix, cpc = pix[c0:c1], pc[c0:c1]
        nbr = np.empty((c1 - c0, 3), dtype=np.int32)
        nbr[:, 0] = compact[cpix + (gw - 1)]
        nbr[cpc == 0, 0] = -1
        nbr[:, 1] = compact[cpix + gw]
        nbr[:, 2] = compact[cpix + (gw + 1)]
        nbr[cpc == gw - 1, 2] = -1
        flat = nbr.ravel()
        e = np.flatnonzero(flat >= 0)
        pa = e // 3 + c0
        pb = flat[e].astype(np.int64)
        fa, fb = fbin[pa], fbin[pb]
        same = np.flatnonzero(fa == fb)
        ra, rb = _dedup_consecutive(run[pa[same]], run[pb[same]])
        run_a.append(ra)
        run_b.append(rb)
        fa *= n_fine
        fa += fb  # the pair's code: fine bin a * n_fine + fine bin b
        near = np.flatnonzero(near_table[fa])
        near_a.append(pa[near])
        near_b.append(pb[near])
    rroot = _components(n_run, np.concatenate(run_a), np.concatenate(run_b))
    # The smallest run of a component holds its first pixel: the fine components numbered by their roots
    # are in the order of their first pixels.
    is_root = rroot == np.arange(n_run, dtype=np.int32)
    fid = np.cumsum(is_root, dtype=np.int32) - 1
    flab = fid[rroot][run]  # fine component of each pixel
    nfc = int(fid[-1]) + 1
    fc_size = np.bincount(flab, minlength=nfc)
    ca, cb = _dedup_consecutive(
        np.concatenate([flab[near_r]] + [flab[q] for q in near_a]),
        np.concatenate([flab[near_r + 1]] + [flab[q] for q in near_b]),
    )
    fc_bin = np.empty(nfc, dtype=np.int32)
    fc_bin[flab] = fbin
    code = fc_bin[ca] * n_fine + fc_bin[cb]
    node_grid, node_pixel, node_comp = [], [], []
    n_cand = 0
    for g in range(n_grids):
        coarse = ((fine + g) // n_grids) % n_bins
        sel = (coarse[:, None] == coarse[None, :]).ravel()[code]
        groot = _components(nfc, ca[sel], cb[sel])
        gsize = np.bincount(groot, fc_size, nfc)
        big_root = gsize >= min_size
        # (a cumulative sum that converts its input, bool to int64, costs 20 times one without)
        new_id = (np.cumsum(big_root, dtype=np.int32) - 1 + n_cand).astype(np.int64)
        n_cand += int(np.count_nonzero(big_root))
        comp_of_pixel = groot[flab]
        px_idx = np.flatnonzero(big_root[comp_of_pixel])
        node_grid.append(np.full(len(px_idx), g, dtype=np.int8))
        node_pixel.append(px_idx)
        node_comp.append(new_id[comp_of_pixel[px_idx]])
    if n_cand == 0:
        return None
    return (
        pix,
        pr,
        pc,
        np.concatenate(node_grid),
        np.concatenate(node_pixel),
        np.concatenate(node_comp),
        n_cand,
    )


def _empty(W, H, k, timings) -> Segments:
    return Segments(
        endpoints=np.zeros((0, 2, 2)),
        points=[],
        log_nfa=np.zeros(0),
        polarity=np.zeros(0, dtype=np.int8),
        lines=np.zeros((0, 3)),
        rms_px=np.zeros(0),
        scale=k,
        image_size=(W, H),
        timings=timings,
    )


def _refine(img, rects: _Rects, idx, k, sigma, max_points):
    """Edge points, lines and endpoints of the rectangles idx at full resolution (step 7), or None."""
    if len(idx) == 0:
        return None
    H, W = img.shape
    # Rectangle axis and extent in full-resolution pixels (x_full = k x_work).
    cx, cy = k * rects.cx[idx], k * rects.cy[idx]
    dx, dy = rects.dx[idx], rects.dy[idx]
    nx, ny = rects.nx[idx], rects.ny[idx]
    ext = 0.5 * k
    lo_s = k * rects.lmin[idx] - ext
    hi_s = k * rects.lmax[idx] + ext
    n_seg = len(idx)
    vertical = np.abs(dy) >= np.abs(dx)
    out_owner, out_x, out_y, out_s = [], [], [], []
    for vert in (True, False):
        sub = np.flatnonzero(vertical == vert)
        if len(sub) == 0:
            continue
        if vert:
            image, pcx, pcy, pdx, pdy, pnx = img, cx[sub], cy[sub], dx[sub], dy[sub], nx[sub]
        else:
            # Columns of the image are the rows of its transpose: swap x and y.
            image, pcx, pcy, pdx, pdy, pnx = img.T, cy[sub], cx[sub], dy[sub], dx[sub], ny[sub]
        e1 = pcy + lo_s[sub] * pdy
        e2 = pcy + hi_s[sub] * pdy
        lo, hi = np.minimum(e1, e2), np.maximum(e1, e2)
        sign = np.where(pnx >= 0, 1.0, -1.0)
        # Search window: the rectangle's line is good to about a work pixel.
        hw = 2 + k
        o, px, py, st = _fine_pass(image, pcx, pcy, pdx, pdy, lo, hi, sign, hw, sigma, max_points)
        if not vert:
            px, py = py, px
        out_owner.append(sub[o])
        out_x.append(px)
        out_y.append(py)
        out_s.append(st)
    owner = np.concatenate(out_owner)
    x = np.concatenate(out_x)
    y = np.concatenate(out_y)
    strength = np.concatenate(out_s)  # float32, > 0
    if len(owner) == 0:
        return None
    # Sort by segment (stable: keeps the profile order along each segment).
    order = np.argsort(owner, kind="stable")
    owner, x, y, strength = owner[order], x[order], y[order], strength[order]
    n_prof = np.bincount(owner, minlength=n_seg)
    # Weak peaks: junctions, gaps, the segment's ends.
    med = _group_median_positive32(owner, strength, n_seg)
    strong = np.flatnonzero(strength.astype(np.float64) >= 0.35 * med[owner])
    owner, x, y = owner[strong], x[strong], y[strong]
    # Tukey-biweight TLS per segment, from the rectangle's line; scale from the MAD of the residuals.
    lx, ly, ldx, ldy = cx, cy, dx, dy
    res = (x - lx[owner]) * (-ldy[owner]) + (y - ly[owner]) * ldx[owner]
    scale = np.maximum(1.4826 * _group_median_nonneg(owner, np.abs(res), n_seg), SCALE_FLOOR_PX)
    for _ in range(4):
        u = res / (4.685 * scale[owner])
        wts = np.maximum(1.0 - u * u, 0.0) ** 2
        lx, ly, ldx, ldy = _fit_lines(owner, x, y, wts, n_seg)
        res = (x - lx[owner]) * (-ldy[owner]) + (y - ly[owner]) * ldx[owner]
    mad = _group_median_nonneg(owner, np.abs(res), n_seg)
    scale = np.maximum(np.minimum(scale, 1.4826 * mad), SCALE_FLOOR_PX)
    inl = np.flatnonzero(np.abs(res) <= 3.5 * scale[owner])
    owner, x, y = owner[inl], x[inl], y[inl]
    lx, ly, ldx, ldy = _fit_lines(owner, x, y, np.ones(len(x)), n_seg)
    n_in = np.bincount(owner, minlength=n_seg)
    ok = (n_in >= 5) & (n_in >= 0.5 * n_prof)
    # Orientation: positive along the dominant axis.
    flip = np.where(np.abs(ldy) >= np.abs(ldx), ldy < 0, ldx < 0)
    ldx = np.where(flip, -ldx, ldx)
    ldy = np.where(flip, -ldy, ldy)
    s = (x - lx[owner]) * ldx[owner] + (y - ly[owner]) * ldy[owner]
    res = (x - lx[owner]) * (-ldy[owner]) + (y - ly[owner]) * ldx[owner]
    starts = np.concatenate([[0], np.cumsum(n_in)[:-1]])
    ne = n_in > 0
    smin = np.zeros(n_seg)
    smax = np.zeros(n_seg)
    smin[ne] = np.minimum.reduceat(s, starts[ne])
    smax[ne] = np.maximum.reduceat(s, starts[ne])
    # Each point stands for one pixel row (or column) of the edge: the segment covered by the extreme
    # points' rows reaches half a row beyond their centres.
    half_row = 0.5 / np.maximum(np.abs(np.where(np.abs(ldy) >= np.abs(ldx), ldy, ldx)), 0.7)
    smin[ne] -= half_row[ne]
    smax[ne] += half_row[ne]
    rms = np.sqrt(np.bincount(owner, res * res, n_seg) / np.maximum(n_in - 2, 1))
    ok &= smax - smin > 0
    endpoints = np.stack(
        [
            np.stack([lx + smin * ldx, ly + smin * ldy], axis=1),
            np.stack([lx + smax * ldx, ly + smax * ldy], axis=1),
        ],
        axis=1,
    )
    # Normal (-dy, dx) and the side of the brighter region (the rectangle's normal points there).
    na, nb = -ldy, ldx
    polarity = np.where(na * nx + nb * ny >= 0, 1, -1).astype(np.int8)
    lines = np.stack([na, nb, -(na * lx + nb * ly)], axis=1)
    # Points ordered along the segment (a stable sort by (owner, s)). They come one per profile, rows (or
    # columns) in increasing order, and the direction is positive along that axis for most segments, whose
    # points are then in order already: only the segments that are not are sorted (each segment's points
    # are contiguous, owner ascending, so sorting those in place gives the permutation of the full sort).
    pts = np.stack([x, y], axis=1)
    descent = (owner[1:] == owner[:-1]) & (s[1:] < s[:-1])
    if descent.any():
        unsorted = np.zeros(n_seg, dtype=bool)
        unsorted[owner[1:][descent]] = True
        rows = np.flatnonzero(unsorted[owner])
        pts[rows] = pts[rows[np.lexsort((s[rows], owner[rows]))]]
    keep = np.flatnonzero(ok)
    ends = np.cumsum(n_in)
    points = [pts[e - c : e] for e, c in zip(ends[keep].tolist(), n_in[keep].tolist(), strict=True)]
    return keep, endpoints[keep], points, polarity[keep], lines[keep], rms[keep]


def _point_moments(points: list):
    """Per segment: count n (N,), mean (N, 2) and central scatter sxx, sxy, syy (N,) of its points."""
    n = np.array([len(p) for p in points], dtype=np.float64)
    allp = np.concatenate(points)
    owner = np.repeat(np.arange(len(points)), n.astype(np.int64))
    mean = np.stack([np.bincount(owner, allp[:, 0]), np.bincount(owner, allp[:, 1])], axis=1) / n[:, None]
    e = allp - mean[owner]
    sxx = np.bincount(owner, e[:, 0] * e[:, 0], len(points))
    sxy = np.bincount(owner, e[:, 0] * e[:, 1], len(points))
    syy = np.bincount(owner, e[:, 1] * e[:, 1], len(points))
    return n, mean, sxx, sxy, syy


def _smallest_eig(sxx, sxy, syy):
    """Smaller eigenvalue of [[sxx, sxy], [sxy, syy]], elementwise."""
    half_tr = 0.5 * (sxx + syy)
    return half_tr - np.sqrt(np.maximum(0.25 * (sxx - syy) ** 2 + sxy * sxy, 0.0))


def _candidate_pairs(angle: np.ndarray, width: float):
    """Index pairs (i < j) of items whose angles (0..2 pi) lie in the same or neighbouring bins of `width`."""
    n_bins = max(1, int(2 * math.pi / width))
    key = np.floor(angle / (2 * math.pi) * n_bins).astype(np.int64) % n_bins
    order = np.argsort(key, kind="stable")
    counts = np.bincount(key, minlength=n_bins)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    pos = np.empty(len(key), dtype=np.int64)
    pos[order] = np.arange(len(key))
    out_i, out_j = [], []
    # Same bin, later in the order.
    same_n = starts[key] + counts[key] - pos - 1
    i = np.repeat(np.arange(len(key)), same_n)
    first = np.repeat(pos + 1 - np.cumsum(np.concatenate([[0], same_n[:-1]])), same_n)
    out_i.append(i)
    out_j.append(order[first + np.arange(len(i))] if len(i) else i)
    # The next bin (cyclic), unless there is only one.
    if n_bins > 1:
        nxt = (key + 1) % n_bins
        nn = counts[nxt]
        i = np.repeat(np.arange(len(key)), nn)
        first = np.repeat(starts[nxt] - np.cumsum(np.concatenate([[0], nn[:-1]])), nn)
        out_i.append(i)
        out_j.append(order[first + np.arange(len(i))] if len(i) else i)
    return np.concatenate(out_i), np.concatenate(out_j)


def _merge_collinear(endpoints, points, polarity, lines, rms, log_nfa):
    """Join collinear pieces of one edge (step 8). Returns the arrays of the merged segments."""
    n_seg = len(endpoints)
    if n_seg < 2:
        return endpoints, points, polarity, lines, rms, log_nfa
    # Normal towards the brighter side: pieces of one edge agree on it.
    m = lines[:, :2] * polarity[:, None]
    angle = np.arctan2(m[:, 1], m[:, 0]) % (2 * math.pi)
    i, j = _candidate_pairs(angle, math.radians(MERGE_ANGLE_DEG))
    # (sums and extremes of two values elementwise: the same values as numpy's reductions over an axis of
    # two, which cost several times more)
    ok = m[i, 0] * m[j, 0] + m[i, 1] * m[j, 1] >= math.cos(math.radians(MERGE_ANGLE_DEG))
    i, j = i[ok], j[ok]
    if len(i) == 0:
        return endpoints, points, polarity, lines, rms, log_nfa
    # Each piece's ends close to the other's line.
    off_j = np.abs(np.einsum("pek,pk->pe", endpoints[j], lines[i, :2]) + lines[i, 2:3])
    off_i = np.abs(np.einsum("pek,pk->pe", endpoints[i], lines[j, :2]) + lines[j, 2:3])
    ok = (np.maximum(off_j[:, 0], off_j[:, 1]) <= MERGE_OFFSET_PX) & (
        np.maximum(off_i[:, 0], off_i[:, 1]) <= MERGE_OFFSET_PX
    )
    i, j = i[ok], j[ok]
    # Gap along the line.
    d = endpoints[:, 1] - endpoints[:, 0]
    length = np.linalg.norm(d, axis=1)
    u = d / np.maximum(length, 1e-12)[:, None]
    a_i = np.einsum("pk,pk->p", endpoints[i, 0], u[i])
    b_i = np.einsum("pk,pk->p", endpoints[i, 1], u[i])
    pj = np.einsum("pek,pk->pe", endpoints[j], u[i])
    a_j, b_j = np.minimum(pj[:, 0], pj[:, 1]), np.maximum(pj[:, 0], pj[:, 1])
    gap = np.maximum(a_j - b_i, a_i - b_j)
    ok = gap <= MERGE_GAP_PX + MERGE_GAP_FRACTION * (length[i] + length[j])
    i, j = i[ok], j[ok]
    if len(i) == 0:
        return endpoints, points, polarity, lines, rms, log_nfa
    # The joint fit must stay as straight as the pieces.
    n, mean, sxx, sxy, syy = _point_moments(points)
    nt = n[i] + n[j]
    dm = mean[i] - mean[j]
    f = n[i] * n[j] / nt
    jxx = sxx[i] + sxx[j] + f * dm[:, 0] ** 2
    jxy = sxy[i] + sxy[j] + f * dm[:, 0] * dm[:, 1]
    jyy = syy[i] + syy[j] + f * dm[:, 1] ** 2
    joint_rms = np.sqrt(np.maximum(_smallest_eig(jxx, jxy, jyy), 0.0) / np.maximum(nt - 2, 1))
    ok = joint_rms <= 1.5 * np.maximum(rms[i], rms[j]) + 0.05
    i, j = i[ok], j[ok]
    if len(i) == 0:
        return endpoints, points, polarity, lines, rms, log_nfa
    root = _components(n_seg, i.astype(np.int32), j.astype(np.int32))
    is_root = root == np.arange(n_seg)
    sizes = np.bincount(root, minlength=n_seg)
    single = is_root & (sizes == 1)
    out_e, out_p, out_pol, out_l, out_r, out_n = [], [], [], [], [], []
    keep = np.flatnonzero(single)
    out_e.append(endpoints[keep])
    out_p.extend(points[q] for q in keep)
    out_pol.append(polarity[keep])
    out_l.append(lines[keep])
    out_r.append(rms[keep])
    out_n.append(log_nfa[keep])
    groups = np.flatnonzero(is_root & (sizes > 1))
    members_sorted = np.argsort(root, kind="stable")
    starts = np.cumsum(sizes) - sizes
    # the largest log_nfa of each group (members grouped by root: one reduction over every root's run)
    occupied = np.flatnonzero(sizes > 0)
    root_nfa = np.maximum.reduceat(log_nfa[members_sorted], starts[occupied])
    group_nfa = root_nfa[np.searchsorted(occupied, groups)]
    g_ends, g_lines, g_pol, g_rms = [], [], [], []
    for g in groups.tolist():
        mem = members_sorted[starts[g] : starts[g] + sizes[g]]
        pts = np.concatenate([points[q] for q in mem])
        c = np.add.reduce(pts, axis=0) / len(pts)  # (pts.mean(axis=0), without its overhead)
        e = pts - c
        ex, ey = e[:, 0], e[:, 1]
        theta = 0.5 * math.atan2(2.0 * float(ex @ ey), float(ex @ ex - ey @ ey))
        dx, dy = math.cos(theta), math.sin(theta)
        if (dy < 0) if abs(dy) >= abs(dx) else (dx < 0):
            dx, dy = -dx, -dy
        sv = e @ np.array([dx, dy])
        rv = e @ np.array([-dy, dx])
        order = np.argsort(sv, kind="stable")
        half_row = 0.5 / max(abs(dy) if abs(dy) >= abs(dx) else abs(dx), 0.7)
        s0, s1 = float(sv[order[0]]) - half_row, float(sv[order[-1]]) + half_row
        c0, c1 = float(c[0]), float(c[1])
        g_ends.append([[c0 + s0 * dx, c1 + s0 * dy], [c0 + s1 * dx, c1 + s1 * dy]])
        out_p.append(pts[order])
        na, nb = -dy, dx
        bright = m[mem[0]]
        g_pol.append(1 if na * bright[0] + nb * bright[1] >= 0 else -1)
        g_lines.append([na, nb, -(na * c0 + nb * c1)])
        g_rms.append(math.sqrt(float(rv @ rv) / max(len(rv) - 2, 1)))
    if len(groups):
        out_n.append(group_nfa)
        out_e.append(np.array(g_ends))
        out_pol.append(np.array(g_pol, dtype=np.int8))
        out_l.append(np.array(g_lines))
        out_r.append(np.array(g_rms))
    return (
        np.concatenate(out_e),
        out_p,
        np.concatenate(out_pol),
        np.concatenate(out_l),
        np.concatenate(out_r),
        np.concatenate(out_n),
    )
