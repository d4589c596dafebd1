# SPDX-License-Identifier: GPL-3.0-or-later
"""Optimal orthonormal frame from two noisy directions (Appendix C) and its first-order uncertainty.

Vectors are in the camera frame (x right, y down, z forward). The frame is returned as a (3, 3) array whose
ROWS are e1, e2, e3: that is the paper's rotation R of Eq. (4).
"""

import math

import numpy as np

from . import vec3
from .vec3 import cross_arrays


def orthonormal_frame(m1, V1, m2, V2):
    """Right-handed orthonormal {e1, e2, e3} with e1 ~ m1 and e2 ~ m2, Appendix C (Eqs. A.6-A.8).

    m1, m2: (3,) unit vectors (not parallel); V1, V2: (3, 3) covariances. Appendix C takes the SVD
    M = [m1 / tr V1, m2 / tr V2, 0] = V L U^T and (e1, e2, e3) = V U^T, the rotation maximising
    w1 (e1, m1) + w2 (e2, m2) with w_k = 1 / tr V_k. The third column of M is zero, so e1 and e2 lie in the
    plane of m1 and m2 and the maximiser has a closed form there, which we use (tests check it against the
    SVD): with p = m1, q the unit vector in the plane orthogonal to p on m2's side, m2 = c p + s q,
    e1 = cos t p + sin t q, e2 = -sin t p + cos t q, t = atan2(-w2 c, w1 + w2 s). The free third singular
    pair is fixed by e3 = e1 x e2, which makes the frame right-handed (docs/paper-notes.md, erratum 6).
    Returns (3, 3) rows e1, e2, e3.
    """
    w1, w2 = _weights(V1, V2)
    m1 = np.asarray(m1, dtype=float)
    m2 = np.asarray(m2, dtype=float)
    return np.array(
        orthonormal_frame_py(
            (float(m1[0]), float(m1[1]), float(m1[2])), (float(m2[0]), float(m2[1]), float(m2[2])), w1, w2
        )
    )


def orthonormal_frame_py(m1, m2, w1, w2):
    """orthonormal_frame on 3-tuples with the weights w1 = 1 / tr V1, w2 = 1 / tr V2; returns the rows
    (e1, e2, e3) as 3-tuples."""
    p1, p2, p3 = m1
    k = 1.0 / math.sqrt(p1 * p1 + p2 * p2 + p3 * p3)
    p1, p2, p3 = p1 * k, p2 * k, p3 * k
    r1, r2, r3 = m2
    k = 1.0 / math.sqrt(r1 * r1 + r2 * r2 + r3 * r3)
    r1, r2, r3 = r1 * k, r2 * k, r3 * k
    c = p1 * r1 + p2 * r2 + p3 * r3
    q1, q2, q3 = r1 - c * p1, r2 - c * p2, r3 - c * p3
    s = math.sqrt(q1 * q1 + q2 * q2 + q3 * q3)
    q1, q2, q3 = q1 / s, q2 / s, q3 / s
    if s < 1e-3:
        # m2 nearly along +-m1: r - c p cancels, and q keeps a component along p of about eps / s (1e-7
        # for sets 1e-9 rad from parallel), so e1 and e2 would not be orthogonal. One more Gram-Schmidt
        # step removes it (the residual after it is eps / s times smaller).
        d = p1 * q1 + p2 * q2 + p3 * q3
        q1, q2, q3 = q1 - d * p1, q2 - d * p2, q3 - d * p3
        k = 1.0 / math.sqrt(q1 * q1 + q2 * q2 + q3 * q3)
        q1, q2, q3 = q1 * k, q2 * k, q3 * k
    t = math.atan2(-w2 * c, w1 + w2 * s)
    ct, st = math.cos(t), math.sin(t)
    e1 = (ct * p1 + st * q1, ct * p2 + st * q2, ct * p3 + st * q3)
    e2 = (ct * q1 - st * p1, ct * q2 - st * p2, ct * q3 - st * p3)
    return (e1, e2, vec3.cross(e1, e2))


def orthonormal_frame_svd(m1, V1, m2, V2):
    """Appendix C literally (SVD of M, Eqs. A.6-A.8), made right-handed; the reference for the closed form."""
    w1, w2 = _weights(V1, V2)
    M = np.zeros((3, 3))
    M[:, 0] = w1 * np.asarray(m1, dtype=float)
    M[:, 1] = w2 * np.asarray(m2, dtype=float)
    Vl, _, Ut = np.linalg.svd(M)
    E = Vl @ Ut
    e1 = E[:, 0]
    e2 = E[:, 1]
    return np.array([e1, e2, cross_arrays(e1, e2)])


