# SPDX-License-Identifier: GPL-3.0-or-later
"""Suspending the live solve while several properties are written (operators solve once at the end).

Every mark and setting of the data model (properties.py) re-solves on change when the image's Live Solve is
on; writes inside :class:`suspend_live_solve` do not.
"""

_suspend_depth = 0


class suspend_live_solve:
    """Context manager: property writes inside it trigger no live solve (operators solve once at the end)."""

    def __enter__(self):
        global _suspend_depth
        _suspend_depth += 1
        return self

    def __exit__(self, *exc):
        global _suspend_depth
        _suspend_depth -= 1
        return False


def live_solve_suspended():
    """True inside a :class:`suspend_live_solve` block."""
    return _suspend_depth > 0
