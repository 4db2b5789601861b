"""Distributed grouping benchmark: group_objects_dask on 1 and 2 local workers against group_objects.

Cases
  synthetic  make_scene (8 objects, 3 levels), --views views at 256x192, rendered true labels
  real       the Snow Miku scene (/work/shared/data/snowmiku/trained, 105k Gaussians), every 4th
             of its 97 cameras at 248x186, masks rendered from the Gaussians inside 6 boxes
             around the scene's centre (two levels: the boxes, and their halves), saved as PNG
             label folders that the workers read themselves

Each case checks that the Dask run's groups equal the plain call's bit for bit (members, levels,
labels, mask areas, margins, entropies, counts), then times the plain call and the Dask run, the
calls in turn, --repeats times, on three clusters: the CLI's `--workers 1` and `--workers 2`
(build.cluster.dask_client: one thread per worker, NUMBA_NUM_THREADS = cores / workers, no malloc
tunable, no worker profiler) and one worker with distributed's default config (as a user's own
cluster: the nanny's MALLOC_TRIM_THRESHOLD_, Numba's pool of all cores; the tasks restore
glibc's thresholds themselves; --no-default skips it). It reports the best of each, the overhead
(best Dask / best plain) and the median of the paired ratios, the load before and after, and
what sets the overhead: the medians of the plain call's contributions and grouping seconds and
of the Dask call's wall time and its tasks' seconds (summed over the workers), the round trip
of one no-op task, the call's scatter, and the workers' page faults per call. Cluster start-up
and each cluster's first (compiling) call are not timed. Each worker's memory is reported too:
its resident set before its first task (the interpreter, distributed and NumPy) and its peak
resident set after all the calls (getrusage's ru_maxrss, the scene's replica, the map and reduce
tasks and Numba's compiled kernels included).

    python benchmarks/bench_distributed.py                      # both cases
    python benchmarks/bench_distributed.py --case real --repeats 5 --json out.json
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

import extrinsplat as xs
from extrinsplat.build.cluster import dask_client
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


def worker_faults() -> int:
    """This process's minor page faults so far (run on a worker by client.run)."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt


def worker_setup() -> dict:
    """A worker's malloc tunable, Numba pool and profiler (run by client.run)."""
    import dask
    import numba

    return dict(
        malloc_trim_threshold=os.environ.get("MALLOC_TRIM_THRESHOLD_"),
        numba_threads=numba.config.NUMBA_NUM_THREADS,
        profiler=dask.config.get("distributed.worker.profile.enabled"),
    )


def noop() -> None:
    """A task that does nothing: its round trip is the fixed cost of one task."""


def load() -> str:
    return "load {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def fixed_costs(client, g, cams, masks) -> dict:
    """Median seconds of one task's round trip and of the call's one scatter (the scene, as the
    CPU contributions read it, the cameras and the label source, to every worker)."""
    trips, scatters = [], []
    for _ in range(10):
        t0 = time.perf_counter()
        client.submit(noop, pure=False).result()
        trips.append(time.perf_counter() - t0)
    scene = xs.Gaussians(g.means, g.quats, g.scales, g.opacities, g.sh[:, :1])
    for _ in range(3):
        t0 = time.perf_counter()
        sent = client.scatter([scene, cams, masks], broadcast=True, hash=False)
        scatters.append(time.perf_counter() - t0)
        client.cancel(sent)
    return dict(task_round_trip_s=float(np.median(trips)), scatter_s=float(np.median(scatters)))


def clusters(cores: int):
    """The clusters timed: the CLI's --workers 1 and 2 (dask_client), then one worker with
    distributed's default config (a user's own cluster: malloc tuned by the nanny, Numba's pool
    of all cores), on which the tasks restore glibc's thresholds themselves."""
    import distributed

    yield "1 worker", lambda: dask_client(workers=1)

    yield "2 workers", lambda: dask_client(workers=2)

    @contextlib.contextmanager
    def default_cluster():
        with distributed.LocalCluster(
            n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=40
        ) as cluster, distributed.Client(cluster) as client:  # fmt: skip
            yield client

    yield "1 worker, distributed's defaults", default_cluster


