"""nerfstudio / instant-ngp / NeRF-synthetic transforms.json.

Each frame's `transform_matrix` is camera -> world in OpenGL axes (x right, y up, z backward);
flipping the camera's y and z axes gives the OpenCV axes of `Camera`. Intrinsics are global or
per frame (per frame wins).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from extrinsplat.io.cameras._common import (
    UNDISTORT_HINT,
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

_GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])  # flips the camera's y and z axes
_NS_PINHOLE_MODELS = ("OPENCV", "PINHOLE", "SIMPLE_PINHOLE")
_NS_DISTORTION = ("k1", "k2", "k3", "k4", "k5", "k6", "p1", "p2")
_NS_INTRINSICS = (
    "fl_x",
    "fl_y",
    "cx",
    "cy",
    "w",
    "h",
    "camera_model",
    "camera_angle_x",
    "camera_angle_y",
) + _NS_DISTORTION


def _ns_image(frame: dict, base: Path, finder: ImageFinder | None) -> str | None:
    """Path of a frame's image: in images_dir by name when given, else relative to the json."""
    file_path = str(frame.get("file_path", ""))
    if finder is not None:
        return finder.find(Path(file_path).name)
    return ImageFinder(base).find(file_path) if file_path else None


def _ns_check_distortion(intr: dict, path, what: str) -> None:
    """CameraFormatError for a camera model that is not a pinhole, or non-zero distortion."""
    model = intr.get("camera_model")
    if model is not None and model not in _NS_PINHOLE_MODELS:
        raise fail(path, f"{what}: camera_model {model!r} is not a pinhole camera; {UNDISTORT_HINT}")
    nonzero = {k: intr[k] for k in _NS_DISTORTION if k in intr and intr[k] not in (0, 0.0, None)}
    if nonzero:
        raise fail(path, f"{what}: camera_model {model or 'OPENCV'} with distortion {nonzero}; {UNDISTORT_HINT}")


def _ns_size(intr: dict, image_path: str | None, path, what: str) -> tuple[int, int]:
    """(w, h) from the intrinsics, else from the image file header."""
    if "w" in intr and "h" in intr:
        w, h = number(intr, "w", path, what), number(intr, "h", path, what)
        if w != int(w) or h != int(h):
            raise fail(path, f"{what}: 'w' and 'h' must be integers, got {w}x{h}")
        return int(w), int(h)
    if image_path is None:
        raise fail(
            path, f"{what}: image size unknown: give 'w' and 'h', or make the image file available next to the json"
        )
    try:
        from PIL import Image

        with Image.open(image_path) as im:
            return im.size
    except OSError as e:
        raise fail(path, f"{what}: image size unknown and {image_path} cannot be read ({e})") from e


def _angle(intr: dict, key: str, path, what: str) -> float:
    """A full field-of-view angle in radians, in (0.001, pi - 0.001): outside, no pinhole focal length."""
    angle = number(intr, key, path, what)
    if not 1e-3 < angle < math.pi - 1e-3:
        raise fail(path, f"{what}: {key!r} must be a field of view in radians between 0 and pi, got {angle}")
    return angle


def _ns_K(intr: dict, w: int, h: int, path, what: str) -> np.ndarray:
    """(3, 3) intrinsics from fl_x/fl_y/cx/cy or camera_angle_x/_y (radians, full angle)."""
    if "fl_x" in intr:
        fx = number(intr, "fl_x", path, what)
    elif "camera_angle_x" in intr:
        fx = 0.5 * w / math.tan(0.5 * _angle(intr, "camera_angle_x", path, what))
    else:
        raise fail(path, f"{what}: no focal length (need 'fl_x' or 'camera_angle_x')")
    if "fl_y" in intr:
        fy = number(intr, "fl_y", path, what)
    elif "camera_angle_y" in intr:
        fy = 0.5 * h / math.tan(0.5 * _angle(intr, "camera_angle_y", path, what))
    else:
        fy = fx
    cx = number(intr, "cx", path, what) if "cx" in intr else w / 2
    cy = number(intr, "cy", path, what) if "cy" in intr else h / 2
    return intrinsics(fx, fy, cx, cy)


