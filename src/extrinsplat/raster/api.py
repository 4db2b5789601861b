"""The rasterizer's functional surface: render, contributions, render_labels and their results.

Each function projects the Gaussians (projection.py), bins them into depth-ordered tile lists
(binning.py) and runs one of the compositing kernels (composite.py), or hands the view to the
CUDA twin (cuda/) when a GPU backend is asked for. Label images are readied by labels.py, and
the contributions kernel's records merged into a sparse matrix by records.py.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from extrinsplat.io.cameras import Camera
from extrinsplat.io.gaussians import Gaussians
from extrinsplat.raster.binning import TileBins, bin_tiles
from extrinsplat.raster.composite import _contrib_kernel, _count_tile_slots, _label_render_kernel, _render_kernel
from extrinsplat.raster.labels import centre_labels, prepare_labels, with_original_ids
from extrinsplat.raster.projection import Projection, check_inputs, project
from extrinsplat.raster.records import DENSE_COLUMNS, merge_records
from extrinsplat.raster.settings import INRIA, RasterSettings, kernel_params
from extrinsplat.raster.workspace import scratch

__all__ = [
    "BACKENDS",
    "Contributions",
    "DENSE_COLUMNS",
    "LabelRender",
    "RenderResult",
    "contributions",
    "contributions_prepared",
    "prepare_labels",
    "render",
    "render_labels",
    "resolve_backend",
]

log = logging.getLogger(__name__)
BACKENDS = ("cpu", "cuda", "auto")
_auto_choice: list[str] = []  # what backend="auto" chose last (it is logged when it changes)


def _log_auto(choice: str, why: str) -> None:
    if _auto_choice != [choice]:
        _auto_choice[:] = [choice]
        log.info("backend='auto': using %s", why)


@dataclass
class RenderResult:
    """One rendered view.

    rgb    (H, W, 3) float32  colour composited over the background (not clamped)
    alpha  (H, W)    float32  accumulated opacity 1 - T
    depth  (H, W)    float32  expected view depth sum(w z) / alpha (0 where alpha = 0)
    n_evaluated      int      Gaussian-pixel pairs the compositing evaluated (a work measure;
                              the GPU evaluates every live pixel of a tile, so it counts more)
    backend          str      "cpu" or "cuda": where it was computed
    """

    rgb: np.ndarray
    alpha: np.ndarray
    depth: np.ndarray
    n_evaluated: int = 0
    backend: str = "cpu"


@dataclass
class Contributions:
    """Forward weights of every Gaussian in one view, split by the labels of the pixels.

    weights        (N, n_columns) scipy.sparse.csr_matrix, float32: entry (g, level_offsets[l] + k)
                   is the sum of T * alpha of Gaussian g over the pixels whose label at level l
                   is k (k = 0, no object, included). Only pairs that occur are stored.
    level_offsets  (L + 1,) int64: the columns of level l are level_offsets[l] : level_offsets[l+1]
    total          (N,) float64: sum of T * alpha over all pixels (the row sums of any level)
    visible        (N,) bool: the Gaussian received weight in this view (total > 0)
    centre_labels  (L, N) int32: label under the projected centre at each level, for visible
                   Gaussians whose centre falls inside the image; -1 otherwise
    view           camera name
    backend        "cpu" or "cuda": where it was computed
    """

    weights: sp.csr_matrix
    level_offsets: np.ndarray
    total: np.ndarray
    visible: np.ndarray
    centre_labels: np.ndarray
    view: str = ""
    backend: str = "cpu"

    @property
    def n_levels(self) -> int:
        """Number of label levels L."""
        return self.level_offsets.shape[0] - 1

    def level(self, level: int) -> sp.csr_matrix:
        """(N, max_label + 1) weights of one level: column k = label k."""
        return self.weights[:, self.level_offsets[level] : self.level_offsets[level + 1]]


@dataclass
class LabelRender:
    """Per-pixel winning label of per-Gaussian labels.

    labels   (L, H, W) int32    the label whose Gaussians summed the largest T * alpha (0 if none)
    weights  (L, H, W) float32  that label's summed weight
    alpha    (H, W)    float32  accumulated opacity
    """

    labels: np.ndarray
    weights: np.ndarray
    alpha: np.ndarray


def resolve_backend(backend: str) -> str:
    """Where a requested backend runs: "cpu" or "cuda".

    Parameters
    ----------
    backend : str
        "cpu", "cuda" or "auto" (the GPU when numba.cuda can use one; its choice is logged at
        INFO, once, and again whenever it changes).

    Returns
    -------
    str
        "cpu" or "cuda".

    Raises
    ------
    ValueError
        For another backend name.
    RuntimeError
        For "cuda" where it cannot run, saying why.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "cpu":
        return "cpu"
    try:
        from extrinsplat.raster.cuda import launch as cuda_backend
    except ImportError as exc:  # numba without its CUDA target
        if backend == "cuda":
            raise RuntimeError(f"backend='cuda' needs numba.cuda, which cannot be imported: {exc}") from exc
        _log_auto("cpu", f"the CPU (numba.cuda cannot be imported: {exc})")
        return "cpu"
    if cuda_backend.is_available():
        if backend == "auto":
            where = "the numba.cuda simulator" if cuda_backend.is_simulator() else "the GPU"
            _log_auto("cuda", f"CUDA ({where})")
        return "cuda"
    if backend == "cuda":
        raise RuntimeError(
            "backend='cuda' needs an NVIDIA GPU with its driver and the CUDA extra "
            f"(pip install 'extrinsplat[cuda]'); {cuda_backend.unavailable_reason()}"
        )
    _log_auto("cpu", "the CPU (no usable CUDA GPU)")
    return "cpu"


