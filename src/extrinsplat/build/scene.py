"""Trained scenes: a scene folder's PLY, cameras and photos, and a scene saved into a build folder.

A scene made in memory is written into its build folder (save_scene_files) so that it can be
reopened like one loaded from a folder.

    scene = load_scene("output/garden")     # an INRIA output, a COLMAP or a nerfstudio folder
    scene = reopen_scene("garden_index")    # the scene a build folder was made from (scene.json)
"""

from __future__ import annotations

import ast
import hashlib
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from extrinsplat.build.errors import PipelineError
from extrinsplat.build.manifest import file_stat, hash_json, read_json_object
from extrinsplat.io.cameras import Camera, find_colmap_model, load_cameras, save_gs_cameras_json, scale_cameras
from extrinsplat.io.files import read_bounded, to_uint8
from extrinsplat.io.gaussians import Gaussians
from extrinsplat.io.ply import load_ply, save_ply

# point files of structure from motion that sit beside a trained PLY and are not the scene
SFM_PLY_NAMES = {"points3D.ply", "input.ply", "sparse_pc.ply", "input_sfm_points.ply", "fused.ply"}

IN_FOLDER_SCENE = dict(path="scene", iteration=None, ply=None, images=None, scale=None)
"""The scene.json of a scene written into its build folder by `save_scene_files` (OUT/scene/);
its path is relative to the build folder, so the folder can be moved."""


def _hash_gaussians(h, g: Gaussians):
    """Update `h` with the Gaussians' arrays as little-endian float32 bytes; return `h`."""
    for a in (g.means, g.quats, g.scales, g.opacities, g.sh):
        h.update(np.ascontiguousarray(a, "<f4").tobytes())
    return h


@dataclass(eq=False)
class Scene:
    """A trained scene: its Gaussians, its cameras and a way to get each camera's photo.

    Parameters
    ----------
    gaussians : Gaussians
        The Gaussians (N).
    cameras : list of Camera
        The cameras (V), sorted by name as load_cameras gives them.
    kind : str
        "inria", "colmap", "nerfstudio" or "memory".
    images : callable or None
        ``images(v)`` -> (H, W, 3) uint8 photo of camera v; None: the file at
        ``cameras[v].image_path``.
    source : dict
        How the scene was loaded (the keywords of load_scene), so that a build folder can reopen
        it; empty for a scene made in memory.
    image_fingerprint : str
        For in-memory images: a string that changes when they change.
    """

    gaussians: Gaussians
    cameras: list
    kind: str = "memory"
    images: Callable[[int], np.ndarray] | None = None
    source: dict = field(default_factory=dict)
    image_fingerprint: str = ""

    def image(self, v: int) -> np.ndarray:
        """The photo of camera `v` at the camera's size.

        Parameters
        ----------
        v : int
            Camera index.

        Returns
        -------
        np.ndarray
            (H, W, 3) uint8 RGB, resized (area) when the file's size differs from the camera's
            with the same aspect ratio.

        Raises
        ------
        PipelineError
            When the camera has no image file, the file cannot be read, or its aspect ratio or
            channels do not fit the camera.
        """
        cam = self.cameras[v]
        if self.images is not None:
            image = np.asarray(self.images(v))
        else:
            if not cam.image_path:
                where = self.source.get("images") or "the scene's images folder"
                raise PipelineError(
                    f"no image file for camera {cam.name!r} (looked in {where}); give the images folder (--images)"
                )
            image = _read_rgb(Path(cam.image_path))
        return _fit_image(image, cam)

    def gaussians_fingerprint(self) -> str:
        """The sha256 hex digest of the Gaussians' arrays alone."""
        return _hash_gaussians(hashlib.sha256(), self.gaussians).hexdigest()

    def fingerprint(self) -> str:
        """The sha256 hex digest of the Gaussians' arrays and the cameras (poses, intrinsics, sizes, names)."""
        h = _hash_gaussians(hashlib.sha256(), self.gaussians)
        for c in self.cameras:
            h.update(f"{c.name}:{c.width}x{c.height}".encode())
            h.update(np.ascontiguousarray(c.viewmat, "<f8").tobytes() + np.ascontiguousarray(c.K, "<f8").tobytes())
        return h.hexdigest()

    def images_fingerprint(self) -> str:
        """What the photos are, for the keys of the stages that read them.

        A hash of the files' names, sizes and modification times, or the image_fingerprint of
        in-memory images.
        """
        if self.images is not None:
            return "memory:" + self.image_fingerprint
        return hash_json([file_stat(c.image_path) if c.image_path else None for c in self.cameras])


