# SPDX-License-Identifier: GPL-3.0-or-later
"""Dev-only stand-in for segments.detect_segments: OpenCV's LSD plus sub-pixel edge points.

Used by the benchmark (as a comparison) and the tests of line_sets.py; never by the add-on. The edge points
are measured, not invented: every pixel step along an LSD segment, the image gradient along the segment's
normal is sampled at 0.25 px steps over +-2 px (bilinear on a lightly smoothed image) and the peak of its
magnitude is located by a parabola through the three samples around the maximum.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kanatani_addon.nvector.edges import sample_bilinear


@dataclass
class StandinSegments:
    endpoints: np.ndarray  # (N, 2, 2) pixels, project convention
    points: list  # N arrays (M_i, 2)
    log_nfa: np.ndarray  # (N,)
    polarity: np.ndarray  # (N,) int8


def lsd_segments(gray, min_length_px=8.0):
    """gray: (H, W) float in 0..1. Returns StandinSegments."""
    import cv2

    g8 = np.clip(gray * 255.0 + 0.5, 0, 255).astype(np.uint8)
    lsd = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD)
    lines, _, _, nfa = lsd.detect(g8)
    if lines is None:
        return StandinSegments(np.zeros((0, 2, 2)), [], np.zeros(0), np.zeros(0, np.int8))
    seg = lines.reshape(-1, 2, 2).astype(float) + 0.5  # OpenCV pixel centres at integers
    L = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)
    keep = L >= min_length_px
    seg, L = seg[keep], L[keep]
    smooth = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 0.8)
    offs = np.arange(-2.0, 2.0001, 0.25)
    points, pol = [], []
    for (p, q), length in zip(seg, L, strict=True):
        t = (q - p) / length
        nu = np.array([-t[1], t[0]])
        n = max(3, int(length) - 1)
        s = np.linspace(0.5, length - 0.5, n)
        base = p + s[:, None] * t
        xy = base[:, None, :] + offs[None, :, None] * nu
        # derivative along the normal by central differences of bilinear samples
        h = 0.5
        v1 = sample_bilinear(smooth, xy[..., 0] + h * nu[0], xy[..., 1] + h * nu[1])
        v0 = sample_bilinear(smooth, xy[..., 0] - h * nu[0], xy[..., 1] - h * nu[1])
        gr = (v1 - v0) / (2 * h)
        sign = np.sign(np.sum(gr))
        mag = gr * (sign if sign != 0 else 1.0)
        k = np.clip(np.argmax(mag, axis=1), 1, len(offs) - 2)
        i = np.arange(n)
        a, b, c = mag[i, k - 1], mag[i, k], mag[i, k + 1]
        den = a - 2 * b + c
        with np.errstate(divide="ignore", invalid="ignore"):
            d = np.where(den < 0, 0.5 * (a - c) / den, 0.0)
        ok = (b > 0.02) & (np.abs(d) <= 1.0)
        off = offs[k] + d * 0.25
        pts = base + off[:, None] * nu
        pts = pts[ok]
        if len(pts) < 3:
            pts = np.array([p, 0.5 * (p + q), q])
        points.append(pts)
        pol.append(1 if sign >= 0 else -1)
    nfa = np.asarray(nfa, float).reshape(-1)[keep] if nfa is not None else np.zeros(len(seg))
    return StandinSegments(seg, points, nfa, np.asarray(pol, np.int8))