def rasterize_setup(
    g: Gaussians, cam: Camera, settings: RasterSettings, colours: bool = True
) -> tuple[Projection, TileBins]:
    """Projection and tile lists of one view, shared by all kernels.

    Projection and tile lists of one view (shared by all kernels); colours=False for the
    kernels that do not read them (see project).
    """
    proj = project(g, cam, settings, workspace=scratch, colours=colours)
    return proj, bin_tiles(proj, cam.width, cam.height, workspace=scratch)


def render(
    g: Gaussians,
    cam: Camera,
    settings: RasterSettings = INRIA,
    background=(0.0, 0.0, 0.0),
    backend: str = "cpu",
) -> RenderResult:
    """Render a view: colour, alpha and depth, by front-to-back alpha compositing.

    Each pixel composites the depth-sorted Gaussians that reach it,
    C(p) = sum_i c_i alpha_i prod_{j<i} (1 - alpha_j) (ExtrinSplat (CVPR 2026), Sec. 2.1,
    Eq. (1)), with the INRIA rules (alpha clamp, skip below alpha_min, stop at t_min).

    Parameters
    ----------
    g : Gaussians
        The scene (N Gaussians, SH degree 0-3).
    cam : Camera
        The view (H x W pixels).
    settings : RasterSettings
        Rasterization constants (INRIA by default; GSPLAT for gsplat's conventions).
    background : sequence of 3 floats
        RGB in [0, 1], composited behind the Gaussians with the final transmittance.
    backend : str
        "cpu", "cuda" (numba.cuda, the same results to float rounding) or "auto".

    Returns
    -------
    RenderResult
        rgb (H, W, 3) float32, alpha (H, W) float32 = 1 - T, depth (H, W) float32 in scene units
        (expected view depth, 0 where alpha = 0), n_evaluated and the backend used.

    Raises
    ------
    ValueError
        For a background outside [0, 1] or an unknown backend.
    TypeError
        When g, cam or settings are not a Gaussians, a Camera and a RasterSettings.
    RuntimeError
        For backend="cuda" where CUDA cannot run.
    """
    background = _checked_background(background)
    if resolve_backend(backend) == "cuda":
        from extrinsplat.raster.cuda import launch as cuda_backend

        check_inputs(g, cam, settings)
        return RenderResult(*cuda_backend.render(g, cam, settings, background), backend="cuda")
    proj, bins = rasterize_setup(g, cam, settings)
    srt = bins.sorted  # per-Gaussian kernel inputs in depth order
    h, w = cam.height, cam.width
    rgb = np.empty((h, w, 3), np.float32)
    alpha = np.empty((h, w), np.float32)
    depth = np.empty((h, w), np.float32)
    evaluated = np.empty(bins.tile_start.shape[0] - 1, np.int64)
    _render_kernel(
        bins.tile_start, bins.entries, bins.rows, bins.grid[0], w, h, srt.packed, srt.opacities,
        srt.depths, kernel_params(settings),
        settings.exact_exp, (background[0], background[1], background[2]), rgb, alpha, depth, evaluated,
    )  # fmt: skip
    return RenderResult(rgb, alpha, depth, int(evaluated.sum()))


def _checked_background(background) -> np.ndarray:
    """(3,) float32 RGB in [0, 1], or ValueError naming the argument."""
    try:
        rgb = np.asarray(background, np.float64)
    except (TypeError, ValueError):
        rgb = None
    if rgb is None or rgb.shape != (3,) or not np.isfinite(rgb).all() or rgb.min() < 0 or rgb.max() > 1:
        raise ValueError(f"background must be an RGB triple in [0, 1], got {background!r}")
    return rgb.astype(np.float32)


