"""Measure the query rules on the query set of benchmarks/data/queries, split by object.

Each half (calibration.json, test.json, holdout.json) holds scenes of objects, each object with the five nouns a
VLM gives for it (the paper's prompt) and its queries: the LERF-OVS / ScanNet category name
("category"), a descriptive phrase ("descriptive": colour, material, use) and a short sentence
("sentence": position, use); per scene queries for things absent from it ("absent"). An index is
built per scene and half from that half's objects only, and every query runs through
`extrinsplat.index.query` (the code users call). A query's answer is

  right      it holds one of the query's objects (its target, or one the set says is also fine),
  wrong      it holds an object that is neither (a wrong-object answer),
  empty      nothing matched.

Reported per half, rule and query kind: recall (answers holding the target / queries), precision
(right matched objects / matched objects), wrong-object rate (wrong answers / non-empty answers),
and for absent things the share answered with nothing. The relative rule's constants were chosen
on the calibration half only (`--grid` prints that search); the test half was written first and
frozen before any rule ran on it; the holdout half (four other scenes, other objects and words) was
written and frozen before the rule's second version ran on it, as an independent check.

    python benchmarks/query_calibration.py                     # the three halves, MiniLM, both rules
    python benchmarks/query_calibration.py --clip model.onnx   # and a CLIP text tower
    python benchmarks/query_calibration.py --write-docs        # rewrite its table in docs/encoders.md
    python benchmarks/query_calibration.py --timing            # 1,000 objects x 5 nouns, ms per query
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "benchmarks" / "data" / "queries"
DOC = REPO / "docs" / "encoders.md"
BEGIN, END = "<!-- query-rules:begin -->", "<!-- query-rules:end -->"
KINDS = ("category", "descriptive", "sentence", "absent")
HALVES = ("calibration", "test", "holdout")


def load_half(name: str) -> dict:
    """One half of the query set: {scene: {"objects": {id: {...}}, "absent": [...]}}."""
    return json.loads((DATA / f"{name}.json").read_text())["scenes"]


def tiny_groups(n_objects: int, per_object: int = 4):
    """ObjectGroups of n objects, each its own few Gaussians (the query needs no real geometry)."""
    from extrinsplat.grouping import ObjectGroups

    n = n_objects * per_object
    members = sp.csr_matrix((np.ones(n, bool), np.arange(n), np.arange(0, n + 1, per_object)), shape=(n_objects, n))
    areas = sp.csr_matrix(np.ones((n_objects, 1), np.int64))
    labels = np.arange(1, n_objects + 1, dtype=np.int32)
    return ObjectGroups(members, np.zeros(n_objects, np.int32), labels, areas, ("view0",), n)


def scene_index(scene: dict, encoder):
    """An index of a scene's objects with their nouns; returns (index, object names in row order)."""
    from extrinsplat.index import build_index

    names = list(scene["objects"])
    groups = tiny_groups(len(names))
    hyp = {oid: scene["objects"][name]["nouns"] for oid, name in zip(groups.object_ids, names)}
    return build_index(groups, hyp, encoder, allow_missing=True), names


def run_half(half: dict, encoder, **query_args) -> dict:
    """Per kind: counts of queries, right / wrong / empty answers and matched pairs."""
    from extrinsplat.index import query

    out = {k: dict(n=0, right=0, wrong=0, empty=0, pairs=0, right_pairs=0, misses=[]) for k in KINDS}
    for scene in half.values():
        index, names = scene_index(scene, encoder)
        items = [
            (k, t, {name} | set(o.get("also", ()))) for name, o in scene["objects"].items() for k, t in o["queries"]
        ]
        items += [("absent", t, set()) for t in scene["absent"]]
        answers = query(index, [t for _, t, _ in items], encoder, **query_args)
        for (kind, text, ok), sel in zip(items, answers):
            got = {names[int(o)] for o in sel.objects}
            target = {t for t in ok if t in names}
            c = out[kind]
            c["n"] += 1
            c["empty"] += not got
            c["pairs"] += len(got)
            c["right_pairs"] += len(got & target)
            right, wrong = bool(got & target), bool(got - target)
            c["right"] += right
            c["wrong"] += wrong
            if (kind == "absent" and got) or (kind != "absent" and (wrong or not right)):
                c["misses"].append(f"{text!r} -> {sorted(got) or 'nothing'}")
    return out


def figures(c: dict, kind: str) -> dict:
    if kind == "absent":
        return dict(n=c["n"], rejected=c["empty"] / c["n"])
    answered = c["n"] - c["empty"]
    return dict(
        n=c["n"],
        recall=c["right"] / c["n"],
        precision=c["right_pairs"] / c["pairs"] if c["pairs"] else 1.0,
        wrong=c["wrong"] / answered if answered else 0.0,
    )


