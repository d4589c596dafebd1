# SPDX-License-Identifier: GPL-3.0-or-later
"""Step 7's choice of the third set (line_sets._Work.choose): the weakest of three sets is judged by one
solve of the two other sets' lines that the full solve kept; the two sets' own solve (with its outlier
rounds) runs only when the weakest set is dropped, and is then the result."""

import numpy as np
import pytest
from test_line_sets import _scene

from kanatani_addon.nvector import line_sets as LS
from kanatani_addon.nvector.problem import solve as solve_module


def _work(seed, **options):
    segs, _labels, _R, f, pp, size = _scene(np.random.default_rng(seed))
    w = LS._Work(segs, size, pp, None, LS._options(options))
    w.cluster()
    w.make_sets()
    w.estimate_lens()
    assert len(w.sets) == 3
    return w, f


def _count(monkeypatch, w):
    """Count solve_sets calls on w and all pinhole solves."""
    calls = {"solve_sets": 0, "pinhole": 0}
    real_sets, real_pinhole = w.solve_sets, solve_module._solve_pinhole

    def sets(*a, **k):
        calls["solve_sets"] += 1
        return real_sets(*a, **k)

    def pinhole(problem):
        calls["pinhole"] += 1
        return real_pinhole(problem)

    monkeypatch.setattr(w, "solve_sets", sets)
    monkeypatch.setattr(solve_module, "_solve_pinhole", pinhole)
    return calls


def test_a_third_set_that_stands_costs_one_two_set_solve(monkeypatch):
    """Exact segments of three orthogonal sets plus clutter: the third set is kept, f is exact (1e-9), and
    besides the full solve (its own outlier rounds) choose() ran one pinhole solve, not a second
    solve_sets. The result is the full solve's."""
    w, f = _work(5)
    full = w.solve_sets(w.sets, w.members_of)
    calls = _count(monkeypatch, w)
    chosen = w.choose()
    assert calls["solve_sets"] == 1
    assert w.dropped is None and sorted(chosen[4]) == ["x", "y", "z"]
    assert chosen[1]["focal_px"] == full[1]["focal_px"]
    assert chosen[1]["focal_px"] == pytest.approx(f, rel=1e-9)
    full_solves = calls["pinhole"]
    monkeypatch.undo()
    pinhole = _count(monkeypatch, w)
    w.solve_sets(w.sets, w.members_of)
    assert full_solves == pinhole["pinhole"] + 1


@pytest.mark.parametrize("weak_set_support, dropped", [(0.0, False), (2.0, True)])
def test_a_loose_two_set_solve_leaves_the_verdict_to_the_support_rule(monkeypatch, weak_set_support, dropped):
    """two_set_focal_rsd -1 makes every two-set f loose, so the weakest set stands on its support alone:
    kept when weak_set_support is 0 (the result is the full solve's, one solve_sets call), dropped when it
    is 2 (the result is exactly the two other sets' own solve_sets, and self.dropped names the set)."""
    w, _f = _work(5, two_set_focal_rsd=-1.0, weak_set_support=weak_set_support)
    weakest = min(w.sets, key=lambda k: w.support_by[k])
    two_sets, two_members = w._without(weakest)
    expected = w.solve_sets(two_sets, two_members) if dropped else w.solve_sets(w.sets, w.members_of)
    calls = _count(monkeypatch, w)
    chosen = w.choose()
    assert calls["solve_sets"] == (2 if dropped else 1)
    assert w.dropped == (weakest if dropped else None)
    assert sorted(chosen[4]) == sorted(expected[4])
    assert chosen[1]["focal_px"] == expected[1]["focal_px"]
    assert chosen[2] == expected[2] and chosen[3] == expected[3]
