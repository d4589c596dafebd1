# SPDX-License-Identifier: GPL-3.0-or-later
"""Make the README screenshots in the real Blender GUI: docs/images/overlay.png and docs/images/panel.png.

    .venv/bin/python scripts/gui_screenshots.py [--sample opencv_chessboard/left11] [--images docs/images]

Needs ../shared/tools/real-blender (set up, run as root). Builds the extension zip, installs it into a
temporary Blender user directory, and runs scripts/gui_session.py in its screenshots mode: the sample is
loaded and solved, the marking tool hovers over the image (handle highlight and loupe), and the Image Editor
is captured without the sidebar (overlay.png), then with the Calibrate tab scrolled down to the result
(panel.png). ImageMagick inside the chroot crops them and writes 8-bit palette PNGs. Takes about 30 s.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
REAL_BLENDER = os.path.join(os.path.dirname(ROOT), "shared", "tools", "real-blender")
ZIP = os.path.join(ROOT, "dist", "kanatani_calibration-0.1.0.zip")
SESSION = os.path.join(ROOT, "scripts", "gui_session.py")
MAX_BYTES = 300_000


def run(args, env, timeout):
    proc = subprocess.run(
        [REAL_BLENDER, *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        start_new_session=True,
    )
    return proc.returncode, proc.stdout + proc.stderr


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sample", default="opencv_chessboard/left11", help="id of a bundled sample")
    ap.add_argument("--images", default=os.path.join(ROOT, "docs", "images"), help="where to write the PNGs")
    ap.add_argument("--panel-scroll", type=int, default=12, help="mouse-wheel steps down the sidebar")
    args = ap.parse_args()
    if not os.access(REAL_BLENDER, os.X_OK):
        sys.exit(f"error: {REAL_BLENDER} is missing; the screenshots need the real Blender.")
    build = subprocess.run(
        [sys.executable, os.path.join(ROOT, "scripts", "build_extension.py"), "--output-dir", "dist"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    if build.returncode != 0:
        sys.exit(f"error: building the extension failed:\n{build.stdout}{build.stderr}")
    images = os.path.abspath(args.images)
    if not images.startswith(ROOT + os.sep):
        sys.exit("error: --images must be inside the repository (the chroot sees only it and /tmp).")
    with tempfile.TemporaryDirectory(prefix="kanatani_shots_", dir="/tmp") as out:
        env = dict(os.environ, BLENDER_USER_RESOURCES=os.path.join(out, "user"))
        code, log = run(
            [
                "run",
                "-b",
                "--factory-startup",
                "--python",
                SESSION,
                "--",
                "--mode",
                "prepare",
                "--zip",
                ZIP,
                "--out",
                out,
            ],
            env,
            120,
        )
        if code != 0:
            sys.exit(f"error: preparing the Blender user directory failed:\n{log[-2000:]}")
        code, log = run(
            [
                "gui",
                os.path.join(out, "start.blend"),
                "--python",
                SESSION,
                "--",
                "--mode",
                "screenshots",
                "--out",
                out,
                "--sample",
                args.sample,
                "--images",
                images,
                "--panel-scroll",
                str(args.panel_scroll),
            ],
            env,
            240,
        )
        report_path = os.path.join(out, "report.json")
        if not os.path.isfile(report_path):
            sys.exit(f"error: the GUI session wrote no report:\n{log[-3000:]}")
        with open(report_path, encoding="utf-8") as fh:
            report = json.load(fh)
    failed = [c for c in report["checks"] if not c["ok"]] + [{"error": e} for e in report["errors"]]
    if failed or not report["done"]:
        sys.exit(f"error: the screenshot session failed: {json.dumps(failed, indent=1)}")
    for name in ("overlay.png", "panel.png"):
        path = os.path.join(images, name)
        size = os.path.getsize(path)
        print(f"wrote {os.path.relpath(path, ROOT)} ({size // 1024} KB)")
        if size > MAX_BYTES:
            sys.exit(f"error: {name} is {size} bytes, more than {MAX_BYTES}; crop or scale it further.")
    result = report.get("result") or {}
    if "focal_px" in result:
        lo, hi = result["focal_ci95_px"]
        print(f"sample {args.sample}: f = {result['focal_px']:.1f} px (95% {lo:.1f} to {hi:.1f} px)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
