# SPDX-License-Identifier: GPL-3.0-or-later
"""The result as plain JSON values: numpy arrays and scalars converted, NaN and infinity refused.

``_finalize`` returns the result with Python floats, ints, lists and dicts only and raises _NonFinite for
any non-finite number (solve.py turns that into a CalibrationError sentence). It is on the sidebar's hot path,
so containers that need no conversion are returned as they are.
"""

import numpy as np

# ----------------------------------------------------------------------------------------------------------
# Front door


class _NonFinite(Exception):
    pass


def _plain_floats(x):
    """True when x is a non-empty list of plain floats and ints whose sum is finite (NaN and inf propagate
    into the sum; finite values here are far from overflow); raises _NonFinite when that sum is not finite.
    A plain float sum means plain float and int elements only: numpy scalars give numpy sums."""
    if x and type(x[0]) is float:
        try:
            total = sum(x)
        except TypeError:
            return False
        if type(total) is float:
            if total - total != 0.0:
                raise _NonFinite
            return True
    return False


def _plain_finite(x):
    """True when x holds plain Python values only (dicts, lists, str, int, bool, None, float), raising
    _NonFinite for a NaN or infinity among them; False at the first value that needs converting (numpy,
    tuples), which _finalize then handles. The same checks as _finalize (lists of plain numbers through their
    sums), walked with a stack instead of a call per container: the result of a live solve is all plain."""
    stack = [x]
    pop = stack.pop
    extend = stack.extend
    while stack:
        v = pop()
        t = type(v)
        if t is float:
            if v - v != 0.0:
                raise _NonFinite
        elif t is dict:
            extend(v.values())
        elif t is list:
            t0 = type(v[0]) if v else None
            if t0 is float or t0 is bool or t0 is int:
                # A list of plain numbers (the per-line columns of line_tests: floats, bools) through its
                # sum: plain floats, ints and bools only give a plain float or int; a None or a string among
                # them raises TypeError (then walked), numpy scalars give a numpy sum.
                try:
                    total = sum(v)
                except TypeError:
                    extend(v)
                    continue
                tt = type(total)
                if tt is float:
                    if total - total != 0.0:
                        raise _NonFinite
                elif tt is not int:
                    return False
            elif t0 is not type(None) or v.count(None) != len(v):
                # (a column of lines that were not tested is all None: nothing to walk)
                extend(v)
        elif not (v is None or t is str or t is int or t is bool):
            return False
    return True


def _finalize(x):
    """The result as plain Python values (numpy arrays and scalars converted), raising _NonFinite for any
    NaN or infinity (a float v is finite exactly when v - v == 0). Containers that need no conversion are
    returned as they are; lists of plain floats, and lists of such rows, are checked through their sums,
    which keeps this pass cheap for the live sidebar."""
    t = type(x)
    if t is float:
        if x - x != 0.0:
            raise _NonFinite
        return x
    if t is dict:
        return _finalize_dict(x)
    if t is list:
        return _finalize_list(x)
    if x is None or t is int or t is str or t is bool:
        return x
    if isinstance(x, np.ndarray):
        return _finalize(x.tolist())
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer, int)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        return _finalize(float(x))
    if t is tuple:
        return _finalize(list(x))
    return x


def _finalize_dict(x):
    """_finalize of a dict: a new dict only when some value changed."""
    changed = None
    for k, v in x.items():
        tv = type(v)
        if tv is float:
            if v - v != 0.0:
                raise _NonFinite
            continue
        if v is None or tv is str or tv is int or tv is bool:
            continue
        if tv is list and _plain_floats(v):
            continue
        w = _finalize(v)
        if w is not v:
            if changed is None:
                changed = {}
            changed[k] = w
    if changed is None:
        return x
    return {k: changed.get(k, v) for k, v in x.items()}


def _finalize_list(x):
    """_finalize of a list: lists of plain floats, ints or strings (and rows of floats) pass unchanged."""
    if not x:
        return x
    t0 = type(x[0])
    if t0 is float:
        if _plain_floats(x):
            return x
    elif t0 is list:
        for r in x:
            if not (type(r) is list and _plain_floats(r)):
                break
        else:
            return x
    elif t0 is int:
        if all(type(v) is int for v in x):
            return x
    elif t0 is str:
        if all(type(v) is str for v in x):
            return x
    out = [_finalize(v) for v in x]
    return x if all(a is b for a, b in zip(out, x, strict=True)) else out
