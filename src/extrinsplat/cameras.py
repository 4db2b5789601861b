"""Cameras: pinhole views in OpenCV axes, and readers for COLMAP, 3DGS cameras.json and
nerfstudio transforms.json.

  load_cameras(path, *, images_dir=None) -> list[Camera]   any supported source, sorted by name
  read_colmap_model(path, *, points=True) -> ColmapModel   raw COLMAP model (text or binary)
  load_gs_cameras_json / load_transforms_json / colmap_to_cameras   the individual readers
  save_gs_cameras_json(path, cameras)                      write a 3DGS cameras.json
  scale_cameras(cameras, factor_or_size) -> list[Camera]
Malformed input raises CameraFormatError (a ValueError) naming the file and the problem.

Conventions (see docs/concepts.md):
  viewmat (4, 4) float64  world -> camera, OpenCV axes (x right, y down, z forward)
  K       (3, 3) float64  intrinsics in pixels; pixel (row i, col j) is centred at u = j + 0.5, v = i + 0.5
  width, height  int      image size in pixels
  name    str             image file stem
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import numpy as np


# The largest image side accepted (pixels): larger sizes in a camera file are damage, and the
# rasterizer would try to allocate them.
MAX_IMAGE_SIDE = 1 << 16
MAX_PIXELS = 1 << 28  # 16384 x 16384


@dataclass(frozen=True, eq=False)
class Camera:
    """One pinhole view. See the module docstring for the conventions."""

    viewmat: np.ndarray
    K: np.ndarray
    width: int
    height: int
    name: str = ""
    image_path: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        viewmat = np.array(self.viewmat, dtype=np.float64)
        K = np.array(self.K, dtype=np.float64)
        if viewmat.shape != (4, 4) or K.shape != (3, 3):
            raise ValueError(f"Camera {self.name!r}: viewmat must be 4x4 and K 3x3, got {viewmat.shape}, {K.shape}")
        if not (np.isfinite(viewmat).all() and np.isfinite(K).all()):
            raise ValueError(f"Camera {self.name!r}: viewmat and K must be finite")
        if int(self.width) != self.width or int(self.height) != self.height:
            raise ValueError(f"Camera {self.name!r}: width and height must be whole pixels, got {self.width}x{self.height}")
        if not (0 < int(self.width) <= MAX_IMAGE_SIDE and 0 < int(self.height) <= MAX_IMAGE_SIDE):
            raise ValueError(f"Camera {self.name!r}: width and height must be in 1..{MAX_IMAGE_SIDE} pixels, got {self.width}x{self.height}")
        if int(self.width) * int(self.height) > MAX_PIXELS:
            raise ValueError(f"Camera {self.name!r}: {self.width}x{self.height} is more than {MAX_PIXELS:,} pixels")
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f"Camera {self.name!r}: focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
        object.__setattr__(self, "viewmat", viewmat)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    # -- derived quantities -------------------------------------------------------------
    @property
    def R(self) -> np.ndarray:
        """(3, 3) world -> camera rotation."""
        return self.viewmat[:3, :3]

    @property
    def t(self) -> np.ndarray:
        """(3,) world -> camera translation."""
        return self.viewmat[:3, 3]

    @property
    def center(self) -> np.ndarray:
        """(3,) camera centre in world coordinates."""
        return -self.R.T @ self.t

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    # -- constructors and transforms ----------------------------------------------------
    def scaled(self, width: int, height: int) -> "Camera":
        """The same view at another image size (intrinsics scaled per axis)."""
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0] *= sx
        K[1] *= sy
        return Camera(self.viewmat, K, width, height, self.name, self.image_path)

    @classmethod
    def look_at(
        cls,
        eye,
        target,
        up=(0.0, 0.0, 1.0),
        *,
        width: int = 640,
        height: int = 480,
        fov_x_deg: float = 60.0,
        name: str = "",
    ) -> "Camera":
        """A camera at `eye` looking at `target`, with `up` pointing up in the image (y down)."""
        eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
        forward = target - eye
        if np.linalg.norm(forward) == 0:
            raise ValueError("look_at: eye and target coincide")
        z = forward / np.linalg.norm(forward)
        x = np.cross(z, up)
        if np.linalg.norm(x) < 1e-9:
            raise ValueError("look_at: up is parallel to the viewing direction")
        x /= np.linalg.norm(x)
        y = np.cross(z, x)  # points down in the image
        R = np.stack([x, y, z])
        viewmat = np.eye(4)
        viewmat[:3, :3] = R
        viewmat[:3, 3] = -R @ eye
        f = 0.5 * width / np.tan(np.radians(fov_x_deg) / 2)
        K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])
        return cls(viewmat, K, width, height, name)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project world points (M, 3) -> (pixel coords (M, 2) as (u, v), depth z (M,))."""
        points = np.asarray(points, dtype=np.float64)
        cam = points @ self.R.T + self.t
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.fx * cam[:, 0] / z + self.cx
            v = self.fy * cam[:, 1] / z + self.cy
        return np.stack([u, v], axis=1), z


# =====================================================================================
# Readers
# =====================================================================================
#
# Everything below turns a camera file into `Camera`s in the conventions above. Each
# malformed input raises `CameraFormatError` naming the file and the problem.

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".JPG", ".JPEG", ".PNG", ".tif", ".tiff", ".bmp", ".webp", ".exr")

