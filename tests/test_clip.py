"""CLIP's BPE tokenizer (known facts of the real algorithm, a small generated merges file) and the
ClipTextEncoder plumbing on tiny generated ONNX files with the input/output names of real exports."""

from __future__ import annotations

import gzip
import json

import numpy as np
import pytest

from extrinsplat.semantics.bpe import (
    CLIP_MERGE_COUNT,
    END,
    BPEFileError,
    ClipBPE,
    bytes_to_unicode,
    clean_text,
    split_words,
)
from extrinsplat.semantics.encoders import ClipTextEncoder, EncoderError, TextEncoder
from helpers import (
    CLIP_MERGES,
    CLIP_PROJECTION,
    CLIP_TABLE,
    CLIP_WIDTH,
    clip_ids_input,
    clip_pooled_model,
    clip_repo,
    clip_tokenizer_json,
    save_clip_model,
)

onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")
from onnx import TensorProto, helper, numpy_helper  # noqa: E402

# helpers.CLIP_MERGES, a small merges list; with CLIP's vocabulary layout the merge i gets id 512 + i.
TE, TEA, CU, CUP, AB, BC, IT = range(512, 519)
SOT, EOT = 519, 520


def small_bpe() -> ClipBPE:
    return ClipBPE(CLIP_MERGES)


# -------------------------------------------------------------------------------- tokenizer


def test_byte_table_facts():
    table = bytes_to_unicode()
    values = list(table.values())
    assert len(table) == 256 and len(set(values)) == 256
    assert values[0] == "!" and table[ord("a")] == "a" and list(table).index(ord("a")) == 64
    assert table[ord(" ")] == "Ġ" and table[0] == "Ā"  # unprintable bytes start at chr(256)


def test_real_vocabulary_layout():
    # With CLIP's 48,894 merges the vocabulary has 49,408 tokens and the special ids are
    # <|startoftext|> 49406, <|endoftext|> 49407; "a" is 320 and "!" is 256 in real CLIP.
    merges = [(f"x{i}", f"y{i}") for i in range(CLIP_MERGE_COUNT)]
    bpe = ClipBPE(merges)
    assert len(bpe.encoder) == 49408
    assert (bpe.start_id, bpe.end_id) == (49406, 49407)
    assert bpe.encode("a") == [320] and bpe.encode("!") == [256] and bpe.encode("A") == [320]
    ids, eot = bpe.tokenize(["a"])
    assert ids[0, :3].tolist() == [49406, 320, 49407] and eot.tolist() == [2]


def test_clean_and_split():
    assert clean_text("  Hello&amp;World \n\t Two  ") == "hello&world two"
    words = ["it", "'s", "a", "3", "d", "-", "model", "!!", "1", "2", "naïve"]
    assert split_words("it's a 3d-model!! 12 naïve") == words
    assert split_words(f"a{END}b") == ["a", END, "b"]


def test_clean_text_as_openai():
    # ftfy.fix_text first, as OpenAI's basic_clean: quotes uncurled, NFC, width folded, ligatures
    assert clean_text("Don\u2019t") == "don't" and split_words(clean_text("Don\u2019t")) == ["don", "'t"]
    assert clean_text("cafe\u0301") == "caf\u00e9"
    assert clean_text("\uff54\uff45\uff41 \ufb01sh") == "tea fish"
    # spaces are Unicode White_Space (the regex package's \s), not str.isspace
    assert clean_text("a\u3000b\u2028c\u00a0d") == "a b c d"
    assert split_words("a\x1cb") == ["a", "\x1c", "b"]


def test_first_end_token_is_the_pooling_position():
    ids, eot = small_bpe().tokenize([f"tea {END} cup"])
    assert ids[0, :5].tolist() == [SOT, TEA, EOT, CUP, EOT] and eot.tolist() == [2]


