# SPDX-License-Identifier: GPL-3.0-or-later
"""Fuzz of Import Marks (issue 13, items 10-11): the samples' exported marks with one to three values
replaced by hostile ones (bools, strings, huge and tiny numbers, huge integers, wrong containers) or deleted.

Each import must either finish, storing the file's values exactly (as 32-bit floats: the re-export gives
the file's numbers back, and the core's parser accepts the settings), or fail with a sentence, changing
nothing. Never the generic "Unexpected problem" sentence, never a traceback. A derandomised, small profile
keeps the Blender suite fast.
"""

import copy
import json
import math

import bpy
import pytest
from blender_test_support import installed, load_sample, marks_snapshot

# A real Blender's own Python has no hypothesis (scripts/run_real_blender_tests.py copies pytest only); the
# fuzz runs in the bpy module's venv, and in the 4.2 one.
pytest.importorskip("hypothesis", reason="hypothesis is not installed in this Python")
from hypothesis import HealthCheck, event, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

OPS = bpy.ops.kanatani

HOSTILE = st.sampled_from(
    [
        None,
        True,
        False,
        "1.5",
        "false",
        0,
        -1,
        0.5,
        1e-300,
        1e-50,
        1e-9,
        1e-7,
        1e15,
        1e300,
        10**400,
        2**63,
        [],
        {},
        [1, 2],
        [1, 2, 3, 4],
        [[1, 2]],
        ["1", "2"],
        1280.5,
        "+X",
        "-Y",
    ]
)


def _paths(x, prefix=()):
    out = [prefix]
    if isinstance(x, dict):
        for k, v in x.items():
            out.extend(_paths(v, (*prefix, k)))
    elif isinstance(x, list):
        for i, v in enumerate(x):
            out.extend(_paths(v, (*prefix, i)))
    return out


@st.composite
def mutations(draw):
    """[(path, 'delete' or a hostile value)] to apply to an exported problem."""
    return draw(
        st.lists(
            st.tuples(st.integers(0, 10**6), st.one_of(st.just("delete"), HOSTILE)), min_size=1, max_size=3
        )
    )


def _mutated(problem, edits):
    x = copy.deepcopy(problem)
    for pick, value in edits:
        paths = [p for p in _paths(x) if p]
        if not paths:
            break
        path = paths[pick % len(paths)]
        parent = x
        for k in path[:-1]:
            parent = parent[k]
        if value == "delete":
            del parent[path[-1]]
        else:
            parent[path[-1]] = copy.deepcopy(value)
    return x


@settings(
    max_examples=40,
    derandomize=True,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(sample=st.sampled_from(["board_lines", "board"]), edits=mutations())
def test_import_of_mutated_marks_stores_exactly_or_changes_nothing(scene, tmp_path, sample, edits):
    problem_module = installed("kanatani_addon.blender.problem")
    validate = installed("kanatani_addon.nvector.problem.validate")
    name = f"{sample}.png".replace("_lines", "")
    image = bpy.data.images.get(name) or load_sample(sample)
    exported = problem_module.problem_from_settings(image.kanatani, tuple(image.size), strict=False)
    data = _mutated(exported, edits)
    path = tmp_path / "fuzz.json"
    path.write_text(json.dumps(data))
    before = marks_snapshot(image)
    try:
        OPS.import_marks(image_name=image.name, filepath=str(path))
    except RuntimeError as err:
        text = str(err).removeprefix("Error: ").strip()
        assert "Unexpected" not in text and "Traceback" not in text, text
        assert text[:1].isupper() or text[:1] in "\"'", text
        assert marks_snapshot(image) == before
        event("refused")
        return
    event("imported")
    again = problem_module.problem_from_settings(image.kanatani, tuple(image.size), strict=False)
    json.dumps(again, allow_nan=False)
    validate.validate_settings(again)
    stored = problem_module.stored_float
    for key in ("line_noise_px", "focal_px"):
        if isinstance(data, dict) and isinstance(data.get(key), (int, float)) and data[key]:
            assert again[key] == stored(data[key]), key
    if isinstance(data.get("scale"), dict) and "scale" in again:
        assert again["scale"]["distance"] == stored(data["scale"]["distance"])
        for key in ("origin", "point"):
            assert again["scale"][key] == [stored(v) for v in data["scale"][key]], key
    if data.get("axes") == exported.get("axes"):  # the sets keep their keys
        for name in ("x", "y", "z"):
            ours = (data.get("lines") or {}).get(name) or []
            theirs = (again.get("lines") or {}).get(name) or []
            for a, b in zip(ours, theirs, strict=False):
                if isinstance(a, list) and isinstance(b, list):
                    assert b == [stored(v) for v in a], (a, b)
    ours = (data.get("grid") or {}).get("points") or []
    theirs = (again.get("grid") or {}).get("points") or []
    for a, b in zip(ours, theirs, strict=False):
        if a is not None:
            assert b == [stored(v) for v in a]
    assert all(math.isfinite(v) for v in (image.kanatani.line_noise_px, image.kanatani.focal_px))
