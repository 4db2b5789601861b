"""The extrinsic index: exact group coding, the file (round trip, corrupt, future version, wrong
scene) and query semantics, with a small word-hashing encoder and hand-made object groups."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest
import scipy.sparse as sp

from extrinsplat.grouping import ObjectGroups
from extrinsplat.index import (
    EncoderMismatchError,
    IndexFileError,
    SceneMismatchError,
    build_index,
    load_index,
    object_scores,
    query,
)
from extrinsplat.index.codec import (
    BITMAP,
    COMPLEMENT,
    ELIAS_FANO,
    EMPTY,
    RANGE,
    VARINT,
    coded_sizes,
    decode_group,
    decode_ids,
    encode_groups,
    encode_ids,
    information_bound_bits,
)
from helpers import WordEncoder

N = 5000
RNG = np.random.default_rng(7)


def make_groups(rows: list[np.ndarray], levels: list[int], n: int = N, n_views: int = 4, seed: int = 0) -> ObjectGroups:
    indptr = np.concatenate([[0], np.cumsum([len(r) for r in rows])])
    indices = np.concatenate(rows) if rows else np.zeros(0, np.int64)
    members = sp.csr_matrix((np.ones(len(indices), bool), indices, indptr), shape=(len(rows), n))
    areas = sp.csr_matrix(np.random.default_rng(seed).integers(0, 50, size=(len(rows), n_views)).astype(np.int64))
    labels = np.zeros(len(rows), np.int32)
    for lv in set(levels):  # labels 1, 2, ... per level
        at = [i for i, x in enumerate(levels) if x == lv]
        labels[at] = np.arange(1, len(at) + 1)
    return ObjectGroups(
        members, np.array(levels, np.int32), labels, areas, tuple(f"view{v}" for v in range(n_views)), n
    )


def scene_groups():
    """Two wholes (L0) with parts inside them (L1), an empty and a scattered group (the same every call)."""
    rng = np.random.default_rng(3)
    table = np.sort(rng.choice(N, 900, replace=False))
    mug = np.arange(2000, 3200, 2)
    rows = [
        table,  # L0_1
        mug,  # L0_2
        np.sort(rng.choice(N, 40, replace=False)),  # L0_3 scattered
        table[::3],  # L1_1 part of the table
        mug[100:200],  # L1_2 handle, part of the mug
        np.zeros(0, np.int64),  # L1_3 empty
    ]
    return make_groups(rows, [0, 0, 0, 1, 1, 1])


HYPOTHESES = {
    "L0_1": ["wooden table", "desk", "table", "furniture", "tabletop"],
    "L0_2": ["mug", "red cup", "cup", "coffee mug", "drinkware"],
    "L0_3": ["plant", "leaves", "houseplant", "pot", "greenery"],
    "L1_1": ["table leg", "leg", "wooden leg", "support", "post"],
    "L1_2": ["handle", "mug handle", "cup handle", "grip", "loop"],
    "L1_3": ["shadow"],
}


@pytest.fixture
def index():
    return build_index(scene_groups(), HYPOTHESES, WordEncoder())


# -------------------------------------------------------------------------------- group coding

SETS = {
    "empty": np.zeros(0, np.int64),
    "single": np.array([4321]),
    "full": np.arange(N),
    "run": np.arange(100, 900),
    "sparse": np.sort(RNG.choice(N, 30, replace=False)),
    "dense": np.sort(RNG.choice(N, 4000, replace=False)),
    "half": np.sort(RNG.choice(N, 2500, replace=False)),
    "clustered": np.unique(np.concatenate([np.arange(10, 60), np.arange(3000, 3010), [4999]])),
    "big_gaps": np.array([0, 2**20, 2**40, 2**62]),
}


@pytest.mark.parametrize("name", SETS)
def test_every_codec_decodes_exactly(name):
    ids = SETS[name].astype(np.int64)
    sizes = coded_sizes(ids)
    for codec in sizes:
        if codec in (BITMAP, COMPLEMENT) and name == "big_gaps":
            continue  # 2^62 bits
        c, lo, u, payload = encode_ids(ids, codec)
        assert c == codec and len(payload) == sizes[codec]
        np.testing.assert_array_equal(decode_ids(c, lo, u, len(ids), payload), ids)
    chosen = encode_ids(ids)
    assert len(chosen[3]) == min(sizes.values())
    assert set(sizes) == (
        {EMPTY}
        if name == "empty"
        else {RANGE}
        if name in ("single", "full", "run")
        else {BITMAP, ELIAS_FANO, VARINT, COMPLEMENT}
    )


def test_codec_cannot_be_forced_where_it_does_not_fit():
    with pytest.raises(ValueError, match="cannot hold"):
        encode_ids(np.array([1, 5]), RANGE)


def test_decode_refuses_payloads_that_do_not_fit():
    ids = SETS["sparse"]
    for codec in (BITMAP, ELIAS_FANO, VARINT, COMPLEMENT):
        c, lo, u, payload = encode_ids(ids, codec)
        with pytest.raises(ValueError):
            decode_ids(c, lo, u, len(ids), payload[:-1])
        with pytest.raises(ValueError):
            decode_ids(c, lo, u, len(ids) + 1, payload)


@pytest.mark.parametrize("k", [1, 7, 60, 400, 1200, 2500, 3900, 4999, 5000])
def test_random_order_cost_within_bound(k):
    ids = np.sort(RNG.choice(N, k, replace=False))
    bits = 8 * len(encode_ids(ids)[3])
    assert bits <= 1.25 * information_bound_bits([k], N) + 8  # + the last byte's rounding


def test_groups_round_trip_with_parts_coded_inside_wholes():
    groups = scene_groups()
    table = encode_groups(groups.members)
    # the table leg and the handle are coded inside the table and the mug; the empty group has no parent
    assert table.parents.tolist()[3:5] == [0, 1] and table.parents[5] == -1
    cache: dict = {}
    for o in range(len(groups)):
        np.testing.assert_array_equal(decode_group(table, o, cache), groups.gaussians(o))
    plain = encode_groups(groups.members, relative=False)
    assert (plain.parents == -1).all() and len(table.payload) < len(plain.payload)


def test_nested_chain_and_equal_groups():
    whole = np.sort(RNG.choice(N, 3000, replace=False))
    part = whole[::2]
    sub = part[::5]
    groups = make_groups([sub, whole, part, part.copy(), np.arange(N)], [2, 0, 1, 1, 0])
    table = encode_groups(groups.members)
    p = table.parents.tolist()
    assert p[0] in (2, 3) and p[3] == 2 and p[2] in (1, 4)  # equal groups: the later one inside the earlier
    cache: dict = {}
    for o in range(len(groups)):
        np.testing.assert_array_equal(decode_group(table, o, cache), groups.gaussians(o))


def test_stored_zeros_and_repeats_are_no_extra_members():
    # row 0 stores an explicit False at 7 and column 4 twice; row 1 is unsorted
    members = sp.csr_matrix(
        (np.array([True, False, True, True, True, True, True]), np.array([9, 7, 4, 4, 9, 2, 5]), np.array([0, 4, 7])),
        shape=(2, 12),
    )
    before = members.indices.copy()
    table = encode_groups(members)
    assert decode_group(table, 0).tolist() == [4, 9] and decode_group(table, 1).tolist() == [2, 5, 9]
    np.testing.assert_array_equal(members.indices, before)  # the caller's matrix as it was


# -------------------------------------------------------------------------------- file


def _same(a, b):
    assert a.object_ids == b.object_ids and a.nouns == b.nouns and a.key_views == b.key_views
    np.testing.assert_array_equal(a.levels, b.levels)
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.embeddings, b.embeddings)
    assert a.glosses == b.glosses
    np.testing.assert_array_equal(a.gloss_embeddings, b.gloss_embeddings)
    np.testing.assert_array_equal(a.gloss_offsets, b.gloss_offsets)
    assert (a.encoder_name, a.dim, a.n_gaussians, a.means_sha256) == (
        b.encoder_name,
        b.dim,
        b.n_gaussians,
        b.means_sha256,
    )
    for o in range(len(a)):
        np.testing.assert_array_equal(a.gaussians(o), b.gaussians(o))


def test_build_holds_what_was_given(index):
    groups = scene_groups()
    assert index.object_ids == groups.object_ids and len(index) == 6
    assert index.nouns[1] == tuple(HYPOTHESES["L0_2"]) and index.embeddings.dtype == np.float16
    assert index.embeddings.shape == (sum(len(v) for v in HYPOTHESES.values()), 32)
    assert index.key_views[0] == tuple(groups.view_names[v] for v in groups.key_views(0, 3))
    for o in range(len(groups)):
        np.testing.assert_array_equal(index.gaussians(o), groups.gaussians(o))
    assert (index.members() != groups.members).nnz == 0
    np.testing.assert_array_equal(index.gaussians("L1_2"), groups.gaussians(4))


def test_round_trip(tmp_path, index):
    path = index.save(tmp_path / "scene.xsi")
    loaded = load_index(path)
    _same(index, loaded)
    with pytest.raises(FileExistsError):
        index.save(path)
    index.save(path, overwrite=True)
    assert [p.name for p in tmp_path.iterdir()] == ["scene.xsi"]  # no temporary left
    texts = ["red cup", "table", "mug handle"]
    for a, b in zip(query(index, texts, WordEncoder()), query(loaded, texts, WordEncoder())):
        assert a.object_ids == b.object_ids
        np.testing.assert_array_equal(a.gaussians, b.gaussians)


def test_no_pickle_in_the_file(tmp_path, index):
    path = index.save(tmp_path / "scene.xsi")
    with np.load(path, allow_pickle=False) as npz:
        assert all(npz[name].dtype != object for name in npz.files)


def _rewrite(path, change):
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    change(arrays)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    path.write_bytes(buffer.getvalue())


def test_corrupt_files_refused(tmp_path, index):
    path = index.save(tmp_path / "scene.xsi")
    good = path.read_bytes()
    cut = tmp_path / "cut.xsi"
    cut.write_bytes(good[: len(good) // 2])
    with pytest.raises(IndexFileError, match="cut.xsi"):
        load_index(cut)
    flipped = bytearray(good)
    with zipfile.ZipFile(path) as z:
        info = z.getinfo("group_payload.npy")
    flipped[info.header_offset + 30 + len(info.filename) + 140] ^= 0xFF  # inside the array data
    bad = tmp_path / "flipped.xsi"
    bad.write_bytes(bytes(flipped))
    with pytest.raises(IndexFileError, match="flipped.xsi: corrupt index file"):
        load_index(bad)
    junk = tmp_path / "junk.xsi"
    junk.write_bytes(b"\x00" * 100)
    with pytest.raises(IndexFileError, match="junk.xsi: not an index file"):
        load_index(junk)
    np.save(tmp_path / "array.npy", np.zeros(3))
    with pytest.raises(IndexFileError, match="array.npy: not an index file"):
        load_index(tmp_path / "array.npy")
    with pytest.raises(IndexFileError, match="missing.xsi: index file not found"):
        load_index(tmp_path / "missing.xsi")


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda a: a.update(format=np.array("something else")), "not an extrinsplat-index file"),
        (lambda a: a.pop("embeddings"), "corrupt index file"),
        (lambda a: a.update(group_counts=a["group_counts"] + 1), "ids in a range of"),
        (lambda a: a.update(group_payload=np.zeros_like(a["group_payload"])), "does not decode"),
        (
            lambda a: a.update(group_lows=a["group_lows"].astype(np.int64) + 10**6),
            r"holds (Gaussian ids|positions) \[\d+, \d+\) outside \[0, \d+\)",
        ),
        (lambda a: a.update(group_offsets=a["group_offsets"][:-1]), "offsets do not fit"),
        (lambda a: a.update(embeddings=a["embeddings"][:-1]), "embeddings have shape"),
        (lambda a: a.update(noun_offsets=a["noun_offsets"][::-1].copy()), "nouns offsets"),
        (lambda a: a.update(group_parents_plus_one=np.full_like(a["group_parents_plus_one"], 6)), "invalid parent"),
        (lambda a: a.pop("gloss_embeddings"), r"holds \['glosses', 'gloss_offsets'\] but not all"),
        (lambda a: a.update(gloss_embeddings=a["gloss_embeddings"][:-1]), "gloss embeddings have shape"),
        (lambda a: a.update(gloss_offsets=a["gloss_offsets"][::-1].copy()), "gloss offsets"),
        (lambda a: a.update(glosses=np.arange(len(a["glosses"]))), "glosses are stored as int64"),
        (lambda a: a.update(gloss_embeddings=np.full_like(a["gloss_embeddings"], np.inf)), "gloss embeddings hold"),
    ],
)
def test_inconsistent_files_refused(tmp_path, index, change, message):
    path = index.save(tmp_path / "scene.xsi")
    _rewrite(path, change)
    with pytest.raises(IndexFileError, match=f"scene.xsi: .*{message}"):
        load_index(path)


def _set_group(a, o, codec, count, universe, lo=0):
    """Object o's group fields in the file arrays a, as a damaged file might declare them."""
    for name, value in (("codecs", codec), ("counts", count), ("universes", universe), ("lows", lo)):
        column = a[f"group_{name}"].astype(np.int64)
        column[o] = value
        a[f"group_{name}"] = column


