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

import numpy as np

from .errors import CalibrationError
from .vec3 import cross_arrays

_INCONSISTENT = (
    "The three line sets are not consistent with three mutually perpendicular directions seen by one camera; "
    "check that the x, y and z lines follow three perpendicular directions in the scene, or solve with two "
    "sets (options.joint false uses the best pair)."
)


def _rotation(w):
    """Rotation matrix exp([w]x) (Rodrigues), (3, 3)."""
    th = float(np.sqrt(w @ w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if th < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + np.sin(th) / th * K + (1 - np.cos(th)) / th**2 * (K @ K)


def _model(geometry, k, R, f, pp, free_f, free_pp=False):
    """Normalised residuals e_a = (n_a, r_k) / sqrt((r_k, V[n_a] r_k)) (N,) and their Jacobian.

    The Appendix A covariance of lines.py in closed form along r: with G = (c, f), t the image direction,
    n = N[G x T], L = f^2 + kappa^2 (kappa = c_x t_y - c_y t_x), a = P_n (0, 0, -1), b = P_n (-f t, c . t),
    (r, V r) = sigma^2 / L ((r, a)^2 / K + (r, b)^2 / S2), so no 3x3 matrices are formed. The rotation
    derivative is d e / d w = (r x n) / s - e (r x V r) / s^2; the f and principal-point derivatives
    differentiate n (Eq. 16), a, b and L analytically (c = centroid - principal point).
    Jacobian columns: [f if free_f], w1, w2, w3, [c_x, c_y if free_pp]. An optional sixth geometry entry,
    the angular variance (N,) of noise.py, adds to the angle term: sigma^2 / S2 -> sigma^2 / S2 + k2.
    """
    centroid, direction, count, second_moment, eps = geometry[:5]
    k2 = geometry[5] if len(geometry) > 5 else 0.0
    c = centroid - np.asarray(pp, dtype=float)
    tx, ty = direction[:, 0], direction[:, 1]
    cx, cy = c[:, 0], c[:, 1]
    sig2 = 0.5 * np.asarray(eps, dtype=float) ** 2
    kappa = cx * ty - cy * tx
    L = f * f + kappa * kappa
    sq = np.sqrt(L)
    n = np.stack([-f * ty, f * tx, kappa], axis=1) / sq[:, None]
    r = R[k]
    rho = np.einsum("ai,ai->a", n, r)
    n3 = n[:, 2]
    A = -(r[:, 2] - n3 * rho)
    a_vec = n3[:, None] * n
    a_vec[:, 2] -= 1.0
    braw = np.stack([-f * tx, -f * ty, cx * tx + cy * ty], axis=1)
    bn = np.einsum("ai,ai->a", braw, n)
    b_vec = braw - bn[:, None] * n
    B = np.einsum("ai,ai->a", r, braw) - bn * rho
    ca = sig2 / count
    cb = sig2 / second_moment + k2
    Q = ca * A * A + cb * B * B
    s2 = np.maximum(Q / L, 1e-300)
    s = np.sqrt(s2)
    e = rho / s
    Vr = (1.0 / L)[:, None] * (a_vec * (ca * A)[:, None] + b_vec * (cb * B)[:, None])
    cols = []
    p_n = -n3[:, None] * n
    p_n[:, 2] += 1.0  # P_n z = z - n3 n

    def derivative(dn, dbraw, dL):
        drho = np.einsum("ai,ai->a", dn, r)
        dA = dn[:, 2] * rho + n3 * drho
        dbn = np.einsum("ai,ai->a", dbraw, n) + np.einsum("ai,ai->a", braw, dn)
        dB = np.einsum("ai,ai->a", r, dbraw) - dbn * rho - bn * drho
        dQ = 2 * ca * A * dA + 2 * cb * B * dB
        ds2 = (dQ * L - Q * dL) / (L * L)
        return drho / s - rho * ds2 / (2 * s2 * s)

    zero = np.zeros_like(tx)
    if free_f:
        # n = N[(-t_y, t_x, kappa / f)]: dn/df = -(n3 / f) P_n z; d braw / df = (-t, 0); dL/df = 2 f.
        cols.append(derivative(-(n3 / f)[:, None] * p_n, np.stack([-tx, -ty, zero], axis=1), 2 * f))
    Jw = cross_arrays(r, n) / s[:, None] - (e / s2)[:, None] * cross_arrays(r, Vr)
    cols += [Jw[:, 0], Jw[:, 1], Jw[:, 2]]
    if free_pp:
        # c = centroid - pp: d kappa = -(t_y, -t_x) . d pp, d braw3 = -t . d pp; dn/dkappa = P_n z / sq.
        for dk, db3 in ((-ty, -tx), (tx, -ty)):
            dn = (dk / sq)[:, None] * p_n
            cols.append(derivative(dn, np.stack([zero, zero, db3], axis=1), 2 * kappa * dk))
    return e, np.column_stack(cols)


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
    e, J = _model(geometry, k, R, f, pp, free_f, free_pp)
    cost = float(e @ e)
    lam = 1e-4
    converged = False
    iw = slice(int(free_f), int(free_f) + 3)
    for _ in range(max_iter):
        H = J.T @ J
        g = J.T @ e
        D = np.diag(np.diag(H)) + 1e-300
        try:
            step = -np.linalg.solve(H + lam * D, g)
        except np.linalg.LinAlgError as err:
            raise CalibrationError(_INCONSISTENT) from err
        if not np.all(np.isfinite(step)):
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
        e_new, J_new = _model(geometry, k, R_new, f_new, pp_new, free_f, free_pp)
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
    if not (np.all(np.isfinite(cov)) and np.all(np.diag(cov) > 0)):
        raise CalibrationError(_INCONSISTENT)
    # Re-orthonormalise against round-off accumulated by the updates.
    U, _, Vt = np.linalg.svd(R)
    R = U @ Vt
    return f, R, cov, cost, N - npar, pp
