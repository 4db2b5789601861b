"""Grouping benchmark: the cost of matching every object at once.

Cases
  scaling   the same scene and views, masks with 5 objects and with 100 objects (one level):
            time of group_objects with 100 / with 5 (target <= 1.2: the cost must not grow with
            the number of objects)
  ratio     whole matching (contributions for every view + grouping + neutral points) / one
            plain render per view, on the same views (target <= 1.5)
  teatime   the teatime-sized case: make_room's 1M Gaussians, its 3 true levels (131 objects
            and their parts and sub-parts), 180 views at 986x728; wall time and peak memory
            (targets 45 s and 2 GB on a 2-core machine)

Scaling and ratio time each call --repeats times (default 5), the two calls in turn, and
report the best time of each, their ratio, and the ratios of the runs made side by side (this
machine's speed drifts by up to 1.3x within minutes; the median side-by-side ratio is the
steadier figure then).

The label images are rendered from the room's true labels ahead of the timed calls (scaling,
ratio) or lazily inside group_objects (teatime, where 180 views of masks would not fit in
memory as int32); in the latter case the time spent making masks is measured and subtracted.

    python benchmarks/bench_grouping.py                       # scaling and ratio, 12 views
    python benchmarks/bench_grouping.py --case teatime        # the full 180-view case
    python benchmarks/bench_grouping.py --case teatime --views 30 --gaussians 1000000
    python benchmarks/bench_grouping.py --json out.json
"""

from __future__ import annotations

import argparse
import json
import resource
import time

import numba
import numpy as np

import extrinsplat as xs
from extrinsplat.testing import synthetic
from machine import describe_machine, machine_line, peak_rss_mb


