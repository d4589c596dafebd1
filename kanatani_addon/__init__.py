# SPDX-License-Identifier: GPL-3.0-or-later
"""Kanatani Camera Calibration.

``kanatani_addon.nvector`` is the mathematics of Kanatani & Onodera (1991) in pure numpy;
``kanatani_addon.ui`` the interaction logic (tool, overlay geometry, raster) without bpy;
``kanatani_addon.blender`` is the Blender layer. Nothing here imports bpy, so that
``python -m kanatani_addon`` runs without Blender.
"""
