"""From a scene folder to a searchable index, end to end, resumable.

    scene = load_scene("output/garden")                     # INRIA output, COLMAP or nerfstudio folder
    result = build_scene_index(scene, "garden_index", masks="garden/object_mask",
                               hypotheses="nouns.json")     # or vlm=OpenAICompatibleVLM(...)
    result.index                                            # ExtrinsicIndex, also in garden_index/index.npz

Stages, each writing its result into the output folder:

    masks        a label folder (checked), label images given in memory (written to masks/), or
                 SAM ONNX automatic masks per view (masks_sam/, one file per view) associated
                 across views (masks/level<k>/)
    groups       group_objects -> groups.npz
    key views    the largest-mask views with the green outline -> keyviews/<object>_<k>.jpg
    hypotheses   a VLM (answers cached in vlm_cache/) or a hypotheses file -> hypotheses.json
    index        the text encoder and index.build_index -> index.npz, encoder.json
    contact sheet  contact_sheet/<object>.png and index.html

manifest.json holds, per finished stage, a hash of its inputs and parameters (the previous
stages' hashes included) and the files it wrote. A stage whose hash and files are there is
skipped, so a run that stopped (Ctrl-C, a VLM outage, a power cut) resumes where it was, and
changing a parameter reruns that stage and the ones after it. Every file is written atomically.
timings.json and a printed table give the time of each step and the peak memory.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import resource
import shutil
import sys
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._checks import is_whole
from .cameras import (
    Camera,
    find_colmap_model,
    load_cameras,
    save_gs_cameras_json,
    scale_cameras,
)
from .fileio import write_atomically
from .gaussians import Gaussians, load_ply, save_ply
from .progress import Progress

MANIFEST = "manifest.json"
MANIFEST_FORMAT, MANIFEST_VERSION = "extrinsplat.build", 1
SFM_PLY_NAMES = {"points3D.ply", "input.ply", "sparse_pc.ply", "input_sfm_points.ply", "fused.ply"}


class PipelineError(ValueError):
    """A scene folder, an option or an earlier result that the pipeline cannot use."""


# =============================================================================================
# Scenes


def _hash_gaussians(h, g: Gaussians):
    """h updated with the Gaussians' arrays as little-endian float32 bytes; returns h."""
    for a in (g.means, g.quats, g.scales, g.opacities, g.sh):
        h.update(np.ascontiguousarray(a, "<f4").tobytes())
    return h


@dataclass(eq=False)
class Scene:
    """A trained scene: its Gaussians, its cameras and a way to get each camera's photo.

    gaussians    the Gaussians (N)
    cameras      the cameras (V), sorted by name as load_cameras gives them
    kind         "inria", "colmap", "nerfstudio" or "memory"
    images       optional callable v -> (H, W, 3) uint8 photo of camera v; default: the file
                 at cameras[v].image_path
    source       how the scene was loaded (keywords of load_scene), so an output folder can
                 reopen it; empty for a scene made in memory
    image_fingerprint  for in-memory images: a string that changes when they change
    """

    gaussians: Gaussians
    cameras: list
    kind: str = "memory"
    images: Callable[[int], np.ndarray] | None = None
    source: dict = field(default_factory=dict)
    image_fingerprint: str = ""

    def image(self, v: int) -> np.ndarray:
        """(H, W, 3) uint8 photo of camera v at the camera's size (resized when the file's size
        differs with the same aspect ratio)."""
        cam = self.cameras[v]
        if self.images is not None:
            image = np.asarray(self.images(v))
        else:
            if not cam.image_path:
                where = self.source.get("images") or "the scene's images folder"
                raise PipelineError(f"no image file for camera {cam.name!r} (looked in {where}); give the images folder (--images)")
            image = _read_rgb(Path(cam.image_path))
        return _fit_image(image, cam)

    def gaussians_fingerprint(self) -> str:
        """sha256 of the Gaussians' arrays alone."""
        return _hash_gaussians(hashlib.sha256(), self.gaussians).hexdigest()

    def fingerprint(self) -> str:
        """sha256 of the Gaussians' arrays and the cameras (poses, intrinsics, sizes, names)."""
        h = _hash_gaussians(hashlib.sha256(), self.gaussians)
        for c in self.cameras:
            h.update(f"{c.name}:{c.width}x{c.height}".encode())
            h.update(np.ascontiguousarray(c.viewmat, "<f8").tobytes() + np.ascontiguousarray(c.K, "<f8").tobytes())
        return h.hexdigest()

    def images_fingerprint(self) -> str:
        """What the photos are: the files' names, sizes and modification times, or the
        image_fingerprint of in-memory images."""
        if self.images is not None:
            return "memory:" + self.image_fingerprint
        return _hash_json([_file_stat(c.image_path) if c.image_path else None for c in self.cameras])


def _read_rgb(path: Path) -> np.ndarray:
    from PIL import Image

    try:
        with Image.open(path) as img:
            return np.asarray(img.convert("RGB"))
    except OSError as e:
        raise PipelineError(f"{path}: cannot read the image ({e})") from None


def _fit_image(image: np.ndarray, cam: Camera) -> np.ndarray:
    import cv2

    from .fileio import to_uint8

    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise PipelineError(f"image of camera {cam.name!r}: expected (H, W, 3) RGB, got shape {image.shape}")
    image = image[..., :3]
    if image.dtype != np.uint8:
        image = to_uint8(image)
    h, w = image.shape[:2]
    if (w, h) == (cam.width, cam.height):
        return image
    if abs(w / h - cam.width / cam.height) > 0.01 * cam.width / cam.height:
        raise PipelineError(f"image of camera {cam.name!r} is {w}x{h}, the camera {cam.width}x{cam.height}: aspect ratios differ")
    return cv2.resize(image, (cam.width, cam.height), interpolation=cv2.INTER_AREA)


def _latest_iteration(folder: Path, iteration: int | None) -> Path:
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


def _cfg_images(folder: Path) -> Path | None:
    """The images folder named by an INRIA output's cfg_args (source_path / images), if it exists."""
    cfg = folder / "cfg_args"
    if not cfg.is_file():
        return None
    text = cfg.read_text(errors="replace")
    source = re.search(r"source_path=(['\"])(.*?)\1", text)
    images = re.search(r"images=(['\"])(.*?)\1", text)
    if not source:
        return None
    sub = images.group(2) if images else "images"
    for base in (Path(source.group(2)), folder / source.group(2), folder.parent / source.group(2)):
        if (base / sub).is_dir():
            return base / sub
    return None


