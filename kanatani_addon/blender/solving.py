# SPDX-License-Identifier: GPL-3.0-or-later
"""Solving an image's marks: the problem built from them, the core's result checked and stored on the image.

Used by the operators, the tool, the snap operators and the data model's live-solve callback
(properties.py); it imports none of them. The result is stored as JSON (docs/problem-schema.md) in
``image.kanatani.result_json`` with the digest of the marks it was solved from (problem.py).
"""

import json
import traceback

from ..nvector.errors import CalibrationError
from .problem import problem_from_image, result_from_image, result_is_current, solved_marks_digest


def calibration_core():
    try:
        from .. import nvector

        nvector.solve_problem  # noqa: B018 - fail here, with a message, when the core is incomplete
    except (ImportError, AttributeError):
        raise CalibrationError(
            "The calibration core is missing from this installation; reinstall the extension."
        ) from None
    return nvector


def unexpected_message(err, doing):
    """A readable message for an exception that should not happen; the traceback goes to the console."""
    traceback.print_exc()
    return (
        f"Unexpected problem while {doing} ({type(err).__name__}: {err}). Your marks are unchanged; "
        "please report this with the exported marks (Export Marks)."
    )


def solve_problem_dict(problem):
    """The core's result for a problem dict, checked to hold finite numbers only; raises CalibrationError."""
    try:
        result = calibration_core().solve_problem(problem)
        json.dumps(result, allow_nan=False)
    except CalibrationError:
        raise
    except ValueError as err:
        if "JSON compliant" in str(err) or "Out of range float" in str(err):
            raise CalibrationError(
                "The solver produced a non-finite number; the marks are probably degenerate (lines of a set "
                "that are nearly the same line, or sets that are nearly parallel). Check them."
            ) from None
        raise CalibrationError(unexpected_message(err, "solving")) from None
    except Exception as err:  # never a traceback in the UI
        raise CalibrationError(unexpected_message(err, "solving")) from None
    return result


def solve_image(image):
    """Solve an image's marks and store the result (or the error) on the image. Never raises.

    Returns (result dict or None, error message or ""). Marks are never changed.
    """
    settings = image.kanatani
    try:
        problem = problem_from_image(image)
        result = solve_problem_dict(problem)
    except CalibrationError as err:
        settings.result_json = ""
        settings.result_digest = ""
        settings.error = str(err)
        return None, settings.error
    settings.result_json = json.dumps(result, allow_nan=False)
    settings.result_digest = solved_marks_digest(problem)
    settings.error = ""
    return result, ""


def current_result(image):
    """The image's result for its current marks: the stored one when current, else a fresh solve.

    Raises CalibrationError when the marks cannot be solved. Stores a fresh result on the image.
    """
    if result_is_current(image):
        stored = result_from_image(image)
        if stored is not None:
            return stored
        # a malformed stored result (a corrupted file) counts as none: solve again
    result, error = solve_image(image)
    if result is None:
        raise CalibrationError(error)
    return result


def solve_if_live(image):
    """Solve the image when its Live Solve is on (after an edit)."""
    if image.kanatani.live_solve:
        solve_image(image)
