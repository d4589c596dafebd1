# SPDX-License-Identifier: GPL-3.0-or-later
"""Property test: random and degenerate problems give a finite result or a CalibrationError, nothing else."""

import math

import numpy as np
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from kanatani_addon.nvector import CalibrationError, solve_problem

CORRUPTIONS = [
    "none",
    "none",
    "none",
    "none",
    "parallel",
    "duplicate",
    "zero",
    "collinear",
    "nan",
    "huge",
    "same_vp",
    "one_line",
    "noise",
    "tiny",
    "wrong_set",
    "edge_points",
    "far_vp",
    "string",
]

coord = st.one_of(
    st.floats(min_value=-200, max_value=1200, allow_nan=False),
    st.sampled_from([0.0, 100.0, 500.0, 640.0]),  # repeated values make coincident / parallel lines
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-10, max_value=1000),
)
segment = st.lists(coord, min_size=4, max_size=4)
weird = st.one_of(
    st.none(),
    st.booleans(),
    st.text(max_size=3),
    st.lists(st.integers(), max_size=5),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)
line = st.one_of(
    segment,
    segment,
    segment,
    st.builds(
        lambda pts: {"edge_points": pts}, st.lists(st.lists(coord, min_size=2, max_size=2), max_size=6)
    ),
    weird,
)
line_set = st.one_of(st.lists(line, min_size=0, max_size=6), weird)


def _maybe(draw, valid, invalid):
    """Absent (55%), a valid value (35%) or an invalid one (10%)."""
    k = draw(st.integers(0, 19))
    if k < 11:
        return None, False
    return draw(valid if k < 18 else invalid), True


@st.composite
def perspective_sets(draw):
    """Two or three sets of segments drawn towards random vanishing points (finite or at infinity), with
    optional jitter, duplicates and degenerate members."""
    count = draw(st.integers(2, 3))
    lines = {}
    for name in ["x", "y", "z"][:count]:
        if draw(st.integers(0, 5)) == 0:
            d = draw(st.lists(st.floats(-1, 1), min_size=2, max_size=2))
            vp = None
        else:
            vp = draw(st.lists(st.floats(-4000, 4000), min_size=2, max_size=2))
        segs = []
        for _ in range(draw(st.integers(1, 6))):
            a = [draw(st.floats(0, 1000)), draw(st.floats(0, 800))]
            if draw(st.booleans()):
                a = [draw(st.integers(0, 1000)) * 1.0, draw(st.integers(0, 800)) * 1.0]
            if vp is None:
                b = [a[0] + 300 * d[0], a[1] + 300 * d[1]]
            else:
                t = draw(st.floats(-0.9, 0.9))
                b = [a[0] + t * (vp[0] - a[0]), a[1] + t * (vp[1] - a[1])]
            jitter = draw(st.sampled_from([0.0, 0.0, 1e-9, 0.5, 3.0]))
            seg = [a[0], a[1], b[0] + jitter, b[1] - jitter]
            if draw(st.integers(0, 9)) == 0:
                seg = draw(segment)
            segs.append(seg)
        if draw(st.integers(0, 9)) == 0 and segs:
            segs.append(list(segs[0]))
        lines[name] = segs
    return lines