def _find_ply(folder: Path) -> Path:
    """The trained PLY of a COLMAP / nerfstudio folder: the latest point_cloud/iteration_*, else
    point_cloud.ply, splat.ply, exports/splat/splat.ply, */point_cloud.ply, else the only PLY
    that is not an SfM point file."""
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

    path       an INRIA output folder (point_cloud/iteration_*/point_cloud.ply, cameras.json;
               photos from the source path in cfg_args), a COLMAP folder (images/, sparse/0 or
               sparse/), a nerfstudio folder (transforms.json), or a folder with cameras.json
               and a PLY
    iteration  the INRIA iteration to read (default: the latest)
    ply        the trained PLY, when it is not where the folder keeps it
    images     the photos' folder (default: as above)
    scale      image scale factor applied to every camera, e.g. 0.25 (photos and label
               images are resized to it)
    Raises PipelineError saying what was looked for."""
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
    if (folder / "point_cloud").is_dir() and (folder / "cameras.json").is_file():
        kind, cams_path = "inria", folder / "cameras.json"
        ply_path = Path(ply) if ply else _latest_iteration(folder, iteration)
        images_dir = images_dir or _cfg_images(folder) or ((folder / "images") if (folder / "images").is_dir() else None)
    elif (folder / "transforms.json").is_file():
        kind, cams_path = "nerfstudio", folder / "transforms.json"
        ply_path = Path(ply) if ply else _find_ply(folder)
    elif find_colmap_model(folder) is not None:
        kind, cams_path = "colmap", folder
        ply_path = Path(ply) if ply else _find_ply(folder)
        images_dir = images_dir or folder / "images"
    elif (folder / "cameras.json").is_file():
        kind, cams_path = "inria", folder / "cameras.json"
        ply_path = Path(ply) if ply else _find_ply(folder)
        images_dir = images_dir or ((folder / "images") if (folder / "images").is_dir() else None)
    else:
        raise PipelineError(
            f"{folder}: not a scene folder: looked for point_cloud/ with cameras.json (INRIA output), transforms.json "
            "(nerfstudio), a COLMAP model in sparse/0, sparse/ or the folder itself, and cameras.json with a PLY"
        )
    if iteration is not None and not (kind == "inria" and (folder / "point_cloud").is_dir()):
        raise PipelineError(f"{folder}: a {kind} folder without point_cloud/iteration_<n>: an iteration applies to INRIA output folders only")
    if not ply_path.is_file():
        raise PipelineError(f"{ply_path}: no such PLY file")
    cams = load_cameras(cams_path, images_dir=images_dir)
    if scale is not None and scale != 1.0:
        cams = scale_cameras(cams, scale)
    source = dict(path=str(folder.resolve()), iteration=iteration, ply=str(ply_path.resolve()),
                  images=str(images_dir.resolve()) if images_dir else None, scale=scale)  # fmt: skip
    return Scene(load_ply(ply_path), cams, kind, source=source)


def reopen_scene(out_dir) -> Scene:
    """The scene an output folder was built from (as recorded in its scene.json)."""
    out_dir = Path(out_dir)
    path = out_dir / "scene.json"
    if not path.is_file():
        raise PipelineError(f"{out_dir}: no scene.json; is this a folder written by `extrinsplat build`?")
    src = _read_json_object(path)
    types = {"path": (str,), "iteration": (int, type(None)), "ply": (str, type(None)), "images": (str, type(None)),
             "scale": (int, float, type(None))}  # fmt: skip
    wrong = [k for k, allowed in types.items() if not isinstance(src.get(k), allowed) or isinstance(src.get(k), bool)]
    if wrong:
        raise PipelineError(f"{path}: damaged: {', '.join(f'{k}={src.get(k)!r}' for k in wrong)}")
    if src.get("path") and not Path(src["path"]).is_absolute():
        src["path"] = str(out_dir / src["path"])
    if not Path(src["path"]).exists():
        raise PipelineError(f"{path}: records the scene at {src['path']}, which is no longer there: move it back, or build again")
    return load_scene(src["path"], src.get("iteration"), ply=src.get("ply"), images=src.get("images"), scale=src.get("scale"))


# =============================================================================================
# Fingerprints and the manifest


def _hash_json(value) -> str:
    return hashlib.sha256(json.dumps(value, sort_keys=True, default=str).encode()).hexdigest()


def _file_stat(path) -> list | None:
    """[name, size, mtime_ns] of a file (how make decides a file changed), None when absent."""
    try:
        st = os.stat(path)
    except (OSError, TypeError):
        return None
    return [str(path), st.st_size, st.st_mtime_ns]


def _file_sha(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _read_json_object(path: Path) -> dict:
    """A JSON object from a file the build wrote; PipelineError naming the file when it is damaged."""
    try:
        value = json.loads(path.read_bytes().decode("utf-8"))
    except OSError as e:
        raise PipelineError(f"{path}: cannot read it ({e.strerror or e})") from None
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
        raise PipelineError(f"{path}: damaged, not readable JSON ({type(e).__name__}: {e})") from None
    if not isinstance(value, dict):
        raise PipelineError(f"{path}: damaged: a JSON {type(value).__name__}, expected an object")
    return value


def _write_json(path: Path, value) -> Path:
    data = json.dumps(value, indent=1, default=str).encode("utf-8")
    return write_atomically(path, lambda f: f.write(data), overwrite=True)


def _read_manifest(path: Path) -> dict:
    """The build folder's manifest; a damaged one is refused, not guessed at: it records which
    entries were the user's before the first build, and without it those could be replaced."""
    hint = (f"it records which entries of the folder are yours; move what you need out of {path.parent} "
            "and build into a new folder")
    try:
        old = _read_json_object(path)
    except PipelineError as e:
        raise PipelineError(f"{e} ({hint})") from None
    # older builds wrote no "foreign" (nothing was the user's) and no "written" (nothing checked)
    fields = dict(stages=(dict,), foreign=(list, type(None)), written=(dict, type(None)))
    if old.get("format") != MANIFEST_FORMAT or not all(isinstance(old.get(k), t) for k, t in fields.items()) or not all(
        isinstance(e, dict) for e in old["stages"].values()
    ) or not all(isinstance(name, str) for name in old.get("foreign") or ()):
        raise PipelineError(f"{path}: damaged ({hint})")
    return old


