# SPDX-License-Identifier: GPL-3.0-or-later
"""Fuzz of every entry point with bad input (issue 13): solve_problem, fuse_results, relative_motion_results
and the command line.

Inputs are the samples' problems and results with one or a few values replaced by hostile ones (bools,
strings, huge and tiny numbers, huge integers, NaN and infinity, wrong containers, deleted keys), and problem
dicts built from scratch. Each call must either give a finite result (no NaN or infinity anywhere in its
JSON) or raise CalibrationError with a sentence; no other exception, and no warning (warnings are errors
here, numpy's RuntimeWarning included). The command line must exit 0 with valid JSON on stdout or 2 with
exactly one ``error:`` line on stderr.

The default profile is derandomised and small, so that the suite stays fast; ``-m slow`` runs
test_fuzz_many, a larger run of the same properties.
"""

import contextlib
import copy
import io
import json
import math
import pathlib
import re
import tempfile
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kanatani_addon.__main__ import main
from kanatani_addon.nvector import CalibrationError, fuse_results, relative_motion_results, solve_problem

ROOT = pathlib.Path(__file__).resolve().parents[2]
SAMPLES = sorted((ROOT / "samples").glob("*/*.problem.json"))
PROBLEMS = [json.loads(p.read_text()) for p in SAMPLES]
with warnings.catch_warnings():
    RESULTS = [solve_problem(copy.deepcopy(p)) for p in PROBLEMS]

