"""What an object hides, judged against the object's own rendered surface and its silhouettes.

Used by `extrinsplat.masks.prompted.select_by_prompt` after its last round (``surface_tol``).
W1 > W0 (ExtrinSplat (CVPR 2026), Sec. 3.3, Eq. (3)) keeps a Gaussian that every view sees only
through the object: all its (small) weight falls inside the masks. Such a member is never seen
inside a mask, and so is the object's hidden interior; what tells them apart is where the member
lies against the object itself:

* against its own surface: in each mask view the selection is rendered alone (`selection_surface`:
  its accumulated opacity, the expected depth of its own Gaussians and their spread along the
  ray); where the mask holds a member, the selection alone is opaque and the view sees that
  surface (nothing of the scene in front of it), a member deeper than the surface by more than
  ``thickness`` times the spread is behind the object there;
* against its silhouettes (a visual hull): a member whose centre lands farther than ``margin_px``
  outside a mask lies beside the object in that view, not inside it.

A member never seen inside a mask is dropped (`hidden_outliers`) when it is behind the object's
surface in most of the views where that surface covers it (at least ``min_behind``) and outside a
mask in at least one view (behind from one side, beside it from another: what is seen through the
object, as the blinds and the wall behind a door), or when it lies outside the masks of at least
``min_outside`` of the views that show the object (that see at least ``min_visible`` times as many
of its centres as the prompt view: where the object is hidden, a segmenter's mask grows into
whatever the few members seen there touch, and says little about the object's outline). A member
behind the surface from every side and inside every silhouette, the object's interior, stays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from extrinsplat.io.gaussians import SH_C0, Gaussians
from extrinsplat.masks.propagation import SEEN_TOL, _centres, _pixels, behind_votes
from extrinsplat.raster import INRIA, RasterSettings, render

__all__ = ["SurfaceVotes", "drop_hidden", "hidden_outliers", "render_values", "selection_surface", "surface_votes"]


def render_values(g: Gaussians, cam, values, settings: RasterSettings = INRIA) -> tuple[np.ndarray, np.ndarray]:
    """Per-Gaussian values composited like colours: sum over the Gaussians of T * alpha * value.

    Each Gaussian's colour is set to its three values (degree-0 SH, no view dependence), the
    background is 0: a channel is the forward weight of ExtrinSplat (CVPR 2026), Sec. 3.3, Eq.
    (2), summed with the values as factors.

    Parameters
    ----------
    g : Gaussians
        The Gaussians to render, N of them.
    cam : Camera
        The view, H x W pixels.
    values : array_like
        (N, 3) float, >= 0 (the rasterizer clamps negative colours to 0).
    settings : RasterSettings, optional
        Rasterizer conventions.

    Returns
    -------
    weighted, alpha : numpy.ndarray
        (H, W, 3) float32 sums of T * alpha * value, and (H, W) float32 accumulated opacity 1 - T.
    """
    values = np.asarray(values, np.float32).reshape(len(g), 3)
    sh = ((values - 0.5) / SH_C0)[:, None, :].astype(np.float32)
    r = render(g.replace(sh=sh), cam, settings=settings, background=(0.0, 0.0, 0.0))
    return r.rgb, r.alpha


def selection_surface(g: Gaussians, cam, ids, settings: RasterSettings = INRIA):
    """The selection rendered alone: its opacity, its expected view depth and the depth's spread.

    One render of the selected Gaussians without the rest of the scene, with colours from each
    centre's view depth z less z0, the selection's median (which keeps the second moment well
    conditioned in float32): max(z - z0, 0), (z - z0)^2 and max(z0 - z, 0), since the rasterizer
    clamps negative colours to 0; the mean is the first less the third over the opacity.

    Parameters
    ----------
    g : Gaussians
        The scene.
    cam : Camera
        The view.
    ids : array_like
        (n,) int ids of the selected Gaussians.
    settings : RasterSettings, optional
        Rasterizer conventions.

    Returns
    -------
    alpha, depth, spread : numpy.ndarray
        (H, W) float64 accumulated opacity of the selection alone, the expected depth of its
        centres there (scene units, 0 where alpha = 0), and their standard deviation along the ray.
    """
    return _surface(g.subset(np.asarray(ids, np.int64)), cam, settings)


def _surface(sub: Gaussians, cam, settings: RasterSettings):
    """`selection_surface` of the selected Gaussians alone, `sub`."""
    z = cam.project(np.asarray(sub.means, np.float64))[1]
    z0 = float(np.median(z)) if len(z) else 0.0
    rel = z - z0
    vals = np.stack([np.maximum(rel, 0), rel**2, np.maximum(-rel, 0)], axis=1)
    w, alpha = render_values(sub, cam, vals, settings)
    alpha = alpha.astype(np.float64)
    a = np.maximum(alpha, 1e-6)
    m1 = (w[..., 0].astype(np.float64) - w[..., 2]) / a
    m2 = w[..., 1].astype(np.float64) / a
    drawn = alpha > 1e-6
    depth = np.where(drawn, m1 + z0, 0.0)
    spread = np.where(drawn, np.sqrt(np.maximum(m2 - m1**2, 0.0)), 0.0)
    return alpha, depth, spread


@dataclass(frozen=True)
class SurfaceVotes:
    """Per member, over the mask views, where it lies against the object (see `surface_votes`).

    Attributes
    ----------
    seen : numpy.ndarray
        (n,) int64 views whose mask holds the member's centre and that see it (unoccluded).
    covered : numpy.ndarray
        (n,) int64 views whose mask holds it where the selection alone is opaque and visible.
    behind : numpy.ndarray
        (n,) int64 of those, the views where it lies behind the selection's own surface.
    outside : numpy.ndarray
        (n,) int64 views where its centre lands in the image farther than margin_px from the mask.
    outside_shown : numpy.ndarray
        (n,) int64 of those, the views that show the object (min_visible).
    """

    seen: np.ndarray
    covered: np.ndarray
    behind: np.ndarray
    outside: np.ndarray
    outside_shown: np.ndarray


def surface_votes(
    g: Gaussians,
    cams,
    masks: dict,
    ids,
    depths: dict,
    view: int,
    *,
    thickness: float = 3.0,
    opaque: float = 0.9,
    visible_tol: float = 0.1,
    margin_px: float = 10.0,
    min_visible: float = 0.5,
    seen_tol: float = SEEN_TOL,
    settings: RasterSettings = INRIA,
) -> SurfaceVotes:
    """Count, per member, the mask views that see it, that it is behind the object in, or beside it.

    Parameters
    ----------
    g : Gaussians
        The scene.
    cams : sequence of Camera
        All cameras (indexed by the keys of masks).
    masks : dict of int to numpy.ndarray
        {view index: (H, W) bool mask of the object}; the prompt view among them.
    ids : array_like
        (n,) int member ids.
    depths : dict of int to numpy.ndarray
        {view index: (H, W) rendered expected depth of the whole scene} for the views of masks.
    view : int
        The prompt view (a key of masks): the views that show the object are counted against it.
    thickness : float, optional
        A member is behind the selection's own surface where its view depth exceeds the
        selection-alone depth at its pixel by more than this many times the depth's spread there.
    opaque : float, optional
        The selection alone covers a pixel where its opacity is at least this.
    visible_tol : float, optional
        The view sees the selection's surface where the scene's depth is at least (1 -
        visible_tol) times the selection-alone depth: nothing else stands in front of it.
    margin_px : float, optional
        A member is outside a mask where its centre lands farther than this from it, in pixels.
    min_visible : float, optional
        A view shows the object where it sees at least this fraction as many of the members'
        centres as the prompt view.
    seen_tol : float, optional
        A centre is seen where it lies no deeper than the scene's depth by this fraction.
    settings : RasterSettings, optional
        Rasterizer conventions.

    Returns
    -------
    SurfaceVotes
        The counts, over ids in their order.

    Raises
    ------
    ValueError
        When the prompt view has no mask, or for thickness <= 0.
    """
    if view not in masks:
        raise ValueError(f"the prompt view {view} has no mask")
    if not thickness > 0:
        raise ValueError(f"thickness must be > 0, got {thickness}")
    pts = _centres(g, ids)
    n = len(pts)
    seen, covered, behind = np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n, np.int64)
    outside, outside_shown = np.zeros(n, np.int64), np.zeros(n, np.int64)
    sub = g.subset(np.asarray(ids, np.int64))  # the selection alone, rendered in every view
    per_view, shown = {}, {}
    for v, mask in masks.items():
        mask = np.asarray(mask, bool)
        x, y, z, ok = _pixels(cams[v], pts)
        d = np.asarray(depths[v])[y, x]
        vis = ok & (d > 0) & (z <= d * (1 + seen_tol))
        per_view[v] = (mask, x, y, z, ok, d, vis)
        shown[v] = int(vis.sum())
    for v, (mask, x, y, z, ok, d, vis) in per_view.items():
        held = ok & mask[y, x]
        seen += held & vis
        alpha, surface, spread = _surface(sub, cams[v], settings)
        a, s, sd = alpha[y, x], surface[y, x], spread[y, x]
        cover = held & (a >= opaque) & (d >= s * (1 - visible_tol))
        covered += cover
        behind += cover & (z - s > thickness * sd)
        far = ok & (ndimage.distance_transform_edt(~mask)[y, x] > margin_px) if mask.any() else ok
        outside += far
        if shown[v] >= min_visible * shown[view]:
            outside_shown += far
    return SurfaceVotes(seen, covered, behind, outside, outside_shown)


def hidden_outliers(votes: SurfaceVotes, min_behind: int = 2, min_outside: int = 2) -> np.ndarray:
    """The members no mask view sees that lie behind the object or beside it (see the module docstring).

    Parameters
    ----------
    votes : SurfaceVotes
        From `surface_votes`, n members.
    min_behind : int, optional
        Behind the object's surface in at least this many views (and in more than half of the
        views where its surface covers the member), and outside a mask in at least one.
    min_outside : int, optional
        Or outside the masks of at least this many of the views that show the object.

    Returns
    -------
    numpy.ndarray
        (n,) bool, True for the members to drop.
    """
    behind = (votes.behind >= min_behind) & (2 * votes.behind > votes.covered) & (votes.outside >= 1)
    return (votes.seen == 0) & (behind | (votes.outside_shown >= min_outside))


def drop_hidden(
    g: Gaussians,
    cams,
    masks: dict,
    ids,
    scene_depth,
    view: int,
    behind_tol: float | None = None,
    surface_tol: float | None = None,
    settings: RasterSettings = INRIA,
) -> np.ndarray:
    """The members left after the votes against what the object hides, as select_by_prompt applies them.

    Parameters
    ----------
    g : Gaussians
        The scene.
    cams : sequence of Camera
        All cameras.
    masks : dict of int to numpy.ndarray
        {view index: (H, W) bool mask of the object}, the prompt view among them.
    ids : array_like
        (n,) int member ids.
    scene_depth : callable
        ``scene_depth(v) -> (H, W)`` the whole scene's rendered expected depth in view v.
    view : int
        The prompt view.
    behind_tol : float, optional
        First, `behind_votes` against each view's depth span: a member is dropped where it lies
        past the span's far end by more than this fraction in at least half of the views whose
        masks hold it. None: no such vote.
    surface_tol : float, optional
        Then `hidden_outliers` of `surface_votes` with this thickness. None: no such vote.
    settings : RasterSettings, optional
        Rasterizer conventions.

    Returns
    -------
    numpy.ndarray
        (m,) int64 ids kept, in the order of ids.
    """
    ids = np.asarray(ids, np.int64)
    depths = {v: scene_depth(v) for v in masks}
    if behind_tol is not None and len(ids):
        inside, behind = behind_votes(g, cams, masks, ids, depths, behind_tol)
        ids = ids[(inside == 0) | (2 * behind < inside)]
    if surface_tol is not None and len(ids):
        votes = surface_votes(g, cams, masks, ids, depths, view, thickness=surface_tol, settings=settings)
        ids = ids[~hidden_outliers(votes)]
    return ids
