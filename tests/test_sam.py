"""SAM-family ONNX plumbing: tiny generated encoder/decoder files (helpers.make_sam_model) with the
official input and output names and shapes, whose masks are known functions of the image and the prompt."""

from __future__ import annotations

import numpy as np
import pytest

from extrinsplat.masks.sam import SamModelError, SamOnnx, prompt_arrays
from helpers import SAM_HF_DECODER, make_sam_decoder, make_sam_encoder, make_sam_model

pytest.importorskip("onnx")


def _centroid(mask):
    rows, cols = np.nonzero(mask)
    return cols.mean() + 0.5, rows.mean() + 0.5  # project convention: pixel centres at +0.5


# -- layouts, names, shapes --------------------------------------------------------------------


def test_layout_detection_and_multimask_outputs(tmp_path):
    sam = make_sam_model(tmp_path, "sam")
    sam2 = make_sam_model(tmp_path, "sam2", radii=(6, 10, 3), batch=None)
    assert (sam.layout, sam.max_batch, sam.low_res_size) == ("sam", 1, 256)
    assert (sam2.layout, sam2.max_batch) == ("sam2", None)
    assert sam.multimask_slice(4) == slice(1, 4) and sam2.multimask_slice(3) == slice(0, 3)
    with pytest.raises(SamModelError, match="return-single-mask"):
        sam.multimask_slice(1)


def test_decoder_missing_or_unexpected_input_is_named(tmp_path):
    enc = make_sam_encoder(tmp_path / "enc.onnx")
    bad = make_sam_decoder(tmp_path / "bad.onnx", drop_input="orig_im_size")
    with pytest.raises(SamModelError, match=r"bad\.onnx.*missing inputs \['orig_im_size'\]"):
        SamOnnx(enc, bad)
    extra = make_sam_decoder(tmp_path / "extra.onnx", extra_input="temperature")
    with pytest.raises(SamModelError, match=r"unexpected inputs \['temperature'\]"):
        SamOnnx(enc, extra)


def test_encoder_that_does_not_fit_the_decoder(tmp_path):
    enc2 = make_sam_encoder(tmp_path / "enc2.onnx", "sam2")
    dec = make_sam_decoder(tmp_path / "dec.onnx", "sam")
    with pytest.raises(SamModelError, match="enc2.onnx.*one output"):
        SamOnnx(enc2, dec)
    enc = make_sam_encoder(tmp_path / "enc.onnx", "sam")
    dec2 = make_sam_decoder(tmp_path / "dec2.onnx", "sam2", radii=(6, 10, 3), batch=None)
    with pytest.raises(SamModelError, match=r"lacks outputs \['image_embed', 'high_res_feats_0'"):
        SamOnnx(enc, dec2)


def test_not_an_onnx_file(tmp_path):
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    enc = make_sam_encoder(tmp_path / "enc.onnx")
    with pytest.raises(SamModelError, match="junk.onnx: onnxruntime cannot load it"):
        SamOnnx(enc, junk)
    with pytest.raises(FileNotFoundError, match="nope.onnx"):
        SamOnnx(enc, tmp_path / "nope.onnx")


# -- preprocessing -----------------------------------------------------------------------------


def test_sam_preprocessing_longest_side_pad_and_imagenet_normalisation(tmp_path):
    model = make_sam_model(tmp_path, "sam")
    image = np.zeros((200, 300, 3), np.uint8)
    image[..., 0], image[..., 1], image[..., 2] = 255, 128, 0
    x, resized = model.preprocess(image)
    assert resized == (683, 1024)  # 200 * 1024/300 = 682.67 -> 683, as SAM's ResizeLongestSide
    assert x.shape == (1, 3, 1024, 1024) and x.dtype == np.float32
    expect = (np.array([255, 128, 0]) / 255 - [0.485, 0.456, 0.406]) / [0.229, 0.224, 0.225]
    np.testing.assert_allclose(x[0, :, 100, 500], expect, rtol=1e-5)
    assert (x[0, :, 683:, :] == 0).all()  # padded bottom-right with zeros after normalising
    np.testing.assert_allclose(x[0, :, 682, 1023], expect, rtol=1e-5)


