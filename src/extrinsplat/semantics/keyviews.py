"""Key views of an object for a VLM: its largest masks, outlined in green on the original images.

ExtrinSplat (CVPR 2026), Sec. 3.4 and the supplementary "Implementation Details": the top-N
views with the largest visible area of an object group (N = 3), each the original image with a
bright green outline of the mask, optionally with a crop around small objects, downscaled so
that the longest side fits what VLM servers accept.

The outline is traced at full resolution and drawn after the downscale, so its thickness is
set in output pixels (about 0.4 % of the longest side, at least 2 px). It is drawn just outside
the object, on no pixel the object covers even in part, so a thin object is never painted over
nor lost to the resize (a mask that covers the whole image keeps its outline on its edge).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import cv2
import numpy as np

from extrinsplat._checks import is_whole
from extrinsplat.io.files import to_uint8
from extrinsplat.semantics.vlm import encode_image

GREEN = (0, 255, 0)

ImageSource = Callable[[int], np.ndarray] | Sequence[np.ndarray]


def largest_views(areas: np.ndarray, n: int = 3) -> np.ndarray:
    """The `n` views with the largest mask area (the paper's top-N masked views, Sec. 3.4).

    Parameters
    ----------
    areas : numpy.ndarray
        (V,) mask area of each view, in pixels.
    n : int, optional
        Views to choose, >= 1.

    Returns
    -------
    numpy.ndarray
        (<= n,) int64 view indices, largest first, ties broken by the lower index; views of
        area 0 are never chosen.

    Raises
    ------
    ValueError
        For areas that are not 1-D, or n < 1.
    """
    areas = np.asarray(areas)
    if areas.ndim != 1:
        raise ValueError(f"areas must be a (V,) array of mask areas in pixels, got shape {areas.shape}")
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    order = np.argsort(-areas.astype(np.float64), kind="stable")
    return order[areas[order] > 0][:n].astype(np.int64)


KEY_VIEW_RULES = ("largest", "whole")


def whole_views(masks: dict, n: int = 3, border_px: int = 1, min_area_ratio: float = 0.25) -> np.ndarray:
    """Key views a VLM can read: the object whole in the picture first, then large.

    The paper's rule (`largest_views`) picks the largest masks, on a real capture close-ups that
    cut the object off at the image border. This rule ranks first the views whose mask keeps
    `border_px` pixels off every image edge (the object is whole) and is at least
    `min_area_ratio` of the largest mask's area (large enough to read), largest first; then
    every other view with a mask, largest first. Occlusion is not judged (a mask covers only
    what is visible, so a strongly occluded view has a small mask and ranks low).

    Parameters
    ----------
    masks : dict of int to numpy.ndarray
        {view index: (H, W) bool mask of the object}.
    n : int, optional
        Views to choose, >= 1.
    border_px : int, optional
        Width of the border strip a whole object's mask must not touch, in pixels.
    min_area_ratio : float, optional
        Smallest area of a preferred view, as a share of the largest mask's area.

    Returns
    -------
    numpy.ndarray
        (<= n,) int64 view indices; ties broken by the lower index; empty masks never chosen.

    Raises
    ------
    ValueError
        For n < 1.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    areas = {int(v): int(np.count_nonzero(m)) for v, m in masks.items()}
    largest = max(areas.values(), default=0)
    rows = []
    for v, m in masks.items():
        m = np.asarray(m, bool)
        if areas[int(v)] == 0:
            continue
        b = max(1, int(border_px))
        touches = m[:b].any() or m[-b:].any() or m[:, :b].any() or m[:, -b:].any()
        preferred = not touches and areas[int(v)] >= min_area_ratio * largest
        rows.append((0 if preferred else 1, -areas[int(v)], int(v)))
    return np.array([v for *_, v in sorted(rows)][:n], np.int64)


def outline_thickness(height: int, width: int) -> int:
    """Outline width for an image of this size: 0.4 % of the longest side, at least 2.

    Parameters
    ----------
    height, width : int
        Image size, in pixels.

    Returns
    -------
    int
        Outline width, in pixels.
    """
    return max(2, int(round(0.004 * max(height, width))))


def fitted_size(height: int, width: int, max_side: int | None) -> tuple[int, int]:
    """An image size scaled down so that the longest side is at most `max_side` (never up).

    Parameters
    ----------
    height, width : int
        Image size, in pixels.
    max_side : int or None
        Longest side allowed, in pixels; None: no limit.

    Returns
    -------
    tuple of int
        (height, width), each at least 1.
    """
    if max_side is None or max(height, width) <= max_side:
        return height, width
    scale = max_side / max(height, width)
    return max(1, int(round(height * scale))), max(1, int(round(width * scale)))


def crop_box(mask: np.ndarray, margin: float = 0.5, min_side: int = 128) -> tuple[int, int, int, int]:
    """A crop around a mask: its bounding box grown on every side, clipped to the image.

    Parameters
    ----------
    mask : numpy.ndarray
        (H, W) bool mask, not empty.
    margin : float, optional
        Growth on every side, as a fraction of the box's size.
    min_side : int, optional
        Least crop side in pixels, where the image allows.

    Returns
    -------
    tuple of int
        (y0, y1, x0, x1) in pixels, end-exclusive.

    Raises
    ------
    ValueError
        For an empty mask.
    """
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        raise ValueError("cannot crop around an empty mask")
    height, width = mask.shape
    box = []
    for lo, hi, size in ((rows[0], rows[-1] + 1, height), (cols[0], cols[-1] + 1, width)):
        extent = hi - lo
        grow = max(margin * extent, (min(min_side, size) - extent) / 2.0, 0.0)
        a, b = int(np.floor(lo - grow)), int(np.ceil(hi + grow))
        if a < 0:  # shift inside the image before clipping, to keep the size where possible
            a, b = 0, b - a
        if b > size:
            a, b = a - (b - size), size
        box += [max(0, a), min(size, b)]
    return box[0], box[1], box[2], box[3]


def is_small(mask: np.ndarray, below: float) -> bool:
    """Whether the mask's bounding box is under `below` times the image size on both axes.

    Parameters
    ----------
    mask : numpy.ndarray
        (H, W) bool mask.
    below : float
        Fraction of the image size.

    Returns
    -------
    bool
        False for an empty mask.
    """
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return False
    height, width = mask.shape
    return (rows[-1] + 1 - rows[0]) < below * height and (cols[-1] + 1 - cols[0]) < below * width


def _check_pair(image: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image must be (H,W,3) RGB, got shape {image.shape}")
    if image.dtype != np.uint8:
        image = to_uint8(image)
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != image.shape[:2]:
        raise ValueError(f"mask shape {mask.shape} does not match image shape {image.shape[:2]}")
    if not mask.any():
        raise ValueError("the object's mask is empty in this view")
    return image, mask


def outlined_view(
    image: np.ndarray,
    mask: np.ndarray,
    max_side: int | None = 1024,
    thickness: int | None = None,
    color: tuple[int, int, int] = GREEN,
    box: tuple[int, int, int, int] | None = None,
) -> np.ndarray:
    """An image with the outline of a mask drawn on it, just outside the mask (see the module docstring).

    Parameters
    ----------
    image : numpy.ndarray
        (H, W, 3) RGB, uint8 or float in [0, 1].
    mask : numpy.ndarray
        (H, W) bool mask, not empty.
    max_side : int or None, optional
        The output is downscaled so that its longest side fits this, in pixels.
    thickness : int, optional
        Outline width in output pixels; default `outline_thickness` of the output.
    color : tuple of int, optional
        RGB outline colour, 0..255.
    box : tuple of int, optional
        (y0, y1, x0, x1) crop, end-exclusive (see `crop_box`).

    Returns
    -------
    numpy.ndarray
        (h, w, 3) uint8 RGB.

    Raises
    ------
    ValueError
        For an image that is not RGB, a mask of another shape or empty (in the crop), or an
        invalid thickness.
    """
    image, mask = _check_pair(image, mask)
    if thickness is not None and not is_whole(thickness, 1):
        raise ValueError(f"thickness must be a whole number of pixels >= 1, got {thickness!r}")
    if box is not None:
        y0, y1, x0, x1 = box
        image, mask = image[y0:y1, x0:x1], mask[y0:y1, x0:x1]
        if not mask.any():
            raise ValueError(f"crop box {box} holds none of the mask")
    height, width = mask.shape
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    out_h, out_w = fitted_size(height, width, max_side)
    if (out_h, out_w) != (height, width):
        out = cv2.resize(image, (out_w, out_h), interpolation=cv2.INTER_AREA)
        scale = np.array([out_w / width, out_h / height])
        # pixel centres map as (p + 0.5) * s - 0.5
        contours = [np.rint((c.astype(np.float64) + 0.5) * scale - 0.5).astype(np.int32) for c in contours]
        # any coverage stays above 0 in uint16 up to a downscale of 360x per side
        covered = cv2.resize(mask.astype(np.uint16) * 65535, (out_w, out_h), interpolation=cv2.INTER_AREA) > 0
    else:
        out, covered = image.copy(), mask
    out = np.ascontiguousarray(out)
    out[_outline_pixels(contours, covered, thickness or outline_thickness(out_h, out_w))] = color
    return out


def _outline_pixels(contours: list, covered: np.ndarray, thickness: int) -> np.ndarray:
    """(H, W) bool: the outline's pixels.

    The pixels within `thickness` of the contours (a disc of that radius around each contour
    pixel) that the object does not cover; where none is outside them, the band of `thickness`
    pixels inside them. Computed in the contours' bounding box only.
    """
    height, width = covered.shape
    points = np.concatenate([c.reshape(-1, 2) for c in contours])
    x0, y0 = np.maximum(points.min(axis=0) - thickness - 1, 0)
    x1, y1 = np.minimum(points.max(axis=0) + thickness + 2, [width, height])
    line = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.drawContours(line, contours, -1, 1, 1, lineType=cv2.LINE_8, offset=(-int(x0), -int(y0)))
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * thickness + 1, 2 * thickness + 1))
    near = cv2.dilate(line, disc).astype(bool)
    pixels = np.zeros(covered.shape, bool)
    pixels[y0:y1, x0:x1] = near & ~covered[y0:y1, x0:x1]
    if not pixels.any():
        inner = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * thickness - 1, 2 * thickness - 1))
        pixels[y0:y1, x0:x1] = cv2.dilate(line, inner).astype(bool)
    return pixels


