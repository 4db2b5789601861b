"""Label images for the contributions kernel: checks, compact ids, and centre labels.

Per view, contributions sums the forward weights of every Gaussian per (level, label) of the
label images (ExtrinSplat (CVPR 2026), Sec. 3.3, Eq. (3)). This module readies those images:
`check_labels` validates them, `prepare_labels` assigns each level its range of columns
(renumbering very large ids with `compact_label_ids` so that the columns stay few, and
`with_original_ids` maps them back), and `centre_labels` reads the label under each visible
Gaussian's projected centre.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numba
import numpy as np
import scipy.sparse as sp

from extrinsplat.io.cameras import Camera
from extrinsplat.raster.binning import TileBins
from extrinsplat.raster.intrinsics import prefetch
from extrinsplat.raster.records import DENSE_COLUMNS, MERGE_AHEAD


def check_labels(labels, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Label images checked, as one C-contiguous int32 array.

    Parameters
    ----------
    labels : (L, H, W) or (H, W) integer array
        One label image per level; 0 = no object, ids up to 2^31 - 1.
    cam : Camera
        The view they belong to (H x W pixels; its name is used in the errors).

    Returns
    -------
    labels : (L, H, W) int32
        C-contiguous (a view of the input where it already is).
    largest : (L,) int64
        Each level's largest label.

    Raises
    ------
    ValueError
        For another shape, no level, not integers, or values outside 0 .. 2^31 - 1.
    """
    labels = np.asarray(labels)
    if labels.ndim == 2:
        labels = labels[None]
    if labels.ndim != 3 or labels.shape[1:] != (cam.height, cam.width):
        raise ValueError(
            f"labels for view {cam.name!r} must have shape (L, {cam.height}, {cam.width}) or "
            f"({cam.height}, {cam.width}), got {labels.shape}"
        )
    if labels.shape[0] == 0:
        raise ValueError(f"labels for view {cam.name!r} have no level (L = 0)")
    if not np.issubdtype(labels.dtype, np.integer):
        raise ValueError(f"labels for view {cam.name!r} must be integers, got {labels.dtype}")
    if labels.dtype.itemsize > 4 or labels.dtype == np.uint32:  # values may not fit in int32
        if labels.size and (labels.max() > np.iinfo(np.int32).max or labels.min() < 0):
            raise ValueError(f"labels for view {cam.name!r} must be in 0..2^31-1 (0 = no object)")
    labels = np.ascontiguousarray(labels, dtype=np.int32)
    lowest, largest = _level_min_max(labels)
    if labels.size and lowest.min() < 0:
        raise ValueError(f"labels for view {cam.name!r} must be in 0..2^31-1 (0 = no object)")
    return labels, largest


