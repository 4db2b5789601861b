"""Ground-truth benchmark of object grouping (the paper's appendix, on known truth).

A synthetic scene with known per-Gaussian labels at three levels (objects, parts, sub-parts)
is seen by 64 orbit views; masks are rendered from the true labels, clean or degraded; every
object is grouped by `group_objects`, and each group G_o is compared with the true Gaussians of
its label:

    IoU           |G_o & T_o| / |G_o | T_o| over all Gaussians
    visible IoU   the same over the Gaussians visible in at least one view used
    boundary IoU  the same over the faint boundary Gaussians only (opacity <= 0.1, the halo and
                  seams of each object, where the neutral-point rule acts)

Means are over the objects that have a truth (labels made up by a split have none); a truth
with no Gaussian in the set compared (no boundary Gaussians, none visible) and no group
member there is left out of that mean rather than scored 1. Truths that no mask ever showed
get no group: each row says how many truths of each level were grouped. The tables:
mask quality (clean and each degradation), the neutral-point ablation (off / entropy / opacity
/ both), the (tau_h, tau_alpha) grid, and sparse masks (every 2nd ... 32nd view).

    python benchmarks/grouping_truth.py                      # prints the tables
    python benchmarks/grouping_truth.py --write docs/grouping_truth.md
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from extrinsplat import group_objects
from extrinsplat.io.files import write_atomically
from extrinsplat.testing.synthetic import Degradations, make_scene, render_all_label_images

LEVEL_NAMES = ("objects", "parts", "sub-parts")
DEGRADATIONS = {
    "clean": None,
    "boundary jitter 2 px": Degradations(boundary_jitter_px=2),
    "dropped masks 30 %": Degradations(drop_prob=0.3),
    "splits 20 %": Degradations(split_prob=0.2),
    "merges 20 %": Degradations(merge_prob=0.2),
    "id switches 10 %": Degradations(switch_prob=0.1),
    "dropped views 20 %": Degradations(drop_view_prob=0.2),
    "all of the above": Degradations(
        boundary_jitter_px=2, drop_prob=0.3, split_prob=0.2, merge_prob=0.2, switch_prob=0.1, drop_view_prob=0.2
    ),
}
NEUTRAL = ("off", "entropy", "opacity", "both")
TAU_H = (0.5, 0.7, 0.8, 0.9, 0.95)
TAU_ALPHA = (0.05, 0.1, 0.2, 0.5)
STRIDES = (1, 2, 4, 8, 16, 32)


def scene_for_benchmark(seed: int = 0):
    return make_scene(n_objects=8, gaussians_per_object=2500, n_views=64, width=192, height=144, seed=seed, levels=3)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """|a & b| / |a | b| of two bool masks; NaN when both are empty (nothing to score)."""
    union = np.count_nonzero(a | b)
    return np.count_nonzero(a & b) / union if union else np.nan


def scores(scene, groups) -> dict[int, dict[str, float]]:
    """Per level: mean IoU, visible IoU and boundary IoU over the objects with a truth (each
    mean over the objects where it is defined), and how many of the level's truths got a group."""
    seen, boundary = groups.diagnostics["seen"], scene.boundary
    out = {}
    for level in range(scene.n_levels):
        rows = [o for o in groups.objects_at(level) if int(groups.labels[o]) in scene.names[level]]
        per = []
        for o in rows:
            truth = scene.labels[level] == groups.labels[o]
            found = np.zeros(len(truth), bool)
            found[groups.gaussians(o)] = True
            per.append((iou(found, truth), iou(found[seen], truth[seen]), iou(found[boundary], truth[boundary])))
        m = _nanmean_columns(np.array(per, dtype=float).reshape(-1, 3))
        out[level] = dict(iou=m[0], visible=m[1], boundary=m[2], objects=len(rows), truths=len(scene.names[level]))
    return out


def _nanmean_columns(values: np.ndarray) -> np.ndarray:
    """Column means (3,) of values (n, 3) over their non-NaN entries; NaN for a column with none."""
    counts = np.count_nonzero(~np.isnan(values), axis=0)
    sums = np.nansum(values, axis=0)
    return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def table(title: str, rows: dict[str, dict], note: str = "") -> str:
    levels = sorted(next(iter(rows.values())))
    head = "| | " + " | ".join(f"{LEVEL_NAMES[lv]} IoU / visible / boundary" for lv in levels) + " | truths grouped |"
    rule = "|---" * (len(levels) + 2) + "|"
    lines = [f"### {title}", "", note, "", head, rule] if note else [f"### {title}", "", head, rule]
    for name, s in rows.items():
        cells = [f"{s[lv]['iou']:.3f} / {s[lv]['visible']:.3f} / {s[lv]['boundary']:.3f}" for lv in levels]
        grouped = ", ".join(f"{s[lv]['objects']}/{s[lv]['truths']}" for lv in levels)
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {grouped} |")
    return "\n".join(lines) + "\n"


