# SPDX-License-Identifier: GPL-3.0-or-later
"""Sentences in the sidebar as label rows that fit its width (the wrapping itself is ui/text.py).

Blender labels do not wrap, so a sentence is drawn as several labels, split by the width of the region the
panel is drawn in, measured with the UI font (blf). The first row carries the icon, the others a blank icon
of the same width so that the text stays aligned.
"""

import bpy

from ..ui.text import UI_FONT_PX, label_width, wrap_text

_FONT = 0  # blf's default font: Blender's UI font


def ui_scale(context=None):
    """The interface's size factor (resolution scale times the display's DPI factor)."""
    context = context or bpy.context
    try:
        return float(context.preferences.system.ui_scale) or 1.0
    except AttributeError:
        return 1.0


def measure_function(scale):
    """text -> width in pixels in the UI font at ``scale``, with blf (None where blf cannot measure)."""
    try:
        import blf

        blf.size(_FONT, UI_FONT_PX * scale)
        if blf.dimensions(_FONT, "abc")[0] <= 0:
            return None
    except (ImportError, AttributeError, RuntimeError, ValueError):
        return None

    def measure(text):
        blf.size(_FONT, UI_FONT_PX * scale)
        return blf.dimensions(_FONT, text)[0]

    return measure


def text_rows(text, context=None, icon=True, indent_px=0.0, width=None):
    """``text`` split into rows that fit the current region (or ``width`` pixels)."""
    context = context or bpy.context
    scale = ui_scale(context)
    region = getattr(context, "region", None)
    region_width = width if width is not None else (getattr(region, "width", 0) or 300)
    room = label_width(region_width, scale, icon=icon, indent_px=indent_px)
    return wrap_text(text, room, measure_function(scale), ui_scale=scale)


def label_rows(layout, text, context=None, icon="NONE", indent_px=0.0, width=None):
    """Draw ``text`` into ``layout`` as label rows that fit; the first row carries ``icon``. Returns rows."""
    has_icon = icon not in (None, "", "NONE")
    rows = text_rows(text, context, icon=has_icon, indent_px=indent_px, width=width)
    for i, row in enumerate(rows):
        if has_icon:
            layout.label(text=row, icon=icon if i == 0 else "BLANK1")
        else:
            layout.label(text=row)
    return rows
