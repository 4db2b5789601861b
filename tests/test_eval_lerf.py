"""Tests for extrinsplat.evaluation.lerf: label files, masks, IoU, the three protocols."""

from __future__ import annotations

import json

import numpy as np
import pytest

import extrinsplat as xs
from extrinsplat.evaluation import lerf
from extrinsplat.testing.synthetic import make_scene, render_label_images

# ----------------------------------------------------------------------- masks and scores


def test_polygon_to_mask_fills_pixel_indices_inclusive():
    # Vertices are pixel indices: columns 2..5 and rows 1..3, edges included: 4 x 3 pixels.
    mask = lerf.polygon_to_mask([[2, 1], [5, 1], [5, 3], [2, 3]], 6, 8)
    expected = np.zeros((6, 8), bool)
    expected[1:4, 2:6] = True
    np.testing.assert_array_equal(mask, expected)
    # Fractional vertices are truncated, as LangSplat's int32 cast does.
    np.testing.assert_array_equal(
        lerf.polygon_to_mask([[2.9, 1.9], [5.9, 1.2], [5.5, 3.7], [2.1, 3.99]], 6, 8), expected
    )
    with pytest.raises(ValueError, match="polygon"):
        lerf.polygon_to_mask([[1, 2, 3]], 6, 8)


def test_mask_iou_by_hand():
    pred = np.zeros((4, 5), bool)
    gt = np.zeros((4, 5), bool)
    pred[0:2, 0:2] = True  # 4 pixels
    gt[1:3, 0:3] = True  # 6 pixels, 2 shared
    assert lerf.mask_iou(pred, gt) == pytest.approx(2 / 8)
    assert lerf.mask_iou(gt, gt) == 1.0
    assert lerf.mask_iou(np.zeros_like(gt), np.zeros_like(gt)) == 0.0
    assert lerf.mask_iou(np.zeros_like(gt), gt) == 0.0
    with pytest.raises(ValueError, match="shapes differ"):
        lerf.mask_iou(pred, gt[:3])


def _majority_reference(mask):
    """LangSplat's smooth, literally."""
    h, w = mask.shape
    out = mask.astype(np.int64).copy()
    for i in range(h):
        for j in range(w):
            square = mask[max(0, i - 3) : min(i + 4, h - 1), max(0, j - 3) : min(j + 4, w - 1)].astype(np.int64)
            out[i, j] = np.argmax(np.bincount(square.reshape(-1)))
    return out.astype(bool)


@pytest.mark.parametrize("shape, p", [((13, 11), 0.5), ((9, 20), 0.3), ((2, 2), 0.6), ((30, 7), 0.7)])
def test_majority_filter_matches_langsplat_smooth(shape, p):
    rng = np.random.default_rng(shape[0] * 100 + shape[1])
    mask = rng.random(shape) < p
    np.testing.assert_array_equal(lerf.majority_filter(mask), _majority_reference(mask))


def test_majority_filter_needs_two_pixels():
    with pytest.raises(ValueError, match="at least 2"):
        lerf.majority_filter(np.ones((1, 5), bool))


def _box30_reference(r):
    """cv2.filter2D with a 30 x 30 mean kernel: anchor (15, 15), reflect-101 borders."""
    padded = np.pad(r.astype(np.float64), ((15, 14), (15, 14)), mode="reflect")
    h, w = r.shape
    out = np.zeros((h, w))
    for a in range(30):
        for b in range(30):
            out += padded[a : a + h, b : b + w]
    return out / 900


def test_langsplat_mask_rule():
    rng = np.random.default_rng(0)
    relevance = rng.random((40, 50)).astype(np.float32) * 0.3
    relevance[10:30, 15:35] += 0.6
    r = 0.5 * (relevance + _box30_reference(relevance))
    r = np.clip((r - r.min()) / (r.max() - r.min() + 1e-9) * 2 - 1, 0, 1)
    np.testing.assert_array_equal(lerf.langsplat_mask(relevance), _majority_reference(r > 0.4))
    # Normalised per image: scaling the relevance does not change the mask.
    np.testing.assert_array_equal(lerf.langsplat_mask(0.1 * relevance), lerf.langsplat_mask(relevance))


