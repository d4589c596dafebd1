# SPDX-License-Identifier: GPL-3.0-or-later
"""Sidebar text that fits: sentences split into label rows by the width the region gives them.

Blender's labels do not wrap; a long sentence is cut in the middle ("perpendicular sc...ns"). The panels
therefore split every sentence into rows that fit the region's width, measured in pixels with the UI
font (blf in Blender). Without a font (tests, the command line) ``approximate_width`` stands in: per-
character widths of Blender's UI font (Inter) in ems, within about 10% on English text, which errs on
the narrow side by the ``slack`` the caller leaves.

No bpy here: the Blender side passes the region width, the UI scale and a measuring function.
"""

# Widths in ems of Blender's UI font (Inter, 4.x), by character class; measured from its glyph advances and
# rounded up, so that an approximate wrap never overflows where the font would not.
_NARROW = set("il.,:;'|!ijl`")
_SMALL = set('frt()[]{}/\\-" I')
_WIDE = set("mwMW%@")
_EM = {"narrow": 0.27, "small": 0.36, "wide": 0.86, "upper": 0.70, "digit": 0.60, "other": 0.56}

# Blender's label font at a UI scale of 1, pixels (UI_style widget.points = 11 at 72 dpi).
UI_FONT_PX = 11.0
# Room a label row needs besides its text at a UI scale of 1, pixels: the panel's margins on both sides,
# the sidebar's tab column (inside the region's width), a box's padding; and one icon (or the blank icon
# that keeps the rows aligned). Measured on the real sidebar at its default width (291 px at a UI scale of
# 1.04, Blender 4.3): the text of an icon row runs from x = 42 to 252.
PANEL_MARGIN_PX = 60.0
ICON_PX = 20.0


def approximate_width(text, font_px=UI_FONT_PX):
    """Width in pixels of ``text`` in the UI font of size font_px (pixels per em), from per-class widths."""
    total = 0.0
    for ch in text:
        if ch in _NARROW:
            total += _EM["narrow"]
        elif ch in _SMALL:
            total += _EM["small"]
        elif ch in _WIDE:
            total += _EM["wide"]
        elif ch.isupper():
            total += _EM["upper"]
        elif ch.isdigit():
            total += _EM["digit"]
        else:
            total += _EM["other"]
    return total * font_px


def label_width(region_width, ui_scale=1.0, icon=True, indent_px=0.0):
    """Pixels left for the text of one label row in a region ``region_width`` pixels wide (its margins
    and, with ``icon``, one icon scale with the UI)."""
    room = region_width - ui_scale * (PANEL_MARGIN_PX + (ICON_PX if icon else 0.0) + indent_px)
    return max(room, ui_scale * 4 * UI_FONT_PX)


def wrap_text(text, width_px, measure=None, ui_scale=1.0):
    """Split ``text`` into rows no wider than ``width_px`` pixels.

    measure: a function text -> pixels (blf in Blender), default ``approximate_width`` at the UI font size
    times ui_scale. Rows break between words; a word wider than a row is broken inside (with a hyphen when
    there is room). Whitespace runs become single spaces, and an explicit newline starts a new row. Returns
    a list of strings ([] for empty text).
    """
    if measure is None:
        font_px = UI_FONT_PX * ui_scale

        def measure(s):
            return approximate_width(s, font_px)

    rows = []
    for paragraph in str(text).split("\n"):
        line = ""
        for word in paragraph.split():
            candidate = f"{line} {word}" if line else word
            if measure(candidate) <= width_px:
                line = candidate
                continue
            if line:
                rows.append(line)
                line = ""
            # The word alone: break it when even it does not fit.
            while measure(word) > width_px and len(word) > 1:
                cut = _longest_prefix(word, width_px, measure)
                rows.append(word[:cut] + ("-" if cut > 2 else ""))
                word = word[cut:]
            line = word
        if line:
            rows.append(line)
    return rows


def _longest_prefix(word, width_px, measure):
    """The longest prefix length (at least 1) of ``word`` that fits with a hyphen."""
    lo, hi = 1, len(word) - 1
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if measure(word[:mid] + "-") <= width_px:
            lo = mid
        else:
            hi = mid - 1
    return lo