# Room for this many records per (tile entry, level) before a tile is run again with room for
# one per (entry, label slot of the tile): on real scenes only a handful of tiles a view need
# more. Counting every tile's slots first, for exact room, would cost a pass over all tiles.
RECORDS_PER_LEVEL = 2
# Room kept after the tiles' own, for the tiles run again, as a fraction of theirs.
RESERVE_FRACTION = 0.125


def _tile_records(bins: TileBins, cam: Camera, labels, level_offsets, zero_from, settings):
    """Run the contributions kernel over every tile.

    Run the contributions kernel over every tile: (rec_start, rec_count, rec_rank, rec_col,
    rec_weight), tile t's records at rec_start[t] : rec_start[t] + rec_count[t] (see
    _contrib_kernel). Each tile first gets room for RECORDS_PER_LEVEL records per (entry,
    level); the few tiles that need more are run again, with exact room, in a reserve after
    the others (grown if it is too small).
    """
    srt, (grid_x, grid_y) = bins.sorted, bins.grid
    entries_per_tile = np.diff(bins.tile_start)
    room = entries_per_tile * (RECORDS_PER_LEVEL * labels.shape[0])
    rec_start = np.cumsum(room) - room  # each tile's first record
    used = int(room.sum())
    reserve = int(RESERVE_FRACTION * used)
    rec_rank = scratch.array("records.rank", used + reserve, np.int32)
    rec_col = scratch.array("records.col", used + reserve, np.int32)
    rec_weight = scratch.array("records.weight", used + reserve, np.float32)
    rec_end, rec_count = rec_start + room, np.empty_like(room)

    def run(tiles, records):
        _contrib_kernel(
            tiles, bins.tile_start, bins.entries, bins.rows, grid_x, cam.width, cam.height, labels,
            level_offsets, zero_from, srt.packed, srt.opacities, kernel_params(settings),
            settings.exact_exp, rec_start, rec_end, *records, rec_count,
        )  # fmt: skip

    records = (rec_rank, rec_col, rec_weight)
    run(np.arange(grid_x * grid_y), records)
    again = np.flatnonzero(rec_count < 0)
    if again.size:
        needed = entries_per_tile[again] * _count_tile_slots(labels, grid_x, again)
        rec_start[again] = used + np.cumsum(needed) - needed
        rec_end[again] = rec_start[again] + needed
        extra = int(needed.sum())
        if extra > reserve:  # rare: fresh arrays with the records so far
            records = tuple(np.concatenate([a[:used], np.empty(extra, a.dtype)]) for a in records)
        run(again, records)
    return (rec_start, rec_count, *records)


def contributions(
    g: Gaussians,
    cam: Camera,
    labels,
    settings: RasterSettings = INRIA,
    backend: str = "cpu",
) -> Contributions:
    """Per-Gaussian forward weights T * alpha summed per (level, label), in one rasterization.

    The weight of Gaussian G at pixel r is w(r, G) = T * alpha, its share of the pixel in the
    compositing (ExtrinSplat (CVPR 2026), Sec. 3.3, Eq. (2)); this sums it over the pixels of
    each label of each level, the per-view term of Eq. (3).

    Parameters
    ----------
    g : Gaussians
        The scene (N Gaussians).
    cam : Camera
        The view (H x W pixels).
    labels : (L, H, W) or (H, W) integer array
        Label images, one per level; 0 = no object, ids up to 2^31 - 1.
    settings : RasterSettings
        Rasterization constants.
    backend : str
        "cpu", "cuda" (numba.cuda, the same results to float rounding) or "auto".

    Returns
    -------
    Contributions
        weights (N, columns) CSR float32 with column level_offsets[l] + k for label k of level
        l, total (N,) float64, visible (N,) bool, centre_labels (L, N) int32 (see Contributions).

    Raises
    ------
    ValueError
        For labels of another shape, not integers, negative or beyond int32.
    RuntimeError
        For backend="cuda" where CUDA cannot run.
    """
    labels, level_offsets, originals = prepare_labels(labels, cam)  # very large ids: numbered small
    c = contributions_prepared(g, cam, labels, level_offsets, settings, backend)
    return c if originals is None else with_original_ids(c, originals)


