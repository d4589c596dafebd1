# SPDX-License-Identifier: GPL-3.0-or-later
"""Synthetic Monte Carlo inputs: the paper's 3x3 board and Manhattan scenes with many lines.

Noise convention (docs/paper-notes.md "Conventions"): sigma is the RMS *2-D* displacement of a point, so
each image coordinate gets independent Gaussian noise of standard deviation sigma / sqrt(2). The same sigma
is given to the solver as ``line_noise_px``.

Every trial draws a fresh scene (random lines) and fresh noise from its own seed, so the statistics are
over geometry and noise together and every method sees exactly the same input.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from geometry import board_rotation, looking_rotation, normalize, project, segment_in_image

IMAGE_SIZE = (1024, 768)
# Deliberately not the image centre, so that a solver ignoring the given principal point shows up.
PRINCIPAL_POINT = (IMAGE_SIZE[0] / 2 + 7.3, IMAGE_SIZE[1] / 2 - 4.1)
FOCAL_PX = 900.0
INPLANE_DEG = 30.0  # board / floor turned in its plane so that neither vanishing point is at infinity
BUILDING_YAW_DEG = 35.0
EDGE_POINT_DENSITY = 0.5  # edge points per pixel of segment length (gamma of Appendix A)
MIN_SEGMENT_PX = 25.0

# Paper Fig. 8 numbering, scene coordinates in squares: P9 origin, e1 along P9->P4, e2 along P9->P2.
BOARD_POINTS = np.array(
    [[-1, 1, 0], [0, 1, 0], [1, 1, 0], [1, 0, 0], [1, -1, 0], [0, -1, 0], [-1, -1, 0], [-1, 0, 0], [0, 0, 0]],
    dtype=float,
)
BOARD_DISTANCE = 5.0


@dataclass
class Line:
    axis: int  # 0, 1, 2 = scene X, Y, Z
    true_segment: np.ndarray  # (4,) noise-free endpoints, pixels
    segment: np.ndarray  # (4,) observed endpoints (noisy) or the ends of the edge-point run
    points: np.ndarray | None = None  # (K, 2) noisy edge points, or None for an endpoint line

    @property
    def observed_points(self) -> np.ndarray:
        """(K, 2) the observations of this line: its edge points, or its two endpoints."""
        return self.points if self.points is not None else self.segment.reshape(2, 2)

    @property
    def length(self) -> float:
        return float(np.hypot(*(self.segment[2:] - self.segment[:2])))


@dataclass
class Trial:
    kind: str  # "board" | "lines"
    f: float
    R: np.ndarray  # paper's R, rows e_k in camera coordinates
    h: np.ndarray  # camera position, scene coordinates
    sigma: float
    image_size: tuple = IMAGE_SIZE
    principal_point: tuple = PRINCIPAL_POINT
    lines: list = field(default_factory=list)  # list[Line] (lines mode)
    grid_points: np.ndarray | None = None  # (9, 2) noisy (board mode)
    square_size: float = 1.0
    n_sets: int = 2

    def problem(self, **options) -> dict:
        """The problem JSON of docs/problem-schema.md for this input (``line_noise_px`` = sigma)."""
        base = {
            "image_size": list(self.image_size),
            "principal_point": list(self.principal_point),
        }
        if self.kind == "board":
            base["grid"] = {"points": self.grid_points.tolist(), "square_size": self.square_size}
        else:
            sets = {}
            for key, axis in zip("xyz", range(self.n_sets), strict=False):
                entries = []
                for ln in self.lines:
                    if ln.axis != axis:
                        continue
                    if ln.points is None:
                        entries.append([float(v) for v in ln.segment])
                    else:
                        entries.append({"edge_points": ln.points.tolist()})
                sets[key] = entries
            base["lines"] = sets
        if self.sigma is not None:
            base["line_noise_px"] = float(self.sigma)
        known = {k: v for k, v in options.items() if k in ("weighting", "grid_correction", "joint")}
        if known:
            base["options"] = known
        if "line_noise_px" in options and options["line_noise_px"] is None:
            base.pop("line_noise_px", None)
        return base


def _noise(rng: np.random.Generator, shape, sigma: float) -> np.ndarray:
    return rng.normal(0.0, sigma / np.sqrt(2.0), size=shape)


def board_trial(tilt_deg: float, sigma: float, seed: int) -> Trial:
    """The paper's nine-point board (Fig. 8) seen at ``tilt_deg`` from fronto-parallel."""
    rng = np.random.default_rng(seed)
    R = board_rotation(tilt_deg, INPLANE_DEG)
    h = -BOARD_DISTANCE * R[:, 2]  # board centre on the optical axis
    exact = project(BOARD_POINTS, R, h, FOCAL_PX, PRINCIPAL_POINT)
    return Trial(
        kind="board",
        f=FOCAL_PX,
        R=R,
        h=h,
        sigma=sigma,
        grid_points=exact + _noise(rng, exact.shape, sigma),
        square_size=1.0,
    )


