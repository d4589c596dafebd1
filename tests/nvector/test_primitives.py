# SPDX-License-Identifier: GPL-3.0-or-later
"""Noise-free exactness of the nvector primitives (Eqs. 4-18, Appendix A, C)."""

import numpy as np
import pytest
from nvector_synth import manhattan_camera, project, random_rotation, scene_segments

from kanatani_addon.nvector import (
    CalibrationError,
    axis_angle_std_deg,
    blender_matrix_world,
    camera_position,
    common_intersection,
    endpoint_line_covariance,
    fit_line,
    focal_from_vanishing_points,
    focal_variance,
    frame_rotation_covariance,
    fuse_focal_lengths,
    image_point,
    line_nvector_from_endpoints,
    origin_distance,
    orthonormal_frame,
    point_nvectors,
    relative_motion,
    rescale_line_nvectors,
    rescale_point_nvectors,
)


def test_point_nvectors_are_viewing_rays():
    rng = np.random.default_rng(1)
    R, h, f, pp, _ = manhattan_camera(rng)
    X = rng.normal(size=(5, 3))
    px = project(R, h, f, pp, X)
    m = point_nvectors(px, pp, f)
    rays = (X - h) @ R
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    np.testing.assert_allclose(m, rays, atol=1e-12)
    for mi, pi in zip(m, px, strict=True):
        np.testing.assert_allclose(image_point(mi, pp, f), pi, rtol=1e-12)
        np.testing.assert_allclose(image_point(-mi, pp, f), pi, rtol=1e-12)
    assert image_point(np.array([1.0, 0.0, 0.0]), pp, f) is None


def test_rescaling_matches_recomputation_eq16():
    rng = np.random.default_rng(2)
    pp = np.array([640.0, 480.0])
    pts = rng.uniform(0, 1280, size=(6, 2))
    seg = rng.uniform(0, 1280, size=(6, 4))
    for f_old, f_new in [(1000.0, 1700.0), (2500.0, 800.0)]:
        np.testing.assert_allclose(
            rescale_point_nvectors(point_nvectors(pts, pp, f_old), f_old, f_new),
            point_nvectors(pts, pp, f_new),
            atol=1e-14,
        )
        np.testing.assert_allclose(
            rescale_line_nvectors(line_nvector_from_endpoints(seg, pp, f_old), f_old, f_new),
            line_nvector_from_endpoints(seg, pp, f_new),
            atol=1e-14,
        )


def test_line_nvector_is_orthogonal_to_its_points_and_signed_by_drawing_order():
    rng = np.random.default_rng(3)
    pp = np.array([400.0, 300.0])
    seg = rng.uniform(0, 800, size=(10, 4))
    n = line_nvector_from_endpoints(seg, pp, 900.0)
    m1 = point_nvectors(seg[:, :2], pp, 900.0)
    m2 = point_nvectors(seg[:, 2:], pp, 900.0)
    np.testing.assert_allclose(np.einsum("ni,ni->n", n, m1), 0, atol=1e-14)
    np.testing.assert_allclose(np.einsum("ni,ni->n", n, m2), 0, atol=1e-14)
    np.testing.assert_allclose(
        n, np.cross(m1, m2) / np.linalg.norm(np.cross(m1, m2), axis=1)[:, None], atol=1e-14
    )
    n_cov, V = endpoint_line_covariance(seg, pp, 900.0, 1.0)
    np.testing.assert_allclose(n_cov, n, atol=1e-14)
    # V[n] is tangent to the sphere at n (docs/paper-notes.md, erratum 4) and symmetric PSD of rank 2.
    np.testing.assert_allclose(np.einsum("nij,nj->ni", V, n), 0, atol=1e-18)
    assert np.all(np.linalg.eigvalsh(V)[:, 0] > -1e-20)


