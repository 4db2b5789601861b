"""Text queries on a built index: the matched objects with their scores, and renders of each answer.

    python examples/query_scene.py                                  # a small synthetic scene, built on the fly
    python examples/query_scene.py --index garden_idx "vase" "sofa cushion" --views 0,12
    python examples/query_scene.py --index garden_idx "lamp" --threshold 0.7 --out out/lamp --overwrite

--index is the output folder of `extrinsplat build` (index.npz, encoder.json, scene.json). Without
it, the script builds one into OUT/index from a small synthetic scene (extrinsplat.testing.synthetic:
objects with parts, masks rendered from the known labels, nouns from the known names: ground
truth stands in for SAM and the VLM there, so that it runs offline in seconds).

A query is compared with every object's nouns by the index's text encoder; an object matches
when its best noun's cosine is above the threshold (the encoder's default, 0.8 for MiniLM),
and the answer is the union of the matched objects' Gaussians. For every query the script
prints the matched objects (id, score, the noun that matched, all its nouns, size) and writes

    OUT/<query>/ids.npy                 the selected Gaussian ids (int64, np.load)
    OUT/<query>/<view>_highlight.png    the selection over the dimmed scene
    OUT/<query>/<view>_alone.png        the selection rendered alone
    OUT/queries.json                    every answer: objects, scores, nouns, Gaussian count

Only the public API is used: extrinsplat.build.pipeline.open_built, xs.query, edit.highlight_render.
"""

from __future__ import annotations

import argparse
import io
import json
import re
import sys
from pathlib import Path

import numpy as np

import extrinsplat as xs
from extrinsplat import edit
from extrinsplat.build import PipelineError, Scene, build_scene_index, open_built
from extrinsplat.io.files import save_png, to_uint8, write_atomically
from extrinsplat.testing import synthetic

SYNTHETIC_QUERIES = ("mug", "chair leg", "coffee cup", "giraffe")  # a whole, a part, a synonym, nothing
# Nouns a VLM would plausibly give for the synthetic objects (parts get their own name).
KIND_NOUNS = {
    "mug": ["mug", "cup", "coffee mug", "teacup"],
    "table": ["table", "desk", "dining table"],
    "chair": ["chair", "seat", "dining chair"],
    "lamp": ["lamp", "floor lamp", "light"],
    "teddy bear": ["teddy bear", "plush toy", "stuffed animal"],
    "car": ["car", "toy car", "vehicle"],
}


# -- a small synthetic scene, built like any other (also used by edit_scene.py and own_vlm.py)


def synthetic_scene(
    n_objects: int = 4, gaussians_per_object: int = 800, n_views: int = 12, size=(128, 96), seed: int = 0
):
    """(Scene with its photos, label images per view (2, H, W), {object id: nouns}) of a
    procedural scene: masks and nouns come from the scene's known labels and names."""
    s = synthetic.make_scene(
        n_objects=n_objects,
        gaussians_per_object=gaussians_per_object,
        n_views=n_views,
        width=size[0],
        height=size[1],
        seed=seed,
    )
    photos = [to_uint8(xs.render(s.gaussians, cam, background=(1.0, 1.0, 1.0)).rgb) for cam in s.cameras]
    masks = [synthetic.render_label_images(s, cam) for cam in s.cameras]
    scene = Scene(
        s.gaussians, list(s.cameras), images=lambda v: photos[v], image_fingerprint=f"synthetic {seed} {n_objects}"
    )
    seen = [set(np.unique(np.stack([m[level] for m in masks])).tolist()) - {0} for level in range(2)]
    nouns = {f"L0_{k}": KIND_NOUNS.get(name, [name]) for k, name in s.names[0].items() if k in seen[0]}
    nouns.update({f"L1_{k}": [name] for k, name in s.names[1].items() if k in seen[1]})
    return scene, masks, nouns


def build_synthetic_index(
    out_dir: Path, *, n_objects=4, gaussians_per_object=800, n_views=12, size=(128, 96), seed=0, vlm=None, quiet=True
) -> Path:
    """Build the index of a synthetic scene into out_dir (resumes an earlier build there); the
    nouns are the known names, or asked of `vlm` when one is given. Returns out_dir."""
    scene, masks, nouns = synthetic_scene(n_objects, gaussians_per_object, n_views, size, seed)
    build_scene_index(scene, out_dir, masks=masks, hypotheses=None if vlm else nouns, vlm=vlm, quiet=quiet)
    return out_dir


# -- options and output folder


def size_arg(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"(\d+)x(\d+)", text.strip())
    if not m or int(m.group(1)) < 8 or int(m.group(2)) < 8:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT of at least 8x8, e.g. 128x96, got {text!r}")
    return int(m.group(1)), int(m.group(2))


def add_synthetic_options(p: argparse.ArgumentParser) -> None:
    s = p.add_argument_group("the synthetic scene (when no --index is given)")
    s.add_argument("--objects", type=int, default=4, help="number of objects (default: %(default)s)")
    s.add_argument("--gaussians-per-object", type=int, default=800, help="default: %(default)s")
    s.add_argument("--synthetic-views", type=int, default=12, help="number of cameras (default: %(default)s)")
    s.add_argument("--size", type=size_arg, default=(128, 96), help="image size WIDTHxHEIGHT (default: 128x96)")
    s.add_argument("--seed", type=int, default=0, help="default: %(default)s")


