# SPDX-License-Identifier: GPL-3.0-or-later
"""Wrong lines made visible and harmless: a test of every line against its set's vanishing point, excluded
lines, and a known noise level that cannot give tighter intervals than the lines' own scatter.

Beyond the paper (issue 11). Props. 1-2 give a set's vanishing point m as the minimiser of
sum W_a (n_a, m)^2, W_a = 1 / (m, V[n_a] m), with V[m] = (sum W_a P n_a n_a^T P)^- at the noise scale
of the line covariances (intersection.py). A line a of the set then has the residual r_a = (n_a, m) with,
to first order,

    Var[r_a] = (m, V[n_a] m) - (n_a, V[m] n_a)      (a line that entered m: the residual is smaller, m
                                                     moved towards it; h_a = W_a (n_a, V[m] n_a) is its
                                                     leverage, and the h_a of a set sum to 2)
    Var[r_a] = (m, V[n_a] m) + (n_a, V[m] n_a)      (an excluded line: m is independent of it)

so u_a = r_a^2 / Var[r_a] is ~ chi2(1) at the scale of the covariances (the studentised residual of
regression). What that scale is follows the solver (problem/line_solve.py):

- Noise known (``line_noise_px`` given, or measured from edge points, noise.py): the covariances carry
  the noise, u_a ~ chi2(1), and sigma_a = sqrt(u_a) is how far the line misses its vanishing point in
  standard deviations.
- Noise estimated from the residuals (endpoint lines without ``line_noise_px``): the covariances are at
  unit noise and the noise scale eps^2 comes from all sets, eps^2 = C / D (C = sum of the sets' residuals
  sum W_a r_a^2 about their own vanishing points, D = sum (lines - 2) over the sets, one less when the
  angular noise term is adopted). A bad line inflates C and would hide itself, so each line is tested
  against the scale estimated without it, eps_(a)^2 = (C - u_a) / (D - 1): then t_a^2 = u_a / eps_(a)^2
  is F(1, D - 1) (Student's t with D - 1 degrees of freedom; exact for a linear model with Gaussian
  noise). An excluded line is not in C: t_a^2 = u_a / (C / D) is F(1, D).

A line is flagged when its two-sided p-value is below LEVEL = 0.001 (beyond the 99.9% point). With N
good lines about N / 1000 are flagged by chance. The test needs redundancy: a set of two lines always
meets in a point (no degrees of freedom: "cannot be tested", never "flagged"); with three lines the set
has one degree of freedom, the studentised residuals of its three lines are then equal, and only the set
as a whole can be tested (a wrong line shows, but not which one). Excluded lines are tested against the
vanishing point of the included lines whenever that point exists.

Vanishing points: a line is tested against its own set's vanishing point (the separate intersection of
the included lines at the final focal length and principal point), also with three sets solved jointly
under orthogonality: the question is whether a line is consistent with the other lines of its set, and
errors common to a set (lens distortion, a scene not quite square) are the orthogonality misfit's
business (problem/line_solve.py, set_overdispersion).

"One bad line cannot make the interval narrower". With the noise estimated, a bad line inflates the
estimate and widens every interval. With a known noise level it would not: the interval is then set by
the geometry alone, and a line off its vanishing point at a long lever arm narrows it while biasing f.
The rule (``known_noise_scale``): when the lines' residual C about their vanishing points exceeds the 99%
point of chi2(D) under the known noise, the known level is not believed, and every covariance is scaled
by C / D > 1: the uncertainties use max(known, estimated) noise, with Student's t on D degrees of freedom
(the same rule as fuse_results uses for Eq. 21). In 99% of problems with the right noise nothing changes.
Excluding the flagged line then restores the known-noise intervals (tests/nvector/test_line_test.py:
coverage 95% again).

Exclusion (docs/problem-schema.md): a line object may carry ``"exclude": true``; an endpoint line can be
written as an object ``{"endpoints": [x1, y1, x2, y2], "exclude": true}`` for that. Excluded lines are
parsed and checked like the others (so every message counts lines as the user does), then left out of
the solve, tested against the vanishing point and reported. The pose origin stays the crossing of the
first marked lines of the first two sets, excluded or not, so that excluding a line does not move it.
"""

import itertools
import math

import numpy as np

from .errors import CalibrationError
from .lines import LineBundle
from .stats import chi2_quantile

# Two-sided p-value below which a line is flagged: beyond the 99.9% point.
LEVEL = 0.001
# The known noise level is replaced by the residuals' level when their chi2 exceeds this quantile.
KNOWN_NOISE_LEVEL = 0.99
# Leverages this close to 1 leave a line no residual (two lines in a set).
_NO_DOF = 1e-9


# ----------------------------------------------------------------------------------------------------------
# Distribution tails (stdlib only)


def _betacf(a, b, x):
    """Continued fraction of the regularised incomplete beta function (modified Lentz's method)."""
    return _betacf_lentz(a, b, x)[0]


def _betacf_lentz(a, b, x):
    """_betacf and the number of its iterations m (terms up to d_(2m+1) of _betacf_backward's fraction).
    (-t < v < t is abs(v) < t without the call, NaN included.)"""
    tiny = 1e-300
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c = 1.0
    d = 1.0 - qab * x / qap
    d = tiny if -tiny < d < tiny else d
    d = 1.0 / d
    h = d
    for m in range(1, 400):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = tiny if -tiny < d < tiny else d
        c = 1.0 + aa / c
        c = tiny if -tiny < c < tiny else c
        d = 1.0 / d
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = tiny if -tiny < d < tiny else d
        c = 1.0 + aa / c
        c = tiny if -tiny < c < tiny else c
        d = 1.0 / d
        step = d * c
        h *= step
        if -1e-15 < step - 1.0 < 1e-15:
            break
    return h, m


