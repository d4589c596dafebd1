# SPDX-License-Identifier: GPL-3.0-or-later
"""The interaction logic of the Blender layer in plain Python: no bpy, gpu or blf.

``tool``: the marking tool's state machine (events in, actions out); ``overlay``: the geometry the Image
Editor overlay draws (segments, discs, labels in image pixels); ``raster``: that geometry rasterised with
numpy for the PNG export. Imports run one way: kanatani_addon.blender -> ui -> nvector.
"""
