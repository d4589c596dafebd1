# SPDX-License-Identifier: GPL-3.0-or-later
"""The N-vector calibration of Kanatani & Onodera (1991), "Anatomy of Camera Calibration Using Vanishing
Points", in pure numpy.

Front door: ``solve_problem`` (problem dict -> result dict, docs/problem-schema.md), ``fuse_results``
(Prop. 4, Eq. 21) and ``relative_motion_results`` (Eq. 8). The primitives below are one module per concept
of the paper; see each docstring for shapes, frames and equations. ``t_quantile`` and ``chi2_quantile``
(stats.py) are the only quantiles; use them rather than 1.96 where the noise was estimated. The conventions
and errata: docs/paper-notes.md; the design decisions: docs/design.md.
"""

from .errors import CalibrationError
from .focal import focal_from_vanishing_points, focal_gradient, focal_variance, fuse_focal_lengths
from .frame import axis_angle_std_deg, frame_rotation_covariance, frame_rotation_jacobian, orthonormal_frame
from .intersection import Intersection, common_intersection
from .line_sets import detect_line_sets, line_sets_from_segments
from .lines import (
    LineFit,
    endpoint_line_covariance,
    fit_line,
    line_nvectors_with_covariance,
    segment_geometry,
)
from .nvectors import (
    image_point,
    line_nvector_from_endpoints,
    point_nvectors,
    rescale_line_nvectors,
    rescale_point_nvectors,
)
from .pose import (
    blender_matrix_world,
    camera_position,
    origin_distance,
    project_scene_points,
    relative_motion,
)
from .problem import fuse_results, relative_motion_results, solve_problem
from .stats import chi2_quantile, t_quantile

__all__ = [
    "CalibrationError",
    "Intersection",
    "LineFit",
    "axis_angle_std_deg",
    "chi2_quantile",
    "blender_matrix_world",
    "camera_position",
    "common_intersection",
    "detect_line_sets",
    "endpoint_line_covariance",
    "fit_line",
    "focal_from_vanishing_points",
    "focal_gradient",
    "focal_variance",
    "frame_rotation_covariance",
    "frame_rotation_jacobian",
    "fuse_focal_lengths",
    "image_point",
    "line_nvector_from_endpoints",
    "line_nvectors_with_covariance",
    "line_sets_from_segments",
    "orthonormal_frame",
    "origin_distance",
    "point_nvectors",
    "project_scene_points",
    "relative_motion",
    "rescale_line_nvectors",
    "rescale_point_nvectors",
    "segment_geometry",
    "t_quantile",
    "fuse_results",
    "relative_motion_results",
    "solve_problem",
]
