"""What each subcommand of `extrinsplat` does: demo, info, render, build, query, edit, eval.

Each ``cmd_*`` function takes the parsed options (extrinsplat.build.cli.build_parser) and returns
the exit code; bad input raises ValueError or OSError, which cli.main prints as one line.
"""

from __future__ import annotations

import io
import json
import math
import re
import time
from pathlib import Path

import numpy as np

from extrinsplat import edit
from extrinsplat import index as index_api  # its query is looked up at each call
from extrinsplat.build.cluster import dask_client
from extrinsplat.build.pipeline import build_scene_index, load_scene, open_built
from extrinsplat.build.progress import plural
from extrinsplat.build.scene import cameras_at_resolution, describe_scene, trained_resolution
from extrinsplat.edit import highlight_render, keep
from extrinsplat.evaluation import lerf, scannet
from extrinsplat.evaluation.scannet import labels_from_selections
from extrinsplat.io.cameras import load_cameras, scale_cameras
from extrinsplat.io.files import save_png, write_atomically
from extrinsplat.io.formats import SUFFIXES, save_splat
from extrinsplat.io.ply import load_ply
from extrinsplat.masks.auto import AutoMaskSettings
from extrinsplat.masks.sam import sam_files
from extrinsplat.raster import render
from extrinsplat.semantics.encoders import ClipTextEncoder
from extrinsplat.semantics.vlm import CLIENTS, vlm_from_env


def cmd_demo(args) -> int:
    """`extrinsplat demo`: the whole method on a built-in synthetic scene (see build.demo).

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options of the subcommand (see build_parser).

    Returns
    -------
    int
        The exit code, 0.
    """
    # imported here: the demo module loads the synthetic scene generator (testing.synthetic),
    # about 5 % of the command's start-up, which the other subcommands do not need
    from extrinsplat.build.demo import run_demo

    w, h = args.size
    run_demo(
        args.out,
        seed=args.seed,
        n_views=args.views,
        gaussians_per_object=args.gaussians_per_object,
        width=w,
        height=h,
        overwrite=args.overwrite,
    )
    return 0


def cmd_info(args) -> int:
    """`extrinsplat info`: a PLY's Gaussian count, SH degree, bounds, opacity and scale, or a scene folder's summary.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options of the subcommand (see build_parser).

    Returns
    -------
    int
        The exit code, 0.
    """
    if Path(args.ply).is_dir():  # a scene folder: its cameras, photos, PLY and trained resolution
        for line in describe_scene(args.ply):
            print(line)
        return 0
    g = load_ply(args.ply)
    print(f"{args.ply}: {len(g):,} Gaussians, SH degree {g.sh_degree}")
    if len(g):
        lo, hi = g.means.min(axis=0), g.means.max(axis=0)
        print(f"  bounds  min {np.array2string(lo, precision=3)}  max {np.array2string(hi, precision=3)}")
        print(f"  opacity median {np.median(g.opacities):.3f}; max scale median {np.median(g.scales.max(axis=1)):.4g}")
    return 0


RENDER_MARKER = ".extrinsplat-render"  # marks a folder `render` made (the demo has its own)


def cmd_render(args) -> int:
    """`extrinsplat render`: one PNG per camera of a PLY rendered from a scene's cameras.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options of the subcommand (see build_parser).

    Returns
    -------
    int
        The exit code, 0.

    Raises
    ------
    ValueError, OSError
        For options that do not fit and files that cannot be used (main prints them as one line).

    """
    # imported here: the demo module loads the synthetic scene generator (testing.synthetic),
    # about 5 % of the command's start-up, which the other subcommands do not need
    from extrinsplat.build.demo import prepare_out_dir

    g = load_ply(args.ply)
    cams = load_cameras(args.cameras)
    if args.scale is None:  # the resolution the scene was trained at (cfg_args beside the cameras)
        folder = Path(args.cameras) if Path(args.cameras).is_dir() else Path(args.cameras).parent
        resolution = trained_resolution(folder)
        if resolution is not None:
            cams = cameras_at_resolution(cams, resolution)
    elif args.scale != 1.0:
        cams = scale_cameras(cams, args.scale)
    jobs = list(zip(cams, _unique_names(cams)))  # named by the full list, whatever --views picks
    if args.views is not None:
        wanted = {
            v.strip() for arg in args.views for v in arg.split(",") if v.strip()
        }  # "0 5" or "0,5", as query takes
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
        print(
            f"{path}  {cam.width}x{cam.height}  {ms:.1f} ms"
            + ("  (with loading the compiled kernels)" if k == 0 else "")
        )
    return 0


