"""Association internals.

Each level's objects as sparse Gaussian weights, and the mask-to-object matching of one view
(rendered IoU, split pieces, masks explained by an object).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numba
import numpy as np
import scipy.sparse as sp
from scipy.optimize import linear_sum_assignment

# -- per-level object state ---------------------------------------------------------------


@dataclass(frozen=True)
class ViewRecord:
    """What happened to the masks of one view at one level.

    Attributes
    ----------
    view, level : int
        Camera index and mask level.
    n_masks : int
        Local masks present (label > 0).
    new : int
        Masks that started a new object.
    matched : int
        Masks joined to an existing object by the assignment.
    pieces : int
        Extra masks joined to an object as pieces of it (split masks).
    explained : int
        Masks labelled with an existing object without updating its Gaussians (merged masks:
        other objects' renders lie inside them too).
    ignored : int
        Masks below min_area that matched nothing (left unlabelled).
    """

    view: int
    level: int
    n_masks: int
    new: int
    matched: int
    pieces: int
    explained: int
    ignored: int


@dataclass
class _LevelColumns:
    """One view's weights at one level, as the object state reads them.

    weights  (N, n_columns) csr float32: the view's contributions weights, all levels (rows
             sorted by column, as contributions returns them)
    starts   (N, L + 1) int64: row g's entries of level l are starts[g, l] : starts[g, l + 1]
    level    the level
    lo       its first column; local mask k is column lo + k
    local    (P,) int64 the local ids present in the view (label > 0 with pixels)
    total    (N,) float64 every Gaussian's total weight in the view
    """

    weights: sp.csr_matrix
    starts: np.ndarray
    level: int
    lo: int
    local: np.ndarray
    total: np.ndarray

    def slots(self, which: np.ndarray, slot_of: np.ndarray) -> np.ndarray:
        """(local.max() + 1,) int64 table local id -> slot_of[i] for the masks local[which[i]], -1 elsewhere."""
        table = np.full(int(self.local.max()) + 1 if len(self.local) else 1, -1, np.int64)
        table[self.local[which]] = slot_of
        return table

    @functools.cached_property
    def cols(self) -> sp.csc_matrix:
        """(N, P) csc: each present mask's W1 column (for the reference state)."""
        hi = self.lo + (int(self.local.max()) + 1 if len(self.local) else 1)
        return self.weights[:, self.lo : hi].tocsc()[:, self.local]


class _LevelState:
    """Object state shared by the two implementations of one level.

    What the two implementations of the object state share: per object the views where it
    labels pixels, and per view which object each local mask labels.
    """

    def __init__(self, n_gaussians: int):
        self.n_gaussians = n_gaussians
        self.views: list[set] = []
        self.assignments: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # view -> (local ids, object idx)

    @property
    def n_objects(self) -> int:
        return len(self.views)


