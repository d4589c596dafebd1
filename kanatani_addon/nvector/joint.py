# SPDX-License-Identifier: GPL-3.0-or-later
"""Three mutually orthogonal line sets solved jointly for the focal length and the rotation.

The paper estimates each vanishing point on its own and needs only two sets. With a third set the three
vanishing directions must be the three (orthonormal) scene axes, which gives one redundant constraint per
pair. We estimate f and R together by minimising

    J(f, R) = sum_k sum_a (n_a(f), r_k)^2 / (r_k, V[n_a](f) r_k)

over the lines a of set k, where r_k (row k of the rotation, camera frame) is the scene axis of set k and
n_a(f), V[n_a](f) are the line N-vector and its Appendix A covariance at focal length f (Eq. 16: the lines are
re-evaluated from their pixels at every f). Each term is a squared residual normalised by its standard
deviation, the quantity that Prop. 1's weights normalise, now with the orthogonality built in.

Levenberg-Marquardt over 4 parameters: f and a small rotation w (r_k -> r_k + w x r_k), with analytic
derivatives (including those of the normalisation). The covariance of (f, w) is the inverse normal matrix,
for the noise scale of the line covariances (times eps^2 when they were computed for unit noise). With f
known only w is estimated.
"""

import math

import numpy as np

from .errors import CalibrationError
from .vec3 import sum3

_INCONSISTENT = (
    "The three line sets are not consistent with three mutually perpendicular directions seen by one camera; "
    "check that the x, y and z lines follow three perpendicular directions in the scene, or solve with two "
    "sets (options.joint false uses the best pair)."
)


def _rotation(w):
    """Rotation matrix exp([w]x) (Rodrigues), (3, 3)."""
    th = math.sqrt(w @ w)
    w0, w1, w2 = w.tolist()
    K = np.array(((0.0, -w2, w1), (w2, 0.0, -w0), (-w1, w0, 0.0)))
    if th < 1e-12:
        return _EYE3 + K
    return _EYE3 + np.sin(th) / th * K + (1 - np.cos(th)) / th**2 * (K @ K)


_EYE3 = np.eye(3)
# (I * diag(H) is np.diag(np.diag(H)): the same entries, the off-diagonal ones 0 * H_jj = 0 as H_jj >= 0)
_EYE_BY_SIZE = {k: np.eye(k) for k in (3, 4, 5, 6)}


# The cyclic index orders of the cross product's components.
_NEXT = [1, 2, 0]
_PREV = [2, 0, 1]