def _unique_names(cams) -> list[str]:
    """Output file stems, one per camera and all distinct.

    The camera names, numbered by the camera's place where several cameras share one (a rig of
    cameras whose images have the same stem in different folders), with a further suffix where
    that meets another name.
    """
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
                raise ValueError(
                    f"--views: no camera named or numbered {item!r} (there are {len(names)}, e.g. {names[0]!r})"
                )
        return out
    if not len(selection):
        return []
    views = index.key_views[int(selection.objects[0])]
    return [names.index(views[0])] if views and views[0] in names else [0]


# -- build -------------------------------------------------------------------------------------


def _vlm_of(args):
    if args.vlm_url or args.vlm_model or args.vlm_api:
        if not args.vlm_model:
            raise ValueError("--vlm-model is required with --vlm-url / --vlm-api (the model name the server knows)")
        api = args.vlm_api or "openai"
        return CLIENTS[api](model=args.vlm_model, base_url=args.vlm_url)
    if args.hypotheses:
        return None
    return vlm_from_env()


def cmd_build(args) -> int:
    """`extrinsplat build`: the resumable build of a scene's index (build_scene_index).

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options of the subcommand (see build_parser).

    Returns
    -------
    int
        The exit code, 0.

    Raises
    ------
    ValueError, OSError
        For options that do not fit and files that cannot be used (main prints them as one line).

    """
    if args.masks and (args.sam_encoder or args.sam_decoder):
        raise ValueError("give --masks or --sam-encoder/--sam-decoder, not both")
    if args.sam and (args.masks or args.sam_encoder or args.sam_decoder):
        raise ValueError("give --sam or --masks or --sam-encoder/--sam-decoder, one of them")
    if args.clip and (args.clip_model or args.clip_merges):
        raise ValueError("give --clip (a Hub id or folder) or --clip-model/--clip-merges, not both")
    if args.revision and not (args.sam or args.clip):
        raise ValueError("--revision pins the Hub repositories of --sam and --clip: give one of them")
    if bool(args.sam_encoder) != bool(args.sam_decoder):
        raise ValueError("SAM needs both --sam-encoder and --sam-decoder")
    if args.hypotheses and (args.vlm_url or args.vlm_model or args.vlm_api):
        raise ValueError("give --hypotheses or a VLM (--vlm-url / --vlm-model), not both")
    if args.encoder == "clip" and not (args.clip_model or args.clip):
        raise ValueError("--encoder clip needs --clip (a Hub id or folder) or --clip-model (CLIP's text tower as ONNX)")
    vlm = _vlm_of(args)
    scenes = [args.scene] if isinstance(args.scene, str) else list(args.scene)
    if len(scenes) > 1 and (args.ply or args.masks):
        raise ValueError("a batch of scenes takes neither --ply nor --masks (each scene's own files are used)")
    names = [Path(s).resolve().name for s in scenes]
    if len(set(names)) != len(names):
        raise ValueError(f"a batch needs scene folders of distinct names (each is built into OUT/<name>): {names}")
    with dask_client(getattr(args, "dask", None), getattr(args, "workers", None)) as client:
        for scene_dir, name in zip(scenes, names):
            out = args.out if len(scenes) == 1 else str(Path(args.out) / name)
            _build_one(args, scene_dir, out, vlm, client)
    return 0


