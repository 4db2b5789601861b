"""Render the held-out views of the real Snow Miku 3DGS scene and compare them with the photos.

The scene (`../shared/data/snowmiku/trained/point_cloud.ply`, 105,308 Gaussians, SH degree 1) was
trained at 248x186 on 84 of the 97 photos; every 8th photo in file-name order (13 views) was held
out. This script renders those 13 views with the INRIA rules and a black background, clamps the
render to [0, 1], and prints the PSNR against the photo resized with PIL LANCZOS to the same size.
It writes one `render | photo` PNG per view into the output folder.

    python examples/snowmiku_heldout.py                      # 248x186, the training size
    python examples/snowmiku_heldout.py --scale 2            # 495x371
    python examples/snowmiku_heldout.py --exact-exp --out out/exact --overwrite

See docs/real_scene.md for the measured numbers.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image

import extrinsplat as xs

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / "shared" / "data" / "snowmiku"

# Training size of the scene (1/4 of the 990x742 photos) and twice that.
SIZES = {1: (248, 186), 2: (495, 371)}
HOLDOUT_EVERY = 8  # INRIA --eval, llffhold = 8

# Per-view held-out PSNR at 248x186 reported by the scene's own trainer (trained/README.md).
README_PSNR_248 = {
    "20240212_003919": 29.79, "20240212_003927": 33.41, "20240212_003936": 31.05,
    "20240212_003946": 22.56, "20240212_003956": 19.38, "20240212_004006": 33.12,
    "20240212_004014": 30.70, "20240212_004023": 28.31, "20240212_004037": 29.71,
    "20240212_004053": 28.65, "20240212_004107": 31.85, "20240212_004121": 30.73,
    "20240212_004138": 25.48,
}  # fmt: skip


def heldout_cameras(data: Path, size: tuple[int, int]) -> list[tuple[int, xs.Camera]]:
    """(index in file-name order, camera scaled to `size`) of every held-out view."""
    cams = sorted(xs.load_cameras(data / "sparse" / "0"), key=lambda c: c.name)
    cams = xs.scale_cameras(cams, size)
    return [(i, cams[i]) for i in range(0, len(cams), HOLDOUT_EVERY)]


def load_photo(cam: xs.Camera, data: Path) -> np.ndarray:
    """The view's photo resized with LANCZOS to the camera size, float32 in [0, 1]."""
    path = Path(cam.image_path) if cam.image_path else data / "images" / f"{cam.name}.jpg"
    with Image.open(path) as im:
        im = im.convert("RGB").resize((cam.width, cam.height), Image.LANCZOS)
        return np.asarray(im, np.float32) / 255.0


def psnr(render: np.ndarray, photo: np.ndarray) -> float:
    """10 log10(1 / MSE) over all pixels and channels, images in [0, 1]."""
    mse = float(np.mean((render.astype(np.float64) - photo) ** 2))
    return 10.0 * np.log10(1.0 / mse)


def to_uint8(img: np.ndarray) -> np.ndarray:
    return (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help=f"the snowmiku folder (default: {DEFAULT_DATA})")
    ap.add_argument(
        "--out",
        type=Path,
        default=Path("out/snowmiku_heldout"),
        help="output folder for the render | photo PNGs (default: out/snowmiku_heldout)",
    )
    ap.add_argument(
        "--scale", type=int, choices=sorted(SIZES), default=1, help="1: 248x186 (training size), 2: 495x371"
    )
    ap.add_argument("--exact-exp", action="store_true", help="libm exp in compositing instead of the fast polynomial")
    ap.add_argument("--overwrite", action="store_true", help="allow writing into a non-empty output folder")
    args = ap.parse_args(argv)

    ply = args.data / "trained" / "point_cloud.ply"
    if not ply.is_file() or not (args.data / "sparse" / "0").is_dir():
        print(
            f"error: {args.data} does not look like the snowmiku folder (need trained/point_cloud.ply "
            "and sparse/0); pass --data",
            file=sys.stderr,
        )
        return 2
    if args.out.exists() and not args.out.is_dir():
        print(f"error: {args.out} exists and is not a folder", file=sys.stderr)
        return 2
    if args.out.is_dir() and any(args.out.iterdir()) and not args.overwrite:
        print(f"error: {args.out} is not empty; pass --overwrite or choose another --out", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)

    settings = xs.INRIA.with_(exact_exp=True) if args.exact_exp else xs.INRIA
    size = SIZES[args.scale]
    g = xs.load_ply(ply)
    views = heldout_cameras(args.data, size)
    cam0 = views[0][1]
    print(
        f"{len(g):,} Gaussians (SH degree {g.sh_degree}), {len(views)} held-out views at {size[0]}x{size[1]}, "
        f"fx={cam0.fx:.2f} fy={cam0.fy:.2f} cx={cam0.cx:.2f} cy={cam0.cy:.2f}, "
        f"{'exact' if args.exact_exp else 'fast'} exp"
    )

    show_readme = args.scale == 1
    header = f"{'idx':>3}  {'view':<16} {'PSNR dB':>8}" + (f" {'trainer':>8} {'diff':>6}" if show_readme else "")
    print(header + f" {'ms':>6}")
    print("-" * (len(header) + 7))
    values = []
    for i, cam in views:
        t0 = time.perf_counter()
        rgb = np.clip(xs.render(g, cam, settings=settings, background=(0.0, 0.0, 0.0)).rgb, 0.0, 1.0)
        ms = 1e3 * (time.perf_counter() - t0)
        photo = load_photo(cam, args.data)
        value = psnr(rgb, photo)
        values.append(value)
        line = f"{i:>3}  {cam.name:<16} {value:8.3f}"
        if show_readme:
            ref = README_PSNR_248[cam.name]
            line += f" {ref:8.2f} {value - ref:+6.2f}"
        print(line + f" {ms:6.0f}")
        pair = np.concatenate([to_uint8(rgb), to_uint8(photo)], axis=1)
        Image.fromarray(pair).save(args.out / f"heldout_{i:02d}_{cam.name}_render_vs_photo.png")
    print("-" * (len(header) + 7))
    mean = f"{'':>3}  {'mean':<16} {np.mean(values):8.3f}"
    if show_readme:
        ref = float(np.mean(list(README_PSNR_248.values())))
        mean += f" {ref:8.2f} {np.mean(values) - ref:+6.2f}"
    print(mean)
    print(f"wrote {len(views)} render | photo PNGs to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
