"""Object grouping over a Dask cluster: group_objects' twin, with the same groups bit for bit.

ExtrinSplat (CVPR 2026), Sec. 3.3, computed as group.py computes it, the views spread over the
workers of a `distributed.Client` (the pattern of stumpy's ``stumped(client, ...)`` beside
``stump``: one signature, the scene scattered once, one task per chunk of work, results merged):

1. map: the Gaussians (without their higher SH bands, which the CPU contributions do not read)
   and cameras go to every worker once, in one ``scatter(broadcast=True)``; the used views are
   cut into consecutive chunks of about equal cost (more chunks than worker threads, so that a
   slow worker or a lost one delays little), one task each. A task reads its views' label
   images itself (a `LabelSource` holds paths, a callable is called on the worker), computes
   each view's contributions w = T * alpha (Eq. (2)) and cuts them by Gaussian range into
   `shards` parts, one `_ViewPart` per view and range, in the very form the slot pool reads a
   view: the range's CSR rows of weights and centre labels, its visible Gaussians, their totals
   and centre-inside flags, the view's objects with their mask areas. With one range these are
   the contributions' own arrays (nothing copied, nothing rebuilt); on a cluster of several
   workers, where parts travel, a part keeps the visible rows alone, its column indices and
   centre labels in the narrowest integer type that holds them.
2. reduce: one task per Gaussian range, placed preferably on its own worker, receives that
   range's parts of every chunk, lists the objects of all views from the parts' small tables
   (as group_objects does after its last view) and streams the parts, in view order, into
   the slot pool (accumulate.py) and the decisions (decide.py) of group_objects; the client
   joins the ranges' members, object by object, in Gaussian order. With one range the map's
   result is the part itself; with several, a trivial task per (chunk, range) picks it out.

Why ranges of Gaussians and not a tree of partial sums: floating-point sums depend on their
order, so W1 summed per chunk and the chunks' sums then added would differ from group_objects'
view-by-view sum in the last bits, and a pair at W1 ~ W0 could change sides. Every sum of the
grouping (W1 of Eq. (3), S_o = W1 + W0, the centre counts of Eq. (4)) is a sum over views of one
Gaussian's own entries, so a range of Gaussians is grouped from its own entries alone: each
reduce task adds exactly the numbers group_objects adds, in the same order (views in view
order, a row's entries in the row's order), with the same compiled code, and so gets the same
bits, whatever the chunks, the shards, the workers or the order in which tasks finish. Each
reduce task holds 1/shards of the parts; no node holds them all.

A worker spawned by distributed's nanny has ``MALLOC_TRIM_THRESHOLD_`` in its environment, which
makes glibc map and fault in every large array afresh: the tasks restore glibc's thresholds in
such a worker (`_untune_malloc`); the clusters of build.cluster are spawned without it.
"""

from __future__ import annotations

import functools
import os
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from extrinsplat.grouping.accumulate import _Accumulator, _glibc, _trim_heap, _ViewTotals
from extrinsplat.grouping.group import (
    _assemble_groups,
    _check_thresholds,
    _decide_members,
    _object_table,
    _view_contributions,
)
from extrinsplat.grouping.groups import ObjectGroups
from extrinsplat.io.cameras import Camera
from extrinsplat.io.gaussians import Gaussians
from extrinsplat.io.labels import LabelSource, load_label_folders
from extrinsplat.io.views import mask_getter, resolve_views
from extrinsplat.raster import INRIA, RasterSettings

__all__ = ["gaussian_ranges", "group_objects_dask", "view_chunks"]

