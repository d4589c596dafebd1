# SPDX-License-Identifier: GPL-3.0-or-later
"""3-vectors and 3x3 matrices for the solver's hot path: plain floats first, then three numpy helpers.

The live sidebar re-solves on every mouse move, and a problem of six lines is all 3x3 algebra: a numpy call
costs ~1 us of overhead for a few nanoseconds of arithmetic, so most helpers work on tuples of floats.
Vectors are 3-tuples; a 3x3 matrix is a tuple of three row tuples; a symmetric matrix is also passed as
its six entries (a11, a12, a13, a22, a23, a33). Frames as elsewhere: camera x right, y down, z forward.

The numpy helpers at the end (``cross_arrays``, ``inverse_array``, ``skew_array``) take arrays, for the
vectorised path of larger problems, where np.cross and LAPACK would cost more in overhead than in work.
"""

import math

import numpy as np

_TWO_THIRDS_PI = 2.0943951023931957
# Module-level names for the functions of the hot eigen-solve (one lookup each instead of two).
_sqrt = math.sqrt
_acos = math.acos
_cos = math.cos


def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def norm(a):
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def unit(a):
    k = 1.0 / math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    return (a[0] * k, a[1] * k, a[2] * k)


def scale(k, a):
    return (k * a[0], k * a[1], k * a[2])


def matvec(M, v):
    """M v for M a tuple of three rows."""
    return (dot(M[0], v), dot(M[1], v), dot(M[2], v))


def quad(v, M, w):
    """v^T M w."""
    return (
        v[0] * (M[0][0] * w[0] + M[0][1] * w[1] + M[0][2] * w[2])
        + v[1] * (M[1][0] * w[0] + M[1][1] * w[1] + M[1][2] * w[2])
        + v[2] * (M[2][0] * w[0] + M[2][1] * w[1] + M[2][2] * w[2])
    )


def transpose(M):
    return ((M[0][0], M[1][0], M[2][0]), (M[0][1], M[1][1], M[2][1]), (M[0][2], M[1][2], M[2][2]))


def matmul(A, B):
    Bt = transpose(B)
    return tuple((dot(r, Bt[0]), dot(r, Bt[1]), dot(r, Bt[2])) for r in A)


def sym_quad(s, v):
    """v^T S v for the symmetric S given by its six entries."""
    x, y, z = v
    return s[0] * x * x + s[3] * y * y + s[5] * z * z + 2.0 * (s[1] * x * y + s[2] * x * z + s[4] * y * z)


def sym(s):
    """The full matrix (three rows) of the symmetric entries s = (a11, a12, a13, a22, a23, a33)."""
    a11, a12, a13, a22, a23, a33 = s
    return ((a11, a12, a13), (a12, a22, a23), (a13, a23, a33))


def sym_inverse(s):
    """Inverse of a symmetric 3x3 matrix by its adjugate, as six entries. Raises ZeroDivisionError when it is
    exactly singular."""
    a11, a12, a13, a22, a23, a33 = s
    c11 = a22 * a33 - a23 * a23
    c12 = a13 * a23 - a12 * a33
    c13 = a12 * a23 - a13 * a22
    det = a11 * c11 + a12 * c12 + a13 * c13
    if det == 0.0:
        raise ZeroDivisionError("singular 3x3 matrix")
    k = 1.0 / det
    return (
        c11 * k,
        c12 * k,
        c13 * k,
        (a11 * a33 - a13 * a13) * k,
        (a12 * a13 - a11 * a23) * k,
        (a11 * a22 - a12 * a12) * k,
    )


def inverse(M):
    """Inverse (three rows) of a general 3x3 matrix by its adjugate. Raises ZeroDivisionError when it is
    exactly singular."""
    c0 = cross(M[1], M[2])
    c1 = cross(M[2], M[0])
    c2 = cross(M[0], M[1])
    det = dot(M[0], c0)
    if det == 0.0 or not math.isfinite(det):
        raise ZeroDivisionError("singular 3x3 matrix")
    k = 1.0 / det
    return (
        (c0[0] * k, c1[0] * k, c2[0] * k),
        (c0[1] * k, c1[1] * k, c2[1] * k),
        (c0[2] * k, c1[2] * k, c2[2] * k),
    )


