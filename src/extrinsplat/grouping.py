"""Object grouping: lift every object of every level into a set of Gaussians at once.

For an object o = (level l, label k) and the views V_o where its mask is non-empty:

    W1_o(g) = sum over v in V_o of the weight T*alpha that g gives to pixels labelled k
    S_o(g)  = sum over v in V_o of the total weight of g in v;      W0_o = S_o - W1_o
    F_o     = {g : W1_o(g) > W0_o(g)}                               (backward matching)
    H_o(g)  = binary entropy of "g's projected centre lies in o's mask" over the views of V_o
              where the centre falls inside the image
    C_o     = {g : H_o(g) > tau_h and opacity(g) <= tau_alpha}      (neutral points)
    G_o     = F_o minus C_o

One `contributions` pass per view serves all objects and levels. The views are streamed: per
Gaussian a block of slots accumulates W1 and the centre-inside count for each object (level,
label) it touches; each view keeps only its visible Gaussians' totals and whether their centre fell
inside the image (S_o and the entropy's denominator need them for views where g did not touch o
yet). After the last view one pass over those lists sums S_o for the candidate pairs only (W1 > 0
or a centre inside the mask) and decides each pair in its own slot. No dense objects x Gaussians
or views x Gaussians array is ever made.
"""

from __future__ import annotations

import ctypes
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numba
import numpy as np
import scipy.sparse as sp

from ._checks import is_whole
from .cameras import Camera
from .fileio import read_npz, write_atomically
from .gaussians import Gaussians
from .raster import INRIA, RasterSettings
from .raster.api import DENSE_COLUMNS, contributions_prepared, prepare_labels
from .raster.intrinsics import prefetch

NEUTRAL_MODES = ("off", "entropy", "opacity", "both")
SLOTS_PER_LEVEL = 4  # initial slots per Gaussian and level: the objects it touches (see _Accumulator)
LABEL_BITS = 32  # key = level << LABEL_BITS | label
# The pool's arrays are views of arrays this many times its first blocks, allocated untouched
# (the system gives pages as they are first written), so it grows without a copy until then.
POOL_RESERVE = 8 if sys.platform != "win32" else 2  # Windows commits what is allocated
FMA = {"contract"}  # the S_o sums may fuse t * 1 + s: exact either way
COMPACT_CHUNKS = 64  # chunks of the pool's compaction, copied in parallel waves
SUM_BLOCK = 1024  # Gaussians per block of the final S_o sum (their entries and slots stay in cache)
# A candidate pair's decision bits, which replace its centre-inside count once it is decided
CANDIDATE, FOREGROUND, NEUTRAL = 1, 2, 4  # W1 > 0; W1 > W0 (F_o); in C_o as well
GROUPS_FORMAT, GROUPS_VERSION = "extrinsplat.groups", 1


class GroupsFormatError(ValueError):
    """A groups file that is not one, is damaged, or comes from a newer version."""


@dataclass(frozen=True, eq=False)
class ObjectGroups:
    """The Gaussians of every object, one row per object.

    members      (O, N) scipy.sparse.csr_matrix, bool: row o holds the sorted Gaussian ids of G_o
    levels       (O,) int32: granularity level of object o
    labels       (O,) int32: its label k >= 1 at that level (the id in the label images)
    view_areas   (O, V) scipy.sparse.csr_matrix, int64: mask area (pixels) of o in view v, stored
                 where > 0; V = len(cameras) given, views left out by `views=` have none
    view_names   (V,) camera names in the order of the cameras given
    n_gaussians  N
    diagnostics  per object (O,) arrays: "foreground" |F_o|, "neutral_removed" |F_o & C_o|,
                 "candidates" Gaussians with W1_o > 0; per member (aligned with
                 members.indices / members.data): "member_margin" (W1 - W0) / (W1 + W0) in (0, 1],
                 "member_entropy" H_o(g) in bits; "seen" (N,) bool: visible in at least one
                 view used; and the settings used

    Objects are addressed by row (negative rows count from the end) or by id ("L0_12"). The
    members are kept canonical (CSR, each row's ids sorted and once, no stored zeros), so that
    gaussians(o) is always sorted, whatever sparse matrix was given. Groups compare by identity.
    """

    members: sp.csr_matrix
    levels: np.ndarray
    labels: np.ndarray
    view_areas: sp.csr_matrix
    view_names: tuple
    n_gaussians: int
    diagnostics: dict = field(default_factory=dict)

    def __post_init__(self):
        members = sp.csr_matrix(self.members, dtype=bool)
        if not members.has_canonical_format:
            members = members.copy()
            members.sum_duplicates()  # sorts each row and merges repeated ids
        if members.nnz and not members.data.all():
            members = members.copy()
            members.eliminate_zeros()
        object.__setattr__(self, "members", members)
        for name in ("levels", "labels"):  # read-only views: object_ids and the id table are cached
            view = np.asarray(getattr(self, name)).view()
            view.flags.writeable = False
            object.__setattr__(self, name, view)
        n_objects = members.shape[0]
        if np.shape(self.levels) != (n_objects,) or np.shape(self.labels) != (n_objects,):
            raise ValueError(f"groups: {n_objects} member rows but levels {np.shape(self.levels)} and labels {np.shape(self.labels)}")
        if members.shape[1] != self.n_gaussians:
            raise ValueError(f"groups: members have {members.shape[1]} columns for {self.n_gaussians} Gaussians")
        if self.view_areas.shape != (n_objects, len(self.view_names)):
            raise ValueError(f"groups: view_areas {self.view_areas.shape}, expected ({n_objects}, {len(self.view_names)} views)")

    def __len__(self) -> int:
        return int(self.levels.shape[0])

    @cached_property
    def object_ids(self) -> tuple[str, ...]:
        """Readable ids "L{level}_{label}", e.g. "L0_12", in row order."""
        return tuple(f"L{lv}_{k}" for lv, k in zip(self.levels.tolist(), self.labels.tolist()))

    @cached_property
    def _rows(self) -> dict[str, int]:
        return {oid: o for o, oid in enumerate(self.object_ids)}

    def index_of(self, object_id: str) -> int:
        """Row of an object id such as "L0_12"; KeyError naming the id when there is none."""
        try:
            return self._rows[object_id]
        except (KeyError, TypeError):
            raise KeyError(f"no object {object_id!r} in these groups") from None

    def row(self, o: int | str) -> int:
        """The row of object o: a row (negative from the end) or an id; IndexError or KeyError."""
        if isinstance(o, str):
            return self.index_of(o)
        if not is_whole(o):
            raise TypeError(f"an object is a row number or an id such as 'L0_1', got {o!r}")
        if not -len(self) <= o < len(self):
            raise IndexError(f"object row {o} out of range for {len(self)} objects")
        return int(o) % len(self)

    def gaussians(self, o: int | str) -> np.ndarray:
        """Sorted int64 Gaussian ids of object o (a row or an id)."""
        o, m = self.row(o), self.members
        return m.indices[m.indptr[o] : m.indptr[o + 1]].astype(np.int64)

    def sizes(self) -> np.ndarray:
        """(O,) number of Gaussians in each group."""
        return np.diff(self.members.indptr)

    def views(self, o: int | str) -> tuple[np.ndarray, np.ndarray]:
        """(view indices, mask areas in pixels) of object o, largest area first."""
        o, a = self.row(o), self.view_areas
        cols, areas = a.indices[a.indptr[o] : a.indptr[o + 1]], a.data[a.indptr[o] : a.indptr[o + 1]]
        order = np.lexsort((cols, -areas))  # ties: lower view index first
        return cols[order].astype(np.int64), areas[order].astype(np.int64)

    def key_views(self, o: int | str, n: int = 3) -> np.ndarray:
        """Indices of the n (>= 1) views with the largest mask area of object o."""
        if not is_whole(n, 1):
            raise ValueError(f"n must be a whole number >= 1, got {n!r}")
        return self.views(o)[0][:n]

    def objects_at(self, level: int) -> np.ndarray:
        """Rows of the objects of one level."""
        return np.flatnonzero(self.levels == level)

    def save(self, path, overwrite: bool = False) -> Path:
        """Write the groups to one .npz file (no pickle), atomically; see load_groups."""
        arrays = dict(
            format=np.array(GROUPS_FORMAT), version=np.array(GROUPS_VERSION), n_gaussians=np.array(self.n_gaussians),
            members_indptr=self.members.indptr, members_indices=self.members.indices,
            levels=self.levels, labels=self.labels, view_names=np.array(self.view_names, dtype=str),
            areas_indptr=self.view_areas.indptr, areas_indices=self.view_areas.indices, areas_data=self.view_areas.data,
        )  # fmt: skip
        for key, value in self.diagnostics.items():
            array = np.asarray(value)
            if array.dtype.hasobject:  # would be pickled, and load_groups refuses pickles
                raise ValueError(f"diagnostic {key!r} is not numbers or strings ({type(value).__name__}): it cannot be saved")
            arrays[f"diag_{key}"] = array
        return write_atomically(path, lambda f: np.savez(f, **arrays), overwrite=overwrite)


