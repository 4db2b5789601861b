"""`extrinsplat query` and `extrinsplat edit`: text queries over a built index, their files and renders, and edits."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from extrinsplat import edit
from extrinsplat import index as index_api  # its query is looked up at each call
from extrinsplat.build.pipeline import open_built
from extrinsplat.cli.commands import _result_folders, _view_indices
from extrinsplat.edit import highlight_render, keep
from extrinsplat.io.files import save_png, write_atomically
from extrinsplat.io.formats import SUFFIXES, save_splat

# -- query ---------------------------------------------------------------------------------------


def _select(built, text: str, args):
    return index_api.query(
        built.index,
        text,
        built.encoder,
        threshold=args.threshold,
        top_k=args.top_k,
        best_if_none=args.best_if_none,
        rule=getattr(args, "rule", None),
    )


def _print_selection(built, sel, threshold) -> None:
    index = built.index
    if not len(sel):
        if sel.closest_id is None:
            print(f"{sel.text!r}: no object matches (rule {sel.rule}; no object has nouns)")
            return
        o = index.object_ids.index(sel.closest_id)
        print(
            f"{sel.text!r}: no object matches (rule {sel.rule}); closest {sel.closest_id} "
            f"[{', '.join(index.nouns[o])}] score {sel.closest_score:.3f}, "
            f"{-sel.closest_margin:.3f} short of the rule's bar"
        )
        return
    print(
        f"{sel.text!r}: {len(sel)} object{'' if len(sel) == 1 else 's'}, {len(sel.gaussians):,} Gaussians "
        f"(rule {sel.rule})"
    )
    for o, oid, score, margin, noun in zip(sel.objects, sel.object_ids, sel.scores, sel.margins, sel.nouns):
        nouns = ", ".join(index.nouns[int(o)])
        print(
            f"  {oid:<10} {score:6.3f}  margin {margin:+.3f}  {noun:<20} [{nouns}]  {index.sizes()[int(o)]:,} Gaussians"
        )


def _write_ids(folder: Path, sel, write_empty: bool = True) -> list[Path]:
    """selection.json always; ids.npy and ids.txt when something matched or `write_empty` (stale ones removed)."""
    written = []
    ids_files = [folder / "ids.npy", folder / "ids.txt"]
    if len(sel) or write_empty:
        buffer = io.BytesIO()
        np.save(buffer, sel.gaussians.astype(np.int64), allow_pickle=False)
        write_atomically(ids_files[0], lambda f: f.write(buffer.getvalue()), overwrite=True)
        text = "".join(f"{i}\n" for i in sel.gaussians.tolist()).encode()
        write_atomically(ids_files[1], lambda f: f.write(text), overwrite=True)
        written += ids_files
    else:
        for f in ids_files:  # an earlier answer's ids must not pass for this one's
            f.unlink(missing_ok=True)
    summary = {
        "text": sel.text,
        "rule": sel.rule,
        "objects": list(sel.object_ids),
        "scores": [float(s) for s in sel.scores],
        "margins": [float(m) for m in sel.margins],
        "nouns": list(sel.nouns),
        "n_gaussians": len(sel.gaussians),
        "closest": {
            "object": sel.closest_id,
            "score": None if sel.closest_id is None else float(sel.closest_score),
            "margin": None if sel.closest_id is None else float(sel.closest_margin),
        },
    }
    data = json.dumps(summary, indent=1).encode()
    write_atomically(folder / "selection.json", lambda f: f.write(data), overwrite=True)
    return written + [folder / "selection.json"]


def cmd_query(args) -> int:
    """`extrinsplat query`: per text the Gaussians selected (ids, renders, optionally a PLY).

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
    if args.ply and len(args.text) > 1:
        raise ValueError("--ply writes one selection: give one query text")
    if args.ply:
        _check_splat_suffix(args.ply, "--ply")
    if args.ply and Path(args.ply).exists() and not args.overwrite:
        raise FileExistsError(f"{args.ply}: file exists; pass --overwrite to replace it")
    built = open_built(args.out_dir)
    out_root = Path(args.out) if args.out else Path(args.out_dir) / "queries"
    if not args.out and out_root.is_symlink():  # the build folder's own results stay in it
        raise ValueError(f"{out_root}: is a symbolic link; results are not written through it (move it away)")
    folders = _result_folders(out_root, args.text)
    if args.out and not args.overwrite:  # a folder the user named: its results are not replaced unasked
        taken = [f for f in folders if f.exists() and any(f.iterdir())]
        if taken:
            raise FileExistsError(f"{taken[0]}: holds earlier results; pass --overwrite to replace them")
    for text, folder in zip(args.text, folders):
        sel = _select(built, text, args)
        _print_selection(built, sel, args.threshold)
        folder.mkdir(parents=True, exist_ok=True)
        written = _write_ids(folder, sel, write_empty=args.write_empty)
        if not args.no_render and len(sel):
            scene = built.scene
            for v in _view_indices(args.views, built.index, scene, sel):
                cam = scene.cameras[v]
                pics = highlight_render(scene.gaussians, cam, sel.gaussians)
                written.append(save_png(folder / f"{cam.name}_highlight.png", pics.highlight, overwrite=True))
                written.append(save_png(folder / f"{cam.name}_alone.png", pics.alone, overwrite=True))
        if args.ply:
            if not len(sel):
                raise ValueError(f"{text!r} selects no Gaussian: no PLY written")
            save_splat(args.ply, keep(built.scene.gaussians, sel.gaussians), overwrite=args.overwrite)
            written.append(Path(args.ply))
        print(f"  wrote {', '.join(str(p) for p in written)}")
    return 0


