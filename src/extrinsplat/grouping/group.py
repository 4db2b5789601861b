"""Object grouping: lift every object of every level into its set of Gaussians at once.

ExtrinSplat (CVPR 2026), Sec. 3.3. For an object o = (level l, label k) and the views V_o where
its mask is non-empty, the group is G_o = F_o minus C_o: F_o = {W1 > W0} from the forward
weights w = T * alpha (Eq. (2)) summed over the masks (Eq. (3)), C_o its neutral points, of
entropy H > tau_h (Eq. (4)) and opacity <= tau_alpha (decide.py gives the decisions in full).

One `contributions` pass per view serves all objects and levels. The views are streamed: per
Gaussian a block of slots accumulates W1 and the centre-inside count for each object (level,
label) it touches (accumulate.py); each view keeps only its visible Gaussians' totals and whether
their centre fell inside the image (S_o and the entropy's denominator need them for views where g
did not touch o yet). After the last view one pass over those lists sums S_o for the candidate
pairs only (W1 > 0 or a centre inside the mask) and decides each pair in its own slot. No dense
objects x Gaussians or views x Gaussians array is ever made.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numba
import numpy as np
import scipy.sparse as sp

from extrinsplat.grouping.accumulate import _Accumulator, _ViewTotals
from extrinsplat.grouping.decide import (
    NEUTRAL_CODES,
    NEUTRAL_MODES,
    SUM_BLOCK,
    _count_decisions,
    _decide_over_views,
    _fill_members,
)
from extrinsplat.grouping.groups import LABEL_BITS, ObjectGroups
from extrinsplat.io.cameras import Camera
from extrinsplat.io.gaussians import Gaussians
from extrinsplat.io.views import mask_getter, resolve_views, view_labels
from extrinsplat.raster import DENSE_COLUMNS, INRIA, RasterSettings, contributions_prepared, prepare_labels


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

    ExtrinSplat (CVPR 2026), Sec. 3.3: per object o, the foreground F_o = {W1 > W0} of the
    forward weights w = T * alpha (Eq. (2)) summed over its masks (Eq. (3)), less its neutral
    points C_o = {H > tau_h, opacity <= tau_alpha} (entropy H of Eq. (4)): G_o = F_o minus C_o.
    Every level is grouped independently, so a Gaussian may belong to objects of several levels.
    One rasterization per view serves all objects.

    Parameters
    ----------
    g : Gaussians
        The scene's N Gaussians.
    cams : sequence of Camera, (V,)
        The cameras; view v uses cams[v] and the label images masks[v].
    masks : array, sequence or callable
        Label images: an integer (V, L, H, W) or (V, H, W) array, a sequence of per-view
        (L, H, W) or (H, W) label images, or a callable ``f(view_index, camera) -> labels``. The
        same id k >= 1 means the same object in every view of its level; 0 is no object.
    tau_h : float, default 0.9
        Entropy threshold of the neutral points, in bits, in [0, 1].
    tau_alpha : float, default 0.1
        Opacity threshold of the neutral points, in [0, 1].
    neutral : {"both", "entropy", "opacity", "off"}, default "both"
        Which tests make a neutral point: both (the paper), one of them, or none (see
        `neutral_mask`).
    views : None, int or sequence of int, optional
        The views used: None (all), a whole-number stride s (every s-th view), or view indices.
    settings : RasterSettings, default INRIA
        Rasterization settings of the contributions.
    backend : {"cpu", "cuda", "auto"}, default "cpu"
        Where the contributions are computed (see `extrinsplat.raster.contributions`).
    progress : callable, optional
        Called as ``progress(views_done, views_total)`` after each view.
    timings : dict, optional
        Seconds spent are added to it under "contributions" and "grouping".

    Returns
    -------
    ObjectGroups
        One row per object (level, label) present in the views used, ordered by level, then
        label; members (O, N) bool, mask areas (O, V) int64, and the diagnostics.

    Raises
    ------
    ValueError
        For an unknown `neutral`, thresholds outside [0, 1], bad `views` or masks that do not
        match the cameras.
    TypeError
        For `views` or `masks` of the wrong kind.
    """
    _check_thresholds(neutral, tau_h, tau_alpha)
    cams = list(cams)
    used = resolve_views(views, len(cams))
    get_masks = mask_getter(masks, cams)
    n = len(g)
    acc, view_totals = _Accumulator(n, len(used)), _ViewTotals()
    area_keys, area_values, area_views = [], [], []
    n_levels, t_contrib, t_group = None, 0.0, 0.0
    for i, v in enumerate(used):
        view = _view_contributions(g, cams, get_masks, int(v), n_levels, settings, backend)
        c, keys, object_keys, areas, (seconds, t_areas) = view
        n_levels = c.n_levels
        t1 = time.perf_counter()
        area_keys.append(object_keys)
        area_values.append(areas)
        area_views.append(np.full(keys.size, v, np.int64))
        seen = np.flatnonzero(c.visible).astype(np.int32)
        acc.add(c, keys, object_keys, seen)
        view_totals.add(c, seen)
        t_contrib += seconds
        t_group += t_areas + time.perf_counter() - t1
        if progress is not None:
            progress(i + 1, len(used))
    t0 = time.perf_counter()
    groups = _finish(g, cams, acc, view_totals, area_keys, area_values, area_views, tau_h, tau_alpha, neutral, used)
    t_group += time.perf_counter() - t0
    if timings is not None:
        timings["contributions"] = timings.get("contributions", 0.0) + t_contrib
        timings["grouping"] = timings.get("grouping", 0.0) + t_group
    return groups


