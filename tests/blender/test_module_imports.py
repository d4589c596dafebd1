# SPDX-License-Identifier: GPL-3.0-or-later
"""conftest.py's rule for which test modules need bpy (pure Python: runs without bpy)."""

from pathlib import Path

from module_imports import module_level_imports, modules_needing_bpy

HERE = Path(__file__).resolve().parent


def test_imports_that_run_on_import_count():
    source = """
import os, numpy.linalg
from bpy.props import IntProperty
if os.name:
    import mathutils
try:
    import gpu
except ImportError:
    import blf
from . import sibling
def later():
    import bmesh
class Later:
    import bpy_extras
"""
    assert module_level_imports(source) == {"os", "numpy", "bpy", "mathutils", "gpu", "blf"}


def test_the_folder_is_split_into_blender_and_pure_modules(tmp_path):
    (tmp_path / "test_pure.py").write_text("import numpy\n\ndef test():\n    import bpy\n")
    (tmp_path / "test_support.py").write_text("from blender_test_support import installed\n")
    (tmp_path / "test_guarded.py").write_text("try:\n    import bpy\nexcept ImportError:\n    bpy = None\n")
    (tmp_path / "helper.py").write_text("import bpy\n")  # not a test module
    assert modules_needing_bpy(tmp_path) == ["test_guarded.py", "test_support.py"]
    needing = set(modules_needing_bpy(HERE))
    assert {
        "test_tool_state.py",
        "test_overlay_geometry.py",
        "test_overlay_raster.py",
        "test_module_imports.py",
    }.isdisjoint(needing)
    assert {"test_io.py", "test_panels.py", "test_workflow.py", "test_edge_points.py"} <= needing
