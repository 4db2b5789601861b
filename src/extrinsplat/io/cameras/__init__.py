"""Cameras: pinhole views in OpenCV axes, and readers for COLMAP, cameras.json and transforms.json.

  load_cameras(path, *, images_dir=None) -> list[Camera]   any supported source, sorted by name
  read_colmap_model(path, *, points=True) -> ColmapModel   raw COLMAP model (text or binary)
  load_gs_cameras_json / load_transforms_json / colmap_to_cameras   the individual readers
  save_gs_cameras_json(path, cameras)                      write a 3DGS cameras.json
  scale_cameras(cameras, factor_or_size) -> list[Camera]
Malformed input raises CameraFormatError (a ValueError) naming the file and the problem.

Modules: camera (Camera and its limits), colmap, inria (3DGS cameras.json), nerfstudio
(transforms.json); this package dispatches between the formats.

Conventions (see docs/concepts.md):
  viewmat (4, 4) float64  world -> camera, OpenCV axes (x right, y down, z forward)
  K       (3, 3) float64  intrinsics in pixels; pixel (row i, col j) is centred at u = j + 0.5, v = i + 0.5
  width, height  int      image size in pixels
  name    str             image file stem
"""

from __future__ import annotations

from pathlib import Path

from extrinsplat.io.cameras._common import fail, load_json
from extrinsplat.io.cameras.camera import (
    IMAGE_SUFFIXES,
    MAX_IMAGE_SIDE,
    MAX_PIXELS,
    Camera,
    CameraFormatError,
    scale_cameras,
)
from extrinsplat.io.cameras.colmap import (
    COLMAP_MODELS,
    ColmapCamera,
    ColmapImage,
    ColmapModel,
    ColmapPoints,
    colmap_to_cameras,
    find_colmap_model,
    read_colmap_model,
)
from extrinsplat.io.cameras.inria import load_gs_cameras_json, save_gs_cameras_json
from extrinsplat.io.cameras.nerfstudio import load_transforms_json

__all__ = [
    "COLMAP_MODELS",
    "IMAGE_SUFFIXES",
    "MAX_IMAGE_SIDE",
    "MAX_PIXELS",
    "Camera",
    "CameraFormatError",
    "ColmapCamera",
    "ColmapImage",
    "ColmapModel",
    "ColmapPoints",
    "colmap_to_cameras",
    "find_colmap_model",
    "load_cameras",
    "load_gs_cameras_json",
    "load_transforms_json",
    "read_colmap_model",
    "save_gs_cameras_json",
    "scale_cameras",
]


def load_cameras(path, *, images_dir: str | Path | None = None) -> list[Camera]:
    """Load cameras from any supported source, converted to OpenCV world -> camera.

    In a folder, COLMAP wins over transforms.json, which wins over cameras.json.

    Parameters
    ----------
    path : str or PathLike
        One of

        - a COLMAP model folder (cameras/images .bin or .txt), a scene folder with sparse/0 or
          sparse/, a sparse/ folder with 0/, or one of the model's files (PINHOLE and
          SIMPLE_PINHOLE cameras only);
        - a 3DGS cameras.json (a list of cameras) or a folder holding one;
        - a nerfstudio / NeRF transforms*.json (an object with ``frames``) or a folder holding one.
    images_dir : str or PathLike, optional
        Where the images are. By default ``<scene>/images`` for COLMAP, ``<json dir>/images``
        for cameras.json, and the frames' ``file_path`` for transforms.json.

    Returns
    -------
    list of Camera
        Sorted by name; `Camera.image_path` is set when the image file is found, else None.

    Raises
    ------
    CameraFormatError
        A ValueError naming the file and the problem: no such path, an unknown format, no
        cameras in a folder, or the chosen reader's errors (see `read_colmap_model`,
        `colmap_to_cameras`, `load_gs_cameras_json`, `load_transforms_json`).
    """
    path = Path(path)
    if not path.exists():
        raise fail(path, "no such file or folder")
    if path.is_dir():
        return _load_folder(path, images_dir)
    if path.suffix.lower() == ".json":
        return _load_json_cameras(path, images_dir)
    if path.stem in ("cameras", "images", "points3D") and path.suffix in (".txt", ".bin"):
        return colmap_to_cameras(read_colmap_model(path.parent, points=False), images_dir=images_dir)
    raise fail(path, "unknown camera format (expected a COLMAP model folder, cameras.json or transforms.json)")


def _load_folder(path: Path, images_dir) -> list[Camera]:
    """The cameras of a folder: its COLMAP model, else transforms.json, else cameras.json."""
    if find_colmap_model(path) is not None:
        return colmap_to_cameras(read_colmap_model(path, points=False), images_dir=images_dir)
    for name in ("transforms.json", "cameras.json"):
        if (path / name).is_file():
            return _load_json_cameras(path / name, images_dir)
    raise fail(
        path,
        "no cameras found in this folder "
        "(looked for a COLMAP model in ., sparse/0, sparse, 0; transforms.json; cameras.json)",
    )


def _load_json_cameras(path: Path, images_dir) -> list[Camera]:
    """A json camera file, by its shape: a list is a 3DGS cameras.json, 'frames' a transforms.json."""
    data = load_json(path)
    if isinstance(data, list):
        return load_gs_cameras_json(path, images_dir=images_dir)
    if isinstance(data, dict) and "frames" in data:
        return load_transforms_json(path, images_dir=images_dir)
    raise fail(
        path, "unknown JSON camera format (expected a 3DGS cameras.json list or a transforms.json with 'frames')"
    )