def test_sam2_preprocessing_squashes_to_square(tmp_path):
    model = make_sam_model(tmp_path, "sam2", radii=(6, 10, 3), batch=None)
    image = np.full((200, 300, 3), 255, np.uint8)
    x, resized = model.preprocess(image)
    assert resized == (1024, 1024) and x.shape == (1, 3, 1024, 1024)
    np.testing.assert_allclose(
        x[0, :, -1, -1], (1 - np.array([0.485, 0.456, 0.406])) / [0.229, 0.224, 0.225], rtol=1e-5
    )


def test_coordinates_to_model_frame():
    class Stub(SamOnnx):
        def __init__(self, layout):
            self.layout, self.input_size = layout, 1024

    sam, sam2 = Stub("sam"), Stub("sam2")
    # portrait 400 x 200: SAM resizes to 1024 x 512, pixel centre (x, y) -> index (x - 0.5) * scale
    np.testing.assert_allclose(sam.to_model_coords([[0.5, 0.5], [200.5, 100.5]], (400, 200)), [[0, 0], [512, 256]])
    np.testing.assert_allclose(sam2.to_model_coords([[200.5, 100.5]], (400, 200)), [[1024, 256]])
    xy, labels = prompt_arrays(box=(10, 20, 30, 60), points=[[5, 5]])
    np.testing.assert_allclose(xy, [[5, 5], [10.5, 20.5], [29.5, 59.5]])
    np.testing.assert_array_equal(labels, [1, 2, 3])


@pytest.mark.parametrize("layout", ["sam", "sam2"])
def test_upscale_known_answer(tmp_path, layout):
    """Low-res logits +1 on the left half of the low-res frame (for SAM only in the rows that
    hold the image, -1 in the padding): the boundary lands exactly at the matching column of the
    original image, and every image row is inside."""
    model = make_sam_model(tmp_path, layout, **({} if layout == "sam" else {"radii": (6, 10, 3), "batch": None}))
    from extrinsplat.masks.sam_frame import ImageEmbedding

    H, W = 200, 400
    emb = ImageEmbedding({}, (H, W), model.resized_size(H, W))
    low = -np.ones((1, 256, 256), np.float32)
    low[:, :, :128] = 1.0
    if layout == "sam":
        low[:, 128:, :] = -1.0  # the padding rows: 1024-frame rows >= 512, below the image
    mask = model.upscale(low, emb)[0] > 0
    assert mask.shape == (H, W)
    edge = W // 2 if layout == "sam2" else 200  # SAM: 128 low-res = 512 of 1024 = 200 of 400 px
    assert mask[:, :edge].all() and not mask[:, edge:].any()


def _reference_upscale(low, layout, image_size, resized):
    """SAM's mask post-processing with OpenCV resizes (bilinear, half-pixel centres)."""
    import cv2

    H, W = image_size
    out = []
    for m in low:
        if layout == "sam":
            m = cv2.resize(m, (1024, 1024), interpolation=cv2.INTER_LINEAR)[: resized[0], : resized[1]]
        out.append(cv2.resize(np.ascontiguousarray(m), (W, H), interpolation=cv2.INTER_LINEAR))
    return np.stack(out)


@pytest.mark.parametrize(
    "layout,size", [("sam", (200, 300)), ("sam", (742, 990)), ("sam", (1500, 700)), ("sam2", (371, 495))]
)
def test_upscale_matches_resize_crop_resize(tmp_path, layout, size):
    from extrinsplat.masks.sam_frame import ImageEmbedding

    model = make_sam_model(tmp_path, layout, **({} if layout == "sam" else {"radii": (6, 10, 3), "batch": None}))
    emb = ImageEmbedding({}, size, model.resized_size(*size))
    low = np.random.default_rng(0).normal(0, 5, (3, 256, 256)).astype(np.float32)
    got = model.upscale(low, emb)
    np.testing.assert_allclose(got, _reference_upscale(low, layout, size, emb.resized), atol=2e-4)


# -- end to end through onnxruntime -----------------------------------------------------------