def _observe(rng, axis, seg, sigma, edge_points: bool) -> Line:
    if not edge_points:
        return Line(axis, seg, seg + _noise(rng, 4, sigma))
    length = np.hypot(*(seg[2:] - seg[:2]))
    count = max(3, int(length * EDGE_POINT_DENSITY) + 1)
    t = np.linspace(0.0, 1.0, count)[:, None]
    pts = seg[:2] * (1 - t) + seg[2:] * t
    pts = pts + _noise(rng, pts.shape, sigma)
    return Line(axis, seg, np.concatenate([pts[0], pts[-1]]), pts)


def floor_trial(
    tilt_deg: float, sigma: float, seed: int, per_set: int = 10, edge_points: bool = False
) -> Trial:
    """Two orthogonal sets of lines of varied length on a plane (floor tiles, a facade).

    The camera is posed like the board's (tilt about its x axis, plane turned by INPLANE_DEG). Each line
    starts at the floor point seen through a uniformly drawn pixel and runs 0.3..3 units along X or Y.
    """
    rng = np.random.default_rng(seed)
    R = board_rotation(tilt_deg, INPLANE_DEG)
    h = -8.0 * R[:, 2]
    lines = []
    for axis in (0, 1):
        direction = np.eye(3)[axis]
        made = 0
        while made < per_set:
            px = rng.uniform([0, 0], IMAGE_SIZE)
            ray = R @ normalize(np.array([px[0] - PRINCIPAL_POINT[0], px[1] - PRINCIPAL_POINT[1], FOCAL_PX]))
            if ray[2] > -1e-6:
                continue
            start = h - h[2] / ray[2] * ray
            end = start + rng.choice([-1.0, 1.0]) * rng.uniform(0.3, 3.0) * direction
            try:
                seg = project(np.array([start, end]), R, h, FOCAL_PX, PRINCIPAL_POINT).ravel()
            except ValueError:
                continue
            if not segment_in_image(seg, IMAGE_SIZE) or np.hypot(*(seg[2:] - seg[:2])) < MIN_SEGMENT_PX:
                continue
            lines.append(_observe(rng, axis, seg, sigma, edge_points))
            made += 1
    return Trial(kind="lines", f=FOCAL_PX, R=R, h=h, sigma=sigma, lines=lines, n_sets=2)


def building_trial(
    pitch_deg: float, sigma: float, seed: int, per_set: int = 10, edge_points: bool = False
) -> Trial:
    """Three orthogonal sets (two horizontal, one vertical) of lines scattered 5..20 units in front.

    The camera looks BUILDING_YAW_DEG off the scene X axis, pitched down by ``pitch_deg``; the lines are
    1..6 units long, start at a uniformly drawn pixel and depth, and must stay inside the image.
    """
    rng = np.random.default_rng(seed)
    R = looking_rotation(BUILDING_YAW_DEG, pitch_deg)
    h = np.array([0.0, 0.0, 1.6])
    lines = []
    for axis in (0, 1, 2):
        direction = np.eye(3)[axis]
        made = 0
        while made < per_set:
            px = rng.uniform([0, 0], IMAGE_SIZE)
            ray_cam = np.array([px[0] - PRINCIPAL_POINT[0], px[1] - PRINCIPAL_POINT[1], FOCAL_PX]) / FOCAL_PX
            start = h + R @ (ray_cam * rng.uniform(5.0, 20.0))
            end = start + rng.choice([-1.0, 1.0]) * rng.uniform(1.0, 6.0) * direction
            try:
                seg = project(np.array([start, end]), R, h, FOCAL_PX, PRINCIPAL_POINT).ravel()
            except ValueError:
                continue
            if not segment_in_image(seg, IMAGE_SIZE) or np.hypot(*(seg[2:] - seg[:2])) < MIN_SEGMENT_PX:
                continue
            lines.append(_observe(rng, axis, seg, sigma, edge_points))
            made += 1
    return Trial(kind="lines", f=FOCAL_PX, R=R, h=h, sigma=sigma, lines=lines, n_sets=3)


SCENES = {
    "board": board_trial,
    "floor": floor_trial,
    "floor_edges": lambda t, s, seed: floor_trial(t, s, seed, edge_points=True),
    "building": building_trial,
    "building_edges": lambda t, s, seed: building_trial(t, s, seed, edge_points=True),
}
