"""Association of per-view masks into scene objects (extrinsplat.masks.association).

Synthetic scene: 6 objects (2 levels: objects and their 37 parts), 20 orbit views at 128x96. Masks are
rendered from the true labels, optionally degraded, and every view's ids are randomly renumbered,
so the association must recover the objects from the geometry alone. Quality is the adjusted
Rand index (ARI) over the pixels labelled both in the clean truth and in the input masks.
Bounds are a margin under the values measured with the defaults (in the comments). The synthetic
scene differs in the last bits between CPUs (NumPy's SIMD maths, BLAS), which can flip a decision
taken at a threshold: the margins allow for that (docs/masks_association.md).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

import extrinsplat as xs
from extrinsplat.masks.association import (
    AssociatedMasks,
    Associator,
    adjusted_rand_index,
    associate_masks,
    proximity_order,
)
from extrinsplat.testing import synthetic as sy


@functools.lru_cache(maxsize=1)
def _scene():
    scene = sy.make_scene(n_objects=6, gaussians_per_object=1200, n_views=20, width=128, height=96, seed=0)
    truth = [sy.render_label_images(scene, c) for c in scene.cameras]
    return scene, truth


def _renumbered(images, seed):
    """Each view's ids at each level replaced by random distinct ids in 1..999."""
    rng = np.random.default_rng(seed)
    out = []
    for img in images:
        new = np.zeros_like(img)
        for level, layer in enumerate(img):
            ids = np.unique(layer[layer > 0])
            lut = np.zeros(layer.max() + 1, np.int32)
            lut[ids] = rng.choice(np.arange(1, 1000), size=len(ids), replace=False)
            new[level] = lut[layer]
        out.append(new)
    return out


def _ari(truth, inputs, result, level):
    t = np.concatenate([x[level].ravel() for x in truth])
    d = np.concatenate([x[level].ravel() for x in inputs])
    p = np.concatenate([result[v][level].ravel() for v in range(len(truth))])
    keep = (t > 0) & (d > 0)
    return adjusted_rand_index(t[keep], p[keep])


CASES = {  # name: (degradations, ARI bound level 0, level 1); measured: level 0, level 1
    "clean": (None, 0.99, 0.99),  # 1.0000, 0.9995
    "jitter": (sy.Degradations(boundary_jitter_px=2), 0.97, 0.94),  # 0.9928, 0.9689
    "drop+switch": (sy.Degradations(drop_prob=0.2, switch_prob=0.5), 0.99, 0.98),  # 1.0000, 0.9990
    # split: 0.9639 for the objects on a Zen 4 (AVX-512), where one piece is covered 0.797 by
    # its object's render, just under tau_contain = 0.8, and starts an object of its own
    "split": (sy.Degradations(split_prob=0.5), 0.95, 0.98),  # 1.0000, 0.9994
    "merge": (sy.Degradations(merge_prob=0.5), 0.89, 0.98),  # 0.9212, 0.9982
    "all": (
        sy.Degradations(boundary_jitter_px=2, drop_prob=0.1, split_prob=0.3, merge_prob=0.3, switch_prob=0.3),
        0.85, 0.87,
    ),  # 0.8845, 0.8936
}  # fmt: skip


@pytest.mark.parametrize("case", list(CASES))
def test_recovers_objects_from_renumbered_masks(case):
    scene, truth = _scene()
    degrade, bound0, bound1 = CASES[case]
    inputs = truth if degrade is None else list(sy.render_all_label_images(scene, degrade=degrade))
    result = associate_masks(scene.gaussians, scene.cameras, _renumbered(inputs, seed=1))
    assert _ari(truth, inputs, result, 0) > bound0
    assert _ari(truth, inputs, result, 1) > bound1
    if degrade is None:
        assert result.n_objects[0] == 6


def test_clean_objects_are_pure_and_complete():
    scene, truth = _scene()
    result = associate_masks(scene.gaussians, scene.cameras, _renumbered(truth, seed=2))
    for v in range(len(truth)):
        pred, true = result[v][0], truth[v][0]
        assert np.array_equal(pred > 0, true > 0)  # nothing dropped, nothing invented
        pairs = np.unique(np.stack([true[true > 0], pred[true > 0]]), axis=1)
        assert len(np.unique(pairs[0])) == len(np.unique(pairs[1])) == pairs.shape[1]  # one-to-one


