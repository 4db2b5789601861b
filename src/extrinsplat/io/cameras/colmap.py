"""COLMAP sparse models, text and binary: the raw model and its cameras as `Camera`s.

  read_colmap_model(path, *, points=True) -> ColmapModel   a model folder or a scene folder
  colmap_to_cameras(model, *, images_dir=None) -> list[Camera]   PINHOLE / SIMPLE_PINHOLE only
  read_colmap_{cameras,images,points}_{text,binary}(path)   the single files

COLMAP stores world -> camera poses (quaternion w, x, y, z and translation) in OpenCV axes, the
convention of `Camera`, so poses are taken as they are. Malformed input raises
CameraFormatError naming the file and the problem.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from extrinsplat.io.cameras._common import (
    UNDISTORT_HINT,
    ImageFinder,
    fail,
    intrinsics,
    make_camera,
    quat_to_rotmat,
    read_bytes,
    read_text,
    sorted_cameras,
    stem,
    viewmat,
)
from extrinsplat.io.cameras.camera import MAX_IMAGE_SIDE, Camera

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
    """One COLMAP camera (intrinsics), as COLMAP stores it.

    Parameters
    ----------
    camera_id : int
        COLMAP's camera id.
    model : str
        COLMAP camera model name, one of the names of `COLMAP_MODELS` (e.g. ``"PINHOLE"``).
    width, height : int
        Image size in pixels.
    params : ndarray, shape (n_params,), float64
        The model's parameters in COLMAP's order (focal lengths and principal point in pixels,
        then distortion coefficients), n_params as `COLMAP_MODELS` gives for `model`.
    """

    camera_id: int
    model: str
    width: int
    height: int
    params: np.ndarray


@dataclass(frozen=True, eq=False)
class ColmapImage:
    """One registered COLMAP image: world -> camera pose and its 2D observations.

    Parameters
    ----------
    image_id : int
        COLMAP's image id.
    qvec : ndarray, shape (4,), float64
        World -> camera rotation as a quaternion w, x, y, z (unit length up to file rounding).
    tvec : ndarray, shape (3,), float64
        World -> camera translation, world units.
    camera_id : int
        Id of the `ColmapCamera` that took the image.
    name : str
        File name relative to the images folder, as COLMAP stores it.
    xys : ndarray, shape (M, 2), float64
        Keypoints in pixels (pixel centres at +0.5).
    point3D_ids : ndarray, shape (M,), int64
        The 3D point of each keypoint, -1 where it has none.
    """

    image_id: int
    qvec: np.ndarray
    tvec: np.ndarray
    camera_id: int
    name: str
    xys: np.ndarray
    point3D_ids: np.ndarray


@dataclass(frozen=True, eq=False)
class ColmapPoints:
    """COLMAP SfM points (their tracks are not kept).

    Parameters
    ----------
    ids : ndarray, shape (P,), int64
        COLMAP's point ids.
    xyz : ndarray, shape (P, 3), float64
        Positions, world units.
    rgb : ndarray, shape (P, 3), uint8
        Colours.
    error : ndarray, shape (P,), float64
        Mean reprojection error in pixels.
    """

    ids: np.ndarray
    xyz: np.ndarray
    rgb: np.ndarray
    error: np.ndarray


@dataclass(frozen=True, eq=False)
class ColmapModel:
    """A COLMAP sparse model as read from a folder (text or binary).

    Parameters
    ----------
    path : Path
        The model folder (holding cameras.* and images.*).
    cameras : dict of int to ColmapCamera
        By camera id.
    images : dict of int to ColmapImage
        By image id.
    points : ColmapPoints or None, optional
        The SfM points, None when they were not read.
    """

    path: Path
    cameras: dict[int, ColmapCamera]
    images: dict[int, ColmapImage]
    points: ColmapPoints | None = None


# -- COLMAP text --------------------------------------------------------------------------


def _text_records(path: Path) -> Iterator[tuple[int, list[str]]]:
    """(line number, tokens) of every non-empty, non-comment line."""
    for lineno, line in enumerate(read_text(path).splitlines(), 1):
        line = line.strip()
        if line and not line.startswith("#"):
            yield lineno, line.split()


def _parse_colmap_camera(path, where: str, cid, model: str, width, height, params) -> ColmapCamera:
    """Validate one camera record (shared by the text and binary readers)."""
    if model not in _MODEL_PARAMS:
        raise fail(path, f"{where}: camera {cid}: unknown camera model {model!r} (known: {', '.join(_MODEL_PARAMS)})")
    params = np.asarray(params, dtype=np.float64)
    if params.size != _MODEL_PARAMS[model]:
        raise fail(
            path, f"{where}: camera {cid}: model {model} takes {_MODEL_PARAMS[model]} parameters, got {params.size}"
        )
    if not np.isfinite(params).all():
        raise fail(path, f"{where}: camera {cid}: parameters are not finite: {params.tolist()}")
    if not (0 < width <= MAX_IMAGE_SIDE and 0 < height <= MAX_IMAGE_SIDE):
        raise fail(
            path, f"{where}: camera {cid}: image size must be in 1..{MAX_IMAGE_SIDE} pixels, got {width}x{height}"
        )
    return ColmapCamera(int(cid), model, int(width), int(height), params)


def read_colmap_cameras_text(path) -> dict[int, ColmapCamera]:
    """Read a COLMAP cameras.txt: ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS...`` per line.

    Parameters
    ----------
    path : str or PathLike
        The cameras.txt file.

    Returns
    -------
    dict of int to ColmapCamera
        By camera id.

    Raises
    ------
    CameraFormatError
        The file cannot be read, a line is malformed, an id repeats, the model is unknown or
        has the wrong number of parameters, a parameter is not finite, or a size is out of range.
    """
    path = Path(path)
    cameras: dict[int, ColmapCamera] = {}
    for lineno, tok in _text_records(path):
        where = f"line {lineno}"
        try:
            cid, model, width, height = int(tok[0]), tok[1], int(tok[2]), int(tok[3])
            params = [float(x) for x in tok[4:]]
        except (IndexError, ValueError) as e:
            raise fail(
                path, f"{where}: expected 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS...', got {' '.join(tok)!r}"
            ) from e
        if cid in cameras:
            raise fail(path, f"{where}: duplicate camera id {cid}")
        cameras[cid] = _parse_colmap_camera(path, where, cid, model, width, height, params)
    return cameras


def _image_line_pairs(path: Path) -> Iterator[tuple[int, str, str]]:
    """(line number, header line, POINTS2D line) per image; the POINTS2D line may be empty."""
    lines = read_text(path).splitlines()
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
        raise fail(path, f"{where}: POINTS2D must be triples 'X Y POINT3D_ID', got {len(tok)} values")
    try:
        xs = np.array([float(v) for v in tok[0::3]], dtype=np.float64)
        ys = np.array([float(v) for v in tok[1::3]], dtype=np.float64)
        ids = np.array([int(v) for v in tok[2::3]], dtype=np.int64)
    except ValueError as e:
        raise fail(path, f"{where}: bad POINTS2D value ({e})") from e
    return np.stack([xs, ys], axis=1).reshape(-1, 2), ids


def read_colmap_images_text(path) -> dict[int, ColmapImage]:
    """Read a COLMAP images.txt: per image ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME``, then a POINTS2D line.

    Parameters
    ----------
    path : str or PathLike
        The images.txt file.

    Returns
    -------
    dict of int to ColmapImage
        By image id.

    Raises
    ------
    CameraFormatError
        The file cannot be read, a header or POINTS2D line is malformed, or an id repeats.
    """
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
            raise fail(path, f"{where}: expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME', got {header!r}") from e
        if iid in images:
            raise fail(path, f"{where}: duplicate image id {iid}")
        xys, ids = _parse_points2d(path, f"line {lineno + 1}", points)
        images[iid] = ColmapImage(iid, qt[:4], qt[4:], cid, name, xys, ids)
    return images


def read_colmap_points_text(path) -> ColmapPoints:
    """Read a COLMAP points3D.txt: ``POINT3D_ID X Y Z R G B ERROR TRACK[]`` per line.

    Parameters
    ----------
    path : str or PathLike
        The points3D.txt file.

    Returns
    -------
    ColmapPoints
        Tracks are read and dropped.

    Raises
    ------
    CameraFormatError
        The file cannot be read, a line is malformed, a colour is outside 0..255, or a position
        is not finite.
    """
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
            raise fail(
                path, f"line {lineno}: expected 'POINT3D_ID X Y Z R G B ERROR (IMAGE_ID POINT2D_IDX)...' ({e})"
            ) from e
    return _make_points(path, ids, xyz, rgb, err)


def _make_points(path, ids, xyz, rgb, err) -> ColmapPoints:
    """ColmapPoints from per-point lists, with colours and positions checked."""
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    rgb = np.asarray(rgb, dtype=np.int64).reshape(-1, 3)
    if ((rgb < 0) | (rgb > 255)).any():
        raise fail(path, "point colours must be in 0..255")
    if not np.isfinite(xyz).all():
        raise fail(path, "point coordinates are not finite")
    return ColmapPoints(np.asarray(ids, dtype=np.int64), xyz, rgb.astype(np.uint8), np.asarray(err, dtype=np.float64))


# -- COLMAP binary ------------------------------------------------------------------------


class _BinaryReader:
    """Little-endian reader over a file's bytes that reports truncation with the file name."""

    def __init__(self, path: Path):
        self.path = path
        self.data = read_bytes(path)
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
            raise fail(self.path, f"truncated file: no end to {what} starting at byte {self.offset}")
        raw = self.data[self.offset : end]
        self.offset = end + 1
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as e:
            raise fail(self.path, f"{what} at byte {self.offset} is not UTF-8") from e

    def finish(self) -> None:
        if self.offset != len(self.data):
            raise fail(self.path, f"{len(self.data) - self.offset} unexpected bytes after the last record")

    def _need(self, size: int, what: str) -> None:
        if size < 0 or self.offset + size > len(self.data):
            raise fail(
                self.path,
                f"truncated file: {what} needs {size} bytes at byte {self.offset}, "
                f"only {len(self.data) - self.offset} left (file is {len(self.data)} bytes)",
            )


