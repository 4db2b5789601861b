"""Label images users already have: per-view id images in folders, read lazily per camera.

    source = load_label_folders("scene/object_mask", cameras)           # one level
    source = load_label_folders(["masks/l0", "masks/l1", "masks/l2"], cameras)
    source = load_label_folders("masks", cameras)      # masks/level0, masks/level1, ... subfolders
    labels = source[3]                                  # (L, H, W) int32 of cameras[3]
    save_label_images("out", labels_per_view, cameras)  # out/<name>.png, or out/level<k>/<name>.png
                                                        # and out/preview/<name>.png

Accepted files (one per view and level, named by the camera's image stem, e.g. frame_0001.png
for frame_0001.jpg):
  .png  greyscale 8- or 16-bit, or palette (the palette index is the id), the value is the id;
        an RGB file is accepted only when its three channels are equal (greyscale saved as RGB).
        Gaussian Grouping's object_mask/*.png is this format.
  .npy  an integer (H, W) array, or (L, H, W) holding every level when a single folder is given;
        read with allow_pickle=False.
0 = no object. Ids must be the same object in every view (tracked or associated masks).
Malformed input raises LabelFormatError (a ValueError) naming the file and the problem.
"""

from __future__ import annotations

import io
import os
import re
import warnings
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from ..fileio import save_png, write_atomically

SUFFIXES = (".png", ".npy")
PREVIEW_DIR = "preview"


class LabelFormatError(ValueError):
    """A label file or folder that cannot be used, with the file and the problem."""


# -- reading one file -------------------------------------------------------------------------


def label_file_shape(path: str | os.PathLike) -> tuple[int, ...]:
    """(H, W) or, for a .npy, its full shape, read from the header only."""
    path = Path(path)
    if path.suffix.lower() == ".npy":
        try:
            return tuple(np.load(path, mmap_mode="r", allow_pickle=False).shape)
        except Exception as error:
            raise LabelFormatError(f"{path}: not a readable .npy array ({error})") from None
    from PIL import Image

    try:
        with Image.open(path) as img:
            kind, shape = img.format, (img.height, img.width)
    except Exception as error:
        raise LabelFormatError(f"{path}: not a readable PNG ({error})") from None
    _check_png(path, kind)
    return shape


def _check_png(path: Path, kind: str | None) -> None:
    """A label file named .png must be a PNG (PIL's format): a lossy one turns ids into others."""
    if kind != "PNG":
        raise LabelFormatError(f"{path}: a {kind} file, not a PNG: label images must be lossless (PNG or .npy), "
                               "or compression turns ids into others")  # fmt: skip


def read_label_image(path: str | os.PathLike) -> np.ndarray:
    """One label file -> int32 ids, (H, W) (or (L, H, W) for a multi-level .npy)."""
    path = Path(path)
    raw = _read_npy(path) if path.suffix.lower() == ".npy" else _read_png(path)
    if raw.dtype == bool:
        raw = raw.astype(np.uint8)
    if not np.issubdtype(raw.dtype, np.integer):
        raise LabelFormatError(f"{path}: label ids must be integers, got dtype {raw.dtype}")
    if raw.size and raw.min() < 0:
        raise LabelFormatError(f"{path}: label ids must be >= 0 (0 = no object), found {int(raw.min())}")
    if raw.size and int(raw.max()) > np.iinfo(np.int32).max:
        raise LabelFormatError(f"{path}: label id {int(raw.max())} does not fit in int32")
    return raw.astype(np.int32)


def _read_npy(path: Path) -> np.ndarray:
    try:
        array = np.load(path, allow_pickle=False)
    except Exception as error:
        raise LabelFormatError(f"{path}: not a readable .npy array without pickles ({error})") from None
    if array.ndim not in (2, 3):
        raise LabelFormatError(f"{path}: expected an (H, W) or (L, H, W) array, got shape {array.shape}")
    return array


def _read_png(path: Path) -> np.ndarray:
    from PIL import Image

    try:
        with Image.open(path) as img:
            mode, kind = img.mode, img.format
            if kind == "PNG" and mode == "P":  # palette: the index is the id
                return np.asarray(img)
    except Exception as error:
        raise LabelFormatError(f"{path}: not a readable image ({error})") from None
    _check_png(path, kind)
    data = np.fromfile(path, np.uint8)
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)  # keeps 16-bit values
    if image is None:
        raise LabelFormatError(f"{path}: OpenCV cannot decode it")
    if image.ndim == 3:
        if image.shape[2] == 4 or not (np.array_equal(image[..., 0], image[..., 1]) and np.array_equal(image[..., 0], image[..., 2])):
            raise LabelFormatError(
                f"{path}: a colour ({mode}) PNG; label images need one id per pixel: greyscale 8/16-bit or palette PNG, "
                "or .npy (convert colour-coded masks to ids first)"
            )
        image = image[..., 0]
    return image


