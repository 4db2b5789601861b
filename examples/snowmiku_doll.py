"""The plush doll of the real Snow Miku scene, from one box to a query and an edited PLY.

The scene (`../shared/data/snowmiku/trained/point_cloud.ply`, 105,308 Gaussians) was trained at
248x186 on 84 of the 97 photos; every 8th photo in file-name order (13 views) was held out. At
that resolution this script

1. draws a box around the doll in one training photo and selects its Gaussians
   (masks.prompted.select_by_prompt with OpenCV's GrabCut and the "clean" rule, --rule;
   propagated into 12 other training photos, never a held-out one);
2. lifts the selection's masks into an object group (group_objects: the group the index stores,
   with the views where its mask is largest);
3. gives the group its nouns: typed on the command line (--nouns, the default), or asked of a
   VLM (--vlm-url / --vlm-model, or EXTRINSPLAT_VLM_* in the environment) shown the group's key
   views with the green outline (answers cached in OUT/vlm_cache);
4. builds the index with the MiniLM encoder (OUT/index.npz) and runs a query that should match
   ("doll") and one that should not ("door");
5. renders the selection in the held-out photos, measures, in five of them, how much of the
   selection's rendered weight falls inside a box drawn around the doll by eye, and scores it
   against the hand-checked masks of all 13 (benchmarks/data/snowmiku_masks);
6. writes the scene with the doll and its remnants removed (OUT/snowmiku_no_doll.ply), the same
   with the hole filled (edit.fill_hole, reference views from the training photos only;
   OUT/snowmiku_filled.ply) and the doll alone (OUT/snowmiku_doll.ply), renders the removal and
   measures its ghost in the held-out photos against the hand-checked masks.

    python examples/snowmiku_doll.py                                     # into out/snowmiku_doll
    python examples/snowmiku_doll.py --nouns "plush toy,stuffed doll,doll" --out out/doll2
    python examples/snowmiku_doll.py --vlm-url http://localhost:11434/v1 --vlm-model qwen2.5vl:7b
    python examples/snowmiku_doll.py --figures docs/images --overwrite   # redraw the docs' pictures

Pictures (OUT/snowmiku_doll_*.png, and in --figures when given): prompt, keyviews, heldout,
removed (before, the selection removed, with its remnants, the hole filled). OUT/summary.json
holds every figure printed. About half a minute on 2 idle CPU cores; see
docs/snowmiku_doll.md for the pictures and the measured numbers.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import scipy.sparse as sp
from PIL import Image, ImageDraw

import extrinsplat as xs
from extrinsplat import edit
from extrinsplat.evaluation.views import load_view_masks, score_views
from extrinsplat.grouping import ObjectGroups
from extrinsplat.grouping.refine import remnants
from extrinsplat.io.files import save_png, to_uint8, write_atomically
from extrinsplat.masks.prompted import RULES, load_view_image, select_by_prompt, selection_alpha
from extrinsplat.semantics import (
    MiniLMEncoder,
    VLMError,
    ask_hypotheses,
    key_view_images,
    save_hypotheses,
    vlm_from_env,
)
from extrinsplat.viz import side_by_side, stack_rows

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / "shared" / "data" / "snowmiku"
MASKS = REPO / "benchmarks" / "data" / "snowmiku_masks"

SIZE = (248, 186)  # the training resolution (1/4 of the 990x742 photos)
HOLDOUT_EVERY = 8  # INRIA --eval, llffhold = 8: indices 0, 8, ..., 96 are held out
PROMPT_VIEW = "20240212_003920"  # a training photo (index 1) ...
PROMPT_BOX = (56, 18, 190, 162)  # ... and a box around the doll in it, (x0, y0, x1, y1) pixels
# Held-out photos and boxes around the doll drawn by eye at 248x186 (x0, y0, x1, y1). The last
# three are those of docs/masks_association.md, so the figures can be compared.
CHECK_BOXES = {
    "20240212_003919": (60, 30, 194, 157),
    "20240212_004107": (78, 29, 209, 159),
    "20240212_003927": (84, 0, 180, 170),
    "20240212_004053": (96, 8, 232, 166),
    "20240212_004121": (80, 15, 178, 175),
}
REMOVED_VIEWS = ("20240212_003919", "20240212_004121")  # held-out views of the removal picture
DEFAULT_NOUNS = "plush doll,snow miku,doll,toy,figure"
FIGURES = ("prompt", "keyviews", "heldout", "removed")
GHOST_KEYS = (
    "outside_max",
    "outside_mean",
    "outside_psnr",
    "outside_changed",
    "contour_jump",
    "hole_contrast",
    "hole_texture",
)
YELLOW, RED = (255, 230, 0), np.array([1.0, 0.0, 0.3])


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the snowmiku folder (default: %(default)s)")
    p.add_argument("--out", type=Path, default=Path("out/snowmiku_doll"), help="output folder (default: %(default)s)")
    p.add_argument(
        "--figures", type=Path, help="also write the snowmiku_doll_*.png pictures into this folder (e.g. docs/images)"
    )
    p.add_argument(
        "--overwrite", action="store_true", help="write into a non-empty --out, replace pictures in --figures"
    )
    p.add_argument(
        "--nouns", help=f"comma-separated nouns for the doll (default, when no VLM is configured: {DEFAULT_NOUNS!r})"
    )
    p.add_argument("--vlm-url", help="base URL of an OpenAI-compatible server (Ollama: http://localhost:11434/v1)")
    p.add_argument("--vlm-model", help="model name the server knows (asks the VLM instead of --nouns)")
    p.add_argument("--vlm-api", choices=("openai", "gemini", "ollama"), help="API of --vlm-url (default: openai)")
    p.add_argument("--queries", default="doll,door", help="comma-separated query texts (default: %(default)s)")
    p.add_argument(
        "--rounds", type=int, default=3, help="propagation rounds of the prompted selection (default: %(default)s)"
    )
    p.add_argument(
        "--propagate-every",
        type=int,
        default=7,
        help="propagate into every n-th training photo from the fourth (default: %(default)s: 12 photos)",
    )
    p.add_argument(
        "--rule",
        choices=tuple(RULES),
        default="clean",
        help="the prompted selection's rule (masks.prompted.RULES; default: %(default)s, paper: the paper's alone)",
    )
    p.add_argument(
        "--heldout", type=int, default=13, help="how many held-out views to render (default: all %(default)s)"
    )
    args = p.parse_args(argv)
    if args.rounds < 0 or args.propagate_every < 1 or args.heldout < 0:
        p.error("--rounds and --heldout must be >= 0, --propagate-every >= 1")
    if args.nouns is not None and (args.vlm_url or args.vlm_model):
        p.error("give --nouns or a VLM (--vlm-url / --vlm-model), not both")
    if (args.vlm_url or args.vlm_api) and not args.vlm_model:
        p.error("--vlm-model is required with --vlm-url / --vlm-api")
    return args


def check_output(args) -> str | None:
    """An error message when writing would replace what is there without --overwrite."""
    out: Path = args.out
    if out.exists() and not out.is_dir():
        return f"{out} exists and is not a folder"
    if out.is_dir() and any(out.iterdir()) and not args.overwrite:
        return f"{out} is not empty; pass --overwrite or choose another --out"
    if args.figures is not None and not args.overwrite:
        there = [
            str(args.figures / f"snowmiku_doll_{n}.png")
            for n in FIGURES
            if (args.figures / f"snowmiku_doll_{n}.png").exists()
        ]
        if there:
            return f"{', '.join(there)} exist; pass --overwrite to replace them"
    return None


def load_scene(data: Path) -> tuple[xs.Gaussians, list[xs.Camera]]:
    """The trained Gaussians and the 97 cameras, sorted by file name, scaled to SIZE."""
    g = xs.load_ply(data / "trained" / "point_cloud.ply")
    cams = xs.scale_cameras(
        sorted(xs.load_cameras(data / "sparse" / "0", images_dir=data / "images"), key=lambda c: c.name), SIZE
    )
    return g, cams


def configured_vlm(args):
    """The VLM the options (or else the environment) describe, or None."""
    if args.vlm_model:
        from extrinsplat.semantics import GeminiVLM, OllamaVLM, OpenAICompatibleVLM

        client = {"openai": OpenAICompatibleVLM, "gemini": GeminiVLM, "ollama": OllamaVLM}[args.vlm_api or "openai"]
        return client(model=args.vlm_model, base_url=args.vlm_url)
    return None if args.nouns is not None else vlm_from_env()


def box_scores(share: np.ndarray, box) -> tuple[float, float]:
    """(share of the selection's rendered weight inside the box, share of the box's pixels it
    covers at >= 0.5), from the selection's per-pixel share (H, W)."""
    x0, y0, x1, y1 = box
    inside = np.zeros(share.shape, bool)
    inside[y0:y1, x0:x1] = True
    return float(share[inside].sum() / max(share.sum(), 1e-12)), float((share[inside] >= 0.5).mean())