def read_colmap_cameras_binary(path) -> dict[int, ColmapCamera]:
    """Read a COLMAP cameras.bin.

    Layout (little-endian): uint64 count, then per camera int32 id, int32 model id, uint64
    width, uint64 height, float64 params (as many as the model takes).

    Parameters
    ----------
    path : str or PathLike
        The cameras.bin file.

    Returns
    -------
    dict of int to ColmapCamera
        By camera id.

    Raises
    ------
    CameraFormatError
        The file cannot be read, is truncated or longer than its records, an id repeats, or a
        camera fails the checks of `read_colmap_cameras_text`.
    """
    r = _BinaryReader(Path(path))
    cameras: dict[int, ColmapCamera] = {}
    (count,) = r.unpack("<Q", "the camera count")
    for k in range(count):
        cid, model_id, width, height = r.unpack("<iiQQ", f"camera record {k}")
        if model_id not in COLMAP_MODELS:
            raise fail(r.path, f"camera {cid}: unknown camera model id {model_id}")
        model, n = COLMAP_MODELS[model_id]
        params = r.array("<f8", n, f"camera {cid} parameters")
        if cid in cameras:
            raise fail(r.path, f"duplicate camera id {cid}")
        cameras[cid] = _parse_colmap_camera(r.path, f"record {k}", cid, model, width, height, params)
    r.finish()
    return cameras


