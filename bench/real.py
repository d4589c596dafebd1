# SPDX-License-Identifier: GPL-3.0-or-later
"""Real photographs: York Urban (training half) and OpenCV's chessboard sample, read from ../shared.

York Urban is academic data: it is read in place and never copied; when ../shared/datasets is absent
the sections are skipped with a note.
"""

from __future__ import annotations

import glob
import json
import os

import numpy as np
from baselines import BaselineFailure, _LineData, gold_board, gold_lines, two_line
from geometry import axis_errors_sign_agnostic_deg, rotation_error_sign_agnostic_deg
from methods import run_ours
from synth import Line

from kanatani_addon.nvector import CalibrationError, fuse_results, solve_problem
from kanatani_addon.nvector.distortion import undistort_normalised

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DATASETS = os.path.join(os.path.dirname(ROOT), "shared", "datasets")
YORK = os.path.join(DATASETS, "york_urban_train")
CHESS = os.path.join(DATASETS, "opencv_chessboard")

# York groups 1 and 3 are the two horizontal Manhattan directions, group 2 the vertical one (checked on
# the ground-truth directions: the cameras are roughly level, so group 2's vanishing point is far away).
# Sets are taken in this order among the groups that have at least two segments.
YORK_GROUP_ORDER = (1, 3, 2)


def york_images():
    return sorted(glob.glob(os.path.join(YORK, "*", "*.json")))


def york_case(path):
    with open(path) as fh:
        d = json.load(fh)
    seg = np.asarray(d["segments"], float)
    groups = [g for g in YORK_GROUP_ORDER if np.sum(seg[:, 4] == g) >= 2]
    lines = []
    for axis, g in enumerate(groups):
        for s in seg[seg[:, 4] == g, :4]:
            lines.append(Line(axis, s, s))
    gt = np.asarray(d["gt_directions_camera"], float)
    truth_axes = np.array([gt[g - 1] for g in groups])
    return {
        "name": d["name"],
        "size": (d["width"], d["height"]),
        "pp": tuple(d["principal_point"]),
        "f": float(d["focal_px"]),
        "lines": lines,
        "groups": groups,
        "truth_axes": truth_axes,
    }


def _lines_problem(case, n_sets, **options):
    sets = {}
    for key, axis in zip("xyz", range(n_sets), strict=False):
        sets[key] = [[float(v) for v in ln.segment] for ln in case["lines"] if ln.axis == axis]
    prob = {"image_size": list(case["size"]), "principal_point": list(case["pp"]), "lines": sets}
    if options:
        prob["options"] = options
    return prob


def _frame_error(R_est, truth_axes):
    """Sign-agnostic rotation error against the ground-truth directions (2 or 3 of them)."""
    if len(truth_axes) == 3:
        return rotation_error_sign_agnostic_deg(R_est, truth_axes)
    return float(np.max(axis_errors_sign_agnostic_deg(R_est[:2], truth_axes[:2])))


