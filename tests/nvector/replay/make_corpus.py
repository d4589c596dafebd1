# SPDX-License-Identifier: GPL-3.0-or-later
"""Build the replay corpus: fixed problems through the public API, inputs and outputs stored as JSON.

Run from the repository root: ``.venv/bin/python tests/nvector/replay/make_corpus.py``. It writes
``corpus.json`` next to this file: a list of cases {"name", "call", "input", "output" | "error"} where
call is "solve" (solve_problem(input)), "fuse" (fuse_results of the outputs of the named solve cases) or
"motion" (relative_motion_results of two named solve cases). tests/nvector/test_replay.py re-runs every
case and compares with the stored output. Re-record only on purpose (a change of result that is meant).
"""

import copy
import json
import pathlib
import sys

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE.parent))

from nvector_synth import manhattan_camera, project, scene_segments  # noqa: E402

from kanatani_addon.nvector import (  # noqa: E402
    CalibrationError,
    fuse_results,
    relative_motion_results,
    solve_problem,
)

SAMPLES = ROOT / "samples"


def _load(rel):
    return json.loads((SAMPLES / rel).read_text())


def _scale(R, h, f, pp, q=(1.3, -0.4, 0.0)):
    o = project(R, h, f, pp, np.zeros((1, 3)))[0]
    p = project(R, h, f, pp, np.array([q]))[0]
    return {"origin": o.tolist(), "point": p.tolist(), "distance": float(np.linalg.norm(q))}


def _lines(seed, sets, count, noise=0.0, f=None, **cam):
    """Endpoint lines of a random Manhattan camera, with Gaussian pixel noise of ``noise`` px."""
    rng = np.random.default_rng(seed)
    R, h, f, pp, size = manhattan_camera(rng, f=f, **cam)
    lines = {}
    for name in sets:
        seg = scene_segments(R, h, f, pp, "xyz".index(name), count, rng)
        lines[name] = (seg + rng.normal(scale=noise, size=seg.shape)).tolist()
    prob = {"image_size": list(size), "principal_point": pp.tolist(), "lines": lines}
    return prob, (R, h, f, pp)


def _edge_lines(seed, sets, count, points=12, noise=0.4):
    """Edge-point lines: ``points`` noisy pixels along each projected scene segment."""
    rng = np.random.default_rng(seed)
    R, h, f, pp, size = manhattan_camera(rng)
    lines = {}
    for name in sets:
        seg = scene_segments(R, h, f, pp, "xyz".index(name), count, rng)
        out = []
        for x1, y1, x2, y2 in seg:
            t = np.linspace(0.0, 1.0, points)[:, None]
            P = np.array([x1, y1]) * (1 - t) + np.array([x2, y2]) * t
            P = P + rng.normal(scale=noise, size=P.shape)
            out.append({"edge_points": P.tolist()})
        lines[name] = out
    prob = {"image_size": list(size), "principal_point": pp.tolist(), "lines": lines}
    return prob, (R, h, f, pp)


