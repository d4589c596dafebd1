# SPDX-License-Identifier: GPL-3.0-or-later
"""The Blender command-line command: ``blender -b -c kanatani_calibration solve|fuse|motion|detect ...``.

The same command line as ``python -m kanatani_addon`` (kanatani_addon/__main__.py, docs/problem-schema.md),
run by an installed extension, for pipelines that only have Blender:

    blender -b -c kanatani_calibration solve marks.problem.json -o result.json
    blender -b -c kanatani_calibration fuse a.result.json b.result.json
    blender -b -c kanatani_calibration motion a.result.json b.result.json
    blender -b -c kanatani_calibration detect photo.jpg -o problem.json [--solve]

``detect`` reads the photo with Blender (any format Blender reads) and writes the problem to its own -o
file; stdout gets the detection summary (the result with --solve).

Blender itself prints its version line on stdout in background mode (after our output, when stdout is a
file), so for clean JSON give ``-o FILE``. Every error is one line ``error: <sentence>`` on stderr and the
exit status is 2.
"""

import contextlib
import io
import sys

import bpy

COMMAND_ID = "kanatani_calibration"
OUTPUT_HELP = f"""\
Blender command: blender -b -c {COMMAND_ID} COMMAND ARGS [-o FILE]

  -o, --output FILE           write the JSON to FILE instead of stdout (Blender prints its
                              version line on stdout too)

"""

_handle = None


def _split_output(argv):
    """(arguments without -o FILE, FILE or None); raises ValueError when -o has no file."""
    rest, output = [], None
    it = iter(argv)
    for arg in it:
        if arg in ("-o", "--output"):
            output = next(it, None)
            if not output:
                raise ValueError("-o needs a file name")
        elif arg.startswith("--output="):
            output = arg.split("=", 1)[1]
        else:
            rest.append(arg)
    return rest, output


def run(argv):
    """Run the command with the arguments after the command id; returns the exit status."""
    try:
        rest, output = _split_output(list(argv))
    except ValueError as err:
        sys.stderr.write(f"error: {err}; for example -o result.json.\n")
        return 2
    try:
        from ..__main__ import main
    except ImportError:
        sys.stderr.write(
            "error: The calibration core is missing from this installation; reinstall the extension.\n"
        )
        return 2
    if any(a in ("-h", "--help") for a in rest) or not rest:
        sys.stdout.write(OUTPUT_HELP)
    if rest and rest[0] == "detect":
        return _detect(argv, main)
    if output is None:
        code = main(rest)
        sys.stdout.flush()
        return code
    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):
        code = main(rest)
    if code != 0:
        sys.stdout.write(buffer.getvalue())
        return code
    try:
        with open(output, "w", encoding="utf-8") as fh:
            fh.write(buffer.getvalue())
    except OSError as err:
        sys.stderr.write(f"error: Could not write '{output}': {err.strerror or err}.\n")
        return 2
    return 0


def _detect(argv, main):
    """``detect PHOTO -o PROBLEM.json [--solve]``: the command's own -o (the problem file; stdout gets the
    detection summary, or the result with --solve), with Blender reading the photo (any format it reads)."""
    from .. import _detect_cli
    from .detect_ops import blender_gray

    _detect_cli.image_reader = blender_gray
    try:
        code = main(list(argv))
    finally:
        _detect_cli.image_reader = None
    sys.stdout.flush()
    return code


def register():
    global _handle
    if hasattr(bpy.utils, "register_cli_command") and _handle is None:
        _handle = bpy.utils.register_cli_command(COMMAND_ID, run)


def unregister():
    global _handle
    if _handle is not None:
        bpy.utils.unregister_cli_command(_handle)
        _handle = None
