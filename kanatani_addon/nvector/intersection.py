# SPDX-License-Identifier: GPL-3.0-or-later
"""Common intersection of not necessarily concurrent lines: Eq. (13), Props. 1-2.

All vectors are N-vectors in the camera frame (x right, y down, z forward) for one focal length. The
intersection is the unit eigenvector of the moment matrix M = sum W_a n_a n_a^T for its smallest
eigenvalue, so a vanishing point at infinity (lines parallel in the image, m3 = 0) is an ordinary case.
"""

from dataclasses import dataclass

import numpy as np

from .errors import CalibrationError
from .vec3 import dot as dot3
from .vec3 import dot_rows, smallest_eigen_near, smallest_eigen_pinv, sum3, sym_quad


@dataclass
class Intersection:
    """m: (3,) N-vector of the intersection, sign chosen so that m3 >= 0 (Eq. 13);
    covariance: (3, 3) V[m] (Prop. 2 for optimal weights, the first-order sandwich otherwise);
    residual: sum W_a (m, n_a)^2 at the solution (the smallest eigenvalue); with covariances V[n_a]
    scaled for unit noise it is ~ eps^2 chi2(N - 2); weights: (N,) the W_a used; eigenvalues: (3,)
    of M, ascending."""

    m: np.ndarray
    covariance: np.ndarray
    residual: float
    weights: np.ndarray
    eigenvalues: np.ndarray


def _moment(n, W):
    return np.einsum("a,ai,aj->ij", W, n, n)


def common_intersection(n, V=None, weighting="optimal", iterations=3, initial=None):
    """Estimate the common intersection of lines with N-vectors ``n`` (N, 3), Eq. (13).

    V: (N, 3, 3) covariances of the n (Appendix A) or None. weighting "optimal": Prop. 1 weights
    W_a = 1 / (m, V[n_a] m), iterated ``iterations`` times from uniform weights, and V[m] by Prop. 2,
    V[m] = u u^T / lambda_u + v v^T / lambda_v. weighting "uniform": W_a = 1 (the plain moment matrix);
    Prop. 2 does not hold for non-optimal weights, so V[m] is the first-order sandwich
    M^- (sum W_a^2 (m, V[n_a] m) n_a n_a^T) M^-, with M^- the pseudo-inverse of M on the plane orthogonal
    to m (it equals Prop. 2 when the weights are optimal). With V None, every line is taken to have the
    unit isotropic tangent covariance I - n n^T, so (m, V[n_a] m) = 1 - (m, n_a)^2.
    ``initial`` (3,), optional: a previous estimate of m to start the Prop. 1 weights from instead of the
    uniform-weight solution (used when re-solving at a slightly different focal length).
    Returns an Intersection. Raises CalibrationError when the lines do not fix a point (all the same line).
    """
    n = np.asarray(n, dtype=float)
    N = n.shape[0]
    if N < 2:
        raise CalibrationError("A vanishing point needs at least two lines; mark another line of the set.")
    if weighting not in ("optimal", "uniform"):
        raise CalibrationError('The weighting option must be "optimal" or "uniform".')
    W = np.ones(N)
    if V is not None:
        V = np.asarray(V, dtype=float)
    if initial is not None and weighting == "optimal" and V is not None:
        m = np.asarray(initial, dtype=float)
        iterations = max(iterations, 1)
    else:
        M = _moment(n, W)
        lam, vec = np.linalg.eigh(M)
        m = vec[:, 0]
    if weighting == "optimal" and V is not None:
        for _ in range(iterations):
            q = np.einsum("i,aij,j->a", m, V, m)
            W = 1.0 / np.maximum(q, 1e-300)
            M = _moment(n, W)
            lam, vec = np.linalg.eigh(M)
            m = vec[:, 0]
    if not lam[1] > 1e-13 * lam[2]:
        raise CalibrationError(
            "The lines of a set all lie on one line, so they have no single vanishing point; "
            "mark lines that are distinct in the image."
        )
    if m[2] < 0 or (m[2] == 0 and (m[1] < 0 or (m[1] == 0 and m[0] < 0))):
        m = -m
    u = vec[:, 1]
    v = vec[:, 2]
    pinv = np.outer(u, u) / lam[1] + np.outer(v, v) / lam[2]
    # Evaluated directly: m^T M m from eigh carries an absolute error of ~1e-16 lambda_max.
    residual = float(W @ (n @ m) ** 2)
    if weighting == "optimal" and V is not None:
        cov = pinv
    else:
        if V is None:
            q = 1.0 - (n @ m) ** 2
        else:
            q = np.einsum("i,aij,j->a", m, V, m)
        B = _moment(n, W**2 * q)
        cov = pinv @ B @ pinv
    return Intersection(m=m, covariance=cov, residual=max(residual, 0.0), weights=W, eigenvalues=lam)


def _sign_up(m):
    """Rows of m (k, 3) with m3 >= 0 (ties broken on m2, then m1), as in Eq. (13); m is changed in place."""
    signs = [-1.0 if z < 0 or (z == 0 and (y < 0 or (y == 0 and x < 0))) else 1.0 for x, y, z in m.tolist()]
    m *= np.array(signs)[:, None]
    return m