def solve_cases():
    cases = {}
    # Two sets, endpoint lines, noise-free and noisy, estimated noise, with scale.
    p, cam = _lines(1, "xy", 4)
    p["scale"] = _scale(*cam)
    cases["two_xy_exact"] = p
    p, cam = _lines(2, "xy", 5, noise=0.5)
    p["scale"] = _scale(*cam)
    cases["two_xy_noisy_estimated"] = p
    # Fewest lines (no redundancy: 1 px assumed, a warning).
    cases["two_xy_minimal"] = _lines(20, "xy", 2, noise=0.3)[0]
    cases["two_xz_minimal"] = _lines(3, "xz", 2, noise=0.3)[0]  # an error: the x lines are near parallel
    p = _lines(4, "yz", 6, noise=0.5)[0]
    p["line_noise_px"] = 0.5
    cases["two_yz_known_noise"] = p
    p = _lines(5, "xy", 4, noise=0.5)[0]
    p["focal_px"] = float(_lines(5, "xy", 4)[1][2])
    cases["two_xy_known_focal"] = p
    p = _lines(6, "xy", 4, noise=0.5)[0]
    cases["two_xy_uniform"] = dict(p, options={"weighting": "uniform"})
    # Three sets: joint (default), paper's way, noise models, known noise, known focal, principal point.
    p, cam = _lines(7, "xyz", 4, noise=0.5)
    p["scale"] = _scale(*cam)
    cases["three_joint"] = p
    cases["three_paper_pair"] = dict(copy.deepcopy(p), options={"joint": False})
    cases["three_noise_paper"] = dict(copy.deepcopy(p), options={"noise_model": "paper"})
    cases["three_noise_angular"] = dict(copy.deepcopy(p), options={"noise_model": "angular"})
    cases["three_known_noise"] = dict(copy.deepcopy(p), line_noise_px=0.5)
    cases["three_known_focal"] = dict(copy.deepcopy(p), focal_px=float(cam[2]))
    cases["three_exact"] = _lines(8, "xyz", 3)[0]
    p = _lines(9, "xyz", 5, noise=0.5)[0]
    p["estimate_principal_point"] = True
    cases["three_estimate_pp"] = p
    p = _lines(10, "xyz", 3, noise=0.3)[0]
    p["estimate_principal_point"] = True
    cases["three_estimate_pp_few"] = p
    # More than 40 lines per set: the vectorised path.
    cases["three_large"] = _lines(11, "xyz", 45, noise=0.5)[0]
    cases["two_large"] = _lines(12, "xy", 42, noise=0.5)[0]
    # Edge-point lines (noise from the residuals), alone and mixed with endpoint lines.
    cases["two_edge_points"] = _edge_lines(13, "xy", 4)[0]
    cases["three_edge_points"] = _edge_lines(14, "xyz", 3)[0]
    p = _edge_lines(15, "xyz", 3)[0]
    q = _lines(15, "xyz", 3, noise=0.4)[0]
    p["lines"]["x"] = p["lines"]["x"] + q["lines"]["x"][:2]
    cases["three_mixed"] = p
    # Axis signs and a sign flip.
    p = _lines(16, "xyz", 4, noise=0.3)[0]
    p["axes"] = {"x": "Y", "y": "-X", "z": "Z"}
    cases["three_axes"] = p
    # The samples: grid, lines from the board, lens distortion, portrait, photos.
    cases["sample_board_grid"] = _load("board/board.problem.json")
    cases["sample_board_lines"] = _load("board/board_lines.problem.json")
    cases["sample_lens_grid"] = _load("board_lens/board.problem.json")
    cases["sample_lens_lines"] = _load("board_lens/board_lines.problem.json")
    cases["sample_portrait_grid"] = _load("board_portrait/board.problem.json")
    cases["sample_portrait_lines"] = _load("board_portrait/board_lines.problem.json")
    index = _load("index.json")["samples"]
    for name, entry in sorted(index.items()):
        if name.startswith("opencv_"):
            cases["sample_" + name] = _load(entry["problem"])
    # Grid with known noise and with options (no correction), and lines with lens distortion, noisy.
    g = _load("board/board.problem.json")
    cases["grid_known_noise"] = dict(copy.deepcopy(g), line_noise_px=0.3)
    cases["grid_no_correction"] = dict(copy.deepcopy(g), options={"grid_correction": False})
    cases["grid_known_focal"] = dict(copy.deepcopy(g), focal_px=1400.0)
    # Error cases (the message is recorded).
    p = _lines(17, "xy", 3)[0]
    cases["error_one_line"] = dict(p, lines={"x": p["lines"]["x"], "y": p["lines"]["y"][:1]})
    cases["error_no_size"] = {"lines": p["lines"]}
    cases["error_weighting"] = dict(p, options={"weighting": "best"})
    cases["error_one_set"] = dict(p, lines={"x": p["lines"]["x"]})
    cases["error_parallel"] = dict(p, lines={"x": p["lines"]["x"], "y": p["lines"]["x"]})
    cases["error_grid_points"] = {"image_size": [640, 480], "grid": {"points": [[1, 2]] * 3}}
    cases["error_focal"] = dict(p, focal_px=1e-9)
    return cases


def record():
    out = []
    results = {}
    for name, prob in solve_cases().items():
        case = {"name": name, "call": "solve", "input": prob}
        try:
            res = solve_problem(copy.deepcopy(prob))
            case["output"] = res
            results[name] = res
        except CalibrationError as err:
            case["error"] = str(err)
        out.append(case)
    fuse = [
        ("fuse_two", ["two_xy_noisy_estimated", "two_xy_known_focal", "two_xy_uniform"]),
        ("fuse_three", ["three_joint", "three_estimate_pp", "three_large", "three_edge_points"]),
        ("fuse_grid", ["sample_board_grid", "sample_board_lines", "grid_known_noise"]),
        ("fuse_known_noise", ["two_yz_known_noise", "three_known_noise"]),
        ("fuse_one", ["three_joint"]),
    ]
    for name, names in fuse:
        case = {"name": name, "call": "fuse", "input": names}
        try:
            case["output"] = fuse_results([copy.deepcopy(results[n]) for n in names])
        except CalibrationError as err:
            case["error"] = str(err)
        out.append(case)
    motion = [
        ("motion_three", ["three_joint", "three_noise_paper"]),
        ("motion_two", ["two_xy_exact", "two_xy_noisy_estimated"]),
        ("motion_grid", ["sample_board_grid", "sample_portrait_grid"]),
    ]
    for name, names in motion:
        case = {"name": name, "call": "motion", "input": names}
        try:
            case["output"] = relative_motion_results(*[copy.deepcopy(results[n]) for n in names])
        except CalibrationError as err:
            case["error"] = str(err)
        out.append(case)
    return out


def main():
    corpus = record()
    path = HERE / "corpus.json"
    path.write_text(json.dumps(corpus, indent=0, allow_nan=False) + "\n")
    errors = sum("error" in c for c in corpus)
    print(f"{len(corpus)} cases ({errors} errors) -> {path.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