# -- edit ------------------------------------------------------------------------------------------


def cmd_edit(args) -> int:
    """`extrinsplat edit`: edit the Gaussians a text or an ids file selects, write a new PLY.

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
    out = Path(args.out)
    _check_splat_suffix(out, "--out")
    if out.exists() and not args.overwrite:
        raise FileExistsError(f"{out}: file exists; pass --overwrite to replace it")
    if (args.text is None) == (args.ids is None):
        raise ValueError("give a query text or --ids FILE (one of them)")
    if args.fill and not args.remove:
        raise ValueError("--fill goes with --remove: it fills the hole the removed selection leaves")
    built = open_built(args.out_dir)
    g = built.scene.gaussians
    if args.ids:
        ids = _read_ids(Path(args.ids), len(g))
        print(f"{args.ids}: {len(ids):,} Gaussians")
    else:
        sel = _select(built, args.text, args)
        _print_selection(built, sel, args.threshold)
        ids = sel.gaussians
    if not len(ids):
        raise ValueError("the selection is empty: nothing to edit (try a lower --threshold or another text)")
    if args.remove and args.fill:
        fill = edit.fill_hole(g, ids, built.scene.cameras)
        edited = fill.gaussians
        what = (
            f"removed and the hole filled from {len(fill.views)} of the {len(built.scene.cameras)} cameras "
            f"({fill.n_added:,} Gaussians added, {len(fill.dropped):,} dropped as smear)"
        )
    elif args.remove:
        edited, what = edit.remove(g, ids), "removed"
    elif args.keep:
        edited, what = edit.keep(g, ids), "kept alone"
    elif args.translate:
        edited, what = edit.translate(g, ids, args.translate), f"moved by {args.translate}"
    elif args.rotate is not None:
        edited, what = edit.rotate(g, ids, args.rotate), "rotated about its centre"
    elif args.scale is not None:
        edited, what = edit.scale(g, ids, args.scale), f"scaled by {args.scale} about its centre"
    elif args.recolor:
        edited = edit.recolor(g, ids, args.recolor, keep_view_dependent=args.keep_view_dependent)
        what = f"recoloured to {args.recolor}"
    else:
        edited, what = edit.tint(g, ids, args.tint, args.strength), f"tinted towards {args.tint} ({args.strength})"
    save_splat(out, edited, overwrite=args.overwrite)
    print(f"{out}: {len(ids):,} of {len(g):,} Gaussians {what}; {len(edited):,} Gaussians written")
    return 0


def _check_splat_suffix(path, option: str) -> None:
    """Refuse, before any work, a file name whose suffix names no splat format (io.formats)."""
    if not str(path).lower().endswith(SUFFIXES):
        raise ValueError(f"{option} {path}: the suffix picks the format: .ply (INRIA), .compressed.ply, .spz or .splat")


def _read_ids(path: Path, n: int):
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such ids file")
    try:
        if path.suffix.lower() == ".npy":
            # mapped first: numpy checks the declared shape against the file's size before
            # anything is allocated (a header may declare any size)
            ids = np.array(np.load(path, mmap_mode="r", allow_pickle=False))
        else:
            ids = np.array([int(t) for t in path.read_text().split()], np.int64)
    except ValueError as e:
        raise ValueError(f"{path}: not a list of Gaussian ids ({e})") from None
    ids = np.asarray(ids)
    if ids.ndim != 1 or (ids.size and not np.issubdtype(ids.dtype, np.integer)):
        raise ValueError(f"{path}: expected a 1-D array of integer ids, got {ids.dtype} {ids.shape}")
    if ids.size and (ids.min() < 0 or ids.max() >= n):
        raise ValueError(f"{path}: ids must be in 0..{n - 1}, got {ids.min()}..{ids.max()}")
    return np.unique(ids.astype(np.int64))
