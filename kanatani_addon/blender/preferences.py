# SPDX-License-Identifier: GPL-3.0-or-later
"""The extension's preferences (Edit > Preferences > Add-ons > Kanatani Camera Calibration).

Only what belongs to the user rather than to a photo lives here: whether the marking tool snaps a line to
the image edge as soon as it is drawn or an endpoint is released, how precisely the user draws (screen
pixels: the snap's precision follows the editor's zoom, ui/snap_precision.py), and how much the overlay
magnifies the residuals of snapped edge points. Everything that depends on the photo (the search band, the
edge kind, showing the edge points) stays on the image (``image.kanatani_snap``, snap_ops.py).

Blender finds an add-on's preferences by the add-on's module name, so ``bl_idname`` is the extension's root
package: ``bl_ext.<repository>.kanatani_calibration`` when installed, derived from ``__package__`` by
:func:`root_package`.
"""

import bpy
from bpy.props import BoolProperty, FloatProperty
from bpy.types import AddonPreferences

_LAYER = ".kanatani_addon.blender"


def root_package(package):
    """The extension's root package of this module's package ``package`` (a dotted name).

    "bl_ext.user_default.kanatani_calibration.kanatani_addon.blender" gives
    "bl_ext.user_default.kanatani_calibration". A package that does not end in ".kanatani_addon.blender"
    (the Blender layer imported on its own, not as part of an installed extension) has no root: "".
    """
    package = package or ""
    if package.endswith(_LAYER) and len(package) > len(_LAYER):
        return package[: -len(_LAYER)]
    return ""


ADDON_ID = root_package(__package__)

# The defaults, for callers when the preferences are not available (the layer imported on its own).
SNAP_ON_RELEASE_DEFAULT = False
RESIDUAL_MAGNIFICATION_DEFAULT = 20.0
SNAP_PRECISION_DEFAULT = 3.0  # screen pixels (ui/snap_precision.SCREEN_PRECISION_DEFAULT)


class KANATANI_AP_preferences(AddonPreferences):
    bl_idname = ADDON_ID

    snap_on_release: BoolProperty(
        name="Snap on Release",
        default=SNAP_ON_RELEASE_DEFAULT,
        description="The marking tool snaps a line to the image edge it follows as soon as the line is "
        "drawn, moved or an endpoint is released (the search band and edge kind are the image's Snap "
        "settings)",
    )
    residual_magnification: FloatProperty(
        name="Residual Magnification",
        default=RESIDUAL_MAGNIFICATION_DEFAULT,
        min=1.0,
        soft_max=100.0,
        max=1000.0,
        precision=0,
        description="The overlay draws each snapped edge point's distance from its line as a tick along the "
        "line's normal, this many times longer than the distance",
    )

    snap_precision: FloatProperty(
        name="Snap Precision (screen px)",
        default=SNAP_PRECISION_DEFAULT,
        min=0.5,
        soft_max=10.0,
        max=50.0,
        precision=1,
        subtype="PIXEL",
        description="How precisely you draw a line, in screen pixels. A snap from the Image Editor searches "
        "this far (in image pixels at the editor's zoom, at least 1.5) from the drawn line, moves it no "
        "farther and keeps the drawn line when two edges compete within it",
    )

    def draw(self, context):
        layout = self.layout
        col = layout.column()
        col.prop(self, "snap_on_release")
        col.prop(self, "snap_precision")
        col.prop(self, "residual_magnification")


def addon_preferences(context=None):
    """The extension's :class:`KANATANI_AP_preferences`, or None when it is not enabled as an add-on."""
    if not ADDON_ID:
        return None
    context = context if context is not None else bpy.context
    prefs = getattr(context, "preferences", None)
    addon = prefs.addons.get(ADDON_ID) if prefs is not None else None
    return getattr(addon, "preferences", None) if addon is not None else None


def snap_on_release(context=None):
    """True when the user asked the marking tool to snap lines on release."""
    prefs = addon_preferences(context)
    return bool(prefs.snap_on_release) if prefs is not None else SNAP_ON_RELEASE_DEFAULT


def snap_precision(context=None):
    """The "Snap Precision" preference: screen pixels a user places a line end to (> 0)."""
    prefs = addon_preferences(context)
    value = float(prefs.snap_precision) if prefs is not None else SNAP_PRECISION_DEFAULT
    return value if value > 0 else SNAP_PRECISION_DEFAULT


def residual_magnification(context=None):
    """How many times the overlay magnifies the edge points' residuals (>= 1)."""
    prefs = addon_preferences(context)
    value = float(prefs.residual_magnification) if prefs is not None else RESIDUAL_MAGNIFICATION_DEFAULT
    return max(value, 1.0)


classes = (KANATANI_AP_preferences,) if ADDON_ID else ()


register, unregister = bpy.utils.register_classes_factory(classes)
