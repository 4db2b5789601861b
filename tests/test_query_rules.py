"""Query rules (extrinsplat.index.rules): the head phrase, the relative rule's decisions, the paper
rule kept by name, what a Selection says about margins and the closest object, the canonical
phrases encoded once, the query set's split by object, and the real MiniLM on the Snow Miku
doll's nouns."""

from __future__ import annotations

import json
from dataclasses import replace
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


@pytest.mark.parametrize(
    "text, patients",
    [
        ("something to water the plants with", ["plants"]),
        ("something to cut bread with", ["bread"]),
        ("what I plug the electric guitar into", ["electric guitar"]),
        ("where do I keep my pens", ["pens"]),
        ("something to hold the canvas while I paint", ["canvas"]),
        ("where the bedtime stories are kept", ["bedtime stories"]),  # a passive subject
        ("something to stop the baby crying", ["baby"]),  # "crying" is no thing
        ("something to watch the baby from another room", ["baby", "another room"]),
        ("somewhere to take a bath", []),  # a light verb's object is an activity
        ("something to keep me warm at night", []),  # neither "warm" nor "night" is a thing
        ("where is the paper shredder", []),  # names its target
        ("a toy sitting on the bed", []),  # no use query
    ],
)
def test_patient_phrases(text, patients):
    assert rules.patient_phrases(text) == patients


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


@pytest.mark.parametrize(
    "text, kind",
    [
        ("something to drive nails with", "use"),
        ("where I wash my hands", "use"),
        ("the thing that wakes me up in the morning", "use"),
        ("the things that hold shirts on the line", "use"),
        ("hair dryer", "noun"),
        ("a loaf of bread", "noun"),
        ("door", "noun"),
        ("brown paper sack", "phrase"),  # three content words
        ("a toy sitting on the bed", "phrase"),
        ("a box to keep my tools in", "phrase"),  # names its object before the use
        ("the mug on the left", "phrase"),
        ("", "phrase"),
    ],
)
def test_query_kind(text, kind):
    assert rules.query_kind(text) == kind


def test_sibling_suppression():
    c = rules.RelativeRule(0.8, 0.4, 0.1, 0.25, sibling_tie=0.1)
    # "toilet": the toilet has the noun, the shampoo only "toiletry": the near-word drops out
    m, margins = rules.decide("relative", np.array([1.0, 0.84, 0.2], np.float32), 0.2, 0.8, c)
    assert m.tolist() == [True, False, False] and margins[1] < 0
    # two objects sharing the noun itself both stay
    m, _ = rules.decide("relative", np.array([1.0, 0.95, 0.2], np.float32), 0.2, 0.8, c)
    assert m.tolist() == [True, True, False]
    # off by default
    m, _ = rules.decide("relative", np.array([1.0, 0.84, 0.2], np.float32), 0.2, 0.8, C)
    assert m.tolist() == [True, True, False]


def test_sibling_suppression_keeps_parts_and_wholes():
    c = rules.RelativeRule(0.8, 0.4, 0.1, 0.25, sibling_tie=0.1)
    scores = np.array([1.0, 0.84, 0.84], np.float32)
    m, _ = rules.decide("relative", scores, 0.2, 0.8, c, nested=np.array([False, True, False]))
    assert m.tolist() == [True, True, False]


def test_part_query_answers_part_and_whole():
    """ "mug handle": the handle has the noun, the mug only "mug"; the mug holds the handle's
    Gaussians, so it is the handle's whole, not a sibling, and stays; a disjoint "mug" does not."""
    enc = CountingEncoder()
    rows = [np.arange(0, 6), np.arange(0, 2), np.arange(6, 9), np.arange(9, 12)]  # mug, its handle, two others
    indptr = np.cumsum([0] + [len(r) for r in rows])
    members = sp.csr_matrix((np.ones(indptr[-1], bool), np.concatenate(rows), indptr), shape=(4, 12))
    groups = ObjectGroups(
        members,
        np.array([0, 1, 0, 0], np.int32),
        np.arange(1, 5, dtype=np.int32),
        sp.csr_matrix(np.ones((4, 1), np.int64)),
        ("v0",),
        12,
    )
    nouns = {"L0_1": ["mug"], "L1_2": ["mug handle"], "L0_3": ["mug"], "L0_4": ["lamp"]}
    index = build_index(groups, nouns, enc)
    c = rules.relative_constants(enc)
    sel = query(index, "mug handle", enc)
    assert sel.object_ids == ("L1_2", "L0_1")  # the part, its whole; not the other mug
    assert c.eta < sel.scores[1] < 1 - c.sibling_tie  # "mug" passes eta but is below the sibling bar
    assert np.array_equal(sel.gaussians, np.arange(6))