def _check_thresholds(neutral: str, tau_h: float, tau_alpha: float) -> None:
    """ValueError unless `neutral` is a mode of NEUTRAL_MODES and both thresholds lie in [0, 1]."""
    if neutral not in NEUTRAL_MODES:
        raise ValueError(f"neutral must be one of {NEUTRAL_MODES}, got {neutral!r}")
    for name, value in (("tau_h", tau_h), ("tau_alpha", tau_alpha)):  # an entropy in bits, an opacity
        if not 0.0 <= float(value) <= 1.0:
            raise ValueError(f"{name} must be in [0, 1], got {value}")


def _view_contributions(g, cams, get_masks, v: int, n_levels, settings, backend):
    """One view's contributions and the objects of its masks, as group_objects streams them.

    Returns (c, keys, object_keys, areas, (t_contributions, t_areas)): the Contributions c
    (columns as prepare_labels numbers them), the keys of its objects in c's columns and as the
    masks number them (mask_areas; the same unless very large ids were compacted), their mask
    areas and the seconds spent in the contributions and in mask_areas.
    """
    # very large ids are numbered small (originals maps them back): the columns stay few
    labels, level_offsets, originals = prepare_labels(view_labels(get_masks, v, cams[v], n_levels), cams[v])
    t0 = time.perf_counter()
    c = contributions_prepared(g, cams[v], labels, level_offsets, settings, backend, zero_from=1, sort_columns=False)
    t1 = time.perf_counter()
    keys, areas = mask_areas(labels, level_offsets)
    object_keys = keys if originals is None else _original_keys(keys, originals)
    return c, keys, object_keys, areas, (t1 - t0, time.perf_counter() - t1)


def _finish(g, cams, acc, view_totals, area_keys, area_values, area_views, tau_h, tau_alpha, neutral, used):
    """From the streamed sums to the groups: S_o and valid-centre counts, F_o, C_o, G_o."""
    object_keys, areas, present = _object_table(area_keys, area_values, area_views, len(cams))
    decided = _decide_members(g.opacities, acc, view_totals, object_keys, present, used, tau_h, tau_alpha, neutral)
    return _assemble_groups(decided, object_keys, areas, cams, len(g), tau_h, tau_alpha, neutral, used)


def _object_table(area_keys, area_values, area_views, n_views: int):
    """The objects of all views used: their sorted keys, mask areas and presence per view.

    area_keys, area_values, area_views: per used view, its objects' keys, mask areas and its view
    index (lists of arrays, as group_objects collects them). Returns (object_keys (O,) int64
    sorted, areas (O, n_views) int64 CSR, present (n_views, O) bool).
    """
    keys = np.concatenate(area_keys) if area_keys else np.zeros(0, np.int64)
    object_keys = np.unique(keys)
    n_obj = object_keys.size
    area_obj = np.searchsorted(object_keys, keys)
    view_of = np.concatenate(area_views) if area_views else np.zeros(0, np.int64)
    areas = sp.csr_matrix(
        (np.concatenate(area_values) if area_values else np.zeros(0, np.int64), (area_obj, view_of)),
        shape=(n_obj, n_views),
    )
    present = np.zeros((n_views, n_obj), bool)
    present[view_of, area_obj] = True
    return object_keys, areas, present


