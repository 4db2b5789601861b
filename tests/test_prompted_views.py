"""The propagated views of a prompted selection: their choice by the directions they see the object
from (extrinsplat.masks.propagation.spread_views, select_by_prompt(spread=)), the mask check on
the selection's confident pixels (silhouette_ious(margin=), select_by_prompt(check_margin=)), and
the prompt a rendered silhouette gives (prompt_from_alpha)."""

from __future__ import annotations

import numpy as np
import pytest

import extrinsplat as xs
from extrinsplat.io.cameras import Camera
from extrinsplat.masks.prompted import select_by_prompt
from extrinsplat.masks.propagation import (
    prompt_from_alpha,
    silhouette_ious,
    spread_choice,
    spread_views,
    visible_centres,
)
from extrinsplat.testing import synthetic as sy
from helpers import oracle_prompt


def _ring(angles_deg, radius=4.0, height=0.5):
    """Cameras on a circle around the origin, looking at it, at the given azimuths."""
    out = []
    for a in np.radians(angles_deg):
        eye = (radius * np.cos(a), height, radius * np.sin(a))
        out.append(Camera.look_at(eye, (0, 0, 0), width=32, height=24))
    return out


def test_spread_views_picks_the_sides_a_path_leaves_out():
    # a path crowded on one side (0-40 degrees, every 5) and three photos of the other sides
    angles = list(range(0, 45, 5)) + [90, 180, 270]
    cams = _ring(angles)
    crowded, sides = list(range(9)), [9, 10, 11]
    # from the photo at 0 degrees, the opposite side first, then the two quarter turns
    got = spread_views(cams, (0, 0, 0), range(len(cams)), [0], 3)
    assert got[0] == 10 and set(got) == set(sides)
    # then the crowded side, the photo farthest from those chosen (40 degrees) before its neighbours
    assert spread_views(cams, (0, 0, 0), range(len(cams)), [0], 4)[3] == crowded[-1]
    # more than there are: all of the candidates, the first views not among them
    assert sorted(spread_views(cams, (0, 0, 0), range(len(cams)), [0, 10], 99)) == [
        v for v in range(12) if v not in (0, 10)
    ]
    # the directions are taken from the target: from the point halfway between the photos at 0
    # and 5 degrees, those two look at it from opposite sides
    assert spread_views(cams, (0, 0, 0), [1, 10], [0], 1) == [10]
    assert spread_views(cams, (cams[0].center + cams[1].center) / 2, [1, 10], [0], 1) == [1]
    with pytest.raises(ValueError, match="n must be"):
        spread_views(cams, (0, 0, 0), range(12), [0], 0)
    with pytest.raises(ValueError, match="first must"):
        spread_views(cams, (0, 0, 0), range(12), [], 2)


def test_silhouette_ious_on_the_confident_pixels():
    mask = np.zeros((20, 30), bool)
    mask[5:15, 5:15] = True
    share = mask.astype(np.float32)
    share[5:15, 15:25] = 0.45  # a thin part of the object the selection is unsure about
    share[0:2, 0:4] = 0.95  # a spill the selection is sure of
    plain = silhouette_ious({0: mask}, {0: share >= 0.5})[0]
    assert plain == pytest.approx(100 / 108)
    # the same from the share, and a bool silhouette is confident everywhere
    assert silhouette_ious({0: mask}, {0: share})[0] == plain
    assert silhouette_ious({0: mask}, {0: share >= 0.5}, margin=0.3)[0] == plain
    # a mask that holds the unsure part: disagrees on every pixel, not on the confident ones
    wide = mask.copy()
    wide[5:15, 15:25] = True
    assert silhouette_ious({0: wide}, {0: share})[0] == pytest.approx(100 / 208)
    assert silhouette_ious({0: wide}, {0: share}, margin=0.3)[0] == pytest.approx(100 / 108)
    # the sure spill still counts against it
    assert silhouette_ious({0: wide}, {0: share}, margin=0.4)[0] == pytest.approx(100 / 108)
    assert silhouette_ious({0: wide}, {0: share}, margin=0.5)[0] == 1.0  # only the sure 0 and 1 count
    assert silhouette_ious({0: mask}, {0: np.zeros((20, 30))}, margin=0.3)[0] == 0.0