def _read_rgb(path: Path) -> np.ndarray:
    try:
        with Image.open(path) as img:
            return np.asarray(img.convert("RGB"))
    except OSError as e:
        raise PipelineError(f"{path}: cannot read the image ({e})") from None


def _fit_image(image: np.ndarray, cam: Camera) -> np.ndarray:
    """(H, W, 3) uint8 at the camera's size.

    Alpha is dropped, floats are converted, and the image is resized by area when only the scale
    differs (aspect ratios within 1 %).
    """
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise PipelineError(f"image of camera {cam.name!r}: expected (H, W, 3) RGB, got shape {image.shape}")
    image = image[..., :3]
    if image.dtype != np.uint8:
        image = to_uint8(image)
    h, w = image.shape[:2]
    if (w, h) == (cam.width, cam.height):
        return image
    if abs(w / h - cam.width / cam.height) > 0.01 * cam.width / cam.height:
        raise PipelineError(
            f"image of camera {cam.name!r} is {w}x{h}, the camera {cam.width}x{cam.height}: aspect ratios differ"
        )
    return cv2.resize(image, (cam.width, cam.height), interpolation=cv2.INTER_AREA)


def _latest_iteration(folder: Path, iteration: int | None) -> Path:
    """point_cloud/iteration_<n>/point_cloud.ply of an INRIA output: `iteration`, or the latest."""
    found = {}
    for p in (folder / "point_cloud").glob("iteration_*"):
        m = re.fullmatch(r"iteration_(\d+)", p.name)
        if m and (p / "point_cloud.ply").is_file():
            found[int(m.group(1))] = p / "point_cloud.ply"
    if not found:
        raise PipelineError(f"{folder}: no point_cloud/iteration_<n>/point_cloud.ply in this INRIA output folder")
    if iteration is None:
        return found[max(found)]
    if iteration not in found:
        raise PipelineError(f"{folder}: no iteration {iteration} (found {', '.join(map(str, sorted(found)))})")
    return found[iteration]


CFG_ARGS_MAX_BYTES = 64 << 10  # an INRIA cfg_args is one line of a few hundred bytes


def read_cfg_args(folder) -> dict | None:
    """The options an INRIA trainer recorded in its output folder's cfg_args.

    The file holds the text of a Python ``Namespace(sh_degree=3, source_path='...',
    resolution=4, ...)``; it is parsed as literals only (never evaluated).

    Parameters
    ----------
    folder : str or os.PathLike
        An INRIA output folder.

    Returns
    -------
    dict or None
        The keyword arguments whose values are Python literals (strings, numbers, booleans);
        None when there is no cfg_args or it is not such a Namespace.
    """
    path = Path(folder) / "cfg_args"
    if not path.is_file():
        return None
    try:
        text = read_bounded(path, CFG_ARGS_MAX_BYTES, "cfg_args file").decode("utf-8", "replace")
        tree = ast.parse(text.strip(), mode="eval")
    except (OSError, ValueError, SyntaxError, RecursionError, MemoryError):
        return None
    call = tree.body
    if not isinstance(call, ast.Call):
        return None
    found = {}
    for kw in call.keywords:
        if kw.arg is None:
            continue
        try:
            found[kw.arg] = ast.literal_eval(kw.value)
        except (ValueError, TypeError, SyntaxError, RecursionError, MemoryError):
            continue
    return found


