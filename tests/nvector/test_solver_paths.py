# SPDX-License-Identifier: GPL-3.0-or-later
"""The shortcuts of the detected-problem solve give what the plain computations give (issue 12).

- vec3.dot_rows / sum3 are row-wise dot products (np.einsum's sums, to rounding).
- schema._edge_point_sets_at_once (all sets of float64 edge-point arrays fitted in one pass) gives each set
  the arrays _parse_set gives it alone, bit for bit, and declines (None) a set that the per-set path must
  read, so its sentence stays the same.
- batched_intersections started from the unweighted solution passed in (``initial``, ``products``) is bit
  for bit the one that computes that start itself.
- the solve with the angular term, whose batches are updated in place (vanishing._set_angular), is bit for
  bit the one from fresh batches.
"""

import copy

import numpy as np
import pytest

from kanatani_addon.nvector import CalibrationError, solve_problem, vec3
from kanatani_addon.nvector.intersection import batched_intersections
from kanatani_addon.nvector.problem import schema, vanishing


def _edge_problem(seed=1, n=12, points=9, angle_sd=0.0):
    """Three sets of n edge-point lines (float64 arrays, as line_sets.py builds them) towards three
    vanishing points in a 640x480 image, with 0.3 px noise on the points and each line turned by a random
    angle of standard deviation angle_sd (radians)."""
    rng = np.random.default_rng(seed)
    c = np.array([320.0, 240.0])
    vps = {"x": (-900.0, 300.0), "y": (1700.0, 260.0), "z": (300.0, -4000.0)}
    lines = {}
    for name, vp in vps.items():
        rows = []
        for _ in range(n):
            p = rng.uniform([60.0, 60.0], [580.0, 420.0])
            d = np.array(vp) - p
            d /= np.linalg.norm(d)
            th = rng.normal(0.0, angle_sd)
            d = np.array([np.cos(th) * d[0] - np.sin(th) * d[1], np.sin(th) * d[0] + np.cos(th) * d[1]])
            t = np.linspace(0.0, rng.uniform(30.0, 120.0), points)
            P = p + t[:, None] * d + rng.normal(0.0, 0.3, (points, 2))
            rows.append({"edge_points": P, "endpoints": np.concatenate([P[0], P[-1]])})
        lines[name] = rows
    return {"image_size": [640, 480], "principal_point": list(c), "lines": lines}


def test_dot_rows_are_row_dot_products():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(50, 3)) * 10.0 ** rng.uniform(-3, 3, (50, 1))
    b = rng.normal(size=(50, 3))
    scale = np.abs(a * b).sum(axis=1)
    np.testing.assert_allclose(
        vec3.dot_rows(a, b), np.einsum("ai,ai->a", a, b), rtol=0, atol=1e-15 * scale.max()
    )
    assert np.all(np.abs(vec3.dot_rows(a, b) - np.einsum("ai,ai->a", a, b)) <= 4e-16 * scale)
    z = rng.normal(size=(50, 2, 3))
    np.testing.assert_allclose(vec3.dot_rows(a[:, None, :], z), np.einsum("ai,abi->ab", a, z), rtol=1e-12)
    P = a * b
    assert np.array_equal(vec3.sum3(P), vec3.dot_rows(a, b))


def test_sets_at_once_are_the_sets_one_by_one():
    prob = _edge_problem()
    s = schema._parse_settings(prob)
    at_once = schema._edge_point_sets_at_once(prob["lines"], s)
    assert sorted(at_once) == ["x", "y", "z"]
    for name, lines in prob["lines"].items():
        alone = schema._parse_set(name, lines, s)
        both = at_once[name]
        assert len(both) == len(alone) == len(lines)
        for key in ("centroid", "direction", "count", "second_moment", "eps", "ends", "is_edge"):
            assert np.array_equal(getattr(both, key), getattr(alone, key)), key


def test_sets_at_once_decline_what_the_per_set_path_must_read():
    s = schema._parse_settings(_edge_problem())
    # a line whose points all coincide: the per-set path names it
    prob = _edge_problem()
    P = prob["lines"]["y"][3]["edge_points"]
    P[:] = P[0]
    assert schema._edge_point_sets_at_once(prob["lines"], s) is None
    with pytest.raises(CalibrationError) as err:
        solve_problem(prob)
    assert "y set" in str(err.value)
    # float32 points, lists, a missing endpoints entry or a single set: read set by set
    for change in ("float32", "list", "no_endpoints", "one_set"):
        prob = _edge_problem()
        line = prob["lines"]["x"][0]
        if change == "float32":
            line["edge_points"] = line["edge_points"].astype(np.float32)
        elif change == "list":
            line["edge_points"] = line["edge_points"].tolist()
        elif change == "no_endpoints":
            del line["endpoints"]
        else:
            prob["lines"] = {"x": prob["lines"]["x"]}
        assert schema._edge_point_sets_at_once(prob["lines"], s) is None, change


def test_batched_start_passed_in_is_the_computed_one():
    rng = np.random.default_rng(4)
    n = rng.normal(size=(30, 3))
    n /= np.linalg.norm(n, axis=1)[:, None]
    a = 1e-3 * rng.normal(size=(30, 3))
    b = 1e-3 * rng.normal(size=(30, 3))
    group = np.repeat([0, 1, 2], 10)
    onehot = np.zeros((3, 30))
    onehot[group, np.arange(30)] = 1.0
    plain = batched_intersections(n, None, group, 3, factors=(a, b), want_move=True)
    nn = (n[:, :, None] * n[:, None, :]).reshape(-1, 9)
    start = np.linalg.eigh((onehot @ nn).reshape(3, 3, 3))[1][:, :, 0]
    fast = batched_intersections(
        n, None, group, 3, factors=(a, b), want_move=True, initial=start, products=nn, onehot=onehot
    )
    for x, y in zip(plain, fast, strict=True):
        assert np.array_equal(x, y)


def test_angular_batches_updated_in_place_solve_as_fresh_ones(monkeypatch):
    prob = _edge_problem(seed=2, angle_sd=0.01)
    prob["options"] = {"noise_model": "angular"}
    result = solve_problem(copy.deepcopy(prob))
    assert result["noise_model"]["model"] == "endpoint+angular"

    def fresh(sets, ratio):
        for ls in sets:
            ls.angular = np.full(len(ls), ratio)
            ls.batches = {}

    monkeypatch.setattr("kanatani_addon.nvector.problem.line_solve._set_angular", fresh)
    assert solve_problem(copy.deepcopy(prob)) == result
    assert vanishing._set_angular is not fresh
