# SPDX-License-Identifier: GPL-3.0-or-later
"""Fixtures for the extension tests: the built zip installed into an isolated Blender user directory.

Runs in two hosts:
- the venv's bpy module (``make test-blender``): BLENDER_USER_RESOURCES is pointed at a fresh temporary
  directory before bpy is imported, and the zip is (re)built with scripts/build_extension.py first;
- a real Blender binary (``scripts/run_real_blender_tests.py``): Blender is already running, with
  BLENDER_USER_RESOURCES set by the runner, and the zip given in KANATANI_TEST_ZIP.

Either way the check that the user directory really is the temporary one comes first: installing into a real
user profile would be a defect of the test suite. Operator tests drive the INSTALLED extension through
``bpy.ops.kanatani.*``; pure helpers are taken from the installed package too (``installed(...)``), never
from the source tree.

Every test here but the real-GUI one (test_gui_marking.py, which starts its own Blender) needs bpy; without
it they are not collected. The pure interaction logic (the tool's state
machine, the overlay geometry and raster) is tested in tests/ui/, which needs no Blender.
"""

import importlib
import os
import subprocess
import sys
import tempfile

import pytest

_IN_BLENDER = sys.modules.get("bpy") is not None  # a real Blender imports bpy before any script runs
if not _IN_BLENDER:
    # tests/conftest.py picked the directory before any test module could import bpy.
    _USER_DIR = os.environ.get("KANATANI_TEST_USER_DIR") or tempfile.mkdtemp(prefix="kanatani_test_user_")
    os.environ["BLENDER_USER_RESOURCES"] = _USER_DIR
else:
    _USER_DIR = os.environ.get("BLENDER_USER_RESOURCES", "")

try:
    import bpy  # noqa: E402  (the environment above must be set first)
except ImportError:
    bpy = None

if bpy is None:
    _HERE = os.path.dirname(os.path.abspath(__file__))
    collect_ignore = sorted(
        name for name in os.listdir(_HERE) if name.startswith("test_") and name != "test_gui_marking.py"
    )

    def pytest_report_header(config):
        return "tests/blender: bpy is not importable; the tests that need it are not collected"
else:
    from blender_test_support import EXT_ID, MODULE, ROOT, ensure_enabled  # noqa: E402


def _zip_path():
    given = os.environ.get("KANATANI_TEST_ZIP")
    if given:
        return os.path.abspath(given)
    zip_path = os.path.join(ROOT, "dist", f"{EXT_ID}-0.1.0.zip")
    if not _IN_BLENDER:
        # Rebuild when sources changed (the build script is a no-op otherwise).
        res = subprocess.run(
            [sys.executable, os.path.join(ROOT, "scripts", "build_extension.py"), "--output-dir", "dist"],
            cwd=ROOT,
            capture_output=True,
            text=True,
        )
        if res.returncode != 0:
            pytest.exit(f"building the extension zip failed:\n{res.stdout}{res.stderr}", returncode=1)
    return zip_path


def _check_isolated():
    user = os.path.realpath(bpy.utils.resource_path("USER"))
    if not _USER_DIR or not user.startswith(os.path.realpath(_USER_DIR)):
        pytest.exit(
            f"Blender's user directory is {user}, not the isolated test directory {_USER_DIR!r}; "
            "bpy was imported before tests/blender/conftest.py could set BLENDER_USER_RESOURCES "
            "(or the runner did not set it). Refusing to install into a real profile.",
            returncode=1,
        )
    tmp = os.path.realpath(tempfile.gettempdir())
    if not (user.startswith(tmp) or user.startswith("/tmp")):
        pytest.exit(f"the test user directory {user} is not under the temporary directory", returncode=1)
    return user


@pytest.fixture(scope="session")
def user_dir():
    return _check_isolated()


@pytest.fixture(scope="session")
def extension(user_dir):
    """Install and enable the built zip once per session; returns the installed package module."""
    zip_path = _zip_path()
    if not os.path.isfile(zip_path):
        pytest.exit(f"the extension zip {zip_path} does not exist; run `make build`.", returncode=1)
    if MODULE not in bpy.context.preferences.addons:
        res = bpy.ops.extensions.package_install_files(
            filepath=zip_path, repo="user_default", enable_on_install=True, overwrite=True
        )
        assert res == {"FINISHED"}, res
    assert MODULE in bpy.context.preferences.addons, "the extension did not enable"
    package = importlib.import_module(MODULE)
    installed_dir = os.path.realpath(os.path.dirname(package.__file__))
    assert installed_dir.startswith(user_dir), installed_dir
    assert not installed_dir.startswith(os.path.realpath(ROOT))
    return package


@pytest.fixture
def scene(extension):
    """A fresh default file (Camera, Cube, Light) with the extension enabled; returns the scene."""
    bpy.ops.wm.read_homefile(app_template="")
    ensure_enabled()
    return bpy.context.scene


@pytest.fixture
def empty_scene(extension):
    """A fresh empty file (no camera) with the extension enabled; returns the scene."""
    bpy.ops.wm.read_homefile(app_template="", use_empty=True)
    ensure_enabled()
    return bpy.context.scene
