"""Query rules (extrinsplat.index.rules): the head phrase, the relative rule's decisions, the paper
rule kept by name, what a Selection says about margins and the closest object, the canonical
phrases encoded once, the query set's split by object, and the real MiniLM on the Snow Miku
doll's nouns."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from extrinsplat.grouping import ObjectGroups
from extrinsplat.index import build_index, query, rules
from extrinsplat.index.search import canonical_vectors

QUERIES = Path(__file__).resolve().parents[1] / "benchmarks" / "data" / "queries"
SNOW_MIKU_NOUNS = ["plush doll", "snow miku", "doll", "toy", "figure"]  # the real build's nouns


def groups_of(n_objects: int, per_object: int = 3) -> ObjectGroups:
    n = n_objects * per_object
    members = sp.csr_matrix((np.ones(n, bool), np.arange(n), np.arange(0, n + 1, per_object)), shape=(n_objects, n))
    areas = sp.csr_matrix(np.ones((n_objects, 1), np.int64))
    return ObjectGroups(
        members, np.zeros(n_objects, np.int32), np.arange(1, n_objects + 1, dtype=np.int32), areas, ("v0",), n
    )


@pytest.mark.parametrize(
    "text, head",
    [
        ("a toy sitting on the bed", "toy"),
        ("the mug on the left", "mug"),
        ("framed painting on the wall", "framed painting"),
        ("cup of tea", None),  # "of" does not end the head: the tea is what is meant
        ("something to cut bread with", None),
        ("where I wash my hands", None),
        ("doll", None),
        ("brown paper sack", None),
        ("", None),
    ],
)
def test_head_phrase(text, head):
    assert rules.head_phrase(text) == head


@pytest.mark.parametrize(
    "text, marks",
    [
        ("a toy sitting on the bed", ["bed"]),
        ("the table next to the bed", ["bed"]),
        ("the picture above the sofa in the hall", ["sofa", "hall"]),
        ("the mug on the left", []),  # a side, not a thing
        ("the plate with the cookies on it", []),  # "with" says what it has; "it" is no landmark
        ("an elephant with a long trunk", []),
        ("the handle from a car door", []),
        ("somewhere to sit at the desk", []),  # no head phrase: the preposition belongs to a use
        ("where I work on my computer", []),
        ("doll", []),
    ],
)
def test_landmark_phrases(text, marks):
    assert rules.landmark_phrases(text) == marks


def test_relative_rule_refinements():
    c = rules.RelativeRule(0.8, 0.4, 0.1, 0.25, centroid_weight=0.5, modifier_tie=0.05)
    # a landmark (it fits "bed" better than the text) does not compete: the toy stands out
    scores = np.array([0.53, 0.49, 0.30], np.float32)
    assert not rules.decide("relative", scores, 0.2, 0.8, c)[0].any()
    landmark = np.array([0.30, 1.00, 0.35], np.float32)
    m, _ = rules.decide("relative", scores, 0.2, 0.8, c, landmark=landmark)
    assert m.tolist() == [True, False, False]
    # the centroid blend: a tie on one noun is broken by the object's other nouns
    tie = np.array([0.46, 0.46, 0.2], np.float32)
    m, _ = rules.decide("relative", tie, 0.2, 0.8, c, centroid=np.array([0.49, 0.20, 0.1], np.float32))
    assert m.tolist() == [True, False, False]
    # the modifiers check: two mugs share the head noun "cup"; the text's modifiers pick one ...
    head = np.array([1.0, 1.0, 0.3], np.float32)
    m, margins = rules.decide("relative", head, 0.2, 0.8, c, full=np.array([0.72, 0.55, 0.2], np.float32))
    assert m.tolist() == [True, False, False] and margins[1] < 0
    # ... both stay when the modifiers cannot tell them apart, and an exact full-text match stays
    m, _ = rules.decide("relative", head, 0.2, 0.8, c, full=np.array([0.60, 0.58, 0.2], np.float32))
    assert m.tolist() == [True, True, False]
    m, _ = rules.decide("relative", head, 0.2, 0.8, c, full=np.array([0.95, 0.90, 0.2], np.float32))
    assert m.tolist() == [True, True, False]


C = rules.RelativeRule(eta=0.8, floor=0.4, runner_up_margin=0.13, canonical_margin=0.25)


def test_relative_rule_decisions():
    # one object stands out: matched, with its slack as margin
    m, margins = rules.decide("relative", np.array([0.60, 0.30, 0.20], np.float32), 0.2, 0.8, C)
    assert m.tolist() == [True, False, False]
    assert margins[0] == pytest.approx(min(0.60 - 0.4, 0.60 - 0.30 - 0.13, 0.60 - 0.2 - 0.25), abs=1e-6)
    assert np.all(margins[1:] < 0)
    # a tie with the runner-up (a noun shared by two objects): neither stands out
    m, _ = rules.decide("relative", np.array([0.70, 0.70, 0.2], np.float32), 0.2, 0.8, C)
    assert not m.any()
    # ... unless both pass the noun-level eta, as single nouns do
    m, _ = rules.decide("relative", np.array([0.95, 0.95, 0.2], np.float32), 0.2, 0.8, C)
    assert m.tolist() == [True, True, False]
    # below the floor, or no better than the canonical phrases: nothing
    assert not rules.decide("relative", np.array([0.35, 0.0], np.float32), 0.0, 0.8, C)[0].any()
    assert not rules.decide("relative", np.array([0.60, 0.1], np.float32), 0.5, 0.8, C)[0].any()
    # objects without nouns never match; the paper rule is Eq. (6)
    m, margins = rules.decide("relative", np.array([-np.inf, 0.6, 0.1], np.float32), 0.1, 0.8, C)
    assert m.tolist() == [False, True, False] and margins[0] == -np.inf
    m, margins = rules.decide("paper", np.array([0.81, 0.8, 0.2], np.float32), 0.0, 0.8, None)
    assert m.tolist() == [True, False, False]
    np.testing.assert_allclose(margins, [0.01, 0.0, -0.6], atol=1e-6)


class CountingEncoder:
    """Words as fixed random vectors (seeded by a hash of the word); counts the texts it encodes."""

    name = "test-counting"
    dim = 32
    default_threshold = 0.6

    def __init__(self):
        self.texts = []

    def encode(self, texts):
        import zlib

        self.texts += list(texts)
        out = np.zeros((len(texts), self.dim), np.float32)
        for i, t in enumerate(texts):
            for w in t.lower().split():
                out[i] += np.random.default_rng(zlib.crc32(w.encode())).normal(size=self.dim)
        return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)


def test_rule_selection_margins_and_closest():
    enc = CountingEncoder()
    index = build_index(groups_of(3), {"L0_1": ["red mug", "mug"], "L0_2": ["table"], "L0_3": ["lamp"]}, enc)
    sel = query(index, "mug", enc)
    assert sel.rule == "relative" and sel.object_ids == ("L0_1",)
    assert sel.margins.shape == (1,) and sel.margins[0] > 0
    assert sel.closest_id == "L0_1" and sel.closest_score == pytest.approx(1.0, abs=1e-3)
    none = query(index, "zebra", enc)
    assert len(none) == 0 and none.closest_id in index.object_ids and none.closest_margin <= 0
    assert none.margins.shape == (0,)
    # a threshold or top_k alone means the paper's rule, as before; rule= overrides
    assert query(index, "mug", enc, threshold=0.5).rule == "paper"
    assert query(index, "mug", enc, top_k=2).rule == "rank"
    assert query(index, "mug", enc, threshold=0.5, rule="relative").rule == "relative"
    with pytest.raises(ValueError, match="rule must be one of"):
        query(index, "mug", enc, rule="loose")
    # the canonical phrases are encoded once per encoder
    enc.texts.clear()
    query(index, ["a mug on the table", "lamp"], enc)
    assert not set(rules.CANONICAL_PHRASES) & set(enc.texts)
    assert canonical_vectors(enc).shape == (len(rules.CANONICAL_PHRASES), enc.dim)


def test_many_queries_equal_single_queries_relative():
    enc = CountingEncoder()
    index = build_index(groups_of(3), {"L0_1": ["red mug", "mug"], "L0_2": ["table"], "L0_3": ["lamp"]}, enc)
    texts = ["a mug on the table", "lamp", "zebra", "the table"]
    for text, sel in zip(texts, query(index, texts, enc)):
        one = query(index, text, enc)
        assert one.object_ids == sel.object_ids and one.closest_id == sel.closest_id
        np.testing.assert_allclose(one.margins, sel.margins, atol=1e-5)


def test_holdout_half_is_its_own():
    """The holdout half: other scenes, at least 25 objects with five nouns and three queries each."""
    hold = json.loads((QUERIES / "holdout.json").read_text())["scenes"]
    others = {h: json.loads((QUERIES / f"{h}.json").read_text())["scenes"] for h in ("calibration", "test")}
    assert len(hold) >= 3 and not set(hold) & set(others["calibration"])
    seen = {
        t for half in others.values() for sc in half.values() for o in sc["objects"].values() for _, t in o["queries"]
    }
    n_objects, phrases = 0, []
    for scene in hold.values():
        assert len(scene["absent"]) == 7
        for obj in scene["objects"].values():
            assert len(obj["nouns"]) == 5
            assert sorted(k for k, _ in obj["queries"]) == ["category", "descriptive", "sentence"]
            assert set(obj.get("also", ())) <= set(scene["objects"])
            phrases += [t for k, t in obj["queries"] if k != "category"]
            n_objects += 1
    # category names are shared words ("toilet" is a ScanNet class); the phrases and sentences
    # are new but for a few written alike by chance
    assert sum(t in seen for t in phrases) <= 0.05 * len(phrases)
    assert n_objects >= 25


def test_query_set_split_by_object():
    halves = {h: json.loads((QUERIES / f"{h}.json").read_text())["scenes"] for h in ("calibration", "test")}
    assert set(halves["calibration"]) == set(halves["test"])
    n_queries = 0
    for scene in halves["test"]:
        cal, test = halves["calibration"][scene]["objects"], halves["test"][scene]["objects"]
        assert not set(cal) & set(test), scene  # no object in both halves
        for objects in (cal, test):
            for name, obj in objects.items():
                assert len(obj["nouns"]) == 5, name  # as the VLM prompt asks
                assert {k for k, _ in obj["queries"]} <= {"category", "descriptive", "sentence"}
                assert set(obj.get("also", ())) <= set(cal) | set(test)
                n_queries += len(obj["queries"])
        texts = [t for o in test.values() for _, t in o["queries"]]
        assert not set(texts) & {t for o in cal.values() for _, t in o["queries"]}
    assert n_queries > 250


@pytest.fixture(scope="module")
def minilm():
    pytest.importorskip("onnxruntime")
    pytest.importorskip("tokenizers")
    from extrinsplat.semantics.encoders import MiniLMEncoder

    return MiniLMEncoder()


def test_snow_miku_doll_with_minilm(minilm):
    """The real scene's one object and nouns: ordinary words find it, other things do not."""
    index = build_index(groups_of(1), {"L0_1": SNOW_MIKU_NOUNS}, minilm)
    for text in ("a toy sitting on the bed", "doll", "plush toy", "snow miku"):
        sel = query(index, text, minilm)
        assert sel.object_ids == ("L0_1",), text
        assert sel.margins[0] > 0
    door = query(index, "door", minilm)
    assert len(door) == 0
    assert door.closest_id == "L0_1" and door.closest_margin < 0  # how far it fell short
    assert len(query(index, "a toy sitting on the bed", minilm, rule="paper")) == 0  # Eq. (6) at eta = 0.8


def test_toy_on_the_bed_with_the_bed_in_the_index(minilm):
    """With the bed indexed too, the bed is the landmark of "a toy sitting on the bed", not its answer."""
    nouns = {"L0_1": SNOW_MIKU_NOUNS, "L0_2": ["bed", "mattress", "bed sheet", "bedding", "duvet"]}
    index = build_index(groups_of(2), nouns, minilm)
    assert query(index, "a toy sitting on the bed", minilm).object_ids == ("L0_1",)
    assert query(index, "the bed", minilm).object_ids == ("L0_2",)
    assert len(query(index, "door", minilm)) == 0
