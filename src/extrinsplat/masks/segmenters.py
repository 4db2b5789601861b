"""Segmenters for the prompted route: GrabCut (OpenCV), a SAM-family model, and their common checks.

A segmenter is ``segment(image, box=, points=, labels=, init_mask=)`` -> mask (H, W) or
(masks (K, H, W), scores (K,)); `select_by_prompt` (masks.prompted) calls one on the prompt photo
and on every propagated view.
"""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np

from extrinsplat.masks.propagation import band_region

__all__ = ["as_uint8_rgb", "box_pixels", "checked_points", "grabcut_segment", "run_segmenter", "sam_segmenter"]


def as_uint8_rgb(image) -> np.ndarray:
    """(H, W, 3) uint8 from uint8 or float [0, 1] RGB.

    Other types, or floats beyond [0, 1] (0-255 values in a float array), are refused: they would
    all read as white.
    """
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image must be (H, W, 3) RGB, got shape {image.shape}")
    if image.dtype == np.uint8:
        return np.ascontiguousarray(image)
    if not np.issubdtype(image.dtype, np.floating):
        raise ValueError(f"image must be uint8, or float in [0, 1]; got {image.dtype} (convert it to 8 bits first)")
    finite = image[np.isfinite(image)]
    if finite.size and (finite.min() < -1e-3 or finite.max() > 1.0 + 1e-3):
        raise ValueError(f"a float image must hold values in [0, 1], got [{finite.min():g}, {finite.max():g}]")
    return np.clip(np.nan_to_num(image.astype(np.float32)) * 255.0 + 0.5, 0, 255).astype(np.uint8)


def box_pixels(box, width: int, height: int) -> tuple[int, int, int, int]:
    """Integer pixel bounds (x0, y0, x1, y1), x1 and y1 exclusive, of a box clipped to the image.

    A clear error when it is empty or not four numbers.
    """
    b = np.asarray(box, dtype=np.float64).ravel()
    if b.shape != (4,) or not np.all(np.isfinite(b)):
        raise ValueError(f"box must be four numbers (x0, y0, x1, y1) in pixels, got {box!r}")
    x0, y0 = int(np.floor(max(b[0], 0))), int(np.floor(max(b[1], 0)))
    x1, y1 = int(np.ceil(min(b[2], width))), int(np.ceil(min(b[3], height)))
    if x1 <= x0 or y1 <= y0:
        raise ValueError(f"box {tuple(b)} holds no pixel of the {width}x{height} image")
    return x0, y0, x1, y1


