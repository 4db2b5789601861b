"""Per-tile front-to-back compositing kernels (Numba, parallel over tiles).

All kernels share the same two inner loops over a span of a tile's pixels for one Gaussian:
`_alpha_span` evaluates its alpha = min(alpha_max, o exp(power)) and `_step` applies the INRIA
rules (skip alpha < alpha_min, stop a pixel when T (1 - alpha) < t_min without compositing that
Gaussian), giving the forward weight w = T * alpha and the new transmittance T. A pixel that has
stopped (or lies outside the image) keeps its T negated: T > 0 is its "still live" flag, with
no array of its own, and |T| its final transmittance. The kernels differ in what they do with w:

  _render_kernel         colour, alpha and depth (accumulated in the update loop itself)
  _contrib_kernel        per (Gaussian, level, label) sums of w over the pixels with that label
  _label_render_kernel   per pixel, the label whose Gaussians accumulated the most w

This is the alpha compositing of ExtrinSplat (CVPR 2026), Sec. 2.1, Eq. (1),
C(p) = sum_i c_i alpha_i prod_{j<i} (1 - alpha_j), the product being the transmittance T, and
w = T * alpha is the forward weight of Sec. 3.3, Eq. (2).

Loop order (the fastest found, see docs/performance.md): for each Gaussian of a tile, front to back,
loop over the tile's pixels with per-pixel state, branch-free so that LLVM vectorises; only the
tile rows that the Gaussian's alpha >= alpha_min ellipse reaches there are visited (the rows the
binning stored with the entry, TileBins.rows), and a tile stops as soon as every pixel is done.
Each tile list holds depth ranks: the per-Gaussian inputs are the depth-sorted arrays of
TileBins.sorted (one packed row per Gaussian, columns as projection.PACKED_COLUMNS, plus
opacities and depths), and `order` maps a rank back to the Gaussian's index.
"""

from __future__ import annotations

import numba
import numpy as np

from extrinsplat.raster import _math
from extrinsplat.raster._math import HALF, LOG2E, ONE, P1, P2, P3, P4, P5, ZERO  # noqa: F401  (P1..P5: public here)
from extrinsplat.raster.intrinsics import float32_from_bits, prefetch
from extrinsplat.raster.projection import BLUE, CONIC_A, CONIC_B, CONIC_C, GREEN, MEAN_U, MEAN_V, RED

# Entries ahead whose packed row is prefetched (see intrinsics.py): a few rows ahead hide the
# latency of the scattered reads; many more evict rows before they are used.
PREFETCH_AHEAD = 4
F32 = np.float32
# Kernels may fuse a * b + c into one FMA instruction (measurably faster); no other fast-math
# liberty is taken, so comparisons and NaN/inf behave as written.
FMA = {"contract"}

# The scalar arithmetic shared with the CUDA kernels (raster/_math.py), compiled for the CPU.
_exp2_fraction = numba.njit(cache=True, inline="always")(_math.exp2_fraction)
_alpha = numba.njit(cache=True, inline="always")(_math.alpha_exact)


@numba.njit(cache=True, inline="always")
def exp2_neg(t, lo):
    """2^t for lo <= t <= 0 in float32, vectorisable: the fast exp.

    2^t for lo <= t <= 0 (t below lo is clamped to lo; lo > -126), float32, vectorisable
    (libm's exp is one scalar call per lane).

    2^t = 2^n 2^f with n = floor(t) and f = t - n in [0, 1): 2^f by the polynomial P1..P5
    (_math.exp2_fraction), 2^n written straight into the exponent bits. This scaling stays
    apart from the CUDA twin (kernels._exp2_neg, which uses ldexp): the bit write is an LLVM
    intrinsic that the CUDA simulator, running the device functions as Python, cannot call.
    """
    t = max(t, lo)
    n = np.floor(t)
    p = _exp2_fraction(t - n)
    return p * float32_from_bits((np.int32(n) + 127) << 23)