# -- folders ----------------------------------------------------------------------------------


def _natural_key(text: str):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", text)]


def _label_files(folder: Path) -> dict[str, Path]:
    """stem -> file for the label files directly in folder; LabelFormatError on a repeated stem."""
    files: dict[str, Path] = {}
    try:
        entries = sorted(folder.iterdir())
    except OSError as error:
        raise LabelFormatError(f"{folder}: cannot list the folder ({error.strerror or error})") from None
    for p in entries:
        if p.is_file() and p.suffix.lower() in SUFFIXES and not p.name.startswith("."):
            if p.stem in files:
                raise LabelFormatError(f"{folder}: two label files for view {p.stem!r}: {files[p.stem].name} and {p.name}")
            files[p.stem] = p
    return files


def level_folders(levels) -> list[Path]:
    """The folder of each level: a list is taken as given; one folder is one level when it holds
    label files, else its `object_mask` subfolder is read by these rules, else its `level<k>`
    subfolders are the levels in order of k."""
    if isinstance(levels, (str, os.PathLike)):
        folder = Path(levels)
        if not folder.is_dir():
            raise LabelFormatError(f"{folder}: no such folder")
        if _label_files(folder):
            return [folder]
        if (folder / "object_mask").is_dir():
            return level_folders(folder / "object_mask")  # its files, or its level<k>/
        subs = [p for p in folder.iterdir() if p.is_dir() and re.fullmatch(r"level\d+", p.name)]
        if not subs:
            raise LabelFormatError(f"{folder}: no .png/.npy label files, no object_mask/ and no level<k>/ subfolders")
        subs = sorted(subs, key=lambda p: int(p.name[5:]))
        numbers = [int(p.name[5:]) for p in subs]
        if numbers != list(range(len(subs))):
            raise LabelFormatError(f"{folder}: level subfolders must be level0, level1, ... without gaps, found {[p.name for p in subs]}")
        return subs
    folders = [Path(p) for p in levels]
    if not folders:
        raise LabelFormatError("levels: give at least one folder")
    for f in folders:
        if not f.is_dir():
            raise LabelFormatError(f"{f}: no such folder")
    return folders


class LabelSource(Sequence):
    """Label images of a list of cameras, read on access: item v is the (L, H, W) int32 labels
    of camera v. Built by load_label_folders, which has checked that every file exists (or is
    allowed to be missing) and has the camera's size.

    files       per camera, per level: the Path, or None for a missing view (all zeros)
    names       camera names, in the cameras' order
    sizes       per camera (H, W)
    n_levels    L
    missing     names of cameras without label files (all zeros when allowed)
    extra       label file stems that match no camera (ignored)
    """

    def __init__(self, files, names, sizes, n_levels, missing=(), extra=()):
        self.files = [tuple(f) for f in files]
        self.names = tuple(names)
        self.sizes = [tuple(s) for s in sizes]
        self.n_levels = int(n_levels)
        self.missing = tuple(missing)
        self.extra = tuple(extra)

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, v):
        if isinstance(v, slice):
            return [self[i] for i in range(*v.indices(len(self)))]
        v = range(len(self))[v]  # IndexError / TypeError as for a list
        h, w = self.sizes[v]
        files = self.files[v]
        if len(files) == 1 and files[0] is not None and files[0].suffix.lower() == ".npy" and self.n_levels > 1:
            labels = read_label_image(files[0])  # one (L, H, W) file holds every level
            return self._checked(labels, files[0], v)
        out = np.zeros((self.n_levels, h, w), np.int32)
        for level, path in enumerate(files):
            if path is not None:
                out[level] = self._checked(read_label_image(path), path, v)
        return out

    def _checked(self, labels: np.ndarray, path: Path, v: int) -> np.ndarray:
        h, w = self.sizes[v]
        expect = (self.n_levels, h, w) if labels.ndim == 3 else (h, w)
        if labels.shape != expect:
            raise LabelFormatError(f"{path}: labels of shape {labels.shape}, camera {self.names[v]!r} needs {expect}")
        return labels

    def __repr__(self) -> str:
        return f"LabelSource({len(self)} views, {self.n_levels} levels, {len(self.missing)} missing, {len(self.extra)} extra)"


