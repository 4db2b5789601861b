"""Filling the hole a removed object leaves, without training: new Gaussians on the surface behind it.

No photo sees what lies behind a removed object, so the Gaussians there are few and badly
trained, and the scene without the object shows a dark smear in its outline. `fill_hole` covers
it view-consistently: in a few reference views where the object is large and whole, the hole
(the pixels the object held) gets the surface that surrounds it, interpolated inwards from the
ring of pixels around the hole in the render of the scene without the object, and one flat,
opaque Gaussian per hole pixel (or per block of pixels) is placed on that surface with the
colour of the ring carried inwards. The smear itself, Gaussians seen almost only where the
object stood, is dropped first. A new Gaussian that another camera would see outside its own
hole (in front of or on the surface that camera sees there) is moved back along its reference
ray until no camera does, so that no view changes where the object was not. A later reference
view fills only the part of its hole that the Gaussians added before do not cover, so the fills
do not pile up.

Interpolation. Inside the hole, inverse depth (and, with color="harmonic", colour) are harmonic
functions (discrete Laplace equation, 4-neighbour stencil) that take the ring's values on the
hole's border: the Dirichlet problem has one solution, found exactly by a sparse solve, and by the maximum
principle it stays within the range of the ring's values (no overshoot, no spikes). Inverse
depth is interpolated rather than depth because the inverse depth of a plane is an affine
function of the pixel coordinates, and affine functions are harmonic (the discrete Laplacian of
one is exactly 0), so a flat wall or floor behind the object is continued exactly.

Texture. Interpolated colours are smooth, and a smooth patch shows where the object stood
among the folds of a bed or the grain of a wall. The default colour fill (color="exemplar")
copies the ring's texture inwards in patches (`exemplar_fill`, after Criminisi et al.), keeping
of them only the detail finer than 2 px and of Telea's inpainting the rest. Last, the new
Gaussians' SH are fitted to many views, each against its own surroundings of the hole
(`extrinsplat.edit.fill_colour`), so that the patch does not turn paler or darker than the
surface around it where that surface's colour changes with the view.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numba
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from extrinsplat.edit.fill_colour import _dilated, fit_fill_colours
from extrinsplat.edit.selection import selection_ids
from extrinsplat.io.cameras import Camera
from extrinsplat.io.gaussians import SH_C0, Gaussians, concatenate
from extrinsplat.raster import INRIA, RasterSettings, contributions, render

__all__ = ["COLOR_FILLS", "HoleFill", "exemplar_fill", "fill_hole", "hole_mask"]

_MIN_ALPHA = 0.5  # a ring pixel's render must be at least this opaque for its depth to count
_CARVE_STEPS = 9  # the carving tries the depths d * 1.05^k, k < _CARVE_STEPS (up to 1.48 d)
COLOR_FILLS = ("exemplar", "telea", "harmonic")  # fill_hole's colour fills
_PATCH = 2  # the exemplar fill's patches are (2 * _PATCH + 1) pixels square
_SEARCH = 24  # ... taken from the hole's bounding box widened by this many pixels
_STRIDE = 2  # ... every _STRIDE-th pixel along rows and columns a source patch centre
_DEPTH_WEIGHT = 1.0  # the ring's inverse depth range counts as this colour difference in the match
_DETAIL_SIGMA = 2.0  # the exemplar fill keeps Telea's colours below this scale (px), its own detail above
_GUIDE_WEIGHT = 0.3  # weight of the guide's (Telea's) colours against the known pixels' in the match


@dataclass
class HoleFill:
    """A scene with a removed object's hole filled.

    Attributes
    ----------
    gaussians : Gaussians
        The scene without the object and without the dropped Gaussians, in the original order,
        followed by the `n_added` new Gaussians.
    n_added : int
        How many Gaussians were added (the last `n_added` of `gaussians`).
    dropped : numpy.ndarray
        (m,) int64 ids, in the original scene, of the Gaussians dropped as the smear in the hole.
    views : numpy.ndarray
        (k,) int64 indices into the cameras of the reference views, in the order they were filled.
    filled_pixels : numpy.ndarray
        (k,) int64 pixels filled in each reference view.
    """

    gaussians: Gaussians
    n_added: int
    dropped: np.ndarray
    views: np.ndarray
    filled_pixels: np.ndarray


def hole_mask(
    g: Gaussians, ids, cam: Camera, share: float = 0.5, dilate: int = 1, settings: RasterSettings = INRIA
) -> np.ndarray:
    """The pixels of one view that a selection holds: where removing it leaves a hole.

    A pixel belongs to the hole where the selected Gaussians hold at least `share` of its
    rendered weight, the sum of T * alpha over the selection divided by that over every Gaussian
    (ExtrinSplat (CVPR 2026), Sec. 3.3, Eq. (2)); the mask is then dilated by `dilate` pixels.

    Parameters
    ----------
    g : Gaussians
        The scene with the object, N Gaussians.
    ids : array_like
        The object: (n,) integer Gaussian ids in 0..N-1, or an (N,) boolean mask.
    cam : Camera
        The view, H x W pixels.
    share : float, optional
        The selection's share of a pixel's weight from which it is in the hole, in (0, 1].
    dilate : int, optional
        Pixels added around the hole (a square of side 2 * dilate + 1), >= 0.
    settings : RasterSettings, optional
        Rasterizer conventions.

    Returns
    -------
    numpy.ndarray
        (H, W) bool.

    Raises
    ------
    ValueError
        For an invalid selection, share or dilate.
    """
    ids = selection_ids(g, ids)
    _check_hole(share, dilate)
    return _dilated(_hole(_weight_scene(g, ids), cam, share, settings), int(dilate))


def _check_hole(share, dilate) -> None:
    if not 0.0 < share <= 1.0:
        raise ValueError(f"share must be in (0, 1], got {share}")
    if int(dilate) != dilate or dilate < 0:
        raise ValueError(f"dilate must be a whole number >= 0, got {dilate}")


def _weight_scene(g: Gaussians, ids: np.ndarray) -> Gaussians:
    """`g` with colours that render the selection's and every Gaussian's sum of T * alpha."""
    inside = np.zeros(len(g), np.float32)
    inside[ids] = 1.0
    sh = np.zeros((len(g), 1, 3), np.float32)
    sh[:, 0, 0] = (inside - 0.5) / SH_C0  # red: 1 on the selection, so red = its sum of T * alpha
    sh[:, 0, 1] = 0.5 / SH_C0  # green: 1 everywhere, so green = the pixel's sum of T * alpha
    return g.replace(sh=sh)


def _hole(weighted: Gaussians, cam: Camera, share: float, settings) -> np.ndarray:
    """(H, W) bool: the undilated hole in one view of `_weight_scene`'s scene."""
    rgb = render(weighted, cam, settings=settings).rgb
    return (rgb[:, :, 0] >= share * np.maximum(rgb[:, :, 1], 1e-6)) & (rgb[:, :, 1] > 1e-3)


