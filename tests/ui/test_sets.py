# SPDX-License-Identifier: GPL-3.0-or-later
"""Set names that follow their axis, and the keys that pick the active set (kanatani_addon/ui/sets.py)."""

import pytest

from kanatani_addon.ui.sets import (
    axis_for_key,
    default_set_name,
    is_default_name,
    name_for_axis,
    set_for_axis,
)


def test_default_names_follow_the_axis_user_names_stay():
    assert default_set_name("y") == "Y lines"
    for name in ("X lines", "y lines", "Z Lines", "Lines", "", "  ", "X", "Y line"):
        assert is_default_name(name), name
        assert name_for_axis(name, "Z") == "Z lines"
    for name in ("Facade", "X lines left", "windows Y", "Lines 2"):
        assert not is_default_name(name), name
        assert name_for_axis(name, "Z") == name


@pytest.mark.parametrize(
    "key, axis",
    [("ONE", "X"), ("TWO", "Y"), ("THREE", "Z"), ("NUMPAD_2", "Y"), ("3", "Z"), ("X", None), ("FOUR", None)],
)
def test_keys_pick_an_axis(key, axis):
    assert axis_for_key(key) == axis


def test_set_for_axis_finds_the_set_or_a_new_one():
    assert set_for_axis(("X", "Y"), "Y") == 1
    assert set_for_axis(("X", "Y"), "Z") == 2
    assert set_for_axis(("Z", "X", "Z"), "Z") == 0
    assert set_for_axis((), "X") == 0