def batched_intersections(
    n,
    V,
    group,
    count,
    weighting="optimal",
    iterations=3,
    initial=None,
    onehot=None,
    factors=None,
    want_move=False,
    products=None,
    want_chi2=True,
    want_residual=True,
):
    """``common_intersection`` for several line sets at once (one vanishing point per set).

    n: (N, 3) N-vectors; V: (N, 3, 3) their covariances; group: (N,) set index 0..count-1 of each line;
    initial: (count, 3) previous estimates to start the Prop. 1 weights from, or None (uniform start);
    onehot: optional precomputed (count, N) indicator matrix of ``group``; factors: optional (a, b), each
    (N, 3), with V[n] = a a^T + b b^T (lines.LineBundle.parts, scaled), used instead of V: every use of V is
    a quadratic form (m, V m) = (m, a)^2 + (m, b)^2, and the (N, 3, 3) array is never formed.
    The same algebra as common_intersection, vectorised over the sets (the sidebar re-solves on every
    mouse move). Returns (m (count, 3), covariance (count, 3, 3), residual (count,), weights (N,),
    eigenvalues (count, 3), chi2 (count,)) with chi2 = sum (m, n)^2 / (m, V[n] m) per set (None without V).
    With ``want_move`` a seventh value, move (count,): the squared Mahalanobis length of each set's last
    refresh step as in ``intersection_small`` (zeros without a refresh). products: optional (N, 9), the
    n_i n_j of each line row by row, for a caller that solves the same lines again; without ``want_chi2``
    chi2 is None (not computed), without ``want_residual`` residual.
    Raises CalibrationError (with attribute ``set_index``) when the lines of a set all lie on one line.
    """
    N = n.shape[0]
    if onehot is None:
        G = np.zeros((count, N))
        G[group, np.arange(N)] = 1.0
    else:
        G = onehot
    # The products n_i n_j of each line (the values of np.einsum("ai,aj->aij")).
    nn = (n[:, :, None] * n[:, None, :]).reshape(N, 9) if products is None else products
    if factors is not None:
        # (m, a)^2 + (m, b)^2 with both dot products from one array of products (vec3.sum3: the sums of
        # np.einsum("ai,ai->a"), in fewer numpy calls)
        F = np.stack(factors)

        def quad(mg):
            d = sum3(F * mg)
            d *= d
            return d[0] + d[1]
    else:

        def quad(mg):
            return np.einsum("ai,aij,aj->a", mg, V, mg)

    has_v = V is not None or factors is not None
    optimal = weighting == "optimal" and has_v
    if initial is not None and optimal:
        m = np.asarray(initial, dtype=float)
        iterations = max(iterations, 1)
    else:
        lam, vec = np.linalg.eigh((G @ nn).reshape(count, 3, 3))
        m = vec[:, :, 0]
    # (the weights of the uniform start; the optimal refreshes replace them)
    W = np.ones(N) if not (optimal and iterations > 0) else None
    q = None
    m_before = None
    if optimal:
        for _ in range(iterations):
            m_before = m
            mg = m.take(group, axis=0)
            q = quad(mg)
            W = 1.0 / np.maximum(q, 1e-300)
            lam, vec = np.linalg.eigh(((G * W) @ nn).reshape(count, 3, 3))
            m = vec[:, :, 0]
    bad = lam[:, 1] <= 1e-13 * lam[:, 2]
    if bad.any():
        err = CalibrationError(
            "The lines of a set all lie on one line, so they have no single vanishing point; "
            "mark lines that are distinct in the image."
        )
        err.set_index = int(np.argmax(bad))
        raise err
    m = _sign_up(m.copy())
    uv = vec[:, :, 1:]
    pinv = (uv / lam[:, None, 1:]) @ uv.transpose(0, 2, 1)
    if want_residual or want_chi2 or not optimal:
        mg = m.take(group, axis=0)
        r2 = dot_rows(n, mg)
        r2 *= r2
    residual = np.maximum(G @ (W * r2), 0.0) if want_residual else None
    chi2 = None
    if has_v and (want_chi2 or not optimal):
        q = quad(mg)
        if want_chi2:
            chi2 = G @ (r2 / np.maximum(q, 1e-300))
    if optimal:
        cov = pinv
    else:
        if not has_v:
            q = 1.0 - r2
        B = ((G * (W**2 * q)) @ nn).reshape(count, 3, 3)
        cov = pinv @ B @ pinv
    if not want_move:
        return m, cov, residual, W, lam, chi2
    move = np.zeros(count)
    if m_before is not None:
        # The step to the nearer of m and -m, measured in the last moment matrix, sum_k lam_k (v_k, d)^2
        # (the dot products summed as np.einsum sums them: vec3.dot_rows, and (v_k, d) over i in order).
        k = np.where(dot_rows(m, m_before) < 0, -1.0, 1.0)
        d = m - k[:, None] * m_before
        P = vec * d[:, :, None]
        vd = (P[:, 0] + P[:, 1]) + P[:, 2]
        move = dot_rows(lam, vd * vd)
    return m, cov, residual, W, lam, chi2, move