CHUNKS_PER_THREAD = 4  # default chunks per worker thread: a lost or slow chunk costs little
# Calls started again when a worker dies holding the last replica of the scattered scene (the
# scheduler's active memory manager drops broadcast replicas that no task waits for, and data
# scattered by the client cannot be recomputed)
SHARED_DATA_RETRIES = 3
# the glibc malloc tunables of the environment (read at process start) that turn off its dynamic
# mmap threshold; distributed's nanny sets the first in every worker it spawns
MALLOC_TUNABLES = ("MALLOC_TRIM_THRESHOLD_", "MALLOC_MMAP_THRESHOLD_", "MALLOC_TOP_PAD_", "MALLOC_MMAP_MAX_")
# glibc's mallopt parameters, and the cap of its dynamic mmap threshold on 64-bit systems
# (DEFAULT_MMAP_THRESHOLD_MAX = 4 MiB * sizeof(long)); its trim threshold follows at twice that
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD, MMAP_THRESHOLD_MAX = -1, -3, 32 << 20


def group_objects_dask(
    client,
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
    chunks: int | None = None,
    shards: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    timings: dict | None = None,
) -> ObjectGroups:
    """`group_objects` on a Dask cluster: the same groups, members and diagnostics, bit for bit.

    ExtrinSplat (CVPR 2026), Sec. 3.3, as `group_objects` computes it; the views' contributions
    run on the workers and the sums per Gaussian range (see the module docstring for why that
    keeps every bit). The scene and cameras are sent to every worker once.

    Parameters
    ----------
    client : distributed.Client
        The cluster's client (``distributed.Client("tcp://host:8786")`` or a
        ``LocalCluster``'s). Tasks lost with a worker are rerun elsewhere by the scheduler.
    g : Gaussians
        The scene's N Gaussians.
    cams : sequence of Camera, (V,)
        The cameras.
    masks : LabelSource, str, PathLike, sequence of them, array, sequence or callable
        As for `group_objects`, plus label folders: a `LabelSource` (`load_label_folders`) or
        the folders themselves (read by `load_label_folders` here, headers only). A
        `LabelSource` or a callable ``f(view_index, camera)`` is sent once and called on the
        workers, which read the label images themselves: the way for real scenes. Arrays and
        sequences are sliced here and each chunk's images travel with its task.
    tau_h, tau_alpha : float, default 0.9, 0.1
        Thresholds of the neutral points, in [0, 1] (bits, opacity).
    neutral : {"both", "entropy", "opacity", "off"}, default "both"
        Which tests make a neutral point (see `neutral_mask`).
    views : None, int or sequence of int, optional
        The views used: None (all), a stride, or view indices.
    settings : RasterSettings, default INRIA
        Rasterization settings of the contributions.
    backend : {"cpu", "cuda", "auto"}, default "cpu"
        Where each worker computes the contributions.
    chunks : int, optional
        Map tasks (consecutive runs of views of about equal cost, `view_chunks`); default 4 per
        worker thread, at most one per view.
    shards : int, optional
        Reduce tasks (consecutive ranges of Gaussians, `gaussian_ranges`); default one per
        worker. Each holds about 1/shards of all views' sparse contributions.
    progress : callable, optional
        Called as ``progress(views_done, views_total)`` as map tasks finish (from 0 again when
        the call starts again, see Raises).
    timings : dict, optional
        Seconds added under "contributions" (summed over the workers' tasks), "grouping" (mask
        areas, reduce tasks and the final join, summed) and "wall" (this call).

    Returns
    -------
    ObjectGroups
        Equal to ``group_objects(g, cams, masks, ...)`` with the same arguments: members,
        levels, labels, mask areas, members' margins and entropies and the counts; the two
        memory diagnostics (``accumulator_bytes``, ``view_totals_bytes``) are summed over the
        shards.

    Raises
    ------
    ValueError
        As `group_objects` (raised on a worker and re-raised here), or `chunks` / `shards` < 1.
    TypeError
        As `group_objects`.

    Notes
    -----
    Tasks lost with a worker are rerun by the scheduler. The scattered scene cannot be
    recomputed, and the scheduler's active memory manager drops its replicas that no task
    waits for; if a worker dies with the last one, the call starts again, scatter included (at
    most `SHARED_DATA_RETRIES` times), and gives the same result.
    """
    from concurrent.futures import CancelledError

    from distributed import as_completed

    started = time.perf_counter()
    _check_thresholds(neutral, tau_h, tau_alpha)
    cams = list(cams)
    used = resolve_views(views, len(cams))
    source = _mask_source(masks, cams)
    n = len(g)
    threads = client.nthreads()
    workers = sorted(threads)
    n_chunks = CHUNKS_PER_THREAD * max(1, sum(threads.values())) if chunks is None else _positive("chunks", chunks)
    n_shards = max(1, len(threads)) if shards is None else _positive("shards", shards)
    costs = np.array([cams[v].width * cams[v].height for v in used], np.float64) + n  # pixels + projections
    view_runs = view_chunks(costs, n_chunks)
    ranges = gaussian_ranges(n, n_shards)
    n_shards = len(ranges) - 1

    def map_reduce() -> list[dict]:
        """Scatter, submit the map and reduce tasks, follow the maps, gather the reduces' dicts."""
        token = uuid.uuid4().hex[:10]
        compact = len(workers) > 1  # parts travel between worker processes: narrow their integers
        # one scatter (one round trip) for everything the tasks share; the CPU contributions read no
        # colours, so the scene travels without its higher SH bands (a quarter of its bytes at degree 3)
        payload = [_weights_only(g) if backend == "cpu" else g, cams] + ([] if source is None else [source])
        sent = client.scatter(payload, broadcast=True, hash=False)
        scene, cameras = sent[0], sent[1]
        shared = sent[2] if source is not None else None
        futures, maps = [], []
        try:
            parts = []  # per chunk: its map future and its parts' futures, one per range
            for k, run in enumerate(view_runs):
                chunk_views = used[run]
                chunk_masks = shared if source is not None else _Shipped({int(v): masks[v] for v in chunk_views})
                maps.append(
                    client.submit(
                        _map_task,
                        scene,
                        cameras,
                        chunk_masks,
                        chunk_views,
                        ranges,
                        settings,
                        backend,
                        compact,
                        key=f"group-map-{token}-{k}",
                    )
                )
                if n_shards == 1:  # the map's result is the one part: no task to pick it out
                    parts.append([maps[-1]])
                else:
                    parts.append(
                        [client.submit(_part, maps[-1], s, key=f"group-part-{token}-{k}-{s}") for s in range(n_shards)]
                    )
                    futures += parts[-1]
            # reduce s preferably on worker s (a hint, not a rule: a lost worker's share goes
            # elsewhere), so that the ranges spread over the workers whatever the scheduler's estimates
            reduced = [
                client.submit(
                    _reduce_task,
                    scene,
                    int(ranges[s]),
                    int(ranges[s + 1]),
                    used,
                    len(cams),
                    tau_h,
                    tau_alpha,
                    neutral,
                    s == 0,
                    *[chunk_parts[s] for chunk_parts in parts],
                    key=f"group-reduce-{token}-{s}",
                    workers=[workers[s % len(workers)]] if workers else None,
                    allow_other_workers=True,
                )
                for s in range(n_shards)
            ]
            futures += reduced
            done, future = 0, None
            sizes = {f.key: len(run) for f, run in zip(maps, view_runs, strict=True)}
            for future in as_completed(maps):
                if future.status == "error":
                    future.result()  # a task's error (bad masks, ...) is raised here
                done += sizes[future.key]
                if progress is not None:
                    progress(done, len(used))
            results = client.gather(reduced)
        except BaseException as error:  # an error or a Ctrl-C: stop what still runs
            lost = isinstance(error, CancelledError) and any(f.status != "finished" for f in sent)
            client.cancel(futures + maps + sent)
            if lost:
                raise _SharedDataLost from error
            raise
        return results  # the futures go with this frame: the cluster drops their data, no round trip

    for attempt in range(1 + SHARED_DATA_RETRIES):
        try:
            results = map_reduce()
            break
        except _SharedDataLost:  # a worker died with the last replica of the scattered scene
            if attempt == SHARED_DATA_RETRIES:
                raise
    t0 = time.perf_counter()
    table = results[0]["table"]
    decided = _join(results, ranges, table["object_keys"].size)
    groups = _assemble_groups(decided, table["object_keys"], table["areas"], cams, n, tau_h, tau_alpha, neutral, used)
    if timings is not None:
        t_contrib, t_areas = table["seconds"]
        grouping = t_areas + sum(r["seconds"] for r in results) + time.perf_counter() - t0
        timings["contributions"] = timings.get("contributions", 0.0) + t_contrib
        timings["grouping"] = timings.get("grouping", 0.0) + grouping
        timings["wall"] = timings.get("wall", 0.0) + time.perf_counter() - started
    return groups


