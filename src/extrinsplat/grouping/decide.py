"""Decisions of object grouping: F_o, the neutral points C_o and the members G_o = F_o minus C_o.

ExtrinSplat (CVPR 2026), Sec. 3.3. For a candidate pair of a Gaussian g and an object o (its
W1_o(g) of Eq. (3) is > 0, or its centre fell inside o's mask in some view), summed by the pool
(accumulate.py) over the views V_o where o's mask is present:

    S_o(g)  = sum over v in V_o of the total weight of g in v;      W0_o = S_o - W1_o
    F_o     = {g : W1_o(g) > W0_o(g)}                               (hard assignment, F = {W1 > W0})
    H_o(g)  = binary entropy (Eq. (4)) of "g's projected centre lies in o's mask" over the views
              of V_o where the centre falls inside the image
    C_o     = {g : H_o(g) > tau_h and opacity(g) <= tau_alpha}      (neutral points)
    G_o     = F_o minus C_o

Each pair is decided in its own pool slot: the slot's centre-inside count becomes its decision
bits, and a foreground pair's W1 its margin and entropy (_decide). Then two passes over the
Gaussians count and write the members, so that each object's members come out sorted.
"""

from __future__ import annotations

import numba
import numpy as np

NEUTRAL_MODES = ("off", "entropy", "opacity", "both")
NEUTRAL_CODES = {mode: code for code, mode in enumerate(NEUTRAL_MODES)}  # the compiled passes' mode
FMA = {"contract"}  # the S_o sums may fuse t * 1 + s: exact either way
SUM_BLOCK = 1024  # Gaussians per block of the final S_o sum (their entries and slots stay in cache)
# A candidate pair's decision bits, which replace its centre-inside count once it is decided
CANDIDATE, FOREGROUND, NEUTRAL = 1, 2, 4  # W1 > 0; W1 > W0 (F_o); in C_o as well


@numba.njit(cache=True, inline="always")
def _binary_entropy_one(p):
    """H(p) in bits (ExtrinSplat (CVPR 2026), Sec. 3.3, Eq. (4), with p = V_f / V).

    The one definition, compiled, which the grouping's passes inline and binary_entropy runs:
    NumPy's own log2 may differ from it in the last bit, and a decision at tau_h equal to a
    realised entropy would then differ from the reference's.
    """
    return -(p * np.log2(p) + (1.0 - p) * np.log2(1.0 - p)) if 0.0 < p < 1.0 else 0.0


@numba.njit(cache=True)
def _binary_entropy_all(p, out):
    """out[i] = _binary_entropy_one(p[i]) for the 1-D float64 arrays p and out."""
    for i in range(p.shape[0]):
        out[i] = _binary_entropy_one(p[i])


def binary_entropy(p: np.ndarray) -> np.ndarray:
    """Binary entropy H(p) = -p log2 p - (1 - p) log2 (1 - p), in bits.

    The semantic entropy of ExtrinSplat (CVPR 2026), Sec. 3.3, Eq. (4), with p = V_f / V the
    share of views whose label image has a Gaussian's projected centre inside the object's mask.
    The compiled grouping passes use the same definition, bit for bit.

    Parameters
    ----------
    p : array_like of float, any shape
        Probabilities in [0, 1].

    Returns
    -------
    numpy.ndarray, float64, the shape of p
        H(p) in bits, in [0, 1]; 0 at p = 0 and p = 1.
    """
    p = np.asarray(p, np.float64)
    out = np.empty(p.size, np.float64)
    _binary_entropy_all(np.ascontiguousarray(p).reshape(-1), out)
    return out.reshape(p.shape)


def neutral_mask(entropy: np.ndarray, opacity: np.ndarray, tau_h: float, tau_alpha: float, mode: str) -> np.ndarray:
    """Membership of the neutral points C_o, per candidate Gaussian.

    ExtrinSplat (CVPR 2026), Sec. 3.3: a neutral point has an ambiguous label across views
    (entropy H > tau_h, Eq. (4)) and a low opacity (alpha <= tau_alpha); the groups are then
    G_o = F_o minus C_o. The modes other than "both" keep one test only, or none.

    Parameters
    ----------
    entropy : numpy.ndarray, (M,), float
        H_o(g) of each candidate, in bits.
    opacity : numpy.ndarray, (M,), float32
        Its opacity alpha(g) (compared in float32, as the compiled passes compare it).
    tau_h : float
        Entropy threshold, in bits.
    tau_alpha : float
        Opacity threshold.
    mode : {"both", "entropy", "opacity", "off"}
        "both" (the paper): H > tau_h and alpha <= tau_alpha; "entropy": H > tau_h alone;
        "opacity": alpha <= tau_alpha alone; "off": no neutral points.

    Returns
    -------
    numpy.ndarray, (M,), bool
        True for the candidates in C_o.
    """
    if mode == "off":
        return np.zeros(entropy.shape, bool)
    if mode == "entropy":
        return entropy > tau_h
    faint = np.asarray(opacity) <= np.float32(tau_alpha)  # in the opacities' float32, as the compiled pass
    if mode == "opacity":
        return faint
    return (entropy > tau_h) & faint


@numba.njit(cache=True, inline="always")
def _entropy(inside, n_valid):
    """H of Eq. (4) for one candidate's centre labels: p = inside / n_valid (0 without a valid view)."""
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


