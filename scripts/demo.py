# SPDX-License-Identifier: GPL-3.0-or-later
"""The main job on a bundled sample, through the INSTALLED extension (never the source tree).

    python scripts/demo.py --zip dist/kanatani_calibration-0.1.0.zip --out out [--sample board]

Runs in Blender-as-a-module (bpy). The extension zip is installed into an isolated Blender user directory
(.cache/blender-user, via BLENDER_USER_RESOURCES), enabled, and then driven through its operators: load the
sample image and its marks, solve, apply the result to the scene camera, and export the annotated picture.
It prints a short report per sample and writes OUT/calibrated.blend and OUT/<sample>_overlay.png.
Re-running skips the install when the zip did not change.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import json
import math
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXT_ID = "kanatani_calibration"
MODULE = f"bl_ext.user_default.{EXT_ID}"
OPERATORS = f"{MODULE}.kanatani_addon.blender.operators"


def _sha256(path: str) -> str:
    with open(path, "rb") as fh:
        return hashlib.sha256(fh.read()).hexdigest()


def _fail(message: str) -> None:
    print(f"error: {message}", file=sys.stderr)
    sys.exit(2)


def install_extension(bpy, zip_path: str, user_dir: str) -> str:
    """Install (only when the zip changed) and enable the extension; return what was done."""
    import addon_utils

    stamp = os.path.join(user_dir, "installed-zip.sha256")
    digest = _sha256(zip_path)
    installed = os.path.isfile(stamp) and open(stamp).read().strip() == digest
    if installed and MODULE in {m.__name__ for m in addon_utils.modules(refresh=True)}:
        if MODULE not in bpy.context.preferences.addons:
            bpy.ops.preferences.addon_enable(module=MODULE)
        action = "already installed (zip unchanged)"
    else:
        res = bpy.ops.extensions.package_install_files(
            filepath=zip_path, repo="user_default", enable_on_install=True, overwrite=True
        )
        if "FINISHED" not in res:
            _fail(f"installing {zip_path} failed; rebuild it with `make build`.")
        with open(stamp, "w") as fh:
            fh.write(digest + "\n")
        action = "installed"
    if MODULE not in bpy.context.preferences.addons:
        _fail("the extension did not enable; run `make test-blender` to see why.")
    return action


def _call(op, **kwargs):
    """Run an extension operator; its own error report becomes a one-line error here."""
    try:
        res = op(**kwargs)
    except RuntimeError as err:  # operators raise RuntimeError carrying their ERROR report
        _fail(str(err).replace("Error: ", "").strip())
    if "FINISHED" not in res:
        _fail(f"{op.idname_py()} did not finish ({res}).")


def euler_xyz_deg(matrix) -> tuple[float, float, float]:
    return tuple(math.degrees(a) for a in matrix.to_euler("XYZ"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--zip", default=os.path.join(ROOT, "dist", f"{EXT_ID}-0.1.0.zip"))
    ap.add_argument("--out", default=os.path.join(ROOT, "out"))
    ap.add_argument(
        "--sample",
        action="append",
        help="a sample id of samples/index.json (repeatable); default: the main samples",
    )
    args = ap.parse_args()
    if not os.path.isfile(args.zip):
        _fail(f"the extension zip {args.zip} does not exist; build it with `make build`.")

    user_dir = os.path.join(ROOT, ".cache", "blender-user")
    os.makedirs(user_dir, exist_ok=True)
    os.environ["BLENDER_USER_RESOURCES"] = user_dir  # must be set before bpy starts
    t0 = time.perf_counter()
    import bpy

    action = install_extension(bpy, os.path.abspath(args.zip), user_dir)
    t_install = time.perf_counter() - t0

    bpy.ops.wm.read_factory_settings(use_empty=True)
    if MODULE not in bpy.context.preferences.addons:  # factory settings reset the add-on list
        bpy.ops.preferences.addon_enable(module=MODULE)
    bpy.context.preferences.filepaths.save_version = 0  # no .blend1 backups in out/
    print(
        f"Kanatani Camera Calibration demo: extension {action} in {os.path.relpath(user_dir, ROOT)}"
        f" ({t_install:.1f} s incl. Blender start)"
    )
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(ROOT, "samples", "index.json")) as fh:
        index = json.load(fh)
    main = index["main"]
    samples = args.sample or [main[k] for k in ("real", "lens", "synthetic") if k in main]
    written = []
    for name in samples:  # the last one becomes the scene camera
        written.append(calibrate(bpy, name, index["samples"].get(name, {}), args.out))
    blend = os.path.abspath(os.path.join(args.out, "calibrated.blend"))
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    print(f"wrote {os.path.relpath(blend, ROOT)}, " + ", ".join(os.path.relpath(p, ROOT) for p in written))
    return 0


def calibrate(bpy, sample: str, entry: dict, out_dir: str) -> str:
    """Load, solve, apply and draw one bundled sample through the extension; print its report."""
    ops = bpy.ops.kanatani
    before = set(bpy.data.images.keys())
    offered = {sample_id for sample_id, _, _ in importlib.import_module(OPERATORS).list_samples()}
    if sample in offered or not entry:
        _call(ops.load_sample, sample=sample)
    else:
        # Not in the zip (the OpenCV photos are Apache-2.0, samples/README.md): the repository's files, the
        # way Load Sample would load them (image packed, marks imported).
        image = bpy.data.images.load(os.path.join(ROOT, "samples", entry["image"]), check_existing=True)
        image.pack()
        _call(
            ops.import_marks, image_name=image.name, filepath=os.path.join(ROOT, "samples", entry["problem"])
        )
    new = [name for name in bpy.data.images.keys() if name not in before]
    if not new:
        _fail(f"the sample '{sample}' did not load an image.")
    image = bpy.data.images[new[0]]
    _call(ops.solve, image_name=image.name)
    settings = image.kanatani
    if settings.error:
        _fail(settings.error)
    result = json.loads(settings.result_json)
    _call(ops.apply_camera, image_name=image.name, target="NEW", add_board=True)
    picture = os.path.abspath(os.path.join(out_dir, f"{sample}_overlay.png"))
    _call(ops.export_overlay_image, image_name=image.name, filepath=picture)

    cam_obj = bpy.context.scene.camera
    cam = cam_obj.data
    f, (lo, hi) = result["focal_px"], result["focal_ci95_px"]
    mm = cam.lens / f
    print(
        f"\nsample '{sample}': {entry.get('kind', 'image')}, {image.size[0]}x{image.size[1]} px,"
        f" {result['mode']} mode"
    )
    print(f"  focal length   {f:.2f} px  95% [{lo:.2f}, {hi:.2f}] px")
    print(
        f"                 {cam.lens:.3f} mm  95% [{lo * mm:.3f}, {hi * mm:.3f}] mm"
        f"  (sensor {cam.sensor_width:.1f} mm, fit {cam.sensor_fit})"
    )
    print(f"  field of view  {math.degrees(cam.angle_x):.2f} x {math.degrees(cam.angle_y):.2f} deg")
    loc = cam_obj.matrix_world.translation
    rot = euler_xyz_deg(cam_obj.matrix_world)
    print(
        f"  camera         position ({loc.x:.4f}, {loc.y:.4f}, {loc.z:.4f})"
        f"  rotation XYZ ({rot[0]:.2f}, {rot[1]:.2f}, {rot[2]:.2f}) deg"
    )
    print(
        f"  marks          noise {result['noise_px']:.3f} px ({result['noise_source']}),"
        f" X-Y angle {result['orthogonality_deg']:.3f} deg"
    )
    lens = result.get("lens_distortion")
    if lens:
        print(
            f"  lens           k1 {lens['k1']:+.4f}, k2 {lens['k2']:+.4f}, k3 {lens['k3']:+.4f}"
            f" (marks undistorted; f settled in {lens['focal_iterations']} solves)"
        )
    for warning in result.get("warnings", []):
        print(f"  warning        {warning}")
    truth_path = os.path.join(ROOT, "samples", entry.get("truth", "-"))
    if os.path.isfile(truth_path):
        with open(truth_path) as fh:
            truth = json.load(fh)
        df = 100.0 * (f - truth["focal_px"]) / truth["focal_px"]
        inside = "inside" if lo <= truth["focal_px"] <= hi else "OUTSIDE"
        dpos = math.dist(tuple(loc), truth["camera_position"])
        print(
            f"  ground truth   f {truth['focal_px']:.2f} px ({df:+.3f}%, {inside} the 95% interval),"
            f" camera {dpos:.2e} from the true position"
        )
    return picture


if __name__ == "__main__":
    sys.exit(main())
