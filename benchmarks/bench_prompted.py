"""The prompted route on the real Snow Miku scene, scored against the hand-checked masks.

From one box in one training photo (never a held-out one), `select_by_prompt` selects the doll,
the wooden door and the bed; each selection is scored in the held-out photos that have a mask of
it (benchmarks/data/snowmiku_masks, the NVOS / SPIn-NeRF protocol of evaluation/views.py), for
the paper's rule and for the "clean" rule (masks.prompted.RULES), and variants of the clean rule
without its graph cut over the Gaussians' 3D neighbours ("clean_no_cut"; "clean_box": also without
its growth band; "clean_all_masks": also without its mask check; "clean_visible": with
min_visible 0.5; "clean_behind": with behind_tol 0.1) and of the clean rule with behind_tol 0.1
after its cut ("clean_cut_behind") or with surface_tol 3 after it ("clean_surface"), on the "tune"
and "holdout" splits separately, with the wall and CPU time of each selection.

    python benchmarks/bench_prompted.py [--data ../shared/data/snowmiku] [--rules paper,clean]
                                        [--propagate-every 7] [--json out.json]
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
RULES = {
    "paper": {"rule": "paper"},
    "visibility": {"visibility_tol": 0.1},
    "clean": {"rule": "clean"},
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
    # the clean rule, cut included, then the vote against members behind the object (behind_tol):
    # select_by_prompt votes after the cut, over the last round's views
    "clean_cut_behind": {"rule": "clean", "behind_tol": 0.1},
    # the clean rule, cut included, then the vote of the object's own surface and silhouettes
    # (surface_tol 3: masks.surface.hidden_outliers), over the last round's views
    "clean_surface": {"rule": "clean", "surface_tol": 3.0},
}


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
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    if not (args.data / "trained" / "point_cloud.ply").is_file():
        print(f"skipped: no scene in {args.data}", file=sys.stderr)
        return 2
    g = xs.load_ply(args.data / "trained" / "point_cloud.ply")
    cams = sorted(xs.load_cameras(args.data / "sparse" / "0", images_dir=args.data / "images"), key=lambda c: c.name)
    cams = xs.scale_cameras(cams, SIZE)
    names = [c.name for c in cams]
    heldout = set(range(0, len(cams), HOLDOUT_EVERY))
    # every n-th of the training photos (held-out ones never enter); n = 7 gives photos 4, 12, ..., 92
    propagate = [v for v in range(len(cams)) if v not in heldout][3 :: args.propagate_every]
    report = {}
    for obj, view, box in PROMPTS:
        if obj not in args.objects.split(","):
            continue
        assert names.index(view) not in heldout
        masks = load_view_masks(MASKS, obj)
        for rule in args.rules.split(","):
            options = dict(RULES[rule]) if args.band is None else {**RULES[rule], "band": args.band}
            if args.min_visible is not None:
                options["min_visible"] = args.min_visible
            t0, c0 = time.perf_counter(), time.process_time()
            sel = select_by_prompt(
                g,
                cams,
                None,
                view,
                box=box,
                views=propagate,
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
                **s.summary(),
            }
            row.update(tune_miou=round(s.subset("tune").miou, 4), holdout_miou=round(s.subset("holdout").miou, 4))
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
