# SPDX-License-Identifier: GPL-3.0-or-later
"""The snap through the lens (nvector/lens_snap.py): a long straight scene edge near the border of a photo
with k1 = -0.12 is one curved line whose edge points lie on the true curve; the straight-line snap
(edges.py) splits, rejects or misplaces it."""

import math

import numpy as np
import pytest

from kanatani_addon.nvector.distortion import distort_pixels, undistort_pixels
from kanatani_addon.nvector.edges import snap_line
from kanatani_addon.nvector.errors import CalibrationError
from kanatani_addon.nvector.lens_snap import distortion_jacobian, snap_line_lens

W, H = 1280, 960
PP = np.array([640.0, 480.0])
F = 1100.0
K = (-0.12, 0.0, 0.0)
BLUR = 0.8  # px, Gaussian edge spread in the photo
erf = np.frompyfunc(math.erf, 1, 1)  # no scipy: the Blender tests import this module in a real Blender


def render_edge(line_u, k=K, noise=0.01, seed=3):
    """A photo with a blurred step along the image of the straight undistorted line a x + b y + c = 0
    (undistorted pixels): each pixel's value follows its distance from the curve in photo pixels."""
    y, x = np.mgrid[0:H, 0:W] + 0.5
    pts = np.stack([x.ravel(), y.ravel()], axis=1)
    u = undistort_pixels(pts, PP, F, k)
    J = distortion_jacobian(u, PP, F, k)
    t = np.array([-line_u[1], line_u[0]])
    Jt = J @ t
    det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
    d_photo = (u @ line_u[:2] + line_u[2]) * det / np.hypot(Jt[:, 0], Jt[:, 1])
    value = 0.25 + 0.5 * 0.5 * (1.0 + erf(d_photo / (math.sqrt(2.0) * BLUR)).astype(float))
    img = value.reshape(H, W) + np.random.default_rng(seed).normal(0.0, noise, (H, W))
    return img.astype(np.float32)


def line_through(p, q):
    d = (q - p) / np.linalg.norm(q - p)
    n = np.array([-d[1], d[0]])
    return np.array([n[0], n[1], -n @ p])


def curve_distance(points, line_u, k=K):
    """Distance (photo px, first order) of photo points from the image of the undistorted line."""
    u = undistort_pixels(points, PP, F, k)
    J = distortion_jacobian(u, PP, F, k)
    t = np.array([-line_u[1], line_u[0]])
    Jt = J @ t
    det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
    return (u @ line_u[:2] + line_u[2]) * det / np.hypot(Jt[:, 0], Jt[:, 1])


# a long edge near the top border: undistorted from (-40, 10) to (1320, 40), bent by ~20 px in the photo
Q1, Q2 = np.array([-60.0, 5.0]), np.array([1340.0, 45.0])
LINE = line_through(Q1, Q2)


@pytest.fixture(scope="module")
def photo():
    return render_edge(LINE)


def marked_segment():
    """The user's mark: the chord between two points of the curve near the photo's left and right ends."""
    ends_u = np.array([Q1 + 0.06 * (Q2 - Q1), Q1 + 0.94 * (Q2 - Q1)])
    ends = distort_pixels(ends_u, PP, F, K)
    return ends.reshape(-1), ends_u


def test_the_render_bends_the_edge_by_many_pixels_from_its_chord():
    seg, ends_u = marked_segment()
    mid = distort_pixels(0.5 * (ends_u[0] + ends_u[1])[None], PP, F, K)[0]
    p, q = seg[:2], seg[2:]
    n = np.array([-(q - p)[1], (q - p)[0]]) / np.linalg.norm(q - p)
    sagitta = abs((mid - p) @ n)
    assert sagitta > 10.0  # far beyond the snap's 6 px band


