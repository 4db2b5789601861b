"""Pictures of a selection: highlighted over the dimmed scene, alone, and the scene before and after an edit."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from extrinsplat.edit.selection import selection_ids
from extrinsplat.edit.transforms import _rgb, _strength, _tinted_sh
from extrinsplat.io.cameras import Camera
from extrinsplat.io.gaussians import Gaussians
from extrinsplat.raster import INRIA, RasterSettings, render

__all__ = ["BeforeAfter", "HighlightRender", "before_after_render", "highlight_render"]


@dataclass
class HighlightRender:
    """Pictures of a selection in one view.

    Attributes
    ----------
    highlight : numpy.ndarray
        (H, W, 3) float32 RGB: the scene with every other Gaussian dimmed (and the selection
        optionally tinted), so the selection stands out where it is seen.
    alone : numpy.ndarray
        (H, W, 3) float32 RGB: the selected Gaussians alone over the background.
    alpha : numpy.ndarray
        (H, W) float32 accumulated opacity of the selected Gaussians alone.
    """

    highlight: np.ndarray
    alone: np.ndarray
    alpha: np.ndarray


def highlight_render(
    g: Gaussians,
    cam: Camera,
    ids,
    dim: float = 0.3,
    color=(1.0, 0.8, 0.0),
    strength: float = 0.35,
    background=(0.0, 0.0, 0.0),
    alone_background=(1.0, 1.0, 1.0),
    settings: RasterSettings = INRIA,
) -> HighlightRender:
    """Render the selection highlighted over the dimmed scene, and the selection alone.

    The highlight is one render of the whole scene, so occlusion is that of the scene; `alone`
    and `alpha` render the selection only (what the LERF protocols threshold).

    Parameters
    ----------
    g : Gaussians
        The scene, N Gaussians.
    ids : array_like
        The selection: (n,) integer Gaussian ids in 0..N-1, or an (N,) boolean mask.
    cam : Camera
        The view.
    dim : float, optional
        Brightness kept by the other Gaussians (colour x dim), in [0, 1].
    color : array_like, optional
        (3,) RGB tint of the selected Gaussians, in [0, 1].
    strength : float, optional
        Tint strength in [0, 1]; 0 keeps their own colours.
    background : array_like, optional
        (3,) RGB background of the highlight, in [0, 1].
    alone_background : array_like, optional
        (3,) RGB background of the selection alone, in [0, 1].
    settings : RasterSettings, optional
        Rasterizer conventions.

    Returns
    -------
    HighlightRender
        The highlight, the selection alone and its opacity, each (H, W[, 3]) float32.

    Raises
    ------
    ValueError
        For an invalid selection, dim, color or strength.
    """
    ids = selection_ids(g, ids)
    dim = _strength(dim, "dim")
    others = np.ones(len(g), bool)
    others[ids] = False
    sh = g.sh.copy()
    sh[others] = _tinted_sh(g.sh[others], np.zeros(3), 1.0 - dim)
    sh[ids] = _tinted_sh(g.sh[ids], _rgb(color, "color"), _strength(strength))
    highlight = render(g.replace(sh=sh), cam, settings=settings, background=background).rgb
    alone = render(g.subset(ids), cam, settings=settings, background=alone_background)
    return HighlightRender(highlight, alone.rgb, alone.alpha)


@dataclass
class BeforeAfter:
    """One view of a scene before and after an edit.

    Attributes
    ----------
    before, after : numpy.ndarray
        (H, W, 3) float32 RGB renders of the scene and of the edited scene.
    change : numpy.ndarray
        (H, W) float32 mean absolute RGB difference, in [0, 1]: where the edit shows.
    """

    before: np.ndarray
    after: np.ndarray
    change: np.ndarray


def before_after_render(
    g: Gaussians,
    edited: Gaussians,
    cam: Camera,
    background=(0.0, 0.0, 0.0),
    settings: RasterSettings = INRIA,
) -> BeforeAfter:
    """Render a scene and its edited copy (e.g. ``remove(g, ids)``) in one view.

    Parameters
    ----------
    g : Gaussians
        The scene before the edit.
    edited : Gaussians
        The scene after it (any number of Gaussians).
    cam : Camera
        The view.
    background : array_like, optional
        (3,) RGB background of both renders, in [0, 1].
    settings : RasterSettings, optional
        Rasterizer conventions.

    Returns
    -------
    BeforeAfter
        Both renders and their difference.
    """
    before = render(g, cam, settings=settings, background=background).rgb
    after = render(edited, cam, settings=settings, background=background).rgb
    return BeforeAfter(before, after, np.abs(before - after).mean(axis=2).astype(np.float32))