class _Run:
    """The output folder, its manifest and the time spent per step."""

    def __init__(self, out_dir: Path, overwrite: bool, log, quiet: bool):
        self.out, self.log, self.quiet = out_dir, log, quiet
        if out_dir.exists() and not out_dir.is_dir():
            raise PipelineError(f"{out_dir}: exists and is not a folder")
        manifest = out_dir / MANIFEST
        if out_dir.exists() and any(out_dir.iterdir()) and not manifest.is_file() and not overwrite:
            raise FileExistsError(f"{out_dir}: folder exists, is not empty and holds no {MANIFEST}; choose another output folder or pass --overwrite")
        first = not manifest.is_file()
        # what the folder held before the first build is the user's: never replaced or deleted
        foreign = sorted(os.listdir(out_dir)) if first and out_dir.is_dir() else []
        out_dir.mkdir(parents=True, exist_ok=True)
        self.manifest = {"format": MANIFEST_FORMAT, "version": MANIFEST_VERSION, "stages": {}, "foreign": foreign, "written": {}}
        if not first:
            self.manifest = _read_manifest(manifest)
        _write_json(manifest, self.manifest)  # from now on the folder is a build folder, resumable
        self.seconds: dict[str, float] = {}
        self.status: dict[str, str] = {}

    def key(self, stage: str, **parts) -> str:
        return _hash_json({"stage": stage, **parts})

    def done(self, stage: str, key: str) -> bool:
        """Whether the stage finished with this key and its outputs are there. When not, its
        entry is dropped at once: the stage reruns and replaces its files, and an interrupted
        rerun must not leave them under the old entry (a later run with the old inputs would
        take the new files for its own)."""
        entry = self.manifest["stages"].get(stage)
        finished = bool(entry and entry.get("key") == key and all((self.out / p).exists() for p in entry.get("outputs", [])))
        if not finished:
            self.forget(stage)
        return finished

    def info(self, stage: str) -> dict:
        return self.manifest["stages"].get(stage, {}).get("info", {})

    def finish(self, stage: str, key: str, outputs: Sequence[str], **info) -> None:
        self.manifest["stages"][stage] = {"key": key, "outputs": list(outputs), "info": info, "finished": time.time()}
        _write_json(self.out / MANIFEST, self.manifest)

    def forget(self, stage: str) -> None:
        if self.manifest["stages"].pop(stage, None) is not None:
            _write_json(self.out / MANIFEST, self.manifest)

    def add(self, step: str, seconds: float) -> None:
        self.seconds[step] = self.seconds.get(step, 0.0) + seconds

    def progress(self, label: str, total: int) -> Progress:
        return Progress(label, total, quiet=self.quiet)

    def path(self, name: str) -> Path:
        """OUT/name, to be written: a PipelineError if its top-level entry was in the folder
        before the first build (the user's, e.g. a scene's own masks/ with overwrite=True)."""
        top = Path(name).parts[0]
        if top in self.manifest.get("foreign", ()):
            raise PipelineError(
                f"{self.out / top}: was in the output folder before the build and would be replaced; "
                "move it away or choose another output folder"
            )
        return self.out / name

    def clear(self, sub: str) -> Path:
        """An empty subfolder of the output folder (its old files belong to an earlier run)."""
        path = self.path(sub)
        if path.is_dir():
            shutil.rmtree(path)
        path.mkdir(parents=True)
        return path

    def check_not_edited(self, name: str, given=None, fate: str = "would be replaced") -> Path:
        """OUT/name, to be replaced (or trusted as a finished stage's output, `fate` "would be
        ignored"): a PipelineError if it changed since a build last wrote it (hand edits),
        unless it is the file `given` (the edits are what is being used). Folders from builds
        that recorded nothing (older versions) are not checked."""
        path = self.path(name)
        written = self.manifest.get("written")
        if written is None or not path.is_file() or (given is not None and path.resolve() == Path(given).resolve()):
            return path
        if written.get(name) != _file_sha(path):
            raise PipelineError(
                f"{path}: changed since the last build wrote it (edited by hand?) and {fate}: to use the "
                f"edits, give it back as the hypotheses (--hypotheses {path}); to replace it, move it away first"
            )
        return path

    def record_written(self, name: str) -> None:
        """Remember OUT/name's content, so that later edits to it are noticed."""
        self.manifest.setdefault("written", {})[name] = _file_sha(self.out / name)
        _write_json(self.out / MANIFEST, self.manifest)


# =============================================================================================
# Masks


class _ResizedLabels(Sequence):
    """Label images read at their files' size and resized (nearest) to the cameras' size."""

    def __init__(self, source, cameras):
        self.source, self.cameras = source, cameras

    def __len__(self):
        return len(self.source)

    def __getitem__(self, v):
        import cv2

        cam = self.cameras[v]
        labels = self.source[v]
        return np.stack([cv2.resize(lv, (cam.width, cam.height), interpolation=cv2.INTER_NEAREST) for lv in labels])


def _label_folder_source(folder, cameras, original_cameras, allow_missing: bool, used, log):
    """LabelSource of a folder for `cameras`; files at the unscaled cameras' size are resized.
    Only the views used (indices) need label files, unless allow_missing; the loader's
    warnings go to the build's log."""
    from .masks.io import LabelFormatError, load_label_folders

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            source = load_label_folders(folder, cameras, allow_missing=True)
        except LabelFormatError as first:
            if original_cameras is None or "label image is" not in str(first):
                raise
            try:
                source = _ResizedLabels(load_label_folders(folder, original_cameras, allow_missing=True), cameras)
            except LabelFormatError:
                raise first from None
    inner = source.source if isinstance(source, _ResizedLabels) else source
    names = {cameras[v].name for v in used}
    missing = [name for name in inner.missing if name in names]
    if missing and not allow_missing:
        shown = ", ".join(missing[:10]) + (" ..." if len(missing) > 10 else "")
        raise PipelineError(f"{folder}: no label file for {len(missing)} of the {len(names)} views used: {shown} "
                            "(pass allow_missing=True to use empty labels for them)")  # fmt: skip
    for warning in caught:
        log(f"masks: {warning.message}")
    return source