@st.composite
def problems(draw):
    p = {}
    k = draw(st.integers(0, 19))
    if k < 17:
        p["image_size"] = list(draw(st.sampled_from([(640, 480), (1000, 800), (4000, 3000), (1200, 1200)])))
    elif k < 19:
        p["image_size"] = draw(st.lists(st.one_of(st.integers(-5, 5000), weird), max_size=3))
    kind = draw(st.integers(0, 9))
    if kind < 5:
        p["lines"] = draw(perspective_sets())
    elif kind < 7:
        sets = draw(
            st.lists(st.sampled_from(["x", "y", "z", "x", "y", "w"]), min_size=0, max_size=3, unique=True)
        )
        p["lines"] = {k: draw(line_set) for k in sets}
    elif kind < 9:
        points = st.lists(st.lists(coord, min_size=2, max_size=2), min_size=0, max_size=10)
        p["grid"] = {"points": draw(points)}
        if draw(st.booleans()):
            p["grid"]["square_size"] = draw(st.one_of(st.floats(allow_nan=True), weird))
    else:
        p[draw(st.text(max_size=4))] = draw(weird)
    W, H = p["image_size"] if k < 17 else (1000, 800)
    pix = st.tuples(st.floats(0, W), st.floats(0, H)).map(list)
    for key, valid, invalid in [
        ("principal_point", pix, st.one_of(st.lists(coord, min_size=2, max_size=2), weird)),
        ("focal_px", st.floats(100, 5000), st.one_of(st.floats(allow_nan=True, allow_infinity=True), weird)),
        ("line_noise_px", st.floats(0.0, 5), st.one_of(st.floats(allow_nan=True), weird)),
        (
            "axes",
            st.fixed_dictionaries(
                {"x": st.sampled_from(["+X", "-X", "+Y"]), "y": st.sampled_from(["+Y", "-Y", "+X"])}
            ),
            st.one_of(
                st.dictionaries(st.sampled_from("xyz"), st.sampled_from(["+Q", 3, "Z"]), max_size=3), weird
            ),
        ),
        (
            "scale",
            st.fixed_dictionaries({"origin": pix, "point": pix, "distance": st.floats(0.01, 100)}),
            st.one_of(
                st.fixed_dictionaries(
                    {
                        "point": st.lists(coord, min_size=2, max_size=2),
                        "distance": st.one_of(st.floats(allow_nan=True), weird),
                    }
                ),
                weird,
            ),
        ),
        ("origin", pix, st.one_of(st.lists(coord, min_size=2, max_size=2), weird)),
        ("estimate_principal_point", st.booleans(), weird),
        (
            "options",
            st.fixed_dictionaries(
                {"weighting": st.sampled_from(["optimal", "uniform"]), "joint": st.booleans()}
            ),
            st.one_of(st.fixed_dictionaries({"weighting": st.sampled_from(["best", 1])}), weird),
        ),
    ]:
        value, present = _maybe(draw, valid, invalid)
        if present:
            p[key] = value
    return p


def _check_finite(x, path="result"):
    if isinstance(x, dict):
        for k, v in x.items():
            assert isinstance(k, str)
            _check_finite(v, f"{path}.{k}")
    elif isinstance(x, list):
        for i, v in enumerate(x):
            _check_finite(v, f"{path}[{i}]")
    elif isinstance(x, float):
        assert math.isfinite(x), path
    else:
        assert x is None or isinstance(x, (int, str, bool)), (path, type(x))


