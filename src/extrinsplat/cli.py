"""The `extrinsplat` command: demo, render, info."""

from __future__ import annotations

import argparse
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
    if args.views:
        wanted = set(args.views)
        cams = [c for i, c in enumerate(cams) if c.name in wanted or str(i) in wanted]
        if not cams:
            print(f"no camera named or numbered {sorted(wanted)} in {args.cameras}", file=sys.stderr)
            return 2
    out = Path(args.out)
    prepare_out_dir(out, args.overwrite)
    background = (1.0, 1.0, 1.0) if args.white else (0.0, 0.0, 0.0)
    for cam, name in zip(cams, _unique_names(cams)):
        t = time.perf_counter()
        result = render(g, cam, background=background)
        ms = 1e3 * (time.perf_counter() - t)
        path = save_png(out / f"{name}.png", result.rgb, overwrite=True)
        print(f"{path}  {cam.width}x{cam.height}  {ms:.1f} ms")
    return 0


def _unique_names(cams) -> list[str]:
    """Output file stems: the camera names, numbered where several cameras share one (a rig of
    cameras whose images have the same stem in different folders)."""
    names = [c.name or "view" for c in cams]
    repeated = {n for n in names if names.count(n) > 1}
    return [f"{i:04d}_{n}" if n in repeated else n for i, n in enumerate(names)]


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="extrinsplat", description="Text-searchable 3D Gaussian Splatting scenes.")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="run the method on a built-in synthetic scene (no network, no models)")
    demo.add_argument("--out", default="demo_out", help="output folder (default: demo_out)")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--views", type=_positive_int, default=24)
    demo.add_argument("--gaussians-per-object", type=_positive_int, default=3000)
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
    rend.add_argument("--overwrite", action="store_true")
    rend.set_defaults(func=cmd_render)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (FileNotFoundError, FileExistsError, ValueError) as exc:
        print(f"extrinsplat {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