_POINT2D = np.dtype([("x", "<f8"), ("y", "<f8"), ("id", "<i8")])


def read_colmap_images_binary(path) -> dict[int, ColmapImage]:
    """Read a COLMAP images.bin.

    Layout (little-endian): uint64 count, then per image int32 id, 4 + 3 float64 (q, t), int32
    camera id, NUL-terminated UTF-8 name, uint64 M, M x (float64 x, float64 y, int64 point3D id).

    Parameters
    ----------
    path : str or PathLike
        The images.bin file.

    Returns
    -------
    dict of int to ColmapImage
        By image id.

    Raises
    ------
    CameraFormatError
        The file cannot be read, is truncated or longer than its records, a name is not UTF-8,
        or an id repeats.
    """
    r = _BinaryReader(Path(path))
    images: dict[int, ColmapImage] = {}
    (count,) = r.unpack("<Q", "the image count")
    for k in range(count):
        iid, *qt, cid = r.unpack("<i7di", f"image record {k}")
        name = r.cstring(f"the name of image {iid}")
        (m,) = r.unpack("<Q", f"the keypoint count of image {iid}")
        pts = r.array(_POINT2D, m, f"the {m} keypoints of image {iid}")
        if iid in images:
            raise fail(r.path, f"duplicate image id {iid}")
        xys = np.stack([pts["x"], pts["y"]], axis=1).reshape(-1, 2)
        images[iid] = ColmapImage(iid, np.array(qt[:4]), np.array(qt[4:]), cid, name, xys, pts["id"].astype(np.int64))
    r.finish()
    return images


def read_colmap_points_binary(path) -> ColmapPoints:
    """Read a COLMAP points3D.bin.

    Layout (little-endian): uint64 count, then per point uint64 id, 3 float64 position, 3 uint8
    colour, float64 error, uint64 track length L, L x (int32 image id, int32 point2D index).

    Parameters
    ----------
    path : str or PathLike
        The points3D.bin file.

    Returns
    -------
    ColmapPoints
        Tracks are read and dropped.

    Raises
    ------
    CameraFormatError
        The file cannot be read, is truncated or longer than its records, or a position is not
        finite.
    """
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
    """Find the COLMAP model folder at `path`.

    Parameters
    ----------
    path : str or PathLike
        A model folder or a scene folder.

    Returns
    -------
    Path or None
        The first of `path`, `path/sparse/0`, `path/sparse` and `path/0` that holds cameras and
        images files (.bin or .txt); None when none does.
    """
    path = Path(path)
    for folder in (path, path / "sparse" / "0", path / "sparse", path / "0"):
        if _model_file(folder, "cameras") and _model_file(folder, "images"):
            return folder
    return None


