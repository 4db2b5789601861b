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
import numpy as np

from extrinsplat.masks.candidates import (
    MaskCandidate,
    box_nms,
    candidate_from_mask,
    label_image,
    point_grid,
    remove_small_regions,
    stability_score,
)
from extrinsplat.masks.sam import SamOnnx
from extrinsplat.masks.sam_frame import ImageEmbedding
from extrinsplat.masks.upscale import PackedMask, UpscaleTiles, packed_crop, upscale_tiles, upscaled_masks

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
