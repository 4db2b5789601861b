"""The 3DGS (INRIA) cameras.json: the camera file the original 3D Gaussian Splatting trainer writes.

Each entry holds ``id, img_name, width, height, position, rotation, fx, fy`` (and optionally
``cx, cy``): `rotation` (3, 3) is camera -> world (columns = camera axes in world) and
`position` (3,) the camera centre, both in OpenCV axes.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from extrinsplat.io.cameras._common import (
    ImageFinder,
    checked_rotation,
    fail,
    intrinsics,
    load_json,
    make_camera,
    matrix,
    number,
    sorted_cameras,
    stem,
    viewmat_from_c2w,
)
from extrinsplat.io.cameras.camera import Camera
from extrinsplat.io.files import write_atomically


def _gs_camera(entry, path: Path, index: int, finder: ImageFinder) -> Camera:
    """One 3DGS cameras.json entry -> Camera (rotation camera->world, position = centre)."""
    if not isinstance(entry, dict):
        raise fail(path, f"entry {index}: expected an object, got {type(entry).__name__}")
    name = entry.get("img_name")
    if not isinstance(name, str) or not name:
        raise fail(path, f"entry {index}: 'img_name' must be a non-empty string, got {name!r}")
    what = f"entry {index} ({name})"
    w, h = (number(entry, k, path, what) for k in ("width", "height"))
    R_cw = checked_rotation(matrix(entry.get("rotation"), ((3, 3),), path, f"{what} rotation"), path, what)
    center = matrix(entry.get("position"), ((3,),), path, f"{what} position")
    fx, fy = number(entry, "fx", path, what), number(entry, "fy", path, what)
    cx = number(entry, "cx", path, what) if "cx" in entry else w / 2
    cy = number(entry, "cy", path, what) if "cy" in entry else h / 2
    if w != int(w) or h != int(h):
        raise fail(path, f"{what}: width and height must be integers, got {w}x{h}")
    return make_camera(
        path,
        what,
        viewmat=viewmat_from_c2w(R_cw, center),
        K=intrinsics(fx, fy, cx, cy),
        width=int(w),
        height=int(h),
        name=stem(name),
        image_path=finder.find(name),
    )


def load_gs_cameras_json(path, *, images_dir: str | Path | None = None) -> list[Camera]:
    """Read a 3DGS cameras.json.

    The principal point is the image centre (width / 2, height / 2) unless an entry gives
    `cx` / `cy` (pixels).

    Parameters
    ----------
    path : str or PathLike
        The cameras.json file: a JSON list of camera objects.
    images_dir : str or PathLike, optional
        Where the images are looked up by `img_name`; by default ``<json dir>/images``.

    Returns
    -------
    list of Camera
        Sorted by name (the stem of `img_name`); `image_path` set when the image is found.

    Raises
    ------
    CameraFormatError
        The file cannot be read, is not valid JSON or not a list, an entry lacks a field or has
        a non-finite or mis-shaped one, a rotation is not orthonormal with det +1 (within
        1e-4), a size is not whole or out of range, or the list is empty.
    """
    path = Path(path)
    data = load_json(path)
    if not isinstance(data, list):
        raise fail(path, f"3DGS cameras.json must be a list of cameras, got {type(data).__name__}")
    finder = ImageFinder(Path(images_dir) if images_dir is not None else path.parent / "images")
    return sorted_cameras((_gs_camera(entry, path, i, finder) for i, entry in enumerate(data)), path)


def save_gs_cameras_json(path, cameras: Sequence[Camera], overwrite: bool = False) -> Path:
    """Write cameras as a 3DGS cameras.json that `load_gs_cameras_json` reads back.

    Per camera: id, img_name (the name, or ``view_<i>`` when it has none), width, height,
    position (the centre), rotation (camera -> world), fx, fy, and cx / cy when the principal
    point is not the image centre. The file is written beside `path` and moved into place.

    Parameters
    ----------
    path : str or PathLike
        The file to write.
    cameras : sequence of Camera
        The cameras, written in this order.
    overwrite : bool, optional
        Replace an existing file.

    Returns
    -------
    Path
        `path`.

    Raises
    ------
    FileExistsError
        `path` exists and `overwrite` is False.
    IsADirectoryError, FileNotFoundError, PermissionError
        `path` is a folder, its folder does not exist, or it cannot be written there.
    """
    entries = []
    for i, cam in enumerate(cameras):
        entry = {
            "id": i,
            "img_name": cam.name or f"view_{i:04d}",
            "width": cam.width,
            "height": cam.height,
            "position": cam.center.tolist(),
            "rotation": cam.R.T.tolist(),
            "fy": cam.fy,
            "fx": cam.fx,
        }
        if abs(cam.cx - cam.width / 2) > 1e-9 or abs(cam.cy - cam.height / 2) > 1e-9:
            entry.update(cx=cam.cx, cy=cam.cy)
        entries.append(entry)
    data = json.dumps(entries).encode("utf-8")
    return write_atomically(path, lambda f: f.write(data), overwrite)
