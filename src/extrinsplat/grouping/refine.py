"""3D post-processing of an object group: spatial coherence, outliers, margin and size rules.

A step beyond ExtrinSplat (CVPR 2026), Sec. 3.3, whose group is F = {W1 > W0} less the neutral
points, decided per Gaussian with no regard to where the Gaussians lie. A group lifted from
imperfect masks also takes in Gaussians of what lies behind or under the object: background
Gaussians seen through the object in the views used, and stray ones far from it. These rules
act on a group's member ids and are all optional (the paper's group is what they get when off):

* ``margin``: keep members whose (W1 - W0) / (W1 + W0) >= margin (the paper: > 0);
* ``components``: connected components of the members over their centres' neighbourhoods
  (two members are neighbours when their centres lie within ``radius``); the largest component
  is kept, with any component at least ``min_fraction`` of its size;
* ``outliers``: statistical outlier removal: a member whose mean distance to its k nearest
  fellow members exceeds the median of that distance by more than ``std_ratio`` robust
  standard deviations (1.4826 MAD) is dropped;
* ``max_scale``: members whose largest axis (3 sigma) exceeds this many times the group's
  median largest axis are dropped (huge background Gaussians seen through the object).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from extrinsplat.io.gaussians import Gaussians
from extrinsplat.raster import INRIA, RasterSettings, contributions

__all__ = [
    "component_labels",
    "default_radius",
    "keep_components",
    "outlier_mask",
    "refine_group",
    "remnants",
    "scale_outliers",
    "visibility_votes",
]


def _ids(ids, n: int | None = None) -> np.ndarray:
    """Sorted unique int64 ids from ids or an (N,) bool mask (checked against n when given)."""
    ids = np.asarray(ids)
    if ids.dtype == bool:
        if n is not None and ids.shape != (n,):
            raise ValueError(f"a bool selection must have one entry per Gaussian ({n}), got {ids.shape}")
        return np.flatnonzero(ids).astype(np.int64)
    return np.unique(ids.astype(np.int64))


def default_radius(points: np.ndarray, k: int = 8, factor: float = 2.5) -> float:
    """A neighbourhood radius for `component_labels`: factor x the median k-th neighbour distance.

    Parameters
    ----------
    points : numpy.ndarray
        (n, 3) float centres, scene units.
    k : int, optional
        Which neighbour.
    factor : float, optional
        Multiple of the median distance.

    Returns
    -------
    float
        The radius, scene units (0 for fewer than 2 points).
    """
    points = np.asarray(points, np.float64)
    if len(points) < 2:
        return 0.0
    k = min(k, len(points) - 1)
    d, _ = cKDTree(points).query(points, k + 1)
    return float(factor * np.median(d[:, k]))


def component_labels(points: np.ndarray, radius: float) -> np.ndarray:
    """Connected components of points, two being neighbours when within `radius`.

    Parameters
    ----------
    points : numpy.ndarray
        (n, 3) float centres.
    radius : float
        Neighbourhood radius, same units.

    Returns
    -------
    numpy.ndarray
        (n,) int64 component labels, 0 the largest component, then by decreasing size.
    """
    points = np.asarray(points, np.float64)
    n = len(points)
    if n == 0:
        return np.zeros(0, np.int64)
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    graph = sp.coo_matrix((np.ones(len(pairs), bool), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, lab = connected_components(graph, directed=False)
    sizes = np.bincount(lab)
    rank = np.empty_like(sizes)
    rank[np.argsort(-sizes, kind="stable")] = np.arange(len(sizes))
    return rank[lab].astype(np.int64)


def keep_components(points: np.ndarray, radius: float, min_fraction: float = 1.0) -> np.ndarray:
    """Which points lie in the largest component, or in one of at least min_fraction its size.

    Parameters
    ----------
    points : numpy.ndarray
        (n, 3) float centres.
    radius : float
        Neighbourhood radius (see `component_labels`).
    min_fraction : float, optional
        Components of at least this fraction of the largest one's size are kept too (1: the
        largest only).

    Returns
    -------
    numpy.ndarray
        (n,) bool.
    """
    lab = component_labels(points, radius)
    if len(lab) == 0:
        return np.zeros(0, bool)
    sizes = np.bincount(lab)
    return sizes[lab] >= min(1.0, min_fraction) * sizes[0] if min_fraction < 1 else lab == 0


def outlier_mask(points: np.ndarray, k: int = 8, std_ratio: float = 3.0) -> np.ndarray:
    """Statistical outliers: mean distance to the k nearest neighbours far above the others'.

    Parameters
    ----------
    points : numpy.ndarray
        (n, 3) float centres.
    k : int, optional
        Neighbours per point.
    std_ratio : float, optional
        A point is an outlier when its mean distance exceeds the median by more than std_ratio
        robust standard deviations (1.4826 x the median absolute deviation).

    Returns
    -------
    numpy.ndarray
        (n,) bool, True = outlier.
    """
    points = np.asarray(points, np.float64)
    if len(points) <= 2:
        return np.zeros(len(points), bool)
    k = min(k, len(points) - 1)
    d, _ = cKDTree(points).query(points, k + 1)
    mean = d[:, 1:].mean(1)
    med = np.median(mean)
    mad = 1.4826 * np.median(np.abs(mean - med))
    return mean > med + std_ratio * max(mad, 1e-12)


def scale_outliers(g: Gaussians, ids, max_scale: float = 8.0) -> np.ndarray:
    """Members far larger than the group's typical member.

    Parameters
    ----------
    g : Gaussians
        The scene.
    ids : array_like
        (n,) int member ids.
    max_scale : float, optional
        Threshold, as a multiple of the median largest axis of the members.

    Returns
    -------
    numpy.ndarray
        (n,) bool over the sorted unique ids, True = too large.
    """
    ids = _ids(ids)
    if len(ids) == 0:
        return np.zeros(0, bool)
    axis = np.asarray(g.scales, np.float64)[ids].max(1)
    return axis > max_scale * np.median(axis)


def refine_group(
    g: Gaussians,
    ids,
    *,
    margins=None,
    margin: float | None = None,
    components: bool = False,
    radius: float | None = None,
    min_fraction: float = 1.0,
    outliers: bool = False,
    k: int = 8,
    std_ratio: float = 3.0,
    max_scale: float | None = None,
) -> np.ndarray:
    """A group's members after the rules of the module docstring (each off by default).

    Order: margin, size, outliers, components.

    Parameters
    ----------
    g : Gaussians
        The scene, N Gaussians.
    ids : array_like
        (n,) int member ids (or an (N,) bool mask).
    margins : array_like, optional
        (n,) float (W1 - W0) / (W1 + W0) of each member, aligned with the sorted unique ids
        (``ObjectGroups.diagnostics["member_margin"]`` for a row); required with `margin`.
    margin : float, optional
        Keep members of margin >= this.
    components : bool, optional
        Keep the largest 3D component (and those of min_fraction its size).
    radius : float, optional
        Neighbourhood radius of the components, scene units; default `default_radius`.
    min_fraction : float, optional
        See `keep_components`.
    outliers : bool, optional
        Drop statistical outliers (`outlier_mask` with k, std_ratio).
    k : int, optional
        Neighbours of the outlier test.
    std_ratio : float, optional
        Threshold of the outlier test.
    max_scale : float, optional
        Drop members larger than this multiple of the median (`scale_outliers`).

    Returns
    -------
    numpy.ndarray
        (m,) int64 sorted member ids, m <= n.

    Raises
    ------
    ValueError
        For `margin` without `margins`, or margins not one per member.
    """
    ids = _ids(ids)
    keep = np.ones(len(ids), bool)
    if margin is not None:
        if margins is None:
            raise ValueError("margin needs the members' margins (ObjectGroups.diagnostics['member_margin'])")
        margins = np.asarray(margins, np.float64).ravel()
        if margins.shape != (len(ids),):
            raise ValueError(f"margins must be one per member ({len(ids)}), got {margins.shape}")
        keep &= margins >= margin
    if max_scale is not None:
        keep &= ~scale_outliers(g, ids, max_scale)
    means = np.asarray(g.means, np.float64)
    if outliers and keep.sum() > 2:
        idx = np.flatnonzero(keep)
        keep[idx[outlier_mask(means[ids[idx]], k, std_ratio)]] = False
    if components and keep.sum() > 1:
        idx = np.flatnonzero(keep)
        pts = means[ids[idx]]
        r = default_radius(pts) if radius is None else float(radius)
        keep[idx[~keep_components(pts, r, min_fraction)]] = False
    return ids[keep]


def visibility_votes(
    g: Gaussians, cams, masks: dict, ids, depths: dict, rel_tol: float = 0.05
) -> tuple[np.ndarray, np.ndarray]:
    """Per member, in how many mask views its centre is seen (unoccluded) inside and outside the mask.

    A member is seen in a view when its centre projects into the image, in front of the camera,
    no deeper than the rendered depth there by more than rel_tol of it. W1 > W0 counts weight,
    so a background Gaussian seen faintly through the object in many views can win; these
    votes count only the views where it is actually visible (a per-Gaussian,
    visibility-normalised vote).

    Parameters
    ----------
    g : Gaussians
        The scene.
    cams : sequence of Camera
        All cameras (indexed by the keys of masks).
    masks : dict of int to numpy.ndarray
        {view index: (H, W) bool mask of the object}.
    ids : array_like
        (n,) int member ids.
    depths : dict of int to numpy.ndarray
        {view index: (H, W) rendered expected depth of the whole scene} (RenderResult.depth).
    rel_tol : float, optional
        Relative depth tolerance.

    Returns
    -------
    inside, outside : numpy.ndarray
        (n,) int64 vote counts over the sorted unique ids.
    """
    ids = _ids(ids)
    pts = np.asarray(g.means, np.float64)[ids]
    inside, outside = np.zeros(len(ids), np.int64), np.zeros(len(ids), np.int64)
    for v, mask in masks.items():
        cam, depth = cams[v], depths[v]
        uv, z = cam.project(pts)
        h, w = mask.shape
        with np.errstate(invalid="ignore"):
            x, y = np.floor(uv[:, 0]), np.floor(uv[:, 1])
            ok = (z > 0) & (x >= 0) & (x < w) & (y >= 0) & (y < h)
        xi, yi = x[ok].astype(np.int64), y[ok].astype(np.int64)
        d = depth[yi, xi]
        seen = np.zeros(len(ids), bool)
        seen[ok] = (d > 0) & (z[ok] <= d * (1 + rel_tol))
        m = np.zeros(len(ids), bool)
        m[ok] = mask[yi, xi]
        inside += seen & m
        outside += seen & ~m
    return inside, outside


def mask_weights(g: Gaussians, cams, masks: dict, settings: RasterSettings = INRIA) -> tuple[np.ndarray, np.ndarray]:
    """Every Gaussian's forward weight inside and outside an object's masks, summed over the views.

    W1 and W0 of ExtrinSplat (CVPR 2026), Sec. 3.3, Eq. (3), for all N Gaussians (one
    contributions pass per view), not only for the members a lift keeps.

    Parameters
    ----------
    g : Gaussians
        The scene, N Gaussians.
    cams : sequence of Camera
        All cameras (indexed by the keys of masks).
    masks : dict of int to numpy.ndarray
        {view index: (H, W) bool mask of the object}.
    settings : RasterSettings, optional
        Rasterizer conventions.

    Returns
    -------
    w1, w0 : numpy.ndarray
        (N,) float64 sums of T * alpha over the pixels inside and outside the masks.
    """
    w1, total = np.zeros(len(g)), np.zeros(len(g))
    for v, mask in masks.items():
        c = contributions(g, cams[v], np.asarray(mask).astype(np.int32), settings)
        total += np.asarray(c.total, np.float64)
        if c.weights.shape[1] > 1:
            w1 += np.asarray(c.weights.tocsc()[:, 1].todense(), np.float64).ravel()
    return w1, np.maximum(total - w1, 0.0)


def remnants(
    g: Gaussians,
    cams,
    masks: dict,
    ids,
    share: float = 0.3,
    radius: float | None = None,
    settings: RasterSettings = INRIA,
) -> np.ndarray:
    """Unselected Gaussians next to a selection that put a good share of their weight inside its masks.

    W1 > W0 (Sec. 3.3, Eq. (3)) leaves out the Gaussians that fall inside the object's masks a
    little less than half of the time: small ones on its edge, its colours on its far side.
    Removing the object without them leaves a ghost of it in views the masks never covered.
    These are the Gaussians, not selected, with W1 >= share * (W1 + W0) over the masks and a
    centre within `radius` of a selected centre: what to remove along with the selection.

    Parameters
    ----------
    g : Gaussians
        The scene, N Gaussians.
    cams : sequence of Camera
        All cameras (indexed by the keys of masks).
    masks : dict of int to numpy.ndarray
        {view index: (H, W) bool mask of the object}, e.g. ``PromptedSelection.masks``.
    ids : array_like
        (n,) int selected Gaussian ids (or an (N,) bool mask).
    share : float, optional
        Least share of a Gaussian's weight inside the masks, in (0, 1).
    radius : float, optional
        Greatest distance to a selected centre, scene units; default six times the selection's
        median 8th-neighbour distance.
    settings : RasterSettings, optional
        Rasterizer conventions.

    Returns
    -------
    numpy.ndarray
        (m,) int64 sorted ids, none of them selected.

    Raises
    ------
    ValueError
        For a share outside (0, 1).
    """
    if not 0.0 < share < 1.0:
        raise ValueError(f"share must be in (0, 1), got {share}")
    ids = _ids(ids)
    if len(ids) == 0 or not masks:
        return np.zeros(0, np.int64)
    w1, w0 = mask_weights(g, cams, masks, settings)
    total = w1 + w0
    means = np.asarray(g.means, np.float64)
    tree = cKDTree(means[ids])
    if radius is None:
        k = min(8, len(ids) - 1)
        radius = 6.0 * float(np.median(tree.query(means[ids], k + 1)[0][:, k])) if k > 0 else 0.0
    near = tree.query(means, 1, distance_upper_bound=radius)[0] <= radius
    out = (total > 0) & (w1 >= share * total) & near
    out[ids] = False
    return np.flatnonzero(out).astype(np.int64)
