# SPDX-License-Identifier: GPL-3.0-or-later
"""Import and export of marks as the problem JSON (docs/problem-schema.md), and the conversion itself."""

import json
import math
import os

import bpy
import numpy as np
import pytest
from blender_test_support import SAMPLES, installed, load_problem, load_sample, marks_snapshot

OPS = bpy.ops.kanatani


def _close(a, b, tol=1e-4):
    """Recursive comparison of JSON-like data; floats within ``tol`` (marks are 32-bit floats in Blender)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_close(a[k], b[k], tol) for k in a)
    if isinstance(a, list):
        return (
            isinstance(b, list)
            and len(a) == len(b)
            and all(_close(x, y, tol) for x, y in zip(a, b, strict=True))
        )
    if isinstance(a, float) or isinstance(b, float):
        return abs(float(a) - float(b)) <= tol
    return a == b


@pytest.mark.parametrize(
    "sample,folder,name",
    [("board", "board", "board.problem.json"), ("board_lines", "board", "board_lines.problem.json")],
)
def test_export_gives_back_the_sample_file(scene, tmp_path, sample, folder, name):
    image = load_sample(sample)
    path = tmp_path / "out.json"
    assert OPS.export_marks(image_name=image.name, filepath=str(path)) == {"FINISHED"}
    exported = json.loads(path.read_text())
    original = load_problem(folder, name)
    if "lines" in original:  # the export always states the axes, the sample relies on the default
        original.setdefault("axes", {"x": "+X", "y": "+Y"})
    assert _close(exported, original), (exported, original)


def test_round_trip_of_every_setting(scene, tmp_path):
    """Three sets with signs, a scale reference, principal point, noise and a known focal length."""
    image = bpy.data.images.new("photo", 1600, 1200)
    name = image.name
    settings = image.kanatani
    settings.live_solve = False
    segments = {
        "X": [[10, 20, 800, 40], [15, 300, 790, 330]],
        "Y": [[900, 50, 1500, 400], [880, 600, 1550, 700]],
        "Z": [[100, 1100, 120, 700], [400, 1150, 410, 690], [700, 1180, 705, 650]],
    }
    for axis in ("Z", "X", "Y"):  # any order of creation
        OPS.add_line_set(image_name=name, axis=axis)
        for seg in segments[axis]:
            OPS.add_line(image_name=name, p1=seg[:2], p2=seg[2:])
    settings.line_sets[0].negate = True
    settings.reference = "SCALE"
    OPS.set_reference_point(image_name=name, which="ORIGIN", co=(640.5, 700.25))
    OPS.set_reference_point(image_name=name, which="POINT", co=(900.0, 710.0))
    settings.reference_distance = 2.5
    settings.use_principal_point = True
    settings.principal_point = (790.0, 610.0)
    settings.line_noise_px = 0.5
    settings.use_known_focal = True
    settings.focal_px = 1400.0
    path = tmp_path / "marks.json"
    assert OPS.export_marks(image_name=name, filepath=str(path)) == {"FINISHED"}
    data = json.loads(path.read_text())
    assert data["image_size"] == [1600, 1200]
    assert set(data["lines"]) == {"x", "y", "z"}
    assert data["axes"] == {"x": "+X", "y": "+Y", "z": "-Z"}
    assert data["lines"]["z"] == segments["Z"]
    assert data["scale"] == {"origin": [640.5, 700.25], "point": [900.0, 710.0], "distance": 2.5}
    assert data["principal_point"] == [790.0, 610.0]
    assert data["line_noise_px"] == 0.5 and data["focal_px"] == 1400.0

    other = bpy.data.images.new("other", 1600, 1200)
    assert OPS.import_marks(image_name=other.name, filepath=str(path)) == {"FINISHED"}
    assert other.use_fake_user
    problem = installed("kanatani_addon.blender.problem")
    assert problem.problem_from_image(other) == problem.problem_from_image(bpy.data.images[name])
    # importing again replaces, it does not append
    assert OPS.import_marks(image_name=other.name, filepath=str(path)) == {"FINISHED"}
    assert sum(len(s.lines) for s in other.kanatani.line_sets) == 7


def test_import_of_edge_point_lines_and_origin(scene, tmp_path):
    data = {
        "image_size": [800, 600],
        "origin": [400, 300],
        "lines": {
            "x": [{"edge_points": [[10, 10], [50, 12], [100, 14]]}, [10, 100, 100, 110]],
            "y": [
                # two edge points: the line through them, turned to run like the given endpoints
                {"edge_points": [[520, 200], [500, 10]], "endpoints": [501, 11, 519, 199]},
                [600, 10, 640, 200],
            ],
        },
        "axes": {"x": "Y", "y": "+X"},
    }
    path = tmp_path / "edges.json"
    path.write_text(json.dumps(data))
    image = bpy.data.images.new("photo", 800, 600)
    assert OPS.import_marks(image_name=image.name, filepath=str(path)) == {"FINISHED"}
    settings = image.kanatani
    assert [(s.axis, s.negate) for s in settings.line_sets] == [("Y", False), ("X", False)]
    edge_line = settings.line_sets[0].lines[0]
    assert [tuple(p.co) for p in edge_line.edge_points] == [(10.0, 10.0), (50.0, 12.0), (100.0, 14.0)]
    # no endpoints given: the extreme points projected onto the least-squares line, first -> last
    t = np.array([90.0, 4.0]) / math.hypot(90.0, 4.0)
    centroid = np.array([160.0, 36.0]) / 3.0
    for co, point in ((edge_line.p1, (10.0, 10.0)), (edge_line.p2, (100.0, 14.0))):
        expected = centroid + np.dot(np.array(point) - centroid, t) * t  # the points are nearly collinear
        assert np.allclose(tuple(co), expected, atol=0.05)
    assert len(settings.line_sets[0].lines[1].edge_points) == 0
    two = settings.line_sets[1].lines[0]
    assert (tuple(two.p1), tuple(two.p2), len(two.edge_points)) == ((500.0, 10.0), (520.0, 200.0), 0)
    assert settings.reference == "ORIGIN" and tuple(settings.reference_origin) == (400.0, 300.0)
    # exported keyed by scene axis: the file's set "x" is along Y
    problem = installed("kanatani_addon.blender.problem").problem_from_image(image)
    assert problem["lines"]["y"][0] == {
        "edge_points": [[10.0, 10.0], [50.0, 12.0], [100.0, 14.0]],
        "endpoints": problem_module().stored_floats([*edge_line.p1, *edge_line.p2]),
    }
    assert problem["lines"]["x"][0] == [500.0, 10.0, 520.0, 200.0]


@pytest.mark.parametrize(
    "line,message",
    [
        ({"edge_points": [[10, 10]]}, 'Line 1 of set "x" has 1 edge point(s); an edge-point line needs at'),
        ({"edge_points": [[5, 5], [5, 5], [5, 5]]}, "the edge points all coincide"),
        ({"edge_points": [[1, 2], [3, "a"], [5, 6]]}, "an edge point must be a number, not text"),
        ({"edge_points": [[1, 2], [3, 4], [5, 7]], "endpoints": [1, 2, 3]}, '"endpoints" must be [x1, y1'),
    ],
)
def test_bad_edge_point_lines_are_refused(scene, tmp_path, line, message):
    image = load_sample("board_lines")
    before = marks_snapshot(image)
    data = problem_module().problem_from_image(image)
    data["lines"]["x"][0] = line
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(RuntimeError) as info:
        OPS.import_marks(image_name=image.name, filepath=str(path))
    assert message in str(info.value)
    assert marks_snapshot(image) == before


def problem_module():
    return installed("kanatani_addon.blender.problem")


def _samples():
    """{sample id: problem JSON path} of every bundled sample, and of the OpenCV photos, which only the
    repository has (load_sample loads them from there)."""
    listed = installed("kanatani_addon.blender.operators").list_samples()
    samples = {sample_id: problem_path for sample_id, problem_path, _image in listed}
    assert not any(sample_id.startswith("opencv_") for sample_id in samples)
    with open(os.path.join(SAMPLES, "index.json"), encoding="utf-8") as fh:
        index = json.load(fh)["samples"]
    for sample_id, entry in index.items():
        if sample_id.startswith("opencv_"):
            samples[sample_id] = os.path.join(SAMPLES, entry["problem"])
    return samples


def test_every_bundled_sample_solves_in_blender_as_on_the_command_line(scene):
    """The marks as Blender stores them (32-bit floats, edge points kept) give the core's own result."""
    nvector = installed("kanatani_addon.nvector")
    samples = _samples()
    assert len(samples) >= 17  # two rendered boards (grid and lines each) and 13 photographs
    for sample_id, problem_path in samples.items():
        image = load_sample(sample_id)
        with open(problem_path, encoding="utf-8") as fh:
            expected = nvector.solve_problem(json.load(fh))
        got = json.loads(image.kanatani.result_json)
        assert image.kanatani.error == "", (sample_id, image.kanatani.error)
        assert got["focal_px"] == pytest.approx(expected["focal_px"], rel=1e-6), sample_id
        # Rounding to 32 bits is a noise of its own (about 3e-5 px at 1000 px): it is all the noise the
        # noise-free rendered boards have, so their uncertainties are compared on the scale of f.
        std, f = expected["focal_std_px"], expected["focal_px"]
        assert abs(got["focal_std_px"] - std) <= 1e-4 * std + 1e-6 * f, sample_id
        assert got["noise_px"] == pytest.approx(expected["noise_px"], rel=1e-4, abs=1e-4), sample_id
        bpy.data.images.remove(image)


