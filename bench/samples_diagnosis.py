"""Why Detect Lines' f differs from the hand-marked f on the OpenCV chessboard photos (issue 12, dev-only).

    python bench/samples_diagnosis.py [left04 left06 ...]     # writes bench/SAMPLES_DIAGNOSIS.md

The hand-marked problems (samples/opencv_chessboard/*.problem.json) are OpenCV's sub-pixel corners fitted as
6 corner rows and 9 corner columns; the detection finds the squares' edges, the board's outer edges and
whatever else in the room runs to the same vanishing points. Per photo this reports:

- each detected line's class, from the homography of the 9 x 6 corners (grid units -> pixels): "pattern"
  (within 0.5 px of a corner row or column), "board edge" (beyond the outermost corner line by at most 1.3
  squares and spanning at least half the board: the truncated outer squares, the paper's and the
  cardboard's edges), "other" (the rest: background, hand, clothes);
- how far each line is from being parallel to the board's axes under OpenCV's calibration of the camera
  (truth.json: f, principal point and the board's rotation): the largest distance of its edge points from
  the line through their centroid and the true vanishing point, pixels, and the angle between its fitted
  line and that line (summed up per class over the photos);
- f of the detected problem restricted to the pattern lines, to the pattern lines' edge points between
  the outermost corners (the hand-marked lines, measured by their edges instead of their corners), to
  pattern and board-edge lines, all lines, and all lines without the estimated lens;
- the difference from the hand-marked f in units of the two solves' combined standard deviation, the
  orthogonality z of each problem at the other's f and at OpenCV's f (solve_problem with focal_px given);
- how stable the hand-marked f itself is: its range when one of its 15 lines is left out, and when only
  every other row and every other column is kept (4 ways).

The samples' problems and truth files are read, never changed.
"""

from __future__ import annotations

import copy
import json
import math
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from kanatani_addon.io.png import read_png_gray  # noqa: E402
from kanatani_addon.nvector import detect_line_sets, solve_problem  # noqa: E402

CHESS = os.path.join(ROOT, "samples", "opencv_chessboard")
PHOTOS = [f"left{i:02d}" for i in (1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 12, 13, 14)]


def _homography(src, dst):
    """The 3 x 3 H with dst ~ H (src, 1) (direct linear transform, >= 4 points)."""
    rows = []
    for (x, y), (u, v) in zip(src, dst, strict=True):
        rows.append([x, y, 1, 0, 0, 0, -u * x, -u * y, -u])
        rows.append([0, 0, 0, x, y, 1, -v * x, -v * y, -v])
    return np.linalg.svd(np.array(rows))[2][-1].reshape(3, 3)


def _apply(H, p):
    q = np.c_[p, np.ones(len(p))] @ H.T
    return q[:, :2] / q[:, 2:]


def classify(points, H, n_inner):
    """(class, axis 'i' | 'j', grid coordinate, mask (K,) of the points between the outermost corners along
    the line) of one detected line's edge points (K, 2), pixels; H maps grid coordinates (i, j) of the
    inner corners to pixels; n_inner = (9, 6)."""
    B = _apply(np.linalg.inv(H), points)
    c = int(np.argmin(B.std(axis=0)))  # the grid coordinate that is constant along the line
    val = float(B[:, c].mean())
    n_c, n_o = n_inner[c], n_inner[1 - c]
    r = round(val)
    Q = B.copy()
    Q[:, c] = r
    # signed offset from the corner line at the nearest integer coordinate, pixels, at each edge point
    off = float(np.abs(np.linalg.norm(_apply(H, Q) - points, axis=1)).mean())
    span = float(np.ptp(B[:, 1 - c]))
    if 0 <= r <= n_c - 1 and off < 0.5:
        kind = "pattern"
    elif (-1.3 <= val < 0 or n_c - 1 < val <= n_c + 0.3) and span >= 0.5 * (n_o - 1):
        kind = "board edge"
    else:
        kind = "other"
    along = B[:, 1 - c]
    return kind, "ij"[c], val, (along >= 0.0) & (along <= n_o - 1)


