"""The per-Gaussian slot pool that streams the views' weights into per-object sums.

ExtrinSplat (CVPR 2026), Sec. 3.3: for every pair of a Gaussian g and an object o (level l,
label k) the pool accumulates, view by view, W1_o(g) of Eq. (3) (the forward weight
w = T * alpha of Eq. (2) that g gives to the pixels labelled k) and the count of views whose
label image has g's projected centre inside o's mask (the V_f of Eq. (4)). _ViewTotals keeps,
per view, the total weight of its visible Gaussians and whether their centre fell inside the
image, from which the decision pass (decide.py) sums S_o = W1 + W0 and the V of Eq. (4).

Per Gaussian g, a block of slots in one flat pool, block_start[g] : block_start[g] + capacity[g],
the first n_used[g] holding the objects g touched so far with their W1 and centre-inside counts.
Objects are int32 ids numbered in order of first appearance (_Accumulator.object_ids; the final
pass maps them to the sorted object keys), W1 is float64 and the count 16 bits: 14 bytes a slot.
A Gaussian that runs out (a large splat over many labels, seen from many views) is moved to a
block twice as large at the end of the pool; when the pool is full it is compacted in place and
enlarged to 1.5 x its blocks. Blocks stay contiguous, so a search reads a cache line or two. A
view is added in three passes: add what fits (parallel), give the Gaussians that ran out their
new blocks (prefix sums, then a parallel copy), add the rest (parallel, those Gaussians only).
"""

from __future__ import annotations

import ctypes
import functools
import sys

import numba
import numpy as np

from extrinsplat.grouping.groups import LABEL_BITS
from extrinsplat.raster.intrinsics import prefetch

SLOTS_PER_LEVEL = 4  # initial slots per Gaussian and level: the objects it touches (see _Accumulator)
# The pool's arrays are views of arrays this many times its first blocks, allocated untouched
# (the system gives pages as they are first written), so it grows without a copy until then.
POOL_RESERVE = 8 if sys.platform != "win32" else 2  # Windows commits what is allocated
COMPACT_CHUNKS = 64  # chunks of the pool's compaction, copied in parallel waves
ADD_AHEAD = 8  # rows ahead whose pool block _add_view and _move_blocks prefetch (raster/intrinsics.py)


@numba.njit(inline="always")
def _prefetch_block(keys, w1, inside, a):
    """Ask for the first cache lines of the block starting at slot a (w1's 8-byte slots: two)."""
    prefetch(keys, a)
    prefetch(w1, a)
    prefetch(w1, a + 8)
    prefetch(inside, a)