@pytest.mark.parametrize("layout,shape", [("sam", (200, 300)), ("sam", (300, 180)), ("sam2", (200, 300))])
def test_point_prompt_mask_centred_on_the_point(tmp_path, layout, shape):
    kw = {} if layout == "sam" else {"radii": (6, 10, 3), "tolerances": (9, 9, 9), "batch": None}
    model = make_sam_model(tmp_path, layout, **kw)
    image = np.full((*shape, 3), 90, np.uint8)
    emb = model.embed(image)
    for x, y in [(100.5, 50.5), (140.0, 170.25), (20.5, 30.5)]:
        if y >= shape[0] or x >= shape[1]:
            continue
        masks, scores = model.segment(emb, points=[[x, y]])
        assert masks.shape == (3, *shape) and scores.shape == (3,)
        assert np.all(np.diff(scores) <= 0)  # best first
        cx, cy = _centroid(masks[0])
        assert abs(cx - x) < 0.75 and abs(cy - y) < 0.75, (cx, cy, x, y)
    if layout == "sam":  # the disc of radius 10 low-res px = 40 model px has radius 40 / s original px
        masks, _ = model.segment(emb, points=[[100.5, 50.5]], multimask=True)
        radius = 40 / (1024 / max(shape))
        areas = sorted(m.sum() for m in masks)
        np.testing.assert_allclose(areas[-1], np.pi * radius**2, rtol=0.1)


def test_box_prompt_and_single_mask_token(tmp_path):
    model = make_sam_model(tmp_path, "sam")
    image = np.full((200, 300, 3), 90, np.uint8)
    masks, scores = model.segment(image, box=(60, 40, 120, 90))
    assert masks.shape == (1, 200, 300)
    np.testing.assert_allclose(scores, [0.99])  # token 0: the single-mask output
    cx, cy = _centroid(masks[0])  # the decoder centres on the first point: the top-left corner pixel
    assert abs(cx - 60.5) < 0.75 and abs(cy - 40.5) < 0.75


def test_mask_follows_the_image_content(tmp_path):
    """Bright square on dark: a point inside gives a mask cut to the square (tolerance), the
    decoder seeing the image only through the encoder's embedding."""
    model = make_sam_model(tmp_path, "sam", radii=(500, 500, 500, 500), tolerances=(0.5, 0.5, 0.5, 0.5))
    image = np.zeros((256, 256, 3), np.uint8)
    image[64:128, 128:192] = 255  # aligned to the 64x64 embedding cells (4 px here)
    masks, _ = model.segment(image, points=[[150, 100]], multimask=False)
    expect = np.zeros((256, 256), bool)
    expect[64:128, 128:192] = True
    assert (masks[0] != expect).sum() <= 2 * (64 + 64)  # at most a 1-px rim of bilinear rounding


def test_batched_prompts_match_one_by_one(tmp_path):
    model = make_sam_model(tmp_path, "sam2", radii=(6, 10, 3), batch=None)
    emb = model.embed(np.full((120, 160, 3), 50, np.uint8))
    pts = np.array([[[20.5, 30.5]], [[100.5, 60.5]], [[150.0, 110.0]]])
    low, iou = model.predict_low_res(emb, pts, np.ones((3, 1)))
    assert low.shape == (3, 3, 256, 256) and iou.shape == (3, 3)
    for k in range(3):
        one, _ = model.predict_low_res(emb, pts[k : k + 1], np.ones((1, 1)))
        np.testing.assert_allclose(low[k], one[0], atol=1e-5)


def test_hwc_encoder_with_preprocessing_inside(tmp_path):
    model = make_sam_model(tmp_path, "sam", hwc=True)
    image = np.full((200, 300, 3), 90, np.uint8)
    x, _ = model.preprocess(image)
    assert x.shape == (683, 1024, 3)
    masks, _ = model.segment(image, points=[[100.5, 50.5]])
    cx, cy = _centroid(masks[0])
    assert abs(cx - 100.5) < 0.75 and abs(cy - 50.5) < 0.75


def test_bad_prompts_and_images(tmp_path):
    model = make_sam_model(tmp_path, "sam")
    emb = model.embed(np.zeros((50, 60, 3), np.uint8))
    with pytest.raises(SamModelError, match="box or at least one point"):
        model.segment(emb)
    with pytest.raises(SamModelError, match="x1 > x0"):
        model.segment(emb, box=(10, 10, 5, 20))
    with pytest.raises(SamModelError, match="point labels must be 1"):
        model.segment(emb, points=[[1, 1]], point_labels=[2])
    with pytest.raises(SamModelError, match=r"\(H, W, 3\) RGB"):
        model.embed(np.zeros((50, 60), np.uint8))


