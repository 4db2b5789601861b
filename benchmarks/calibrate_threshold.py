"""Calibrate the match threshold η of a text encoder (default: MiniLM) on hand-written
(query, noun set, should-match) pairs, and print the precision / recall curve.

Queries: the 18 category names of the real LERF-OVS waldo_kitchen annotations (read from
../shared/data/lerf_ovs/waldo_kitchen/*.json when present, else the same list written below) and
ScanNet's 20 classes less "otherfurniture" (a catch-all, not a text query), duplicates merged.
Objects: a kitchen-and-room scene, each object with five nouns as a VLM answers for it
("a/b/c/d/e"), written by hand, plus distractors. Each (query, object) pair is labelled
  1  the object should match (the query names it),
  0  it should not (a different thing, or the same thing with the wrong colour / material),
  ?  either is defensible (a pot plant for "pot", a bowl for "plate"): left out of the counts.
A pair scores the best cosine of the query with the object's five nouns (the query rule), and
matches when the score > η.

    python benchmarks/calibrate_threshold.py                 # print the table
    python benchmarks/calibrate_threshold.py --write-docs    # and rewrite its part of docs/encoders.md

This measures the paper's rule (Eq. (6)) on category names only, the noun-level eta that the
default "relative" rule also uses; benchmarks/query_calibration.py measures both rules on
descriptive phrases, sentences and absent things, split by object.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "encoders.md"
BEGIN, END = "<!-- calibration:begin -->", "<!-- calibration:end -->"
LERF_DIR = REPO.parent / "shared" / "data" / "lerf_ovs" / "waldo_kitchen"

LERF_WALDO_KITCHEN = [
    "Stainless steel pots", "cabinet", "dark cup", "frog cup", "ketchup", "knife", "ottolenghi",
    "plastic ladle", "plate", "pot", "pour-over vessel", "red cup", "refrigerator", "sink",
    "spatula", "spoon", "toaster", "yellow desk",
]  # fmt: skip
SCANNET_20 = [
    "wall", "floor", "cabinet", "bed", "chair", "sofa", "table", "door", "window", "bookshelf",
    "picture", "counter", "desk", "curtain", "refrigerator", "shower curtain", "toilet", "sink",
    "bathtub", "otherfurniture",
]  # fmt: skip

# object -> the five nouns a VLM gives for it
OBJECTS = {
    "steel_pots": "cooking pot/stockpot/saucepan/stainless steel pot/cookware",
    "dark_cup": "mug/black mug/coffee cup/cup/drinkware",
    "frog_cup": "mug/frog mug/ceramic cup/novelty mug/cup",
    "ketchup": "ketchup bottle/condiment/sauce bottle/squeeze bottle/tomato ketchup",
    "knife": "kitchen knife/chef knife/blade/knife/cutlery",
    "ottolenghi": "cookbook/book/recipe book/hardcover book/cooking book",
    "plastic_ladle": "ladle/serving spoon/plastic ladle/kitchen utensil/soup ladle",
    "plate": "plate/dish/dinner plate/ceramic plate/tableware",
    "pot": "pot/cooking pot/saucepan/cookware/casserole",
    "pour_over": "coffee dripper/pour-over coffee maker/carafe/glass pitcher/coffee pot",
    "red_cup": "red mug/cup/mug/coffee cup/drinkware",
    "refrigerator": "refrigerator/fridge/appliance/freezer/kitchen appliance",
    "kitchen_sink": "sink/kitchen sink/basin/faucet/washbasin",
    "spatula": "spatula/turner/kitchen utensil/flipper/cooking spatula",
    "spoon": "spoon/teaspoon/cutlery/metal spoon/silverware",
    "toaster": "toaster/kitchen appliance/bread toaster/appliance/electric toaster",
    "yellow_desk": "table/yellow table/desk/furniture/workbench",
    "kitchen_cabinet": "cabinet/cupboard/kitchen cabinet/storage/drawer",
    "wall": "wall/painted wall/drywall/partition/surface",
    "floor": "floor/wooden floor/flooring/hardwood/ground",
    "bed": "bed/mattress/bedding/duvet/pillow",
    "chair": "chair/office chair/seat/armchair/stool",
    "sofa": "sofa/couch/loveseat/settee/cushion",
    "table": "table/dining table/coffee table/furniture/tabletop",
    "door": "door/wooden door/doorway/entrance/door handle",
    "window": "window/glass pane/window frame/windowsill/glass",
    "bookshelf": "bookshelf/bookcase/shelf/shelving unit/books",
    "picture": "picture/framed picture/painting/poster/artwork",
    "counter": "countertop/kitchen counter/worktop/counter/surface",
    "desk": "desk/computer desk/writing desk/workstation/table",
    "curtain": "curtain/drapes/window curtain/fabric/blind",
    "shower_curtain": "shower curtain/curtain/bath curtain/plastic sheet/liner",
    "toilet": "toilet/toilet bowl/commode/lavatory/seat",
    "bathtub": "bathtub/tub/bath/basin/soaking tub",
    "bathroom_sink": "sink/bathroom sink/washbasin/faucet/vanity",
    # distractors
    "microwave": "microwave/microwave oven/oven/appliance/kitchen appliance",
    "kettle": "kettle/electric kettle/teapot/water boiler/appliance",
    "lamp": "lamp/desk lamp/light/lampshade/lighting",
    "plant": "plant/houseplant/potted plant/leaves/flower pot",
    "laptop": "laptop/computer/notebook/keyboard/screen",
    "towel": "towel/dish towel/cloth/rag/fabric",
    "cutting_board": "cutting board/chopping board/wooden board/board/kitchen tool",
    "bowl": "bowl/ceramic bowl/dish/soup bowl/tableware",
    "glass": "glass/drinking glass/tumbler/cup/glassware",
    "dresser": "dresser/chest of drawers/drawer unit/furniture/cabinet",
    "trash_can": "trash can/bin/waste basket/garbage can/container",
}

# query -> (objects that should match, objects for which either answer is defensible)
TRUTH = {
    "Stainless steel pots": ({"steel_pots"}, {"pot"}),
    "cabinet": ({"kitchen_cabinet", "dresser"}, {"bookshelf", "counter"}),
    "dark cup": ({"dark_cup"}, set()),
    "frog cup": ({"frog_cup"}, set()),
    "ketchup": ({"ketchup"}, set()),
    "knife": ({"knife"}, set()),
    "ottolenghi": ({"ottolenghi"}, set()),
    "plastic ladle": ({"plastic_ladle"}, {"spatula"}),
    "plate": ({"plate"}, {"bowl"}),
    "pot": ({"pot", "steel_pots"}, {"pour_over", "plant", "kettle"}),
    "pour-over vessel": ({"pour_over"}, {"kettle", "glass"}),
    "red cup": ({"red_cup"}, set()),
    "refrigerator": ({"refrigerator"}, set()),
    "sink": ({"kitchen_sink", "bathroom_sink"}, {"bathtub"}),
    "spatula": ({"spatula"}, {"plastic_ladle"}),
    "spoon": ({"spoon"}, {"plastic_ladle"}),
    "toaster": ({"toaster"}, set()),
    "yellow desk": ({"yellow_desk"}, set()),
    "wall": ({"wall"}, set()),
    "floor": ({"floor"}, set()),
    "bed": ({"bed"}, set()),
    "chair": ({"chair"}, {"sofa"}),
    "sofa": ({"sofa"}, set()),
    "table": ({"table", "yellow_desk"}, {"desk", "counter"}),
    "door": ({"door"}, set()),
    "window": ({"window"}, {"curtain"}),
    "bookshelf": ({"bookshelf"}, {"kitchen_cabinet"}),
    "picture": ({"picture"}, set()),
    "counter": ({"counter"}, {"kitchen_cabinet"}),
    "desk": ({"desk", "yellow_desk"}, {"table"}),
    "curtain": ({"curtain", "shower_curtain"}, set()),
    "shower curtain": ({"shower_curtain"}, {"curtain"}),
    "toilet": ({"toilet"}, set()),
    "bathtub": ({"bathtub"}, {"bathroom_sink"}),
}


def lerf_categories() -> tuple[list[str], str]:
    """The waldo_kitchen category names from the real annotations if present, else the list above."""
    files = sorted(LERF_DIR.glob("frame_*.json"))
    if not files:
        return LERF_WALDO_KITCHEN, "written list (annotations not found)"
    names = {obj["category"] for f in files for obj in json.loads(f.read_text())["objects"]}
    return sorted(names), f"{len(files)} annotation files"


def queries() -> tuple[list[str], str]:
    lerf, source = lerf_categories()
    names = list(dict.fromkeys(lerf + [c for c in SCANNET_20 if c != "otherfurniture"]))
    missing = [q for q in names if q not in TRUTH]
    if missing:
        raise SystemExit(f"no labels written for the queries {missing}")
    return names, source


def pair_scores(encoder, texts: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """(Q, O) best cosine of each query with each object's nouns, and (Q, O) labels 1 / 0 / -1 (either)."""
    names = list(OBJECTS)
    nouns = [n.strip() for o in names for n in OBJECTS[o].split("/")]
    owner = np.repeat(np.arange(len(names)), [len(OBJECTS[o].split("/")) for o in names])
    sims = encoder.encode(texts) @ encoder.encode(nouns).T
    scores = np.full((len(texts), len(names)), -np.inf, np.float32)
    np.maximum.at(scores.T, owner, sims.T)
    labels = np.zeros(scores.shape, np.int8)
    for i, q in enumerate(texts):
        positive, either = TRUTH[q]
        for j, o in enumerate(names):
            labels[i, j] = 1 if o in positive else -1 if o in either else 0
    return scores, labels