def _weights(V1, V2):
    t1 = float(np.trace(np.asarray(V1, dtype=float)))
    return weights_py(t1, float(np.trace(np.asarray(V2, dtype=float))))


def weights_py(t1, t2):
    """Appendix C weights (1 / tr V1, 1 / tr V2) from the traces."""
    if not (t1 > 0 and t2 > 0):
        # Exact (noise-free) data: equal weights; the answer is then the same for any weights.
        return 1.0, 1.0
    return 1.0 / t1, 1.0 / t2


def frame_rotation_jacobian(frame, V1, V2):
    """Linear map L (3, 6) from perturbations (dm1, dm2) of the two directions to the small rotation w of the
    Appendix C frame (e_k -> e_k + w x e_k, camera frame, radians).

    To first order the estimator maximises w1 (e1, m1) + w2 (e2, m2) (w_k = 1 / tr V_k), which gives
    w = H^-1 (w1 e1 x dm1 + w2 e2 x dm2), H = w1 (I - e1 e1^T) + w2 (I - e2 e2^T).
    frame: (3, 3) rows e1, e2, e3; V1, V2: (3, 3) covariances of m1, m2 (they set the weights).
    """
    F = np.asarray(frame, dtype=float)
    w1, w2 = _weights(V1, V2)
    return np.array(frame_rotation_jacobian_py(tuple(F[0].tolist()), tuple(F[1].tolist()), w1, w2))


def frame_rotation_jacobian_py(e1, e2, w1, w2):
    """frame_rotation_jacobian on 3-tuples e1, e2 and the weights; returns three rows of six floats.

    With e3 = e1 x e2, H = w2 e1 e1^T + w1 e2 e2^T + (w1 + w2) e3 e3^T, so H^-1 is diagonal in the frame,
    and with e_k^T [e]x = (e_k x e)^T the two blocks of L = H^-1 [w1 [e1]x, w2 [e2]x] are
    -e2 e3^T + a e3 e2^T and e1 e3^T - b e3 e1^T, a = w1 / (w1 + w2), b = w2 / (w1 + w2).
    """
    a1, a2, a3 = e1
    b1, b2, b3 = e2
    c1, c2, c3 = a2 * b3 - a3 * b2, a3 * b1 - a1 * b3, a1 * b2 - a2 * b1
    wa = w1 / (w1 + w2)
    wb = w2 / (w1 + w2)
    rows = []
    for ai, bi, ci in ((a1, b1, c1), (a2, b2, c2), (a3, b3, c3)):
        ka, kb = wa * ci, wb * ci
        rows.append(
            (
                ka * b1 - bi * c1,
                ka * b2 - bi * c2,
                ka * b3 - bi * c3,
                ai * c1 - kb * a1,
                ai * c2 - kb * a2,
                ai * c3 - kb * a3,
            )
        )
    return tuple(rows)


def frame_rotation_covariance(frame, V1, V2, joint=None):
    """Covariance (3, 3) of the small rotation w of the Appendix C frame, radians^2, camera frame:
    L C L^T with L = frame_rotation_jacobian(frame, V1, V2). ``joint`` (6, 6), if given, is the joint
    covariance C of (m1, m2) (correlated, e.g. through an estimated focal length); else C = diag(V1, V2).
    """
    L = frame_rotation_jacobian(frame, V1, V2)
    if joint is None:
        joint = np.zeros((6, 6))
        joint[:3, :3] = V1
        joint[3:, 3:] = V2
    return L @ np.asarray(joint, dtype=float) @ L.T


def axis_angle_std_deg(frame, rotation_covariance):
    """1-sigma angular uncertainty (3,) in degrees of each axis e_k (rows of ``frame``) under the small
    rotation with covariance ``rotation_covariance`` (3, 3): sqrt(tr((I - e_k e_k^T) C))."""
    F = np.asarray(frame, dtype=float).tolist()
    C = np.asarray(rotation_covariance, dtype=float).tolist()
    return np.array(axis_angle_std_deg_py(F, C))


def axis_angle_std_deg_py(frame, C):
    """axis_angle_std_deg on rows (3-sequences) and a 3x3 nested sequence; returns a list of 3 floats."""
    (c11, c12, c13), (c21, c22, c23), (c31, c32, c33) = C
    tr = c11 + c22 + c33
    out = []
    for x, y, z in frame:
        q = (
            x * (c11 * x + c12 * y + c13 * z)
            + y * (c21 * x + c22 * y + c23 * z)
            + z * (c31 * x + c32 * y + c33 * z)
        )
        out.append(math.degrees(math.sqrt(tr - q)) if tr > q else 0.0)
    return out
