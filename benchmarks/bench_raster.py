"""Rasterizer benchmark: render and contributions per view, split into stages.

Workloads
  biker  the real biker splat (152,746 Gaussians, ../shared/data/splats/biker.ply) seen by an
         orbit of 64 views at 1280x720; contributions with 3 label levels (15 / 50 / 150 groups
         of Gaussians clustered in space, rendered into label images)
  room   the synthetic 1M-Gaussian room of extrinsplat.testing.synthetic.make_room at 986x728
         (median splat 0.2 % of the scene size), with its 3 true label levels

For each workload and thread count it prints the median time per view of projection, depth
sort + binning, compositing and the whole render; the whole contributions call and its ratio to
the render of the same views (of the medians, and the median of each view's own ratio, its two
calls timed one after the other); Gaussian-pixel evaluations per second; and the process's peak
memory. Times are medians over the views after one warm-up view (Numba compilation excluded).

    python benchmarks/bench_raster.py                      # both workloads, 1 and 2 threads
    python benchmarks/bench_raster.py --workload biker --views 16 --threads 2
    python benchmarks/bench_raster.py --json results.json  # also write the figures as JSON
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numba
import numpy as np

import extrinsplat as xs
from extrinsplat.raster.binning import bin_tiles, depth_order
from extrinsplat.raster.workspace import scratch
from extrinsplat.testing import synthetic
from machine import describe_machine, machine_line, peak_rss_mb

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"


def orbit(center, radius, n, width, height, fov_x_deg=50.0, up=(0.0, -1.0, 0.0), elevation=0.3):
    """n cameras on a circle around `center` (y-down scenes: up = -y), slightly above it."""
    cams = []
    for k in range(n):
        a = 2 * np.pi * k / n
        eye = np.asarray(center) + radius * np.array([np.cos(a), -elevation, np.sin(a)])
        cams.append(
            xs.Camera.look_at(eye, center, up=up, width=width, height=height, fov_x_deg=fov_x_deg, name=f"orbit{k:02d}")
        )
    return cams


def cluster_labels(g: xs.Gaussians, counts=(15, 50, 150), seed=0, chunk=16384) -> np.ndarray:
    """(3, N) labels: Gaussians grouped around `count` random seed Gaussians (nearest seed),
    in chunks of Gaussians, so that its distance matrices do not set the peak memory."""
    rng = np.random.default_rng(seed)
    levels = []
    for k in counts:
        centres = g.means[rng.choice(len(g), k, replace=False)]
        nearest = np.empty(len(g), np.int64)
        for a in range(0, len(g), chunk):
            part = g.means[a : a + chunk]
            d2 = (part**2).sum(1)[:, None] - 2 * part @ centres.T + (centres**2).sum(1)[None]
            nearest[a : a + chunk] = d2.argmin(axis=1)
        levels.append(nearest + 1)
    return np.stack(levels).astype(np.int32)


class LazyLabels:
    """Label images rendered when a view is timed (and not kept), so that the peak memory
    reported is the rasterizer's, not that of a stack of label images."""

    def __init__(self, make, cams):
        self.make, self.cams = make, cams

    def __getitem__(self, i):
        return self.make(self.cams[i])

    def __len__(self):
        return len(self.cams)


def biker_workload(n_views: int):
    path = DATA / "splats" / "biker.ply"
    if not path.exists():
        print(f"skipping biker: {path} not found", file=sys.stderr)
        return None
    g = xs.load_ply(path)
    lo, hi = np.percentile(g.means, [1, 99], axis=0)
    center = (lo + hi) / 2
    cams = orbit(center, 1.15 * np.linalg.norm(hi - lo), n_views, 1280, 720)
    gaussian_labels = cluster_labels(g)
    labels = LazyLabels(lambda cam: xs.render_labels(g, cam, gaussian_labels).labels, cams)
    return "biker (152,746 Gaussians, 1280x720)", g, cams, labels


