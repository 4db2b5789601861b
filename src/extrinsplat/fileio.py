"""Safe file writing and reading: every file is written beside its target and moved into place,
so a reader never sees a partial file, and nothing existing is replaced unless asked; .npz files
are read without pickles and without trusting the sizes their members declare."""

from __future__ import annotations

import io
import math
import os
import secrets
import stat
import zipfile
from pathlib import Path
from typing import BinaryIO, Callable

import numpy as np


def write_atomically(path: str | os.PathLike, write: Callable[[BinaryIO], None], overwrite: bool = False) -> Path:
    """Call write(f) on a temporary file beside `path`, fsync it, then move it to `path`.

    Raises FileExistsError if `path` exists (or appears meanwhile) and `overwrite` is False."""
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


def to_uint8(image: np.ndarray) -> np.ndarray:
    """Float image in [0, 1] (H,W) or (H,W,3) -> uint8, clamped and rounded; NaN becomes 0."""
    image = np.nan_to_num(np.asarray(image, np.float64), nan=0.0, posinf=1.0, neginf=0.0)
    return (np.clip(image, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def save_png(path: str | os.PathLike, image: np.ndarray, overwrite: bool = False) -> Path:
    """Write a float image in [0, 1] ((H,W) or (H,W,3)) or a uint8 image as PNG, atomically.
    Other integer images (label images: ids, not intensities) are refused, as other shapes."""
    from PIL import Image

    image = np.asarray(image)
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (3, 4)):
        raise ValueError(f"{path}: a PNG is written from an (H, W), (H, W, 3) or (H, W, 4) image, got shape {image.shape}")
    if image.dtype == bool:  # a mask: white where True
        image = image.astype(np.uint8) * 255
    if image.dtype != np.uint8 and not np.issubdtype(image.dtype, np.floating):
        raise ValueError(f"{path}: a PNG is written from floats in [0, 1] or uint8, got {image.dtype} "
                         "(colour label images first: extrinsplat.viz.label_colors)")  # fmt: skip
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


def read_npz(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """All arrays of an .npz file, by name, never unpickling and never allocating more than the
    file can hold: each member's .npy header is checked against the member's stored size before
    its data is read (numpy would allocate whatever a header declares first). Raises
    FileNotFoundError, IsADirectoryError, PermissionError, NotNpzError or DamagedNpzError saying
    what is wrong (the caller names the file)."""
    try:
        zf = zipfile.ZipFile(path)
    except zipfile.BadZipFile as e:
        raise NotNpzError(f"not an .npz (zip) file: {e}") from None
    except (NotImplementedError, EOFError) as e:  # a directory entry zipfile cannot take
        raise DamagedNpzError(f"damaged zip directory ({type(e).__name__}: {e})") from None
    file_bytes = os.path.getsize(path)
    arrays: dict[str, np.ndarray] = {}
    with zf:
        for info in zf.infolist():
            name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
            if name in arrays:
                raise DamagedNpzError(f"member {name!r} appears twice")
            try:
                arrays[name] = _read_member(zf, info, file_bytes)
            except (zipfile.BadZipFile, EOFError, OSError, RuntimeError, NotImplementedError) as e:
                raise DamagedNpzError(f"member {name!r} is damaged ({type(e).__name__}: {e})") from None
            except ValueError as e:
                raise DamagedNpzError(f"member {name!r}: {e}") from None
    return arrays


def _read_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, file_bytes: int) -> np.ndarray:
    stored = info.compress_size
    if stored > file_bytes or info.file_size > max(stored, 1) * (1 if info.compress_type == zipfile.ZIP_STORED else _MAX_DEFLATE_RATIO):
        raise ValueError(f"declares {info.file_size:,} bytes, more than the file can hold")
    with zf.open(info) as f:
        version = np.lib.format.read_magic(f)
        read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, fortran, dtype = read_header(f)
        if dtype.hasobject:
            raise ValueError("holds Python objects, which are never unpickled")
        declared = math.prod(shape) * dtype.itemsize
        if declared != info.file_size - f.tell():
            raise ValueError(f"declares shape {shape} {dtype} ({declared:,} bytes) but holds {info.file_size - f.tell():,} bytes")
    with zf.open(info) as f:
        return np.lib.format.read_array(f, allow_pickle=False)
