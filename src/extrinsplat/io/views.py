"""The views a stage uses and the label images of each: shared by masks, grouping and the build.

A stage takes ``views`` (None, a stride or indices) and ``masks`` (an array, a sequence of per-view
label images, or a callable) in one form everywhere; these helpers resolve both.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from extrinsplat.io.cameras import Camera

__all__ = ["mask_getter", "resolve_views", "view_labels"]


def resolve_views(views, n_cameras: int) -> np.ndarray:
    """The view indices a stage uses.

    Parameters
    ----------
    views : None, int or sequence of int
        None: all views; an int s >= 1: every s-th view (0, s, 2s, ...); a sequence: those
        view indices, each once, in that order.
    n_cameras : int
        The number of views.

    Returns
    -------
    ndarray, int64
        The indices, shape (V,).

    Raises
    ------
    ValueError
        A stride below 1, an empty sequence, an index outside 0..n_cameras - 1, or an index
        given twice (each view counts once in W1 and W0 of Eq. (3)).
    TypeError
        Neither None, a whole-number stride nor a sequence of whole numbers.
    """
    if views is None:
        return np.arange(n_cameras)
    if isinstance(views, (int, np.integer)) and not isinstance(views, bool):
        if views < 1:
            raise ValueError(f"views={views}: a stride must be >= 1")
        return np.arange(0, n_cameras, int(views))
    if isinstance(views, (str, bytes, bool, float, np.floating)) or not hasattr(views, "__len__"):
        raise TypeError(f"views must be None, a whole-number stride or a sequence of view indices, got {views!r}")
    idx = np.asarray(views).ravel()
    if idx.size == 0:
        raise ValueError("views is empty: give at least one view index")
    if not np.issubdtype(idx.dtype, np.integer):
        raise TypeError(f"views must hold whole-number view indices, got {idx.dtype} values")
    idx = idx.astype(np.int64)
    if idx.size and (idx.min() < 0 or idx.max() >= n_cameras):
        raise ValueError(f"views: indices must be in 0..{n_cameras - 1}, got {idx.min()}..{idx.max()}")
    if np.unique(idx).size != idx.size:
        raise ValueError("views: an index appears twice (each view counts once in W1 and W0)")
    return idx


def mask_getter(masks, cams: Sequence[Camera]) -> Callable[[int], np.ndarray]:
    """A function view index -> label images of that view.

    Parameters
    ----------
    masks : array_like, sequence, mapping or callable
        A (V, L, H, W) or (V, H, W) integer array, a sequence (or a mapping with keys
        0..V-1) of per-view (L, H, W) or (H, W) label images, or a callable
        ``f(view_index, camera)`` returning them.
    cams : sequence of Camera
        The V cameras, in view order.

    Returns
    -------
    callable
        ``get(v)`` -> the label images of view v, as given (check them with `view_labels`).

    Raises
    ------
    TypeError
        `masks` is a path or neither indexable nor callable.
    ValueError
        `masks` holds another number of views than `cams`, or a mapping's keys are not
        0..V-1.
    """
    if callable(masks) and not hasattr(masks, "__getitem__"):
        return lambda v: masks(v, cams[v])
    if isinstance(masks, (str, bytes, Path)):
        raise TypeError(f"masks is a path ({masks!s}): read label folders first (extrinsplat.masks.load_label_folders)")
    if not hasattr(masks, "__getitem__") or not hasattr(masks, "__len__"):
        raise TypeError("masks must be an array (V, L, H, W), a sequence of (L, H, W) label images, or a callable")
    if len(masks) != len(cams):
        raise ValueError(f"masks has {len(masks)} views but there are {len(cams)} cameras")
    if isinstance(masks, Mapping) and set(masks) != set(range(len(cams))):
        raise ValueError(f"masks given as a mapping must have the view indices 0..{len(cams) - 1} as keys")
    return lambda v: masks[v]


def view_labels(get_masks, v: int, cam: Camera, n_levels: int | None) -> np.ndarray:
    """The label images of view v, checked against its camera and the level count.

    Parameters
    ----------
    get_masks : callable
        View index -> label images, as `mask_getter` returns.
    v : int
        The view index.
    cam : Camera
        Its camera.
    n_levels : int or None
        The number of levels every view must have (that of the first view); None accepts any.

    Returns
    -------
    ndarray, shape (L, H, W)
        Integer ids as given (an (H, W) image becomes L = 1), H and W the camera's size.

    Raises
    ------
    ValueError
        Another shape, another level count, or a non-integer dtype.
    """
    labels = np.asarray(get_masks(v))
    if labels.ndim == 2:
        labels = labels[None]
    if labels.ndim != 3 or labels.shape[1:] != (cam.height, cam.width):
        raise ValueError(
            f"masks of view {v} ({cam.name!r}) must have shape (L, {cam.height}, {cam.width}), got {labels.shape}"
        )
    if n_levels is not None and labels.shape[0] != n_levels:
        raise ValueError(
            f"masks of view {v} ({cam.name!r}) have {labels.shape[0]} levels, the first view had {n_levels}"
        )
    if not np.issubdtype(labels.dtype, np.integer):
        raise ValueError(f"masks of view {v} ({cam.name!r}) must be integer label images, got {labels.dtype}")
    return labels
