"""The `extrinsplat` command: demo, info, render, build, query, edit, eval (see docs/cli.md).

Bad input (a missing file, a malformed folder, an option that does not fit) ends with exit
code 2 and one line naming the problem; an interrupted build ends with 130 and resumes when
run again."""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import re
import sys
import time
from pathlib import Path


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, e.g. 320x240, got {text!r}") from None
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"size must be positive, got {text!r}")
    return w, h


def cmd_demo(args) -> int:
    from .demo import run_demo

    w, h = args.size
    run_demo(args.out, seed=args.seed, n_views=args.views, gaussians_per_object=args.gaussians_per_object,
             width=w, height=h, overwrite=args.overwrite)  # fmt: skip
    return 0


def cmd_info(args) -> int:
    import numpy as np

    from .gaussians import load_ply

    g = load_ply(args.ply)
    print(f"{args.ply}: {len(g):,} Gaussians, SH degree {g.sh_degree}")
    if len(g):
        lo, hi = g.means.min(axis=0), g.means.max(axis=0)
        print(f"  bounds  min {np.array2string(lo, precision=3)}  max {np.array2string(hi, precision=3)}")
        print(f"  opacity median {np.median(g.opacities):.3f}; max scale median {np.median(g.scales.max(axis=1)):.4g}")
    return 0


RENDER_MARKER = ".extrinsplat-render"  # marks a folder `render` made (the demo has its own)


def cmd_render(args) -> int:
    from .cameras import load_cameras, scale_cameras
    from .demo import prepare_out_dir
    from .fileio import save_png
    from .gaussians import load_ply
    from .raster import render

    g = load_ply(args.ply)
    cams = load_cameras(args.cameras)
    if args.scale != 1.0:
        cams = scale_cameras(cams, args.scale)
    jobs = list(zip(cams, _unique_names(cams)))  # named by the full list, whatever --views picks
    if args.views is not None:
        wanted = {v.strip() for arg in args.views for v in arg.split(",") if v.strip()}  # "0 5" or "0,5", as query takes
        if not wanted:
            raise ValueError("--views names no camera")
        unknown = wanted - {c.name for c in cams} - {str(i) for i in range(len(cams))}
        if unknown:
            raise ValueError(f"{args.cameras}: no camera named or numbered {', '.join(sorted(unknown))}")
        jobs = [(c, name) for i, (c, name) in enumerate(jobs) if c.name in wanted or str(i) in wanted]
    out = Path(args.out)
    prepare_out_dir(out, args.overwrite, RENDER_MARKER)
    background = (1.0, 1.0, 1.0) if args.white else (0.0, 0.0, 0.0)
    for k, (cam, name) in enumerate(jobs):
        t = time.perf_counter()
        result = render(g, cam, background=background)
        ms = 1e3 * (time.perf_counter() - t)
        path = save_png(out / f"{name}.png", result.rgb, overwrite=True)
        print(f"{path}  {cam.width}x{cam.height}  {ms:.1f} ms" + ("  (with loading the compiled kernels)" if k == 0 else ""))
    return 0


def _unique_names(cams) -> list[str]:
    """Output file stems, one per camera and all distinct: the camera names, numbered by the
    camera's place where several cameras share one (a rig of cameras whose images have the
    same stem in different folders), with a further suffix where that meets another name."""
    names = [c.name or "view" for c in cams]
    repeated = {n for n in names if names.count(n) > 1}
    stems, taken = [], set()
    for i, n in enumerate(names):
        stem = f"{i:04d}_{n}" if n in repeated else n
        while stem in taken or (stem != n and stem in names):
            stem += f"_{i}"
        taken.add(stem)
        stems.append(stem)
    return stems


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or more, got {value}")
    return value


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


# -- parsing helpers ---------------------------------------------------------------------------


def _floats(n: int, what: str):
    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(x) for x in text.split(","))
        except ValueError:
            values = ()
        if len(values) != n or not all(math.isfinite(v) for v in values):
            raise argparse.ArgumentTypeError(f"expected {what} as {n} comma-separated numbers, got {text!r}")
        return values

    return parse


