# SPDX-License-Identifier: GPL-3.0-or-later
"""The ``detect`` command of ``python -m kanatani_addon`` (see __main__.py): a photo -> line sets -> JSON.

    python -m kanatani_addon detect IMAGE [-o PROBLEM.json] [--solve]
                                          [--principal-point CX CY] [--focal-px F]

IMAGE is a PNG (io/png.py) or a .npy array ((H, W) grey or (H, W, C) colour; integers are scaled by their
type's maximum, floats must lie in 0..1). The problem (docs/problem-schema.md, with its "detection" entry)
goes to -o, else to stdout. With --solve the result of solving it goes to stdout. With -o and no --solve,
stdout gets the "detection" summary.
"""

from __future__ import annotations

import json
import math
import os
import sys

import numpy as np

from .io.png import PNGError, read_png_gray
from .nvector import CalibrationError, solve_problem
from .nvector.edges import luminance
from .nvector.line_sets import detect_line_sets


def _number(text, what, usage_error):
    try:
        v = float(text)
    except (TypeError, ValueError) as err:
        raise usage_error(f"{what} must be a number of pixels, not {text!r}.") from err
    if not math.isfinite(v):
        raise usage_error(f"{what} must be a finite number of pixels.")
    return v


def _parse(args, usage_error):
    image = out = None
    solve = False
    pp = focal = None
    it = iter(args)
    for a in it:
        if a == "-o":
            out = next(it, None)
            if out is None:
                raise usage_error("-o needs the path of the problem file to write.")
        elif a == "--solve":
            solve = True
        elif a == "--principal-point":
            cx, cy = next(it, None), next(it, None)
            if cy is None:
                raise usage_error("--principal-point needs two numbers, CX and CY in pixels.")
            pp = [_number(v, "--principal-point", usage_error) for v in (cx, cy)]
        elif a == "--focal-px":
            v = next(it, None)
            if v is None:
                raise usage_error("--focal-px needs the focal length in pixels.")
            focal = _number(v, "--focal-px", usage_error)
            if focal <= 0:
                raise usage_error("--focal-px must be a positive number of pixels.")
        elif a.startswith("-") and a != "-":
            raise usage_error(f"unknown detect option {a!r}; see --help.")
        elif image is None:
            image = a
        else:
            raise usage_error("detect takes exactly one image file.")
    if image is None:
        raise usage_error("detect needs an image file (PNG or .npy).")
    return image, out, solve, pp, focal


def load_gray(path, usage_error):
    """(H, W) float32 grey image in 0..1 from a PNG or .npy file; usage_error(sentence) for a bad file."""
    if not os.path.exists(path):
        raise usage_error(f"cannot read {path}: no such file; give the path of a PNG or .npy image.")
    if os.path.isdir(path):
        raise usage_error(f"cannot read {path}: it is a directory; give the path of a PNG or .npy image.")
    ext = os.path.splitext(path)[1].lower()
    if ext == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError) as err:
            raise usage_error(f"cannot read {path}: it is not a readable .npy array ({err}).") from err
        if np.issubdtype(arr.dtype, np.floating):
            finite = arr[np.isfinite(arr)]
            if finite.size and (finite.min() < -1e-6 or finite.max() > 1 + 1e-6):
                raise usage_error(
                    f"{path} holds floating-point pixels outside 0..1; scale the image to 0..1 or save it "
                    "as 8- or 16-bit integers."
                )
        try:
            return luminance(arr)
        except CalibrationError as err:
            raise usage_error(f"{path}: {err}") from err
    try:
        return read_png_gray(path)
    except PNGError as err:
        if ext != ".png":
            raise usage_error(
                f"cannot read {path}: the command line reads PNG and .npy images only; convert it to PNG."
            ) from err
        raise usage_error(str(err)) from err


# The image reader: load_gray, replaced by the Blender command (blender/cli.py) with one that reads every
# format Blender reads; a callable (path, usage_error) -> (H, W) float32 grey array in 0..1.
image_reader = None


def run_detect(args, indent, json_ready, usage_error):
    """Run ``detect``; returns the exit status (errors are raised for __main__ to print)."""
    image, out, solve, pp, focal = _parse(args, usage_error)
    gray = (image_reader or load_gray)(image, usage_error)
    problem = detect_line_sets(gray, principal_point=pp, focal_px=focal)
    text = json.dumps(json_ready(problem), indent=indent or None, allow_nan=False) + "\n"
    result = solve_problem(problem) if solve else None
    if out is not None:
        try:
            with open(out, "w", encoding="utf-8") as fh:
                fh.write(text)
        except OSError as err:
            raise usage_error(f"cannot write {out}: {err.strerror or err}.") from err
    if result is not None:
        sys.stdout.write(json.dumps(json_ready(result), indent=indent or None, allow_nan=False) + "\n")
    elif out is None:
        sys.stdout.write(text)
    else:
        summary = json_ready(problem["detection"])
        summary = {k: v for k, v in summary.items() if k != "rejected_segments"}
        sys.stdout.write(json.dumps(summary, indent=indent or None, allow_nan=False) + "\n")
    return 0