def test_prompt_from_alpha_box_and_interior_points():
    alpha = np.zeros((40, 60), np.float32)
    alpha[10:30, 5:45] = 0.8
    box, pts, labels = prompt_from_alpha(alpha)
    assert box == (5, 10, 45, 30)
    assert 1 <= len(pts) <= 3 and np.all(labels == 1)
    x, y = pts[:, 0].astype(int), pts[:, 1].astype(int)
    assert np.all(alpha[y, x] >= 0.5)


def test_select_by_prompt_spread_propagates_into_that_many_views():
    scene = sy.make_scene(n_objects=4, gaussians_per_object=1500, n_views=12, width=128, height=96, seed=1)
    cams, g = scene.cameras, scene.gaussians
    k, box, images, oracle = oracle_prompt(scene)
    first = select_by_prompt(g, cams, images, 0, box=box, segmenter=oracle, rounds=0)
    centre = np.median(np.asarray(g.means)[first.gaussians], axis=0)
    expect = set(spread_views(cams, centre, range(1, len(cams)), [0], 4))
    sel = select_by_prompt(g, cams, images, 0, box=box, segmenter=oracle, rounds=1, spread=4)
    assert set(sel.masks) - {0} <= expect and len(sel.masks) >= 3
    assert set(sel.views[1:].tolist()) <= expect
    true = set(scene.members(0, k)) - set(np.flatnonzero(scene.boundary))
    got = set(sel.gaussians.tolist())
    assert len(true & got) / len(true | got) > 0.8
    # spread_from: all of views, and that many more chosen away from them
    added = spread_choice(g, cams, first.gaussians, 0, range(len(cams)), 2, first=[1, 2])
    assert len(added) == 4 and {1, 2} <= set(added) and 0 not in added
    assert added == sorted({1, 2} | set(spread_views(cams, centre, range(3, len(cams)), [0, 1, 2], 2)))
    more = select_by_prompt(
        g, cams, images, 0, box=box, segmenter=oracle, rounds=1, views=[1, 2], spread=2, spread_from=None
    )
    assert set(more.masks) <= {0} | set(spread_choice(g, cams, first.gaussians, 0, [1, 2], 2))
    more = select_by_prompt(
        g, cams, images, 0, box=box, segmenter=oracle, rounds=1, views=[1, 2], spread=2, spread_from=range(len(cams))
    )
    assert {1, 2} <= set(more.masks) and set(more.masks) <= {0} | set(added)
    # with min_visible, only the views that see enough of the selection are candidates
    depth = {v: xs.render(g, c).depth for v, c in enumerate(cams)}
    seen = [visible_centres(g, c, first.gaussians, depth[v]) for v, c in enumerate(cams)]
    f = float(np.median(seen[1:]) / seen[0])
    gated = spread_choice(g, cams, first.gaussians, 0, range(len(cams)), 99, f, depth.__getitem__)
    assert gated == [v for v in range(1, len(cams)) if seen[v] >= f * seen[0]] and len(gated) < len(cams) - 1
    with pytest.raises(ValueError, match="spread must be"):
        select_by_prompt(g, cams, images, 0, box=box, segmenter=oracle, spread=0)
    # the mask check on the confident pixels: with right masks, every view stays
    checked = select_by_prompt(
        g, cams, images, 0, box=box, segmenter=oracle, rounds=1, mask_check=0.8, check_margin=0.3
    )
    assert len(checked.masks) >= len(cams) - 2
    with pytest.raises(ValueError, match="check_margin must be"):
        select_by_prompt(g, cams, images, 0, box=box, segmenter=oracle, mask_check=0.8, check_margin=0.6)
