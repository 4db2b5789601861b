"""GPU benchmark: the CUDA backend against the CPU backend on the same machine, teatime-sized.

Workload: extrinsplat.testing.synthetic.make_room (1M Gaussians, 131 objects, 3 label levels, 180
views at 986x728), its true label images rendered once up front (not timed with the matching).

It times, per view and in total over the views:
  setup          CUDA projection + depth sort + tile binning alone (cuda.DeviceView)
  render         the whole render(backend=...)
  contributions  the whole contributions(backend=...) with the 3 label levels
  matching       extrinsplat.group_objects(g, cams, masks, backend=...) over all views
The CPU backend runs on a subset of the views (--cpu-views) and its totals are extrapolated to
all views (marked "extrapolated" in the table); ratios are CPU / CUDA on this machine. The first
CUDA view (compilation, or loading the cache) is timed apart. Peak device memory: the largest
device memory in use seen after each stage (the whole context, as the driver reports it) and the
rasterizer's own buffers plus the scene copy.

    python benchmarks/bench_cuda.py                  # on a GPU machine; < 8 min with compilation
    python benchmarks/bench_cuda.py --views 60
    python benchmarks/bench_cuda.py --quick          # 200k Gaussians, 12 views
    python benchmarks/bench_cuda.py --cpu-only --quick   # no GPU needed: the CPU part alone
"""

from __future__ import annotations

import argparse
import inspect
import json
import sys
import time
from pathlib import Path

import numpy as np

import extrinsplat as xs
from extrinsplat.testing import synthetic
from machine import describe_machine, machine_line, peak_rss_mb


class DeviceMemory:
    """The largest device memory in use among the samples taken (bytes)."""

    def __init__(self) -> None:
        self.peak = 0

    def sample(self) -> None:
        from numba import cuda

        free, total = cuda.current_context().get_memory_info()
        self.peak = max(self.peak, total - free)


def build_workload(n_gaussians: int, n_views: int):
    t0 = time.perf_counter()
    scene = synthetic.make_room(n_gaussians=n_gaussians, n_views=n_views, seed=0)
    t1 = time.perf_counter()
    masks = [synthetic.render_label_images(scene, cam).astype(np.uint16) for cam in scene.cameras]
    t2 = time.perf_counter()
    n_objects = int(scene.labels[0].max())
    print(
        f"scene: {len(scene.gaussians):,} Gaussians, {n_objects} objects x {scene.labels.shape[0]} levels, "
        f"{len(scene.cameras)} views at {scene.cameras[0].width}x{scene.cameras[0].height}; "
        f"built in {t1 - t0:.1f} s, label images in {t2 - t1:.1f} s (CPU, not timed below)"
    )
    return scene, masks


def time_views(fn, cams, masks, sync=lambda: None) -> list[float]:
    """Seconds of fn(cam, labels) per view."""
    out = []
    for cam, labels in zip(cams, masks):
        t = time.perf_counter()
        fn(cam, labels)
        sync()
        out.append(time.perf_counter() - t)
    return out


def matching_supports_backend() -> bool:
    fn = getattr(xs, "group_objects", None)
    return fn is not None and "backend" in inspect.signature(fn).parameters


def time_matching(g, cams, masks, backend: str):
    """Seconds of group_objects over these views, or None (with a message) when unavailable."""
    if getattr(xs, "group_objects", None) is None:
        print("matching: extrinsplat.group_objects is not available in this version; skipped")
        return None
    kwargs = {}
    if matching_supports_backend():
        kwargs["backend"] = backend
    elif backend != "cpu":
        print("matching: group_objects() has no backend= keyword in this version; the CUDA matching is skipped")
        return None
    first = masks[:1] if hasattr(masks, "__getitem__") else masks
    xs.group_objects(g, cams[:1], first, **kwargs)  # warm-up: compiling or loading its kernels
    t = time.perf_counter()
    xs.group_objects(g, cams, masks, **kwargs)
    return time.perf_counter() - t


def run_cuda(g, cams, masks, memory: DeviceMemory) -> dict:
    from numba import cuda

    from extrinsplat.raster import cuda as cuda_backend

    out = {}
    t = time.perf_counter()
    xs.render(g, cams[0], backend="cuda")
    xs.contributions(g, cams[0], masks[0], backend="cuda")
    cuda_backend.DeviceView(g, cams[0], xs.INRIA)
    cuda.synchronize()
    out["first_view_s"] = time.perf_counter() - t
    memory.sample()
    setup = time_views(lambda cam, lab: cuda_backend.DeviceView(g, cam, xs.INRIA), cams, masks, cuda.synchronize)
    memory.sample()
    render = time_views(lambda cam, lab: xs.render(g, cam, backend="cuda"), cams, masks)
    memory.sample()
    contrib = time_views(lambda cam, lab: xs.contributions(g, cam, lab, backend="cuda"), cams, masks)
    memory.sample()
    out.update(setup=setup, render=render, contributions=contrib)
    out["matching_s"] = time_matching(g, cams, masks, "cuda")
    memory.sample()
    out["buffers_bytes"] = cuda_backend.buffers.peak_bytes + cuda_backend.scene_bytes()
    return out


def run_cpu(g, cams, masks) -> dict:
    xs.render(g, cams[0])  # warm-up: compilation or cache load
    xs.contributions(g, cams[0], masks[0])
    render = time_views(lambda cam, lab: xs.render(g, cam), cams, masks)
    contrib = time_views(lambda cam, lab: xs.contributions(g, cam, lab), cams, masks)
    return dict(render=render, contributions=contrib, matching_s=time_matching(g, cams, masks, "cpu"))


