"""Safe file writing and reading: atomic writes, PNG images, bounded reads and .npz files read defensively.

Every file is written beside its target (a hidden ``.<name>.<12 hex>.tmp``) and moved into
place, so a reader never sees a partial file, and nothing existing is replaced unless asked;
`remove_orphan_temps` removes the temporary files a killed writer left. Every reader opens its
file with `open_regular` / `read_bounded`: only a regular file (never a FIFO, a device or
/dev/zero behind a link), its size checked against a stated budget before anything is read.
.npz files are read without pickles, without trusting the sizes their members declare, with a
budget on their total decompressed size, and skipping the members the caller does not know.
"""

from __future__ import annotations

import io
import math
import os
import re
import secrets
import stat
import zipfile
from collections.abc import Callable, Collection
from pathlib import Path
from typing import BinaryIO

import numpy as np


def write_atomically(path: str | os.PathLike, write: Callable[[BinaryIO], None], overwrite: bool = False) -> Path:
    """Call write(f) on a temporary file beside `path`, fsync it, then move it to `path`.

    A replaced file keeps its permission bits; a new one gets the umask's. Without `overwrite`
    the move is a hard link, which fails when `path` appeared meanwhile (file systems without
    hard links: a check, then a rename).

    Parameters
    ----------
    path : str or PathLike
        The file to write.
    write : callable
        ``write(f)`` writes the contents to the binary file object `f`.
    overwrite : bool, optional
        Replace an existing file.

    Returns
    -------
    Path
        `path`.

    Raises
    ------
    FileExistsError
        `path` exists (or appears meanwhile) and `overwrite` is False.
    IsADirectoryError
        `path` is a folder.
    FileNotFoundError
        The folder of `path` does not exist.
    PermissionError
        Files cannot be created in that folder.
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path}: is a folder, not a file")
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path}: file exists; pass overwrite=True to replace it")
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # the umask applies
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: cannot write: the folder {path.parent} does not exist") from None
    except PermissionError:
        raise PermissionError(f"{path}: cannot write: no permission to create files in {path.parent}") from None
    try:
        with os.fdopen(fd, "wb") as f:
            if overwrite and path.exists():  # a replaced file keeps its permissions (a private one stays private)
                os.chmod(f.fileno(), stat.S_IMODE(path.stat().st_mode))
            write(f)
            f.flush()
            os.fsync(f.fileno())
        if overwrite:
            os.replace(tmp, path)
        else:
            _move_no_clobber(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def _move_no_clobber(tmp: Path, path: Path) -> None:
    """Move tmp to path, failing with FileExistsError if path appeared meanwhile."""
    try:
        os.link(tmp, path)  # atomic, and fails if path exists
    except FileExistsError:
        raise FileExistsError(f"{path}: file exists; pass overwrite=True to replace it") from None
    except OSError:  # no hard links on this file system
        if path.exists():
            raise FileExistsError(f"{path}: file exists; pass overwrite=True to replace it") from None
        os.replace(tmp, path)


TEMP_NAME = re.compile(r"\.(.+)\.[0-9a-f]{12}\.tmp")
"""The name of write_atomically's temporary files: ``.<target name>.<12 hex digits>.tmp``."""


def remove_orphan_temps(folder: str | os.PathLike, recursive: bool = True) -> list[Path]:
    """Remove the temporary files that an interrupted `write_atomically` left in a folder.

    Parameters
    ----------
    folder : str or PathLike
        The folder; a missing one holds nothing.
    recursive : bool, optional
        Also in its subfolders (symbolic links to folders are not followed).

    Returns
    -------
    list of Path
        The files removed (regular files named as TEMP_NAME only).
    """
    folder = Path(folder)
    removed = []
    if not folder.is_dir() or folder.is_symlink():
        return removed
    for root, _dirs, files in os.walk(folder) if recursive else [(str(folder), [], os.listdir(folder))]:
        for name in files:
            path = Path(root) / name
            if TEMP_NAME.fullmatch(name) and path.is_file() and not path.is_symlink():
                try:
                    path.unlink()
                except OSError:  # gone meanwhile, or not ours to remove
                    continue
                removed.append(path)
    return removed


