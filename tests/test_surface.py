"""The votes against what an object hides, from its own surface and silhouettes (extrinsplat.masks.surface)."""

from __future__ import annotations

import functools

import numpy as np
import pytest

import extrinsplat as xs
from extrinsplat.io.gaussians import Gaussians, concatenate
from extrinsplat.masks.prompted import select_by_prompt
from extrinsplat.masks.surface import (
    SurfaceVotes,
    drop_hidden,
    hidden_outliers,
    render_values,
    selection_surface,
    surface_votes,
)
from extrinsplat.testing import synthetic as sy
from helpers import camera, oracle_prompt

EYE = (0.0, -5.0, 0.0)  # looking along +y at the origin


def _sheets(depths, opacity=0.6, n=400, seed=0):
    """Flat sheets of small Gaussians facing EYE's camera (along +y), one at each view depth."""
    rng = np.random.default_rng(seed)
    means = np.concatenate(
        [np.column_stack([rng.uniform(-1, 1, n), np.full(n, d - 5.0), rng.uniform(-1, 1, n)]) for d in depths]
    )
    k = len(means)
    g = Gaussians(
        means=means.astype(np.float32),
        quats=np.tile(np.array([1, 0, 0, 0], np.float32), (k, 1)),
        scales=np.full((k, 3), 0.08, np.float32),
        opacities=np.full(k, opacity, np.float32),
        sh=np.zeros((k, 1, 3), np.float32),
    )
    return g


def test_render_values_composite_like_colours():
    g = _sheets([3.0])
    cam = camera(eye=EYE)
    w, alpha = render_values(g, cam, np.tile([1.0, 0.5, 0.0], (len(g), 1)))
    np.testing.assert_allclose(alpha, xs.render(g, cam).alpha, atol=1e-6)
    np.testing.assert_allclose(w[..., 0], alpha, atol=1e-5)  # sum T * alpha * 1
    np.testing.assert_allclose(w[..., 1], 0.5 * alpha, atol=1e-5)
    assert np.abs(w[..., 2]).max() < 1e-5


def test_selection_surface_depth_and_spread():
    cam = camera(eye=EYE)
    one = _sheets([3.0])
    alpha, depth, spread = selection_surface(one, cam, np.arange(len(one)))
    r = xs.render(one, cam)
    np.testing.assert_allclose(alpha, r.alpha, atol=1e-5)
    covered = alpha > 0.9
    assert covered.mean() > 0.1
    # the view depth of a sheet facing the camera is 3 (the camera looks along +y from y = -5)
    np.testing.assert_allclose(depth[covered], 3.0, atol=0.02)
    np.testing.assert_allclose(depth[covered], r.depth[covered], atol=0.02)
    assert spread[covered].max() < 0.02
    # a sparse, faint sheet at 3 over an opaque one at 4: two depths, so where the front sheet's
    # share is p the mean is 4 - p and the spread sqrt(p (1 - p)); the depth is the rasterizer's
    two = concatenate([_sheets([3.0], opacity=0.3, n=60, seed=1), _sheets([4.0], opacity=0.9, n=600)])
    alpha, depth, spread = selection_surface(two, cam, np.arange(len(two)))
    mixed = (alpha > 0.95) & (depth > 3.05) & (depth < 3.95)
    assert mixed.sum() > 50
    np.testing.assert_allclose(depth[mixed], xs.render(two, cam).depth[mixed], atol=1e-3)
    share = 4.0 - depth[mixed]
    np.testing.assert_allclose(spread[mixed], np.sqrt(share * (1 - share)), atol=0.01)
    # where nothing is drawn, 0
    empty = alpha <= 1e-6
    assert empty.any() and not depth[empty].any() and not spread[empty].any()


@functools.lru_cache(maxsize=1)
def _selection():
    scene = sy.make_scene(n_objects=4, gaussians_per_object=1500, n_views=12, width=128, height=96, seed=1)
    cams, g = scene.cameras, scene.gaussians
    _, box, images, seg = oracle_prompt(scene)
    sel = select_by_prompt(g, cams, images, 0, box=box, segmenter=seg, rounds=1)
    return scene, images, seg, box, sel


def _with(g, ids, means):
    """The scene with copies of the members ids placed at means; the copies' ids."""
    both = g.subset(np.concatenate([np.arange(len(g)), ids]))
    m = np.asarray(both.means, np.float64)
    m[len(g) :] = means
    return both.replace(means=m.astype(both.means.dtype)), np.arange(len(g), len(both))


