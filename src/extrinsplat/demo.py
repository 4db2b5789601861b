"""The built-in demo: a synthetic scene rendered, its contributions computed and summarised.

`extrinsplat demo` runs this with no network and no model files. It grows with the method:
today it renders every view, computes the one-pass contributions of the (known) object and part
masks, and lifts each object with the W1 > W0 rule, reporting how well that recovers the known
Gaussians of each object (3D IoU).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import synthetic
from .fileio import save_png, write_atomically
from .raster import contributions, render
from .viz import overlay_labels, side_by_side, stack_rows

MARKER = ".extrinsplat-demo"  # marks a folder the demo made, so that a rerun may replace its files


@dataclass
class DemoResult:
    out_dir: Path
    summary: dict


def prepare_out_dir(out_dir: Path, overwrite: bool) -> None:
    """Create `out_dir`; refuse a non-empty folder the demo did not make unless overwrite."""
    if out_dir.exists() and not out_dir.is_dir():
        raise FileExistsError(f"{out_dir}: exists and is not a folder; choose another --out")
    if out_dir.exists() and any(out_dir.iterdir()) and not (out_dir / MARKER).exists() and not overwrite:
        raise FileExistsError(f"{out_dir}: folder exists and is not empty; choose another --out or pass --overwrite")
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / MARKER).touch()


def foreground_iou(scene: synthetic.SyntheticScene, level_weights: list, level: int) -> dict[int, dict]:
    """Lift each label of `level` with W1 > W0 (summed over the views where its mask is
    non-empty) and compare with the known Gaussians: {label: {name, truth, found, iou}}."""
    w1, s = level_weights[level]
    out = {}
    for k, name in scene.names[level].items():
        if k >= w1.shape[1]:
            continue
        found = w1[:, k] > s[:, k] - w1[:, k]
        truth = scene.labels[level] == k
        union = int((found | truth).sum())
        out[int(k)] = dict(name=name, truth=int(truth.sum()), found=int(found.sum()),
                           iou=float((found & truth).sum() / union) if union else 0.0)  # fmt: skip
    return out


def run_demo(
    out_dir: str | Path = "demo_out",
    *,
    seed: int = 0,
    n_views: int = 24,
    gaussians_per_object: int = 3000,
    width: int = 320,
    height: int = 240,
    overwrite: bool = False,
    log=print,
) -> DemoResult:
    """Run the demo, write demo.png and summary.json into out_dir, and return the summary."""
    if n_views < 1:
        raise ValueError(f"the demo needs at least one view, got {n_views}")
    out_dir = Path(out_dir)
    prepare_out_dir(out_dir, overwrite)
    t0 = time.perf_counter()
    scene = synthetic.make_scene(
        n_objects=6, gaussians_per_object=gaussians_per_object, n_views=n_views, width=width, height=height, seed=seed
    )
    n = len(scene.gaussians)
    log(f"synthetic scene: {n:,} Gaussians, {len(scene.names[0])} objects, {len(scene.names[1])} parts, "
        f"{n_views} views at {width}x{height} (masks rendered from the known labels)")  # fmt: skip
    times = {"render": [], "contributions": []}
    max_ids = scene.labels.max(axis=1) + 1
    level_weights = [(np.zeros((n, m)), np.zeros((n, m))) for m in max_ids]
    sheet_rows = []
    for v, cam in enumerate(scene.cameras):
        t = time.perf_counter()
        image = render(scene.gaussians, cam, background=(1.0, 1.0, 1.0))
        times["render"].append(time.perf_counter() - t)
        labels = synthetic.render_label_images(scene, cam)
        t = time.perf_counter()
        contrib = contributions(scene.gaussians, cam, labels)
        times["contributions"].append(time.perf_counter() - t)
        for level, (w1, s) in enumerate(level_weights):
            present = np.flatnonzero(np.bincount(labels[level].ravel(), minlength=max_ids[level]))
            w1[:, present] += contrib.level(level)[:, present].toarray()
            s[:, present] += contrib.total[:, None]
        if v % max(1, n_views // 4) == 0 and len(sheet_rows) < 4:
            rgb = image.rgb
            sheet_rows.append(side_by_side([rgb, overlay_labels(rgb, labels[0]), overlay_labels(rgb, labels[1])]))
    save_png(out_dir / "demo.png", stack_rows(sheet_rows), overwrite=True)
    objects = foreground_iou(scene, level_weights, 0)
    parts = foreground_iou(scene, level_weights, 1)
    summary = dict(
        gaussians=n, views=n_views, width=width, height=height, seed=seed,
        render_ms_median=1e3 * float(np.median(times["render"][1:] or times["render"])),
        contributions_ms_median=1e3 * float(np.median(times["contributions"][1:] or times["contributions"])),
        objects=objects, parts=parts,
        mean_object_iou=float(np.mean([o["iou"] for o in objects.values()])),
        mean_part_iou=float(np.mean([p["iou"] for p in parts.values()])),
        total_seconds=time.perf_counter() - t0,
    )  # fmt: skip
    payload = json.dumps(summary, indent=2).encode()
    write_atomically(out_dir / "summary.json", lambda f: f.write(payload), overwrite=True)
    _print_summary(summary, out_dir, log)
    return DemoResult(out_dir, summary)


def _print_summary(summary: dict, out_dir: Path, log) -> None:
    log(f"render {summary['render_ms_median']:.1f} ms/view, contributions (2 levels) "
        f"{summary['contributions_ms_median']:.1f} ms/view (median, after compilation)")  # fmt: skip
    log("objects lifted with W1 > W0 (no neutral-point step yet), 3D IoU against the known Gaussians:")
    log(f"  {'id':>3}  {'name':<14} {'true':>6} {'found':>6} {'IoU':>6}")
    for k, o in summary["objects"].items():
        log(f"  {k:>3}  {o['name']:<14} {o['truth']:>6} {o['found']:>6} {o['iou']:>6.3f}")
    log(f"mean IoU: objects {summary['mean_object_iou']:.3f}, parts {summary['mean_part_iou']:.3f} "
        f"({len(summary['parts'])} parts)")  # fmt: skip
    log(f"wrote {out_dir / 'demo.png'} (render | objects | parts for 4 views) and {out_dir / 'summary.json'} "
        f"in {summary['total_seconds']:.1f} s")  # fmt: skip
