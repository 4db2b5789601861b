"""Object grouping (ExtrinSplat (CVPR 2026), Sec. 3.3): every object lifted into its Gaussians.

Every object of every level becomes a set of Gaussians, from one rasterization per view, with the
neutral points removed.

    from extrinsplat.grouping import group_objects, ObjectGroups, load_groups
    groups = group_objects_dask(client, g, cams, label_source)   # on a distributed.Client

Modules: groups (ObjectGroups and its file format), accumulate (the per-Gaussian slot pool that
streams the views), decide (F = {W1 > W0}, neutral points, the members), group (group_objects), distributed
(group_objects_dask: the same groups, bit for bit, over a Dask cluster; needs the `dask` extra),
refine (3D rules on a group's members), coherence (a selection's members decided jointly by a
graph cut over their 3D neighbours).
"""

from extrinsplat.grouping.coherence import (
    coherent_selection,
    min_cut_labels,
    neighbour_graph,
    selection_evidence,
    smooth_shares,
)
from extrinsplat.grouping.decide import NEUTRAL_MODES, binary_entropy, neutral_mask
from extrinsplat.grouping.distributed import group_objects_dask
from extrinsplat.grouping.group import group_objects, mask_areas
from extrinsplat.grouping.groups import GroupsFormatError, ObjectGroups, load_groups
from extrinsplat.grouping.refine import mask_weights, refine_group, visibility_votes

__all__ = [
    "NEUTRAL_MODES",
    "GroupsFormatError",
    "ObjectGroups",
    "binary_entropy",
    "coherent_selection",
    "group_objects",
    "group_objects_dask",
    "load_groups",
    "mask_areas",
    "mask_weights",
    "min_cut_labels",
    "neighbour_graph",
    "neutral_mask",
    "refine_group",
    "selection_evidence",
    "smooth_shares",
    "visibility_votes",
]