FAST = settings(
    max_examples=60,
    derandomize=True,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
MANY = settings(FAST, max_examples=1000)

HOSTILE = st.one_of(
    st.sampled_from(
        [
            None,
            True,
            False,
            "1.5",
            "false",
            "",
            0,
            -1,
            1,
            0.5,
            1e-300,
            -1e-300,
            5e-324,
            1e-50,
            1e-9,
            1e15,
            1.0000001e15,
            1e300,
            -1e300,
            1.7976931348623157e308,
            10**400,
            -(10**400),
            2**63,
            math.nan,
            math.inf,
            -math.inf,
            [],
            {},
            [1, 2],
            [1, 2, 3, 4],
            [[1, 2]],
            [True, False],
            ["1", "2"],
            {"k1": 1},
            [[[[[[[[[[]]]]]]]]]],
        ]
    ),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.text(max_size=4),
)


def _paths(x, prefix=()):
    """Every path (tuple of keys and indices) into a JSON value, the root included."""
    out = [prefix]
    if isinstance(x, dict):
        for k, v in x.items():
            out.extend(_paths(v, (*prefix, k)))
    elif isinstance(x, list):
        for i, v in enumerate(x):
            out.extend(_paths(v, (*prefix, i)))
    return out


def _replace(x, path, value):
    if not path:
        return value
    parent = x
    for k in path[:-1]:
        parent = parent[k]
    parent[path[-1]] = value
    return x


def _delete(x, path):
    if not path:
        return x
    parent = x
    for k in path[:-1]:
        parent = parent[k]
    del parent[path[-1]]
    return x


@st.composite
def mutated(draw, bases):
    """One of ``bases`` (deep-copied) with one to three values replaced, deleted or scaled."""
    x = copy.deepcopy(draw(st.sampled_from(bases)))
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(x)
        path = draw(st.sampled_from(paths))
        action = draw(st.sampled_from(["replace", "replace", "delete", "scale", "lens"]))
        try:
            target = x
            for k in path:
                target = target[k]
        except (KeyError, IndexError, TypeError):
            continue
        if action == "replace":
            x = _replace(x, path, copy.deepcopy(draw(HOSTILE)))
        elif action == "delete" and path:
            x = _delete(x, path)
        elif action == "scale" and isinstance(target, float):
            x = _replace(
                x, path, target * draw(st.sampled_from([0.0, -1.0, 1e-12, 1e12, 1e200, 1.0 + 1e-15]))
            )
        elif action == "lens" and isinstance(x, dict) and "lines" in x:
            x["lens_distortion"] = copy.deepcopy(
                draw(
                    st.one_of(
                        st.fixed_dictionaries({"k1": st.one_of(HOSTILE, st.floats(-1, 1))}),
                        st.just({"estimate": ["k1"]}),
                        st.fixed_dictionaries(
                            {"estimate": st.one_of(st.just(["k1", "k2"]), HOSTILE), "k3": HOSTILE}
                        ),
                    )
                )
            )
    return x


@st.composite
def built(draw):
    """A problem dict from scratch: random image size, two or three sets of random segments (or a grid),
    optional settings, with numbers that are sometimes hostile."""
    number = st.one_of(st.floats(-2000, 3000), st.floats(-2000, 3000), HOSTILE)
    coordinate = st.one_of(st.floats(-100, 1400), st.floats(-100, 1400), st.floats(-100, 1400), number)
    size = draw(
        st.one_of(
            st.just([1280, 960]), st.lists(st.one_of(st.integers(1, 5000), number), min_size=2, max_size=2)
        )
    )
    problem = {"image_size": size}
    if draw(st.booleans()):
        problem["lines"] = {
            name: draw(st.lists(st.lists(coordinate, min_size=4, max_size=4), min_size=0, max_size=6))
            for name in draw(st.sampled_from([("x", "y"), ("x", "y", "z"), ("x", "z"), ("y",)]))
        }
    else:
        problem["grid"] = {
            "points": draw(st.lists(st.lists(coordinate, min_size=2, max_size=2), min_size=0, max_size=10))
        }
    for key in (
        "principal_point",
        "line_noise_px",
        "focal_px",
        "estimate_principal_point",
        "scale",
        "origin",
    ):
        if draw(st.integers(0, 3)) == 0:
            problem[key] = draw(
                st.one_of(number, st.lists(coordinate, min_size=2, max_size=2), st.booleans())
                if key != "scale"
                else st.fixed_dictionaries(
                    {
                        "origin": st.lists(coordinate, min_size=2, max_size=2),
                        "point": st.lists(coordinate, min_size=2, max_size=2),
                        "distance": number,
                    }
                )
            )
    if draw(st.integers(0, 3)) == 0:
        problem["lens_distortion"] = {"k1": draw(number), "k2": draw(st.one_of(st.just(0.0), number))}
    return problem


def _finite_json(x):
    """x is JSON of plain finite values (json.dumps without NaN succeeds) with no non-finite float."""
    json.dumps(x, allow_nan=False)
    stack = [x]
    while stack:
        v = stack.pop()
        if isinstance(v, float):
            assert math.isfinite(v)
        elif isinstance(v, dict):
            stack.extend(v.values())
        elif isinstance(v, list):
            stack.extend(v)
        else:
            assert v is None or isinstance(v, (str, int, bool)), type(v)


def _sentence(err):
    text = str(err)
    # a sentence: capitalised, or opening with the name of the field it is about ("lens_distortion must")
    assert text[:1].isupper() or text[:1] in "\"'" or re.match(r"[a-z][a-z0-9_.]* ", text), text
    assert text.rstrip().endswith((".", ")")), text
    assert "Traceback" not in text and "nan" not in text.split(), text
    return text


def _call(fn, *args):
    """fn(*args) with every warning an error: a finite result, or a CalibrationError sentence."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            out = fn(*args)
        except CalibrationError as err:
            _sentence(err)
            return None
    _finite_json(out)
    return out


def _cli(command, *documents):
    """main([command, files...]) in-process: (exit code, stdout, stderr), every warning an error."""
    with tempfile.TemporaryDirectory() as tmp:
        paths = []
        for i, doc in enumerate(documents):
            path = pathlib.Path(tmp) / f"in{i}.json"
            # json.dumps writes NaN/Infinity, which the CLI must refuse as invalid JSON
            path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
            paths.append(str(path))
        out, err = io.StringIO(), io.StringIO()
        with warnings.catch_warnings(), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            warnings.simplefilter("error")
            code = main([command, *paths])
    return code, out.getvalue(), err.getvalue()


def _check_cli(command, *documents):
    code, out, err = _cli(command, *documents)
    assert code in (0, 2), (code, err)
    if code == 0:
        assert err == ""
        _finite_json(json.loads(out))
    else:
        lines = err.splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), err
        assert "unexpected internal error" not in err, err
        assert out == ""


# ----------------------------------------------------------------------------------------------------------


def _solve_property(problem):
    _call(solve_problem, problem)


def _fuse_property(results):
    _call(fuse_results, results)


def _motion_property(a, b):
    _call(relative_motion_results, a, b)


@FAST
@given(mutated(PROBLEMS))
def test_solve_mutated_samples(problem):
    _solve_property(problem)


@FAST
@given(built())
def test_solve_built_problems(problem):
    _solve_property(problem)


@FAST
@given(st.lists(st.one_of(mutated(RESULTS), st.sampled_from(RESULTS)), min_size=1, max_size=3))
def test_fuse_mutated_results(results):
    _fuse_property(results)


@FAST
@given(st.one_of(mutated(RESULTS), st.sampled_from(RESULTS)), mutated(RESULTS))
def test_motion_mutated_results(a, b):
    _motion_property(a, b)
    _motion_property(b, a)


@settings(FAST, max_examples=25)
@given(mutated(PROBLEMS))
def test_cli_solve_mutated_samples(problem):
    _check_cli("solve", problem)


@settings(FAST, max_examples=25)
@given(mutated(RESULTS), mutated(RESULTS))
def test_cli_fuse_and_motion_mutated_results(a, b):
    _check_cli("fuse", a, b)
    _check_cli("motion", a, b)


@pytest.mark.parametrize(
    "text",
    [
        "[" * 100000 + "]" * 100000,
        '{"image_size": [1280, 960], "focal_px": 1e400, "lines": {}}',
        '{"image_size": [1' + "0" * 5000 + ", 960]}",
        '{"image_size": [NaN, 960]}',
        "",
        "\u00ff\u00fe",
    ],
    ids=["nested", "float-overflow", "int-too-long", "nan", "empty", "not-json"],
)
def test_cli_unreadable_input_is_one_error_line(text):
    for command in ("solve", "fuse"):
        _check_cli(command, text)


def test_the_issue_examples():
    """The listed cases of issue 13 (items 1-7), each a sentence naming the real cause."""
    lens = json.loads((ROOT / "samples/board_lens/board_lines.problem.json").read_text())
    board = json.loads((ROOT / "samples/board/board_lines.problem.json").read_text())
    result = RESULTS[[str(p) for p in SAMPLES].index(str(ROOT / "samples/board/board_lines.problem.json"))]

    def err(fn, *args):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            with pytest.raises(CalibrationError) as info:
                fn(*args)
        return _sentence(info.value)

    def edit(base, f):
        x = copy.deepcopy(base)
        f(x)
        return x

    assert re.search(
        r"k1 (is too large|must be a finite number)",
        err(solve_problem, edit(lens, lambda p: p["lens_distortion"].update(k1=10**400))),
    )
    assert "image_size is too large" in err(
        solve_problem, edit(lens, lambda p: p.update(image_size=[10**400, 9]))
    )
    assert "image_size of result 2 must be a number, not text" in err(
        fuse_results, [result, edit(result, lambda r: r.update(image_size=["a", "b"]))]
    )
    assert "focal_px of result 2 is too large" in err(
        fuse_results, [result, edit(result, lambda r: r.update(focal_px=1e308))]
    )
    assert "camera_position of result B is too large" in err(
        relative_motion_results, result, edit(result, lambda r: r.update(camera_position=[1e308, 0.0, 0.0]))
    )
    # a far coordinate with a lens: the coordinate is blamed, not the lens, and no RuntimeWarning
    assert "implausibly far outside" in err(
        solve_problem, edit(lens, lambda p: p["lines"]["x"][0].__setitem__(0, 1e308))
    )
    # the lens path checks types like the pinhole path
    for value, phrase in (("640.0", "not text"), (True, "not true or false")):
        a = err(solve_problem, edit(lens, lambda p, v=value: p["lines"]["x"][0].__setitem__(0, v)))
        b = err(solve_problem, edit(board, lambda p, v=value: p["lines"]["x"][0].__setitem__(0, v)))
        assert phrase in a and a == b
    # x lines meeting at the principal point: x is named, not "the y set lies on one line"
    at_pp = edit(
        board,
        lambda p: p["lines"].update(x=[[100, 100, 640, 480], [100, 800, 640, 480], [1200, 100, 640, 480]]),
    )
    assert "the x lines meet at (or very near) the principal point" in err(solve_problem, at_pp)
    assert "too small to be a marking noise" in err(
        solve_problem, edit(board, lambda p: p.update(line_noise_px=1e-300))
    )
    assert "scale.distance is too large" in err(
        solve_problem, edit(board, lambda p: p["scale"].update(distance=1e300))
    )
    assert "not true or false" in err(
        relative_motion_results, result, edit(result, lambda r: r.update(camera_position=[True, 0, 0]))
    )
    assert "rotation of result B (a row) must be a number, not text" in err(
        relative_motion_results,
        result,
        edit(result, lambda r: r.update(rotation=[[str(v) for v in row] for row in r["rotation"]])),
    )
    assert "image_size of result 2 is missing" in err(
        fuse_results, [result, edit(result, lambda r: r.pop("image_size"))]
    )


def test_absurd_estimated_focal_lengths_are_warned_about():
    """Exact marks whose vanishing points give f far outside 1e-3..1e4 image sizes (the rule that refuses
    such a focal_px) get a warning naming the value."""
    W, H = 1280, 960
    cx, cy = W / 2, H / 2
    for f in (0.51, 1.1e8):
        R = _rotation(0.4, 0.5, 0.1)
        lines = {}
        for name, axis in (("x", 0), ("y", 1)):
            d = R[:, axis]
            segs = []
            for k in range(3):
                # the scene's depth grows with f, so that the marks stay inside the image
                p0 = np.array([k - 1.0, 0.7 * k - 0.5, 5.0 * max(1.0, f / 1000.0)]) + (0.3 if axis else -0.3)
                p1 = p0 + d
                u0 = (cx + f * p0[0] / p0[2], cy + f * p0[1] / p0[2])
                u1 = (cx + f * p1[0] / p1[2], cy + f * p1[1] / p1[2])
                segs.append([*u0, *u1])
            lines[name] = segs
        problem = {"image_size": [W, H], "lines": lines}
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            out = solve_problem(problem)
        _finite_json(out)
        assert out["focal_px"] == pytest.approx(f, rel=1e-3)
        assert any("is implausible for a 1280x960 image" in w for w in out["warnings"]), out["warnings"]


def _rotation(a, b, c):
    ca, sa, cb, sb, cc, sc = math.cos(a), math.sin(a), math.cos(b), math.sin(b), math.cos(c), math.sin(c)
    rx = np.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]])
    ry = np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]])
    rz = np.array([[cc, -sc, 0], [sc, cc, 0], [0, 0, 1]])
    return rz @ ry @ rx


@pytest.mark.slow
@MANY
@given(st.one_of(mutated(PROBLEMS), built()), st.lists(mutated(RESULTS), min_size=1, max_size=3))
def test_fuzz_many(problem, results):
    _solve_property(problem)
    _fuse_property(results)
    _motion_property(results[0], results[-1])


def test_fuse_checks_the_image_size_of_every_result():
    """Also of a result that is skipped because its focal length was given (item 7)."""
    result = RESULTS[0]
    given = dict(result, focal_source="given", image_size=[640.5, 480])
    with pytest.raises(CalibrationError, match="image_size of result 2 must be two positive whole numbers"):
        fuse_results([result, given])
    other = dict(result, focal_source="given", image_size=[640, 480])
    with pytest.raises(CalibrationError, match="different sizes"):
        fuse_results([result, other])


def test_cli_indent_is_bounded():
    with contextlib.redirect_stderr(io.StringIO()) as captured:
        assert main(["--indent", "1000000000", "solve", "-"]) == 2
    assert captured.getvalue().startswith("error: --indent needs a whole number of spaces from 0 to 16")
