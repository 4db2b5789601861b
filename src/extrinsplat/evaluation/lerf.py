"""LERF-OVS open-vocabulary segmentation, evaluated as OpenGaussian does (and two variants).

ExtrinSplat (CVPR 2026), Sec. 4.1 and the supplementary "Evaluation Details" (LERF): LangSplat's
annotations, scored with OpenGaussian's 2D protocol of rendered selections.

Ground truth: LangSplat's label files, one JSON per evaluated frame (``frame_00053.json``),
each listing objects with a category (the text query) and a polygon in pixels. Polygons of one
category are united into one mask per (frame, category) pair.

Protocols (`evaluate_lerf(..., protocol=...)`):

``"opengaussian"`` (default)  for each pair, the Gaussians selected by the category's text are
    rendered alone; predicted mask = their accumulated opacity > 0.7; IoU per pair; the scene's
    mIoU is the mean over all pairs of all frames, Acc@0.25 / Acc@0.5 the fraction of pairs
    whose IoU is above 0.25 / 0.5 (strictly, as OpenGaussian's script counts).
``"per_frame_mean"``  the same masks and IoUs, averaged per frame first and then over frames
    (frames with few categories weigh as much as frames with many).
``"langsplat_2d"``  LangSplat's 2D rule applied to the same rendered opacity as a relevance
    map r: r' = (r + box30(r)) / 2, normalised per image to [0, 1] by its minimum and maximum,
    mapped to [-1, 1], clipped to [0, 1], thresholded at 0.4 (i.e. above 70 % of the image's
    range), then a 7 x 7 majority filter; mIoU over pairs. Because of the per-image
    normalisation a faint selection (opacity well below 0.7 everywhere) still gives a mask.

See docs/evaluation.md for how the numbers differ between protocols.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from extrinsplat.io.cameras import MAX_IMAGE_SIDE, MAX_PIXELS, Camera
from extrinsplat.io.files import read_bounded
from extrinsplat.io.gaussians import Gaussians
from extrinsplat.raster import INRIA, RasterSettings, render

PROTOCOLS = ("opengaussian", "per_frame_mean", "langsplat_2d")
# Polygon points (pixels) beyond this are damage: cv2 takes them as int32 indices
MAX_POLYGON_COORDINATE = 1 << 24
DEFAULT_THRESHOLDS = {"opengaussian": 0.7, "per_frame_mean": 0.7, "langsplat_2d": 0.4}
LABEL_FILE_MAX_BYTES = 64 << 20
"""The largest label file read, bytes (LangSplat's hold a few polygons: kilobytes)."""

# The evaluated frames of each LERF-OVS scene (those with a label file), as listed by
# OpenGaussian's scripts/compute_lerf_iou.py.
LERF_OVS_FRAMES = {
    "figurines": ("frame_00041", "frame_00105", "frame_00152", "frame_00195"),
    "ramen": (
        "frame_00006",
        "frame_00024",
        "frame_00060",
        "frame_00065",
        "frame_00081",
        "frame_00119",
        "frame_00128",
    ),
    "teatime": ("frame_00002", "frame_00025", "frame_00043", "frame_00107", "frame_00129", "frame_00140"),
    "waldo_kitchen": ("frame_00053", "frame_00066", "frame_00089", "frame_00140", "frame_00154"),
}


class AnnotationFormatError(ValueError):
    """A label file that cannot be read; the message names the file and the problem."""


# ----------------------------------------------------------------------------- annotations


@dataclass(frozen=True)
class FrameAnnotation:
    """Ground truth of one evaluated frame.

    Attributes
    ----------
    name : str
        Frame name, the image file stem ("frame_00053"), matched to a camera name.
    width, height : int
        Image size, in pixels, the masks are given at.
    masks : dict of str to numpy.ndarray
        {category: (height, width) bool}: the union of that category's polygons.
    n_objects : int
        Number of annotated objects (polygons) in the frame.
    source : str or None
        The file it was read from, if any.

    Raises
    ------
    ValueError
        On construction, for a mask whose shape is not (height, width).
    """

    name: str
    width: int
    height: int
    masks: dict
    n_objects: int = 0
    source: str | None = None

    def __post_init__(self) -> None:
        for category, mask in self.masks.items():
            if np.shape(mask) != (self.height, self.width):
                raise ValueError(
                    f"frame {self.name!r}: mask of {category!r} has shape {np.shape(mask)}, "
                    f"expected ({self.height}, {self.width})"
                )

    @property
    def categories(self) -> tuple[str, ...]:
        """The annotated categories (text queries) of the frame, in file order."""
        return tuple(self.masks)


def polygon_to_mask(points, height: int, width: int) -> np.ndarray:
    """Rasterise one polygon as LangSplat does.

    As in LangSplat's polygon_to_mask, the points are truncated to integers and filled with
    cv2.fillPoly, which takes integer coordinates as pixel indices and fills every pixel inside
    the polygon or on its edges. (In this library's convention a pixel's centre is at
    index + 0.5, so the label polygon is read half a pixel up and to the left of where a
    continuous-coordinate reading would put it.)

    Parameters
    ----------
    points : array_like
        (P, 2) float x (column), y (row), in pixels.
    height, width : int
        Mask size, in pixels.

    Returns
    -------
    numpy.ndarray
        (height, width) bool mask.

    Raises
    ------
    ValueError
        For points that are not (P, 2) finite numbers, or lie beyond MAX_POLYGON_COORDINATE.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 1 or not np.isfinite(pts).all():
        raise ValueError(f"polygon must be (P, 2) finite x, y points, got shape {pts.shape}")
    if np.abs(pts).max() > MAX_POLYGON_COORDINATE:  # int32 pixel indices would wrap
        far = pts[np.abs(pts).max(axis=1).argmax()].tolist()
        raise ValueError(f"polygon point {far} lies far beyond any image")
    mask = np.zeros((height, width), np.uint8)
    cv2.fillPoly(mask, [pts.astype(np.int32)], 1)  # astype truncates towards zero, as LangSplat
    return mask.astype(bool)


def _labelme_polygon(shape: dict) -> list:
    """The polygon points of one labelme shape.

    A polygon as given, a rectangle's two corners as its four; a circle (centre, a point on the
    edge) stays (centre, edge) for _circle_mask.
    """
    kind = shape.get("shape_type") or "polygon"
    points = shape["points"]
    if kind == "rectangle":
        (x0, y0), (x1, y1) = points
        return [[x0, y0], [x1, y0], [x1, y1], [x0, y1]]
    if kind in ("polygon", "circle"):
        return points
    raise ValueError(f"labelme shape_type {kind!r} is not an area (polygon, rectangle or circle)")


def _circle_mask(points, height: int, width: int) -> np.ndarray:
    """(height, width) bool disc of a labelme circle (centre, a point on its edge).

    Drawn by cv2.circle, with the centre truncated as polygon points are and the radius rounded.
    """
    (cx, cy), (ex, ey) = np.asarray(points, dtype=np.float64)
    radius = math.hypot(ex - cx, ey - cy)
    if not all(math.isfinite(v) for v in (cx, cy, radius)) or max(abs(cx), abs(cy), radius) > MAX_POLYGON_COORDINATE:
        raise ValueError(f"circle {np.asarray(points).tolist()} is not finite or lies far beyond any image")
    mask = np.zeros((height, width), np.uint8)
    cv2.circle(mask, (int(cx), int(cy)), int(round(radius)), 1, thickness=-1)
    return mask.astype(bool)


def load_lerf_annotation(path: str | os.PathLike) -> FrameAnnotation:
    """Read one label file.

    Two layouts are read: LangSplat's ({"info": {name, width, height}, "objects": [{category,
    segmentation: [[x, y], ...]}, ...]}) and labelme's ({"imagePath", "imageWidth",
    "imageHeight", "shapes": [{label, points, shape_type}, ...]}, with polygon, rectangle and
    circle shapes).

    Parameters
    ----------
    path : str or os.PathLike
        The JSON file: a regular file of at most `LABEL_FILE_MAX_BYTES` (others are refused
        unread).

    Returns
    -------
    FrameAnnotation
        The frame's masks, one per category.

    Raises
    ------
    AnnotationFormatError
        Naming the file and the problem, for anything that cannot be read.
    """
    path = Path(path)
    try:
        data = json.loads(read_bounded(path, LABEL_FILE_MAX_BYTES, "label file").decode("utf-8"))
    except FileNotFoundError:
        raise AnnotationFormatError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise AnnotationFormatError(f"{path}: not a readable JSON file ({e})") from e
    except ValueError as e:  # not a regular file (a FIFO), or past the budget: refused unread
        raise AnnotationFormatError(str(e)) from None
    except RecursionError:
        raise AnnotationFormatError(f"{path}: not a usable JSON file (nested too deeply)") from None
    if not isinstance(data, dict):
        raise AnnotationFormatError(f"{path}: expected a JSON object, got {type(data).__name__}")
    try:
        if "objects" in data:
            image, width, height = data["info"]["name"], data["info"]["width"], data["info"]["height"]
            shapes = [(o["category"], o["segmentation"], False) for o in data["objects"]]
        elif "shapes" in data:
            image, width, height = data.get("imagePath") or path.name, data["imageWidth"], data["imageHeight"]
            shapes = [(s["label"], _labelme_polygon(s), s.get("shape_type") == "circle") for s in data["shapes"]]
        else:
            raise AnnotationFormatError(f"{path}: neither LangSplat ('info', 'objects') nor labelme ('shapes') layout")
    except (KeyError, TypeError) as e:
        raise AnnotationFormatError(f"{path}: missing or malformed field {e}") from None
    except ValueError as e:  # a labelme shape that is not an area, or a malformed one
        raise AnnotationFormatError(f"{path}: {e}") from None
    width, height = _size(path, width, height)
    masks: dict[str, np.ndarray] = {}
    for k, (category, points, circle) in enumerate(shapes):
        if not isinstance(category, str) or not category:
            raise AnnotationFormatError(f"{path}: object {k} has no category name")
        try:
            polygon = _circle_mask(points, height, width) if circle else polygon_to_mask(points, height, width)
        except (ValueError, TypeError) as e:
            raise AnnotationFormatError(f"{path}: object {k} ({category!r}): {e}") from None
        masks[category] = masks[category] | polygon if category in masks else polygon
    return FrameAnnotation(Path(str(image)).stem, width, height, masks, len(shapes), str(path))


def _size(path: Path, width, height) -> tuple[int, int]:
    def whole(v) -> bool:
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and float(v).is_integer()

    if not all(whole(v) and 0 < v <= MAX_IMAGE_SIDE for v in (width, height)):
        raise AnnotationFormatError(
            f"{path}: image size must be whole numbers in 1..{MAX_IMAGE_SIDE}, got {width!r} x {height!r}"
        )
    if int(width) * int(height) > MAX_PIXELS:
        raise AnnotationFormatError(f"{path}: image size {int(width)} x {int(height)} is beyond {MAX_PIXELS:,} pixels")
    return int(width), int(height)


def load_lerf_annotations(
    folder: str | os.PathLike, pattern: str = "frame_*.json", scene: str | None = "auto"
) -> list[FrameAnnotation]:
    """Read every label file of a scene folder.

    Parameters
    ----------
    folder : str or os.PathLike
        The folder of label files.
    pattern : str, optional
        Glob pattern of the label files.
    scene : str or None, optional
        The LERF-OVS scene whose evaluated frames (`LERF_OVS_FRAMES`) must all be there;
        "auto": the folder's name where it is one of them; None: no check.

    Returns
    -------
    list of FrameAnnotation
        Sorted by frame name.

    Raises
    ------
    AnnotationFormatError
        When the folder holds no label file, a file cannot be read, two files give the same
        frame, or an evaluated frame of the scene has no label file.
    ValueError
        For an unknown scene name.
    """
    folder = Path(folder)
    paths = sorted(folder.glob(pattern))
    if not paths:
        raise AnnotationFormatError(f"{folder}: no label files matching {pattern!r}")
    annotations = sorted((load_lerf_annotation(p) for p in paths), key=lambda a: a.name)
    for a, b in zip(annotations, annotations[1:]):
        if a.name == b.name:
            raise AnnotationFormatError(f"{a.source} and {b.source}: both are labels of frame {a.name!r}")
    if scene == "auto":
        scene = folder.resolve().name if folder.resolve().name in LERF_OVS_FRAMES else None
    if scene is not None:
        if scene not in LERF_OVS_FRAMES:
            raise ValueError(f"unknown LERF-OVS scene {scene!r}; known: {', '.join(LERF_OVS_FRAMES)}")
        missing = sorted(set(LERF_OVS_FRAMES[scene]) - {a.name for a in annotations})
        if missing:
            raise AnnotationFormatError(
                f"{folder}: LERF-OVS {scene} evaluates {len(LERF_OVS_FRAMES[scene])} frames, but "
                f"{', '.join(missing)} {'has' if len(missing) == 1 else 'have'} no label file "
                "(pass scene=None, or --partial on the command line, to evaluate the frames there are)"
            )
    return annotations


# ---------------------------------------------------------------------------- mask scores


def mask_iou(pred, gt) -> float:
    """Intersection over union of two boolean masks.

    Parameters
    ----------
    pred, gt : array_like
        Boolean masks of one shape, e.g. (H, W).

    Returns
    -------
    float
        IoU in [0, 1]; 0 when both are empty (as OpenGaussian's script counts it).

    Raises
    ------
    ValueError
        If the shapes differ.
    """
    pred, gt = np.asarray(pred, bool), np.asarray(gt, bool)
    if pred.shape != gt.shape:
        raise ValueError(f"mask_iou: shapes differ, {pred.shape} vs {gt.shape}")
    union = np.count_nonzero(pred | gt)
    return float(np.count_nonzero(pred & gt) / union) if union else 0.0


def opengaussian_mask(alpha: np.ndarray, threshold: float = 0.7) -> np.ndarray:
    """OpenGaussian's predicted mask: rendered opacity of the selected Gaussians above a threshold.

    Parameters
    ----------
    alpha : numpy.ndarray
        (H, W) float accumulated opacity in [0, 1].
    threshold : float, optional
        Opacity threshold (strictly above).

    Returns
    -------
    numpy.ndarray
        (H, W) bool mask.
    """
    return np.asarray(alpha) > threshold


def langsplat_mask(relevance: np.ndarray, threshold: float = 0.4) -> np.ndarray:
    """LangSplat's 2D mask from a relevance map.

    The map is smoothed with a 30 x 30 box filter (cv2.filter2D, reflected borders) as
    r' = (r + box(r)) / 2, normalised to [0, 1] by its minimum and maximum, mapped to [-1, 1],
    clipped to [0, 1], thresholded (> threshold), then passed through `majority_filter`.

    Parameters
    ----------
    relevance : numpy.ndarray
        (H, W) float relevance map, H, W >= 2.
    threshold : float, optional
        Threshold on the clipped [0, 1] scale.

    Returns
    -------
    numpy.ndarray
        (H, W) bool mask.

    Raises
    ------
    ValueError
        For an image smaller than 2 x 2 pixels.
    """
    r = np.asarray(relevance, np.float32)
    box = cv2.filter2D(r, -1, np.full((30, 30), 1.0 / 900.0, np.float32))
    r = 0.5 * (box + r)
    r = r - r.min()
    r = r / (r.max() + 1e-9)
    r = np.clip(r * 2.0 - 1.0, 0.0, 1.0)
    return majority_filter(r > threshold)


def majority_filter(mask: np.ndarray) -> np.ndarray:
    """LangSplat's `smooth`: a 7 x 7 majority vote, with LangSplat's window bounds.

    Pixel (i, j) becomes 1 when ones outnumber zeros in the window rows
    max(0, i-3) .. min(i+4, H-1) - 1, columns max(0, j-3) .. min(j+4, W-1) - 1 (the last row and
    column never enter a window, as in LangSplat's slicing; ties give 0). Vectorised with an
    integral image.

    Parameters
    ----------
    mask : numpy.ndarray
        (H, W) bool mask, H, W >= 2.

    Returns
    -------
    numpy.ndarray
        (H, W) bool mask.

    Raises
    ------
    ValueError
        For an image smaller than 2 x 2 pixels.
    """
    m = np.asarray(mask, bool)
    h, w = m.shape
    if h < 2 or w < 2:
        raise ValueError(f"majority_filter needs an image of at least 2 x 2 pixels, got {m.shape}")
    s = np.zeros((h + 1, w + 1), np.int64)
    s[1:, 1:] = np.cumsum(np.cumsum(m, axis=0), axis=1)
    i, j = np.arange(h), np.arange(w)
    r0, r1 = np.maximum(0, i - 3), np.minimum(i + 4, h - 1)
    c0, c1 = np.maximum(0, j - 3), np.minimum(j + 4, w - 1)
    ones = s[r1][:, c1] - s[r0][:, c1] - s[r1][:, c0] + s[r0][:, c0]
    total = (r1 - r0)[:, None] * (c1 - c0)[None, :]
    return 2 * ones > total


# ------------------------------------------------------------------------------ evaluation


@dataclass(frozen=True)
class PairScore:
    """The score of one (frame, category) pair.

    Attributes
    ----------
    frame, category : str
        The pair.
    iou : float
        Mask IoU in [0, 1].
    n_selected : int
        Gaussians the category's query selected.
    predicted_pixels, true_pixels : int
        Areas of the predicted and the true mask, in pixels.
    """

    frame: str
    category: str
    iou: float
    n_selected: int
    predicted_pixels: int
    true_pixels: int


@dataclass(frozen=True)
class LerfResult:
    """Scores of one scene under one protocol.

    Attributes
    ----------
    protocol : str
        One of `PROTOCOLS`.
    threshold : float
        The mask threshold used, in [0, 1].
    pairs : tuple of PairScore
        Every (frame, category) pair, frames in the order given.
    miou : float
        Mean IoU (over pairs, or over frames of per-frame means for "per_frame_mean").
    acc_25, acc_50 : float
        Fraction of pairs with IoU > 0.25 / > 0.5 (per-frame fractions averaged over frames for
        "per_frame_mean").
    per_frame : dict of str to float
        {frame: mean IoU of its pairs}.
    """

    protocol: str
    threshold: float
    pairs: tuple
    miou: float
    acc_25: float
    acc_50: float
    per_frame: dict = field(default_factory=dict)

    @property
    def ious(self) -> np.ndarray:
        """(n_pairs,) float64 IoU of every pair, in order."""
        return np.array([p.iou for p in self.pairs], np.float64)

    def summary(self) -> dict:
        """The figures as a JSON-ready dict.

        Returns
        -------
        dict
            protocol, threshold, mIoU, Acc@0.25, Acc@0.5, n_pairs, per_frame_mIoU and pairs.
        """
        return {
            "protocol": self.protocol,
            "threshold": self.threshold,
            "mIoU": self.miou,
            "Acc@0.25": self.acc_25,
            "Acc@0.5": self.acc_50,
            "n_pairs": len(self.pairs),
            "per_frame_mIoU": dict(self.per_frame),
            "pairs": [p.__dict__ for p in self.pairs],
        }


def summarize_pairs(
    pairs: Sequence[PairScore], protocol: str = "opengaussian", threshold: float | None = None
) -> LerfResult:
    """Scene figures from per-pair IoUs (pure: no rendering).

    Parameters
    ----------
    pairs : sequence of PairScore
        The scored pairs.
    protocol : str, optional
        One of `PROTOCOLS`; "per_frame_mean" averages per frame first.
    threshold : float, optional
        The mask threshold to record; default the protocol's (`DEFAULT_THRESHOLDS`).

    Returns
    -------
    LerfResult
        The figures; NaN when there are no pairs.

    Raises
    ------
    ValueError
        For an unknown protocol or a threshold outside [0, 1].
    """
    threshold = _checked_threshold(protocol, threshold)
    frames: dict[str, list[float]] = {}
    for p in pairs:
        frames.setdefault(p.frame, []).append(p.iou)
    per_frame = {f: float(np.mean(v)) for f, v in frames.items()}
    if protocol == "per_frame_mean":
        groups = [np.array(v) for v in frames.values()]
    else:
        groups = [np.array([p.iou for p in pairs])]
    if not pairs:
        return LerfResult(protocol, threshold, (), math.nan, math.nan, math.nan, {})
    means = [(g.mean(), np.mean(g > 0.25), np.mean(g > 0.5)) for g in groups]
    miou, acc25, acc50 = (float(np.mean(col)) for col in zip(*means))
    return LerfResult(protocol, threshold, tuple(pairs), miou, acc25, acc50, per_frame)


def evaluate_lerf(
    g: Gaussians,
    cameras_by_frame: Mapping[str, Camera],
    annotations: Sequence[FrameAnnotation],
    select: Callable[[str], np.ndarray],
    protocol: str = "opengaussian",
    threshold: float | None = None,
    settings: RasterSettings = INRIA,
) -> LerfResult:
    """LERF-OVS scores of a scene.

    For every annotated frame and every category in it, the Gaussians ``select(category)``
    (called once per distinct category) are rendered alone from the frame's camera and the
    predicted mask compared with the true one (see the module docstring).

    Parameters
    ----------
    g : Gaussians
        The scene, N Gaussians.
    cameras_by_frame : Mapping of str to Camera
        {frame name: camera} (see `cameras_for_frames`); a camera whose size is not the
        annotation's is rescaled to it when the aspect ratios agree within 1 %.
    annotations : sequence of FrameAnnotation
        The ground truth.
    select : callable
        ``select(category) -> ids``: (n,) int Gaussian ids in 0..N-1 or an (N,) bool mask.
    protocol : str, optional
        One of `PROTOCOLS`.
    threshold : float, optional
        Default 0.7 (opacity) for "opengaussian" and "per_frame_mean", 0.4 (on LangSplat's
        clipped [0, 1] scale) for "langsplat_2d".
    settings : RasterSettings, optional
        Rasterizer conventions.

    Returns
    -------
    LerfResult
        The scene's scores.

    Raises
    ------
    ValueError
        For an unknown protocol, a bad threshold, a frame without a (compatible) camera or an
        invalid selection.
    """
    threshold = _checked_threshold(protocol, threshold)
    selections: dict[str, np.ndarray] = {}
    pairs = []
    for ann in annotations:
        cam = _camera_for(cameras_by_frame, ann)
        for category, gt in ann.masks.items():
            if category not in selections:
                selections[category] = _checked_selection(select(category), len(g), category)
            ids = selections[category]
            alpha = _selection_alpha(g, ids, cam, settings)
            if protocol == "langsplat_2d":
                pred = langsplat_mask(alpha, threshold) if ids.size else np.zeros_like(gt, bool)
            else:
                pred = opengaussian_mask(alpha, threshold)
            pairs.append(
                PairScore(
                    ann.name, category, mask_iou(pred, gt), int(ids.size), int(pred.sum()), int(np.count_nonzero(gt))
                )
            )
    return summarize_pairs(pairs, protocol, threshold)


def cameras_for_frames(cameras: Sequence[Camera], annotations: Sequence[FrameAnnotation]) -> dict[str, Camera]:
    """Match the annotated frames to cameras by name (image stem).

    Parameters
    ----------
    cameras : sequence of Camera
        The scene's cameras.
    annotations : sequence of FrameAnnotation
        The annotated frames.

    Returns
    -------
    dict of str to Camera
        {frame name: camera}.

    Raises
    ------
    ValueError
        Naming the frames that have no camera.
    """
    by_name = {c.name: c for c in cameras}
    missing = [a.name for a in annotations if a.name not in by_name]
    if missing:
        raise ValueError(f"no camera for annotated frames {missing} (cameras are named by image stem)")
    return {a.name: by_name[a.name] for a in annotations}


def _check_protocol(protocol: str) -> None:
    if protocol not in PROTOCOLS:
        raise ValueError(f"unknown LERF protocol {protocol!r}; choose one of {', '.join(PROTOCOLS)}")


def _checked_threshold(protocol: str, threshold: float | None) -> float:
    """The mask threshold of a protocol (its default for None), in [0, 1].

    An opacity, or a relevance clipped to [0, 1] (NaN fails too).
    """
    _check_protocol(protocol)
    threshold = DEFAULT_THRESHOLDS[protocol] if threshold is None else float(threshold)
    if not 0.0 <= threshold <= 1.0:
        raise ValueError(f"threshold must be in [0, 1], got {threshold}")
    return threshold


def _camera_for(cameras_by_frame: Mapping[str, Camera], ann: FrameAnnotation) -> Camera:
    """The frame's camera at the annotation's size."""
    if ann.name not in cameras_by_frame:
        raise ValueError(f"no camera for annotated frame {ann.name!r} (have {sorted(cameras_by_frame)[:8]} ...)")
    cam = cameras_by_frame[ann.name]
    if (cam.width, cam.height) == (ann.width, ann.height):
        return cam
    if abs(cam.width / cam.height - ann.width / ann.height) > 0.01 * ann.width / ann.height:
        raise ValueError(
            f"frame {ann.name!r}: camera is {cam.width}x{cam.height} but the annotation {ann.width}x{ann.height}, "
            "and their aspect ratios differ"
        )
    return cam.scaled(ann.width, ann.height)


def _checked_selection(ids, n: int, category: str) -> np.ndarray:
    """select()'s answer as unique sorted int64 ids in 0..n-1, with a clear error otherwise."""
    ids = np.asarray(ids)
    if ids.dtype == bool:
        if ids.shape != (n,):
            raise ValueError(f"select({category!r}) returned a mask of shape {ids.shape}, expected ({n},)")
        return np.flatnonzero(ids)
    if ids.size == 0:
        return np.zeros(0, np.int64)
    if ids.ndim != 1 or not np.issubdtype(ids.dtype, np.integer):
        raise ValueError(f"select({category!r}) must return 1-D integer ids, got {ids.dtype} of shape {ids.shape}")
    ids = np.unique(ids.astype(np.int64))
    if ids[0] < 0 or ids[-1] >= n:
        raise ValueError(f"select({category!r}) returned ids outside 0..{n - 1}")
    return ids


def _selection_alpha(g: Gaussians, ids: np.ndarray, cam: Camera, settings: RasterSettings) -> np.ndarray:
    """(H, W) accumulated opacity of the selected Gaussians rendered alone."""
    if ids.size == 0:
        return np.zeros((cam.height, cam.width), np.float32)
    return render(g.subset(ids), cam, settings=settings).alpha