def room_workload(n_views: int, n_gaussians: int):
    scene = synthetic.make_room(n_gaussians=n_gaussians, n_views=max(n_views, 8), seed=0)
    cams = scene.cameras[:: max(1, len(scene.cameras) // n_views)][:n_views]
    labels = LazyLabels(lambda cam: synthetic.render_label_images(scene, cam), cams)
    size = np.median(scene.gaussians.scales.max(axis=1)) / scene.extent
    name = f"room ({n_gaussians:,} Gaussians, 986x728, median splat {100 * size:.2f} % of the scene)"
    return name, scene.gaussians, cams, labels


def time_view(g, cam, labels) -> dict:
    """Stage times (s) of one view, plus the evaluation count."""
    t0 = time.perf_counter()
    proj = xs.project(g, cam, workspace=scratch)  # as render() does: reused buffers
    t1 = time.perf_counter()
    bin_tiles(proj, cam.width, cam.height, depth_order(proj), workspace=scratch)
    t2 = time.perf_counter()
    r = xs.render(g, cam)
    t3 = time.perf_counter()
    xs.contributions(g, cam, labels)
    t4 = time.perf_counter()
    return dict(project=t1 - t0, binning=t2 - t1, render=t3 - t2, contributions=t4 - t3, evaluated=r.n_evaluated)


def run(name, g, cams, labels, threads: int) -> dict:
    numba.set_num_threads(threads)
    time_view(g, cams[0], labels[0])  # warm-up (compilation or cache load)
    rows = [time_view(g, cam, labels[i]) for i, cam in enumerate(cams)]
    med = {k: float(np.median([r[k] for r in rows])) for k in rows[0]}
    compositing = med["render"] - med["project"] - med["binning"]
    return dict(
        workload=name,
        threads=threads,
        views=len(cams),
        project_ms=1e3 * med["project"],
        binning_ms=1e3 * med["binning"],
        compositing_ms=1e3 * compositing,
        render_ms=1e3 * med["render"],
        contributions_ms=1e3 * med["contributions"],
        contributions_over_render=med["contributions"] / med["render"],
        # each view's contributions over its own render, timed one right after the other: steadier
        # than the ratio of the medians while the machine's speed drifts during the run
        paired_ratio=float(np.median([r["contributions"] / r["render"] for r in rows])),
        evaluations_per_s=med["evaluated"] / max(compositing, 1e-9),
        peak_rss_mb=peak_rss_mb(),
    )


def print_table(results: list[dict]) -> None:
    head = (
        f"{'workload':<40} {'thr':>3} {'proj':>6} {'bin':>6} {'comp':>6} {'render':>7} {'contrib':>8} "
        f"{'c/r':>5} {'paired':>6} {'Geval/s':>8} {'peak MB':>8}"
    )
    print(head)
    print("-" * len(head))
    for r in results:
        print(
            f"{r['workload'][:40]:<40} {r['threads']:>3} {r['project_ms']:>6.1f} {r['binning_ms']:>6.1f} "
            f"{r['compositing_ms']:>6.1f} {r['render_ms']:>7.1f} {r['contributions_ms']:>8.1f} "
            f"{r['contributions_over_render']:>5.2f} {r['paired_ratio']:>6.2f} {r['evaluations_per_s'] / 1e9:>8.2f} "
            f"{r['peak_rss_mb']:>8.0f}"
        )
    print(
        "times: median ms per view; proj + bin + comp = render (comp = render - proj - bin); "
        "c/r = contributions / render of the same views; paired = median over the views of each view's "
        "contributions / its render, timed one after the other"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workload", choices=["biker", "room", "all"], default="all")
    ap.add_argument("--views", type=int, default=None, help="views per workload (default: biker 64, room 8)")
    ap.add_argument("--room-gaussians", type=int, default=1_000_000)
    ap.add_argument("--threads", default="1,2", help="comma-separated thread counts (default 1,2)")
    ap.add_argument("--json", help="also write the results to this JSON file")
    args = ap.parse_args(argv)
    threads = [int(t) for t in args.threads.split(",")]
    machine = describe_machine()
    print(machine_line(machine))
    print(f"baseline peak memory after imports: {peak_rss_mb():.0f} MB")
    workloads = []
    if args.workload in ("biker", "all"):
        workloads.append(lambda: biker_workload(args.views or 64))
    if args.workload in ("room", "all"):
        workloads.append(lambda: room_workload(args.views or 8, args.room_gaussians))
    results = []
    for make in workloads:
        w = make()
        if w is None:
            continue
        print(f"loaded {w[0]}: peak memory {peak_rss_mb():.0f} MB")
        for t in threads:
            results.append(run(*w, t))
            print_table(results[-1:])
    print()
    print_table(results)
    if args.json:
        Path(args.json).write_text(json.dumps(dict(machine=machine, results=results), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
