# SPDX-License-Identifier: GPL-3.0-or-later
"""The Blender layer: registration of properties, operators, the tool, the overlay, the panels and the CLI.

Modules register in this order and unregister in reverse. When one module fails to register, the ones
before it are unregistered again, so a failed enable leaves no classes behind.
"""

import importlib

# Imported when Blender calls register(), not at package import, so that ``import kanatani_addon`` works
# without bpy (the CLI, and the pure ui/ and nvector/ packages).
MODULES = (
    "preferences",
    "i18n",
    "properties",
    "operators",
    "snap_ops",
    "lens_ops",
    "detect_ops",
    "tool",
    "overlay",
    "raster",
    "panels",
    "fspy_ops",
    "cli",
)

_registered = []


def register():
    for name in MODULES:
        module = importlib.import_module(f".{name}", __package__)
        try:
            module.register()
        except Exception:
            unregister()
            raise
        _registered.append(module)


def unregister():
    errors = []
    while _registered:
        module = _registered.pop()
        try:
            module.unregister()
        except Exception as err:  # keep unregistering the rest, then report the first failure
            errors.append(err)
    if errors:
        raise errors[0]
