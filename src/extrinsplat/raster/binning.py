"""Tile binning: each Gaussian listed in the tiles it can reach, front to back.

Tile binning: every projected Gaussian is listed in each 16x16 tile where it can contribute,
and every tile's list is in front-to-back depth order.

"Can contribute" is exact: a Gaussian's alpha reaches alpha_min only inside the ellipse
d^T conic d <= r2 (Projection.alpha_ellipse), so a tile of its INRIA rectangle is listed only
if the ellipse reaches it, and each entry carries the tile rows [r0, r1) the ellipse reaches
there. Every pixel left out would have skipped that Gaussian (alpha < alpha_min): the result
is the INRIA result, with less work.

One global sort by depth, then a stable counting fill of the tile lists, leaves each list
sorted without sorting any list on its own. The fill runs in parallel over chunks of the
depth order: each chunk counts its entries per tile, the counts are prefix-summed across
tiles and chunks, and each chunk writes its own disjoint slots.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from extrinsplat.raster.intrinsics import prefetch
from extrinsplat.raster.projection import PACKED_WIDTH, Projection, packed_views

GATHER_AHEAD = 16  # rows ahead that _gather_sorted prefetches
STRIP_BLOCK = 256  # Gaussians per block of _block_strip_rows
DEGENERATE_ROWS = 1 << 30  # strip rows meaning "every row" (degenerate ellipse), and the clamp


@dataclass
class DepthSorted:
    """The per-Gaussian inputs of the compositing kernels, in depth order.

    The per-Gaussian inputs of the compositing kernels, gathered in depth order (row i is
    the i-th visible Gaussian front to back), so that a tile's front-to-back list reads them
    at increasing addresses instead of scattered ones.

    packed     (M, PACKED_WIDTH) float32: means2d, conics, alpha_ellipse, colors, tile_rects
               (int32 bits), columns as projection.PACKED_COLUMNS
    opacities  (M,) float32
    depths     (M,) float32
    """

    packed: np.ndarray
    opacities: np.ndarray
    depths: np.ndarray

    def _column(self, name):
        return packed_views(self.packed)[name]

    means2d = property(lambda self: self._column("means2d"), doc="(M, 2) float32 view of packed")
    conics = property(lambda self: self._column("conics"), doc="(M, 3) float32 view of packed")
    colors = property(lambda self: self._column("colors"), doc="(M, 3) float32 view of packed")


@dataclass
class TileBins:
    """Tile lists for one view.

    grid         (tiles_x, tiles_y)
    order        (M,) int32  the visible Gaussians front to back (ties in index order)
    tile_start   (tiles_x * tiles_y + 1,) int64  tile t's entries are entries[tile_start[t]:tile_start[t+1]]
    entries      (n_intersections,) int32  depth ranks (rows of `order` and `sorted`), increasing
                                           within each tile, i.e. front to back
    rows         (n_intersections, 2) uint8  tile rows [r0, r1) that entry's ellipse reaches
    sorted       DepthSorted: the kernels' per-Gaussian inputs in depth order
    """

    grid: tuple[int, int]
    order: np.ndarray
    tile_start: np.ndarray
    entries: np.ndarray
    rows: np.ndarray
    sorted: DepthSorted

    @property
    def n_intersections(self) -> int:
        """Number of (tile, Gaussian) entries."""
        return int(self.entries.shape[0])

    @property
    def gaussian_ids(self) -> np.ndarray:
        """(n_intersections,) int32: the Gaussian index of every entry."""
        return self.order[self.entries]


def depth_order(proj: Projection) -> np.ndarray:
    """Indices of the visible Gaussians sorted front to back (ties keep index order), int32."""
    n = proj.depths.shape[0]
    # Two chunks a thread, of 32768 Gaussians at least: a chunk's scatter writes to all 2048
    # digits, and it fills their cache lines only with 16 or more Gaussians a digit (more,
    # smaller chunks are slower).
    n_chunks = max(1, min(2 * numba.get_num_threads(), n // 32768 + 1))
    return _radix_depth_order(proj.radii[:, 0] > 0, proj.depths, n_chunks)


@numba.njit(parallel=True, cache=True)
def _radix_depth_order(visible, depths, n_chunks):
    """Stable LSD radix sort of the visible Gaussians by depth.

    Stable LSD radix sort (3 passes of 11 bits) of the visible Gaussians by depth, in
    parallel over chunks: each chunk counts its digits, the counts are prefix-summed digit by
    digit and chunk by chunk (which keeps the sort stable), and each chunk scatters its own.

    Depths of visible Gaussians are positive (beyond the near plane), and the bit patterns of
    positive float32 numbers sort like the numbers, so the sort runs on those 32-bit keys.
    """
    n_all = visible.shape[0]
    # Compact the visible Gaussians (ids, keys), in index order.
    chunk_visible = np.zeros(n_chunks + 1, np.int64)
    for c in numba.prange(n_chunks):
        for g in range(c * n_all // n_chunks, (c + 1) * n_all // n_chunks):
            chunk_visible[c + 1] += visible[g]
    for c in range(n_chunks):
        chunk_visible[c + 1] += chunk_visible[c]
    n = chunk_visible[n_chunks]
    ids = np.empty(n, np.int32)
    keys = np.empty(n, np.uint32)
    bits = depths.view(np.uint32)
    for c in numba.prange(n_chunks):
        k = chunk_visible[c]
        for g in range(c * n_all // n_chunks, (c + 1) * n_all // n_chunks):
            if visible[g]:
                ids[k], keys[k] = g, bits[g]
                k += 1
    ids_tmp, keys_tmp = np.empty_like(ids), np.empty_like(keys)
    count = np.zeros((n_chunks, 2048), np.int64)
    for shift in (0, 11, 22):
        count[:] = 0
        for c in numba.prange(n_chunks):
            for i in range(c * n // n_chunks, (c + 1) * n // n_chunks):
                count[c, (keys[i] >> shift) & 2047] += 1
        pos = 0
        for d in range(2048):  # digit-major, then chunk order: stable
            for c in range(n_chunks):
                pos, count[c, d] = pos + count[c, d], pos
        for c in numba.prange(n_chunks):
            for i in range(c * n // n_chunks, (c + 1) * n // n_chunks):
                d = (keys[i] >> shift) & 2047
                ids_tmp[count[c, d]], keys_tmp[count[c, d]] = ids[i], keys[i]
                count[c, d] += 1
        ids, ids_tmp = ids_tmp, ids
        keys, keys_tmp = keys_tmp, keys
    return ids


@numba.njit(cache=True, inline="always")
def _strip_rows(g, x0, means2d, conics, ellipse):
    """Pixel rows where Gaussian g can contribute in one 16-pixel column strip.

    Rows [lo, hi] (inclusive) among the pixel columns x0 .. x0 + 15 (hi < lo: none). The readable,
    one-strip-at-a-time form of _block_strip_rows, which the binning uses (the tests compare the two
    on every strip).

    g's alpha reaches alpha_min only inside its ellipse a dx^2 + 2 b dx dy + c dy^2 <= r2. The
    ellipse's part inside the column strip is convex, so those rows are one interval, from its
    lowest to its highest point: the ellipse's own top point when it lies in the strip, else the
    top of the chord on the strip edge nearest to it; the bottom point (the top one mirrored)
    likewise.
    """
    r2, y_ext, x_top, inv_c = ellipse[g, 0], ellipse[g, 1], ellipse[g, 2], ellipse[g, 3]
    if r2 < 0.0:
        return 0, -1
    if y_ext == np.inf:
        return -DEGENERATE_ROWS, DEGENERATE_ROWS  # degenerate: every row of the rectangle
    mx, my = np.float64(means2d[g, 0]), np.float64(means2d[g, 1])
    a, b, c = np.float64(conics[g, 0]), np.float64(conics[g, 1]), np.float64(conics[g, 2])
    xa, xb = x0 + 0.5 - mx, x0 + 15.5 - mx  # column pixel centres, relative to the mean
    top, bottom = np.float64(y_ext), -np.float64(y_ext)
    if x_top < xa or x_top > xb:
        xs = min(max(x_top, xa), xb)
        disc = b * b * xs * xs - c * (a * xs * xs - r2)
        if disc < 0.0:
            return 0, -1  # the strip misses the ellipse
        top = (-b * xs + math.sqrt(disc)) * inv_c
    if -x_top < xa or -x_top > xb:
        xs = min(max(-x_top, xa), xb)
        disc = b * b * xs * xs - c * (a * xs * xs - r2)
        if disc < 0.0:
            return 0, -1
        bottom = (-b * xs - math.sqrt(disc)) * inv_c
    # rows whose pixel centre row + 0.5 lies in [my + bottom, my + top], with a small margin;
    # clamped to +-DEGENERATE_ROWS (far beyond any image) so that they fit the int32 strips
    lo, hi = math.ceil(my + bottom - 0.5 - 1e-3), math.floor(my + top - 0.5 + 1e-3)
    return min(max(lo, -DEGENERATE_ROWS), DEGENERATE_ROWS), min(max(hi, -DEGENERATE_ROWS), DEGENERATE_ROWS)


@numba.njit(cache=True, inline="always")
def _block_strip_rows(g0, g1, means2d, conics, ellipse, tile_rects, strip_start, strips):
    """The strip rows of every column strip of a block of Gaussians.

    strips[:, strip_start[g] + k] = _strip_rows(g, 16 (tile_rects[g, 0] + k), ...) for the
    Gaussians g0 <= g < g1 and every tile column k of their rectangles: strips (2, n_strips)
    int32 holds (lo, hi) as two rows (with (n_strips, 2) the int32 stores kept LLVM from
    vectorising the loop).

    The same float64 arithmetic as _strip_rows, without its branches: a scalar loop lays out
    the block's strips as columns (one row per input), then one loop over the strips computes
    both the "point inside the strip" and the chord value of each end and selects, so that
    LLVM vectorises it (the square roots above all: branchy, per strip, they would dominate the
    binning's count pass).
    """
    BIG = np.float64(DEGENERATE_ROWS)
    k0, n_strips = strip_start[g0], strip_start[g1] - strip_start[g0]
    cols = np.empty((10, n_strips))  # xa, xb, mean y, a, b, c, r2, y_ext, x_top, 1 / c
    for g in range(g0, g1):
        for tx in range(tile_rects[g, 0], tile_rects[g, 1]):
            k = strip_start[g] + tx - tile_rects[g, 0] - k0
            mx = np.float64(means2d[g, 0])
            cols[0, k], cols[1, k] = 16 * tx + 0.5 - mx, 16 * tx + 15.5 - mx
            cols[2, k] = np.float64(means2d[g, 1])
            cols[3, k], cols[4, k], cols[5, k] = conics[g, 0], conics[g, 1], conics[g, 2]
            for i in range(4):
                cols[6 + i, k] = ellipse[g, i]
    out_lo, out_hi = strips[0, k0 : k0 + n_strips], strips[1, k0 : k0 + n_strips]
    xa_, xb_, my_, a_, b_, c_, r2_ = cols[0], cols[1], cols[2], cols[3], cols[4], cols[5], cols[6]
    y_ext_, x_top_, inv_c_ = cols[7], cols[8], cols[9]
    for k in range(n_strips):
        xa, xb, my, a, b, c, r2 = xa_[k], xb_[k], my_[k], a_[k], b_[k], c_[k], r2_[k]
        y_ext, x_top, inv_c = y_ext_[k], x_top_[k], inv_c_[k]
        # top end: the ellipse's top point if the strip holds it, else the chord at the strip
        # edge nearest to it (none if the strip misses the ellipse)
        top_inside = (x_top >= xa) & (x_top <= xb)
        xs = min(max(x_top, xa), xb)
        disc = b * b * xs * xs - c * (a * xs * xs - r2)
        top = y_ext if top_inside else (-b * xs + math.sqrt(max(disc, 0.0))) * inv_c
        miss = ~top_inside & (disc < 0.0)
        # bottom end: the same at the bottom point, the top one mirrored
        bottom_inside = (-x_top >= xa) & (-x_top <= xb)
        xs = min(max(-x_top, xa), xb)
        disc = b * b * xs * xs - c * (a * xs * xs - r2)
        bottom = -y_ext if bottom_inside else (-b * xs - math.sqrt(max(disc, 0.0))) * inv_c
        miss |= ~bottom_inside & (disc < 0.0)
        lo = min(max(np.ceil(my + bottom - 0.5 - 1e-3), -BIG), BIG)
        hi = min(max(np.floor(my + top - 0.5 + 1e-3), -BIG), BIG)
        empty = (r2 < 0.0) | miss
        degenerate = (y_ext == np.inf) & (r2 >= 0.0)
        lo = -BIG if degenerate else (0.0 if empty else lo)
        hi = BIG if degenerate else (-1.0 if empty else hi)
        out_lo[k], out_hi[k] = np.int32(lo), np.int32(hi)


@numba.njit(parallel=True, cache=True)
def _all_strip_rows(means2d, conics, ellipse, tile_rects, strip_start, strips):
    """_block_strip_rows for all Gaussians, in parallel over blocks of STRIP_BLOCK."""
    n = tile_rects.shape[0]
    for block in numba.prange((n + STRIP_BLOCK - 1) // STRIP_BLOCK):
        g0, g1 = block * STRIP_BLOCK, min(n, (block + 1) * STRIP_BLOCK)
        _block_strip_rows(g0, g1, means2d, conics, ellipse, tile_rects, strip_start, strips)


@numba.njit(parallel=True, cache=True)
def _count_per_chunk(tile_rects, strip_start, strips, grid_x, n_tiles, n_chunks):
    """Entries per (chunk of the depth order, tile).

    counts[c, t] = number of entries chunk c of the depth-sorted Gaussians puts in tile t,
    from each (Gaussian, tile column) strip's rows strips[:, strip_start[g] + k]
    (_all_strip_rows). All arrays are in depth order. (The strips are computed in a pass of their
    own: computing them block by block inside this one is no faster.)
    """
    counts = np.zeros((n_chunks, n_tiles), np.int64)
    m = tile_rects.shape[0]
    for c in numba.prange(n_chunks):
        chunk_counts = counts[c]
        for g in range(c * m // n_chunks, (c + 1) * m // n_chunks):
            x0, x1, y0, y1 = tile_rects[g, 0], tile_rects[g, 1], tile_rects[g, 2], tile_rects[g, 3]
            k0 = strip_start[g] - x0  # strip of tile column tx: k0 + tx
            for tx in range(x0, x1):
                lo, hi = strips[0, k0 + tx], strips[1, k0 + tx]
                if hi < lo:
                    continue
                ty0, ty1 = max(y0, lo >> 4), min(y1, (hi >> 4) + 1)  # >> 4: floor(/ 16), also below 0
                t = ty0 * grid_x + tx
                for _ in range(ty0, ty1):
                    chunk_counts[t] += 1
                    t += grid_x
    return counts


@numba.njit(parallel=True, cache=True)
def _fill_per_chunk(tile_rects, strip_start, strips, grid_x, cursor, out_ids, out_rows):
    """Write each chunk's entries at its own cursors.

    Write each chunk's entries (depth ranks) at its own cursors (cursor[c, t] = first free
    slot of chunk c in tile t). In the same form as _count_per_chunk: the chunk's row of
    cursors as a view, tiles stepped by grid_x (faster than two-dimensional indexing and a
    division per tile).
    """
    n_chunks = cursor.shape[0]
    m = tile_rects.shape[0]
    for c in numba.prange(n_chunks):
        chunk_cursor = cursor[c]
        for g in range(c * m // n_chunks, (c + 1) * m // n_chunks):
            x0, x1, y0, y1 = tile_rects[g, 0], tile_rects[g, 1], tile_rects[g, 2], tile_rects[g, 3]
            k0 = strip_start[g] - x0
            for tx in range(x0, x1):
                lo, hi = strips[0, k0 + tx], strips[1, k0 + tx]
                if hi < lo:
                    continue
                ty0, ty1 = max(y0, lo >> 4), min(y1, (hi >> 4) + 1)
                t = ty0 * grid_x + tx
                for ty in range(ty0, ty1):
                    slot = chunk_cursor[t]
                    out_ids[slot] = g
                    out_rows[slot, 0] = max(0, lo - 16 * ty)
                    out_rows[slot, 1] = min(16, hi - 16 * ty + 1)
                    chunk_cursor[t] = slot + 1
                    t += grid_x


@numba.njit(cache=True)
def _strip_starts(tile_rects, grid_x, grid_y, out):
    """out[g] = first strip of Gaussian g: one strip per tile column of its rectangle.

    Returns how many rectangles leave the grid [0, grid_x] x [0, grid_y] or are inverted (must
    be 0: the kernels index tiles by them).
    """
    out[0] = 0
    bad = 0
    for g in range(tile_rects.shape[0]):
        x0, x1, y0, y1 = tile_rects[g, 0], tile_rects[g, 1], tile_rects[g, 2], tile_rects[g, 3]
        bad += (x0 < 0) | (x1 < x0) | (x1 > grid_x) | (y0 < 0) | (y1 < y0) | (y1 > grid_y)
        out[g + 1] = out[g] + x1 - x0
    return bad


@numba.njit(parallel=True, cache=True)
def _gather_sorted(order, rows, opacities, depths, out_rows, out_opacities, out_depths):
    """Gather the kernels' per-Gaussian inputs in depth order.

    out_rows[i], out_opacities[i], out_depths[i] = rows[order[i]], opacities[order[i]],
    depths[order[i]], in parallel. rows are the packed kernel inputs (projection.PACKED_COLUMNS)
    viewed as int32, so that the copy moves bits: one or two cache lines per Gaussian.
    """
    m = order.shape[0]
    for i in numba.prange(m):
        if i + GATHER_AHEAD < m:  # scattered reads: ask for a later row now (intrinsics.py)
            ahead = order[i + GATHER_AHEAD]
            prefetch(rows, ahead)
            prefetch(opacities, ahead)
            prefetch(depths, ahead)
        g = order[i]
        for k in range(rows.shape[1]):
            out_rows[i, k] = rows[g, k]
        out_opacities[i], out_depths[i] = opacities[g], depths[g]


def _checked_order(order, n: int) -> np.ndarray:
    """A given depth order as int32 ids 0..n-1, or ValueError."""
    order = np.asarray(order)
    if order.ndim != 1 or not np.issubdtype(order.dtype, np.integer):
        raise ValueError(f"order must be a 1-D array of Gaussian ids, got {order.dtype} of shape {order.shape}")
    if order.size and (order.min() < 0 or order.max() >= n):
        raise ValueError(f"order holds ids outside 0..{n - 1}")
    return np.ascontiguousarray(order, dtype=np.int32)


def bin_tiles(proj: Projection, width: int, height: int, order: np.ndarray | None = None, workspace=None) -> TileBins:
    """Build the per-tile front-to-back lists of the visible Gaussians of `proj`.

    A Gaussian is listed in a tile only where its alpha >= alpha_min ellipse reaches it, with
    the tile rows it reaches there; every tile list is in depth order, as the compositing of
    ExtrinSplat (CVPR 2026), Sec. 2.1, Eq. (1) needs.

    Parameters
    ----------
    proj : Projection
        The view's projection (N Gaussians).
    width, height : int
        The image size in pixels, that of the camera `proj` was projected with.
    order : (M,) integer array, optional
        The visible Gaussians front to back (depth_order(proj), computed when not given).
    workspace : raster.workspace.Workspace, optional
        Where given, the arrays are its reused buffers (valid until its next use); else fresh.

    Returns
    -------
    TileBins
        grid (tiles_x, tiles_y) of 16 x 16 tiles, order (M,) int32, tile_start
        (tiles_x * tiles_y + 1,) int64, entries (n_intersections,) int32 depth ranks, rows
        (n_intersections, 2) uint8 and the depth-sorted kernel inputs (see TileBins).

    Raises
    ------
    ValueError
        For an order that is not Gaussian ids, or tile rectangles beyond a width x height image.
    """
    grid_x, grid_y = (width + 15) // 16, (height + 15) // 16
    n_tiles = grid_x * grid_y
    if order is None:
        order = depth_order(proj)
    else:
        order = _checked_order(order, proj.depths.shape[0])

    def array(name, shape, dtype):
        return np.empty(shape, dtype) if workspace is None else workspace.array("bin." + name, shape, dtype)

    m = order.shape[0]
    packed = array("packed", (m, PACKED_WIDTH), np.float32)
    opacities, depths = array("opacities", m, np.float32), array("depths", m, np.float32)
    source = proj.packed_rows().view(np.int32)
    _gather_sorted(order, source, proj.opacities, proj.depths, packed.view(np.int32), opacities, depths)
    views = packed_views(packed)
    means2d, conics, ellipse, rects = views["means2d"], views["conics"], views["alpha_ellipse"], views["tile_rects"]
    n_chunks = max(1, min(numba.get_num_threads() * 4, order.shape[0] // 4096 + 1))
    strip_start = array("strip_start", m + 1, np.int64)
    if _strip_starts(rects, grid_x, grid_y, strip_start):
        raise ValueError(
            f"tile rectangles reach beyond a {width}x{height} image: bin with the size of the projection's camera"
        )
    strips = array("strips", (2, int(strip_start[-1])), np.int32)
    _all_strip_rows(means2d, conics, ellipse, rects, strip_start, strips)
    counts = _count_per_chunk(rects, strip_start, strips, grid_x, n_tiles, n_chunks)
    # Slot of (chunk c, tile t): all entries of earlier tiles, then those of earlier chunks in t.
    tile_start = np.zeros(n_tiles + 1, np.int64)
    np.cumsum(counts.sum(axis=0), out=tile_start[1:])
    cursor = tile_start[:-1][None, :] + np.cumsum(counts, axis=0) - counts
    n_entries = int(tile_start[-1])
    entries = array("entries", n_entries, np.int32)
    rows = array("rows", (n_entries, 2), np.uint8)
    _fill_per_chunk(rects, strip_start, strips, grid_x, cursor, entries, rows)
    sorted_ = DepthSorted(packed, opacities, depths)
    return TileBins((grid_x, grid_y), order, tile_start, entries, rows, sorted_)