def test_hidden_outliers_drop_what_is_seen_through_the_object_and_keep_its_interior():
    scene, _, _, _, sel = _selection()
    cams, g, ids = scene.cameras, scene.gaussians, sel.gaussians
    pts = np.asarray(g.means, np.float64)[ids]
    # copies pushed along view 0's rays to 3x their distance: hidden behind the object in view 0,
    # beside it (outside its masks) in the views from the side
    viewmat = np.asarray(cams[0].viewmat, np.float64)
    eye = -viewmat[:3, :3].T @ viewmat[:3, 3]
    behind, far = _with(g, ids, eye + 3.0 * (pts - eye))
    # copies shrunk to a third around the object's centre: inside every silhouette, hidden from every side
    centre = np.median(pts, axis=0)
    inner, core = _with(g, ids, centre + (pts - centre) / 3.0)
    for scene_g, copies in ((behind, far), (inner, core)):
        depths = {v: xs.render(scene_g, cams[v]).depth for v in sel.masks}
        # the object is small against the cameras' distance: a centre counts as seen within 1 % of the depth
        votes = surface_votes(scene_g, cams, sel.masks, np.concatenate([ids, copies]), depths, 0, seen_tol=0.01)
        assert isinstance(votes, SurfaceVotes)
        for a in (votes.covered, votes.behind, votes.outside, votes.outside_shown, votes.seen):
            assert a.shape == (2 * len(ids),) and a.dtype == np.int64
        assert (votes.behind <= votes.covered).all() and (votes.outside_shown <= votes.outside).all()
        drop = hidden_outliers(votes)
        assert drop[: len(ids)].mean() < 0.05  # the object's own members stay (measured 0.03)
        if copies is far:
            assert drop[len(ids) :].mean() > 0.8  # measured 0.87
            held = votes.covered[len(ids) :] > 0
            assert held.any() and (votes.behind[len(ids) :][held] >= 1).mean() > 0.9  # behind its surface
        else:
            hidden = (votes.seen == 0) & (votes.behind >= 2) & (2 * votes.behind > votes.covered)
            assert hidden[len(ids) :].mean() > 0.6  # behind the surface from every side (measured 0.73) ...
            assert (votes.outside[len(ids) :] == 0).mean() > 0.95  # ... but inside every silhouette
            assert drop[len(ids) :].mean() < 0.02  # so the interior stays (measured 0.005)
    # without its silhouettes (no view left that shows it beside the object) the pushed copies
    # are kept: the surface alone does not decide
    depths = {0: xs.render(behind, cams[0]).depth}
    one = surface_votes(behind, cams, {0: sel.masks[0]}, np.concatenate([ids, far]), depths, 0)
    assert not hidden_outliers(one).any()


def test_drop_hidden_and_the_option_of_select_by_prompt():
    scene, images, seg, box, sel = _selection()
    cams, g, ids = scene.cameras, scene.gaussians, sel.gaussians
    depths = {}

    def scene_depth(v):
        if v not in depths:
            depths[v] = xs.render(g, cams[v]).depth
        return depths[v]

    np.testing.assert_array_equal(drop_hidden(g, cams, sel.masks, ids, scene_depth, 0), ids)
    kept = drop_hidden(g, cams, sel.masks, ids, scene_depth, 0, surface_tol=3.0)
    votes = surface_votes(g, cams, sel.masks, ids, {v: scene_depth(v) for v in sel.masks}, 0)
    np.testing.assert_array_equal(kept, ids[~hidden_outliers(votes)])
    voted = select_by_prompt(g, cams, images, 0, box=box, segmenter=seg, rounds=1, surface_tol=3.0)
    np.testing.assert_array_equal(voted.gaussians, kept)
    assert len(kept) > 0.95 * len(ids)
    with pytest.raises(ValueError, match="surface_tol must be"):
        select_by_prompt(g, cams, images, 0, box=box, segmenter=seg, surface_tol=0.0)
    with pytest.raises(ValueError, match="prompt view"):
        surface_votes(g, cams, {1: sel.masks[1]}, ids, depths, 0)
    with pytest.raises(ValueError, match="thickness"):
        surface_votes(g, cams, sel.masks, ids, depths, 0, thickness=0.0)