def _build_one(args, scene_dir: str, out: str, vlm, client) -> None:
    """One scene of `extrinsplat build` into `out`, on `client` when given."""
    scene = load_scene(scene_dir, args.iteration, ply=args.ply, images=args.images, scale=args.scale)
    masks = args.masks[0] if args.masks and len(args.masks) == 1 else args.masks
    sam = (args.sam_encoder, args.sam_decoder) if args.sam_encoder else None
    if args.sam:  # downloaded (or read from the Hub cache) now; the model loads when masks are made
        sam = sam_files(args.sam, revision=args.revision)
    encoder = ClipTextEncoder.from_pretrained(args.clip, args.revision) if args.clip else args.encoder
    settings = AutoMaskSettings(points_per_side=args.points_per_side) if sam else None
    result = build_scene_index(
        scene,
        out,
        masks=masks,
        sam=sam,
        sam_settings=settings,
        vlm=vlm,
        hypotheses=args.hypotheses,
        encoder=encoder,
        clip_model=args.clip_model,
        clip_merges=args.clip_merges,
        views=args.views,
        tau_h=args.tau_h,
        tau_alpha=args.tau_alpha,
        neutral=args.neutral,
        n_key_views=args.key_views,
        allow_missing=args.allow_missing,
        overwrite=args.overwrite,
        quiet=args.quiet,
        client=client,
    )
    print(f"{result.index_path}: {plural(len(result.index), 'object')}; contact sheet {result.out_dir / 'index.html'}")


# -- query ---------------------------------------------------------------------------------------


def _select(built, text: str, args):
    return index_api.query(
        built.index,
        text,
        built.encoder,
        threshold=args.threshold,
        top_k=args.top_k,
        best_if_none=args.best_if_none,
        rule=getattr(args, "rule", None),
    )


def _print_selection(built, sel, threshold) -> None:
    index = built.index
    if not len(sel):
        if sel.closest_id is None:
            print(f"{sel.text!r}: no object matches (rule {sel.rule}; no object has nouns)")
            return
        o = index.object_ids.index(sel.closest_id)
        print(
            f"{sel.text!r}: no object matches (rule {sel.rule}); closest {sel.closest_id} "
            f"[{', '.join(index.nouns[o])}] score {sel.closest_score:.3f}, "
            f"{-sel.closest_margin:.3f} short of the rule's bar"
        )
        return
    print(
        f"{sel.text!r}: {len(sel)} object{'' if len(sel) == 1 else 's'}, {len(sel.gaussians):,} Gaussians "
        f"(rule {sel.rule})"
    )
    for o, oid, score, margin, noun in zip(sel.objects, sel.object_ids, sel.scores, sel.margins, sel.nouns):
        nouns = ", ".join(index.nouns[int(o)])
        print(
            f"  {oid:<10} {score:6.3f}  margin {margin:+.3f}  {noun:<20} [{nouns}]  {index.sizes()[int(o)]:,} Gaussians"
        )


def _write_ids(folder: Path, sel, write_empty: bool = True) -> list[Path]:
    """selection.json always; ids.npy and ids.txt when something matched or `write_empty` (stale ones removed)."""
    written = []
    ids_files = [folder / "ids.npy", folder / "ids.txt"]
    if len(sel) or write_empty:
        buffer = io.BytesIO()
        np.save(buffer, sel.gaussians.astype(np.int64), allow_pickle=False)
        write_atomically(ids_files[0], lambda f: f.write(buffer.getvalue()), overwrite=True)
        text = "".join(f"{i}\n" for i in sel.gaussians.tolist()).encode()
        write_atomically(ids_files[1], lambda f: f.write(text), overwrite=True)
        written += ids_files
    else:
        for f in ids_files:  # an earlier answer's ids must not pass for this one's
            f.unlink(missing_ok=True)
    summary = {
        "text": sel.text,
        "rule": sel.rule,
        "objects": list(sel.object_ids),
        "scores": [float(s) for s in sel.scores],
        "margins": [float(m) for m in sel.margins],
        "nouns": list(sel.nouns),
        "n_gaussians": len(sel.gaussians),
        "closest": {
            "object": sel.closest_id,
            "score": None if sel.closest_id is None else float(sel.closest_score),
            "margin": None if sel.closest_id is None else float(sel.closest_margin),
        },
    }
    data = json.dumps(summary, indent=1).encode()
    write_atomically(folder / "selection.json", lambda f: f.write(data), overwrite=True)
    return written + [folder / "selection.json"]


