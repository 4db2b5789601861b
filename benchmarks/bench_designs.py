"""Designs for the contributions pass (issue 29), each measured against today's code in one process.

Compared calls alternate (old, new, new, old, ...), and each figure is the median (and min) over
the views and repetitions of each pair's own ratio, in wall time and in the process's CPU time
(steadier where the machine runs more busy processes than it has cores), so that drift cancels.
Per workload (orbit views of the real guitar or biker splat with 15 / 50 / 150 clustered labels,
as bench_raster.py, or the synthetic room with its true levels):

  bit check     the column-cut kernel's merged weights against today's, bit for bit, every view
  tuple check   the joint-tuple kernel's merged weights against today's: their sums round
                differently, so the largest absolute and relative differences, and how many differ
  lane counts   masked-sum lanes per view of each slot design (count_masked_sums): today's; with
                label uniformity checked over the rows each entry reaches (design 3, blocks);
                with one slot per distinct tuple of the levels' labels (design 1, joint_kernel);
                both; and today's less the slots whose columns the Gaussian's alpha ellipse misses
  stages        contributions split into projection + binning, the records kernel, the merge (and
                its two halves: rows by depth rank with duplicates summed, then the CSR by
                Gaussian id, the part that feeding the grouping straight from the records
                (design 2) would skip) and the centre labels
  ratios        contributions / render, paired; and two floors of any slot design: the same call
                with label images uniform at every level (no tile mixed: no masked sum, one record
                per entry and level), with 3 levels and with 1
  column cut    the records kernel skipping slots the alpha ellipse misses (colcut_kernel)
                against today's, on the same captured tile lists
  joint tuples  the records kernel with one masked sum per distinct tuple of the mixed levels'
                slots, each level's sums added from its tuples' (joint_kernel), against today's,
                on the same tile lists; and the two kernels' per-tile preparation alone (slots,
                masks, tuples: the kernels over empty tile lists)
  joint image   design 1b: one label image of the pixels' tuples (label at every level), one
                level's records and merge, each level's columns then summed from its tuples'
                (joint_contributions); its weights against today's, and the whole call paired
                against today's contributions call and against the render

    python benchmarks/bench_designs.py --workload guitar --views 8 --repeats 5
    python benchmarks/bench_designs.py --workload biker --views 6
    python benchmarks/bench_designs.py --workload room --views 3 --repeats 3
    python benchmarks/bench_designs.py --workload room --counts-only
"""

from __future__ import annotations

import argparse
import sys
import time

import numba
import numpy as np

import extrinsplat as xs
from bench_raster import DATA, biker_workload, cluster_labels, orbit, room_workload
from extrinsplat.raster import composite as C
from extrinsplat.raster import records as R
from extrinsplat.raster.api import RECORDS_PER_LEVEL, RESERVE_FRACTION, contributions_prepared, rasterize_setup
from extrinsplat.raster.labels import centre_labels, prepare_labels
from extrinsplat.raster.projection import CONIC_A, CONIC_B, CONIC_C, ELLIPSE, MEAN_U
from extrinsplat.raster.records import merge_records
from extrinsplat.raster.settings import INRIA, kernel_params
from machine import machine_line, peak_rss_mb

F32, ZERO, ONE = np.float32, C.ZERO, C.ONE
LEFT_OUT, WHOLE, PART, FIRST_PART, REST = C.LEFT_OUT, C.WHOLE, C.PART, C.FIRST_PART, C.REST


@numba.njit(cache=True, inline="always")
def entry_columns(packed, g, x0):
    """Bit i set: tile column i (pixel centres x0 + i + 0.5) may lie inside Gaussian g's alpha
    ellipse d^T [[a, b], [b, c]] d <= r2, whose x half-extent is sqrt(r2 c / (a c - b^2)); one
    pixel of margin each side (the binning's rows need 1e-3 for the kernels' rounding); every
    column where the ellipse is degenerate."""
    a, b, c = np.float64(packed[g, CONIC_A]), np.float64(packed[g, CONIC_B]), np.float64(packed[g, CONIC_C])
    r2 = np.float64(packed[g, ELLIPSE])
    det = a * c - b * b
    if not ((det > 0.0) & (c > 0.0) & (r2 < 1e30)):
        return np.int64(0xFFFF)
    x_ext = np.sqrt(max(r2, 0.0) * c / det)
    mx = np.float64(packed[g, MEAN_U]) - x0 - 0.5
    lo, hi = max(0.0, np.floor(mx - x_ext) - 1.0), min(15.0, np.ceil(mx + x_ext) + 1.0)
    if hi < lo:
        return np.int64(0)
    n = np.int64(hi) - np.int64(lo) + 1
    return ((np.int64(1) << n) - 1) << np.int64(lo)