def test_bare_noun_floor_and_use_bars():
    c = rules.RelativeRule(
        0.8, 0.4, 0.1, 0.25, noun_floor=0.7, use_floor=0.3, use_margin=0.12, use_canonical_margin=0.0
    )
    # a neighbour standing out for a bare noun ("a kettlebell" -> the dumbbells) is not the thing
    near = np.array([0.66, 0.40, 0.35], np.float32)
    assert rules.decide("relative", near, 0.3, 0.8, c, kind="phrase")[0].tolist() == [True, False, False]
    m, margins = rules.decide("relative", near, 0.3, 0.8, c, kind="noun")
    assert not m.any() and margins[0] == pytest.approx(0.66 - 0.7, abs=1e-6)
    # a use query scores low everywhere: its own floor and margins let the clear best answer alone
    use = np.array([0.38, 0.24, 0.22, 0.2], np.float32)
    assert not rules.decide("relative", use, 0.3, 0.8, c, kind="phrase")[0].any()
    assert rules.decide("relative", use, 0.3, 0.8, c, kind="use")[0].tolist() == [True, False, False, False]
    # ... but not a close call
    tie = np.array([0.38, 0.33, 0.22, 0.2], np.float32)
    assert not rules.decide("relative", tie, 0.3, 0.8, c, kind="use")[0].any()
    with pytest.raises(ValueError, match="kind must be one of"):
        rules.decide("relative", use, 0.3, 0.8, c, kind="sentence")
    assert c.bars("use") == (0.3, 0.12, 0.0, 0.0) and c.bars("noun") == (0.4, 0.1, 0.25, 0.0)


def test_runner_up_margin_adapts_to_the_spread():
    c = rules.RelativeRule(0.99, 0.3, 0.05, 0.0, spread_factor=2.0)
    # the same 0.1 lead over the runner-up: enough in a flat field, not in a spread-out one
    flat = np.array([0.6, 0.5, 0.5, 0.49, 0.51], np.float32)
    spread_out = np.array([0.6, 0.5, 0.1, 0.3, 0.45], np.float32)
    assert rules.decide("relative", flat, 0.0, 0.8, c)[0].tolist() == [True, False, False, False, False]
    m, margins = rules.decide("relative", spread_out, 0.0, 0.8, c)
    assert not m.any()
    assert margins[0] == pytest.approx(0.1 - 2.0 * float(np.std([0.5, 0.1, 0.3, 0.45])), abs=1e-5)
    # fewer than three competitors: no spread, the plain margin
    assert rules.decide("relative", np.array([0.6, 0.5], np.float32), 0.0, 0.8, c)[0].tolist() == [True, False]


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


HALVES_IN_ORDER = (
    "calibration", "test", "holdout", "calibration2", "holdout2", "holdout3", "holdout4", "holdout5", "holdout6",
    "holdout7", "holdout8",
)  # fmt: skip


@pytest.mark.parametrize("name", [h for h in HALVES_IN_ORDER if h.startswith("holdout")])
def test_holdout_half_is_its_own(name):
    """A holdout half: scenes no earlier half has, at least 25 objects with five nouns and three queries each."""
    hold = json.loads((QUERIES / f"{name}.json").read_text())["scenes"]
    earlier = HALVES_IN_ORDER[: HALVES_IN_ORDER.index(name)]
    others = {h: json.loads((QUERIES / f"{h}.json").read_text())["scenes"] for h in earlier}
    assert len(hold) >= 3 and not any(set(hold) & set(o) for o in others.values())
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


def test_second_calibration_half_is_its_own():
    """calibration2: other scenes than every other half, use sentences without the object's noun."""
    cal2 = json.loads((QUERIES / "calibration2.json").read_text())["scenes"]
    for h in ("calibration", "test", "holdout"):
        assert not set(cal2) & set(json.loads((QUERIES / f"{h}.json").read_text())["scenes"]), h
    n_objects = n_use = 0
    for scene in cal2.values():
        assert len(scene["absent"]) == 7
        for obj in scene["objects"].values():
            assert len(obj["nouns"]) == 5
            assert {k for k, _ in obj["queries"]} == {"category", "descriptive", "sentence"}
            assert set(obj.get("also", ())) <= set(scene["objects"])
            n_use += sum(k == "sentence" and rules.query_kind(t) == "use" for k, t in obj["queries"])
            n_objects += 1
    assert n_objects >= 40 and n_use >= 25