def test_fit_line_exact_and_noise_estimate():
    pp = np.array([320.0, 240.0])
    t = np.linspace(0, 1, 7)
    pts = np.column_stack([100 + 300 * t, 50 + 120 * t])
    fit = fit_line(pts, pp, 700.0, noise_px=0.5)
    n_ref = line_nvector_from_endpoints([[100, 50, 400, 170]], pp, 700.0)[0]
    np.testing.assert_allclose(fit.n, n_ref, atol=1e-13)
    np.testing.assert_allclose(fit.endpoints, [100, 50, 400, 170], atol=1e-10)
    assert fit.length == pytest.approx(np.hypot(300, 120))
    assert fit.gamma == pytest.approx(7 / np.hypot(300, 120))
    # Residuals alternate +-0.3 px perpendicular: eps^2 = 2 sum r^2 / (K - 2).
    nu = np.array([-120, 300]) / np.hypot(300, 120)
    r = 0.3 * (-1.0) ** np.arange(7)
    fit2 = fit_line(pts + r[:, None] * nu, pp, 700.0)
    assert fit2.eps == pytest.approx(np.sqrt(2 * np.sum((r - r.mean()) ** 2) / 5), rel=1e-2)
    with pytest.raises(CalibrationError):
        fit_line(pts[:2], pp, 700.0)
    with pytest.raises(CalibrationError):
        fit_line(np.ones((4, 2)), pp, 700.0)


def test_appendix_a2_limit_uniform_edge_points_at_principal_point():
    """General form equals Eq. (A.2) for uniform points on a line through the principal point."""
    pp = np.array([0.0, 0.0])
    f, w, K, eps = 800.0, 200.0, 201, 0.7
    s = np.linspace(-w / 2, w / 2, K)
    ang = 0.4
    pts = np.column_stack([s * np.cos(ang), s * np.sin(ang)])
    fit = fit_line(pts, pp, f, noise_px=eps)
    gamma = (K - 1) / w  # points per unit length for the discrete sum of s^2 ~ gamma w^3 / 12
    mG = np.array([0.0, 0.0, 1.0])
    u = np.cross(fit.n, mG)
    u /= np.linalg.norm(u)
    VA2 = eps**2 / (2 * gamma * w) * (12 / w**2 * np.outer(u, u) + np.outer(mG, mG) / f**2)
    # Discrete vs continuous moments differ by O(1/K).
    np.testing.assert_allclose(fit.V, VA2 * (K - 1) / K, rtol=0.02, atol=1e-3 * np.abs(VA2).max())


def test_vanishing_points_and_focal_are_exact():
    rng = np.random.default_rng(4)
    for _ in range(20):
        R, h, f, pp, _ = manhattan_camera(rng)
        segs = [scene_segments(R, h, f, pp, k, 4, rng) for k in range(3)]
        f_hat = 1000.0
        ms = []
        for k in range(3):
            n, V = endpoint_line_covariance(segs[k], pp, f_hat, 1.0)
            inter = common_intersection(n, V)
            ms.append(inter.m)
            true = rescale_point_nvectors(R[k], f, f_hat)
            assert min(np.abs(inter.m - true).max(), np.abs(inter.m + true).max()) < 1e-10
            assert inter.residual < 1e-20 * inter.weights.sum()
        for a, b in [(0, 1), (1, 2), (0, 2)]:
            assert focal_from_vanishing_points(ms[a], ms[b], f_hat) == pytest.approx(f, rel=1e-10)


def test_uniform_weighting_and_covariance_without_V():
    rng = np.random.default_rng(5)
    R, h, f, pp, _ = manhattan_camera(rng)
    seg = scene_segments(R, h, f, pp, 0, 5, rng)
    n, V = endpoint_line_covariance(seg, pp, f, 1.0)
    a = common_intersection(n, V, weighting="uniform")
    b = common_intersection(n, None)
    c = common_intersection(n, V)
    for x in (a, b, c):
        assert min(np.abs(x.m - R[0]).max(), np.abs(x.m + R[0]).max()) < 1e-10
        assert np.all(np.isfinite(x.covariance))
        np.testing.assert_allclose(x.covariance @ x.m, 0, atol=1e-8 * np.abs(x.covariance).max())
    np.testing.assert_allclose(a.weights, 1.0)


