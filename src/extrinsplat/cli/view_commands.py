"""`extrinsplat view` and `extrinsplat select`: the web viewer, and the prompted route as a command."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from extrinsplat.build.pipeline import load_scene, open_built


def cmd_view(args) -> int:
    """`extrinsplat view INDEX_DIR|PLY`: the web viewer (extrinsplat.viewer), until Ctrl-C."""
    try:
        from extrinsplat.viewer import open_state
        from extrinsplat.viewer.server import ViewerServer
    except ImportError as e:  # viser is the optional extra
        raise ValueError(f"the viewer needs viser: pip install 'extrinsplat[viewer]' ({e})") from None
    state = open_state(args.source)
    ViewerServer(
        state, host=args.host, port=args.port, render=args.render, max_side=args.max_side, moving_side=args.moving_side
    ).serve_forever()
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
    options = {k: getattr(args, k) for k in ("min_visible", "behind_tol") if getattr(args, k, None) is not None}
    result = state.prompt(v, box=box, points=points, rounds=args.rounds, rule=args.rule, **options)
    oid = state.add_pending(nouns)
    print(
        f"{oid}: {result.gaussians.size:,} Gaussians from view {args.view!r} ({len(result.views)} views, "
        f"{time.perf_counter() - t0:.1f} s), nouns {', '.join(nouns)}"
    )
    print(f"wrote {out / 'index.npz'} ({len(state.index)} objects) and the masks in {out / 'prompted' / oid}")
    return 0