def prepare_out(out: Path, overwrite: bool) -> str | None:
    """Create the output folder; an error message when it holds files and overwrite is off."""
    if out.exists() and not out.is_dir():
        return f"{out} exists and is not a folder"
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        return f"{out} is not empty; pass --overwrite or choose another --out"
    out.mkdir(parents=True, exist_ok=True)
    return None


def open_index(args, out: Path):
    """The BuiltIndex of --index, or of a synthetic scene built into OUT/index."""
    if args.index is not None:
        return open_built(args.index)
    folder = out / "index"
    print(f"no --index: building a synthetic scene's index into {folder} (masks and nouns from its known labels)")
    build_synthetic_index(
        folder,
        n_objects=args.objects,
        gaussians_per_object=args.gaussians_per_object,
        n_views=args.synthetic_views,
        size=args.size,
        seed=args.seed,
    )
    return open_built(folder)


def view_indices(spec: str | None, scene, index, sel) -> list[int]:
    """Camera indices from "0,5" or camera names; default: the best object's largest-mask view."""
    names = [c.name for c in scene.cameras]
    if spec:
        out = []
        for item in (s.strip() for s in spec.split(",")):
            if item in names:
                out.append(names.index(item))
            elif item.isdigit() and int(item) < len(names):
                out.append(int(item))
            else:
                raise ValueError(
                    f"--views: no camera named or numbered {item!r} ({len(names)} cameras, e.g. {names[0]!r})"
                )
        return out
    best = index.key_views[int(sel.objects[0])]
    return [names.index(best[0])] if best and best[0] in names else [0]


def slug(text: str) -> str:
    """A folder name for a query text: lowercase letters, digits and '_'."""
    return re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")[:48] or "query"


def print_answer(built, sel, threshold) -> None:
    index = built.index
    if not len(sel):
        best = xs.query(index, sel.text, built.encoder, top_k=1)
        eta = built.encoder.default_threshold if threshold is None else threshold
        hint = f"; best {best.object_ids[0]} {best.nouns[0]!r} {best.scores[0]:.3f} <= {eta:.2f}" if len(best) else ""
        print(f"{sel.text!r}: no object matches{hint}")
        return
    print(f"{sel.text!r}: {len(sel)} object{'s' if len(sel) > 1 else ''}, {len(sel.gaussians):,} Gaussians")
    sizes = index.sizes()
    for o, oid, score, noun in zip(sel.objects, sel.object_ids, sel.scores, sel.nouns):
        print(f"  {oid:<8} {score:6.3f}  {noun!r:<18} [{', '.join(index.nouns[int(o)])}]  {sizes[int(o)]:,} Gaussians")


def save_ids(path: Path, ids: np.ndarray) -> None:
    buffer = io.BytesIO()
    np.save(buffer, np.asarray(ids, np.int64), allow_pickle=False)
    write_atomically(path, lambda f: f.write(buffer.getvalue()), overwrite=True)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "texts", nargs="*", help=f"query texts (default on the synthetic scene: {', '.join(SYNTHETIC_QUERIES)})"
    )
    p.add_argument("--index", type=Path, help="output folder of `extrinsplat build` (default: build a synthetic one)")
    p.add_argument("--out", type=Path, default=Path("out/query_scene"), help="output folder (default: %(default)s)")
    p.add_argument("--overwrite", action="store_true", help="write into a non-empty --out")
    p.add_argument("--threshold", type=float, help="cosine threshold (default: the encoder's, 0.8 for MiniLM)")
    p.add_argument("--top-k", type=int, help="keep the k best objects (alone: the k best whatever the threshold)")
    p.add_argument(
        "--views",
        help="views to render, camera indices or names, comma-separated (default: the best object's key view)",
    )
    p.add_argument("--no-render", action="store_true", help="print and save ids only")
    add_synthetic_options(p)
    args = p.parse_args(argv)
    if args.index is not None and not args.texts:
        p.error("give the query texts to run on --index")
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
    try:
        built = open_index(args, out)
        texts = args.texts or list(SYNTHETIC_QUERIES)
        print(f"index: {len(built.index)} objects, encoder {built.index.encoder_name}")
        answers = xs.query(built.index, texts, built.encoder, threshold=args.threshold, top_k=args.top_k)
        report = []
        for sel in answers:
            print_answer(built, sel, args.threshold)
            folder = out / slug(sel.text)
            folder.mkdir(exist_ok=True)
            save_ids(folder / "ids.npy", sel.gaussians)
            written = [folder / "ids.npy"]
            if len(sel) and not args.no_render:
                scene = built.scene  # loaded (and checked against the index) on first use
                for v in view_indices(args.views, scene, built.index, sel):
                    cam = scene.cameras[v]
                    pics = edit.highlight_render(scene.gaussians, cam, sel.gaussians)
                    written.append(save_png(folder / f"{cam.name}_highlight.png", pics.highlight, overwrite=True))
                    written.append(save_png(folder / f"{cam.name}_alone.png", pics.alone, overwrite=True))
            print(f"  wrote {', '.join(str(p) for p in written)}")
            report.append(
                {
                    "text": sel.text,
                    "objects": list(sel.object_ids),
                    "scores": [round(float(s), 4) for s in sel.scores],
                    "nouns": list(sel.nouns),
                    "n_gaussians": len(sel.gaussians),
                    "folder": str(folder),
                }
            )
    except (PipelineError, ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    data = json.dumps(report, indent=1).encode()
    write_atomically(out / "queries.json", lambda f: f.write(data), overwrite=True)
    print(f"{len(report)} queries; answers in {out / 'queries.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