def _ns_viewmat(frame: dict, path, what: str) -> np.ndarray:
    """(4, 4) world -> camera (OpenCV) from a camera -> world OpenGL `transform_matrix` (4x4 or 3x4)."""
    m = matrix(frame.get("transform_matrix"), ((4, 4), (3, 4)), path, f"{what} transform_matrix")
    if m.shape == (4, 4) and np.abs(m[3] - [0, 0, 0, 1]).max() > 1e-6:
        raise fail(path, f"{what}: transform_matrix last row must be [0, 0, 0, 1], got {m[3].tolist()}")
    c2w = np.eye(4)
    c2w[:3, :3] = checked_rotation(m[:3, :3], path, what)
    c2w[:3, 3] = m[:3, 3]
    c2w = c2w @ _GL_TO_CV
    return viewmat_from_c2w(c2w[:3, :3], c2w[:3, 3])


def _ns_camera(frame, glob: dict, path: Path, index: int, finder) -> Camera:
    """One frame -> Camera, its own intrinsics overriding the global ones in `glob`."""
    if not isinstance(frame, dict):
        raise fail(path, f"frame {index}: expected an object, got {type(frame).__name__}")
    file_path = frame.get("file_path")
    if not isinstance(file_path, str) or not file_path:
        raise fail(path, f"frame {index}: 'file_path' must be a non-empty string, got {file_path!r}")
    what = f"frame {index} ({file_path})"
    intr = {**glob, **{k: frame[k] for k in _NS_INTRINSICS if k in frame}}
    _ns_check_distortion(intr, path, what)
    image_path = _ns_image(frame, path.parent, finder)
    w, h = _ns_size(intr, image_path, path, what)
    return make_camera(
        path,
        what,
        viewmat=_ns_viewmat(frame, path, what),
        K=_ns_K(intr, w, h, path, what),
        width=w,
        height=h,
        name=stem(file_path),
        image_path=image_path,
    )


def load_transforms_json(path, *, images_dir: str | Path | None = None) -> list[Camera]:
    """Read a nerfstudio / instant-ngp / NeRF-synthetic transforms.json.

    Intrinsics ``fl_x, fl_y, cx, cy, w, h`` are in pixels. The NeRF-synthetic form gives
    ``camera_angle_x`` instead (radians, the full horizontal field of view): fx = fy =
    0.5 w / tan(angle / 2), principal point at the image centre, w and h read from the image
    file when absent. Distorted camera models are refused (undistort first).

    Parameters
    ----------
    path : str or PathLike
        The json file: an object with a ``frames`` list; each frame has ``file_path`` and a
        (4, 4) or (3, 4) camera -> world ``transform_matrix`` (OpenGL axes, world units).
    images_dir : str or PathLike, optional
        Where the images are looked up by file name. By default each `file_path` is taken
        relative to the json's folder (a missing extension is searched for).

    Returns
    -------
    list of Camera
        Sorted by name (the stem of `file_path`); `image_path` set when the image is found.

    Raises
    ------
    CameraFormatError
        The file cannot be read, is not valid JSON or has no ``frames`` list, a frame lacks a
        field or has a non-finite or mis-shaped one, a rotation is not orthonormal with det +1
        (within 1e-4), the camera model is distorted, the size is unknown or not whole, no
        focal length is given, or there are no frames.
    """
    path = Path(path)
    data = load_json(path)
    if not isinstance(data, dict) or not isinstance(data.get("frames"), list):
        raise fail(path, "transforms.json must be an object with a 'frames' list")
    glob = {k: data[k] for k in _NS_INTRINSICS if k in data}
    finder = ImageFinder(Path(images_dir)) if images_dir is not None else None
    return sorted_cameras((_ns_camera(f, glob, path, i, finder) for i, f in enumerate(data["frames"])), path)