def _label_files_stat(source) -> list:
    inner = source.source if isinstance(source, _ResizedLabels) else source
    return [[_file_stat(p) if p is not None else None for p in files] for files in inner.files]


def _original_cameras(scene: Scene):
    """The cameras before scaling, when the scene was loaded with a scale, else None."""
    if not scene.source.get("scale") or scene.source.get("scale") == 1.0:
        return None
    return load_cameras(_cams_path_of(scene), images_dir=scene.source.get("images"))


def _cams_path_of(scene: Scene) -> Path:
    folder = Path(scene.source["path"])
    for name in ("cameras.json", "transforms.json"):
        if scene.kind in ("inria", "nerfstudio") and (folder / name).is_file():
            return folder / name
    return folder


def _is_path_like(x) -> bool:
    return isinstance(x, (str, os.PathLike)) or (isinstance(x, (list, tuple)) and x and all(isinstance(p, (str, os.PathLike)) for p in x))


def _masks_stage(run: _Run, scene: Scene, scene_key: str, masks, sam, sam_settings, views, allow_missing: bool):
    """(label source for grouping, masks key)."""
    from .masks.io import load_label_folders, save_label_images

    cams = scene.cameras
    if masks is not None and sam is not None:
        raise PipelineError("give masks (a label folder) or SAM model files, not both")
    if masks is None and sam is None:
        raise PipelineError("no masks: give a label folder (--masks) or SAM ONNX files (--sam-encoder, --sam-decoder)")
    t0 = time.perf_counter()
    if masks is not None and _is_path_like(masks):
        from .grouping import resolve_views

        used = resolve_views(views, len(cams))
        source = _label_folder_source(masks, cams, _original_cameras(scene), allow_missing, used, run.log)
        key = run.key("masks", folder=[str(Path(p).resolve()) for p in ([masks] if isinstance(masks, (str, os.PathLike)) else masks)],
                      files=_label_files_stat(source), cameras=scene_key)  # fmt: skip
        run.add("I/O", time.perf_counter() - t0)
        run.status["masks"] = "label folder"
        run.finish("masks", key, [], source="folder", levels=getattr(source, "n_levels", None))
        return source, key
    if masks is not None:  # in memory: a sequence or callable of per-view label images
        from .grouping import mask_getter

        get = mask_getter(masks, cams)
        arrays = [np.asarray(get(v)) for v in range(len(cams))]
        h = hashlib.sha256()
        for a in arrays:
            h.update(f"{a.shape}".encode() + np.ascontiguousarray(a, "<i4").tobytes())
        key = run.key("masks", memory=h.hexdigest(), cameras=scene_key)
        if not run.done("masks", key):
            folder = run.clear("masks")
            save_label_images(folder, arrays, cams, overwrite=True, preview=False)
            run.finish("masks", key, ["masks"], source="memory")
            run.status["masks"] = "written"
        else:
            run.status["masks"] = "skipped (done)"
        run.add("I/O", time.perf_counter() - t0)
        return load_label_folders(run.out / "masks", cams), key
    return _sam_masks(run, scene, scene_key, sam, sam_settings, views)


def _sam_masks(run: _Run, scene: Scene, scene_key: str, sam, sam_settings, views):
    from .grouping import resolve_views
    from .masks.association import associate_masks
    from .masks.auto import AutoMaskSettings, generate_label_images
    from .masks.io import load_label_folders, save_label_images
    from .masks.sam import SamOnnx, load_sam

    cams = scene.cameras
    settings = sam_settings or AutoMaskSettings()
    model_files = [sam.encoder_path, sam.decoder_path] if isinstance(sam, SamOnnx) else list(sam)
    if len(model_files) != 2:
        raise PipelineError("sam: give (encoder ONNX file, decoder ONNX file)")
    used = [int(v) for v in resolve_views(views, len(cams))]
    files_key = run.key("sam files", models=[_file_stat(p) for p in model_files], settings=settings.__dict__,
                        images=scene.images_fingerprint(), sizes=[(c.width, c.height) for c in cams])  # fmt: skip
    sam_key = run.key("sam", files=files_key, views=used)
    local_dir = run.out / "masks_sam"
    if not run.done("sam", sam_key):
        t0 = time.perf_counter()
        stamp = local_dir / "key.txt"
        if not (stamp.is_file() and stamp.read_text() == files_key):  # files of other settings: start over
            run.clear("masks_sam")
            write_atomically(stamp, lambda f: f.write(files_key.encode()), overwrite=True)
        todo = [v for v in used if not (local_dir / f"{cams[v].name}.npy").is_file()]
        model = sam if isinstance(sam, SamOnnx) else load_sam(*model_files)
        with run.progress("masks (SAM)", len(used)) as bar:
            bar.set(len(used) - len(todo))
            for v in todo:
                labels = generate_label_images(model, scene.image(v), settings)
                _save_npy(local_dir / f"{cams[v].name}.npy", labels)
                bar.update()
        run.add("masks (SAM)", time.perf_counter() - t0)
        run.finish("sam", sam_key, ["masks_sam"], views=len(used))
        run.status["masks (SAM)"] = f"{len(todo)} views"
    else:
        run.status["masks (SAM)"] = "skipped (done)"

    def local(v: int) -> np.ndarray:
        path = local_dir / f"{cams[v].name}.npy"
        if path.is_file():
            return np.load(path, allow_pickle=False)
        return np.zeros((3, cams[v].height, cams[v].width), np.int32)

    key = run.key("association", sam=sam_key, scene=scene_key, views=used)
    if not run.done("association", key):
        t0 = time.perf_counter()
        result = associate_masks(scene.gaussians, cams, lambda v, cam: local(v), views=used)
        run.add("association", time.perf_counter() - t0)
        t0 = time.perf_counter()
        folder = run.clear("masks")
        save_label_images(folder, result, cams, overwrite=True, preview=False)
        run.add("I/O", time.perf_counter() - t0)
        run.finish("association", key, ["masks"], objects=[int(n) for n in result.n_objects])
        run.status["association"] = "objects per level " + ", ".join(str(int(n)) for n in result.n_objects)
    else:
        run.status["association"] = "skipped (done)"
    return load_label_folders(run.out / "masks", cams, allow_missing=True), key


