# SPDX-License-Identifier: GPL-3.0-or-later
"""An undistorted (pinhole) copy of a photo with known radial lens distortion (beyond the paper).

A result solved with ``lens_distortion`` (distortion.py) describes the pinhole camera that sees the
UNDISTORTED image: the photo's pixel at u_d is seen by the pinhole camera at u, where

    u_d = c + f x_d,   x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6),   x = (u - c) / f,   r = |x|

(c the principal point, the centre of distortion; f the focal length in pixels). The undistorted image has
the photo's size, principal point and focal length; its pixel at u takes the photo's value at u_d: for
every output pixel centre the forward polynomial gives where to look (no inversion needed), and the photo is
sampled there bilinearly. A Blender camera from the result then matches this image pixel for pixel.

Pixels follow the project's convention: row 0 at the top, the centre of pixel (i, j) at (j + 0.5, i + 0.5).
Output pixels whose source lies outside the photo (beyond its border, not merely beyond the outermost pixel
centres) are 0 in every channel: transparent black for RGBA. Work is done in chunks of rows, so a 12 MP
photo needs only a few tens of megabytes beyond the input and output arrays.
"""

from __future__ import annotations

import math

import numpy as np

from .distortion import distort_pixels, parse_lens_distortion
from .errors import CalibrationError

# Output pixels per chunk: the coordinate and weight arrays of a chunk are ~10 float64 arrays of this size.
CHUNK_PIXELS = 1 << 19


def sample_bilinear(image, x, y):
    """Bilinear samples of an image at pixel positions (project convention).

    image: (H, W) or (H, W, C) array; x, y: arrays of one shape S, pixels (x right, y down, pixel centres
    at +0.5). Returns (S) or (S, C) float32 (float64 for a float64 image). Between the outermost pixel
    centres and the image border the edge pixels are repeated; positions outside the image (x < 0, x > W,
    y < 0, y > H, or not finite) give 0.
    """
    img = np.asarray(image)
    if img.ndim not in (2, 3) or img.shape[0] < 1 or img.shape[1] < 1:
        raise CalibrationError("The image to sample must be an (H, W) or (H, W, C) array of pixels.")
    h, w = img.shape[:2]
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    with np.errstate(invalid="ignore"):
        inside = (x >= 0.0) & (x <= w) & (y >= 0.0) & (y <= h)
    # continuous column / row of the pixel centres, clamped to the outermost centres (edge repeat)
    col = np.clip(np.where(inside, x, 0.5) - 0.5, 0.0, w - 1.0)
    row = np.clip(np.where(inside, y, 0.5) - 0.5, 0.0, h - 1.0)
    j0 = np.minimum(col.astype(np.intp), max(w - 2, 0))
    i0 = np.minimum(row.astype(np.intp), max(h - 2, 0))
    dtype = np.float64 if img.dtype == np.float64 else np.float32
    fx = (col - j0).astype(dtype)
    fy = (row - i0).astype(dtype)
    # one flat gather per corner: (N,) indices into the (H W, C) pixel rows
    flat = img.reshape(h * w, -1)
    idx = i0 * w + j0
    dj = 1 if w > 1 else 0
    di = w if h > 1 else 0
    wx = fx.reshape(-1, 1)
    wy = fy.reshape(-1, 1)
    idx = idx.reshape(-1)
    top = flat[idx] * (1 - wx) + flat[idx + dj] * wx
    bottom = flat[idx + di] * (1 - wx) + flat[idx + di + dj] * wx
    out = (top + (bottom - top) * wy).astype(dtype, copy=False)
    out[~inside.reshape(-1)] = 0
    shape = x.shape + img.shape[2:]
    return out.reshape(shape)


def _lens(principal_point, focal_px, coefficients):
    c = np.asarray(principal_point, dtype=float).reshape(-1)
    if c.shape != (2,) or not np.all(np.isfinite(c)):
        raise CalibrationError("The principal point must be two finite pixel coordinates [cx, cy].")
    try:
        f = float(focal_px)
    except (TypeError, ValueError):
        f = math.nan
    if not (math.isfinite(f) and f > 0.0):
        raise CalibrationError("Undistorting the photo needs a positive focal length in pixels.")
    if isinstance(coefficients, dict):
        k = parse_lens_distortion({n: coefficients.get(n, 0.0) for n in ("k1", "k2", "k3")})
    else:
        k = parse_lens_distortion(dict(zip(("k1", "k2", "k3"), coefficients, strict=False)))
    return c, f, k


def source_positions(size, principal_point, focal_px, coefficients, rows=None):
    """Where each pixel of the undistorted image is found in the photo: (x_d, y_d), each (R, W) pixels.

    size: (W, H) of both images; rows: the output rows (default all), as a range or int array.
    """
    w, h = (int(v) for v in size)
    c, f, k = _lens(principal_point, focal_px, coefficients)
    rows = np.arange(h) if rows is None else np.asarray(rows)
    xs = np.arange(w) + 0.5
    grid_x, grid_y = np.meshgrid(xs, rows + 0.5)
    if k is None:
        return grid_x, grid_y
    pts = np.stack([grid_x.ravel(), grid_y.ravel()], axis=1)
    d = distort_pixels(pts, c, f, k)
    return d[:, 0].reshape(grid_x.shape), d[:, 1].reshape(grid_x.shape)


def undistort_image(image, principal_point, focal_px, coefficients, chunk_pixels=CHUNK_PIXELS):
    """The undistorted copy of a photo (module docstring), at the photo's size.

    image: (H, W) or (H, W, C) pixels of the photo (row 0 at the top; any number of channels, e.g. RGBA);
    principal_point: (2,) pixels, the centre of distortion; focal_px: f in pixels (the solved one: the
    polynomial is normalised by it); coefficients: (k1, k2, k3) or a dict with them (a result's
    "lens_distortion"). Returns a new float32 array of the image's shape (float64 for float64 input);
    pixels whose source lies outside the photo are 0. Zero coefficients give a copy of the photo.
    Raises CalibrationError for an unusable lens or image.
    """
    img = np.asarray(image)
    if img.ndim not in (2, 3) or img.shape[0] < 1 or img.shape[1] < 1:
        raise CalibrationError("The photo to undistort must be an (H, W) or (H, W, C) array of pixels.")
    if not np.issubdtype(img.dtype, np.floating):
        img = img.astype(np.float32)
    h, w = img.shape[:2]
    c, f, k = _lens(principal_point, focal_px, coefficients)
    dtype = np.float64 if img.dtype == np.float64 else np.float32
    if k is None:
        return img.astype(dtype, copy=True)
    out = np.empty(img.shape, dtype=dtype)
    step = max(1, int(chunk_pixels) // max(w, 1))
    for r0 in range(0, h, step):
        rows = np.arange(r0, min(r0 + step, h))
        xd, yd = source_positions((w, h), c, f, k, rows)
        out[r0 : r0 + len(rows)] = sample_bilinear(img, xd, yd)
    return out
