"""A selection scored against hand-made object masks in chosen views (NVOS / SPIn-NeRF protocol).

The selected Gaussians are rendered, occluded by the rest of the scene, into each view; a pixel
counts as selected where the selection holds at least half of its rendered weight (the forward
weights w = T * alpha of ExtrinSplat (CVPR 2026), Sec. 3.3, Eq. (2), summed over the selection
and over all Gaussians). Against the object's mask in that view: IoU and pixel accuracy per
view, and their means over the views (mIoU, mAcc)::

    masks = load_view_masks("benchmarks/data/snowmiku_masks", "doll")
    scores = score_views(g, cams, ids, masks)
    scores.miou, scores.per_view["20240212_003919"].iou

A mask folder holds one label PNG per view (``<camera name>.png``, uint8, 0 = nothing) and
``masks.json``: ``{"size": [W, H], "labels": {name: id}, "views": {view: {"objects": [...],
"split": "tune" | "holdout"}}}`` (benchmarks/data/snowmiku_masks/README.md).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from extrinsplat.io.cameras import Camera
from extrinsplat.io.gaussians import Gaussians
from extrinsplat.masks.prompted import selection_share
from extrinsplat.raster import INRIA, RasterSettings

__all__ = ["ViewScore", "ViewScores", "load_view_masks", "score_views", "selection_share"]


@dataclass(frozen=True)
class ViewScore:
    """The scores of one view.

    Attributes
    ----------
    iou : float
        |selected & mask| / |selected | mask| (1 when both are empty).
    accuracy : float
        Share of the pixels where selected == mask.
    precision, recall : float
        |selected & mask| / |selected| and / |mask| (1 when the denominator is 0).
    split : str
        The view's split in the mask folder ("tune", "holdout"), or "".
    """

    iou: float
    accuracy: float
    precision: float
    recall: float
    split: str = ""


@dataclass(frozen=True)
class ViewScores:
    """Scores of a selection over several views.

    Attributes
    ----------
    per_view : dict of str to ViewScore
        By camera name, in the order scored.
    """

    per_view: dict

    @property
    def miou(self) -> float:
        """Mean IoU over the views (NaN when there is none)."""
        return float(np.mean([s.iou for s in self.per_view.values()])) if self.per_view else float("nan")

    @property
    def macc(self) -> float:
        """Mean pixel accuracy over the views (NaN when there is none)."""
        return float(np.mean([s.accuracy for s in self.per_view.values()])) if self.per_view else float("nan")

    def subset(self, split: str) -> ViewScores:
        """The scores of the views of one split only.

        Parameters
        ----------
        split : str
            "tune" or "holdout" (as the mask folder names them).

        Returns
        -------
        ViewScores
            Those views' scores.
        """
        return ViewScores({k: s for k, s in self.per_view.items() if s.split == split})

    def summary(self) -> dict:
        """A JSON-ready dict: miou, macc, worst view and the per-view figures.

        Returns
        -------
        dict
            {"miou", "macc", "min_iou", "n_views", "views": {name: {...}}}.
        """
        ious = [s.iou for s in self.per_view.values()]
        return {
            "miou": round(self.miou, 4),
            "macc": round(self.macc, 4),
            "min_iou": round(float(min(ious)), 4) if ious else None,
            "n_views": len(ious),
            "views": {
                k: {
                    "iou": round(s.iou, 4),
                    "accuracy": round(s.accuracy, 4),
                    "precision": round(s.precision, 4),
                    "recall": round(s.recall, 4),
                    "split": s.split,
                }
                for k, s in self.per_view.items()
            },
        }


def _ratio(a: int, b: int) -> float:
    return 1.0 if b == 0 else a / b


def score_mask(selected: np.ndarray, mask: np.ndarray, split: str = "") -> ViewScore:
    """IoU, accuracy, precision and recall of a selected-pixel mask against the truth.

    Parameters
    ----------
    selected, mask : numpy.ndarray
        (H, W) bool.
    split : str, optional
        Recorded in the result.

    Returns
    -------
    ViewScore
        The scores.

    Raises
    ------
    ValueError
        When the shapes differ.
    """
    selected, mask = np.asarray(selected, bool), np.asarray(mask, bool)
    if selected.shape != mask.shape:
        raise ValueError(f"selection {selected.shape} and mask {mask.shape} differ in shape")
    inter, union = int((selected & mask).sum()), int((selected | mask).sum())
    return ViewScore(
        _ratio(inter, union),
        float((selected == mask).mean()),
        _ratio(inter, int(selected.sum())),
        _ratio(inter, int(mask.sum())),
        split,
    )


def load_view_masks(folder, obj: str | int, views: Sequence[str] | None = None, split: str | None = None) -> dict:
    """One object's masks from a mask folder (label PNGs and masks.json, see the module docstring).

    Parameters
    ----------
    folder : str or pathlib.Path
        The folder.
    obj : str or int
        Object name in masks.json's "labels" (e.g. "doll"), or its label id.
    views : sequence of str, optional
        Only these views (camera names); default every view whose entry lists the object.
    split : str, optional
        Only the views of this split ("tune" or "holdout").

    Returns
    -------
    dict of str to tuple
        {view name: ((H, W) bool mask, split)}, sorted by name.

    Raises
    ------
    ValueError
        For a folder without masks.json, an unknown object or a view without a mask of it.
    """
    folder = Path(folder)
    meta_path = folder / "masks.json"
    if not meta_path.is_file():
        raise ValueError(f"{folder} holds no masks.json")
    meta = json.loads(meta_path.read_text())
    labels = meta["labels"]
    if isinstance(obj, str):
        if obj not in labels:
            raise ValueError(f"{folder}: no object {obj!r} (known: {', '.join(labels)})")
        name, label = obj, int(labels[obj])
    else:
        label = int(obj)
        name = next((k for k, v in labels.items() if int(v) == label), str(label))
    entries = meta["views"]
    chosen = sorted(v for v, e in entries.items() if name in e.get("objects", ())) if views is None else list(views)
    out = {}
    for v in chosen:
        if v not in entries or name not in entries[v].get("objects", ()):
            raise ValueError(f"{folder}: view {v!r} has no mask of {name!r}")
        s = entries[v].get("split", "")
        if split is not None and s != split:
            continue
        out[v] = (np.asarray(Image.open(folder / f"{v}.png")) == label, s)
    return out


def score_views(
    g: Gaussians,
    cams: Sequence[Camera],
    ids,
    masks: dict,
    *,
    threshold: float = 0.5,
    settings: RasterSettings = INRIA,
) -> ViewScores:
    """Score a selection against object masks in the views they are given for.

    Parameters
    ----------
    g : Gaussians
        The scene, N Gaussians.
    cams : sequence of Camera
        Cameras; those whose names key `masks` are scored, at the masks' size.
    ids : array_like
        (n,) int selected Gaussian ids, or an (N,) bool mask.
    masks : dict
        {camera name: (H, W) bool mask, or (mask, split)} as `load_view_masks` gives.
    threshold : float, optional
        A pixel is selected where the selection's share of its weight is >= this.
    settings : RasterSettings, optional
        Rasterizer conventions.

    Returns
    -------
    ViewScores
        Per view and the means, in the order of `masks`.

    Raises
    ------
    ValueError
        For a view no camera is named after, or a camera whose size differs from its mask's.
    """
    by_name = {c.name: c for c in cams}
    per_view = {}
    for name, entry in masks.items():
        mask, split = entry if isinstance(entry, tuple) else (entry, "")
        if name not in by_name:
            raise ValueError(f"no camera named {name!r}")
        cam = by_name[name]
        if (cam.height, cam.width) != np.shape(mask):
            raise ValueError(f"camera {name!r} is {cam.width}x{cam.height} but its mask is {np.shape(mask)[::-1]}")
        share = selection_share(g, cam, ids, settings)
        per_view[name] = score_mask(share >= threshold, mask, split)
    return ViewScores(per_view)
