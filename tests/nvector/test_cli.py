# SPDX-License-Identifier: GPL-3.0-or-later
"""The command line: JSON on stdout; bad input -> exit 2 and exactly one 'error: ...' line on stderr."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from nvector_synth import manhattan_camera, project, scene_segments

REPO = Path(__file__).resolve().parents[2]


def _run(*args, stdin=None):
    env = dict(os.environ, PYTHONPATH=str(REPO), OPENBLAS_NUM_THREADS="1")
    return subprocess.run(
        [sys.executable, "-m", "kanatani_addon", *args],
        input=stdin,
        capture_output=True,
        text=True,
        cwd=REPO,
        env=env,
        timeout=120,
    )


def _assert_error(proc, fragment):
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert proc.stdout == ""
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: ")
    assert fragment in lines[0]
    assert "Traceback" not in proc.stderr


@pytest.fixture(scope="module")
def problem_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    rng = np.random.default_rng(3)
    files = []
    for i in range(2):
        R, h, f, pp, size = manhattan_camera(rng, f=1200.0)
        lines = {
            k: (
                scene_segments(R, h, f, pp, "xy".index(k), 4, rng) + rng.normal(scale=0.5, size=(4, 4))
            ).tolist()
            for k in "xy"
        }
        o = project(R, h, f, pp, np.zeros((1, 3)))[0]
        q = project(R, h, f, pp, np.array([[1.0, 0.0, 0.0]]))[0]
        prob = {
            "image_size": list(size),
            "principal_point": pp.tolist(),
            "lines": lines,
            "scale": {"origin": o.tolist(), "point": q.tolist(), "distance": 1.0},
        }
        p = d / f"p{i}.json"
        p.write_text(json.dumps(prob))
        files.append(p)
    return d, files


def test_help():
    proc = _run("--help")
    assert proc.returncode == 0
    assert "solve PROBLEM.json" in proc.stdout and "fuse" in proc.stdout and "motion" in proc.stdout


def test_solve_file_and_stdin(problem_files):
    d, files = problem_files
    proc = _run("solve", str(files[0]))
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout)
    assert res["focal_px"] > 0 and len(res["camera_matrix_world"]) == 4
    proc2 = _run("solve", "-", stdin=files[0].read_text())
    assert proc2.returncode == 0
    assert json.loads(proc2.stdout) == res


def test_fuse_and_motion(problem_files):
    d, files = problem_files
    results = []
    for i, p in enumerate(files):
        out = d / f"r{i}.json"
        proc = _run("solve", str(p))
        assert proc.returncode == 0
        out.write_text(proc.stdout)
        results.append(out)
    proc = _run("fuse", *map(str, results))
    assert proc.returncode == 0, proc.stderr
    fused = json.loads(proc.stdout)
    assert fused["count"] == 2 and fused["focal_std_px"] > 0
    proc = _run("motion", *map(str, results))
    assert proc.returncode == 0, proc.stderr
    mot = json.loads(proc.stdout)
    assert np.asarray(mot["rotation"]).shape == (3, 3) and mot["distance"] > 0


@pytest.mark.parametrize(
    "args, stdin, fragment",
    [
        (["solve"], None, "exactly one problem file"),
        (["solve", "a.json", "b.json"], None, "exactly one problem file"),
        (["solve", "/nonexistent/problem.json"], None, "no such file"),
        (["solve", "-"], "{not json", "not valid JSON"),
        (["solve", "-"], '{"image_size": [640, 480], "focal_px": NaN, "lines": {}}', "not valid JSON"),
        (["solve", "-"], "[1, 2, 3]", "JSON object"),
        (
            ["solve", "-"],
            '{"image_size": [640, 480], "lines": {"x": [[0, 0, 1, 1]], "y": []}}',
            "only one line",
        ),
        (
            ["solve", "-"],
            '{"image_size": [640, 480], "lines": {"x": [[0,0,1,1],[0,0,1,1]], "y": [[0,5,9,5],[0,9,9,20]]}}',
            "duplicates",
        ),
        (["fuse"], None, "one or more result files"),
        (["fuse", "-"], '{"focal_px": 1000}', "focal_std_px"),
        (["motion", "-"], None, "exactly two result files"),
        (["motion", "-", "-"], '{"rotation": [[1, 0], [0, 1]]}', "not valid JSON"),
        (["frobnicate"], None, "unknown command"),
        (["--indent"], None, "--indent"),
    ],
)
def test_errors_are_one_line(args, stdin, fragment):
    _assert_error(_run(*args, stdin=stdin), fragment)


def test_directory_and_motion_bad_rotation(tmp_path):
    _assert_error(_run("solve", str(tmp_path)), "directory")
    a = tmp_path / "a.json"
    a.write_text('{"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 2]]}')
    _assert_error(_run("motion", str(a), str(a)), "not a 3x3 rotation")
