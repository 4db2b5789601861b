"""Tile binning: every projected Gaussian is listed in each 16x16 tile where it can contribute,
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

from .projection import Projection


@dataclass
class TileBins:
    """Tile lists for one view.

    grid         (tiles_x, tiles_y)
    tile_start   (tiles_x * tiles_y + 1,) int64  tile t's entries are gaussian_ids[tile_start[t]:tile_start[t+1]]
    gaussian_ids (n_intersections,) int32        Gaussian indices, front to back within each tile
    rows         (n_intersections, 2) uint8      tile rows [r0, r1) that entry's ellipse reaches
    """

    grid: tuple[int, int]
    tile_start: np.ndarray
    gaussian_ids: np.ndarray
    rows: np.ndarray

    @property
    def n_intersections(self) -> int:
        return int(self.gaussian_ids.shape[0])


def depth_order(proj: Projection) -> np.ndarray:
    """Indices of the visible Gaussians sorted front to back (ties keep index order), int32."""
    return _radix_depth_order(proj.radii[:, 0] > 0, proj.depths)


@numba.njit(cache=True)
def _radix_depth_order(visible, depths):
    """Stable LSD radix sort (3 passes of 11 bits) of the visible Gaussians by depth.

    Depths of visible Gaussians are positive (beyond the near plane), and the bit patterns of
    positive float32 numbers sort like the numbers, so the sort runs on those 32-bit keys."""
    n = 0
    for g in range(visible.shape[0]):
        n += visible[g]
    ids = np.empty(n, np.int32)
    keys = np.empty(n, np.uint32)
    bits = depths.view(np.uint32)
    k = 0
    for g in range(visible.shape[0]):
        if visible[g]:
            ids[k], keys[k] = g, bits[g]
            k += 1
    ids_tmp, keys_tmp = np.empty_like(ids), np.empty_like(keys)
    for shift in (0, 11, 22):
        count = np.zeros(2049, np.int64)
        for i in range(n):
            count[((keys[i] >> shift) & 2047) + 1] += 1
        for d in range(2048):
            count[d + 1] += count[d]
        for i in range(n):
            d = (keys[i] >> shift) & 2047
            ids_tmp[count[d]], keys_tmp[count[d]] = ids[i], keys[i]
            count[d] += 1
        ids, ids_tmp = ids_tmp, ids
        keys, keys_tmp = keys_tmp, keys
    return ids


@numba.njit(cache=True, inline="always")
def _strip_rows(g, x0, means2d, conics, ellipse):
    """Pixel rows [lo, hi] (inclusive) where Gaussian g can contribute among the pixel columns
    x0 .. x0 + 15 (hi < lo: none).

    g's alpha reaches alpha_min only inside its ellipse a dx^2 + 2 b dx dy + c dy^2 <= r2. The
    ellipse's part inside the column strip is convex, so those rows are one interval, from its
    lowest to its highest point: the ellipse's own top point when it lies in the strip, else the
    top of the chord on the strip edge nearest to it; the bottom point (the top one mirrored)
    likewise."""
    r2, y_ext, x_top, inv_c = ellipse[g, 0], ellipse[g, 1], ellipse[g, 2], ellipse[g, 3]
    if r2 < 0.0:
        return 0, -1
    if y_ext == np.inf:
        return -(1 << 30), 1 << 30  # degenerate: every row of the rectangle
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
    # rows whose pixel centre row + 0.5 lies in [my + bottom, my + top], with a small margin
    return int(math.ceil(my + bottom - 0.5 - 1e-3)), int(math.floor(my + top - 0.5 + 1e-3))


@numba.njit(parallel=True, cache=True)
def _count_per_chunk(order, means2d, conics, ellipse, tile_rects, strip_start, grid_x, n_tiles, n_chunks, strips):
    """counts[c, t] = number of entries chunk c of the depth order puts in tile t. Also keeps
    each (Gaussian, tile column) strip's rows in strips[strip_start[g] + k] for the fill."""
    counts = np.zeros((n_chunks, n_tiles), np.int64)
    m = order.shape[0]
    for c in numba.prange(n_chunks):
        for i in range(c * m // n_chunks, (c + 1) * m // n_chunks):
            g = order[i]
            for tx in range(tile_rects[g, 0], tile_rects[g, 1]):
                lo, hi = _strip_rows(g, tx * 16, means2d, conics, ellipse)
                k = strip_start[g] + tx - tile_rects[g, 0]
                strips[k, 0], strips[k, 1] = lo, hi
                if hi < lo:
                    continue
                for ty in range(max(tile_rects[g, 2], lo // 16), min(tile_rects[g, 3], hi // 16 + 1)):
                    counts[c, ty * grid_x + tx] += 1
    return counts


@numba.njit(parallel=True, cache=True)
def _fill_per_chunk(order, tile_rects, strip_start, strips, grid_x, cursor, out_ids, out_rows):
    """Write each chunk's entries at its own cursors (cursor[c, t] = first free slot)."""
    n_chunks = cursor.shape[0]
    m = order.shape[0]
    for c in numba.prange(n_chunks):
        for i in range(c * m // n_chunks, (c + 1) * m // n_chunks):
            g = order[i]
            for tx in range(tile_rects[g, 0], tile_rects[g, 1]):
                k = strip_start[g] + tx - tile_rects[g, 0]
                lo, hi = strips[k, 0], strips[k, 1]
                if hi < lo:
                    continue
                for ty in range(max(tile_rects[g, 2], lo // 16), min(tile_rects[g, 3], hi // 16 + 1)):
                    t = ty * grid_x + tx
                    slot = cursor[c, t]
                    out_ids[slot] = g
                    out_rows[slot, 0] = max(0, lo - ty * 16)
                    out_rows[slot, 1] = min(16, hi - ty * 16 + 1)
                    cursor[c, t] = slot + 1


def bin_tiles(proj: Projection, width: int, height: int, order: np.ndarray | None = None) -> TileBins:
    """Build the per-tile front-to-back lists of the visible Gaussians of `proj`."""
    grid_x, grid_y = (width + 15) // 16, (height + 15) // 16
    n_tiles = grid_x * grid_y
    if order is None:
        order = depth_order(proj)
    n_chunks = max(1, min(numba.get_num_threads() * 4, order.shape[0] // 4096 + 1))
    columns = np.where(proj.visible, proj.tile_rects[:, 1] - proj.tile_rects[:, 0], 0)
    strip_start = np.zeros(len(columns) + 1, np.int64)
    np.cumsum(columns, out=strip_start[1:])
    strips = np.empty((int(strip_start[-1]), 2), np.int64)
    counts = _count_per_chunk(
        order, proj.means2d, proj.conics, proj.alpha_ellipse, proj.tile_rects, strip_start, grid_x, n_tiles, n_chunks, strips
    )
    # Slot of (chunk c, tile t): all entries of earlier tiles, then those of earlier chunks in t.
    per_tile = counts.sum(axis=0)
    tile_start = np.zeros(n_tiles + 1, np.int64)
    np.cumsum(per_tile, out=tile_start[1:])
    cursor = tile_start[:-1][None, :] + np.cumsum(counts, axis=0) - counts
    gaussian_ids = np.empty(int(tile_start[-1]), np.int32)
    rows = np.empty((int(tile_start[-1]), 2), np.uint8)
    _fill_per_chunk(order, proj.tile_rects, strip_start, strips, grid_x, np.ascontiguousarray(cursor), gaussian_ids, rows)
    return TileBins((grid_x, grid_y), tile_start, gaussian_ids, rows)
