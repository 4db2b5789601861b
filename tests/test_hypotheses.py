"""Hypotheses: the prompt, the parser over realistic VLM answers, asking many objects with
failures reported and a cache that resumes after a crash, and hand-editable hypotheses files."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest

from extrinsplat.semantics.cache import VLMCache
from extrinsplat.semantics.hypotheses import (
    DEFAULT_PROMPT,
    HypothesisError,
    HypothesisFailure,
    ask_hypotheses,
    load_hypotheses,
    make_prompt,
    parse_nouns,
    save_hypotheses,
)
from extrinsplat.semantics.vlm import VLMError

# (answer as real VLMs write them, the nouns expected)
ANSWERS = [
    ("teacup/cup/mug/tableware/container", ["teacup", "cup", "mug", "tableware", "container"]),
    ("1. teacup, 2. cup, 3. mug", ["teacup", "cup", "mug"]),  # numbered items on one line
    ("茶杯，杯子、马克杯／茶具", ["茶杯", "杯子", "马克杯", "茶具"]),  # full-width separators
    ("Teddy bear / Stuffed animal / Toy / Plush / Doll.", ["teddy bear", "stuffed animal", "toy", "plush", "doll"]),
    ("Here are five nouns: Cup/Mug/Tea cup/Vessel/Dishware", ["cup", "mug", "tea cup", "vessel", "dishware"]),
    (
        "Sure! Here are five nouns describing the object outlined in green:\n\n1. **Bicycle** - a two-wheeled vehicle\n"
        "2. Bike\n3. Cycle\n4. Vehicle\n5. Wheel\n\nLet me know if you need anything else!",
        ["bicycle", "bike", "cycle", "vehicle", "wheel"],
    ),
    ("```\nsofa/couch/settee/furniture/seat\n```", ["sofa", "couch", "settee", "furniture", "seat"]),
    (
        "```text\nlamp / light / desk lamp / lighting / fixture\n```",
        ["lamp", "light", "desk lamp", "lighting", "fixture"],
    ),
    ('"apple", "fruit", "red apple", "food", "produce"', ["apple", "fruit", "red apple", "food", "produce"]),
    (
        "- Plant\n- Potted plant\n- Houseplant\n- Flower pot\n- Greenery",
        ["plant", "potted plant", "houseplant", "flower pot", "greenery"],
    ),
    ("* chair\n* armchair\n* seat\n* furniture\n* recliner", ["chair", "armchair", "seat", "furniture", "recliner"]),
    (
        "keyboard, computer keyboard, keys, input device, and peripheral.",
        ["keyboard", "computer keyboard", "keys", "input device", "peripheral"],
    ),
    ("knife\nblade\nkitchen knife\nutensil\ncutlery", ["knife", "blade", "kitchen knife", "utensil", "cutlery"]),
    (
        "<think>The green outline surrounds a ceramic object with a handle.</think>\n"
        "mug/cup/coffee mug/ceramic/drinkware",
        ["mug", "cup", "coffee mug", "ceramic", "drinkware"],
    ),
    (
        '["shoe", "sneaker", "footwear", "trainer", "running shoe"]',
        ["shoe", "sneaker", "footwear", "trainer", "running shoe"],
    ),
    ('{"nouns": ["book", "novel", "paperback"]}', ["book", "novel", "paperback"]),
    (
        "A bottle/a flask/the container/a water bottle/a vessel",
        ["bottle", "flask", "container", "water bottle", "vessel"],
    ),
    ("cup/Cup/CUP/mug/cup.", ["cup", "mug"]),  # duplicates in any case
    ("cup/mug/glass/tumbler/beaker/chalice/goblet", ["cup", "mug", "glass", "tumbler", "beaker"]),  # too many
    ("remote control/remote", ["remote control", "remote"]),  # too few: kept as they are
    (
        "Nouns: 'guitar' / 'instrument' / 'acoustic guitar' / 'string instrument' / 'music'",
        ["guitar", "instrument", "acoustic guitar", "string instrument", "music"],
    ),
    (
        "1) Trash can\n2) Bin\n3) Waste basket\n4) Garbage can\n5) Receptacle",
        ["trash can", "bin", "waste basket", "garbage can", "receptacle"],
    ),
    (
        "The object is a toaster.\n\ntoaster/appliance/kitchen appliance/bread toaster/device",
        ["toaster", "appliance", "kitchen appliance", "bread toaster", "device"],
    ),
    (
        "pillow (cushion)/cushion/throw pillow/bedding/textile",
        ["pillow", "cushion", "throw pillow", "bedding", "textile"],
    ),
    (
        "Noun 1: spoon\nNoun 2: teaspoon\nNoun 3: utensil\nNoun 4: cutlery\nNoun 5: silverware",
        ["spoon", "teaspoon", "utensil", "cutlery", "silverware"],
    ),
    ("t-shirt/tee/shirt/garment/clothing", ["t-shirt", "tee", "shirt", "garment", "clothing"]),
    ("coffee_machine / espresso maker", ["coffee machine", "espresso maker"]),
    ("Bär/Spielzeug/Plüschtier", ["bär", "spielzeug", "plüschtier"]),
]

NO_NOUNS = [
    "",
    "None of the above",
    "Unclear",
    "Okay",
    "   \n\n  ",
    "I'm sorry, but I cannot see any object outlined in green in these images.",
    "Sorry, I can't tell.",
    "noun/noun/noun/noun/noun",
    "1. 2. 3.",
    "```\n```",
    "<think>hmm, maybe a cup</think>",
    "N/A",
]


@pytest.mark.parametrize("answer,expected", ANSWERS)
def test_parser_on_realistic_answers(answer, expected):
    assert parse_nouns(answer) == expected


@pytest.mark.parametrize("answer", NO_NOUNS)
def test_an_answer_without_a_usable_noun_is_an_error_showing_the_answer(answer):
    with pytest.raises(HypothesisError, match="no usable noun"):
        parse_nouns(answer)


def test_parser_keeps_the_first_n():
    assert parse_nouns("a1 cup/mug/glass/tumbler", n=2) == ["a1 cup", "mug"]
    assert parse_nouns("cup/mug/glass", n=1) == ["cup"]
    with pytest.raises(HypothesisError):
        parse_nouns(None)  # type: ignore[arg-type]


def test_default_prompt_asks_for_n_slash_separated_nouns_of_only_the_green_object():
    assert DEFAULT_PROMPT == make_prompt(5)
    for n, word in [(5, "five"), (3, "three")]:
        prompt = make_prompt(n)
        assert f"{word} different nouns" in prompt and "/".join(["noun"] * n) in prompt
        assert "ONLY the object outlined in green" in prompt
    assert "12 different nouns" in make_prompt(12)
    with pytest.raises(ValueError):
        make_prompt(0)


# --- asking many objects -----------------------------------------------------------------------------


class ScriptedVLM:
    """A VLM answering by the first pixel of the first image; records each question."""

    model = "scripted"

    def __init__(self, answers):
        self.answers = answers
        self.asked: list[int] = []
        self.lock = threading.Lock()

    def describe(self, images, prompt):
        key = int(np.asarray(images[0])[0, 0, 0])
        with self.lock:
            self.asked.append(key)
        answer = self.answers[key]
        if isinstance(answer, Exception):
            raise answer
        return answer


class StandInGroups:
    """The parts of ObjectGroups that ask_hypotheses uses."""

    def __init__(self, ids):
        self.object_ids = tuple(ids)

    def __len__(self):
        return len(self.object_ids)


def views_for(ids):
    return {object_id: [np.full((4, 4, 3), k, np.uint8)] for k, object_id in enumerate(ids)}


def test_failures_are_reported_per_object_and_the_rest_go_on(tmp_path):
    ids = ["L0_1", "L0_2", "L0_3", "L1_4", "L1_5", "L1_6"]
    vlm = ScriptedVLM(
        {
            0: "cup/mug",
            1: "I cannot see a green outline in these images.",
            2: VLMError("gave up after 5 attempts; last: HTTP 503"),
            3: RuntimeError("the client broke"),
            5: "Chair / Seat",
        }
    )
    views = views_for(ids)
    del views["L1_5"]
    hyps, failures = ask_hypotheses(StandInGroups(ids), vlm, views, n=5, cache=tmp_path / "cache", max_workers=2)
    assert hyps == {"L0_1": ["cup", "mug"], "L1_6": ["chair", "seat"]}
    by_id = {f.object_id: f for f in failures}
    assert [f.object_id for f in failures] == ["L0_2", "L0_3", "L1_4", "L1_5"]
    assert "no usable noun" in by_id["L0_2"].error
    assert by_id["L0_2"].answer == "I cannot see a green outline in these images."
    assert "HTTP 503" in by_id["L0_3"].error
    assert "RuntimeError: the client broke" in by_id["L1_4"].error
    assert by_id["L1_5"] == HypothesisFailure("L1_5", "no key views")
    # a second run asks again only what has no usable answer in the cache
    vlm.asked.clear()
    ask_hypotheses(ids, vlm, views, cache=tmp_path / "cache", max_workers=2)
    assert sorted(vlm.asked) == [1, 2, 3]


def test_key_views_from_a_callable_and_the_prompt_and_n_are_used():
    seen = []

    class Echo:
        def describe(self, images, prompt):
            seen.append(prompt)
            return "a/big cup/mug/glass/jar/pot"

    hyps, failures = ask_hypotheses(["L0_1"], Echo(), lambda i: [np.zeros((2, 2, 3), np.uint8)], n=3, max_workers=1)
    assert hyps == {"L0_1": ["big cup", "mug", "glass"]} and failures == []  # "a" is an article, not a noun
    assert seen == [make_prompt(3)]
    ask_hypotheses(["L0_1"], Echo(), lambda i: [np.zeros((2, 2, 3), np.uint8)], prompt="custom")
    assert seen[-1] == "custom"


def test_bad_arguments():
    with pytest.raises(TypeError, match="not one string"):
        ask_hypotheses("L0_1", ScriptedVLM({}), {})
    with pytest.raises(ValueError, match="repeat"):
        ask_hypotheses(["L0_1", "L0_1"], ScriptedVLM({}), {})
    with pytest.raises(ValueError, match="max_workers"):
        ask_hypotheses(["L0_1"], ScriptedVLM({}), {}, max_workers=0)


CRASHING_RUN = textwrap.dedent("""
    import os, sys
    import numpy as np
    from extrinsplat.semantics.hypotheses import ask_hypotheses

    class DiesOnTheFourth:
        model = "dies"
        calls = 0
        def describe(self, images, prompt):
            DiesOnTheFourth.calls += 1
            if DiesOnTheFourth.calls == 4:
                os._exit(3)  # a crash: no cleanup, no finally
            return f"thing{int(images[0][0, 0, 0])}/object"

    ids = [f"L0_{k}" for k in range(8)]
    views = {i: [np.full((4, 4, 3), k, np.uint8)] for k, i in enumerate(ids)}
    ask_hypotheses(ids, DiesOnTheFourth(), views, cache=sys.argv[1], max_workers=1)