def contributions_prepared(
    g, cam, labels, level_offsets, settings=INRIA, backend="cpu", zero_from=None, sort_columns=True
) -> Contributions:
    """Contributions of label images already readied by prepare_labels.

    For the stages that stream many views through one pass (grouping, association): the labels
    are checked once by prepare_labels, and the result keeps their (possibly compact) ids.

    Parameters
    ----------
    g : Gaussians
        The scene (N Gaussians).
    cam : Camera
        The view (H x W pixels).
    labels : (L, H, W) int32
        Label images as prepare_labels gives them.
    level_offsets : (L + 1,) int64
        The columns of level l are level_offsets[l] : level_offsets[l + 1] (prepare_labels).
    settings : RasterSettings
        Rasterization constants.
    backend : str
        "cpu", "cuda" or "auto".
    zero_from : int or None
        The CPU kernel may leave out the label-0 columns of the levels from this one on (None:
        of none; level 0 always keeps them, its row sums are the totals). group_objects passes
        1: it reads label 0 only at level 0.
    sort_columns : bool
        False lets the CPU merge leave each row's columns in the order they first appear (for
        callers that search the rows anyway; the CSR says so: has_sorted_indices is False).

    Returns
    -------
    Contributions
        As contributions gives it, in the columns of level_offsets.
    """
    use_cuda = resolve_backend(backend) == "cuda"
    if use_cuda:
        from extrinsplat.raster.cuda import launch as cuda_backend

        check_inputs(g, cam, settings)
        weights, total, centres = cuda_backend.contributions(g, cam, labels, level_offsets, settings)
        return Contributions(weights, level_offsets, total, total > 0, centres, cam.name, backend="cuda")
    proj, bins = rasterize_setup(g, cam, settings, colours=False)  # weights only
    # level 0 always keeps its label 0: the totals are its row sums
    zero_from = labels.shape[0] if zero_from is None else max(1, int(zero_from))
    records = _tile_records(bins, cam, labels, level_offsets, zero_from, settings)
    weights, total, visible_ranks = merge_records(
        *records, bins.order, len(g), int(level_offsets[-1]), int(level_offsets[1]), sort_columns
    )
    visible = total > 0
    centres = centre_labels(bins, labels, visible_ranks, len(g))
    return Contributions(weights, level_offsets, total, visible, centres, cam.name)


def render_labels(
    g: Gaussians,
    cam: Camera,
    gaussian_labels,
    settings: RasterSettings = INRIA,
) -> LabelRender:
    """Per pixel and level, the label whose Gaussians summed the largest forward weight.

    Parameters
    ----------
    g : Gaussians
        The scene (N Gaussians).
    cam : Camera
        The view (H x W pixels).
    gaussian_labels : (L, N) or (N,) integer array
        A label per Gaussian and level, in 0 .. 2^31 - 1.
    settings : RasterSettings
        Rasterization constants.

    Returns
    -------
    LabelRender
        labels (L, H, W) int32: per pixel, the label whose Gaussians summed the largest weight
        T * alpha (ExtrinSplat (CVPR 2026), Sec. 3.3, Eq. (2)), 0 where no Gaussian reached the
        pixel, ties to the label met first front to back; weights (L, H, W) float32: that sum;
        alpha (H, W) float32.

    Raises
    ------
    ValueError
        For labels of another shape, not integers, or outside 0 .. 2^31 - 1.
    """
    gaussian_labels = np.asarray(gaussian_labels)
    if gaussian_labels.ndim == 1:
        gaussian_labels = gaussian_labels[None]
    if gaussian_labels.ndim != 2 or gaussian_labels.shape[1] != len(g):
        raise ValueError(f"gaussian_labels must have shape (L, {len(g)}) or ({len(g)},), got {gaussian_labels.shape}")
    if not np.issubdtype(gaussian_labels.dtype, np.integer):
        raise ValueError(f"gaussian_labels must be integers, got {gaussian_labels.dtype}")
    if gaussian_labels.shape[0] == 0:
        raise ValueError("gaussian_labels have no level (L = 0)")
    if gaussian_labels.size and (gaussian_labels.min() < 0 or gaussian_labels.max() > np.iinfo(np.int32).max):
        raise ValueError("gaussian_labels must be in 0..2^31-1 (the label images are int32)")
    gaussian_labels = np.ascontiguousarray(gaussian_labels, dtype=np.int64)
    proj, bins = rasterize_setup(g, cam, settings, colours=False)  # weights only
    srt = bins.sorted  # per-Gaussian kernel inputs in depth order
    n_levels, h, w = gaussian_labels.shape[0], cam.height, cam.width
    out_labels = np.zeros((n_levels, h, w), np.int32)
    out_weights = np.zeros((n_levels, h, w), np.float32)
    alpha = np.empty((h, w), np.float32)
    _label_render_kernel(
        bins.tile_start, bins.entries, bins.rows, bins.order, bins.grid[0], w, h, gaussian_labels,
        srt.packed, srt.opacities, kernel_params(settings), settings.exact_exp,
        out_labels, out_weights, alpha,
    )  # fmt: skip
    return LabelRender(out_labels, out_weights, alpha)
