"""Automatic masks: the fast post-processing against the NumPy reference in the same run, on a
742x990 picture through the generated SAM-layout ONNX model of tests/test_sam.py.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_auto_masks.py [--side 32] [--repeat 3]
    .venv/bin/python -m pytest benchmarks/bench_auto_masks.py --benchmark-only

The decoder runs once per grid; its outputs are then post-processed by both paths, each timed
with time.process_time (CPU seconds, minimum over --repeat runs; run with one thread on a shared
machine). Stages: decode (onnxruntime and prompt plumbing, shared by both paths), filter
(predicted IoU and stability score, mask crops), clean (box NMS, small-region cleanup, second
NMS), labels (the non-overlapping label images). Peak memory: tracemalloc's peak of NumPy
allocations during one post-processing run. Both paths must give identical label images.

Two decoders: "regions" (tests/test_auto_masks.py's SAM_DECODER: sharp masks of whole regions)
and "local" (LOCAL_DECODERS: soft-edged discs of 12-40 low-res pixels cut by the regions).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
pytest.importorskip("onnx")
from extrinsplat.masks import auto, candidates  # noqa: E402
from helpers import SAM_DECODER  # noqa: E402
from helpers import SAM_LOCAL_DECODERS as LOCAL_DECODERS  # noqa: E402
from helpers import make_sam_model as make_model  # noqa: E402

HEIGHT, WIDTH = 742, 990
DECODERS = {"regions": SAM_DECODER, "local": LOCAL_DECODERS["sam"]}


def picture() -> np.ndarray:
    """(742, 990, 3) uint8: random grey blocks of 62 pixels (edges off the model's 16-px cells)."""
    blocks = np.random.default_rng(0).choice([0, 110, 160, 195, 250], (-(-HEIGHT // 62), -(-WIDTH // 62)))
    return np.repeat(np.kron(blocks, np.ones((62, 62)))[:HEIGHT, :WIDTH, None], 3, 2).astype(np.uint8)


def decode(model, emb, settings):
    """The decoder's multimask outputs for the whole grid, batch by batch: [(low, iou), ...]."""
    points = candidates.point_grid(settings.points_per_side) * np.array([WIDTH, HEIGHT], np.float64)
    out = []
    for start in range(0, len(points), settings.points_per_batch):
        batch = points[start : start + settings.points_per_batch, None, :]
        low, iou = model.predict_low_res(emb, batch, np.ones(batch.shape[:2]))
        keep = model.multimask_slice(low.shape[1])
        out.append((low[:, keep], iou[:, keep]))
    return out


def postprocess(model, emb, decoded, settings, reference: bool):
    """auto.generate_candidates + label images from decoded outputs, timed per stage."""
    times = {}
    t = time.process_time()
    per_level = [[] for _ in range(auto.N_LEVELS)]
    for low, iou in decoded:
        tiles = None if reference else auto._tiles_for(model, emb, low.shape[-2:])
        found = (
            auto._filtered(model, emb, low, iou, settings)
            if reference
            else auto._filtered_fast(model, emb, low, iou, settings, tiles)
        )
        for level, candidate in found:
            per_level[level].append(candidate)
    times["filter"] = time.process_time() - t
    t = time.process_time()
    levels = [auto._clean_level(c, emb.image_size, settings, in_box=not reference) for c in per_level]
    times["clean"] = time.process_time() - t
    t = time.process_time()
    labels = np.stack([candidates.label_image(c, emb.image_size, settings.min_label_area) for c in levels])
    times["labels"] = time.process_time() - t
    return labels, times


def measure(model, emb, decoded, settings, reference: bool, repeat: int):
    """(labels, per-stage minimum CPU seconds, peak traced MB)."""
    best = {}
    for _ in range(repeat):
        labels, times = postprocess(model, emb, decoded, settings, reference)
        best = {k: min(v, best.get(k, np.inf)) for k, v in times.items()}
    tracemalloc.start()
    postprocess(model, emb, decoded, settings, reference)
    peak = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    return labels, best, peak


def run(name: str, side: int, repeat: int, folder: Path) -> dict:
    model = make_model(folder, "sam", **DECODERS[name])
    settings = auto.AutoMaskSettings(points_per_side=side)
    emb = model.embed(picture())
    auto.generate_label_images(model, emb, points_per_side=2)  # compile the kernels
    t = time.process_time()
    decoded = decode(model, emb, settings)
    t_decode = time.process_time() - t
    n_masks = sum(int((iou > settings.pred_iou_thresh).sum()) for _, iou in decoded)
    ref_labels, ref, ref_mb = measure(model, emb, decoded, settings, True, repeat)
    fast_labels, fast, fast_mb = measure(model, emb, decoded, settings, False, repeat)
    if not np.array_equal(ref_labels, fast_labels):
        raise AssertionError(f"{name}: the fast path's label images differ from the reference's")
    return {
        "name": name,
        "decode": t_decode,
        "ref": ref,
        "fast": fast,
        "ref_mb": ref_mb,
        "fast_mb": fast_mb,
        "masks": n_masks,
        "labels": [int(m.max()) for m in fast_labels],
    }


def report(r: dict, side: int) -> None:
    ref_total, fast_total = sum(r["ref"].values()), sum(r["fast"].values())
    print(
        f"\n{r['name']} decoder, {HEIGHT}x{WIDTH}, {side}x{side} grid: {r['masks']} masks pass the IoU filter, "
        f"labels per level {r['labels']} (identical on both paths)"
    )
    print(f"  {'stage':<8} {'reference s':>12} {'fast s':>9} {'ratio':>7}")
    for stage in ("filter", "clean", "labels"):
        a, b = r["ref"][stage], r["fast"][stage]
        print(f"  {stage:<8} {a:12.3f} {b:9.3f} {a / max(b, 1e-9):6.1f}x")
    print(f"  {'post':<8} {ref_total:12.3f} {fast_total:9.3f} {ref_total / fast_total:6.1f}x")
    print(f"  decode   {r['decode']:12.3f} (shared)")
    view_ref, view_fast = r["decode"] + ref_total, r["decode"] + fast_total
    print(
        f"  per view {view_ref:12.3f} {view_fast:9.3f} {view_ref / view_fast:6.1f}x   "
        f"post-processing {ref_total / view_ref:.0%} -> {fast_total / view_fast:.0%} of the view"
    )
    print(
        f"  peak MB  {r['ref_mb']:12.1f} {r['fast_mb']:9.1f} {r['ref_mb'] / r['fast_mb']:6.1f}x "
        "(tracemalloc, post-processing)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--side", type=int, default=32, help="points per side of the prompt grid")
    parser.add_argument("--repeat", type=int, default=3, help="runs per path (minimum taken)")
    parser.add_argument("--decoder", choices=[*DECODERS, "both"], default="both")
    args = parser.parse_args()
    names = list(DECODERS) if args.decoder == "both" else [args.decoder]
    with tempfile.TemporaryDirectory() as folder:
        for name in names:
            report(run(name, args.side, args.repeat, Path(folder)), args.side)


# -- pytest-benchmark ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    model = make_model(tmp_path_factory.mktemp("bench_auto"), "sam", **DECODERS["local"])
    settings = auto.AutoMaskSettings(points_per_side=16)
    emb = model.embed(picture())
    auto.generate_label_images(model, emb, points_per_side=2)
    return model, emb, decode(model, emb, settings), settings


@pytest.mark.parametrize("reference", [False, True], ids=["fast", "reference"])
def test_bench_auto_mask_postprocessing(benchmark, prepared, reference):
    model, emb, decoded, settings = prepared
    labels, _ = benchmark.pedantic(postprocess, args=(model, emb, decoded, settings, reference), rounds=2, iterations=1)
    assert labels.shape == (3, HEIGHT, WIDTH)


if __name__ == "__main__":
    main()
