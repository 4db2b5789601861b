"""What each subcommand of `extrinsplat` does: demo, info, render, build, query, edit, eval.

Each ``cmd_*`` function takes the parsed options (extrinsplat.cli.app.build_parser) and returns
the exit code; bad input raises ValueError or OSError, which cli.main prints as one line.
"""

from __future__ import annotations

import re
import time
from pathlib import Path

import numpy as np

from extrinsplat.build.cluster import dask_client
from extrinsplat.build.pipeline import build_scene_index, load_scene
from extrinsplat.build.progress import plural
from extrinsplat.build.scene import cameras_at_resolution, describe_scene, trained_resolution
from extrinsplat.io.cameras import load_cameras, scale_cameras
from extrinsplat.io.files import save_png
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