def test_summaries_by_hand():
    pairs = [
        lerf.PairScore("a", "x", 0.9, 1, 1, 1),
        lerf.PairScore("a", "y", 0.3, 1, 1, 1),
        lerf.PairScore("a", "z", 0.0, 1, 1, 1),
        lerf.PairScore("b", "x", 0.6, 1, 1, 1),
    ]
    og = lerf.summarize_pairs(pairs)
    assert og.miou == pytest.approx(1.8 / 4)
    assert og.acc_25 == pytest.approx(3 / 4) and og.acc_50 == pytest.approx(2 / 4)
    pf = lerf.summarize_pairs(pairs, "per_frame_mean")
    assert pf.miou == pytest.approx((0.4 + 0.6) / 2)
    assert pf.acc_25 == pytest.approx((2 / 3 + 1) / 2) and pf.acc_50 == pytest.approx((1 / 3 + 1) / 2)
    assert pf.per_frame == {"a": pytest.approx(0.4), "b": pytest.approx(0.6)}
    # Acc counts IoU strictly above the threshold.
    edge = lerf.summarize_pairs([lerf.PairScore("a", "x", 0.5, 1, 1, 1), lerf.PairScore("a", "y", 0.25, 1, 1, 1)])
    assert edge.acc_50 == 0.0 and edge.acc_25 == 0.5
    empty = lerf.summarize_pairs([])
    assert np.isnan(empty.miou) and empty.pairs == ()
    summary = og.summary()
    assert summary["n_pairs"] == 4 and json.dumps(summary)
    with pytest.raises(ValueError, match="unknown LERF protocol"):
        lerf.summarize_pairs(pairs, "lerf")


# ---------------------------------------------------------------------------- label files


def test_labelme_layout_and_union(tmp_path):
    doc = {
        "imagePath": "frame_00007.jpg",
        "imageWidth": 10,
        "imageHeight": 8,
        "shapes": [
            {"label": "cup", "points": [[1, 1], [3, 1], [3, 2], [1, 2]]},
            {"label": "cup", "points": [[6, 5], [8, 5], [8, 6], [6, 6]]},
            {"label": "plate", "points": [[0, 7], [9, 7], [9, 7]]},
        ],
    }
    path = tmp_path / "frame_00007.json"
    path.write_text(json.dumps(doc))
    ann = lerf.load_lerf_annotation(path)
    assert (ann.name, ann.width, ann.height, ann.n_objects) == ("frame_00007", 10, 8, 3)
    assert ann.categories == ("cup", "plate")
    assert ann.masks["cup"].sum() == 6 + 6
    assert ann.masks["cup"][1, 1] and ann.masks["cup"][6, 8] and not ann.masks["cup"][4, 4]
    assert lerf.load_lerf_annotations(tmp_path)[0].name == "frame_00007"


def test_labelme_rectangles_and_circles(tmp_path):
    doc = {
        "imagePath": "frame_00003.jpg",
        "imageWidth": 16,
        "imageHeight": 12,
        "shapes": [
            {"label": "box", "shape_type": "rectangle", "points": [[2, 2], [11, 7]]},
            {"label": "ball", "shape_type": "circle", "points": [[8.4, 9.2], [10.4, 9.2]]},
            {"label": "plate", "shape_type": "polygon", "points": [[0, 0], [1, 0], [1, 1]]},
        ],
    }
    path = tmp_path / "frame_00003.json"
    path.write_text(json.dumps(doc))
    ann = lerf.load_lerf_annotation(path)
    assert ann.masks["box"].sum() == 10 * 6 and ann.masks["box"][2:8, 2:12].all()  # edges filled, as polygons
    rows, cols = np.nonzero(ann.masks["ball"])
    assert ann.masks["ball"].sum() == 13  # a disc of radius 2 around pixel (9, 8)
    assert np.all((rows - 9) ** 2 + (cols - 8) ** 2 <= 4)
    doc["shapes"].append({"label": "edge", "shape_type": "line", "points": [[0, 0], [5, 5]]})
    path.write_text(json.dumps(doc))
    with pytest.raises(lerf.AnnotationFormatError, match="'line' is not an area") as info:
        lerf.load_lerf_annotation(path)
    assert str(path) in str(info.value)


def _label_file(path, name="frame_00053.jpg"):
    info = {"name": name, "width": 4, "height": 4}
    path.write_text(
        json.dumps({"info": info, "objects": [{"category": "a", "segmentation": [[0, 0], [2, 0], [2, 2]]}]})
    )


def test_one_label_file_per_frame(tmp_path):
    _label_file(tmp_path / "frame_00053.json")
    _label_file(tmp_path / "frame_00053_old.json")
    with pytest.raises(lerf.AnnotationFormatError, match="both are labels of frame 'frame_00053'"):
        lerf.load_lerf_annotations(tmp_path)