def york_run(log=print, limit=None):
    """Per image and per method: focal error and rotation error. Returns rows, or None if absent."""
    paths = york_images()[:limit]
    if not paths:
        return None
    lenses = york_lens_cross_validated([york_case(p) for p in paths], log=log)
    rows = []
    for path in paths:
        case = york_case(path)
        n = len(case["groups"])
        horizontal_pair = case["groups"][:2] == [1, 3]
        rec = {"name": case["name"], "n_lines": len(case["lines"]), "groups": case["groups"]}
        if case["name"] in lenses:
            rec["lens"] = lenses[case["name"]]
            rec["lens_pp_shift"] = (rec["lens"][1] - case["pp"][0], rec["lens"][2] - case["pp"][1])
        truth_R = case["truth_axes"]
        variants = {
            "ours_2set": (2, {}),
            "uniform_2set": (2, {"weighting": "uniform", "joint": False}),
        }
        if n == 3:
            variants["ours_3set_knownf"] = (3, {})
            variants["uniform_3set_knownf"] = (3, {"weighting": "uniform", "joint": False})
            variants["ours_3set"] = (3, {})
            variants["ours_3set_pairwise"] = (3, {"joint": False})
            variants["uniform_3set"] = (3, {"weighting": "uniform", "joint": False})
        lens = (lenses or {}).get(case["name"])
        if lens is not None:
            variants["ours_2set_lens"] = (2, {})
            if n == 3:
                variants["ours_3set_lens"] = (3, {})
        for name, (k, opts) in variants.items():
            if k == 2 and not horizontal_pair:
                rec[name] = {"error": "the two horizontal groups are not both labelled"}
                continue
            prob = _lines_problem(case, k, **opts)
            if name.endswith("_knownf"):  # rotation only, at the true focal length (diagnosis of the metric)
                prob["focal_px"] = case["f"]
            if name.endswith("_lens"):
                prob["lens_distortion"] = {"k1": lens[0]}
                prob["principal_point"] = [lens[1], lens[2]]
            r = run_ours(prob)
            rec[name] = _score(r, case, truth_R[:k] if k == 2 else truth_R)
        if horizontal_pair:
            try:
                tl = two_line(case["lines"], case["pp"])
                rec["two_line"] = _score({**tl, "error": None, "ci": None}, case, truth_R[:2])
            except BaselineFailure as err:
                rec["two_line"] = {"error": str(err)}
        else:
            rec["two_line"] = {"error": "the two horizontal groups are not both labelled"}
        # Gold standard: ML over all labelled endpoints with every labelled direction (2 or 3).
        starts = [(case["f"], _proper(truth_R))] if n == 3 else []
        best_ours = rec.get("ours_3set") if n == 3 else rec.get("ours_2set")
        if best_ours and best_ours.get("error") is None:
            starts.append((best_ours["f_est"], best_ours["R_est"]))
        if n == 2:
            t = truth_R
            starts.append((case["f"], np.array([t[0], t[1], np.cross(t[0], t[1])])))
        try:
            g = gold_lines(case["lines"], case["pp"], n, None, starts)
            rec["gold"] = _score(
                {**g, "error": None, "ci": (g["f"] - 1.96 * g["f_std"], g["f"] + 1.96 * g["f_std"])},
                case,
                truth_R,
            )
        except Exception as err:  # noqa: BLE001
            rec["gold"] = {"error": f"{type(err).__name__}: {err}"}
        # The same ML fit on the marks undistorted with the cross-validated lens (at ours' f with it).
        with_lens = rec.get("ours_3set_lens") if n == 3 else rec.get("ours_2set_lens")
        if lens is not None and with_lens and with_lens.get("error") is None:
            lens_case = _lens_case(case, lens, with_lens["f_est"])
            starts = [(with_lens["f_est"], with_lens["R_est"])] + [st for st in starts if st[0] == case["f"]]
            try:
                g = gold_lines(lens_case["lines"], lens_case["pp"], n, None, starts)
                rec["gold_lens"] = _score(
                    {**g, "error": None, "ci": (g["f"] - 1.96 * g["f_std"], g["f"] + 1.96 * g["f_std"])},
                    case,
                    truth_R,
                )
            except Exception as err:  # noqa: BLE001
                rec["gold_lens"] = {"error": f"{type(err).__name__}: {err}"}
        rows.append(rec)
    log(f"york: {len(rows)} images")
    return rows


# ------------------------------------------------------------------------------------ york: the lens
LENS_FOLDS = 7


def _lens_case(case, lens, f):
    """The case with its endpoints undistorted by lens (k1, cx, cy) at focal length f (pixels)."""
    k1, cx, cy = lens
    seg = np.array([ln.segment for ln in case["lines"]], float).reshape(-1, 2)
    c = np.array([cx, cy])
    u = (c + f * undistort_normalised((seg - c) / f, (k1, 0.0, 0.0))).reshape(-1, 4)
    lines = [Line(ln.axis, s, s) for ln, s in zip(case["lines"], u, strict=True)]
    return {**case, "pp": (cx, cy), "lines": lines}