def tinted(photo: np.ndarray, share: np.ndarray) -> np.ndarray:
    """The photo (H, W, 3) in [0, 1] with the selection's share (H, W) painted red."""
    a = 0.6 * share[..., None]
    return photo * (1 - a) + RED * a


def with_box(image: np.ndarray, box, label: str | None = None) -> np.ndarray:
    """A copy of a float image with the box outlined in yellow and an optional caption."""
    im = Image.fromarray(to_uint8(image))
    draw = ImageDraw.Draw(im)
    if box is not None:
        draw.rectangle([box[0], box[1], box[2] - 1, box[3] - 1], outline=YELLOW)
    if label:
        draw.text((3, 2), label, fill=(255, 255, 255))
    return np.asarray(im).astype(np.float32) / 255


def ghost_scores(render: np.ndarray, reference: np.ndarray, mask: np.ndarray, margin: int = 3) -> dict:
    """How much a removal shows in one view, against the object's mask (H, W) bool.

    outside_*: the render (H, W, 3) against the reference render (the scene without the object)
    outside the mask dilated by `margin` px (max and mean absolute difference, PSNR);
    contour_jump: the mean absolute colour difference over the pixel pairs 2 px apart (along
    the rows and columns) that straddle the mask's contour; hole_contrast: the mean absolute
    difference between the mean colours inside the mask and in a ring 3-6 px outside it;
    outside_changed: the share of the pixels outside the dilated mask whose colour (mean over RGB)
    changed by more than 0.05; hole_texture: the texture inside the mask (eroded by 3 px) against
    that in a ring 4-12 px outside it, as the ratio of the median absolute band-pass (grey, Gaussian
    blur sigma 1 px minus sigma 3 px) of the two: about 1 where the hole has its surroundings'
    grain, well below 1 for a smooth patch.
    """
    u8 = mask.astype(np.uint8)
    outside = ~cv2.dilate(u8, np.ones((2 * margin + 1,) * 2, np.uint8)).astype(bool)
    diff = np.abs(render - reference)[outside]
    mse = float((diff**2).mean())
    h, w = mask.shape
    ys, xs = np.nonzero(mask)
    jumps = []
    for dy, dx in ((2, 0), (-2, 0), (0, 2), (0, -2)):
        qy, qx = ys + dy, xs + dx
        ok = (qy >= 0) & (qy < h) & (qx >= 0) & (qx < w)
        ok[ok] = ~mask[qy[ok], qx[ok]]
        jumps.append(np.abs(render[ys[ok], xs[ok]] - render[qy[ok], qx[ok]]).mean(axis=1))
    ring = cv2.dilate(u8, np.ones((13, 13), np.uint8)).astype(bool) & ~cv2.dilate(u8, np.ones((5, 5), np.uint8)).astype(
        bool
    )
    grey = render.mean(axis=2)
    band = np.abs(cv2.GaussianBlur(grey, (0, 0), 1.0) - cv2.GaussianBlur(grey, (0, 0), 3.0))
    inner = cv2.erode(u8, np.ones((7, 7), np.uint8)).astype(bool)
    around = cv2.dilate(u8, np.ones((25, 25), np.uint8)).astype(bool) & ~cv2.dilate(
        u8, np.ones((7, 7), np.uint8)
    ).astype(bool)
    texture = float(np.median(band[inner]) / max(np.median(band[around]), 1e-9)) if inner.any() else None
    return {
        "outside_max": round(float(diff.max()), 4),
        "outside_mean": round(float(diff.mean()), 5),
        "outside_psnr": round(float(10 * np.log10(1 / mse)), 2) if mse > 0 else None,
        "outside_changed": round(float((diff.mean(axis=1) > 0.05).mean()), 5),
        "contour_jump": round(float(np.concatenate(jumps).mean()), 4),
        "hole_contrast": round(float(np.abs(render[mask].mean(axis=0) - render[ring].mean(axis=0)).mean()), 4),
        "hole_texture": None if texture is None else round(texture, 3),
    }


