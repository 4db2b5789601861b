"""Distributed grouping benchmark: group_objects_dask on 1 and 2 local workers against group_objects.

Cases
  synthetic  make_scene (8 objects, 3 levels), --views views at 256x192, rendered true labels
  real       the Snow Miku scene (/work/shared/data/snowmiku/trained, 105k Gaussians), every 4th
             of its 97 cameras at 248x186, masks rendered from the Gaussians inside 6 boxes
             around the scene's centre (two levels: the boxes, and their halves), saved as PNG
             label folders that the workers read themselves

Each case checks that the Dask run's groups equal the plain call's bit for bit (members, levels,
labels, mask areas, margins, entropies, counts), then times the plain call and the Dask run on
a LocalCluster of 1 and of 2 worker processes (one thread each; NUMBA_NUM_THREADS = cores /
workers), the calls in turn, --repeats times, and reports the best of each and the overhead
(Dask / plain). Cluster start-up is not timed; the first (compiling) call of each is not timed.
Each worker's memory is reported too: its resident set before its first task (the interpreter,
distributed and NumPy) and its peak resident set after all the calls (getrusage's ru_maxrss,
the scene's replica, the map and reduce tasks and Numba's compiled kernels included).

    python benchmarks/bench_distributed.py                      # both cases
    python benchmarks/bench_distributed.py --case real --repeats 5 --json out.json
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

import extrinsplat as xs
from extrinsplat.grouping import group_objects, group_objects_dask
from extrinsplat.io.labels import load_label_folders, save_label_images
from extrinsplat.raster import render_labels
from extrinsplat.testing.synthetic import make_scene, render_all_label_images
from machine import describe_machine, machine_line

SNOWMIKU = (
    Path(os.environ.get("EXTRINSPLAT_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")) / "snowmiku"
)


def identical(a, b) -> bool:
    same = len(a) == len(b) and np.array_equal(a.levels, b.levels) and np.array_equal(a.labels, b.labels)
    same &= np.array_equal(a.members.indptr, b.members.indptr) and np.array_equal(a.members.indices, b.members.indices)
    same &= (a.view_areas != b.view_areas).nnz == 0
    for key in ("member_margin", "member_entropy", "foreground", "neutral_removed", "candidates", "seen"):
        same &= a.diagnostics[key].tobytes() == b.diagnostics[key].tobytes()
    return bool(same)


def synthetic_case(n_views: int, folder: Path):
    scene = make_scene(n_objects=8, gaussians_per_object=4000, n_views=n_views, width=256, height=192, levels=3)
    masks = np.stack(list(render_all_label_images(scene)))
    save_label_images(folder, masks, scene.cameras, preview=False)
    return scene.gaussians, scene.cameras, load_label_folders(folder, scene.cameras)


def real_case(folder: Path):
    g = xs.load_ply(SNOWMIKU / "trained" / "point_cloud.ply")
    cams = sorted(xs.load_cameras(SNOWMIKU / "sparse" / "0"), key=lambda c: c.name)
    cams = xs.scale_cameras(cams, (248, 186))[::4]
    centre = np.median(g.means, axis=0)
    spread = np.percentile(np.abs(g.means - centre), 60, axis=0)
    labels = np.zeros((2, len(g)), np.int32)
    rng = np.random.default_rng(0)
    for k in range(1, 7):  # six boxes: level 0 the box, level 1 its halves along x
        lo = centre + rng.uniform(-1.0, 0.6, 3) * spread
        hi = lo + rng.uniform(0.3, 0.8, 3) * spread
        inside = np.all((g.means >= lo) & (g.means <= hi), axis=1) & (labels[0] == 0)
        labels[0, inside] = k
        labels[1, inside] = 2 * k - 1 + (g.means[inside, 0] > (lo[0] + hi[0]) / 2)
    masks = np.stack([render_labels(g, cam, labels).labels for cam in cams])
    save_label_images(folder, masks, cams, preview=False)
    return g, cams, load_label_folders(folder, cams)


def worker_rss_mb() -> float:
    """This process's resident set now, MiB (run on a worker by client.run)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def worker_peak_rss_mb() -> float:
    """This process's peak resident set since it started, MiB (Linux: ru_maxrss in KiB)."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def timed(fn, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def run_case(name, g, cams, masks, repeats: int) -> dict:
    import dask
    import distributed

    reference = group_objects(g, cams, masks)  # compiles and caches the kernels before the workers load them
    result = dict(case=name, gaussians=len(g), views=len(cams), objects=len(reference), plain_s=[], dask_s={})
    cores = os.cpu_count() or 1
    for n_workers in (1, 2):
        # set before each worker process starts (Numba reads it once, when its threads launch)
        spawn_env = {"distributed.nanny.pre-spawn-environ.NUMBA_NUM_THREADS": str(max(1, cores // n_workers))}
        with dask.config.set(spawn_env), distributed.LocalCluster(
            n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=40,
        ) as cluster, distributed.Client(cluster) as client:  # fmt: skip
            start_rss = list(client.run(worker_rss_mb).values())
            groups = group_objects_dask(client, g, cams, masks)  # the workers' first call: not timed
            result[f"identical_{n_workers}"] = identical(groups, reference)
            plain, on_dask = [], []
            for _ in range(repeats):  # in turn: the machine's speed drifts
                plain += timed(lambda: group_objects(g, cams, masks), 1)
                on_dask += timed(lambda: group_objects_dask(client, g, cams, masks), 1)  # noqa: B023
            result["plain_s"] += plain
            result["dask_s"][n_workers] = on_dask
            best = min(on_dask) / min(plain)
            side = float(np.median(np.array(on_dask) / np.array(plain)))
            print(
                f"{name}: {n_workers} worker(s): plain {min(plain):.3f} s, dask {min(on_dask):.3f} s, "
                f"overhead {best:.2f}x (median side by side {side:.2f}x), identical {result[f'identical_{n_workers}']}"
            )
            peaks = list(client.run(worker_peak_rss_mb).values())
            result[f"worker_mb_{n_workers}"] = dict(start=start_rss, peak=peaks)
            print(
                f"{name}: {n_workers} worker(s): worker RSS at start "
                + ", ".join(f"{m:.0f}" for m in start_rss)
                + " MiB, peak "
                + ", ".join(f"{m:.0f}" for m in peaks)
                + " MiB"
            )
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--case", choices=("synthetic", "real", "all"), default="all")
    parser.add_argument("--views", type=int, default=24)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json")
    args = parser.parse_args()
    print(machine_line())
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        if args.case in ("synthetic", "all"):
            results.append(run_case("synthetic", *synthetic_case(args.views, Path(tmp) / "syn"), args.repeats))
        if args.case in ("real", "all"):
            if (SNOWMIKU / "trained" / "point_cloud.ply").exists():
                results.append(run_case("real", *real_case(Path(tmp) / "real"), args.repeats))
            else:
                print(f"real: skipped, no {SNOWMIKU}")
    if args.json:
        Path(args.json).write_text(json.dumps(dict(machine=describe_machine(), results=results), indent=1))


if __name__ == "__main__":
    main()