def view_chunks(costs: np.ndarray, n_chunks: int) -> list[np.ndarray]:
    """Cut a run of views into at most `n_chunks` consecutive runs of about equal cost.

    Parameters
    ----------
    costs : numpy.ndarray, (V,), float
        An estimate of each view's cost (group_objects_dask: its pixels plus the Gaussians).
    n_chunks : int
        The number of runs wanted, >= 1.

    Returns
    -------
    list of numpy.ndarray, int64
        Positions 0..V-1, each run ascending and the runs in order; none is empty, and there are
        min(n_chunks, V) of them.
    """
    costs = np.asarray(costs, np.float64)
    n_views = costs.size
    k = max(1, min(int(n_chunks), n_views))
    if n_views == 0:
        return []
    before = np.concatenate([[0.0], np.cumsum(costs)])  # cost of the views before each position
    targets = before[-1] * np.arange(1, k) / k
    # each cut at the position whose cost before it is nearest its share of the total
    cuts = np.clip(np.searchsorted(before, targets), 1, n_views)
    cuts -= (targets - before[cuts - 1]) < (before[cuts] - targets)
    previous = 0
    for j in range(k - 1):  # every run one view at least, leaving one for each run after it
        cuts[j] = previous = min(max(int(cuts[j]), previous + 1), n_views - (k - 1 - j))
    edges = np.concatenate([[0], cuts, [n_views]]).astype(np.int64)
    return [np.arange(edges[j], edges[j + 1]) for j in range(k)]


