# SPDX-License-Identifier: GPL-3.0-or-later
"""Snap a marked line to the image edge it was meant to follow (Sect. 7, steps 1-2; Appendix A).

:func:`snap_line` measures sub-pixel edge points along a marked segment (a step, a thin dark or bright line,
or a wide printed line), fits a robust line to them and returns the statistics Appendix A needs: ``eps``,
the RMS 2-D displacement of an edge point (docs/paper-notes.md "Conventions"), and the effective density of
independent points. The method (coarse consensus pass, fine pass, autocorrelation of the residuals) and why:
docs/design.md "Edge snapping".

Which edge: the coarse pass lists every candidate in the search band (steps, thin lines, printed lines) and
the one nearest the mark wins; a thin or printed line gives way to a step of comparable contrast within the
precision. Two comparable candidates farther apart than the precision, or (with precision_px) an end of the
mark moved farther than it, raise SnapRefused; the caller keeps the drawn line. precision_px sets the band's
half-width (default band_px).

Pixel convention: the origin is the top-left corner, x points right and y down, and the centre of pixel
(row i, column j) is at (j + 0.5, i + 0.5). Images are (H, W) or (H, W, C) arrays, uint8, uint16 or float.
Colour is reduced to the Rec. 709 luminance of the first three channels. Values are used as stored (no
transfer-curve linearisation): the localisation is symmetric, so thin lines and alternating chessboard edges
are unbiased either way. Pure numpy.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from .errors import CalibrationError

__all__ = [
    "SnapRefused",
    "SnapResult",
    "luminance",
    "sample_bilinear",
    "snap_line",
    "snap_lines",
]

# Sample step along a profile, in pixels. Half a pixel keeps the Gaussian peaks several samples wide.
PROFILE_STEP_PX = 0.5
# The coarse pass only needs to find the edge to a fraction of a pixel.
COARSE_STEP_PX = 1.0
# Derivative scale for step edges in the fine passes, pixels: it averages pixel noise but keeps edges a
# few pixels apart separate. The coarse pass uses 1.5 times this, to see blurred edges.
STEP_SIGMA_PX = 1.0
# Scales tried for thin lines, pixels: the scale-normalised response of a bar of width b peaks at
# sigma = b / 2, with its extremum at the bar's centre.
LINE_SIGMAS_PX = (0.8, 1.2, 1.8, 2.7, 4.0)
# Wider printed lines are located by their two edges; beyond this width they are two separate steps.
BAR_MAX_PX = 48.0
KINDS = ("step", "valley", "ridge")
# Gaussian kernels are cut at this many sigmas (the tail beyond holds 0.05% of the weight).
KERNEL_SIGMAS = 3.5
# Systematic accuracy of a snapped line's position, pixels (1 sigma). Pixel sampling, anti-aliasing and
# the peak fit leave errors along clean lines that do not average out over the points. Over 16
# independent noise-free Cycles renders of the board, the reported f intervals had a z spread of 1.22
# without a floor (88% coverage), 1.04 with 0.003 px (94%) and 0.59 with 0.005 px. The floor matters only
# for nearly noise-free images.
LINE_FLOOR_PX = 0.003
# Least signal-to-noise ratio of the median edge response against the pixel noise.
MIN_SNR = 5.0
# A thin or printed line has both sides brighter (valley) or darker (ridge) than its middle, the shallower
# side at least this fraction of the deeper; a step beside a band of another level is no line.
SIDES_ALIKE = 0.65
# Two edges compete for a mark when the weaker has at least this fraction of the other's contrast.
COMPARABLE = 1.0 / 3.0
# ... and lie farther apart than this fraction of the precision.
SEPARABLE = 1.0
# Rec. 709 luma weights.
_LUMA = np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)


@dataclass(frozen=True)
class SnapResult:
    """A line measured on the image.

    Attributes:
        line: (3,) coefficients (a, b, c) of a x + b y + c = 0 in pixels, a^2 + b^2 = 1, with (a, b) on the
            side of the left-hand normal (-dy, dx) of the marked direction p1 -> p2.
        endpoints: (4,) x1, y1, x2, y2: the marked endpoints projected onto the fitted line (pixels).
        edge_points: (K, 2) every localised edge point, pixels, ordered from p1 towards p2.
        inliers: (K,) bool, the points the line was fitted to.
        residuals: (K,) signed perpendicular distance of each point from the fitted line, pixels.
        eps: Appendix A's epsilon: RMS 2-D displacement of one edge point (sqrt(2) x the perpendicular RMS).
        gamma: effective number of independent edge points per pixel of length (Appendix A's gamma).
        length: Appendix A's w: the length of the line covered by the inlier points, pixels.
        kind: 'step' (an edge between two grey levels), 'valley' (a printed line darker than its
            surroundings) or 'ridge' (a line brighter than its surroundings).
        polarity: for steps, +1 when the image is brighter on the side of the normal (a, b), -1 when darker,
            0 when it alternates along the line (the rows of a chessboard); 0 for valleys and ridges.
        width_px: width of a printed line (valley or ridge), pixels: from its two edges for wide lines, else
            the equivalent width (area of the dip over its depth, the blurred width for lines thinner than
            the blur); 0 for steps.
        contrast: median filter response at the edge points, in image units (0..1 for integer images).
        snr: contrast divided by the response to the image's pixel noise.
        sigma_px: the filter scale of the fine passes, pixels.
        tau: the effective number of neighbouring points per independent one: the integrated autocorrelation
            time of the residuals (tau_measured), raised where needed so that the line's offset uncertainty
            is at least LINE_FLOOR_PX. gamma = point_density / tau.
        tau_measured: the integrated autocorrelation time of the residual sequence, in points.
        spacing_px: distance between neighbouring profiles, pixels.
        point_density: raw inlier points per pixel (= gamma * tau).
        rms_px: RMS perpendicular residual of the inliers, pixels.
        warnings: sentences about a doubtful measurement (curved or blurred edge, few inliers).
        move_max_px: how far the snap moved the mark: the larger perpendicular distance of the two marked
            endpoints from the snapped line, pixels.
        move_mean_px: the mean of the two endpoint distances, pixels.
        turn_deg: the angle between the marked and the snapped direction, degrees (0..90).
        precision_px: the drawing precision the snap honoured (the band half-width at the mark's ends
            and the least separation of two edges the user can tell apart), pixels.
        band_px: the search band's half-width at the middle of the mark, pixels.
    """

    line: np.ndarray
    endpoints: np.ndarray
    edge_points: np.ndarray
    inliers: np.ndarray
    residuals: np.ndarray
    eps: float
    gamma: float
    length: float
    kind: str
    polarity: int
    width_px: float
    contrast: float
    snr: float
    sigma_px: float
    tau: float
    tau_measured: float
    spacing_px: float
    point_density: float
    rms_px: float
    warnings: list = field(default_factory=list)
    move_max_px: float = 0.0
    move_mean_px: float = 0.0
    turn_deg: float = 0.0
    precision_px: float = 0.0
    band_px: float = 0.0

    @property
    def inlier_points(self) -> np.ndarray:
        """(K_in, 2) the inlier edge points, pixels."""
        return self.edge_points[self.inliers]

    def block_points(self) -> np.ndarray:
        """(M, 2) inlier edge points averaged in blocks of about tau neighbours along the line, pixels.

        Neighbouring edge points are correlated (shared pixels, blur). Means of blocks as long as the
        autocorrelation time are nearly independent and keep nearly all the information. Their scatter about
        the line is the eps a least-squares fit measures, so a fit of these points reproduces Appendix A's
        V[n] = eps^2 / (2 gamma w) (...) with the effective gamma.
        """
        pts = self.inlier_points
        block = max(1, int(round(self.tau_measured)))
        # At least 8 blocks, so a fit of them still has 6 degrees of freedom for its eps.
        block = min(block, max(1, len(pts) // 8))
        count = len(pts) // block
        if count < 8:
            return pts.copy()
        # Spread the leftover points over the blocks so that none is dropped.
        bounds = np.linspace(0, len(pts), count + 1).round().astype(int)
        sums = np.add.reduceat(pts, bounds[:-1], axis=0)
        return sums / np.diff(bounds)[:, None]

    def problem_line(self) -> dict:
        """The line as a LINE of docs/problem-schema.md: {"edge_points": [[x, y], ...], "endpoints": [4]}.

        The points are the block means of :meth:`block_points`. When the accuracy floor raised tau above
        the measured correlation, their residuals about the snapped line are scaled up (the line itself does
        not move: a least-squares fit of the scaled points is the same line) so that lines.fit_line
        measures the floored uncertainty; the problem format has no per-line noise to carry it.
        """
        pts = self.block_points()
        if len(pts) >= 3 and self.tau > self.tau_measured:
            # About the blocks' own least-squares line: scaling the residuals then leaves it unchanged.
            fitted = _fit_tls(pts)
            normal, c = fitted[:2], fitted[2]
            r = pts @ normal + c
            dof = max(len(pts) - 2, 1)
            implied = float(r @ r) / dof / len(pts)  # offset variance a fit of the blocks will report
            wanted = self.rms_px**2 * self.tau / max(int(np.count_nonzero(self.inliers)), 1)
            if implied > 0 and wanted > implied:
                pts = pts + ((math.sqrt(wanted / implied) - 1.0) * r)[:, None] * normal[None, :]
        return {
            "edge_points": [[float(x), float(y)] for x, y in pts],
            "endpoints": [float(v) for v in self.endpoints],
        }

    def distance(self, points) -> np.ndarray:
        """Signed distance (pixels) of (N, 2) points from the fitted line, positive on the side of (a, b)."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        return pts @ self.line[:2] + self.line[2]


class SnapRefused(CalibrationError):
    """The snap kept the drawn line: the edge it could mean is ambiguous, or farther than the precision.

    A CalibrationError, so a caller that shows the sentence and keeps the line needs nothing else.

    Attributes:
        reason: 'ambiguous' (two edges of comparable contrast farther apart than the precision lie in the
            band) or 'too_far' (the edge found lies farther from an end of the mark than the precision).
        offsets_px: signed distances (pixels, along the mark's left-hand normal, at its middle) of the
            edges concerned: the chosen one and its competitor, or the edge found.
        kinds: their kinds ('step', 'valley', 'ridge').
        precision_px: the precision the snap was asked to honour, pixels.
    """

    def __init__(self, message, reason, offsets_px=(), kinds=(), precision_px=0.0):
        super().__init__(message)
        self.reason = reason
        self.offsets_px = tuple(float(v) for v in offsets_px)
        self.kinds = tuple(kinds)
        self.precision_px = float(precision_px)


# ----------------------------------------------------------------------------------------------- image access


def luminance(image) -> np.ndarray:
    """(H, W) float32 grey image: [0, 1] for integer input, the stored values for float input.

    Args:
        image: (H, W) or (H, W, C) array with C = 1 (grey), 2 (grey + alpha), 3 (RGB) or 4 (RGBA); uint8,
            uint16 or another integer type (scaled by its maximum), or float (used as is). Colour becomes the
            Rec. 709 luma of the first three channels; alpha is ignored. Non-finite values become 0.
    Raises:
        CalibrationError: for other shapes or pixel types, or an image smaller than 8 x 8 pixels.
    """
    arr = np.asarray(image)
    source_dtype = arr.dtype
    if arr.dtype == bool or not (
        np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)
    ):
        raise CalibrationError(
            f"The image has pixel type {arr.dtype}, which cannot be read as intensities; "
            "give an 8-bit, 16-bit or floating-point image."
        )
    if arr.ndim == 3:
        channels = arr.shape[2]
        if channels in (1, 2):
            arr = arr[..., 0]
        elif channels in (3, 4):
            arr = arr[..., :3].astype(np.float32, copy=False) @ _LUMA
        else:
            raise CalibrationError(
                f"The image has {channels} channels; give a grey (1), grey+alpha (2), RGB (3) or RGBA (4) "
                "image."
            )
    elif arr.ndim != 2:
        raise CalibrationError(
            f"The image array has shape {arr.shape}; give an (H, W) grey or (H, W, C) colour image."
        )
    if arr.shape[0] < 8 or arr.shape[1] < 8:
        raise CalibrationError(
            f"The image is only {arr.shape[1]} x {arr.shape[0]} pixels; give a larger image."
        )
    gray = np.asarray(arr, dtype=np.float32)
    if np.issubdtype(source_dtype, np.integer):
        gray = gray * np.float32(1.0 / np.iinfo(source_dtype).max)
    if not np.all(np.isfinite(gray)):
        gray = np.nan_to_num(gray, nan=0.0, posinf=0.0, neginf=0.0)
    return np.ascontiguousarray(gray, dtype=np.float32)


