"""A selection decided jointly in 3D (extrinsplat.grouping.coherence): the exact minimum cut, the
scale-aware neighbour graph, label smoothing, the evidence, and the option of select_by_prompt."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.sparse as sp

import extrinsplat as xs
from extrinsplat.grouping import (
    coherent_selection,
    min_cut_labels,
    neighbour_graph,
    selection_evidence,
    smooth_shares,
)
from extrinsplat.io.gaussians import SH_C0
from extrinsplat.masks.prompted import select_by_prompt
from extrinsplat.testing import synthetic as sy


def _energy(x, u, a, lam):
    c = sp.triu(a, 1).tocoo()
    return np.sum(np.where(x, np.maximum(-u, 0), np.maximum(u, 0))) + lam * np.sum(c.data * (x[c.row] != x[c.col]))


def test_min_cut_labels_is_the_exact_minimum():
    rng = np.random.default_rng(0)
    for trial in range(25):
        n = 7
        u = rng.normal(size=n)
        a = sp.random(n, n, density=0.5, random_state=trial)
        a = a.maximum(a.T).tolil()
        a.setdiag(0)
        a = a.tocsr()
        lam = rng.uniform(0, 2)
        best = min(_energy(np.array(x, bool), u, a, lam) for x in itertools.product([0, 1], repeat=n))
        # capacities are rounded to 1e-4 of a unit: the cut is optimal to that rounding
        assert _energy(min_cut_labels(u, a, lam), u, a, lam) <= best + 1e-3


def test_min_cut_labels_limits():
    u = np.array([0.5, -0.2, 0.1, -0.9, 0.3])
    chain = sp.diags([np.ones(4), np.ones(4)], [-1, 1], shape=(5, 5)).tocsr()
    np.testing.assert_array_equal(min_cut_labels(u, chain, 0.0), u > 0)  # no pairwise: the sign
    # one component under a strong pairwise term: the sign of the summed evidence decides all
    assert not min_cut_labels(u, chain, 100.0).any()  # sum -0.2
    assert min_cut_labels(u + 0.1, chain, 100.0).all()  # sum 0.3
    assert min_cut_labels(np.zeros(0), sp.csr_matrix((0, 0)), 1.0).shape == (0,)
    with pytest.raises(ValueError, match="lam must be"):
        min_cut_labels(u, chain, -1.0)
    with pytest.raises(ValueError, match="pairwise must be"):
        min_cut_labels(u, sp.eye(3).tocsr(), 1.0)


def _gaussians(means, sigma, rgb):
    n = len(means)
    sh = ((np.asarray(rgb, np.float64) - 0.5) / SH_C0).reshape(n, 1, 3)
    return xs.Gaussians(
        np.asarray(means, np.float32),
        np.tile(np.float32([1, 0, 0, 0]), (n, 1)),
        np.repeat(np.asarray(sigma, np.float32)[:, None], 3, axis=1),
        np.full(n, 0.9, np.float32),
        sh.astype(np.float32),
    )


def test_neighbour_graph_is_scale_aware_and_colour_weighted():
    # two pairs of Gaussians 1 apart: one pair large (sigma 0.5: their bodies touch), one small
    means = [(0, 0, 0), (1, 0, 0), (10, 0, 0), (11, 0, 0)]
    g = _gaussians(means, [0.5, 0.5, 0.05, 0.05], [(0.5, 0.5, 0.5)] * 4)
    a = neighbour_graph(g, np.arange(4), k=1, reach=1.0, sigma_color=None).toarray()
    np.testing.assert_allclose(a, a.T)
    assert np.all(np.diag(a) == 0)
    assert a[0, 1] == pytest.approx(np.exp(-0.5))  # d = e_i + e_j
    assert a[2, 3] < 1e-20 and a[0, 2] == 0  # the small pair: 10 sums of extents apart
    g2 = _gaussians(means, [0.5] * 4, [(0.5, 0.5, 0.5), (0.9, 0.1, 0.1), (0.5, 0.5, 0.5), (0.52, 0.5, 0.5)])
    b = neighbour_graph(g2, np.arange(4), k=1, reach=1.0, sigma_color=0.15).toarray()
    assert b[0, 1] < 0.01 * a[0, 1] and b[2, 3] > 0.9 * np.exp(-0.5)  # unlike colours barely bind
    assert neighbour_graph(g, np.array([1]), k=8).shape == (1, 1)
    with pytest.raises(ValueError, match="k must be"):
        neighbour_graph(g, np.arange(4), k=0)


def test_smooth_shares_moves_towards_the_neighbours():
    chain = sp.csr_matrix(np.array([[0, 1, 0, 0], [1, 0, 1, 0], [0, 1, 0, 0], [0, 0, 0, 0]], float))
    p = np.array([1.0, 0.2, 1.0, 0.3])
    np.testing.assert_allclose(smooth_shares(p, chain, mix=0.0), p)
    s = smooth_shares(p, chain, mix=0.5, steps=1)
    assert s[1] == pytest.approx(0.6) and s[3] == 0.3  # the lone node keeps its share
    c = smooth_shares(p, chain, confidence=np.array([0.0, 1.0, 0.0, 1.0]), mix=0.5, steps=1)
    assert c[1] == pytest.approx(0.2)  # neighbours without confidence do not count
    with pytest.raises(ValueError, match="mix must be"):
        smooth_shares(p, chain, mix=2.0)


def test_selection_evidence_weighs_what_the_views_see():
    w1 = np.array([10.0, 0.01, 0.0, 0.3, 4.0])
    w0 = np.array([0.0, 0.0, 5.0, 9.7, 1.0])
    nodes, u, conf = selection_evidence(w1, w0, np.array([0, 1]), floor=0.05, bias=0.0)
    np.testing.assert_array_equal(nodes, [0, 1, 4])  # 2 and 3 have less than 5 % inside
    assert conf[0] > conf[2] > conf[1] and 0 < u[1] < 0.01  # barely seen: barely any evidence
    _, ub, _ = selection_evidence(w1, w0, np.array([0, 1]), floor=0.05, bias=0.2)
    assert ub[1] < 0 < ub[0]  # bias: a Gaussian the views do not see leans out
    _, uv, _ = selection_evidence(
        w1, w0, np.array([0, 1]), np.array([0, 0]), np.array([3, 0]), vote=1.0, floor=0.05, bias=0.0
    )
    assert uv[0] < 0  # seen outside in all three views


def test_coherent_selection_drops_isolated_strays_and_keeps_the_body():
    rng = np.random.default_rng(1)
    body = rng.normal(0, 1, (400, 3))  # a dense blob
    strays = rng.uniform(-30, 30, (40, 3))  # sparse, far apart
    means = np.concatenate([body, strays])
    g = _gaussians(means, np.full(len(means), 0.3), np.full((len(means), 3), 0.5))
    w1 = np.concatenate([rng.uniform(1, 3, 400), np.full(40, 0.01)])  # strays: all inside, barely seen
    w0 = np.concatenate([rng.uniform(0, 0.5, 400), np.zeros(40)])
    w1[:40], w0[:40] = 0.02, 0.05  # part of the body barely seen and leaning out: its neighbours hold it
    ids = np.flatnonzero(w1 > w0)
    alone = coherent_selection(g, [], {}, ids, 0.0, weights=(w1, w0), bias=0.1)
    joint = coherent_selection(g, [], {}, ids, 0.3, weights=(w1, w0), bias=0.1)
    assert not np.isin(np.arange(400, 440), joint).any()  # the strays go
    assert np.isin(np.arange(400), joint).mean() > 0.95  # the body, its weakly seen part included
    assert np.isin(np.arange(40), alone).mean() < 0.1  # decided alone the weakly seen part goes
    paper = coherent_selection(g, [], {}, ids, 0.0, weights=(w1, w0), bias=0.0)
    assert np.isin(np.arange(400, 440), paper).all()  # without the bias, alone: the strays stay
    with pytest.raises(ValueError, match="method must be"):
        coherent_selection(g, [], {}, ids, 0.3, weights=(w1, w0), method="best")
    smooth = coherent_selection(g, [], {}, ids, 0.5, weights=(w1, w0), method="smooth")
    assert np.isin(np.arange(40, 400), smooth).all()


def test_select_by_prompt_with_coherence_keeps_the_object():
    scene = sy.make_scene(n_objects=4, gaussians_per_object=1500, n_views=12, width=128, height=96, seed=1)
    cams, g, k = scene.cameras, scene.gaussians, 3
    rows, cols = np.nonzero(sy.render_label_images(scene, cams[0])[0] == k)
    box = (cols.min(), rows.min(), cols.max() + 1, rows.max() + 1)
    images = [np.zeros((c.height, c.width, 3), np.uint8) for c in cams]
    by_image = {id(im): c for im, c in zip(images, cams)}

    def oracle(image, box=None, points=None, labels=None, init_mask=None):
        return sy.render_label_images(scene, by_image[id(image)])[0] == k

    true = set(scene.members(0, k)) - set(np.flatnonzero(scene.boundary))
    sel = select_by_prompt(g, cams, images, 0, box=box, segmenter=oracle, rounds=1, visibility_tol=0.1, coherence=0.3)
    got = set(sel.gaussians.tolist())
    assert len(true & got) / len(true | got) > 0.85
    with pytest.raises(ValueError, match="coherence must be"):
        select_by_prompt(g, cams, images, 0, box=box, segmenter=oracle, coherence=-1.0)