_GROUPS_KEYS = ("format", "version", "n_gaussians", "members_indptr", "members_indices", "levels", "labels",
                "view_names", "areas_indptr", "areas_indices", "areas_data")
# diagnostics with one value per object, per member, per Gaussian
_PER_OBJECT = ("foreground", "neutral_removed", "candidates")
_PER_MEMBER, _PER_GAUSSIAN = ("member_margin", "member_entropy"), ("seen",)


def load_groups(path) -> ObjectGroups:
    """Read groups written by ObjectGroups.save; GroupsFormatError names the file and the problem."""
    path = Path(path)
    try:
        data = read_npz(path)
    except FileNotFoundError:
        raise
    except (ValueError, OSError) as e:  # not a zip, damaged members, unreadable
        raise GroupsFormatError(f"{path}: not a readable groups file ({e})") from None
    if data.get("format", np.zeros(0)).shape != () or str(data["format"]) != GROUPS_FORMAT:
        raise GroupsFormatError(f"{path}: not an extrinsplat groups file")
    try:
        return _groups_from_arrays(data)
    except GroupsFormatError as e:
        raise GroupsFormatError(f"{path}: {e}") from None
    except (KeyError, ValueError, TypeError, IndexError) as e:
        raise GroupsFormatError(f"{path}: damaged groups file ({type(e).__name__}: {e})") from None


def _groups_from_arrays(data: dict[str, np.ndarray]) -> ObjectGroups:
    version = data.get("version")
    if version is None or version.shape != () or version.dtype.kind not in "iu":
        raise GroupsFormatError("damaged groups file: no version number")
    if int(version) < 1:
        raise GroupsFormatError(f"damaged groups file: version {int(version)}")
    if int(version) > GROUPS_VERSION:  # before anything else: a newer file may hold other arrays
        raise GroupsFormatError(f"groups format version {int(version)} is newer than this extrinsplat reads ({GROUPS_VERSION}); upgrade extrinsplat")
    missing = [k for k in _GROUPS_KEYS if k not in data]
    if missing:
        raise GroupsFormatError(f"damaged groups file: no {', '.join(missing)}")
    for key in _GROUPS_KEYS[2:]:
        kind = "U" if key == "view_names" else "iuf" if key == "areas_data" else "iu"
        if data[key].dtype.kind not in kind:
            raise GroupsFormatError(f"damaged groups file: {key} stored as {data[key].dtype}")
    if data["n_gaussians"].shape != ():
        raise GroupsFormatError("damaged groups file: n_gaussians is not a single number")
    n, levels, labels = int(data["n_gaussians"]), data["levels"], data["labels"]
    if levels.ndim != 1 or labels.shape != levels.shape or data["view_names"].ndim != 1:
        raise GroupsFormatError(f"damaged groups file: {levels.shape} levels, {labels.shape} labels, {data['view_names'].shape} view names")
    if levels.size and (levels.min() < 0 or levels.max() > 255 or labels.min() < 1 or labels.max() > np.iinfo(np.int32).max):
        raise GroupsFormatError("damaged groups file: levels must be 0..255 and labels 1..2^31-1")
    levels, labels = levels.astype(np.int32), labels.astype(np.int32)
    if np.unique((levels.astype(np.int64) << LABEL_BITS) | labels).size != levels.size:
        raise GroupsFormatError("damaged groups file: an object (level, label) appears twice")
    areas_data = data["areas_data"]
    if areas_data.size and not (np.isfinite(areas_data).all() and areas_data.min() > 0 and (areas_data == np.round(areas_data)).all()):
        raise GroupsFormatError("damaged groups file: mask areas must be whole numbers of pixels > 0")
    for key in ("members_indptr", "areas_indptr"):
        indptr = data[key]
        if indptr.size == 0 or indptr[0] != 0 or (np.diff(indptr) < 0).any():
            raise GroupsFormatError(f"damaged groups file: {key} does not start at 0 and rise")
    names = tuple(str(x) for x in data["view_names"])
    members = sp.csr_matrix((np.ones(data["members_indices"].size, bool), data["members_indices"], data["members_indptr"]), shape=(levels.size, n))
    areas = sp.csr_matrix((data["areas_data"], data["areas_indices"], data["areas_indptr"]), shape=(levels.size, len(names)))
    members.check_format(full_check=True)
    areas.check_format(full_check=True)
    if not (members.has_sorted_indices and members.has_canonical_format):
        raise GroupsFormatError("damaged groups file: a group's Gaussian ids are not sorted and distinct")
    diagnostics = {k[5:]: (v.item() if v.ndim == 0 else v) for k, v in data.items() if k.startswith("diag_")}
    sizes = dict.fromkeys(_PER_OBJECT, levels.size) | dict.fromkeys(_PER_MEMBER, members.nnz) | dict.fromkeys(_PER_GAUSSIAN, n)
    for key, value in diagnostics.items():
        if key in sizes:
            expected = sizes[key]
            if np.shape(value) != (expected,):
                raise GroupsFormatError(f"damaged groups file: diagnostic {key!r} has shape {value.shape}, expected ({expected},)")
    return ObjectGroups(members, levels, labels, areas, names, n, diagnostics)


