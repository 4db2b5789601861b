"""A selection's members decided jointly in 3D: a graph cut over the Gaussians' neighbourhoods.

A step beyond ExtrinSplat (CVPR 2026), Sec. 3.3, Eq. (3), where every Gaussian is kept or
dropped alone (F = {W1 > W0}). The errors of a lifted selection come in clusters (the haze
behind an object, a side of it the masks miss), so here the labels x_i in {0, 1} of the
Gaussians near the selection minimise the energy of a binary Markov random field

    E(x) = sum_i u_i (1 - x_i) [u_i > 0] + |u_i| x_i [u_i < 0]  +  lam * sum_(i,j) w_ij [x_i != x_j]

whose unary evidence u_i is the Gaussian's margin (W1 - W0) / (W1 + W0) over the object's
masks, blended with its visibility vote (seen inside minus outside over seen), scaled by its
confidence c_i = total / (total + median total) (how much weight the masks give it at all),
less bias (1 - c_i): a Gaussian the views barely see leans out and is kept only where
well-seen neighbours hold it (the sparse strays seen only through an object go, the object's
hidden interior stays). The pairwise weights w_ij live on
a k-nearest-neighbour graph of the centres, scale-aware: w_ij = exp(-d_ij^2 / (2 (reach
(e_i + e_j))^2)) with e the Gaussian's largest standard deviation, so that two large surface
Gaussians whose centres lie far apart but whose bodies touch are neighbours, times a colour
term exp(-|c_i - c_j|^2 / (2 sigma_c^2)) over the SH DC colours. The energy is submodular and
minimised exactly by one s-t minimum cut (`min_cut_labels`, scipy's maximum flow on integer
capacities). `smooth_shares` is the cheaper alternative: the share W1 / (W1 + W0) averaged
over the same neighbourhoods before it is thresholded at one half.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order, maximum_flow
from scipy.spatial import cKDTree

from extrinsplat.grouping.refine import _ids, mask_weights
from extrinsplat.io.gaussians import SH_C0, Gaussians
from extrinsplat.raster import INRIA, RasterSettings

__all__ = [
    "coherent_selection",
    "min_cut_labels",
    "neighbour_graph",
    "selection_evidence",
    "smooth_shares",
]

# max-flow capacities are integers: the energy's terms are scaled by this and rounded
_CAPACITY_SCALE = 10_000


def neighbour_graph(
    g: Gaussians, nodes, k: int = 8, reach: float = 1.5, sigma_color: float | None = 0.15
) -> sp.csr_matrix:
    """Symmetric scale-aware k-nearest-neighbour weights between Gaussians.

    Each node is joined to its k nearest centres among the nodes; an edge weighs
    exp(-d^2 / (2 (reach (e_i + e_j))^2)) with d the centres' distance and e a Gaussian's
    largest standard deviation (large surface Gaussians far from the others' centres still
    touch them), times exp(-|c_i - c_j|^2 / (2 sigma_color^2)) over the SH DC colours (RGB in
    [0, 1]). The weight of a pair is the larger of its two directions.

    Parameters
    ----------
    g : Gaussians
        The scene, N Gaussians.
    nodes : array_like
        (n,) int Gaussian ids, the graph's nodes in this order.
    k : int, optional
        Neighbours per node.
    reach : float, optional
        Distance scale, in multiples of the sum of the two extents.
    sigma_color : float or None, optional
        Colour scale; None: no colour term.

    Returns
    -------
    scipy.sparse.csr_matrix
        (n, n) float64 symmetric weights in (0, 1], zero diagonal.

    Raises
    ------
    ValueError
        For k < 1 or reach <= 0.
    """
    if k < 1 or not reach > 0:
        raise ValueError(f"k must be >= 1 and reach > 0, got k={k}, reach={reach}")
    nodes = np.asarray(nodes, np.int64)
    n = len(nodes)
    if n < 2:
        return sp.csr_matrix((n, n))
    pts = np.asarray(g.means, np.float64)[nodes]
    ext = np.asarray(g.scales, np.float64)[nodes].max(axis=1)
    kk = min(k, n - 1)
    d, j = cKDTree(pts).query(pts, kk + 1)
    d, j = d[:, 1:].ravel(), j[:, 1:].ravel()
    i = np.repeat(np.arange(n), kk)
    scale = reach * (ext[i] + ext[j])
    w = np.exp(-0.5 * (d / np.maximum(scale, 1e-12)) ** 2)
    if sigma_color is not None:
        rgb = 0.5 + SH_C0 * np.asarray(g.sh, np.float64)[nodes, 0, :3]
        w *= np.exp(-0.5 * np.sum((rgb[i] - rgb[j]) ** 2, axis=1) / sigma_color**2)
    a = sp.csr_matrix((w, (i, j)), shape=(n, n))
    return a.maximum(a.T).tocsr()


def min_cut_labels(unary: np.ndarray, pairwise: sp.spmatrix, lam: float) -> np.ndarray:
    """The labels minimising a binary MRF energy, exactly, by one s-t minimum cut.

    E(x) = sum_i max(u_i, 0) (1 - x_i) + max(-u_i, 0) x_i + lam sum_(i<j) w_ij [x_i != x_j]:
    a positive u_i is the cost of labelling node i 0, a negative one of labelling it 1.
    Capacities are scaled to integers (scipy's maximum flow, Dinic's method); ties go to 0.

    Parameters
    ----------
    unary : numpy.ndarray
        (n,) float evidence for label 1.
    pairwise : scipy.sparse.spmatrix
        (n, n) symmetric non-negative weights w_ij.
    lam : float
        Weight of the pairwise term, >= 0.

    Returns
    -------
    numpy.ndarray
        (n,) bool labels (True = 1).

    Raises
    ------
    ValueError
        For a negative lam or weights of another shape.
    """
    u = np.asarray(unary, np.float64).ravel()
    n = len(u)
    if lam < 0:
        raise ValueError(f"lam must be >= 0, got {lam}")
    if pairwise.shape != (n, n):
        raise ValueError(f"pairwise must be ({n}, {n}), got {pairwise.shape}")
    if n == 0:
        return np.zeros(0, bool)
    s, t = n, n + 1
    p = sp.triu(pairwise, k=1).tocoo()
    cap_p = np.round(lam * p.data * _CAPACITY_SCALE).astype(np.int64)
    keep = cap_p > 0
    pi, pj, cap_p = p.row[keep], p.col[keep], cap_p[keep]
    cap_u = np.round(np.abs(u) * _CAPACITY_SCALE).astype(np.int64)
    pos, neg = (u > 0) & (cap_u > 0), (u < 0) & (cap_u > 0)
    rows = np.concatenate([pi, pj, np.full(pos.sum(), s), np.flatnonzero(neg)])
    cols = np.concatenate([pj, pi, np.flatnonzero(pos), np.full(neg.sum(), t)])
    caps = np.concatenate([cap_p, cap_p, cap_u[pos], cap_u[neg]])
    if caps.size and caps.max() >= 2**31:
        raise ValueError("the energy's terms are too large for integer capacities: lower lam")
    graph = sp.csr_matrix((caps.astype(np.int32), (rows, cols)), shape=(n + 2, n + 2))
    graph.sum_duplicates()
    flow = maximum_flow(graph, s, t, method="dinic").flow
    residual = (graph.astype(np.int64) - flow.astype(np.int64)).tocsr()
    residual.data = (residual.data > 0).astype(np.int8)
    residual.eliminate_zeros()
    reached = breadth_first_order(residual, s, directed=True, return_predecessors=False)
    labels = np.zeros(n + 2, bool)
    labels[reached] = True
    return labels[:n]


def smooth_shares(shares: np.ndarray, pairwise: sp.spmatrix, confidence=None, mix: float = 0.5, steps: int = 3):
    """A per-node share averaged over its neighbours: label smoothing before the threshold.

    Each step sets p <- (1 - mix) p0 + mix (W (c p)) / (W c), with W the pairwise weights, c
    the nodes' confidences and p0 the shares given; a node without neighbours keeps p0.

    Parameters
    ----------
    shares : numpy.ndarray
        (n,) float shares in [0, 1], e.g. W1 / (W1 + W0).
    pairwise : scipy.sparse.spmatrix
        (n, n) non-negative weights.
    confidence : numpy.ndarray, optional
        (n,) float >= 0 weights of the nodes as neighbours (default 1).
    mix : float, optional
        Share of the neighbours' mean, in [0, 1].
    steps : int, optional
        Number of steps.

    Returns
    -------
    numpy.ndarray
        (n,) float64 smoothed shares.

    Raises
    ------
    ValueError
        For mix outside [0, 1] or negative steps.
    """
    if not 0 <= mix <= 1 or steps < 0:
        raise ValueError(f"mix must be in [0, 1] and steps >= 0, got mix={mix}, steps={steps}")
    p0 = np.asarray(shares, np.float64).ravel()
    c = np.ones_like(p0) if confidence is None else np.asarray(confidence, np.float64).ravel()
    w = sp.csr_matrix(pairwise)
    norm = w @ c
    has = norm > 0
    p = p0.copy()
    for _ in range(steps):
        mean = np.where(has, (w @ (c * p)) / np.where(has, norm, 1.0), p0)
        p = np.where(has, (1 - mix) * p0 + mix * mean, p0)
    return p


def selection_evidence(
    w1,
    w0,
    ids,
    inside=None,
    outside=None,
    vote: float = 0.5,
    floor: float = 0.0,
    prior: float = 1.0,
    bias: float = 0.1,
):
    """Candidate nodes and their unary evidence for a selection's graph cut.

    Candidates are the Gaussians with at least ``floor`` of their weight inside the masks, and
    the members. The evidence is (1 - vote) m + vote v, with m = (W1 - W0) / (W1 + W0) and v =
    (seen inside - seen outside) / (seen inside + seen outside + 1) for members (0 for others,
    whose visibility was not counted), times the confidence total / (total + prior * median
    total) (1 with prior 0), less bias (1 - confidence): a Gaussian the views barely see is
    kept only where its neighbours hold it.

    Parameters
    ----------
    w1, w0 : numpy.ndarray
        (N,) float weights inside and outside the masks (`mask_weights`).
    ids : numpy.ndarray
        (n,) int sorted member ids.
    inside, outside : numpy.ndarray, optional
        (n,) int visibility votes of the members (`grouping.refine.visibility_votes`).
    vote : float, optional
        Share of the visibility vote in the evidence, in [0, 1].
    floor : float, optional
        Least share W1 / (W1 + W0) of a candidate that is not a member.
    prior : float, optional
        Weight, in multiples of the candidates' median total weight, at which a Gaussian's
        evidence counts half: the less the views see of it, the more its neighbours decide.
    bias : float, optional
        Evidence against a Gaussian the views do not see, >= 0.

    Returns
    -------
    nodes : numpy.ndarray
        (c,) int64 sorted candidate ids.
    unary : numpy.ndarray
        (c,) float64 evidence in [-1, 1].
    confidence : numpy.ndarray
        (c,) float64 in [0, 1).
    """
    w1, w0 = np.asarray(w1, np.float64), np.asarray(w0, np.float64)
    total = w1 + w0
    share = np.where(total > 0, w1 / np.maximum(total, 1e-300), 0.0)
    cand = (total > 0) & (share >= floor)
    cand[ids] = True
    nodes = np.flatnonzero(cand).astype(np.int64)
    t = total[nodes]
    margin = np.where(t > 0, (w1[nodes] - w0[nodes]) / np.maximum(t, 1e-300), 0.0)
    vis = np.zeros(len(nodes))
    if inside is not None and outside is not None and vote > 0:
        at = np.searchsorted(nodes, ids)
        vis[at] = (np.asarray(inside) - np.asarray(outside)) / (np.asarray(inside) + np.asarray(outside) + 1.0)
    median = float(np.median(t[t > 0])) if np.any(t > 0) else 1.0
    conf = t / np.maximum(t + prior * median, 1e-300)
    unary = ((1 - vote) * margin + vote * vis) * conf - bias * (1 - conf)
    return nodes, unary, conf


def coherent_selection(
    g: Gaussians,
    cams,
    masks: dict,
    ids,
    lam: float,
    *,
    inside=None,
    outside=None,
    method: str = "cut",
    vote: float = 0.5,
    k: int = 8,
    reach: float = 1.5,
    sigma_color: float | None = 0.15,
    floor: float = 0.0,
    prior: float = 1.0,
    bias: float = 0.1,
    weights=None,
    settings: RasterSettings = INRIA,
) -> np.ndarray:
    """A lifted selection's members decided jointly over their 3D neighbourhoods.

    See the module docstring: candidates and evidence (`selection_evidence`), the scale-aware
    neighbour graph (`neighbour_graph`), then a minimum cut (`min_cut_labels`, method "cut")
    or the smoothed share thresholded at one half (`smooth_shares`, method "smooth", with lam
    as the neighbours' mix). Gaussians that are not candidates stay out.

    Parameters
    ----------
    g : Gaussians
        The scene, N Gaussians.
    cams : sequence of Camera
        All cameras (indexed by the keys of masks).
    masks : dict of int to numpy.ndarray
        {view index: (H, W) bool mask of the object}.
    ids : array_like
        (n,) int member ids of the lifted selection (or an (N,) bool mask).
    lam : float
        Pairwise weight (method "cut", >= 0) or the neighbours' mix (method "smooth", in [0, 1]).
    inside, outside : numpy.ndarray, optional
        (n,) int visibility votes of the members, over the sorted unique ids.
    method : {"cut", "smooth"}, optional
        Minimum cut of the MRF, or label smoothing.
    vote : float, optional
        Share of the visibility vote in the unary evidence.
    k, reach, sigma_color : optional
        The neighbour graph's parameters.
    floor : float, optional
        Least share W1 / (W1 + W0) of a candidate that is not a member.
    prior, bias : float, optional
        See `selection_evidence`.
    weights : tuple of numpy.ndarray, optional
        (w1, w0) from `mask_weights`, when already computed.
    settings : RasterSettings, optional
        Rasterizer conventions.

    Returns
    -------
    numpy.ndarray
        (m,) int64 sorted ids of the new selection.

    Raises
    ------
    ValueError
        For an unknown method.
    """
    if method not in ("cut", "smooth"):
        raise ValueError(f"method must be 'cut' or 'smooth', got {method!r}")
    ids = _ids(ids, len(g))
    if len(ids) == 0:
        return ids
    w1, w0 = mask_weights(g, cams, masks, settings) if weights is None else weights
    nodes, unary, conf = selection_evidence(w1, w0, ids, inside, outside, vote, floor, prior, bias)
    graph = neighbour_graph(g, nodes, k, reach, sigma_color)
    if method == "cut":
        keep = min_cut_labels(unary, graph, lam)
    else:
        keep = smooth_shares(0.5 + 0.5 * (unary + bias * (1 - conf)) / np.maximum(conf, 1e-12), graph, conf, lam) > 0.5
    return nodes[keep]
