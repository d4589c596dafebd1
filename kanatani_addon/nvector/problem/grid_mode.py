# SPDX-License-Identifier: GPL-3.0-or-later
"""Grid mode: the nine marked points P1..P9 of the board through grid.solve_grid, as a result dict.

Validates ``grid.points`` (nine [x, y] pixels, numbered as in docs/paper-notes.md "The grid board") and
``square_size`` (scene units per square), and completes the solver's camera (f px, R rows = scene axes in
camera coordinates, h in scene units) with the result entries that line mode also writes.
"""

import numpy as np

from ..errors import CalibrationError
from ..nvectors import point_nvectors
from ..pose import blender_matrix_world, camera_position, project_scene_points
from .schema import PLACEHOLDER_DISTANCE, Z95, _check_extent, _point, _positive_scale

# ----------------------------------------------------------------------------------------------------------
# Grid mode


def _solve_grid(problem, s):
    P, sq = _parse_grid(problem, s)
    try:
        from .. import grid as grid_module
    except ImportError as err:
        raise CalibrationError(
            "Grid mode is not available in this version; mark the board as line sets instead."
        ) from err
    solve_grid = getattr(grid_module, "solve_grid", None)
    if solve_grid is None:
        raise CalibrationError(
            "Grid mode is not available in this version; mark the board as line sets instead."
        )
    out = solve_grid(
        P, s.pp.copy(), (s.W, s.H), sq, s.noise, s.focal, correction=s.grid_correction, weighting=s.weighting
    )
    return _complete_grid_result(out, s, sq)


def _parse_grid(problem, s):
    """The nine grid points (9, 2) in pixels and the square size in scene units, validated."""
    grid = problem.get("grid")
    if not isinstance(grid, dict):
        raise CalibrationError('The grid must be an object {"points": [[x, y] x 9], "square_size": size}.')
    pts = grid.get("points")
    if not isinstance(pts, (list, tuple)) or len(pts) != 9:
        raise CalibrationError(
            "A grid needs exactly nine points P1..P9 (clockwise from the top-left, P9 in the middle)."
        )
    P = np.array([_point(p, f"Grid point P{i + 1}") for i, p in enumerate(pts)])
    _check_extent(P, s, "A grid point")
    d = np.hypot(P[:, None, 0] - P[None, :, 0], P[:, None, 1] - P[None, :, 1])
    np.fill_diagonal(d, np.inf)
    if d.min() < 1e-6:
        i, j = np.unravel_index(np.argmin(d), d.shape)
        raise CalibrationError(
            f"Grid points P{min(i, j) + 1} and P{max(i, j) + 1} coincide; place each of "
            "the nine points on its own board corner."
        )
    sq = grid.get("square_size", 1.0)
    sq = 1.0 if sq is None else _positive_scale(sq, "grid.square_size")
    return P, sq


def _complete_grid_result(out, s, square_size):
    res = dict(out)
    res["mode"] = "grid"
    res["image_size"] = [s.W, s.H]
    res.setdefault("principal_point", s.pp.tolist())
    res.setdefault("principal_point_source", s.pp_source)
    f = float(res["focal_px"])
    std = float(res.get("focal_std_px") or 0.0)
    res["focal_std_px"] = std
    res.setdefault("focal_ci95_px", [f - Z95 * std, f + Z95 * std])
    res.setdefault("focal_source", "given" if s.focal is not None else "estimated")
    R = np.asarray(res["rotation"], dtype=float)
    res["rotation"] = R.tolist()
    res.setdefault("axes_camera", [R[0].tolist(), R[1].tolist(), R[2].tolist()])
    res.setdefault("horizon", {"nvector": R[2].tolist()})
    warnings = list(res.get("warnings") or [])
    h = res.get("camera_position")
    if h is None:
        h = camera_position(
            R,
            point_nvectors(np.asarray(res.get("origin_px", s.pp), float).reshape(1, 2), s.pp, f)[0],
            PLACEHOLDER_DISTANCE,
        )
    h = np.asarray(h, dtype=float)
    res.setdefault("camera_matrix_world", blender_matrix_world(R, h).tolist())
    if "board_points_px" not in res:
        gx = np.array([-1, 0, 1, 1, 1, 0, -1, -1, 0], dtype=float) * square_size
        gy = np.array([1, 1, 1, 0, -1, -1, -1, 0, 0], dtype=float) * square_size
        board = np.column_stack([gx, gy, np.zeros(9)])
        res["board_points_px"] = project_scene_points(R, h, f, s.pp, board)
    res["warnings"] = warnings
    return res