def smallest_eigen(s):
    """Eigenvalues l1 <= l2 <= l3 of the symmetric matrix s (six entries) and a unit eigenvector of l1;
    see ``smallest_eigen_pinv``. Returns (l1, l2, l3, (m1, m2, m3))."""
    return smallest_eigen_pinv(s, False)[:4]


def smallest_eigen_pinv(s, want_pinv=True):
    """Eigenvalues l1 <= l2 <= l3 of the symmetric matrix s (six entries) and a unit eigenvector of l1.

    The eigenvalues from the trigonometric solution of the characteristic cubic, q + 2 p cos(phi + 2 pi k
    / 3) with cos(3 phi) = r. Where l1 and l2 nearly coincide (r -> 1) that solution loses accuracy in
    them (to ~1e-8 l3), but not in l3: then m is found in the plane orthogonal to the l3 eigenvector, from
    the 2x2 restriction of s to it. Otherwise m is the longest cross product of two rows of s - l1 I, which
    span the plane orthogonal to it. The accuracy is LAPACK's: ~1e-16 l3 absolute in the eigenvalues and
    ~1e-16 l3 / (l2 - l1) in m. With ``want_pinv`` also the pseudo-inverse u u^T / l2 + v v^T / l3 on the
    plane orthogonal to m (six entries, None when l2 is not positive): from the eigenvectors at hand where
    l1 and l2 nearly coincide, else from ``plane_restriction``.
    Returns (l1, l2, l3, (m1, m2, m3), pinv or None).
    """
    a11, a12, a13, a22, a23, a33 = s
    p1 = a12 * a12 + a13 * a13 + a23 * a23
    q = (a11 + a22 + a33) / 3.0
    d1, d2, d3 = a11 - q, a22 - q, a33 - q
    p2 = d1 * d1 + d2 * d2 + d3 * d3 + 2.0 * p1
    if p2 == 0.0:
        return q, q, q, (1.0, 0.0, 0.0), None
    p = _sqrt(p2 / 6.0)
    k = 1.0 / p
    b11 = d1 * k
    b22 = d2 * k
    b33 = d3 * k
    b12 = a12 * k
    b13 = a13 * k
    b23 = a23 * k
    r = 0.5 * (b11 * (b22 * b33 - b23 * b23) - b12 * (b12 * b33 - b23 * b13) + b13 * (b12 * b23 - b22 * b13))
    r = -1.0 if r < -1.0 else (1.0 if r > 1.0 else r)
    phi = _acos(r) / 3.0
    l3 = q + 2.0 * p * _cos(phi)
    if r < 0.99:
        l1 = q + 2.0 * p * _cos(phi + _TWO_THIRDS_PI)
        m = _null_direction(s, l1)
        if not want_pinv:
            return l1, 3.0 * q - l1 - l3, l3, m, None
        l2, l3, pinv = plane_restriction(s, m)
        return l1, l2, l3, m, pinv
    # l1 and l2 nearly coincide: m lies in the plane orthogonal to the (well separated) l3 eigenvector e3,
    # as the eigenvector of the smaller eigenvalue of the 2x2 restriction of s to that plane. Written out
    # (this branch is the common one for the moment matrix of lines converging to a distant point).
    # e3: the longest cross product of two rows of s - l3 I (as in _null_direction, written out).
    x11, x22, x33 = a11 - l3, a22 - l3, a33 - l3
    e1, e2, e3 = a12 * a23 - a13 * x22, a13 * a12 - x11 * a23, x11 * x22 - a12 * a12
    n2 = e1 * e1 + e2 * e2 + e3 * e3
    g1, g2, g3 = a12 * x33 - a13 * a23, a13 * a13 - x11 * x33, x11 * a23 - a12 * a13
    m2 = g1 * g1 + g2 * g2 + g3 * g3
    if m2 > n2:
        e1, e2, e3, n2 = g1, g2, g3, m2
    g1, g2, g3 = x22 * x33 - a23 * a23, a23 * a13 - a12 * x33, a12 * a23 - x22 * a13
    m2 = g1 * g1 + g2 * g2 + g3 * g3
    if m2 > n2:
        e1, e2, e3, n2 = g1, g2, g3, m2
    if not n2 > 1e-28 * (x11 * x11 + x22 * x22 + x33 * x33 + 2.0 * p1) ** 2:
        # l3 is a double eigenvalue as well (s is a multiple of I): the general routine copes.
        e1, e2, e3 = _null_direction(s, l3)
    else:
        k = 1.0 / _sqrt(n2)
        e1, e2, e3 = e1 * k, e2 * k, e3 * k
    if abs(e1) < 0.9:
        # u = N[e x (1, 0, 0)] = N[(0, e3, -e2)]
        k = 1.0 / _sqrt(e3 * e3 + e2 * e2)
        u1, u2, u3 = 0.0, e3 * k, -e2 * k
    else:
        # u = N[e x (0, 1, 0)] = N[(-e3, 0, e1)]
        k = 1.0 / _sqrt(e3 * e3 + e1 * e1)
        u1, u2, u3 = -e3 * k, 0.0, e1 * k
    v1, v2, v3 = e2 * u3 - e3 * u2, e3 * u1 - e1 * u3, e1 * u2 - e2 * u1
    su1 = a11 * u1 + a12 * u2 + a13 * u3
    su2 = a12 * u1 + a22 * u2 + a23 * u3
    su3 = a13 * u1 + a23 * u2 + a33 * u3
    c11 = su1 * u1 + su2 * u2 + su3 * u3
    c12 = su1 * v1 + su2 * v2 + su3 * v3
    c22 = (
        (a11 * v1 + a12 * v2 + a13 * v3) * v1
        + (a12 * v1 + a22 * v2 + a23 * v3) * v2
        + (a13 * v1 + a23 * v2 + a33 * v3) * v3
    )
    mean = 0.5 * (c11 + c22)
    rad = _sqrt(0.25 * (c11 - c22) ** 2 + c12 * c12)
    big = mean + rad
    small = (c11 * c22 - c12 * c12) / big if big > 0 else mean - rad
    # The 2x2 eigenvector (x, y) of the smaller eigenvalue mean - rad: the longer of (c12, -(c11 - lo))
    # and (-(c22 - lo), c12), where c11 - lo = (c11 - c22) / 2 + rad and c22 - lo = (c22 - c11) / 2 + rad
    # are computed without cancellation.
    half = 0.5 * (c11 - c22)
    if half >= 0:
        x, y = c12, -(half + rad)
    else:
        x, y = -(rad - half), c12
    k = 1.0 / _sqrt(x * x + y * y) if (x != 0.0 or y != 0.0) else 1.0
    if x == 0.0 and y == 0.0:
        x = 1.0
    x, y = x * k, y * k
    m = (x * u1 + y * v1, x * u2 + y * v2, x * u3 + y * v3)
    if not want_pinv:
        return small, big, l3, m, None
    if not (big > 0.0 and l3 > 0.0):
        return small, big, l3, m, None
    # The l2 eigenvector w = (-y, x) in the plane, and e3: pinv = w w^T / l2 + e3 e3^T / l3.
    w1, w2, w3 = x * v1 - y * u1, x * v2 - y * u2, x * v3 - y * u3
    i2, i3 = 1.0 / big, 1.0 / l3
    return (
        small,
        big,
        l3,
        m,
        (
            w1 * w1 * i2 + e1 * e1 * i3,
            w1 * w2 * i2 + e1 * e2 * i3,
            w1 * w3 * i2 + e1 * e3 * i3,
            w2 * w2 * i2 + e2 * e2 * i3,
            w2 * w3 * i2 + e2 * e3 * i3,
            w3 * w3 * i2 + e3 * e3 * i3,
        ),
    )