def fill_hole(
    g: Gaussians,
    ids,
    cams: list[Camera],
    views=None,
    *,
    n_views: int = 4,
    share: float = 0.5,
    dilate: int = 1,
    block: int = 1,
    size: float = 0.75,
    thickness: float = 0.1,
    opacity: float = 0.95,
    color: str = "exemplar",
    smear_ratio: float | None = 0.1,
    carve_margin: float | None = 0.1,
    refit_every: int | None = 3,
    refit_ridge: float = 3.0,
    settings: RasterSettings = INRIA,
) -> HoleFill:
    """Remove an object and fill the hole it leaves with new Gaussians, without training.

    The object's hole in every camera is `hole_mask` (the pixels it held). First the smear is
    dropped: Gaussians of the scene without the object whose forward weight, summed over the
    cameras, falls almost only inside the holes (outside less than `smear_ratio` times inside),
    so that they are seen only where the object stood. Then, in each reference view in turn,
    the surface behind the object is interpolated from the ring of pixels around the part of
    the hole that the Gaussians added so far do not cover (their alpha < 0.5), in the render of
    the current scene: the inverse expected depth harmonic inside the hole (see the module
    docstring), the colour by patches copied from around the hole over OpenCV's Telea inpainting
    (exemplar), Telea's alone, or harmonic too. Every pixel (or block
    of block x block pixels) of that part gets one new Gaussian on the surface: a disk along it
    (its normal from the interpolated points), of standard deviation `size` times the block's
    footprint at that depth, with the interpolated colour as SH DC and the higher SH terms
    zero. Last, each new Gaussian is carved: a camera that sees, outside its own hole, a
    surface less than (1 + carve_margin) times as far as the Gaussian's centre contradicts it
    (it would show there, where nothing changed), so the Gaussian moves back along its
    reference ray (depth times 1.05^k, k = 0..8, its size with it, so that the reference view
    sees it the same) to the nearest depth no camera contradicts, or is left out. Then the new
    Gaussians' colours are made view-dependent (`fit_fill_colours`, SH of degree 1 where the
    scene has it): fitted by least squares to every `refit_every`-th camera, each against its
    own render inpainted from the surroundings of its hole, so that from every side the patch
    takes the colour that the surface around the hole has from there.

    Parameters
    ----------
    g : Gaussians
        The scene with the object, N Gaussians.
    ids : array_like
        The object to remove: (n,) integer Gaussian ids in 0..N-1, or an (N,) boolean mask.
    cams : list of Camera
        Cameras of the scene (e.g. its training views); the reference views are taken from them.
    views : array_like of int, optional
        Indices into `cams` of the reference views, filled in this order. By default up to
        `n_views` are chosen: views where the object's hole is largest and does not touch the
        image border, spread in angle around the object (each next one farthest in direction
        from those chosen), among those whose hole is at least half the largest.
    n_views : int, optional
        How many reference views to choose when `views` is not given, >= 1.
    share, dilate : float, int, optional
        The hole's threshold and dilation in pixels (see `hole_mask`).
    block : int, optional
        Side of the pixel blocks that get one Gaussian each, >= 1 (1: one per hole pixel).
    size : float, optional
        In-plane standard deviation of a new Gaussian in units of the block's footprint
        (block * depth / focal length, world units), > 0.
    thickness : float, optional
        Standard deviation along the surface normal as a fraction of the in-plane one, in (0, 1].
    opacity : float, optional
        Opacity of the new Gaussians, in (0, 1].
    color : {"exemplar", "telea", "harmonic"}, optional
        How the colour inside the hole is carried in from its ring, in the render of the current
        scene: "exemplar" copies the ring's texture (patches chosen by colour and by the
        interpolated depth, `exemplar_fill`) over Telea's colours, keeping Telea's below 2 px and
        the patches' finer grain; "telea" OpenCV's Telea inpainting alone (it keeps the ring's
        edges, e.g. where a wall meets a bed, but is smooth inside); "harmonic" like the depth
        (smoother still).
    smear_ratio : float or None, optional
        A Gaussian is dropped as smear where its weight outside the holes is below this
        fraction of its weight inside them, >= 0; None keeps them all.
    carve_margin : float or None, optional
        Relative depth margin of the carving, >= 0; None places the new Gaussians on the
        interpolated surface as they are.
    refit_every : int or None, optional
        The new Gaussians' SH are fitted to every `refit_every`-th camera (from the first), >= 1;
        None keeps the colours of the reference views (SH DC only).
    refit_ridge : float, optional
        The fit's pull towards the reference views' colours, relative to the data, > 0 (see
        `fit_fill_colours`).
    settings : RasterSettings, optional
        Rasterizer conventions.

    Returns
    -------
    HoleFill
        The filled scene, what was added and dropped, and the reference views used.

    Raises
    ------
    ValueError
        For an invalid or empty selection, no camera, a reference view out of range, no camera
        that sees the object whole (or a given view where it holds no pixel), or an option out
        of range.
    TypeError
        For cameras that are not `Camera` objects.
    """
    ids = selection_ids(g, ids)
    if not len(ids):
        raise ValueError("the selection is empty: there is no hole to fill")
    cams = list(cams)
    if not cams:
        raise ValueError("fill_hole needs at least one camera")
    if not all(isinstance(c, Camera) for c in cams):
        raise TypeError("cams must be Camera objects")
    _check_options(n_views, block, size, thickness, opacity, color, smear_ratio, carve_margin, refit_every, refit_ridge)
    _check_hole(share, dilate)
    weighted = _weight_scene(g, ids)
    holes = [_dilated(_hole(weighted, cam, share, settings), int(dilate)) for cam in cams]
    if views is None:
        views = _reference_views(g, ids, cams, holes, n_views)
    else:
        views = np.atleast_1d(np.asarray(views))
        if views.ndim != 1 or not len(views) or not np.issubdtype(views.dtype, np.integer):
            raise ValueError("views must be a non-empty 1-D list of camera indices")
        if views.min() < 0 or views.max() >= len(cams):
            raise ValueError(f"views must be camera indices in 0..{len(cams) - 1}, got {views.min()}..{views.max()}")
        views = [int(v) for v in views]
        for v in views:
            if not holes[v].any():
                raise ValueError(f"the object holds no pixel of reference view {v} ({cams[v].name!r})")
    removed = np.zeros(len(g), bool)
    removed[ids] = True
    kept = np.flatnonzero(~removed)  # ids in g of the scene's Gaussians still there
    scene = g.subset(kept)
    shots = [render(scene, cam, settings=settings) for cam in cams]
    smear = np.zeros(len(scene), bool) if smear_ratio is None else _smear(scene, cams, holes, smear_ratio, settings)
    dropped = kept[smear]
    kept, scene = kept[~smear], scene.subset(~smear)
    added: list[Gaussians] = []
    filled = []
    for v in views:
        cam = cams[v]
        current = concatenate([scene, *added])
        shot = render(current, cam, settings=settings)
        if added:
            todo = holes[v] & (render(concatenate(added), cam, settings=settings).alpha < 0.5)
        else:
            todo = holes[v]
        new = _fill_view(shot, cam, todo, block, size, thickness, opacity, color, g.sh.shape[1])
        if carve_margin is not None and len(new):
            new = _carved(new, cam, cams, holes, shots, carve_margin)
        filled.append(int(todo.sum()))
        if len(new):
            added.append(new)
    if refit_every is not None and added:
        every = slice(None, None, int(refit_every))
        degree = 1 if g.sh.shape[1] >= 4 else 0
        added = [
            fit_fill_colours(scene, concatenate(added), cams[every], holes[every], degree=degree, ridge=refit_ridge)
        ]
    out = concatenate([scene, *added])
    n_added = sum(len(a) for a in added)
    return HoleFill(out, n_added, dropped.astype(np.int64), np.asarray(views, np.int64), np.asarray(filled, np.int64))