def _decide_members(opacities, acc, view_totals, object_keys, present, used, tau_h, tau_alpha, neutral) -> dict:
    """Decide every candidate pair of the accumulator's Gaussians and list the members per object.

    Each Gaussian is decided from its own slots and view totals alone, so the accumulator may
    hold any consecutive range of the scene's Gaussians (opacities: theirs, (n,)): the
    distributed twin decides one range per task. Returns a dict of the members as CSR parts
    over the accumulator's Gaussians (indptr (O + 1,), indices, margin, entropy), the counts per
    object (members, foreground, neutral_removed, candidates), seen (n,) bool and the two
    memory figures. Consumes acc and view_totals.
    """
    n, n_obj = acc.n, object_keys.size
    # Candidates (g, o) with W1 > 0 or a centre inside o's mask: the slots themselves, decided
    # in place (no per-slot array is made).
    accumulator_bytes = acc.nbytes()
    acc.tighten()
    objects = acc.sorted_objects(object_keys)
    w1 = acc.w1 if acc.w1 is not None else np.zeros(0)
    flags = acc.inside if acc.inside is not None else np.zeros(0, np.uint16)  # decisions, once decided
    scores = w1.view(np.float32)  # a foreground pair's margin and entropy, once decided (_decide)
    if len(used):
        present_by_object = np.ascontiguousarray(present[np.asarray(used, np.int64)].T, dtype=np.float32)
        # opacities and tau_alpha compared in float32, as neutral_mask compares the float32 opacities
        opacities, thresholds = opacities.astype(np.float32), (float(tau_h), np.float32(tau_alpha))
        slots = (acc.block_start, acc.n_used, objects, w1, flags, scores)
        _decide_over_views(
            *view_totals.typed_lists(),
            present_by_object,
            *slots,
            opacities,
            *thresholds,
            NEUTRAL_CODES[neutral],
            SUM_BLOCK,
        )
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
    return dict(
        indptr=indptr,
        indices=indices,
        margin=margin,
        entropy=entropy,
        members=members,
        foreground=foreground,
        neutral_removed=neutral_removed,
        candidates=candidates,
        seen=seen,
        view_totals_bytes=view_totals_bytes,
        accumulator_bytes=accumulator_bytes,
    )


def _assemble_groups(decided, object_keys, areas, cams, n: int, tau_h, tau_alpha, neutral, used) -> ObjectGroups:
    """ObjectGroups from _decide_members' dict over all n Gaussians and _object_table's objects."""
    indptr = decided["indptr"]
    kept = sp.csr_matrix((np.ones(indptr[-1], bool), decided["indices"], indptr), shape=(object_keys.size, n))
    diagnostics = dict(
        foreground=decided["foreground"],
        neutral_removed=decided["neutral_removed"],
        candidates=decided["candidates"],
        member_margin=decided["margin"],
        member_entropy=decided["entropy"],
        tau_h=float(tau_h),
        tau_alpha=float(tau_alpha),
        neutral=neutral,
        views_used=np.asarray(used, np.int64),
        seen=decided["seen"],
        view_totals_bytes=decided["view_totals_bytes"],
        accumulator_bytes=decided["accumulator_bytes"],
    )
    return ObjectGroups(
        members=kept,
        levels=(object_keys >> LABEL_BITS).astype(np.int32),
        labels=(object_keys & ((1 << LABEL_BITS) - 1)).astype(np.int32),
        view_areas=areas,
        view_names=tuple(c.name for c in cams),
        n_gaussians=n,
        diagnostics=diagnostics,
    )


def mask_areas(labels: np.ndarray, level_offsets: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The objects present in one view's label images and their mask areas.

    Parameters
    ----------
    labels : numpy.ndarray, (L, H, W), integer
        Label images of L levels; 0 is no object.
    level_offsets : numpy.ndarray, (L + 1,), integer, optional
        The level offsets of `extrinsplat.raster.prepare_labels`, with labels as it gives them
        (int32, level l's ids below level_offsets[l + 1] - level_offsets[l]): one compiled
        pass then counts all levels, faster than a histogram per level.

    Returns
    -------
    keys : numpy.ndarray, (K,), int64
        The objects present, as keys ``l << 32 | k`` of the labels k >= 1 of each level l,
        ordered by level, then label.
    areas : numpy.ndarray, (K,), int64
        Their mask areas in pixels.
    """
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
    """(level_offsets[-1],) int64: the pixels of each column level_offsets[l] + label.

    The label images (L, H, W) are counted in parallel over chunks of image rows, one histogram
    each.
    """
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