def test_small_merges_ids():
    bpe = small_bpe()
    assert bpe.encode("tea cup") == [TEA, CUP]
    assert bpe.encode("Teacup") == [TE, 64, CUP]  # te + a + cup</w>: "te"+"a" has no merge
    assert bpe.encode("it") == [IT]
    assert bpe.encode("abc") == [AB, 256 + 66]  # (a, b) ranks before (b, c</w>): ab + c</w>
    reversed_ranks = ClipBPE([("b", "c</w>"), ("a", "b")])
    assert reversed_ranks.encode("abc") == [64, 512]  # a + bc</w>
    # bytes outside ASCII: é = c3 a9 -> 'Ã' (index 127) and '©</w>' (index 102 + 256)
    assert bpe.encode("é") == [127, 358]
    assert bpe.encode(f"tea {END}") == [TEA, EOT]


def test_tokenize_pads_and_truncates():
    bpe = small_bpe()
    ids, eot = bpe.tokenize(["tea cup", "", "tea " * 100])
    assert ids.shape == (3, 77) and ids.dtype == np.int64
    assert ids[0, :4].tolist() == [SOT, TEA, CUP, EOT] and not ids[0, 4:].any()
    assert ids[1, :2].tolist() == [SOT, EOT] and eot.tolist() == [3, 1, 76]
    assert ids[2, 0] == SOT and ids[2, 76] == EOT and (ids[2, 1:76] == TEA).all()


def test_merges_files(tmp_path):
    text = "#version: 0.2\n" + "\n".join(f"{a} {b}" for a, b in CLIP_MERGES) + "\n"
    (tmp_path / "bpe_simple_vocab_16e6.txt.gz").write_bytes(gzip.compress(text.encode()))
    assert ClipBPE.from_file(tmp_path / "bpe_simple_vocab_16e6.txt.gz").encode("tea cup") == [TEA, CUP]
    # HuggingFace layout: merges.txt with vocab.json beside it (ids from vocab.json)
    hf = tmp_path / "hf"
    hf.mkdir()
    (hf / "merges.txt").write_text(text)
    vocab = {t: i + 1000 for t, i in small_bpe().encoder.items()}
    (hf / "vocab.json").write_text(json.dumps(vocab))
    bpe = ClipBPE.from_file(hf / "merges.txt")
    assert bpe.encode("tea cup") == [TEA + 1000, CUP + 1000] and bpe.end_id == EOT + 1000
    # OpenAI's real file opens with '"bpe_simple_vocab_16e6.txt#version: 0.2': a header all the same
    openai = '"bpe_simple_vocab_16e6.txt#version: 0.2\n' + "\n".join(f"{a} {b}" for a, b in CLIP_MERGES) + "\n"
    (tmp_path / "openai.txt.gz").write_bytes(gzip.compress(openai.encode()))
    bpe = ClipBPE.from_file(tmp_path / "openai.txt.gz")
    assert len(bpe.ranks) == len(CLIP_MERGES) and bpe.encode("tea cup") == [TEA, CUP] and bpe.end_id == EOT
    (tmp_path / "bad.txt").write_text("#version\na b c\n")
    with pytest.raises(BPEFileError, match="bad.txt: line 2"):
        ClipBPE.from_file(tmp_path / "bad.txt")
    with pytest.raises(BPEFileError, match="not found"):
        ClipBPE.from_file(tmp_path / "missing.txt")
    (tmp_path / "bin.txt").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(BPEFileError, match="bin.txt: not a UTF-8"):
        ClipBPE.from_file(tmp_path / "bin.txt")


# -------------------------------------------------------------------------------- ONNX plumbing