def truth_offset(points, truth):
    """(largest distance (px) of the edge points from the line through their centroid and the nearer of
    the board's two true vanishing points (OpenCV's f, principal point and rotation), the angle (degrees)
    between the points' total-least-squares line and that line)."""
    R = np.asarray(truth["rotation"], dtype=float)
    f, pp = float(truth["focal_px"]), np.asarray(truth["principal_point"], dtype=float)
    c = points.mean(axis=0)
    u = np.linalg.svd(points - c)[2][0]
    best = (math.inf, math.inf)
    for a in (0, 1):
        d = R[a]
        v = np.array([pp[0] * d[2] + f * d[0], pp[1] * d[2] + f * d[1], d[2]])  # homogeneous pixels
        w = v[:2] - c * v[2]
        w = w / np.linalg.norm(w)
        dist = np.abs((points - c) @ np.array([-w[1], w[0]]))
        angle = math.degrees(math.asin(min(1.0, abs(float(u[0] * w[1] - u[1] * w[0])))))
        best = min(best, (float(dist.max()), angle))
    return best


def _f(prob):
    r = solve_problem(prob)
    return r["focal_px"], float(r.get("focal_std_px") or 0.0)


def _subset(prob, keep):
    q = copy.deepcopy(prob)
    for k in q["lines"]:
        q["lines"][k] = [ln for ln, ok in zip(prob["lines"][k], keep[k], strict=True) if ok]
    return q


def diagnose(name):
    with open(os.path.join(CHESS, name + ".problem.json")) as fh:
        marked = json.load(fh)
    with open(os.path.join(CHESS, name + ".truth.json")) as fh:
        truth = json.load(fh)
    C = np.asarray(truth["corners_px"], dtype=float)
    nx, ny = truth["board_inner_corners"]
    grid = np.array([(i, j) for j in range(ny) for i in range(nx)], dtype=float)
    H = _homography(grid, C)
    fm, sm = _f(marked)
    prob = detect_line_sets(read_png_gray(os.path.join(CHESS, name + ".png")), marked["principal_point"])
    fd, sd = _f(prob)
    lines, kinds, inside = [], {}, copy.deepcopy(prob)
    for k, L in prob["lines"].items():
        kinds[k], inside["lines"][k] = [], []
        for ln in L:
            P = np.asarray(ln["edge_points"], dtype=float)
            e = np.asarray(ln["endpoints"], dtype=float)
            kind, axis, val, within = classify(P, H, (nx, ny))
            kinds[k].append(kind)
            if kind == "pattern" and within.sum() >= 3:
                inside["lines"][k].append({"edge_points": P[within].tolist(), "endpoints": ln["endpoints"]})
            length = float(np.linalg.norm(e[2:] - e[:2]))
            lines.append((k, kind, axis, val, length, *truth_offset(P, truth)))
    sub = {}
    for label, ok in (("pattern", {"pattern"}), ("pattern + board edge", {"pattern", "board edge"})):
        try:
            sub[label] = _f(_subset(prob, {k: [x in ok for x in v] for k, v in kinds.items()}))
        except Exception as err:  # noqa: BLE001 - a subset may not solve (one line in a set)
            sub[label] = str(err)
    try:
        sub["pattern, between the corners"] = _f(inside)
    except Exception as err:  # noqa: BLE001
        sub["pattern, between the corners"] = str(err)
    no_lens = copy.deepcopy(prob)
    no_lens.pop("lens_distortion", None)
    sub["all, no lens"] = _f(no_lens)
    ft = float(truth["focal_px"])

    def z_at(problem, f):
        q = copy.deepcopy(problem)
        q["focal_px"] = f
        return float(solve_problem(q)["orthogonality_z"])

    loo, halves = [], []
    for k in marked["lines"]:
        for i in range(len(marked["lines"][k])):
            q = copy.deepcopy(marked)
            del q["lines"][k][i]
            loo.append(_f(q)[0] / fm - 1)
    for a in (0, 1):
        for b in (0, 1):
            q = copy.deepcopy(marked)
            q["lines"]["x"], q["lines"]["y"] = marked["lines"]["x"][a::2], marked["lines"]["y"][b::2]
            halves.append(_f(q)[0] / fm - 1)
    return {
        "name": name,
        "f_marked": (fm, sm),
        "f_detected": (fd, sd),
        "f_truth": ft,
        "sets": prob["detection"]["sets"],
        "lens_k1": (prob.get("lens_distortion") or {}).get("k1"),
        "lines": lines,
        "subsets": sub,
        "z_marked_at_fd": z_at(marked, fd),
        "z_detected_at_fm": z_at(prob, fm),
        "z_at_truth": (z_at(marked, ft), z_at(prob, ft)),
        "marked_loo": (min(loo), max(loo)),
        "marked_halves": (min(halves), max(halves)),
    }


