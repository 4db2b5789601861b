"""The merge of the contributions kernel's records into one sparse matrix per view.

The contributions kernel (composite._contrib_kernel) writes, tile by tile, records
(depth rank, column, weight): the forward weight w = T * alpha of ExtrinSplat (CVPR 2026),
Sec. 3.3, Eq. (2), summed over the pixels of one label slot of the tile. `merge_records` sums
the records of each (Gaussian, column) over the tiles and lays them out as a CSR matrix over
Gaussian ids, in parallel passes: a counting scatter of the records by depth rank, a sum of
equal columns per rank, then the rows moved to their Gaussian's place.
"""

from __future__ import annotations

import numba
import numpy as np
import scipy.sparse as sp

from extrinsplat.raster.intrinsics import prefetch
from extrinsplat.raster.workspace import scratch

# Records (or ranks) ahead whose scattered targets the merge passes prefetch (intrinsics.py).
MERGE_AHEAD = 8


@numba.njit(parallel=True, cache=True)
def _records_by_rank(rec_start, rec_count, rec_rank, rec_col, rec_weight, counts, row_start, cols, weights):
    """Counting sort of the tiles' records by depth rank.

    Counting sort of the tiles' records by depth rank, in parallel over chunks of tiles (one
    chunk per row of counts (n_chunks, M), scratch): fills row_start (M+1,), cols (m,) and
    weights (m,) so that rank r's records sit at row_start[r]:row_start[r+1]. Values are
    copied (not indices), so that the per-rank pass reads contiguous memory. Ranks (not
    Gaussian ids) keep the counts array to the visible Gaussians, and each tile's records come
    in increasing rank order, so the counts are visited in order within a tile.
    """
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
    """Per-Gaussian row lengths and totals from per-rank ones.

    From per-rank row lengths and totals to per-Gaussian ones: total (n,) (0 for Gaussians
    without a row) and the CSR indptr (n + 1,) over Gaussian ids, whose row lengths are first
    written in place of the row ends and then summed up. ranks: the ranks with a row.
    """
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
    """Copy each rank's row to its Gaussian's CSR row.

    Copy rank r's first row_length[r] entries from row_start[r] to CSR row order[r], for
    the ranks r in `ranks` (those with a row).
    """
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
    """Sum the records of equal column within each rank's row.

    Per row r (a depth rank), in place on its segment row_start[r]:row_start[r+1]: sum the
    records of equal column into the segment's first row_length[r] entries (columns sorted if
    sort_columns, else in order of first appearance), and total[r] = the sum over the level-0
    columns (float64). Runs over n_chunks chunks of rows in parallel; each chunk keeps, for
    every column, where that column sits in the row being summed (-1: not yet), so each record
    is one lookup. Equal columns are summed in record order.
    """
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
    """Sort a row's distinct columns, with their weights.

    Sort cols[a:b] (distinct) and weights[a:b] with them: insertion sort for the usual few
    columns, argsort beyond 32.
    """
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


def merge_records(
    rec_start, rec_count, rec_rank, rec_col, rec_weight, order, n, n_cols, level0_end, sort_columns=True
) -> tuple[sp.csr_matrix, np.ndarray, np.ndarray]:
    """The tiles' (depth rank, column, weight) records as one CSR matrix over Gaussian ids.

    Records of equal (Gaussian, column) are summed, in record order (tile by tile, each tile's
    records in rank order). Temporaries are scratch buffers; the returned arrays are fresh.

    Parameters
    ----------
    rec_start, rec_count : (n_tiles,) int64
        Tile t's records are rec_*[rec_start[t] : rec_start[t] + rec_count[t]].
    rec_rank : (n_records,) int32
        Depth rank of each record (a row of `order`).
    rec_col : (n_records,) int32
        Column of each record: level_offsets[level] + label.
    rec_weight : (n_records,) float32
        Summed forward weight T * alpha of the record (ExtrinSplat, Sec. 3.3, Eq. (2)).
    order : (M,) int32
        Gaussian id of each depth rank (TileBins.order).
    n : int
        Number of Gaussians (rows of the result).
    n_cols : int
        Number of columns (all levels); below DENSE_COLUMNS.
    level0_end : int
        End of the level-0 columns: the totals sum the columns below it.
    sort_columns : bool
        Sort each row's columns (True), or leave them in the order they first appear (the CSR
        then says so: has_sorted_indices is False).

    Returns
    -------
    weights : scipy.sparse.csr_matrix, (n, n_cols) float32
        Summed weights; only the (Gaussian, column) pairs that occur are stored.
    total : (n,) float64
        Per Gaussian, the sum over the level-0 columns (0 for Gaussians without records).
    visible_ranks : (V,) int64
        The depth ranks whose Gaussian received weight, ascending.
    """
    n_chunks = max(1, numba.get_num_threads())
    m_ranks, m = order.shape[0], int(rec_count.sum())
    row_start = scratch.array("merge.row_start", m_ranks + 1, np.int64)
    cols = scratch.array("merge.cols", m, np.int32)
    weights = scratch.array("merge.weights", m, np.float32)
    # int32 cursors where they fit: the counts are read and written at scattered ranks, and half
    # the bytes are a faster pass
    cursor_dtype = np.int32 if m < np.iinfo(np.int32).max else np.int64
    counts = scratch.array("merge.counts", (n_chunks, m_ranks), cursor_dtype)
    _records_by_rank(rec_start, rec_count, rec_rank, rec_col, rec_weight, counts, row_start, cols, weights)
    rank_length = scratch.array("merge.rank_length", m_ranks, np.int64)
    rank_total = scratch.array("merge.rank_total", m_ranks, np.float64)
    n_sum_chunks = max(1, min(m_ranks, 8 * n_chunks))
    _sum_duplicates(row_start, cols, weights, level0_end, n_cols, n_sum_chunks, sort_columns, rank_length, rank_total)
    # the ranks with a row (weights > 0, so a total > 0): typically well under all binned ones
    visible_ranks = np.flatnonzero(rank_total > 0)
    total = np.empty(n, np.float64)
    # int32 where it fits, as scipy would store it: given int64, its constructor checks and
    # converts the whole array
    indptr = np.empty(n + 1, cursor_dtype)
    _ids_from_ranks(order, visible_ranks, rank_length, rank_total, total, indptr)
    indices = np.empty(indptr[-1], np.int32)
    data = np.empty(indptr[-1], np.float32)
    _rows_by_id(order, visible_ranks, row_start, rank_length, cols, weights, indptr, indices, data)
    csr = sp.csr_matrix((data, indices, indptr), shape=(n, n_cols))
    csr.has_sorted_indices = sort_columns  # known, so scipy need not check (False: it sorts when it must)
    return csr, total, visible_ranks
