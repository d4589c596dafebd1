# SPDX-License-Identifier: GPL-3.0-or-later
"""Line sets as the user sees them: names that follow their axis, and the keys that pick the active set.

A set is named after its axis ("X lines") until the user renames it; when its axis changes, a name that
still is such a default name follows ("Y lines" with axis Z becomes "Z lines"), a name the user gave stays.
While drawing, the keys 1, 2, 3 (also on the numpad) pick the set of axis X, Y, Z as the one that receives
lines (X itself deletes, so the digits stand for the axes): the existing set of that axis, else a new one.

No bpy here: blender/properties.py and the marking tool call these.
"""

import re

AXES = ("X", "Y", "Z")
# Keys (Blender event types) that pick an axis's set.
AXIS_KEYS = {
    "ONE": "X",
    "TWO": "Y",
    "THREE": "Z",
    "NUMPAD_1": "X",
    "NUMPAD_2": "Y",
    "NUMPAD_3": "Z",
    "1": "X",
    "2": "Y",
    "3": "Z",
}
# Names the add-on has given sets (older versions called the first set just "Lines").
_DEFAULT = re.compile(r"^\s*(?:([XYZ])\s+lines?|lines?|([XYZ]))\s*$", re.IGNORECASE)


def default_set_name(axis):
    """The name of a set of scene axis ``axis`` ('X', 'Y' or 'Z') that the user has not renamed."""
    return f"{str(axis).upper()} lines"


def is_default_name(name):
    """True when ``name`` is a name the add-on gives (any axis's default, "Lines", or empty): it follows
    the axis. Anything else is the user's."""
    return not str(name).strip() or _DEFAULT.match(str(name)) is not None


def name_for_axis(name, axis):
    """The set's name after its axis became ``axis``: the default name of the new axis when ``name`` is a
    default one, else ``name`` unchanged."""
    return default_set_name(axis) if is_default_name(name) else name


def axis_for_key(key):
    """The axis ('X', 'Y', 'Z') a key picks, or None (key: a Blender event type or a character)."""
    return AXIS_KEYS.get(str(key).upper())


def set_for_axis(axes, axis):
    """Index of the set that receives lines of ``axis``, given the sets' axes (a sequence): the first set of
    that axis, else len(axes) (a new set of that axis is to be made)."""
    for index, a in enumerate(axes):
        if str(a).upper() == axis:
            return index
    return len(axes)