def _check_options(
    n_views, block, size, thickness, opacity, color, smear_ratio, carve_margin, refit_every, refit_ridge
) -> None:
    if int(n_views) != n_views or n_views < 1:
        raise ValueError(f"n_views must be a whole number >= 1, got {n_views}")
    if int(block) != block or block < 1:
        raise ValueError(f"block must be a whole number >= 1, got {block}")
    if refit_every is not None and (int(refit_every) != refit_every or refit_every < 1):
        raise ValueError(f"refit_every must be a whole number >= 1 or None, got {refit_every}")
    for name, value in (("size", size), ("refit_ridge", refit_ridge)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be > 0, got {value}")
    if not 0.0 < thickness <= 1.0:
        raise ValueError(f"thickness must be in (0, 1], got {thickness}")
    if not 0.0 < opacity <= 1.0:
        raise ValueError(f"opacity must be in (0, 1], got {opacity}")
    if color not in COLOR_FILLS:
        raise ValueError(f"color must be one of {', '.join(map(repr, COLOR_FILLS))}, got {color!r}")
    for name, value in (("smear_ratio", smear_ratio), ("carve_margin", carve_margin)):
        if value is not None and not (np.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be >= 0 or None, got {value}")


def _reference_views(g, ids, cams, holes, n_views) -> list[int]:
    """Up to n_views camera indices where the object is large and whole, spread in angle."""
    centre = np.average(g.means[ids], axis=0, weights=g.opacities[ids] + 1e-6)
    area = np.zeros(len(cams))
    for v, (cam, hole) in enumerate(zip(cams, holes)):
        touches = hole[0].any() or hole[-1].any() or hole[:, 0].any() or hole[:, -1].any()
        if hole.any() and not touches and cam.R[2] @ centre + cam.t[2] > 0:
            area[v] = hole.mean()
    if not area.any():
        raise ValueError("no camera sees the object whole (its hole is empty or touches the border in every view)")
    candidates = np.flatnonzero(area >= 0.5 * area.max())
    direction = np.array([cams[v].center - centre for v in candidates])
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)
    chosen = [int(np.argmax(area[candidates]))]
    while len(chosen) < min(n_views, len(candidates)):
        closest = (direction @ direction[chosen].T).max(axis=1)  # cosine to the nearest chosen view
        closest[chosen] = np.inf
        chosen.append(int(np.argmin(closest)))
    return [int(candidates[c]) for c in chosen]


def _smear(scene: Gaussians, cams, holes, ratio: float, settings) -> np.ndarray:
    """(N,) bool: the Gaussians seen (almost) only where the object stood.

    Their forward weight, summed over the views, falls outside the object's holes less than
    `ratio` times inside them: the sums W0, W1 of ExtrinSplat (CVPR 2026), Sec. 3.3, Eq. (3),
    with the holes as the masks, and W0 < ratio * W1 in place of W0 < W1.
    """
    w_in = np.zeros(len(scene))
    w_out = np.zeros(len(scene))
    for cam, hole in zip(cams, holes):
        if not hole.any():
            continue
        c = contributions(scene, cam, hole.astype(np.int32), settings=settings)
        w = c.level(0).toarray() if c.level(0).shape[1] > 1 else None
        if w is None:
            continue
        w_out += w[:, 0]
        w_in += w[:, 1]
    return w_out < ratio * w_in


def _carved(new: Gaussians, ref: Camera, cams, holes, shots, margin: float) -> Gaussians:
    """The new Gaussians moved back along the reference view's rays until no view sees them in free space.

    View B contradicts a point X where X projects outside B's hole onto a pixel B sees (alpha >=
    0.5) and X is not clearly behind that surface (its depth below (1 + margin) times B's
    expected depth): X would show in B, or stand in the space B saw through. Each new Gaussian
    takes the nearest of the depths d * 1.05^k, k = 0..8, that no view contradicts (its size
    grows with the depth, so the reference view sees it the same); one every depth contradicts is
    left out.
    """
    centre = ref.center
    offsets = new.means.astype(np.float64) - centre
    factor = np.full(len(new), np.nan)
    todo = np.arange(len(new))
    for f in 1.05 ** np.arange(_CARVE_STEPS):
        if not len(todo):
            break
        x = centre + f * offsets[todo]
        bad = np.zeros(len(todo), bool)
        for cam, hole, shot in zip(cams, holes, shots):
            p = x @ cam.R.T + cam.t
            z = p[:, 2]
            front = z > 1e-9
            zs = np.where(front, z, 1.0)
            j = np.floor(cam.fx * p[:, 0] / zs + cam.cx).astype(np.int64)
            i = np.floor(cam.fy * p[:, 1] / zs + cam.cy).astype(np.int64)
            on = front & (i >= 0) & (i < cam.height) & (j >= 0) & (j < cam.width)
            k = np.flatnonzero(on & ~bad)
            ik, jk = i[k], j[k]
            seen = ~hole[ik, jk] & (shot.alpha[ik, jk] >= _MIN_ALPHA) & (z[k] < (1 + margin) * shot.depth[ik, jk])
            bad[k[seen]] = True
        factor[todo[~bad]] = f
        todo = todo[bad]
    ok = np.isfinite(factor)
    f = factor[ok]
    return Gaussians(
        centre + f[:, None] * offsets[ok],
        new.quats[ok],
        new.scales[ok] * f[:, None],
        new.opacities[ok],
        new.sh[ok],
    )


def _inverse_depth(shot) -> np.ndarray:
    return np.where(shot.depth > 0, 1.0 / np.maximum(shot.depth, 1e-12), 0.0)[..., None]


def _harmonic(values: np.ndarray, hole: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Fill the hole's pixels of `values` (H, W, C) with the harmonic interpolation of `known`.

    Each hole pixel p satisfies 4-neighbour Laplace, sum over its neighbours q of (u_p - u_q) = 0,
    with u_q fixed to values[q] where q is known (Dirichlet) and the term left out where q is
    outside the image or neither hole nor known (a natural, Neumann border). A connected part of
    the hole with no known neighbour keeps NaN.
    """
    h, w = hole.shape
    out = values.astype(np.float64).copy()
    idx = -np.ones((h, w), np.int64)
    ys, xs = np.nonzero(hole)
    n = len(ys)
    if not n:
        return out
    idx[ys, xs] = np.arange(n)
    rows, cols, diag = [], [], np.zeros(n)
    rhs = np.zeros((n, values.shape[2]))
    for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        qy, qx = ys + dy, xs + dx
        inside = (qy >= 0) & (qy < h) & (qx >= 0) & (qx < w)
        qy, qx = np.where(inside, qy, 0), np.where(inside, qx, 0)
        unknown = inside & hole[qy, qx]
        fixed = inside & ~hole[qy, qx] & known[qy, qx]
        diag += unknown | fixed
        rows.append(np.flatnonzero(unknown))
        cols.append(idx[qy[unknown], qx[unknown]])
        rhs[fixed] += values[qy[fixed], qx[fixed]]
    # Parts of the hole that touch no known pixel: their rows would be singular (pure Neumann);
    # they are solved as isolated (u = 0) and marked NaN afterwards.
    n_parts, labels = cv2.connectedComponents(hole.astype(np.uint8), connectivity=4)
    part = labels[ys, xs]
    anchored = np.zeros(n_parts, bool)
    anchored[part[_touches_known(ys, xs, hole, known)]] = True
    lone = ~anchored[part]
    diag[lone] = 1.0
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    keep_rc = ~lone[r]
    a = sp.csr_matrix((np.full(keep_rc.sum(), -1.0), (r[keep_rc], c[keep_rc])), shape=(n, n)) + sp.diags(diag)
    rhs[lone] = 0.0
    solution = spla.splu(a.tocsc()).solve(rhs)
    solution[lone] = np.nan
    out[ys, xs] = solution
    return out


def _touches_known(ys, xs, hole, known) -> np.ndarray:
    h, w = hole.shape
    touch = np.zeros(len(ys), bool)
    for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        qy, qx = np.clip(ys + dy, 0, h - 1), np.clip(xs + dx, 0, w - 1)
        touch |= ~hole[qy, qx] & known[qy, qx]
    return touch


def _fill_view(shot, cam, todo, block, size, thickness, opacity, color, n_sh) -> Gaussians:
    """New Gaussians for the `todo` pixels of one view, on the surface interpolated from the rest."""
    if not todo.any():
        return _empty(n_sh)
    known = ~todo & (shot.alpha >= _MIN_ALPHA)
    inv = _harmonic(_inverse_depth(shot), todo, known)[:, :, 0]
    rgb = np.clip(shot.rgb, 0.0, 1.0)
    if color == "harmonic":
        colour = _harmonic(rgb, todo, known)
    else:
        image = (rgb * 255 + 0.5).astype(np.uint8)
        colour = cv2.inpaint(image, todo.astype(np.uint8), 3, cv2.INPAINT_TELEA).astype(np.float64) / 255
        if color == "exemplar":
            colour = _exemplar_colour(rgb, inv, todo, known, colour)
    points = _backproject(cam, np.where(inv > 0, 1.0 / np.where(inv > 0, inv, 1.0), np.nan))
    normals = _normals(points, cam)
    yy, xx = np.nonzero(todo)
    # one pixel a block of block x block pixels: the hole pixel of the block nearest its middle
    mid = (block - 1) / 2
    cell = (yy // block) * (todo.shape[1] // block + 1) + xx // block
    order = np.lexsort(((yy % block - mid) ** 2 + (xx % block - mid) ** 2, cell))
    first = order[np.unique(cell[order], return_index=True)[1]]
    yy, xx = yy[first], xx[first]
    p, nrm, c = points[yy, xx], normals[yy, xx], colour[yy, xx]
    good = np.isfinite(p).all(axis=1) & np.isfinite(c).all(axis=1) & np.isfinite(nrm).all(axis=1)
    p, nrm, c = p[good], nrm[good], np.clip(c[good], 0.0, 1.0)
    if not len(p):
        return _empty(n_sh)
    depth = (p @ cam.R.T + cam.t)[:, 2]
    ray = p - cam.center
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    cos = np.abs(np.sum(ray * nrm, axis=1))
    # the block's footprint on the surface, widened where the surface is seen at a slant
    sigma = size * block * depth / np.sqrt(cam.fx * cam.fy) / np.maximum(cos, 0.5)
    scales = np.stack([sigma, sigma, thickness * sigma], axis=1)
    sh = np.zeros((len(p), n_sh, 3), np.float32)
    sh[:, 0] = (c - 0.5) / SH_C0
    return Gaussians(p, _quats_z_to(nrm), scales, np.full(len(p), opacity), sh)


def _empty(n_sh: int) -> Gaussians:
    return Gaussians(np.zeros((0, 3)), np.zeros((0, 4)), np.zeros((0, 3)), np.zeros(0), np.zeros((0, n_sh, 3)))


def _backproject(cam: Camera, depth: np.ndarray) -> np.ndarray:
    """(H, W, 3) world points at the given view depth (H, W) through the pixel centres."""
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w] + 0.5
    x = (u - cam.cx) / cam.fx * depth
    y = (v - cam.cy) / cam.fy * depth
    pts = np.stack([x, y, depth], axis=-1) - cam.t
    return pts @ cam.R  # R^T applied to row vectors


def _normals(points: np.ndarray, cam: Camera) -> np.ndarray:
    """(H, W, 3) unit normals of the point map (central differences); the view ray where one is missing."""
    dx = np.full_like(points, np.nan)
    dy = np.full_like(points, np.nan)
    dx[:, 1:-1] = points[:, 2:] - points[:, :-2]
    dy[1:-1] = points[2:] - points[:-2]
    n = np.cross(dx, dy)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    ray = points - cam.center
    ray /= np.maximum(np.linalg.norm(ray, axis=-1, keepdims=True), 1e-12)
    ok = np.isfinite(norm) & (norm > 1e-20)
    n = np.where(ok, n / np.where(ok, norm, 1.0), ray)
    return n


def _quats_z_to(n: np.ndarray) -> np.ndarray:
    """(M, 4) w, x, y, z quaternions turning the local z axis onto the unit vectors n (M, 3).

    A disk's normal has no sign, so n is flipped to n_z >= 0 first; the rotation about e_z x n by
    the angle between them is then q = (1 + n_z, -n_y, n_x, 0), normalised.
    """
    n = np.where(n[:, 2:3] < 0, -n, n)
    q = np.stack([1.0 + n[:, 2], -n[:, 1], n[:, 0], np.zeros(len(n))], axis=1)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _exemplar_colour(rgb, inv, todo, known, guide) -> np.ndarray:
    """The colour of `todo`: Telea's `guide` below _DETAIL_SIGMA px, exemplar_fill's detail above.

    The exemplar fill matches on colour and on inverse depth: the inverse depth, scaled to the
    spread of its known values around the hole, is a fourth channel, and inside the hole it is
    the harmonic surface, so a patch of the wall is taken where the wall continues and one of the
    bed where the bed does; Telea's colours guide the match inside the hole too. A copied patch
    can still be of the wrong surface (the bed's folds rising into the wall), a mistake in its
    low frequencies: they are replaced by Telea's (a Gaussian blur of sigma _DETAIL_SIGMA splits
    the two), which keeps the layout of the ring's edges, so only the grain is copied.
    """
    ring = known & _dilated(todo, 2 * _PATCH) & ~todo
    lo, hi = np.percentile(inv[ring], [5, 95]) if ring.any() else (0.0, 1.0)
    depth = _DEPTH_WEIGHT * (np.nan_to_num(inv) - lo) / max(hi - lo, 1e-12)
    image = np.concatenate([rgb, depth[..., None]], axis=2)
    guide = np.concatenate([guide, depth[..., None]], axis=2)
    weights = np.array([_GUIDE_WEIGHT] * 3 + [1.0])
    source = known & np.isfinite(inv)
    out = exemplar_fill(image, todo, source, guide=guide, guide_weight=weights, patch=_PATCH)[:, :, :3]
    telea = guide[:, :, :3]
    ok = np.isfinite(out).all(axis=2, keepdims=True)  # where no source patch fits, Telea's colour
    out = np.where(ok, out, telea).astype(np.float32)
    if _DETAIL_SIGMA:
        low = cv2.GaussianBlur(telea.astype(np.float32), (0, 0), _DETAIL_SIGMA)
        out = out - cv2.GaussianBlur(out, (0, 0), _DETAIL_SIGMA) + low
    return np.where(ok, out, telea)


def exemplar_fill(
    image: np.ndarray,
    hole: np.ndarray,
    source=None,
    guide=None,
    guide_weight=_GUIDE_WEIGHT,
    patch: int = _PATCH,
    search: int = _SEARCH,
    stride: int = _STRIDE,
) -> np.ndarray:
    """Fill a hole in an image with patches copied from around it (exemplar-based inpainting).

    Criminisi, Perez and Toyama's order (Region filling and object removal by exemplar-based
    image inpainting, IEEE TIP 2004) with its confidence term: the hole is filled from its border
    inwards, each time at the border pixel whose patch is most known (the mean confidence of its
    pixels, 1 for the known ones and that of the patch they were copied into for the filled
    ones). Its unknown pixels are copied from the source patch, all of whose pixels are `source`
    pixels, with the least sum of squared differences over its known pixels, plus, with a
    `guide`, `guide_weight` times that against the guide over its unknown ones (e.g. a smooth
    inpainting, so that the copied patches follow its layout). Sources are searched in the
    hole's bounding box widened by `search` pixels, every `stride`-th row and column, so that a
    patch comes from the surface around the hole, and the copied texture keeps the ring's grain
    where smooth interpolations have none. Deterministic: ties go to the first pixel in row order.

    Parameters
    ----------
    image : numpy.ndarray
        (H, W, C) float, e.g. RGB in [0, 1]; the hole's values are ignored.
    hole : numpy.ndarray
        (H, W) bool, the pixels to fill.
    source : numpy.ndarray, optional
        (H, W) bool, the pixels patches may be copied from (outside the hole); default: all
        pixels outside the hole.
    guide : numpy.ndarray, optional
        (H, W, C) float, finite in the hole: what the hole should look like, compared with a
        source patch where the target patch is unknown; None compares the known pixels only.
    guide_weight : float or array_like, optional
        The guide's weight against the known pixels' (1), >= 0; (C,) for one a channel.
    patch : int, optional
        Half the side of the square patches, >= 1 (patches of 2 * patch + 1 pixels).
    search : int, optional
        How far around the hole's bounding box sources are looked for, in pixels, >= 0.
    stride : int, optional
        Source patch centres every `stride` pixels along rows and columns, >= 1.

    Returns
    -------
    numpy.ndarray
        (H, W, C) float64, the image with the hole filled; the input is left as it was. A hole
        pixel stays NaN where no patch fits (no whole source patch in the search window).

    Raises
    ------
    ValueError
        For masks or a guide of another shape than the image's, a guide not finite in the hole,
        or a guide_weight, patch, search or stride out of range.
    """
    image = np.asarray(image, np.float64)
    if image.ndim == 2:
        guide = None if guide is None else np.asarray(guide)[:, :, None]
        return exemplar_fill(image[:, :, None], hole, source, guide, guide_weight, patch, search, stride)[:, :, 0]
    hole = np.asarray(hole, bool)
    source = ~hole if source is None else np.asarray(source, bool) & ~hole
    if image.ndim != 3 or hole.shape != image.shape[:2] or source.shape != hole.shape:
        raise ValueError(f"image must be (H, W, C) with (H, W) masks, got {image.shape}, {hole.shape}, {source.shape}")
    if int(patch) != patch or patch < 1 or int(search) != search or search < 0 or int(stride) != stride or stride < 1:
        raise ValueError(f"patch and stride must be whole numbers >= 1, search >= 0, got {patch}, {stride}, {search}")
    if guide is not None:
        guide = np.asarray(guide, np.float64)
        if guide.shape != image.shape or not np.isfinite(guide[hole]).all():
            raise ValueError(
                f"guide must be finite in the hole and shaped as the image {image.shape}, got {guide.shape}"
            )
    weights = np.broadcast_to(np.asarray(guide_weight, np.float64), image.shape[2:]).copy()
    if not (np.isfinite(weights).all() and (weights >= 0).all()):
        raise ValueError(f"guide_weight must be >= 0, got {guide_weight}")
    out = image.copy()
    out[hole] = np.nan
    if not hole.any():
        return out
    ys, xs = np.nonzero(hole)
    h, w = hole.shape
    y0, y1 = max(0, ys.min() - search - patch), min(h, ys.max() + search + patch + 1)
    x0, x1 = max(0, xs.min() - search - patch), min(w, xs.max() + search + patch + 1)
    window = np.ascontiguousarray(out[y0:y1, x0:x1])
    if guide is None:
        weights[:] = 0.0
    guide_window = np.zeros_like(window) if guide is None else np.ascontiguousarray(guide[y0:y1, x0:x1])
    hole_window, source_window = hole[y0:y1, x0:x1].copy(), source[y0:y1, x0:x1].copy()
    _exemplar_kernel(window, hole_window, source_window, guide_window, weights, int(patch), int(stride))
    out[y0:y1, x0:x1] = window
    return out


@numba.njit(cache=True)
def _exemplar_kernel(img, hole, source, guide, guide_weight, r, stride):
    """Fill img's hole pixels in place (see exemplar_fill); hole pixels left unfilled stay NaN."""
    h, w, nc = img.shape
    # source patch centres: patches inside the window made only of source pixels
    ok = np.zeros((h, w), np.bool_)
    n_src = 0
    for i in range(r, h - r, stride):
        for j in range(r, w - r, stride):
            good = True
            for a in range(-r, r + 1):
                for b in range(-r, r + 1):
                    if not source[i + a, j + b]:
                        good = False
                        break
                if not good:
                    break
            ok[i, j] = good
            n_src += good
    src_i = np.empty(n_src, np.int64)
    src_j = np.empty(n_src, np.int64)
    k = 0
    for i in range(h):
        for j in range(w):
            if ok[i, j]:
                src_i[k], src_j[k] = i, j
                k += 1
    conf = np.zeros((h, w))
    todo = 0
    for i in range(h):
        for j in range(w):
            if hole[i, j]:
                todo += 1
            else:
                conf[i, j] = 1.0
    if n_src == 0:
        return
    while todo > 0:
        # the border pixel whose patch is most known
        bi, bj, best = -1, -1, -1.0
        for i in range(h):
            for j in range(w):
                if not hole[i, j]:
                    continue
                border = (
                    (i > 0 and not hole[i - 1, j])
                    or (i < h - 1 and not hole[i + 1, j])
                    or (j > 0 and not hole[i, j - 1])
                    or (j < w - 1 and not hole[i, j + 1])
                )
                if not border:
                    continue
                c = 0.0
                for a in range(max(0, i - r), min(h, i + r + 1)):
                    for b in range(max(0, j - r), min(w, j + r + 1)):
                        c += conf[a, b]
                if c > best:
                    bi, bj, best = i, j, c
        if bi < 0:  # the rest of the hole touches no filled pixel (cannot happen: it has a border)
            break
        c_new = best / (2 * r + 1) ** 2
        # the source patch most like the known part of the target's
        bq, best_d = 0, np.inf
        for q in range(n_src):
            qi, qj = src_i[q], src_j[q]
            d = 0.0
            for a in range(-r, r + 1):
                ti = bi + a
                if ti < 0 or ti >= h:
                    continue
                for b in range(-r, r + 1):
                    tj = bj + b
                    if tj < 0 or tj >= w:
                        continue
                    if hole[ti, tj]:
                        for ch in range(nc):
                            e = guide[ti, tj, ch] - img[qi + a, qj + b, ch]
                            d += guide_weight[ch] * e * e
                        continue
                    for ch in range(nc):
                        e = img[ti, tj, ch] - img[qi + a, qj + b, ch]
                        d += e * e
                if d >= best_d:
                    break
            if d < best_d:
                bq, best_d = q, d
        qi, qj = src_i[bq], src_j[bq]
        for a in range(-r, r + 1):
            ti = bi + a
            if ti < 0 or ti >= h:
                continue
            for b in range(-r, r + 1):
                tj = bj + b
                if tj < 0 or tj >= w or not hole[ti, tj]:
                    continue
                for ch in range(nc):
                    img[ti, tj, ch] = img[qi + a, qj + b, ch]
                hole[ti, tj] = False
                conf[ti, tj] = c_new
                todo -= 1