def betainc(a, b, x):
    """Regularised incomplete beta function I_x(a, b) for a, b > 0 and 0 <= x <= 1."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    log_front = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    front = math.exp(log_front)
    # The continued fraction converges fast for x < (a + 1) / (a + b + 2); use the symmetry otherwise.
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _betacf(a, b, x) / a
    return 1.0 - front * _betacf(b, a, 1.0 - x) / b


def _betacf_array(a, b, x):
    """_betacf for an array x (N,) and scalars a, b: the same recurrence, element by element, until every
    element has converged."""
    tiny = 1e-300
    qab, qap, qam = a + b, a + 1.0, a - 1.0

    def guard(v):
        return np.where(np.abs(v) < tiny, tiny, v)

    c = np.ones_like(x)
    d = 1.0 / guard(1.0 - qab * x / qap)
    h = d.copy()
    # Converged elements are frozen (further steps would only add rounding); the rest go on.
    active = np.ones(x.shape, dtype=bool)
    for m in range(1, 400):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 / guard(1.0 + aa * d)
        c = guard(1.0 + aa / c)
        h = np.where(active, h * d * c, h)
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 / guard(1.0 + aa * d)
        c = guard(1.0 + aa / c)
        step = d * c
        h = np.where(active, h * step, h)
        active &= ~(np.abs(step - 1.0) < 1e-15)
        if not active.any():
            break
    return h


def _betacf_backward(a, b, x):
    """_betacf for an array x (N,) and scalars a, b, evaluated from the tail: 3 array operations a term
    instead of Lentz's ~15 (numpy's per-call cost is most of the time for a few hundred lines).

    The fraction is h = 1 / (1 + d_1 / (1 + d_2 / (1 + ...))) with d_1 = -(a + b) x / (a + 1),
    d_2m = m (b - m) x / ((a + 2m - 1) (a + 2m)), d_(2m+1) = -(a + m) (a + b + m) x / ((a + 2m) (a + 2m + 1))
    (Numerical Recipes 6.4); T_j = d_j / (1 + T_(j+1)) from T = 0 at depth 2K + 2 down to h = 1 / (1 + T_1).
    K is the number of Lentz iterations that the element converging slowest needs (the largest x: the
    nearer x is to (a + 1) / (a + b + 2), the slower the fraction converges) plus a margin, so every element
    is evaluated at least as deep as _betacf would. Agrees with _betacf to ~1e-15 relative (the rounding of
    either); falls back to _betacf_array if that element's two values disagree beyond 1e-13 (never seen).
    """
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    hard = int(np.argmax(x))
    h_hard, steps = _betacf_lentz(a, b, float(x[hard]))
    m = np.arange(steps + 2, 0, -1, dtype=float)
    m2 = 2.0 * m
    # The terms d_(2m+1) and d_2m of every element, deepest first: (K, N) each.
    odd = np.multiply.outer(-(a + m) * (qab + m) / ((a + m2) * (qap + m2)), x)
    even = np.multiply.outer(m * (b - m) / ((qam + m2) * (a + m2)), x)
    with np.errstate(all="ignore"):
        s = np.ones_like(x)  # s = 1 + T
        for k in range(len(m)):
            np.divide(odd[k], s, out=s)
            s += 1.0
            np.divide(even[k], s, out=s)
            s += 1.0
        h = 1.0 / (1.0 + (-qab / qap) * x / s)
    if not (abs(h[hard] - h_hard) <= 1e-9 * abs(h_hard) and np.all(np.isfinite(h))):
        return _betacf_array(a, b, x)
    return h


def t_two_sided_p_array(t2, dof):
    """t_two_sided_p for an array of t^2 (N,) with one number of degrees of freedom ``dof`` (vectorised:
    the many lines of a large problem share it)."""
    t2 = np.maximum(np.asarray(t2, dtype=float), 0.0)
    a, b = 0.5 * dof, 0.5
    x = dof / (dof + t2)
    out = np.ones_like(x)
    inner = x < 1.0
    xi = x[inner]
    log_front = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * np.log(xi) + b * np.log1p(-xi)
    front = np.exp(log_front)
    val = np.empty_like(xi)
    lower = xi < (a + 1.0) / (a + b + 2.0)
    if lower.any():
        val[lower] = front[lower] * _betacf_backward(a, b, xi[lower]) / a
    if (~lower).any():
        val[~lower] = 1.0 - front[~lower] * _betacf_backward(b, a, 1.0 - xi[~lower]) / b
    out[inner] = val
    return out


def chi2_1_sf(u):
    """P(chi2(1) > u): the two-sided normal tail at sqrt(u)."""
    return math.erfc(math.sqrt(max(u, 0.0) / 2.0))


def t_two_sided_p(t2, dof):
    """P(|T| > |t|) for Student's t with ``dof`` degrees of freedom, given t^2 (= P(F(1, dof) > t^2)).

    One and two degrees of freedom (the set-level test of a few three-line sets with the noise estimated)
    have closed forms, without cancellation in the tail: (2 / pi) atan(1 / |t|) (Cauchy) and
    2 / (s (s + |t|)), s = sqrt(t^2 + 2), i.e. 1 - |t| / s."""
    if dof is None or not math.isfinite(dof):
        return chi2_1_sf(t2)
    t2 = max(t2, 0.0)
    if dof == 1:
        return 2.0 / math.pi * math.atan2(1.0, math.sqrt(t2))
    if dof == 2:
        s = math.sqrt(t2 + 2.0)
        return 2.0 / (s * (s + math.sqrt(t2)))
    return betainc(0.5 * dof, 0.5, dof / (dof + t2))


# ----------------------------------------------------------------------------------------------------------
# Exclusion


def _subject(name, i):
    return f"Line {i + 1} of the {name} set"


def split_exclusions(lines):
    """The problem's ``lines`` object as the parser reads it, and the excluded lines.

    lines: {set name: [LINE, ...]} (docs/problem-schema.md). Returns (lines, excluded) with excluded
    {set name: sorted list of 0-based line indices}; the lines keep their places (so every message counts
    them as the user does), an object {"endpoints": [x1, y1, x2, y2]} without edge points becomes the plain
    endpoint line [x1, y1, x2, y2]. Returns the input itself when no line is an object (the usual case).
    Raises CalibrationError for an ``exclude`` that is not true or false.
    """
    if not isinstance(lines, dict):
        return lines, {}
    excluded = {}
    out = None
    for name, entries in lines.items():
        # Only objects (type dict) are read below: a set without any needs no walk in Python (one pass over
        # the types at C level, about 5 times faster for thousands of lines).
        if not isinstance(entries, (list, tuple)) or dict not in set(map(type, entries)):
            continue
        converted = None
        for i, line in enumerate(entries):
            if type(line) is not dict:
                continue
            flag = line.get("exclude", False)
            if flag is None:
                flag = False
            if not isinstance(flag, (bool, np.bool_)):
                raise CalibrationError(f"{_subject(name, i)}: exclude must be true or false.")
            if flag:
                excluded.setdefault(name, []).append(i)
            if line.get("edge_points") is None and line.get("endpoints") is not None:
                if converted is None:
                    converted = list(entries)
                converted[i] = line["endpoints"]
        if converted is not None:
            if out is None:
                out = dict(lines)
            out[name] = converted
    return (lines if out is None else out), excluded


class Exclusions:
    """The parsed sets before and after leaving out the excluded lines: ``full`` (all parsed sets, in
    order), ``keep`` {name: list of the original indices of the included lines}, ``excluded`` {name: list
    of original indices}. Made by ``drop_excluded``."""

    def __init__(self, full, keep, excluded):
        self.full = full
        self.keep = keep
        self.excluded = excluded

    def original_index(self, name, i):
        """The user's (0-based) index of line i of the included lines of set ``name``."""
        keep = self.keep.get(name)
        return i if keep is None else keep[i]