# ---------------------------------------------------------------------------------------------
# Inputs


def resolve_views(views, n_cameras: int) -> np.ndarray:
    """View indices to use: None = all, an int s = every s-th view, or a sequence of indices."""
    if views is None:
        return np.arange(n_cameras)
    if isinstance(views, (int, np.integer)) and not isinstance(views, bool):
        if views < 1:
            raise ValueError(f"views={views}: a stride must be >= 1")
        return np.arange(0, n_cameras, int(views))
    if isinstance(views, (str, bytes, bool, float, np.floating)) or not hasattr(views, "__len__"):
        raise TypeError(f"views must be None, a whole-number stride or a sequence of view indices, got {views!r}")
    idx = np.asarray(views).ravel()
    if idx.size == 0:
        raise ValueError("views is empty: give at least one view index")
    if not np.issubdtype(idx.dtype, np.integer):
        raise TypeError(f"views must hold whole-number view indices, got {idx.dtype} values")
    idx = idx.astype(np.int64)
    if idx.size and (idx.min() < 0 or idx.max() >= n_cameras):
        raise ValueError(f"views: indices must be in 0..{n_cameras - 1}, got {idx.min()}..{idx.max()}")
    if np.unique(idx).size != idx.size:
        raise ValueError("views: an index appears twice (each view counts once in W1 and W0)")
    return idx


def mask_getter(masks, cams: Sequence[Camera]) -> Callable[[int], np.ndarray]:
    """A function view index -> label images of that view, from a (V, L, H, W) or (V, H, W)
    array, a sequence of per-view arrays, or a callable f(view_index, camera)."""
    if callable(masks) and not hasattr(masks, "__getitem__"):
        return lambda v: masks(v, cams[v])
    if isinstance(masks, (str, bytes, Path)):
        raise TypeError(f"masks is a path ({masks!s}): read label folders first (extrinsplat.masks.load_label_folders)")
    if not hasattr(masks, "__getitem__") or not hasattr(masks, "__len__"):
        raise TypeError("masks must be an array (V, L, H, W), a sequence of (L, H, W) label images, or a callable")
    if len(masks) != len(cams):
        raise ValueError(f"masks has {len(masks)} views but there are {len(cams)} cameras")
    if isinstance(masks, Mapping) and set(masks) != set(range(len(cams))):
        raise ValueError(f"masks given as a mapping must have the view indices 0..{len(cams) - 1} as keys")
    return lambda v: masks[v]


def view_labels(get_masks, v: int, cam: Camera, n_levels: int | None) -> np.ndarray:
    """Label images (L, H, W) int32 of view v, checked against its camera and the level count."""
    labels = np.asarray(get_masks(v))
    if labels.ndim == 2:
        labels = labels[None]
    if labels.ndim != 3 or labels.shape[1:] != (cam.height, cam.width):
        raise ValueError(
            f"masks of view {v} ({cam.name!r}) must have shape (L, {cam.height}, {cam.width}), got {labels.shape}"
        )
    if n_levels is not None and labels.shape[0] != n_levels:
        raise ValueError(f"masks of view {v} ({cam.name!r}) have {labels.shape[0]} levels, the first view had {n_levels}")
    if not np.issubdtype(labels.dtype, np.integer):
        raise ValueError(f"masks of view {v} ({cam.name!r}) must be integer label images, got {labels.dtype}")
    return labels


