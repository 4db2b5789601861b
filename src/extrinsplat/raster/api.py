"""The rasterizer's public functions: render, contributions, render_labels."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numba
import numpy as np
import scipy.sparse as sp

from ..cameras import Camera
from ..gaussians import Gaussians
from .binning import TileBins, bin_tiles
from .composite import (
    _contrib_kernel,
    _count_tile_slots,
    _label_render_kernel,
    _render_kernel,
)
from .intrinsics import prefetch
from .projection import Projection, check_inputs, project
from .settings import INRIA, RasterSettings
from .workspace import scratch

log = logging.getLogger(__name__)
BACKENDS = ("cpu", "cuda", "auto")
_auto_choice: list[str] = []  # what backend="auto" chose last (it is logged when it changes)


def _log_auto(choice: str, why: str) -> None:
    if _auto_choice != [choice]:
        _auto_choice[:] = [choice]
        log.info("backend='auto': using %s", why)


@dataclass
class RenderResult:
    """One rendered view.

    rgb    (H, W, 3) float32  colour composited over the background (not clamped)
    alpha  (H, W)    float32  accumulated opacity 1 - T
    depth  (H, W)    float32  expected view depth sum(w z) / alpha (0 where alpha = 0)
    n_evaluated      int      Gaussian-pixel pairs the compositing evaluated (a work measure;
                              the GPU evaluates every live pixel of a tile, so it counts more)
    backend          str      "cpu" or "cuda": where it was computed
    """

    rgb: np.ndarray
    alpha: np.ndarray
    depth: np.ndarray
    n_evaluated: int = 0
    backend: str = "cpu"


@dataclass
class Contributions:
    """Forward weights of every Gaussian in one view, split by the labels of the pixels.

    weights        (N, n_columns) scipy.sparse.csr_matrix, float32: entry (g, level_offsets[l] + k)
                   is the sum of T * alpha of Gaussian g over the pixels whose label at level l
                   is k (k = 0, no object, included). Only pairs that occur are stored.
    level_offsets  (L + 1,) int64: the columns of level l are level_offsets[l] : level_offsets[l+1]
    total          (N,) float64: sum of T * alpha over all pixels (the row sums of any level)
    visible        (N,) bool: the Gaussian received weight in this view (total > 0)
    centre_labels  (L, N) int32: label under the projected centre at each level, for visible
                   Gaussians whose centre falls inside the image; -1 otherwise
    view           camera name
    backend        "cpu" or "cuda": where it was computed
    """

    weights: sp.csr_matrix
    level_offsets: np.ndarray
    total: np.ndarray
    visible: np.ndarray
    centre_labels: np.ndarray
    view: str = ""
    backend: str = "cpu"

    @property
    def n_levels(self) -> int:
        return self.level_offsets.shape[0] - 1

    def level(self, level: int) -> sp.csr_matrix:
        """(N, max_label + 1) weights of one level: column k = label k."""
        return self.weights[:, self.level_offsets[level] : self.level_offsets[level + 1]]


@dataclass
class LabelRender:
    """Per-pixel winning label of per-Gaussian labels.

    labels   (L, H, W) int32    the label whose Gaussians summed the largest T * alpha (0 if none)
    weights  (L, H, W) float32  that label's summed weight
    alpha    (H, W)    float32  accumulated opacity
    """

    labels: np.ndarray
    weights: np.ndarray
    alpha: np.ndarray


def _kernel_params(settings: RasterSettings) -> tuple:
    """(alpha_max, alpha_min, t_stop, exp_lo) as float32 for the compositing kernels."""
    f32 = np.float32
    t_stop = f32(settings.t_min)
    if settings.t_stop_inclusive:  # T <= t_min  <=>  T < nextafter(t_min)
        t_stop = np.nextafter(t_stop, f32(np.inf))
    # Exponents below log(alpha_min) give alpha < alpha_min (o <= 1) and are skipped anyway.
    exp_lo = f32(math.log(settings.alpha_min) - 0.05)
    return (f32(settings.alpha_max), f32(settings.alpha_min), t_stop, exp_lo)


def resolve_backend(backend: str) -> str:
    """"cpu" or "cuda" for a requested backend ("cpu", "cuda" or "auto": the GPU when numba.cuda
    can use one). Asking for "cuda" where it cannot run is an error that says why; "auto"
    logs its choice at INFO (once, and again whenever it changes)."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "cpu":
        return "cpu"
    try:
        from . import cuda as cuda_backend
    except ImportError as exc:  # numba without its CUDA target
        if backend == "cuda":
            raise RuntimeError(f"backend='cuda' needs numba.cuda, which cannot be imported: {exc}") from exc
        _log_auto("cpu", f"the CPU (numba.cuda cannot be imported: {exc})")
        return "cpu"
    if cuda_backend.is_available():
        if backend == "auto":
            where = "the numba.cuda simulator" if cuda_backend.is_simulator() else "the GPU"
            _log_auto("cuda", f"CUDA ({where})")
        return "cuda"
    if backend == "cuda":
        raise RuntimeError(
            "backend='cuda' needs an NVIDIA GPU with its driver and the CUDA extra "
            f"(pip install 'extrinsplat[cuda]'); {cuda_backend.unavailable_reason()}"
        )
    _log_auto("cpu", "the CPU (no usable CUDA GPU)")
    return "cpu"


