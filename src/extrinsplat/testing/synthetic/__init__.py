"""Procedural 3DGS scenes with known per-Gaussian labels, for tests, benchmarks and the demo.

A scene is a set of objects built from simple parametric parts (boxes, cylinders and cones,
ellipsoids, tori, flat patches) standing on a floor at z = 0 (world z is up, metres). Gaussians
are sampled on the part surfaces, flat along the surface, with log-normal sizes, mostly opaque
(0.6-0.99), with per-part colours in the SH DC term. A fraction of faint Gaussians
(opacity <= 0.1) float just off the surfaces, where they make the silhouettes, and between
touching parts: the "boundary" (neutral) points the grouping must handle.

Every Gaussian carries its true label at each level, ``labels (L, N) int32``: level 0 = whole
objects 1..n_objects, level 1 = parts with globally unique ids, level 2 (optional) = sub-parts
(a face or side of a part); 0 = floor and walls. Masks rendered from these labels, clean or
with realistic degradations, have a known answer::

    scene = make_scene(n_objects=6, gaussians_per_object=2000, seed=0)
    masks = render_label_images(scene, scene.cameras[0])             # (L, H, W) int32
    views = render_all_label_images(scene, degrade=Degradations(drop_prob=0.1))
    masks_of_view_3 = views[3]

Modules: `shapes` (surfaces, poses, parts), `objects` (the object recipes, KINDS), `scene`
(placement, sampling, make_scene, make_room), `cameras`, `labels` (label images, Degradations).
"""

from extrinsplat.testing.synthetic.cameras import orbit_cameras
from extrinsplat.testing.synthetic.labels import (
    Degradations,
    LabelImages,
    degrade_label_images,
    render_all_label_images,
    render_label_images,
)
from extrinsplat.testing.synthetic.objects import KINDS
from extrinsplat.testing.synthetic.scene import SyntheticScene, make_room, make_scene

__all__ = [
    "KINDS",
    "Degradations",
    "LabelImages",
    "SyntheticScene",
    "degrade_label_images",
    "make_room",
    "make_scene",
    "orbit_cameras",
    "render_all_label_images",
    "render_label_images",
]