def load_label_folders(levels, cameras, *, allow_missing: bool = False, warn_extra: bool = True) -> LabelSource:
    """Match label files to cameras by image name and check their sizes.

    levels: one folder (see level_folders) or a list of folders, one per level.
    cameras: Camera objects (name = image stem, width, height), in the order the labels are wanted.
    allow_missing: a camera without a file gets all-zero labels instead of an error.
    Files that match no camera are listed in .extra (and warned about unless warn_extra=False).
    Sizes are read from the file headers now; pixels are read on access."""
    folders = level_folders(levels)
    by_level = [_label_files(f) for f in folders]
    names = [c.name for c in cameras]
    if len(set(names)) != len(names):
        raise LabelFormatError("cameras: names (image stems) must be unique to match label files")
    multi_npy = len(folders) == 1 and _multi_level_npy(by_level[0])
    n_levels = multi_npy or len(folders)
    known = set(names)
    extra = sorted({s for files in by_level for s in files} - known)
    missing, files, sizes = [], [], []
    for cam in cameras:
        row = [files_of.get(cam.name) for files_of in by_level]
        if any(p is None for p in row):
            where = [str(f) for f, p in zip(folders, row) if p is None]
            missing.append(cam.name)
            if not allow_missing:
                continue
            if not all(p is None for p in row):  # present in some levels only: the rest stays zero
                warnings.warn(f"view {cam.name!r}: no label file in {where}; those levels are empty", stacklevel=2)
        for p in row:
            if p is not None:
                _check_size(p, cam, n_levels if multi_npy else None)
        files.append(row)
        sizes.append((cam.height, cam.width))
    if missing and not allow_missing:
        shown = ", ".join(missing[:10]) + (" ..." if len(missing) > 10 else "")
        raise LabelFormatError(
            f"{', '.join(map(str, folders))}: no label file for {len(missing)} of {len(names)} cameras: {shown} "
            "(pass allow_missing=True to use empty labels for them)"
        )
    if extra and warn_extra:
        warnings.warn(f"{len(extra)} label files match no camera and are ignored: {', '.join(extra[:10])}", stacklevel=2)
    return LabelSource(files, names, sizes, n_levels, missing, extra)


def _multi_level_npy(files: dict[str, Path]) -> int:
    """L when the folder's .npy files hold (L, H, W) arrays, else 0."""
    dims = {p: label_file_shape(p) for p in files.values() if p.suffix.lower() == ".npy"}
    flat = [p for p, shape in dims.items() if len(shape) != 3]
    if flat and len(flat) < len(dims):
        raise LabelFormatError(f"{flat[0]}: shape {dims[flat[0]]}, but other .npy files of the folder hold (L, H, W) levels")
    shapes = {shape[0] for shape in dims.values() if len(shape) == 3}
    if shapes and any(p.suffix.lower() != ".npy" for p in files.values()):
        raise LabelFormatError(f"{next(iter(files.values())).parent}: mixes (L, H, W) .npy files with single-level PNGs")
    if len(shapes) > 1:
        raise LabelFormatError(f"{next(iter(files.values())).parent}: .npy files disagree on the number of levels: {sorted(shapes)}")
    return int(shapes.pop()) if shapes else 0


def _check_size(path: Path, camera, n_levels: int | None) -> None:
    shape = label_file_shape(path)
    expect = (camera.height, camera.width)
    got = shape[-2:] if len(shape) == 3 else shape
    if len(shape) not in (2, 3) or got != expect or (len(shape) == 3 and n_levels and shape[0] != n_levels):
        raise LabelFormatError(
            f"{path}: label image is {shape[-1] if shape else '?'}x{shape[-2] if len(shape) > 1 else '?'} "
            f"(shape {shape}), camera {camera.name!r} is {camera.width}x{camera.height}"
        )


# -- writing ----------------------------------------------------------------------------------


def _checked_ids(labels: np.ndarray) -> tuple[np.ndarray, int]:
    """(H, W) integer ids >= 0 that fit int32 (what read_label_image accepts), and the largest."""
    labels = np.asarray(labels)
    if labels.ndim != 2 or not (np.issubdtype(labels.dtype, np.integer) or labels.dtype == bool):
        raise LabelFormatError(f"label image must be an (H, W) integer array, got {labels.dtype} {labels.shape}")
    if labels.size and labels.min() < 0:
        raise LabelFormatError("label ids must be >= 0")
    top = int(labels.max()) if labels.size else 0
    if top > np.iinfo(np.int32).max:
        raise LabelFormatError(f"label id {top} does not fit in int32")
    return labels, top


def encode_label_png(labels: np.ndarray) -> bytes:
    """(H, W) ids -> PNG bytes: 8-bit when every id <= 255, else 16-bit; ids > 65535 refused."""
    labels, top = _checked_ids(labels)
    if top > 65535:
        raise LabelFormatError(f"label id {top} does not fit a 16-bit PNG; save as .npy (fmt='npy')")
    ok, buffer = cv2.imencode(".png", labels.astype(np.uint8 if top <= 255 else np.uint16))
    if not ok:
        raise LabelFormatError("OpenCV could not encode the label image")
    return buffer.tobytes()