_UNDISTORT_HINT = (
    "the images must be undistorted first (e.g. with `colmap image_undistorter`, which writes "
    "PINHOLE cameras and undistorted images), then load the undistorted model"
)


class CameraFormatError(ValueError):
    """A camera file is missing, malformed, or uses a camera model this library cannot use."""


# -- COLMAP model containers --------------------------------------------------------------

# COLMAP camera models: model id -> (name, number of parameters).
COLMAP_MODELS: dict[int, tuple[str, int]] = {
    0: ("SIMPLE_PINHOLE", 3),
    1: ("PINHOLE", 4),
    2: ("SIMPLE_RADIAL", 4),
    3: ("RADIAL", 5),
    4: ("OPENCV", 8),
    5: ("OPENCV_FISHEYE", 8),
    6: ("FULL_OPENCV", 12),
    7: ("FOV", 5),
    8: ("SIMPLE_RADIAL_FISHEYE", 4),
    9: ("RADIAL_FISHEYE", 5),
    10: ("THIN_PRISM_FISHEYE", 12),
    11: ("RAD_TAN_THIN_PRISM_FISHEYE", 16),
}
_MODEL_PARAMS = {name: n for name, n in COLMAP_MODELS.values()}

# Models that are a pinhole when their distortion parameters (indices) are all zero.
_PINHOLE_WHEN_ZERO = {
    "SIMPLE_RADIAL": slice(3, None),
    "RADIAL": slice(3, None),
    "OPENCV": slice(4, None),
    "FULL_OPENCV": slice(4, None),
}


@dataclass(frozen=True, eq=False)
class ColmapCamera:
    """One COLMAP camera (intrinsics): `params` as COLMAP stores them for `model`."""

    camera_id: int
    model: str
    width: int
    height: int
    params: np.ndarray  # (n_params,) float64, pixels


@dataclass(frozen=True, eq=False)
class ColmapImage:
    """One registered COLMAP image: world -> camera pose and its 2D observations."""

    image_id: int
    qvec: np.ndarray  # (4,) float64, w x y z, world -> camera rotation
    tvec: np.ndarray  # (3,) float64, world -> camera translation
    camera_id: int
    name: str  # file name relative to the images folder, as COLMAP stores it
    xys: np.ndarray  # (M, 2) float64 keypoints in pixels (pixel centres at +0.5)
    point3D_ids: np.ndarray  # (M,) int64, -1 where the keypoint has no 3D point


@dataclass(frozen=True, eq=False)
class ColmapPoints:
    """COLMAP SfM points (tracks are not kept)."""

    ids: np.ndarray  # (P,) int64
    xyz: np.ndarray  # (P, 3) float64, world units
    rgb: np.ndarray  # (P, 3) uint8
    error: np.ndarray  # (P,) float64, mean reprojection error in pixels


@dataclass(frozen=True, eq=False)
class ColmapModel:
    """A COLMAP sparse model as read from a folder (text or binary)."""

    path: Path
    cameras: dict[int, ColmapCamera]
    images: dict[int, ColmapImage]
    points: ColmapPoints | None = None


# -- small helpers ------------------------------------------------------------------------


def _fail(path, message: str) -> CameraFormatError:
    return CameraFormatError(f"{path}: {message}")


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as e:
        raise _fail(path, f"cannot read file ({e.strerror or e})") from e


def _read_text(path: Path) -> str:
    try:
        return _read_bytes(path).decode("utf-8")
    except UnicodeDecodeError as e:
        raise _fail(path, f"not a UTF-8 text file ({e})") from e


def _quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """(4,) unit quaternion w, x, y, z -> (3, 3) rotation matrix."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _checked_rotation(R, path, what: str, tol: float = 1e-4) -> np.ndarray:
    """(3, 3) rotation, checked orthonormal with det +1 within `tol`, then projected onto SO(3)."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.isfinite(R).all():
        raise _fail(path, f"{what}: rotation must be a finite 3x3 matrix, got shape {R.shape}")
    err = np.abs(R.T @ R - np.eye(3)).max()
    if err > tol or np.linalg.det(R) < 0:
        raise _fail(path, f"{what}: rotation is not orthonormal with det +1 (|RᵀR - I| = {err:.2e}, det = {np.linalg.det(R):.4f})")
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


def _viewmat(R_wc: np.ndarray, t_wc: np.ndarray) -> np.ndarray:
    """(4, 4) world -> camera from its rotation (3, 3) and translation (3,)."""
    viewmat = np.eye(4)
    viewmat[:3, :3] = R_wc
    viewmat[:3, 3] = t_wc
    return viewmat


def _viewmat_from_c2w(R_cw: np.ndarray, center: np.ndarray) -> np.ndarray:
    """(4, 4) world -> camera from camera -> world rotation (3, 3) and camera centre (3,)."""
    return _viewmat(R_cw.T, -R_cw.T @ center)