def _rotation(text: str):
    """'AXIS,DEGREES' with AXIS x, y or z, or 'AX,AY,AZ,DEGREES' -> (3, 3) rotation matrix."""
    import numpy as np

    parts = text.split(",")
    axes = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
    try:
        if len(parts) == 2 and parts[0].strip().lower() in axes:
            axis, degrees = np.array(axes[parts[0].strip().lower()]), float(parts[1])
        elif len(parts) == 4:
            axis, degrees = np.array([float(x) for x in parts[:3]]), float(parts[3])
        else:
            raise ValueError
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected AXIS,DEGREES (axis x, y, z or three numbers), e.g. z,90 or 0,0,1,90; got {text!r}") from None
    norm = float(np.linalg.norm(axis))
    if not (math.isfinite(degrees) and math.isfinite(norm) and norm > 0):
        raise argparse.ArgumentTypeError(f"rotation axis must be a non-zero finite vector and the angle finite, got {text!r}")
    k = axis / norm
    a = math.radians(degrees)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(a) * kx + (1 - math.cos(a)) * (kx @ kx)  # Rodrigues


def _slug(text: str) -> str:
    """A file name for a query text: lowercase letters, digits and '_' (at most 48)."""
    slug = re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")[:48]
    return slug or "query"


def _result_folders(root: Path, texts: list[str]) -> list[Path]:
    """One folder per query text, by slug; texts of the same slug get _2, _3, ... in order."""
    folders, seen = [], {}
    for text in texts:
        slug = _slug(text)
        seen[slug] = seen.get(slug, 0) + 1
        folders.append(root / (slug if seen[slug] == 1 else f"{slug}_{seen[slug]}"))
    return folders


def _view_indices(spec: str | None, index, scene, selection) -> list[int]:
    """Camera indices from '0,5' / names, or the best object's first key view by default."""
    names = [c.name for c in scene.cameras]
    if spec:
        out = []
        for item in spec.split(","):
            item = item.strip()
            if item in names:
                out.append(names.index(item))
            elif item.isdigit() and int(item) < len(names):
                out.append(int(item))
            else:
                raise ValueError(f"--views: no camera named or numbered {item!r} (there are {len(names)}, e.g. {names[0]!r})")
        return out
    if not len(selection):
        return []
    views = index.key_views[int(selection.objects[0])]
    return [names.index(views[0])] if views and views[0] in names else [0]


# -- build -------------------------------------------------------------------------------------


def _vlm_of(args):
    from .semantics.vlm import _CLIENTS, vlm_from_env

    if args.vlm_url or args.vlm_model or args.vlm_api:
        if not args.vlm_model:
            raise ValueError("--vlm-model is required with --vlm-url / --vlm-api (the model name the server knows)")
        api = args.vlm_api or "openai"
        return _CLIENTS[api](model=args.vlm_model, base_url=args.vlm_url)
    if args.hypotheses:
        return None
    return vlm_from_env()


def cmd_build(args) -> int:
    from .masks.auto import AutoMaskSettings
    from .pipeline import build_scene_index, load_scene

    if args.masks and (args.sam_encoder or args.sam_decoder):
        raise ValueError("give --masks or --sam-encoder/--sam-decoder, not both")
    if bool(args.sam_encoder) != bool(args.sam_decoder):
        raise ValueError("SAM needs both --sam-encoder and --sam-decoder")
    if args.hypotheses and (args.vlm_url or args.vlm_model or args.vlm_api):
        raise ValueError("give --hypotheses or a VLM (--vlm-url / --vlm-model), not both")
    if args.encoder == "clip" and not args.clip_model:
        raise ValueError("--encoder clip needs --clip-model (CLIP's text tower as ONNX)")
    vlm = _vlm_of(args)
    scene = load_scene(args.scene, args.iteration, ply=args.ply, images=args.images, scale=args.scale)
    masks = args.masks[0] if args.masks and len(args.masks) == 1 else args.masks
    sam = (args.sam_encoder, args.sam_decoder) if args.sam_encoder else None
    settings = AutoMaskSettings(points_per_side=args.points_per_side) if sam else None
    result = build_scene_index(
        scene, args.out, masks=masks, sam=sam, sam_settings=settings, vlm=vlm, hypotheses=args.hypotheses,
        encoder=args.encoder, clip_model=args.clip_model, clip_merges=args.clip_merges, views=args.views,
        tau_h=args.tau_h, tau_alpha=args.tau_alpha, neutral=args.neutral, n_key_views=args.key_views,
        allow_missing=args.allow_missing, overwrite=args.overwrite, quiet=args.quiet,
    )  # fmt: skip
    print(f"{result.index_path}: {len(result.index)} objects; contact sheet {result.out_dir / 'index.html'}")
    return 0


