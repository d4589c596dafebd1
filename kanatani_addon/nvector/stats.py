# SPDX-License-Identifier: GPL-3.0-or-later
"""The quantiles the solver's tests and intervals use: one Student t, one chi-square (stdlib only).

``t_quantile(p, dof)`` is the p quantile of Student's t with ``dof`` degrees of freedom (for a two-sided 95%
interval, p = 0.975); ``chi2_quantile(p, dof)`` the p quantile of chi^2(dof). Both solve CDF(x) = p by a
safeguarded Newton iteration on the exact distribution function (the regularised incomplete beta and gamma
functions, evaluated by their series / continued fractions), started from the classical approximations
(Cornish-Fisher for t, Wilson-Hilferty for chi-square). They agree with scipy.stats to ~1e-12 relative for
any dof > 0, including fractional and low dof (tests/nvector/test_stats.py), so no caller needs a table.
"""

import functools
import math

__all__ = ["chi2_quantile", "normal_quantile", "t_quantile"]

_EPS = 1e-15
_TINY = 1e-300
_MAX_TERMS = 100000


def normal_quantile(p):
    """The p quantile of the standard normal distribution, 0 < p < 1 (Acklam's rational start, refined
    by two Halley steps on math.erfc, to full double precision)."""
    if not 0.0 < p < 1.0:
        raise ValueError("p must lie strictly between 0 and 1")
    # Start: the inverse of the tail by a rough rational form, then Halley on Phi(x) - p.
    q = min(p, 1.0 - p)
    t = math.sqrt(-2.0 * math.log(q))
    x = t - (2.515517 + 0.802853 * t + 0.010328 * t * t) / (
        1.0 + 1.432788 * t + 0.189269 * t * t + 0.001308 * t**3
    )
    for _ in range(3):
        # Upper tail Q(x) = erfc(x / sqrt 2) / 2 is accurate where q is small.
        e = 0.5 * math.erfc(x / math.sqrt(2.0)) - q
        d = math.exp(-0.5 * x * x) / math.sqrt(2.0 * math.pi)
        u = e / d
        x = x + u / (1.0 - 0.5 * x * u)
    return x if p > 0.5 else -x


def _beta_cf(a, b, x):
    """Continued fraction of the regularised incomplete beta function (modified Lentz)."""
    c, d = 1.0, 1.0 - (a + b) * x / (a + 1.0)
    d = 1.0 / (d if abs(d) > _TINY else _TINY)
    h = d
    for m in range(1, _MAX_TERMS):
        for num in (
            m * (b - m) * x / ((a + 2 * m - 1) * (a + 2 * m)),
            -(a + m) * (a + b + m) * x / ((a + 2 * m) * (a + 2 * m + 1)),
        ):
            d = 1.0 + num * d
            d = 1.0 / (d if abs(d) > _TINY else _TINY)
            c = 1.0 + num / c
            c = c if abs(c) > _TINY else _TINY
            h *= d * c
        if abs(d * c - 1.0) < _EPS:
            break
    return h