def _intrinsics(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def _make_camera(path, what: str, **kwargs) -> Camera:
    try:
        return Camera(**kwargs)
    except ValueError as e:
        raise _fail(path, f"{what}: {e}") from e


def _stem(name: str) -> str:
    """File stem of an image name: 'dir/a.jpg' -> 'a'; a name without an image suffix keeps its dots."""
    p = Path(name)
    return p.stem if p.suffix in IMAGE_SUFFIXES else p.name


def _sorted(cams: Iterable[Camera], path) -> list[Camera]:
    """Cameras sorted by name (stable for equal names); CameraFormatError when there are none."""
    out = sorted(cams, key=lambda c: c.name)
    if not out:
        raise _fail(path, "holds no cameras")
    return out


class _ImageFinder:
    """Finds image files in a folder by relative name, falling back to the file stem."""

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
        hit = stems.get(_stem(name)) or stems.get(Path(name).name)  # 'frame.0001' has no suffix
        return str(hit) if hit is not None else None

    def _stems(self) -> dict[str, Path]:
        if self._by_stem is None:
            files = sorted(p for p in self.folder.iterdir() if p.suffix in IMAGE_SUFFIXES)
            self._by_stem = {p.stem: p for p in files}
        return self._by_stem


# -- COLMAP text --------------------------------------------------------------------------


def _text_records(path: Path) -> Iterator[tuple[int, list[str]]]:
    """(line number, tokens) of every non-empty, non-comment line."""
    for lineno, line in enumerate(_read_text(path).splitlines(), 1):
        line = line.strip()
        if line and not line.startswith("#"):
            yield lineno, line.split()


def _parse_colmap_camera(path, where: str, cid, model: str, width, height, params) -> ColmapCamera:
    """Validate one camera record (shared by the text and binary readers)."""
    if model not in _MODEL_PARAMS:
        raise _fail(path, f"{where}: camera {cid}: unknown camera model {model!r} (known: {', '.join(_MODEL_PARAMS)})")
    params = np.asarray(params, dtype=np.float64)
    if params.size != _MODEL_PARAMS[model]:
        raise _fail(path, f"{where}: camera {cid}: model {model} takes {_MODEL_PARAMS[model]} parameters, got {params.size}")
    if not np.isfinite(params).all():
        raise _fail(path, f"{where}: camera {cid}: parameters are not finite: {params.tolist()}")
    if not (0 < width <= MAX_IMAGE_SIDE and 0 < height <= MAX_IMAGE_SIDE):
        raise _fail(path, f"{where}: camera {cid}: image size must be in 1..{MAX_IMAGE_SIDE} pixels, got {width}x{height}")
    return ColmapCamera(int(cid), model, int(width), int(height), params)


def read_colmap_cameras_text(path) -> dict[int, ColmapCamera]:
    """cameras.txt: `CAMERA_ID MODEL WIDTH HEIGHT PARAMS...` per line."""
    path = Path(path)
    cameras: dict[int, ColmapCamera] = {}
    for lineno, tok in _text_records(path):
        where = f"line {lineno}"
        try:
            cid, model, width, height = int(tok[0]), tok[1], int(tok[2]), int(tok[3])
            params = [float(x) for x in tok[4:]]
        except (IndexError, ValueError) as e:
            raise _fail(path, f"{where}: expected 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS...', got {' '.join(tok)!r}") from e
        if cid in cameras:
            raise _fail(path, f"{where}: duplicate camera id {cid}")
        cameras[cid] = _parse_colmap_camera(path, where, cid, model, width, height, params)
    return cameras


def _image_line_pairs(path: Path) -> Iterator[tuple[int, str, str]]:
    """(line number, header line, POINTS2D line) per image; the POINTS2D line may be empty."""
    lines = _read_text(path).splitlines()
    i = 0
    while i < len(lines):
        header = lines[i].strip()
        i += 1
        if not header or header.startswith("#"):
            continue
        points = lines[i].strip() if i < len(lines) else ""
        yield i, header, points
        i += 1


def _parse_points2d(path, where: str, line: str) -> tuple[np.ndarray, np.ndarray]:
    """'X Y POINT3D_ID ...' -> (xys (M, 2) float64, point3D_ids (M,) int64)."""
    tok = line.split()
    if len(tok) % 3:
        raise _fail(path, f"{where}: POINTS2D must be triples 'X Y POINT3D_ID', got {len(tok)} values")
    try:
        xs = np.array([float(v) for v in tok[0::3]], dtype=np.float64)
        ys = np.array([float(v) for v in tok[1::3]], dtype=np.float64)
        ids = np.array([int(v) for v in tok[2::3]], dtype=np.int64)
    except ValueError as e:
        raise _fail(path, f"{where}: bad POINTS2D value ({e})") from e
    return np.stack([xs, ys], axis=1).reshape(-1, 2), ids


def read_colmap_images_text(path) -> dict[int, ColmapImage]:
    """images.txt: `IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`, then a POINTS2D line."""
    path = Path(path)
    images: dict[int, ColmapImage] = {}
    for lineno, header, points in _image_line_pairs(path):
        where = f"line {lineno}"
        tok = header.split()
        try:
            if len(tok) < 10:
                raise ValueError(f"{len(tok)} values")
            iid = int(tok[0])
            qt = np.array([float(v) for v in tok[1:8]])
            cid, name = int(tok[8]), " ".join(tok[9:])
        except ValueError as e:
            raise _fail(path, f"{where}: expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME', got {header!r}") from e
        if iid in images:
            raise _fail(path, f"{where}: duplicate image id {iid}")
        xys, ids = _parse_points2d(path, f"line {lineno + 1}", points)
        images[iid] = ColmapImage(iid, qt[:4], qt[4:], cid, name, xys, ids)
    return images


def read_colmap_points_text(path) -> ColmapPoints:
    """points3D.txt: `POINT3D_ID X Y Z R G B ERROR TRACK[]` per line."""
    path = Path(path)
    ids, xyz, rgb, err = [], [], [], []
    for lineno, tok in _text_records(path):
        try:
            if len(tok) < 8 or (len(tok) - 8) % 2:
                raise ValueError(f"{len(tok)} values")
            ids.append(int(tok[0]))
            xyz.append([float(v) for v in tok[1:4]])
            rgb.append([int(v) for v in tok[4:7]])
            err.append(float(tok[7]))
        except ValueError as e:
            raise _fail(path, f"line {lineno}: expected 'POINT3D_ID X Y Z R G B ERROR (IMAGE_ID POINT2D_IDX)...' ({e})") from e
    return _make_points(path, ids, xyz, rgb, err)


def _make_points(path, ids, xyz, rgb, err) -> ColmapPoints:
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    rgb = np.asarray(rgb, dtype=np.int64).reshape(-1, 3)
    if ((rgb < 0) | (rgb > 255)).any():
        raise _fail(path, "point colours must be in 0..255")
    if not np.isfinite(xyz).all():
        raise _fail(path, "point coordinates are not finite")
    return ColmapPoints(np.asarray(ids, dtype=np.int64), xyz, rgb.astype(np.uint8), np.asarray(err, dtype=np.float64))


# -- COLMAP binary ------------------------------------------------------------------------


class _BinaryReader:
    """Little-endian reader over a file's bytes that reports truncation with the file name."""

    def __init__(self, path: Path):
        self.path = path
        self.data = _read_bytes(path)
        self.offset = 0

    def unpack(self, fmt: str, what: str) -> tuple:
        size = struct.calcsize(fmt)
        self._need(size, what)
        values = struct.unpack_from(fmt, self.data, self.offset)
        self.offset += size
        return values

    def array(self, dtype, count: int, what: str) -> np.ndarray:
        dtype = np.dtype(dtype)
        self._need(count * dtype.itemsize, what)
        out = np.frombuffer(self.data, dtype=dtype, count=count, offset=self.offset).copy()
        self.offset += count * dtype.itemsize
        return out

    def cstring(self, what: str) -> str:
        end = self.data.find(b"\x00", self.offset)
        if end < 0:
            raise _fail(self.path, f"truncated file: no end to {what} starting at byte {self.offset}")
        raw = self.data[self.offset : end]
        self.offset = end + 1
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as e:
            raise _fail(self.path, f"{what} at byte {self.offset} is not UTF-8") from e

    def finish(self) -> None:
        if self.offset != len(self.data):
            raise _fail(self.path, f"{len(self.data) - self.offset} unexpected bytes after the last record")

    def _need(self, size: int, what: str) -> None:
        if size < 0 or self.offset + size > len(self.data):
            raise _fail(
                self.path,
                f"truncated file: {what} needs {size} bytes at byte {self.offset}, "
                f"only {len(self.data) - self.offset} left (file is {len(self.data)} bytes)",
            )


def read_colmap_cameras_binary(path) -> dict[int, ColmapCamera]:
    """cameras.bin: uint64 count, then per camera int32 id, int32 model id, uint64 w, h, float64 params."""
    r = _BinaryReader(Path(path))
    cameras: dict[int, ColmapCamera] = {}
    (count,) = r.unpack("<Q", "the camera count")
    for k in range(count):
        cid, model_id, width, height = r.unpack("<iiQQ", f"camera record {k}")
        if model_id not in COLMAP_MODELS:
            raise _fail(r.path, f"camera {cid}: unknown camera model id {model_id}")
        model, n = COLMAP_MODELS[model_id]
        params = r.array("<f8", n, f"camera {cid} parameters")
        if cid in cameras:
            raise _fail(r.path, f"duplicate camera id {cid}")
        cameras[cid] = _parse_colmap_camera(r.path, f"record {k}", cid, model, width, height, params)
    r.finish()
    return cameras


_POINT2D = np.dtype([("x", "<f8"), ("y", "<f8"), ("id", "<i8")])


def read_colmap_images_binary(path) -> dict[int, ColmapImage]:
    """images.bin: uint64 count, then per image int32 id, 4+3 float64 (q, t), int32 camera id,
    NUL-terminated name, uint64 M, M x (float64 x, float64 y, int64 point3D id)."""
    r = _BinaryReader(Path(path))
    images: dict[int, ColmapImage] = {}
    (count,) = r.unpack("<Q", "the image count")
    for k in range(count):
        iid, *qt, cid = r.unpack("<i7di", f"image record {k}")
        name = r.cstring(f"the name of image {iid}")
        (m,) = r.unpack("<Q", f"the keypoint count of image {iid}")
        pts = r.array(_POINT2D, m, f"the {m} keypoints of image {iid}")
        if iid in images:
            raise _fail(r.path, f"duplicate image id {iid}")
        xys = np.stack([pts["x"], pts["y"]], axis=1).reshape(-1, 2)
        images[iid] = ColmapImage(iid, np.array(qt[:4]), np.array(qt[4:]), cid, name, xys, pts["id"].astype(np.int64))
    r.finish()
    return images


def read_colmap_points_binary(path) -> ColmapPoints:
    """points3D.bin: uint64 count, then per point uint64 id, 3 float64, 3 uint8, float64 error,
    uint64 track length L, L x (int32 image id, int32 point2D index)."""
    r = _BinaryReader(Path(path))
    (count,) = r.unpack("<Q", "the point count")
    ids, xyz, rgb, err = [], [], [], []
    for k in range(count):
        pid, x, y, z, cr, cg, cb, e, track = r.unpack("<Q3d3BdQ", f"point record {k}")
        r.array("<i4", 2 * track, f"the track of point {pid}")
        ids.append(pid)
        xyz.append((x, y, z))
        rgb.append((cr, cg, cb))
        err.append(e)
    r.finish()
    return _make_points(r.path, ids, xyz, rgb, err)


# -- COLMAP model folder ------------------------------------------------------------------


def find_colmap_model(path) -> Path | None:
    """The COLMAP model folder at `path`: itself, `path/sparse/0`, `path/sparse` or `path/0`; None if none."""
    path = Path(path)
    for folder in (path, path / "sparse" / "0", path / "sparse", path / "0"):
        if _model_file(folder, "cameras") and _model_file(folder, "images"):
            return folder
    return None


def _model_file(folder: Path, stem: str) -> Path | None:
    """folder/stem.bin, else folder/stem.txt, else None."""
    for suffix in (".bin", ".txt"):
        if (folder / (stem + suffix)).is_file():
            return folder / (stem + suffix)
    return None


def read_colmap_model(path, *, points: bool = True) -> ColmapModel:
    """Read a COLMAP sparse model (text or binary, per file; .bin wins when both exist).

    `path` is the model folder or a scene folder holding sparse/0 or sparse/. With
    `points=False` points3D is not read (it is the largest file and not needed for cameras).
    """
    folder = find_colmap_model(path)
    if folder is None:
        raise _fail(path, "no COLMAP model here (looked for cameras.{bin,txt} and images.{bin,txt} in ., sparse/0, sparse, 0)")
    cam_file, img_file = _model_file(folder, "cameras"), _model_file(folder, "images")
    cameras = (read_colmap_cameras_binary if cam_file.suffix == ".bin" else read_colmap_cameras_text)(cam_file)
    images = (read_colmap_images_binary if img_file.suffix == ".bin" else read_colmap_images_text)(img_file)
    pts = None
    pts_file = _model_file(folder, "points3D") if points else None
    if pts_file is not None:
        pts = (read_colmap_points_binary if pts_file.suffix == ".bin" else read_colmap_points_text)(pts_file)
    return ColmapModel(folder, cameras, images, pts)


def _colmap_K(cam: ColmapCamera, cam_file: Path) -> np.ndarray:
    """(3, 3) intrinsics of a pinhole COLMAP camera; CameraFormatError for distorted models."""
    p = cam.params
    distortion = _PINHOLE_WHEN_ZERO.get(cam.model)
    if cam.model == "SIMPLE_PINHOLE" or (cam.model in ("SIMPLE_RADIAL", "RADIAL") and not p[distortion].any()):
        return _intrinsics(p[0], p[0], p[1], p[2])
    if cam.model == "PINHOLE" or (cam.model in ("OPENCV", "FULL_OPENCV") and not p[distortion].any()):
        return _intrinsics(p[0], p[1], p[2], p[3])
    raise _fail(
        cam_file,
        f"camera {cam.camera_id} uses the {cam.model} model with distortion "
        f"(params {p.tolist()}); only PINHOLE and SIMPLE_PINHOLE are supported: {_UNDISTORT_HINT}",
    )


def _scene_images_dir(model_dir: Path) -> Path:
    """scene/images for a model at scene/sparse/N, scene/sparse or scene."""
    if model_dir.parent.name == "sparse":
        return model_dir.parent.parent / "images"
    if model_dir.name == "sparse":
        return model_dir.parent / "images"
    return model_dir / "images"


def colmap_to_cameras(model: ColmapModel, *, images_dir: str | Path | None = None) -> list[Camera]:
    """`Camera`s (sorted by name) of a COLMAP model: viewmat from (q, t), K from the camera."""
    cam_file = _model_file(model.path, "cameras") or model.path
    img_file = _model_file(model.path, "images") or model.path
    finder = _ImageFinder(Path(images_dir) if images_dir is not None else _scene_images_dir(model.path))
    out = []
    for image in model.images.values():
        what = f"image {image.image_id} ({image.name})"
        if image.camera_id not in model.cameras:
            raise _fail(img_file, f"{what} refers to camera {image.camera_id}, which {cam_file.name} does not define")
        cam = model.cameras[image.camera_id]
        out.append(
            _make_camera(
                img_file,
                what,
                viewmat=_viewmat(_colmap_rotation(image, img_file, what), image.tvec),
                K=_colmap_K(cam, cam_file),
                width=cam.width,
                height=cam.height,
                name=_stem(image.name),
                image_path=finder.find(image.name),
            )
        )
    return _sorted(out, img_file)


def _colmap_rotation(image: ColmapImage, path, what: str) -> np.ndarray:
    """(3, 3) world -> camera rotation from a (nearly) unit quaternion."""
    q = np.asarray(image.qvec, dtype=np.float64)
    norm = float(np.linalg.norm(q))
    if not np.isfinite(q).all() or not np.isfinite(image.tvec).all() or abs(norm - 1.0) > 1e-3:
        raise _fail(path, f"{what}: pose must be finite with a unit quaternion, got q={q.tolist()} t={list(image.tvec)}")
    return _quat_to_rotmat(q / norm)


# -- 3DGS cameras.json --------------------------------------------------------------------


def _unique_keys(pairs: list) -> dict:
    keys = [k for k, _ in pairs]
    repeated = sorted({k for k in keys if keys.count(k) > 1})
    if repeated:
        raise ValueError(f"the key {repeated[0]!r} appears twice in one object")
    return dict(pairs)


def _load_json(path: Path):
    try:
        return json.loads(_read_text(path), object_pairs_hook=_unique_keys)
    except json.JSONDecodeError as e:
        raise _fail(path, f"not valid JSON ({e})") from e
    except ValueError as e:
        raise _fail(path, str(e)) from e
    except RecursionError:
        raise _fail(path, "not usable JSON (nested too deeply)") from None


def _is_number_tree(value) -> bool:
    """Nested lists of JSON numbers (not strings, not booleans) only."""
    if isinstance(value, list):
        return all(_is_number_tree(v) for v in value)
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _number(entry: dict, key: str, path, what: str) -> float:
    value = entry.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise _fail(path, f"{what}: {key!r} must be a finite number, got {value!r}")
    return float(value)


def _matrix(value, shapes: tuple[tuple[int, ...], ...], path, what: str) -> np.ndarray:
    """A finite float64 array of one of `shapes`, else CameraFormatError."""
    if not _is_number_tree(value):
        raise _fail(path, f"{what}: expected a {' or '.join(map(str, shapes))} array of numbers, got {value!r:.80}")
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise _fail(path, f"{what}: expected a {' or '.join(map(str, shapes))} array of numbers, got {value!r:.80}") from e
    if arr.shape not in shapes or not np.isfinite(arr).all():
        raise _fail(path, f"{what}: expected a finite {' or '.join(map(str, shapes))} array, got shape {arr.shape}")
    return arr


def _gs_camera(entry, path: Path, index: int, finder: _ImageFinder) -> Camera:
    """One 3DGS cameras.json entry -> Camera (rotation camera->world, position = centre)."""
    if not isinstance(entry, dict):
        raise _fail(path, f"entry {index}: expected an object, got {type(entry).__name__}")
    name = entry.get("img_name")
    if not isinstance(name, str) or not name:
        raise _fail(path, f"entry {index}: 'img_name' must be a non-empty string, got {name!r}")
    what = f"entry {index} ({name})"
    w, h = (_number(entry, k, path, what) for k in ("width", "height"))
    R_cw = _checked_rotation(_matrix(entry.get("rotation"), ((3, 3),), path, f"{what} rotation"), path, what)
    center = _matrix(entry.get("position"), ((3,),), path, f"{what} position")
    fx, fy = _number(entry, "fx", path, what), _number(entry, "fy", path, what)
    cx = _number(entry, "cx", path, what) if "cx" in entry else w / 2
    cy = _number(entry, "cy", path, what) if "cy" in entry else h / 2
    if w != int(w) or h != int(h):
        raise _fail(path, f"{what}: width and height must be integers, got {w}x{h}")
    return _make_camera(
        path,
        what,
        viewmat=_viewmat_from_c2w(R_cw, center),
        K=_intrinsics(fx, fy, cx, cy),
        width=int(w),
        height=int(h),
        name=_stem(name),
        image_path=finder.find(name),
    )


def load_gs_cameras_json(path, *, images_dir: str | Path | None = None) -> list[Camera]:
    """3DGS `cameras.json`: a list of {id, img_name, width, height, position, rotation, fx, fy}.

    `rotation` (3, 3) is camera -> world (columns = camera axes in world), `position` (3,) the
    camera centre, both in OpenCV axes; the principal point is the image centre (w/2, h/2)
    unless an entry has `cx`/`cy`. Images are looked up in `images_dir` or `<json dir>/images`.
    """
    path = Path(path)
    data = _load_json(path)
    if not isinstance(data, list):
        raise _fail(path, f"3DGS cameras.json must be a list of cameras, got {type(data).__name__}")
    finder = _ImageFinder(Path(images_dir) if images_dir is not None else path.parent / "images")
    return _sorted((_gs_camera(entry, path, i, finder) for i, entry in enumerate(data)), path)


def save_gs_cameras_json(path, cameras: Sequence[Camera], overwrite: bool = False) -> Path:
    """Write cameras as a 3DGS `cameras.json` that load_gs_cameras_json reads back: per camera
    id, img_name (the name), width, height, position (centre), rotation (camera -> world), fx,
    fy, and cx / cy when the principal point is not the image centre. Atomic; an existing file
    is replaced only with overwrite=True."""
    from .fileio import write_atomically

    entries = []
    for i, cam in enumerate(cameras):
        entry = {"id": i, "img_name": cam.name or f"view_{i:04d}", "width": cam.width, "height": cam.height,
                 "position": cam.center.tolist(), "rotation": cam.R.T.tolist(), "fy": cam.fy, "fx": cam.fx}  # fmt: skip
        if abs(cam.cx - cam.width / 2) > 1e-9 or abs(cam.cy - cam.height / 2) > 1e-9:
            entry.update(cx=cam.cx, cy=cam.cy)
        entries.append(entry)
    data = json.dumps(entries).encode("utf-8")
    return write_atomically(path, lambda f: f.write(data), overwrite)


# -- nerfstudio / NeRF transforms.json ------------------------------------------------------

_GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])  # flips the camera's y and z axes
_NS_PINHOLE_MODELS = ("OPENCV", "PINHOLE", "SIMPLE_PINHOLE")
_NS_DISTORTION = ("k1", "k2", "k3", "k4", "k5", "k6", "p1", "p2")
_NS_INTRINSICS = ("fl_x", "fl_y", "cx", "cy", "w", "h", "camera_model", "camera_angle_x", "camera_angle_y") + _NS_DISTORTION