def sample_bilinear(gray: np.ndarray, xs, ys) -> np.ndarray:
    """Bilinear interpolation of a grey image at pixel coordinates (project convention).

    Args:
        gray: (H, W) float32 image, H, W >= 2.
        xs, ys: arrays of one shape, pixels (pixel (i, j) has its centre at (j + 0.5, i + 0.5)). Points beyond
            the outer pixel centres are clamped to the border pixels.
    Returns:
        float32 array of the shape of xs.
    """
    h, w = gray.shape
    c = np.asarray(xs, dtype=np.float32) - np.float32(0.5)
    r = np.asarray(ys, dtype=np.float32) - np.float32(0.5)
    # np.minimum/np.maximum in place: np.clip costs far more per call on small arrays.
    np.maximum(c, 0.0, out=c)
    np.minimum(c, w - 1.0, out=c)
    np.maximum(r, 0.0, out=r)
    np.minimum(r, h - 1.0, out=r)
    c0 = c.astype(np.int32)
    r0 = r.astype(np.int32)
    np.minimum(c0, w - 2, out=c0)
    np.minimum(r0, h - 2, out=r0)
    fc = c - c0
    fr = r - r0
    idx = r0 * w + c0
    v = gray.reshape(-1).take(idx[..., None] + np.array([0, 1, w, w + 1], dtype=np.int32))
    top = v[..., 0] + fc * (v[..., 1] - v[..., 0])
    bottom = v[..., 2] + fc * (v[..., 3] - v[..., 2])
    return top + fr * (bottom - top)


# ---------------------------------------------------------------------------------------------- 1-D filtering


def _kernel(sigma: float, order: int, step: float, radius: int | None = None) -> np.ndarray:
    """Gaussian derivative of order 1 or 2 sampled every `step` pixels: a correlation kernel (2 radius + 1,).

    Correlating a profile p(t) with the order-1 kernel gives d/dt (G_sigma * p), exactly 1 for p = t. The
    order-2 kernel gives sigma^2 d^2/dt^2 (G_sigma * p) (scale-normalised), zero sum, exactly 2 sigma^2 for
    p = t^2. Zero padding up to `radius` lets kernels of several scales share one matrix product.
    """
    own = int(math.ceil(KERNEL_SIGMAS * sigma / step))
    radius = own if radius is None else radius
    t = np.arange(-radius, radius + 1) * step
    g = np.where(np.abs(t) <= own * step, np.exp(-0.5 * (t / sigma) ** 2), 0.0)
    g /= g.sum()
    if order == 1:
        # Correlation: response_j = sum_i k_i p_{j+i}; for p = t this is sum k_i t_i.
        k = t / sigma**2 * g
        k /= np.sum(k * t)
    else:
        k = (t**2 / sigma**4 - 1.0 / sigma**2) * g
        k -= g * (k.sum() / g.sum())
        k *= 2.0 / np.sum(k * t**2)
        k *= sigma**2
    return k.astype(np.float32)


@functools.lru_cache(maxsize=8)
def _coarse_kernels(sig_step: float, step: float, radius: int) -> np.ndarray:
    """(2 radius + 1, 1 + len(LINE_SIGMAS_PX)): the step kernel, then the thin-line kernels (read-only)."""
    k = np.stack(
        [_kernel(sig_step, 1, step, radius)] + [_kernel(s, 2, step, radius) for s in LINE_SIGMAS_PX], axis=1
    )
    k.setflags(write=False)
    return k


@functools.lru_cache(maxsize=32)
def _bilinear_kernel(sigma: float, step: float, order: int = 1) -> np.ndarray:
    """Kernel for the bilinear profiles of thin and wide lines (sampled every `step` pixels), read-only."""
    k = _kernel(sigma, order, step)
    k.setflags(write=False)
    return k


@functools.lru_cache(maxsize=64)
def _fine_kernel(sigma: float, order: int) -> np.ndarray:
    """Kernel sampled every pixel (the fine passes run on the pixel grid), read-only."""
    k = _kernel(sigma, order, 1.0)
    k.setflags(write=False)
    return k


def _correlate_rows(profiles: np.ndarray, kernels: np.ndarray) -> np.ndarray:
    """(P, M) profiles correlated along axis 1 with kernels (2r+1,) or (2r+1, nk): 'valid' (P, M-2r[, nk])."""
    width = kernels.shape[0]
    # A contiguous copy of the windows lets the product run in BLAS (several times faster than on the view).
    windows = np.ascontiguousarray(np.lib.stride_tricks.sliding_window_view(profiles, width, axis=1))
    return windows @ kernels


def _peak_offset(left, centre, right) -> np.ndarray:
    """Sub-sample offset (-0.5..0.5) of a peak from the samples around its maximum.

    A Gaussian through the three samples (a parabola through their logarithms) where all are positive; it is
    exact for the Gaussian-shaped response of a blurred step. A parabola elsewhere.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        positive = (left > 0) & (centre > 0) & (right > 0)
        ll = np.log(np.where(positive, left, 1.0))
        lc = np.log(np.where(positive, centre, 1.0))
        lr = np.log(np.where(positive, right, 1.0))
        den_g = ll - 2.0 * lc + lr
        off_g = 0.5 * (ll - lr) / den_g
        den_p = left - 2.0 * centre + right
        off_p = 0.5 * (left - right) / den_p
        off = np.where(positive & (den_g < 0), off_g, off_p)
    off = np.where(np.isfinite(off), off, 0.0)
    return np.minimum(np.maximum(off, -0.5), 0.5)


# ------------------------------------------------------------------------------------------------ line fits


def _fit_tls(points: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Total-least-squares line (a, b, c), a^2 + b^2 = 1, through (K, 2) points (optionally weighted)."""
    if weights is None:
        centre = points.mean(axis=0)
        d = points - centre
        m = d.T @ d
    else:
        centre = weights @ points / weights.sum()
        d = points - centre
        m = (d * weights[:, None]).T @ d
    # Direction of largest scatter: angle 0.5 atan2(2 sxy, sxx - syy); the normal is perpendicular to it.
    theta = 0.5 * math.atan2(2.0 * float(m[0, 1]), float(m[0, 0]) - float(m[1, 1]))
    na, nb = -math.sin(theta), math.cos(theta)
    return np.array([na, nb, -(na * float(centre[0]) + nb * float(centre[1]))])