def test_never_joins_objects_that_are_never_labelled_together():
    """The first half of the views label only the even true objects, the others only the odd
    ones: no view sees
    two of them labelled together, so only the geometry (the Gaussian sets, which do not overlap
    in 3D) keeps them apart. Views are visited in an interleaved order to make it harder."""
    scene, truth = _scene()
    n = len(truth)
    inputs = []
    for v, img in enumerate(truth):
        img = img[:1].copy()
        keep = 0 if v < n // 2 else 1
        img[(img % 2 != keep) & (img > 0)] = 0
        inputs.append(img)
    order = [v for pair in zip(range(n // 2), range(n // 2, n)) for v in pair]
    result = associate_masks(scene.gaussians, scene.cameras, _renumbered(inputs, seed=3), views=order, order=None)
    for k in range(1, result.n_objects[0] + 1):
        true_ids = np.unique(np.concatenate([truth[v][0][result[v][0] == k] for v in range(n)]))
        assert len(true_ids[true_ids > 0]) == 1, f"object {k} joins true objects {true_ids}"
    assert result.n_objects[0] == 6


def _best_group_iou(scene, groups):
    """(6,) for each true object, the best IoU of a level-0 group with its non-boundary Gaussians."""
    out = []
    for k in range(1, 7):
        true = set(scene.members(0, k)) - set(np.flatnonzero(scene.boundary))
        out.append(
            max(
                len(true & set(groups.gaussians(o))) / len(true | set(groups.gaussians(o)))
                for o in groups.objects_at(0)
            )
        )
    return np.array(out)


def test_groups_from_associated_masks_match_the_truth():
    """group_objects on the associated (renumbered, degraded) masks is as good as on masks with
    the true ids (measured per object: 0.903 0.919 0.916 0.766 0.903 0.871 against
    0.898 0.919 0.913 0.806 0.903 0.904; the lamp, object 4, is thin)."""
    scene, truth = _scene()
    degrade = sy.Degradations(boundary_jitter_px=1, drop_prob=0.1, split_prob=0.2, merge_prob=0.2)
    inputs = _renumbered(list(sy.render_all_label_images(scene, degrade=degrade)), seed=4)
    result = associate_masks(scene.gaussians, scene.cameras, inputs)
    associated = _best_group_iou(scene, xs.group_objects(scene.gaussians, scene.cameras, result))
    reference = _best_group_iou(scene, xs.group_objects(scene.gaussians, scene.cameras, truth))
    assert np.all(associated > reference - 0.08), (associated, reference)
    assert np.all(associated > 0.7)


def test_result_is_a_relabelling_of_the_input():
    scene, truth = _scene()
    inputs = _renumbered(truth, seed=5)
    result = associate_masks(scene.gaussians, scene.cameras, inputs, views=2)
    assert isinstance(result, AssociatedMasks) and len(result) == 20
    arr = result.to_array()
    assert arr.shape == (20, 2, 96, 128) and arr.dtype == np.int32
    for v in range(20):
        if v % 2:
            assert not arr[v].any()  # not associated: no object
            continue
        for level in range(2):
            mapping = result.local_to_global(v, level)
            local = inputs[v][level]
            expect = np.vectorize(lambda k, mapping=mapping: mapping.get(int(k), 0))(local)
            assert np.array_equal(arr[v][level], expect)
    assert sorted(result.order.tolist()) == list(range(0, 20, 2))
    for level in range(2):
        ids = np.unique(arr[:, level])
        assert np.array_equal(ids, np.arange(result.n_objects[level] + 1))  # consecutive ids
        assert result.members[level].shape == (result.n_objects[level], len(scene.gaussians))


def test_associator_records_and_bad_input():
    scene, truth = _scene()
    cam = scene.cameras[0]
    assoc = Associator(len(scene.gaussians), n_levels=2)
    c = xs.contributions(scene.gaussians, cam, truth[0])
    assoc.add_view(0, c, truth[0])
    rec = assoc.records[0]
    assert rec.new == rec.n_masks == 6 and rec.matched == 0
    with pytest.raises(ValueError, match="already associated"):
        assoc.add_view(0, c, truth[0])
    with pytest.raises(ValueError, match="mask levels"):
        assoc.add_view(1, xs.contributions(scene.gaussians, cam, truth[0][:1]), truth[0][:1])
    c1 = xs.contributions(scene.gaussians, scene.cameras[1], truth[1])
    assoc.add_view(1, c1, truth[1])
    assert assoc.records[2].matched == 6  # the same objects, next view
    with pytest.raises(ValueError, match="tau_iou"):
        Associator(10, 1, tau_iou=0.0)
    with pytest.raises(ValueError, match="order"):
        associate_masks(scene.gaussians, scene.cameras, truth, order="random")
    bad = [t[:1] if v == 3 else t for v, t in enumerate(truth)]
    with pytest.raises(ValueError, match="view 3"):
        associate_masks(scene.gaussians, scene.cameras, bad)


def test_proximity_order_walks_around_the_orbit():
    cams = sy.orbit_cameras([0, 0, 0], 3.0, 1.0, 16)
    shuffled = [cams[i] for i in np.random.default_rng(0).permutation(16)]
    order = proximity_order(shuffled)
    assert sorted(order.tolist()) == list(range(16))
    azimuth = [np.arctan2(*shuffled[i].center[1::-1]) for i in order]
    steps = np.abs(np.angle(np.exp(1j * np.diff(azimuth))))
    assert np.sum(steps > 2 * np.pi / 16 + 1e-6) <= 1  # neighbours, at most one jump back
    with pytest.raises(ValueError, match="start"):
        proximity_order(cams, start=16)


def test_adjusted_rand_index_known_values():
    assert adjusted_rand_index([0, 0, 1, 1], [5, 5, 3, 3]) == pytest.approx(1.0)
    assert adjusted_rand_index([0, 0, 1, 1], [0, 0, 1, 2]) == pytest.approx(0.5714285714)
    assert adjusted_rand_index([0, 0, 0, 0], [0, 1, 2, 3]) == pytest.approx(0.0)
    assert adjusted_rand_index([0, 0, 1, 2], [0, 0, 1, 1]) == pytest.approx(0.5714285714)
    with pytest.raises(ValueError, match="differ in size"):
        adjusted_rand_index([0, 1], [0])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fast_state_gives_the_same_result_as_the_reference(seed):
    """The default object state (Numba kernels over the Gaussians a view sees) and the plain
    scipy.sparse reference (every object's row rewritten each view) give identical label
    tables, objects and records on renumbered, degraded masks."""
    scene, truth = _scene()
    degrade = sy.Degradations(boundary_jitter_px=1, drop_prob=0.1, split_prob=0.3, merge_prob=0.3)
    inputs = _renumbered(list(sy.render_all_label_images(scene, degrade=degrade, seed=seed)), seed=10 + seed)
    order = np.random.default_rng(seed).permutation(len(inputs))
    contribs = {v: xs.contributions(scene.gaussians, scene.cameras[v], inputs[v]) for v in order}
    results = []
    for reference in (False, True):
        assoc = Associator(len(scene.gaussians), n_levels=2, reference=reference)
        for v in order:
            assoc.add_view(int(v), contribs[v], inputs[v])
        results.append(assoc.result(lambda v: inputs[v], len(inputs)))
    fast, ref = results
    assert np.array_equal(fast.n_objects, ref.n_objects) and fast.records == ref.records
    for a, b in zip(fast.luts, ref.luts):
        assert all(np.array_equal(x, y) for x, y in zip(a, b))
    for a, b in zip(fast.members, ref.members):
        assert a.shape == b.shape and (a != b).nnz == 0
    assert fast.records[-1].matched > 0  # the views were joined, not all new


def test_view_that_sees_none_of_the_objects_so_far():
    """Every mask of such a view starts an object (it raised on an empty argmax)."""
    from extrinsplat.masks.matching import _NEW, _match_masks

    row, kind = _match_masks(np.zeros((0, 3)), np.zeros(0), np.array([5.0, 7.0, 9.0]), 0.5, 0.8)
    assert row.tolist() == [-1, -1, -1] and (kind == _NEW).all()


def test_no_views_is_named_as_such():
    scene = sy.make_scene(n_objects=1, gaussians_per_object=50, n_views=2, width=16, height=12, seed=0)
    masks = [sy.render_label_images(scene, c) for c in scene.cameras]
    with pytest.raises(ValueError, match="views is empty"):
        associate_masks(scene.gaussians, scene.cameras, masks, views=[])
    with pytest.raises(ValueError, match="order must be 'proximity' or None, got 'nearest'"):
        associate_masks(scene.gaussians, scene.cameras, masks, order="nearest")


def test_huge_local_ids_associate_as_small_ones():
    """Ids shifted by 2e9 (any numbering is allowed): the same objects and label images, without
    tables of the largest id's size."""
    scene = sy.make_scene(n_objects=3, gaussians_per_object=300, n_views=6, width=64, height=48, seed=4)
    masks = [sy.render_label_images(scene, c) for c in scene.cameras]
    shifted = [np.where(m > 0, m.astype(np.int64) + 2 * 10**9, 0) for m in masks]
    small = associate_masks(scene.gaussians, scene.cameras, masks)
    huge = associate_masks(scene.gaussians, scene.cameras, shifted)
    assert small.n_objects.tolist() == huge.n_objects.tolist()
    for v in range(len(scene.cameras)):
        np.testing.assert_array_equal(small[v], huge[v])
    assert max(t.size for view in huge.luts for t in view) <= (1 << 16) + 1
