"""View-dependent colour for the Gaussians a hole fill adds: their SH fitted to many views.

A fill's new Gaussians get one colour each from a few reference views, while the surface
around the hole keeps its trained, view-dependent colour (its SH of degree 1 or more): from
another view the wall around the hole looks darker or lighter than from the reference views,
and the patch shows. With their positions, shapes and opacities fixed, a render is linear in
the new Gaussians' SH coefficients: pixel r of view v is

    C(r) = R(r) + sum_j w_j(r) * (0.5 + sum_k b_k(d_jv) s_jk),

where R is the render with the new Gaussians black (everything in front of, behind and around
them), w_j(r) = T * alpha their forward weights (ExtrinSplat (CVPR 2026), Sec. 3.3, Eq. (2)),
d_jv the unit direction from view v's centre to Gaussian j, b_k the real SH basis (INRIA signs)
and s_jk the coefficients (one set a colour channel). The coefficients are found by linear least
squares over many views (each Gaussian's own small system, the new Gaussians that share a pixel
taken as one colour in each view) against a target in each view's hole: the view's own surroundings
carried into its hole (OpenCV's Telea inpainting of the view's render, below `_LOW_SIGMA` px),
with the fill's current grain above that scale, so each view's patch takes the colour that the
wall or bed around its own hole has from there, and a small ridge term keeps the coefficients
near their current values (the DC term) and near 0 (the higher ones) where few views see them.
The colour is clamped at 0 by the rasterizer; the targets lie in [0, 1], so the fit stays in
the linear range except at its extremes.
"""

from __future__ import annotations

import cv2
import numpy as np
import scipy.sparse as sp

from extrinsplat.edit.transforms import sh_basis
from extrinsplat.io.cameras import Camera
from extrinsplat.io.gaussians import SH_C0, Gaussians, concatenate
from extrinsplat.raster import INRIA, RasterSettings, contributions, render

__all__ = ["fit_fill_colours"]

_LOW_SIGMA = 2.0  # the targets take a view's inpainting below this scale (px), the current render's grain above
_MARGIN = 2  # a view's inpainting starts this many pixels outside its hole (past the hole's rim)
_FLOOR = 0.05  # the pull's floor, a fraction of the mean Gaussian's weight (for those barely seen)
_MIN_WEIGHT = 0.05  # a hole pixel is fitted where the new Gaussians hold at least this share of it


def fit_fill_colours(
    scene: Gaussians,
    new: Gaussians,
    cams: list[Camera],
    holes: list[np.ndarray],
    *,
    degree: int = 1,
    ridge: float = 0.1,
    settings: RasterSettings = INRIA,
) -> Gaussians:
    """The new Gaussians of a hole fill with SH coefficients fitted to how each view sees its hole.

    See the module docstring: in every view with a non-empty hole, the pixels of the hole where
    the new Gaussians hold at least 5 % of the weight are fitted by least squares, the render's
    colour there against a target: the view's render inpainted from its own surroundings of the
    hole (Telea from 2 px outside it, below 2 px) plus the render's own detail (above 2 px).
    Each Gaussian solves its own system (the new Gaussians sharing a pixel taken as one colour
    in each view). The ridge term adds `ridge` times C0^2 times the Gaussian's summed weight
    (plus 5 % of the mean one, for those barely seen) to the diagonal, pulling the DC term to
    its current value and the others to 0.

    Parameters
    ----------
    scene : Gaussians
        The scene without the object and without the new Gaussians (M Gaussians).
    new : Gaussians
        The n new Gaussians, in front of or among `scene`'s; their positions, shapes and
        opacities are kept.
    cams : list of Camera
        The views to fit, H_v x W_v pixels each.
    holes : list of numpy.ndarray
        (H_v, W_v) bool per camera: the pixels the removed object held; views with an empty hole
        are skipped.
    degree : int, optional
        SH degree of the fit, 0 (a colour a Gaussian) or 1 (a colour and its linear change with
        the view direction), at most the degree of `new`'s SH; higher coefficients are set to 0.
    ridge : float, optional
        Weight of the pull towards the current colour, relative to the data, > 0.
    settings : RasterSettings, optional
        Rasterizer conventions.

    Returns
    -------
    Gaussians
        `new` with its SH replaced, (n, K, 3) float32 with K as in `new`.

    Raises
    ------
    ValueError
        For a degree outside 0..1 or above `new`'s, a ridge <= 0, or holes that do not match the
        cameras.
    """
    k_new = new.sh.shape[1]
    if int(degree) != degree or not 0 <= degree <= 1 or (degree + 1) ** 2 > k_new:
        raise ValueError(f"degree must be 0 or 1 and at most the new Gaussians' SH degree, got {degree}")
    if not (np.isfinite(ridge) and ridge > 0):
        raise ValueError(f"ridge must be > 0, got {ridge}")
    if len(holes) != len(cams) or any(h.shape != (c.height, c.width) for h, c in zip(holes, cams)):
        raise ValueError("holes must be one (H, W) mask per camera")
    n, k = len(new), (int(degree) + 1) ** 2
    if not n:
        return new
    current = new.sh.astype(np.float64)
    full = concatenate([scene, new])
    gram = np.zeros((n, k, k))
    rhs = np.zeros((n, k, 3))
    for cam, hole in zip(cams, holes):
        if hole.any():
            _add_view(gram, rhs, full, len(scene), current, cam, hole, k, settings)
    seen = gram[:, 0, 0] / SH_C0**2  # each Gaussian's summed weight in the fit
    if not seen.any():
        return new
    pull = ridge * SH_C0**2 * (seen + _FLOOR * seen[seen > 0].mean())  # (n,)
    prior = np.zeros((n, k, 3))
    prior[:, 0] = current[:, 0]
    system = gram + pull[:, None, None] * np.eye(k)
    coeffs = np.linalg.solve(system, rhs + pull[:, None, None] * prior)
    sh = np.zeros_like(new.sh)
    sh[:, :k] = coeffs
    return new.replace(sh=sh.astype(new.sh.dtype))


