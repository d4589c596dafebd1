# SPDX-License-Identifier: GPL-3.0-or-later
"""Sidebar text wrapping (kanatani_addon/ui/text.py): every row fits, no word is lost or reordered."""

import pytest

from kanatani_addon.ui.text import approximate_width, label_width, wrap_text

SENTENCE = (
    "The three sets are less consistent with perpendicular directions than their lines' noise allows "
    "(misfit 58.2 for 2 degrees of freedom), so the uncertainties were widened 3.1-fold."
)


def _mono(s):
    return 7.0 * len(s)


@pytest.mark.parametrize("width", [100.0, 120.0, 233.0, 400.0])
def test_rows_fit_and_keep_every_word_in_order(width):
    rows = wrap_text(SENTENCE, width, _mono)
    assert all(_mono(r) <= width for r in rows)
    assert " ".join(rows).split() == SENTENCE.split()
    # Greedy: the first word of each row did not fit on the row before.
    for a, b in zip(rows, rows[1:], strict=False):
        assert _mono(a + " " + b.split()[0]) > width


def test_long_words_break_with_a_hyphen_and_newlines_start_rows():
    rows = wrap_text("see /very/long/path/to/a/photo.jpg now", 70.0, _mono)
    assert all(_mono(r) <= 70.0 for r in rows)
    assert rows == ["see", "/very/lon-", "g/path/to-", "/a/photo.-", "jpg now"]
    rows = wrap_text(SENTENCE, 60.0, _mono)
    assert all(_mono(r) <= 60.0 for r in rows)
    assert "".join(r[:-1] if r.endswith("-") else r + " " for r in rows).split() == SENTENCE.split()
    assert wrap_text("one\ntwo  three", 500.0, _mono) == ["one", "two three"]
    assert wrap_text("", 100.0, _mono) == []
    assert wrap_text("   ", 100.0, _mono) == []


def test_approximate_width_and_label_width():
    assert approximate_width("") == 0.0
    # Wider glyphs weigh more; the width scales with the font size.
    assert approximate_width("mmmm") > approximate_width("nnnn") > approximate_width("iiii")
    assert approximate_width("abc", 22.0) == pytest.approx(2 * approximate_width("abc", 11.0))
    assert label_width(300, 1.0, icon=True) == pytest.approx(300 - 60 - 20)
    assert label_width(600, 2.0, icon=False) == pytest.approx(600 - 120)
    # Never less than a few characters, however narrow the region.
    assert label_width(10, 1.0) == pytest.approx(44.0)
    rows = wrap_text(SENTENCE, label_width(300), ui_scale=1.0)
    assert 4 <= len(rows) <= 7
