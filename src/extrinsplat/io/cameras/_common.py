"""Helpers the camera readers share.

Errors naming the file, file reading, rotations and viewmats, checked JSON values, and finding
the images a camera file names.

Private to extrinsplat.io.cameras: the names are public within the package only.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from extrinsplat.io.cameras.camera import IMAGE_SUFFIXES, Camera, CameraFormatError
from extrinsplat.io.files import read_bounded

UNDISTORT_HINT = (
    "the images must be undistorted first (e.g. with `colmap image_undistorter`, which writes "
    "PINHOLE cameras and undistorted images), then load the undistorted model"
)


def fail(path, message: str) -> CameraFormatError:
    """CameraFormatError "<path>: <message>" (returned, for the caller to raise)."""
    return CameraFormatError(f"{path}: {message}")


MODEL_MAX_BYTES = 4 << 30
"""The largest COLMAP model file read (images.bin with its 2D points, points3D.bin), bytes."""
JSON_MAX_BYTES = 256 << 20
"""The largest cameras.json or transforms.json read, bytes (100k cameras take about 60 MB)."""


def read_bytes(path: Path, max_bytes: int = MODEL_MAX_BYTES) -> bytes:
    """The file's bytes; CameraFormatError when it cannot be read, is no regular file or is too large."""
    try:
        return read_bounded(path, max_bytes, "camera file")
    except OSError as e:
        raise fail(path, f"cannot read file ({e.strerror or e})") from e
    except ValueError as e:  # not a regular file, or over the budget (the message names the path)
        raise CameraFormatError(str(e)) from None


def read_text(path: Path, max_bytes: int = MODEL_MAX_BYTES) -> str:
    """The file's text (UTF-8); CameraFormatError when it cannot be read or decoded."""
    try:
        return read_bytes(path, max_bytes).decode("utf-8")
    except UnicodeDecodeError as e:
        raise fail(path, f"not a UTF-8 text file ({e})") from e


# -- rotations, viewmats, intrinsics ---------------------------------------------------------


def quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """(4,) unit quaternion w, x, y, z -> (3, 3) float64 rotation matrix."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def checked_rotation(R, path, what: str, tol: float = 1e-4) -> np.ndarray:
    """(3, 3) rotation, checked orthonormal with det +1 within `tol`, then projected onto SO(3).

    The projection (U Vᵀ of the SVD) removes the rounding of matrices stored as decimal text.
    """
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.isfinite(R).all():
        raise fail(path, f"{what}: rotation must be a finite 3x3 matrix, got shape {R.shape}")
    err = np.abs(R.T @ R - np.eye(3)).max()
    if err > tol or np.linalg.det(R) < 0:
        raise fail(
            path,
            f"{what}: rotation is not orthonormal with det +1 (|RᵀR - I| = {err:.2e}, det = {np.linalg.det(R):.4f})",
        )
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


def viewmat(R_wc: np.ndarray, t_wc: np.ndarray) -> np.ndarray:
    """(4, 4) world -> camera from its rotation (3, 3) and translation (3,)."""
    out = np.eye(4)
    out[:3, :3] = R_wc
    out[:3, 3] = t_wc
    return out


def viewmat_from_c2w(R_cw: np.ndarray, center: np.ndarray) -> np.ndarray:
    """(4, 4) world -> camera from camera -> world rotation (3, 3) and camera centre (3,)."""
    return viewmat(R_cw.T, -R_cw.T @ center)


def intrinsics(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """(3, 3) float64 pinhole intrinsics from focal lengths and principal point (pixels)."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def make_camera(path, what: str, **kwargs) -> Camera:
    """Camera(**kwargs); its ValueError becomes a CameraFormatError naming the file and entry."""
    try:
        return Camera(**kwargs)
    except ValueError as e:
        raise fail(path, f"{what}: {e}") from e


def sorted_cameras(cams: Iterable[Camera], path) -> list[Camera]:
    """Cameras sorted by name (stable for equal names); CameraFormatError when there are none."""
    out = sorted(cams, key=lambda c: c.name)
    if not out:
        raise fail(path, "holds no cameras")
    return out


# -- image names -----------------------------------------------------------------------------


def stem(name: str) -> str:
    """File stem of an image name: 'dir/a.jpg' -> 'a'; a name without an image suffix keeps its dots."""
    p = Path(name)
    return p.stem if p.suffix in IMAGE_SUFFIXES else p.name


class ImageFinder:
    """Finds image files in a folder by relative name, falling back to the file stem.

    Parameters
    ----------
    folder : Path or None
        The images folder; None or a path that is not a folder finds nothing.
    """

    def __init__(self, folder: Path | None):
        self.folder = folder if folder is not None and folder.is_dir() else None
        self._by_stem: dict[str, Path] | None = None

    def find(self, name: str) -> str | None:
        """Path (str) of the image called `name` (with or without extension), or None."""
        if self.folder is None:
            return None
        direct = self.folder / name
        if direct.is_file():
            return str(direct)
        for suffix in IMAGE_SUFFIXES:
            candidate = direct.with_name(direct.name + suffix)
            if candidate.is_file():
                return str(candidate)
        stems = self._stems()
        hit = stems.get(stem(name)) or stems.get(Path(name).name)  # 'frame.0001' has no suffix
        return str(hit) if hit is not None else None

    def _stems(self) -> dict[str, Path]:
        if self._by_stem is None:
            files = sorted(p for p in self.folder.iterdir() if p.suffix in IMAGE_SUFFIXES)
            self._by_stem = {p.stem: p for p in files}
        return self._by_stem


# -- JSON ------------------------------------------------------------------------------------


def _unique_keys(pairs: list) -> dict:
    """Hook for json.loads (object_pairs_hook): a dict, ValueError when a key repeats (json would keep the last)."""
    keys = [k for k, _ in pairs]
    repeated = sorted({k for k in keys if keys.count(k) > 1})
    if repeated:
        raise ValueError(f"the key {repeated[0]!r} appears twice in one object")
    return dict(pairs)


def load_json(path: Path):
    """The parsed JSON file; CameraFormatError for invalid JSON, repeated keys or deep nesting."""
    try:
        return json.loads(read_text(path, JSON_MAX_BYTES), object_pairs_hook=_unique_keys)
    except json.JSONDecodeError as e:
        raise fail(path, f"not valid JSON ({e})") from e
    except ValueError as e:
        raise fail(path, str(e)) from e
    except RecursionError:
        raise fail(path, "not usable JSON (nested too deeply)") from None


def _is_number_tree(value) -> bool:
    """Nested lists of JSON numbers (not strings, not booleans) only."""
    if isinstance(value, list):
        return all(_is_number_tree(v) for v in value)
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def number(entry: dict, key: str, path, what: str) -> float:
    """entry[key] as a float; CameraFormatError unless it is a finite JSON number (not a bool)."""
    value = entry.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise fail(path, f"{what}: {key!r} must be a finite number, got {value!r}")
    return float(value)


def matrix(value, shapes: tuple[tuple[int, ...], ...], path, what: str) -> np.ndarray:
    """A finite float64 array of one of `shapes`, else CameraFormatError."""
    expected = " or ".join(map(str, shapes))
    if not _is_number_tree(value):
        raise fail(path, f"{what}: expected a {expected} array of numbers, got {value!r:.80}")
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise fail(path, f"{what}: expected a {expected} array of numbers, got {value!r:.80}") from e
    if arr.shape not in shapes or not np.isfinite(arr).all():
        raise fail(path, f"{what}: expected a finite {expected} array, got shape {arr.shape}")
    return arr
