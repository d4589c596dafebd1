# SPDX-License-Identifier: GPL-3.0-or-later
"""The focal length of a pair of vanishing points and its conditioning loop (Eqs. 16-18, Prop. 3).

``_solve_pair_focal`` estimates f from two orthogonal sets by Eq. (17), re-forms the lines' N-vectors at the
new f (Eq. 16 rescaling, covariances from the raw pixels) and re-intersects them until f and the vanishing
points settle to FOCAL_TOL of their standard deviations; V[f] is Eq. (18) with the erratum, evaluated at
that f. N-vectors are 3-tuples in the camera frame (x right, y down, z forward); covariances six-entry
symmetric tuples (vec3.py); f in pixels. Why the loop: docs/design.md "Conditioning".
"""

import math

import numpy as np

from .. import vec3
from ..errors import CalibrationError
from ..focal import focal_py, focal_variance_py
from ..nvectors import rescale_point_py
from .vanishing import (
    _VP,
    _at_infinity_z,
    _check_distinct_vps,
    _not_orthogonal_message,
    _undetermined_message,
    _vanishing_points,
)

# The f-loop stops when a pass changes f, and its weight refresh moves the vanishing points, by less than
# this fraction of their standard deviations (Eq. 18, Prop. 2).
FOCAL_TOL = 1e-4


def _focal_pair(a, b, f, scale2_hint):
    """Eq. (17) for two vanishing points computed at f, with errors worded for the user."""
    _check_distinct_vps(a, b)
    if abs(a.mt[2]) < 1e-12 or abs(b.mt[2]) < 1e-12:
        name = a.set.name if abs(a.mt[2]) <= abs(b.mt[2]) else b.set.name
        raise CalibrationError(_undetermined_message(name))
    if math.hypot(a.mt[0], a.mt[1]) < 1e-12 or math.hypot(b.mt[0], b.mt[1]) < 1e-12:
        raise CalibrationError(_at_centre_message(_nearer_centre(a, b)))
    try:
        return focal_py(a.mt, b.mt, f)
    except CalibrationError as err:
        za, zb = _at_infinity_z(a, scale2_hint), _at_infinity_z(b, scale2_hint)
        if min(za, zb) < 2.0:
            raise CalibrationError(_undetermined_message(a.set.name if za <= zb else b.set.name)) from err
        raise CalibrationError(_not_orthogonal_message(a.set.name, b.set.name)) from err


def _nearer_centre(a, b):
    """The name of the set whose vanishing point lies nearer the principal point (in angle: the larger
    |m3| / |(m1, m2)|)."""
    ra = math.hypot(a.mt[0], a.mt[1]) / max(abs(a.mt[2]), 1e-300)
    rb = math.hypot(b.mt[0], b.mt[1]) / max(abs(b.mt[2]), 1e-300)
    return a.set.name if ra <= rb else b.set.name


def _at_centre_message(name):
    return (
        f"The focal length is undetermined because the {name} lines meet at (or very near) the principal "
        f"point, the image centre: Eq. (17) needs both vanishing points away from it; give the focal length "
        f"(focal_px), or take the photo with the camera turned so that the {name} lines converge elsewhere."
    )


def _scale_hint(vps, s, noise_known):
    if noise_known:
        return 1.0
    chi2 = sum(v.chi2 for v in vps)
    dof = sum(len(v.set) - 2 for v in vps)
    return chi2 / dof if dof > 0 and chi2 > 0 else 1.0


def _rescaled_vp(vp, f_new):
    """The vanishing point vp (computed at vp.f) as seen at the nearby focal length f_new: m rescaled by
    Eq. (16) and its covariance by the Jacobian of that map, J = (I - m' m'^T) diag(1, 1, k) / |q| with
    q = diag(1, 1, k) m, k = f_new / f, m' = q / |q| (as _rescaled_cov, in plain floats). chi2 is the one
    at vp.f (it changes only to second order)."""
    k = f_new / vp.f
    m1, m2, m3 = vp.mt
    m3 = k * m3
    inv = 1.0 / math.sqrt(m1 * m1 + m2 * m2 + m3 * m3)
    u1, u2, u3 = m1 * inv, m2 * inv, m3 * inv
    c11, c12, c13, c22, c23, c33 = vp.ct
    # D C D / |q|^2 with D = diag(1, 1, k), then the projection P X P = X - u w^T - w u^T + (u, w) u u^T
    # with w = X u.
    i2 = inv * inv
    c11, c12, c13, c22, c23, c33 = (
        c11 * i2,
        c12 * i2,
        c13 * k * i2,
        c22 * i2,
        c23 * k * i2,
        c33 * k * k * i2,
    )
    w1 = c11 * u1 + c12 * u2 + c13 * u3
    w2 = c12 * u1 + c22 * u2 + c23 * u3
    w3 = c13 * u1 + c23 * u2 + c33 * u3
    uw = u1 * w1 + u2 * w2 + u3 * w3
    ct = (
        c11 - 2.0 * u1 * w1 + uw * u1 * u1,
        c12 - u1 * w2 - w1 * u2 + uw * u1 * u2,
        c13 - u1 * w3 - w1 * u3 + uw * u1 * u3,
        c22 - 2.0 * u2 * w2 + uw * u2 * u2,
        c23 - u2 * w3 - w2 * u3 + uw * u2 * u3,
        c33 - 2.0 * u3 * w3 + uw * u3 * u3,
    )
    return _VP(vp.set, f_new, (u1, u2, u3), ct, vp.chi2, move=vp.move)


