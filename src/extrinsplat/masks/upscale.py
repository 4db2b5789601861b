"""The fast path of the automatic masks: mask statistics and crops straight from SAM's low-res logits.

Every full-resolution logit of SamOnnx.upscale is a convex combination of a few low-res logits;
reading that linear map tile by tile decides most tiles without computing them, and computes the
rest with the reference's float32 operations in the same order (bit for bit).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from extrinsplat.masks.candidates import MaskCandidate

# -- fast path: statistics and crops straight from the low-res logits ------------------------
#
# The reference path upscales every mask that passes the IoU filter to the full image (two
# sparse products per mask), then counts and crops it. The fast path reads the same linear map
# (SamOnnx.upscale_maps: each full-resolution logit is a convex combination of a few low-res
# logits) tile by tile: a tile of TILE x TILE pixels whose low-res support (counted in summed-area
# tables) lies entirely above a threshold by a margin is entirely above it, entirely below
# likewise, and only the tiles in between (along the mask's edges) are computed, with the float32
# operations of SamOnnx.upscale in the same order, so every pixel gets the reference's value bit
# for bit.
#
# The margin: with weights w_i >= 0 summing to 1 up to float32 rounding, sum w_i L_i - tau =
# sum w_i (L_i - tau) + tau (sum w_i - 1), and the two-pass float32 evaluation errs by at most
# ~2 k eps sum w_i |L_i| (k <= 4 taps per axis). When every L_i > tau + m the computed value
# exceeds tau as long as m > ~1e-6 (1 + |tau|); MARGIN = 1e-4 keeps a factor 100 in hand
# (likewise below). Non-finite logits go to the reference path.

TILE = 8  # full-resolution pixels per tile side
MARGIN = 1e-4  # relative margin m / (1 + |threshold|) of a tile decided without computing it


@dataclass(frozen=True)
class UpscaleTiles:
    """SamOnnx.upscale's linear map as CSR arrays, with the image cut into tiles.

    Attributes
    ----------
    my_ptr, my_idx, my_val : numpy.ndarray
        CSR (int64 indptr, int64 indices, float32 data) of my (H, rows).
    mx_ptr, mx_idx, mx_val : numpy.ndarray
        CSR likewise of mx (W, cols).
    y_edges, x_edges : numpy.ndarray
        (n_tiles + 1,) int64 pixel edges of the tile rows / columns.
    y_support : numpy.ndarray
        (n_tile_rows, 2) int64 first and last low-res row read by a tile row.
    x_support : numpy.ndarray
        (n_tile_cols, 2) int64 likewise for the low-res columns.
    rows, cols : int
        The low-res extent the map reads.
    """

    my_ptr: np.ndarray
    my_idx: np.ndarray
    my_val: np.ndarray
    mx_ptr: np.ndarray
    mx_idx: np.ndarray
    mx_val: np.ndarray
    y_edges: np.ndarray
    y_support: np.ndarray
    x_edges: np.ndarray
    x_support: np.ndarray
    rows: int
    cols: int


def upscale_tiles(my, mx, tile: int = TILE) -> UpscaleTiles | None:
    """Cut the sparse upscale maps of `SamOnnx.upscale_maps` into tiles.

    Parameters
    ----------
    my, mx : scipy.sparse matrix
        (H, rows) and (W, cols) float maps from low-res rows / columns to image rows / columns.
    tile : int, optional
        Tile side, in pixels.

    Returns
    -------
    UpscaleTiles or None
        The tiles; None when a row reads nothing (then the fast path's bounds would not hold).
    """
    parts = []
    for m in (my, mx):
        m = m.tocsr().astype(np.float32)
        m.sort_indices()  # the reference's accumulation order
        ptr, idx = m.indptr.astype(np.int64), m.indices.astype(np.int64)
        if (np.diff(ptr) == 0).any():
            return None
        edges = np.append(np.arange(0, m.shape[0], tile), m.shape[0]).astype(np.int64)
        first = np.minimum.reduceat(idx[ptr[:-1]], edges[:-1])  # sorted rows: first entry is the minimum
        last = np.maximum.reduceat(idx[ptr[1:] - 1], edges[:-1])
        parts.append((ptr, idx, m.data, edges, np.stack([first, last], 1), m.shape[1]))
    (yp, yi, yv, ye, ys, rows), (xp, xi, xv, xe, xs, cols) = parts
    return UpscaleTiles(yp, yi, yv, xp, xi, xv, ye, ys, xe, xs, rows, cols)


@numba.njit(cache=True)
def _count_tables(lk, below, above, n_below, n_above):
    """Summed-area tables of the low-res logits lk (rows, cols).

    n_below[r, c] = how many of lk[:r, :c] are <= below, n_above likewise > above
    ((rows + 1, cols + 1) int32, row/col 0 zero).
    """
    for r in range(lk.shape[0]):
        run_b, run_a = 0, 0
        for c in range(lk.shape[1]):
            v = lk[r, c]
            run_b += v <= below
            run_a += v > above
            n_below[r + 1, c + 1] = n_below[r, c + 1] + run_b
            n_above[r + 1, c + 1] = n_above[r, c + 1] + run_a


@numba.njit(cache=True)
def _tile_state(n_below, n_above, r0, r1, c0, c1):
    """Whether a tile is decided without computing it.

    0 when every low-res logit of rows r0..r1, cols c0..c1 is below, 2 when every one is above,
    1 otherwise (then the tile is computed).
    """
    area = (r1 - r0 + 1) * (c1 - c0 + 1)
    if n_below[r1 + 1, c1 + 1] - n_below[r0, c1 + 1] - n_below[r1 + 1, c0] + n_below[r0, c0] == area:
        return 0
    if n_above[r1 + 1, c1 + 1] - n_above[r0, c1 + 1] - n_above[r1 + 1, c0] + n_above[r0, c0] == area:
        return 2
    return 1


@numba.njit(cache=True)
def _upscale_block(low, ya, yb, xa, xb, r0, r1, my_ptr, my_idx, my_val, mx_ptr, mx_idx, mx_val, tmp, out):
    """Upscale one block of pixels exactly as SamOnnx.upscale does.

    out[:yb-ya, :xb-xa] = upscaled logits of pixels [ya, yb) x [xa, xb) (low-res rows r0..r1
    hold their support): along x, then along y, each sum accumulated in float32 from 0 in the
    order of the CSR entries, as scipy's product in SamOnnx.upscale does.
    """
    for r in range(r0, r1 + 1):
        for x in range(xa, xb):
            acc = np.float32(0.0)
            for e in range(mx_ptr[x], mx_ptr[x + 1]):
                acc += mx_val[e] * low[r, mx_idx[e]]
            tmp[r - r0, x - xa] = acc
    for y in range(ya, yb):
        for x in range(xa, xb):
            acc = np.float32(0.0)
            for e in range(my_ptr[y], my_ptr[y + 1]):
                acc += my_val[e] * tmp[my_idx[e] - r0, x - xa]
            out[y - ya, x - xa] = acc


@numba.njit(cache=True)
def _mask_kernel(
    low,
    my_ptr,
    my_idx,
    my_val,
    mx_ptr,
    mx_idx,
    mx_val,
    y_edges,
    y_support,
    x_edges,
    x_support,
    thresholds,
    margins,
    counts,
    boxes,
    bits,
):
    """Counts, boxes and packed bits of the upscaled masks, tile by tile.

    For each mask k of low (n, rows, cols): counts[k, j] = pixels of the upscaled logits >
    thresholds[j] (ascending), boxes[k] = (x0, y0, x1, y1) exclusive box of those > thresholds[1]
    (untouched when there are none), bits[k] (H, ceil(W / 8)) uint8 = that mask packed as
    np.packbits does (byte b holds pixels 8b..8b+7, the first in the highest bit): tile columns
    are 8 pixels wide, so one tile row is one byte.
    """
    max_rows = 0
    for ty in range(len(y_edges) - 1):
        max_rows = max(max_rows, y_support[ty, 1] - y_support[ty, 0] + 1)
    tmp = np.empty((max_rows, TILE), np.float32)
    out = np.empty((TILE, TILE), np.float32)
    n_below = np.zeros((low.shape[1] + 1, low.shape[2] + 1), np.int32)
    n_above = np.zeros_like(n_below)
    t0, t1, t2 = thresholds[0], thresholds[1], thresholds[2]
    for k in range(low.shape[0]):
        lk = low[k]
        _count_tables(lk, t0 - margins[0], t2 + margins[2], n_below, n_above)
        n0, n1, n2 = 0, 0, 0  # local counters: the compiler keeps them in registers
        y_lo, y_hi, x_lo, x_hi = 1 << 62, -1, 1 << 62, -1
        for ty in range(len(y_edges) - 1):
            ya, yb, r0, r1 = y_edges[ty], y_edges[ty + 1], y_support[ty, 0], y_support[ty, 1]
            for tx in range(len(x_edges) - 1):
                xa, xb, c0, c1 = x_edges[tx], x_edges[tx + 1], x_support[tx, 0], x_support[tx, 1]
                state = _tile_state(n_below, n_above, r0, r1, c0, c1)
                if state == 0:  # below every threshold
                    for y in range(ya, yb):
                        bits[k, y, tx] = 0
                    continue
                if state == 2:  # above every threshold
                    area = (yb - ya) * (xb - xa)
                    n0 += area
                    n1 += area
                    n2 += area
                    y_lo, y_hi, x_lo, x_hi = min(y_lo, ya), max(y_hi, yb - 1), min(x_lo, xa), max(x_hi, xb - 1)
                    full = np.uint8((0xFF << (TILE - (xb - xa))) & 0xFF)
                    for y in range(ya, yb):
                        bits[k, y, tx] = full
                    continue
                _upscale_block(lk, ya, yb, xa, xb, r0, r1, my_ptr, my_idx, my_val, mx_ptr, mx_idx, mx_val, tmp, out)
                for y in range(ya, yb):
                    byte, first, last = 0, TILE, -1
                    for i in range(xb - xa):
                        v = out[y - ya, i]
                        n0 += v > t0
                        n2 += v > t2
                        if v > t1:
                            byte |= 0x80 >> i
                            first = min(first, i)
                            last = i
                    bits[k, y, tx] = byte
                    if last >= 0:
                        n1 += _popcount8(byte)
                        y_lo, y_hi, x_lo, x_hi = min(y_lo, y), max(y_hi, y), min(x_lo, xa + first), max(x_hi, xa + last)
        counts[k, 0], counts[k, 1], counts[k, 2] = n0, n1, n2
        if y_hi >= 0:
            boxes[k, 0], boxes[k, 1], boxes[k, 2], boxes[k, 3] = x_lo, y_lo, x_hi + 1, y_hi + 1


@numba.njit(cache=True)
def _popcount8(byte):
    n = 0
    while byte:
        byte &= byte - 1
        n += 1
    return n


def _thresholds(threshold: float, offset: float):
    """The float32 thresholds (t - offset, t, t + offset) and their tile margins.

    The thresholds are rounded as the reference compares float32 logits with them; the margins
    bound the tiles decided without computing them.
    """
    t = np.array([threshold - offset, threshold, threshold + offset], np.float64).astype(np.float32)
    return t, (MARGIN * (1.0 + np.abs(t))).astype(np.float32)


def upscaled_masks(low: np.ndarray, tiles: UpscaleTiles, threshold: float = 0.0, offset: float = 1.0):
    """What SamOnnx.upscale's logits give, without forming them.

    Parameters
    ----------
    low : numpy.ndarray
        (n, >= rows, >= cols) float32 low-res logits.
    tiles : UpscaleTiles
        The tiled upscale map (see `upscale_tiles`).
    threshold : float, optional
        Logit threshold of a mask.
    offset : float, optional
        Logit offset of the stability score.

    Returns
    -------
    counts : numpy.ndarray
        (n, 3) int64 pixels > threshold - offset, > threshold, > threshold + offset.
    boxes : numpy.ndarray
        (n, 4) int64 (x0, y0, x1, y1), exclusive ends, of the mask > threshold (zeros when empty).
    bits : numpy.ndarray
        (n, H, ceil(W / 8)) uint8, the masks packed along x (as np.packbits).
    """
    low = np.ascontiguousarray(low[:, : tiles.rows, : tiles.cols], np.float32)
    t, m = _thresholds(threshold, offset)
    n, height = len(low), int(tiles.y_edges[-1])
    counts, boxes = np.zeros((n, 3), np.int64), np.zeros((n, 4), np.int64)
    bits = np.empty((n, height, len(tiles.x_edges) - 1), np.uint8)
    _mask_kernel(
        low,
        tiles.my_ptr,
        tiles.my_idx,
        tiles.my_val,
        tiles.mx_ptr,
        tiles.mx_idx,
        tiles.mx_val,
        tiles.y_edges,
        tiles.y_support,
        tiles.x_edges,
        tiles.x_support,
        t,
        m,
        counts,
        boxes,
        bits,
    )
    return counts, boxes, bits


@dataclass(frozen=True)
class PackedMask:
    """A mask candidate whose box crop is kept packed 8 pixels a byte until NMS has chosen it.

    Attributes
    ----------
    box_ : tuple of int
        (x0, y0, x1, y1) in pixels, exclusive ends.
    bits : numpy.ndarray
        (h, n_bytes) uint8 packed crop, covering columns 8 * (x0 // 8) onwards.
    score : float
        Predicted IoU.
    stability : float
        Stability score.
    """

    box_: tuple[int, int, int, int]  # (x0, y0, x1, y1), exclusive ends
    bits: np.ndarray
    score: float
    stability: float

    @property
    def box(self) -> np.ndarray:
        """(4,) int64 box (x0, y0, x1, y1), exclusive ends."""
        return np.array(self.box_, np.int64)

    def unpack(self) -> MaskCandidate:
        """The same mask as a MaskCandidate with a bool crop."""
        x0, y0, x1, _ = self.box_
        skip = x0 - TILE * (x0 // TILE)
        crop = np.unpackbits(self.bits, axis=1, count=skip + x1 - x0)[:, skip:].view(bool)
        return MaskCandidate(y0, x0, np.ascontiguousarray(crop), self.score, self.stability)


def packed_crop(bits: np.ndarray, box, score: float, stability: float) -> PackedMask:
    """Cut one mask's box out of its packed bits.

    Parameters
    ----------
    bits : numpy.ndarray
        (H, ceil(W / 8)) uint8 packed mask from `upscaled_masks`.
    box : array_like
        (4,) int box (x0, y0, x1, y1), exclusive ends.
    score : float
        Predicted IoU.
    stability : float
        Stability score.

    Returns
    -------
    PackedMask
        The packed crop.
    """
    x0, y0, x1, y1 = (int(v) for v in box)
    crop = bits[y0:y1, x0 // TILE : -(-x1 // TILE)].copy()
    return PackedMask((x0, y0, x1, y1), crop, float(score), float(stability))