class _Level(_LevelState):
    """Association state of one level, stored by Gaussian.

    It is stored by Gaussian so that a view touches only the Gaussians it sees.

    Each object o has an evidence row E_o = W1 - W0 (the weight of a Gaussian inside the
    object's masks minus outside them, summed over the views it was matched in), stored where
    the Gaussian ever received weight from one of its masks; its Gaussians are the positive
    entries. The entries are kept as a csr matrix (N, O) (indptr, obj, value): for Gaussian g,
    the objects whose rows hold it (in no particular order: every sum over them runs over g). A
    view changes only the entries of the Gaussians it sees (for the others total = W1 = 0, so
    E + 2 W1 - total = E); the arrays are rewritten into a second buffer to make room for new
    entries.
    """

    def __init__(self, n_gaussians: int):
        super().__init__(n_gaussians)
        self.indptr = np.zeros(n_gaussians + 1, np.int64)
        self.obj = np.zeros(0, np.int64)
        self.value = np.zeros(0, np.float64)
        self._spare = (np.zeros(n_gaussians + 1, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float64))

    def evidence(self) -> sp.csr_matrix:
        """(O, N) csr float64 of the evidence rows."""
        by_gaussian = sp.csr_matrix((self.value, self.obj, self.indptr), shape=(self.n_gaussians, self.n_objects))
        return by_gaussian.T.tocsr()

    def membership(self) -> sp.csr_matrix:
        """(O, N) float64 0/1 matrix of the objects' current Gaussians."""
        return _positive(self.evidence())

    def overlap(self, view: _LevelColumns) -> tuple[np.ndarray, np.ndarray]:
        """(footprint (O,): each object's visible weight, overlap (O, P): its weight on each mask)."""
        w, p = view.weights, len(view.local)
        slot = view.slots(np.arange(p), np.arange(p))
        return _overlap_kernel(
            self.indptr,
            self.obj,
            self.value,
            view.starts,
            view.level,
            w.indices,
            w.data,
            view.lo,
            slot,
            view.total,
            self.n_objects,
            p,
        )

    def add(
        self,
        objects: np.ndarray,
        masks: np.ndarray,
        slot: np.ndarray,
        new: np.ndarray,
        view: _LevelColumns,
        view_index: int,
    ) -> np.ndarray:
        """Add one view's evidence to matched objects and start the new ones.

        The masks at positions `masks` (n,) of view.local belong to
        objects[slot] (objects (k,) sorted; W1 of an object = the sum of its masks' weights, and
        E += 2 W1 - total on the union of its row's support and W1's); the masks at positions
        `new` start new objects (E = 2 W1 - total). Returns the new objects' indices.
        """
        first = self.n_objects
        target_obj = np.concatenate([objects, first + np.arange(len(new))]).astype(np.int64)
        target = view.slots(np.concatenate([masks, new]), np.concatenate([slot, len(objects) + np.arange(len(new))]))
        updated = np.zeros(first + len(new), bool)
        updated[objects] = True
        out_ptr, out_obj, out_value = self._spare
        need = len(self.obj) + view.weights.nnz
        if len(out_obj) < need:  # grow the spare buffer by half again
            out_obj, out_value = np.empty(need + need // 2, np.int64), np.empty(need + need // 2)
        w = view.weights
        m = _apply_view(
            self.indptr,
            self.obj,
            self.value,
            view.starts,
            view.level,
            w.indices,
            w.data,
            view.lo,
            target,
            target_obj,
            first,
            updated,
            view.total,
            out_ptr,
            out_obj,
            out_value,
        )
        self._spare = (
            self.indptr,
            self.obj.base if self.obj.base is not None else self.obj,
            self.value.base if self.value.base is not None else self.value,
        )
        self.indptr, self.obj, self.value = out_ptr, out_obj[:m], out_value[:m]
        self.views.extend({view_index} for _ in range(len(new)))
        return np.arange(first, first + len(new))


@numba.njit(cache=True)
def _level_starts(w_indptr, w_indices, offsets):
    """Where each level's entries start in every row of a csr matrix.

    (N, L + 1) int64: the entries of level l in row g of a csr matrix with sorted columns are
    starts[g, l] : starts[g, l + 1] (level l = columns offsets[l] : offsets[l + 1]).
    """
    n, n_levels = w_indptr.shape[0] - 1, offsets.shape[0] - 1
    starts = np.empty((n, n_levels + 1), np.int64)
    for g in range(n):
        j = w_indptr[g]
        for level in range(n_levels):
            while j < w_indptr[g + 1] and w_indices[j] < offsets[level]:
                j += 1
            starts[g, level] = j
        starts[g, n_levels] = w_indptr[g + 1]
    return starts


@numba.njit(cache=True)
def _overlap_kernel(indptr, obj, value, starts, level, w_indices, w_data, lo, slot, total, n_obj, n_masks):
    """Each object's visible footprint and its weight on each mask of one view.

    footprint[o] = sum of total[g] over the Gaussians g of object o (value > 0);
    overlap[o, p] = sum of the view's weight W[g, lo + local[p]] over them (slot[k] = p for
    local id k, -1 for none); g in increasing order, as scipy's csr products add them. A
    Gaussian without weight at this level has total 0 and adds nothing.
    """
    footprint = np.zeros(n_obj)
    overlap = np.zeros((n_obj, n_masks))
    for g in range(indptr.shape[0] - 1):
        a, b = starts[g, level], starts[g, level + 1]
        if a == b:
            continue
        for e in range(indptr[g], indptr[g + 1]):
            if value[e] > 0:
                o = obj[e]
                footprint[o] += total[g]
                for j in range(a, b):
                    p = slot[w_indices[j] - lo]
                    if p >= 0:
                        overlap[o, p] += w_data[j]
    return footprint, overlap


@numba.njit(cache=True)
def _apply_view(
    indptr,
    obj,
    value,
    starts,
    level,
    w_indices,
    w_data,
    lo,
    target,
    target_obj,
    first_new,
    updated,
    total,
    out_ptr,
    out_obj,
    out_value,
):
    """Rewrite the evidence entries after one view.

    Write the evidence entries (indptr, obj, value) after one view into out_*; returns their
    count. target[k] (-1: none) is the target of local mask k (column lo + k), target_obj[t]
    its object; objects >= first_new are new. Per Gaussian g, W1 of each target object = its
    masks' weights added in column order; an updated object's entry becomes (E + 2 W1) -
    total[g], dropped when E + 2 W1 is exactly 0 (as scipy's sparse add drops it); a new
    object's entry is 2 W1 - total[g]. Gaussians without weight at this level are copied. The
    objects of a Gaussian are in no particular order.
    """
    n = indptr.shape[0] - 1
    longest = 0
    for g in range(n):
        longest = max(longest, starts[g, level + 1] - starts[g, level])
    buf_obj = np.empty(longest, np.int64)
    buf_w1 = np.empty(longest)
    buf_used = np.empty(longest, np.bool_)
    out_ptr[0] = 0
    m = 0
    for g in range(n):
        a, b = starts[g, level], starts[g, level + 1]
        k = 0  # W1 of the target objects at g, by object
        for j in range(a, b):
            t = target[w_indices[j] - lo]
            if t >= 0:
                o = target_obj[t]
                q = 0
                while q < k and buf_obj[q] != o:
                    q += 1
                if q == k:
                    buf_obj[k], buf_w1[k], buf_used[k] = o, 0.0, False
                    k += 1
                buf_w1[q] += w_data[j]
        for e in range(indptr[g], indptr[g + 1]):
            o, s = obj[e], value[e]
            if updated[o]:  # (E + 2 W1) - total, with W1 = 0 unless the object has masks at g
                for q in range(k):
                    if buf_obj[q] == o:
                        s += 2.0 * buf_w1[q]
                        buf_used[q] = True
                        break
                if s == 0.0:
                    continue
                s -= total[g]
            out_obj[m], out_value[m] = o, s
            m += 1
        for q in range(k):  # W1 where the object had no entry yet
            s = 2.0 * buf_w1[q]
            if not buf_used[q] and (s != 0.0 or buf_obj[q] >= first_new):
                out_obj[m], out_value[m] = buf_obj[q], s - total[g]
                m += 1
        out_ptr[g + 1] = m
    return m


class _ReferenceLevel(_LevelState):
    """The object state of one level in plain scipy.sparse.

    The same state in plain scipy.sparse, every row rewritten each view (slower; kept to
    check _Level: Associator(..., reference=True)).

    evidence  (O, N) csr float64: W1 - W0 of each object (see _Level)
    """

    def __init__(self, n_gaussians: int):
        super().__init__(n_gaussians)
        self._evidence = sp.csr_matrix((0, n_gaussians), dtype=np.float64)

    def membership(self) -> sp.csr_matrix:
        return _positive(self._evidence)

    def evidence(self) -> sp.csr_matrix:
        return self._evidence

    def overlap(self, view: _LevelColumns) -> tuple[np.ndarray, np.ndarray]:
        member = self.membership()
        return member @ view.total, (member @ view.cols).toarray()

    def update(self, objects: np.ndarray, masks: np.ndarray, slot: np.ndarray, view: _LevelColumns) -> None:
        pick = sp.csc_matrix((np.ones(len(masks)), (masks, slot)), shape=(len(view.local), len(objects)))
        w1 = (view.cols @ pick).T.tocsr()
        n_obj = self._evidence.shape[0]
        place = sp.csr_matrix((np.ones(len(objects)), (objects, np.arange(len(objects)))), shape=(n_obj, len(objects)))
        e = (self._evidence + 2.0 * (place @ w1)).tocsr()
        updated = np.zeros(n_obj, bool)
        updated[objects] = True
        rows = np.repeat(updated, np.diff(e.indptr))
        e.data[rows] -= view.total[e.indices[rows]]
        self._evidence = e

    def add(self, objects, masks, slot, new, view: _LevelColumns, view_index: int) -> np.ndarray:
        if len(masks):
            self.update(objects, masks, slot, view)
        return self.append(new, view, view_index)

    def append(self, masks: np.ndarray, view: _LevelColumns, view_index: int) -> np.ndarray:
        e = sp.csr_matrix(view.cols[:, masks].T.tocsr(), dtype=np.float64)
        e.sum_duplicates()
        e.data = 2.0 * e.data - view.total[e.indices]
        first = self._evidence.shape[0]
        self._evidence = sp.vstack([self._evidence, e], format="csr")
        self.views.extend({view_index} for _ in range(e.shape[0]))
        return np.arange(first, first + e.shape[0])


def _positive(m: sp.csr_matrix) -> sp.csr_matrix:
    """0/1 float64 csr of the positive entries of m."""
    out = m.copy()
    out.data = (out.data > 0).astype(np.float64)
    out.eliminate_zeros()
    return out


def _iou(inter: np.ndarray, area_a: np.ndarray, area_b: np.ndarray) -> np.ndarray:
    union = area_a + area_b - inter
    return np.divide(inter, union, out=np.zeros_like(inter, dtype=np.float64), where=union > 0)


def _grow_pieces(r_row, a_o, areas, start, candidates, tau_iou) -> list[int]:
    """Masks (indices into the view's masks) that together best match one object, [] if none.

    r_row (P,) the object's rendered weight on each mask, a_o its visible weight, areas (P,)
    the masks' pixel counts, start: the mask already matched to it or None, candidates: masks
    it covers. Candidates join largest overlap first while the IoU of the union rises; the
    union must reach tau_iou.
    """
    chosen = [] if start is None else [int(start)]
    inter, area = float(r_row[chosen].sum()), float(areas[chosen].sum())
    best = inter / (a_o + area - inter) if chosen else 0.0
    for m in sorted(candidates, key=lambda m: -r_row[m]):
        i, u = inter + r_row[m], area + areas[m]
        if i / (a_o + u - i) > best:
            chosen.append(m)
            inter, area, best = i, u, i / (a_o + u - i)
    return chosen if best >= tau_iou else []


_NEW, _MATCHED, _PIECE, _EXPLAINED, _IGNORED = range(5)  # what happened to a mask


def _match_masks(r, a, area, tau_iou: float, tau_contain: float) -> tuple[np.ndarray, np.ndarray]:
    """Match one view's masks to the objects seen in it.

    r (O', P) each object's rendered weight on each mask, a (O',) its whole visible weight,
    area (P,) the masks' pixel counts. Returns (row (P,) int64: the object (row of r) each mask
    labels, -1 for none; kind (P,) int8: _MATCHED / _PIECE update that object, _EXPLAINED only
    labels it, _NEW starts an object).
    """
    n_masks = r.shape[1]
    row = np.full(n_masks, -1, np.int64)
    kind = np.full(n_masks, _NEW, np.int8)
    if r.shape[0] == 0:  # no object seen so far is in this view: every mask starts one
        return row, kind
    iou = _iou(r, a[:, None], area[None])
    for i, m in zip(*linear_sum_assignment(iou, maximize=True)):
        if iou[i, m] >= tau_iou:
            row[m], kind[m] = i, _MATCHED
    # split masks: a leftover mask that an object's render covers may be a piece of it
    cover = r / area[None]
    best = np.argmax(cover, axis=0)
    candidates: dict[int, list[int]] = {}
    for m in np.flatnonzero(row < 0):
        if cover[best[m], m] >= tau_contain:
            candidates.setdefault(int(best[m]), []).append(int(m))
    for i, masks in candidates.items():
        matched = np.flatnonzero(row == i)
        chosen = _grow_pieces(r[i], a[i], area, matched[0] if len(matched) else None, masks, tau_iou)
        for m in chosen:
            if row[m] < 0:
                row[m], kind[m] = i, _PIECE if len(matched) or m != chosen[0] else _MATCHED
    # merged masks: another object's render lies inside the mask and fills a good part of it
    inside = r >= tau_contain * a[:, None]
    big = r >= (1 - tau_contain) * area[None]
    for m in np.flatnonzero(row >= 0):
        others = inside[:, m] & big[:, m]
        others[row[m]] = False
        if others.any():
            kind[m] = _EXPLAINED
    # a leftover mask mostly covered by objects inside it that labelled nothing else
    free = np.ones(r.shape[0], bool)
    free[row[row >= 0]] = False
    for m in np.flatnonzero(row < 0):
        rows_in = np.flatnonzero(inside[:, m] & free)
        if len(rows_in) and r[rows_in, m].sum() >= tau_contain * area[m]:
            i = rows_in[np.argmax(r[rows_in, m])]
            row[m], kind[m], free[i] = i, _EXPLAINED, False
    return row, kind
