"""Tests for extrinsplat.evaluation.scannet: class subsets, label prediction, the metrics."""

from __future__ import annotations

import math

import numpy as np
import plyfile
import pytest

from extrinsplat.evaluation import scannet
from extrinsplat.testing.synthetic import make_scene


def test_class_subsets():
    assert {n: len(ids) for n, ids in scannet.SCANNET_CLASSES.items()} == {19: 19, 15: 15, 10: 10}
    assert set(scannet.SCANNET_CLASSES[10]) < set(scannet.SCANNET_CLASSES[15]) < set(scannet.SCANNET_CLASSES[19])
    assert scannet.class_names(10) == (
        "wall",
        "floor",
        "bed",
        "chair",
        "sofa",
        "table",
        "door",
        "window",
        "bookshelf",
        "toilet",
    )
    assert "showercurtain" in scannet.class_names(19) and "otherfurniture" not in scannet.class_names(19)
    assert len(scannet.SCANNET_SCENES) == 10
    with pytest.raises(ValueError, match="19, 15 or 10"):
        scannet.class_names(20)


def test_remap_nyu40():
    # 10-class subset: wall 1, floor 2, bed 4 -> 3, toilet 33 -> 10; cabinet 3 is not in it.
    np.testing.assert_array_equal(scannet.remap_nyu40([0, 1, 2, 3, 4, 33, 40], 10), [0, 1, 2, 0, 3, 10, 0])
    np.testing.assert_array_equal(scannet.remap_nyu40([3, 36], 19), [3, 19])
    with pytest.raises(ValueError, match="integer"):
        scannet.remap_nyu40([1.0, 2.0])
    np.testing.assert_array_equal(
        scannet.remap_nyu40(np.array([4_000_000_000, 1], np.uint32), 10), [0, 1]
    )  # no table that big


def test_metrics_by_hand():
    # NYU40 wall (1 -> class 1), floor (2 -> class 2), cabinet (3 -> class 3 in the 19 subset).
    gt = np.array([1, 1, 1, 1, 2, 2, 2, 3, 0, 1])
    pred = np.array([1, 1, 1, 2, 2, 2, 1, 0, 3, 3])
    opac = np.array([0.9] * 9 + [0.05])  # the last Gaussian is ignored (opacity < 0.1)
    r = scannet.evaluate_scannet(pred, gt, opac, n_classes=19)
    # After ignoring: gt wall at 0-3, floor 4-6, cabinet 7; pred zeroed where gt is 0 (8, 9).
    # wall: inter 3, union |{0,1,2,3,6}| = 5; floor: inter 2, union |{3,4,5,6}| = 4; cabinet: 0 / 1.
    assert r.class_iou == pytest.approx({"wall": 3 / 5, "floor": 2 / 4, "cabinet": 0.0})
    assert r.class_acc == pytest.approx({"wall": 3 / 4, "floor": 2 / 3, "cabinet": 0.0})
    assert r.miou == pytest.approx((3 / 5 + 2 / 4 + 0) / 3)
    assert r.macc == pytest.approx((3 / 4 + 2 / 3 + 0) / 3)
    assert r.overall_acc == pytest.approx(5 / 8)
    assert (r.n_evaluated, r.n_ignored) == (8, 1)
    assert r.present == ("wall", "floor", "cabinet")
    assert r.summary()["mIoU"] == r.miou


def test_class_absent_from_gt_is_not_averaged_but_costs_the_others():
    gt = np.array([1, 1, 2, 2])
    pred = np.array([1, 5, 2, 2])  # class 5 (chair) predicted, not present
    r = scannet.evaluate_scannet(pred, gt, np.ones(4), n_classes=10)
    assert "chair" not in r.class_iou and r.present == ("wall", "floor")
    assert r.miou == pytest.approx((0.5 + 1.0) / 2)


def test_all_ignored_gives_nan():
    r = scannet.evaluate_scannet(np.array([1, 2]), np.array([1, 2]), np.array([0.05, 0.0]))
    assert math.isnan(r.miou) and math.isnan(r.macc) and math.isnan(r.overall_acc)
    assert r.present == () and r.n_ignored == 2
    assert scannet.mean_over_scenes([r]) == {
        "mIoU": pytest.approx(math.nan, nan_ok=True),
        "mAcc": pytest.approx(math.nan, nan_ok=True),
    }
    good = scannet.evaluate_scannet(np.array([1, 2]), np.array([1, 2]), np.ones(2))
    assert scannet.mean_over_scenes([r, good]) == {"mIoU": 1.0, "mAcc": 1.0}


def test_evaluate_errors():
    with pytest.raises(ValueError, match="one entry per Gaussian"):
        scannet.evaluate_scannet(np.array([1, 2, 3]), np.array([1, 2]), np.ones(2))
    with pytest.raises(ValueError, match="integers in 0..10"):
        scannet.evaluate_scannet(np.array([1, 11]), np.array([1, 2]), np.ones(2), n_classes=10)


def test_labels_from_scores():
    s = np.array([[0.1, 0.5, 0.2], [0.3, 0.3, np.nan], [np.nan] * 3, [0.05, 0.01, 0.02]])
    np.testing.assert_array_equal(scannet.labels_from_scores(s), [2, 1, 0, 1])
    np.testing.assert_array_equal(scannet.labels_from_scores(s, min_score=0.1), [2, 1, 0, 0])
    with pytest.raises(ValueError, match="matrix"):
        scannet.labels_from_scores(np.ones(3))


