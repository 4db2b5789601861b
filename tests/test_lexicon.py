"""The nouns' dictionary definitions (extrinsplat.semantics.lexicon): the shipped table's lookups,
the sense that fits an object's other nouns, their place in the index (built, extended, saved,
read back from files without them) and in the relative rule's use queries."""

from __future__ import annotations

import io

import numpy as np
import pytest
import scipy.sparse as sp

import helpers
from extrinsplat.grouping import ObjectGroups
from extrinsplat.index import add_object, build_index, load_index, query, rules
from extrinsplat.index.search import gloss_scores
from extrinsplat.semantics import lexicon
from extrinsplat.semantics.lexicon import choose_glosses, noun_senses, same_kind


class WordEncoder(helpers.WordEncoder):
    """The shared word encoder, wider and with the MiniLM-like threshold."""

    dim = 64
    default_threshold = 0.8


def groups_of(n_objects: int, per_object: int = 2) -> ObjectGroups:
    n = n_objects * per_object
    members = sp.csr_matrix((np.ones(n, bool), np.arange(n), np.arange(0, n + 1, per_object)), shape=(n_objects, n))
    areas = sp.csr_matrix(np.ones((n_objects, 1), np.int64))
    labels = np.arange(1, n_objects + 1, dtype=np.int32)
    return ObjectGroups(members, np.zeros(n_objects, np.int32), labels, areas, ("v0",), n)


def named_index(nouns: dict, encoder, **kwargs):
    """An index of {name: nouns}, one object each, and {object id: name}."""
    ids = [f"L0_{i + 1}" for i in range(len(nouns))]
    return build_index(groups_of(len(ids)), dict(zip(ids, nouns.values())), encoder, **kwargs), dict(zip(ids, nouns))


@pytest.mark.parametrize(
    "noun, starts",
    [
        ("stapler", "stapler: a machine that inserts staples into sheets of paper"),
        ("Stapler", "stapler: a machine that inserts staples"),  # case
        ("cushions", "cushion: "),  # WordNet's plural rules
        ("knives", "knife: edge tool used as a cutting instrument"),  # -ves
        ("plush doll", "doll: a small replica of a person"),  # the head of a compound
        ("tv", "television receiver: "),  # a synonym's synset, named by its first lemma
        ("sleeping bag", "sleeping bag: large padded bag"),  # a compound WordNet holds
    ],
)
def test_noun_senses_lookups(noun, starts):
    senses = noun_senses(noun)
    assert any(s.startswith(starts) for s in senses), senses
    assert all('"' not in s for s in senses)  # definitions are cut before their usage examples


def test_noun_senses_physical_only_and_bounded():
    assert noun_senses("snow miku") == [] and noun_senses("") == []
    assert noun_senses("happiness") == []  # an abstraction: not a thing in a scene
    # "bed" has seven physical senses; the most frequent (the furniture) comes first
    assert len(noun_senses("bed")) == 6 and noun_senses("bed")[0].startswith("bed: a piece of furniture")
    assert len(noun_senses("bed", max_senses=2)) == 2


def test_choose_glosses_takes_the_sense_of_the_other_nouns():
    enc = WordEncoder()
    # "mouse": the rodent comes first in WordNet, the computer device fits "computer" and "cursor"
    device = ["mouse", "computer device", "cursor control", "electronic device", "computer screen"]
    animal = ["mouse", "rodent", "small rodents", "pointed snouts", "tails"]
    nouns = [device, animal, ["snow miku"], ["doll", "plush doll"]]
    texts, vectors, offsets = choose_glosses(nouns, [enc.encode(n) for n in nouns], enc)
    assert texts[0][0].startswith("mouse: a hand-operated electronic device")
    assert texts[1][0].startswith("mouse: any of numerous small rodents")
    assert texts[2] == ()  # nothing WordNet holds
    assert len(texts[3]) == 1  # "doll" and "plush doll" give one sense, once
    assert offsets.tolist() == [0, len(texts[0])] + [len(texts[0]) + len(texts[1])] * 2 + [len(vectors)]
    flat = [t for per in texts for t in per]
    np.testing.assert_allclose(vectors, enc.encode(flat), atol=1e-6)


