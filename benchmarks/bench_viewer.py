"""Viewer benchmark: how interactive the web viewer (extrinsplat.viewer) stays, per drawing mode.

Workloads
  demo      the demo's synthetic scene (6 objects x 3000 Gaussians, 24 views), the default of
            `extrinsplat demo`
  snowmiku  the real trained scene ../shared/data/snowmiku/trained (105,308 Gaussians), seen
            from its own cameras

Modes
  server    a frame of this project's rasterizer for a moved browser camera, as the viewer's
            frame worker makes it: render the displayed Gaussians (the selection highlighted)
            at a frame size and encode the JPEG it sends; frames/s = 1 / (render + encode).
            The camera moves along the training cameras, so every frame is a new view.
  splats    the browser draws the Gaussians itself (WebGL, its own GPU); the server's cost is
            only on a change of the selection: the displayed Gaussians and viser's arrays
            (covariances, colours), timed here. The browser's frame rate is the GPU's and is
            not measured on this machine (headless Chromium draws with SwiftShader on the CPU).

    python benchmarks/bench_viewer.py                          # both workloads, 2 threads
    python benchmarks/bench_viewer.py --workload demo --sizes 640 --threads 2
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import time
from pathlib import Path

import numba
import numpy as np
from PIL import Image

import extrinsplat as xs
from extrinsplat.io.files import to_uint8
from extrinsplat.viewer.frames import browser_camera, camera_pose
from extrinsplat.viewer.server import splat_arrays
from extrinsplat.viewer.state import ViewerState

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def demo_state() -> ViewerState:
    from extrinsplat.testing import synthetic

    scene = synthetic.make_scene(n_objects=6, gaussians_per_object=3000, n_views=24, width=320, height=240, seed=0)
    state = ViewerState(scene.gaussians, scene.cameras)
    state._set(np.flatnonzero(scene.labels[0] == 1), state.answer)  # one true object highlighted
    return state


def snowmiku_state() -> ViewerState:
    folder = DATA / "snowmiku"
    g = xs.load_ply(folder / "trained" / "point_cloud.ply")
    cams = xs.load_cameras(folder / "cameras.json")
    state = ViewerState(g, cams)
    centre = np.median(g.means, axis=0)
    state._set(np.argsort(np.linalg.norm(g.means - centre, axis=1))[: len(g) // 10], state.answer)  # 10 % lit
    return state


def server_fps(state: ViewerState, side: int, n_frames: int) -> dict:
    """Median seconds of a frame (render + JPEG) of `side` pixels on its longer side along the training cameras."""
    _, g = state.display()
    cams = state.cameras
    ref = cams[0]
    w, h = (
        (side, round(side * ref.height / ref.width))
        if ref.width >= ref.height
        else (round(side * ref.width / ref.height), side)
    )
    render_s, encode_s = [], []
    for i in range(n_frames + 1):
        position, wxyz, fov = camera_pose(cams[i % len(cams)])
        cam = browser_camera(position, wxyz, fov, w, h)
        t0 = time.perf_counter()
        rgb = xs.render(g, cam).rgb
        t1 = time.perf_counter()
        Image.fromarray(to_uint8(rgb)).save(io.BytesIO(), format="JPEG", quality=90)
        t2 = time.perf_counter()
        if i:  # the first frame compiles
            render_s.append(t1 - t0)
            encode_s.append(t2 - t1)
    frame = float(np.median(np.add(render_s, encode_s)))
    return dict(
        size=f"{w}x{h}",
        render_ms=1e3 * float(np.median(render_s)),
        encode_ms=1e3 * float(np.median(encode_s)),
        fps=1.0 / frame,
    )


def splat_update(state: ViewerState, repeats: int = 3) -> dict:
    """Seconds the server spends on a change of the selection in splats mode."""
    times = []
    for _ in range(repeats):
        state.set_mode("highlight")  # a new version: the displayed Gaussians are made again
        t0 = time.perf_counter()
        _, g = state.display()
        arrays = splat_arrays(g)
        times.append(time.perf_counter() - t0)
    mb = sum(a.nbytes for a in arrays.values()) / 2**20
    return dict(update_ms=1e3 * float(np.median(times)), payload_mib=mb)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workload", choices=("demo", "snowmiku", "both"), default="both")
    parser.add_argument("--sizes", default="320,480,640", help="frame sizes (longer side, pixels)")
    parser.add_argument("--frames", type=int, default=8)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--json", help="also write the figures here")
    args = parser.parse_args(argv)
    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    results = {}
    names = ("demo", "snowmiku") if args.workload == "both" else (args.workload,)
    for name in names:
        if name == "snowmiku" and not (DATA / "snowmiku").is_dir():
            print(f"snowmiku: skipped, no {DATA / 'snowmiku'}")
            continue
        state = demo_state() if name == "demo" else snowmiku_state()
        rows = [server_fps(state, int(s), args.frames) for s in args.sizes.split(",")]
        splats = splat_update(state)
        results[name] = dict(
            gaussians=len(state.gaussians), threads=numba.get_num_threads(), server=rows, splats=splats
        )
        print(f"{name}: {len(state.gaussians):,} Gaussians, {numba.get_num_threads()} threads")
        for r in rows:
            print(
                f"  server  {r['size']:>9}  render {r['render_ms']:7.1f} ms  jpeg {r['encode_ms']:5.1f} ms  "
                f"{r['fps']:5.1f} frames/s"
            )
        print(
            f"  splats  selection change: {splats['update_ms']:.1f} ms on the server, "
            f"{splats['payload_mib']:.1f} MiB sent"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