def _ns_image(frame: dict, base: Path, finder: _ImageFinder | None) -> str | None:
    """Path of a frame's image: in images_dir by name when given, else relative to the json."""
    file_path = str(frame.get("file_path", ""))
    if finder is not None:
        return finder.find(Path(file_path).name)
    return _ImageFinder(base).find(file_path) if file_path else None


def _ns_check_distortion(intr: dict, path, what: str) -> None:
    model = intr.get("camera_model")
    if model is not None and model not in _NS_PINHOLE_MODELS:
        raise _fail(path, f"{what}: camera_model {model!r} is not a pinhole camera; {_UNDISTORT_HINT}")
    nonzero = {k: intr[k] for k in _NS_DISTORTION if k in intr and intr[k] not in (0, 0.0, None)}
    if nonzero:
        raise _fail(path, f"{what}: camera_model {model or 'OPENCV'} with distortion {nonzero}; {_UNDISTORT_HINT}")


def _ns_size(intr: dict, image_path: str | None, path, what: str) -> tuple[int, int]:
    """(w, h) from the intrinsics, else from the image file header."""
    if "w" in intr and "h" in intr:
        w, h = _number(intr, "w", path, what), _number(intr, "h", path, what)
        if w != int(w) or h != int(h):
            raise _fail(path, f"{what}: 'w' and 'h' must be integers, got {w}x{h}")
        return int(w), int(h)
    if image_path is None:
        raise _fail(path, f"{what}: image size unknown: give 'w' and 'h', or make the image file available next to the json")
    try:
        from PIL import Image

        with Image.open(image_path) as im:
            return im.size
    except OSError as e:
        raise _fail(path, f"{what}: image size unknown and {image_path} cannot be read ({e})") from e