def trained_size(width: int, height: int, resolution) -> tuple[int, int]:
    """The image size an INRIA 3DGS trainer trains a photo of width x height at.

    The rule of the trainer's loadCam (utils/camera_utils.py): ``-r 1, 2, 4, 8`` divide each side
    (rounded); ``-r -1`` (the default) scales photos wider than 1600 px to 1600 wide and keeps
    the others; any other ``-r W`` scales to W pixels wide (sizes truncated).

    Parameters
    ----------
    width, height : int
        The photo's size in pixels.
    resolution : int or float
        The trainer's ``resolution`` option.

    Returns
    -------
    (int, int)
        The trained width and height in pixels (at least 1).
    """
    if resolution in (1, 2, 4, 8):
        w, h = round(width / resolution), round(height / resolution)
    else:
        if resolution == -1:
            down = width / 1600 if width > 1600 else 1.0
        else:
            down = width / float(resolution)
        w, h = int(width / down), int(height / down)
    return max(1, w), max(1, h)


def trained_resolution(folder) -> int | float | None:
    """The ``resolution`` option of an INRIA output folder's cfg_args.

    Parameters
    ----------
    folder : str or os.PathLike
        A scene folder.

    Returns
    -------
    int, float or None
        The value (-1: the trainer's automatic rule, see trained_size); None when the folder has
        no cfg_args or it holds no usable positive or -1 resolution.
    """
    cfg = read_cfg_args(folder) or {}
    r = cfg.get("resolution")
    if isinstance(r, bool) or not isinstance(r, (int, float)) or not (r == -1 or r > 0) or r != r:
        return None
    return r


def cameras_at_resolution(cameras: list, resolution) -> list:
    """The cameras at the size an INRIA trainer with this ``resolution`` option trains them.

    Parameters
    ----------
    cameras : list of Camera
        Cameras at the photos' size (as cameras.json records them).
    resolution : int or float
        The trainer's ``resolution`` option (see trained_size).

    Returns
    -------
    list of Camera
        In the same order; a camera already at its trained size is returned as it is.
    """
    out = []
    for c in cameras:
        w, h = trained_size(c.width, c.height, resolution)
        out.append(c if (w, h) == (c.width, c.height) else c.scaled(w, h))
    return out


def cfg_images(folder: Path) -> Path | None:
    """The images folder named by an INRIA output's cfg_args.

    Parameters
    ----------
    folder : Path
        An INRIA output folder.

    Returns
    -------
    Path or None
        source_path / images of its cfg_args (source_path as written, or relative to the folder
        or its parent), when that folder exists; None otherwise.
    """
    cfg = folder / "cfg_args"
    if not cfg.is_file():
        return None
    try:
        text = read_bounded(cfg, CFG_ARGS_MAX_BYTES, "cfg_args file").decode("utf-8", "replace")
    except (OSError, ValueError):
        return None
    source = re.search(r"source_path=(['\"])(.*?)\1", text)
    images = re.search(r"images=(['\"])(.*?)\1", text)
    if not source:
        return None
    sub = images.group(2) if images else "images"
    for base in (Path(source.group(2)), folder / source.group(2), folder.parent / source.group(2)):
        if (base / sub).is_dir():
            return base / sub
    return None


