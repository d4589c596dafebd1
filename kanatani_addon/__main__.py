# SPDX-License-Identifier: GPL-3.0-or-later
"""Command line: ``python -m kanatani_addon solve|fuse|motion|import-fspy|detect ...``
(docs/problem-schema.md).

JSON results go to stdout. Any input that cannot be used ends with exit status 2 and exactly one line
``error: <sentence>`` on stderr, never a traceback.
"""

import json
import math
import sys

from .nvector import CalibrationError, fuse_results, relative_motion_results, solve_problem

USAGE = """\
usage: python -m kanatani_addon COMMAND ARGS

Camera calibration from vanishing points (Kanatani & Onodera 1991). Results are JSON on stdout.

commands:
  solve PROBLEM.json|-        solve one problem (line sets or a grid board; '-' reads stdin)
                              and print the result: focal length with its 95% interval, rotation,
                              camera position, Blender camera matrix, vanishing points, warnings
  fuse RESULT.json ...        fuse the focal lengths of several results of the same camera
                              (Prop. 4, Eqs. 19-20, and the a-posteriori variance of Eq. 21)
  motion A.json B.json        camera motion from result A to result B (Eq. 8)
  import-fspy FILE.fspy -o PROBLEM.json
                              turn an fSpy project into a problem: writes PROBLEM.json and the
                              photo next to it (PROBLEM.png or .jpg); prints what was converted
  detect IMAGE [-o PROBLEM.json] [--solve] [--principal-point CX CY] [--focal-px F]
                              find two or three orthogonal line sets in a photo (PNG, or a
                              .npy grey/colour array) and print the problem JSON (or write it
                              to -o); with --solve print the result of solving it instead

options:
  -h, --help                  show this help
  --indent N                  indent the JSON output by N spaces (default 2)

The problem format is described in docs/problem-schema.md. Exit status: 0 on success, 2 on bad input
(with one line 'error: ...' on stderr).
"""


# A larger indent only makes the output huge (a billion spaces per line exhausts the memory).
_MAX_INDENT = 16


class _UsageError(Exception):
    pass


def _read_json(path):
    try:
        if path == "-":
            text = sys.stdin.read()
            where = "standard input"
        else:
            with open(path, encoding="utf-8") as fh:
                text = fh.read()
            where = path
    except FileNotFoundError as err:
        raise _UsageError(f"cannot read {path}: no such file; give the path of a JSON file.") from err
    except IsADirectoryError as err:
        raise _UsageError(f"cannot read {path}: it is a directory; give the path of a JSON file.") from err
    except (OSError, UnicodeDecodeError) as err:
        raise _UsageError(f"cannot read {path}: {getattr(err, 'strerror', None) or err}.") from err

    def _reject_constant(name):
        raise ValueError(f"{name} is not a number in JSON")

    try:
        return json.loads(text, parse_constant=_reject_constant)
    except ValueError as err:
        raise _UsageError(f"{where} is not valid JSON ({err}); check the file.") from err


def _json_ready(x):
    if isinstance(x, float) and not math.isfinite(x):
        raise CalibrationError("The result contains a non-finite number; the marks are degenerate.")
    if isinstance(x, dict):
        for v in x.values():
            _json_ready(v)
    elif isinstance(x, list):
        for v in x:
            _json_ready(v)
    return x


def _run(argv):
    indent = 2
    args = []
    it = iter(argv)
    for a in it:
        if a in ("-h", "--help"):
            sys.stdout.write(USAGE)
            return 0
        if a == "--indent":
            try:
                indent = int(next(it))
            except (StopIteration, ValueError) as err:
                raise _UsageError("--indent needs a whole number of spaces.") from err
            if not 0 <= indent <= _MAX_INDENT:
                raise _UsageError(f"--indent needs a whole number of spaces from 0 to {_MAX_INDENT}.")
        else:
            args.append(a)
    if not args:
        sys.stdout.write(USAGE)
        return 2
    cmd, rest = args[0], args[1:]
    if cmd == "solve":
        if len(rest) != 1:
            raise _UsageError("solve takes exactly one problem file (or - for standard input).")
        out = solve_problem(_read_json(rest[0]))
    elif cmd == "fuse":
        if len(rest) < 1:
            raise _UsageError("fuse takes one or more result files.")
        out = fuse_results([_read_json(p) for p in rest])
    elif cmd == "motion":
        if len(rest) != 2:
            raise _UsageError("motion takes exactly two result files, A and B.")
        out = relative_motion_results(_read_json(rest[0]), _read_json(rest[1]))
    elif cmd == "import-fspy":
        from .io.fspy import write_import

        if "-o" not in rest or rest.index("-o") + 1 >= len(rest):
            raise _UsageError("import-fspy needs -o PROBLEM.json (the photo is written next to it).")
        i = rest.index("-o")
        output, inputs = rest[i + 1], rest[:i] + rest[i + 2 :]
        if len(inputs) != 1:
            raise _UsageError("import-fspy takes exactly one fSpy project (.fspy) and -o PROBLEM.json.")
        out = write_import(inputs[0], output)
    elif cmd == "detect":
        from ._detect_cli import run_detect

        return run_detect(rest, indent, _json_ready, _UsageError)
    else:
        raise _UsageError(
            f"unknown command {cmd!r}; use solve, fuse, motion, import-fspy or detect (see --help)."
        )
    sys.stdout.write(json.dumps(_json_ready(out), indent=indent or None, allow_nan=False) + "\n")
    return 0


def _one_line(msg):
    return " ".join(str(msg).split())


def main(argv=None):
    """Entry point; returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        return _run(argv)
    except (CalibrationError, _UsageError) as err:
        sys.stderr.write(f"error: {_one_line(err)}\n")
        return 2
    except RecursionError:
        sys.stderr.write("error: the JSON input is nested too deeply; check the file.\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("error: interrupted.\n")
        return 2
    except Exception as err:  # noqa: BLE001 - the contract is one line on stderr, never a traceback
        sys.stderr.write(
            f"error: unexpected internal error ({type(err).__name__}: {_one_line(err)}); "
            "please report it with the input file.\n"
        )
        return 1


if __name__ == "__main__":
    sys.exit(main())
