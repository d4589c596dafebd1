# SPDX-License-Identifier: GPL-3.0-or-later
"""(Re)create everything in samples/ deterministically.

    .venv/bin/python scripts/make_samples.py                 # all samples
    .venv/bin/python scripts/make_samples.py --only board    # the rendered boards (needs bpy)
    .venv/bin/python scripts/make_samples.py --only board_lens  # samples/board/ through a barrel lens
    .venv/bin/python scripts/make_samples.py --only opencv   # the OpenCV photos (needs ../shared/datasets)

samples/board/ and samples/board_portrait/ are rendered by scripts/render_board.py in headless Blender (the
venv's bpy) from the named cameras ``landscape`` and ``portrait``; their problem files hold the exact
projections of the board points. samples/opencv_chessboard/ converts the 13 undistorted OpenCV photos of
<repo>/../shared/datasets/opencv_chessboard into problem files (lines mode, corner rows and columns as
edge-point lines) and truth files (OpenCV's calibration in the project's conventions). See samples/README.md.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
SAMPLES = os.path.join(REPO, "samples")
SHARED_OPENCV = os.path.join(os.path.dirname(REPO), "shared", "datasets", "opencv_chessboard")
sys.path.insert(0, HERE)

import render_board as rb  # noqa: E402

# The photo the demo and the tests use as the main real sample: well tilted (34.5 deg) and its
# vanishing-point focal length agrees with OpenCV's calibration within 0.3 %.
MAIN_OPENCV_IMAGE = "left11"
OPENCV_IMAGES = [f"left{i:02d}" for i in (1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 12, 13, 14)]
OPENCV_SQUARE_M = 0.025
OPENCV_COLS, OPENCV_ROWS = 9, 6
# Our scene frame is OpenCV's board frame turned 180 degrees about its X axis, so that Z = X x Y points
# towards the camera: X_scene = F X_board.
SCENE_FROM_OPENCV_BOARD = np.diag([1.0, -1.0, -1.0])

BOARD_SAMPLES = {"board": "landscape", "board_portrait": "portrait"}
BOARD_SAMPLES_PER_PIXEL = 32


def write_json(path: str, data) -> None:
    with open(path, "w") as fh:
        json.dump(data, fh, indent=1)
        fh.write("\n")


def make_board(name: str, preset: str) -> dict:
    """Render samples/NAME/board.png and write its problem and truth files."""
    cfg = rb.PRESETS[preset]
    out = os.path.join(SAMPLES, name)
    os.makedirs(out, exist_ok=True)
    camera = rb.camera_matrix_from_view(
        cfg["tilt_deg"], cfg["azimuth_deg"], cfg["roll_deg"], cfg["distance"], cfg["target"]
    )
    truth = rb.render_board(
        os.path.join(out, "board.png"),
        cfg["width"],
        cfg["height"],
        None,
        camera,
        1.0,
        lens_mm=cfg["lens_mm"],
        sensor_width_mm=cfg["sensor_width_mm"],
        sensor_fit=cfg["sensor_fit"],
        samples=BOARD_SAMPLES_PER_PIXEL,
        seed=0,
        verify=True,
    )
    truth["image"] = "board.png"
    truth["preset"] = preset
    truth["command"] = f"python scripts/render_board.py --preset {preset} --samples {BOARD_SAMPLES_PER_PIXEL}"
    write_json(os.path.join(out, "truth.json"), truth)
    write_json(os.path.join(out, "board.problem.json"), rb.grid_problem(truth))
    write_json(os.path.join(out, "board_lines.problem.json"), rb.lines_problem(truth))
    return truth


# ----------------------------------------------------------------------------------------------------------
# OpenCV photos
# ----------------------------------------------------------------------------------------------------------


def opencv_truth(data: dict) -> dict:
    """OpenCV's calibration of one photo in the project's conventions (pixels +0.5, scene frame F X_board)."""
    w, h = data["width"], data["height"]
    f = float(data["focal_px"])
    pp = [float(data["principal_point"][0]) + 0.5, float(data["principal_point"][1]) + 0.5]
    rb_cam = np.array(data["R_world_to_camera"], dtype=float)  # X_cam = Rb X_board + t
    t = np.array(data["tvec"], dtype=float)
    # X_cam = Rb F X_scene + t = R^T (X_scene - h): R = F Rb^T, h = -R t.
    r = SCENE_FROM_OPENCV_BOARD @ rb_cam.T
    h_pos = -r @ t
    cmw = np.eye(4)
    cmw[:3, :3] = r @ rb.BLENDER_FROM_CAMERA
    cmw[:3, 3] = h_pos
    corners_board = np.array(data["corners_board_m"], dtype=float)
    corners_scene = corners_board @ SCENE_FROM_OPENCV_BOARD.T
    return {
        "image": data["name"] + ".png",
        "image_size": [int(w), int(h)],
        "focal_px": f,
        "principal_point": pp,
        "rotation": r.tolist(),
        "camera_position": h_pos.tolist(),
        "camera_distance": float(np.linalg.norm(h_pos)),
        "camera_matrix_world": cmw.tolist(),
        "square_size": OPENCV_SQUARE_M,
        "board_inner_corners": [OPENCV_COLS, OPENCV_ROWS],
        "corners_scene": corners_scene.tolist(),
        "corners_px": (np.array(data["corners_px"], dtype=float) + 0.5).tolist(),
        "tilt_deg": float(np.degrees(np.arccos(abs(r[2, 2])))),
        "opencv": {
            "rvec": data["rvec"],
            "tvec": data["tvec"],
            "R_world_to_camera": data["R_world_to_camera"],
            "principal_point_opencv_px": data["principal_point"],
            "f_from_vanishing_points_px": data["checks"]["f_from_vps_px"],
            "reprojection_rms_px": data["checks"]["reproj_rms_yml_pose_px"],
        },
        "source": data["source"],
        "licence": "Apache-2.0 (OpenCV); see samples/README.md and LICENSE-Apache-2.0",
        "conventions": (
            "pixels: top-left image corner origin, top-left pixel centre (0.5, 0.5) = OpenCV + 0.5; "
            "scene frame = OpenCV board frame rotated 180 deg about X: X = X_board, Y = -Y_board, "
            "Z = -Z_board = X x Y towards the camera, origin at corner 0 (row 0, column 0), metres; "
            "rotation: the paper's R, rows = scene axes in camera coordinates (x right, y down, z forward); "
            "camera_position: h in scene coordinates; "
            "camera_matrix_world = [[R diag(1,-1,-1), h], [0,0,0,1]]; "
            "corner k = row * 9 + column as in OpenCV"
        ),
    }


def opencv_problem(data: dict, truth: dict) -> dict:
    """Lines-mode problem: rows towards +X (column 0 -> 8), columns towards +Y = -Y_board (row 5 -> 0)."""
    corners = np.array(truth["corners_px"]).reshape(OPENCV_ROWS, OPENCV_COLS, 2)

    def line(points, segment):
        seg = np.asarray(segment, dtype=float) + 0.5
        # The dataset's segment is the total-least-squares line cut at the first and last corner; orient it
        # like the edge points.
        if np.linalg.norm(seg[:2] - points[0]) > np.linalg.norm(seg[2:] - points[0]):
            seg = np.concatenate([seg[2:], seg[:2]])
        return {"edge_points": points.tolist(), "endpoints": seg.tolist()}

    rows = [line(corners[i], data["lines"]["board_x"][i]) for i in range(OPENCV_ROWS)]
    cols = [line(corners[::-1, j], data["lines"]["board_y"][j]) for j in range(OPENCV_COLS)]
    return {
        "image_size": truth["image_size"],
        "principal_point": truth["principal_point"],
        "lines": {"x": rows, "y": cols},
        "scale": {
            "origin": corners[0, 0].tolist(),
            "point": corners[0, OPENCV_COLS - 1].tolist(),
            "distance": (OPENCV_COLS - 1) * OPENCV_SQUARE_M,
        },
    }


def make_opencv() -> None:
    if not os.path.isdir(SHARED_OPENCV):
        raise SystemExit(f"the OpenCV dataset is not at {SHARED_OPENCV}; only the boards can be made")
    out = os.path.join(SAMPLES, "opencv_chessboard")
    os.makedirs(out, exist_ok=True)
    for name in OPENCV_IMAGES:
        with open(os.path.join(SHARED_OPENCV, name + ".json")) as fh:
            data = json.load(fh)
        shutil.copyfile(os.path.join(SHARED_OPENCV, name + ".png"), os.path.join(out, name + ".png"))
        truth = opencv_truth(data)
        write_json(os.path.join(out, name + ".truth.json"), truth)
        write_json(os.path.join(out, name + ".problem.json"), opencv_problem(data, truth))
    licence = "/usr/share/common-licenses/Apache-2.0"
    if os.path.exists(licence):
        shutil.copyfile(licence, os.path.join(out, "LICENSE-Apache-2.0"))


# ----------------------------------------------------------------------------------------------------------
# The board through a lens
# ----------------------------------------------------------------------------------------------------------
# samples/board_lens/ is samples/board/ as a barrel lens would show it (OpenCV's radial model, distortion.py):
# the picture is resampled through the lens and the exact marks are distorted with it, so solving with the
# lens gives the board's true camera, and solving without it does not.
LENS_SAMPLE = "board_lens"
LENS_SOURCE = "board"
LENS_K = (-0.12, 0.0, 0.0)


def _bilinear(img, x, y):
    """img (H, W, C) sampled at pixel coordinates x, y (pixel centres at +0.5), edge pixels repeated."""
    h, w = img.shape[:2]
    fx, fy = np.clip(x - 0.5, 0, w - 1), np.clip(y - 0.5, 0, h - 1)
    x0, y0 = np.minimum(fx.astype(int), w - 2), np.minimum(fy.astype(int), h - 2)
    ax, ay = (fx - x0)[..., None], (fy - y0)[..., None]
    top = img[y0, x0] * (1 - ax) + img[y0, x0 + 1] * ax
    bottom = img[y0 + 1, x0] * (1 - ax) + img[y0 + 1, x0 + 1] * ax
    return top * (1 - ay) + bottom * ay


def make_board_lens() -> dict:
    from PIL import Image

    sys.path.insert(0, REPO)
    from kanatani_addon.nvector.distortion import distort_pixels, undistort_pixels

    src = os.path.join(SAMPLES, LENS_SOURCE)
    out = os.path.join(SAMPLES, LENS_SAMPLE)
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(src, "truth.json")) as fh:
        truth = json.load(fh)
    f, c = truth["focal_px"], truth["principal_point"]
    w, h = truth["image_size"]
    pinhole = np.asarray(Image.open(os.path.join(src, "board.png")).convert("RGB"), dtype=np.float64)
    # each photo pixel shows the pinhole picture at its undistorted position
    ys, xs = np.mgrid[0:h, 0:w] + 0.5
    u = undistort_pixels(np.c_[xs.ravel(), ys.ravel()], c, f, LENS_K)
    photo = _bilinear(pinhole, u[:, 0].reshape(h, w), u[:, 1].reshape(h, w))
    Image.fromarray(np.clip(np.rint(photo), 0, 255).astype(np.uint8)).save(
        os.path.join(out, "board.png"), optimize=True
    )

    def distort(points):
        return distort_pixels(np.asarray(points, float).reshape(-1, 2), c, f, LENS_K)

    lens = {"k1": LENS_K[0], "k2": LENS_K[1], "k3": LENS_K[2]}
    for name in ("board.problem.json", "board_lines.problem.json"):
        with open(os.path.join(src, name)) as fh:
            prob = json.load(fh)
        if "grid" in prob:
            prob["grid"]["points"] = distort(prob["grid"]["points"]).tolist()
        for key, lines in (prob.get("lines") or {}).items():
            prob["lines"][key] = distort(lines).reshape(-1, 4).tolist()
        for key in ("origin", "point"):
            if key in (prob.get("scale") or {}):
                prob["scale"][key] = distort(prob["scale"][key])[0].tolist()
        prob["lens_distortion"] = lens
        write_json(os.path.join(out, name), prob)
    truth = {
        **truth,
        "lens_distortion": lens,
        "image": "board.png",
        "command": "python scripts/make_samples.py --only board_lens (from samples/board/)",
    }
    truth.pop("verification", None)
    write_json(os.path.join(out, "truth.json"), truth)
    return truth


def write_index() -> None:
    """samples/index.json: every sample's image, problem(s) and truth, relative to samples/."""
    samples = {}
    for name in BOARD_SAMPLES:
        samples[name] = {
            "kind": "rendered board",
            "image": f"{name}/board.png",
            "problem": f"{name}/board.problem.json",
            "problem_lines": f"{name}/board_lines.problem.json",
            "truth": f"{name}/truth.json",
        }
    samples[LENS_SAMPLE] = {
        "kind": "rendered board, lens distortion",
        "image": f"{LENS_SAMPLE}/board.png",
        "problem": f"{LENS_SAMPLE}/board.problem.json",
        "problem_lines": f"{LENS_SAMPLE}/board_lines.problem.json",
        "truth": f"{LENS_SAMPLE}/truth.json",
    }
    for name in OPENCV_IMAGES:
        samples["opencv_" + name] = {
            "kind": "photo (OpenCV, Apache-2.0)",
            "image": f"opencv_chessboard/{name}.png",
            "problem": f"opencv_chessboard/{name}.problem.json",
            "truth": f"opencv_chessboard/{name}.truth.json",
        }
    write_json(
        os.path.join(SAMPLES, "index.json"),
        {
            "main": {"synthetic": "board", "real": "opencv_" + MAIN_OPENCV_IMAGE, "lens": LENS_SAMPLE},
            "samples": samples,
        },
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="Recreate samples/ deterministically.")
    p.add_argument("--only", choices=["board", "board_lens", "opencv"], help="make only these samples")
    args = p.parse_args(argv)
    if args.only in (None, "board"):
        for name, preset in BOARD_SAMPLES.items():
            truth = make_board(name, preset)
            v = truth["verification"]["ridge_minus_centre_line_px"]
            print(
                f"{name}: f = {truth['focal_px']:.4f} px, tilt {truth['tilt_deg']:.1f} deg, "
                f"ridge vs projected line max {v['max_abs']:.3f} px, rms {v['rms']:.3f} px"
            )
    if args.only in (None, "board", "board_lens"):
        make_board_lens()
        print(f"{LENS_SAMPLE}: {LENS_SOURCE} through a lens with k1 = {LENS_K[0]}")
    if args.only in (None, "opencv"):
        make_opencv()
        print(f"opencv_chessboard: {len(OPENCV_IMAGES)} images, main sample {MAIN_OPENCV_IMAGE}")
    write_index()
    return 0


if __name__ == "__main__":
    sys.exit(main())
