# SPDX-License-Identifier: GPL-3.0-or-later
"""Detect Lines of two source trees side by side on the York Urban photos: the same results, and the time.

A speed change to the detection (segments.py, segment_chains.py, line_sets.py, the solver) should leave
its results as they are. This script runs ``detect_line_sets`` of two trees (each a checkout with a
``kanatani_addon/nvector`` package, e.g. main and a branch) in one process, photo by photo and
alternating, and reports

- whether the returned problems are identical (every number bit for bit, the detection entry without its
  time_s) and the focal lengths that ``solve_problem`` gives for them agree to 1e-9 relative, per seed;
- the process (CPU) time per photo of each stage, median over the photos of the fastest of ``--reps``
  runs of each tree (the machine may be shared: CPU time, the best of a few runs, and A and B
  interleaved keep the comparison fair).

The two packages are copied to a temporary directory under other names (nvector has relative imports
only), so that both load in one process. York Urban is academic data: it is read where bench/detect.py
reads it (../shared), and the script stops with a message when it is absent.

    python bench/detect_ab.py /work/main . --seeds 0 1 --reps 2
"""

from __future__ import annotations

import argparse
import functools
import importlib
import os
import shutil
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

from detect import YORK, _read_jpg_gray, york_photos  # noqa: E402
from real import york_case  # noqa: E402


def _load(tree, name, tmp):
    """The tree's kanatani_addon/nvector package, imported as the top-level package ``name``."""
    src = os.path.join(os.path.abspath(tree), "kanatani_addon", "nvector")
    shutil.copytree(src, os.path.join(tmp, name), ignore=shutil.ignore_patterns("__pycache__"))
    return importlib.import_module(name)


def _instrument(pkg, acc):
    """Wrap the stages of one package so that their process time adds up in acc (label -> seconds)."""

    def wrap(owner, attr, label):
        f = getattr(owner, attr)

        @functools.wraps(f)
        def timed(*a, **k):
            t = time.process_time()
            try:
                return f(*a, **k)
            finally:
                acc[label] = acc.get(label, 0.0) + time.process_time() - t

        setattr(owner, attr, timed)

    mod = {m: importlib.import_module(f"{pkg.__name__}.{m}") for m in ("segments", "segment_chains")}
    ls = importlib.import_module(f"{pkg.__name__}.line_sets")
    solve = importlib.import_module(f"{pkg.__name__}.problem.solve")
    wrap(mod["segments"], "detect_segments", "segments")
    wrap(mod["segment_chains"], "chain_segments", "chains")
    wrap(ls, "line_sets_from_segments", "line sets")
    wrap(solve, "_solve_pinhole", "solves inside")
    wrap(ls._Work, "cluster", "clustering")
    wrap(ls._Work, "make_sets", "make_sets")
    return ls.detect_line_sets, importlib.import_module(pkg.__name__).solve_problem


def _first_difference(a, b, path="problem"):
    """Where two problem dicts first differ (exact equality of every value and type), or None."""
    if isinstance(a, dict) and isinstance(b, dict):
        if list(a) != list(b):
            return f"{path}: keys {sorted(a)} != {sorted(b)}"
        for k in a:
            d = _first_difference(a[k], b[k], f"{path}/{k}")
            if d:
                return d
        return None
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        if len(a) != len(b):
            return f"{path}: length {len(a)} != {len(b)}"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            d = _first_difference(x, y, f"{path}[{i}]")
            if d:
                return d
        return None
    if type(a) is not type(b) or not (a == b or (a != a and b != b)):
        return f"{path}: {a!r} != {b!r}"
    return None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("tree_a", help="a checkout (e.g. main)")
    ap.add_argument("tree_b", help="another checkout (e.g. this branch)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument(
        "--reps", type=int, default=2, help="runs of each tree per photo and seed, the fastest counts"
    )
    ap.add_argument("--limit", type=int, default=None, help="the first N photos only")
    args = ap.parse_args(argv)
    if not os.path.isdir(YORK):
        sys.exit(f"York Urban is not at {YORK} (bench/detect.py's YORK).")
    paths = list(york_photos(second=False)) + list(york_photos(second=True))
    paths = paths[: args.limit]
    tmp = tempfile.mkdtemp(prefix="detect_ab_")
    sys.path.insert(0, tmp)
    acc = {}
    runs = {}
    for tag, tree in (("A", args.tree_a), ("B", args.tree_b)):
        runs[tag] = _instrument(_load(tree, f"nv_ab_{tag.lower()}", tmp), acc)
    times = {"A": {}, "B": {}}
    differ = 0
    if paths:  # a first run of each (imports, caches) outside the times
        case = york_case(paths[0])
        gray = _read_jpg_gray(os.path.join(os.path.dirname(paths[0]), case["name"] + ".jpg"))
        for tag in "AB":
            runs[tag][0](gray, principal_point=list(case["pp"]), seed=args.seeds[0])
    for path in paths:
        case = york_case(path)
        gray = _read_jpg_gray(os.path.join(os.path.dirname(path), case["name"] + ".jpg"))
        pp = list(case["pp"])
        for seed in args.seeds:
            best, out = {}, {}
            for r in range(args.reps):
                for tag in "AB" if r % 2 == 0 else "BA":
                    acc.clear()
                    t = time.process_time()
                    try:
                        prob = runs[tag][0](gray, principal_point=pp, seed=seed)
                        prob["detection"].pop("time_s", None)
                        res = ("ok", prob)
                    except Exception as err:  # a CalibrationError: both trees must raise the same one
                        res = ("error", f"{type(err).__name__}: {err}")
                    acc["total"] = time.process_time() - t
                    out[tag] = res
                    if tag not in best or acc["total"] < best[tag]["total"]:
                        best[tag] = dict(acc)
            for tag in "AB":
                for stage, v in best[tag].items():
                    times[tag].setdefault(stage, []).append(v)
            why = None
            if out["A"][0] != out["B"][0]:
                why = f"A {out['A'][0]}, B {out['B'][0]}"
            elif out["A"][0] == "error":
                why = None if out["A"][1] == out["B"][1] else f"{out['A'][1]} != {out['B'][1]}"
            else:
                why = _first_difference(out["A"][1], out["B"][1])
                if why is None:
                    fa = runs["A"][1](out["A"][1])["focal_px"]
                    fb = runs["B"][1](out["B"][1])["focal_px"]
                    if abs(fa - fb) > 1e-9 * abs(fa):
                        why = f"focal_px {fa!r} != {fb!r}"
            if why:
                differ += 1
                print(f"{case['name']} seed {seed}: differs: {why}")
    n = len(paths) * len(args.seeds)
    print(f"{n} detections (photos x seeds): {differ} differ")
    stages = sorted(times["A"], key=lambda s: -float(np.median(times["A"][s])))
    print(f"{'stage':<16} {'A median s':>11} {'B median s':>11} {'B - A':>9}   (means A, B)")
    for s in stages:
        a = np.array(times["A"][s] + [0.0] * (n - len(times["A"][s])))
        b = np.array(times["B"].get(s, []) + [0.0] * (n - len(times["B"].get(s, []))))
        print(
            f"{s:<16} {np.median(a):11.4f} {np.median(b):11.4f} {np.median(b) - np.median(a):+9.4f}"
            f"   ({a.mean():.4f}, {b.mean():.4f})"
        )
    shutil.rmtree(tmp, ignore_errors=True)
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
