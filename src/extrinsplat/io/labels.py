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

from extrinsplat.io.files import open_regular, read_bounded, save_png, write_atomically

SUFFIXES = (".png", ".npy")
LABEL_MAX_BYTES = 2 << 30
"""The largest label file read, bytes (a (8, 4096, 4096) int32 .npy takes 512 MiB)."""
LABEL_MAX_PIXELS = 1 << 28
"""The most pixels a label PNG may declare (a PNG header may declare any size)."""
PREVIEW_DIR = "preview"


class LabelFormatError(ValueError):
    """A label file or folder that cannot be used, with the file and the problem."""


# -- reading one file -------------------------------------------------------------------------


def label_file_shape(path: str | os.PathLike) -> tuple[int, ...]:
    """The shape of a label file, read from its header only.

    Parameters
    ----------
    path : str or PathLike
        A .png or .npy label file.

    Returns
    -------
    tuple of int
        (H, W) for a PNG; the array's full shape for a .npy (e.g. (L, H, W)).

    Raises
    ------
    LabelFormatError
        The file cannot be read, or a .png file is not a PNG (a lossy format changes ids).
    """
    path = Path(path)
    f = _open_label(path)
    with f:
        if path.suffix.lower() == ".npy":
            return _npy_header(f, path, os.fstat(f.fileno()).st_size)[0]
        from PIL import Image

        try:
            with Image.open(f) as img:
                kind, shape = img.format, (img.height, img.width)
        except Exception as error:
            raise LabelFormatError(f"{path}: not a readable PNG ({error})") from None
    _check_png(path, kind)
    return shape


def _open_label(path: Path):
    """The label file open for reading: a regular file within LABEL_MAX_BYTES (LabelFormatError otherwise)."""
    try:
        return open_regular(path, LABEL_MAX_BYTES, "label file")
    except OSError as error:
        raise LabelFormatError(f"{path}: cannot read it ({error.strerror or error})") from None
    except ValueError as error:
        raise LabelFormatError(str(error)) from None


def _npy_header(f, path: Path, size: int) -> tuple[tuple[int, ...], np.dtype]:
    """Shape and dtype of the .npy file open at its start, checked against the bytes it holds.

    numpy would allocate whatever a header declares before reading; a header declaring more (or
    less) than the file holds is refused here.
    """
    try:
        version = np.lib.format.read_magic(f)
        read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, _fortran, dtype = read_header(f)
    except Exception as error:
        raise LabelFormatError(f"{path}: not a readable .npy array ({error})") from None
    if dtype.hasobject:
        raise LabelFormatError(f"{path}: not a readable .npy array without pickles (it holds Python objects)")
    declared, held = int(np.prod(shape, dtype=object)) * dtype.itemsize, size - f.tell()
    if declared != held:
        raise LabelFormatError(
            f"{path}: damaged .npy: declares shape {shape} {dtype} ({declared:,} bytes) but holds {held:,} bytes"
        )
    return tuple(shape), dtype


def _check_png(path: Path, kind: str | None) -> None:
    """A label file named .png must be a PNG (PIL's format): a lossy one turns ids into others."""
    if kind != "PNG":
        raise LabelFormatError(
            f"{path}: a {kind} file, not a PNG: label images must be lossless (PNG or .npy), "
            "or compression turns ids into others"
        )


def read_label_image(path: str | os.PathLike) -> np.ndarray:
    """Read one label file.

    Parameters
    ----------
    path : str or PathLike
        A .png (greyscale 8/16-bit, palette, or RGB with equal channels) or .npy (integer or
        bool array, read without pickles) file; 0 = no object.

    Returns
    -------
    ndarray, int32
        The ids, shape (H, W), or (L, H, W) for a multi-level .npy.

    Raises
    ------
    LabelFormatError
        The file cannot be read or decoded, is a colour or non-PNG image, has another .npy
        shape, non-integer values, negative ids, or ids beyond int32.
    """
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
    """The (H, W) or (L, H, W) array of a .npy file, read without pickles."""
    with _open_label(path) as f:
        _npy_header(f, path, os.fstat(f.fileno()).st_size)
        f.seek(0)
        try:
            array = np.load(f, allow_pickle=False)
        except Exception as error:
            raise LabelFormatError(f"{path}: not a readable .npy array without pickles ({error})") from None
    if array.ndim not in (2, 3):
        raise LabelFormatError(f"{path}: expected an (H, W) or (L, H, W) array, got shape {array.shape}")
    return array