@numba.njit(cache=True)
def _block_view_lists(view_ids, view_totals, view_centre_in, g0, g1):
    """The entries of Gaussians g0 <= g < g1 in all views, as lists per Gaussian in view order.

    Returns (start, view, total, centre_in): start (g1 - g0 + 1,) int64, Gaussian g0 + k's
    entries being start[k]:start[k + 1]; view int32, total float64 (its total weight in the
    view), centre_in uint8 (its centre inside the image).
    """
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
    """Decide candidate pair e in place from its S_o and its count of views with a valid centre.

    ExtrinSplat (CVPR 2026), Sec. 3.3: the pair is foreground (F = {W1 > W0}, W0 = S_o - W1 of
    Eq. (3)), and a foreground pair neutral (in C_o) by its entropy (Eq. (4)) and opacity.
    flags[e] (the pool's centre-inside count until now) becomes its decision bits, and for a
    foreground pair scores[2 e], scores[2 e + 1] (float32, the bytes of w1[e]) its margin
    (W1 - W0) / (W1 + W0) in (0, 1] and entropy. W1 > W0 is decided in float64 before w1[e] is
    written.
    """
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
def _decide_over_views(
    view_ids,
    view_totals,
    view_centre_in,
    present,
    block_start,
    n_used,
    objects,
    w1,
    flags,
    scores,
    opacities,
    tau_h,
    tau_alpha,
    mode,
    block_size,
):
    """Decide every candidate pair (g, o) in place (_decide): Gaussian g's slots e, objects[e].

    S_o(g) = W1 + W0 of ExtrinSplat (CVPR 2026), Sec. 3.3, Eq. (3) is the sum, in view order, of
    g's totals over the views v where o's mask is present (present (O, V) float32: 1 or 0); the V
    of Eq. (4) is the count of those views that had g's centre inside the image. view_ids[v]
    (ascending), view_totals[v], view_centre_in[v]: the view's visible Gaussians.

    Blocks of block_size Gaussians run in parallel. A block first lists its Gaussians' entries
    per Gaussian (_block_view_lists); then each slot's sum runs down its Gaussian's list in a
    register, four slots at a time (four independent sums on the same loads), the presence a
    factor 1 or 0 instead of a branch: adding t * 0 = 0 leaves a sum as it was, so the sums are
    those of the presence test, in view order.
    """
    n = block_start.shape[0]
    for b in numba.prange((n + block_size - 1) // block_size):
        g0, g1 = b * block_size, min(n, (b + 1) * block_size)
        start, view, total, centre_in = _block_view_lists(view_ids, view_totals, view_centre_in, g0, g1)
        for k in range(g1 - g0):
            j0, j1 = start[k], start[k + 1]
            e, end = block_start[g0 + k], block_start[g0 + k] + n_used[g0 + k]
            opacity = opacities[g0 + k]
            while e + 4 <= end:
                on0, on1, on2, on3 = (
                    present[objects[e]],
                    present[objects[e + 1]],
                    present[objects[e + 2]],
                    present[objects[e + 3]],
                )
                s0 = s1 = s2 = s3 = 0.0
                c0 = c1 = c2 = c3 = 0
                for j in range(j0, j1):
                    v, t, c = view[j], total[j], centre_in[j]
                    s0, s1, s2, s3 = s0 + t * on0[v], s1 + t * on1[v], s2 + t * on2[v], s3 + t * on3[v]
                    c0, c1, c2, c3 = (
                        c0 + c * (on0[v] > 0),
                        c1 + c * (on1[v] > 0),
                        c2 + c * (on2[v] > 0),
                        c3 + c * (on3[v] > 0),
                    )
                _decide(e, s0, c0, w1, flags, scores, opacity, tau_h, tau_alpha, mode)
                _decide(e + 1, s1, c1, w1, flags, scores, opacity, tau_h, tau_alpha, mode)
                _decide(e + 2, s2, c2, w1, flags, scores, opacity, tau_h, tau_alpha, mode)
                _decide(e + 3, s3, c3, w1, flags, scores, opacity, tau_h, tau_alpha, mode)
                e += 4
            while e < end:  # the last slots, one at a time
                on = present[objects[e]]
                s, count = 0.0, 0
                for j in range(j0, j1):
                    s += total[j] * on[view[j]]
                    count += centre_in[j] * (on[view[j]] > 0)
                _decide(e, s, count, w1, flags, scores, opacity, tau_h, tau_alpha, mode)
                e += 1


@numba.njit(parallel=True, cache=True)
def _count_decisions(block_start, n_used, objects, flags, counts):
    """Count the decisions of _decide (flags) per chunk of Gaussians and object into counts.

    counts (4, n_chunks, O), zeroed: per chunk of Gaussians (contiguous, ascending) and object,
    the members G_o, the foreground F_o, the neutral points removed (F_o & C_o) and the
    candidates W1 > 0.
    """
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
    """Write each member (g, o) of G_o = F_o minus C_o at cursor[chunk, o], then advance it.

    Its Gaussian goes into indices, its margin and entropy (scores, as _decide left them) into
    margins and entropies. Chunks are those of _count_decisions, so each object's members come
    out in increasing Gaussian order.
    """
    n_chunks, n = cursor.shape[0], block_start.shape[0]
    for c in numba.prange(n_chunks):
        for g in range(c * n // n_chunks, (c + 1) * n // n_chunks):
            for e in range(block_start[g], block_start[g] + n_used[g]):
                if (flags[e] & (FOREGROUND | NEUTRAL)) == FOREGROUND:  # a member: F_o, not C_o
                    o = objects[e]
                    k = cursor[c, o]
                    indices[k], margins[k], entropies[k] = g, scores[2 * e], scores[2 * e + 1]
                    cursor[c, o] = k + 1