def drop_excluded(sets, excluded):
    """The sets to solve: ``sets`` (parsed _LineSet objects, problem/schema.py) without their excluded lines.

    A set whose lines are all excluded is left out (as an empty set is); one included line is an error.
    The included lines keep the first marked line's end for the default pose origin. Returns
    (included sets, Exclusions).
    """
    if not excluded:
        return sets, Exclusions(sets, {}, {})
    out, keep = [], {}
    for ls in sets:
        drop = excluded.get(ls.name)
        if not drop:
            out.append(ls)
            continue
        idx = [i for i in range(len(ls)) if i not in set(drop)]
        keep[ls.name] = idx
        if not idx:
            continue
        if len(idx) == 1:
            raise CalibrationError(
                f"Only one line of the {ls.name} set is included; include another one, or exclude all of "
                "them to leave the set out."
            )
        k = np.asarray(idx)
        reduced = type(ls)(
            ls.name,
            ls.centroid[k],
            ls.direction[k],
            ls.count[k],
            ls.second_moment[k],
            ls.eps[k],
            ls.ends[k],
            ls.is_edge[k],
        )
        # The default pose origin is the crossing of the first marked lines, excluded or not: excluding a
        # line must not move the scene origin.
        reduced.first_end = ls.first_end
        out.append(reduced)
    if len(out) < 2 and len(sets) >= 2:
        gone = next(ls.name for ls in sets if ls.name in keep and not keep[ls.name])
        raise CalibrationError(
            f"All lines of the {gone} set are excluded, which leaves fewer than two line sets to solve; "
            "include at least two of its lines again."
        )
    return out, Exclusions(sets, keep, {k: sorted(v) for k, v in excluded.items()})


# ----------------------------------------------------------------------------------------------------------
# The known noise level against the lines' scatter


