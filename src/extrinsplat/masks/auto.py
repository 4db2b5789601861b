"""Automatic masks at three granularities from a SAM-family model (masks.sam.SamOnnx).

The multi-granularity masks of ExtrinSplat (CVPR 2026), Sec. 3.2 (data preparation): SAM with
grid point prompts gives masks at three levels (whole, part, subpart) for every view::

    labels = generate_label_images(model, rgb)            # (3, H, W) int32, local ids per level

The paper then tracks the first frame's masks with DAM2SAM; here every view is segmented on its
own and `extrinsplat.masks.association` gives the masks scene-wide ids.

The steps follow Segment Anything's automatic mask generator (no crops):

1. a regular grid of point prompts (points_per_side^2, decoded points_per_batch at a time);
2. each point's three multimask outputs are its three granularities, ranked by area: the largest
   is level 0 (whole), the middle level 1 (part), the smallest level 2 (subpart). SAM was trained
   to give whole / part / subpart for an ambiguous point but the order of its output tokens is
   not a documented granularity order, so the area rank is used (ties: the later token wins);
3. a mask is kept when its predicted IoU > pred_iou_thresh and its stability score (IoU of the
   mask thresholded at +offset and -offset around the logit threshold) >= stability_score_thresh;
4. per level, greedy box NMS by predicted IoU (boxes with exclusive ends, pixel areas);
5. small-region cleanup of the masks NMS kept: holes, then islands, smaller than min_region_area
   pixels (8-connected, cv2.connectedComponentsWithStats) are removed (when every island is
   small the largest stays, ties: the first in raster order); a second NMS then prefers
   untouched masks (score 1 for unchanged, 0 for changed), as SAM does;
6. per level, one non-overlapping label image: masks are painted largest first, so a smaller
   mask lands on top of a larger one. After NMS the overlaps left within a level are mostly
   nestings (a point on a mug's handle may rank the handle as its "whole" while another point
   gives the whole mug); painting small on top keeps both, the large mask keeping the rest of its
   pixels, whereas painting by score would let a large mask erase every small object on it.
   A mask left with fewer than min_label_area visible pixels is dropped (and what it covered
   repainted); ids are 1..K in painting order (largest first).

Ids are local to the image; the association across views is a separate step.

Two paths give the same candidates and label images (tests/test_auto_masks.py compares them):
the reference (reference=True) upscales every mask that passes the IoU filter to the full image
with SamOnnx.upscale and cleans each kept mask on the full image; the default fast path reads
areas, stability scores, boxes and the masks themselves (packed 8 pixels a byte until NMS has
chosen them) from the low-res logits tile by tile with Numba kernels, computing only the tiles
along a mask's edges, bit for bit as the reference does, and cleans each kept mask on its box
padded by one pixel. See "fast path" below for why the tiles it skips are exact.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numba
import numpy as np

from extrinsplat.masks.sam import ImageEmbedding, SamOnnx

N_LEVELS = 3


@dataclass(frozen=True)
class AutoMaskSettings:
    """Parameters of the automatic mask generator (SAM's defaults where SAM has one).

    Attributes
    ----------
    points_per_side : int
        Grid of points_per_side^2 point prompts.
    points_per_batch : int
        Prompts per decoder call (when the decoder takes batches).
    pred_iou_thresh : float
        Keep masks whose predicted IoU is above this, in [0, 1].
    stability_score_thresh : float
        ... and whose stability score is at least this, in [0, 1].
    stability_score_offset : float
        Logit offset (>= 0) of the stability score.
    box_nms_thresh : float
        Box IoU in [0, 1] above which the lower-scored mask is dropped.
    min_region_area : int
        Holes and islands below this many pixels are removed (0: off).
    min_label_area : int
        Masks with fewer visible pixels after overlap resolution are dropped.
    mask_threshold : float
        Logit threshold of a mask.

    Raises
    ------
    ValueError
        On construction, for a value outside its range.
    """

    points_per_side: int = 32  # grid of points_per_side^2 point prompts
    points_per_batch: int = 64  # prompts per decoder call (when the decoder takes batches)
    pred_iou_thresh: float = 0.88  # keep masks whose predicted IoU is above this
    stability_score_thresh: float = 0.95  # ... and whose stability score is at least this
    stability_score_offset: float = 1.0  # logit offset of the stability score
    box_nms_thresh: float = 0.7  # box IoU above which the lower-scored mask is dropped
    min_region_area: int = 100  # holes and islands below this many pixels are removed (0: off)
    min_label_area: int = 100  # masks with fewer visible pixels after overlap resolution are dropped
    mask_threshold: float = 0.0  # logit threshold of a mask

    def __post_init__(self):
        for name in ("points_per_side", "points_per_batch", "min_region_area", "min_label_area"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool):
                raise ValueError(f"{name} must be a whole number, got {value!r}")
        if self.points_per_side < 1 or self.points_per_batch < 1:
            raise ValueError("points_per_side and points_per_batch must be >= 1")
        for name in ("pred_iou_thresh", "stability_score_thresh", "box_nms_thresh"):  # NaN fails too
            if not 0.0 <= float(getattr(self, name)) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.min_region_area < 0 or self.min_label_area < 0 or not self.stability_score_offset >= 0:
            raise ValueError("min_region_area, min_label_area and stability_score_offset must be >= 0")
        if not np.isfinite(self.mask_threshold):
            raise ValueError(f"mask_threshold must be a finite logit, got {self.mask_threshold}")


@dataclass(frozen=True)
class MaskCandidate:
    """One mask, stored as its bounding-box crop.

    Attributes
    ----------
    y0, x0 : int
        Top-left pixel of the crop in the image.
    crop : numpy.ndarray
        (h, w) bool mask within its bounding box.
    score : float
        The decoder's predicted IoU.
    stability : float
        Stability score in [0, 1].
    """

    y0: int
    x0: int
    crop: np.ndarray
    score: float  # predicted IoU
    stability: float

    @property
    def box(self) -> np.ndarray:
        """(x0, y0, x1, y1) int64 with exclusive ends."""
        h, w = self.crop.shape
        return np.array([self.x0, self.y0, self.x0 + w, self.y0 + h], np.int64)

    @property
    def area(self) -> int:
        """The mask's area, in pixels."""
        return int(self.crop.sum())

    def full(self, shape: tuple[int, int]) -> np.ndarray:
        """The mask as an (H, W) bool image."""
        out = np.zeros(shape, bool)
        h, w = self.crop.shape
        out[self.y0 : self.y0 + h, self.x0 : self.x0 + w] = self.crop
        return out


def candidate_from_mask(mask: np.ndarray, score: float, stability: float) -> MaskCandidate | None:
    """Crop a mask to its bounding box.

    Parameters
    ----------
    mask : numpy.ndarray
        (H, W) bool mask.
    score : float
        Predicted IoU.
    stability : float
        Stability score.

    Returns
    -------
    MaskCandidate or None
        The cropped mask; None when it is empty.
    """
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    if len(rows) == 0:
        return None
    y0, y1, x0, x1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    return MaskCandidate(int(y0), int(x0), mask[y0:y1, x0:x1].copy(), float(score), float(stability))


# -- post-processing primitives --------------------------------------------------------------


def point_grid(points_per_side: int) -> np.ndarray:
    """The point prompts of SAM's automatic generator: the cell centres of an n x n grid.

    Parameters
    ----------
    points_per_side : int
        n, points per side.

    Returns
    -------
    numpy.ndarray
        (n^2, 2) float64 points (x, y) in [0, 1] of the image's width and height, row by row.
    """
    c = (np.arange(points_per_side) + 0.5) / points_per_side
    x, y = np.meshgrid(c, c)
    return np.stack([x.ravel(), y.ravel()], 1)


def stability_score(logits: np.ndarray, threshold: float = 0.0, offset: float = 1.0) -> np.ndarray:
    """SAM's stability score: the IoU of a mask thresholded above and below its threshold.

    Parameters
    ----------
    logits : numpy.ndarray
        (..., H, W) float mask logits.
    threshold : float, optional
        Logit threshold t of the mask.
    offset : float, optional
        Logit offset.

    Returns
    -------
    numpy.ndarray
        (...,) float64 |logits > t + offset| / |logits > t - offset|, 0 where the latter is empty.
    """
    inter = np.count_nonzero(logits > threshold + offset, axis=(-2, -1))
    union = np.count_nonzero(logits > threshold - offset, axis=(-2, -1))
    return np.where(union > 0, inter / np.maximum(union, 1), 0.0)


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise IoU of two sets of boxes.

    Parameters
    ----------
    a, b : numpy.ndarray
        (n, 4) and (m, 4) boxes (x0, y0, x1, y1) in pixels, exclusive ends.

    Returns
    -------
    numpy.ndarray
        (n, m) float64 IoU in [0, 1]; 0 for two empty boxes.
    """
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    lo = np.maximum(a[:, None, :2], b[None, :, :2])
    hi = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(hi - lo, 0, None), -1)
    area_a = np.prod(a[:, 2:] - a[:, :2], -1)
    area_b = np.prod(b[:, 2:] - b[:, :2], -1)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1), 0.0)


def box_nms(boxes: np.ndarray, scores: np.ndarray, iou_thresh: float) -> np.ndarray:
    """Greedy non-maximum suppression of boxes.

    A box is dropped when its IoU with a kept higher-scored box is above `iou_thresh`.

    Parameters
    ----------
    boxes : numpy.ndarray
        (n, 4) boxes (x0, y0, x1, y1), exclusive ends.
    scores : numpy.ndarray
        (n,) float scores.
    iou_thresh : float
        IoU above which the lower-scored box is dropped.

    Returns
    -------
    numpy.ndarray
        int64 indices of the kept boxes, highest score first (ties: earlier index first).
    """
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    order = np.argsort(-np.asarray(scores, np.float64), kind="stable")
    keep = []
    alive = np.ones(len(order), bool)
    iou = box_iou(boxes[order], boxes[order]) if len(order) else np.zeros((0, 0))
    for i in range(len(order)):
        if alive[i]:
            keep.append(order[i])
            alive[i + 1 :] &= iou[i, i + 1 :] <= iou_thresh
    return np.array(keep, np.int64)


def remove_small_regions(mask: np.ndarray, min_area: int, mode: str) -> tuple[np.ndarray, bool]:
    """Fill small holes or drop small islands of a mask (8-connected regions).

    Parameters
    ----------
    mask : numpy.ndarray
        (H, W) bool mask.
    min_area : int
        Regions of fewer pixels are removed; if every island is small, the largest is kept.
    mode : {"holes", "islands"}
        What to remove.

    Returns
    -------
    mask : numpy.ndarray
        (H, W) bool cleaned mask.
    changed : bool
        Whether anything was removed.

    Raises
    ------
    ValueError
        For an unknown mode.
    """
    if mode not in ("holes", "islands"):
        raise ValueError(f"mode must be 'holes' or 'islands', got {mode!r}")
    holes = mode == "holes"
    working = (mask != holes).astype(np.uint8)  # the background for holes, the mask for islands
    n, regions, stats, _ = cv2.connectedComponentsWithStats(working, connectivity=8)
    sizes = stats[1:, cv2.CC_STAT_AREA]
    small = np.flatnonzero(sizes < min_area) + 1
    if len(small) == 0:
        return mask, False
    if holes:
        return np.isin(regions, np.concatenate([[0], small])), True
    big = np.setdiff1d(np.arange(1, n), small)
    if len(big) == 0:
        big = np.array([_largest_region(regions, sizes)])
    return np.isin(regions, big), True


def _largest_region(regions: np.ndarray, sizes: np.ndarray) -> int:
    """Label (>= 1) of the largest region, sizes[k] being region k + 1's area.

    Ties go to the region whose first pixel comes first in raster order (cv2's label order
    depends on its scan blocks, this rule does not, so a mask and its bounding-box crop agree).
    """
    best = np.flatnonzero(sizes == sizes.max()) + 1
    if len(best) == 1:
        return int(best[0])
    first = [np.flatnonzero(regions.ravel() == k)[0] for k in best]
    return int(best[int(np.argmin(first))])


def label_image(candidates: list[MaskCandidate], shape: tuple[int, int], min_label_area: int = 0) -> np.ndarray:
    """Paint masks into one non-overlapping label image, largest first and smaller ones on top.

    A mask left with fewer than max(min_label_area, 1) visible pixels is dropped and the picture
    repainted without it (so what it covered shows again), until every mask left is big enough.

    Parameters
    ----------
    candidates : list of MaskCandidate
        The masks of one level.
    shape : tuple of int
        (H, W) image size.
    min_label_area : int, optional
        Least visible area of a mask, in pixels.

    Returns
    -------
    numpy.ndarray
        (H, W) int32 labels; ids 1..K, largest mask first; 0 for no mask.
    """
    order = sorted(range(len(candidates)), key=lambda i: -candidates[i].area)  # stable: ties keep order
    kept = [candidates[i] for i in order]
    while True:
        labels = np.zeros(shape, np.int32)
        for k, c in enumerate(kept, start=1):
            h, w = c.crop.shape
            labels[c.y0 : c.y0 + h, c.x0 : c.x0 + w][c.crop] = k
        visible = np.bincount(labels.ravel(), minlength=len(kept) + 1)[1:]
        big = visible >= max(min_label_area, 1)
        if big.all():
            return labels
        kept = [c for c, b in zip(kept, big) if b]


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


# -- the generator --------------------------------------------------------------------------


def granularity_ranks(low_res_logits: np.ndarray, threshold: float = 0.0) -> np.ndarray:
    """The granularity level of each multimask output, ranked by area.

    Parameters
    ----------
    low_res_logits : numpy.ndarray
        (B, 3, h, w) float multimask logits.
    threshold : float, optional
        Logit threshold of a mask.

    Returns
    -------
    numpy.ndarray
        (B, 3) int64 level of each output: 0 for the largest area, 2 for the smallest (ties:
        the later output is the larger).
    """
    area = (low_res_logits > threshold).sum((-2, -1), dtype=np.int64)
    m = area.shape[1]
    key = area * m + np.arange(m)  # the token index breaks ties
    order = np.argsort(-key, axis=1, kind="stable")
    ranks = np.empty_like(order)
    np.put_along_axis(ranks, order, np.arange(m)[None, :], axis=1)
    return ranks


def generate_candidates(
    model: SamOnnx, image_or_embedding, settings: AutoMaskSettings = AutoMaskSettings(), *, reference: bool = False
):
    """Steps 1-5 of the module docstring: per level, the masks kept after filtering, NMS and cleanup.

    Parameters
    ----------
    model : SamOnnx
        The SAM-family model.
    image_or_embedding : numpy.ndarray or ImageEmbedding
        (H, W, 3) uint8 RGB image, or its embedding.
    settings : AutoMaskSettings, optional
        Generator parameters.
    reference : bool, optional
        True: the plain NumPy path (every mask upscaled to the full image, cleanup on full
        images); the default fast path gives the same candidates.

    Returns
    -------
    list of list of MaskCandidate
        Three lists, levels 0 (whole), 1 (part), 2 (subpart).
    """
    emb = image_or_embedding if isinstance(image_or_embedding, ImageEmbedding) else model.embed(image_or_embedding)
    height, width = emb.image_size
    points = point_grid(settings.points_per_side) * np.array([width, height], np.float64)
    per_level: list[list[MaskCandidate]] = [[] for _ in range(N_LEVELS)]
    for start in range(0, len(points), settings.points_per_batch):
        batch = points[start : start + settings.points_per_batch, None, :]
        low, iou = model.predict_low_res(emb, batch, np.ones(batch.shape[:2]))
        keep = model.multimask_slice(low.shape[1])
        low, iou = low[:, keep], iou[:, keep]
        tiles = None if reference else _tiles_for(model, emb, low.shape[-2:])
        found = (
            _filtered(model, emb, low, iou, settings)
            if tiles is None
            else _filtered_fast(model, emb, low, iou, settings, tiles)
        )
        for level, candidate in found:
            per_level[level].append(candidate)
    shape = (height, width)
    return [_clean_level(c, shape, settings, in_box=not reference) for c in per_level]


def _tiles_for(model: SamOnnx, emb: ImageEmbedding, low_shape) -> UpscaleTiles | None:
    """The tiles of the model's upscale map for this image, cached on the model."""
    key = (tuple(low_shape), emb.image_size, emb.resized)
    cache = model.__dict__.setdefault("_auto_tiles", {})
    if key not in cache:
        cache.clear()
        cache[key] = upscale_tiles(*model.upscale_maps(low_shape, emb))
    return cache[key]


def _filtered(model: SamOnnx, emb: ImageEmbedding, low: np.ndarray, iou: np.ndarray, settings: AutoMaskSettings):
    """Yield (level, MaskCandidate) for the masks of one batch that pass the IoU and stability tests."""
    rows, cols = model.low_res_extent(low.shape[-2:], emb)
    ranks = granularity_ranks(low[..., :rows, :cols], settings.mask_threshold)
    b_idx, m_idx = np.nonzero(iou > settings.pred_iou_thresh)  # cheap filter first, on all outputs
    for start in range(0, len(b_idx), 16):  # upscale 16 masks at a time to bound memory
        bs, ms = b_idx[start : start + 16], m_idx[start : start + 16]
        logits = model.upscale(low[bs, ms], emb)
        stability = stability_score(logits, settings.mask_threshold, settings.stability_score_offset)
        for j in np.flatnonzero(stability >= settings.stability_score_thresh):
            c = candidate_from_mask(logits[j] > settings.mask_threshold, iou[bs[j], ms[j]], stability[j])
            if c is not None:
                yield int(ranks[bs[j], ms[j]]), c


def _nms(candidates: list[MaskCandidate], scores, thresh: float) -> list[MaskCandidate]:
    if not candidates:
        return []
    keep = box_nms(np.stack([c.box for c in candidates]), scores, thresh)
    return [candidates[i] for i in keep]


def _filtered_fast(model: SamOnnx, emb: ImageEmbedding, low, iou, settings: AutoMaskSettings, tiles: UpscaleTiles):
    """As _filtered, from the low-res logits (upscaled_masks), yielding PackedMasks."""
    b_idx, m_idx = np.nonzero(iou > settings.pred_iou_thresh)
    selected = low[:, :, : tiles.rows, : tiles.cols][b_idx, m_idx]  # (n, rows, cols), contiguous
    if not np.isfinite(selected).all():
        yield from _filtered(model, emb, low, iou, settings)
        return
    rows, cols = model.low_res_extent(low.shape[-2:], emb)
    ranks = granularity_ranks(low[..., :rows, :cols], settings.mask_threshold)
    counts, boxes, bits = upscaled_masks(selected, tiles, settings.mask_threshold, settings.stability_score_offset)
    inter, union = counts[:, 2], counts[:, 0]
    stability = np.where(union > 0, inter / np.maximum(union, 1), 0.0)
    for j in np.flatnonzero((stability >= settings.stability_score_thresh) & (counts[:, 1] > 0)):
        b, m = b_idx[j], m_idx[j]
        yield int(ranks[b, m]), packed_crop(bits[j], boxes[j], iou[b, m], stability[j])


def clean_candidate(c: MaskCandidate, shape: tuple[int, int], min_area: int) -> tuple[MaskCandidate | None, bool]:
    """Small-region cleanup of one candidate, computed on its box.

    The same as `remove_small_regions` (holes, then islands) of ``c.full(shape)``. The holes are
    the background components of the box padded with one row/column of background where it is
    inside the image; the image beyond that padding is background too and joins the components
    on the padding, so their areas get its pixels added. A hole to fill that reaches the padding
    (only when the image is small) is done on the full image.

    Parameters
    ----------
    c : MaskCandidate
        The mask.
    shape : tuple of int
        (H, W) image size.
    min_area : int
        Holes and islands of fewer pixels are removed.

    Returns
    -------
    candidate : MaskCandidate or None
        The cleaned mask; None when nothing is left.
    changed : bool
        Whether anything was removed.
    """
    (H, W), (h, w) = shape, c.crop.shape
    py0, px0, py1, px1 = max(c.y0 - 1, 0), max(c.x0 - 1, 0), min(c.y0 + h + 1, H), min(c.x0 + w + 1, W)
    inner = (slice(c.y0 - py0, c.y0 - py0 + h), slice(c.x0 - px0, c.x0 - px0 + w))
    padded = np.zeros((py1 - py0, px1 - px0), bool)
    padded[inner] = c.crop
    _, regions, stats, _ = cv2.connectedComponentsWithStats((~padded).astype(np.uint8), connectivity=8)
    sizes = stats[:, cv2.CC_STAT_AREA].astype(np.int64)
    bands = (  # (pixels of the image beyond the padded box on one side, a padding pixel next to them)
        (py0 * W, (0, 0)), ((H - py1) * W, (-1, 0)),
        ((py1 - py0) * px0, (0, 0)), ((py1 - py0) * (W - px1), (0, -1)),
    )  # fmt: skip
    for pixels, at in bands:
        if pixels:
            sizes[regions[at]] += pixels
    small = np.flatnonzero(sizes[1:] < min_area) + 1
    mask = c.crop
    if len(small):
        on_padding = np.ones(padded.shape, bool)
        on_padding[inner] = False
        if np.isin(small, regions[on_padding]).any():
            return _clean_full(c, shape, min_area)
        mask = mask | np.isin(regions[inner], small)
    mask, islands_changed = remove_small_regions(mask, min_area, "islands")  # islands lie inside the box
    changed = bool(len(small)) or islands_changed
    if not changed:
        return c, False
    new = candidate_from_mask(mask, c.score, c.stability)
    return (None if new is None else replace(new, y0=new.y0 + c.y0, x0=new.x0 + c.x0)), True


def _clean_full(c: MaskCandidate, shape, min_area: int) -> tuple[MaskCandidate | None, bool]:
    """The reference cleanup of one candidate, on the full image."""
    mask, holes_changed = remove_small_regions(c.full(shape), min_area, "holes")
    mask, islands_changed = remove_small_regions(mask, min_area, "islands")
    changed = holes_changed or islands_changed
    return (candidate_from_mask(mask, c.score, c.stability) if changed else c), changed


def _clean_level(
    candidates: list[MaskCandidate], shape, settings: AutoMaskSettings, in_box: bool = True
) -> list[MaskCandidate]:
    """NMS, small-region cleanup, then a second NMS that prefers untouched masks (step 5)."""
    kept = _nms(candidates, [c.score for c in candidates], settings.box_nms_thresh)
    kept = [c.unpack() if isinstance(c, PackedMask) else c for c in kept]
    if settings.min_region_area <= 0 or not kept:
        return kept
    clean = clean_candidate if in_box else _clean_full
    cleaned, unchanged = [], []
    for c in kept:
        new, changed = clean(c, shape, settings.min_region_area)
        if new is not None:
            cleaned.append(new)
            unchanged.append(0.0 if changed else 1.0)
    return _nms(cleaned, unchanged, settings.box_nms_thresh)


def generate_label_images(
    model: SamOnnx,
    image_or_embedding,
    settings: AutoMaskSettings = AutoMaskSettings(),
    *,
    reference: bool = False,
    **overrides,
) -> np.ndarray:
    """Label images of one view at three granularities (ExtrinSplat, CVPR 2026, Sec. 3.2).

    Parameters
    ----------
    model : SamOnnx
        The SAM-family model.
    image_or_embedding : numpy.ndarray or ImageEmbedding
        (H, W, 3) uint8 RGB image, or its embedding.
    settings : AutoMaskSettings, optional
        Generator parameters.
    reference : bool, optional
        True: the plain NumPy path (the same labels, slower).
    **overrides
        Fields of `AutoMaskSettings` to change, e.g. ``points_per_side=16``.

    Returns
    -------
    numpy.ndarray
        (3, H, W) int32 label images with local ids: level 0 whole objects, 1 parts,
        2 subparts; 0 = no mask.

    Raises
    ------
    ValueError
        For an invalid setting.
    """
    if overrides:
        settings = replace(settings, **overrides)
    emb = image_or_embedding if isinstance(image_or_embedding, ImageEmbedding) else model.embed(image_or_embedding)
    levels = generate_candidates(model, emb, settings, reference=reference)
    return np.stack([label_image(c, emb.image_size, settings.min_label_area) for c in levels])