def _random_problem(seed):
    """A realistic random problem (random vanishing points, 2-3 sets, optional extras) with at most one
    corruption, drawn with numpy from ``seed`` so that every kind of case is common."""
    rng = np.random.default_rng(seed)
    W, H = [(640, 480), (1000, 800), (4000, 3000)][rng.integers(3)]
    nsets = rng.integers(2, 4)
    lines = {}
    for name in "xyz"[:nsets]:
        at_inf = rng.random() < 0.15
        vp = rng.uniform(-3, 3, 2) * [W, H]
        d = rng.normal(size=2)
        segs = []
        for _ in range(rng.integers(2, 7)):
            a = rng.uniform(0, 1, 2) * [W, H]
            if at_inf:
                b = a + rng.uniform(0.2, 1) * W * d / np.linalg.norm(d)
            else:
                b = a + rng.uniform(-0.8, 0.8) * (vp - a)
            segs.append([*a, *b])
        lines[name] = np.array(segs)
    kind = CORRUPTIONS[rng.integers(len(CORRUPTIONS))]
    name = "xyz"[rng.integers(nsets)]
    L = lines[name]
    if kind == "parallel":
        L[:, 2:] = L[:, :2] + (L[0, 2:] - L[0, :2])
    elif kind == "duplicate":
        L[-1] = L[0]
    elif kind == "zero":
        L[0, 2:] = L[0, :2]
    elif kind == "collinear":
        L[1] = L[0] + 0.5 * np.concatenate([L[0, 2:] - L[0, :2]] * 2)
    elif kind == "nan":
        L[0, rng.integers(4)] = [np.nan, np.inf, -np.inf][rng.integers(3)]
    elif kind == "huge":
        L[0, 0] = 10.0 ** rng.integers(5, 300)
    elif kind == "same_vp":
        other = "xyz"[(("xyz".index(name)) + 1) % nsets]
        lines[other][:, 2:] = lines[other][:, :2] + 0.5 * (
            L[0, 2:] + (L[0, 2:] - L[0, :2]) * 50 - lines[other][:, :2]
        )
    elif kind == "one_line":
        lines[name] = L[:1]
    elif kind == "noise":
        L += rng.normal(scale=10.0, size=L.shape)
    elif kind == "tiny":
        L[:, 2:] = L[:, :2] + 1e-7
    elif kind == "far_vp":
        L[:, 2:] = L[:, :2] + (L[:, 2:] - L[:, :2]) * 1e-6 + [1.0, 0.3]
    prob = {"image_size": [W, H], "lines": {k: v.tolist() for k, v in lines.items()}}
    if kind == "wrong_set":
        prob["lines"]["q"] = prob["lines"].pop(name)
    elif kind == "edge_points":
        s = np.array(prob["lines"][name][0])
        t = np.linspace(0, 1, rng.integers(1, 6))[:, None]
        pts = s[:2] + t * (s[2:] - s[:2]) + rng.normal(scale=rng.choice([0.0, 0.5]), size=(t.shape[0], 2))
        prob["lines"][name][0] = {"edge_points": pts.tolist()}
    elif kind == "string":
        prob["lines"][name][0][1] = "12"
    if rng.random() < 0.3:
        prob["principal_point"] = (rng.uniform(0.3, 0.7, 2) * [W, H]).tolist()
    if rng.random() < 0.3:
        prob["focal_px"] = float(rng.uniform(0.3, 3) * W)
    if rng.random() < 0.3:
        prob["line_noise_px"] = float(rng.choice([0.0, 0.3, 2.0]))
    if rng.random() < 0.3:
        prob["scale"] = {
            "origin": (rng.uniform(0, 1, 2) * [W, H]).tolist(),
            "point": (rng.uniform(0, 1, 2) * [W, H]).tolist(),
            "distance": float(rng.uniform(0.1, 9)),
        }
    if rng.random() < 0.2:
        prob["origin"] = (rng.uniform(-1, 2, 2) * [W, H]).tolist()
    if rng.random() < 0.2:
        prob["axes"] = {
            "x": str(rng.choice(["+X", "-X", "+Y", "-Z"])),
            "y": str(rng.choice(["+Y", "-Y", "+X"])),
        }
    if rng.random() < 0.2:
        prob["options"] = {
            "weighting": str(rng.choice(["optimal", "uniform"])),
            "joint": bool(rng.random() < 0.5),
        }
    if nsets == 3 and rng.random() < 0.3:
        prob["estimate_principal_point"] = True
    return prob


def _outcome(problem):
    with np.errstate(all="raise"):
        try:
            result = solve_problem(problem)
        except CalibrationError as err:
            msg = str(err)
            assert msg and msg[0].isupper() and msg.rstrip().endswith((".", ")")), msg
            return None
    _check_finite(result)
    assert result["focal_px"] > 0
    R = np.array(result["rotation"])
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) > 0
    return result


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1))
def test_random_realistic_problems(seed):
    _outcome(_random_problem(seed))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems())
# found by hypothesis: two sets along one image direction with f given (R was 1e-7 from orthonormal)
@example(
    {
        "image_size": [640, 480],
        "lines": {"x": [[0, 0, 0.5, 33.5], [0, 1, 0.5, 34]], "y": [[0, 0, 0.25, 16.75], [1, 0, 1, 33.5]]},
        "focal_px": 100.0,
    }
)
def test_every_problem_gives_finite_result_or_calibration_error(problem):
    _outcome(problem)
