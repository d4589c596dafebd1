# SPDX-License-Identifier: GPL-3.0-or-later
"""The problem schema's checks as a public front: validate before anything is computed or stored.

``strict_number`` is the schema's one number parser (schema._number: no bools or text as numbers, finite,
at most MAX_MAGNITUDE); ``lens_coefficients`` reads lens_distortion with it; ``validate_settings`` checks
the settings of a problem (image size, principal point, noise, focal length, options, lens);
``validate_problem`` runs every check of the pinhole parsers (settings, line sets, axes, duplicates, pose
marks, grid points) without solving. solve.py runs it before the lens path, which undistorts the marks
before the pinhole parser sees them; the Blender marks import runs it before it stores anything. Each
raises the CalibrationError sentence of the first failure.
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
            _parse_axes(problem, [ls.name for ls in _parse_line_sets(problem, s)])
            _pose_marks(problem, s)
        elif problem.get("grid") is not None and problem.get("lines") is None:
            _parse_grid(problem, s)