def _add_view(gram, rhs, full, m_old, current, cam, hole, k, settings) -> None:
    """Add one view's observations of the new Gaussians to their normal equations (in place).

    Per new Gaussian j the view's equations are those of its pixels r, sum_i w_i(r) c_i = y(r)
    (y the target less the rest of the render), solved as if the new Gaussians that share a
    pixel had one colour (they are neighbours on one surface): c_j = sum_r w_j(r) y(r) /
    sum_r w_j(r) s(r), s(r) the new Gaussians' share of pixel r, with the weight
    sum_r w_j(r) s(r). Each Gaussian then fits its own SH to its views' colours (k x k systems),
    not one system over all of them.
    """
    shot = render(full, cam, settings=settings)
    labels = np.zeros(hole.shape, np.int32)
    ys, xs = np.nonzero(hole)
    labels[ys, xs] = np.arange(1, len(ys) + 1)
    w = contributions(full, cam, labels, settings=settings).level(0)[m_old:, 1:].tocsr()  # (n, <= pixels)
    m = w.shape[1]
    ys, xs = ys[:m], xs[:m]  # columns up to the largest label that occurs
    share = np.asarray(w.sum(axis=0)).ravel()
    use = share >= _MIN_WEIGHT
    if not use.any():
        return
    basis = _basis(full.means[m_old:] - cam.center, k)  # (n, k)
    colour = 0.5 + np.einsum("nk,nkc->nc", basis, current[:, :k])  # what the new Gaussians show now
    rgb = np.clip(shot.rgb, 0.0, 1.0).astype(np.float32)
    image = (rgb * 255 + 0.5).astype(np.uint8)
    around = _dilated(hole, _MARGIN)
    telea = cv2.inpaint(image, around.astype(np.uint8), 3, cv2.INPAINT_TELEA).astype(np.float32) / 255
    target = cv2.GaussianBlur(telea, (0, 0), _LOW_SIGMA) + rgb - cv2.GaussianBlur(rgb, (0, 0), _LOW_SIGMA)
    rest = shot.rgb[ys, xs] - w.T @ colour  # the render without the new Gaussians' colour
    y = np.clip(target[ys, xs], 0.0, 1.0) - rest
    w = w @ sp.diags(use.astype(np.float64))
    den = w @ share  # (n,)
    num = w @ y - 0.5 * den[:, None]  # (n, 3), the SH's part of the colour (the 0.5 offset taken out)
    gram += den[:, None, None] * basis[:, :, None] * basis[:, None, :]
    rhs += basis[:, :, None] * num[:, None, :]


def _basis(directions: np.ndarray, k: int) -> np.ndarray:
    """(n, k) real SH basis (the renderer's signs) of the directions (n, 3), made unit, k = 1 or 4."""
    d = directions / np.maximum(np.linalg.norm(directions, axis=1, keepdims=True), 1e-12)
    return sh_basis(d, 0 if k == 1 else 1)


def _dilated(mask: np.ndarray, r: int) -> np.ndarray:
    """A bool mask grown by r pixels (a (2r + 1)-square structuring element); r <= 0: as it is."""
    if r <= 0:
        return mask
    return cv2.dilate(mask.astype(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8)).astype(bool)
