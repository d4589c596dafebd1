# SPDX-License-Identifier: GPL-3.0-or-later
"""A real-Blender screenshot of the undistorted background: docs/images/lens_background.png.

Run from the repository (needs ../shared/tools/real-blender):

    python scripts/lens_background_shot.py

It builds and installs the extension (scripts/gui_session.py --mode prepare), then, in the real GUI on a
virtual screen, loads the ``board_lens`` sample (k1 = -0.12), solves it, applies it to the scene camera with
the board added (Apply to Camera with a lens: the undistorted copy of the photo becomes the background), and
photographs the 3D View through the camera: the board's wireframe, drawn by Blender through the solved
camera, lies on the board of the undistorted photo. The numbers behind the picture are checked in
tests/blender/test_lens_ops.py (the board reprojects onto the undistorted copy within 0.5 px).

Inside Blender (``--python scripts/lens_background_shot.py -- --out DIR --image PNG``) it is the GUI session.
"""

import json
import os
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
REAL_BLENDER = os.path.join(os.path.dirname(ROOT), "shared", "tools", "real-blender")
ZIP = os.path.join(ROOT, "dist", "kanatani_calibration-0.1.0.zip")
SESSION = os.path.join(ROOT, "scripts", "gui_session.py")
OUTPUT = os.path.join(ROOT, "docs", "images", "lens_background.png")


def gui_session(out, image_path):
    """Inside the real Blender GUI: the steps of the module docstring, driven by a timer."""
    import bpy

    report = {"done": False, "errors": []}

    def finish():
        with open(os.path.join(out, "report.json"), "w", encoding="utf-8") as fh:
            json.dump(report, fh)
        bpy.ops.wm.quit_blender()

    def steps():
        window = bpy.context.window_manager.windows[0]
        screen = window.screen
        for name in ("Cube", "Light"):
            obj = bpy.data.objects.get(name)
            if obj is not None:
                bpy.data.objects.remove(obj)
        assert bpy.ops.kanatani.load_sample(sample="board_lens") == {"FINISHED"}
        image = next(i for i in bpy.data.images if i.name.startswith("board"))
        assert bpy.ops.kanatani.solve(image_name=image.name) == {"FINISHED"}
        assert bpy.ops.kanatani.apply_camera(image_name=image.name, target="SCENE", add_board=True) == {
            "FINISHED"
        }
        board = bpy.data.objects[f"{image.name} Board"]
        board.select_set(True)  # drawn in the selection colour over the photo's board lines
        bpy.context.view_layer.objects.active = board
        result = json.loads(image.kanatani.result_json)
        report["focal_px"] = result["focal_px"]
        report["background"] = [bg.image.name for bg in bpy.context.scene.camera.data.background_images]
        area = max((a for a in screen.areas if a.type == "VIEW_3D"), key=lambda a: a.width * a.height)
        region = next(r for r in area.regions if r.type == "WINDOW")
        with bpy.context.temp_override(window=window, area=area, region=region):
            bpy.ops.screen.screen_full_area()
        yield 0.5
        area = max((a for a in window.screen.areas if a.type == "VIEW_3D"), key=lambda a: a.width * a.height)
        region = next(r for r in area.regions if r.type == "WINDOW")
        space = area.spaces.active
        space.region_3d.view_perspective = "CAMERA"
        space.overlay.show_floor = False
        space.overlay.show_axis_x = space.overlay.show_axis_y = False
        space.show_region_toolbar = False
        space.show_region_ui = False
        with bpy.context.temp_override(window=window, area=area, region=region):
            bpy.ops.view3d.view_center_camera()
        yield 1.0
        shot = os.path.join(out, "screen.png")
        proc = subprocess.Popen(["import", "-window", "root", shot])
        while proc.poll() is None:
            yield 0.1
        # the 3D View's window region, X11 y from the top
        x, w, h = region.x, region.width, region.height
        y = window.height - (region.y + h)
        crop = subprocess.Popen(
            ["convert", shot, "-crop", f"{w}x{h}+{x}+{y}", "+repage", "-resize", "960x>", image_path]
        )
        while crop.poll() is None:
            yield 0.1
        report["done"] = os.path.isfile(image_path)

    gen = steps()

    def tick():
        try:
            return next(gen)
        except StopIteration:
            finish()
        except Exception as err:  # noqa: BLE001 - report it and quit; a GUI session must not hang
            report["errors"].append(f"{type(err).__name__}: {err}")
            finish()
        return None

    bpy.app.timers.register(tick, first_interval=1.0)


def main():
    if not os.access(REAL_BLENDER, os.X_OK):
        sys.exit(f"error: {REAL_BLENDER} is missing; the screenshot needs the real Blender.")
    subprocess.run(
        [sys.executable, os.path.join(ROOT, "scripts", "build_extension.py"), "--output-dir", "dist"],
        cwd=ROOT,
        check=True,
        capture_output=True,
    )
    with tempfile.TemporaryDirectory(prefix="kanatani_lensshot_", dir="/tmp") as out:
        env = dict(os.environ, BLENDER_USER_RESOURCES=os.path.join(out, "user"))
        prepare = [REAL_BLENDER, "run", "-b", "--factory-startup", "--python", SESSION, "--"]
        prepare += ["--mode", "prepare", "--zip", ZIP, "--out", out]
        subprocess.run(prepare, cwd=ROOT, env=env, capture_output=True, timeout=180, start_new_session=True)
        gui = [REAL_BLENDER, "gui", os.path.join(out, "start.blend"), "--python", os.path.abspath(__file__)]
        gui += ["--", "--out", out, "--image", OUTPUT]
        proc = subprocess.run(gui, cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)
        path = os.path.join(out, "report.json")
        if not os.path.isfile(path):
            sys.exit(f"error: the GUI session wrote no report:\n{(proc.stdout + proc.stderr)[-3000:]}")
        with open(path, encoding="utf-8") as fh:
            report = json.load(fh)
    if report["errors"] or not report["done"]:
        sys.exit(f"error: the screenshot session failed: {report}")
    print(f"wrote {os.path.relpath(OUTPUT, ROOT)} ({os.path.getsize(OUTPUT) // 1024} KB): {report}")
    return 0


if __name__ == "__main__":
    if "--" in sys.argv and "bpy" in sys.modules:
        args = sys.argv[sys.argv.index("--") + 1 :]
        gui_session(args[args.index("--out") + 1], args[args.index("--image") + 1])
    else:
        sys.exit(main())