def test_import_export_import_is_lossless(scene, tmp_path):
    for sample_id, problem_path in _samples().items():
        first = load_sample(sample_id)
        path_a, path_b = tmp_path / "a.json", tmp_path / "b.json"
        assert OPS.export_marks(image_name=first.name, filepath=str(path_a)) == {"FINISHED"}
        second = bpy.data.images.new("copy", *first.size)
        assert OPS.import_marks(image_name=second.name, filepath=str(path_a)) == {"FINISHED"}
        assert OPS.export_marks(image_name=second.name, filepath=str(path_b)) == {"FINISHED"}
        exported = json.loads(path_a.read_text())
        assert json.loads(path_b.read_text()) == exported, sample_id  # exactly the same marks
        assert marks_snapshot(second) == marks_snapshot(first), sample_id
        assert second.kanatani.result_json == first.kanatani.result_json, sample_id
        # and the same as the sample file, to the 32-bit precision Blender stores
        with open(problem_path, encoding="utf-8") as fh:
            original = json.load(fh)
        if "lines" in original:
            original.setdefault("axes", {key: "+" + key.upper() for key in original["lines"]})
            for lines in original["lines"].values():
                for line in lines:
                    if isinstance(line, dict):
                        assert len(line["edge_points"]) >= 3  # kept as edge points, not as endpoints
        assert _close(exported, original, tol=1e-4), sample_id
        for image in (first, second):
            bpy.data.images.remove(image)