def test_choose_glosses_checks_the_encoder():
    class Broken(WordEncoder):
        def encode(self, texts):
            return np.zeros((len(texts), 3), np.float32)

    with pytest.raises(ValueError, match="returned shape"):
        choose_glosses([["stapler"]], [np.zeros((1, 64), np.float32)], Broken())


def test_index_keeps_glosses_and_reads_files_without_them(tmp_path):
    enc = WordEncoder()
    hyp = {"L0_1": ["stapler", "office supply"], "L0_2": ["snow miku"], "L0_3": ["bed", "mattress"]}
    index = build_index(groups_of(3), hyp, enc)
    assert index.glosses[0][0].startswith("stapler: ") and index.glosses[1] == ()
    assert index.gloss_embeddings.dtype == np.float16 and index.gloss_offsets[-1] == len(index.gloss_embeddings)
    bare = build_index(groups_of(3), hyp, enc, glosses=False)
    assert bare.glosses == ((), (), ()) and bare.gloss_embeddings.shape == (0, enc.dim)
    assert np.isinf(gloss_scores(bare, enc.encode(["a text"]))).all()
    loaded = load_index(index.save(tmp_path / "a.xsi"))
    assert loaded.glosses == index.glosses
    np.testing.assert_array_equal(loaded.gloss_embeddings, index.gloss_embeddings)
    # a file written before the glosses existed: the same index, without them
    with np.load(tmp_path / "a.xsi", allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files if not k.startswith("gloss")}
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    (tmp_path / "old.xsi").write_bytes(buffer.getvalue())
    old = load_index(tmp_path / "old.xsi")
    assert old.glosses == ((), (), ()) and old.nouns == index.nouns
    # extending keeps the old objects' glosses (none for the old file) and adds the new one's
    grown, oid = add_object(index, [0, 1], ["knife", "kitchen knife"], enc, n_gaussians=6)
    assert grown.glosses[:3] == index.glosses and grown.glosses[3][0].startswith("knife: ")
    np.testing.assert_array_equal(grown.gloss_embeddings[: len(index.gloss_embeddings)], index.gloss_embeddings)
    grown_old, _ = add_object(old, [0], ["knife"], enc, n_gaussians=6)
    assert grown_old.glosses[:3] == ((), (), ()) and grown_old.gloss_offsets.tolist() == [0, 0, 0, 0, 1]


def test_gloss_scores_best_definition_per_object():
    enc = WordEncoder()
    index = build_index(groups_of(2), {"L0_1": ["stapler"], "L0_2": ["snow miku"]}, enc)
    q = enc.encode(["inserts staples into sheets of paper"])
    scores = gloss_scores(index, q)
    expected = float(q[0] @ index.gloss_embeddings[0].astype(np.float32))
    assert scores.shape == (1, 2) and scores[0, 0] == pytest.approx(expected, abs=1e-6)
    assert scores[0, 1] == -np.inf


def test_glosses_weigh_in_use_queries_only():
    c = rules.RelativeRule(0.8, 0.3, 0.05, 0.0, use_floor=0.2, use_margin=0.05, use_canonical_margin=0.0)
    glossed = rules.RelativeRule(**{**c.__dict__, "gloss_weight": 0.5})
    scores = np.array([0.40, 0.42, 0.10], np.float32)  # the nouns alone: a tie, no answer
    gloss = np.array([0.80, 0.30, -np.inf], np.float32)  # the first object's definition fits the use
    assert not rules.decide("relative", scores, 0.0, 0.8, c, kind="use", gloss=gloss)[0].any()
    m, margins = rules.decide("relative", scores, 0.0, 0.8, glossed, kind="use", gloss=gloss)
    assert m.tolist() == [True, False, False]
    # standing: score + 0.5 x (gloss - score) where the definition fits better, else the score
    # (the second object's definition fits worse and does not lower it)
    assert margins[0] == pytest.approx(min(0.6 - 0.2, 0.6 - 0.42 - 0.05, 0.6 - 0.0), abs=1e-6)
    assert margins[1] == pytest.approx(0.42 - 0.8, abs=1e-6)
    # a phrase, a bare noun and the paper's rule never read them
    for kind in ("phrase", "noun"):
        assert not rules.decide("relative", scores, 0.0, 0.8, glossed, kind=kind, gloss=gloss)[0].any()
    assert not rules.decide("paper", scores, 0.0, 0.8, None, gloss=gloss)[0].any()