def current_rss_mb() -> float:
    """Resident memory now (Linux /proc; the peak where that is not available)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * resource.getpagesize() / 2**20
    except OSError:
        return peak_rss_mb()


def room(n_gaussians: int, n_views: int) -> tuple[synthetic.SyntheticScene, list]:
    scene = synthetic.make_room(n_gaussians=n_gaussians, n_views=180, seed=0)
    step = max(1, len(scene.cameras) // n_views)
    return scene, scene.cameras[::step][:n_views]


def keep_objects(labels: np.ndarray, n_objects: int) -> np.ndarray:
    """Level-0 label images (V, H, W) with only the objects 1..n_objects kept (others -> 0)."""
    return np.where(labels <= n_objects, labels, 0).astype(np.int32)


def seconds(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def interleaved_times(fns: dict, repeats: int) -> dict:
    """{name: [seconds per repeat]}, the functions run in turn within each repeat: this machine's
    speed drifts by up to 1.3x within minutes, so each ratio compares runs made side by side."""
    times = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            times[name].append(seconds(fn))
    return times


def paired_ratio(times: dict, top: str, bottom: str) -> dict:
    """min / min over the repeats, and the median of the per-repeat ratios (side by side runs)."""
    per_repeat = np.asarray(times[top]) / np.asarray(times[bottom])
    return dict(
        ratio=min(times[top]) / min(times[bottom]),
        ratio_median_paired=float(np.median(per_repeat)),
        ratios_paired=[round(float(r), 3) for r in per_repeat],
    )


def case_scaling(scene, cams, repeats: int) -> dict:
    level0 = np.stack([synthetic.render_label_images(scene, cam)[0] for cam in cams])
    present = np.unique(level0[level0 > 0])
    ids = {5: present[4], 100: present[min(99, present.size - 1)]}
    masks = {k: keep_objects(level0, int(top))[:, None] for k, top in ids.items()}
    objects = {k: len(xs.group_objects(scene.gaussians, cams, m)) for k, m in masks.items()}  # also the warm-up
    times = interleaved_times(
        {k: (lambda m=m: xs.group_objects(scene.gaussians, cams, m)) for k, m in masks.items()}, repeats
    )
    out = {k: dict(objects=objects[k], seconds=min(times[k])) for k in masks}
    return dict(objects_5=out[5], objects_100=out[100], **paired_ratio(times, 100, 5))


def case_ratio(scene, cams, repeats: int) -> dict:
    masks = [synthetic.render_label_images(scene, cam) for cam in cams]
    g = scene.gaussians
    xs.render(g, cams[0])
    xs.group_objects(g, cams[:1], masks[:1])  # warm-up
    timings: dict = {}

    def render_all():  # each image dropped at once: keeping 12 would time fresh memory too
        for cam in cams:
            xs.render(g, cam)

    times = interleaved_times(
        {"render": render_all, "matching": lambda: xs.group_objects(g, cams, masks, timings=timings)}, repeats
    )
    grp = xs.group_objects(g, cams, masks)
    return dict(
        views=len(cams),
        objects=len(grp),
        render_s=min(times["render"]),
        matching_s=min(times["matching"]),
        **paired_ratio(times, "matching", "render"),
        contributions_share=timings["contributions"] / (timings["contributions"] + timings["grouping"]),
    )


def case_teatime(scene, cams) -> dict:
    g = scene.gaussians
    mask_seconds = [0.0]

    def masks(v, cam):
        t0 = time.perf_counter()
        labels = synthetic.render_label_images(scene, cam)
        mask_seconds[0] += time.perf_counter() - t0
        return labels

    xs.group_objects(g, cams[:1], lambda v, cam: synthetic.render_label_images(scene, cam))  # warm-up
    mask_seconds[0] = 0.0
    timings: dict = {}
    before_mb = current_rss_mb()  # the scene, the masks' renderer and the compiled kernels
    t0 = time.perf_counter()
    grp = xs.group_objects(g, cams, masks, timings=timings)
    wall = time.perf_counter() - t0 - mask_seconds[0]
    per_level = {int(lv): int((grp.levels == lv).sum()) for lv in np.unique(grp.levels)}
    return dict(
        gaussians=len(g),
        views=len(cams),
        objects_per_level=per_level,
        matching_s=wall,
        contributions_s=timings["contributions"],
        grouping_s=timings["grouping"],
        mask_rendering_s_excluded=mask_seconds[0],
        view_totals_mb=grp.diagnostics["view_totals_bytes"] / 2**20,
        members=int(grp.members.nnz),
        peak_rss_mb=peak_rss_mb(),
        rss_before_matching_mb=before_mb,
    )


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--case",
        choices=["scaling", "ratio", "teatime", "all"],
        default="all",
        help="all = scaling and ratio (teatime runs only when asked)",
    )
    ap.add_argument("--views", type=int, default=None, help="views (default 12, teatime 180)")
    ap.add_argument("--gaussians", type=int, default=1_000_000)
    ap.add_argument("--threads", type=int, default=numba.config.NUMBA_NUM_THREADS)
    ap.add_argument("--repeats", type=int, default=5, help="runs of each timed call, in turn (default 5)")
    ap.add_argument("--json", help="also write the figures to this file")
    args = ap.parse_args(argv)
    numba.set_num_threads(args.threads)
    n_views = args.views or (180 if args.case == "teatime" else 12)
    scene, cams = room(args.gaussians, n_views)
    print(
        f"room: {len(scene.gaussians):,} Gaussians, {len(cams)} views at {cams[0].width}x{cams[0].height}, "
        f"{args.threads} threads"
    )
    machine = describe_machine()
    print(machine_line(machine))
    results: dict = dict(machine=machine, threads=args.threads)
    if args.case in ("scaling", "all"):
        r = results["scaling"] = case_scaling(scene, cams, args.repeats)
        print(
            f"scaling: 5 objects {r['objects_5']['seconds']:.3f} s, 100 objects {r['objects_100']['seconds']:.3f} s,"
            f" ratio {r['ratio']:.3f} (target <= 1.2); side by side {r['ratios_paired']}"
        )
    if args.case in ("ratio", "all"):
        r = results["ratio"] = case_ratio(scene, cams, args.repeats)
        print(
            f"ratio: {r['views']} views, {r['objects']} objects: renders {r['render_s']:.3f} s, whole matching"
            f" {r['matching_s']:.3f} s, ratio {r['ratio']:.3f} (target <= 1.5); side by side {r['ratios_paired']},"
            f" median {r['ratio_median_paired']:.3f}; contributions are {100 * r['contributions_share']:.0f} %"
            " of the matching"
        )
    if args.case == "teatime":
        r = results["teatime"] = case_teatime(scene, cams)
        print(
            f"teatime: {r['gaussians']:,} Gaussians, {r['views']} views, objects per level {r['objects_per_level']}:"
            f" matching {r['matching_s']:.1f} s (contributions {r['contributions_s']:.1f} s, grouping"
            f" {r['grouping_s']:.1f} s; mask rendering {r['mask_rendering_s_excluded']:.1f} s excluded),"
            f" per-view totals kept {r['view_totals_mb']:.0f} MB, peak RSS {r['peak_rss_mb']:.0f} MB"
            f" ({r['rss_before_matching_mb']:.0f} MB before the matching)"
        )
    results["peak_rss_mb"] = peak_rss_mb()
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)
    return results


if __name__ == "__main__":
    main()
