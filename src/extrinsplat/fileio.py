"""Safe file writing: every file is written beside its target and moved into place, so a
reader never sees a partial file, and nothing existing is replaced unless asked."""

from __future__ import annotations

import io
import os
import secrets
from pathlib import Path
from typing import BinaryIO, Callable

import numpy as np


def write_atomically(path: str | os.PathLike, write: Callable[[BinaryIO], None], overwrite: bool = False) -> Path:
    """Call write(f) on a temporary file beside `path`, fsync it, then move it to `path`.

    Raises FileExistsError if `path` exists (or appears meanwhile) and `overwrite` is False."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path}: file exists; pass overwrite=True to replace it")
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # the umask applies
    try:
        with os.fdopen(fd, "wb") as f:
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
    """Write a float image in [0, 1] ((H,W) or (H,W,3)) or a uint8 image as PNG, atomically."""
    from PIL import Image

    image = np.asarray(image)
    if image.dtype != np.uint8:
        image = to_uint8(image)
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG")
    return write_atomically(path, lambda f: f.write(buffer.getvalue()), overwrite)
