"""Identity across views without a video tracker: associate per-view masks through the scene.

Mask generators (SAM and friends) number their masks independently in every view. Grouping needs
one id per object across all views. Instead of tracking through the image sequence, this module
matches masks through the scene's own geometry, which also works for unordered photo collections:

* one ``contributions`` pass per view gives, for every local mask k of a level, the forward
  weight W[g, k] = sum of T * alpha of Gaussian g over the mask's pixels, and the Gaussian's total
  weight in the view (so W0 = total - W1, as in the grouping);
* every scene object built so far holds its current Gaussians M_o = {g : W1_o(g) > W0_o(g)},
  with W1_o / W0_o summed over the views the object was matched in;
* rendered overlap without rendering: R[o, k] = sum_{g in M_o} W[g, k] is the part of the
  object's visible footprint (occlusion by the rest of the scene included) that falls on mask k,
  A_o = sum_{g in M_o} total(g) its whole visible footprint, so the rendered IoU is
  R / (A_o + |mask k| - R). One sparse product (objects x Gaussians) @ (Gaussians x masks) per
  view gives all pairs at once;
* Hungarian assignment (scipy.optimize.linear_sum_assignment) on the IoU, pairs above
  ``tau_iou`` join; a mask left over that the render of one object covers (>= ``tau_contain`` of
  its pixels) is a piece of that object when adding it raises the object's IoU (split masks);
  a mask left over that is mostly covered by objects lying inside it is labelled with the
  largest of them without updating its Gaussians (merged masks); the rest start new objects;
* a final pass joins objects whose Gaussian sets overlap (IoU >= ``tau_merge``) and that were
  never labelled in the same view (two masks of one view are two objects).

Views are visited in a greedy nearest-neighbour tour over camera centres and viewing directions
(``proximity_order``) so that appearance changes gradually from one view to the next.

    result = associate_masks(g, cams, masks)        # masks[i] -> (L, H, W) local ids of view i
    result[i]                                       # (L, H, W) int32 scene-wide ids
    groups = extrinsplat.group_objects(g, cams, result)

Levels are associated independently. The object state is approximate in one respect: the W0 of
a Gaussian is counted from the first view in which it received weight from one of the object's
masks (earlier views' totals are not kept, so that memory stays O(objects' supports), not
O(views x Gaussians)). Grouping recomputes W1 and W0 exactly from the returned label images.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from extrinsplat.io.cameras import Camera
from extrinsplat.io.gaussians import Gaussians
from extrinsplat.io.views import mask_getter, resolve_views, view_labels
from extrinsplat.masks.matching import (
    _IGNORED,
    _MATCHED,
    _NEW,
    _PIECE,
    ViewRecord,
    _iou,
    _Level,
    _level_starts,
    _LevelColumns,
    _match_masks,
    _positive,
    _ReferenceLevel,
)
from extrinsplat.raster import INRIA, Contributions, RasterSettings, contributions

__all__ = [
    "AssociatedMasks",
    "Associator",
    "ViewRecord",
    "adjusted_rand_index",
    "associate_masks",
    "proximity_order",
]


TAU_IOU = 0.2  # rendered IoU for a mask to join an object (see docs/masks_association.md)
TAU_CONTAIN = 0.8  # share of a mask covered by an object's render for split / merge rules
TAU_MERGE = 0.5  # Gaussian-set IoU for the final merge pass
MIN_AREA = 8  # pixels: smaller masks do not start objects


# -- view order ---------------------------------------------------------------------------


def proximity_order(cams: Sequence[Camera], start: int = 0, direction_weight: float = 1.0) -> np.ndarray:
    """A greedy nearest-neighbour tour over the cameras.

    Distance between views i and j: |c_i - c_j| / s + direction_weight * angle(d_i, d_j), with
    c the camera centres, d the viewing directions (radians between them) and s the median
    distance of the centres to their mean (so that one radian of orbit around the scene costs
    about as much in position as in direction).

    Parameters
    ----------
    cams : sequence of Camera
        V cameras.
    start : int, optional
        The first view of the tour, in 0..V-1.
    direction_weight : float, optional
        Cost of one radian between viewing directions, in units of s.

    Returns
    -------
    numpy.ndarray
        (V,) int64 camera indices in tour order, beginning with `start`; (0,) for no camera.

    Raises
    ------
    ValueError
        If `start` is out of range.
    """
    n = len(cams)
    if n == 0:
        return np.zeros(0, np.int64)
    if not 0 <= start < n:
        raise ValueError(f"start view {start} is out of range for {n} cameras")
    centres = np.stack([c.center for c in cams])
    directions = np.stack([c.viewmat[2, :3] for c in cams])  # camera +z axis in world
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    spread = float(np.median(np.linalg.norm(centres - centres.mean(axis=0), axis=1)))
    spread = spread if spread > 0 else 1.0
    cost = np.linalg.norm(centres[:, None] - centres[None], axis=2) / spread
    cost += direction_weight * np.arccos(np.clip(directions @ directions.T, -1.0, 1.0))
    order = np.empty(n, np.int64)
    seen = np.zeros(n, bool)
    order[0], seen[start] = start, True
    for i in range(1, n):
        row = np.where(seen, np.inf, cost[order[i - 1]])
        order[i] = int(np.argmin(row))
        seen[order[i]] = True
    return order


class Associator:
    """Incremental association: feed views one by one, then call ``result``.

    A step beyond ExtrinSplat (CVPR 2026): the paper's data preparation (Sec. 3.2) tracks masks
    through the image sequence with DAM2SAM; this matches them through the scene instead.

    Parameters
    ----------
    n_gaussians : int
        N, the number of Gaussians of the scene.
    n_levels : int
        L, the mask levels of every view.
    tau_iou : float, optional
        Rendered IoU in (0, 1] an object and a mask (or a union of masks) need to join.
    tau_contain : float, optional
        Share in (0, 1] of a mask's pixels an object's render must cover for the mask to be a
        piece of it (split) or explained by objects inside it (merge).
    tau_merge : float, optional
        Gaussian-set IoU in (0, 1] for the final pass to join two objects never labelled in the
        same view.
    min_area : int, optional
        Masks of fewer pixels do not start objects (they still join matching ones).
    reference : bool, optional
        True: keep the object state in plain scipy.sparse, every object's row rewritten each
        view (slower, the same result; kept to check the default, which touches only the rows
        of the objects matched in a view).

    Raises
    ------
    ValueError
        For a threshold outside (0, 1] or a negative min_area.

    Examples
    --------
    >>> assoc = Associator(len(g), n_levels=2)  # doctest: +SKIP
    >>> for v in order:  # doctest: +SKIP
    ...     assoc.add_view(v, contributions(g, cams[v], labels[v]), labels[v])
    >>> out = assoc.result(masks, n_views=len(cams))  # doctest: +SKIP
    """

    def __init__(
        self,
        n_gaussians: int,
        n_levels: int,
        tau_iou: float = TAU_IOU,
        tau_contain: float = TAU_CONTAIN,
        tau_merge: float = TAU_MERGE,
        min_area: int = MIN_AREA,
        *,
        reference: bool = False,
    ):
        for name, value in (("tau_iou", tau_iou), ("tau_contain", tau_contain), ("tau_merge", tau_merge)):
            if not 0.0 < value <= 1.0:
                raise ValueError(f"{name} must be in (0, 1], got {value}")
        self.n_gaussians, self.n_levels = int(n_gaussians), int(n_levels)
        if min_area < 0:
            raise ValueError(f"min_area must be >= 0 pixels, got {min_area}")
        self.tau_iou, self.tau_contain, self.tau_merge = tau_iou, tau_contain, tau_merge
        self.min_area = min_area
        state = _ReferenceLevel if reference else _Level
        self.levels = [state(self.n_gaussians) for _ in range(self.n_levels)]
        self.records: list[ViewRecord] = []
        self.order: list[int] = []

    def add_view(self, view: int, contrib: Contributions, labels: np.ndarray) -> None:
        """Associate the masks of one view.

        Parameters
        ----------
        view : int
            The camera index; each view is added once.
        contrib : Contributions
            The view's contributions, computed from exactly these labels.
        labels : numpy.ndarray
            (L, H, W) or (H, W) int local ids (0 = no mask).

        Raises
        ------
        ValueError
            For a view already added, or labels or contributions that do not match the
            associator or each other.
        """
        labels = np.asarray(labels)
        if labels.ndim == 2:
            labels = labels[None]
        if labels.shape[0] != self.n_levels or contrib.n_levels != self.n_levels:
            raise ValueError(
                f"view {view} ({contrib.view!r}) has {labels.shape[0]} mask levels, expected {self.n_levels}"
            )
        if contrib.total.shape[0] != self.n_gaussians:
            raise ValueError(
                f"view {view}: contributions of {contrib.total.shape[0]} Gaussians, expected {self.n_gaussians}"
            )
        if view in self.order:
            raise ValueError(f"view {view} was already associated")
        self.order.append(view)
        weights = contrib.weights if contrib.weights.has_sorted_indices else contrib.weights.sorted_indices()
        total = np.asarray(contrib.total, np.float64)
        starts = _level_starts(weights.indptr, weights.indices, np.asarray(contrib.level_offsets, np.int64))
        for level in range(self.n_levels):
            lo, hi = (int(x) for x in contrib.level_offsets[level : level + 2])
            areas = np.bincount(labels[level].ravel(), minlength=hi - lo)
            if areas.shape[0] != hi - lo:
                raise ValueError(f"view {view}: labels do not match the contributions given for them")
            local = np.flatnonzero(areas[1:]) + 1  # local ids present in this view
            self._add_level(view, level, _LevelColumns(weights, starts, level, lo, local, total), areas[local])

    def _add_level(self, view: int, level: int, columns: _LevelColumns, areas: np.ndarray) -> None:
        """Associate one level's masks (columns.local, with pixel counts areas (P,))."""
        state = self.levels[level]
        local = columns.local
        mask_area = areas.astype(np.float64)
        owner = np.full(len(local), -1, np.int64)  # object index each mask labels
        kind = np.full(len(local), _NEW, np.int8)
        if state.n_objects and len(local):
            footprint, overlap = state.overlap(columns)  # (O,) visible weight, (O, P) weight on each mask
            seen = np.flatnonzero((footprint > 0) & (overlap.sum(axis=1) > 0))
            row, kind = _match_masks(overlap[seen], footprint[seen], mask_area, self.tau_iou, self.tau_contain)
            owner[row >= 0] = seen[row[row >= 0]]
        kind[(kind == _NEW) & (mask_area < self.min_area)] = _IGNORED
        update = np.flatnonzero((kind == _MATCHED) | (kind == _PIECE))
        objs, slot = np.unique(owner[update], return_inverse=True)
        for o in np.unique(owner[owner >= 0]):
            state.views[o].add(view)
        new = np.flatnonzero(kind == _NEW)
        if len(update) or len(new):
            owner[new] = state.add(objs, update, slot.astype(np.int64), new, columns, view)
        state.assignments[view] = (local, owner)
        counts = np.bincount(kind, minlength=5)
        self.records.append(ViewRecord(view, level, len(local), *(int(counts[k]) for k in range(5))))

    def _final_ids(self, level: int) -> tuple[np.ndarray, sp.csr_matrix]:
        """Final merge pass of one level.

        Returns (global id of each object (O,) int32, 1-based, in order
        of first appearance; (n_global, N) bool csr of their Gaussians).
        """
        state = self.levels[level]
        n_obj = state.n_objects
        parent = np.arange(n_obj)

        def find(i):
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        evidence = state.evidence()
        member = _positive(evidence)
        sizes = np.asarray(member.sum(axis=1)).ravel()
        inter = sp.triu(member @ member.T, k=1).tocoo()
        iou = _iou(inter.data, sizes[inter.row], sizes[inter.col])
        keep = np.flatnonzero(iou >= self.tau_merge)
        views = {i: state.views[i] for i in np.unique(np.concatenate([inter.row[keep], inter.col[keep]]))}
        for k in keep[np.argsort(-iou[keep], kind="stable")]:
            a, b = find(inter.row[k]), find(inter.col[k])
            if a != b and not (views[a] & views[b]):  # never two objects labelled in one view
                a, b = min(a, b), max(a, b)
                parent[b] = a
                views[a] = views[a] | views.pop(b)
        roots = np.array([find(i) for i in range(n_obj)], np.int64)
        first: dict[int, int] = {}
        for view in self.order:  # number objects in the order they first appear
            for o in state.assignments[view][1][state.assignments[view][1] >= 0]:
                first.setdefault(int(roots[o]), len(first) + 1)
        global_id = np.array([first[int(r)] for r in roots], np.int32)
        pool = sp.csr_matrix((np.ones(n_obj), (global_id - 1, np.arange(n_obj))), shape=(len(first), n_obj))
        return global_id, _positive(pool @ evidence).astype(bool)

    def result(self, masks, n_views: int) -> AssociatedMasks:
        """The association so far, as scene-wide label images.

        Parameters
        ----------
        masks : callable
            ``masks(view) -> (L, H, W)`` int: the same local label images given to `add_view`.
        n_views : int
            Number of cameras; views never added read as no object.

        Returns
        -------
        AssociatedMasks
            Lazy label images with scene-wide ids.
        """
        luts = [[np.zeros(1, np.int32) for _ in range(self.n_levels)] for _ in range(n_views)]
        members = []
        for level in range(self.n_levels):
            global_id, level_members = self._final_ids(level)
            for view, (local, owner) in self.levels[level].assignments.items():
                lut = np.zeros(int(local.max()) + 1 if len(local) else 1, np.int32)
                known = owner >= 0  # masks without an object (a level with none at all) stay 0
                lut[local[known]] = global_id[owner[known]]
                luts[view][level] = lut
            members.append(level_members)
        return AssociatedMasks(
            masks=masks,
            luts=tuple(tuple(v) for v in luts),
            n_objects=np.array([m.shape[0] for m in members], np.int64),
            members=tuple(members),
            order=np.array(self.order, np.int64),
            records=tuple(self.records),
        )


