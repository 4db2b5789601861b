"""The masks stage of a build: the label images that grouping lifts.

They come from a label folder, from images given in memory, or from SAM, associated across views:

    label folder   read in place (checked; files at the unscaled cameras' size are resized)
    in memory      written to OUT/masks/level<k>/
    SAM            automatic masks per view in OUT/masks_sam/ (one file per view, so a stopped run
                   resumes at the next view), associated across the views through the scene
                   (masks.association) into OUT/masks/level<k>/

With a Dask client the automatic masks are made on its workers, one task per view: each worker
process loads the ONNX model once (`worker_sam`) and reads the photos itself; the label images
come back to the client, which writes OUT/masks_sam/ as they arrive. The association stays on
the client: it visits the views one after another, each view matched against the objects that
the views before it built.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import io
import os
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from extrinsplat.build.cluster import map_unordered
from extrinsplat.build.errors import PipelineError
from extrinsplat.build.manifest import _Run, file_stat
from extrinsplat.build.scene import Scene, original_cameras
from extrinsplat.io.files import write_atomically
from extrinsplat.io.labels import LabelFormatError, load_label_folders, save_label_images
from extrinsplat.io.views import mask_getter, resolve_views
from extrinsplat.masks.association import associate_masks
from extrinsplat.masks.auto import AutoMaskSettings, generate_label_images
from extrinsplat.masks.sam import SamOnnx, load_sam


class _ResizedLabels(Sequence):
    """Label images read at their files' size and resized (nearest) to the cameras' size."""

    def __init__(self, source, cameras: list):
        self.source, self.cameras = source, cameras

    def __len__(self):
        return len(self.source)

    def __getitem__(self, v):
        cam = self.cameras[v]
        labels = self.source[v]
        return np.stack([cv2.resize(lv, (cam.width, cam.height), interpolation=cv2.INTER_NEAREST) for lv in labels])


def _label_folder_source(
    folder, cameras: list, unscaled: list | None, allow_missing: bool, used: Sequence[int], log: Callable[[str], None]
):
    """The label source of a folder for `cameras`; files at the unscaled cameras' size are resized.

    Only the views used (indices) need label files, unless allow_missing; the loader's warnings go
    to the build's log.
    """
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            source = load_label_folders(folder, cameras, allow_missing=True)
        except LabelFormatError as first:
            if unscaled is None or "label image is" not in str(first):
                raise
            try:
                source = _ResizedLabels(load_label_folders(folder, unscaled, allow_missing=True), cameras)
            except LabelFormatError:
                raise first from None
    inner = source.source if isinstance(source, _ResizedLabels) else source
    names = {cameras[v].name for v in used}
    missing = [name for name in inner.missing if name in names]
    if missing and not allow_missing:
        shown = ", ".join(missing[:10]) + (" ..." if len(missing) > 10 else "")
        raise PipelineError(
            f"{folder}: no label file for {len(missing)} of the {len(names)} views used: {shown} "
            "(pass allow_missing=True to use empty labels for them)"
        )
    for warning in caught:
        log(f"masks: {warning.message}")
    return source


def _label_files_stat(source) -> list:
    inner = source.source if isinstance(source, _ResizedLabels) else source
    return [[file_stat(p) if p is not None else None for p in files] for files in inner.files]


def _is_path_like(x: Any) -> bool:
    """A path, or a non-empty list or tuple of paths (a label folder per level)."""
    if isinstance(x, (str, os.PathLike)):
        return True
    return isinstance(x, (list, tuple)) and bool(x) and all(isinstance(p, (str, os.PathLike)) for p in x)


def masks_stage(
    run: _Run,
    scene: Scene,
    scene_key: str,
    masks: Any,
    sam: tuple | SamOnnx | None,
    sam_settings: AutoMaskSettings | None,
    views: int | Sequence[int] | None,
    allow_missing: bool,
    client: Any = None,
) -> tuple[Any, str]:
    """The label images of the build: a label folder, label images in memory, or SAM masks.

    Parameters
    ----------
    run : _Run
        The build.
    scene : Scene
        The scene.
    scene_key : str
        Its fingerprint.
    masks : path, list of paths, sequence or callable, or None
        A label folder (or one folder per level), checked and read in place; or per-view (L, H, W)
        label images in memory, written to OUT/masks/.
    sam : (encoder ONNX, decoder ONNX), SamOnnx or None
        SAM model files for automatic masks (see `sam_masks_stage`), when `masks` is None.
    sam_settings : AutoMaskSettings or None
        The automatic masks' settings (default AutoMaskSettings()).
    views : None, int or sequence of int
        The views used (see io.views.resolve_views): only they need label files.
    allow_missing : bool
        Views used without a label file get empty labels.
    client : distributed.Client, optional
        Make the SAM masks on this Dask cluster (the same label images; see `sam_masks_stage`).

    Returns
    -------
    labels : LabelSource
        Per view (L, H, W) int32 label images at the cameras' size.
    key : str
        The masks' key (the groups stage's key includes it).

    Raises
    ------
    PipelineError
        When both or neither of `masks` and `sam` are given, or label files are missing.
    """
    cams = scene.cameras
    if masks is not None and sam is not None:
        raise PipelineError("give masks (a label folder) or SAM model files, not both")
    if masks is None and sam is None:
        raise PipelineError("no masks: give a label folder (--masks) or SAM ONNX files (--sam-encoder, --sam-decoder)")
    if masks is None:
        return sam_masks_stage(run, scene, scene_key, sam, sam_settings, views, client)
    t0 = time.perf_counter()
    if _is_path_like(masks):
        used = resolve_views(views, len(cams))
        source = _label_folder_source(masks, cams, original_cameras(scene), allow_missing, used, run.log)
        folders = [masks] if isinstance(masks, (str, os.PathLike)) else masks
        key = run.key(
            "masks",
            folder=[str(Path(p).resolve()) for p in folders],
            files=_label_files_stat(source),
            cameras=scene_key,
        )
        run.add("I/O", time.perf_counter() - t0)
        run.status["masks"] = "label folder"
        run.finish("masks", key, [], source="folder", levels=getattr(source, "n_levels", None))
        return source, key
    # in memory: a sequence or callable of per-view label images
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


def sam_masks_stage(
    run: _Run,
    scene: Scene,
    scene_key: str,
    sam: tuple | SamOnnx,
    sam_settings: AutoMaskSettings | None,
    views: int | Sequence[int] | None,
    client: Any = None,
) -> tuple[Any, str]:
    """Automatic SAM masks per view (OUT/masks_sam/), associated across views (OUT/masks/).

    The per-view masks are kept one file per view, so a run that stopped resumes at the next view,
    and views added later (another `views`) reuse those already made. They are started over when
    the model files, the settings, the photos or the camera sizes change (OUT/masks_sam/key.txt).

    Parameters
    ----------
    run : _Run
        The build.
    scene : Scene
        The scene (its photos are segmented).
    scene_key : str
        Its fingerprint.
    sam : (encoder ONNX, decoder ONNX) or SamOnnx
        The SAM-family model.
    sam_settings : AutoMaskSettings or None
        The automatic masks' settings (default AutoMaskSettings()).
    views : None, int or sequence of int
        The views segmented and associated.
    client : distributed.Client, optional
        Segment the views on this Dask cluster, one task per view: each worker loads the model
        once from its files (the paths must be readable there, as must the photos) with the
        onnxruntime providers and threads of `sam`, so the label images are those of the
        plain build. The association stays here (it is sequential: each view is matched
        against the objects of the views before it).

    Returns
    -------
    labels : LabelSource
        The associated, scene-wide label images (views not used have none: empty labels).
    key : str
        The association's key.

    Raises
    ------
    PipelineError
        When `sam` is not two files.
    """
    cams = scene.cameras
    settings = sam_settings or AutoMaskSettings()
    model_files = [sam.encoder_path, sam.decoder_path] if isinstance(sam, SamOnnx) else list(sam)
    if len(model_files) != 2:
        raise PipelineError("sam: give (encoder ONNX file, decoder ONNX file)")
    used = [int(v) for v in resolve_views(views, len(cams))]
    files_key = run.key(
        "sam files",
        models=[file_stat(p) for p in model_files],
        settings=settings.__dict__,
        images=scene.images_fingerprint(),
        sizes=[(c.width, c.height) for c in cams],
    )
    sam_key = run.key("sam", files=files_key, views=used)
    local_dir = run.out / "masks_sam"
    if not run.done("sam", sam_key):
        t0 = time.perf_counter()
        stamp = local_dir / "key.txt"
        if not (stamp.is_file() and stamp.read_text() == files_key):  # files of other settings: start over
            run.clear("masks_sam")
            write_atomically(stamp, lambda f: f.write(files_key.encode()), overwrite=True)
        todo = [v for v in used if not (local_dir / f"{cams[v].name}.npy").is_file()]
        with run.progress("masks (SAM)", len(used)) as bar:
            bar.set(len(used) - len(todo))
            if client is not None:
                spec = sam_spec(sam if isinstance(sam, SamOnnx) else model_files)
                photos = dataclasses.replace(scene, gaussians=None)  # the workers need the photos only
                with contextlib.closing(
                    map_unordered(client, _sam_view_task, todo, shared=(photos, spec, settings), name="sam-masks")
                ) as done:
                    for v, labels in done:
                        _save_npy(local_dir / f"{cams[v].name}.npy", labels)
                        bar.update()
            else:
                model = sam if isinstance(sam, SamOnnx) else load_sam(*model_files)
                for v in todo:
                    labels = generate_label_images(model, scene.image(v), settings)
                    _save_npy(local_dir / f"{cams[v].name}.npy", labels)
                    bar.update()
        run.add("masks (SAM)", time.perf_counter() - t0)
        run.finish("sam", sam_key, ["masks_sam"], views=len(used))
        run.status["masks (SAM)"] = f"{len(todo)} views"
    else:
        run.status["masks (SAM)"] = "skipped (done)"
    key = _association_stage(run, scene, scene_key, sam_key, used)
    return load_label_folders(run.out / "masks", cams, allow_missing=True), key


def sam_spec(sam: SamOnnx | Sequence) -> tuple:
    """What a worker loads a SAM model from: its files, their sizes and times, providers, threads.

    Parameters
    ----------
    sam : SamOnnx or (encoder ONNX, decoder ONNX)
        A loaded model (its files and onnxruntime options are read from it) or its two files
        (loaded as `load_sam` loads them).

    Returns
    -------
    tuple
        ``(encoder path, decoder path, stats, providers, threads)``, hashable: the key of
        `worker_sam`'s cache (a file replaced under the same path is loaded again).
    """
    if isinstance(sam, SamOnnx):
        paths = (str(sam.encoder_path), str(sam.decoder_path))
        providers = tuple(sam.encoder.get_providers())
        threads = int(sam.encoder.get_session_options().intra_op_num_threads) or None
    else:
        paths, providers, threads = tuple(str(p) for p in sam), None, None
    stats = tuple((os.stat(p).st_size, os.stat(p).st_mtime_ns) for p in paths)
    return (*paths, stats, providers, threads)


@functools.lru_cache(maxsize=2)
def worker_sam(encoder: str, decoder: str, stats: tuple, providers: tuple | None, threads: int | None) -> SamOnnx:
    """The SAM model of `sam_spec`'s key, loaded once per process (a Dask worker's cache).

    Parameters
    ----------
    encoder, decoder : str
        The ONNX files.
    stats : tuple
        Their (size, mtime_ns): part of the cache key only.
    providers : tuple of str or None
        onnxruntime execution providers (None: the CPU).
    threads : int or None
        onnxruntime intra-op threads (None: onnxruntime's default).

    Returns
    -------
    SamOnnx
        The model, shared by every later task of this process with the same key.
    """
    return load_sam(encoder, decoder, providers=list(providers) if providers else None, threads=threads)


def _sam_view_task(photos: Scene, spec: tuple, settings: AutoMaskSettings, v: int) -> tuple[int, np.ndarray]:
    """On a worker: the automatic label images (3, H, W) of view v, from the photo's file."""
    return v, generate_label_images(worker_sam(*spec), photos.image(v), settings)


def _association_stage(run: _Run, scene: Scene, scene_key: str, sam_key: str, used: list[int]) -> str:
    """Associate OUT/masks_sam/ across the views through the scene into OUT/masks/; its key."""
    cams = scene.cameras
    local_dir = run.out / "masks_sam"

    def local(v: int) -> np.ndarray:
        path = local_dir / f"{cams[v].name}.npy"
        if path.is_file():
            return np.load(path, allow_pickle=False)
        return np.zeros((3, cams[v].height, cams[v].width), np.int32)

    key = run.key("association", sam=sam_key, scene=scene_key, views=used)
    if run.done("association", key):
        run.status["association"] = "skipped (done)"
        return key
    t0 = time.perf_counter()
    result = associate_masks(scene.gaussians, cams, lambda v, cam: local(v), views=used)
    run.add("association", time.perf_counter() - t0)
    t0 = time.perf_counter()
    folder = run.clear("masks")
    save_label_images(folder, result, cams, overwrite=True, preview=False)
    run.add("I/O", time.perf_counter() - t0)
    run.finish("association", key, ["masks"], objects=[int(n) for n in result.n_objects])
    run.status["association"] = "objects per level " + ", ".join(str(int(n)) for n in result.n_objects)
    return key


def _save_npy(path: Path, array: np.ndarray) -> None:
    buffer = io.BytesIO()
    np.save(buffer, np.ascontiguousarray(array, np.int32), allow_pickle=False)
    write_atomically(path, lambda f: f.write(buffer.getvalue()), overwrite=True)
