"""The prompted route on the real Snow Miku scene, scored against the hand-checked masks.

From one box in one training photo (never a held-out one), `select_by_prompt` selects the doll,
the wooden door and the bed; each selection is scored in the held-out photos that have a mask of
it (benchmarks/data/snowmiku_masks, the NVOS / SPIn-NeRF protocol of evaluation/views.py), for
the paper's rule and for the "clean" rule (masks.prompted.RULES), and variants: the clean rule
without its surface vote after the cut ("clean_no_surface": surface_tol, masks.surface), and that
one without its graph cut over the Gaussians' 3D neighbours ("clean_no_cut"; "clean_box": also
without its growth band; "clean_all_masks": also without its mask check; "clean_visible": with
min_visible 0.5; "clean_behind": with behind_tol 0.1). On "clean_no_surface": behind_tol 0.1
after the cut ("clean_cut_behind"); the 12 training photos that see the first selection from the
most different directions propagated into ("clean_spread": spread 12 of all training photos), the
same among the photos that see at least a quarter as many of its centres as the prompt photo
("clean_spread_visible", min_visible 0.25; with 16 or 8 photos "clean_spread16_visible",
"clean_spread8_visible"), the every-n-th photos and 4 more so chosen ("clean_spread_add"), and the
mask check on the pixels where the selection's share is at least 0.3 from one half
("clean_sure_check"). Each on the "tune" and "holdout" splits separately (or one of them,
--split), with the wall and CPU time of each selection.

    python benchmarks/bench_prompted.py [--data ../shared/data/snowmiku] [--rules paper,clean]
                                        [--propagate-every 7] [--split tune] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import extrinsplat as xs
from extrinsplat.evaluation.views import load_view_masks, score_views
from extrinsplat.masks.prompted import select_by_prompt

HERE = Path(__file__).resolve().parent
MASKS = HERE / "data" / "snowmiku_masks"
SIZE, HOLDOUT_EVERY = (248, 186), 8
# (object, training photo, box x0, y0, x1, y1 at 248x186)
PROMPTS = [
    ("doll", "20240212_003920", (56, 18, 190, 162)),
    ("door", "20240212_003937", (160, 0, 248, 186)),
    ("bed", "20240212_003920", (0, 112, 218, 186)),
]
# the clean rule without its graph cut (coherence): the clean rule before the cut joined it, the
# base of the variants measured then
_NO_CUT = {"rule": "paper", "visibility_tol": 0.1, "fill_holes": 0.05, "depth_tol": 0.1, "band": 1.0, "mask_check": 0.8}
# the clean rule without the surface vote (surface_tol): the clean rule before that vote joined
# it, the base of the variants measured with the cut
_CUT = {**_NO_CUT, "coherence": 0.3}
RULES = {
    "paper": {"rule": "paper"},
    "visibility": {"visibility_tol": 0.1},
    "clean": {"rule": "clean"},
    "clean_no_surface": _CUT,
    "clean_no_cut": _NO_CUT,
    # without the cut and with GrabCut kept to the rendered silhouette's box (no growth band)
    "clean_box": {k: v for k, v in _NO_CUT.items() if k != "band"},
    # without the cut and with every propagated mask kept (no mask check)
    "clean_all_masks": {k: v for k, v in _NO_CUT.items() if k != "mask_check"},
    # without the cut, propagating only into views that see half as many of the selection's
    # centres as the prompt view (min_visible)
    "clean_visible": {**_NO_CUT, "min_visible": 0.5},
    # without the cut, with the vote against members behind the object (behind_tol)
    "clean_behind": {**_NO_CUT, "behind_tol": 0.1},
    # with the cut, then the vote against members behind the object (behind_tol):
    # select_by_prompt votes after the cut, over the last round's views
    "clean_cut_behind": {**_CUT, "behind_tol": 0.1},
    # the clean rule, propagating into the 12 training photos (of all of them) that see the first
    # selection from the most different directions (spread) instead of every n-th photo
    "clean_spread": {**_CUT, "spread": 12},
    # the same, chosen among the photos that see at least a quarter as many of the first
    # selection's centres as the prompt photo (min_visible 0.25, which also gates every round)
    "clean_spread_visible": {**_CUT, "spread": 12, "min_visible": 0.25},
    # the clean rule, its mask check counting only the pixels where the selection's share is at
    # least 0.3 from one half (check_margin)
    "clean_sure_check": {**_CUT, "check_margin": 0.3},
    # the clean rule with min_visible 0.25, propagating into the every-n-th photos and 4 more of
    # all training photos, those that see the first selection from the directions they miss most
    "clean_spread_add": {**_CUT, "spread": 4, "spread_from": "training", "min_visible": 0.25},
    # clean_spread_visible with 16 or 8 photos
    "clean_spread16_visible": {**_CUT, "spread": 16, "min_visible": 0.25},
    "clean_spread8_visible": {**_CUT, "spread": 8, "min_visible": 0.25},
}


def load_scene(data: Path):
    """The trained scene and its cameras (in name order, at SIZE), or None (said) without one."""
    if not (data / "trained" / "point_cloud.ply").is_file():
        print(f"skipped: no scene in {data}", file=sys.stderr)
        return None
    g = xs.load_ply(data / "trained" / "point_cloud.ply")
    cams = sorted(xs.load_cameras(data / "sparse" / "0", images_dir=data / "images"), key=lambda c: c.name)
    return g, xs.scale_cameras(cams, SIZE)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, default=HERE.parents[1] / "shared" / "data" / "snowmiku")
    p.add_argument(
        "--rules",
        default="paper,clean",
        help="comma-separated: " + ", ".join(RULES),
    )
    p.add_argument(
        "--propagate-every",
        type=int,
        default=7,
        help="propagate into every n-th training photo from the fourth (default 7: 12 photos)",
    )
    p.add_argument("--objects", default="doll,door,bed")
    p.add_argument("--rounds", type=int, default=3, help="propagation rounds (default 3)")
    p.add_argument("--band", type=float, help="GrabCut's growth band past the silhouette's box (select_by_prompt)")
    p.add_argument("--min-visible", type=float, help="select_by_prompt's min_visible for every rule")
    p.add_argument("--min-jaccard", type=float, default=0.98, help="stop once a round changes less (default 0.98)")
    p.add_argument("--split", choices=("tune", "holdout"), help="score only the masks of this split")
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    scene = load_scene(args.data)
    if scene is None:
        return 2
    g, cams = scene
    names = [c.name for c in cams]
    heldout = set(range(0, len(cams), HOLDOUT_EVERY))
    # every n-th of the training photos (held-out ones never enter); n = 7 gives photos 4, 12, ..., 92
    training = [v for v in range(len(cams)) if v not in heldout]
    propagate = training[3 :: args.propagate_every]
    report = {}
    for obj, view, box in PROMPTS:
        if obj not in args.objects.split(","):
            continue
        assert names.index(view) not in heldout
        masks = load_view_masks(MASKS, obj, split=args.split)
        for rule in args.rules.split(","):
            options = dict(RULES[rule]) if args.band is None else {**RULES[rule], "band": args.band}
            if options.get("spread_from") == "training":
                options["spread_from"] = training
            if args.min_visible is not None:
                options["min_visible"] = args.min_visible
            t0, c0 = time.perf_counter(), time.process_time()
            sel = select_by_prompt(
                g,
                cams,
                None,
                view,
                box=box,
                views=training if "spread" in options and "spread_from" not in options else propagate,
                rounds=args.rounds,
                min_jaccard=args.min_jaccard,
                **options,
            )
            seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
            s = score_views(g, cams, sel.gaussians, masks)
            row = {
                "seconds": round(seconds, 1),
                "cpu_seconds": round(cpu, 1),
                "gaussians": len(sel.gaussians),
                "views_used": [names[v] for v in sel.views],
                **s.summary(),
            }
            row.update(
                {
                    f"{k}_miou": round(s.subset(k).miou, 4) if args.split in (None, k) else float("nan")
                    for k in ("tune", "holdout")
                }
            )
            report[f"{obj}/{rule}"] = row
            print(
                f"{obj:5s} {rule:10s} mIoU {row['miou']:.3f} (tune {row['tune_miou']:.3f}, holdout "
                f"{row['holdout_miou']:.3f}) min {row['min_iou']:.3f} mAcc {row['macc']:.3f} "
                f"{row['gaussians']:,} Gaussians {seconds:.0f} s ({cpu:.0f} s CPU)",
                flush=True,
            )
    if args.json:
        args.json.write_text(json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