def _restrict(s, u, v):
    """The 2x2 matrix (c11, c12, c22) of the symmetric s (six entries) in the orthonormal pair u, v."""
    a11, a12, a13, a22, a23, a33 = s
    su = (
        a11 * u[0] + a12 * u[1] + a13 * u[2],
        a12 * u[0] + a22 * u[1] + a23 * u[2],
        a13 * u[0] + a23 * u[1] + a33 * u[2],
    )
    sv = (
        a11 * v[0] + a12 * v[1] + a13 * v[2],
        a12 * v[0] + a22 * v[1] + a23 * v[2],
        a13 * v[0] + a23 * v[1] + a33 * v[2],
    )
    return (
        su[0] * u[0] + su[1] * u[1] + su[2] * u[2],
        su[0] * v[0] + su[1] * v[1] + su[2] * v[2],
        sv[0] * v[0] + sv[1] * v[1] + sv[2] * v[2],
    )


def _null_direction(s, sigma):
    """Unit vector along the longest cross product of two rows of s - sigma I."""
    a11, a12, a13, a22, a23, a33 = s
    x11, x22, x33 = a11 - sigma, a22 - sigma, a33 - sigma
    # Rows r0 = (x11, a12, a13), r1 = (a12, x22, a23), r2 = (a13, a23, x33).
    c1, c2, c3 = a12 * a23 - a13 * x22, a13 * a12 - x11 * a23, x11 * x22 - a12 * a12
    n2 = c1 * c1 + c2 * c2 + c3 * c3
    d1, d2, d3 = a12 * x33 - a13 * a23, a13 * a13 - x11 * x33, x11 * a23 - a12 * a13
    m2 = d1 * d1 + d2 * d2 + d3 * d3
    if m2 > n2:
        c1, c2, c3, n2 = d1, d2, d3, m2
    d1, d2, d3 = x22 * x33 - a23 * a23, a23 * a13 - a12 * x33, a12 * a23 - x22 * a13
    m2 = d1 * d1 + d2 * d2 + d3 * d3
    if m2 > n2:
        c1, c2, c3, n2 = d1, d2, d3, m2
    if not n2 > 1e-28 * (x11 * x11 + x22 * x22 + x33 * x33 + 2.0 * (a12 * a12 + a13 * a13 + a23 * a23)) ** 2:
        big = max(
            x11 * x11 + a12 * a12 + a13 * a13,
            a12 * a12 + x22 * x22 + a23 * a23,
            a13 * a13 + a23 * a23 + x33 * x33,
        )
        # s - sigma I has rank one (sigma is a double eigenvalue) or zero: every direction orthogonal to its
        # largest row is an eigenvector. (The test above compares with the squared Frobenius norm, which
        # bounds the largest squared row norm.)
        if not big > 0.0:
            return (1.0, 0.0, 0.0)
        rows = ((x11, a12, a13), (a12, x22, a23), (a13, a23, x33))
        return _orthogonal_unit(unit(max(rows, key=lambda v: dot(v, v))))
    k = 1.0 / math.sqrt(n2)
    return (c1 * k, c2 * k, c3 * k)