def _read_png(path: Path) -> np.ndarray:
    """The (H, W) values of a greyscale, palette or equal-channel RGB PNG (16-bit kept)."""
    from PIL import Image

    try:
        data = read_bounded(path, LABEL_MAX_BYTES, "label file")
    except OSError as error:
        raise LabelFormatError(f"{path}: cannot read it ({error.strerror or error})") from None
    except ValueError as error:
        raise LabelFormatError(str(error)) from None
    try:
        with Image.open(io.BytesIO(data)) as img:
            mode, kind = img.mode, img.format
            if img.width * img.height > LABEL_MAX_PIXELS:
                raise LabelFormatError(
                    f"{path}: declares {img.width}x{img.height} pixels, more than a label image may have"
                )
            if kind == "PNG" and mode == "P":  # palette: the index is the id
                return np.asarray(img)
    except LabelFormatError:
        raise
    except Exception as error:
        raise LabelFormatError(f"{path}: not a readable image ({error})") from None
    _check_png(path, kind)
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)  # keeps 16-bit values
    if image is None:
        raise LabelFormatError(f"{path}: OpenCV cannot decode it")
    if image.ndim == 3:
        grey = np.array_equal(image[..., 0], image[..., 1]) and np.array_equal(image[..., 0], image[..., 2])
        if image.shape[2] == 4 or not grey:
            raise LabelFormatError(
                f"{path}: a colour ({mode}) PNG; label images need one id per pixel: greyscale 8/16-bit or "
                "palette PNG, or .npy (convert colour-coded masks to ids first)"
            )
        image = image[..., 0]
    return image


# -- folders ----------------------------------------------------------------------------------


def _natural_key(text: str):
    """Sort key that orders the digit runs of `text` by value ('a2' before 'a10')."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", text)]


def _label_files(folder: Path) -> dict[str, Path]:
    """Map stem -> file for the label files directly in folder; LabelFormatError on a repeated stem."""
    files: dict[str, Path] = {}
    try:
        entries = sorted(folder.iterdir())
    except OSError as error:
        raise LabelFormatError(f"{folder}: cannot list the folder ({error.strerror or error})") from None
    for p in entries:
        if p.is_file() and p.suffix.lower() in SUFFIXES and not p.name.startswith("."):
            if p.stem in files:
                raise LabelFormatError(
                    f"{folder}: two label files for view {p.stem!r}: {files[p.stem].name} and {p.name}"
                )
            files[p.stem] = p
    return files


def level_folders(levels) -> list[Path]:
    """The folder of each level of label images.

    Parameters
    ----------
    levels : str, PathLike or sequence of them
        A sequence is taken as given, one folder per level. One folder is one level when it
        holds label files, else its ``object_mask`` subfolder is read by these rules, else its
        ``level<k>`` subfolders are the levels in order of k.

    Returns
    -------
    list of Path
        One folder per level.

    Raises
    ------
    LabelFormatError
        A folder does not exist, the sequence is empty, a single folder holds neither label
        files, ``object_mask/`` nor ``level<k>/`` subfolders, or the level numbers have gaps.
    """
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
            raise LabelFormatError(
                f"{folder}: level subfolders must be level0, level1, ... without gaps, found {[p.name for p in subs]}"
            )
        return subs
    folders = [Path(p) for p in levels]
    if not folders:
        raise LabelFormatError("levels: give at least one folder")
    for f in folders:
        if not f.is_dir():
            raise LabelFormatError(f"{f}: no such folder")
    return folders


class LabelSource(Sequence):
    """Label images of a list of cameras, read on access.

    Item v is the (L, H, W) int32 labels of camera v; a slice gives a list. Built by
    `load_label_folders`, which has checked that every file exists (or is allowed to be
    missing) and has the camera's size.

    Parameters
    ----------
    files : sequence of sequence of Path or None
        Per camera, per level: the file, or None for a missing one (all zeros). One .npy per
        camera may hold every level, (L, H, W).
    names : sequence of str
        Camera names, in the cameras' order.
    sizes : sequence of (int, int)
        Per camera (H, W) in pixels.
    n_levels : int
        L.
    missing : sequence of str, optional
        Names of cameras without label files (all zeros when allowed).
    extra : sequence of str, optional
        Label file stems that match no camera (ignored).

    Raises
    ------
    LabelFormatError
        On access: a file that cannot be read (see `read_label_image`) or whose shape is not
        its camera's.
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
        """`labels` of camera v, LabelFormatError unless their shape is the camera's."""
        h, w = self.sizes[v]
        expect = (self.n_levels, h, w) if labels.ndim == 3 else (h, w)
        if labels.shape != expect:
            raise LabelFormatError(f"{path}: labels of shape {labels.shape}, camera {self.names[v]!r} needs {expect}")
        return labels

    def __repr__(self) -> str:
        return (
            f"LabelSource({len(self)} views, {self.n_levels} levels, "
            f"{len(self.missing)} missing, {len(self.extra)} extra)"
        )