def save_label_image(path, labels: np.ndarray, overwrite: bool = False) -> Path:
    """One (H, W) label image as .png (8/16-bit) or .npy, atomically."""
    path = Path(path)
    if path.suffix.lower() == ".npy":
        buffer = io.BytesIO()
        np.save(buffer, _checked_ids(labels)[0].astype(np.int32), allow_pickle=False)
        data = buffer.getvalue()
    else:
        data = encode_label_png(labels)
    return write_atomically(path, lambda f: f.write(data), overwrite)


def preview_image(labels: np.ndarray, photo: np.ndarray | None = None, opacity: float = 0.55) -> np.ndarray:
    """(L, H, W) labels -> (H, L*W + gaps, 3) float32 picture: each level's ids in distinct colours
    over the photo (float in [0, 1] or uint8, (H, W, 3)), levels side by side."""
    from ..viz import overlay_labels, side_by_side

    labels = np.asarray(labels)
    if labels.ndim == 2:
        labels = labels[None]
    h, w = labels.shape[1:]
    if photo is None:
        base = np.zeros((h, w, 3), np.float32)
    else:
        base = np.asarray(photo)
        base = base.astype(np.float32) / 255.0 if base.dtype == np.uint8 else base.astype(np.float32)
        if base.shape[:2] != (h, w):
            base = cv2.resize(base[..., :3], (w, h), interpolation=cv2.INTER_AREA)
    return side_by_side([overlay_labels(base[..., :3], lab, opacity).astype(np.float32) for lab in labels])


def save_label_images(folder, labels, cameras, *, fmt: str = "png", overwrite: bool = False, preview: bool = True,
                      photos=None) -> list[Path]:  # fmt: skip
    """Write per-view labels the way load_label_folders reads them; returns the paths written.

    labels: a sequence (e.g. a LabelSource) or callable giving (L, H, W) (or (H, W)) ints per camera.
    One level: folder/<name>.<fmt>; L > 1 levels: folder/level<k>/<name>.<fmt>.
    preview: also folder/preview/<name>.png, the levels side by side in colour over the photo
    (photos[v] if given, else the camera's image_path when it exists, else black).
    Nothing is written when any target exists and overwrite is False, and when a view fails (a
    wrong shape, ids that do not fit), the files this call created are removed again."""
    if fmt not in ("png", "npy"):
        raise ValueError(f"fmt must be 'png' or 'npy', got {fmt!r}")
    folder = Path(folder)
    get = labels if callable(labels) else labels.__getitem__
    first = np.asarray(get(0)) if len(cameras) else np.zeros((1, 1, 1))
    n_levels = 1 if first.ndim == 2 else first.shape[0]
    targets = []
    for cam in cameras:
        level_paths = [folder / f"{cam.name}.{fmt}"] if n_levels == 1 else [folder / f"level{k}" / f"{cam.name}.{fmt}" for k in range(n_levels)]
        targets.append((level_paths, folder / PREVIEW_DIR / f"{cam.name}.png" if preview else None))
    if not overwrite:
        taken = [p for paths, prev in targets for p in [*paths, prev] if p is not None and p.exists()]
        if taken:
            raise FileExistsError(f"{taken[0]}: file exists ({len(taken)} targets exist); pass overwrite=True to replace them")
    created: list[Path] = []
    try:
        return _write_views(cameras, targets, first, get, n_levels, overwrite, photos, created)
    except BaseException:
        for p in created:
            p.unlink(missing_ok=True)
        raise


def _write_views(cameras, targets, first, get, n_levels, overwrite, photos, created: list) -> list[Path]:
    """save_label_images' writes; appends each file it creates (it did not exist) to `created`."""
    written = []

    def write(p: Path, save) -> None:
        existed = p.exists()
        written.append(save())
        if not existed:
            created.append(p)

    for v, (cam, (paths, prev)) in enumerate(zip(cameras, targets)):
        lab = np.asarray(first if v == 0 else get(v))
        lab = lab[None] if lab.ndim == 2 else lab
        if lab.shape != (n_levels, cam.height, cam.width):
            raise LabelFormatError(f"labels of view {cam.name!r}: shape {lab.shape}, expected {(n_levels, cam.height, cam.width)}")
        for p, level in zip(paths, lab):
            p.parent.mkdir(parents=True, exist_ok=True)
            write(p, lambda p=p, level=level: save_label_image(p, level, overwrite))
        if prev is not None:
            prev.parent.mkdir(parents=True, exist_ok=True)
            write(prev, lambda: save_png(prev, preview_image(lab, _photo(photos, v, cam)), overwrite))
    return written


def _photo(photos, v, cam):
    if photos is not None:
        return photos(v) if callable(photos) else photos[v]
    if cam.image_path and Path(cam.image_path).is_file():
        from PIL import Image

        with Image.open(cam.image_path) as img:
            return np.asarray(img.convert("RGB"))
    return None
