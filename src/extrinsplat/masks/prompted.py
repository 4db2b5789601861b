"""Prompted selection: the Gaussians of object X in your own scene, from a box or a few clicks.

A step beyond ExtrinSplat (CVPR 2026): instead of automatic masks (Sec. 3.2) and a text query,
one object is picked by a prompt in one view, propagated to the others and lifted with the
paper's grouping (Sec. 3.3)::

    sel = select_by_prompt(g, cams, None, view=3, box=(56, 18, 190, 162))
    sel.gaussians                   # sorted Gaussian ids of the object
    g.subset(sel.gaussians)         # the object alone
    group_objects(g, cams, sel.label_images)   # (1, H, W) label images, like any other masks

How it works, for a few rounds or until the selection stops changing:

1. the prompt (box and/or points, in pixels of the prompt view's camera) gives a mask in that
   view, through a segmenter: any callable ``segment(image, box=, points=, labels=,
   init_mask=) -> bool mask (H, W)`` (or ``(masks (K, H, W), scores (K,))``, the best taken),
   e.g. a SAM decoder; OpenCV's GrabCut (``grabcut_segment``) when none is given;
2. the masks so far are lifted to 3D with one contributions pass per view: the Gaussians whose
   weight inside the masks beats their weight outside (W1 > W0 over the views with a mask),
   neutral points dropped, exactly as ``group_objects`` does;
3. the selection is rendered into the other views (its share of every pixel's weight, with the
   rest of the scene occluding it): the silhouette (share >= 0.5) is the prompt there, given
   as ``init_mask`` (the share itself: GrabCut makes it probable foreground, a band around it
   probable background, the rest background) together with its box and a few interior points
   (for SAM; GrabCut gets no sure pixels, so that a wrong part of the selection can drop out);
4. the refined masks of all views are lifted again (with ``mask_check``, a view whose mask the
   lifted selection's silhouette there does not reproduce is left out, and the rest lifted again).

The prompt view's mask stays as the prompt made it. Each round records the Jaccard index of the
selection with the previous round's (``history``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from extrinsplat.grouping.coherence import coherent_selection
from extrinsplat.grouping.group import group_objects
from extrinsplat.grouping.refine import refine_group, visibility_votes
from extrinsplat.io.cameras import Camera
from extrinsplat.io.gaussians import SH_C0, Gaussians
from extrinsplat.io.views import resolve_views
from extrinsplat.masks.propagation import (
    band_region,
    depth_clip,
    disagreeing_views,
    fill_small_holes,
    object_depth_range,
    prompt_from_alpha,
    silhouette_ious,
    spread_choice,
    visible_centres,
)
from extrinsplat.masks.segmenters import (
    as_uint8_rgb,
    box_pixels,
    checked_points,
    grabcut_segment,
    run_segmenter,
    sam_segmenter,
)
from extrinsplat.masks.surface import drop_hidden
from extrinsplat.raster import INRIA, RasterSettings, render

__all__ = [
    "RULES",
    "PromptRound",
    "PromptedSelection",
    "band_region",
    "grabcut_segment",
    "depth_clip",
    "disagreeing_views",
    "fill_small_holes",
    "load_view_image",
    "sam_segmenter",
    "select_by_prompt",
    "selection_alpha",
    "selection_share",
    "silhouette_ious",
]


# Named option sets of `select_by_prompt` (its ``rule``): the paper's rule alone, and the steps beyond
# it (visibility vote, hole filling, depth clip, growth band, mask check, graph cut, surface vote);
# docs/snowmiku_doll.md compares them.
RULES = {
    "paper": {},
    "clean": dict(
        visibility_tol=0.1, fill_holes=0.05, depth_tol=0.1, band=1.0, mask_check=0.8, coherence=0.3, surface_tol=3.0
    ),
}


# -- rendering and prompts from a selection -----------------------------------------------


def _indicator_rgb(g: Gaussians, cam: Camera, ids, settings: RasterSettings) -> np.ndarray:
    """(H, W, 3) render with indicator colours: red 1 on the selected Gaussians, green 1 on all.

    Red is then sum T * alpha over the selection and green over every Gaussian (Eq. (2) summed),
    the rest of the scene occluding; blue is 0.
    """
    ids = np.asarray(ids)
    inside = np.zeros(len(g), np.float32)
    inside[ids if ids.dtype == bool else ids.astype(np.int64)] = 1.0
    sh = np.zeros((len(g), 1, 3), np.float32)
    sh[:, 0, 0] = (inside - 0.5) / SH_C0
    sh[:, 0, 1] = 0.5 / SH_C0
    sh[:, 0, 2] = -0.5 / SH_C0
    return render(g.replace(sh=sh), cam, settings=settings, background=(0.0, 0.0, 0.0)).rgb


def selection_alpha(g: Gaussians, cam: Camera, ids, settings: RasterSettings = INRIA) -> np.ndarray:
    """The selected Gaussians' share of every pixel's weight, occlusion by the scene included.

    One render with indicator colours: the share is sum T * alpha over the selected Gaussians
    (the forward weight of ExtrinSplat, CVPR 2026, Sec. 3.3, Eq. (2)), with the rest of the
    scene in front of them occluding.

    Parameters
    ----------
    g : Gaussians
        The scene, N Gaussians.
    cam : Camera
        The view.
    ids : array_like
        (n,) int Gaussian ids in 0..N-1, or an (N,) bool mask.
    settings : RasterSettings, optional
        Rasterizer conventions.

    Returns
    -------
    numpy.ndarray
        (H, W) float32 share in [0, 1].
    """
    return _indicator_rgb(g, cam, ids, settings)[:, :, 0]


def selection_share(g: Gaussians, cam: Camera, ids, settings: RasterSettings = INRIA) -> np.ndarray:
    """The selection's share of every pixel's rendered weight, normalised by the pixel's weight.

    sum over the selection of T * alpha divided by the sum over all Gaussians (Eq. (2) summed),
    from the same indicator render as `selection_alpha`: a pixel belongs to the selection under the
    NVOS / SPIn-NeRF protocol where this share is at least 0.5.

    Parameters
    ----------
    g : Gaussians
        The scene, N Gaussians.
    cam : Camera
        The view.
    ids : array_like
        (n,) int Gaussian ids in 0..N-1, or an (N,) bool mask.
    settings : RasterSettings, optional
        Rasterizer conventions.

    Returns
    -------
    numpy.ndarray
        (H, W) float32 share in [0, 1]; 0 where nothing is rendered.
    """
    rgb = _indicator_rgb(g, cam, ids, settings)
    total = rgb[:, :, 1]
    return np.where(total > 1e-6, rgb[:, :, 0] / np.maximum(total, 1e-6), 0.0).astype(np.float32)


# -- images -------------------------------------------------------------------------------


def load_view_image(cam: Camera, source=None) -> np.ndarray:
    """The photo of a camera at the camera's size.

    Parameters
    ----------
    cam : Camera
        The camera.
    source : numpy.ndarray or str or pathlib.Path, optional
        An (H, W, 3) RGB array (uint8 or float in [0, 1]) or an image path; default
        ``cam.image_path``. Resized (PIL LANCZOS) when larger or smaller with the same aspect
        ratio (within 1 %).

    Returns
    -------
    numpy.ndarray
        (cam.height, cam.width, 3) uint8 RGB.

    Raises
    ------
    ValueError
        Naming the file, when there is no image, it cannot be read, or its aspect ratio differs.
    """
    if source is None:
        source = cam.image_path
        if source is None:
            raise ValueError(f"camera {cam.name!r} has no image_path; pass its image")
    if isinstance(source, (str, Path)):
        try:
            with Image.open(source) as im:
                image = np.asarray(im.convert("RGB"))
        except OSError as e:
            raise ValueError(f"cannot read the image of camera {cam.name!r}: {source} ({e})") from e
    else:
        image = as_uint8_rgb(source)
    h, w = image.shape[:2]
    if (w, h) == (cam.width, cam.height):
        return image
    if abs(w / h - cam.width / cam.height) > 0.01 * cam.width / cam.height:
        where = source if isinstance(source, (str, Path)) else "the given image"
        raise ValueError(
            f"{where}: {w}x{h} does not have the aspect ratio of camera {cam.name!r} ({cam.width}x{cam.height})"
        )
    return np.asarray(Image.fromarray(image).resize((cam.width, cam.height), Image.LANCZOS))


# -- selection ----------------------------------------------------------------------------


@dataclass(frozen=True)
class PromptRound:
    """One round of prompted selection.

    Attributes
    ----------
    round : int
        0 = the prompt view alone, then one per propagation.
    n_gaussians : int
        Size of the selection after the round.
    jaccard : float
        Jaccard index with the previous round's selection (NaN in round 0).
    mask_areas : dict of int to int
        {view index: mask area in pixels} of the masks lifted in this round.
    seconds : float
        Wall time of the round, in seconds.
    """

    round: int
    n_gaussians: int
    jaccard: float
    mask_areas: dict
    seconds: float


class _LabelImages(Sequence):
    """(1, H, W) int32 label images of every camera: 1 = the selected object, 0 elsewhere."""

    def __init__(self, cams, masks: dict):
        self._shapes = [(c.height, c.width) for c in cams]
        self._masks = masks

    def __len__(self) -> int:
        return len(self._shapes)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(len(self))[i]]
        i = range(len(self))[i]
        if i in self._masks:
            return self._masks[i][None].astype(np.int32)
        return np.zeros((1, *self._shapes[i]), np.int32)


@dataclass(frozen=True, eq=False)
class PromptedSelection:
    """The result of `select_by_prompt`.

    Attributes
    ----------
    gaussians : numpy.ndarray
        (M,) int64 sorted ids of the selected Gaussians.
    view : int
        The prompt view (camera index).
    views : numpy.ndarray
        (V',) int64 camera indices that took part (the prompt view first).
    masks : dict of int to numpy.ndarray
        {view index: (H, W) bool} the final mask of each of those views.
    history : tuple of PromptRound
        One per round.
    label_images : Sequence
        Over all cameras, (1, H, W) int32 label images (1 = the object), usable as
        ``group_objects``' masks.
    """

    gaussians: np.ndarray
    view: int
    views: np.ndarray
    masks: dict
    history: tuple
    label_images: Sequence


def _jaccard(a: np.ndarray, b: np.ndarray) -> float:
    union = np.union1d(a, b).size
    return 1.0 if union == 0 else np.intersect1d(a, b, assume_unique=True).size / union


def _scene_depth(g, cams, v: int, depths: dict, settings) -> np.ndarray:
    """View v's rendered scene depth, rendered once and kept in `depths`."""
    if v not in depths:
        depths[v] = render(g, cams[v], settings=settings).depth
    return depths[v]


def _lift(g, cams, masks: dict, tau_h, tau_alpha, neutral, settings, margin=None, visibility_tol=None, depths=None):
    """Sorted ids of the Gaussians of one object given its masks {view: (H, W) bool}.

    With `margin` and/or `visibility_tol`, the group is refined (grouping.refine): members of
    margin (W1 - W0) / (W1 + W0) below `margin` dropped, and members seen (unoccluded, their
    centre within visibility_tol of the rendered depth) outside the masks in more views than
    inside them dropped.
    """
    order = sorted(masks)
    groups = group_objects(
        g,
        [cams[v] for v in order],
        [masks[v][None].astype(np.int32) for v in order],
        tau_h,
        tau_alpha,
        neutral=neutral,
        settings=settings,
    )
    if not len(groups):
        return np.zeros(0, np.int64)
    ids = groups.gaussians(0).astype(np.int64)
    if margin is not None:
        m = groups.members
        margins = np.asarray(groups.diagnostics["member_margin"])[m.indptr[0] : m.indptr[1]]
        ids = refine_group(g, ids, margins=margins, margin=margin)
    if visibility_tol is not None and len(ids):
        for v in masks:
            _scene_depth(g, cams, v, depths, settings)
        inside, outside = visibility_votes(g, cams, masks, ids, depths, visibility_tol)
        ids = ids[outside <= inside]
    return ids


def _coherent_lift(g, cams, masks, lam, tau_h, tau_alpha, neutral, settings, margin, visibility_tol, depths):
    """The masks' lift decided jointly (`grouping.coherent_selection`), the votes as evidence."""
    ids = _lift(g, cams, masks, tau_h, tau_alpha, neutral, settings, margin=margin)
    inside = outside = None
    if visibility_tol is not None and len(ids):
        for v in masks:
            _scene_depth(g, cams, v, depths, settings)
        inside, outside = visibility_votes(g, cams, masks, ids, depths, visibility_tol)
    return coherent_selection(g, cams, masks, ids, lam, inside=inside, outside=outside, settings=settings)


def select_by_prompt(
    g: Gaussians,
    cams: Sequence[Camera],
    images,
    view: int | str,
    box=None,
    points=None,
    labels=None,
    *,
    segmenter: Callable | None = None,
    rounds: int = 3,
    views=None,
    min_jaccard: float = 0.98,
    rule: str = "paper",
    tau_h: float = 0.9,
    tau_alpha: float = 0.1,
    neutral: str = "both",
    margin: float | None = None,
    visibility_tol: float | None = None,
    fill_holes: float | None = None,
    depth_tol: float | None = None,
    band: float | None = None,
    mask_check: float | None = None,
    min_visible: float | None = None,
    behind_tol: float | None = None,
    surface_tol: float | None = None,
    coherence: float | None = None,
    spread: int | None = None,
    spread_from=None,
    check_margin: float | None = None,
    settings: RasterSettings = INRIA,
) -> PromptedSelection:
    """The Gaussians of the object a box and/or points show in one view (see the module docstring).

    Parameters
    ----------
    g : Gaussians
        The scene, N Gaussians.
    cams : sequence of Camera
        V cameras.
    images : sequence or None
        None (read each camera's image_path), or a sequence over cams of (H, W, 3) arrays or
        paths; resized to the cameras' sizes when needed.
    view : int or str
        The prompt view: camera index or name.
    box : array_like, optional
        (x0, y0, x1, y1) in pixels of ``cams[view]``.
    points : array_like, optional
        (n, 2) float (x, y) in pixels of ``cams[view]``.
    labels : array_like, optional
        (n,) int, 1 = object / 0 = background (default all 1).
    segmenter : callable, optional
        ``segment(image, box=, points=, labels=, init_mask=)`` -> mask (H, W) or
        (masks (K, H, W), scores (K,)); default `grabcut_segment`.
    rounds : int, optional
        Propagation rounds after the prompt view's own (0 = lift the prompt mask only).
    views : int or sequence of int, optional
        The views to propagate into: None (all), an int stride or indices; the prompt view is
        always used.
    min_jaccard : float, optional
        Stop early once a round changes the selection less than this (Jaccard index).
    rule : {"paper", "clean"}, optional
        Defaults of margin, visibility_tol, fill_holes, depth_tol, band, mask_check, coherence
        and surface_tol: "paper" (default) lifts every mask by the paper's rule alone (all None);
        "clean" is the set measured best on the "tune" views of the real Snow Miku scene
        (``RULES["clean"]``: visibility_tol 0.1, fill_holes 0.05, depth_tol 0.1, band 1.0,
        mask_check 0.8, coherence 0.3, surface_tol 3; see docs/snowmiku_doll.md). An option
        given explicitly overrides its preset.
    tau_h, tau_alpha : float, optional
        Entropy and opacity thresholds of neutral points, as in ``group_objects``.
    neutral : str, optional
        Neutral-point mode, as in ``group_objects``.
    margin : float, optional
        Beyond the paper: keep only Gaussians of (W1 - W0) / (W1 + W0) >= margin (None: the
        paper's W1 > W0).
    visibility_tol : float, optional
        Beyond the paper: after every lift, drop the Gaussians whose centre is seen (no deeper
        than the rendered depth by this fraction of it) outside the masks in more views than
        inside them: background seen through the object (`grouping.refine.visibility_votes`).
        None (default): the paper's rule alone; 0.1 is a good value on real scenes.
    fill_holes : float, optional
        Beyond the paper: fill every hole of each view's mask smaller than this fraction of the
        mask's area (`fill_small_holes`: the object's parts of another colour). None: masks as
        the segmenter gives them.
    depth_tol : float, optional
        Beyond the paper: in the propagated views, drop the mask's pixels whose rendered scene
        depth is outside the depth range of the selection's visible centres there, widened by
        this fraction (`depth_clip`). None: no clipping.
    band : float, optional
        With the default segmenter (GrabCut), beyond the paper's route: in the propagated views,
        the object may grow past the rendered silhouette's bounding box, within a band of this
        fraction of the square root of the silhouette's area (probable background): how far a
        round may grow it. None: the rule's (1.0 under "clean"; under "paper" GrabCut keeps to
        the silhouette's box, band 0.2). Objects larger than the prompt view shows of them (a
        bed, a door) need it; the depth clip (depth_tol) then bounds the growth.
    mask_check : float, optional
        Beyond the paper, in (0, 1]: after each round's lift, the selection is rendered into
        the propagated views, and a view whose mask's IoU with that silhouette is below this
        fraction of the median IoU over those views is left out of the round (its mask
        disagrees with the consensus of the others: `disagreeing_views`); the masks left are
        lifted again. A view left out is segmented afresh in the next round. None: every mask
        is kept (0.8 under "clean").
    min_visible : float, optional
        Beyond the paper, > 0: a view is propagated into only where it sees at least this
        fraction as many of the selection's centres as the prompt view does
        (`visible_centres`): where the object is hidden, the few members seen are strays, and
        their silhouette grows into whatever surrounds them. None (both rules): every view where
        the selection's silhouette is not empty.
    behind_tol : float, optional
        Beyond the paper, > 0: after the last round, drop the members whose centre, in at least
        half of the views whose masks hold it, lies deeper than the object's far end there (the
        depth range of its visible centres) by more than this fraction: what the object hides
        (`behind_votes`). None: no such vote.
    surface_tol : float, optional
        Beyond the paper, > 0: after the last round (and behind_tol), drop the members no view
        sees that lie behind the selection's own rendered surface (by more than this many times
        its depth spread) in most views, or outside the masks of two views that show the
        object (`masks.surface.drop_hidden`). None: no such vote.
    coherence : float, optional
        Beyond the paper, >= 0: after the last round, the Gaussians are decided jointly by a
        graph cut over their 3D neighbours (`grouping.coherent_selection`; the visibility vote
        joins its evidence) with this pairwise weight. None: each Gaussian decided alone.
    spread : int, optional
        Beyond the paper, >= 1: of `views`, propagate into only this many, those that see the
        prompt's first selection from the most different directions (`spread_choice`; with
        min_visible, of those that pass it); with spread_from, all of `views` and this many
        more of spread_from. None: all of `views`.
    spread_from : int or sequence of int, optional
        With spread, the views to add from (as `views`).
    check_margin : float, optional
        Beyond the paper, in [0, 0.5]: the mask check counts only the pixels where the
        selection's share is at least this far from one half (`silhouette_ious`). None: all.
    settings : RasterSettings, optional
        Rasterizer conventions.

    Returns
    -------
    PromptedSelection
        The selected Gaussians, the masks and the history of the rounds.

    Raises
    ------
    ValueError
        For an unknown view, no or invalid prompt, negative rounds, images that do not match the
        cameras, or a prompt whose mask is empty or holds no Gaussian.
    """
    if rule not in RULES:
        raise ValueError(f"rule must be one of {', '.join(RULES)}, got {rule!r}")
    preset = RULES[rule]
    margin = preset.get("margin") if margin is None else margin
    visibility_tol = preset.get("visibility_tol") if visibility_tol is None else visibility_tol
    fill_holes = preset.get("fill_holes") if fill_holes is None else fill_holes
    depth_tol = preset.get("depth_tol") if depth_tol is None else depth_tol
    band = preset.get("band") if band is None else band
    mask_check = preset.get("mask_check") if mask_check is None else mask_check
    min_visible = preset.get("min_visible") if min_visible is None else min_visible
    behind_tol = preset.get("behind_tol") if behind_tol is None else behind_tol
    surface_tol = preset.get("surface_tol") if surface_tol is None else surface_tol
    coherence = preset.get("coherence") if coherence is None else coherence
    cams = list(cams)
    view = _view_index(cams, view)
    if rounds < 0:
        raise ValueError(f"rounds must be >= 0, got {rounds}")
    if band is not None and not band > 0:
        raise ValueError(f"band must be > 0, got {band}")
    if mask_check is not None and not 0 < mask_check <= 1:
        raise ValueError(f"mask_check must be in (0, 1], got {mask_check}")
    if min_visible is not None and not min_visible > 0:
        raise ValueError(f"min_visible must be > 0, got {min_visible}")
    for name, tol in (("behind_tol", behind_tol), ("surface_tol", surface_tol)):
        if tol is not None and not tol > 0:
            raise ValueError(f"{name} must be > 0, got {tol}")
    if coherence is not None and not coherence >= 0:
        raise ValueError(f"coherence must be >= 0, got {coherence}")
    if check_margin is not None and not 0 <= check_margin <= 0.5:
        raise ValueError(f"check_margin must be in [0, 0.5], got {check_margin}")
    if spread is not None and not (isinstance(spread, (int, np.integer)) and spread >= 1):
        raise ValueError(f"spread must be an int >= 1, got {spread!r}")
    if images is not None and len(images) != len(cams):
        raise ValueError(f"images has {len(images)} entries but there are {len(cams)} cameras")
    segmenter = grabcut_segment if segmenter is None else segmenter
    others = [int(v) for v in resolve_views(views, len(cams)) if v != view]
    cache: dict[int, np.ndarray] = {}

    def image(v):
        if v not in cache:
            cache[v] = load_view_image(cams[v], None if images is None else images[v])
        return cache[v]

    start = time.perf_counter()
    cam = cams[view]
    if box is None and points is None:
        raise ValueError("give a box and/or points in the prompt view")
    if box is not None:
        box = box_pixels(box, cam.width, cam.height)
    pts, labs = checked_points(points, labels, cam.width, cam.height)
    prompt = dict(box=box, points=pts if len(pts) else None, labels=labs if len(pts) else None, init_mask=None)
    masks = {view: run_segmenter(segmenter, image(view), **prompt)}
    if fill_holes is not None:
        masks[view] = fill_small_holes(masks[view], fill_holes)
    if not masks[view].any():
        raise ValueError(f"the prompt gives an empty mask in view {view} ({cam.name!r})")
    depths: dict[int, np.ndarray] = {}

    def scene_depth(v):
        return _scene_depth(g, cams, v, depths, settings)

    rules = dict(margin=margin, visibility_tol=visibility_tol, depths=depths)
    ids = _lift(g, cams, masks, tau_h, tau_alpha, neutral, settings, **rules)
    if len(ids) == 0:
        raise ValueError(
            f"the prompt's mask in view {view} ({cam.name!r}) holds no Gaussian of the scene: "
            "does this camera see the scene, and is it the photo's camera?"
        )
    history = [PromptRound(0, len(ids), float("nan"), {view: int(masks[view].sum())}, time.perf_counter() - start)]
    if spread is not None:
        pool = others if spread_from is None else [int(v) for v in resolve_views(spread_from, len(cams)) if v != view]
        others = spread_choice(
            g, cams, ids, view, pool, spread, min_visible, scene_depth, [] if spread_from is None else others
        )
    for r in range(1, rounds + 1):
        if not others or len(ids) == 0:
            break
        start = time.perf_counter()
        masks = {view: masks[view]}
        seen = None if min_visible is None else visible_centres(g, cam, ids, scene_depth(view))
        for v in others:
            if seen is not None and visible_centres(g, cams[v], ids, scene_depth(v)) < min_visible * seen:
                continue  # the object is hidden here: what it sees of the selection are strays
            alpha = selection_alpha(g, cams[v], ids, settings)
            if not (alpha >= 0.5).any():
                continue  # the object is not visible in this view
            pbox, ppts, plabs = prompt_from_alpha(alpha)
            if segmenter is grabcut_segment and band is not None:  # free to grow past the box
                width = max(2, int(round(band * np.sqrt((alpha >= 0.5).sum()))))
                mask = grabcut_segment(image(v), init_mask=alpha, band_px=width)
            else:
                if segmenter is grabcut_segment:  # its colour models decide; no sure pixels
                    ppts = plabs = None
                mask = run_segmenter(segmenter, image(v), box=pbox, points=ppts, labels=plabs, init_mask=alpha)
            if fill_holes is not None:
                mask = fill_small_holes(mask, fill_holes)
            if depth_tol is not None and mask.any():
                span = object_depth_range(g, cams[v], ids, scene_depth(v))
                if span is not None:
                    mask = depth_clip(mask, depths[v], *span, depth_tol)
            if mask.any():
                masks[v] = mask
        new_ids = _lift(g, cams, masks, tau_h, tau_alpha, neutral, settings, **rules)
        if mask_check is not None and len(new_ids) and len(masks) > 2:
            share = {v: selection_alpha(g, cams[v], new_ids, settings) for v in masks if v != view}
            out = disagreeing_views(silhouette_ious(masks, share, check_margin), mask_check)
            if out:
                masks = {v: m for v, m in masks.items() if v not in out}
                new_ids = _lift(g, cams, masks, tau_h, tau_alpha, neutral, settings, **rules)
        jac = _jaccard(ids, new_ids)
        ids = new_ids
        areas = {v: int(m.sum()) for v, m in masks.items()}
        history.append(PromptRound(r, len(ids), jac, areas, time.perf_counter() - start))
        if jac >= min_jaccard:
            break
    if coherence is not None and len(ids):  # the last round's lift again, decided jointly
        ids = _coherent_lift(
            g, cams, masks, coherence, tau_h, tau_alpha, neutral, settings, margin, visibility_tol, depths
        )
    if (behind_tol is not None or surface_tol is not None) and len(ids):  # votes over the last round's views
        ids = drop_hidden(g, cams, masks, ids, scene_depth, view, behind_tol, surface_tol, settings)
    used = np.array([view] + [v for v in others if v in masks], np.int64)
    return PromptedSelection(ids, view, used, masks, tuple(history), _LabelImages(cams, masks))


def _view_index(cams: Sequence[Camera], view) -> int:
    if isinstance(view, str):
        names = [c.name for c in cams]
        if view not in names:
            raise ValueError(f"no camera named {view!r}")
        return names.index(view)
    if not isinstance(view, (int, np.integer)) or isinstance(view, bool):
        raise ValueError(f"view must be a camera index or name, got {type(view).__name__} {view!r}")
    if not -len(cams) <= view < len(cams):
        raise ValueError(f"view {view} is out of range for {len(cams)} cameras")
    return range(len(cams))[int(view)]