def find_ply(folder: Path) -> Path:
    """The trained PLY of a COLMAP or nerfstudio folder.

    Parameters
    ----------
    folder : Path
        The scene folder.

    Returns
    -------
    Path
        The latest point_cloud/iteration_*, else point_cloud.ply, splat.ply,
        exports/splat/splat.ply, the only */point_cloud.ply, else the only PLY that is not an SfM
        point file (SFM_PLY_NAMES).

    Raises
    ------
    PipelineError
        When there is none, or several candidates.
    """
    if (folder / "point_cloud").is_dir():
        return _latest_iteration(folder, None)
    for rel in ("point_cloud.ply", "splat.ply", "exports/splat/splat.ply"):
        if (folder / rel).is_file():
            return folder / rel
    nested = sorted(folder.glob("*/point_cloud.ply"))
    if len(nested) == 1:
        return nested[0]
    plys = sorted(p for p in folder.glob("*.ply") if p.name not in SFM_PLY_NAMES)
    if len(plys) == 1:
        return plys[0]
    if len(plys) + len(nested) > 1:
        names = ", ".join(str(p.relative_to(folder)) for p in nested + plys)
        raise PipelineError(f"{folder}: several PLY files ({names}); say which is the trained scene (--ply)")
    raise PipelineError(
        f"{folder}: no trained 3DGS PLY found (looked for point_cloud/iteration_*/point_cloud.ply, point_cloud.ply, "
        "splat.ply, exports/splat/splat.ply, */point_cloud.ply and *.ply); give it with --ply"
    )


def load_scene(path, iteration: int | None = None, *, ply=None, images=None, scale: float | None = None) -> Scene:
    """Read a trained scene from a folder.

    Parameters
    ----------
    path : str or os.PathLike
        An INRIA output folder (point_cloud/iteration_*/point_cloud.ply, cameras.json; photos from
        the source path in cfg_args), a COLMAP folder (images/, sparse/0 or sparse/), a nerfstudio
        folder (transforms.json), or a folder with cameras.json and a PLY.
    iteration : int, optional
        The INRIA iteration to read (default: the latest).
    ply : str or os.PathLike, optional
        The trained PLY, when it is not where the folder keeps it.
    images : str or os.PathLike, optional
        The photos' folder (default: as above).
    scale : float, optional
        Image scale factor applied to every camera, e.g. 0.25 (photos and label images are
        resized to it). By default the resolution the scene was trained at: the ``resolution``
        of an INRIA output's cfg_args (``-r 4``: a quarter; see trained_size), else the
        cameras' own size. 1.0 keeps the cameras' own size.

    Returns
    -------
    Scene
        With `source` recording these arguments (absolute paths), so that a build can reopen it,
        and ``source["resolution"]``, the cfg_args resolution applied (None when none was).

    Raises
    ------
    PipelineError
        Saying what was looked for, when the folder is no scene folder, a file is missing, or
        both `ply` and `iteration` are given.
    PlyFormatError, CameraFormatError
        For a PLY or camera file that cannot be read.
    """
    folder = Path(path)
    if not folder.exists():
        raise PipelineError(f"{folder}: no such folder")
    if not folder.is_dir():
        raise PipelineError(
            f"{folder}: expected a scene folder (an INRIA output with point_cloud/ and cameras.json, a COLMAP folder "
            "with images/ and sparse/0, or a nerfstudio folder with transforms.json)"
        )
    images_dir = Path(images) if images is not None else None
    if images_dir is not None and not images_dir.is_dir():
        raise PipelineError(f"{images_dir}: no such images folder")
    if iteration is not None and ply is not None:
        raise PipelineError(f"give a PLY or an iteration, not both (ply={ply}, iteration={iteration})")
    own_images = (folder / "images") if (folder / "images").is_dir() else None
    if (folder / "point_cloud").is_dir() and (folder / "cameras.json").is_file():
        kind, cams_path = "inria", folder / "cameras.json"
        ply_path = Path(ply) if ply else _latest_iteration(folder, iteration)
        images_dir = images_dir or cfg_images(folder) or own_images
    elif (folder / "transforms.json").is_file():
        kind, cams_path = "nerfstudio", folder / "transforms.json"
        ply_path = Path(ply) if ply else find_ply(folder)
    elif find_colmap_model(folder) is not None:
        kind, cams_path = "colmap", folder
        ply_path = Path(ply) if ply else find_ply(folder)
        images_dir = images_dir or folder / "images"
    elif (folder / "cameras.json").is_file():
        kind, cams_path = "inria", folder / "cameras.json"
        ply_path = Path(ply) if ply else find_ply(folder)
        images_dir = images_dir or own_images
    else:
        raise PipelineError(
            f"{folder}: not a scene folder: looked for point_cloud/ with cameras.json (INRIA output), transforms.json "
            "(nerfstudio), a COLMAP model in sparse/0, sparse/ or the folder itself, and cameras.json with a PLY"
        )
    if iteration is not None and not (kind == "inria" and (folder / "point_cloud").is_dir()):
        raise PipelineError(
            f"{folder}: a {kind} folder without point_cloud/iteration_<n>: an iteration applies to INRIA output "
            "folders only"
        )
    if not ply_path.is_file():
        raise PipelineError(f"{ply_path}: no such PLY file")
    cams = load_cameras(cams_path, images_dir=images_dir)
    resolution = trained_resolution(folder) if scale is None and kind == "inria" else None
    if resolution is not None:
        cams = cameras_at_resolution(cams, resolution)
    elif scale is not None and scale != 1.0:
        cams = scale_cameras(cams, scale)
    source = dict(
        path=str(folder.resolve()),
        iteration=iteration,
        ply=str(ply_path.resolve()),
        images=str(images_dir.resolve()) if images_dir else None,
        scale=scale,
        resolution=resolution,
    )
    return Scene(load_ply(ply_path), cams, kind, source=source)