@pytest.mark.parametrize(
    "change, message",
    [
        # would allocate 8 TB of ids before any check, if decoded first
        (
            lambda a: _set_group(a, 5, RANGE, 10**12, 10**12),
            r"group 5 holds Gaussian ids \[0, 1000000000000\) outside \[0, 5000\)",
        ),
        (lambda a: _set_group(a, 5, COMPLEMENT, 10, 10**12), "outside"),
        (lambda a: _set_group(a, 5, ELIAS_FANO, 0, 5), "declares 0 ids in a range of 5"),
        (lambda a: _set_group(a, 5, COMPLEMENT, 5, 5), "declares 5 ids in a range of 5"),
        (
            lambda a: a.update(
                meta=np.frombuffer(
                    json.dumps({**json.loads(a["meta"].tobytes()), "n_gaussians": 10**12}).encode(), np.uint8
                )
            ),
            "n_gaussians",
        ),
        (lambda a: a.update(meta=np.frombuffer(b"[" * 100000 + b"]" * 100000, np.uint8)), "corrupt index file"),
        (lambda a: a.update(embeddings=np.full_like(a["embeddings"], np.nan)), "NaN"),
        (lambda a: a.update(object_ids=np.array(["L0_1"] * len(a["object_ids"]))), "appears twice"),
        (lambda a: a.update(levels=a["levels"].astype(np.float64) + 0.5), "levels are stored as float64"),
        (lambda a: a.update(nouns=np.arange(len(a["nouns"]))), "nouns are stored as int64"),
    ],
)
def test_damaged_fields_refused_before_decoding(tmp_path, index, change, message):
    path = index.save(tmp_path / "scene.xsi")
    _rewrite(path, change)
    with pytest.raises(IndexFileError, match=f"scene.xsi: .*{message}"):
        load_index(path)


