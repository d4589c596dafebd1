# SPDX-License-Identifier: GPL-3.0-or-later
"""Detect Lines' CPU time per 640x480 York photo inside a real Blender binary, beside this Python.

The target of issue 12 is 0.3 s per 640x480 photo "in Blender's Python". bench/detect.py times the
detection in the venv (bpy 5.0.1's numpy 1.26, one BLAS thread). This script times the same photos, the
same way (the fastest of 3 detections per photo, process CPU time, median over the photos), in both:

- the real Blender of ../shared/tools/real-blender (Debian's Blender 4.3.2, its own Python and numpy), run
  as ``blender -b --factory-startup --python bench/detect_real_blender.py -- --time DIR``;
- this Python, one run after the other, so that the two see the machine in the same state.

York Urban is academic data: the grey photos are written as .npy to bench/_work/real_blender (not
committed) and read there; the script stops with a message when ../shared is absent.

    .venv/bin/python bench/detect_real_blender.py [--limit N]
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
WORK = os.path.join(HERE, "_work", "real_blender")
TOOL = os.path.join(ROOT, "..", "shared", "tools", "real-blender")
REPEATS = 3
if "--time" not in sys.argv:
    # this Python as bench/run.py and bench/detect.py run it (one BLAS thread); set before numpy loads.
    # Inside Blender its own setting stands.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def _time_dir(folder):
    """(numpy version, Python version, [fastest CPU seconds per photo]) of the photos listed in folder."""
    sys.path.insert(0, ROOT)
    import numpy as np

    from kanatani_addon.nvector import CalibrationError, detect_line_sets

    with open(os.path.join(folder, "photos.json")) as fh:
        photos = json.load(fh)
    best = []
    for name, pp in photos:
        gray = np.load(os.path.join(folder, name + ".npy"))
        times = []
        for _ in range(REPEATS):
            t0 = time.process_time()
            try:
                detect_line_sets(gray, principal_point=pp)
            except CalibrationError:
                pass
            times.append(time.process_time() - t0)
        best.append(min(times))
    return np.__version__, sys.version.split()[0], best


def _prepare(limit):
    sys.path.insert(0, HERE)
    import numpy as np
    from detect import YORK, _read_jpg_gray, york_photos
    from real import york_case

    if not os.path.isdir(YORK):
        raise SystemExit(f"York Urban is not at {YORK}; nothing to time.")
    os.makedirs(WORK, exist_ok=True)
    photos = []
    for path in york_photos()[:limit]:
        case = york_case(path)
        gray = _read_jpg_gray(os.path.join(os.path.dirname(path), case["name"] + ".jpg"))
        np.save(os.path.join(WORK, case["name"] + ".npy"), gray.astype(np.float32))
        photos.append([case["name"], [float(v) for v in case["pp"]]])
    with open(os.path.join(WORK, "photos.json"), "w") as fh:
        json.dump(photos, fh)
    return len(photos)


def main():
    argv = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else sys.argv[1:]
    if argv[:1] == ["--time"]:  # inside Blender
        npv, pyv, best = _time_dir(argv[1])
        print("RESULT " + json.dumps({"numpy": npv, "python": pyv, "best": best}), flush=True)
        return
    import numpy as np

    limit = int(argv[argv.index("--limit") + 1]) if "--limit" in argv else None
    n = _prepare(limit)
    if not os.path.exists(TOOL):
        raise SystemExit(f"No real Blender tool at {TOOL}.")
    rows = []
    out = subprocess.run(
        [TOOL, "run", "-b", "--factory-startup", "--python", os.path.abspath(__file__), "--", "--time", WORK],
        capture_output=True,
        text=True,
        timeout=1800,
    )
    found = [ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")]
    if not found:
        raise SystemExit("The real Blender run gave no result:\n" + out.stdout[-2000:] + out.stderr[-2000:])
    r = json.loads(found[-1][len("RESULT ") :])
    rows.append(("real Blender 4.3.2 (../shared/tools/real-blender)", r["python"], r["numpy"], r["best"]))
    npv, pyv, best = _time_dir(WORK)
    rows.append(("this Python (the venv: bpy 5.0.1's numpy), OPENBLAS_NUM_THREADS=1", pyv, npv, best))
    print(f"Detect Lines on {n} York photos (640 x 480), CPU s per photo, fastest of {REPEATS} runs each:\n")
    print("| where | Python | numpy | median | mean | max |")
    print("|---|---|---|---|---|---|")
    for where, pyv, npv, b in rows:
        print(f"| {where} | {pyv} | {npv} | {np.median(b):.3f} | {np.mean(b):.3f} | {np.max(b):.3f} |")


if __name__ == "__main__":
    main()