def _angle(intr: dict, key: str, path, what: str) -> float:
    """A full field-of-view angle in radians, in (0.001, pi - 0.001): outside, no pinhole focal length."""
    angle = _number(intr, key, path, what)
    if not 1e-3 < angle < math.pi - 1e-3:
        raise _fail(path, f"{what}: {key!r} must be a field of view in radians between 0 and pi, got {angle}")
    return angle


def _ns_K(intr: dict, w: int, h: int, path, what: str) -> np.ndarray:
    """(3, 3) intrinsics from fl_x/fl_y/cx/cy or camera_angle_x/_y (radians, full angle)."""
    if "fl_x" in intr:
        fx = _number(intr, "fl_x", path, what)
    elif "camera_angle_x" in intr:
        fx = 0.5 * w / math.tan(0.5 * _angle(intr, "camera_angle_x", path, what))
    else:
        raise _fail(path, f"{what}: no focal length (need 'fl_x' or 'camera_angle_x')")
    if "fl_y" in intr:
        fy = _number(intr, "fl_y", path, what)
    elif "camera_angle_y" in intr:
        fy = 0.5 * h / math.tan(0.5 * _angle(intr, "camera_angle_y", path, what))
    else:
        fy = fx
    cx = _number(intr, "cx", path, what) if "cx" in intr else w / 2
    cy = _number(intr, "cy", path, what) if "cy" in intr else h / 2
    return _intrinsics(fx, fy, cx, cy)


