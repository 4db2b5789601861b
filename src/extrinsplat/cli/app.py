"""The `extrinsplat` command line: its parser and main (see docs/cli.md).

What each subcommand does is in extrinsplat.cli.commands.

Bad input (a missing file, a malformed folder, an option that does not fit) ends with exit
code 2 and one line naming the problem; an interrupted build ends with 130 and resumes when
run again.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

import numpy as np

from extrinsplat.cli.commands import cmd_build, cmd_demo, cmd_info, cmd_render
from extrinsplat.cli.eval_commands import cmd_eval_lerf, cmd_eval_scannet, cmd_eval_views
from extrinsplat.cli.query_commands import cmd_edit, cmd_query
from extrinsplat.cli.view_commands import cmd_select, cmd_view
from extrinsplat.semantics.vlm import VLMError


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, e.g. 320x240, got {text!r}") from None
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"size must be positive, got {text!r}")
    return w, h


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or more, got {value}")
    return value


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a number above 0, got {text!r}")
    return value


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


# -- parsing helpers ---------------------------------------------------------------------------


def _floats(n: int, what: str):
    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(x) for x in text.split(","))
        except ValueError:
            values = ()
        if len(values) != n or not all(math.isfinite(v) for v in values):
            raise argparse.ArgumentTypeError(f"expected {what} as {n} comma-separated numbers, got {text!r}")
        return values

    return parse


def _point_list(text: str) -> np.ndarray:
    """'x,y[,x,y...]' as an (n, 2) float array."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected x,y[,x,y...] numbers, got {text!r}") from None
    if not values or len(values) % 2 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected pairs x,y[,x,y...] of finite numbers, got {text!r}")
    return np.asarray(values).reshape(-1, 2)


def _rotation(text: str):
    """'AXIS,DEGREES' with AXIS x, y or z, or 'AX,AY,AZ,DEGREES' -> (3, 3) rotation matrix."""
    parts = text.split(",")
    axes = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
    try:
        if len(parts) == 2 and parts[0].strip().lower() in axes:
            axis, degrees = np.array(axes[parts[0].strip().lower()]), float(parts[1])
        elif len(parts) == 4:
            axis, degrees = np.array([float(x) for x in parts[:3]]), float(parts[3])
        else:
            raise ValueError
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected AXIS,DEGREES (axis x, y, z or three numbers), e.g. z,90 or 0,0,1,90; got {text!r}"
        ) from None
    norm = float(np.linalg.norm(axis))
    if not (math.isfinite(degrees) and math.isfinite(norm) and norm > 0):
        raise argparse.ArgumentTypeError(
            f"rotation axis must be a non-zero finite vector and the angle finite, got {text!r}"
        )
    k = axis / norm
    a = math.radians(degrees)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(a) * kx + (1 - math.cos(a)) * (kx @ kx)  # Rodrigues


def _add_selection_options(p) -> None:
    p.add_argument(
        "--rule",
        choices=("relative", "paper"),
        help="match rule: relative (default: a noun match, or the best object standing out from the others and "
        "from generic words) or paper (cosine > η, Eq. (6)); --threshold or --top-k alone imply paper",
    )
    p.add_argument(
        "--threshold", type=float, help="match threshold η on the cosine (default: the encoder's, 0.8 for MiniLM)"
    )
    p.add_argument("--top-k", type=_positive_int, help="keep the k best objects (alone: the k best whatever η)")
    p.add_argument("--best-if-none", action="store_true", help="when nothing matches, take the single best object")


