"""Render a real trained splat from an orbit of cameras and write PNGs of a few views.

    python examples/render_splat.py                       # biker.ply, 4 views, into out/render_splat
    python examples/render_splat.py --ply ../shared/data/splats/guitar.ply --views 8 --overwrite

The splats in ../shared/data/splats come without cameras and are y-down (the PlayCanvas
convention). The script builds its own cameras: an orbit around a robust centre of the
Gaussian means (the middle of their 1st-99th percentile box, so that a few stray Gaussians
far away do not move it), at a distance where that box fits the image, with image-up = world
-y. For each view it writes

    <name>_rgb.png     colour composited over --background
    <name>_alpha.png   accumulated opacity 1 - T (white = opaque)
    <name>_depth.png   expected view depth, colour-mapped (near = bright yellow, far = dark
                       blue), black where the alpha is below 0.5

and prints the time per view (the first view includes Numba's compilation when the kernels
are not cached yet). Only the public API is used: xs.load_ply, xs.Camera, xs.render.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image

import extrinsplat as xs

HERE = Path(__file__).resolve().parent
DEFAULT_PLY = HERE.parent.parent / "shared" / "data" / "splats" / "biker.ply"

# A few anchor colours of the "viridis" map (dark blue -> green -> yellow), interpolated linearly.
VIRIDIS = np.array(
    [
        [0.267, 0.005, 0.329],
        [0.283, 0.141, 0.458],
        [0.254, 0.265, 0.530],
        [0.207, 0.372, 0.553],
        [0.164, 0.471, 0.558],
        [0.128, 0.567, 0.551],
        [0.135, 0.659, 0.518],
        [0.267, 0.749, 0.441],
        [0.478, 0.821, 0.318],
        [0.741, 0.873, 0.150],
        [0.993, 0.906, 0.144],
    ]
)


def colormap(x: np.ndarray) -> np.ndarray:
    """Values in [0, 1] (any shape) -> RGB in [0, 1] (shape + (3,)), viridis-like, numpy only."""
    x = np.clip(np.nan_to_num(x), 0.0, 1.0) * (len(VIRIDIS) - 1)
    i = np.minimum(x.astype(np.int64), len(VIRIDIS) - 2)
    f = (x - i)[..., None]
    return VIRIDIS[i] * (1.0 - f) + VIRIDIS[i + 1] * f


def depth_image(depth: np.ndarray, alpha: np.ndarray, min_alpha: float = 0.5) -> np.ndarray:
    """(H, W) depth -> (H, W, 3) colours in [0, 1]: near bright, far dark, black where alpha < min_alpha.

    The range is the 1st-99th percentile of the depths of the opaque pixels, so a few stray
    Gaussians do not flatten the map."""
    out = np.zeros(depth.shape + (3,))
    solid = alpha >= min_alpha
    if not solid.any():
        return out
    lo, hi = np.percentile(depth[solid], [1, 99])
    t = (hi - depth) / max(hi - lo, 1e-12)  # 1 = near
    out[solid] = colormap(t[solid])
    return out


def to_png(path: Path, image: np.ndarray) -> None:
    """Write a float image in [0, 1], (H, W) or (H, W, 3), as an 8-bit PNG."""
    Image.fromarray(np.round(np.clip(image, 0.0, 1.0) * 255).astype(np.uint8)).save(path)


def robust_frame(means: np.ndarray, percentile: float) -> tuple[np.ndarray, np.ndarray]:
    """(centre (3,), half-size (3,)) of the box between the given low/high percentiles of the means."""
    lo = np.percentile(means, percentile, axis=0)
    hi = np.percentile(means, 100.0 - percentile, axis=0)
    return (lo + hi) / 2, (hi - lo) / 2


def orbit(
    centre: np.ndarray,
    half: np.ndarray,
    n_views: int,
    *,
    width: int,
    height: int,
    fov_x_deg: float,
    elevation_deg: float,
    margin: float,
    azimuth0_deg: float,
) -> list[xs.Camera]:
    """n_views cameras on a circle around the vertical (world y) axis through `centre`, looking
    at it from `elevation_deg` above the horizon, far enough that the box of half-sizes `half`
    fits the image with `margin` (1.0 = tight) from every direction. World y points down."""
    tan_x = math.tan(math.radians(fov_x_deg) / 2)
    tan_y = tan_x * height / width  # the same focal length on both axes
    r_xz = float(np.hypot(half[0], half[2]))  # the box's horizontal radius, from any azimuth
    h_y = float(half[1])
    el = math.radians(elevation_deg)
    # Seen from elevation el, the box spans at most r_xz sideways and h_y cos(el) + r_xz sin(el)
    # up and down; its near side is r_xz closer to the camera than the centre.
    half_w = r_xz
    half_h = h_y * math.cos(el) + r_xz * math.sin(el)
    distance = margin * max(half_w / tan_x, half_h / tan_y) + r_xz
    cams = []
    for i in range(n_views):
        a = math.radians(azimuth0_deg) + 2 * math.pi * i / n_views
        direction = np.array([math.cos(el) * math.sin(a), -math.sin(el), math.cos(el) * math.cos(a)])
        eye = centre + distance * direction  # -sin(el): above the centre, since y points down
        cams.append(
            xs.Camera.look_at(
                eye,
                centre,
                up=(0.0, -1.0, 0.0),
                width=width,
                height=height,
                fov_x_deg=fov_x_deg,
                name=f"view_{i:02d}",
            )
        )
    return cams


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--ply", type=Path, default=DEFAULT_PLY, help="INRIA 3DGS PLY file (default: %(default)s)")
    p.add_argument("--out", type=Path, default=Path("out/render_splat"), help="output folder (default: %(default)s)")
    p.add_argument("--overwrite", action="store_true", help="write into --out even if it is not empty")
    p.add_argument("--views", type=int, default=4, help="number of views around the splat (default: %(default)s)")
    p.add_argument("--width", type=int, default=480, help="image width in pixels (default: %(default)s)")
    p.add_argument("--height", type=int, default=640, help="image height in pixels (default: %(default)s)")
    p.add_argument("--fov", type=float, default=40.0, help="horizontal field of view, degrees (default: %(default)s)")
    p.add_argument("--elevation", type=float, default=10.0, help="camera elevation, degrees (default: %(default)s)")
    p.add_argument(
        "--azimuth", type=float, default=270.0, help="azimuth of the first view, degrees (default: %(default)s)"
    )
    p.add_argument("--margin", type=float, default=1.05, help="framing margin, 1 = tight (default: %(default)s)")
    p.add_argument(
        "--percentile",
        type=float,
        default=1.0,
        help="robust box: from this percentile to 100 minus it (default: %(default)s)",
    )
    p.add_argument(
        "--background",
        type=float,
        nargs=3,
        default=(1.0, 1.0, 1.0),
        metavar=("R", "G", "B"),
        help="background colour in [0, 1] (default: white)",
    )
    p.add_argument("--gsplat", action="store_true", help="use the GSPLAT raster preset instead of INRIA")
    args = p.parse_args(argv)
    if args.views < 1 or args.width < 1 or args.height < 1:
        p.error("--views, --width and --height must be positive")
    if not 0 < args.fov < 180:
        p.error("--fov must be between 0 and 180 degrees")
    if not 0 <= args.percentile < 50:
        p.error("--percentile must be in [0, 50)")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    out: Path = args.out
    if out.exists() and not out.is_dir():
        print(f"error: {out} exists and is not a folder", file=sys.stderr)
        return 2
    if out.is_dir() and any(out.iterdir()) and not args.overwrite:
        print(f"error: {out} is not empty; pass --overwrite to write into it anyway", file=sys.stderr)
        return 2
    try:
        g = xs.load_ply(args.ply)
    except xs.PlyFormatError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)

    centre, half = robust_frame(g.means, args.percentile)
    cams = orbit(
        centre,
        half,
        args.views,
        width=args.width,
        height=args.height,
        fov_x_deg=args.fov,
        elevation_deg=args.elevation,
        margin=args.margin,
        azimuth0_deg=args.azimuth,
    )
    settings = xs.GSPLAT if args.gsplat else xs.INRIA
    print(f"{args.ply.name}: {len(g):,} Gaussians, SH degree {g.sh_degree}")
    print(
        f"centre {np.round(centre, 3).tolist()}, half-size {np.round(half, 3).tolist()}, "
        f"camera distance {np.linalg.norm(cams[0].center - centre):.3f}"
    )
    background = np.asarray(args.background, dtype=np.float32)
    times = []
    for cam in cams:
        t0 = time.perf_counter()
        r = xs.render(g, cam, settings, background=background)
        dt = time.perf_counter() - t0
        times.append(dt)
        to_png(out / f"{cam.name}_rgb.png", r.rgb)
        to_png(out / f"{cam.name}_alpha.png", r.alpha)
        to_png(out / f"{cam.name}_depth.png", depth_image(r.depth, r.alpha))
        print(f"  {cam.name}: {cam.width}x{cam.height}  {dt * 1000:8.1f} ms  (coverage {np.mean(r.alpha > 0.5):.1%})")
    if len(times) > 1:
        print(f"median {np.median(times[1:]) * 1000:.1f} ms per view after the first; images in {out}")
    else:
        print(f"images in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