def _orthogonal_unit(v):
    a = (1.0, 0.0, 0.0) if abs(v[0]) < 0.9 else (0.0, 1.0, 0.0)
    return unit(cross(v, a))


def plane_restriction(s, m):
    """The symmetric matrix s (six entries) on the plane orthogonal to the unit vector m (an eigenvector):
    its eigenvalues l2 <= l3 and its pseudo-inverse u u^T / l2 + v v^T / l3 as six entries (None when l2 is
    not positive). Computed from the 2x2 matrix of s in an orthonormal basis of the plane, which keeps full
    relative accuracy however small l1 is. Returns (l2, l3, pinv)."""
    u = _orthogonal_unit(m)
    v = cross(m, u)
    b11, b12, b22 = _restrict(s, u, v)
    mean = 0.5 * (b11 + b22)
    half = 0.5 * (b11 - b22)
    rad = math.sqrt(half * half + b12 * b12)
    l3 = mean + rad
    det = b11 * b22 - b12 * b12
    # l2 = det / l3 keeps its relative accuracy when l2 << l3 (mean - rad would cancel).
    l2 = det / l3 if l3 > 0 else mean - rad
    if not det > 0:
        return l2, l3, None
    k = 1.0 / det
    # (b22 u u^T - b12 (u v^T + v u^T) + b11 v v^T) / det.
    p = (b22 * k, -b12 * k, b11 * k)
    return (
        l2,
        l3,
        (
            p[0] * u[0] * u[0] + 2 * p[1] * u[0] * v[0] + p[2] * v[0] * v[0],
            p[0] * u[0] * u[1] + p[1] * (u[0] * v[1] + v[0] * u[1]) + p[2] * v[0] * v[1],
            p[0] * u[0] * u[2] + p[1] * (u[0] * v[2] + v[0] * u[2]) + p[2] * v[0] * v[2],
            p[0] * u[1] * u[1] + 2 * p[1] * u[1] * v[1] + p[2] * v[1] * v[1],
            p[0] * u[1] * u[2] + p[1] * (u[1] * v[2] + v[1] * u[2]) + p[2] * v[1] * v[2],
            p[0] * u[2] * u[2] + 2 * p[1] * u[2] * v[2] + p[2] * v[2] * v[2],
        ),
    )


