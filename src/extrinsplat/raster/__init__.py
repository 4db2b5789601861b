"""CPU tile rasterizer (Numba): projection, binning, compositing, contributions."""

from extrinsplat import _numba_setup  # noqa: F401  (before any kernel is compiled)
from extrinsplat.raster.api import (
    DENSE_COLUMNS,
    Contributions,
    LabelRender,
    RenderResult,
    contributions,
    contributions_prepared,
    prepare_labels,
    render,
    render_labels,
)
from extrinsplat.raster.binning import TileBins, bin_tiles, depth_order
from extrinsplat.raster.projection import Projection, project
from extrinsplat.raster.settings import GSPLAT, INRIA, RasterSettings

__all__ = [
    "Contributions", "LabelRender", "RenderResult", "contributions", "render", "render_labels",
    # for the stages that stream many views through one pass (grouping, association)
    "DENSE_COLUMNS", "contributions_prepared", "prepare_labels",
    "TileBins", "bin_tiles", "depth_order", "Projection", "project", "GSPLAT", "INRIA", "RasterSettings",
]  # fmt: skip
