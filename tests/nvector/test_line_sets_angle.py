# SPDX-License-Identifier: GPL-3.0-or-later
"""Step 7's angular test of line_sets.py (``max_angle_deg``): the turn a line needs to meet its set's
vanishing point (line_angle_deg), a planted wrong line that passes the chi-square test but not the angle,
and a clean scene that keeps all its lines."""

import math

import numpy as np
import pytest
from nvector_synth import manhattan_camera, project
from test_line_sets import Segs, _assert_pure, _scene, _segments_from_lines

from kanatani_addon.nvector import solve_problem
from kanatani_addon.nvector.line_sets import line_angle_deg, line_sets_from_segments


def _rot(a):
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def test_line_angle_exact():
    """A line turned by theta about its centroid away from the direction to the vanishing point: the
    angle comes back to first order (exactly 0 through the point; the error is of second order, below a
    tenth of theta^2 in radians here), whatever the line's length, position and the direction's sign."""
    f, pp = 800.0, np.array([320.0, 240.0])
    m = np.array([0.6, -0.2, 0.5])
    vp = pp + f * m[:2] / m[2]
    for c, half in ((np.array([100.0, 300.0]), 40.0), (np.array([500.0, 60.0]), 7.0)):
        u = (vp - c) / np.linalg.norm(vp - c)
        for deg in (0.0, 0.1, 1.0):
            d = _rot(math.radians(deg)) @ u
            P = c + np.linspace(-half, half, 9)[:, None] * d
            got = line_angle_deg([P], m, f, pp)[0]
            assert abs(got - deg) <= 0.1 * deg * math.radians(deg) + 1e-9
            assert line_angle_deg([P], -2.0 * m, f, pp)[0] == pytest.approx(got, rel=1e-12, abs=1e-12)
    # a direction at infinity (m_z = 0): the lines parallel to (m_x, m_y) in the image
    P = np.array([[10.0, 50.0], [60.0, 50.0 + 50.0 * math.tan(math.radians(0.5))]])
    assert line_angle_deg([P], [1.0, 0.0, 0.0], f, pp)[0] == pytest.approx(
        0.5, abs=0.1 * 0.5 * math.radians(0.5)
    )


def _planted(rng, turn_deg, noise_px, planted_points=9):
    """A three-set scene of long exact lines with edge-point noise noise_px (RMS 2-D), and one short (40
    px) segment added towards the x set's vanishing point but turned by turn_deg about its middle: its
    ends move by 20 sin(turn) px, within the clustering's 1 px. Returns (segments, index of the planted
    one, f, pp, size)."""
    R, h, f, pp, size = manhattan_camera(rng, W=1280, H=960)
    W, H = size
    ends = []
    for axis in range(3):
        d = np.zeros(3)
        d[axis] = 1.0
        got = 0
        while got < 10:
            base = rng.uniform(-1.5, 1.5, size=3)
            e = project(R, h, f, pp, np.array([base - 0.8 * d, base + 0.8 * d]))
            if np.all((e > 5) & (e < np.array([W - 5, H - 5]))) and np.linalg.norm(e[1] - e[0]) > 250:
                ends.append(e)
                got += 1
    # the x direction's vanishing point (homogeneous pixels: pp m_z + f m_xy, m = R[0] the scene's x axis
    # in the camera frame)
    m = R[0]
    c = np.array([0.3 * W, 0.6 * H])
    to_vp = f * m[:2] - (c - pp) * m[2]
    u = _rot(math.radians(turn_deg)) @ (to_vp / np.linalg.norm(to_vp))
    ends.append(np.array([c - 20.0 * u, c + 20.0 * u]))
    segs = _segments_from_lines(np.array(ends))
    pts = [p + rng.normal(scale=noise_px / math.sqrt(2), size=p.shape) for p in segs.points]
    # the planted segment itself exact (only its turn makes it wrong), with planted_points edge points
    # evenly spread: with 9 its direction is known to about 0.6 degrees at the scene's noise, so that 1.5
    # degrees passes the chi-square test
    p, q = segs.endpoints[-1]
    pts[-1] = p + np.linspace(0.0, 1.0, planted_points)[:, None] * (q - p)
    return Segs(segs.endpoints, pts, segs.log_nfa, segs.polarity), len(ends) - 1, f, pp, size


def test_planted_wrong_line_is_dropped_by_its_angle():
    """The planted short segment, 1.5 degrees off, passes the clustering's tolerance and the chi-square
    test (with 9 edge points, a 40 px line's own direction is uncertain to about 0.6 degrees at 0.5 px
    noise): with the
    angular test off it stays in its set, with it on it is dropped and all 30 true lines are kept."""
    rng = np.random.default_rng(21)
    segs, planted, f, pp, size = _planted(rng, 1.5, 0.5)
    opts = dict(evidence_test=False, max_points_per_line=1000, reassign=False)
    off = line_sets_from_segments(segs, size, pp, max_angle_deg=None, **opts)
    used_off = {j for lines in off["detection"]["line_segments"].values() for g in lines for j in g}
    assert planted in used_off
    assert off["detection"]["outliers"] == 0
    on = line_sets_from_segments(segs, size, pp, **opts)
    det = on["detection"]
    used_on = {j for lines in det["line_segments"].values() for g in lines for j in g}
    assert used_on == used_off - {planted}
    assert det["outliers"] == 1
    res = solve_problem(on)
    assert abs(res["focal_px"] - f) < 4.0 * res["focal_std_px"]


def test_short_line_whose_noise_explains_its_turn_is_kept():
    """The planted segment 1.2 degrees off but with only 3 edge points: its own direction is uncertain to
    about 0.7 degrees, its chi-square lies within the 90% point (max_angle_chi2), and the angular test
    leaves it in its set; at 1.3 degrees it no longer does."""
    opts = dict(evidence_test=False, max_points_per_line=1000, reassign=False)
    for turn, kept in ((1.2, True), (1.3, False)):
        segs, planted, f, pp, size = _planted(np.random.default_rng(21), turn, 0.5, planted_points=3)
        det = line_sets_from_segments(segs, size, pp, **opts)["detection"]
        used = {j for lines in det["line_segments"].values() for g in lines for j in g}
        assert (planted in used) == kept
        assert det["outliers"] == (0 if kept else 1)


def test_clean_scene_keeps_all_its_lines():
    """Exact segments (with clutter, which the clustering rejects): the angular test drops nothing (the
    sets are those without it, pure) and the focal length is exact."""
    rng = np.random.default_rng(4)
    segs, labels, R, f, pp, size = _scene(rng)
    on = line_sets_from_segments(segs, size, pp)
    off = line_sets_from_segments(segs, size, pp, max_angle_deg=None)
    assert on["detection"]["outliers"] == 0
    assert on["detection"]["line_segments"] == off["detection"]["line_segments"]
    _assert_pure(on["detection"], labels, 10)
    assert solve_problem(on)["focal_px"] == pytest.approx(f, rel=1e-8)


def test_angle_test_off_keeps_the_old_behaviour():
    """max_angle_deg None or 0 disables the test (the chi-square test of step 7 alone)."""
    rng = np.random.default_rng(21)
    segs, planted, f, pp, size = _planted(rng, 1.5, 0.5)
    opts = dict(evidence_test=False, max_points_per_line=1000, reassign=False)
    a = line_sets_from_segments(segs, size, pp, max_angle_deg=None, **opts)
    b = line_sets_from_segments(segs, size, pp, max_angle_deg=0, **opts)
    assert a["detection"]["line_segments"] == b["detection"]["line_segments"]