def object_views(
    image: np.ndarray,
    mask: np.ndarray,
    max_side: int | None = 1024,
    crop_below: float | None = None,
    margin: float = 0.5,
    min_crop_side: int = 128,
    thickness: int | None = None,
) -> list[np.ndarray]:
    """The key-view images of one object in one view.

    Parameters
    ----------
    image : numpy.ndarray
        (H, W, 3) RGB, uint8 or float in [0, 1].
    mask : numpy.ndarray
        (H, W) bool mask of the object, not empty.
    max_side : int or None, optional
        Longest output side, in pixels.
    crop_below : float, optional
        When set and the object's bounding box is under this fraction of the image on both
        axes, an outlined crop around it is added (see `crop_box`).
    margin : float, optional
        Crop margin (see `crop_box`).
    min_crop_side : int, optional
        Least crop side, in pixels.
    thickness : int, optional
        Outline width in output pixels.

    Returns
    -------
    list of numpy.ndarray
        The outlined full image, then the outlined crop if any; (h, w, 3) uint8 each.

    Raises
    ------
    ValueError
        As for `outlined_view`.
    """
    views = [outlined_view(image, mask, max_side, thickness)]
    mask = np.asarray(mask, dtype=bool)
    if crop_below is not None and is_small(mask, crop_below):
        views.append(outlined_view(image, mask, max_side, thickness, box=crop_box(mask, margin, min_crop_side)))
    return views