@numba.njit(inline="always")
def _slot_of(keys, w1, inside, a, used, capacity, key):
    """Find or claim the slot of `key` in the block starting at a.

    Returns (slot, used): where `key` sits among the `used` slots of the block, claiming the next
    free slot for a new key (used + 1); slot -1 when the block has no room left.
    """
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
def _add_view(
    rows,
    old_used,
    indptr,
    indices,
    data,
    col_object,
    level_offsets,
    centres,
    keys,
    w1,
    inside,
    block_start,
    capacity,
    n_used,
    overflow,
):
    """Add the view's entries of `rows` into their blocks: W1 of Eq. (3) and the centre-inside counts.

    Each Gaussian's weights w = T * alpha (ExtrinSplat (CVPR 2026), Sec. 3.3, Eq. (2)) go to the
    W1 of the object of their pixel's label, then its centre label at each level counts one view
    with the centre inside that object's mask (V_f of Eq. (4)). First pass (old_used empty):
    count in overflow[g] the entries that find no room. Second pass, after the move: only the
    entries that overflowed before, i.e. whose key is not among g's first old_used[g] keys.
    """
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
    """Slide every block down to close the gaps; returns the new end.

    The blocks move in increasing order of block start (`order`), so that a block only ever moves
    over space already vacated. The readable form of _compact_in_place (the tests compare the two).
    """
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
    """_compact_in_place_serial in parallel waves of chunks of `order`; returns the new end.

    A block moves down only, so its copy can only overwrite the sources of blocks before it:
    consecutive chunks k..b can be copied at the same time when chunk b's destinations end at or
    below the first source of chunk k (each chunk in order, as the serial loop).
    """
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
    """W1 and centre-inside counts per (Gaussian, object), streamed over views (see the module docstring)."""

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
        """Make the pool the first `size` slots of the reserved arrays.

        The reserved arrays are enlarged first (realloc: a copy) when they are shorter.
        """
        if size > self.reserved[0].size:
            self.keys = self.w1 = self.inside = None  # no view of the reserved arrays may outlive them
            for a in self.reserved:
                a.resize(size, refcheck=False)  # only the pool's arrays, dropped above, viewed them
        self.keys, self.w1, self.inside = (a[:size] for a in self.reserved)

    def _make_room(self, extra: int) -> None:
        """Close the gaps in the pool in place, then enlarge it to 1.5 x its blocks plus `extra` slots.

        Within the reserved arrays the enlargement needs no copy.
        """
        self.order, self.moves = self._block_order(), []  # compaction keeps the order of the blocks
        self.end = _compact_in_place(
            self.order, self.keys, self.w1, self.inside, self.block_start, self.capacity, self.n_used, COMPACT_CHUNKS
        )
        self._use((self.end + extra) * 3 // 2)

    def _block_order(self) -> np.ndarray:
        """(n,) int64: the Gaussians in increasing order of block start.

        Moved blocks go to the end of the pool, in the order of the moves, so this is the order of
        the last compaction without the Gaussians moved since, then those in the order of their
        last move: no sort of the block starts is needed.
        """
        if not self.moves:
            return self.order
        rows = np.concatenate([r for r, _ in self.moves])
        starts = np.concatenate([s for _, s in self.moves])
        moved = np.zeros(self.n, bool)
        moved[rows] = True
        last_move = self.block_start[rows] == starts  # a Gaussian moved twice counts at its last move
        return np.concatenate([self.order[~moved[self.order]], rows[last_move].astype(np.int64)])

    def column_objects(self, c, keys: np.ndarray, object_keys: np.ndarray) -> np.ndarray:
        """(n_columns,) int32: the pool's object id of each column of this view's contributions.

        Label 0 and labels absent from the view get -1; new objects are numbered as they first
        appear. keys: the (level, label) keys of the view's masks as c numbers its columns
        (mask_areas); object_keys: the objects they are (the same unless compacted).
        """
        col_object = np.full(int(c.level_offsets[-1]), -1, np.int32)
        ids = np.array([self.object_ids.setdefault(int(k), len(self.object_ids)) for k in object_keys], np.int32)
        if keys.size:
            col_object[c.level_offsets[keys >> LABEL_BITS] + (keys & ((1 << LABEL_BITS) - 1))] = ids
        return col_object

    def add(self, c, keys: np.ndarray, object_keys: np.ndarray, seen: np.ndarray) -> None:
        """Add one view's contributions c.

        keys, object_keys: as in column_objects; seen: the view's visible Gaussians, ascending
        (the others have no weight and no centre label).
        """
        if self.keys is None:
            self._start(c.n_levels)
        w = c.weights
        view = (
            w.indptr,
            w.indices,
            w.data,
            self.column_objects(c, keys, object_keys),
            c.level_offsets,
            c.centre_labels,
        )
        _add_view(seen, np.zeros(0, np.int32), *view, *self._state())
        rows = seen[self.overflow[seen] > 0]  # the first pass set overflow for every row of seen
        if rows.size:
            old_used = self.n_used[rows].copy()
            new_capacity = np.maximum(2 * self.capacity[rows], self.n_used[rows] + self.overflow[rows]).astype(np.int32)
            needed = int(new_capacity.sum(dtype=np.int64))
            if self.end + needed > self.keys.size:
                self._make_room(needed)
            new_start = self.end + np.concatenate([[0], np.cumsum(new_capacity[:-1], dtype=np.int64)])
            _move_blocks(rows, new_start, new_capacity, *self._state()[:-1])  # the state but overflow
            self.moves.append((rows, new_start))
            self.end += needed
            _add_view(rows, old_used, *view, *self._state())

    def tighten(self) -> None:
        """Close every gap (each block shrinks to its used slots) and give back the rest of the pool.

        The final passes then read the used slots alone, in one run.
        """
        if self.keys is None:
            return
        self.capacity[:] = self.n_used
        self._make_room(0)
        self.keys = self.w1 = self.inside = None
        for a in self.reserved:
            a.resize(self.end, refcheck=False)  # shrinks in place: the tail's pages go back
        (self.keys, self.w1, self.inside), self.reserved = self.reserved, ()

    def sorted_objects(self, object_keys: np.ndarray) -> np.ndarray:
        """Replace the pool's object ids, in place, by their index in the sorted object_keys.

        Returns that (int32) array, which was the pool's keys.
        """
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
        self.add_arrays(ids, *self.of_view(c, ids))

    @staticmethod
    def of_view(c, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """What add keeps of view c for the Gaussians `ids`: their totals (float32) and centre-in flags."""
        return c.total[ids].astype(np.float32), c.centre_labels[0, ids] >= 0  # float32: a third less memory

    def add_arrays(self, ids: np.ndarray, totals: np.ndarray, centre_in: np.ndarray) -> None:
        """Keep one view's entries as of_view made them (the distributed twin ships them so)."""
        self.ids.append(ids)
        self.totals.append(totals)
        self.centre_in.append(centre_in)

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


@functools.cache
def _glibc():
    """glibc, through ctypes, or None where the process does not run on it (its malloc calls)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL("libc.so.6")
        return libc if hasattr(libc, "malloc_trim") and hasattr(libc, "mallopt") else None
    except OSError:  # not glibc
        return None


def _trim_heap() -> None:
    """Give freed heap memory back to the system (glibc's malloc_trim; nothing elsewhere).

    Arrays of a few MB, such as the per-view totals, come from the heap once glibc has raised its
    mmap threshold, and freeing them leaves the pages resident: handing them back lowers the peak
    memory of the passes that follow.
    """
    libc = _glibc()
    if libc is not None:
        libc.malloc_trim(0)