# -- result -------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class AssociatedMasks(Sequence):
    """Label images with scene-wide ids, usable as the masks of ``group_objects``.

    ``result[i]`` is the (L, H, W) int32 label image of camera i, computed on access from the
    local masks.

    Attributes
    ----------
    masks : callable
        ``masks(view) -> (L, H, W)`` int: the local label images of that view.
    luts : tuple
        ``luts[i][l]``: (max local id + 1,) int32 global id of each local id of view i at level l
        (0 = background, or a view that was not associated).
    n_objects : numpy.ndarray
        (L,) int64 number of scene objects per level; ids run 1..n_objects[l].
    members : tuple of scipy.sparse.csr_matrix
        L bool matrices (n_objects[l], N): row k-1 holds the Gaussians of object k (W1 > W0
        over its matched views; grouping recomputes this exactly).
    order : numpy.ndarray
        (V',) int64 the views in the order they were associated.
    records : tuple of ViewRecord
        One per (view, level), in that order.
    """

    masks: object
    luts: tuple
    n_objects: np.ndarray
    members: tuple
    order: np.ndarray
    records: tuple

    def __len__(self) -> int:
        return len(self.luts)

    def local_to_global(self, view: int, level: int = 0) -> dict[int, int]:
        """The scene-wide id of each local id of one view and level.

        Parameters
        ----------
        view : int
            Camera index.
        level : int, optional
            Mask level.

        Returns
        -------
        dict of int to int
            {local id: global id} for the local ids that were present.
        """
        lut = self.luts[view][level]
        return {int(k): int(lut[k]) for k in np.flatnonzero(lut)}

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(len(self))[i]]
        i = range(len(self))[i]
        labels = _read_masks(self.masks, i)
        out = np.zeros(labels.shape, np.int32)
        for level, lut in enumerate(self.luts[i]):
            if len(lut) > 1:
                img = labels[level]
                inside = img < len(lut)  # ids above the table were never seen: background
                out[level][inside] = lut[img[inside]]
        return out

    def to_array(self) -> np.ndarray:
        """All views as one array (for small scenes).

        Returns
        -------
        numpy.ndarray
            (V, L, H, W) int32 scene-wide ids; all views must have one image size.
        """
        return np.stack([self[i] for i in range(len(self))])