def test_every_evaluated_frame_of_a_known_scene(tmp_path):
    folder = tmp_path / "waldo_kitchen"
    folder.mkdir()
    frames = lerf.LERF_OVS_FRAMES["waldo_kitchen"]
    for name in frames[1:]:
        _label_file(folder / f"{name}.json", f"{name}.jpg")
    with pytest.raises(lerf.AnnotationFormatError, match="frame_00053 has no label file"):
        lerf.load_lerf_annotations(folder)
    assert len(lerf.load_lerf_annotations(folder, scene=None)) == len(frames) - 1
    with pytest.raises(lerf.AnnotationFormatError, match="LERF-OVS ramen evaluates 7 frames"):
        lerf.load_lerf_annotations(folder, scene="ramen")
    with pytest.raises(ValueError, match="unknown LERF-OVS scene"):
        lerf.load_lerf_annotations(folder, scene="garden")
    _label_file(folder / "frame_00053.json")
    assert [a.name for a in lerf.load_lerf_annotations(folder)] == list(frames)


@pytest.mark.parametrize(
    "content, message",
    [
        ('{"info": {"name": "f.jpg", "width": 65536, "height": 65536}, "objects": []}', "beyond 268,435,456 pixels"),
        ("{not json", "not a readable JSON"),
        ("[1, 2]", "expected a JSON object"),
        ('{"info": {"name": "f.jpg", "width": 4}, "objects": []}', "missing or malformed"),
        ('{"info": {"name": "f.jpg", "width": 0, "height": 4}, "objects": []}', "whole numbers in 1..65536"),
        (
            '{"info": {"name": "f.jpg", "width": 10000000, "height": 10000000}, "objects": []}',
            "whole numbers in 1..65536",
        ),
        (
            '{"info": {"name": "f.jpg", "width": 4, "height": 4}, '
            '"objects": [{"category": "a", "segmentation": [[1e10, 1], [2, 2], [1, 3]]}]}',
            "far beyond any image",
        ),
        ("[" * 100000 + "]" * 100000, "nested too deeply"),
        ('{"images": []}', "neither LangSplat"),
        (
            '{"info": {"name": "f.jpg", "width": 4, "height": 4}, '
            '"objects": [{"category": "a", "segmentation": [[1]]}]}',
            "object 0",
        ),
    ],
)
def test_bad_label_files(tmp_path, content, message):
    path = tmp_path / "frame_00001.json"
    path.write_text(content)
    with pytest.raises(lerf.AnnotationFormatError, match=message) as info:
        lerf.load_lerf_annotation(path)
    assert str(path) in str(info.value)


def test_missing_label_files(tmp_path):
    with pytest.raises(lerf.AnnotationFormatError, match="no such file"):
        lerf.load_lerf_annotation(tmp_path / "nope.json")
    with pytest.raises(lerf.AnnotationFormatError, match="no label files"):
        lerf.load_lerf_annotations(tmp_path)


def test_real_waldo_kitchen_labels(shared_data):
    folder = shared_data("lerf_ovs", "waldo_kitchen")
    anns = lerf.load_lerf_annotations(folder)
    assert [a.name for a in anns] == list(lerf.LERF_OVS_FRAMES["waldo_kitchen"])
    assert all((a.width, a.height) == (985, 725) for a in anns)
    assert sum(a.n_objects for a in anns) == 29
    assert len({c for a in anns for c in a.categories}) == 18
    assert sum(len(a.categories) for a in anns) == 22  # (frame, category) pairs
    # Masks are the union of a category's polygons; their areas are close to the polygon areas
    # the files list (cv2 fills the edge pixels too, so a little larger).
    raw = json.loads((folder / "frame_00053.json").read_text())
    knives = [o for o in raw["objects"] if o["category"] == "knife"]
    assert len(knives) == 3
    union = np.zeros((725, 985), bool)
    for o in knives:
        union |= lerf.polygon_to_mask(o["segmentation"], 725, 985)
    np.testing.assert_array_equal(anns[0].masks["knife"], union)
    for a in anns:
        doc = json.loads((folder / f"{a.name}.json").read_text())
        for category, mask in a.masks.items():
            listed = sum(o["area"] for o in doc["objects"] if o["category"] == category)
            assert listed <= mask.sum() <= 1.15 * listed + 200, (a.name, category)


# ------------------------------------------------------------------- protocols on a scene


@pytest.fixture(scope="module")
def lerf_scene():
    """Three objects, three views; ground truth rendered from the known object labels."""
    scene = make_scene(
        n_objects=3,
        gaussians_per_object=700,
        n_views=4,
        width=96,
        height=72,
        seed=5,
        kinds=["mug", "chair", "teddy bear"],
    )
    annotations = []
    for cam in scene.cameras[:3]:
        labels = render_label_images(scene, cam)[0]
        masks = {scene.object_names[k]: labels == k for k in np.unique(labels) if k > 0}
        annotations.append(lerf.FrameAnnotation(cam.name, cam.width, cam.height, masks))
    by_name = {name: k for k, name in scene.object_names.items()}
    return scene, annotations, lerf.cameras_for_frames(scene.cameras, annotations), by_name