# -- query ---------------------------------------------------------------------------------------


def _select(built, text: str, args):
    from .index import query

    return query(built.index, text, built.encoder, threshold=args.threshold, top_k=args.top_k, best_if_none=args.best_if_none)


def _print_selection(built, sel, threshold) -> None:
    from .index import query

    index = built.index
    if not len(sel):
        best = query(index, sel.text, built.encoder, top_k=1)
        eta = built.encoder.default_threshold if threshold is None else threshold
        hint = f" (best: {best.object_ids[0]} {best.nouns[0]!r} {best.scores[0]:.3f} <= {eta:.2f})" if len(best) else ""
        print(f"{sel.text!r}: no object matches{hint}")
        return
    print(f"{sel.text!r}: {len(sel)} object{'' if len(sel) == 1 else 's'}, {len(sel.gaussians):,} Gaussians")
    for o, oid, score, noun in zip(sel.objects, sel.object_ids, sel.scores, sel.nouns):
        nouns = ", ".join(index.nouns[int(o)])
        print(f"  {oid:<10} {score:6.3f}  {noun:<20} [{nouns}]  {index.sizes()[int(o)]:,} Gaussians")


def _write_ids(folder: Path, sel) -> None:
    import numpy as np

    from .fileio import write_atomically

    buffer = io.BytesIO()
    np.save(buffer, sel.gaussians.astype(np.int64), allow_pickle=False)
    write_atomically(folder / "ids.npy", lambda f: f.write(buffer.getvalue()), overwrite=True)
    text = "".join(f"{i}\n" for i in sel.gaussians.tolist()).encode()
    write_atomically(folder / "ids.txt", lambda f: f.write(text), overwrite=True)
    summary = {"text": sel.text, "objects": list(sel.object_ids), "scores": [float(s) for s in sel.scores],
               "nouns": list(sel.nouns), "n_gaussians": len(sel.gaussians)}  # fmt: skip
    data = json.dumps(summary, indent=1).encode()
    write_atomically(folder / "selection.json", lambda f: f.write(data), overwrite=True)


def cmd_query(args) -> int:
    from .edit import highlight_render, keep
    from .fileio import save_png
    from .gaussians import save_ply
    from .pipeline import open_built

    if args.ply and len(args.text) > 1:
        raise ValueError("--ply writes one selection: give one query text")
    if args.ply and Path(args.ply).exists() and not args.overwrite:
        raise FileExistsError(f"{args.ply}: file exists; pass --overwrite to replace it")
    built = open_built(args.out_dir)
    out_root = Path(args.out) if args.out else Path(args.out_dir) / "queries"
    folders = _result_folders(out_root, args.text)
    if args.out and not args.overwrite:  # a folder the user named: its results are not replaced unasked
        taken = [f for f in folders if f.exists() and any(f.iterdir())]
        if taken:
            raise FileExistsError(f"{taken[0]}: holds earlier results; pass --overwrite to replace them")
    for text, folder in zip(args.text, folders):
        sel = _select(built, text, args)
        _print_selection(built, sel, args.threshold)
        folder.mkdir(parents=True, exist_ok=True)
        _write_ids(folder, sel)
        written = [folder / "ids.npy", folder / "ids.txt"]
        if not args.no_render and len(sel):
            scene = built.scene
            for v in _view_indices(args.views, built.index, scene, sel):
                cam = scene.cameras[v]
                pics = highlight_render(scene.gaussians, cam, sel.gaussians)
                written.append(save_png(folder / f"{cam.name}_highlight.png", pics.highlight, overwrite=True))
                written.append(save_png(folder / f"{cam.name}_alone.png", pics.alone, overwrite=True))
        if args.ply:
            if not len(sel):
                raise ValueError(f"{text!r} selects no Gaussian: no PLY written")
            save_ply(args.ply, keep(built.scene.gaussians, sel.gaussians), overwrite=args.overwrite)
            written.append(Path(args.ply))
        print(f"  wrote {', '.join(str(p) for p in written)}")
    return 0


