# SPDX-License-Identifier: GPL-3.0-or-later
"""The extension's preferences: found by Blender under the extension's root package, registered first, gone
after disabling, back once after enabling, and drawn with real property names."""

from types import SimpleNamespace

import bpy
import pytest
from blender_test_support import MODULE, ensure_enabled, installed
from test_panels import Layout


@pytest.fixture
def preferences(extension):
    ensure_enabled()
    return installed("kanatani_addon.blender.preferences")


def _our_preferences_classes():
    return [
        cls
        for cls in bpy.types.AddonPreferences.__subclasses__()
        if cls.__module__.startswith(MODULE) and cls.is_registered
    ]


def test_the_root_package_is_the_package_without_the_blender_layer(preferences):
    root = preferences.root_package
    assert root("bl_ext.user_default.kanatani_calibration.kanatani_addon.blender") == (
        "bl_ext.user_default.kanatani_calibration"
    )
    assert root("bl_ext.my_repo.kanatani_calibration.kanatani_addon.blender") == (
        "bl_ext.my_repo.kanatani_calibration"
    )
    assert root("kanatani_calibration.kanatani_addon.blender") == "kanatani_calibration"
    # the layer on its own, or anything else, has no add-on root
    for package in (
        "kanatani_addon.blender",
        ".kanatani_addon.blender",
        "bl_ext.x.kanatani_addon.blender2",
        "bl_ext.x.kanatani_addon",
        "",
        None,
    ):
        assert root(package) == "", package


def test_blender_finds_the_preferences_under_the_extensions_module_name(preferences):
    assert preferences.ADDON_ID == MODULE
    assert preferences.KANATANI_AP_preferences.bl_idname == MODULE
    prefs = bpy.context.preferences.addons[MODULE].preferences
    assert isinstance(prefs, preferences.KANATANI_AP_preferences)
    assert preferences.addon_preferences() == prefs
    assert prefs.snap_on_release is False
    assert prefs.residual_magnification == 20.0
    assert _our_preferences_classes() == [preferences.KANATANI_AP_preferences]


def test_they_register_first_so_that_every_other_module_can_read_them(preferences):
    layer = installed("kanatani_addon.blender")
    assert layer.MODULES[0] == "preferences"
    assert layer._registered[0] is preferences


def test_the_accessors_read_the_preferences(preferences):
    prefs = preferences.addon_preferences()
    try:
        prefs.snap_on_release = True
        prefs.residual_magnification = 35.0
        prefs.snap_precision = 4.5
        assert preferences.snap_precision() == 4.5
        assert preferences.snap_on_release() is True
        assert preferences.snap_on_release(bpy.context) is True
        assert preferences.residual_magnification() == 35.0
    finally:
        prefs.snap_on_release = False
        prefs.residual_magnification = 20.0
        prefs.snap_precision = 3.0
    assert preferences.snap_on_release() is False
    # a context without the extension's entry (the layer imported on its own) gives the defaults
    nothing = SimpleNamespace(preferences=SimpleNamespace(addons={}))
    assert preferences.addon_preferences(nothing) is None
    assert preferences.snap_on_release(nothing) is False
    assert preferences.residual_magnification(nothing) == 20.0
    assert preferences.snap_precision(nothing) == 3.0


def test_the_preferences_draw_their_own_properties(preferences):
    layout = Layout()
    prefs = preferences.addon_preferences()
    preferences.KANATANI_AP_preferences.draw(SimpleNamespace(layout=layout, bl_rna=prefs.bl_rna), bpy.context)
    drawn = [entry[2] for entry in layout.log if entry[0] == "prop"]
    assert drawn == ["snap_on_release", "snap_precision", "residual_magnification"]


def test_disable_removes_the_preferences_and_enable_brings_them_back_once(preferences):
    bpy.ops.preferences.addon_disable(module=MODULE)
    try:
        assert MODULE not in bpy.context.preferences.addons
        assert _our_preferences_classes() == []
        assert preferences.addon_preferences() is None
        assert preferences.snap_on_release() is False
    finally:
        bpy.ops.preferences.addon_enable(module=MODULE)
    again = installed("kanatani_addon.blender.preferences")
    assert len(_our_preferences_classes()) == 1
    assert isinstance(bpy.context.preferences.addons[MODULE].preferences, again.KANATANI_AP_preferences)