def known_noise_scale(core, extra_dof, noise_model, warnings, noise_dof):
    """The variance scale of the uncertainties when the noise level is known (given, or measured from edge
    points): 1, or the lines' own level C / D when their residual C about the sets' vanishing points
    exceeds the 99% point of chi2(D) (module docstring). core: the solver's core result (chi2 and dof of
    the separate vanishing points: "sep_chi2", "sep_dof" for three sets solved jointly, else "chi2",
    "dof"); extra_dof: 1 when the angular noise term is adopted. Records noise_model["line_misfit"],
    ["line_misfit_dof"], ["line_noise_inflation"] (the factor on the noise, 1: none) and appends a warning
    when it inflates. Returns (scale2, noise_dof): noise_dof is then D, the degrees of freedom of the
    level that sets the intervals.
    """
    C = float(core.get("sep_chi2", core["chi2"]))
    D = int(core.get("sep_dof", core["dof"])) - int(extra_dof)
    noise_model["line_misfit"] = C
    noise_model["line_misfit_dof"] = D
    noise_model["line_noise_inflation"] = 1.0
    if D <= 0 or not C > chi2_quantile(KNOWN_NOISE_LEVEL, D):
        return 1.0, noise_dof
    scale2 = C / D
    factor = math.sqrt(scale2)
    noise_model["line_noise_inflation"] = factor
    warnings.append(
        f"The lines miss their vanishing points by more than the known noise allows (misfit {C:.1f} for {D} "
        f"degrees of freedom), so the uncertainties use the lines' own scatter, {factor:.1f} times the "
        "known noise; check the flagged lines, or give a larger line_noise_px."
    )
    return scale2, D


# ----------------------------------------------------------------------------------------------------------
# The per-line test


def _full_bundle(full, reduced, keep, excluded_eps, pp, ratio):
    """LineBundle of all lines of a parsed set (excluded ones too) with the solver's per-line noise for
    the included lines and ``excluded_eps`` (N,) for the excluded ones (NaN where included)."""
    eps = np.array(excluded_eps, dtype=float)
    angular = np.full(len(full), float(ratio))
    if reduced is not None:
        idx = np.arange(len(full)) if keep is None else np.asarray(keep)
        eps[idx] = reduced.eps
        angular[idx] = reduced.angular
    return LineBundle(full.centroid, full.direction, full.count, full.second_moment, eps, pp, angular)


def _excluded_eps(full, noise):
    """The noise of each line of ``full`` had it been included (problem/line_solve._prior_noise): the
    given level; else an edge-point line its own fit's noise moderated towards the pooled edge noise (with
    the prior degrees of freedom of noise.moderated_variances, the pooled level standing in for its
    centre), an endpoint line the pooled edge noise; else (noise estimated from the residuals) unit noise."""
    given, pooled, prior_dof = noise["given"], noise["pooled"], noise["prior_dof"]
    if given is not None:
        return np.full(len(full), given)
    if pooled is None:
        return np.ones(len(full))
    out = np.full(len(full), pooled)
    edge = np.asarray(full.is_edge, dtype=bool)
    if edge.any():
        d = np.asarray(full.count, dtype=float)[edge] - 2.0
        own2 = np.asarray(full.eps, dtype=float)[edge] ** 2
        if prior_dof is None or math.isinf(prior_dof):
            out[edge] = pooled
        else:
            out[edge] = np.sqrt((prior_dof * pooled**2 + d * own2) / (prior_dof + d))
    return out


# Sets of up to this many lines without excluded ones are tested in plain floats, from the solver's own lines
# at the final f (the sidebar re-solves on every mouse move, and numpy's per-call overhead is most of the time
# for a few lines); p-values of up to this many lines that share a distribution are computed one by one.
_SMALL = 40


def line_tests(ex, sets, vps, pp, f, noise, warnings, batch=None):
    """Test every line (excluded ones too) against its set's vanishing point (module docstring).

    ex: Exclusions; sets: the solved (included) sets, vps: their vanishing points at focal length f and
    principal point pp (2,) (the _VP objects of problem/vanishing.py, covariances at the lines' noise
    scale); noise: {"known": bool (given or measured from edge points), "given": px or None, "pooled": the
    pooled edge-point noise px or None, "prior_dof": its moderation prior dof or None, "inflated": bool
    (known_noise_scale replaced the known level), "extra_dof": 0 or 1}; batch: the solver's
    problem/vanishing._Batch of ``sets`` or None (its per-line constants in plain floats for a small problem
    and its LineBundle for a large one are reused rather than made again). Appends a sentence to
    ``warnings`` for every flagged included line and for every three-line set that fails as a whole.

    Returns {set name: {"dof": lines - 2 (included), "chi2", "p" (the set's residual and its p-value, None
    without dof), "test": "chi2" | "t", "test_dof", "note" (a sentence or None), "lines": COLUMNS}}, with
    COLUMNS = {"excluded", "tested", "sigma", "chi2", "p", "flagged": lists with one entry per line of the
    set in the user's order (sigma, chi2 = sigma^2 and p None where a line is not tested), "messages":
    [{"index": 0-based line, "message": sentence}] for the flagged lines only}: columns, so that a large
    problem's result stays a few lists (docs/problem-schema.md; ``line_row`` and ``flagged_lines`` read it).
    """
    stats, C, D = _all_statistics(ex, sets, vps, pp, f, noise, batch)
    scale = _Scale(noise["known"], noise["inflated"], C, D - int(noise.get("extra_dof", 0)))
    out, pending = {}, []
    for full in ex.full:
        included, count, st = stats[full.name]
        entry, groups, set_warnings = _set_tests(full.name, included, count, st, scale)
        out[full.name] = entry
        pending.append((full.name, included, groups, set_warnings))
    # All lines share at most three test distributions: their p-values are computed together (sets of two
    # or three lines, the usual marking, have none).
    groups = [g for _, _, g, _ in pending]
    tested = _p_values(groups) if any(groups) else [()] * len(groups)
    for (name, included, _, set_warnings), parts in zip(pending, tested, strict=True):
        warnings.extend(set_warnings)
        out[name]["lines"] = _columns(name, included, parts, warnings)
    return out


