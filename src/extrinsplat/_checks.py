"""Small argument checks shared by the modules (messages stay with their callers)."""

from __future__ import annotations

import numpy as np


def is_whole(value, smallest: int | None = None) -> bool:
    """Whether `value` is a whole number: a Python or NumPy integer, not a bool.

    Parameters
    ----------
    value : object
        The value to check.
    smallest : int, optional
        If given, the value must also be at least this.

    Returns
    -------
    bool
        True for an integer (not a bool) of at least `smallest`.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        return False
    return smallest is None or value >= smallest