def grid_table(values: dict[tuple, dict]) -> str:
    """Mean IoU over the three levels for each (tau_h, tau_alpha)."""
    lines = [
        "### Neutral-point thresholds (both tests), all degradations",
        "",
        "Mean over the three levels of the mean object IoU; rows tau_h, columns tau_alpha.",
        "",
        "| tau_h \\ tau_alpha | " + " | ".join(str(a) for a in TAU_ALPHA) + " |",
        "|---" * (len(TAU_ALPHA) + 1) + "|",
    ]
    for h in TAU_H:
        cells = [f"{np.mean([values[(h, a)][lv]['iou'] for lv in values[(h, a)]]):.4f}" for a in TAU_ALPHA]
        lines.append(f"| {h} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def run(seed: int = 0) -> str:
    t_start = time.perf_counter()
    scene = scene_for_benchmark(seed)
    g, cams = scene.gaussians, scene.cameras
    masks = {
        name: np.stack(list(render_all_label_images(scene, degrade=d, seed=seed))) for name, d in DEGRADATIONS.items()
    }
    quality = {name: scores(scene, group_objects(g, cams, m)) for name, m in masks.items()}
    print(table("Mask quality", quality))
    worst = masks["all of the above"]
    ablation = {}
    for mode in NEUTRAL:
        for name in ("clean", "all of the above"):
            ablation[f"{mode}, {name}"] = scores(scene, group_objects(g, cams, masks[name], neutral=mode))
    print(table("Neutral-point ablation", ablation))
    grid = {
        (h, a): scores(scene, group_objects(g, cams, worst, tau_h=h, tau_alpha=a)) for h in TAU_H for a in TAU_ALPHA
    }
    print(grid_table(grid))
    sparse = {
        f"1/{s} of the views ({len(range(0, len(cams), s))})": scores(
            scene, group_objects(g, cams, masks["clean"], views=s)
        )
        for s in STRIDES
    }
    print(table("Sparse masks (clean)", sparse))
    seconds = time.perf_counter() - t_start
    n_boundary = int(scene.boundary.sum())
    header = f"""# Grouping against known truth

Regenerate with `python benchmarks/grouping_truth.py --write docs/grouping_truth.md` (about
{seconds / 60:.0f} minutes on a 2-core machine). Scene: `make_scene(n_objects=8,
gaussians_per_object=2500, n_views=64, width=192, height=144, seed={seed}, levels=3)`:
{len(g):,} Gaussians ({n_boundary:,} faint boundary ones), {scene.n_levels} levels with
{", ".join(f"{len(scene.names[lv])} {LEVEL_NAMES[lv]}" for lv in range(scene.n_levels))}, 64 views.
Masks are the true labels rendered into each view (a pixel takes the label with the largest
T*alpha when that weight is at least 0.5), then degraded as named (`extrinsplat.testing.synthetic.Degradations`,
seeded). Each cell is IoU / visible IoU / boundary IoU, each a mean over the objects of that
level that have a truth and a group; default tau_h = 0.9, tau_alpha = 0.1, neutral = both. A
truth with no Gaussian in the set compared and no group member there (many sub-parts have no
boundary Gaussians) is left out of that mean instead of scoring 1. Truths that no mask showed
(bottom faces, parts hidden in every view) get no group and are in no mean: the last column
gives, per level, how many truths got a group.

The boundary Gaussians carry the label of the object surface they were copied from, so the
truth counts them as members: removing them as neutral points costs boundary IoU by
construction, and the ablation shows by how much, against what it gains elsewhere.

"""
    return header + "\n".join(
        [
            table("Mask quality", quality),
            table("Neutral-point ablation", ablation),
            grid_table(grid),
            table("Sparse masks (clean)", sparse),
        ]
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", help="write the tables as Markdown to this file (replaced atomically)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    text = run(args.seed)
    if args.write:
        write_atomically(Path(args.write), lambda f: f.write(text.encode()), overwrite=True)
        print(f"wrote {args.write}")


if __name__ == "__main__":
    main()