def _fetch(source: ImageSource, view: int, what: str, view_name: str) -> np.ndarray:
    try:
        item = source(view) if callable(source) else source[view]
    except (IndexError, KeyError) as exc:
        raise ValueError(f"no {what} for view {view} ({view_name}): {exc}") from None
    return np.asarray(item)


def key_view_images(
    groups: Any,
    images: ImageSource,
    labels: ImageSource,
    n: int = 3,
    *,
    objects: Sequence[str] | None = None,
    max_side: int | None = 1024,
    crop_below: float | None = None,
    margin: float = 0.5,
    min_crop_side: int = 128,
    encode: str | None = "jpeg",
    rule: str = "largest",
) -> dict[str, list]:
    """The key-view images of every object (ExtrinSplat, CVPR 2026, Sec. 3.4).

    Each view is loaded once. Per object: its `n` key views (largest mask first), then their
    crops if any.

    Parameters
    ----------
    groups : ObjectGroups
        Anything with object_ids, levels, labels, key_views(o, n) and view_names.
    images : callable or sequence
        Per view index, the original (H, W, 3) RGB image.
    labels : callable or sequence
        Per view index, the (L, H, W) (or (H, W) for one level) int label image.
    n : int, optional
        Key views per object (the paper's three).
    objects : sequence of str, optional
        Only these object ids; default all.
    max_side : int or None, optional
        Longest output side, in pixels.
    crop_below, margin, min_crop_side
        Crops around small objects (see `object_views`).
    encode : {"jpeg", "png", None}, optional
        "jpeg" (quality 92, no chroma subsampling, so the outline stays green) or "png" returns
        encoded bytes, what a VLM is sent (JPEG is several times smaller); None returns the
        uint8 arrays.
    rule : {"largest", "whole"}, optional
        How the key views are chosen: the paper's largest masks (``groups.key_views``), or
        `whole_views` over every view with a mask (needs ``groups.views``; reads every such
        label image).

    Returns
    -------
    dict of str to list
        {object id: images}, bytes or (h, w, 3) uint8 arrays.

    Raises
    ------
    ValueError
        For unknown object ids, a missing image or label image, or a mask that cannot be
        outlined, naming the object and view.
    """
    ids = list(groups.object_ids)
    if objects is None:
        chosen = list(range(len(ids)))
    else:
        position = {name: o for o, name in enumerate(ids)}
        unknown = [name for name in objects if name not in position]
        if unknown:
            raise ValueError(f"unknown object ids: {', '.join(map(str, unknown[:10]))}")
        chosen = [position[name] for name in objects]
    names = tuple(getattr(groups, "view_names", ()))
    plan: dict[int, list[int]] = {}
    if rule not in KEY_VIEW_RULES:
        raise ValueError(f"rule must be one of {KEY_VIEW_RULES}, got {rule!r}")
    if rule == "largest":
        views_of = {o: [int(v) for v in groups.key_views(o, n)] for o in chosen}
    else:
        views_of = {}
        for o in chosen:
            level, k = int(groups.levels[o]), int(groups.labels[o])
            masks = {}
            for v in groups.views(o)[0]:
                lab = _fetch(labels, int(v), "label image", names[v] if v < len(names) else f"#{v}")
                masks[int(v)] = (lab if lab.ndim == 2 else lab[level]) == k
            views_of[o] = [int(v) for v in whole_views(masks, n)]
    for o, views in views_of.items():
        for v in views:
            plan.setdefault(v, []).append(o)
    made: dict[tuple[int, int], list] = {}
    for v in sorted(plan):
        name = names[v] if v < len(names) else f"#{v}"
        image = _fetch(images, v, "image", name)
        label = _fetch(labels, v, "label image", name)
        if label.ndim == 2:
            label = label[None]
        for o in plan[v]:
            level, k = int(groups.levels[o]), int(groups.labels[o])
            if label.ndim != 3 or level >= label.shape[0]:
                raise ValueError(f"view {v} ({name}): label image of shape {label.shape} has no level {level}")
            try:
                arrays = object_views(image, label[level] == k, max_side, crop_below, margin, min_crop_side)
            except ValueError as exc:
                raise ValueError(f"object {ids[o]}, view {v} ({name}): {exc}") from None
            made[o, v] = arrays if encode is None else [encode_image(a, encode)[1] for a in arrays]
    return {
        ids[o]: [made[o, v][0] for v in views] + [crop for v in views for crop in made[o, v][1:]]
        for o, views in views_of.items()
    }
