"""CPU tile rasterizer (Numba): projection, binning, compositing, contributions."""

from .. import _numba_setup  # noqa: F401  (before any kernel is compiled)

from .api import Contributions, LabelRender, RenderResult, contributions, render, render_labels
from .binning import TileBins, bin_tiles, depth_order
from .projection import Projection, project
from .settings import GSPLAT, INRIA, RasterSettings

__all__ = [
    "Contributions", "LabelRender", "RenderResult", "contributions", "render", "render_labels",
    "TileBins", "bin_tiles", "depth_order", "Projection", "project", "GSPLAT", "INRIA", "RasterSettings",
]  # fmt: skip