def test_vanishing_point_at_infinity():
    pp = np.array([500.0, 400.0])
    seg = np.array([[100, 100, 900, 100], [100, 300, 900, 300], [100, 700, 900, 700.0]])
    n, V = endpoint_line_covariance(seg, pp, 1000.0, 1.0)
    inter = common_intersection(n, V)
    np.testing.assert_allclose(np.abs(inter.m), [1, 0, 0], atol=1e-14)
    assert image_point(inter.m, pp, 1000.0) is None
    m2 = point_nvectors([[500.0, -3000.0]], pp, 1000.0)[0]
    with pytest.raises(CalibrationError, match="undetermined"):
        focal_from_vanishing_points(inter.m, m2, 1000.0)


def test_no_real_focal_length_is_an_error():
    pp = np.array([0.0, 0.0])
    m1 = point_nvectors([[1000.0, 0.0]], pp, 1000.0)[0]
    m2 = point_nvectors([[1000.0, 200.0]], pp, 1000.0)[0]
    with pytest.raises(CalibrationError, match="not orthogonal for any focal length"):
        focal_from_vanishing_points(m1, m2, 1000.0)


def test_focal_variance_and_fusion():
    pp = np.array([0.0, 0.0])
    f = 1000.0
    m1 = point_nvectors([[800.0, 100.0]], pp, f)[0]
    m2 = point_nvectors([[-f * f / 800.0 * 1.0, 0.0]], pp, f)[0]
    V = 1e-6 * np.eye(3)
    v = focal_variance(m1, V, m2, V, f)
    expected = f**2 / 4 * (m2 @ V @ m2 + m1 @ V @ m1) / (m1[2] * m2[2]) ** 2
    assert v == pytest.approx(expected)
    fb, vb, vp = fuse_focal_lengths([1000.0, 1010.0], [4.0, 16.0])
    assert fb == pytest.approx((1000 / 4 + 1010 / 16) / (1 / 4 + 1 / 16))
    assert vb == pytest.approx(1 / (1 / 4 + 1 / 16))
    assert vp == pytest.approx(((1000 - fb) ** 2 / 16 + (1010 - fb) ** 2 / 256) / (1 / 4 + 1 / 16) ** 2)
    with pytest.raises(CalibrationError):
        fuse_focal_lengths([1.0], [0.0])