@pytest.mark.parametrize("protocol", lerf.PROTOCOLS)
def test_perfect_selection_scores_high(lerf_scene, protocol):
    scene, anns, cams, by_name = lerf_scene
    calls = []

    def select(text):
        calls.append(text)
        return scene.members(0, by_name[text])

    result = lerf.evaluate_lerf(scene.gaussians, cams, anns, select, protocol=protocol)
    assert len(result.pairs) == sum(len(a.masks) for a in anns) >= 6
    assert sorted(calls) == sorted(set(calls))  # once per category
    # Not 1: the truth is the visible, occluded object (label weight >= 0.5) while the
    # prediction renders the selection alone (opacity > 0.7); on 96 x 72 views the boundary
    # pixels where the two rules differ are a good share of each object (measured 0.85 / 0.82).
    assert result.miou > 0.8 and result.acc_50 == 1.0
    assert result.threshold == lerf.DEFAULT_THRESHOLDS[protocol]


def test_wrong_and_empty_selections_score_zero(lerf_scene):
    scene, anns, cams, by_name = lerf_scene
    other = {k: k % 3 + 1 for k in range(1, 4)}
    wrong = lerf.evaluate_lerf(scene.gaussians, cams, anns, lambda t: scene.members(0, other[by_name[t]]))
    assert wrong.miou < 0.1 and wrong.acc_25 == 0.0
    empty = lerf.evaluate_lerf(scene.gaussians, cams, anns, lambda t: np.array([], np.int64))
    assert empty.miou == 0.0 and all(p.n_selected == 0 and p.predicted_pixels == 0 for p in empty.pairs)
    empty2d = lerf.evaluate_lerf(scene.gaussians, cams, anns, lambda t: [], protocol="langsplat_2d")
    assert empty2d.miou == 0.0


def test_half_selection_by_hand(lerf_scene):
    """IoU of each pair equals the IoU of the masks computed here from the same render."""
    scene, anns, cams, by_name = lerf_scene
    half = {k: scene.members(0, k)[::2] for k in by_name.values()}
    result = lerf.evaluate_lerf(scene.gaussians, cams, anns, lambda t: half[by_name[t]], threshold=0.5)
    for p in result.pairs:
        ann = next(a for a in anns if a.name == p.frame)
        alpha = xs.render(scene.gaussians.subset(half[by_name[p.category]]), cams[p.frame]).alpha
        assert p.iou == pytest.approx(lerf.mask_iou(alpha > 0.5, ann.masks[p.category]))
        assert p.predicted_pixels == int((alpha > 0.5).sum())


def test_cameras_are_rescaled_to_the_annotation(lerf_scene):
    scene, anns, cams, by_name = lerf_scene
    select = lambda t: scene.members(0, by_name[t])  # noqa: E731
    big = {name: c.scaled(2 * c.width, 2 * c.height) for name, c in cams.items()}
    a = lerf.evaluate_lerf(scene.gaussians, cams, anns, select)
    b = lerf.evaluate_lerf(scene.gaussians, big, anns, select)
    np.testing.assert_allclose(b.ious, a.ious, atol=1e-3)
    squashed = {name: c.scaled(c.width, 2 * c.height) for name, c in cams.items()}
    with pytest.raises(ValueError, match="aspect"):
        lerf.evaluate_lerf(scene.gaussians, squashed, anns, select)


def test_evaluate_lerf_errors(lerf_scene):
    scene, anns, cams, by_name = lerf_scene
    g = scene.gaussians
    with pytest.raises(ValueError, match="no camera"):
        lerf.evaluate_lerf(g, {}, anns, lambda t: [0])
    with pytest.raises(ValueError, match="no camera for annotated frames"):
        lerf.cameras_for_frames(scene.cameras[3:], anns)
    with pytest.raises(ValueError, match="outside"):
        lerf.evaluate_lerf(g, cams, anns, lambda t: [len(g)])
    with pytest.raises(ValueError, match="integer ids"):
        lerf.evaluate_lerf(g, cams, anns, lambda t: [0.5])
    with pytest.raises(ValueError, match="unknown LERF protocol"):
        lerf.evaluate_lerf(g, cams, anns, lambda t: [0], protocol="mine")
    with pytest.raises(ValueError, match="expected"):
        lerf.FrameAnnotation("f", 4, 3, {"a": np.zeros((4, 3), bool)})