class _JointModel:
    """The normalised residuals of the joint cost J(f, R) and their Jacobian (``evaluate``) for the lines of
    all three sets (N in all).

    What depends on neither f nor R is computed once here, and what depends on the principal point once per
    principal point: the LM loop evaluates the model about five times per solve, and at tens of lines per
    set numpy's per-call cost, not the arithmetic, is the time. So the row-wise dot products are formed all
    at once from one array of vectors (``evaluate``), and every value is the same floating-point expression,
    operation for operation, as the algebra in ``evaluate``'s docstring: the solve does not depend on how
    the work is grouped.

    geometry, set_index: as for ``solve_orthogonal_sets``; free_f, free_pp: the free parameters besides w.
    """

    def __init__(self, geometry, set_index, free_f, free_pp):
        centroid, direction, count, second_moment, eps = geometry[:5]
        k2 = geometry[5] if len(geometry) > 5 else 0.0
        self.centroid = np.asarray(centroid, dtype=float)
        t = np.asarray(direction, dtype=float)
        self.direction = t
        self.tx, self.ty = t[:, 0], t[:, 1]
        self.k = np.asarray(set_index)
        self.free_f, self.free_pp = free_f, free_pp
        N = t.shape[0]
        sig2 = 0.5 * np.asarray(eps, dtype=float) ** 2
        # The variances (along the unit directions a, b of lines.py) of the line's offset, sigma^2 / K, and
        # of its angle, sigma^2 / S2 plus the angular term; twice them for the derivative of Q.
        self.ca = sig2 / count
        self.cb = sig2 / second_moment + k2
        self.ca2 = 2 * self.ca
        self.cb2 = 2 * self.cb
        # n_raw = f (-t_y, t_x, 0) + (0, 0, kappa): the part that f multiplies.
        self.t_perp = np.stack([-self.ty, self.tx], axis=1)
        # The vectors whose dot products the model needs, U = [n, dn_1..d, braw, dbraw_1..d] (2 + 2d, N, 3)
        # for the d derivatives other than w: n and braw (and dn) at each evaluation, the d braw constant.
        # f: d braw / df = (-t, 0). The principal point (c = centroid - pp): d braw3 = -t . d pp.
        d = int(free_f) + 2 * int(free_pp)
        self.d = d
        self.U = np.zeros((2 + 2 * d, N, 3))
        rows = []
        if free_f:
            rows.append((-self.tx, -self.ty, None))
        if free_pp:
            rows += [(None, None, -self.tx), (None, None, -self.ty)]
        for j, (b1, b2, b3) in enumerate(rows):
            for i, v in enumerate((b1, b2, b3)):
                if v is not None:
                    self.U[2 + d + j, :, i] = v
        # the products of the dot products (3 + 4 d, N, 3), and n and V r (N, 2, 3), refilled at each
        # evaluation
        self.P = np.empty((3 + 4 * d, N, 3))
        self.Y = np.empty((N, 2, 3))
        self._pp = None

    def _at_pp(self, pp):
        """The principal-point quantities (N,): kappa = c_x t_y - c_y t_x, kappa^2 and c . t, for
        c = centroid - pp (pixels); kept while the same pp array is passed."""
        if pp is self._pp:
            return
        c = self.centroid - np.asarray(pp, dtype=float)
        cx, cy = c[:, 0], c[:, 1]
        self.kappa = cx * self.ty - cy * self.tx
        self.kappa2 = self.kappa * self.kappa
        self.ct = cx * self.tx + cy * self.ty
        self._pp = pp

    def evaluate(self, R, f, pp):
        """Normalised residuals e_a = (n_a, r_k) / sqrt((r_k, V[n_a] r_k)) (N,) and their Jacobian (N, p).

        R (3, 3) rows r_k the scene axes in the camera frame, f pixels, pp (2,) pixels. The Appendix A
        covariance of lines.py in closed form along r: with G = (c, f), t the image direction, n = N[G x T],
        L = f^2 + kappa^2 (kappa = c_x t_y - c_y t_x), a = P_n (0, 0, -1), b = P_n (-f t, c . t),
        (r, V r) = sigma^2 / L ((r, a)^2 / K + (r, b)^2 / S2), so no 3x3 matrices are formed. The rotation
        derivative is d e / d w = (r x n) / s - e (r x V r) / s^2; the f and principal-point derivatives
        differentiate n (Eq. 16), a, b and L analytically (c = centroid - principal point).
        Jacobian columns: [f if free_f], w1, w2, w3, [c_x, c_y if free_pp]. An optional sixth geometry
        entry, the angular variance (N,) of noise.py, adds to the angle term: sigma^2 / S2 -> sigma^2 / S2
        + k2.
        """
        self._at_pp(pp)
        kappa, ca, cb, d, U, P = self.kappa, self.ca, self.cb, self.d, self.U, self.P
        N = kappa.shape[0]
        L = f * f + self.kappa2
        sq = np.sqrt(L)
        # n = (-f t_y, f t_x, kappa) / sq and braw = b_raw = (-f t_x, -f t_y, c . t), written into U
        n = U[0]
        np.multiply(self.t_perp, f, out=n[:, :2])
        n[:, 2] = kappa
        n /= sq[:, None]
        braw = U[1 + d]
        np.multiply(self.direction, -f, out=braw[:, :2])
        braw[:, 2] = self.ct
        r = R[self.k]
        n3 = n[:, 2]
        a_vec = n3[:, None] * n
        a_vec[:, 2] -= 1.0
        dL = []
        if d:
            p_n = -n3[:, None] * n
            p_n[:, 2] += 1.0  # P_n z = z - n3 n
            # f: n = N[(-t_y, t_x, kappa / f)], so dn/df = -(n3 / f) P_n z, and dL/df = 2 f. The principal
            # point: d kappa = -(t_y, -t_x) . d pp, dn/dkappa = P_n z / sq, dL = 2 kappa d kappa.
            j = 1
            if self.free_f:
                np.multiply(-(n3 / f)[:, None], p_n, out=U[j])
                dL.append(2.0 * f)
                j += 1
            if self.free_pp:
                for dk in (-self.ty, self.tx):
                    np.multiply((dk / sq)[:, None], p_n, out=U[j])
                    dL.append(2 * kappa * dk)
                    j += 1
        # The dot products, one row each: r with every vector of U, [rho, drho_1..d, (r, braw),
        # (r, dbraw_1..d)]; n with [braw, dbraw_1..d], [bn, (dbraw_j, n)]; braw with dn_1..d.
        np.multiply(U, r, out=P[: 2 + 2 * d])
        np.multiply(U[1 + d :], n, out=P[2 + 2 * d : 3 + 3 * d])
        np.multiply(U[1 : 1 + d], braw, out=P[3 + 3 * d :])
        dots = sum3(P)
        rho, rB, bn = dots[0], dots[1 + d], dots[2 + 2 * d]
        A = -(r[:, 2] - n3 * rho)
        b_vec = braw - bn[:, None] * n
        B = rB - bn * rho
        caA = ca * A
        cbB = cb * B
        Q = caA * A + cbB * B
        s2 = np.maximum(Q / L, 1e-300)
        s = np.sqrt(s2)
        e = rho / s
        J = np.empty((N, 3 + d))
        iw = 1 if self.free_f else 0
        # d e / d w = (r x n) / s - e (r x V r) / s^2, both cross products at once:
        # r x y = r[1 2 0] y[2 0 1] - r[2 0 1] y[1 2 0] (the components of vec3.cross_arrays).
        Y = self.Y
        Y[:, 0] = n
        np.multiply((1.0 / L)[:, None], a_vec * caA[:, None] + b_vec * cbB[:, None], out=Y[:, 1])
        X = r[:, None, _NEXT] * Y[:, :, _PREV] - r[:, None, _PREV] * Y[:, :, _NEXT]
        np.subtract(X[:, 0] / s[:, None], (e / s2)[:, None] * X[:, 1], out=J[:, iw : iw + 3])
        if d:
            # d e = d rho / s - rho d(s^2) / (2 s^3), s^2 = Q / L: every derivative (row) at once
            drho, r_db = dots[1 : 1 + d], dots[2 + d : 2 + 2 * d]
            dbn = dots[3 + 2 * d : 3 + 3 * d] + dots[3 + 3 * d :]
            dA = U[1 : 1 + d, :, 2] * rho + n3 * drho
            dB = r_db - dbn * rho - bn * drho
            dQ = self.ca2 * A * dA + self.cb2 * B * dB
            # (dL/df = 2 f is one number for every line)
            dLs = dL[0] if not self.free_pp else np.stack(np.broadcast_arrays(*dL))
            ds2 = (dQ * L - Q * dLs) / (L * L)
            de = drho / s - rho * ds2 / (2 * s2 * s)
            if self.free_f:
                J[:, 0] = de[0]
            if self.free_pp:
                J[:, -2:] = de[-2:].T
        return e, J