class _LensLines:
    """A case's endpoints, re-undistorted cheaply for each trial lens (k1, principal point shift) and f."""

    def __init__(self, case):
        self.data = _LineData(case["lines"], case["pp"])  # fixes the line order, ids, axes and signs
        self.c = np.asarray(case["pp"], float)
        self.points = self.data.q[:, :2].copy()  # (2n, 2) distorted endpoints about the given centre

    def residuals(self, k1, shift, f, R):
        q = self.points - shift
        u = f * undistort_normalised(q / f, (k1, 0.0, 0.0))
        qh = np.c_[u, np.ones(len(u))]
        pair = qh.reshape(-1, 2, 3)  # every York line has exactly its two endpoints
        self.data.q = qh
        self.data.S = np.einsum("npi,npj->nij", pair, pair)
        return self.data.residuals(np.c_[f * R[:, 0], f * R[:, 1], R[:, 2]])


def _lens_fit(train, ref, start):
    """Joint ML over the training images: shared lens (k1, principal point shift dx, dy) and per image f
    and R (a rotation vector about its start). Returns (k1, dx, dy)."""
    from scipy.optimize import least_squares
    from scipy.optimize._numdiff import approx_derivative, group_columns
    from scipy.sparse import lil_matrix
    from scipy.spatial.transform import Rotation

    lens_lines = [_LensLines(c) for c in train]
    R0 = [ref[c["name"]][1] for c in train]

    def residual(p):
        k1, shift = p[0], p[1:3]
        out = []
        for i, ll in enumerate(lens_lines):
            R = Rotation.from_rotvec(p[4 + 4 * i : 7 + 4 * i]).as_matrix() @ R0[i]
            out.append(ll.residuals(k1, shift, p[3 + 4 * i], R))
        return np.concatenate(out)

    p0 = np.zeros(3 + 4 * len(train))
    p0[:3] = start
    p0[3::4] = [ref[c["name"]][0] for c in train]
    sizes = [2 * len(c["lines"]) for c in train]
    sparsity = lil_matrix((sum(sizes), len(p0)), dtype=int)
    row = 0
    for i, m in enumerate(sizes):
        sparsity[row : row + m, :3] = 1
        sparsity[row : row + m, 3 + 4 * i : 7 + 4 * i] = 1
        row += m
    groups = group_columns(sparsity)

    def jacobian(p):
        # dense, so that the trust region solves exactly: the sparse (lsmr) steps crawl here
        return approx_derivative(residual, p, sparsity=(sparsity, groups)).toarray()

    scale = np.ones_like(p0)
    scale[0], scale[3::4] = 0.01, 10.0
    sol = least_squares(residual, p0, jac=jacobian, method="trf", x_scale=scale, ftol=1e-9, max_nfev=100)
    return tuple(float(v) for v in sol.x[:3])


def york_lens_cross_validated(cases, log=print):
    """The York camera's lens, calibrated without ground truth, by cross-validation.

    The photos share one camera. For each of LENS_FOLDS folds (image i of the sorted names in fold
    i mod LENS_FOLDS), the lens (OpenCV's radial k1, distortion.py, and the principal point) is the joint
    ML fit of the other folds' three-set images, each with its own f and R; no ground truth enters. The
    held-out images are then solved with "lens_distortion": {"k1": k1} and that principal point. This is
    what a user with a calibrated lens does: the lens is calibrated once, elsewhere; each photo's f and
    pose still come from that photo alone. Returns {name: (k1, cx, cy)}; empty when there are fewer than
    LENS_FOLDS three-set images.
    """
    cases = sorted(cases, key=lambda c: c["name"])
    ref = {}
    for c in cases:
        if len(c["groups"]) == 3:
            r = run_ours(_lines_problem(c, 3))
            if r["error"] is None:
                ref[c["name"]] = (r["f"], r["R"])
    if len(ref) < LENS_FOLDS:
        return {}
    fold = {c["name"]: i % LENS_FOLDS for i, c in enumerate(cases)}
    out, start = {}, (0.0, 0.0, 0.0)
    for k in range(LENS_FOLDS):
        train = [c for c in cases if fold[c["name"]] != k and c["name"] in ref]
        k1, dx, dy = start = _lens_fit(train, ref, start)
        for c in cases:
            if fold[c["name"]] == k:
                out[c["name"]] = (k1, c["pp"][0] + dx, c["pp"][1] + dy)
        log(
            f"york lens fold {k}: k1 = {k1:+.4f}, principal point shift ({dx:+.2f}, {dy:+.2f}) px "
            f"from {len(train)} images"
        )
    return out


