"""Cleaning up a selection of Gaussians: ids in, ids out (grow, shrink, outliers, components, crop).

A selection is a set of Gaussian ids (an index array, as a query returns, or a boolean mask of
length N); every function here returns new sorted ids and leaves the scene unchanged.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from extrinsplat.grouping.refine import default_radius, keep_components, outlier_mask
from extrinsplat.io.gaussians import Gaussians

__all__ = ["crop_box", "drop_outliers", "grow", "largest_component", "selection_center", "selection_ids", "shrink"]


def selection_ids(g: Gaussians, ids) -> np.ndarray:
    """The selection as sorted unique Gaussian ids.

    Parameters
    ----------
    g : Gaussians
        The scene, N Gaussians.
    ids : array_like
        The selection: (n,) integer Gaussian ids in 0..N-1, or an (N,) boolean mask.

    Returns
    -------
    numpy.ndarray
        (n,) int64 sorted unique ids.

    Raises
    ------
    ValueError
        For ids outside 0..N-1, non-integer ids, a non-1-D array or a mask of the wrong length.
    """
    ids = np.asarray(ids)
    n = len(g)
    if ids.dtype == bool:
        if ids.shape != (n,):
            raise ValueError(f"selection mask must have shape ({n},), got {ids.shape}")
        return np.flatnonzero(ids).astype(np.int64)
    if ids.ndim != 1:
        raise ValueError(f"selection ids must be a 1-D array, got shape {ids.shape}")
    if ids.size == 0:
        return np.zeros(0, np.int64)
    if not np.issubdtype(ids.dtype, np.integer):
        raise ValueError(f"selection ids must be integers, got {ids.dtype}")
    ids = ids.astype(np.int64)
    if ids.size > 1 and not np.all(ids[1:] > ids[:-1]):  # query answers are sorted already
        ids = np.unique(ids)
    if ids[0] < 0 or ids[-1] >= n:
        raise ValueError(f"selection ids must be in 0..{n - 1}, got range [{ids[0]}, {ids[-1]}]")
    return ids


def grow(g: Gaussians, ids, radius: float) -> np.ndarray:
    """The selection grown by every Gaussian whose centre lies within `radius` of a selected one.

    Parameters
    ----------
    g : Gaussians
        The scene, N Gaussians.
    ids : array_like
        The selection (ids or an (N,) bool mask, see `selection_ids`).
    radius : float
        Distance between centres, scene units, >= 0.

    Returns
    -------
    numpy.ndarray
        (m,) int64 sorted ids, a superset of the selection.

    Raises
    ------
    ValueError
        For a negative radius or a bad selection.
    """
    ids = selection_ids(g, ids)
    if radius < 0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    if len(ids) == 0:
        return ids
    means = np.asarray(g.means, np.float64)
    near = cKDTree(means).query_ball_point(means[ids], radius, return_sorted=False)
    return np.unique(np.concatenate([ids] + [np.asarray(n, np.int64) for n in near]))


def shrink(g: Gaussians, ids, radius: float) -> np.ndarray:
    """The selection less every member with an unselected Gaussian's centre within `radius`.

    A 3D erosion: the selection's boundary layer goes, its interior stays.

    Parameters
    ----------
    g : Gaussians
        The scene, N Gaussians.
    ids : array_like
        The selection (see `selection_ids`).
    radius : float
        Distance between centres, scene units, >= 0.

    Returns
    -------
    numpy.ndarray
        (m,) int64 sorted ids, a subset of the selection.

    Raises
    ------
    ValueError
        For a negative radius or a bad selection.
    """
    ids = selection_ids(g, ids)
    if radius < 0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    others = np.setdiff1d(np.arange(len(g)), ids)
    if len(ids) == 0 or len(others) == 0:
        return ids
    means = np.asarray(g.means, np.float64)
    d, _ = cKDTree(means[others]).query(means[ids], 1, distance_upper_bound=radius)
    return ids[~(d <= radius)]


def drop_outliers(g: Gaussians, ids, k: int = 8, std_ratio: float = 3.0) -> np.ndarray:
    """The selection less its statistical outliers (`grouping.refine.outlier_mask` on the centres).

    Parameters
    ----------
    g : Gaussians
        The scene, N Gaussians.
    ids : array_like
        The selection (see `selection_ids`).
    k : int, optional
        Neighbours per Gaussian.
    std_ratio : float, optional
        Robust standard deviations above the median mean neighbour distance that make an outlier.

    Returns
    -------
    numpy.ndarray
        (m,) int64 sorted ids.
    """
    ids = selection_ids(g, ids)
    return ids[~outlier_mask(np.asarray(g.means, np.float64)[ids], k, std_ratio)]


def largest_component(g: Gaussians, ids, radius: float | None = None) -> np.ndarray:
    """The selection's largest 3D connected component (centres within `radius` are neighbours).

    Parameters
    ----------
    g : Gaussians
        The scene, N Gaussians.
    ids : array_like
        The selection (see `selection_ids`).
    radius : float, optional
        Neighbourhood radius, scene units; default `grouping.refine.default_radius` (2.5 x the
        median distance of a member to its 8th nearest fellow member).

    Returns
    -------
    numpy.ndarray
        (m,) int64 sorted ids.
    """
    ids = selection_ids(g, ids)
    if len(ids) < 2:
        return ids
    pts = np.asarray(g.means, np.float64)[ids]
    return ids[keep_components(pts, default_radius(pts) if radius is None else float(radius))]


def crop_box(g: Gaussians, ids, lo, hi) -> np.ndarray:
    """The selected Gaussians whose centre lies in the axis-aligned box [lo, hi] (world units).

    Parameters
    ----------
    g : Gaussians
        The scene, N Gaussians.
    ids : array_like
        The selection (see `selection_ids`).
    lo, hi : array_like
        (3,) float box corners.

    Returns
    -------
    numpy.ndarray
        (m,) int64 sorted ids.

    Raises
    ------
    ValueError
        For corners that are not 3 finite numbers or lo > hi.
    """
    ids = selection_ids(g, ids)
    lo, hi = _vector3(lo, "lo"), _vector3(hi, "hi")
    if np.any(lo > hi):
        raise ValueError(f"crop box corners must have lo <= hi, got {lo.tolist()} and {hi.tolist()}")
    p = np.asarray(g.means, np.float64)[ids]
    return ids[np.all((p >= lo) & (p <= hi), axis=1)]


def selection_center(g: Gaussians, ids, method: str = "opacity_mean") -> np.ndarray:
    """The centre of a selection.

    Parameters
    ----------
    g : Gaussians
        The scene, N Gaussians.
    ids : array_like
        The selection: (n,) integer Gaussian ids in 0..N-1, or an (N,) boolean mask.
    method : {"opacity_mean", "bbox"}, optional
        "opacity_mean": the mean of the selected means weighted by opacity (the plain mean when
        every selected opacity is 0); "bbox": the centre of their axis-aligned bounding box.

    Returns
    -------
    numpy.ndarray
        (3,) float64 centre, in world units.

    Raises
    ------
    ValueError
        For an empty selection or an unknown method.
    """
    ids = selection_ids(g, ids)
    if ids.size == 0:
        raise ValueError("selection_center: the selection is empty")
    means = g.means[ids].astype(np.float64)
    if method == "bbox":
        return (means.min(axis=0) + means.max(axis=0)) / 2
    if method != "opacity_mean":
        raise ValueError(f"selection_center: method must be 'opacity_mean' or 'bbox', got {method!r}")
    weights = g.opacities[ids].astype(np.float64)
    if weights.sum() <= 0:
        return means.mean(axis=0)
    return weights @ means / weights.sum()


def _vector3(v, name: str) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    if v.shape != (3,) or not np.isfinite(v).all():
        raise ValueError(f"{name} must be 3 finite numbers, got {v!r}")
    return v
