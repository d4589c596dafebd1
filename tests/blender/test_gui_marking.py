# SPDX-License-Identifier: GPL-3.0-or-later
"""The marking tool in the REAL Blender GUI on a virtual screen, driven by xdotool.

scripts/gui_session.py does the work inside Blender (see its docstring): it draws lines with real mouse
drags, drags an endpoint, uses Shift precision, Esc, Ctrl-click, X and Ctrl+Z, clicks the nine board points
in grid mode, and checks that every mark is stored at the pixel the pointer was on (1e-3 px) and within 1 px
of the intended image point, that the live solve finds the focal length, and that the overlay is drawn in
the axis colours. This test launches it and asserts on its report.

It needs ../shared/tools/real-blender (or the path in KANATANI_REAL_BLENDER), set up (its chroot holds
Blender 4.3, Xvfb, xdotool and ImageMagick), and root for the chroot; otherwise it is skipped. Set
KANATANI_SKIP_GUI=1 to skip it anyway. It takes 30 to 60 s. Sessions of this project take turns through a
lock file: two on one virtual display would move each other's pointer.
"""

import contextlib
import fcntl
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
# KANATANI_REAL_BLENDER: where it is when the checkout has no ../shared (a git worktree, for example)
REAL_BLENDER = Path(
    os.environ.get("KANATANI_REAL_BLENDER", ROOT.parent / "shared" / "tools" / "real-blender")
)
CHROOT = Path(os.environ.get("BLENDER_CHROOT", "/opt/blender-trixie"))
ZIP = ROOT / "dist" / "kanatani_calibration-0.1.0.zip"
LOCK = Path("/tmp/kanatani_calibration_gui.lock")


def _unavailable():
    if os.environ.get("KANATANI_SKIP_GUI"):
        return "KANATANI_SKIP_GUI is set"
    if not REAL_BLENDER.is_file() or not os.access(REAL_BLENDER, os.X_OK):
        return f"no real Blender ({REAL_BLENDER} is missing)"
    # lexists: inside the chroot, ImageMagick's import is an absolute symlink (/etc/alternatives/...)
    if not all(os.path.lexists(CHROOT / "usr" / "bin" / name) for name in ("blender", "xdotool", "import")):
        return f"the real Blender is not set up (run {REAL_BLENDER} setup)"
    if hasattr(os, "geteuid") and os.geteuid() != 0:
        return "the real Blender's chroot needs root"
    return None


pytestmark = pytest.mark.skipif(_unavailable() is not None, reason=_unavailable() or "")


def _run(args, timeout, env, log):
    """Run real-blender in its own process group; on timeout the whole group (Xvfb, Blender) is ended."""
    with open(log, "w", encoding="utf-8") as fh:
        proc = subprocess.Popen(
            [str(REAL_BLENDER), *args],
            cwd=ROOT,
            env=env,
            stdout=fh,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        try:
            return proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
            fh.write(f"\n[test_gui_marking: stopped after {timeout} s]\n")
            return None


@contextlib.contextmanager
def gui_lock(timeout=600.0):
    """One GUI session of this project at a time: real-blender picks a random X display out of nine, and two
    sessions on one display would move each other's pointer."""
    with open(LOCK, "a+") as fh:
        started = time.monotonic()
        while True:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() - started > timeout:
                    pytest.fail(f"another GUI session held {LOCK} for {timeout:.0f} s")
                time.sleep(1.0)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _report(out, log):
    path = out / "report.json"
    if not path.is_file():
        pytest.fail(
            f"the GUI session wrote no report; its log ({log}) ends with:\n" + log.read_text()[-3000:]
        )
    return json.loads(path.read_text())


def test_marking_with_real_mouse_events(tmp_path_factory):
    # under /tmp, which the chroot shares at the same path
    out = tmp_path_factory.mktemp("gui_marking", numbered=True)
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
        _run(
            [
                "run",
                "-b",
                "--factory-startup",
                "--python",
                script,
                "--",
                "--mode",
                "prepare",
                "--zip",
                str(ZIP),
                "--out",
                str(out),
            ],
            90,
            env,
            log,
        )
        report = _report(out, log)
        assert report["done"] and not report["errors"], report

        (out / "report.json").unlink()
        log = out / "gui.log"
        code = _run(
            ["gui", str(out / "start.blend"), "--python", script, "--", "--mode", "test", "--out", str(out)],
            240,
            env,
            log,
        )
    report = _report(out, log)
    failed = [c for c in report["checks"] if not c["ok"]]
    assert not report["errors"], "\n".join(report["errors"])
    assert not failed, json.dumps(failed, indent=1)
    assert report["done"], f"the session stopped early (exit code {code}); see {log}"
    assert len(report["checks"]) >= 20
    assert report["blender"].startswith("4.")