class _Parser(argparse.ArgumentParser):
    """A parser that reports option errors as one line, like every other error.

    The subcommands' parsers are of this class too: "extrinsplat build: error: ... (see
    extrinsplat build --help)".
    """

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The parser of the `extrinsplat` command and its subcommands (docs/cli.md).

    Returns
    -------
    argparse.ArgumentParser
        Each subcommand's namespace holds ``func``, the ``cmd_*`` function that runs it.
    """
    parser = _Parser(prog="extrinsplat", description="Text-searchable 3D Gaussian Splatting scenes.")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="run the method on a built-in synthetic scene (no network, no models)")
    demo.add_argument("--out", default="demo_out", help="output folder (default: demo_out)")
    demo.add_argument("--seed", type=_non_negative_int, default=0)
    demo.add_argument("--views", type=_positive_int, default=24)
    demo.add_argument(
        "--gaussians-per-object",
        type=_positive_int,
        default=3000,
        help="Gaussians per object (default 3000; at least 12, one per part of the car)",
    )
    demo.add_argument("--size", type=_size, default=(320, 240), help="image size WIDTHxHEIGHT (default 320x240)")
    demo.add_argument("--overwrite", action="store_true", help="write into a non-empty folder the demo did not make")
    demo.set_defaults(func=cmd_demo)

    info = sub.add_parser("info", help="describe a 3DGS PLY file or a scene folder (what a build would use)")
    info.add_argument("ply", help="a PLY file, or a scene folder: cameras, photos, PLY, cfg_args")
    info.set_defaults(func=cmd_info)

    rend = sub.add_parser("render", help="render a 3DGS PLY from the cameras of a scene")
    rend.add_argument("ply", help="INRIA 3DGS PLY file")
    rend.add_argument("--cameras", required=True, help="COLMAP model or scene folder, cameras.json or transforms.json")
    rend.add_argument("--out", required=True, help="output folder for one PNG per view")
    rend.add_argument("--views", nargs="*", help="camera names or indices (default: all)")
    rend.add_argument(
        "--scale", type=float, help="image scale factor, e.g. 0.25 (default: the trained resolution, else 1)"
    )
    rend.add_argument("--white", action="store_true", help="white background (default black)")
    rend.add_argument(
        "--overwrite",
        action="store_true",
        help="write into a non-empty folder this command did not make (a folder it made is its own)",
    )
    rend.set_defaults(func=cmd_render)

    build = sub.add_parser("build", help="build the searchable index of a trained scene (resumable)")
    build.add_argument(
        "scene",
        nargs="+",
        help="INRIA output folder, COLMAP folder (images/, sparse/0) or nerfstudio folder; several: a batch, "
        "each built into OUT/<its folder name> over one cluster",
    )
    build.add_argument("--out", required=True, help="output folder (an earlier build there is resumed)")
    build.add_argument("--iteration", type=int, help="INRIA iteration to read (default: the latest)")
    build.add_argument("--ply", help="the trained PLY, when it is not where the folder keeps it")
    build.add_argument("--images", help="folder of the photos (default: from cfg_args, or SCENE/images)")
    build.add_argument(
        "--scale",
        type=float,
        help="image scale factor for masks and grouping, e.g. 0.25 (default: the trained resolution of cfg_args)",
    )
    build.add_argument(
        "--masks",
        nargs="+",
        metavar="DIR",
        help="label folder (object_mask/ or level<k>/ subfolders), or one folder per level",
    )
    build.add_argument("--sam-encoder", help="SAM-family image encoder (ONNX)")
    build.add_argument("--sam-decoder", help="SAM-family mask decoder (ONNX)")
    build.add_argument(
        "--sam",
        metavar="HUB_ID_OR_FOLDER",
        help="SAM-family model by Hugging Face Hub id (e.g. Xenova/slimsam-77-uniform) or folder, "
        "instead of --sam-encoder/--sam-decoder",
    )
    build.add_argument("--points-per-side", type=_positive_int, default=32, help="SAM point grid per side (default 32)")
    build.add_argument(
        "--vlm-url", help="VLM server base URL, e.g. http://localhost:11434/v1 (key from EXTRINSPLAT_VLM_API_KEY)"
    )
    build.add_argument("--vlm-model", help="VLM model name, e.g. qwen2.5vl:7b")
    build.add_argument(
        "--vlm-api", choices=("openai", "gemini", "ollama"), help="VLM protocol (default openai-compatible)"
    )
    build.add_argument("--hypotheses", help="hypotheses file: JSON {object id: [nouns]} instead of a VLM")
    build.add_argument("--encoder", choices=("minilm", "clip"), default="minilm", help="text encoder (default minilm)")
    build.add_argument("--clip-model", help="CLIP text tower as ONNX (with --encoder clip)")
    build.add_argument("--clip-merges", help="CLIP's BPE merges file (default: found beside the model)")
    build.add_argument(
        "--clip",
        metavar="HUB_ID_OR_FOLDER",
        help="CLIP text encoder by Hugging Face Hub id (e.g. Xenova/clip-vit-base-patch32) or folder "
        "(implies --encoder clip; instead of --clip-model/--clip-merges)",
    )
    build.add_argument(
        "--revision", help="Hub branch, tag or commit of the --sam and --clip repositories (default main)"
    )
    build.add_argument(
        "--views", type=_positive_int, metavar="STRIDE", help="use every STRIDE-th view for masks and grouping"
    )
    build.add_argument(
        "--tau-h", type=float, default=0.9, help="neutral points: entropy threshold in bits (default 0.9)"
    )
    build.add_argument("--tau-alpha", type=float, default=0.1, help="neutral points: opacity threshold (default 0.1)")
    build.add_argument("--neutral", choices=("both", "entropy", "opacity", "off"), default="both")
    build.add_argument("--key-views", type=_positive_int, default=3, help="key views per object (default 3)")
    build.add_argument(
        "--allow-missing",
        action="store_true",
        help="give views without label files empty labels, and index objects without nouns (failed VLM answers), "
        "instead of stopping (a VLM that answered for no object still stops the build)",
    )
    build.add_argument(
        "--overwrite",
        action="store_true",
        help="write into a non-empty folder that holds no earlier build (its own entries are never replaced)",
    )
    build.add_argument("--quiet", action="store_true", help="no progress bars and no report")
    cluster = build.add_mutually_exclusive_group()
    cluster.add_argument(
        "--dask",
        metavar="ADDRESS",
        help="run SAM masks, grouping and key views on this Dask scheduler, e.g. tcp://host:8786 (the dask extra)",
    )
    cluster.add_argument(
        "--workers",
        type=_positive_int,
        metavar="N",
        help="run SAM masks, grouping and key views on a local Dask cluster of N worker processes",
    )
    build.set_defaults(func=cmd_build)

    q = sub.add_parser("query", help="select the Gaussians of the objects a text names")
    q.add_argument("out_dir", help="folder written by `extrinsplat build`")
    q.add_argument("text", nargs="+", help="one or more query texts")
    _add_selection_options(q)
    q.add_argument(
        "--views", help="cameras to render, by index or name: 0,5 (default: the best object's first key view)"
    )
    q.add_argument("--no-render", action="store_true", help="write the ids only")
    q.add_argument(
        "--write-empty", action="store_true", help="write ids.npy and ids.txt for a text that matches nothing too"
    )
    q.add_argument(
        "--ply", help="also write the selection alone: .ply, .compressed.ply, .spz or .splat (format by suffix)"
    )
    q.add_argument("--out", help="folder for the results (default OUT_DIR/queries); one subfolder per text")
    q.add_argument(
        "--overwrite", action="store_true", help="replace an existing --ply file, or earlier results in --out"
    )
    q.set_defaults(func=cmd_query)

    e = sub.add_parser("edit", help="edit the Gaussians a text selects and write a new PLY")
    e.add_argument("out_dir", help="folder written by `extrinsplat build`")
    e.add_argument("text", nargs="?", help="query text (or --ids)")
    e.add_argument("--ids", help="a selection written by `extrinsplat query` (ids.npy or ids.txt) instead of a text")
    _add_selection_options(e)
    op = e.add_mutually_exclusive_group(required=True)
    op.add_argument("--remove", action="store_true", help="delete the selection")
    op.add_argument("--keep", action="store_true", help="keep the selection only")
    op.add_argument(
        "--translate", type=_floats(3, "an offset"), metavar="X,Y,Z", help="move by an offset in world units"
    )
    op.add_argument(
        "--rotate", type=_rotation, metavar="AXIS,DEG", help="rotate about the selection's centre: z,90 or 0,0,1,90"
    )
    op.add_argument("--scale", type=float, metavar="F", help="scale about the selection's centre")
    op.add_argument(
        "--recolor", type=_floats(3, "an RGB colour in [0, 1]"), metavar="R,G,B", help="set the colour (SH DC)"
    )
    op.add_argument(
        "--tint", type=_floats(3, "an RGB colour in [0, 1]"), metavar="R,G,B", help="blend the colour towards R,G,B"
    )
    e.add_argument(
        "--fill",
        action="store_true",
        help="with --remove: fill the hole it leaves with new Gaussians, from the scene's cameras (edit.fill_hole)",
    )
    e.add_argument(
        "--keep-view-dependent", action="store_true", help="with --recolor: keep the view-dependent SH terms"
    )
    e.add_argument("--strength", type=float, default=0.5, help="with --tint: blend strength in [0, 1] (default 0.5)")
    e.add_argument(
        "--out",
        "--ply",
        dest="out",
        required=True,
        help="the edited scene to write: .ply, .compressed.ply, .spz or .splat (format by suffix)",
    )
    e.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    e.set_defaults(func=cmd_edit)

    vw = sub.add_parser("view", help="the web viewer: queries highlighted, objects, boxes drawn into new objects")
    vw.add_argument("source", help="an index folder (written by `extrinsplat build` or the demo) or a PLY")
    vw.add_argument("--host", default="127.0.0.1", help="interface to serve on (default: this machine only)")
    vw.add_argument("--port", type=_non_negative_int, default=8080, help="TCP port (0: a free one; default 8080)")
    vw.add_argument(
        "--render",
        choices=("splats", "server"),
        default="splats",
        help="splats: the browser draws the Gaussians (WebGL); server: frames of this project's rasterizer",
    )
    vw.add_argument("--max-side", type=_positive_int, default=640, help="--render server: frame size, pixels")
    vw.add_argument(
        "--moving-side",
        type=_positive_int,
        default=320,
        help="--render server: frame size while the camera moves (a full frame follows when it rests)",
    )
    vw.set_defaults(func=cmd_view)

    sl = sub.add_parser("select", help="index one object from a box and/or points in one photo (prompted selection)")
    sl.add_argument("scene", help="the trained scene folder")
    sl.add_argument("--view", required=True, help="the photo's camera name, e.g. frame_0001")
    sl.add_argument("--box", type=_floats(4, "x0,y0,x1,y1"), help="x0,y0,x1,y1 in pixels of the photo file")
    sl.add_argument("--points", type=_point_list, help="x,y[,x,y...] object points in pixels of the photo file")
    sl.add_argument("--nouns", required=True, help="comma-separated nouns of the object, e.g. 'doll,figurine'")
    sl.add_argument("--out", required=True, help="the index folder to add the object to (made when absent)")
    sl.add_argument("--rounds", type=_non_negative_int, default=3, help="propagation rounds (default 3)")
    sl.add_argument(
        "--rule",
        choices=("paper", "clean"),
        default="paper",
        help=(
            "paper: W1 > W0 alone (default); clean: also the visibility vote, holes, depth, GrabCut's growth "
            "band and the propagated masks' check (docs/snowmiku_doll.md)"
        ),
    )
    sl.add_argument(
        "--min-visible",
        type=_positive_float,
        help="propagate only into photos that see at least this fraction as many of the selection's centres "
        "as the prompt photo (e.g. 0.5; select_by_prompt's min_visible)",
    )
    sl.add_argument(
        "--behind-tol",
        type=_positive_float,
        help="after the last round, drop the members that lie behind the object by this fraction of its depth "
        "in most of the photos (e.g. 0.1; select_by_prompt's behind_tol)",
    )
    sl.add_argument("--ply", help="the trained PLY, when the folder keeps it elsewhere")
    sl.add_argument("--images", help="the photos' folder, when the folder does not say")
    sl.set_defaults(func=cmd_select)

    ev = sub.add_parser("eval", help="benchmark protocols (LERF-OVS, ScanNet) as OpenGaussian runs them")
    evs = ev.add_subparsers(dest="protocol_set", required=True)
    el = evs.add_parser("lerf", help="LERF-OVS: rendered selections against LangSplat's label polygons")
    el.add_argument("out_dir", help="folder written by `extrinsplat build` for a LERF scene")
    el.add_argument("--labels", required=True, help="the scene's label folder (frame_*.json)")
    el.add_argument("--protocol", choices=("opengaussian", "per_frame_mean", "langsplat_2d"), default="opengaussian")
    el.add_argument(
        "--partial",
        action="store_true",
        help="evaluate the frames the folder holds, even when it is named after a LERF-OVS scene and lacks some "
        "of its evaluated frames",
    )
    el.add_argument("--threshold", type=float, help="mask threshold (default 0.7 opacity; 0.4 for langsplat_2d)")
    el.add_argument("--eta", type=float, help="query match threshold η (default: the encoder's)")
    el.add_argument("--best-if-none", action="store_true", help="a query matching nothing takes its best object")
    el.add_argument(
        "--rule",
        choices=("paper", "relative"),
        default="paper",
        help="query match rule (default paper: cosine > η, Eq. (6), the paper's protocol)",
    )
    el.add_argument("--json", help="report file (default OUT_DIR/eval_lerf_<protocol>.json)")
    el.add_argument("--overwrite", action="store_true", help="replace an existing --json file")
    el.set_defaults(func=cmd_eval_lerf)
    es = evs.add_parser("scannet", help="ScanNet: per-Gaussian classes against the labelled mesh points")
    es.add_argument("out_dir", help="folder written by `extrinsplat build` for a ScanNet scene")
    es.add_argument("--labels", required=True, help="<scene>_vh_clean_2.labels.ply (Gaussian i = point i)")
    es.add_argument("--classes", type=int, choices=(19, 15, 10), default=19)
    es.add_argument("--eta", type=float, help="query match threshold η (default: the encoder's)")
    es.add_argument(
        "--rule",
        choices=("paper", "relative"),
        default="paper",
        help="query match rule (default paper: cosine > η, Eq. (6), the paper's protocol)",
    )
    es.add_argument("--json", help="report file (default OUT_DIR/eval_scannet_<classes>.json)")
    es.add_argument("--overwrite", action="store_true", help="replace an existing --json file")
    es.set_defaults(func=cmd_eval_scannet)
    evw = evs.add_parser("views", help="a selection's rendered masks against hand-made view masks (NVOS protocol)")
    evw.add_argument("scene", help="the trained scene folder")
    evw.add_argument("--masks", required=True, help="the mask folder (label PNGs and masks.json)")
    evw.add_argument("--object", required=True, help="the object's name in masks.json, e.g. doll")
    evw.add_argument("--ids", required=True, help="the selection's Gaussian ids (.npy or whitespace-separated text)")
    evw.add_argument("--split", choices=("tune", "holdout"), help="only the views of this split (default both)")
    evw.add_argument(
        "--threshold", type=float, default=0.5, help="a pixel is selected at this share of its weight (default 0.5)"
    )
    evw.add_argument("--ply", help="the trained PLY, when the folder keeps it elsewhere")
    evw.add_argument("--images", help="the photos' folder, when the folder does not say")
    evw.add_argument("--json", help="also write the report to this file")
    evw.add_argument("--overwrite", action="store_true", help="replace an existing --json file")
    evw.set_defaults(func=cmd_eval_views, eta=None)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the `extrinsplat` command.

    Parameters
    ----------
    argv : list of str, optional
        The arguments (default: sys.argv[1:]).

    Returns
    -------
    int
        The exit code: 0, 2 for bad input (one line on stderr naming the problem; argparse exits
        with 2 itself for bad options), 130 for an interrupt, 141 when the reader of the output
        went away.
    """
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except BrokenPipeError:  # the reader went away (| head): stop quietly, as other tools do
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except (OSError, ValueError, KeyError, VLMError) as exc:
        message = str(exc.args[0] if isinstance(exc, KeyError) and exc.args else exc)
        print(f"extrinsplat {args.command}: error: {_in_cli_words(message)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"extrinsplat {args.command}: interrupted"
            + ("; run the same command again to resume" if args.command == "build" else ""),
            file=sys.stderr,
        )
        return 130


# The library's hints name its keyword arguments; on the command line they are these options.
_CLI_WORDS = {
    "pass overwrite=True": "pass --overwrite",
    "pass allow_missing=True": "pass --allow-missing",
    "allow_missing=True": "--allow-missing",
    "pass merges_path=": "pass --clip-merges",
}


def _in_cli_words(message: str) -> str:
    for python, option in _CLI_WORDS.items():
        message = message.replace(python, option)
    return message


if __name__ == "__main__":
    sys.exit(main())
