"""Mask refinement in the propagated views of a prompted selection, and each view's share of a member.

Used by `extrinsplat.masks.prompted.select_by_prompt` between its rounds: the growth band of
GrabCut (`band_region`), small holes filled (`fill_small_holes`), the scene's rendered depth as a
bound on a propagated mask (`object_depth_range`, `depth_clip`), and a check of each propagated
mask against the consensus of all views (`silhouette_ious`, `disagreeing_views`): one wrong mask
(a segmenter's spill onto a neighbour) shows as a view whose mask the lifted selection does not
reproduce there; and the choice of the views to propagate into by the directions they see the
object from (`spread_views`).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

__all__ = [
    "band_region",
    "behind_votes",
    "depth_clip",
    "disagreeing_views",
    "fill_small_holes",
    "object_depth_range",
    "prompt_from_alpha",
    "silhouette_ious",
    "spread_choice",
    "spread_views",
    "visible_centres",
]


def band_region(mask: np.ndarray, radius: float) -> np.ndarray:
    """The pixels within `radius` of a mask: the mask dilated by a disk of that radius.

    By a Euclidean distance transform, linear in the pixels (a dilation costs radius^2 times more).

    Parameters
    ----------
    mask : numpy.ndarray
        (H, W) bool.
    radius : float
        Pixels, >= 0: a pixel is in the band where its distance to the nearest mask pixel,
        centre to centre, is at most this.

    Returns
    -------
    numpy.ndarray
        (H, W) bool, a superset of `mask` (all False for an empty mask).
    """
    mask = np.asarray(mask, bool)
    if not mask.any():
        return np.zeros(mask.shape, bool)
    return ndimage.distance_transform_edt(~mask) <= radius


def fill_small_holes(mask: np.ndarray, max_fraction: float) -> np.ndarray:
    """A mask with its holes filled where a hole is smaller than max_fraction of the mask's area.

    A box's segmenter often leaves out small parts of a different colour inside the object (a
    doll's eyes and mouth); an enclosed hole that small is the object's. Larger holes (what lies
    behind a ring, a gap between an object's parts) are kept.

    Parameters
    ----------
    mask : numpy.ndarray
        (H, W) bool.
    max_fraction : float
        Largest hole filled, as a fraction of the mask's area (pixels), >= 0.

    Returns
    -------
    numpy.ndarray
        (H, W) bool, a superset of `mask`.
    """
    mask = np.asarray(mask, bool)
    holes = ndimage.binary_fill_holes(mask) & ~mask
    if not holes.any():
        return mask
    lab, n = ndimage.label(holes)
    sizes = np.bincount(lab.ravel(), minlength=n + 1)
    small = sizes <= max_fraction * mask.sum()
    small[0] = False
    return mask | small[lab]


def depth_clip(mask: np.ndarray, depth: np.ndarray, lo: float, hi: float, tol: float) -> np.ndarray:
    """A mask less the pixels whose rendered scene depth lies outside [lo / (1 + tol), hi * (1 + tol)].

    A segmenter grown from a silhouette spills onto neighbours of like colour; those behind the
    object (a wall, a door) or well in front of it show in the scene's own depth.

    Parameters
    ----------
    mask : numpy.ndarray
        (H, W) bool.
    depth : numpy.ndarray
        (H, W) float rendered expected depth of the whole scene (0 where nothing is drawn).
    lo, hi : float
        The object's depth range in this view, scene units.
    tol : float
        Relative tolerance, >= 0.

    Returns
    -------
    numpy.ndarray
        (H, W) bool, a subset of `mask` (pixels of depth 0 are kept).
    """
    depth = np.asarray(depth)
    out = (depth < lo / (1.0 + tol)) | (depth > hi * (1.0 + tol))
    return np.asarray(mask, bool) & ~(out & (depth > 0))


# A centre is seen where it lies no deeper than the rendered depth by this fraction; an object's
# depth range spans these quantiles of its seen centres' depths (object_depth_range's defaults).
SEEN_TOL, SPAN_QUANTILE = 0.05, 0.02


def _pixels(cam, pts: np.ndarray):
    """Where points (n, 3) land in one view: column, row, view depth and whether they land.

    Column and row are int64 pixel indices (0 where they do not land); `ok` is in front of the
    camera and inside the image.
    """
    uv, z = cam.project(pts)
    with np.errstate(invalid="ignore"):
        x, y = np.floor(uv[:, 0]), np.floor(uv[:, 1])
        ok = (z > 0) & (x >= 0) & (x < cam.width) & (y >= 0) & (y < cam.height)
    return np.where(ok, x, 0).astype(np.int64), np.where(ok, y, 0).astype(np.int64), z, ok


def _seen_depths(cam, pts: np.ndarray, depth: np.ndarray, rel_tol: float) -> np.ndarray:
    """View depths of the centres pts (n, 3) that one view sees (see object_depth_range)."""
    x, y, z, ok = _pixels(cam, pts)
    d = depth[y[ok], x[ok]]
    return z[ok][(d > 0) & (z[ok] <= d * (1 + rel_tol))]


def _depth_span(zs: np.ndarray, q: float):
    """[quantile q, quantile 1 - q] of seen centres' depths, or None for fewer than 10."""
    if zs.size < 10:
        return None
    return float(np.quantile(zs, q)), float(np.quantile(zs, 1 - q))


def _centres(g, ids) -> np.ndarray:
    return np.asarray(g.means, np.float64)[np.asarray(ids, np.int64)]


def object_depth_range(g, cam, ids, depth: np.ndarray, rel_tol: float = SEEN_TOL, q: float = SPAN_QUANTILE):
    """The depth range of a selection in one view, from its visible centres.

    Parameters
    ----------
    g : Gaussians
        The scene.
    cam : Camera
        The view.
    ids : array_like
        (n,) int ids of the selected Gaussians.
    depth : numpy.ndarray
        (H, W) float rendered expected depth of the whole scene (0 where nothing is drawn).
    rel_tol : float, optional
        A centre is visible where it projects into the image, in front of the camera, no deeper
        than the rendered depth there by this fraction of it.
    q : float, optional
        Quantile: the range is [quantile q, quantile 1 - q] of the visible centres' view depth.

    Returns
    -------
    tuple of float or None
        (lo, hi) in scene units, or None when fewer than 10 centres are visible.
    """
    return _depth_span(_seen_depths(cam, _centres(g, ids), depth, rel_tol), q)


def behind_votes(g, cams, masks: dict, ids, depths: dict, rel_tol: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Per member, the mask views that hold its centre, and those of them where it lies behind the object.

    Behind means deeper than the far end of the object's depth range in that view (the range
    of its visible centres, object_depth_range) by more than rel_tol of it: what a view's mask
    holds at such a depth is something the object hides, not the object. W1 > W0 (ExtrinSplat
    (CVPR 2026), Sec. 3.3, Eq. (3)) keeps a Gaussian hidden behind the object in every view that
    sees the object, since all its (small) weight falls inside the masks, and the visibility
    vote cannot see it there either.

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
        {view index: (H, W) rendered expected depth of the whole scene} for the views of masks.
    rel_tol : float, optional
        Relative depth margin past the object's far end.

    Returns
    -------
    inside, behind : numpy.ndarray
        (n,) int64 counts over ids, in their order; behind <= inside.
    """
    pts = _centres(g, ids)
    inside, behind = np.zeros(len(pts), np.int64), np.zeros(len(pts), np.int64)
    for v, mask in masks.items():
        x, y, z, ok = _pixels(cams[v], pts)
        d = depths[v][y, x]
        span = _depth_span(z[ok & (d > 0) & (z <= d * (1 + SEEN_TOL))], SPAN_QUANTILE)  # object_depth_range
        if span is None:
            continue
        held = ok & mask[y, x]
        inside += held
        behind += held & (z > span[1] * (1 + rel_tol))
    return inside, behind


def visible_centres(g, cam, ids, depth: np.ndarray, rel_tol: float = SEEN_TOL) -> int:
    """How many of a selection's centres one view sees.

    A centre is seen where it projects into the image, in front of the camera, no deeper than
    the rendered depth there by rel_tol of it (as in object_depth_range). Against the prompt
    view's count it says whether a view shows the object at all: where the object is hidden,
    the few members it sees are mostly strays, whose silhouette a segmenter would grow into
    whatever surrounds them.

    Parameters
    ----------
    g : Gaussians
        The scene.
    cam : Camera
        The view.
    ids : array_like
        (n,) int ids of the selected Gaussians.
    depth : numpy.ndarray
        (H, W) float rendered expected depth of the whole scene (0 where nothing is drawn).
    rel_tol : float, optional
        Relative depth tolerance.

    Returns
    -------
    int
        The number of members seen.
    """
    return int(_seen_depths(cam, _centres(g, ids), depth, rel_tol).size)


def silhouette_ious(masks: dict, silhouettes: dict, margin: float | None = None) -> dict:
    """Per view, the IoU of its mask with the selection's rendered silhouette there.

    Parameters
    ----------
    masks : dict of int to numpy.ndarray
        {view index: (H, W) bool mask of the object}.
    silhouettes : dict of int to numpy.ndarray
        {view index: (H, W) bool rendered silhouette of the lifted selection, or its float
        share of each pixel's weight (the silhouette is share >= 0.5)}, for (some of) the same
        views.
    margin : float, optional
        In [0, 0.5]: count only the pixels where the selection's share is confident, at least
        this far from one half (a bool silhouette is confident everywhere): where the share is
        near one half, the selection's own edge is unsure (a thin part, a blurred boundary), and
        a mask that is right there should not count as disagreeing. None: every pixel.

    Returns
    -------
    dict of int to float
        {view index: IoU in [0, 1]} over the views of both (1.0 where both are empty).
    """
    out = {}
    for v, sil in silhouettes.items():
        share = np.asarray(sil, np.float32)
        m, s = np.asarray(masks[v], bool), share >= 0.5
        if margin is not None:
            sure = np.abs(share - 0.5) >= margin
            m, s = m & sure, s & sure
        union = int((m | s).sum())
        out[v] = 1.0 if union == 0 else float((m & s).sum()) / union
    return out


def disagreeing_views(ious: dict, fraction: float) -> list:
    """The views whose mask agrees with the lifted selection much less than the others' do.

    The lift (W1 > W0 over all the views' masks) is a consensus of the views: a mask that
    takes in a neighbour of the object (a segmenter's spill onto a bed, a door) is outvoted
    there by the other views, and the selection's silhouette in that view keeps to the object
    while the mask does not. A view is out when its IoU is below `fraction` times the median
    IoU of all the views: relative, so that an object whose masks are all rough (a door seen
    in strips) loses no more views than one whose masks are sharp.

    Parameters
    ----------
    ious : dict of int to float
        {view index: IoU of its mask with the selection's silhouette} (`silhouette_ious`).
    fraction : float
        In (0, 1].

    Returns
    -------
    list of int
        The view indices out, in the order of `ious`.
    """
    if not ious:
        return []
    threshold = fraction * float(np.median(list(ious.values())))
    return [v for v, iou in ious.items() if iou < threshold]


def prompt_from_alpha(alpha: np.ndarray, n_points: int = 3):
    """A prompt from a rendered selection share.

    Parameters
    ----------
    alpha : numpy.ndarray
        (H, W) float share of the selection in each pixel; the silhouette is share >= 0.5 (not
        empty).
    n_points : int, optional
        Most interior points.

    Returns
    -------
    box : tuple of int
        (x0, y0, x1, y1) the silhouette's box, in pixels, x1 and y1 exclusive.
    points : numpy.ndarray
        (k, 2) float (x, y) interior points far from the silhouette's edge and from each other.
    labels : numpy.ndarray
        (k,) int64, all 1.
    """
    fg = alpha >= 0.5
    rows, cols = np.nonzero(fg)
    box = (int(cols.min()), int(rows.min()), int(cols.max()) + 1, int(rows.max()) + 1)
    depth = ndimage.distance_transform_edt(fg)
    points = []
    for _ in range(n_points):
        y, x = np.unravel_index(int(np.argmax(depth)), depth.shape)
        if depth[y, x] <= 0:
            break
        points.append((x + 0.5, y + 0.5))
        yy, xx = np.ogrid[: fg.shape[0], : fg.shape[1]]
        depth[(yy - y) ** 2 + (xx - x) ** 2 <= (2 * depth[y, x]) ** 2] = 0  # next one elsewhere
    return box, np.array(points).reshape(-1, 2), np.ones(len(points), np.int64)


def spread_views(cams, target, candidates, first, n: int) -> list:
    """Views that see a point from directions as different as possible: farthest-point sampling.

    Photos taken along a path crowd some sides of an object and leave others to one or two
    photos; every n-th photo of the path inherits that. Here each view is the unit direction
    from the object towards its camera centre, and, starting from the views in `first`, the
    candidate whose direction makes the largest angle with the nearest direction chosen so far
    is added, until n are chosen (ties: the earlier candidate).

    Parameters
    ----------
    cams : sequence of Camera
        All cameras.
    target : array_like
        (3,) float the object's centre, world coordinates.
    candidates : sequence of int
        Camera indices to choose from, in order.
    first : sequence of int
        Camera indices already used (e.g. the prompt view), not counted in n; at least one.
    n : int
        How many candidates to choose, >= 1 (all of them when there are fewer).

    Returns
    -------
    list of int
        The chosen candidates, in the order chosen.

    Raises
    ------
    ValueError
        For n < 1 or an empty `first`.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    first = [int(v) for v in first]
    if not first:
        raise ValueError("first must hold at least one view")
    target = np.asarray(target, np.float64).reshape(3)
    pool = [int(v) for v in candidates if int(v) not in first]

    def direction(v):
        d = np.asarray(cams[v].center, np.float64) - target
        return d / max(float(np.linalg.norm(d)), 1e-12)

    dirs = np.array([direction(v) for v in pool]).reshape(-1, 3)
    # the cosine to the nearest chosen direction; the largest angle is the smallest cosine
    near = np.max(np.array([direction(v) for v in first]) @ dirs.T, axis=0) if len(pool) else np.zeros(0)
    chosen = []
    while pool and len(chosen) < n:
        i = int(np.argmin(near))
        chosen.append(pool[i])
        near = np.maximum(np.delete(near, i), np.delete(dirs, i, axis=0) @ dirs[i])
        dirs = np.delete(dirs, i, axis=0)
        del pool[i]
    return chosen


def spread_choice(g, cams, ids, view: int, candidates, n: int, min_visible=None, depth=None, first=()) -> list:
    """The propagation views of a prompted selection chosen by `spread_views` around its centres' median.

    Parameters
    ----------
    g : Gaussians
        The scene.
    cams : sequence of Camera
        All cameras.
    ids : array_like
        (m,) int ids of the selection (the prompt view's lift), not empty.
    view : int
        The prompt view.
    candidates : sequence of int
        Views to choose from.
    n : int
        How many to choose, >= 1.
    min_visible : float, optional
        Only candidates that see at least this fraction as many of the selection's centres as
        the prompt view (`visible_centres`).
    depth : callable, optional
        ``depth(v) -> (H, W)`` rendered scene depth of view v; needed with min_visible.
    first : sequence of int, optional
        Views already chosen: kept, and the new ones chosen away from them and the prompt view.

    Returns
    -------
    list of int
        Sorted view indices: `first` and the chosen candidates.
    """
    first = [int(v) for v in first]
    pool = [int(v) for v in candidates if int(v) not in first and int(v) != view]
    if min_visible is not None:
        seen = visible_centres(g, cams[view], ids, depth(view))
        pool = [v for v in pool if visible_centres(g, cams[v], ids, depth(v)) >= min_visible * seen]
    centre = np.median(_centres(g, ids), axis=0)
    return sorted(first + spread_views(cams, centre, pool, [view, *first], n))
