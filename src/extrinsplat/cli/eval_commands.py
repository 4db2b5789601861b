"""`extrinsplat eval lerf | scannet | views`: the evaluation protocols over a built index."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from extrinsplat import index as index_api  # its query is looked up at each call
from extrinsplat.build.pipeline import load_scene, open_built
from extrinsplat.cli.query_commands import _read_ids
from extrinsplat.evaluation import lerf, scannet
from extrinsplat.evaluation.scannet import labels_from_selections
from extrinsplat.io.cameras import scale_cameras
from extrinsplat.io.files import write_atomically

# -- eval ------------------------------------------------------------------------------------------


def _check_eval_args(args) -> None:
    """Check, before the evaluation runs, that --eta is a cosine and --json can be written.

    An existing --json file is replaced only with --overwrite.
    """
    if args.eta is not None and not -1.0 <= args.eta <= 1.0:
        raise ValueError(f"--eta must be a cosine in [-1, 1], got {args.eta}")
    if not args.json:
        return
    target = Path(args.json)
    if target.is_dir():
        raise IsADirectoryError(f"--json {target}: is a folder, not a file")
    if not target.parent.is_dir():
        raise FileNotFoundError(f"--json {target}: the folder {target.parent} does not exist")
    if target.exists() and not args.overwrite:
        raise FileExistsError(f"{target}: file exists; pass --overwrite to replace it")


def _json_ready(value):
    """The value with every non-finite float (NaN: nothing to score) as None.

    So the report is strict JSON (null) that every parser reads.
    """
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _write_report(args, default_name: str, report: dict) -> None:
    """Write the evaluation report as JSON.

    To --json (never overwritten without --overwrite), or else to OUT_DIR/default_name (replaced:
    it belongs to the run).
    """
    path = Path(args.json) if args.json else Path(args.out_dir) / default_name
    plain = json.loads(json.dumps(report, default=float))  # NumPy scalars as Python ones (NaN kept)
    data = json.dumps(_json_ready(plain), indent=1, allow_nan=False).encode()
    write_atomically(path, lambda f: f.write(data), overwrite=args.overwrite or not args.json)
    print(f"wrote {path}")


def cmd_eval_lerf(args) -> int:
    """`extrinsplat eval lerf`: LERF-OVS mIoU and accuracy of a built LERF scene.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options of the subcommand (see build_parser).

    Returns
    -------
    int
        The exit code, 0.

    Raises
    ------
    ValueError, OSError
        For options that do not fit and files that cannot be used (main prints them as one line).

    """
    _check_eval_args(args)
    built = open_built(args.out_dir)
    annotations = lerf.load_lerf_annotations(args.labels, scene=None if args.partial else "auto")
    if not any(a.masks for a in annotations):
        raise ValueError(f"{args.labels}: the label files name no (frame, category) pair to evaluate")
    scene = built.scene
    cams = lerf.cameras_for_frames(scene.cameras, annotations)

    def select(text: str):
        return index_api.query(
            built.index,
            text,
            built.encoder,
            threshold=args.eta,
            best_if_none=args.best_if_none,
            rule=getattr(args, "rule", "paper"),
        ).gaussians

    result = lerf.evaluate_lerf(
        scene.gaussians, cams, annotations, select, protocol=args.protocol, threshold=args.threshold
    )
    print(
        f"LERF-OVS ({result.protocol}, mask threshold {result.threshold}): {len(result.pairs)} (frame, category) pairs"
    )
    for p in result.pairs:
        print(f"  {p.frame:<14} {p.category:<28} IoU {p.iou:.3f}  ({p.n_selected:,} Gaussians)")
    print(f"mIoU {result.miou:.4f}  Acc@0.25 {result.acc_25:.4f}  Acc@0.5 {result.acc_50:.4f}")
    _write_report(args, f"eval_lerf_{result.protocol}.json", result.summary())
    return 0


def selection_labels(index, encoder, class_names, threshold=None, rule="paper"):
    """Per-Gaussian classes predicted by querying each class name.

    A Gaussian takes the class of the best-scoring object that holds it.

    Parameters
    ----------
    index : ExtrinsicIndex
        The index.
    encoder : TextEncoder
        Its text encoder.
    class_names : sequence of str
        The classes, queried in order (class c + 1 is class_names[c]).
    threshold : float, optional
        The match threshold η (default: the encoder's).
    rule : {"paper", "relative"}, optional
        The query rule; the paper protocol's Eq. (6) by default.

    Returns
    -------
    np.ndarray
        (N,) int64 classes 1..C, 0 where no class selects the Gaussian.
    """
    selections = index_api.query(index, list(class_names), encoder, threshold=threshold, rule=rule)
    ids, scores = [], []
    for sel in selections:
        members = [index.gaussians(int(o)) for o in sel.objects]
        gauss = np.concatenate(members) if members else np.zeros(0, np.int64)
        score = np.repeat(np.asarray(sel.scores, np.float64), [m.size for m in members])
        order = np.lexsort((-score, gauss))  # per Gaussian, its best-scoring object first
        first = np.ones(order.size, bool)
        first[1:] = gauss[order][1:] != gauss[order][:-1]
        ids.append(gauss[order][first].astype(np.int64))
        scores.append(score[order][first])
    return labels_from_selections(ids, index.n_gaussians, scores)


def cmd_eval_scannet(args) -> int:
    """`extrinsplat eval scannet`: ScanNet per-class IoU and accuracy of a built scene.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options of the subcommand (see build_parser).

    Returns
    -------
    int
        The exit code, 0.

    Raises
    ------
    ValueError, OSError
        For options that do not fit and files that cannot be used (main prints them as one line).

    """
    _check_eval_args(args)
    built = open_built(args.out_dir)
    gt = scannet.load_scannet_labels(args.labels)
    if len(gt) != built.index.n_gaussians:
        raise ValueError(
            f"{args.labels}: {len(gt):,} labelled points but the scene has {built.index.n_gaussians:,} Gaussians "
            "(the protocol needs Gaussian i = point i of the labelled mesh)"
        )
    names = scannet.class_names(args.classes)
    pred = selection_labels(built.index, built.encoder, names, args.eta, rule=getattr(args, "rule", "paper"))
    result = scannet.evaluate_scannet(pred, gt, built.scene.gaussians, n_classes=args.classes)
    if not result.present:
        raise ValueError(
            f"{args.labels}: no evaluated Gaussian has a class of the {args.classes}-class subset; nothing to score"
        )
    print(
        f"ScanNet {args.classes} classes: {result.n_evaluated:,} Gaussians evaluated, "
        f"{result.n_ignored:,} ignored (opacity < 0.1)"
    )
    for name in result.present:
        print(f"  {name:<16} IoU {result.class_iou[name]:.3f}  Acc {result.class_acc[name]:.3f}")
    print(f"mIoU {result.miou:.4f}  mAcc {result.macc:.4f}")
    _write_report(args, f"eval_scannet_{args.classes}.json", result.summary())
    return 0


def cmd_eval_views(args) -> int:
    """`extrinsplat eval views SCENE --masks DIR --object NAME --ids FILE`: a selection against view masks.

    The NVOS / SPIn-NeRF protocol of `extrinsplat.evaluation.views`: in every view with a mask of
    the object, a pixel is selected where the selection holds at least --threshold of its
    rendered weight; IoU and accuracy per view, their means and the worst view, per split.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options of the subcommand (see build_parser).

    Returns
    -------
    int
        The exit code, 0.

    Raises
    ------
    ValueError, OSError
        For options that do not fit and files that cannot be used (main prints them as one line).
    """
    from extrinsplat.evaluation.views import load_view_masks, score_views

    if not 0.0 < args.threshold <= 1.0:
        raise ValueError(f"--threshold must be in (0, 1], got {args.threshold}")
    _check_eval_args(args)
    masks = load_view_masks(args.masks, args.object, split=args.split)
    if not masks:
        raise ValueError(f"{args.masks}: no view of the {args.split!r} split has a mask of {args.object!r}")
    scene = load_scene(args.scene, ply=args.ply, images=args.images)
    names = {c.name for c in scene.cameras}
    missing = sorted(set(masks) - names)
    if missing:
        raise ValueError(f"{args.masks}: views {', '.join(missing)} are not cameras of the scene")
    ids = _read_ids(Path(args.ids), len(scene.gaussians))
    h, w = next(iter(masks.values()))[0].shape  # the cameras at the masks' size
    cams = [c if (c.width, c.height) == (w, h) else scale_cameras([c], (w, h))[0] for c in scene.cameras]
    result = score_views(scene.gaussians, cams, ids, masks, threshold=args.threshold)
    print(f"{args.object}: {ids.size:,} Gaussians scored in {len(result.per_view)} views (share >= {args.threshold})")
    for name, s in result.per_view.items():
        print(f"  {name:<20} {s.split:<8} IoU {s.iou:.3f}  Acc {s.accuracy:.3f}")
    report = result.summary()
    for split in sorted({s.split for s in result.per_view.values()} - {""}):
        part = result.subset(split)
        report[f"{split}_miou"] = round(part.miou, 4)
        print(f"{split:<8} mIoU {part.miou:.4f} ({len(part.per_view)} views)")
    print(f"mIoU {result.miou:.4f}  worst {report['min_iou']:.4f}  mAcc {result.macc:.4f}")
    if args.json:
        _write_report(args, "", report)
    return 0
