# SPDX-License-Identifier: GPL-3.0-or-later
"""Line noise beyond Appendix A: an endpoint term and an angular term per line, estimated a posteriori.

Appendix A models every point of a line as displaced by isotropic noise, so a line's direction is known
better the longer it is (its angle has variance sigma^2 / S2, S2 = L^2 / 2 for two endpoints). On real
photographs long lines are not that good: lens distortion bends them, labels follow a slightly curved edge,
and scene edges are not exactly parallel. Their residuals against the true vanishing point grow with length
(York Urban: the normalised squared residual is 0.4 for lines under 30 px and 15 for lines over 250 px). We
therefore add to each line's covariance an angular term of variance kappa^2 (radians^2) that does not shrink
with length,

    V[n_a] = sigma^2 V_endpoint,a + kappa^2 b_a b_a^T,

with b_a the unit rotation direction of n_a (lines.LineBundle.parts). sigma^2 is the scale of the Appendix A
covariance (1 when the endpoint noise is given or measured from edge points).

Estimation (maximum likelihood over the sets' residuals). At the vanishing point m of its set, a line's
residual r_a = (m, n_a) has variance (sigma^2 p_a + kappa^2 q_a)(1 - h_a), p_a = (m, V_endpoint,a m),
q_a = (m, b_a)^2, h_a = W_a (n_a, V[m] n_a) the leverage of the line in its vanishing point (they sum to
two per set, the vanishing point's degrees of freedom). With u_a = r_a^2 / (1 - h_a) the log-likelihood is
-1/2 sum (log s_a + u_a / s_a), s_a = sigma^2 p_a + kappa^2 q_a, maximised by Fisher scoring, which is
iterated weighted least squares of u on (p, q) with weights 1 / s_a^2, under kappa^2 >= 0. The vanishing
points themselves depend on the ratio kappa^2 / sigma^2 (Prop. 1 weights), so the caller alternates the two.

The angular term is adopted only when the likelihood-ratio statistic 2 (l(sigma, kappa) - l(sigma_0, 0))
exceeds the 1% point of its null distribution (kappa^2 = 0 lies on the boundary, so the statistic is half
chi2(0) and half chi2(1); the 1% point is 5.41). On data that follow Appendix A the paper's model is kept in
99% of cases, and the reported intervals are the paper's.
"""

import math
from dataclasses import dataclass

import numpy as np

from .stats import chi2_quantile

# 1% point of the 50:50 mixture of chi2(0) and chi2(1): P(chi2(1) > c) = 0.02.
ANGULAR_TEST_THRESHOLD = 5.411894431054476


@dataclass
class VarianceComponents:
    """scale2: sigma^2 (1 when the endpoint noise is known); angular_variance: kappa^2, radians^2;
    loglik: the log-likelihood at the estimate (additive constants dropped); iterations: scoring steps."""

    scale2: float
    angular_variance: float
    loglik: float
    iterations: int


def _loglik(u, s):
    return -0.5 * float((np.log(s) + u / s).sum())


def fit_plain_scale(u, p, scale_known):
    """Maximum likelihood with kappa = 0: sigma^2 = mean(u / p) (1 when known). Returns VarianceComponents."""
    s2 = 1.0 if scale_known else max(float((u / p).mean()), 1e-300)
    return VarianceComponents(s2, 0.0, _loglik(u, s2 * p), 0)


