"""Shared pieces of the packed splat formats (compressed PLY, SPZ, .splat): the error, bounded reads.

Every reader here opens only regular files, learns how many bytes the file must hold from its
header before reading the data, and turns whatever is wrong into a `SplatFormatError` that names
the file and the problem. The format modules are extrinsplat.io.compressed_ply, .spz and .splat;
extrinsplat.io.formats picks one by content.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import BinaryIO

import numpy as np

from extrinsplat.io.gaussians import (
    SH_C0,  # noqa: F401  (the formats' colour codecs use it from here)
    Gaussians,
)


class SplatFormatError(ValueError):
    """A splat file that cannot be read or written; the message names the file and the problem."""


def open_regular(path: Path) -> tuple[BinaryIO, int]:
    """Open `path` for binary reading if it is a regular file; return the file and its size in bytes.

    Raises SplatFormatError (also for a missing file: FileNotFoundError is not raised, so callers
    catch one type) naming the file.
    """
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise SplatFormatError(f"{path}: no such file") from None
    except OSError as e:
        raise SplatFormatError(f"{path}: cannot read file ({e.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise SplatFormatError(f"{path}: not a regular file")
    try:
        f = open(path, "rb")
    except OSError as e:
        raise SplatFormatError(f"{path}: cannot read file ({e.strerror})") from None
    return f, st.st_size


def read_exact(f: BinaryIO, n: int, path: Path, what: str) -> bytes:
    """Read exactly `n` bytes of `what`, or raise SplatFormatError (truncated file)."""
    data = f.read(n)
    if len(data) != n:
        raise SplatFormatError(f"{path}: truncated: {what} needs {n:,} bytes, the file holds {len(data):,}")
    return data


def check_finite(path: Path, name: str, values: np.ndarray) -> None:
    """Raise SplatFormatError when `values` holds NaN or inf (rows are the first axis)."""
    bad = ~np.isfinite(values)
    if bad.ndim > 1:
        bad = bad.reshape(len(bad), -1).any(axis=1)
    rows = np.flatnonzero(bad)
    if rows.size:
        raise SplatFormatError(
            f"{path}: {name} is NaN or inf in {rows.size:,} of {len(values):,} rows (first: row {rows[0]})"
        )


def unit_quaternions(q: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions scaled to unit length in float64, returned as float32 (zero rows stay zero)."""
    q = np.asarray(q, np.float64)
    norm = np.sqrt(np.sum(q * q, axis=1, keepdims=True))
    return (q / np.where(norm > 0, norm, 1.0)).astype(np.float32)


def make_gaussians(path: Path, **arrays) -> Gaussians:
    """Gaussians from decoded arrays; the constructor's ValueError becomes a SplatFormatError naming the file."""
    try:
        return Gaussians(**arrays)
    except ValueError as e:
        raise SplatFormatError(f"{path}: decoded values are not valid Gaussians ({e})") from None


def check_writable(path: Path, g: Gaussians, overwrite: bool) -> None:
    """Refuse an existing `path` without `overwrite` and Gaussians with values no file can hold."""
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path}: file exists; pass overwrite=True to replace it")
    g._check_values()  # again: an array passed in as contiguous float32 is shared and may have changed since