def _ns_viewmat(frame: dict, path, what: str) -> np.ndarray:
    """(4, 4) world -> camera (OpenCV) from a camera -> world OpenGL `transform_matrix` (4x4 or 3x4)."""
    m = _matrix(frame.get("transform_matrix"), ((4, 4), (3, 4)), path, f"{what} transform_matrix")
    if m.shape == (4, 4) and np.abs(m[3] - [0, 0, 0, 1]).max() > 1e-6:
        raise _fail(path, f"{what}: transform_matrix last row must be [0, 0, 0, 1], got {m[3].tolist()}")
    c2w = np.eye(4)
    c2w[:3, :3] = _checked_rotation(m[:3, :3], path, what)
    c2w[:3, 3] = m[:3, 3]
    c2w = c2w @ _GL_TO_CV
    return _viewmat_from_c2w(c2w[:3, :3], c2w[:3, 3])


def _ns_camera(frame, glob: dict, path: Path, index: int, finder) -> Camera:
    if not isinstance(frame, dict):
        raise _fail(path, f"frame {index}: expected an object, got {type(frame).__name__}")
    file_path = frame.get("file_path")
    if not isinstance(file_path, str) or not file_path:
        raise _fail(path, f"frame {index}: 'file_path' must be a non-empty string, got {file_path!r}")
    what = f"frame {index} ({file_path})"
    intr = {**glob, **{k: frame[k] for k in _NS_INTRINSICS if k in frame}}
    _ns_check_distortion(intr, path, what)
    image_path = _ns_image(frame, path.parent, finder)
    w, h = _ns_size(intr, image_path, path, what)
    return _make_camera(
        path,
        what,
        viewmat=_ns_viewmat(frame, path, what),
        K=_ns_K(intr, w, h, path, what),
        width=w,
        height=h,
        name=_stem(file_path),
        image_path=image_path,
    )


