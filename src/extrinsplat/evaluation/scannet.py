"""ScanNet 3D semantic segmentation, evaluated as OpenGaussian does.

ExtrinSplat (CVPR 2026), Sec. 4.2 and the supplementary "Evaluation Details" (ScanNet): the same
10 scenes and the 19 / 15 / 10 class subsets as OpenGaussian.

OpenGaussian trains its ScanNet scenes with the points of the ground-truth mesh as the fixed
Gaussian centres, so Gaussian i is point i of ``<scene>_vh_clean_2.labels.ply``, whose vertex
property ``label`` holds an NYU40 class id (0 = unlabelled). The protocol (OpenGaussian's
scripts/eval_scannet.py):

1. keep a subset of 19, 15 or 10 NYU40 classes (`SCANNET_CLASSES`) and renumber them 1..C in
   that order; every other label becomes 0 (not evaluated);
2. ignore the Gaussians with opacity < 0.1 (their ground truth becomes 0);
3. the predicted label of ignored / unlabelled points is set to 0 too, so they count nowhere;
4. per class c: IoU = |gt = c and pred = c| / |gt = c or pred = c|, accuracy (recall) =
   |gt = c and pred = c| / |gt = c|;
5. mIoU and mAcc are the means over the classes present in the remaining ground truth.

Predictions come from text queries over the class names: `labels_from_scores` (a Gaussians x
classes score matrix, argmax) or `labels_from_selections` (one selection of Gaussian ids per
class, with its match score; a Gaussian selected by several classes takes the best-scoring one,
a Gaussian selected by none is predicted 0 and counts as a miss).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import plyfile

from extrinsplat.io.gaussians import Gaussians

# NYU40 class names as OpenGaussian's scripts/eval_scannet.py spells them (the text queries).
NYU40_NAMES = {
    1: "wall", 2: "floor", 3: "cabinet", 4: "bed", 5: "chair", 6: "sofa", 7: "table", 8: "door",
    9: "window", 10: "bookshelf", 11: "picture", 12: "counter", 13: "blinds", 14: "desk",
    15: "shelves", 16: "curtain", 17: "dresser", 18: "pillow", 19: "mirror", 20: "floormat",
    21: "clothes", 22: "ceiling", 23: "books", 24: "refrigerator", 25: "television", 26: "paper",
    27: "towel", 28: "showercurtain", 29: "box", 30: "whiteboard", 31: "person", 32: "nightstand",
    33: "toilet", 34: "sink", 35: "lamp", 36: "bathtub", 37: "bag", 38: "otherstructure",
    39: "otherfurniture", 40: "otherprop",
}  # fmt: skip

# The class subsets (NYU40 ids, in evaluation order), from OpenGaussian's scripts/eval_scannet.py:
# 19 = the ScanNet-20 benchmark classes without "otherfurniture"; 15 and 10 are its subsets.
SCANNET_CLASSES = {
    19: (1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 14, 16, 24, 28, 33, 34, 36),
    15: (1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 12, 14, 16, 33, 34),
    10: (1, 2, 4, 5, 6, 7, 8, 9, 10, 33),
}

# The ScanNet scenes OpenGaussian evaluates.
SCANNET_SCENES = (
    "scene0000_00", "scene0062_00", "scene0070_00", "scene0097_00", "scene0140_00",
    "scene0200_00", "scene0347_00", "scene0400_00", "scene0590_00", "scene0645_00",
)  # fmt: skip

OPACITY_IGNORE = 0.1  # Gaussians with opacity below this are not evaluated


class ScanNetFormatError(ValueError):
    """A ground-truth file that cannot be read; the message names the file and the problem."""


def class_names(n_classes: int = 19) -> tuple[str, ...]:
    """The text queries of a class subset, in evaluation order.

    Parameters
    ----------
    n_classes : {19, 15, 10}, optional
        The subset (`SCANNET_CLASSES`).

    Returns
    -------
    tuple of str
        C class names; label c + 1 is name c.

    Raises
    ------
    ValueError
        For another n_classes.
    """
    return tuple(NYU40_NAMES[i] for i in _subset(n_classes))


def _subset(n_classes: int) -> tuple[int, ...]:
    if n_classes not in SCANNET_CLASSES:
        raise ValueError(f"n_classes must be 19, 15 or 10 (OpenGaussian's subsets), got {n_classes!r}")
    return SCANNET_CLASSES[n_classes]


def remap_nyu40(nyu40_labels, n_classes: int = 19) -> np.ndarray:
    """Renumber NYU40 ids to the labels of a class subset.

    Parameters
    ----------
    nyu40_labels : array_like
        (N,) integer NYU40 ids (0 = unlabelled).
    n_classes : {19, 15, 10}, optional
        The subset (`SCANNET_CLASSES`).

    Returns
    -------
    numpy.ndarray
        (N,) int64 labels 1..C for the subset's ids (in its order), 0 elsewhere.

    Raises
    ------
    ValueError
        For a non-1-D or non-integer array, negative ids or another n_classes.
    """
    labels = np.asarray(nyu40_labels)
    if labels.ndim != 1 or not np.issubdtype(labels.dtype, np.integer):
        raise ValueError(f"NYU40 labels must be a 1-D integer array, got {labels.dtype} of shape {labels.shape}")
    if labels.size and labels.min() < 0:
        raise ValueError("NYU40 labels must be >= 0")
    table = np.zeros(41, np.int64)
    for k, nyu in enumerate(_subset(n_classes)):
        table[nyu] = k + 1
    return np.where(labels <= 40, table[np.minimum(labels, 40)], 0)


def load_scannet_labels(path: str | os.PathLike) -> np.ndarray:
    """Read the NYU40 labels of a ScanNet ``*_vh_clean_2.labels.ply`` file.

    Parameters
    ----------
    path : str or os.PathLike
        The PLY file; its vertex property ``label`` holds the ids.

    Returns
    -------
    numpy.ndarray
        (N,) int64 NYU40 ids in 0..40, one per vertex (Gaussian i = vertex i).

    Raises
    ------
    ScanNetFormatError
        For a missing or unparsable file, no ``label`` property, or labels outside 0..40.
    """
    path = Path(path)
    if not path.is_file():
        raise ScanNetFormatError(f"{path}: no such file")
    try:
        ply = plyfile.PlyData.read(str(path))
        vertex = ply["vertex"]
    except KeyError:
        raise ScanNetFormatError(f"{path}: no 'vertex' element") from None
    except Exception as e:  # plyfile raises several types for corrupt files
        raise ScanNetFormatError(f"{path}: cannot parse PLY file ({type(e).__name__}: {e})") from e
    if "label" not in [p.name for p in vertex.properties]:
        raise ScanNetFormatError(f"{path}: vertex element has no 'label' property")
    labels = np.asarray(vertex["label"])
    if not np.issubdtype(labels.dtype, np.integer):
        raise ScanNetFormatError(f"{path}: 'label' must be integers, got {labels.dtype}")
    bad = (labels < 0) | (labels > 40)
    if bad.any():
        raise ScanNetFormatError(
            f"{path}: {int(bad.sum()):,} labels are not NYU40 ids 0..40 (the first: {labels[bad][0]})"
        )
    return labels.astype(np.int64)


# ------------------------------------------------------------------------------ prediction


def labels_from_scores(scores, min_score: float | None = None) -> np.ndarray:
    """Predicted labels as the argmax of a score matrix, ties to the lower class.

    Parameters
    ----------
    scores : array_like
        (N, C) float scores (e.g. the cosine similarity of each Gaussian's features to each class
        query); NaN means "not scored".
    min_score : float, optional
        Scores below this do not count.

    Returns
    -------
    numpy.ndarray
        (N,) int64 labels 1..C; 0 for a row with no (counting) score.

    Raises
    ------
    ValueError
        If scores is not a 2-D matrix with at least one column.
    """
    s = np.asarray(scores, np.float64)
    if s.ndim != 2 or s.shape[1] == 0:
        raise ValueError(f"scores must be an (N, C) matrix with C >= 1, got shape {s.shape}")
    valid = ~np.isnan(s)
    if min_score is not None:
        valid &= s >= min_score
    masked = np.where(valid, s, -np.inf)
    best = np.argmax(masked, axis=1)
    return np.where(valid.any(axis=1), best + 1, 0).astype(np.int64)


def labels_from_selections(selections: Sequence, n_gaussians: int, scores: Sequence | None = None) -> np.ndarray:
    """Predicted labels from one selection of Gaussians per class.

    A Gaussian selected by several classes takes the highest score (ties: the lower class);
    without scores, the first class that selects it wins. Unselected Gaussians get 0.

    Parameters
    ----------
    selections : sequence of array_like
        C selections; class c + 1 is selections[c]: (n_c,) unique int Gaussian ids or an (N,)
        bool mask (e.g. the answer to the query ``class_names()[c]``).
    n_gaussians : int
        N, the number of Gaussians.
    scores : sequence, optional
        Per class, the selection's match score (a float) or (n_c,) floats, one per selected id.

    Returns
    -------
    numpy.ndarray
        (N,) int64 labels in 0..C.

    Raises
    ------
    ValueError
        For a selection with invalid or repeated ids, or scores that do not match the selections.
    """
    n_classes = len(selections)
    if scores is not None and len(scores) != n_classes:
        raise ValueError(f"scores has {len(scores)} entries for {n_classes} selections")
    best = np.full(n_gaussians, -np.inf)
    labels = np.zeros(n_gaussians, np.int64)
    for c, ids in enumerate(selections):
        ids = _ids(ids, n_gaussians, c)
        if scores is None:
            s = np.full(ids.size, float(n_classes - c))  # earlier classes win
        elif np.ndim(scores[c]) == 0:
            s = np.full(ids.size, float(scores[c]))
        else:
            s = np.asarray(scores[c], np.float64)
            if s.shape != ids.shape:
                raise ValueError(f"scores[{c}] has {s.size} values for {ids.size} selected ids")
        better = s > best[ids]  # strictly: ties keep the lower class
        labels[ids[better]] = c + 1
        best[ids[better]] = s[better]
    return labels


def _ids(ids, n: int, c: int) -> np.ndarray:
    ids = np.asarray(ids)
    if ids.dtype == bool:
        if ids.shape != (n,):
            raise ValueError(f"selection {c}: mask of shape {ids.shape}, expected ({n},)")
        return np.flatnonzero(ids)
    if ids.size == 0:
        return np.zeros(0, np.int64)
    if ids.ndim != 1 or not np.issubdtype(ids.dtype, np.integer):
        raise ValueError(f"selection {c}: ids must be 1-D integers, got {ids.dtype} of shape {ids.shape}")
    if ids.min() < 0 or ids.max() >= n:
        raise ValueError(f"selection {c}: ids outside 0..{n - 1}")
    if np.unique(ids).size != ids.size:
        raise ValueError(f"selection {c}: repeated ids")
    return ids.astype(np.int64)


# ------------------------------------------------------------------------------ evaluation


@dataclass(frozen=True)
class ScanNetResult:
    """Scores of one scene.

    Attributes
    ----------
    n_classes : int
        The class subset, 19, 15 or 10.
    miou, macc : float
        Mean IoU and mean accuracy (recall) over the present classes, in [0, 1] (NaN when none
        is present).
    overall_acc : float
        Fraction of evaluated Gaussians predicted right (NaN when none is evaluated).
    class_iou, class_acc : dict of str to float
        {class name: value} for the present classes.
    present : tuple of str
        Names of the classes present in the evaluated ground truth.
    n_evaluated : int
        Gaussians with a subset label and opacity >= the threshold.
    n_ignored : int
        Gaussians ignored for low opacity (whatever their label).
    """

    n_classes: int
    miou: float
    macc: float
    overall_acc: float
    class_iou: dict = field(default_factory=dict)
    class_acc: dict = field(default_factory=dict)
    present: tuple = ()
    n_evaluated: int = 0
    n_ignored: int = 0

    def summary(self) -> dict:
        """The scores as a JSON-ready dict (keys n_classes, mIoU, mAcc, overall_acc, class_iou, ...)."""
        return {
            "n_classes": self.n_classes,
            "mIoU": self.miou,
            "mAcc": self.macc,
            "overall_acc": self.overall_acc,
            "class_iou": dict(self.class_iou),
            "class_acc": dict(self.class_acc),
            "present": list(self.present),
            "n_evaluated": self.n_evaluated,
            "n_ignored": self.n_ignored,
        }


def evaluate_scannet(
    pred_labels,
    gt_nyu40,
    opacities,
    n_classes: int = 19,
    opacity_threshold: float = OPACITY_IGNORE,
) -> ScanNetResult:
    """OpenGaussian's ScanNet scores of one scene (see the module docstring).

    Parameters
    ----------
    pred_labels : array_like
        (N,) int labels in 0..C; class c + 1 is ``class_names(n_classes)[c]``, 0 is none.
    gt_nyu40 : array_like
        (N,) int NYU40 ids of the mesh points (Gaussian i = point i).
    opacities : array_like or Gaussians
        (N,) float opacities in [0, 1], or the Gaussians that hold them.
    n_classes : {19, 15, 10}, optional
        The class subset.
    opacity_threshold : float, optional
        Gaussians with a lower opacity are not evaluated.

    Returns
    -------
    ScanNetResult
        The scene's scores.

    Raises
    ------
    ValueError
        For arrays of different lengths or predicted labels outside 0..C.
    """
    if isinstance(opacities, Gaussians):
        opacities = opacities.opacities
    pred = np.asarray(pred_labels)
    opacities = np.asarray(opacities, np.float64)
    gt = remap_nyu40(gt_nyu40, n_classes)
    n = gt.shape[0]
    if pred.shape != (n,) or opacities.shape != (n,):
        raise ValueError(
            f"pred_labels {pred.shape}, gt labels ({n},) and opacities {opacities.shape} must have one "
            "entry per Gaussian (Gaussian i = point i of the ground-truth mesh)"
        )
    if not np.issubdtype(pred.dtype, np.integer) or (n and (pred.min() < 0 or pred.max() > n_classes)):
        raise ValueError(f"pred_labels must be integers in 0..{n_classes}")
    ignored = opacities < opacity_threshold
    gt = np.where(ignored, 0, gt)
    pred = np.where(gt == 0, 0, pred)
    names = class_names(n_classes)
    inter = np.bincount(gt[(gt == pred) & (gt > 0)], minlength=n_classes + 1)
    gt_count = np.bincount(gt, minlength=n_classes + 1)
    pred_count = np.bincount(pred, minlength=n_classes + 1)
    present = [c for c in range(1, n_classes + 1) if gt_count[c] > 0]
    iou = {names[c - 1]: inter[c] / (gt_count[c] + pred_count[c] - inter[c]) for c in present}
    acc = {names[c - 1]: inter[c] / gt_count[c] for c in present}
    evaluated = int(np.count_nonzero(gt))
    return ScanNetResult(
        n_classes=n_classes,
        miou=float(np.mean(list(iou.values()))) if present else math.nan,
        macc=float(np.mean(list(acc.values()))) if present else math.nan,
        overall_acc=float(inter[1:].sum() / evaluated) if evaluated else math.nan,
        class_iou={k: float(v) for k, v in iou.items()},
        class_acc={k: float(v) for k, v in acc.items()},
        present=tuple(names[c - 1] for c in present),
        n_evaluated=evaluated,
        n_ignored=int(np.count_nonzero(ignored)),
    )


def mean_over_scenes(results: Sequence[ScanNetResult]) -> dict:
    """The plain means of the scenes' figures, as OpenGaussian reports them.

    Parameters
    ----------
    results : sequence of ScanNetResult
        One per scene; scenes whose figures are NaN are skipped.

    Returns
    -------
    dict
        {"mIoU": float, "mAcc": float}, NaN when no scene has a figure.
    """
    miou = [r.miou for r in results if not math.isnan(r.miou)]
    macc = [r.macc for r in results if not math.isnan(r.macc)]
    return {"mIoU": float(np.mean(miou)) if miou else math.nan, "mAcc": float(np.mean(macc)) if macc else math.nan}