def gaussian_ranges(n: int, n_shards: int) -> np.ndarray:
    """Boundaries of `n_shards` consecutive ranges of about equal size over n Gaussians.

    Parameters
    ----------
    n : int
        The number of Gaussians N.
    n_shards : int
        The number of ranges wanted, >= 1.

    Returns
    -------
    numpy.ndarray, (S + 1,), int64
        0 = b[0] < b[1] < ... < b[S] = n with S = min(n_shards, max(n, 1)); range s is
        b[s]:b[s + 1] (for n = 0 a single empty range).
    """
    k = max(1, min(int(n_shards), max(int(n), 1)))
    return (np.arange(k + 1, dtype=np.int64) * int(n)) // k


class _SharedDataLost(Exception):
    """The scattered scene, cameras or label source were lost with a worker: the call starts again."""


@dataclass
class _Shipped:
    """Label images of one chunk's views, travelling with its task: view index -> labels."""

    images: dict

    def __getitem__(self, v):
        return self.images[v]


@dataclass
class _ViewPart:
    """One view's contributions to one range of n Gaussians a:b, in the form the slot pool reads.

    rows: the range's visible Gaussians, minus a, ascending (int32); indptr (n + 1,), indices,
    data: the CSR rows of weights per (level, label) column of the range's Gaussians (indptr from
    0, in the contributions' own dtype); centres (L, n) int32: their centre labels; totals
    (float32) and centre_in (bool) per row of `rows` (what _ViewTotals keeps); keys, object_keys,
    areas: the view's columns, its objects as the masks number them, their mask areas;
    level_offsets: its columns' level offsets. With one range every array is the contributions'
    own (no copy). A compact part, made to travel to another worker, keeps the visible rows
    alone: indptr empty (its dtype alone), counts (the rows' entry counts) and centres (L, rows) in the narrowest
    integer types that hold them (`_narrow`), and indices narrowed too; `contributions` rebuilds
    the pool's form.
    """

    n: int
    rows: np.ndarray
    indptr: np.ndarray
    counts: np.ndarray | None
    indices: np.ndarray
    data: np.ndarray
    centres: np.ndarray
    totals: np.ndarray
    centre_in: np.ndarray
    keys: np.ndarray
    object_keys: np.ndarray
    areas: np.ndarray
    level_offsets: np.ndarray

    def contributions(self) -> _RangeContributions:
        """The part as the pool reads a view's Contributions, over the range's n Gaussians."""
        indptr, centres = self.indptr, self.centres
        if self.counts is not None:  # compact: the visible rows' counts and centre labels, spread out again
            indptr = np.zeros(self.n + 1, self.indptr.dtype)
            indptr[self.rows.astype(np.int64) + 1] = self.counts
            np.cumsum(indptr, out=indptr)
            centres = np.full((self.centres.shape[0], self.n), -1, np.int32)
            centres[:, self.rows] = self.centres
        weights = _Csr(indptr, _widen(self.indices), self.data)
        return _RangeContributions(weights, self.level_offsets, _widen(centres))