def smallest_eigen_near(s, m0):
    """``smallest_eigen_pinv`` from a unit vector m0 near the eigenvector, by inverse iteration.

    A step m = N[adj(s) m0], with adj(s) = det(s) s^-1 (defined for singular s too, where it projects on
    the null direction), cuts the angle between m0 and the l1 eigenvector by the factor l1 / l2 or better.
    The f-loop starts it from the previous pass's vanishing point, whose error is already a fraction of
    its standard deviation, and a vanishing point has l1 / l2 ~ its variance times the residual chi2, so
    one step is the eigenvector to far below its uncertainty (exactly, for exact lines: l1 = 0); steps are
    repeated (one 3x3 product each) until m agrees with the trigonometric solution to about rounding.
    The pseudo-inverse on the plane orthogonal to m comes from the inverse of A = s + c m m^T (c = trace s
    keeps A well conditioned): A^-1 - A^-1 m m^T A^-1 / (m, A^-1 m) is exactly the pseudo-inverse of s
    compressed to that plane, the matrix ``plane_restriction`` inverts, and (m, adj(A) m) is the product
    l2 l3 of its eigenvalues. About two thirds of the arithmetic of the trigonometric solution.
    Returns (l1, l2, l3, m, pinv) as ``smallest_eigen_pinv``, or None where the steps converge slowly
    (l1 > 1e-2 l2, more than 12 steps, or A not positive definite): then call ``smallest_eigen_pinv``.
    """
    a11, a12, a13, a22, a23, a33 = s
    x1, x2, x3 = m0
    # adj(s) m0
    c11 = a22 * a33 - a23 * a23
    c12 = a13 * a23 - a12 * a33
    c13 = a12 * a23 - a13 * a22
    c22 = a11 * a33 - a13 * a13
    c23 = a12 * a13 - a11 * a23
    c33 = a11 * a22 - a12 * a12
    # Steps (each a product with the same adjugate) until m changes by less than 1e-13, so that the result
    # is the eigenvector of s to about rounding, like the trigonometric solution's: usually two.
    for _ in range(12):
        y1 = c11 * x1 + c12 * x2 + c13 * x3
        y2 = c12 * x1 + c22 * x2 + c23 * x3
        y3 = c13 * x1 + c23 * x2 + c33 * x3
        n2 = y1 * y1 + y2 * y2 + y3 * y3
        if not n2 > 0.0:
            return None
        k = 1.0 / _sqrt(n2)
        y1, y2, y3 = y1 * k, y2 * k, y3 * k
        d1, d2, d3 = y1 - x1, y2 - x2, y3 - x3
        x1, x2, x3 = y1, y2, y3
        if d1 * d1 + d2 * d2 + d3 * d3 <= 1e-20:
            break
    else:
        return None
    m1, m2, m3 = x1, x2, x3
    l1 = a11 * m1 * m1 + a22 * m2 * m2 + a33 * m3 * m3 + 2.0 * (a12 * m1 * m2 + a13 * m1 * m3 + a23 * m2 * m3)
    trace = a11 + a22 + a33
    # A = s + c m m^T and its adjugate.
    b11, b12, b13 = a11 + trace * m1 * m1, a12 + trace * m1 * m2, a13 + trace * m1 * m3
    b22, b23, b33 = a22 + trace * m2 * m2, a23 + trace * m2 * m3, a33 + trace * m3 * m3
    d11 = b22 * b33 - b23 * b23
    d12 = b13 * b23 - b12 * b33
    d13 = b12 * b23 - b13 * b22
    d22 = b11 * b33 - b13 * b13
    d23 = b12 * b13 - b11 * b23
    d33 = b11 * b22 - b12 * b12
    det = b11 * d11 + b12 * d12 + b13 * d13
    u1 = d11 * m1 + d12 * m2 + d13 * m3
    u2 = d12 * m1 + d22 * m2 + d23 * m3
    u3 = d13 * m1 + d23 * m2 + d33 * m3
    t = m1 * u1 + m2 * u2 + m3 * u3
    if not (det > 0.0 and t > 0.0):
        return None
    # l2 + l3 = trace of the compression = trace - l1; l2 l3 = t. l2 = t / l3 keeps its relative accuracy.
    half = 0.5 * (trace - l1)
    disc = half * half - t
    l3 = half + _sqrt(disc if disc > 0.0 else 0.0)
    l2 = t / l3 if l3 > 0.0 else 0.0
    if not l1 <= 1e-2 * l2:
        return None
    kt = 1.0 / t
    kd = 1.0 / det
    pinv = (
        (d11 - u1 * u1 * kt) * kd,
        (d12 - u1 * u2 * kt) * kd,
        (d13 - u1 * u3 * kt) * kd,
        (d22 - u2 * u2 * kt) * kd,
        (d23 - u2 * u3 * kt) * kd,
        (d33 - u3 * u3 * kt) * kd,
    )
    return l1, l2, l3, (m1, m2, m3), pinv