def open_regular(path: str | os.PathLike, max_bytes: int, what: str = "file") -> BinaryIO:
    """Open a file for reading, refusing anything but a regular file of at most `max_bytes`.

    The file is opened without blocking (a FIFO would wait for a writer forever) and checked with
    fstat on the open descriptor, so a link swapped meanwhile cannot bring in another file.

    Parameters
    ----------
    path : str or PathLike
        The file.
    max_bytes : int
        The most bytes the caller will read.
    what : str, optional
        What the file is, for the messages ("cameras.json", "label image").

    Returns
    -------
    BinaryIO
        The open file (blocking again), at offset 0; the caller closes it.

    Raises
    ------
    FileNotFoundError, PermissionError, IsADirectoryError
        The file cannot be opened.
    ValueError
        It is not a regular file (a FIFO, a device, a socket) or it is larger than `max_bytes`;
        the message names the file, its size and the budget.
    """
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0))
    except IsADirectoryError:
        raise IsADirectoryError(f"{path}: is a folder, not a {what}") from None
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise IsADirectoryError(f"{path}: is a folder, not a {what}")
        if not stat.S_ISREG(st.st_mode):
            raise ValueError(f"{path}: not a regular file (a FIFO, device or socket); a {what} must be a file")
        if st.st_size > max_bytes:
            raise ValueError(
                f"{path}: {st.st_size:,} bytes, more than a {what} may hold ({max_bytes:,} bytes); refused unread"
            )
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_bounded(path: str | os.PathLike, max_bytes: int, what: str = "file") -> bytes:
    """The bytes of a regular file of at most `max_bytes`, its type and size checked before reading.

    Parameters
    ----------
    path : str or PathLike
        The file.
    max_bytes : int
        The budget: a larger file is refused unread.
    what : str, optional
        What the file is, for the messages.

    Returns
    -------
    bytes
        The content (at most `max_bytes`, even when the file grows while it is read).

    Raises
    ------
    FileNotFoundError, PermissionError, IsADirectoryError, ValueError
        As `open_regular`; ValueError also when the file grew past the budget while read.
    """
    with open_regular(path, max_bytes, what) as f:
        data = f.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise ValueError(f"{path}: grew past the {max_bytes:,} bytes a {what} may hold while it was read")
    return data


