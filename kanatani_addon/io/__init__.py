# SPDX-License-Identifier: GPL-3.0-or-later
"""File formats read and written without Blender (pure Python and numpy): images for the command line and
project files of other tools. Nothing here imports bpy."""