def reopen_scene(out_dir) -> Scene:
    """The scene a build folder was made from, as its scene.json records it.

    Parameters
    ----------
    out_dir : str or os.PathLike
        A folder written by build_scene_index (or the demo).

    Returns
    -------
    Scene
        Loaded again with the recorded keywords of load_scene; a relative path is taken from
        `out_dir` (a scene written into the folder, see IN_FOLDER_SCENE).

    Raises
    ------
    PipelineError
        When there is no scene.json, it is damaged, or the scene it names is gone.
    """
    out_dir = Path(out_dir)
    path = out_dir / "scene.json"
    if not path.is_file():
        raise PipelineError(f"{out_dir}: no scene.json; is this a folder written by `extrinsplat build`?")
    src = read_json_object(path)
    types = {
        "path": (str,),
        "iteration": (int, type(None)),
        "ply": (str, type(None)),
        "images": (str, type(None)),
        "scale": (int, float, type(None)),
    }
    wrong = [k for k, allowed in types.items() if not isinstance(src.get(k), allowed) or isinstance(src.get(k), bool)]
    if wrong:
        raise PipelineError(f"{path}: damaged: {', '.join(f'{k}={src.get(k)!r}' for k in wrong)}")
    if src.get("path") and not Path(src["path"]).is_absolute():
        src["path"] = str(out_dir / src["path"])
    if not Path(src["path"]).exists():
        raise PipelineError(
            f"{path}: records the scene at {src['path']}, which is no longer there: move it back, or build again"
        )
    return load_scene(
        src["path"], src.get("iteration"), ply=src.get("ply"), images=src.get("images"), scale=src.get("scale")
    )


def save_scene_files(folder: Path, gaussians: Gaussians, cameras: list, overwrite: bool = False) -> None:
    """Write a scene made in memory as a folder that load_scene reads back.

    Together with a scene.json holding IN_FOLDER_SCENE, a build folder whose scene/ was written
    by this function reopens with reopen_scene.

    Parameters
    ----------
    folder : Path
        The folder (it must exist); receives point_cloud.ply and cameras.json (INRIA layout).
    gaussians : Gaussians
        The scene's Gaussians.
    cameras : list of Camera
        Its cameras.
    overwrite : bool
        Replace the files when they exist.

    Raises
    ------
    FileExistsError
        When a file exists and `overwrite` is False.
    """
    save_ply(folder / "point_cloud.ply", gaussians, overwrite=overwrite)
    save_gs_cameras_json(folder / "cameras.json", cameras, overwrite=overwrite)