# -- edit ------------------------------------------------------------------------------------------


def cmd_edit(args) -> int:
    from . import edit
    from .gaussians import save_ply
    from .pipeline import open_built

    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise FileExistsError(f"{out}: file exists; pass --overwrite to replace it")
    if (args.text is None) == (args.ids is None):
        raise ValueError("give a query text or --ids FILE (one of them)")
    built = open_built(args.out_dir)
    g = built.scene.gaussians
    if args.ids:
        ids = _read_ids(Path(args.ids), len(g))
        print(f"{args.ids}: {len(ids):,} Gaussians")
    else:
        sel = _select(built, args.text, args)
        _print_selection(built, sel, args.threshold)
        ids = sel.gaussians
    if not len(ids):
        raise ValueError("the selection is empty: nothing to edit (try a lower --threshold or another text)")
    if args.remove:
        edited, what = edit.remove(g, ids), "removed"
    elif args.keep:
        edited, what = edit.keep(g, ids), "kept alone"
    elif args.translate:
        edited, what = edit.translate(g, ids, args.translate), f"moved by {args.translate}"
    elif args.rotate is not None:
        edited, what = edit.rotate(g, ids, args.rotate), "rotated about its centre"
    elif args.scale is not None:
        edited, what = edit.scale(g, ids, args.scale), f"scaled by {args.scale} about its centre"
    elif args.recolor:
        edited = edit.recolor(g, ids, args.recolor, keep_view_dependent=args.keep_view_dependent)
        what = f"recoloured to {args.recolor}"
    else:
        edited, what = edit.tint(g, ids, args.tint, args.strength), f"tinted towards {args.tint} ({args.strength})"
    save_ply(out, edited, overwrite=args.overwrite)
    print(f"{out}: {len(ids):,} of {len(g):,} Gaussians {what}; {len(edited):,} Gaussians written")
    return 0


def _read_ids(path: Path, n: int):
    import numpy as np

    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such ids file")
    try:
        if path.suffix.lower() == ".npy":
            # mapped first: numpy checks the declared shape against the file's size before
            # anything is allocated (a header may declare any size)
            ids = np.array(np.load(path, mmap_mode="r", allow_pickle=False))
        else:
            ids = np.array([int(t) for t in path.read_text().split()], np.int64)
    except ValueError as e:
        raise ValueError(f"{path}: not a list of Gaussian ids ({e})") from None
    ids = np.asarray(ids)
    if ids.ndim != 1 or (ids.size and not np.issubdtype(ids.dtype, np.integer)):
        raise ValueError(f"{path}: expected a 1-D array of integer ids, got {ids.dtype} {ids.shape}")
    if ids.size and (ids.min() < 0 or ids.max() >= n):
        raise ValueError(f"{path}: ids must be in 0..{n - 1}, got {ids.min()}..{ids.max()}")
    return np.unique(ids.astype(np.int64))


# -- eval ------------------------------------------------------------------------------------------