LENGTH_BINS = (0, 30, 60, 100, 150, 250, 400, 1000)


def york_residuals_by_length(rows):
    """Endpoint residuals (px RMS, perpendicular) of the labelled segments against the ML gold fit and
    against the ground-truth camera, by segment length: under the independent endpoint-noise model of
    Appendix A they would not depend on the length. Returns list of (lo, hi, count, rms_fit, rms_truth,
    rms_fit_with_the_cross_validated_lens)."""
    from baselines import _LineData

    by_name = {r["name"]: r for r in rows}
    res_fit, res_true, res_lens, lengths = [], [], [], []
    for path in york_images():
        case = york_case(path)
        rec = by_name.get(case["name"], {}).get("gold", {})
        if len(case["groups"]) < 3 or rec.get("error") is not None or "R_est" not in rec:
            continue
        data = _LineData(case["lines"], case["pp"])
        for R, f, sink in (
            (rec["R_est"], rec["f_est"], res_fit),
            (_proper(case["truth_axes"]), case["f"], res_true),
        ):
            r = data.residuals(np.c_[f * R[:, 0], f * R[:, 1], R[:, 2]]).reshape(-1, 2)
            sink.append(np.sqrt(np.mean(r**2, axis=1)))
        lens_rec, lens = by_name[case["name"]].get("gold_lens", {}), by_name[case["name"]].get("lens")
        if lens_rec.get("error") is None and "R_est" in lens_rec:
            R, f = lens_rec["R_est"], lens_rec["f_est"]
            lc = _lens_case(case, lens, by_name[case["name"]]["ours_3set_lens"]["f_est"])
            r = _LineData(lc["lines"], lc["pp"]).residuals(np.c_[f * R[:, 0], f * R[:, 1], R[:, 2]])
            res_lens.append(np.sqrt(np.mean(r.reshape(-1, 2) ** 2, axis=1)))
        else:
            res_lens.append(np.full(len(case["lines"]), np.nan))
        lengths.append(np.array([ln.length for ln in case["lines"]]))
    if not lengths:
        return []
    L, rf, rt = np.concatenate(lengths), np.concatenate(res_fit), np.concatenate(res_true)
    rl = np.concatenate(res_lens)
    out = []
    for lo, hi in zip(LENGTH_BINS[:-1], LENGTH_BINS[1:], strict=True):
        m = (L >= lo) & (L < hi)
        if m.any():
            out.append(
                (
                    lo,
                    hi,
                    int(m.sum()),
                    float(np.sqrt(np.mean(rf[m] ** 2))),
                    float(np.sqrt(np.mean(rt[m] ** 2))),
                    float(np.sqrt(np.nanmean(rl[m] ** 2))) if np.any(np.isfinite(rl[m])) else np.nan,
                )
            )
    return out


def _proper(axes):
    a = np.array(axes, float)
    if np.linalg.det(a) < 0:
        a[2] *= -1
    return a


def _score(r, case, truth_axes):
    if r.get("error"):
        return {"error": r["error"]}
    out = {
        "f_est": r["f"],
        "df": r["f"] - case["f"],
        "rot_deg": _frame_error(np.asarray(r["R"]), truth_axes),
        "R_est": np.asarray(r["R"]),
    }
    if r.get("ci") is not None:
        out["covered"] = bool(r["ci"][0] <= case["f"] <= r["ci"][1])
        out["f_std"] = (r["ci"][1] - r["ci"][0]) / (2 * 1.96)
    return out


# ----------------------------------------------------------------------------------------- chessboard
def chess_images():
    return sorted(glob.glob(os.path.join(CHESS, "left*.json")))