@numba.njit(cache=True, inline="always")
def _alpha_base2(dx, dy, qa, qb, qc, opacity, alpha_max, t_lo):
    """The alpha of one Gaussian at one pixel in base 2 (the fast mode).

    _math.alpha_exact in base 2 (the fast mode): o 2^t with t = log2(e) power = dx (qa dx + qb dy) +
    qc dy^2, the conic scaled by the caller (qa = -log2(e) a / 2, qb = -log2(e) b,
    qc = -log2(e) c / 2): two FMAs on the dependency chain instead of five operations.
    """
    t = dx * (qa * dx + qb * dy) + (qc * dy) * dy
    return min(alpha_max, opacity * exp2_neg(t, t_lo)) if t <= ZERO else ZERO


@numba.njit(cache=True, inline="always")
def _alpha_span(p0, p1, mx, my, ca, cb, cc, opacity, px, py, e, params, exact):
    """The alphas of one Gaussian over a span of a tile's pixels.

    e[0 : p1 - p0] = alpha of one Gaussian (mean mx, my, conic ca, cb, cc) at the tile pixels
    p0 <= p < p1. px, py (256,): pixel-centre coordinates of the tile; e (256,): output.
    params = (alpha_max, alpha_min, t_stop, exp_lo) as float32: exponents below exp_lo give
    alpha < alpha_min and are clamped there.
    """
    alpha_max, exp_lo = params[0], params[3]
    # Views indexed from 0: LLVM then knows the indices are non-negative (no wraparound
    # selects) and vectorises the loops. alpha gets a loop of its own: in exact mode it holds a
    # libm call, which would keep the update loop scalar; in fast mode two simple loops also
    # vectorise better than one.
    n = p1 - p0
    px_s, py_s = px[p0:p1], py[p0:p1]
    if exact:
        for i in range(n):
            e[i] = _alpha(px_s[i] - mx, py_s[i] - my, ca, cb, cc, opacity, alpha_max)
    else:
        qa, qb, qc, t_lo = -HALF * LOG2E * ca, -LOG2E * cb, -HALF * LOG2E * cc, LOG2E * exp_lo
        for i in range(n):
            e[i] = _alpha_base2(px_s[i] - mx, py_s[i] - my, qa, qb, qc, opacity, alpha_max, t_lo)


@numba.njit(cache=True, inline="always")
def _step(alpha, t_here, alpha_min, t_stop):
    """One front-to-back step at one pixel: (weight T alpha, new T, stopped).

    One term of ExtrinSplat (CVPR 2026), Sec. 2.1, Eq. (1): the weight T * alpha (Sec. 3.3, Eq. (2))
    and the transmittance T (1 - alpha) left for the Gaussians behind. t_here < 0: the pixel is done
    (its transmittance is -t_here); a pixel that stops now keeps -t_here.
    """
    t_next = t_here * (ONE - alpha)
    ok = (alpha >= alpha_min) & (t_here > ZERO)
    stop = ok & (t_next < t_stop)
    use = ok & ~stop
    return (alpha * t_here if use else ZERO), (t_next if use else (-t_here if stop else t_here)), stop


# The stop counts below are int32: Numba widens int arithmetic to int64, which would make LLVM
# run the loops with half the vector lanes.


@numba.njit(cache=True, inline="always")
def _weights_span(p0, p1, T, w, e, params):
    """Composite one Gaussian's alphas into a span of pixels, keeping the weights.

    Composite the alphas e[0 : p1 - p0] of one Gaussian into the tile pixels p0 <= p < p1:
    w[p] = its weight T * alpha, T updated; returns how many pixels stopped.
    T, w (256,): transmittance (negated once the pixel is done, see _step) and weights.
    """
    alpha_min, t_stop = params[1], params[2]
    T_s, w_s = T[p0:p1], w[p0:p1]
    stopped = np.int32(0)
    for i in range(p1 - p0):
        w_s[i], T_s[i], stop = _step(e[i], T_s[i], alpha_min, t_stop)
        stopped = np.int32(stopped + np.int32(stop))
    return stopped


