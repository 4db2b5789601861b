"""Scratch buffers reused from one view to the next.

Fresh large arrays cost page faults on first touch, on every view (a noticeable share of a view's
time on scenes of a million Gaussians), so the arrays that render / contributions use
internally (projection, tile lists, records) live here between calls. One workspace per Python
thread, so concurrent calls never share buffers. Nothing handed to the caller comes from here.
"""

from __future__ import annotations

import math
import threading

import numpy as np


class Workspace(threading.local):
    """Named scratch arrays, grown as needed and reused."""

    def __init__(self) -> None:
        self._buffers: dict[str, np.ndarray] = {}

    def array(self, name: str, shape, dtype) -> np.ndarray:
        """An uninitialised array of `shape` and `dtype`, valid until the next request of `name`."""
        shape = tuple(int(s) for s in np.atleast_1d(shape))
        size = math.prod(shape)
        dtype = np.dtype(dtype)
        buf = self._buffers.get(name)
        if buf is None or buf.dtype != dtype or buf.size < size:
            buf = _aligned_empty(max(size, int(1.25 * size)) if buf is not None else size, dtype)
            self._buffers[name] = buf
        return buf[:size].reshape(shape)


def _aligned_empty(size: int, dtype: np.dtype) -> np.ndarray:
    """An empty array aligned on a 64-byte cache line.

    np.empty(size, dtype) starting on a 64-byte cache line (rows of 64 bytes then sit on one
    line each).
    """
    raw = np.empty(size * dtype.itemsize + 64, np.uint8)
    start = -raw.ctypes.data % 64
    return raw[start : start + size * dtype.itemsize].view(dtype)


scratch = Workspace()