def test_conversion_keys_sets_by_axis_and_skips_empty_sets(scene):
    problem = installed("kanatani_addon.blender.problem")
    image = bpy.data.images.new("photo", 640, 480)
    name = image.name
    image.kanatani.live_solve = False
    OPS.add_line_set(image_name=name, axis="Z")
    OPS.add_line(image_name=name, p1=(10, 400), p2=(12, 100))
    OPS.add_line(image_name=name, p1=(300, 420), p2=(301, 90))
    OPS.add_line_set(image_name=name, axis="Y")  # stays empty
    OPS.add_line_set(image_name=name, axis="X")
    OPS.add_line(image_name=name, p1=(0, 0), p2=(100, 10))
    OPS.add_line(image_name=name, p1=(0, 50), p2=(100, 55))
    image.kanatani.line_sets[2].negate = True
    p = problem.problem_from_image(image)
    assert p["lines"] == {
        "z": [[10.0, 400.0, 12.0, 100.0], [300.0, 420.0, 301.0, 90.0]],
        "x": [[0.0, 0.0, 100.0, 10.0], [0.0, 50.0, 100.0, 55.0]],
    }
    assert p["axes"] == {"z": "+Z", "x": "-X"}
    assert "principal_point" not in p and "focal_px" not in p and "line_noise_px" not in p
    assert problem.problem_digest(p) == problem.problem_digest(json.loads(json.dumps(p)))


def test_import_into_an_image_of_another_size_is_refused(scene, tmp_path):
    image = load_sample("board")
    before = marks_snapshot(image)
    path = tmp_path / "m.json"
    assert OPS.export_marks(image_name=image.name, filepath=str(path)) == {"FINISHED"}
    small = bpy.data.images.new("small", 640, 480)
    with pytest.raises(RuntimeError, match="1280x960 image but this image is 640x480"):
        OPS.import_marks(image_name=small.name, filepath=str(path))
    assert len(small.kanatani.line_sets) == 0 and len(small.kanatani.grid_points) == 0
    assert marks_snapshot(image) == before
