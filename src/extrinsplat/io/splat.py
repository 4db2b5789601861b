"""antimatter15 .splat files: load_dotsplat and save_dotsplat.

The format (antimatter15/splat, convert.py and main.js) has no header: N records of 32 bytes,
little-endian,
  position  3 x float32
  scale     3 x float32, linear
  colour    4 x uint8: r, g, b = 255 * (0.5 + SH_C0 * DC), a = 255 * opacity
  rotation  4 x uint8: w, x, y, z of the unit quaternion as 128 * q + 128

Decoding and quantisation steps (half a step is the largest error of a decoded value):
position and scale exact (float32); colour DC = (byte / 255 - 0.5) / SH_C0, step
1 / (255 SH_C0) = 0.0139; opacity byte / 255, step 1/255; quaternion components
(byte - 128) / 128 then normalised, step 1/128 before normalising. No SH beyond DC (written
files drop it), so a file is identified by its suffix and a size that is a multiple of 32.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from extrinsplat.io.files import write_atomically
from extrinsplat.io.gaussians import Gaussians
from extrinsplat.io.packed import (
    SH_C0,
    SplatFormatError,
    check_finite,
    check_writable,
    make_gaussians,
    open_regular,
    read_exact,
    unit_quaternions,
)

RECORD = np.dtype([("position", "<f4", 3), ("scale", "<f4", 3), ("rgba", "u1", 4), ("rotation", "u1", 4)])


def load_dotsplat(path: str | os.PathLike) -> Gaussians:
    """Read an antimatter15 .splat file into Gaussians.

    Parameters
    ----------
    path : str or PathLike
        The file: 32 bytes per splat, no header.

    Returns
    -------
    Gaussians
        N = size / 32 Gaussians in file order: means (N, 3), scales (N, 3) as stored, quats
        (N, 4) w, x, y, z unit, opacities (N,) = alpha byte / 255, sh (N, 1, 3) DC only; float32.

    Raises
    ------
    SplatFormatError
        Not a regular file, a size that is not a positive multiple of 32, NaN/inf positions or
        scales, negative scales, or a zero quaternion (all four bytes 128).
    """
    path = Path(path)
    f, size = open_regular(path)
    with f:
        if size == 0 or size % RECORD.itemsize:
            raise SplatFormatError(
                f"{path}: a .splat file holds 32-byte records; {size:,} bytes is not a positive multiple of 32"
            )
        rows = np.frombuffer(read_exact(f, size, path, "the records"), RECORD)
    check_finite(path, "position", rows["position"])
    check_finite(path, "scale", rows["scale"])
    negative = np.flatnonzero((rows["scale"] < 0).any(axis=1))
    if negative.size:
        raise SplatFormatError(f"{path}: negative scale in {negative.size:,} rows (first: row {negative[0]})")
    q = (rows["rotation"].astype(np.float64) - 128.0) / 128.0
    zero = np.flatnonzero(~q.any(axis=1))
    if zero.size:
        raise SplatFormatError(f"{path}: zero rotation quaternion in {zero.size:,} rows (first: row {zero[0]})")
    rgba = rows["rgba"].astype(np.float64) / 255.0
    return make_gaussians(
        path,
        means=rows["position"],
        quats=unit_quaternions(q),
        scales=rows["scale"],
        opacities=rgba[:, 3].astype(np.float32),
        sh=((rgba[:, None, :3] - 0.5) / SH_C0).astype(np.float32),
    )


def save_dotsplat(path: str | os.PathLike, g: Gaussians, *, overwrite: bool = False) -> None:
    """Write Gaussians as an antimatter15 .splat file (DC colour only), atomically, in the given order.

    Colours outside what a byte holds (0.5 + SH_C0 * DC outside [0, 1]) are clamped; SH beyond
    DC is dropped.

    Parameters
    ----------
    path : str or PathLike
        The file to write.
    g : Gaussians
        N Gaussians.
    overwrite : bool, optional
        Replace an existing file.

    Raises
    ------
    FileExistsError
        `path` exists and `overwrite` is False.
    ValueError
        g holds NaN/inf, negative scales or zero quaternions.
    IsADirectoryError, FileNotFoundError, PermissionError
        As for `extrinsplat.io.files.write_atomically`.
    """
    path = Path(path)
    check_writable(path, g, overwrite)
    data = encode_dotsplat(g)
    write_atomically(path, lambda f: f.write(data), overwrite)


def encode_dotsplat(g: Gaussians) -> bytes:
    """The bytes of a .splat file holding `g` (see `save_dotsplat`)."""
    rows = np.zeros(len(g), RECORD)
    rows["position"] = g.means
    rows["scale"] = g.scales
    rgb = 0.5 + SH_C0 * g.sh[:, 0, :].astype(np.float64)
    rgba = np.concatenate([rgb, g.opacities[:, None].astype(np.float64)], axis=1)
    rows["rgba"] = np.clip(np.floor(rgba * 255.0 + 0.5), 0, 255)
    q = g.quats.astype(np.float64)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    rows["rotation"] = np.clip(np.floor(q * 128.0 + 128.5), 0, 255)
    return rows.tobytes()
