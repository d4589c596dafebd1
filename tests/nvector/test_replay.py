# SPDX-License-Identifier: GPL-3.0-or-later
"""Replay the fixed corpus recorded before the problem.py split (tests/nvector/replay/make_corpus.py).

Every case is re-run through the public API (solve_problem, fuse_results, relative_motion_results) and must
give the recorded output: the same keys, strings and error messages, and every number within 1e-12
relative (with an absolute floor of 1e-12 for values near zero).

The only exceptions are the values that the single Student-t / chi-square quantile of nvector/stats.py
changed on purpose (CHANGED below): where the old copies of a quantile disagreed, the exact one was kept.
Those values are compared to QUANTILE_REL instead, so that an unrelated change there still fails.
"""

import copy
import json
import math
import pathlib

import pytest

from kanatani_addon.nvector import CalibrationError, fuse_results, relative_motion_results, solve_problem

CORPUS = pathlib.Path(__file__).resolve().parent / "replay" / "corpus.json"
REL = 1e-12
ABS = 1e-12

# (case, path prefix) -> why it moved. A path is the key path into the output joined by "/", list
# indices included; a prefix covers everything below it.
_T = (
    "focal_ci95_px: the two-sided 95% Student-t quantile is now exact (stats.t_quantile); problem.py and "
    "grid.py used the Cornish-Fisher expansion in 1/dof (0.2% off at dof 3, ~1e-12 at dof 100)"
)
_CHI2_90 = (
    "the 90% chi-square point of the orthogonality misfit (set_overdispersion phi) is now exact; noise.py "
    "used Wilson-Hilferty (~1% off at low dof), which widened the covariances by a slightly different phi"
)
CHANGED = {
    **{
        (case, "focal_ci95_px"): _T
        for case in (
            "two_xy_noisy_estimated",
            "two_xy_uniform",
            "three_joint",
            "three_paper_pair",
            "three_noise_paper",
            "three_noise_angular",
            "three_estimate_pp",
            "three_estimate_pp_few",
            "two_large",
            "two_edge_points",
            "three_mixed",
            "three_axes",
            "sample_opencv_left01",
            "sample_opencv_left02",
            "sample_opencv_left04",
            "sample_opencv_left05",
            "sample_opencv_left06",
            "sample_opencv_left07",
            "sample_opencv_left11",
            "sample_opencv_left12",
            "fuse_three",
        )
    },
    **{
        ("three_known_focal", prefix): _CHI2_90
        for prefix in (
            "vanishing_points/x/covariance",
            "vanishing_points/y/covariance",
            "vanishing_points/z/covariance",
            "noise_model/interval_dof",
            "noise_model/set_overdispersion",
            "camera_position_std",
            "camera_distance_std",
            "rotation_std_deg",
        )
    },
}
# How far a listed value may move: the old quantile approximations were within 1% of the exact ones.
QUANTILE_REL = 1e-2
# Values that are ratios of rounding-level numbers on noise-free marks (the deviation from 90 degrees and its
# standard deviation are both ~1e-13 there), compared to an absolute tolerance: the lens path's vectorised
# undistortion (distortion.MarkTable, issue 13 item 8) rounds differently from the per-line one it replaced.
ROUNDING = {
    ("sample_lens_grid", "orthogonality_z"): "noise-free lens sample: 1e-13 degrees over its 1e-13 sd",
    ("sample_lens_lines", "orthogonality_z"): "noise-free lens sample: 1e-13 degrees over its 1e-13 sd",
}
ROUNDING_ABS = 5.0
# Entries added after the recording (issue 11, nvector/line_test.py): every line tested against its set's
# vanishing point, and the known noise level checked against the lines' scatter. They are new outputs, so
# they are left out of the comparison; tests/nvector/test_line_test.py checks them.
ADDED = {
    "line_tests": "issue 11: the per-line tests",
    "noise_model/line_misfit": "issue 11: the lines' residual under a known noise level",
    "noise_model/line_misfit_dof": "issue 11: its degrees of freedom",
    "noise_model/line_noise_inflation": "issue 11: 1 unless that residual is beyond its 99% point",
}


# Cases whose known noise level (given, or measured from edge points) is too small for the lines' scatter
# about their vanishing points (beyond the 99% point): since issue 11 every uncertainty uses the lines' own
# level there (line_test.known_noise_scale), so they are checked for that instead of against the recording.
INFLATED = {
    "two_yz_known_noise": "the given 0.5 px is too small for these marks",
    "sample_opencv_left07": "the edge-point noise (snapped corners) is smaller than the lines' scatter",
}