def curve(scores: np.ndarray, labels: np.ndarray, thresholds: np.ndarray) -> list[dict]:
    counted = labels >= 0
    rows = []
    for eta in thresholds:
        match = (scores > eta) & counted
        tp = int((match & (labels == 1)).sum())
        fp = int((match & (labels == 0)).sum())
        fn = int(((labels == 1) & ~match).sum())
        precision = tp / (tp + fp) if tp + fp else 1.0
        recall = tp / (tp + fn)
        f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
        answered = (scores > eta).any(axis=1)
        rows.append(
            dict(
                eta=float(eta),
                tp=tp,
                fp=fp,
                fn=fn,
                precision=precision,
                recall=recall,
                f1=f1,
                queries_with_no_match=int((~answered).sum()),
            )
        )
    return rows


def top1_accuracy(scores: np.ndarray, labels: np.ndarray) -> float:
    """Share of queries whose best object is one that should match (best_if_none's answer)."""
    return float(np.mean(labels[np.arange(len(scores)), scores.argmax(axis=1)] == 1))


def report(encoder) -> str:
    texts, source = queries()
    scores, labels = pair_scores(encoder, texts)
    thresholds = np.round(np.arange(0.40, 0.951, 0.025), 3)
    rows = curve(scores, labels, thresholds)
    best = max(rows, key=lambda r: (round(r["f1"], 3), r["eta"]))
    n_pos, n_neg, n_either = int((labels == 1).sum()), int((labels == 0).sum()), int((labels == -1).sum())
    lines = [
        f"Encoder `{encoder.name}`; {len(texts)} queries (LERF-OVS waldo_kitchen categories from the {source}, "
        f"and ScanNet's classes), {len(OBJECTS)} objects x 5 nouns: {n_pos} should-match pairs, {n_neg} should-not, "
        f"{n_either} either-way pairs left out. Score = best cosine over the five nouns; match = score > η.",
        "",
        "| η | precision | recall | F1 | TP | FP | FN | queries with no match |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        is_default = abs(r["eta"] - encoder.default_threshold) < 1e-9
        marks = (["best F1"] if r is best else []) + (["default η"] if is_default else [])
        mark = f" **({', '.join(marks)})**" if marks else ""
        lines.append(
            f"| {r['eta']:.3f}{mark} | {r['precision']:.3f} | {r['recall']:.3f} | {r['f1']:.3f} | {r['tp']} | "
            f"{r['fp']} | {r['fn']} | {r['queries_with_no_match']} |"
        )
    positives = scores[labels == 1]
    negatives = scores[labels == 0]
    lines += [
        "",
        f"Best object right for {top1_accuracy(scores, labels):.1%} of the queries (the answer of best_if_none). "
        f"Should-match scores: min {positives.min():.3f}, median {np.median(positives):.3f}; "
        f"should-not scores: median {np.median(negatives):.3f}, 99th percentile {np.percentile(negatives, 99):.3f}, "
        f"max {negatives.max():.3f}.",
    ]
    misses = [(texts[i], list(OBJECTS)[j], float(scores[i, j])) for i, j in zip(*np.nonzero(labels == 1))]
    worst_fn = sorted(misses, key=lambda m: m[2])[:5]
    wrong = [(texts[i], list(OBJECTS)[j], float(scores[i, j])) for i, j in zip(*np.nonzero(labels == 0))]
    worst_fp = sorted(wrong, key=lambda m: -m[2])[:5]
    lines += [
        "Lowest should-match pairs: " + "; ".join(f"{q!r} / {o} {s:.3f}" for q, o, s in worst_fn) + ".",
        "Highest should-not pairs: " + "; ".join(f"{q!r} / {o} {s:.3f}" for q, o, s in worst_fp) + ".",
    ]
    return "\n".join(lines)


def write_docs(text: str) -> None:
    doc = DOC.read_text()
    if BEGIN not in doc or END not in doc:
        raise SystemExit(f"{DOC}: no {BEGIN} ... {END} section to replace")
    head, rest = doc.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    DOC.write_text(f"{head}{BEGIN}\n{text}\n{END}{tail}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write-docs", action="store_true", help=f"replace the calibration section of {DOC.name}")
    args = ap.parse_args(argv)
    from extrinsplat.semantics.encoders import MiniLMEncoder

    text = report(MiniLMEncoder())
    print(text)
    if args.write_docs:
        write_docs(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
