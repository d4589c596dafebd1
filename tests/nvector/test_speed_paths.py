# SPDX-License-Identifier: GPL-3.0-or-later
"""The fast paths of the solve give what the plain ones give (issue 10's speed check).

- schema._endpoint_array (a large set read through one flat list, the strict type checks at C level) gives
  the same result, or the same sentence, as the line-by-line path for every kind of bad value.
- line_test._betacf_backward (Student-t p-values of many lines) agrees with a 50-digit evaluation of the
  same continued fraction and with the scalar Lentz evaluation (_betacf) to 1e-12.
- line_test._gamma_series (the chi-square series of a large set) is bit for bit the term-by-term loop.
"""

import copy
from decimal import Decimal, getcontext

import numpy as np
import pytest

from kanatani_addon.nvector import CalibrationError, line_test, solve_problem
from kanatani_addon.nvector.problem import schema


def _big_problem(n=45, seed=3):
    """Two sets of n endpoint lines towards two vanishing points (each more than schema._SMALL lines)."""
    rng = np.random.default_rng(seed)
    sets = {}
    for name, vp in (("x", (-2500.0, 300.0)), ("y", (3200.0, 250.0))):
        rows = []
        for _ in range(n):
            p = rng.uniform([100.0, 100.0], [900.0, 700.0])
            d = np.array(vp) - p
            q = p + 0.2 * d * rng.uniform(0.3, 1.0)
            rows.append([float(p[0]), float(p[1]), float(q[0]), float(q[1])])
        sets[name] = rows
    return {"image_size": [1024, 768], "lines": sets, "line_noise_px": 1.0}


def _outcome(prob):
    try:
        return solve_problem(copy.deepcopy(prob))
    except CalibrationError as err:
        return "error: " + str(err)


class _Row(list):
    pass


_BAD_VALUES = [
    True,
    np.bool_(False),
    "1.5",
    None,
    [1.0, 2.0],
    {"x": 1.0},
    float("nan"),
    float("inf"),
    10**400,
    10**20,
    np.float32(300.25),
    np.int64(400),
    np.float16(200.5),
]


@pytest.mark.parametrize("value", _BAD_VALUES, ids=repr)
def test_flat_list_reader_agrees_with_the_line_by_line_path(value, monkeypatch):
    prob = _big_problem()
    assert min(len(v) for v in prob["lines"].values()) > schema._SMALL
    prob["lines"]["y"][7][2] = value
    fast = _outcome(prob)
    if isinstance(value, float) and not np.isfinite(value):
        # a non-finite float is read by the vectorised path, which names it so (the line-by-line path says
        # "must be a finite number")
        assert fast == "error: Line 8 of the y set has a non-finite coordinate."
        return
    monkeypatch.setattr(schema, "_endpoint_array", lambda lines, N: None)
    slow = _outcome(prob)
    assert fast == slow


@pytest.mark.parametrize(
    "change",
    ["tuple_rows", "row_subclass", "short_row", "long_row", "array_row", "int_rows", "dict_row"],
)
def test_flat_list_reader_agrees_on_rows(change, monkeypatch):
    prob = _big_problem()
    rows = prob["lines"]["x"]
    if change == "tuple_rows":
        prob["lines"]["x"] = [tuple(r) for r in rows]
    elif change == "row_subclass":
        rows[3] = _Row(rows[3])
    elif change == "short_row":
        rows[3] = rows[3][:3]
    elif change == "long_row":
        rows[3] = rows[3] + [1.0]
    elif change == "array_row":
        rows[3] = np.array(rows[3])
    elif change == "int_rows":
        prob["lines"]["x"] = [[int(round(v)) for v in r] for r in rows]
    elif change == "dict_row":
        rows[3] = {"endpoints": rows[3]}
    fast = _outcome(prob)
    monkeypatch.setattr(schema, "_endpoint_array", lambda lines, N: None)
    assert fast == _outcome(prob)


def _cf_decimal(a, b, x, depth=800):
    """The continued fraction of _betacf to 50 digits (from its tail, far deeper than needed)."""
    getcontext().prec = 50
    a, b, x = Decimal(a), Decimal(b), Decimal(x)
    t = Decimal(0)
    for m in range(depth, 0, -1):
        t = (-(a + m) * (a + b + m) * x / ((a + 2 * m) * (a + 2 * m + 1))) / (1 + t)
        t = (m * (b - m) * x / ((a + 2 * m - 1) * (a + 2 * m))) / (1 + t)
    return float(1 / (1 + (-(a + b) * x / (a + 1)) / (1 + t)))


@pytest.mark.parametrize("dof", [3, 8, 55, 596, 5995])
def test_backward_continued_fraction_is_as_accurate_as_lentz(dof):
    t2 = np.concatenate([np.geomspace(1e-8, 1e3, 60), [2.9, 3.0, 3.1]])
    a, b = 0.5 * dof, 0.5
    x = dof / (dof + t2)
    lower = x < (a + 1.0) / (a + b + 2.0)
    for aa, bb, xx in ((a, b, x[lower]), (b, a, 1.0 - x[~lower])):
        new = line_test._betacf_backward(aa, bb, xx)
        lentz = np.array([line_test._betacf(aa, bb, float(v)) for v in xx])
        exact = np.array([_cf_decimal(aa, bb, float(v)) for v in xx[::6]])
        np.testing.assert_allclose(new, lentz, rtol=1e-12)
        # as close to the exact value as Lentz's evaluation is (the fraction's own conditioning grows with a)
        tol = 4e-16 * max(1.0, aa)
        lentz_err = np.max(np.abs(lentz[::6] - exact) / exact)
        assert np.max(np.abs(new[::6] - exact) / exact) <= max(tol, lentz_err)


def test_t_tail_of_many_lines_matches_scipy():
    stats = pytest.importorskip("scipy.stats")
    t2 = np.random.default_rng(2).chisquare(1, 500)
    for dof in (25, 300, 3000):
        p = line_test.t_two_sided_p_array(t2, dof)
        np.testing.assert_allclose(p, stats.f.sf(t2, 1, dof), rtol=1e-10)
        np.testing.assert_allclose(p, [line_test.t_two_sided_p(v, dof) for v in t2], rtol=1e-12)


def _gamma_loop(a, x):
    term = total = 1.0 / a
    ap = a
    for _ in range(1000):
        ap += 1.0
        term *= x / ap
        total += term
        if abs(term) < abs(total) * 1e-16:
            break
    return total


def test_gamma_series_is_the_loop_bit_for_bit():
    rng = np.random.default_rng(0)
    for k in range(2, 9000, 37):
        a = 0.5 * k
        for x in rng.uniform(1e-3, a + 1.0, 4):
            assert line_test._gamma_series(a, float(x)) == _gamma_loop(a, float(x))