def _read_masks(masks, i: int) -> np.ndarray:
    """Label images (L, H, W) of view i from a callable of the view index, with a clear error."""
    labels = np.asarray(masks(i))
    if labels.ndim == 2:
        labels = labels[None]
    if labels.ndim != 3 or not np.issubdtype(labels.dtype, np.integer):
        raise ValueError(f"masks of view {i} must be integer label images (L, H, W), got {labels.dtype} {labels.shape}")
    if labels.size and labels.min() < 0:
        raise ValueError(f"masks of view {i} have negative labels (0 = no object, k >= 1 = mask k)")
    return labels


def associate_masks(
    g: Gaussians,
    cams: Sequence[Camera],
    masks,
    *,
    views: Sequence[int] | None = None,
    order: str | None = "proximity",
    tau_iou: float = TAU_IOU,
    tau_contain: float = TAU_CONTAIN,
    tau_merge: float = TAU_MERGE,
    min_area: int = MIN_AREA,
    settings: RasterSettings = INRIA,
) -> AssociatedMasks:
    """Give the per-view masks of `cams` scene-wide ids, level by level (see the module docstring).

    A step beyond ExtrinSplat (CVPR 2026): the paper's data preparation (Sec. 3.2) tracks the
    masks of the first frame through the sequence with DAM2SAM; here independent per-view masks
    are matched through the scene's forward weights (Eq. (2)), which also works for unordered
    photo collections. One contributions pass per view.

    Parameters
    ----------
    g : Gaussians
        The scene, N Gaussians.
    cams : sequence of Camera
        V cameras.
    masks : array_like, sequence or callable
        (V, L, H, W) array, a sequence of per-view (L, H, W) / (H, W) int label images, or a
        callable ``f(view_index, camera)``, with local ids (any numbering per view; 0 = no
        object); the same L in every view.
    views : int or sequence of int, optional
        None (all), an int stride or a sequence of camera indices; the others read as no object.
    order : {"proximity", None}, optional
        "proximity": visit the views in a nearest-neighbour tour from the first of `views` (see
        `proximity_order`); None: in the order given.
    tau_iou, tau_contain, tau_merge : float, optional
        Thresholds in (0, 1] (see `Associator`).
    min_area : int, optional
        Masks of fewer pixels do not start objects.
    settings : RasterSettings, optional
        Rasterizer conventions.

    Returns
    -------
    AssociatedMasks
        A lazy sequence over all V cameras of (L, H, W) int32 scene-wide ids.

    Raises
    ------
    ValueError
        For no views, an unknown order, invalid thresholds or masks that are not integer label
        images with one L.
    """
    cams = list(cams)
    get = _with_small_ids(mask_getter(masks, cams))
    views = [int(v) for v in resolve_views(views, len(cams))]
    if order not in ("proximity", None):
        raise ValueError(f"order must be 'proximity' or None, got {order!r}")
    if not views:
        raise ValueError("no views to associate")
    if order == "proximity":
        views = [views[k] for k in proximity_order([cams[v] for v in views])]
    assoc = None
    for v in views:
        labels = view_labels(get, v, cams[v], None if assoc is None else assoc.n_levels)
        c = contributions(g, cams[v], labels, settings)
        if assoc is None:
            assoc = Associator(len(g), labels.shape[0], tau_iou, tau_contain, tau_merge, min_area)
        assoc.add_view(v, c, labels)
    return assoc.result(get, len(cams))