@numba.njit(parallel=True, cache=True, fastmath=C.FMA)
def colcut_kernel(
    tiles, tile_start, ids, rows, grid_x, width, height, labels, level_offsets, zero_from, packed,
    opacities, params, exact, rec_start, rec_end, rec_rank, rec_col, rec_weight, rec_count,
):  # fmt: skip
    """composite._contrib_kernel, skipping the slots whose columns the entry's alpha ellipse misses.

    A slot none of whose pixels lies in the columns the Gaussian's alpha >= alpha_min ellipse
    reaches (entry_columns) receives an exact zero from its masked sum, which writes no record:
    its sum is skipped. Every other value is computed as today, so the records are today's.
    """
    n_levels = labels.shape[0]
    for i_tile in numba.prange(tiles.shape[0]):
        t = tiles[i_tile]
        px, py, T, e = C._tile_state()
        w = np.empty(256, F32)
        slot_of_pixel = np.empty((n_levels, 256), np.int64)
        slot_label = np.empty((n_levels, 256), np.int64)
        n_slots = np.empty(n_levels, np.int64)
        C._tile_label_slots(labels, t, grid_x, slot_of_pixel, slot_label, n_slots)
        total_slots = n_slots.sum()
        masks = np.zeros((total_slots, 256), F32)
        slot_col = np.empty(total_slots, np.int64)
        slot_kind = np.empty(total_slots, np.int64)
        slot_span = np.empty((total_slots, 2), np.int64)
        slot_bits = np.full(total_slots, 0xFFFF, np.int64)  # the tile columns of the slot's pixels
        s0 = 0
        for lv in range(n_levels):
            k = n_slots[lv]
            if k == 1:
                slot_col[s0] = level_offsets[lv] + slot_label[lv, 0]
                slot_kind[s0] = LEFT_OUT if C._is_left_out(lv, slot_label[lv, 0], zero_from) else WHOLE
                s0 += 1
                continue
            place, has_rest = C._tile_slot_order(lv, k, zero_from, slot_label, slot_of_pixel)
            for s in range(k):
                j = s0 + place[s]
                slot_col[j] = level_offsets[lv] + slot_label[lv, s]
                slot_kind[j] = FIRST_PART if place[s] == 0 else PART
                if C._is_left_out(lv, slot_label[lv, s], zero_from):
                    slot_kind[j] = LEFT_OUT
                slot_span[j, 0], slot_span[j, 1] = 256, 0
                slot_bits[j] = 0
            if has_rest:
                slot_kind[s0 + k - 1] = REST
            for p in range(256):
                s = slot_of_pixel[lv, p]
                if s >= 0:
                    j = s0 + place[s]
                    masks[j, p] = ONE
                    slot_span[j, 0] = min(slot_span[j, 0], (p // 16) * 16)
                    slot_span[j, 1] = max(slot_span[j, 1], (p // 16 + 1) * 16)
                    slot_bits[j] |= np.int64(1) << (p % 16)
            s0 += k
        x0, y0, n_live = C._init_tile(t, grid_x, width, height, px, py, T)
        out, end, overflow = rec_start[t], rec_end[t], False
        for j in range(tile_start[t], tile_start[t + 1]):
            if (n_live == 0) | overflow:
                break
            g, p0, p1 = C._entry_alphas(j, ids, rows, packed, opacities, px, py, e, params, exact)
            n_live -= C._weights_span(p0, p1, T, w, e, params)
            total = C._span_sum(w, p0, p1)
            if total == ZERO:
                continue
            cols = entry_columns(packed, g, x0) if total_slots > n_levels else np.int64(0xFFFF)
            level_sum = ZERO
            for s in range(total_slots):
                kind = slot_kind[s]
                if kind == LEFT_OUT:
                    continue
                if (slot_bits[s] & cols) == 0:  # the ellipse misses the slot: an exact zero
                    if kind == FIRST_PART:
                        level_sum = ZERO
                    continue
                acc = total
                if kind == REST:
                    acc = total - level_sum
                if (kind == PART) | (kind == FIRST_PART) | ((kind == REST) & (acc < total * C.REST_MIN_FRACTION)):
                    q0, q1 = max(p0, slot_span[s, 0]), min(p1, slot_span[s, 1])
                    acc = C._span_masked_sum(masks, s, w, q0, q1) if q1 > q0 else ZERO
                if kind == FIRST_PART:
                    level_sum = acc
                elif kind == PART:
                    level_sum += acc
                if acc > ZERO:
                    if out == end:
                        overflow = True
                        break
                    rec_rank[out] = g
                    rec_col[out] = slot_col[s]
                    rec_weight[out] = acc
                    out += 1
        rec_count[t] = -1 if overflow else out - rec_start[t]


@numba.njit(cache=True, inline="always")
def tile_tuples(n_levels, n_slots, slot_of_pixel, n_x, n_y, tuple_of_pixel, tuple_slot, tuple_span, tuple_size):
    """The tile's distinct tuples (slot at each mixed level) of its pixels' labels.

    A level is mixed where it has more than one slot. Fills tuple_of_pixel (256,) with each
    pixel's tuple (-1 outside the image), tuple_slot (256, L) with each tuple's slot per level
    (0 at the uniform levels), tuple_span (256, 2) with its pixels [first row, last row + 1) and
    tuple_size (256,) with its pixel count; returns the number of tuples. The levels are nested,
    so the tuples are few: about as many as the finest mixed level has slots.
    """
    tuple_of_pixel[:] = -1
    key_of = np.empty(256, np.int64)  # slot ids < 256: 8 bits per level
    n_tup = 0
    prev_key, prev_tup = np.int64(-1), 0
    for r in range(n_y):
        for i in range(n_x):
            p = 16 * r + i
            key = np.int64(0)
            for lv in range(n_levels):
                if n_slots[lv] > 1:
                    key |= np.int64(slot_of_pixel[lv, p]) << np.int64(8 * lv)
            if key != prev_key:
                k = 0
                while k < n_tup and key_of[k] != key:
                    k += 1
                if k == n_tup:
                    key_of[k] = key
                    for lv in range(n_levels):
                        tuple_slot[k, lv] = slot_of_pixel[lv, p] if n_slots[lv] > 1 else 0
                    tuple_span[k, 0], tuple_span[k, 1] = 256, 0
                    tuple_size[k] = 0
                    n_tup += 1
                prev_key, prev_tup = key, k
            tuple_of_pixel[p] = prev_tup
            tuple_span[prev_tup, 0] = min(tuple_span[prev_tup, 0], 16 * r)
            tuple_span[prev_tup, 1] = max(tuple_span[prev_tup, 1], 16 * (r + 1))
            tuple_size[prev_tup] += 1
    return n_tup


@numba.njit(parallel=True, cache=True, fastmath=C.FMA)
def joint_kernel(
    tiles, tile_start, ids, rows, grid_x, width, height, labels, level_offsets, zero_from, packed,
    opacities, params, exact, rec_start, rec_end, rec_rank, rec_col, rec_weight, rec_count,
):  # fmt: skip
    """composite._contrib_kernel with one masked sum per distinct tuple of the mixed levels' slots.

    Design 1 of issue 29. Per entry: the sum of w over each tuple's pixels (the largest tuple as
    total - the others' where that is at least REST_MIN_FRACTION of the total, as today's REST),
    and each (level, label) sum of a mixed level as the sum of its tuples' sums (the level is
    nested in the tuples: each tuple lies in one slot of each level). Uniform levels get the
    total (WHOLE), left-out slots no record. The records are today's format, in the same order
    (level after level, the slots in first-seen order), so today's merge applies; their values
    round differently where a slot holds several tuples.
    """
    n_levels = labels.shape[0]
    for i_tile in numba.prange(tiles.shape[0]):
        t = tiles[i_tile]
        px, py, T, e = C._tile_state()
        w = np.empty(256, F32)
        slot_of_pixel = np.empty((n_levels, 256), np.int64)
        slot_label = np.empty((n_levels, 256), np.int64)
        n_slots = np.empty(n_levels, np.int64)
        C._tile_label_slots(labels, t, grid_x, slot_of_pixel, slot_label, n_slots)
        x0, y0 = (t % grid_x) * 16, (t // grid_x) * 16
        n_x, n_y = min(16, width - x0), min(16, height - y0)
        mixed = False
        for lv in range(n_levels):
            mixed |= n_slots[lv] > 1
        tuple_of_pixel = np.empty(256, np.int64)
        tuple_slot = np.empty((256, n_levels), np.int64)
        tuple_span = np.empty((256, 2), np.int64)
        tuple_size = np.empty(256, np.int64)
        n_tup = 0
        rest = -1  # the largest tuple: total - the others' sums
        if mixed:
            n_tup = tile_tuples(
                n_levels, n_slots, slot_of_pixel, n_x, n_y, tuple_of_pixel, tuple_slot, tuple_span, tuple_size
            )
            rest = np.argmax(tuple_size[:n_tup])
        masks = np.zeros((max(n_tup, 1), 256), F32)
        if mixed:
            for p in range(256):
                if tuple_of_pixel[p] >= 0:
                    masks[tuple_of_pixel[p], p] = ONE
        # The tile's records per entry, level after level: column plan_col[r], weight the sum of
        # the tuple sums plan_src[plan_ptr[r] : plan_ptr[r + 1]] (in tuple order), or the total
        # where that range is empty (a uniform level); left-out slots have none.
        total_slots = n_slots.sum()
        plan_col = np.empty(total_slots, np.int64)
        plan_ptr = np.empty(total_slots + 1, np.int64)
        plan_src = np.empty(max(n_tup, 1) * n_levels, np.int64)
        n_plan, n_src = 0, 0
        plan_ptr[0] = 0
        for lv in range(n_levels):
            for s in range(n_slots[lv]):
                if C._is_left_out(lv, slot_label[lv, s], zero_from):
                    continue
                plan_col[n_plan] = level_offsets[lv] + slot_label[lv, s]
                if n_slots[lv] > 1:
                    for k in range(n_tup):
                        if tuple_slot[k, lv] == s:
                            plan_src[n_src] = k
                            n_src += 1
                n_plan += 1
                plan_ptr[n_plan] = n_src
        tup_sum = np.empty(max(n_tup, 1), F32)
        _, _, n_live = C._init_tile(t, grid_x, width, height, px, py, T)
        out, end, overflow = rec_start[t], rec_end[t], False
        for j in range(tile_start[t], tile_start[t + 1]):
            if (n_live == 0) | overflow:
                break
            g, p0, p1 = C._entry_alphas(j, ids, rows, packed, opacities, px, py, e, params, exact)
            n_live -= C._weights_span(p0, p1, T, w, e, params)
            total = C._span_sum(w, p0, p1)
            if total == ZERO:
                continue
            if mixed:
                others = ZERO
                for k in range(n_tup):
                    if k == rest:
                        continue
                    q0, q1 = max(p0, tuple_span[k, 0]), min(p1, tuple_span[k, 1])
                    acc = C._span_masked_sum(masks, k, w, q0, q1) if q1 > q0 else ZERO
                    tup_sum[k] = acc
                    others += acc
                acc = total - others
                if acc < total * C.REST_MIN_FRACTION:
                    q0, q1 = max(p0, tuple_span[rest, 0]), min(p1, tuple_span[rest, 1])
                    acc = C._span_masked_sum(masks, rest, w, q0, q1) if q1 > q0 else ZERO
                tup_sum[rest] = acc
            for r in range(n_plan):
                acc = total
                i0, i1 = plan_ptr[r], plan_ptr[r + 1]
                if i1 > i0:
                    acc = tup_sum[plan_src[i0]]
                    for i in range(i0 + 1, i1):
                        acc += tup_sum[plan_src[i]]
                if acc > ZERO:
                    if out == end:
                        overflow = True
                        break
                    rec_rank[out] = g
                    rec_col[out] = plan_col[r]
                    rec_weight[out] = acc
                    out += 1
        rec_count[t] = -1 if overflow else out - rec_start[t]


@numba.njit(parallel=True, cache=True)
def count_masked_sums(tile_start, ids, rows, packed, grid_x, width, height, labels, out):
    """Per tile, the masked-sum lanes (pixels) of each design, counted over every entry (as if no
    tile stopped early, the same for all): out[t] = (entry lanes (the compositing's), today's,
    with row runs, with joint-label tuples, with both, with the column cut). Today: the slots of
    each mixed level whose rows meet the entry's, less its largest (REST, total - the others),
    each over the rows both reach. Row runs: none where the entry's rows hold one label of the
    level. Joint tuples: the same over the distinct tuples of the mixed levels' slots (one masked
    sum per tuple, less the largest; the level sums then come from adding tuple sums). Column
    cut: today's, less the slots none of whose pixels in the entry's rows lies in the columns of
    the entry's alpha ellipse (entry_columns' rule, written out)."""
    n_levels = labels.shape[0]
    n_tiles = tile_start.shape[0] - 1
    for t in numba.prange(n_tiles):
        slot_of_pixel = np.empty((n_levels, 256), np.int64)
        slot_label = np.empty((n_levels, 256), np.int64)
        n_slots = np.empty(n_levels, np.int64)
        C._tile_label_slots(labels, t, grid_x, slot_of_pixel, slot_label, n_slots)
        x0, y0 = (t % grid_x) * 16, (t // grid_x) * 16
        n_x, n_y = min(16, width - x0), min(16, height - y0)
        # kinds of "group": (level, slot) for lv < n_levels, tuples as level n_levels
        present = np.zeros((n_levels + 1, 256, 16), np.bool_)
        size = np.zeros((n_levels + 1, 256), np.int64)
        tup_key = np.empty((256, n_levels), np.int64)
        n_tup = 0
        for r in range(n_y):
            for i in range(n_x):
                p = 16 * r + i
                for lv in range(n_levels):
                    if n_slots[lv] > 1:
                        present[lv, slot_of_pixel[lv, p], r] = True
                        size[lv, slot_of_pixel[lv, p]] += 1
                k = 0
                while k < n_tup:
                    same = True
                    for lv in range(n_levels):
                        if n_slots[lv] > 1:
                            same &= tup_key[k, lv] == slot_of_pixel[lv, p]
                    if same:
                        break
                    k += 1
                if k == n_tup:
                    for lv in range(n_levels):
                        tup_key[k, lv] = slot_of_pixel[lv, p] if n_slots[lv] > 1 else 0
                    n_tup += 1
                present[n_levels, k, r] = True
                size[n_levels, k] += 1
        counts = np.zeros(6, np.int64)
        # per slot and row: the columns of its pixels (bit i: column i)
        col_bits = np.zeros((n_levels, 256, 16), np.int64)
        for lv in range(n_levels):
            if n_slots[lv] > 1:
                for r in range(n_y):
                    for i in range(n_x):
                        col_bits[lv, slot_of_pixel[lv, 16 * r + i], r] |= np.int64(1) << i
        n_group = np.empty(n_levels + 1, np.int64)
        largest = np.empty(n_levels + 1, np.int64)
        first = np.empty((n_levels + 1, 256), np.int64)
        last = np.empty((n_levels + 1, 256), np.int64)
        for lv in range(n_levels + 1):
            n_group[lv] = n_tup if lv == n_levels else n_slots[lv]
            largest[lv] = np.argmax(size[lv, : n_group[lv]]) if n_group[lv] > 0 else 0
            for s in range(n_group[lv]):
                first[lv, s], last[lv, s] = 16, 0
                for r in range(16):
                    if present[lv, s, r]:
                        first[lv, s], last[lv, s] = min(first[lv, s], r), r + 1
        for j in range(tile_start[t], tile_start[t + 1]):
            r0, r1 = np.int64(rows[j, 0]), min(np.int64(rows[j, 1]), n_y)
            counts[0] += 16 * (rows[j, 1] - rows[j, 0])
            if r1 <= r0:
                continue
            # the entry's columns: those whose pixel centres the alpha ellipse's x extent reaches
            # (x_ext = sqrt(r2 c / (a c - b^2))), one pixel of margin each side
            g = ids[j]
            a, b, c = np.float64(packed[g, 2]), np.float64(packed[g, 3]), np.float64(packed[g, 4])
            r2 = np.float64(packed[g, 5])
            det = a * c - b * b
            x_ext = np.sqrt(max(r2, 0.0) * c / det) if det > 0 else 1e9
            mx = np.float64(packed[g, 0]) - x0 - 0.5
            c_lo, c_hi = max(0, int(np.floor(mx - x_ext)) - 1), min(15, int(np.ceil(mx + x_ext)) + 1)
            entry_bits = np.int64(0)
            for i in range(c_lo, c_hi + 1):
                entry_bits |= np.int64(1) << i
            for lv in range(n_levels):
                if n_slots[lv] < 2:
                    continue
                for s in range(n_slots[lv]):
                    if s == largest[lv]:
                        continue
                    bits = np.int64(0)
                    for r in range(r0, r1):
                        bits |= col_bits[lv, s, r]
                    if bits & entry_bits:
                        counts[5] += 16 * max(0, min(r1, last[lv, s]) - max(r0, first[lv, s]))
            for lv in range(n_levels + 1):
                if n_group[lv] < 2:
                    continue
                lanes, meet = 0, 0
                for s in range(n_group[lv]):
                    hit = False
                    for r in range(r0, r1):
                        hit |= present[lv, s, r]
                    meet += hit
                    if s != largest[lv]:
                        lanes += 16 * max(0, min(r1, last[lv, s]) - max(r0, first[lv, s]))
                if lv < n_levels:
                    counts[1] += lanes
                    counts[2] += lanes if meet > 1 else 0
                else:
                    counts[3] += lanes
                    counts[4] += lanes if meet > 1 else 0
        out[t, :] = counts


@numba.njit(cache=True)
def joint_image(labels, table_size):
    """(H, W) int32 tuple ids 0..T-1 of the pixels' (label at level 0, ..., level L-1), numbered
    as they first occur, and the (T, L) int32 labels of each tuple: the label image of design 1b.
    An open-addressing table of table_size (a power of two) int64 keys; T = -1 (no image) where
    the tuples fill half of it."""
    n_levels, h, w = labels.shape
    keys = np.full(table_size, -1, np.int64)
    slot_id = np.empty(table_size, np.int32)
    out = np.empty((h, w), np.int32)
    tuples = np.empty((table_size, n_levels), np.int32)
    n_tup, mask = 0, table_size - 1
    prev_key, prev_id = np.int64(-1), 0
    for y in range(h):
        for x in range(w):
            key = np.int64(0)
            for lv in range(n_levels):  # labels < 2^21 at three levels
                key = (key << np.int64(21)) | np.int64(labels[lv, y, x])
            if key != prev_key:
                i = (key * np.int64(0x9E3779B97F4A7C15)) & mask
                while keys[i] != -1 and keys[i] != key:
                    i = (i + 1) & mask
                if keys[i] == -1:
                    if 2 * (n_tup + 1) > table_size:
                        return out, tuples[:0]
                    keys[i], slot_id[i] = key, n_tup
                    for lv in range(n_levels):
                        tuples[n_tup, lv] = labels[lv, y, x]
                    n_tup += 1
                prev_key, prev_id = key, slot_id[i]
            out[y, x] = prev_id
    return out, tuples[:n_tup]


@numba.njit(parallel=True, cache=True)
def derive_levels(indptr, indices, data, tuples, level_offsets, zero_from, n_chunks, out_indptr, out_indices, out_data):
    """Each Gaussian's per-tuple weights (a CSR over tuple ids) summed into its per-(level, label)
    columns: column level_offsets[l] + tuples[t, l], label 0 left out from level zero_from on,
    columns sorted; out_* sized for L entries per stored weight, out_indptr[g + 1] the row's
    length (the caller compacts). Equal columns are summed in the rows' tuple order."""
    n, n_levels = indptr.shape[0] - 1, tuples.shape[1]
    n_cols = level_offsets[-1]
    for c in numba.prange(n_chunks):
        position = np.full(n_cols, -1, np.int32)
        for g in range(c * n // n_chunks, (c + 1) * n // n_chunks):
            a, b = indptr[g], indptr[g + 1]
            base, u = n_levels * a, 0
            for lv in range(n_levels):
                for i in range(a, b):
                    label = tuples[indices[i], lv]
                    if label == 0 and lv >= zero_from:
                        continue
                    col = level_offsets[lv] + label
                    p = position[col]
                    if p < 0:
                        position[col] = u
                        out_indices[base + u], out_data[base + u] = col, data[i]
                        u += 1
                    else:
                        out_data[base + p] += data[i]
            for k in range(base, base + u):
                position[out_indices[k]] = -1
            R._sort_by_column(out_indices, out_data, base, base + u)
            out_indptr[g + 1] = u


@numba.njit(parallel=True, cache=True)
def compact_rows(starts, indptr, src_indices, src_data, indices, data):
    """Row g's indptr[g + 1] - indptr[g] entries moved from starts[g] to indptr[g]."""
    for g in numba.prange(starts.shape[0]):
        a, n = starts[g], indptr[g + 1] - indptr[g]
        for i in range(n):
            indices[indptr[g] + i], data[indptr[g] + i] = src_indices[a + i], src_data[a + i]


def joint_labels(lab):
    """joint_image of (L, H, W) labels with a table grown until the tuples fit: the (H, W) tuple
    ids, the (T, L) tuples, and the one level's column offsets [0, T]."""
    table = 1 << 14
    joint, tuples = joint_image(lab, table)
    while tuples.shape[0] == 0:
        table *= 4
        joint, tuples = joint_image(lab, table)
    return joint, tuples, np.array([0, tuples.shape[0]], np.int64)


def joint_contributions(g, cam, lab, off, zero_from):
    """Design 1b: the view's contributions through one label image of tuple ids (one record per
    entry and tuple, a 1-level merge), each level's columns then summed from the tuples'
    (derive_levels). Returns the (N, n_columns) CSR and the totals, as today's merge gives them."""
    import scipy.sparse as sp

    n_levels = lab.shape[0]
    joint, tuples, one = joint_labels(lab)
    _, bins = rasterize_setup(g, cam, INRIA, colours=False)
    rec = tile_records(C._contrib_kernel, bins, cam, joint[None], one, 1)
    wj, total, _ = merge_records(*rec, bins.order, len(g), int(one[-1]), int(one[1]), False)
    nnz = wj.indptr[-1]
    out_indptr = np.zeros(len(g) + 1, np.int64)
    out_indices, out_data = np.empty(n_levels * nnz, np.int32), np.empty(n_levels * nnz, np.float32)
    derive_levels(
        wj.indptr, wj.indices, wj.data, tuples, off, zero_from, 8 * numba.get_num_threads(),
        out_indptr, out_indices, out_data,
    )  # fmt: skip
    lengths = out_indptr[1:].copy()
    np.cumsum(lengths, out=out_indptr[1:])
    indices, data = np.empty(out_indptr[-1], np.int32), np.empty(out_indptr[-1], np.float32)
    compact_rows(n_levels * wj.indptr[:-1], out_indptr, out_indices, out_data, indices, data)
    csr = sp.csr_matrix((data, indices, out_indptr), shape=(len(g), int(off[-1])))
    csr.has_sorted_indices = True
    return csr, total


def tile_records(kernel, bins, cam, labels, level_offsets, zero_from, settings=INRIA):
    """api._tile_records with the kernel as an argument (same room, same rerun of full tiles)."""
    srt, (grid_x, grid_y) = bins.sorted, bins.grid
    entries_per_tile = np.diff(bins.tile_start)
    room = entries_per_tile * (RECORDS_PER_LEVEL * labels.shape[0])
    rec_start = np.cumsum(room) - room
    used = int(room.sum())
    reserve = int(RESERVE_FRACTION * used)
    records = tuple(np.empty(used + reserve, d) for d in (np.int32, np.int32, np.float32))
    rec_end, rec_count = rec_start + room, np.empty_like(room)

    def run(tiles, records):
        kernel(
            tiles, bins.tile_start, bins.entries, bins.rows, grid_x, cam.width, cam.height, labels,
            level_offsets, zero_from, srt.packed, srt.opacities, kernel_params(settings),
            settings.exact_exp, rec_start, rec_end, *records, rec_count,
        )  # fmt: skip

    run(np.arange(grid_x * grid_y), records)
    again = np.flatnonzero(rec_count < 0)
    if again.size:
        needed = entries_per_tile[again] * C._count_tile_slots(labels, grid_x, again)
        rec_start[again] = used + np.cumsum(needed) - needed
        rec_end[again] = rec_start[again] + needed
        extra = int(needed.sum())
        if extra > reserve:
            records = tuple(np.concatenate([a[:used], np.empty(extra, a.dtype)]) for a in records)
        run(again, records)
    return (rec_start, rec_count, *records)


def frozen_bins(g, cam):
    """The view's projection and tile lists, copied out of the shared scratch buffers."""
    import copy

    _, bins = rasterize_setup(g, cam, INRIA, colours=False)
    b = copy.copy(bins)
    b.tile_start, b.entries, b.rows, b.order = (
        np.array(a) for a in (bins.tile_start, bins.entries, bins.rows, bins.order)
    )
    b.sorted = copy.copy(bins.sorted)
    b.sorted.packed, b.sorted.opacities = np.array(bins.sorted.packed), np.array(bins.sorted.opacities)
    return b


def merge_split(rec_start, rec_count, rec_rank, rec_col, rec_weight, order, n, n_cols, level0_end):
    """records.merge_records timed in its two halves (s): the rank-ordered rows with their
    duplicates summed, and the CSR over Gaussian ids made from them (the part design 2, feeding
    the grouping's pool from the records, would skip; the first half it would have to replace)."""
    t0 = time.perf_counter()
    n_chunks = max(1, numba.get_num_threads())
    m_ranks, m = order.shape[0], int(rec_count.sum())
    row_start, cols, weights = np.empty(m_ranks + 1, np.int64), np.empty(m, np.int32), np.empty(m, np.float32)
    counts = np.empty((n_chunks, m_ranks), np.int32)
    R._records_by_rank(rec_start, rec_count, rec_rank, rec_col, rec_weight, counts, row_start, cols, weights)
    rank_length, rank_total = np.empty(m_ranks, np.int64), np.empty(m_ranks, np.float64)
    R._sum_duplicates(
        row_start, cols, weights, level0_end, n_cols, max(1, min(m_ranks, 8 * n_chunks)), True, rank_length, rank_total
    )
    t1 = time.perf_counter()
    visible_ranks = np.flatnonzero(rank_total > 0)
    total, indptr = np.empty(n, np.float64), np.empty(n + 1, np.int32)
    R._ids_from_ranks(order, visible_ranks, rank_length, rank_total, total, indptr)
    indices, data = np.empty(indptr[-1], np.int32), np.empty(indptr[-1], np.float32)
    R._rows_by_id(order, visible_ranks, row_start, rank_length, cols, weights, indptr, indices, data)
    t2 = time.perf_counter()
    return t1 - t0, t2 - t1, m, int(indptr[-1])


def merged(records, bins, n, level_offsets):
    w, total, vis = merge_records(*records, bins.order, n, int(level_offsets[-1]), int(level_offsets[1]), True)
    return w, total


def weight_difference(wo, to, wn, tn):
    """(same sparsity, number of weights, max |new - old|, max |new - old| / |old| over the weights
    both hold, the same over those above 1e-3 of their Gaussian's total, number of weights that
    differ, number held by one only, max relative difference of the totals) of two merged weight
    matrices (CSR, float32) and their totals."""
    same = (wo.indptr.tobytes() == wn.indptr.tobytes()) & (wo.indices.tobytes() == wn.indices.tobytes())
    u = wo if same else (abs(wo) + abs(wn)).tocsr()  # the union of the two sparsities
    u.sort_indices()
    rows = np.repeat(np.arange(u.shape[0]), np.diff(u.indptr))
    if same:
        a, b = wo.data.astype(np.float64), wn.data.astype(np.float64)
    else:
        a = np.asarray(wo[rows, u.indices], np.float64).ravel()
        b = np.asarray(wn[rows, u.indices], np.float64).ravel()
    both = (a != 0) & (b != 0)
    diff = np.abs(b - a)
    rel = diff[both] / np.abs(a[both])
    big = np.abs(a[both]) > 1e-3 * np.asarray(to, np.float64)[rows[both]]
    t_rel = np.abs(tn.astype(np.float64) - to) / np.maximum(np.abs(to), 1e-38)
    return (
        bool(same), int(a.size), float(diff.max(initial=0)), float(rel.max(initial=0)),
        float(rel[big].max(initial=0)), int((diff > 0).sum()), int((~both).sum()), float(t_rel.max(initial=0)),
    )  # fmt: skip


def guitar_workload(n_views: int):
    g = xs.load_ply(DATA / "splats" / "guitar.ply")
    lo, hi = np.percentile(g.means, [1, 99], axis=0)
    cams = orbit((lo + hi) / 2, 1.15 * np.linalg.norm(hi - lo), n_views, 1280, 720)
    gl = cluster_labels(g)
    labels = [xs.render_labels(g, c, gl).labels for c in cams]
    return f"guitar ({len(g):,} Gaussians, 1280x720)", g, cams, labels


def pairs(fa, fb, reps):
    """[(old wall, new wall, old CPU, new CPU)] (s) of reps pairs of calls, the order swapped every
    other pair. The CPU time (the process's, all threads) is steadier than the wall time where the
    machine is shared by more busy processes than it has cores."""
    out = []
    for k in range(reps):
        first, second = (fa, fb) if k % 2 == 0 else (fb, fa)
        c0, t0 = time.process_time(), time.perf_counter()
        first()
        c1, t1 = time.process_time(), time.perf_counter()
        second()
        c2, t2 = time.process_time(), time.perf_counter()
        a, b, ca, cb = t1 - t0, t2 - t1, c1 - c0, c2 - c1
        out.append((a, b, ca, cb) if k % 2 == 0 else (b, a, cb, ca))
    return out


def summary(name, ps):
    """Print and return the paired ratios new / old of `pairs` output (wall and CPU time)."""
    ps = np.array(ps)
    r, rc = ps[:, 1] / ps[:, 0], ps[:, 3] / np.maximum(ps[:, 2], 1e-9)
    print(
        f"  {name:<46} old {1e3 * np.median(ps[:, 0]):7.2f} ms  new {1e3 * np.median(ps[:, 1]):7.2f} ms  "
        f"paired wall: median {np.median(r):.3f} min {r.min():.3f}; CPU: median {np.median(rc):.3f} "
        f"min {rc.min():.3f}  (n={len(r)})"
    )
    return dict(median=float(np.median(r)), min=float(r.min()), cpu_median=float(np.median(rc)))


def measure_view(g, cam, labels, repeats, counts_only, out):
    """Check, count and time one view; appends to the lists of `out`."""
    lab, off, _ = prepare_labels(labels, cam)
    bins = frozen_bins(g, cam)
    zf = lab.shape[0]  # as contributions(): no label-0 slot left out
    old = tile_records(C._contrib_kernel, bins, cam, lab, off, zf)
    new = tile_records(colcut_kernel, bins, cam, lab, off, zf)
    (wo, to), (wn, tn) = merged(old, bins, len(g), off), merged(new, bins, len(g), off)
    same = (wo.indptr.tobytes() == wn.indptr.tobytes()) & (wo.indices.tobytes() == wn.indices.tobytes())
    same &= (wo.data.tobytes() == wn.data.tobytes()) & (to.tobytes() == tn.tobytes())
    print(f"  {cam.name}: the column cut gives today's weights bit for bit: {bool(same)}")
    wj, tj = merged(tile_records(joint_kernel, bins, cam, lab, off, zf), bins, len(g), off)
    out["joint_diff"].append(weight_difference(wo, to, wj, tj))
    d = out["joint_diff"][-1]
    print(
        f"  {cam.name}: joint tuples against today: same sparsity {d[0]}, {d[1]:,} weights, max abs "
        f"diff {d[2]:.3g}, max rel diff {d[3]:.3g}, max rel diff of weights > 1e-3 of the Gaussian's "
        f"total {d[4]:.3g}, {d[5]:,} weights differ, {d[6]:,} held by one only; totals max rel diff "
        f"{d[7]:.3g}"
    )
    wb, tb = joint_contributions(g, cam, lab, off, zf)
    out["image_diff"].append(weight_difference(wo, to, wb, tb))
    d = out["image_diff"][-1]
    print(
        f"  {cam.name}: joint label image (design 1b) against today: same sparsity {d[0]}, max rel diff "
        f"{d[3]:.3g}, {d[5]:,} of {d[1]:,} weights differ; totals max rel diff {d[7]:.3g}"
    )
    c = np.zeros((bins.tile_start.shape[0] - 1, 6), np.int64)
    srt = bins.sorted
    count_masked_sums(bins.tile_start, bins.entries, bins.rows, srt.packed, bins.grid[0], cam.width, cam.height, lab, c)
    out["counts"] += c.sum(0)
    if counts_only:
        return

    def kernel(k):
        return lambda: tile_records(k, bins, cam, lab, off, zf)

    def call(lab_images):
        return lambda: xs.contributions(g, cam, lab_images)

    out["kernel"] += pairs(kernel(C._contrib_kernel), kernel(colcut_kernel), repeats)
    out["joint"] += pairs(kernel(C._contrib_kernel), kernel(joint_kernel), repeats)
    # the per-tile preparation alone (slots, masks; tuples): the kernels over empty tile lists
    import copy

    empty = copy.copy(bins)
    empty.tile_start = np.zeros_like(bins.tile_start)

    def prep(k):
        return lambda: tile_records(k, empty, cam, lab, off, zf)

    out["joint_prep"] += pairs(prep(C._contrib_kernel), prep(joint_kernel), repeats)
    out["ratio"] += pairs(lambda: xs.render(g, cam), call(labels), repeats)
    out["image"] += pairs(call(labels), lambda: joint_contributions(g, cam, lab, off, zf), repeats)
    joint, _, one = joint_labels(lab)
    out["image_one"] += pairs(call(labels), lambda: contributions_prepared(g, cam, joint[None], one), repeats)
    out["image_ratio"] += pairs(lambda: xs.render(g, cam), lambda: joint_contributions(g, cam, lab, off, zf), repeats)
    # floors: the same call where every tile is uniform at every level (label 1 everywhere: no
    # masked sum, one record per entry and level), and with one such level (one record per entry)
    ones = np.ones_like(labels)
    out["uniform3"] += pairs(lambda: xs.render(g, cam), call(ones), repeats)
    out["uniform1"] += pairs(lambda: xs.render(g, cam), call(ones[:1]), repeats)
    for _ in range(repeats):  # stages of contributions (the public call's, 3 levels)
        t0 = time.perf_counter()
        _, b2 = rasterize_setup(g, cam, INRIA, colours=False)
        t1 = time.perf_counter()
        rec = tile_records(C._contrib_kernel, b2, cam, lab, off, zf)
        t2 = time.perf_counter()
        w, total, vis = merge_records(*rec, b2.order, len(g), int(off[-1]), int(off[1]), True)
        t3 = time.perf_counter()
        centre_labels(b2, lab, vis, len(g))
        t4 = time.perf_counter()
        a, b, m, nnz = merge_split(*rec, b2.order, len(g), int(off[-1]), int(off[1]))
        out["stages"].append((t1 - t0, t2 - t1, t3 - t2, t4 - t3, a, b, m, nnz))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workload", choices=["guitar", "biker", "room"], default="guitar")
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--room-gaussians", type=int, default=1_000_000)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--counts-only", action="store_true", help="only the bit-for-bit check and the lane counts")
    args = ap.parse_args(argv)
    numba.set_num_threads(args.threads)
    print(machine_line())
    if args.workload == "guitar":
        name, g, cams, labels = guitar_workload(args.views)
    elif args.workload == "biker":
        name, g, cams, labels = biker_workload(args.views)
    else:
        name, g, cams, labels = room_workload(args.views, args.room_gaussians)
    print(f"{name}, {len(cams)} views, {args.repeats} repeats, {args.threads} threads")
    out = dict(counts=np.zeros(6, np.int64), kernel=[], ratio=[], uniform3=[], uniform1=[], stages=[])
    out.update(joint=[], joint_prep=[], joint_diff=[], image=[], image_one=[], image_ratio=[], image_diff=[])
    for i, cam in enumerate(cams):
        measure_view(g, cam, labels[i], args.repeats, args.counts_only, out)
    n, counts = len(cams), out["counts"] / len(cams) / 1e6
    print(
        f"masked-sum lanes per view, M (every entry, as if no tile stopped early; the compositing "
        f"evaluates {counts[0]:.2f}): today {counts[1]:.2f}, row runs {counts[2]:.2f}, joint tuples "
        f"{counts[3]:.2f}, both {counts[4]:.2f}, column cut {counts[5]:.2f}"
    )
    d = np.array(out["joint_diff"])
    print(
        f"joint tuples against today, merged weights over {n} views: max abs diff {d[:, 2].max():.3g}, "
        f"max rel diff {d[:, 3].max():.3g} (of weights > 1e-3 of their Gaussian's total "
        f"{d[:, 4].max():.3g}), {d[:, 5].sum() / d[:, 1].sum():.2%} of the weights differ; "
        f"{d[:, 6].sum():.0f} held by one only; totals max rel diff {d[:, 7].max():.3g}"
    )
    d = np.array(out["image_diff"])
    print(
        f"joint label image (design 1b) against today, merged weights over {n} views: same sparsity "
        f"{bool(d[:, 0].all())}, max rel diff {d[:, 3].max():.3g}, {d[:, 5].sum() / d[:, 1].sum():.2%} of the "
        f"weights differ; totals max rel diff {d[:, 7].max():.3g}"
    )
    if args.counts_only:
        return 0
    s = 1e3 * np.median(np.array(out["stages"]), axis=0)
    print(
        f"stages of contributions, median ms: setup {s[0]:.2f}, kernel {s[1]:.2f}, merge {s[2]:.2f}, "
        f"centres {s[3]:.2f}; merge halves: rank rows + duplicates {s[4]:.2f}, CSR by id {s[5]:.2f}; "
        f"{s[6] / 1e6:,.0f}k records -> {s[7] / 1e6:,.0f}k weights per view"
    )
    summary("contributions (3 levels) / render", out["ratio"])
    summary("floor: 3 levels, every tile uniform / render", out["uniform3"])
    summary("floor: 1 level, every tile uniform / render", out["uniform1"])
    summary("records kernel: column cut / today", out["kernel"])
    summary("records kernel: joint tuples / today", out["joint"])
    summary("  its per-tile preparation (no entries) / today's", out["joint_prep"])
    summary("joint label image (design 1b) / today's call", out["image"])
    summary("joint label image (design 1b) / render", out["image_ratio"])
    summary("  its one-level part alone (no derivation) / today's call", out["image_one"])
    print(f"peak memory {peak_rss_mb():.0f} MB over {n} views")
    return 0


if __name__ == "__main__":
    sys.exit(main())