def _check_inflated(want, got):
    """The estimates as recorded, the uncertainties wider (never narrower), and the reason recorded."""
    found = []
    if not math.isclose(want["focal_px"], got["focal_px"], rel_tol=REL, abs_tol=ABS):
        found.append(f"focal_px: {want['focal_px']!r} != {got['focal_px']!r}")
    if not got["noise_model"].get("line_noise_inflation", 1.0) > 1.0:
        found.append("the known noise level was not replaced")
    (lo0, hi0), (lo1, hi1) = want["focal_ci95_px"], got["focal_ci95_px"]
    if not (lo1 < lo0 and hi1 > hi0 and got["focal_std_px"] > want["focal_std_px"]):
        found.append(f"focal_ci95_px {got['focal_ci95_px']} is not wider than {want['focal_ci95_px']}")
    if not any("more than the known noise allows" in w for w in got["warnings"]):
        found.append("no warning about the known noise level")
    return found


def _without_added(output):
    out = dict(output)
    out.pop("line_tests", None)
    if isinstance(out.get("noise_model"), dict):
        out["noise_model"] = {k: v for k, v in out["noise_model"].items() if f"noise_model/{k}" not in ADDED}
    return out


def _cases():
    return json.loads(CORPUS.read_text())


def _run(case, outputs):
    call = case["call"]
    if call == "solve":
        return solve_problem(copy.deepcopy(case["input"]))
    inputs = [copy.deepcopy(outputs[name]) for name in case["input"]]
    if call == "fuse":
        return fuse_results(inputs)
    if call == "motion":
        return relative_motion_results(*inputs)
    raise AssertionError(f"unknown call {call!r}")


def _changed(name, path):
    return any(c == name and (path == p or path.startswith(p + "/")) for c, p in CHANGED)


def _compare(name, path, want, got, problems):
    if isinstance(want, dict):
        if not isinstance(got, dict) or set(want) != set(got):
            keys = sorted(got) if isinstance(got, dict) else got
            problems.append(f"{path or '<root>'}: keys {sorted(want)} != {keys!r}")
            return
        for k in want:
            _compare(name, f"{path}/{k}" if path else k, want[k], got[k], problems)
    elif isinstance(want, list):
        if not isinstance(got, (list, tuple)) or len(want) != len(got):
            problems.append(f"{path}: {want!r} != {got!r}")
            return
        for i, (a, b) in enumerate(zip(want, got, strict=True)):
            _compare(name, f"{path}/{i}", a, b, problems)
    elif isinstance(want, bool) or want is None or isinstance(want, str):
        if want != got:
            problems.append(f"{path}: {want!r} != {got!r}")
    elif isinstance(want, (int, float)):
        if isinstance(got, bool) or not isinstance(got, (int, float)):
            problems.append(f"{path}: {want!r} != {got!r}")
            return
        rel = QUANTILE_REL if _changed(name, path) else REL
        floor = ROUNDING_ABS if (name, path) in ROUNDING else ABS
        if not math.isclose(want, got, rel_tol=rel, abs_tol=floor):
            problems.append(
                f"{path}: {want!r} != {got!r} (rel {abs(want - got) / max(abs(want), 1e-300):.2e})"
            )
    else:
        problems.append(f"{path}: unexpected recorded type {type(want).__name__}")


def test_replay_corpus_matches_the_recording():
    cases = _cases()
    assert len(cases) >= 50
    outputs = {}
    problems = {}
    for case in cases:
        name = case["name"]
        try:
            got = _run(case, outputs)
        except CalibrationError as err:
            if "error" not in case:
                problems[name] = [f"raised {err}"]
            elif str(err) != case["error"]:
                problems[name] = [f"message {str(err)!r} != {case['error']!r}"]
            continue
        if "error" in case:
            problems[name] = [f"expected the error {case['error']!r}"]
            continue
        found = []
        if name in INFLATED:
            found = _check_inflated(case["output"], json.loads(json.dumps(got)))
        else:
            _compare(name, "", case["output"], _without_added(json.loads(json.dumps(got))), found)
        if found:
            problems[name] = found[:8]
        # Later fuse/motion cases take the recorded outputs, so that one change is reported once.
        outputs[name] = case["output"]
    assert not problems, "\n".join(f"{n}: " + "; ".join(p) for n, p in problems.items())


@pytest.mark.parametrize("case, prefix", sorted(CHANGED))
def test_listed_quantile_changes_still_exist(case, prefix):
    """Every entry of CHANGED names a case and a value that exist (the list does not go stale)."""
    names = {c["name"]: c for c in _cases()}
    assert case in names
    node = names[case]["output"]
    for part in prefix.split("/"):
        node = node[int(part)] if isinstance(node, list) else node[part]