def rasterize_setup(g: Gaussians, cam: Camera, settings: RasterSettings, colours: bool = True) -> tuple[Projection, TileBins]:
    """Projection and tile lists of one view (shared by all kernels); colours=False for the
    kernels that do not read them (see project)."""
    proj = project(g, cam, settings, workspace=scratch, colours=colours)
    return proj, bin_tiles(proj, cam.width, cam.height, workspace=scratch)


def render(
    g: Gaussians,
    cam: Camera,
    settings: RasterSettings = INRIA,
    background=(0.0, 0.0, 0.0),
    backend: str = "cpu",
) -> RenderResult:
    """Render `g` from `cam`: colour (SH degree 0-3) over `background`, alpha and depth.
    backend: "cpu", "cuda" (numba.cuda, same results to float rounding) or "auto"."""
    background = _checked_background(background)
    if resolve_backend(backend) == "cuda":
        from . import cuda as cuda_backend

        check_inputs(g, cam, settings)
        return RenderResult(*cuda_backend.render(g, cam, settings, background), backend="cuda")
    proj, bins = rasterize_setup(g, cam, settings)
    srt = bins.sorted  # per-Gaussian kernel inputs in depth order
    h, w = cam.height, cam.width
    rgb = np.empty((h, w, 3), np.float32)
    alpha = np.empty((h, w), np.float32)
    depth = np.empty((h, w), np.float32)
    evaluated = np.empty(bins.tile_start.shape[0] - 1, np.int64)
    _render_kernel(
        bins.tile_start, bins.entries, bins.rows, bins.grid[0], w, h, srt.packed, srt.opacities,
        srt.depths, _kernel_params(settings),
        settings.exact_exp, (background[0], background[1], background[2]), rgb, alpha, depth, evaluated,
    )  # fmt: skip
    return RenderResult(rgb, alpha, depth, int(evaluated.sum()))


def _checked_background(background) -> np.ndarray:
    """(3,) float32 RGB in [0, 1], or ValueError naming the argument."""
    try:
        rgb = np.asarray(background, np.float64)
    except (TypeError, ValueError):
        rgb = None
    if rgb is None or rgb.shape != (3,) or not np.isfinite(rgb).all() or rgb.min() < 0 or rgb.max() > 1:
        raise ValueError(f"background must be an RGB triple in [0, 1], got {background!r}")
    return rgb.astype(np.float32)