# ----------------------------------------------------------------------------------------------------------
# numpy arrays (the vectorised path)


def sum3(P):
    """The sums over the last axis (of length 3) of P (..., 3), in the order (P0 + P2) + P1: the order in
    which np.einsum("...i,...i->...") adds the three products of a row (numpy 1.26 on x86-64), so that
    dot products formed this way are bit for bit einsum's, while einsum's loop costs per row and this three
    calls in all."""
    return (P[..., 0] + P[..., 2]) + P[..., 1]


def dot_rows(a, b):
    """Row-wise dot products (...,) of (..., 3) arrays (broadcasting): np.einsum("...i,...i->...", a, b),
    bit for bit (sum3), at a fraction of its cost for tens of rows."""
    return sum3(a * b)


def cross_arrays(a, b):
    """Cross product of (..., 3) arrays (broadcasting), the same as np.cross without its overhead."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    out = np.empty(np.broadcast(a, b).shape)
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def inverse_array(A):
    """Inverse (3, 3) of a (3, 3) array by the adjugate. Raises ZeroDivisionError for an exactly singular
    matrix (callers turn it into a CalibrationError)."""
    A = np.asarray(A, dtype=float)
    c0 = cross_arrays(A[1], A[2])
    c1 = cross_arrays(A[2], A[0])
    c2 = cross_arrays(A[0], A[1])
    det = float(A[0] @ c0)
    if det == 0.0 or not np.isfinite(det):
        raise ZeroDivisionError("singular 3x3 matrix")
    return np.array([c0, c1, c2]).T / det


def skew_array(v):
    """[v]x (3, 3) with [v]x w = v x w."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