def _incomplete_beta(a, b, x):
    """I_x(a, b), the regularised incomplete beta function, 0 <= x <= 1."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    log_front = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    if x < (a + 1.0) / (a + b + 2.0):
        return math.exp(log_front) * _beta_cf(a, b, x) / a
    return 1.0 - math.exp(log_front) * _beta_cf(b, a, 1.0 - x) / b


def _lower_gamma(a, x):
    """P(a, x), the regularised lower incomplete gamma function, x >= 0."""
    if x <= 0.0:
        return 0.0
    log_front = a * math.log(x) - x - math.lgamma(a)
    if x < a + 1.0:
        # Series: P = x^a e^-x / Gamma(a + 1) * sum x^n / ((a + 1) ... (a + n)).
        term = total = 1.0 / a
        n = a
        for _ in range(_MAX_TERMS):
            n += 1.0
            term *= x / n
            total += term
            if abs(term) < abs(total) * _EPS:
                break
        return math.exp(log_front) * total
    # Continued fraction for Q = 1 - P (modified Lentz).
    b = x + 1.0 - a
    c = 1.0 / _TINY
    d = 1.0 / b
    h = d
    for i in range(1, _MAX_TERMS):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = 1.0 / (d if abs(d) > _TINY else _TINY)
        c = b + an / c
        c = c if abs(c) > _TINY else _TINY
        h *= d * c
        if abs(d * c - 1.0) < _EPS:
            break
    return 1.0 - math.exp(log_front) * h


def _solve_increasing(cdf, log_pdf, p, x0, lo, hi):
    """x with cdf(x) = p for an increasing cdf on (lo, hi): Newton from x0, bisection when a step leaves
    the bracket that the evaluated points keep."""
    x = min(max(x0, lo), hi) if math.isfinite(hi) else max(x0, lo)
    for _ in range(200):
        e = cdf(x) - p
        if e == 0.0:
            return x
        if e > 0.0:
            hi = x
        else:
            lo = x
        step = e / math.exp(log_pdf(x))
        new = x - step
        if not (lo < new < hi) or not math.isfinite(new):
            new = 0.5 * (lo + hi) if math.isfinite(hi) else 2.0 * x + 1.0
        if abs(new - x) <= 4e-16 * abs(new):
            return new
        x = new
    return x


# The solver asks for a few (p, dof) pairs over and over (the sidebar re-solves on every mouse move).
@functools.lru_cache(maxsize=4096)
def t_quantile(p, dof):
    """The p quantile of Student's t with ``dof`` > 0 degrees of freedom (0 < p < 1); dof None, infinite
    or not positive gives the normal quantile (the noise level was given, not estimated). Exact closed
    forms for dof 1 and 2; the Cornish-Fisher expansion in 1/dof from dof 1000; otherwise Newton on
    CDF(t) = 1 - I_{v/(v+t^2)}(v/2, 1/2) / 2."""
    if dof is None or not math.isfinite(dof) or dof <= 0:
        return normal_quantile(p)
    if not 0.0 < p < 1.0:
        raise ValueError("p must lie strictly between 0 and 1")
    v = float(dof)
    if p < 0.5:
        return -t_quantile(1.0 - p, v)
    if p == 0.5:
        return 0.0
    if v == 1.0:
        return math.tan(math.pi * (p - 0.5))
    if v == 2.0:
        a = 4.0 * p * (1.0 - p)
        return (2.0 * p - 1.0) * math.sqrt(2.0 / a)
    q = 1.0 - p

    def tail(t):
        return 0.5 * _incomplete_beta(0.5 * v, 0.5, v / (v + t * t))

    log_c = math.lgamma(0.5 * (v + 1.0)) - math.lgamma(0.5 * v) - 0.5 * math.log(v * math.pi)

    def log_pdf(t):
        return log_c - 0.5 * (v + 1.0) * math.log1p(t * t / v)

    z = normal_quantile(p)
    z3, z5, z7, z9 = z**3, z**5, z**7, z**9
    start = (
        z
        + (z3 + z) / (4 * v)
        + (5 * z5 + 16 * z3 + 3 * z) / (96 * v**2)
        + (3 * z7 + 19 * z5 + 17 * z3 - 15 * z) / (384 * v**3)
        + (79 * z9 + 776 * z7 + 1482 * z5 - 1920 * z3 - 945 * z) / (92160 * v**4)
    )
    if v >= 1000.0:
        # There the expansion is exact to rounding (its next term is below 1e-14), the beta fraction not.
        return start
    # The upper tail is solved directly (1 - tail(t) would lose digits for p near 1).
    return _solve_increasing(lambda t: q - tail(t), log_pdf, 0.0, start, 0.0, math.inf)


@functools.lru_cache(maxsize=4096)
def chi2_quantile(p, dof):
    """The p quantile of chi^2 with ``dof`` > 0 degrees of freedom (0 < p < 1): Newton on
    P(dof / 2, x / 2) = p from the Wilson-Hilferty start."""
    if not (dof is not None and math.isfinite(dof) and dof > 0):
        raise ValueError("dof must be a positive number")
    if not 0.0 < p < 1.0:
        raise ValueError("p must lie strictly between 0 and 1")
    k = float(dof)
    if k == 1.0:
        return normal_quantile(0.5 + 0.5 * p) ** 2
    if k == 2.0:
        return -2.0 * math.log1p(-p)
    a = 0.5 * k
    w = 2.0 / (9.0 * k)
    start = k * max(1.0 - w + normal_quantile(p) * math.sqrt(w), 0.1) ** 3
    log_c = -a * math.log(2.0) - math.lgamma(a)

    def log_pdf(x):
        return log_c + (a - 1.0) * math.log(x) - 0.5 * x

    return _solve_increasing(lambda x: _lower_gamma(a, 0.5 * x), log_pdf, p, start, 0.0, math.inf)
