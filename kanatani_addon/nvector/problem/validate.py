# SPDX-License-Identifier: GPL-3.0-or-later
"""The problem schema's checks as a public front: validate before anything is computed or stored.

``strict_number`` is the schema's one number parser (schema._number: no bools or text as numbers, finite,
at most MAX_MAGNITUDE); ``lens_coefficients`` reads lens_distortion with it; ``validate_settings`` checks
the settings of a problem (image size, principal point, noise, focal length, options, lens);
``validate_problem`` runs every check of the pinhole parsers (settings, line sets, axes, duplicates, pose
marks, grid points) without solving. solve.py runs it before the lens path, which undistorts the marks
before the pinhole parser sees them; the Blender marks import runs it before it stores anything. Each
raises the CalibrationError sentence of the first failure. ``result_problem`` says what is wrong with a
stored result dict (None when it is well-formed), so that readers of stored data can treat it as absent.
"""

import numpy as np

from ..distortion import parse_lens_distortion
from .grid_mode import _parse_grid
from .line_solve import _parse_line_sets
from .pose_marks import _pose_marks
from .schema import MAX_MAGNITUDE, _number, _parse_axes, _parse_settings, _positive_scale

__all__ = [
    "MAX_MAGNITUDE",
    "lens_coefficients",
    "result_problem",
    "strict_number",
    "strict_scale",
    "validate_problem",
    "validate_settings",
]


def strict_number(value, what, positive=False, nonnegative=False):
    """``value`` as a finite float of magnitude at most MAX_MAGNITUDE, or a CalibrationError sentence that
    names ``what`` (a field name such as "scale.distance", or a capitalised subject)."""
    return _number(value, what, positive=positive, nonnegative=nonnegative)


def strict_scale(value, what):
    """A scene distance (scale.distance, grid.square_size) in its accepted range, as a float."""
    return _positive_scale(value, what)


def lens_coefficients(value):
    """(k1, k2, k3) of a problem's lens_distortion, or None when absent or all zero: distortion.py's checks
    (its sentences), then the strict parser's magnitude limit on each coefficient (a huge integer would
    overflow float())."""
    try:
        coefficients = parse_lens_distortion(value)
    except OverflowError:
        coefficients = None
    if isinstance(value, dict):
        for name in ("k1", "k2", "k3"):
            if name in value:
                _number(value[name], f"lens_distortion.{name}")
    return coefficients


def validate_settings(problem):
    """Check the settings of a problem dict (image_size, principal_point, line_noise_px, focal_px,
    estimate_principal_point, options, lens_distortion); returns (W, H)."""
    s = _parse_settings(problem)
    lens_coefficients(problem.get("lens_distortion"))
    return s.W, s.H


def validate_problem(problem):
    """Every check of the pinhole parsers on a problem dict as given, without solving: settings, the line
    sets (types, finiteness, extent, zero lengths, at least two sets), axes, duplicates and pose marks, or
    the grid points and square size."""
    with np.errstate(all="ignore"):
        s = _parse_settings(problem)
        if problem.get("lines") is not None and problem.get("grid") is None:
            sets, _ = _parse_line_sets(problem, s)
            _parse_axes(problem, [ls.name for ls in sets])
            _pose_marks(problem, s)
        elif problem.get("grid") is not None and problem.get("lines") is None:
            _parse_grid(problem, s)


# --- stored results ---------------------------------------------------------------------------------------

# The result entries (docs/problem-schema.md "Result") that readers of a stored result use, by shape: a
# number, or a list of numbers of that shape (None where an entry may be null). Unlisted entries are not
# read by the add-on's views and are not checked.
_RESULT_REQUIRED = {"focal_px": (), "image_size": (2,), "rotation": (3, 3), "camera_matrix_world": (4, 4)}
_RESULT_OPTIONAL = {
    "focal_std_px": (),
    "focal_ci95_px": (2,),
    "principal_point": (2,),
    "camera_position": (3,),
    "camera_distance": (),
    "rotation_std_deg": (3,),
    "orthogonality_deg": (),
    "orthogonality_z": (),
    "noise_px": (),
    "board_axis_length": (),
    "origin_px": (2,),
}
_RESULT_STRINGS = ("mode", "focal_source", "focal_method", "noise_source", "principal_point_source")


def _finite_shape(value, shape):
    """True when value is a finite number (shape ()) or nested lists of them of ``shape`` (None: any
    length). No bools; no magnitude limit (a vanishing point may lie far out)."""
    if not shape:
        return (
            isinstance(value, (int, float))
            and not isinstance(value, bool)
            and (isinstance(value, int) or value - value == 0.0)
        )
    if not isinstance(value, (list, tuple)) or (shape[0] is not None and len(value) != shape[0]):
        return False
    return all(_finite_shape(v, shape[1:]) for v in value)


def result_problem(result):
    """None when ``result`` is a well-formed result dict of solve_problem (the entries the add-on's views
    read, with their shapes, all finite), else a short phrase saying what is wrong with it: a stored result
    that a file or a crash corrupted is then treated as absent rather than drawn."""
    if not isinstance(result, dict):
        return "it is not an object"
    for key, shape in _RESULT_REQUIRED.items():
        if not _finite_shape(result.get(key), shape):
            return f"its {key} is missing or malformed"
    for key, shape in _RESULT_OPTIONAL.items():
        if result.get(key) is not None and not _finite_shape(result[key], shape):
            return f"its {key} is malformed"
    if not result["focal_px"] > 0 or not all(isinstance(v, int) and v > 0 for v in result["image_size"]):
        return "its focal_px or image_size is not positive"
    board = result.get("board_points_px")
    # a board point behind the camera has no pixel: null
    if board is not None and not (
        isinstance(board, list) and all(p is None or _finite_shape(p, (2,)) for p in board)
    ):
        return "its board_points_px is malformed"
    for key in _RESULT_STRINGS:
        if result.get(key) is not None and not isinstance(result[key], str):
            return f"its {key} is malformed"
    warnings = result.get("warnings")
    if warnings is not None and not (
        isinstance(warnings, list) and all(isinstance(w, str) for w in warnings)
    ):
        return "its warnings are malformed"
    return _nested_result_problem(result)


def _nested_result_problem(result):
    """result_problem for the nested entries: vanishing points, horizon, lens distortion, grid."""
    vps = result.get("vanishing_points")
    if vps is not None:
        if not isinstance(vps, dict):
            return "its vanishing_points are malformed"
        for name, vp in vps.items():
            if not (
                isinstance(vp, dict)
                and _finite_shape(vp.get("nvector"), (3,))
                and (vp.get("image_px") is None or _finite_shape(vp["image_px"], (2,)))
                and (vp.get("covariance") is None or _finite_shape(vp["covariance"], (3, 3)))
            ):
                return f"its vanishing point {name} is malformed"
    horizon = result.get("horizon")
    if horizon is not None and not (
        isinstance(horizon, dict) and _finite_shape(horizon.get("nvector"), (3,))
    ):
        return "its horizon is malformed"
    lens = result.get("lens_distortion")
    if lens is not None and not (
        isinstance(lens, dict) and all(_finite_shape(lens.get(k, 0.0), ()) for k in ("k1", "k2", "k3"))
    ):
        return "its lens_distortion is malformed"
    grid = result.get("grid")
    if grid is not None:
        if not isinstance(grid, dict):
            return "its grid is malformed"
        for key in ("points_corrected", "points_model"):
            if grid.get(key) is not None and not _finite_shape(grid[key], (9, 2)):
                return f"its grid.{key} is malformed"
    return None