def mask_areas(labels: np.ndarray, level_offsets: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(keys, areas) of the labels k >= 1 present in (L, H, W) label images; key = l << 32 | k,
    ordered by level, then label. With the level_offsets of prepare_labels (labels as it gives
    them: int32, level l's ids below level_offsets[l + 1] - level_offsets[l]), one compiled
    pass counts all levels (room, 3 levels: 1.2 ms per view, 4.0 ms with np.bincount)."""
    if level_offsets is not None:
        n_chunks = max(1, min(labels.shape[1], 4 * numba.get_num_threads()))
        column_counts = _column_counts(labels, level_offsets, n_chunks)
    keys, areas = [], []
    for level, image in enumerate(labels):
        if level_offsets is not None:
            counts = column_counts[level_offsets[level] : level_offsets[level + 1]]
        elif image.size and image.max() > DENSE_COLUMNS:
            counts = None  # large ids: count the ones that occur
        else:
            counts = np.bincount(image.ravel())
        if counts is None:
            present, count = np.unique(image[image > 0], return_counts=True)
        else:
            present = np.flatnonzero(counts[1:]) + 1
            count = counts[present]
        keys.append((np.int64(level) << LABEL_BITS) | present.astype(np.int64))
        areas.append(count)
    return np.concatenate(keys), np.concatenate(areas).astype(np.int64)


@numba.njit(parallel=True, cache=True)
def _column_counts(labels, level_offsets, n_chunks):
    """(level_offsets[-1],) int64: pixels of each column level_offsets[l] + label of the label
    images (L, H, W), counted in parallel over chunks of image rows (one histogram each)."""
    n_levels, h, w = labels.shape
    n_columns = level_offsets[-1]
    partial = np.zeros((n_chunks, n_columns), np.int64)
    for c in numba.prange(n_chunks):
        for lv in range(n_levels):
            offset = level_offsets[lv]
            for y in range(c * h // n_chunks, (c + 1) * h // n_chunks):
                for x in range(w):
                    partial[c, offset + labels[lv, y, x]] += 1
    counts = np.zeros(n_columns, np.int64)
    for c in range(n_chunks):
        counts += partial[c]
    return counts


def _original_keys(keys: np.ndarray, originals: list[np.ndarray]) -> np.ndarray:
    """Keys of compact_label_ids' labels (level << 32 | compact id) -> keys of the original ids."""
    level, label = keys >> LABEL_BITS, keys & ((1 << LABEL_BITS) - 1)
    original = np.array([originals[lv][k] for lv, k in zip(level, label)], np.int64).reshape(keys.shape)
    return (level << LABEL_BITS) | original


# ---------------------------------------------------------------------------------------------
# Per-view accumulation (Numba)


# Per Gaussian g, a block of slots in one flat pool, block_start[g] : block_start[g] + capacity[g],
# the first n_used[g] holding the objects g touched so far with their W1 and centre-inside
# counts. Objects are int32 ids numbered in order of first appearance (_Accumulator.object_ids;
# the final pass maps them to the sorted object keys), W1 is float64 and the count 16 bits: 14
# bytes a slot. A Gaussian that runs out (a large splat over many labels, seen from many views)
# is moved to a block twice as large at the end of the pool; when the pool is full it is
# compacted in place and enlarged to 1.5 x its blocks. Blocks stay contiguous, so a search
# reads a cache line or two. A view is added in three passes: add what fits (parallel), give
# the Gaussians that ran out their new blocks (prefix sums, then a parallel copy), add the rest
# (parallel, those Gaussians only).


# Rows ahead whose pool block _add_view and _move_blocks prefetch (raster/intrinsics.py).
ADD_AHEAD = 8


@numba.njit(inline="always")
def _prefetch_block(keys, w1, inside, a):
    """Ask for the first cache lines of the block starting at slot a (w1's 8-byte slots: two)."""
    prefetch(keys, a)
    prefetch(w1, a)
    prefetch(w1, a + 8)
    prefetch(inside, a)


@numba.njit(inline="always")
def _slot_of(keys, w1, inside, a, used, capacity, key):
    """(slot, used): where `key` sits among the `used` slots of the block starting at a, claiming
    the next free slot for a new key (used + 1); slot -1 when the block has no room left."""
    k = 0
    while k < used and keys[a + k] != key:
        k += 1
    if k == used:
        if used == capacity:
            return -1, used
        keys[a + k], w1[a + k], inside[a + k] = key, 0.0, 0  # claim (the pool is not cleared)
        used += 1
    return k, used


@numba.njit(parallel=True, cache=True)
def _add_view(rows, old_used, indptr, indices, data, col_object, level_offsets, centres,
              keys, w1, inside, block_start, capacity, n_used, overflow):  # fmt: skip
    """Add the view's entries of `rows` (each Gaussian's weights, then its centre label at each
    level) into their blocks. First pass (old_used empty): count in overflow[g] the entries
    that find no room. Second pass, after the move: only the entries that overflowed before,
    i.e. whose key is not among g's first old_used[g] keys."""
    second = old_used.shape[0] > 0
    n_levels = centres.shape[0]
    n_rows = rows.shape[0]
    for i in numba.prange(n_rows):
        if i + ADD_AHEAD < n_rows:  # the block of a row ahead: scattered in the pool
            _prefetch_block(keys, w1, inside, block_start[rows[i + ADD_AHEAD]])
        g = rows[i]
        a, used, room = block_start[g], n_used[g], capacity[g]
        first_new = old_used[i] if second else 0  # slots below it were added in the first pass
        missed = 0
        for p in range(indptr[g], indptr[g + 1]):
            key = col_object[indices[p]]
            if key < 0:  # label 0, no object
                continue
            k, used = _slot_of(keys, w1, inside, a, used, room, key)
            if k < 0:
                missed += 1
            elif k >= first_new:
                w1[a + k] += np.float64(data[p])
        for level in range(n_levels):
            label = centres[level, g]
            key = col_object[level_offsets[level] + label] if label >= 1 else np.int32(-1)
            if key < 0:
                continue
            k, used = _slot_of(keys, w1, inside, a, used, room, key)
            if k < 0:
                missed += 1
            elif k >= first_new:
                inside[a + k] += 1
        n_used[g] = used
        if not second:
            overflow[g] = missed


@numba.njit(parallel=True, cache=True)
def _relabel_in_place(values, new_value):
    """values[i] = new_value[values[i]]."""
    for i in numba.prange(values.shape[0]):
        values[i] = new_value[values[i]]


@numba.njit(parallel=True, cache=True)
def _move_blocks(rows, new_start, new_capacity, keys, w1, inside, block_start, capacity, n_used):
    """Copy each row's used slots to its new, larger block (new_start, new_capacity)."""
    n_rows = rows.shape[0]
    for i in numba.prange(n_rows):
        if i + ADD_AHEAD < n_rows:  # the old block of a row ahead (the new ones are in order)
            _prefetch_block(keys, w1, inside, block_start[rows[i + ADD_AHEAD]])
        g = rows[i]
        a, b = block_start[g], new_start[i]
        for k in range(n_used[g]):
            keys[b + k], w1[b + k], inside[b + k] = keys[a + k], w1[a + k], inside[a + k]
        block_start[g], capacity[g] = b, new_capacity[i]


@numba.njit(cache=True)
def _compact_in_place_serial(order, keys, w1, inside, block_start, capacity, n_used):
    """Slide every block down to close the gaps, in increasing order of block start (`order`),
    so that a block only ever moves over space already vacated. Returns the new end. The
    readable form of _compact_in_place (the tests compare the two)."""
    end = 0
    for g in order:
        a = block_start[g]
        for k in range(n_used[g]):
            keys[end + k], w1[end + k], inside[end + k] = keys[a + k], w1[a + k], inside[a + k]
        block_start[g] = end
        end += capacity[g]
    return end


@numba.njit(parallel=True, cache=True)
def _compact_in_place(order, keys, w1, inside, block_start, capacity, n_used, n_chunks):
    """_compact_in_place_serial in parallel waves of chunks of `order`. A block moves down only,
    so its copy can only overwrite the sources of blocks before it: consecutive chunks k..b can
    be copied at the same time when chunk b's destinations end at or below the first source of
    chunk k (each chunk in order, as the serial loop). Returns the new end."""
    n = order.shape[0]
    dest = np.empty(n + 1, np.int64)  # new block starts, in block order
    dest[0] = 0
    for i in range(n):
        dest[i + 1] = dest[i] + capacity[order[i]]
    k = 0
    while k < n_chunks:
        first_source = block_start[order[k * n // n_chunks]] if k * n // n_chunks < n else 0
        b = k
        while b + 1 < n_chunks and dest[(b + 2) * n // n_chunks] <= first_source:
            b += 1
        for c in numba.prange(k, b + 1):
            for i in range(c * n // n_chunks, (c + 1) * n // n_chunks):
                g, d = order[i], dest[i]
                a = block_start[g]
                for j in range(n_used[g]):
                    keys[d + j], w1[d + j], inside[d + j] = keys[a + j], w1[a + j], inside[a + j]
                block_start[g] = d
        k = b + 1
    return dest[n]


class _Accumulator:
    """W1 and centre-inside counts per (Gaussian, object), streamed over views (see above)."""

    def __init__(self, n: int, n_views: int):
        self.n = n
        # counts of views with the centre inside: 16 bits are enough for up to 65,535 views
        self.inside_dtype = np.uint16 if n_views < 2**16 else np.int32
        self.object_ids: dict[int, int] = {}  # object key (level << 32 | label) -> id in the pool
        self.keys = self.w1 = self.inside = None  # the pool, allocated at the first view (L known)
        self.reserved: tuple[np.ndarray, ...] = ()  # the arrays the pool's arrays are the start of
        self.block_start = np.zeros(n, np.int64)
        self.capacity = np.zeros(n, np.int32)
        self.n_used = np.zeros(n, np.int32)
        self.overflow = np.zeros(n, np.int32)
        self.end = 0
        # The Gaussians in increasing order of block start, as of the last compaction, and the
        # (rows, new starts) of every move since: _block_order needs no sort.
        self.order = np.arange(n, dtype=np.int64)
        self.moves: list[tuple[np.ndarray, np.ndarray]] = []

    def _start(self, n_levels: int) -> None:
        per_gaussian = SLOTS_PER_LEVEL * n_levels
        self.capacity[:] = per_gaussian
        self.block_start = np.arange(self.n, dtype=np.int64) * per_gaussian
        self.end = self.n * per_gaussian
        size = 2 * self.end
        try:
            self.reserved = self._new_arrays(max(size, POOL_RESERVE * self.end))
        except MemoryError:  # the system would not hand out that much address space
            self.reserved = self._new_arrays(size)
        self._use(size)

    def _new_arrays(self, size: int) -> tuple[np.ndarray, ...]:
        return np.empty(size, np.int32), np.empty(size, np.float64), np.empty(size, self.inside_dtype)

    def _use(self, size: int) -> None:
        """Make the pool the first `size` slots of the reserved arrays, enlarging those first
        (realloc: a copy) when they are shorter."""
        if size > self.reserved[0].size:
            self.keys = self.w1 = self.inside = None  # no view of the reserved arrays may outlive them
            for a in self.reserved:
                a.resize(size, refcheck=False)  # only the pool's arrays, dropped above, viewed them
        self.keys, self.w1, self.inside = (a[:size] for a in self.reserved)

    def _make_room(self, extra: int) -> None:
        """Close the gaps in the pool in place, then enlarge it to 1.5 x its blocks plus `extra`
        slots (within the reserved arrays, no copy)."""
        self.order, self.moves = self._block_order(), []  # compaction keeps the order of the blocks
        self.end = _compact_in_place(self.order, self.keys, self.w1, self.inside, self.block_start, self.capacity,
                                     self.n_used, COMPACT_CHUNKS)  # fmt: skip
        self._use((self.end + extra) * 3 // 2)

    def _block_order(self) -> np.ndarray:
        """(n,) int64: the Gaussians in increasing order of block start. Moved blocks go to the
        end of the pool, in the order of the moves, so this is the order of the last compaction
        without the Gaussians moved since, then those in the order of their last move (a
        stable sort of 1M starts took 44 ms)."""
        if not self.moves:
            return self.order
        rows = np.concatenate([r for r, _ in self.moves])
        starts = np.concatenate([s for _, s in self.moves])
        moved = np.zeros(self.n, bool)
        moved[rows] = True
        last_move = self.block_start[rows] == starts  # a Gaussian moved twice counts at its last move
        return np.concatenate([self.order[~moved[self.order]], rows[last_move].astype(np.int64)])

    def column_objects(self, c, keys: np.ndarray, object_keys: np.ndarray) -> np.ndarray:
        """(n_columns,) int32: the pool's object id of each column of this view's contributions
        (-1 for label 0 and for labels absent from the view), numbering new objects as they
        first appear. keys: the (level, label) keys of the view's masks as c numbers its
        columns (mask_areas); object_keys: the objects they are (the same unless compacted)."""
        col_object = np.full(int(c.level_offsets[-1]), -1, np.int32)
        ids = np.array([self.object_ids.setdefault(int(k), len(self.object_ids)) for k in object_keys], np.int32)
        if keys.size:
            col_object[c.level_offsets[keys >> LABEL_BITS] + (keys & ((1 << LABEL_BITS) - 1))] = ids
        return col_object

    def add(self, c, keys: np.ndarray, object_keys: np.ndarray, seen: np.ndarray) -> None:
        """Add one view's contributions c (keys, object_keys: as in column_objects; seen: the
        view's visible Gaussians, ascending; the others have no weight and no centre label)."""
        if self.keys is None:
            self._start(c.n_levels)
        w = c.weights
        view = (w.indptr, w.indices, w.data, self.column_objects(c, keys, object_keys), c.level_offsets, c.centre_labels)
        _add_view(seen, np.zeros(0, np.int32), *view, *self._state())
        rows = seen[self.overflow[seen] > 0]  # the first pass set overflow for every row of seen
        if rows.size:
            old_used = self.n_used[rows].copy()
            new_capacity = np.maximum(2 * self.capacity[rows], self.n_used[rows] + self.overflow[rows]).astype(np.int32)
            needed = int(new_capacity.sum(dtype=np.int64))
            if self.end + needed > self.keys.size:
                self._make_room(needed)
            new_start = self.end + np.concatenate([[0], np.cumsum(new_capacity[:-1], dtype=np.int64)])
            _move_blocks(rows, new_start, new_capacity, self.keys, self.w1, self.inside, self.block_start,
                         self.capacity, self.n_used)  # fmt: skip
            self.moves.append((rows, new_start))
            self.end += needed
            _add_view(rows, old_used, *view, *self._state())

    def tighten(self) -> None:
        """Close every gap (each block shrinks to its used slots) and give back the rest of the
        pool: the final passes then read the used slots alone, in one run."""
        if self.keys is None:
            return
        self.capacity[:] = self.n_used
        self._make_room(0)
        self.keys = self.w1 = self.inside = None
        for a in self.reserved:
            a.resize(self.end, refcheck=False)  # shrinks in place: the tail's pages go back
        (self.keys, self.w1, self.inside), self.reserved = self.reserved, ()

    def sorted_objects(self, object_keys: np.ndarray) -> np.ndarray:
        """The pool's object ids replaced, in place, by their index in the sorted object_keys;
        returns that (int32) array, which was the pool's keys."""
        if self.keys is None:
            return np.zeros(0, np.int32)
        index_of_id = np.zeros(max(1, len(self.object_ids)), np.int32)
        ids = np.fromiter(self.object_ids.values(), np.int64, len(self.object_ids))
        keys = np.fromiter(self.object_ids.keys(), np.int64, len(self.object_ids))
        index_of_id[ids] = np.searchsorted(object_keys, keys)
        objects, self.keys = self.keys, None
        _relabel_in_place(objects, index_of_id)
        return objects

    def _state(self) -> tuple:
        return self.keys, self.w1, self.inside, self.block_start, self.capacity, self.n_used, self.overflow

    def nbytes(self) -> int:
        return 0 if self.keys is None else self.keys.nbytes + self.w1.nbytes + self.inside.nbytes


class _ViewTotals:
    """Per used view: its visible Gaussians, their total weight, whether their centre is in the image."""

    def __init__(self):
        self.ids: list[np.ndarray] = []
        self.totals: list[np.ndarray] = []
        self.centre_in: list[np.ndarray] = []

    def add(self, c, ids: np.ndarray) -> None:
        """Keep view c's totals of its visible Gaussians `ids` (int32, ascending)."""
        self.ids.append(ids)
        self.totals.append(c.total[ids].astype(np.float32))  # float32: a third less memory over many views
        self.centre_in.append(c.centre_labels[0, ids] >= 0)

    def seen(self, n: int) -> np.ndarray:
        """(n,) bool: visible in at least one of the views."""
        out = np.zeros(n, bool)
        for ids in self.ids:
            out[ids] = True
        return out

    def nbytes(self) -> int:
        return sum(a.nbytes for lst in (self.ids, self.totals, self.centre_in) for a in lst)

    def typed_lists(self) -> tuple:
        """The three per-view lists as Numba typed lists (the arrays are not copied)."""
        return tuple(numba.typed.List(lst) for lst in (self.ids, self.totals, self.centre_in))

    def release(self) -> None:
        """Drop the per-view arrays (after the last use of them) and hand their memory back."""
        for lst in (self.ids, self.totals, self.centre_in):
            lst.clear()
        _trim_heap()


def _trim_heap() -> None:
    """Give freed heap memory back to the system (glibc's malloc_trim; nothing elsewhere).

    Arrays of a few MB, such as the per-view totals, come from the heap once glibc has raised its
    mmap threshold, and freeing them leaves the pages resident: over 180 views of the 1M room
    (300 MB of totals) the peak RSS went from 2,041 to 1,827 MB once they were handed back."""
    if not sys.platform.startswith("linux"):
        return
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc
        pass


@numba.njit(cache=True)
def _block_view_lists(view_ids, view_totals, view_centre_in, g0, g1):
    """The entries of Gaussians g0 <= g < g1 in all views as lists per Gaussian, in view order:
    (start (g1 - g0 + 1,): Gaussian g0 + k's entries are start[k]:start[k + 1], view (int32),
    total (float64), centre_in (uint8))."""
    n_views = len(view_ids)
    first, last = np.empty(n_views, np.int64), np.empty(n_views, np.int64)
    start = np.zeros(g1 - g0 + 1, np.int64)
    for v in range(n_views):
        ids = view_ids[v]
        first[v], last[v] = np.searchsorted(ids, g0), np.searchsorted(ids, g1)
        for i in range(first[v], last[v]):
            start[ids[i] - g0 + 1] += 1
    for k in range(g1 - g0):
        start[k + 1] += start[k]
    cursor = start[:-1].copy()
    view = np.empty(start[-1], np.int32)
    total = np.empty(start[-1], np.float64)
    centre_in = np.empty(start[-1], np.uint8)
    for v in range(n_views):
        ids, totals, inside = view_ids[v], view_totals[v], view_centre_in[v]
        for i in range(first[v], last[v]):
            k = ids[i] - g0
            view[cursor[k]], total[cursor[k]], centre_in[cursor[k]] = v, totals[i], inside[i]
            cursor[k] += 1
    return start, view, total, centre_in


@numba.njit(cache=True, inline="always")
def _decide(e, s_o, n_valid, w1, flags, scores, opacity, tau_h, tau_alpha, mode):
    """Decide candidate pair e from its S_o and its count of views with a valid centre, in
    place: flags[e] (the pool's centre-inside count until now) becomes its decision bits, and
    for a foreground pair scores[2 e], scores[2 e + 1] (float32, the bytes of w1[e]) its margin
    (W1 - W0) / (W1 + W0) in (0, 1] and entropy. W1 > W0 is decided in float64 before w1[e] is
    written."""
    w = w1[e]
    w0 = s_o - w
    decision = CANDIDATE if w > 0 else 0
    if w > w0:  # W1 > W0
        entropy = _entropy(flags[e], n_valid)
        decision |= FOREGROUND
        if _is_neutral(entropy, opacity, tau_h, tau_alpha, mode):
            decision |= NEUTRAL
        # W1 > 0 here (2 W1 > S_o >= 0). Where the true W0 is 0, S_o - W1 can come out a rounding
        # below it (the two sums run in different orders): the margin takes W0 >= 0, so it stays
        # within (0, 1]; the decision above keeps the sums as they are.
        w0 = max(w0, 0.0)
        scores[2 * e] = (w - w0) / (w + w0)
        scores[2 * e + 1] = entropy
    flags[e] = decision


@numba.njit(parallel=True, cache=True, fastmath=FMA)
def _decide_over_views(view_ids, view_totals, view_centre_in, present, block_start, n_used, objects, w1, flags,
                       scores, opacities, tau_h, tau_alpha, mode, block_size):  # fmt: skip
    """Decide every candidate pair (g, o) (Gaussian g's slots e, objects[e]) in place (_decide),
    from S_o = the sum, in view order, of g's totals over the views v where o's mask is present
    (present (O, V) float32: 1 or 0), and the count of those views that had g's centre inside
    the image. view_ids[v] (ascending), view_totals[v], view_centre_in[v]: the view's visible
    Gaussians.

    Blocks of block_size Gaussians run in parallel. A block first lists its Gaussians' entries
    per Gaussian (_block_view_lists); then each slot's sum runs down its Gaussian's list in a
    register, four slots at a time (four independent sums on the same loads), the presence a
    factor 1 or 0 instead of a branch: adding t * 0 = 0 leaves a sum as it was, so the sums are
    those of the presence test, in view order (measured on 60 room views: 572 -> 237 ms)."""
    n = block_start.shape[0]
    for b in numba.prange((n + block_size - 1) // block_size):
        g0, g1 = b * block_size, min(n, (b + 1) * block_size)
        start, view, total, centre_in = _block_view_lists(view_ids, view_totals, view_centre_in, g0, g1)
        for k in range(g1 - g0):
            j0, j1 = start[k], start[k + 1]
            e, end = block_start[g0 + k], block_start[g0 + k] + n_used[g0 + k]
            opacity = opacities[g0 + k]
            while e + 4 <= end:
                on0, on1, on2, on3 = present[objects[e]], present[objects[e + 1]], present[objects[e + 2]], present[objects[e + 3]]
                s0 = s1 = s2 = s3 = 0.0
                c0 = c1 = c2 = c3 = 0
                for j in range(j0, j1):
                    v, t, c = view[j], total[j], centre_in[j]
                    s0, s1, s2, s3 = s0 + t * on0[v], s1 + t * on1[v], s2 + t * on2[v], s3 + t * on3[v]
                    c0, c1, c2, c3 = c0 + c * (on0[v] > 0), c1 + c * (on1[v] > 0), c2 + c * (on2[v] > 0), c3 + c * (on3[v] > 0)
                _decide(e, s0, c0, w1, flags, scores, opacity, tau_h, tau_alpha, mode)
                _decide(e + 1, s1, c1, w1, flags, scores, opacity, tau_h, tau_alpha, mode)
                _decide(e + 2, s2, c2, w1, flags, scores, opacity, tau_h, tau_alpha, mode)
                _decide(e + 3, s3, c3, w1, flags, scores, opacity, tau_h, tau_alpha, mode)
                e += 4
            for e in range(e, end):
                on = present[objects[e]]
                s, count = 0.0, 0
                for j in range(j0, j1):
                    s += total[j] * on[view[j]]
                    count += centre_in[j] * (on[view[j]] > 0)
                _decide(e, s, count, w1, flags, scores, opacity, tau_h, tau_alpha, mode)


# ---------------------------------------------------------------------------------------------
# Decisions


@numba.njit(cache=True, inline="always")
def _binary_entropy_one(p):
    """H(p) in bits: the one definition, compiled, which the grouping's passes inline and
    binary_entropy runs (NumPy's own log2 may differ from it in the last bit, and a decision
    at tau_h equal to a realised entropy would then differ from the reference's)."""
    return -(p * np.log2(p) + (1.0 - p) * np.log2(1.0 - p)) if 0.0 < p < 1.0 else 0.0


@numba.njit(cache=True)
def _binary_entropy_all(p, out):
    for i in range(p.shape[0]):
        out[i] = _binary_entropy_one(p[i])


def binary_entropy(p: np.ndarray) -> np.ndarray:
    """H(p) = -p log2 p - (1 - p) log2 (1 - p) in bits, 0 at p = 0 and p = 1."""
    p = np.asarray(p, np.float64)
    out = np.empty(p.size, np.float64)
    _binary_entropy_all(np.ascontiguousarray(p).reshape(-1), out)
    return out.reshape(p.shape)


def neutral_mask(entropy: np.ndarray, opacity: np.ndarray, tau_h: float, tau_alpha: float, mode: str) -> np.ndarray:
    """C_o membership per candidate: entropy > tau_h and/or opacity <= tau_alpha (mode)."""
    if mode == "off":
        return np.zeros(entropy.shape, bool)
    if mode == "entropy":
        return entropy > tau_h
    faint = np.asarray(opacity) <= np.float32(tau_alpha)  # in the opacities' float32, as the compiled pass
    if mode == "opacity":
        return faint
    return (entropy > tau_h) & faint


NEUTRAL_CODES = {mode: code for code, mode in enumerate(NEUTRAL_MODES)}


@numba.njit(cache=True, inline="always")
def _entropy(inside, n_valid):
    """binary_entropy of one candidate's centre labels: p = inside / n_valid (0 without a valid view)."""
    return _binary_entropy_one(inside / n_valid if n_valid > 0 else 0.0)


@numba.njit(cache=True, inline="always")
def _is_neutral(entropy, opacity, tau_h, tau_alpha, mode):
    """neutral_mask of one candidate (mode: NEUTRAL_CODES)."""
    faint = opacity <= tau_alpha
    if mode == 0:
        return False
    if mode == 1:
        return entropy > tau_h
    if mode == 2:
        return faint
    return faint and entropy > tau_h


@numba.njit(parallel=True, cache=True)
def _count_decisions(block_start, n_used, objects, flags, counts):
    """counts (4, n_chunks, O), zeroed: per chunk of Gaussians (contiguous, ascending) and object,
    the members G_o, the foreground F_o, the neutral points removed and the candidates W1 > 0
    (flags: the decisions of _decide)."""
    n_chunks, n = counts.shape[1], block_start.shape[0]
    for c in numba.prange(n_chunks):
        for g in range(c * n // n_chunks, (c + 1) * n // n_chunks):
            for e in range(block_start[g], block_start[g] + n_used[g]):
                o, f = objects[e], flags[e]
                counts[3, c, o] += (f & CANDIDATE) != 0
                if f & FOREGROUND:
                    counts[1, c, o] += 1
                    counts[2 if f & NEUTRAL else 0, c, o] += 1


@numba.njit(parallel=True, cache=True)
def _fill_members(block_start, n_used, objects, flags, scores, cursor, indices, margins, entropies):
    """Write each member (g, o) at cursor[chunk, o] (then advance it): its Gaussian into indices,
    its margin and entropy (scores, as _decide left them). Chunks are those of _count_decisions,
    so each object's members come out in increasing Gaussian order."""
    n_chunks, n = cursor.shape[0], block_start.shape[0]
    for c in numba.prange(n_chunks):
        for g in range(c * n // n_chunks, (c + 1) * n // n_chunks):
            for e in range(block_start[g], block_start[g] + n_used[g]):
                if (flags[e] & (FOREGROUND | NEUTRAL)) == FOREGROUND:  # a member: F_o, not C_o
                    o = objects[e]
                    k = cursor[c, o]
                    indices[k], margins[k], entropies[k] = g, scores[2 * e], scores[2 * e + 1]
                    cursor[c, o] = k + 1


# ---------------------------------------------------------------------------------------------
# The public function


def group_objects(
    g: Gaussians,
    cams: Sequence[Camera],
    masks,
    tau_h: float = 0.9,
    tau_alpha: float = 0.1,
    *,
    neutral: str = "both",
    views=None,
    settings: RasterSettings = INRIA,
    backend: str = "cpu",
    progress: Callable[[int, int], None] | None = None,
    timings: dict | None = None,
) -> ObjectGroups:
    """Lift every object of every level of `masks` into its group of Gaussians G_o.

    g         the scene's Gaussians (N)
    cams      the cameras (V); view v uses cams[v] and the label images masks[v]
    masks     (V, L, H, W) / (V, H, W) array, a sequence of per-view (L, H, W) label images (the
              same id k means the same object in every view of its level; 0 = no object), or a
              callable f(view_index, camera) -> labels
    tau_h     entropy threshold of neutral points (bits)
    tau_alpha opacity threshold of neutral points
    neutral   "both" (paper), "entropy", "opacity" or "off": which tests make a neutral point
    views     None (all), an int stride s (every s-th view), or a sequence of view indices
    backend   "cpu", "cuda" or "auto": where the contributions are computed (see raster.api)
    progress  called as progress(views_done, views_total) after each view
    timings   if a dict is given, seconds spent are added under "contributions", "grouping"
    """
    if neutral not in NEUTRAL_MODES:
        raise ValueError(f"neutral must be one of {NEUTRAL_MODES}, got {neutral!r}")
    for name, value in (("tau_h", tau_h), ("tau_alpha", tau_alpha)):  # an entropy in bits, an opacity
        if not 0.0 <= float(value) <= 1.0:
            raise ValueError(f"{name} must be in [0, 1], got {value}")
    cams = list(cams)
    used = resolve_views(views, len(cams))
    get_masks = mask_getter(masks, cams)
    n = len(g)
    acc, view_totals = _Accumulator(n, len(used)), _ViewTotals()
    area_keys, area_values, area_views = [], [], []
    n_levels, t_contrib, t_group = None, 0.0, 0.0
    for i, v in enumerate(used):
        # very large ids are numbered small (originals maps them back): the columns stay few
        labels, level_offsets, originals = prepare_labels(view_labels(get_masks, int(v), cams[v], n_levels), cams[v])
        n_levels = labels.shape[0]
        t0 = time.perf_counter()
        c = contributions_prepared(g, cams[v], labels, level_offsets, settings, backend, zero_from=1, sort_columns=False)
        t1 = time.perf_counter()
        keys, areas = mask_areas(labels, level_offsets)
        object_keys = keys if originals is None else _original_keys(keys, originals)
        area_keys.append(object_keys)
        area_values.append(areas)
        area_views.append(np.full(keys.size, v, np.int64))
        seen = np.flatnonzero(c.visible).astype(np.int32)
        acc.add(c, keys, object_keys, seen)
        view_totals.add(c, seen)
        t_contrib += t1 - t0
        t_group += time.perf_counter() - t1
        if progress is not None:
            progress(i + 1, len(used))
    t0 = time.perf_counter()
    groups = _finish(g, cams, acc, view_totals, area_keys, area_values, area_views, tau_h, tau_alpha, neutral, used)
    t_group += time.perf_counter() - t0
    if timings is not None:
        timings["contributions"] = timings.get("contributions", 0.0) + t_contrib
        timings["grouping"] = timings.get("grouping", 0.0) + t_group
    return groups


def _finish(g, cams, acc, view_totals, area_keys, area_values, area_views, tau_h, tau_alpha, neutral, used):
    """From the streamed sums to the groups: S_o and valid-centre counts, F_o, C_o, G_o."""
    n, n_views = len(g), len(cams)
    keys = np.concatenate(area_keys) if area_keys else np.zeros(0, np.int64)
    object_keys = np.unique(keys)
    n_obj = object_keys.size
    area_obj = np.searchsorted(object_keys, keys)
    view_of = np.concatenate(area_views) if area_views else np.zeros(0, np.int64)
    areas = sp.csr_matrix(
        (np.concatenate(area_values) if area_values else np.zeros(0, np.int64), (area_obj, view_of)),
        shape=(n_obj, n_views),
    )
    # Candidates (g, o) with W1 > 0 or a centre inside o's mask: the slots themselves, decided
    # in place (no per-slot array is made).
    accumulator_bytes = acc.nbytes()
    acc.tighten()
    objects = acc.sorted_objects(object_keys)
    w1 = acc.w1 if acc.w1 is not None else np.zeros(0)
    flags = acc.inside if acc.inside is not None else np.zeros(0, np.uint16)  # decisions, once decided
    scores = w1.view(np.float32)  # a foreground pair's margin and entropy, once decided (_decide)
    present = np.zeros((n_views, n_obj), bool)
    present[view_of, area_obj] = True
    if len(used):
        present_by_object = np.ascontiguousarray(present[np.asarray(used, np.int64)].T, dtype=np.float32)
        # opacities and tau_alpha compared in float32, as neutral_mask compares the float32 opacities
        _decide_over_views(*view_totals.typed_lists(), present_by_object, acc.block_start, acc.n_used, objects, w1,
                           flags, scores, g.opacities.astype(np.float32), float(tau_h),
                           np.float32(tau_alpha), NEUTRAL_CODES[neutral], SUM_BLOCK)  # fmt: skip
    seen, view_totals_bytes = view_totals.seen(n), view_totals.nbytes()
    view_totals.release()  # not needed any more: its memory goes before the members are built
    # G_o per object in two passes over the Gaussians (count, then write), so that the members
    # come out as CSR rows sorted by Gaussian without a sort.
    n_chunks = max(1, min(4 * numba.get_num_threads(), n // 1024 + 1))
    counts = np.zeros((4, n_chunks, n_obj), np.int64)
    _count_decisions(acc.block_start, acc.n_used, objects, flags, counts)
    members, foreground, neutral_removed, candidates = counts.sum(axis=1)
    indptr = np.zeros(n_obj + 1, np.int64)
    np.cumsum(members, out=indptr[1:])
    cursor = indptr[:-1] + np.cumsum(counts[0], axis=0) - counts[0]  # (n_chunks, O): first slot of each chunk
    indices = np.empty(indptr[-1], np.int32)
    margin, entropy = np.empty(indptr[-1], np.float32), np.empty(indptr[-1], np.float32)
    _fill_members(acc.block_start, acc.n_used, objects, flags, scores, cursor, indices, margin, entropy)
    kept = sp.csr_matrix((np.ones(indices.size, bool), indices, indptr), shape=(n_obj, n))
    diagnostics = dict(
        foreground=foreground,
        neutral_removed=neutral_removed,
        candidates=candidates,
        member_margin=margin,
        member_entropy=entropy,
        tau_h=float(tau_h), tau_alpha=float(tau_alpha), neutral=neutral,
        views_used=np.asarray(used, np.int64),
        seen=seen,
        view_totals_bytes=view_totals_bytes,
        accumulator_bytes=accumulator_bytes,
    )  # fmt: skip
    return ObjectGroups(
        members=kept,
        levels=(object_keys >> LABEL_BITS).astype(np.int32),
        labels=(object_keys & ((1 << LABEL_BITS) - 1)).astype(np.int32),
        view_areas=areas,
        view_names=tuple(c.name for c in cams),
        n_gaussians=n,
        diagnostics=diagnostics,
    )
