# SPDX-License-Identifier: GPL-3.0-or-later
"""Anti-aliased synthetic renders of the paper's 3x3 grid board and of a chessboard, with exact ground truth.

Used by test_edges*.py and test_detect*.py (importable as a module: pytest puts this folder on sys.path).
The renderer traces ss x ss rays per pixel (box filter = exact pixel-area average in the limit), in linear
intensities, then optionally blurs (Gaussian), adds noise and quantises to 8 bits. The scene follows the
project conventions: camera frame x right, y down, z forward; the paper's R has the scene axes e1, e2, e3 as
rows in camera coordinates; X_cam = R^T (X_scene - h).
"""

import numpy as np


def look_at_rotation(position, target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)):
    """The paper's R (rows e1, e2, e3 in camera coordinates) of a camera at `position` looking at `target`."""
    position = np.asarray(position, float)
    z = np.asarray(target, float) - position
    z /= np.linalg.norm(z)
    x = np.cross(z, -np.asarray(up, float))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    cam_axes_in_scene = np.stack([x, y, z], axis=1)  # columns: camera axes in scene coordinates
    # v_scene = C v_cam with C = cam_axes_in_scene; the paper: v_cam = R^T v_scene, so R = C.
    return cam_axes_in_scene


def roll(R, degrees):
    """Rotate the camera about its optical axis."""
    a = np.radians(degrees)
    rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
    return R @ rz


