"""How far a choice of the real Snow Miku scene's Gaussians can go, given the hand-checked masks.

Reference bounds, not the method: each one reads the masks it is scored on (or the other scored
photos' masks), which `select_by_prompt` never does. For each object of
benchmarks/data/snowmiku_masks, scored with the NVOS / SPIn-NeRF protocol of evaluation/views.py:

- ``all masks``: the paper's lift (W1 > W0, ExtrinSplat (CVPR 2026), Sec. 3.3, Eq. (3)) from the
  hand masks of every scored photo, scored in those same photos;
- ``leave one out``: each photo scored with the lift from the hand masks of the other scored
  photos (perfect masks of real photos, none of the scored view's own);
- ``fitted``: the subset fitted to the protocol itself in the scored photos, from the
  ``all masks`` lift: each Gaussian's membership relaxed to [0, 1], a pixel's selection a
  sigmoid of (selection share - 0.5) / tau, the mean soft IoU over the photos climbed by Adam for
  `--iterations` steps while tau falls from 0.1 to 0.02, the memberships rounded at 0.5 every 50
  steps and the best rounded subset kept. The candidates are the Gaussians with at least 2 % of
  their weight inside the masks. A subset chosen with the answer key: it says that such a subset
  exists, not that a method could find it;
- ``fitted, left out`` (with ``--fit-left-out``): each photo scored with the subset fitted to
  the other scored photos' masks (from their lift): what fitting the protocol itself to
  perfect masks of other real photos carries over to a photo it never saw.

    python benchmarks/selection_bounds.py [--data ../shared/data/snowmiku] [--objects doll,door,bed]
                                          [--iterations 300] [--fit-left-out] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from bench_prompted import MASKS, load_scene
from extrinsplat.evaluation.views import load_view_masks, score_views
from extrinsplat.grouping.refine import mask_weights
from extrinsplat.raster import contributions

HERE = Path(__file__).resolve().parent


def pixel_weights(g, cam, candidates: np.ndarray) -> tuple:
    """The candidates' weight per pixel (P, C) CSR and every pixel's total weight (P,), one view."""
    h, w = cam.height, cam.width
    c = contributions(g, cam, np.arange(1, h * w + 1, dtype=np.int32).reshape(h, w))
    per_pixel = c.weights.tocsc()[:, 1:]  # (N, P): label k + 1 is pixel k
    total = np.asarray(per_pixel.sum(axis=0)).ravel()
    return per_pixel[candidates].T.tocsr(), np.maximum(total, 1e-12)


def hard_ious(views: list, x: np.ndarray) -> np.ndarray:
    """Each view's IoU of the subset x (C,) in {0, 1}, by the protocol's half-weight rule."""
    out = []
    for a, total, mask in views:
        sel = (a @ x) / total >= 0.5
        out.append((sel & mask).sum() / max((sel | mask).sum(), 1))
    return np.array(out)


def fit_subset(views: list, x: np.ndarray, iterations: int, rate: float = 0.05) -> np.ndarray:
    """The rounded subset with the best mean IoU met while climbing the mean soft IoU (module docstring)."""
    first, second = np.zeros_like(x), np.zeros_like(x)
    best, best_x = hard_ious(views, x).mean(), x.copy()
    for it in range(iterations):
        tau = 0.1 * 0.2 ** (it / max(iterations - 1, 1))
        grad = np.zeros_like(x)
        for a, total, mask in views:
            m = mask.astype(np.float64)
            sel = 1.0 / (1.0 + np.exp(-((a @ x) / total - 0.5) / tau))
            inter = (sel * m).sum()
            union = sel.sum() + m.sum() - inter
            d_sel = (m * union - inter * (1.0 - m)) / union**2  # d IoU / d sel
            grad += a.T @ (d_sel * sel * (1.0 - sel) / tau / total) / len(views)
        first = 0.9 * first + 0.1 * grad
        second = 0.999 * second + 0.001 * grad**2
        x = np.clip(x + rate * first / (np.sqrt(second) + 1e-12), 0.0, 1.0)
        if it % 50 == 49 or it == iterations - 1:
            rounded = (x >= 0.5).astype(np.float64)
            score = hard_ious(views, rounded).mean()
            if score > best:
                best, best_x = score, rounded
    return best_x


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, default=HERE.parents[1] / "shared" / "data" / "snowmiku")
    p.add_argument("--objects", default="doll,door,bed")
    p.add_argument("--iterations", type=int, default=300)
    p.add_argument("--fit-left-out", action="store_true", help="also fit each photo's subset without it (slow)")
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    scene = load_scene(args.data)
    if scene is None:
        return 2
    g, cams = scene
    index = {c.name: i for i, c in enumerate(cams)}
    report = {}
    for obj in args.objects.split(","):
        t0 = time.perf_counter()
        masks = load_view_masks(MASKS, obj)
        per_view = {v: mask_weights(g, cams, {index[v]: m}) for v, (m, _) in masks.items()}
        w1 = sum(w[0] for w in per_view.values())
        w0 = sum(w[1] for w in per_view.values())
        lifted = score_views(g, cams, np.flatnonzero(w1 > w0), masks)
        left_out = {}
        for v in masks:
            o1, o0 = w1 - per_view[v][0], w0 - per_view[v][1]
            left_out[v] = score_views(g, cams, np.flatnonzero(o1 > o0), {v: masks[v]}).per_view[v].iou
        candidates = np.flatnonzero((w1 > 0.02 * (w1 + w0)) | (w1 > w0))
        views = [(*pixel_weights(g, cams[index[v]], candidates), m.ravel()) for v, (m, _) in masks.items()]
        fitted = fit_subset(views, (w1 > w0)[candidates].astype(np.float64), args.iterations)
        fit_scores = score_views(g, cams, candidates[fitted > 0.5], masks)
        loo = np.array(list(left_out.values()))
        rows = {
            "all masks": (lifted.miou, min(s.iou for s in lifted.per_view.values())),
            "leave one out": (float(loo.mean()), float(loo.min())),
            "fitted": (fit_scores.miou, min(s.iou for s in fit_scores.per_view.values())),
        }
        fit_out = {}
        if args.fit_left_out:
            for k, v in enumerate(masks):
                others = [view for j, view in enumerate(views) if j != k]
                start = (w1 - per_view[v][0] > w0 - per_view[v][1])[candidates].astype(np.float64)
                x = fit_subset(others, start, args.iterations)
                fit_out[v] = float(hard_ious([views[k]], x)[0])
            f = np.array(list(fit_out.values()))
            rows["fitted, left out"] = (float(f.mean()), float(f.min()))
        for name, (miou, worst) in rows.items():
            print(f"{obj:5s} {name:14s} mIoU {miou:.3f} worst {worst:.3f}", flush=True)
        print(f"{obj:5s} {len(masks)} photos, {len(candidates):,} candidates, {time.perf_counter() - t0:.0f} s")
        report[obj] = {
            **{name: {"miou": round(m, 4), "worst": round(w, 4)} for name, (m, w) in rows.items()},
            "leave_one_out_views": {v: round(float(x), 4) for v, x in left_out.items()},
            "fitted_views": {v: round(s.iou, 4) for v, s in fit_scores.per_view.items()},
            "fitted_left_out_views": {v: round(x, 4) for v, x in fit_out.items()},
        }
    if args.json:
        args.json.write_text(json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