def checked_points(points, labels, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Points (n, 2) float (x, y) in pixels and labels (n,) int (1 = object, 0 = background)."""
    if points is None:
        return np.zeros((0, 2)), np.zeros(0, np.int64)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    labels = np.ones(len(points), np.int64) if labels is None else np.asarray(labels, np.int64).ravel()
    if labels.shape != (len(points),) or not np.all(np.isin(labels, (0, 1))):
        raise ValueError(f"labels must be one 0 (background) or 1 (object) per point, got {labels!r}")
    if np.any(points < 0) or np.any(points[:, 0] >= width) or np.any(points[:, 1] >= height):
        raise ValueError(f"points must lie inside the {width}x{height} image, got {points.tolist()}")
    return points, labels


def grabcut_segment(
    image,
    box=None,
    points=None,
    labels=None,
    init_mask=None,
    *,
    iterations: int = 5,
    band_px: int | None = None,
) -> np.ndarray:
    """Object mask by OpenCV GrabCut from a box, points and/or an initial mask.

    Parameters
    ----------
    image : numpy.ndarray
        (H, W, 3) RGB, uint8 or float in [0, 1].
    box : array_like, optional
        (x0, y0, x1, y1) in pixels: outside is background (alone: GC_INIT_WITH_RECT).
    points : array_like, optional
        (n, 2) float (x, y) in pixels: small disks of sure object / background; points alone
        stand for the box around the object points padded by 20 % of the image's larger side.
    labels : array_like, optional
        (n,) int, 1 = object, 0 = background (default all 1).
    init_mask : numpy.ndarray, optional
        (H, W) bool or float in [0, 1] (>= 0.5 = object): the object's likely pixels, all
        probable object (none sure: a wrong part of it can still be dropped), a band of
        band_px around it probable background, the rest background.
    iterations : int, optional
        GrabCut iterations.
    band_px : int, optional
        Width of that band, in pixels; default 20 % of the square root of the mask's area (>= 2).

    Returns
    -------
    numpy.ndarray
        (H, W) bool object mask.

    Raises
    ------
    ValueError
        For an image that is not RGB, no box, init_mask or object point, or prompts that do
        not fit the image.
    """
    rgb = as_uint8_rgb(image)
    h, w = rgb.shape[:2]
    points, labels = checked_points(points, labels, w, h)
    if box is None and init_mask is None and not np.any(labels == 1):
        raise ValueError("grabcut_segment needs a box, an init_mask or an object point")
    bgr = np.ascontiguousarray(rgb[:, :, ::-1])
    mask = np.full((h, w), cv2.GC_PR_FGD, np.uint8)
    if init_mask is not None:
        init = np.asarray(init_mask)
        if init.shape != (h, w):
            raise ValueError(f"init_mask must have the image's shape ({h}, {w}), got {init.shape}")
        fg = init >= 0.5 if init.dtype != bool else init
        if not fg.any():
            return np.zeros((h, w), bool)
        band = max(2, int(round(0.2 * np.sqrt(fg.sum())))) if band_px is None else int(band_px)
        mask[:] = cv2.GC_BGD
        mask[band_region(fg, band)] = cv2.GC_PR_BGD
        mask[fg] = cv2.GC_PR_FGD
    elif box is None:  # points alone: the box around the object points, padded by 20 %
        pad = 0.2 * max(h, w)
        obj = points[labels == 1]
        box = (obj[:, 0].min() - pad, obj[:, 1].min() - pad, obj[:, 0].max() + pad, obj[:, 1].max() + pad)
    if box is not None:
        x0, y0, x1, y1 = box_pixels(box, w, h)
        outside = np.ones((h, w), bool)
        outside[y0:y1, x0:x1] = False
        mask[outside] = cv2.GC_BGD
    r = max(2, int(round(0.01 * max(h, w))))
    for (x, y), lab in zip(points, labels):
        cv2.circle(mask, (int(x), int(y)), r, int(cv2.GC_FGD if lab == 1 else cv2.GC_BGD), -1)
    is_fg = (mask == cv2.GC_FGD) | (mask == cv2.GC_PR_FGD)
    if is_fg.all() or not is_fg.any():  # nothing to separate
        return is_fg
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(0)  # GrabCut's k-means draws from OpenCV's global generator: same call, same mask
    if box is not None and init_mask is None and len(points) == 0:
        x0, y0, x1, y1 = box_pixels(box, w, h)
        cv2.grabCut(bgr, mask, (x0, y0, x1 - x0, y1 - y0), bgd, fgd, iterations, cv2.GC_INIT_WITH_RECT)
    else:
        cv2.grabCut(bgr, mask, None, bgd, fgd, iterations, cv2.GC_INIT_WITH_MASK)
    return (mask == cv2.GC_FGD) | (mask == cv2.GC_PR_FGD)


def sam_segmenter(model) -> Callable:
    """A segmenter for `select_by_prompt` from a SAM-family model.

    Box and points go to the decoder; the rendered silhouette (init_mask) is only used through
    its box and interior points, which `select_by_prompt` derives from it.

    Parameters
    ----------
    model : SamOnnx or object
        Anything with ``segment(image, box=, points=, point_labels=) -> (masks, scores)``, such
        as `extrinsplat.masks.sam.SamOnnx`.

    Returns
    -------
    callable
        ``segment(image, box=None, points=None, labels=None, init_mask=None) -> (masks, scores)``.
    """

    def segment(image, box=None, points=None, labels=None, init_mask=None):
        return model.segment(image, box=box, points=points, point_labels=labels)

    return segment


def run_segmenter(segmenter, image, **prompt) -> np.ndarray:
    """Call a segmenter and return its mask (H, W) bool.

    It may answer a mask, or (masks (K, H, W), scores (K,)) of which the best-scoring is taken.
    """
    out = segmenter(image, **prompt)
    if isinstance(out, tuple):
        masks, scores = out
        masks = np.asarray(masks)
        if masks.ndim == 3:  # the best score; NaN scores rank last
            masks = masks[int(np.argmax(np.nan_to_num(np.asarray(scores, np.float64).ravel(), nan=-np.inf)))]
        out = masks
    out = np.asarray(out)
    h, w = np.asarray(image).shape[:2]
    if out.shape != (h, w):
        raise ValueError(f"segmenter returned a mask of shape {out.shape}, expected ({h}, {w})")
    return out.astype(bool) if out.dtype == bool else out > 0.5 if out.dtype.kind == "f" else out > 0