# Local ids above this are renumbered before the association: its lookup tables have one entry
# per id up to the largest, so memory and time grow with the largest id, not with the mask count.
MAX_LOCAL_ID = 1 << 16


def _with_small_ids(get):
    """Renumber very large local ids by rank.

    The mask getter, with each level of a view whose ids pass MAX_LOCAL_ID renumbered by rank
    (0 stays 0, the order of the ids is kept, so the association comes out the same); applied
    again whenever the result reads the view.
    """

    def small(v):
        labels = np.asarray(get(v))
        if not np.issubdtype(labels.dtype, np.integer) or labels.size == 0 or int(labels.max()) <= MAX_LOCAL_ID:
            return labels
        levels = labels[None] if labels.ndim == 2 else labels
        ranks = [
            np.unique(np.concatenate([[0], lv.ravel()]), return_inverse=True)[1][1:].reshape(lv.shape) for lv in levels
        ]
        out = np.stack(ranks).astype(np.int32)
        return out[0] if labels.ndim == 2 else out

    return small


# -- quality ------------------------------------------------------------------------------


def adjusted_rand_index(truth, predicted) -> float:
    """Adjusted Rand index (Hubert and Arabie) between two labellings of the same items.

    Parameters
    ----------
    truth, predicted : array_like
        Integer labels of one size (flattened).

    Returns
    -------
    float
        1 for the same partition up to renaming, about 0 for chance; 1 for fewer than 2 items.

    Raises
    ------
    ValueError
        If the labellings differ in size.
    """
    truth, predicted = np.asarray(truth).ravel(), np.asarray(predicted).ravel()
    if truth.shape != predicted.shape:
        raise ValueError(f"labellings differ in size: {truth.shape} vs {predicted.shape}")
    n = truth.size
    if n < 2:
        return 1.0
    _, t = np.unique(truth, return_inverse=True)
    _, p = np.unique(predicted, return_inverse=True)
    table = sp.coo_matrix((np.ones(n), (t, p))).tocsr()
    table.sum_duplicates()

    def pairs(x):
        x = np.asarray(x, np.float64)
        return float(np.sum(x * (x - 1) / 2))

    both = pairs(table.data)
    rows, cols = pairs(table.sum(axis=1)), pairs(table.sum(axis=0))
    expected = rows * cols / (n * (n - 1) / 2)
    top = (rows + cols) / 2
    if top == expected:
        return 1.0
    return (both - expected) / (top - expected)