def markdown(rows):
    L = ["# Detect Lines on the OpenCV chessboard photos: detected vs hand-marked f\n"]
    L.append(
        "Generated by `python bench/samples_diagnosis.py`. Marked: the corner rows and columns "
        "(samples/opencv_chessboard/*.problem.json); detected: `detect_line_sets` with the defaults; truth: "
        "OpenCV's calibration (f 535.9 px). 'diff / sd' is (f_det - f_marked) / sqrt(sd_det^2 + "
        "sd_marked^2). 'z at other f': the orthogonality z of the marked lines at the detected f and of the "
        "detected lines at the marked f. Line classes and 'max off true VP' as in the module docstring.\n"
    )
    L.append(
        "| photo | f marked | marked f, one line left out / every other line | f detected | diff | diff / sd "
        "| z at other f (marked, detected) | z at OpenCV's f (marked, detected) | f pattern lines "
        "| f pattern, between the corners | f pattern + board edge | f all, no lens | lens k1 "
        "| lines: pattern / board edge / other | max off true VP px (pattern, board edge, other) "
        "| marked vs truth | detected vs truth |"
    )
    L.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        fm, sm = r["f_marked"]
        fd, sd = r["f_detected"]
        ft = r["f_truth"]

        def cell(v, fm=fm):
            if isinstance(v, str):
                return "fail"
            return f"{v[0]:.1f} ({100 * (v[0] / fm - 1):+.2f}%)"

        counts, worst = [], []
        for kind in ("pattern", "board edge", "other"):
            sel = [ln for ln in r["lines"] if ln[1] == kind]
            counts.append(str(len(sel)))
            worst.append(f"{max(ln[5] for ln in sel):.2f}" if sel else "-")
        k1 = "" if r["lens_k1"] is None else f"{r['lens_k1']:.4f}"
        lo, hi = r["marked_loo"]
        h0, h1 = r["marked_halves"]
        L.append(
            f"| {r['name']} | {fm:.1f} ± {sm:.1f} | {100 * lo:+.2f}..{100 * hi:+.2f}% / "
            f"{100 * h0:+.2f}..{100 * h1:+.2f}% | {fd:.1f} ± {sd:.1f} | {100 * (fd / fm - 1):+.2f}% | "
            f"{(fd - fm) / math.hypot(sm, sd):+.2f} | "
            f"{r['z_marked_at_fd']:.2f}, {r['z_detected_at_fm']:.2f} | "
            f"{r['z_at_truth'][0]:.2f}, {r['z_at_truth'][1]:.2f} | {cell(r['subsets']['pattern'])} | "
            f"{cell(r['subsets']['pattern, between the corners'])} | "
            f"{cell(r['subsets']['pattern + board edge'])} | "
            f"{cell(r['subsets']['all, no lens'])} | {k1} | {' / '.join(counts)} | {', '.join(worst)} | "
            f"{100 * (fm / ft - 1):+.2f}% | {100 * (fd / ft - 1):+.2f}% |"
        )
    L.append("")
    L.append(
        "Angle between each detected line (at least 100 px long) and the direction to OpenCV's vanishing "
        "point from its centroid, by class, over these photos:\n"
    )
    L.append("| class | lines | median deg | RMS deg |")
    L.append("|---|---|---|---|")
    for kind in ("pattern", "board edge", "other"):
        a = np.array([ln[6] for r in rows for ln in r["lines"] if ln[1] == kind and ln[4] >= 100.0])
        if len(a):
            L.append(f"| {kind} | {len(a)} | {np.median(a):.3f} | {math.sqrt(float(np.mean(a * a))):.3f} |")
    L.append("")
    for r in rows:
        L.append(f"## {r['name']}: sets {r['sets']}\n")
        L.append("| set | class | grid line | length px | max off true VP px | angle to true VP deg |")
        L.append("|---|---|---|---|---|---|")
        for k, kind, axis, val, length, off, ang in r["lines"]:
            L.append(f"| {k} | {kind} | {axis} = {val:.2f} | {length:.0f} | {off:.2f} | {ang:.3f} |")
        L.append("")
    return "\n".join(L) + "\n"


def main(argv=None):
    names = (argv if argv is not None else sys.argv[1:]) or PHOTOS
    rows = []
    for n in names:
        rows.append(diagnose(n))
        print(n, "done", flush=True)
    out = os.path.join(HERE, "SAMPLES_DIAGNOSIS.md")
    with open(out, "w") as fh:
        fh.write(markdown(rows))
    print("wrote", out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
