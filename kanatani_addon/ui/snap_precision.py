# SPDX-License-Identifier: GPL-3.0-or-later
"""How precisely a user drew a line at the editor's zoom, and the words of a snap's outcome (pure Python).

The snap (nvector/edges.snap_line) takes the user's drawing precision in image pixels: it sets the search
band and bounds how far the snap may move the line (issue 11 item 2). A hand places a line end to a few
screen pixels whatever the zoom, so the precision in image pixels is that many screen pixels times the image
pixels one screen pixel covers, and at least 1.5 px (the edge's own blur: a sharper bound would refuse
well-drawn lines at a high zoom).

The loupe magnifies so that one image pixel covers at least LOUPE_LEAST_PX screen pixels: an end can then be
placed to about half an image pixel (a hand's ~3-4 screen px) at any zoom of the editor.

No bpy here: the Blender layer (blender/snap_ops.py, blender/tool.py, blender/overlay.py) passes the view's
mapping as a callable.
"""

import math

PRECISION_FLOOR_PX = 1.5  # image pixels: the least precision asked of a snap
SCREEN_PRECISION_DEFAULT = 3.0  # screen pixels a hand places a line end to (the preference's default)
LOUPE_LEAST_PX = 8.0  # screen pixels (times the UI scale) one image pixel covers in the loupe, at least

REASON_WORDS = {
    "ambiguous": "two edges compete",
    "too_far": "the edge is farther than the line was drawn to",
}


def image_px_per_screen_px(view_to_region, image_size, x=0.5, y=0.5):
    """Image pixels one screen pixel covers, from the view's mapping of two points one image pixel apart.

    Args:
        view_to_region: (u, v) -> (region x, region y), Blender's View2D.view_to_region (UV from the image's
            bottom-left corner, 0..1; region pixels). clip=False is the caller's business.
        image_size: (width, height) of the image, pixels.
        x, y: where (image pixels, top-left origin) to measure; the Image Editor's zoom is uniform, so it
            matters only for a view that is not.
    Returns:
        float > 0: image pixels per screen pixel (the mean of the two axes), e.g. 4.0 for a 12 MP photo
        fitted into a 1000 px wide region.
    """
    width, height = float(image_size[0]), float(image_size[1])
    if not (width > 0 and height > 0):
        raise ValueError("image_size must be two positive numbers of pixels")

    def region(px, py):
        rx, ry = view_to_region(px / width, 1.0 - py / height)
        return float(rx), float(ry)

    x0, y0 = region(x, y)
    x1, y1 = region(x + 1.0, y)
    x2, y2 = region(x, y + 1.0)
    screen = 0.5 * (math.hypot(x1 - x0, y1 - y0) + math.hypot(x2 - x0, y2 - y0))  # screen px per image px
    if not (math.isfinite(screen) and screen > 0):
        raise ValueError("the view maps one image pixel to no screen distance")
    return 1.0 / screen


def snap_precision_px(image_per_screen, screen_px=SCREEN_PRECISION_DEFAULT):
    """The drawing precision a snap honours, image pixels: max(1.5, screen_px * image_per_screen).

    image_per_screen: image pixels per screen pixel at the zoom the line was drawn at (> 0); screen_px: the
    preference "Snap Precision", screen pixels. At a 12 MP photo's Home zoom (4 image px per screen px) the
    default 3 gives 12 px; at 1:1, 3 px; zoomed in 8 x, 1.5 px.
    """
    s, k = float(image_per_screen), float(screen_px)
    if not (math.isfinite(s) and s > 0 and math.isfinite(k) and k > 0):
        raise ValueError("the zoom and the screen precision must be positive numbers")
    return max(PRECISION_FLOOR_PX, k * s)


def loupe_magnification(view_screen_per_image, loupe_zoom, ui_scale=1.0, least_px=LOUPE_LEAST_PX):
    """Loupe pixels per image pixel: the view's zoom times the loupe's, but at least least_px * ui_scale.

    view_screen_per_image: screen pixels per image pixel in the editor (transform.sx); loupe_zoom: the tool's
    "Loupe Zoom" (relative to the view). At a 12 MP photo's Home zoom (0.25) a loupe zoom of 4 alone shows
    image pixels 1 screen px wide; the floor makes them 8 px, so an end can be placed to half a pixel.
    """
    return max(float(loupe_zoom) * float(view_screen_per_image), float(least_px) * float(ui_scale))


def move_words(move_max_px, turn_deg):
    """ "moved 2.4 px, turned 0.3 deg": how far a snap moved a line (its farther end) and turned it."""
    return f"moved {float(move_max_px):.1f} px, turned {float(turn_deg):.1f} deg"


def refusal_words(reason):
    """The short cause of a refused snap ('ambiguous' / 'too_far'), for lists of lines."""
    return REASON_WORDS.get(reason, "the snap was refused")


def snap_all_summary(snapped, total, refused, failed=()):
    """The sentence of Snap All when some lines were kept as drawn.

    Args:
        snapped: lines snapped; total: lines asked for.
        refused: [(reason, set_name, line_number (1-based)), ...] of the refused snaps (SnapRefused).
        failed: [(set_name, line_number, sentence), ...] of the lines not snapped for another reason (no
            edge, outside the image ...).
    Returns:
        e.g. "Snapped 11 of 13 lines; 2 kept as drawn: two edges compete (line 3 of X, line 1 of Z)." and,
        for the failures, "; 1 not snapped: line 2 of Y: No edge was found ..." (at most three listed).
    """
    parts = [f"Snapped {int(snapped)} of {int(total)} lines"]
    if refused:
        groups = {}
        for reason, set_name, number in refused:
            groups.setdefault(reason, []).append(f"line {int(number)} of {set_name}")
        causes = "; ".join(f"{refusal_words(r)} ({', '.join(lines)})" for r, lines in groups.items())
        parts.append(f"{len(refused)} kept as drawn: {causes}")
    if failed:
        listed = "; ".join(f"line {int(n)} of {name}: {text}" for name, n, text in list(failed)[:3])
        more = " ..." if len(failed) > 3 else ""
        parts.append(f"{len(failed)} not snapped (unchanged): {listed}{more}")
    text = "; ".join(parts)
    return text if text.endswith((".", "...")) else text + "."