def test_orthonormal_frame_appendix_c():
    rng = np.random.default_rng(6)
    for _ in range(10):
        R = random_rotation(rng)
        if np.linalg.det(R) < 0:
            R[2] *= -1
        E = orthonormal_frame(R[0], np.eye(3), R[1], 2 * np.eye(3))
        np.testing.assert_allclose(E, R, atol=1e-12)
        m1 = R[0] + 0.05 * rng.normal(size=3)
        m2 = R[1] + 0.05 * rng.normal(size=3)
        m1 /= np.linalg.norm(m1)
        m2 /= np.linalg.norm(m2)
        E = orthonormal_frame(m1, np.eye(3), m2, np.eye(3))
        np.testing.assert_allclose(E @ E.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(E) == pytest.approx(1.0)
        # Equal isotropic weights: the symmetric construction of Eq. (A.9).
        s = (m1 + m2) / np.linalg.norm(m1 + m2)
        d = (m1 - m2) / np.linalg.norm(m1 - m2)
        np.testing.assert_allclose(E[0], (s + d) / np.sqrt(2), atol=1e-12)
        np.testing.assert_allclose(E[1], (s - d) / np.sqrt(2), atol=1e-12)


def test_orthonormal_frame_of_nearly_parallel_directions_is_orthonormal():
    # two sets whose vanishing points (nearly) coincide: the part of m2 across m1 is 1e-4..1e-10 of it,
    # and the frame must still be a rotation to rounding (hypothesis found 1e-7 off with m2 ~ -m1)
    rng = np.random.default_rng(11)
    for gap in (1e-4, 1e-6, 1e-8, 1e-10):
        for sign in (1.0, -1.0):
            m1 = rng.normal(size=3)
            m1 /= np.linalg.norm(m1)
            across = np.cross(m1, rng.normal(size=3))
            m2 = sign * m1 + gap * across / np.linalg.norm(across)
            m2 /= np.linalg.norm(m2)
            E = orthonormal_frame(m1, np.eye(3), m2, 3 * np.eye(3))
            np.testing.assert_allclose(E @ E.T, np.eye(3), atol=1e-14)
            assert np.linalg.det(E) == pytest.approx(1.0, abs=1e-14)


def test_frame_rotation_covariance_by_monte_carlo():
    rng = np.random.default_rng(7)
    R = random_rotation(rng)
    if np.linalg.det(R) < 0:
        R[2] *= -1
    V1 = np.diag([1.0, 4.0, 2.0]) * 1e-6
    V2 = np.diag([3.0, 1.0, 1.0]) * 1e-6
    P1 = np.eye(3) - np.outer(R[0], R[0])
    P2 = np.eye(3) - np.outer(R[1], R[1])
    V1 = P1 @ V1 @ P1
    V2 = P2 @ V2 @ P2
    C = frame_rotation_covariance(R, V1, V2)
    L1 = np.linalg.cholesky(V1 + 1e-18 * np.eye(3))
    L2 = np.linalg.cholesky(V2 + 1e-18 * np.eye(3))
    ws = []
    for _ in range(3000):
        m1 = R[0] + L1 @ rng.normal(size=3)
        m2 = R[1] + L2 @ rng.normal(size=3)
        E = orthonormal_frame(m1 / np.linalg.norm(m1), V1, m2 / np.linalg.norm(m2), V2)
        D = R.T @ E - np.eye(3)
        ws.append([D[2, 1] - D[1, 2], D[0, 2] - D[2, 0], D[1, 0] - D[0, 1]])
    ws = np.array(ws) / 2
    # E rows e_k = R_k + w x R_k: R^T E - I = [w]x^T in camera coordinates.
    emp = np.cov(-ws.T)
    std_pred = axis_angle_std_deg(R, C)
    std_emp = axis_angle_std_deg(R, emp)
    np.testing.assert_allclose(std_emp, std_pred, rtol=0.1)


def test_pose_eq5_eq9_and_motion_eq8():
    rng = np.random.default_rng(8)
    R, h, f, pp, _ = manhattan_camera(rng)
    origin = np.zeros(3)
    Q = np.array([1.5, -0.7, 0.0])
    m_o = point_nvectors(project(R, h, f, pp, origin[None]), pp, f)[0]
    m_q = point_nvectors(project(R, h, f, pp, Q[None]), pp, f)[0]
    r0 = origin_distance(m_o, m_q, R[2], np.linalg.norm(Q))
    assert r0 == pytest.approx(np.linalg.norm(h), rel=1e-12)
    np.testing.assert_allclose(camera_position(R, m_o, r0), h, rtol=1e-12)
    R2, h2, *_ = manhattan_camera(rng)
    Rt, ht = relative_motion(R, h, R2, h2)
    # Eq. (8): the second camera's axes and position expressed in the first camera's frame.
    np.testing.assert_allclose(Rt, R.T @ R2, atol=1e-14)
    np.testing.assert_allclose(R @ ht + h, h2, atol=1e-12)
    M = blender_matrix_world(R, h)
    # Blender camera looks along local -Z: that is the camera z axis, R[:, 2] in scene coordinates.
    np.testing.assert_allclose(M[:3, :3] @ [0, 0, -1], R[:, 2], atol=1e-14)
    np.testing.assert_allclose(M[:3, :3] @ [0, 1, 0], -R[:, 1], atol=1e-14)
    np.testing.assert_allclose(M[:3, 3], h)