def fit_variance_components(u, p, q, scale_known, start=None, max_iter=200, tol=1e-9):
    """Maximum-likelihood (sigma^2, kappa^2) with E[u_a] = sigma^2 p_a + kappa^2 q_a, u_a ~ s_a chi2(1).

    u: (N,) squared residuals divided by (1 - leverage); p, q: (N,) the endpoint and angular variance
    factors (module docstring), all positive; scale_known: keep sigma^2 = 1 and fit kappa^2 only; start:
    optional (sigma^2, kappa^2) to start from. Fisher scoring = iterated weighted least squares with weights
    1 / s_a^2, projected onto kappa^2 >= 0 (sigma^2 > 0). Returns VarianceComponents.
    """
    u = np.asarray(u, dtype=float)
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    if start is None:
        plain = fit_plain_scale(u, p, scale_known)
        # Start from a split of the plain variance: half of it angular, so that neither term starts at zero.
        s2, k2 = plain.scale2 * (1.0 if scale_known else 0.5), 0.5 * plain.scale2 * float((p / q).mean())
    else:
        s2, k2 = start
        s2 = 1.0 if scale_known else s2
        k2 = max(k2, 0.0)
    steps = 0
    # The weighted sums of each step in one reduction over the rows of a buffer (each row's sum is the
    # one np.sum gives it alone), and the products that do not change between steps formed once: the same
    # values as written out, at a fraction of numpy's per-call cost for tens of lines.
    if scale_known:
        u_minus_p = u - p
        rows = np.empty((2, u.size))
    else:
        rows = np.empty((5, u.size))
    while steps < max_iter:
        steps += 1
        # (with the scale known s2 = 1, and 1 * p = p exactly)
        s = np.maximum((p if scale_known else s2 * p) + k2 * q, 1e-300)
        w = 1.0 / (s * s)
        wq = w * q
        if scale_known:
            np.multiply(wq, u_minus_p, out=rows[0])
            np.multiply(wq, q, out=rows[1])
            squ_p, sqq = rows.sum(axis=1)
            k2_new = max(float(squ_p / sqq), 0.0)
            s2_new = 1.0
        else:
            wp = w * p
            np.multiply(wp, p, out=rows[0])
            np.multiply(wp, q, out=rows[1])
            np.multiply(wq, q, out=rows[2])
            np.multiply(wp, u, out=rows[3])
            np.multiply(wq, u, out=rows[4])
            spp, spq, sqq, spu, squ = rows.sum(axis=1).tolist()
            det = spp * sqq - spq * spq
            if det > 1e-14 * spp * sqq:
                s2_new = (sqq * spu - spq * squ) / det
                k2_new = (spp * squ - spq * spu) / det
            else:
                s2_new, k2_new = spu / spp, 0.0
            if k2_new < 0:
                s2_new, k2_new = spu / spp, 0.0
            if s2_new <= 0:
                # All of the variance is angular: keep a tiny endpoint term so that the weights stay finite.
                k2_new = max(squ / sqq, 0.0)
                s2_new = 1e-9 * k2_new * float((q / p).mean())
        done = abs(s2_new - s2) <= tol * s2_new and abs(k2_new - k2) <= tol * max(k2_new, 1e-300)
        s2, k2 = s2_new, k2_new
        if done:
            break
    s = np.maximum(s2 * p + k2 * q, 1e-300)
    return VarianceComponents(s2, k2, _loglik(u, s), steps)


def angular_noise_deg(angular_variance):
    """kappa in degrees from kappa^2 in radians^2."""
    return math.degrees(math.sqrt(max(angular_variance, 0.0)))


# ----------------------------------------------------------------------------------------------------------
# Edge-point noise: per-line estimates moderated towards their common level


# Up to this many arguments below 6, the recurrences of _digamma and _trigamma run in Python floats.
_FEW_SMALL = 32


def _digamma_step(o, x):
    return o - 1.0 / x


def _trigamma_step(o, x):
    return o + 1.0 / (x * x)


def _recurrence_few(x, out, step):
    """The recurrence of _digamma or _trigamma (``step``: out_i -> step(out_i, x_i), then x_i + 1, while
    x_i < 6) in place on x and out (float arrays of one shape, out zero), element by element in Python
    floats: the same operations as the array loop, which costs a dozen numpy calls per step when a detected
    problem has only a few short lines. Returns False (nothing done) when more than _FEW_SMALL elements are
    below 6."""
    xf, of = x.reshape(-1), out.reshape(-1)
    small = np.flatnonzero(xf < 6.0).tolist()
    if len(small) > _FEW_SMALL:
        return False
    for i in small:
        xi, oi = float(xf[i]), 0.0
        while xi < 6.0:
            oi = step(oi, xi)
            xi += 1.0
        xf[i], of[i] = xi, oi
    return True


def _digamma(x):
    """psi(x) for x > 0: recurrence up to x >= 6, then the asymptotic series (error < 1e-12)."""
    x = np.asarray(x, dtype=float).copy()
    out = np.zeros_like(x)
    if not _recurrence_few(x, out, _digamma_step):
        while np.any(x < 6.0):
            small = x < 6.0
            out[small] -= 1.0 / x[small]
            x[small] += 1.0
    inv2 = 1.0 / (x * x)
    return out + np.log(x) - 0.5 / x - inv2 * (1 / 12 - inv2 * (1 / 120 - inv2 * (1 / 252 - inv2 / 240)))


