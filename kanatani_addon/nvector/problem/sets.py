# SPDX-License-Identifier: GPL-3.0-or-later
"""The solves of f and R from two or three sets of lines, and the principal point estimate.

Two sets: f by Eq. (17) at its fixed point (focal_loop.py), R by Appendix C with e3 = e1 x e2, and the 4x4
covariance over (f, rotation vector) including the correlation of the two directions through f. Three
sets: f and R jointly under orthogonality (joint.py), started from the pair with the smallest V[f], or with
``options.joint`` false the paper's best pair. ``_estimate_principal_point`` starts from the orthocentre of
the three vanishing points. R (3, 3) rows = scene axes in camera coordinates (x right, y down, z forward).
docs/design.md "Two and three sets", "Signs of the axes".
"""

import math

import numpy as np

from .. import vec3
from ..errors import CalibrationError
from ..focal import focal_gradient_py, focal_variance, focal_variance_py
from ..frame import frame_rotation_jacobian_py, orthonormal_frame_py, weights_py
from ..joint import solve_orthogonal_sets
from ..nvectors import rescale_point_nvectors, rescale_point_py
from ..principal_point import principal_point_from_vanishing_points, vanishing_point_pixel_covariance
from ..vec3 import inverse_array
from .focal_loop import _align_signs, _focal_pair, _rescaled_cov, _scale_hint, _solve_pair_focal
from .vanishing import (
    _at_infinity_z,
    _batch,
    _check_distinct_vps,
    _default_signs,
    _sign_roles,
    _undetermined_message,
    _vanishing_points,
)

# ----------------------------------------------------------------------------------------------------------
# Frames


def _third_axis_sign(A, B):
    """Sign of e_A x e_B as the remaining axis of a right-handed frame."""
    return 1.0 if (B - A) % 3 == 1 else -1.0


def _frame_from_two(dA, cA, dB, cB, A, B):
    """Rotation R (rows e_X, e_Y, e_Z as 3-tuples) from two signed directions of axes A, B (Appendix C; cA,
    cB their covariances as six symmetric entries), and the map L (three rows of six) from (d dA, d dB) to
    the small rotation of the frame."""
    wA, wB = weights_py(cA[0] + cA[3] + cA[5], cB[0] + cB[3] + cB[5])
    F = orthonormal_frame_py(dA, dB, wA, wB)
    R = [None, None, None]
    R[A] = F[0]
    R[B] = F[1]
    R[3 - A - B] = vec3.scale(_third_axis_sign(A, B), F[2])
    return tuple(R), frame_rotation_jacobian_py(F[0], F[1], wA, wB)


def _frame_from_three(d, V, axes):
    """Weighted orthogonal Procrustes of three signed directions onto the axes (rows of R)."""
    M = np.zeros((3, 3))
    w = []
    for dk, Vk, A in zip(d, V, axes, strict=True):
        tr = float(np.trace(Vk))
        wk = 1.0 / tr if tr > 0 else 1.0
        w.append(wk)
        M[:, A] = wk * dk
    U, _, Vt = np.linalg.svd(M)
    Q = U @ np.array(((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, np.linalg.det(U @ Vt)))) @ Vt
    R = Q.T
    H = np.zeros((3, 3))
    B = np.zeros((3, 3))
    for Vk, A, wk in zip(V, axes, w, strict=True):
        e = R[A]
        # (I - e e^T and [e]x as np.eye, np.outer and the nested list of e's entries give them)
        H += wk * (_EYE3 - e[:, None] * e[None, :])
        e0, e1, e2 = e.tolist()
        X = np.array(((0.0, -e2, e1), (e2, 0.0, -e0), (-e1, e0, 0.0)))
        B += wk**2 * X @ Vk @ X.T
    Hi = inverse_array(H)
    return R, Hi @ B @ Hi


_EYE3 = np.eye(3)


def _orthogonality(da, ca, db, cb, scale2):
    """Angle (degrees) between two directions (3-tuples) and |cos| in units of its standard deviation (ca,
    cb: covariances as six symmetric entries, scaled by scale2)."""
    c = vec3.dot(da, db)
    c = -1.0 if c < -1.0 else (1.0 if c > 1.0 else c)
    angle = math.degrees(math.acos(c))
    var = scale2 * (vec3.sym_quad(ca, db) + vec3.sym_quad(cb, da))
    z = abs(c) / math.sqrt(var) if var > 0 else (0.0 if abs(c) < 1e-12 else math.inf)
    return angle, z


def _rows(M):
    """A 3x3 (or k x k) matrix, numpy or nested sequences, as a tuple of row tuples of floats."""
    if isinstance(M, np.ndarray):
        return tuple(tuple(r) for r in M.tolist())
    if type(M) is tuple and type(M[0]) is tuple and type(M[0][0]) is float:
        return M
    return tuple(tuple(float(x) for x in r) for r in M)