def _included_flags(full, keep):
    if keep is None:
        return [True] * len(full)
    included = [False] * len(full)
    for i in keep:
        included[i] = True
    return included


def _all_statistics(ex, sets, vps, pp, f, noise, batch):
    """Per set: (included flags, number of included lines, (u, ok, chi2, dof) or None without a vanishing
    point); and C, D, the sets' residual sum and degrees of freedom (module docstring). u and ok are None
    for a set of fewer than four included lines (only the set is tested), lists for a small set without
    excluded lines, arrays (with the flags a bool array) otherwise."""
    index = {ls.name: i for i, ls in enumerate(sets)}
    small = batch is not None and batch.small
    stats = {}
    C, D = 0.0, 0
    consts = parts = None
    for full in ex.full:
        i = index.get(full.name)
        keep = ex.keep.get(full.name)
        if i is None:
            stats[full.name] = (_included_flags(full, keep), 0, None)
            continue
        reduced, vp = sets[i], vps[i]
        count = len(reduced)
        dof_set = count - 2
        if keep is None and small and count <= _SMALL:
            included = [True] * count
            if consts is None:
                consts = batch._line_constants(pp)
            chi2_set, u, ok = _set_statistics_small(consts[i], vp, f, dof_set >= 2)
        else:
            included = np.ones(len(full), dtype=bool)
            if keep is not None:
                included[:] = False
                included[keep] = True
            if keep is None and batch is not None:
                if parts is None:
                    bundle = batch.bundle(pp)
                    parts = (*bundle.parts(f), bundle.wa0, bundle.wb0)
                lo, hi = batch.bounds[i], batch.bounds[i + 1]
                n, a, b, wa0, wb0 = (x[lo:hi] for x in parts)
            else:
                ratio = float(reduced.angular[0]) if count else 0.0
                bundle = _full_bundle(full, reduced, keep, _excluded_eps(full, noise), pp, ratio)
                n, a, b = bundle.parts(f)
                wa0, wb0 = bundle.wa0, bundle.wb0
            if keep is None:
                # (every line included: the same sums without the masks)
                u, rq, ok = _set_statistics(n, a, b, wa0, wb0, vp, None)
                chi2_set = float(rq.sum())
            else:
                u, rq, ok = _set_statistics(n, a, b, wa0, wb0, vp, included)
                chi2_set = float(rq[included].sum())
        C += chi2_set
        D += dof_set
        stats[full.name] = (included, count, (u, ok, chi2_set, dof_set))
    return stats, C, D


def _set_statistics_small(consts, vp, f, per_line):
    """_set_statistics for a set without excluded lines, in plain floats, from the solver's f-independent
    constants of its lines (problem/vanishing._Batch._line_constants: per line t_x, t_y, kappa, kappa^2,
    c . t, sqrt(wa0), sqrt(wb0)). Returns (the set's chi2 = sum r^2 / (m, V[n] m), u list, dof_ok list);
    without ``per_line`` (a set of two or three lines, tested as a whole) only the chi2, and None, None.

    The algebra of _Batch.lines_at contracted with m: n = (-f t_y, f t_x, kappa) / s, s = |G x T|, so
    r = (n, m) = (f (t_x m2 - t_y m1) + kappa m3) / s; a = n3 n - z gives (a, m) = n3 r - m3; and with
    b_raw = (-f t_x, -f t_y, c . t), whose product with n is (c . t) n3, (b, m) = (b_raw, m) - (c . t) n3 r;
    both scaled by sqrt(wa0) / s and sqrt(wb0) / s."""
    m1, m2, m3 = vp.mt
    fm1, fm2 = f * m1, f * m2
    sqrt = math.sqrt
    ff = f * f
    u, ok = [], []
    chi2 = 0.0
    if per_line:
        c11, c12, c13, c22, c23, c33 = vp.ct
    for tx, ty, kap, k2, ct, ra, rb in consts:
        inv = 1.0 / sqrt(ff + k2)
        n3 = kap * inv
        r = (tx * fm2 - ty * fm1 + kap * m3) * inv
        n3r = n3 * r
        am = (n3r - m3) * (ra * inv)
        bm = (ct * (m3 - n3r) - tx * fm1 - ty * fm2) * (rb * inv)
        q = am * am + bm * bm
        if q < 1e-300:
            q = 1e-300
        r2 = r * r
        chi2 += r2 / q
        if per_line:
            n1, n2 = -f * ty * inv, f * tx * inv
            g = (
                c11 * n1 * n1
                + c22 * n2 * n2
                + c33 * n3 * n3
                + 2.0 * (c12 * n1 * n2 + c13 * n1 * n3 + c23 * n2 * n3)
            )
            good = 1.0 - g / q > _NO_DOF
            u.append(r2 / max(q - g, 1e-300) if good else 0.0)
            ok.append(good)
    return (chi2, u, ok) if per_line else (chi2, None, None)