@dataclass
class _ChunkPart:
    """One chunk's contributions to one range of Gaussians: its views' parts, in view order.

    n_levels and seconds (contributions, mask areas) are the chunk's.
    """

    views: np.ndarray
    n_levels: int | None
    seconds: tuple
    parts: list


@dataclass
class _Csr:
    indptr: np.ndarray
    indices: np.ndarray
    data: np.ndarray


@dataclass
class _RangeContributions:
    """What _Accumulator.add reads of a Contributions, for one range of Gaussians."""

    weights: _Csr
    level_offsets: np.ndarray
    centre_labels: np.ndarray

    @property
    def n_levels(self) -> int:
        return self.level_offsets.shape[0] - 1


def _narrow(values: np.ndarray, low: int, high: int) -> np.ndarray:
    """`values` (all in [low, high]) in the narrowest of int8/uint8/int16/uint16 that holds them, else as is."""
    for dtype in (np.uint8, np.int8, np.uint16, np.int16):
        info = np.iinfo(dtype)
        if info.min <= low and high <= info.max:
            return values.astype(dtype)
    return values


def _widen(values: np.ndarray) -> np.ndarray:
    """A narrowed array back in int32, the type the pool's kernels are compiled for."""
    return values if values.dtype == np.int32 else values.astype(np.int32)


def _positive(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a whole number >= 1, got {value!r}")
    return int(value)


def _mask_source(masks, cams: list[Camera]):
    """What the workers read the masks from: a LabelSource or callable, or None (ship per chunk).

    Label folders are matched to the cameras here (file headers only); other forms are checked
    as group_objects checks them.
    """
    if isinstance(masks, (str, bytes, os.PathLike)) or (
        isinstance(masks, (list, tuple)) and masks and all(isinstance(m, (str, os.PathLike)) for m in masks)
    ):
        masks = load_label_folders([Path(m) for m in masks] if isinstance(masks, (list, tuple)) else masks, cams)
    mask_getter(masks, cams)  # the errors of group_objects, here and now
    if isinstance(masks, LabelSource) or (callable(masks) and not hasattr(masks, "__getitem__")):
        return masks
    return None  # an array, a sequence or a mapping of label images


def _weights_only(g: Gaussians) -> Gaussians:
    """The Gaussians with their SH DC term alone: all that the CPU contributions read (colours=False)."""
    if g.sh.shape[1] == 1:
        return g
    return Gaussians(g.means, g.quats, g.scales, g.opacities, g.sh[:, :1])


@functools.cache
def _untune_malloc() -> bool:
    """Give glibc's malloc back its large thresholds in a worker whose environment tuned it; once per process.

    distributed's nanny starts each worker with ``MALLOC_TRIM_THRESHOLD_`` set (its config
    "distributed.nanny.pre-spawn-environ"). Any malloc threshold set from the environment turns
    off glibc's dynamic mmap threshold, which otherwise rises with the first large frees to
    32 MiB (trim threshold 64 MiB): every array above 128 KiB is then mapped afresh and its pages
    faulted in and zeroed at each allocation, some 14 % of the grouping's time. This sets the
    two thresholds to the values the dynamic threshold reaches (mallopt); the reduce tasks hand
    freed memory back with malloc_trim when they end, as the environment's setting asks.

    Returns
    -------
    bool
        True when the environment had tuned malloc and the thresholds were set.
    """
    tunables = os.environ.get("GLIBC_TUNABLES", "")
    tuned = any(name in os.environ for name in MALLOC_TUNABLES) or any(
        f"glibc.malloc.{name}" in tunables for name in ("trim_threshold", "mmap_threshold", "top_pad", "mmap_max")
    )
    libc = _glibc()
    if not tuned or libc is None:
        return False
    return bool(
        libc.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_MAX) and libc.mallopt(M_TRIM_THRESHOLD, 2 * MMAP_THRESHOLD_MAX)
    )