def _solve_two(sets, mapping, s, noise_known, origin_px, reference=None):
    """f (Eq. 17) and R (Appendix C) from two sets. origin_px (2,) pixels: the pose origin, which fixes the
    remaining axis sign of an X-Y pair. ``reference`` (signs, vps, f_ref), optional: the signs decided on
    these sets' vanishing points at f_ref by the caller (three sets, the best pair), carried over.
    All 3x3 algebra in plain floats (vec3): R as three row tuples, cov_w (3x3) and cov_fw (4x4, over f and
    the small rotation w) as nested tuples."""
    sa, sb = sets
    f_start = s.focal if s.focal is not None else s.size
    if s.focal is None:
        f, a, b = _solve_pair_focal(sa, sb, s, noise_known, f_start)
        var_f = focal_variance_py(a.mt, a.ct, b.mt, b.ct, f)
        method = "eq17"
    else:
        f = s.focal
        a, b = _vanishing_points([sa, sb], s.pp, f, s.weighting)
        _check_distinct_vps(a, b)
        var_f = 0.0
        method = "given"
    if reference is None:
        signs, against = _default_signs([a, b], mapping, s.pp, f, origin_px)
    else:
        ref_signs, ref_vps, f_ref = reference
        signs, against = dict(ref_signs), {}
        for vp in (a, b):
            old = next(v for v in ref_vps if v.set is vp.set)
            if vec3.dot(vp.mt, rescale_point_py(old.mt, f_ref, f)) < 0:
                signs[vp.set.name] = -signs[vp.set.name]
    sign_a, sign_b = signs[sa.name], signs[sb.name]
    A, ta = mapping[sa.name]
    B, tb = mapping[sb.name]
    ka, kb = ta * sign_a, tb * sign_b
    R, L = _frame_from_two(vec3.scale(ka, a.mt), a.ct, vec3.scale(kb, b.mt), b.ct, A, B)
    # Linear map M (4 x 6) from the two vanishing points (as estimated, m3 >= 0) to (f, w): w = L S dm with
    # S the signs of the two directions.
    LS = [(ka * r[0], ka * r[1], ka * r[2], kb * r[3], kb * r[4], kb * r[5]) for r in L]
    if s.focal is None:
        # f depends on both vanishing points, so the directions rescaled to f are correlated: with
        # df = g . dm (Eq. 17) a direction moves by dm + P_m z m3 / f df (Eq. 16 at f_hat = f), so the
        # rotation rows are L S (I + a G^T) = L S + (L S a) G^T.
        g1, g2 = focal_gradient_py(a.mt, b.mt, f)
        G = g1 + g2
        (p1, p2, p3), (q1, q2, q3) = a.mt, b.mt
        ka3, kb3 = p3 / f, q3 / f
        v0, v1, v2 = -p3 * p1 * ka3, -p3 * p2 * ka3, (1.0 - p3 * p3) * ka3
        v3, v4, v5 = -q3 * q1 * kb3, -q3 * q2 * kb3, (1.0 - q3 * q3) * kb3
        G0, G1, G2, G3, G4, G5 = G
        rows = [G]
        for r0, r1, r2, r3, r4, r5 in LS:
            ra = r0 * v0 + r1 * v1 + r2 * v2 + r3 * v3 + r4 * v4 + r5 * v5
            rows.append((r0 + ra * G0, r1 + ra * G1, r2 + ra * G2, r3 + ra * G3, r4 + ra * G4, r5 + ra * G5))
    else:
        rows = [(0.0,) * 6] + LS
    cov_fw = _sandwich_blocks(rows, a.ct, b.ct)
    cov_w = tuple(r[1:] for r in cov_fw[1:])
    return {
        "f": f,
        "R": R,
        "var_f": var_f,
        "cov_w": cov_w,
        "cov_fw": cov_fw,
        "vps": [a, b],
        "method": method,
        "chi2": a.chi2 + b.chi2,
        "dof": len(sa) + len(sb) - 4,
        "signs": {sa.name: sign_a, sb.name: sign_b},
        "against": against,
        "warnings": [],
    }


def _sandwich_blocks(M, ca, cb):
    """M C M^T (k x k, nested tuples) for M with k rows of six and C = diag(CA, CB), two symmetric 3x3
    blocks given by their six entries."""
    a11, a12, a13, a22, a23, a33 = ca
    b11, b12, b13, b22, b23, b33 = cb
    P = []
    for r0, r1, r2, r3, r4, r5 in M:
        P.append(
            (
                a11 * r0 + a12 * r1 + a13 * r2,
                a12 * r0 + a22 * r1 + a23 * r2,
                a13 * r0 + a23 * r1 + a33 * r2,
                b11 * r3 + b12 * r4 + b13 * r5,
                b12 * r3 + b22 * r4 + b23 * r5,
                b13 * r3 + b23 * r4 + b33 * r5,
            )
        )
    k = len(M)
    out = [[0.0] * k for _ in range(k)]
    for i in range(k):
        p0, p1, p2, p3, p4, p5 = P[i]
        for j in range(i, k):
            q0, q1, q2, q3, q4, q5 = M[j]
            out[i][j] = out[j][i] = p0 * q0 + p1 * q1 + p2 * q2 + p3 * q3 + p4 * q4 + p5 * q5
    return tuple(tuple(r) for r in out)


