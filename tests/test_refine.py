"""3D post-processing of a group (extrinsplat.grouping.refine)."""

from __future__ import annotations

import numpy as np
import pytest

import extrinsplat as xs
from extrinsplat.grouping.refine import (
    component_labels,
    default_radius,
    keep_components,
    outlier_mask,
    refine_group,
    remnants,
    scale_outliers,
    visibility_votes,
)


def _blobs(seed=0):
    rng = np.random.default_rng(seed)
    a = rng.normal(0, 0.1, (200, 3))
    b = rng.normal(0, 0.1, (50, 3)) + [3.0, 0, 0]
    return np.concatenate([a, b])


def _gaussians(means, scale=0.05):
    n = len(means)
    return xs.Gaussians(
        means=np.asarray(means, np.float32),
        quats=np.tile([1, 0, 0, 0], (n, 1)).astype(np.float32),
        scales=np.full((n, 3), scale, np.float32),
        opacities=np.full(n, 0.9, np.float32),
        sh=np.zeros((n, 1, 3), np.float32),
    )


def test_components_split_two_blobs_largest_first():
    pts = _blobs()
    lab = component_labels(pts, 0.5)
    assert set(lab[:200]) == {0} and set(lab[200:]) == {1}
    assert keep_components(pts, 0.5).sum() == 200
    assert keep_components(pts, 0.5, min_fraction=0.2).sum() == 250
    assert 0 < default_radius(pts) < 0.5
    assert component_labels(np.zeros((0, 3)), 1.0).shape == (0,)


def test_outliers_and_scale():
    pts = np.concatenate([_blobs()[:200], [[5.0, 5.0, 5.0]]])
    out = outlier_mask(pts)
    assert out[-1] and out[:200].mean() < 0.2  # a Gaussian blob's sparse rim counts a few
    g = _gaussians(pts)
    scales = np.full((len(pts), 3), 0.05, np.float32)
    scales[3] = 2.0
    g = g.replace(scales=scales)
    assert np.flatnonzero(scale_outliers(g, np.arange(len(pts)))).tolist() == [3]


def test_refine_group_rules_and_errors():
    pts = _blobs()
    g = _gaussians(pts)
    ids = np.arange(len(pts))
    assert np.array_equal(refine_group(g, ids), ids)  # every rule off: the paper's group
    assert len(refine_group(g, ids, components=True, radius=0.5)) == 200
    margins = np.linspace(0, 1, len(ids))
    assert np.all(margins[refine_group(g, ids, margins=margins, margin=0.5)] >= 0.5)
    with pytest.raises(ValueError, match="margins"):
        refine_group(g, ids, margin=0.5)
    with pytest.raises(ValueError, match="one per member"):
        refine_group(g, ids, margins=margins[:3], margin=0.5)


def test_visibility_votes_drop_what_is_seen_outside():
    cam = xs.Camera.look_at((0, -3, 0), (0, 0, 0), width=32, height=32, fov_x_deg=60)
    g = _gaussians([[0, 0, 0], [0.8, 0, 0]])
    uv, z = cam.project(np.asarray(g.means, np.float64))
    mask = np.zeros((32, 32), bool)
    x0 = int(uv[0, 0])
    mask[:, max(0, x0 - 2) : x0 + 3] = True  # the first Gaussian's column only
    depth = np.full((32, 32), float(z[0]), np.float32)
    inside, outside = visibility_votes(g, [cam], {0: mask}, [0, 1], {0: depth})
    assert inside.tolist() == [1, 0] and outside.tolist() == [0, 1]
    far = np.full((32, 32), 0.5 * float(z[0]), np.float32)  # both hidden behind a nearer surface
    inside, outside = visibility_votes(g, [cam], {0: mask}, [0, 1], {0: far})
    assert inside.tolist() == [0, 0] and outside.tolist() == [0, 0]


def test_remnants_are_unselected_neighbours_mostly_inside_the_masks():
    cam = xs.Camera.look_at((0, -3, 0), (0, 0, 0), width=48, height=48, fov_x_deg=60)
    # 0-2 the selection; 3 next to it, inside the mask; 4 next to it, outside; 5 inside but far away
    g = _gaussians([[0, 0, 0], [0.05, 0, 0], [0.1, 0, 0], [0.15, 0, 0.0], [-0.6, 0, 0], [0.3, 3.0, 0]], scale=0.02)
    uv, _ = cam.project(np.asarray(g.means, np.float64))
    mask = np.zeros((48, 48), bool)
    mask[:, int(uv[0, 0]) - 1 : int(uv[3, 0]) + 2] = True
    mask[:, int(uv[5, 0]) - 1 : int(uv[5, 0]) + 2] = True
    got = remnants(g, [cam], {0: mask}, [0, 1, 2], radius=0.2)
    assert got.tolist() == [3]
    assert remnants(g, [cam], {0: mask}, [0, 1, 2], radius=10.0).tolist() == [3, 5]
    assert remnants(g, [cam], {0: mask}, []).size == 0
    with pytest.raises(ValueError, match="share"):
        remnants(g, [cam], {0: mask}, [0], share=1.5)
