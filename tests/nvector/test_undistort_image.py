# SPDX-License-Identifier: GPL-3.0-or-later
"""The undistorted copy of a photo (nvector/undistort_image.py): bilinear remap through the forward
polynomial of distortion.py, at the photo's size."""

import numpy as np
import pytest

from kanatani_addon.nvector.distortion import distort_pixels, undistort_pixels
from kanatani_addon.nvector.errors import CalibrationError
from kanatani_addon.nvector.undistort_image import sample_bilinear, source_positions, undistort_image

SIZE = (160, 120)
PP = np.array([80.0, 60.0])
F = 150.0
K = (-0.12, 0.0, 0.0)


def linear_photo(a=0.3, b=-0.2, c=0.1, channels=None):
    """A photo whose values are an affine function of the pixel position: bilinear sampling is exact."""
    w, h = SIZE
    x, y = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    v = (c + a * x / w + b * y / h).astype(np.float64)
    if channels is None:
        return v
    return np.stack([v * (i + 1) for i in range(channels)], axis=-1)


def test_bilinear_samples_an_affine_image_exactly_and_follow_the_pixel_convention():
    img = linear_photo()
    x = np.array([0.5, 1.0, 37.25, 80.0, 159.5])
    y = np.array([0.5, 2.75, 11.5, 60.0, 119.5])
    w, h = SIZE
    expect = 0.1 + 0.3 * x / w - 0.2 * y / h
    assert np.allclose(sample_bilinear(img, x, y), expect, atol=1e-12)
    # pixel centres give the pixel's value
    assert sample_bilinear(img, np.array([3.5]), np.array([7.5]))[0] == img[7, 3]


def test_bilinear_repeats_the_edge_inside_the_border_and_gives_zero_outside():
    img = linear_photo(channels=4)
    v = sample_bilinear(img, np.array([0.1, 159.9, -0.01, 160.01, 5.0, np.nan]), np.array([5.5] * 6))
    assert np.array_equal(v[0], img[5, 0]) and np.array_equal(v[1], img[5, 159])
    assert np.all(v[2:4] == 0.0) and np.all(v[5] == 0.0)
    assert v.shape == (6, 4)


def test_each_output_pixel_takes_the_photo_at_its_distorted_position():
    img = linear_photo(channels=3)
    out = undistort_image(img, PP, F, K, chunk_pixels=1000)  # many chunks
    assert out.shape == img.shape and out.dtype == np.float64
    w, h = SIZE
    xd, yd = source_positions(SIZE, PP, F, K)
    inside = (xd >= 0.5) & (xd <= w - 0.5) & (yd >= 0.5) & (yd <= h - 0.5)
    expect = 0.1 + 0.3 * xd / w - 0.2 * yd / h
    for ch in range(3):
        assert np.allclose(out[..., ch][inside], (ch + 1) * expect[inside], atol=1e-12)
    # the centre is fixed, and barrel distortion pulls the source of the corners inwards (all inside)
    assert inside.all()


def test_a_photo_point_lands_where_the_pinhole_camera_sees_it():
    """A bright dot at a photo position appears in the undistorted image at its undistorted position."""
    w, h = 400, 300
    pp, f = np.array([200.0, 150.0]), 380.0
    k = (-0.15, 0.02, 0.0)
    x, y = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    target_u = np.array([[350.0, 40.0]])  # near a corner, where the lens moves points most
    target_d = distort_pixels(target_u, pp, f, k)[0]
    photo = np.exp(-((x - target_d[0]) ** 2 + (y - target_d[1]) ** 2) / (2 * 2.0**2)).astype(np.float32)
    out = undistort_image(photo, pp, f, k)
    assert out.dtype == np.float32
    weights = out * (out > 0.05 * out.max())
    centroid = np.array([(weights * x).sum(), (weights * y).sum()]) / weights.sum()
    moved = np.hypot(*(target_u[0] - target_d))
    assert moved > 5.0
    assert np.hypot(*(centroid - target_u[0])) < 0.1
    assert np.allclose(undistort_pixels(target_d[None], pp, f, k)[0], target_u[0], atol=1e-9)


def test_pincushion_leaves_the_corners_without_a_source_transparent():
    img = np.ones(SIZE[::-1] + (4,), dtype=np.float32)
    out = undistort_image(img, PP, F, {"k1": 0.3, "k2": 0.0, "k3": 0.0})
    assert np.all(out[0, 0] == 0.0) and np.all(out[-1, -1] == 0.0)
    assert np.all(out[60, 80] == 1.0)


def test_no_lens_gives_a_copy_and_bad_lenses_a_sentence():
    img = linear_photo().astype(np.float32)
    out = undistort_image(img, PP, F, (0.0, 0.0, 0.0))
    assert np.array_equal(out, img) and out is not img
    with pytest.raises(CalibrationError, match="positive focal length"):
        undistort_image(img, PP, 0.0, K)
    with pytest.raises(CalibrationError, match="finite number"):
        undistort_image(img, PP, F, (np.nan, 0.0, 0.0))
    with pytest.raises(CalibrationError, match="principal point"):
        undistort_image(img, (1.0,), F, K)
    with pytest.raises(CalibrationError, match="array of pixels"):
        undistort_image(np.zeros(5), PP, F, K)