def _save_npy(path: Path, array: np.ndarray) -> None:
    import io

    buffer = io.BytesIO()
    np.save(buffer, np.ascontiguousarray(array, np.int32), allow_pickle=False)
    write_atomically(path, lambda f: f.write(buffer.getvalue()), overwrite=True)


# =============================================================================================
# Encoders


def make_encoder(spec: Mapping[str, Any]):
    """A text encoder from its description: {"kind": "minilm"} or {"kind": "clip", "model":
    path, "merges": path or None}."""
    from .semantics.encoders import ClipTextEncoder, MiniLMEncoder

    kind = spec.get("kind")
    if kind == "minilm":
        return MiniLMEncoder()
    if kind == "clip":
        if not spec.get("model"):
            raise PipelineError("the CLIP encoder needs its text ONNX file (--clip-model)")
        return ClipTextEncoder(spec["model"], spec.get("merges"))
    raise PipelineError(f"encoder {spec.get('name', kind)!r} cannot be rebuilt from its description; pass the encoder object")


def _encoder_of(encoder, clip_model=None, clip_merges=None):
    """(encoder object, description for encoder.json and the stage hash)."""
    if encoder is None or encoder == "minilm":
        spec = {"kind": "minilm"}
        return make_encoder(spec), spec
    if encoder == "clip":
        spec = {"kind": "clip", "model": str(Path(clip_model).resolve()) if clip_model else None,
                "merges": str(Path(clip_merges).resolve()) if clip_merges else None}  # fmt: skip
        return make_encoder(spec), spec
    if isinstance(encoder, str):
        raise PipelineError(f"unknown encoder {encoder!r}; choose minilm or clip")
    return encoder, {"kind": "custom", "name": str(encoder.name), "dim": int(encoder.dim)}


def _encoder_files(spec: dict) -> list:
    if spec["kind"] == "minilm":
        from .semantics.encoders import minilm_model_path

        return [_file_stat(minilm_model_path())]
    return [_file_stat(spec.get("model")), _file_stat(spec.get("merges"))] if spec["kind"] == "clip" else []


# =============================================================================================
# The end-to-end build


@dataclass
class BuildResult:
    """What build_scene_index made: the output folder, the index and its groups, the
    hypotheses, the objects whose hypotheses failed, per-step seconds and what each stage did."""

    out_dir: Path
    index: Any
    groups: Any
    hypotheses: dict
    failures: list
    seconds: dict
    status: dict
    peak_rss_mb: float

    @property
    def index_path(self) -> Path:
        return self.out_dir / "index.npz"


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, MiB (getrusage; kB on Linux, bytes on macOS)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024 * 1024) if sys.platform == "darwin" else peak / 1024


