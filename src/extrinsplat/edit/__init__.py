"""Edits of a selection of Gaussians: clean up, remove, keep, move, recolour, and pictures of them.

The open-vocabulary editing of ExtrinSplat (CVPR 2026), supplementary "Open-Vocabulary 3D Object
Editing": a query's Gaussians are removed, moved or restyled in the 3D scene itself.

A selection is a set of Gaussian ids (an index array, as a query returns, or a boolean mask of
length N). Cleaning up a selection (`grow`, `shrink`, `drop_outliers`, `largest_component`,
`crop_box`; module `extrinsplat.edit.selection`) returns new ids; the edits (`remove`, `keep`,
`translate`, `rotate`, `scale`, `recolor`, `tint`; module `extrinsplat.edit.transforms`) return
new Gaussians; `highlight_render` and `before_after_render` (module `extrinsplat.edit.render`)
draw them. `fill_hole` (module `extrinsplat.edit.fill`) removes an object and fills the hole it
leaves with new Gaussians on the surface behind it, without training. Inputs stay unchanged;
write the result with `extrinsplat.save_ply`, which writes the INRIA PLY layout that common
3DGS viewers open. See `extrinsplat.edit.transforms` for the geometry and colour conventions.
"""

from extrinsplat.edit.fill import HoleFill, fill_hole, hole_mask
from extrinsplat.edit.render import BeforeAfter, HighlightRender, before_after_render, highlight_render
from extrinsplat.edit.selection import (
    crop_box,
    drop_outliers,
    grow,
    largest_component,
    selection_center,
    selection_ids,
    shrink,
)
from extrinsplat.edit.transforms import (
    keep,
    recolor,
    remove,
    rotate,
    rotate_sh,
    rotation_matrix,
    scale,
    sh_basis,
    sh_rotation_matrix,
    tint,
    translate,
)

__all__ = [
    "selection_ids",
    "selection_center",
    "grow",
    "shrink",
    "drop_outliers",
    "largest_component",
    "crop_box",
    "remove",
    "keep",
    "translate",
    "rotate",
    "scale",
    "rotation_matrix",
    "sh_basis",
    "sh_rotation_matrix",
    "rotate_sh",
    "recolor",
    "tint",
    "HighlightRender",
    "highlight_render",
    "BeforeAfter",
    "before_after_render",
    "HoleFill",
    "fill_hole",
    "hole_mask",
]