def _map_task(g, cams, masks, chunk_views, ranges, settings, backend, compact=False):
    """Contributions of one chunk of views, cut into one `_ChunkPart` per Gaussian range.

    compact: narrow the column indices and centre labels (`_narrow`), for parts that travel to
    another worker. Returns the `_ChunkPart` itself when there is one range, else the list of
    them (range order).
    """
    _untune_malloc()
    get_masks = masks.__getitem__ if isinstance(masks, _Shipped) else mask_getter(masks, cams)
    n_shards = len(ranges) - 1
    parts: list[list[_ViewPart]] = [[] for _ in range(n_shards)]
    n_levels, t_contrib, t_areas = None, 0.0, 0.0
    for v in chunk_views:
        c, keys, object_keys, areas, (t_c, t_a) = _view_contributions(
            g, cams, get_masks, int(v), n_levels, settings, backend
        )
        n_levels = c.n_levels
        t_contrib, t_areas = t_contrib + t_c, t_areas + t_a
        seen = np.flatnonzero(c.visible).astype(np.int32)
        totals, centre_in = _ViewTotals.of_view(c, seen)
        cut = np.searchsorted(seen, ranges)
        w, n_columns = c.weights, int(c.level_offsets[-1])
        top_label = int(np.diff(c.level_offsets).max(initial=1)) - 1
        for s in range(n_shards):
            a, b, lo, hi = int(ranges[s]), int(ranges[s + 1]), cut[s], cut[s + 1]
            if n_shards == 1:  # the contributions' own arrays: nothing copied
                rows, indptr, indices, data, centres = seen, w.indptr, w.indices, w.data, c.centre_labels
            else:  # the range's rows of the CSR (an invisible row's entries, if any, are never read)
                first, last = w.indptr[a], w.indptr[b]
                rows, indptr = seen[lo:hi] - np.int32(a), w.indptr[a : b + 1] - first
                indices, data = w.indices[first:last], w.data[first:last]
                centres = np.ascontiguousarray(c.centre_labels[:, a:b])
            counts = None
            if compact:
                counts = np.diff(indptr)[rows]
                counts = _narrow(counts, 0, int(counts.max(initial=0)))
                indices, indptr = _narrow(indices, 0, n_columns - 1), indptr[:0]  # empty: its dtype alone
                centres = _narrow(centres[:, rows], -1, top_label)
                if int(counts.sum(dtype=np.int64)) != indices.size:  # entries of invisible rows: left out
                    keep = np.zeros(b - a, bool)
                    keep[rows] = True
                    kept = np.repeat(keep, np.diff(w.indptr[a : b + 1]))
                    indices, data = indices[kept], data[kept]
            parts[s].append(
                _ViewPart(
                    b - a,
                    rows,
                    indptr,
                    counts,
                    indices,
                    data,
                    centres,
                    totals[lo:hi],
                    centre_in[lo:hi],
                    keys,
                    object_keys,
                    areas,
                    c.level_offsets,
                )  # fmt: skip
            )
        del c, w
    views = np.asarray(chunk_views, np.int64)
    out = [_ChunkPart(views, n_levels, (t_contrib, t_areas), view_parts) for view_parts in parts]
    return out[0] if n_shards == 1 else out