def ask_nouns(vlm, groups, images, labels, out: Path) -> list[str]:
    """The doll's nouns from a VLM shown its key views (green outline), answers cached."""
    views = key_view_images(groups, images, labels, 3, encode="jpeg")
    print(f"hypotheses: asking {vlm!r} about the doll's {len(views['L0_1'])} key views")
    answer = ask_hypotheses(groups, vlm, views, 5, cache=out / "vlm_cache", max_workers=1)
    if answer.failures:
        raise VLMError(f"the VLM gave no usable nouns: {answer.failures[0].error}")
    return answer.hypotheses["L0_1"]


def main(argv=None) -> int:
    args = parse_args(argv)
    ply = args.data / "trained" / "point_cloud.ply"
    if not ply.is_file() or not (args.data / "sparse" / "0").is_dir():
        print(
            f"skipped: the Snow Miku scene is not in {args.data} "
            "(need trained/point_cloud.ply and sparse/0; pass --data)",
            file=sys.stderr,
        )
        return 2
    problem = check_output(args)
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    try:
        vlm = configured_vlm(args)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    summary: dict = {"size": list(SIZE)}
    pictures: dict[str, np.ndarray] = {}

    g, cams = load_scene(args.data)
    names = [c.name for c in cams]
    heldout = list(range(0, len(cams), HOLDOUT_EVERY))
    print(
        f"scene: {len(g):,} Gaussians, {len(cams)} photos at {SIZE[0]}x{SIZE[1]}, "
        f"{len(heldout)} held out (every {HOLDOUT_EVERY}th)"
    )

    # 1. a box in one photo -> the doll's Gaussians
    t0 = time.perf_counter()
    training = [v for v in range(len(cams)) if v not in heldout]
    propagate = training[3 :: args.propagate_every]  # 7: photos 4, 12, ..., 92
    prompt = names.index(PROMPT_VIEW)
    sel = select_by_prompt(g, cams, None, prompt, box=PROMPT_BOX, views=propagate, rounds=args.rounds, rule=args.rule)
    seconds_select = time.perf_counter() - t0
    rounds = [(r.round, r.n_gaussians, None if np.isnan(r.jaccard) else round(r.jaccard, 4)) for r in sel.history]
    print(
        f"prompted selection: box {PROMPT_BOX} in {PROMPT_VIEW}, propagated into {len(propagate)} training photos: "
        f"{len(sel.gaussians):,} Gaussians after {len(sel.history) - 1} rounds "
        f"(Jaccard {', '.join(f'{j:.3f}' for _, _, j in rounds if j is not None) or '-'}), {seconds_select:.1f} s"
    )
    assert not set(sel.views.tolist()) & set(heldout)  # the held-out photos stay unseen

    # 2. its group: the masks lifted as any label images are (one object, level 0, label 1)
    groups = xs.group_objects(g, cams, sel.label_images, views=sel.views)
    paper_size = len(groups.gaussians(0))
    if args.rule != "paper":  # the object keeps the selection's cleanup (the paper's W1 > W0 alone would not)
        one = sp.csr_matrix(
            (np.ones(len(sel.gaussians), bool), (np.zeros(len(sel.gaussians), int), sel.gaussians)), shape=(1, len(g))
        )
        groups = ObjectGroups(one, groups.levels, groups.labels, groups.view_areas, groups.view_names, len(g))
    ids = groups.gaussians(0)
    key_views = [names[v] for v in groups.key_views(0, 3)]
    same = np.array_equal(ids, sel.gaussians)
    print(
        f"group {groups.object_ids[0]}: {len(ids):,} Gaussians ({len(ids) / len(g):.1%} of the scene), "
        f"{len(groups.views(0)[0])} views with a mask, key views {', '.join(key_views)}"
        f"{'' if same else ' (differs from the selection!)'}"
    )
    groups.save(out / "groups.npz", overwrite=True)
    summary.update(
        rule=args.rule,
        prompt_view=PROMPT_VIEW,
        prompt_box=list(PROMPT_BOX),
        propagated_into=[names[v] for v in propagate],
        rounds=rounds,
        selection_seconds=round(seconds_select, 1),
        group_size=len(ids),
        group_share=round(len(ids) / len(g), 4),
        key_views=key_views,
        group_equals_selection=bool(same),
        paper_group_size=paper_size,
    )

    def image(v: int) -> np.ndarray:
        return load_view_image(cams[v])

    # 3. nouns: typed, or asked of a VLM shown the key views with the green outline
    outlined = key_view_images(groups, image, sel.label_images.__getitem__, 3, encode=None)["L0_1"]
    pictures["keyviews"] = side_by_side([o.astype(np.float32) / 255 for o in outlined])
    if vlm is not None:
        try:
            nouns = ask_nouns(vlm, groups, image, sel.label_images.__getitem__, out)
        except VLMError as e:
            print(f"error: {e} (type the nouns with --nouns instead)", file=sys.stderr)
            return 2
        source = f"VLM {getattr(vlm, 'model', type(vlm).__name__)}"
    else:
        nouns = [n.strip() for n in (args.nouns or DEFAULT_NOUNS).split(",") if n.strip()]
        source = "typed (--nouns)"
    if not nouns:
        print("error: --nouns holds no noun", file=sys.stderr)
        return 2
    hypotheses = {"L0_1": nouns}
    save_hypotheses(out / "hypotheses.json", hypotheses, overwrite=True)
    print(f"nouns ({source}): {' / '.join(nouns)}")

    # 4. the index and the queries
    encoder = MiniLMEncoder()
    index = xs.build_index(groups, hypotheses, encoder, gaussians=g)
    index.save(out / "index.npz", overwrite=True)
    queries = []
    for text in [t.strip() for t in args.queries.split(",") if t.strip()]:
        sel_q = xs.query(index, text, encoder)
        best = xs.query(index, text, encoder, top_k=1)  # the score even when below the threshold
        matched = bool(len(sel_q))
        queries.append(
            {
                "text": text,
                "matched": matched,
                "score": round(float(best.scores[0]), 4),
                "noun": best.nouns[0],
                "gaussians": len(sel_q.gaussians),
            }
        )
        verdict = f"matches {sel_q.object_ids[0]}, {len(sel_q.gaussians):,} Gaussians" if matched else "no match"
        print(
            f"query {text!r}: best noun {best.nouns[0]!r} cosine {best.scores[0]:.3f} "
            f"(threshold {encoder.default_threshold}): {verdict}"
        )
    summary.update(nouns=nouns, nouns_from=source, threshold=encoder.default_threshold, queries=queries)

    # 5. the selection in the held-out views, and the share inside the boxes drawn by eye
    folder = out / "heldout"
    folder.mkdir(exist_ok=True)
    checks, rows = {}, []
    shown = [v for v in heldout if names[v] in CHECK_BOXES]
    rendered = sorted(set(heldout[: args.heldout]) | set(shown))
    for v in rendered:
        cam = cams[v]
        pics = edit.highlight_render(g, cam, ids)
        save_png(folder / f"{cam.name}_highlight.png", pics.highlight, overwrite=True)
        save_png(folder / f"{cam.name}_alone.png", pics.alone, overwrite=True)
        if cam.name not in CHECK_BOXES:
            continue
        box = CHECK_BOXES[cam.name]
        share = selection_alpha(g, cam, ids)
        inside, cover = box_scores(share, box)
        checks[cam.name] = {"box": list(box), "weight_inside": round(inside, 4), "box_covered": round(cover, 4)}
        print(
            f"held-out {cam.name}: {inside:.3f} of the selection's rendered weight inside the box, "
            f"{cover:.3f} of the box covered"
        )
        photo = image(v).astype(np.float32) / 255
        rows.append(
            side_by_side(
                [
                    with_box(photo, box, cam.name),
                    with_box(tinted(photo, share), box),
                    np.clip(pics.highlight, 0, 1),
                    np.clip(pics.alone, 0, 1),
                ]
            )
        )
    pictures["heldout"] = stack_rows(rows)
    weights = [c["weight_inside"] for c in checks.values()]
    print(
        f"held-out renders: {len(rendered)} views in {folder}; weight inside the boxes: mean {np.mean(weights):.3f}, "
        f"min {np.min(weights):.3f}"
    )
    summary.update(
        heldout_rendered=[names[v] for v in rendered],
        box_checks=checks,
        weight_inside_mean=round(float(np.mean(weights)), 4),
    )
    if MASKS.is_dir():  # the hand-checked masks of the 13 held-out photos (NVOS protocol)
        scores = score_views(g, cams, ids, load_view_masks(MASKS, "doll"))
        tune, hold = scores.subset("tune").miou, scores.subset("holdout").miou
        worst = min(scores.per_view, key=lambda k: scores.per_view[k].iou)
        print(
            f"held-out masks: mIoU {scores.miou:.3f} (tune {tune:.3f}, holdout {hold:.3f}), worst {worst} "
            f"{scores.per_view[worst].iou:.3f}"
        )
        summary.update(masks=scores.summary(), masks_tune_miou=round(tune, 4), masks_holdout_miou=round(hold, 4))

    photo = image(prompt).astype(np.float32) / 255
    mask = sel.masks[prompt].astype(np.float32)
    pictures["prompt"] = side_by_side(
        [
            with_box(photo, PROMPT_BOX, f"{PROMPT_VIEW} (prompt)"),
            with_box(tinted(photo, 0.8 * mask), PROMPT_BOX, "GrabCut mask"),
            with_box(tinted(photo, selection_alpha(g, cams[prompt], ids)), None, "selection"),
        ]
    )

    # 6. the doll removed (with the remnants next to it that lie mostly inside its masks), its hole
    # filled from training photos only, and the doll alone
    extra = remnants(g, cams, sel.masks, ids)
    gone = np.union1d(ids, extra)
    no_doll = edit.remove(g, gone)
    xs.save_ply(out / "snowmiku_no_doll.ply", no_doll, overwrite=True)
    xs.save_ply(out / "snowmiku_doll.ply", edit.keep(g, ids), overwrite=True)
    t0 = time.perf_counter()
    fill = edit.fill_hole(g, gone, [cams[v] for v in training])
    seconds_fill = time.perf_counter() - t0
    xs.save_ply(out / "snowmiku_filled.ply", fill.gaussians, overwrite=True)
    again = xs.load_ply(out / "snowmiku_no_doll.ply")
    filled = xs.load_ply(out / "snowmiku_filled.ply")
    fill_views = [names[training[v]] for v in fill.views]
    rows = []
    for name in REMOVED_VIEWS:
        cam = cams[names.index(name)]
        bare = edit.before_after_render(g, edit.remove(g, ids), cam)
        full = edit.before_after_render(g, again, cam)
        hole = edit.before_after_render(g, filled, cam)
        rows.append(
            side_by_side(
                [
                    with_box(np.clip(bare.before, 0, 1), None, f"{name} before"),
                    with_box(np.clip(bare.after, 0, 1), None, "selection removed"),
                    with_box(np.clip(full.after, 0, 1), None, "and its remnants"),
                    with_box(np.clip(hole.after, 0, 1), None, "filled"),
                ]
            )
        )
    pictures["removed"] = stack_rows(rows)
    print(
        f"{out / 'snowmiku_no_doll.ply'}: {len(again):,} Gaussians ({len(ids):,} selected and {len(extra):,} "
        f"remnants removed); the doll alone in {out / 'snowmiku_doll.ply'}"
    )
    print(
        f"{out / 'snowmiku_filled.ply'}: {len(filled):,} Gaussians ({fill.n_added:,} added, {len(fill.dropped):,} "
        f"dropped as smear; reference views {', '.join(fill_views)}), {seconds_fill:.1f} s"
    )
    summary.update(
        no_doll_gaussians=len(again),
        remnants_removed=len(extra),
        filled_gaussians=len(filled),
        fill_added=fill.n_added,
        fill_dropped=len(fill.dropped),
        fill_views=fill_views,
        fill_seconds=round(seconds_fill, 1),
    )
    if MASKS.is_dir():  # the ghost in the held-out photos, against the hand-checked masks
        ghost = {}
        for name, (mask, _) in load_view_masks(MASKS, "doll", [names[v] for v in rendered]).items():
            cam = cams[names.index(name)]
            reference = np.clip(xs.render(again, cam).rgb, 0, 1)
            ghost[name] = {
                what: ghost_scores(np.clip(xs.render(scene, cam).rgb, 0, 1), reference, mask)
                for what, scene in (("selection", edit.remove(g, ids)), ("remnants", again), ("filled", filled))
            }
        mean = {what: {} for what in ("selection", "remnants", "filled")}
        for what, m in mean.items():
            for k in GHOST_KEYS:  # a PSNR is None where nothing changed
                values = [v[what][k] for v in ghost.values() if v[what][k] is not None]
                m[k] = round(float(np.mean(values)), 5) if values else None
        for what, m in mean.items():
            print(
                f"ghost, {what:9s} ({len(ghost)} held-out views): contour jump {m['contour_jump']:.4f}, "
                f"hole contrast {m['hole_contrast']:.4f}, texture {m['hole_texture']:.3f}; outside the mask (+3 px) "
                f"against the removal: max {m['outside_max']:.3f}, mean {m['outside_mean']:.4f}, "
                f"{m['outside_changed']:.2%} changed by > 0.05"
            )
        summary.update(ghost=ghost, ghost_mean=mean)

    for name, picture in pictures.items():
        save_png(out / f"snowmiku_doll_{name}.png", picture, overwrite=True)
        if args.figures is not None:
            args.figures.mkdir(parents=True, exist_ok=True)
            save_png(args.figures / f"snowmiku_doll_{name}.png", picture, overwrite=args.overwrite)
    summary["seconds"] = round(time.perf_counter() - t_start, 1)
    data = json.dumps(summary, indent=1).encode()
    write_atomically(out / "summary.json", lambda f: f.write(data), overwrite=True)
    where = f" and {args.figures}" if args.figures is not None else ""
    print(
        f"pictures snowmiku_doll_{{{','.join(pictures)}}}.png in {out}{where}; summary.json; "
        f"{summary['seconds']:.0f} s in all"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
