"""Mask candidates and their post-processing.

Point grids, stability scores, box NMS, small-region cleanup and the non-overlapping label image of
one level (Segment Anything's automatic mask
generator steps, see extrinsplat.masks.auto).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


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