def chess_case(path):
    """One chessboard photo in the project's pixel convention (OpenCV's coordinates + 0.5)."""
    with open(path) as fh:
        d = json.load(fh)
    corners = np.asarray(d["corners_px"], float) + 0.5
    grid = corners.reshape(6, 9, 2)  # row i (board Y), column j (board X)
    R_w2c = np.asarray(d["R_world_to_camera"], float)
    return {
        "name": d["name"],
        "size": (d["width"], d["height"]),
        "pp": tuple(np.asarray(d["principal_point"], float) + 0.5),
        "f": float(d["focal_px"]),
        "grid": grid,
        "board_m": np.asarray(d["corners_board_m"], float),
        "corners": corners,
        "R_true": R_w2c.T,  # paper's R: rows = board axes in camera coordinates
        "t_true": np.asarray(d["tvec"], float),  # board origin in camera coordinates, metres
        "segments": {k: np.asarray(d["lines"][k], float) + 0.5 for k in ("board_x", "board_y")},
        "square": float(d["board"]["square_size_m"]),
    }


def _chess_problem(case, **options):
    g = case["grid"]
    prob = {
        "image_size": list(case["size"]),
        "principal_point": list(case["pp"]),
        "lines": {
            "x": [{"edge_points": g[i].tolist()} for i in range(6)],
            "y": [{"edge_points": g[:, j].tolist()} for j in range(9)],
        },
        "scale": {"origin": g[0, 0].tolist(), "point": g[0, 8].tolist(), "distance": 8 * case["square"]},
    }
    if options:
        prob["options"] = options
    return prob


def chess_run(log=print):
    """Per image: ours (edge points = the detected corners of each row and column), uniform, two-line,
    gold standard (ML over the 54 corners, pp fixed); then Prop. 4 fusion over all images and the joint
    ML over all images with one shared f. Returns dict or None if the data set is absent."""
    paths = chess_images()
    if not paths:
        return None
    per_image, results_ours, results_uniform, results_grid = [], [], [], []
    for path in paths:
        case = chess_case(path)
        rec = {"name": case["name"]}
        for name, opts in (("ours", {}), ("uniform", {"weighting": "uniform"})):
            prob = _chess_problem(case, **opts)
            try:
                res = solve_problem(prob)
            except CalibrationError as err:
                rec[name] = {"error": str(err)}
                continue
            (results_ours if name == "ours" else results_uniform).append(res)
            rec[name] = _chess_score(
                res["focal_px"],
                res.get("focal_std_px"),
                np.asarray(res["rotation"]),
                res.get("camera_position"),
                case,
            )
        # the paper's 3x3 board on the photo: corners of rows 0, 2, 4 and columns 2, 4, 6 (cells of 2 squares)
        try:
            res = solve_problem(_chess_grid_problem(case))
            results_grid.append(res)
            rec["ours_grid"] = _chess_score(
                res["focal_px"],
                res.get("focal_std_px"),
                np.asarray(res["rotation"]),
                res.get("camera_position"),
                case,
                origin_board=GRID_ORIGIN_BOARD,
            )
        except CalibrationError as err:
            rec["ours_grid"] = {"error": str(err)}
        lines = []
        for axis, key in ((0, "board_x"), (1, "board_y")):
            for s in case["segments"][key]:
                lines.append(Line(axis, s, s))
        try:
            origin, ref = case["grid"][0, 0], case["grid"][0, 8]
            tl = two_line(lines, case["pp"], 2, origin, ref, 8 * case["square"])
            rec["two_line"] = _chess_score(tl["f"], None, tl["R"], tl["h"], case)
        except BaselineFailure as err:
            rec["two_line"] = {"error": str(err)}
        # ML over the same information as ours: the corners as points on lines through the vanishing points
        g = case["grid"]
        pts_lines = [Line(0, np.r_[g[i, 0], g[i, -1]], np.r_[g[i, 0], g[i, -1]], g[i]) for i in range(6)]
        pts_lines += [Line(1, np.r_[g[0, j], g[-1, j]], np.r_[g[0, j], g[-1, j]], g[:, j]) for j in range(9)]
        starts = [(case["f"], case["R_true"])]
        if "f" in rec.get("ours", {}):
            starts.append((rec["ours"]["f"], rec["ours"]["R"]))
        gl = gold_lines(pts_lines, case["pp"], 2, None, starts)
        rec["gold_lines"] = _chess_score(gl["f"], gl["f_std"], gl["R"], None, case)
        h_true = -case["R_true"] @ case["t_true"]
        g = gold_board(
            case["corners"], case["board_m"], case["pp"], None, [(case["f"], case["R_true"], h_true)]
        )
        rec["gold"] = _chess_score(g["f"], g["f_std"], g["R"], g["h"], case)
        per_image.append(rec)
    fused = {}
    for name, results in (("ours", results_ours), ("uniform", results_uniform), ("ours_grid", results_grid)):
        try:
            fused[name] = fuse_results(results)
        except CalibrationError as err:
            fused[name] = {"error": str(err)}
    fused["gold_joint"] = _gold_joint([chess_case(p) for p in paths])
    log(f"chessboard: {len(per_image)} images")
    return {"per_image": per_image, "fused": fused}