def original_cameras(scene: Scene) -> list | None:
    """The cameras of a scene before scaling.

    Parameters
    ----------
    scene : Scene
        A scene loaded from a folder.

    Returns
    -------
    list of Camera or None
        The cameras at the size of the files, when the scene was loaded with a scale other than
        1 or at the resolution of its cfg_args; None otherwise.
    """
    resized = scene.source.get("resolution") is not None and scene.source.get("scale") is None
    if not resized and (not scene.source.get("scale") or scene.source.get("scale") == 1.0):
        return None
    return load_cameras(_cams_path_of(scene), images_dir=scene.source.get("images"))


def _cams_path_of(scene: Scene) -> Path:
    folder = Path(scene.source["path"])
    for name in ("cameras.json", "transforms.json"):
        if scene.kind in ("inria", "nerfstudio") and (folder / name).is_file():
            return folder / name
    return folder


def _sizes(cameras: list) -> str:
    """'990x742' or '990x742 (90), 640x480 (7)': the cameras' sizes, most common first."""
    counts: dict[str, int] = {}
    for c in cameras:
        key = f"{c.width}x{c.height}"
        counts[key] = counts.get(key, 0) + 1
    if len(counts) == 1:
        return next(iter(counts))
    return ", ".join(f"{k} ({n})" for k, n in sorted(counts.items(), key=lambda kv: -kv[1]))


def describe_scene(path, *, scale: float | None = None) -> list[str]:
    """A summary of a scene folder, as `extrinsplat info SCENE_DIR` prints it.

    Parameters
    ----------
    path : str or os.PathLike
        A scene folder (see load_scene).
    scale : float, optional
        The scale a build would be given (--scale); default: the trained resolution.

    Returns
    -------
    list of str
        Lines: the folder's kind, its PLY (count, SH degree, bounds), cfg_args, the cameras (count,
        sizes as recorded and at the trained resolution), the photos found and missing, and what a
        build would use.

    Raises
    ------
    PipelineError, PlyFormatError, CameraFormatError
        As load_scene.
    """
    scene = load_scene(path, scale=scale)
    src = scene.source
    g = scene.gaussians
    lines = [f"{path}: {scene.kind} scene folder"]
    ply_line = f"  PLY       {src['ply']}: {len(g):,} Gaussians, SH degree {g.sh_degree}"
    if len(g):
        lo, hi = g.means.min(axis=0), g.means.max(axis=0)
        ply_line += f", bounds min {np.array2string(lo, precision=3)} max {np.array2string(hi, precision=3)}"
    lines.append(ply_line)
    cfg = read_cfg_args(path) if scene.kind == "inria" else None
    if cfg is None:
        lines.append("  cfg_args  none (no trained resolution recorded: the cameras' own size is used)")
    else:
        shown = ", ".join(f"{k}={cfg[k]!r}" for k in ("resolution", "sh_degree", "source_path", "images") if k in cfg)
        lines.append(f"  cfg_args  {shown or 'no known options'}")
    recorded = original_cameras(scene) or scene.cameras
    lines.append(f"  cameras   {len(scene.cameras)}, {_sizes(recorded)} as recorded")
    resolution = src.get("resolution")
    if scale is not None:
        how = f"--scale {scale}"
    elif resolution is not None:
        how = f"the trained resolution (cfg_args resolution={resolution})"
    else:
        how = "the cameras' own size"
    lines.append(f"            {_sizes(scene.cameras)} at {how}")
    found = [c for c in scene.cameras if c.image_path and Path(c.image_path).is_file()]
    missing = [c.name for c in scene.cameras if not (c.image_path and Path(c.image_path).is_file())]
    where = src.get("images") or "no images folder found"
    photo_line = f"  photos    {len(found)} found in {where}, {len(missing)} missing"
    if missing:
        photo_line += f" (first: {', '.join(missing[:3])}{', ...' if len(missing) > 3 else ''})"
    lines.append(photo_line)
    lines.append(
        f"  build     would read this PLY and use {len(scene.cameras)} views at {_sizes(scene.cameras)} ({how}; "
        "--scale overrides); label images and photos are resized to them"
        + ("" if not missing else "; views without photos have no key views: give --images")
    )
    return lines