def _solve_three(sets, mapping, s, noise_known):
    local_warnings = []
    f_hat = s.focal if s.focal is not None else s.size
    vps = _vanishing_points(sets, s.pp, f_hat, s.weighting)
    signs, against = _default_signs(vps, mapping, s.pp, f_hat)
    axes = [mapping[vp.set.name][0] for vp in vps]
    tsign = [mapping[vp.set.name][1] for vp in vps]
    if tsign[0] * tsign[1] * tsign[2] < 0:
        # The defaults are right-handed, so the user's axes signs made the frame left-handed. Reverse one set
        # the user did not reverse: the remaining (derived) set, else the drawn one, so that Z stays up.
        drawn, vertical, remaining = _sign_roles([vp.set.name for vp in vps], mapping)
        candidates = [n for n in (remaining, drawn, vertical) if mapping[n][1] > 0] or [remaining]
        name = candidates[0]
        signs[name] = -signs[name]
        if name in against:
            sg, ag = against[name]
            against[name] = (-sg, ag)
        local_warnings.append(
            f"The axes signs make the three sets a left-handed frame, so the {name} set was also reversed "
            "to keep the frame right-handed (Z = X x Y); reverse two axes, or none, to silence this."
        )
    d = [tsign[i] * signs[vp.set.name] * vp.m for i, vp in enumerate(vps)]
    # Initial f: the pair with the smallest V[f] (Eq. 18), evaluated at that pair's f.
    if s.focal is None:
        best = None
        first_err = None
        for i, j in ((0, 1), (0, 2), (1, 2)):
            a, b = vps[i], vps[j]
            try:
                fp = _focal_pair(a, b, f_hat, _scale_hint([a, b], s, noise_known))
            except CalibrationError as err:
                first_err = first_err or err
                continue
            ma = rescale_point_nvectors(a.m, f_hat, fp)
            mb = rescale_point_nvectors(b.m, f_hat, fp)
            Va = _rescaled_cov(a.m, a.cov, f_hat, fp)
            Vb = _rescaled_cov(b.m, b.cov, f_hat, fp)
            var = focal_variance(ma, Va, mb, Vb, fp)
            if best is None or var < best[0]:
                # (the pair's rescaled points and covariances start the joint solve below)
                best = (var, fp, i, j, {i: (ma, Va), j: (mb, Vb)})
        if best is None:
            raise first_err
        f0 = best[1]
    else:
        f0 = s.focal
    if not s.joint and not s.estimate_pp:
        total = sum(len(ls) for ls in sets)
        if s.focal is None:
            # The paper's way: f and R from the pair with the smallest V[f]; the third set is checked only.
            i, j = best[2], best[3]
            core = _solve_two(
                [sets[i], sets[j]], mapping, s, noise_known, None, reference=(signs, vps, f_hat)
            )
            f = core["f"]
            vps_f = _vanishing_points(sets, s.pp, f, s.weighting)
            _align_signs(vps, vps_f, f_hat, f, signs, against)
            core.update(
                vps=vps_f,
                method="eq17_best_pair",
                chi2=sum(v.chi2 for v in vps_f),
                dof=total - 6,
                signs=signs,
                against=against,
                warnings=local_warnings,
            )
            return core
        f = s.focal
        vps_f = _vanishing_points(sets, s.pp, f, s.weighting)
        _align_signs(vps, vps_f, f_hat, f, signs, against)
        d_f = [tsign[k] * signs[vp.set.name] * vp.m for k, vp in enumerate(vps_f)]
        R, cov_w = _frame_from_three(d_f, [v.cov for v in vps_f], axes)
        cov_fw = np.zeros((4, 4))
        cov_fw[1:, 1:] = cov_w
        return {
            "f": f,
            "R": R,
            "var_f": 0.0,
            "cov_w": cov_w,
            "cov_fw": cov_fw,
            "vps": vps_f,
            "method": "given",
            "chi2": sum(v.chi2 for v in vps_f),
            "dof": total - 6,
            "signs": signs,
            "against": against,
            "warnings": local_warnings,
        }
    ks = [tsign[k] * signs[vp.set.name] for k, vp in enumerate(vps)]
    d0, V0 = _rescaled_directions(vps, ks, d, f_hat, f0, best[4] if s.focal is None else {})
    R0, _ = _frame_from_three(d0, V0, axes)
    geometry = tuple(_batch(sets).geometry)
    set_index = np.concatenate([np.full(len(ls), axes[i]) for i, ls in enumerate(sets)])
    f, R, cov, cost, dof, pp = solve_orthogonal_sets(
        geometry,
        set_index,
        R0,
        f0,
        s.pp,
        focal_known=s.focal is not None,
        estimate_principal_point=s.estimate_pp,
    )
    if not (0 < f < 1e7 * s.size):
        raise CalibrationError(_undetermined_message(min(vps, key=lambda v: abs(v.m[2])).set.name))
    pp_cov = None
    if s.estimate_pp:
        _check_estimated_principal_point(pp, s)
        s.pp = pp
        pp_cov = cov[-2:, -2:]
    # f is a numpy scalar from the LM steps: a float from here on, as in the two-set solve (the same value;
    # the result then needs no conversion, output._plain_finite)
    f = float(f)
    vps_f = _vanishing_points(
        sets, s.pp, f, s.weighting, [rescale_point_nvectors(vp.m, f_hat, f) for vp in vps]
    )
    _align_signs(vps, vps_f, f_hat, f, signs, against)
    i0 = 1 if s.focal is None else 0
    var_f = cov[0, 0] if s.focal is None else 0.0
    cov_w = cov[i0 : i0 + 3, i0 : i0 + 3]
    cov_fw = np.zeros((4, 4))
    cov_fw[4 - (3 + i0) :, 4 - (3 + i0) :] = cov[: 3 + i0, : 3 + i0]
    cov_fwp = None
    if s.estimate_pp:
        cov_fwp = np.zeros((6, 6))
        cov_fwp[1 - i0 :, 1 - i0 :] = cov
    return {
        "f": f,
        "R": R,
        "var_f": var_f,
        "cov_w": cov_w,
        "vps": vps_f,
        "method": "joint3",
        "chi2": cost,
        "dof": dof,
        "signs": signs,
        "against": against,
        "warnings": local_warnings,
        "sep_chi2": sum(v.chi2 for v in vps_f),
        "sep_dof": sum(len(ls) for ls in sets) - 6,
        "pp_cov": pp_cov,
        "cov_fw": cov_fw,
        "cov_fwp": cov_fwp,
    }