def solve_orthogonal_sets(
    geometry,
    set_index,
    R0,
    f0,
    principal_point,
    focal_known=False,
    max_iter=60,
    estimate_principal_point=False,
):
    """Joint estimate of f and R (and optionally the principal point) from three orthogonal sets of lines.

    geometry: tuple (centroid (N, 2), direction (N, 2), count (N,), second_moment (N,), eps (N,)) of all
    lines of all sets, as for ``line_nvectors_with_covariance``, optionally followed by the angular variance
    (N,) radians^2 (noise.py); set_index: (N,) ints 0..2, the row of R
    (scene axis) that each line's vanishing direction must be; R0: (3, 3) right-handed initial rotation (rows
    e1, e2, e3 in the camera frame); f0: initial (or known) focal length, pixels; principal_point: (2,)
    pixels, the initial value when ``estimate_principal_point``.
    Returns (f, R, covariance, cost, dof, principal_point): covariance over the free parameters in the order
    [f], w1, w2, w3, [c_x, c_y] (w the small rotation, radians), for the noise scale of ``eps``; cost is J at
    the solution (~ eps^2 chi2(dof) when eps is the unit scale), dof = N minus the number of parameters.
    Raises CalibrationError when the sets admit no consistent solution.
    """
    k = np.asarray(set_index)
    N = k.shape[0]
    free_f = not focal_known
    free_pp = bool(estimate_principal_point)
    npar = 3 + free_f + 2 * free_pp
    if N < npar + 1:
        raise CalibrationError("Three line sets need at least two lines each.")
    pp = np.array(principal_point, dtype=float)
    R = np.array(R0, dtype=float)
    f = float(f0)
    f_max = 1e7 * f
    model = _JointModel(geometry, k, free_f, free_pp)
    e, J = model.evaluate(R, f, pp)
    cost = float(e @ e)
    lam = 1e-4
    converged = False
    iw = slice(int(free_f), int(free_f) + 3)
    for _ in range(max_iter):
        H = J.T @ J
        g = J.T @ e
        D = _EYE_BY_SIZE[H.shape[0]] * H.diagonal() + 1e-300
        try:
            step = -np.linalg.solve(H + lam * D, g)
        except np.linalg.LinAlgError as err:
            raise CalibrationError(_INCONSISTENT) from err
        if not np.isfinite(step).all():
            raise CalibrationError(_INCONSISTENT)
        w = step[iw]
        # Stop when the step is negligible in absolute terms or against the noise: the predicted decrease
        # -g.step is the squared length of the step in units of the parameters' standard deviations (times
        # the noise scale cost / dof), so 1e-15 cost is a step of ~3e-8 sigma, and smaller decreases are
        # below the round-off of the cost itself.
        pred = -float(g @ step)
        small = (
            float(np.abs(w).max()) < 1e-14
            and (not free_f or abs(step[0]) < 1e-14 * f)
            and (not free_pp or float(np.abs(step[-2:]).max()) < 1e-14 * f)
        )
        if small or pred <= 1e-15 * cost:
            converged = True
            break
        R_new = R @ _rotation(w).T
        f_new = f + min(max(step[0], -0.5 * f), f) if free_f else f
        pp_new = pp + step[-2:] if free_pp else pp
        if not (0 < f_new < f_max):
            raise CalibrationError(_INCONSISTENT)
        e_new, J_new = model.evaluate(R_new, f_new, pp_new)
        cost_new = float(e_new @ e_new)
        if cost_new < cost:
            R, f, pp, e, J, cost = R_new, f_new, pp_new, e_new, J_new, cost_new
            lam = max(lam * 0.1, 1e-12)
        else:
            lam *= 10.0
            if lam > 1e12:
                # No decrease even for a tiny gradient step: the minimum within round-off.
                converged = True
                break
    if not converged:
        raise CalibrationError(_INCONSISTENT)
    H = J.T @ J
    try:
        cov = np.linalg.inv(H)
    except np.linalg.LinAlgError as err:
        raise CalibrationError(_INCONSISTENT) from err
    if not (np.isfinite(cov).all() and (np.diag(cov) > 0).all()):
        raise CalibrationError(_INCONSISTENT)
    # Re-orthonormalise against round-off accumulated by the updates.
    U, _, Vt = np.linalg.svd(R)
    R = U @ Vt
    return f, R, cov, cost, N - npar, pp
