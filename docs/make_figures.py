"""Draw the figures of the documentation with Pillow.

    python docs/make_figures.py            # writes docs/images/dataflow.png

The data-flow diagram of docs/concepts.md: inputs, the six steps of the method, the outputs.
Every stage is drawn with the functions that implement it (solid, blue); the kinds "partial"
(purple) and "planned" (dashed grey) stay available for stages still being built.
Only Pillow is needed; the DejaVu Sans font is used when it is installed, else Pillow's own.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from PIL import Image, ImageDraw, ImageFont

HERE = Path(__file__).resolve().parent

WIDTH = 1500
INK = (33, 37, 41)
MUTED = (95, 99, 104)
ARROW = (70, 74, 80)
FILL = {
    "input": (255, 244, 214),  # scene data the user brings
    "done": (219, 234, 254),  # implemented in this release
    "partial": (237, 233, 254),  # partly implemented
    "planned": (241, 242, 244),  # planned
    "output": (229, 245, 224),  # what a query gives back
}
EDGE = {
    "input": (191, 144, 0),
    "done": (37, 99, 235),
    "partial": (109, 40, 217),
    "planned": (140, 145, 152),
    "output": (46, 125, 50),
}


def _font(size: int, bold: bool = False) -> ImageFont.ImageFont:
    names = ["DejaVuSans-Bold.ttf", "DejaVuSans.ttf"] if bold else ["DejaVuSans.ttf"]
    for name in names:
        for folder in ("", "/usr/share/fonts/truetype/dejavu/", "/usr/share/fonts/TTF/", "/Library/Fonts/"):
            try:
                return ImageFont.truetype(folder + name, size)
            except OSError:
                continue
    try:
        return ImageFont.load_default(size=size)  # Pillow >= 10.1
    except TypeError:
        return ImageFont.load_default()


TITLE = _font(22, bold=True)
BODY = _font(17)
SMALL = _font(15)
HEAD = _font(28, bold=True)


def _dashed_line(d: ImageDraw.ImageDraw, p, q, fill, width=2, dash=10, gap=7) -> None:
    (x0, y0), (x1, y1) = p, q
    length = ((x1 - x0) ** 2 + (y1 - y0) ** 2) ** 0.5
    if length == 0:
        return
    ux, uy = (x1 - x0) / length, (y1 - y0) / length
    s = 0.0
    while s < length:
        e = min(s + dash, length)
        d.line([(x0 + ux * s, y0 + uy * s), (x0 + ux * e, y0 + uy * e)], fill=fill, width=width)
        s = e + gap


def box(d, x0, y0, x1, y1, kind, title, lines=(), status=None) -> tuple[int, int, int, int]:
    """A rounded box with a bold title, body lines and an optional status line at the bottom."""
    d.rounded_rectangle([x0, y0, x1, y1], radius=12, fill=FILL[kind])
    if kind == "planned":
        for p, q in [
            ((x0 + 12, y0), (x1 - 12, y0)),
            ((x0 + 12, y1), (x1 - 12, y1)),
            ((x0, y0 + 12), (x0, y1 - 12)),
            ((x1, y0 + 12), (x1, y1 - 12)),
        ]:
            _dashed_line(d, p, q, EDGE[kind], width=3)
    else:
        d.rounded_rectangle([x0, y0, x1, y1], radius=12, outline=EDGE[kind], width=3)
    y = y0 + 12
    d.text((x0 + 18, y), title, font=TITLE, fill=INK)
    y += 32
    for line in lines:
        d.text((x0 + 18, y), line, font=BODY, fill=INK)
        y += 24
    if status:
        d.text((x1 - 16, y1 - 10), status, font=SMALL, fill=EDGE[kind], anchor="rd")
    return x0, y0, x1, y1


def arrow(d, points, label=None, label_at=None, dashed=False, color=ARROW, anchor="lm") -> None:
    """A polyline with an arrowhead at its last point, and an optional label."""
    for p, q in zip(points[:-1], points[1:]):
        if dashed:
            _dashed_line(d, p, q, color, width=3)
        else:
            d.line([p, q], fill=color, width=3)
    (xa, ya), (xb, yb) = points[-2], points[-1]
    length = ((xb - xa) ** 2 + (yb - ya) ** 2) ** 0.5
    ux, uy = (xb - xa) / length, (yb - ya) / length
    size = 14
    left = (xb - ux * size - uy * size * 0.55, yb - uy * size + ux * size * 0.55)
    right = (xb - ux * size + uy * size * 0.55, yb - uy * size - ux * size * 0.55)
    d.polygon([(xb, yb), left, right], fill=color)
    if label:
        d.text(label_at, label, font=SMALL, fill=MUTED, anchor=anchor)


def dataflow(path: Path) -> None:
    height = 1700  # cropped to the drawing at the end
    im = Image.new("RGB", (WIDTH, height), "white")
    d = ImageDraw.Draw(im)
    d.text(
        (WIDTH // 2, 28),
        "extrinsplat: from a trained 3DGS scene to a text-searchable index",
        font=HEAD,
        fill=INK,
        anchor="mt",
    )

    # Inputs.
    top, bottom = 80, 190
    ply = box(
        d,
        60,
        top,
        470,
        bottom,
        "input",
        "trained scene (PLY)",
        ["Gaussians: means, quats, scales,", "opacities, SH (degree 0-3)"],
    )
    cams = box(
        d, 545, top, 955, bottom, "input", "cameras", ["COLMAP, 3DGS cameras.json or", "nerfstudio transforms.json"]
    )
    imgs = box(
        d, 1030, top, 1440, bottom, "input", "images", ["the photos the scene was", "trained from (one per camera)"]
    )

    # Main column.
    x0, x1 = 250, 1250
    cx = (x0 + x1) // 2
    gap = 62
    y = 265
    rows = []
    specs = [
        ("done", "(1) masks, per view and granularity level",
         ["label image per level, (L, H, W) int: 0 = no object, k = object k of that level,",
          "the same k in every view: your label folders, or SAM-family ONNX automatic masks",
          "with their ids associated across views through the scene"],
         "masks.load_label_folders · masks.generate_label_images · masks.associate_masks"),
        ("done", "(2) contributions: ONE rasterization per view, all objects and levels",
         ["W[v,l,k](g) = Σ over pixels labelled k at level l of T·α     (k = 0 included)",
          "total T_v(g) = Σ over all pixels of T·α;  label under each visible projected centre"],
         "xs.contributions"),
        ("done", "(3) grouping: backward matching + neutral points",
         ["object o = (l, k), V_o = its views:  W₁ = Σ_{v ∈ V_o} W[v,l,k],  W₀ = Σ_{v ∈ V_o} T_v − W₁",
          "foreground F_o = {g : W₁(g) > W₀(g)};  neutral C_o: centre-in-mask entropy > τ_h and",
          "opacity ≤ τ_α;  group G_o = F_o \\ C_o  (a Gaussian may be in many groups)"],
         "xs.group_objects → ObjectGroups"),
        ("done", "(4) semantics: key views, VLM nouns, text embeddings",
         ["3 views with the largest mask of o, a green outline on the original image;",
          "a VLM names five nouns \"a/b/c/d/e\" (or you type them); a text encoder embeds them"],
         "semantics.key_view_images · semantics.ask_hypotheses · semantics.MiniLMEncoder"),
        ("done", "(5) the extrinsic index L = {(G_o, nouns_o, Q_o)}, beside the scene",
         ["groups as compressed sorted index lists, nouns as text, embeddings as float16,",
          "the scene's fingerprint; nothing is written into the Gaussians"],
         "xs.build_index · ExtrinsicIndex.save · xs.load_index"),
        ("done", "(6) query",
         ["s = encode(text);  object o matches if max_q cos(s, q) > η;  answer = ∪ G_o"],
         "xs.query → Selection"),
    ]  # fmt: skip
    for kind, title, lines, status in specs:
        h = 44 + 24 * len(lines) + 30
        rows.append(box(d, x0, y, x1, y + h, kind, title, lines, status))
        y += h + gap

    # Outputs.
    out_top = y
    out_bottom = out_top + 105
    outs = [
        box(
            d,
            60,
            out_top,
            470,
            out_bottom,
            "output",
            "selection",
            ["Gaussian ids: a union of groups"],
            "Selection.gaussians",
        ),
        box(
            d,
            545,
            out_top,
            955,
            out_bottom,
            "output",
            "renders",
            ["highlighted, alone, its α mask"],
            "edit.highlight_render",
        ),
        box(
            d,
            1030,
            out_top,
            1440,
            out_bottom,
            "output",
            "edits",
            ["removed / moved / recoloured PLY"],
            "edit.remove, ... save_ply",
        ),
    ]

    # Inputs -> masks.
    m = rows[0]
    for b, tx in ((ply, cx - 300), (cams, cx), (imgs, cx + 300)):
        bx = (b[0] + b[2]) // 2
        mid = (bottom + m[1]) // 2
        arrow(d, [(bx, bottom), (bx, mid), (tx, mid), (tx, m[1])] if bx != tx else [(bx, bottom), (tx, m[1])])

    # Main chain.
    labels = [
        "label images (L, H, W) per view",
        "sparse CSR per view, streamed: no views × Gaussians array",
        "groups G_o: sets of Gaussian indices; a Gaussian may be in many",
        "five nouns + embeddings Q_o per object",
        "ExtrinsicIndex: one .npz file beside the scene",
    ]
    for a, b, label in zip(rows[:-1], rows[1:], labels):
        arrow(d, [(cx, a[3]), (cx, b[1])], label, (cx + 14, (a[3] + b[1]) // 2))

    # Side lines: Gaussians + cameras feed the rasterization, images feed the key views.
    contrib, semantics = rows[1], rows[3]
    lx = 150
    arrow(d, [(lx, ply[3]), (lx, (contrib[1] + contrib[3]) // 2), (x0, (contrib[1] + contrib[3]) // 2)], dashed=True)
    ly_mid = (ply[3] + (contrib[1] + contrib[3]) // 2) // 2
    d.multiline_text((lx - 10, ly_mid), "Gaussians\n+ cameras", font=SMALL, fill=MUTED, anchor="rm", align="right")
    rx = 1350
    arrow(
        d,
        [(rx, imgs[3]), (rx, (semantics[1] + semantics[3]) // 2), (x1, (semantics[1] + semantics[3]) // 2)],
        dashed=True,
    )
    ry_mid = (imgs[3] + (semantics[1] + semantics[3]) // 2) // 2
    d.multiline_text((rx + 10, ry_mid), "original\nimages", font=SMALL, fill=MUTED, anchor="lm")

    # Query -> outputs.
    q = rows[-1]
    mid = (q[3] + out_top) // 2
    for b in outs:
        bx = (b[0] + b[2]) // 2
        arrow(d, [(cx, q[3]), (cx, mid), (bx, mid), (bx, out_top)] if bx != cx else [(cx, q[3]), (cx, out_top)])
    d.text((cx + 14, q[3] + 14), 'text query, e.g. "bear nose"', font=SMALL, fill=MUTED, anchor="lt")

    # Legend.
    ly = out_bottom + 30
    lxs = 60
    used = {"input", "output"} | {kind for kind, *_ in specs}
    legend = [
        ("input", "input"),
        ("done", "a stage of the method (with its functions)"),
        ("partial", "partly implemented"),
        ("planned", "planned"),
        ("output", "output"),
    ]
    for kind, text in [(k, t) for k, t in legend if k in used]:
        if kind == "planned":
            d.rectangle([lxs, ly, lxs + 34, ly + 22], fill=FILL[kind])
            for p, qq in [
                ((lxs, ly), (lxs + 34, ly)),
                ((lxs, ly + 22), (lxs + 34, ly + 22)),
                ((lxs, ly), (lxs, ly + 22)),
                ((lxs + 34, ly), (lxs + 34, ly + 22)),
            ]:
                _dashed_line(d, p, qq, EDGE[kind], width=2, dash=6, gap=4)
        else:
            d.rectangle([lxs, ly, lxs + 34, ly + 22], fill=FILL[kind], outline=EDGE[kind], width=2)
        d.text((lxs + 44, ly + 11), text, font=SMALL, fill=INK, anchor="lm")
        lxs += 44 + int(d.textlength(text, font=SMALL)) + 50
    final = ly + 50
    im = im.crop((0, 0, WIDTH, final))
    path.parent.mkdir(parents=True, exist_ok=True)
    im = im.quantize(colors=96, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    im.save(path, optimize=True)
    print(f"wrote {path} ({im.width}x{im.height})")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description="Draw the documentation figures.")
    p.add_argument("--out", type=Path, default=HERE / "images", help="output folder (default: docs/images)")
    args = p.parse_args(argv)
    dataflow(args.out / "dataflow.png")


if __name__ == "__main__":
    main()