# -- the transformers.js layout (Xenova / onnx-community SAM and SlimSAM) ----------------------


def test_transformers_js_layout_gives_the_official_exports_masks(tmp_path):
    """The same masks as the official layout's multimask outputs: the SAM processor's resize,
    normalisation, coordinates and resize-crop-resize of the low-res logits."""
    hf = make_sam_model(tmp_path, "sam_hf", **SAM_HF_DECODER)
    sam = make_sam_model(tmp_path, "sam", radii=(6, 10, 6, 3), ious=(0.99, 0.95, 0.93, 0.91))
    assert (hf.layout, hf.n_masks, hf.max_batch, hf.low_res_size, hf.input_size) == ("sam_hf", 3, None, 256, 1024)
    image = np.random.default_rng(0).integers(0, 255, (200, 300, 3), dtype=np.uint8)
    x_hf, resized = hf.preprocess(image)
    np.testing.assert_array_equal(x_hf, sam.preprocess(image)[0])
    assert resized == (683, 1024)
    emb = hf.embed(image)
    assert sorted(emb.features) == ["image_embeddings", "image_positional_embeddings"]
    for point in ([100.5, 50.5], [20.0, 170.25]):
        masks, scores = hf.segment(emb, points=[point], multimask=True)
        expect, expect_scores = sam.segment(image, points=[point], multimask=True)
        np.testing.assert_array_equal(masks, expect)
        np.testing.assert_allclose(scores, expect_scores)
        one, best = hf.segment(emb, points=[point], multimask=False)  # the best of the three
        assert one.shape == (1, 200, 300) and best.tolist() == [np.float32(0.95)]


def test_transformers_js_prompts_are_a_point_batch(tmp_path):
    model = make_sam_model(tmp_path, "sam_hf", **SAM_HF_DECODER)
    emb = model.embed(np.full((120, 160, 3), 50, np.uint8))
    pts = np.array([[[20.5, 30.5]], [[100.5, 60.5]], [[150.0, 110.0]]])
    low, iou = model.predict_low_res(emb, pts, np.ones((3, 1)))
    assert low.shape == (3, 3, 256, 256) and iou.shape == (3, 3)
    for k in range(3):
        one, _ = model.predict_low_res(emb, pts[k : k + 1], np.ones((1, 1)))
        np.testing.assert_allclose(low[k], one[0], atol=1e-5)
    fixed = make_sam_model(tmp_path, "sam_hf", **{**SAM_HF_DECODER, "batch": 1})
    assert fixed.max_batch == 1
    np.testing.assert_allclose(fixed.predict_low_res(emb, pts, np.ones((3, 1)))[0], low, atol=1e-5)


def test_transformers_js_layout_takes_points_only(tmp_path):
    model = make_sam_model(tmp_path, "sam_hf", **SAM_HF_DECODER)
    emb = model.embed(np.full((50, 60, 3), 90, np.uint8))
    with pytest.raises(SamModelError, match="point prompts only"):
        model.segment(emb, box=(10, 10, 30, 30))
    with pytest.raises(SamModelError, match="point prompts only"):
        model.segment(emb, points=[[5, 5]], mask_input=np.zeros((1, 1, 256, 256), np.float32))
    enc = make_sam_encoder(tmp_path / "e.onnx", "sam_hf")
    with pytest.raises(
        SamModelError, match=r"not a transformers.js SAM decoder export: missing inputs \['input_labels'\]"
    ):
        SamOnnx(enc, make_sam_decoder(tmp_path / "d.onnx", "sam_hf", drop_input="input_labels", **SAM_HF_DECODER))
    with pytest.raises(SamModelError, match=r"lacks outputs \['image_positional_embeddings'\]"):
        SamOnnx(make_sam_encoder(tmp_path / "official.onnx", "sam"), tmp_path / "sam_hf_dec.onnx")


# -- from_pretrained: Hub ids (a local server speaking the Hub's protocol) and folders ---------

from extrinsplat.hub import HubError  # noqa: E402
from extrinsplat.masks.sam import sam_files  # noqa: E402

ENC, DEC = "onnx/vision_encoder.onnx", "onnx/prompt_encoder_mask_decoder.onnx"