def load_label_folders(levels, cameras, *, allow_missing: bool = False, warn_extra: bool = True) -> LabelSource:
    """Match label files to cameras by image name and check their sizes.

    Sizes are read from the file headers now; pixels are read on access.

    Parameters
    ----------
    levels : str, PathLike or sequence of them
        One folder (see `level_folders`) or a list of folders, one per level.
    cameras : sequence of Camera
        In the order the labels are wanted; each camera's name (image stem) names its file, and
        its width and height are the size the file must have. Names must be unique.
    allow_missing : bool, optional
        A camera without a file gets all-zero labels instead of an error (warned about when
        only some of its levels are missing).
    warn_extra : bool, optional
        Warn about files that match no camera (they are listed in `LabelSource.extra`).

    Returns
    -------
    LabelSource
        Item v is the (L, H, W) int32 labels of ``cameras[v]``.

    Raises
    ------
    LabelFormatError
        Repeated camera names, a folder error (see `level_folders`), missing files (without
        `allow_missing`), a file of another size, or .npy files that disagree on the levels.
    """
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
        warnings.warn(
            f"{len(extra)} label files match no camera and are ignored: {', '.join(extra[:10])}", stacklevel=2
        )
    return LabelSource(files, names, sizes, n_levels, missing, extra)


def _multi_level_npy(files: dict[str, Path]) -> int:
    """L when the folder's .npy files hold (L, H, W) arrays, else 0."""
    dims = {p: label_file_shape(p) for p in files.values() if p.suffix.lower() == ".npy"}
    flat = [p for p, shape in dims.items() if len(shape) != 3]
    if flat and len(flat) < len(dims):
        raise LabelFormatError(
            f"{flat[0]}: shape {dims[flat[0]]}, but other .npy files of the folder hold (L, H, W) levels"
        )
    shapes = {shape[0] for shape in dims.values() if len(shape) == 3}
    if shapes and any(p.suffix.lower() != ".npy" for p in files.values()):
        raise LabelFormatError(
            f"{next(iter(files.values())).parent}: mixes (L, H, W) .npy files with single-level PNGs"
        )
    if len(shapes) > 1:
        raise LabelFormatError(
            f"{next(iter(files.values())).parent}: .npy files disagree on the number of levels: {sorted(shapes)}"
        )
    return int(shapes.pop()) if shapes else 0


def _check_size(path: Path, camera, n_levels: int | None) -> None:
    """LabelFormatError unless the file's (H, W) (and L, when given) match the camera."""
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
    """Encode a label image as PNG bytes: 8-bit when every id <= 255, else 16-bit.

    Parameters
    ----------
    labels : array_like, shape (H, W)
        Integer (or bool) ids >= 0.

    Returns
    -------
    bytes
        A greyscale PNG.

    Raises
    ------
    LabelFormatError
        Another shape or dtype, negative ids, or an id above 65535 (save those as .npy).
    """
    labels, top = _checked_ids(labels)
    if top > 65535:
        raise LabelFormatError(f"label id {top} does not fit a 16-bit PNG; save as .npy (fmt='npy')")
    ok, buffer = cv2.imencode(".png", labels.astype(np.uint8 if top <= 255 else np.uint16))
    if not ok:
        raise LabelFormatError("OpenCV could not encode the label image")
    return buffer.tobytes()


def save_label_image(path, labels: np.ndarray, overwrite: bool = False) -> Path:
    """Write one label image as .png (8/16-bit) or .npy (int32), atomically.

    Parameters
    ----------
    path : str or PathLike
        The file; a ``.npy`` suffix writes .npy, any other PNG.
    labels : array_like, shape (H, W)
        Integer (or bool) ids >= 0 that fit int32 (and 16 bits for PNG).
    overwrite : bool, optional
        Replace an existing file.

    Returns
    -------
    Path
        `path`.

    Raises
    ------
    LabelFormatError
        Ids that do not fit the format, another shape or dtype.
    FileExistsError
        `path` exists and `overwrite` is False (and the errors of `write_atomically`).
    """
    path = Path(path)
    if path.suffix.lower() == ".npy":
        buffer = io.BytesIO()
        np.save(buffer, _checked_ids(labels)[0].astype(np.int32), allow_pickle=False)
        data = buffer.getvalue()
    else:
        data = encode_label_png(labels)
    return write_atomically(path, lambda f: f.write(data), overwrite)