def _check_eval_args(args) -> None:
    """Before the evaluation runs: --eta is a cosine, and --json can be written (an existing
    file is replaced only with --overwrite)."""
    if args.eta is not None and not -1.0 <= args.eta <= 1.0:
        raise ValueError(f"--eta must be a cosine in [-1, 1], got {args.eta}")
    if not args.json:
        return
    target = Path(args.json)
    if target.is_dir():
        raise IsADirectoryError(f"--json {target}: is a folder, not a file")
    if not target.parent.is_dir():
        raise FileNotFoundError(f"--json {target}: the folder {target.parent} does not exist")
    if target.exists() and not args.overwrite:
        raise FileExistsError(f"{target}: file exists; pass --overwrite to replace it")


def _json_ready(value):
    """value with every non-finite float (NaN: nothing to score) as None, so that the report
    is strict JSON (null) that every parser reads."""
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _write_report(args, default_name: str, report: dict) -> None:
    """The evaluation report as JSON: to --json (never overwritten without --overwrite), or
    else to OUT_DIR/default_name (replaced: it belongs to the run)."""
    from .fileio import write_atomically

    path = Path(args.json) if args.json else Path(args.out_dir) / default_name
    plain = json.loads(json.dumps(report, default=float))  # NumPy scalars as Python ones (NaN kept)
    data = json.dumps(_json_ready(plain), indent=1, allow_nan=False).encode()
    write_atomically(path, lambda f: f.write(data), overwrite=args.overwrite or not args.json)
    print(f"wrote {path}")


def cmd_eval_lerf(args) -> int:
    from .evaluation import lerf
    from .index import query
    from .pipeline import open_built

    _check_eval_args(args)
    built = open_built(args.out_dir)
    annotations = lerf.load_lerf_annotations(args.labels, scene=None if args.partial else "auto")
    if not any(a.masks for a in annotations):
        raise ValueError(f"{args.labels}: the label files name no (frame, category) pair to evaluate")
    scene = built.scene
    cams = lerf.cameras_for_frames(scene.cameras, annotations)

    def select(text: str):
        return query(built.index, text, built.encoder, threshold=args.eta, best_if_none=args.best_if_none).gaussians

    result = lerf.evaluate_lerf(scene.gaussians, cams, annotations, select, protocol=args.protocol, threshold=args.threshold)
    print(f"LERF-OVS ({result.protocol}, mask threshold {result.threshold}): {len(result.pairs)} (frame, category) pairs")
    for p in result.pairs:
        print(f"  {p.frame:<14} {p.category:<28} IoU {p.iou:.3f}  ({p.n_selected:,} Gaussians)")
    print(f"mIoU {result.miou:.4f}  Acc@0.25 {result.acc_25:.4f}  Acc@0.5 {result.acc_50:.4f}")
    _write_report(args, f"eval_lerf_{result.protocol}.json", result.summary())
    return 0


def selection_labels(index, encoder, class_names, threshold=None):
    """(N,) int64 predicted classes 1..C: each class name is queried; a Gaussian takes the class
    of the best-scoring object that holds it (0 where no class selects it)."""
    import numpy as np

    from .evaluation.scannet import labels_from_selections
    from .index import query

    selections = query(index, list(class_names), encoder, threshold=threshold)
    ids, scores = [], []
    for sel in selections:
        members = [index.gaussians(int(o)) for o in sel.objects]
        gauss = np.concatenate(members) if members else np.zeros(0, np.int64)
        score = np.repeat(np.asarray(sel.scores, np.float64), [m.size for m in members])
        order = np.lexsort((-score, gauss))  # per Gaussian, its best-scoring object first
        first = np.ones(order.size, bool)
        first[1:] = gauss[order][1:] != gauss[order][:-1]
        ids.append(gauss[order][first].astype(np.int64))
        scores.append(score[order][first])
    return labels_from_selections(ids, index.n_gaussians, scores)