""")


def test_a_run_that_crashed_half_way_resumes_from_the_cache_without_asking_again(tmp_path):
    cache_dir = tmp_path / "cache"
    run = subprocess.run(
        [sys.executable, "-c", CRASHING_RUN, str(cache_dir)], capture_output=True, text=True, timeout=120
    )
    assert run.returncode == 3, run.stderr
    assert len(VLMCache(cache_dir)) == 3
    ids = [f"L0_{k}" for k in range(8)]
    vlm = ScriptedVLM({k: f"thing{k}/object" for k in range(8)})
    vlm.model = "dies"  # same model name: the crashed run's answers are this model's
    hyps, failures = ask_hypotheses(ids, vlm, views_for(ids), cache=cache_dir, max_workers=1)
    assert failures == [] and sorted(vlm.asked) == [3, 4, 5, 6, 7]
    assert hyps == {f"L0_{k}": [f"thing{k}", "object"] for k in range(8)}


def test_a_damaged_cache_entry_is_asked_again_and_rewritten(tmp_path):
    ids = ["L0_1", "L0_2"]
    vlm = ScriptedVLM({0: "cup/mug", 1: "bowl/dish"})
    ask_hypotheses(ids, vlm, views_for(ids), cache=tmp_path / "c")
    entries = sorted((tmp_path / "c").rglob("*.json"))
    assert len(entries) == 2
    entries[0].write_text('{"version": 1, "answ')  # e.g. edited by hand and broken
    (entries[0].parent / ".leftover.json.0123.tmp").write_text("partial")
    vlm.asked.clear()
    hyps, failures = ask_hypotheses(ids, vlm, views_for(ids), cache=tmp_path / "c")
    assert len(vlm.asked) == 1 and failures == [] and len(hyps) == 2
    json.loads(entries[0].read_text())  # rewritten whole


# --- hypotheses files ------------------------------------------------------------------------------


def test_save_and_load_round_trip_one_object_per_line(tmp_path):
    hyps = {"L0_1": ["teddy bear", "toy"], "L1_12": ["nose", "snout"], "L0_3": ["Bär"]}
    path = save_hypotheses(tmp_path / "h.json", hyps)
    assert load_hypotheses(path) == hyps
    text = path.read_text(encoding="utf-8")
    assert text.splitlines()[1] == '  "L0_1": ["teddy bear", "toy"],' and "Bär" in text
    assert list(load_hypotheses(path)) == ["L0_1", "L1_12", "L0_3"]
    with pytest.raises(FileExistsError, match="overwrite=True"):
        save_hypotheses(path, {"L0_1": ["x"]})
    save_hypotheses(path, {"L0_1": ["x"]}, overwrite=True)
    assert load_hypotheses(path) == {"L0_1": ["x"]}
    save_hypotheses(tmp_path / "empty.json", {})
    assert load_hypotheses(tmp_path / "empty.json") == {}


def test_a_hand_written_file_is_cleaned(tmp_path):
    path = tmp_path / "mine.json"
    path.write_text('{"L0_1": ["  teddy   bear ", "toy", "toy"],\n "L0_2": ["cup"]}\n', encoding="utf-8")
    assert load_hypotheses(path) == {"L0_1": ["teddy bear", "toy"], "L0_2": ["cup"]}
    assert load_hypotheses(path, object_ids=["L0_1", "L0_2", "L0_3"]) == {
        "L0_1": ["teddy bear", "toy"],
        "L0_2": ["cup"],
    }


@pytest.mark.parametrize(
    "content,message",
    [
        ('{"L0_1": ["cup"],\n "L0_2": ["mug"\n}', r"not valid JSON: .* at line 3, column 1"),
        ('["cup", "mug"]', r"expected an object \{object id: \[nouns\]\}, got list"),
        ('{"L0_1": "cup/mug"}', "object L0_1: expected a list of nouns, got str"),
        ('{"L0_1": ["cup", 3]}', "object L0_1: 3 is not a non-empty string"),
        ('{"L0_1": ["cup", "  "]}', "object L0_1: '  ' is not a non-empty string"),
        ('{"L0_1": []}', "object L0_1 has no nouns"),
        ('{"": ["cup"]}', "object id '' is not a non-empty string"),
        ('{"L0_1 ": ["cup"]}', "object id 'L0_1 ' has spaces around it"),
        ('{"L0_1": ["cup"], "L0_1": ["mug"]}', "object id 'L0_1' appears twice"),
    ],
)
def test_bad_files_are_refused_naming_the_file_and_the_problem(tmp_path, content, message):
    path = tmp_path / "bad.json"
    path.write_text(content, encoding="utf-8")
    with pytest.raises(HypothesisError, match=message) as info:
        load_hypotheses(path)
    assert str(info.value).startswith(str(path))


def test_other_bad_files(tmp_path):
    path = tmp_path / "latin1.json"
    path.write_bytes('{"L0_1": ["B\xe4r"]}'.encode("latin-1"))
    with pytest.raises(HypothesisError, match=f"{path}: not UTF-8"):
        load_hypotheses(path)
    path = tmp_path / "h.json"
    path.write_text('{"L0_1": ["cup"], "L9_9": ["mug"]}')
    with pytest.raises(HypothesisError, match=f"{path}: unknown object ids L9_9"):
        load_hypotheses(path, object_ids=["L0_1"])
    with pytest.raises(FileNotFoundError, match="missing.json: no such hypotheses file"):
        load_hypotheses(tmp_path / "missing.json")
    with pytest.raises(HypothesisError, match=f"{tmp_path}: cannot read it"):
        load_hypotheses(tmp_path)
    path.write_text("[" * 100000 + "]" * 100000)
    with pytest.raises(HypothesisError, match="nested too deeply"):
        load_hypotheses(path)
    with pytest.raises(HypothesisError, match="no nouns"):
        save_hypotheses(tmp_path / "out.json", {"L0_1": []})
    assert not (tmp_path / "out.json").exists()


def test_an_object_with_endless_nouns_is_refused_quickly_naming_the_limit(tmp_path):
    from extrinsplat.semantics import hypotheses as hyp

    path = tmp_path / "h.json"
    path.write_text(json.dumps({"L0_1": [f"noun {i}" for i in range(40_000)]}))  # 40k distinct nouns: 0.4 MB
    start = time.perf_counter()
    with pytest.raises(
        HypothesisError, match=rf"h.json: object L0_1 has 40000 nouns, more than {hyp.MAX_NOUNS_PER_OBJECT}"
    ):
        load_hypotheses(path)
    assert time.perf_counter() - start < 1.0
    at_limit = {f"L0_{k}": [f"noun {i}" for i in range(hyp.MAX_NOUNS_PER_OBJECT)] for k in range(4)}
    path.write_text(json.dumps(at_limit))
    assert load_hypotheses(path) == at_limit
    with pytest.raises(HypothesisError, match="more than"):
        save_hypotheses(tmp_path / "again.json", {"L0_1": [f"noun {i}" for i in range(hyp.MAX_NOUNS_PER_OBJECT + 1)]})


def test_cleaning_nouns_is_linear_in_their_number(monkeypatch):
    from extrinsplat.semantics import hypotheses as hyp

    monkeypatch.setattr(hyp, "MAX_NOUNS_PER_OBJECT", 1 << 20, raising=False)  # the limit out of the way
    many = {"L0_1": [f"noun {i}" for i in range(20_000)] + ["noun 0"]}
    start = time.perf_counter()
    clean = hyp.validate_hypotheses(many)
    assert time.perf_counter() - start < 1.0  # a duplicate check against a list: seconds
    assert clean == {"L0_1": [f"noun {i}" for i in range(20_000)]}  # the first of each kept, in order


def test_a_hypotheses_file_past_its_budget_is_refused_unread(tmp_path, monkeypatch):
    from extrinsplat.semantics import hypotheses as hyp

    assert hyp.HYPOTHESES_MAX_BYTES <= 64 << 20  # a scene's nouns are kilobytes; JSON this big takes GBs to parse
    path = tmp_path / "h.json"
    with open(path, "wb") as f:
        f.truncate(hyp.HYPOTHESES_MAX_BYTES + 1)  # sparse
    with pytest.raises(HypothesisError, match="refused unread"):
        load_hypotheses(path)
