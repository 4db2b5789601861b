"""Tile binning: every projected Gaussian is listed in each 16x16 tile of its rectangle, and
every tile's list is in front-to-back depth order.

One global sort by depth, then a stable counting fill of the tile lists, leaves each list
sorted without sorting any list on its own. The fill runs in parallel over chunks of the
depth order: each chunk counts its entries per tile, the counts are prefix-summed across
tiles and chunks, and each chunk writes its own disjoint slots.
"""

from __future__ import annotations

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
    """

    grid: tuple[int, int]
    tile_start: np.ndarray
    gaussian_ids: np.ndarray

    @property
    def n_intersections(self) -> int:
        return int(self.gaussian_ids.shape[0])


def depth_order(proj: Projection) -> np.ndarray:
    """Indices of the visible Gaussians sorted front to back (ties keep index order), int32."""
    visible = np.flatnonzero(proj.visible).astype(np.int32)
    return visible[np.argsort(proj.depths[visible], kind="stable")]


@numba.njit(parallel=True, cache=True)
def _count_per_chunk(order, tile_rects, grid_x, n_tiles, n_chunks):
    """counts[c, t] = number of entries chunk c of the depth order puts in tile t."""
    counts = np.zeros((n_chunks, n_tiles), np.int64)
    m = order.shape[0]
    for c in numba.prange(n_chunks):
        for i in range(c * m // n_chunks, (c + 1) * m // n_chunks):
            g = order[i]
            for ty in range(tile_rects[g, 2], tile_rects[g, 3]):
                for tx in range(tile_rects[g, 0], tile_rects[g, 1]):
                    counts[c, ty * grid_x + tx] += 1
    return counts


@numba.njit(parallel=True, cache=True)
def _fill_per_chunk(order, tile_rects, grid_x, cursor, out):
    """Write each chunk's entries at its own cursors (cursor[c, t] = first free slot)."""
    n_chunks = cursor.shape[0]
    m = order.shape[0]
    for c in numba.prange(n_chunks):
        for i in range(c * m // n_chunks, (c + 1) * m // n_chunks):
            g = order[i]
            for ty in range(tile_rects[g, 2], tile_rects[g, 3]):
                for tx in range(tile_rects[g, 0], tile_rects[g, 1]):
                    t = ty * grid_x + tx
                    out[cursor[c, t]] = g
                    cursor[c, t] += 1


def bin_tiles(proj: Projection, width: int, height: int, order: np.ndarray | None = None) -> TileBins:
    """Build the per-tile front-to-back lists of the visible Gaussians of `proj`."""
    grid_x, grid_y = (width + 15) // 16, (height + 15) // 16
    n_tiles = grid_x * grid_y
    if order is None:
        order = depth_order(proj)
    n_chunks = max(1, min(numba.get_num_threads() * 4, order.shape[0] // 4096 + 1))
    counts = _count_per_chunk(order, proj.tile_rects, grid_x, n_tiles, n_chunks)
    # Slot of (chunk c, tile t): all entries of earlier tiles, then those of earlier chunks in t.
    per_tile = counts.sum(axis=0)
    tile_start = np.zeros(n_tiles + 1, np.int64)
    np.cumsum(per_tile, out=tile_start[1:])
    cursor = tile_start[:-1][None, :] + np.cumsum(counts, axis=0) - counts
    gaussian_ids = np.empty(int(tile_start[-1]), np.int32)
    _fill_per_chunk(order, proj.tile_rects, grid_x, np.ascontiguousarray(cursor), gaussian_ids)
    return TileBins((grid_x, grid_y), tile_start, gaussian_ids)
