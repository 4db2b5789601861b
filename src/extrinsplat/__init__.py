"""extrinsplat: text-searchable 3D Gaussian Splatting scenes, without training.

An extrinsic semantic index over a trained 3DGS scene: objects are sets of Gaussian indices
found by lifting multi-view masks with the scene's own forward rendering weights, each with a
few text hypotheses from a vision-language model. See docs/concepts.md.
"""

# _numba_setup sets Numba's code-generation preference, so it is imported before any module that
# compiles a kernel.
from extrinsplat import _numba_setup  # noqa: F401  # isort: skip
from extrinsplat import edit, masks, semantics
from extrinsplat.build import build_scene_index, load_scene
from extrinsplat.grouping import GroupsFormatError, ObjectGroups, group_objects, load_groups
from extrinsplat.index import (
    EncoderMismatchError,
    ExtrinsicIndex,
    IndexFileError,
    SceneMismatchError,
    Selection,
    build_index,
    load_index,
    query,
)
from extrinsplat.io.cameras import Camera, CameraFormatError, load_cameras, scale_cameras
from extrinsplat.io.gaussians import Gaussians
from extrinsplat.io.ply import PlyFormatError, load_ply, save_ply
from extrinsplat.masks.prompted import select_by_prompt
from extrinsplat.raster import (
    GSPLAT,
    INRIA,
    Contributions,
    LabelRender,
    RasterSettings,
    RenderResult,
    contributions,
    project,
    render,
    render_labels,
)
from extrinsplat.viewer import view

__version__ = "0.1.0"

__all__ = [
    "Camera", "CameraFormatError", "load_cameras", "scale_cameras",
    "Gaussians", "PlyFormatError", "load_ply", "save_ply",
    "GSPLAT", "INRIA", "Contributions", "LabelRender", "RasterSettings", "RenderResult",
    "contributions", "project", "render", "render_labels",
    "GroupsFormatError", "ObjectGroups", "group_objects", "load_groups",
    "EncoderMismatchError", "ExtrinsicIndex", "IndexFileError", "SceneMismatchError", "Selection",
    "build_index", "load_index", "query",
    "semantics", "edit", "masks", "select_by_prompt", "view", "build_scene_index", "load_scene",
]  # fmt: skip