def cmd_query(args) -> int:
    """`extrinsplat query`: per text the Gaussians selected (ids, renders, optionally a PLY).

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options of the subcommand (see build_parser).

    Returns
    -------
    int
        The exit code, 0.

    Raises
    ------
    ValueError, OSError
        For options that do not fit and files that cannot be used (main prints them as one line).

    """
    if args.ply and len(args.text) > 1:
        raise ValueError("--ply writes one selection: give one query text")
    if args.ply:
        _check_splat_suffix(args.ply, "--ply")
    if args.ply and Path(args.ply).exists() and not args.overwrite:
        raise FileExistsError(f"{args.ply}: file exists; pass --overwrite to replace it")
    built = open_built(args.out_dir)
    out_root = Path(args.out) if args.out else Path(args.out_dir) / "queries"
    if not args.out and out_root.is_symlink():  # the build folder's own results stay in it
        raise ValueError(f"{out_root}: is a symbolic link; results are not written through it (move it away)")
    folders = _result_folders(out_root, args.text)
    if args.out and not args.overwrite:  # a folder the user named: its results are not replaced unasked
        taken = [f for f in folders if f.exists() and any(f.iterdir())]
        if taken:
            raise FileExistsError(f"{taken[0]}: holds earlier results; pass --overwrite to replace them")
    for text, folder in zip(args.text, folders):
        sel = _select(built, text, args)
        _print_selection(built, sel, args.threshold)
        folder.mkdir(parents=True, exist_ok=True)
        written = _write_ids(folder, sel, write_empty=args.write_empty)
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
            save_splat(args.ply, keep(built.scene.gaussians, sel.gaussians), overwrite=args.overwrite)
            written.append(Path(args.ply))
        print(f"  wrote {', '.join(str(p) for p in written)}")
    return 0


# -- edit ------------------------------------------------------------------------------------------


def cmd_edit(args) -> int:
    """`extrinsplat edit`: edit the Gaussians a text or an ids file selects, write a new PLY.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options of the subcommand (see build_parser).

    Returns
    -------
    int
        The exit code, 0.

    Raises
    ------
    ValueError, OSError
        For options that do not fit and files that cannot be used (main prints them as one line).

    """
    out = Path(args.out)
    _check_splat_suffix(out, "--out")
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
    save_splat(out, edited, overwrite=args.overwrite)
    print(f"{out}: {len(ids):,} of {len(g):,} Gaussians {what}; {len(edited):,} Gaussians written")
    return 0


def _check_splat_suffix(path, option: str) -> None:
    """Refuse, before any work, a file name whose suffix names no splat format (io.formats)."""
    if not str(path).lower().endswith(SUFFIXES):
        raise ValueError(f"{option} {path}: the suffix picks the format: .ply (INRIA), .compressed.ply, .spz or .splat")


def _read_ids(path: Path, n: int):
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
    """Check, before the evaluation runs, that --eta is a cosine and --json can be written.

    An existing --json file is replaced only with --overwrite.
    """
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
    """The value with every non-finite float (NaN: nothing to score) as None.

    So the report is strict JSON (null) that every parser reads.
    """
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _write_report(args, default_name: str, report: dict) -> None:
    """Write the evaluation report as JSON.

    To --json (never overwritten without --overwrite), or else to OUT_DIR/default_name (replaced:
    it belongs to the run).
    """
    path = Path(args.json) if args.json else Path(args.out_dir) / default_name
    plain = json.loads(json.dumps(report, default=float))  # NumPy scalars as Python ones (NaN kept)
    data = json.dumps(_json_ready(plain), indent=1, allow_nan=False).encode()
    write_atomically(path, lambda f: f.write(data), overwrite=args.overwrite or not args.json)
    print(f"wrote {path}")


def cmd_eval_lerf(args) -> int:
    """`extrinsplat eval lerf`: LERF-OVS mIoU and accuracy of a built LERF scene.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options of the subcommand (see build_parser).

    Returns
    -------
    int
        The exit code, 0.

    Raises
    ------
    ValueError, OSError
        For options that do not fit and files that cannot be used (main prints them as one line).

    """
    _check_eval_args(args)
    built = open_built(args.out_dir)
    annotations = lerf.load_lerf_annotations(args.labels, scene=None if args.partial else "auto")
    if not any(a.masks for a in annotations):
        raise ValueError(f"{args.labels}: the label files name no (frame, category) pair to evaluate")
    scene = built.scene
    cams = lerf.cameras_for_frames(scene.cameras, annotations)

    def select(text: str):
        return index_api.query(
            built.index,
            text,
            built.encoder,
            threshold=args.eta,
            best_if_none=args.best_if_none,
            rule=getattr(args, "rule", "paper"),
        ).gaussians

    result = lerf.evaluate_lerf(
        scene.gaussians, cams, annotations, select, protocol=args.protocol, threshold=args.threshold
    )
    print(
        f"LERF-OVS ({result.protocol}, mask threshold {result.threshold}): {len(result.pairs)} (frame, category) pairs"
    )
    for p in result.pairs:
        print(f"  {p.frame:<14} {p.category:<28} IoU {p.iou:.3f}  ({p.n_selected:,} Gaussians)")
    print(f"mIoU {result.miou:.4f}  Acc@0.25 {result.acc_25:.4f}  Acc@0.5 {result.acc_50:.4f}")
    _write_report(args, f"eval_lerf_{result.protocol}.json", result.summary())
    return 0


