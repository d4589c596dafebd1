# SPDX-License-Identifier: GPL-3.0-or-later
"""Which stage of the line-set detection failed, per York Urban photo (dev-only diagnosis, issue 12).

    python bench/york_detect_stages.py                    # both halves, seed 0
    python bench/york_detect_stages.py P1040822 --seed 3  # some photos

For each photo: the final |df| (segments.py + segment_chains.py + line_sets.py, then solve_problem), and
the clustering's frame against the dataset's ground-truth frame (gt_directions_camera at the true f),
both scored by line_sets' own MSAC score (step 3, with the prior), in the first pass and, when a lens was
found, in the lens pass (step 6c):
- "search": the ground-truth frame scores higher than the chosen one (the sampling or the refinement did
  not find it);
- "score": the chosen frame scores higher (a wrong frame that fits the segments better: contaminating
  edges, near-ties);
- "sets/solve": the chosen frame is within 1.5 degrees of the truth on every axis (the error comes after
  the clustering: a set dropped, the outlier test, a weakly determined f).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for p in (HERE, ROOT):
    if p not in sys.path:
        sys.path.insert(0, p)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from kanatani_addon.nvector import CalibrationError, solve_problem  # noqa: E402
from kanatani_addon.nvector import line_sets as LS  # noqa: E402
from kanatani_addon.nvector.segment_chains import chain_segments  # noqa: E402
from kanatani_addon.nvector.segments import detect_segments  # noqa: E402

YORK = os.path.join(os.path.dirname(ROOT), "shared", "datasets", "york_urban_train")


def _gray(path):
    from PIL import Image  # dev-only

    from kanatani_addon.nvector.edges import luminance

    return luminance(np.asarray(Image.open(path).convert("RGB"))).astype(np.float32)


def _frame_report(work, gt, f_true):
    """(chosen score, ground-truth score, max axis error in degrees) of work's clustering."""
    _, _, _, scoring, prior, _ = work._refine_with
    phig = np.array([f_true / work.s])
    s_gt = float(LS._score(gt[None], phig, *scoring)[0] * prior(phig)[0])
    D, _ = work.frame
    err = np.degrees(np.arccos(np.clip(np.abs(D @ gt.T).max(axis=1), -1.0, 1.0)))
    return work.cluster_score, s_gt, float(err.max())


def _verdict(chosen, s_gt, err):
    if err <= 1.5:
        return "sets/solve"
    return "search" if s_gt > chosen else "score"


def diagnose(path, seed=0):
    with open(path) as fh:
        d = json.load(fh)
    gray = _gray(path[:-5] + ".jpg")
    segs = chain_segments(detect_segments(gray), gray)
    size, pp, f_true = (d["width"], d["height"]), d["principal_point"], float(d["focal_px"])
    gt = np.asarray(d["gt_directions_camera"], dtype=float)
    if np.linalg.det(gt) < 0:
        gt[2] *= -1.0
    row = {"name": d["name"]}
    try:
        prob = LS.line_sets_from_segments(segs, size, pp, seed=seed)
        row["df"] = solve_problem(prob)["focal_px"] - f_true
        row["sets"] = prob["detection"]["sets"]
    except CalibrationError as err:
        row["error"] = str(err)
    w = LS._Work(segs, size, pp, None, LS._options({"seed": seed}))
    w.cluster()
    row["first"] = _frame_report(w, gt, f_true) + (w.phi * w.s,)
    try:
        w.make_sets()
        w.estimate_lens()
        if w.lam != 0.0:
            w2 = w.relens()
            row["lens"] = _frame_report(w2, gt, f_true) + (w2.phi * w2.s,)
    except CalibrationError:
        pass
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    paths = sorted(glob.glob(os.path.join(YORK, "*", "*.json")))
    if not paths:
        print(f"York Urban not found at {YORK}")
        return 0
    if args.names:
        paths = [p for p in paths if os.path.basename(p)[:-5] in args.names]
    print("| photo | df px | sets | pass | f chosen | score chosen | score truth | axis error deg | verdict")
    print("|---|---|---|---|---|---|---|---|---")
    for path in paths:
        r = diagnose(path, args.seed)
        df = f"{r['df']:+.1f}" if "df" in r else "error"
        sets = ", ".join(f"{k} {v}" for k, v in r.get("sets", {}).items())
        for key in ("first", "lens"):
            if key in r:
                s_ch, s_gt, err, f_ch = r[key]
                print(
                    f"| {r['name']} | {df} | {sets} | {key} | {f_ch:.0f} | {s_ch:.0f} | {s_gt:.0f} "
                    f"| {err:.1f} | {_verdict(s_ch, s_gt, err)}"
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