def test_the_lens_snap_finds_one_line_whose_points_lie_on_the_curve(photo):
    seg, _ = marked_segment()
    r = snap_line_lens(photo, seg, PP, F, K, band_px=6.0)
    inl = r.inlier_points
    assert len(inl) > 0.9 * len(r.edge_points) and len(inl) > 500  # edges.py takes at most 600 profiles
    span = np.ptp(inl[:, 0])
    assert span > 0.8 * np.ptp(seg[[0, 2]])  # the whole edge, not a piece
    err = curve_distance(inl, LINE)
    assert np.abs(np.mean(err)) < 0.05 and np.sqrt(np.mean(err**2)) < 0.1
    # the fitted undistorted line is the scene line's (both ends within 0.1 px)
    ends_u = np.array([Q1 + 0.1 * (Q2 - Q1), Q1 + 0.9 * (Q2 - Q1)])
    assert np.all(np.abs(ends_u @ r.line[:2] + r.line[2]) < 0.1)
    # the reported residuals are the points' distances from the fitted curve, in photo pixels
    assert np.allclose(r.residuals, r.distance(r.edge_points), atol=1e-6)
    assert r.rms_px == pytest.approx(np.sqrt(np.sum(r.residuals[r.inliers] ** 2) / (len(inl) - 2)), rel=1e-9)
    assert 0.005 < r.rms_px < 0.2 and r.kind == "step"
    # the endpoints are on the curve, near the marked ones
    ends = r.endpoints.reshape(2, 2)
    assert np.all(np.abs(curve_distance(ends, r.line)) < 1e-6)
    assert np.all(np.hypot(*(ends - seg.reshape(2, 2)).T) < 1.0)


def test_the_problem_points_undistort_to_a_straight_line_with_the_strips_scatter(photo):
    seg, _ = marked_segment()
    r = snap_line_lens(photo, seg, PP, F, K)
    line = r.problem_line()
    pts_u = undistort_pixels(np.asarray(line["edge_points"]), PP, F, K)
    strip_pts = np.asarray(r.strip.problem_line()["edge_points"])
    # the undistorted problem points are the strip's, rotated and scaled by h (exactly, to 1e-9)
    d_u = np.linalg.norm(pts_u[1:] - pts_u[:-1], axis=1)
    d_s = np.linalg.norm(strip_pts[1:] - strip_pts[:-1], axis=1)
    assert np.allclose(d_u, r.step_px * d_s, rtol=1e-9, atol=1e-9)
    # a problem of such lines with the lens solves (it undistorts them back to straight lines)
    assert len(line["edge_points"]) >= 8 and len(line["endpoints"]) == 4


def test_without_the_lens_the_same_mark_is_rejected_or_misplaced(photo):
    seg, _ = marked_segment()
    try:
        r = snap_line(photo, seg, band_px=6.0)
    except CalibrationError:
        return  # rejected
    err = curve_distance(r.inlier_points, LINE)
    found = len(r.inlier_points) / max(len(r.edge_points), 1)
    # a piece of the edge, or a straight line through a curve: far worse than the lens snap
    assert np.ptp(r.inlier_points[:, 0]) < 0.6 * np.ptp(seg[[0, 2]]) or found < 0.7 or np.abs(err).max() > 1.0


def test_a_pinhole_lens_gives_the_plain_snap_on_a_straight_edge():
    line = line_through(np.array([100.0, 300.0]), np.array([1100.0, 380.0]))
    img = render_edge(line, k=(0.0, 0.0, 0.0), noise=0.005)
    seg = [150.0, 300.0 + 80 * 0.05 + 0.8, 1050.0, 300.0 + 80 * 0.95 - 0.6]
    lens = snap_line_lens(img, seg, PP, F, (0.0, 0.0, 0.0))
    plain = snap_line(img, seg)
    assert lens.step_px == 1.0
    # the same edge to a few hundredths of a pixel (the strip resamples the photo once)
    xs = np.array([300.0, 900.0])
    y_lens = -(lens.line[0] * xs + lens.line[2]) / lens.line[1]
    y_plain = -(plain.line[0] * xs + plain.line[2]) / plain.line[1]
    assert np.abs(y_lens - y_plain).max() < 0.05
    assert lens.rms_px == pytest.approx(plain.rms_px, rel=0.3)


def test_the_strip_follows_the_snaps_precision_option(photo):
    seg, _ = marked_segment()
    r = snap_line_lens(photo, seg, PP, F, K, precision_px=4.0)
    assert np.sqrt(np.mean(curve_distance(r.inlier_points, LINE) ** 2)) < 0.1


def test_bad_input_gets_a_sentence(photo):
    seg, _ = marked_segment()
    with pytest.raises(CalibrationError, match="positive focal length"):
        snap_line_lens(photo, seg, PP, 0.0, K)
    with pytest.raises(CalibrationError, match="four finite numbers"):
        snap_line_lens(photo, [1.0, 2.0, np.nan, 3.0], PP, F, K)
    with pytest.raises(CalibrationError, match="outside the image"):
        snap_line_lens(photo, [200.0, -60.0, 1000.0, -40.0], PP, F, K)
    with pytest.raises(CalibrationError):
        snap_line_lens(photo, [600.0, 480.0, 603.0, 481.0], PP, F, K)  # too short