def run_case(name, g, cams, masks, repeats: int, with_default: bool) -> dict:
    reference = group_objects(g, cams, masks)  # compiles and caches the kernels before the workers load them
    result = dict(case=name, gaussians=len(g), views=len(cams), objects=len(reference), runs={})
    cores = os.cpu_count() or 1
    for label, start in clusters(cores):
        if label.endswith("defaults") and not with_default:
            continue
        print(f"{name}: {label}: {load()} before")
        with start() as client:
            setup = list(client.run(worker_setup).values())
            start_rss = list(client.run(worker_rss_mb).values())
            groups = group_objects_dask(client, g, cams, masks)  # the workers' first call: not timed
            same = identical(groups, reference)
            costs = fixed_costs(client, g, cams, masks)
            plain, on_dask, plain_parts, dask_parts, faults = [], [], [], [], []
            for _ in range(repeats):  # in turn: the machine's speed drifts
                t, t0 = {}, time.perf_counter()
                group_objects(g, cams, masks, timings=t)
                plain.append(time.perf_counter() - t0)
                plain_parts.append(t)
                f0 = client.run(worker_faults)
                t, t0 = {}, time.perf_counter()
                group_objects_dask(client, g, cams, masks, timings=t)
                on_dask.append(time.perf_counter() - t0)
                dask_parts.append(t)
                f1 = client.run(worker_faults)
                faults.append(sum(f1[w] - f0[w] for w in f0))
            peaks = list(client.run(worker_peak_rss_mb).values())
        best = min(on_dask) / min(plain)
        side = float(np.median(np.array(on_dask) / np.array(plain)))

        def median(parts, key):
            return float(np.median([p[key] for p in parts]))

        run = dict(
            identical=same, workers=setup, plain_s=plain, dask_s=on_dask, overhead_best=best,
            overhead_median=side, plain_timings=plain_parts, dask_timings=dask_parts,
            worker_faults_per_call=faults, worker_mb=dict(start=start_rss, peak=peaks), **costs,
        )  # fmt: skip
        result["runs"][label] = run
        print(
            f"{name}: {label}: plain {min(plain):.3f} s, dask {min(on_dask):.3f} s, overhead {best:.2f}x "
            f"(median side by side {side:.2f}x), identical {same}; {load()} after"
        )
        print(
            f"{name}: {label}: medians: plain = contributions {median(plain_parts, 'contributions'):.3f} + grouping "
            f"{median(plain_parts, 'grouping'):.3f} s; dask wall {median(dask_parts, 'wall'):.3f} s, its tasks' "
            f"contributions {median(dask_parts, 'contributions'):.3f} + grouping "
            f"{median(dask_parts, 'grouping'):.3f} s "
            f"(summed over workers); one task's round trip {1e3 * costs['task_round_trip_s']:.1f} ms, the scatter "
            f"{1e3 * costs['scatter_s']:.1f} ms; worker page faults per call {int(np.median(faults)):,}"
        )
        print(
            f"{name}: {label}: workers: malloc trim threshold {setup[0]['malloc_trim_threshold']}, Numba threads "
            + ", ".join(str(w["numba_threads"]) for w in setup)
            + f", profiler {setup[0]['profiler']}; RSS at start "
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
    parser.add_argument("--no-default", action="store_true", help="skip the cluster of distributed's defaults")
    parser.add_argument("--json")
    args = parser.parse_args()
    print(machine_line())
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        if args.case in ("synthetic", "all"):
            results.append(
                run_case("synthetic", *synthetic_case(args.views, Path(tmp) / "syn"), args.repeats, not args.no_default)
            )
        if args.case in ("real", "all"):
            if (SNOWMIKU / "trained" / "point_cloud.ply").exists():
                results.append(run_case("real", *real_case(Path(tmp) / "real"), args.repeats, not args.no_default))
            else:
                print(f"real: skipped, no {SNOWMIKU}")
    if args.json:
        Path(args.json).write_text(json.dumps(dict(machine=describe_machine(), results=results), indent=1))


if __name__ == "__main__":
    main()