def load_transforms_json(path, *, images_dir: str | Path | None = None) -> list[Camera]:
    """nerfstudio / instant-ngp / NeRF-synthetic `transforms.json`.

    Each frame's `transform_matrix` (4, 4) is camera -> world in OpenGL axes (x right, y up,
    z backward); the camera's y and z axes are flipped to OpenCV. Intrinsics `fl_x, fl_y, cx, cy,
    w, h` (pixels) are global or per frame (per frame wins); the NeRF-synthetic form gives
    `camera_angle_x` (radians, full horizontal field of view): fx = fy = 0.5 w / tan(angle/2),
    principal point at the image centre, w/h read from the image when absent. Distorted
    camera models are refused (undistort first). `file_path` is relative to the json's folder
    (a missing extension is searched for); with `images_dir`, images are looked up there by name.
    """
    path = Path(path)
    data = _load_json(path)
    if not isinstance(data, dict) or not isinstance(data.get("frames"), list):
        raise _fail(path, "transforms.json must be an object with a 'frames' list")
    glob = {k: data[k] for k in _NS_INTRINSICS if k in data}
    finder = _ImageFinder(Path(images_dir)) if images_dir is not None else None
    return _sorted((_ns_camera(f, glob, path, i, finder) for i, f in enumerate(data["frames"])), path)