GRID_ROWS, GRID_COLS = (0, 2, 4), (2, 4, 6)
# P9 = corner (row 2, column 4) = board point (0.1, 0.05, 0) m
GRID_ORIGIN_BOARD = np.array([0.025 * GRID_COLS[1], 0.025 * GRID_ROWS[1], 0.0])


def _chess_grid_problem(case):
    """Grid-mode problem from nine corners, in the paper's order P1..P9 (Fig. 8)."""
    g = case["grid"]
    (r0, r1, r2), (c0, c1, c2) = GRID_ROWS, GRID_COLS
    order = [(r0, c0), (r0, c1), (r0, c2), (r1, c2), (r2, c2), (r2, c1), (r2, c0), (r1, c0), (r1, c1)]
    return {
        "image_size": list(case["size"]),
        "principal_point": list(case["pp"]),
        "grid": {"points": [g[i, j].tolist() for i, j in order], "square_size": 2 * case["square"]},
    }


def _chess_score(f, f_std, R, h, case, origin_board=None):
    out = {
        "f": float(f),
        "df": float(f - case["f"]),
        "f_std": None if f_std is None else float(f_std),
        "rot_deg": rotation_error_sign_agnostic_deg(np.asarray(R), case["R_true"]),
        "R": np.asarray(R),
    }
    if h is not None:
        # the board origin in camera coordinates does not depend on the axis sign convention
        t_est = -np.asarray(R).T @ np.asarray(h, float)
        t_true = case["t_true"]
        if origin_board is not None:  # the solve's origin is another board point
            t_true = case["R_true"].T @ origin_board + t_true
        out["dt_mm"] = float(1000 * np.linalg.norm(t_est - t_true))
    if f_std is not None:
        out["covered"] = bool(abs(f - case["f"]) <= 1.96 * f_std)
    return out


def _gold_joint(cases):
    """Joint ML over all images: one f, one pose per image, principal point fixed (calibrateCamera-like)."""
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    # R_true is the paper's R = R_w2c^T; parametrise R_w2c directly, starting from OpenCV's poses
    p0 = [cases[0]["f"]]
    for c in cases:
        p0.extend([*Rotation.from_matrix(c["R_true"].T).as_rotvec(), *c["t_true"]])
    p0 = np.asarray(p0)

    def residual(p):
        f = p[0]
        out = []
        for k, c in enumerate(cases):
            rv, t = p[1 + 6 * k : 4 + 6 * k], p[4 + 6 * k : 7 + 6 * k]
            cam = c["board_m"] @ Rotation.from_rotvec(rv).as_matrix().T + t
            out.append((np.asarray(c["pp"]) + f * cam[:, :2] / cam[:, 2:3] - c["corners"]).ravel())
        return np.concatenate(out)

    sol = least_squares(residual, p0, method="lm", x_scale="jac")
    J = sol.jac
    dof = len(sol.fun) - len(p0)
    var_axis = 2 * sol.cost / dof
    cov = np.linalg.pinv(J.T @ J) * var_axis
    f, s = float(sol.x[0]), float(np.sqrt(cov[0, 0]))
    return {
        "focal_px": f,
        "focal_std_px": s,
        "focal_ci95_px": [f - 1.96 * s, f + 1.96 * s],
        "residual_rms_px": float(np.sqrt(np.mean(sol.fun**2))),
    }
