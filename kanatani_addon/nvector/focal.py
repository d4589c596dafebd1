# SPDX-License-Identifier: GPL-3.0-or-later
"""Focal length from two orthogonal vanishing points, its variance, and fusion over images.

Eq. (17), Prop. 3 (Eq. 18, with the erratum in docs/paper-notes.md) and Prop. 4 (Eqs. 19-20) with the
a-posteriori variance of Eq. (21). N-vectors are in the camera frame (x right, y down, z forward); f in
pixels.
"""

import math

import numpy as np

from .errors import CalibrationError
from .vec3 import sym_quad

# |m3 m3'| below this: a vanishing point is at infinity and Eq. (17) is 0/0.
_INFINITY_PRODUCT = 1e-14


def focal_from_vanishing_points(m1, m2, f_hat):
    """Focal length from the N-vectors m1, m2 (3,) of two orthogonal vanishing points, Eq. (17).

    m1, m2 computed with the tentative focal length ``f_hat`` (pixels):
    f = f_hat sqrt(-(m1_1 m2_1 + m1_2 m2_2) / (m1_3 m2_3)).
    Raises CalibrationError when a vanishing point is at infinity (f undetermined) or when the square root
    has no positive real argument (the directions are not orthogonal for any f).
    """
    return focal_py(_floats(m1), _floats(m2), float(f_hat))


def _floats(v):
    return (float(v[0]), float(v[1]), float(v[2]))


def focal_py(m1, m2, f_hat):
    """Eq. (17) on 3-tuples of floats (the sidebar's fast path); see focal_from_vanishing_points."""
    den = m1[2] * m2[2]
    num = -(m1[0] * m2[0] + m1[1] * m2[1])
    if abs(den) <= _INFINITY_PRODUCT:
        raise CalibrationError(
            "The focal length is undetermined because a vanishing point is at infinity (its lines are "
            "parallel in the image); give the focal length, or take the photo with the camera tilted "
            "towards both directions."
        )
    arg = num / den
    if not arg > 0:
        raise CalibrationError(
            "The two line sets meet at vanishing points that are not orthogonal for any focal length; "
            "check that the two sets are perpendicular in the scene and that each set's lines are parallel "
            "in the scene."
        )
    return f_hat * math.sqrt(arg)


def focal_variance(m1, V1, m2, V2, f):
    """Variance of the focal length of Eq. (17), Prop. 3 / Eq. (18) with the erratum, pixels^2.

    m1, m2: (3,) N-vectors and V1, V2: (3, 3) covariances of two independent vanishing points, all computed
    with the focal length ``f`` itself (Prop. 3 assumes f_hat = f):
    V[f] = f^2 / 4 ((m2, V1 m2) + (m1, V2 m1)) / (m1_3 m2_3)^2.
    """
    V1 = np.asarray(V1, dtype=float)
    V2 = np.asarray(V2, dtype=float)
    return focal_variance_py(_floats(m1), _sym6(V1), _floats(m2), _sym6(V2), float(f))


def _sym6(V):
    return (float(V[0, 0]), float(V[0, 1]), float(V[0, 2]), float(V[1, 1]), float(V[1, 2]), float(V[2, 2]))


def focal_variance_py(m1, c1, m2, c2, f):
    """Eq. (18) on 3-tuples and covariances given as their six symmetric entries (a11, a12, a13, a22, a23,
    a33); see focal_variance."""
    num = sym_quad(c1, m2) + sym_quad(c2, m1)
    den = (m1[2] * m2[2]) ** 2
    if den <= _INFINITY_PRODUCT**2:
        return float("inf")
    return f * f / 4.0 * num / den


def focal_gradient(m1, m2, f):
    """Gradients of f (Eq. 17 at f_hat = f) with respect to m1 and m2, each (3,).

    To first order df = g1 . dm1 + g2 . dm2 with g1 = -f m2 / (2 m1_3 m2_3), g2 = -f m1 / (2 m1_3 m2_3);
    Eq. (18) is g1^T V1 g1 + g2^T V2 g2.
    """
    g1, g2 = focal_gradient_py(_floats(m1), _floats(m2), float(f))
    return np.array(g1), np.array(g2)


def focal_gradient_py(m1, m2, f):
    """focal_gradient on 3-tuples; returns two 3-tuples."""
    k = -0.5 * f / (m1[2] * m2[2])
    return (k * m2[0], k * m2[1], k * m2[2]), (k * m1[0], k * m1[1], k * m1[2])


def fuse_focal_lengths(f, var):
    """Optimal fusion of independent focal lengths, Prop. 4 and Eq. (21).

    f: (N,) focal lengths in pixels; var: (N,) their variances (Eq. 18), pixels^2.
    Returns (f_bar, var_bar, var_aposteriori): Eq. (19) the inverse-variance weighted mean, Eq. (20) its
    variance, and Eq. (21) the a-posteriori variance from the scatter of the f_a (needs no noise level;
    it is 0 for N = 1).
    """
    f = np.asarray(f, dtype=float).ravel()
    var = np.asarray(var, dtype=float).ravel()
    if f.size == 0 or f.size != var.size:
        raise CalibrationError("Fusing focal lengths needs at least one result, each with a variance.")
    if not (np.all(np.isfinite(f)) and np.all(np.isfinite(var)) and np.all(var > 0)):
        raise CalibrationError(
            "Every focal length to fuse needs a finite value and a positive finite variance."
        )
    w = 1.0 / var
    sw = w.sum()
    f_bar = float((w * f).sum() / sw)
    var_bar = float(1.0 / sw)
    var_post = float(((f - f_bar) ** 2 * w**2).sum() / sw**2)
    return f_bar, var_bar, var_post