def test_labels_from_selections_resolves_overlaps_by_score():
    sel = [np.array([0, 1, 2]), np.array([2, 3]), np.array([], np.int64)]
    np.testing.assert_array_equal(scannet.labels_from_selections(sel, 5, scores=[0.4, 0.6, 0.9]), [1, 1, 2, 2, 0])
    np.testing.assert_array_equal(scannet.labels_from_selections(sel, 5, scores=[0.6, 0.4, 0.9]), [1, 1, 1, 2, 0])
    np.testing.assert_array_equal(scannet.labels_from_selections(sel, 5), [1, 1, 1, 2, 0])  # first class wins
    per_id = [np.array([0.9, 0.1, 0.1]), np.array([0.5, 0.5]), np.array([])]
    np.testing.assert_array_equal(scannet.labels_from_selections(sel, 5, scores=per_id), [1, 1, 2, 2, 0])
    np.testing.assert_array_equal(scannet.labels_from_selections(sel, 5, scores=[0.5, 0.5, 0.5]), [1, 1, 1, 2, 0])
    with pytest.raises(ValueError, match="outside"):
        scannet.labels_from_selections([np.array([5])], 5)
    with pytest.raises(ValueError, match="values for"):
        scannet.labels_from_selections(sel, 5, scores=[np.ones(2), 0.1, 0.1])
    with pytest.raises(ValueError, match="repeated"):
        scannet.labels_from_selections([np.array([1, 1])], 5)


def test_synthetic_scene_perfect_and_partial_selections():
    """Objects of known kinds stand for ScanNet classes; the floor (label 0) is 'floor'."""
    kinds = ["chair", "table", "sofa", "bookshelf", "chair"]
    scene = make_scene(n_objects=5, gaussians_per_object=300, n_views=2, width=32, height=24, seed=2, kinds=kinds)
    nyu = {"chair": 5, "table": 7, "sofa": 6, "bookshelf": 10}
    obj = scene.labels[0]
    gt = np.where(obj == 0, 2, 0)
    for k, name in scene.object_names.items():
        gt[obj == k] = nyu[name]
    names = scannet.class_names(10)
    selections = [np.flatnonzero(gt == scannet.SCANNET_CLASSES[10][c]) for c in range(10)]
    pred = scannet.labels_from_selections(selections, len(obj))
    g = scene.gaussians
    r = scannet.evaluate_scannet(pred, gt, g, n_classes=10)
    assert r.miou == 1.0 and r.macc == 1.0
    assert set(r.present) == {"floor", "chair", "sofa", "table", "bookshelf"}
    assert r.n_ignored == int((g.opacities < 0.1).sum()) > 0  # the faint boundary Gaussians
    # Drop the chairs' selection of every other opaque chair Gaussian: chair IoU = acc = kept share.
    chair = names.index("chair")
    opaque_chairs = np.flatnonzero((gt == 5) & (g.opacities >= 0.1))
    dropped = opaque_chairs[::2]
    partial = [np.setdiff1d(s, dropped) if c == chair else s for c, s in enumerate(selections)]
    r2 = scannet.evaluate_scannet(scannet.labels_from_selections(partial, len(obj)), gt, g, n_classes=10)
    kept = 1 - dropped.size / opaque_chairs.size
    assert r2.class_iou["chair"] == pytest.approx(kept) and r2.class_acc["chair"] == pytest.approx(kept)
    assert r2.miou == pytest.approx((4 + kept) / 5)


def test_load_scannet_labels(tmp_path):
    vertex = np.array(
        [(0.0, 0.0, 0.0, 1), (1.0, 0.0, 0.0, 33)], dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("label", "u2")]
    )
    path = tmp_path / "scene_vh_clean_2.labels.ply"
    plyfile.PlyData([plyfile.PlyElement.describe(vertex, "vertex")]).write(str(path))
    np.testing.assert_array_equal(scannet.load_scannet_labels(path), [1, 33])
    bare = tmp_path / "bare.ply"
    plyfile.PlyData([plyfile.PlyElement.describe(np.zeros(2, [("x", "f4"), ("y", "f4")]), "vertex")]).write(str(bare))
    with pytest.raises(scannet.ScanNetFormatError, match="no 'label' property"):
        scannet.load_scannet_labels(bare)
    with pytest.raises(scannet.ScanNetFormatError, match="no such file"):
        scannet.load_scannet_labels(tmp_path / "missing.ply")
    for bad in (41, 60000):
        vertex["label"][1] = bad
        plyfile.PlyData([plyfile.PlyElement.describe(vertex, "vertex")]).write(str(path))
        with pytest.raises(
            scannet.ScanNetFormatError, match=f"labels.ply: 1 labels are not NYU40 ids 0..40 .the first: {bad}"
        ):
            scannet.load_scannet_labels(path)
    junk = tmp_path / "junk.ply"
    junk.write_bytes(b"not a ply")
    with pytest.raises(scannet.ScanNetFormatError, match="junk.ply"):
        scannet.load_scannet_labels(junk)