def compact_label_ids(labels: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """Label ids renumbered 1..K_l per level, in increasing order (0 stays 0).

    Parameters
    ----------
    labels : (L, H, W) int32
        Checked label images (check_labels).

    Returns
    -------
    compact : (L, H, W) int32
        The renumbered labels.
    originals : list of L arrays (K_l + 1,) int64
        Per level, the original id of each new one (originals[l][0] = 0).
    """
    compact = np.empty_like(labels)
    originals = []
    for level, image in enumerate(labels):
        ids, inverse = np.unique(image, return_inverse=True)
        if ids[0] != 0:  # no label 0 in this level: keep id 0 for it all the same
            ids, inverse = np.concatenate([[0], ids]), inverse + 1
        compact[level] = inverse.reshape(image.shape)
        originals.append(ids.astype(np.int64))
    return compact, originals


def _column_offsets(widths) -> np.ndarray:
    """(L + 1,) int64 first column of each level, given each level's number of columns."""
    offsets = np.zeros(len(widths) + 1, np.int64)
    offsets[1:] = np.cumsum(widths)
    return offsets


def prepare_labels(labels, cam: Camera) -> tuple[np.ndarray, np.ndarray, list[np.ndarray] | None]:
    """Label images checked and ready for the contributions kernel, each level given its columns.

    Parameters
    ----------
    labels : (L, H, W) or (H, W) integer array
        One label image per level; 0 = no object, ids up to 2^31 - 1.
    cam : Camera
        The view they belong to (H x W pixels).

    Returns
    -------
    labels : (L, H, W) int32
        The checked labels; where the columns of all levels would pass DENSE_COLUMNS, those of
        compact_label_ids instead.
    level_offsets : (L + 1,) int64
        The columns of level l are level_offsets[l] : level_offsets[l + 1] (label k of level l
        is column level_offsets[l] + k).
    originals : list of (K_l + 1,) int64, or None
        For compact labels, per level, the original id of each (see with_original_ids); else
        None.

    Raises
    ------
    ValueError
        As check_labels.
    """
    labels, largest = check_labels(labels, cam)
    level_offsets = _column_offsets(largest + 1)
    if level_offsets[-1] <= DENSE_COLUMNS:
        return labels, level_offsets, None
    compact, originals = compact_label_ids(labels)
    return compact, _column_offsets([ids.shape[0] for ids in originals]), originals


def with_original_ids(c, originals: list[np.ndarray]):
    """Contributions computed on compact_label_ids' labels, with the original ids.

    Parameters
    ----------
    c : api.Contributions
        Computed on the labels of compact_label_ids.
    originals : list of (K_l + 1,) int64
        Per level, the original id of each compact one (compact_label_ids).

    Returns
    -------
    api.Contributions
        A copy of `c` whose columns are level_offsets[l] + original id (int64 column indices
        where they pass 2^31 - 1), with the matching level_offsets and centre labels.
    """
    level_offsets = _column_offsets([ids[-1] + 1 for ids in originals])
    column_of = np.concatenate([level_offsets[lv] + ids for lv, ids in enumerate(originals)])  # increasing
    dtype = np.int32 if level_offsets[-1] <= np.iinfo(np.int32).max else np.int64
    w = c.weights
    weights = sp.csr_matrix(
        (w.data, column_of[w.indices].astype(dtype), w.indptr.astype(np.int64)),
        shape=(w.shape[0], int(level_offsets[-1])),
    )
    centres = np.stack([np.where(cl >= 0, ids[np.maximum(cl, 0)], -1) for cl, ids in zip(c.centre_labels, originals)])
    return replace(c, weights=weights, level_offsets=level_offsets, centre_labels=centres.astype(np.int32))


@numba.njit(parallel=True, cache=True)
def _level_min_max(labels):
    """(min (L,), max (L,)) of each level of labels (L, H, W), one parallel pass over rows."""
    n_levels, h, w = labels.shape
    row_min = np.zeros((n_levels, h), np.int64)
    row_max = np.zeros((n_levels, h), np.int64)
    for k in numba.prange(n_levels * h):
        lv, y = k // h, k % h
        lo, hi = labels[lv, y, 0], labels[lv, y, 0]
        for x in range(w):
            lo, hi = min(lo, labels[lv, y, x]), max(hi, labels[lv, y, x])
        row_min[lv, y], row_max[lv, y] = lo, hi
    out_min, out_max = np.zeros(n_levels, np.int64), np.zeros(n_levels, np.int64)
    for lv in range(n_levels):
        out_min[lv], out_max[lv] = row_min[lv].min(), row_max[lv].max()
    return out_min, out_max


@numba.njit(parallel=True, cache=True)
def _centre_labels(order, sorted_means2d, labels, ranks, out):
    """The label under the projected centre of each visible Gaussian.

    out[:, order[r]] = label under the projected centre sorted_means2d[r] of the Gaussian of
    each depth rank r in `ranks` (the visible ones); -1 everywhere else (out is filled here).
    """
    n_levels, h, w = labels.shape
    for g in numba.prange(out.shape[1]):
        for lv in range(n_levels):
            out[lv, g] = -1
    m = ranks.shape[0]
    for k in numba.prange(m):
        # every access below is scattered: a later rank's row, then what a nearer one reads
        if k + 2 * MERGE_AHEAD < m:
            prefetch(sorted_means2d, ranks[k + 2 * MERGE_AHEAD])
            prefetch(order, ranks[k + 2 * MERGE_AHEAD])
        if k + MERGE_AHEAD < m:
            r_ahead = ranks[k + MERGE_AHEAD]
            g_ahead = order[r_ahead]
            xa = min(max(int(sorted_means2d[r_ahead, 0]), 0), w - 1)
            ya = min(max(int(sorted_means2d[r_ahead, 1]), 0), h - 1)
            for lv in range(n_levels):
                prefetch(out, (lv, g_ahead))
                prefetch(labels, (lv, ya, xa))
        r = ranks[k]
        g = order[r]
        x, y = int(math.floor(sorted_means2d[r, 0])), int(math.floor(sorted_means2d[r, 1]))
        if 0 <= x < w and 0 <= y < h:
            for lv in range(n_levels):
                out[lv, g] = labels[lv, y, x]


def centre_labels(bins: TileBins, labels: np.ndarray, visible_ranks: np.ndarray, n: int) -> np.ndarray:
    """The label under each visible Gaussian's projected centre, per level.

    These are the centre labels whose binary entropy ExtrinSplat (CVPR 2026), Sec. 3.3,
    Eq. (4) measures over the views.

    Parameters
    ----------
    bins : TileBins
        The view's tile lists (bins.order and the depth-sorted pixel centres are read).
    labels : (L, H, W) int32
        Label images, as check_labels gives them.
    visible_ranks : (V,) int
        The depth ranks (rows of bins.order) of the Gaussians that received weight, as
        merge_records gives them: only binned Gaussians can be visible, and the list skips the
        others.
    n : int
        Number of Gaussians.

    Returns
    -------
    (L, n) int32
        Label under the centre pixel (floor of the pixel coordinates) of each visible Gaussian
        whose centre falls inside the image; -1 for the others.
    """
    out = np.empty((labels.shape[0], n), np.int32)
    _centre_labels(bins.order, bins.sorted.means2d, labels, visible_ranks, out)
    return out