def _trigamma(x):
    """psi'(x) for x > 0: recurrence up to x >= 6, then the asymptotic series (error < 1e-12)."""
    x = np.asarray(x, dtype=float).copy()
    out = np.zeros_like(x)
    if not _recurrence_few(x, out, _trigamma_step):
        while np.any(x < 6.0):
            small = x < 6.0
            out[small] += 1.0 / (x[small] * x[small])
            x[small] += 1.0
    inv = 1.0 / x
    inv2 = inv * inv
    return out + inv + 0.5 * inv2 + inv * inv2 * (1 / 6 - inv2 * (1 / 30 - inv2 * (1 / 42 - inv2 / 30)))


def _trigamma_scalar(x):
    """_trigamma of one float x > 0, in Python floats: the same operations in the same order, so the same
    value, without numpy's per-call cost (Newton's method below calls it a few times per solve)."""
    out = 0.0
    while x < 6.0:
        out += 1.0 / (x * x)
        x += 1.0
    inv = 1.0 / x
    inv2 = inv * inv
    return out + inv + 0.5 * inv2 + inv * inv2 * (1 / 6 - inv2 * (1 / 30 - inv2 * (1 / 42 - inv2 / 30)))


def _trigamma_inverse(y):
    """x with psi'(x) = y > 0 (Newton's method on 1 / psi', as in Smyth 2004)."""
    x = 0.5 + 1.0 / y if y < 1e6 else 1.0 / math.sqrt(y)
    for _ in range(50):
        t = _trigamma_scalar(x)
        # d/dx psi'(x) = psi''(x), approximated through the series of 1 / psi' (Smyth's update).
        dif = t * (1.0 - t / y) / _tetragamma(x)
        x += dif
        if x <= 0:
            x = 1e-8
        if -dif / x < 1e-10:
            break
    return x


def _tetragamma(x):
    """psi''(x) for x > 0 (recurrence and asymptotic series)."""
    out = 0.0
    while x < 6.0:
        out -= 2.0 / x**3
        x += 1.0
    inv = 1.0 / x
    inv2 = inv * inv
    return out - inv2 - inv * inv2 - inv2 * inv2 * (0.5 - inv2 * (1 / 6 - inv2 * (1 / 6 - inv2 * 3 / 10)))


def moderated_variances(s2, dof):
    """Per-line noise variances shrunk towards their common level (empirical Bayes, Smyth 2004).

    s2: (N,) per-line variance estimates (eps^2 of the edge-point fits), dof: (N,) their degrees of freedom
    (points - 2). The true variances are taken to scatter about s0^2 as s0^2 nu0 / chi2(nu0); nu0 and s0^2
    come from the mean and the variance of log s2 (digamma and trigamma moments), and each line gets the
    posterior value (nu0 s0^2 + dof s2) / (nu0 + dof). A line fitted to a few points thus borrows strength
    from the others, while lines that really differ keep their own level (nu0 small). With a dozen lines
    the spread of log s2 is itself uncertain, so the lines are first tested for a common level (Bartlett's
    test at 5%); when they pass, or when the spread of the s2 is no more than their sampling spread, nu0 is
    infinite and every line gets the pooled value.
    Returns (s2_moderated (N,), nu0 (float, inf for pooling), s0^2).
    """
    s2 = np.maximum(np.asarray(s2, dtype=float), 1e-300)
    d = np.asarray(dof, dtype=float)
    total = float(d.sum())
    pooled = float((d * s2).sum() / total)
    N = s2.size
    if N < 3:
        return s2.copy(), 0.0, pooled
    bartlett = (total * math.log(pooled) - float((d * np.log(s2)).sum())) / (
        1.0 + (float((1.0 / d).sum()) - 1.0 / total) / (3.0 * (N - 1))
    )
    if bartlett <= chi2_quantile(0.95, N - 1):
        return np.full(N, pooled), math.inf, pooled
    e = np.log(s2) - _digamma(d / 2) + np.log(d / 2)
    mean = float(e.mean())
    excess = float(((e - mean) ** 2).sum() / (N - 1) - _trigamma(d / 2).mean())
    if excess <= 0:
        return np.full(N, pooled), math.inf, pooled
    nu0 = 2.0 * _trigamma_inverse(excess)
    s02 = math.exp(mean + float(_digamma(np.array([nu0 / 2]))[0]) - math.log(nu0 / 2))
    return (nu0 * s02 + d * s2) / (nu0 + d), nu0, s02