def cmd_eval_scannet(args) -> int:
    from .evaluation import scannet
    from .pipeline import open_built

    _check_eval_args(args)
    built = open_built(args.out_dir)
    gt = scannet.load_scannet_labels(args.labels)
    if len(gt) != built.index.n_gaussians:
        raise ValueError(f"{args.labels}: {len(gt):,} labelled points but the scene has {built.index.n_gaussians:,} Gaussians "
                         "(the protocol needs Gaussian i = point i of the labelled mesh)")  # fmt: skip
    names = scannet.class_names(args.classes)
    pred = selection_labels(built.index, built.encoder, names, args.eta)
    result = scannet.evaluate_scannet(pred, gt, built.scene.gaussians, n_classes=args.classes)
    if not result.present:
        raise ValueError(f"{args.labels}: no evaluated Gaussian has a class of the {args.classes}-class subset; nothing to score")
    print(f"ScanNet {args.classes} classes: {result.n_evaluated:,} Gaussians evaluated, {result.n_ignored:,} ignored (opacity < 0.1)")
    for name in result.present:
        print(f"  {name:<16} IoU {result.class_iou[name]:.3f}  Acc {result.class_acc[name]:.3f}")
    print(f"mIoU {result.miou:.4f}  mAcc {result.macc:.4f}")
    _write_report(args, f"eval_scannet_{args.classes}.json", result.summary())
    return 0


def _add_selection_options(p) -> None:
    p.add_argument("--threshold", type=float, help="match threshold η on the cosine (default: the encoder's, 0.8 for MiniLM)")
    p.add_argument("--top-k", type=_positive_int, help="keep the k best objects (alone: the k best whatever η)")
    p.add_argument("--best-if-none", action="store_true", help="when nothing passes η, take the single best object")


