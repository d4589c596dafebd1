# SPDX-License-Identifier: GPL-3.0-or-later
"""A small accuracy measurement on the board: RMS focal error of the plain Sect. 7 estimate, of the Appendix D
correction, and of a maximum-likelihood fit of the nine points with scipy (the gold standard).

Run as a script for a larger sample (``python tests/nvector/test_grid_accuracy.py [trials]``); as a test it
prints a short table and checks only that the correction reaches the gold standard, which it should: the
corrected configuration is, by design, the maximum-likelihood one (kanatani_addon/nvector/grid.py). Timing is
not measured here. The geometry mirrors bench/synth.py's board: f = 900 px, 1024 x 768, principal point off
centre, board centre on the optical axis 5 squares away, camera pitched by the tilt, board turned 30 degrees
in its plane.
"""

import sys

import numpy as np
import pytest

from kanatani_addon.nvector import CalibrationError
from kanatani_addon.nvector.grid import GRID_COORDINATES, solve_grid

SIZE = (1024, 768)
PP = np.array([SIZE[0] / 2 + 7.3, SIZE[1] / 2 - 4.1])
F = 900.0
DISTANCE = 5.0
INPLANE_DEG = 30.0
BOARD = np.hstack([GRID_COORDINATES, np.zeros((9, 1))])

pytestmark = pytest.mark.slow


def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def camera(tilt_deg):
    """Paper's R (rows e_k in camera coordinates) and the camera position h (scene, squares)."""
    R = _rot_z(np.radians(INPLANE_DEG)) @ np.diag([1.0, -1.0, -1.0]) @ _rot_x(np.radians(tilt_deg))
    return R, -DISTANCE * R[:, 2]


def project(R, h, f, X):
    cam = (X - h) @ R
    return PP + f * cam[:, :2] / cam[:, 2:3]


def gold_focal(points, R0, h0, f0):
    """ML fit of (f, rotation vector, h) to the nine points with scipy, started from the truth."""
    optimize = pytest.importorskip("scipy.optimize")
    transform = pytest.importorskip("scipy.spatial.transform")
    r0 = transform.Rotation.from_matrix(R0)

    def residual(x):
        R = (transform.Rotation.from_rotvec(x[1:4]) * r0).as_matrix()
        return (project(R, x[4:], x[0], BOARD) - points).ravel()

    fit = optimize.least_squares(residual, np.r_[f0, 0.0, 0.0, 0.0, h0], method="lm", xtol=1e-12, ftol=1e-12)
    return float(fit.x[0])


def measure(tilts=(20.0, 40.0, 60.0), sigma=1.0, trials=60, seed=5):
    """Rows (tilt, trials, failures plain, RMS plain, RMS corrected, RMS gold, coverage plain, coverage
    corrected) of the focal error in pixels, noise ``sigma`` px RMS 2-D, given to the solver."""
    rng = np.random.default_rng(seed)
    rows = []
    for tilt in tilts:
        R, h = camera(tilt)
        exact = project(R, h, F, BOARD)
        err = {"plain": [], "corrected": [], "gold": []}
        cover = {"plain": 0, "corrected": 0}
        failed = 0
        for _ in range(trials):
            pts = exact + rng.normal(scale=sigma / np.sqrt(2.0), size=exact.shape)
            corrected = solve_grid(pts, PP, SIZE, noise_px=sigma)
            err["corrected"].append(corrected["focal_px"] - F)
            err["gold"].append(gold_focal(pts, R, h, F) - F)
            lo, hi = corrected["focal_ci95_px"]
            cover["corrected"] += lo <= F <= hi
            try:
                plain = solve_grid(pts, PP, SIZE, noise_px=sigma, correction=False)
            except CalibrationError:
                failed += 1
                continue
            err["plain"].append(plain["focal_px"] - F)
            lo, hi = plain["focal_ci95_px"]
            cover["plain"] += lo <= F <= hi
        rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in err.items()}
        rows.append(
            (
                tilt,
                trials,
                failed,
                rms["plain"],
                rms["corrected"],
                rms["gold"],
                cover["plain"] / max(trials - failed, 1),
                cover["corrected"] / trials,
            )
        )
    return rows


def format_rows(rows, sigma=1.0):
    lines = [
        f"board, sigma = {sigma} px, f = {F} px: RMS focal error (px) and 95% interval coverage",
        " tilt  trials  plain  corrected   gold  plain/gold  corr/gold  cover plain  cover corr",
    ]
    for tilt, n, failed, rp, rc, rg, cp, cc in rows:
        note = f"  ({failed} plain failures)" if failed else ""
        lines.append(
            f"{tilt:5.0f} {n:7d} {rp:6.2f} {rc:10.3f} {rg:6.3f} {rp / rg:11.3f} {rc / rg:10.4f}"
            f" {cp:12.3f} {cc:11.3f}{note}"
        )
    return "\n".join(lines)


def test_correction_reaches_the_gold_standard():
    rows = measure(trials=20)
    print()
    print(format_rows(rows))
    for _, _, _, _, corrected, gold, _, _ in rows:
        assert corrected == pytest.approx(gold, rel=0.01)


if __name__ == "__main__":
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 500
    print(format_rows(measure(trials=n)))
