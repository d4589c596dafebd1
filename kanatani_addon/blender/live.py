# SPDX-License-Identifier: GPL-3.0-or-later
"""Suspending the live solve while several properties are written, and the marks' change counter.

Every mark and setting of the data model (properties.py) re-solves on change when the image's Live Solve is
on; writes inside :class:`suspend_live_solve` do not. :func:`marks_revision` counts the changes: it grows
with every update callback of a mark or setting, at the end of every suspended block (where operators
write), and after undo, redo and file loads (properties.py registers those handlers), so that what is
derived from the marks (their digest, problem.cached_marks_digest) is computed once per change rather
than at every redraw.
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