def test_use_query_found_through_a_definition_with_minilm(minilm):
    """'something to fasten sheets of paper together' names no noun of the stapler; its definition does."""
    nouns = {
        "stapler": ["stapler", "office supply", "desk accessory", "tool", "metal object"],
        "pen_cup": ["pen holder", "pencil cup", "desk organizer", "container", "cup"],
        "lamp": ["desk lamp", "lamp", "light", "lighting", "fixture"],
        "keyboard": ["keyboard", "computer keyboard", "keys", "peripheral", "input device"],
    }
    glossed, names = named_index(nouns, minilm)
    bare, _ = named_index(nouns, minilm, glosses=False)
    text = "something to fasten sheets of paper together"
    assert [names[i] for i in query(glossed, text, minilm).object_ids] == ["stapler"]
    assert len(query(bare, text, minilm)) == 0  # the nouns alone do not single it out
    assert (
        query(glossed, "paper", minilm, rule="paper").object_ids
        == query(bare, "paper", minilm, rule="paper").object_ids
    )


def test_table_script_writes_what_the_lexicon_reads(tmp_path, monkeypatch):
    """scripts/make_glosses.py on a two-synset WordNet: physical senses kept in order, examples cut."""
    import importlib.util
    import lzma
    from pathlib import Path

    from extrinsplat.semantics import lexicon

    script = Path(__file__).resolve().parents[1] / "scripts" / "make_glosses.py"
    spec = importlib.util.spec_from_file_location("make_glosses", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    wn = tmp_path / "dict"
    wn.mkdir()
    (wn / "data.noun").write_text(
        "  1 This software and database is being provided to you\n"
        '00000100 06 n 02 widget 0 gadget 0 001 @ 00000300 n 0000 | a small device; "he fixed the widget"\n'
        "00000200 09 n 01 widget 0 000 | an abstract unit of output\n"
        "00000300 06 n 01 device 0 000 | an instrumentality invented for a purpose\n",
        encoding="latin-1",
    )
    (wn / "index.noun").write_text(
        "  1 This software and database is being provided to you\n"
        "widget n 2 1 @ 2 0 00000200 00000100\n"
        "device n 1 0 1 0 00000300\n",
        encoding="latin-1",
    )
    out = tmp_path / "glosses.tsv.xz"
    assert module.main([str(wn), "--out", str(out)]) == 0
    lines = lzma.decompress(out.read_bytes()).decode().splitlines()
    assert lines == [
        "S\t0\twidget\ta small device\t1",  # its hypernym, the device
        "S\t1\tdevice\tan instrumentality invented for a purpose\t",
        "L\tdevice\t1",
        "L\twidget\t0",  # the abstract sense (noun.quantity, file 09) is left out
    ]
    monkeypatch.setattr(lexicon, "GLOSS_TABLE", out)
    lexicon._table.cache_clear()
    lexicon._kinds.cache_clear()
    try:
        assert lexicon.noun_senses("widgets") == ["widget: a small device"]
        assert lexicon.same_kind("device", ["widget"]) and lexicon.same_kind("widget", ["device"])
    finally:
        lexicon._table.cache_clear()
        lexicon._kinds.cache_clear()


@pytest.mark.parametrize(
    "text, nouns, same",
    [
        ("floor lamp", ["desk lamp", "lamp", "light", "lighting", "fixture"], True),  # a floor lamp is a lamp
        ("lamp", ["floor lamp", "standing lamp"], True),  # and the object, a floor lamp, is one
        ("a chair", ["armchair", "seat"], True),
        ("sofa", ["couch", "settee"], True),  # one synset
        ("an ironing board", ["iron", "clothes iron", "steam iron", "appliance", "household appliance"], False),
        ("a car", ["bicycle", "bike", "cycle", "vehicle", "two-wheeler"], False),  # "vehicle" is four levels up
        ("orange", ["pumpkin", "gourd", "squash", "vegetable", "decoration"], False),
        ("a toy train", ["toy", "toy dog"], None),  # not in WordNet as a whole: nothing to decide
        ("lamp", ["snow miku"], None),  # no noun WordNet holds
    ],
)
def test_same_kind_by_wordnet_hypernyms(text, nouns, same):
    assert same_kind(text, nouns) is same


def test_kind_check_in_the_rule():
    c = rules.RelativeRule(0.8, 0.3, 0.05, 0.0, noun_floor=0.5)
    scores = np.array([0.86, 0.40], np.float32)  # "an ironing board" against the iron's "iron"
    other = np.array([True, False])
    assert rules.decide("relative", scores, 0.0, 0.8, c, kind="noun")[0].tolist() == [True, False]
    m, margins = rules.decide("relative", scores, 0.0, 0.8, c, kind="noun", other_kind=other)
    assert not m.any() and margins[0] == 0.0
    # only bare nouns are checked
    assert rules.decide("relative", scores, 0.0, 0.8, c, kind="phrase", other_kind=other)[0].tolist() == [True, False]


def test_absent_neighbour_rejected_with_minilm(minilm):
    """'an ironing board' beside an iron: its noun passes for the iron, WordNet says it is another thing."""
    nouns = {
        "iron": ["steam iron", "iron", "clothes iron", "appliance", "household appliance"],
        "basket": ["laundry basket", "basket", "hamper", "container", "wicker basket"],
        "rack": ["drying rack", "clothes horse", "rack", "airer", "laundry rack"],
    }
    index, names = named_index(nouns, minilm)
    assert query(index, "an ironing board", minilm).object_ids == ()
    assert [names[i] for i in query(index, "an iron", minilm).object_ids] == ["iron"]
    assert [names[i] for i in query(index, "hamper", minilm).object_ids] == ["basket"]


def test_kind_check_keeps_a_part_with_its_whole():
    """'mug' answers the mug and its handle (a part, in the mug's Gaussians), not a mug-shaped other thing."""

    class Exact(WordEncoder):
        def encode(self, texts):  # the handle's nouns score like the mug's: both pass eta
            return super().encode(["mug" if t in ("mug", "mug handle", "jug") else t for t in texts])

    enc = Exact()
    members = sp.csr_matrix(np.array([[1, 1, 1, 1, 0, 0], [0, 0, 1, 1, 0, 0], [0, 0, 0, 0, 1, 1]], bool))
    areas = sp.csr_matrix(np.ones((3, 1), np.int64))
    groups = ObjectGroups(members, np.array([0, 1, 0], np.int32), np.array([1, 1, 2], np.int32), areas, ("v0",), 6)
    index = build_index(groups, {"L0_1": ["mug"], "L1_1": ["mug handle"], "L0_2": ["jug"]}, enc, glosses=False)
    sel = query(index, "mug", enc)
    assert set(sel.object_ids) == {"L0_1", "L1_1"}  # the jug (another kind) is left out, the handle stays


def test_singular_thing_and_holder():
    assert lexicon.singular("knives") == "knife" and lexicon.singular("pens") == "pen"
    assert lexicon.singular("glass") == "glass" and lexicon.singular("qwertys") == "qwertys"
    assert lexicon.is_thing("plants") and not lexicon.is_thing("night") and not lexicon.is_thing("warm")
    assert lexicon.holds(["pen holder", "pens"], "pens")
    assert lexicon.holds(["bookshelf"], "books") and lexicon.holds(["key bowl"], "keys")
    assert not lexicon.holds(["electric guitar"], "electric guitar")
    assert not lexicon.holds(["books"], "books") and not lexicon.holds(["bread"], "")
