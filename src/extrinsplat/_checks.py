"""Small argument checks shared by the modules (messages stay with their callers)."""

from __future__ import annotations

import numpy as np


def is_whole(value, smallest: int | None = None) -> bool:
    """True for a Python or NumPy integer (not a bool) of at least `smallest`, if given."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        return False
    return smallest is None or value >= smallest