def _hf_files(tmp_path, **decoder):
    tmp_path.mkdir(parents=True, exist_ok=True)
    make_sam_encoder(tmp_path / "enc.onnx", "sam_hf")
    make_sam_decoder(tmp_path / "dec.onnx", "sam_hf", **{**SAM_HF_DECODER, **decoder})
    return {ENC: (tmp_path / "enc.onnx").read_bytes(), DEC: (tmp_path / "dec.onnx").read_bytes()}


def test_from_pretrained_downloads_caches_pins_and_works_offline(tmp_path, hub, monkeypatch):
    hub.add("Xenova/slimsam-tiny", _hf_files(tmp_path))
    hub.add("Xenova/slimsam-tiny", _hf_files(tmp_path / "old", radii=(3, 3, 3)), revision="v1")
    model = SamOnnx.from_pretrained("Xenova/slimsam-tiny")
    assert model.layout == "sam_hf" and str(tmp_path / "hf") in str(model.encoder_path)
    assert model.decoder_path.parts[-2:] == ("onnx", "prompt_encoder_mask_decoder.onnx")
    image = np.full((64, 80, 3), 90, np.uint8)
    areas = model.segment(image, points=[[40.5, 30.5]], multimask=True)[0].sum(axis=(1, 2))
    pinned = SamOnnx.from_pretrained("Xenova/slimsam-tiny", revision="v1")
    assert pinned.decoder_path != model.decoder_path
    assert pinned.segment(image, points=[[40.5, 30.5]], multimask=True)[0].sum() < areas.sum()
    hub.stop()  # nothing listens now: offline, the cache serves both revisions
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    assert SamOnnx.from_pretrained("Xenova/slimsam-tiny").decoder_path == model.decoder_path
    assert sam_files("Xenova/slimsam-tiny", revision="v1") == (pinned.encoder_path, pinned.decoder_path)


def test_from_pretrained_errors_name_the_manual_route(tmp_path, hub, monkeypatch):
    files = _hf_files(tmp_path)
    hub.add("org/encoder-only", {ENC: files[ENC]})
    with pytest.raises(HubError, match="none of the known file layouts.*no file onnx/prompt_encoder_mask_decoder.onnx"):
        SamOnnx.from_pretrained("org/encoder-only")
    with pytest.raises(HubError, match="no revision 'v9'"):
        SamOnnx.from_pretrained("org/encoder-only", revision="v9")
    hub.requests.clear()
    with pytest.raises(HubError, match="no such repository.*pass that folder") as info:
        SamOnnx.from_pretrained("org/nothing")
    assert len(hub.requests) <= 2  # an unknown repository ends the search: no other layout is asked for
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(HubError, match="offline.*not in the cache.*into a folder.*pass that folder") as info:
        SamOnnx.from_pretrained("Xenova/slimsam-77-uniform")
    assert isinstance(info.value, FileNotFoundError)


def test_from_pretrained_reads_folders_of_either_layout(tmp_path, hub):
    (tmp_path / "tjs" / "onnx").mkdir(parents=True)
    for name, data in _hf_files(tmp_path).items():
        (tmp_path / "tjs" / name).write_bytes(data)
    assert SamOnnx.from_pretrained(tmp_path / "tjs").layout == "sam_hf"
    official = tmp_path / "official"
    official.mkdir()
    make_sam_encoder(official / "sam_vit_b.encoder.onnx")
    make_sam_decoder(official / "sam_vit_b.decoder.onnx")
    model = SamOnnx.from_pretrained(official)  # one *encoder*.onnx and one *decoder*.onnx
    assert model.layout == "sam" and model.encoder_path.name == "sam_vit_b.encoder.onnx"
    make_sam_decoder(official / "other.decoder.onnx")
    with pytest.raises(HubError, match="none of the known file layouts"):
        SamOnnx.from_pretrained(official)
    (tmp_path / "q" / "onnx").mkdir(parents=True)
    for name, data in _hf_files(tmp_path).items():
        (tmp_path / "q" / name.replace(".onnx", "_quantized.onnx")).write_bytes(data)
    assert sam_files(tmp_path / "q", variant="quantized")[0].name == "vision_encoder_quantized.onnx"
    assert not hub.requests