def test_member_declaring_more_than_the_file_holds(tmp_path, index):
    """An .npy header inside the archive that declares 10^12 values is refused before numpy
    allocates them."""
    path = index.save(tmp_path / "scene.xsi")
    buffer = io.BytesIO()
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(buffer, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == "group_payload.npy":
                header = io.BytesIO()
                np.lib.format.write_array_header_1_0(
                    header, {"descr": "|u1", "fortran_order": False, "shape": (10**12,)}
                )
                data = header.getvalue() + b"\0" * 16
            dst.writestr(info.filename, data)
    path.write_bytes(buffer.getvalue())
    with pytest.raises(
        IndexFileError,
        match=r"scene.xsi: corrupt index file \(member 'group_payload': declares shape \(1000000000000,\)",
    ):
        load_index(path)


def _bits_payload(bits) -> bytes:
    return np.packbits(np.array(bits, np.uint8), bitorder="little").tobytes()


def test_decoded_ids_must_increase():
    """Elias-Fano bits can spell repeated or decreasing ids with the right count and ends; such
    payloads are refused, every other one decodes to strictly increasing ids."""
    # k = 4 ids in a range of 8: 1 low bit each, then the high parts 0, 3, 3, 3 as unary bits
    repeated = _bits_payload([0, 1, 0, 1] + [1, 0, 0, 0, 1, 1, 1, 0])  # the ids 0, 7, 6, 7
    with pytest.raises(ValueError, match="not increasing"):
        decode_ids(ELIAS_FANO, 0, 8, 4, repeated)
    for byte in range(256):  # k = 3 in a range of 4 (no low bits): every one-byte payload
        try:
            ids = decode_ids(ELIAS_FANO, 0, 4, 3, bytes([byte]))
        except ValueError:
            continue
        assert (np.diff(ids) > 0).all() and ids[0] == 0 and ids[-1] == 3


def test_future_version_refused(tmp_path, index):
    path = index.save(tmp_path / "scene.xsi")
    _rewrite(path, lambda a: a.update(version=np.array(2)))
    with pytest.raises(IndexFileError, match="scene.xsi: written with index format version 2.*upgrade"):
        load_index(path)


def test_wrong_scene(index):
    means = RNG.normal(size=(N, 3)).astype(np.float32)
    idx = build_index(scene_groups(), HYPOTHESES, WordEncoder(), gaussians=means)
    idx.check_scene(means)
    other = means.copy()
    other[17, 1] += 1e-3
    with pytest.raises(SceneMismatchError, match="means differ"):
        idx.check_scene(other)
    with pytest.raises(SceneMismatchError, match="5,000 Gaussians.*4,999"):
        idx.check_scene(means[:-1])
    index.check_scene(other)  # built without the scene: only the count is known
    with pytest.raises(SceneMismatchError):
        index.check_scene(means[:10])
    with pytest.raises(SceneMismatchError, match="groups are over 5,000"):
        build_index(scene_groups(), HYPOTHESES, WordEncoder(), gaussians=means[:10])


def test_build_errors():
    groups = scene_groups()
    with pytest.raises(KeyError, match="not in the groups"):
        build_index(groups, {**HYPOTHESES, "L9_9": ["x"]}, WordEncoder())
    partial = {k: v for k, v in HYPOTHESES.items() if k != "L0_3"}
    with pytest.raises(ValueError, match="1 objects have no nouns.*L0_3"):
        build_index(groups, partial, WordEncoder())
    idx = build_index(groups, partial, WordEncoder(), allow_missing=True)
    assert idx.nouns[2] == () and "L0_3" not in query(idx, "plant", WordEncoder(), top_k=6).object_ids
    with pytest.raises(TypeError, match="list of nouns"):
        build_index(groups, {**HYPOTHESES, "L0_1": "table"}, WordEncoder())
    with pytest.raises(TypeError, match="mapping"):
        build_index(groups, [("L0_1", ["table"])], WordEncoder())


# -------------------------------------------------------------------------------- query


def _expected(index, vector, eta):
    """Brute force: per object the best cosine over its nouns; match if > eta."""
    e = index.embeddings.astype(np.float32)
    best = {}
    for o in range(len(index)):
        rows = range(index.noun_offsets[o], index.noun_offsets[o + 1])
        if len(rows):
            best[o] = max(float(vector @ e[r]) for r in rows)
    return {o: s for o, s in best.items() if s > eta}, best


@pytest.mark.parametrize("text", ["red cup", "cup handle", "wooden table", "leaves", "nothing like it"])
def test_query_matches_best_noun_rule(index, text):
    enc = WordEncoder()
    sel = query(index, text, enc, rule="paper")
    matched, _ = _expected(index, enc.encode([text])[0], enc.default_threshold)
    assert set(sel.objects.tolist()) == set(matched)
    np.testing.assert_allclose(sel.scores, [matched[o] for o in sel.objects], atol=1e-5)
    assert np.all(np.diff(sel.scores) <= 0)
    union = np.unique(np.concatenate([index.gaussians(o) for o in sel.objects] + [np.zeros(0, np.int64)]))
    np.testing.assert_array_equal(sel.gaussians, union)
    assert sel.object_ids == tuple(index.object_ids[o] for o in sel.objects)


def test_query_examples(index):
    enc = WordEncoder()
    sel = query(index, "red cup", enc)
    assert sel.object_ids[0] == "L0_2" and sel.nouns[0] == "red cup" and sel.scores[0] == pytest.approx(1.0, abs=1e-3)
    both = query(index, "mug handle", enc)
    assert set(both.object_ids) >= {"L1_2"}
    assert len(query(index, "zebra", enc)) == 0
    for nonsense in (1.01, -5.0, float("nan")):  # not a cosine: refused, not an empty or full answer
        with pytest.raises(ValueError, match="threshold must be a cosine"):
            query(index, "cup", enc, threshold=nonsense)
    assert len(query(index, "cup", enc, threshold=-1.0)) == 6


def test_top_k_and_best_if_none(index):
    enc = WordEncoder()
    _, best = _expected(index, enc.encode(["zebra"])[0], 0)
    ranked = sorted(best, key=lambda o: -best[o])
    top = query(index, "zebra", enc, top_k=2)  # ranking mode: no threshold
    assert top.objects.tolist() == ranked[:2]
    assert len(query(index, "zebra", enc, top_k=2, threshold=0.6)) == 0  # both: top-k of those passing
    assert len(query(index, "zebra", enc, top_k=10)) == 6
    one = query(index, "zebra", enc, best_if_none=True)
    assert one.objects.tolist() == ranked[:1]
    np.testing.assert_array_equal(one.gaussians, index.gaussians(ranked[0]))
    assert len(query(index, "red cup", enc, best_if_none=True)) == len(query(index, "red cup", enc))
    with pytest.raises(ValueError, match="top_k"):
        query(index, "cup", enc, top_k=0)


def test_many_queries_equal_single_queries(index):
    enc = WordEncoder()
    texts = ["red cup", "table leg", "plant", "zebra", "handle"]
    many = query(index, texts, enc, best_if_none=True)
    assert isinstance(many, list) and len(many) == len(texts)
    for text, sel in zip(texts, many):
        one = query(index, text, enc, best_if_none=True)
        assert one.text == sel.text == text and one.object_ids == sel.object_ids
        np.testing.assert_allclose(one.scores, sel.scores, atol=1e-6)  # gemm vs gemv rounding
        np.testing.assert_array_equal(one.gaussians, sel.gaussians)
    scores, _ = object_scores(index, enc.encode(texts))
    assert scores.shape == (5, 6)
    assert query(index, [], enc) == []


def test_encoder_mismatch(index):
    class Other(WordEncoder):
        name = "other"

    with pytest.raises(EncoderMismatchError, match="test-words.*other"):
        query(index, "cup", Other())


class _NounsByGreen:
    """A VLM stand-in: answers five nouns about the images it is shown, and keeps them."""

    def __init__(self, fail_on=()):
        self.shown, self.fail_on = [], set(fail_on)

    def describe(self, images, prompt):
        from extrinsplat.semantics.vlm import VLMError

        self.shown.append(images)
        if len(self.shown) in self.fail_on:
            raise VLMError("server unavailable (503)", status=503)
        return f"mug, cup, thing{len(self.shown)}, object, item"


def test_build_index_asks_a_vlm_about_outlined_key_views(tmp_path):
    from extrinsplat import group_objects, render
    from extrinsplat.io.files import to_uint8
    from extrinsplat.testing import synthetic

    s = synthetic.make_scene(n_objects=2, gaussians_per_object=200, n_views=4, width=48, height=36, seed=1)
    photos = [to_uint8(render(s.gaussians, c).rgb) for c in s.cameras]
    masks = [synthetic.render_label_images(s, c) for c in s.cameras]
    groups = group_objects(s.gaussians, s.cameras, masks)
    vlm = _NounsByGreen()
    idx = build_index(groups, vlm, WordEncoder(), images=photos, masks=masks, n_key_views=2)
    assert len(vlm.shown) == len(groups) and all(1 <= len(images) <= 2 for images in vlm.shown)
    assert all(len(ns) == 5 and ns[:2] == ("mug", "cup") for ns in idx.nouns)
    # the same views as the index records, asked once each: the cache answers a rerun
    again = _NounsByGreen()
    build_index(groups, vlm, WordEncoder(), images=photos, masks=masks, vlm_cache=tmp_path / "cache")
    build_index(groups, again, WordEncoder(), images=photos, masks=masks, vlm_cache=tmp_path / "cache")
    assert again.shown == []
    with pytest.raises(ValueError, match=r"the VLM gave no nouns for 1 of .* allow_missing=True"):
        build_index(groups, _NounsByGreen(fail_on={1}), WordEncoder(), images=photos, masks=masks)
    partial = build_index(
        groups, _NounsByGreen(fail_on={1}), WordEncoder(), images=photos, masks=masks, allow_missing=True
    )
    assert sum(1 for ns in partial.nouns if not ns) == 1
    with pytest.raises(TypeError, match="needs images= and masks="):
        build_index(groups, vlm, WordEncoder())
    with pytest.raises(TypeError, match="a mapping .* or a VLM"):
        build_index(groups, ["mug"], WordEncoder())