def preview_image(labels: np.ndarray, photo: np.ndarray | None = None, opacity: float = 0.55) -> np.ndarray:
    """A picture of label images: each level's ids in distinct colours over the photo, side by side.

    Parameters
    ----------
    labels : array_like, shape (L, H, W) or (H, W)
        Integer ids; 0 = no object (left uncoloured).
    photo : array_like, shape (H', W', 3) or (H', W', 4), optional
        Floats in [0, 1] or uint8; resized to (H, W) when its size differs, alpha dropped.
        Black when None.
    opacity : float, optional
        Opacity of the colours over the photo, in [0, 1].

    Returns
    -------
    ndarray, shape (H, L * W + gaps, 3), float32
        RGB in [0, 1], the levels in order left to right (gaps as `extrinsplat.viz.side_by_side`).
    """
    from extrinsplat.viz import overlay_labels, side_by_side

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


def save_label_images(
    folder, labels, cameras, *, fmt: str = "png", overwrite: bool = False, preview: bool = True, photos=None
) -> list[Path]:
    """Write per-view label images the way `load_label_folders` reads them.

    One level: ``folder/<name>.<fmt>``; L > 1 levels: ``folder/level<k>/<name>.<fmt>``, with
    <name> the camera's name. Nothing is written when any target exists and `overwrite` is
    False, and when a view fails (a wrong shape, ids that do not fit), the files this call
    created are removed again.

    Parameters
    ----------
    folder : str or PathLike
        Where to write (created as needed).
    labels : sequence or callable
        Per camera index, the (L, H, W) (or (H, W)) integer ids, e.g. a `LabelSource`; the first
        view sets L.
    cameras : sequence of Camera
        The cameras, whose names name the files and whose sizes the labels must have.
    fmt : {"png", "npy"}, optional
        File format (PNG: 8/16-bit, ids up to 65535; .npy: int32).
    overwrite : bool, optional
        Replace existing files.
    preview : bool, optional
        Also write ``folder/preview/<name>.png``, the levels side by side in colour over the
        photo (see `preview_image`).
    photos : sequence or callable, optional
        Per camera index, the photo under the preview; by default the camera's `image_path`
        when it exists, else black.

    Returns
    -------
    list of Path
        The files written, view by view (levels, then the preview).

    Raises
    ------
    ValueError
        `fmt` is neither "png" nor "npy".
    FileExistsError
        A target exists and `overwrite` is False.
    LabelFormatError
        A view's labels have another shape than its camera's or ids that do not fit `fmt`.
    """
    if fmt not in ("png", "npy"):
        raise ValueError(f"fmt must be 'png' or 'npy', got {fmt!r}")
    folder = Path(folder)
    get = labels if callable(labels) else labels.__getitem__
    first = np.asarray(get(0)) if len(cameras) else np.zeros((1, 1, 1))
    n_levels = 1 if first.ndim == 2 else first.shape[0]
    targets = []
    for cam in cameras:
        if n_levels == 1:
            level_paths = [folder / f"{cam.name}.{fmt}"]
        else:
            level_paths = [folder / f"level{k}" / f"{cam.name}.{fmt}" for k in range(n_levels)]
        targets.append((level_paths, folder / PREVIEW_DIR / f"{cam.name}.png" if preview else None))
    if not overwrite:
        taken = [p for paths, prev in targets for p in [*paths, prev] if p is not None and p.exists()]
        if taken:
            raise FileExistsError(
                f"{taken[0]}: file exists ({len(taken)} targets exist); pass overwrite=True to replace them"
            )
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

    def write(p: Path, save, *args) -> None:
        existed = p.exists()
        written.append(save(*args))
        if not existed:
            created.append(p)

    for v, (cam, (paths, prev)) in enumerate(zip(cameras, targets)):
        lab = np.asarray(first if v == 0 else get(v))
        lab = lab[None] if lab.ndim == 2 else lab
        if lab.shape != (n_levels, cam.height, cam.width):
            raise LabelFormatError(
                f"labels of view {cam.name!r}: shape {lab.shape}, expected {(n_levels, cam.height, cam.width)}"
            )
        for p, level in zip(paths, lab):
            p.parent.mkdir(parents=True, exist_ok=True)
            write(p, save_label_image, p, level, overwrite)
        if prev is not None:
            prev.parent.mkdir(parents=True, exist_ok=True)
            write(prev, save_png, prev, preview_image(lab, _photo(photos, v, cam)), overwrite)
    return written


def _photo(photos, v, cam):
    """The photo of view v for its preview: photos[v] (or photos(v)), else the camera's image, else None."""
    if photos is not None:
        return photos(v) if callable(photos) else photos[v]
    if cam.image_path and Path(cam.image_path).is_file():
        from PIL import Image

        with Image.open(cam.image_path) as img:
            return np.asarray(img.convert("RGB"))
    return None