def _set_statistics(n, a, b, wa0, wb0, vp, included):
    """Per line of one set: (u, r2_over_q, dof_ok) with u = r^2 / Var[r] (module docstring) at the scale
    of the covariances, r2_over_q = r^2 / (m, V[n] m) (the line's term of the set's residual), and dof_ok
    False where the line has no residual of its own (leverage 1). n, a, b (N, 3): LineBundle.parts at f,
    V[n] = wa0 a a^T + wb0 b b^T (wa0, wb0 (N,)); included: (N,) bool, or None when every line is."""
    m = vp.m
    r = n @ m
    r2 = r * r
    q = wa0 * (a @ m) ** 2 + wb0 * (b @ m) ** 2
    q = np.maximum(q, 1e-300)
    g = np.einsum("ai,ij,aj->a", n, vp.cov, n)
    if included is None:
        ok = 1.0 - g / q > _NO_DOF
        var = q - g
    else:
        ok = ~included | (1.0 - g / q > _NO_DOF)
        var = np.where(included, q - g, q + g)
    u = np.where(ok, r2 / np.maximum(var, 1e-300), 0.0)
    return u, r2 / q, ok


class _Scale:
    """The noise scale a statistic is tested with (module docstring): known (1, chi2(1)) unless the known
    level was replaced; else the level estimated without the tested line, with Student's t."""

    def __init__(self, known, inflated, C, D):
        self.known, self.inflated, self.C, self.D = known, inflated, C, D
        # Exact marks with the noise estimated: the residuals are round-off, there is nothing to test.
        self.exact = not known and not (D > 0 and C / D > 1e-18)

    def of(self, u_own, in_c):
        """(scale2, test dof or None for chi2(1)), or (None, None) when no level is left to test with."""
        if self.known and not self.inflated:
            return 1.0, None
        rest, dof = (self.C - u_own, self.D - 1) if in_c else (self.C, self.D)
        if dof < 1:
            return None, None
        s2 = max(rest, 0.0) / dof
        if self.known:
            return (s2, dof) if s2 > 1.0 else (1.0, None)
        return (s2, dof) if s2 > 0 else (None, None)

    def groups(self, u, included, testable):
        """``of`` for the lines of a set at once (arrays (N,)): ({dof or None: (indices, t^2)} of the
        testable lines, True when an included line is tested with Student's t)."""
        if self.known and not self.inflated:
            idx = np.flatnonzero(testable)
            return ({None: (idx, u[idx])} if len(idx) else {}), False
        groups = {}
        t_included = False
        for in_c in (True, False):
            dof = self.D - 1 if in_c else self.D
            sel = np.flatnonzero(testable & (included if in_c else ~included))
            if not len(sel) or dof < 1:
                continue
            us = u[sel]
            s2 = np.maximum(self.C - us if in_c else np.full(len(sel), self.C), 0.0) / dof
            scaled = s2 > 1.0 if self.known else s2 > 0
            if scaled.any():
                _add_group(groups, dof, sel[scaled], us[scaled] / s2[scaled])
                t_included |= in_c
            if self.known and not scaled.all():
                _add_group(groups, None, sel[~scaled], us[~scaled])
        return groups, t_included


def _add_group(groups, dof, idx, t2):
    if dof in groups:
        idx0, t20 = groups[dof]
        idx, t2 = np.concatenate([idx0, idx]), np.concatenate([t20, t2])
    groups[dof] = (idx, t2)


def _set_tests(name, included, count, st, scale):
    """(entry without "lines", {dof or None: (indices, t^2)} of the lines tested, set-level warnings) of one
    set; count: its number of included lines."""
    entry = {"dof": max(count - 2, 0), "chi2": None, "p": None, "test": "chi2", "test_dof": None}
    set_warnings = []
    if st is None:
        entry["note"] = (
            f"All lines of the {name} set are excluded, so it has no vanishing point to test them against."
        )
        return entry, {}, set_warnings
    u, ok, chi2_set, dof_set = st
    entry["note"] = _set_note(name, dof_set, scale.exact)
    if dof_set == 1 and not scale.exact:
        s2, tdof = scale.of(chi2_set, True)
        if s2 is not None:
            stat = chi2_set / s2
            p = t_two_sided_p(stat, tdof)
            entry.update(chi2=stat, p=p, test="t" if tdof else "chi2", test_dof=tdof)
            if p < LEVEL:
                set_warnings.append(
                    f"The three {name} lines do not meet in one point ({math.sqrt(stat):.1f} sigma), but "
                    f"three lines cannot tell which one is off; check them, or mark a fourth {name} line."
                )
    elif dof_set >= 2 and not scale.exact:
        entry["chi2"] = chi2_set
        if scale.known and not scale.inflated:
            # The set's residual is chi2(lines - 2) at a known noise level (with an estimated one it is
            # part of the estimate itself).
            entry["p"] = _chi2_sf(chi2_set, dof_set)
    if scale.exact or u is None:
        return entry, {}, set_warnings
    localisable = dof_set >= 2
    if type(u) is list:
        # A small set without excluded lines, in plain floats.
        groups, t_included = {}, False
        for i, ui in enumerate(u):
            if not ok[i]:
                continue
            s2, tdof = scale.of(ui, True)
            if s2 is not None:
                idx, t2 = groups.setdefault(tdof, ([], []))
                idx.append(i)
                t2.append(ui / s2)
                t_included |= tdof is not None
    else:
        # Excluded lines are tested whenever the set has a vanishing point, included ones with a residual
        # of their own in a set that can tell which line is off.
        testable = ~included | (ok & localisable) if u is not None else ~included
        groups, t_included = scale.groups(u, included, testable)
    if t_included:
        entry.update(test="t", test_dof=scale.D - 1)
    return entry, groups, set_warnings


