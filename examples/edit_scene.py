"""Edit a scene by text: remove, recolour or move what a query selects; new PLYs and before/after renders.

    python examples/edit_scene.py                 # synthetic scene: remove "mug", recolour "chair", move "lamp"
    python examples/edit_scene.py --index garden_idx --remove "vase" --recolor "sofa" --color 0.9 0.1 0.1
    python examples/edit_scene.py --index garden_idx --translate "coffee table" --offset 0 0.3 0 --view DSC01234

--index is the output folder of `extrinsplat build`; without it a small synthetic scene's index
is built into OUT/index (as examples/query_scene.py does: ground-truth masks and nouns). Each
edit selects with a text query (the union of the matching objects' Gaussians, see
query_scene.py) and writes, into OUT:

    removed.ply / recolored.ply / translated.ply   the scene with that one edit (INRIA PLY
                                                   layout: opens in SuperSplat, SIBR, ...)
    edited.ply                                     all the edits together (recolour, move,
                                                   then remove: removing renumbers the ids)
    <edit>.png                                     before | after, rendered in one view
    edits.json                                     what each edit selected and changed

The printed check: of the pixels an edit changed (by more than 0.05 in a channel), the share
that lies where the selection is seen (its silhouette rendered alone, before or after the
edit); near 1 means the edit touched the object and nothing else. The default offset of
--translate is the selection's width along world x (5th to 95th percentile of its means).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

import extrinsplat as xs
from extrinsplat import edit
from extrinsplat.build import PipelineError
from extrinsplat.io.files import save_png, write_atomically
from extrinsplat.viz import side_by_side

sys.path.insert(0, str(Path(__file__).resolve().parent))
from query_scene import add_synthetic_options, open_index, prepare_out

SYNTHETIC_EDITS = {"remove": "mug", "recolor": "chair", "translate": "lamp"}
PLY_NAMES = {"remove": "removed.ply", "recolor": "recolored.ply", "translate": "translated.ply"}
CHANGED = 0.05  # a pixel changed when a channel moved by more than this (colours in [0, 1])


def select(built, text: str, args) -> tuple[np.ndarray, object]:
    """(selected Gaussian ids, the query's Selection); ValueError when nothing matches."""
    sel = xs.query(built.index, text, built.encoder, threshold=args.threshold, top_k=args.top_k)
    if not len(sel):
        best = xs.query(built.index, text, built.encoder, top_k=1)
        hint = f" (best: {best.nouns[0]!r} {best.scores[0]:.3f}; try --threshold or --top-k 1)" if len(best) else ""
        raise ValueError(f"{text!r} matches no object{hint}")
    return sel.gaussians, sel


def edit_view(built, sel, spec: str | None) -> int:
    """The camera to render: --view (index or name), else the best object's largest-mask view."""
    names = [c.name for c in built.scene.cameras]
    if spec is not None:
        if spec in names:
            return names.index(spec)
        if spec.isdigit() and int(spec) < len(names):
            return int(spec)
        raise ValueError(f"--view: no camera named or numbered {spec!r} ({len(names)} cameras, e.g. {names[0]!r})")
    key = built.index.key_views[int(sel.objects[0])]
    return names.index(key[0]) if key and key[0] in names else 0


def default_offset(g: xs.Gaussians, ids: np.ndarray) -> np.ndarray:
    """(3,) one selection width along world x: the 5th-95th percentile span of its means."""
    lo, hi = np.percentile(g.means[ids, 0], [5, 95])
    return np.array([max(float(hi - lo), 1e-3), 0.0, 0.0])


def change_check(before: np.ndarray, after: np.ndarray, where: np.ndarray) -> tuple[int, float]:
    """(pixels changed by more than CHANGED, the share of them inside `where` (H, W) bool)."""
    changed = np.abs(after - before).max(axis=2) > CHANGED
    n = int(changed.sum())
    return n, float((changed & where).sum() / n) if n else 1.0


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--index", type=Path, help="output folder of `extrinsplat build` (default: build a synthetic one)")
    p.add_argument("--out", type=Path, default=Path("out/edit_scene"), help="output folder (default: %(default)s)")
    p.add_argument("--overwrite", action="store_true", help="write into a non-empty --out")
    p.add_argument("--remove", metavar="TEXT", help="remove what this query selects")
    p.add_argument("--recolor", metavar="TEXT", help="recolour what this query selects to --color")
    p.add_argument("--translate", metavar="TEXT", help="move what this query selects by --offset")
    p.add_argument(
        "--color",
        type=float,
        nargs=3,
        default=(0.9, 0.1, 0.1),
        metavar=("R", "G", "B"),
        help="colour of --recolor in [0, 1] (default: red)",
    )
    p.add_argument(
        "--keep-view-dependent", action="store_true", help="--recolor keeps the highlights (SH degrees >= 1)"
    )
    p.add_argument(
        "--offset",
        type=float,
        nargs=3,
        metavar=("X", "Y", "Z"),
        help="world offset of --translate (default: the selection's width along x)",
    )
    p.add_argument("--threshold", type=float, help="cosine threshold of the queries (default: the encoder's)")
    p.add_argument("--top-k", type=int, help="keep the k best objects of each query")
    p.add_argument(
        "--view", help="camera (index or name) for the before/after renders (default: the object's key view)"
    )
    add_synthetic_options(p)
    args = p.parse_args(argv)
    if args.index is not None and not (args.remove or args.recolor or args.translate):
        p.error("give at least one of --remove, --recolor, --translate (a query text each)")
    if not all(0.0 <= c <= 1.0 for c in args.color):
        p.error("--color values must be in [0, 1]")
    if args.top_k is not None and args.top_k < 1:
        p.error("--top-k must be >= 1")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    out: Path = args.out
    problem = prepare_out(out, args.overwrite)
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    texts = {op: getattr(args, op) for op in SYNTHETIC_EDITS if getattr(args, op)}
    if args.index is None and not texts:
        texts = dict(SYNTHETIC_EDITS)
    try:
        built = open_index(args, out)
        scene = built.scene
        g = scene.gaussians
        combined, report = g, {}
        for op in ("recolor", "translate", "remove"):  # remove last: it renumbers the Gaussians
            if op not in texts:
                continue
            ids, sel = select(built, texts[op], args)
            cam = scene.cameras[edit_view(built, sel, args.view)]
            if op == "remove":
                edited, what = edit.remove(g, ids), "removed"
                combined = edit.remove(combined, ids)
            elif op == "recolor":
                edited = edit.recolor(g, ids, args.color, keep_view_dependent=args.keep_view_dependent)
                combined = edit.recolor(combined, ids, args.color, keep_view_dependent=args.keep_view_dependent)
                what = f"recoloured to {tuple(args.color)}"
            else:
                offset = np.asarray(args.offset if args.offset is not None else default_offset(g, ids), float)
                edited, combined = edit.translate(g, ids, offset), edit.translate(combined, ids, offset)
                what = f"moved by {np.round(offset, 4).tolist()}"
            ply = out / PLY_NAMES[op]
            xs.save_ply(ply, edited, overwrite=True)
            before = np.clip(xs.render(g, cam).rgb, 0, 1)
            after = np.clip(xs.render(edited, cam).rgb, 0, 1)
            where = xs.render(edit.keep(g, ids), cam).alpha >= 0.1  # the selection's silhouette
            if op == "translate":
                where |= xs.render(edit.keep(edited, ids), cam).alpha >= 0.1
            n_changed, share = change_check(before, after, where)
            save_png(out / f"{op}.png", side_by_side([before, after]), overwrite=True)
            print(
                f"{op} {texts[op]!r}: {', '.join(sel.object_ids)} ({len(ids):,} of {len(g):,} Gaussians) "
                f"{what} -> {ply}"
            )
            print(
                f"  {cam.name}: {n_changed:,} pixels changed, {share:.1%} of them where the selection is; "
                f"before | after in {out / f'{op}.png'}"
            )
            report[op] = {
                "text": texts[op],
                "objects": list(sel.object_ids),
                "n_gaussians": len(ids),
                "view": cam.name,
                "ply": str(ply),
                "changed_pixels": n_changed,
                "changed_share_on_selection": round(share, 4),
            }
        xs.save_ply(out / "edited.ply", combined, overwrite=True)
        print(f"all edits together: {out / 'edited.ply'} ({len(combined):,} Gaussians)")
    except (PipelineError, ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    data = json.dumps(report, indent=1).encode()
    write_atomically(out / "edits.json", lambda f: f.write(data), overwrite=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
