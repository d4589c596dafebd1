# SPDX-License-Identifier: GPL-3.0-or-later
"""The fast forms of solve_problem's input and result checks agree with their plain definitions.

The duplicate check of large line sets sorts the first canonical coordinate only and falls back to a full
lexicographic sort when two first coordinates tie; the result check walks plain values with a stack before
the converting walk; a vanishing point in plain floats sums its chi2 only when asked. Each is compared with
the straightforward form it replaces.
"""

import math

import numpy as np
import pytest

from kanatani_addon.nvector import CalibrationError
from kanatani_addon.nvector.intersection import intersection_chi2, intersection_small
from kanatani_addon.nvector.problem import output, schema, vanishing


class _Set:
    def __init__(self, name, ends):
        self.name = name
        self.ends = np.asarray(ends, dtype=float)

    def __len__(self):
        return len(self.ends)


def _reference_duplicate(sets):
    """The definition: canonical rows (smaller x first, then smaller y) in lexicographic order; the first
    adjacent pair equal within 1e-9 of the largest coordinate is reported. Returns the message or None."""
    E = np.vstack([ls.ends for ls in sets])
    swap = (E[:, 0] > E[:, 2]) | ((E[:, 0] == E[:, 2]) & (E[:, 1] > E[:, 3]))
    canon = np.where(swap[:, None], np.hstack([E[:, 2:], E[:, :2]]), E)
    order = np.lexsort(canon.T[::-1])
    srt = canon[order]
    tol = 1e-9 * max(1.0, float(np.abs(E).max()))
    same = np.abs(srt[1:] - srt[:-1]).max(axis=1) <= tol
    if not same.any():
        return None
    k = int(np.argmax(same))
    names = [(ls.name, i) for ls in sets for i in range(len(ls))]
    try:
        schema._duplicate_error(names, *sorted((int(order[k]), int(order[k + 1]))))
    except CalibrationError as err:
        return str(err)


def _checked(sets):
    try:
        schema._check_duplicates(sets)
    except CalibrationError as err:
        return str(err)
    return None


@pytest.mark.parametrize("seed", range(12))
def test_duplicate_check_matches_its_definition(seed):
    rng = np.random.default_rng(seed)
    n = 30 + 7 * seed
    # Whole pixels from a few columns make first coordinates tie (the lexsort fallback), noisy ones do not.
    if seed % 3 == 0:
        ends = rng.integers(0, 6, size=(2 * n, 4)).astype(float)
        ends[:, 1::2] = rng.uniform(0, 500, size=(2 * n, 2))
    else:
        ends = rng.uniform(0, 1000, size=(2 * n, 4))
    x, y = ends[:n].copy(), ends[n:].copy()
    kind = seed % 4
    if kind == 1:  # the same line twice in one set, drawn the other way round
        x[5] = np.concatenate([x[17][2:], x[17][:2]])
    elif kind == 2:  # a line of x also in y, within the tolerance (exactly, when first coordinates tie: the
        # sorted rows put another line between two that differ in the first coordinate)
        y[3] = x[8] + (1e-10 if seed % 3 else 0.0)
    elif kind == 3:  # two duplicate pairs: the first in lexicographic order is reported
        y[1] = x[2]
        x[4] = np.concatenate([y[9][2:], y[9][:2]])
    sets = [_Set("x", x), _Set("y", y)]
    assert len(x) + len(y) > schema._SMALL
    expected = _reference_duplicate(sets)
    assert _checked(sets) == expected
    if kind:
        assert expected is not None
    elif seed % 3:
        assert expected is None


def test_duplicate_check_near_miss_is_no_duplicate():
    rng = np.random.default_rng(3)
    x = rng.uniform(0, 1000, size=(30, 4))
    y = rng.uniform(0, 1000, size=(30, 4))
    y[0] = x[0]
    y[0, 3] += 1e-3  # same first three coordinates, a different line
    sets = [_Set("x", x), _Set("y", y)]
    assert _reference_duplicate(sets) is None
    assert _checked(sets) is None


def _finalized(x):
    try:
        return ("ok", output._finalize(x))
    except output._NonFinite:
        return ("nonfinite", None)


def _plain(x):
    try:
        return output._plain_finite(x)
    except output._NonFinite:
        return "nonfinite"


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_plain_result_check_agrees_with_the_converting_walk(bad):
    base = {
        "a": 1.5,
        "b": [1.0, 2.0, 3],
        "c": [[1.0, 0.0], [0.5, 2.0]],
        "d": {"e": [0.1, 0.2], "f": None},
        "g": "text",
        "h": True,
        "i": 3,
        "j": [None, [1.0, 2.0]],
        "k": [],
        "l": ["w1", "w2"],
    }
    assert _plain(base) is True
    assert _finalized(base) == ("ok", base)
    # A non-finite value anywhere is caught by both.
    for path in (("a",), ("b", 1), ("c", 1, 0), ("d", "e", 0), ("j", 1, 1)):
        x = {k: (v.copy() if isinstance(v, (list, dict)) else v) for k, v in base.items()}
        x["c"] = [r[:] for r in base["c"]]
        x["d"] = {"e": base["d"]["e"][:], "f": None}
        x["j"] = [None, base["j"][1][:]]
        target = x
        for p in path[:-1]:
            target = target[p]
        target[path[-1]] = bad
        assert _plain(x) == "nonfinite"
        assert _finalized(x)[0] == "nonfinite"
    # Values that need converting are left to the converting walk, which gives plain values.
    for value in (np.float64(2.0), np.array([1.0, 2.0]), (1.0, 2.0), [np.float64(1.0), 2.0], np.int64(3)):
        x = dict(base, z=value)
        assert _plain(x) is False
        status, out = _finalized(x)
        assert status == "ok" and output._plain_finite(out) is True
        assert np.asarray(out["z"], dtype=float).tolist() == np.asarray(value, dtype=float).tolist()


def test_lazy_chi2_is_the_eager_one():
    rng = np.random.default_rng(8)
    for _ in range(20):
        k = int(rng.integers(2, 7))
        rows = [tuple(float(v) for v in r) for r in rng.normal(size=(k, 9))]
        m, cov, chi2 = intersection_small(rows, None, 2)
        m2, cov2, none = intersection_small(rows, None, 2, want_chi2=False)
        assert none is None and m2 == m and cov2 == cov
        assert intersection_chi2(rows, m) == chi2
        vp = vanishing._VP(None, 1.0, m2, cov2, None, rows)
        assert vp.chi2 == chi2
