# SPDX-License-Identifier: GPL-3.0-or-later
"""Suspending the live solve while several properties are written, and the marks' change counter.

Every mark and setting of the data model (properties.py) re-solves on change when the image's Live Solve is
on; writes inside :class:`suspend_live_solve` do not. :func:`marks_revision` counts the changes: it grows
with every update callback of a mark or setting, at the end of every suspended block (where operators
write), and after undo, redo and file loads (properties.py registers those handlers), so that what is
derived from the marks (their digest, the snapped lines' edge points for the overlay) is computed once per
change rather than at every redraw (:func:`once_per_change`).
"""

_suspend_depth = 0
_revision = 0


class suspend_live_solve:
    """Context manager: property writes inside it trigger no live solve (operators solve once at the end)."""

    def __enter__(self):
        global _suspend_depth
        _suspend_depth += 1
        return self

    def __exit__(self, *exc):
        global _suspend_depth
        _suspend_depth -= 1
        marks_changed()
        return False


def live_solve_suspended():
    """True inside a :class:`suspend_live_solve` block."""
    return _suspend_depth > 0


def marks_changed():
    """Note that marks or settings may have changed (see :func:`marks_revision`)."""
    global _revision
    _revision += 1


def marks_revision():
    """A counter that grows whenever marks or settings may have changed."""
    return _revision


_per_change = {}  # (image pointer, what) -> (key, value); see once_per_change


def once_per_change(image, what, compute):
    """``compute()`` for ``image``, evaluated again only after its marks may have changed.

    The key is :func:`marks_revision` with the image's name, size, mode and the number of lines and edge
    points of each set (collection edits from scripts have no update callback). ``what`` names the value
    (several are cached per image).
    """
    settings = image.kanatani
    key = (
        marks_revision(),
        image.name,
        tuple(image.size),
        settings.mode,
        tuple((len(s.lines), sum(len(ln.edge_points) for ln in s.lines)) for s in settings.line_sets),
    )
    slot = (image.as_pointer(), what)
    cached = _per_change.get(slot)
    if cached is None or cached[0] != key:
        if len(_per_change) > 64:  # images come and go; only the ones on screen matter
            _per_change.clear()
        cached = _per_change[slot] = (key, compute())
    return cached[1]