def selection_labels(index, encoder, class_names, threshold=None, rule="paper"):
    """Per-Gaussian classes predicted by querying each class name.

    A Gaussian takes the class of the best-scoring object that holds it.

    Parameters
    ----------
    index : ExtrinsicIndex
        The index.
    encoder : TextEncoder
        Its text encoder.
    class_names : sequence of str
        The classes, queried in order (class c + 1 is class_names[c]).
    threshold : float, optional
        The match threshold η (default: the encoder's).
    rule : {"paper", "relative"}, optional
        The query rule; the paper protocol's Eq. (6) by default.

    Returns
    -------
    np.ndarray
        (N,) int64 classes 1..C, 0 where no class selects the Gaussian.
    """
    selections = index_api.query(index, list(class_names), encoder, threshold=threshold, rule=rule)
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
    """`extrinsplat eval scannet`: ScanNet per-class IoU and accuracy of a built scene.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options of the subcommand (see build_parser).

    Returns
    -------
    int
        The exit code, 0.

    Raises
    ------
    ValueError, OSError
        For options that do not fit and files that cannot be used (main prints them as one line).

    """
    _check_eval_args(args)
    built = open_built(args.out_dir)
    gt = scannet.load_scannet_labels(args.labels)
    if len(gt) != built.index.n_gaussians:
        raise ValueError(
            f"{args.labels}: {len(gt):,} labelled points but the scene has {built.index.n_gaussians:,} Gaussians "
            "(the protocol needs Gaussian i = point i of the labelled mesh)"
        )
    names = scannet.class_names(args.classes)
    pred = selection_labels(built.index, built.encoder, names, args.eta, rule=getattr(args, "rule", "paper"))
    result = scannet.evaluate_scannet(pred, gt, built.scene.gaussians, n_classes=args.classes)
    if not result.present:
        raise ValueError(
            f"{args.labels}: no evaluated Gaussian has a class of the {args.classes}-class subset; nothing to score"
        )
    print(
        f"ScanNet {args.classes} classes: {result.n_evaluated:,} Gaussians evaluated, "
        f"{result.n_ignored:,} ignored (opacity < 0.1)"
    )
    for name in result.present:
        print(f"  {name:<16} IoU {result.class_iou[name]:.3f}  Acc {result.class_acc[name]:.3f}")
    print(f"mIoU {result.miou:.4f}  mAcc {result.macc:.4f}")
    _write_report(args, f"eval_scannet_{args.classes}.json", result.summary())
    return 0


def cmd_eval_views(args) -> int:
    """`extrinsplat eval views SCENE --masks DIR --object NAME --ids FILE`: a selection against view masks.

    The NVOS / SPIn-NeRF protocol of `extrinsplat.evaluation.views`: in every view with a mask of
    the object, a pixel is selected where the selection holds at least --threshold of its
    rendered weight; IoU and accuracy per view, their means and the worst view, per split.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options of the subcommand (see build_parser).

    Returns
    -------
    int
        The exit code, 0.

    Raises
    ------
    ValueError, OSError
        For options that do not fit and files that cannot be used (main prints them as one line).
    """
    from extrinsplat.evaluation.views import load_view_masks, score_views

    if not 0.0 < args.threshold <= 1.0:
        raise ValueError(f"--threshold must be in (0, 1], got {args.threshold}")
    _check_eval_args(args)
    masks = load_view_masks(args.masks, args.object, split=args.split)
    if not masks:
        raise ValueError(f"{args.masks}: no view of the {args.split!r} split has a mask of {args.object!r}")
    scene = load_scene(args.scene, ply=args.ply, images=args.images)
    names = {c.name for c in scene.cameras}
    missing = sorted(set(masks) - names)
    if missing:
        raise ValueError(f"{args.masks}: views {', '.join(missing)} are not cameras of the scene")
    ids = _read_ids(Path(args.ids), len(scene.gaussians))
    result = score_views(scene.gaussians, scene.cameras, ids, masks, threshold=args.threshold)
    print(f"{args.object}: {ids.size:,} Gaussians scored in {len(result.per_view)} views (share >= {args.threshold})")
    for name, s in result.per_view.items():
        print(f"  {name:<20} {s.split:<8} IoU {s.iou:.3f}  Acc {s.accuracy:.3f}")
    report = result.summary()
    for split in sorted({s.split for s in result.per_view.values()} - {""}):
        part = result.subset(split)
        report[f"{split}_miou"] = round(part.miou, 4)
        print(f"{split:<8} mIoU {part.miou:.4f} ({len(part.per_view)} views)")
    print(f"mIoU {result.miou:.4f}  worst {report['min_iou']:.4f}  mAcc {result.macc:.4f}")
    if args.json:
        _write_report(args, "", report)
    return 0