@numba.njit(cache=True, inline="always")
def _weights_accumulate_span(p0, p1, T, e, params, acc_r, acc_g, acc_b, acc_z, r, g, b, z):
    """Composite one Gaussian's alphas into a span of pixels, accumulating colour and depth.

    _weights_span that adds w * (r, g, b, z) to acc_* (256,) instead of storing w: one loop
    instead of two, over the same span (faster: the span is read once).
    """
    alpha_min, t_stop = params[1], params[2]
    T_s = T[p0:p1]
    r_s, g_s, b_s, z_s = acc_r[p0:p1], acc_g[p0:p1], acc_b[p0:p1], acc_z[p0:p1]
    stopped = np.int32(0)
    for i in range(p1 - p0):
        w, T_s[i], stop = _step(e[i], T_s[i], alpha_min, t_stop)
        stopped = np.int32(stopped + np.int32(stop))
        r_s[i] += w * r
        g_s[i] += w * g
        b_s[i] += w * b
        z_s[i] += w * z
    return stopped


@numba.njit(cache=True, inline="always")
def _init_tile(t, grid_x, width, height, px, py, T):
    """Reset the per-pixel state of one tile.

    Reset the per-pixel state of tile t and its pixel-centre coordinates px, py (256,);
    returns (x0, y0, number of pixels inside the image). Pixels outside the image start done
    (T = -1).
    """
    x0 = (t % grid_x) * 16
    y0 = (t // grid_x) * 16
    n_live = 0
    for p in range(256):
        inside = (y0 + p // 16 < height) & (x0 + p % 16 < width)
        px[p] = F32(x0 + p % 16) + HALF
        py[p] = F32(y0 + p // 16) + HALF
        T[p] = ONE if inside else -ONE
        n_live += inside
    return x0, y0, n_live


@numba.njit(cache=True, inline="always")
def _tile_state():
    """Fresh per-tile arrays (256,): pixel centres px, py, transmittance T and the alphas e.

    (The kernels that keep the weights w make their own array: the render kernel does not.)
    """
    return np.empty(256, F32), np.empty(256, F32), np.empty(256, F32), np.empty(256, F32)


@numba.njit(cache=True, inline="always")
def _entry_alphas(j, ids, rows, packed, opacities, px, py, e, params, exact):
    """The alphas of one tile-list entry over its rows.

    The alphas of tile-list entry j over its rows, into e (see _alpha_span); returns
    (depth rank g, first pixel p0, end pixel p1). packed (M, 16): the depth-sorted kernel
    inputs (columns as projection.PACKED_COLUMNS).
    """
    g = ids[j]  # depth rank: row of the depth-sorted arrays
    if j + PREFETCH_AHEAD < ids.shape[0]:
        prefetch(packed, ids[j + PREFETCH_AHEAD])
    p0, p1 = 16 * np.int64(rows[j, 0]), 16 * np.int64(rows[j, 1])
    mx, my = packed[g, MEAN_U], packed[g, MEAN_V]
    ca, cb, cc, o = packed[g, CONIC_A], packed[g, CONIC_B], packed[g, CONIC_C], opacities[g]
    _alpha_span(p0, p1, mx, my, ca, cb, cc, o, px, py, e, params, exact)
    return g, p0, p1


@numba.njit(parallel=True, cache=True, fastmath=FMA)
def _render_kernel(
    tile_start, ids, rows, grid_x, width, height, packed, opacities, depths,
    params, exact, background, out_rgb, out_alpha, out_depth, out_evaluated,
):  # fmt: skip
    """Colour, alpha and depth of every tile by front-to-back alpha compositing.

    ExtrinSplat (CVPR 2026), Sec. 2.1, Eq. (1), with w = T * alpha:
    out_rgb (H,W,3) = sum of w * colour + T * background; out_alpha (H,W) = 1 - T;
    out_depth (H,W) = sum of w * depth / alpha (0 where alpha = 0); out_evaluated (n_tiles,) =
    the Gaussian-pixel pairs evaluated in each tile.
    """
    n_tiles = tile_start.shape[0] - 1
    for t in numba.prange(n_tiles):
        px, py, T, e = _tile_state()
        acc_r, acc_g = np.zeros(256, F32), np.zeros(256, F32)
        acc_b, acc_z = np.zeros(256, F32), np.zeros(256, F32)
        evaluated = 0
        x0, y0, n_live = _init_tile(t, grid_x, width, height, px, py, T)
        for j in range(tile_start[t], tile_start[t + 1]):
            if n_live == 0:
                break
            g, p0, p1 = _entry_alphas(j, ids, rows, packed, opacities, px, py, e, params, exact)
            cr, cg, cbl, z = packed[g, RED], packed[g, GREEN], packed[g, BLUE], depths[g]
            n_live -= _weights_accumulate_span(p0, p1, T, e, params, acc_r, acc_g, acc_b, acc_z, cr, cg, cbl, z)
            evaluated += p1 - p0
        # the tile's pixels inside the image, row by row (no per-pixel bounds test)
        for r in range(min(16, height - y0)):
            rgb, alpha_row, depth_row = out_rgb[y0 + r], out_alpha[y0 + r], out_depth[y0 + r]
            for i in range(min(16, width - x0)):
                p, x = 16 * r + i, x0 + i
                t_final = abs(T[p])
                alpha = ONE - t_final
                rgb[x, 0] = acc_r[p] + t_final * background[0]
                rgb[x, 1] = acc_g[p] + t_final * background[1]
                rgb[x, 2] = acc_b[p] + t_final * background[2]
                alpha_row[x] = alpha
                depth_row[x] = acc_z[p] / alpha if alpha > ZERO else ZERO
        out_evaluated[t] = evaluated


# -- contributions ---------------------------------------------------------------------------


@numba.njit(cache=True, inline="always")
def _tile_is_uniform(labels, lv, x0, y0, n_x, n_y):
    """Whether a tile's pixels of one level all hold the same label.

    Whether the n_y x n_x pixels of level lv from (x0, y0) all hold the same label (no early
    exit, so that each row's comparisons vectorise).
    """
    first = labels[lv, y0, x0]
    same = True
    for r in range(n_y):
        row = labels[lv, y0 + r, x0 : x0 + n_x]
        for i in range(n_x):
            same &= row[i] == first
    return same


@numba.njit(cache=True)
def _tile_label_slots(labels, t, grid_x, slot_of_pixel, slot_label, n_slots):
    """Map the labels present in tile t to slots, per level.

    labels (L,H,W); fills slot_label (L,256) with each slot's label, n_slots (L,) with their
    number and, for the levels with more than one slot, slot_of_pixel (L,256) with the slot of
    each pixel's label (-1 outside the image; the rows of single-slot levels are left as they
    were: every pixel inside the image has slot 0).
    """
    n_levels, height, width = labels.shape
    x0, y0 = (t % grid_x) * 16, (t // grid_x) * 16
    n_x, n_y = min(16, width - x0), min(16, height - y0)  # columns and rows inside the image
    for lv in range(n_levels):
        if _tile_is_uniform(labels, lv, x0, y0, n_x, n_y):  # most tiles: one slot, no search
            slot_label[lv, 0] = labels[lv, y0, x0]
            n_slots[lv] = 1
            continue
        slot_of_pixel[lv, :] = -1
        n = 0
        prev_label, prev_slot = np.int32(-1), 0  # labels are >= 0 (labels.check_labels)
        for r in range(n_y):
            row = labels[lv, y0 + r, x0 : x0 + n_x]
            out = slot_of_pixel[lv, 16 * r : 16 * r + n_x]
            for i in range(n_x):
                k = row[i]
                if k != prev_label:  # most pixels continue their left neighbour's label: no search
                    # The same small linear search as in _label_render_kernel, written out in
                    # both: as a shared helper (inlined or not) this loop is many times slower.
                    s = 0
                    while s < n and slot_label[lv, s] != k:
                        s += 1
                    if s == n:
                        slot_label[lv, s] = k
                        n += 1
                    prev_label, prev_slot = k, s
                out[i] = prev_slot
        n_slots[lv] = n


@numba.njit(parallel=True, cache=True)
def _count_tile_slots(labels, grid_x, tiles):
    """(len(tiles),) total number of (level, label) slots present in each tile of `tiles`."""
    n_levels, n_tiles = labels.shape[0], tiles.shape[0]
    out = np.zeros(n_tiles, np.int64)
    n_chunks = min(n_tiles, 64)
    for c in numba.prange(n_chunks):  # chunks of tiles: the scratch arrays are made once per chunk
        slot_of_pixel = np.empty((n_levels, 256), np.int64)
        slot_label = np.empty((n_levels, 256), np.int64)
        n_slots = np.empty(n_levels, np.int64)
        for i in range(c * n_tiles // n_chunks, (c + 1) * n_tiles // n_chunks):
            _tile_label_slots(labels, tiles[i], grid_x, slot_of_pixel, slot_label, n_slots)
            out[i] = n_slots.sum()
    return out


# Float sums over a span: a running sum is a reduction that LLVM vectorises only when allowed
# to reassociate it. These small functions carry that permission alone (LLVM keeps fast-math
# flags per instruction when it inlines them), so the weights themselves are computed exactly
# as in the other kernels.
@numba.njit(cache=True, fastmath={"reassoc", "nsz", "contract"})
def _span_sum(w, p0, p1):
    """Sum of w[p0:p1]."""
    w_s = w[p0:p1]
    total = ZERO
    for i in range(p1 - p0):
        total += w_s[i]
    return total


@numba.njit(cache=True, fastmath={"reassoc", "nsz", "contract"})
def _span_masked_sum(masks, s, w, p0, p1):
    """Sum of masks[s, p0:p1] * w[p0:p1]."""
    m_s, w_s = masks[s, p0:p1], w[p0:p1]
    total = ZERO
    for i in range(p1 - p0):
        total += m_s[i] * w_s[i]
    return total


# How the contributions kernel gets each slot's sum of w (slot_kind):
LEFT_OUT = 0  # not wanted (label 0 of a level from zero_from on): no sum, no record
WHOLE = 1  # the only slot of its level: the entry's total
PART = 2  # one of several slots of its level: summed over its pixels
FIRST_PART = 3  # the same, and the first slot of its level (it starts the level's running sum)
REST = 4  # the last slot of its level, its largest, where no slot is left out: total - the others
# REST takes total - (the level's other sums) only where that is at least this fraction of the
# total: its rounding error (a few float32 ulps of the total) is then at most 8x that relative
# to the result, and a slot that the Gaussian misses (a true 0) is never given a rounding
# residue. Below it, the slot is summed like the others.
REST_MIN_FRACTION = np.float32(0.125)


@numba.njit(cache=True, inline="always")
def _is_left_out(lv, label, zero_from):
    """Whether label `label` of level lv gets no record: label 0 of the levels from zero_from on."""
    return (lv >= zero_from) & (label == 0)


@numba.njit(cache=True, inline="always")
def _tile_slot_order(lv, n_slot, zero_from, slot_label, slot_of_pixel):
    """The order in which the contributions kernel sums a level's slots.

    Per slot s of level lv (n_slot > 1 of them): its place among the level's slots in the
    kernel's order (the REST slot, if any, goes last), and whether that last one is REST: the
    slot covering the most pixels, where the level has no left-out slot.
    """
    place = np.arange(n_slot)
    for s in range(n_slot):
        if _is_left_out(lv, slot_label[lv, s], zero_from):  # every other sum is needed exactly
            return place, False
    pixels = np.zeros(n_slot, np.int64)
    for p in range(256):
        if slot_of_pixel[lv, p] >= 0:
            pixels[slot_of_pixel[lv, p]] += 1
    largest = np.argmax(pixels)
    for s in range(largest + 1, n_slot):
        place[s] = s - 1
    place[largest] = n_slot - 1
    return place, True


@numba.njit(parallel=True, cache=True, fastmath=FMA)
def _contrib_kernel(
    tiles, tile_start, ids, rows, grid_x, width, height, labels, level_offsets, zero_from, packed,
    opacities, params, exact, rec_start, rec_end, rec_rank, rec_col, rec_weight, rec_count,
):  # fmt: skip
    """Forward weights T * alpha per (Gaussian, label slot) of every tile, as records.

    w = T * alpha is the forward weight of ExtrinSplat (CVPR 2026), Sec. 3.3, Eq. (2); its sums
    per label are the per-view terms of Eq. (3). For every (Gaussian, tile) pair of the tiles
    `tiles`, write one record (depth rank, column, sum of w) per label slot of the tile that received weight; column =
    level_offsets[level] + label. The levels from zero_from on leave out their label-0 slots
    (zero_from = L: none left out). Tile t writes its records in increasing rank order from
    rec_start[t] and sets rec_count[t] to their number, or to -1 if they would pass rec_end[t]
    (the tile is then to be run again with more room).
    """
    n_levels = labels.shape[0]
    for i_tile in numba.prange(tiles.shape[0]):
        t = tiles[i_tile]
        px, py, T, e = _tile_state()
        w = np.empty(256, F32)  # weights, written (and read) only over each entry's span
        slot_of_pixel = np.empty((n_levels, 256), np.int64)
        slot_label = np.empty((n_levels, 256), np.int64)
        n_slots = np.empty(n_levels, np.int64)
        _tile_label_slots(labels, t, grid_x, slot_of_pixel, slot_label, n_slots)
        # The tile's slots, level after level (see slot_kind above), and one-hot pixel masks of
        # those summed over their pixels.
        total_slots = n_slots.sum()
        masks = np.zeros((total_slots, 256), F32)
        slot_col = np.empty(total_slots, np.int64)
        slot_kind = np.empty(total_slots, np.int64)
        slot_span = np.empty((total_slots, 2), np.int64)  # pixels [first row, last row + 1) of the slot
        s0 = 0
        for lv in range(n_levels):
            k = n_slots[lv]
            if k == 1:
                slot_col[s0] = level_offsets[lv] + slot_label[lv, 0]
                slot_kind[s0] = LEFT_OUT if _is_left_out(lv, slot_label[lv, 0], zero_from) else WHOLE
                s0 += 1
                continue
            place, has_rest = _tile_slot_order(lv, k, zero_from, slot_label, slot_of_pixel)
            for s in range(k):
                j = s0 + place[s]
                slot_col[j] = level_offsets[lv] + slot_label[lv, s]
                slot_kind[j] = FIRST_PART if place[s] == 0 else PART
                if _is_left_out(lv, slot_label[lv, s], zero_from):
                    slot_kind[j] = LEFT_OUT
                slot_span[j, 0], slot_span[j, 1] = 256, 0
            if has_rest:
                slot_kind[s0 + k - 1] = REST
            for p in range(256):
                s = slot_of_pixel[lv, p]
                if s >= 0:
                    j = s0 + place[s]
                    masks[j, p] = ONE
                    slot_span[j, 0] = min(slot_span[j, 0], (p // 16) * 16)
                    slot_span[j, 1] = max(slot_span[j, 1], (p // 16 + 1) * 16)
            s0 += k
        x0, y0, n_live = _init_tile(t, grid_x, width, height, px, py, T)
        out, end, overflow = rec_start[t], rec_end[t], False
        for j in range(tile_start[t], tile_start[t + 1]):
            if (n_live == 0) | overflow:
                break
            g, p0, p1 = _entry_alphas(j, ids, rows, packed, opacities, px, py, e, params, exact)
            n_live -= _weights_span(p0, p1, T, w, e, params)
            total = _span_sum(w, p0, p1)
            if total == ZERO:
                continue
            level_sum = ZERO  # of the level's PART slots so far
            for s in range(total_slots):
                kind = slot_kind[s]
                if kind == LEFT_OUT:
                    continue
                acc = total
                if kind == REST:
                    acc = total - level_sum
                if (kind == PART) | (kind == FIRST_PART) | ((kind == REST) & (acc < total * REST_MIN_FRACTION)):
                    # only the rows that both the Gaussian and the slot's pixels reach
                    q0, q1 = max(p0, slot_span[s, 0]), min(p1, slot_span[s, 1])
                    acc = _span_masked_sum(masks, s, w, q0, q1) if q1 > q0 else ZERO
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


# -- label images (for synthetic scenes and visual checks) -----------------------------------


@numba.njit(parallel=True, cache=True, fastmath=FMA)
def _label_render_kernel(
    tile_start, ids, rows, order, grid_x, width, height, gaussian_labels, packed, opacities,
    params, exact, out_labels, out_weights, out_alpha,
):  # fmt: skip
    """Per pixel and level, the label of the largest summed forward weight.

    Per level, per pixel: the label with the largest summed w = T * alpha (ExtrinSplat (CVPR 2026),
    Sec. 3.3, Eq. (2)) among the Gaussians' labels (gaussian_labels (L,N)); ties go to the label met
    first front to back.
    """
    n_tiles = tile_start.shape[0] - 1
    n_levels = gaussian_labels.shape[0]
    for t in numba.prange(n_tiles):
        px, py, T, e = _tile_state()
        w = np.empty(256, F32)  # weights, written (and read) only over each entry's span
        start, stop = tile_start[t], tile_start[t + 1]
        # Slots of the distinct labels of this tile's Gaussians, per level.
        entry_slot = np.empty((n_levels, stop - start), np.int64)
        slot_label = np.empty((n_levels, max(stop - start, 1)), np.int64)
        n_slots = np.zeros(n_levels, np.int64)
        for lv in range(n_levels):
            for j in range(start, stop):
                k = gaussian_labels[lv, order[ids[j]]]
                s = 0
                while s < n_slots[lv] and slot_label[lv, s] != k:
                    s += 1
                if s == n_slots[lv]:
                    slot_label[lv, s] = k
                    n_slots[lv] += 1
                entry_slot[lv, j - start] = s
        acc = np.zeros((n_levels, max(n_slots.max(), 1), 256), F32)
        x0, y0, n_live = _init_tile(t, grid_x, width, height, px, py, T)
        for j in range(start, stop):
            if n_live == 0:
                break
            g, p0, p1 = _entry_alphas(j, ids, rows, packed, opacities, px, py, e, params, exact)
            n_live -= _weights_span(p0, p1, T, w, e, params)
            for lv in range(n_levels):
                s = entry_slot[lv, j - start]
                for p in range(p0, p1):
                    acc[lv, s, p] += w[p]
        for p in range(256):
            y, x = y0 + p // 16, x0 + p % 16
            if y >= height or x >= width:
                continue
            out_alpha[y, x] = ONE - abs(T[p])
            for lv in range(n_levels):
                best_s, best_w = -1, ZERO
                for s in range(n_slots[lv]):
                    if acc[lv, s, p] > best_w:
                        best_s, best_w = s, acc[lv, s, p]
                out_labels[lv, y, x] = slot_label[lv, best_s] if best_s >= 0 else 0
                out_weights[lv, y, x] = best_w
