"""load_splat and save_splat: any supported splat file, the format told by content on reading.

Reading looks at the first bytes: "ply" starts a PLY (a compressed PLY when its header has a
'chunk' element and packed_* vertex properties, else the INRIA layout), gzip or "NGSP" starts an
SPZ file; a file with neither and the suffix .splat is an antimatter15 .splat file (that format
has no header to recognise). Writing goes by the suffix. See docs/formats.md.
"""

from __future__ import annotations

import os
from pathlib import Path

from extrinsplat.io.compressed_ply import is_compressed_ply, load_compressed_ply, read_ply_header, save_compressed_ply
from extrinsplat.io.gaussians import Gaussians
from extrinsplat.io.packed import SplatFormatError, open_regular
from extrinsplat.io.ply import load_ply, save_ply
from extrinsplat.io.splat import load_dotsplat, save_dotsplat
from extrinsplat.io.spz import MAGIC, load_spz, save_spz

SUFFIXES = (".ply", ".compressed.ply", ".spz", ".splat")


def splat_format(path: str | os.PathLike) -> str:
    """The format of a splat file, from its content (and, for .splat, its suffix).

    Parameters
    ----------
    path : str or PathLike
        The file.

    Returns
    -------
    str
        "ply" (INRIA 3DGS), "compressed_ply", "spz" or "splat".

    Raises
    ------
    SplatFormatError
        Not a regular file, or none of the formats.
    """
    path = Path(path)
    f, _ = open_regular(path)
    with f:
        head = f.read(4)
    if head[:3] == b"ply":
        elements, _, _ = read_ply_header(path)
        return "compressed_ply" if is_compressed_ply(elements) else "ply"
    if head[:2] == b"\x1f\x8b" or head == MAGIC.to_bytes(4, "little"):
        return "spz"
    if path.suffix.lower() == ".splat":
        return "splat"
    raise SplatFormatError(
        f"{path}: not a known splat file (PLY, compressed PLY, SPZ, or .splat by its suffix); starts with {head!r}"
    )


def load_splat(path: str | os.PathLike) -> Gaussians:
    """Read an INRIA PLY, compressed PLY, SPZ or .splat file into Gaussians (format by content).

    Parameters
    ----------
    path : str or PathLike
        The file.

    Returns
    -------
    Gaussians
        As the format's reader returns them (extrinsplat.io.ply.load_ply,
        compressed_ply.load_compressed_ply, spz.load_spz, splat.load_dotsplat): means (N, 3),
        quats (N, 4) w, x, y, z unit, scales (N, 3) linear, opacities (N,) in [0, 1],
        sh (N, K, 3); float32.

    Raises
    ------
    SplatFormatError
        A ValueError naming the file: not a regular file, an unknown format, or a file its
        format's reader refuses.
    PlyFormatError
        An INRIA PLY that load_ply refuses (also a ValueError).
    """
    kind = splat_format(path)
    if kind == "ply":
        return load_ply(path)
    return {"compressed_ply": load_compressed_ply, "spz": load_spz, "splat": load_dotsplat}[kind](path)


def save_splat(path: str | os.PathLike, g: Gaussians, *, overwrite: bool = False) -> None:
    """Write Gaussians in the format the suffix names, atomically.

    ``.compressed.ply``: compressed PLY; ``.ply``: INRIA PLY (lossless); ``.spz``: SPZ version 3;
    ``.splat``: antimatter15 .splat (DC colour only). The lossy formats quantise as
    docs/formats.md says.

    Parameters
    ----------
    path : str or PathLike
        The file to write; its suffix picks the format (case-insensitive).
    g : Gaussians
        The Gaussians.
    overwrite : bool, optional
        Replace an existing file.

    Raises
    ------
    ValueError
        An unknown suffix, or values the format cannot hold.
    FileExistsError
        `path` exists and `overwrite` is False.
    IsADirectoryError, FileNotFoundError, PermissionError
        As for `extrinsplat.io.files.write_atomically`.
    """
    path = Path(path)
    name = path.name.lower()
    if name.endswith(".compressed.ply"):
        save_compressed_ply(path, g, overwrite=overwrite)
    elif name.endswith(".ply"):
        save_ply(path, g, overwrite=overwrite)
    elif name.endswith(".spz"):
        save_spz(path, g, overwrite=overwrite)
    elif name.endswith(".splat"):
        save_dotsplat(path, g, overwrite=overwrite)
    else:
        raise ValueError(f"{path}: unknown splat suffix; use one of {', '.join(SUFFIXES)}")