def print_table(n_views: int, cpu: dict, n_cpu: int, gpu: dict | None) -> list[dict]:
    """One row per stage: per-view medians, totals over n_views, CPU / CUDA."""
    rows = []
    scale = n_views / n_cpu
    head = (
        f"{'stage':<14} {'CUDA ms/view':>12} {'CUDA total s':>12} {'CPU ms/view':>12} "
        f"{'CPU total s':>14} {'CPU/CUDA':>9}"
    )
    print(head)
    print("-" * len(head))
    for stage in ("setup", "render", "contributions", "matching"):
        if stage == "matching":
            g_total = None if gpu is None else gpu["matching_s"]
            g_view = None if g_total is None else g_total / n_views
            c_total = None if cpu["matching_s"] is None else cpu["matching_s"] * scale
            c_view = None if c_total is None else c_total / n_views
        else:
            g_view = None if gpu is None else float(np.median(gpu[stage]))
            g_total = None if gpu is None else float(np.sum(gpu[stage]))
            c_view = float(np.median(cpu[stage])) if stage in cpu else None
            c_total = None if c_view is None else float(np.sum(cpu[stage])) * scale
        ratio = c_view / g_view if c_view is not None and g_view else None

        def f(v, scale_by, width, prec):
            return f"{v * scale_by:{width}.{prec}f}" if v is not None else f"{'-':>{width}}"

        extrap = "*" if c_total is not None and n_cpu < n_views else " "
        print(
            f"{stage:<14} {f(g_view, 1e3, 12, 1)} {f(g_total, 1, 12, 2)} {f(c_view, 1e3, 12, 1)} "
            f"{f(c_total, 1, 13, 1)}{extrap} {f(ratio, 1, 9, 1)}"
        )
        rows.append(
            dict(
                stage=stage,
                cuda_ms_per_view=g_view and 1e3 * g_view,
                cuda_total_s=g_total,
                cpu_ms_per_view=c_view and 1e3 * c_view,
                cpu_total_s=c_total,
                cpu_over_cuda=ratio,
            )
        )
    if n_cpu < n_views:
        print(f"* CPU totals extrapolated from {n_cpu} of the {n_views} views (x {scale:.1f})")
    print("setup = CUDA projection + depth sort + binning alone (part of render and contributions)")
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--views", type=int, default=None, help="views (default 180; --quick 12)")
    ap.add_argument("--gaussians", type=int, default=None, help="Gaussians (default 1,000,000; --quick 200,000)")
    ap.add_argument("--cpu-views", type=int, default=None, help="views the CPU backend runs (default 6; --quick 2)")
    ap.add_argument("--quick", action="store_true", help="a small run: 200k Gaussians, 12 views")
    ap.add_argument("--cpu-only", action="store_true", help="skip the CUDA backend (no GPU needed)")
    ap.add_argument("--json", help="also write the figures to this JSON file")
    args = ap.parse_args(argv)
    n_views = args.views or (12 if args.quick else 180)
    n_gaussians = args.gaussians or (200_000 if args.quick else 1_000_000)
    n_cpu = min(n_views, args.cpu_views or (2 if args.quick else 6))
    if n_views < 1 or n_gaussians < 1 or n_cpu < 1:
        ap.error("--views, --gaussians and --cpu-views must be positive")
    t_start = time.perf_counter()
    use_cuda = not args.cpu_only
    if use_cuda:
        from extrinsplat.raster import cuda as cuda_backend

        if not cuda_backend.is_available():
            print(f"no usable CUDA device ({cuda_backend.unavailable_reason()}); run with --cpu-only", file=sys.stderr)
            return 2
        if cuda_backend.is_simulator():
            print("NUMBA_ENABLE_CUDASIM is set: the simulator is far too slow for this benchmark", file=sys.stderr)
            return 2
    machine = describe_machine()
    print(machine_line(machine))
    print(f"peak memory after imports {peak_rss_mb():.0f} MB")
    scene, masks = build_workload(n_gaussians, n_views)
    g, cams = scene.gaussians, scene.cameras
    memory = DeviceMemory()
    gpu = None
    if use_cuda:
        from numba import cuda

        name = cuda.get_current_device().name
        print(f"device: {name.decode() if isinstance(name, bytes) else name}")
        gpu = run_cuda(g, cams, masks, memory)
        print(f"CUDA first view (compilation or cache load): {gpu['first_view_s']:.1f} s")
    cpu = run_cpu(g, cams[:n_cpu], masks[:n_cpu])
    print()
    rows = print_table(n_views, cpu, n_cpu, gpu)
    if gpu is not None:
        print(
            f"peak device memory in use: {memory.peak / 2**20:.0f} MiB (context); rasterizer buffers + "
            f"scene: {gpu['buffers_bytes'] / 2**20:.0f} MiB"
        )
        if gpu["matching_s"] is not None:
            verdict = "met" if gpu["matching_s"] <= 5.0 else "not met"
            print(f"target: whole matching <= 5 s on one GPU: {gpu['matching_s']:.2f} s ({verdict})")
    print(f"peak host memory {peak_rss_mb():.0f} MB; whole run {time.perf_counter() - t_start:.0f} s")
    if args.json:
        info = dict(
            machine=machine,
            views=n_views,
            gaussians=n_gaussians,
            cpu_views=n_cpu,
            rows=rows,
            first_view_s=gpu and gpu["first_view_s"],
            device_peak_bytes=memory.peak or None,
        )
        Path(args.json).write_text(json.dumps(info, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
