# SPDX-License-Identifier: GPL-3.0-or-later
"""Real photos: York Urban (training half), hand-labelled segments in three Manhattan groups.

With the known principal point, the best pair of groups chosen by the smallest reported focal_std_px must
give a median |f error| <= 14 px (fSpy's two-longest-segments method: ~60-80 px); so must the joint three
groups. The dataset is academic and read from ../shared; skipped when absent.

Coverage of the 95% intervals: the per-set directions scatter about the truth by ~0.7 deg, five times the
line noise sigma, and that error is common to all lines of a set (lens distortion, a calibration that the
lines do not quite agree with), so residuals about each vanishing point cannot show it. A pair of sets
has no redundancy to detect it (its interval covers the truth in ~43%); three sets have two degrees of
freedom of orthogonality misfit, from which noise_model.set_overdispersion widens the interval (~75%
coverage instead of ~45% with options.noise_model "paper").
"""

import glob
import json
from pathlib import Path

import numpy as np
import pytest

from kanatani_addon.nvector import CalibrationError, solve_problem

ROOT = Path(__file__).resolve().parents[2].parent / "shared" / "datasets" / "york_urban_train"
pytestmark = [
    pytest.mark.shared,
    pytest.mark.skipif(not ROOT.is_dir(), reason="../shared/datasets/york_urban_train is absent"),
]
NAMES = {1: "x", 2: "y", 3: "z"}


def _images():
    for path in sorted(glob.glob(str(ROOT / "*" / "*.json"))):
        with open(path, encoding="utf-8") as fh:
            yield json.load(fh)


def _groups(d):
    S = np.array(d["segments"], dtype=float)
    return {g: S[S[:, 4] == g, :4] for g in (1, 2, 3)}


def test_york_urban_median_focal_error():
    best, joint, covered, joint_covered = [], [], [], []
    for d in _images():
        groups = _groups(d)
        base = {"image_size": [d["width"], d["height"]], "principal_point": d["principal_point"]}
        cands = []
        for a, b in ((1, 2), (1, 3), (2, 3)):
            if len(groups[a]) < 2 or len(groups[b]) < 2:
                continue
            prob = dict(base, lines={NAMES[a]: groups[a].tolist(), NAMES[b]: groups[b].tolist()})
            try:
                res = solve_problem(prob)
            except CalibrationError:
                continue  # e.g. a vanishing point at infinity: f undetermined from that pair
            cands.append((res["focal_std_px"], res["focal_px"], res["focal_ci95_px"]))
        assert cands, d["name"]
        pick = min(cands)
        best.append(abs(pick[1] - d["focal_px"]))
        covered.append(pick[2][0] <= d["focal_px"] <= pick[2][1])
        prob = dict(base, lines={NAMES[g]: groups[g].tolist() for g in (1, 2, 3) if len(groups[g]) >= 2})
        res = solve_problem(prob)
        joint.append(abs(res["focal_px"] - d["focal_px"]))
        joint_covered.append(res["focal_ci95_px"][0] <= d["focal_px"] <= res["focal_ci95_px"][1])
    assert len(best) == 51
    print(
        f"\nYork Urban: best pair median |f error| {np.median(best):.2f} px, "
        f"joint three groups {np.median(joint):.2f} px (51 images); 95% intervals cover the truth in "
        f"{100 * np.mean(covered):.0f}% (best pair) and {100 * np.mean(joint_covered):.0f}% (joint)"
    )
    assert np.median(best) <= 14.0
    assert np.median(joint) <= 14.0
    assert np.mean(joint_covered) >= 0.65