def _solve_pair_focal(sa, sb, s, noise_known, f_start, initial=None):
    """The f-loop of the design notes for two sets: returns (f, vp_a, vp_b) with f converged.

    f is the fixed point of f -> Eq. (17) applied to the vanishing points computed at f, with the Prop. 1
    weights at their own fixed point too. Each pass makes one weight refresh (the first from the uniform
    start, later ones warm-started from the previous pass's vanishing points), so weights and f converge
    together, and the secant method on r(f) = Eq17(f) - f converges in a few passes where plain
    substitution needs about eight. The loop stops when f changes by less than 1e-12 relative, or when the
    last pass changed f by less than FOCAL_TOL of its standard deviation (Eq. 18) and its refresh moved each
    vanishing point by less than FOCAL_TOL of its own (Prop. 2): the result is then the fixed point to
    about that accuracy, far below the statistical uncertainty.
    """
    f = f_start
    init = initial
    prev = None
    pair = [sa, sb]
    dof = len(sa) + len(sb) - 4
    tol2 = FOCAL_TOL * FOCAL_TOL
    last = None
    for _ in range(60):
        try:
            a, b = _vanishing_points(pair, s.pp, f, s.weighting, init, iterations=1, near=True)
        except CalibrationError as err:
            # Eq. (17) drove f towards 0 (a vanishing point near the principal point), and at such an f
            # every line's N-vector is nearly (0, 0, 1): the lines then look collinear, which is not the
            # cause. Say what is.
            if last is not None and f < 1e-3 * s.size:
                raise CalibrationError(_at_centre_message(_nearer_centre(*last))) from err
            raise
        last = (a, b)
        # _scale_hint for the pair, inline (chi2 is summed only when it is needed).
        hint = 1.0
        if not noise_known and dof > 0:
            chi2 = a.chi2 + b.chi2
            if chi2 > 0:
                hint = chi2 / dof
        g = _focal_pair(a, b, f, hint)
        if not (0 < g < 1e7 * s.size):
            weak = sa.name if abs(a.mt[2]) <= abs(b.mt[2]) else sb.name
            raise CalibrationError(_undetermined_message(weak))
        r = g - f
        if abs(r) <= 1e-12 * f:
            return g, a, b
        if prev is not None:
            var = focal_variance_py(a.mt, a.ct, b.mt, b.ct, f) * hint
            if r * r <= tol2 * var:
                # A change far below the statistical uncertainty of f (Eq. 18) is no change: stop there
                # rather than chase the last digits (noise-free data still converge to 1e-12), once the
                # weights have settled too. The moves are at unit noise, like the covariances: hint
                # scales both to the noise level. The vanishing points go with f = g, rescaled (Eq. 16):
                # f moves them by more than their own deviation allows where f is far less certain than
                # they are.
                if a.move <= tol2 * hint and b.move <= tol2 * hint:
                    return g, _rescaled_vp(a, g), _rescaled_vp(b, g)
                # f has settled but the weights have not: refresh them again at the same f (the lines
                # there are at hand) rather than start a pass at a new f.
                init = [a.mt, b.mt]
                continue
        f_next = g
        if prev is not None and r != prev[1]:
            cand = f - r * (f - prev[0]) / (r - prev[1])
            if 0.5 * g < cand < 2.0 * g:
                f_next = cand
        prev = (f, r)
        init = [rescale_point_py(a.mt, f, f_next), rescale_point_py(b.mt, f, f_next)]
        f = f_next
    # Not converged in 60 passes (never seen): evaluate once more at the last f.
    a, b = _vanishing_points([sa, sb], s.pp, f, s.weighting, init)
    return f, a, b


def _rescaled_cov(m, V, f_old, f_new):
    """Covariance of N[diag(1, 1, k) m] (Eq. 16, k = f_new / f_old) to first order."""
    k = f_new / f_old
    q = np.array([m[0], m[1], k * m[2]])
    # |q| as np.linalg.norm forms it (the square root of q . q), without its checks
    nq = math.sqrt(q.dot(q))
    mq = q / nq
    D = np.array(((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, k)))
    J = (_EYE3 - mq[:, None] * mq[None, :]) @ D / nq
    return J @ V @ J.T


_EYE3 = np.eye(3)


def _align_signs(vps_old, vps_new, f_old, f_new, signs, against):
    """Keep each set's drawn sign attached to the same direction after re-solving at another f (the
    intersection returns m3 >= 0, which can flip for a vanishing point near infinity)."""
    for old, new in zip(vps_old, vps_new, strict=True):
        if vec3.dot(new.mt, rescale_point_py(old.mt, f_old, f_new)) < 0:
            name = new.set.name
            signs[name] = -signs[name]
            if name in against:
                sg, ag = against[name]
                against[name] = (-sg, ag)