def build_scene_index(
    scene,
    out_dir,
    *,
    masks=None,
    sam=None,
    sam_settings=None,
    vlm=None,
    hypotheses=None,
    encoder="minilm",
    clip_model=None,
    clip_merges=None,
    views=None,
    tau_h: float = 0.9,
    tau_alpha: float = 0.1,
    neutral: str = "both",
    n_key_views: int = 3,
    max_side: int = 1024,
    n_nouns: int = 5,
    vlm_workers: int = 4,
    allow_missing: bool = False,
    overwrite: bool = False,
    quiet: bool = False,
    log: Callable[[str], None] | None = None,
) -> BuildResult:
    """Build the index of a scene into `out_dir`, resuming what an earlier run left (see the
    module docstring).

    scene        a Scene or a scene folder (see load_scene)
    masks        a label folder (object_mask/, level<k>/ subfolders, or a list of folders, one
                 per level; see masks.io), or per-view (L, H, W) label images in memory (a
                 sequence or a callable f(view, camera)); or else
    sam          (encoder ONNX, decoder ONNX) of a SAM-family model, or a SamOnnx; automatic
                 masks per view (sam_settings: masks.auto.AutoMaskSettings), then associated
                 across views through the scene
    vlm          a VLM client (semantics.vlm) asked for `n_nouns` nouns per object; or else
    hypotheses   a hypotheses file (JSON {object id: [nouns]}) or such a mapping
    encoder      "minilm" (default), "clip" (with clip_model, clip_merges) or an encoder object
    views        None (all), an int stride or view indices used for masks and grouping
    tau_h, tau_alpha, neutral   neutral points (grouping.group_objects)
    n_key_views, max_side       key views per object and their longest side in pixels
    allow_missing   index objects whose hypotheses failed or are absent (they never match)
    overwrite    write into a non-empty folder that is not an earlier build; the entries it held
                 before are never replaced (a PipelineError names one the build would write), nor
                 is a hypotheses.json edited since a build wrote it
    quiet        no progress bars and no printed report; log(str) receives the report lines
    """
    from .grouping import group_objects, load_groups
    from .index import build_index, load_index

    log = log or (lambda s: None if quiet else print(s))
    if (masks is None) == (sam is None):
        raise PipelineError("give masks (a label folder) or SAM model files, not both" if masks is not None else
                            "no masks: give a label folder (--masks) or SAM ONNX files (--sam-encoder, --sam-decoder)")  # fmt: skip
    if (vlm is None) == (hypotheses is None):
        raise PipelineError("give a VLM or a hypotheses file, not both" if vlm is not None else
                            "no hypotheses: give a VLM (--vlm-url / --vlm-model, or EXTRINSPLAT_VLM_* in the environment) "
                            "or a hypotheses file (--hypotheses)")  # fmt: skip
    if not is_whole(n_key_views, 1):
        raise PipelineError(f"n_key_views must be a whole number >= 1, got {n_key_views!r}")
    run = _Run(Path(out_dir), overwrite, log, quiet)
    t_start = time.perf_counter()
    t0 = time.perf_counter()
    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    scene_key = scene.fingerprint()
    _check_same_scene(run, scene, overwrite)
    _record_scene(run, scene, scene_key)
    run.add("I/O", time.perf_counter() - t0)
    cams, g = scene.cameras, scene.gaussians
    if len(g) == 0:
        where = scene.source.get("ply") or scene.source.get("path") or "the scene given"
        raise PipelineError(f"{where}: holds no Gaussians; nothing to index")
    log(f"scene: {len(g):,} Gaussians, {len(cams)} cameras ({scene.kind})")

    labels, masks_key = _masks_stage(run, scene, scene_key, masks, sam, sam_settings, views, allow_missing)

    # -- groups
    from .grouping import resolve_views

    used_views = resolve_views(views, len(cams)).tolist()  # None, 1 and every index alike
    gkey = run.key("groups", scene=scene_key, masks=masks_key, views=used_views, tau_h=tau_h, tau_alpha=tau_alpha, neutral=neutral)
    if run.done("groups", gkey):
        t0 = time.perf_counter()
        groups = load_groups(run.out / "groups.npz")
        run.add("I/O", time.perf_counter() - t0)
        run.status["groups"] = "skipped (done)"
    else:
        timings: dict = {}
        with run.progress("grouping", len(used_views)) as bar:
            groups = group_objects(g, cams, labels, tau_h, tau_alpha, neutral=neutral, views=views,
                                   progress=bar.callback(), timings=timings)  # fmt: skip
        run.add("matching (contributions)", timings.get("contributions", 0.0))
        run.add("grouping + neutral points", timings.get("grouping", 0.0))
        t0 = time.perf_counter()
        groups.save(run.path("groups.npz"), overwrite=True)
        run.add("I/O", time.perf_counter() - t0)
        run.finish("groups", gkey, ["groups.npz"], objects=len(groups))
        run.status["groups"] = f"{len(groups)} objects"
    sizes = groups.sizes()
    objects = [oid for oid, n in zip(groups.object_ids, sizes) if n > 0]
    if not objects:
        raise PipelineError("no object has any Gaussian: check that the masks belong to these cameras")

    # -- key views
    kkey = run.key("keyviews", groups=gkey, images=scene.images_fingerprint(), n=n_key_views, max_side=max_side)
    view_files = _key_view_files(run) if run.done("keyviews", kkey) else None
    if view_files is not None:
        run.status["key views"] = "skipped (done)"
    else:
        run.forget("keyviews")
        _keyviews_stage(run, scene, groups, labels, objects, n_key_views, max_side)
        run.finish("keyviews", kkey, ["keyviews/keyviews.json"], objects=len(objects))
        view_files = _key_view_files(run)
        if view_files is None:
            raise PipelineError(f"{run.out / 'keyviews'}: key view images missing right after they were written")

    # -- hypotheses
    hyps, failures, _ = _hypotheses_stage(run, groups, objects, view_files, kkey, vlm, hypotheses, n_nouns, vlm_workers, allow_missing)

    # -- index
    enc, spec = _encoder_of(encoder, clip_model, clip_merges)
    nouns = run.key("nouns", hypotheses=hyps)  # what the VLM or the file gave, whatever its stage key
    ikey = run.key("index", groups=gkey, nouns=nouns, encoder=spec, name=enc.name, files=_encoder_files(spec), n_key_views=n_key_views)
    if run.done("index", ikey):
        t0 = time.perf_counter()
        index = load_index(run.out / "index.npz")
        run.add("I/O", time.perf_counter() - t0)
        run.status["index"] = "skipped (done)"
    else:
        t0 = time.perf_counter()
        try:
            index = build_index(groups, hyps, enc, gaussians=g, n_key_views=n_key_views, allow_missing=True)
        except KeyError as e:
            raise PipelineError(f"hypotheses: {e.args[0]}") from None
        run.add("encoding", time.perf_counter() - t0)
        t0 = time.perf_counter()
        index.save(run.path("index.npz"), overwrite=True)
        _write_json(run.path("encoder.json"), spec)
        run.add("I/O", time.perf_counter() - t0)
        run.finish("index", ikey, ["index.npz", "encoder.json"], objects=len(index))
        run.status["index"] = f"{len(index)} objects, {sum(len(n) for n in index.nouns)} nouns"

    # -- contact sheet
    ckey = run.key("contact_sheet", keyviews=kkey, nouns=nouns)
    sheet = run.out / "contact_sheet"
    if run.done("contact_sheet", ckey) and sheet.is_dir() and len(list(sheet.iterdir())) == len(objects):
        run.status["contact sheet"] = "skipped (done)"
    else:
        t0 = time.perf_counter()
        _contact_sheet(run, groups, objects, view_files, hyps, n_key_views)
        run.add("contact sheet", time.perf_counter() - t0)
        run.finish("contact_sheet", ckey, ["index.html"])
        run.status["contact sheet"] = f"{len(objects)} objects"

    total = time.perf_counter() - t_start
    result = BuildResult(run.out, index, groups, hyps, failures, dict(run.seconds), dict(run.status), peak_rss_mb())
    _report(run, result, total)
    return result


def _key_view_files(run: _Run) -> dict | None:
    """{object id: [key view file names]} of OUT/keyviews, or None when a listed image is gone."""
    listing = run.out / "keyviews" / "keyviews.json"
    if not listing.is_file():
        return None
    files = _read_json_object(listing)
    names = [name for value in files.values() for name in (value if isinstance(value, list) else [None])]
    if not all(isinstance(name, str) and (run.out / "keyviews" / name).is_file() for name in names):
        return None
    return files


def _check_same_scene(run: _Run, scene: Scene, overwrite: bool) -> None:
    """A build folder holds one scene: another one replaces it only with overwrite, and then the
    query and eval results of the old one go with it. The same scene file with other content (a
    retrained PLY) is the same scene, but its old query and eval results go too (their Gaussian
    ids are the old ones). A scene made in memory is told by its content alone."""
    recorded = run.out / "scene.json"
    old_key = run.manifest.get("gaussians_key")  # query and eval results hold Gaussian ids: the cameras do not matter
    scene_key = scene.gaussians_fingerprint()
    run.manifest["gaussians_key"] = scene_key
    if not recorded.is_file():
        return
    old = _read_json_object(recorded).get("path")
    new = scene.source.get("path") or "scene"
    same_source = not isinstance(old, str) or old == new or Path(old).resolve() == Path(new).resolve()
    same_content = old_key in (None, scene_key)  # builds that recorded no key: nothing to compare
    if same_source and same_content:
        return
    if not same_source or not scene.source:
        if not overwrite:
            raise PipelineError(f"{run.out}: holds the build of another scene ({old}); choose another output folder, "
                                "or pass overwrite=True to replace it")  # fmt: skip
        run.log(f"{run.out}: replacing the build of {old}")
    else:
        run.log(f"{run.out}: {new} changed since the last build; its old query and eval results are removed")
    for stale in [run.out / "queries", *run.out.glob("eval_*.json")]:
        if stale.exists() and stale.name not in run.manifest.get("foreign", ()):
            shutil.rmtree(stale) if stale.is_dir() else stale.unlink()