def table(results: dict) -> list[str]:
    lines = [
        "| encoder | rule | half | category recall / wrong | descriptive recall / wrong | sentence recall / wrong "
        "| precision (all pairs) | absent rejected |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for (enc, rule, half), res in results.items():
        f = {k: figures(res[k], k) for k in KINDS}
        pairs = sum(res[k]["pairs"] for k in KINDS[:3])
        right = sum(res[k]["right_pairs"] for k in KINDS[:3])
        cells = [f"{f[k]['recall']:.3f} / {f[k]['wrong']:.3f} (n={f[k]['n']})" for k in KINDS[:3]]
        lines.append(
            f"| {enc} | {rule} | {half} | " + " | ".join(cells) + f" | {right / max(pairs, 1):.3f} | "
            f"{f['absent']['rejected']:.3f} (n={f['absent']['n']}) |"
        )
    return lines


def grid(encoder) -> None:
    """The search that chose the relative rule's constants, on the calibration half only."""
    from extrinsplat.index import rules

    half = load_half("calibration")
    best = []
    chosen = rules.CALIBRATED[encoder.name]
    for eta, weight, floor, runner, canon in itertools.product(
        (0.8, 0.85),
        (0.0, 0.3, 0.5, 0.6),
        np.arange(0.3, 0.56, 0.05),
        np.arange(0.0, 0.2, 0.02),
        np.arange(0.1, 0.4, 0.05),
    ):
        rules.CALIBRATED[encoder.name] = dataclasses.replace(
            chosen,
            eta=eta,
            centroid_weight=weight,
            floor=float(floor),
            runner_up_margin=float(runner),
            canonical_margin=float(canon),
        )
        res = run_half(half, encoder, rule="relative")
        f = {k: figures(res[k], k) for k in KINDS}
        recall = (res["descriptive"]["right"] + res["sentence"]["right"]) / (
            res["descriptive"]["n"] + res["sentence"]["n"]
        )
        wrong = max(f[k]["wrong"] for k in KINDS[:3])
        if f["absent"]["rejected"] >= 0.93 and wrong <= 0.04:
            best.append(
                (
                    round(recall, 3),
                    round(f["absent"]["rejected"], 3),
                    eta,
                    weight,
                    round(floor, 2),
                    round(runner, 2),
                    round(canon, 2),
                )
            )
    rules.CALIBRATED[encoder.name] = chosen
    for row in sorted(best, reverse=True)[:10]:
        recall, absent, eta, weight, floor, runner, canon = row
        print(
            f"recall {recall:.3f} absent {absent:.3f}  eta {eta:.2f} centroid {weight:.1f} floor {floor:.2f} "
            f"runner-up {runner:.2f} canonical {canon:.2f}"
        )


def timing(encoder, n_objects: int = 1000, repeats: int = 50) -> str:
    """Milliseconds per query (encoding included) over n_objects x 5 nouns."""
    from extrinsplat.index import build_index, query, rules

    words = [f"thing{i}" for i in range(n_objects)]
    groups = tiny_groups(n_objects)
    hyp = {
        oid: [f"{w} {s}" for s in ("box", "red box", "container", "object", "item")]
        for oid, w in zip(groups.object_ids, words)
    }
    index = build_index(groups, hyp, encoder, allow_missing=True)
    texts = ["a toy sitting on the bed", "brown paper sack", "door", "something to cut bread with"]
    query(index, texts[0], encoder)  # warm: model session, canonical phrases
    lines = []
    for text in texts:
        t0 = time.perf_counter()
        for _ in range(repeats):
            query(index, text, encoder)
        total = (time.perf_counter() - t0) / repeats * 1e3
        head = rules.head_phrase(text)
        batch = [text] + ([head] if head else []) + rules.landmark_phrases(text)
        t0 = time.perf_counter()
        for _ in range(repeats):
            encoder.encode(batch)
        encode = (time.perf_counter() - t0) / repeats * 1e3
        lines.append(f"  {text!r}: {total:.1f} ms per query, of which {encode:.1f} ms encoding the text")
    threads = os.environ.get("OPENBLAS_NUM_THREADS", "unset")
    head = f"{n_objects} objects x 5 nouns, {os.cpu_count()} CPUs visible, OPENBLAS_NUM_THREADS {threads}:"
    return "\n".join([head] + lines)


def write_docs(text: str) -> None:
    doc = DOC.read_text()
    if BEGIN not in doc or END not in doc:
        raise SystemExit(f"{DOC}: no {BEGIN} ... {END} section to replace")
    head, rest = doc.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    DOC.write_text(f"{head}{BEGIN}\n{text}\n{END}{tail}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clip", type=Path, help="a CLIP text-tower ONNX file: measure it too")
    ap.add_argument("--clip-merges", type=Path, help="its BPE merges file (default: beside the model)")
    ap.add_argument("--grid", action="store_true", help="print the calibration-half search of the relative rule")
    ap.add_argument("--timing", action="store_true", help="time one query over 1,000 objects x 5 nouns")
    ap.add_argument("--misses", action="store_true", help="list the queries each rule got wrong")
    ap.add_argument("--write-docs", action="store_true", help=f"replace the query-rule table of {DOC.name}")
    args = ap.parse_args(argv)
    from extrinsplat.semantics.encoders import ClipTextEncoder, MiniLMEncoder

    encoders = [MiniLMEncoder()]
    if args.clip:
        encoders.append(ClipTextEncoder(args.clip, merges_path=args.clip_merges))
    if args.grid:
        grid(encoders[0])
        return 0
    if args.timing:
        print(timing(encoders[0]))
        return 0
    results = {}
    for enc in encoders:
        label = "MiniLM" if isinstance(enc, MiniLMEncoder) else "CLIP"
        for rule in ("paper", "relative"):
            for half in HALVES:
                results[(label, rule, half)] = res = run_half(load_half(half), enc, rule=rule)
                if args.misses:
                    print(f"-- {label} {rule} {half}: " + "; ".join(m for k in KINDS for m in res[k]["misses"]))
    text = "\n".join(table(results))
    print(text)
    if args.write_docs:
        write_docs(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