def _orient(line: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """The line with its normal (a, b) turned towards the normal of `reference`."""
    return line if float(line[0]) * float(reference[0]) + float(line[1]) * float(reference[1]) >= 0 else -line


def _robust_fit(points: np.ndarray, start: np.ndarray, iterations: int = 5):
    """Tukey-biweight IRLS line fit starting from `start`. Returns (line (3,), inlier mask (K,), scale px).

    The scale is the MAD of the residuals about the starting line, refreshed once after the iterations
    (an MM-style estimate: a fixed scale makes the re-weighting converge in a few steps).
    """
    line = start

    def mad_scale(r):
        return max(1.4826 * float(np.median(np.abs(r - np.median(r)))), 1e-4)

    scale = mad_scale(points @ line[:2] + line[2])
    for _ in range(iterations):
        r = points @ line[:2] + line[2]
        u = r * (1.0 / (4.685 * scale))
        weights = np.maximum(1.0 - u * u, 0.0) ** 2
        if np.count_nonzero(weights) < 3:
            break
        new = _orient(_fit_tls(points, weights), line)
        done = float(np.max(np.abs(new - line))) < 1e-7
        line = new
        if done:
            break
    r = points @ line[:2] + line[2]
    scale = min(scale, mad_scale(r))
    inliers = np.abs(r) <= 3.5 * scale
    if np.count_nonzero(inliers) >= 3:
        line = _orient(_fit_tls(points[inliers]), line)
    return line, inliers, scale


def _autocorrelation_time(residuals: np.ndarray) -> float:
    """Integrated autocorrelation time 1 + 2 sum rho_k of a residual sequence (Geyer's initial positive sum).

    The errors of neighbouring edge points are correlated, because their profiles share pixels and blur. The
    variance of a least-squares fit grows by this factor over that for independent points.
    """
    n = len(residuals)
    if n < 8:
        return 1.0
    r = residuals - residuals.mean()
    var = float(r @ r) / n
    if var <= 0:
        return 1.0
    max_lag = min(n // 4, 200)
    size = 1 << int(math.ceil(math.log2(2 * n)))
    spec = np.fft.rfft(r, size)
    acf = np.fft.irfft(spec * np.conj(spec), size)[: max_lag + 1] / (n * var)
    tau = 1.0
    # Sum the pairs rho_{2k-1} + rho_{2k} while they stay positive (Geyer 1992): robust to the noisy tail.
    for k in range(1, max_lag // 2 + 1):
        pair = acf[2 * k - 1] + acf[2 * k]
        if pair <= 0:
            break
        tau += 2.0 * pair
    return float(min(max(tau, 1.0), n / 3.0))


# ------------------------------------------------------------------------------------------------- geometry


def _clip_segment(p1: np.ndarray, p2: np.ndarray, width: int, height: int, margin: float):
    """Liang-Barsky clip of segment p1-p2 to [margin, W - margin] x [margin, H - margin]: (t0, t1) or None."""
    d = p2 - p1
    t0, t1 = 0.0, 1.0
    for p, q in (
        (-d[0], p1[0] - margin),
        (d[0], width - margin - p1[0]),
        (-d[1], p1[1] - margin),
        (d[1], height - margin - p1[1]),
    ):
        if abs(p) < 1e-12:
            if q < 0:
                return None
            continue
        t = q / p
        if p < 0:
            t0 = max(t0, t)
        else:
            t1 = min(t1, t)
        if t0 > t1:
            return None
    return t0, t1


def _describe(segment) -> str:
    x1, y1, x2, y2 = (float(v) for v in segment)
    return f"the line from ({x1:.1f}, {y1:.1f}) to ({x2:.1f}, {y2:.1f})"


_KIND_NAMES = {"step": "a step", "valley": "a dark line", "ridge": "a bright line"}


def _ambiguous(choice, positions, what, precision) -> SnapRefused:
    """The sentence for two competing readings of a mark (see _coarse_model)."""
    mid = 0.5 * (positions[0] + positions[-1])
    a, b = choice.reading, choice.competitor
    ta, tb = float(a.offsets(mid)), float(b.offsets(mid))
    return SnapRefused(
        f"Two edges compete for {what}: {_KIND_NAMES[a.kind]} {abs(ta):.1f} px and {_KIND_NAMES[b.kind]} "
        f"{abs(tb):.1f} px from it{' on opposite sides' if ta * tb < 0 else ''}, {abs(ta - tb):.1f} px "
        f"apart, more than the {precision:.1f} px the line was drawn to; the line was kept as drawn. Zoom in "
        "and draw it closer to the edge you mean.",
        "ambiguous",
        [ta, tb],
        [a.kind, b.kind],
        precision,
    )


def _no_edge(band_px, what) -> CalibrationError:
    return CalibrationError(
        f"No edge was found within {band_px:g} px of {what}; move the line onto the edge or widen the "
        "search band."
    )


# ---------------------------------------------------------------------------------------------- coarse pass


@dataclass
class _Model:
    """What the fine passes look for: kind, filter scale, polarity and, for wide lines, the width."""

    kind: str
    line: np.ndarray
    support: int
    sigma: float
    polarity: int = 0  # steps: +1 / -1 along the sampling normal, 0 alternating
    width: float = 0.0  # > 0: a wide printed line located by its two edges ...
    width_slope: float = 0.0  # ... whose width is width + width_slope * u, u the arc along the mark from p1
    origin: np.ndarray | None = None  # p1 of the mark, pixels
    direction: np.ndarray | None = None  # unit direction of the mark

    def width_at(self, points: np.ndarray) -> np.ndarray:
        """Expected width (pixels) of a wide line at (P, 2) points (perspective changes it along the line)."""
        u = (points - self.origin) @ self.direction
        return self.width + self.width_slope * u


def _candidates(resp, mask, keep):
    """The `keep` strongest local maxima per profile: column indices (P, keep), values (P, keep); 0 = none."""
    core = resp[:, 1:-1]
    is_max = (core >= resp[:, :-2]) & (core > resp[:, 2:]) & mask[:, 1:-1] & (core > 0)
    vals = np.where(is_max, core, 0.0)
    order = np.argpartition(-vals, keep - 1, axis=1)[:, :keep]
    top = np.take_along_axis(vals, order, axis=1)
    # Strongest first.
    rank = np.argsort(-top, axis=1)
    order = np.take_along_axis(order, rank, axis=1)
    top = np.take_along_axis(top, rank, axis=1)
    cols = order + 1
    rows = np.arange(resp.shape[0])[:, None]
    off = _peak_offset(
        resp[rows, cols - 1], resp[rows, cols], resp[rows, np.minimum(cols + 1, resp.shape[1] - 1)]
    )
    return cols + off, top


@functools.lru_cache(maxsize=64)
def _pair_indices(n_prof: int, keep: int):
    """All pairs of the two strongest candidates between the first and the last third of the profiles:
    deterministic hypotheses, each then supported by any candidate. (profile a, profile b, rank a, rank b)."""
    third = max(1, n_prof // 3)
    pick = np.arange(min(2, keep))
    grids = np.meshgrid(np.arange(third), np.arange(n_prof - third, n_prof), pick, pick, indexing="ij")
    out = tuple(g.ravel() for g in grids)
    for g in out:
        g.setflags(write=False)
    return out


def _consensus(offsets, values, valid, positions, tol):
    """Line (in the profile frame) supported by the most profiles.

    Args:
        offsets: (P, keep) candidate offsets t (pixels) across profiles at arc `positions` (P,).
        values: (P, keep) their filter responses; valid: (P, keep) bool.
    Returns:
        (slope, intercept, support, chosen, score): the line t = intercept + slope * s, the number of profiles
        supporting it, their candidate offsets (P,) (NaN where none), and the score that ranked it.
    """
    n_prof, keep = offsets.shape
    pa, pb, ka, kb = _pair_indices(n_prof, keep)
    ok = valid[pa, ka] & valid[pb, kb]
    pa, pb, ka, kb = pa[ok], pb[ok], ka[ok], kb[ok]
    if len(pa) == 0:
        return None
    ta, tb = offsets[pa, ka], offsets[pb, kb]
    slope = (tb - ta) / (positions[pb] - positions[pa])
    intercept = ta - slope * positions[pa]
    pred = intercept[None, :] + slope[None, :] * positions[:, None]  # (P, hyp)
    # Deviation in t is close to the perpendicular distance for the small angles searched.
    dev = np.abs(offsets[:, :, None] - pred[:, None, :])  # (P, keep, hyp)
    dev = np.where(valid[:, :, None], dev, np.inf)
    best_dev = dev.min(axis=1)  # (P, hyp)
    close = dev <= tol
    support = close.any(axis=1).sum(axis=0)
    # Among lines of equal support the stronger wins (the fraction below is < 1), then the one closer to
    # the mark's middle.
    strength = np.where(close, values[:, :, None], 0.0).max(axis=1).sum(axis=0)
    top = float(values[valid].max()) if valid.any() else 1.0
    mid = 0.5 * (positions[0] + positions[-1])
    score = support + 0.9 * strength / (n_prof * top + 1e-30) - 1e-4 * np.abs(intercept + slope * mid)
    h = int(np.argmax(score))
    k_best = np.argmin(np.where(valid, np.abs(offsets - pred[:, h : h + 1]), np.inf), axis=1)
    chosen = offsets[np.arange(n_prof), k_best]
    chosen = np.where(best_dev[:, h] <= tol, chosen, np.nan)
    good = np.isfinite(chosen)
    if np.count_nonzero(good) >= 2:
        s = positions[good]
        y = chosen[good]
        sm, ym = s.mean(), y.mean()
        ds = s - sm
        slope_f = float(ds @ (y - ym) / (ds @ ds)) if float(ds @ ds) > 0 else float(slope[h])
        intercept_f = float(ym - slope_f * sm)
    else:
        slope_f, intercept_f = slope[h], intercept[h]
    return float(slope_f), float(intercept_f), int(support[h]), chosen, float(score[h])


def _line_from_profile_frame(origin, direction, normal, slope, intercept):
    """The image line of points origin + s direction + (intercept + slope s) normal, as (a, b, c)."""
    p0 = origin + intercept * normal
    d = direction + slope * normal
    d /= np.hypot(*d)
    n = np.array([-d[1], d[0]])
    n = n if n @ normal >= 0 else -n
    return np.array([n[0], n[1], -(n @ p0)])


@dataclass
class _Reading:
    """One edge the mark may mean, found by the coarse pass, in the profile frame t = intercept + slope s.

    kind is 'step', or 'valley' / 'ridge' for a thin line or a printed line between two steps (width > 0,
    parts: the indices of those two steps among the step readings). strength is the contrast in image units
    (the step's height, the line's shallower side), so readings of different kinds compare.
    """

    kind: str
    slope: float
    intercept: float
    support: int
    strength: float
    polarity: int = 0
    width: float = 0.0
    parts: tuple = ()
    chosen: np.ndarray | None = None  # (P,) offsets of the supporting candidates, NaN where none
    model: _Model | None = None

    def offsets(self, positions: np.ndarray) -> np.ndarray:
        return self.intercept + self.slope * positions


@dataclass
class _Choice:
    """The coarse pass's answer: the model for the fine passes, or why there is none."""

    model: _Model | None
    reading: _Reading | None = None
    readings: list = field(default_factory=list)
    competitor: _Reading | None = None  # set when two readings compete (the snap refuses)


class _CoarseBand:
    """Step 1 of the coarse pass: the profiles across the mark and their filter responses.

    Profiles are sampled COARSE_STEP_PX apart along the mark's normal at the coarse positions, far enough
    out for the edges of wide printed lines. Attributes (P = len(positions), T = len(t), pixels throughout):
    t (T,) offsets along the normal; profiles (P, T) grey values; resp (P, T, 1 + len(LINE_SIGMAS_PX)) the
    step response, then the thin-line responses (zero where a kernel leaves the image); step_resp (P, T);
    kernel_gain (1 + len(LINE_SIGMAS_PX),) response to unit white pixel noise; within / wide (P, T) bool,
    usable samples in the band and in the band widened by half of BAR_MAX_PX. The methods read readings
    (_Reading) from these responses.
    """

    def __init__(self, gray, origin, direction, normal, positions, half_widths, kinds, noise):
        self.origin, self.direction, self.normal = origin, direction, normal
        self.positions, self.half_widths, self.kinds, self.noise = positions, half_widths, kinds, noise
        step = self.step = COARSE_STEP_PX
        # The step channel at the fine scale: at 1.5 px a weak step 4 px from a strong one is only a shoulder.
        sig_step = STEP_SIGMA_PX
        radius = int(math.ceil(KERNEL_SIGMAS * max(max(LINE_SIGMAS_PX), sig_step) / step))
        h_max = float(half_widths.max())
        reach = h_max + (0.5 * BAR_MAX_PX if "step" not in kinds or len(kinds) > 1 else 0.0)
        n_half = self.n_half = int(math.ceil(reach / step)) + radius
        t = self.t = np.arange(-n_half, n_half + 1) * step
        base = origin[None, :] + positions[:, None] * direction[None, :]
        xs = base[:, 0:1] + t[None, :] * normal[0]
        ys = base[:, 1:2] + t[None, :] * normal[1]
        profiles = self.profiles = sample_bilinear(gray, xs, ys)
        h, w = gray.shape
        inside = (xs >= 0.5) & (xs <= w - 0.5) & (ys >= 0.5) & (ys <= h - 0.5)
        kernels = _coarse_kernels(sig_step, step, radius)
        # Response of each filter to white pixel noise of unit variance (bilinear samples a pixel apart are
        # nearly independent).
        self.kernel_gain = np.sqrt((kernels.astype(np.float64) ** 2).sum(axis=0))
        resp = self.resp = np.zeros((*profiles.shape, kernels.shape[1]), dtype=np.float32)
        resp[:, radius:-radius] = _correlate_rows(profiles, kernels)
        # A response counts only where its whole kernel lies inside the image.
        usable = np.zeros(profiles.shape, dtype=bool)
        count = np.concatenate(
            [np.zeros((len(positions), 1), dtype=np.int32), np.cumsum(inside, axis=1, dtype=np.int32)], axis=1
        )
        usable[:, radius:-radius] = (
            count[:, 2 * radius + 1 :] - count[:, : -(2 * radius + 1)]
        ) == 2 * radius + 1
        self.within = usable & (np.abs(t)[None, :] <= half_widths[:, None])
        self.wide = usable & (np.abs(t)[None, :] <= half_widths[:, None] + 0.5 * BAR_MAX_PX)
        self.tol = 1.5
        self.keep = 3
        self.n_prof = len(positions)
        self.rows = np.arange(self.n_prof)
        self.min_support = max(4, 0.3 * self.n_prof)
        self.mid = 0.5 * (positions[0] + positions[-1])
        self.step_resp = resp[..., 0]

    def floor_of(self, resp_k, mask, gain):
        """The least response (image units) a candidate of response resp_k (P, T) in mask (P, T) needs."""
        # Weak maxima are noise, quantisation or the ripple of a strong edge: only candidates of a fifth of
        # the typical strongest response per profile take part, and pixel noise gives responses of a few
        # times its filtered level.
        _, vals = _candidates(resp_k, mask, self.keep)
        return max(0.2 * float(np.median(vals[:, 0])), 0.05 * float(vals.max()), 4.0 * self.noise * gain)

    def fit(self, resp_k, mask, floor):
        """The consensus line of the candidates above floor (see _consensus), or None."""
        cols, vals = _candidates(resp_k, mask, self.keep)
        return _consensus((cols - self.n_half) * self.step, vals, vals > floor, self.positions, self.tol)

    def profile_values(self, slope, intercept, offsets):
        """Profiles read at offsets (pixels) from the line t = intercept + slope s: (P, len(offsets))."""
        step, t = self.step, self.t
        cols = (
            (intercept + slope * self.positions)[:, None] / step
            + self.n_half
            + np.asarray(offsets)[None, :] / step
        )
        ok = (cols >= 0) & (cols <= len(t) - 1.001)
        cols = np.clip(cols, 0, len(t) - 1.001)
        c0 = cols.astype(int)
        f = cols - c0
        v = self.profiles[self.rows[:, None], c0] * (1 - f) + self.profiles[self.rows[:, None], c0 + 1] * f
        return v, ok.all(axis=1)

    def response_signs(self, chosen):
        """(P,) sign of the step response at the chosen candidates (0 where none)."""
        good = np.isfinite(chosen)
        cols = np.clip(
            np.round(np.where(good, chosen, 0.0) / self.step + self.n_half).astype(int), 0, len(self.t) - 1
        )
        return np.where(good, np.sign(self.step_resp[self.rows, cols]), 0.0)

    def steps_in(self, mask, limit, sign=0, known=()):
        """Step readings in `mask`, strongest supported line first, each suppressing +-2.5 px around it.
        sign: 0 for either polarity, +1 / -1 for rising / falling steps only; `known` readings are
        suppressed from the start."""
        t, positions, noise = self.t, self.positions, self.noise
        abs_resp = np.abs(self.step_resp) if sign == 0 else sign * self.step_resp
        floor = self.floor_of(abs_resp, mask, self.kernel_gain[0])
        m = mask.copy()
        for r in known:
            m &= np.abs(t[None, :] - r.offsets(positions)[:, None]) > 2.5
        out = []
        for _ in range(limit):
            found = self.fit(abs_resp, m, floor)
            if found is None or found[2] < self.min_support:
                break
            slope, intercept, support, chosen = found[:4]
            m &= np.abs(t[None, :] - (intercept + slope * positions)[:, None]) > 2.5
            signs = self.response_signs(chosen)
            positive = float(np.mean(signs[signs != 0] > 0)) if np.any(signs != 0) else 0.5
            polarity = 1 if positive > 0.85 else (-1 if positive < 0.15 else 0)
            # A step has different levels on its two sides, in the direction its response says; the flank
            # of a thin line has the same level on both.
            # Read 2, 3 and 4 px either side and take the middle value: another edge close by spoils one
            # reading, and the flank of a thin line is high only in the innermost one.
            v, ok = self.profile_values(slope, intercept, [-4.0, -3.0, -2.0, 2.0, 3.0, 4.0])
            ok &= signs != 0
            if np.count_nonzero(ok) < 3:
                continue
            diffs = (v[ok, 3:] - v[ok, 2::-1]) * signs[ok, None]
            height = float(np.median(np.median(diffs, axis=0)))
            if height > 4.0 * noise:
                out.append(_Reading("step", slope, intercept, support, height, polarity, chosen=chosen))
        return out

    def thin_reading(self, kind, sigma=None, slope=None, intercept=None):
        """A thin printed line: the scale-normalised second derivative, then the shape test."""
        resp, within, noise, n_prof = self.resp, self.within, self.noise, self.n_prof
        sign = 1.0 if kind == "valley" else -1.0
        if sigma is None:
            # Scale selection: the scale with the strongest median peak response in the band.
            masked = np.where(within[..., None], sign * resp[..., 1:], 0.0)
            scale = int(np.argmax(np.median(masked.max(axis=1), axis=0)))
        else:
            scale = int(np.argmin(np.abs(np.array(LINE_SIGMAS_PX) - sigma)))
        sigma = LINE_SIGMAS_PX[scale]
        support = n_prof
        if slope is None:
            k = 1 + scale
            found = self.fit(
                sign * resp[..., k], within, self.floor_of(sign * resp[..., k], within, self.kernel_gain[k])
            )
            if found is None:
                return None
            slope, intercept, support = found[:3]
        # Both sides brighter (valley) or darker (ridge) than the middle, by comparable amounts: read
        # 2 sigma + 1.5 px either side, or 1 px closer (a step beside the line spoils the outer reading).
        for a in (2.0 * sigma + 1.5, 2.0 * sigma + 0.5):
            v, ok = self.profile_values(slope, intercept, [-a, 0.0, a])
            if np.count_nonzero(ok) < 3:
                return None
            v = sign * v[ok]
            dl, dr = v[:, 0] - v[:, 1], v[:, 2] - v[:, 1]
            lo = float(np.median(np.minimum(dl, dr)))
            hi = float(np.median(np.maximum(dl, dr)))
            if lo > SIDES_ALIKE * hi and lo > 4.0 * noise:
                break
        else:
            return None
        if support < 0.4 * n_prof:
            return None
        line = _line_from_profile_frame(self.origin, self.direction, self.normal, slope, intercept)
        return _Reading(kind, slope, intercept, support, lo, model=_Model(kind, line, support, sigma))

    def printed_reading(self, steps, i, j):
        """A printed line between step readings i (rising along the normal) and j (falling), or None."""
        positions, n_prof = self.positions, self.n_prof
        rising, falling = steps[i], steps[j]
        sp, ip, sn, in_ = rising.slope, rising.intercept, falling.slope, falling.intercept
        tp, tn = ip + sp * self.mid, in_ + sn * self.mid
        width = abs(tp - tn)
        kind = "valley" if tn < tp else "ridge"
        if kind not in self.kinds:
            return None
        w0, w1 = (ip - in_, sp - sn) if tn < tp else (in_ - ip, sn - sp)
        widths = (w0 + w1 * positions[0], w0 + w1 * positions[-1])
        # Both edges in the same profiles: a chessboard row has rising and falling edges too, but in
        # alternate squares.
        both = int(np.count_nonzero(np.isfinite(rising.chosen) & np.isfinite(falling.chosen)))
        slope, intercept = 0.5 * (sp + sn), 0.5 * (ip + in_)
        centre = intercept + slope * positions
        if not (
            both >= 0.5 * n_prof
            and abs(math.atan(sp) - math.atan(sn)) < math.radians(4.0)
            and min(widths) >= 1.0
            and max(widths) <= BAR_MAX_PX
            and np.all(np.abs(centre) <= self.half_widths + 1.0)
        ):
            return None
        # A printed line: the inside darker (valley) or brighter (ridge) than both sides, which are alike
        # and flat. The gap between a step and a thin line beside it is no printed line: beyond the thin
        # line the level changes again.
        sign = 1.0 if kind == "valley" else -1.0
        a = 0.5 * width + 2.0 * STEP_SIGMA_PX + 1.5
        v, ok = self.profile_values(slope, intercept, [-a - 3.0, -a, 0.0, a, a + 3.0])
        if np.count_nonzero(ok) < 3:
            return None
        v = sign * v[ok]
        dl, dr = float(np.median(v[:, 1] - v[:, 2])), float(np.median(v[:, 3] - v[:, 2]))
        lo, hi = min(dl, dr), max(dl, dr)
        flat = max(float(np.median(np.abs(v[:, 0] - v[:, 1]))), float(np.median(np.abs(v[:, 4] - v[:, 3]))))
        if not (lo > 4.0 * self.noise and lo > SIDES_ALIKE * hi and flat < 0.35 * lo):
            return None
        origin, direction = self.origin, self.direction
        line = _line_from_profile_frame(origin, direction, self.normal, slope, intercept)
        if width <= 2.0 * max(LINE_SIGMAS_PX) + 2.0 or min(widths) < 2.5 * STEP_SIGMA_PX:
            # Narrow enough for the thin-line filter (its response to a line of width b peaks at the middle
            # for sigma = b / 2): the scale from the response there.
            col = np.clip(np.round(centre / self.step + self.n_half).astype(int), 0, len(self.t) - 1)
            scale = int(np.argmax(np.median(sign * self.resp[self.rows, col, 1:], axis=0)))
            model = _Model(kind, line, both, LINE_SIGMAS_PX[scale])
        else:
            model = _Model(
                kind, line, both, STEP_SIGMA_PX, width=w0, width_slope=w1, origin=origin, direction=direction
            )
        return _Reading(kind, slope, intercept, both, lo, width=width, parts=(i, j), model=model)

    def in_band(self, r):
        """Whether reading r is supported and lies in the band (half a pixel of slack) all along the mark."""
        return r.support >= self.min_support and bool(
            np.all(np.abs(r.offsets(self.positions)) <= self.half_widths + 0.5)
        )

    def distance(self, r):
        """Mean distance (pixels) of reading r from the mark."""
        return float(np.mean(np.abs(r.offsets(self.positions))))

    def separation(self, r, q):
        """Largest distance (pixels) between readings r and q along the mark."""
        return float(np.max(np.abs(r.offsets(self.positions) - q.offsets(self.positions))))


def _all_readings(band: _CoarseBand):
    """Step 2: every reading: the steps in the band (strongest first), printed lines, thin lines.

    Returns (steps, n_band, printed, thin): lists of _Reading; steps[:n_band] lie in the band, the rest
    (rising and falling steps in the widened band) serve only as the edges of printed lines.
    """
    kinds = band.kinds
    steps = band.steps_in(band.within, 4)
    n_band = len(steps)
    printed = []
    if kinds != ("step",):
        # The edges of wide printed lines may lie beyond the band.
        known = list(steps)
        steps += band.steps_in(band.wide, 2, 1, known) + band.steps_in(band.wide, 2, -1, known)
        for i, si in enumerate(steps):
            for j, sj in enumerate(steps):
                if si.polarity == 1 and sj.polarity == -1:
                    r = band.printed_reading(steps, i, j)
                    if r is not None:
                        printed.append(r)
    thin = [r for r in (band.thin_reading(k) for k in ("valley", "ridge") if k in kinds) if r is not None]
    return steps, n_band, printed, thin


def _printed_in_the_middle(band, printed, thin, precision):
    """Step 3: the printed lines the mark lies in the middle of (readings), and the step indices they claim.

    A printed line is one reading when the mark is within a quarter of its width plus half the precision
    (pixels) of its centre; its edges are then not readings of their own. Thin-line readings of the same
    line are dropped. Returns (readings, claimed, thin).
    """
    mid = band.mid
    claimed = set()
    readings = []
    for r in sorted(printed, key=lambda r: abs(float(r.offsets(mid)))):
        # A thin-line reading of the same line is the same reading.
        gap = max(1.5, 0.25 * r.width)
        thin = [q for q in thin if q.kind != r.kind or abs(float(q.offsets(mid) - r.offsets(mid))) > gap]
        if abs(float(r.offsets(mid))) <= 0.25 * r.width + 0.5 * precision and not set(r.parts) & claimed:
            readings.append(r)
            claimed |= set(r.parts)
    return readings, claimed, thin


def _flanks_of(band, q, steps, n_band) -> set:
    """Step 4: the indices of the band's steps that are the two flanks of thin line q, not steps beside it."""
    mid = band.mid
    dropped = set()
    sign = 1 if q.kind == "valley" else -1
    tq = float(q.offsets(mid))
    reach = q.model.sigma + 1.5
    sides = {1: [], -1: []}
    for k, st in enumerate(steps[:n_band]):
        d = float(st.offsets(mid)) - tq
        side = 1 if d > 0 else -1
        # (Polarity 0: profiles that picked either flank.) A flank has nearly the same level on both
        # sides; a step as high as the line is deep is a step beside it, unless the other flank is
        # there too (a blurred line).
        if abs(d) <= reach and st.polarity in (0, sign * side):
            if st.strength < 0.3 * q.strength:
                dropped.add(k)
            else:
                sides[side].append((k, abs(d), st.strength))
    # Two flanks as far from the middle and as high as each other: the edges of a blurred line.
    for k1, d1, h1 in sides[1]:
        for k2, d2, h2 in sides[-1]:
            if abs(d1 - d2) <= 1.0 and min(h1, h2) >= 0.6 * max(h1, h2):
                dropped |= {k1, k2}
    return dropped


def _choose(band, readings, precision) -> _Choice:
    """Step 5: the nearest reading wins; a thin or printed line gives way to a step within the precision;
    a comparable reading farther than the precision makes the mark ambiguous (the competitor is returned)."""
    readings.sort(key=band.distance)
    chosen = readings[0]
    if chosen.kind != "step":
        close_steps = [
            r
            for r in readings
            if r.kind == "step"
            and band.separation(r, chosen) <= precision
            and r.strength >= COMPARABLE * chosen.strength
        ]
        if close_steps:
            chosen = close_steps[0]
    for r in readings:
        if (
            r is not chosen
            and r.support >= max(4, 0.5 * band.n_prof)
            and band.separation(r, chosen) > SEPARABLE * precision
            and r.strength >= COMPARABLE * chosen.strength
        ):
            return _Choice(None, chosen, readings, competitor=r)
    if chosen.model is None:
        line = _line_from_profile_frame(
            band.origin, band.direction, band.normal, chosen.slope, chosen.intercept
        )
        chosen.model = _Model("step", line, chosen.support, STEP_SIGMA_PX, polarity=chosen.polarity)
    return _Choice(chosen.model, chosen, readings)


def _coarse_model(gray, origin, direction, normal, positions, half_widths, kinds, noise, precision):
    """Find the edges the mark may mean in the search band and choose the one it means (a _Choice).

    gray: (H, W) float32 image; origin, direction, normal: (2,) the mark's p1, unit direction and left-hand
    normal; positions: (P,) distances along the mark of the coarse profiles, pixels; half_widths: (P,) the
    band's half-width there, pixels; kinds: the kinds allowed; noise: pixel noise, image units; precision:
    pixels.

    Every reading is listed first: the steps in the band (strongest first, each suppressing its
    neighbourhood), thin printed lines (valley, ridge) and printed lines between a rising and a falling step
    (also with edges beyond the band, for wide lines). Then the choice, in the user's terms:

    - a printed line with both sides alike and flat is one reading when the mark lies in its middle
      (within a quarter of its width plus half the precision of its centre); its edges are then not readings
      of their own. Otherwise the line is no reading, its edges are: the user drew along one of them;
    - the nearest reading to the mark wins (mean distance along the mark), except that a thin line or
      printed line within `precision` of a step gives way to the step: the hand cannot tell them apart, and
      a step is what a line in a photo usually follows;
    - a second reading farther than `precision` from the chosen one, of comparable contrast (at least
      COMPARABLE), makes the mark ambiguous: no model, the competitor is returned.
    """
    band = _CoarseBand(gray, origin, direction, normal, positions, half_widths, kinds, noise)
    steps, n_band, printed, thin = _all_readings(band)
    precision = float(precision)
    readings, claimed, thin = _printed_in_the_middle(band, printed, thin, precision)
    # Steps beyond the band serve only as edges of printed lines; the edges of a chosen printed line and
    # the two flanks of a thin line (which answer the step filter too) are the line, not steps beside it.
    dropped = set(range(n_band, len(steps))) | claimed
    for q in thin:
        dropped |= _flanks_of(band, q, steps, n_band)
    readings += [s for k, s in enumerate(steps) if k not in dropped and "step" in kinds]
    readings += thin
    readings = [r for r in readings if band.in_band(r)]
    if not readings:
        return _Choice(None)
    return _choose(band, readings, precision)


def _pixel_noise(gray, base, normal, span):
    """Robust standard deviation of the pixel noise near the segment (MAD of a discrete Laplacian)."""
    h, w = gray.shape
    offs = np.linspace(-span, span, 17)
    xs = (base[:, 0:1] + offs[None, :] * normal[0]).ravel()
    ys = (base[:, 1:2] + offs[None, :] * normal[1]).ravel()
    cols = np.clip(np.round(xs - 0.5).astype(int), 1, w - 2)
    rows = np.clip(np.round(ys - 0.5).astype(int), 1, h - 2)
    lap = (
        4 * gray[rows, cols]
        - gray[rows - 1, cols]
        - gray[rows + 1, cols]
        - gray[rows, cols - 1]
        - gray[rows, cols + 1]
    )
    # For white noise the Laplacian has 20 times the variance of a pixel.
    return float(1.4826 * np.median(np.abs(lap)) / math.sqrt(20.0))


# --------------------------------------------------------------------------------------------- fine passes


def _search(gray, base, normal, centre, half_window, kernel, step, sign):
    """Strongest response peak across profiles, within +-half_window of offset `centre` from `base`.

    Args:
        base: (P, 2) profile origins, pixels; normal: (2,) unit profile direction; centre: scalar or (P,).
        kernel: (2r+1,) correlation kernel sampled every `step` pixels; sign: +1, -1, or 0 for |response|.
    Returns:
        offsets (P,) of the peaks from `base` along `normal` (pixels), strength (P,), ok (P,) bool: a local
        maximum inside the window, with the whole profile inside the image.
    """
    r = (kernel.shape[0] - 1) // 2
    n_search = int(math.ceil(half_window / step))
    n_half = n_search + r + 1
    centre = np.broadcast_to(np.asarray(centre, dtype=float), (len(base),))
    t = centre[:, None] + np.arange(-n_half, n_half + 1)[None, :] * step
    xs = base[:, 0:1] + t * normal[0]
    ys = base[:, 1:2] + t * normal[1]
    h, w = gray.shape
    ends_x, ends_y = xs[:, [0, -1]], ys[:, [0, -1]]
    inside = (ends_x.min(axis=1) >= 0.5) & (ends_x.max(axis=1) <= w - 0.5)
    inside &= (ends_y.min(axis=1) >= 0.5) & (ends_y.max(axis=1) <= h - 0.5)
    resp = _correlate_rows(
        sample_bilinear(gray, xs, ys), kernel
    )  # j <-> t = centre + (j - n_search - 1) * step
    if sign == 0:
        resp = np.abs(resp)
    elif sign < 0:
        resp = -resp
    rows = np.arange(len(base))
    j = np.argmax(resp[:, 1:-1], axis=1) + 1
    mid, left, right = resp[rows, j], resp[rows, j - 1], resp[rows, j + 1]
    ok = inside & (j > 1) & (j < resp.shape[1] - 2) & (mid > 0)
    offsets = centre + (j - n_search - 1 + _peak_offset(left, mid, right)) * step
    return offsets, mid, ok


def _axis_search(gray, u, vertical, centre, half_window, kernel, sign):
    """Strongest filter response along pixel rows (vertical lines) or columns, around `centre`.

    A profile is the run of pixel centres of image row u (for a line closer to vertical) or column u (for
    a line closer to horizontal): no interpolation, one gather per profile. The peak is localised on the
    pixel grid by a Gaussian fit.

    Args:
        u: (P,) pixel-centre coordinates of the rows (y) or columns (x), pixels.
        vertical: True to sample along x in rows, False to sample along y in columns.
        centre: (P,) expected position of the edge along the profile, pixels.
        half_window: search half-width along the profile, pixels.
        kernel: (2r+1,) correlation kernel sampled every pixel; sign: +1 / -1 multiplies the response,
            0 takes its magnitude.
    Returns:
        v (P,) peak positions along the profiles (pixels), strength (P,), ok (P,) bool: a local maximum
        inside the window, with the whole profile inside the image.
    """
    h, w = gray.shape
    r = (kernel.shape[0] - 1) // 2
    n_search = int(math.ceil(half_window))
    n_half = n_search + r + 1
    # Pixel index nearest the expected edge, then a fixed run of pixels around it.
    j0 = np.floor(centre).astype(np.int64)
    cols = j0[:, None] + np.arange(-n_half, n_half + 1)[None, :]
    rows = np.floor(u).astype(np.int64)
    limit = w if vertical else h
    ok_range = (cols[:, 0] >= 0) & (cols[:, -1] < limit) & (rows >= 0) & (rows < (h if vertical else w))
    cols = np.clip(cols, 0, limit - 1)
    rows = np.clip(rows, 0, (h if vertical else w) - 1)
    flat = gray.reshape(-1)
    index = rows[:, None] * w + cols if vertical else cols * w + rows[:, None]
    resp = _correlate_rows(flat.take(index), kernel)  # j <-> pixel j0 - n_half + r + j
    if sign == 0:
        resp = np.abs(resp)
    elif sign < 0:
        resp = -resp
    # Only peaks within +-half_window of the expected position count.
    pos = (j0 - n_half + r + 0.5)[:, None] + np.arange(resp.shape[1])[None, :]
    window = np.abs(pos - centre[:, None]) <= half_window
    masked = np.where(window, resp, -np.inf)
    k = np.argmax(masked[:, 1:-1], axis=1) + 1
    idx = np.arange(len(u))
    mid, left, right = resp[idx, k], resp[idx, k - 1], resp[idx, k + 1]
    # A true local maximum of the response (its neighbours may lie just outside the window).
    ok = ok_range & window[idx, k] & (mid >= left) & (mid >= right) & (mid > 0)
    v = pos[idx, k] + _peak_offset(left, mid, right)
    return v, mid, ok


def _bisector_points(u, v_lo, v_hi, vertical):
    """Middle points of a wide line from its two edges measured along rows (vertical) or columns.

    Where the edges converge (perspective), the midpoints along rows lie on a line through the vanishing
    point that is not the bisector of the edges, the locus of points equidistant from them. Each midpoint
    is therefore moved along its row from that row-midline onto the bisector, keeping its residual.
    Returns (K, 2) points, pixels.
    """

    def line_through(v):
        pts = np.stack([v, u], axis=1) if vertical else np.stack([u, v], axis=1)
        return pts, _fit_tls(pts)

    p_lo, l_lo = line_through(v_lo)
    p_hi, l_hi = line_through(v_hi)
    l_hi = _orient(l_hi, l_lo)
    bis = l_lo + l_hi
    bis /= np.hypot(bis[0], bis[1])
    mids = 0.5 * (p_lo + p_hi)
    # The row-midline: along each row, halfway between the two fitted edge lines.
    ia = 0 if vertical else 1  # coordinate measured along the profiles
    ib = 1 - ia

    def along(line, coord):
        return -(line[ib] * coord + line[2]) / line[ia]

    on_mid = 0.5 * (along(l_lo, mids[:, ib]) + along(l_hi, mids[:, ib]))
    on_bis = along(bis, mids[:, ib])
    out = mids.copy()
    out[:, ia] += on_bis - on_mid
    return out


def _thin_step(sigma: float) -> float:
    """Sample step of the thin-line profiles: broad filters need no finer sampling than sigma / 2.5."""
    return max(PROFILE_STEP_PX, sigma / 2.5)


def _fine_pass(gray, line, u, vertical, half_window, model):
    """Edge points of `line` measured along pixel rows (vertical) or columns at coordinates u (P,).

    Returns (points (K, 2), strength (K,), u (K,), width (K,) in pixels across the line).
    """
    a, b, c = line
    n_axis = a if vertical else b  # the normal's component along the profiles
    # Where the line crosses each row (x at y = u) or column (y at x = u).
    v0 = -(b * u + c) / a if vertical else -(a * u + c) / b
    scale = abs(n_axis)
    # Along the profile everything across the line is stretched by 1 / |n_axis|.
    sigma = model.sigma / scale
    axis_sign = 1 if n_axis > 0 else -1
    window = half_window / scale
    if model.width > 0:
        # Wide line: each edge is a step, measured along the rows or columns without interpolation.
        k = _fine_kernel(round(sigma, 2), 1)
        first = 1 if model.kind == "ridge" else -1
        pts_line = np.stack([v0, u], axis=1) if vertical else np.stack([u, v0], axis=1)
        half = 0.5 * model.width_at(pts_line) / n_axis  # signed offset along the profiles
        v_lo, s_lo, ok_lo = _axis_search(gray, u, vertical, v0 - half, window, k, first * axis_sign)
        v_hi, s_hi, ok_hi = _axis_search(gray, u, vertical, v0 + half, window, k, -first * axis_sign)
        ok = ok_lo & ok_hi
        if np.count_nonzero(ok) < 3:
            return np.zeros((0, 2)), np.zeros(0), u[:0], np.zeros(0)
        u_ok, lo, hi = u[ok], v_lo[ok], v_hi[ok]
        mid = _bisector_points(u_ok, lo, hi, vertical)
        width = np.abs(hi - lo) * scale
        return mid, np.minimum(s_lo, s_hi)[ok], u_ok, width
    if model.kind != "step":
        # Thin line: its middle across the line, by bilinear profiles along the normal (the midpoints along
        # rows or columns drift when the line's width changes in perspective).
        normal = np.array([a, b])
        base = np.stack([v0, u], axis=1) if vertical else np.stack([u, v0], axis=1)
        step = _thin_step(model.sigma)
        kb = _bilinear_kernel(model.sigma, step, 2)
        sign = 1 if model.kind == "valley" else -1
        t, strength, ok = _search(gray, base, normal, 0.0, half_window, kb, step, sign)
        pts = base + t[:, None] * normal[None, :]
        return pts[ok], strength[ok], u[ok], np.zeros(np.count_nonzero(ok))
    # Step: along the pixel rows or columns themselves, without interpolation.
    k = _fine_kernel(round(sigma, 2), 1)
    v, strength, ok = _axis_search(gray, u, vertical, v0, window, k, model.polarity * axis_sign)
    pts = np.stack([v, u], axis=1) if vertical else np.stack([u, v], axis=1)
    return pts[ok], strength[ok], u[ok], np.zeros(np.count_nonzero(ok))


def _equivalent_width(gray, line, points, sigma, sign) -> float:
    """Equivalent width (pixels) of a thin line: the area of its dip (or bump) over the depth of the dip.

    Blur keeps the area, so this is the printed width when the line is wider than the blur, and the
    blurred width when it is narrower.
    """
    pick = points[:: max(1, len(points) // 24)]
    reach = 6.0 * sigma + 4.0
    t = np.arange(-reach, reach + 1e-9, PROFILE_STEP_PX)
    normal = line[:2]
    prof = sample_bilinear(gray, pick[:, 0:1] + t[None, :] * normal[0], pick[:, 1:2] + t[None, :] * normal[1])
    mean = np.median(prof, axis=0)
    outer = np.abs(t) >= reach - 2.0
    dip = sign * (float(np.mean(mean[outer])) - mean)
    depth = float(dip.max())
    if not depth > 0:
        return 0.0
    return float(np.sum(np.maximum(dip, 0.0)) * PROFILE_STEP_PX / depth)


def _snap_options(seg, kind, band_px, angle_tol_deg, precision_px, spacing_px, max_profiles, min_support):
    """Step 1 of snap_line: check the options and fill in the defaults.

    Returns (band_px, angle_tol_deg, precision): pixels, degrees, pixels. Raises CalibrationError with a
    sentence for a bad segment or option.
    """
    if seg.shape != (4,) or not np.all(np.isfinite(seg)):
        raise CalibrationError("A line to snap needs four finite numbers x1, y1, x2, y2 in pixels.")
    if kind not in ("auto", *KINDS):
        raise CalibrationError(f"Unknown edge kind {kind!r}; use 'auto', 'step', 'valley' or 'ridge'.")
    if precision_px is not None and not (math.isfinite(precision_px) and precision_px > 0):
        raise CalibrationError("The snap precision must be a positive number of pixels.")
    if band_px is None:
        band_px = float(precision_px) if precision_px is not None else 6.0
    if angle_tol_deg is None:
        angle_tol_deg = 0.0 if precision_px is not None else 2.5
    precision = float(precision_px) if precision_px is not None else float(band_px)
    if not (math.isfinite(band_px) and band_px > 0) or not (0 <= angle_tol_deg < 45):
        raise CalibrationError(
            "The snap search band must be a positive number of pixels and its angle below 45 degrees."
        )
    if not (spacing_px > 0 and max_profiles >= 8 and 0 < min_support <= 1):
        raise CalibrationError(
            "Give a positive profile spacing, at least 8 profiles and a support between 0 and 1."
        )
    return band_px, angle_tol_deg, precision


@dataclass
class _Mark:
    """The marked segment in pixels: p1, p2 (2,), length, unit direction p1 -> p2 and left-hand normal (2,),
    the measured extent a_lo..a_hi (distances from p1, inside the image, end margins left out), the band's
    widening tan_tol per pixel from the middle, and `what`, its description for sentences."""

    p1: np.ndarray
    p2: np.ndarray
    length: float
    what: str
    direction: np.ndarray
    normal: np.ndarray
    a_lo: float
    a_hi: float
    tan_tol: float


def _mark_frame(seg, gray, band_px, angle_tol_deg, end_margin_px) -> _Mark:
    """Step 2 of snap_line: the mark's frame and measured extent; refuses marks too short or off the image."""
    h, w = gray.shape
    p1, p2 = seg[:2], seg[2:]
    length = float(math.hypot(*(p2 - p1)))
    what = _describe(seg)
    if length < 8.0:
        raise CalibrationError(
            f"{what[0].upper()}{what[1:]} is only {length:.1f} px long; mark a longer line to snap."
        )
    clip = _clip_segment(p1, p2, w, h, 1.0)
    if clip is None or (clip[1] - clip[0]) * length < 8.0:
        raise CalibrationError(
            f"{what[0].upper()}{what[1:]} lies (almost) outside the {w} x {h} image; move it onto the image."
        )
    direction = (p2 - p1) / length
    normal = np.array([-direction[1], direction[0]])
    s_lo, s_hi = clip[0] * length, clip[1] * length
    margin = end_margin_px if end_margin_px is not None else min(2.0 + 0.5 * band_px, 0.25 * length)
    margin = min(max(margin, 0.0), 0.25 * (s_hi - s_lo))
    tan_tol = math.tan(math.radians(angle_tol_deg))
    return _Mark(p1, p2, length, what, direction, normal, s_lo + margin, s_hi - margin, tan_tol)


def _coarse_pass(gray, mark: _Mark, band_px, kind, precision):
    """Step 3 of snap_line: where is the edge, and what kind is it?

    Returns (model, line, noise): the _Model for the fine passes, its (3,) line oriented along the mark's
    normal, and the pixel noise (image units). Raises SnapRefused when two edges compete, CalibrationError
    when there is no edge in the band.
    """
    n_coarse = int(np.clip((mark.a_hi - mark.a_lo) / 8.0, 12, 24))
    positions = np.linspace(mark.a_lo, mark.a_hi, n_coarse)
    half_widths = band_px + mark.tan_tol * np.abs(positions - 0.5 * mark.length)
    base = mark.p1[None, :] + positions[:, None] * mark.direction[None, :]
    # Sampled beyond a narrow band as well: the Laplacian of the edges themselves is no noise (MAD of 17
    # offsets, robust while most of them miss the edges).
    noise = _pixel_noise(gray, base, mark.normal, band_px + 8.0)
    kinds = KINDS if kind == "auto" else (kind,)
    choice = _coarse_model(
        gray, mark.p1, mark.direction, mark.normal, positions, half_widths, kinds, noise, precision
    )
    if choice.competitor is not None:
        raise _ambiguous(choice, positions, mark.what, precision)
    model = choice.model
    if model is None or model.support < max(4, 0.3 * n_coarse):
        raise _no_edge(band_px, mark.what)
    line = _orient(model.line, mark.normal)
    # The model's polarity was read along the mark's normal, which (a, b) now agrees with.
    for s_end in (mark.a_lo, mark.a_hi):
        pt = mark.p1 + s_end * mark.direction
        if abs(pt @ line[:2] + line[2]) > band_px + mark.tan_tol * abs(s_end - 0.5 * mark.length) + 1.5:
            raise _no_edge(band_px, mark.what)
    return model, line, noise


def _fine_profiles(mark: _Mark, line, spacing_px, max_profiles):
    """Step 4 of snap_line: the pixel rows (lines closer to vertical) or columns the fine passes read.

    Returns (u_values, vertical, spacing): (N,) pixel-centre coordinates along the profile axis, whether
    the profiles are rows, and their spacing along the line, pixels.
    """
    vertical = abs(line[0]) >= abs(line[1])
    axis = 1 if vertical else 0
    e1, e2 = mark.p1 + mark.a_lo * mark.direction, mark.p1 + mark.a_hi * mark.direction
    u_a, u_b = sorted((float(e1[axis]), float(e2[axis])))
    u_all = np.arange(math.ceil(u_a - 0.5), math.floor(u_b - 0.5) + 1, dtype=float) + 0.5
    n_axis = abs(line[0] if vertical else line[1])
    stride = max(1, math.ceil(spacing_px * n_axis - 1e-9), math.ceil(len(u_all) / max_profiles))
    u_values = u_all[::stride]
    if len(u_values) < 8:
        what = mark.what
        raise CalibrationError(f"{what[0].upper()}{what[1:]} is too short inside the image to be snapped.")
    return u_values, vertical, stride / n_axis


def _fine_fit(gray, line, u_values, vertical, model, min_support, what):
    """Step 5 of snap_line: the fine passes and the robust fit of their edge points.

    One pass normally suffices: the coarse line is good to a few tenths of a pixel. A second, narrower
    pass follows when the fit moved the line by more than a pixel somewhere or rejected many points.
    Returns (line, pts, strength, s_pos, inl): the fitted (3,) line, the (K, 2) edge points (pixels), their
    (K,) filter responses and positions along the line, and the (K,) inlier mask. Updates a wide printed
    line's width in `model`.
    """
    n_used = len(u_values)
    ends_u = np.array([u_values[0], u_values[-1]])
    for attempt, half_window in enumerate((2.0, 1.5)):
        pts, strength, s_pos, widths = _fine_pass(gray, line, u_values, vertical, half_window, model)
        if len(pts) < max(5, min_support * n_used):
            raise CalibrationError(
                f"The edge near {what} is interrupted or too weak along most of the line; "
                "mark a line that follows the edge, or place it by hand."
            )
        # Weak peaks are junctions, corners of chessboard squares or gaps in the edge.
        strong = strength >= 0.35 * np.median(strength)
        new_line, inl_sub, _ = _robust_fit(pts[strong], line)
        inl = np.zeros(len(pts), dtype=bool)
        inl[np.flatnonzero(strong)[inl_sub]] = True
        if np.count_nonzero(inl) < max(5, min_support * n_used):
            raise CalibrationError(
                f"The edge near {what} is not straight or is broken along most of the line; "
                "mark a straight edge, or place the line by hand."
            )
        new_line = _orient(new_line, line)
        if abs(new_line[0] if vertical else new_line[1]) < 0.5:
            raise CalibrationError(
                f"The edge near {what} turns away from the marked line; mark the edge again."
            )
        if model.width > 0:
            # The width changes linearly along the line in perspective.
            uu = (pts[inl] - model.origin) @ model.direction
            if np.ptp(uu) > 0:
                model.width_slope, model.width = (float(v) for v in np.polyfit(uu, widths[inl], 1))
            else:
                model.width, model.width_slope = float(np.median(widths[inl])), 0.0
        moved = _moved_along_profiles(line, new_line, ends_u, vertical)
        line = new_line
        if attempt == 0 and float(moved.max()) < 1.0 and np.count_nonzero(inl) >= 0.8 * n_used:
            break
    return line, pts, strength, s_pos, inl


def _moved_along_profiles(line, new_line, ends_u, vertical):
    """(2,) how far (pixels, along the profiles) the line moved at the ends ends_u (2,) of the extent."""
    if vertical:
        return np.abs(
            (new_line[1] * ends_u + new_line[2]) / new_line[0] - (line[1] * ends_u + line[2]) / line[0]
        )
    return np.abs((new_line[0] * ends_u + new_line[2]) / new_line[1] - (line[0] * ends_u + line[2]) / line[1])


def _residual_statistics(pts, line, inl, s_pos):
    """Step 7 of snap_line: the scatter of the edge points about the fitted line and its correlation.

    pts: (K, 2) edge points, pixels; line: (3,) the fitted line; inl: (K,) inlier mask; s_pos: (K,)
    positions along the line. Returns (residuals, k_in, rms, tau_measured, tau): the (K,) signed residuals
    (pixels), the number of inliers, their RMS with two degrees of freedom removed (pixels), the
    integrated autocorrelation time of the inlier residuals in line order (points), and tau raised to the
    accuracy floor.
    """
    residuals = pts @ line[:2] + line[2]
    r_in = residuals[inl]
    k_in = len(r_in)
    rms = float(math.sqrt(float(r_in @ r_in) / max(k_in - 2, 1)))
    order = np.argsort(s_pos[inl])
    tau_measured = _autocorrelation_time(r_in[order])
    tau = tau_measured
    # Accuracy floor: the offset of the fitted line, (eps^2 / 2) tau / K, is not allowed below
    # LINE_FLOOR_PX^2. Pixel sampling, anti-aliasing and the peak fit leave errors of that size that are
    # smooth along the line, so they do not average out over the points of a clean image.
    if rms > 0:
        tau = max(tau, min(LINE_FLOOR_PX**2 * k_in / rms**2, k_in / 3.0))
    return residuals, k_in, rms, tau_measured, tau


def _noise_response(model, line, vertical, noise) -> float:
    """Step 6 of snap_line: the response of the fine filter to the pixel noise (image units).

    Bilinear sampling correlates the samples; this is a conservative, larger estimate.
    """
    scale = abs(line[0] if vertical else line[1])
    if model.kind == "step" or model.width > 0:
        k = _fine_kernel(round(model.sigma / scale, 2), 1)
        return noise * float(np.sqrt(np.sum(k.astype(np.float64) ** 2)))
    # Bilinear samples closer than a pixel are correlated: about (1 px / step) times the
    # independent-sample estimate.
    step = _thin_step(model.sigma)
    k = _bilinear_kernel(model.sigma, step, 2)
    return noise * float(np.sqrt(np.sum(k.astype(np.float64) ** 2) / min(step, 1.0)))


def _snap_warnings(rms, k_in, n_prof) -> list:
    """Sentences about a doubtful measurement: rms (pixels) scatter, k_in inliers of n_prof profiles."""
    warnings = []
    if rms > 0.5:
        warnings.append(
            f"The edge points scatter {rms:.2f} px about the snapped line; the edge may be curved or blurred."
        )
    if k_in < 0.7 * n_prof:
        warnings.append(
            f"Only {100.0 * k_in / n_prof:.0f}% of the line found the edge; check that the snapped line is "
            "the one you meant."
        )
    return warnings


def _printed_width(gray, model, line, points) -> float:
    """The width (pixels) of a printed line measured at (K, 2) inlier points; 0 for a step."""
    if model.width > 0:
        return float(np.median(model.width_at(points)))
    if model.kind == "step":
        return 0.0
    return _equivalent_width(gray, line, points, model.sigma, 1.0 if model.kind == "valley" else -1.0)


def snap_line(
    image,
    segment,
    band_px: float | None = None,
    angle_tol_deg: float | None = None,
    kind: str = "auto",
    spacing_px: float = 1.0,
    end_margin_px: float | None = None,
    max_profiles: int = 600,
    min_support: float = 0.5,
    precision_px: float | None = None,
) -> SnapResult:
    """Snap a marked segment to the straight edge or printed line it lies on (Sect. 7 steps 1-2, Appendix A).

    Args:
        image: (H, W) or (H, W, C) image, uint8/uint16/float (see :func:`luminance`). An (H, W) float32 array
            is used directly as the grey image: convert once with luminance() to snap many lines.
        segment: (4,) x1, y1, x2, y2 in pixels (top-left corner origin, pixel centres at +0.5).
        band_px: the edge is searched up to this distance from the middle of the mark ...
        angle_tol_deg: ... plus tan(angle_tol_deg) times the distance from the middle, for a turned mark.
            Defaults: with precision_px, band_px = precision_px and angle_tol_deg = 0 (a band of constant
            width: both ends of the mark are within the precision of the edge, so is every point between);
            without, 6 px and 2.5 degrees.
        precision_px: how precisely the user placed the mark, in image pixels: image pixels per screen pixel
            at the zoom the line was drawn at, times the few screen pixels a hand is good to (at least about
            1.5 px, for the edge's own blur). It bounds the move (an end moved farther raises SnapRefused)
            and is the least distance between two edges the user can tell apart: two edges of comparable
            contrast farther apart than it in the band raise SnapRefused. Default: band_px.
        kind: 'auto', 'step', 'valley' (printed line darker than the background) or 'ridge' (brighter).
        spacing_px: least distance between profiles along the line in the fine pass, pixels. Profiles are
            whole pixel rows or columns, so the spacing is a multiple of 1 / |cos| of the line's angle to
            them; very long lines use a larger one, so that at most `max_profiles` profiles are taken.
        max_profiles: most profiles of the fine pass (time grows with it; beyond a few hundred the
            correlation of neighbours makes more of them worth little).
        end_margin_px: length left out at each end, where the line meets other lines. The default is
            2 + band_px / 2, at most a quarter of the length.
        min_support: least fraction of the profiles that must find the edge.

    Which edge: of the steps, thin lines and printed lines in the band, the one nearest the mark; a thin or
    printed line within the precision of a step gives way to the step (see _coarse_model).

    Returns:
        SnapResult with the fitted line, the edge points, Appendix A's eps, gamma and w, and how far the
        mark moved (move_max_px, move_mean_px, turn_deg).

    Raises:
        SnapRefused (a CalibrationError): two edges compete for the mark, or the edge is beyond the
            precision; the caller keeps the drawn line and shows the sentence.
        CalibrationError: when the segment is degenerate or outside the image, or there is no edge to snap to.
    """
    seg = np.asarray(segment, dtype=float).reshape(-1)
    band_px, angle_tol_deg, precision = _snap_options(
        seg, kind, band_px, angle_tol_deg, precision_px, spacing_px, max_profiles, min_support
    )
    if (
        isinstance(image, np.ndarray)
        and image.ndim == 2
        and image.dtype == np.float32
        and min(image.shape) >= 8
    ):
        gray = image
    else:
        gray = luminance(image)
    mark = _mark_frame(seg, gray, band_px, angle_tol_deg, end_margin_px)
    what, direction = mark.what, mark.direction
    model, line, noise = _coarse_pass(gray, mark, band_px, kind, precision)
    # Fine passes along the found line, over the part of the mark inside the image. Profiles are pixel
    # rows (lines closer to vertical) or columns: no interpolation, and no pixel shared by two profiles.
    u_values, vertical, spacing = _fine_profiles(mark, line, spacing_px, max_profiles)
    n_prof = len(u_values)
    line, pts, strength, s_pos, inl = _fine_fit(gray, line, u_values, vertical, model, min_support, what)
    dvec = np.array([-line[1], line[0]])

    residuals, k_in, rms, tau_measured, tau = _residual_statistics(pts, line, inl, s_pos)
    proj = pts[inl] @ dvec
    span = float(proj.max() - proj.min()) + spacing
    contrast = float(np.median(strength[inl]))
    noise_resp = _noise_response(model, line, vertical, noise)
    snr = contrast / noise_resp if noise_resp > 0 else math.inf
    if not (contrast > 1e-4 and snr >= MIN_SNR):
        raise CalibrationError(
            f"The edge near {what} is too faint against the image noise to measure; snap a stronger edge."
        )
    warnings = _snap_warnings(rms, k_in, n_prof)
    ends = []
    for pt in (mark.p1, mark.p2):
        dist = pt @ line[:2] + line[2]
        ends.extend(pt - dist * line[:2])
    # Edge points in the order p1 -> p2.
    along = np.argsort(pts @ direction)
    density = k_in / span
    width_px = _printed_width(gray, model, line, pts[inl])
    # How far the mark moved: its two ends' distances from the snapped line, and the turn.
    end_moves = np.abs(np.reshape(seg, (2, 2)) @ line[:2] + line[2])
    turn = math.degrees(math.acos(min(1.0, abs(float(direction @ dvec)))))
    if precision_px is not None and float(end_moves.max()) > precision + 1.0:
        raise SnapRefused(
            f"The edge found near {what} is {float(end_moves.max()):.1f} px from an end of it, more than the "
            f"{precision:.1f} px the line was drawn to; the line was kept as drawn. Zoom in and draw it "
            "along the edge you mean.",
            "too_far",
            [float(0.5 * (end_moves[0] + end_moves[1]))],
            [model.kind],
            precision,
        )
    return SnapResult(
        line=line,
        endpoints=np.array(ends),
        edge_points=pts[along],
        inliers=inl[along],
        residuals=residuals[along],
        eps=math.sqrt(2.0) * rms,
        gamma=density / tau,
        length=span,
        kind=model.kind,
        polarity=int(model.polarity) if model.kind == "step" else 0,
        width_px=width_px,
        contrast=contrast,
        snr=float(snr),
        sigma_px=float(model.sigma),
        tau=tau,
        tau_measured=tau_measured,
        spacing_px=float(spacing),
        point_density=float(density),
        rms_px=rms,
        warnings=warnings,
        move_max_px=float(end_moves.max()),
        move_mean_px=float(end_moves.mean()),
        turn_deg=turn,
        precision_px=precision,
        band_px=float(band_px),
    )


def snap_lines(image, segments, **options) -> list:
    """Snap several segments on one image (the image is converted to grey once).

    Args:
        image: as for :func:`snap_line`.
        segments: (N, 4) x1, y1, x2, y2 per line, pixels.
        **options: passed to :func:`snap_line`.
    Returns:
        A list of N items, each a SnapResult or the CalibrationError its line raised.
    """
    gray = luminance(image)
    out = []
    for seg in np.asarray(segments, dtype=float).reshape(-1, 4):
        try:
            out.append(snap_line(gray, seg, **options))
        except CalibrationError as err:
            out.append(err)
    return out
