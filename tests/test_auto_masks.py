"""Automatic masks: post-processing on crafted inputs with known answers, and the whole
generator through a generated ONNX model on a picture with known regions."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from extrinsplat.masks import auto, upscale
from extrinsplat.masks.auto import (
    AutoMaskSettings,
    clean_candidate,
    generate_candidates,
    generate_label_images,
    granularity_ranks,
)
from extrinsplat.masks.candidates import (
    MaskCandidate,
    box_iou,
    box_nms,
    candidate_from_mask,
    label_image,
    point_grid,
    remove_small_regions,
    stability_score,
)
from extrinsplat.masks.sam_frame import ImageEmbedding, SamModelError
from extrinsplat.masks.upscale import packed_crop, upscale_tiles, upscaled_masks
from helpers import SAM2_DECODER, SAM_DECODER, SAM_LOCAL_DECODERS, make_sam_model

pytest.importorskip("onnx")


def test_point_grid():
    np.testing.assert_allclose(point_grid(2), [[0.25, 0.25], [0.75, 0.25], [0.25, 0.75], [0.75, 0.75]])
    assert point_grid(32).shape == (1024, 2)


def test_stability_score_known_answer():
    logits = np.array([[3.0, 2.0, 0.5, -0.5, -2.0, -3.0]]).reshape(1, 1, 6)
    # > +1: {3, 2} = 2 pixels; > -1: {3, 2, 0.5, -0.5} = 4 pixels
    np.testing.assert_allclose(stability_score(logits, 0.0, 1.0), [0.5])
    np.testing.assert_allclose(stability_score(logits, 0.0, 2.5), [1 / 5])  # > 2.5: {3}; > -2.5: 5 pixels
    np.testing.assert_allclose(stability_score(logits, 1.0, 1.0), [1 / 3])  # > 2: {3}; > 0: {3, 2, 0.5}
    assert stability_score(-np.ones((2, 3, 3)), 0.0, 1.0).tolist() == [0.0, 0.0]  # empty: 0, not NaN


def test_box_iou_and_nms_known_answer():
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [50, 50, 60, 60], [0, 0, 10, 10]])
    iou = box_iou(boxes, boxes)
    np.testing.assert_allclose(iou[0, 1], 81 / 119)
    assert iou[0, 2] == 0 and iou[0, 3] == 1
    scores = np.array([0.9, 0.8, 0.95, 0.9])
    np.testing.assert_array_equal(box_nms(boxes, scores, 0.7), [2, 0, 1])  # 3 duplicates 0 (tie: 0 first)
    np.testing.assert_array_equal(box_nms(boxes, scores, 0.6), [2, 0])
    assert box_nms(np.zeros((0, 4)), np.zeros(0), 0.7).tolist() == []


def test_remove_small_regions_known_answer():
    mask = np.zeros((20, 20), bool)
    mask[2:14, 2:14] = True  # a 144-px blob
    mask[5:7, 5:7] = False  # with a 4-px hole
    mask[17:19, 17:19] = True  # and a 4-px island
    filled, changed = remove_small_regions(mask, 5, "holes")
    assert changed and filled[5:7, 5:7].all() and filled.sum() == mask.sum() + 4
    cleaned, changed = remove_small_regions(filled, 5, "islands")
    assert changed and not cleaned[17:, 17:].any() and cleaned.sum() == 144
    same, changed = remove_small_regions(cleaned, 5, "islands")
    assert not changed and same is cleaned
    tiny = np.zeros((10, 10), bool)
    tiny[0, 0] = tiny[5:7, 5] = True  # every island below the area: the largest is kept
    kept, _ = remove_small_regions(tiny, 10, "islands")
    assert kept.sum() == 2 and kept[5:7, 5].all()


def _reference_small_regions(mask, min_area, mode):
    """scipy.ndimage twin of remove_small_regions (8-connected)."""
    working = ~mask if mode == "holes" else mask
    regions, n = ndimage.label(working, structure=np.ones((3, 3)))
    sizes = ndimage.sum(np.ones_like(regions), regions, index=np.arange(1, n + 1))
    small = np.flatnonzero(sizes < min_area) + 1
    if mode == "holes":
        return mask | np.isin(regions, small)
    keep = np.setdiff1d(np.arange(1, n + 1), small)
    if n and len(keep) == 0:
        keep = [int(np.argmax(sizes)) + 1]
    return np.isin(regions, keep)


@pytest.mark.parametrize("seed", range(6))
def test_remove_small_regions_matches_reference(seed):
    rng = np.random.default_rng(seed)
    mask = ndimage.binary_opening(rng.random((40, 50)) < 0.55)
    for mode in ("holes", "islands"):
        got, _ = remove_small_regions(mask, 6, mode)
        np.testing.assert_array_equal(got, _reference_small_regions(mask, 6, mode))


def test_label_image_small_on_top_and_min_area():
    big = np.zeros((30, 30), bool)
    big[0:20, 0:20] = True
    small = np.zeros((30, 30), bool)
    small[5:10, 5:10] = True
    hidden = np.zeros((30, 30), bool)
    hidden[6:9, 6:9] = True  # smaller still: painted over `small`
    covered = np.zeros((30, 30), bool)
    covered[0:20, 0:21] = True  # larger than big: painted first, only a 20-px column remains
    cands = [candidate_from_mask(m, 0.9, 1.0) for m in (small, big, hidden, covered)]
    labels = label_image(cands, (30, 30), min_label_area=0)
    assert labels[7, 7] == 4 and labels[5, 5] == 3 and labels[15, 15] == 2 and labels[0, 20] == 1
    assert labels.dtype == np.int32 and set(np.unique(labels)) == {0, 1, 2, 3, 4}
    labels = label_image(cands, (30, 30), min_label_area=12)
    assert set(np.unique(labels)) == {0, 1, 2, 3}  # `hidden` (9 px) dropped, ids stay consecutive
    assert labels[7, 7] == 3 and labels[0, 20] == 1  # ... and `small` shows again where it was
    labels = label_image(cands, (30, 30), min_label_area=21)  # `small` (16 visible) and `covered` (20)
    assert set(np.unique(labels)) == {0, 1} and labels[7, 7] == 1 and labels[0, 20] == 0


def test_candidate_crop_round_trip():
    m = np.zeros((7, 9), bool)
    m[2:5, 3:8] = True
    m[4, 3] = False
    c = candidate_from_mask(m, 0.5, 0.9)
    assert (c.y0, c.x0, c.crop.shape) == (2, 3, (3, 5)) and c.box.tolist() == [3, 2, 8, 5]
    np.testing.assert_array_equal(c.full((7, 9)), m)
    assert c.area == m.sum() and candidate_from_mask(np.zeros((3, 3), bool), 1, 1) is None


def test_granularity_ranks():
    low = -np.ones((2, 3, 4, 4), np.float32)
    low[0, 0, :2] = 1  # 8 px
    low[0, 1, :1] = 1  # 4 px
    low[0, 2] = 1  # 16 px
    low[1, :, :1] = 1  # all equal: the later output counts as larger
    np.testing.assert_array_equal(granularity_ranks(low), [[1, 2, 0], [2, 1, 0]])


# -- end to end ------------------------------------------------------------------------------


def scene_image(H=96, W=128):
    """Background 0; object A (250) with a nested part B (195); object C (110). Edges on even
    pixels: the tiny encoder samples the centres of 16x16 cells of the 1024 frame, 2x2 pixels
    here, so the embedding holds pure values (SAM 2 squashes the image: give it a square one)."""
    image = np.zeros((H, W, 3), np.uint8)
    regions = np.zeros((H, W), np.int32)  # 1 = A outside B, 2 = B, 3 = C
    image[10:70, 10:70], regions[10:70, 10:70] = 250, 1
    image[30:50, 30:50], regions[30:50, 30:50] = 195, 2
    image[20:80, 90:120], regions[20:80, 90:120] = 110, 3
    return image, regions


def _matches(labels, truth_masks, min_iou=0.9):
    """Every true mask is one label with IoU >= min_iou, and no label is left over."""
    used = set()
    for t in truth_masks:
        ids, counts = np.unique(labels[t], return_counts=True)
        k = ids[np.argmax(counts)]
        iou = (t & (labels == k)).sum() / (t | (labels == k)).sum()
        assert k > 0 and iou >= min_iou, (k, iou)
        used.add(int(k))
    assert used == set(np.unique(labels)) - {0}


# helpers.SAM_DECODER and SAM2_DECODER: for scene_image's ImageNet-normalised values, one output of
# large tolerance (A and B together), the others of small tolerance (one region each).


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    path = tmp_path_factory.mktemp("models")
    return {"sam": make_sam_model(path, "sam", **SAM_DECODER), "sam2": make_sam_model(path, "sam2", **SAM2_DECODER)}


@pytest.mark.parametrize("layout,size", [("sam", (96, 128)), ("sam2", (128, 128))])
def test_three_levels_recover_the_known_regions(models, layout, size):
    image, regions = scene_image(*size)
    labels = generate_label_images(models[layout], image, points_per_side=12)
    assert labels.shape == (3, *size) and labels.dtype == np.int32
    bg, a_ring, b, c = (regions == k for k in range(4))
    _matches(labels[0], [bg, a_ring | b, c])  # whole: A with its part B
    for level in (1, 2):  # part and subpart: the two small-tolerance outputs, one region each
        _matches(labels[level], [bg, a_ring, b, c])
    # larger first, smaller on top: ids in order of area, the background (largest) is 1
    assert labels[1][0, 0] == 1 and labels[1][40, 40] == 4


def test_iou_filter_empties_the_level_of_low_scored_outputs(models):
    image, regions = scene_image(128, 128)
    labels = generate_label_images(models["sam2"], image, points_per_side=12, pred_iou_thresh=0.92)
    assert (labels[0] == 0).all()  # the large-tolerance output (iou 0.91) is the whole level
    _matches(labels[1], [regions == k for k in range(4)])


def test_batching_does_not_change_the_answer(models):
    image, _ = scene_image(128, 128)
    a = generate_label_images(models["sam2"], image, points_per_side=8, points_per_batch=64)
    b = generate_label_images(models["sam2"], image, points_per_side=8, points_per_batch=5)
    np.testing.assert_array_equal(a, b)


def test_stability_filter_drops_soft_masks(tmp_path):
    # logits within +-1 of 0 everywhere near edges
    soft = make_sam_model(tmp_path, "sam2", **{**SAM2_DECODER, "sharpness": 0.3})
    image, _ = scene_image(128, 128)
    assert (generate_label_images(soft, image, points_per_side=8) == 0).all()
    kept = generate_label_images(soft, image, points_per_side=8, stability_score_thresh=0.0, min_label_area=0)
    assert kept.max() > 0


def test_single_mask_decoder_is_refused_for_auto_masks(tmp_path):
    single = make_sam_model(tmp_path, "sam", radii=(500,), tolerances=(0.45,), ious=(0.99,))
    with pytest.raises(SamModelError, match="multimask outputs"):
        generate_label_images(single, scene_image()[0], points_per_side=2)


def test_settings_are_checked():
    with pytest.raises(ValueError, match="box_nms_thresh"):
        AutoMaskSettings(box_nms_thresh=1.5)
    with pytest.raises(ValueError, match="points_per_side"):
        AutoMaskSettings(points_per_side=0)
    for bad, name in (
        (dict(points_per_side=2.5), "points_per_side"),
        (dict(points_per_batch=2.5), "points_per_batch"),
        (dict(pred_iou_thresh=float("nan")), "pred_iou_thresh"),
        (dict(stability_score_thresh=-0.1), "stability_score_thresh"),
        (dict(stability_score_offset=float("nan")), "stability_score_offset"),
        (dict(mask_threshold=float("inf")), "mask_threshold"),
    ):
        with pytest.raises(ValueError, match=name):
            AutoMaskSettings(**bad)
    assert isinstance(candidate_from_mask(np.ones((2, 2), bool), 1, 1), MaskCandidate)


# -- fast path against the reference ---------------------------------------------------------


def crafted_logits(rng, size=256):
    """Low-res logits with smooth random fields, plateaus exactly on the thresholds 0 and +-1,
    values a hair from them, a constant above everything, one below, and a small step."""
    field = ndimage.gaussian_filter(rng.normal(size=(8, size, size)), (0, 5, 5)) * 40
    low = field.astype(np.float32)
    low[1] = np.round(low[1])  # plateaus at -1, 0, 1
    low[2] = np.round(low[2]) + np.float32(1e-6) * rng.choice([-1, 0, 1], (size, size))
    low[3], low[4] = 5.0, -3.0
    low[5] = -1.0
    low[5, 40:43, 100:104] = 1.0
    return low


@pytest.mark.parametrize(
    "layout,size", [("sam", (97, 131)), ("sam", (300, 40)), ("sam2", (61, 173)), ("sam", (256, 256))]
)
@pytest.mark.parametrize("threshold,offset", [(0.0, 1.0), (0.1, 0.7)])
def test_upscaled_masks_match_the_full_upscale(models, layout, size, threshold, offset):
    model, rng = models[layout], np.random.default_rng(size[0])
    emb = ImageEmbedding({}, size, model.resized_size(*size))
    low = crafted_logits(rng)
    tiles = upscale_tiles(*model.upscale_maps(low.shape[-2:], emb))
    counts, boxes, bits = upscaled_masks(low, tiles, threshold, offset)
    logits = model.upscale(low, emb)  # the reference: every mask at full size
    for k, (lk, ck, bk) in enumerate(zip(logits, counts, boxes)):
        want = [
            np.count_nonzero(lk > threshold - offset),
            np.count_nonzero(lk > threshold),
            np.count_nonzero(lk > threshold + offset),
        ]
        assert ck.tolist() == want, k
        np.testing.assert_array_equal(np.unpackbits(bits[k], axis=1, count=size[1]).view(bool), lk > threshold)
        c = candidate_from_mask(lk > threshold, 0.9, 1.0)
        if c is None:
            assert ck[1] == 0
            continue
        assert bk.tolist() == c.box.tolist()
        got = packed_crop(bits[k], bk, 0.9, 1.0).unpack()
        assert (got.y0, got.x0) == (c.y0, c.x0) and got.crop.dtype == bool
        np.testing.assert_array_equal(got.crop, c.crop)
    stab = np.where(counts[:, 0] > 0, counts[:, 2] / np.maximum(counts[:, 0], 1), 0.0)
    np.testing.assert_array_equal(stab, stability_score(logits, threshold, offset))


@pytest.mark.parametrize("layout", ["sam", "sam2"])
def test_upscale_block_is_bit_identical_to_upscale(models, layout):
    model = models[layout]
    emb = ImageEmbedding({}, (45, 70), model.resized_size(45, 70))
    low = crafted_logits(np.random.default_rng(1))[2]
    tiles = upscale_tiles(*model.upscale_maps(low.shape, emb))
    out = np.empty((45, 70), np.float32)
    tmp = np.empty((tiles.rows, 70), np.float32)
    block = np.ascontiguousarray(low[: tiles.rows, : tiles.cols])
    maps = (tiles.my_ptr, tiles.my_idx, tiles.my_val, tiles.mx_ptr, tiles.mx_idx, tiles.mx_val)
    upscale._upscale_block(block, 0, 45, 0, 70, 0, tiles.rows - 1, *maps, tmp, out)
    assert np.array_equal(out.view(np.uint32), model.upscale(low, emb).view(np.uint32))


def test_identity_map_when_the_logits_are_at_image_size(models):
    model = models["sam2"]
    emb = ImageEmbedding({}, (256, 256), (1024, 1024))
    low = crafted_logits(np.random.default_rng(2))[:3]
    counts, _, _ = upscaled_masks(low, upscale_tiles(*model.upscale_maps(low.shape[-2:], emb)))
    assert counts[:, 1].tolist() == [int((m > 0).sum()) for m in low]


def _random_blobs(rng, shape, p=0.5):
    return ndimage.binary_opening(rng.random(shape) < p)


@pytest.mark.parametrize("seed", range(8))
def test_cleanup_on_the_box_matches_the_full_image(seed):
    """Holes that open onto the box edge, holes at the image edge, islands, every island small."""
    rng = np.random.default_rng(seed)
    shape = (60, 80) if seed < 6 else (9, 12)  # a small image: the background beyond the box is small too
    for _ in range(6):
        h, w = rng.integers(3, shape[0]), rng.integers(3, shape[1])
        y0, x0 = rng.integers(0, shape[0] - h + 1), rng.integers(0, shape[1] - w + 1)
        mask = np.zeros(shape, bool)
        mask[y0 : y0 + h, x0 : x0 + w] = _random_blobs(rng, (h, w), rng.uniform(0.4, 0.8))
        c = candidate_from_mask(mask, 0.9, 1.0)
        if c is None:
            continue
        for min_area in (3, 12, 40):
            got, changed = clean_candidate(c, shape, min_area)
            want, want_changed = auto._clean_full(c, shape, min_area)
            assert changed == want_changed
            if want is None:
                assert got is None
            else:
                np.testing.assert_array_equal(got.full(shape), want.full(shape))
                assert got.box.tolist() == want.box.tolist()


def test_cleanup_ties_pick_the_first_island_in_raster_order():
    mask = np.zeros((20, 20), bool)
    mask[12:14, 3:5] = mask[4:6, 15:17] = True  # two 4-px islands, the second one first in raster order
    kept, changed = remove_small_regions(mask, 10, "islands")
    assert changed and kept[4, 15] and not kept[12, 3]
    got, _ = clean_candidate(candidate_from_mask(mask, 1, 1), (20, 20), 10)
    np.testing.assert_array_equal(got.full((20, 20)), kept)


def block_image(height, width, seed=0):
    """Random grey 8x8-pixel blocks: ragged regions with holes and islands."""
    blocks = np.random.default_rng(seed).choice([0, 110, 195, 250], (-(-height // 8), -(-width // 8)))
    return np.repeat(np.kron(blocks, np.ones((8, 8)))[:height, :width, None], 3, 2).astype(np.uint8)


# helpers.SAM_LOCAL_DECODERS: local masks with soft edges, discs of 12-40 low-res pixels.
@pytest.fixture(scope="module")
def local_models(tmp_path_factory):
    path = tmp_path_factory.mktemp("local")
    return {layout: make_sam_model(path, layout, **dec) for layout, dec in SAM_LOCAL_DECODERS.items()}


@pytest.mark.parametrize("layout,size", [("sam", (75, 101)), ("sam", (96, 128)), ("sam2", (128, 128))])
def test_fast_and_reference_generators_agree(local_models, layout, size):
    """The same candidates (boxes, crops, scores) and label images, on ragged regions whose
    masks are cut by their discs, have holes and islands and are cleaned."""
    model = local_models[layout]
    emb = model.embed(block_image(*size, seed=size[0]))
    settings = AutoMaskSettings(points_per_side=9, min_region_area=30, min_label_area=10, stability_score_thresh=0.8)
    fast = generate_candidates(model, emb, settings)
    ref = generate_candidates(model, emb, settings, reference=True)
    assert sum(map(len, ref)) >= 20
    for f, r in zip(fast, ref):
        assert [(c.y0, c.x0, c.score, c.stability) for c in f] == [(c.y0, c.x0, c.score, c.stability) for c in r]
        for a, b in zip(f, r):
            np.testing.assert_array_equal(a.crop, b.crop)
    np.testing.assert_array_equal(
        generate_label_images(model, emb, settings), generate_label_images(model, emb, settings, reference=True)
    )
