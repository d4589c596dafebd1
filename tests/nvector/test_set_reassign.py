# SPDX-License-Identifier: GPL-3.0-or-later
"""The sets formed again with the long segments they lost (nvector/set_reassign.py)."""

import json
from pathlib import Path

import numpy as np

from kanatani_addon.io.png import read_png_gray
from kanatani_addon.nvector import detect_line_sets, set_reassign

REPO = Path(__file__).resolve().parents[2]
CHESS = REPO / "samples" / "opencv_chessboard"


def _homography(src, dst):
    rows = []
    for (x, y), (u, v) in zip(src, dst, strict=True):
        rows.append([x, y, 1, 0, 0, 0, -u * x, -u * y, -u])
        rows.append([0, 0, 0, x, y, 1, -v * x, -v * y, -v])
    return np.linalg.svd(np.array(rows, dtype=float))[2][-1].reshape(3, 3)


def _board_lines_found(name, **options):
    """{set name: sorted board grid lines ('i', k) or ('j', k) found}: a detected line is the board's corner
    column i = k (or row j = k) when its edge points lie within 0.5 px of the line through those corners
    (OpenCV's corners in the sample's truth file, mapped by their homography)."""
    truth = json.loads((CHESS / f"{name}.truth.json").read_text())
    marked = json.loads((CHESS / f"{name}.problem.json").read_text())
    nx, ny = truth["board_inner_corners"]
    grid = np.array([(i, j) for j in range(ny) for i in range(nx)], dtype=float)
    H = _homography(grid, np.asarray(truth["corners_px"], dtype=float))
    Hi = np.linalg.inv(H)
    prob = detect_line_sets(read_png_gray(CHESS / f"{name}.png"), marked["principal_point"], **options)
    found = {}
    for k, lines in prob["lines"].items():
        for ln in lines:
            P = np.asarray(ln["edge_points"], dtype=float)
            B = np.c_[P, np.ones(len(P))] @ Hi.T
            B = B[:, :2] / B[:, 2:]
            c = int(np.argmin(B.std(axis=0)))
            r = int(round(float(B[:, c].mean())))
            if not 0 <= r <= (nx, ny)[c] - 1:
                continue
            Q = B.copy()
            Q[:, c] = r
            Qp = np.c_[Q, np.ones(len(Q))] @ H.T
            if np.abs(np.linalg.norm(Qp[:, :2] / Qp[:, 2:] - P, axis=1)).mean() < 0.5:
                found.setdefault(k, set()).add(("ij"[c], r))
    return {k: sorted(v) for k, v in found.items()}


def test_board_columns_lost_by_the_frame_come_back():
    """OpenCV's left01: all nine corner columns and all six rows of the board are lines of the two sets.
    The room's verticals once bent the clustering's frame so that without the reassignment the columns
    i = 0..4 (225-245 px lines) were in no set; since step 4 of line_sets climbs to the score's maximum
    the frame keeps them itself (at every seed 0-3), and the reassignment keeps them too."""
    columns = [("i", k) for k in range(9)]
    rows = [("j", k) for k in range(6)]
    assert _board_lines_found("left01") == {"x": rows, "z": columns}
    for seed in range(4):
        assert _board_lines_found("left01", reassign=False, seed=seed) == {"x": rows, "z": columns}


class _FakeWork:
    """The attributes of line_sets' _Work that reassign() reads before it decides to form the sets again."""

    def __init__(self, mid, t, half, s=640.0):
        self.mid, self.t, self.half = np.asarray(mid, float), np.asarray(t, float), np.asarray(half, float)
        self.L = 2.0 * self.half
        self.s = s
        self.usable = np.arange(len(self.L))
        self.spare = []
        self.opt = {"inlier_px": 1.0}
        self.lam = 0.0
        self.pts_all = self.pts_photo = []


def _result(names_axes, focal_px=640.0):
    return {
        "rotation": np.eye(3).tolist(),
        "focal_px": focal_px,
        "vanishing_points": {k: {"axis": "+" + a} for k, a in names_axes},
    }


def test_three_sets_are_left_as_they_are():
    work = _FakeWork(np.zeros((3, 2)), [[1.0, 0.0]] * 3, [100.0] * 3)
    chosen = (None, _result([("x", "X"), ("y", "Y"), ("z", "Z")]), {"x": [], "y": [], "z": []}, [], {})
    w, c = set_reassign.reassign(work, chosen)
    assert w is work and c is chosen


def test_no_long_recruit_leaves_the_sets():
    """With R = I and f = s the X direction's vanishing point is at infinity along the image x axis:
    segment 2 (horizontal, not in a set) fits it but is shorter than LONG_FRACTION s, segment 3 is long
    but points elsewhere; neither changes the sets."""
    mid = [[0.0, 0.1], [0.0, -0.1], [0.1, 0.2], [0.2, 0.0]]
    t = [[1.0, 0.0], [1.0, 0.0], [1.0, 0.0], [0.6, 0.8]]
    half = [100.0, 100.0, 0.5 * set_reassign.LONG_FRACTION * 640.0 - 1.0, 100.0]
    work = _FakeWork(mid, t, half)
    members = {"x": [np.array([0]), np.array([1])], "y": []}
    chosen = (None, _result([("x", "X"), ("y", "Y")]), members, [], {})
    w, c = set_reassign.reassign(work, chosen)
    assert w is work and c is chosen
    best, fits = set_reassign._labels_from_result(work, chosen[1], ["x", "y"])
    assert fits.tolist() == [True, True, True, False]
    assert best[:3].tolist() == [0, 0, 0]