def test_benchmark_reads_an_extra_half_by_path(tmp_path):
    """benchmarks/query_calibration.py measures a half file given by path as one of its own."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("query_calibration", QUERIES.parents[1] / "query_calibration.py")
    qc = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(qc)
    extra = tmp_path / "elsewhere.json"
    extra.write_text((QUERIES / "test.json").read_text())
    assert qc.load_half(extra) == qc.load_half("test")
    material = qc.calibration_material()
    assert len(material) == sum(len(qc.load_half(h)) for h in qc.CALIBRATION)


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


def _index_of(nouns_by_name: dict, encoder):
    ids = [f"L0_{i + 1}" for i in range(len(nouns_by_name))]
    index = build_index(groups_of(len(ids)), dict(zip(ids, nouns_by_name.values())), encoder)
    names = dict(zip(ids, nouns_by_name))
    return lambda text: [names[i] for i in query(index, text, encoder).object_ids]


def test_category_word_does_not_match_its_near_words_with_minilm(minilm):
    """ "toilet" passes eta against "toiletries" too; sibling suppression keeps the toilet alone."""
    ask = _index_of(
        {
            "toilet": ["toilet", "toilet bowl", "commode", "bathroom fixture", "wc"],
            "shampoo": ["shampoo bottle", "shampoo", "toiletries", "bottle", "hair care"],
            "toothbrush": ["toothbrush", "brush", "toiletry", "dental care", "oral hygiene"],
        },
        minilm,
    )
    assert ask("toilet") == ["toilet"]
    assert ask("toothbrush") == ["toothbrush"] and ask("shampoo") == ["shampoo"]


def test_use_query_and_near_absent_noun_with_minilm(minilm):
    """A use query without the object's noun finds its clear best; a bare noun's neighbour is not it."""
    ask = _index_of(
        {
            "jump_rope": ["jump rope", "skipping rope", "rope", "cord", "fitness equipment"],
            "dumbbells": ["dumbbells", "weights", "hand weights", "dumbbell", "free weights"],
            "treadmill": ["treadmill", "running machine", "exercise machine", "fitness equipment", "machine"],
            "yoga_mat": ["yoga mat", "exercise mat", "mat", "foam mat", "fitness mat"],
        },
        minilm,
    )
    assert ask("something to skip with") == ["jump_rope"]
    assert ask("what I lift to build my arms") == ["dumbbells"]
    assert ask("a rowing machine") == []  # the treadmill stands out, but its best noun is no rowing machine
    assert ask("treadmill") == ["treadmill"] and ask("dumbbells") == ["dumbbells"]


def test_patient_of_a_use_query_is_not_its_answer_with_minilm(minilm):
    """The plants a watering can is for, the canvas an easel holds: the thing acted on stands aside."""
    nouns = {
        "watering_can": ["watering can", "can", "sprinkling can", "garden tool", "container"],
        "potted_plant": ["potted plant", "plant", "houseplant", "plants", "flower pot"],
        "trowel": ["trowel", "hand trowel", "garden tool", "small shovel", "spade"],
        "pen_holder": ["pen holder", "pencil cup", "pens", "container", "desk organizer"],
        "notebook": ["notebook", "notepad", "journal", "paper", "book"],
        "canvas": ["canvas", "painting", "blank canvas", "artwork", "frame"],
        "easel": ["easel", "art easel", "wooden easel", "stand", "tripod"],
    }
    ask = _index_of(nouns, minilm)
    assert ask("something to water the plants with") == ["watering_can"]
    assert ask("something to hold the canvas while I paint") == ["easel"]
    # "pens" names the pen holder's noun too, but "pen holder" holds pens: it stays the answer
    assert ask("where do I keep my pens") == ["pen_holder"]
    assert ask("a plant") == ["potted_plant"] and ask("something to dig a little hole with") == ["trowel"]
    base = rules.CALIBRATED[minilm.name]
    rules.CALIBRATED[minilm.name] = replace(base, patient_bar=None)
    try:  # without the patients the plants and the canvas crowd their tools out
        assert ask("something to water the plants with") == []
        assert ask("something to hold the canvas while I paint") == []
    finally:
        rules.CALIBRATED[minilm.name] = base
