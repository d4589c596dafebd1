# SPDX-License-Identifier: GPL-3.0-or-later
"""Which test modules need Blender: read from their imports, without importing them (pure Python).

conftest.py leaves these out of the collection when bpy cannot be imported, so that the pure tests of this
folder (the tool's state machine, the overlay geometry and raster) run in any Python.
"""

import ast
from pathlib import Path

# Modules that exist only inside Blender (or the bpy module), and the shared test support, which imports bpy.
BLENDER_MODULES = frozenset({"bpy", "bpy_extras", "mathutils", "gpu", "blf", "bmesh", "blender_test_support"})


def module_level_imports(source):
    """Top-level names of the modules a Python source imports when it is imported: statements at module
    level, also inside if/try/with blocks, but not inside functions or classes (those run later, if ever)."""
    names = set()
    todo = list(ast.parse(source).body)
    while todo:
        node = todo.pop()
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
        elif isinstance(node, (ast.If, ast.Try, ast.With, ast.ExceptHandler)):
            for field in ("body", "orelse", "finalbody", "handlers"):
                todo.extend(getattr(node, field, []))
    return names


def modules_needing_bpy(folder):
    """File names (sorted) of the test_*.py modules in ``folder`` that import a Blender-only module."""
    return [
        path.name
        for path in sorted(Path(folder).glob("test_*.py"))
        if module_level_imports(path.read_text(encoding="utf-8")) & BLENDER_MODULES
    ]