class Camera:
    def __init__(self, f, size, R, h, principal_point=None):
        self.f = float(f)
        self.size = (int(size[0]), int(size[1]))
        self.R = np.asarray(R, float)
        self.h = np.asarray(h, float)
        self.pp = np.array(
            principal_point if principal_point is not None else (size[0] / 2, size[1] / 2), float
        )

    def homography(self):
        """3x3 H mapping board plane points (X, Y, 1) (Z = 0) to homogeneous pixels."""
        K = np.array([[self.f, 0, self.pp[0]], [0, self.f, self.pp[1]], [0, 0, 1.0]])
        Rt = self.R.T
        t = -Rt @ self.h
        return K @ np.column_stack([Rt[:, 0], Rt[:, 1], t])

    def project(self, pts_xy):
        """(N, 2) board points (Z = 0) -> (N, 2) pixels."""
        p = np.column_stack([pts_xy, np.ones(len(pts_xy))]) @ self.homography().T
        return p[:, :2] / p[:, 2:3]

    def image_line(self, board_line):
        """Board line (A, B, C): A X + B Y + C = 0 -> image line (a, b, c), a^2 + b^2 = 1."""
        n = np.linalg.inv(self.homography()).T @ np.asarray(board_line, float)
        return n / np.hypot(n[0], n[1])

    def to_board(self, x, y):
        """Pixels -> board coordinates (X, Y) and a mask of rays that hit the plane in front of the camera."""
        Hinv = np.linalg.inv(self.homography())
        u = Hinv[0, 0] * x + Hinv[0, 1] * y + Hinv[0, 2]
        v = Hinv[1, 0] * x + Hinv[1, 1] * y + Hinv[1, 2]
        w = Hinv[2, 0] * x + Hinv[2, 1] * y + Hinv[2, 2]
        # In front of the camera: depth of the plane point > 0.
        dc = np.stack([(x - self.pp[0]) / self.f, (y - self.pp[1]) / self.f, np.ones_like(x)])
        ds = np.tensordot(self.R, dc, axes=1)
        lam = -self.h[2] / ds[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            return u / w, v / w, lam > 0


# ---- scenes: a function (X, Y) -> linear intensity, and their straight lines

GRID_LINE_WIDTH = 0.04
GRID_BOARD_HALF = 1.45
WHITE, BLACK, BACKGROUND = 0.85, 0.06, 0.32


def grid_board_shade(X, Y, line_width=GRID_LINE_WIDTH, half=GRID_BOARD_HALF, extend=0.15):
    """The paper's board: three dark lines each way (X, Y = -1, 0, 1, from -1-extend to 1+extend) on white."""
    out = np.full(X.shape, BACKGROUND)
    board = (np.abs(X) <= half) & (np.abs(Y) <= half)
    out[board] = WHITE
    hw = line_width / 2
    reach = 1 + extend + hw
    on = np.zeros(X.shape, bool)
    for c in (-1.0, 0.0, 1.0):
        on |= (np.abs(X - c) <= hw) & (np.abs(Y) <= reach)
        on |= (np.abs(Y - c) <= hw) & (np.abs(X) <= reach)
    out[on] = BLACK
    return out


def chessboard_shade(X, Y, inner=(9, 6), margin=0.6):
    """A chessboard of unit squares with inner corners at X = 0..inner[0]-1, Y = 0..inner[1]-1, white margin.

    The squares cover [-1, inner[0]] x [-1, inner[1]] (OpenCV's 9 x 6 board by default).
    """
    out = np.full(X.shape, BACKGROUND)
    x1, y1 = inner[0], inner[1]
    board = (X >= -1 - margin) & (X <= x1 + margin) & (Y >= -1 - margin) & (Y <= y1 + margin)
    out[board] = WHITE
    inside = (X >= -1) & (X < x1) & (Y >= -1) & (Y < y1)
    with np.errstate(invalid="ignore"):
        parity = (np.floor(X).astype(np.int64) + np.floor(Y).astype(np.int64)) % 2 == 0
    out[inside & parity] = BLACK
    return out


def chessboard_lines(inner=(9, 6)):
    """Board segments through the inner corners: rows (Y = j, X from 0 to inner[0]-1), then columns."""
    rows = [((0.0, float(j)), (inner[0] - 1.0, float(j))) for j in range(inner[1])]
    cols = [((float(i), 0.0), (float(i), inner[1] - 1.0)) for i in range(inner[0])]
    return rows, cols


def render(camera, shade, ss=6, blur_px=0.0, noise=0.0, seed=0, quantise=True, chunk_rows=64):
    """(H, W) image of shade(X, Y) through `camera`: ss x ss rays per pixel, then blur, noise, 8 bits."""
    W, H = camera.size
    img = np.empty((H, W))
    sub = (np.arange(ss) + 0.5) / ss
    for r0 in range(0, H, chunk_rows):
        r1 = min(H, r0 + chunk_rows)
        yy = (np.arange(r0, r1)[:, None] + sub[None, :]).reshape(-1)
        xx = (np.arange(W)[:, None] + sub[None, :]).reshape(-1)
        x, y = np.meshgrid(xx, yy)
        X, Y, front = camera.to_board(x, y)
        val = np.where(front, shade(np.where(front, X, 1e9), np.where(front, Y, 1e9)), BACKGROUND)
        img[r0:r1] = val.reshape(r1 - r0, ss, W, ss).mean(axis=(1, 3))
    if blur_px > 0:
        img = gaussian_blur(img, blur_px)
    if noise > 0:
        img = img + np.random.default_rng(seed).normal(0.0, noise, img.shape)
    if quantise:
        return np.clip(np.round(img * 255), 0, 255).astype(np.uint8)
    return img


def gaussian_blur(img, sigma):
    r = int(np.ceil(4 * sigma))
    t = np.arange(-r, r + 1)
    k = np.exp(-0.5 * (t / sigma) ** 2)
    k /= k.sum()
    pad = np.pad(img, r, mode="edge")
    tmp = sum(k[i] * pad[:, i : i + img.shape[1]] for i in range(2 * r + 1))
    return sum(k[i] * tmp[i : i + img.shape[0], :] for i in range(2 * r + 1))


def grid_lines(extend=0.0):
    """The six board lines l1..l6 of docs/paper-notes.md as (board_line (A,B,C), (start XY, end XY)).

    l1..l3 through {P1,P2,P3}, {P8,P9,P4}, {P7,P6,P5}: Y = 1, 0, -1 (X varies: the 'x' set);
    l4..l6 through {P1,P8,P7}, {P2,P9,P6}, {P3,P4,P5}: X = -1, 0, 1 (the 'y' set).
    """
    e = 1.0 + extend
    out = []
    for c in (1.0, 0.0, -1.0):
        out.append(((0.0, 1.0, -c), ((-e, c), (e, c))))
    for c in (-1.0, 0.0, 1.0):
        out.append(((1.0, 0.0, -c), ((c, e), (c, -e))))
    return out


def grid_points_board():
    """P1..P9 on the board (Fig. 8): P9 origin, e1 towards P4, e2 towards P2."""
    return np.array([[-1, 1], [0, 1], [1, 1], [1, 0], [1, -1], [0, -1], [-1, -1], [-1, 0], [0, 0]], float)


def default_camera(size=(960, 720), f=900.0, position=(1.6, -2.6, 3.2), roll_deg=8.0):
    R = roll(look_at_rotation(position), roll_deg)
    return Camera(f, size, R, position)


def line_rms_distance(line, segment, samples=50):
    """RMS distance (px) of the true segment's points from a fitted line (a, b, c) with a^2 + b^2 = 1."""
    p = np.linspace(segment[:2], segment[2:], samples)
    d = p @ np.asarray(line)[:2] + line[2]
    return float(np.sqrt(np.mean(d**2)))


def perturb_segment(segment, rng, offset_px=3.0, angle_deg=2.0):
    """Turn a segment about its middle by up to angle_deg and shift it sideways by up to offset_px."""
    p1, p2 = np.asarray(segment[:2], float), np.asarray(segment[2:], float)
    mid = (p1 + p2) / 2
    a = np.radians(rng.uniform(-angle_deg, angle_deg))
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    d = p2 - p1
    n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
    shift = rng.uniform(-offset_px, offset_px) * n + rng.uniform(-0.05, 0.05) * d
    q1 = mid + rot @ (p1 - mid) + shift
    q2 = mid + rot @ (p2 - mid) + shift
    return np.concatenate([q1, q2])


def test_render_matches_projection():
    """The renderer follows the pixel convention: a board line's dark core is where it is projected."""
    cam = default_camera(size=(320, 240), f=300.0)
    img = render(cam, grid_board_shade, ss=4, quantise=False)
    p9 = cam.project(np.array([[0.0, 0.0]]))[0]
    col, row = int(p9[0]), int(p9[1])  # pixel containing P9 (centre at +0.5)
    assert img[row, col] < 0.5 * (WHITE + BLACK)
    # Exact homography round trip.
    X, Y, front = cam.to_board(np.array([p9[0]]), np.array([p9[1]]))
    assert front[0] and abs(X[0]) < 1e-9 and abs(Y[0]) < 1e-9