def check_labels(labels, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Label images as a C-contiguous (L, H, W) int32 array and each level's largest label (L,),
    with clear errors."""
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
    """The labels (L, H, W) int32 renumbered 1..K_l per level in increasing order (0 stays 0), and
    per level the (K_l + 1,) int64 original id of each new one (originals[l][0] = 0)."""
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
    """Label images checked and ready for the kernels: (labels (L, H, W) int32, the columns of
    each level as level_offsets (L + 1,), originals). Where the columns of all levels would pass
    DENSE_COLUMNS, the labels are those of compact_label_ids and originals gives, per level, the
    original id of each (see with_original_ids); otherwise originals is None."""
    labels, largest = check_labels(labels, cam)
    level_offsets = _column_offsets(largest + 1)
    if level_offsets[-1] <= DENSE_COLUMNS:
        return labels, level_offsets, None
    compact, originals = compact_label_ids(labels)
    return compact, _column_offsets([ids.shape[0] for ids in originals]), originals


def with_original_ids(c: Contributions, originals: list[np.ndarray]) -> Contributions:
    """Contributions computed on compact_label_ids' labels, with the original ids: columns
    level_offsets[l] + id (int64 column indices where they pass 2^31 - 1) and centre labels."""
    level_offsets = _column_offsets([ids[-1] + 1 for ids in originals])
    column_of = np.concatenate([level_offsets[lv] + ids for lv, ids in enumerate(originals)])  # increasing
    dtype = np.int32 if level_offsets[-1] <= np.iinfo(np.int32).max else np.int64
    w = c.weights
    weights = sp.csr_matrix((w.data, column_of[w.indices].astype(dtype), w.indptr.astype(np.int64)),
                            shape=(w.shape[0], int(level_offsets[-1])))  # fmt: skip
    centres = np.stack([np.where(cl >= 0, ids[np.maximum(cl, 0)], -1) for cl, ids in zip(c.centre_labels, originals)])
    return Contributions(weights, level_offsets, c.total, c.visible, centres.astype(np.int32), c.view, c.backend)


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
    """out[:, order[r]] = label under the projected centre sorted_means2d[r] of the Gaussian of
    each depth rank r in `ranks` (the visible ones); -1 everywhere else (out is filled here)."""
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
    """(L, n) int32 label under each visible Gaussian's projected centre, -1 elsewhere.
    visible_ranks: the depth ranks (rows of bins.order) of the visible Gaussians: only binned
    Gaussians can be visible, and the list skips the others (room: 8.5 -> 5.7 ms a view, with
    the list made by merge_records)."""
    out = np.empty((labels.shape[0], n), np.int32)
    _centre_labels(bins.order, bins.sorted.means2d, labels, visible_ranks, out)
    return out


# Records (or ranks) ahead whose scattered targets the merge passes prefetch (intrinsics.py).
MERGE_AHEAD = 8


@numba.njit(parallel=True, cache=True)
def _records_by_rank(rec_start, rec_count, rec_rank, rec_col, rec_weight, counts, row_start, cols, weights):
    """Counting sort of the tiles' records by depth rank, in parallel over chunks of tiles (one
    chunk per row of counts (n_chunks, M), scratch): fills row_start (M+1,), cols (m,) and
    weights (m,) so that rank r's records sit at row_start[r]:row_start[r+1]. Values are
    copied (not indices), so that the per-rank pass reads contiguous memory. Ranks (not
    Gaussian ids) keep the counts array to the visible Gaussians, and each tile's records come
    in increasing rank order, so the counts are visited in order within a tile."""
    n_chunks, m = counts.shape
    n_tiles = rec_start.shape[0]
    for c in numba.prange(n_chunks):
        counts[c, :] = 0
        for t in range(c * n_tiles // n_chunks, (c + 1) * n_tiles // n_chunks):
            end = rec_start[t] + rec_count[t]
            for i in range(rec_start[t], end):
                if i + MERGE_AHEAD < end:  # the counts are read at scattered ranks
                    prefetch(counts, (c, rec_rank[i + MERGE_AHEAD]))
                counts[c, rec_rank[i]] += 1
    # counts[c, r] becomes the cursor where chunk c writes its first record of r (after the
    # records of earlier ranks, and of earlier chunks for r).
    row_start[0] = 0
    for r in range(m):
        pos = row_start[r]
        for c in range(n_chunks):
            pos, counts[c, r] = pos + counts[c, r], pos
        row_start[r + 1] = pos
    for c in numba.prange(n_chunks):
        for t in range(c * n_tiles // n_chunks, (c + 1) * n_tiles // n_chunks):
            end = rec_start[t] + rec_count[t]
            for i in range(rec_start[t], end):
                # the cursor of a rank further ahead, then where a nearer one will write
                if i + 2 * MERGE_AHEAD < end:
                    prefetch(counts, (c, rec_rank[i + 2 * MERGE_AHEAD]))
                if i + MERGE_AHEAD < end:
                    ahead = counts[c, rec_rank[i + MERGE_AHEAD]]
                    prefetch(cols, ahead)
                    prefetch(weights, ahead)
                r = rec_rank[i]
                cols[counts[c, r]] = rec_col[i]
                weights[counts[c, r]] = rec_weight[i]
                counts[c, r] += 1


@numba.njit(parallel=True, cache=True)
def _ids_from_ranks(order, ranks, rank_length, rank_total, total, indptr):
    """From per-rank row lengths and totals to per-Gaussian ones: total (n,) (0 for Gaussians
    without a row) and the CSR indptr (n + 1,) over Gaussian ids, whose row lengths are first
    written in place of the row ends and then summed up. ranks: the ranks with a row."""
    n = total.shape[0]
    for g in numba.prange(n):
        indptr[g + 1], total[g] = 0, 0.0
    m = ranks.shape[0]
    for k in numba.prange(m):
        if k + MERGE_AHEAD < m:  # scattered writes by Gaussian id
            g_ahead = order[ranks[k + MERGE_AHEAD]]
            prefetch(indptr, g_ahead + 1)
            prefetch(total, g_ahead)
        r = ranks[k]
        indptr[order[r] + 1], total[order[r]] = rank_length[r], rank_total[r]
    indptr[0] = 0
    for g in range(n):
        indptr[g + 1] += indptr[g]


@numba.njit(parallel=True, cache=True)
def _rows_by_id(order, ranks, row_start, row_length, cols, weights, indptr, indices, data):
    """Copy rank r's first row_length[r] entries from row_start[r] to CSR row order[r], for
    the ranks r in `ranks` (those with a row)."""
    m = ranks.shape[0]
    for k in numba.prange(m):
        # scattered by Gaussian id: the row start of a rank further ahead, then the row itself
        if k + 2 * MERGE_AHEAD < m:
            prefetch(indptr, order[ranks[k + 2 * MERGE_AHEAD]])
        if k + MERGE_AHEAD < m:
            ahead = indptr[order[ranks[k + MERGE_AHEAD]]]
            prefetch(indices, ahead)
            prefetch(data, ahead)
        r = ranks[k]
        src, dst = row_start[r], indptr[order[r]]
        for i in range(row_length[r]):
            indices[dst + i] = cols[src + i]
            data[dst + i] = weights[src + i]


# Up to this many columns (all levels), the merge sums duplicates through a per-column table;
# beyond it, contributions numbers the label ids that occur 1..K first (compact_label_ids).
DENSE_COLUMNS = 1 << 18


@numba.njit(parallel=True, cache=True)
def _sum_duplicates(row_start, cols, weights, level0_end, n_cols, n_chunks, sort_columns, row_length, total):
    """Per row r (a depth rank), in place on its segment row_start[r]:row_start[r+1]: sum the
    records of equal column into the segment's first row_length[r] entries (columns sorted if
    sort_columns, else in order of first appearance), and total[r] = the sum over the level-0
    columns (float64). Runs over n_chunks chunks of rows in parallel; each chunk keeps, for
    every column, where that column sits in the row being summed (-1: not yet), so each record
    is one lookup. Equal columns are summed in record order."""
    n_rows = row_start.shape[0] - 1
    for c in numba.prange(n_chunks):
        position = np.full(n_cols, -1, np.int32)
        for r in range(c * n_rows // n_chunks, (c + 1) * n_rows // n_chunks):
            a, b = row_start[r], row_start[r + 1]
            u, tot = 0, 0.0
            for i in range(a, b):
                col, wgt = cols[i], weights[i]
                if col < level0_end:
                    tot += wgt
                p = position[col]
                if p < 0:  # a new column: move it down to the next unique slot (a + u <= i)
                    position[col] = u
                    cols[a + u], weights[a + u] = col, wgt
                    u += 1
                else:
                    weights[a + p] += wgt
            for k in range(a, a + u):
                position[cols[k]] = -1
            if sort_columns:
                _sort_by_column(cols, weights, a, a + u)
            row_length[r], total[r] = u, tot


@numba.njit(cache=True, inline="always")
def _sort_by_column(cols, weights, a, b):
    """Sort cols[a:b] (distinct) and weights[a:b] with them: insertion sort for the usual few
    columns, argsort beyond 32."""
    if b - a > 32:
        order = np.argsort(cols[a:b])
        cols[a:b], weights[a:b] = cols[a:b][order], weights[a:b][order]
        return
    for i in range(a + 1, b):
        col, wgt = cols[i], weights[i]
        j = i - 1
        while j >= a and cols[j] > col:
            cols[j + 1], weights[j + 1] = cols[j], weights[j]
            j -= 1
        cols[j + 1], weights[j + 1] = col, wgt


def merge_records(rec_start, rec_count, rec_rank, rec_col, rec_weight, order, n, n_cols, level0_end, sort_columns=True):
    """The tiles' (depth rank, column, weight) records as a CSR (n, n_cols) over Gaussian ids
    (rank r is Gaussian order[r]) with duplicates summed, and the per-Gaussian total over the
    level-0 columns (float64), and the ranks whose Gaussian received weight (ascending).
    sort_columns=False leaves each row's columns in the order they first appear (the CSR says
    so: has_sorted_indices is False). Temporaries are scratch buffers; the returned arrays are
    fresh."""
    n_chunks = max(1, numba.get_num_threads())
    m_ranks, m = order.shape[0], int(rec_count.sum())
    row_start = scratch.array("merge.row_start", m_ranks + 1, np.int64)
    cols = scratch.array("merge.cols", m, np.int32)
    weights = scratch.array("merge.weights", m, np.float32)
    # int32 cursors where they fit: the counts are read and written at scattered ranks, and half
    # the bytes are a faster pass (room: 15.1 -> 13.4 ms)
    cursor_dtype = np.int32 if m < np.iinfo(np.int32).max else np.int64
    counts = scratch.array("merge.counts", (n_chunks, m_ranks), cursor_dtype)
    _records_by_rank(rec_start, rec_count, rec_rank, rec_col, rec_weight, counts, row_start, cols, weights)
    rank_length = scratch.array("merge.rank_length", m_ranks, np.int64)
    rank_total = scratch.array("merge.rank_total", m_ranks, np.float64)
    n_sum_chunks = max(1, min(m_ranks, 8 * n_chunks))
    _sum_duplicates(row_start, cols, weights, level0_end, n_cols, n_sum_chunks, sort_columns, rank_length, rank_total)
    # the ranks with a row (weights > 0, so a total > 0): on the room 2 of 5 binned Gaussians
    visible_ranks = np.flatnonzero(rank_total > 0)
    total = np.empty(n, np.float64)
    # int32 where it fits, as scipy would store it: given int64, its constructor checks and
    # converts the whole array (room: 2-6 ms a view)
    indptr = np.empty(n + 1, cursor_dtype)
    _ids_from_ranks(order, visible_ranks, rank_length, rank_total, total, indptr)
    indices = np.empty(indptr[-1], np.int32)
    data = np.empty(indptr[-1], np.float32)
    _rows_by_id(order, visible_ranks, row_start, rank_length, cols, weights, indptr, indices, data)
    csr = sp.csr_matrix((data, indices, indptr), shape=(n, n_cols))
    csr.has_sorted_indices = sort_columns  # known, so scipy need not check (False: it sorts when it must)
    return csr, total, visible_ranks


# Room for this many records per (tile entry, level) before a tile is run again with room for
# one per (entry, label slot of the tile): on biker 0-2 tiles of 3,600 a view need more, on the
# room none (3 levels). Counting every tile's slots first, for exact room, took 4-6 % of
# contributions (biker, 2 threads).
RECORDS_PER_LEVEL = 2
# Room kept after the tiles' own, for the tiles run again, as a fraction of theirs.
RESERVE_FRACTION = 0.125


def _tile_records(bins: TileBins, cam: Camera, labels, level_offsets, zero_from, settings):
    """Run the contributions kernel over every tile: (rec_start, rec_count, rec_rank, rec_col,
    rec_weight), tile t's records at rec_start[t] : rec_start[t] + rec_count[t] (see
    _contrib_kernel). Each tile first gets room for RECORDS_PER_LEVEL records per (entry,
    level); the few tiles that need more are run again, with exact room, in a reserve after
    the others (grown if it is too small)."""
    srt, (grid_x, grid_y) = bins.sorted, bins.grid
    entries_per_tile = np.diff(bins.tile_start)
    room = entries_per_tile * (RECORDS_PER_LEVEL * labels.shape[0])
    rec_start = np.cumsum(room) - room  # each tile's first record
    used = int(room.sum())
    reserve = int(RESERVE_FRACTION * used)
    rec_rank = scratch.array("records.rank", used + reserve, np.int32)
    rec_col = scratch.array("records.col", used + reserve, np.int32)
    rec_weight = scratch.array("records.weight", used + reserve, np.float32)
    rec_end, rec_count = rec_start + room, np.empty_like(room)

    def run(tiles, records):
        _contrib_kernel(
            tiles, bins.tile_start, bins.entries, bins.rows, grid_x, cam.width, cam.height, labels,
            level_offsets, zero_from, srt.packed, srt.opacities, _kernel_params(settings),
            settings.exact_exp, rec_start, rec_end, *records, rec_count,
        )  # fmt: skip

    records = (rec_rank, rec_col, rec_weight)
    run(np.arange(grid_x * grid_y), records)
    again = np.flatnonzero(rec_count < 0)
    if again.size:
        needed = entries_per_tile[again] * _count_tile_slots(labels, grid_x, again)
        rec_start[again] = used + np.cumsum(needed) - needed
        rec_end[again] = rec_start[again] + needed
        extra = int(needed.sum())
        if extra > reserve:  # rare: fresh arrays with the records so far
            records = tuple(np.concatenate([a[:used], np.empty(extra, a.dtype)]) for a in records)
        run(again, records)
    return (rec_start, rec_count, *records)


def contributions(
    g: Gaussians,
    cam: Camera,
    labels,
    settings: RasterSettings = INRIA,
    backend: str = "cpu",
) -> Contributions:
    """Per-Gaussian forward weights T * alpha summed per (level, label) of `labels` (L, H, W),
    in a single rasterization of the view. See `Contributions`.
    backend: "cpu", "cuda" (numba.cuda, same results to float rounding) or "auto"."""
    labels, level_offsets, originals = prepare_labels(labels, cam)  # very large ids: numbered small
    c = contributions_prepared(g, cam, labels, level_offsets, settings, backend)
    return c if originals is None else with_original_ids(c, originals)


def contributions_prepared(
    g, cam, labels, level_offsets, settings=INRIA, backend="cpu", zero_from=None, sort_columns=True
) -> Contributions:
    """contributions of label images as prepare_labels gives them (L, H, W) int32, level l
    having the columns level_offsets[l] : level_offsets[l + 1].

    zero_from: the CPU kernel may leave out the label-0 columns of the levels from this one on
    (None: of none). group_objects passes 1: it reads label 0 only at level 0, where it makes
    the totals, and on the room a third of the weights are label 0 at levels 1 and 2.
    sort_columns=False: the CPU merge leaves each row's columns in the order they first appear
    (group_objects, which searches them anyway: 3.6 ms less per room view)."""
    use_cuda = resolve_backend(backend) == "cuda"
    if use_cuda:
        from . import cuda as cuda_backend

        check_inputs(g, cam, settings)
        weights, total, centres = cuda_backend.contributions(g, cam, labels, level_offsets, settings)
        return Contributions(weights, level_offsets, total, total > 0, centres, cam.name, backend="cuda")
    proj, bins = rasterize_setup(g, cam, settings, colours=False)  # weights only
    # level 0 always keeps its label 0: the totals are its row sums
    zero_from = labels.shape[0] if zero_from is None else max(1, int(zero_from))
    records = _tile_records(bins, cam, labels, level_offsets, zero_from, settings)
    weights, total, visible_ranks = merge_records(
        *records, bins.order, len(g), int(level_offsets[-1]), int(level_offsets[1]), sort_columns
    )  # fmt: skip
    visible = total > 0
    centres = centre_labels(bins, labels, visible_ranks, len(g))
    return Contributions(weights, level_offsets, total, visible, centres, cam.name)


def render_labels(
    g: Gaussians,
    cam: Camera,
    gaussian_labels,
    settings: RasterSettings = INRIA,
) -> LabelRender:
    """Per pixel and level, the label (of gaussian_labels (L, N) or (N,)) whose Gaussians summed
    the largest forward weight T * alpha; 0 where no Gaussian reached the pixel."""
    gaussian_labels = np.asarray(gaussian_labels)
    if gaussian_labels.ndim == 1:
        gaussian_labels = gaussian_labels[None]
    if gaussian_labels.ndim != 2 or gaussian_labels.shape[1] != len(g):
        raise ValueError(f"gaussian_labels must have shape (L, {len(g)}) or ({len(g)},), got {gaussian_labels.shape}")
    if not np.issubdtype(gaussian_labels.dtype, np.integer):
        raise ValueError(f"gaussian_labels must be integers, got {gaussian_labels.dtype}")
    if gaussian_labels.shape[0] == 0:
        raise ValueError("gaussian_labels have no level (L = 0)")
    if gaussian_labels.size and (gaussian_labels.min() < 0 or gaussian_labels.max() > np.iinfo(np.int32).max):
        raise ValueError("gaussian_labels must be in 0..2^31-1 (the label images are int32)")
    gaussian_labels = np.ascontiguousarray(gaussian_labels, dtype=np.int64)
    proj, bins = rasterize_setup(g, cam, settings, colours=False)  # weights only
    srt = bins.sorted  # per-Gaussian kernel inputs in depth order
    n_levels, h, w = gaussian_labels.shape[0], cam.height, cam.width
    out_labels = np.zeros((n_levels, h, w), np.int32)
    out_weights = np.zeros((n_levels, h, w), np.float32)
    alpha = np.empty((h, w), np.float32)
    _label_render_kernel(
        bins.tile_start, bins.entries, bins.rows, bins.order, bins.grid[0], w, h, gaussian_labels,
        srt.packed, srt.opacities, _kernel_params(settings), settings.exact_exp,
        out_labels, out_weights, alpha,
    )  # fmt: skip
    return LabelRender(out_labels, out_weights, alpha)
