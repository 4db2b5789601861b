"""The relative rule's structural switches (extrinsplat.index.rules): landmarks named by their best
object, siblings compared by noun centroid, twins, and the compound check for bare nouns."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from extrinsplat.index import query, rules
from test_lexicon import named_index

C = rules.RelativeRule(eta=0.8, floor=0.3, runner_up_margin=0.1, canonical_margin=0.0)


@pytest.mark.parametrize(
    "text, nouns, matched, other",
    [
        ("floor lamp", ["desk lamp", "lamp", "light"], "lamp", True),  # another kind of lamp
        ("a high chair", ["rocking chair", "chair", "furniture"], "chair", True),
        ("floor lamp", ["lamp", "light"], "lamp", False),  # "lamp" alone names no kind
        ("floor lamp", ["floor lamp", "lamp"], "floor lamp", False),
        ("red cup", ["red mug", "coffee cup", "cup"], "cup", False),  # it shares the modifier
        ("beer glass", ["beer mug", "pint glass", "glass"], "glass", False),
        ("floor lamp", ["desk lamp", "lamp"], "desk lamp", False),  # matched by more than the head
        ("lamp", ["desk lamp", "lamp"], "lamp", False),  # no compound
        ("a loaf of bread", ["sourdough bread", "bread"], "bread", False),  # "of" phrases are no compounds
        ("the lamp on the desk", ["desk lamp", "lamp"], "lamp", False),  # not a bare noun
    ],
)
def test_other_compound(text, nouns, matched, other):
    assert rules.other_compound(text, nouns, matched) is other


def test_other_compound_without_the_matched_noun():
    assert rules.other_compound("floor lamp", ["desk lamp", "lamp"])
    assert not rules.other_compound("floor lamp", ["desk lamp", "floor standing lamp"])


def test_landmark_tie_names_the_best_object_only():
    # "the full pint next to the wine glass": the beer mug is also "glass", but the landmark is the wine glass
    scores = np.array([0.55, 0.50, 0.30], np.float32)
    landmark = np.array([[0.75, 1.00, 0.30]], np.float32)
    m, _ = rules.decide("relative", scores, 0.0, 0.8, C, landmark=landmark)
    assert not m.any()  # both glasses left out as landmarks: the third object cannot stand out either
    tied = dataclasses.replace(C, landmark_tie=0.05)
    m, _ = rules.decide("relative", scores, 0.0, 0.8, tied, landmark=landmark)
    assert m.tolist() == [True, False, False]
    # a one-row landmark reads as before
    m1, _ = rules.decide("relative", scores, 0.0, 0.8, tied, landmark=landmark[0])
    assert m1.tolist() == m.tolist()


def test_centroid_sibling_tie():
    # both pass eta by a shared noun ("glass"); the centroid says which the text means
    scores = np.array([1.0, 1.0, 0.3], np.float32)
    centroid = np.array([0.80, 0.50, 0.2], np.float32)
    c = dataclasses.replace(C, centroid_weight=0.5)
    assert rules.decide("relative", scores, 0.0, 0.8, c, centroid=centroid)[0].tolist() == [True, True, False]
    cs = dataclasses.replace(c, centroid_sibling_tie=0.05)
    m, margins = rules.decide("relative", scores, 0.0, 0.8, cs, centroid=centroid)
    assert m.tolist() == [True, False, False] and margins[1] < 0
    # a part or whole of the best object is no sibling
    nested = np.array([False, True, False])
    assert rules.decide("relative", scores, 0.0, 0.8, cs, centroid=centroid, nested=nested)[0].tolist() == [
        True,
        True,
        False,
    ]
    # close centroids keep both
    close = np.array([0.80, 0.78, 0.2], np.float32)
    assert rules.decide("relative", scores, 0.0, 0.8, cs, centroid=close)[0].tolist() == [True, True, False]


def test_twins_stand_out_together():
    vectors = np.array([[1, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)  # two identical chairs and a table
    scores = np.array([0.60, 0.52, 0.30], np.float32)
    assert not rules.decide("relative", scores, 0.0, 0.8, C, object_vectors=vectors)[0].any()  # lead 0.08
    tw = dataclasses.replace(C, twin_cosine=0.95)
    assert rules.decide("relative", scores, 0.0, 0.8, tw, object_vectors=vectors)[0].tolist() == [True, True, False]
    # without the vectors there are no twins
    assert not rules.decide("relative", scores, 0.0, 0.8, tw)[0].any()
    # a twin the text sets well apart does not come along
    apart = np.array([0.60, 0.49, 0.45], np.float32)
    assert rules.decide("relative", apart, 0.0, 0.8, tw, object_vectors=vectors)[0].tolist() == [True, False, False]
    # nor does a twin when the best object does not stand out from the others
    weak = np.array([0.60, 0.59, 0.55], np.float32)
    assert not rules.decide("relative", weak, 0.0, 0.8, tw, object_vectors=vectors)[0].any()


def test_compound_check_with_minilm(minilm, monkeypatch):
    index, names = named_index(
        {
            "lamp": ["desk lamp", "lamp", "light", "lampshade", "table"],
            "rug": ["rug", "carpet", "mat", "floor", "textile"],
        },
        minilm,
    )
    base = rules.relative_constants(minilm)
    for check, expected in ((False, {"lamp"}), (True, set())):
        monkeypatch.setitem(rules.CALIBRATED, minilm.name, dataclasses.replace(base, compound_check=check))
        sel = query(index, "floor lamp", minilm)
        assert {names[o] for o in sel.object_ids} == expected
        if check:
            assert not len(sel.objects) and sel.closest_id is not None
    monkeypatch.setitem(rules.CALIBRATED, minilm.name, dataclasses.replace(base, compound_check=True))
    assert {names[o] for o in query(index, "desk lamp", minilm).object_ids} == {"lamp"}


@pytest.mark.parametrize(
    "text, noun",
    [
        ("thick red hardcover book", "book"),
        ("a little yellow rubber duck", "duck"),
        ("hardcover book", None),  # a bare noun is scored whole
        ("a toy sitting on the bed", None),  # it has a head phrase
        ("blue cardboard box of plasters", None),  # "of": the plasters are meant
        ("something soft to sleep on", None),  # a use query
        ("the chair nearest the popcorn machine", None),  # "nearest" is a relation word
    ],
)
def test_head_noun(text, noun):
    assert rules.head_noun(text) == noun


def test_head_noun_with_minilm(minilm, monkeypatch):
    index, names = named_index(
        {
            "hardcover": ["hardcover book", "book", "novel", "hardback", "volume"],
            "paperback": ["paperback", "book", "novel", "softcover", "pocket book"],
            "sheep": ["sheep", "lamb", "plush", "stuffed animal", "wool"],
            "bear": ["teddy bear", "bear", "toy", "plush toy", "stuffed toy"],
        },
        minilm,
    )
    # a runner-up margin no phrase clears here: only η, through the head noun, can match
    base = dataclasses.replace(rules.relative_constants(minilm), runner_up_margin=0.5)
    got = {}
    for on in (False, True):
        monkeypatch.setitem(rules.CALIBRATED, minilm.name, dataclasses.replace(base, head_noun=on))
        texts = ["thick red hardcover book", "woolly sheep toy"]
        got[on] = [{names[o] for o in s.object_ids} for s in query(index, texts, minilm)]
    assert got[False][0] == set() and got[True][0] == {"hardcover"}
    # the bear's "toy" does not match for the sheep: the head noun lifts only what the text fits best
    assert "bear" not in got[True][1] | got[False][1]