def _rescaled_directions(vps, ks, d, f_hat, f0, done):
    """The signed directions d_k = ks_k m_k (3,) of the vanishing points vps (computed at f_hat) and their
    covariances, rescaled to f0 by Eq. (16); done {k: (m_k, V_k) rescaled to f0}: those of the best pair,
    rescaled already (the sign ks_k = +-1 commutes with the rescaling exactly)."""
    d0, V0 = [], []
    for k, vp in enumerate(vps):
        if k in done:
            m0, Vk = done[k]
            d0.append(ks[k] * m0)
            V0.append(Vk)
        else:
            d0.append(rescale_point_nvectors(d[k], f_hat, f0))
            V0.append(_rescaled_cov(vp.m, vp.cov, f_hat, f0))
    return d0, V0


def _check_estimated_principal_point(p, s):
    if not (-0.5 * s.W <= p[0] <= 1.5 * s.W and -0.5 * s.H <= p[1] <= 1.5 * s.H):
        raise CalibrationError(
            f"The principal point from the three vanishing points ({p[0]:.0f}, {p[1]:.0f}) lies far "
            "outside the image, so the vanishing points are too uncertain; turn estimate_principal_point "
            "off."
        )


def _estimate_principal_point(sets, s, noise_known):
    """Initial principal point: the orthocentre of the three vanishing points (principal_point.py), re-solved
    twice with the line N-vectors at the new principal point and focal length. Sets s.pp; the joint solver
    then refines it together with f and R."""
    f = s.focal if s.focal is not None else s.size
    pp = s.pp.copy()
    for _ in range(3):
        vps = _vanishing_points(sets, pp, f, s.weighting)
        v = []
        cv = []
        for vp in vps:
            if abs(vp.m[2]) < 1e-9 or _at_infinity_z(vp, _scale_hint(vps, s, noise_known)) < 3.0:
                raise CalibrationError(
                    f"The principal point cannot be estimated because the {vp.set.name} lines are (nearly) "
                    "parallel in the image; turn estimate_principal_point off, or use a view in which all "
                    "three sets converge."
                )
            px, c = vanishing_point_pixel_covariance(vp.m, vp.cov, pp, f)
            v.append(px)
            cv.append(c)
        p, f_new, _ = principal_point_from_vanishing_points(np.array(v), np.array(cv))
        _check_estimated_principal_point(p, s)
        pp, f = p, (s.focal if s.focal is not None else f_new)
    s.pp = pp
    s.pp_source = "estimated"