def _cumulative_model(tmp_path, ids_name="input_ids", kind=TensorProto.INT64, out_name="last_hidden_state", mask=True):
    """last_hidden_state[b, t] = sum of the token vectors up to t (causal, like a text tower)."""
    nodes = [
        helper.make_node("Cast", [ids_name], ["ids64"], to=TensorProto.INT64),
        helper.make_node("Gather", ["table", "ids64"], ["tokens"]),
        helper.make_node("CumSum", ["tokens", "axis"], [out_name]),
    ]
    inputs = [clip_ids_input(ids_name, kind)]
    if mask:
        inputs.append(helper.make_tensor_value_info("attention_mask", TensorProto.INT64, ["batch", 77]))
    outputs = [helper.make_tensor_value_info(out_name, TensorProto.FLOAT, ["batch", 77, CLIP_WIDTH])]
    inits = [numpy_helper.from_array(CLIP_TABLE, "table"), numpy_helper.from_array(np.array(1, np.int64), "axis")]
    return save_clip_model(tmp_path, "cumulative", nodes, inputs, outputs, inits)


def _unit(x):
    x = np.asarray(x, np.float64)
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


TEXTS = ["tea cup", "Teacup", "abc", ""]


def test_eot_pooling_of_last_hidden_state(tmp_path):
    encoder = ClipTextEncoder(_cumulative_model(tmp_path))  # merges.txt found beside the model
    assert isinstance(encoder, TextEncoder) and encoder.dim == CLIP_WIDTH and encoder.default_threshold == 0.9
    ids, eot = small_bpe().tokenize(TEXTS)
    expected = _unit([CLIP_TABLE[row[: e + 1]].sum(axis=0) for row, e in zip(ids, eot)])
    got = encoder.encode(TEXTS)
    assert got.dtype == np.float32 and got.shape == (4, CLIP_WIDTH)
    np.testing.assert_allclose(got, expected, atol=1e-5)
    np.testing.assert_allclose(
        ClipTextEncoder(tmp_path / "cumulative.onnx", batch_size=3).encode(TEXTS), got, atol=1e-6
    )


def test_pooling_at_the_first_end_token_with_the_mask_to_the_last(tmp_path):
    encoder = ClipTextEncoder(_cumulative_model(tmp_path))
    text = f"tea {END} cup"
    ids, _ = small_bpe().tokenize([text])
    np.testing.assert_allclose(encoder.encode([text]), _unit([CLIP_TABLE[ids[0, :3]].sum(axis=0)]), atol=1e-5)
    pooled = ClipTextEncoder(clip_pooled_model(tmp_path))  # the mask covers the text up to its last token
    np.testing.assert_allclose(
        pooled.encode([text]), _unit([CLIP_TABLE[ids[0, :5]].sum(axis=0) @ CLIP_PROJECTION]), atol=1e-5
    )