def _record_scene(run: _Run, scene: Scene, scene_key: str) -> None:
    """scene.json, so that query / edit / eval reopen the scene; a scene made in memory is
    written into the folder (scene/point_cloud.ply, scene/cameras.json) first."""
    source = dict(scene.source)
    if not source:
        if not run.done("scene", run.key("scene", scene=scene_key)):
            _save_scene_files(run.clear("scene"), scene.gaussians, scene.cameras)
            run.finish("scene", run.key("scene", scene=scene_key), ["scene/point_cloud.ply", "scene/cameras.json"])
        source = dict(_IN_FOLDER_SCENE)
    _write_json(run.path("scene.json"), source)


# scene.json of a scene written into the output folder (scene/), as _save_scene_files writes it
_IN_FOLDER_SCENE = dict(path="scene", iteration=None, ply=None, images=None, scale=None)


def _save_scene_files(folder: Path, gaussians: Gaussians, cameras, overwrite: bool = False) -> None:
    """folder/point_cloud.ply and folder/cameras.json: a scene made in memory, as load_scene
    reads a folder back."""
    save_ply(folder / "point_cloud.ply", gaussians, overwrite=overwrite)
    save_gs_cameras_json(folder / "cameras.json", cameras, overwrite=overwrite)


def _keyviews_stage(run: _Run, scene: Scene, groups, labels, objects: list, n: int, max_side: int) -> None:
    from .semantics.keyviews import key_view_images

    t0 = time.perf_counter()
    folder = run.clear("keyviews")
    rows = [groups.index_of(o) for o in objects]
    needed = sorted({int(v) for o in rows for v in groups.key_views(o, n)})
    with run.progress("key views", len(needed)) as bar:

        def image(v: int) -> np.ndarray:
            out = scene.image(v)
            bar.update()
            return out

        made = key_view_images(groups, image, labels.__getitem__, n, objects=objects, max_side=max_side, encode="jpeg")
    files = {}
    for oid, images in made.items():
        names = []
        for k, data in enumerate(images):
            name = f"{oid}_{k}.jpg"
            write_atomically(folder / name, lambda f, d=data: f.write(d), overwrite=True)
            names.append(name)
        files[oid] = names
    _write_json(folder / "keyviews.json", files)
    run.add("key views", time.perf_counter() - t0)
    run.status["key views"] = f"{len(needed)} views read, {sum(map(len, files.values()))} images"


def _hypotheses_stage(run, groups, objects, view_files, kkey, vlm, hypotheses, n_nouns, workers, allow_missing):
    """(hypotheses {object: nouns}, failures, stage key)."""
    from .semantics.hypotheses import HypothesisError, ask_hypotheses, load_hypotheses, save_hypotheses
    from .semantics.vlm import VLMCache, vlm_name

    if vlm is not None and hypotheses is not None:
        raise PipelineError("give a VLM or a hypotheses file, not both")
    if vlm is None and hypotheses is None:
        raise PipelineError("no hypotheses: give a VLM (--vlm-url / --vlm-model, or EXTRINSPLAT_VLM_* in the environment) "
                            "or a hypotheses file (--hypotheses)")  # fmt: skip
    out_file = run.out / "hypotheses.json"
    if hypotheses is not None:
        t0 = time.perf_counter()
        hyps = _given_hypotheses(hypotheses, groups, allow_missing, run.log)
        _check_missing(hyps, objects, allow_missing, "the hypotheses file")  # on every run, done or not
        # keyed by the nouns themselves (not the file's bytes: given back, OUT/hypotheses.json is
        # the same nouns in this build's layout) and by the objects they must cover
        key = run.key("hypotheses", given=hyps, ids=list(groups.object_ids), objects=objects)
        if run.done("hypotheses", key):
            run.check_not_edited("hypotheses.json", given=None if isinstance(hypotheses, Mapping) else hypotheses, fate="would be ignored")
            run.status["hypotheses"] = "skipped (done)"
            return load_hypotheses(out_file), [], key
        run.check_not_edited("hypotheses.json", given=None if isinstance(hypotheses, Mapping) else hypotheses)
        save_hypotheses(out_file, hyps, overwrite=True)
        run.record_written("hypotheses.json")
        run.add("I/O", time.perf_counter() - t0)
        run.finish("hypotheses", key, ["hypotheses.json"], source="file", objects=len(hyps))
        run.status["hypotheses"] = f"{len(hyps)} objects from the file"
        return hyps, [], key
    from .semantics.hypotheses import make_prompt

    prompt = make_prompt(n_nouns)
    key = run.key("hypotheses", keyviews=kkey, model=vlm_name(vlm), url=getattr(vlm, "base_url", None), prompt=prompt,
                  allow_missing=allow_missing)  # fmt: skip
    # a stage that indexed some objects without nouns (allow_missing) asks for those again
    if run.done("hypotheses", key) and not run.info("hypotheses").get("failed"):
        run.check_not_edited("hypotheses.json", fate="would be ignored")
        run.status["hypotheses"] = "skipped (done)"
        return load_hypotheses(out_file), [], key
    run.forget("hypotheses")
    run.check_not_edited("hypotheses.json")  # before asking: the answers would replace the edits
    t0 = time.perf_counter()
    cache = VLMCache(run.path("vlm_cache"))
    folder = run.out / "keyviews"

    def images(oid: str) -> list[bytes]:
        return [(folder / name).read_bytes() for name in view_files.get(oid, [])]

    hyps, failures = {}, []
    batch = max(1, 4 * workers)
    with run.progress("VLM", len(objects)) as bar:
        for start in range(0, len(objects), batch):
            part = objects[start : start + batch]
            answer = ask_hypotheses(part, vlm, images, n_nouns, prompt=prompt, cache=cache, max_workers=workers)
            hyps.update(answer.hypotheses)
            failures.extend(answer.failures)
            bar.update(len(part))
    run.add("VLM", time.perf_counter() - t0)
    failures_file = run.path("hypotheses_failures.json")
    if not failures and failures_file.is_file():  # from an earlier run whose failures are answered now
        failures_file.unlink()
    if failures:
        _write_json(failures_file, [f.__dict__ for f in failures])
        first = failures[0]
        if not hyps:  # allow_missing indexes some objects without nouns, not all of them
            run.forget("hypotheses")
            raise PipelineError(
                f"hypotheses: the VLM answered for none of the {len(objects)} objects (first: {first.object_id}: "
                f"{first.error}); check the server and the model, then run again"
            )
        if not allow_missing:
            run.forget("hypotheses")
            raise PipelineError(
                f"hypotheses: {len(failures)} of {len(objects)} objects failed (first: {first.object_id}: {first.error}); "
                f"the answers so far are cached in {run.out / 'vlm_cache'}: run again to ask only for the rest, "
                "or pass --allow-missing to index without them"
            )
    try:
        save_hypotheses(out_file, hyps, overwrite=True)
    except HypothesisError as e:
        raise PipelineError(str(e)) from None
    run.record_written("hypotheses.json")
    run.finish("hypotheses", key, ["hypotheses.json"], source=vlm_name(vlm), objects=len(hyps), failed=len(failures))
    run.status["hypotheses"] = f"{len(hyps)} objects from {vlm_name(vlm)}, {len(failures)} failed, {len(cache)} answers cached"
    return hyps, failures, key