def _part(result, s):
    return result[s]


def _object_plan(chunk_parts: list[_ChunkPart], n_views: int) -> dict:
    """The objects of all views (object_table) from the chunks' view parts, in chunk order."""
    area_keys, area_values, area_views = [], [], []
    for part in chunk_parts:
        for v, view_part in zip(part.views, part.parts, strict=True):
            area_keys.append(view_part.object_keys)
            area_values.append(view_part.areas)
            area_views.append(np.full(view_part.object_keys.size, v, np.int64))
    object_keys, areas, present = _object_table(area_keys, area_values, area_views, n_views)
    seconds = (sum(p.seconds[0] for p in chunk_parts), sum(p.seconds[1] for p in chunk_parts))
    return dict(object_keys=object_keys, areas=areas, present=present, seconds=seconds)


def _reduce_task(g, a, b, used, n_views, tau_h, tau_alpha, neutral, with_table, *chunk_parts) -> dict:
    """Group the Gaussians a:b from their parts of every chunk, streamed in view order.

    Every reduce task lists the objects itself from the parts' small tables (the same list in
    each, every chunk's level count checked); the one `with_table` returns it for the client.
    """
    t0 = time.perf_counter()
    tuned = _untune_malloc()
    first = chunk_parts[0].n_levels if chunk_parts else None
    for part in chunk_parts:
        if part.n_levels != first:
            v = int(part.views[0])
            raise ValueError(f"masks of view {v} have {part.n_levels} levels, the first view had {first}")
    plan = _object_plan(list(chunk_parts), n_views)
    acc, view_totals = _Accumulator(b - a, len(used)), _ViewTotals()
    for part in chunk_parts:
        for view_part in part.parts:
            acc.add(view_part.contributions(), view_part.keys, view_part.object_keys, view_part.rows)
            view_totals.add_arrays(view_part.rows, view_part.totals, view_part.centre_in)
    decided = _decide_members(
        g.opacities[a:b], acc, view_totals, plan["object_keys"], plan["present"], used, tau_h, tau_alpha, neutral
    )
    del acc, view_totals, chunk_parts
    if tuned:  # the worker's environment asked for freed memory to go back: it does, once per task
        _trim_heap()
    if with_table:
        decided["table"] = plan
    decided["seconds"] = time.perf_counter() - t0
    return decided


def _join(results: list[dict], ranges: np.ndarray, n_obj: int) -> dict:
    """decide_members' dicts of consecutive Gaussian ranges -> the dict over all Gaussians.

    Each object's members are its members in range 0, then range 1, ...: in Gaussian order, as
    group_objects lists them.
    """
    counts = np.stack([r["members"] for r in results]) if results else np.zeros((0, n_obj), np.int64)
    indptr = np.zeros(n_obj + 1, np.int64)
    np.cumsum(counts.sum(axis=0), out=indptr[1:])
    start = indptr[:-1] + np.cumsum(counts, axis=0) - counts  # (S, O): where range s's members of o go
    indices = np.empty(indptr[-1], np.int32)
    margin, entropy = np.empty(indptr[-1], np.float32), np.empty(indptr[-1], np.float32)
    for s, r in enumerate(results):
        obj = np.repeat(np.arange(n_obj), counts[s])
        at = start[s][obj] + np.arange(obj.size) - r["indptr"][obj]
        indices[at] = r["indices"] + np.int32(ranges[s])
        margin[at], entropy[at] = r["margin"], r["entropy"]
    total = {k: sum(r[k] for r in results) for k in ("foreground", "neutral_removed", "candidates", "members")}
    return dict(
        indptr=indptr,
        indices=indices,
        margin=margin,
        entropy=entropy,
        **total,
        seen=np.concatenate([r["seen"] for r in results]) if results else np.zeros(0, bool),
        view_totals_bytes=sum(r["view_totals_bytes"] for r in results),
        accumulator_bytes=sum(r["accumulator_bytes"] for r in results),
    )
