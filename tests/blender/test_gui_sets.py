# SPDX-License-Identifier: GPL-3.0-or-later
"""Drawing that goes where it is meant, in the REAL Blender GUI (issue 11), driven by xdotool.

scripts/gui_session.py --mode sets: a drag that starts 5 screen px from another set's line end draws a new
line in the active set and leaves the other line untouched; a press on the handle still moves it without
switching the active set; the keys 1 / 2 / 3 pick the X / Y / Z set (3 makes the Z set), also in the middle
of a drag. Skipped like test_gui_marking.py when the real Blender is not set up; takes 30 to 60 s.
"""

import json
import os
import subprocess
import sys

import pytest
from test_gui_marking import REAL_BLENDER, ROOT, ZIP, _report, _run, _unavailable, gui_lock

pytestmark = pytest.mark.skipif(_unavailable() is not None, reason=_unavailable() or "")


def run_session(tmp_path_factory, mode, timeout=240):
    """Build the extension, prepare a user directory and run gui_session.py in ``mode``; its report."""
    out = tmp_path_factory.mktemp(f"gui_{mode}", numbered=True)
    build = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "build_extension.py"), "--output-dir", "dist"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert build.returncode == 0, build.stdout + build.stderr
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(out / "user"))
    script = str(ROOT / "scripts" / "gui_session.py")
    with gui_lock():
        log = out / "prepare.log"
        args = ["run", "-b", "--factory-startup", "--python", script, "--", "--mode", "prepare"]
        _run([*args, "--zip", str(ZIP), "--out", str(out)], 90, env, log)
        report = _report(out, log)
        assert report["done"] and not report["errors"], report
        (out / "report.json").unlink()
        log = out / "gui.log"
        args = ["gui", str(out / "start.blend"), "--python", script, "--", "--mode", mode, "--out", str(out)]
        code = _run([*args, "--sample", "board_lines"], timeout, env, log)
    report = _report(out, log)
    report["_out"] = str(out)
    report["_code"] = code
    return report


def test_drags_near_other_lines_and_the_set_keys(tmp_path_factory):
    assert REAL_BLENDER.is_file()
    report = run_session(tmp_path_factory, "sets")
    failed = [c for c in report["checks"] if not c["ok"]]
    assert not report["errors"], "\n".join(report["errors"])
    assert not failed, json.dumps(failed, indent=1)
    assert report["done"], f"the session stopped early (exit code {report['_code']}); see {report['_out']}"
    assert len(report["checks"]) >= 8
