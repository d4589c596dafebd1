# SPDX-License-Identifier: GPL-3.0-or-later
"""The JSON front door: validate a problem, solve it, and write the result (docs/problem-schema.md).

``solve_problem(problem) -> result`` for line sets (two or three mutually orthogonal sets) and grid boards;
``fuse_results`` (Prop. 4, Eq. 21) and ``relative_motion_results`` (Eq. 8). The steps, in reading order:

- schema.py: settings, line sets and axes parsed and validated (every error a CalibrationError sentence);
- vanishing.py: the vanishing point of each set (Props. 1-2) and the sign rules of the scene axes;
- focal_loop.py: f from a pair of vanishing points (Eqs. 16-18), re-conditioned at the estimated f;
- sets.py: two sets (Appendix C) or three (joint, or the paper's best pair); the principal point estimate;
- pose_marks.py: the camera position from the marks and the scale (Eq. 9);
- line_solve.py: line mode as named steps (parse, noise, solve, noise a posteriori, output);
- grid_mode.py: the nine-point board (grid.py) completed into a result;
- output.py: plain, finite JSON values; solve.py: solve_problem; fusion.py: fusion and motion.

Why the steps are what they are (conditioning, noise, signs, speed): docs/design.md "Solver".
"""

from .fusion import fuse_results, relative_motion_results
from .schema import AXIS_NAMES, PLACEHOLDER_DISTANCE, SET_NAMES, Z95
from .solve import solve_problem

__all__ = [
    "AXIS_NAMES",
    "PLACEHOLDER_DISTANCE",
    "SET_NAMES",
    "Z95",
    "fuse_results",
    "relative_motion_results",
    "solve_problem",
]
