# SPDX-License-Identifier: GPL-3.0-or-later
"""``solve_problem``: the front door for a JSON problem (docs/problem-schema.md).

Parses the settings, dispatches to line mode (line_solve.py) or grid mode (grid_mode.py), wraps both in the
lens-distortion solve when the problem has ``lens_distortion`` (distortion.py) or in the lens estimate when
it asks for one (lens_estimate.py), and returns plain finite
values (output.py); degenerate input gets a CalibrationError sentence, never a traceback or a NaN.
"""

import numpy as np

from ..distortion import solve_with_lens_distortion
from ..errors import CalibrationError
from ..lens_estimate import estimate_lens_distortion, estimation_request
from .grid_mode import _solve_grid
from .line_solve import _solve_lines
from .output import _finalize, _NonFinite, _plain_finite
from .schema import _focal_plausible, _implausible_focal_warning, _lists_from_arrays, _parse_settings
from .validate import lens_coefficients, validate_problem

_DEGENERATE = (
    "The marks give a degenerate geometry that cannot be solved; move the lines so that each set "
    "spreads across the image and the sets run in clearly different directions."
)


def solve_problem(problem):
    """Solve a calibration problem (docs/problem-schema.md) and return the result dict.

    problem: dict with "image_size" and either "lines" (two or three orthogonal sets) or "grid" (nine
    points). Returns a dict of plain Python numbers, lists and strings, all finite. Raises CalibrationError
    with a sentence for the user for every input that cannot be used.
    """
    if not isinstance(problem, dict):
        raise CalibrationError("The problem must be a JSON object with image_size and lines or grid.")
    problem = _lists_from_arrays(problem)
    # --- lens estimate hook (lens_estimate.py): "lens_distortion": {"estimate": [...]} ---
    if _estimate_requested(problem.get("lens_distortion")):
        # the estimate undistorts the marks too: validate them first, as for a known lens
        validate_problem(problem)
        with np.errstate(all="ignore"):
            return _focal_warning(estimate_lens_distortion(problem, _solve_pinhole))
    # --- end of the lens estimate hook ---
    coefficients = lens_coefficients(problem.get("lens_distortion"))
    if coefficients is not None:
        # The lens path undistorts the marks before the pinhole parser sees them: validate them first with
        # that parser, so that the same input gets the same sentence with a lens as without one.
        validate_problem(problem)
        with np.errstate(all="ignore"):
            result = solve_with_lens_distortion(problem, coefficients, _solve_pinhole)
        return _focal_warning(result)
    return _focal_warning(_solve_pinhole(problem))


def _estimate_requested(lens):
    """True when lens_distortion asks for an estimate (lens_estimate.estimation_request, its sentences),
    with the given coefficients beside it read by the strict number parser (a huge integer overflows
    float())."""
    try:
        request = estimation_request(lens)
    except OverflowError:
        request = True
    if request is None:
        return False
    lens_coefficients({k: v for k, v in lens.items() if k != "estimate"})
    return True


def _focal_warning(result):
    """The result with a warning when its estimated focal length is implausible for the image: the rule that
    refuses such a focal_px (schema._focal_plausible)."""
    f = result.get("focal_px")
    if result.get("focal_source") == "estimated" and isinstance(f, float):
        W, H = result["image_size"]
        if not _focal_plausible(f, max(W, H)):
            result["warnings"] = [*result.get("warnings", []), _implausible_focal_warning(f, W, H)]
    return result


def _solve_pinhole(problem):
    """solve_problem for marks on a pinhole image (problem already converted by _lists_from_arrays)."""
    with np.errstate(all="ignore"):
        try:
            s = _parse_settings(problem)
            has_lines = problem.get("lines") is not None
            has_grid = problem.get("grid") is not None
            if has_lines and has_grid:
                raise CalibrationError("The problem has both lines and grid; give one of them.")
            if has_lines:
                result = _solve_lines(problem, s)
            elif has_grid:
                result = _solve_grid(problem, s)
            else:
                raise CalibrationError(
                    "The problem has no marks; give line sets (lines) or the nine grid points (grid)."
                )
        except (np.linalg.LinAlgError, ZeroDivisionError, OverflowError, FloatingPointError) as err:
            raise CalibrationError(_DEGENERATE) from err
    try:
        return result if _plain_finite(result) else _finalize(result)
    except _NonFinite:
        raise CalibrationError(_DEGENERATE) from None