class _Parser(argparse.ArgumentParser):
    """Option errors as one line, like every other error (subcommands' parsers are of this class
    too): "extrinsplat build: error: ... (see extrinsplat build --help)"."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="extrinsplat", description="Text-searchable 3D Gaussian Splatting scenes.")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="run the method on a built-in synthetic scene (no network, no models)")
    demo.add_argument("--out", default="demo_out", help="output folder (default: demo_out)")
    demo.add_argument("--seed", type=_non_negative_int, default=0)
    demo.add_argument("--views", type=_positive_int, default=24)
    demo.add_argument("--gaussians-per-object", type=_positive_int, default=3000,
                      help="Gaussians per object (default 3000; at least 12, one per part of the car)")
    demo.add_argument("--size", type=_size, default=(320, 240), help="image size WIDTHxHEIGHT (default 320x240)")
    demo.add_argument("--overwrite", action="store_true", help="write into a non-empty folder the demo did not make")
    demo.set_defaults(func=cmd_demo)

    info = sub.add_parser("info", help="describe a 3DGS PLY file")
    info.add_argument("ply")
    info.set_defaults(func=cmd_info)

    rend = sub.add_parser("render", help="render a 3DGS PLY from the cameras of a scene")
    rend.add_argument("ply", help="INRIA 3DGS PLY file")
    rend.add_argument("--cameras", required=True, help="COLMAP model or scene folder, cameras.json or transforms.json")
    rend.add_argument("--out", required=True, help="output folder for one PNG per view")
    rend.add_argument("--views", nargs="*", help="camera names or indices (default: all)")
    rend.add_argument("--scale", type=float, default=1.0, help="image scale factor, e.g. 0.25")
    rend.add_argument("--white", action="store_true", help="white background (default black)")
    rend.add_argument("--overwrite", action="store_true",
                      help="write into a non-empty folder this command did not make (a folder it made is its own)")
    rend.set_defaults(func=cmd_render)

    build = sub.add_parser("build", help="build the searchable index of a trained scene (resumable)")
    build.add_argument("scene", help="INRIA output folder, COLMAP folder (images/, sparse/0) or nerfstudio folder")
    build.add_argument("--out", required=True, help="output folder (an earlier build there is resumed)")
    build.add_argument("--iteration", type=int, help="INRIA iteration to read (default: the latest)")
    build.add_argument("--ply", help="the trained PLY, when it is not where the folder keeps it")
    build.add_argument("--images", help="folder of the photos (default: from cfg_args, or SCENE/images)")
    build.add_argument("--scale", type=float, help="image scale factor for masks and grouping, e.g. 0.25")
    build.add_argument("--masks", nargs="+", metavar="DIR", help="label folder (object_mask/ or level<k>/ subfolders), or one folder per level")
    build.add_argument("--sam-encoder", help="SAM-family image encoder (ONNX)")
    build.add_argument("--sam-decoder", help="SAM-family mask decoder (ONNX)")
    build.add_argument("--points-per-side", type=_positive_int, default=32, help="SAM point grid per side (default 32)")
    build.add_argument("--vlm-url", help="VLM server base URL, e.g. http://localhost:11434/v1 (key from EXTRINSPLAT_VLM_API_KEY)")
    build.add_argument("--vlm-model", help="VLM model name, e.g. qwen2.5vl:7b")
    build.add_argument("--vlm-api", choices=("openai", "gemini", "ollama"), help="VLM protocol (default openai-compatible)")
    build.add_argument("--hypotheses", help="hypotheses file: JSON {object id: [nouns]} instead of a VLM")
    build.add_argument("--encoder", choices=("minilm", "clip"), default="minilm", help="text encoder (default minilm)")
    build.add_argument("--clip-model", help="CLIP text tower as ONNX (with --encoder clip)")
    build.add_argument("--clip-merges", help="CLIP's BPE merges file (default: found beside the model)")
    build.add_argument("--views", type=_positive_int, metavar="STRIDE", help="use every STRIDE-th view for masks and grouping")
    build.add_argument("--tau-h", type=float, default=0.9, help="neutral points: entropy threshold in bits (default 0.9)")
    build.add_argument("--tau-alpha", type=float, default=0.1, help="neutral points: opacity threshold (default 0.1)")
    build.add_argument("--neutral", choices=("both", "entropy", "opacity", "off"), default="both")
    build.add_argument("--key-views", type=_positive_int, default=3, help="key views per object (default 3)")
    build.add_argument("--allow-missing", action="store_true", help="give views without label files empty labels, and index objects without nouns (failed VLM answers), "
                       "instead of stopping (a VLM that answered for no object still stops the build)")
    build.add_argument("--overwrite", action="store_true", help="write into a non-empty folder that holds no earlier build (its own entries are never replaced)")
    build.add_argument("--quiet", action="store_true", help="no progress bars and no report")
    build.set_defaults(func=cmd_build)

    q = sub.add_parser("query", help="select the Gaussians of the objects a text names")
    q.add_argument("out_dir", help="folder written by `extrinsplat build`")
    q.add_argument("text", nargs="+", help="one or more query texts")
    _add_selection_options(q)
    q.add_argument("--views", help="cameras to render, by index or name: 0,5 (default: the best object's first key view)")
    q.add_argument("--no-render", action="store_true", help="write the ids only")
    q.add_argument("--ply", help="also write the selection alone as a PLY")
    q.add_argument("--out", help="folder for the results (default OUT_DIR/queries); one subfolder per text")
    q.add_argument("--overwrite", action="store_true", help="replace an existing --ply file, or earlier results in --out")
    q.set_defaults(func=cmd_query)

    e = sub.add_parser("edit", help="edit the Gaussians a text selects and write a new PLY")
    e.add_argument("out_dir", help="folder written by `extrinsplat build`")
    e.add_argument("text", nargs="?", help="query text (or --ids)")
    e.add_argument("--ids", help="a selection written by `extrinsplat query` (ids.npy or ids.txt) instead of a text")
    _add_selection_options(e)
    op = e.add_mutually_exclusive_group(required=True)
    op.add_argument("--remove", action="store_true", help="delete the selection")
    op.add_argument("--keep", action="store_true", help="keep the selection only")
    op.add_argument("--translate", type=_floats(3, "an offset"), metavar="X,Y,Z", help="move by an offset in world units")
    op.add_argument("--rotate", type=_rotation, metavar="AXIS,DEG", help="rotate about the selection's centre: z,90 or 0,0,1,90")
    op.add_argument("--scale", type=float, metavar="F", help="scale about the selection's centre")
    op.add_argument("--recolor", type=_floats(3, "an RGB colour in [0, 1]"), metavar="R,G,B", help="set the colour (SH DC)")
    op.add_argument("--tint", type=_floats(3, "an RGB colour in [0, 1]"), metavar="R,G,B", help="blend the colour towards R,G,B")
    e.add_argument("--keep-view-dependent", action="store_true", help="with --recolor: keep the view-dependent SH terms")
    e.add_argument("--strength", type=float, default=0.5, help="with --tint: blend strength in [0, 1] (default 0.5)")
    e.add_argument("--out", required=True, help="the edited PLY to write")
    e.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    e.set_defaults(func=cmd_edit)

    ev = sub.add_parser("eval", help="benchmark protocols (LERF-OVS, ScanNet) as OpenGaussian runs them")
    evs = ev.add_subparsers(dest="protocol_set", required=True)
    el = evs.add_parser("lerf", help="LERF-OVS: rendered selections against LangSplat's label polygons")
    el.add_argument("out_dir", help="folder written by `extrinsplat build` for a LERF scene")
    el.add_argument("--labels", required=True, help="the scene's label folder (frame_*.json)")
    el.add_argument("--protocol", choices=("opengaussian", "per_frame_mean", "langsplat_2d"), default="opengaussian")
    el.add_argument("--partial", action="store_true",
                    help="evaluate the frames the folder holds, even when it is named after a LERF-OVS scene and lacks some of its evaluated frames")
    el.add_argument("--threshold", type=float, help="mask threshold (default 0.7 opacity; 0.4 for langsplat_2d)")
    el.add_argument("--eta", type=float, help="query match threshold η (default: the encoder's)")
    el.add_argument("--best-if-none", action="store_true", help="a query matching nothing takes its best object")
    el.add_argument("--json", help="report file (default OUT_DIR/eval_lerf_<protocol>.json)")
    el.add_argument("--overwrite", action="store_true", help="replace an existing --json file")
    el.set_defaults(func=cmd_eval_lerf)
    es = evs.add_parser("scannet", help="ScanNet: per-Gaussian classes against the labelled mesh points")
    es.add_argument("out_dir", help="folder written by `extrinsplat build` for a ScanNet scene")
    es.add_argument("--labels", required=True, help="<scene>_vh_clean_2.labels.ply (Gaussian i = point i)")
    es.add_argument("--classes", type=int, choices=(19, 15, 10), default=19)
    es.add_argument("--eta", type=float, help="query match threshold η (default: the encoder's)")
    es.add_argument("--json", help="report file (default OUT_DIR/eval_scannet_<classes>.json)")
    es.add_argument("--overwrite", action="store_true", help="replace an existing --json file")
    es.set_defaults(func=cmd_eval_scannet)
    return parser


def main(argv: list[str] | None = None) -> int:
    from .semantics.vlm import VLMError

    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except BrokenPipeError:  # the reader went away (| head): stop quietly, as other tools do
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except (OSError, ValueError, KeyError, VLMError) as exc:
        message = str(exc.args[0] if isinstance(exc, KeyError) and exc.args else exc)
        print(f"extrinsplat {args.command}: error: {_in_cli_words(message)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"extrinsplat {args.command}: interrupted" + ("; run the same command again to resume" if args.command == "build" else ""),
              file=sys.stderr)  # fmt: skip
        return 130


# The library's hints name its keyword arguments; on the command line they are these options.
_CLI_WORDS = {"pass overwrite=True": "pass --overwrite", "pass allow_missing=True": "pass --allow-missing",
              "allow_missing=True": "--allow-missing", "pass merges_path=": "pass --clip-merges"}  # fmt: skip


def _in_cli_words(message: str) -> str:
    for python, option in _CLI_WORDS.items():
        message = message.replace(python, option)
    return message


if __name__ == "__main__":
    sys.exit(main())