def to_uint8(image: np.ndarray) -> np.ndarray:
    """Float image in [0, 1] -> uint8 image, clamped and rounded.

    Parameters
    ----------
    image : array_like
        Any shape, typically (H, W) or (H, W, 3); values in [0, 1] (others are clamped, NaN and
        -inf give 0, +inf gives 255).

    Returns
    -------
    ndarray, uint8
        Same shape: round(255 * value).
    """
    image = np.nan_to_num(np.asarray(image, np.float64), nan=0.0, posinf=1.0, neginf=0.0)
    return (np.clip(image, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def save_png(path: str | os.PathLike, image: np.ndarray, overwrite: bool = False) -> Path:
    """Write an image as PNG, atomically (see `write_atomically`).

    Parameters
    ----------
    path : str or PathLike
        The file to write.
    image : array_like, shape (H, W), (H, W, 3) or (H, W, 4)
        Floats in [0, 1] (converted by `to_uint8`), uint8, or bool (a mask: white where True).
        Other integer images (label images hold ids, not intensities) are refused.
    overwrite : bool, optional
        Replace an existing file.

    Returns
    -------
    Path
        `path`.

    Raises
    ------
    ValueError
        Another shape or dtype.
    FileExistsError
        `path` exists and `overwrite` is False (and the errors of `write_atomically`).
    """
    from PIL import Image

    image = np.asarray(image)
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (3, 4)):
        raise ValueError(
            f"{path}: a PNG is written from an (H, W), (H, W, 3) or (H, W, 4) image, got shape {image.shape}"
        )
    if image.dtype == bool:  # a mask: white where True
        image = image.astype(np.uint8) * 255
    if image.dtype != np.uint8 and not np.issubdtype(image.dtype, np.floating):
        raise ValueError(
            f"{path}: a PNG is written from floats in [0, 1] or uint8, got {image.dtype} "
            "(colour label images first: extrinsplat.viz.label_colors)"
        )
    if image.dtype != np.uint8:
        image = to_uint8(image)
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG")
    return write_atomically(path, lambda f: f.write(buffer.getvalue()), overwrite)


class NotNpzError(ValueError):
    """A file that is not an .npz (zip) archive at all."""


class DamagedNpzError(ValueError):
    """An .npz archive whose members cannot be read as they declare themselves."""


# A deflated stream expands at most about 1032 times; a member claiming more is damaged.
_MAX_DEFLATE_RATIO = 1100

NPZ_MAX_BYTES = 4 << 30
"""Default budget of read_npz: the most bytes the members read may hold together, decompressed."""


def read_npz(
    path: str | os.PathLike,
    members: Collection[str] | Callable[[str], bool] | None = None,
    max_bytes: int = NPZ_MAX_BYTES,
) -> dict[str, np.ndarray]:
    """The arrays of an .npz file, never unpickling and never allocating more than a budget.

    Each member's .npy header is checked against the member's stored size before its data is
    read (numpy would allocate whatever a header declares first), and the decompressed sizes of
    the members to read are summed against `max_bytes` before any is read.

    Parameters
    ----------
    path : str or PathLike
        The .npz file (a regular file: see `open_regular`).
    members : collection of str or callable, optional
        The member names (without ``.npy``) to read, or a predicate on them; other members are
        skipped unread (default: all).
    max_bytes : int, optional
        The most bytes the members read may hold together, decompressed (and the most the file
        itself may hold).

    Returns
    -------
    dict of str to ndarray
        By member name (without ``.npy``), dtypes and shapes as stored.

    Raises
    ------
    FileNotFoundError, IsADirectoryError, PermissionError
        The file cannot be opened.
    NotNpzError
        The file is not a zip archive.
    DamagedNpzError
        A member is damaged, repeated, holds Python objects, or declares more data than it
        holds, or the members to read declare more than `max_bytes` together. The messages say
        what is wrong; the caller names the file.
    ValueError
        The path is not a regular file, or the file is larger than `max_bytes`.
    """
    if members is None:
        wanted: Callable[[str], bool] = lambda name: True  # noqa: E731
    elif callable(members):
        wanted = members
    else:
        names = frozenset(members)
        wanted = names.__contains__
    f = open_regular(path, max_bytes, "npz file")
    try:
        zf = zipfile.ZipFile(f)
    except zipfile.BadZipFile as e:
        f.close()
        raise NotNpzError(f"not an .npz (zip) file: {e}") from None
    except (NotImplementedError, EOFError, ValueError) as e:  # a directory entry zipfile cannot take
        f.close()
        raise DamagedNpzError(f"damaged zip directory ({type(e).__name__}: {e})") from None
    file_bytes = os.fstat(f.fileno()).st_size
    arrays: dict[str, np.ndarray] = {}
    with f, zf:
        infos, seen = [], set()
        for info in zf.infolist():
            name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
            if name in seen:
                raise DamagedNpzError(f"member {name!r} appears twice")
            seen.add(name)
            if wanted(name):
                infos.append((name, info))
        total = sum(info.file_size for _, info in infos)
        if total > max_bytes:
            raise DamagedNpzError(
                f"its members declare {total:,} bytes together, more than the {max_bytes:,} bytes allowed"
            )
        for name, info in infos:
            try:
                arrays[name] = _read_member(zf, info, file_bytes)
            except (zipfile.BadZipFile, EOFError, OSError, RuntimeError, NotImplementedError) as e:
                raise DamagedNpzError(f"member {name!r} is damaged ({type(e).__name__}: {e})") from None
            except ValueError as e:
                raise DamagedNpzError(f"member {name!r}: {e}") from None
    return arrays


def _read_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, file_bytes: int) -> np.ndarray:
    """One member's array, its sizes checked first (ValueError saying what is wrong)."""
    stored = info.compress_size
    ratio = 1 if info.compress_type == zipfile.ZIP_STORED else _MAX_DEFLATE_RATIO
    if stored > file_bytes or info.file_size > max(stored, 1) * ratio:
        raise ValueError(f"declares {info.file_size:,} bytes, more than the file can hold")
    with zf.open(info) as f:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            read_header = np.lib.format.read_array_header_1_0
        else:
            read_header = np.lib.format.read_array_header_2_0
        shape, fortran, dtype = read_header(f)
        if dtype.hasobject:
            raise ValueError("holds Python objects, which are never unpickled")
        declared = math.prod(shape) * dtype.itemsize
        held = info.file_size - f.tell()
        if declared != held:
            raise ValueError(f"declares shape {shape} {dtype} ({declared:,} bytes) but holds {held:,} bytes")
    with zf.open(info) as f:
        return np.lib.format.read_array(f, allow_pickle=False)