def _given_hypotheses(hypotheses, groups, allow_missing: bool, log) -> dict:
    """The nouns given as a mapping or a file, for the objects of these groups. Ids of objects
    the groups do not hold (a coarser --scale or fewer --views can lose small ones) are an
    error, or with allow_missing left out with a note."""
    from .semantics.hypotheses import load_hypotheses, validate_hypotheses

    if isinstance(hypotheses, Mapping):
        hyps, where = validate_hypotheses(hypotheses, "hypotheses"), "hypotheses"
    else:
        path = Path(hypotheses)
        if not path.is_file():
            raise PipelineError(f"{path}: no such hypotheses file")
        hyps, where = load_hypotheses(path), str(path)
    known = set(groups.object_ids)
    unknown = [oid for oid in hyps if oid not in known]
    if unknown and not allow_missing:
        validate_hypotheses(hyps, where, groups.object_ids)  # its error names them
    if unknown:
        log(f"hypotheses: {len(unknown)} ids of {where} are no objects of this build, left out: {', '.join(unknown[:8])}")
    return {oid: nouns for oid, nouns in hyps.items() if oid not in unknown}


def _check_missing(hyps: dict, objects: list, allow_missing: bool, where: str) -> None:
    missing = [o for o in objects if o not in hyps]
    if missing and not allow_missing:
        shown = ", ".join(missing[:8]) + (" ..." if len(missing) > 8 else "")
        raise PipelineError(f"{where} has no nouns for {len(missing)} of {len(objects)} objects ({shown}); "
                            "add them (see contact_sheet / index.html for what they are) or pass --allow-missing")  # fmt: skip


def _contact_sheet(run: _Run, groups, objects: list, view_files: dict, hyps: dict, n_key_views: int) -> None:
    from .contact_sheet import SheetObject, write_contact_sheet

    run.clear("contact_sheet")
    run.path("index.html")
    sizes = groups.sizes()
    rows = []
    for oid in objects:
        o = groups.index_of(oid)
        names = tuple(groups.view_names[v] for v in groups.key_views(o, n_key_views))
        rows.append(SheetObject(oid, int(groups.levels[o]), int(sizes[o]), tuple(hyps.get(oid, ())),
                                tuple(run.out / "keyviews" / f for f in view_files.get(oid, [])), names))  # fmt: skip
    write_contact_sheet(run.out, rows)


# =============================================================================================
# The report

REPORT_ORDER = ("masks (SAM)", "association", "matching (contributions)", "grouping + neutral points", "key views",
                "VLM", "encoding", "contact sheet", "I/O")  # fmt: skip


def _report(run: _Run, result: BuildResult, total: float) -> None:
    steps = {k: result.seconds.get(k, 0.0) for k in REPORT_ORDER if k in result.seconds}
    other = total - sum(steps.values())
    report = {"seconds": steps, "other": max(0.0, other), "total": total, "peak_rss_mb": result.peak_rss_mb,
              "status": result.status}  # fmt: skip
    _write_json(run.path("timings.json"), report)
    for line in format_report(report):
        run.log(line)


def format_report(report: dict) -> list[str]:
    """The lines of the printed timing table (from timings.json's content)."""
    total = report["total"] or 1e-9
    lines = [f"{'step':<28} {'seconds':>9} {'share':>6}"]
    for step, s in report["seconds"].items():
        lines.append(f"{step:<28} {s:>9.2f} {100 * s / total:>5.1f}%")
    lines.append(f"{'other':<28} {report['other']:>9.2f} {100 * report['other'] / total:>5.1f}%")
    lines.append(f"{'total':<28} {report['total']:>9.2f}")
    lines.append(f"peak memory {report['peak_rss_mb']:.0f} MiB")
    for stage, what in report.get("status", {}).items():
        lines.append(f"  {stage}: {what}")
    return lines


# =============================================================================================
# Reading a built folder


@dataclass
class BuiltIndex:
    """An output folder of build_scene_index opened for queries: the index, its encoder and
    the scene (loaded on first use)."""

    out_dir: Path
    index: Any
    encoder: Any
    _scene: Scene | None = None

    @property
    def scene(self) -> Scene:
        if self._scene is None:
            scene = reopen_scene(self.out_dir)
            self.index.check_scene(scene.gaussians)  # kept only once it is known to be the indexed one
            self._scene = scene
        return self._scene


def open_built(out_dir, encoder=None) -> BuiltIndex:
    """Open an output folder: index.npz and the encoder described in encoder.json (or the one
    given)."""
    from .index import load_index

    out_dir = Path(out_dir)
    if not (out_dir / "index.npz").is_file():
        raise PipelineError(f"{out_dir}: no index.npz; build it first (extrinsplat build SCENE --out {out_dir})")
    index = load_index(out_dir / "index.npz")
    if encoder is None:
        spec_path = out_dir / "encoder.json"
        spec = _read_json_object(spec_path) if spec_path.is_file() else {"kind": "minilm"}
        try:
            encoder = make_encoder(spec)
        except (KeyError, TypeError, ValueError) as e:
            raise PipelineError(f"{spec_path}: cannot make the encoder it describes ({e})") from None
    return BuiltIndex(out_dir, index, encoder)