def cmd_view(args) -> int:
    """`extrinsplat view INDEX_DIR|PLY`: the web viewer (extrinsplat.viewer), until Ctrl-C."""
    try:
        from extrinsplat.viewer import open_state
        from extrinsplat.viewer.server import ViewerServer
    except ImportError as e:  # viser is the optional extra
        raise ValueError(f"the viewer needs viser: pip install 'extrinsplat[viewer]' ({e})") from None
    state = open_state(args.source)
    ViewerServer(state, host=args.host, port=args.port, render=args.render, max_side=args.max_side).serve_forever()
    return 0


def _photo_size(cam) -> tuple[int, int] | None:
    """(width, height) of a camera's photo file as it opens, or None without one."""
    if not cam.image_path or not Path(cam.image_path).is_file():
        return None
    from PIL import Image

    with Image.open(cam.image_path) as im:
        return im.size


def cmd_select(args) -> int:
    """`extrinsplat select SCENE --view NAME --box ... --nouns ... --out DIR`: a prompted object, indexed."""
    from extrinsplat.build.encoders import make_encoder
    from extrinsplat.build.manifest import write_json
    from extrinsplat.viewer import ViewerState, parse_nouns

    nouns = parse_nouns(args.nouns)
    if not nouns:
        raise ValueError("--nouns: give at least one noun, e.g. --nouns 'mug,cup'")
    if args.box is None and args.points is None:
        raise ValueError("give --box x0,y0,x1,y1 and/or --points x,y[,x,y...]")
    scene = load_scene(args.scene, ply=args.ply, images=args.images)
    out = Path(args.out)
    if (out / "index.npz").is_file():
        built = open_built(out)
        built.index.check_scene(scene.gaussians)
        index, encoder = built.index, built.encoder
    else:
        out.mkdir(parents=True, exist_ok=True)
        index, encoder = None, make_encoder({"kind": "minilm"})
        write_json(out / "scene.json", scene.source)
    names = [c.name for c in scene.cameras]
    if args.view not in names:
        raise ValueError(f"--view {args.view!r}: no such camera; the cameras are {', '.join(names[:8])}...")
    v = names.index(args.view)
    cam = scene.cameras[v]
    size = _photo_size(cam)
    # the prompt is in the pixels of the photo file; the camera may be at the trained resolution
    sx, sy = (cam.width / size[0], cam.height / size[1]) if size else (1.0, 1.0)
    box = None if args.box is None else np.asarray(args.box, np.float64) * [sx, sy, sx, sy]
    points = None if args.points is None else np.asarray(args.points, np.float64).reshape(-1, 2) * [sx, sy]
    state = ViewerState(scene.gaussians, scene.cameras, index, encoder, out, scene.image)
    t0 = time.perf_counter()
    result = state.prompt(v, box=box, points=points, rounds=args.rounds)
    oid = state.add_pending(nouns)
    print(
        f"{oid}: {result.gaussians.size:,} Gaussians from view {args.view!r} ({len(result.views)} views, "
        f"{time.perf_counter() - t0:.1f} s), nouns {', '.join(nouns)}"
    )
    print(f"wrote {out / 'index.npz'} ({len(state.index)} objects) and the masks in {out / 'prompted' / oid}")
    return 0