def test_default_name_tells_models_apart(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    first = ClipTextEncoder(_cumulative_model(tmp_path / "a"))
    global CLIP_TABLE
    saved, CLIP_TABLE = CLIP_TABLE, CLIP_TABLE[::-1].copy()  # another model saved under the same file name
    try:
        second = ClipTextEncoder(_cumulative_model(tmp_path / "b"))
    finally:
        CLIP_TABLE = saved
    assert first.name.startswith("clip-text:cumulative:") and first.name != second.name
    assert ClipTextEncoder(tmp_path / "a" / "cumulative.onnx").name == first.name
    for bad in (0, -5, 2.5):
        with pytest.raises(ValueError, match="batch_size"):
            ClipTextEncoder(tmp_path / "a" / "cumulative.onnx", batch_size=bad)


def test_openai_style_single_int32_input(tmp_path):
    path = _cumulative_model(tmp_path, ids_name="text", kind=TensorProto.INT32, out_name="x", mask=False)
    encoder = ClipTextEncoder(path, tmp_path / "merges.txt", name="tiny-clip")
    assert encoder.name == "tiny-clip"
    ids, eot = small_bpe().tokenize(TEXTS)
    expected = _unit([CLIP_TABLE[row[: e + 1]].sum(axis=0) for row, e in zip(ids, eot)])
    np.testing.assert_allclose(encoder.encode(TEXTS), expected, atol=1e-5)


@pytest.mark.parametrize("pooled_name", ["text_embeds", "pooler_output"])
def test_pooled_output_preferred(tmp_path, pooled_name):
    encoder = ClipTextEncoder(clip_pooled_model(tmp_path, pooled_name))
    assert encoder.dim == 5
    ids, eot = small_bpe().tokenize(TEXTS)
    mask = np.arange(77)[None, :] <= eot[:, None]
    expected = _unit(np.einsum("btd,bt->bd", CLIP_TABLE[ids], mask) @ CLIP_PROJECTION)
    np.testing.assert_allclose(encoder.encode(TEXTS), expected, atol=1e-5)


def test_files_that_do_not_fit(tmp_path):
    with pytest.raises(EncoderError, match="nothing.onnx: CLIP text ONNX file not found"):  # the model is named first
        ClipTextEncoder(tmp_path / "nothing.onnx")
    (tmp_path / "bare.onnx").write_bytes(b"junk")
    with pytest.raises(EncoderError, match="no CLIP BPE file given"):
        ClipTextEncoder(tmp_path / "bare.onnx")
    (tmp_path / "merges.txt").write_text("#version\nt e\n")
    (tmp_path / "junk.onnx").write_bytes(b"junk")
    with pytest.raises(EncoderError, match="junk.onnx: not a loadable ONNX model"):
        ClipTextEncoder(tmp_path / "junk.onnx")
    # an image-like float input
    nodes = [helper.make_node("Identity", ["pixel_values"], ["image_embeds"])]
    path = save_clip_model(
        tmp_path,
        "image",
        nodes,
        [helper.make_tensor_value_info("pixel_values", TensorProto.FLOAT, ["batch", 512])],
        [helper.make_tensor_value_info("image_embeds", TensorProto.FLOAT, ["batch", 512])],
        [],
    )
    with pytest.raises(EncoderError, match="image.onnx: does not look like a CLIP text encoder"):
        ClipTextEncoder(path)
    # a token input of the wrong length
    nodes = [helper.make_node("Cast", ["input_ids"], ["pooler_output"], to=TensorProto.FLOAT)]
    path = save_clip_model(
        tmp_path,
        "short",
        nodes,
        [clip_ids_input(length=64)],
        [helper.make_tensor_value_info("pooler_output", TensorProto.FLOAT, ["batch", 64])],
        [],
    )
    with pytest.raises(EncoderError, match=r"short.onnx: input input_ids has shape .*expected \(batch, 77\)"):
        ClipTextEncoder(path)
    # no pooled or hidden-state output
    nodes = [helper.make_node("ReduceSum", ["input_ids"], ["total"], keepdims=0)]
    path = save_clip_model(
        tmp_path,
        "scalar",
        nodes,
        [clip_ids_input()],
        [helper.make_tensor_value_info("total", TensorProto.INT64, [])],
        [],
    )
    with pytest.raises(EncoderError, match="scalar.onnx: no usable output"):
        ClipTextEncoder(path)


# -------------------------------------------------------------------------------- tokenizer.json and the Hub

from extrinsplat.build.encoders import encoder_of, make_encoder  # noqa: E402
from extrinsplat.hub import HubError  # noqa: E402
from extrinsplat.semantics.bpe import TokenizerJsonBPE  # noqa: E402
from extrinsplat.semantics.encoders import clip_files  # noqa: E402


def test_tokenizer_json_gives_the_merges_files_ids(tmp_path):
    texts = [*TEXTS, "it's a tea-cup!", "é", f"tea {END} cup", "  Tea\tCUP  ", "tea " * 100]
    tok = TokenizerJsonBPE(clip_tokenizer_json(tmp_path / "tokenizer.json"))
    assert (tok.start_id, tok.end_id) == (SOT, EOT)
    for got, expect in zip(tok.tokenize(texts), small_bpe().tokenize(texts)):
        np.testing.assert_array_equal(got, expect)
    (tmp_path / "other.json").write_text(json.dumps({"version": "1.0", "model": {"type": "nothing"}}))
    with pytest.raises(BPEFileError, match="other.json: not a HuggingFace tokenizer.json"):
        TokenizerJsonBPE(tmp_path / "other.json")


def test_clip_from_pretrained_downloads_caches_pins_and_works_offline(tmp_path, hub, monkeypatch):
    hub.add("Xenova/clip-tiny", clip_repo(tmp_path / "main"))
    hub.add("Xenova/clip-tiny", clip_repo(tmp_path / "v1", projection=CLIP_PROJECTION[:, ::-1].copy()), revision="v1")
    encoder = ClipTextEncoder.from_pretrained("Xenova/clip-tiny")
    assert isinstance(encoder.tokenizer, TokenizerJsonBPE) and str(tmp_path / "hf") in str(encoder.model_path)
    assert encoder.dim == 5 and encoder.name.startswith("clip-text:text_model:")
    reference = ClipTextEncoder(tmp_path / "main" / "text_model.onnx", tmp_path / "main" / "merges.txt")
    np.testing.assert_allclose(encoder.encode(TEXTS), reference.encode(TEXTS), atol=1e-6)
    pinned = ClipTextEncoder.from_pretrained("Xenova/clip-tiny", revision="v1")
    assert pinned.name != encoder.name  # another model, another name
    assert not np.allclose(pinned.encode(["tea cup"]), encoder.encode(["tea cup"]))
    hub.stop()  # nothing listens now: offline, the cache serves both revisions
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    assert ClipTextEncoder.from_pretrained("Xenova/clip-tiny").name == encoder.name
    assert clip_files("Xenova/clip-tiny", revision="v1") == (pinned.model_path, pinned.merges_path)
    with pytest.raises(HubError, match="offline.*not in the cache.*pass that folder"):
        ClipTextEncoder.from_pretrained("Xenova/clip-vit-base-patch32")


def test_clip_from_pretrained_missing_files(tmp_path, hub):
    files = clip_repo(tmp_path)
    hub.add("org/no-tokenizer", {"onnx/text_model.onnx": files["onnx/text_model.onnx"]})
    with pytest.raises(HubError, match="none of the known file layouts.*no file tokenizer.json.*pass that folder"):
        ClipTextEncoder.from_pretrained("org/no-tokenizer")
    with pytest.raises(HubError, match="no such repository"):
        ClipTextEncoder.from_pretrained("org/nothing")


def test_clip_folder_in_the_transformers_js_layout(tmp_path, hub):
    repo = tmp_path / "repo"
    (repo / "onnx").mkdir(parents=True)
    for name, data in clip_repo(tmp_path / "src").items():
        (repo / name).write_bytes(data)
    encoder = ClipTextEncoder.from_pretrained(repo)
    beside = ClipTextEncoder(repo / "onnx" / "text_model.onnx")  # tokenizer.json one folder up
    assert beside.merges_path == repo / "tokenizer.json" and beside.name == encoder.name
    np.testing.assert_allclose(beside.encode(TEXTS), encoder.encode(TEXTS))
    with pytest.raises(EncoderError, match="holds its vocabulary"):
        ClipTextEncoder(repo / "onnx" / "text_model.onnx", repo / "tokenizer.json", vocab_path=repo / "v.json")
    assert not hub.requests


def test_a_clip_encoder_object_is_made_again_from_its_description(tmp_path, hub):
    hub.add("Xenova/clip-tiny", clip_repo(tmp_path))
    encoder = ClipTextEncoder.from_pretrained("Xenova/clip-tiny")
    same, spec = encoder_of(encoder)
    assert same is encoder and spec["kind"] == "clip" and spec["name"] == encoder.name
    again = make_encoder(json.loads(json.dumps(spec)))  # as encoder.json holds it
    assert again.name == encoder.name  # the cache's blob file is named by its hash, the name is kept
    np.testing.assert_allclose(again.encode(TEXTS), encoder.encode(TEXTS))