def _set_note(name, dof_set, exact):
    """Why the lines of a set are not tested one by one, or None."""
    if exact:
        return f"The {name} lines fit their vanishing point exactly, so there is nothing to test."
    if dof_set == 0:
        return (
            f"Two lines always meet in a point, so the {name} lines cannot be tested against their vanishing "
            f"point; mark a third {name} line (a fourth to find a wrong one)."
        )
    if dof_set == 1:
        return (
            f"With three lines the {name} set can be tested only as a whole: a wrong line would show, but "
            "not which one; mark a fourth line."
        )
    return None


# Student's t p-values of up to this many lines are computed one by one (betainc, ~10-40 us a line); more
# lines that share the degrees of freedom go through t_two_sided_p_array (the continued fraction from its
# tail, ~0.1 ms plus a few us a line for all of them; measured on a quiet machine: 60 lines 0.1 ms against
# 0.25 ms one by one).
_SMALL_T = 20


def _p_values(per_set):
    """Two-sided p-values of the tests of every set (per_set: [{dof or None: (indices, t^2)}]): one by one
    where a distribution has a few lines, vectorised over all lines that share it where it has many (the
    incomplete beta function is most of the time there). Returns per set [(indices, t^2, p)]."""
    by_dof = {}
    for k, groups in enumerate(per_set):
        for dof, (idx, t2) in groups.items():
            by_dof.setdefault(dof, []).append((k, idx, t2))
    out = [[] for _ in per_set]
    for dof, members in by_dof.items():
        chi2_1 = dof is None or not math.isfinite(dof)
        if sum(len(idx) for _, idx, _ in members) <= (_SMALL if chi2_1 else _SMALL_T):
            for k, idx, t2 in members:
                t2 = t2.tolist() if isinstance(t2, np.ndarray) else t2
                out[k].append((idx, t2, [t_two_sided_p(v, dof) for v in t2]))
            continue
        t2 = np.concatenate([np.asarray(t, dtype=float) for _, _, t in members])
        if chi2_1:
            # The same math.erfc as chi2_1_sf (np.sqrt and math.sqrt both round correctly), mapped over a
            # list at C level instead of one call chain per line.
            p = list(map(math.erfc, np.sqrt(np.maximum(t2, 0.0) / 2.0).tolist()))
        else:
            p = t_two_sided_p_array(t2, dof)
        start = 0
        for k, idx, t in members:
            out[k].append((idx, t, p[start : start + len(idx)]))
            start += len(idx)
    return out


def _columns(name, included, parts, warnings):
    """result["line_tests"][name]["lines"] (line_tests) from the included flags (N,) and the tested lines
    [(indices, t^2, p)]; a flagged included line's sentence goes to warnings too."""
    N = len(included)
    excluded = [not v for v in included] if type(included) is list else (~included).tolist()
    K = sum(len(idx) for idx, _, _ in parts) if parts else 0
    if K == 0:
        none = [None] * N
        return {
            "excluded": excluded,
            "tested": [False] * N,
            "sigma": none,
            "chi2": none[:],
            "p": none[:],
            "flagged": [False] * N,
            "messages": [],
        }
    if K <= _SMALL:
        tested, flagged = [False] * N, [False] * N
        sigma, chi2, p = [None] * N, [None] * N, [None] * N
        for idx, t2, pv in parts:
            for i, t, q in zip(_plain(idx), _plain(t2), _plain(pv), strict=True):
                tested[i], chi2[i], sigma[i], p[i], flagged[i] = True, t, math.sqrt(t), q, q < LEVEL
        flagged_idx = [i for i in range(N) if flagged[i]]
        return _column_dict(excluded, tested, sigma, chi2, p, flagged, name, flagged_idx, warnings)
    if K == N and len(parts) == 1 and type(parts[0][1]) is np.ndarray:
        idx, t2, pv = parts[0]
        if bool(np.all(idx[1:] > idx[:-1])):
            # Every line tested, in order (the usual case): the columns straight from the test's values,
            # the same floats as through the scatter below, without building them twice.
            p = pv if type(pv) is list else pv.tolist()
            flagged = list(map(LEVEL.__gt__, p))
            flagged_idx = list(itertools.compress(range(N), flagged))
            chi2, sigma = t2.tolist(), np.sqrt(t2).tolist()
            return _column_dict(excluded, [True] * N, sigma, chi2, p, flagged, name, flagged_idx, warnings)
    idx = np.concatenate([np.asarray(i, dtype=int) for i, _, _ in parts])
    stat, pf = np.zeros(N), np.ones(N)
    stat[idx] = np.concatenate([np.asarray(t, dtype=float) for _, t, _ in parts])
    pf[idx] = np.concatenate([np.asarray(q, dtype=float) for _, _, q in parts])
    fl = pf < LEVEL
    chi2, sigma, p = stat.tolist(), np.sqrt(stat).tolist(), pf.tolist()
    if K == N:
        tested = [True] * N
    else:
        mask = np.zeros(N, dtype=bool)
        mask[idx] = True
        fl &= mask
        tested = mask.tolist()
        chi2, sigma, p = (
            [v if t else None for v, t in zip(c, tested, strict=True)] for c in (chi2, sigma, p)
        )
    flagged_idx = np.flatnonzero(fl).tolist()
    return _column_dict(excluded, tested, sigma, chi2, p, fl.tolist(), name, flagged_idx, warnings)