def intersection_small(lines, initial=None, iterations=3, want_chi2=True, want_move=False, near=False):
    """``batched_intersections`` for one set of a few lines in plain Python floats (optimal weights).

    lines: list of 9-tuples (n1, n2, n3, a1, a2, a3, b1, b2, b3), each line's N-vector n and the two
    vectors of its covariance V[n] = a a^T + b b^T (lines.LineBundle.parts, scaled); initial: (3,) start
    for the Prop. 1 weights, or None (uniform start). The same algebra and the same number of weight
    refreshes as the vectorised version (results agree to rounding), for the sidebar's problems of a few
    lines, where numpy's call overhead is most of the time. Returns (m (3-tuple, m3 >= 0), covariance
    (six entries of V[m], Prop. 2), chi2 = sum (m, n)^2 / (m, V[n] m), or None with ``want_chi2`` false:
    the f-loop needs chi2 only at its last pass when the noise is known, see ``intersection_chi2``).
    With ``want_move`` a fourth value: the squared Mahalanobis length (at unit noise) of the last refresh's
    step, d^T M d with d the change of m in it and M its moment matrix (the inverse of Prop. 2's covariance
    on the plane orthogonal to m); 0.0 without a refresh. It tells the f-loop whether another refresh
    would still matter. With ``near`` and an ``initial`` point, each refresh solves its eigenproblem by
    inverse iteration from the current m (vec3.smallest_eigen_near, to about rounding) instead of the
    trigonometric solution: the f-loop's warm-started passes, where m is already close.
    Raises CalibrationError when the lines all lie on one line.
    """
    if initial is None:
        s11 = s12 = s13 = s22 = s23 = s33 = 0.0
        for ln in lines:
            n1, n2, n3 = ln[0], ln[1], ln[2]
            s11 += n1 * n1
            s12 += n1 * n2
            s13 += n1 * n3
            s22 += n2 * n2
            s23 += n2 * n3
            s33 += n3 * n3
        M = (s11, s12, s13, s22, s23, s33)
        lam1, lam2, lam3, m, cov = smallest_eigen_pinv(M, iterations == 0)
    else:
        m = (float(initial[0]), float(initial[1]), float(initial[2]))
        iterations = max(iterations, 1)
    m_before = m
    for it in range(iterations):
        m_before = m
        m1, m2, m3 = m
        s11 = s12 = s13 = s22 = s23 = s33 = 0.0
        for n1, n2, n3, a1, a2, a3, b1, b2, b3 in lines:
            ma = m1 * a1 + m2 * a2 + m3 * a3
            mb = m1 * b1 + m2 * b2 + m3 * b3
            q = ma * ma + mb * mb
            w = 1.0 / (q if q > 1e-300 else 1e-300)
            wn1, wn2, wn3 = w * n1, w * n2, w * n3
            s11 += wn1 * n1
            s12 += wn1 * n2
            s13 += wn1 * n3
            s22 += wn2 * n2
            s23 += wn2 * n3
            s33 += wn3 * n3
        M = (s11, s12, s13, s22, s23, s33)
        out = smallest_eigen_near(M, m) if near and initial is not None else None
        lam1, lam2, lam3, m, cov = out or smallest_eigen_pinv(M, it == iterations - 1)
    # Prop. 2's covariance, the pseudo-inverse of the last moment matrix on the plane orthogonal to m, from
    # the last eigen-decomposition (at full accuracy, as are lam2 and lam3).
    if not lam2 > 1e-13 * lam3 or cov is None:
        raise CalibrationError(
            "The lines of a set all lie on one line, so they have no single vanishing point; "
            "mark lines that are distinct in the image."
        )
    m1, m2, m3 = m
    if m3 < 0 or (m3 == 0 and (m2 < 0 or (m2 == 0 and m1 < 0))):
        m = (-m1, -m2, -m3)
    chi2 = intersection_chi2(lines, m) if want_chi2 else None
    if not want_move:
        return m, cov, chi2
    move = 0.0
    if iterations > 0:
        # m and -m are the same point: the step is to the nearer of the two.
        k = -1.0 if dot3(m, m_before) < 0 else 1.0
        d = (m[0] - k * m_before[0], m[1] - k * m_before[1], m[2] - k * m_before[2])
        move = sym_quad(M, d)
    return m, cov, chi2, move


def intersection_chi2(lines, m):
    """chi2 = sum (m, n)^2 / (m, V[n] m) of the lines (9-tuples as for ``intersection_small``) about the
    point m (3-tuple): the residual at unit noise, ~ eps^2 chi2(N - 2) at the optimal intersection."""
    m1, m2, m3 = m
    chi2 = 0.0
    for n1, n2, n3, a1, a2, a3, b1, b2, b3 in lines:
        r = n1 * m1 + n2 * m2 + n3 * m3
        ma = m1 * a1 + m2 * a2 + m3 * a3
        mb = m1 * b1 + m2 * b2 + m3 * b3
        q = ma * ma + mb * mb
        chi2 += r * r / (q if q > 1e-300 else 1e-300)
    return chi2