def _model_file(folder: Path, name: str) -> Path | None:
    """folder/<name>.bin, else folder/<name>.txt, else None."""
    for suffix in (".bin", ".txt"):
        if (folder / (name + suffix)).is_file():
            return folder / (name + suffix)
    return None


def read_colmap_model(path, *, points: bool = True) -> ColmapModel:
    """Read a COLMAP sparse model (text or binary, per file; .bin wins when both exist).

    Parameters
    ----------
    path : str or PathLike
        The model folder, or a scene folder holding sparse/0, sparse/ or 0/ (see
        `find_colmap_model`).
    points : bool, optional
        Read points3D too. False skips it: it is the largest file and cameras do not need it.

    Returns
    -------
    ColmapModel
        Its `points` is None with ``points=False`` or when the model has no points3D file.

    Raises
    ------
    CameraFormatError
        No model is found, or one of its files fails its reader's checks.
    """
    folder = find_colmap_model(path)
    if folder is None:
        raise fail(
            path, "no COLMAP model here (looked for cameras.{bin,txt} and images.{bin,txt} in ., sparse/0, sparse, 0)"
        )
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
        return intrinsics(p[0], p[0], p[1], p[2])
    if cam.model == "PINHOLE" or (cam.model in ("OPENCV", "FULL_OPENCV") and not p[distortion].any()):
        return intrinsics(p[0], p[1], p[2], p[3])
    raise fail(
        cam_file,
        f"camera {cam.camera_id} uses the {cam.model} model with distortion "
        f"(params {p.tolist()}); only PINHOLE and SIMPLE_PINHOLE are supported: {UNDISTORT_HINT}",
    )


def _scene_images_dir(model_dir: Path) -> Path:
    """scene/images for a model at scene/sparse/N, scene/sparse or scene."""
    if model_dir.parent.name == "sparse":
        return model_dir.parent.parent / "images"
    if model_dir.name == "sparse":
        return model_dir.parent / "images"
    return model_dir / "images"


def colmap_to_cameras(model: ColmapModel, *, images_dir: str | Path | None = None) -> list[Camera]:
    """The cameras of a COLMAP model, one per registered image.

    Parameters
    ----------
    model : ColmapModel
        As `read_colmap_model` returns it.
    images_dir : str or PathLike, optional
        Where the images are; by default the scene's images/ folder (the model folder's
        ``scene/sparse/N``, ``scene/sparse`` or ``scene`` gives ``scene/images``).

    Returns
    -------
    list of Camera
        Sorted by name (the image file stem): viewmat from the image's (q, t), K from its
        camera; `image_path` set when the image file is found.

    Raises
    ------
    CameraFormatError
        An image refers to an undefined camera, a pose is not finite or its quaternion is not
        unit length (within 1e-3), a camera has distortion (only PINHOLE, SIMPLE_PINHOLE, and
        the radial/OpenCV models with all distortion zero are accepted: undistort first), or
        the model has no images.
    """
    cam_file = _model_file(model.path, "cameras") or model.path
    img_file = _model_file(model.path, "images") or model.path
    finder = ImageFinder(Path(images_dir) if images_dir is not None else _scene_images_dir(model.path))
    out = []
    for image in model.images.values():
        what = f"image {image.image_id} ({image.name})"
        if image.camera_id not in model.cameras:
            raise fail(img_file, f"{what} refers to camera {image.camera_id}, which {cam_file.name} does not define")
        cam = model.cameras[image.camera_id]
        out.append(
            make_camera(
                img_file,
                what,
                viewmat=viewmat(_colmap_rotation(image, img_file, what), image.tvec),
                K=_colmap_K(cam, cam_file),
                width=cam.width,
                height=cam.height,
                name=stem(image.name),
                image_path=finder.find(image.name),
            )
        )
    return sorted_cameras(out, img_file)


def _colmap_rotation(image: ColmapImage, path, what: str) -> np.ndarray:
    """(3, 3) world -> camera rotation from a (nearly) unit quaternion."""
    q = np.asarray(image.qvec, dtype=np.float64)
    norm = float(np.linalg.norm(q))
    if not np.isfinite(q).all() or not np.isfinite(image.tvec).all() or abs(norm - 1.0) > 1e-3:
        raise fail(path, f"{what}: pose must be finite with a unit quaternion, got q={q.tolist()} t={list(image.tvec)}")
    return quat_to_rotmat(q / norm)