def _plain(v):
    return v.tolist() if isinstance(v, np.ndarray) else v


def _column_dict(excluded, tested, sigma, chi2, p, flagged, name, flagged_idx, warnings):
    messages = []
    for i in flagged_idx:
        message = f"Line {i + 1} of the {name} set misses the {name} vanishing point by {sigma[i]:.1f} sigma"
        if excluded[i]:
            message += " (excluded)."
        else:
            message += "; check it, or exclude it."
            warnings.append(message)
        messages.append({"index": i, "message": message})
    return {
        "excluded": excluded,
        "tested": tested,
        "sigma": sigma,
        "chi2": chi2,
        "p": p,
        "flagged": flagged,
        "messages": messages,
    }


# ----------------------------------------------------------------------------------------------------------
# Reading the line tests of a result (the sidebar, the overlay, tests): one set's entry, columns per line

_COLUMNS = ("excluded", "tested", "sigma", "chi2", "p", "flagged")


def line_count(entry):
    """The number of lines in a set's entry of result["line_tests"], or None when ``entry`` is not such an
    entry (a malformed or foreign result: columns missing, or of different lengths)."""
    cols = entry.get("lines") if type(entry) is dict else None
    if type(cols) is not dict:
        return None
    n = None
    for key in _COLUMNS:
        col = cols.get(key)
        if type(col) is not list or (n is not None and len(col) != n):
            return None
        n = len(col)
    return n


def _messages(cols):
    """{0-based line: sentence} of the flagged lines."""
    out = {}
    for m in cols.get("messages") or ():
        if type(m) is dict and type(m.get("index")) is int and isinstance(m.get("message"), str):
            out[m["index"]] = m["message"]
    return out


def line_rows(entry):
    """Every line's test of a set's entry as one dict a line, {"excluded", "tested", "sigma", "chi2", "p",
    "flagged", "message" (the sentence of a flagged line, else None)}, in the user's order; [] for an entry
    that is not one (line_count)."""
    n = line_count(entry)
    if n is None:
        return []
    cols = entry["lines"]
    messages = _messages(cols)
    columns = [cols[key] for key in _COLUMNS]
    rows = zip(*columns, strict=True)
    return [dict(zip(_COLUMNS, v, strict=True), message=messages.get(i)) for i, v in enumerate(rows)]


def line_row(entry, i):
    """Line i's test (0-based) of a set's entry as one dict (as line_rows), or None."""
    n = line_count(entry)
    if n is None or not 0 <= i < n:
        return None
    cols = entry["lines"]
    row = {key: cols[key][i] for key in _COLUMNS}
    row["message"] = _messages(cols).get(i)
    return row


def flagged_lines(entry):
    """{0-based line: (sigma, sentence)} of the flagged lines of a set's entry ({} for an entry that is not
    one, line_count)."""
    n = line_count(entry)
    if n is None:
        return {}
    cols = entry["lines"]
    flagged, sigma = cols["flagged"], cols["sigma"]
    out = {}
    for i, message in _messages(cols).items():
        if 0 <= i < n and flagged[i] is True:
            s = sigma[i]
            out[i] = (float(s) if isinstance(s, (int, float)) else 0.0, message)
    return dict(sorted(out.items()))


def _gamma_series(a, x):
    """sum_(k >= 0) x^k / (a (a + 1) ... (a + k)), the series of the lower incomplete gamma function (x > 0,
    a > 0), to the first term below 1e-16 of the sum (at most 1000 terms).

    Term by term in Python for a few dozen terms; for large a (the residual of a set of hundreds of lines
    needs hundreds of terms) as running products and sums over all terms at once: np.cumprod and np.cumsum
    accumulate strictly in order, so every term and partial sum is the one the loop would give, bit for bit
    (a + k is exact for the half-integers a here)."""
    term = total = 1.0 / a
    if a < 50.0:
        ap = a
        # (every term is positive: no abs needed in the stopping test)
        for _ in range(1000):
            ap += 1.0
            term *= x / ap
            total += term
            if term < total * 1e-16:
                break
        return total
    ratios = np.empty(1001)
    ratios[0] = term
    ratios[1:] = x / (a + np.arange(1.0, 1001.0))
    terms = np.cumprod(ratios)
    totals = np.cumsum(terms)
    stop = np.flatnonzero(terms[1:] < totals[1:] * 1e-16)
    return float(totals[stop[0] + 1] if stop.size else totals[-1])


def _chi2_sf(x, k):
    """P(chi2(k) > x) through the regularised incomplete gamma function (series / continued fraction)."""
    a, x = 0.5 * k, 0.5 * max(x, 0.0)
    if x == 0.0:
        return 1.0
    log_front = a * math.log(x) - x - math.lgamma(a)
    if x < a + 1.0:
        return max(0.0, 1.0 - _gamma_series(a, x) * math.exp(log_front))
    tiny = 1e-300
    b = x + 1.0 - a
    c = 1.0 / tiny
    d = 1.0 / b
    h = d
    for i in range(1, 1000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        if -tiny < d < tiny:
            d = tiny
        c = b + an / c
        if -tiny < c < tiny:
            c = tiny
        d = 1.0 / d
        step = d * c
        h *= step
        if -1e-15 < step - 1.0 < 1e-15:
            break
    return math.exp(log_front) * h