# -- dispatch -------------------------------------------------------------------------------


def load_cameras(path, *, images_dir: str | Path | None = None) -> list[Camera]:
    """Load cameras (sorted by name) from any supported source, converted to OpenCV world->camera.

    `path` may be:
      - a COLMAP model folder (cameras/images .bin or .txt), a scene folder with sparse/0 or
        sparse/, a sparse/ folder with 0/, or one of the model's files; PINHOLE / SIMPLE_PINHOLE cameras only;
      - a 3DGS `cameras.json` (list of cameras) or a folder holding one;
      - a nerfstudio / NeRF `transforms*.json` (object with 'frames') or a folder holding one.
    In a folder, COLMAP wins over transforms.json, which wins over cameras.json.
    `images_dir` (optional) is where the images are; otherwise `<scene>/images` for COLMAP,
    `<json dir>/images` for cameras.json, and the frames' `file_path` for transforms.json.
    `Camera.image_path` is set when the image file is found, else None.
    Raises CameraFormatError (a ValueError) naming the file and the problem.
    """
    path = Path(path)
    if not path.exists():
        raise _fail(path, "no such file or folder")
    if path.is_dir():
        return _load_folder(path, images_dir)
    if path.suffix.lower() == ".json":
        return _load_json_cameras(path, images_dir)
    if path.stem in ("cameras", "images", "points3D") and path.suffix in (".txt", ".bin"):
        return colmap_to_cameras(read_colmap_model(path.parent, points=False), images_dir=images_dir)
    raise _fail(path, "unknown camera format (expected a COLMAP model folder, cameras.json or transforms.json)")


def _load_folder(path: Path, images_dir) -> list[Camera]:
    if find_colmap_model(path) is not None:
        return colmap_to_cameras(read_colmap_model(path, points=False), images_dir=images_dir)
    for name in ("transforms.json", "cameras.json"):
        if (path / name).is_file():
            return _load_json_cameras(path / name, images_dir)
    raise _fail(
        path,
        "no cameras found in this folder (looked for a COLMAP model in ., sparse/0, sparse, 0; transforms.json; cameras.json)",
    )


def _load_json_cameras(path: Path, images_dir) -> list[Camera]:
    data = _load_json(path)
    if isinstance(data, list):
        return load_gs_cameras_json(path, images_dir=images_dir)
    if isinstance(data, dict) and "frames" in data:
        return load_transforms_json(path, images_dir=images_dir)
    raise _fail(path, "unknown JSON camera format (expected a 3DGS cameras.json list or a transforms.json with 'frames')")


def scale_cameras(cameras: Sequence[Camera], factor_or_size) -> list[Camera]:
    """Cameras at another image size.

    `factor_or_size` is a factor (e.g. 0.25: each size becomes round(size * factor), as 3DGS
    does for `-r 4`) or a (width, height) applied to every camera. Intrinsics scale per axis
    with the actual size ratio (see `Camera.scaled`).
    """
    if isinstance(factor_or_size, (tuple, list)):
        width, height = (int(v) for v in factor_or_size)
        return [c.scaled(width, height) for c in cameras]
    factor = float(factor_or_size)
    if not factor > 0:
        raise ValueError(f"scale_cameras: factor must be positive, got {factor_or_size!r}")
    return [c.scaled(max(1, round(c.width * factor)), max(1, round(c.height * factor))) for c in cameras]
